"""What a grasp benchmark run fixes (:mod:`sparsedff.bench.grasp`): the benchmark methods (the
registered ones and the oracles), the run's settings and the layout of its work directory."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from sparsedff.bench.perturb import SensorPerturbation
from sparsedff.device import check_device_spec
from sparsedff.hand.closing import ClosingConfig
from sparsedff.hand.description import DEFAULT_HAND
from sparsedff.hand.optimize import HalvingRank
from sparsedff.methods import DEFAULT_METHOD, Method, get_method
from sparsedff.model import FitConfig
from sparsedff.outputs import OutputKind, format_is
from sparsedff.sim.touch_config import TouchConfig
from sparsedff.validation import option_error

RUN_FORMAT = "sparsedff-bench-run/1"
WORKER_FAILED = "worker-failed"
"""The reason of a trial whose worker died on every attempt (``--executor ray``)."""


RUN_OUTPUT = OutputKind(
    "bench-run", "bench run directory", "work/run.json", format_is(RUN_FORMAT),
    files=frozenset({"results.json", "report.md", "report.html"}), trees=frozenset({"work"}),
)
"""``bench run --out``: resumed only when it holds an earlier run (its ``work/run.json``) and
nothing but the run's own files; the run never removes anything in it."""


def benchmark_method(method: str) -> Method:
    """The registered method a benchmark method runs (:data:`sparsedff.methods.METHODS`); an
    oracle (:data:`~sparsedff.bench.oracles.ORACLES`) runs the method it starts from.

    Raises:
        InputError: for an unknown method name.
    """
    from sparsedff.bench.oracles import ORACLES

    if method in ORACLES:
        method = ORACLES[method] or DEFAULT_METHOD
    return get_method(method, "--methods", extra=tuple(ORACLES))


def method_config(method: str, base: FitConfig | None = None) -> FitConfig:
    """The :class:`~sparsedff.model.FitConfig` of a benchmark method (:func:`benchmark_method`)."""
    return benchmark_method(method).fit_config(base)


