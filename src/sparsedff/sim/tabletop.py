"""Simulated tabletop scenes: place an object, let it settle, render the four RGBD views.

The result is a scene directory (DESIGN §3.2) that the method reads, plus ``gt.json`` and
per-view label images under ``gt/`` (DESIGN §3.4) that only evaluation reads. ``gt.json`` holds
the request that built the simulation and the settled ``qpos``, so :func:`rebuild` recreates the
exact same simulation later (the grasp test does).
"""

from __future__ import annotations

import io
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from PIL import Image
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    SerializerFunctionWrapHandler,
    field_validator,
    model_serializer,
    model_validator,
)

from sparsedff._version import __version__
from sparsedff.errors import InputError
from sparsedff.outputs import claim_directory
from sparsedff.scene.io import SCENE_OUTPUT, write_scene
from sparsedff.scene.types import RGBDView, Scene, Workspace
from sparsedff.shipped import local_path
from sparsedff.sim import builder
from sparsedff.sim.assets import PART_VOCABULARY, ObjectAsset
from sparsedff.sim.cameras import CameraRig, add_cameras, rig_cameras
from sparsedff.sim.meshes import load_mesh_object
from sparsedff.sim.objects import COMPOSITIONS, DEFAULT_CLUTTER, LIBRARY_NAMES, Composition, make_clutter, make_object
from sparsedff.sim.render import DepthNoise, ViewRenderer
from sparsedff.transforms import quat_multiply_np, yaw_matrix_np, yaw_quat_np

GT_FORMAT = "sparsedff-gt/1"
OBJECT_PREFIX = "object"
#: Default crop box of simulated scenes, world frame, metres (includes a sliver of the table
#: top so that table-plane removal has something to find).
WORKSPACE = Workspace(min=(-0.35, -0.35, -0.01), max=(0.35, 0.35, 0.5))
#: Mesh suffixes that ``--object PATH`` accepts.
MESH_SUFFIXES = (".obj", ".stl", ".ply")


class SceneRequest(BaseModel):
    """Everything that determines a simulated scene (the options of ``sparsedff sim scene``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    object: str
    """A library name (:data:`~sparsedff.sim.objects.LIBRARY_NAMES`) or a mesh path."""
    scale: float = Field(1.0, gt=0.0)
    """Uniform scale of the object."""
    position: tuple[float, float, float] | None = None
    """Object origin before settling, metres. z only raises the drop height: the object is
    always lifted until its lowest point clears the table. Default: the table centre."""
    yaw_deg: float = 0.0
    """Rotation about world z, applied after ``quaternion_wxyz``."""
    quaternion_wxyz: tuple[float, float, float, float] | None = None
    """Initial orientation of the object frame before the yaw."""
    articulation: int | None = None
    """Seed of a random pose for the articulated toys; ``None`` is the rest pose."""
    clutter: int | None = Field(None, ge=0)
    """Number of distractor objects; ``None`` uses the library default (4 for monkey_scene)."""
    seed: int = 0
    """Seed of the clutter layout and of the depth noise."""
    depth_noise_m: float = Field(DepthNoise().sigma_at_1m, ge=0.0)
    """Depth noise σ at 1 m (σ grows with depth²); 0 renders perfect depth."""
    width: int = Field(640, ge=16, le=4096)
    height: int = Field(480, ge=16, le=4096)
    mass_kg: float | None = Field(None, gt=0.0, allow_inf_nan=False)
    """A mesh object's mass, kg (default: :mod:`sparsedff.sim.meshes`' rule, 500 kg/m³ clamped
    to 0.05–1.5 kg); library objects have their own."""
    density: float | None = Field(None, gt=0.0, allow_inf_nan=False)
    """A mesh object's density, kg/m³, times its volume (not with ``mass_kg``)."""

    @model_validator(mode="after")
    def _mass_of_a_mesh(self) -> SceneRequest:
        if self.mass_kg is not None and self.density is not None:
            raise ValueError("give a mass or a density, not both")
        if (self.mass_kg is not None or self.density is not None) and not self.is_mesh:
            raise ValueError(f"a mass or density is for a mesh file; {self.object!r} has its own")
        return self

    @model_serializer(mode="wrap")
    def _without_default_mass(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        """No ``mass_kg`` / ``density`` keys when unset: the requests (and cache keys) of
        scenes made before they existed stay the same."""
        data = handler(self)
        for name in ("mass_kg", "density"):
            if data.get(name) is None:
                data.pop(name, None)
        return data

    @field_validator("quaternion_wxyz")
    @classmethod
    def _unit(cls, q: tuple[float, float, float, float] | None) -> tuple[float, float, float, float] | None:
        if q is None:
            return None
        n = float(np.linalg.norm(q))
        if not np.isfinite(n) or n < 1e-9:
            raise ValueError("quaternion must be finite and non-zero")
        return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)

    @property
    def is_mesh(self) -> bool:
        return self.object not in LIBRARY_NAMES


