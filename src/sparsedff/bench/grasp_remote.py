"""``bench run`` on workers that share no filesystem with the driver (``--executor ray``;
:mod:`sparsedff.bench.remote` says what travels).

The driver ships, through the object store, the suite's user files (meshes, demo poses) once,
each preparation job the demos it already has, and each trial job its task's demo and fitted
models (once per task; a worker's node keeps one copy). A worker works in its own directories
with the ordinary :func:`~sparsedff.bench.grasp.prepare_task` and
:func:`~sparsedff.bench.grasp.run_bench_trial` and returns the files they wrote, their paths
translated to the driver's; the driver writes them under ``OUT/work`` (models renamed into
place whole, a trial's record last), so the work directory is the one ``--executor local``
writes, and either executor resumes the other's run.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from sparsedff.atomic import write_json
from sparsedff.bench import remote
from sparsedff.bench.executor import Executor
from sparsedff.bench.grasp_trial import prepare_or_fail, run_bench_trial
from sparsedff.bench.progress import RunProgress
from sparsedff.bench.run_config import WORKER_FAILED, Layout, RunSettings
from sparsedff.bench.run_report import unprepared
from sparsedff.bench.suite import Suite, TaskSpec, target_request


@contextmanager
def _worker_layout(driver_root: str, tasks_root: Path | None = None) -> Iterator[tuple[Layout, dict[str, str]]]:
    """A job's layout on a worker that shares no files with the driver: its own directory for
    what it writes, the node's scene cache and (given) the node's copy of the tasks' files;
    with the mapping of those directories to the driver's (:func:`~sparsedff.bench.remote.translate_paths`).
    The job's directory is removed afterwards."""
    base = remote.worker_dir()
    (base / "jobs").mkdir(parents=True, exist_ok=True)
    root = Path(tempfile.mkdtemp(prefix="job-", dir=base / "jobs"))
    layout = Layout(root, cache_root=base / "cache", tasks_root=tasks_root)
    mapping = {str(root): driver_root, str(layout.cache): str(Path(driver_root) / "cache")}
    if tasks_root is not None:
        mapping[str(tasks_root)] = str(Path(driver_root) / "tasks")
    try:
        yield layout, mapping
    finally:
        shutil.rmtree(root, ignore_errors=True)


def _prepare_remote(suite: Suite, tasks: Sequence[TaskSpec], todo: dict[str, list[str]], settings: RunSettings,
                    demos: dict[str, bytes], user: dict[str, remote.Bundle], driver_root: str) -> list[tuple[dict[str, Any], remote.Bundle]]:
    """:func:`~sparsedff.bench.grasp._prepare_job` on a worker without the driver's files: ``todo`` names the methods
    still to fit per task, ``demos`` the searched demos the driver has; returns per task the
    preparation record and the task's files (its demo and the models fitted now)."""
    remote.install_user_files(user)
    out = []
    with _worker_layout(driver_root) as (layout, mapping):
        for task in tasks:
            if task.name in demos:
                remote.write_tree(layout.task_dir(task.name), {"demo.json": demos[task.name]})
            record = prepare_or_fail(suite, task, todo[task.name], settings, layout)
            out.append((record, remote.translate_paths(remote.read_tree(layout.task_dir(task.name)), mapping)))
    return out


def _trial_remote(suite: Suite, task: TaskSpec, trial: int, methods: Sequence[str], settings: RunSettings,
                  task_files: remote.Bundle, user: dict[str, remote.Bundle], driver_root: str) -> remote.Bundle:
    """:func:`run_bench_trial` on a worker without the driver's files: ``task_files`` are the
    task's demo and models (``<task>/…``), kept once per node; returns the trial's files."""
    remote.install_user_files(user)
    tasks_root = remote.materialise(remote.worker_dir() / "tasks", task_files)
    with _worker_layout(driver_root, tasks_root) as (layout, mapping):
        run_bench_trial(suite, task, trial, methods, settings, layout)
        return remote.translate_paths(remote.read_tree(layout.trial_dir(task.name, trial)), mapping)


def _suite_files(suite: Suite) -> list[str]:
    """The files on this machine that a suite's tasks read (mesh objects and demo poses, as
    the scene requests and the demo name them; library names among them are skipped later)."""
    return [suite.resolve(name) for task in suite.tasks
            for name in (task.demo.object, task.target.object, task.demo.pose) if name is not None]


