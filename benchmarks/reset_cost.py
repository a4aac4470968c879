"""What a reset onto a new procedural layout costs, the scene builders' array operations
against their per-item loops (``RELOCK_SCENE_BUILD=reference``), in the same process.

    python benchmarks/reset_cost.py [--robots 8] [--layouts 8] [--rounds 3] [--steps 60]

PPO's setting (`sim.policies.train_ppo`, ``--procs 2``: 8 robots of a
`sim.envs.procgen.ProcgenVectorEnv` per worker, 1 s env steps): every timed reset puts each
robot on a layout of the training range it has not seen (`--layouts` resets of `--robots`
new layouts per case and round; the cases alternate, round by round, each on seeds of its
own). A reset builds each layout's scene (`scenarios.procgen.layout`: the generator, its
pydantic validation and its check; the env's copy of the scenario; the MuJoCo world and the
lidar model; the observation lidar; the radio scene and the first reader) and starts the
robots' episodes. Printed: CPU ms per new layout of each round, the ratio of the fastest
rounds, and, with `--steps`, the CPU of a robot-step (the robots driving straight on, 1 s
steps) and each case's reset as a share of a robot-step at episodes of 180 env steps (60
decisions of 3 s). Before timing, both cases reset onto the same layouts with the same seed
and their first observations are compared (they must be equal). The 1-min load average at
the start and the end.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

CASES = {"loops": "reference", "arrays": ""}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=8)
    ap.add_argument("--layouts", type=int, default=8, help="timed resets per case and round")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=60,
                    help="timed 1 s steps for a robot-step's CPU (0: none)")
    a = ap.parse_args(argv)
    if a.robots < 1 or a.layouts < 1 or a.rounds < 1 or a.steps < 0:
        print("reset_cost: --robots, --layouts, --rounds >= 1, --steps >= 0", file=sys.stderr)
        return 2
    from sim.envs.procgen import TRAIN_LAYOUTS, ProcgenVectorEnv

    n = a.robots
    print("load average at start: {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))
    env = ProcgenVectorEnv(n, layout_seeds=TRAIN_LAYOUTS, decision_period_s=1.0)
    next_seed = [TRAIN_LAYOUTS[0] + 500_000]

    def fresh() -> list[int]:
        ks = list(range(next_seed[0], next_seed[0] + n))
        next_seed[0] += n
        return ks

    # the same layouts and seed in both cases: the same first observations
    ks = fresh()
    obs = {}
    for name, flag in CASES.items():  # each in an env of its own (no scene kept between)
        os.environ["RELOCK_SCENE_BUILD"] = flag
        e = ProcgenVectorEnv(n, layout_seeds=TRAIN_LAYOUTS, decision_period_s=1.0)
        obs[name] = e.reset(seed=7, options={"layout_seed": ks})[0]
        e.close()
    same = all(np.array_equal(obs["loops"], o) for o in obs.values())
    print(f"first observations on layouts {ks[0]}..{ks[-1]}, both cases: "
          f"{'equal' if same else 'DIFFERENT'}")
    if not same:
        return 1
    for flag in CASES.values():  # warm-up: each case's first resets, not timed
        os.environ["RELOCK_SCENE_BUILD"] = flag
        env.reset(seed=0, options={"layout_seed": fresh()})
    ms: dict[str, list[float]] = {k: [] for k in CASES}
    for _ in range(a.rounds):
        for name, flag in CASES.items():
            os.environ["RELOCK_SCENE_BUILD"] = flag
            seeds = [fresh() for _ in range(a.layouts)]
            c0 = time.process_time()
            for j, ks in enumerate(seeds):
                env.reset(seed=j, options={"layout_seed": ks})
            ms[name].append((time.process_time() - c0) / (a.layouts * n) * 1e3)
    os.environ.pop("RELOCK_SCENE_BUILD", None)
    for name in CASES:
        print(f"{name:<7} CPU ms per new layout: " + " ".join(f"{x:.1f}" for x in ms[name]))
    best = {k: min(v) for k, v in ms.items()}
    print(f"loops / arrays (fastest rounds): {best['loops'] / best['arrays']:.2f}x")
    if a.steps:
        env.reset(seed=1, options={"layout_seed": fresh()})
        act = np.tile([1.0, 0.0], (n, 1))
        for _ in range(5):
            env.step(act)
        c0 = time.process_time()
        for _ in range(a.steps):
            env.step(act)
        step_ms = (time.process_time() - c0) / (a.steps * n) * 1e3
        print(f"a robot-step (1 s, driving straight, steps 5..{5 + a.steps}): {step_ms:.2f} "
              "CPU ms; a reset per 180 robot-steps (60 decisions of 3 s) adds "
              + ", ".join(f"{k} {best[k] / 180:.3f} ms ({best[k] / 180 / step_ms:.1%})"
                          for k in CASES))
    print("load average at end: {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
