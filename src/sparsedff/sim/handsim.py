"""The hand mounted in a scene's simulation: what the lift test (:mod:`sparsedff.sim.grasp`)
and the touch test (:mod:`sparsedff.sim.touch`) execute poses on.

Mounting (DESIGN §6.1): the hand's root body and everything below it are attached from the
hand's MJCF with :meth:`mujoco.MjsFrame.attach_body` under the prefix ``hand/``. The root
body's own joints (e.g. a Shadow Hand wrist joint) and the actuators and tendons on them are
removed, so the palm is at the root pose exactly as in the optimiser's kinematics. The palm
gets a free joint and is welded to a mocap body, which the protocol moves. Finger actuators
become position servos of gain ``finger_kp`` (or the description's ``actuation.kp``) whose
control range is the joint range. Collision geoms the hand model leaves out
(``collision.exclude_geoms``) are disabled; a colliding mesh stays a mesh (MuJoCo collides its
convex hull; the optimiser uses its fitted primitive). The hand's contacts use the scene's
friction and solref (:class:`~sparsedff.sim.builder.PhysicsConfig`).

Also here: the motion helpers both protocols share (minimum-jerk profiles, the pre-pose, one
phase of the protocol, pictures of the phases) and the reader of a scene's ``gt.json``.

Frames: ``T_world_palm`` is the pose file's ``wrist`` (DESIGN §3.3), metres, world frame
(z up, table top z = 0).
"""

from __future__ import annotations

import functools
import json
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import mujoco
import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict
from scipy.spatial import cKDTree

from sparsedff.errors import InputError
from sparsedff.hand.hands import load_hand
from sparsedff.hand.model import HandModel
from sparsedff.hand.pose import HandPose
from sparsedff.sim import builder
from sparsedff.sim.assets import ObjectAsset, VisualPart
from sparsedff.sim.grasp_config import GraspConfig
from sparsedff.sim.objects import make_object
from sparsedff.sim.tabletop import GT_FORMAT, OBJECT_PREFIX, SceneRequest, load_asset, scene_extras, simulate
from sparsedff.transforms import matrix_to_quat_np

FloatArray = npt.NDArray[np.float64]

T = TypeVar("T")


#: Name prefix of everything the hand brings into the scene.
HAND_PREFIX = "hand/"


#: The mocap body the hand's root is welded to.
MOCAP_BODY = "hand_target"


TABLE_GEOM = "table/top"


#: The size/option fields of a spec that :meth:`~mujoco.MjSpec.attach` compares; the
#: child's values are replaced by the parent's (the parent keeps its own anyway).
_ATTACH_SIZE_FIELDS = (
    "njmax",
    "nconmax",
    "nuser_body",
    "nuser_jnt",
    "nuser_geom",
    "nuser_site",
    "nuser_cam",
    "nuser_tendon",
    "nuser_actuator",
    "nuser_sensor",
)


_ATTACH_OPTION_FIELDS = ("iterations", "noslip_iterations", "ls_iterations", "tolerance", "timestep")


class Contact(BaseModel):
    """Contacts between one hand geom and one part of something else, summed.

    ``other`` is ``"object"``, ``"table"`` or ``"clutter<i>"``; for the object, ``body`` is the
    object body (``body`` for rigid objects, ``torso``, ``head``, ... for toys) and ``part``
    the semantic label (:data:`~sparsedff.sim.assets.PART_VOCABULARY`) of the visual surface
    nearest to the contact points.
    """

    model_config = ConfigDict(frozen=True)

    hand_geom: str
    hand_link: str
    other: str
    body: str | None = None
    part: str | None = None
    count: int
    normal_force_n: float
    max_depth_m: float


