"""`NativeVecEnv`: a stable-baselines3 `VecEnv` over the native vector env, for PPO.

    venv = gymnasium.make_vec("relock/Lab-v1", num_envs=8,
                              vectorization_mode="vector_entry_point",
                              autoreset_mode=gymnasium.vector.AutoresetMode.SAME_STEP)
    sb3_env = NativeVecEnv(venv, primitives=DEFAULT_PRIMITIVES, turn=0.5, repeat=3)

Needs the optional `rl` extra (stable-baselines3), imported with this module; nothing imports
it but `sim.policies.train_ppo`'s vector path.

It is `train_ppo.make_train_env`'s env stack (route primitives, then the action repeat) for N
robots at once, so that robot i plays what `DummyVecEnv`'s env i plays with the same seed
(the native env's robot i is the single env seeded seed + i, as `VecEnv.seed` seeds env i):

- actions (N,) indices into `primitives` (`sim.envs.primitives.PRIMITIVES` names; the
  slalom's arc direction alternates at every env step and restarts with each episode), or
  with ``primitives=None`` the raw (v, ω) box (N, 2);
- each action is held for `repeat` env steps, rewards summed; a robot whose episode ends
  stops there (`RelockVectorEnv.step_robots` steps only the robots still in their
  decision), and the native env's SAME_STEP autoreset starts its next episode in that same
  step, so `step_wait` returns the new episode's first observation, done True and, as
  stable-baselines3 expects, ``infos[i]["terminal_observation"]`` (the ended episode's last
  observation) and ``"TimeLimit.truncated"`` (truncated by the time budget, not terminated);
- ``get_attr("env_steps")`` the env steps each robot has taken (`ActionRepeat.env_steps`);
  other attributes are the native vector env's, the same for every index.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import (
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)

from sim.envs.primitives import PRIMITIVES
from sim.envs.vector import RelockVectorEnv

__all__ = ["NativeVecEnv"]


class NativeVecEnv(VecEnv):
    """stable-baselines3's VecEnv API over a `RelockVectorEnv` with SAME_STEP autoreset
    (module docstring)."""

    def __init__(self, venv: gym.vector.VectorEnv[Any, Any, Any],
                 primitives: Sequence[str] | None, turn: float = 0.5, repeat: int = 1) -> None:
        u = venv.unwrapped
        if not isinstance(u, RelockVectorEnv):
            raise TypeError(f"{type(u).__name__}: expected a RelockVectorEnv (the relock ids' "
                            "vector entry point)")
        if u.autoreset_mode is not AutoresetMode.SAME_STEP:
            raise ValueError(f"NativeVecEnv: autoreset_mode {u.autoreset_mode.name}; needs "
                             "SAME_STEP (the terminal observations come from its step)")
        if isinstance(repeat, bool) or not isinstance(repeat, int) or repeat < 1:
            raise ValueError(f"NativeVecEnv repeat={repeat!r}: expected an integer >= 1")
        self.venv, self.vec = venv, u
        self.repeat = repeat
        self.turn = float(np.clip(turn, 0.0, 1.0))
        n = u.num_envs
        space: gym.Space[Any] = u.single_action_space
        self.primitives: tuple[str, ...] | None = None
        if primitives is not None:
            names = tuple(primitives)
            bad = [p for p in names if p not in PRIMITIVES]
            if bad or not names:
                raise ValueError(f"primitives {list(names)}: allowed {', '.join(PRIMITIVES)}")
            self.primitives = names
            space = gym.spaces.Discrete(len(names))
            kinds = {"straight": 0.0, "left": 1.0, "right": -1.0}
            #: per action index: speed command a0, arc sign, whether it is the slalom
            self._a0 = np.array([-1.0 if p == "stop" else 1.0 for p in names])
            self._w = np.array([kinds.get(p, 0.0) for p in names]) * self.turn
            self._slalom = np.array([p == "slalom" for p in names])
        self._sign = np.ones(n)  # each robot's next slalom arc direction
        self.env_steps = np.zeros(n, np.int64)
        self._actions: np.ndarray | None = None
        super().__init__(n, u.single_observation_space, space)

    # ------------------------------------------------------------------ actions
    def _commands(self, actions: np.ndarray, active: np.ndarray) -> np.ndarray:
        """(N, 2) float32 native actions of one env step; advances the active robots'
        slalom direction (`RoutePrimitives.action`'s)."""
        if self.primitives is None:
            return np.asarray(actions, np.float32).reshape(self.num_envs, 2)
        k = np.asarray(actions).reshape(-1).astype(np.int64)
        if k.shape != (self.num_envs,) or (k < 0).any() or (k >= self._a0.size).any():
            raise ValueError(f"NativeVecEnv actions {actions!r}: expected {self.num_envs} "
                             f"indices in 0..{self._a0.size - 1}")
        w = self._w[k].copy()
        sl = self._slalom[k]
        w[sl] = self._sign[sl] * self.turn
        flip = sl & active
        self._sign[flip] = -self._sign[flip]
        return np.column_stack([self._a0[k], w]).astype(np.float32)

    # ------------------------------------------------------------------ VecEnv API
    def reset(self) -> VecEnvObs:
        seeds: list[int | None] | None = list(self._seeds)
        if all(s is None for s in self._seeds):
            seeds = None
        opts = [o for o in self._options if o]
        if opts and any(o != opts[0] for o in opts[1:]) or 0 < len(opts) < self.num_envs:
            raise ValueError("NativeVecEnv.reset: per-env options differ; the native vector "
                             "env takes one options dict for all robots")
        obs, info = self.vec.reset(seed=seeds, options=opts[0] if opts else None)
        self._sign[:] = 1.0
        self.reset_infos = self._robot_infos(info, np.ones(self.num_envs, bool))
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        assert self._actions is not None, "step_async first"
        n = self.num_envs
        active = np.ones(n, bool)
        total = np.zeros(n)
        dones = np.zeros(n, bool)
        infos: list[dict[str, Any]] = [{} for _ in range(n)]
        obs = None
        for _ in range(self.repeat):
            cmd = self._commands(self._actions, active)
            obs, r, term, trunc, info = self.vec.step_robots(cmd, active)
            total[active] += r[active]
            self.env_steps[active] += 1
            ended = np.flatnonzero(active & (term | trunc))
            for i in ended.tolist():
                infos[i] = {"terminal_observation": info["final_obs"][i],
                            "TimeLimit.truncated": bool(trunc[i] and not term[i])}
                self.reset_infos[i] = self._robot_infos(info, np.eye(n, dtype=bool)[i])[i]
            if ended.size:
                dones[ended] = True
                active[ended] = False
                self._sign[ended] = 1.0  # the new episode's slalom starts left
            if not active.any():
                break
        assert obs is not None
        self._actions = None
        return obs, total.astype(np.float32), dones, infos

    @staticmethod
    def _robot_infos(info: dict[str, Any], mask: np.ndarray) -> list[dict[str, Any]]:
        """Per robot the native info's entries (of the robots in mask, else {})."""
        out: list[dict[str, Any]] = [{} for _ in range(mask.size)]
        for k, v in info.items():
            if k.startswith("_") or k in ("final_obs", "final_info"):
                continue
            have = info.get("_" + k, mask)
            for i in np.flatnonzero(mask & have).tolist():
                out[i][k] = v[i]
        return out

    def close(self) -> None:
        self.venv.close()

    def _indices(self, indices: VecEnvIndices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices) if isinstance(indices, Iterable) else [int(indices)]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        idx = self._indices(indices)
        if attr_name == "env_steps":
            return [int(self.env_steps[i]) for i in idx]
        return [getattr(self.vec, attr_name)] * len(idx)

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self.vec, attr_name, value)  # one env for every index

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        out = getattr(self.vec, method_name)(*method_args, **method_kwargs)
        return [out] * len(self._indices(indices))

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper[Any, Any, Any, Any]],
                       indices: VecEnvIndices = None) -> list[bool]:
        return [False] * len(self._indices(indices))  # robots are not gymnasium Envs

    def get_images(self) -> Sequence[np.ndarray | None]:
        frames = self.vec.render()
        return [None] * self.num_envs if frames is None else list(frames)
