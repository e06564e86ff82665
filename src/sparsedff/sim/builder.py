"""Assemble a MuJoCo tabletop from :class:`~sparsedff.sim.assets.ObjectAsset` descriptions.

World frame: metres, z up, the table top is the plane z = 0 and the workspace is centred on the
origin. Each placed object gets a free root joint; articulated toys get soft hinge joints whose
spring reference holds their drawn pose while they settle.

Geom groups: visual meshes are group 1 (rendered, no contacts), collision shapes are group 3
(contacts, hidden from the cameras). Geom names are ``<object>/<body>/<part or col>#i``.

Physics parameters follow the feasibility study in DESIGN §6.1: elliptic friction cones with
impratio 10, friction (1, 0.005, 0.0001), contact solref (0.005, 1). They are the same for every
object and every method; see :class:`PhysicsConfig`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import mujoco
import numpy as np
from scipy.spatial import ConvexHull

from sparsedff.sim.assets import (
    PART_VOCABULARY,
    BodyRegion,
    BodySpec,
    CollisionShape,
    JointSpec,
    ObjectAsset,
    VisualPart,
)
from sparsedff.sim.objects.geometry import smooth_vertex_normals
from sparsedff.transforms import quat_multiply_np

VISUAL_GROUP = 1
COLLISION_GROUP = 3

_GEOM_TYPES = {
    "box": mujoco.mjtGeom.mjGEOM_BOX,
    "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
    "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
    "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
    "ellipsoid": mujoco.mjtGeom.mjGEOM_ELLIPSOID,
    "mesh": mujoco.mjtGeom.mjGEOM_MESH,
}


@dataclass(frozen=True)
class PhysicsConfig:
    """Simulation settings shared by every scene, object and method (DESIGN §6.1)."""

    timestep: float = 0.002
    """Integrator step, seconds."""
    impratio: float = 10.0
    """Ratio of frictional to normal constraint impedance (elliptic cones)."""
    friction: tuple[float, float, float] = (1.0, 0.005, 0.0001)
    """Sliding, torsional and rolling friction of the table and of every object."""
    solref: tuple[float, float] = (0.005, 1.0)
    """Contact time constant and damping ratio; keeps penetration near a millimetre."""
    condim: int = 4
    """Contact dimensionality: normal, two tangential and torsional friction."""


@dataclass(frozen=True)
class TableConfig:
    """The table: a box whose top face is z = 0."""

    size_xy: tuple[float, float] = (1.0, 1.0)
    """Table top extent in x and y, metres (the paper's tables are 1 × 1 and 1 × 1.2 m)."""
    thickness: float = 0.04
    rgba: tuple[float, float, float, float] = (0.62, 0.58, 0.52, 1.0)


@dataclass(frozen=True)
class Placement:
    """Where an object goes before it settles.

    Attributes:
        xy: position of the object frame's origin on the table, metres.
        quat_wxyz: orientation of the object frame in the world.
        scale: uniform scale of the asset.
        articulation: hinge angles by joint name (articulated toys), radians.
    """

    xy: tuple[float, float] = (0.0, 0.0)
    quat_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    scale: float = 1.0
    articulation: dict[str, float] = field(default_factory=dict)


def scale_asset(asset: ObjectAsset, s: float) -> ObjectAsset:
    """Uniformly scale every length of an asset by ``s`` and its masses by ``s³``."""
    if s == 1.0:
        return asset

    def shape(c: CollisionShape) -> CollisionShape:
        verts = None if c.vertices is None else c.vertices * s
        return replace(c, size=tuple(v * s for v in c.size), pos=_mul3(c.pos, s), vertices=verts)

    def body(b: BodySpec) -> BodySpec:
        return replace(
            b,
            pos=_mul3(b.pos, s),
            mass=b.mass * s**3,
            visuals=tuple(replace(v, vertices=v.vertices * s) for v in b.visuals),
            collisions=tuple(shape(c) for c in b.collisions),
        )

    def region(r: BodyRegion) -> BodyRegion:
        return replace(r, centre=_mul3(r.centre, s), radius=None if r.radius is None else r.radius * s)

    return replace(asset, bodies=tuple(body(b) for b in asset.bodies), regions=tuple(region(r) for r in asset.regions))


def joint_names(asset: ObjectAsset, prefix: str) -> list[str]:
    """Names of the hinge joints :func:`add_object` creates, in creation order."""
    names = []
    for body in asset.bodies[1:]:
        assert body.joint is not None
        names += [f"{prefix}/{body.name}/h{i}" for i in range(len(body.joint.axes))]
    return names


def draw_articulation(asset: ObjectAsset, prefix: str, seed: int, spread: float = 0.7) -> dict[str, float]:
    """A random pose of an articulated asset: each hinge uniform in ``spread`` × its range."""
    rng = np.random.default_rng(seed)
    pose: dict[str, float] = {}
    for body in asset.bodies[1:]:
        assert body.joint is not None
        lo, hi = body.joint.range_rad
        for i in range(len(body.joint.axes)):
            pose[f"{prefix}/{body.name}/h{i}"] = float(rng.uniform(spread * lo, spread * hi))
    return pose


def new_spec(physics: PhysicsConfig, table: TableConfig, offscreen: tuple[int, int]) -> mujoco.MjSpec:
    """An empty world with the table, lights and physics options set.

    Args:
        offscreen: (width, height) of the largest image that will be rendered.
    """
    spec = mujoco.MjSpec()
    spec.modelname = "sparsedff_tabletop"
    spec.compiler.degree = False
    spec.option.timestep = physics.timestep
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = physics.impratio
    spec.visual.global_.offwidth = max(offscreen[0], 640)
    spec.visual.global_.offheight = max(offscreen[1], 480)
    spec.stat.extent = 2.0
    spec.stat.center = [0.0, 0.0, 0.2]
    spec.visual.map.znear = 0.02  # × extent = 4 cm near plane
    spec.visual.map.zfar = 3.0  # × extent = 6 m far plane
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.25, 0.25, 0.25]
    spec.visual.headlight.specular = [0.0, 0.0, 0.0]
    spec.visual.quality.shadowsize = 2048

    hx, hy = table.size_xy[0] / 2, table.size_xy[1] / 2
    table_body = spec.worldbody.add_body(name="table", pos=[0, 0, -table.thickness / 2])
    table_body.add_geom(
        name="table/top",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[hx, hy, table.thickness / 2],
        rgba=list(table.rgba),
        friction=list(physics.friction),
        solref=list(physics.solref),
        condim=physics.condim,
        contype=1,
        conaffinity=1,
    )
    spec.worldbody.add_light(
        name="key", pos=[0.3, -0.4, 1.6], dir=[-0.18, 0.25, -1.0], diffuse=[0.6, 0.6, 0.6],
        castshadow=True,
    )
    spec.worldbody.add_light(
        name="fill", pos=[-0.6, 0.5, 1.2], dir=[0.5, -0.4, -1.0], diffuse=[0.25, 0.25, 0.25],
        castshadow=False,
    )
    return spec


