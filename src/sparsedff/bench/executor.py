"""Where a benchmark's jobs run (``bench run``/``bench corr --executor local|ray``).

An executor maps a module-level function over jobs (tuples of its arguments) and hands each
result to a callback as it arrives, on the driver:

* :class:`LocalExecutor` — the processes of this machine (spawned, one torch thread each; in
  this process for one worker). Jobs share this machine's filesystem.
* :class:`RayExecutor` — the CPUs of a Ray cluster (a local instance started for the run, or
  the one at ``--ray-address``/``RAY_ADDRESS``). Jobs share nothing but what they are given:
  large shared inputs go through the object store once (:meth:`RayExecutor.put`), and a job's
  files come back in its result (:mod:`sparsedff.bench.remote`). A job whose worker dies
  (killed, out of memory, its node lost) is submitted again, at most ``retries`` times; one
  that fails every time goes to the ``failed`` callback with the error. An exception raised
  by the job itself is not retried: it is raised on the driver, as with the local executor,
  after the other jobs finished.

Both run the same functions on the same arguments; the benchmark's results do not depend on
the executor (``tests/bench/test_ray_executor.py``).
"""

from __future__ import annotations

import os
import signal
import socket
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from sparsedff.errors import InputError, os_words
from sparsedff.interrupt import Interrupted, signal_actions

EXECUTORS: tuple[str, ...] = ("local", "ray")
RAY_INSTALL = "pip install 'sparsedff[ray]'"

Done = Callable[[tuple, Any], None]
"""Called on the driver with a job and its result."""
Failed = Callable[[tuple, str], None]
"""Called on the driver with a job whose every attempt lost its worker, and the last error."""


class Executor(Protocol):
    """What :mod:`sparsedff.bench.grasp` and :mod:`sparsedff.bench.corr` need of an executor."""

    name: str
    shared_filesystem: bool
    """Whether jobs see the driver's files (local) or only what they are given (ray)."""
    stats: ExecutorStats

    def cpus(self) -> int: ...

    def put(self, value: Any) -> Any:
        """A handle to ``value`` that jobs receive as an argument (shipped once)."""
        ...

    def map(self, fn: Callable[..., Any], jobs: Sequence[tuple], done: Done, failed: Failed | None = None,
            log: Callable[[str], None] | None = None) -> None: ...

    def close(self) -> None: ...


def init_worker(parent: int | None = None) -> None:
    """Worker set-up: one torch thread, and a watchdog that exits the worker as soon as its
    parent ``parent`` is gone (a killed run), instead of finishing its job as an orphan."""
    import torch

    torch.set_num_threads(1)
    if parent is None:
        return

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="parent-watchdog", daemon=True).start()


def _call(fn: Callable[..., Any], *args: Any) -> tuple[Any, float]:
    """``fn(*args)`` and the seconds it took (where it ran)."""
    t = time.perf_counter()
    return fn(*args), time.perf_counter() - t


def _size(value: Any) -> int:
    """Bytes of a bundle (a mapping of names to bytes), or of ``value`` pickled."""
    if isinstance(value, dict) and all(isinstance(v, bytes) for v in value.values()):
        return sum(len(v) for v in value.values())
    import pickle

    try:
        return len(pickle.dumps(value))
    except Exception:  # noqa: BLE001 - a size is a statistic, never a failure
        return 0


@dataclass
class ExecutorStats:
    """What an executor did (``results.json`` ``config.executor_stats``; docs/cluster.md)."""

    jobs: int = 0
    """Jobs finished (with a result)."""
    retries: int = 0
    """Jobs submitted again after losing their worker."""
    failed: int = 0
    """Jobs that lost their worker on every attempt."""
    busy_s: float = 0.0
    """Seconds the finished jobs ran on their workers (summed)."""
    shipped_bytes: int = 0
    """Bytes put into the object store once for many jobs (:meth:`RayExecutor.put`)."""
    argument_bytes: int = 0
    """Bytes of the jobs' own arguments, pickled (every attempt)."""
    result_bytes: int = 0
    """Bytes of the results returned to the driver."""


