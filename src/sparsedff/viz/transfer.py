"""``sparsedff viz transfer``: the demo hand on the source, the optimised hand on the target,
where the restarts ended, and the energy terms over the iterations.

Pictures (PNG, under ``out``): ``source_demo.png`` (the source cloud in its colours, the demo
hand's surface in orange), ``target_result.png`` (the target cloud, the optimised hand in blue,
the final palm positions of all restarts as black dots, the best one's path in grey),
``energy.png`` (each unweighted energy term of the best restart per iteration; needs a result
written with ``transfer --record``) and ``transfer.png`` (all in one). Hand surfaces are the
hand model's visual meshes posed by our FK.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from sparsedff.errors import InputError
from sparsedff.viz.render import cloud_image, grid, save_png

DEMO_RGB, RESULT_RGB, RESTART_RGB, PATH_RGB = (1.0, 0.55, 0.1), (0.15, 0.35, 0.95), (0.0, 0.0, 0.0), (0.5, 0.5, 0.5)


def hand_surface_points(hand: Any, pose: Any, spacing: int = 4) -> npt.NDArray[np.float64]:
    """(M, 3) world vertices of the hand's visual meshes at ``pose`` (every ``spacing``-th)."""
    import torch

    p, R, q = pose.to_arrays(hand)
    with torch.no_grad():
        T = hand.forward(torch.as_tensor(p)[None], torch.as_tensor(R)[None], torch.as_tensor(q)[None])[0].numpy()
    out = []
    for mesh in hand.surface_meshes():
        v = np.asarray(mesh.vertices, dtype=np.float64)[::spacing]
        Tl = T[mesh.link]
        out.append(v @ Tl[:3, :3].T + Tl[:3, 3])
    return np.concatenate(out) if out else np.zeros((0, 3))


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
    demo = hand_surface_points(hand_model, model.demo)
    save("source_demo", cloud_image(src_points, src_colors, "source: demo hand", size,
                                    overlay=(demo, np.tile(DEMO_RGB, (len(demo), 1)))))

    tgt = cleaned_cloud(target, model.config)
    mine = hand_surface_points(hand_model, pose)
    extra = [mine]
    colours = [np.tile(RESULT_RGB, (len(mine), 1))]
    record = raw.get("optimization") or {}
    if record.get("restart_positions"):
        ends = np.asarray(record["restart_positions"], dtype=np.float64)
        extra.append(ends)
        colours.append(np.tile(RESTART_RGB, (len(ends), 1)))
    if record.get("trajectory"):
        path = np.asarray(record["trajectory"]["positions"], dtype=np.float64)
        extra.append(path)
        colours.append(np.tile(PATH_RGB, (len(path), 1)))
    save("target_result", cloud_image(tgt.points, tgt.colors / 255.0, "target: optimised hand, restart ends", size,
                                      overlay=(np.concatenate(extra), np.concatenate(colours))))
    if record.get("history"):
        save("energy", energy_plot(record["history"], size))
    written.append(save_png(grid(panels, len(panels)), out / "transfer.png"))
    if html:
        from sparsedff.viz.html import transfer_html

        ends = np.asarray(record["restart_positions"]) if record.get("restart_positions") else None
        written.append(transfer_html(model, src_points, src_colors, tgt.points, tgt.colors / 255.0, pose, ends,
                                     out / "transfer.html", hand=hand_model))
    return written
