"""The dense-correspondence benchmark (``sparsedff bench corr``; issue 3 item 6).

A *task* is a source scene (an object at one pose) and a few target scenes (the same object at
other poses, re-posed toys, or other instances). A *method* is a :class:`~sparsedff.model.FitConfig`
(backbone × refinement × pruning). For every task, method, depth-noise level and training seed
the benchmark fits the method once on the source scene, applies it unchanged to every target,
and for each source query point takes the target-cloud point whose feature is nearest to the
source field's feature at the query (exactly :func:`sparsedff.pipeline.correspond`).

**Method side and evaluation side.** Every scene is rendered once into the cache as two
sibling directories: ``scene/`` (what a robot would have: ``scene.json`` and the images) and
``eval/`` (``gt.json`` and the label images, moved out of the scene directory). The method code
(:func:`sparsedff.pipeline.fit_features`, :func:`sparsedff.pipeline.apply_features`, via :func:`sparsedff.scene.io.read_scene`) only
ever sees ``scene/``; only the scoring reads ``eval/``. The demo pose and the query points are
inputs that a person gives the method (a demonstration and points to transfer); the benchmark
makes them from the source request and the source cloud.

**Queries.** Points of the source's cleaned, masked cloud (the method's own cloud before
pruning, the same for every method with the same cloud settings) whose pixel is labelled as
the object in ``eval/``: ``object`` = a uniform sample over the whole object, ``grasp`` = the
points within :attr:`~sparsedff.bench.corr_tasks.QuerySpec.grasp_radius_m` (6 cm) of the demo palm position.

**Ground truth** (evaluation only):

* rigid: ``x* = T_tgt · T_src⁻¹ · q`` with ``T = world_from_object`` of each scene;
* articulated toys: the query's body ``b`` from the source's body-label image at the query's
  pixel, then ``x* = T_tgt[b] · T_src[b]⁻¹ · q`` (the same body-local point after re-posing);
* cross-instance: no point ground truth; the semantic part label of the matched target point
  (the target's part-label image at the matched point's own view and pixel) is compared with
  the query's part label.

**Metrics** (:mod:`sparsedff.bench.corr_metrics`: :func:`~sparsedff.bench.corr_metrics.error_metrics`,
:func:`~sparsedff.bench.corr_metrics.part_accuracy`, :func:`~sparsedff.bench.corr_metrics.axis_errors`), pooled over all
queries of all targets of a task: the median error (cm), the fractions within 1, 2 and 5 cm,
the part-transfer accuracy (for every task: over the queries whose part the target object has
at all, so a monkey's tail is not counted against monkey → small_bear), and for bowls, about
their vertical axis: the median angular error (degrees) and the median off-axis error
``hypot(Δr, Δz)`` (cm), which ignores the rotation that a symmetric object cannot reveal.

**Efficiency.** Scenes, cleaned clouds and raw backbone features are cached on disk under
``work_dir`` (:class:`sparsedff.bench.cache.SceneCache`, keyed by a hash of everything that
determines them), so a sweep of refinement settings renders and extracts nothing twice. A trained φ is shared by the methods that differ
only in pruning. :func:`sparsedff.pipeline.fit_features` and :func:`sparsedff.pipeline.apply_features` reproduce
:func:`sparsedff.pipeline.fit` and :func:`sparsedff.pipeline.scene_features` from cached raw
features; a test checks that they give identical arrays.

**Modules.** This one runs the benchmark (:func:`run_corr_bench`) and writes its output
(:func:`main_corr`); the tasks and the query sampling are :mod:`sparsedff.bench.corr_tasks`, the
method side (demo pose, matching) :mod:`sparsedff.bench.corr_match`, the metrics
:mod:`sparsedff.bench.corr_metrics`, the report (seeds combined, Markdown)
:mod:`sparsedff.bench.corr_report`, the caches :mod:`sparsedff.bench.cache`.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from sparsedff.atomic import atomic_directory
from sparsedff.bench.cache import CachedScene, SceneCache, _digest
from sparsedff.bench.corr_match import demo_pose, match
from sparsedff.bench.corr_metrics import (
    axis_errors,
    body_truth,
    error_metrics,
    part_accuracy,
    pixel_labels,
    rigid_truth,
    view_consistency,
)
from sparsedff.bench.corr_report import aggregate, format_markdown
from sparsedff.bench.executor import Executor, make_executor
from sparsedff.bench.corr_tasks import (
    DEFAULT_NOISE,
    SPLIT_SEEDS,
    CorrTask,
    QuerySpec,
    _stable_hash,
    default_tasks,
    method_configs,
)
from sparsedff.errors import InputError
from sparsedff.methods import METHODS, method_of
from sparsedff.model import FieldModel, FitConfig
from sparsedff.outputs import OutputKind, claim_directory
from sparsedff.pipeline import apply_features, fit_features
from sparsedff.scene.geometry import PointCloud
from sparsedff.validation import option_error
from sparsedff.versions import software_versions

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

CORR_FORMAT = "sparsedff-bench-corr/1"
"""The ``format`` of ``bench corr``'s ``results.json``."""
CORR_OUTPUT = OutputKind(
    "bench-corr", "bench corr directory", "results.json",
    lambda doc: doc.get("format") == CORR_FORMAT or ("format" not in doc and doc.get("bench") == "corr"),
    files=frozenset({"results.json", "report.md"}),
)
"""``bench corr --out``: replaced only when it holds an earlier ``bench corr`` result (also one
written before ``results.json`` had a ``format``) and nothing else."""


