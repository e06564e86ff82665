"""Reading a hand from a MuJoCo-compiled MJCF.

MuJoCo compiles the file (includes, defaults, mesh scales, joint ranges, tendons); the compiled
arrays (``body_parentid``, ``body_pos``, ``body_quat``, ``jnt_*``, ``geom_*``, ``mesh_*``,
``tendon_*``, ``wrap_*``) are the single source of truth for joint names, order, limits,
couplings, links and geometry. Nothing here repeats a Shadow Hand joint list.

The readers return the tables :class:`~sparsedff.hand.model.HandModel` is made of: the link tree
(:func:`read_tree`), the joint vector (:func:`read_joints`), its couplings
(:func:`read_couplings`) and the geometry (:func:`read_geoms`). Frames and names as in
:mod:`sparsedff.hand.model`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import mujoco
import numpy as np

from sparsedff.errors import InputError
from sparsedff.hand.description import DeclaredCoupling
from sparsedff.hand.geometry import (
    PRIMITIVE_TYPES,
    CollisionPrimitives,
    FloatArray,
    IntArray,
    LinkMesh,
    half_extents,
    tessellate,
)
from sparsedff.hand.primitive_fit import FittedPrimitive, fit_primitive
from sparsedff.transforms import make_transform_np, quat_to_matrix_np, transform_points_np

JointType = Literal["hinge", "slide"]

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
    """A joint that follows another: ``q[joint] ≈ coef·q[source] + offset``.

    Read from a fixed tendon of two joints, ``c_a·q_a + c_b·q_b ∈ [lo, hi]`` (``joint`` is the
    one deeper in the tree; for the Shadow Hand, J0 follows J1 with coef 0.00805/0.00705),
    from an ``<equality joint>`` with a linear polynomial (``q1 = c0 + c1·q2``: ``joint`` is
    ``joint1``), or declared by the hand's description.

    Attributes:
        joint: the dependent joint (``q_a``).
        source: the joint it follows (``q_b``).
        coef: ``-c_b / c_a``.
        offset: ``(lo + hi) / (2 c_a)``, the centre of the tendon's range in joint units.
        tolerance: how far ``q_a`` may stray from ``coef·q_b + offset`` inside the tendon's
            range, in joint units: ``(hi - lo) / (2 |c_a|)``.
        tendon: the MJCF tendon (or equality) name; ``"declared"`` for a declared coupling.
        kind: ``"tendon"``, ``"equality"`` or ``"declared"``.
    """

    joint: str
    source: str
    coef: float
    offset: float
    tolerance: float
    tendon: str
    kind: Literal["tendon", "equality", "declared"] = "tendon"


@dataclass(frozen=True)
class LinkTree:
    """The links of a hand: the bodies below (and including) the root, breadth-first.

    Attributes:
        bodies: (L,) int64 MuJoCo body id of each link.
        body_to_link: body id → link index.
        link_names: (L,) body names.
        link_parents: (L,) int64 parent link index, -1 for the root.
        link_depth: (L,) int64 depth below the root (the root is 0).
        levels: (start, stop) link ranges of each depth.
        T_parent_link: (L, 4, 4) float64 fixed pose of each link in its parent (the root's: identity).
        above_root: body ids of the root and its ancestors (whose joints can be locked).
    """

    bodies: IntArray
    body_to_link: dict[int, int]
    link_names: tuple[str, ...]
    link_parents: IntArray
    link_depth: IntArray
    levels: tuple[tuple[int, int], ...]
    T_parent_link: FloatArray
    above_root: frozenset[int]


@dataclass(frozen=True)
class JointVector:
    """The joints of ``q`` (MuJoCo order) and the locked joints above the root.

    Attributes:
        joints: (J,) :class:`JointInfo`.
        ids: (J,) int64 MuJoCo joint ids.
        names: (J,) their names.
        index: name → position in ``q``.
        slots: (L, S) int64 the joints of each link in order, padded with J (no joint).
        limits: (J, 2) float64 lower and upper limits.
        locked: :class:`JointInfo` of each locked joint (``link`` = -1).
    """

    joints: tuple[JointInfo, ...]
    ids: IntArray
    names: tuple[str, ...]
    index: dict[str, int]
    slots: IntArray
    limits: FloatArray
    locked: tuple[JointInfo, ...]


@dataclass(frozen=True)
class CoupledJoints:
    """The tendon couplings of a joint vector and the free joints that determine it.

    Attributes:
        couplings: the couplings, in joint order of their dependent joints.
        free_joint_names: (F,) the joints no coupling determines.
        expand: (J, F) float64 ``q = expand · q_free + expand_offset``.
        expand_offset: (J,) float64.
        expand_source: (J,) int64 the free joint each joint follows (its one non-zero column).
        expand_coef: (J,) float64 its coefficient (1 for a free joint).
        free_index: (F,) int64 position of each free joint in ``q``.
    """

    couplings: tuple[Coupling, ...]
    free_joint_names: tuple[str, ...]
    expand: FloatArray
    expand_offset: FloatArray
    expand_source: IntArray
    expand_coef: FloatArray
    free_index: IntArray


# ---------------------------------------------------------------------- readers


def read_tree(m: mujoco.MjModel, root: int) -> LinkTree:
    """The links below (and including) body ``root``, breadth-first (see :class:`LinkTree`)."""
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
    body_to_link = {int(b): i for i, b in enumerate(order)}
    T_parent = np.stack(
        [make_transform_np(quat_to_matrix_np(m.body_quat[b]), m.body_pos[b]) for b in order]
    )
    T_parent[0] = np.eye(4)
    ancestors = []
    b = root
    while b != 0:
        ancestors.append(b)
        b = int(m.body_parentid[b])
    return LinkTree(
        bodies=np.asarray(order, dtype=np.int64),
        body_to_link=body_to_link,
        link_names=tuple(m.body(b).name for b in order),
        link_parents=np.asarray(
            [-1] + [body_to_link[int(m.body_parentid[b])] for b in order[1:]], dtype=np.int64
        ),
        link_depth=np.asarray(depth, dtype=np.int64),
        levels=tuple(levels),
        T_parent_link=T_parent,
        above_root=frozenset(ancestors),
    )


def joint_info(m: mujoco.MjModel, j: int, link: int, source: str) -> JointInfo:
    """Joint ``j`` of the model, moving link ``link`` (-1: a locked joint); ``source`` names the
    model in errors."""
    jtype = int(m.jnt_type[j])
    name = m.joint(j).name
    if jtype not in (_MJ_HINGE, _MJ_SLIDE):
        raise InputError(
            source,
            f"joint {name or j!r} is a {_MJ_JOINT_TYPE_NAMES.get(jtype, jtype)} joint; only hinge "
            "and slide joints are supported below the root body",
        )
    if not name:
        raise InputError(source, f"joint {j} below the root body has no name")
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


def read_joints(m: mujoco.MjModel, tree: LinkTree, locked: Sequence[str], source: str, root_body: str) -> JointVector:
    """The joint vector below the root of ``tree`` and the ``locked`` joints above it (see
    :class:`JointVector`); ``source`` names the model in errors."""
    joints: list[JointInfo] = []
    slots: list[list[int]] = [[] for _ in tree.link_names]
    ids: list[int] = []
    for j in range(m.njnt):
        link = tree.body_to_link.get(int(m.jnt_bodyid[j]))
        if link is None or link == 0:
            continue
        slots[link].append(len(joints))
        joints.append(joint_info(m, j, link, source))
        ids.append(j)
    names = tuple(j.name for j in joints)
    width = max([1] + [len(s) for s in slots])

    locked_info = []
    for n in locked:
        j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)
        if j < 0:
            raise InputError(source, f"locked joint {n!r} does not exist")
        if int(m.jnt_bodyid[j]) not in tree.above_root:
            raise InputError(
                source,
                f"locked joint {n!r} is not above the root body {root_body!r}; only joints "
                "of the root body and its ancestors can be locked",
            )
        info = joint_info(m, j, -1, source)
        if not info.lower <= 0.0 <= info.upper:
            raise InputError(source, f"locked joint {n!r} has a range that excludes 0")
        locked_info.append(info)
    return JointVector(
        joints=tuple(joints),
        ids=np.asarray(ids, dtype=np.int64),
        names=names,
        index={n: i for i, n in enumerate(names)},
        slots=np.asarray([s + [len(joints)] * (width - len(s)) for s in slots], dtype=np.int64),
        limits=np.asarray([[j.lower, j.upper] for j in joints], dtype=np.float64).reshape(-1, 2),
        locked=tuple(locked_info),
    )


def read_couplings(
    m: mujoco.MjModel, joints: JointVector, link_depth: IntArray, tolerance: float, source: str,
    declared: Sequence[DeclaredCoupling] = (),
) -> CoupledJoints:
    """The couplings among ``joints`` (tendons, ``<equality joint>``, ``declared``) and the
    free joints (see :class:`CoupledJoints`); ``link_depth`` is the tree's, ``source`` names
    the model in errors."""
    found: dict[str, Coupling] = {}
    for d in declared:
        for field, n in (("joint", d.joint), ("source", d.source)):
            if n not in joints.index:
                raise InputError(source, f"couplings: {field} {n!r} is not a joint of the hand")
    every = [*_tendon_couplings(m, joints, link_depth, tolerance), *_equality_couplings(m, joints, source),
             *(Coupling(joint=d.joint, source=d.source, coef=d.coef, offset=d.offset, tolerance=0.0,
                        tendon="declared", kind="declared") for d in declared)]
    for coupling in every:
        if coupling.joint in found:
            both = f"{found[coupling.joint].tendon}, {coupling.tendon}"
            raise InputError(source, f"joint {coupling.joint!r} is coupled twice ({both})")
        found[coupling.joint] = coupling
    couplings = tuple(found[n] for n in joints.names if n in found)
    dependent = set(found)
    free_joint_names = tuple(n for n in joints.names if n not in dependent)
    J, F = len(joints.names), len(free_joint_names)
    free_col = {n: i for i, n in enumerate(free_joint_names)}
    expand = np.zeros((J, F))
    offset = np.zeros(J)
    for n, i in free_col.items():
        expand[joints.index[n], i] = 1.0
    resolved = set(free_col)
    pending = list(couplings)
    while pending:
        ready = [c for c in pending if c.source in resolved]
        if not ready:
            cycle = ", ".join(c.joint for c in pending)
            raise InputError(source, f"tendon couplings form a cycle among {cycle}")
        for c in ready:
            a, b = joints.index[c.joint], joints.index[c.source]
            expand[a] = c.coef * expand[b]
            offset[a] = c.coef * offset[b] + c.offset
            resolved.add(c.joint)
            pending.remove(c)
    # every row of ``expand`` has one non-zero (a chain of couplings starts at one free joint)
    expand_source = np.argmax(expand != 0, axis=1).astype(np.int64)
    expand_coef = expand[np.arange(J), expand_source]
    assert (np.count_nonzero(expand, axis=1) <= 1).all(), "a joint follows several"
    return CoupledJoints(
        couplings=couplings,
        free_joint_names=free_joint_names,
        expand=expand,
        expand_offset=offset,
        expand_source=expand_source,
        expand_coef=expand_coef,
        free_index=np.asarray([joints.index[n] for n in free_joint_names], dtype=np.int64),
    )


def _tendon_couplings(m: mujoco.MjModel, joints: JointVector, link_depth: IntArray, tolerance: float) -> list[Coupling]:
    """The tight two-joint fixed tendons among ``joints`` (:class:`Coupling`)."""
    out: list[Coupling] = []
    for t in range(m.ntendon):
        adr, num = int(m.tendon_adr[t]), int(m.tendon_num[t])
        if num != 2 or not bool(m.tendon_limited[t]):
            continue
        wraps = range(adr, adr + num)
        if any(int(m.wrap_type[w]) != _MJ_WRAP_JOINT for w in wraps):
            continue
        names = [m.joint(int(m.wrap_objid[w])).name for w in wraps]
        if any(n not in joints.index for n in names):
            continue
        coefs = [float(m.wrap_prm[w]) for w in wraps]
        rank = [
            (int(link_depth[joints.joints[joints.index[n]].link]), joints.index[n])
            for n in names
        ]
        a, b = (0, 1) if rank[0] > rank[1] else (1, 0)
        lo, hi = float(m.tendon_range[t, 0]), float(m.tendon_range[t, 1])
        if coefs[a] == 0.0 or coefs[b] == 0.0:
            continue
        half_width = (hi - lo) / (2.0 * abs(coefs[a]))
        if half_width > tolerance:
            continue
        out.append(Coupling(
            joint=names[a],
            source=names[b],
            coef=-coefs[b] / coefs[a],
            offset=(lo + hi) / (2.0 * coefs[a]),
            tolerance=half_width,
            tendon=m.tendon(t).name,
        ))
    return out


def _equality_couplings(m: mujoco.MjModel, joints: JointVector, source: str) -> list[Coupling]:
    """The active ``<equality joint>`` constraints between two joints of the hand."""
    out = []
    for e in range(m.neq):
        if int(m.eq_type[e]) != int(mujoco.mjtEq.mjEQ_JOINT) or not bool(m.eq_active0[e]):
            continue
        j1, j2 = int(m.eq_obj1id[e]), int(m.eq_obj2id[e])
        if j2 < 0:
            continue
        a, b = m.joint(j1).name, m.joint(j2).name
        if a not in joints.index or b not in joints.index:
            continue
        poly = np.asarray(m.eq_data[e, :5], dtype=np.float64)
        name = m.equality(e).name or f"equality{e}"
        if np.any(poly[2:] != 0.0):
            raise InputError(source, f"equality {name!r} couples {a!r} to {b!r} by a non-linear polynomial; only linear ones are supported")
        # q1 - ref1 = c0 + c1 (q2 - ref2)  (MuJoCo's joint equality is about qpos0)
        r1, r2 = joints.joints[joints.index[a]].reference, joints.joints[joints.index[b]].reference
        out.append(Coupling(joint=a, source=b, coef=float(poly[1]), offset=float(r1 + poly[0] - poly[1] * r2),
                            tolerance=0.0, tendon=name, kind="equality"))
    return out


def read_geoms(
    m: mujoco.MjModel, body_to_link: dict[int, int], exclude: set[str], source: str, *,
    mesh_mode: Literal["box", "fit"] = "box", fit_kinds: Sequence[str] = ("capsule", "box"),
) -> tuple[CollisionPrimitives, tuple[LinkMesh, ...], dict[str, FittedPrimitive]]:
    """The collision primitives, visual meshes and mesh fits of the bodies in ``body_to_link``
    (body id → link), leaving out the collision geoms ``exclude``; ``source`` names the model
    in errors.

    A colliding mesh becomes its geom-frame bounding box (``mesh_mode="box"``) or the
    least-volume primitive among ``fit_kinds`` that contains it (``"fit"``, reported in the
    third result)."""
    fits: dict[str, FittedPrimitive] = {}
    names, types, links, sizes, poses, halves = [], [], [], [], [], []
    visual: list[LinkMesh] = []
    all_names = {m.geom(g).name for g in range(m.ngeom)}
    for n in exclude:
        if n not in all_names:
            raise InputError(source, f"excluded geom {n!r} does not exist")
    for g in range(m.ngeom):
        link = body_to_link.get(int(m.geom_bodyid[g]))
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
        elif gtype == _MJ_MESH and mesh_mode == "fit":
            vertices, faces = _mesh_arrays(m, int(m.geom_dataid[g]))
            try:
                fit = fit_primitive(vertices, faces, tuple(fit_kinds))
            except ValueError as exc:
                raise InputError(source, f"collision mesh of geom {gname!r} cannot be fitted: {exc}") from None
            fits[gname] = fit
            kind = fit.kind
            T_lg = T_lg @ fit.T_mesh_geom
            size = np.asarray(fit.size, dtype=np.float64).copy()
        elif gtype == _MJ_MESH:
            kind = "box"
            centre, half = m.geom_aabb[g, :3], m.geom_aabb[g, 3:]
            T_lg = T_lg @ make_transform_np(np.eye(3), centre)
            size = np.asarray(half, dtype=np.float64).copy()
        else:
            raise InputError(
                source,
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
        halves.append(half_extents(kind, size))
    primitives = CollisionPrimitives(
        names=tuple(names),
        types=np.asarray(types, dtype=np.int64),
        links=np.asarray(links, dtype=np.int64),
        sizes=np.asarray(sizes, dtype=np.float64).reshape(-1, 3),
        T_link_geom=np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4),
        half_extents=np.asarray(halves, dtype=np.float64).reshape(-1, 3),
    )
    return primitives, tuple(visual), fits


def _mesh_arrays(m: mujoco.MjModel, mid: int) -> tuple[FloatArray, IntArray]:
    """Vertices (V, 3) and faces (F, 3) of mesh ``mid``, in the frame of the geoms using it."""
    v0, nv = int(m.mesh_vertadr[mid]), int(m.mesh_vertnum[mid])
    f0, nf = int(m.mesh_faceadr[mid]), int(m.mesh_facenum[mid])
    return np.asarray(m.mesh_vert[v0 : v0 + nv], dtype=np.float64), np.asarray(m.mesh_face[f0 : f0 + nf], dtype=np.int64)


def _geom_mesh(m: mujoco.MjModel, g: int, name: str, link: int, T_lg: FloatArray) -> LinkMesh | None:
    """A non-colliding geom as a link-frame mesh (meshes as stored, primitives tessellated)."""
    gtype = int(m.geom_type[g])
    if gtype == _MJ_MESH:
        vertices, faces = _mesh_arrays(m, int(m.geom_dataid[g]))
        return LinkMesh(name, link, transform_points_np(T_lg, vertices), faces)
    if gtype in _MJ_PRIMITIVE:
        size = np.asarray(m.geom_size[g], dtype=np.float64)
        vertices, faces = tessellate(_MJ_PRIMITIVE[gtype], size)
        return LinkMesh(name, link, transform_points_np(T_lg, vertices), faces)
    return None