def add_object(
    spec: mujoco.MjSpec,
    asset: ObjectAsset,
    prefix: str,
    placement: Placement,
    physics: PhysicsConfig,
) -> None:
    """Add a scaled, placed copy of ``asset`` to ``spec`` under names starting ``prefix/``.

    The root body starts at ``placement.xy`` with z = 0; :func:`rest_on_table` lifts it so its
    lowest visual point touches the table before settling.
    """
    asset = scale_asset(asset, placement.scale)
    bodies: dict[str, mujoco.MjsBody] = {}
    textures: dict[int, str] = {}
    for spec_body in asset.bodies:
        if spec_body.parent is None:
            mj_body = spec.worldbody.add_body(
                name=f"{prefix}/{spec_body.name}",
                pos=[placement.xy[0], placement.xy[1], 0.0],
                quat=quat_multiply_np(placement.quat_wxyz, spec_body.quat).tolist(),
            )
            mj_body.add_freejoint(name=f"{prefix}/root")
        else:
            mj_body = bodies[spec_body.parent].add_body(
                name=f"{prefix}/{spec_body.name}", pos=list(spec_body.pos), quat=list(spec_body.quat)
            )
            assert spec_body.joint is not None
            _add_hinges(mj_body, spec_body.joint, f"{prefix}/{spec_body.name}", placement.articulation)
        if spec_body.parent is None and spec_body.pos != (0.0, 0.0, 0.0):
            raise ValueError("the root body must sit at the object origin")
        bodies[spec_body.name] = mj_body
        _add_visuals(spec, mj_body, spec_body.visuals, f"{prefix}/{spec_body.name}", textures)
        _add_collisions(spec, mj_body, spec_body, f"{prefix}/{spec_body.name}", asset.friction, physics)


