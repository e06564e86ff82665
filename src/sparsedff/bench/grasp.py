"""The grasp-transfer benchmark (``sparsedff bench run``; DESIGN §3.6, issue 5): the paper's
Tables 1–2 executed in simulation.

For every task of a suite (:mod:`sparsedff.bench.suite`):

1. **Prepare** (once per task): render the source scene, take the demo grasp, and fit every
   method on the source. Methods that share a backbone share its raw features, and methods
   that share a refinement config share the trained φ, so the four methods cost one feature
   extraction and one training.
2. **Trials** (``trials`` per task): draw the target placement (seed ``(task.seed, trial)``),
   render the target with the default depth noise, and for every method transfer the demo
   (``sparsedff transfer`` with default settings) and execute the result in simulation
   (``sparsedff sim grasp``, the paper's lift criterion). Every method sees the same target
   scene.

**Method side and evaluation side.** Scenes are rendered into the cache of
:class:`sparsedff.bench.corr.SceneCache`: the method reads ``scene/`` only (images, depth,
calibration); ``gt.json`` lives in ``eval/`` and is read by the grasp execution only. A target
with clutter is given to the method without its object mask (the paper removes the table by
RANSAC in multi-object scenes).

**Methods** (:data:`sparsedff.methods.METHODS`, and the oracles of
:mod:`sparsedff.bench.oracles`): ``sparsedff`` (full), ``dff`` (raw features, no φ, no pruning,
the same optimiser: the paper's naive baseline), ``no-refine`` and ``no-prune``.

**Resumable.** Each finished (task, trial, method) writes ``trials/<task>/<trial>/<method>.json``
atomically, last; a rerun with the same ``--out`` skips finished ones and recomputes nothing
(fitted models and scenes are cached too). A run with other settings than the directory's
refuses to mix them.

Output: ``OUT/results.json`` and ``OUT/report.md`` (DESIGN §3.6), both atomic; the work lives
in ``OUT/work/``. ``OUT`` must be new, empty or an earlier run holding nothing else
(:data:`RUN_OUTPUT`); anything else is refused before the run starts.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from sparsedff.bench.oracles import applies, oracle_field, oracle_pose
from sparsedff.bench.perturb import SensorPerturbation
from sparsedff.bench.suite import Suite, TaskSpec, has_clutter, load_suite, source_request, target_request
from sparsedff.errors import InputError
from sparsedff.hand.closing import ClosingConfig
from sparsedff.interrupt import signal_actions
from sparsedff.methods import DEFAULT_METHOD, METHODS, Method, get_method
from sparsedff.model import FitConfig
from sparsedff.outputs import OutputKind, claim_directory, format_is
from sparsedff.validation import option_error
from sparsedff.versions import software_versions

RUN_FORMAT = "sparsedff-bench-run/1"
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
    refine: dict[str, Any] = Field(default_factory=dict)
    """Overrides of :class:`~sparsedff.field.refine.RefineConfig` fields for the methods with φ
    (``--refine KEY=VALUE``)."""
    seed_offset: int = Field(0, ge=0)
    """Added to every task's seed (``--seed-offset``): other placements of the same tasks, for
    choosing settings on placements the benchmark's own seeds never see (validation)."""
    closing: ClosingConfig = ClosingConfig()
    """Closing onto the target after the optimisation (:mod:`sparsedff.hand.closing`;
    ``--no-closing``, ``--closing KEY=VALUE``)."""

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
            update["prune_at"] = ()
        weights = {k: v for k, v in (("surface_distance", self.surface_distance), ("joint_prior", self.joint_prior)) if v is not None}
        if weights:
            update["weights"] = base.weights.model_copy(update=weights)
        return base.model_copy(update=update)


@dataclass(frozen=True)
class Layout:
    """Where a run keeps its work under ``OUT/work`` (created on demand)."""

    root: Path

    @property
    def cache(self) -> Path:
        return self.root / "cache"

    def task_dir(self, task: str) -> Path:
        return self.root / "tasks" / task

    def model_dir(self, task: str, method: str) -> Path:
        return self.task_dir(task) / "models" / method

    def demo(self, task: str) -> Path:
        return self.task_dir(task) / "demo.json"

    def trial_dir(self, task: str, trial: int) -> Path:
        return self.root / "trials" / task / f"{trial:03d}"

    def record(self, task: str, trial: int, method: str) -> Path:
        return self.trial_dir(task, trial) / f"{method}.json"