@dataclass
class _Eval:
    """Ground truth of one scene, read from its eval/ directory."""

    gt: Any
    parts: dict[str, npt.NDArray[np.uint8]]
    bodies: dict[str, npt.NDArray[np.uint8]]
    body_names: list[str]
    part_ids: set[int]

    @classmethod
    def load(cls, eval_dir: Path) -> _Eval:
        from sparsedff.sim.assets import PART_VOCABULARY
        from sparsedff.sim.groundtruth import load_ground_truth

        gt = load_ground_truth(eval_dir)
        names = [v["name"] for v in gt.raw["views"]]
        parts = {n: gt.part_labels(n) for n in names}
        bodies = {n: gt.body_labels(n) for n in names}
        part_ids = {PART_VOCABULARY.index(p.label) for b in gt.asset.bodies for p in b.visuals}
        return cls(gt, parts, bodies, [b["name"] for b in gt.raw["object"]["bodies"]], part_ids)

    def body_poses(self) -> list[FloatArray]:
        poses = self.gt.body_poses
        return [poses[n] for n in self.body_names]


@dataclass
class _Queries:
    points: FloatArray
    parts: IntArray
    body: IntArray  # index into the source's body list, −1 unknown
    sets: dict[str, npt.NDArray[np.bool_]] = field(default_factory=dict)


def _sample_queries(task: CorrTask, cloud: PointCloud, view_names: Sequence[str], ev: _Eval, spec: QuerySpec) -> _Queries:
    parts = pixel_labels(ev.parts, view_names, cloud.view_id, cloud.pixel)
    bodies = pixel_labels(ev.bodies, view_names, cloud.view_id, cloud.pixel) - 1
    on_object = np.flatnonzero(parts > 0)
    rng = np.random.default_rng([spec.seed, _stable_hash(task.name)])
    obj = rng.choice(on_object, size=min(spec.n_object, on_object.size), replace=False)
    near = on_object[np.linalg.norm(cloud.points[on_object] - task.palm_world(), axis=1) < spec.grasp_radius_m]
    grasp = rng.choice(near, size=min(spec.n_grasp, near.size), replace=False)
    idx = np.unique(np.concatenate([obj, grasp]))
    q = _Queries(cloud.points[idx], parts[idx], bodies[idx])
    q.sets = {"object": np.isin(idx, obj), "grasp": np.isin(idx, grasp)}
    return q