@dataclass
class Tabletop:
    """A compiled simulation of one request: the model, its state, and what is in it."""

    model: mujoco.MjModel
    data: mujoco.MjData
    asset: ObjectAsset
    clutter: list[ObjectAsset]
    settle_s: float


def load_asset(request: SceneRequest) -> tuple[ObjectAsset, float]:
    """The request's object asset and the scale still to apply to it in the builder."""
    if not request.is_mesh:
        return make_object(request.object), request.scale
    path = Path(local_path(request.object))
    if path.suffix.lower() not in MESH_SUFFIXES:
        names = ", ".join(LIBRARY_NAMES)
        raise InputError(request.object, f"not a library object ({names}) nor a .obj/.stl/.ply mesh")
    if not path.is_file():
        raise InputError(path, "mesh file does not exist")
    return load_mesh_object(path, request.scale, request.mass_kg, request.density), 1.0


def build(request: SceneRequest, rig: CameraRig, physics: builder.PhysicsConfig | None = None) -> Tabletop:
    """Compile the request's tabletop with the rig's cameras; the objects are placed, unsettled."""
    physics = physics or builder.PhysicsConfig()
    asset, scale = load_asset(request)
    quat = request.quaternion_wxyz or (1.0, 0.0, 0.0, 0.0)
    quat = tuple(quat_multiply_np(yaw_quat_np(request.yaw_deg), quat).tolist())
    xy = (0.0, 0.0) if request.position is None else request.position[:2]
    articulation = {}
    if request.articulation is not None:
        articulation = builder.draw_articulation(asset, OBJECT_PREFIX, request.articulation)

    spec = builder.new_spec(physics, builder.TableConfig(), (rig.width, rig.height))
    builder.add_object(spec, asset, OBJECT_PREFIX, builder.Placement(xy, quat, scale, articulation), physics)

    composition, clutter, rng = scene_extras(request)
    n_companions = len(composition.companions)
    rot = yaw_matrix_np(request.yaw_deg)[:2, :2]
    for i, companion in enumerate(composition.companions):
        pos = tuple(float(v) for v in np.asarray(xy) + rot @ np.asarray(companion.offset))
        yaw = tuple(yaw_quat_np(request.yaw_deg + companion.yaw_deg).tolist())
        builder.add_object(spec, clutter[i], f"clutter{i}", builder.Placement(pos, yaw), physics)
    footprint = _footprint_radius(asset) * scale
    spots = _clutter_positions(rng, xy, footprint, len(clutter) - n_companions)
    for i, (item, pos) in enumerate(zip(clutter[n_companions:], spots, strict=True), start=n_companions):
        yaw = tuple(yaw_quat_np(float(rng.uniform(0.0, 360.0))).tolist())
        builder.add_object(spec, item, f"clutter{i}", builder.Placement(pos, yaw), physics)

    add_cameras(spec, rig_cameras(rig), rig.fovy_deg)
    model = spec.compile()
    data = mujoco.MjData(model)
    for name, angle in articulation.items():
        data.qpos[model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)]] = angle
    builder.rest_on_table(model, data, OBJECT_PREFIX)
    root = model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{OBJECT_PREFIX}/root")]
    if request.position is not None:
        data.qpos[root + 2] = max(data.qpos[root + 2], request.position[2])
    data.qpos[root + 2] += composition.lift_m
    for i in range(len(clutter)):
        builder.rest_on_table(model, data, f"clutter{i}")
    return Tabletop(model, data, asset, clutter, settle_s=0.0)


def simulate(request: SceneRequest, rig: CameraRig | None = None) -> Tabletop:
    """Build the tabletop and let it come to rest."""
    rig = rig or CameraRig(width=request.width, height=request.height)
    table = build(request, rig)
    table.settle_s = builder.settle(table.model, table.data)
    return table


