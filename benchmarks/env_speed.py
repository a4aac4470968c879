"""Env steps per second of `RelockEnv`, as a ratio to gymnasium's `Ant-v5` in the same run.

    python benchmarks/env_speed.py [--steps N] [--ant-steps N] [--no-full] [--repeat N]

One core (BLAS/OpenMP threads pinned to 1 before numpy loads). Ant-v5 takes random actions
and resets on termination; RelockEnv is driven by the scripted `straight` route (along the
aisle, past the tags, no collision), resetting at the time budget or when every tag is
reliable. The env
defaults (four antennas, joint fusion, calibrated CI, a batched solve every 2 s) are the
first case; the others show what the estimator's cadence, CI and the step period cost. Reported:
steps/s (wall) and its ratio to Ant-v5, and simulated seconds per wall second and its ratio to
Ant-v5's (Ant-v5 simulates `env.unwrapped.dt` = 0.05 s per step; one RelockEnv step is one
decision period, 1 s of reading by default, so the two ratios differ by that factor).
Targets (issue 7): fast mode ≥ 0.5× Ant-v5 steps/s; full mode ≥ 100 steps/s.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import time  # noqa: E402


def ant_steps_per_s(n: int) -> tuple[float, float]:
    """(steps/s, simulated seconds per step) of gymnasium's Ant-v5 over n random steps."""
    import gymnasium as gym

    env = gym.make("Ant-v5")
    env.reset(seed=0)
    env.action_space.seed(0)
    t0 = time.perf_counter()
    for _ in range(n):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
    rate = n / (time.perf_counter() - t0)
    dt = float(env.unwrapped.dt)
    env.close()
    return rate, dt


def relock_steps_per_s(env_id: str, n: int, **options) -> tuple[float, float, int]:
    """(steps/s, simulated s per wall s, episodes) over n steps."""
    from sim.envs import ENV_SPECS
    from sim.envs.relock_env import RelockEnv
    from sim.policies.scripted import Straight

    env = RelockEnv(**{**ENV_SPECS[env_id], **options})
    policy = Straight()
    obs, info = env.reset(seed=1)  # warm-up (lazy imports, first solves), not timed
    policy.reset(env, info)
    for _ in range(15):
        obs, _, _, _, info = env.step(policy.act(obs, info))
    obs, info = env.reset(seed=0)
    policy.reset(env, info)
    episodes = 1
    sim_s = 0.0
    t0 = time.perf_counter()
    for _ in range(n):
        obs, _, term, trunc, info = env.step(policy.act(obs, info))
        sim_s += env.cfg.decision_period_s
        if term or trunc:
            obs, info = env.reset()
            policy.reset(env, info)
            episodes += 1
    wall = time.perf_counter() - t0
    return n / wall, sim_s / wall, episodes


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=180, help="RelockEnv steps per case")
    ap.add_argument("--ant-steps", type=int, default=3000)
    ap.add_argument("--no-full", action="store_true", help="skip the full-fidelity case")
    ap.add_argument("--repeat", type=int, default=1,
                    help="time every case this many times and keep the fastest (noisy machines)")
    a = ap.parse_args()
    ant, ant_dt = max(ant_steps_per_s(a.ant_steps) for _ in range(a.repeat))
    ant_rtf = ant * ant_dt
    print(f"{'Ant-v5 (gymnasium, MuJoCo)':<47} {ant:9.1f} steps/s   1.000x   "
          f"({ant_rtf:6.1f} sim-s per wall-s  1.000x; dt {ant_dt:g} s)")
    cases = [
        ("relock/Lab-v0", "fast", {}),
        ("relock/Lab-v0", "fast, solve every step", {"solve_period_s": 1.0}),
        ("relock/Lab-v0", "fast, plain CI (paper)", {"ci_method": "paper"}),
        ("relock/Lab-v0", "fast, 0.25 s decisions", {"decision_period_s": 0.25}),
        ("relock/Warehouse-v0", "fast", {}),
    ]
    if not a.no_full:
        cases.append(("relock/Lab-v0", "full (physics + KISS-ICP)", {"fidelity": "full"}))
    for env_id, label, opts in cases:
        rate, rtf, eps = max(relock_steps_per_s(env_id, a.steps, **opts)
                             for _ in range(a.repeat))
        print(f"{env_id:<20} {label:<26} {rate:9.1f} steps/s {rate / ant:7.3f}x   "
              f"({rtf:6.1f} sim-s per wall-s {rtf / ant_rtf:6.3f}x; {eps} episodes)")
    print("ratios: steps/s and simulated s per wall s, each relative to Ant-v5 in this run")
    print("targets: fast >= 0.5x Ant-v5 steps/s; full >= 100 steps/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