def run_corr_bench(
    tasks: Sequence[CorrTask],
    methods: Mapping[str, FitConfig],
    noise_levels: Sequence[float] = (0.0, DEFAULT_NOISE),
    seeds: Sequence[int] = (0,),
    work_dir: Path | str = "corr-cache",
    queries: QuerySpec = QuerySpec(),  # noqa: B008  (frozen dataclass: an immutable default)
    width: int = 640,
    height: int = 480,
    log: Callable[[str], None] | None = None,
    device: str = "cpu",
) -> list[dict[str, Any]]:
    """Run the benchmark (the backbone, φ and the fields on ``device``,
    :mod:`sparsedff.device`); returns one result row (a JSON-compatible dict) per task × method ×
    noise level × training seed × query set (``object``, ``grasp``).

    Methods without φ are deterministic and run once (their rows have ``seed: None``); methods
    with φ run once per seed (``RefineConfig.seed``).

    Row fields: ``task``, ``kind``, ``split``, ``method`` (``<backbone>/<method>``), ``backbone``,
    ``variant`` (the registered method, :data:`sparsedff.methods.METHODS`), ``noise_m``,
    ``seed``, ``queries``, ``width``, ``height``, ``n_targets``, ``n`` (scored queries, pooled
    over targets), ``median_cm``, ``within_1cm``, ``within_2cm``, ``within_5cm`` (``None`` for
    cross-instance), ``part_acc``, ``n_part``, ``per_target_median_cm``, for bowls
    ``axis_angle_deg`` and ``off_axis_cm`` (medians), ``view_consistency`` (mean over the
    targets of :func:`~sparsedff.bench.corr_metrics.view_consistency` of the method's final target features), ``fit_s`` (φ training + pruning of the
    source), ``source_points`` (after pruning), ``positive_pairs``, or ``error`` when the
    method could not be fitted (for instance views without overlap).
    """
    say = log or (lambda _m: None)
    cache = SceneCache(Path(work_dir), say)
    rows: list[dict[str, Any]] = []
    refiners: dict[str, Any] = {}
    for noise in noise_levels:
        for task in tasks:
            setup = _setup(cache, task, noise, width, height, next(iter(methods.values())), queries)
            for name, config in methods.items():
                rows += _run_method(cache, setup, name, config, seeds, refiners, say, device)
    return rows


@dataclass
class _Setup:
    """One task at one noise level: its scenes, their ground truth, the queries and the demo."""

    task: CorrTask
    noise: float
    width: int
    height: int
    src: CachedScene
    tgts: list[CachedScene]
    tgt_evs: list[_Eval]
    qcloud: PointCloud
    q: _Queries
    truths: list[FloatArray | None]
    demo: Any


def _setup(cache: SceneCache, task: CorrTask, noise: float, width: int, height: int, any_config: FitConfig,
           spec: QuerySpec) -> _Setup:
    """Render (or find) a task's scenes, load their ground truth, sample the queries (in
    ``any_config``'s cloud: every method has the same cloud settings) and make the demo."""
    src = cache.scene(task.source.request(noise, width, height))
    tgts = [cache.scene(t.request(noise, width, height)) for t in task.targets]
    src_ev = _Eval.load(src.eval_dir)
    tgt_evs = [_Eval.load(t.eval_dir) for t in tgts]
    qcloud, qviews = cache.cloud(src, any_config)
    q = _sample_queries(task, qcloud, qviews, src_ev, spec)
    truths = _truths(task, q, src_ev, tgt_evs)
    return _Setup(task, noise, width, height, src, tgts, tgt_evs, qcloud, q, truths, demo_pose(task))


def _run_method(cache: SceneCache, s: _Setup, name: str, config: FitConfig, seeds: Sequence[int],
                refiners: dict[str, Any], say: Callable[[str], None], device: str = "cpu") -> list[dict[str, Any]]:
    """The rows of one method on one task and noise level: once per seed with φ, else once."""
    from sparsedff.device import resolve_device

    on = resolve_device(device)
    cloud, raw, opts = cache.features(s.src, config, on)
    if cloud.points.shape != s.qcloud.points.shape or not np.array_equal(cloud.points, s.qcloud.points):
        raise ValueError(f"method {name} uses other cloud settings than the queries")
    targets = [cache.features(t, config, on) for t in s.tgts]
    tgt_views = [cache.cloud(t, config)[1] for t in s.tgts]
    rows: list[dict[str, Any]] = []
    run_seeds: list[int | None] = list(seeds) if config.refine is not None else [None]
    for seed in run_seeds:
        cfg = config if seed is None else config.model_copy(update={"refine": config.refine.model_copy(update={"seed": seed})})
        say(f"{s.task.name} · {name} · noise {s.noise:g} · seed {seed}")
        base = {
            "task": s.task.name, "kind": s.task.kind, "split": s.task.split, "method": name,
            "backbone": config.backbone, "variant": method_of(config), "noise_m": s.noise,
            "seed": seed, "width": s.width, "height": s.height, "n_targets": len(s.tgts),
        }
        t0 = time.perf_counter()
        try:
            model, train_s, rkey = _fit(cache, s, config, cfg, cloud, raw, opts, refiners, on)
        except InputError as exc:  # a method that cannot be fitted is a result, not a crash
            rows += [{**base, "queries": qs, "error": str(exc)} for qs in s.q.sets]
            continue
        # φ training time counts for every method that uses the (shared) φ
        fit_s = train_s + model.info["timing_s"]["prune"] if rkey else time.perf_counter() - t0
        rows += _apply_and_score(s, model, targets, tgt_views, base, fit_s, on)
    return rows


