"""PPO example (stable-baselines3, torch on CPU): train a route policy for a few minutes.

    python -m sim.policies.train_ppo --minutes 5 --out policy.zip [--env lab] [--seed 0]
                                     [--vector --n-envs 16]
    testbed policies --scenario lab --ppo policy.zip

Needs the optional `rl` extra (`torch` CPU build and `stable-baselines3`). What makes a few
minutes of CPU (~100 episodes of 180 steps) enough:

- actions: the discrete route primitives (`sim.envs.RoutePrimitives`; straight, arc left,
  arc right and slalom — not stop, see `DEFAULT_PRIMITIVES`) held for `repeat` env steps
  each (one decision per 3 s by default), instead of the raw (v, ω) box, whose initial
  Gaussian policy wanders into the furniture within two metres (`--continuous` keeps it);
- `VecNormalize` on observations and rewards (the reward mixes unit tag rewards with the
  −25 collision penalty); the observation statistics are saved beside the model
  (`<out>.meta.json`) and applied again by `PPOPolicy`;
- short rollouts (4 envs × 64 decisions) so that a 5-minute run gets ~25 updates, and
  γ = 0.97 per decision (a ~100 s horizon, the time a tag takes to become reliable);
- `--vector`: the envs are the robots of the native vector env, stepped together
  (`sim.policies.sb3_vec.NativeVecEnv`, its SAME_STEP autoreset giving stable-baselines3
  its terminal observations), the same episodes as the `DummyVecEnv` of single envs.

The env itself keeps its defaults (reward weights may be passed as options, e.g.
``train(..., reward={"collision": 50.0})``). Training stops after the wall-clock budget.
`PPOPolicy` wraps a saved model as a policy for `sim.policies.evaluate` (deterministic).
"""

from __future__ import annotations

import argparse
import io
import json
import sys
import time
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from sim.envs.primitives import PRIMITIVES, RoutePrimitives
from sim.outputs.outdir import (
    OutputError,
    atomic_path,
    atomic_write_text,
    check_output_file,
    exit_status,
    handle_signals,
)
from sim.policies.base import Env, Info
from sim.policies.env_factory import ENV_ALIASES, PolicyError, make_env

#: route primitives the policy chooses from (`sim.envs.primitives.PRIMITIVES`); "stop" is
#: left out: the reward never pays for standing still, and an undertrained policy parks.
DEFAULT_PRIMITIVES: tuple[str, ...] = ("straight", "left", "right", "slalom")

#: PPO settings of the example (per decision, i.e. per `repeat` env steps)
PPO_KW: dict[str, Any] = {"n_steps": 64, "batch_size": 64, "n_epochs": 10,
                          "learning_rate": 3e-4, "gamma": 0.97, "gae_lambda": 0.95,
                          "clip_range": 0.2, "ent_coef": 0.01}


def meta_path(model_path: str | Path) -> Path:
    """The sidecar `<stem>.meta.json` of a saved model (action mapping, observation stats)."""
    p = Path(model_path)
    return p.with_name(p.stem + ".meta.json") if p.suffix == ".zip" else \
        p.with_name(p.name + ".meta.json")


class ActionRepeat(gym.Wrapper[np.ndarray, Any, np.ndarray, Any]):
    """Hold each action for `repeat` env steps (rewards summed; stops at the episode's end);
    counts the env steps in `env_steps`."""

    def __init__(self, env: gym.Env[np.ndarray, Any], repeat: int = 1) -> None:
        super().__init__(env)
        self.repeat = int(repeat)
        self.env_steps = 0

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, Info]:
        total = 0.0
        for _ in range(self.repeat):
            obs, r, term, trunc, info = self.env.step(action)
            self.env_steps += 1
            total += float(r)
            if term or trunc:
                break
        return obs, total, term, trunc, info


class PrimitiveSubset(gym.ActionWrapper[np.ndarray, np.int64, np.int64]):
    """`Discrete(len(names))` over a subset of the route primitives (`PRIMITIVES` names)."""

    def __init__(self, env: gym.Env[np.ndarray, np.int64], names: tuple[str, ...]) -> None:
        super().__init__(env)
        bad = [n for n in names if n not in PRIMITIVES]
        if bad or not names:
            raise ValueError(f"primitives {list(names)}: allowed {', '.join(PRIMITIVES)}")
        self.index = [PRIMITIVES.index(n) for n in names]
        self.action_space = gym.spaces.Discrete(len(names))

    def action(self, action: int | np.integer) -> np.int64:
        return np.int64(self.index[int(action)])


