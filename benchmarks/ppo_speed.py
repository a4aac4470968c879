"""PPO's training throughput on procedural warehouses: decisions per second, before / after.

    python benchmarks/ppo_speed.py [--minutes 1.5] [--rounds 1] [--cases before,after]

Each case is a `sim.policies.train_ppo.train` run on ``procgen`` (seed 0; ``v2``: as below)
for `--minutes` of wall clock; the rounds interleave the cases in this one process, so they
share the machine's load. Printed per case: decisions, env steps, decisions per second of
wall clock, per second of CPU time (this process and its worker processes) and env steps
per CPU second, the 1-min load before and after, and each case's ratio to the first.

- ``before``: 8 robots of the native vector env in this process, a decision = a route
  primitive held for 3 env steps of 1 s (main at 0a62eb8's example);
- ``r1``: the same robots, a decision = one 1 s env step (`--repeat 1`), 128-decision
  rollouts, minibatches of 256;
- ``after``: ``r1`` with 16 robots in 2 worker processes (`--procs 2`, one per core);
- ``v2``: round 3's training (``--env procgen-v2 --n-envs 16 --procs 2 --repeat 3 --n-steps
  32``); ``v2-loops``: the same with every new layout's scene built by the per-item loops
  (``RELOCK_SCENE_BUILD=reference``, `scenarios.reference_build`; the same episodes);
- ``lanes``: the shipped lane model's training on ``procgen-v4`` (16 robots, one process,
  a lane held for 12 env steps of 1 s); ``lanes-0.05``: eased lanes at 0.05 s decisions,
  64 robots in 2 worker processes.

Another tree's code with this script: ``PYTHONPATH=<tree> python benchmarks/ppo_speed.py``.

A decision is one action of one robot. On a machine shared with other work only the CPU
figures compare across runs; wall-clock rates depend on the cores the others leave free.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

#: train_ppo's CLI on procgen-v2, its training layouts (`sim.envs.procgen.TRAIN_LAYOUTS`)
_V2: dict[str, Any] = {"env": "procgen-v2", "n_envs": 16, "repeat": 3, "n_procs": 2,
                       "ppo_kw": {"n_steps": 32}, "layout_seeds": (1_000_000, 2_000_000)}
CASES: dict[str, dict[str, Any]] = {
    "before": {"n_envs": 8, "repeat": 3},
    "r1": {"n_envs": 8, "repeat": 1, "ppo_kw": {"n_steps": 128, "batch_size": 256}},
    "after": {"n_envs": 16, "repeat": 1, "n_procs": 2,
              "ppo_kw": {"n_steps": 128, "batch_size": 256}},
    "v2": _V2,
    "v2-loops": {**_V2, "environ": {"RELOCK_SCENE_BUILD": "reference"}},
    # the shipped lane model's training (docs/policies.md, "Lane actions"), one process
    "lanes": {"env": "procgen-v4", "n_envs": 16, "repeat": 12,
              "primitives": ("hold", "face0.15", "face0.40", "face0.80"),
              "ppo_kw": {"n_steps": 32}, "layout_seeds": (1_000_000, 2_000_000)},
    # eased lanes at Ant-v5's control period ("Decisions every 0.05 s"), both cores
    "lanes-0.05": {"env": "procgen-v4", "n_envs": 64, "repeat": 1, "n_procs": 2,
                   "decision_period_s": 0.05,
                   "primitives": ("hold", "to0.15", "to0.40", "to0.80"),
                   "ppo_kw": {"n_steps": 128, "batch_size": 512, "gae_lambda": 0.99},
                   "layout_seeds": (1_000_000, 2_000_000)},
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=1.5)
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--cases", default="before,after",
                    help=f"comma-separated, of {', '.join(CASES)}")
    a = ap.parse_args(argv)
    cases = [c.strip() for c in a.cases.split(",") if c.strip()]
    bad = [c for c in cases if c not in CASES]
    if bad or not cases or not a.minutes > 0 or a.rounds < 1:
        print(f"ppo_speed: --cases {a.cases!r}: allowed {', '.join(CASES)}; --minutes > 0, "
              "--rounds >= 1", file=sys.stderr)
        return 2
    from sim.policies.train_ppo import train
    from sim.studies.engine import environ_set

    best: dict[str, tuple[float, float, float]] = {}
    with tempfile.TemporaryDirectory(prefix="ppo_speed_") as tmp:
        for r in range(a.rounds):
            for name in cases:
                load0 = os.getloadavg()[0]
                kw = dict(CASES[name])
                env, environ = kw.pop("env", "procgen"), kw.pop("environ", {})
                t = time.perf_counter()
                with environ_set(environ):  # for this process and its workers
                    res = train(env, a.minutes, Path(tmp) / f"{name}.zip", seed=0, **kw)
                setup = time.perf_counter() - t - res["wall_s"]
                rate = res["timesteps"] / res["wall_s"]
                per_cpu = res["timesteps"] / res["cpu_s"]
                steps_cpu = res["env_steps"] / res["cpu_s"]
                print(f"round {r + 1} {name:7s} {res['timesteps']:7,d} decisions "
                      f"{res['env_steps']:7,d} env steps in {res['wall_s']:5.0f} s (+{setup:.0f}"
                      f" s setup): {rate:6.1f} decisions/s, {per_cpu:6.1f} per CPU s, "
                      f"{steps_cpu:6.1f} env steps per CPU s; load {load0:.1f} -> "
                      f"{os.getloadavg()[0]:.1f}", flush=True)
                old = best.get(name, (0.0, 0.0, 0.0))
                best[name] = (max(old[0], rate), max(old[1], per_cpu),
                              max(old[2], steps_cpu))
    ref = best[cases[0]]
    print(f"\nbest of {a.rounds} round(s), ratio to {cases[0]}: decisions/s (wall), "
          "decisions per CPU s, env steps per CPU s")
    for name in cases:
        b = best[name]
        print(f"  {name:7s} {b[0]:7.1f} ({b[0] / ref[0]:4.2f}x)  {b[1]:7.1f} "
              f"({b[1] / ref[1]:4.2f}x)  {b[2]:7.1f} ({b[2] / ref[2]:4.2f}x)")
    print("\n10^6 decisions in 30 min need 556 decisions/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
