"""Refinement network φ: positive pairs, the loss, training, determinism and safetensors IO."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from safetensors.torch import save_file

from sparsedff.errors import InputError
from sparsedff.field import (
    RefineConfig,
    Refiner,
    find_positive_pairs,
    info_nce_loss,
    load_refiner,
    resolve_positive_radius,
    save_refiner,
    torch_threads,
    train_refiner,
)
from sparsedff.field.prune import mean_neighbors
from sparsedff.field.refine import ProjectionHead, median_point_spacing, pair_candidates, time_train_steps


def brute_force_pairs(x: np.ndarray, v: np.ndarray, radius: float) -> set[tuple[int, int]]:
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    i, j = np.nonzero((d < radius) & (v[:, None] != v[None, :]))
    return {(a, b) for a, b in zip(i.tolist(), j.tolist(), strict=True) if a < b}


def two_view_problem(rng: np.random.Generator, side: int = 20, code: int = 16, nuisance: int = 48):
    """Two noisy views of a 1.5 cm grid; features = shared code + per-view nuisance channels,
    mixed by one random rotation, plus a per-view offset. Returns (points, view_id, features, n)."""
    g = np.stack(np.meshgrid(np.arange(side), np.arange(side), indexing="ij"), -1).reshape(-1, 2)
    base = np.c_[g * 0.015, np.zeros(len(g))]
    n = len(base)
    points = np.concatenate([base + rng.normal(0, 0.001, (n, 3)) for _ in range(2)])
    view_id = np.repeat([0, 1], n)
    c = rng.normal(size=(n, code))
    rot = np.linalg.qr(rng.normal(size=(code + nuisance,) * 2))[0]
    views = [
        np.c_[c + 0.3 * rng.normal(size=c.shape), rng.normal(size=(n, nuisance))] @ rot.T
        + rng.normal(size=(1, code + nuisance))
        for _ in range(2)
    ]
    return points, view_id, np.concatenate(views).astype(np.float32), n


def match_accuracy(f: np.ndarray, n: int) -> float:
    """Fraction of view-0 points whose nearest view-1 feature (L2) is their own counterpart."""
    d = ((f[:n, None, :] - f[None, n:, :]) ** 2).sum(-1)
    return float((d.argmin(1) == np.arange(n)).mean())


# --------------------------------------------------------------------------------------------
# positive pairs


@pytest.mark.parametrize("radius", [0.004, 0.01])
def test_positive_pairs_match_brute_force(rng, radius):
    x = rng.uniform(0, 0.05, (300, 3))
    v = rng.integers(0, 3, 300)
    pairs = find_positive_pairs(x, v, radius)
    assert pairs.dtype == np.int64 and pairs.shape[1] == 2
    assert {tuple(p) for p in pairs.tolist()} == brute_force_pairs(x, v, radius)
    assert len({tuple(p) for p in pairs.tolist()}) == len(pairs)  # unique
    assert np.all(pairs[:, 0] < pairs[:, 1])
    order = np.lexsort((pairs[:, 1], pairs[:, 0]))
    np.testing.assert_array_equal(order, np.arange(len(pairs)))  # sorted
    assert np.all(v[pairs[:, 0]] != v[pairs[:, 1]])
    assert np.all(np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1) < radius)


def test_positive_pairs_with_neighbour_cap(rng):
    x = rng.uniform(0, 0.03, (300, 3))
    v = rng.integers(0, 3, 300)
    full = brute_force_pairs(x, v, 0.01)
    capped = find_positive_pairs(x, v, 0.01, max_neighbors=2)
    got = {tuple(p) for p in capped.tolist()}
    assert got <= full and len(got) < len(full)
    # every point's nearest point in each other view (within the radius) is kept
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    for i in range(0, 300, 7):
        for other in set(range(3)) - {v[i]}:
            cand = np.flatnonzero(v == other)
            j = cand[np.argmin(d[i, cand])]
            if d[i, j] < 0.01:
                assert (min(i, j), max(i, j)) in got


def test_positive_pairs_single_view_and_empty():
    x = np.random.default_rng(0).uniform(0, 0.01, (20, 3))
    assert find_positive_pairs(x, np.zeros(20, int), 0.01).shape == (0, 2)
    assert find_positive_pairs(np.zeros((0, 3)), np.zeros(0, int), 0.01).shape == (0, 2)


def test_auto_radius_follows_point_spacing():
    g = np.stack(np.meshgrid(np.arange(30), np.arange(30), indexing="ij"), -1).reshape(-1, 2)
    x = np.c_[g * 0.002, np.zeros(len(g))]
    pts = np.concatenate([x, x + 0.0005])
    v = np.repeat([0, 1], len(x))
    assert median_point_spacing(pts, v) == pytest.approx(0.002)
    auto = RefineConfig(positive_radius="auto")
    assert resolve_positive_radius(pts, v, auto) == pytest.approx(0.003)
    assert resolve_positive_radius(pts * 10, v, auto) == pytest.approx(0.01)  # capped at 1 cm
    assert resolve_positive_radius(pts, v, RefineConfig()) == 0.01


def test_no_overlap_raises_input_error(rng):
    a = rng.uniform(0, 0.05, (200, 3))
    x = np.concatenate([a, a + np.array([1.0, 0, 0])])
    v = np.repeat([0, 1], 200)
    f = rng.normal(size=(400, 8)).astype(np.float32)
    with pytest.raises(InputError) as err:
        train_refiner(f, x, v, RefineConfig(iterations=1), source="scenes/src")
    assert err.value.source == "scenes/src"
    message = "views do not overlap: only 0 cross-view point pairs closer than 0.01 m"
    assert message in str(err.value)
    # a handful of pairs is still "no overlap"
    x[:5] = np.array([5.0, 0.0, 0.0]) + np.arange(5)[:, None] * 0.1  # 10 cm apart, far away
    x[200:205] = x[:5] + 0.001
    with pytest.raises(InputError, match="only 5 cross-view"):
        train_refiner(f, x, v, RefineConfig(iterations=1), source="s")


# --------------------------------------------------------------------------------------------
# loss


def naive_nt_xent(z: torch.Tensor, tau: float, mask: torch.Tensor | None) -> torch.Tensor:
    u = torch.nn.functional.normalize(z, dim=1)
    m = u.shape[0] // 2
    total = torch.zeros((), dtype=z.dtype)
    for i in range(2 * m):
        p = (i + m) % (2 * m)
        num = torch.exp(u[i] @ u[p] / tau)
        den = sum(
            torch.exp(u[i] @ u[j] / tau)
            for j in range(2 * m)
            if j != i and (j == p or mask is None or not mask[i, j])
        )
        total = total - torch.log(num / den)
    return total / (2 * m)


def test_info_nce_matches_naive_formula():
    gen = torch.Generator().manual_seed(3)
    z = torch.randn(12, 5, generator=gen, dtype=torch.float64)
    torch.testing.assert_close(info_nce_loss(z, 0.5), naive_nt_xent(z, 0.5, None))
    mask = torch.rand(12, 12, generator=gen) < 0.3
    mask[torch.arange(12), torch.arange(12).roll(6)] = True  # positives are never masked
    torch.testing.assert_close(info_nce_loss(z, 0.5, mask), naive_nt_xent(z, 0.5, mask))
    # perfectly aligned, well-separated pairs → loss → 0 at small τ
    e = torch.eye(6, dtype=torch.float64)
    assert info_nce_loss(torch.cat([e, e]), 0.01) < 1e-6
    # identical embeddings for every item → log(2N − 1)
    ones = torch.ones(8, 3, dtype=torch.float64)
    assert info_nce_loss(ones, 0.1).item() == pytest.approx(math.log(7))


# --------------------------------------------------------------------------------------------
# the network


def test_residual_is_identity_at_init(rng):
    f = torch.from_numpy(rng.normal(size=(50, 12)).astype(np.float32))
    phi = Refiner(12, RefineConfig(input_norm="none"))
    phi.fit_input_stats(f)
    torch.testing.assert_close(phi(f), torch.nn.functional.normalize(f, dim=1))
    phi = Refiner(12, RefineConfig(input_norm="center"))
    phi.fit_input_stats(f)
    torch.testing.assert_close(phi(f), torch.nn.functional.normalize(f - f.mean(0), dim=1))
    phi = Refiner(12, RefineConfig(input_norm="standardize"))
    phi.fit_input_stats(f)
    z = (f - f.mean(0)) / (f - f.mean(0)).square().mean(0).sqrt()
    torch.testing.assert_close(phi(f), torch.nn.functional.normalize(z, dim=1))


def test_reduced_output_skips_through_principal_directions(rng):
    low = rng.normal(size=(400, 3)) @ rng.normal(size=(3, 10))  # rank 3 in 10 dims
    f = torch.from_numpy((low + 0.01 * rng.normal(size=(400, 10))).astype(np.float32))
    phi = Refiner(10, RefineConfig(out_dim=4))
    phi.fit_input_stats(f)
    basis = phi.basis.double()
    torch.testing.assert_close(basis @ basis.T, torch.eye(4, dtype=torch.float64))
    z = phi.normalize_input(f).double()
    kept = (z @ basis[:3].T).square().sum() / z.square().sum()
    assert kept > 0.999  # the skip path keeps the input's 3 principal directions
    out = phi(f)
    assert out.shape == (400, 4)
    torch.testing.assert_close(out.norm(dim=1), torch.ones(400))


def test_plain_design_and_config_validation():
    phi = Refiner(8, RefineConfig(residual=False, hidden=(16, 16), out_dim=5))
    assert [type(m).__name__ for m in phi.mlp] == ["Linear", "ReLU", "Linear", "ReLU", "Linear"]
    assert not hasattr(phi, "basis")
    assert phi(torch.randn(3, 8)).shape == (3, 5)
    with pytest.raises(ValueError):
        RefineConfig(temperature=0)
    with pytest.raises(ValueError):
        RefineConfig(hidden=(0,))
    with pytest.raises(ValueError):
        RefineConfig(unknown=1)
    cfg = RefineConfig()
    with pytest.raises(ValueError):
        cfg.iterations = 3  # frozen
    for name, info in RefineConfig.model_fields.items():
        assert info.description, name
    paper = RefineConfig.paper_reference()
    sizes = (paper.hidden, paper.out_dim, paper.head_dim, paper.temperature)
    assert sizes == ((3072,), 768, 64, 0.007)


# --------------------------------------------------------------------------------------------
# training


def test_training_makes_features_view_consistent(rng):
    points, view_id, f, n = two_view_problem(rng)
    raw = match_accuracy(f, n)
    seen: list[tuple[int, float]] = []
    cfg = RefineConfig(iterations=200, positive_radius=0.005, learning_rate=3e-3, batch_pairs=128)
    trained = train_refiner(f, points, view_id, cfg, progress=lambda i, l: seen.append((i, l)))
    refined = trained.apply(f)
    assert refined.dtype == np.float32 and refined.shape == f.shape
    np.testing.assert_allclose(np.linalg.norm(refined, axis=1), 1.0, atol=1e-5)
    acc = match_accuracy(refined, n)
    assert raw < 0.25 and acc > raw + 0.4, (raw, acc)
    assert [i for i, _ in seen] == list(range(1, 201))
    np.testing.assert_array_equal([loss for _, loss in seen], trained.losses)
    assert trained.losses[-10:].mean() < 0.5 * trained.losses[:10].mean()
    assert 0.9 * n < trained.n_pairs <= n and trained.positive_radius == 0.005


def test_training_is_deterministic(rng):
    points, view_id, f, _ = two_view_problem(rng, side=10)
    cfg = RefineConfig(iterations=30, positive_radius=0.005, batch_pairs=32, hidden=(32,), seed=7)
    a = train_refiner(f, points, view_id, cfg)
    b = train_refiner(f, points, view_id, cfg)
    state_a, state_b = a.phi.state_dict(), b.phi.state_dict()
    assert list(state_a) == list(state_b)
    for name, t in state_a.items():
        assert torch.equal(t, state_b[name]), name
    np.testing.assert_array_equal(a.losses, b.losses)
    c = train_refiner(f, points, view_id, cfg.model_copy(update={"seed": 8}))
    assert not np.array_equal(a.losses, c.losses)


def test_scene_centring_uses_each_scenes_own_mean(rng):
    points, view_id, f, _ = two_view_problem(rng, side=10)
    cfg = RefineConfig(iterations=20, positive_radius=0.005, batch_pairs=32, hidden=(32,), seed=2, input_norm="center")
    centred = train_refiner(f, points, view_id, cfg)
    scene = train_refiner(f, points, view_id, cfg.model_copy(update={"input_norm": "scene-center"}))
    # trained on the same normalised input, so identical on the source scene itself
    np.testing.assert_allclose(scene.apply(f), centred.apply(f), atol=1e-6)
    offset = rng.normal(size=(1, f.shape[1])).astype(np.float32)
    shifted = f[::3] + offset  # another scene: other points, another mean
    expected = centred.phi(torch.from_numpy(shifted - shifted.mean(0) + centred.phi.mean.numpy()))
    np.testing.assert_allclose(scene.apply(shifted), expected.detach().numpy(), atol=1e-5)
    assert not np.allclose(centred.apply(shifted), scene.apply(shifted), atol=1e-3)
    np.testing.assert_allclose(scene.apply(shifted), scene.apply(f[::3] - 2 * offset), atol=1e-5)


def test_training_leaves_global_state_alone(rng):
    points, view_id, f, _ = two_view_problem(rng, side=8)
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    with torch_threads(2):
        cfg = RefineConfig(iterations=3, positive_radius=0.005, threads=1)
        train_refiner(f, points, view_id, cfg)
        assert torch.get_num_threads() == 2
    torch.testing.assert_close(torch.rand(3), expected)


def test_apply_accepts_tensors_and_checks_shape(rng):
    points, view_id, f, _ = two_view_problem(rng, side=8)
    cfg = RefineConfig(iterations=2, positive_radius=0.005, apply_batch=7)
    trained = train_refiner(f, points, view_id, cfg)
    np.testing.assert_array_equal(trained.apply(torch.from_numpy(f)), trained.apply(f))
    with torch.no_grad():
        direct = trained.phi(torch.from_numpy(f)).numpy()
    np.testing.assert_allclose(trained.apply(f), direct, atol=1e-6)
    with pytest.raises(ValueError):
        trained.apply(f[:, :3])


def test_time_train_steps_runs():
    cfg = RefineConfig(hidden=(8,), batch_pairs=16)
    assert 0 < time_train_steps(16, cfg, steps=2, warmup=1) < 5
    head = ProjectionHead(5, 3, torch.Generator().manual_seed(0))
    assert head(torch.zeros(2, 5)).shape == (2, 3)


# --------------------------------------------------------------------------------------------
# safetensors IO


@pytest.fixture
def trained(rng):
    points, view_id, f, _ = two_view_problem(rng, side=8)
    cfg = RefineConfig(iterations=5, positive_radius=0.005, out_dim=16, hidden=(24, 20))
    return train_refiner(f, points, view_id, cfg), f


def test_safetensors_round_trip(trained, tmp_path):
    refiner, f = trained
    path = tmp_path / "refine.safetensors"
    save_refiner(refiner, path)
    loaded = load_refiner(path, refiner.config)
    np.testing.assert_array_equal(loaded.apply(f), refiner.apply(f))
    assert loaded.positive_radius == refiner.positive_radius and loaded.n_pairs == refiner.n_pairs
    assert loaded.in_dim == 64 and loaded.out_dim == 16
    refiner.save(tmp_path / "again.safetensors")
    again = load_refiner(tmp_path / "again.safetensors", refiner.config)
    for name, t in refiner.phi.state_dict().items():
        assert torch.equal(again.phi.state_dict()[name], t), name
    assert sorted(p.name for p in tmp_path.iterdir()) == ["again.safetensors", "refine.safetensors"]


def test_load_rejects_bad_files(trained, tmp_path):
    refiner, _ = trained
    path = tmp_path / "refine.safetensors"
    save_refiner(refiner, path)
    data = path.read_bytes()

    def expect(problem: str, file, config=refiner.config):
        with pytest.raises(InputError, match=problem) as err:
            load_refiner(file, config)
        assert err.value.source == str(file)

    expect("not found", tmp_path / "missing.safetensors")
    truncated = tmp_path / "truncated.safetensors"
    truncated.write_bytes(data[: len(data) // 2])
    expect("not a valid safetensors file", truncated)
    garbage = tmp_path / "garbage.safetensors"
    garbage.write_bytes(b"\x00" * 7)
    expect("not a valid safetensors file", garbage)
    expect("architecture", path, refiner.config.model_copy(update={"hidden": (24,)}))

    state = {k: v.clone() for k, v in refiner.phi.state_dict().items()}
    meta = {
        "format": "sparsedff-refiner/1",
        "in_dim": "64",
        "out_dim": "16",
        "architecture": json.dumps(refiner.config.architecture(), sort_keys=True),
    }
    wrong = dict(state, **{"mlp.0.weight": torch.zeros(24, 63)})
    save_file(wrong, str(tmp_path / "shape.safetensors"), metadata=meta)
    expect("shape", tmp_path / "shape.safetensors")
    missing = {k: v for k, v in state.items() if k != "mlp.2.bias"}
    save_file(missing, str(tmp_path / "keys.safetensors"), metadata=meta)
    expect("missing", tmp_path / "keys.safetensors")
    nan = dict(state, **{"mean": torch.full((64,), float("nan"))})
    save_file(nan, str(tmp_path / "nan.safetensors"), metadata=meta)
    expect("NaN", tmp_path / "nan.safetensors")
    save_file(state, str(tmp_path / "format.safetensors"), metadata={"format": "other"})
    expect("not a refiner file", tmp_path / "format.safetensors")


def test_pair_candidates_thin_only_a_dense_cloud(rng):
    sparse = np.c_[rng.uniform(0, 0.25, (3000, 2)), np.zeros(3000)]  # ~15 neighbours within 1 cm
    assert pair_candidates(sparse, 0.01, 64) is None and pair_candidates(sparse, 0.01, None) is None
    dense = np.c_[rng.uniform(0, 0.25, (60000, 2)), np.zeros(60000)]  # ~300
    subset = pair_candidates(dense, 0.01, 64)
    assert subset is not None and np.all(np.diff(subset) > 0)
    assert len(subset) / len(dense) == pytest.approx(64 / mean_neighbors(dense, 0.01), rel=0.1)
    assert np.array_equal(subset, pair_candidates(dense, 0.01, 64))


def test_training_on_a_dense_cloud_uses_pairs_of_the_subset(rng):
    n = 60000
    x = np.c_[rng.uniform(0, 0.25, (n, 2)), np.zeros(n)]
    v = rng.integers(0, 4, n)
    f = rng.normal(size=(n, 8)).astype(np.float32)
    config = RefineConfig(iterations=3, batch_pairs=32)
    trained = train_refiner(f, x, v, config)
    subset = pair_candidates(x, 0.01, config.max_pair_density, config.seed)
    expected = find_positive_pairs(x[subset], v[subset], 0.01)
    assert trained.n_pairs == len(expected) < len(find_positive_pairs(x, v, 0.01)) / 10
    unbounded = train_refiner(f[:3000], x[:3000], v[:3000], config.model_copy(update={"max_pair_density": None}))
    bounded = train_refiner(f[:3000], x[:3000], v[:3000], config)
    assert unbounded.n_pairs == bounded.n_pairs and np.array_equal(unbounded.losses, bounded.losses)
