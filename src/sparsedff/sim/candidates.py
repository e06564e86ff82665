"""The candidate loop both demo searches share (:mod:`sparsedff.sim.demo_search`,
:mod:`sparsedff.sim.touch_demo`), in this process or in worker processes.

A search tries candidates 0, 1, 2, … : candidate ``i`` draws, from its own random stream
``default_rng((seed, i))``, an aim point of the judge's ``aims``, a palm pose at it (the
judge's ``palm``: :func:`~sparsedff.sim.demo_search.sample_palm`) and a hand shape within the
judge's ``ranges``, and the judge tests it (closing, lift or touch test, robustness) with that stream.
The candidates are therefore independent, and the search is the first ``keep`` that pass, in
candidate order, within ``max_candidates``: the same for any number of ``workers`` (tested).
With ``workers > 1`` the candidates are judged in spawned processes, each with its own judge
(its own simulation, built once by the search's picklable ``make_judge``), a few chunks ahead
of the one the search is reading; the counts are those of the candidates read, in order.
"""

from __future__ import annotations

import multiprocessing
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from contextlib import closing
from typing import Any, Protocol, TypeVar

import numpy as np
import numpy.typing as npt

from sparsedff.hand.model import HandModel
from sparsedff.sim.demo_config import DemoConfig, TouchDemoConfig

FloatArray = npt.NDArray[np.float64]
T = TypeVar("T")
T_co = TypeVar("T_co", covariant=True)

#: Candidates per job sent to a worker (cheap ones take a millisecond, a robust one seconds).
CHUNK = 4
#: Chunks queued per worker beyond the one being read: enough that the others keep working
#: while one judges a slow candidate (the search reads in order). Queued chunks that no worker
#: has started are cancelled when the search ends, so a long queue costs nothing.
AHEAD = 64


class Judge(Protocol[T_co]):
    """One search's candidate test, built in every process that judges its candidates."""

    hand: HandModel
    config: DemoConfig | TouchDemoConfig
    aims: tuple[FloatArray, FloatArray]
    """(N, 3) aim points and (N, 3) outward normals, world frame."""
    ranges: FloatArray
    """(F, 2) the range of each free joint the hand shape is drawn in."""

    def palm(self, point: FloatArray, normal: FloatArray, rng: np.random.Generator) -> tuple[FloatArray, FloatArray] | None:
        """A palm pose ``(position, R_world_root)`` aimed at ``point`` (surface ``normal``), or
        ``None`` where the draw is refused."""
        ...

    def judge(self, palm: tuple[FloatArray, FloatArray], q: FloatArray, rng: np.random.Generator,
              counts: dict[str, int]) -> T_co | None:
        """The candidate's result if it passes, else ``None``; ``counts`` updated in place."""
        ...


def judge_candidate(judge: Judge[T], seed: int, index: int, names: tuple[str, ...]) -> tuple[T | None, dict[str, int]]:
    """Candidate ``index`` of the search of ``seed``: its result (or ``None``) and its counts
    (``candidates`` 1, and the judge's stages it reached)."""
    from sparsedff.sim.handsim import couple_joints

    rng = np.random.default_rng((seed, index))
    counts = dict.fromkeys(names, 0)
    counts["candidates"] = 1
    points, normals = judge.aims
    i = int(rng.integers(len(points)))
    sampled = judge.palm(points[i], normals[i], rng)
    q = couple_joints(judge.hand, rng.uniform(judge.ranges[:, 0], judge.ranges[:, 1]))
    if sampled is None:
        return None, counts
    return judge.judge(sampled, q, rng, counts), counts


_worker_judge: Any = None


def _init_worker(make_judge: Callable[[], Judge[Any]]) -> None:
    import torch

    global _worker_judge
    torch.set_num_threads(1)
    _worker_judge = make_judge()


def _judge_chunk(seed: int, start: int, stop: int, names: tuple[str, ...]) -> list[tuple[Any, dict[str, int]]]:
    return [judge_candidate(_worker_judge, seed, i, names) for i in range(start, stop)]


def _in_workers(make_judge: Callable[[], Judge[T]], workers: int, seed: int, total: int,
                names: tuple[str, ...]) -> Iterator[tuple[T | None, dict[str, int]]]:
    """Candidates ``0 … total − 1`` judged by ``workers`` spawned processes, yielded in order;
    closing the generator stops the pool (queued chunks are cancelled)."""
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_init_worker, initargs=(make_judge,))
    starts = iter(range(0, total, CHUNK))
    pending: deque[Future[list[tuple[T | None, dict[str, int]]]]] = deque()

    def fill() -> None:
        while len(pending) < AHEAD * workers and (start := next(starts, None)) is not None:
            pending.append(pool.submit(_judge_chunk, seed, start, min(start + CHUNK, total), names))

    try:
        fill()
        while pending:
            chunk = pending.popleft().result()
            fill()
            yield from chunk
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def search_candidates(
    judge: Judge[T],
    make_judge: Callable[[], Judge[T]],
    seed: int,
    counts: dict[str, int],
    progress: Callable[[dict[str, int]], None] | None = None,
    workers: int = 1,
) -> list[T]:
    """The first ``judge.config.keep`` candidates that pass, in candidate order, among the
    first ``judge.config.max_candidates``; ``counts`` (its keys are the stages counted) sums
    those of the candidates tried, and ``progress(counts)`` is called after each.

    Args:
        judge: this process's judge (used when ``workers`` is 1).
        make_judge: builds an equal judge (picklable: a worker calls it once).
        seed: the search's seed.
        counts: the counts to add to, in place.
        progress: called with a copy of the counts after every candidate.
        workers: processes that judge candidates (1: this one).
    """
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    config = judge.config
    names = tuple(counts)
    results = ((judge_candidate(judge, seed, i, names) for i in range(config.max_candidates)) if workers == 1
               else _in_workers(make_judge, workers, seed, config.max_candidates, names))
    found: list[T] = []
    with closing(results):
        for result, seen in results:
            for key, value in seen.items():
                counts[key] += value
            if progress is not None:
                progress(dict(counts))
            if result is not None:
                found.append(result)
                if len(found) >= config.keep:
                    break
    return found
