"""``sparsedff demo --quick``: the whole pipeline on Bowl1 → Mug through the command line."""

from __future__ import annotations

import json

from sparsedff.cli import main
from sparsedff.scene.io import read_scene


def test_quick_demo_runs_every_stage_and_prints_the_outputs(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--quick", "--out", str(out), "--video", str(tmp_path / "demo.mp4")]) == 0
    printed = capsys.readouterr().out
    assert "bowl1 → mug: success" in printed, "the quick demo lifts the mug (issue 14)"
    summary = json.loads((out / "summary.json").read_text())
    for key in ("source", "target", "model", "result", "outcome", "summary", "video"):
        assert summary["paths"][key] in printed
    assert (tmp_path / "demo.mp4").stat().st_size > 10_000
    assert set(summary["timing_s"]) == {"render source", "fit", "render target", "transfer", "execute"}
    assert len(read_scene(out / "source").views) == 4 and len(read_scene(out / "target").views) == 4
    assert summary["target"]["object"] == "mug" and summary["settings"]["width"] == 320
    outcome = json.loads((out / "outcome.json").read_text())
    assert outcome["success"] == summary["success"] is True and outcome["object"] == "mug"
    result = json.loads((out / "result.json").read_text())
    assert result["inputs"]["scene"] == str(out / "target") and result["iterations"] == 150
    assert (out / "model" / "config.json").is_file() and (out / "demo.json").is_file()
