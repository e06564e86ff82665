"""``sparsedff sim``: render a simulated scene, execute a grasp or a touch, search a demo."""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Annotated

import typer

from sparsedff.cli._common import HandOption, VideoOption, _file_out, _hand, _say, _video_out
from sparsedff.errors import InputError
from sparsedff.validation import option_error

sim_app = typer.Typer(no_args_is_help=True, help="The simulated tabletop: render scenes.")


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
    mass: Annotated[float | None, typer.Option("--mass", help="A mesh's mass, kg (default: 500 kg/m³ × its volume, "
                                               "clamped to 0.05–1.5 kg; docs/objects.md).")] = None,
    density: Annotated[float | None, typer.Option("--density", help="A mesh's density, kg/m³ (not with --mass).")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", help="Print nothing.")] = False,
) -> None:
    """Render a tabletop with one object from 4 table-corner RGBD cameras into a scene directory."""
    from pydantic import ValidationError

    from sparsedff.sim.objects import LIBRARY_NAMES
    from sparsedff.sim.tabletop import SceneRequest, render_scene

    fields = dict(
        object=object, scale=scale, position=position, yaw_deg=yaw, quaternion_wxyz=quaternion,
        articulation=articulation, clutter=clutter, seed=seed, width=width, height=height,
    )
    if depth_noise_m is not None:
        fields["depth_noise_m"] = depth_noise_m
    if mass is not None and density is not None:
        raise InputError("--mass", "not with --density (give one)")
    if (mass is not None or density is not None) and object in LIBRARY_NAMES:
        raise InputError("--mass" if mass is not None else "--density", f"for a mesh file; {object} has its own mass")
    fields.update({k: v for k, v in (("mass_kg", mass), ("density", density)) if v is not None})
    try:
        request = SceneRequest(**fields)
    except ValidationError as exc:
        raise option_error(exc, {"yaw_deg": "--yaw", "quaternion_wxyz": "--quaternion", "mass_kg": "--mass"}) from None
    gt = render_scene(request, out)
    per_view = gt["timing_s"]["render_per_view"]
    _say(
        quiet,
        f"wrote {out} ({len(per_view)} views {width}×{height}, object {gt['object']['name']} "
        f"{gt['object']['mass_kg']:.3g} kg, "
        f"render {1000 * sum(per_view) / len(per_view):.0f} ms/view)",
    )


@sim_app.command("grasp")
def sim_grasp(
    scene: Annotated[Path, typer.Option("--scene", help="Simulated scene directory (with gt.json).")],
    pose: Annotated[Path, typer.Option("--pose", help="Hand pose or transfer result JSON.")],
    out: Annotated[Path | None, typer.Option("--out", help="Outcome JSON to write.")] = None,
    video: VideoOption = None,
    hand: HandOption = None,
    quiet: Annotated[bool, typer.Option("--quiet", help="Print nothing.")] = False,
) -> None:
    """Execute a hand pose in the scene's simulation: approach, close, lift, hold; report success."""
    from sparsedff.hand.pose import read_pose
    from sparsedff.sim.grasp import execute_grasp

    _file_out(out)
    video = _video_out(video)
    hand_model = _hand(hand)
    grasp_pose, warnings = read_pose(pose, hand_model, clamp=True)
    for w in warnings:
        print(f"sparsedff: warning: {pose}: {w}", file=sys.stderr)
    outcome = execute_grasp(scene, grasp_pose, hand=hand_model, out=out, source=pose, video=video)
    where = "".join(f", wrote {p}" for p in (out, video) if p is not None)
    _say(quiet, f"{'success' if outcome.success else 'failure'}: {outcome.reason}; lift {outcome.lift_m:.3f} m{where}")


@sim_app.command("touch")
def sim_touch(
    scene: Annotated[Path, typer.Option("--scene", help="Simulated scene directory (with gt.json).")],
    pose: Annotated[Path, typer.Option("--pose", help="Hand pose or transfer result JSON.")],
    part: Annotated[str, typer.Option("--part", help="Body part of the toy to touch (head, rear).")],
    out: Annotated[Path | None, typer.Option("--out", help="Outcome JSON to write.")] = None,
    video: VideoOption = None,
    hand: HandOption = None,
    quiet: Annotated[bool, typer.Option("--quiet", help="Print nothing.")] = False,
) -> None:
    """Execute a hand pose as a touch (approach, dwell) and report whether it touches the body part alone."""
    from sparsedff.hand.pose import read_pose
    from sparsedff.sim.touch import execute_touch

    _file_out(out)
    video = _video_out(video)
    hand_model = _hand(hand)
    touch_pose, warnings = read_pose(pose, hand_model, clamp=True)
    for w in warnings:
        print(f"sparsedff: warning: {pose}: {w}", file=sys.stderr)
    outcome = execute_touch(scene, touch_pose, part, hand=hand_model, out=out, source=pose, video=video)
    where = "".join(f", wrote {p}" for p in (out, video) if p is not None)
    fingers = ", ".join(outcome.fingers_on_part) or "no finger"
    elsewhere = f"; also touches {', '.join(outcome.elsewhere)}" if outcome.elsewhere else ""
    palm = "palm and " if outcome.palm_on_part else ""
    _say(quiet, f"{'success' if outcome.success else 'failure'}: {outcome.reason}; {palm}{fingers} on the {part}{elsewhere}{where}")


@sim_app.command("demo")
def sim_demo(
    scene: Annotated[Path, typer.Option("--scene", help="Simulated scene directory (with gt.json).")],
    out: Annotated[Path, typer.Option("--out", help="Demo hand pose JSON to write.")],
    seed: Annotated[int, typer.Option(help="Seed of the candidate search.")] = 0,
    touch: Annotated[str | None, typer.Option("--touch", help="Search a touch of this body part (head, rear) instead of a grasp.")] = None,
    workers: Annotated[int, typer.Option(help="Processes that judge candidates (the same demo for any number; "
                                          "default: the machine's cores, at most 4).")] = min(4, os.cpu_count() or 1),
    hand: HandOption = None,
    quiet: Annotated[bool, typer.Option("--quiet", help="Print nothing.")] = False,
) -> None:
    """Search a demonstration grasp (or, with --touch, a touch of a body part) that passes its test robustly."""
    from sparsedff.sim.demo_search import synthesize_demo
    from sparsedff.sim.touch_demo import synthesize_touch_demo

    if workers < 1:
        raise InputError("--workers", f"must be at least 1, got {workers}")
    _file_out(out)
    hand_model = _hand(hand)
    demo = (synthesize_demo(scene, seed=seed, hand=hand_model, workers=workers) if touch is None
            else synthesize_touch_demo(scene, touch, seed=seed, hand=hand_model, workers=workers))
    demo.write(out)
    _say(quiet, f"wrote {out}")
