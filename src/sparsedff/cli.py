"""The ``sparsedff`` command line (DESIGN §3.1).

Exit codes: 0 done; 2 bad input or usage, or a fault of the machine (a full disk, a read-only
file system, a permission: :data:`sparsedff.errors.ENVIRONMENT_ERRNOS`), with one line
``sparsedff: error: <what>`` on stderr; 1 an internal error (set ``SPARSEDFF_DEBUG=1`` for the
traceback); 130 / 143 interrupted by SIGINT / SIGTERM, with one line ``sparsedff: error: interrupted`` / ``terminated``. Commands
that fail or are interrupted leave no partial output behind: both signals unwind the command
(:mod:`sparsedff.interrupt`), so the temporary outputs are removed and the previous ones stay.
"""

from __future__ import annotations

import os
import signal
import sys
import traceback
from dataclasses import replace
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from typer.exceptions import TyperException

from sparsedff.errors import InputError, environment_fault
from sparsedff.interrupt import Interrupted, raise_interrupted, signal_actions
from sparsedff.methods import DEFAULT_METHOD, LEGACY_VARIANTS, METHODS
from sparsedff.overrides import parse_overrides
from sparsedff.validation import option_error

METHOD_NAMES = tuple(METHODS)

app = typer.Typer(
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    help="SparseDFF: sparse-view distilled feature fields for one-shot dexterous grasp transfer.",
)
sim_app = typer.Typer(no_args_is_help=True, help="The simulated tabletop: render scenes.")
scene_app = typer.Typer(no_args_is_help=True, help="Scene directories: import, fuse, inspect.")
bench_app = typer.Typer(no_args_is_help=True, help="Benchmarks with figures: correspondence, grasping.")
app.add_typer(sim_app, name="sim")
app.add_typer(scene_app, name="scene")
viz_app = typer.Typer(no_args_is_help=True, help="Pictures of feature fields.")
app.add_typer(bench_app, name="bench")
app.add_typer(viz_app, name="viz")

_out = Console(highlight=False, soft_wrap=True)


def _file_out(*paths: Path | None) -> None:
    """Refuse file outputs that cannot be written before any work is done."""
    from sparsedff.outputs import claim_file

    for path in paths:
        if path is not None:
            claim_file(path)


def _say(quiet: bool, message: str) -> None:
    if not quiet:
        _out.print(message)


@app.command("demo")
def demo_command(
    out: Annotated[Path, typer.Option("--out", help="Directory for the scenes, model, result and outcome.")] = Path("out/demo"),
    quick: Annotated[bool, typer.Option("--quick", help="Small version (320×240, short training and optimisation).")] = False,
    trial: Annotated[int, typer.Option(help="Which target placement of the bowl1_to_mug task.", min=0)] = 0,
    method: Annotated[str, typer.Option(help=f"Named method: {', '.join(METHOD_NAMES)}.")] = DEFAULT_METHOD,
    quiet: Annotated[bool, typer.Option("--quiet", help="Print nothing.")] = False,
) -> None:
    """The whole pipeline on Bowl1 → Mug: render, demo, fit, transfer, execute; print success."""
    from sparsedff.end_to_end import DemoSettings, run_demo
    from sparsedff.methods import get_method

    get_method(method)  # an unknown name is one line naming --method
    settings = DemoSettings.quick(trial, method) if quick else DemoSettings(trial=trial, method=method)
    summary = run_demo(out, settings, log=lambda m: _say(quiet, m))
    p = summary["paths"]
    verdict = "success" if summary["success"] else "failure"
    _say(quiet, f"{summary['task']}: {verdict} ({summary['reason']}, lift {100 * summary['lift_m']:.1f} cm) "
               f"in {sum(summary['timing_s'].values()):.0f} s")
    for key in ("source", "target", "model", "result", "outcome", "summary"):
        _say(quiet, f"  {key:8s} {p[key]}")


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
        raise option_error(exc, {"yaw_deg": "--yaw", "quaternion_wxyz": "--quaternion"}) from None
    gt = render_scene(request, out)
    per_view = gt["timing_s"]["render_per_view"]
    _say(
        quiet,
        f"wrote {out} ({len(per_view)} views {width}×{height}, object {gt['object']['name']}, "
        f"render {1000 * sum(per_view) / len(per_view):.0f} ms/view)",
    )