# ----------------------------------------------------------------------------------- prepare


def _demo_pose(suite: Suite, task: TaskSpec, gt: dict[str, Any], request: Any, layout: Layout) -> tuple[Any, str]:
    """The task's demo on its source scene and where it came from (``file``, ``stored``,
    ``searched``); a searched demo is kept in the work directory."""
    from sparsedff.hand import shadow_hand
    from sparsedff.hand.pose import read_pose
    from sparsedff.sim.demo_search import synthesize_demo
    from sparsedff.sim.demo_store import DEMO_OBJECTS, TOUCH_DEMOS, canonical_source_request, stored_demo
    from sparsedff.sim.touch_demo import synthesize_touch_demo

    hand = shadow_hand()
    if task.demo.pose is not None:
        return read_pose(suite.resolve(task.demo.pose), hand)[0], "file"
    same = ("width", "height", "depth_noise_m", "seed")
    stored = task.demo.object in DEMO_OBJECTS if task.part is None else (task.demo.object, task.part) in TOUCH_DEMOS
    if stored and request.model_dump(exclude=set(same)) == canonical_source_request(
        task.demo.object
    ).model_dump(exclude=set(same)):
        return stored_demo(task.demo.object, hand, task.part), "stored"
    path = layout.demo(task.name)
    if path.is_file():
        return read_pose(path, hand)[0], "searched"
    demo = synthesize_demo(gt, seed=task.seed) if task.part is None else synthesize_touch_demo(gt, task.part, seed=task.seed)
    demo.write(path)
    return demo, "searched"


def prepare_task(suite: Suite, task: TaskSpec, methods: Sequence[str], settings: RunSettings, layout: Layout) -> dict[str, Any]:
    """Render the source, take the demo and fit every method (skipping models already saved).

    Returns a record: the demo's origin and, per method, the fit seconds (``None`` if cached).
    """
    from sparsedff.bench.corr import SceneCache
    from sparsedff.model import save_model
    from sparsedff.pipeline import fit_features

    cache = SceneCache(layout.cache)
    request = source_request(suite, task, settings.width, settings.height)
    entry = cache.scene(request, masks=not has_clutter(request))
    gt = json.loads((entry.eval_dir / "gt.json").read_text())
    demo, origin = _demo_pose(suite, task, gt, request, layout)
    fit_s: dict[str, float | None] = {}
    refiners: dict[str, Any] = {}
    for method in methods:
        if method == "oracle-pose":  # executes the moved demo: nothing to fit
            continue
        out = layout.model_dir(task.name, method)
        if (out / "config.json").is_file():
            fit_s[method] = None
            continue
        config = settings.fit_config(method)
        t = time.perf_counter()
        cloud, raw, opts = cache.features(entry, config)
        key = "" if config.refine is None else json.dumps(config.refine.model_dump(mode="json"), sort_keys=True)
        model = fit_features(cloud, raw, config, demo, opts, label=str(entry.scene_dir), refiner=refiners.get(key))
        if model.refiner is not None:
            refiners[key] = model.refiner
        save_model(model, out)
        fit_s[method] = time.perf_counter() - t
    return {"task": task.name, "demo": origin, "fit_s": fit_s}


# ------------------------------------------------------------------------- pose accuracy

#: Library objects whose collision geometry is a solid of revolution about the object's z axis
#: (the lathed bowls; the cat bowl's ears break the symmetry). Their pose error is also reported
#: after the best rotation about that axis, which no method can see.
AXISYMMETRIC = frozenset({"bowl1", "bowl2"})
#: Objects that are axisymmetric except for a handle: symmetric for a demo that does not touch
#: the handle (the stored demo records the parts its fingers touch).
AXISYMMETRIC_BUT_HANDLE = frozenset({"mug", "floating_mug", "beer_barrel"})


def _fingertips(hand: Any) -> list[int]:
    """Link indices of the fingertips: the links without children."""
    parents = {int(p) for p in hand.link_parents if p >= 0}
    return [i for i in range(hand.num_links) if i not in parents]


