"""Performance figures (``sparsedff bench perf``; DESIGN §3.7, issue 6).

On a fixed built-in scene pair (``box1`` on its canonical source scene, and trial 0 of the
``box1_to_box1`` task of ``paper-rigid``), with the default settings:

* ``fit_s`` (and its stages) and ``transfer_s`` with ``transfer_breakdown_s``;
* ``optimize_s_300it`` at ``restarts`` × ``query_points``, and ``optimize_variants``: the same
  optimisation with 1 and 2 threads and the per-iteration choice, with and without successive
  halving, and with the gradient by autograd through the kinematics (``gradient=autograd``);
* ``field_query_speedup_vs_dense``: the optimiser's field evaluation (the kNN field through
  :class:`~sparsedff.field.fast_query.FastFieldQuery`, forward and backward) against the paper
  configuration's dense inverse-distance weighting over **all** target points
  (:func:`~sparsedff.field.field.dense_reference_query`), on the same B·Q query points (the
  hand's query points at the initial poses), measured side by side;
* ``train_step_speedup_vs_paper_config``: one φ training step of ours against one of the
  paper's released configuration (:meth:`~sparsedff.field.refine.RefineConfig.paper_reference`:
  plain MLP 768 → 3072 → 768, head 64), both on C = 768 features (the paper's DINOv2 size) and
  the same pairs; with the parameter counts, and the correspondence quality each reaches on our
  features when trained for the same wall time (``paper_config_quality``).

Timings are medians over repeats after a warm-up, in one process, with the thread counts
recorded. The scenes are rendered into ``cache`` (default a temporary directory).
"""

from __future__ import annotations

import os
import platform
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch

from sparsedff.device import is_cpu
from sparsedff.hand.description import DEFAULT_HAND

#: The perf bench's scene pair: a row of the built-in suite, trial 0.
PERF_SUITE, PERF_TASK = "paper-rigid", "box1_to_box1"


