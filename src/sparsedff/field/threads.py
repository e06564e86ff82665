"""Thread counts: scoped control of PyTorch's intra-op pool and of pykdtree's OpenMP
runtime, and the per-step choice between them that keeps a loop fast on an idle machine and
on a busy one (:class:`AdaptiveThreads`).

Small tensor operations (a shallow MLP on a few hundred rows) pay for every synchronisation of
the intra-op thread pool, and when another process occupies a core the pool's barrier waits
dominate. Measured on the 2-core development machine with
:func:`sparsedff.field.refine.time_train_steps` (one training step of φ and g, 256 pairs,
hidden 256, head 64, ms per step):

=====================================  ==========  ==========
configuration                          1 thread    2 threads
=====================================  ==========  ==========
C = 220, idle machine                  7.7–8.1     5.3–5.7
C = 768, idle machine                  16.3–17.6   10.1–11.3
C = 768 → 3072 → 768 (paper), idle     108–117     60–66
C = 220, another process on one core   8.9         69
C = 768, another process on one core   25          171
=====================================  ==========  ==========

Two threads win by about 1.5× on an idle machine and lose by 7–8× as soon as anything else
runs (parallel benchmark workers, tests); :class:`sparsedff.field.refine.RefineConfig` therefore
defaults to one thread. The optimiser's loop gains from two threads when the machine is idle, so
it chooses per step by timing (:class:`AdaptiveThreads`).
"""

from __future__ import annotations

import ctypes
import functools
import re
import time
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import torch
from pykdtree import kdtree as _pykdtree
from threadpoolctl import ThreadpoolController


@contextmanager
def torch_threads(n: int | None) -> Iterator[int]:
    """Run the block with ``torch.set_num_threads(n)`` and restore the previous count after.

    Args:
        n: intra-op threads for the block (≥ 1), or ``None`` to leave the setting unchanged.

    Yields:
        The thread count in effect inside the block.
    """
    previous = torch.get_num_threads()
    if n is None:
        yield previous
        return
    if n < 1:
        raise ValueError(f"thread count must be at least 1, got {n}")
    torch.set_num_threads(n)
    try:
        yield n
    finally:
        torch.set_num_threads(previous)


@functools.cache
def _pykdtree_openmp() -> ctypes.CDLL | None:
    """The OpenMP runtime that pykdtree's extension is linked against, or ``None`` when it is
    not found among the process's loaded libraries (Linux ``/proc/self/maps``; a build without
    OpenMP, another platform)."""
    try:
        with open("/proc/self/maps", encoding="utf-8") as maps:
            loaded = set(re.findall(r"(/\S*lib[gi]omp\S*\.so\S*)", maps.read()))
    except OSError:
        return None
    ext = getattr(_pykdtree, "__file__", None) or ""
    root = ext.rsplit("/pykdtree/", 1)[0]
    ours = sorted(path for path in loaded if path.startswith(root + "/pykdtree"))
    if not ours:
        return None
    lib = ctypes.CDLL(ours[0])
    lib.omp_get_max_threads.restype = ctypes.c_int
    lib.omp_set_num_threads.argtypes = [ctypes.c_int]
    return lib


@contextmanager
def kdtree_threads(n: int | None) -> Iterator[int | None]:
    """Run the block with pykdtree's queries on ``n`` OpenMP threads (calling thread only),
    and restore the previous count after.

    Args:
        n: threads (≥ 1), or ``None`` to leave the setting unchanged.

    Yields:
        The thread count in effect inside the block, ``None`` when pykdtree's OpenMP runtime
        was not found (then nothing is changed).
    """
    if n is not None and n < 1:
        raise ValueError(f"thread count must be at least 1, got {n}")
    lib = _pykdtree_openmp()
    if lib is None:
        yield None
        return
    previous = int(lib.omp_get_max_threads())
    if n is None:
        yield previous
        return
    lib.omp_set_num_threads(n)
    try:
        yield n
    finally:
        lib.omp_set_num_threads(previous)



@contextmanager
def blas_threads(n: int) -> Iterator[int]:
    """Run the block with NumPy's BLAS (OpenBLAS, its own thread pool) on ``n`` threads
    (threadpoolctl), and restore the previous count after.

    For NumPy matrix products of a few hundred rows: OpenBLAS's threads wait for each other
    spinning, so with another process on the second core a 0.04 s feature-voting prune took
    0.7–1.1 s on two threads.
    """
    if n < 1:
        raise ValueError(f"thread count must be at least 1, got {n}")
    with _blas_controller().limit(limits=n, user_api="blas"):
        yield n


@functools.cache
def _blas_controller() -> ThreadpoolController:
    """threadpoolctl's view of the process's native thread pools (made once: 7 µs a limit after,
    0.2 ms without)."""
    return ThreadpoolController()


