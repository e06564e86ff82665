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
over points. In a cloud much denser than the vote needs (no voxel down-sampling) a random
subset of the points votes, which bounds the pairs at about ``max_neighbors`` per point
(:func:`vote_pairs`).
"""

from __future__ import annotations

import math
from typing import Literal, NamedTuple

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from sparsedff.field.threads import blas_threads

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
#: Default bound on the mean voting neighbours per point (:func:`vote_pairs`).
DEFAULT_MAX_NEIGHBORS = 64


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
    with blas_threads(1):  # small products: a second thread only waits (field/threads.py)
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


class VotePairs(NamedTuple):
    """The neighbour pairs that vote (:func:`vote_pairs`).

    Attributes:
        pairs: (M, 2) int64: unordered pairs, each once (every neighbour votes for the other),
            or, when ``directed``, (receiver, voter) pairs.
        dist: (M,) float32 feature distances, or ``None`` when not asked for.
        directed: whether the cloud was thinned (see :func:`vote_pairs`).
        voter_fraction: the fraction of the points that vote (1 unless thinned).
    """

    pairs: IntArray
    dist: npt.NDArray[np.float32] | None
    directed: bool
    voter_fraction: float


def mean_neighbors(points: npt.ArrayLike, radius: float, sample: int = 2048, seed: int = 0) -> float:
    """Mean number of other points within ``radius`` of a point, estimated on a deterministic
    random sample of at most ``sample`` points (exact when N ≤ ``sample``)."""
    x = np.ascontiguousarray(points, dtype=np.float64)
    n = x.shape[0]
    if n < 2:
        return 0.0
    rows = np.random.default_rng(seed).choice(n, size=min(n, sample), replace=False)
    counts = cKDTree(x).query_ball_point(x[rows], radius, return_length=True)
    return float(np.mean(counts) - 1.0)


def vote_pairs(
    points: npt.ArrayLike,
    features: npt.ArrayLike,
    radius: float,
    with_features: bool = True,
    max_neighbors: int | None = DEFAULT_MAX_NEIGHBORS,
    seed: int = 0,
) -> VotePairs:
    """The pairs whose votes :func:`prune_votes` counts, bounded in number.

    While a point has on average at most ``max_neighbors`` neighbours within ``radius``
    (:func:`mean_neighbors`; the paper benchmark's 156 clouds on the default 4 mm voxel grid
    have 25–42 within 1 cm) these are all neighbour pairs, exactly as
    :func:`neighbor_feature_distances` gives them. In a denser
    cloud (no voxel down-sampling: the pairs grow as N², 125 M for 200 k points on one object)
    only a deterministic random subset of the points votes, a fraction ``max_neighbors / mean``
    of them, so that every point still receives votes from about ``max_neighbors`` neighbours
    spread over its whole r-ball: its vote is the same neighbourhood statistic, estimated on a
    sample, in O(N · max_neighbors) time and memory.

    Args:
        points: (N, 3) world points, metres.
        features: (N, C) features.
        radius: strict bound ``‖x_i − x_j‖ < radius``, metres.
        with_features: compute the feature distances.
        max_neighbors: the bound (``None``: never thin).
        seed: seed of the voters' subset.
    """
    if max_neighbors is not None and max_neighbors < 1:
        raise ValueError(f"max_neighbors must be at least 1, got {max_neighbors}")
    x, f = _inputs(points, features)
    density = mean_neighbors(x, radius, seed=seed) if max_neighbors is not None else 0.0
    if max_neighbors is None or density <= max_neighbors:
        pairs, dist = neighbor_feature_distances(x, f, radius, with_features)
        return VotePairs(pairs, dist, False, 1.0)
    fraction = max_neighbors / density
    order = _morton_order(x, radius)
    xs = x[order]
    voters = np.flatnonzero(np.random.default_rng(seed).random(x.shape[0]) < fraction)
    found = cKDTree(xs).sparse_distance_matrix(cKDTree(xs[voters]), radius, output_type="ndarray")
    pairs = np.stack([found["i"].astype(np.int64), voters[found["j"]]], axis=1)
    pairs = pairs[(found["v"] < radius) & (pairs[:, 0] != pairs[:, 1])]
    pairs = pairs[np.argsort(pairs[:, 0], kind="stable")]
    dist = _sorted_pair_distances(f[order], pairs) if with_features else None
    return VotePairs(order[pairs], dist, True, float(voters.shape[0] / x.shape[0]))


def prune_votes(
    points: npt.ArrayLike,
    features: npt.ArrayLike,
    radius: float = DEFAULT_RADIUS,
    delta: float | None = None,
    mode: Literal["feature", "geometric"] = "feature",
    max_neighbors: int | None = DEFAULT_MAX_NEIGHBORS,
) -> IntArray:
    """Votes ``V(x_i)`` of every point (see the module docstring).

    Args:
        points: (N, 3) world points, metres.
        features: (N, C) features (compared by L2 distance, as given).
        radius: neighbourhood radius r (strict ``<``), metres.
        delta: feature threshold δ (strict ``<``) on the features' own scale; required for
            ``mode="feature"``, ignored for ``"geometric"``.
        mode: ``"feature"`` (the paper) or ``"geometric"`` (every neighbour within r votes).
        max_neighbors: see :func:`vote_pairs` (in a thinned cloud the counts are the votes of
            the voting subset).

    Returns:
        (N,) int64 vote counts.
    """
    x, f = _inputs(points, features)
    if mode == "feature" and delta is None:
        raise ValueError("mode='feature' needs a feature threshold delta")
    return _count_votes(x.shape[0], vote_pairs(x, f, radius, mode == "feature", max_neighbors), delta, mode)


def _count_votes(n: int, voting: VotePairs, delta: float | None, mode: str) -> IntArray:
    pairs = voting.pairs
    if mode == "feature":
        assert voting.dist is not None and delta is not None
        pairs = pairs[voting.dist < delta]
    elif mode != "geometric":
        raise ValueError(f"mode must be 'feature' or 'geometric', got {mode!r}")
    votes = np.bincount(pairs[:, 0], minlength=n)
    if not voting.directed:
        votes = votes + np.bincount(pairs[:, 1], minlength=n)
    return votes.astype(np.int64)


def calibrate_delta(
    points: npt.ArrayLike,
    features: npt.ArrayLike,
    radius: float = DEFAULT_RADIUS,
    quantile: float = DEFAULT_QUANTILE,
    max_neighbors: int | None = DEFAULT_MAX_NEIGHBORS,
) -> float:
    """δ as the ``quantile`` of the feature distances ``‖f_i − f_j‖`` over all neighbour pairs
    closer than ``radius`` (over the voting pairs of :func:`vote_pairs` in a dense cloud).

    So ``δ`` follows the features' scale and the cloud's local feature variation: with
    ``quantile = q`` a fraction ``q`` of the neighbour pairs vote (ties aside), whatever the
    backbone. Returns ``inf`` (every neighbour votes) when the cloud has no neighbour pairs.
    """
    dist = vote_pairs(points, features, radius, max_neighbors=max_neighbors).dist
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
    max_neighbors: int | None = DEFAULT_MAX_NEIGHBORS,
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
        max_neighbors: see :func:`vote_pairs`.
    """
    x, f = _inputs(points, features)
    voting = vote_pairs(x, f, radius, mode == "feature", max_neighbors)
    if voting.dist is not None and delta is None:
        delta = _quantile(voting.dist, quantile)
    return _keep_mask(_count_votes(x.shape[0], voting, delta, mode), keep_fraction)