@dataclass
class GraspSim:
    """A compiled scene with the hand mounted, ready for trials (:func:`run_trial`).

    Attributes:
        model, data: the MuJoCo model and its state.
        hand: the hand model (joint names, limits, couplings).
        request: the scene request from ``gt.json``.
        asset: the object's asset, as simulated (scaled).
        scene_qpos: (n,) the settled scene state from ``gt.json`` (object, clutter), the first
            ``n`` entries of ``data.qpos``.
        object_geoms, hand_geoms: collision geom ids.
        table_geom: the table top's geom id.
        object_root: body id of the object's root body.
        hand_root: body id of the hand's root body (``hand/palm``).
        mocap: mocap index of :data:`MOCAP_BODY`.
        hand_free_qpos: qpos address of the hand's free joint.
        joint_qpos: (J,) qpos address of each joint of ``hand.joint_names``.
        joint_actuator: (J,) actuator id driving each joint (−1 if none).
        config: the protocol it was built for (``finger_kp`` and ``weld_solref`` are compiled
            into the model).
        physics: the physics settings it was built with.
        build_s: seconds it took to build and compile.
    """

    model: mujoco.MjModel
    data: mujoco.MjData
    hand: HandModel
    request: SceneRequest
    asset: ObjectAsset
    scene_qpos: FloatArray
    object_geoms: npt.NDArray[np.int64]
    hand_geoms: npt.NDArray[np.int64]
    table_geom: int
    object_root: int
    hand_root: int
    mocap: int
    hand_free_qpos: int
    joint_qpos: npt.NDArray[np.int64]
    joint_actuator: npt.NDArray[np.int64]
    config: GraspConfig
    physics: builder.PhysicsConfig
    build_s: float
    _parts: dict[int, tuple[cKDTree, list[str]]] = field(default_factory=dict, repr=False)
    _geom_kind: dict[int, tuple[str, str | None]] = field(default_factory=dict, repr=False)

    # ------------------------------------------------------------------ state

    def reset(self) -> None:
        """Back to the settled scene, the hand where the model put it, time 0."""
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[: len(self.scene_qpos)] = self.scene_qpos

    def place_hand(self, position: FloatArray, rotation: FloatArray, q: FloatArray) -> None:
        """Put the palm at ``T_world_palm = (rotation, position)`` (mocap too), joints at ``q``.

        Sets the servo targets to ``q`` and runs ``mj_forward``.
        """
        quat = matrix_to_quat_np(rotation)
        a = self.hand_free_qpos
        self.data.qpos[a : a + 3] = position
        self.data.qpos[a + 3 : a + 7] = quat
        self.data.qpos[self.joint_qpos] = q
        self.data.mocap_pos[self.mocap] = position
        self.data.mocap_quat[self.mocap] = quat
        self.set_targets(q)
        mujoco.mj_forward(self.model, self.data)

    def set_palm_target(self, position: FloatArray) -> None:
        """Move the mocap body (the palm follows through the weld) to a world position."""
        self.data.mocap_pos[self.mocap] = position

    def set_targets(self, q: FloatArray) -> None:
        """Servo targets of the hand joints ``(J,)`` (joints without an actuator are skipped)."""
        has = self.joint_actuator >= 0
        self.data.ctrl[self.joint_actuator[has]] = q[has]

    def hand_joints(self) -> FloatArray:
        """(J,) the hand's current joint values."""
        return self.data.qpos[self.joint_qpos].copy()

    def palm_pose(self) -> tuple[FloatArray, FloatArray]:
        """Current ``T_world_palm`` as (position (3,), rotation (3, 3))."""
        b = self.hand_root
        return self.data.xpos[b].copy(), self.data.xmat[b].reshape(3, 3).copy()

    def object_centre(self) -> FloatArray:
        """(3,) the object's centre of mass (all its bodies), world frame."""
        return self.data.subtree_com[self.object_root].copy()

    # ------------------------------------------------------------------ geometry queries

    def penetration(self) -> tuple[float, float]:
        """Deepest hand penetration into (the object, the table) in the current state, metres.

        Read from the contacts of the last ``mj_forward``/``mj_step`` (0 where none).
        """
        obj, table = 0.0, 0.0
        hand = set(self.hand_geoms.tolist())
        objects = set(self.object_geoms.tolist())
        for c in self.data.contact[: self.data.ncon]:
            g1, g2 = int(c.geom1), int(c.geom2)
            if g1 in hand:
                other = g2
            elif g2 in hand:
                other = g1
            else:
                continue
            depth = max(0.0, -float(c.dist))
            if other in objects:
                obj = max(obj, depth)
            elif other == self.table_geom:
                table = max(table, depth)
        return obj, table

    def table_distance(self) -> float:
        """Smallest distance between the object's collision geoms and the table, metres.

        Exact up to 1 cm; anything farther reads as 0.01.
        """
        distmax = 0.01
        best = distmax
        for g in self.object_geoms:
            best = min(best, mujoco.mj_geomDistance(self.model, self.data, int(g), self.table_geom, distmax, None))
        return float(best)

    def hand_contacts(self) -> Iterator[tuple[int, Any, int, int]]:
        """The current contacts between a hand geom and anything but the hand, as
        ``(index into data.contact, the contact, hand geom, other geom)``."""
        hand = set(self.hand_geoms.tolist())
        for i in range(self.data.ncon):
            c = self.data.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            if (g1 in hand) != (g2 in hand):
                yield (i, c, g1, g2) if g1 in hand else (i, c, g2, g1)

    def contacts(self) -> list[Contact]:
        """The hand's current contacts with everything but itself, grouped by hand geom and
        what it touches."""
        groups: dict[tuple[str, str, str, str | None, str | None], list[float]] = {}
        force = np.zeros(6)
        for i, c, hg, og in self.hand_contacts():
            other, body = self.geom_kind(og)
            part = self._part_at(og, np.asarray(c.pos)) if other == "object" else None
            mujoco.mj_contactForce(self.model, self.data, i, force)
            hname = self.model.geom(hg).name.removeprefix(HAND_PREFIX)
            link = self.model.body(self.model.geom_bodyid[hg]).name.removeprefix(HAND_PREFIX)
            entry = groups.setdefault((hname, link, other, body, part), [0, 0.0, 0.0])
            entry[0] += 1
            entry[1] += float(force[0])
            entry[2] = max(entry[2], max(0.0, -float(c.dist)))
        return [
            Contact(hand_geom=k[0], hand_link=k[1], other=k[2], body=k[3], part=k[4], count=int(v[0]),
                    normal_force_n=v[1], max_depth_m=v[2])
            for k, v in sorted(groups.items(), key=lambda kv: tuple(str(x) for x in kv[0]))
        ]

    def geom_kind(self, g: int) -> tuple[str, str | None]:
        """(``"object"``, body) / (``"table"``, None) / (``"clutter<i>"``, body) of a geom."""
        found = self._geom_kind.get(g)
        if found is None:
            if g == self.table_geom:
                found = ("table", None)
            else:
                prefix, _, body = self.model.body(self.model.geom_bodyid[g]).name.partition("/")
                found = (prefix or "world", body or None)
            self._geom_kind[g] = found
        return found

    def _part_at(self, geom: int, point: FloatArray) -> str | None:
        """Label of the object's visual surface nearest to a world point on geom's body."""
        b = int(self.model.geom_bodyid[geom])
        if b not in self._parts:
            name = self.model.body(b).name.partition("/")[2]
            body = next((x for x in self.asset.bodies if x.name == name), None)
            if body is None or not body.visuals:
                return None
            points, labels = _labelled_samples(body.visuals)
            self._parts[b] = (cKDTree(points), labels)
        tree, labels = self._parts[b]
        local = self.data.xmat[b].reshape(3, 3).T @ (point - self.data.xpos[b])
        return labels[int(tree.query(local)[1])]


