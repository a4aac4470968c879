"""Execution engine for studies: pure trials, a resumable JSONL store, local pool or Ray.

A trial is a pure function ``fn(params: dict, seed: int) -> dict`` named by its import path
(``"package.module:function"``) so that spawned processes and Ray workers resolve the same
code. Its result values are JSON scalars (float, int, str, bool) or flat lists of them.

Every finished trial is appended to a JSONL results file (one record a line, flushed and
fsynced) keyed by a stable hash of ``(fn, params, seed)``. Running the same trials again
loads the file first and only runs what is missing, so a killed study resumes where it
stopped: nothing finished is lost or run twice. Only the parent process writes the file.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib
import json
import math
import os
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from numpy.random import SeedSequence

from sim.progress import Bar

#: Environment that pins BLAS/OpenMP to one thread in every worker process.
THREAD_ENV = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1",
    "VECLIB_MAXIMUM_THREADS": "1",
}

#: Engines accepted by :func:`run_trials`.
ENGINES = ("local", "ray", "inline")


class EngineError(ValueError):
    """Bad input to the study engine (trial, record, engine option or results file)."""


@dataclass(frozen=True)
class Trial:
    """One unit of work: parameters (JSON-able dict) and an integer seed.

    `cost` (any unit, e.g. simulated seconds) and `kind` only steer the ETA, never the key:
    the ETA of trials of one kind scales the time their finished ones took by cost, and one
    trial of each kind runs first so that every kind is timed early.
    """

    params: Mapping[str, Any]
    seed: int
    cost: float = 1.0
    kind: str = ""

    def key(self, fn: str) -> str:
        """Stable 20-hex-digit hash of (fn, params, seed); independent of dict order."""
        return trial_key(fn, self.params, self.seed)


def trial_key(fn: str, params: Mapping[str, Any], seed: int) -> str:
    """Stable hash of a trial: sha256 of canonical JSON (sorted keys, repr floats)."""
    try:
        blob = json.dumps(
            {"fn": fn, "params": dict(params), "seed": int(seed)},
            sort_keys=True,
            separators=(",", ":"),
            allow_nan=True,
        )
    except TypeError as exc:
        raise EngineError(f"trial params must be JSON values: {exc}") from None
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def resolve(fn: str) -> Callable[[dict, int], dict]:
    """Import ``"module:function"`` and return the function."""
    mod_name, sep, attr = fn.partition(":")
    if not sep or not mod_name or not attr:
        raise EngineError(f"trial function {fn!r} must be 'module:function'")
    try:
        return getattr(importlib.import_module(mod_name), attr)
    except (ImportError, AttributeError) as exc:
        raise EngineError(f"trial function {fn!r} cannot be imported: {exc}") from None


def _check_value(name: str, v: Any) -> Any:
    if isinstance(v, bool | str):
        return v
    if isinstance(v, int | float):
        return v
    if hasattr(v, "item") and getattr(v, "ndim", 1) == 0:  # numpy scalar
        return v.item()
    if isinstance(v, list | tuple) or hasattr(v, "tolist"):
        seq = v.tolist() if hasattr(v, "tolist") else list(v)
        if all(isinstance(x, bool | str | int | float) for x in seq):
            return seq
    raise EngineError(
        f"trial result field {name!r} is {type(v).__name__}; allowed: float, int, str, bool "
        "or a flat list of them"
    )


def execute(fn: str, params: Mapping[str, Any], seed: int) -> dict[str, Any]:
    """Run one trial and wrap its result in a record (same code in every engine)."""
    key = trial_key(fn, params, seed)  # before the call: a trial may not alter its key
    t0, c0 = time.perf_counter(), time.process_time()
    result = resolve(fn)(dict(params), int(seed))
    if not isinstance(result, Mapping):
        raise EngineError(f"trial function {fn!r} returned {type(result).__name__}, not a dict")
    clean = {str(k): _check_value(str(k), v) for k, v in result.items()}
    return {
        "key": key,
        "fn": fn,
        "seed": int(seed),
        "params": dict(params),
        "result": clean,
        "elapsed_s": time.perf_counter() - t0,
        "cpu_s": time.process_time() - c0,
    }


class ResultStore:
    """Append-only JSONL file of trial records keyed by ``record["key"]``.

    A torn last line (a process killed mid-write) is ignored on load and overwritten by the
    next append; any other malformed line is an error.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    def load(self) -> dict[str, dict[str, Any]]:
        """Records already in the file, by key (the first record of a key wins)."""
        if not self.path.exists():
            return {}
        out: dict[str, dict[str, Any]] = {}
        lines = self.path.read_bytes().split(b"\n")
        torn = False
        for i, raw in enumerate(lines):
            if not raw.strip():
                continue
            try:
                rec = json.loads(raw)
                key = rec["key"]
            except (ValueError, KeyError, TypeError):
                if i == len(lines) - 1:  # torn tail: no newline after it
                    self._truncate_tail(len(raw))
                    torn = True
                    break
                raise EngineError(f"{self.path}: line {i + 1} is not a trial record") from None
            out.setdefault(key, rec)
        if lines[-1].strip() and not torn:  # complete record, newline lost
            with open(self.path, "ab") as fh:
                fh.write(b"\n")
        return out

    def _truncate_tail(self, n_bytes: int) -> None:
        size = self.path.stat().st_size
        with open(self.path, "r+b") as fh:
            fh.truncate(size - n_bytes)

    def append(self, record: Mapping[str, Any]) -> None:
        """Append one record, flush and fsync."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        line = json.dumps(record, sort_keys=True, allow_nan=True) + "\n"
        with open(self.path, "a", encoding="utf-8") as fh:
            fh.write(line)
            fh.flush()
            os.fsync(fh.fileno())


class Progress:
    """Trials done, rate and ETA on stderr (`sim.progress.Bar`).

    The ETA is cost-weighted per kind of trial: the trials left of a kind take the seconds
    its finished ones took per unit of cost (a kind not timed yet: the others' rate, or
    unknown), shared by the workers. So a few slow simulations first and many fast
    synthetic trials after (or the reverse) no longer throw the early ETA off by the ratio
    of their costs.
    """

    def __init__(self, label: str, total: int, done: int = 0, enabled: bool = True,
                 *, todo: Sequence[Trial] = (), workers: int = 1) -> None:
        self.bar = Bar(label, total, "trials", enabled=enabled and total > 0, start=done,
                       every_s=5.0)
        self.workers = max(int(workers), 1)
        self.left: dict[str, list[float]] = {}  # kind -> [trials left, cost left]
        for t in todo:
            c = self.left.setdefault(t.kind, [0.0, 0.0])
            c[0] += 1
            c[1] += max(float(t.cost), 0.0)
        self.timed: dict[str, list[float]] = {}  # kind -> [seconds, cost] of finished trials
        if self.bar.done < self.bar.total:
            self.bar.update(self.bar.done, force=True)  # at once: the count, ETA unknown

    @property
    def done(self) -> int:
        return int(self.bar.done)

    def update(self, n: int = 1, trial: Trial | None = None,
               elapsed_s: float | None = None) -> None:
        if trial is not None:
            c = self.left.get(trial.kind)
            if c is not None:
                c[0] -= 1
                c[1] -= max(float(trial.cost), 0.0)
            if elapsed_s is not None and math.isfinite(elapsed_s):
                t = self.timed.setdefault(trial.kind, [0.0, 0.0])
                t[0] += float(elapsed_s)
                t[1] += max(float(trial.cost), 0.0)
        self.bar.update(self.bar.done + n, eta_s=self.eta_s())

    def eta_s(self) -> float | None:
        """Seconds left (None: nothing timed yet), or the bar's plain rate without trials."""
        if not self.left:
            return None
        rates = {k: s / c for k, (s, c) in self.timed.items() if c > 0}
        if not rates:
            return None
        fallback = max(rates.values())
        work = 0.0
        n_left = 0
        for kind, (n, cost) in self.left.items():
            if n <= 0:
                continue
            n_left += int(n)
            work += max(cost, 0.0) * rates.get(kind, fallback)
        return work / min(self.workers, max(n_left, 1))

    def close(self) -> None:
        self.bar.close()


