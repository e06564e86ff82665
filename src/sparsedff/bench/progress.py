"""The progress a benchmark's driver shows on a TTY (:mod:`sparsedff.bench.grasp`)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any


class RunProgress:
    """The driver's progress (on a TTY): a rich bar each for the tasks prepared and the trials
    done, the successes so far and the executor's CPUs; a line per failed trial and per lost
    worker."""

    def __init__(self, show: bool, tasks: int, trials: int, done: int, cpus: int, executor: str, console: Any = None) -> None:
        """``tasks`` to prepare, ``trials`` in all of which ``done`` are finished already, on
        ``cpus`` CPUs of ``executor``; drawn on ``console`` (default: a rich console on stderr)."""
        self.show, self.successes = show, 0
        if not show:
            return
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        self.bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[note]}"),
                            TimeElapsedColumn(), console=console or Console(stderr=True), transient=False)
        self.bar.start()
        self.prep = self.bar.add_task("bench run · prepared", total=tasks, note=f"{executor}, {cpus} CPUs")
        self.trials = self.bar.add_task("bench run · trials", total=trials, completed=done, note="")

    def prepared(self, records: Sequence[dict[str, Any]]) -> None:
        if not self.show:
            return
        for r in records:
            if r.get("error"):
                self.line(f"{r['task']}: cannot be prepared: {r['error']}")
        self.bar.advance(self.prep, len(records))

    def trial(self, records: Sequence[dict[str, Any]]) -> None:
        self.successes += sum(bool(r["success"]) for r in records)
        if not self.show:
            return
        for r in records:
            if not r["success"]:
                self.line(f"{r['task']} · trial {r['trial']} · {r['method']}: {r['reason']}")
        self.bar.update(self.trials, advance=1 if records else 0, note=f"{self.successes} successes")

    def line(self, message: str) -> None:
        if self.show:
            self.bar.console.print(message, markup=False, highlight=False)

    def close(self) -> None:
        if self.show:
            self.bar.stop()
