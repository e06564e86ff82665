"""Same inputs and seed → the same results (floats equal to 1e-6), and results say what made them."""

from __future__ import annotations

import json
import math
import shutil

from sparsedff.cli import main
from sparsedff.sim.demo_store import demo_path

VOLATILE = {"timing_s", "inputs", "transfer_s", "grasp_s", "render_s", "wall_s", "search_s", "fit_s", "prepared",
            "median_transfer_s", "thread_steps"}  # thread_steps: the thread count each iteration ran on, chosen by timing


def assert_same(a, b, where="result"):
    """Equal JSON values, floats to 1e-6, ignoring timings and paths."""
    if isinstance(a, dict):
        assert set(a) == set(b), f"{where}: keys differ"
        for k in a:
            if k not in VOLATILE:
                assert_same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), f"{where}: lengths differ"
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, float) or isinstance(b, float):
        assert math.isclose(a, b, rel_tol=0, abs_tol=1e-6), f"{where}: {a} != {b}"
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


def test_fit_and_transfer_reproduce_and_record_versions_and_config(tmp_path):
    demo = tmp_path / "demo.json"
    shutil.copy(demo_path("box1"), demo)
    common = ["--width", "128", "--height", "96", "--quiet"]
    assert main(["sim", "scene", "--object", "box1", "--out", str(tmp_path / "src"), *common]) == 0
    assert main(["sim", "scene", "--object", "box1", "--yaw", "40", "--position", "0.03", "0", "0", "--seed", "3",
                 "--out", str(tmp_path / "tgt"), *common]) == 0
    results = []
    for run in ("a", "b"):
        model = tmp_path / f"model_{run}"
        assert main(["fit", "--scene", str(tmp_path / "src"), "--demo", str(demo), "--out", str(model), "--iterations", "30",
                     "--quiet"]) == 0
        out = tmp_path / f"result_{run}.json"
        assert main(["transfer", "--model", str(model), "--scene", str(tmp_path / "tgt"), "--out", str(out), "--restarts", "4",
                     "--iterations", "20", "--quiet"]) == 0
        results.append(json.loads(out.read_text()))
    assert_same(results[0], results[1])
    record = results[0]
    assert record["software"]["sparsedff"] and record["software"]["torch"].startswith("2.")
    assert record["config"]["optimize"]["restarts"] == 4 and record["config"]["fit"]["backbone"] == "combined"
    assert record["config"]["optimize"]["weights"]["surface_distance"] == 0.5


def test_a_benchmark_trial_reproduces(tmp_path):
    from sparsedff.bench import grasp as G
    from sparsedff.bench.run_config import Layout, RunSettings

    suite = tmp_path / "suite.yaml"
    suite.write_text("suite: r\ntasks:\n  - {name: box, demo: {object: box1}, target: {object: box1}, trials: 1, seed: 5}\n")
    settings = RunSettings(width=128, height=96, fit_iterations=20, restarts=2, iterations=10)
    runs = [G.main_run(tmp_path / name, suite, ["sparsedff"], settings=settings, quiet=True) for name in ("a", "b")]
    assert_same(runs[0]["rows"], runs[1]["rows"])
    records = [json.loads(Layout(tmp_path / n / "work").record("box", 0, "sparsedff").read_text()) for n in ("a", "b")]
    assert_same(records[0], records[1])
    assert runs[0]["versions"]["mujoco"] and runs[0]["config"]["methods"]["sparsedff"]["backbone"] == "combined"