@dataclass
class RunStats:
    """What :func:`run_trials` did: records in trial order, how many ran and were reused."""

    records: list[dict[str, Any]]
    n_run: int
    n_cached: int
    elapsed_s: float
    keys_run: list[str] = field(default_factory=list)


@contextlib.contextmanager
def environ_set(values: Mapping[str, str]) -> Iterator[None]:
    """Set `values` in this process's environment for the block (processes spawned in it
    inherit them), then put back what was there."""
    old = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def thread_env() -> contextlib.AbstractContextManager[None]:
    """THREAD_ENV set while workers are spawned (`environ_set`)."""
    return environ_set(THREAD_ENV)


def _init_worker() -> None:
    os.environ.update(THREAD_ENV)
    with contextlib.suppress(Exception):  # optional: clamp pools already loaded
        # optional dependency, only in worker processes
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)


def run_trials(
    fn: str,
    trials: Sequence[Trial],
    results_path: str | Path,
    *,
    engine: str = "local",
    workers: int = 1,
    address: str | None = None,
    progress: bool = True,
    label: str = "study",
) -> RunStats:
    """Run the trials not yet in ``results_path``; return all records in trial order.

    engine: "local" (process pool, spawn, one BLAS thread per process), "ray" (Ray tasks;
    ``address`` joins a running cluster, otherwise a local instance with ``workers`` CPUs)
    or "inline" (this process, serial; for debugging). Duplicated trials run once.
    """
    if engine not in ENGINES:
        raise EngineError(f"engine {engine!r} is not one of {', '.join(ENGINES)}")
    if workers < 1:
        raise EngineError(f"workers must be >= 1, got {workers}")
    resolve(fn)  # fail early, in the parent, on a bad function name
    t0 = time.monotonic()
    store = ResultStore(results_path)
    have = store.load()
    keys = [t.key(fn) for t in trials]
    todo: dict[str, Trial] = {}
    for k, t in zip(keys, trials):
        if k not in have and k not in todo:
            todo[k] = t
    n_unique = len(set(keys))
    bar = Progress(label, n_unique, n_unique - len(todo), enabled=progress,
                   todo=list(todo.values()), workers=1 if engine == "inline" else workers)
    done_keys: list[str] = []
    todo = _kinds_first(todo)

    def finish(rec: dict[str, Any]) -> None:
        store.append(rec)
        have[rec["key"]] = rec
        done_keys.append(rec["key"])
        bar.update(1, todo.get(rec["key"]), rec.get("elapsed_s"))

    try:
        if todo:
            if engine == "inline":
                for t in todo.values():
                    finish(execute(fn, t.params, t.seed))
            elif engine == "local":
                _run_local(fn, list(todo.values()), workers, finish)
            else:
                _run_ray(fn, list(todo.values()), workers, address, finish)
    finally:
        bar.close()
    records = [have[k] for k in keys]
    return RunStats(records, len(done_keys), n_unique - len(todo), time.monotonic() - t0,
                    done_keys)


