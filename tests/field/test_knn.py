"""The torch brute-force kNN (the fields' neighbour search off the CPU) against a sort and the kd-tree."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from pykdtree.kdtree import KDTree

import sparsedff.field.knn as knn_module
from sparsedff.field.knn import _knn_naive, knn


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_knn_is_the_sorted_distances(rng: np.random.Generator, dtype: torch.dtype) -> None:
    points = torch.as_tensor(rng.normal(size=(500, 3)), dtype=dtype)
    queries = torch.as_tensor(rng.normal(size=(300, 3)) * 1.5, dtype=dtype)
    d2, idx = knn(points, queries, 8)
    d2_ref, idx_ref = _knn_naive(points, queries, 8)
    assert idx.dtype == torch.int64 and idx.shape == (300, 8) and d2.dtype == dtype
    assert torch.equal(idx, idx_ref)
    torch.testing.assert_close(d2, d2_ref, rtol=0, atol=0)
    assert bool((d2[:, 1:] >= d2[:, :-1]).all())  # nearest first


def test_knn_matches_the_kd_tree_on_a_metre_scale_scene(rng: np.random.Generator) -> None:
    """Millimetre spacings at a metre from the origin, as the tabletop's clouds: the same
    neighbours in the same order as pykdtree, and the same distances."""
    points = np.array([0.4, -0.2, 0.75]) + rng.uniform(-0.1, 0.1, size=(4000, 3))
    queries = np.array([0.4, -0.2, 0.75]) + rng.uniform(-0.15, 0.15, size=(2000, 3))
    d_tree, idx_tree = KDTree(points).query(queries, k=8)
    d2, idx = knn(torch.as_tensor(points), torch.as_tensor(queries), 8)
    assert np.array_equal(idx.numpy(), idx_tree.astype(np.int64))
    np.testing.assert_allclose(np.sqrt(d2.numpy()), d_tree, rtol=1e-12, atol=1e-12)


def test_knn_blocks_give_the_same_answer(rng: np.random.Generator, monkeypatch: pytest.MonkeyPatch) -> None:
    points = torch.as_tensor(rng.normal(size=(50, 3)))
    queries = torch.as_tensor(rng.normal(size=(37, 3)))
    whole = knn(points, queries, 5)
    monkeypatch.setattr(knn_module, "BLOCK_ELEMENTS", 50 * 3 * 4)  # 4 queries per block, the last one short
    blocked = knn(points, queries, 5)
    assert torch.equal(whole[1], blocked[1]) and torch.equal(whole[0], blocked[0])


def test_knn_edge_cases(rng: np.random.Generator) -> None:
    points = torch.as_tensor(rng.normal(size=(6, 3)))
    d2, idx = knn(points, points[:0], 3)
    assert d2.shape == (0, 3) and idx.shape == (0, 3)
    d2, idx = knn(points, points, 6)  # k = N: every point, itself first
    assert torch.equal(idx[:, 0], torch.arange(6)) and bool((d2[:, 0] == 0).all())
    for k in (0, 7):
        with pytest.raises(ValueError, match="k must be"):
            knn(points, points, k)
    with pytest.raises(ValueError, match="expected"):
        knn(points[:, :2], points, 1)
