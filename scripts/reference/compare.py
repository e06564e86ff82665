"""Compare two benchmark outputs that must agree (issue 15's refactoring reference).

    python scripts/reference/compare.py runs/ref-before runs/ref-after            # bench run
    python scripts/reference/compare.py runs/ref-before-corr runs/ref-after-corr  # bench corr

For ``bench run`` directories: every trial of the first exists in the second, with the same
success and reason, and the same executed pose (wrist position, quaternion and every joint to
``--tol``, default 1e-9). For ``bench corr`` directories: the same rows, every figure equal
(timings excepted), the method names of before the registry mapped onto today's (``full`` is
``sparsedff``, ``neither`` is ``dff``). Prints one line per difference and exits 1 if any.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

#: Row fields that measure the machine, not the result.
TIMING_KEYS = {"fit_s", "wall_s", "transfer_s", "grasp_s", "timing_s"}
LEGACY = {"full": "sparsedff", "neither": "dff"}


def _pose_numbers(path: Path) -> list[float]:
    pose = json.loads(path.read_text())
    w = pose["wrist"]
    return [*w["position"], *w["quaternion_wxyz"], *(pose["joints"][k] for k in sorted(pose["joints"]))]


def compare_runs(a: Path, b: Path, tol: float) -> list[str]:
    problems: list[str] = []
    trials = sorted((a / "work" / "trials").glob("*/*/*.outcome.json"))
    if not trials:
        return [f"{a}: no trials"]
    for outcome in trials:
        rel = outcome.relative_to(a)
        record = outcome.with_name(outcome.name.replace(".outcome.json", ".json"))
        other = b / rel
        if not other.is_file():
            problems.append(f"{rel}: missing in {b}")
            continue
        ra = json.loads(record.read_text())
        rb = json.loads((b / record.relative_to(a)).read_text())
        for key in ("success", "reason"):
            if ra.get(key) != rb.get(key):
                problems.append(f"{rel}: {key} {ra.get(key)!r} != {rb.get(key)!r}")
        pa, pb = (p.with_name(p.name.replace(".outcome.json", ".pose.json")) for p in (outcome, other))
        if pa.is_file():
            na, nb = _pose_numbers(pa), _pose_numbers(pb)
            worst = max(abs(x - y) for x, y in zip(na, nb, strict=True))
            if worst > tol:
                problems.append(f"{rel}: pose differs by {worst:.3g}")
    print(f"{len(trials)} trials compared")
    return problems


def _key(row: dict) -> tuple:
    backbone, _, method = row["method"].partition("/")
    return (row.get("split"), row["task"], backbone, LEGACY.get(method, method), row["noise_m"], row.get("seed"), row["queries"])


def _equal(x: object, y: object) -> bool:
    if isinstance(x, float) and isinstance(y, float):
        return x == y or (math.isnan(x) and math.isnan(y))
    return x == y


def compare_corr(a: Path, b: Path) -> list[str]:
    rows_a = {_key(r): r for r in json.loads((a / "results.json").read_text())["rows"]}
    rows_b = {_key(r): r for r in json.loads((b / "results.json").read_text())["rows"]}
    problems = [f"row {k} only in {a}" for k in rows_a.keys() - rows_b.keys()]
    problems += [f"row {k} only in {b}" for k in rows_b.keys() - rows_a.keys()]
    for k in rows_a.keys() & rows_b.keys():
        ra, rb = rows_a[k], rows_b[k]
        for field in sorted((ra.keys() | rb.keys()) - TIMING_KEYS - {"method", "variant"}):
            if not _equal(ra.get(field), rb.get(field)):
                problems.append(f"row {k}: {field} {ra.get(field)!r} != {rb.get(field)!r}")
    print(f"{len(rows_a)} correspondence rows compared")
    return problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("before", type=Path)
    parser.add_argument("after", type=Path)
    parser.add_argument("--tol", type=float, default=1e-9, help="largest pose difference allowed")
    args = parser.parse_args(argv)
    if (args.before / "work" / "run.json").is_file():
        problems = compare_runs(args.before, args.after, args.tol)
    else:
        problems = compare_corr(args.before, args.after)
    for p in problems:
        print(p)
    print("identical" if not problems else f"{len(problems)} differences")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
