"""Closing onto the target (issue 14): after the optimisation, the hand ends on contact where
the demonstration touched.

The feature energy places the hand; it does not ask the palm and fingers to touch the new
surface, and a transfer is always a few millimetres off. A real hand closes on contact: this
step does so on the target cloud, the way a robot's guarded move and a position-controlled
hand do, before the pose is executed:

1. **Which links touched in the demo**: the links whose collision primitives come within
   :attr:`ClosingConfig.demo_contact_m` of the source cloud at the demo pose.
2. **Palm advance** (a guarded move): if the palm (the root link) touched in the demo, the hand
   moves along the palm normal (:attr:`HandModel.palm_normal`) in steps of ``step_m``, at most
   ``advance_m``, and stops at the first step where the palm is within ``contact_m`` of the
   target cloud; a step that would put any link deeper than ``max_depth_m`` into the cloud is
   not taken, and without contact within reach the hand stays where it was.
3. **Finger closing**: every finger with a link that touched in the demo and none that touches
   now flexes its moving joints (those at least ``min_motion_rad`` from the open hand, in the
   direction away from it: the execution's own closing direction, ``sign(q − q_open)``) in
   steps of ``step_rad``, at most ``close_rad``, and stops at the first step where one of its
   links is within ``contact_m``; a finger that meets nothing within reach keeps its joints.

Frames: world metres; the pose is ``T_world_root``. Everything here reads only the clouds the
method has (the source cloud of the model, the target cloud), never the simulation.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt
import torch
from pydantic import BaseModel, ConfigDict, Field
from scipy.spatial import cKDTree

from sparsedff.hand.penetration import SDF_BY_TYPE, signed_distance
from sparsedff.hand.model import HandModel
from sparsedff.hand.pose import HandPose


class ClosingConfig(BaseModel):
    """Settings of :func:`close_onto` (``enabled=False``: the optimised pose as it is)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    enabled: bool = True
    """Close onto the target after the optimisation (``--no-closing`` turns it off)."""
    demo_contact_m: float = Field(0.006, gt=0)
    """A link within this distance of the source cloud at the demo pose touched in the demo."""
    contact_m: float = Field(0.003, gt=0)
    """A link within this distance of the target cloud touches it."""
    max_depth_m: float = Field(0.005, gt=0)
    """The palm advance never puts a link deeper than this into the target cloud."""
    advance_m: float = Field(0.03, ge=0)
    """Longest palm advance along the palm normal, metres."""
    step_m: float = Field(0.001, gt=0)
    """Step of the palm advance, metres."""
    close_rad: float = Field(0.6, ge=0)
    """Largest extra flexion of a finger's joints, radians."""
    step_rad: float = Field(0.02, gt=0)
    """Step of the finger closing, radians."""
    min_motion_rad: float = Field(0.05, ge=0)
    """Joints closer than this to the open hand do not flex (the execution's squeeze rule)."""


@dataclass(frozen=True)
class Closing:
    """What :func:`close_onto` did.

    Attributes:
        pose: the pose after closing.
        advance_m: how far the palm moved along its normal.
        flexed_rad: extra flexion per finger (named by its base link), for the fingers that
            closed.
        touching_demo: names of the links that touched the source in the demo.
    """

    pose: HandPose
    advance_m: float
    flexed_rad: dict[str, float]
    touching_demo: tuple[str, ...]

    def record(self) -> dict[str, object]:
        """JSON-ready summary (for a transfer result)."""
        return {"advance_m": self.advance_m, "flexed_rad": dict(self.flexed_rad), "touching_demo": list(self.touching_demo)}


