"""Env steps per second of `RelockEnv` and `RelockVectorEnv`, as ratios to gymnasium's `Ant-v5`
in the same run.

    python benchmarks/env_speed.py [--sim-s S] [--vector N] [--vector-sim-s S] [--no-full]
                                   [--ant-steps N] [--repeat N] [--legacy] [--procgen] [--v4]

One core (BLAS/OpenMP threads pinned to 1 before numpy loads). Ant-v5 takes random actions
and resets on termination; it is timed again right before every case (interleaved), and each
case's ratio is to the Ant-v5 run just before it, so a load change between cases does not
bias a ratio; the load average is printed at the start and the end. Every case runs at
Ant-v5's control period (`decision_period_s` = Ant-v5's `env.unwrapped.dt`, measured:
0.05 s):
- single env, fast fidelity (Lab, Warehouse), driven by the scripted `straight` route
  (along the aisle, past the tags, no collision), `--sim-s` simulated seconds (default 180:
  one episode of the default budget);
- the vector env with `--vector` robots (default 64) on this one core (Lab, Warehouse), all
  driving straight on (action (1, 0)), seeds 0..N-1, `--vector-sim-s` simulated seconds per
  robot (default 60), autoreset on; steps/s counted over all robots;
- single env, full fidelity (MuJoCo physics + KISS-ICP lidar odometry), Lab.
- `--procgen`: the same single and vector cases on `relock/Procgen-v1` (seeds pick the
  layouts: the vector env's robots each drive their own layout).
- `--v4`: the v4 ids instead (`relock/Lab-v4`, `Warehouse-v4`, `Procgen-v4`: the reader
  switching port at round ends and tag-to-tag coupling, the envs policies are trained on).
Reported: steps/s (wall) and the ratio to Ant-v5's single-env steps/s, wall and CPU (process
time, steadier on a shared machine), and the CPU ratio with the estimator's basin check
(`relock.basin.basin_check`, timed by a wrapper: the episodes are unchanged) left out.
Targets (issue 20): single fast >= 1x Ant-v5; vector >= 10x Ant-v5 (over all robots);
full >= 500 steps/s. `--legacy` adds the 1 s decision cases of issue 7.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import time  # noqa: E402

from sim.envs import LAB_ID, LAB_V4_ID, PROCGEN_ID, PROCGEN_V4_ID, WAREHOUSE_ID, WAREHOUSE_V4_ID  # noqa: E402


class Rate:
    """Steps over a timed stretch: wall and CPU (process) seconds, and the CPU seconds spent
    in the basin check meanwhile."""

    def __init__(self) -> None:
        self.steps = 0
        self.wall_s = self.cpu_s = self.basin_s = 0.0
        self._b0 = 0.0

    def start(self) -> None:
        self._b0 = BASIN_CPU_S[0]
        self._c0, self._w0 = time.process_time(), time.perf_counter()

    def stop(self, steps: int) -> Rate:
        self.cpu_s = time.process_time() - self._c0
        self.wall_s = time.perf_counter() - self._w0
        self.basin_s = BASIN_CPU_S[0] - self._b0
        self.steps = steps
        return self

    @property
    def wall(self) -> float:
        return self.steps / self.wall_s

    @property
    def cpu(self) -> float:
        return self.steps / self.cpu_s

    @property
    def cpu_no_basin(self) -> float:
        return self.steps / max(self.cpu_s - self.basin_s, 1e-9)


#: CPU seconds spent in `relock.basin.basin_check` so far (`time_basin_check`)
BASIN_CPU_S = [0.0]


def time_basin_check() -> None:
    """Count the CPU time of every `relock.basin.basin_check` call in `BASIN_CPU_S` (a
    wrapper: the same results)."""
    import relock.basin as basin

    inner = basin.basin_check

    def timed(*args, **kwargs):  # type: ignore[no-untyped-def]
        c0 = time.process_time()
        try:
            return inner(*args, **kwargs)
        finally:
            BASIN_CPU_S[0] += time.process_time() - c0

    basin.basin_check = timed  # type: ignore[assignment]


def ant_steps_per_s(n: int) -> tuple[Rate, float]:
    """(rates, simulated seconds per step) of gymnasium's Ant-v5 over n random steps."""
    import gymnasium as gym

    env = gym.make("Ant-v5")
    env.reset(seed=0)
    env.action_space.seed(0)
    rate = Rate()
    rate.start()
    for _ in range(n):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
    rate.stop(n)
    dt = float(env.unwrapped.dt)
    env.close()
    return rate, dt


