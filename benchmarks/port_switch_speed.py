"""The procedural vector env with its readers switching port at round ends against fixed
dwells, in the same process (interleaved rounds, CPU time).

    python benchmarks/port_switch_speed.py [--robots 64] [--steps 40] [--rounds 2]

Two `ProcgenVectorEnv`s of `--robots` robots (mixed core, 0.05 s decisions, driving straight
on), one whose scenes' readers have `reader.port_switch = "round_end"` (the default) and one
with "dwell" (`antenna_dwell_s`); both reset to the same seeds before every timed round.
Prints the CPU ms per robot-step of each round and the ratio of the fastest rounds (the
load average at the start and the end).
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

MODES = ("dwell", "round_end")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=64)
    ap.add_argument("--steps", type=int, default=40, help="timed steps per round")
    ap.add_argument("--rounds", type=int, default=2)
    a = ap.parse_args()
    import gymnasium as gym

    from sim.envs import PROCGEN_ID, register_envs
    from sim.envs.scene import EnvScene

    mode = ["round_end"]
    init = EnvScene.__init__

    def scene_init(self: EnvScene, cfg) -> None:  # type: ignore[no-untyped-def]
        init(self, cfg)  # then this benchmark's switching rule for its readers
        self.reader_cfg = self.reader_cfg.model_copy(update={"port_switch": mode[0]})

    EnvScene.__init__ = scene_init  # type: ignore[method-assign]
    register_envs()
    n = a.robots
    print("load average at start: {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))
    act = np.tile([1.0, 0.0], (n, 1))
    envs = {}
    for m in MODES:
        mode[0] = m
        env = gym.make_vec(PROCGEN_ID, num_envs=n, vectorization_mode="vector_entry_point",
                           decision_period_s=0.05).unwrapped
        env.reset(seed=10_000)
        for _ in range(20):  # warm-up (compiles, first solves), not timed
            env.step(act)
        envs[m] = env
    ms: dict[str, list[float]] = {m: [] for m in MODES}
    for r in range(a.rounds):
        for m, env in envs.items():
            mode[0] = m  # the scenes the resets build
            env.reset(seed=100 * r)
            for _ in range(5):
                env.step(act)
            c0 = time.process_time()
            for _ in range(a.steps):
                env.step(act)
            ms[m].append((time.process_time() - c0) / (a.steps * n) * 1e3)
    for m in MODES:
        print(f"{m:<10} CPU ms per robot-step: " + " ".join(f"{x:.4f}" for x in ms[m]))
    print(f"round_end / dwell (fastest rounds): {min(ms['round_end']) / min(ms['dwell']):.2f}x")
    print("load average at end: {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
