"""What :func:`~sparsedff.hand.optimize.optimize_grasp` returns: :class:`OptimizeResult` and
the best restart's :class:`Trajectory` (from :class:`Snapshot` s of all restarts taken during
the loop)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import torch

from sparsedff.hand.init import InitialPoses
from sparsedff.hand.pose import HandPose

FloatArray = npt.NDArray[np.float64]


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
    """Outcome of :func:`~sparsedff.hand.optimize.optimize_grasp`.

    Attributes:
        pose: the best restart's clamped pose, with ``energy``, ``restarts``, ``iterations``
            and ``timing_s`` set (DESIGN §3.3).
        best_index: which restart it is.
        energy: the best's total and terms (``total``, then
            :attr:`GraspEnergy.term_names <sparsedff.hand.energy.GraspEnergy.term_names>`:
            ``feature``, ``penetration``, ``self_penetration``, ``joint_limits``, and
            ``surface_distance``, ``joint_prior`` when on), exact, at the returned pose.
        restart_energies: the same for every restart, each (B,), exact, after clamping.
        history: (iterations, B) total energy of each restart at each iteration (before
            its step; penetration estimated on the subset; nan once a restart stopped).
        clamped: joint → (value before, value after) for the best restart's clamped joints.
        clamp_max: (B,) largest joint change by the clamp per restart, rad (0 = none).
        labels: (B,) where each restart started (:class:`InitialPoses.labels`).
        final: every restart's clamped final pose (labels as ``labels``).
        iterations: iterations of the schedule.
        restart_iterations: (B,) iterations each restart ran (fewer when ``halve_at`` stopped it).
        timing_s: ``optimize`` (the loop), ``final`` (clamp + exact evaluation), ``total``.
        trajectory: the best restart's :class:`Trajectory`, or ``None``.
        term_history: with ``config.record_terms``, each unweighted term that is on (the
            names of ``energy`` less ``total``) as (iterations, B) before each step
            (penetration on the subset; nan once a restart stopped); else ``None``.
        threads: the most threads an iteration could run on (``config.threads`` resolved).
        thread_steps: iterations run on each thread count (``{1: 40, 2: 260}``: with
            ``config.threads=None`` each iteration runs on the count that was faster when last
            timed, :class:`~sparsedff.field.threads.AdaptiveThreads`).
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
    thread_steps: dict[int, int] | None = None

    @property
    def thread_steps_record(self) -> dict[str, int]:
        """:attr:`thread_steps` with string keys, as result files record it."""
        return {str(n): k for n, k in (self.thread_steps or {}).items()}

    @property
    def restart_totals(self) -> FloatArray:
        """(B,) final total energy of every restart."""
        return self.restart_energies["total"]


@dataclass(frozen=True)
class Snapshot:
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
    ) -> Snapshot:
        def full(a: torch.Tensor) -> FloatArray:
            out = np.full((B, *a.shape[1:]), np.nan)
            out[active] = a.detach().double().cpu().numpy()
            return out

        energy = np.full(B, np.nan)
        if total is not None:
            energy[active] = total
        return cls(it, full(t), full(R), full(q), energy)


def best_trajectory(snaps: list[Snapshot], index: int) -> Trajectory:
    """Restart ``index``'s :class:`Trajectory` from the snapshots (those where it still ran)."""
    kept = [s for s in snaps if np.isfinite(s.t[index]).all()]
    return Trajectory(
        iterations=np.asarray([s.iteration for s in kept], dtype=np.int64),
        positions=np.stack([s.t[index] for s in kept]),
        rotations=np.stack([s.R[index] for s in kept]),
        q=np.stack([s.q[index] for s in kept]),
        total=np.asarray([s.total[index] for s in kept]),
    )