def relock_steps_per_s(env_id: str, sim_s: float, steps: int | None = None,
                       **options) -> tuple[Rate, int]:
    """(rates, episodes) of one env over `sim_s` simulated seconds (or `steps` steps)."""
    import gymnasium as gym

    from sim.envs import register_envs
    from sim.policies.scripted import Straight

    register_envs()
    env = gym.make(env_id, **options).unwrapped
    dt = float(env.cfg.decision_period_s)
    n = steps if steps is not None else max(int(round(sim_s / dt)), 1)
    policy = Straight()
    obs, info = env.reset(seed=1)  # warm-up (lazy imports, first solves), not timed
    policy.reset(env, info)
    for _ in range(max(int(round(15.0 / dt)), 15)):
        obs, _, _, _, info = env.step(policy.act(obs, info))
    obs, info = env.reset(seed=0)
    policy.reset(env, info)
    episodes = 1
    rate = Rate()
    rate.start()
    for i in range(n):
        obs, _, term, trunc, info = env.step(policy.act(obs, info))
        if (term or trunc) and i < n - 1:
            obs, info = env.reset()
            policy.reset(env, info)
            episodes += 1
    return rate.stop(n), episodes


def vector_steps_per_s(env_id: str, num_envs: int, sim_s: float, **options
                       ) -> tuple[Rate, int]:
    """(robot-step rates over all robots, episodes ended) of the vector env over `sim_s`
    simulated seconds per robot."""
    import gymnasium as gym
    import numpy as np

    from sim.envs import register_envs

    register_envs()
    env = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point",
                       **options).unwrapped
    dt = float(env.cfg.decision_period_s)
    act = np.tile([1.0, 0.0], (num_envs, 1))
    env.reset(seed=10_000)  # warm-up (lazy imports, first batched solves), not timed
    for _ in range(max(int(round(5.0 / dt)), 5)):
        env.step(act)
    env.reset(seed=0)
    n = max(int(round(sim_s / dt)), 1)
    ended = 0
    rate = Rate()
    rate.start()
    for _ in range(n):
        _, _, term, trunc, _ = env.step(act)
        ended += int(np.count_nonzero(term | trunc))
    return rate.stop(n * num_envs), ended


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim-s", type=float, default=180.0,
                    help="simulated seconds per single-env case (default: one 180 s episode)")
    ap.add_argument("--steps", type=int, default=None,
                    help="steps per single-env case instead of --sim-s")
    ap.add_argument("--vector", type=int, default=64, help="robots of the vector env cases")
    ap.add_argument("--vector-sim-s", type=float, default=60.0,
                    help="simulated seconds per robot of the vector env cases")
    ap.add_argument("--ant-steps", type=int, default=3000)
    ap.add_argument("--no-full", action="store_true", help="skip the full-fidelity case")
    ap.add_argument("--legacy", action="store_true",
                    help="also the 1 s decision cases (issue 7)")
    ap.add_argument("--repeat", type=int, default=1,
                    help="time every case this many times and keep the fastest (noisy machines)")
    ap.add_argument("--procgen", action="store_true",
                    help="also the single and vector cases on relock/Procgen-v1")
    ap.add_argument("--v4", action="store_true",
                    help="the v4 envs (round-end port switching, tag coupling)")
    ap.add_argument("--only", choices=("single", "vector", "full"), default=None,
                    help="run only these cases")
    a = ap.parse_args()
    time_basin_check()
    load0 = os.getloadavg()
    print(f"load average at start: {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f} "
          f"({os.cpu_count()} cores)")
    _, ant_dt = ant_steps_per_s(200)
    eq = {"decision_period_s": ant_dt}
    at = f"@ dt {ant_dt:g} s"
    full = {"fidelity": "full"}
    # (label, run (-> (steps/s, episodes)), target: None, "fast", "vector" or "full")
    cases: list[tuple[str, object, str | None]] = []
    if a.legacy:
        for env_id, label, opts in [(LAB_ID, "fast, 1 s decisions", {}),
                                    (LAB_ID, "fast, solve every step", {"solve_period_s": 1.0}),
                                    (LAB_ID, "fast, plain CI (paper)", {"ci_method": "paper"}),
                                    (WAREHOUSE_ID, "fast, 1 s decisions", {})]:
            cases.append((f"{env_id} {label}",
                          lambda e=env_id, o=opts: relock_steps_per_s(e, a.sim_s, a.steps, **o),
                          None))
    lab, wh, pg = (LAB_V4_ID, WAREHOUSE_V4_ID, PROCGEN_V4_ID) if a.v4 else (
        LAB_ID, WAREHOUSE_ID, PROCGEN_ID)
    ids = (lab, wh, pg) if a.procgen else (lab, wh)
    for env_id in ids if a.only in (None, "single") else ():
        cases.append((f"{env_id} single, fast {at}",
                      lambda e=env_id: relock_steps_per_s(e, a.sim_s, a.steps, **eq), "fast"))
    for env_id in ids if a.only in (None, "vector") else ():
        cases.append((f"{env_id} vector x{a.vector}, fast {at}",
                      lambda e=env_id: vector_steps_per_s(e, a.vector, a.vector_sim_s, **eq),
                      "vector"))
    if not a.no_full and a.only in (None, "full"):
        cases.append((f"{lab} single, full {at}",
                      lambda: relock_steps_per_s(lab, a.sim_s, a.steps, **full, **eq),
                      "full"))
    met = []
    print(f"{'case':<48} {'steps/s':>9} {'Ant-v5/s':>9} {'wall':>7} {'CPU':>7} "
          f"{'CPU-basin':>9} {'ms CPU':>7}")
    for label, run, target in cases:
        best = None
        for _ in range(a.repeat):
            ant, _ = ant_steps_per_s(a.ant_steps)  # interleaved: the baseline of this case
            rate, eps = run()  # type: ignore[operator]
            if best is None or rate.cpu / ant.cpu > best[0].cpu / best[1].cpu:
                best = (rate, ant, eps)
        assert best is not None
        rate, ant, eps = best
        mark = ""
        if target is not None:
            ok = {"fast": rate.wall >= ant.wall, "vector": rate.wall >= 10.0 * ant.wall,
                  "full": rate.wall >= 500.0}[target]
            met.append(ok)
            mark = "  target " + ("met" if ok else "MISSED")
        print(f"{label:<48} {rate.wall:9.1f} {ant.wall:9.1f} {rate.wall / ant.wall:6.3f}x "
              f"{rate.cpu / ant.cpu:6.3f}x {rate.cpu_no_basin / ant.cpu:8.3f}x "
              f"{1e3 / rate.cpu:7.4f}  ({eps} episodes){mark}", flush=True)
    load1 = os.getloadavg()
    print(f"load average at end: {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f}")
    print("ratios: steps/s (vector: over all robots) / Ant-v5 single-env steps/s, Ant-v5 timed "
          "right before each case; wall, CPU (process time), CPU without the basin check's; "
          "ms CPU: per (robot-)step")
    print(f"targets (issue 20, '{at}'): single fast >= 1x Ant-v5; vector >= 10x Ant-v5; "
          "full >= 500 steps/s")
    print(f"targets met: {sum(met)}/{len(met)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
