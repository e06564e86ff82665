"""``sparsedff viz transfer``: the demo hand on the source, the optimised hand on the target,
where the restarts ended, and the energy terms over the iterations.

Pictures (PNG, under ``out``): ``source_demo.png`` (the source cloud in its colours, the demo
hand in orange), ``target_result.png`` (the target cloud, the optimised hand in blue, the final
palm positions of all restarts as black balls, the best one's path in grey), ``energy.png``
(each unweighted energy term of the best restart per iteration; needs a result written with
``transfer --record``) and ``transfer.png`` (all in one). The hands are the hand model's visual
meshes posed by our FK and the clouds small spheres, rendered by MuJoCo
(:func:`sparsedff.viz.mesh_render.render_view`) from the viewpoint of the HTML report.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from sparsedff.errors import InputError
from sparsedff.viz.colors import DEMO_RGB, PATH_RGB, RESTART_RGB, RESULT_RGB
from sparsedff.viz.mesh_render import Dots, dot_radius, hand_surface, render_view
from sparsedff.viz.render import grid, save_png

#: Radii of the restarts' end points and of the best restart's path in the pictures, metres.
RESTART_RADIUS_M, PATH_RADIUS_M = 0.006, 0.003


def energy_plot(history: dict[str, list[float | None]], size: tuple[int, int] = (480, 400)) -> npt.NDArray[np.uint8]:
    """(H, W, 3) line plot of each term per iteration (log scale where positive)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(size[0] / 100, size[1] / 100), dpi=100)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    for name, values in history.items():
        y = np.array([np.nan if v is None else v for v in values], dtype=np.float64)
        if np.isfinite(y).any() and np.nanmax(y) > 0:
            ax.plot(np.arange(len(y)), np.where(y > 0, y, np.nan), label=name, linewidth=1.2)
    ax.set_yscale("log")
    ax.set_xlabel("iteration")
    ax.set_ylabel("energy term (unweighted)")
    ax.set_title("best restart", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def transfer_panels(
    hand: Any,
    demo: Any,
    pose: Any,
    source: tuple[npt.ArrayLike, npt.ArrayLike],
    target: tuple[npt.ArrayLike, npt.ArrayLike],
    record: dict[str, Any],
    size: tuple[int, int] = (480, 400),
) -> dict[str, npt.NDArray[np.uint8]]:
    """The pictures of the module docstring, by name (``source_demo``, ``target_result`` and,
    when ``record`` has a history, ``energy``), each (H, W, 3) uint8.

    Args:
        hand: the hand model; ``demo`` its pose on the source, ``pose`` the transferred one.
        source, target: each cloud's (N, 3) world points and (N, 3) RGB colours in [0, 1].
        record: the result's ``optimization`` record (``transfer --record``), or empty.
    """
    src_points, src_colors = np.asarray(source[0], dtype=np.float64), np.asarray(source[1], dtype=np.float64)
    tgt_points, tgt_colors = np.asarray(target[0], dtype=np.float64), np.asarray(target[1], dtype=np.float64)
    panels = {"source_demo": render_view([hand_surface(hand, demo, DEMO_RGB)],
                                         [Dots(src_points, src_colors, dot_radius(src_points))], "source: demo hand", size)}
    dots = [Dots(tgt_points, tgt_colors, dot_radius(tgt_points))]
    if record.get("restart_positions"):
        dots.append(Dots.uniform(record["restart_positions"], RESTART_RGB, RESTART_RADIUS_M))
    if record.get("trajectory"):
        dots.append(Dots.uniform(record["trajectory"]["positions"], PATH_RGB, PATH_RADIUS_M))
    panels["target_result"] = render_view([hand_surface(hand, pose, RESULT_RGB)], dots,
                                          "target: optimised hand, restart ends", size)
    if record.get("history"):
        panels["energy"] = energy_plot(record["history"], size)
    return panels


def transfer_pictures(result_path: Path, out: Path, size: tuple[int, int] = (480, 400), html: bool = False,
                      hand: str | Path | None = None) -> list[Path]:
    """Write the pictures of the module docstring for a ``transfer`` result; returns their paths.
    ``html`` adds ``transfer.html`` (:func:`sparsedff.viz.html.transfer_html`); ``hand`` is the
    hand (a built-in name or description file; default: the one the model recorded).

    Raises:
        InputError: when the result does not name a readable model and scene (``inputs``).
    """
    from sparsedff.hand.hands import recorded_hand
    from sparsedff.hand.pose import read_pose
    from sparsedff.model import load_model
    from sparsedff.outputs import output_folder
    from sparsedff.pipeline import cleaned_cloud
    from sparsedff.scene.io import read_scene

    result_path = Path(result_path)
    pose, _ = read_pose(result_path)
    raw = json.loads(result_path.read_text())
    inputs = raw.get("inputs") or {}
    if "model" not in inputs or "scene" not in inputs:
        raise InputError(result_path, "no inputs.model / inputs.scene: not a transfer result")
    model = load_model(Path(inputs["model"]))
    hand_model = recorded_hand(model.info, hand)
    pose, _ = pose.validate(hand_model, result_path)
    target = read_scene(Path(inputs["scene"]))
    out = output_folder(Path(out))
    written, panels = [], []

    def save(name: str, image: npt.NDArray[np.uint8]) -> None:
        written.append(save_png(image, out / f"{name}.png"))
        panels.append(image)

    src_points = model.source.points
    src_colors = np.full((len(src_points), 3), 0.6)
    source_dir = Path(str(model.info.get("scene", "")))
    if (source_dir / "scene.json").is_file():
        cloud = cleaned_cloud(read_scene(source_dir), model.config)
        src_points, src_colors = cloud.points, cloud.colors / 255.0
    tgt = cleaned_cloud(target, model.config)
    record = raw.get("optimization") or {}
    for name, image in transfer_panels(hand_model, model.demo, pose, (src_points, src_colors),
                                       (tgt.points, tgt.colors / 255.0), record, size).items():
        save(name, image)
    written.append(save_png(grid(panels, len(panels)), out / "transfer.png"))
    if html:
        from sparsedff.viz.html import transfer_html

        ends = np.asarray(record["restart_positions"]) if record.get("restart_positions") else None
        written.append(transfer_html(model, src_points, src_colors, tgt.points, tgt.colors / 255.0, pose, ends,
                                     out / "transfer.html", hand=hand_model))
    return written