def _kinds_first(todo: dict[str, Trial]) -> dict[str, Trial]:
    """The same trials with the first of each kind moved to the front (timed early)."""
    first: dict[str, str] = {}
    for k, t in todo.items():
        first.setdefault(t.kind, k)
    if len(first) < 2:
        return todo
    head = {k: todo[k] for k in first.values()}
    return {**head, **{k: t for k, t in todo.items() if k not in head}}


def _run_local(fn: str, trials: list[Trial], workers: int, finish: Callable) -> None:
    with thread_env():
        pool = ProcessPoolExecutor(
            max_workers=workers, mp_context=get_context("spawn"), initializer=_init_worker
        )
        try:
            # Keep a bounded window in flight so an interrupt loses little queued work.
            it = iter(trials)
            window = 4 * workers
            pending = set()
            for t in it:
                pending.add(pool.submit(execute, fn, dict(t.params), t.seed))
                if len(pending) >= window:
                    break
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    finish(fut.result())
                    nxt = next(it, None)
                    if nxt is not None:
                        pending.add(pool.submit(execute, fn, dict(nxt.params), nxt.seed))
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        pool.shutdown(wait=True)


def _run_ray(
    fn: str, trials: list[Trial], workers: int, address: str | None, finish: Callable
) -> None:
    try:
        # optional dependency (the 'cluster' extra), only for engine 'ray'
        import ray
    except ImportError:
        raise EngineError(
            "engine 'ray' needs Ray: pip install 'relock-testbed[cluster]' (ray[default])"
        ) from None
    started = False
    if not ray.is_initialized():
        kwargs: dict[str, Any] = {
            "runtime_env": {"env_vars": dict(THREAD_ENV)},
            "log_to_driver": False,
            "configure_logging": False,
        }
        if address:
            kwargs["address"] = address
        else:
            kwargs.update(num_cpus=workers, include_dashboard=False)
        ray.init(**kwargs)
        started = True
    try:
        remote = ray.remote(num_cpus=1, max_retries=2)(execute)
        it = iter(trials)
        window = max(4 * workers, 16)
        pending = [remote.remote(fn, dict(t.params), t.seed) for _, t in zip(range(window), it)]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                finish(ray.get(ref))
                nxt = next(it, None)
                if nxt is not None:
                    pending.append(remote.remote(fn, dict(nxt.params), nxt.seed))
    finally:
        if started:
            ray.shutdown()


def seed_for(study_seed: int, *path: int) -> int:
    """Deterministic 63-bit trial seed from the study seed and integer indices."""
    state = SeedSequence([int(study_seed), *[int(p) for p in path]]).generate_state(2)
    return int((int(state[0]) << 31) ^ int(state[1])) & ((1 << 63) - 1)


def is_finite(x: float) -> bool:
    return isinstance(x, int | float) and math.isfinite(x)