@sim_app.command("grasp")
def sim_grasp(
    scene: Annotated[Path, typer.Option("--scene", help="Simulated scene directory (with gt.json).")],
    pose: Annotated[Path, typer.Option("--pose", help="Hand pose or transfer result JSON.")],
    out: Annotated[Path | None, typer.Option("--out", help="Outcome JSON to write.")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", help="Print nothing.")] = False,
) -> None:
    """Execute a hand pose in the scene's simulation: approach, close, lift, hold; report success."""
    from sparsedff.hand import shadow_hand
    from sparsedff.hand.pose import read_pose
    from sparsedff.sim.grasp import execute_grasp

    _file_out(out)
    hand = shadow_hand()
    grasp_pose, warnings = read_pose(pose, hand, clamp=True)
    for w in warnings:
        print(f"sparsedff: warning: {pose}: {w}", file=sys.stderr)
    outcome = execute_grasp(scene, grasp_pose, hand=hand, out=out, source=pose)
    where = f", wrote {out}" if out is not None else ""
    _say(quiet, f"{'success' if outcome.success else 'failure'}: {outcome.reason}; lift {outcome.lift_m:.3f} m{where}")


@sim_app.command("touch")
def sim_touch(
    scene: Annotated[Path, typer.Option("--scene", help="Simulated scene directory (with gt.json).")],
    pose: Annotated[Path, typer.Option("--pose", help="Hand pose or transfer result JSON.")],
    part: Annotated[str, typer.Option("--part", help="Body part of the toy to touch (head, rear).")],
    out: Annotated[Path | None, typer.Option("--out", help="Outcome JSON to write.")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", help="Print nothing.")] = False,
) -> None:
    """Execute a hand pose as a touch (approach, dwell) and report whether it touches the body part alone."""
    from sparsedff.hand import shadow_hand
    from sparsedff.hand.pose import read_pose
    from sparsedff.sim.touch import execute_touch

    _file_out(out)
    hand = shadow_hand()
    touch_pose, warnings = read_pose(pose, hand, clamp=True)
    for w in warnings:
        print(f"sparsedff: warning: {pose}: {w}", file=sys.stderr)
    outcome = execute_touch(scene, touch_pose, part, hand=hand, out=out, source=pose)
    where = f", wrote {out}" if out is not None else ""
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
    quiet: Annotated[bool, typer.Option("--quiet", help="Print nothing.")] = False,
) -> None:
    """Search a demonstration grasp (or, with --touch, a touch of a body part) that passes its test robustly."""
    from sparsedff.sim.demo_search import synthesize_demo
    from sparsedff.sim.touch_demo import synthesize_touch_demo

    _file_out(out)
    demo = synthesize_demo(scene, seed=seed) if touch is None else synthesize_touch_demo(scene, touch, seed=seed)
    demo.write(out)
    _say(quiet, f"wrote {out}")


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


HandOption = Annotated[Path | None, typer.Option("--hand", help="Another hand's MJCF (default: the Shadow Hand).")]
HandRootOption = Annotated[str | None, typer.Option("--hand-root", help="Root body of --hand (its wrist frame).")]


def _hand(path: Path | None, root: str | None):
    """The Shadow Hand, or the MJCF hand given by ``--hand`` rooted at ``--hand-root``."""
    from sparsedff.hand import shadow_hand
    from sparsedff.hand.model import HandModel

    if path is None:
        if root is not None:
            raise InputError("--hand-root", "needs --hand")
        return shadow_hand()
    if root is None:
        raise InputError("--hand", "needs --hand-root, the name of the hand's root body")
    return HandModel.from_mjcf(path, root_body=root)


@app.command("fit")
def fit_command(
    scene: Annotated[Path, typer.Option("--scene", help="Source scene directory.")],
    demo: Annotated[Path, typer.Option("--demo", help="Demo hand pose JSON on the source scene.")],
    out: Annotated[Path, typer.Option("--out", help="Model directory to write.")],
    backbone: Annotated[str | None, typer.Option(help="2D backbone name or a local DINOv2 directory.")] = None,
    iterations: Annotated[int | None, typer.Option(help="Refinement training iterations.", min=1)] = None,
    seed: Annotated[int | None, typer.Option(help="Training seed.")] = None,
    method: Annotated[
        str, typer.Option(help=f"Named method (sparsedff.methods): {', '.join(METHOD_NAMES)}.")
    ] = DEFAULT_METHOD,
    no_refine: Annotated[bool, typer.Option("--no-refine", help="Skip the refinement network φ.")] = False,
    no_prune: Annotated[bool, typer.Option("--no-prune", help="Skip feature-voting pruning.")] = False,
    clamp: Annotated[bool, typer.Option("--clamp", help="Clamp demo joints outside their limits (with a warning).")] = False,
    align_views: Annotated[
        bool, typer.Option("--align-views", help="Refine the views' calibration by multi-view ICP (source and targets).")
    ] = False,
    hand: HandOption = None,
    hand_root: HandRootOption = None,
    quiet: Annotated[bool, typer.Option("--quiet", help="Print nothing.")] = False,
) -> None:
    """Build the source feature field and train the refinement network; write the model directory."""
    from sparsedff.hand.pose import read_pose
    from sparsedff.methods import get_method, method_from_switches
    from sparsedff.model import MODEL_OUTPUT, save_model
    from sparsedff.outputs import claim_directory
    from sparsedff.pipeline import fit
    from sparsedff.scene.io import read_scene

    chosen = get_method(method)
    config = method_from_switches(chosen.refine and not no_refine, chosen.prune and not no_prune).fit_config()
    updates: dict[str, object] = {}
    if backbone is not None:
        updates["backbone"] = backbone
    if config.refine is not None and (iterations is not None or seed is not None):
        refine_updates = {k: v for k, v in (("iterations", iterations), ("seed", seed)) if v is not None}
        updates["refine"] = config.refine.model_copy(update=refine_updates)
    if align_views:
        updates["cloud"] = config.cloud.model_copy(update={"align_views": True})
    config = config.model_copy(update=updates)

    pose, warnings = read_pose(demo, _hand(hand, hand_root), clamp=clamp)
    for w in warnings:
        print(f"sparsedff: warning: {demo}: {w}", file=sys.stderr)
    source = read_scene(scene)
    claim_directory(out, MODEL_OUTPUT)  # a foreign --out is refused before the fit, not after it
    with _progress(quiet, "training φ", config.refine.iterations if config.refine else 0) as advance:
        model = fit(source, pose, config, progress=advance)
    save_model(model, out)
    t = model.info["timing_s"]
    _say(
        quiet,
        f"wrote {out}: {model.info['points']} points, features {t['features']:.1f} s, "
        f"refine {t['refine']:.1f} s, prune {t['prune']:.1f} s",
    )


@app.command("corr")
def corr_command(
    model: Annotated[Path, typer.Option("--model", help="Model directory from `fit`.")],
    scene: Annotated[Path, typer.Option("--scene", help="Target scene directory.")],
    points: Annotated[Path, typer.Option("--points", help="(N, 3) float .npy of source-scene world points.")],
    out: Annotated[Path, typer.Option("--out", help="(N, 3) .npy of matched target points.")],
    quiet: Annotated[bool, typer.Option("--quiet", help="Print nothing.")] = False,
) -> None:
    """For each source point, the target-cloud point whose feature is nearest to the source field's."""
    import numpy as np

    from sparsedff.atomic import atomic_file
    from sparsedff.model import load_model
    from sparsedff.pipeline import correspond, scene_features
    from sparsedff.scene.io import read_scene

    _file_out(out)
    queries = _read_points(points)
    fitted = load_model(model)
    target = scene_features(fitted, read_scene(scene))
    matched = correspond(fitted, target, queries)
    with atomic_file(out) as tmp:
        np.save(tmp, matched)
    _say(quiet, f"wrote {out}: {len(matched)} correspondences")


@app.command("transfer")
def transfer_command(
    model: Annotated[Path, typer.Option("--model", help="Model directory from `fit`.")],
    scene: Annotated[Path, typer.Option("--scene", help="Target scene directory.")],
    out: Annotated[Path, typer.Option("--out", help="Result hand pose JSON to write.")],
    restarts: Annotated[int | None, typer.Option(help="Restarts optimised as one batch.", min=1)] = None,
    iterations: Annotated[int | None, typer.Option(help="Adam iterations (paper: 300).", min=0)] = None,
    seed: Annotated[int | None, typer.Option(help="Seed of the initialisation and sampling.")] = None,
    no_feature_init: Annotated[
        bool, typer.Option("--no-feature-init", help="Skip the feature-guided rigid initial guess.")
    ] = False,
    surface_distance_weight: Annotated[
        float | None,
        typer.Option(help="λdist of the surface-distance term, per metre (0 = the paper's energy).", min=0.0),
    ] = None,
    joint_prior_weight: Annotated[
        float | None, typer.Option(help="λprior of the joint-prior term, per radian (0 = off).", min=0.0)
    ] = None,
    record: Annotated[bool, typer.Option("--record", help="Keep the optimisation's history in the result (for viz).")] = False,
    threads: Annotated[
        int | None, typer.Option(help="Threads of the optimiser (default: torch's, one per core).", min=1)
    ] = None,
    no_halving: Annotated[
        bool, typer.Option("--no-halving", help="Run every restart to the end (no successive halving; 3-4× slower).")
    ] = False,
    no_closing: Annotated[
        bool, typer.Option("--no-closing", help="Return the optimum as it is (no palm advance and finger closing onto the target).")
    ] = False,
    hand: HandOption = None,
    hand_root: HandRootOption = None,
    quiet: Annotated[bool, typer.Option("--quiet", help="Print nothing.")] = False,
) -> None:
    """Transfer the model's demo grasp to a new scene by optimising the hand on the feature field."""
    from sparsedff.hand.init import InitConfig
    from sparsedff.hand.optimize import OptimizeConfig
    from sparsedff.model import load_model
    from sparsedff.scene.io import read_scene
    from sparsedff.grasp_transfer import transfer

    _file_out(out)
    fitted = load_model(model)
    hand_model = _hand(hand, hand_root)
    fitted_demo, _ = fitted.demo.validate(hand_model, model / "demo.json")
    fitted = replace(fitted, demo=fitted_demo)
    target = read_scene(scene)
    opt_updates: dict[str, object] = {
        k: v for k, v in (("restarts", restarts), ("iterations", iterations), ("seed", seed), ("threads", threads))
        if v is not None
    }
    weights = {k: v for k, v in (("surface_distance", surface_distance_weight), ("joint_prior", joint_prior_weight))
               if v is not None}
    if weights:
        opt_updates["weights"] = OptimizeConfig().weights.model_copy(update=weights)
    if record:
        opt_updates["record_terms"] = True
    if no_halving:
        opt_updates["halve_at"] = ()
    init_updates: dict[str, object] = {"feature_guided": not no_feature_init}
    if seed is not None:
        init_updates["seed"] = seed
    result = transfer(
        fitted,
        target,
        hand_model,
        OptimizeConfig().model_copy(update=opt_updates),
        InitConfig().model_copy(update=init_updates),
        inputs={"model": str(model), "scene": str(scene)},
        closing=_closing_config(no_closing, None),
    )
    result.pose.write(out)
    e = result.pose.energy or {}
    t = result.pose.timing_s or {}
    _say(
        quiet,
        f"wrote {out}: energy {e.get('total', float('nan')):.4f} (feature {e.get('feature', float('nan')):.4f}), "
        f"optimise {t.get('optimize', float('nan')):.1f} s, total {t.get('total', float('nan')):.1f} s",
    )


def _closing_config(off: bool, overrides: list[str] | None):
    """The :class:`~sparsedff.hand.closing.ClosingConfig` of ``--no-closing`` and ``--closing KEY=VALUE``."""
    from pydantic import ValidationError

    from sparsedff.hand.closing import ClosingConfig

    fields = parse_overrides(overrides or [], "--closing")
    if off:
        fields["enabled"] = False
    try:
        return ClosingConfig(**fields)
    except ValidationError as exc:
        raise option_error(exc, override="--closing") from None


def _corr_methods(methods: str | None, variants: str | None) -> list[str] | None:
    """``bench corr``'s methods: ``--methods``, or the deprecated ``--variants`` (its former
    names mapped to the registry's; a warning says so)."""
    if variants is None:
        return _csv(methods, "--methods")
    if methods is not None:
        raise InputError("--variants", "is the deprecated spelling of --methods; give only --methods")
    names = _csv(variants, "--variants") or []
    if bad := [v for v in names if v not in LEGACY_VARIANTS and v not in METHODS]:
        raise InputError("--variants", f"unknown variant(s) {', '.join(bad)}; valid: {', '.join(dict.fromkeys([*LEGACY_VARIANTS, *METHODS]))}")
    mapped = [LEGACY_VARIANTS.get(v, v) for v in names]
    print(f"sparsedff: warning: --variants is deprecated; use --methods {','.join(mapped)}", file=sys.stderr)
    return mapped


def _csv(value: str | None, option: str, kind: type = str) -> list | None:
    """``"a,b"`` → ``["a", "b"]`` (converted by ``kind``); ``None`` stays ``None``."""
    if value is None:
        return None
    items = [v.strip() for v in value.split(",") if v.strip()]
    try:
        return [kind(v) for v in items]
    except ValueError:
        raise InputError(option, f"expected a comma-separated list of {kind.__name__}, got {value!r}") from None


@bench_app.command("corr")
def bench_corr(
    out: Annotated[Path, typer.Option("--out", help="Output directory (results.json, report.md).")],
    quick: Annotated[bool, typer.Option("--quick", help="Small smoke run: box1 and bowl1_to_bowl2, 2 poses, 320×240.")] = False,
    tasks: Annotated[str | None, typer.Option(help="Comma-separated task names (default: all).")] = None,
    backbones: Annotated[str | None, typer.Option(help="Comma-separated backbones (default: the fit default).")] = None,
    methods: Annotated[str | None, typer.Option(help=f"Comma-separated of {','.join(METHOD_NAMES)} (default: all).")] = None,
    variants: Annotated[str | None, typer.Option(hidden=True, help="Deprecated spelling of --methods (full = sparsedff, neither = dff).")] = None,
    noise: Annotated[str | None, typer.Option(help="Comma-separated depth-noise σ at 1 m, metres.")] = None,
    seeds: Annotated[str | None, typer.Option(help="Comma-separated training seeds.")] = None,
    split: Annotated[str, typer.Option(help="test (report) or val (choose defaults).")] = "test",
    poses: Annotated[int | None, typer.Option(help="Target scenes per task.", min=1)] = None,
    width: Annotated[int | None, typer.Option(help="Render width, pixels.", min=16)] = None,
    height: Annotated[int | None, typer.Option(help="Render height, pixels.", min=16)] = None,
    iterations: Annotated[int | None, typer.Option(help="φ training iterations.", min=1)] = None,
    cache: Annotated[Path | None, typer.Option(help="Cache of scenes, features and trained φ.")] = None,
    refine: Annotated[list[str] | None, typer.Option(help="Override a RefineConfig field: KEY=VALUE (repeatable).")] = None,
    prune: Annotated[list[str] | None, typer.Option(help="Override a PruneConfig field: KEY=VALUE (repeatable).")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", help="Print nothing.")] = False,
) -> None:
    """Dense correspondence against the simulation's ground truth, per backbone and ablation."""
    from sparsedff.bench.corr import main_corr

    command = "sparsedff " + " ".join(sys.argv[1:]) if sys.argv[1:3] == ["bench", "corr"] else None
    main_corr(
        out, quick=quick, tasks=_csv(tasks, "--tasks"), backbones=_csv(backbones, "--backbones"),
        methods=_corr_methods(methods, variants), noise=_csv(noise, "--noise", float), seeds=_csv(seeds, "--seeds", int),
        split=split, poses=poses, width=width, height=height, iterations=iterations, cache=cache, quiet=quiet,
        refine=parse_overrides(refine or [], "--refine"), prune=parse_overrides(prune or [], "--prune"), command=command,
    )
    _say(quiet, f"wrote {out}/results.json and {out}/report.md")


#: ``bench run``'s flags of the :class:`~sparsedff.bench.run_config.RunSettings` fields not named
#: after them (:func:`~sparsedff.validation.option_flag`).
RUN_FLAGS = {
    "surface_distance": "--surface-distance-weight", "joint_prior": "--joint-prior-weight",
    "sensor.extrinsic_m": "--extrinsic-noise-m", "sensor.extrinsic_deg": "--extrinsic-noise-deg",
    "sensor.missing_depth": "--missing-depth-fraction", "feature_init": "--no-feature-init",
    "halving": "--no-halving", "closing": "--closing",
}


@bench_app.command("run")
def bench_run(
    out: Annotated[Path, typer.Option("--out", help="Output directory (results.json, report.md, work/).")],
    suite: Annotated[str, typer.Option(help="paper, paper-rigid, paper-deformable, paper-beyond, rigid-reposing, or a suite YAML file.")] = "paper",
    methods: Annotated[str | None, typer.Option(help="Comma-separated of sparsedff,dff,no-refine,no-prune (default all) and the diagnostic oracles oracle-pose,oracle-features.")] = None,
    trials: Annotated[int | None, typer.Option(help="Trials per task instead of the suite's.")] = None,
    tasks: Annotated[str | None, typer.Option(help="Comma-separated task names of the suite (default all).")] = None,
    workers: Annotated[int, typer.Option(help="Parallel worker processes.")] = 1,
    width: Annotated[int, typer.Option(help="Render width, pixels.", min=16)] = 640,
    height: Annotated[int, typer.Option(help="Render height, pixels.", min=16)] = 480,
    depth_noise_m: Annotated[float | None, typer.Option(help="Target depth noise σ at 1 m (default: the simulator's).")] = None,
    fit_iterations: Annotated[int | None, typer.Option(help="φ training iterations (default: fit's).", min=1)] = None,
    restarts: Annotated[int | None, typer.Option(help="Optimiser restarts (default: transfer's).", min=1)] = None,
    iterations: Annotated[int | None, typer.Option(help="Optimiser iterations (default: transfer's).", min=0)] = None,
    surface_distance_weight: Annotated[
        float | None, typer.Option(help="λdist of the surface-distance term (0 = the paper's energy).", min=0.0)
    ] = None,
    joint_prior_weight: Annotated[
        float | None, typer.Option(help="λprior of the joint-prior term, per radian (0 = off).", min=0.0)
    ] = None,
    no_feature_init: Annotated[bool, typer.Option("--no-feature-init", help="Transfer without the feature-guided initial guess.")] = False,
    no_halving: Annotated[bool, typer.Option("--no-halving", help="Transfer without successive halving of the restarts.")] = False,
    align_views: Annotated[bool, typer.Option("--align-views", help="Refine the views' calibration by multi-view ICP.")] = False,
    drop_views: Annotated[int, typer.Option(help="Target views withheld from the method (sensor fault).", min=0)] = 0,
    extrinsic_noise_m: Annotated[float, typer.Option(help="Calibration error of every target view, metres.", min=0.0)] = 0.0,
    extrinsic_noise_deg: Annotated[float, typer.Option(help="Calibration error of every target view, degrees.", min=0.0)] = 0.0,
    missing_depth_fraction: Annotated[
        float, typer.Option(help="Fraction of every target view's depth pixels lost, in blobs (sensor fault).", min=0.0)
    ] = 0.0,
    refine: Annotated[list[str] | None, typer.Option(help="Override a RefineConfig field of the methods with φ: KEY=VALUE (repeatable).")] = None,
    seed_offset: Annotated[int, typer.Option(help="Added to every task's seed: other placements (validation).", min=0)] = 0,
    no_closing: Annotated[bool, typer.Option("--no-closing", help="Transfer without closing onto the target after the optimisation.")] = False,
    closing: Annotated[list[str] | None, typer.Option(help="Override a ClosingConfig field: KEY=VALUE (repeatable).")] = None,
    html: Annotated[bool, typer.Option("--html", help="Also write report.html (table, chart, trial gallery).")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", help="Print nothing.")] = False,
) -> None:
    """Run a grasp-transfer suite in simulation: fit, transfer and execute every trial and method."""
    from pydantic import ValidationError

    from sparsedff.bench.grasp import main_run
    from sparsedff.bench.run_config import RunSettings

    try:
        settings = RunSettings(width=width, height=height, depth_noise_m=depth_noise_m, fit_iterations=fit_iterations,
                               restarts=restarts, iterations=iterations, surface_distance=surface_distance_weight,
                               joint_prior=joint_prior_weight,
                               sensor={"drop_views": drop_views, "extrinsic_m": extrinsic_noise_m,
                                       "extrinsic_deg": extrinsic_noise_deg, "missing_depth": missing_depth_fraction},
                               feature_init=not no_feature_init, halving=not no_halving, align_views=align_views,
                               refine=parse_overrides(refine or [], "--refine"), seed_offset=seed_offset,
                               closing=_closing_config(no_closing, closing))
    except ValidationError as exc:
        raise option_error(exc, RUN_FLAGS) from None
    command = "sparsedff " + " ".join(sys.argv[1:]) if sys.argv[1:3] == ["bench", "run"] else None
    results = main_run(out, suite, _csv(methods, "--methods"), trials, _csv(tasks, "--tasks"), workers, settings,
                       quiet=quiet, command=command, html=html)
    rates = {}
    for row in results["rows"]:
        if row["success_rate"] is not None:
            rates.setdefault(row["method"], []).append(row["success_rate"])
    summary = ", ".join(f"{m} {100 * sum(v) / len(v):.0f} %" for m, v in rates.items())
    _say(quiet, f"wrote {out}/results.json and {out}/report.md (mean success: {summary})")


@bench_app.command("perf")
def bench_perf(
    out: Annotated[Path, typer.Option("--out", help="PERF.json to write.")],
    cache: Annotated[Path | None, typer.Option(help="Where to keep the rendered scene pair (default: temporary).")] = None,
    scaling: Annotated[
        bool, typer.Option("--scaling", help="Only the scaling figures: time and peak memory vs points, Q, B, views (added to PERF.json).")
    ] = False,
    plot: Annotated[Path | None, typer.Option(help="With --scaling: also draw the curves into this PNG.")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", help="Print nothing.")] = False,
) -> None:
    """Performance figures: fit and transfer times, and side-by-side ratios against the paper's configuration."""
    from sparsedff.bench.perf import format_table, main_perf

    if plot is not None and not scaling:
        raise InputError("--plot", "needs --scaling")
    _file_out(out, plot)
    if scaling:
        from sparsedff.bench.scaling import format_scaling, main_scaling, plot_scaling, write_scaling

        figures = main_scaling(say=None if quiet else _out.print)
        write_scaling(out, figures)
        if plot is not None:
            plot_scaling(figures, plot)
        _say(quiet, format_scaling(figures))
        _say(quiet, f"wrote {out}" + (f" and {plot}" if plot is not None else ""))
        return
    figures = main_perf(out, cache)
    _say(quiet, format_table(figures))
    _say(quiet, f"wrote {out}")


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
    quiet: Annotated[bool, typer.Option("--quiet", help="Print nothing.")] = False,
) -> None:
    """The demo hand on the source, the optimised hand on the target, restart ends and energy curves."""
    from sparsedff.viz.transfer import transfer_pictures

    written = transfer_pictures(result, out, html=html)
    _say(quiet, f"wrote {len(written)} files to {out}")


def _read_points(path: Path):
    """(N, 3) finite float points from a .npy file, never unpickling."""
    import numpy as np

    try:
        array = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise InputError(path, "file not found") from None
    except (ValueError, OSError) as exc:
        raise InputError(path, f"not a readable .npy array ({exc})") from None
    if array.ndim != 2 or array.shape[1] != 3 or len(array) == 0 or not np.issubdtype(array.dtype, np.number):
        raise InputError(path, f"expected a non-empty (N, 3) numeric array, got {array.dtype} {array.shape}")
    if not np.isfinite(array).all():
        raise InputError(path, "non-finite values")
    return array.astype(np.float64)


class _progress:
    """A rich progress bar on a TTY (unless quiet); yields an ``advance(step, loss)`` callback."""

    def __init__(self, quiet: bool, label: str, total: int) -> None:
        self._enabled = not quiet and total > 0 and sys.stderr.isatty()
        self._label, self._total = label, total

    def __enter__(self):
        if not self._enabled:
            return None
        from rich.progress import Progress

        self._bar = Progress(console=Console(stderr=True), transient=True)
        self._bar.__enter__()
        task = self._bar.add_task(self._label, total=self._total)

        def advance(step: int, loss: float) -> None:
            self._bar.update(task, completed=step, description=f"{self._label} (loss {loss:.3f})")

        return advance

    def __exit__(self, *exc: object) -> None:
        if self._enabled:
            self._bar.__exit__(*exc)


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns (and, as a console script, exits with) the exit code."""
    try:
        with signal_actions({signal.SIGINT: raise_interrupted, signal.SIGTERM: raise_interrupted}):
            result = app(args=argv, prog_name="sparsedff", standalone_mode=False)
    except typer.Exit as exc:
        return int(exc.exit_code)
    except (typer.Abort, KeyboardInterrupt):
        print("sparsedff: error: interrupted", file=sys.stderr)
        return 130
    except Interrupted as exc:
        print(f"sparsedff: error: {exc.message}", file=sys.stderr)
        return exc.exit_code
    except TyperException as exc:  # usage errors: unknown command, missing or bad option
        message = exc.format_message().strip()
        if message:  # (no message: the help was shown for a bare group)
            print(f"sparsedff: error: {message.splitlines()[0]}", file=sys.stderr)
        return int(getattr(exc, "exit_code", 2))
    except InputError as exc:
        print(f"sparsedff: error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # an internal error: one line, traceback only on request
        if (fault := environment_fault(exc)) is not None:  # a full disk, a permission: not our bug
            print(f"sparsedff: error: {fault}", file=sys.stderr)
            return 2
        if os.environ.get("SPARSEDFF_DEBUG"):
            traceback.print_exc()
        print(f"sparsedff: internal error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    return result if isinstance(result, int) else 0


def run() -> None:
    """Console-script entry point."""
    sys.exit(main())


if __name__ == "__main__":
    run()
