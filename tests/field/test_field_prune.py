"""Point pruning by feature votes (paper §3.2) against a naive O(N²) reference."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sparsedff.field.prune import (
    calibrate_and_prune,
    calibrate_delta,
    keep_count,
    mean_neighbors,
    neighbor_feature_distances,
    prune,
    prune_votes,
    vote_pairs,
)


def naive_votes(x: np.ndarray, f: np.ndarray, radius: float, delta: float | None) -> np.ndarray:
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    close = (d < radius) & ~np.eye(len(x), dtype=bool)
    if delta is not None:
        fd = np.linalg.norm(f[:, None].astype(np.float64) - f[None], axis=-1)
        close &= fd < delta
    return close.sum(1)


@pytest.mark.parametrize("dim", [3, 40, 200])
def test_votes_match_naive_reference(rng, dim):
    x = rng.uniform(0, 0.04, (400, 3))
    f = rng.normal(size=(400, dim)).astype(np.float32)
    delta = float(np.sqrt(2 * dim))  # about the median distance of two random features
    votes = prune_votes(x, f, radius=0.008, delta=delta)
    assert votes.dtype == np.int64 and votes.shape == (400,)
    ref = naive_votes(x, f, 0.008, delta)
    np.testing.assert_array_equal(votes, ref)
    assert 0 < ref.sum() < naive_votes(x, f, 0.008, None).sum()
    np.testing.assert_array_equal(
        prune_votes(x, f, radius=0.008, mode="geometric"), naive_votes(x, f, 0.008, None)
    )


def test_neighbor_feature_distances(rng):
    x = rng.uniform(0, 0.03, (300, 3))
    f = rng.normal(size=(300, 64)).astype(np.float32)
    pairs, dist = neighbor_feature_distances(x, f, 0.006)
    assert dist is not None and len(pairs) == len(dist)
    got = {tuple(sorted(p)) for p in pairs.tolist()}
    assert len(got) == len(pairs)
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    i, j = np.nonzero(np.triu(d < 0.006, 1))
    assert got == set(zip(i.tolist(), j.tolist(), strict=True))
    ref = np.linalg.norm(f[pairs[:, 0]].astype(np.float64) - f[pairs[:, 1]], axis=1)
    np.testing.assert_allclose(dist, ref, rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("n", [0, 1, 2, 7, 10, 11, 99, 1000])
def test_keeps_ceil_of_fraction(rng, n):
    x = rng.uniform(0, 0.05, (n, 3))
    f = rng.normal(size=(n, 4)).astype(np.float32)
    mask = prune(x, f, keep_fraction=0.8, radius=0.01)
    assert mask.dtype == np.bool_ and mask.shape == (n,)
    assert mask.sum() == math.ceil(0.8 * n - 1e-9) == keep_count(n, 0.8)


def test_keep_count_is_robust_to_rounding():
    assert keep_count(10, 0.8) == 8 and keep_count(11, 0.8) == 9 and keep_count(5, 0.6) == 3
    assert keep_count(100, 0.7) == 70 and keep_count(3, 1.0) == 3 and keep_count(3, 0.0) == 0
    with pytest.raises(ValueError):
        keep_count(3, 1.5)


def test_drops_fewest_votes_with_index_tie_break(rng):
    x = rng.uniform(0, 0.04, (300, 3))
    f = rng.normal(size=(300, 8)).astype(np.float32)
    votes = naive_votes(x, f, 0.01, 3.5)
    mask = prune(x, f, keep_fraction=0.8, radius=0.01, delta=3.5)
    assert votes[mask].min() >= votes[~mask].max()
    expected = np.ones(300, dtype=bool)
    expected[np.lexsort((np.arange(300), votes))[:60]] = False
    np.testing.assert_array_equal(mask, expected)
    # all votes equal (no neighbours at all) → the lowest indices go first
    far = np.arange(10)[:, None] * np.array([[1.0, 0, 0]])
    mask = prune(far, f[:10], 0.8, radius=0.01, delta=1.0)
    np.testing.assert_array_equal(mask, np.arange(10) >= 2)


def test_feature_mode_drops_feature_conflicts_geometric_mode_drops_sparse_points(rng):
    """A uniform grid with smooth features except 15 % of points that carry random ones."""
    g = np.stack(np.meshgrid(*[np.arange(12)] * 3, indexing="ij"), -1).reshape(-1, 3)
    x = g * 0.003
    n = len(x)
    smooth = np.c_[np.sin(40 * x), np.cos(40 * x)]
    f = smooth + 0.01 * rng.normal(size=smooth.shape)
    bad = rng.choice(n, int(0.15 * n), replace=False)
    f[bad] = rng.normal(size=(len(bad), 6))
    f = f.astype(np.float32)
    feature = prune(x, f, 0.8, radius=0.0065, quantile=0.5)
    geometric = prune(x, f, 0.8, radius=0.0065, mode="geometric")
    assert (~feature[bad]).mean() > 0.9  # the conflicts are pruned
    interior = np.all((g > 1) & (g < 10), axis=1)
    assert geometric[interior].all()  # geometric votes only remove the sparse border
    assert (~geometric[bad]).mean() < 0.5
    assert (feature != geometric).sum() > 0.1 * n


def test_calibrate_delta_is_a_quantile_of_neighbour_distances(rng):
    x = rng.uniform(0, 0.03, (500, 3))
    f = rng.normal(size=(500, 16)).astype(np.float32)
    _, dist = neighbor_feature_distances(x, f, 0.005)
    for q in (0.1, 0.5, 0.9):
        delta = calibrate_delta(x, f, 0.005, q)
        assert (dist < delta).mean() == pytest.approx(q, abs=0.02)
    # scale-free: scaling the features scales δ and leaves the votes unchanged
    delta = calibrate_delta(x, f, 0.005, 0.5)
    assert calibrate_delta(x, 10 * f, 0.005, 0.5) == pytest.approx(10 * delta, rel=1e-5)
    np.testing.assert_array_equal(prune(x, f, radius=0.005), prune(x, 10 * f, radius=0.005))
    assert calibrate_delta(np.array([[0, 0, 0], [1.0, 0, 0]]), f[:2], 0.01) == math.inf
    with pytest.raises(ValueError):
        calibrate_delta(x, f, 0.005, 0.0)


def test_invalid_arguments(rng):
    x = rng.uniform(0, 0.03, (20, 3))
    f = rng.normal(size=(20, 4))
    with pytest.raises(ValueError):
        prune_votes(x, f, 0.01)  # feature mode needs delta
    with pytest.raises(ValueError):
        prune_votes(x, f, 0.01, 1.0, mode="other")
    with pytest.raises(ValueError):
        prune_votes(x, f[:5], 0.01, 1.0)
    with pytest.raises(ValueError):
        prune_votes(x, f, 0.0, 1.0)


def _dense_patch(rng: np.random.Generator, n: int, outliers: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """n points on a 10 × 10 cm patch (about 600 neighbours within 1 cm at n = 20 000) with a
    smooth feature, a fraction ``outliers`` of them with random features."""
    x = np.c_[rng.uniform(0, 0.1, (n, 2)), np.zeros(n)]
    f = np.c_[np.cos(x[:, :2] * 30.0), np.sin(x[:, :2] * 30.0)].astype(np.float32)
    bad = rng.random(n) < outliers
    f[bad] = rng.normal(size=(int(bad.sum()), 4))
    return x, f / np.linalg.norm(f, axis=1, keepdims=True)


def test_vote_pairs_are_all_pairs_while_the_cloud_is_sparse_enough(rng):
    x, f = _dense_patch(rng, 2000)
    assert mean_neighbors(x, 0.01) < 64
    voting = vote_pairs(x, f, 0.01, max_neighbors=64)
    pairs, dist = neighbor_feature_distances(x, f, 0.01)
    assert not voting.directed and voting.voter_fraction == 1.0
    np.testing.assert_array_equal(voting.pairs, pairs)
    np.testing.assert_array_equal(voting.dist, dist)
    np.testing.assert_array_equal(prune(x, f), prune(x, f, max_neighbors=None))


def test_a_dense_cloud_is_voted_by_a_subset_with_the_same_outcome(rng):
    x, f = _dense_patch(rng, 20000)
    density = mean_neighbors(x, 0.01)
    exact_density = (2 * len(neighbor_feature_distances(x, f, 0.01, with_features=False)[0])) / len(x)
    assert density == pytest.approx(exact_density, rel=0.05) and density > 400
    voting = vote_pairs(x, f, 0.01, max_neighbors=64)
    assert voting.directed and voting.voter_fraction == pytest.approx(64 / density, rel=0.1)
    assert len(voting.pairs) < 1.2 * 64 * len(x)
    assert np.all(np.linalg.norm(x[voting.pairs[:, 0]] - x[voting.pairs[:, 1]], axis=1) < 0.01)
    assert np.all(voting.pairs[:, 0] != voting.pairs[:, 1])
    np.testing.assert_allclose(voting.dist, np.linalg.norm(f[voting.pairs[:, 0]] - f[voting.pairs[:, 1]], axis=1), atol=1e-3)
    delta = calibrate_delta(x, f, 0.01, max_neighbors=None)
    assert calibrate_delta(x, f, 0.01) == pytest.approx(delta, rel=0.05)
    thinned, exact = prune(x, f, delta=delta), prune(x, f, delta=delta, max_neighbors=None)
    assert np.mean(thinned == exact) > 0.95
    votes = prune_votes(x, f, 0.01, delta)
    full = prune_votes(x, f, 0.01, delta, max_neighbors=None)
    assert np.corrcoef(votes, full)[0, 1] > 0.9
    assert np.array_equal(votes, prune_votes(x, f, 0.01, delta))  # deterministic


@pytest.mark.parametrize("mode", ["feature", "geometric"])
def test_calibrate_and_prune_equals_the_two_steps(rng, mode):
    for n in (2000, 20000):  # exact and thinned voting
        x, f = _dense_patch(rng, n)
        mask, delta = calibrate_and_prune(x, f, 0.8, 0.01, 0.5, mode)
        assert delta == calibrate_delta(x, f, 0.01, 0.5)
        np.testing.assert_array_equal(mask, prune(x, f, 0.8, 0.01, delta, mode=mode))
