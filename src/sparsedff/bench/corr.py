"""The dense-correspondence benchmark (``sparsedff bench corr``; issue 3 item 6).

A *task* is a source scene (an object at one pose) and a few target scenes (the same object at
other poses, re-posed toys, or other instances). A *method* is a :class:`~sparsedff.model.FitConfig`
(backbone × refinement × pruning). For every task, method, depth-noise level and training seed
the benchmark fits the method once on the source scene, applies it unchanged to every target,
and for each source query point takes the target-cloud point whose feature is nearest to the
source field's feature at the query (exactly :func:`sparsedff.pipeline.correspond`).

**Method side and evaluation side.** Every scene is rendered once into the cache as two
sibling directories: ``scene/`` (what a robot would have: ``scene.json`` and the images) and
``eval/`` (``gt.json`` and the label images, moved out of the scene directory). The method code
(:func:`sparsedff.pipeline.fit_features`, :func:`sparsedff.pipeline.apply_features`, via :func:`sparsedff.scene.io.read_scene`) only
ever sees ``scene/``; only the scoring reads ``eval/``. The demo pose and the query points are
inputs that a person gives the method (a demonstration and points to transfer); the benchmark
makes them from the source request and the source cloud.

**Queries.** Points of the source's cleaned, masked cloud (the method's own cloud before
pruning, the same for every method with the same cloud settings) whose pixel is labelled as
the object in ``eval/``: ``object`` = a uniform sample over the whole object, ``grasp`` = the
points within :attr:`QuerySpec.grasp_radius_m` (6 cm) of the demo palm position.

**Ground truth** (evaluation only):

* rigid: ``x* = T_tgt · T_src⁻¹ · q`` with ``T = world_from_object`` of each scene;
* articulated toys: the query's body ``b`` from the source's body-label image at the query's
  pixel, then ``x* = T_tgt[b] · T_src[b]⁻¹ · q`` (the same body-local point after re-posing);
* cross-instance: no point ground truth; the semantic part label of the matched target point
  (the target's part-label image at the matched point's own view and pixel) is compared with
  the query's part label.

**Metrics** (:func:`error_metrics`, :func:`part_accuracy`, :func:`axis_errors`), pooled over all
queries of all targets of a task: the median error (cm), the fractions within 1, 2 and 5 cm,
the part-transfer accuracy (for every task: over the queries whose part the target object has
at all, so a monkey's tail is not counted against monkey → small_bear), and for bowls, about
their vertical axis: the median angular error (degrees) and the median off-axis error
``hypot(Δr, Δz)`` (cm), which ignores the rotation that a symmetric object cannot reveal.

**Efficiency.** Scenes, cleaned clouds and raw backbone features are cached on disk under
``work_dir`` (keyed by a hash of everything that determines them), so a sweep of refinement
settings renders and extracts nothing twice. A trained φ is shared by the methods that differ
only in pruning. :func:`sparsedff.pipeline.fit_features` and :func:`sparsedff.pipeline.apply_features` reproduce
:func:`sparsedff.pipeline.fit` and :func:`sparsedff.pipeline.scene_features` from cached raw
features; a test checks that they give identical arrays.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
import time
import zlib
from collections import defaultdict
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from sparsedff.methods import METHODS, get_method, method_of
from sparsedff.model import FieldModel, FitConfig
from sparsedff.outputs import OutputKind, claim_directory
from sparsedff.pipeline import apply_features, fit_features
from sparsedff.scene.geometry import PointCloud
from sparsedff.sim.render import DepthNoise
from sparsedff.sim.tabletop import SceneRequest
from sparsedff.transforms import yaw_matrix_np
from sparsedff.versions import software_versions

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

Kind = Literal["rigid", "articulated", "cross-instance"]
#: The default depth noise σ at 1 m of the simulator (``sim scene --depth-noise-m``).
DEFAULT_NOISE = DepthNoise().sigma_at_1m
#: First pose/scene seed of each split. Validation (seeds 100…) chooses defaults; the test split
#: (seeds 0…) is only reported. Training seeds are ``SPLIT_SEEDS[split] + i`` as well.
SPLIT_SEEDS = {"val": 100, "test": 0}

CORR_FORMAT = "sparsedff-bench-corr/1"
"""The ``format`` of ``bench corr``'s ``results.json``."""
CORR_OUTPUT = OutputKind(
    "bench-corr", "bench corr directory", "results.json",
    lambda doc: doc.get("format") == CORR_FORMAT or ("format" not in doc and doc.get("bench") == "corr"),
    files=frozenset({"results.json", "report.md"}),
)
"""``bench corr --out``: replaced only when it holds an earlier ``bench corr`` result (also one
written before ``results.json`` had a ``format``) and nothing else."""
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


# --------------------------------------------------------------------------------------------
# Tasks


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


# --------------------------------------------------------------------------------------------
# Caches (scenes, clouds, raw features)


def _digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:20]


@dataclass(frozen=True)
class CachedScene:
    """A rendered scene in the cache: ``scene_dir`` for the method, ``eval_dir`` for scoring."""

    key: str
    request: SceneRequest
    scene_dir: Path
    eval_dir: Path


