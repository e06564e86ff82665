"""Energies of the end-effector optimisation (paper §3.3, eq. 4–6; DexGraspNet conventions).

``E(β) = E_feat + λpen·E_pen + λspen·E_spen + λpose·E_pose`` with the paper's λ = 0.1, 0.01,
0.01 (:class:`EnergyWeights`). Every term returns one value per batch element ``(B,)`` and is
differentiable with respect to its tensor inputs.

* :func:`e_feature` — mean absolute difference of the query points' features, averaged over
  points and channels (the paper's ``|·|``; ``torch.nn.L1Loss`` with its default mean, as in
  the reference code).
* :func:`e_penetration` — ``Σ_x∈X 1[x inside the hand] · d(x, ∂hand)``: for every object point
  the depth inside the hand's collision primitives, summed over points. A point inside several
  overlapping primitives counts once, with its largest depth (``-min_i sdf_i``, the depth
  inside their union as the signed distance of a union is the minimum); ``combine="sum"``
  adds the depths instead.
* :func:`e_self_penetration` — ``Σ_{p≠q} max(δ - ‖p - q‖, 0)`` over keypoints on different
  links, δ = 2 cm, summed over ordered pairs as the paper's double sum (each unordered pair
  counts twice). Pairs on the same link and on *adjacent* links are left out: link ``a`` and
  its nearest ancestor that carries keypoints (e.g. a proximal phalanx and the palm, across
  the geometry-less knuckle body), because they touch at their joint by construction.
* :func:`e_joint_limits` — ``Σ_j max(lo_j - q_j, 0) + max(q_j - hi_j, 0)``, the L1 violation.
* :func:`e_surface_distance` — beyond the paper, ``λdist · E_dist``: the mean change of each
  query point's distance to the object surface against the demonstration (off with
  ``surface_distance=0``; see the function).
* :func:`e_joint_prior` — beyond the paper, ``λprior · E_prior``: the free joints' mean
  distance to the demonstration's (off with ``joint_prior=0``).

Signed distances of the primitives (metres, negative inside), in the primitive's frame:
sphere, capsule (axis z), cylinder (axis z) and box are exact. The ellipsoid uses the
first-order estimate ``f/|∇f|`` with ``f = |p/r| - 1`` (Quilez's ``k0(k0-1)/k1``), exact on the
principal axes near the surface; inside it is capped at the smallest semi-axis, the largest
depth any inside point can have.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
import torch
from pydantic import BaseModel, ConfigDict, Field

from sparsedff.hand.geometry import PRIMITIVE_TYPES, PosedPrimitives
from sparsedff.hand.model import HandModel

_EPS2 = 1e-24


#: Default λdist of the surface-distance term (per metre), chosen on validation placements.
SURFACE_DISTANCE_WEIGHT = 0.5
#: Default λprior of the joint-prior term (per radian), chosen on validation placements.
JOINT_PRIOR_WEIGHT = 0.0


class EnergyWeights(BaseModel):
    """Weights of the energy terms; the defaults are the paper's (λpen, λspen, λpose)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    feature: float = Field(1.0, ge=0, description="Weight of the feature term E_feat.")
    penetration: float = Field(0.1, ge=0, description="λpen, weight of hand–object penetration.")
    self_penetration: float = Field(0.01, ge=0, description="λspen, weight of self-penetration.")
    joint_limits: float = Field(0.01, ge=0, description="λpose, weight of the joint-limit term.")
    self_penetration_delta_m: float = Field(
        0.02, gt=0, description="δ of the self-penetration term, metres (2 cm as in DexGraspNet)."
    )
    surface_distance: float = Field(
        SURFACE_DISTANCE_WEIGHT, ge=0,
        description="λdist, weight of E_dist per metre (not in the paper; 0 turns it off; chosen on "
        "validation placements, docs/hand.md).",
    )
    surface_distance_cap_m: float = Field(
        0.05, gt=0, description="Distances beyond this count as this in E_dist (the field's cutoff)."
    )
    joint_prior: float = Field(
        JOINT_PRIOR_WEIGHT, ge=0,
        description="λprior, weight of E_prior per radian: the free joints' mean distance to the demo's "
        "(not in the paper; 0 turns it off; chosen on validation placements, docs/hand.md).",
    )


