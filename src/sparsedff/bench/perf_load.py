"""``sparsedff bench perf --under-load``: fit and transfer timed on an idle machine, beside a
second copy of the same work, and beside a 2-thread CPU-bound process (issue 18).

Each measurement is one :func:`~sparsedff.pipeline.fit` and one
:func:`~sparsedff.grasp_transfer.transfer` of the perf bench's scene pair
(:data:`~sparsedff.bench.perf.PERF_TASK`, default settings) in this process, timed phase by
phase (after an untimed short fit and transfer that pay the first-call costs), while the load
runs in a subprocess:

* ``idle``: nothing else (measured first and again last, to show the machine's drift);
* ``copy``: a second Python process repeating the same fit and transfer without pause (what a
  user does who runs two transfers, or a transfer beside a benchmark);
* ``cpu``: a process multiplying 512 × 512 matrices on 2 torch threads without pause.

A load process prints ``ready`` once it works (after its imports and its first inputs) and is
terminated (then killed) when the measurement ends, also on an error or Ctrl-C. The ratios
divide each loaded figure by the mean of the two idle ones; the issue's target is at most 2×
(the fair share of 2 cores) for ``fit_s`` and ``transfer_s``. Nothing here is a timed test.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from sparsedff.bench.perf import PerfInputs, add_section, perf_inputs, timed_fit_transfer
from sparsedff.hand.description import DEFAULT_HAND

#: The loads, in the order they are measured (``idle`` again at the end).
LOADS = ("idle", "copy", "cpu")

#: The figures of one measurement that the ratios compare.
FIGURES = ("fit_s", "transfer_s", "transfer_s_excluding_backbone", "optimize_s")

#: φ and optimiser iterations of the untimed first fit and transfer (loads the backbone, warms
#: the caches).
WARMUP_ITERATIONS = 10

#: Seconds a load process may take to say ``ready``.
READY_TIMEOUT_S = 300.0


def _settings(fit_iterations: int | None, iterations: int | None) -> tuple[Any, Any]:
    """The default fit and optimiser settings, with fewer φ and optimiser iterations when given."""
    from sparsedff.hand.optimize import OptimizeConfig
    from sparsedff.model import FitConfig

    opt = OptimizeConfig()
    return FitConfig().with_iterations(fit_iterations), opt if iterations is None else opt.model_copy(
        update={"iterations": iterations})


def measure_once(inputs: PerfInputs, config: Any, opt: Any) -> dict[str, Any]:
    """One fit and one transfer of ``inputs`` (:func:`~sparsedff.bench.perf.perf_inputs`), timed."""
    _, result, figures = timed_fit_transfer(inputs, config, opt)
    timing = {k: float(v) for k, v in (result.pose.timing_s or {}).items()}
    return {**figures, "optimize_s": timing["optimize"], "transfer_breakdown_s": timing,
            "optimize_thread_steps": result.optimization.thread_steps_record}


def load_command(load: str, cache: Path, hand: str, fit_iterations: int | None, iterations: int | None) -> list[str]:
    """The command line of a load process (``copy`` or ``cpu``)."""
    argv = [sys.executable, "-m", "sparsedff.bench.perf_load", "--load", load, "--cache", str(cache), "--hand", hand]
    if fit_iterations is not None:
        argv += ["--fit-iterations", str(fit_iterations)]
    if iterations is not None:
        argv += ["--iterations", str(iterations)]
    return argv


@contextmanager
def background(argv: list[str] | None, timeout_s: float = READY_TIMEOUT_S) -> Iterator[subprocess.Popen[str] | None]:
    """Run ``argv`` (None: nothing) for the block, once it has printed ``ready``; terminate it
    after (kill it 5 s later), whatever happens in the block.

    Raises:
        RuntimeError: the process exited, or said nothing, before ``ready``.
    """
    if argv is None:
        yield None
        return
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        _wait_ready(proc, timeout_s)
        yield proc
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()


def _wait_ready(proc: subprocess.Popen[str], timeout_s: float) -> None:
    import selectors

    assert proc.stdout is not None
    deadline = time.monotonic() + timeout_s
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stdout, selectors.EVENT_READ)
        while time.monotonic() < deadline:
            if sel.select(timeout=max(0.0, deadline - time.monotonic())):
                line = proc.stdout.readline()
                if line.strip() == "ready":
                    return
                if not line:
                    raise RuntimeError(f"the load process {proc.args!r} exited ({proc.wait()}) before it was ready")
    raise RuntimeError(f"the load process {proc.args!r} was not ready after {timeout_s:.0f} s")


def main_under_load(
    cache: Path | None = None,
    hand: str = DEFAULT_HAND,
    fit_iterations: int | None = None,
    iterations: int | None = None,
    say: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """The ``under_load`` section of PERF.json: per load (``idle``, ``copy``, ``cpu``,
    ``idle_again``) one :func:`measure_once`, and ``ratios``: each loaded figure of
    :data:`FIGURES` over the mean of the idle ones."""
    import torch

    say = say or (lambda message: None)
    with tempfile.TemporaryDirectory() as tmp:
        scenes = Path(cache) if cache is not None else Path(tmp)
        inputs = perf_inputs(scenes, hand)
        measure_once(inputs, *_settings(WARMUP_ITERATIONS, WARMUP_ITERATIONS))  # first-call costs, untimed
        config, opt = _settings(fit_iterations, iterations)
        measured: dict[str, Any] = {}
        for name in (*LOADS, "idle_again"):
            load = name.removesuffix("_again")
            argv = None if load == "idle" else load_command(load, scenes, hand, fit_iterations, iterations)
            with background(argv):
                measured[name] = measure_once(inputs, config, opt)
            say(f"{name}: fit {measured[name]['fit_s']:.1f} s, transfer {measured[name]['transfer_s']:.1f} s "
                f"(optimise {measured[name]['optimize_s']:.1f} s)")
    idle = {k: (measured["idle"][k] + measured["idle_again"][k]) / 2 for k in FIGURES}
    ratios = {load: {k: measured[load][k] / idle[k] for k in FIGURES} for load in ("copy", "cpu")}
    return {"loads": measured, "idle_mean": idle, "ratios": ratios, "target_ratio": 2.0,
            "fit_iterations": fit_iterations, "iterations": iterations,
            "torch_threads": torch.get_num_threads(), "cpu_count": os.cpu_count()}


def format_under_load(figures: dict[str, Any]) -> str:
    """A plain-text table: seconds per load, and the loaded / idle ratios."""
    rows = [f"{'':<12} {'fit s':>7} {'transfer s':>10} {'w/o backbone':>12} {'optimise s':>10}"]
    for name, m in figures["loads"].items():
        rows.append(f"{name:<12} {m['fit_s']:>7.1f} {m['transfer_s']:>10.1f} "
                    f"{m['transfer_s_excluding_backbone']:>12.1f} {m['optimize_s']:>10.1f}")
    for load, r in figures["ratios"].items():
        rows.append(f"{load + ' / idle':<12} {r['fit_s']:>6.2f}× {r['transfer_s']:>9.2f}× "
                    f"{r['transfer_s_excluding_backbone']:>11.2f}× {r['optimize_s']:>9.2f}×")
    return "\n".join(rows)


def write_under_load(out: Path, figures: dict[str, Any]) -> None:
    """Add ``figures`` as the ``under_load`` section of the PERF.json at ``out``."""
    add_section(out, "under_load", figures)


def _copy_load(cache: Path, hand: str, fit_iterations: int | None, iterations: int | None) -> None:
    """The ``copy`` load: the same fit and transfer, again and again."""
    inputs = perf_inputs(cache, hand)
    config, opt = _settings(fit_iterations, iterations)
    print("ready", flush=True)
    while True:
        measure_once(inputs, config, opt)


def _cpu_load(threads: int = 2) -> None:
    """The ``cpu`` load: 512 × 512 float32 matrix products on ``threads`` torch threads."""
    import torch

    torch.set_num_threads(threads)
    a = torch.randn(512, 512)
    print("ready", flush=True)
    while True:
        a @ a


def main(argv: list[str] | None = None) -> None:
    """A load process (started by :func:`background`)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--load", choices=("copy", "cpu"), required=True)
    parser.add_argument("--cache", type=Path, required=True)
    parser.add_argument("--hand", default=DEFAULT_HAND)
    parser.add_argument("--fit-iterations", type=int)
    parser.add_argument("--iterations", type=int)
    args = parser.parse_args(argv)
    try:
        if args.load == "cpu":
            _cpu_load()
        else:
            _copy_load(args.cache, args.hand, args.fit_iterations, args.iterations)
    except KeyboardInterrupt:
        pass


if __name__ == "__main__":
    main()
