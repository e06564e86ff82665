"""Signals: the command line unwinds on SIGINT and SIGTERM, a process pool dies at once.

Python's default action for SIGTERM ends the process without running ``finally`` blocks, so a
temporary output (``atomic_directory``'s ``.partial`` sibling) would stay behind; and typer
turns Ctrl-C's ``KeyboardInterrupt`` into a silent exit code. The CLI makes both signals raise
:class:`Interrupted`, which unwinds the command (every ``finally`` and clean-up runs) up to its
one-line message. The benchmark's process pool restores SIGTERM's default action while it waits
for its workers (they watch this process and exit with it).
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from types import FrameType

Handler = Callable[[int, FrameType | None], object] | int


class Interrupted(BaseException):
    """A signal, raised in the main thread. Not an :class:`Exception` (so no ``except
    Exception`` swallows it) and not a ``KeyboardInterrupt`` (which typer would swallow).

    Args:
        signum: the signal's number.
    """

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum

    @property
    def exit_code(self) -> int:
        """128 + the signal number, the shell's convention (130 for SIGINT, 143 for SIGTERM)."""
        return 128 + self.signum

    @property
    def message(self) -> str:
        return "interrupted" if self.signum == signal.SIGINT else "terminated"


def raise_interrupted(signum: int, frame: FrameType | None) -> None:
    """A signal handler that raises :class:`Interrupted`."""
    raise Interrupted(signum)


@contextmanager
def signal_actions(actions: Mapping[int, Handler]) -> Iterator[None]:
    """Inside the block each signal runs its action (a handler, ``signal.SIG_DFL`` or
    ``signal.SIG_IGN``); the previous handlers are restored after. Outside the main thread
    (where Python cannot set handlers) the block runs unchanged."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.signal(sig, action) for sig, action in actions.items()}
    try:
        yield
    finally:
        for sig, action in previous.items():
            signal.signal(sig, action)
