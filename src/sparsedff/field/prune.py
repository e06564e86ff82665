"""Point pruning by feature voting (paper §3.2).

Every point ``x_i`` receives a vote from each other point ``x_j`` of the cloud within radius ``r``
whose feature differs from its own by less than ``δ``::

    V(x_i) = #{ j ≠ i : ‖x_j − x_i‖ < r  and  ‖f_j − f_i‖ < δ }

and the points with the fewest votes (the bottom 20 % in the paper) are dropped. The feature
distance is the Euclidean (L2) distance of the features *as given*: this module does not
normalise them. The refined features of :mod:`sparsedff.field.refine` are unit vectors, so there
``‖f_j − f_i‖ ∈ [0, 2]``; for other features choose ``δ`` on their scale, for instance with
:func:`calibrate_delta`, which makes it relative. A point does not vote for itself (that would
add the same 1 to every count and change no ranking).

``mode="geometric"`` counts every neighbour within ``r`` regardless of features: the vote of the
paper's released code, kept for comparison (it removes sparse outliers, not feature conflicts).

Neighbour pairs come from one kd-tree (scipy's ``query_pairs``, in C); feature distances are
computed blockwise over the pair list (see :func:`neighbor_feature_distances`), with no loop
over points.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

#: Neighbour pairs per block of directly computed feature distances.
_BLOCK = 32768
#: Feature dimension up to which distances are computed from row differences, not Gram blocks.
_DIRECT_MAX_DIM = 8
#: Points (rows) per Gram block.
_ROWS = 128
#: Default vote radius r, metres: the paper's positive radius (it does not state r).
DEFAULT_RADIUS = 0.01
#: Default quantile of the neighbour feature distances taken as δ by :func:`prune`.
DEFAULT_QUANTILE = 0.5


def _inputs(
    points: npt.ArrayLike, features: npt.ArrayLike
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float32]]:
    x = np.ascontiguousarray(points, dtype=np.float64)
    f = np.ascontiguousarray(features, dtype=np.float32)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {x.shape}")
    if f.ndim != 2 or f.shape[0] != x.shape[0]:
        raise ValueError(f"features must be (N, C) with N = {x.shape[0]}, got {f.shape}")
    return x, f


def _spread_bits(v: npt.NDArray[np.int64]) -> npt.NDArray[np.uint64]:
    """Spread the low 21 bits of ``v`` to every third bit (for a 3-D Morton code)."""
    u = v.astype(np.uint64) & np.uint64(0x1FFFFF)
    for shift, mask in (
        (32, 0x1F00000000FFFF),
        (16, 0x1F0000FF0000FF),
        (8, 0x100F00F00F00F00F),
        (4, 0x10C30C30C30C30C3),
        (2, 0x1249249249249249),
    ):
        u = (u | (u << np.uint64(shift))) & np.uint64(mask)
    return u


def _morton_order(x: npt.NDArray[np.float64], cell: float) -> IntArray:
    """Permutation sorting (N, 3) points along a Z-order curve over cells of size ``cell``."""
    q = np.floor((x - x.min(axis=0)) / cell).astype(np.int64)
    code = _spread_bits(q[:, 0]) | (_spread_bits(q[:, 1]) << np.uint64(1))
    code |= _spread_bits(q[:, 2]) << np.uint64(2)
    return np.argsort(code, kind="stable").astype(np.int64)


def neighbor_feature_distances(
    points: npt.ArrayLike, features: npt.ArrayLike, radius: float, with_features: bool = True
) -> tuple[IntArray, npt.NDArray[np.float32] | None]:
    """All neighbour pairs closer than ``radius`` and their feature distances.

    Args:
        points: (N, 3) world points, metres.
        features: (N, C) features.
        radius: strict bound ``‖x_i − x_j‖ < radius``, metres.
        with_features: compute the feature distances (else return ``None`` for them).

    Returns:
        ``(pairs, dist)``: (M, 2) int64 unordered pairs (each once, in no particular order) and
        (M,) float32 ``‖f_i − f_j‖``.

    The distances come from blocked Gram matrices: the points are put in Z-order so that a block
    of 128 consecutive points has a compact set of neighbours, and ``‖f_i − f_j‖² = ‖f_i‖² +
    ‖f_j‖² − 2 f_i·f_j`` is evaluated with one matrix product per block (about 3× faster than
    gathering both rows of every pair at C = 768). In float32 this is accurate to about
    ``1e-3 · max‖f‖`` for nearly identical features, far below any useful δ.
    """
    if radius <= 0:
        raise ValueError(f"radius must be positive, got {radius}")
    x, f = _inputs(points, features)
    n = x.shape[0]
    if n < 2:
        empty = np.zeros((0,), np.float32) if with_features else None
        return np.zeros((0, 2), dtype=np.int64), empty
    order = _morton_order(x, radius)
    xs = x[order]
    pairs = cKDTree(xs).query_pairs(radius, output_type="ndarray").astype(np.int64)
    diff = xs[pairs[:, 0]] - xs[pairs[:, 1]]
    pairs = pairs[np.einsum("ij,ij->i", diff, diff) < radius * radius]
    pairs.sort(axis=1)
    pairs = pairs[np.argsort(pairs[:, 0], kind="stable")]
    dist = _sorted_pair_distances(f[order], pairs) if with_features else None
    return order[pairs], dist


def _sorted_pair_distances(
    f: npt.NDArray[np.float32], pairs: IntArray
) -> npt.NDArray[np.float32]:
    """(M,) ``‖f_i − f_j‖`` for (M, 2) pairs with ``i < j`` sorted by ``i`` (see above)."""
    m, c = pairs.shape[0], f.shape[1]
    out = np.empty((m,), dtype=np.float32)
    if c <= _DIRECT_MAX_DIM:
        for s in range(0, m, _BLOCK):
            diff = f[pairs[s : s + _BLOCK, 0]] - f[pairs[s : s + _BLOCK, 1]]
            out[s : s + _BLOCK] = np.sqrt(np.einsum("ij,ij->i", diff, diff))
        return out
    sq = np.einsum("ij,ij->i", f, f)
    n = f.shape[0]
    bounds = np.searchsorted(pairs[:, 0], np.arange(0, n + _ROWS, _ROWS))
    for b in range(bounds.shape[0] - 1):
        s, e = int(bounds[b]), int(bounds[b + 1])
        if s == e:
            continue
        lo = b * _ROWS
        cols, col_of = np.unique(pairs[s:e, 1], return_inverse=True)
        gram = f[lo : lo + _ROWS] @ f[cols].T
        out[s:e] = gram[pairs[s:e, 0] - lo, col_of]
    d2 = sq[pairs[:, 0]] + sq[pairs[:, 1]] - 2.0 * out
    return np.sqrt(np.maximum(d2, 0.0)).astype(np.float32)


def prune_votes(
    points: npt.ArrayLike,
    features: npt.ArrayLike,
    radius: float = DEFAULT_RADIUS,
    delta: float | None = None,
    mode: Literal["feature", "geometric"] = "feature",
) -> IntArray:
    """Votes ``V(x_i)`` of every point (see the module docstring).

    Args:
        points: (N, 3) world points, metres.
        features: (N, C) features (compared by L2 distance, as given).
        radius: neighbourhood radius r (strict ``<``), metres.
        delta: feature threshold δ (strict ``<``) on the features' own scale; required for
            ``mode="feature"``, ignored for ``"geometric"``.
        mode: ``"feature"`` (the paper) or ``"geometric"`` (every neighbour within r votes).

    Returns:
        (N,) int64 vote counts.
    """
    x, f = _inputs(points, features)
    if mode == "feature" and delta is None:
        raise ValueError("mode='feature' needs a feature threshold delta")
    pairs, dist = neighbor_feature_distances(x, f, radius, with_features=mode == "feature")
    return _count_votes(x.shape[0], pairs, dist, delta, mode)


def _count_votes(
    n: int,
    pairs: IntArray,
    dist: npt.NDArray[np.float32] | None,
    delta: float | None,
    mode: str,
) -> IntArray:
    if mode == "feature":
        assert dist is not None and delta is not None
        pairs = pairs[dist < delta]
    elif mode != "geometric":
        raise ValueError(f"mode must be 'feature' or 'geometric', got {mode!r}")
    votes = np.bincount(pairs[:, 0], minlength=n) + np.bincount(pairs[:, 1], minlength=n)
    return votes.astype(np.int64)


def calibrate_delta(
    points: npt.ArrayLike,
    features: npt.ArrayLike,
    radius: float = DEFAULT_RADIUS,
    quantile: float = DEFAULT_QUANTILE,
) -> float:
    """δ as the ``quantile`` of the feature distances ``‖f_i − f_j‖`` over all neighbour pairs
    closer than ``radius``.

    So ``δ`` follows the features' scale and the cloud's local feature variation: with
    ``quantile = q`` a fraction ``q`` of the neighbour pairs vote (ties aside), whatever the
    backbone. Returns ``inf`` (every neighbour votes) when the cloud has no neighbour pairs.
    """
    _, dist = neighbor_feature_distances(points, features, radius)
    assert dist is not None
    return _quantile(dist, quantile)


def _quantile(dist: npt.NDArray[np.float32], quantile: float) -> float:
    if not 0.0 < quantile <= 1.0:
        raise ValueError(f"quantile must be in (0, 1], got {quantile}")
    return float(np.quantile(dist, quantile)) if dist.shape[0] else math.inf


def keep_count(n: int, keep_fraction: float) -> int:
    """Points kept of ``n``: ``ceil(keep_fraction · n)`` (so ``floor((1 − keep_fraction) · n)``
    are dropped), computed robustly to floating-point error (0.8 · 10 keeps 8, 0.8 · 11 keeps 9)."""
    if not 0.0 <= keep_fraction <= 1.0:
        raise ValueError(f"keep_fraction must be in [0, 1], got {keep_fraction}")
    return min(n, max(0, math.ceil(round(keep_fraction * n, 9))))


def prune(
    points: npt.ArrayLike,
    features: npt.ArrayLike,
    keep_fraction: float = 0.8,
    radius: float = DEFAULT_RADIUS,
    delta: float | None = None,
    quantile: float = DEFAULT_QUANTILE,
    mode: Literal["feature", "geometric"] = "feature",
) -> BoolArray:
    """(N,) bool keep mask: drop the points with the fewest votes (paper §3.2: the bottom 20 %).

    Exactly :func:`keep_count` ``(N, keep_fraction)`` points are kept. Ranking is by votes, ties
    broken by index (among equal votes the lower index is dropped first), so the mask is
    deterministic.

    Args:
        points: (N, 3) world points, metres.
        features: (N, C) features (L2 distance, as given).
        keep_fraction: fraction of points kept (paper: 0.8).
        radius: vote radius r, metres.
        delta: feature threshold δ; ``None`` = :func:`calibrate_delta` at ``quantile``.
        quantile: the quantile used when ``delta`` is ``None``.
        mode: ``"feature"`` or ``"geometric"`` (see :func:`prune_votes`).
    """
    x, f = _inputs(points, features)
    n = x.shape[0]
    keep = keep_count(n, keep_fraction)
    pairs, dist = neighbor_feature_distances(x, f, radius, with_features=mode == "feature")
    if dist is not None and delta is None:
        delta = _quantile(dist, quantile)
    votes = _count_votes(n, pairs, dist, delta, mode)
    order = np.argsort(votes, kind="stable")
    mask = np.ones((n,), dtype=np.bool_)
    mask[order[: n - keep]] = False
    return mask