@dataclass(frozen=True)
class EnergyTerms:
    """The energy terms of a batch, each ``(B,)``; ``surface_distance`` and ``joint_prior`` are
    ``None`` when their term is off."""

    feature: torch.Tensor
    penetration: torch.Tensor
    self_penetration: torch.Tensor
    joint_limits: torch.Tensor
    surface_distance: torch.Tensor | None = None
    joint_prior: torch.Tensor | None = None

    def total(self, weights: EnergyWeights | None = None) -> torch.Tensor:
        """(B,) weighted sum."""
        w = weights or EnergyWeights()
        total = (
            w.feature * self.feature
            + w.penetration * self.penetration
            + w.self_penetration * self.self_penetration
            + w.joint_limits * self.joint_limits
        )
        if self.surface_distance is not None:
            total = total + w.surface_distance * self.surface_distance
        if self.joint_prior is not None:
            total = total + w.joint_prior * self.joint_prior
        return total

    def as_dict(self, index: int, weights: EnergyWeights | None = None) -> dict[str, float]:
        """One batch element as the ``energy`` object of a result file (DESIGN §3.3);
        ``surface_distance`` and ``joint_prior`` only when their term is on."""
        out = {
            "total": float(self.total(weights)[index]),
            "feature": float(self.feature[index]),
            "penetration": float(self.penetration[index]),
            "self_penetration": float(self.self_penetration[index]),
            "joint_limits": float(self.joint_limits[index]),
        }
        if self.surface_distance is not None:
            out["surface_distance"] = float(self.surface_distance[index])
        if self.joint_prior is not None:
            out["joint_prior"] = float(self.joint_prior[index])
        return out


# ---------------------------------------------------------------------- signed distances


def _norm(v: torch.Tensor) -> torch.Tensor:
    """Euclidean norm over the last axis with a finite gradient at 0."""
    return torch.sqrt((v * v).sum(-1) + _EPS2)


def sdf_sphere(p: torch.Tensor, size: torch.Tensor) -> torch.Tensor:
    """Points ``(..., 3)`` in the sphere's frame, sizes ``(..., 3)`` (r, -, -) → ``(...)``."""
    return _norm(p) - size[..., 0]


def sdf_capsule(p: torch.Tensor, size: torch.Tensor) -> torch.Tensor:
    """Capsule along z, sizes (r, half_length, -): distance to the axis segment minus r."""
    z = torch.minimum(torch.maximum(p[..., 2], -size[..., 1]), size[..., 1])
    axis_point = torch.stack([torch.zeros_like(z), torch.zeros_like(z), z], -1)
    return _norm(p - axis_point) - size[..., 0]


def sdf_box(p: torch.Tensor, size: torch.Tensor) -> torch.Tensor:
    """Box with half extents (hx, hy, hz), exact."""
    q = p.abs() - size
    return _norm(torch.relu(q)) + torch.clamp(q.max(-1).values, max=0.0)


def sdf_cylinder(p: torch.Tensor, size: torch.Tensor) -> torch.Tensor:
    """Cylinder along z, sizes (r, half_length, -), exact."""
    d = torch.stack([_norm(p[..., :2]) - size[..., 0], p[..., 2].abs() - size[..., 1]], -1)
    return _norm(torch.relu(d)) + torch.clamp(d.max(-1).values, max=0.0)


def sdf_ellipsoid(p: torch.Tensor, size: torch.Tensor) -> torch.Tensor:
    """Ellipsoid with semi-axes (a, b, c), approximate (module docstring)."""
    k0 = _norm(p / size)
    k1 = _norm(p / (size * size))
    estimate = k0 * (k0 - 1.0) / k1.clamp_min(1e-12)
    smallest = size.min(-1).values
    inside = torch.where(k1 > 1e-9, torch.maximum(estimate, -smallest), -smallest)
    return torch.where(k0 >= 1.0, estimate, inside)