def calibrate_and_prune(
    points: npt.ArrayLike,
    features: npt.ArrayLike,
    keep_fraction: float = 0.8,
    radius: float = DEFAULT_RADIUS,
    quantile: float = DEFAULT_QUANTILE,
    mode: Literal["feature", "geometric"] = "feature",
    max_neighbors: int | None = DEFAULT_MAX_NEIGHBORS,
) -> tuple[BoolArray, float]:
    """:func:`calibrate_delta` and :func:`prune` with that δ, from one neighbour search: the
    keep mask and δ (which ``fit`` keeps for the target scenes; computed in ``"geometric"``
    mode too)."""
    x, f = _inputs(points, features)
    voting = vote_pairs(x, f, radius, True, max_neighbors)
    assert voting.dist is not None
    delta = _quantile(voting.dist, quantile)
    return _keep_mask(_count_votes(x.shape[0], voting, delta, mode), keep_fraction), delta


def _keep_mask(votes: IntArray, keep_fraction: float) -> BoolArray:
    """Drop the ``N − keep_count(N, keep_fraction)`` points with the fewest votes (ties: the
    lower index first)."""
    n = votes.shape[0]
    order = np.argsort(votes, kind="stable")
    mask = np.ones((n,), dtype=np.bool_)
    mask[order[: n - keep_count(n, keep_fraction)]] = False
    return mask
