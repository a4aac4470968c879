"""The procedural vector env's readers in one mixed batch across layouts against each
layout's core running its own, in the same process (interleaved rounds, CPU time).

    python benchmarks/procgen_batch.py [--robots 64] [--steps 100] [--rounds 3]

Two `ProcgenVectorEnv`s of `--robots` robots (seeds 0.. pick the layouts: every robot on its
own), the second with `ProcgenCores.batch_readers = False` (each core's `ReaderBatch`, as
before the mixed batch; the same reads); both drive straight on at 0.05 s decisions, reset to
the same seeds before every timed round. Prints the CPU ms per robot-step of each round and
the ratio of the fastest rounds (the load average at the start and the end).
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=64)
    ap.add_argument("--steps", type=int, default=100, help="timed steps per round")
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()
    import gymnasium as gym

    from sim.envs import PROCGEN_ID, register_envs

    register_envs()
    n = a.robots
    print("load average at start: {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))
    act = np.tile([1.0, 0.0], (n, 1))
    envs = {}
    for batched in (True, False):
        env = gym.make_vec(PROCGEN_ID, num_envs=n, vectorization_mode="vector_entry_point",
                           decision_period_s=0.05).unwrapped
        env.core.batch_readers = batched
        env.reset(seed=10_000)
        for _ in range(40):  # warm-up (compiles, first solves), not timed
            env.step(act)
        envs[batched] = env
    ms: dict[bool, list[float]] = {True: [], False: []}
    for r in range(a.rounds):
        for batched, env in envs.items():
            env.reset(seed=100 * r)
            for _ in range(10):
                env.step(act)
            c0 = time.process_time()
            for _ in range(a.steps):
                env.step(act)
            ms[batched].append((time.process_time() - c0) / (a.steps * n) * 1e3)
    for batched in (True, False):
        label = "one mixed reader batch" if batched else "a reader batch per core"
        print(f"{label:<26} CPU ms per robot-step: "
              + " ".join(f"{x:.4f}" for x in ms[batched]))
    print(f"per-core / mixed (fastest rounds): {min(ms[False]) / min(ms[True]):.2f}x")
    print("load average at end: {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
