"""The fast field query (sparsedff.field.fast_query) against the field, a naive reference of the
field's definition, e_feature and autograd; the far blend is one formula (field.far_weight)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sparsedff.field.fast_query import FastFieldQuery, _BlendL1, field_function
from sparsedff.field.field import FeatureField, blend_far, far_weight
from sparsedff.hand.energy import e_feature


def _naive_field(x: np.ndarray, f: np.ndarray, q: np.ndarray, k: int, eps: float, cutoff: float | None,
                 neutral: np.ndarray) -> np.ndarray:
    """The field's definition written out in numpy: brute-force k nearest points, weights
    ∝ 1/(d² + ε), and the far blend (1 − s)·f_IDW + s·neutral, s = t²/(1 + t²), t = (d − c)/c."""
    d2 = ((q[:, None, :] - x[None]) ** 2).sum(-1)
    idx = np.argsort(d2, axis=1, kind="stable")[:, :k]
    dk = np.take_along_axis(d2, idx, 1)
    w = 1.0 / (dk + eps)
    w /= w.sum(1, keepdims=True)
    out = (w[:, :, None] * f[idx]).sum(1)
    if cutoff is None:
        return out
    t = np.maximum(np.sqrt(dk[:, 0]) - cutoff, 0.0) / cutoff
    s = (t * t / (1.0 + t * t))[:, None]
    return (1.0 - s) * out + s * neutral


@pytest.mark.parametrize(("neutral", "cutoff"), [("zero", 0.02), ("mean", 0.02), ("zero", None)])
def test_field_and_fast_query_follow_the_naive_definition(rng: np.random.Generator, neutral: str,
                                                          cutoff: float | None) -> None:
    x = rng.uniform(-0.05, 0.05, size=(400, 3))
    f = rng.normal(size=(400, 6))
    field = FeatureField(x, f, k=8, cutoff_m=cutoff, neutral=neutral)  # type: ignore[arg-type]
    q = rng.uniform(-0.15, 0.15, size=(300, 3))
    want = _naive_field(x, f, q, 8, field.eps, cutoff, field.neutral.numpy())
    got, far = field.query(torch.from_numpy(q))
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(FastFieldQuery(field)(torch.from_numpy(q)).numpy(), want, rtol=1e-9, atol=1e-12)
    if cutoff is not None:
        assert far.any() and not far.all()


def test_far_weight_is_the_one_blend_formula() -> None:
    c = 0.05
    d = torch.tensor([0.0, 0.03, 0.05, 0.075, 0.1, 1.0], dtype=torch.float64)
    s = far_weight(d * d, c)
    t = torch.clamp(d - c, min=0.0) / c
    assert torch.allclose(s, t * t / (1 + t * t), atol=1e-15)
    assert s[:3].eq(0).all() and s[4] == pytest.approx(0.5)
    assert far_weight(d[:3] ** 2, c) is None and far_weight(d * d, None) is None
    f = torch.ones(6, 2, dtype=torch.float64)
    neutral = torch.tensor([3.0, -1.0], dtype=torch.float64)
    assert torch.allclose(blend_far(f, s, neutral), (1 - s)[:, None] * f + s[:, None] * neutral)


def test_field_function_wraps_only_a_feature_field(rng: np.random.Generator) -> None:
    field = FeatureField(rng.uniform(size=(20, 3)), rng.normal(size=(20, 2)))
    assert isinstance(field_function(field, 4), FastFieldQuery) and field_function(field, 4).candidates == 9
    other = lambda q: q  # noqa: E731
    assert field_function(other) is other


def _untied(x: np.ndarray, q: torch.Tensor, k: int, gap: float = 1e-6) -> torch.Tensor:
    """(…,) True where the k-th and (k+1)-th nearest of the points ``x`` are more than ``gap``
    apart in distance from the (…, 3) queries: there the k nearest are the same in float32 and
    float64 (the fast query is exact up to such ties, its docstring)."""
    flat = q.detach().double().reshape(-1, 3).numpy()
    d = np.sort(np.sqrt(((flat[:, None, :] - x[None]) ** 2).sum(-1)), axis=1)
    return torch.from_numpy(d[:, k] - d[:, k - 1] > gap).view(q.shape[:-1])


def test_fast_field_query_equals_field(rng: np.random.Generator) -> None:
    x = rng.uniform(-0.05, 0.05, size=(1500, 3))
    f = rng.normal(size=(1500, 16)).astype(np.float32)
    field = FeatureField(x, f, k=8, cutoff_m=0.03)
    fast = FastFieldQuery(field, candidates=16)
    q = torch.tensor(rng.uniform(-0.12, 0.12, size=(4, 300, 3)), dtype=torch.float32)
    for step in range(12):  # a moving batch: small steps reuse neighbours, large ones search
        scale = 0.0005 if step % 4 else 0.02
        q = q + torch.tensor(rng.normal(scale=scale, size=q.shape), dtype=torch.float32)
        ok = _untied(x, q, field.k)
        assert ok.float().mean() > 0.99
        qa = q.clone().requires_grad_(True)
        qb = q.clone().requires_grad_(True)
        got, want = fast(qa), field(qb)
        assert torch.allclose(got[ok], want[ok], atol=2e-6, rtol=1e-5)
        weights = torch.tensor(rng.normal(size=got.shape), dtype=torch.float32)
        (got * weights).sum().backward()
        (want * weights).sum().backward()
        assert torch.allclose(qa.grad[ok], qb.grad[ok], atol=1e-3, rtol=1e-4)
        rows = ok.reshape(-1).numpy()
        assert np.array_equal(np.sort(fast.neighbors(q.reshape(-1, 3)).numpy(), 1)[rows],
                              np.sort(field.neighbors(q.reshape(-1, 3)), 1)[rows])
    assert fast.searched < fast.queried  # neighbours were reused
    exact = FastFieldQuery(field, candidates=None)
    assert torch.allclose(exact(q), field(q), atol=2e-6, rtol=1e-5)
    small = FeatureField(x[:10], f[:10], k=8)  # K' clamps to N: never searched again
    tiny = FastFieldQuery(small, candidates=16)
    for _ in range(3):
        q = q + 0.01
        assert torch.allclose(tiny(q), small(q), atol=2e-6, rtol=1e-5)
    assert tiny.searched == q.numel() // 3


@pytest.mark.parametrize(("cutoff", "neutral"), [(0.02, "zero"), (0.02, "mean"), (None, "zero")])
def test_fused_feature_energy_equals_e_feature(rng: np.random.Generator, cutoff: float | None, neutral: str) -> None:
    x = rng.uniform(-0.05, 0.05, size=(800, 3))
    field = FeatureField(x, rng.normal(size=(800, 12)) + 0.5, k=8, cutoff_m=cutoff, neutral=neutral)  # type: ignore[arg-type]
    q = torch.tensor(rng.uniform(-0.1, 0.1, size=(3, 50, 3)), requires_grad=True)
    f_src = torch.tensor(rng.normal(size=(50, 12)))
    fused, nearest = FastFieldQuery(field).feature_energy(f_src, q)
    reference = e_feature(f_src, field(q))
    assert torch.allclose(fused, reference, atol=1e-12)
    assert torch.allclose(nearest, field.nearest_distance(q), atol=1e-12)
    weights = torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)
    (g_fused,) = torch.autograd.grad((fused * weights).sum() + nearest.sum(), q)
    (g_ref,) = torch.autograd.grad((reference * weights).sum() + field.nearest_distance(q).sum(), q)
    assert torch.allclose(g_fused, g_ref, atol=1e-10)


def test_blend_l1_gradcheck(rng: np.random.Generator) -> None:
    base = torch.tensor(rng.normal(size=(2, 5, 4)), requires_grad=True)
    s = torch.tensor(rng.uniform(0.1, 0.9, size=(2, 5, 1)), requires_grad=True)
    neutral = torch.tensor(rng.normal(size=4))
    f_src = torch.tensor(rng.normal(size=(5, 4)))
    assert torch.autograd.gradcheck(lambda b, w: _BlendL1.apply(b, w, neutral, f_src), (base, s))
    assert torch.autograd.gradcheck(lambda b: _BlendL1.apply(b, None, neutral, f_src), (base,))
    fused = _BlendL1.apply(base, s, neutral, f_src)
    blended = blend_far(base.reshape(-1, 4), s.reshape(-1), neutral).view(2, 5, 4)
    assert torch.allclose(fused, e_feature(f_src, blended), atol=1e-14)
    zero = torch.zeros(4, dtype=torch.float64)
    assert torch.equal(_BlendL1.apply(base, s, None, f_src), _BlendL1.apply(base, s, zero, f_src))