class SceneCache:
    """Scenes, cleaned clouds and raw features under ``root`` (created on demand).

    Layout: ``scenes/<key>/{scene,eval}/``, ``clouds/<scene key>-<cloud key>.npz``,
    ``features/<scene key>-<cloud key>-<backbone key>.npz`` (no pickles).
    """

    def __init__(self, root: Path, log: Callable[[str], None] | None = None) -> None:
        self.root = Path(root)
        self.log = log or (lambda _msg: None)

    # scenes --------------------------------------------------------------------------------
    def scene(self, request: SceneRequest, masks: bool = True, perturbation: Any = None) -> CachedScene:
        """Render the request once; later calls return the cached directories.

        ``masks=False`` gives the method a scene without object masks (what a cluttered
        scene offers a robot without segmentation); the masks stay in ``eval/`` as labels.
        ``perturbation`` (a :class:`~sparsedff.bench.perturb.SensorPerturbation`) damages the
        method's copy (dropped views, calibration error); ``eval/`` keeps the truth.
        """
        from sparsedff.sim.tabletop import render_scene

        faults = perturbation.model_dump() if perturbation is not None and perturbation.active else None
        key = _digest({**request.model_dump(mode="json"), **({} if masks else {"masks": False}),
                       **({"perturbation": faults} if faults else {})})
        final = self.root / "scenes" / key
        entry = CachedScene(key, request, final / "scene", final / "eval")
        if (final / "scene" / "scene.json").is_file() and (final / "eval" / "gt.json").is_file():
            return entry
        tmp = self.root / "scenes" / f"{key}.tmp-{os.getpid()}"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        self.log(f"render {request.object} yaw {request.yaw_deg:.0f}° noise {request.depth_noise_m:g}")
        render_scene(request, tmp / "scene")
        (tmp / "eval").mkdir()
        shutil.move(str(tmp / "scene" / "gt.json"), str(tmp / "eval" / "gt.json"))
        shutil.move(str(tmp / "scene" / "gt"), str(tmp / "eval" / "gt"))
        if not masks:
            _drop_masks(tmp / "scene")
        if faults:
            _perturb(tmp / "scene", perturbation, request.seed)
        (tmp / "request.json").write_text(json.dumps(request.model_dump(mode="json"), indent=1))
        if (final / "scene" / "scene.json").is_file() and (final / "eval" / "gt.json").is_file():
            shutil.rmtree(tmp, ignore_errors=True)  # another process finished the same scene meanwhile
            return entry
        shutil.rmtree(final, ignore_errors=True)  # an incomplete leftover
        try:
            tmp.rename(final)
        except OSError:  # another process finished the same scene first: keep theirs
            shutil.rmtree(tmp, ignore_errors=True)
            if not (final / "eval" / "gt.json").is_file():
                raise
        return entry

    # clouds --------------------------------------------------------------------------------
    def cloud(self, entry: CachedScene, config: FitConfig) -> tuple[PointCloud, tuple[str, ...]]:
        """The method's cleaned cloud of a scene (as :func:`sparsedff.pipeline.fit` builds it)
        and the scene's view names."""
        ckey = _digest(config.cloud.model_dump(mode="json"))
        path = self.root / "clouds" / f"{entry.key}-{ckey}.npz"
        if path.is_file():
            with np.load(path, allow_pickle=False) as z:
                normals = z["normals"] if "normals" in z.files else None
                cloud = PointCloud(z["points"], z["colors"], z["view_id"], z["pixel"], normals)
                return cloud, tuple(str(n) for n in z["view_names"])
        from sparsedff.pipeline import cleaned_cloud
        from sparsedff.scene.io import read_scene

        scene = read_scene(entry.scene_dir)
        cloud = cleaned_cloud(scene, config)
        names = tuple(v.name for v in scene.views)
        arrays = {"points": cloud.points, "colors": cloud.colors, "view_id": cloud.view_id, "pixel": cloud.pixel, "view_names": np.array(names)}
        if cloud.normals is not None:
            arrays["normals"] = cloud.normals
        _save_npz(path, arrays)
        return cloud, names

    # raw features --------------------------------------------------------------------------
    def features(self, entry: CachedScene, config: FitConfig) -> tuple[PointCloud, npt.NDArray[np.float32], dict[str, Any]]:
        """(cloud, raw backbone features, resolved backbone options) of a scene for a config."""
        from sparsedff.features.registry import backbone_options, make_backbone

        backbone = make_backbone(config.backbone, **config.backbone_options)
        options = backbone_options(backbone)
        cloud, _ = self.cloud(entry, config)
        ckey = _digest(config.cloud.model_dump(mode="json"))
        bkey = _digest({"backbone": config.backbone, "options": options})
        path = self.root / "features" / f"{entry.key}-{ckey}-{bkey}.npz"
        if path.is_file():
            with np.load(path, allow_pickle=False) as z:
                return cloud, np.ascontiguousarray(z["features"], dtype=np.float32), options
        from sparsedff.features.base import lift
        from sparsedff.scene.io import read_scene

        self.log(f"features {config.backbone} on {entry.request.object}")
        raw = lift(read_scene(entry.scene_dir), cloud, backbone)
        _save_npz(path, {"features": raw})
        return cloud, np.ascontiguousarray(raw, dtype=np.float32), options

    # trained φ ---------------------------------------------------------------------------
    def load_refiner(self, key: str, config: Any) -> tuple[Any, float] | None:
        """A φ trained earlier under ``key`` (and its training seconds), or ``None``."""
        from sparsedff.field.refine import load_refiner

        path = self.root / "refiners" / f"{key}.safetensors"
        meta = path.with_suffix(".json")
        if not (path.is_file() and meta.is_file()):
            return None
        return load_refiner(path, config), float(json.loads(meta.read_text())["train_s"])

    def save_refiner(self, key: str, refiner: Any, train_s: float) -> None:
        """Keep a trained φ (safetensors) with its training time, for later runs."""
        from sparsedff.field.refine import save_refiner

        path = self.root / "refiners" / f"{key}.safetensors"
        path.parent.mkdir(parents=True, exist_ok=True)
        save_refiner(refiner, path)
        path.with_suffix(".json").write_text(json.dumps({"train_s": train_s, "config": refiner.config.model_dump(mode="json")}))


