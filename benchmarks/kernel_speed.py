"""What each group of compiled kernels removes from an env step, as ratios to Ant-v5.

    python benchmarks/kernel_speed.py [--sim-s 60] [--rounds 3] [--env lab|warehouse|both]
                                      [--vector N]

One core (BLAS threads pinned to 1). Fast fidelity at Ant-v5's control period
(``decision_period_s`` = Ant-v5's ``dt``, 0.05 s), the scripted ``straight`` route, the same
seeds in every case; every round runs Ant-v5 (random actions) and then every case once, so
A and B interleave. The kernel groups are switched by replacing each module's
``use_numba`` (how the env's parts pick their backend) before the env is built:

- estimator: ``relock.kernels`` (LM loop, initial point, refinement, covariance,
  autocorrelation and path-shape sums, the basin check's profile, the in-front test, the
  tracker's bookkeeping);
- reader: ``sim.radio.kernels`` (the Gen2 MAC walk, every reader's in one call in the
  vector env; the report's gather and link budget; the diffuse clutter term; the segment
  walk through the radio boxes);
- env: ``sim.envs.kernels`` (antenna poses along the track, the observation's lidar rays,
  sectors and assembly, the kinematic motion step).

Cases are cumulative: numpy, + estimator, + reader, + env (= everything compiled).
Reported per case, best of the rounds: CPU (process) time per step and steps/s as a ratio
to Ant-v5's CPU steps/s in the same run (less sensitive to other processes on a shared
machine than wall time, also printed), and the share of the numpy step each group removed.
Target (issue 20): fast >= 1x Ant-v5 steps/s.

``--vector N``: the same cases on the native vector env with N robots (``gymnasium.make_vec``'s
vector entry point, every robot driving straight on, action (1, 0), seeds 0..N-1, autoreset);
steps/s are counted over all robots (issue 20's target: >= 10x Ant-v5's single-env steps/s).
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import importlib  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import relock.backend as backend  # noqa: E402
from sim.envs import ENV_SPECS, LAB_ID, WAREHOUSE_ID  # noqa: E402

GROUPS = {
    "estimator": ("relock.solver", "relock.fit", "relock.initial", "relock.autocorrelation",
                  "relock.tracker", "relock.basin", "relock.problems"),
    "reader": ("sim.radio.gen2", "sim.radio.reader"),
    "env": ("sim.envs.sensing", "sim.envs.observation", "sim.envs.motion"),
}
CASES = (("numpy", ()), ("+ estimator", ("estimator",)),
         ("+ reader", ("estimator", "reader")), ("+ env (all)", tuple(GROUPS)))


def _numpy_only(_backend: str) -> bool:
    return False


def set_groups(on: tuple[str, ...]) -> None:
    """Compiled kernels for the groups ``on``, numpy for the others (envs built after)."""
    for group, modules in GROUPS.items():
        for name in modules:
            mod = importlib.import_module(name)
            mod.use_numba = backend.use_numba if group in on else _numpy_only  # type: ignore


def ant(n: int) -> tuple[float, float, float]:
    """(CPU steps/s, wall steps/s, dt [s]) of Ant-v5 over n random steps."""
    import gymnasium as gym

    env = gym.make("Ant-v5")
    env.reset(seed=0)
    env.action_space.seed(0)
    c0, w0 = time.process_time(), time.perf_counter()
    for _ in range(n):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    dt = float(env.unwrapped.dt)
    env.close()
    return n / cpu, n / wall, dt


def relock(env_id: str, sim_s: float, dt: float) -> tuple[float, float]:
    """(CPU steps/s, wall steps/s) of the straight route over sim_s simulated seconds, after
    a warm-up episode (first solves, kernels loaded)."""
    from sim.envs.relock_env import RelockEnv
    from sim.policies.scripted import Straight

    env = RelockEnv(**{**ENV_SPECS[env_id], "decision_period_s": dt})
    policy = Straight()
    obs, info = env.reset(seed=1)
    policy.reset(env, info)
    for _ in range(int(round(15.0 / dt))):
        obs, _, _, _, info = env.step(policy.act(obs, info))
    obs, info = env.reset(seed=0)
    policy.reset(env, info)
    n = max(int(round(sim_s / dt)), 1)
    c0, w0 = time.process_time(), time.perf_counter()
    for i in range(n):
        obs, _, term, trunc, info = env.step(policy.act(obs, info))
        if (term or trunc) and i < n - 1:
            obs, info = env.reset()
            policy.reset(env, info)
    return n / (time.process_time() - c0), n / (time.perf_counter() - w0)


def relock_vector(env_id: str, sim_s: float, dt: float, n: int) -> tuple[float, float]:
    """(CPU, wall) robot-steps/s of the vector env with n robots driving straight on over
    sim_s simulated seconds per robot, after 5 s of warm-up."""
    import gymnasium as gym
    import numpy as np

    envs = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point",
                        decision_period_s=dt)
    envs.reset(seed=0)
    a = np.tile(np.array([1.0, 0.0], np.float32), (n, 1))
    for _ in range(int(round(5.0 / dt))):
        envs.step(a)
    steps = max(int(round(sim_s / dt)), 1)
    c0, w0 = time.process_time(), time.perf_counter()
    for _ in range(steps):
        envs.step(a)
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    envs.close()
    return steps * n / cpu, steps * n / wall


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim-s", type=float, default=60.0, help="simulated seconds per case")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds (best kept)")
    ap.add_argument("--ant-steps", type=int, default=3000)
    ap.add_argument("--env", choices=("lab", "warehouse", "both"), default="both")
    ap.add_argument("--vector", type=int, default=0, metavar="N",
                    help="the vector env with N robots instead of the single env")
    a = ap.parse_args()
    if a.vector < 0:
        print(f"kernel_speed: --vector {a.vector}: expected a robot count >= 1 (0: the "
              "single env)", file=sys.stderr)
        return 2
    if not backend.numba_available():
        print("kernel_speed: numba is not installed; only the numpy case can run")
        return 2
    envs = {"lab": (LAB_ID,), "warehouse": (WAREHOUSE_ID,), "both": (LAB_ID, WAREHOUSE_ID)}
    best: dict[tuple[str, str], tuple[float, float]] = {}
    ant_best = (0.0, 0.0)
    loads = []
    for r in range(a.rounds):
        a_cpu, a_wall, dt = ant(a.ant_steps)
        ant_best = (max(ant_best[0], a_cpu), max(ant_best[1], a_wall))
        for env_id in envs[a.env]:
            for label, on in CASES:
                set_groups(on)
                cpu, wall = relock_vector(env_id, a.sim_s, dt, a.vector) if a.vector > 0 \
                    else relock(env_id, a.sim_s, dt)
                key = (env_id, label)
                old = best.get(key, (0.0, 0.0))
                # ratios to this round's Ant-v5 (interleaved), best over rounds
                best[key] = (max(old[0], cpu / a_cpu), max(old[1], wall / a_wall))
                loads.append(os.getloadavg()[0])
                print(f"round {r}: {env_id:<20} {label:<12} {cpu:7.0f} CPU steps/s "
                      f"{cpu / a_cpu:6.3f}x   wall {wall:7.0f} steps/s {wall / a_wall:6.3f}x  "
                      f"(Ant-v5 {a_cpu:.0f} CPU / {a_wall:.0f} wall steps/s)", flush=True)
    set_groups(tuple(GROUPS))
    print(f"\nAnt-v5 at dt {dt:g} s: best {ant_best[0]:.0f} CPU steps/s, {ant_best[1]:.0f} "
          f"wall steps/s; load average {min(loads):.1f}-{max(loads):.1f} on "
          f"{os.cpu_count()} cores")
    for env_id in envs[a.env]:
        base = 1.0 / (best[(env_id, "numpy")][0] * ant_best[0])       # s per step, numpy
        prev = base
        for label, _ in CASES:
            ratio, wall_ratio = best[(env_id, label)]
            step = 1.0 / (ratio * ant_best[0])
            print(f"{env_id:<20} {label:<12} {ratio:6.3f}x Ant-v5 (CPU; wall "
                  f"{wall_ratio:.3f}x)  {step * 1e3:6.3f} ms CPU per step  removed "
                  f"{100 * (prev - step) / base:5.1f} % of the numpy step")
            prev = step
    if a.vector > 0:
        print(f"vector env x{a.vector}: steps over all robots; target (issue 20): >= 10x "
              "Ant-v5's single-env steps/s")
    else:
        print("target (issue 20): fast >= 1x Ant-v5 steps/s at its control period")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
