"""``report.html`` of ``sparsedff demo``: one self-contained page a person opens after the run.

It shows, in the pipeline's order: the source scene's views, the field's refined features as
PCA colours on the source and target clouds, the demo hand on the source, the transferred hand
on the target, the best restart's energy terms, the outcome with the execution's video, the
timings, and the command lines that reproduce each step. Every picture and the video are
inlined as ``data:`` URIs and the page has no script, so it needs no network and no other file
(tested in headless Chromium with the network blocked).
"""

from __future__ import annotations

import base64
import html
import shlex
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from sparsedff.viz.colors import pca_colors
from sparsedff.viz.mesh_render import Dots, dot_radius, render_view
from sparsedff.viz.render import png_data_uri
from sparsedff.viz.transfer import transfer_panels

#: ``sparsedff sim scene`` flags of the request fields (``None``: not a flag of the command).
_SCENE_FLAGS = {"object": "--object", "scale": "--scale", "position": "--position", "yaw_deg": "--yaw",
                "quaternion_wxyz": "--quaternion", "articulation": "--articulation", "clutter": "--clutter",
                "seed": "--seed", "depth_noise_m": "--depth-noise-m", "width": "--width", "height": "--height",
                "mass_kg": "--mass", "density": "--density"}

#: The width of the source views' thumbnails in the report, pixels.
THUMB_WIDTH = 320


def command_line(words: Sequence[object]) -> str:
    """A shell command line of ``words`` (each quoted where needed)."""
    return " ".join(shlex.quote(str(w)) for w in words)


def scene_command(request: Any, out: Path) -> list[str]:
    """The ``sparsedff sim scene`` words that render ``request`` (a
    :class:`~sparsedff.sim.tabletop.SceneRequest`) into ``out``: every field that differs from
    its default, as its flag."""
    fields = request.model_dump(mode="json")
    defaults = type(request)(object=request.object).model_dump(mode="json")
    words = ["sparsedff", "sim", "scene", "--object", str(request.object)]
    for name, flag in _SCENE_FLAGS.items():
        value = fields.get(name)
        if name == "object" or value is None or value == defaults.get(name):
            continue
        words += [flag, *(value if isinstance(value, list) else [value])]
    return [str(w) for w in [*words, "--out", out]]


@dataclass(frozen=True)
class DemoRun:
    """What the report shows of one demo run.

    Attributes:
        summary: the demo's ``summary.json`` (task, outcome, timings, settings, paths).
        model: the fitted :class:`~sparsedff.model.FieldModel` (its demo pose on the source).
        source: the source :class:`~sparsedff.scene.types.Scene`; ``source_cloud`` its cleaned
            :class:`~sparsedff.scene.geometry.PointCloud`.
        result: the :class:`~sparsedff.grasp_transfer.TransferResult` (its pose, its target's
            pruned cloud and features, the optimisation record).
        target_cloud: the target's cleaned cloud (before pruning).
        hand: the :class:`~sparsedff.hand.model.HandModel`.
        video: the execution's ``.mp4`` or ``.gif``, or ``None``.
        commands: (step, words) pairs that reproduce the run.
    """

    summary: Mapping[str, Any]
    model: Any
    source: Any
    source_cloud: Any
    result: Any
    target_cloud: Any
    hand: Any
    video: Path | None
    commands: Sequence[tuple[str, Sequence[str]]]


def _png(image: npt.NDArray[np.uint8], width: int | None = None) -> str:
    """``<img>`` of an (H, W, 3) picture as an inline PNG (downscaled to ``width`` if given)."""
    from PIL import Image

    picture = Image.fromarray(image)
    if width is not None and picture.width > width:
        picture = picture.resize((width, round(picture.height * width / picture.width)), Image.Resampling.LANCZOS)
    return f'<img alt="" src="{png_data_uri(np.asarray(picture))}">'


def _video(path: Path) -> str:
    """The execution's video inline: ``<video>`` (autoplay, muted, looped) for ``.mp4``, ``<img>`` for ``.gif``."""
    data = base64.b64encode(Path(path).read_bytes()).decode()
    if Path(path).suffix.lower() == ".gif":
        return f'<img class="video" alt="execution" src="data:image/gif;base64,{data}">'
    return (f'<video class="video" autoplay muted loop playsinline controls>'
            f'<source type="video/mp4" src="data:video/mp4;base64,{data}"></video>')