def _drop_masks(scene_dir: Path) -> None:
    """Rewrite a scene directory without its views' object masks."""
    from dataclasses import replace

    from sparsedff.scene.io import read_scene, write_scene

    scene = read_scene(scene_dir)
    bare = replace(scene, views=tuple(replace(v, mask=None) for v in scene.views))
    shutil.rmtree(scene_dir)
    write_scene(bare, scene_dir)


def _perturb(scene_dir: Path, perturbation: Any, seed: int) -> None:
    """Rewrite a scene directory with sensor faults (:func:`sparsedff.bench.perturb.perturb_scene`)."""
    from sparsedff.bench.perturb import perturb_scene
    from sparsedff.scene.io import read_scene, write_scene

    damaged = perturb_scene(read_scene(scene_dir), perturbation, seed)
    shutil.rmtree(scene_dir)
    write_scene(damaged, scene_dir)


def _save_npz(path: Path, arrays: dict[str, Any]) -> None:
    from sparsedff.atomic import atomic_file

    with atomic_file(path) as tmp:  # a unique temporary name per call: workers may share a cache
        np.savez(tmp, **arrays)


# --------------------------------------------------------------------------------------------
# Method side: :func:`sparsedff.pipeline.fit_features` and :func:`sparsedff.pipeline.apply_features`
# from (cached) raw features. Never reads ground truth.


def match(model: FieldModel, target_cloud: PointCloud, target_features: npt.NDArray[np.float32], queries: FloatArray) -> IntArray:
    """Index into ``target_cloud`` of the point whose feature is nearest to the source field's
    feature at each (Q, 3) query (:func:`sparsedff.pipeline.correspond`, returning indices so
    that the evaluation can read the matched point's view and pixel)."""
    import torch

    from sparsedff.pipeline import nearest_feature, source_field

    with torch.no_grad():
        f_src = source_field(model)(torch.as_tensor(queries, dtype=torch.float32))
    return nearest_feature(f_src.numpy(), target_features)


_HAND: Any = None


def demo_pose(task: CorrTask) -> Any:
    """A plausible demo hand pose for the task's source (only stored by ``fit``): the palm at
    :meth:`CorrTask.palm_world`, facing the object (palm normal −y toward the object's axis),
    fingers up, joints at the hand's default."""
    global _HAND
    from sparsedff.hand import shadow_hand
    from sparsedff.hand.pose import HandPose

    if _HAND is None:
        _HAND = shadow_hand()
    palm = task.palm_world()
    centre = np.array([*task.source.xy, palm[2]])
    toward = centre - palm
    toward = toward / n if (n := np.linalg.norm(toward)) > 1e-6 else np.array([0.0, 1.0, 0.0])
    y = -toward
    z = np.array([0.0, 0.0, 1.0])
    x = np.cross(y, z)
    R = np.stack([x, y, z], axis=1)
    return HandPose.from_arrays(_HAND, palm, R, _HAND.default_q())


# --------------------------------------------------------------------------------------------
# Metrics (evaluation side)


def rigid_truth(points: FloatArray, world_from_source: FloatArray, world_from_target: FloatArray) -> FloatArray:
    """(N, 3) source-scene points → where the rigid motion ``T_tgt · T_src⁻¹`` takes them."""
    motion = np.asarray(world_from_target) @ np.linalg.inv(np.asarray(world_from_source))
    return np.asarray(points) @ motion[:3, :3].T + motion[:3, 3]


def body_truth(
    points: FloatArray,
    body: IntArray,
    source_poses: Sequence[FloatArray],
    target_poses: Sequence[FloatArray],
) -> FloatArray:
    """(N, 3) source points on bodies ``body`` (N,) (index into the pose lists; −1 = unknown,
    giving NaN) → the same body-local points after re-posing: ``T_tgt[b] · T_src[b]⁻¹ · x``."""
    pts = np.asarray(points, dtype=np.float64)
    out = np.full_like(pts, np.nan)
    body = np.asarray(body)
    for b in np.unique(body[body >= 0]):
        sel = body == b
        out[sel] = rigid_truth(pts[sel], source_poses[b], target_poses[b])
    return out


