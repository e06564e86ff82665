"""The feature field, faster, for the optimiser's batch of query points (paper §3.3).

:class:`FastFieldQuery` evaluates a :class:`~sparsedff.field.field.FeatureField` — the same
definition, the same far blend (:func:`~sparsedff.field.field.far_weight`) — for a (B, Q, 3)
batch that moves a little per call, and gives the feature term ``E_feat`` of the grasp energy
directly (:meth:`FastFieldQuery.feature_energy`: the far blend and the L1 fused into one
autograd node, :class:`_BlendL1`). :func:`field_function` is how the grasp energy
(:class:`~sparsedff.hand.energy.GraspEnergy`) turns its target into a function of the query
points. Equal to ``field.query`` and ``e_feature`` up to float rounding (tested); measurements
in ``docs/profile-optimize.md``.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable

import numpy as np
import torch
from pykdtree.kdtree import KDTree

from sparsedff.field.field import FeatureField, blend_far, far_weight


class FastFieldQuery:
    """:meth:`FeatureField.query`, faster for a batch of query points that moves a little per call.

    The field's definition (its module docstring): the k nearest points, weights
    ``w_i ∝ 1/(‖q − x_i‖² + ε)``, and the far blend towards the neutral feature. Two things
    differ in *how* it is computed, not in what:

    * **Neighbours reused, exactly.** Each query keeps the ``candidates`` (K' > k) nearest
      points found at the position ``q0`` of its last tree search, and ``r``, the distance of
      the K'-th. Every other point is at least ``r − ‖q − q0‖`` from ``q``, so when the k-th
      nearest candidate is closer than that (with 1 µm to spare for float32 rounding), the k
      nearest candidates *are* the k nearest points; only the queries that fail the test are
      searched again (in this object's own kd-tree over the field's points). Exact up to ties
      between equidistant points. Fresh queries (or a new batch shape) search every query.
    * **Weighted sum by** ``torch.nn.functional.embedding_bag`` (sum mode, per-sample weights):
      the ``(M, k, C)`` neighbour features are never materialised.

    Differentiable in ``q`` (not in the features), like the field.

    Args:
        target: the field.
        candidates: K', neighbours kept per query (``None`` = no reuse: every call searches
            all queries for the k nearest). A field without a kd-tree (on a GPU, or
            ``search="brute"``) searches every call (:func:`sparsedff.field.knn.knn`);
            ``candidates`` is ignored there.

    Attributes:
        searched: queries searched in the tree so far.
        queried: queries answered so far.
    """

    #: Slack of the reuse test, metres (float32 distances at ~1 m are good to ~1e-7 m).
    TOLERANCE = 1e-6

    def __init__(self, target: FeatureField, candidates: int | None = None) -> None:
        self.field = target
        self.k = target.k
        n = len(target)
        if target.search != "tree":
            candidates = None
        self.candidates = None if candidates is None else min(max(candidates, self.k + 1), n)
        self._points32 = target.points.to(torch.float32)
        self._tree = KDTree(np.ascontiguousarray(target.points.numpy())) if self.candidates is not None else None
        self._features: dict[torch.dtype, torch.Tensor] = {}
        self._neutral: dict[torch.dtype, torch.Tensor] = {}
        self._zero_neutral = not bool(target.neutral.any())
        self._q0: torch.Tensor | None = None
        self._radius = torch.zeros(0)
        self._cand = torch.zeros(0, 0, dtype=torch.int64)
        self.searched = 0
        self.queried = 0

    def _table(self, dtype: torch.dtype) -> torch.Tensor:
        table = self._features.get(dtype)
        if table is None:
            table = self.field.features.to(dtype).contiguous()
            self._features[dtype] = table
        return table

    def _search(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """K' nearest points of (S, 3) queries: indices (S, K') and the K'-th distances (S,)."""
        if self._tree is None or self.candidates is None:
            raise RuntimeError("neighbour reuse is off")
        self.searched += int(q.shape[0])
        d, idx = self._tree.query(q.numpy().astype(np.float64), k=self.candidates)
        radius = torch.from_numpy(d.reshape(-1, self.candidates)[:, -1].astype(np.float32))
        if self.candidates == len(self.field):
            radius.fill_(float("inf"))
        return torch.from_numpy(idx.reshape(-1, self.candidates).astype(np.int64)), radius

    @torch.no_grad()
    def neighbors(self, q: torch.Tensor) -> torch.Tensor:
        """(M, k) int64 indices of the k nearest field points of (M, 3) queries."""
        self.queried += int(q.shape[0])
        if self.candidates is None:
            return self.field.neighbor_index(q)
        q = q.detach().to(torch.float32)
        if self._q0 is None or self._q0.shape != q.shape:
            self._cand, self._radius = self._search(q)
            self._q0 = q.clone()
            return self._cand[:, : self.k].clone()
        nb = self._points32.index_select(0, self._cand.reshape(-1)).view(*self._cand.shape, 3)
        d2 = (q[:, None, :] - nb).square().sum(-1).numpy()
        order = np.argsort(d2, axis=1)[:, : self.k]
        kth = torch.from_numpy(np.sqrt(np.take_along_axis(d2, order[:, -1:], axis=1)[:, 0]))
        reach = torch.linalg.vector_norm(q - self._q0, dim=-1)
        stale = (kth + reach + self.TOLERANCE >= self._radius).nonzero().squeeze(1)
        idx = self._cand.gather(1, torch.from_numpy(order))
        if stale.numel():
            cand, radius = self._search(q.index_select(0, stale))
            self._cand[stale] = cand
            self._radius[stale] = radius
            self._q0[stale] = q.index_select(0, stale)
            idx[stale] = cand[:, : self.k]
        return idx

    def blend_parts(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
        """The field at (M, 3) queries in two parts: the IDW sum ``f_IDW`` (M, C) and the far
        blend ``s`` (M,) of :func:`~sparsedff.field.field.far_weight`, so that ``f = (1 −
        s)·f_IDW + s·neutral`` (``s`` is ``None`` when no query is far); third, the squared
        distance to the nearest point (M,). Differentiable in ``q``."""
        idx, w, d2min = self._weights(q)
        base = torch.nn.functional.embedding_bag(idx, self._table(q.dtype), per_sample_weights=w, mode="sum")
        return base, far_weight(d2min, self.field.cutoff_m), d2min

    def _weights(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The k neighbours of (M, 3) queries (M, k), their IDW weights (M, k) and the squared
        distance to the nearest (M,); differentiable in ``q``."""
        f = self.field
        idx = self.neighbors(q)
        points = self._points32 if q.dtype == torch.float32 else f.points.to(q.dtype)
        nb = points.index_select(0, idx.reshape(-1)).view(*idx.shape, 3)
        d2 = (q[:, None, :] - nb).square().sum(-1)
        inv = 1.0 / (d2 + f.eps)
        w = inv / inv.sum(-1, keepdim=True)
        return idx, w, d2.min(-1).values

    def __call__(self, q: torch.Tensor) -> torch.Tensor:
        """(…, 3) world points → (…, C) features in ``q``'s dtype."""
        base, s, _ = self.blend_parts(q.reshape(-1, 3))
        if s is not None:
            base = blend_far(base, s, self.field.neutral.to(q.dtype))
        return base.reshape(*q.shape[:-1], self.field.dim)

    def feature_energy(
        self, f_src: torch.Tensor, q: torch.Tensor, *, sampled: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``e_feature(f_src, self(q))`` (mean L1 over points and channels) for (B, Q, 3)
        queries and (Q, C) ``f_src`` → (B,), with the blend and the L1 fused into one autograd
        node (:class:`_BlendL1`): a few passes over the (B, Q, C) features instead of a dozen
        (two fewer with the default zero neutral feature, which the node skips). Second, the
        (B, Q) distance of each query to the nearest field point (differentiable), which the
        same neighbour search gives.

        ``sampled=True`` fuses the IDW sum into the node too (:class:`_SampledBlendL1`): the
        same value, and a gradient that is the same up to float rounding, 3–4× cheaper (the
        weights' gradient as a sampled matrix product instead of ``embedding_bag``'s backward;
        the optimiser's ``gradient="chain"``)."""
        B, Q = q.shape[:2]
        if sampled:
            idx, w, d2min = self._weights(q.reshape(-1, 3))
            s = far_weight(d2min, self.field.cutoff_m)
        else:
            base, s, d2min = self.blend_parts(q.reshape(-1, 3))
        nearest = torch.sqrt(torch.clamp(d2min, min=1e-24)).view(B, Q)
        if self._zero_neutral:
            neutral = None
        else:
            neutral = self._neutral.get(q.dtype)
            if neutral is None:
                neutral = self._neutral.setdefault(q.dtype, self.field.neutral.to(q.dtype))
        blend = None if s is None else s.view(B, Q, 1)
        if sampled:
            energy = _SampledBlendL1.apply(w, blend, idx, self._table(q.dtype), neutral, f_src.to(q.dtype))
        else:
            energy = _BlendL1.apply(base.view(B, Q, self.field.dim), blend, neutral, f_src.to(q.dtype))
        return energy, nearest


class _BlendL1(torch.autograd.Function):
    """``mean_{q,c} |(1 − s)·f_IDW + s·neutral − f_src|`` per batch element, fused.

    The far blend of :func:`~sparsedff.field.field.blend_far` (with ``s`` from
    :func:`~sparsedff.field.field.far_weight`) and the L1 of
    :func:`~sparsedff.hand.energy.e_feature` in one node; the blend's float operations are
    ordered as below, so it equals ``e_feature(f_src, blend_far(…))`` up to rounding (tested).

    Inputs: ``base`` (B, Q, C) = f_IDW, ``s`` (B, Q, 1) or ``None`` (no far point),
    ``neutral`` (C,) or ``None`` (the zero vector), ``f_src`` (Q, C); output (B,). Gradients
    flow to ``base`` and ``s`` only; the L1's subgradient at 0 is 0, as for ``torch.abs``.
    Forward: ``r = (1 − s)·base − f_src + s·neutral`` (two passes; one for a zero neutral),
    its L1 norm, its sign in place, and ``∂E/∂s = Σ_c sign·(neutral − base)`` (two passes,
    one for a zero neutral; only with far points); backward: one pass. A zero ``neutral``
    given as ``None`` gives the same numbers as the zero vector, bit for bit (``s·0`` adds
    only zeros and ``sign·0`` sums to zero).

    The forward runs over blocks of batch elements of about :attr:`BLOCK` values, so that each
    block's residual is still in cache for its norm, sign and dot product; every output
    element is reduced exactly as in one pass over the whole batch (equal bit for bit,
    measured 1.9× faster at C = 290, ``docs/profile-optimize.md``).
    """

    #: Values per block of the forward (256 Ki float32 = 1 MiB).
    BLOCK = 1 << 18

    @staticmethod
    def forward(  # type: ignore[override]
        ctx: torch.autograd.function.FunctionCtx,
        base: torch.Tensor,
        s: torch.Tensor | None,
        neutral: torch.Tensor | None,
        f_src: torch.Tensor,
    ) -> torch.Tensor:
        energy, saved, scale = _blend_l1(base, s, neutral, f_src)
        ctx.save_for_backward(*saved)
        ctx.scale = scale  # type: ignore[attr-defined]
        return energy

    @staticmethod
    def backward(  # type: ignore[override]
        ctx: torch.autograd.function.FunctionCtx, grad: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor | None, None, None]:
        saved = ctx.saved_tensors  # type: ignore[attr-defined]
        g = grad[:, None, None]
        if len(saved) == 1:
            return saved[0] * (g * ctx.scale), None, None, None  # type: ignore[attr-defined]
        sign, keep, ds = saved
        return sign * (keep * g), (ds * grad[:, None])[..., None], None, None


def _blend_l1(
    base: torch.Tensor, s: torch.Tensor | None, neutral: torch.Tensor | None, f_src: torch.Tensor
) -> tuple[torch.Tensor, tuple[torch.Tensor, ...], float]:
    """The forward of :class:`_BlendL1` (its docstring): the energy (B,), what the backward
    needs (``(sign,)``, or ``(sign, keep/(Q·C), ∂E/∂s)`` with far points) and ``1/(Q·C)``."""
    B, Q, C = base.shape
    step = max(1, _BlendL1.BLOCK // max(Q * C, 1))
    sign = torch.empty_like(base)
    norm = base.new_empty(B)
    dot = None if s is None else base.new_empty(B, Q)
    neg_src = -f_src
    keep = None if s is None else 1.0 - s
    for i in range(0, B, step):
        j = min(i + step, B)
        r = sign[i:j]
        if keep is None:
            torch.sub(base[i:j], f_src, out=r)
        else:
            torch.addcmul(neg_src, keep[i:j], base[i:j], out=r)
            if neutral is not None:
                r.addcmul_(s[i:j], neutral)
        torch.linalg.vector_norm(r, ord=1, dim=(1, 2), out=norm[i:j])
        r.sign_()
        if dot is not None:
            torch.linalg.vecdot(r, base[i:j], out=dot[i:j])
    energy = norm / (Q * C)
    if keep is None or dot is None:
        return energy, (sign,), 1.0 / (Q * C)
    toward = 0.0 if neutral is None else sign @ neutral
    ds = (toward - dot) / (Q * C)
    return energy, (sign, keep / (Q * C), ds), 1.0 / (Q * C)


def sampled_row_dots(index: torch.Tensor, rows: torch.Tensor, table: torch.Tensor) -> torch.Tensor:
    """``out[m, j] = table[index[m, j]] · rows[m]``: (M, k) int64 ``index`` (no repeats within
    a row), (M, C) ``rows``, (N, C) ``table`` → (M, k).

    The matrix product ``rows @ tableᵀ`` sampled at the pattern of ``index``
    (``torch.sparse.sampled_addmm`` on that CSR pattern): the (M, k, C) rows are never
    gathered. Each row's products are computed on their own, so a row's result does not depend
    on the other rows or on the thread count (tested).
    """
    M, k = index.shape
    columns, order = index.sort(dim=1)
    crow = torch.arange(0, M * k + 1, k, dtype=torch.int64, device=index.device)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "sparse CSR tensor support is in beta state"
        pattern = torch.sparse_csr_tensor(crow, columns.reshape(-1), rows.new_zeros(M * k), size=(M, table.shape[0]))
        values = torch.sparse.sampled_addmm(pattern, rows.contiguous(), table.t(), beta=0.0).values().view(M, k)
    return torch.empty_like(values).scatter_(1, order, values)


def _sampled_row_dots_naive(index: torch.Tensor, rows: torch.Tensor, table: torch.Tensor) -> torch.Tensor:
    """:func:`sampled_row_dots` by gathering the (M, k, C) rows (the reference)."""
    return (table[index] * rows.unsqueeze(1)).sum(-1)


class _SampledBlendL1(torch.autograd.Function):
    """:class:`_BlendL1` of the IDW sum ``f_IDW[m] = Σ_j w[m, j]·table[index[m, j]]``, fused.

    Inputs: ``w`` (B·Q, k) the IDW weights, ``s`` (B, Q, 1) or ``None``, ``index`` (B·Q, k),
    ``table`` (N, C), ``neutral`` (C,) or ``None``, ``f_src`` (Q, C); output (B,), the same as
    ``_BlendL1(embedding_bag(index, table, w), s, neutral, f_src)``. Gradients flow to ``w``
    and ``s``. With ``g_b`` the output's gradient and ``ρ[m] = g_b·(1 − s[m])/(Q·C)`` (``1 −
    s`` = 1 without far points), ``∂E/∂w[m, j] = ρ[m]·(table[index[m, j]] · sign[m])``
    (:func:`sampled_row_dots`): the (B, Q, C) gradient of the IDW sum is never formed.
    """

    @staticmethod
    def forward(  # type: ignore[override]
        ctx: torch.autograd.function.FunctionCtx,
        w: torch.Tensor,
        s: torch.Tensor | None,
        index: torch.Tensor,
        table: torch.Tensor,
        neutral: torch.Tensor | None,
        f_src: torch.Tensor,
    ) -> torch.Tensor:
        Q, C = f_src.shape
        base = torch.nn.functional.embedding_bag(index, table, per_sample_weights=w, mode="sum")
        energy, saved, scale = _blend_l1(base.view(-1, Q, C), s, neutral, f_src)
        ctx.save_for_backward(index, table, *saved)
        ctx.scale = scale  # type: ignore[attr-defined]
        return energy

    @staticmethod
    def backward(  # type: ignore[override]
        ctx: torch.autograd.function.FunctionCtx, grad: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor | None, None, None, None, None]:
        index, table, sign, *far = ctx.saved_tensors  # type: ignore[attr-defined]
        B, Q, C = sign.shape
        dots = sampled_row_dots(index, sign.view(B * Q, C), table).view(B, Q, -1)
        if not far:
            grad_w = dots * (grad * ctx.scale)[:, None, None]  # type: ignore[attr-defined]
            return grad_w.view(B * Q, -1), None, None, None, None, None
        keep, ds = far
        grad_w = dots * (keep * grad[:, None, None])
        return grad_w.view(B * Q, -1), (ds * grad[:, None])[..., None], None, None, None, None


def field_function(
    target_field: Callable[[torch.Tensor], torch.Tensor], candidates: int | None = None
) -> Callable[[torch.Tensor], torch.Tensor]:
    """A :class:`FeatureField` (exactly that type, not a subclass) as a :class:`FastFieldQuery`
    with ``candidates`` (K', ``None`` = no neighbour reuse); any other callable ``(…, 3) → (…,
    C)`` as it is."""
    if type(target_field) is FeatureField:
        return FastFieldQuery(target_field, candidates)
    return target_field