def sample_triangles(
    triangles: FloatArray, n: int, rng: np.random.Generator, weights: FloatArray | None = None
) -> tuple[FloatArray, npt.NDArray[np.int64]]:
    """``n`` random points on (F, 3, 3) triangles → points (n, 3) and the face of each (n,).

    Faces are drawn in proportion to ``weights`` (default: their areas), points uniformly
    within each face.
    """
    edges1, edges2 = triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]
    if weights is None:
        weights = 0.5 * np.linalg.norm(np.cross(edges1, edges2), axis=1)
    face = rng.choice(len(triangles), size=n, p=weights / weights.sum())
    u, v = rng.random((2, n))
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    return triangles[face, 0] + u[:, None] * edges1[face] + v[:, None] * edges2[face], face


def _labelled_samples(visuals: Sequence[VisualPart], spacing_m: float = 0.004) -> tuple[FloatArray, list[str]]:
    """Each part's vertices plus area-uniform samples about ``spacing_m`` apart, with the
    part label of each point (so the nearest point's label is right on large flat faces)."""
    rng = np.random.default_rng(0)
    points, labels = [], []
    for part in visuals:
        tri = part.vertices[part.faces]
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        n = int(min(20000, area.sum() / spacing_m**2))
        samples = sample_triangles(tri, n, rng)[0] if n > 0 else np.zeros((0, 3))
        points += [part.vertices, samples]
        labels += [part.label] * (len(part.vertices) + n)
    return np.concatenate(points), labels