def link_clearance(hand: HandModel, T_world_link: torch.Tensor, points: torch.Tensor, cutoff_m: float = 0.01) -> torch.Tensor:
    """Smallest signed distance of the cloud to each link's collision primitives, up to a cutoff.

    Only point–primitive pairs that can be within ``cutoff_m`` at some pose of the batch are
    evaluated: the points within the primitive's bounding sphere, plus how far its centre moves
    over the batch, plus the cutoff, of its centre at the first pose (a kd-tree query). Equal
    to :func:`_naive_link_clearance` (tested).

    Args:
        hand: the hand.
        T_world_link: (B, L, 4, 4) link poses (typically small steps of one motion).
        points: (N, 3) world points.
        cutoff_m: clearances above this are reported as ``+inf``.

    Returns:
        (B, L) metres, negative when points are inside the link; ``+inf`` above the cutoff and
        for links without primitives (or an empty cloud).
    """
    B, L = T_world_link.shape[:2]
    out = torch.full((B, L), float("inf"), dtype=T_world_link.dtype)
    prims = hand.primitives
    if len(points) == 0 or len(prims) == 0:
        return out
    T = hand.posed_primitives(T_world_link).T_world_geom  # (B, P, 4, 4)
    centre = T[:, :, :3, 3]
    moves = torch.linalg.vector_norm(centre - centre[:1], dim=-1).amax(dim=0)
    reach = np.linalg.norm(prims.half_extents, axis=1) + moves.numpy() + cutoff_m
    x = np.asarray(points, dtype=np.float64)
    near = cKDTree(x).query_ball_point(centre[0].numpy(), reach)
    p_idx = np.concatenate([np.full(len(n), i, dtype=np.int64) for i, n in enumerate(near)])
    n_idx = np.concatenate([np.asarray(n, dtype=np.int64) for n in near])
    if not len(n_idx):
        return out
    order = np.argsort(prims.types[p_idx], kind="stable")
    p_idx, n_idx = p_idx[order], n_idx[order]
    G = T[:, torch.as_tensor(p_idx)]  # (B, M, 4, 4)
    local = torch.einsum("bmi,bmij->bmj", torch.as_tensor(x[n_idx], dtype=T.dtype)[None] - G[..., :3, 3], G[..., :3, :3])
    sizes = torch.as_tensor(prims.sizes[p_idx], dtype=T.dtype)
    counts = np.bincount(prims.types[p_idx], minlength=len(SDF_BY_TYPE))
    bounds = np.concatenate([[0], np.cumsum(counts)])
    sdf = torch.cat([fn(local[:, bounds[c]:bounds[c + 1]], sizes[None, bounds[c]:bounds[c + 1]])
                     for c, fn in enumerate(SDF_BY_TYPE) if counts[c]], dim=1)
    per_primitive = torch.full((B, len(prims)), float("inf"), dtype=T.dtype)
    per_primitive = per_primitive.scatter_reduce(1, torch.as_tensor(p_idx).expand(B, -1), sdf, reduce="amin")
    per_primitive = torch.where(per_primitive <= cutoff_m, per_primitive, torch.full_like(per_primitive, float("inf")))
    links = torch.as_tensor(prims.links).expand(B, -1)
    return out.scatter_reduce(1, links, per_primitive, reduce="amin", include_self=True)


def _naive_link_clearance(hand: HandModel, T_world_link: torch.Tensor, points: torch.Tensor, cutoff_m: float = 0.01) -> torch.Tensor:
    """:func:`link_clearance` densely, one link and one pose at a time (the reference)."""
    B, L = T_world_link.shape[:2]
    out = torch.full((B, L), float("inf"), dtype=T_world_link.dtype)
    d = signed_distance(torch.as_tensor(points).to(T_world_link.dtype), hand.posed_primitives(T_world_link))  # (B, N, P)
    for b in range(B):
        for p, link in enumerate(hand.primitives.links):
            value = float(d[b, :, p].min())
            if value <= cutoff_m:
                out[b, link] = min(float(out[b, link]), value)
    return out


def _clearance_at(hand: HandModel, position: npt.NDArray[np.float64], rotation: npt.NDArray[np.float64],
                  q: npt.NDArray[np.float64], points: torch.Tensor, config: ClosingConfig) -> torch.Tensor:
    """(B, L) clearances of B poses given as (B, 3) positions, (B, 3, 3) rotations, (B, J) joints,
    exact up to every distance the config compares with."""
    with torch.no_grad():
        T = hand.forward(torch.as_tensor(position), torch.as_tensor(rotation), torch.as_tensor(q))
        return link_clearance(hand, T, points, cutoff_m=2.0 * max(config.demo_contact_m, config.contact_m))


def demo_contacts(hand: HandModel, demo: HandPose, source_points: npt.ArrayLike, config: ClosingConfig | None = None) -> npt.NDArray[np.bool_]:
    """(L,) which links touched the source cloud in the demo (within ``demo_contact_m``)."""
    config = config or ClosingConfig()
    p, R, q = demo.to_arrays(hand)
    points = torch.as_tensor(np.asarray(source_points, dtype=np.float64))
    return (_clearance_at(hand, p[None], R[None], q[None], points, config)[0] <= config.demo_contact_m).numpy()


