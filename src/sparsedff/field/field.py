"""The continuous feature field over a point cloud: k-nearest-neighbour inverse-distance weighting.

Paper §3.1 propagates point features into space as ``f(q) = Σ_i w_i f_i`` with
``w_i ∝ 1/‖q − x_i‖²`` over *all* N points. :class:`FeatureField` restricts the sum to the k
nearest points (the far points' weights are negligible: a point 10× farther weighs 100× less)
and softens the singularity::

    w_i = (1 / (‖q − x_i‖² + ε)) / Σ_{j ∈ kNN(q)} 1 / (‖q − x_j‖² + ε),    i ∈ kNN(q)

The neighbour *indices* come from a kd-tree built once (no gradient flows through the choice of
neighbours: it is piecewise constant in q); the weights and the blend are computed in torch, so
the feature is differentiable in q (almost everywhere: at a change of the neighbour set the
field is continuous only up to the weight of the k-th neighbour).

**Far queries.** Beyond ``cutoff_m`` from every point the k nearest points are all far, the
weights tend to uniform and the field flattens to the mean of the k nearest features, whose
gradient vanishes. With ``d`` the distance to the nearest point, ``c = cutoff_m`` and
``t = (d − c) / c``, the field returns ::

    f(q) = (1 − s) · f_IDW(q) + s · f_neutral,    s = 0 for d ≤ c,  s = t² / (1 + t²) for d > c

``s`` is continuously differentiable in d (s = s' = 0 at d = c), reaches 1/2 at d = 2c and tends
to 1 with a derivative that decays only like 1/t³, so the gradient of an energy
``|f_target − f(q)|`` keeps pointing back toward the cloud whenever the cloud's features match
better than the neutral feature. ``neutral="zero"`` (default) is the zero vector: for unit-norm
refined features it is at L2 distance 1 from every feature, worse than any feature within
cosine similarity 0.5, so it pulls toward matching regions and never attracts to empty space
as the mean feature would (the mean is, by construction, close to every feature). ``"mean"`` is
available for features whose mean is meaningful. The returned ``far`` flag is ``d > c``.
:func:`far_weight` (``s``) and :func:`blend_far` are the formula's one implementation, which
the optimiser's :class:`~sparsedff.field.fast_query.FastFieldQuery` shares.
:meth:`FeatureField.nearest_distance` exposes the differentiable ``d`` for an explicit
distance energy.

**Threads.** pykdtree parallelises every query with OpenMP over all cores, in its own OpenMP
runtime (the wheel bundles a ``libgomp`` separate from torch's, so ``torch.set_num_threads``
does not reach it). On the shared 2-core machine that loses when the other core is busy: 8000
queries took 1.5× as long on 2 threads as on 1 and a batch of 200 queries 34× as long (the
second thread's timeslice is waited for at every query's closing barrier; ``docs/
profile-optimize.md``). :func:`~sparsedff.field.threads.kdtree_threads` sets pykdtree's thread count for a block.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import numpy.typing as npt
import torch
from pykdtree.kdtree import KDTree

from sparsedff.field.knn import knn

#: Query × point entries per block of :func:`dense_reference_query` (bounds its temporaries).
_DENSE_ELEMENTS = 1 << 21


def far_weight(d2min: torch.Tensor, cutoff_m: float | None) -> torch.Tensor | None:
    """``s`` of the far blend (module docstring) from the squared distance to the nearest point.

    The one implementation of the formula, for :meth:`FeatureField.query` and
    :class:`~sparsedff.field.fast_query.FastFieldQuery`: with ``c = cutoff_m`` and ``t = (d −
    c) / c``, ``s = t² / (1 + t²)`` where ``d > c`` and 0 elsewhere (``d`` clamped to ``c``
    first, so the gradient is 0 there too).

    Args:
        d2min: (M,) squared distances ``d²``, metres², differentiable.
        cutoff_m: ``c``; ``None`` = no blend.

    Returns:
        (M,) ``s`` in ``d2min``'s dtype, or ``None`` when no blend applies (``cutoff_m`` is
        ``None`` or no query is farther than ``c``: then ``s = 0`` and ``∂s/∂q = 0`` everywhere).
    """
    if cutoff_m is None:
        return None
    c = cutoff_m
    if not bool((d2min > c * c).any()):
        return None
    t = (torch.sqrt(torch.clamp(d2min, min=c * c)) - c) / c
    return t * t / (1.0 + t * t)


def blend_far(features: torch.Tensor, s: torch.Tensor, neutral: torch.Tensor) -> torch.Tensor:
    """``f = (1 − s)·f_IDW + s·f_neutral``, computed as ``f_IDW + s·(f_neutral − f_IDW)``.

    Args:
        features: (M, C) ``f_IDW``.
        s: (M,) from :func:`far_weight`.
        neutral: (C,) the neutral feature in ``features``' dtype.

    Returns:
        (M, C).
    """
    return features + s[:, None] * (neutral - features)


def _tensor(a: npt.ArrayLike | torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    if isinstance(a, torch.Tensor):
        return a.to(dtype)
    return torch.from_numpy(np.ascontiguousarray(a)).to(dtype)


class FeatureField:
    """A kNN inverse-squared-distance feature field over a point cloud.

    Args:
        points: (N, 3) world points, metres (N ≥ 1).
        features: (N, C) per-point features, kept in float64 when given so and float32
            otherwise; queries compute in their own dtype.
        k: neighbours per query (clamped to N).
        eps: ε, metres², added to every squared distance (1e-6 = 1 mm softening): bounds the
            weights, makes the field smooth at data points (there f(x_i) is f_i only up to the
            neighbours' relative weights ε / (‖x_i − x_j‖² + ε)).
        cutoff_m: distance beyond which queries are "far" and blend toward ``neutral`` (see the
            module docstring); ``None`` = never blend (pure kNN IDW everywhere).
        neutral: the far-field feature, ``"zero"`` or ``"mean"`` (the mean of ``features``).
        device: where the points and features live and queries are answered
            (:mod:`sparsedff.device`). Queries are moved to it; results are on it.
        search: how the neighbours are found: ``"tree"`` a kd-tree (pykdtree, on the CPU),
            ``"brute"`` :func:`sparsedff.field.knn.knn` on the device; ``None`` = the tree on
            the CPU and brute force elsewhere. Both give the same neighbours up to ties.
    """

    def __init__(
        self,
        points: npt.ArrayLike,
        features: npt.ArrayLike | torch.Tensor,
        k: int = 8,
        eps: float = 1e-6,
        cutoff_m: float | None = 0.05,
        neutral: Literal["zero", "mean"] = "zero",
        device: str | torch.device = "cpu",
        search: Literal["tree", "brute"] | None = None,
    ) -> None:
        x = np.ascontiguousarray(points, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != 3 or x.shape[0] < 1:
            raise ValueError(f"points must be (N, 3) with N ≥ 1, got {x.shape}")
        f = features.detach() if isinstance(features, torch.Tensor) else torch.from_numpy(
            np.ascontiguousarray(features)
        )
        f = f.contiguous() if f.dtype == torch.float64 else f.to(torch.float32).contiguous()
        if f.ndim != 2 or f.shape[0] != x.shape[0]:
            raise ValueError(f"features must be (N, C) with N = {x.shape[0]}, got {tuple(f.shape)}")
        if k < 1:
            raise ValueError(f"k must be at least 1, got {k}")
        if eps < 0:
            raise ValueError(f"eps must be non-negative, got {eps}")
        if cutoff_m is not None and cutoff_m <= 0:
            raise ValueError(f"cutoff_m must be positive or None, got {cutoff_m}")
        if neutral not in ("zero", "mean"):
            raise ValueError(f"neutral must be 'zero' or 'mean', got {neutral!r}")
        self.device = torch.device(device)
        on_cpu = self.device.type == "cpu"  # .to() below returns the same tensors there
        if search not in (None, "tree", "brute"):
            raise ValueError(f"search must be 'tree', 'brute' or None, got {search!r}")
        if search == "tree" and not on_cpu:
            raise ValueError(f"the kd-tree search runs on the CPU, not on {self.device}")
        self.points = torch.from_numpy(x).to(self.device)
        self.features = f.to(self.device)
        self.k = min(k, x.shape[0])
        self.eps = float(eps)
        self.cutoff_m = None if cutoff_m is None else float(cutoff_m)
        self.neutral = (torch.zeros(f.shape[1]) if neutral == "zero" else f.mean(0)).to(self.device)
        self._tree = KDTree(x) if (search or ("tree" if on_cpu else "brute")) == "tree" else None

    @property
    def search(self) -> str:
        """``"tree"`` or ``"brute"``: how the neighbours are found (the constructor's ``search``)."""
        return "tree" if self._tree is not None else "brute"

    @property
    def dim(self) -> int:
        """C, the feature dimension."""
        return int(self.features.shape[1])

    def __len__(self) -> int:
        return int(self.points.shape[0])

    def neighbors(self, q: torch.Tensor | npt.ArrayLike) -> npt.NDArray[np.int64]:
        """(…, k) int64 indices of the k nearest points of (…, 3) queries, nearest first."""
        if self._tree is None:
            qt = q if isinstance(q, torch.Tensor) else torch.as_tensor(np.asarray(q, dtype=np.float64))
            return self.neighbor_index(qt).cpu().numpy()
        qn = np.ascontiguousarray(
            q.detach().cpu().numpy() if isinstance(q, torch.Tensor) else q, dtype=np.float64
        )
        if qn.shape[-1] != 3:
            raise ValueError(f"queries must be (..., 3), got {qn.shape}")
        flat = qn.reshape(-1, 3)
        if flat.shape[0] == 0:
            return np.zeros((*qn.shape[:-1], self.k), dtype=np.int64)
        _, idx = self._tree.query(flat, k=self.k)
        return idx.reshape(*qn.shape[:-1], self.k).astype(np.int64)

    def neighbor_index(self, q: torch.Tensor) -> torch.Tensor:
        """:meth:`neighbors` as a tensor on the field's device: (…, k) int64 of (…, 3) queries."""
        if self._tree is not None:
            return torch.from_numpy(self.neighbors(q))
        if q.shape[-1] != 3:
            raise ValueError(f"queries must be (..., 3), got {tuple(q.shape)}")
        _, idx = knn(self.points, q.reshape(-1, 3), self.k)
        return idx.reshape(*q.shape[:-1], self.k)

    def _weights(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(neighbour indices (M, k), weights (M, k), squared distances (M, k)) of (M, 3) q."""
        idx = self.neighbor_index(q).reshape(-1, self.k)
        nb = self.points.index_select(0, idx.reshape(-1)).view(*idx.shape, 3).to(q.dtype)
        d2 = (q[:, None, :] - nb).square().sum(-1)
        inv = 1.0 / (d2 + self.eps)
        return idx, inv / inv.sum(-1, keepdim=True), d2

    def query(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The field at query points.

        Args:
            q: (…, 3) float32/float64 world points, metres (any leading batch dims, e.g. (B, Q, 3)).

        Returns:
            ``(features, far)``: (…, C) features in ``q``'s dtype, differentiable in ``q``, and
            (…,) bool, True where the nearest point is farther than ``cutoff_m``.
        """
        if q.shape[-1] != 3:
            raise ValueError(f"queries must be (..., 3), got {tuple(q.shape)}")
        lead = q.shape[:-1]
        flat = q.reshape(-1, 3).to(self.device)
        if not flat.is_floating_point():
            raise TypeError(f"queries must be floating point, got {q.dtype}")
        idx, w, d2 = self._weights(flat)
        gathered = self.features.index_select(0, idx.reshape(-1)).view(*idx.shape, self.dim)
        out = torch.bmm(w[:, None, :], gathered.to(flat.dtype))[:, 0]
        if self.cutoff_m is None:
            far = torch.zeros(flat.shape[0], dtype=torch.bool, device=flat.device)
        else:
            d2min = d2.min(-1).values
            far = (d2min > self.cutoff_m * self.cutoff_m).detach()
            s = far_weight(d2min, self.cutoff_m)
            if s is not None:
                out = blend_far(out, s, self.neutral.to(flat.dtype))
        return out.reshape(*lead, self.dim), far.reshape(lead)

    def __call__(self, q: torch.Tensor) -> torch.Tensor:
        """(…, 3) → (…, C): :meth:`query` without the far flag."""
        return self.query(q)[0]

    def nearest_distance(self, q: torch.Tensor) -> torch.Tensor:
        """(…,) distance from (…, 3) queries to the nearest cloud point, metres, differentiable
        in ``q`` (the nearest point's index comes from the tree; the gradient is zero exactly at
        a data point)."""
        flat = q.reshape(-1, 3).to(self.device)
        idx = self.neighbor_index(flat)[:, 0]
        nb = self.points.index_select(0, idx).to(flat.dtype)
        d2 = (flat - nb).square().sum(-1)
        return torch.sqrt(torch.clamp(d2, min=1e-24)).reshape(q.shape[:-1])


def dense_reference_query(
    points: npt.ArrayLike | torch.Tensor,
    features: npt.ArrayLike | torch.Tensor,
    q: torch.Tensor,
    eps: float = 1e-6,
) -> torch.Tensor:
    """The paper-configuration field: IDW over ALL N points, ``w_i ∝ 1 / (‖q − x_i‖² + ε)``.

    For tests and the performance comparison; O(Q · N) time (queries in blocks of about
    ``_DENSE_ELEMENTS / N`` bound the memory), differentiable in ``q``, no far-field blend.

    Args:
        points: (N, 3) world points, metres.
        features: (N, C) features.
        q: (…, 3) float32/float64 queries.
        eps: ε, metres² (0 reproduces the paper's formula exactly, singular at data points).

    Returns:
        (…, C) features in ``q``'s dtype.
    """
    x, f = _tensor(points, q.dtype), _tensor(features, q.dtype)
    if x.ndim != 2 or x.shape[1] != 3 or f.ndim != 2 or f.shape[0] != x.shape[0]:
        raise ValueError(f"points (N, 3) and features (N, C) expected, got {x.shape}, {f.shape}")
    flat = q.reshape(-1, 3)
    rows = max(1, _DENSE_ELEMENTS // max(x.shape[0], 1))
    blocks = []
    for s in range(0, flat.shape[0], rows):
        qb = flat[s : s + rows]
        d2 = (qb[:, None, :] - x[None, :, :]).square().sum(-1)
        inv = 1.0 / (d2 + eps)
        blocks.append((inv / inv.sum(-1, keepdim=True)) @ f)
    out = torch.cat(blocks) if blocks else flat.new_zeros((0, f.shape[1]))
    return out.reshape(*q.shape[:-1], f.shape[1])
