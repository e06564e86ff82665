"""Re-execute the touch poses a ``bench run`` stored, under other touch protocols (diagnosis).

The poses are the run's own (``OUT/work/trials/<task>/<trial>/<method>.pose.json``), so only the
execution changes between the columns; the criterion is :class:`~sparsedff.sim.touch.TouchConfig`'s
unless an override changes it. Each ``--config`` is a comma-separated list of ``KEY=VALUE``
overrides (``""``: the defaults)::

    python scripts/rejudge_touch.py runs/val-beyond --config "" --config press_m=0.03 \\
        --config press_m=0.03,guard_approach=true
"""

from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path

from sparsedff.hand.pose import read_pose
from sparsedff.overrides import parse_overrides
from sparsedff.sim.touch import TouchConfig, execute_touch


def _scenes(run: Path) -> dict[str, Path]:
    """Each cached scene's request (canonical JSON) → its ``eval/gt.json``."""
    out = {}
    for request in (run / "work" / "cache" / "scenes").glob("*/request.json"):
        out[json.dumps(json.loads(request.read_text()), sort_keys=True)] = request.parent / "eval" / "gt.json"
    return out


def main(argv: list[str] | None = None) -> dict[tuple[str, str, str], collections.Counter[str]]:
    """Print, and return, the reasons of every (task, method, config) of the run."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("--config", action="append", default=None, help="KEY=VALUE,... overrides of TouchConfig")
    parser.add_argument("--methods", default=None, help="comma-separated methods (default all)")
    args = parser.parse_args(argv)
    configs = {c: TouchConfig(**parse_overrides([i for i in c.split(",") if i], "--config")) for c in (args.config or [""])}
    scenes = _scenes(args.run)
    methods = None if args.methods is None else set(args.methods.split(","))
    tally: dict[tuple[str, str, str], collections.Counter[str]] = collections.defaultdict(collections.Counter)
    for record_path in sorted((args.run / "work" / "trials").glob("*/*/*.json")):
        if record_path.name.endswith((".pose.json", ".outcome.json")):
            continue
        record = json.loads(record_path.read_text())
        if record.get("touch") is None or (methods is not None and record["method"] not in methods):
            continue
        gt = scenes[json.dumps(record["target"], sort_keys=True)]
        pose, _ = read_pose(record_path.with_name(f"{record['method']}.pose.json"))
        for name, config in configs.items():
            outcome = execute_touch(gt, pose, record["touch"]["part"], config)
            tally[(record["task"], record["method"], name)][outcome.reason] += 1
    for (task, method, name), reasons in sorted(tally.items()):
        print(f"{task:42s} {method:16s} {name or 'defaults':40s} {reasons['touched']}/{sum(reasons.values())} {dict(reasons)}")
    return dict(tally)


if __name__ == "__main__":
    main()