def composition_of(request: SceneRequest) -> Composition:
    """The library composition of the request's object (:data:`~sparsedff.sim.objects.COMPOSITIONS`;
    none for other objects and mesh files)."""
    return Composition() if request.is_mesh else COMPOSITIONS.get(request.object, Composition())


def extra_count(request: SceneRequest) -> int:
    """How many objects the scene holds besides its object (companions and clutter), without
    building them."""
    n_clutter = DEFAULT_CLUTTER.get(request.object, 0) if request.clutter is None else request.clutter
    return len(composition_of(request).companions) + n_clutter


def scene_extras(
    request: SceneRequest, make: Callable[[str], ObjectAsset] = make_object
) -> tuple[Composition, list[ObjectAsset], np.random.Generator]:
    """The objects a scene holds besides its object: the library composition's companions
    (built by ``make``, e.g. a cached :func:`~sparsedff.sim.objects.make_object`), then the
    random clutter, drawn from the generator of the scene's seed, which is returned for the
    clutter's placement."""
    composition = composition_of(request)
    rng = np.random.default_rng(request.seed)
    n_clutter = extra_count(request) - len(composition.companions)
    items = [make(c.object) for c in composition.companions] + [make_clutter(rng) for _ in range(n_clutter)]
    return composition, items, rng


def rebuild(gt: dict[str, Any]) -> Tabletop:
    """Recreate the settled simulation that produced a ``gt.json`` (already parsed)."""
    request = SceneRequest.model_validate(gt["request"])
    table = build(request, CameraRig(width=request.width, height=request.height))
    qpos = np.asarray(gt["qpos"], dtype=np.float64)
    if qpos.shape != table.data.qpos.shape:
        raise InputError("gt.json", "qpos does not match the rebuilt simulation")
    table.data.qpos[:] = qpos
    table.data.qvel[:] = 0.0
    mujoco.mj_forward(table.model, table.data)
    return table


def render_scene(request: SceneRequest, out: Path, rig: CameraRig | None = None, shadows: bool = True) -> dict[str, Any]:
    """Simulate, render and write a scene directory with its ground truth; returns gt.json's content.

    Raises:
        InputError: before any work, when ``out`` holds something else than an earlier scene
            (:data:`sparsedff.scene.io.SCENE_OUTPUT`) or cannot be written.
    """
    claim_directory(out, SCENE_OUTPUT)
    rig = rig or CameraRig(width=request.width, height=request.height)
    t0 = time.perf_counter()
    table = simulate(request, rig)
    t_sim = time.perf_counter() - t0
    model, data = table.model, table.data
    cameras = rig_cameras(rig)
    object_geoms = builder.geoms_of(model, OBJECT_PREFIX, builder.VISUAL_GROUP)
    body_names = [b.name for b in table.asset.bodies]
    part_lut, body_lut = _label_tables(model, object_geoms, body_names)
    noise = DepthNoise(sigma_at_1m=request.depth_noise_m)
    rng = np.random.default_rng([request.seed, 1])

    views, parts, bodies, render_s = [], [], [], []
    with ViewRenderer(model, rig.width, rig.height, shadows=shadows) as renderer:
        for cam in cameras:
            t = time.perf_counter()
            rendered = renderer.render(data, cam.name)
            render_s.append(time.perf_counter() - t)
            depth = noise.apply(rendered.depth_m, rng)
            views.append(
                RGBDView(
                    name=cam.name,
                    color=rendered.color,
                    depth_m=depth,
                    K=cam.K,
                    cam_to_world=cam.cam_to_world,
                    mask=np.isin(rendered.geom, object_geoms),
                )
            )
            parts.append(part_lut[rendered.geom + 1])
            bodies.append(body_lut[rendered.geom + 1])

    gt = _ground_truth(request, table, body_names, cameras, t_sim, render_s)
    scene = Scene(views=tuple(views), workspace=WORKSPACE, depth_unit_m=0.001)
    _write(scene, gt, parts, bodies, Path(out))
    return gt


