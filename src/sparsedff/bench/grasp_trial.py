"""One task's preparation and one trial of the grasp benchmark (:mod:`sparsedff.bench.grasp`
runs them over a suite, on this machine or on Ray workers: :mod:`sparsedff.bench.grasp_remote`).

:func:`prepare_task` renders a task's source scene, takes its demo and fits every method;
:func:`run_bench_trial` renders one target scene and, for every method not yet finished on it,
transfers the demo and executes the result. Both read and write a run's work directory through
its :class:`~sparsedff.bench.run_config.Layout`.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sparsedff.atomic import write_json
from sparsedff.bench.oracles import applies, oracle_field, oracle_pose
from sparsedff.bench.pose_error import pose_error, truth_pose
from sparsedff.bench.run_config import Layout, RunSettings
from sparsedff.bench.suite import Suite, TaskSpec, has_clutter, source_request, target_request
from sparsedff.errors import InputError
from sparsedff.shipped import driver_words, local_path


def _demo_pose(suite: Suite, task: TaskSpec, gt: dict[str, Any], request: Any, layout: Layout, hand: Any,
               search_workers: int = 1) -> tuple[Any, str]:
    """The task's demo for ``hand`` on its source scene and where it came from (``file``,
    ``stored``, ``searched``, in ``search_workers`` processes); a searched demo is kept in the
    work directory."""
    from sparsedff.hand.pose import read_pose
    from sparsedff.sim.demo_search import synthesize_demo
    from sparsedff.sim.demo_store import DEMO_OBJECTS, TOUCH_DEMOS, canonical_source_request, demo_path, stored_demo
    from sparsedff.sim.touch_demo import synthesize_touch_demo

    if task.demo.pose is not None:
        return read_pose(Path(local_path(suite.resolve(task.demo.pose))), hand)[0], "file"
    same = ("width", "height", "depth_noise_m", "seed")
    stored = task.demo.object in DEMO_OBJECTS if task.part is None else (task.demo.object, task.part) in TOUCH_DEMOS
    stored = stored and demo_path(task.demo.object, task.part, hand.name).is_file()
    if stored and request.model_dump(exclude=set(same)) == canonical_source_request(
        task.demo.object
    ).model_dump(exclude=set(same)):
        return stored_demo(task.demo.object, hand, task.part), "stored"
    path = layout.demo(task.name)
    if path.is_file():
        return read_pose(path, hand)[0], "searched"
    for other in _same_search(suite, task, request):
        if layout.demo(other.name).is_file():  # searched once per source scene, part and seed
            demo = read_pose(layout.demo(other.name), hand)[0]
            demo.write(path)
            return demo, "searched"
    demo = (synthesize_demo(gt, seed=task.seed, hand=hand, workers=search_workers) if task.part is None
            else synthesize_touch_demo(gt, task.part, seed=task.seed, hand=hand, workers=search_workers))
    demo.write(path)
    return demo, "searched"


def _same_search(suite: Suite, task: TaskSpec, request: Any) -> list[TaskSpec]:
    """The suite's other tasks whose demo search is this task's: the same source scene
    (request), body part and seed, and no demo file of their own."""
    return [t for t in suite.tasks if t.name != task.name and t.demo.pose is None and t.part == task.part
            and t.seed == task.seed and source_request(suite, t, request.width, request.height) == request]


def prepare_task(suite: Suite, task: TaskSpec, methods: Sequence[str], settings: RunSettings, layout: Layout,
                 search_workers: int = 1) -> dict[str, Any]:
    """Render the source, take the demo (a search runs in ``search_workers`` processes) and fit
    every method (skipping models already saved).

    Returns a record: the demo's origin and, per method, the fit seconds (``None`` if cached).
    """
    from sparsedff.bench.cache import SceneCache
    from sparsedff.device import resolve_device
    from sparsedff.hand.hands import load_hand
    from sparsedff.model import save_model
    from sparsedff.pipeline import fit_features

    cache = SceneCache(layout.cache)
    request = source_request(suite, task, settings.width, settings.height)
    entry = cache.scene(request, masks=not has_clutter(request))
    gt = entry.ground_truth()
    hand = load_hand(settings.hand)
    demo, origin = _demo_pose(suite, task, gt, request, layout, hand, search_workers)
    fit_s: dict[str, float | None] = {}
    refiners: dict[str, Any] = {}
    device = resolve_device(settings.device)
    for method in methods:
        if method == "oracle-pose":  # executes the moved demo: nothing to fit
            continue
        out = layout.model_dir(task.name, method)
        if (out / "config.json").is_file():
            fit_s[method] = None
            continue
        config = settings.fit_config(method)
        t = time.perf_counter()
        cloud, raw, opts = cache.features(entry, config, device)
        key = "" if config.refine is None else json.dumps(config.refine.model_dump(mode="json"), sort_keys=True)
        model = fit_features(cloud, raw, config, demo, opts, label=str(entry.scene_dir), refiner=refiners.get(key),
                             device=device)
        if model.refiner is not None:
            refiners[key] = model.refiner
        model.info["hand"] = hand.record()
        save_model(model, out)
        fit_s[method] = time.perf_counter() - t
    return {"task": task.name, "demo": origin, "fit_s": fit_s}


def prepare_or_fail(suite: Suite, task: TaskSpec, methods: Sequence[str], settings: RunSettings, layout: Layout,
                    search_workers: int = 1) -> dict[str, Any]:
    """:func:`prepare_task`, or, for a task that cannot be prepared (no demo found on its
    source, a file that cannot be read), a record with its reason (``error``) instead of the
    exception: the run goes on with the other tasks, and a resumed run tries this one again."""
    try:
        return prepare_task(suite, task, methods, settings, layout, search_workers)
    except InputError as exc:
        return {"task": task.name, "demo": None, "fit_s": {}, "error": driver_words(str(exc))}


_MODELS: dict[Path, Any] = {}


def _model(path: Path) -> Any:
    from sparsedff.model import load_model

    if path not in _MODELS:
        _MODELS[path] = load_model(path)
    return _MODELS[path]


def run_bench_trial(
    suite: Suite, task: TaskSpec, trial: int, methods: Sequence[str], settings: RunSettings, layout: Layout
) -> list[dict[str, Any]]:
    """One target scene, every method not yet finished on it: transfer, execute, record.

    Returns the records written now (finished ones are skipped).
    """
    from sparsedff.bench.cache import SceneCache
    from sparsedff.device import resolve_device
    from sparsedff.grasp_transfer import transfer_features
    from sparsedff.hand.hands import load_hand
    from sparsedff.pipeline import apply_features
    from sparsedff.sim.grasp import execute_grasp
    from sparsedff.sim.touch import execute_touch

    todo = [m for m in methods if applies(m, task) and not layout.finished(task.name, trial, m)]
    if not todo:
        return []
    cache = SceneCache(layout.cache)
    request = target_request(suite, task, trial, settings.width, settings.height, settings.depth_noise_m)
    t = time.perf_counter()
    entry = cache.scene(request, masks=not has_clutter(request), perturbation=settings.sensor)
    render_s = time.perf_counter() - t
    gt = entry.ground_truth()
    src_request = source_request(suite, task, settings.width, settings.height)
    source = cache.scene(src_request, masks=not has_clutter(src_request))
    source_gt = source.ground_truth()
    hand = load_hand(settings.hand)
    device = resolve_device(settings.device)
    records = []
    extraction_s: dict[str, float] = {}
    for method in todo:
        folder = layout.trial_dir(task.name, trial)
        if method == "oracle-pose":
            demo, _ = _demo_pose(suite, task, source_gt, src_request, layout, hand)
            pose = oracle_pose(demo, source_gt, gt)
        else:
            model = _model(layout.model_dir(task.name, method))
            demo = model.demo
            t = time.perf_counter()
            cloud, raw, _ = cache.features(entry, model.config, device)
            # methods with the same backbone and cloud share one extraction; each is charged its cost
            key = json.dumps([model.config.backbone, model.config.backbone_options, model.config.cloud.model_dump(mode="json")],
                             sort_keys=True, default=str)
            features_s = extraction_s.setdefault(key, time.perf_counter() - t)
            target = apply_features(model, cloud, raw, label=str(entry.scene_dir), device=device)
            target = type(target)(target.cloud, target.features, {"features": features_s, **target.timing_s})
            if method == "oracle-features":
                model, target = _oracle_inputs(task, model, target, cache, source, entry)
            pose = transfer_features(model, target, hand, settings.optimize_config(method), settings.init_config(),
                                     inputs={"model": str(layout.model_dir(task.name, method)), "scene": str(entry.scene_dir)},
                                     closing=settings.closing, device=device).pose
        pose.write(folder / f"{method}.pose.json")
        out = folder / f"{method}.outcome.json"
        energy = pose.energy or {}
        truth = truth_pose(task, demo, source_gt, gt)
        accuracy = None if truth is None else pose_error(hand, pose, truth[0], truth[1])
        video = layout.video(task.name, trial, method) if settings.videos else None
        if task.part is None:
            outcome = execute_grasp(gt, pose, hand=hand, out=out, video=video)
            executed = {"lift_m": outcome.lift_m, "slip_m": outcome.slip_m}
        else:
            touch = execute_touch(gt, pose, task.part, settings.touch, hand=hand, out=out, video=video)
            outcome, executed = touch, {"lift_m": None, "slip_m": None, "touch": {
                "part": touch.part, "palm_on_part": touch.palm_on_part, "fingers_on_part": touch.fingers_on_part,
                "elsewhere": touch.elsewhere, "max_depth_m": touch.max_depth_m}}
        record = {
            "task": task.name, "trial": trial, "method": method, "success": outcome.success, "reason": outcome.reason,
            **executed, "initial_penetration_m": outcome.initial_penetration_m,
            "transfer_s": (pose.timing_s or {}).get("total"), "timing_s": pose.timing_s,
            "grasp_s": sum(outcome.timing_s.values()), "energy": energy, "target": request.model_dump(mode="json"),
            "render_s": render_s, "seed": [task.seed, trial], "pose_error": accuracy,
        }
        write_json(layout.record(task.name, trial, method), record)
        records.append(record)
    return records


def _oracle_inputs(task: TaskSpec, model: Any, target: Any, cache: Any, source: Any, entry: Any) -> tuple[Any, Any]:
    """``oracle-features``: the model and target features replaced by ground-truth ones
    (:func:`sparsedff.bench.oracles.oracle_field`)."""
    from sparsedff.sim.groundtruth import load_ground_truth

    source_cloud, source_names = cache.cloud(source, model.config)
    _, target_names = cache.cloud(entry, model.config)
    return oracle_field(task, model, target, source_cloud, source_names, target_names,
                        load_ground_truth(source.eval_dir), load_ground_truth(entry.eval_dir))