def _fit(cache: SceneCache, s: _Setup, config: FitConfig, cfg: FitConfig, cloud: PointCloud, raw: npt.NDArray[np.float32],
         opts: dict[str, Any], refiners: dict[str, Any], device: Any = "cpu") -> tuple[FieldModel, float, str | None]:
    """Fit ``cfg`` on the task's source from cached raw features: ``(model, φ training seconds,
    φ's cache key or None)``. A trained φ is shared (in memory and on disk) by the methods that
    differ only in pruning."""
    rkey = None
    if cfg.refine is not None:
        rkey = _digest([s.src.key, config.backbone, opts, cfg.cloud.model_dump(mode="json"), cfg.refine.model_dump(mode="json")])
    shared = None
    if rkey:
        shared = refiners.get(rkey) or cache.load_refiner(rkey, cfg.refine)
    model = fit_features(cloud, raw, cfg, s.demo, opts, label=str(s.src.scene_dir), refiner=None if shared is None else shared[0],
                         device=device)
    if rkey and shared is None:
        shared = (model.refiner, model.info["timing_s"]["refine"])
        cache.save_refiner(rkey, *shared)
    if rkey:
        refiners[rkey] = shared
    train_s = shared[1] if shared else 0.0
    return model, train_s, rkey


def _apply_and_score(s: _Setup, model: FieldModel, targets: Sequence[tuple[PointCloud, npt.NDArray[np.float32], Any]],
                     tgt_views: Sequence[Sequence[str]], base: Mapping[str, Any], fit_s: float,
                     device: Any = "cpu") -> list[dict[str, Any]]:
    """Apply a fitted model to every target, match the queries and score them: one row per
    query set."""
    matched, consistency = [], []
    for (tcloud, traw, _), tev, tviews in zip(targets, s.tgt_evs, tgt_views, strict=True):
        applied = apply_features(model, tcloud, traw, device=device)
        kept, feats = applied.cloud, applied.features
        idx = match(model, kept, feats, s.q.points, device)
        mparts = pixel_labels(tev.parts, tviews, kept.view_id[idx], kept.pixel[idx])
        matched.append((kept.points[idx], mparts))
        consistency.append(view_consistency(kept.points, kept.view_id, feats))
    vc = [c for c in consistency if c is not None]
    return [{**base, "queries": qs, **_score(s.task, s.q, sel, s.truths, matched, s.tgt_evs), "fit_s": fit_s,
             "source_points": int(len(model.source.points)), "positive_pairs": model.info.get("positive_pairs"),
             "view_consistency": float(np.mean(vc)) if vc else None}
            for qs, sel in s.q.sets.items()]


def _truths(task: CorrTask, q: _Queries, src: _Eval, tgts: Sequence[_Eval]) -> list[FloatArray | None]:
    if task.kind == "rigid":
        return [rigid_truth(q.points, src.gt.world_from_object, t.gt.world_from_object) for t in tgts]
    if task.kind == "articulated":
        return [body_truth(q.points, q.body, src.body_poses(), t.body_poses()) for t in tgts]
    return [None for _ in tgts]