def pose_error(hand: Any, pose: Any, truth: Any, axis: tuple[np.ndarray, np.ndarray] | None = None) -> dict[str, float]:
    """How far a transferred pose is from the true one (evaluation side).

    Args:
        hand: the hand model.
        pose, truth: hand poses; ``truth`` is the demo moved rigidly with the object.
        axis: ``(point, direction)`` of a symmetry axis in world coordinates: the errors are
            then also taken after the best rotation of ``truth`` about it (``*_sym`` keys,
            over 1° steps).

    Returns:
        ``wrist_m`` (palm position), ``wrist_deg`` (palm rotation angle), ``fingertip_m`` (mean
        fingertip position error, over the links without children), and with ``axis`` the same
        with a ``_sym`` suffix.
    """
    import torch

    from sparsedff.hand.pose import HandPose
    from sparsedff.transforms import axis_angle_to_matrix_np, matrix_to_quat_np

    tips = _fingertips(hand)

    def tip_positions(poses: Sequence[Any]) -> np.ndarray:
        arrays = [p.to_arrays(hand) for p in poses]
        t = torch.as_tensor(np.stack([a[0] for a in arrays]))
        R = torch.as_tensor(np.stack([a[1] for a in arrays]))
        q = torch.as_tensor(np.stack([a[2] for a in arrays]))
        with torch.no_grad():
            return hand.forward(t, R, q)[:, tips, :3, 3].numpy()

    def errors(candidates: Sequence[Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        mine = tip_positions([pose])[0]
        theirs = tip_positions(candidates)
        wrist = np.array([np.linalg.norm(pose.position - c.position) for c in candidates])
        cos = [(np.trace(pose.rotation.T @ c.rotation) - 1) / 2 for c in candidates]
        angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
        tip = np.linalg.norm(theirs - mine[None], axis=-1).mean(-1)
        return wrist, angle, tip

    w, a, f = errors([truth])
    out = {"wrist_m": float(w[0]), "wrist_deg": float(a[0]), "fingertip_m": float(f[0])}
    if axis is not None:
        point, direction = (np.asarray(v, dtype=np.float64) for v in axis)
        k = direction / np.linalg.norm(direction)
        rotated = []
        for theta in np.radians(np.arange(360.0)):
            Rz = axis_angle_to_matrix_np(k, theta, normalize=False, scale_first=True)
            rotated.append(HandPose(position=point + Rz @ (truth.position - point),
                                    quaternion_wxyz=matrix_to_quat_np(Rz @ truth.rotation), joints=dict(truth.joints),
                                    hand=truth.hand))
        w, a, f = errors(rotated)
        best = int(np.argmin(w + 0.1 * f))
        out.update({"wrist_m_sym": float(w[best]), "wrist_deg_sym": float(a[best]), "fingertip_m_sym": float(f[best])})
    return out


def _truth_pose(task: TaskSpec, demo: Any, source_gt: Mapping[str, Any], target_gt: Mapping[str, Any]) -> tuple[Any, Any] | None:
    """The demo moved rigidly with the object, for same-object rigid tasks (else ``None``), and
    the target's symmetry axis for axisymmetric objects."""
    from sparsedff.sim.demo_store import replace_demo

    src_obj, tgt_obj = source_gt["object"], target_gt["object"]
    if task.demo.object != task.target.object or len(tgt_obj.get("bodies", [])) > 1 or task.demo.scale != task.target.scale:
        return None
    T_src, T_tgt = np.asarray(src_obj["world_from_object"]), np.asarray(tgt_obj["world_from_object"])
    truth = replace_demo(demo, T_src, T_tgt)
    parts = set((demo.extra or {}).get("demo", {}).get("contact_parts", {}) or ())
    symmetric = task.target.object in AXISYMMETRIC or (
        task.target.object in AXISYMMETRIC_BUT_HANDLE and bool(parts) and "handle" not in parts
    )
    axis = (T_tgt[:3, 3], T_tgt[:3, 2]) if symmetric else None
    return truth, axis


# ------------------------------------------------------------------------------------ trials


_MODELS: dict[Path, Any] = {}


def _model(path: Path) -> Any:
    from sparsedff.model import load_model

    if path not in _MODELS:
        _MODELS[path] = load_model(path)
    return _MODELS[path]


def run_trial(
    suite: Suite, task: TaskSpec, trial: int, methods: Sequence[str], settings: RunSettings, layout: Layout
) -> list[dict[str, Any]]:
    """One target scene, every method not yet finished on it: transfer, execute, record.

    Returns the records written now (finished ones are skipped).
    """
    from sparsedff.atomic import atomic_file
    from sparsedff.bench.corr import SceneCache
    from sparsedff.hand import shadow_hand
    from sparsedff.pipeline import apply_features
    from sparsedff.sim.grasp import execute_grasp
    from sparsedff.sim.touch import execute_touch
    from sparsedff.grasp_transfer import transfer_features

    todo = [m for m in methods if applies(m, task) and not layout.record(task.name, trial, m).is_file()]
    if not todo:
        return []
    cache = SceneCache(layout.cache)
    request = target_request(suite, task, trial, settings.width, settings.height, settings.depth_noise_m)
    t = time.perf_counter()
    entry = cache.scene(request, masks=not has_clutter(request), perturbation=settings.sensor)
    render_s = time.perf_counter() - t
    gt = json.loads((entry.eval_dir / "gt.json").read_text())
    src_request = source_request(suite, task, settings.width, settings.height)
    source = cache.scene(src_request, masks=not has_clutter(src_request))
    source_gt = json.loads((source.eval_dir / "gt.json").read_text())
    hand = shadow_hand()
    records = []
    extraction_s: dict[str, float] = {}
    for method in todo:
        folder = layout.trial_dir(task.name, trial)
        if method == "oracle-pose":
            demo, _ = _demo_pose(suite, task, source_gt, src_request, layout)
            pose = oracle_pose(demo, source_gt, gt)
        else:
            model = _model(layout.model_dir(task.name, method))
            demo = model.demo
            t = time.perf_counter()
            cloud, raw, _ = cache.features(entry, model.config)
            # methods with the same backbone and cloud share one extraction; each is charged its cost
            key = json.dumps([model.config.backbone, model.config.backbone_options, model.config.cloud.model_dump(mode="json")],
                             sort_keys=True, default=str)
            features_s = extraction_s.setdefault(key, time.perf_counter() - t)
            target = apply_features(model, cloud, raw, label=str(entry.scene_dir))
            target = type(target)(target.cloud, target.features, {"features": features_s, **target.timing_s})
            if method == "oracle-features":
                model, target = _oracle_inputs(task, model, target, cache, source, entry)
            pose = transfer_features(model, target, hand, settings.optimize_config(method), settings.init_config(),
                                     inputs={"model": str(layout.model_dir(task.name, method)), "scene": str(entry.scene_dir)},
                                     closing=settings.closing).pose
        pose.write(folder / f"{method}.pose.json")
        out = folder / f"{method}.outcome.json"
        energy = pose.energy or {}
        truth = _truth_pose(task, demo, source_gt, gt)
        accuracy = None if truth is None else pose_error(hand, pose, truth[0], truth[1])
        if task.part is None:
            outcome = execute_grasp(gt, pose, hand=hand, out=out)
            executed = {"lift_m": outcome.lift_m, "slip_m": outcome.slip_m}
        else:
            touch = execute_touch(gt, pose, task.part, hand=hand, out=out)
            outcome, executed = touch, {"lift_m": None, "slip_m": None, "touch": {
                "part": touch.part, "palm_on_part": touch.palm_on_part, "fingers_on_part": touch.fingers_on_part,
                "elsewhere": touch.elsewhere, "max_depth_m": touch.max_depth_m}}
        record = {
            "task": task.name, "trial": trial, "method": method, "success": outcome.success, "reason": outcome.reason,
            **executed, "initial_penetration_m": outcome.initial_penetration_m,
            "transfer_s": (pose.timing_s or {}).get("total"), "timing_s": pose.timing_s,
            "grasp_s": sum(outcome.timing_s.values()), "energy": energy, "target": request.model_dump(mode="json"),
            "render_s": render_s, "seed": [task.seed, trial], "pose_error": accuracy,
        }
        with atomic_file(layout.record(task.name, trial, method)) as tmp:
            tmp.write_text(json.dumps(record, indent=1, allow_nan=False) + "\n", encoding="utf-8")
        records.append(record)
    return records


def _oracle_inputs(task: TaskSpec, model: Any, target: Any, cache: Any, source: Any, entry: Any) -> tuple[Any, Any]:
    """``oracle-features``: the model and target features replaced by ground-truth ones
    (:func:`sparsedff.bench.oracles.oracle_field`)."""
    from sparsedff.sim.groundtruth import load_ground_truth

    source_cloud, source_names = cache.cloud(source, model.config)
    _, target_names = cache.cloud(entry, model.config)
    return oracle_field(task, model, target, source_cloud, source_names, target_names,
                        load_ground_truth(source.eval_dir), load_ground_truth(entry.eval_dir))


# ------------------------------------------------------------------------------ the run


def _init_worker(parent: int | None = None) -> None:
    """Pool worker set-up: one torch thread, and a watchdog that exits the worker as soon as
    its parent ``parent`` is gone (a killed run), instead of finishing its job as an orphan."""
    import threading

    import torch

    torch.set_num_threads(1)
    if parent is None:
        return

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="parent-watchdog", daemon=True).start()


def _prepare_job(args: tuple) -> list[dict[str, Any]]:
    """Prepare tasks that share a source scene, one after the other (so that they share its
    rendering, features and φ instead of racing for them)."""
    suite, tasks, methods, settings, layout = args
    return [prepare_task(suite, t, methods, settings, layout) for t in tasks]


def _trial_job(args: tuple) -> list[dict[str, Any]]:
    return run_trial(*args)


def _map(fn: Callable[[tuple], Any], jobs: Sequence[tuple], workers: int, done: Callable[[Any], None]) -> list[Any]:
    """``fn`` over ``jobs`` in ``workers`` spawned processes (in this one for 1), calling
    ``done`` with each result as it arrives; the first error is raised after the others
    finished.

    While the pool runs, SIGTERM has its default action (the CLI otherwise unwinds on it): this
    process ends at once instead of waiting for the running jobs, the workers notice and exit
    (:func:`_init_worker`), and the finished jobs' records are on disk for the resumed run."""
    out: list[Any] = []
    if workers <= 1:
        _init_worker()
        for job in jobs:
            out.append(fn(job))
            done(out[-1])
        return out
    import multiprocessing

    error: BaseException | None = None
    with signal_actions({signal.SIGTERM: signal.SIG_DFL}), ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                             initializer=_init_worker, initargs=(os.getpid(),)) as pool:
        futures = [pool.submit(fn, job) for job in jobs]
        for future in as_completed(futures):
            try:
                out.append(future.result())
            except BaseException as exc:  # noqa: BLE001 - re-raised below, after the pool drains
                error = error or exc
                continue
            done(out[-1])
    if error is not None:
        raise error
    return out


