"""The helper process: jobs that run beside the main loop, or in it, with the same result.

`Worker(parallel=True)` starts one spawned helper process; `submit(name, fn, *args)` runs
`fn(*args)` there and returns a `Job` whose `result()` waits for it. `Worker(False)` runs
each job lazily in this process when its result is asked for. Jobs are plain functions of
picklable arguments that depend on nothing but them (their generators travel with them), so
a job gives the same result wherever it runs. A helper that dies (killed, out of memory)
costs time, not the run: its jobs are redone here.
"""

from __future__ import annotations

import contextlib
import importlib
import multiprocessing as mp
import os
import sys
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Generic, TypedDict, TypeVar

from scenarios import Scenario

T = TypeVar("T")

#: Runs shorter than this (simulated seconds) stay in one process: a helper's start-up
#: (about a second of CPU on the other core) would cost more than the overlap saves.
PARALLEL_MIN_DURATION_S = 30.0


def auto_parallel(scenario: Scenario) -> bool:
    """Whether `run(parallel=None)` uses a helper process: two or more CPUs and a run of at
    least PARALLEL_MIN_DURATION_S simulated seconds."""
    try:
        n_cpu = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        n_cpu = os.cpu_count() or 1
    return n_cpu >= 2 and float(scenario.duration_s) >= PARALLEL_MIN_DURATION_S


def warm_worker() -> None:
    """Import what SLAM needs while the main process drives the robot."""
    # imported here on purpose: this job exists to pay these imports in the helper
    import kiss_icp.kiss_icp  # noqa: F401
    import open3d  # noqa: F401  (the 3D map)

    import slam.pipeline  # noqa: F401


def warm_outputs() -> None:
    """Import what the later jobs need (estimator, plots, recording) while the helper idles."""
    # imported here on purpose: this job exists to pay these imports in the helper
    import matplotlib.backends.backend_agg  # noqa: F401
    import rerun  # noqa: F401

    warm_relock()


def warm_relock() -> None:
    """Import the estimator's lazily loaded parts, so that no timed call pays for imports."""
    for name in ("relock", "relock.calibration", "relock.fusion"):
        with contextlib.suppress(ImportError):
            importlib.import_module(name)


@contextlib.contextmanager
def _main_module_hidden() -> Iterator[None]:
    """Start processes that do not import the caller's main script.

    A spawned process normally runs the parent's `__main__` again (up to its `if __name__`
    guard), repeating whatever a script without the guard did before calling `run`. The
    helper's jobs are functions of importable modules, so it needs none of it: while this
    context is open, `__main__` names no file and no module for multiprocessing to import.
    """
    main = sys.modules.get("__main__")
    saved: dict[str, object] = {
        k: main.__dict__[k] for k in ("__file__", "__spec__") if main and k in main.__dict__
    }
    try:
        if main is not None:
            main.__dict__.pop("__file__", None)
            main.__dict__["__spec__"] = None
        yield
    finally:
        if main is not None:
            main.__dict__.pop("__spec__", None)
            main.__dict__.update(saved)


def peak_rss_bytes() -> int:
    """This process's peak resident set size so far [bytes] (`getrusage`'s ru_maxrss)."""
    import resource

    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(kb) * (1 if sys.platform == "darwin" else 1024)  # bytes on macOS, KiB on Linux


def _timed(fn: Callable[..., T], *args: Any) -> tuple[T, float, float]:
    """fn(*args) with its wall and CPU time [s] (CPU of the process running it)."""
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn(*args)
    return out, time.perf_counter() - t0, time.process_time() - c0


class Job(Generic[T]):
    """One job of a `Worker`: `result()` waits for it (serial: runs it, once)."""

    def __init__(self, future: Future[tuple[T, float, float]] | None, fn: Callable[..., T],
                 args: tuple[Any, ...]):
        self._future, self._fn, self._args = future, fn, args
        self._done: tuple[T, float, float] | None = None
        self.in_helper = future is not None

    def result(self) -> T:
        if self._done is None:
            if self._future is not None:
                try:
                    self._done = self._future.result()
                except BrokenProcessPool:  # the helper died (killed, out of memory): do it here
                    self.in_helper = False
                    self._done = _timed(self._fn, *self._args)
            else:
                self._done = _timed(self._fn, *self._args)
            self._args = ()
        return self._done[0]

    @property
    def wall_s(self) -> float:
        return self._done[1] if self._done is not None else 0.0

    @property
    def cpu_s(self) -> float:
        return self._done[2] if self._done is not None else 0.0

    def cancel(self) -> None:
        """Drop a helper job that has not started (its result is no longer wanted)."""
        if self._future is not None and self._done is None:
            self._future.cancel()

    def settle(self) -> None:
        """Wait until a helper job has stopped, ignoring its outcome (cleanup after errors)."""
        if self._future is not None and self._done is None:
            with contextlib.suppress(BaseException):
                self._future.exception()


class JobTiming(TypedDict):
    """Where a finished job ran and how long it took [s]."""

    wall_s: float
    cpu_s: float
    in_helper: bool


class Worker:
    """Jobs in one spawned helper process (parallel=True) or, lazily, in this one."""

    def __init__(self, parallel: bool):
        self._pool: ProcessPoolExecutor | None = None
        self.jobs: dict[str, Job[Any]] = {}
        if parallel:
            self._pool = ProcessPoolExecutor(1, mp_context=mp.get_context("spawn"))
            with _main_module_hidden():  # the helper starts on this first submit
                self._pool.submit(warm_worker)

    @property
    def parallel(self) -> bool:
        return self._pool is not None

    def submit(self, name: str, fn: Callable[..., T], *args: Any) -> Job[T]:
        fut: Future[tuple[T, float, float]] | None = None
        if self._pool is not None:
            try:
                fut = self._pool.submit(_timed, fn, *args)
            except BrokenProcessPool:  # the helper could not start or died: carry on here
                fut = None
        job = Job(fut, fn, args)
        self.jobs[name] = job
        return job

    def close(self) -> None:
        """Drop the jobs not started, wait for the one running, stop the helper."""
        if self._pool is not None:
            for j in self.jobs.values():
                j.cancel()
            for j in self.jobs.values():
                j.settle()
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def __enter__(self) -> Worker:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def helper_peak_rss_bytes(self) -> int | None:
        """The helper process's peak resident set size so far [bytes]; None without one."""
        if self._pool is None:
            return None
        try:
            return int(self._pool.submit(peak_rss_bytes).result())
        except (BrokenProcessPool, OSError):
            return None

    def timing(self) -> dict[str, JobTiming]:
        """Wall and CPU seconds of each finished job, and where it ran."""
        return {
            name: {"wall_s": j.wall_s, "cpu_s": j.cpu_s, "in_helper": j.in_helper}
            for name, j in self.jobs.items()
        }
