"""What successive halving of the restarts (``OptimizeConfig.halve_at``) would change in a
finished grasp benchmark, measured exactly.

For every (task, trial) of a finished ``sparsedff bench run`` (its cached scenes and fitted
models), the transfer is re-run with all restarts to the end, recording every restart's total
energy at every iteration (``OptimizeResult.history``) and its final pose. A halving schedule
stops the worse half of the running restarts at each of its fractions, ranked by that history,
so the restart it returns is the best of its survivors; a surviving restart's trajectory does
not depend on the others (every term is per batch element; ``tests/hand/test_optimize.py``
checks this), so its final pose is the one recorded here. The restarts some schedule picks
instead of the full run's best are executed in simulation, which gives each schedule's success
rate on the same targets. ``--verify N`` re-runs N (task, trial) pairs with the first schedule
and compares the poses directly.

    python scripts/halving_study.py --run runs/paper --out runs/halving.json --workers 2

Writes ``OUT`` (JSON: per trial the picks and outcomes, per schedule the success rate, the
restart-iterations and the trials where it differs from the full run) and prints a table.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

SCHEDULES: tuple[tuple[float, ...], ...] = (
    (0.25, 0.5),
    (0.5,),
    (1 / 3, 2 / 3),
    (0.2, 0.4, 0.6),
    (0.15, 0.3, 0.5),
    (0.1, 0.25, 0.5),
    (0.1, 0.2, 0.3, 0.5),
)


def halving_pick(history: np.ndarray, totals: np.ndarray, fractions: tuple[float, ...]) -> tuple[int, float]:
    """The restart a halving schedule returns, and its restart-iterations as a fraction of
    the full run's, from a full run's (iterations, B) running totals and (B,) final totals
    (the same rule as :func:`sparsedff.hand.optimize.optimize_grasp`)."""
    iterations, restarts = history.shape
    active = np.arange(restarts)
    steps = sorted({int(round(f * iterations)) for f in fractions} - {0})
    cost, previous = 0, 0
    for step in steps:
        cost += active.size * (step - previous)
        previous = step
        if active.size > 1:
            keep = np.sort(np.argsort(history[step - 1, active], kind="stable")[: (active.size + 1) // 2])
            active = active[keep]
    cost += active.size * (iterations - previous)
    return int(active[np.argmin(totals[active])]), cost / (iterations * restarts)


def _job(args: tuple) -> dict[str, Any]:
    run, task_name, trial, verify = args
    import torch

    from sparsedff.bench.cache import SceneCache
    from sparsedff.bench.grasp_trial import _model
    from sparsedff.bench.pose_error import pose_error, truth_pose
    from sparsedff.bench.run_config import Layout, RunSettings
    from sparsedff.bench.suite import has_clutter, load_suite, source_request, target_request
    from sparsedff.hand import HandPose, shadow_hand
    from sparsedff.pipeline import apply_features
    from sparsedff.sim.grasp import execute_grasp
    from sparsedff.grasp_transfer import transfer_features

    torch.set_num_threads(1)
    layout = Layout(Path(run) / "work")
    settings = RunSettings.model_validate(json.loads((layout.root / "run.json").read_text())["settings"])
    suite = load_suite(json.loads((Path(run) / "results.json").read_text())["suite"])
    task = next(t for t in suite.tasks if t.name == task_name)
    cache = SceneCache(layout.cache)
    request = target_request(suite, task, trial, settings.width, settings.height, settings.depth_noise_m)
    entry = cache.scene(request, masks=not has_clutter(request), perturbation=settings.sensor)
    gt = entry.ground_truth()
    src_request = source_request(suite, task, settings.width, settings.height)
    source_gt = cache.scene(src_request, masks=not has_clutter(src_request)).ground_truth()
    model = _model(layout.model_dir(task.name, "sparsedff"))
    truth = truth_pose(task, model.demo, source_gt, gt)
    cloud, raw, _ = cache.features(entry, model.config)
    target = apply_features(model, cloud, raw, label=str(entry.scene_dir))
    hand = shadow_hand()
    everything = settings.optimize_config().model_copy(update={"halve_at": ()})
    full = transfer_features(model, target, hand, everything, settings.init_config()).optimization
    totals = full.restart_energies["total"]
    picks = {"full": full.best_index}
    cost = {"full": 1.0}
    for fractions in SCHEDULES:
        key = ",".join(f"{f:.3g}" for f in fractions)
        picks[key], cost[key] = halving_pick(full.history, totals, fractions)
    outcomes = {}
    for index in sorted(set(picks.values())):
        pose = HandPose.from_arrays(hand, full.final.positions[index], full.final.rotations[index], full.final.q[index])
        outcome = execute_grasp(gt, pose, hand=hand)
        outcomes[str(index)] = {"success": outcome.success, "reason": outcome.reason, "total": float(totals[index]),
                                "pose_error": None if truth is None else pose_error(hand, pose, truth[0], truth[1])}
    record: dict[str, Any] = {"task": task_name, "trial": trial, "picks": picks, "cost": cost, "outcomes": outcomes,
                              "optimize_s": full.timing_s["optimize"]}
    if verify:
        config = everything.model_copy(update={"halve_at": SCHEDULES[0]})
        halved = transfer_features(model, target, hand, config, settings.init_config()).optimization
        key = ",".join(f"{f:.3g}" for f in SCHEDULES[0])
        same = halved.best_index == picks[key]
        i = halved.best_index
        record["verify"] = {
            "schedule": key, "best_index": i, "predicted": picks[key], "optimize_s": halved.timing_s["optimize"],
            "max_position_diff_m": float(np.abs(halved.final.positions[i] - full.final.positions[i]).max()) if same else None,
            "max_joint_diff_rad": float(np.abs(halved.final.q[i] - full.final.q[i]).max()) if same else None,
        }
    return record


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", type=Path, required=True, help="a finished `sparsedff bench run --out` directory")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--trials", type=int, default=None, help="first N trials of each task (default: all)")
    parser.add_argument("--tasks", default=None, help="comma-separated task names (default: all)")
    parser.add_argument("--verify", type=int, default=0, help="re-run this many (task, trial) pairs halved")
    args = parser.parse_args()
    results = json.loads((args.run / "results.json").read_text())
    pairs = sorted((r["task"], i) for r in results["rows"] if r["method"] == "sparsedff" for i in range(r["trials"]))
    if args.trials is not None:
        pairs = [p for p in pairs if p[1] < args.trials]
    if args.tasks:
        pairs = [p for p in pairs if p[0] in args.tasks.split(",")]
    step = max(1, len(pairs) // max(args.verify, 1))
    jobs = [(str(args.run), t, i, args.verify > 0 and n % step == 0 and n // step < args.verify)
            for n, (t, i) in enumerate(pairs)]
    with ProcessPoolExecutor(max_workers=args.workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        records = list(pool.map(_job, jobs))
    args.out.write_text(json.dumps({"records": records}, indent=1) + "\n")
    keys = list(records[0]["picks"])
    summary = {}
    for key in keys:
        wins = [r["outcomes"][str(r["picks"][key])]["success"] for r in records]
        differs = [f"{r['task']}/{r['trial']}" for r in records if r["picks"][key] != r["picks"]["full"]]
        summary[key] = {"success_rate": float(np.mean(wins)), "restart_iterations": float(np.mean([r["cost"][key] for r in records])),
                        "differs": differs}
        errors = [e for r in records if (e := r["outcomes"][str(r["picks"][key])]["pose_error"]) is not None]
        if errors:
            names = sorted({k for e in errors for k in e})
            summary[key]["pose_error_median"] = {k: float(np.median([e[k] for e in errors if k in e])) for k in names}
    args.out.write_text(json.dumps({"summary": summary, "records": records}, indent=1) + "\n")
    print(f"{'schedule':>22} {'success':>8} {'cost':>6} {'differs':>8}")
    for key, s in summary.items():
        error = s.get("pose_error_median")
        detail = "" if not error else "  pose (median) " + ", ".join(f"{k} {v:.4g}" for k, v in error.items())
        print(f"{key:>22} {100 * s['success_rate']:7.1f}% {s['restart_iterations']:6.3f} {len(s['differs']):8d}{detail}")
    checks = [r["verify"] for r in records if "verify" in r]
    for c in checks:
        print("verify", c)


if __name__ == "__main__":
    main()