def _check_settings(layout: Layout, suite: Suite, settings: RunSettings) -> None:
    """Record the run's settings in the work directory, or refuse to mix other settings in."""
    path = layout.root / "run.json"
    mine = {"format": RUN_FORMAT, "settings": settings.model_dump(mode="json")}
    if path.is_file():
        try:
            theirs = json.loads(path.read_text())
            # settings added since that run compare at their defaults
            theirs["settings"] = RunSettings.model_validate(theirs.get("settings", {})).model_dump(mode="json")
        except (json.JSONDecodeError, ValueError, TypeError, AttributeError):
            raise InputError(path, "malformed run record (delete the work directory to start over)") from None
        if theirs != mine:
            raise InputError(path, "this output directory holds a run with other settings; use another --out")
        return
    from sparsedff.atomic import write_bytes

    write_bytes(path, (json.dumps(mine, indent=1) + "\n").encode())


def collect(suite: Suite, methods: Sequence[str], layout: Layout) -> list[dict[str, Any]]:
    """The trial records of every (task, trial, method) found in the work directory."""
    records = []
    for task in suite.tasks:
        for trial in range(task.trials):
            for method in methods:
                path = layout.record(task.name, trial, method)
                if path.is_file():
                    records.append(json.loads(path.read_text()))
    return records


