"""A hand as a differentiable, batched kinematic tree built from a MuJoCo-compiled MJCF.

MuJoCo compiles the file (includes, defaults, mesh scales, joint ranges, tendons); the compiled
arrays (``body_parentid``, ``body_pos``, ``body_quat``, ``jnt_*``, ``geom_*``, ``mesh_*``,
``tendon_*``, ``wrap_*``) are the single source of truth for joint names, order, limits,
couplings, links and geometry. Nothing here repeats a Shadow Hand joint list.

Frames and names, in the style of pytorch_kinematics:

* ``T_a_b`` is a homogeneous transform ``(..., 4, 4)`` that maps coordinates in frame ``b`` to
  frame ``a``. ``T_world_link`` has shape ``(B, L, 4, 4)``: one pose per batch element and link.
* A *link* is a MuJoCo body of the subtree below (and including) the root body. Link 0 is the
  root; links are ordered breadth-first (by depth, then by MuJoCo body id), so every parent
  comes before its children.
* The *root frame* is the root body's frame. For the Shadow Hand that is ``palm``: +z runs along
  the fingers, -y is the palm normal (the fingers flex towards -y), +x is the thumb side. The
  ``wrist`` of a hand pose (DESIGN §3.3) is the world pose of this frame.
* Joints of the root body and of its ancestors are *above* the root frame: they do not move
  anything in the model (the root pose already contains them). A hand may name some of them
  as *locked* (the Shadow Hand's WRJ1 and WRJ0); a pose file may carry them.
* The joint vector ``q`` ``(B, J)`` holds the hinge (rad) and slide (m) joints of the bodies
  below the root, in MuJoCo's joint order; it is the order of :attr:`HandModel.joint_names`.
"""

from __future__ import annotations

import functools
import importlib.util
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import mujoco
import numpy as np
import numpy.typing as npt
import torch

from sparsedff.errors import InputError
from sparsedff.hand.constants import (
    SHADOW_EXCLUDED_COLLISION_GEOMS,
    SHADOW_HAND_NAME,
    SHADOW_LOCKED_JOINTS,
    SHADOW_MJCF,
    SHADOW_PACKAGE,
    SHADOW_PALM_NORMAL,
    SHADOW_ROOT_BODY,
)
from sparsedff.transforms import (
    make_transform,
    make_transform_np,
    quat_to_matrix_np,
    skew_np,
    transform_points,
    transform_points_np,
)

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

JointType = Literal["hinge", "slide"]

#: Collision primitive types; a primitive's ``types`` code is its index in this tuple.
PRIMITIVE_TYPES: tuple[str, ...] = ("sphere", "capsule", "ellipsoid", "cylinder", "box")

_MJ_PRIMITIVE = {
    int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere",
    int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule",
    int(mujoco.mjtGeom.mjGEOM_ELLIPSOID): "ellipsoid",
    int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder",
    int(mujoco.mjtGeom.mjGEOM_BOX): "box",
}
_MJ_MESH = int(mujoco.mjtGeom.mjGEOM_MESH)
_MJ_HINGE = int(mujoco.mjtJoint.mjJNT_HINGE)
_MJ_SLIDE = int(mujoco.mjtJoint.mjJNT_SLIDE)
_MJ_JOINT_TYPE_NAMES = {
    int(v): k.removeprefix("mjJNT_").lower() for k, v in mujoco.mjtJoint.__members__.items()
}
_MJ_WRAP_JOINT = int(mujoco.mjtWrap.mjWRAP_JOINT)


@dataclass(frozen=True)
class JointInfo:
    """One joint of the kinematic vector ``q`` (or a locked joint above the root).

    Attributes:
        name: the MJCF joint name.
        type: ``"hinge"`` (radians) or ``"slide"`` (metres).
        link: index of the link the joint moves (its body), or -1 for a locked joint.
        axis: (3,) unit axis in the link frame.
        anchor: (3,) the point the hinge turns about, link frame (MuJoCo ``jnt_pos``).
        lower: lower limit (``-inf`` if the joint is not limited).
        upper: upper limit (``+inf`` if the joint is not limited).
        reference: the joint value at which the body sits at its MJCF pose (``qpos0``).
    """

    name: str
    type: JointType
    link: int
    axis: tuple[float, float, float]
    anchor: tuple[float, float, float]
    lower: float
    upper: float
    reference: float


@dataclass(frozen=True)
class Coupling:
    """A joint that follows another through a tight fixed tendon.

    ``q[joint] ≈ coef·q[source] + offset``.

    Read from a fixed tendon of two joints, ``c_a·q_a + c_b·q_b ∈ [lo, hi]``; ``joint`` is the
    one deeper in the tree (for the Shadow Hand, J0 follows J1 with coef 0.00805/0.00705).

    Attributes:
        joint: the dependent joint (``q_a``).
        source: the joint it follows (``q_b``).
        coef: ``-c_b / c_a``.
        offset: ``(lo + hi) / (2 c_a)``, the centre of the tendon's range in joint units.
        tolerance: how far ``q_a`` may stray from ``coef·q_b + offset`` inside the tendon's
            range, in joint units: ``(hi - lo) / (2 |c_a|)``.
        tendon: the MJCF tendon name.
    """

    joint: str
    source: str
    coef: float
    offset: float
    tolerance: float
    tendon: str