def make_train_env(env_name: str, primitives: tuple[str, ...] | None = DEFAULT_PRIMITIVES,
                   turn: float = 0.5, repeat: int = 3, **env_options: Any) -> ActionRepeat:
    """The training env: `make_env` → route primitives (None: the raw (v, ω) box) → action
    repeat."""
    env: gym.Env[np.ndarray, Any] = make_env(env_name, **env_options)
    if primitives is not None:
        env = PrimitiveSubset(RoutePrimitives(env, turn=turn), tuple(primitives))
    return ActionRepeat(env, repeat)


#: Entries of a stable-baselines3 zip's `data` that it stores pickled (cloudpickle), and what
#: `PPOPolicy` puts in their place instead of unpickling them: a policy file from elsewhere
#: could otherwise run any code when it is loaded. The weights (`*.pth`) are read by torch
#: with `weights_only=True`. A file with any other pickled entry is refused.
_REPLACED_ON_LOAD = ("policy_class", "observation_space", "action_space", "lr_schedule",
                     "clip_range", "rollout_buffer_class", "_last_obs", "_last_episode_starts",
                     "_last_original_obs", "ep_info_buffer", "ep_success_buffer")


def _safe_objects(path: Path, error: type[Exception]) -> dict[str, Any]:
    """`custom_objects` for `PPO.load` that replace every pickled entry of the file's `data`
    (spaces from the weights' shapes), so that loading unpickles nothing."""
    # torch and stable-baselines3 (the optional `rl` extra, ~2 s) only when a policy loads
    import torch
    from stable_baselines3.common.buffers import RolloutBuffer
    from stable_baselines3.common.policies import ActorCriticPolicy

    try:
        with zipfile.ZipFile(path) as z:
            data = json.loads(z.read("data"))
            weights = torch.load(io.BytesIO(z.read("policy.pth")), weights_only=True)
    except (OSError, KeyError, ValueError, RuntimeError, zipfile.BadZipFile) as exc:
        raise error(f"ppo policy {path}: not a stable-baselines3 PPO file ({exc})") from None
    pickled = sorted(k for k, v in data.items() if isinstance(v, dict) and ":serialized:" in v)
    other = [k for k in pickled if k not in _REPLACED_ON_LOAD]
    if other:
        raise error(f"ppo policy {path}: holds pickled entries {other} that loading would "
                    "execute; refused (only the standard PPO entries are replaced safely)")
    try:
        n_obs = int(weights["mlp_extractor.policy_net.0.weight"].shape[1])
        n_act = int(weights["action_net.weight"].shape[0])
    except (KeyError, IndexError) as exc:
        raise error(f"ppo policy {path}: not an MlpPolicy's weights ({exc})") from None
    # a Gaussian (box) policy carries its log std; a categorical (primitives) one does not
    action_space: gym.Space[Any] = (gym.spaces.Box(-1.0, 1.0, (n_act,), np.float32)
                                    if "log_std" in weights else gym.spaces.Discrete(n_act))
    return {"policy_class": ActorCriticPolicy,
            "observation_space": gym.spaces.Box(-1.0, 1.0, (n_obs,), np.float32),
            "action_space": action_space, "lr_schedule": lambda _: 0.0,
            "clip_range": lambda _: 0.2, "rollout_buffer_class": RolloutBuffer,
            "_last_obs": None, "_last_episode_starts": None, "_last_original_obs": None,
            "ep_info_buffer": None, "ep_success_buffer": None}