@dataclass
class LocalExecutor:
    """``workers`` spawned processes of this machine (this process for 1)."""

    workers: int = 1
    name: str = "local"
    shared_filesystem: bool = True
    stats: ExecutorStats = field(default_factory=ExecutorStats)

    def cpus(self) -> int:
        return self.workers

    def put(self, value: Any) -> Any:
        return value

    def map(self, fn: Callable[..., Any], jobs: Sequence[tuple], done: Done, failed: Failed | None = None,
            log: Callable[[str], None] | None = None) -> None:
        """``fn(*job)`` for every job, ``done(job, result)`` as each arrives; the first error is
        raised after the others finished.

        While the pool runs, SIGTERM has its default action (the CLI otherwise unwinds on it):
        this process ends at once instead of waiting for the running jobs, the workers notice
        and exit (:func:`init_worker`), and the finished jobs' records are on disk for the
        resumed run."""
        if self.workers <= 1:
            init_worker()
            for job in jobs:
                result, seconds = _call(fn, *job)
                self._count(seconds)
                done(job, result)
            return
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        error: BaseException | None = None
        with signal_actions({signal.SIGTERM: signal.SIG_DFL}), ProcessPoolExecutor(
                max_workers=self.workers, mp_context=multiprocessing.get_context("spawn"),
                initializer=init_worker, initargs=(os.getpid(),)) as pool:
            futures = {pool.submit(_call, fn, *job): job for job in jobs}
            for future in as_completed(futures):
                try:
                    result, seconds = future.result()
                except BaseException as exc:  # noqa: BLE001 - re-raised below, after the pool drains
                    error = error or exc
                    continue
                self._count(seconds)
                done(futures[future], result)
        if error is not None:
            raise error

    def _count(self, seconds: float) -> None:
        self.stats.jobs += 1
        self.stats.busy_s += seconds

    def close(self) -> None:
        pass


def _ray_job(fn: Callable[..., Any], *args: Any) -> tuple[Any, float]:
    """A job on a Ray worker: one torch thread (the task holds one CPU), then ``fn``; returns
    its result and seconds."""
    os.environ.setdefault("MUJOCO_GL", "egl")  # a cluster's nodes are headless; set before MuJoCo renders
    import torch

    torch.set_num_threads(1)
    return _call(fn, *args)


@dataclass
class RayExecutor:
    """The CPUs of a Ray cluster; see :func:`connect_ray`."""

    retries: int = 2
    """Resubmissions of a job whose worker died, before it goes to ``failed``."""
    started: bool = False
    """Whether this run started the Ray instance (and shuts it down in :meth:`close`)."""
    name: str = "ray"
    shared_filesystem: bool = False
    stats: ExecutorStats = field(default_factory=ExecutorStats)
    _remote: Any = field(default=None, repr=False)

    def cpus(self) -> int:
        import ray

        return int(ray.cluster_resources().get("CPU", 0))

    def put(self, value: Any) -> Any:
        import ray

        self.stats.shipped_bytes += _size(value)
        return ray.put(value)

    def map(self, fn: Callable[..., Any], jobs: Sequence[tuple], done: Done, failed: Failed | None = None,
            log: Callable[[str], None] | None = None) -> None:
        """``fn(*job)`` on the cluster for every job (top-level object handles in a job are
        resolved on the worker), ``done(job, result)`` on the driver as each arrives.

        A lost worker resubmits the job (``retries`` times, a ``log`` line each); then
        ``failed(job, error)`` (or, without ``failed``, a :class:`RuntimeError`). An exception
        of ``fn`` itself is raised after the other jobs finished. SIGINT and SIGTERM are noted
        while Ray waits (a handler that raises inside its wait breaks it) and raised as
        :class:`~sparsedff.interrupt.Interrupted` between waits; on that, or on any exception
        on the driver, every outstanding job is cancelled."""
        import ray
        from ray.exceptions import RayError, RayTaskError, TaskCancelledError

        if self._remote is None:
            self._remote = ray.remote(num_cpus=1, max_retries=0)(_ray_job)
        pending: dict[Any, tuple[tuple, int]] = {}

        def submit(job: tuple, attempt: int) -> None:
            self.stats.argument_bytes += _size(tuple(a for a in job if not isinstance(a, ray.ObjectRef)))
            pending[self._remote.remote(fn, *job)] = (job, attempt)

        for job in jobs:
            submit(job, 0)
        error: BaseException | None = None
        signals: list[int] = []  # a handler must not raise inside Ray's wait: noted there, raised between waits

        def note(signum: int, _frame: object) -> None:
            signals.append(signum)

        try:
            with signal_actions({signal.SIGINT: note, signal.SIGTERM: note}):
                while pending:
                    if signals:
                        raise Interrupted(signals[0])
                    ready, _ = ray.wait(list(pending), num_returns=1, timeout=0.5)
                    if not ready:
                        continue
                    job, attempt = pending.pop(ready[0])
                    try:
                        result, seconds = ray.get(ready[0])
                    except RayTaskError as exc:  # the job's own exception: not the worker's fault
                        error = error or (exc.cause if isinstance(exc.cause, BaseException) else exc)
                        continue
                    except TaskCancelledError:
                        raise
                    except RayError as exc:  # the worker or its node died, or the object was lost
                        self._lost(job, attempt, exc, submit, failed, log)
                        continue
                    self.stats.jobs += 1
                    self.stats.busy_s += seconds
                    self.stats.result_bytes += _size(result)
                    done(job, result)
                if signals:  # noted during the last result's handling
                    raise Interrupted(signals[0])
        except BaseException:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise
        if error is not None:
            raise error

    def _lost(self, job: tuple, attempt: int, exc: BaseException, submit: Callable[[tuple, int], None],
              failed: Failed | None, log: Callable[[str], None] | None) -> None:
        """A job whose worker was lost: submitted again, or (after ``retries``) failed."""
        text = str(exc).strip()
        words = f"{type(exc).__name__}: {text.splitlines()[0] if text else ''}"
        if attempt < self.retries:
            self.stats.retries += 1
            if log:
                log(f"worker lost ({words}); retrying, attempt {attempt + 2} of {self.retries + 1}")
            submit(job, attempt + 1)
            return
        self.stats.failed += 1
        if failed is None:
            raise RuntimeError(f"a job lost its worker {attempt + 1} times: {words}") from exc
        failed(job, words)

    def close(self) -> None:
        import ray

        if self.started and ray.is_initialized():
            ray.shutdown()