def mount_hand(spec: mujoco.MjSpec, hand: HandModel, config: GraspConfig, physics: builder.PhysicsConfig) -> None:
    """Attach ``hand`` (its MJCF ``hand.source``, root body and below) to ``spec``, driven by a mocap weld.

    After compiling, the hand's free joint is the first joint named ``hand/...``; every hand
    name is prefixed with :data:`HAND_PREFIX`. See the module docstring for what is changed.
    """
    path = Path(hand.source)
    if not path.is_file():
        raise InputError(hand.source, "the hand's MJCF file is needed to simulate it")
    child = mujoco.MjSpec.from_file(str(path))
    m = hand.mj_model
    root = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, hand.root_body)
    root_joints = {m.joint(j).name for j in range(m.njnt) if int(m.jnt_bodyid[j]) == root}
    for actuator in list(child.actuators):
        if actuator.target in root_joints:
            child.delete(actuator)
    for t in range(m.ntendon):
        wraps = range(int(m.tendon_adr[t]), int(m.tendon_adr[t] + m.tendon_num[t]))
        if any(int(m.wrap_type[w]) == int(mujoco.mjtWrap.mjWRAP_JOINT) and m.joint(int(m.wrap_objid[w])).name in root_joints for w in wraps):
            child.delete(child.tendon(m.tendon(t).name))
    for sensor in list(child.sensors):
        child.delete(sensor)
    for name in root_joints:
        child.delete(child.joint(name))
    for key in _ATTACH_SIZE_FIELDS:
        setattr(child, key, getattr(spec, key))
    for key in _ATTACH_OPTION_FIELDS:
        setattr(child.option, key, getattr(spec.option, key))

    frame = spec.worldbody.add_frame()
    palm = frame.attach_body(child.body(hand.root_body), HAND_PREFIX, "")
    palm.pos = [0.0, 0.0, 0.0]
    palm.quat = [1.0, 0.0, 0.0, 0.0]
    palm.add_freejoint(name=f"{HAND_PREFIX}root")

    primitives = set(hand.primitives.names)
    for geom in spec.geoms:
        if not geom.name.startswith(HAND_PREFIX) or (geom.contype == 0 and geom.conaffinity == 0):
            continue
        if geom.name.removeprefix(HAND_PREFIX) in primitives:
            geom.friction = list(physics.friction)
            geom.solref = list(physics.solref)
        else:
            geom.contype, geom.conaffinity = 0, 0
    limits = {j.name: (j.lower, j.upper) for j in hand.joints}
    kp = config.finger_kp if hand.actuation.kp is None else hand.actuation.kp
    for actuator in spec.actuators:
        joint = actuator.target.removeprefix(HAND_PREFIX)
        if not actuator.name.startswith(HAND_PREFIX) or joint not in limits:
            continue
        actuator.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        actuator.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        actuator.gainprm[0] = kp
        actuator.biasprm[:3] = [0.0, -kp, 0.0]
        actuator.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        actuator.ctrlrange = list(limits[joint])

    spec.worldbody.add_body(name=MOCAP_BODY, mocap=True)
    spec.add_equality(
        type=mujoco.mjtEq.mjEQ_WELD,
        objtype=mujoco.mjtObj.mjOBJ_BODY,
        name1=MOCAP_BODY,
        name2=f"{HAND_PREFIX}{hand.root_body}",
        solref=list(config.weld_solref),
        # anchor (3), relative position (3), relative quaternion (4), torque scale, unused:
        # the palm frame coincides with the mocap frame. The spec's default data (anchor at
        # (0, 1, 0), zero quaternion) does not hold the palm on the mocap body.
        data=[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0],
    )