@dataclass
class AdaptiveThreads:
    """How many threads each step of a loop of similar steps runs on: ``most`` or one,
    whichever was faster when last measured.

    Two threads win by 1.3–1.6× on an idle 2-core machine and lose by 5–8× while another
    process keeps a core busy (the second thread's timeslice is waited for at every barrier);
    a process cannot know in advance which it gets, and the load changes while it runs. So the
    loop measures. It starts on one thread and times ``probe_steps`` steps on the count in use,
    then as many on the other, and keeps the one with the shorter mean step (``most`` only when
    its mean is at most ``margin`` of one thread's: a tie goes to the better neighbour); the
    choice runs for ``first_interval`` steps, doubled after every probe that confirms it (at
    most ``max_interval``), before the next probe. A step on ``most`` threads that takes more
    than ``abort_factor`` times one thread's last mean switches to one thread at once (in a
    probe too: beside a busy process a single two-thread step can take 100× an idle one).
    :meth:`changed` says that the steps' cost has changed (successive halving): on ``most``
    threads the next steps measure again (one thread may win on the smaller steps); on one,
    the run goes on to its next probe.

    The choice changes nothing but speed where a step's result does not depend on the thread
    count (the optimiser's: tested bit for bit).

    Usage::

        chooser = AdaptiveThreads(most=2)
        for it in range(n):
            with chooser.step():
                ...  # one iteration
    """

    most: int
    """The most threads a step runs on (≥ 1; 1 = always one)."""
    adapt: bool = True
    """False: every step on ``most`` threads (a fixed count)."""
    probe_steps: int = 3
    """Steps timed on each count before a choice."""
    first_interval: int = 16
    """Steps a new choice runs before the next probe (doubled after each confirmation)."""
    max_interval: int = 128
    """The longest run between probes."""
    margin: float = 0.9
    """``most`` threads are chosen when their mean step takes at most this fraction of one's."""
    abort_factor: float = 2.0
    """A step on ``most`` threads this many times slower than one thread's mean switches to one."""
    warmup: int = 1
    """First steps, untimed (first-call costs)."""
    clock: Callable[[], float] = time.perf_counter
    """The timer (seconds)."""
    steps: Counter[int] = field(default_factory=Counter)
    """Steps run on each count so far."""
    current: int = 1
    """The count in use (one until measured otherwise)."""
    _interval: int = 0
    _countdown: int = 0
    _skip: int = 0
    _times: dict[int, list[float]] = field(default_factory=dict)
    _one_s: float | None = None

    def __post_init__(self) -> None:
        if self.most < 1 or self.probe_steps < 1 or self.first_interval < 1:
            raise ValueError("most, probe_steps and first_interval must be at least 1")
        self.current = self.most if not self.adapt else 1
        self._interval = self.first_interval
        self._skip = self.warmup
        self._forget()

    @property
    def _fixed(self) -> bool:
        return not self.adapt or self.most == 1

    def _forget(self) -> None:
        """Drop the step times measured so far (both counts)."""
        self._times = {self.most: [], 1: []}

    def changed(self) -> None:
        """The steps' cost has changed: on ``most`` threads, measure both counts again from the
        next step; on one, go on to the next probe (smaller steps gain less from threads)."""
        self._forget()
        if self.current == self.most:
            self._countdown = 0

    @contextmanager
    def step(self) -> Iterator[int]:
        """Run one step on the chosen count (torch and pykdtree); yields the count."""
        n = self._choose()
        start = self.clock()
        with torch_threads(n), kdtree_threads(n):
            yield n
        self._record(n, self.clock() - start)

    def _choose(self) -> int:
        if self._fixed or self._skip > 0 or self._countdown > 0:
            return self.current
        if len(self._times[self.current]) < self.probe_steps:
            return self.current
        return 1 if self.current == self.most else self.most

    def _record(self, n: int, seconds: float) -> None:
        self.steps[n] += 1
        if self._fixed:
            return
        if self._skip > 0:
            self._skip -= 1
            return
        if n == self.most and self._one_s is not None and seconds > self.abort_factor * self._one_s:
            self._choose_count(1)
            return
        if self._countdown > 0:
            self._countdown -= 1
            if self._countdown < self.probe_steps:  # the run's last steps: the next probe's figure
                self._times[n].append(seconds)
            return
        self._times[n].append(seconds)
        mean = {k: sum(v[-self.probe_steps :]) / self.probe_steps for k, v in self._times.items()
                if len(v) >= self.probe_steps}
        if 1 in mean:
            self._one_s = mean[1]
        if len(mean) == 2:
            self._choose_count(self.most if mean[self.most] <= self.margin * mean[1] else 1)

    def _choose_count(self, winner: int) -> None:
        """Run ``winner`` until the next probe."""
        confirmed = winner == self.current
        self._interval = min(2 * self._interval, self.max_interval) if confirmed else self.first_interval
        self.current = winner
        self._forget()
        self._countdown = self._interval