class PPOPolicy:
    """A trained stable-baselines3 PPO model as a route policy (deterministic actions).

    Reads the sidecar `<stem>.meta.json` when present (route primitives, action repeat,
    observation normalisation); without it the model acts on the raw (v, ω) box.
    """

    name = "ppo"

    def __init__(self, path: str | Path) -> None:
        try:  # the optional `rl` extra, only when a PPO policy is asked for
            from stable_baselines3 import PPO
        except ImportError as exc:
            raise ImportError("ppo policies need stable-baselines3 and torch (the 'rl' extra): "
                              "pip install torch stable-baselines3") from exc
        p = Path(path)
        if not p.exists():
            raise FileNotFoundError(f"ppo policy {p}: no such file")
        mp = meta_path(p)
        self.meta: dict[str, Any] = json.loads(mp.read_text()) if mp.exists() else {}
        self.model = PPO.load(str(p), device="cpu",
                              custom_objects=_safe_objects(p, PolicyError))
        norm = self.meta.get("obs_norm")
        if norm is not None:
            self._mean = np.asarray(norm["mean"], np.float64)
            self._std = np.sqrt(np.asarray(norm["var"], np.float64) + float(norm["epsilon"]))
            self._clip = float(norm["clip"])
        prims = self.meta.get("primitives")
        self.primitives: tuple[str, ...] | None = None if prims is None else tuple(prims)
        if self.primitives is None and isinstance(self.model.action_space, gym.spaces.Discrete):
            raise PolicyError(f"ppo policy {p}: a discrete (route primitive) model needs its "
                              f"sidecar {mp}, which is missing or names no primitives")
        self.repeat = int(self.meta.get("repeat", 1))
        self._k = 0
        self._held: np.ndarray | None = None  # the model's last action
        #: the primitives' (v, ω) actions and the model's subset of them (None: a Box model)
        self._routes: RoutePrimitives | None = None
        self._prim: PrimitiveSubset | None = None

    def reset(self, env: Env, info: Info) -> None:
        self._k = 0
        self._held = None
        if self.primitives is not None:
            self._routes = RoutePrimitives(env, turn=float(self.meta["turn"]))
            self._prim = PrimitiveSubset(self._routes, self.primitives)

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        """The observation as the model saw it in training (VecNormalize statistics)."""
        o = np.asarray(obs, np.float64)
        if self.meta.get("obs_norm") is not None:
            o = np.clip((o - self._mean) / self._std, -self._clip, self._clip)
        return o.astype(np.float32)

    def act(self, obs: np.ndarray, info: Info) -> np.ndarray:
        if self._held is None or self._k % self.repeat == 0:
            held, _ = self.model.predict(self.normalize(obs), deterministic=True)
            self._held = np.asarray(held)
        self._k += 1
        if self._prim is not None and self._routes is not None:
            k = self._prim.action(int(self._held.reshape(())))
            return self._routes.action(k)
        return np.asarray(self._held, np.float32)


def make_native_vec_env(env_name: str, n_envs: int,
                        primitives: tuple[str, ...] | None = DEFAULT_PRIMITIVES,
                        turn: float = 0.5, repeat: int = 3, **env_options: Any) -> Any:
    """`make_train_env`'s stack for `n_envs` robots of the native vector env
    (`gymnasium.make_vec(..., vectorization_mode="vector_entry_point")`, SAME_STEP
    autoreset) as a stable-baselines3 VecEnv (`sim.policies.sb3_vec.NativeVecEnv`).
    `env_name`: an alias or a registered relock id (ValueError otherwise)."""
    # stable-baselines3 (the optional `rl` extra) only when training
    from gymnasium.vector import AutoresetMode

    from sim.envs import ENV_SPECS
    from sim.policies.sb3_vec import NativeVecEnv

    env_id = ENV_ALIASES.get(env_name, env_name)
    if env_id not in ENV_SPECS:
        raise ValueError(f"env {env_name!r}: the native vector env needs one of "
                         f"{', '.join([*ENV_ALIASES, *ENV_SPECS])} (else train without "
                         "--vector)")
    venv = gym.make_vec(env_id, num_envs=n_envs, vectorization_mode="vector_entry_point",
                        autoreset_mode=AutoresetMode.SAME_STEP, **env_options)
    return NativeVecEnv(venv, primitives, turn=turn, repeat=repeat)


