"""``bench run --executor ray`` on a local Ray instance: the same results as the local pool
(also with a user's mesh, and resuming the other executor's run), a worker killed for real
costs a retry, a job whose worker always dies is recorded ``worker-failed`` and redone on
resume, Ctrl-C cancels the outstanding jobs, and bad input is one line."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")

from sparsedff.bench import grasp as G  # noqa: E402
from sparsedff.bench import remote  # noqa: E402
from sparsedff.bench.executor import RayExecutor, connect_ray  # noqa: E402
from sparsedff.bench.run_config import WORKER_FAILED, Layout  # noqa: E402
from sparsedff.cli import main  # noqa: E402
from ray_helpers import TINY, rows, run_with_fault, same, strip_times, trial_files, write_suite  # noqa: E402

@pytest.fixture(scope="module")
def ray_instance():
    """One local instance for the module (``main_run`` uses an initialised one as it is)."""
    threads = os.environ.get("OMP_NUM_THREADS") or str(os.cpu_count())  # as connect_ray starts one
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False,
             runtime_env={"env_vars": {"MUJOCO_GL": "egl", "OMP_NUM_THREADS": threads}})
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def suite_path(tmp_path_factory) -> Path:
    """The tiny suite, in one directory for every run (its mesh path is in the records)."""
    return write_suite(tmp_path_factory.mktemp("suite"))


@pytest.fixture(scope="module")
def local_run(tmp_path_factory, suite_path):
    """The reference: the tiny suite on two local worker processes."""
    tmp = tmp_path_factory.mktemp("local")
    results = G.main_run(tmp / "run", suite_path, ["sparsedff", "dff"], workers=2, settings=TINY, quiet=True)
    return tmp / "run", results


@pytest.mark.slow
def test_ray_writes_the_same_results_as_the_local_pool(ray_instance, local_run, suite_path, tmp_path):
    path = suite_path
    out = tmp_path / "run"
    results = G.main_run(out, path, ["sparsedff", "dff"], workers=2, settings=TINY, quiet=True, executor="ray")
    assert results["config"]["executor"] == "ray" and results["config"]["executor_cpus"] == 2
    assert rows(results) == rows(local_run[1])
    same(trial_files(out), trial_files(local_run[0]))
    assert sum(r["successes"] for r in results["rows"]) > 0, "the comparison is of runs that did something"
    # the driver alone wrote OUT: no worker directory inside it, the models renamed into place whole
    assert not list(out.rglob(".partial*")) and (out / "work" / "tasks" / "mesh" / "models" / "sparsedff" / "config.json").is_file()
    assert {p["task"]: p["demo"] for p in results["config"]["prepared"]}["mesh"] == "file"


@pytest.mark.slow
@pytest.mark.parametrize("first,then", [("ray", "local"), ("local", "ray")])
def test_either_executor_resumes_the_others_run(ray_instance, local_run, suite_path, tmp_path, first, then):
    out = tmp_path / "run"
    G.main_run(out, suite_path, ["sparsedff", "dff"], trials=1, workers=2, settings=TINY, quiet=True, executor=first)
    results = G.main_run(out, suite_path, ["sparsedff", "dff"], workers=2, settings=TINY, quiet=True, executor=then)
    assert rows(results) == rows(local_run[1])
    same(trial_files(out), trial_files(local_run[0]))


@pytest.mark.slow
def test_ctrl_c_on_the_driver_stops_the_run_and_leaves_it_resumable(ray_instance, local_run, suite_path, tmp_path):
    import subprocess
    import sys

    out = tmp_path / "run"
    args = [sys.executable, "-m", "sparsedff.cli", "bench", "run", "--suite", str(suite_path), "--methods", "sparsedff,dff",
            "--workers", "2", "--width", "160", "--height", "120", "--fit-iterations", "20", "--restarts", "2",
            "--iterations", "4", "--executor", "ray", "--out", str(out), "--quiet"]
    proc = subprocess.Popen(args, env={**os.environ, "MUJOCO_GL": "egl"}, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 180
    while time.time() < deadline and proc.poll() is None and not list((out / "work" / "tasks").glob("*/models/dff/config.json")):
        time.sleep(0.1)  # until the preparation is written: every trial is still to run
    assert proc.poll() is None, "the run ended before it could be interrupted"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert not (out / "results.json").exists()
    results = G.main_run(out, suite_path, ["sparsedff", "dff"], workers=2, settings=TINY, quiet=True, executor="ray")
    assert rows(results) == rows(local_run[1])
    same(trial_files(out), trial_files(local_run[0]))


def _busy_workers() -> list[int]:
    """Pids of Ray workers executing a job right now (Ray titles them ``ray::<function>``)."""
    import psutil

    pids = []
    for proc in psutil.process_iter(["cmdline"]):
        cmd = " ".join(proc.info["cmdline"] or [])
        if cmd.startswith("ray::_ray_job"):
            pids.append(proc.pid)
    return pids


@pytest.mark.slow
def test_a_worker_killed_mid_trial_costs_a_retry_not_the_run(ray_instance, local_run, suite_path, tmp_path):
    path = suite_path
    out = tmp_path / "run"

    def kill_one_trial_worker() -> bool:
        if not list((out / "work" / "tasks").glob("*/models/dff/config.json")) or not (pids := _busy_workers()):
            return False
        os.kill(pids[0], signal.SIGKILL)
        return True

    results, killed = run_with_fault(out, path, kill_one_trial_worker)
    assert killed, "no worker was killed"
    assert rows(results) == rows(local_run[1]), "the killed job ran again and gave the same results"
    same(trial_files(out), trial_files(local_run[0]))


def _die(marker: str, always: bool) -> str:
    """A job that kills its own worker process (the first time only, unless ``always``)."""
    if always or not Path(marker).exists():
        Path(marker).write_text("died")
        os.kill(os.getpid(), signal.SIGKILL)
    return "survived"


def test_a_job_whose_worker_always_dies_goes_to_failed_after_its_retries(ray_instance, tmp_path):
    from ray import cloudpickle

    cloudpickle.register_pickle_by_value(__import__(__name__))
    pool = RayExecutor(retries=1)
    done, failed, lines = [], [], []
    jobs = [(str(tmp_path / "once"), False), (str(tmp_path / "always"), True)]
    pool.map(_die, jobs, lambda job, r: done.append((job, r)), lambda job, e: failed.append((job, e)), lines.append)
    assert done == [(jobs[0], "survived")]
    assert [j for j, _ in failed] == [jobs[1]] and "WorkerCrashedError" in failed[0][1]
    assert len(lines) == 2 and all("retrying, attempt 2 of 2" in line for line in lines), lines


def test_a_job_error_is_raised_after_the_others_and_not_retried(ray_instance, tmp_path):
    from sparsedff.errors import InputError

    seen = []
    with pytest.raises(InputError, match="negative"):
        RayExecutor().map(_square, [(2,), (-1,), (3,)], lambda job, r: seen.append(r))
    assert sorted(seen) == [4, 9]


def _square(x: int) -> int:
    from sparsedff.errors import InputError

    if x < 0:
        raise InputError("job", "negative")
    return x * x


def _slow(marker: str) -> None:
    time.sleep(4)
    Path(marker).write_text("finished")


def test_an_interrupted_driver_cancels_the_outstanding_jobs(ray_instance, tmp_path):
    from ray import cloudpickle

    cloudpickle.register_pickle_by_value(__import__(__name__))
    markers = [str(tmp_path / f"m{i}") for i in range(6)]

    def interrupt(_job, _result):
        raise KeyboardInterrupt

    t = time.time()
    with pytest.raises(KeyboardInterrupt):
        RayExecutor().map(_slow, [(m,) for m in markers], interrupt)
    assert time.time() - t < 10
    time.sleep(6)
    assert sum(Path(m).exists() for m in markers) <= 2, "jobs went on after the interrupt"


@pytest.mark.slow
def test_a_worker_failed_trial_is_recorded_and_redone_on_resume(local_run, suite_path, tmp_path):
    import shutil

    out = tmp_path / "run"
    shutil.copytree(local_run[0], out)
    layout = Layout(out / "work")
    suite = G.load_suite(suite_path)
    suite = suite.model_copy(update={"tasks": G.select_tasks(suite, None, None, 0)})
    task = next(t for t in suite.tasks if t.name == "other")
    from sparsedff.bench.grasp_remote import _failed_records

    for record in _failed_records(suite, task, 0, ["dff"], TINY, "WorkerCrashedError: killed"):
        G.write_json(layout.record("other", 0, "dff"), record)
    assert not layout.finished("other", 0, "dff")
    results = G.main_run(out, suite_path, ["sparsedff", "dff"], workers=1, settings=TINY, quiet=True)
    assert rows(results) == rows(local_run[1])


def test_worker_failed_records_summarise_and_report(tmp_path):
    from sparsedff.bench.run_report import format_report, summarise
    from sparsedff.bench.suite import load_suite

    suite = load_suite(write_suite(tmp_path))
    task = suite.tasks[1]
    from sparsedff.bench.grasp_remote import _failed_records

    records = _failed_records(suite, task, 0, ["sparsedff"], TINY, "NodeDiedError: gone")
    rows = summarise(suite.model_copy(update={"tasks": [task.model_copy(update={"trials": 1})]}), ["sparsedff"], records)
    assert rows[0]["successes"] == 0 and rows[0]["failures"] == {WORKER_FAILED: 1}
    assert WORKER_FAILED in format_report(suite.suite, [task], ["sparsedff"], rows, None)


def test_bundles_round_trip_and_paths_translate(tmp_path):
    (tmp_path / "a" / "b").mkdir(parents=True)
    (tmp_path / "a" / "b" / "x.json").write_text('{"p": "/w/job-1/trials/t", "q": "/w/cache/s"}')
    (tmp_path / "a" / "y.bin").write_bytes(b"\0\1")
    bundle = remote.read_tree(tmp_path / "a")
    assert bundle == {"b/x.json": b'{"p": "/w/job-1/trials/t", "q": "/w/cache/s"}', "y.bin": b"\0\1"}
    first = remote.materialise(tmp_path / "m", bundle)
    assert remote.materialise(tmp_path / "m", bundle) == first and remote.read_tree(first) == bundle
    moved = remote.translate_paths(bundle, {"/w/job-1": "/out/work", "/w/cache": "/out/work/cache"})
    assert json.loads(moved["b/x.json"]) == {"p": "/out/work/trials/t", "q": "/out/work/cache/s"} and moved["y.bin"] == b"\0\1"
    with pytest.raises(ValueError, match="leaves"):
        remote.write_tree(tmp_path / "z", {"../evil": b""})


def test_user_files_travel_with_their_materials(tmp_path):
    (tmp_path / "tex.png").write_bytes(b"png")
    (tmp_path / "m.mtl").write_text("newmtl a\nmap_Kd tex.png\n")
    (tmp_path / "o.obj").write_text("mtllib m.mtl\nv 0 0 0\n")
    shipped = remote.user_files([str(tmp_path / "o.obj"), "box1", str(tmp_path / "missing.obj")])
    assert list(shipped) == [str(tmp_path / "o.obj")]
    assert set(shipped[str(tmp_path / "o.obj")]) == {"o.obj", "m.mtl", "tex.png"}
    from sparsedff.shipped import local_path

    os.environ["SPARSEDFF_WORKER_DIR"] = str(tmp_path / "worker")
    try:
        remote.install_user_files(shipped)
    finally:
        del os.environ["SPARSEDFF_WORKER_DIR"]
    copy = Path(local_path(str(tmp_path / "o.obj")))
    assert copy != tmp_path / "o.obj" and copy.name == "o.obj" and (copy.parent / "tex.png").read_bytes() == b"png"


def test_a_bad_ray_address_is_one_line_and_writes_nothing(tmp_path, capsys):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed again: nothing listens there
    out = tmp_path / "run"
    code = main(["bench", "run", "--suite", "paper-rigid", "--executor", "ray", "--ray-address", f"127.0.0.1:{port}",
                 "--out", str(out), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("sparsedff: error: --ray-address: no Ray cluster answers at 127.0.0.1:")
    assert not out.exists()
    for args, message in ((["--ray-address", "nonsense:port"], "not HOST:PORT"), (["--executor", "dask"], "unknown executor"),
                          (["--executor", "local", "--ray-address", "127.0.0.1:1"], "only with --executor ray")):
        extra = args if "--executor" in args else ["--executor", "ray", *args]
        code = main(["bench", "run", "--suite", "paper-rigid", *extra, "--out", str(out), "--quiet"])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and message in err[0], err
    assert not out.exists()


def test_without_ray_installed_the_executor_says_what_to_do(tmp_path):
    import subprocess
    import sys

    code = ("import sys; sys.modules['ray'] = None; from sparsedff.cli import main; "
            f"sys.exit(main(['bench', 'run', '--suite', 'paper-rigid', '--executor', 'ray', '--out', {str(tmp_path / 'r')!r}, '--quiet']))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and proc.stderr.strip().splitlines() == [
        "sparsedff: error: --executor: ray is not installed; pip install 'sparsedff[ray]', or use --executor local"]
    assert not (tmp_path / "r").exists()


def test_connecting_to_an_initialised_instance_leaves_it_running(ray_instance):
    pool = connect_ray(None, 2)
    assert not pool.started and pool.cpus() == 2
    pool.close()
    assert ray.is_initialized()


@pytest.mark.slow
def test_bench_corr_gives_the_same_rows_on_ray_as_on_local_workers(ray_instance, tmp_path):
    from sparsedff.bench import corr

    args = dict(tasks=["box1", "bowl1_to_bowl2"], backbones=["rgb"], methods=["sparsedff", "dff"], noise=[0.0], poses=1,
                width=96, height=72, iterations=30, quiet=True, workers=2)
    corr.main_corr(tmp_path / "local", cache=tmp_path / "cache", **args)
    corr.main_corr(tmp_path / "ray", executor="ray", **args)
    local, distributed = (json.loads((tmp_path / d / "results.json").read_text()) for d in ("local", "ray"))
    assert distributed["config"]["executor"] == "ray" and len(local["rows"]) == 12  # 2 tasks × (φ: 2 seeds, dff: 1) × 2 query sets
    assert [strip_times({k: v for k, v in r.items() if k != "fit_s"}) for r in distributed["rows"]] == [
        strip_times({k: v for k, v in r.items() if k != "fit_s"}) for r in local["rows"]]


def test_the_progress_bar_counts_trials_and_successes_and_prints_failures():
    import io
    import re

    from rich.console import Console

    from sparsedff.bench.progress import RunProgress

    text = io.StringIO()
    progress = RunProgress(True, 2, 4, 1, 8, "ray", console=Console(file=text, force_terminal=True, width=160))
    progress.prepared([{"task": "a"}, {"task": "b"}])
    progress.trial([{"task": "a", "trial": 1, "method": "dff", "success": True, "reason": "lifted"},
                    {"task": "a", "trial": 1, "method": "sparsedff", "success": False, "reason": "not lifted"}])
    progress.line("worker lost (WorkerCrashedError: …); retrying, attempt 2 of 3")
    progress.close()
    out = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", text.getvalue())  # without the terminal's escapes
    assert "ray, 8 CPUs" in out and "2/2" in out and "2/4" in out and "1 successes" in out
    assert "a · trial 1 · sparsedff: not lifted" in out and "retrying, attempt 2 of 3" in out
    quiet = RunProgress(False, 2, 4, 0, 2, "local")
    quiet.trial([{"task": "a", "trial": 0, "method": "dff", "success": True, "reason": "lifted"}])
    assert quiet.successes == 1


@pytest.mark.slow
def test_a_task_that_cannot_be_prepared_on_a_worker_is_recorded_as_locally(ray_instance, tmp_path):
    from sparsedff.hand.hands import load_hand
    from sparsedff.sim.demo_store import stored_demo

    stored_demo("box1", load_hand("panda-gripper")).write(tmp_path / "gripper_demo.json")
    path = tmp_path / "suite.yaml"
    path.write_text("suite: one-bad\ntasks:\n"
                    "  - {name: good, demo: {object: box1}, target: {object: box1}, trials: 1, seed: 1}\n"
                    "  - {name: bad, demo: {object: box1, pose: gripper_demo.json}, target: {object: box1}, trials: 1, seed: 2}\n")
    local = G.main_run(tmp_path / "local", path, ["dff"], settings=TINY, quiet=True)
    distributed = G.main_run(tmp_path / "ray", path, ["dff"], settings=TINY, quiet=True, executor="ray")
    assert distributed["failed_tasks"].keys() == local["failed_tasks"].keys() == {"bad"}
    assert rows(distributed) == rows(local)


def test_a_preparation_that_loses_its_worker_every_time_costs_its_tasks_not_the_run(tmp_path, monkeypatch):
    """The driver's side of a lost preparation job, on an in-process stand-in for the cluster
    that runs every job here but reports the group of task ``bad`` lost after its retries."""
    import dataclasses

    from sparsedff.bench.executor import ExecutorStats
    from sparsedff.bench.grasp_remote import _prepare_remote

    @dataclasses.dataclass
    class LosesOneGroup:
        name: str = "ray"
        shared_filesystem: bool = False
        stats: ExecutorStats = dataclasses.field(default_factory=ExecutorStats)

        def cpus(self) -> int:
            return 1

        def put(self, value):
            return value

        def map(self, fn, jobs, done, failed=None, log=None):
            for job in jobs:
                if fn is _prepare_remote and any(t.name == "bad" for t in job[1]):
                    failed(job, "WorkerCrashedError: lost")
                else:
                    done(job, fn(*job))

        def close(self) -> None:
            pass

    monkeypatch.setattr(G, "make_executor", lambda *args: LosesOneGroup())
    path = tmp_path / "suite.yaml"
    path.write_text("suite: one-lost\ntasks:\n"
                    "  - {name: good, demo: {object: box1}, target: {object: box1}, trials: 1, seed: 1}\n"
                    "  - {name: bad, demo: {object: bowl1}, target: {object: bowl1}, trials: 2, seed: 2}\n")
    results = G.main_run(tmp_path / "run", path, ["dff"], settings=TINY, quiet=True, executor="ray")
    assert list(results["failed_tasks"]) == ["bad"]
    assert "its worker was lost on every attempt (WorkerCrashedError: lost)" in results["failed_tasks"]["bad"]
    by_task = {r["task"]: r for r in results["rows"]}
    assert by_task["good"]["trials"] == 1 and by_task["bad"]["trials"] == 0


@pytest.mark.slow
def test_ray_brings_back_each_trials_video(ray_instance, local_run, suite_path, tmp_path):
    """``--videos`` on Ray: the trial folder a worker returns holds its video, which the driver
    copies to ``OUT/videos`` with its final frame; the outcomes are those of the unfilmed run."""
    out = tmp_path / "run"
    settings = TINY.model_copy(update={"videos": True})
    results = G.main_run(out, suite_path, ["dff"], trials=1, tasks=["box", "other"], workers=2, settings=settings,
                         quiet=True, executor="ray", html=True)
    assert results["config"]["executor"] == "ray" and results["config"]["settings"]["videos"] is True
    unfilmed = {(r["task"], r["trial"]): r for r in _records(local_run[0])}
    for record in _records(out):
        assert record["success"] == unfilmed[(record["task"], record["trial"])]["success"]
        assert record["reason"] == unfilmed[(record["task"], record["trial"])]["reason"]
    for task in ("box", "other"):
        video = out / "videos" / task / "000-dff.mp4"
        assert video.stat().st_size > 10_000 and video.with_suffix(".png").is_file()
        assert video.read_bytes() == Layout(out / "work").video(task, 0, "dff").read_bytes()
        assert f'href="videos/{task}/000-dff.mp4"' in (out / "report.html").read_text()


def _records(out: Path) -> list[dict]:
    """The ``dff`` trial records of a run."""
    return [json.loads(p.read_text()) for p in sorted((out / "work" / "trials").rglob("dff.json"))]