def _write_task_files(layout: Layout, task: str, files: remote.Bundle) -> None:
    """A worker's task files under ``OUT/work``: its demo (if new) and each fitted model
    directory whole (written beside, then renamed into place)."""
    folder = layout.task_dir(task)
    models: dict[str, remote.Bundle] = {}
    for name, data in files.items():
        parts = name.split("/")
        if parts[0] == "models" and len(parts) > 2:
            models.setdefault(parts[1], {})["/".join(parts[2:])] = data
        elif not (folder / name).is_file():
            remote.write_tree(folder, {name: data})
    for method, bundle in models.items():
        target = layout.model_dir(task, method)
        if (target / "config.json").is_file():
            continue
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{method}.partial-", dir=target.parent))
        try:
            remote.write_tree(tmp, bundle)
            shutil.rmtree(target, ignore_errors=True)
            os.rename(tmp, target)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)


def _write_trial_files(layout: Layout, task: str, trial: int, files: remote.Bundle, methods: Sequence[str]) -> list[dict[str, Any]]:
    """A worker's trial files under ``OUT/work``, the records last (a record marks its trial
    finished); returns the records."""
    records = {f"{m}.json" for m in methods}
    folder = layout.trial_dir(task, trial)
    remote.write_tree(folder, {k: v for k, v in files.items() if k not in records})
    remote.write_tree(folder, {k: v for k, v in files.items() if k in records})
    return [json.loads(v) for k, v in files.items() if k in records]


def _failed_records(suite: Suite, task: TaskSpec, trial: int, methods: Sequence[str], settings: RunSettings,
                    error: str) -> list[dict[str, Any]]:
    """The records of a trial whose worker died on every attempt: reason ``worker-failed``."""
    request = target_request(suite, task, trial, settings.width, settings.height, settings.depth_noise_m)
    return [{"task": task.name, "trial": trial, "method": m, "success": False, "reason": WORKER_FAILED, "error": error,
             "lift_m": None, "slip_m": None, "initial_penetration_m": None, "transfer_s": None, "timing_s": None,
             "grasp_s": None, "energy": {}, "target": request.model_dump(mode="json"), "render_s": None,
             "seed": [task.seed, trial], "pose_error": None} for m in methods]


def execute_remote(suite: Suite, methods: Sequence[str], settings: RunSettings, layout: Layout, pool: Executor,
                   groups: list[list[TaskSpec]], trials: list[tuple[TaskSpec, int, list[str]]],
                   prepared: list[dict[str, Any]], progress: RunProgress) -> None:
    """:func:`~sparsedff.bench.grasp._execute` on workers that share no files with the driver: they get the suite's
    user files, the demos and the fitted models as bytes and return theirs; only this process
    writes under ``OUT/work``."""
    root = str(layout.root)
    user = pool.put(remote.user_files(_suite_files(suite)))
    jobs = []
    for group in groups:
        todo = {t.name: [m for m in methods if not (layout.model_dir(t.name, m) / "config.json").is_file()] for t in group}
        demos = {t.name: layout.demo(t.name).read_bytes() for t in group if layout.demo(t.name).is_file()}
        jobs.append((suite, group, todo, settings, demos, user, root))

    def prepared_group(job: tuple, results: list[tuple[dict[str, Any], remote.Bundle]]) -> None:
        records = []
        for task, (record, files) in zip(job[1], results, strict=True):
            _write_task_files(layout, task.name, files)
            if not record.get("error"):  # as the local pool records it: every method fitted, None if fitted before
                record = {**record, "fit_s": {m: record["fit_s"].get(m) for m in methods if m != "oracle-pose"}}
            records.append(record)
        prepared.extend(records)
        progress.prepared(records)

    def prepare_failed(job: tuple, error: str) -> None:
        """A group whose worker was lost on every attempt: its tasks could not be prepared (the
        run goes on; a resumed run tries them again)."""
        records = [{"task": t.name, "demo": None, "fit_s": {}, "error": f"its worker was lost on every attempt ({error})"}
                   for t in job[1]]
        prepared.extend(records)
        progress.prepared(records)

    pool.map(_prepare_remote, jobs, prepared_group, prepare_failed, log=progress.line)
    failed = unprepared(prepared)  # a task that could not be prepared has no trials
    trials = [job for job in trials if job[0].name not in failed]
    task_files = {t.name: pool.put({f"{t.name}/{k}": v for k, v in remote.read_tree(layout.task_dir(t.name)).items()})
                  for g in groups for t in g if t.name not in failed}

    def trial_done(job: tuple, files: remote.Bundle) -> None:
        progress.trial(_write_trial_files(layout, job[1].name, job[2], files, job[3]))

    def trial_failed(job: tuple, error: str) -> None:
        _, task, trial, todo = job[:4]
        records = _failed_records(suite, task, trial, todo, settings, error)
        for r in records:
            write_json(layout.record(task.name, trial, r["method"]), r)
        progress.trial(records)

    pool.map(_trial_remote, [(suite, t, i, todo, settings, task_files[t.name], user, root) for t, i, todo in trials],
             trial_done, trial_failed, log=progress.line)
