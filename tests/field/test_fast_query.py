"""The fast field query (sparsedff.field.fast_query) against the field, a naive reference of the
field's definition, e_feature and autograd; the far blend is one formula (field.far_weight)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sparsedff.field.fast_query import (
    FastFieldQuery,
    _BlendL1,
    _sampled_row_dots_naive,
    _SampledBlendL1,
    field_function,
    sampled_row_dots,
)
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
    reference = e_feature(f_src, field(q))
    weights = torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)
    (g_ref,) = torch.autograd.grad((reference * weights).sum() + field.nearest_distance(q).sum(), q)
    values = []
    for sampled in (False, True):
        fused, nearest = FastFieldQuery(field).feature_energy(f_src, q, sampled=sampled)
        assert torch.allclose(fused, reference, atol=1e-12)
        assert torch.allclose(nearest, field.nearest_distance(q), atol=1e-12)
        (g_fused,) = torch.autograd.grad((fused * weights).sum() + nearest.sum(), q)
        assert torch.allclose(g_fused, g_ref, atol=1e-10)
        values.append(fused)
    assert torch.equal(values[0], values[1])  # the same forward, bit for bit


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




def test_sampled_row_dots_equal_the_gathered_products(rng: np.random.Generator) -> None:
    """``table[index[m, j]] · rows[m]`` against the gathered reference, and each row's result
    independent of the other rows and of the thread count (the optimiser's restarts stay
    independent, and its result does not depend on the threads)."""
    from sparsedff.field.threads import torch_threads

    table = torch.tensor(rng.normal(size=(300, 37)), dtype=torch.float32)
    index = torch.stack([torch.from_numpy(rng.permutation(300)[:8]) for _ in range(2000)])
    rows = torch.tensor(rng.normal(size=(2000, 37)), dtype=torch.float32)
    with torch_threads(1):
        one = sampled_row_dots(index, rows, table)
        part = sampled_row_dots(index[1500:1501], rows[1500:1501], table)
    with torch_threads(2):
        two = sampled_row_dots(index, rows, table)
    torch.testing.assert_close(one, _sampled_row_dots_naive(index, rows, table), rtol=1e-5, atol=1e-5)
    assert torch.equal(one, two) and torch.equal(part, one[1500:1501])
    d = sampled_row_dots(index[:5], rows.double()[:5], table.double())
    torch.testing.assert_close(d, _sampled_row_dots_naive(index[:5], rows.double()[:5], table.double()), rtol=1e-12,
                               atol=1e-12)


@pytest.mark.parametrize("far", [False, True])
def test_sampled_blend_l1_gradcheck(rng: np.random.Generator, far: bool) -> None:
    """The fused IDW + blend + L1 node: the value of ``_BlendL1`` on the IDW sum, bit for bit,
    and its gradient in the weights and the blend by finite differences."""
    B, Q, k, C, N = 2, 5, 3, 4, 20
    table = torch.tensor(rng.normal(size=(N, C)))
    index = torch.stack([torch.from_numpy(rng.permutation(N)[:k]) for _ in range(B * Q)])
    w = torch.tensor(rng.uniform(0.1, 1.0, size=(B * Q, k)), requires_grad=True)
    s = torch.tensor(rng.uniform(0.1, 0.9, size=(B, Q, 1)), requires_grad=True) if far else None
    neutral = torch.tensor(rng.normal(size=C))
    f_src = torch.tensor(rng.normal(size=(Q, C)))
    base = torch.nn.functional.embedding_bag(index, table, per_sample_weights=w, mode="sum").view(B, Q, C)
    assert torch.equal(_SampledBlendL1.apply(w, s, index, table, neutral, f_src), _BlendL1.apply(base, s, neutral, f_src))
    if far:
        assert torch.autograd.gradcheck(lambda w, s: _SampledBlendL1.apply(w, s, index, table, neutral, f_src), (w, s))
    else:
        assert torch.autograd.gradcheck(lambda w: _SampledBlendL1.apply(w, None, index, table, None, f_src), (w,))
