"""The diagnosis table of docs/benchmark.md (issue 14): per task, the successes of each method
and oracle, with the failure reasons, from one or more ``bench run`` directories (finished or
not: the trial records are read directly).

Usage: .venv/bin/python scripts/diagnosis_table.py RUN_DIR [RUN_DIR ...] [--methods sparsedff,dff,oracle-features,oracle-pose]
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

from sparsedff.bench.run_config import Layout
from sparsedff.bench.suite import load_suite


def cells(run: Path, methods: list[str]) -> tuple[list[str], dict[tuple[str, str], list[dict]], dict[str, dict]]:
    """Task names in suite order, the records per (task, method), and the paper's rates."""
    layout = Layout(run / "work")
    records: dict[tuple[str, str], list[dict]] = {}
    for path in sorted((layout.root / "trials").glob("*/*/*.json")):
        if path.name.endswith((".pose.json", ".outcome.json")):
            continue
        r = json.loads(path.read_text())
        if r["method"] in methods:
            records.setdefault((r["task"], r["method"]), []).append(r)
    order: list[str] = []
    paper: dict[str, dict] = {}
    for name in ("paper", "paper-beyond", "rigid-reposing"):
        for task in load_suite(name).tasks:
            order.append(task.name)
            paper[task.name] = task.paper
    present = sorted({t for t, _ in records}, key=lambda t: order.index(t) if t in order else len(order))
    return present, records, paper


def cell(rs: list[dict] | None) -> str:
    if not rs:
        return "—"
    wins = sum(bool(r["success"]) for r in rs)
    reasons = Counter(r["reason"] for r in rs if not r["success"])
    why = ", ".join(f"{k} ×{v}" for k, v in sorted(reasons.items()))
    return f"{wins}/{len(rs)}" + (f" ({why})" if why else "")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--methods", default="sparsedff,dff,oracle-features,oracle-pose")
    args = parser.parse_args()
    methods = args.methods.split(",")
    print("| task | " + " | ".join(methods) + " | paper (SparseDFF) |")
    print("|---|" + "---|" * (len(methods) + 1))
    for run in args.runs:
        tasks, records, paper = cells(run, methods)
        for t in tasks:
            rate = paper.get(t, {}).get("sparsedff")
            ref = "—" if rate is None else f"{100 * rate:.0f} %"
            print(f"| {t} | " + " | ".join(cell(records.get((t, m))) for m in methods) + f" | {ref} |")


if __name__ == "__main__":
    main()