def close_onto(hand: HandModel, pose: HandPose, target_points: npt.ArrayLike, touching: npt.ArrayLike,
               config: ClosingConfig | None = None) -> Closing:
    """The palm advance and the finger closing of the module docstring.

    Args:
        hand: the hand.
        pose: the optimised pose on the target.
        target_points: (N, 3) the target cloud, world metres.
        touching: (L,) bool, the links that touched in the demo (:func:`demo_contacts`).
        config: the settings.

    Returns:
        The :class:`Closing` (its pose keeps ``pose``'s other fields).
    """
    config = config or ClosingConfig()
    touching = np.asarray(touching, dtype=bool)
    names = tuple(hand.link_names[i] for i in np.flatnonzero(touching))
    if not config.enabled:
        return Closing(pose, 0.0, {}, names)
    points = torch.as_tensor(np.asarray(target_points, dtype=np.float64))
    p, R, q = pose.to_arrays(hand)
    advance = 0.0
    if touching[0] and hand.palm_normal is not None and config.advance_m > 0:
        steps = np.arange(int(np.floor(config.advance_m / config.step_m + 1e-9)) + 1) * config.step_m
        normal = R @ np.asarray(hand.palm_normal, dtype=np.float64)
        n = len(steps)
        clear = _clearance_at(hand, p[None] + steps[:, None] * normal, np.repeat(R[None], n, 0), np.repeat(q[None], n, 0), points, config)
        safe = np.logical_and.accumulate((clear.amin(dim=1) >= -config.max_depth_m).numpy())
        reached = np.flatnonzero((clear[:, 0] <= config.contact_m).numpy() & safe)
        if len(reached):
            advance = float(steps[reached[0]])
            p = p + advance * normal
    flexed: dict[str, float] = {}
    if config.close_rad > 0:
        q, flexed = _close_fingers(hand, p, R, q, points, touching, config)
    moved = HandPose.from_arrays(hand, p, R, q)
    result = replace(pose, position=moved.position, quaternion_wxyz=moved.quaternion_wxyz, joints={**pose.joints, **moved.joints})
    return Closing(result, advance, flexed, names)


def _close_fingers(hand: HandModel, p: npt.NDArray[np.float64], R: npt.NDArray[np.float64], q: npt.NDArray[np.float64],
                   points: torch.Tensor, touching: npt.NDArray[np.bool_], config: ClosingConfig) -> tuple[npt.NDArray[np.float64], dict[str, float]]:
    """Step 3 of the module docstring: (J,) joints after closing and the flexion per finger."""
    from sparsedff.hand.optimize import free_joint_limits

    clear = _clearance_at(hand, p[None], R[None], q[None], points, config)[0].numpy()
    free = hand.reduce(torch.as_tensor(q[None]))[0].numpy()
    open_free = hand.reduce(torch.as_tensor(hand.default_q()[None]))[0].numpy()
    delta = free - open_free
    direction = hand.closing_sign(delta, config.min_motion_rad, [hand.joint_index(n) for n in hand.free_joint_names])
    joint_link = np.asarray([hand.joints[hand.joint_index(n)].link for n in hand.free_joint_names])
    lo, hi = free_joint_limits(hand)
    chosen: dict[int, npt.NDArray[np.int64]] = {}
    finger_links = hand.finger_links()
    for base, links in finger_links.items():
        joints = np.flatnonzero(np.isin(joint_link, links) & (direction != 0))
        if touching[links].any() and not (clear[links] <= config.contact_m).any() and len(joints):
            chosen[base] = joints
    if not chosen:
        return q, {}
    k = np.arange(1, int(np.floor(config.close_rad / config.step_rad + 1e-9)) + 1)
    step = np.zeros_like(free)
    for joints in chosen.values():
        step[joints] = direction[joints] * config.step_rad
    candidates = np.clip(free[None] + k[:, None] * step[None], lo, hi)
    q_all = hand.expand(torch.as_tensor(candidates)).numpy()
    n = len(k)
    clear_k = _clearance_at(hand, np.repeat(p[None], n, 0), np.repeat(R[None], n, 0), q_all, points, config).numpy()
    final = free.copy()
    flexed: dict[str, float] = {}
    for base, joints in chosen.items():
        hits = np.flatnonzero((clear_k[:, finger_links[base]] <= config.contact_m).any(axis=1))
        if len(hits):
            final[joints] = candidates[hits[0], joints]
            flexed[hand.link_names[base]] = float(k[hits[0]] * config.step_rad)
    return hand.expand(torch.as_tensor(final[None]))[0].numpy(), flexed
