"""``bench perf --under-load``: the load processes start, say ready, and always stop; the
measurement gives every figure and its ratios."""

from __future__ import annotations

import json
import os
import sys

import pytest

from sparsedff.bench import perf_load
from sparsedff.cli import main


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_the_cpu_load_runs_inside_the_block_and_stops_after_it_also_on_an_error(tmp_path):
    argv = perf_load.load_command("cpu", tmp_path, "shadow", None, None)
    with perf_load.background(argv) as proc:
        assert proc is not None and proc.poll() is None
        pid = proc.pid
    assert proc.returncode is not None and not alive(pid)
    with pytest.raises(KeyError), perf_load.background(argv) as proc:
        pid = proc.pid
        raise KeyError("boom")
    assert proc.returncode is not None and not alive(pid)
    with perf_load.background(None) as nothing:
        assert nothing is None


def test_a_load_that_exits_or_never_says_ready_is_an_error_and_is_stopped(tmp_path):
    with pytest.raises(RuntimeError, match=r"exited \(3\) before it was ready"), \
            perf_load.background([sys.executable, "-c", "import sys; sys.exit(3)"]):
        pass
    pid_file = tmp_path / "pid"
    sleeper = [sys.executable, "-c", f"import os, time; open({str(pid_file)!r}, 'w').write(str(os.getpid())); "
               "print('working', flush=True); time.sleep(60)"]
    with pytest.raises(RuntimeError, match="not ready after 1 s"), perf_load.background(sleeper, timeout_s=1):
        pass
    assert not alive(int(pid_file.read_text()))


def test_the_copy_load_reads_the_perf_scenes_and_says_ready(tmp_path):
    """``--load copy`` renders the perf scenes into its cache, says ready and starts fitting (it
    is stopped before its first fit ends)."""
    argv = perf_load.load_command("copy", tmp_path / "cache", "shadow", 5, 5)
    with perf_load.background(argv) as proc:
        assert proc is not None and proc.poll() is None
    assert (tmp_path / "cache" / "scenes").is_dir()


@pytest.mark.slow
def test_a_short_run_measures_every_load_and_the_ratios(tmp_path):
    figures = perf_load.main_under_load(tmp_path / "cache", fit_iterations=20, iterations=20)
    assert list(figures["loads"]) == ["idle", "copy", "cpu", "idle_again"]
    for m in figures["loads"].values():
        assert all(m[k] > 0 for k in perf_load.FIGURES)
        assert sum(m["optimize_thread_steps"].values()) == 20
        assert m["transfer_s_excluding_backbone"] == pytest.approx(m["transfer_s"] - m["transfer_breakdown_s"]["features"])
    idle = figures["idle_mean"]
    for load in ("copy", "cpu"):
        for k in perf_load.FIGURES:
            assert figures["ratios"][load][k] == pytest.approx(figures["loads"][load][k] / idle[k])
    table = perf_load.format_under_load(figures).splitlines()
    assert len(table) == 1 + 4 + 2 and table[-1].startswith("cpu / idle")
    out = tmp_path / "perf.json"
    out.write_text(json.dumps({"fit_s": 1.0}))
    perf_load.write_under_load(out, figures)
    data = json.loads(out.read_text())
    assert data["fit_s"] == 1.0 and data["under_load"]["ratios"] == json.loads(json.dumps(figures["ratios"]))


def test_under_load_is_not_combined_with_scaling(tmp_path, capsys):
    code = main(["bench", "perf", "--under-load", "--scaling", "--out", str(tmp_path / "p.json")])
    err = capsys.readouterr().err
    assert code == 2 and err.strip() == "sparsedff: error: --under-load: not with --scaling (one section at a time)"
    assert not (tmp_path / "p.json").exists()
