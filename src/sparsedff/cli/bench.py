"""``sparsedff bench``: the correspondence and grasp benchmarks, the performance figures."""

from __future__ import annotations

import sys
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
    _closing_config,
    _csv,
    _device,
    _file_out,
    _hand,
    _out,
    _say,
)
from sparsedff.device import DEFAULT_DEVICE
from sparsedff.errors import InputError
from sparsedff.methods import LEGACY_VARIANTS, METHODS
from sparsedff.overrides import parse_overrides
from sparsedff.validation import option_error

bench_app = typer.Typer(no_args_is_help=True, help="Benchmarks with figures: correspondence, grasping.")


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


ExecutorOption = Annotated[str, typer.Option(
    "--executor", help="Where the jobs run: local (this machine's processes) or ray (a Ray cluster; pip install 'sparsedff[ray]').")]
RayAddressOption = Annotated[str | None, typer.Option(
    "--ray-address", help="With --executor ray: the cluster to join (default: $RAY_ADDRESS, else a local instance of --workers CPUs).")]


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
    poses: Annotated[int | None, typer.Option(help="Target scenes per task.")] = None,
    width: Annotated[int | None, typer.Option(help="Render width, pixels.")] = None,
    height: Annotated[int | None, typer.Option(help="Render height, pixels.")] = None,
    iterations: Annotated[int | None, typer.Option(help="φ training iterations.")] = None,
    cache: Annotated[Path | None, typer.Option(help="Cache of scenes, features and trained φ.")] = None,
    refine: Annotated[list[str] | None, typer.Option(help="Override a RefineConfig field: KEY=VALUE (repeatable).")] = None,
    prune: Annotated[list[str] | None, typer.Option(help="Override a PruneConfig field: KEY=VALUE (repeatable).")] = None,
    workers: Annotated[int, typer.Option(help="Parallel worker processes, one job per task and noise level (1: all in this process).")] = 1,
    executor: ExecutorOption = "local",
    ray_address: RayAddressOption = None,
    device: DeviceOption = DEFAULT_DEVICE,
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
        workers=workers, executor=executor, ray_address=ray_address, device=str(_device(device)),
    )
    _say(quiet, f"wrote {out}/results.json and {out}/report.md")


#: ``bench run``'s flags of the :class:`~sparsedff.bench.run_config.RunSettings` fields not named
#: after them (:func:`~sparsedff.validation.option_flag`).
RUN_FLAGS = {
    "surface_distance": "--surface-distance-weight", "joint_prior": "--joint-prior-weight", "inside": "--inside-weight",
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
    width: Annotated[int, typer.Option(help="Render width, pixels.")] = 640,
    height: Annotated[int, typer.Option(help="Render height, pixels.")] = 480,
    depth_noise_m: Annotated[float | None, typer.Option(help="Target depth noise σ at 1 m (default: the simulator's).")] = None,
    fit_iterations: Annotated[int | None, typer.Option(help="φ training iterations (default: fit's).")] = None,
    restarts: Annotated[int | None, typer.Option(help="Optimiser restarts (default: transfer's).")] = None,
    iterations: Annotated[int | None, typer.Option(help="Optimiser iterations (default: transfer's).")] = None,
    surface_distance_weight: SurfaceDistanceWeight = None,
    joint_prior_weight: JointPriorWeight = None,
    contact_weight: ContactWeight = None,
    inside_weight: InsideWeight = None,
    no_feature_init: Annotated[bool, typer.Option("--no-feature-init", help="Transfer without the feature-guided initial guess.")] = False,
    no_halving: Annotated[bool, typer.Option("--no-halving", help="Transfer without successive halving of the restarts.")] = False,
    halve_by: HalveBy = None,
    align_views: Annotated[bool, typer.Option("--align-views", help="Refine the views' calibration by multi-view ICP.")] = False,
    drop_views: Annotated[int, typer.Option(help="Target views withheld from the method (sensor fault).")] = 0,
    extrinsic_noise_m: Annotated[float, typer.Option(help="Calibration error of every target view, metres.")] = 0.0,
    extrinsic_noise_deg: Annotated[float, typer.Option(help="Calibration error of every target view, degrees.")] = 0.0,
    missing_depth_fraction: Annotated[
        float, typer.Option(help="Fraction of every target view's depth pixels lost, in blobs (sensor fault).")
    ] = 0.0,
    refine: Annotated[list[str] | None, typer.Option(help="Override a RefineConfig field of the methods with φ: KEY=VALUE (repeatable).")] = None,
    seed_offset: Annotated[int, typer.Option(help="Added to every task's seed: other placements (validation).")] = 0,
    no_closing: Annotated[bool, typer.Option("--no-closing", help="Transfer without closing onto the target after the optimisation.")] = False,
    closing: Annotated[list[str] | None, typer.Option(help="Override a ClosingConfig field: KEY=VALUE (repeatable).")] = None,
    touch: Annotated[list[str] | None, typer.Option(help="Override a TouchConfig field of the touch tasks: KEY=VALUE (repeatable).")] = None,
    html: Annotated[bool, typer.Option("--html", help="Also write report.html (table, chart, trial gallery).")] = False,
    videos: Annotated[bool, typer.Option("--videos", help="Film every execution: OUT/videos/TASK/TRIAL-METHOD.mp4.")] = False,
    hand: HandOption = None,
    device: DeviceOption = DEFAULT_DEVICE,
    executor: ExecutorOption = "local",
    ray_address: RayAddressOption = None,
    quiet: Annotated[bool, typer.Option("--quiet", help="Print nothing.")] = False,
) -> None:
    """Run a grasp-transfer suite in simulation: fit, transfer and execute every trial and method."""
    from pydantic import ValidationError

    from sparsedff.bench.grasp import main_run
    from sparsedff.bench.run_config import RunSettings

    try:
        settings = RunSettings(width=width, height=height, depth_noise_m=depth_noise_m, fit_iterations=fit_iterations,
                               restarts=restarts, iterations=iterations, surface_distance=surface_distance_weight,
                               joint_prior=joint_prior_weight, contact_weight=contact_weight, inside=inside_weight,
                               sensor={"drop_views": drop_views, "extrinsic_m": extrinsic_noise_m,
                                       "extrinsic_deg": extrinsic_noise_deg, "missing_depth": missing_depth_fraction},
                               feature_init=not no_feature_init, halving=not no_halving, halve_by=halve_by,
                               align_views=align_views,
                               refine=parse_overrides(refine or [], "--refine"), seed_offset=seed_offset,
                               closing=_closing_config(no_closing, closing), touch=parse_overrides(touch or [], "--touch"),
                               hand=_hand(hand).spec, videos=videos, device=str(_device(device)))
    except ValidationError as exc:
        raise option_error(exc, RUN_FLAGS, override={"touch": "--touch"}) from None
    command = "sparsedff " + " ".join(sys.argv[1:]) if sys.argv[1:3] == ["bench", "run"] else None
    results = main_run(out, suite, _csv(methods, "--methods"), trials, _csv(tasks, "--tasks"), workers, settings,
                       quiet=quiet, command=command, html=html, executor=executor, ray_address=ray_address)
    rates = {}
    for row in results["rows"]:
        if row["success_rate"] is not None:
            rates.setdefault(row["method"], []).append(row["success_rate"])
    summary = ", ".join(f"{m} {100 * sum(v) / len(v):.0f} %" for m, v in rates.items())
    _say(quiet, f"wrote {out}/results.json and {out}/report.md (mean success: {summary})")
    if failed := results["failed_tasks"]:  # the others ran; the exit code says that these did not
        print(f"sparsedff: {len(failed)} task(s) could not be prepared: {', '.join(sorted(failed))} "
              f"(reasons in {out}/report.md)", file=sys.stderr)
        raise typer.Exit(1)


