"""The grasp benchmark's records, summary rows and report (Markdown and the trial gallery)."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from sparsedff.bench.oracles import applies
from sparsedff.bench.run_config import Layout
from sparsedff.bench.suite import Suite, TaskSpec, has_clutter


def collect(suite: Suite, methods: Sequence[str], layout: Layout) -> list[dict[str, Any]]:
    """The trial records of every (task, trial, method) found in the work directory."""
    records = []
    for task in suite.tasks:
        for trial in range(task.trials):
            for method in methods:
                path = layout.record(task.name, trial, method)
                if path.is_file():
                    records.append(json.loads(path.read_text()))
    return records


def summarise(suite: Suite, methods: Sequence[str], records: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Rows of ``results.json``: per (task, method), the trials, successes, success rate,
    median transfer seconds, the trial seeds, the failure reasons and the paper's rate."""
    rows = []
    for task in suite.tasks:
        for method in methods:
            rs = sorted((r for r in records if r["task"] == task.name and r["method"] == method), key=lambda r: r["trial"])
            wins = sum(bool(r["success"]) for r in rs)
            reasons: dict[str, int] = {}
            for r in rs:
                if not r["success"]:
                    reasons[r["reason"]] = reasons.get(r["reason"], 0) + 1
            times = [r["transfer_s"] for r in rs if r.get("transfer_s") is not None]
            rows.append({
                "task": task.name, "method": method, "trials": len(rs), "successes": wins,
                "success_rate": wins / len(rs) if rs else None,
                "median_transfer_s": float(np.median(times)) if times else None,
                "median_lift_m": float(np.median(lifts)) if (lifts := [r["lift_m"] for r in rs if r["lift_m"] is not None]) else None,
                "failures": reasons, "seeds": [r["seed"] for r in rs], "planned_trials": task.trials if applies(method, task) else 0,
                "paper_success_rate": task.paper.get(method),
                **_accuracy([r.get("pose_error") for r in rs]),
            })
    return rows


def unprepared(prepared: Sequence[Mapping[str, Any]]) -> dict[str, str]:
    """The tasks that could not be prepared: task → reason, from the preparation records."""
    return {r["task"]: r["error"] for r in prepared if r.get("error")}


def mark_failed(rows: Sequence[dict[str, Any]], prepared: Sequence[Mapping[str, Any]]) -> dict[str, str]:
    """:func:`unprepared`, each reason also set as ``error`` in the task's ``rows``."""
    failed = unprepared(prepared)
    for row in rows:
        if row["task"] in failed:
            row["error"] = failed[row["task"]]
    return failed


def _accuracy(errors: Sequence[Mapping[str, float] | None]) -> dict[str, Any]:
    """Medians of the trials' pose errors (same-object rigid tasks), and the fraction of trials
    within 2 cm and 15° of the truth (after the symmetry, where there is one)."""
    errs = [e for e in errors if e]
    if not errs:
        return {}
    out: dict[str, Any] = {k: float(np.median([e[k] for e in errs])) for k in errs[0]}
    sym = "_sym" if "wrist_m_sym" in errs[0] else ""
    out["within_2cm_15deg"] = float(np.mean([e[f"wrist_m{sym}"] <= 0.02 and e[f"wrist_deg{sym}"] <= 15 for e in errs]))
    return {f"pose_{k}": v for k, v in out.items()}


def _pct(rate: float | None) -> str:
    return "—" if rate is None else f"{100 * rate:.0f}"