def _field_panels(run: DemoRun, size: tuple[int, int]) -> list[npt.NDArray[np.uint8]]:
    """The refined features' joint PCA colours on the source's and the target's kept points."""
    source, target = run.model.source, run.result.target
    colours = pca_colors([source.features, target.features])
    return [render_view([], [Dots(points, c, dot_radius(points))], f"{name}: refined features (PCA)", size)
            for name, points, c in (("source", source.points, colours[0]), ("target", target.cloud.points, colours[1]))]


def _outcome(summary: Mapping[str, Any]) -> str:
    verdict = "success" if summary["success"] else "failure"
    return (f'<p class="{verdict}"><b>{html.escape(summary["task"])}: {verdict}</b> '
            f'({html.escape(str(summary["reason"]))}, lift {100 * float(summary["lift_m"]):.1f} cm)</p>')


def _tables(summary: Mapping[str, Any]) -> str:
    timing = "".join(f"<tr><td>{html.escape(k)}</td><td>{v:.1f} s</td></tr>" for k, v in summary["timing_s"].items())
    total = sum(summary["timing_s"].values())
    energy = "".join(f"<tr><td>{html.escape(k)}</td><td>{v:.4g}</td></tr>" for k, v in (summary.get("energy") or {}).items())
    return (f"<h2>Timings</h2><table>{timing}<tr><td><b>total</b></td><td><b>{total:.1f} s</b></td></tr></table>"
            f"<h2>Energy of the transferred pose</h2><table>{energy}</table>")


_STYLE = """body{font-family:sans-serif;max-width:1400px;margin:1em auto;padding:0 1em;color:#222}
img{max-width:100%} .row{display:flex;flex-wrap:wrap;gap:8px} .video{width:100%;max-width:1280px}
table{border-collapse:collapse} td{border:1px solid #ccc;padding:2px 8px} pre{background:#f4f4f4;padding:8px;
overflow-x:auto} .success{color:#060} .failure{color:#a00}"""


def report_html(run: DemoRun, size: tuple[int, int] = (480, 400)) -> str:
    """The page of the module docstring, as one string."""
    summary = run.summary
    record = run.result.pose.extra.get("optimization") or {}
    panels = transfer_panels(run.hand, run.model.demo, run.result.pose,
                             (run.source_cloud.points, run.source_cloud.colors / 255.0),
                             (run.target_cloud.points, run.target_cloud.colors / 255.0), record, size)
    views = "".join(_png(v.color, THUMB_WIDTH) for v in run.source.views)
    field = "".join(_png(p) for p in _field_panels(run, size))
    video = _video(run.video) if run.video is not None else "<p>(not filmed: <code>--no-video</code>)</p>"
    energy = _png(panels["energy"]) if "energy" in panels else "<p>(the optimisation was not recorded)</p>"
    commands = "\n\n".join(f"# {html.escape(step)}\n{html.escape(command_line(words))}" for step, words in run.commands)
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>sparsedff demo: {html.escape(summary["task"])}</title>
<style>{_STYLE}</style></head><body>
<h1>sparsedff demo: {html.escape(summary["task"])}</h1>
{_outcome(summary)}
<h2>1. The source scene's views</h2><div class="row">{views}</div>
<h2>2. The feature field</h2><p>The refined features φ(f) of the kept points, coloured by a PCA fitted on source and target
together: equal colours, similar features.</p><div class="row">{field}</div>
<h2>3. The demonstration and its transfer</h2><p>The demo hand on the source (orange); the transferred hand on the
target (blue), where the restarts ended (black) and the best one's path (grey).</p>
<div class="row">{_png(panels["source_demo"])}{_png(panels["target_result"])}</div>
<h2>4. The optimisation</h2>{energy}
<h2 id="execution">5. The execution in simulation</h2>{_outcome(summary)}{video}
{_tables(summary)}
<h2>Reproduce each step</h2><pre>{commands}</pre>
</body></html>
"""


def write_report(run: DemoRun, path: Path) -> Path:
    """Write :func:`report_html` to ``path`` atomically; returns ``path``."""
    from sparsedff.atomic import write_bytes

    write_bytes(Path(path), report_html(run).encode("utf-8"))
    return Path(path)
