"""FeatureField (kNN IDW) against its definition, the dense reference and autograd."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sparsedff.field import FeatureField, dense_reference_query
from sparsedff.field.threads import kdtree_threads


def spaced_points(rng: np.random.Generator, n: int, min_gap: float = 0.004) -> np.ndarray:
    """(n, 3) points in a 5 cm cube with pairwise distances ≥ ``min_gap`` (rejection sampling)."""
    pts: list[np.ndarray] = []
    while len(pts) < n:
        p = rng.uniform(0.0, 0.05, 3)
        if all(np.linalg.norm(p - o) >= min_gap for o in pts):
            pts.append(p)
    return np.array(pts)


def test_exact_at_data_points(rng):
    x = spaced_points(rng, 60)
    f = rng.normal(size=(60, 5)).astype(np.float32)
    field = FeatureField(x, f, k=8, eps=1e-12)
    out, far = field.query(torch.from_numpy(x))
    np.testing.assert_allclose(out.numpy(), f, atol=1e-5)
    assert not far.any()


def test_default_eps_softens_at_data_points(rng):
    """With ε = 1e-6 m² the value at x_i is f_i only up to ε / (gap² + ε) per neighbour."""
    x = spaced_points(rng, 40, min_gap=0.01)
    f = rng.normal(size=(40, 3))
    out, _ = FeatureField(x, f, k=4).query(torch.from_numpy(x))
    err = np.abs(out.numpy() - f).max()
    assert 0 < err < 0.1 * np.abs(f).max()


def test_weights_are_convex_and_local(rng):
    """With one-hot features the field returns its weights: ≥ 0, sum 1, on the k nearest."""
    n, k = 50, 6
    x = rng.uniform(0, 0.05, (n, 3))
    field = FeatureField(x, np.eye(n), k=k, cutoff_m=None)
    q = torch.from_numpy(rng.uniform(-0.01, 0.06, (200, 3)))
    w, _ = field.query(q)
    w = w.numpy()
    assert (w >= 0).all()
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-6)
    nb = field.neighbors(q)
    outside = np.ones_like(w, dtype=bool)
    np.put_along_axis(outside, nb, False, axis=1)
    assert np.all(w[outside] == 0)
    # nearer neighbours weigh more
    w_nb = np.take_along_axis(w, nb, axis=1)
    assert np.all(np.diff(w_nb, axis=1) <= 1e-12)


def test_one_dimensional_result_between_neighbour_extremes(rng):
    x = rng.uniform(0, 0.05, (80, 3))
    f = rng.normal(size=(80, 1))
    field = FeatureField(x, f, k=5, cutoff_m=None)
    q = torch.from_numpy(rng.uniform(0, 0.05, (300, 3)))
    out = field(q).numpy()[:, 0]
    nbf = f[field.neighbors(q), 0]
    assert np.all(out >= nbf.min(1) - 1e-12) and np.all(out <= nbf.max(1) + 1e-12)


@pytest.mark.parametrize("cutoff", [None, 0.01])
def test_gradcheck_float64(rng, cutoff):
    x = rng.uniform(0, 0.05, (30, 3))
    f = rng.normal(size=(30, 4))
    field = FeatureField(x, f, k=5, eps=1e-6, cutoff_m=cutoff)
    near = rng.uniform(0, 0.05, (6, 3))
    far = rng.uniform(0, 0.05, (4, 3)) + np.array([0.0, 0.0, 0.04])  # 1–9 cm above the cloud
    q = torch.tensor(np.concatenate([near, far]), dtype=torch.float64, requires_grad=True)
    if cutoff is not None:
        assert field.query(q)[1].any()
    assert torch.autograd.gradcheck(lambda t: field.query(t)[0], (q,), eps=1e-7, atol=1e-6)


def test_matches_dense_reference_when_k_is_n(rng):
    n = 40
    x = rng.uniform(0, 0.05, (n, 3))
    f = rng.normal(size=(n, 6))
    q = torch.from_numpy(rng.uniform(-0.02, 0.07, (3, 25, 3)))
    field = FeatureField(x, f, k=n, eps=1e-6, cutoff_m=None)
    ref = dense_reference_query(x, f, q, eps=1e-6)
    assert ref.shape == (3, 25, 6)
    np.testing.assert_allclose(field(q).numpy(), ref.numpy(), rtol=1e-10, atol=1e-12)


def test_dense_reference_blocks_and_gradient(rng, monkeypatch):
    import sparsedff.field.field as mod

    x = rng.uniform(0, 0.05, (20, 3))
    f = rng.normal(size=(20, 2))
    q = torch.tensor(rng.uniform(0, 0.05, (7, 3)), requires_grad=True)
    whole = dense_reference_query(x, f, q)
    monkeypatch.setattr(mod, "_DENSE_ELEMENTS", 40)  # 2 queries per block
    blocked = dense_reference_query(x, f, q)
    torch.testing.assert_close(whole, blocked)
    assert torch.autograd.gradcheck(lambda t: dense_reference_query(x, f, t), (q,))


def test_k_larger_than_n_is_clamped(rng):
    x = rng.uniform(0, 0.05, (3, 3))
    f = rng.normal(size=(3, 2))
    field = FeatureField(x, f, k=8, cutoff_m=None)
    assert field.k == 3
    q = torch.from_numpy(rng.uniform(0, 0.05, (5, 3)))
    torch.testing.assert_close(field(q), dense_reference_query(x, f, q))


def test_far_flag_and_blend(rng):
    x = rng.uniform(0, 0.05, (50, 3))
    f = rng.normal(size=(50, 3))
    c = 0.02
    field = FeatureField(x, f, k=4, cutoff_m=c)
    pure = FeatureField(x, f, k=4, cutoff_m=None)
    top = x[np.argmax(x[:, 2])]
    dirs = np.array([0.0, 0.0, 1.0])
    q = torch.from_numpy(np.stack([top + dirs * h for h in (0.0, 0.01, 0.02, 0.04, 0.4)]))
    out, far = field.query(q)
    d = field.nearest_distance(q).numpy()
    np.testing.assert_array_equal(far.numpy(), d > c)
    idw = pure(q)
    t = np.maximum(d - c, 0) / c
    s = t**2 / (1 + t**2)
    np.testing.assert_allclose(out.numpy(), (1 - s)[:, None] * idw.numpy(), atol=1e-12)
    # inside the cutoff the field is the pure kNN IDW
    near = ~far.numpy()
    np.testing.assert_allclose(out.numpy()[near], idw.numpy()[near])
    # 40 cm away the field is almost the neutral (zero) feature
    assert np.abs(out.numpy()[-1]).max() < 0.01 * np.abs(f).max()


def test_mean_neutral(rng):
    x = rng.uniform(0, 0.05, (20, 3))
    f = rng.normal(size=(20, 3))
    field = FeatureField(x, f, k=4, cutoff_m=0.01, neutral="mean")
    out = field(torch.tensor([[10.0, 10.0, 10.0]], dtype=torch.float64))
    np.testing.assert_allclose(out.numpy()[0], f.mean(0), atol=1e-5)


def test_far_gradient_pulls_toward_the_cloud(rng):
    """An L1 feature energy with the cloud's own feature as target decreases toward the cloud."""
    x = rng.uniform(0, 0.05, (200, 3))
    x[:, 2] = 0.0
    f = np.tile(rng.normal(size=(1, 8)), (200, 1)) + 0.1 * rng.normal(size=(200, 8))
    f /= np.linalg.norm(f, axis=1, keepdims=True)
    field = FeatureField(x, f, k=8, cutoff_m=0.02)
    target = torch.from_numpy(f.mean(0))
    for h in (0.03, 0.06, 0.2):
        q = torch.tensor([[0.025, 0.025, h]], dtype=torch.float64, requires_grad=True)
        (field(q) - target).abs().sum().backward()
        assert q.grad[0, 2] > 0, h  # descending the energy lowers the query toward z = 0


