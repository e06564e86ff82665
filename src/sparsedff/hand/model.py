"""A hand as a differentiable, batched kinematic tree built from a MuJoCo-compiled MJCF.

The model is read by :mod:`sparsedff.hand.mjcf` (MuJoCo's compiled arrays are the single source
of truth for joint names, order, limits, couplings, links and geometry); its geometry in link
frames is :mod:`sparsedff.hand.geometry`.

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
  as *locked* (the Shadow Hand's two wrist joints); a pose file may carry them.
* The joint vector ``q`` ``(B, J)`` holds the hinge (rad) and slide (m) joints of the bodies
  below the root, in MuJoCo's joint order; it is the order of :attr:`HandModel.joint_names`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import mujoco
import numpy as np
import numpy.typing as npt
import torch

from sparsedff.errors import InputError
from sparsedff.hand.description import Actuation, HandDescription, match_joints, mjcf_path
from sparsedff.hand.geometry import (
    FloatArray,
    LinkMesh,
    PosedPrimitives,
    primitive_keypoint_radii,
    primitive_keypoints,
    primitive_mesh,
)
from sparsedff.hand.mjcf import read_couplings, read_geoms, read_joints, read_tree
from sparsedff.transforms import make_transform, skew_np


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
        joints: (J,) :class:`~sparsedff.hand.mjcf.JointInfo` of the joint vector, MuJoCo order.
        joint_names: (J,) their names, the order of ``q``.
        joint_limits: (J, 2) float64 lower and upper limits (``±inf`` if unlimited).
        locked: :class:`~sparsedff.hand.mjcf.JointInfo` of each locked joint (above the root; ``link`` = -1).
        locked_joint_names: their names.
        couplings: the couplings: the model's tight two-joint tendons and ``<equality joint>``
            constraints, and the description's declared ones (:class:`~sparsedff.hand.mjcf.Coupling`).
        free_joint_names: (F,) the joints no coupling determines, the optimiser's variables.
        primitives: collision primitives (:class:`~sparsedff.hand.geometry.CollisionPrimitives`).
        visual_meshes: visual geometry as link-frame triangle meshes.
        keypoints: self-penetration keypoints (:class:`~sparsedff.hand.geometry.LinkPoints`).
        keypoint_radii: (K,) the radius of the primitive around each keypoint, metres
            (:func:`~sparsedff.hand.geometry.primitive_keypoint_radii`; the inside term's).
        mesh_fits: colliding mesh geom name → its fitted primitive
            (:class:`~sparsedff.hand.primitive_fit.FittedPrimitive`, with its fit error), for a
            description with ``collision.meshes: fit``; empty otherwise.
        palm_normal: (3,) unit direction the palm faces in the root frame, or ``None``.
        R_root_palm: (3, 3) the hand's *palm frame* in its root frame: y the back of the hand
            (−palm normal), z along the palm toward the fingertips (the description's
            ``finger_axis``, made orthogonal), x = y × z (for a right hand, the thumb side).
            The Shadow Hand's is the identity; the demo search and the execution's back-off
            are written in it.
        description: the :class:`~sparsedff.hand.description.HandDescription` it was read
            with, or ``None``.
        spec: the built-in name or description file that loads it (``None``: built otherwise).
        actuation: how the simulation drives the joints (the description's, else the
            protocol's defaults throughout).
        finger_bases: finger name → its base link index, in link order.
        thumb: the opposing finger's name, or ``None``.
        palm_links: links that count as the palm (default: the root).
        fingertip_links: the distal links the description names.
        close_direction: (J,) int64 how each joint closes (+1, −1, 0), or ``None`` (away
            from the open pose).
        self_collision_exclude: link index pairs the self-penetration term ignores.
        query_points: the description's query-point settings, or ``None``.
        restarts: the description's optimiser restarts, or ``None`` (the optimiser's default).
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
        description: HandDescription | None = None,
        spec: str | None = None,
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
            description: the hand's description (:meth:`from_description`), for what the MJCF
                does not say (declared couplings, fitted collision meshes, the fingers, the
                open pose and closing directions, self-collision exclusions, query points);
                ``None``: every child of the root is a finger, the open hand is at 0 and
                colliding meshes are boxes.
            spec: what ``--hand`` takes to load this hand again (a built-in name or the
                description file), recorded with results; ``None`` if it was built otherwise.
        """
        self.name = name
        self.palm_normal = None if palm_normal is None else tuple(float(v) for v in np.asarray(palm_normal, dtype=np.float64)
                                                                  / np.linalg.norm(palm_normal))
        self.source = source
        self.root_body = root_body
        self.mj_model = model
        self.description = description
        self.spec = spec
        axis = description.finger_axis if description is not None else (0.0, 0.0, 1.0)
        self.R_root_palm = _palm_frame(self.palm_normal, axis, source)
        self._palm_is_root = bool(np.array_equal(self.R_root_palm, np.eye(3)))
        self.actuation = description.actuation if description is not None else Actuation()
        root = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, root_body)
        if root < 0:
            known = ", ".join(model.body(i).name for i in range(model.nbody))
            raise InputError(source, f"root_body: no body named {root_body!r} (bodies: {known})")
        tree = read_tree(model, root)
        self.link_names, self.link_parents, self.link_depth = tree.link_names, tree.link_parents, tree.link_depth
        self._levels, self._T_parent_link = tree.levels, tree.T_parent_link
        joints = read_joints(model, tree, locked_joints, source, root_body)
        self.joints, self.joint_names, self.joint_limits = joints.joints, joints.names, joints.limits
        self._joint_index, self._joint_slots = joints.index, joints.slots
        self.locked = joints.locked
        self.locked_joint_names = tuple(j.name for j in joints.locked)
        declared = description.couplings if description is not None else ()
        coupled = read_couplings(model, joints, tree.link_depth, coupling_tolerance, source, declared)
        self.couplings, self.free_joint_names = coupled.couplings, coupled.free_joint_names
        self._expand, self._expand_offset = coupled.expand, coupled.expand_offset
        self._expand_source, self._expand_coef = coupled.expand_source, coupled.expand_coef
        self._free_index = coupled.free_index
        collision = description.collision if description is not None else None
        self.primitives, self.visual_meshes, self.mesh_fits = read_geoms(
            model, tree.body_to_link, set(exclude_geoms), source,
            mesh_mode=collision.meshes if collision is not None else "box",
            fit_kinds=collision.fit_kinds if collision is not None else ("capsule", "box"),
        )
        self.keypoints = primitive_keypoints(self.primitives, keypoint_spacing)
        self.keypoint_radii = primitive_keypoint_radii(self.primitives, keypoint_spacing)
        self._read_structure(description, source)
        self._cache: dict[tuple[torch.dtype, torch.device], _Constants] = {}

    def _read_structure(self, description: HandDescription | None, source: str) -> None:
        """The fingers, palm, fingertips, open pose, closing directions, self-collision
        exclusions and query points (from ``description``, or the defaults of ``__init__``)."""
        links = {n: i for i, n in enumerate(self.link_names)}

        def link(field: str, n: str) -> int:
            if n not in links:
                raise InputError(source, f"{field}: {n!r} is not a link of the hand (below {self.root_body!r})")
            return links[n]

        if description is None:
            self.finger_bases = {self.link_names[i]: i for i in range(1, self.num_links) if self.link_parents[i] == 0}
            self.thumb = None
            self.palm_links = (self.root_body,)
            self.fingertip_links = ()
            self.query_points = None
            self.restarts = None
            self.self_collision_exclude = ()
            self._open_q = np.clip(np.zeros(self.num_joints), self.joint_limits[:, 0], self.joint_limits[:, 1])
            self.close_direction = None
            return
        named = {f: link(f"fingers.{f}", b) for f, b in description.fingers.items()}
        if 0 in named.values():
            raise InputError(source, "fingers: the root body cannot be a finger's base")
        self.finger_bases = dict(sorted(named.items(), key=lambda kv: kv[1]))
        self.thumb = description.thumb
        self.palm_links = tuple(description.palm_links) or (self.root_body,)
        for n in (*self.palm_links, *description.fingertip_links):
            link("palm_links/fingertip_links", n)
        self.fingertip_links = tuple(description.fingertip_links)
        self.query_points = description.query_points
        self.restarts = description.restarts
        self.self_collision_exclude = tuple((link("self_collision_exclude", a), link("self_collision_exclude", b))
                                            for a, b in description.self_collision_exclude)
        for field, table in (("open_pose", description.open_pose), ("close_direction", description.close_direction)):
            unknown = [k for k in table if k not in self._joint_index and not match_joints(self.joint_names, {k: 0})]
            if unknown:
                raise InputError(source, f"{field}: no joint matches {', '.join(map(repr, unknown))}")
        q = np.zeros(self.num_joints)
        for n, v in description.open_pose.items():
            if n in self._joint_index:
                q[self._joint_index[n]] = v
        self._open_q = np.clip(q, self.joint_limits[:, 0], self.joint_limits[:, 1])
        directions = match_joints(self.joint_names, description.close_direction)
        self.close_direction = (
            np.asarray([directions.get(n, 0) for n in self.joint_names], dtype=np.int64) if directions else None
        )

    @classmethod
    def from_description(cls, description: HandDescription, base: Path | None = None, spec: str | None = None) -> HandModel:
        """Compile the MJCF a ``sparsedff-hand/1`` description names and read the hand it
        describes (``base``: the folder the description's relative paths start from; ``spec``:
        see :class:`HandModel`)."""
        path = mjcf_path(description, base)
        return cls(
            _compile(path),
            description.root_body,
            name=description.name,
            source=str(path),
            locked_joints=description.locked_joints,
            exclude_geoms=description.collision.exclude_geoms,
            coupling_tolerance=description.coupling_tolerance,
            keypoint_spacing=description.keypoint_spacing_m,
            palm_normal=description.palm_normal,
            description=description,
            spec=spec,
        )

    def back_world(self, R_world_root: FloatArray) -> FloatArray:
        """(3,) world direction of the back of the hand (−palm normal) for a root rotation
        ``R_world_root`` (3, 3): the way the hand backs off to its pre-grasp."""
        if self._palm_is_root:
            return R_world_root[:, 1]
        return R_world_root @ self.R_root_palm[:, 1]

    def palm_to_root(self, R_world_palm: FloatArray) -> FloatArray:
        """(3, 3) ``R_world_root`` of a palm-frame rotation ``R_world_palm`` (see :attr:`R_root_palm`)."""
        return R_world_palm if self._palm_is_root else R_world_palm @ self.R_root_palm.T

    def record(self) -> dict[str, str | None]:
        """What results record of the hand: its ``name``, the ``spec`` that loads it and its MJCF."""
        return {"name": self.name, "spec": self.spec, "mjcf": self.source}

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
        return cls(
            _compile(path),
            root_body,
            name=name if name is not None else path.stem,
            source=str(path),
            locked_joints=locked_joints,
            exclude_geoms=exclude_geoms,
            coupling_tolerance=coupling_tolerance,
            keypoint_spacing=keypoint_spacing,
            palm_normal=palm_normal,
        )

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
        """The open hand ``(J,)``: the description's ``open_pose`` (zeros by default), clipped
        into the limits."""
        return self._open_q.copy()

    def closing_sign(self, delta: FloatArray, min_motion: float, joints: npt.ArrayLike | None = None) -> FloatArray:
        """Closing direction (+1, −1, 0) of joints that moved ``delta`` from the open hand:
        0 where ``|delta| < min_motion``, else the description's ``close_direction`` where it
        names one, else ``sign(delta)``. ``joints``: the indices ``delta`` is of (default all J)."""
        delta = np.asarray(delta, dtype=np.float64)
        direction = np.sign(delta)
        if self.close_direction is not None:
            declared = self.close_direction if joints is None else self.close_direction[np.asarray(joints)]
            direction = declared.astype(np.float64)
        return np.where(np.abs(delta) >= min_motion, direction, 0.0)

    def synergy(self, kind: Literal["grasp", "touch"] = "grasp") -> FloatArray:
        """(J, 2) range of each joint's target in the description's ``kind`` synergy (the demo
        search's finger shapes); joints that follow a coupling have none (zeros).

        Raises:
            InputError: a free joint has no range (or the hand has no description).
        """
        table = getattr(self.description.synergy, kind) if self.description is not None else {}
        ranges = match_joints(self.joint_names, table)
        out = np.zeros((self.num_joints, 2))
        coupled = {c.joint for c in self.couplings}
        for i, name in enumerate(self.joint_names):
            if name in ranges:
                out[i] = ranges[name]
            elif name not in coupled:
                raise InputError(self.name, f"synergy.{kind}: no range for joint {name!r} (the demo search needs one for every free joint)")
        return out

    def fingertip_indices(self) -> list[int]:
        """Link indices of the fingertips: the description's ``fingertip_links``, else the
        tree's leaves, in link order."""
        if self.fingertip_links:
            return sorted(self.link_index(n) for n in self.fingertip_links)
        parents = {int(i) for i in self.link_parents if i >= 0}
        return [i for i in range(self.num_links) if i not in parents]

    def finger_links(self) -> dict[int, npt.NDArray[np.int64]]:
        """Each finger as its base link → the links of its subtree (base order); links under no
        finger base (e.g. a frame body beside the fingers) belong to none."""
        bases = set(self.finger_bases.values())
        out: dict[int, list[int]] = {b: [] for b in sorted(bases)}
        for link in range(1, self.num_links):
            a = link
            while a not in bases and a != 0:
                a = int(self.link_parents[a])
            if a != 0:
                out[a].append(link)
        return {b: np.asarray(v, dtype=np.int64) for b, v in out.items()}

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
            primitive_mesh(self.primitives, i) for i in range(len(self.primitives))
        )

    def __repr__(self) -> str:
        return (
            f"HandModel(name={self.name!r}, root={self.root_body!r}, links={self.num_links}, "
            f"joints={self.num_joints}, couplings={len(self.couplings)}, primitives={len(self.primitives)})"
        )


def _compile(path: Path) -> mujoco.MjModel:
    """Compile an MJCF (or URDF) file; an :class:`InputError` naming it if MuJoCo cannot."""
    if not path.is_file():
        raise InputError(path, "no such file")
    try:
        return mujoco.MjModel.from_xml_path(str(path))
    except ValueError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else "unknown error"
        raise InputError(path, f"mujoco cannot compile it: {first}") from None


def _palm_frame(palm_normal: Sequence[float] | None, finger_axis: Sequence[float], source: str) -> FloatArray:
    """(3, 3) ``R_root_palm`` (:attr:`HandModel.R_root_palm`); the identity without a palm normal."""
    if palm_normal is None:
        return np.eye(3)
    y = -np.asarray(palm_normal, dtype=np.float64)
    z = np.asarray(finger_axis, dtype=np.float64)
    z = z - float(z @ y) * y
    if np.linalg.norm(z) < 1e-6:
        raise InputError(source, "finger_axis: must not be parallel to palm_normal")
    z = z / np.linalg.norm(z)
    R = np.stack([np.cross(y, z), y, z], axis=1)
    R[np.abs(R) < 1e-15] = 0.0
    return R
