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
:class:`sparsedff.bench.cache.SceneCache`: the method reads ``scene/`` only (images, depth,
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
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from sparsedff.atomic import atomic_file, write_json
from sparsedff.bench.oracles import applies, oracle_field, oracle_pose
from sparsedff.bench.pose_error import pose_error, truth_pose
from sparsedff.bench.run_config import RUN_FORMAT, RUN_OUTPUT, Layout, RunScope, RunSettings
from sparsedff.bench.run_report import collect, format_report, summarise, trial_gallery
from sparsedff.bench.suite import Suite, TaskSpec, has_clutter, load_suite, source_request, target_request
from sparsedff.errors import InputError
from sparsedff.interrupt import signal_actions
from sparsedff.methods import METHODS
from sparsedff.outputs import claim_directory
from sparsedff.validation import option_error
from sparsedff.versions import software_versions


def _demo_pose(suite: Suite, task: TaskSpec, gt: dict[str, Any], request: Any, layout: Layout, hand: Any) -> tuple[Any, str]:
    """The task's demo for ``hand`` on its source scene and where it came from (``file``,
    ``stored``, ``searched``); a searched demo is kept in the work directory."""
    from sparsedff.hand.pose import read_pose
    from sparsedff.sim.demo_search import synthesize_demo
    from sparsedff.sim.demo_store import DEMO_OBJECTS, TOUCH_DEMOS, canonical_source_request, demo_path, stored_demo
    from sparsedff.sim.touch_demo import synthesize_touch_demo

    if task.demo.pose is not None:
        return read_pose(suite.resolve(task.demo.pose), hand)[0], "file"
    same = ("width", "height", "depth_noise_m", "seed")
    stored = task.demo.object in DEMO_OBJECTS if task.part is None else (task.demo.object, task.part) in TOUCH_DEMOS
    stored = stored and demo_path(task.demo.object, task.part, hand.name).is_file()
    if stored and request.model_dump(exclude=set(same)) == canonical_source_request(
        task.demo.object
    ).model_dump(exclude=set(same)):
        return stored_demo(task.demo.object, hand, task.part), "stored"
    path = layout.demo(task.name)
    if path.is_file():
        return read_pose(path, hand)[0], "searched"
    demo = (synthesize_demo(gt, seed=task.seed, hand=hand) if task.part is None
            else synthesize_touch_demo(gt, task.part, seed=task.seed, hand=hand))
    demo.write(path)
    return demo, "searched"


def prepare_task(suite: Suite, task: TaskSpec, methods: Sequence[str], settings: RunSettings, layout: Layout) -> dict[str, Any]:
    """Render the source, take the demo and fit every method (skipping models already saved).

    Returns a record: the demo's origin and, per method, the fit seconds (``None`` if cached).
    """
    from sparsedff.bench.cache import SceneCache
    from sparsedff.hand.hands import load_hand
    from sparsedff.model import save_model
    from sparsedff.pipeline import fit_features

    cache = SceneCache(layout.cache)
    request = source_request(suite, task, settings.width, settings.height)
    entry = cache.scene(request, masks=not has_clutter(request))
    gt = entry.ground_truth()
    hand = load_hand(settings.hand)
    demo, origin = _demo_pose(suite, task, gt, request, layout, hand)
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
        model.info["hand"] = hand.record()
        save_model(model, out)
        fit_s[method] = time.perf_counter() - t
    return {"task": task.name, "demo": origin, "fit_s": fit_s}


_MODELS: dict[Path, Any] = {}


def _model(path: Path) -> Any:
    from sparsedff.model import load_model

    if path not in _MODELS:
        _MODELS[path] = load_model(path)
    return _MODELS[path]


def run_bench_trial(
    suite: Suite, task: TaskSpec, trial: int, methods: Sequence[str], settings: RunSettings, layout: Layout
) -> list[dict[str, Any]]:
    """One target scene, every method not yet finished on it: transfer, execute, record.

    Returns the records written now (finished ones are skipped).
    """
    from sparsedff.bench.cache import SceneCache
    from sparsedff.grasp_transfer import transfer_features
    from sparsedff.hand.hands import load_hand
    from sparsedff.pipeline import apply_features
    from sparsedff.sim.grasp import execute_grasp
    from sparsedff.sim.touch import execute_touch

    todo = [m for m in methods if applies(m, task) and not layout.record(task.name, trial, m).is_file()]
    if not todo:
        return []
    cache = SceneCache(layout.cache)
    request = target_request(suite, task, trial, settings.width, settings.height, settings.depth_noise_m)
    t = time.perf_counter()
    entry = cache.scene(request, masks=not has_clutter(request), perturbation=settings.sensor)
    render_s = time.perf_counter() - t
    gt = entry.ground_truth()
    src_request = source_request(suite, task, settings.width, settings.height)
    source = cache.scene(src_request, masks=not has_clutter(src_request))
    source_gt = source.ground_truth()
    hand = load_hand(settings.hand)
    records = []
    extraction_s: dict[str, float] = {}
    for method in todo:
        folder = layout.trial_dir(task.name, trial)
        if method == "oracle-pose":
            demo, _ = _demo_pose(suite, task, source_gt, src_request, layout, hand)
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
        truth = truth_pose(task, demo, source_gt, gt)
        accuracy = None if truth is None else pose_error(hand, pose, truth[0], truth[1])
        if task.part is None:
            outcome = execute_grasp(gt, pose, hand=hand, out=out)
            executed = {"lift_m": outcome.lift_m, "slip_m": outcome.slip_m}
        else:
            touch = execute_touch(gt, pose, task.part, settings.touch, hand=hand, out=out)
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
        write_json(layout.record(task.name, trial, method), record)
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
    return run_bench_trial(*args)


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
    settings = settings or RunSettings()
    loaded = load_suite(suite)
    methods = list(methods) if methods else list(METHODS)
    for m in methods:
        settings.fit_config(m)  # an unknown method or a bad --refine fails before anything is written
    try:
        RunScope(trials=trials, workers=workers)
    except ValidationError as exc:
        raise option_error(exc) from None
    loaded = loaded.model_copy(update={"tasks": select_tasks(loaded, tasks, trials, settings.seed_offset)})
    out = Path(out)
    claim_directory(out, RUN_OUTPUT)
    layout = Layout(out / "work")
    _check_settings(layout, loaded, settings)
    t0 = time.perf_counter()
    prepared = _execute(loaded, methods, settings, layout, workers, show=not quiet and sys.stderr.isatty())
    records = collect(loaded, methods, layout)
    rows = summarise(loaded, methods, records)
    results = {
        "suite": loaded.suite, "rows": rows,
        "config": {"settings": settings.model_dump(mode="json"), "methods": {m: settings.fit_config(m).model_dump(mode="json") for m in methods},
                   "optimize": settings.optimize_config().model_dump(mode="json"),
                   "tasks": [t.model_dump(mode="json") for t in loaded.tasks], "workers": workers,
                   "wall_s": time.perf_counter() - t0, "prepared": sorted(prepared, key=lambda r: r["task"]),
                   "threads_per_worker": 1, "cpu_count": os.cpu_count()},
        "versions": software_versions(),
    }
    _write_results(out, results, format_report(loaded.suite, loaded.tasks, methods, rows, command),
                   (lambda: trial_gallery(records, layout)) if html else None)
    return results


def select_tasks(suite: Suite, tasks: Sequence[str] | None, trials: int | None, seed_offset: int) -> list[TaskSpec]:
    """The suite's tasks a run does: only ``tasks`` (all if ``None``), ``trials`` trials each
    (the suite's if ``None``), every seed moved by ``seed_offset``.

    Raises:
        InputError: for an unknown task name.
    """
    chosen = suite.tasks
    if tasks:
        known = {t.name for t in suite.tasks}
        if unknown := [t for t in tasks if t not in known]:
            raise InputError("--tasks", f"unknown task(s) {', '.join(unknown)}; known: {', '.join(t.name for t in suite.tasks)}")
        chosen = [t for t in suite.tasks if t.name in set(tasks)]
    if trials is not None:
        chosen = [t.model_copy(update={"trials": trials}) for t in chosen]
    if seed_offset:
        chosen = [t.model_copy(update={"seed": t.seed + seed_offset}) for t in chosen]
    return chosen


def _execute(suite: Suite, methods: Sequence[str], settings: RunSettings, layout: Layout, workers: int,
             show: bool) -> list[dict[str, Any]]:
    """Prepare every task (grouped by source scene) and run every unfinished trial, with a
    progress line on stderr when ``show``; returns the preparation records."""
    chosen = suite.tasks
    total = sum(t.trials for t in chosen)
    t0 = time.perf_counter()
    prepared: list[dict[str, Any]] = []
    finished = [len(collect(suite, methods, layout)) // max(len(methods), 1)]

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
        key = json.dumps(source_request(suite, t, settings.width, settings.height).model_dump(mode="json"), sort_keys=True)
        groups.setdefault(key, []).append(t)
    _map(_prepare_job, [(suite, g, methods, settings, layout) for g in groups.values()], workers, prepared_group)
    jobs = [(suite, t, i, methods, settings, layout) for t in chosen for i in range(t.trials)
            if not all(layout.record(t.name, i, m).is_file() for m in methods if applies(m, t))]
    _map(_trial_job, jobs, workers, trial_done)
    if show:
        print(file=sys.stderr)
    return prepared


def _write_results(out: Path, results: dict[str, Any], report: str, gallery: Callable[[], dict[str, Any]] | None) -> None:
    """``results.json``, ``report.md`` and (given a way to picture the trials) ``report.html``,
    each atomically, in that order."""
    write_json(out / "results.json", results)
    with atomic_file(out / "report.md") as tmp:
        tmp.write_text(report)
    if gallery is not None:
        from sparsedff.viz.html import benchmark_html

        benchmark_html(results, out / "report.html", gallery())