class RunScope(BaseModel):
    """How much of a suite a run does and with how many processes (``bench run --trials``,
    ``--workers``); checked before anything is written."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    trials: int | None = Field(None, ge=1)
    """Trials per task instead of the suite's (``None``: the suite's)."""
    workers: int = Field(1, ge=1)
    """Parallel worker processes."""


class RunSettings(BaseModel):
    """What a benchmark run fixes for every task and method (recorded in ``results.json``; a
    resumed run must have the same)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    width: int = Field(640, ge=16)
    height: int = Field(480, ge=16)
    depth_noise_m: float | None = Field(None, ge=0)
    """Depth noise σ at 1 m of the target scenes (``None``: the simulator's default)."""
    fit_iterations: int | None = Field(None, ge=1)
    """φ training iterations (``None``: the default of ``fit``)."""
    restarts: int | None = Field(None, ge=1)
    iterations: int | None = Field(None, ge=0)
    """Optimiser restarts and iterations (``None``: the defaults of ``transfer``)."""
    surface_distance: float | None = Field(None, ge=0)
    """λdist of the surface-distance term (``None``: the default; 0: the paper's energy)."""
    joint_prior: float | None = Field(None, ge=0)
    """λprior of the joint-prior term (``None``: the default; 0: off)."""
    inside: float | None = Field(None, ge=0)
    """λin of the inside term (``None``: the default; 0: off; ``EnergyWeights.inside``)."""
    contact_weight: float | None = Field(None, gt=0)
    """Weight of the demo's contact points in the surface-distance term (``None``: the default;
    1: every point alike; ``EnergyWeights.contact_weight``)."""
    sensor: SensorPerturbation = SensorPerturbation()
    """Faults of the target scenes the method sees (dropped views, calibration error)."""
    feature_init: bool = True
    """The feature-guided rigid initial guess of ``transfer`` (``False``: the ablation)."""
    align_views: bool = False
    """Refine the views' calibration by multi-view ICP before fusing, in source and target
    (``CloudConfig.align_views``; ``--align-views``)."""
    halving: bool = True
    """Successive halving of the restarts (``transfer``'s default; ``False``: every restart to
    the end, ``--no-halving``)."""
    halve_by: HalvingRank | None = None
    """What the halving ranks the restarts by (``--halve-by``, ``OptimizeConfig.halve_by``;
    ``None``: its default)."""
    refine: dict[str, Any] = Field(default_factory=dict)
    """Overrides of :class:`~sparsedff.field.refine.RefineConfig` fields for the methods with φ
    (``--refine KEY=VALUE``)."""
    seed_offset: int = Field(0, ge=0)
    """Added to every task's seed (``--seed-offset``): other placements of the same tasks, for
    choosing settings on placements the benchmark's own seeds never see (validation)."""
    hand: str = DEFAULT_HAND
    """The hand (``--hand``): a built-in name or a ``sparsedff-hand/1`` file; the demos, the
    transfers and the executions are all this hand's."""
    closing: ClosingConfig = ClosingConfig()
    """Closing onto the target after the optimisation (:mod:`sparsedff.hand.closing`;
    ``--no-closing``, ``--closing KEY=VALUE``)."""
    touch: TouchConfig = TouchConfig()
    """The touch test's protocol for the touch tasks (:mod:`sparsedff.sim.touch`;
    ``--touch KEY=VALUE``); its success criterion is part of it, so a run that changes it says so
    in ``results.json``."""
    device: str = "cpu"
    """Where the backbone, φ, the fields and the optimiser run (``--device``, resolved before the
    run: ``cpu``, ``cuda`` or ``cuda:N``; :mod:`sparsedff.device`). Recorded, so a run is not
    resumed on another device; the simulation is on the CPU either way."""
    videos: bool = False
    """Film every execution (``--videos``): ``OUT/work/trials/<task>/<trial>/<method>.mp4``,
    copied to ``OUT/videos/<task>/<trial>-<method>.mp4`` at the end
    (:class:`~sparsedff.sim.video.VideoRecorder`; the outcomes are the same without)."""

    _device = field_validator("device")(check_device_spec)

    def init_config(self) -> Any:
        from sparsedff.hand.init import InitConfig

        return InitConfig(feature_guided=self.feature_init)

    def fit_config(self, method: str) -> FitConfig:
        base = FitConfig()
        if self.align_views:
            base = base.model_copy(update={"cloud": base.cloud.model_copy(update={"align_views": True})})
        if base.refine is not None and (self.refine or self.fit_iterations is not None):
            from sparsedff.field.refine import RefineConfig

            fields = {**base.refine.model_dump(), **self.refine}
            if self.fit_iterations is not None:
                fields["iterations"] = self.fit_iterations
            try:
                refined = RefineConfig.model_validate(fields)
            except ValidationError as exc:
                raise option_error(exc, override="--refine") from None
            base = base.model_copy(update={"refine": refined})
        return method_config(method, base)

    def optimize_config(self, method: str = DEFAULT_METHOD) -> Any:
        """The optimiser's settings for ``method``: its registered overrides, then this run's."""
        base = benchmark_method(method).optimize_config()
        update: dict[str, Any] = {k: v for k, v in (("restarts", self.restarts), ("iterations", self.iterations)) if v is not None}
        if not self.halving:
            update["halve_at"] = ()
        if self.halve_by is not None:
            update["halve_by"] = self.halve_by
        update["weights"] = base.weights.overridden(
            surface_distance=self.surface_distance, joint_prior=self.joint_prior, contact_weight=self.contact_weight,
            inside=self.inside)
        return base.model_copy(update=update)


@dataclass(frozen=True)
class Layout:
    """Where a run keeps its work under ``OUT/work`` (created on demand).

    A Ray worker (:mod:`sparsedff.bench.remote`) keeps the scene cache and the tasks' models
    in directories of its node shared by its jobs (``cache_root``, ``tasks_root``) and each
    job's trial files in a directory of its own (``root``)."""

    root: Path
    cache_root: Path | None = None
    """Scene cache (default ``root/cache``)."""
    tasks_root: Path | None = None
    """Per-task demos and fitted models (default ``root/tasks``)."""

    @property
    def cache(self) -> Path:
        return self.cache_root or self.root / "cache"

    def task_dir(self, task: str) -> Path:
        return (self.tasks_root or self.root / "tasks") / task

    def model_dir(self, task: str, method: str) -> Path:
        return self.task_dir(task) / "models" / method

    def demo(self, task: str) -> Path:
        return self.task_dir(task) / "demo.json"

    def trial_dir(self, task: str, trial: int) -> Path:
        return self.root / "trials" / task / f"{trial:03d}"

    def record(self, task: str, trial: int, method: str) -> Path:
        return self.trial_dir(task, trial) / f"{method}.json"

    def video(self, task: str, trial: int, method: str) -> Path:
        return self.trial_dir(task, trial) / f"{method}.mp4"

    def finished(self, task: str, trial: int, method: str) -> bool:
        """Whether the trial's record for ``method`` is on disk and not a lost worker's (a
        ``worker-failed`` record is done again by a resumed run)."""
        path = self.record(task, trial, method)
        if not path.is_file():
            return False
        try:
            return json.loads(path.read_text()).get("reason") != WORKER_FAILED
        except (OSError, ValueError, AttributeError):
            return False