def error_metrics(errors_m: npt.ArrayLike) -> dict[str, float | int | None]:
    """Median error (cm) and fractions within 1, 2, 5 cm of (N,) errors in metres (NaN ignored)."""
    e = np.asarray(errors_m, dtype=np.float64)
    e = e[np.isfinite(e)]
    if e.size == 0:
        return {"n": 0, "median_cm": None, "within_1cm": None, "within_2cm": None, "within_5cm": None}
    return {
        "n": int(e.size),
        "median_cm": float(100.0 * np.median(e)),
        "within_1cm": float(np.mean(e < 0.01)),
        "within_2cm": float(np.mean(e < 0.02)),
        "within_5cm": float(np.mean(e < 0.05)),
    }


def part_accuracy(query_parts: npt.ArrayLike, matched_parts: npt.ArrayLike, allowed: Iterable[int] | None = None) -> tuple[float | None, int]:
    """Part-transfer accuracy: the fraction of queries whose matched point has the query's part
    label. Queries labelled 0 (background) are not counted, nor, when ``allowed`` is given,
    queries whose part is not in it (a part the target object does not have). A match on the
    background (0) counts as wrong. Returns ``(accuracy or None, number counted)``."""
    q = np.asarray(query_parts).astype(np.int64)
    m = np.asarray(matched_parts).astype(np.int64)
    ok = q > 0
    if allowed is not None:
        ok &= np.isin(q, np.fromiter(allowed, dtype=np.int64))
    n = int(ok.sum())
    return (float(np.mean(q[ok] == m[ok])) if n else None), n


def axis_errors(truth: FloatArray, matched: FloatArray, world_from_object: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Errors about an object's vertical axis (its frame's z axis through the frame origin).

    Both point sets are expressed in the object frame in cylindrical coordinates (r, θ, z).

    Returns:
        ``(angle_deg, off_axis_m)``: (N,) ``|θ_matched − θ_truth|`` wrapped to [0, 180]° and
        (N,) ``hypot(Δr, Δz)``, the error left after the best rotation about the axis.
    """
    inv = np.linalg.inv(np.asarray(world_from_object))

    def local(p: FloatArray) -> FloatArray:
        return np.asarray(p) @ inv[:3, :3].T + inv[:3, 3]

    a, b = local(truth), local(matched)
    ta, tb = np.arctan2(a[:, 1], a[:, 0]), np.arctan2(b[:, 1], b[:, 0])
    dtheta = np.abs((tb - ta + np.pi) % (2 * np.pi) - np.pi)
    dr = np.hypot(b[:, 0], b[:, 1]) - np.hypot(a[:, 0], a[:, 1])
    return np.degrees(dtheta), np.hypot(dr, b[:, 2] - a[:, 2])


def view_consistency(points: FloatArray, view_id: IntArray, features: npt.NDArray[np.float32], radius_m: float = 0.01) -> float | None:
    """Cross-view consistency of per-point features within one scene: for every point that has
    a point of another view within ``radius_m``, take the point of the *other* views whose
    feature is nearest (L2) to its own; the fraction of those matches closer than ``radius_m``.
    1 = the views agree; a per-view feature with view-dependent appearance scores lower.
    ``None`` when the views do not overlap."""
    from scipy.spatial import cKDTree

    from sparsedff.pipeline import nearest_feature

    hits, total = 0, 0
    for v in np.unique(view_id):
        mine, other = np.flatnonzero(view_id == v), np.flatnonzero(view_id != v)
        if not mine.size or not other.size:
            continue
        d, _ = cKDTree(points[other]).query(points[mine], distance_upper_bound=radius_m)
        overlap = mine[np.isfinite(d)]
        if not overlap.size:
            continue
        j = other[nearest_feature(features[overlap], features[other])]
        hits += int(np.sum(np.linalg.norm(points[j] - points[overlap], axis=1) < radius_m))
        total += overlap.size
    return hits / total if total else None


def pixel_labels(images: Mapping[str, npt.NDArray[np.uint8]], view_names: Sequence[str], view_id: IntArray, pixel: IntArray) -> IntArray:
    """(N,) label of each point read from its own view's label image at its pixel ``(u, v)``."""
    out = np.zeros(len(view_id), dtype=np.int64)
    for v in np.unique(view_id):
        sel = view_id == v
        img = images[view_names[int(v)]]
        out[sel] = img[pixel[sel, 1], pixel[sel, 0]]
    return out


# --------------------------------------------------------------------------------------------
# The benchmark


