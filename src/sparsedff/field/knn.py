"""k nearest neighbours in torch, on any device: the field's neighbour search on a GPU.

On the CPU the fields search a kd-tree (pykdtree); on a GPU a tree would mean a round trip to
the host for every query batch, so :func:`knn` computes the squared distances of a block of
queries to every point and keeps the k smallest (``torch.topk``), block by block so that the
block's (M_block, N, 3) differences stay within :data:`BLOCK_ELEMENTS`: O(M·N) work in a few
large kernels, on the device the points are on.

Distances are differences, not the ``‖q‖² − 2q·x + ‖x‖²`` expansion, so that near neighbours
are ordered by their true distance in the inputs' dtype (the expansion loses the millimetres of
a metre-scale scene in float32). Ties between equidistant points may be broken otherwise than
by the tree.
"""

from __future__ import annotations

import torch

#: Query × point × coordinate entries of one block's differences (16 Mi: 128 MiB in float64).
BLOCK_ELEMENTS = 1 << 24


def knn(points: torch.Tensor, queries: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``k`` nearest ``points`` of each query, nearest first.

    Args:
        points: (N, 3) points, N ≥ k, on the device to search on.
        queries: (M, 3) query points (converted to ``points``' dtype and device).
        k: neighbours per query, 1 ≤ k ≤ N.

    Returns:
        ``(d2, index)``: (M, k) squared distances in ``points``' dtype and (M, k) int64 indices
        into ``points``, both on ``points``' device, sorted by distance.
    """
    n = int(points.shape[0])
    if points.ndim != 2 or points.shape[1] != 3 or queries.ndim != 2 or queries.shape[1] != 3:
        raise ValueError(f"points (N, 3) and queries (M, 3) expected, got {tuple(points.shape)}, {tuple(queries.shape)}")
    if not 1 <= k <= n:
        raise ValueError(f"k must be in 1..N = {n}, got {k}")
    q = queries.detach().to(dtype=points.dtype, device=points.device)
    x = points.detach()
    rows = max(1, BLOCK_ELEMENTS // max(n * 3, 1))
    d2_blocks, idx_blocks = [], []
    for s in range(0, q.shape[0], rows):
        d2 = (q[s : s + rows, None, :] - x[None, :, :]).square().sum(-1)
        values, index = torch.topk(d2, k, dim=1, largest=False, sorted=True)
        d2_blocks.append(values)
        idx_blocks.append(index)
    if not d2_blocks:
        return x.new_zeros((0, k)), torch.zeros((0, k), dtype=torch.int64, device=x.device)
    return torch.cat(d2_blocks), torch.cat(idx_blocks)


def _knn_naive(points: torch.Tensor, queries: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`knn` by a full sort of every query's distances (the reference)."""
    d2 = (queries.to(points.dtype)[:, None, :] - points[None, :, :]).square().sum(-1)
    order = torch.argsort(d2, dim=1, stable=True)[:, :k]
    return torch.gather(d2, 1, order), order