def rest_on_table(model: mujoco.MjModel, data: mujoco.MjData, prefix: str, clearance: float = 0.002) -> None:
    """Shift object ``prefix``'s free root in z so its lowest visual vertex is ``clearance`` above z = 0."""
    mujoco.mj_forward(model, data)
    lowest = np.inf
    for g in geoms_of(model, prefix, VISUAL_GROUP):
        mesh = model.geom_dataid[g]
        start, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
        verts = model.mesh_vert[start : start + count]
        z = data.geom_xpos[g, 2] + verts @ data.geom_xmat[g].reshape(3, 3)[2]
        lowest = min(lowest, float(z.min()))
    root = model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{prefix}/root")]
    data.qpos[root + 2] += clearance - lowest
    mujoco.mj_forward(model, data)


def settle(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    max_s: float = 4.0,
    still_s: float = 0.3,
    linear_mps: float = 2e-3,
    angular_radps: float = 2e-2,
) -> float:
    """Step until every object is still for ``still_s`` seconds, then zero the velocities.

    Still means free-joint translation below ``linear_mps`` and every rotation (free-joint
    angular velocity, hinge rates) below ``angular_radps``; 0.02 rad/s moves a point 5 cm from
    its joint by 1 mm/s. Returns the simulated time it took, seconds (``max_s`` if the scene
    never came to rest).
    """
    linear = np.zeros(model.nv, dtype=bool)
    for j in np.flatnonzero(model.jnt_type == mujoco.mjtJoint.mjJNT_FREE):
        linear[model.jnt_dofadr[j] : model.jnt_dofadr[j] + 3] = True
    limit = np.where(linear, linear_mps, angular_radps)
    steps_still = 0
    need = int(round(still_s / model.opt.timestep))
    elapsed = max_s
    for step in range(int(round(max_s / model.opt.timestep))):
        mujoco.mj_step(model, data)
        steps_still = steps_still + 1 if np.all(np.abs(data.qvel) < limit) else 0
        if steps_still >= need:
            elapsed = (step + 1) * model.opt.timestep
            break
    data.qvel[:] = 0.0
    mujoco.mj_forward(model, data)
    return elapsed


def geoms_of(model: mujoco.MjModel, prefix: str, group: int | None = None) -> list[int]:
    """Ids of the geoms named ``prefix/...`` (optionally only of one geom group)."""
    out = []
    for g in range(model.ngeom):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
        if name.startswith(prefix + "/") and (group is None or model.geom_group[g] == group):
            out.append(g)
    return out


def part_label_of_geom(model: mujoco.MjModel, geom: int) -> int:
    """Index into :data:`PART_VOCABULARY` of a visual geom named ``.../<label>#i`` (else 0)."""
    name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, geom) or ""
    label = name.rsplit("/", 1)[-1].split("#", 1)[0]
    return PART_VOCABULARY.index(label) if label in PART_VOCABULARY else 0


def body_pose(data: mujoco.MjData, body: int) -> np.ndarray:
    """(4, 4) world-from-body transform of a body."""
    T = np.eye(4)
    T[:3, :3] = data.xmat[body].reshape(3, 3)
    T[:3, 3] = data.xpos[body]
    return T


def _add_hinges(body: mujoco.MjsBody, joint: JointSpec, name: str, pose: dict[str, float]) -> None:
    for i, axis in enumerate(joint.axes):
        jname = f"{name}/h{i}"
        angle = pose.get(jname, 0.0)
        body.add_joint(
            name=jname,
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=list(axis),
            range=list(joint.range_rad),
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
            stiffness=joint.stiffness,
            damping=joint.damping,
            springref=angle,
            ref=0.0,
        )