def _score(task: CorrTask, q: _Queries, sel: npt.NDArray[np.bool_], truths: Sequence[FloatArray | None],
           matched: Sequence[tuple[FloatArray, IntArray]], tgts: Sequence[_Eval]) -> dict[str, Any]:
    errors, per_target, hits, counted = [], [], 0, 0
    angles, off_axis = [], []
    bowl = task.kind == "rigid" and tgts[0].gt.asset.category == "bowl"
    for truth, (points, parts), tev in zip(truths, matched, tgts, strict=True):
        acc, n = part_accuracy(q.parts[sel], parts[sel], tev.part_ids)
        if acc is not None:
            hits += round(acc * n)
            counted += n
        if truth is None:
            continue
        e = np.linalg.norm(points[sel] - truth[sel], axis=1)
        errors.append(e)
        finite = e[np.isfinite(e)]
        per_target.append(float(100 * np.median(finite)) if finite.size else None)
        if bowl:
            a, o = axis_errors(truth[sel], points[sel], tev.gt.world_from_object)
            angles.append(a)
            off_axis.append(o)
    out: dict[str, Any] = error_metrics(np.concatenate(errors) if errors else np.zeros(0))
    if not errors:
        out["n"] = int(sel.sum()) * len(tgts)
    out.update({"part_acc": hits / counted if counted else None, "n_part": counted, "per_target_median_cm": per_target})
    if bowl:
        out["axis_angle_deg"] = float(np.median(np.concatenate(angles)))
        out["off_axis_cm"] = float(100 * np.median(np.concatenate(off_axis)))
    return out


def main_corr(
    out: Path,
    quick: bool = False,
    tasks: Sequence[str] | None = None,
    backbones: Sequence[str] | None = None,
    methods: Sequence[str] | None = None,
    noise: Sequence[float] | None = None,
    seeds: Sequence[int] | None = None,
    split: str = "test",
    poses: int | None = None,
    width: int | None = None,
    height: int | None = None,
    iterations: int | None = None,
    cache: Path | None = None,
    quiet: bool = False,
    refine: Mapping[str, Any] | None = None,
    prune: Mapping[str, Any] | None = None,
    command: str | None = None,
    workers: int = 1,
    executor: str = "local",
    ray_address: str | None = None,
    device: str = "cpu",
) -> None:
    """Everything ``sparsedff bench corr`` does: run the benchmark and write
    ``OUT/results.json`` and ``OUT/report.md`` (atomically: a failed run leaves no partial
    output).

    Args:
        out: output directory.
        quick: a small smoke run: tasks ``box1`` and ``bowl1_to_bowl2``, 2 target poses,
            320 × 240, one seed, 300 φ iterations, noise 0 and the default (each also
            overridable by the other arguments).
        tasks: task names (:func:`~sparsedff.bench.corr_tasks.default_tasks`); default all.
        backbones: backbone names; default the configured default (``FitConfig().backbone``).
        methods: registered methods (:data:`sparsedff.methods.METHODS`); default all four.
        noise: depth-noise levels σ at 1 m, metres; default ``0`` and :data:`~sparsedff.bench.corr_tasks.DEFAULT_NOISE`.
        seeds: training seeds; default ``SPLIT_SEEDS[split] + (0, 1)``.
        split: ``test`` (report) or ``val`` (choose defaults).
        poses: target scenes per task (default 5).
        width, height: render resolution (default 640 × 480).
        iterations: φ training iterations (default the configured default).
        cache: where scenes, clouds, raw features and trained φ are cached, reused across runs
            (default ``OUT.parent / ".sparsedff-corr-cache"``).
        quiet: no progress output (progress is shown only on a TTY anyway).
        refine: overrides of :class:`~sparsedff.field.refine.RefineConfig` fields for the
            methods with φ (``{"temperature": 0.1}``; :func:`sparsedff.overrides.parse_overrides`).
        prune: overrides of :class:`~sparsedff.model.PruneConfig` fields for the methods
            with pruning.
        command: the command line that reproduces the run, quoted at the top of the report
            (the CLI passes its own; ``None`` leaves it out).
        workers: parallel processes; with more than one (or ``executor="ray"``), each task at
            each noise level is a job on one worker thread (:func:`corr_job`). One worker runs
            everything in this process on torch's threads, as before.
        executor: ``local`` or ``ray`` (:mod:`sparsedff.bench.executor`); Ray workers keep
            their own cache on their node (``cache`` is the driver's).
        ray_address: the Ray cluster to join (default ``$RAY_ADDRESS``, else a local instance
            of ``workers`` CPUs).
        device: where the backbone, φ and the fields run (``--device``, resolved: ``cpu``, ``cuda:N``).
    """

    out = Path(out)
    task_list, configs, noise, seeds, width, height = _settings(
        quick, tasks, backbones, methods, noise, seeds, split, poses, width, height, iterations, refine, prune, workers)
    t0 = time.perf_counter()
    cache_dir = Path(cache) if cache else out.parent / ".sparsedff-corr-cache"
    rows, stats = _run_on(executor, workers, ray_address, out, task_list, configs, noise, seeds, cache_dir, width, height,
                          quiet, t0, device)
    config = {
        "tasks": [asdict(t) for t in task_list], "methods": {k: v.model_dump(mode="json") for k, v in configs.items()},
        "noise_m": noise, "seeds": seeds, "split": split, "width": width, "height": height,
        "queries": asdict(QuerySpec()), "wall_s": time.perf_counter() - t0, "workers": workers, "executor": executor,
        "executor_stats": stats, "device": device,
    }
    results = {"format": CORR_FORMAT, "bench": "corr", "rows": rows, "aggregate": aggregate(rows), "config": config, "versions": software_versions()}
    report = format_markdown(rows, "Correspondence benchmark")
    if command:
        report = report.replace("\n", f"\n\nReproduce: `{command}`\n", 1)
    with atomic_directory(out, CORR_OUTPUT) as tmp:
        (tmp / "results.json").write_text(json.dumps(results, indent=1))
        (tmp / "report.md").write_text(report + "\n")


