"""Cross-view positive pairs for φ's contrastive training (paper §3.1).

Two points of the fused cloud seen from different views and closer than the positive radius
are a positive pair: they are (up to depth noise) the same surface point, so their refined
features should agree. Pure geometry on (N, 3) world points in metres and their (N,) view ids;
the trainer (:mod:`sparsedff.field.refine`) chooses the radius and draws the minibatches.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from pykdtree.kdtree import KDTree
from scipy.spatial import cKDTree

from sparsedff.field.prune import mean_neighbors

IntArray = npt.NDArray[np.int64]


def as_points(points: npt.ArrayLike, name: str = "points") -> npt.NDArray[np.float64]:
    x = np.ascontiguousarray(points, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"{name} must be (N, 3), got {x.shape}")
    return x


def as_view_id(view_id: npt.ArrayLike, n: int) -> IntArray:
    v = np.asarray(view_id)
    if v.shape != (n,) or not np.issubdtype(v.dtype, np.integer):
        raise ValueError(
            f"view_id must be an (N,) integer array with N = {n}, got {v.shape} {v.dtype}"
        )
    return v.astype(np.int64, copy=False)


def find_positive_pairs(
    points: npt.ArrayLike,
    view_id: npt.ArrayLike,
    radius: float,
    max_neighbors: int | None = None,
) -> IntArray:
    """Index pairs of points from different views closer than ``radius``.

    One kd-tree per view; every unordered pair of views is matched in C (scipy's
    ``sparse_distance_matrix``, or pykdtree's bounded k-NN query in both directions when
    ``max_neighbors`` is given).

    Args:
        points: (N, 3) world points, metres.
        view_id: (N,) integer view of each point.
        radius: strict upper bound of the pair distance ``‖x_i − x_j‖ < radius``, metres.
        max_neighbors: keep, per point and other view, only its ``max_neighbors`` nearest points
            of that view (a pair is kept if either side selects it); ``None`` = all pairs.

    Returns:
        (P, 2) int64 pairs ``(i, j)`` with ``i < j``, ``view_id[i] != view_id[j]``, unique,
        sorted lexicographically.
    """
    x = as_points(points)
    v = as_view_id(view_id, x.shape[0])
    if radius <= 0:
        raise ValueError(f"radius must be positive, got {radius}")
    members = [np.flatnonzero(v == u) for u in np.unique(v)]
    n = x.shape[0]
    keys: list[IntArray] = []
    for a in range(len(members)):
        for b in range(a + 1, len(members)):
            ia, ib = members[a], members[b]
            if max_neighbors is None:
                m = cKDTree(x[ia]).sparse_distance_matrix(
                    cKDTree(x[ib]), radius, output_type="ndarray"
                )
                close = m["v"] < radius
                i, j = ia[m["i"][close]], ib[m["j"][close]]
            else:
                i1, j1 = _bounded_knn(x[ia], x[ib], radius, max_neighbors)
                j2, i2 = _bounded_knn(x[ib], x[ia], radius, max_neighbors)
                i = np.concatenate([ia[i1], ia[i2]])
                j = np.concatenate([ib[j1], ib[j2]])
            lo, hi = np.minimum(i, j), np.maximum(i, j)
            keys.append(lo * n + hi)
    if not keys:
        return np.zeros((0, 2), dtype=np.int64)
    key = np.unique(np.concatenate(keys))
    return np.stack([key // n, key % n], axis=1).astype(np.int64)


def pair_candidates(
    points: npt.ArrayLike, radius: float, max_density: int | None, seed: int = 0
) -> IntArray | None:
    """The points among which :func:`train_refiner` searches positive pairs: ``None`` (all of
    them) while a point has on average at most ``max_density`` points within ``radius``
    (:func:`sparsedff.field.prune.mean_neighbors`), else the sorted indices of a deterministic
    random subset, a fraction ``max_density / mean`` of the points."""
    if max_density is None:
        return None
    x = as_points(points)
    density = mean_neighbors(x, radius, seed=seed)
    if density <= max_density:
        return None
    return np.flatnonzero(np.random.default_rng([seed, 3]).random(x.shape[0]) < max_density / density).astype(np.int64)


def _bounded_knn(
    query: npt.NDArray[np.float64], data: npt.NDArray[np.float64], radius: float, k: int
) -> tuple[IntArray, IntArray]:
    """(query index, data index) of each query's ≤ k nearest data points closer than radius."""
    k = min(k, data.shape[0])
    dist, idx = KDTree(data).query(query, k=k, distance_upper_bound=radius)
    dist = dist.reshape(query.shape[0], k)
    idx = idx.reshape(query.shape[0], k).astype(np.int64)
    ok = (dist < radius) & (idx < data.shape[0])
    rows = np.broadcast_to(np.arange(query.shape[0])[:, None], ok.shape)
    return rows[ok].astype(np.int64), idx[ok]


def median_point_spacing(points: npt.ArrayLike, view_id: npt.ArrayLike) -> float | None:
    """Median distance from each point to its nearest other point of the same view, pooled
    over all views (metres); ``None`` when no view has two points."""
    x = as_points(points)
    v = as_view_id(view_id, x.shape[0])
    spacings = []
    for u in np.unique(v):
        xs = x[v == u]
        if xs.shape[0] >= 2:
            dist, _ = KDTree(xs).query(xs, k=2)
            spacings.append(dist.reshape(-1, 2)[:, 1])
    if not spacings:
        return None
    return float(np.median(np.concatenate(spacings)))