@functools.lru_cache(maxsize=8)
def _library_asset(name: str) -> ObjectAsset:
    """A library object (deterministic and immutable, so one build per process serves all trials)."""
    return make_object(name)


def _load_asset(request: SceneRequest) -> tuple[ObjectAsset, float]:
    """:func:`~sparsedff.sim.tabletop.load_asset`, cached for library objects."""
    if request.is_mesh:
        return load_asset(request)
    return _library_asset(request.object), request.scale


def settled_gt(request: SceneRequest) -> dict[str, Any]:
    """Settle a scene without rendering it: the part of ``gt.json`` that grasping reads.

    Holds ``format``, ``request``, ``qpos`` and ``object.world_from_object``, enough for
    :func:`build_grasp_sim` (the benchmark's re-placement checks use it).
    """
    table = simulate(request)
    root = mujoco.mj_name2id(table.model, mujoco.mjtObj.mjOBJ_BODY, f"{OBJECT_PREFIX}/{table.asset.bodies[0].name}")
    return {
        "format": GT_FORMAT,
        "request": request.model_dump(mode="json"),
        "qpos": table.data.qpos.tolist(),
        "object": {"name": table.asset.name, "world_from_object": builder.body_pose(table.data, root).tolist()},
        "settle_s": table.settle_s,
    }


def _scene_spec(request: SceneRequest, physics: builder.PhysicsConfig) -> tuple[mujoco.MjSpec, ObjectAsset]:
    """The spec of a scene's objects as :func:`sparsedff.sim.tabletop.build` makes it, without cameras.

    Positions do not matter here (``gt.json``'s settled qpos sets them); the shapes, the
    articulation's spring references and the clutter draw (the first draws of the scene's
    seed) do.
    """
    asset, scale = _load_asset(request)
    articulation = {}
    if request.articulation is not None:
        articulation = builder.draw_articulation(asset, OBJECT_PREFIX, request.articulation)
    spec = builder.new_spec(physics, builder.TableConfig(), (request.width, request.height))
    builder.add_object(spec, asset, OBJECT_PREFIX, builder.Placement(scale=scale, articulation=articulation), physics)
    for i, item in enumerate(scene_extras(request, _library_asset)[1]):
        builder.add_object(spec, item, f"clutter{i}", builder.Placement(), physics)
    return spec, builder.scale_asset(asset, scale)


def build_grasp_sim(
    gt: dict[str, Any],
    config: GraspConfig | None = None,
    hand: HandModel | None = None,
    physics: builder.PhysicsConfig | None = None,
) -> GraspSim:
    """Recreate a scene's settled simulation from its parsed ``gt.json`` with the hand mounted."""
    t0 = time.perf_counter()
    config = config or GraspConfig()
    hand = hand or load_hand()
    physics = physics or builder.PhysicsConfig()
    if gt.get("format") != GT_FORMAT:
        raise InputError("gt.json", f"unknown format {gt.get('format')!r}, expected {GT_FORMAT!r}")
    request = SceneRequest.model_validate(gt["request"])
    spec, asset = _scene_spec(request, physics)
    mount_hand(spec, hand, config, physics)
    model = spec.compile()
    data = mujoco.MjData(model)

    def jid(name: str) -> int:
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)

    free = jid(f"{HAND_PREFIX}root")
    n_scene = int(model.jnt_qposadr[free])
    qpos = np.asarray(gt["qpos"], dtype=np.float64)
    if qpos.shape != (n_scene,):
        raise InputError("gt.json", f"qpos has {qpos.size} values, the rebuilt scene has {n_scene}")
    actuator_of = {int(model.actuator_trnid[a, 0]): a for a in range(model.nu)}
    joint_ids = [jid(HAND_PREFIX + n) for n in hand.joint_names]
    sim = GraspSim(
        model=model,
        data=data,
        hand=hand,
        request=request,
        asset=asset,
        scene_qpos=qpos,
        object_geoms=np.asarray(builder.geoms_of(model, OBJECT_PREFIX, builder.COLLISION_GROUP), dtype=np.int64),
        hand_geoms=np.asarray(
            [g for g in builder.geoms_of(model, HAND_PREFIX.rstrip("/"))
             if model.geom_contype[g] or model.geom_conaffinity[g]],
            dtype=np.int64,
        ),
        table_geom=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, TABLE_GEOM),
        object_root=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{OBJECT_PREFIX}/{asset.bodies[0].name}"),
        hand_root=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, HAND_PREFIX + hand.root_body),
        mocap=int(model.body_mocapid[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, MOCAP_BODY)]),
        hand_free_qpos=int(model.jnt_qposadr[free]),
        joint_qpos=np.asarray([model.jnt_qposadr[j] for j in joint_ids], dtype=np.int64),
        joint_actuator=np.asarray([actuator_of.get(j, -1) for j in joint_ids], dtype=np.int64),
        config=config,
        physics=physics,
        build_s=0.0,
    )
    sim.reset()
    mujoco.mj_forward(model, data)
    expected = np.asarray(gt["object"]["world_from_object"], dtype=np.float64)
    if not np.allclose(builder.body_pose(data, sim.object_root), expected, atol=1e-6):
        raise InputError("gt.json", "the rebuilt object is not where gt.json says it settled")
    sim.build_s = time.perf_counter() - t0
    return sim


