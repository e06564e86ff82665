"""The correspondence benchmark's tasks (``sparsedff bench corr``; issue 3 item 6): what is
matched to what, and how the source query points are sampled.

A *task* is a source scene (an object at one pose) and a few target scenes (the same object at
other poses, re-posed toys, or other instances); :func:`default_tasks` gives the benchmark's
tasks of a split. A *method* is a :class:`~sparsedff.model.FitConfig` (backbone × refinement ×
pruning; :func:`method_configs`). :class:`QuerySpec` says how the query points are sampled (see
:mod:`sparsedff.bench.corr`).
"""

from __future__ import annotations

import zlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from sparsedff.methods import METHODS, get_method
from sparsedff.model import FitConfig
from sparsedff.sim.render import DepthNoise
from sparsedff.sim.tabletop import SceneRequest
from sparsedff.transforms import yaw_matrix_np

FloatArray = npt.NDArray[np.float64]

Kind = Literal["rigid", "articulated", "cross-instance"]
#: The default depth noise σ at 1 m of the simulator (``sim scene --depth-noise-m``).
DEFAULT_NOISE = DepthNoise().sigma_at_1m
#: First pose/scene seed of each split. Validation (seeds 100…) chooses defaults; the test split
#: (seeds 0…) is only reported. Training seeds are ``SPLIT_SEEDS[split] + i`` as well.
SPLIT_SEEDS = {"val": 100, "test": 0}
#: Target placement range of the re-posing tasks (issue 3): yaw anywhere, x/y ± 8 cm.
YAW_RANGE_DEG = (0.0, 360.0)
XY_RANGE_M = 0.08

#: Demo palm position of each source object in its own rest frame (metres; the object frame of
#: docs/objects.md: lowest point at z = 0, roughly centred on the z axis). About 3 cm off the
#: surface at a natural grasp: the box's −y face, the mug's handle, the bowl's rim, the drill's
#: handle, the toys' backs. Objects not listed use a point 3 cm above their top centre.
DEMO_PALMS: dict[str, tuple[float, float, float]] = {
    "box1": (0.0, -0.06, 0.12),
    "box2": (0.0, -0.065, 0.14),
    "mug": (0.10, 0.0, 0.05),
    "bowl1": (0.08, 0.0, 0.09),
    "bowl2": (0.065, 0.0, 0.08),
    "catbowl": (0.075, 0.0, 0.09),
    "drill": (-0.03, -0.05, 0.11),
    "monkey": (-0.005, 0.0, 0.10),
    "small_bear": (-0.02, -0.07, 0.09),
}

#: Cross-instance pairs of issue 3 (source → target).
CROSS_PAIRS = (("box1", "box2"), ("bowl1", "bowl2"), ("bowl1", "catbowl"), ("bowl1", "mug"), ("monkey", "small_bear"))
RIGID_OBJECTS = ("box1", "mug", "bowl1", "drill")
TOY_OBJECTS = ("monkey", "small_bear")


@dataclass(frozen=True)
class SceneSpec:
    """An object and its pose: the part of a :class:`~sparsedff.sim.tabletop.SceneRequest` that
    a task fixes (resolution, depth noise and noise seed are the benchmark's).

    Attributes:
        object: library name or mesh path.
        yaw_deg: rotation about world z.
        xy: object origin on the table, metres.
        articulation: articulation seed of a toy (``None`` = rest pose).
        scale: uniform scale.
        seed: noise (and clutter) seed of the scene.
    """

    object: str
    yaw_deg: float = 0.0
    xy: tuple[float, float] = (0.0, 0.0)
    articulation: int | None = None
    scale: float = 1.0
    seed: int = 0

    def request(self, noise_m: float, width: int, height: int) -> SceneRequest:
        """The full scene request at a depth noise and resolution."""
        return SceneRequest(
            object=self.object,
            scale=self.scale,
            position=(float(self.xy[0]), float(self.xy[1]), 0.0),
            yaw_deg=float(self.yaw_deg),
            articulation=self.articulation,
            seed=self.seed,
            depth_noise_m=noise_m,
            width=width,
            height=height,
        )


@dataclass(frozen=True)
class CorrTask:
    """One correspondence task.

    Attributes:
        name: unique name, e.g. ``bowl1`` or ``bowl1_to_mug``.
        kind: ``rigid`` (re-posed rigid object), ``articulated`` (re-posed and re-articulated
            toy) or ``cross-instance`` (another object; scored by part labels only).
        source: the source scene.
        targets: the target scenes.
        split: ``val`` or ``test`` (metadata, copied into the results).
        palm: demo palm position in the source object's rest frame (default
            :data:`DEMO_PALMS`).
    """

    name: str
    kind: Kind
    source: SceneSpec
    targets: tuple[SceneSpec, ...]
    split: str = "test"
    palm: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        if self.kind not in ("rigid", "articulated", "cross-instance"):
            raise ValueError(f"unknown task kind {self.kind!r}")
        if not self.targets:
            raise ValueError(f"task {self.name!r} has no targets")

    def palm_world(self) -> FloatArray:
        """(3,) the demo palm in world coordinates, placed with the source *request's* pose."""
        local = np.asarray(self.palm or DEMO_PALMS.get(self.source.object, (0.0, 0.0, 0.0)), dtype=np.float64)
        return yaw_matrix_np(self.source.yaw_deg) @ (self.source.scale * local) + np.array([*self.source.xy, 0.0])