@dataclass(frozen=True)
class CollisionPrimitives:
    """The hand's collision geometry as ``P`` analytic primitives fixed in link frames.

    Sizes follow MuJoCo's ``geom_size``: sphere ``(r, -, -)``; capsule and cylinder
    ``(r, half_length, -)`` along the geom's z axis; ellipsoid ``(a, b, c)`` semi-axes; box
    ``(hx, hy, hz)`` half extents. Unused entries are 0.

    Attributes:
        names: (P,) MJCF geom names.
        types: (P,) int64 codes into :data:`PRIMITIVE_TYPES`.
        links: (P,) int64 link index of each primitive.
        sizes: (P, 3) float64, metres.
        T_link_geom: (P, 4, 4) float64 pose of each primitive in its link frame.
        half_extents: (P, 3) float64 half extents of each primitive's box in its own frame
            (a capsule's is ``(r, r, half_length + r)``), for culling distance queries.
    """

    names: tuple[str, ...]
    types: IntArray
    links: IntArray
    sizes: FloatArray
    T_link_geom: FloatArray
    half_extents: FloatArray

    def __len__(self) -> int:
        return len(self.names)

    def posed(self, T_world_link: torch.Tensor) -> PosedPrimitives:
        """Place the primitives with link poses ``(B, L, 4, 4)`` → :class:`PosedPrimitives`."""
        T_lg = torch.as_tensor(
            self.T_link_geom, dtype=T_world_link.dtype, device=T_world_link.device
        )
        index = torch.as_tensor(self.links, device=T_world_link.device)
        return PosedPrimitives(self, T_world_link.index_select(1, index) @ T_lg)


@dataclass(frozen=True)
class PosedPrimitives:
    """Collision primitives at a batch of hand poses.

    Attributes:
        primitives: what the primitives are (types, sizes).
        T_world_geom: (B, P, 4, 4) world pose of each primitive.
    """

    primitives: CollisionPrimitives
    T_world_geom: torch.Tensor


@dataclass(frozen=True)
class LinkMesh:
    """A triangle mesh fixed in a link frame (a visual mesh or a tessellated primitive).

    Attributes:
        name: the MJCF geom it comes from.
        link: link index.
        vertices: (V, 3) float64, metres, link frame.
        faces: (F, 3) int64 vertex indices.
    """

    name: str
    link: int
    vertices: FloatArray
    faces: IntArray


@dataclass(frozen=True)
class LinkPoints:
    """Points fixed in link frames (query points, keypoints).

    Attributes:
        links: (K,) int64 link index of each point.
        local: (K, 3) float64 coordinates in the point's link frame, metres.
    """

    links: IntArray
    local: FloatArray

    def __len__(self) -> int:
        return int(self.links.shape[0])

    def points_world(self, T_world_link: torch.Tensor) -> torch.Tensor:
        """Link poses ``(B, L, 4, 4)`` → world points ``(B, K, 3)``; differentiable."""
        index = torch.as_tensor(self.links, device=T_world_link.device)
        local = torch.as_tensor(self.local, dtype=T_world_link.dtype, device=T_world_link.device)
        return transform_points(T_world_link.index_select(1, index), local)


@dataclass(frozen=True)
class _Constants:
    """The model's arrays as tensors of one dtype and device (see :meth:`HandModel._tensors`)."""

    reference: torch.Tensor  # (J,)
    hinge: torch.Tensor  # (J,)
    slide: torch.Tensor  # (J,)
    axis: torch.Tensor  # (J, 3)
    anchor: torch.Tensor  # (J, 3)
    K: torch.Tensor  # (J, 3, 3) cross-product matrix of the axis
    K2: torch.Tensor  # (J, 3, 3)
    T_parent_link: torch.Tensor  # (L, 4, 4) fixed part of each link's pose in its parent
    joint_slots: torch.Tensor  # (L, S) long, joint index per slot, J = identity
    levels: tuple[tuple[int, int, torch.Tensor], ...]  # (start, stop, parent index)
    expand_offset: torch.Tensor  # (J,)
    expand_source: torch.Tensor  # (J,) long: the free joint each joint follows
    expand_coef: torch.Tensor  # (J,): its coefficient (1 for a free joint)
    free_index: torch.Tensor  # (F,) long


