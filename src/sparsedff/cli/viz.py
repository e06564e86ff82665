"""``sparsedff viz``: pictures of a model's feature field and of a transfer."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from sparsedff.cli._common import HandOption, _say
from sparsedff.errors import InputError

viz_app = typer.Typer(no_args_is_help=True, help="Pictures of feature fields.")


@viz_app.command("field")
def viz_field(
    model: Annotated[Path, typer.Option("--model", help="Model directory from `fit`.")],
    out: Annotated[Path, typer.Option("--out", help="Directory for the PNG pictures.")],
    scene: Annotated[Path | None, typer.Option("--scene", help="A target scene to show beside the source.")] = None,
    source: Annotated[Path | None, typer.Option("--source", help="The source scene (default: the one the model was fitted on).")] = None,
    ply: Annotated[bool, typer.Option("--ply", help="Also write the PCA-coloured clouds as PLY.")] = False,
    html: Annotated[bool, typer.Option("--html", help="Also write field.html, an interactive 3D report.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", help="Print nothing.")] = False,
) -> None:
    """Feature PCA pictures (raw vs refined, pruning) and the similarity to the demo region."""
    from sparsedff.model import load_model
    from sparsedff.scene.io import read_scene
    from sparsedff.viz.field import field_pictures

    fitted = load_model(model)
    src_path = source if source is not None else Path(str(fitted.info.get("scene", "")))
    if not (src_path / "scene.json").is_file():
        raise InputError(src_path if str(src_path) else "--source", "source scene not found (give it with --source)")
    written = field_pictures(fitted, out, read_scene(src_path), read_scene(scene) if scene is not None else None, ply=ply,
                             html=html)
    _say(quiet, f"wrote {len(written)} files to {out}")


@viz_app.command("transfer")
def viz_transfer(
    result: Annotated[Path, typer.Option("--result", help="Result JSON from `transfer` (use --record there for curves).")],
    out: Annotated[Path, typer.Option("--out", help="Directory for the PNG pictures.")],
    html: Annotated[bool, typer.Option("--html", help="Also write transfer.html, an interactive 3D report.")] = False,
    hand: HandOption = None,
    quiet: Annotated[bool, typer.Option("--quiet", help="Print nothing.")] = False,
) -> None:
    """The demo hand on the source, the optimised hand on the target, restart ends and energy curves."""
    from sparsedff.viz.transfer import transfer_pictures

    written = transfer_pictures(result, out, html=html, hand=hand)
    _say(quiet, f"wrote {len(written)} files to {out}")
