"""Two finished ``sparsedff bench run`` directories of the same suite and method, trial by
trial: did the optimiser pick the same restart, with what energy, where, and with what outcome.

For every (task, trial) present in both runs: the picked restart (the one whose final energy
is the pose's), the relative difference of the picked energies, the wrist distance and angle
between the two transferred poses, and both outcomes. Prints a table per task and the totals,
as the halving study does for a schedule (docs/performance.md): "same pick" counts the trials
where both runs chose the same restart, "equal energy" those within ``--energy-tol`` of each
other either way.

    python scripts/compare_runs.py runs/paper-before runs/paper-after --method sparsedff
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np


def _trials(run: Path, method: str) -> dict[tuple[str, str], dict[str, Any]]:
    out = {}
    for pose_file in sorted((run / "work" / "trials").glob(f"*/*/{method}.pose.json")):
        trial_dir = pose_file.parent
        result = trial_dir / f"{method}.json"
        if not result.is_file():
            continue
        pose = json.loads(pose_file.read_text())
        out[trial_dir.parent.name, trial_dir.name] = {"pose": pose, "result": json.loads(result.read_text())}
    return out


def _pick(pose: dict[str, Any]) -> int:
    restarts = np.asarray(pose["restarts"], dtype=np.float64)
    return int(np.argmin(np.abs(restarts - pose["energy"]["total"])))


def _angle_deg(qa: list[float], qb: list[float]) -> float:
    dot = abs(float(np.dot(qa, qb)))
    return float(np.degrees(2.0 * np.arccos(min(1.0, dot))))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before", type=Path)
    parser.add_argument("after", type=Path)
    parser.add_argument("--method", default="sparsedff")
    parser.add_argument("--energy-tol", type=float, default=1e-3, help="relative energy difference counted as equal")
    args = parser.parse_args()
    a, b = _trials(args.before, args.method), _trials(args.after, args.method)
    common = sorted(set(a) & set(b))
    rows: dict[str, list[dict[str, float]]] = {}
    for key in common:
        pa, pb = a[key]["pose"], b[key]["pose"]
        ea, eb = pa["energy"]["total"], pb["energy"]["total"]
        rows.setdefault(key[0], []).append({
            "same_pick": float(_pick(pa) == _pick(pb)),
            "rel_energy": abs(eb - ea) / max(abs(ea), 1e-12),
            "wrist_cm": 100 * float(np.linalg.norm(np.subtract(pa["wrist"]["position"], pb["wrist"]["position"]))),
            "wrist_deg": _angle_deg(pa["wrist"]["quaternion_wxyz"], pb["wrist"]["quaternion_wxyz"]),
            "success_a": float(a[key]["result"]["success"]),
            "success_b": float(b[key]["result"]["success"]),
        })
    print("| task | trials | same pick | equal energy | median energy change | median wrist cm / ° | lifted before → after | lost / won |")
    print("|---|---|---|---|---|---|---|---|")
    everything = [r for rs in rows.values() for r in rs]
    for task, rs in [*rows.items(), ("all", everything)]:
        rel = np.array([r["rel_energy"] for r in rs])
        sa = np.array([r["success_a"] for r in rs])
        sb = np.array([r["success_b"] for r in rs])
        print(f"| {task} | {len(rs)} | {int(sum(r['same_pick'] for r in rs))} | {int((rel <= args.energy_tol).sum())} | "
              f"{np.median(rel):.1e} | {np.median([r['wrist_cm'] for r in rs]):.2f} / "
              f"{np.median([r['wrist_deg'] for r in rs]):.1f} | {int(sa.sum())} → {int(sb.sum())} | "
              f"{int((sa > sb).sum())} / {int((sb > sa).sum())} |")


if __name__ == "__main__":
    main()
