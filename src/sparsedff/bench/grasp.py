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

**Where the jobs run** (:mod:`sparsedff.bench.executor`): this machine's processes
(``--executor local``) or a Ray cluster (``--executor ray``, with workers that share no files
with this process: :mod:`sparsedff.bench.grasp_remote`); the results are the same.

**Resumable.** Each finished (task, trial, method) writes ``trials/<task>/<trial>/<method>.json``
atomically, last; a rerun with the same ``--out`` skips finished ones and recomputes nothing
(fitted models and scenes are cached too). A run with other settings than the directory's
refuses to mix them.

Output: ``OUT/results.json`` and ``OUT/report.md`` (DESIGN §3.6), both atomic; the work lives
in ``OUT/work/``. ``OUT`` must be new, empty or an earlier run holding nothing else
(:data:`RUN_OUTPUT`); anything else is refused before the run starts.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from sparsedff.atomic import atomic_file, write_json
from sparsedff.bench.executor import Executor, make_executor
from sparsedff.bench.grasp_trial import prepare_or_fail, run_bench_trial
from sparsedff.bench.oracles import applies
from sparsedff.bench.progress import RunProgress
from sparsedff.bench.run_config import RUN_FORMAT, RUN_OUTPUT, Layout, RunScope, RunSettings
from sparsedff.bench.run_report import collect, format_report, mark_failed, summarise, trial_gallery, unprepared
from sparsedff.bench.suite import Suite, TaskSpec, load_suite, source_request
from sparsedff.errors import InputError
from sparsedff.methods import METHODS
from sparsedff.outputs import claim_directory
from sparsedff.validation import option_error
from sparsedff.versions import software_versions


def _prepare_job(suite: Suite, tasks: Sequence[TaskSpec], methods: Sequence[str], settings: RunSettings,
                 layout: Layout, search_workers: int = 1) -> list[dict[str, Any]]:
    """Prepare tasks that share a source scene, one after the other (so that they share its
    rendering, its demo search (in ``search_workers`` processes), features and φ instead of
    racing for them)."""
    return [prepare_or_fail(suite, t, methods, settings, layout, search_workers) for t in tasks]


def _trial_job(suite: Suite, task: TaskSpec, trial: int, methods: Sequence[str], settings: RunSettings,
               layout: Layout) -> list[dict[str, Any]]:
    return run_bench_trial(suite, task, trial, methods, settings, layout)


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
    executor: str = "local",
    ray_address: str | None = None,
) -> dict[str, Any]:
    """Everything ``sparsedff bench run`` does; returns the ``results.json`` content.

    Args:
        out: output directory (``results.json``, ``report.md``; the work in ``out/work``).
        suite: a built-in suite name or a suite YAML file.
        methods: benchmark methods (default all of :data:`METHODS`).
        trials: trials per task instead of the suite's (the first ``trials`` of each task's
            seeds, so a smaller run is a prefix of the full one).
        tasks: only these tasks of the suite.
        workers: parallel processes (tasks are prepared, then trials run, in parallel); with
            ``executor="ray"`` and no address, the CPUs of the local Ray instance.
        settings: what every task and method shares (resolution, noise, iterations).
        quiet: no progress output (progress shows only on a TTY anyway).
        command: the command line to record in the report.
        html: also write ``report.html`` (table, chart against the paper, one pictured trial
            per task and method: its first failure, else its first trial).
        executor: ``local`` (this machine's processes) or ``ray`` (a Ray cluster; the results
            are the same: :mod:`sparsedff.bench.executor`).
        ray_address: the Ray cluster to join (default ``$RAY_ADDRESS``, else a local instance).

    A task that cannot be prepared (no demo found on its source, a file that cannot be read)
    does not stop the run: it is recorded with its reason in ``results.json``
    (``failed_tasks``, and ``error`` in its rows) and ``report.md``, and has no trials.

    Raises:
        InputError: for an unknown suite, task or method, a bad suite file, non-positive
            trials or workers, a work directory holding another run's settings, or a Ray
            cluster that cannot be used.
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
    t0 = time.perf_counter()
    pool = make_executor(executor, workers, ray_address)  # a cluster that cannot be used fails before OUT is touched
    try:
        claim_directory(out, RUN_OUTPUT)
        layout = Layout(out / "work")
        _check_settings(layout, loaded, settings)
        prepared = _execute(loaded, methods, settings, layout, pool, show=not quiet and sys.stderr.isatty())
        cpus, stats = pool.cpus(), dataclasses.asdict(pool.stats)
    finally:
        pool.close()
    records = collect(loaded, methods, layout)
    rows = summarise(loaded, methods, records)
    failed = mark_failed(rows, prepared)
    results = {
        "suite": loaded.suite, "rows": rows, "failed_tasks": failed,
        "config": {"settings": settings.model_dump(mode="json"), "methods": {m: settings.fit_config(m).model_dump(mode="json") for m in methods},
                   "optimize": settings.optimize_config().model_dump(mode="json"),
                   "tasks": [t.model_dump(mode="json") for t in loaded.tasks], "workers": workers,
                   "executor": executor, "executor_cpus": cpus, "executor_stats": stats,
                   "wall_s": time.perf_counter() - t0, "prepared": sorted(prepared, key=lambda r: r["task"]),
                   "threads_per_worker": 1, "cpu_count": os.cpu_count()},
        "versions": software_versions(),
    }
    _write_results(out, results, format_report(loaded.suite, loaded.tasks, methods, rows, command, failed),
                   records, layout, html=html, videos=settings.videos)
    return results


def _copy_videos(out: Path, records: Sequence[dict[str, Any]], layout: Layout) -> dict[tuple[str, int, str], str]:
    """Each trial's video (``--videos``) as ``OUT/videos/<task>/<trial>-<method>.mp4`` and its
    final frame, the outcome written on it, as ``….png`` beside it, each atomically. Returns the
    videos' paths relative to ``out`` by (task, trial, method)."""
    import shutil

    from sparsedff.sim.video import final_frame
    from sparsedff.viz.render import save_png

    copied = {}
    for r in records:
        video = layout.video(r["task"], r["trial"], r["method"])
        if video.is_file():
            name = Path("videos") / r["task"] / f"{r['trial']:03d}-{r['method']}.mp4"
            target = out / name
            target.parent.mkdir(parents=True, exist_ok=True)
            with atomic_file(target) as tmp:
                shutil.copyfile(video, tmp)
            save_png(final_frame(video), target.with_suffix(".png"))
            copied[(r["task"], r["trial"], r["method"])] = name.as_posix()
    return copied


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