class CorrScope(BaseModel):
    """What a correspondence run covers (``bench corr``'s ``--split``, ``--poses``, ``--width``,
    ``--height`` and ``--iterations``; ``None``: the default, :func:`main_corr`)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    split: Literal["val", "test"] = "test"
    """``test`` (reported) or ``val`` (choosing defaults; :data:`~sparsedff.bench.corr_tasks.SPLIT_SEEDS`)."""
    poses: int | None = Field(None, ge=1)
    """Target scenes per task."""
    width: int | None = Field(None, ge=16)
    height: int | None = Field(None, ge=16)
    """Render resolution, pixels."""
    iterations: int | None = Field(None, ge=1)
    """φ training iterations."""
    workers: int = Field(1, ge=1)
    """Parallel worker processes (or a local Ray instance's CPUs)."""


def _settings(
    quick: bool, tasks: Sequence[str] | None, backbones: Sequence[str] | None, methods: Sequence[str] | None,
    noise: Sequence[float] | None, seeds: Sequence[int] | None, split: str, poses: int | None, width: int | None,
    height: int | None, iterations: int | None, refine: Mapping[str, Any] | None, prune: Mapping[str, Any] | None,
    workers: int = 1,
) -> tuple[list[CorrTask], dict[str, FitConfig], list[float], list[int], int, int]:
    """:func:`main_corr`'s arguments with their defaults filled in and checked: ``(tasks,
    methods, noise levels, seeds, width, height)``.

    Raises:
        InputError: for an invalid override, split, task, method or worker count (naming the option).
    """
    try:
        CorrScope(split=split, poses=poses, width=width, height=height, iterations=iterations, workers=workers)
    except ValidationError as exc:
        raise option_error(exc) from None
    base_seed = SPLIT_SEEDS[split]
    task_names = list(tasks) if tasks else (["box1", "bowl1_to_bowl2"] if quick else None)
    poses = poses or (2 if quick else 5)
    width = width or (320 if quick else 640)
    height = height or (240 if quick else 480)
    seeds = list(seeds) if seeds else ([base_seed] if quick else [base_seed, base_seed + 1])
    noise = list(noise) if noise is not None and len(noise) else [0.0, DEFAULT_NOISE]
    base = _base_config(quick, iterations, refine, prune)
    if tasks:
        known = {t.name for t in default_tasks(split, 1)}
        if unknown := [t for t in tasks if t not in known]:
            raise InputError("--tasks", f"unknown task(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
    configs = method_configs(list(backbones) if backbones else [base.backbone], list(methods) if methods else tuple(METHODS), base)
    return default_tasks(split, poses, task_names), configs, noise, seeds, width, height


def _base_config(quick: bool, iterations: int | None, refine: Mapping[str, Any] | None, prune: Mapping[str, Any] | None) -> FitConfig:
    """The default :class:`~sparsedff.model.FitConfig` with the ``--refine``/``--prune``
    overrides (and ``--iterations``, 300 with ``--quick``)."""
    base = FitConfig()
    refine_update = dict(refine or {})
    if iterations or quick:
        refine_update["iterations"] = iterations or 300
    try:
        return FitConfig.model_validate({
            **base.model_dump(),
            "refine": {**base.refine.model_dump(), **refine_update},
            "prune": {**base.prune.model_dump(), **dict(prune or {})},
        })
    except ValidationError as exc:
        raise option_error(exc, override={"refine": "--refine", "prune": "--prune"}) from None


def _run_with_progress(task_list: Sequence[CorrTask], configs: Mapping[str, FitConfig], noise: Sequence[float],
                       seeds: Sequence[int], cache_dir: Path, width: int, height: int, quiet: bool,
                       t0: float, device: str = "cpu") -> list[dict[str, Any]]:
    """:func:`run_corr_bench` with the default queries, with a progress line on a TTY."""
    if quiet or not sys.stderr.isatty():
        return run_corr_bench(task_list, configs, noise, seeds, cache_dir, QuerySpec(), width, height, device=device)
    from rich.console import Console

    console = Console(stderr=True)
    with console.status("bench corr") as status:
        return run_corr_bench(task_list, configs, noise, seeds, cache_dir, QuerySpec(), width, height,
                              log=lambda m: status.update(f"bench corr · {m} · {time.perf_counter() - t0:.0f} s"), device=device)


def _run_on(executor: str, workers: int, ray_address: str | None, out: Path, task_list: Sequence[CorrTask],
            configs: Mapping[str, FitConfig], noise: Sequence[float], seeds: Sequence[int], cache_dir: Path, width: int,
            height: int, quiet: bool, t0: float, device: str = "cpu") -> tuple[list[dict[str, Any]], dict[str, Any] | None]:
    """The benchmark's rows, in this process (one local worker) or as jobs on an executor
    (:func:`_run_jobs`), with the executor's statistics; ``out`` is claimed once the executor
    is there (a cluster that cannot be used fails before it)."""
    pool = None if executor == "local" and workers <= 1 and not ray_address else make_executor(executor, workers, ray_address)
    try:
        claim_directory(out, CORR_OUTPUT)  # refuse a foreign --out before the benchmark runs, not after
        if pool is None:
            return _run_with_progress(task_list, configs, noise, seeds, cache_dir, width, height, quiet, t0, device), None
        return _run_jobs(pool, task_list, configs, noise, seeds, cache_dir, width, height, quiet, t0, device), asdict(pool.stats)
    finally:
        if pool is not None:
            pool.close()


def corr_job(task: CorrTask, methods: Mapping[str, FitConfig], noise: float, seeds: Sequence[int], cache_dir: str | None,
             width: int, height: int, device: str = "cpu") -> list[dict[str, Any]]:
    """One task at one noise level, every method and seed (:func:`run_corr_bench`'s rows for
    them, in its order), with the cache at ``cache_dir`` (``None``: the worker's node's), on
    ``device``."""
    from sparsedff.bench.remote import worker_dir

    return run_corr_bench([task], methods, [noise], seeds, cache_dir or worker_dir() / "corr-cache", QuerySpec(), width, height,
                          device=device)


def _run_jobs(pool: Executor, task_list: Sequence[CorrTask], configs: Mapping[str, FitConfig], noise: Sequence[float],
              seeds: Sequence[int], cache_dir: Path, width: int, height: int, quiet: bool, t0: float,
              device: str = "cpu") -> list[dict[str, Any]]:
    """:func:`run_corr_bench` as one :func:`corr_job` per task and noise level on ``pool``,
    the rows in its order; a progress line per finished job on a TTY."""
    shared = str(cache_dir) if pool.shared_filesystem else None
    jobs = [(task, dict(configs), level, list(seeds), shared, width, height, device) for level in noise for task in task_list]
    results: dict[int, list[dict[str, Any]]] = {}
    index = {id(job): i for i, job in enumerate(jobs)}
    show = not quiet and sys.stderr.isatty()

    def done(job: tuple, rows: list[dict[str, Any]]) -> None:
        results[index[id(job)]] = rows
        if show:
            print(f"\r\033[Kbench corr · {job[0].name} · noise {job[2]:g} · {len(results)}/{len(jobs)} jobs · "
                  f"{pool.name}, {pool.cpus()} CPUs · {time.perf_counter() - t0:.0f} s", end="", file=sys.stderr, flush=True)

    try:
        pool.map(corr_job, jobs, done)
    finally:
        if show:
            print(file=sys.stderr)
    return [row for i in range(len(jobs)) for row in results[i]]
