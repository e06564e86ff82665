"""The batched end-effector optimisation (paper §3.3, eq. 6).

For B restarts at once, Adam minimises over the hand parameters β::

    E(β) = E_feat + λpen·E_pen + λspen·E_spen + λpose·E_pose        (λ = 0.1, 0.01, 0.01)

with ``E_feat`` the mean L1 difference between the demonstration's query-point features
``f_src`` (Q, C) and the target field at the current hand's query points (terms in
:mod:`sparsedff.hand.energy`).

**Parameters** (per restart): the root (wrist) translation ``t`` (3,) in world metres, the
continuous 6D rotation representation (Zhou et al., CVPR 2019) ``r`` (6,) — the first two
*columns* of ``R_world_root`` stacked, mapped back to a rotation by Gram–Schmidt
(:func:`~sparsedff.transforms.rotation_6d_to_matrix`) — and the F *free* joints (18 for the
Shadow Hand), expanded to the J joints by the tendon couplings (``J0 = 1.1418·J1``,
:meth:`HandModel.expand`), so every optimised pose satisfies the couplings exactly, as MuJoCo
will execute it. Joint limits are the energy ``E_pose`` during the optimisation; at the end the
free joints are clamped to the limits they imply (their own range intersected with the range
that keeps each coupled joint inside its own), so the output satisfies both the limits and the
couplings; every clamped joint is reported.

**Restarts** are independent: the loss is the sum of the restarts' energies and Adam works per
element. After the last step all restarts are clamped and evaluated once more, exactly (all
object points); the lowest total among the restarts that ran to the end wins.

**Speed** (the energy each restart minimises is unchanged by all of these; measurements in
``docs/performance.md`` and ``docs/profile-optimize.md``):

* penetration uses at most ``max_penetration_points`` object points during the iterations (a
  deterministic random subset, seed ``config.seed``); their summed depth is scaled by
  ``N / N_sub`` so that it estimates the full sum; the final evaluation uses every point;
* a :class:`~sparsedff.field.field.FeatureField` target is evaluated by :class:`FastFieldQuery`
  (the field's formula and neighbours; weighted sums by ``embedding_bag``, the far blend and
  the L1 fused into one autograd node; optionally, ``knn_candidates``, exact nearest
  neighbours reused between iterations while provably unchanged; equal to ``field.query`` and
  ``e_feature`` up to float rounding, tested). Any other callable ``(…, 3) → (…, C)`` is
  called as it is, with :func:`~sparsedff.hand.energy.e_feature`;
* float32, and the process's torch thread count (``config.threads``) for torch and for
  pykdtree's own OpenMP runtime (:func:`~sparsedff.field.field.kdtree_threads`); a small Adam of
  our own (:class:`_Adam`, the same update as ``torch.optim.Adam``);
* successive halving (``prune_at``, default :data:`HALVING`): at 10, 20, 30 and 50 % of the
  iterations the worse half of the running restarts (by total energy) stops. This changes which
  restart can win, not how any restart moves: the restarts are independent, so a restart that
  runs to the end ends exactly where it would without halving (tested). ``prune_at=()`` runs
  every restart to the end.

Run ``python -m sparsedff.hand.optimize`` for the timing of a synthetic workload
(:func:`benchmark`); its profile, and why the result must stay bit-identical (the optimisation
is chaotic), are in ``docs/profile-optimize.md``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated

import numpy as np
import numpy.typing as npt
import torch
from pydantic import BaseModel, ConfigDict, Field
from pykdtree.kdtree import KDTree

from sparsedff.field.field import FeatureField, kdtree_threads
from sparsedff.field.threads import torch_threads
from sparsedff.hand.energy import (
    EnergyTerms,
    EnergyWeights,
    e_feature,
    e_joint_limits,
    e_joint_prior,
    e_penetration,
    e_self_penetration,
    e_surface_distance,
)
from sparsedff.hand.init import InitialPoses, restarts_around_cloud
from sparsedff.hand.geometry import LinkPoints
from sparsedff.hand.model import HandModel, shadow_hand
from sparsedff.hand.pose import HandPose
from sparsedff.hand.surface import SurfaceSamplingConfig, sample_query_points
from sparsedff.transforms import matrix_to_rotation_6d, rotation_6d_to_matrix

FloatArray = npt.NDArray[np.float64]

#: ``progress(done, total)`` after each iteration.
Progress = Callable[[int, int], None]

#: The default successive-halving schedule (``OptimizeConfig.prune_at``), chosen by measurement
#: (``scripts/halving_study.py``, docs/performance.md).
HALVING: tuple[float, ...] = (0.1, 0.2, 0.3, 0.5)


class OptimizeConfig(BaseModel):
    """Settings of :func:`optimize_grasp`; defaults follow the paper where it gives a value."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    restarts: int = Field(
        16, ge=1, description="B, restarts optimised in one batch (the reference code used 10)."
    )
    iterations: int = Field(300, ge=0, description="Adam iterations (paper §4: 300).")
    lr_translation: float = Field(
        2e-3, gt=0, description="Adam learning rate of the root translation, metres per step (measured)."
    )
    lr_rotation: float = Field(
        1e-2, gt=0, description="Adam learning rate of the 6D rotation (the reference code's 1e-2)."
    )
    lr_joints: float = Field(
        1e-2, gt=0, description="Adam learning rate of the free joints, rad per step (reference code: 1e-2)."
    )
    lr_final_factor: float = Field(
        0.1, gt=0, le=1, description="Cosine decay of every learning rate to this fraction at the last step."
    )
    weights: EnergyWeights = Field(
        default_factory=EnergyWeights, description="λ of the energy terms (paper: 0.1, 0.01, 0.01)."
    )
    surface: SurfaceSamplingConfig = Field(
        default_factory=SurfaceSamplingConfig,
        description="Query points (Q = 500, fingers denser) for :func:`query_points`.",
    )
    max_penetration_points: int = Field(
        2048, ge=1, description="Object points used by E_pen during the iterations (rescaled subset)."
    )
    knn_candidates: int | None = Field(
        None,
        ge=1,
        description="K' neighbours kept per query point for exact kNN reuse between steps (None = "
        "search every step; reuse measured no reliable gain, see docs/hand.md).",
    )
    seed: int = Field(0, description="Seed of the penetration subset.")
    threads: int | None = Field(
        None,
        ge=1,
        description="torch intra-op and pykdtree threads (None = :func:`default_threads`: the process's "
        "torch thread count, at most 2; on the 2-core machine 2 are 1.6× faster than 1 when the other "
        "core is idle and several times slower when it is busy, docs/performance.md).",
    )
    prune_at: tuple[Annotated[float, Field(gt=0, lt=1)], ...] = Field(
        HALVING,
        description="Fractions of the iterations at which the worse half of the running restarts "
        "stops (successive halving: 16 → 8 → 4 → 2 → 1, 23 % of the restart-iterations; () = all "
        "restarts run every iteration). Measured on the paper suite's 150 trials: the same 78.0 % "
        "success as without (docs/performance.md).",
    )
    clamp: bool = Field(True, description="Clamp the joints to their limits at the end (reported).")
    trajectory_every: int = Field(
        10, ge=0, description="Record the restarts' poses every this many iterations (0 = never)."
    )
    record_terms: bool = Field(
        False, description="Record every energy term of every restart at every iteration "
        "(OptimizeResult.term_history; for pictures of the optimisation)."
    )


