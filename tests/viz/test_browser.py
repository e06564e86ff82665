"""The HTML reports in a real browser (headless Chromium from Debian, installed by ``setup.sh``
for the tests): the page loads without console errors, the 3D plots are there, and a
screenshot is not blank."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from chromium import body_attributes, needs_chromium, screenshot, with_probe

from sparsedff.cli import main
from sparsedff.sim.demo_store import demo_path

pytestmark = needs_chromium

#: Test-side instrumentation, put at the top of a copy of the page: errors and what was drawn.
PROBE = """<script>
window.__errors = [];
window.addEventListener('error', e => window.__errors.push(String(e.message)));
const __ce = console.error; console.error = (...a) => { window.__errors.push(a.map(String).join(' ')); __ce(...a); };
window.addEventListener('load', () => setTimeout(() => {
  document.body.setAttribute('data-errors', JSON.stringify(window.__errors));
  document.body.setAttribute('data-plots', document.querySelectorAll('.js-plotly-plot').length);
  document.body.setAttribute('data-canvases', document.querySelectorAll('canvas').length);
  document.body.setAttribute('data-traces', [...document.querySelectorAll('.js-plotly-plot')].map(d => (d.data || []).length).join(','));
}, 2000));
</script>"""


def open_in_chromium(page: Path, tmp: Path) -> tuple[dict, np.ndarray]:
    """Load ``page`` (a copy with :data:`PROBE`) and return the probe's findings and a screenshot."""
    url = with_probe(page, PROBE, tmp / f"probed_{page.name}")
    return body_attributes(url), screenshot(url, tmp / f"{page.stem}.png")


@pytest.fixture(scope="module")
def reports(tmp_path_factory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("html")
    demo = tmp / "demo.json"
    shutil.copy(demo_path("box1"), demo)
    small = ["--width", "128", "--height", "96", "--quiet"]
    assert main(["sim", "scene", "--object", "box1", "--out", str(tmp / "src"), *small]) == 0
    assert main(["sim", "scene", "--object", "box2", "--yaw", "30", "--out", str(tmp / "tgt"), *small]) == 0
    assert main(["fit", "--scene", str(tmp / "src"), "--demo", str(demo), "--out", str(tmp / "model"), "--iterations", "10",
                 "--quiet"]) == 0
    assert main(["transfer", "--model", str(tmp / "model"), "--scene", str(tmp / "tgt"), "--out", str(tmp / "result.json"),
                 "--restarts", "2", "--iterations", "5", "--record", "--quiet"]) == 0
    assert main(["viz", "field", "--model", str(tmp / "model"), "--scene", str(tmp / "tgt"), "--out", str(tmp / "f"),
                 "--html", "--quiet"]) == 0
    assert main(["viz", "transfer", "--result", str(tmp / "result.json"), "--out", str(tmp / "t"), "--html", "--quiet"]) == 0
    from sparsedff.bench import grasp as G
    from sparsedff.bench.run_config import RunSettings

    suite = tmp / "suite.yaml"
    suite.write_text("suite: tiny\ntasks:\n  - {name: box, demo: {object: box1}, target: {object: box1}, trials: 1, seed: 3,"
                     " paper: {sparsedff: 1.0}}\n")
    G.main_run(tmp / "bench", suite, ["sparsedff", "dff"], settings=RunSettings(width=128, height=96, fit_iterations=10,
               restarts=2, iterations=4), quiet=True, html=True)
    return {"field": tmp / "f" / "field.html", "transfer": tmp / "t" / "transfer.html", "benchmark": tmp / "bench" / "report.html"}


@pytest.mark.parametrize(("name", "traces"), [("field", 9), ("transfer", 5), ("benchmark", 3)])
def test_report_loads_without_errors_and_draws_3d(reports, tmp_path, name, traces):
    page = reports[name]
    text = page.read_text(encoding="utf-8")
    assert "Plotly.newPlot" in text and not re.search(r"<script[^>]+src=[\"']https?://", text), "plotly.js is embedded"
    attrs, shot = open_in_chromium(page, tmp_path)
    assert json.loads(attrs["errors"].replace("&quot;", '"')) == []
    assert int(attrs["plots"]) == 1
    if name != "benchmark":  # 3D scenes draw on WebGL canvases; the bar chart is SVG
        assert int(attrs["canvases"]) >= 1
    else:
        assert "<table>" in text and text.count("<figure>") == 2  # one pictured trial per method
    assert int(attrs["traces"]) == traces
    assert shot.std() > 5 and (shot < 200).any(axis=-1).mean() > 0.01, "the screenshot is blank"
