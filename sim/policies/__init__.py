"""Route policies for `RelockEnv` and their side-by-side evaluation (`testbed policies`).

A policy has `name`, `reset(env, info)` and `act(obs, info) -> action` (the env's normalised
(v, ω) Box). Built-ins: scripted `straight`, `v`, `s`, `lawnmower` and the lidar face
follower `face` (`sim.policies.scripted`), the information-driven `planner`
(`sim.policies.planner`), and `ppo` when a trained stable-baselines3 policy is given
(`sim.policies.train_ppo`; its actions may be the lanes of `sim.policies.lanes`).
"""

from __future__ import annotations

from typing import Any

from sim.policies.evaluate import (
    ENV_ALIASES,
    EpisodeResult,
    PolicyError,
    cli_main,
    evaluate,
    make_env,
    make_policy,
    run_episode,
)

POLICIES = ("straight", "v", "s", "lawnmower", "planner", "face")

__all__ = [
    "ENV_ALIASES",
    "POLICIES",
    "EpisodeResult",
    "PolicyError",
    "cli_main",
    "evaluate",
    "make_env",
    "make_policy",
    "run_episode",
]


def __getattr__(name: str) -> Any:
    if name == "InfoPlanner":  # lazily: `import sim` stays light for gymnasium.make
        from sim.policies.planner import InfoPlanner

        return InfoPlanner
    raise AttributeError(f"module 'sim.policies' has no attribute {name!r}")