def format_report(suite_name: str, tasks: Sequence[TaskSpec], methods: Sequence[str], rows: Sequence[Mapping[str, Any]],
                  command: str | None = None, failed: Mapping[str, str] | None = None) -> str:
    """``report.md``: the paper-shaped table (rows = methods, columns = tasks) with the paper's
    real-robot rate in brackets, the tasks that could not be prepared (``failed``: task →
    reason), then per-task details."""
    by = {(r["task"], r["method"]): r for r in rows}
    lines = [f"# Benchmark `{suite_name}`", ""]
    if command:
        lines += [f"Reproduce: `{command}`", ""]
    lines += ["Success rate in % over the trials in simulation; the paper's real-robot rate in brackets.", ""]
    head = ["method", *[t.name for t in tasks], "mean"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for m in methods:
        cells, rates = [m], []
        for t in tasks:
            r = by.get((t.name, m))
            if r is None or not r["trials"]:
                cells.append("—")
                continue
            rates.append(r["success_rate"])
            paper = r.get("paper_success_rate")
            partial = "" if r["trials"] == r["planned_trials"] else f" ({r['trials']}/{r['planned_trials']} trials)"
            cells.append(f"{_pct(r['success_rate'])}{'' if paper is None else f' [{_pct(paper)}]'}{partial}")
        cells.append(_pct(float(np.mean(rates))) if rates else "—")
        lines.append("| " + " | ".join(cells) + " |")
    if failed:
        lines += ["", "## Tasks that could not be prepared", ""]
        lines += [f"- `{task}`: {reason}" for task, reason in sorted(failed.items())]
    lines += ["", "## Details", "", "| task | method | successes | median transfer s | median lift cm | failures |",
              "|---|---|---|---|---|---|"]
    for t in tasks:
        for m in methods:
            r = by.get((t.name, m))
            if r is None or not r["trials"]:
                continue
            fails = ", ".join(f"{k} ×{v}" for k, v in sorted(r["failures"].items())) or "—"
            tt = "—" if r["median_transfer_s"] is None else f"{r['median_transfer_s']:.1f}"
            lift = "—" if r["median_lift_m"] is None else f"{100 * r['median_lift_m']:.1f}"
            lines.append(f"| {t.name} | {m} | {r['successes']}/{r['trials']} | {tt} | {lift} | {fails} |")
    acc = [(t, m, by[(t.name, m)]) for t in tasks for m in methods if by.get((t.name, m), {}).get("pose_wrist_m") is not None]
    if acc:
        lines += ["", "## Pose accuracy (same-object rigid tasks)", "",
                  "Median error of the transferred pose against the demo moved with the object; "
                  "for axisymmetric objects also after the best rotation about the axis (sym).", "",
                  "| task | method | wrist cm | wrist ° | fingertips cm | wrist cm (sym) | wrist ° (sym) | ≤ 2 cm & 15° |",
                  "|---|---|---|---|---|---|---|---|"]
        for t, m, r in acc:
            def c(key: str, scale: float = 1.0, digits: int = 1) -> str:
                return "—" if r.get(key) is None else f"{scale * r[key]:.{digits}f}"
            lines.append(f"| {t.name} | {m} | {c('pose_wrist_m', 100)} | {c('pose_wrist_deg', 1, 0)} | {c('pose_fingertip_m', 100)} | "
                         f"{c('pose_wrist_m_sym', 100)} | {c('pose_wrist_deg_sym', 1, 0)} | {_pct(r['pose_within_2cm_15deg'])} % |")
    return "\n".join(lines) + "\n"


def trial_gallery(records: Sequence[Mapping[str, Any]], layout: Layout, size: tuple[int, int] = (240, 180)) -> dict[str, Any]:
    """Caption → picture of one trial per (task, method): its first failure, else its first
    trial, re-run with pictures (the simulation is deterministic)."""
    from sparsedff.bench.cache import SceneCache
    from sparsedff.hand.pose import read_pose
    from sparsedff.sim.grasp import render_trial
    from sparsedff.sim.handsim import build_grasp_sim
    from sparsedff.sim.tabletop import SceneRequest
    from sparsedff.sim.touch import render_touch

    chosen: dict[tuple[str, str], Mapping[str, Any]] = {}
    for r in sorted(records, key=lambda r: (r["task"], r["method"], r["success"], r["trial"])):
        chosen.setdefault((r["task"], r["method"]), r)
    cache = SceneCache(layout.cache)
    out = {}
    for (task, method), r in chosen.items():
        request = SceneRequest.model_validate(r["target"])
        entry = cache.scene(request, masks=not has_clutter(request))
        gt = entry.ground_truth()
        pose, _ = read_pose(layout.trial_dir(task, r["trial"]) / f"{method}.pose.json")
        part = (r.get("touch") or {}).get("part")
        if part is None:
            outcome, image = render_trial(build_grasp_sim(gt), pose, size=size)
            verdict = f"{'success' if outcome.success else outcome.reason}, lift {100 * outcome.lift_m:.1f} cm"
        else:
            touch, image = render_touch(build_grasp_sim(gt), pose, part, size=size)
            verdict = "success" if touch.success else f"{touch.reason} {', '.join(touch.elsewhere)}".rstrip()
        out[f"{task} · {method} · trial {r['trial']}: {verdict}"] = image
    return out