def train(env_name: str, minutes: float, out: Path, seed: int = 0, n_envs: int = 4,
          primitives: tuple[str, ...] | None = DEFAULT_PRIMITIVES, turn: float = 0.5,
          repeat: int = 3,
          max_steps: int | None = None, ppo_kw: dict[str, Any] | None = None,
          verbose: int = 0, vector: bool = False, **env_options: Any) -> dict[str, Any]:
    """Train PPO for `minutes` of wall clock (or `max_steps` decisions) on `env_name`.

    Saves the model to `out` and its sidecar (`meta_path(out)`). `n_envs` envs step in one
    process: `DummyVecEnv` of single envs, or with `vector` the native vector env's robots
    stepped together (`make_native_vec_env`; the same episodes for the same seed, up to
    the batched solver's rounding); torch uses one thread. `env_options` go to the env
    constructor (e.g. ``reward={"collision": 50.0}``, ``time_budget_s=120``).
    """
    # torch and stable-baselines3 (the optional `rl` extra, ~2 s) only when training
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecEnv, VecMonitor, VecNormalize

    torch.set_num_threads(1)
    kw = {**PPO_KW, **(ppo_kw or {})}

    class _Deadline(BaseCallback):
        def __init__(self, seconds: float) -> None:
            super().__init__()
            self.t_end = time.perf_counter() + seconds

        def _on_step(self) -> bool:
            return time.perf_counter() < self.t_end

    venv: VecEnv
    if vector:
        venv = VecMonitor(make_native_vec_env(env_name, n_envs, primitives, turn, repeat,
                                              **env_options))
        venv.seed(seed)  # robot i: seed + i, as make_vec_env seeds env i
    else:
        venv = make_vec_env(make_train_env, n_envs=n_envs, seed=seed,
                            env_kwargs={"env_name": env_name, "primitives": primitives,
                                        "turn": turn, "repeat": repeat, **env_options})
    norm = VecNormalize(venv, norm_obs=True, norm_reward=True, clip_obs=10.0,
                        gamma=kw["gamma"])
    model = PPO("MlpPolicy", norm, seed=seed, device="cpu", verbose=verbose,
                policy_kwargs={"net_arch": [64, 64]}, **kw)
    t0 = time.perf_counter()
    model.learn(total_timesteps=max_steps if max_steps is not None else 10**9,
                callback=_Deadline(60.0 * minutes))
    wall = time.perf_counter() - t0
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out, suffix=".zip") as tmp:  # the suffix keeps SB3 from appending one
        model.save(tmp)
    rms: Any = norm.obs_rms  # one RunningMeanStd (a Box observation)
    meta = {"env": env_name, "env_options": env_options, "seed": seed, "n_envs": n_envs,
            "vector": vector,
            "primitives": None if primitives is None else list(primitives), "turn": turn,
            "repeat": repeat, "ppo": kw,
            "decisions": int(model.num_timesteps),
            "env_steps": int(sum(norm.get_attr("env_steps"))),
            "wall_s": wall,
            "obs_norm": {"mean": rms.mean.tolist(), "var": rms.var.tolist(),
                         "clip": float(norm.clip_obs), "epsilon": float(norm.epsilon)}}
    atomic_write_text(meta_path(out), json.dumps(meta, indent=1, default=str) + "\n")
    return {"env": env_name, "timesteps": int(model.num_timesteps), "repeat": repeat,
            "env_steps": meta["env_steps"], "wall_s": wall, "out": str(out)}


def is_policy_file(path: Path) -> bool:
    """Whether `path` is a model saved by stable-baselines3 (a zip with `data`, `policy.pth`)."""
    try:
        with zipfile.ZipFile(path) as z:
            names = set(z.namelist())
    except (OSError, zipfile.BadZipFile):
        return False
    return {"data", "policy.pth"} <= names