def default_threads() -> int:
    """The optimiser's thread count when ``OptimizeConfig.threads`` is ``None``: the process's
    torch intra-op thread count (one per core unless set, e.g. 1 in the benchmark's workers),
    at most 2 (the loop's tensors are small: more threads only add synchronisation)."""
    return max(1, min(2, torch.get_num_threads()))


# ---------------------------------------------------------------------- field evaluation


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
            all queries for the k nearest).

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
        self.candidates = None if candidates is None else min(max(candidates, self.k + 1), n)
        self._points64 = np.ascontiguousarray(target.points.numpy())
        self._points32 = target.points.to(torch.float32)
        self._tree = KDTree(self._points64) if self.candidates is not None else None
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
            return torch.from_numpy(self.field.neighbors(q))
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
        blend ``s`` (M,), so that ``f = (1 − s)·f_IDW + s·neutral`` (``s`` is ``None`` when no
        query is far); third, the squared distance to the nearest point (M,). Differentiable
        in ``q``."""
        f = self.field
        idx = self.neighbors(q)
        points = self._points32 if q.dtype == torch.float32 else f.points.to(q.dtype)
        nb = points.index_select(0, idx.reshape(-1)).view(*idx.shape, 3)
        d2 = (q[:, None, :] - nb).square().sum(-1)
        inv = 1.0 / (d2 + f.eps)
        w = inv / inv.sum(-1, keepdim=True)
        base = torch.nn.functional.embedding_bag(idx, self._table(q.dtype), per_sample_weights=w, mode="sum")
        d2min = d2.min(-1).values
        if f.cutoff_m is None:
            return base, None, d2min
        c = f.cutoff_m
        if not bool((d2min > c * c).any()):  # s = 0 and ∂s/∂q = 0 everywhere
            return base, None, d2min
        t = (torch.sqrt(torch.clamp(d2min, min=c * c)) - c) / c
        return base, t * t / (1.0 + t * t), d2min

    def __call__(self, q: torch.Tensor) -> torch.Tensor:
        """(…, 3) world points → (…, C) features in ``q``'s dtype."""
        base, s, _ = self.blend_parts(q.reshape(-1, 3))
        if s is not None:
            base = base + s[:, None] * (self.field.neutral.to(q.dtype) - base)
        return base.reshape(*q.shape[:-1], self.field.dim)

    def feature_energy(self, f_src: torch.Tensor, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``e_feature(f_src, self(q))`` (mean L1 over points and channels) for (B, Q, 3)
        queries and (Q, C) ``f_src`` → (B,), with the blend and the L1 fused into one autograd
        node (:class:`_BlendL1`): a few passes over the (B, Q, C) features instead of a dozen
        (two fewer with the default zero neutral feature, which the node skips). Second, the
        (B, Q) distance of each query to the nearest field point (differentiable), which the
        same neighbour search gives."""
        B, Q = q.shape[:2]
        base, s, d2min = self.blend_parts(q.reshape(-1, 3))
        nearest = torch.sqrt(torch.clamp(d2min, min=1e-24)).view(B, Q)
        if self._zero_neutral:
            neutral = None
        else:
            neutral = self._neutral.get(q.dtype)
            if neutral is None:
                neutral = self._neutral.setdefault(q.dtype, self.field.neutral.to(q.dtype))
        energy = _BlendL1.apply(
            base.view(B, Q, self.field.dim),
            None if s is None else s.view(B, Q, 1),
            neutral,
            f_src.to(q.dtype),
        )
        return energy, nearest


class _BlendL1(torch.autograd.Function):
    """``mean_{q,c} |(1 − s)·f_IDW + s·neutral − f_src|`` per batch element, fused.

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
            ctx.save_for_backward(sign)
        else:
            toward = 0.0 if neutral is None else sign @ neutral
            ds = (toward - dot) / (Q * C)
            ctx.save_for_backward(sign, keep / (Q * C), ds)
        ctx.scale = 1.0 / (Q * C)  # type: ignore[attr-defined]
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


def _field_function(
    target_field: Callable[[torch.Tensor], torch.Tensor], candidates: int | None
) -> Callable[[torch.Tensor], torch.Tensor]:
    """A :class:`FeatureField` as a :class:`FastFieldQuery`; any other callable as it is."""
    if type(target_field) is FeatureField:
        return FastFieldQuery(target_field, candidates)
    return target_field


# ---------------------------------------------------------------------- helpers


def query_points(hand: HandModel, config: OptimizeConfig | None = None) -> LinkPoints:
    """The Q query points of ``config.surface`` (:func:`~sparsedff.hand.surface.sample_query_points`)."""
    return sample_query_points(hand, (config or OptimizeConfig()).surface)


def pose_tensors(
    hand: HandModel, pose: HandPose, dtype: torch.dtype = torch.float64
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A pose as batch-of-one tensors: root position (1, 3), ``R_world_root`` (1, 3, 3), q (1, J)."""
    p, R, q = pose.to_arrays(hand)
    return (
        torch.as_tensor(p, dtype=dtype)[None],
        torch.as_tensor(R, dtype=dtype)[None],
        torch.as_tensor(q, dtype=dtype)[None],
    )


def source_features(
    hand: HandModel,
    source_field: Callable[[torch.Tensor], torch.Tensor],
    demo_pose: HandPose,
    query: LinkPoints,
) -> torch.Tensor:
    """``f(Q|β̂, X̂)``: the source field at the demo hand's query points, (Q, C) float32."""
    p, R, q = pose_tensors(hand, demo_pose, torch.float32)
    with torch.no_grad():
        points = query.points_world(hand.forward(p, R, q))
        return _field_function(source_field, None)(points)[0].to(torch.float32)


def source_distances(
    hand: HandModel,
    source_field: FeatureField,
    demo_pose: HandPose,
    query: LinkPoints,
) -> torch.Tensor:
    """(Q,) float32 distances of the demo hand's query points to the source cloud, metres (the
    ``d_src`` of the surface-distance term)."""
    p, R, q = pose_tensors(hand, demo_pose, torch.float32)
    with torch.no_grad():
        points = query.points_world(hand.forward(p, R, q))
        return source_field.nearest_distance(points)[0].to(torch.float32)


def free_joint_limits(hand: HandModel) -> tuple[FloatArray, FloatArray]:
    """Limits of the free joints (F,) that keep every joint, coupled ones included, in range.

    A free joint's range is intersected with ``(lo_a − offset_a) / coef_a … (hi_a −
    offset_a) / coef_a`` for every coupled joint ``a`` that follows it (read off
    :meth:`HandModel.expand`, which is linear).
    """
    F = len(hand.free_joint_names)
    zero = hand.expand(torch.zeros(1, F, dtype=torch.float64))
    offset = zero[0].numpy()
    E = (hand.expand(torch.eye(F, dtype=torch.float64)) - zero).numpy()  # (F, J): row i = ∂q/∂q_free_i
    lo = np.full(F, -np.inf)
    hi = np.full(F, np.inf)
    for j in range(hand.num_joints):
        nz = np.flatnonzero(np.abs(E[:, j]) > 1e-12)
        if nz.size != 1:
            continue
        i, coef = int(nz[0]), float(E[nz[0], j])
        a = (hand.joint_limits[j, 0] - offset[j]) / coef
        b = (hand.joint_limits[j, 1] - offset[j]) / coef
        lo[i] = max(lo[i], min(a, b))
        hi[i] = min(hi[i], max(a, b))
    return lo, hi


def subsample_points(points: npt.ArrayLike, limit: int, seed: int) -> FloatArray:
    """At most ``limit`` rows of (N, 3) ``points``: a deterministic random subset (sorted)."""
    x = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if x.shape[0] <= limit:
        return x
    keep = np.sort(np.random.default_rng(seed).choice(x.shape[0], size=limit, replace=False))
    return x[keep]


# ---------------------------------------------------------------------- result


@dataclass(frozen=True)
class Trajectory:
    """Poses of one restart during the optimisation (for visualisation).

    Attributes:
        iterations: (T,) iteration index of each sample (0 = the initial pose; the last is the
            final, unclamped pose).
        positions: (T, 3) root positions, world metres.
        rotations: (T, 3, 3) ``R_world_root``.
        q: (T, J) joint vectors (couplings applied).
        total: (T,) total energy at each sample (nan for the final one, see the result).
    """

    iterations: npt.NDArray[np.int64]
    positions: FloatArray
    rotations: FloatArray
    q: FloatArray
    total: FloatArray


@dataclass(frozen=True)
class OptimizeResult:
    """Outcome of :func:`optimize_grasp`.

    Attributes:
        pose: the best restart's clamped pose, with ``energy``, ``restarts``, ``iterations``
            and ``timing_s`` set (DESIGN §3.3).
        best_index: which restart it is.
        energy: the best's terms (``total``, ``feature``, ``penetration``,
            ``self_penetration``, ``joint_limits``), exact, at the returned pose.
        restart_energies: every term for every restart, each (B,), exact, after clamping.
        history: (iterations, B) total energy of each restart at each iteration (before
            its step; penetration estimated on the subset; nan once a restart stopped).
        clamped: joint → (value before, value after) for the best restart's clamped joints.
        clamp_max: (B,) largest joint change by the clamp per restart, rad (0 = none).
        labels: (B,) where each restart started (:class:`InitialPoses.labels`).
        final: every restart's clamped final pose (labels as ``labels``).
        iterations: iterations of the schedule.
        restart_iterations: (B,) iterations each restart ran (fewer when ``prune_at`` stopped it).
        timing_s: ``optimize`` (the loop), ``final`` (clamp + exact evaluation), ``total``.
        trajectory: the best restart's :class:`Trajectory`, or ``None``.
        term_history: with ``config.record_terms``, each unweighted term (``feature``,
            ``penetration``, ``self_penetration``, ``joint_limits``, ``surface_distance`` when
            on) as (iterations, B) before each step (nan once a restart stopped); else ``None``.
        threads: the thread count the loop ran with (``config.threads`` resolved).
    """

    pose: HandPose
    best_index: int
    energy: dict[str, float]
    restart_energies: dict[str, FloatArray]
    history: FloatArray
    clamped: dict[str, tuple[float, float]]
    clamp_max: FloatArray
    labels: tuple[str, ...]
    final: InitialPoses
    iterations: int
    restart_iterations: npt.NDArray[np.int64]
    timing_s: dict[str, float]
    trajectory: Trajectory | None = None
    term_history: dict[str, FloatArray] | None = None
    threads: int | None = None

    @property
    def restart_totals(self) -> FloatArray:
        """(B,) final total energy of every restart."""
        return self.restart_energies["total"]


# ---------------------------------------------------------------------- optimisation


class _Energy:
    """Evaluates the four terms for a batch of parameters (float32)."""

    def __init__(
        self,
        hand: HandModel,
        target_field: Callable[[torch.Tensor], torch.Tensor],
        f_src: torch.Tensor,
        query: LinkPoints,
        weights: EnergyWeights,
        candidates: int | None,
        d_src: torch.Tensor | None = None,
        q_prior: torch.Tensor | None = None,
    ) -> None:
        self.hand = hand
        self.q_prior = q_prior if weights.joint_prior > 0 else None
        self.field = _field_function(target_field, candidates)
        self.f_src = f_src
        self.query = query
        self.weights = weights
        self.d_src = d_src if weights.surface_distance > 0 else None
        if self.d_src is not None and not isinstance(self.field, FastFieldQuery) and not hasattr(self.field, "nearest_distance"):
            raise TypeError("the surface-distance term needs a field with nearest_distance(q)")

    def __call__(
        self, t: torch.Tensor, R: torch.Tensor, q: torch.Tensor, objects: torch.Tensor, scale: float
    ) -> EnergyTerms:
        hand = self.hand
        T = hand.forward(t, R, q)
        points = self.query.points_world(T)
        distance = None
        if isinstance(self.field, FastFieldQuery):
            feature, nearest = self.field.feature_energy(self.f_src, points)
        else:
            feature = e_feature(self.f_src, self.field(points))
            nearest = self.field.nearest_distance(points) if self.d_src is not None else None  # type: ignore[attr-defined]
        if self.d_src is not None:
            distance = e_surface_distance(self.d_src.to(points.dtype), nearest, self.weights.surface_distance_cap_m)
        pen = e_penetration(objects, hand.posed_primitives(T))
        spen = e_self_penetration(
            hand.keypoints_world(T),
            hand.keypoints.links,
            self.weights.self_penetration_delta_m,
            link_parents=hand.link_parents,
        )
        return EnergyTerms(
            feature=feature,
            penetration=pen * scale if scale != 1.0 else pen,
            self_penetration=spen,
            joint_limits=e_joint_limits(q, *hand.limits(q.dtype, q.device)),
            surface_distance=distance,
            joint_prior=None if self.q_prior is None else e_joint_prior(hand.reduce(q), self.q_prior.to(q.dtype)),
        )


class _Adam:
    """Adam over the running restarts' parameters, with rows that can be dropped.

    The update of ``torch.optim.Adam`` with its defaults (β = 0.9, 0.999, ε = 1e-8, no weight
    decay; tested equal), one learning rate per tensor. Written out because the moments must
    follow when restarts stop (``keep``), and because constructing a ``torch.optim`` optimiser
    imports ``torch._dynamo`` (≈ 1.3 s on the first call in a process).

    Args:
        params: leaf tensors (B, ...) that require grad.
        lrs: base learning rate of each.
    """

    BETAS = (0.9, 0.999)
    EPS = 1e-8

    def __init__(self, params: tuple[torch.Tensor, ...], lrs: tuple[float, ...]) -> None:
        self.params = params
        self.lrs = lrs
        self.m = tuple(torch.zeros_like(p) for p in params)
        self.v = tuple(torch.zeros_like(p) for p in params)
        self.steps = 0

    def zero_grad(self) -> None:
        for p in self.params:
            p.grad = None

    @torch.no_grad()
    def step(self, factor: float = 1.0) -> None:
        """One update with every learning rate multiplied by ``factor``."""
        b1, b2 = self.BETAS
        self.steps += 1
        c1 = 1.0 - b1**self.steps
        c2 = math.sqrt(1.0 - b2**self.steps)
        for p, m, v, lr in zip(self.params, self.m, self.v, self.lrs, strict=True):
            g = p.grad
            if g is None:
                continue
            m.mul_(b1).add_(g, alpha=1.0 - b1)
            v.mul_(b2).addcmul_(g, g, value=1.0 - b2)
            p.addcdiv_(m, (v.sqrt() / c2).add_(self.EPS), value=-lr * factor / c1)

    def keep(self, rows: torch.Tensor) -> None:
        """Keep only ``rows`` (int64 positions) of every parameter and moment."""
        self.params = tuple(
            p.detach().index_select(0, rows).clone().requires_grad_(True) for p in self.params
        )
        self.m = tuple(m.index_select(0, rows) for m in self.m)
        self.v = tuple(v.index_select(0, rows) for v in self.v)


def _lr_factor(step: int, total: int, final: float) -> float:
    """Cosine decay from 1 at step 0 to ``final`` at the last step."""
    if total <= 1:
        return 1.0
    return final + (1.0 - final) * 0.5 * (1.0 + math.cos(math.pi * step / (total - 1)))


def optimize_grasp(
    hand: HandModel,
    target_field: Callable[[torch.Tensor], torch.Tensor],
    f_src: torch.Tensor | npt.ArrayLike,
    query: LinkPoints,
    object_points: npt.ArrayLike,
    init: InitialPoses,
    config: OptimizeConfig | None = None,
    progress: Progress | None = None,
    d_src: torch.Tensor | npt.ArrayLike | None = None,
    q_prior: npt.ArrayLike | None = None,
) -> OptimizeResult:
    """Optimise B restarts of the hand on the target field in one batch and keep the best.

    Args:
        hand: the hand model.
        target_field: the target scene's field, ``(…, 3) → (…, C)`` (a
            :class:`~sparsedff.field.field.FeatureField` is evaluated by :class:`FastFieldQuery`).
        f_src: (Q, C) demo features at the query points (:func:`source_features`).
        query: the Q query points (the same ones that produced ``f_src``).
        object_points: (N, 3) target cloud, world metres, for the penetration term.
        init: B starting poses (:func:`sparsedff.hand.init.initial_poses`); B must equal
            ``config.restarts``.
        config: settings.
        progress: called as ``progress(done, total)`` after every iteration.
        d_src: (Q,) distances of the demo's query points to the source cloud
            (:func:`source_distances`): turns on the surface-distance term (weight
            ``config.weights.surface_distance``); ``None`` leaves it off.
        q_prior: (J,) the demonstration's joints: turns on the joint-prior term (weight
            ``config.weights.joint_prior``); ``None`` leaves it off.

    Returns:
        :class:`OptimizeResult`.
    """
    cfg = config or OptimizeConfig()
    B = len(init)
    if B != cfg.restarts:
        raise ValueError(f"init holds {B} poses but config.restarts is {cfg.restarts}")
    fs = torch.as_tensor(np.asarray(f_src) if not isinstance(f_src, torch.Tensor) else f_src)
    fs = fs.detach().to(torch.float32)
    if fs.ndim != 2 or fs.shape[0] != len(query):
        raise ValueError(f"f_src must be (Q={len(query)}, C), got {tuple(fs.shape)}")
    x_all = np.asarray(object_points, dtype=np.float64).reshape(-1, 3)
    x_sub = subsample_points(x_all, cfg.max_penetration_points, cfg.seed)
    scale = x_all.shape[0] / max(x_sub.shape[0], 1)
    objects = torch.as_tensor(x_sub, dtype=torch.float32)

    ds = None
    if d_src is not None:
        ds = torch.as_tensor(np.asarray(d_src) if not isinstance(d_src, torch.Tensor) else d_src).detach().to(torch.float32)
        if ds.shape != (len(query),):
            raise ValueError(f"d_src must be (Q={len(query)},), got {tuple(ds.shape)}")
    qp = None if q_prior is None else hand.reduce(torch.as_tensor(np.asarray(q_prior, dtype=np.float64))[None])[0].to(torch.float32)
    energy = _Energy(hand, target_field, fs, query, cfg.weights, cfg.knn_candidates, ds, qp)
    t_all = torch.as_tensor(init.positions, dtype=torch.float32).clone()
    r6_all = matrix_to_rotation_6d(torch.as_tensor(init.rotations, dtype=torch.float32)).clone()
    qf_all = hand.reduce(torch.as_tensor(init.q, dtype=torch.float32)).clone()
    active = np.arange(B)
    stopped = np.full(B, cfg.iterations, dtype=np.int64)
    prune_steps = {int(round(f * cfg.iterations)) for f in cfg.prune_at} - {0}
    history = np.full((cfg.iterations, B), np.nan)
    term_history: dict[str, FloatArray] | None = None
    if cfg.record_terms:
        names = ["feature", "penetration", "self_penetration", "joint_limits"]
        if ds is not None and cfg.weights.surface_distance > 0:
            names.append("surface_distance")
        if qp is not None and cfg.weights.joint_prior > 0:
            names.append("joint_prior")
        term_history = {n: np.full((cfg.iterations, B), np.nan) for n in names}
    snaps: list[_Snapshot] = []
    adam = _Adam(
        tuple(p.clone().requires_grad_(True) for p in (t_all, r6_all, qf_all)),
        (cfg.lr_translation, cfg.lr_rotation, cfg.lr_joints),
    )

    def store() -> None:
        index = torch.as_tensor(active)
        for full, p in zip((t_all, r6_all, qf_all), adam.params, strict=True):
            full.index_copy_(0, index, p.detach())

    start = time.perf_counter()
    threads = cfg.threads if cfg.threads is not None else default_threads()
    with torch_threads(threads), kdtree_threads(threads):
        last = np.zeros(B)
        for it in range(cfg.iterations):
            if it in prune_steps and active.size > 1:
                keep = np.sort(np.argsort(last, kind="stable")[: (active.size + 1) // 2])
                store()
                stopped[np.setdiff1d(active, active[keep])] = it
                adam.keep(torch.as_tensor(keep))
                active = active[keep]
            t, r6, qf = adam.params
            adam.zero_grad()
            R = rotation_6d_to_matrix(r6)
            q = hand.expand(qf)
            terms_it = energy(t, R, q, objects, scale)
            total = terms_it.total(cfg.weights)
            total.sum().backward()
            last = total.detach().numpy().astype(np.float64)
            history[it, active] = last
            if term_history is not None:
                for name in term_history:
                    value = getattr(terms_it, name)
                    if value is not None:
                        term_history[name][it, active] = value.detach().double().numpy()
            if cfg.trajectory_every and it % cfg.trajectory_every == 0:
                snaps.append(_Snapshot.take(it, B, active, t, R, q, last))
            adam.step(_lr_factor(it, cfg.iterations, cfg.lr_final_factor))
            if progress is not None:
                progress(it + 1, cfg.iterations)
        store()
        loop_s = time.perf_counter() - start

        with torch.no_grad():
            R_final = rotation_6d_to_matrix(r6_all.double())
            q_free = qf_all.double()
            q_raw = hand.expand(q_free)
            t_final = t_all.double()
            if cfg.trajectory_every:
                snaps.append(_Snapshot.take(cfg.iterations, B, active, t_final[active],
                                            R_final[active], q_raw[active], None))
            if cfg.clamp:
                lo, hi = free_joint_limits(hand)
                q_free = torch.clamp(q_free, torch.as_tensor(lo), torch.as_tensor(hi))
            q_final = hand.expand(q_free)
            if cfg.clamp:
                lower, upper = hand.limits(torch.float64)
                q_final = torch.minimum(torch.maximum(q_final, lower), upper)
            terms = _Energy(hand, target_field, fs.double(), query, cfg.weights, None, None if ds is None else ds.double(),
                            None if qp is None else qp.double())(
                t_final, R_final, q_final, torch.as_tensor(x_all), 1.0
            )
    totals = terms.total(cfg.weights).numpy()
    finished = np.flatnonzero(stopped == cfg.iterations)  # successive halving: the survivors compete
    best = int(finished[np.argmin(totals[finished])])
    restart_energies = {
        "total": totals,
        "feature": terms.feature.numpy(),
        "penetration": terms.penetration.numpy(),
        "self_penetration": terms.self_penetration.numpy(),
        "joint_limits": terms.joint_limits.numpy(),
    }
    if terms.surface_distance is not None:
        restart_energies["surface_distance"] = terms.surface_distance.numpy()
    if terms.joint_prior is not None:
        restart_energies["joint_prior"] = terms.joint_prior.numpy()
    best_energy = {k: float(v[best]) for k, v in restart_energies.items()}
    delta = (q_final - q_raw).numpy()
    clamped = {
        name: (float(q_raw[best, j]), float(q_final[best, j]))
        for j, name in enumerate(hand.joint_names)
        if delta[best, j] != 0.0
    }
    end = time.perf_counter()
    timing = {"optimize": loop_s, "final": end - start - loop_s, "total": end - start}
    pose = HandPose.from_arrays(
        hand,
        t_final[best].numpy(),
        R_final[best].numpy(),
        q_final[best].numpy(),
        energy=best_energy,
        restarts=[float(v) for v in totals],
        iterations=cfg.iterations,
        timing_s={"optimize": timing["total"]},
    )
    return OptimizeResult(
        pose=pose,
        best_index=best,
        energy=best_energy,
        restart_energies=restart_energies,
        history=history,
        clamped=clamped,
        clamp_max=np.abs(delta).max(1) if delta.size else np.zeros(B),
        labels=init.labels,
        final=InitialPoses(
            positions=t_final.numpy().copy(),
            rotations=R_final.numpy().copy(),
            q=q_final.numpy().copy(),
            labels=init.labels,
        ),
        iterations=cfg.iterations,
        restart_iterations=stopped,
        timing_s=timing,
        trajectory=_trajectory(snaps, best) if snaps else None,
        term_history=term_history,
        threads=threads,
    )


@dataclass(frozen=True)
class _Snapshot:
    """All B restarts' poses at one iteration (nan rows for restarts no longer optimised)."""

    iteration: int
    t: FloatArray
    R: FloatArray
    q: FloatArray
    total: FloatArray

    @classmethod
    def take(
        cls,
        it: int,
        B: int,
        active: npt.NDArray[np.int64],
        t: torch.Tensor,
        R: torch.Tensor,
        q: torch.Tensor,
        total: FloatArray | None,
    ) -> _Snapshot:
        def full(a: torch.Tensor) -> FloatArray:
            out = np.full((B, *a.shape[1:]), np.nan)
            out[active] = a.detach().double().numpy()
            return out

        energy = np.full(B, np.nan)
        if total is not None:
            energy[active] = total
        return cls(it, full(t), full(R), full(q), energy)


def _trajectory(snaps: list[_Snapshot], index: int) -> Trajectory:
    kept = [s for s in snaps if np.isfinite(s.t[index]).all()]
    return Trajectory(
        iterations=np.asarray([s.iteration for s in kept], dtype=np.int64),
        positions=np.stack([s.t[index] for s in kept]),
        rotations=np.stack([s.R[index] for s in kept]),
        q=np.stack([s.q[index] for s in kept]),
        total=np.asarray([s.total[index] for s in kept]),
    )


# ---------------------------------------------------------------------- benchmark


def benchmark(
    *,
    restarts: int = 16,
    iterations: int = 300,
    num_points: int = 500,
    object_points: int = 3000,
    channels: int = 64,
    threads: int | None = 1,
    prune_at: tuple[float, ...] = (),
    knn_candidates: int | None = None,
    seed: int = 0,
) -> dict[str, float | int | str | None]:
    """Time :func:`optimize_grasp` on a synthetic workload and return the figures.

    The target is the surface of an upright cylinder (radius 4 cm, height 12 cm, lid, no
    bottom) of ``object_points`` points with smooth random features (``channels`` random
    Fourier features of the position, length scale 3 cm), a
    :class:`~sparsedff.field.field.FeatureField` with its defaults. The demo hand holds it from
    the side (palm 5 cm from the surface, fingers mildly flexed); the restarts start around the
    cloud (:func:`~sparsedff.hand.init.restarts_around_cloud`). ``f_src`` is the field at the
    demo pose, so the optimum is known.
    """
    rng = np.random.default_rng(seed)
    radius, height = 0.04, 0.12
    side = round(object_points * height / (height + radius / 2))
    phi = rng.uniform(0.0, 2.0 * np.pi, object_points)
    rho = np.sqrt(rng.uniform(0.0, 1.0, object_points)) * radius
    z = np.where(np.arange(object_points) < side, rng.uniform(0.0, height, object_points), height)
    r = np.where(np.arange(object_points) < side, radius, rho)
    cloud = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    W = rng.normal(size=(3, channels)) / 0.03
    features = np.cos(cloud @ W + rng.uniform(0.0, 2.0 * np.pi, channels)).astype(np.float32)
    target = FeatureField(cloud, features)

    hand = shadow_hand()
    R = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    palm_centre = np.array([0.011, 0.0, 0.038])
    q = hand.default_q()
    for name, value in (("FFJ2", 0.5), ("FFJ1", 0.4), ("MFJ2", 0.5), ("MFJ1", 0.4), ("RFJ2", 0.5),
                        ("RFJ1", 0.4), ("LFJ2", 0.5), ("LFJ1", 0.4), ("THJ4", 0.6), ("THJ3", 0.3)):
        q[hand.joint_index(name)] = value
    q = hand.expand(hand.reduce(torch.as_tensor(q))).numpy()
    demo = HandPose.from_arrays(hand, np.array([radius + 0.05, 0.0, 0.06]) - R @ palm_centre, R, q)
    cfg = OptimizeConfig(
        restarts=restarts,
        iterations=iterations,
        surface=SurfaceSamplingConfig(num_points=num_points),
        threads=threads,
        prune_at=prune_at,
        knn_candidates=knn_candidates,
        seed=seed,
    )
    query = query_points(hand, cfg)
    f_src = source_features(hand, target, demo, query)
    init = restarts_around_cloud(
        cloud, demo, restarts, seed, hand=hand, source_centroid=cloud.mean(0)
    )
    cpu = time.process_time()
    result = optimize_grasp(hand, target, f_src, query, cloud, init, cfg)
    cpu = time.process_time() - cpu
    return {
        "restarts": restarts,
        "iterations": iterations,
        "query_points": len(query),
        "object_points": object_points,
        "penetration_points": min(object_points, cfg.max_penetration_points),
        "channels": channels,
        "threads": threads,
        "prune_at": ",".join(f"{f:g}" for f in prune_at) or None,
        "knn_candidates": knn_candidates,
        "optimize_s": result.timing_s["optimize"],
        "total_s": result.timing_s["total"],
        "cpu_s": cpu,
        "ms_per_iteration": 1e3 * result.timing_s["optimize"] / max(iterations, 1),
        "best_total": result.energy["total"],
    }


if __name__ == "__main__":
    import argparse
    import json

    parser = argparse.ArgumentParser(description="Time optimize_grasp on a synthetic workload.")
    parser.add_argument("--restarts", type=int, default=16)
    parser.add_argument("--iterations", type=int, default=300)
    parser.add_argument("--num-points", type=int, default=500)
    parser.add_argument("--object-points", type=int, default=3000)
    parser.add_argument("--channels", type=int, default=64)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--prune-at", type=float, nargs="*", default=())
    parser.add_argument("--knn-candidates", type=int, default=0, help="K' for kNN reuse; 0 = off")
    args = parser.parse_args()
    print(json.dumps(benchmark(
        restarts=args.restarts, iterations=args.iterations, num_points=args.num_points,
        object_points=args.object_points, channels=args.channels, threads=args.threads,
        prune_at=tuple(args.prune_at), knn_candidates=args.knn_candidates or None,
    ), indent=2))
