"""PPO example (stable-baselines3, torch on CPU): train a route policy for a few minutes.

    python -m sim.policies.train_ppo --minutes 5 --out policy.zip [--env lab] [--seed 0]
    testbed policies --scenario lab --ppo policy.zip

Needs the optional `rl` extra (`torch` CPU build and `stable-baselines3`). The policy is an
MLP on the env's flat observation; training stops after the wall-clock budget. `PPOPolicy`
wraps a saved model as a policy for `sim.policies.evaluate` (deterministic actions).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np


class PPOPolicy:
    """A trained stable-baselines3 PPO model as a route policy."""

    name = "ppo"

    def __init__(self, path: str | Path) -> None:
        try:
            from stable_baselines3 import PPO
        except ImportError as exc:
            raise ImportError("ppo policies need stable-baselines3 and torch (the 'rl' extra): "
                              "pip install torch stable-baselines3") from exc
        p = Path(path)
        if not p.exists():
            raise FileNotFoundError(f"ppo policy {p}: no such file")
        self.model = PPO.load(str(p), device="cpu")

    def reset(self, env: Any, info: dict[str, Any]) -> None:
        pass

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        a, _ = self.model.predict(np.asarray(obs, np.float32), deterministic=True)
        return np.asarray(a, np.float32)


def train(env_name: str, minutes: float, out: Path, seed: int = 0, n_envs: int = 1,
          **env_options: Any) -> dict[str, Any]:
    """Train PPO for `minutes` of wall clock on `env_name`; saves the model to `out`."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env

    from sim.policies.evaluate import make_env

    torch.set_num_threads(1)

    class _Deadline(BaseCallback):
        def __init__(self, seconds: float) -> None:
            super().__init__()
            self.t_end = time.perf_counter() + seconds

        def _on_step(self) -> bool:
            return time.perf_counter() < self.t_end

    venv = make_vec_env(lambda: make_env(env_name, **env_options), n_envs=n_envs, seed=seed)
    model = PPO("MlpPolicy", venv, n_steps=128, batch_size=64, n_epochs=5, learning_rate=3e-4,
                gamma=0.98, gae_lambda=0.95, ent_coef=0.005, seed=seed, device="cpu",
                verbose=0)
    t0 = time.perf_counter()
    model.learn(total_timesteps=10**9, callback=_Deadline(60.0 * minutes))
    out.parent.mkdir(parents=True, exist_ok=True)
    model.save(str(out))
    if out.suffix != ".zip" and Path(str(out) + ".zip").exists():
        Path(str(out) + ".zip").replace(out)
    return {"env": env_name, "timesteps": int(model.num_timesteps),
            "wall_s": time.perf_counter() - t0, "out": str(out)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim.policies.train_ppo",
                                 description="Train a PPO route policy on CPU for N minutes.")
    ap.add_argument("--minutes", type=float, default=5.0)
    ap.add_argument("--out", type=Path, default=Path("policy.zip"))
    ap.add_argument("--env", default="lab", help="env alias, registered id or scenario")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--budget", type=float, default=None, help="episode time budget [s]")
    a = ap.parse_args(sys.argv[1:] if argv is None else argv)
    if not a.minutes > 0:
        print("train_ppo: --minutes must be > 0", file=sys.stderr)
        return 2
    opts = {} if a.budget is None else {"time_budget_s": a.budget}
    try:
        res = train(a.env, a.minutes, a.out, seed=a.seed, **opts)
    except ImportError as exc:
        print(f"train_ppo: {exc}", file=sys.stderr)
        return 2
    print(f"trained PPO on {res['env']}: {res['timesteps']} env steps in {res['wall_s']:.0f} s; "
          f"wrote {res['out']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