def summarise(suite: Suite, methods: Sequence[str], records: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Rows of ``results.json``: per (task, method), the trials, successes, success rate,
    median transfer seconds, the trial seeds, the failure reasons and the paper's rate."""
    rows = []
    for task in suite.tasks:
        for method in methods:
            rs = sorted((r for r in records if r["task"] == task.name and r["method"] == method), key=lambda r: r["trial"])
            wins = sum(bool(r["success"]) for r in rs)
            reasons: dict[str, int] = {}
            for r in rs:
                if not r["success"]:
                    reasons[r["reason"]] = reasons.get(r["reason"], 0) + 1
            times = [r["transfer_s"] for r in rs if r.get("transfer_s") is not None]
            rows.append({
                "task": task.name, "method": method, "trials": len(rs), "successes": wins,
                "success_rate": wins / len(rs) if rs else None,
                "median_transfer_s": float(np.median(times)) if times else None,
                "median_lift_m": float(np.median(lifts)) if (lifts := [r["lift_m"] for r in rs if r["lift_m"] is not None]) else None,
                "failures": reasons, "seeds": [r["seed"] for r in rs], "planned_trials": task.trials if applies(method, task) else 0,
                "paper_success_rate": task.paper.get(method),
                **_accuracy([r.get("pose_error") for r in rs]),
            })
    return rows


def _accuracy(errors: Sequence[Mapping[str, float] | None]) -> dict[str, Any]:
    """Medians of the trials' pose errors (same-object rigid tasks), and the fraction of trials
    within 2 cm and 15° of the truth (after the symmetry, where there is one)."""
    errs = [e for e in errors if e]
    if not errs:
        return {}
    out: dict[str, Any] = {k: float(np.median([e[k] for e in errs])) for k in errs[0]}
    sym = "_sym" if "wrist_m_sym" in errs[0] else ""
    out["within_2cm_15deg"] = float(np.mean([e[f"wrist_m{sym}"] <= 0.02 and e[f"wrist_deg{sym}"] <= 15 for e in errs]))
    return {f"pose_{k}": v for k, v in out.items()}


def _pct(rate: float | None) -> str:
    return "—" if rate is None else f"{100 * rate:.0f}"


def format_report(suite_name: str, tasks: Sequence[TaskSpec], methods: Sequence[str], rows: Sequence[Mapping[str, Any]],
                  command: str | None = None) -> str:
    """``report.md``: the paper-shaped table (rows = methods, columns = tasks) with the paper's
    real-robot rate in brackets, then per-task details."""
    by = {(r["task"], r["method"]): r for r in rows}
    lines = [f"# Benchmark `{suite_name}`", ""]
    if command:
        lines += [f"Reproduce: `{command}`", ""]
    lines += ["Success rate in % over the trials in simulation; the paper's real-robot rate in brackets.", ""]
    head = ["method", *[t.name for t in tasks], "mean"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for m in methods:
        cells, rates = [m], []
        for t in tasks:
            r = by.get((t.name, m))
            if r is None or not r["trials"]:
                cells.append("—")
                continue
            rates.append(r["success_rate"])
            paper = r.get("paper_success_rate")
            partial = "" if r["trials"] == r["planned_trials"] else f" ({r['trials']}/{r['planned_trials']} trials)"
            cells.append(f"{_pct(r['success_rate'])}{'' if paper is None else f' [{_pct(paper)}]'}{partial}")
        cells.append(_pct(float(np.mean(rates))) if rates else "—")
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "## Details", "", "| task | method | successes | median transfer s | median lift cm | failures |",
              "|---|---|---|---|---|---|"]
    for t in tasks:
        for m in methods:
            r = by.get((t.name, m))
            if r is None or not r["trials"]:
                continue
            fails = ", ".join(f"{k} ×{v}" for k, v in sorted(r["failures"].items())) or "—"
            tt = "—" if r["median_transfer_s"] is None else f"{r['median_transfer_s']:.1f}"
            lift = "—" if r["median_lift_m"] is None else f"{100 * r['median_lift_m']:.1f}"
            lines.append(f"| {t.name} | {m} | {r['successes']}/{r['trials']} | {tt} | {lift} | {fails} |")
    acc = [(t, m, by[(t.name, m)]) for t in tasks for m in methods if by.get((t.name, m), {}).get("pose_wrist_m") is not None]
    if acc:
        lines += ["", "## Pose accuracy (same-object rigid tasks)", "",
                  "Median error of the transferred pose against the demo moved with the object; "
                  "for axisymmetric objects also after the best rotation about the axis (sym).", "",
                  "| task | method | wrist cm | wrist ° | fingertips cm | wrist cm (sym) | wrist ° (sym) | ≤ 2 cm & 15° |",
                  "|---|---|---|---|---|---|---|---|"]
        for t, m, r in acc:
            def c(key: str, scale: float = 1.0, digits: int = 1) -> str:
                return "—" if r.get(key) is None else f"{scale * r[key]:.{digits}f}"
            lines.append(f"| {t.name} | {m} | {c('pose_wrist_m', 100)} | {c('pose_wrist_deg', 1, 0)} | {c('pose_fingertip_m', 100)} | "
                         f"{c('pose_wrist_m_sym', 100)} | {c('pose_wrist_deg_sym', 1, 0)} | {_pct(r['pose_within_2cm_15deg'])} % |")
    return "\n".join(lines) + "\n"


def main_run(
    out: Path,
    suite: str | Path = "paper",
    methods: Sequence[str] | None = None,
    trials: int | None = None,
    tasks: Sequence[str] | None = None,
    workers: int = 1,
    settings: RunSettings | None = None,
    quiet: bool = False,
    command: str | None = None,
    html: bool = False,
) -> dict[str, Any]:
    """Everything ``sparsedff bench run`` does; returns the ``results.json`` content.

    Args:
        out: output directory (``results.json``, ``report.md``; the work in ``out/work``).
        suite: a built-in suite name or a suite YAML file.
        methods: benchmark methods (default all of :data:`METHODS`).
        trials: trials per task instead of the suite's (the first ``trials`` of each task's
            seeds, so a smaller run is a prefix of the full one).
        tasks: only these tasks of the suite.
        workers: parallel processes (tasks are prepared, then trials run, in parallel).
        settings: what every task and method shares (resolution, noise, iterations).
        quiet: no progress output (progress shows only on a TTY anyway).
        command: the command line to record in the report.
        html: also write ``report.html`` (table, chart against the paper, one pictured trial
            per task and method: its first failure, else its first trial).

    Raises:
        InputError: for an unknown suite, task or method, a bad suite file, non-positive
            trials or workers, or a work directory holding another run's settings.
    """
    from sparsedff.atomic import atomic_file

    settings = settings or RunSettings()
    loaded = load_suite(suite)
    methods = list(methods) if methods else list(METHODS)
    for m in methods:
        settings.fit_config(m)  # an unknown method or a bad --refine fails before anything is written
    if trials is not None and trials < 1:
        raise InputError("--trials", f"must be positive, got {trials}")
    if workers < 1:
        raise InputError("--workers", f"must be positive, got {workers}")
    chosen = loaded.tasks
    if tasks:
        known = {t.name for t in loaded.tasks}
        if unknown := [t for t in tasks if t not in known]:
            raise InputError("--tasks", f"unknown task(s) {', '.join(unknown)}; known: {', '.join(t.name for t in loaded.tasks)}")
        chosen = [t for t in loaded.tasks if t.name in set(tasks)]
    if trials is not None:
        chosen = [t.model_copy(update={"trials": trials}) for t in chosen]
    if settings.seed_offset:
        chosen = [t.model_copy(update={"seed": t.seed + settings.seed_offset}) for t in chosen]
    loaded = loaded.model_copy(update={"tasks": chosen})
    out = Path(out)
    claim_directory(out, RUN_OUTPUT)
    layout = Layout(out / "work")
    _check_settings(layout, loaded, settings)

    show = not quiet and sys.stderr.isatty()
    total = sum(t.trials for t in chosen)
    t0 = time.perf_counter()
    prepared: list[dict[str, Any]] = []
    finished = [len(collect(loaded, methods, layout)) // max(len(methods), 1)]

    def say(message: str) -> None:
        if show:
            print(f"\r\033[Kbench run · {message} · {time.perf_counter() - t0:.0f} s", end="", file=sys.stderr, flush=True)

    def prepared_group(records: list[dict[str, Any]]) -> None:
        prepared.extend(records)
        say(f"fitted {len(prepared)}/{len(chosen)} tasks")

    def trial_done(records: list[dict[str, Any]]) -> None:
        finished[0] += 1 if records else 0
        say(f"trials {min(finished[0], total)}/{total}")

    groups: dict[str, list[TaskSpec]] = {}
    for t in chosen:
        key = json.dumps(source_request(loaded, t, settings.width, settings.height).model_dump(mode="json"), sort_keys=True)
        groups.setdefault(key, []).append(t)
    _map(_prepare_job, [(loaded, g, methods, settings, layout) for g in groups.values()], workers, prepared_group)
    jobs = [(loaded, t, i, methods, settings, layout) for t in chosen for i in range(t.trials)
            if not all(layout.record(t.name, i, m).is_file() for m in methods if applies(m, t))]
    _map(_trial_job, jobs, workers, trial_done)
    if show:
        print(file=sys.stderr)

    records = collect(loaded, methods, layout)
    rows = summarise(loaded, methods, records)
    results = {
        "suite": loaded.suite, "rows": rows,
        "config": {"settings": settings.model_dump(mode="json"), "methods": {m: settings.fit_config(m).model_dump(mode="json") for m in methods},
                   "optimize": settings.optimize_config().model_dump(mode="json"),
                   "tasks": [t.model_dump(mode="json") for t in chosen], "workers": workers,
                   "wall_s": time.perf_counter() - t0, "prepared": sorted(prepared, key=lambda r: r["task"]),
                   "threads_per_worker": 1, "cpu_count": os.cpu_count()},
        "versions": software_versions(),
    }
    report = format_report(loaded.suite, chosen, methods, rows, command)
    with atomic_file(out / "results.json") as tmp:
        tmp.write_text(json.dumps(results, indent=1, allow_nan=False) + "\n")
    with atomic_file(out / "report.md") as tmp:
        tmp.write_text(report)
    if html:
        from sparsedff.viz.html import benchmark_html

        benchmark_html(results, out / "report.html", trial_gallery(records, layout))
    return results


def trial_gallery(records: Sequence[Mapping[str, Any]], layout: Layout, size: tuple[int, int] = (240, 180)) -> dict[str, Any]:
    """Caption → picture of one trial per (task, method): its first failure, else its first
    trial, re-run with pictures (the simulation is deterministic)."""
    from sparsedff.bench.corr import SceneCache
    from sparsedff.hand.pose import read_pose
    from sparsedff.sim.grasp import build_grasp_sim, render_trial
    from sparsedff.sim.tabletop import SceneRequest
    from sparsedff.sim.touch import render_touch

    chosen: dict[tuple[str, str], Mapping[str, Any]] = {}
    for r in sorted(records, key=lambda r: (r["task"], r["method"], r["success"], r["trial"])):
        chosen.setdefault((r["task"], r["method"]), r)
    cache = SceneCache(layout.cache)
    out = {}
    for (task, method), r in chosen.items():
        request = SceneRequest.model_validate(r["target"])
        entry = cache.scene(request, masks=not has_clutter(request))
        gt = json.loads((entry.eval_dir / "gt.json").read_text())
        pose, _ = read_pose(layout.trial_dir(task, r["trial"]) / f"{method}.pose.json")
        part = (r.get("touch") or {}).get("part")
        if part is None:
            outcome, image = render_trial(build_grasp_sim(gt), pose, size=size)
            verdict = f"{'success' if outcome.success else outcome.reason}, lift {100 * outcome.lift_m:.1f} cm"
        else:
            touch, image = render_touch(build_grasp_sim(gt), pose, part, size=size)
            verdict = "success" if touch.success else f"{touch.reason} {', '.join(touch.elsewhere)}".rstrip()
        out[f"{task} · {method} · trial {r['trial']}: {verdict}"] = image
    return out