def is_meta_file(path: Path) -> bool:
    """Whether `path` is a sidecar written by `train` (JSON with its env and PPO settings)."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, UnicodeDecodeError):
        return False
    return isinstance(data, dict) and {"env", "ppo"} <= set(data)


def _layout_range(env_name: str, text: str | None) -> tuple[int, int] | None:
    """`--layouts A-B` as the procgen env's `layout_seeds` [A, B + 1); the procgen env's
    training range when not given; None for other envs (where it is refused)."""
    from sim.envs import PROCGEN_ID
    from sim.envs.procgen import TRAIN_LAYOUTS

    procgen = ENV_ALIASES.get(env_name, env_name) == PROCGEN_ID
    if text is None:
        return TRAIN_LAYOUTS if procgen else None
    if not procgen:
        raise ValueError(f"--layouts {text}: only for --env procgen")
    lo, sep, hi = text.partition("-")
    try:
        a, b = int(lo), int(hi)
    except ValueError:
        a = b = -1
    if not sep or not 0 <= a <= b:
        raise ValueError(f"--layouts {text!r}: expected A-B, integers 0 <= A <= B")
    return (a, b + 1)


def main(argv: list[str] | None = None) -> int:
    """`python -m sim.policies.train_ppo ...`; returns the exit status (SIGTERM: 143)."""
    with handle_signals():
        return _main(argv)


def _main(argv: list[str] | None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim.policies.train_ppo",
                                 description="Train a PPO route policy on CPU for N minutes.")
    ap.add_argument("--minutes", type=float, default=5.0)
    ap.add_argument("--out", type=Path, default=Path("policy.zip"),
                    help="the model (.zip); its sidecar goes beside it as STEM.meta.json. An "
                         "existing file is replaced only if it is such a model / sidecar")
    ap.add_argument("--force", action="store_true",
                    help="overwrite --out and its sidecar whatever they hold")
    ap.add_argument("--env", default="lab", help="env alias, registered id or scenario")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--budget", type=float, default=None, help="episode time budget [s]")
    ap.add_argument("--start-jitter-m", type=float, default=None, metavar="M",
                    help="reset noise of the training envs: start within +-M m (EnvConfig)")
    ap.add_argument("--start-jitter-deg", type=float, default=None, metavar="DEG",
                    help="reset noise of the training envs: start heading within +-DEG")
    ap.add_argument("--layouts", metavar="A-B", default=None,
                    help="--env procgen: draw every episode's layout from seeds A..B "
                         "(default for procgen: sim.envs.procgen.TRAIN_LAYOUTS, "
                         "1000000-1999999; evaluate on seeds outside it)")
    ap.add_argument("--n-envs", type=int, default=4, help="envs stepped in one process")
    ap.add_argument("--vector", action="store_true",
                    help="step the --n-envs robots together in the native vector env "
                         "(gymnasium.make_vec's vector entry point; --env an alias or a "
                         "relock id) instead of single envs in a DummyVecEnv")
    ap.add_argument("--repeat", type=int, default=3, help="env steps per decision")
    ap.add_argument("-v", "--verbose", action="count", default=0,
                    help="print stable-baselines3's progress table per update")
    ap.add_argument("--primitives", default=",".join(DEFAULT_PRIMITIVES),
                    help="comma-separated route primitives to choose from "
                         "(straight,left,right,slalom,stop)")
    ap.add_argument("--continuous", action="store_true",
                    help="act on the raw (v, ω) box instead of the route primitives")
    a = ap.parse_args(sys.argv[1:] if argv is None else argv)
    if not a.minutes > 0 or a.n_envs < 1 or a.repeat < 1:
        print("train_ppo: --minutes must be > 0, --n-envs and --repeat ≥ 1", file=sys.stderr)
        return 2
    opts: dict[str, Any] = {} if a.budget is None else {"time_budget_s": a.budget}
    if a.start_jitter_m is not None:
        opts["start_jitter_m"] = a.start_jitter_m
    if a.start_jitter_deg is not None:
        opts["start_jitter_deg"] = a.start_jitter_deg
    prims = tuple(p.strip() for p in a.primitives.split(",") if p.strip())
    try:
        layouts = _layout_range(a.env, a.layouts)
        if layouts is not None:
            opts["layout_seeds"] = layouts
        check_output_file(a.out, kind="a stable-baselines3 model (.zip)",
                          recognise=is_policy_file, force=a.force)
        check_output_file(meta_path(a.out), kind="a policy sidecar (JSON of train_ppo)",
                          recognise=is_meta_file, force=a.force, what="--out's sidecar")
        res = train(a.env, a.minutes, a.out, seed=a.seed, n_envs=a.n_envs,
                    primitives=None if a.continuous else prims, repeat=a.repeat,
                    verbose=a.verbose, vector=a.vector, **opts)
    except (ImportError, ValueError, OutputError) as exc:
        print(f"train_ppo: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        print("train_ppo: interrupted; nothing written", file=sys.stderr)
        return exit_status(exc)
    print(f"trained PPO on {res['env']}{' (vector env)' if a.vector else ''}: "
          f"{res['timesteps']} decisions × {res['repeat']} "
          f"({res['env_steps']} env steps) in {res['wall_s']:.0f} s; wrote {res['out']} "
          f"and {meta_path(res['out'])}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