def _execute(suite: Suite, methods: Sequence[str], settings: RunSettings, layout: Layout, pool: Executor,
             show: bool) -> list[dict[str, Any]]:
    """Prepare every task (grouped by source scene) and run every unfinished trial on
    ``pool``, with progress on stderr when ``show``; returns the preparation records."""
    chosen = suite.tasks
    total = sum(t.trials for t in chosen)
    prepared: list[dict[str, Any]] = []
    groups: dict[str, list[TaskSpec]] = {}
    for t in chosen:
        key = json.dumps(source_request(suite, t, settings.width, settings.height).model_dump(mode="json"), sort_keys=True)
        groups.setdefault(key, []).append(t)
    trials = [(t, i, [m for m in methods if applies(m, t) and not layout.finished(t.name, i, m)])
              for t in chosen for i in range(t.trials)]
    trials = [job for job in trials if job[2]]
    progress = RunProgress(show, len(chosen), total, total - len(trials), pool.cpus(), pool.name)
    try:
        if pool.shared_filesystem:
            # a demo search judges its candidates on the run's processes (the same demo on any number)
            pool.map(_prepare_job, [(suite, g, methods, settings, layout, pool.cpus()) for g in groups.values()],
                     lambda _job, records: (prepared.extend(records), progress.prepared(records)))
            failed = unprepared(prepared)  # a task that could not be prepared has no trials
            pool.map(_trial_job, [(suite, t, i, methods, settings, layout) for t, i, _ in trials if t.name not in failed],
                     lambda _job, records: progress.trial(records))
        else:
            from sparsedff.bench.grasp_remote import execute_remote

            execute_remote(suite, methods, settings, layout, pool, list(groups.values()), trials, prepared, progress)
    finally:
        progress.close()
    return prepared


def _write_results(out: Path, results: dict[str, Any], report: str, records: Sequence[dict[str, Any]], layout: Layout,
                   html: bool, videos: bool) -> None:
    """``results.json``, ``report.md``, with ``videos`` the trials' videos and final frames under
    ``OUT/videos`` (:func:`_copy_videos`), and with ``html`` ``report.html`` (the table, a
    pictured trial per task and method, every trial's outcome with links to its video and
    picture), each file atomically, in that order."""
    write_json(out / "results.json", results)
    with atomic_file(out / "report.md") as tmp:
        tmp.write_text(report)
    copied = _copy_videos(out, records, layout) if videos else {}
    if html:
        from sparsedff.viz.html import benchmark_html, trial_rows

        benchmark_html(results, out / "report.html", trial_gallery(records, layout), trial_rows(records, copied))
