"""Picture benchmark trials for the docs: one row per trial (the end of the squeeze and the end
of the hold, or for a touch the end of the approach and of the dwell, from two sides),
captioned with task, method and outcome.

Usage: .venv/bin/python scripts/trial_gallery.py RUN_DIR OUT.png [--method sparsedff] [--failed] [--tasks a,b] [--per-task 1]

RUN_DIR is a ``sparsedff bench run --out`` directory. ``--failed`` keeps failed trials only.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from sparsedff.bench.run_config import Layout
from sparsedff.hand.pose import read_pose
from sparsedff.sim.grasp import render_trial
from sparsedff.sim.handsim import build_grasp_sim
from sparsedff.sim.touch import render_touch


def trials(run: Path, method: str, failed: bool, tasks: set[str] | None, per_task: int) -> list[dict]:
    """Trial records of ``method`` (failed ones only with ``failed``), at most ``per_task`` per task."""
    layout = Layout(run / "work")
    chosen: dict[str, list[dict]] = {}
    for path in sorted((layout.root / "trials").glob(f"*/*/{method}.json")):
        record = json.loads(path.read_text())
        if (tasks and record["task"] not in tasks) or (failed and record["success"]):
            continue
        bucket = chosen.setdefault(record["task"], [])
        if len(bucket) < per_task:
            record["folder"] = str(path.parent)
            bucket.append(record)
    return [r for rs in chosen.values() for r in rs]


def picture(record: dict, run: Path) -> np.ndarray:
    """The trial re-run with pictures (the simulation is deterministic, so it is the same trial)."""
    folder = Path(record["folder"])
    scenes = run / "work" / "cache" / "scenes"
    gt = next(json.loads(p.read_text()) for p in scenes.glob("*/eval/gt.json")
              if json.loads((p.parent.parent / "request.json").read_text()) == record["target"])
    pose, _ = read_pose(folder / f"{record['method']}.pose.json")
    part = (record.get("touch") or {}).get("part")
    if part is None:
        outcome, image = render_trial(build_grasp_sim(gt), pose, size=(240, 180))
        verdict = f"{'success' if outcome.success else outcome.reason}, lift {100 * outcome.lift_m:.1f} cm"
    else:
        touch, image = render_touch(build_grasp_sim(gt), pose, part, size=(240, 180))
        verdict = "success" if touch.success else f"{touch.reason} {', '.join(touch.elsewhere)}".rstrip()
    caption = f"{record['task']} #{record['trial']} · {record['method']}: {verdict}"
    canvas = Image.new("RGB", (image.shape[1], image.shape[0] + 18), "white")
    canvas.paste(Image.fromarray(image), (0, 18))
    ImageDraw.Draw(canvas).text((4, 3), caption, fill="black")
    return np.asarray(canvas)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--method", default="sparsedff")
    parser.add_argument("--failed", action="store_true")
    parser.add_argument("--tasks", default=None)
    parser.add_argument("--per-task", type=int, default=1)
    args = parser.parse_args()
    tasks = set(args.tasks.split(",")) if args.tasks else None
    rows = [picture(r, args.run) for r in trials(args.run, args.method, args.failed, tasks, args.per_task)]
    if not rows:
        raise SystemExit("no trials match")
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0)), constant_values=255) for r in rows]
    Image.fromarray(np.concatenate(rows, axis=0)).save(args.out, optimize=True)
    print(f"wrote {args.out} ({len(rows)} trials)")


if __name__ == "__main__":
    main()