#: Signed-distance function of each primitive type, in :data:`PRIMITIVE_TYPES` order.
SDF_BY_TYPE: tuple[Callable[[torch.Tensor, torch.Tensor], torch.Tensor], ...] = tuple(
    {"sphere": sdf_sphere, "capsule": sdf_capsule, "ellipsoid": sdf_ellipsoid,
     "cylinder": sdf_cylinder, "box": sdf_box}[name]
    for name in PRIMITIVE_TYPES
)


def _as_batched(points: torch.Tensor, B: int) -> torch.Tensor:
    if points.ndim == 2:
        return points.unsqueeze(0).expand(B, -1, -1)
    if points.ndim != 3 or points.shape[0] != B or points.shape[2] != 3:
        raise ValueError(f"points must be (N, 3) or ({B}, N, 3), got {tuple(points.shape)}")
    return points


def signed_distance(points: torch.Tensor, posed: PosedPrimitives) -> torch.Tensor:
    """Signed distance of every point to every primitive, dense.

    Args:
        points: (N, 3) or (B, N, 3) world points.
        posed: primitives at B poses.

    Returns:
        (B, N, P) signed distances, metres, negative inside.
    """
    T = posed.T_world_geom
    B, P = T.shape[:2]
    x = _as_batched(points, B)
    if P == 0:
        return x.new_zeros(B, x.shape[1], 0)
    local = (x.unsqueeze(1) - T[:, :, None, :3, 3]) @ T[:, :, :3, :3]
    prims = posed.primitives
    sizes = torch.as_tensor(prims.sizes, dtype=T.dtype, device=T.device)
    parts, order = [], []
    for code, fn in enumerate(SDF_BY_TYPE):
        sel = np.flatnonzero(prims.types == code)
        if sel.size:
            index = torch.as_tensor(sel, device=T.device)
            parts.append(fn(local[:, index], sizes[index][None, :, None, :]))
            order.append(sel)
    inverse = torch.as_tensor(np.argsort(np.concatenate(order)), device=T.device)
    return torch.cat(parts, dim=1)[:, inverse].transpose(1, 2)


# ---------------------------------------------------------------------- energies


def e_feature(f_src: torch.Tensor, f_tgt: torch.Tensor) -> torch.Tensor:
    """Feature term: mean over points and channels of ``|f_src - f_tgt|``.

    Args:
        f_src: (Q, C) or (B, Q, C) features of the demonstration's query points.
        f_tgt: (B, Q, C) features of the candidate poses' query points.

    Returns:
        (B,)
    """
    return (f_src - f_tgt).abs().mean(dim=(-2, -1))


def e_surface_distance(d_src: torch.Tensor, d_tgt: torch.Tensor, cap_m: float = 0.05) -> torch.Tensor:
    """Surface-distance term: mean over points of ``|min(d_tgt, cap) − min(d_src, cap)|``.

    Each hand query point should keep the distance to the object's surface (the nearest cloud
    point) that it had in the demonstration. The feature term alone does not ask for this
    where the features of the two objects differ (another instance or category): far from
    every cloud point the field fades to the neutral feature, and a hand hovering off the
    object can then match the demo's many off-surface points better than a hand at a
    dissimilar surface. Not in the paper (docs/hand.md measures it).

    Args:
        d_src: (Q,) distances of the demo's query points to the source cloud, metres.
        d_tgt: (B, Q) distances of the candidates' query points to the target cloud.
        cap_m: distances beyond this count as this.

    Returns:
        (B,) metres.
    """
    return (d_tgt.clamp(max=cap_m) - d_src.clamp(max=cap_m)).abs().mean(dim=-1)


