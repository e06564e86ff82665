"""``python -m sparsedff.sim.demo``: re-make the stored demos (:mod:`sparsedff.sim.demo_store`)
with the demo searches (:func:`~sparsedff.sim.demo_search.synthesize_demo`,
:func:`~sparsedff.sim.touch_demo.synthesize_touch_demo`), one object per process, or check
them under perturbations (``--check``).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from sparsedff.errors import InputError
from sparsedff.hand.description import DEFAULT_HAND
from sparsedff.hand.hands import load_hand
from sparsedff.hand.pose import HandPose
from sparsedff.sim.demo_config import DemoConfig, hand_search_config
from sparsedff.sim.demo_search import perturb, synthesize_demo
from sparsedff.sim.demo_store import (
    DEMO_OBJECTS,
    TOUCH_DEMOS,
    canonical_source_request,
    demo_path,
    replacement_trials,
    stored_demo,
)
from sparsedff.sim.grasp import run_trial
from sparsedff.sim.handsim import build_grasp_sim, settled_gt
from sparsedff.sim.touch_demo import synthesize_touch_demo


def regenerate_demos(
    names: Sequence[str] = DEMO_OBJECTS,
    out_dir: str | Path | None = None,
    seed: int = 0,
    config: DemoConfig | None = None,
    check_trials: int = 10,
    attempts: int = 3,
    workers: int = 1,
    log: Callable[[str], None] | None = None,
    hand: str = DEFAULT_HAND,
) -> dict[str, dict[str, Any]]:
    """Re-make the stored demos: search each object's demo on its canonical source scene,
    keep it only if it passes ``check_trials`` re-placements, and write ``<name>.json``. A name
    ``object:part`` is a touch demo of that body part (:data:`TOUCH_DEMOS`;
    :func:`synthesize_touch_demo`, re-placements judged by the touch test), written to
    ``<object>.touch-<part>.json``.

    A search that finds nothing, or a demo that fails a re-placement, moves on to the next
    seed (at most ``attempts`` seeds; the last demo found is kept whatever its re-placement
    score, which its record shows; none found at all is an :class:`InputError`). Objects run in
    ``workers`` processes; with fewer objects than workers, one after the other, each search
    judging its candidates in ``workers`` processes. Returns per object the search record with
    the re-placement successes; ``log`` gets one line per finished object. ``hand`` is a
    built-in hand name or a description file; ``out_dir`` defaults to the package's
    ``data/demos`` (``data/demos/<hand>`` for another hand than the default). ``config``
    defaults to the hand's search settings (:func:`~sparsedff.sim.demo_config.hand_search_config`).
    """
    hand_name = load_hand(hand).name
    out = Path(out_dir) if out_dir is not None else demo_path(DEMO_OBJECTS[0], None, hand_name).parent
    out.mkdir(parents=True, exist_ok=True)
    # fewer objects than workers: one at a time, each search judging its candidates in ``workers``
    # processes (the same demo as in one, :mod:`sparsedff.sim.candidates`)
    search_workers = workers if len(names) < workers else 1
    jobs = [(name, out, seed, config if ":" not in name else None, check_trials, attempts, str(hand), search_workers)
            for name in names]
    summary: dict[str, dict[str, Any]] = {}
    if workers > 1 and search_workers == 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            results = list(pool.map(_regenerate_one, jobs))
    else:
        results = [_regenerate_one(job) for job in jobs]
    failed = [f"{name}: {error}" for name, record, error in results if record is None]
    if failed:
        raise InputError("regenerate_demos", "; ".join(failed))
    for name, record, _ in results:
        assert record is not None
        summary[name] = record
        if log is not None:
            keys = ("seed", "counts", "perturbation_passes", "contact_parts", "fingers_on_part", "replacement", "search_s")
            log(json.dumps({name: {k: record[k] for k in keys if k in record}}))
    return summary


#: The command that regenerates the stored demos (recorded in each file).
REGENERATE_COMMAND = "python -m sparsedff.sim.demo --workers 2"
#: The command that regenerates the stored touch demos.
REGENERATE_TOUCH_COMMAND = "python -m sparsedff.sim.demo --workers 2 " + " ".join(f"{o}:{p}" for o, p in TOUCH_DEMOS)


def _regenerate_one(
    job: tuple[str, Path, int, DemoConfig | None, int, int, str, int],
) -> tuple[str, dict[str, Any] | None, str | None]:
    """One object of :func:`regenerate_demos` → (name, record, None) or (name, None, error)."""
    name, out, seed, config, check_trials, attempts, hand_spec, search_workers = job
    hand = load_hand(hand_spec)
    obj, _, part = name.partition(":")
    request = canonical_source_request(obj)
    gt = settled_gt(request)
    demo, outcomes, wins, error = None, [], 0, None
    for attempt in range(attempts):
        try:
            found = (synthesize_demo(gt, seed + attempt, config, hand, workers=search_workers) if not part
                     else synthesize_touch_demo(gt, part, seed + attempt, hand=hand, workers=search_workers))
        except InputError as exc:
            error = exc.problem
            continue
        demo = found
        outcomes = replacement_trials(request, demo, check_trials, seed=seed, part=part or None, hand=hand)
        wins = sum(o.success for o in outcomes)
        if wins == check_trials:
            break
    if demo is None:
        return name, None, error
    record = dict(demo.extra["demo"])
    record["replacement"] = {
        "trials": check_trials,
        "successes": wins,
        "xy_m": [-0.08, 0.08],
        "yaw_deg": [0, 360],
        **({"lift_m": [round(o.lift_m, 4) for o in outcomes]} if not part else
           {"reasons": [o.reason for o in outcomes]}),
    }
    hand_flag = ("" if hand_spec == DEFAULT_HAND else f" --hand {hand_spec}") + (f" --seed {seed}" if seed else "")
    if part:
        record["regenerate"] = REGENERATE_TOUCH_COMMAND + hand_flag
    else:
        joint = (config or hand_search_config(hand)).perturb_joint_rad
        record["regenerate"] = f"{REGENERATE_COMMAND} {name}" + (
            f" --perturb-joint-rad {joint:g}" if joint != hand_search_config(hand).perturb_joint_rad else "") + hand_flag
    final = HandPose(position=demo.position, quaternion_wxyz=demo.quaternion_wxyz, joints=demo.joints,
                     hand=demo.hand, extra={"demo": record})
    final.write(out / demo_path(obj, part or None, hand.name).name)
    return name, record, None


def perturbation_check(name: str, trials: int = 16, seed: int = 123, config: DemoConfig | None = None,
                       demo: HandPose | None = None, hand: str = DEFAULT_HAND) -> int:
    """How many of ``trials`` perturbed copies of a demo (the stored one of ``name`` for
    ``hand``, or ``demo``) still lift the object on its canonical scene: the search's
    robustness check (:func:`perturb` with ``config``'s palm and joint errors) on a larger,
    fixed sample."""
    hand = load_hand(hand)
    config = config or hand_search_config(hand)
    sim = build_grasp_sim(settled_gt(canonical_source_request(name)), config.grasp, hand)
    demo = demo or stored_demo(name, hand)
    rng = np.random.default_rng(seed)
    return sum(run_trial(sim, perturb(demo, rng, config.perturb_translation_m, config.perturb_rotation_deg,
                                      config.perturb_joint_rad, hand), config.grasp).success for _ in range(trials))


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m sparsedff.sim.demo [NAME ...] [--workers N] [--out DIR] [--perturb-joint-rad R]``: regenerate demos.

    Returns the exit code: 0, or 2 with one ``sparsedff: error:`` line (a bad name or hand
    file, a search that found no demo)."""
    try:
        _main(argv)
    except InputError as exc:
        print(f"sparsedff: error: {exc}", file=sys.stderr)
        return 2
    return 0


def _main(argv: Sequence[str] | None) -> None:
    parser = argparse.ArgumentParser(prog="python -m sparsedff.sim.demo", description="regenerate demos")
    parser.add_argument("names", nargs="*", default=list(DEMO_OBJECTS),
                        help="library objects, or object:part for a touch demo (default: the benchmark's grasp sources)")
    parser.add_argument("--workers", type=int, default=1,
                        help="processes: objects searched in parallel, or one object's candidates judged in parallel "
                             "when there are fewer objects than workers (the same demos)")
    parser.add_argument("--out", type=Path, default=None, help="directory to write (default: the package data)")
    parser.add_argument("--perturb-joint-rad", type=float, default=None,
                        help="σ of the joint errors of the robustness check, joint units (default: the hand's search "
                             "setting, 0.05 rad for the built-in hands, 3 mm for the gripper; 0: the check before issue 14)")
    parser.add_argument("--seed", type=int, default=0, help="the first search seed (the next ones follow it)")
    parser.add_argument("--hand", default=DEFAULT_HAND,
                        help="the hand: a built-in name (shadow, inspire, panda-gripper) or a sparsedff-hand/1 file")
    parser.add_argument("--check", action="store_true",
                        help="only check the stored demos: perturbed lifts out of 16 (no search, nothing written)")
    args = parser.parse_args(argv)
    config = hand_search_config(load_hand(args.hand))
    if args.perturb_joint_rad is not None:
        config = config.model_copy(update={"perturb_joint_rad": args.perturb_joint_rad})
    if args.check:
        for name in args.names:
            passed = perturbation_check(name, config=config, hand=args.hand)
            print(f"{name}: {passed}/16 lifted under 5 mm, 5° and σ {config.perturb_joint_rad:g} rad")
        return
    regenerate_demos(args.names, out_dir=args.out, seed=args.seed, workers=args.workers, log=print, config=config,
                     hand=args.hand)


if __name__ == "__main__":
    sys.exit(main())
