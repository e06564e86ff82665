"""``sparsedff view``: a live, interactive 3D view of a model's field in the browser (viser)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from sparsedff.cli._common import HandOption, _out
from sparsedff.errors import InputError


def _result_scene(result: Path) -> Path | None:
    """The target scene a ``transfer`` result names (``inputs.scene``), if it names one."""
    try:
        scene = (json.loads(result.read_text(encoding="utf-8")).get("inputs") or {}).get("scene")
    except (OSError, ValueError, AttributeError):
        return None  # read_pose reports what is wrong with the file
    return Path(scene) if isinstance(scene, str) and (Path(scene) / "scene.json").is_file() else None


def view_command(
    model: Annotated[Path, typer.Option("--model", help="Model directory from `fit`.")],
    scene: Annotated[Path | None, typer.Option("--scene", help="A target scene to show beside the source "
                                                              "(default: the --result's target).")] = None,
    result: Annotated[Path | None, typer.Option("--result", help="A `transfer` result on the target: its hand and "
                                                                "restart ends (those need `transfer --record`).")] = None,
    source: Annotated[Path | None, typer.Option("--source", help="The source scene (default: the one the model was "
                                                                "fitted on).")] = None,
    hand: HandOption = None,
    host: Annotated[str, typer.Option("--host", help="Address to listen on (0.0.0.0: every interface).")] = "127.0.0.1",
    port: Annotated[int, typer.Option("--port", help="Port to listen on.")] = 8080,
) -> None:
    """Serve an interactive 3D view of the field: the clouds in RGB, raw or refined PCA, or
    similarity to the demo region, the pruned points, the demo and transferred hands. Blocks
    until Ctrl-C."""
    from sparsedff.model import load_model
    from sparsedff.scene.io import read_scene
    from sparsedff.viz.viewer import check_address, serve_forever, serve_view

    check_address(host, port)
    fitted = load_model(model)
    src_path = source if source is not None else Path(str(fitted.info.get("scene", "")))
    if not (src_path / "scene.json").is_file():
        raise InputError(src_path if str(src_path) else "--source", "source scene not found (give it with --source)")
    if scene is None and result is not None:
        scene = _result_scene(result)
    viewer = serve_view(fitted, read_scene(src_path), read_scene(scene) if scene is not None else None, result=result,
                        hand=hand, host=host, port=port)
    _out.print(f"serving on {viewer.url} (Ctrl-C to stop)")
    serve_forever(viewer)
