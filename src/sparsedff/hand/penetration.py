"""Signed distances of the hand's collision primitives and the penetration term ``E_pen``.

Signed distances of the primitives (metres, negative inside), in the primitive's frame:
sphere, capsule (axis z), cylinder (axis z) and box are exact. The ellipsoid uses the
first-order estimate ``f/|∇f|`` with ``f = |p/r| - 1`` (Quilez's ``k0(k0-1)/k1``), exact on the
principal axes near the surface; inside it is capped at the smallest semi-axis, the largest
depth any inside point can have.

:func:`e_penetration` — ``Σ_x∈X 1[x inside the hand] · d(x, ∂hand)``: for every object point
the depth inside the hand's collision primitives, summed over points. A point inside several
overlapping primitives counts once, with its largest depth (``-min_i sdf_i``, the depth inside
their union as the signed distance of a union is the minimum); ``combine="sum"`` adds the
depths instead. :func:`signed_distance` is the dense reference (every point against every
primitive).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

import numpy as np
import numpy.typing as npt
import torch

from sparsedff.hand.geometry import PRIMITIVE_TYPES, PosedPrimitives

_EPS2 = 1e-24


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