def _reachable(address: str) -> None:
    """Fail fast, with one line, when nothing listens at a ``host:port`` (or ``ray://``)
    address; Ray itself would wait a long time before giving up."""
    text = address.removeprefix("ray://")
    if text in {"auto", "local"} or ":" not in text:
        return
    host, _, port = text.rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=5):
            return
    except ValueError:
        raise InputError("--ray-address", f"{address!r} is not HOST:PORT or ray://HOST:PORT") from None
    except OSError as exc:
        raise InputError("--ray-address", f"no Ray cluster answers at {address} ({os_words(exc)}); start one "
                         "with `ray start --head` there, or leave --ray-address out to run a local instance") from None


def connect_ray(address: str | None, workers: int, retries: int = 2) -> RayExecutor:
    """A :class:`RayExecutor`: on the cluster at ``address`` (else ``$RAY_ADDRESS``), or on a
    local Ray instance started with ``workers`` CPUs (shut down by :meth:`RayExecutor.close`).
    An instance already initialised in this process is used as it is (an address given is
    still checked).

    Raises:
        InputError: ray is not installed, or no cluster answers at the address.
    """
    try:
        import ray
    except ImportError:
        raise InputError("--executor", f"ray is not installed; {RAY_INSTALL}, or use --executor local") from None
    address = address or os.environ.get("RAY_ADDRESS") or None
    if address is not None:
        _reachable(address)
    if ray.is_initialized():
        return RayExecutor(retries=retries)
    if address is None:
        # address "local": a new instance, even where another Ray cluster runs on this machine. Its
        # jobs run OpenMP on as many threads as the local pool's workers do (Ray's default for a
        # 1-CPU task is one), so that both give the same results here: the features' OpenMP code
        # can move a transferred pose by a millimetre between thread counts (docs/cluster.md).
        threads = os.environ.get("OMP_NUM_THREADS") or str(os.cpu_count() or 1)
        ray.init(address="local", num_cpus=workers, include_dashboard=False, log_to_driver=False, logging_level="warning",
                 configure_logging=False, runtime_env={"env_vars": {"OMP_NUM_THREADS": threads}})
        return RayExecutor(retries=retries, started=True)
    try:  # the cluster's (or the Ray job's) runtime environment is left as it is
        ray.init(address=address, log_to_driver=False, logging_level="warning", configure_logging=False)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise InputError("--ray-address", f"cannot join the Ray cluster at {address}: {str(exc).splitlines()[0]}") from None
    return RayExecutor(retries=retries, started=True)


def make_executor(name: str, workers: int, address: str | None = None) -> Executor:
    """The executor ``name`` (:data:`EXECUTORS`) for ``workers`` processes (local) or a local
    Ray instance of ``workers`` CPUs (ray, without ``address``).

    Raises:
        InputError: an unknown name, ``--ray-address`` without ``--executor ray``, or what
            :func:`connect_ray` raises.
    """
    if name not in EXECUTORS:
        raise InputError("--executor", f"unknown executor {name!r}; use local or ray")
    if name == "local":
        if address:
            raise InputError("--ray-address", "only with --executor ray")
        return LocalExecutor(workers)
    return connect_ray(address, workers)
