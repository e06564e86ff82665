"""Scaling figures (``sparsedff bench perf --scaling``; issue 6): time and peak memory of ``fit``
and ``transfer`` as the problem grows.

Axes (each varied alone, the others at their defaults):

* ``points``: fused cloud size N ≈ 10 k, 50 k, 200 k. The perf scene pair (box1, trial 0 of
  ``box1_to_box1``) is rendered at the resolution that gives about N object points with no
  voxel down-sampling (``CloudConfig.voxel_m = 0``); the 2D backbone then sees proportionally
  more pixels, so ``features_s`` grows with N too. Source and target both have about N points.
* ``query_points``: Q = 250, 500, 1000 hand query points (``transfer`` only).
* ``restarts``: B = 4, 16, 64 (``transfer`` only).
* ``views``: K = 2, 4, 8 cameras (the rig's ring of :class:`~sparsedff.sim.cameras.CameraRig`
  with ``count = K``; 2 are opposite corners) in both scenes.

Every measurement runs in a fresh process, so that its peak resident memory (``VmHWM``) is its
own; ``baseline_rss_mb`` is the peak of a process that only imports the pipeline. ``fit`` is
measured with ``save_model`` included; ``transfer`` with the model loaded first (not timed).
Threads as in ``sparsedff bench perf``.
"""

from __future__ import annotations

import math
import multiprocessing
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

#: The values of each axis; the defaults are the middle ones (and N = the default 4 mm voxel cloud).
AXES: dict[str, tuple[int, ...]] = {
    "points": (10_000, 50_000, 200_000),
    "query_points": (250, 500, 1000),
    "restarts": (4, 16, 64),
    "views": (2, 4, 8),
}


def peak_rss_mb() -> float:
    """This process's peak resident set size so far, MiB (Linux ``VmHWM``; NaN elsewhere)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return math.nan


def _isolated(fn: Any, *args: Any) -> dict[str, Any]:
    """``fn(*args)`` in a fresh spawned process."""
    with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return pool.submit(fn, *args).result()


def _baseline_job() -> dict[str, Any]:
    import sparsedff.grasp_transfer  # noqa: F401
    import sparsedff.pipeline  # noqa: F401 - the imports are what is measured

    return {"peak_rss_mb": peak_rss_mb()}


def _perf_task() -> tuple[Any, Any]:
    """The perf bench's suite and task (:data:`sparsedff.bench.perf.PERF_TASK`)."""
    from sparsedff.bench.perf import PERF_SUITE, PERF_TASK
    from sparsedff.bench.suite import load_suite

    suite = load_suite(PERF_SUITE)
    return suite, next(t for t in suite.tasks if t.name == PERF_TASK)


def _render_job(folder: str, views: int, width: int, height: int) -> dict[str, Any]:
    from sparsedff.bench.suite import source_request, target_request
    from sparsedff.sim.cameras import CameraRig
    from sparsedff.sim.tabletop import render_scene

    suite, task = _perf_task()
    rig = CameraRig(count=views, width=width, height=height)
    root = Path(folder)
    render_scene(source_request(suite, task, width, height), root / "source", rig=rig)
    render_scene(target_request(suite, task, 0, width, height), root / "target", rig=rig)
    return {}


def _count_job(scene: str, voxel_m: float) -> dict[str, Any]:
    from sparsedff.model import FitConfig
    from sparsedff.scene.clean import prepare_cloud
    from sparsedff.scene.io import read_scene

    cloud = FitConfig().cloud.model_copy(update={"voxel_m": voxel_m})
    return {"points": len(prepare_cloud(read_scene(scene), cloud).points)}


def _fit_job(scene: str, out: str, voxel_m: float | None, iterations: int | None) -> dict[str, Any]:
    from sparsedff.hand import shadow_hand
    from sparsedff.model import FitConfig, save_model
    from sparsedff.pipeline import fit
    from sparsedff.scene.io import read_scene
    from sparsedff.sim.demo_store import stored_demo

    config = FitConfig()
    if voxel_m is not None:
        config = config.model_copy(update={"cloud": config.cloud.model_copy(update={"voxel_m": voxel_m})})
    config = config.with_iterations(iterations)
    source = read_scene(scene)
    demo = stored_demo(_perf_task()[1].demo.object, shadow_hand())
    t = time.perf_counter()
    model = fit(source, demo, config)
    save_model(model, Path(out))
    seconds = time.perf_counter() - t
    return {"fit_s": seconds, "fit_breakdown_s": {k: float(v) for k, v in model.info["timing_s"].items()},
            "source_points": int(model.info["fused_points"]), "kept_points": len(model.source.points),
            "peak_rss_mb": peak_rss_mb()}


