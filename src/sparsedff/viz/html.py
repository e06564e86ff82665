"""Self-contained interactive HTML reports (plotly, its JavaScript embedded: they work offline).

* :func:`field_html` — the source (and target) clouds in 3D, coloured by the joint PCA of the
  raw or the refined features (buttons switch), the pruned points, and the similarity to the
  demo region, with the demo hand on the source.
* :func:`transfer_html` — the demo hand on the source cloud and the optimised hand on the
  target cloud, side by side, with the restarts' end points.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from sparsedff.viz.colors import PRUNED_RGB, similarity_colors
from sparsedff.viz.mesh_render import posed_hand_mesh, view_direction
from sparsedff.viz.render import png_data_uri, side_by_side


def _rgb(colors: npt.ArrayLike) -> list[str]:
    c = (255 * np.clip(np.asarray(colors, dtype=np.float64), 0, 1)).round().astype(int)
    return [f"rgb({r},{g},{b})" for r, g, b in c]


def _points(points: npt.ArrayLike, colors: npt.ArrayLike, name: str, visible: bool = True, size: float = 2.0,
            scene: str = "scene") -> Any:
    import plotly.graph_objects as go

    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return go.Scatter3d(x=p[:, 0], y=p[:, 1], z=p[:, 2], mode="markers", name=name, visible=visible, scene=scene,
                        marker={"size": size, "color": _rgb(colors)}, hoverinfo="name")


def hand_mesh(hand: Any, pose: Any, color: str, name: str, scene: str = "scene") -> Any:
    """A plotly ``Mesh3d`` of the hand's visual meshes at ``pose``
    (:func:`~sparsedff.viz.mesh_render.posed_hand_mesh`)."""
    import plotly.graph_objects as go

    v, f = posed_hand_mesh(hand, pose)
    return go.Mesh3d(x=v[:, 0], y=v[:, 1], z=v[:, 2], i=f[:, 0], j=f[:, 1], k=f[:, 2], color=color, opacity=0.85,
                     name=name, scene=scene, flatshading=True, hoverinfo="name")


def _write(fig: Any, path: Path) -> Path:
    from sparsedff.atomic import atomic_file

    path = Path(path)
    with atomic_file(path) as tmp:
        fig.write_html(str(tmp), include_plotlyjs=True, full_html=True)
    return path


#: Plotly's 3D scene: axes hidden, equal scales, and the camera of the rendered pictures
#: (:func:`~sparsedff.viz.mesh_render.view_direction`; plotly's eye is that direction in its
#: normalised scene coordinates, at about its default distance).
_SCENE = {"aspectmode": "data", "xaxis": {"visible": False}, "yaxis": {"visible": False}, "zaxis": {"visible": False},
          "camera": {"eye": dict(zip("xyz", (2.0 * view_direction()).round(4).tolist(), strict=True)), "up": {"x": 0, "y": 0, "z": 1}}}


def field_html(model: Any, views: Any, path: Path, title: str = "sparsedff field") -> Path:
    """Write :func:`field_html` of the module docstring from :class:`~sparsedff.viz.field.FieldViews`."""
    import plotly.graph_objects as go

    from sparsedff.hand.hands import recorded_hand

    traces, groups = [], []
    shift = side_by_side({name: side.cloud.points for name, side in views.sides.items()})  # target beside the source
    for name, side in views.sides.items():
        pts = side.cloud.points + shift[name]
        kept = side.kept
        sim, _ = similarity_colors(side.refined[kept], views.reference)
        for group, points, colors in (
            ("raw", pts, views.raw_colors[name]),
            ("refined", pts, views.refined_colors[name]),
            ("pruning", np.vstack([pts[kept], pts[~kept]]),
             np.vstack([views.refined_colors[name][kept], np.tile(PRUNED_RGB, (int((~kept).sum()), 1))])),
            ("similarity", pts[kept], sim),
        ):
            traces.append(_points(points, colors, f"{name} · {group}", visible=group == "refined"))
            groups.append(group)
    demo_hand = hand_mesh(recorded_hand(model.info), model.demo, "orange", "demo hand")
    demo_hand.update(x=np.asarray(demo_hand.x) + shift["source"][0])
    traces.append(demo_hand)
    groups.append("hand")
    fig = go.Figure(traces)
    buttons = []
    for group in ("raw", "refined", "pruning", "similarity"):
        visible = [g == group or g == "hand" for g in groups]
        buttons.append({"label": group, "method": "update", "args": [{"visible": visible}]})
    fig.update_layout(title=title, scene=_SCENE, margin={"l": 0, "r": 0, "t": 40, "b": 0},
                      updatemenus=[{"type": "buttons", "direction": "right", "x": 0.0, "y": 1.06, "buttons": buttons}])
    return _write(fig, path)


def transfer_html(model: Any, source_points: Any, source_colors: Any, target_points: Any, target_colors: Any, pose: Any,
                  restart_ends: Any, path: Path, title: str = "sparsedff transfer", hand: Any = None) -> Path:
    """Write :func:`transfer_html` of the module docstring (colours in [0, 1]; ``hand``: the
    hand model, default the one the model recorded)."""
    from plotly.subplots import make_subplots

    from sparsedff.hand.hands import recorded_hand

    hand = hand or recorded_hand(model.info)
    fig = make_subplots(rows=1, cols=2, specs=[[{"type": "scene"}, {"type": "scene"}]],
                        subplot_titles=("source: demo hand", "target: optimised hand"))
    fig.add_trace(_points(source_points, source_colors, "source cloud"), row=1, col=1)
    fig.add_trace(hand_mesh(hand, model.demo, "orange", "demo hand"), row=1, col=1)
    fig.add_trace(_points(target_points, target_colors, "target cloud", scene="scene2"), row=1, col=2)
    fig.add_trace(hand_mesh(hand, pose, "royalblue", "optimised hand", scene="scene2"), row=1, col=2)
    if restart_ends is not None and len(restart_ends):
        fig.add_trace(_points(restart_ends, np.zeros((len(restart_ends), 3)), "restart ends", size=4, scene="scene2"),
                      row=1, col=2)
    fig.update_layout(title=title, scene=_SCENE, scene2=_SCENE, margin={"l": 0, "r": 0, "t": 60, "b": 0})
    return _write(fig, path)


def trial_rows(records: Sequence[Mapping[str, Any]], videos: Mapping[tuple[str, int, str], str]) -> list[dict[str, Any]]:
    """One row per trial record for :func:`benchmark_html`: task, trial, method, the outcome in
    words and, where the trial was filmed, its video's path relative to the report (``videos``,
    by (task, trial, method); its final frame is the ``.png`` beside it)."""
    rows = []
    for r in sorted(records, key=lambda r: (r["task"], r["trial"], r["method"])):
        lift = r.get("lift_m")
        outcome = f"{'success' if r['success'] else 'failure'}: {r['reason']}" + ("" if lift is None else f", lift {100 * lift:.1f} cm")
        rows.append({"task": r["task"], "trial": r["trial"], "method": r["method"], "outcome": outcome,
                     "video": videos.get((r["task"], r["trial"], r["method"]))})
    return rows


def _trials_table(trials: Sequence[Mapping[str, Any]]) -> str:
    """Every trial's outcome, with links to its video and picture where it was filmed."""
    import html as html_lib

    if not trials:
        return ""
    body = []
    for t in trials:
        links = "—"
        if t.get("video"):
            video = html_lib.escape(t["video"], quote=True)
            picture = html_lib.escape(str(Path(t["video"]).with_suffix(".png").as_posix()), quote=True)
            links = f'<a href="{video}">video</a> · <a href="{picture}">picture</a>'
        body.append(f"<tr><td>{html_lib.escape(t['task'])}</td><td>{t['trial']}</td><td>{html_lib.escape(t['method'])}</td>"
                    f"<td>{html_lib.escape(t['outcome'])}</td><td>{links}</td></tr>")
    return ("<h2>Every trial</h2><table class='trials'><tr><th>task</th><th>trial</th><th>method</th><th>outcome</th>"
            f"<th>execution</th></tr>{''.join(body)}</table>")


