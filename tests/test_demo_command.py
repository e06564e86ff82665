"""``sparsedff demo --quick``: the whole pipeline on Bowl1 → Mug through the command line, and
the report it leaves (``report.html``) opened offline in headless Chromium."""

from __future__ import annotations

import json
import re
import shlex
from pathlib import Path

import numpy as np
import pytest
from chromium import OFFLINE, body_attributes, needs_chromium, screenshot, with_probe

from sparsedff.cli import main
from sparsedff.scene.io import read_scene


@pytest.fixture(scope="module")
def quick_demo(tmp_path_factory) -> tuple[Path, str]:
    """A quick demo's output directory (its video at the default place) and what it printed."""
    import contextlib
    import io

    out = tmp_path_factory.mktemp("demo") / "demo"
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert main(["demo", "--quick", "--out", str(out)]) == 0
    return out, printed.getvalue()


def test_quick_demo_runs_every_stage_and_prints_the_outputs(quick_demo):
    out, printed = quick_demo
    assert "bowl1 → mug: success" in printed, "the quick demo lifts the mug (issue 14)"
    summary = json.loads((out / "summary.json").read_text())
    for key in ("source", "target", "model", "result", "outcome", "summary", "video", "report"):
        assert summary["paths"][key] in printed
    assert printed.strip().splitlines()[-1] == f"  report   {out / 'report.html'}", "the report's path is printed last"
    assert summary["paths"]["video"] == str(out / "execution.mp4") and (out / "execution.mp4").stat().st_size > 10_000
    assert set(summary["timing_s"]) == {"render source", "fit", "render target", "transfer", "execute", "report"}
    assert len(read_scene(out / "source").views) == 4 and len(read_scene(out / "target").views) == 4
    assert summary["target"]["object"] == "mug" and summary["settings"]["width"] == 320 and summary["device"] == "cpu"
    outcome = json.loads((out / "outcome.json").read_text())
    assert outcome["success"] == summary["success"] is True and outcome["object"] == "mug"
    result = json.loads((out / "result.json").read_text())
    assert result["inputs"]["scene"] == str(out / "target") and result["iterations"] == 150
    assert len(result["optimization"]["history"]["feature"]) == 150, "the optimisation is recorded for the report"
    assert (out / "model" / "config.json").is_file() and (out / "demo.json").is_file()


def test_the_report_is_one_offline_file_with_every_stage(quick_demo):
    out, _ = quick_demo
    page = (out / "report.html").read_text(encoding="utf-8")
    assert (out / "report.html").stat().st_size < 10e6
    assert not re.search(r"""(src|href)=["']?(https?:)?//""", page) and "<script" not in page and "<link" not in page
    assert page.count('src="data:image/png;base64,') == 4 + 2 + 2 + 1, "4 views, 2 field, 2 hand pictures, 1 energy curve"
    assert page.count('src="data:video/mp4;base64,') == 1
    for words in ("success", "Timings", "Reproduce each step", "sparsedff fit --scene", "sparsedff transfer --model"):
        assert words in page


def test_the_reports_commands_reproduce_the_target_scene(quick_demo, tmp_path):
    out, _ = quick_demo
    commands = {c["stage"]: shlex.split(c["command"]) for c in json.loads((out / "summary.json").read_text())["commands"]}
    words = commands["render the target scene"]
    assert words[:3] == ["sparsedff", "sim", "scene"] and words[-2:] == ["--out", str(out / "target")]
    assert main([*words[1:-1], str(tmp_path / "again"), "--quiet"]) == 0
    mine, theirs = (json.loads((d / "gt.json").read_text())["object"] for d in (tmp_path / "again", out / "target"))
    assert mine["name"] == theirs["name"] and np.allclose(mine["world_from_object"], theirs["world_from_object"], atol=1e-9)
    assert np.array_equal(read_scene(tmp_path / "again").views[0].color, read_scene(out / "target").views[0].color)


