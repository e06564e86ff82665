"""What the Ray executor's tests share: a tiny suite (with a user's mesh and demo file) and comparisons of
two runs' results and trial files that leave out timings and the runs' own paths."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from pathlib import Path

from sparsedff.bench.run_config import RunSettings

TINY = RunSettings(width=160, height=120, fit_iterations=20, restarts=2, iterations=4)

SUITE = """
suite: tiny-ray
tasks:
  - {name: box, demo: {object: box1}, target: {object: box1}, trials: 2, seed: 3,
     placement: {x: [-0.02, 0.02], y: [-0.02, 0.02], yaw_deg: [0, 30]}}
  - {name: other, demo: {object: box1}, target: {object: box2}, trials: 1, seed: 2}
  - {name: mesh, demo: {object: box1, pose: poses/demo.json}, target: {object: meshes/block.obj}, trials: 1, seed: 5}
"""

#: Record fields that measure time, not outcome.
_TIMES = {"transfer_s", "timing_s", "grasp_s", "render_s"}


def write_suite(tmp_path: Path) -> Path:
    import trimesh

    (tmp_path / "meshes").mkdir(exist_ok=True)
    block = trimesh.creation.box(extents=(0.05, 0.07, 0.09))
    block.export(tmp_path / "meshes" / "block.obj")
    from sparsedff.hand.hands import shadow_hand
    from sparsedff.sim.demo_store import stored_demo

    (tmp_path / "poses").mkdir(exist_ok=True)
    stored_demo("box1", shadow_hand()).write(tmp_path / "poses" / "demo.json")  # a user's demo file
    path = tmp_path / "suite.yaml"
    path.write_text(SUITE)
    return path


def trial_files(out: Path) -> dict[str, object]:
    """Every trial file, JSON-decoded, without timings and with OUT's own path taken out."""
    files = {}
    for path in sorted((out / "work" / "trials").rglob("*.json")):
        text = path.read_text().replace(str(out), "OUT")
        files[str(path.relative_to(out))] = strip_times(json.loads(text))
    return files


def strip_times(doc):
    if isinstance(doc, dict):
        return {k: strip_times(v) for k, v in doc.items() if k not in _TIMES and k != "timing_s"}
    if isinstance(doc, list):
        return [strip_times(v) for v in doc]
    return doc


def rows(results: dict) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "median_transfer_s"} for r in results["rows"]]


def same(a: dict, b: dict, tol: float = 1e-9) -> None:
    assert a.keys() == b.keys()
    for name in a:
        _close(a[name], b[name], tol, name)


def _close(x, y, tol, where):
    if isinstance(x, dict):
        assert isinstance(y, dict) and x.keys() == y.keys(), where
        for k in x:
            _close(x[k], y[k], tol, f"{where}.{k}")
    elif isinstance(x, list):
        assert isinstance(y, list) and len(x) == len(y), where
        for i, (u, v) in enumerate(zip(x, y, strict=True)):
            _close(u, v, tol, f"{where}[{i}]")
    elif isinstance(x, float) and isinstance(y, float):
        assert abs(x - y) <= tol, f"{where}: {x} != {y}"
    else:
        assert x == y, f"{where}: {x!r} != {y!r}"


def run_with_fault(out: Path, suite: Path, fault: Callable[[], bool]) -> tuple[dict, bool]:
    """``bench run --executor ray`` of the tiny suite's two methods into ``out`` while a thread
    calls ``fault`` every 0.2 s until it returns True (it struck); the results and whether it
    struck."""
    from sparsedff.bench import grasp as G

    struck: list[bool] = []

    def watch() -> None:
        deadline = time.time() + 300
        while time.time() < deadline and not struck:
            if fault():
                struck.append(True)
            time.sleep(0.2)

    thread = threading.Thread(target=watch, daemon=True)
    thread.start()
    results = G.main_run(out, suite, ["sparsedff", "dff"], workers=2, settings=TINY, quiet=True, executor="ray")
    thread.join(timeout=1)
    return results, bool(struck)
