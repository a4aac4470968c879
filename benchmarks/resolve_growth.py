"""The tracker's re-solve threshold (`EnvConfig.resolve_growth`) against its cost and the tags
it makes reliable, in one process (interleaved rounds, CPU time).

    python benchmarks/resolve_growth.py [--growth 0.15,0.3,0.6] [--rounds 2] [--steps 150]

PPO's setting (`sim.policies.train_ppo`, one process of ``--procs 2 --n-envs 16``): 8 robots
of the procedural vector env, 1 s decisions, layouts from the training range (each
autoreset a new layout), seeded varied actions (mostly forward, gentle turns), reset to
seed r in round r. A tag is re-solved once its reads grew by `resolve_growth` since its
last solve (default 0.15); a larger value solves less often, so the episodes change (not
exact). Prints, per round and value: the step's and `IncrementalLocator.update`'s CPU µs
per robot-step and the tags that became reliable; the load average at both ends.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--growth", default="0.15,0.3,0.6")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--steps", type=int, default=150)
    ap.add_argument("--robots", type=int, default=8)
    a = ap.parse_args()
    try:
        growths = [float(x) for x in a.growth.split(",") if x.strip()]
    except ValueError:
        growths = []
    if not growths or min(growths) < 0 or a.rounds < 1 or a.steps < 1 or a.robots < 1:
        print(f"resolve_growth: --growth {a.growth!r}: comma-separated numbers >= 0; "
              "--rounds, --steps, --robots >= 1", file=sys.stderr)
        return 2
    import gymnasium as gym

    from relock.tracker import IncrementalLocator
    from sim.envs import PROCGEN_V2_ID, register_envs
    from sim.envs.procgen import TRAIN_LAYOUTS

    spent = [0.0]
    update = IncrementalLocator.update

    def timed(self: Any, *args: Any, **kw: Any) -> Any:
        c = time.process_time()
        try:
            return update(self, *args, **kw)
        finally:
            spent[0] += time.process_time() - c

    IncrementalLocator.update = timed  # type: ignore[method-assign]
    register_envs()
    n = a.robots
    print("load average at start: {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))
    for r in range(a.rounds):
        for g in growths:
            env = gym.make_vec(PROCGEN_V2_ID, num_envs=n, vectorization_mode="vector_entry_point",
                               decision_period_s=1.0, resolve_growth=g,
                               layout_seeds=TRAIN_LAYOUTS)
            rng = np.random.default_rng(1)
            env.reset(seed=10_000)                 # warm-up (compiles), not timed
            for _ in range(10):
                env.step(np.tile([1.0, 0.0], (n, 1)))
            env.reset(seed=r)
            spent[0] = 0.0
            newly = 0
            c0 = time.process_time()
            for _ in range(a.steps):
                act = np.column_stack([rng.uniform(0.3, 1.0, n), rng.uniform(-0.3, 0.3, n)])
                _, _, _, _, info = env.step(act)
                newly += int(info["newly_reliable"].sum())
            c = time.process_time() - c0
            rs = a.steps * n
            print(f"round {r} resolve_growth {g}: step {c / rs * 1e6:.0f} us, tracker update "
                  f"{spent[0] / rs * 1e6:.0f} us per robot-step; tags made reliable {newly}",
                  flush=True)
            env.close()
    print("load average at end: {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
