"""The CUDA path's checks and figures in one go, for whenever a GPU machine is at hand (issue 18).

    python scripts/gpu_check.py --out runs/gpu-check          # about 5 minutes on one GPU

1. ``pytest -m cuda tests/test_cuda.py``: the GPU kNN against the kd-tree, a field's features
   and gradients, φ's training, and fit + transfer + correspondence against the CPU (poses
   within 1 mm / 1°, correspondence medians within 0.1 cm);
2. ``sparsedff bench perf --device cuda`` twice: with the default ``combined`` features, and
   with a DINOv2-B/14 (``--backbone``: a randomly initialised ``Dinov2Model`` of the ViT-B/14
   shape written here, as no weights may be downloaded; the same arithmetic as the released
   weights, so the same time) — ``fit_s`` and ``transfer_s`` against issue 18's ≤ 10 s and ≤ 2 s;
3. the agreement on the rigid tasks: ``bench run --suite paper-rigid`` on three same-object
   tasks, two trials each, with ``--device cpu`` and ``--device cuda``, compared trial by trial
   (``scripts/compare_runs.py``: same picks, wrist differences, the same successes).

Everything is written under ``--out``; ``summary.json`` has the figures and the GPU's name. The
exit code is 1 when a check fails (the tests, or another success count on the rigid tasks).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

RIGID_TASKS = "box1_to_box1,drill_to_drill,bowl1_to_bowl1"


def _run(args: list[str], log: Path) -> tuple[int, float]:
    """Run ``args`` with its output in ``log``; (exit code, seconds)."""
    t = time.perf_counter()
    with log.open("w") as fh:
        code = subprocess.run(args, stdout=fh, stderr=subprocess.STDOUT, check=False).returncode
    seconds = time.perf_counter() - t
    print(f"{'ok ' if code == 0 else 'FAIL'} {seconds:6.1f} s  {' '.join(args[2:] if args[1] == '-m' else args[1:])}", flush=True)
    return code, seconds


def _dinov2_b14(path: Path) -> Path:
    """A randomly initialised DINOv2 ViT-B/14 (transformers' defaults: 768 wide, 12 layers)."""
    import torch
    import transformers

    torch.manual_seed(0)
    transformers.Dinov2Model(transformers.Dinov2Config(patch_size=14)).save_pretrained(path)
    return path


def _successes(run: Path) -> dict[str, int]:
    rows = json.loads((run / "results.json").read_text())["rows"]
    return {r["task"]: int(r["successes"]) for r in rows}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs/gpu-check"))
    parser.add_argument("--workers", type=int, default=max(1, min(4, (os.cpu_count() or 2) // 2)))
    args = parser.parse_args()
    import torch

    if not torch.cuda.is_available():
        print("gpu_check: torch sees no CUDA device", file=sys.stderr)
        return 2
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    py, cli = sys.executable, [sys.executable, "-m", "sparsedff.cli"]
    summary: dict[str, object] = {"gpu": torch.cuda.get_device_name(0), "torch": torch.__version__, "cuda": torch.version.cuda}
    print(f"gpu_check on {summary['gpu']} (torch {summary['torch']}, CUDA {summary['cuda']})", flush=True)
    failed = []

    code, summary["tests_s"] = _run([py, "-m", "pytest", "-q", "-m", "cuda", "tests/test_cuda.py"], out / "tests.log")
    failed += ["tests"] * (code != 0)

    backbone = _dinov2_b14(out / "dinov2-b14-random")
    for name, extra in (("combined", []), ("dinov2-b14", ["--backbone", str(backbone)])):
        path = out / f"perf-{name}.json"
        code, _ = _run([*cli, "bench", "perf", "--device", "cuda", "--cache", str(out / "perf-cache"), "--out", str(path),
                        "--quiet", *extra], out / f"perf-{name}.log")
        if code != 0:
            failed.append(f"perf {name}")
            continue
        f = json.loads(path.read_text())
        summary[f"perf_{name}"] = {k: f[k] for k in ("fit_s", "transfer_s", "transfer_s_excluding_backbone", "optimize_s_300it",
                                                     "fit_breakdown_s", "transfer_breakdown_s", "device")}

    runs = {}
    for device in ("cpu", "cuda"):
        run = runs[device] = out / f"rigid-{device}"
        code, summary[f"rigid_{device}_s"] = _run(
            [*cli, "bench", "run", "--suite", "paper-rigid", "--tasks", RIGID_TASKS, "--methods", "sparsedff", "--trials", "2",
             "--workers", str(args.workers), "--device", device, "--quiet", "--out", str(run)], out / f"rigid-{device}.log")
        failed += [f"rigid {device}"] * (code != 0)
    if not any(f.startswith("rigid") for f in failed):
        code, _ = _run([py, "scripts/compare_runs.py", str(runs["cpu"]), str(runs["cuda"])], out / "rigid-compare.md")
        summary["rigid_successes"] = {d: _successes(r) for d, r in runs.items()}
        if summary["rigid_successes"]["cpu"] != summary["rigid_successes"]["cuda"]:
            failed.append("rigid successes differ")
        print((out / "rigid-compare.md").read_text(), flush=True)

    summary["failed"] = failed
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    print(json.dumps(summary, indent=1))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
