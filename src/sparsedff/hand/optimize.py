"""The batched end-effector optimisation (paper §3.3, eq. 6).

For B restarts at once, Adam minimises over the hand parameters β the grasp energy
:class:`~sparsedff.hand.energy.GraspEnergy` (its docstring states every term, weight and
shape; by default ``E = E_feat + 0.1·E_pen + 0.01·E_spen + 0.01·E_pose + 0.5·E_dist`` with
``E_dist`` when the demo's distances ``d_src`` are given, ``+ λprior·E_prior`` off unless its
weight is set).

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
element. After the last step all restarts are clamped and evaluated once more, exactly
(:meth:`GraspEnergy.exact`: float64, all object points); the lowest total among the restarts
that ran to the end wins.

**Schedule** (:mod:`sparsedff.hand.schedule`): Adam (the update of ``torch.optim.Adam``), every
learning rate cosine-decayed to ``lr_final_factor``, and successive halving (``halve_at``,
default :data:`~sparsedff.hand.schedule.HALVING`): at 10, 20, 30 and 50 % of the iterations the
worse half of the running restarts (by total energy: the iteration's estimate, or with
``halve_by="exact"`` the final choice's exact energy) stops. This changes which restart can win,
not how any restart moves: a restart that runs to the end ends exactly where it would without
halving (tested). ``halve_at=()`` runs every restart to the end.

**Speed** (the energy each restart minimises is unchanged by all of these; measurements in
``docs/performance.md`` and ``docs/profile-optimize.md``):

* penetration uses at most ``max_penetration_points`` object points during the iterations (a
  deterministic random subset, seed ``config.seed``); their summed depth is scaled by
  ``N / N_sub`` so that it estimates the full sum; the final evaluation uses every point;
* a :class:`~sparsedff.field.field.FeatureField` target is evaluated by
  :class:`~sparsedff.field.fast_query.FastFieldQuery` (see :class:`GraspEnergy`);
* each iteration's gradient (``config.gradient = "chain"``) comes from autograd down to the
  link poses and virtual work through the kinematic chain
  (:meth:`GraspEnergy.terms_and_gradient <sparsedff.hand.energy.GraspEnergy.terms_and_gradient>`,
  :mod:`sparsedff.hand.chain`), with the feature term's weight gradient as a sampled matrix
  product; ``"autograd"`` differentiates through everything (the same gradient, other rounding);
* float32; each iteration runs torch and pykdtree's own OpenMP runtime on two threads or on
  one, whichever was faster when last timed (:class:`~sparsedff.field.threads.AdaptiveThreads`:
  two win on an idle machine, one beside a busy process), or on ``config.threads``.

**Device.** The loop runs where the target field lives (``FeatureField(..., device=)``,
:mod:`sparsedff.device`): the restarts, the energy and Adam on that device, the neighbours by
:func:`sparsedff.field.knn.knn` there; the result is on the CPU either way.

``python -m sparsedff.bench.optimize_bench`` times a synthetic workload; its profile, and why
the result must stay bit-identical (the optimisation is chaotic), are in
``docs/profile-optimize.md``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated, Literal

import numpy as np
import numpy.typing as npt
import torch
from pydantic import AliasChoices, BaseModel, ConfigDict, Field

from sparsedff.field.fast_query import field_function
from sparsedff.field.field import FeatureField
from sparsedff.field.threads import AdaptiveThreads, kdtree_threads, torch_threads
from sparsedff.hand.energy import EnergyTerms, EnergyWeights, GraspEnergy
from sparsedff.hand.init import InitialPoses
from sparsedff.hand.inside import TargetSurface
from sparsedff.hand.geometry import LinkPoints
from sparsedff.hand.model import HandModel
from sparsedff.hand.pose import HandPose
from sparsedff.hand.result import OptimizeResult, Snapshot, best_trajectory
from sparsedff.hand.schedule import HALVING, Adam, better_half, halving_steps, lr_factor
from sparsedff.hand.surface import sample_query_points
from sparsedff.hand.surface_config import SurfaceSamplingConfig
from sparsedff.transforms import matrix_to_rotation_6d, rotation_6d_to_matrix

FloatArray = npt.NDArray[np.float64]

#: ``progress(done, total)`` after each iteration.
Progress = Callable[[int, int], None]


#: What successive halving ranks the running restarts by (:attr:`OptimizeConfig.halve_by`).
HalvingRank = Literal["estimate", "exact"]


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
        description="torch intra-op and pykdtree threads of every iteration (None = chosen per step, "
        "by timing, between :func:`default_threads` and 1: on the 2-core machine 2 are 1.3–1.6× faster "
        "than 1 when the other core is idle and 5–8× slower when it is busy; "
        ":class:`~sparsedff.field.threads.AdaptiveThreads`, docs/performance.md). The result does not "
        "depend on the count (tested); the exact float64 evaluations (the final choice, exact halving) "
        "run on one torch thread, whose sums round the same whatever the count.",
    )
    gradient: Literal["chain", "autograd"] = Field(
        "chain",
        description="How each iteration's gradient is computed: \"chain\" = autograd from the energy "
        "terms to the link poses, then virtual work through the kinematic chain "
        "(:func:`~sparsedff.hand.chain.chain_gradient`, the same derivative in a few batched "
        "operations); \"autograd\" = "
        "autograd through the forward kinematics too (the code before issue 18, which reproduces "
        "the stored reference bit for bit). Both give the same gradient up to float rounding; the "
        "optimisation being chaotic, their final poses differ by that rounding's effect "
        "(docs/performance.md measures the outcomes).",
    )
    halve_at: tuple[Annotated[float, Field(gt=0, lt=1)], ...] = Field(
        HALVING,
        validation_alias=AliasChoices("halve_at", "prune_at"),
        description="Fractions of the iterations at which the worse half of the running restarts "
        "stops (successive halving: 16 → 8 → 4 → 2 → 1, 23 % of the restart-iterations; () = all "
        "restarts run every iteration). Measured on the paper suite's 150 trials: the same 78.0 % "
        "success as without (docs/performance.md). Read from ``prune_at`` too (its name before "
        "issue 15).",
    )
    halve_by: HalvingRank = Field(
        "estimate",
        description="What the successive halving ranks the running restarts by: \"estimate\" = the "
        "iteration's own energy (float32, the penetration subset); \"exact\" = the energy the "
        "final choice uses (:meth:`GraspEnergy.exact`: float64, every object point, the joints "
        "clamped), evaluated at each halving. The subset misses a thin finger that has passed "
        "through the cloud (few points inside it), so a restart can be stopped that ends lower "
        "than the winner (docs/performance.md).",
    )
    clamp: bool = Field(True, description="Clamp the joints to their limits at the end (reported).")
    trajectory_every: int = Field(
        10, ge=0, description="Record the restarts' poses every this many iterations (0 = never)."
    )
    record_terms: bool = Field(
        False, description="Record every energy term of every restart at every iteration "
        "(OptimizeResult.term_history; for pictures of the optimisation)."
    )


def field_device(target_field: object) -> torch.device:
    """The device a target field lives on (its ``device`` attribute; the CPU for a callable
    without one): where :func:`optimize_grasp` runs."""
    device = getattr(target_field, "device", None)
    return device if isinstance(device, torch.device) else torch.device("cpu")


def default_threads() -> int:
    """The optimiser's most threads when ``OptimizeConfig.threads`` is ``None`` (each iteration
    then runs on this many or on one, whichever is faster at the time): the process's torch
    intra-op thread count (one per core unless set, e.g. 1 in the benchmark's workers), at most 2
    (the loop's tensors are small: more threads only add synchronisation)."""
    return max(1, min(2, torch.get_num_threads()))


# ---------------------------------------------------------------------- helpers


def query_points(hand: HandModel, config: OptimizeConfig | None = None) -> LinkPoints:
    """The Q query points (:func:`~sparsedff.hand.surface.sample_query_points`) of the hand's
    own settings (its description's ``query_points``), else of ``config.surface``."""
    return sample_query_points(hand, hand.query_points or (config or OptimizeConfig()).surface)


def pose_tensors(
    hand: HandModel, pose: HandPose, dtype: torch.dtype = torch.float64, device: torch.device | str = "cpu"
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A pose as batch-of-one tensors on ``device``: root position (1, 3), ``R_world_root``
    (1, 3, 3), q (1, J)."""
    p, R, q = pose.to_arrays(hand)
    return (
        torch.as_tensor(p, dtype=dtype, device=device)[None],
        torch.as_tensor(R, dtype=dtype, device=device)[None],
        torch.as_tensor(q, dtype=dtype, device=device)[None],
    )


def source_features(
    hand: HandModel,
    source_field: Callable[[torch.Tensor], torch.Tensor],
    demo_pose: HandPose,
    query: LinkPoints,
) -> torch.Tensor:
    """``f(Q|β̂, X̂)``: the source field at the demo hand's query points, (Q, C) float32 (on the
    field's device)."""
    p, R, q = pose_tensors(hand, demo_pose, torch.float32, field_device(source_field))
    with torch.no_grad():
        points = query.points_world(hand.forward(p, R, q))
        return field_function(source_field)(points)[0].to(torch.float32)


def source_distances(
    hand: HandModel,
    source_field: FeatureField,
    demo_pose: HandPose,
    query: LinkPoints,
) -> torch.Tensor:
    """(Q,) float32 distances of the demo hand's query points to the source cloud, metres (the
    ``d_src`` of the surface-distance term; on the field's device)."""
    p, R, q = pose_tensors(hand, demo_pose, torch.float32, source_field.device)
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


# ---------------------------------------------------------------------- optimisation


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
    object_normals: npt.ArrayLike | None = None,
) -> OptimizeResult:
    """Optimise B restarts of the hand on the target field in one batch and keep the best.

    Args:
        hand: the hand model.
        target_field: the target scene's field, ``(…, 3) → (…, C)`` (a
            :class:`~sparsedff.field.field.FeatureField` is evaluated by
            :class:`~sparsedff.field.fast_query.FastFieldQuery`).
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
        object_normals: (N, 3) outward normals of ``object_points`` (the cleaned cloud's,
            facing the cameras): turns on the inside term (weight ``config.weights.inside``);
            ``None`` leaves it off.

    Returns:
        :class:`OptimizeResult`.
    """
    cfg = config or OptimizeConfig()
    if len(init) != cfg.restarts:
        raise ValueError(f"init holds {len(init)} poses but config.restarts is {cfg.restarts}")
    problem = _Problem.prepare(hand, target_field, f_src, query, object_points, cfg, d_src, q_prior, object_normals)
    run = _Restarts.start(hand, init, cfg, problem.device)
    records = _Records.empty(cfg, len(init), problem.energy.term_names)
    start = time.perf_counter()
    threads = AdaptiveThreads(most=cfg.threads or default_threads(), adapt=cfg.threads is None)
    _iterate(hand, problem, run, records, cfg, progress, threads)
    loop_s = time.perf_counter() - start
    with torch_threads(1), kdtree_threads(threads.current):  # float64 sums, split over threads, round otherwise
        final = _Final.evaluate(hand, problem, run, records, cfg)
    return _result(hand, init, cfg, problem.energy, final, run, records, start, loop_s, threads)


@dataclass(frozen=True)
class _Problem:
    """The energy and the object points of one optimisation (float32 inputs checked)."""

    energy: GraspEnergy
    exact: GraspEnergy  # energy.exact(), built once: the halving's (halve_by="exact") and the final choice's
    objects: torch.Tensor  # (N_sub, 3) float32, the penetration subset
    scale: float  # N / N_sub
    all_points: FloatArray  # (N, 3)
    device: torch.device  # the target field's: where the loop runs

    def all_points_tensor(self) -> torch.Tensor:
        """(N, 3) float64 every object point, on :attr:`device` (the exact evaluations')."""
        return torch.as_tensor(self.all_points, device=self.device)

    @classmethod
    def prepare(
        cls,
        hand: HandModel,
        target_field: Callable[[torch.Tensor], torch.Tensor],
        f_src: torch.Tensor | npt.ArrayLike,
        query: LinkPoints,
        object_points: npt.ArrayLike,
        cfg: OptimizeConfig,
        d_src: torch.Tensor | npt.ArrayLike | None,
        q_prior: npt.ArrayLike | None,
        object_normals: npt.ArrayLike | None = None,
    ) -> _Problem:
        fs = torch.as_tensor(np.asarray(f_src) if not isinstance(f_src, torch.Tensor) else f_src)
        device = field_device(target_field)
        fs = fs.detach().to(dtype=torch.float32, device=device)
        if fs.ndim != 2 or fs.shape[0] != len(query):
            raise ValueError(f"f_src must be (Q={len(query)}, C), got {tuple(fs.shape)}")
        x_all = np.asarray(object_points, dtype=np.float64).reshape(-1, 3)
        x_sub = subsample_points(x_all, cfg.max_penetration_points, cfg.seed)
        scale = x_all.shape[0] / max(x_sub.shape[0], 1)
        ds = None
        if d_src is not None:
            ds = torch.as_tensor(np.asarray(d_src) if not isinstance(d_src, torch.Tensor) else d_src)
            ds = ds.detach().to(dtype=torch.float32, device=device)
            if ds.shape != (len(query),):
                raise ValueError(f"d_src must be (Q={len(query)},), got {tuple(ds.shape)}")
        qp = None
        if q_prior is not None:
            qp = hand.reduce(torch.as_tensor(np.asarray(q_prior, dtype=np.float64))[None])[0]
            qp = qp.to(dtype=torch.float32, device=device)
        surface = None
        if object_normals is not None and cfg.weights.inside > 0:
            surface = TargetSurface.build(x_all, object_normals)
        energy = GraspEnergy(hand, target_field, fs, query, cfg.weights, d_src=ds, q_prior=qp,
                             knn_candidates=cfg.knn_candidates, surface=surface)
        return cls(energy, energy.exact(), torch.as_tensor(x_sub, dtype=torch.float32, device=device), scale, x_all,
                   device)


@dataclass
class _Restarts:
    """Every restart's parameters, (B, …) float32 (``t``, ``r6``, ``qf``: updated from Adam at
    :meth:`store`), and Adam over the running ones (``active``, restart indices)."""

    t: torch.Tensor
    r6: torch.Tensor
    qf: torch.Tensor
    adam: Adam
    active: npt.NDArray[np.int64]
    stopped: npt.NDArray[np.int64]  # (B,) iteration at which each restart stopped

    @classmethod
    def start(cls, hand: HandModel, init: InitialPoses, cfg: OptimizeConfig, device: torch.device) -> _Restarts:
        t = torch.as_tensor(init.positions, dtype=torch.float32, device=device).clone()
        r6 = matrix_to_rotation_6d(torch.as_tensor(init.rotations, dtype=torch.float32, device=device)).clone()
        qf = hand.reduce(torch.as_tensor(init.q, dtype=torch.float32, device=device)).clone()
        adam = Adam(
            tuple(p.clone().requires_grad_(True) for p in (t, r6, qf)),
            (cfg.lr_translation, cfg.lr_rotation, cfg.lr_joints),
        )
        B = len(init)
        return cls(t, r6, qf, adam, np.arange(B), np.full(B, cfg.iterations, dtype=np.int64))

    def store(self) -> None:
        """Copy the running restarts' parameters into the full tensors."""
        index = torch.as_tensor(self.active, device=self.t.device)
        for full, p in zip((self.t, self.r6, self.qf), self.adam.params, strict=True):
            full.index_copy_(0, index, p.detach())

    def halve(self, it: int, totals: FloatArray) -> None:
        """Stop the worse half of the running restarts (by ``totals``) at iteration ``it``."""
        keep = better_half(totals)
        self.store()
        self.stopped[np.setdiff1d(self.active, self.active[keep])] = it
        self.adam.keep(torch.as_tensor(keep, device=self.t.device))
        self.active = self.active[keep]


@dataclass
class _Records:
    """What the loop records: totals, terms (``record_terms``) and pose snapshots."""

    history: FloatArray  # (iterations, B)
    terms: dict[str, FloatArray] | None
    snaps: list[Snapshot]

    @classmethod
    def empty(cls, cfg: OptimizeConfig, B: int, names: tuple[str, ...]) -> _Records:
        terms = {n: np.full((cfg.iterations, B), np.nan) for n in names} if cfg.record_terms else None
        return cls(np.full((cfg.iterations, B), np.nan), terms, [])

    def record(self, it: int, active: npt.NDArray[np.int64], terms: EnergyTerms, totals: FloatArray) -> None:
        self.history[it, active] = totals
        if self.terms is not None:
            for name in self.terms:
                value = getattr(terms, name)
                if value is not None:
                    self.terms[name][it, active] = value.detach().double().cpu().numpy()


def _iterate(
    hand: HandModel,
    problem: _Problem,
    run: _Restarts,
    records: _Records,
    cfg: OptimizeConfig,
    progress: Progress | None,
    threads: AdaptiveThreads,
) -> None:
    """The Adam iterations (float32, the penetration subset), with successive halving, each on
    the thread count ``threads`` chooses."""
    energy = problem.energy
    B = run.t.shape[0]
    halve = halving_steps(cfg.halve_at, cfg.iterations)
    last = np.zeros(B)
    chain = cfg.gradient == "chain"
    for it in range(cfg.iterations):
        if it in halve and run.active.size > 1:
            run.halve(it, last if cfg.halve_by == "estimate" else _exact_totals(hand, problem, run, cfg))
            threads.changed()
        with threads.step():
            t, r6, qf = run.adam.params
            run.adam.zero_grad()
            R = rotation_6d_to_matrix(r6)
            q = hand.expand(qf)
            if chain:
                terms, grads = energy.terms_and_gradient(t.detach(), R.detach(), q.detach(), problem.objects, problem.scale)
                torch.autograd.backward((t, R, q), grads)
            else:
                terms = energy.terms(t, R, q, problem.objects, problem.scale)
            total = terms.total(energy.weights)
            if not chain:
                total.sum().backward()
            last = total.detach().cpu().numpy().astype(np.float64)
            records.record(it, run.active, terms, last)
            if cfg.trajectory_every and it % cfg.trajectory_every == 0:
                records.snaps.append(Snapshot.take(it, B, run.active, t, R, q, last))
            run.adam.step(lr_factor(it, cfg.iterations, cfg.lr_final_factor))
        if progress is not None:
            progress(it + 1, cfg.iterations)
    run.store()


def _clamped(hand: HandModel, q_free: torch.Tensor, cfg: OptimizeConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, J) joints before and after the end's clamp (:attr:`OptimizeConfig.clamp`) of free
    joints ``q_free`` (B, F) float64."""
    q_raw = hand.expand(q_free)
    if not cfg.clamp:
        return q_raw, q_raw
    lo, hi = free_joint_limits(hand)
    lo_t, hi_t = (torch.as_tensor(v, device=q_free.device) for v in (lo, hi))
    q = hand.expand(torch.clamp(q_free, lo_t, hi_t))
    lower, upper = hand.limits(torch.float64, q_free.device)
    return q_raw, torch.minimum(torch.maximum(q, lower), upper)


@torch.no_grad()
def _exact_totals(hand: HandModel, problem: _Problem, run: _Restarts, cfg: OptimizeConfig) -> FloatArray:
    """(A,) the running restarts' totals as the final choice computes them (clamped, exact; on one
    torch thread, as the final choice)."""
    t, r6, qf = (p.detach().double() for p in run.adam.params)
    _, q = _clamped(hand, qf, cfg)
    with torch_threads(1):
        terms = problem.exact.terms(t, rotation_6d_to_matrix(r6), q, problem.all_points_tensor(), 1.0)
    return terms.total(cfg.weights).cpu().numpy()


@dataclass(frozen=True)
class _Final:
    """Every restart's final pose (float64), before and after the clamp, and its exact terms."""

    t: torch.Tensor
    R: torch.Tensor
    q_raw: torch.Tensor
    q: torch.Tensor
    terms: EnergyTerms

    @classmethod
    @torch.no_grad()
    def evaluate(cls, hand: HandModel, problem: _Problem, run: _Restarts, records: _Records, cfg: OptimizeConfig) -> _Final:
        """Clamp every restart and evaluate it exactly (:meth:`GraspEnergy.exact`, all points);
        the result on the CPU."""
        R = rotation_6d_to_matrix(run.r6.double())
        q_raw, q = _clamped(hand, run.qf.double(), cfg)
        t = run.t.double()
        if cfg.trajectory_every:
            a = run.active
            records.snaps.append(Snapshot.take(cfg.iterations, t.shape[0], a, t[a], R[a], q_raw[a], None))
        terms = problem.exact.terms(t, R, q, problem.all_points_tensor(), 1.0)
        return cls(t.cpu(), R.cpu(), q_raw.cpu(), q.cpu(), terms.cpu())  # on the CPU: the same tensors


def _result(
    hand: HandModel,
    init: InitialPoses,
    cfg: OptimizeConfig,
    energy: GraspEnergy,
    final: _Final,
    run: _Restarts,
    records: _Records,
    start: float,
    loop_s: float,
    threads: AdaptiveThreads,
) -> OptimizeResult:
    """The best restart among those that ran to the end, and everything recorded."""
    totals = final.terms.total(cfg.weights).numpy()
    finished = np.flatnonzero(run.stopped == cfg.iterations)  # successive halving: the survivors compete
    best = int(finished[np.argmin(totals[finished])])
    restart_energies = {"total": totals, **{n: getattr(final.terms, n).numpy() for n in energy.term_names}}
    best_energy = {k: float(v[best]) for k, v in restart_energies.items()}
    delta = (final.q - final.q_raw).numpy()
    clamped = {
        name: (float(final.q_raw[best, j]), float(final.q[best, j]))
        for j, name in enumerate(hand.joint_names)
        if delta[best, j] != 0.0
    }
    end = time.perf_counter()
    timing = {"optimize": loop_s, "final": end - start - loop_s, "total": end - start}
    pose = HandPose.from_arrays(
        hand, final.t[best].numpy(), final.R[best].numpy(), final.q[best].numpy(),
        energy=best_energy, restarts=[float(v) for v in totals], iterations=cfg.iterations,
        timing_s={"optimize": timing["total"]},
    )
    return OptimizeResult(
        pose=pose,
        best_index=best,
        energy=best_energy,
        restart_energies=restart_energies,
        history=records.history,
        clamped=clamped,
        clamp_max=np.abs(delta).max(1) if delta.size else np.zeros(len(init)),
        labels=init.labels,
        final=InitialPoses(
            positions=final.t.numpy().copy(), rotations=final.R.numpy().copy(), q=final.q.numpy().copy(), labels=init.labels
        ),
        iterations=cfg.iterations,
        restart_iterations=run.stopped,
        timing_s=timing,
        trajectory=best_trajectory(records.snaps, best) if records.snaps else None,
        term_history=records.terms,
        threads=threads.most,
        thread_steps=dict(sorted(threads.steps.items())),
    )
