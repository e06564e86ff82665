"""The Ray executor's own costs, for docs/cluster.md: the round trip of an empty job, and the
object-store transfer of a task's models, on a local Ray instance; and, given finished runs,
their bytes and seconds per job.

    python scripts/ray_overhead.py [--cpus 2] [--jobs 400] [RUN_DIR ...]

Prints one JSON document. A RUN_DIR is a ``bench run --out`` (of either executor): its
``results.json`` gives the wall time and the executor's statistics, its ``work/tasks`` the
models' sizes.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path


def _noop(i: int) -> int:
    return i


def _touch(bundle: dict[str, bytes]) -> int:
    return sum(len(v) for v in bundle.values())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="*", type=Path)
    parser.add_argument("--cpus", type=int, default=2)
    parser.add_argument("--jobs", type=int, default=400)
    args = parser.parse_args()

    import ray

    from sparsedff.bench import remote
    from sparsedff.bench.executor import connect_ray

    out: dict[str, object] = {}
    t = time.perf_counter()
    pool = connect_ray(None, args.cpus)
    out["start_s"] = time.perf_counter() - t
    try:
        pool.map(_noop, [(i,) for i in range(2 * args.cpus)], lambda _j, _r: None)  # warm the workers
        t = time.perf_counter()
        pool.map(_noop, [(i,) for i in range(args.jobs)], lambda _j, _r: None)
        out["empty_job_ms"] = 1000 * (time.perf_counter() - t) / args.jobs * args.cpus  # per job, per CPU
        models = next((r / "work" / "tasks" for r in args.runs if (r / "work" / "tasks").is_dir()), None)
        if models is not None:
            sizes, seconds = [], []
            for task in sorted(models.iterdir()):
                bundle = remote.read_tree(task)
                t = time.perf_counter()
                ref = pool.put(bundle)
                pool.map(_touch, [(ref,)], lambda _j, _r: None)
                seconds.append(time.perf_counter() - t)
                sizes.append(remote.bundle_size(bundle))
                del ref
            out["task_models_mb"] = {"median": statistics.median(sizes) / 1e6, "max": max(sizes) / 1e6}
            out["task_models_put_get_s"] = {"median": statistics.median(seconds), "max": max(seconds)}
    finally:
        pool.close()
    if ray.is_initialized():
        ray.shutdown()
    for run in args.runs:
        results = json.loads((run / "results.json").read_text())
        config = results["config"]
        trials = sum(r["trials"] for r in results["rows"]) // max(len(results["config"]["methods"]), 1)
        stats = config.get("executor_stats") or {}
        out[str(run)] = {"executor": config.get("executor"), "wall_s": config["wall_s"], "cpus": config.get("executor_cpus"),
                         "trial_jobs": trials, "prepare_jobs": stats.get("jobs", 0) - trials, **stats}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