def _transfer_job(model_dir: str, scene: str, restarts: int, query_points: int, iterations: int | None) -> dict[str, Any]:
    from sparsedff.grasp_transfer import transfer
    from sparsedff.hand import shadow_hand
    from sparsedff.hand.optimize import OptimizeConfig
    from sparsedff.hand.surface_config import SurfaceSamplingConfig
    from sparsedff.model import load_model
    from sparsedff.scene.io import read_scene

    model = load_model(Path(model_dir))
    target = read_scene(scene)
    hand = shadow_hand()
    config = OptimizeConfig(restarts=restarts, surface=SurfaceSamplingConfig(num_points=query_points))
    if iterations is not None:
        config = config.model_copy(update={"iterations": iterations})
    t = time.perf_counter()
    result = transfer(model, target, hand, config)
    seconds = time.perf_counter() - t
    timing = {k: float(v) for k, v in (result.pose.timing_s or {}).items()}
    return {"transfer_s": seconds, "transfer_breakdown_s": timing,
            "transfer_s_excluding_backbone": seconds - timing.get("features", 0.0),
            "target_points": len(result.target.cloud.points), "peak_rss_mb": peak_rss_mb()}


def _resolution(scale: float, base: tuple[int, int] = (640, 480)) -> tuple[int, int]:
    """``base`` scaled by ``scale`` in each direction, rounded to multiples of 8 pixels."""
    return tuple(max(16, int(round(b * scale / 8.0)) * 8) for b in base)  # type: ignore[return-value]


def main_scaling(
    axes: dict[str, tuple[int, ...]] | None = None,
    base: tuple[int, int] = (640, 480),
    fit_iterations: int | None = None,
    iterations: int | None = None,
    say: Any = None,
) -> dict[str, Any]:
    """All scaling figures.

    Args:
        axes: the values of each axis (default :data:`AXES`; the default value of Q, B and K is
            500, 16 and 4, whichever values are listed).
        base: the default resolution (the ``points`` axis scales it).
        fit_iterations, iterations: φ and optimiser iterations (default: ``fit``'s and
            ``transfer``'s; smaller for tests).
        say: called with a progress message after each measurement.

    Returns:
        The ``scaling`` section of PERF.json: ``baseline_rss_mb``, ``points_per_base`` and per
        axis a list of measurements (the axis values, the fit and the transfer figures).
    """
    axes = {**AXES, **(axes or {})}
    say = say or (lambda message: None)
    width0, height0 = base
    figures: dict[str, Any] = {"baseline_rss_mb": _isolated(_baseline_job)["peak_rss_mb"], "axes": {},
                               "resolution": list(base), "fit_iterations": fit_iterations, "iterations": iterations}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)

        def measure(name: str, views: int, width: int, height: int, voxel_m: float | None,
                    transfers: list[tuple[int, int]]) -> list[dict[str, Any]]:
            folder = root / name
            _isolated(_render_job, str(folder), views, width, height)
            fitted = _isolated(_fit_job, str(folder / "source"), str(folder / "model"), voxel_m, fit_iterations)
            out = []
            for restarts, q in transfers:
                moved = _isolated(_transfer_job, str(folder / "model"), str(folder / "target"), restarts, q, iterations)
                out.append({"views": views, "resolution": [width, height], "voxel_m": voxel_m, "restarts": restarts,
                            "query_points": q, "fit": fitted, "transfer": moved})
                say(f"scaling {name}: fit {fitted['fit_s']:.1f} s, {fitted['peak_rss_mb']:.0f} MiB; transfer "
                    f"B={restarts} Q={q} {moved['transfer_s']:.1f} s, {moved['peak_rss_mb']:.0f} MiB")
            return out

        B, Q, K = 16, 500, 4
        runs = [(B, q) for q in axes["query_points"]] + [(b, Q) for b in axes["restarts"]]
        defaults = measure("default", K, width0, height0, None, list(dict.fromkeys(runs)))
        figures["axes"]["query_points"] = [m for m in defaults if m["restarts"] == B and m["query_points"] in axes["query_points"]]
        figures["axes"]["restarts"] = sorted((m for m in defaults if m["query_points"] == Q and m["restarts"] in axes["restarts"]),
                                             key=lambda m: m["restarts"])
        default = next((m for m in defaults if m["restarts"] == B and m["query_points"] == Q), None)
        figures["axes"]["views"] = [
            default if k == K and default is not None else measure(f"views-{k}", k, width0, height0, None, [(B, Q)])[0]
            for k in axes["views"]
        ]
        # points: the resolution that gives about N object points with no voxel down-sampling
        n0 = _isolated(_count_job, str(root / "default" / "source"), 0.0)["points"]  # the default rig and size
        points = []
        for n in axes["points"]:
            width, height = _resolution(math.sqrt(n / n0), base)
            m = measure(f"points-{n}", K, width, height, 0.0, [(B, Q)])[0]
            points.append({**m, "requested_points": n})
        figures["axes"]["points"] = points
        figures["points_per_base"] = n0
    return figures


