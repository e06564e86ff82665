"""The ``sparsedff`` command line (DESIGN §3.1).

Exit codes: 0 done; 2 bad input or usage, with one line ``sparsedff: error: <what>`` on stderr;
1 an internal error (set ``SPARSEDFF_DEBUG=1`` for the traceback). Commands that fail leave no
partial output behind.
"""

from __future__ import annotations

import os
import sys
import traceback
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from typer.exceptions import TyperException

from sparsedff.errors import InputError

app = typer.Typer(
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    help="SparseDFF: sparse-view distilled feature fields for one-shot dexterous grasp transfer.",
)
sim_app = typer.Typer(no_args_is_help=True, help="The simulated tabletop: render scenes.")
scene_app = typer.Typer(no_args_is_help=True, help="Scene directories: import, fuse, inspect.")
app.add_typer(sim_app, name="sim")
app.add_typer(scene_app, name="scene")

_out = Console(highlight=False, soft_wrap=True)


def _say(quiet: bool, message: str) -> None:
    if not quiet:
        _out.print(message)


@sim_app.command("scene")
def sim_scene(
    object: Annotated[str, typer.Option("--object", help="Library object name or a mesh path (.obj, .stl, .ply).")],
    out: Annotated[Path, typer.Option("--out", help="Scene directory to write.")],
    scale: Annotated[float, typer.Option(help="Uniform object scale.")] = 1.0,
    position: Annotated[
        tuple[float, float, float] | None,
        typer.Option(help="Object origin X Y Z before settling, metres (Z only raises the drop height)."),
    ] = None,
    yaw: Annotated[float, typer.Option(help="Rotation about world z, degrees.")] = 0.0,
    quaternion: Annotated[
        tuple[float, float, float, float] | None, typer.Option(help="Initial orientation W X Y Z.")
    ] = None,
    articulation: Annotated[int | None, typer.Option(help="Seed of a random pose for articulated toys.")] = None,
    clutter: Annotated[int | None, typer.Option(help="Number of distractor objects.")] = None,
    seed: Annotated[int, typer.Option(help="Seed of the clutter layout and depth noise.")] = 0,
    depth_noise_m: Annotated[float | None, typer.Option(help="Depth noise σ at 1 m, metres (0 = perfect).")] = None,
    width: Annotated[int, typer.Option(help="Image width, pixels.")] = 640,
    height: Annotated[int, typer.Option(help="Image height, pixels.")] = 480,
    quiet: Annotated[bool, typer.Option("--quiet", help="Print nothing.")] = False,
) -> None:
    """Render a tabletop with one object from 4 table-corner RGBD cameras into a scene directory."""
    from pydantic import ValidationError

    from sparsedff.sim.tabletop import SceneRequest, render_scene

    fields = dict(
        object=object, scale=scale, position=position, yaw_deg=yaw, quaternion_wxyz=quaternion,
        articulation=articulation, clutter=clutter, seed=seed, width=width, height=height,
    )
    if depth_noise_m is not None:
        fields["depth_noise_m"] = depth_noise_m
    try:
        request = SceneRequest(**fields)
    except ValidationError as exc:
        first = exc.errors()[0]
        raise InputError("--" + str(first["loc"][0]).replace("_", "-"), first["msg"].lower()) from None
    gt = render_scene(request, out)
    per_view = gt["timing_s"]["render_per_view"]
    _say(
        quiet,
        f"wrote {out} ({len(per_view)} views {width}×{height}, object {gt['object']['name']}, "
        f"render {1000 * sum(per_view) / len(per_view):.0f} ms/view)",
    )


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


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns (and, as a console script, exits with) the exit code."""
    try:
        result = app(args=argv, prog_name="sparsedff", standalone_mode=False)
    except typer.Exit as exc:
        return int(exc.exit_code)
    except (typer.Abort, KeyboardInterrupt):
        print("sparsedff: error: interrupted", file=sys.stderr)
        return 130
    except TyperException as exc:  # usage errors: unknown command, missing or bad option
        message = exc.format_message().strip()
        if message:  # (no message: the help was shown for a bare group)
            print(f"sparsedff: error: {message.splitlines()[0]}", file=sys.stderr)
        return int(getattr(exc, "exit_code", 2))
    except InputError as exc:
        print(f"sparsedff: error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # an internal error: one line, traceback only on request
        if os.environ.get("SPARSEDFF_DEBUG"):
            traceback.print_exc()
        print(f"sparsedff: internal error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    return result if isinstance(result, int) else 0


def run() -> None:
    """Console-script entry point."""
    sys.exit(main())