@dataclass
class _Eval:
    """Ground truth of one scene, read from its eval/ directory."""

    gt: Any
    parts: dict[str, npt.NDArray[np.uint8]]
    bodies: dict[str, npt.NDArray[np.uint8]]
    body_names: list[str]
    part_ids: set[int]

    @classmethod
    def load(cls, eval_dir: Path) -> _Eval:
        from sparsedff.sim.assets import PART_VOCABULARY
        from sparsedff.sim.groundtruth import load_ground_truth

        gt = load_ground_truth(eval_dir)
        names = [v["name"] for v in gt.raw["views"]]
        parts = {n: gt.part_labels(n) for n in names}
        bodies = {n: gt.body_labels(n) for n in names}
        part_ids = {PART_VOCABULARY.index(p.label) for b in gt.asset.bodies for p in b.visuals}
        return cls(gt, parts, bodies, [b["name"] for b in gt.raw["object"]["bodies"]], part_ids)

    def body_poses(self) -> list[FloatArray]:
        poses = self.gt.body_poses
        return [poses[n] for n in self.body_names]


@dataclass
class _Queries:
    points: FloatArray
    parts: IntArray
    body: IntArray  # index into the source's body list, −1 unknown
    sets: dict[str, npt.NDArray[np.bool_]] = field(default_factory=dict)


def _sample_queries(task: CorrTask, cloud: PointCloud, view_names: Sequence[str], ev: _Eval, spec: QuerySpec) -> _Queries:
    parts = pixel_labels(ev.parts, view_names, cloud.view_id, cloud.pixel)
    bodies = pixel_labels(ev.bodies, view_names, cloud.view_id, cloud.pixel) - 1
    on_object = np.flatnonzero(parts > 0)
    rng = np.random.default_rng([spec.seed, _stable_hash(task.name)])
    obj = rng.choice(on_object, size=min(spec.n_object, on_object.size), replace=False)
    near = on_object[np.linalg.norm(cloud.points[on_object] - task.palm_world(), axis=1) < spec.grasp_radius_m]
    grasp = rng.choice(near, size=min(spec.n_grasp, near.size), replace=False)
    idx = np.unique(np.concatenate([obj, grasp]))
    q = _Queries(cloud.points[idx], parts[idx], bodies[idx])
    q.sets = {"object": np.isin(idx, obj), "grasp": np.isin(idx, grasp)}
    return q


def run_corr_bench(
    tasks: Sequence[CorrTask],
    methods: Mapping[str, FitConfig],
    noise_levels: Sequence[float] = (0.0, DEFAULT_NOISE),
    seeds: Sequence[int] = (0,),
    work_dir: Path | str = "corr-cache",
    queries: QuerySpec = QuerySpec(),  # noqa: B008  (frozen dataclass: an immutable default)
    width: int = 640,
    height: int = 480,
    log: Callable[[str], None] | None = None,
) -> list[dict[str, Any]]:
    """Run the benchmark; returns one result row (a JSON-compatible dict) per task × method ×
    noise level × training seed × query set (``object``, ``grasp``).

    Methods without φ are deterministic and run once (their rows have ``seed: None``); methods
    with φ run once per seed (``RefineConfig.seed``).

    Row fields: ``task``, ``kind``, ``split``, ``method`` (``<backbone>/<method>``), ``backbone``,
    ``variant`` (the registered method, :data:`sparsedff.methods.METHODS`), ``noise_m``,
    ``seed``, ``queries``, ``width``, ``height``, ``n_targets``, ``n`` (scored queries, pooled
    over targets), ``median_cm``, ``within_1cm``, ``within_2cm``, ``within_5cm`` (``None`` for
    cross-instance), ``part_acc``, ``n_part``, ``per_target_median_cm``, for bowls
    ``axis_angle_deg`` and ``off_axis_cm`` (medians), ``view_consistency`` (mean over the
    targets of :func:`view_consistency` of the method's final target features), ``fit_s`` (φ training + pruning of the
    source), ``source_points`` (after pruning), ``positive_pairs``, or ``error`` when the
    method could not be fitted (for instance views without overlap).
    """
    say = log or (lambda _m: None)
    cache = SceneCache(Path(work_dir), say)
    rows: list[dict[str, Any]] = []
    refiners: dict[str, Any] = {}
    for noise in noise_levels:
        for task in tasks:
            src = cache.scene(task.source.request(noise, width, height))
            tgts = [cache.scene(t.request(noise, width, height)) for t in task.targets]
            src_ev = _Eval.load(src.eval_dir)
            tgt_evs = [_Eval.load(t.eval_dir) for t in tgts]
            any_config = next(iter(methods.values()))
            qcloud, qviews = cache.cloud(src, any_config)
            q = _sample_queries(task, qcloud, qviews, src_ev, queries)
            truths = _truths(task, q, src_ev, tgt_evs)
            demo = demo_pose(task)
            for name, config in methods.items():
                cloud, raw, opts = cache.features(src, config)
                if cloud.points.shape != qcloud.points.shape or not np.array_equal(cloud.points, qcloud.points):
                    raise ValueError(f"method {name} uses other cloud settings than the queries")
                targets = [cache.features(t, config) for t in tgts]
                tgt_views = [cache.cloud(t, config)[1] for t in tgts]
                run_seeds: list[int | None] = list(seeds) if config.refine is not None else [None]
                for seed in run_seeds:
                    cfg = config if seed is None else config.model_copy(update={"refine": config.refine.model_copy(update={"seed": seed})})
                    say(f"{task.name} · {name} · noise {noise:g} · seed {seed}")
                    base = {
                        "task": task.name, "kind": task.kind, "split": task.split, "method": name,
                        "backbone": config.backbone, "variant": method_of(config), "noise_m": noise,
                        "seed": seed, "width": width, "height": height, "n_targets": len(tgts),
                    }
                    t0 = time.perf_counter()
                    try:
                        rkey = None
                        if cfg.refine is not None:
                            rkey = _digest([src.key, config.backbone, opts, cfg.cloud.model_dump(mode="json"), cfg.refine.model_dump(mode="json")])
                        shared = None
                        if rkey:
                            shared = refiners.get(rkey) or cache.load_refiner(rkey, cfg.refine)
                        model = fit_features(cloud, raw, cfg, demo, opts, label=str(src.scene_dir), refiner=None if shared is None else shared[0])
                        if rkey and shared is None:
                            shared = (model.refiner, model.info["timing_s"]["refine"])
                            cache.save_refiner(rkey, *shared)
                        if rkey:
                            refiners[rkey] = shared
                        train_s = shared[1] if shared else 0.0
                    except Exception as exc:  # a method that cannot be fitted is a result, not a crash
                        from sparsedff.errors import InputError

                        if not isinstance(exc, InputError):
                            raise
                        for qs in q.sets:
                            rows.append({**base, "queries": qs, "error": str(exc)})
                        continue
                    # φ training time counts for every method that uses the (shared) φ
                    fit_s = train_s + model.info["timing_s"]["prune"] if rkey else time.perf_counter() - t0
                    matched, consistency = [], []
                    for (tcloud, traw, _), tev, tviews in zip(targets, tgt_evs, tgt_views, strict=True):
                        applied = apply_features(model, tcloud, traw)
                        kept, feats = applied.cloud, applied.features
                        idx = match(model, kept, feats, q.points)
                        mparts = pixel_labels(tev.parts, tviews, kept.view_id[idx], kept.pixel[idx])
                        matched.append((kept.points[idx], mparts))
                        consistency.append(view_consistency(kept.points, kept.view_id, feats))
                    vc = [c for c in consistency if c is not None]
                    for qs, sel in q.sets.items():
                        rows.append({**base, "queries": qs, **_score(task, q, sel, truths, matched, tgt_evs), "fit_s": fit_s,
                                     "source_points": int(len(model.source.points)), "positive_pairs": model.info.get("positive_pairs"),
                                     "view_consistency": float(np.mean(vc)) if vc else None})
    return rows


