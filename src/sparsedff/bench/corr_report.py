"""The correspondence benchmark's report: seeds combined (:func:`aggregate`) and Markdown
tables (:func:`format_markdown`) of the rows that :func:`sparsedff.bench.corr.run_corr_bench`
returns."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np


def aggregate(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Combine the seeds of each (split, task, method, noise, queries): every metric's mean
    over seeds, plus ``<metric>_spread`` = max − min over seeds and ``seeds``."""
    groups: dict[tuple, list[Mapping[str, Any]]] = defaultdict(list)
    for r in rows:
        groups[(r.get("split"), r["task"], r["method"], r["noise_m"], r["queries"])].append(r)
    metrics = ("median_cm", "within_1cm", "within_2cm", "within_5cm", "part_acc", "axis_angle_deg", "off_axis_cm", "view_consistency", "fit_s")
    out = []
    for (split, task, method, noise, qs), rs in groups.items():
        ok = [r for r in rs if "error" not in r]
        agg: dict[str, Any] = {"split": split, "task": task, "kind": rs[0]["kind"], "method": method,
                               "backbone": rs[0]["backbone"], "variant": rs[0]["variant"], "noise_m": noise,
                               "queries": qs, "seeds": [r["seed"] for r in ok]}
        if not ok:
            agg["error"] = rs[0].get("error")
        for m in metrics:
            vals = [r[m] for r in ok if r.get(m) is not None]
            if vals:
                agg[m] = float(np.mean(vals))
                agg[f"{m}_spread"] = float(np.max(vals) - np.min(vals))
        out.append(agg)
    return out


def _fmt(a: Mapping[str, Any], key: str, scale: float = 1.0, digits: int = 2, spread: bool = True) -> str:
    if a.get(key) is None:
        return "—" if "error" not in a else "fail"
    s = f"{scale * a[key]:.{digits}f}"
    if spread and len(a.get("seeds", [])) > 1:
        s += f" ±{scale * a[f'{key}_spread'] / 2:.{digits}f}"
    return s


def format_markdown(results: Sequence[Mapping[str, Any]], title: str | None = None, details: bool = True, heading: str = "##") -> str:
    """Markdown tables of benchmark rows (as :func:`run_corr_bench` returns them).

    For each split, query set and noise level: a summary table (rows = methods, columns =
    tasks; cells are the median error in cm for rigid/articulated tasks and the part-transfer
    accuracy in % for cross-instance tasks), then a table of every metric. With several training
    seeds a cell is the mean over seeds ± half the seed-to-seed range (max − min).
    ``details=False`` leaves out the tables of every metric; ``heading`` is the Markdown level
    of the per-table headings.
    """
    agg = aggregate(results)
    lines: list[str] = [f"# {title}", ""] if title else []
    keyset = sorted({(a["split"] or "", a["queries"], a["noise_m"]) for a in agg}, key=lambda k: (k[0] != "test", k[0], k[1] != "object", k[1], k[2]))
    for split, qs, noise in keyset:
        sub = [a for a in agg if (a["split"] or "") == split and a["queries"] == qs and a["noise_m"] == noise]
        tasks = list(dict.fromkeys(a["task"] for a in sub))
        methods = list(dict.fromkeys(a["method"] for a in sub))
        by = {(a["task"], a["method"]): a for a in sub}
        kinds = {a["task"]: a["kind"] for a in sub}
        lines += [f"{heading} {split or 'all'} split · {qs} queries · depth noise {noise * 1000:g} mm at 1 m", ""]
        lines.append("Median error (cm) for re-posing tasks; part-transfer accuracy (%) for cross-instance tasks.")
        lines.append("")
        header = ["method"] + [f"{t} ({'part %' if kinds[t] == 'cross-instance' else 'cm'})" for t in tasks]
        lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for m in methods:
            cells = [m]
            for t in tasks:
                a = by.get((t, m))
                if a is None:
                    cells.append("")
                elif kinds[t] == "cross-instance":
                    cells.append(_fmt(a, "part_acc", 100.0, 0))
                else:
                    cells.append(_fmt(a, "median_cm"))
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
        if not details:
            continue
        lines += ["<details><summary>all metrics</summary>", ""]
        head = ["task", "method", "median cm", "≤1 cm %", "≤2 cm %", "≤5 cm %", "part %", "axis angle °", "off-axis cm", "view cons. %", "fit s"]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for t in tasks:
            for m in methods:
                a = by.get((t, m))
                if a is None:
                    continue
                lines.append("| " + " | ".join([
                    t, m, _fmt(a, "median_cm"), _fmt(a, "within_1cm", 100, 0), _fmt(a, "within_2cm", 100, 0),
                    _fmt(a, "within_5cm", 100, 0), _fmt(a, "part_acc", 100, 0), _fmt(a, "axis_angle_deg", 1, 0),
                    _fmt(a, "off_axis_cm"), _fmt(a, "view_consistency", 100, 0), _fmt(a, "fit_s", 1, 1, spread=False)]) + " |")
        lines += ["", "</details>", ""]
    return "\n".join(lines)