def test_the_reports_transfer_command_gives_the_demos_pose(quick_demo, tmp_path):
    out, _ = quick_demo
    commands = {c["stage"]: shlex.split(c["command"]) for c in json.loads((out / "summary.json").read_text())["commands"]}
    words = commands["transfer the grasp"]
    at = words.index("--out")
    assert words[at + 1] == str(out / "result.json")
    words[at + 1] = str(tmp_path / "again.json")
    assert main([*words[1:], "--quiet"]) == 0
    mine, theirs = (json.loads(p.read_text()) for p in (tmp_path / "again.json", out / "result.json"))
    assert mine["joints"] == theirs["joints"] and mine["wrist"] == theirs["wrist"]
    # The recorded terms (float32) differed between runs in their last bits, by up to 1.1e-5
    # relative (seen in 2 of about 6 runs); the pose never did.
    for term, values in theirs["optimization"]["history"].items():
        np.testing.assert_allclose(np.array(mine["optimization"]["history"][term], dtype=float),
                                   np.array(values, dtype=float), rtol=1e-4, atol=1e-9, err_msg=term)
    viz = commands[next(k for k in commands if k.startswith("the pictures"))]
    assert viz[viz.index("--out") + 1] == f"{out}-viz", "outside the demo's directory, which stays replaceable"


#: Test-side instrumentation, put at the top of a copy of the report: what loaded, and the
#: furthest the video has played since it was scrolled into view (Chromium pauses muted
#: autoplay out of view), written on the body every 250 ms until the page is dumped.
PROBE = """<script>
let __furthest = 0;
window.addEventListener('load', () => {
  const video = document.querySelector('video');
  video?.scrollIntoView();
  setInterval(() => {
    const images = [...document.images];
    __furthest = Math.max(__furthest, video ? video.currentTime : -1);
    document.body.setAttribute('data-images', images.length);
    document.body.setAttribute('data-decoded', images.filter(i => i.complete && i.naturalWidth > 0).length);
    document.body.setAttribute('data-ready', video ? video.readyState : -1);
    document.body.setAttribute('data-time', __furthest);
    document.body.setAttribute('data-error', video && video.error ? video.error.code : 0);
    const box = video.getBoundingClientRect();
    document.body.setAttribute('data-box', [box.left + scrollX, box.top + scrollY, box.width, box.height].map(Math.round).join(','));
  }, 250);
});
</script>"""


@needs_chromium
def test_the_report_opens_offline_and_its_video_plays(quick_demo, tmp_path):
    out, _ = quick_demo
    # A window tall enough to hold the video, for the probe and the screenshots. Headless Chromium
    # withheld the muted autoplay in 2 of 4 runs on this machine (desktop browsers allow it):
    # the autoplay policy flag makes the test deterministic.
    window = ("--window-size=1400,2600", "--autoplay-policy=no-user-gesture-required")
    attrs = body_attributes(with_probe(out / "report.html", PROBE, tmp_path / "probed.html"), *OFFLINE, *window)
    assert int(attrs["images"]) == int(attrs["decoded"]) == 9, "every picture decodes with the network blocked"
    # the video plays on real time, which the virtual-time budget does not hold (one full-suite
    # run read 0.14 s of it): it has advanced, and the later screenshots show it moving
    assert attrs["error"] == "0" and int(attrs["ready"]) >= 2 and float(attrs["time"]) > 0.0, "the video plays"
    left, top, width, height = (int(v) for v in attrs["box"].split(","))
    assert top + height < 2600, "the video is inside the screenshot"
    url = (out / "report.html").resolve().as_uri()
    # Media play on real time under the virtual-time budget: one later screenshot showed the
    # first one's frame in one full-suite run, so three later ones are taken.
    early, *later = (screenshot(url, tmp_path / f"shot{ms}.png", *OFFLINE, *window, budget_ms=ms)
                     for ms in (1500, 3000, 4500, 6000))
    assert early.std() > 5, "the screenshot is blank"
    frame = (slice(top, top + int(0.8 * height)), slice(left, left + width))  # above the player's controls
    changed = max((np.abs(early[frame].astype(int) - late[frame].astype(int)).max(axis=-1) > 30).mean() for late in later)
    assert changed > 0.002, "the video's frame changes in the 1.5–4.5 s after the first screenshot"