def _add_visuals(
    spec: mujoco.MjSpec,
    body: mujoco.MjsBody,
    parts: tuple[VisualPart, ...],
    name: str,
    textures: dict[int, str],
) -> None:
    """Add one textured mesh geom per part; ``textures`` maps ``id(array)`` to a texture
    already in the spec, so parts sharing an image share one MuJoCo texture."""
    for i, part in enumerate(parts):
        key = f"{name}/{part.label}#{i}"
        mesh = spec.add_mesh(name=key)
        # Visual parts may be open surfaces (a box's printed face); they carry no mass.
        mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
        mesh.uservert = part.vertices.astype(np.float32).ravel().tolist()
        mesh.userface = part.faces.astype(np.int32).ravel().tolist()
        # Smooth normals shared across texture seams (duplicated vertices) avoid shading creases.
        mesh.usernormal = smooth_vertex_normals(part.vertices, part.faces).astype(np.float32).ravel().tolist()
        material = spec.add_material(name=key, rgba=list(part.rgba), specular=0.15, shininess=0.2)
        if part.texture is not None and part.uv is not None:
            mesh.usertexcoord = part.uv.astype(np.float32).ravel().tolist()
            if id(part.texture) not in textures:
                h, w = part.texture.shape[:2]
                tex = spec.add_texture(name=key, type=mujoco.mjtTexture.mjTEXTURE_2D, width=w, height=h, nchannel=3)
                # MuJoCo puts texture row 0 at v = 0; VisualPart's row 0 is the top (v = 1).
                tex.data = np.ascontiguousarray(part.texture[::-1], dtype=np.uint8).tobytes()
                textures[id(part.texture)] = key
            material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = textures[id(part.texture)]
        body.add_geom(
            name=key,
            type=mujoco.mjtGeom.mjGEOM_MESH,
            meshname=key,
            material=key,
            group=VISUAL_GROUP,
            contype=0,
            conaffinity=0,
            density=0.0,
        )


def _add_collisions(
    spec: mujoco.MjSpec,
    body: mujoco.MjsBody,
    spec_body: BodySpec,
    name: str,
    friction: tuple[float, float, float],
    physics: PhysicsConfig,
) -> None:
    volumes = np.array([_shape_volume(c) for c in spec_body.collisions])
    masses = spec_body.mass * volumes / volumes.sum()
    for i, (shape, mass) in enumerate(zip(spec_body.collisions, masses, strict=True)):
        key = f"{name}/col#{i}"
        kwargs = {}
        if shape.kind == "mesh":
            mesh = spec.add_mesh(name=key)
            mesh.uservert = np.asarray(shape.vertices, np.float32).ravel().tolist()
            kwargs["meshname"] = key
        size = list(shape.size) + [0.0] * (3 - len(shape.size))
        body.add_geom(
            name=key,
            type=_GEOM_TYPES[shape.kind],
            size=size,
            pos=list(shape.pos),
            quat=list(shape.quat),
            group=COLLISION_GROUP,
            contype=1,
            conaffinity=1,
            condim=physics.condim,
            friction=list(friction),
            solref=list(physics.solref),
            mass=float(mass),
            rgba=[0.8, 0.3, 0.3, 0.5],
            **kwargs,
        )


def _shape_volume(c: CollisionShape) -> float:
    s = c.size
    if c.kind == "box":
        return 8 * s[0] * s[1] * s[2]
    if c.kind == "sphere":
        return 4 / 3 * np.pi * s[0] ** 3
    if c.kind == "capsule":
        return np.pi * s[0] ** 2 * 2 * s[1] + 4 / 3 * np.pi * s[0] ** 3
    if c.kind == "cylinder":
        return np.pi * s[0] ** 2 * 2 * s[1]
    if c.kind == "ellipsoid":
        return 4 / 3 * np.pi * s[0] * s[1] * s[2]
    assert c.vertices is not None
    return float(ConvexHull(c.vertices).volume)


def _mul3(v: tuple[float, float, float], s: float) -> tuple[float, float, float]:
    return (v[0] * s, v[1] * s, v[2] * s)
