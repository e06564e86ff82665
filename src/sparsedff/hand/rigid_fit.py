"""Robust rigid fitting of putative correspondences (the feature-guided initial guess of
:mod:`sparsedff.hand.init`): batched weighted Kabsch, and RANSAC over 3-point samples checked by
their edge lengths, refined on the inliers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

#: Source and target edge lengths of a RANSAC sample must agree within this ratio (open3d's
#: ``CorrespondenceCheckerBasedOnEdgeLength`` default 0.9).
EDGE_RATIO = 0.9


@dataclass(frozen=True)
class RigidFit:
    """A robust rigid fit ``y ≈ R x + t`` of correspondences.

    Attributes:
        T: (4, 4) float64 the transform (``T_tgt_src`` for the feature-guided guess).
        inliers: (M,) bool inlier mask over the correspondences.
        rmse: root-mean-square residual of the inliers, metres (inf without inliers).
    """

    T: FloatArray
    inliers: npt.NDArray[np.bool_]
    rmse: float

    @property
    def num_inliers(self) -> int:
        """Number of inliers."""
        return int(self.inliers.sum())

    @property
    def inlier_fraction(self) -> float:
        """Inliers / correspondences (0 for no correspondences)."""
        return float(self.inliers.mean()) if self.inliers.size else 0.0


def kabsch(
    x: npt.ArrayLike, y: npt.ArrayLike, weights: npt.ArrayLike | None = None
) -> tuple[FloatArray, FloatArray]:
    """Least-squares rigid fit ``y ≈ R x + t``, batched.

    Args:
        x, y: (..., M, 3) corresponding points.
        weights: (..., M) non-negative weights (default uniform); a zero-weight batch element
            gets the identity.

    Returns:
        ``R`` (..., 3, 3) with det +1 and ``t`` (..., 3).
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    w = np.ones(x.shape[:-1]) if weights is None else np.asarray(weights, dtype=np.float64)
    total = w.sum(-1, keepdims=True)
    wn = np.where(total > 0, w / np.where(total > 0, total, 1.0), 0.0)
    cx = (wn[..., None] * x).sum(-2)
    cy = (wn[..., None] * y).sum(-2)
    H = np.einsum("...m,...mi,...mj->...ij", wn, x - cx[..., None, :], y - cy[..., None, :])
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.swapaxes(-1, -2) @ U.swapaxes(-1, -2)))
    d = np.where(d == 0, 1.0, d)
    D = np.broadcast_to(np.eye(3), H.shape).copy()
    D[..., 2, 2] = d
    R = Vt.swapaxes(-1, -2) @ D @ U.swapaxes(-1, -2)
    t = cy - (R @ cx[..., None])[..., 0]
    return R, t


def ransac_rigid(
    x: npt.ArrayLike,
    y: npt.ArrayLike,
    *,
    threshold: float = 0.015,
    samples: int = 2000,
    seed: int = 0,
    min_span: float = 0.01,
    refine_rounds: int = 10,
) -> RigidFit:
    """Robust rigid fit ``y ≈ R x + t`` of putative correspondences ``x[i] ↔ y[i]``.

    1. ``samples`` random 3-correspondence samples; a sample is kept only if each of its three
       source edges is at least ``min_span`` long and agrees with its target edge within
       :data:`EDGE_RATIO`.
    2. Kabsch on every kept sample at once; the hypothesis with the most correspondences whose
       residual ``‖R x + t − y‖`` is below ``threshold`` wins (ties: the smaller summed inlier
       residual).
    3. Kabsch on its inliers, re-select the inliers, repeat until they stop changing (at most
       ``refine_rounds`` times).

    Args:
        x, y: (M, 3) source and target points of the correspondences, metres.
        threshold: inlier residual, metres.
        samples: hypotheses drawn.
        seed: seed of the draw (the result is deterministic for a seed).
        min_span: shortest sample edge, metres (rejects degenerate, nearly collinear samples).
        refine_rounds: most refinement rounds.

    Returns:
        :class:`RigidFit`; with fewer than 3 correspondences or no valid sample, the identity
        and no inliers.
    """
    x = np.asarray(x, dtype=np.float64).reshape(-1, 3)
    y = np.asarray(y, dtype=np.float64).reshape(-1, 3)
    M = x.shape[0]
    none = RigidFit(np.eye(4), np.zeros(M, dtype=bool), float("inf"))
    if M < 3:
        return none
    rng = np.random.default_rng(seed)
    idx = _distinct_triples(rng, M, samples)
    xs, ys = x[idx], y[idx]
    ex = np.linalg.norm(xs - np.roll(xs, 1, axis=1), axis=-1)
    ey = np.linalg.norm(ys - np.roll(ys, 1, axis=1), axis=-1)
    ratio = np.minimum(ex, ey) / np.maximum(np.maximum(ex, ey), 1e-12)
    keep = np.all((ex >= min_span) & (ratio >= EDGE_RATIO), axis=1)
    if not keep.any():
        return none
    R, t = kabsch(xs[keep], ys[keep])
    residual = np.linalg.norm(np.einsum("sij,mj->smi", R, x) + t[:, None] - y[None], axis=-1)
    inside = residual < threshold
    count = inside.sum(1)
    cost = np.where(inside, residual, 0.0).sum(1)
    best = int(np.lexsort((cost, -count))[0])
    mask = inside[best]
    R_best, t_best = R[best], t[best]
    for _ in range(refine_rounds):
        if mask.sum() < 3:
            break
        R_best, t_best = kabsch(x[mask], y[mask])
        new = np.linalg.norm(x @ R_best.T + t_best - y, axis=-1) < threshold
        if np.array_equal(new, mask) or new.sum() < 3:
            break
        mask = new
    res = np.linalg.norm(x @ R_best.T + t_best - y, axis=-1)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R_best, t_best
    rmse = float(np.sqrt(np.mean(res[mask] ** 2))) if mask.any() else float("inf")
    return RigidFit(T, mask, rmse)


def _distinct_triples(rng: np.random.Generator, M: int, n: int) -> IntArray:
    """(n, 3) random index triples with three distinct entries in [0, M), M ≥ 3, vectorised."""
    a = rng.integers(0, M, size=n)
    b = (a + rng.integers(1, M, size=n)) % M
    c = rng.integers(0, M - 2, size=n)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    c = c + (c >= lo)
    c = c + (c >= hi)
    return np.stack([a, b, c], 1).astype(np.int64)