def e_joint_prior(q_free: torch.Tensor, q_prior: torch.Tensor) -> torch.Tensor:
    """Joint-prior term: mean over the free joints of ``|q − q_prior|``.

    The feature term hardly constrains the joints: starting at the true pose with perfect
    features, it alone moves the drill demo's joints by 0.06–0.12 rad rms (docs/benchmark.md,
    the diagnosis), and a grasp like the drill's fails under joint errors of that size. This
    keeps the demo's hand shape where nothing in the target asks for another. Not in the paper.

    Args:
        q_free: (B, F) free joints of the candidates.
        q_prior: (F,) free joints of the demonstration.

    Returns:
        (B,) radians.
    """
    return (q_free - q_prior).abs().mean(dim=-1)


@torch.no_grad()
def _near_pairs(
    x: torch.Tensor,
    T_world_geom: torch.Tensor,
    half_extents: npt.NDArray[np.float64],
    margin: float = 1e-3,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Point–primitive pairs (b, p, n) with point ``x[b, n]`` inside primitive p's bounding box.

    Args:
        x: (N, 3) world points shared by the batch, or (B, N, 3).
        T_world_geom: (B, P, 4, 4) primitive poses.
        half_extents: (P, 3) bounding-box half extents in the primitives' frames.
        margin: added to the half extents, metres (an extra pair only costs time).

    Returns:
        ``(b, p, n)``, each (M,) int64, in increasing ``(b, p, n)`` order.

    Two stages. First the primitives' boxes that can hold a point at all: a box's world
    axis-aligned bounding box (centre ± ``|R|·half``) must overlap the points' (per batch
    element); during an optimisation only a few of the B·P boxes do (on the synthetic benchmark
    2.7 of 288 per iteration). Then, for those, the local coordinates of all points divided by
    the half extents from one matmul on homogeneous points in a (M', 3, N) layout, and the box
    test as a few contiguous elementwise passes against the scalar 1 (numpy finds the hits on
    the CPU, several times faster than ``torch.nonzero``). A pair whose point lies within float
    rounding of a box face may come out either way; such a point is ``margin`` away from the
    primitive, so its depth is 0 either way.
    """
    B, P = T_world_geom.shape[:2]
    N = x.shape[-2]
    empty = torch.zeros(0, dtype=torch.int64, device=x.device)
    if B * P == 0 or N == 0:
        return empty, empty, empty
    half = torch.as_tensor(half_extents, dtype=x.dtype, device=x.device) + margin
    R = T_world_geom[:, :, :3, :3]
    centre = T_world_geom[:, :, :3, 3]
    reach = (R.abs() @ half.unsqueeze(-1)).squeeze(-1)  # (B, P, 3) world half extents of the box
    lo, hi = x.amin(dim=-2), x.amax(dim=-2)  # (3,) or (B, 3)
    if x.ndim == 3:
        lo, hi = lo[:, None], hi[:, None]
    overlap = ((centre + reach >= lo) & (centre - reach <= hi)).all(-1).view(-1)
    if overlap.device.type == "cpu":
        boxes = torch.from_numpy(np.flatnonzero(overlap.numpy()))
    else:
        boxes = overlap.nonzero().squeeze(1)
    if boxes.numel() == 0:
        return empty, empty, empty
    kb, kp = boxes // P, boxes % P
    R_t = R[kb, kp].transpose(-1, -2) / half[kp][:, :, None]
    offset = R_t @ centre[kb, kp].unsqueeze(-1)
    rows = torch.cat([R_t, -offset], dim=-1)  # (M', 3, 4)
    x_h = torch.cat([x, x.new_ones(x.shape[:-1] + (1,))], dim=-1)
    if x.ndim == 2:
        scaled = (rows.reshape(-1, 4) @ x_h.T).abs_().view(-1, 3, N)
    else:
        scaled = torch.bmm(rows, x_h.index_select(0, kb).transpose(1, 2)).abs_()
    extent = torch.maximum(scaled[:, 0], scaled[:, 1])
    extent = torch.maximum(extent, scaled[:, 2], out=extent)
    if extent.device.type == "cpu":
        flat = torch.from_numpy(np.flatnonzero(extent.numpy() < 1.0))
    else:
        flat = (extent < 1.0).view(-1).nonzero().squeeze(1)
    box = flat // N
    return kb.index_select(0, box), kp.index_select(0, box), flat % N


def e_penetration(
    object_points: torch.Tensor, posed: PosedPrimitives, *, combine: Literal["max", "sum"] = "max"
) -> torch.Tensor:
    """Hand–object penetration: summed depth of the object points inside the hand.

    Only point–primitive pairs with the point inside the primitive's bounding box are
    evaluated exactly (the boxes are tested without gradient, :func:`_near_pairs`), so the
    costly part follows the number of points near the hand, not ``B·N·P``.

    Args:
        object_points: (N, 3) or (B, N, 3) world points of the object (scene) cloud.
        posed: the hand's collision primitives at B poses.
        combine: ``"max"`` counts a point inside several primitives once with its largest
            depth; ``"sum"`` adds its depths.

    Returns:
        (B,) metres (summed over points).
    """
    T = posed.T_world_geom
    B, P = T.shape[:2]
    x = _as_batched(object_points, B)
    N = x.shape[1]
    prims = posed.primitives
    shared = object_points.ndim == 2
    b, p, n = _near_pairs(object_points if shared else x, T, prims.half_extents)
    codes = prims.types[p.cpu().numpy()]
    order = torch.from_numpy(np.argsort(codes, kind="stable")).to(T.device)
    counts = np.bincount(codes, minlength=len(PRIMITIVE_TYPES))
    b, p, n = b[order], p[order], n[order]
    flat = b * N + n
    G = T.reshape(B * P, 16).index_select(0, b * P + p).view(-1, 4, 4)
    points = object_points.index_select(0, n) if shared else x.reshape(B * N, 3).index_select(0, flat)
    local = torch.einsum("mi,mij->mj", points - G[:, :3, 3], G[:, :3, :3])
    sizes = torch.as_tensor(prims.sizes, dtype=T.dtype, device=T.device).index_select(0, p)
    bounds = np.concatenate([[0], np.cumsum(counts)])
    sdf = torch.cat(
        [local.new_zeros(0)]
        + [
            fn(local[bounds[c] : bounds[c + 1]], sizes[bounds[c] : bounds[c + 1]])
            for c, fn in enumerate(SDF_BY_TYPE)
            if counts[c]
        ]
    )
    depth = torch.relu(-sdf)
    base = x.new_zeros(B * N)
    if combine == "max":
        per_point = base.scatter_reduce(0, flat, depth, reduce="amax", include_self=True)
    else:
        per_point = base.index_add(0, flat, depth)
    return per_point.view(B, N).sum(1)


def _cache_key(link_ids: npt.ArrayLike, link_parents: npt.ArrayLike | None) -> tuple[bytes, bytes | None]:
    ids = np.ascontiguousarray(np.asarray(link_ids, dtype=np.int64)).tobytes()
    if link_parents is None:
        return ids, None
    return ids, np.ascontiguousarray(np.asarray(link_parents, dtype=np.int64)).tobytes()


@functools.lru_cache(maxsize=16)
def _pairs(link_ids: bytes, link_parents: bytes | None) -> tuple[npt.NDArray[np.int64], ...]:
    ids = np.frombuffer(link_ids, dtype=np.int64)
    carrying = set(ids.tolist())
    geometric_parent: dict[int, int] = {}
    if link_parents is not None:
        parents = np.frombuffer(link_parents, dtype=np.int64)
        for link in carrying:
            a = int(parents[link])
            while a >= 0 and a not in carrying:
                a = int(parents[a])
            geometric_parent[link] = a
    gp = np.asarray([geometric_parent.get(int(l), -1) for l in ids], dtype=np.int64)
    i, j = np.triu_indices(len(ids), k=1)
    keep = (ids[i] != ids[j]) & (gp[i] != ids[j]) & (gp[j] != ids[i])
    return i[keep], j[keep]


@functools.lru_cache(maxsize=16)
def _pair_mask(link_ids: bytes, link_parents: bytes | None) -> npt.NDArray[np.bool_]:
    K = len(link_ids) // 8
    i, j = _pairs(link_ids, link_parents)
    mask = np.zeros((K, K), dtype=np.bool_)
    mask[i, j] = True
    return mask


def self_penetration_pairs(
    link_ids: npt.ArrayLike, link_parents: npt.ArrayLike | None = None
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Keypoint pairs ``(i, j)``, ``i < j``, that the self-penetration term looks at.

    Args:
        link_ids: (K,) link of each keypoint.
        link_parents: (L,) parent link of each link (-1 for the root); without it only pairs
            on the same link are left out.
    """
    i, j = _pairs(*_cache_key(link_ids, link_parents))
    return i, j


def e_self_penetration(
    keypoints: torch.Tensor,
    link_ids: npt.ArrayLike,
    delta: float = 0.02,
    *,
    link_parents: npt.ArrayLike | None = None,
) -> torch.Tensor:
    """Self-penetration: ``Σ_{p≠q} max(δ - ‖p - q‖, 0)`` over keypoints of non-adjacent links.

    Args:
        keypoints: (B, K, 3) world keypoints (:meth:`HandModel.keypoints_world`).
        link_ids: (K,) link of each keypoint.
        delta: δ, metres.
        link_parents: (L,) link parents (:attr:`HandModel.link_parents`) to leave out adjacent
            links; ``None`` leaves out only same-link pairs.

    Returns:
        (B,) metres, each unordered pair counted twice (ordered pairs, as in the paper).

    Distances come from one batched Gram matrix of the centred keypoints (cheaper on the CPU
    than gathering the pairs); the centring keeps float32 cancellation below 1e-7 m.
    """
    pairs = _pair_mask(*_cache_key(link_ids, link_parents))
    mask = torch.from_numpy(pairs).to(dtype=keypoints.dtype, device=keypoints.device)
    c = keypoints - keypoints.mean(dim=1, keepdim=True)
    sq = (c * c).sum(-1)
    d2 = torch.baddbmm(sq.unsqueeze(-1) + sq.unsqueeze(-2), c, c.transpose(1, 2), alpha=-2.0)
    d = torch.sqrt(d2.clamp_min(1e-12))
    return 2.0 * (torch.relu(delta - d) * mask).sum(dim=(-2, -1))


def e_joint_limits(q: torch.Tensor, lower: torch.Tensor, upper: torch.Tensor) -> torch.Tensor:
    """Joint-limit term: L1 violation ``Σ_j max(lo_j - q_j, 0) + max(q_j - hi_j, 0)``.

    Args:
        q: (B, J) joint vector.
        lower, upper: (J,) limits (``±inf`` for unlimited joints).

    Returns:
        (B,) radians (metres for slides).
    """
    return (torch.relu(lower - q) + torch.relu(q - upper)).sum(-1)


def energy_terms(
    hand: HandModel,
    T_world_link: torch.Tensor,
    q: torch.Tensor,
    object_points: torch.Tensor,
    f_src: torch.Tensor,
    f_tgt: torch.Tensor,
    weights: EnergyWeights | None = None,
) -> EnergyTerms:
    """All four terms for a batch of hand poses.

    Args:
        hand: the hand.
        T_world_link: (B, L, 4, 4) from :meth:`HandModel.forward`.
        q: (B, J) the joint vector that produced it.
        object_points: (N, 3) or (B, N, 3) the scene cloud.
        f_src: (Q, C) or (B, Q, C) demonstration features at the query points.
        f_tgt: (B, Q, C) target features at the query points.
        weights: gives δ of the self-penetration term.
    """
    w = weights or EnergyWeights()
    lower, upper = hand.limits(q.dtype, q.device)
    return EnergyTerms(
        feature=e_feature(f_src, f_tgt),
        penetration=e_penetration(object_points, hand.posed_primitives(T_world_link)),
        self_penetration=e_self_penetration(
            hand.keypoints_world(T_world_link),
            hand.keypoints.links,
            w.self_penetration_delta_m,
            link_parents=hand.link_parents,
        ),
        joint_limits=e_joint_limits(q, lower, upper),
    )
