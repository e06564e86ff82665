"""``sparsedff scene``: fuse a scene's views into a cloud, import the paper's reference capture."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from sparsedff.cli._common import _file_out, _say

scene_app = typer.Typer(no_args_is_help=True, help="Scene directories: import, fuse, inspect.")


@scene_app.command("fuse")
def scene_fuse(
    scene: Annotated[Path, typer.Argument(help="Scene directory.")],
    out: Annotated[Path, typer.Option("--out", help="Point cloud to write (.ply, with colours).")],
    mask: Annotated[bool, typer.Option(help="Keep only masked (object) pixels.")] = False,
    remove_table: Annotated[bool, typer.Option(help="Remove the table plane (RANSAC) and what lies below.")] = True,
    voxel_m: Annotated[float, typer.Option(help="Voxel size for downsampling, metres (0 = none).")] = 0.0,
    quiet: Annotated[bool, typer.Option("--quiet", help="Print nothing.")] = False,
) -> None:
    """Back-project and fuse a scene's views into one coloured point cloud."""
    from sparsedff.scene.clean import CloudConfig, prepare_cloud
    from sparsedff.scene.export import write_cloud_ply
    from sparsedff.scene.io import read_scene

    _file_out(out)
    data = read_scene(scene)
    cloud = prepare_cloud(data, CloudConfig(use_mask=mask, remove_table=remove_table, voxel_m=voxel_m))
    write_cloud_ply(cloud, out)
    counts = ", ".join(f"{v.name} {int((cloud.view_id == i).sum())}" for i, v in enumerate(data.views))
    _say(quiet, f"wrote {out}: {len(cloud.points)} points ({counts})")


@scene_app.command("import-reference")
def scene_import_reference(
    src: Annotated[Path, typer.Argument(help="Capture directory: one folder per camera serial.")],
    calibration: Annotated[Path, typer.Option("--calibration", help="multical calibration JSON.")],
    table_pose: Annotated[Path, typer.Option("--table-pose", help="YAML table pose (world_to_cam0).")],
    out: Annotated[Path, typer.Option("--out", help="Scene directory to write.")],
    quiet: Annotated[bool, typer.Option("--quiet", help="Print nothing.")] = False,
) -> None:
    """Convert the paper's reference capture layout (BGR .npy, mm depth, multical) to a scene."""
    from sparsedff.scene.reference import import_reference

    scene = import_reference(src, calibration, table_pose, out)
    _say(quiet, f"wrote {out} ({len(scene.views)} views)")
