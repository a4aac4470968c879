"""The information planner with the learned policy's manoeuvre, on procedural layouts.

    python benchmarks/planner_variants.py [--env procgen-v4] [--seeds 2000-2019] [--jobs 2]
        [--only NAME,...]

What the lane policy and `face` do on Procgen-v4 is to enter the left face's lane at
once, steeply, and hold it to the end. The planner picks that lane too but approaches it at
≤ 12–25° (the V route's room rule) with a gentle lane gain, and may turn back at half the
budget. Each variant below carries over part of the manoeuvre (`InfoPlanner` arguments);
every episode runs through `sim.policies.evaluate.run_episode` at the env's 1 s steps, fast
fidelity. Prints per variant the reliable tags an episode, the paired difference to the
defaults (95 % Student-t interval, wins / ties / losses), CI coverage and collisions.
docs/policies.md, "Five held-out sets, a start from `face`, and the planner", has the runs.
"""

from __future__ import annotations

import argparse
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from typing import Any

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

WIDE = (-40.0, -20.0, 0.0, 20.0, 40.0)
#: name → InfoPlanner keyword arguments (40deg: headings to ±40° without the room rule;
#: gain3: a lane gain of 3 rad/m; no-turn-back: never reverse the aisle axis)
VARIANTS: dict[str, dict[str, Any]] = {
    "defaults": {},
    "no-turn-back": {"turn_back_at": None},
    "40deg": {"headings_deg": WIDE, "fit_room": False},
    "40deg-gain3": {"headings_deg": WIDE, "fit_room": False, "lane_gain_rad_m": 3.0},
    "40deg-gain3-no-turn-back": {"headings_deg": WIDE, "fit_room": False,
                                 "lane_gain_rad_m": 3.0, "turn_back_at": None},
}


def _episode(job: tuple[str, str, int]) -> tuple[str, int, int, int, int]:
    from sim.policies.evaluate import make_env, run_episode
    from sim.policies.planner import InfoPlanner

    env_name, name, seed = job
    r = run_episode(make_env(env_name, fidelity="fast"), InfoPlanner(**VARIANTS[name]), seed,
                    env_name=env_name)
    return name, seed, r.n_reliable, r.n_covered, r.collisions


def main(argv: list[str] | None = None) -> int:
    import numpy as np

    from sim.policies.env_factory import PolicyError
    from sim.policies.evaluate import paired_interval, parse_seeds

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--env", default="procgen-v4")
    ap.add_argument("--seeds", default="2000-2019")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--only", default=None, help=f"comma-separated of: {', '.join(VARIANTS)}")
    a = ap.parse_args(argv)
    try:
        seeds = parse_seeds(a.seeds)
        names = list(VARIANTS) if a.only is None else \
            ["defaults", *[n.strip() for n in a.only.split(",") if n.strip() != "defaults"]]
        bad = [n for n in names if n not in VARIANTS]
        if bad or a.jobs < 1 or len(seeds) < 2:
            raise PolicyError(f"--only {','.join(bad)}: not a variant ({', '.join(VARIANTS)})"
                              if bad else "--jobs must be ≥ 1 and --seeds name ≥ 2 layouts")
    except PolicyError as exc:
        print(f"planner_variants: {exc}", file=sys.stderr)
        return 2
    jobs = [(a.env, n, s) for n in names for s in seeds]
    with ProcessPoolExecutor(a.jobs) as pool:
        res = list(pool.map(_episode, jobs, chunksize=1))
    rel = {(n, s): r for n, s, r, _, _ in res}
    print(f"{'planner':<30} {'reliable':>8}  {'- defaults [95 % CI]':>26}  {'w/t/l':>7}  "
          f"{'CI cov.':>7}  collis.")
    for n in names:
        x = np.array([rel[(n, s)] for s in seeds], float)
        d = x - np.array([rel[("defaults", s)] for s in seeds], float)
        mean, low, high = paired_interval(d)
        cov = sum(c for m, _, _, c, _ in res if m == n)
        col = sum(k for m, _, _, _, k in res if m == n)
        print(f"{n:<30} {x.mean():8.2f}  {mean:+7.2f} [{low:+6.2f}, "
              f"{high:+6.2f}]  {(d > 0).sum():>2}/{(d == 0).sum()}/{(d < 0).sum()}  "
              f"{cov / max(x.sum(), 1):7.0%}  {col}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