def shadow_hand_mjcf() -> Path:
    """Path of the Shadow Hand MJCF inside the installed ``gymnasium-robotics`` package.

    The package is located without importing it (importing registers environments and warns).
    """
    spec = importlib.util.find_spec(SHADOW_PACKAGE)
    if spec is None or not spec.submodule_search_locations:
        raise InputError("gymnasium-robotics", "not installed; it provides the Shadow Hand model")
    path = Path(next(iter(spec.submodule_search_locations))).joinpath(*SHADOW_MJCF)
    if not path.is_file():
        raise InputError(path, "the Shadow Hand MJCF is missing from gymnasium-robotics")
    return path


@functools.lru_cache(maxsize=1)
def shadow_hand() -> HandModel:
    """The default hand: the Shadow Hand of gymnasium-robotics, rooted at ``palm`` (cached)."""
    return HandModel.from_mjcf(
        shadow_hand_mjcf(),
        root_body=SHADOW_ROOT_BODY,
        name=SHADOW_HAND_NAME,
        locked_joints=SHADOW_LOCKED_JOINTS,
        exclude_geoms=SHADOW_EXCLUDED_COLLISION_GEOMS,
        palm_normal=SHADOW_PALM_NORMAL,
    )


class HandModel:
    """A hand's kinematic tree, joints, couplings and geometry, with batched torch FK.

    Build one with :meth:`from_mjcf` (any file MuJoCo compiles) or :func:`shadow_hand`. The
    object is immutable; tensors are made on demand in the dtype and device of the inputs.

    Attributes:
        name: the hand's name, the ``hand`` field of its pose files.
        source: the MJCF path (or a description of the model), for messages.
        root_body: name of the root body (link 0).
        link_names: (L,) body names, breadth-first.
        link_parents: (L,) int64 parent link index, -1 for the root.
        link_depth: (L,) int64 depth below the root (the root is 0).
        joints: (J,) :class:`JointInfo` of the joint vector, MuJoCo order.
        joint_names: (J,) their names, the order of ``q``.
        joint_limits: (J, 2) float64 lower and upper limits (``±inf`` if unlimited).
        locked: :class:`JointInfo` of each locked joint (above the root; ``link`` = -1).
        locked_joint_names: their names.
        couplings: the tendon couplings found in the model.
        free_joint_names: (F,) the joints no coupling determines, the optimiser's variables.
        primitives: collision primitives (:class:`CollisionPrimitives`).
        visual_meshes: visual geometry as link-frame triangle meshes.
        keypoints: self-penetration keypoints (:class:`LinkPoints`).
        palm_normal: (3,) unit direction the palm faces in the root frame, or ``None``.
        mj_model: the compiled MuJoCo model (the whole file, not only the hand).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        root_body: str,
        *,
        name: str,
        source: str = "<MjModel>",
        locked_joints: Sequence[str] = (),
        exclude_geoms: Sequence[str] = (),
        coupling_tolerance: float = 0.25,
        keypoint_spacing: float = 0.015,
        palm_normal: Sequence[float] | None = None,
    ) -> None:
        """Read a compiled model.

        Args:
            model: the compiled MuJoCo model.
            root_body: the body whose frame is the hand's root frame (the pose's ``wrist``).
            name: the hand's name in pose files.
            source: the file the model came from, for error messages.
            locked_joints: joints above the root frame that pose files may name (they must
                stay at a value inside their limits; they do not move the model).
            exclude_geoms: collision geoms to leave out of the primitives.
            coupling_tolerance: a two-joint fixed tendon is a coupling when its range lets the
                dependent joint stray at most this far (joint units) from the coupled value.
            keypoint_spacing: spacing of the self-penetration keypoints along primitive cores,
                metres.
            palm_normal: (3,) the direction the palm faces, in the root frame (``None``:
                unknown; the palm advance of :mod:`sparsedff.hand.closing` is then skipped).
        """
        self.name = name
        self.palm_normal = None if palm_normal is None else tuple(float(v) for v in np.asarray(palm_normal, dtype=np.float64)
                                                                  / np.linalg.norm(palm_normal))
        self.source = source
        self.root_body = root_body
        self.mj_model = model
        root = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, root_body)
        if root < 0:
            known = ", ".join(model.body(i).name for i in range(model.nbody))
            raise InputError(source, f"no body named {root_body!r} (bodies: {known})")
        self._read_tree(model, root)
        self._read_joints(model, locked_joints)
        self._read_couplings(model, coupling_tolerance)
        self._read_geoms(model, set(exclude_geoms))
        self.keypoints = _keypoints(self.primitives, keypoint_spacing)
        self._cache: dict[tuple[torch.dtype, torch.device], _Constants] = {}

    @classmethod
    def from_mjcf(
        cls,
        path: str | Path,
        root_body: str,
        *,
        name: str | None = None,
        locked_joints: Sequence[str] = (),
        exclude_geoms: Sequence[str] = (),
        coupling_tolerance: float = 0.25,
        keypoint_spacing: float = 0.015,
        palm_normal: Sequence[float] | None = None,
    ) -> HandModel:
        """Compile an MJCF (or URDF) file with MuJoCo and read the hand below ``root_body``.

        ``name`` defaults to the file's stem. See :class:`HandModel` for the other arguments.
        Raises :class:`InputError` naming the file if MuJoCo cannot compile it, the root body
        does not exist, or the subtree has a joint other than hinge or slide.
        """
        path = Path(path)
        if not path.is_file():
            raise InputError(path, "no such file")
        try:
            model = mujoco.MjModel.from_xml_path(str(path))
        except ValueError as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else "unknown error"
            raise InputError(path, f"mujoco cannot compile it: {first}") from None
        return cls(
            model,
            root_body,
            name=name if name is not None else path.stem,
            source=str(path),
            locked_joints=locked_joints,
            exclude_geoms=exclude_geoms,
            coupling_tolerance=coupling_tolerance,
            keypoint_spacing=keypoint_spacing,
            palm_normal=palm_normal,
        )

    # ------------------------------------------------------------------ reading the model

    def _read_tree(self, m: mujoco.MjModel, root: int) -> None:
        children: dict[int, list[int]] = {}
        for b in range(1, m.nbody):
            children.setdefault(int(m.body_parentid[b]), []).append(b)
        order, depth, levels = [root], [0], [(0, 1)]
        frontier = [root]
        while frontier:
            frontier = sorted(c for b in frontier for c in children.get(b, []))
            if frontier:
                levels.append((len(order), len(order) + len(frontier)))
                order.extend(frontier)
                depth.extend([len(levels) - 1] * len(frontier))
        self._bodies = np.asarray(order, dtype=np.int64)
        body_to_link = {int(b): i for i, b in enumerate(order)}
        self._body_to_link = body_to_link
        self.link_names = tuple(m.body(b).name for b in order)
        self.link_parents = np.asarray(
            [-1] + [body_to_link[int(m.body_parentid[b])] for b in order[1:]], dtype=np.int64
        )
        self.link_depth = np.asarray(depth, dtype=np.int64)
        self._levels = tuple(levels)
        T_parent = np.stack(
            [make_transform_np(quat_to_matrix_np(m.body_quat[b]), m.body_pos[b]) for b in order]
        )
        T_parent[0] = np.eye(4)
        self._T_parent_link = T_parent
        ancestors = []
        b = root
        while b != 0:
            ancestors.append(b)
            b = int(m.body_parentid[b])
        self._above_root = set(ancestors)

    def _joint_info(self, m: mujoco.MjModel, j: int, link: int) -> JointInfo:
        jtype = int(m.jnt_type[j])
        name = m.joint(j).name
        if jtype not in (_MJ_HINGE, _MJ_SLIDE):
            raise InputError(
                self.source,
                f"joint {name or j!r} is a {_MJ_JOINT_TYPE_NAMES.get(jtype, jtype)} joint; only hinge "
                "and slide joints are supported below the root body",
            )
        if not name:
            raise InputError(self.source, f"joint {j} below the root body has no name")
        limited = bool(m.jnt_limited[j])
        lo, hi = (-math.inf, math.inf)
        if limited:
            lo, hi = float(m.jnt_range[j, 0]), float(m.jnt_range[j, 1])
        axis = np.asarray(m.jnt_axis[j], dtype=np.float64)
        axis = axis / np.linalg.norm(axis)
        return JointInfo(
            name=name,
            type="hinge" if jtype == _MJ_HINGE else "slide",
            link=link,
            axis=(float(axis[0]), float(axis[1]), float(axis[2])),
            anchor=(float(m.jnt_pos[j, 0]), float(m.jnt_pos[j, 1]), float(m.jnt_pos[j, 2])),
            lower=lo,
            upper=hi,
            reference=float(m.qpos0[m.jnt_qposadr[j]]),
        )

    def _read_joints(self, m: mujoco.MjModel, locked: Sequence[str]) -> None:
        joints: list[JointInfo] = []
        slots: list[list[int]] = [[] for _ in self.link_names]
        ids: list[int] = []
        for j in range(m.njnt):
            link = self._body_to_link.get(int(m.jnt_bodyid[j]))
            if link is None or link == 0:
                continue
            slots[link].append(len(joints))
            joints.append(self._joint_info(m, j, link))
            ids.append(j)
        self.joints = tuple(joints)
        self._joint_ids = np.asarray(ids, dtype=np.int64)
        self.joint_names = tuple(j.name for j in joints)
        self._joint_index = {n: i for i, n in enumerate(self.joint_names)}
        width = max([1] + [len(s) for s in slots])
        self._joint_slots = np.asarray(
            [s + [len(joints)] * (width - len(s)) for s in slots], dtype=np.int64
        )
        self.joint_limits = np.asarray(
            [[j.lower, j.upper] for j in joints], dtype=np.float64
        ).reshape(-1, 2)

        locked_info = []
        for n in locked:
            j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)
            if j < 0:
                raise InputError(self.source, f"locked joint {n!r} does not exist")
            if int(m.jnt_bodyid[j]) not in self._above_root:
                raise InputError(
                    self.source,
                    f"locked joint {n!r} is not above the root body {self.root_body!r}; only joints "
                    "of the root body and its ancestors can be locked",
                )
            info = self._joint_info(m, j, -1)
            if not info.lower <= 0.0 <= info.upper:
                raise InputError(self.source, f"locked joint {n!r} has a range that excludes 0")
            locked_info.append(info)
        self.locked = tuple(locked_info)
        self.locked_joint_names = tuple(j.name for j in locked_info)

    def _read_couplings(self, m: mujoco.MjModel, tolerance: float) -> None:
        found: dict[str, Coupling] = {}
        for t in range(m.ntendon):
            adr, num = int(m.tendon_adr[t]), int(m.tendon_num[t])
            if num != 2 or not bool(m.tendon_limited[t]):
                continue
            wraps = range(adr, adr + num)
            if any(int(m.wrap_type[w]) != _MJ_WRAP_JOINT for w in wraps):
                continue
            names = [m.joint(int(m.wrap_objid[w])).name for w in wraps]
            if any(n not in self._joint_index for n in names):
                continue
            coefs = [float(m.wrap_prm[w]) for w in wraps]
            rank = [
                (int(self.link_depth[self.joints[self._joint_index[n]].link]), self._joint_index[n])
                for n in names
            ]
            a, b = (0, 1) if rank[0] > rank[1] else (1, 0)
            lo, hi = float(m.tendon_range[t, 0]), float(m.tendon_range[t, 1])
            if coefs[a] == 0.0 or coefs[b] == 0.0:
                continue
            half_width = (hi - lo) / (2.0 * abs(coefs[a]))
            if half_width > tolerance:
                continue
            coupling = Coupling(
                joint=names[a],
                source=names[b],
                coef=-coefs[b] / coefs[a],
                offset=(lo + hi) / (2.0 * coefs[a]),
                tolerance=half_width,
                tendon=m.tendon(t).name,
            )
            if names[a] in found:
                tendons = f"{found[names[a]].tendon}, {coupling.tendon}"
                raise InputError(self.source, f"joint {names[a]!r} is coupled by two tendons ({tendons})")
            found[names[a]] = coupling
        self.couplings = tuple(found[n] for n in self.joint_names if n in found)
        dependent = set(found)
        self.free_joint_names = tuple(n for n in self.joint_names if n not in dependent)
        J, F = len(self.joint_names), len(self.free_joint_names)
        free_col = {n: i for i, n in enumerate(self.free_joint_names)}
        expand = np.zeros((J, F))
        offset = np.zeros(J)
        for n, i in free_col.items():
            expand[self._joint_index[n], i] = 1.0
        resolved = set(free_col)
        pending = list(self.couplings)
        while pending:
            ready = [c for c in pending if c.source in resolved]
            if not ready:
                cycle = ", ".join(c.joint for c in pending)
                raise InputError(self.source, f"tendon couplings form a cycle among {cycle}")
            for c in ready:
                a, b = self._joint_index[c.joint], self._joint_index[c.source]
                expand[a] = c.coef * expand[b]
                offset[a] = c.coef * offset[b] + c.offset
                resolved.add(c.joint)
                pending.remove(c)
        self._expand = expand
        self._expand_offset = offset
        # every row of ``expand`` has one non-zero (a chain of couplings starts at one free joint)
        self._expand_source = np.argmax(expand != 0, axis=1).astype(np.int64)
        self._expand_coef = expand[np.arange(J), self._expand_source]
        assert (np.count_nonzero(expand, axis=1) <= 1).all(), "a joint follows several"
        self._free_index = np.asarray(
            [self._joint_index[n] for n in self.free_joint_names], dtype=np.int64
        )

    def _read_geoms(self, m: mujoco.MjModel, exclude: set[str]) -> None:
        names, types, links, sizes, poses, halves = [], [], [], [], [], []
        visual: list[LinkMesh] = []
        all_names = {m.geom(g).name for g in range(m.ngeom)}
        for n in exclude:
            if n not in all_names:
                raise InputError(self.source, f"excluded geom {n!r} does not exist")
        for g in range(m.ngeom):
            link = self._body_to_link.get(int(m.geom_bodyid[g]))
            if link is None:
                continue
            gname = m.geom(g).name or f"geom{g}"
            gtype = int(m.geom_type[g])
            T_lg = make_transform_np(quat_to_matrix_np(m.geom_quat[g]), m.geom_pos[g])
            collides = int(m.geom_contype[g]) != 0 or int(m.geom_conaffinity[g]) != 0
            if not collides:
                mesh = _geom_mesh(m, g, gname, link, T_lg)
                if mesh is not None:
                    visual.append(mesh)
                continue
            if gname in exclude:
                continue
            size = np.asarray(m.geom_size[g], dtype=np.float64).copy()
            if gtype in _MJ_PRIMITIVE:
                kind = _MJ_PRIMITIVE[gtype]
            elif gtype == _MJ_MESH:
                kind = "box"
                centre, half = m.geom_aabb[g, :3], m.geom_aabb[g, 3:]
                T_lg = T_lg @ make_transform_np(np.eye(3), centre)
                size = np.asarray(half, dtype=np.float64).copy()
            else:
                raise InputError(
                    self.source,
                    f"collision geom {gname!r} has a type MuJoCo calls {mujoco.mjtGeom(gtype).name}; the "
                    "hand supports spheres, capsules, ellipsoids, cylinders, boxes and meshes (as boxes)",
                )
            if kind == "sphere":
                size[1:] = 0.0
            elif kind in ("capsule", "cylinder"):
                size[2] = 0.0
            names.append(gname)
            types.append(PRIMITIVE_TYPES.index(kind))
            links.append(link)
            sizes.append(size)
            poses.append(T_lg)
            halves.append(_half_extents(kind, size))
        self.primitives = CollisionPrimitives(
            names=tuple(names),
            types=np.asarray(types, dtype=np.int64),
            links=np.asarray(links, dtype=np.int64),
            sizes=np.asarray(sizes, dtype=np.float64).reshape(-1, 3),
            T_link_geom=np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4),
            half_extents=np.asarray(halves, dtype=np.float64).reshape(-1, 3),
        )
        self.visual_meshes = tuple(visual)

    # ------------------------------------------------------------------ joint helpers

    @property
    def num_links(self) -> int:
        """L, the number of links (root included)."""
        return len(self.link_names)

    @property
    def num_joints(self) -> int:
        """J, the length of the joint vector."""
        return len(self.joint_names)

    def joint_index(self, name: str) -> int:
        """Position of a joint in the joint vector; ``KeyError`` if it is not there."""
        return self._joint_index[name]

    def link_index(self, name: str) -> int:
        """Position of a link (body name) in the link order; ``KeyError`` if absent."""
        return self.link_names.index(name)

    def default_q(self) -> FloatArray:
        """The flat, open hand: zeros clipped into the limits ``(J,)``."""
        return np.clip(np.zeros(self.num_joints), self.joint_limits[:, 0], self.joint_limits[:, 1])

    def expand(self, q_free: torch.Tensor) -> torch.Tensor:
        """Free joints ``(..., F)`` (order :attr:`free_joint_names`) → joint vector ``(..., J)``.

        Coupled joints are computed from the joints they follow (``coef·q_source + offset``);
        the result is not clipped to the limits, so the joint-limit energy still sees a
        dependent joint that its source drives past its range. Differentiable.

        Computed as a gather and element-wise ops, not as ``q_free @ expand.T``: equal to the
        matrix product bit for bit, and its gradient does not depend on the batch size (a
        small matrix product's kernel, hence its rounding, does), so every restart of a
        batched optimisation follows the same trajectory alone or with others.
        """
        c = self._tensors(q_free.dtype, q_free.device)
        return q_free.index_select(-1, c.expand_source) * c.expand_coef + c.expand_offset

    def _expand_naive(self, q_free: torch.Tensor) -> torch.Tensor:
        """:meth:`expand` as the matrix product ``q_free @ E.T + offset`` (the reference)."""
        E = torch.as_tensor(self._expand, dtype=q_free.dtype, device=q_free.device)
        return q_free @ E.T + torch.as_tensor(self._expand_offset, dtype=q_free.dtype, device=q_free.device)

    def reduce(self, q: torch.Tensor) -> torch.Tensor:
        """Joint vector ``(..., J)`` → free joints ``(..., F)`` (a column selection)."""
        return q[..., self._tensors(q.dtype, q.device).free_index]

    def coupling_residual(self, q: torch.Tensor) -> torch.Tensor:
        """Joint vector ``(..., J)`` → ``q[joint] - coef·q[source] - offset``, ``(..., C)``."""
        a = [self._joint_index[c.joint] for c in self.couplings]
        b = [self._joint_index[c.source] for c in self.couplings]
        coef = torch.as_tensor([c.coef for c in self.couplings], dtype=q.dtype, device=q.device)
        off = torch.as_tensor([c.offset for c in self.couplings], dtype=q.dtype, device=q.device)
        return q[..., a] - coef * q[..., b] - off

    def limits(
        self, dtype: torch.dtype = torch.float32, device: torch.device | str = "cpu"
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Lower and upper joint limits, each ``(J,)`` (``±inf`` for unlimited joints)."""
        lim = torch.as_tensor(self.joint_limits, dtype=dtype, device=device)
        return lim[:, 0], lim[:, 1]

    # ------------------------------------------------------------------ kinematics

    def _tensors(self, dtype: torch.dtype, device: torch.device) -> _Constants:
        key = (dtype, torch.device(device))
        found = self._cache.get(key)
        if found is not None:
            return found

        def t(a: npt.ArrayLike) -> torch.Tensor:
            return torch.as_tensor(np.asarray(a, dtype=np.float64), dtype=dtype, device=device)

        axis = np.asarray([j.axis for j in self.joints], dtype=np.float64).reshape(-1, 3)
        K = skew_np(axis)
        levels = tuple(
            (start, stop, torch.as_tensor(self.link_parents[start:stop], device=device))
            for start, stop in self._levels[1:]
        )
        consts = _Constants(
            reference=t([j.reference for j in self.joints]),
            hinge=t([j.type == "hinge" for j in self.joints]),
            slide=t([j.type == "slide" for j in self.joints]),
            axis=t(axis),
            anchor=t(np.asarray([j.anchor for j in self.joints], dtype=np.float64).reshape(-1, 3)),
            K=t(K),
            K2=t(K @ K),
            T_parent_link=t(self._T_parent_link),
            joint_slots=torch.as_tensor(self._joint_slots.T.copy(), device=device).T,
            levels=levels,
            expand_offset=t(self._expand_offset),
            expand_source=torch.as_tensor(self._expand_source, device=device),
            expand_coef=t(self._expand_coef),
            free_index=torch.as_tensor(self._free_index, device=device),
        )
        self._cache[key] = consts
        return consts

    def forward(self, wrist_pos: torch.Tensor, wrist_rot: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        """Batched, differentiable forward kinematics.

        Args:
            wrist_pos: (B, 3) world position of the root frame, metres.
            wrist_rot: (B, 3, 3) world orientation of the root frame (``R_world_root``).
            q: (B, J) joint vector (order :attr:`joint_names`), radians / metres.

        Returns:
            ``T_world_link`` (B, L, 4, 4), link order :attr:`link_names` (link 0 = root).

        Each link's pose is ``T_world_parent · T_parent_link · M_1(q) ··· M_k(q)`` with the
        body's joints in MJCF order: a hinge turns by ``q - qpos0`` about its axis through its
        anchor, a slide moves by ``q - qpos0`` along its axis, as in ``mj_kinematics``. The
        tree is processed level by level, one batched matmul per depth.
        """
        if q.ndim != 2 or q.shape[1] != self.num_joints:
            raise ValueError(f"q must be (B, {self.num_joints}), got {tuple(q.shape)}")
        B = q.shape[0]
        if wrist_pos.shape != (B, 3) or wrist_rot.shape != (B, 3, 3):
            raise ValueError(
                f"wrist_pos must be ({B}, 3) and wrist_rot ({B}, 3, 3), got "
                f"{tuple(wrist_pos.shape)} and {tuple(wrist_rot.shape)}"
            )
        c = self._tensors(q.dtype, q.device)
        theta = q - c.reference
        sin = (torch.sin(theta) * c.hinge)[..., None, None]
        vers = ((1.0 - torch.cos(theta)) * c.hinge)[..., None, None]
        eye3 = torch.eye(3, dtype=q.dtype, device=q.device)
        R = eye3 + sin * c.K + vers * c.K2
        t = c.anchor - (R @ c.anchor.unsqueeze(-1)).squeeze(-1)
        t = t + (theta * c.slide).unsqueeze(-1) * c.axis
        identity = torch.eye(4, dtype=q.dtype, device=q.device).expand(B, 1, 4, 4)
        motions = torch.cat([make_transform(R, t), identity], dim=1)
        local = c.T_parent_link.expand(B, -1, -1, -1)
        for slot in range(c.joint_slots.shape[1]):
            local = local @ motions.index_select(1, c.joint_slots[:, slot])
        world = make_transform(wrist_rot, wrist_pos).unsqueeze(1)
        for start, stop, parents in c.levels:
            world = torch.cat([world, world.index_select(1, parents) @ local[:, start:stop]], dim=1)
        return world

    __call__ = forward

    def posed_primitives(self, T_world_link: torch.Tensor) -> PosedPrimitives:
        """Collision primitives at link poses ``(B, L, 4, 4)``."""
        return self.primitives.posed(T_world_link)

    def keypoints_world(self, T_world_link: torch.Tensor) -> torch.Tensor:
        """Self-penetration keypoints at link poses ``(B, L, 4, 4)`` → ``(B, K, 3)``."""
        return self.keypoints.points_world(T_world_link)

    def surface_meshes(
        self, source: Literal["visual", "collision"] = "visual"
    ) -> tuple[LinkMesh, ...]:
        """Link-frame triangle meshes of the hand's surface.

        ``"visual"``: the non-colliding geoms (the Shadow Hand's STL meshes), or the collision
        primitives if the hand has none; ``"collision"``: the collision primitives, tessellated.
        """
        if source == "visual" and self.visual_meshes:
            return self.visual_meshes
        return tuple(
            _primitive_mesh(self.primitives, i) for i in range(len(self.primitives))
        )

    def __repr__(self) -> str:
        return (
            f"HandModel(name={self.name!r}, root={self.root_body!r}, links={self.num_links}, "
            f"joints={self.num_joints}, couplings={len(self.couplings)}, primitives={len(self.primitives)})"
        )


# ---------------------------------------------------------------------- geometry helpers


def _half_extents(kind: str, size: FloatArray) -> FloatArray:
    """Half extents of a primitive's bounding box in its own frame (MuJoCo sizes)."""
    r, h = float(size[0]), float(size[1])
    if kind == "sphere":
        return np.array([r, r, r])
    if kind == "capsule":
        return np.array([r, r, h + r])
    if kind == "cylinder":
        return np.array([r, r, h])
    return np.asarray(size[:3], dtype=np.float64).copy()


def _geom_mesh(m: mujoco.MjModel, g: int, name: str, link: int, T_lg: FloatArray) -> LinkMesh | None:
    """A non-colliding geom as a link-frame mesh (meshes as stored, primitives tessellated)."""
    gtype = int(m.geom_type[g])
    if gtype == _MJ_MESH:
        mid = int(m.geom_dataid[g])
        v0, nv = int(m.mesh_vertadr[mid]), int(m.mesh_vertnum[mid])
        f0, nf = int(m.mesh_faceadr[mid]), int(m.mesh_facenum[mid])
        vertices = np.asarray(m.mesh_vert[v0 : v0 + nv], dtype=np.float64)
        faces = np.asarray(m.mesh_face[f0 : f0 + nf], dtype=np.int64)
        return LinkMesh(name, link, transform_points_np(T_lg, vertices), faces)
    if gtype in _MJ_PRIMITIVE:
        size = np.asarray(m.geom_size[g], dtype=np.float64)
        vertices, faces = _tessellate(_MJ_PRIMITIVE[gtype], size)
        return LinkMesh(name, link, transform_points_np(T_lg, vertices), faces)
    return None


def _tessellate(kind: str, size: FloatArray) -> tuple[FloatArray, IntArray]:
    """A primitive (MuJoCo sizes) as a triangle mesh in the geom frame."""
    import trimesh.creation

    if kind == "sphere":
        mesh = trimesh.creation.icosphere(subdivisions=3, radius=float(size[0]))
    elif kind == "ellipsoid":
        mesh = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
        mesh.apply_scale(size[:3])
    elif kind == "capsule":
        mesh = trimesh.creation.capsule(
            height=2.0 * float(size[1]), radius=float(size[0]), count=[24, 24]
        )
    elif kind == "cylinder":
        mesh = trimesh.creation.cylinder(
            radius=float(size[0]), height=2.0 * float(size[1]), sections=32
        )
    else:
        mesh = trimesh.creation.box(extents=2.0 * size[:3])
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def _primitive_mesh(prims: CollisionPrimitives, i: int) -> LinkMesh:
    vertices, faces = _tessellate(PRIMITIVE_TYPES[int(prims.types[i])], prims.sizes[i])
    vertices = transform_points_np(prims.T_link_geom[i], vertices)
    return LinkMesh(prims.names[i], int(prims.links[i]), vertices, faces)


def _segment(half: float, spacing: float) -> FloatArray:
    """Points along [-half, half] at most ``spacing`` apart, ends included (one point if half = 0)."""
    if half <= 1e-9:
        return np.zeros(1)
    return np.linspace(-half, half, int(math.ceil(2.0 * half / spacing)) + 1)


def _keypoints(prims: CollisionPrimitives, spacing: float) -> LinkPoints:
    """Keypoints on each primitive's core (its medial axis or plane), in link frames.

    Capsules and cylinders: points along the axis segment; spheres: the centre; ellipsoids: the
    longest axis shrunk by the shortest semi-axis; boxes: a grid on the box shrunk by its
    smallest half extent (a box then acts like a rounded slab of that thickness).
    """
    links, local = [], []
    for i in range(len(prims)):
        kind = PRIMITIVE_TYPES[int(prims.types[i])]
        size = prims.sizes[i]
        if kind in ("capsule", "cylinder"):
            z = _segment(float(size[1]), spacing)
            pts = np.stack([np.zeros_like(z), np.zeros_like(z), z], -1)
        elif kind == "sphere":
            pts = np.zeros((1, 3))
        elif kind == "ellipsoid":
            along = _segment(float(size.max() - size.min()), spacing)
            pts = np.zeros((len(along), 3))
            pts[:, int(np.argmax(size))] = along
        else:
            inset = size - size.min()
            axes = np.meshgrid(*(_segment(float(h), spacing) for h in inset), indexing="ij")
            pts = np.stack([a.ravel() for a in axes], -1)
        links.append(np.full(len(pts), prims.links[i], dtype=np.int64))
        local.append(transform_points_np(prims.T_link_geom[i], pts))
    if not links:
        return LinkPoints(np.zeros(0, dtype=np.int64), np.zeros((0, 3)))
    return LinkPoints(np.concatenate(links), np.concatenate(local))
