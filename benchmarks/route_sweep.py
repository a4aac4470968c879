"""How much the route shape matters in an env: reliable tags of small route variations.

    python benchmarks/route_sweep.py [--env warehouse] [--seeds 0] [--jobs 2]

Runs, on the env (an alias of `testbed policies`: lab, warehouse, or a built-in scenario):
the straight route started at lateral offsets from the env's start pose (0.1-0.6 m, both
sides), the "V" route at swing widths 0.2-0.6 m, the straight route at reduced speed, and
the information-driven planner. Prints per variant: reliable tags (mean over seeds), how many
lie inside their CI95, metres driven and reliable tags per metre. If moving the straight line
by 0.1 m changes the count by as much as the policies differ, a comparison of policies on
this env is within route noise (as in `relock/Warehouse-v0`, where a third of the front-face
tags sit within ±0.1 m of the 0.5 m CI threshold).
"""

from __future__ import annotations

import argparse
import os
from concurrent.futures import ProcessPoolExecutor
from typing import Any

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")


def _policy(kind: str, value: float) -> Any:
    from sim.policies.evaluate import make_policy
    from sim.policies.scripted import Straight, VRoute

    if kind == "v":
        return VRoute(width_m=value if value > 0 else None)  # 0: the default width
    if kind == "slow":
        class Slow(Straight):
            name = "slow"

            def act(self, obs, info):
                a = super().act(obs, info)
                a[0] = 2.0 * value - 1.0
                return a
        return Slow()
    return make_policy(kind)


def _run(spec: tuple[str, str, float, int]) -> tuple[str, str, float, int, int, int, float]:
    from sim.policies.evaluate import make_env, run_episode

    env_name, kind, value, seed = spec
    options = {}
    if kind == "offset":
        import numpy as np

        x, y, yaw = make_env(env_name).pose0
        options["start_pose"] = (float(x - value * np.sin(yaw)), float(y + value * np.cos(yaw)),
                                 float(np.degrees(yaw)))
        kind_p = "straight"
    else:
        kind_p = kind
    r = run_episode(make_env(env_name, **options), _policy(kind_p, value), seed, env_name)
    return env_name, kind, value, seed, r.n_reliable, r.n_covered, r.distance_m


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="warehouse")
    ap.add_argument("--seeds", default="0", help="comma-separated episode seeds")
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args(argv)
    seeds = [int(s) for s in a.seeds.split(",")]
    variants = ([(f"straight, lateral start offset {o:+.2f} m (left +)", "offset", o)
                 for o in (-0.6, -0.4, -0.2, -0.1, 0.0, 0.1, 0.2, 0.45, 0.6)]
                + [(f"V, swing width {w:.1f} m", "v", w) for w in (0.2, 0.4, 0.6)]
                + [("V, default width", "v", 0.0)]
                + [(f"straight at {f:.0%} of top speed", "slow", f) for f in (0.6, 0.8)]
                + [("planner", "planner", 0.0)])
    specs = [(a.env, k, v, s) for _, k, v in variants for s in seeds]
    with ProcessPoolExecutor(max(a.jobs, 1)) as ex:
        rows = list(ex.map(_run, specs))
    print(f"{'variant on ' + a.env:<48} {'reliable':>9} {'in CI':>6} {'metres':>7} "
          f"{'per m':>6}   (mean over seeds {a.seeds})")
    for i, (label, _, _) in enumerate(variants):
        rs = rows[i * len(seeds):(i + 1) * len(seeds)]
        n = sum(r[4] for r in rs) / len(rs)
        c = sum(r[5] for r in rs) / len(rs)
        d = sum(r[6] for r in rs) / len(rs)
        print(f"{label:<48} {n:9.1f} {c:6.1f} {d:7.2f} {n / max(d, 1e-9):6.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
