"""Where the default optimiser loop spends its time, phase by phase of successive halving.

On the fixed scene pair of ``sparsedff bench perf``, the model is fitted and the target's
features computed once; then the default loop (16 restarts halved at 10, 20, 30 and 50 % of 300
iterations: B = 16, 8, 4, 2, 1) runs ``--repeats`` times on one and on two threads, alternating,
timing every iteration through the progress callback, with each ``--gradients`` choice
(``OptimizeConfig.gradient``: ``chain``, the default, and ``autograd``, the code before issue
18's item 3), the runs interleaved. Prints the median milliseconds per iteration in each phase
and the loop's total, per thread count and gradient.

    python scripts/optimize_phases.py --repeats 3
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from sparsedff.bench.cache import SceneCache
from sparsedff.bench.perf import PERF_SUITE, PERF_TASK
from sparsedff.bench.suite import load_suite, source_request, target_request
from sparsedff.hand import shadow_hand
from sparsedff.hand.init import initial_poses
from sparsedff.hand.optimize import OptimizeConfig, optimize_grasp, query_points, source_distances, source_features
from sparsedff.model import FitConfig
from sparsedff.pipeline import fit, scene_features, source_field, target_field
from sparsedff.scene.io import read_scene
from sparsedff.sim.demo_store import stored_demo


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--cache", type=Path, default=Path("runs/cache"), help="scene cache directory")
    parser.add_argument("--gradients", default="chain,autograd", help="comma-separated OptimizeConfig.gradient values")
    args = parser.parse_args()

    suite = load_suite(PERF_SUITE)
    task = next(t for t in suite.tasks if t.name == PERF_TASK)
    scenes = SceneCache(args.cache)
    source = read_scene(scenes.scene(source_request(suite, task)).scene_dir)
    target_scene = read_scene(scenes.scene(target_request(suite, task, 0)).scene_dir)
    hand = shadow_hand()
    model = fit(source, stored_demo(task.demo.object, hand), FitConfig())
    target = scene_features(model, target_scene)
    opt = OptimizeConfig()
    sf, tf = source_field(model), target_field(model, target)
    query = query_points(hand, opt)
    f_src = source_features(hand, sf, model.demo, query)
    d_src = source_distances(hand, sf, model.demo, query)
    starts = initial_poses(hand, model.demo, opt.restarts, src_points=model.source.points,
                           tgt_points=target.cloud.points, src_features=model.source.features,
                           tgt_features=target.features)
    bounds = [0, *sorted({round(f * opt.iterations) for f in opt.halve_at}), opt.iterations]
    sizes = [opt.restarts // 2**k for k in range(len(bounds) - 1)]
    gradients = args.gradients.split(",")
    runs: dict[tuple[int, str], list[tuple[float, list[float]]]] = {(t, g): [] for t in (1, 2) for g in gradients}
    for _ in range(args.repeats):
        for threads, gradient in runs:
            stamps = [time.perf_counter()]
            cfg = opt.model_copy(update={"threads": threads, "gradient": gradient})
            result = optimize_grasp(hand, tf, f_src, query, target.cloud.points, starts.poses, cfg, d_src=d_src,
                                    progress=lambda i, n: stamps.append(time.perf_counter()))
            ms = 1e3 * np.diff(stamps)
            runs[threads, gradient].append(
                (result.timing_s["total"], [float(ms[a:b].mean()) for a, b in zip(bounds[:-1], bounds[1:])]))
    print("| threads | gradient | loop s | " + " | ".join(f"ms/it at B = {b}" for b in sizes) + " |")
    print("|---|---|---|" + "---|" * len(sizes))
    for (threads, gradient), rs in runs.items():
        total = np.median([r[0] for r in rs])
        phases = np.median([r[1] for r in rs], axis=0)
        print(f"| {threads} | {gradient} | {total:.2f} | " + " | ".join(f"{v:.1f}" for v in phases) + " |")


if __name__ == "__main__":
    main()