def _stable_hash(text: str) -> int:
    return zlib.crc32(text.encode())


def draw_pose(obj: str, pose_seed: int, toy: bool = False) -> SceneSpec:
    """A random target pose: yaw in 0–360°, x/y within ± 8 cm, a drawn articulation for toys;
    deterministic in (object, pose seed). Its noise seed is ``pose_seed + 500`` (so that it
    never repeats a source's)."""
    rng = np.random.default_rng([pose_seed, _stable_hash(obj)])
    yaw = float(rng.uniform(*YAW_RANGE_DEG))
    xy = rng.uniform(-XY_RANGE_M, XY_RANGE_M, size=2)
    articulation = int(rng.integers(0, 2**31 - 1)) if toy else None
    return SceneSpec(obj, round(yaw, 3), (round(float(xy[0]), 4), round(float(xy[1]), 4)), articulation, seed=pose_seed + 500)


def source_pose(obj: str, split_seed: int, toy: bool = False) -> SceneSpec:
    """The source scene of a split: the table centre, a yaw (and articulation) drawn from the
    split's seed; noise seed = the split seed."""
    rng = np.random.default_rng([split_seed, _stable_hash(obj), 1])
    yaw = float(rng.uniform(*YAW_RANGE_DEG))
    articulation = int(rng.integers(0, 2**31 - 1)) if toy else None
    return SceneSpec(obj, round(yaw, 3), (0.0, 0.0), articulation, seed=split_seed)


def default_tasks(split: str = "test", poses: int = 5, names: Iterable[str] | None = None) -> list[CorrTask]:
    """The benchmark's tasks for a split: rigid re-posing of box1, mug, bowl1, drill; the toys
    monkey and small_bear re-posed and re-articulated; the cross-instance pairs of
    :data:`CROSS_PAIRS`. Targets use pose seeds ``SPLIT_SEEDS[split] … + poses − 1``.

    Args:
        split: ``val`` (seeds 100…) or ``test`` (seeds 0…).
        poses: target scenes per task.
        names: keep only these task names (``box1``, ``monkey``, ``bowl1_to_mug``, …).
    """
    if split not in SPLIT_SEEDS:
        raise ValueError(f"split must be one of {sorted(SPLIT_SEEDS)}, got {split!r}")
    base = SPLIT_SEEDS[split]
    seeds = range(base, base + poses)
    tasks: list[CorrTask] = []
    for obj in RIGID_OBJECTS:
        src = source_pose(obj, base)
        tasks.append(CorrTask(obj, "rigid", src, tuple(draw_pose(obj, s) for s in seeds), split))
    for obj in TOY_OBJECTS:
        src = source_pose(obj, base, toy=True)
        tasks.append(CorrTask(obj, "articulated", src, tuple(draw_pose(obj, s, toy=True) for s in seeds), split))
    for a, b in CROSS_PAIRS:
        toy = a in TOY_OBJECTS
        src = source_pose(a, base, toy=toy)
        targets = tuple(draw_pose(b, s, toy=b in TOY_OBJECTS) for s in seeds)
        tasks.append(CorrTask(f"{a}_to_{b}", "cross-instance", src, targets, split))
    if names is not None:
        wanted = list(names)
        known = {t.name for t in tasks}
        unknown = [n for n in wanted if n not in known]
        if unknown:
            raise ValueError(f"unknown task(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
        tasks = [t for t in tasks if t.name in wanted]
    return tasks


@dataclass(frozen=True)
class QuerySpec:
    """How source query points are sampled (see the module docstring).

    Attributes:
        n_object: points sampled uniformly over the object (fewer if the cloud is smaller).
        n_grasp: points sampled among those within ``grasp_radius_m`` of the demo palm.
        grasp_radius_m: radius of the demo grasp region around the palm position.
        seed: sampling seed (the same queries for every method).
    """

    n_object: int = 400
    n_grasp: int = 200
    grasp_radius_m: float = 0.06
    seed: int = 0


def method_configs(backbones: Sequence[str], methods: Sequence[str] = tuple(METHODS), base: FitConfig | None = None) -> dict[str, FitConfig]:
    """``{"<backbone>/<method>": FitConfig}``: each registered method
    (:data:`sparsedff.methods.METHODS`, default all four) on each backbone.

    Raises:
        InputError: for an unknown method (naming ``--methods``).
    """
    base = base or FitConfig()
    chosen = [get_method(m, "--methods") for m in methods]
    out: dict[str, FitConfig] = {}
    for bb in backbones:
        cfg = base.model_copy(update={"backbone": bb, "backbone_options": {}})
        for method in chosen:
            out[f"{bb}/{method.name}"] = method.fit_config(cfg)
    return out