def _median_time(fn: Callable[[], Any], repeats: int, warmup: int = 1) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def cpu_name() -> str:
    """The CPU model from ``/proc/cpuinfo`` (else :func:`platform.processor`)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def field_speedup(target: Any, queries: torch.Tensor, repeats: int = 5) -> dict[str, float]:
    """Seconds per forward + backward of the optimiser's kNN field and of the dense all-points
    IDW on the same (B, Q, 3) queries, and their ratio (medians; the fields must agree where
    no query is far, which is checked on the way)."""
    from sparsedff.field.fast_query import FastFieldQuery
    from sparsedff.field.field import dense_reference_query

    fast = FastFieldQuery(target)
    points, features = target.points.to(torch.float32), target.features.to(torch.float32)
    weights = torch.randn(*queries.shape[:-1], target.dim, generator=torch.Generator().manual_seed(0))

    def ours() -> None:
        q = queries.clone().requires_grad_(True)
        (fast(q) * weights).sum().backward()

    def dense() -> None:
        q = queries.clone().requires_grad_(True)
        (dense_reference_query(points, features, q, eps=target.eps) * weights).sum().backward()

    t_ours = _median_time(ours, repeats)
    t_dense = _median_time(dense, max(2, repeats // 2))
    return {"knn_s": t_ours, "dense_s": t_dense, "speedup": t_dense / t_ours, "queries": int(queries[..., 0].numel()),
            "points": len(target), "channels": int(target.dim)}


def device_name(device: Any) -> str:
    """``cpu``, or ``cuda:N (<the GPU's name>)``."""
    d = torch.device(device)
    if d.type != "cuda":
        return str(d)
    index = d.index if d.index is not None else torch.cuda.current_device()
    return f"cuda:{index} ({torch.cuda.get_device_name(index)})"


def _parameters(in_dim: int, config: Any) -> int:
    """Trainable parameters of φ and its projection head g for C = ``in_dim``."""
    from sparsedff.field.refine import ProjectionHead, Refiner

    gen = torch.Generator().manual_seed(0)
    phi = Refiner(in_dim, config, gen)
    head = ProjectionHead(phi.out_dim, config.head_dim, gen)
    return sum(p.numel() for m in (phi, head) for p in m.parameters())


def train_step_speedup(dim: int = 768, steps: int = 30, repeats: int = 3) -> dict[str, Any]:
    """Seconds per φ training step (:func:`~sparsedff.field.refine.time_train_steps`, the
    trainer's own step), ours against the paper's released configuration, on random
    C = ``dim`` features with the same pairs per step; medians of ``repeats`` runs that
    alternate the two."""
    from sparsedff.field.refine import RefineConfig, time_train_steps

    configs = {"ours": RefineConfig(), "paper": RefineConfig.paper_reference()}
    times: dict[str, list[float]] = {k: [] for k in configs}
    for _ in range(repeats):
        for name, cfg in configs.items():
            times[name].append(time_train_steps(dim, cfg, steps=steps))
    out: dict[str, Any] = {"channels": dim, "pairs": configs["ours"].batch_pairs}
    for name, cfg in configs.items():
        out[f"{name}_step_s"] = statistics.median(times[name])
        out[f"{name}_parameters"] = _parameters(dim, cfg)
        out[f"{name}_architecture"] = cfg.architecture()
    out["speedup"] = out["paper_step_s"] / out["ours_step_s"]
    return out


def _grasp_queries(model: Any, hand: Any, radius_m: float = 0.06, min_points: int = 50) -> np.ndarray:
    """Source-cloud points within ``radius_m`` of the demo palm (the grasp region: the root
    frame's origin). A hand whose root sits far from its grasp (the Inspire's is at the wrist)
    leaves fewer than ``min_points`` there; its region is then the points within ``radius_m``
    of ``hand``'s collision primitives at the demo."""
    d = np.linalg.norm(model.source.points - model.demo.position[None], axis=1)
    near = model.source.points[d < radius_m]
    if len(near) >= min_points:
        return near
    from sparsedff.hand.penetration import signed_distance

    p, R, q = model.demo.to_arrays(hand)
    with torch.no_grad():
        T = hand.forward(torch.as_tensor(p)[None], torch.as_tensor(R)[None], torch.as_tensor(q)[None])
        sd = signed_distance(torch.as_tensor(model.source.points), hand.posed_primitives(T))[0].amin(dim=-1).numpy()
    return model.source.points[sd < radius_m]


def correspondence_error_cm(model: Any, target: Any, src_gt: dict[str, Any], tgt_gt: dict[str, Any], hand: Any) -> float:
    """Median error (cm) of :func:`sparsedff.pipeline.correspond` on the grasp-region queries
    (:func:`_grasp_queries` of the demo of ``hand``), against the rigid motion of the object
    (evaluation side)."""
    from sparsedff.bench.corr_metrics import rigid_truth
    from sparsedff.pipeline import correspond

    queries = _grasp_queries(model, hand)
    matched = correspond(model, target, queries)
    truth = rigid_truth(queries, np.asarray(src_gt["object"]["world_from_object"]), np.asarray(tgt_gt["object"]["world_from_object"]))
    return float(100 * np.median(np.linalg.norm(matched - truth, axis=1)))


def _perf_scenes(cache: Path | None) -> tuple[Any, Any, Any, dict[str, Any], dict[str, Any]]:
    """The perf bench's task, its source and target scenes and their ground truths (rendered
    into ``cache``, default a temporary directory)."""
    from sparsedff.bench.cache import SceneCache
    from sparsedff.bench.suite import load_suite, source_request, target_request
    from sparsedff.scene.io import read_scene

    suite = load_suite(PERF_SUITE)
    task = next(t for t in suite.tasks if t.name == PERF_TASK)
    with tempfile.TemporaryDirectory() as tmp:
        scenes = SceneCache(Path(cache) if cache else Path(tmp))
        src = scenes.scene(source_request(suite, task))
        tgt = scenes.scene(target_request(suite, task, 0))
        src_gt = src.ground_truth()
        tgt_gt = tgt.ground_truth()
        source, target_scene = read_scene(src.scene_dir), read_scene(tgt.scene_dir)
    return task, source, target_scene, src_gt, tgt_gt


class PerfInputs(NamedTuple):
    """The perf bench's inputs: the hand, its stored demo of the task's source, the two scenes
    and their ground truths."""

    hand: Any
    demo: Any
    source: Any
    target_scene: Any
    src_gt: dict[str, Any]
    tgt_gt: dict[str, Any]


def perf_inputs(cache: Path | None, hand: str = DEFAULT_HAND) -> PerfInputs:
    """:class:`PerfInputs` for ``hand`` (a built-in name or description file), the scenes
    rendered into ``cache`` (default a temporary directory)."""
    from sparsedff.hand.hands import load_hand
    from sparsedff.sim.demo_store import stored_demo

    model_hand = load_hand(hand)
    task, source, target_scene, src_gt, tgt_gt = _perf_scenes(cache)
    return PerfInputs(model_hand, stored_demo(task.demo.object, model_hand), source, target_scene, src_gt, tgt_gt)


def timed_fit_transfer(inputs: PerfInputs, config: Any, opt: Any, device: Any = "cpu") -> tuple[Any, Any, dict[str, Any]]:
    """One fit and one transfer of ``inputs`` on ``device``: the model, the transfer result and
    the figures both measurements share (``fit_s``, ``fit_breakdown_s``, ``transfer_s``,
    ``transfer_s_excluding_backbone``)."""
    from sparsedff.grasp_transfer import transfer
    from sparsedff.pipeline import fit

    t = time.perf_counter()
    model = fit(inputs.source, inputs.demo, config, device=device)
    model.info["hand"] = inputs.hand.record()
    fit_s = time.perf_counter() - t
    result = transfer(model, inputs.target_scene, inputs.hand, opt, device=device)
    timing = result.pose.timing_s or {}
    return model, result, {
        "fit_s": fit_s,
        "fit_breakdown_s": {k: float(v) for k, v in model.info["timing_s"].items()},
        "transfer_s": float(timing.get("total", float("nan"))),
        "transfer_s_excluding_backbone": float(timing.get("total", 0.0)) - float(timing.get("features", 0.0)),
    }


def add_section(out: Path, name: str, figures: dict[str, Any]) -> None:
    """Add ``figures`` as section ``name`` of the PERF.json at ``out`` (atomically; a new file
    if there is none)."""
    import json

    from sparsedff.atomic import write_json

    data = json.loads(Path(out).read_text()) if Path(out).is_file() else {}
    data[name] = figures
    write_json(Path(out), data)


def _optimize_variants(model: Any, result: Any, hand: Any, opt: Any, device: Any = "cpu") -> dict[str, dict[str, Any]]:
    """The optimiser with one and two threads and with the count chosen per iteration (auto,
    the default), with and without successive halving, and the defaults with the gradient by
    autograd through the kinematics (``gradient=autograd``, before issue 18's item 3), same
    inputs. On a GPU (``device``) the CPU's thread counts do not apply: with and without
    halving, and the autograd gradient."""
    from sparsedff.grasp_transfer import transfer_features

    counts: tuple[int | None, ...] = (1, 2, None) if is_cpu(device) else (None,)
    runs = {f"threads={threads or 'auto'} halving={'on' if halving else 'off'}":
            {"threads": threads, **({} if halving else {"halve_at": ()})}
            for threads in counts for halving in (False, True)}
    runs["threads=auto halving=on gradient=autograd"] = {"gradient": "autograd"}
    variants = {}
    for name, update in runs.items():
        run = transfer_features(model, result.target, hand, opt.model_copy(update=update), device=device).optimization
        variants[name] = {"optimize_s": float(run.timing_s["total"]), "best_index": run.best_index,
                          "total": float(run.energy["total"]), "thread_steps": run.thread_steps_record}
    return variants


def _field_figures(model: Any, result: Any, hand: Any, opt: Any) -> tuple[dict[str, float], Any]:
    """:func:`field_speedup` on the hand's query points at the initial poses of the transfer's
    target, and the query points."""
    from sparsedff.hand.init import initial_poses
    from sparsedff.hand.optimize import query_points
    from sparsedff.pipeline import target_field

    tgt_features = result.target
    field = target_field(model, tgt_features)
    query = query_points(hand, opt)
    starts = initial_poses(hand, model.demo, opt.restarts, src_points=model.source.points, tgt_points=tgt_features.cloud.points,
                           src_features=model.source.features, tgt_features=tgt_features.features)
    p = torch.as_tensor(starts.poses.positions, dtype=torch.float32)
    R = torch.as_tensor(starts.poses.rotations, dtype=torch.float32)
    q = torch.as_tensor(starts.poses.q, dtype=torch.float32)
    with torch.no_grad():
        queries = query.points_world(hand.forward(p, R, q))
    return field_speedup(field, queries), query


def _paper_config_quality(source: Any, target_scene: Any, config: Any, demo: Any, model: Any, result: Any,
                          paper_step_s: float, src_gt: dict[str, Any], tgt_gt: dict[str, Any], hand: Any,
                          device: Any = "cpu") -> dict[str, Any]:
    """The correspondence quality of the paper's φ configuration trained for the same wall time
    as ours, on our features (and of no refinement); both φ train on ``device``."""
    from sparsedff.field.refine import RefineConfig
    from sparsedff.pipeline import apply_features, fit_features, raw_features

    cloud, raw, opts, _ = raw_features(source, config, device=device)
    ours_train_s = float(model.info["timing_s"]["refine"])
    paper_step = paper_step_s * (raw.shape[1] / 768.0)  # first layer scales with C
    paper_cfg = RefineConfig.paper_reference(out_dim=None, iterations=max(1, int(ours_train_s / max(paper_step, 1e-6))))
    t = time.perf_counter()
    paper_model = fit_features(cloud, raw, config.model_copy(update={"refine": paper_cfg}), demo, opts, label="perf-source",
                               device=device)
    paper_train_s = time.perf_counter() - t
    raw_model = fit_features(cloud, raw, config.model_copy(update={"refine": None}), demo, opts, label="perf-source")
    tcloud, traw, _, _ = raw_features(target_scene, config, device=device)
    return {
        "metric": "median correspondence error, grasp-region queries, cm",
        "ours": correspondence_error_cm(model, result.target, src_gt, tgt_gt, hand),
        "ours_iterations": config.refine.iterations if config.refine else 0,
        "ours_train_s": ours_train_s,
        "paper_config": correspondence_error_cm(paper_model, apply_features(paper_model, tcloud, traw, device=device), src_gt,
                                                tgt_gt, hand),
        "paper_config_iterations": paper_cfg.iterations,
        "paper_config_train_s": paper_train_s,
        "no_refinement": correspondence_error_cm(raw_model, apply_features(raw_model, tcloud, traw), src_gt, tgt_gt, hand),
    }


def main_perf(out: Path, cache: Path | None = None, quiet: bool = True, hand: str = DEFAULT_HAND,
              device: Any = "cpu", backbone: str | None = None) -> dict[str, Any]:
    """Everything ``sparsedff bench perf`` does with ``hand`` (a built-in name or description
    file; its stored demo of the task's source); writes ``out`` (JSON, atomically) and returns it.

    ``device``: where the fit, the transfers and the φ comparison run (``--device``; the field's
    speed-up and φ's step ratio are CPU figures on any device; a GPU's context is made before the
    timings). ``backbone``: the fit's 2D
    backbone instead of the default (``--backbone``, e.g. a DINOv2 directory)."""
    from sparsedff.atomic import write_json
    from sparsedff.grasp_transfer import for_hand
    from sparsedff.hand.optimize import OptimizeConfig
    from sparsedff.model import FitConfig

    inputs = perf_inputs(cache, hand)
    hand, demo, source, target_scene, src_gt, tgt_gt = inputs
    config = FitConfig() if backbone is None else FitConfig(backbone=backbone)
    opt = for_hand(hand, OptimizeConfig())  # the hand's own restarts (the gripper's 64), as transfer uses

    if torch.device(device).type == "cuda":  # the CUDA context and the BLAS handles, once per process, untimed
        (torch.ones(64, 64, device=device) @ torch.ones(64, 64, device=device)).sum().item()
    model, result, timed = timed_fit_transfer(inputs, config, opt, device)
    timing = result.pose.timing_s or {}
    breakdown = {k: float(timing.get(k, 0.0)) for k in ("features", "refine", "prune", "field", "init", "optimize")}
    variants = _optimize_variants(model, result, hand, opt, device)
    field_figures, query = _field_figures(model, result, hand, opt)
    step_figures = train_step_speedup()
    quality = _paper_config_quality(source, target_scene, config, demo, model, result, step_figures["paper_step_s"],
                                    src_gt, tgt_gt, hand, device)

    figures = {
        "hand": hand.record(),
        "fit_s": timed["fit_s"],
        "fit_iterations": config.refine.iterations if config.refine else 0,
        "fit_breakdown_s": timed["fit_breakdown_s"],
        "transfer_s": timed["transfer_s"],
        "transfer_breakdown_s": breakdown,
        "transfer_s_excluding_backbone": timed["transfer_s_excluding_backbone"],
        "optimize_s_300it": float(result.optimization.timing_s["total"]) * 300.0 / max(opt.iterations, 1),
        "optimize_variants": variants,
        "restarts": opt.restarts,
        "query_points": len(query),
        "target_points": len(result.target.cloud),
        "field_query_speedup_vs_dense": field_figures["speedup"],
        "field_query": field_figures,
        "train_step_speedup_vs_paper_config": step_figures["speedup"],
        "train_step": step_figures,
        "paper_config_quality": quality,
        "threads": {"torch": torch.get_num_threads(), "refine": config.refine.threads if config.refine else None,
                    "optimize": result.optimization.threads},
        "cpu": cpu_name(),
        "cpu_count": os.cpu_count(),
        "device": device_name(device),
        "backbone": config.backbone,
        "scene_pair": {"suite": PERF_SUITE, "task": PERF_TASK, "trial": 0},
    }
    write_json(Path(out), figures)
    return figures


def format_table(figures: dict[str, Any]) -> str:
    """A short plain-text table of the headline figures."""
    f = figures
    q = f["paper_config_quality"]
    rows = [
        *((("hand", f["hand"]["name"]),) if "hand" in f else ()),
        ("fit", f"{f['fit_s']:.1f} s ({f['fit_iterations']} φ iterations)"),
        ("transfer", f"{f['transfer_s']:.1f} s (without the backbone {f['transfer_s_excluding_backbone']:.1f} s)"),
        ("optimise, 300 it", f"{f['optimize_s_300it']:.1f} s at B = {f['restarts']}, Q = {f['query_points']}"),
        *((f"  {name}", f"{v['optimize_s']:.1f} s (best restart {v['best_index']}, E {v['total']:.5f})")
          for name, v in f["optimize_variants"].items()),
        ("field vs dense IDW", f"{f['field_query_speedup_vs_dense']:.0f}× ({f['field_query']['points']} points)"),
        ("φ step vs paper config", f"{f['train_step_speedup_vs_paper_config']:.1f}× (C = 768)"),
        ("quality (median cm)", f"ours {q['ours']:.2f}, paper config {q['paper_config']:.2f} at equal time, raw {q['no_refinement']:.2f}"),
        ("threads / cpu", f"{f['threads']} / {f['cpu']} × {f['cpu_count']}"),
        *((("device", f"{f['device']} (backbone {f['backbone']})"),) if "device" in f else ()),
    ]
    width = max(len(a) for a, _ in rows)
    return "\n".join(f"{a:<{width}}  {b}" for a, b in rows)