def _value(axis: str, row: dict[str, Any]) -> int:
    """A measurement's value on its axis (for ``points``: the fused source cloud's size)."""
    return int(row["fit"]["source_points"]) if axis == "points" else int(row[axis])


def plot_scaling(scaling: dict[str, Any], out: Path) -> None:
    """A 2 × 4 figure: time (top) and peak memory (bottom) of fit and transfer per axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sparsedff.atomic import atomic_file

    labels = {"points": "fused points N", "query_points": "query points Q", "restarts": "restarts B", "views": "views K"}
    fig, axes = plt.subplots(2, 4, figsize=(16, 7), constrained_layout=True)
    for col, (axis, rows) in enumerate(scaling["axes"].items()):
        x = [_value(axis, r) for r in rows]
        top, bottom = axes[0, col], axes[1, col]
        top.plot(x, [r["fit"]["fit_s"] for r in rows], "o-", label="fit")
        top.plot(x, [r["transfer"]["transfer_s"] for r in rows], "s-", label="transfer")
        top.plot(x, [r["transfer"]["transfer_breakdown_s"].get("optimize", math.nan) for r in rows], "^--", label="optimise")
        bottom.plot(x, [r["fit"]["peak_rss_mb"] / 1024 for r in rows], "o-", label="fit")
        bottom.plot(x, [r["transfer"]["peak_rss_mb"] / 1024 for r in rows], "s-", label="transfer")
        bottom.axhline(scaling["baseline_rss_mb"] / 1024, color="grey", lw=0.8, ls=":", label="imports only")
        for ax in (top, bottom):
            ax.set_xscale("log")
            ax.set_xticks(x)
            ax.set_xticklabels([f"{v:,}" for v in x], rotation=30)
            ax.minorticks_off()
            ax.grid(alpha=0.3)
        top.set_title(labels[axis])
        bottom.set_xlabel(labels[axis])
        if col == 0:
            top.set_ylabel("seconds")
            bottom.set_ylabel("peak resident memory, GiB")
            top.legend()
            bottom.legend()
    with atomic_file(Path(out)) as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)


def write_scaling(out: Path, figures: dict[str, Any]) -> None:
    """Add ``figures`` as the ``scaling`` section of the PERF.json at ``out``."""
    from sparsedff.bench.perf import add_section

    add_section(out, "scaling", figures)


def format_scaling(figures: dict[str, Any]) -> str:
    """A plain-text table: per axis value, fit and transfer seconds and peak memory."""
    lines = [f"{'axis':<13} {'value':>8} {'fit s':>7} {'fit MiB':>8} {'transfer s':>10} {'w/o backbone':>12} "
             f"{'optimise s':>10} {'transfer MiB':>12}"]
    for axis, rows in figures["axes"].items():
        for r in rows:
            value = _value(axis, r)
            t = r["transfer"]
            lines.append(f"{axis:<13} {value:>8} {r['fit']['fit_s']:>7.1f} {r['fit']['peak_rss_mb']:>8.0f} "
                         f"{t['transfer_s']:>10.1f} {t['transfer_s_excluding_backbone']:>12.1f} "
                         f"{t['transfer_breakdown_s'].get('optimize', math.nan):>10.1f} {t['peak_rss_mb']:>12.0f}")
    lines.append(f"(a process that only imports the pipeline peaks at {figures['baseline_rss_mb']:.0f} MiB)")
    return "\n".join(lines)
