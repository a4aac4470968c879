"""The env's tracker alone, this tree's `relock` against another tree's, in one process.

    python benchmarks/tracker_speed.py --baseline-src DIR [--settings vector,ppo]
                                       [--steps N] [--rounds 3]

DIR holds another checkout's sources (e.g. `git archive 5b7d9a4 | tar -x -C DIR`). For
each setting, the procedural vector env runs on this tree and every call its tracker gets
(`relock.tracker.IncrementalLocator`: reads in, updates, resets, new tag lists, guesses) is
recorded; the calls are then replayed on a fresh locator of this tree and of DIR's `relock`
(loaded under the same module names, its modules swapped in and out of `sys.modules`),
alternating, `--rounds` times each; the fastest round of each is reported as CPU µs per
robot-step (process time), with the ratio, and the replayed locators' final estimates,
covariances, CIs and verdicts are compared (bit for bit expected when only the speed
changed). Settings:

- ``vector``: 64 robots, 0.05 s decisions (Ant-v5's control period), seeds 0.. pick the
  layouts, all driving straight on, 400 steps (20 s per robot; `benchmarks/env_speed.py`'s
  vector case);
- ``ppo``: 8 robots, 1 s decisions, layouts from PPO's training range (each autoreset a
  new layout), seeded varied actions, 200 steps (`sim.policies.train_ppo`'s setting, one
  process of ``--procs 2 --n-envs 16``).

The recording run's own step (this tree, the whole env) is timed too, so the whole step's
ratio is estimated as (step - tracker + tracker of DIR) / step, both tracker figures from
the replays. One core (BLAS threads pinned to 1); prints the load average.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

#: the locator's methods the env calls (the calls recorded and replayed)
CALLS = ("add_read_rows", "update", "reset_groups", "set_group_tags", "guess_pos_m")
SETTINGS = {"vector": dict(n=64, dt=0.05, steps=400, training=False),
            "ppo": dict(n=8, dt=1.0, steps=200, training=True)}


def record(setting: str, steps: int | None) -> tuple[dict[str, Any], float, int]:
    """(the tracker's constructor arguments and calls, the env's CPU s over the steps,
    robot-steps) of one run of `setting` on this tree."""
    import gymnasium as gym

    from relock.tracker import IncrementalLocator
    from sim.envs import PROCGEN_V2_ID, register_envs
    from sim.envs.procgen import TRAIN_LAYOUTS

    s = SETTINGS[setting]
    n, dt = int(s["n"]), float(s["dt"])
    k = int(steps or s["steps"])
    log: dict[str, Any] = {"init": None, "calls": [], "on": False}
    orig = {name: getattr(IncrementalLocator, name) for name in (*CALLS, "__init__")}

    def init(self: Any, *args: Any, **kw: Any) -> None:
        if log["on"]:
            log.setdefault("inits", {})[id(self)] = (args, kw)
        orig["__init__"](self, *args, **kw)

    def wrap(name: str) -> Any:
        f = orig[name]

        def w(self: Any, *args: Any, **kw: Any) -> Any:
            if log["on"]:
                cp = [a.copy() if isinstance(a, np.ndarray) else a for a in args]
                log["calls"].append((name, cp, dict(kw), id(self)))
            return f(self, *args, **kw)
        return w

    IncrementalLocator.__init__ = init  # type: ignore[method-assign]
    for name in CALLS:
        setattr(IncrementalLocator, name, wrap(name))
    try:
        register_envs()

        def make() -> Any:
            return gym.make_vec(PROCGEN_V2_ID, num_envs=n,
                                vectorization_mode="vector_entry_point", decision_period_s=dt,
                                layout_seeds=TRAIN_LAYOUTS if s["training"] else None).unwrapped

        rng = np.random.default_rng(0)

        def act() -> np.ndarray:
            if setting == "vector":
                return np.tile([1.0, 0.0], (n, 1))
            return np.column_stack([rng.uniform(0.2, 1.0, n), rng.uniform(-0.6, 0.6, n)])

        warm = make()                              # warm-up: compiles, first solves
        warm.reset(seed=10_000)
        for _ in range(40 if setting == "vector" else 10):
            warm.step(act())
        del warm
        log["on"] = True                           # the recorded env, from its constructor
        env = make()
        env.reset(seed=0)
        acts = [act() for _ in range(k)]
        log["calls"].append(("timed", [], {}, None))
        c0 = time.process_time()
        for x in acts:
            env.step(x)
        cpu = time.process_time() - c0
        log["on"] = False
        # the locator that got the steps' calls (a mixed core has one)
        ids = [c[3] for c in log["calls"] if c[3] is not None]
        me = max(set(ids), key=ids.count)
        log["init"] = log["inits"][me]
        log["calls"] = [c[:3] for c in log["calls"] if c[3] in (me, None)]
    finally:
        for name, f in orig.items():
            setattr(IncrementalLocator, name, f)
    return log, cpu, k * n


def replay(cls: Any, log: dict[str, Any]) -> tuple[float, Any]:
    """CPU s of the recorded calls on a fresh `cls` (a locator class), and the locator."""
    args, kw = log["init"]
    loc = cls(*args, **kw)
    calls = log["calls"]
    t = 0.0
    timed = False
    for name, a, k in calls:
        if name == "timed":                        # the env's first reset is not timed
            timed = True
            continue
        c = time.process_time()
        getattr(loc, name)(*a, **k)
        if timed:
            t += time.process_time() - c
    return t, loc


def load_relock(src: str | None) -> Any:
    """`relock.tracker.IncrementalLocator` of the tree at src (None: this tree's, first on
    sys.path), with every `relock` module of the other tree swapped out of sys.modules."""
    for m in [m for m in sys.modules if m == "relock" or m.startswith("relock.")]:
        del sys.modules[m]
    if src is not None:
        sys.path.insert(0, src)
    try:
        import relock.tracker as tr
    finally:
        if src is not None:
            sys.path.remove(src)
    return tr.IncrementalLocator


def same(a: Any, b: Any) -> str:
    """How the replayed locators' final states differ ("bit for bit" when they do not)."""
    worst = 0.0
    for name in ("pos_m", "cov_m2", "ci_m"):
        x, y = getattr(a, name), getattr(b, name)
        if not np.array_equal(x, y, equal_nan=True):
            fin = np.isfinite(x) & np.isfinite(y)
            if not np.array_equal(np.isfinite(x), np.isfinite(y)):
                return f"{name}: other entries finite"
            worst = max(worst, float(np.max(np.abs(x[fin] - y[fin]), initial=0.0)))
    if not np.array_equal(a.reliable, b.reliable):
        return f"verdicts differ ({int(np.sum(a.reliable != b.reliable))} tags)"
    return "bit for bit" if worst == 0.0 else f"max difference {worst:.3g}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline-src", required=True,
                    help="directory with another checkout's relock/ (the baseline)")
    ap.add_argument("--settings", default="vector,ppo")
    ap.add_argument("--steps", type=int, default=None, help="steps per setting")
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()
    base = str(Path(a.baseline_src).resolve())
    names = [x.strip() for x in a.settings.split(",") if x.strip()]
    bad = [x for x in names if x not in SETTINGS]
    why = (f"--settings {a.settings!r}: allowed {', '.join(SETTINGS)}" if bad or not names
           else "--rounds: allowed >= 1" if a.rounds < 1
           else f"--baseline-src {a.baseline_src!r}: no relock/tracker.py there"
           if not (Path(base) / "relock" / "tracker.py").is_file() else "")
    if why:
        print(f"tracker_speed: {why}", file=sys.stderr)
        return 2
    print("load average at start: {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))
    # every setting recorded before any replay swaps the relock modules (the env holds this
    # tree's classes as first imported)
    runs = [(setting, *record(setting, a.steps)) for setting in names]
    for setting, log, step_cpu, rs in runs:
        n_upd = sum(1 for c in log["calls"] if c[0] == "update")
        best = {"this tree": np.inf, "baseline": np.inf}
        locs: dict[str, Any] = {}
        for r in range(a.rounds + 1):              # round 0: warm-up (the baseline compiles)
            for label, src in (("baseline", base), ("this tree", None)):
                cls = load_relock(src)
                t, locs[label] = replay(cls, log)
                if r:
                    best[label] = min(best[label], t)
        load_relock(None)
        new, old = best["this tree"] / rs * 1e6, best["baseline"] / rs * 1e6
        step = step_cpu / rs * 1e6
        est_old = step - new + old
        print(f"{setting}: {rs} robot-steps, {n_upd} updates; tracker CPU per robot-step: "
              f"baseline {old:.1f} us, this tree {new:.1f} us ({old / new:.2f}x); "
              f"env step (this tree) {step:.1f} us, with the baseline's tracker ~{est_old:.1f}"
              f" us ({est_old / step:.2f}x); replayed states: "
              f"{same(locs['baseline'], locs['this tree'])}")
    print("load average at end: {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