def _truths(task: CorrTask, q: _Queries, src: _Eval, tgts: Sequence[_Eval]) -> list[FloatArray | None]:
    if task.kind == "rigid":
        return [rigid_truth(q.points, src.gt.world_from_object, t.gt.world_from_object) for t in tgts]
    if task.kind == "articulated":
        return [body_truth(q.points, q.body, src.body_poses(), t.body_poses()) for t in tgts]
    return [None for _ in tgts]


def _score(task: CorrTask, q: _Queries, sel: npt.NDArray[np.bool_], truths: Sequence[FloatArray | None],
           matched: Sequence[tuple[FloatArray, IntArray]], tgts: Sequence[_Eval]) -> dict[str, Any]:
    errors, per_target, hits, counted = [], [], 0, 0
    angles, off_axis = [], []
    bowl = task.kind == "rigid" and tgts[0].gt.asset.category == "bowl"
    for truth, (points, parts), tev in zip(truths, matched, tgts, strict=True):
        acc, n = part_accuracy(q.parts[sel], parts[sel], tev.part_ids)
        if acc is not None:
            hits += round(acc * n)
            counted += n
        if truth is None:
            continue
        e = np.linalg.norm(points[sel] - truth[sel], axis=1)
        errors.append(e)
        finite = e[np.isfinite(e)]
        per_target.append(float(100 * np.median(finite)) if finite.size else None)
        if bowl:
            a, o = axis_errors(truth[sel], points[sel], tev.gt.world_from_object)
            angles.append(a)
            off_axis.append(o)
    out: dict[str, Any] = error_metrics(np.concatenate(errors) if errors else np.zeros(0))
    if not errors:
        out["n"] = int(sel.sum()) * len(tgts)
    out.update({"part_acc": hits / counted if counted else None, "n_part": counted, "per_target_median_cm": per_target})
    if bowl:
        out["axis_angle_deg"] = float(np.median(np.concatenate(angles)))
        out["off_axis_cm"] = float(100 * np.median(np.concatenate(off_axis)))
    return out


# --------------------------------------------------------------------------------------------
# Aggregation and report


