"""The pipeline's commands: ``demo`` (all of it), ``fit``, ``corr`` and ``transfer``.

:mod:`sparsedff.cli` registers them on the ``sparsedff`` app.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path
from typing import Annotated

import typer

from sparsedff.cli._common import (
    METHOD_NAMES,
    ContactWeight,
    DeviceOption,
    HalveBy,
    HandOption,
    InsideWeight,
    JointPriorWeight,
    SurfaceDistanceWeight,
    VideoOption,
    _closing_config,
    _device,
    _file_out,
    _hand,
    _progress,
    _say,
    _video_out,
)
from sparsedff.device import DEFAULT_DEVICE
from sparsedff.errors import InputError
from sparsedff.methods import DEFAULT_METHOD


def demo_command(
    out: Annotated[Path, typer.Option("--out", help="Directory for the scenes, model, result and outcome.")] = Path("out/demo"),
    quick: Annotated[bool, typer.Option("--quick", help="Small version (320×240, short training and optimisation).")] = False,
    trial: Annotated[int, typer.Option(help="Which target placement of the bowl1_to_mug task.")] = 0,
    method: Annotated[str, typer.Option(help=f"Named method: {', '.join(METHOD_NAMES)}.")] = DEFAULT_METHOD,
    video: VideoOption = None,
    no_video: Annotated[bool, typer.Option("--no-video", help="Do not film the execution (the report shows no video).")] = False,
    hand: HandOption = None,
    device: DeviceOption = DEFAULT_DEVICE,
    quiet: Annotated[bool, typer.Option("--quiet", help="Print nothing.")] = False,
) -> None:
    """The whole pipeline on Bowl1 → Mug: render, demo, fit, transfer, execute (filmed); write report.html."""
    from sparsedff.cli.settings import settings_of
    from sparsedff.end_to_end import DemoSettings, run_demo

    settings = settings_of(DemoSettings, trial=trial, method=method, hand=_hand(hand).spec, film=not no_video)
    if quick:
        settings = DemoSettings.quick(settings.trial, settings.method, settings.hand, settings.film)
    summary = run_demo(out, settings, log=lambda m: _say(quiet, m), video=_video_out(video), device=_device(device))
    p = summary["paths"]
    verdict = "success" if summary["success"] else "failure"
    _say(quiet, f"{summary['task']}: {verdict} ({summary['reason']}, lift {100 * summary['lift_m']:.1f} cm) "
               f"in {sum(summary['timing_s'].values()):.0f} s")
    for key in ("source", "target", "model", "result", "outcome", "video", "summary"):
        if key in p:
            _say(quiet, f"  {key:8s} {p[key]}")
    _say(quiet, f"  report   {p['report']}")


def fit_command(
    scene: Annotated[Path, typer.Option("--scene", help="Source scene directory.")],
    demo: Annotated[Path, typer.Option("--demo", help="Demo hand pose JSON on the source scene.")],
    out: Annotated[Path, typer.Option("--out", help="Model directory to write.")],
    backbone: Annotated[str | None, typer.Option(help="2D backbone name or a local DINOv2 directory.")] = None,
    weights: Annotated[
        str | None, typer.Option(help="With --backbone dinov2-vits14|vitb14|vitl14|vitg14[-reg]: the torch.hub weights file (.pth).")
    ] = None,
    iterations: Annotated[int | None, typer.Option(help="Refinement training iterations.")] = None,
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
    device: DeviceOption = DEFAULT_DEVICE,
    quiet: Annotated[bool, typer.Option("--quiet", help="Print nothing.")] = False,
) -> None:
    """Build the source feature field and train the refinement network; write the model directory."""
    from sparsedff.cli.settings import FIT_FLAGS, FitSettings, settings_of
    from sparsedff.hand.pose import read_pose
    from sparsedff.model import MODEL_OUTPUT, save_model
    from sparsedff.outputs import claim_directory
    from sparsedff.pipeline import fit
    from sparsedff.scene.io import read_scene

    config = settings_of(
        FitSettings, FIT_FLAGS, method=method, refine=not no_refine, prune=not no_prune, backbone=backbone,
        weights=weights, iterations=iterations, seed=seed, align_views=align_views,
    ).fit_config()
    run_on = _device(device)

    hand_model = _hand(hand)
    pose, warnings = read_pose(demo, hand_model, clamp=clamp)
    for w in warnings:
        print(f"sparsedff: warning: {demo}: {w}", file=sys.stderr)
    source = read_scene(scene)
    claim_directory(out, MODEL_OUTPUT)  # a foreign --out is refused before the fit, not after it
    with _progress(quiet, "training φ", config.refine.iterations if config.refine else 0) as advance:
        model = fit(source, pose, config, progress=advance, device=run_on)
    model.info["hand"] = hand_model.record()
    save_model(model, out)
    t = model.info["timing_s"]
    _say(
        quiet,
        f"wrote {out}: {model.info['points']} points, features {t['features']:.1f} s, "
        f"refine {t['refine']:.1f} s, prune {t['prune']:.1f} s",
    )


def corr_command(
    model: Annotated[Path, typer.Option("--model", help="Model directory from `fit`.")],
    scene: Annotated[Path, typer.Option("--scene", help="Target scene directory.")],
    points: Annotated[Path, typer.Option("--points", help="(N, 3) float .npy of source-scene world points.")],
    out: Annotated[Path, typer.Option("--out", help="(N, 3) .npy of matched target points.")],
    device: DeviceOption = DEFAULT_DEVICE,
    quiet: Annotated[bool, typer.Option("--quiet", help="Print nothing.")] = False,
) -> None:
    """For each source point, the target-cloud point whose feature is nearest to the source field's."""
    import numpy as np

    from sparsedff.atomic import atomic_file
    from sparsedff.model import load_model
    from sparsedff.pipeline import correspond, scene_features
    from sparsedff.scene.io import read_scene

    run_on = _device(device)
    _file_out(out)
    queries = _read_points(points)
    fitted = load_model(model)
    target = scene_features(fitted, read_scene(scene), device=run_on)
    matched = correspond(fitted, target, queries, device=run_on)
    with atomic_file(out) as tmp:
        np.save(tmp, matched)
    _say(quiet, f"wrote {out}: {len(matched)} correspondences")