def benchmark_html(results: dict[str, Any], path: Path, gallery: dict[str, npt.NDArray[np.uint8]] | None = None,
                   trials: Sequence[Mapping[str, Any]] = ()) -> Path:
    """A benchmark report: the success table shaped like the paper's (rows = methods, columns =
    tasks, the paper's rate in brackets), a grouped bar chart against the paper's numbers, a
    gallery of trial pictures (``gallery``: caption → RGB image, embedded as PNG) and every
    trial's outcome with links to its video and picture (``trials``: :func:`trial_rows`)."""
    import html as html_lib

    import plotly.graph_objects as go

    rows = results["rows"]
    tasks = list(dict.fromkeys(r["task"] for r in rows))
    methods = list(dict.fromkeys(r["method"] for r in rows))
    by = {(r["task"], r["method"]): r for r in rows}

    def pct(v: float | None) -> str:
        return "—" if v is None else f"{100 * v:.0f}"

    head = "".join(f"<th>{html_lib.escape(t)}</th>" for t in tasks)
    body = []
    for m in methods:
        cells = []
        for t in tasks:
            r = by.get((t, m))
            if r is None or not r["trials"]:
                cells.append("<td>—</td>")
                continue
            paper = r.get("paper_success_rate")
            cells.append(f"<td>{pct(r['success_rate'])}{'' if paper is None else f' [{pct(paper)}]'}</td>")
        body.append(f"<tr><th>{html_lib.escape(m)}</th>{''.join(cells)}</tr>")
    table = f"<table><tr><th>method</th>{head}</tr>{''.join(body)}</table>"

    fig = go.Figure()
    for m in methods:
        fig.add_trace(go.Bar(name=f"{m} (sim)", x=tasks, y=[100 * (by[(t, m)]["success_rate"] or 0) if (t, m) in by else None
                                                             for t in tasks]))
        paper = [by[(t, m)].get("paper_success_rate") if (t, m) in by else None for t in tasks]
        if any(v is not None for v in paper):
            fig.add_trace(go.Bar(name=f"{m} (paper, real robot)", x=tasks, y=[None if v is None else 100 * v for v in paper],
                                 marker_pattern_shape="/"))
    fig.update_layout(barmode="group", yaxis_title="success %", yaxis_range=[0, 105], height=480,
                      margin={"l": 50, "r": 10, "t": 30, "b": 120})
    chart = fig.to_html(include_plotlyjs=True, full_html=False)

    pictures = []
    for caption, image in (gallery or {}).items():
        pictures.append(f'<figure><img src="{png_data_uri(image)}"><figcaption>{html_lib.escape(caption)}'
                        "</figcaption></figure>")
    style = ("body{font-family:sans-serif;margin:20px} table{border-collapse:collapse} td,th{border:1px solid #ccc;"
             "padding:4px 8px;text-align:center} figure{display:inline-block;margin:8px} img{max-width:480px}")
    page = (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html_lib.escape(results['suite'])}</title>"
            f"<style>{style}</style></head><body><h1>Benchmark {html_lib.escape(results['suite'])}</h1>"
            "<p>Success rate in % over the trials in simulation; the paper's real-robot rate in brackets.</p>"
            f"{table}<h2>Against the paper</h2>{chart}<h2>Trials</h2>{''.join(pictures) or '<p>none</p>'}"
            f"{_trials_table(trials)}</body></html>")
    from sparsedff.atomic import atomic_file

    with atomic_file(Path(path)) as tmp:
        tmp.write_text(page, encoding="utf-8")
    return Path(path)