def min_jerk(tau: float) -> float:
    """Minimum-jerk profile ``10τ³ − 15τ⁴ + 6τ⁵`` of a normalised time ``τ`` (clipped to [0, 1])."""
    t = min(max(tau, 0.0), 1.0)
    return t * t * t * (10.0 + t * (-15.0 + 6.0 * t))


def open_joints(hand: HandModel) -> FloatArray:
    """(J,) the open hand of the pre-grasp: the flat hand (zeros clipped into the limits)."""
    return hand.default_q()


def couple_joints(hand: HandModel, q: FloatArray) -> FloatArray:
    """(J,) → (J,) coupled joints set from the joints they follow (J0 = 1.14·J1), clipped
    into the limits: servo targets that agree with the tendons."""
    q = q.copy()
    for c in hand.couplings:
        q[hand.joint_index(c.joint)] = c.coef * q[hand.joint_index(c.source)] + c.offset
    return np.clip(q, hand.joint_limits[:, 0], hand.joint_limits[:, 1])


def pregrasp_position(pose: HandPose, backoff_m: float, hand: HandModel | None = None) -> FloatArray:
    """World position of the palm at the pre-grasp (or pre-touch): backed off ``backoff_m``
    toward the back of the hand (``hand``'s :meth:`~HandModel.back_world`; the root's +y
    without a hand, the Shadow Hand's)."""
    back = pose.rotation[:, 1] if hand is None else hand.back_world(pose.rotation)
    return pose.position + backoff_m * back


def run_phase(sim: GraspSim, phase: str, seconds: float, update: Callable[[float], None],
              on_phase: Callable[[str], None] | None = None, on_step: Callable[[str], None] | None = None) -> None:
    """Step ``sim`` for ``seconds``, calling ``update(tau)`` with τ ∈ (0, 1] before each step
    and ``on_step(phase)`` after it (a :class:`~sparsedff.sim.video.VideoRecorder`, which only
    reads the state); then ``mj_forward`` and ``on_phase(phase)``."""
    m, d = sim.model, sim.data
    n = int(round(seconds / m.opt.timestep))
    for k in range(n):
        update((k + 1) / n)
        mujoco.mj_step(m, d)
        if on_step is not None:
            on_step(phase)
    mujoco.mj_forward(m, d)
    if on_phase is not None:
        on_phase(phase)


def load_gt(scene: str | Path | dict[str, Any]) -> dict[str, Any]:
    """A scene directory's parsed ``gt.json`` (a dict is returned as it is)."""
    if isinstance(scene, dict):
        return scene
    path = Path(scene)
    path = path if path.suffix == ".json" else path / "gt.json"
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(path, "no ground truth (only simulated scenes can execute grasps)") from None
    except json.JSONDecodeError as exc:
        raise InputError(path, f"malformed JSON: {exc.msg} at line {exc.lineno}") from None
