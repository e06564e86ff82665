"""scripts/reference/compare.py finds every difference that matters between two runs."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("compare", ROOT / "scripts" / "reference" / "compare.py")
compare = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(compare)


def _run(root: Path, reason: str = "lifted", x: float = 0.1) -> Path:
    folder = root / "work" / "trials" / "box" / "000"
    folder.mkdir(parents=True)
    (root / "work" / "run.json").write_text("{}")
    (folder / "sparsedff.json").write_text(json.dumps({"success": reason == "lifted", "reason": reason}))
    (folder / "sparsedff.outcome.json").write_text("{}")
    pose = {"wrist": {"position": [x, 0.0, 0.0], "quaternion_wxyz": [1.0, 0.0, 0.0, 0.0]}, "joints": {"A": 0.5}}
    (folder / "sparsedff.pose.json").write_text(json.dumps(pose))
    return root


def test_identical_runs_agree_and_differences_are_found(tmp_path):
    a = _run(tmp_path / "a")
    assert compare.main([str(a), str(_run(tmp_path / "b"))]) == 0
    assert compare.main([str(a), str(_run(tmp_path / "c", reason="not lifted"))]) == 1
    assert compare.main([str(a), str(_run(tmp_path / "d", x=0.1 + 1e-6))]) == 1
    assert compare.main([str(a), str(_run(tmp_path / "e", x=0.1 + 1e-12))]) == 0


def test_correspondence_rows_map_the_old_method_names(tmp_path):
    row = {"split": "test", "task": "box1", "noise_m": 0.0, "seed": 0, "queries": "object", "median_cm": 1.5, "fit_s": 3.0}
    for name, method, fit_s in (("a", "rgb/full", 3.0), ("b", "rgb/sparsedff", 9.0)):
        (tmp_path / name).mkdir()
        (tmp_path / name / "results.json").write_text(json.dumps({"rows": [{**row, "method": method, "fit_s": fit_s}]}))
    assert compare.main([str(tmp_path / "a"), str(tmp_path / "b")]) == 0
    (tmp_path / "b" / "results.json").write_text(json.dumps({"rows": [{**row, "method": "rgb/sparsedff", "median_cm": 1.6}]}))
    assert compare.main([str(tmp_path / "a"), str(tmp_path / "b")]) == 1