def _write(scene: Scene, gt: dict[str, Any], parts: list[np.ndarray], bodies: list[np.ndarray], out: Path) -> None:
    """Write the scene with gt.json and the label images, all in one atomic directory write."""
    extra = {"gt.json": json.dumps(gt, indent=1).encode()}
    for view, part, body in zip(gt["views"], parts, bodies, strict=True):
        extra[view["part_labels"]] = _png_bytes(part)
        extra[view["body_labels"]] = _png_bytes(body)
    write_scene(scene, out, extra_files=extra)


def _png_bytes(image: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG")
    return buffer.getvalue()


def _label_tables(model: mujoco.MjModel, object_geoms: list[int], body_names: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Lookup tables from ``geom id + 1`` to part index and to ``1 + body index`` (0 = not the object)."""
    part = np.zeros(model.ngeom + 1, dtype=np.uint8)
    body = np.zeros(model.ngeom + 1, dtype=np.uint8)
    for g in object_geoms:
        part[g + 1] = builder.part_label_of_geom(model, g)
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, model.geom_bodyid[g])
        body[g + 1] = 1 + body_names.index(name.split("/", 1)[1])
    return part, body


def _ground_truth(
    request: SceneRequest,
    table: Tabletop,
    body_names: list[str],
    cameras: list,
    t_sim: float,
    render_s: list[float],
) -> dict[str, Any]:
    model, data = table.model, table.data

    def pose(prefix: str, name: str) -> list[list[float]]:
        bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{prefix}/{name}")
        return builder.body_pose(data, bid).tolist()

    joints = builder.joint_names(table.asset, OBJECT_PREFIX)
    joint_values = {
        n: float(data.qpos[model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)]]) for n in joints
    }
    return {
        "format": GT_FORMAT,
        "software": {"sparsedff": __version__, "mujoco": mujoco.__version__},
        "request": request.model_dump(mode="json"),
        "object": {
            "name": table.asset.name,
            "source": "mesh" if request.is_mesh else "library",
            "path": str(Path(request.object).resolve()) if request.is_mesh else None,
            "category": table.asset.category,
            "scale": request.scale,
            "mass_kg": float(sum(model.body_mass[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{OBJECT_PREFIX}/{n}")]
                                 for n in body_names)),
            "world_from_object": pose(OBJECT_PREFIX, body_names[0]),
            "articulation_seed": request.articulation,
            "joint_values": joint_values,
            "bodies": [{"name": n, "world_from_body": pose(OBJECT_PREFIX, n)} for n in body_names],
        },
        "clutter": [
            {"name": c.name, "world_from_object": pose(f"clutter{i}", c.bodies[0].name)}
            for i, c in enumerate(table.clutter)
        ],
        "seed": request.seed,
        "qpos": data.qpos.tolist(),
        "settle_s": table.settle_s,
        "part_vocabulary": list(PART_VOCABULARY),
        "views": [
            {"name": c.name, "part_labels": f"gt/{c.name}_parts.png", "body_labels": f"gt/{c.name}_bodies.png"}
            for c in cameras
        ],
        "timing_s": {"simulate": t_sim, "render_per_view": render_s},
    }


def _footprint_radius(asset: ObjectAsset) -> float:
    """Largest horizontal distance of any visual vertex from the object's z axis (rest pose)."""
    r = 0.0
    for body in asset.bodies:
        offset = np.asarray(body.pos)[:2]
        for part in body.visuals:
            r = max(r, float(np.linalg.norm(part.vertices[:, :2] + offset, axis=1).max()))
    return r


def _clutter_positions(rng: np.random.Generator, centre: tuple[float, float], footprint: float, n: int) -> list[tuple[float, float]]:
    """Spots on a ring around the object, at least 9 cm apart and inside the workspace."""
    out: list[tuple[float, float]] = []
    lim = min(abs(v) for v in WORKSPACE.min[:2] + WORKSPACE.max[:2]) - 0.05
    for _ in range(200 * max(n, 1)):
        if len(out) == n:
            break
        radius = footprint + 0.06 + rng.uniform(0.0, 0.08)
        angle = rng.uniform(0.0, 2 * np.pi)
        p = (centre[0] + radius * np.cos(angle), centre[1] + radius * np.sin(angle))
        if max(abs(p[0]), abs(p[1])) > lim:
            continue
        if all(np.hypot(p[0] - q[0], p[1] - q[1]) > 0.09 for q in out):
            out.append(p)
    if len(out) < n:
        raise InputError("--clutter", f"no room for {n} clutter objects around the object")
    return out
