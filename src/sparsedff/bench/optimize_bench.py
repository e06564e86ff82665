"""The optimiser's timing on a synthetic workload (``python -m sparsedff.bench.optimize_bench``).

:func:`benchmark` times :func:`~sparsedff.hand.optimize.optimize_grasp` on a cylinder with smooth
random features and a known optimum; its profile, and why the optimiser's result must stay
bit-identical (the optimisation is chaotic), are in ``docs/profile-optimize.md``. Flags:
``--restarts --iterations --num-points --object-points --channels --threads --halve-at
--knn-candidates`` (defaults: 16 restarts, 300 iterations, Q = 500, 3000 points, C = 64, one
thread, every restart to the end, no neighbour reuse).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from sparsedff.field.field import FeatureField
from sparsedff.hand.init import restarts_around_cloud
from sparsedff.hand.hands import shadow_hand
from sparsedff.hand.optimize import OptimizeConfig, optimize_grasp, query_points, source_features
from sparsedff.hand.pose import HandPose
from sparsedff.hand.surface_config import SurfaceSamplingConfig


def benchmark(
    *,
    restarts: int = 16,
    iterations: int = 300,
    num_points: int = 500,
    object_points: int = 3000,
    channels: int = 64,
    threads: int | None = 1,
    halve_at: tuple[float, ...] = (),
    knn_candidates: int | None = None,
    seed: int = 0,
) -> dict[str, float | int | str | None]:
    """Time :func:`~sparsedff.hand.optimize.optimize_grasp` on a synthetic workload and return the figures.

    The target is the surface of an upright cylinder (radius 4 cm, height 12 cm, lid, no
    bottom) of ``object_points`` points with smooth random features (``channels`` random
    Fourier features of the position, length scale 3 cm), a
    :class:`~sparsedff.field.field.FeatureField` with its defaults. The demo hand holds it from
    the side (palm 5 cm from the surface, fingers mildly flexed); the restarts start around the
    cloud (:func:`~sparsedff.hand.init.restarts_around_cloud`). ``f_src`` is the field at the
    demo pose, so the optimum is known.
    """
    rng = np.random.default_rng(seed)
    radius, height = 0.04, 0.12
    side = round(object_points * height / (height + radius / 2))
    phi = rng.uniform(0.0, 2.0 * np.pi, object_points)
    rho = np.sqrt(rng.uniform(0.0, 1.0, object_points)) * radius
    z = np.where(np.arange(object_points) < side, rng.uniform(0.0, height, object_points), height)
    r = np.where(np.arange(object_points) < side, radius, rho)
    cloud = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    W = rng.normal(size=(3, channels)) / 0.03
    features = np.cos(cloud @ W + rng.uniform(0.0, 2.0 * np.pi, channels)).astype(np.float32)
    target = FeatureField(cloud, features)

    hand = shadow_hand()
    R = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    palm_centre = np.array([0.011, 0.0, 0.038])
    # a partly closed hand: 40 % of the way from the open hand to the middle of its grasp synergy
    q_open = hand.default_q()
    q = q_open + 0.4 * (hand.synergy("grasp").mean(axis=1) - q_open)
    q = hand.expand(hand.reduce(torch.as_tensor(q))).numpy()
    demo = HandPose.from_arrays(hand, np.array([radius + 0.05, 0.0, 0.06]) - R @ palm_centre, R, q)
    cfg = OptimizeConfig(
        restarts=restarts,
        iterations=iterations,
        surface=SurfaceSamplingConfig(num_points=num_points),
        threads=threads,
        halve_at=halve_at,
        knn_candidates=knn_candidates,
        seed=seed,
    )
    query = query_points(hand, cfg)
    f_src = source_features(hand, target, demo, query)
    init = restarts_around_cloud(
        cloud, demo, restarts, seed, hand=hand, source_centroid=cloud.mean(0)
    )
    cpu = time.process_time()
    result = optimize_grasp(hand, target, f_src, query, cloud, init, cfg)
    cpu = time.process_time() - cpu
    return {
        "restarts": restarts,
        "iterations": iterations,
        "query_points": len(query),
        "object_points": object_points,
        "penetration_points": min(object_points, cfg.max_penetration_points),
        "channels": channels,
        "threads": threads,
        "halve_at": ",".join(f"{f:g}" for f in halve_at) or None,
        "knn_candidates": knn_candidates,
        "optimize_s": result.timing_s["optimize"],
        "total_s": result.timing_s["total"],
        "cpu_s": cpu,
        "ms_per_iteration": 1e3 * result.timing_s["optimize"] / max(iterations, 1),
        "best_total": result.energy["total"],
    }


def main(argv: list[str] | None = None) -> None:
    """``python -m sparsedff.bench.optimize_bench [flags]``: :func:`benchmark`'s figures as JSON."""
    parser = argparse.ArgumentParser(description="Time optimize_grasp on a synthetic workload.")
    parser.add_argument("--restarts", type=int, default=16)
    parser.add_argument("--iterations", type=int, default=300)
    parser.add_argument("--num-points", type=int, default=500)
    parser.add_argument("--object-points", type=int, default=3000)
    parser.add_argument("--channels", type=int, default=64)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--halve-at", type=float, nargs="*", default=(),
                        help="fractions of the iterations at which the worse half of the restarts stops")
    parser.add_argument("--knn-candidates", type=int, default=0, help="K' for kNN reuse; 0 = off")
    args = parser.parse_args(argv)
    print(json.dumps(benchmark(
        restarts=args.restarts, iterations=args.iterations, num_points=args.num_points,
        object_points=args.object_points, channels=args.channels, threads=args.threads,
        halve_at=tuple(args.halve_at), knn_candidates=args.knn_candidates or None,
    ), indent=2))


if __name__ == "__main__":
    main()