def test_batched_equals_per_batch(rng):
    x = rng.uniform(0, 0.05, (100, 3))
    f = rng.normal(size=(100, 5)).astype(np.float32)
    field = FeatureField(x, f)
    q = torch.from_numpy(rng.uniform(-0.05, 0.1, (4, 30, 3)).astype(np.float32))
    out, far = field.query(q)
    assert out.shape == (4, 30, 5) and far.shape == (4, 30)
    assert out.dtype == torch.float32
    for b in range(4):
        ob, fb = field.query(q[b])
        torch.testing.assert_close(out[b], ob)
        assert torch.equal(far[b], fb)
    single, single_far = field.query(q[0, 0])
    assert single.shape == (5,) and single_far.shape == ()
    torch.testing.assert_close(single, out[0, 0])


def test_float32_gradient_flows(rng):
    x = rng.uniform(0, 0.05, (50, 3))
    field = FeatureField(x, rng.normal(size=(50, 4)))
    q = torch.tensor(rng.uniform(0, 0.05, (2, 8, 3)), dtype=torch.float32, requires_grad=True)
    field(q).sum().backward()
    assert q.grad is not None and q.grad.shape == q.shape and torch.isfinite(q.grad).all()


def test_nearest_distance(rng):
    x = rng.uniform(0, 0.05, (60, 3))
    field = FeatureField(x, np.zeros((60, 1)))
    qn = rng.uniform(-0.05, 0.1, (40, 3))
    q = torch.tensor(qn, requires_grad=True)
    d = field.nearest_distance(q)
    ref = np.linalg.norm(qn[:, None] - x[None], axis=-1).min(1)
    np.testing.assert_allclose(d.detach().numpy(), ref)
    assert torch.autograd.gradcheck(field.nearest_distance, (q,))


def test_invalid_inputs():
    with pytest.raises(ValueError):
        FeatureField(np.zeros((0, 3)), np.zeros((0, 2)))
    with pytest.raises(ValueError):
        FeatureField(np.zeros((3, 3)), np.zeros((2, 2)))
    with pytest.raises(ValueError):
        FeatureField(np.zeros((3, 3)), np.zeros((3, 2)), k=0)
    field = FeatureField(np.zeros((3, 3)), np.zeros((3, 2)))
    with pytest.raises(ValueError):
        field.query(torch.zeros(4, 2))


def test_kdtree_threads_scopes_the_count_and_keeps_results(rng):
    x = rng.uniform(0.0, 0.05, (500, 3))
    field = FeatureField(x, rng.normal(size=(500, 4)))
    q = rng.uniform(-0.02, 0.07, (300, 3))
    want = field.neighbors(q)
    with kdtree_threads(None) as before:
        pass
    with kdtree_threads(1) as inside:
        got = field.neighbors(q)
    with kdtree_threads(None) as after:
        pass
    assert np.array_equal(got, want)
    if before is not None:  # pykdtree's OpenMP runtime was found
        assert inside == 1 and after == before
    with pytest.raises(ValueError):
        with kdtree_threads(0):
            pass