def transfer_command(
    model: Annotated[Path, typer.Option("--model", help="Model directory from `fit`.")],
    scene: Annotated[Path, typer.Option("--scene", help="Target scene directory.")],
    out: Annotated[Path, typer.Option("--out", help="Result hand pose JSON to write.")],
    restarts: Annotated[int | None, typer.Option(help="Restarts optimised as one batch.")] = None,
    iterations: Annotated[int | None, typer.Option(help="Adam iterations (paper: 300).")] = None,
    seed: Annotated[int | None, typer.Option(help="Seed of the initialisation and sampling.")] = None,
    no_feature_init: Annotated[
        bool, typer.Option("--no-feature-init", help="Skip the feature-guided rigid initial guess.")
    ] = False,
    surface_distance_weight: SurfaceDistanceWeight = None,
    joint_prior_weight: JointPriorWeight = None,
    contact_weight: ContactWeight = None,
    inside_weight: InsideWeight = None,
    record: Annotated[bool, typer.Option("--record", help="Keep the optimisation's history in the result (for viz).")] = False,
    threads: Annotated[
        int | None, typer.Option(help="Threads of every optimiser iteration (default: two or one, whichever is faster "
                                 "at the time, chosen by timing: one beside a busy process).")
    ] = None,
    no_halving: Annotated[
        bool, typer.Option("--no-halving", help="Run every restart to the end (no successive halving; 3-4× slower).")
    ] = False,
    halve_by: HalveBy = None,
    no_closing: Annotated[
        bool, typer.Option("--no-closing", help="Return the optimum as it is (no palm advance and finger closing onto the target).")
    ] = False,
    hand: HandOption = None,
    device: DeviceOption = DEFAULT_DEVICE,
    quiet: Annotated[bool, typer.Option("--quiet", help="Print nothing.")] = False,
) -> None:
    """Transfer the model's demo grasp to a new scene by optimising the hand on the feature field."""
    from sparsedff.cli.settings import TRANSFER_FLAGS, TransferSettings, settings_of
    from sparsedff.grasp_transfer import transfer
    from sparsedff.model import load_model
    from sparsedff.scene.io import read_scene

    settings = settings_of(
        TransferSettings, TRANSFER_FLAGS, restarts=restarts, iterations=iterations, seed=seed,
        feature_init=not no_feature_init, surface_distance=surface_distance_weight, joint_prior=joint_prior_weight,
        contact_weight=contact_weight, inside=inside_weight, record=record, threads=threads, halving=not no_halving,
        halve_by=halve_by,
    )
    closing = _closing_config(no_closing, None)
    run_on = _device(device)
    _file_out(out)
    fitted = load_model(model)
    hand_model = _hand(hand, fitted.info)
    fitted_demo, _ = fitted.demo.validate(hand_model, model / "demo.json")
    fitted = replace(fitted, demo=fitted_demo)
    target = read_scene(scene)
    result = transfer(
        fitted,
        target,
        hand_model,
        settings.optimize_config(),
        settings.init_config(),
        inputs={"model": str(model), "scene": str(scene)},
        closing=closing,
        device=run_on,
    )
    result.pose.write(out)
    e = result.pose.energy or {}
    t = result.pose.timing_s or {}
    _say(
        quiet,
        f"wrote {out}: energy {e.get('total', float('nan')):.4f} (feature {e.get('feature', float('nan')):.4f}), "
        f"optimise {t.get('optimize', float('nan')):.1f} s, total {t.get('total', float('nan')):.1f} s",
    )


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