@bench_app.command("perf")
def bench_perf(
    out: Annotated[Path, typer.Option("--out", help="PERF.json to write.")],
    cache: Annotated[Path | None, typer.Option(help="Where to keep the rendered scene pair (default: temporary).")] = None,
    scaling: Annotated[
        bool, typer.Option("--scaling", help="Only the scaling figures: time and peak memory vs points, Q, B, views (added to PERF.json).")
    ] = False,
    plot: Annotated[Path | None, typer.Option(help="With --scaling: also draw the curves into this PNG.")] = None,
    under_load: Annotated[
        bool, typer.Option("--under-load", help="Only fit and transfer idle, beside a second copy of themselves and beside "
                           "a 2-thread CPU-bound process, and the ratios (added to PERF.json).")
    ] = False,
    hand: HandOption = None,
    device: DeviceOption = DEFAULT_DEVICE,
    backbone: Annotated[str | None, typer.Option(help="The fit's 2D backbone (default: fit's), e.g. a local DINOv2 directory.")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", help="Print nothing.")] = False,
) -> None:
    """Performance figures: fit and transfer times, and side-by-side ratios against the paper's configuration."""
    from sparsedff.bench.perf import format_table, main_perf

    if plot is not None and not scaling:
        raise InputError("--plot", "needs --scaling")
    if hand is not None and scaling:
        raise InputError("--hand", "not with --scaling (the scaling figures are the Shadow Hand's)")
    if under_load and scaling:
        raise InputError("--under-load", "not with --scaling (one section at a time)")
    if (under_load or scaling) and device not in ("auto", "cpu"):
        raise InputError("--device", f"not with {'--under-load' if under_load else '--scaling'} (CPU figures)")
    if (under_load or scaling) and backbone is not None:
        raise InputError("--backbone", f"not with {'--under-load' if under_load else '--scaling'}")
    run_on = _device(device) if not (under_load or scaling) else None
    hand_spec = _hand(hand).spec
    _file_out(out, plot)
    if under_load:
        from sparsedff.bench.perf_load import format_under_load, main_under_load, write_under_load

        loaded = main_under_load(cache, hand=hand_spec, say=None if quiet else _out.print)
        write_under_load(out, loaded)
        _say(quiet, format_under_load(loaded))
        _say(quiet, f"wrote {out}")
        return
    if scaling:
        from sparsedff.bench.scaling import format_scaling, main_scaling, plot_scaling, write_scaling

        figures = main_scaling(say=None if quiet else _out.print)
        write_scaling(out, figures)
        if plot is not None:
            plot_scaling(figures, plot)
        _say(quiet, format_scaling(figures))
        _say(quiet, f"wrote {out}" + (f" and {plot}" if plot is not None else ""))
        return
    figures = main_perf(out, cache, hand=hand_spec, device=run_on, backbone=backbone)
    _say(quiet, format_table(figures))
    _say(quiet, f"wrote {out}")