def aggregate(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Combine the seeds of each (split, task, method, noise, queries): every metric's mean
    over seeds, plus ``<metric>_spread`` = max − min over seeds and ``seeds``."""
    groups: dict[tuple, list[Mapping[str, Any]]] = defaultdict(list)
    for r in rows:
        groups[(r.get("split"), r["task"], r["method"], r["noise_m"], r["queries"])].append(r)
    metrics = ("median_cm", "within_1cm", "within_2cm", "within_5cm", "part_acc", "axis_angle_deg", "off_axis_cm", "view_consistency", "fit_s")
    out = []
    for (split, task, method, noise, qs), rs in groups.items():
        ok = [r for r in rs if "error" not in r]
        agg: dict[str, Any] = {"split": split, "task": task, "kind": rs[0]["kind"], "method": method,
                               "backbone": rs[0]["backbone"], "variant": rs[0]["variant"], "noise_m": noise,
                               "queries": qs, "seeds": [r["seed"] for r in ok]}
        if not ok:
            agg["error"] = rs[0].get("error")
        for m in metrics:
            vals = [r[m] for r in ok if r.get(m) is not None]
            if vals:
                agg[m] = float(np.mean(vals))
                agg[f"{m}_spread"] = float(np.max(vals) - np.min(vals))
        out.append(agg)
    return out


def _fmt(a: Mapping[str, Any], key: str, scale: float = 1.0, digits: int = 2, spread: bool = True) -> str:
    if a.get(key) is None:
        return "—" if "error" not in a else "fail"
    s = f"{scale * a[key]:.{digits}f}"
    if spread and len(a.get("seeds", [])) > 1:
        s += f" ±{scale * a[f'{key}_spread'] / 2:.{digits}f}"
    return s


def format_markdown(results: Sequence[Mapping[str, Any]], title: str | None = None, details: bool = True, heading: str = "##") -> str:
    """Markdown tables of benchmark rows (as :func:`run_corr_bench` returns them).

    For each split, query set and noise level: a summary table (rows = methods, columns =
    tasks; cells are the median error in cm for rigid/articulated tasks and the part-transfer
    accuracy in % for cross-instance tasks), then a table of every metric. With several training
    seeds a cell is the mean over seeds ± half the seed-to-seed range (max − min).
    ``details=False`` leaves out the tables of every metric; ``heading`` is the Markdown level
    of the per-table headings.
    """
    agg = aggregate(results)
    lines: list[str] = [f"# {title}", ""] if title else []
    keyset = sorted({(a["split"] or "", a["queries"], a["noise_m"]) for a in agg}, key=lambda k: (k[0] != "test", k[0], k[1] != "object", k[1], k[2]))
    for split, qs, noise in keyset:
        sub = [a for a in agg if (a["split"] or "") == split and a["queries"] == qs and a["noise_m"] == noise]
        tasks = list(dict.fromkeys(a["task"] for a in sub))
        methods = list(dict.fromkeys(a["method"] for a in sub))
        by = {(a["task"], a["method"]): a for a in sub}
        kinds = {a["task"]: a["kind"] for a in sub}
        lines += [f"{heading} {split or 'all'} split · {qs} queries · depth noise {noise * 1000:g} mm at 1 m", ""]
        lines.append("Median error (cm) for re-posing tasks; part-transfer accuracy (%) for cross-instance tasks.")
        lines.append("")
        header = ["method"] + [f"{t} ({'part %' if kinds[t] == 'cross-instance' else 'cm'})" for t in tasks]
        lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for m in methods:
            cells = [m]
            for t in tasks:
                a = by.get((t, m))
                if a is None:
                    cells.append("")
                elif kinds[t] == "cross-instance":
                    cells.append(_fmt(a, "part_acc", 100.0, 0))
                else:
                    cells.append(_fmt(a, "median_cm"))
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
        if not details:
            continue
        lines += ["<details><summary>all metrics</summary>", ""]
        head = ["task", "method", "median cm", "≤1 cm %", "≤2 cm %", "≤5 cm %", "part %", "axis angle °", "off-axis cm", "view cons. %", "fit s"]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for t in tasks:
            for m in methods:
                a = by.get((t, m))
                if a is None:
                    continue
                lines.append("| " + " | ".join([
                    t, m, _fmt(a, "median_cm"), _fmt(a, "within_1cm", 100, 0), _fmt(a, "within_2cm", 100, 0),
                    _fmt(a, "within_5cm", 100, 0), _fmt(a, "part_acc", 100, 0), _fmt(a, "axis_angle_deg", 1, 0),
                    _fmt(a, "off_axis_cm"), _fmt(a, "view_consistency", 100, 0), _fmt(a, "fit_s", 1, 1, spread=False)]) + " |")
        lines += ["", "</details>", ""]
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# The command


def parse_overrides(items: Iterable[str], option: str = "--refine") -> dict[str, Any]:
    """``["temperature=0.1", "hidden=[128]", "positive_radius=auto"]`` → a dict of config
    overrides; values are JSON where they parse as JSON, else strings.

    Raises:
        InputError: for an item without ``=``.
    """
    from sparsedff.errors import InputError

    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise InputError(option, f"expected KEY=VALUE, got {item!r}")
        try:
            out[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            out[key.strip()] = value
    return out


def main_corr(
    out: Path,
    quick: bool = False,
    tasks: Sequence[str] | None = None,
    backbones: Sequence[str] | None = None,
    methods: Sequence[str] | None = None,
    noise: Sequence[float] | None = None,
    seeds: Sequence[int] | None = None,
    split: str = "test",
    poses: int | None = None,
    width: int | None = None,
    height: int | None = None,
    iterations: int | None = None,
    cache: Path | None = None,
    quiet: bool = False,
    refine: Mapping[str, Any] | None = None,
    prune: Mapping[str, Any] | None = None,
) -> None:
    """Everything ``sparsedff bench corr`` does: run the benchmark and write
    ``OUT/results.json`` and ``OUT/report.md`` (atomically: a failed run leaves no partial
    output).

    Args:
        out: output directory.
        quick: a small smoke run: tasks ``box1`` and ``bowl1_to_bowl2``, 2 target poses,
            320 × 240, one seed, 300 φ iterations, noise 0 and the default (each also
            overridable by the other arguments).
        tasks: task names (:func:`default_tasks`); default all.
        backbones: backbone names; default the configured default (``FitConfig().backbone``).
        methods: registered methods (:data:`sparsedff.methods.METHODS`); default all four.
        noise: depth-noise levels σ at 1 m, metres; default ``0`` and :data:`DEFAULT_NOISE`.
        seeds: training seeds; default ``SPLIT_SEEDS[split] + (0, 1)``.
        split: ``test`` (report) or ``val`` (choose defaults).
        poses: target scenes per task (default 5).
        width, height: render resolution (default 640 × 480).
        iterations: φ training iterations (default the configured default).
        cache: where scenes, clouds, raw features and trained φ are cached, reused across runs
            (default ``OUT.parent / ".sparsedff-corr-cache"``).
        quiet: no progress output (progress is shown only on a TTY anyway).
        refine: overrides of :class:`~sparsedff.field.refine.RefineConfig` fields for the
            methods with φ (e.g. ``{"temperature": 0.1}``; see :func:`parse_overrides`).
        prune: overrides of :class:`~sparsedff.model.PruneConfig` fields for the methods
            with pruning.
    """
    from pydantic import ValidationError

    from sparsedff.atomic import atomic_directory
    from sparsedff.errors import InputError

    out = Path(out)
    base_seed = SPLIT_SEEDS.get(split, 0)
    task_names = list(tasks) if tasks else (["box1", "bowl1_to_bowl2"] if quick else None)
    poses = poses or (2 if quick else 5)
    width = width or (320 if quick else 640)
    height = height or (240 if quick else 480)
    seeds = list(seeds) if seeds else ([base_seed] if quick else [base_seed, base_seed + 1])
    noise = list(noise) if noise is not None and len(noise) else [0.0, DEFAULT_NOISE]
    base = FitConfig()
    refine_update = dict(refine or {})
    if iterations or quick:
        refine_update["iterations"] = iterations or 300
    try:
        base = FitConfig.model_validate({
            **base.model_dump(),
            "refine": {**base.refine.model_dump(), **refine_update},
            "prune": {**base.prune.model_dump(), **dict(prune or {})},
        })
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        raise InputError("--refine/--prune", f"invalid override {where}: {first['msg']}") from None
    if split not in SPLIT_SEEDS:
        raise InputError("--split", f"must be one of {', '.join(SPLIT_SEEDS)}, got {split!r}")
    if tasks:
        known = {t.name for t in default_tasks(split, 1)}
        if unknown := [t for t in tasks if t not in known]:
            raise InputError("--tasks", f"unknown task(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
    configs = method_configs(list(backbones) if backbones else [base.backbone], list(methods) if methods else tuple(METHODS), base)
    task_list = default_tasks(split, poses, task_names)
    claim_directory(out, CORR_OUTPUT)  # refuse a foreign --out before the benchmark runs, not after
    cache_dir = Path(cache) if cache else out.parent / ".sparsedff-corr-cache"

    show = not quiet and sys.stderr.isatty()
    t0 = time.perf_counter()
    if show:
        from rich.console import Console

        console = Console(stderr=True)
        with console.status("bench corr") as status:
            rows = run_corr_bench(task_list, configs, noise, seeds, cache_dir, QuerySpec(), width, height,
                                  log=lambda m: status.update(f"bench corr · {m} · {time.perf_counter() - t0:.0f} s"))
    else:
        rows = run_corr_bench(task_list, configs, noise, seeds, cache_dir, QuerySpec(), width, height)
    config = {
        "tasks": [asdict(t) for t in task_list], "methods": {k: v.model_dump(mode="json") for k, v in configs.items()},
        "noise_m": noise, "seeds": seeds, "split": split, "width": width, "height": height,
        "queries": asdict(QuerySpec()), "wall_s": time.perf_counter() - t0,
    }
    results = {"format": CORR_FORMAT, "bench": "corr", "rows": rows, "aggregate": aggregate(rows), "config": config, "versions": software_versions()}
    command = "sparsedff bench corr " + " ".join(sys.argv[3:]) if sys.argv[1:3] == ["bench", "corr"] else None
    report = format_markdown(rows, "Correspondence benchmark")
    if command:
        report = report.replace("\n", f"\n\nReproduce: `{command}`\n", 1)
    with atomic_directory(out, CORR_OUTPUT) as tmp:
        (tmp / "results.json").write_text(json.dumps(results, indent=1))
        (tmp / "report.md").write_text(report + "\n")
