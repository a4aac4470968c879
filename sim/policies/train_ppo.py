"""PPO (stable-baselines3, torch on CPU): train a route policy.

    python -m sim.policies.train_ppo --minutes 5 --out policy.zip [--env lab] [--seed 0]
        [--n-envs 16] [--procs 2] [--repeat 3] [--decisions N] [--tb DIR] [--curve PNG]
        [--single-envs]
    testbed policies --scenario lab --ppo policy.zip

Needs the optional `rl` extra (`torch` CPU build, `stable-baselines3`, `tensorboard`). A
decision is one action of one robot. The choices that make minutes of CPU enough:

- actions: the discrete route primitives (`sim.envs.RoutePrimitives`; straight, arc left,
  arc right and slalom — not stop, see `DEFAULT_PRIMITIVES`) held for `repeat` env steps
  each (one decision per 3 s by default), instead of the raw (v, ω) box, whose initial
  Gaussian policy wanders into the furniture within two metres (`--continuous` keeps it);
- `VecNormalize` on observations and rewards (the reward mixes unit tag rewards with the
  −25 collision penalty); the observation statistics are saved beside the model
  (`<out>.meta.json`) and applied again by `PPOPolicy`;
- short rollouts (64 decisions per robot) and γ = 1 − t/100 s per decision of t seconds
  (0.97 per 3 s decision, 0.99 per 1 s: a ~100 s horizon, the time a tag takes to become
  reliable);
- the robots are those of the native vector env (`gymnasium.make_vec(...,
  vectorization_mode="vector_entry_point")`), stepped together, whenever the env is an
  alias or a registered id (`--env procgen`: every robot on its own layout of the training
  range): `sim.policies.sb3_vec.NativeVecEnv`, its SAME_STEP autoreset giving
  stable-baselines3 its terminal observations; the same episodes as a `DummyVecEnv` of
  single envs (`--single-envs`, and the only way for a scenario name or file); with
  `--procs K` the robots split over K worker processes, one per core
  (`sim.policies.sb3_vec.SubprocNativeVecEnv`, the same episodes): the env is ~90 % of a
  decision's CPU time, PPO's forward passes and updates ~2 %;
- the log (`sim.policies.train_log`): a progress line with an ETA every `--progress-s`,
  TensorBoard event files (`--tb DIR`), the training curve (`--curve PNG`, and its
  episodes in the PNG's `.csv`).

The env itself keeps its defaults (reward weights may be passed as options, e.g.
``train(..., reward={"collision": 50.0})``). Training stops after the wall-clock budget
(or `--decisions`).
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

from sim.envs.config import EnvConfig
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
from sim.policies.lanes import (
    CONTINUOUS_LANE,
    LaneActions,
    LaneSteer,
    is_continuous_lane,
    is_lane_set,
)
from sim.policies.train_log import (
    CurveRow,
    format_duration,
    is_curve_csv,
    is_png,
    make_callback,
    write_curve_csv,
    write_curve_png,
)

#: route primitives the policy chooses from (`sim.envs.primitives.PRIMITIVES`); "stop" is
#: left out: the reward never pays for standing still, and an undertrained policy parks.
DEFAULT_PRIMITIVES: tuple[str, ...] = ("straight", "left", "right", "slalom")

#: PPO settings of the example (per decision, i.e. per `repeat` env steps); γ comes from
#: `HORIZON_S` and the decision's length unless given
PPO_KW: dict[str, Any] = {"n_steps": 64, "batch_size": 64, "n_epochs": 10,
                          "learning_rate": 3e-4, "gae_lambda": 0.95,
                          "clip_range": 0.2, "ent_coef": 0.01}
#: the env's step [s] where a run sets none (`EnvConfig.decision_period_s`'s default)
DEFAULT_STEP_S: float = EnvConfig.model_fields["decision_period_s"].default
#: the discount's time scale [s]: γ = 1 − t/HORIZON_S per decision of t seconds (0.97 per
#: 3 s decision, 0.99 per 1 s), about the time a tag takes to become reliable
HORIZON_S = 100.0
#: gSDE's initial log std per latent feature (`--sde-sample-s`): with the 64 tanh features
#: about ±0.5, the action's noise starts near 0.5 (a continuous lane: ±0.16 m), the
#: rl-baselines3-zoo's usual -2
SDE_LOG_STD_INIT = -2.0


def prior_logits(n_actions: int, index: int, p: float) -> np.ndarray:
    """Logits of a categorical over `n_actions` that picks action `index` with probability
    `p` and each other action with (1 − p)/(n − 1): the initial policy of `--prior`."""
    if n_actions < 2 or not 0 <= index < n_actions or not 1.0 / n_actions <= p < 1.0:
        raise ValueError(f"a prior of p={p} on action {index} of {n_actions}: expected "
                         f"two or more actions and 1/n ≤ p < 1")
    logits = np.full(n_actions, np.log((1.0 - p) / (n_actions - 1)))
    logits[index] = np.log(p)
    return logits


def parse_prior(text: str, primitives: tuple[str, ...] | None) -> tuple[str, float]:
    """``NAME=P`` of `--prior`: a primitive of `primitives` and its initial probability."""
    name, sep, value = text.partition("=")
    try:
        p = float(value) if sep else float("nan")
    except ValueError:
        p = float("nan")
    if not sep or not np.isfinite(p):
        raise ValueError(f"--prior {text}: expected NAME=P, e.g. face0.40=0.85")
    if primitives is None or is_continuous_lane(primitives) or name not in primitives:
        raise ValueError(f"--prior {text}: {name!r} is not one of the discrete actions "
                         f"{'(none)' if primitives is None else ','.join(primitives)}")
    prior_logits(len(primitives), primitives.index(name), p)  # the range check
    return name, p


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
    """The training env: `make_env` → route primitives or lane actions
    (`sim.policies.lanes.LANES` names; None: the raw (v, ω) box) → action repeat."""
    env: gym.Env[np.ndarray, Any] = make_env(env_name, **env_options)
    if primitives is not None and is_lane_set(primitives):
        env = LaneActions(env, tuple(primitives))
    elif primitives is not None:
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
    the training env's step, observation normalisation); without it the model acts on the
    raw (v, ω) box. A decision lasts as long as in training (`decision_s`), in env steps
    of whatever length divides it; an env stepping longer is refused at `reset`.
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
        #: one decision's length in training [s]: `repeat` steps of the training env's
        self.decision_s = self.repeat * float(
            (self.meta.get("env_options") or {}).get("decision_period_s", DEFAULT_STEP_S))
        #: env steps each decision is held for in the env at hand (set at `reset`)
        self.hold_steps = self.repeat
        self._path = p
        self._k = 0
        self._held: np.ndarray | None = None  # the model's last action
        #: the primitives' (v, ω) actions and the model's subset of them (None: a Box model)
        self._routes: RoutePrimitives | None = None
        self._prim: PrimitiveSubset | None = None
        #: the lane follower when the model chooses lanes (`sim.policies.lanes`)
        self._lanes: LaneSteer | None = None

    def reset(self, env: Env, info: Info) -> None:
        from sim.envs.relock_env import as_relock_env

        self._k = 0
        self._held = None
        u = as_relock_env(env)
        # a decision lasts as long as in training, whatever the env's step
        dt = float(u.cfg.decision_period_s)
        if self.decision_s < dt * (1.0 - 1e-6):
            raise PolicyError(f"ppo policy {self._path}: trained on {self.decision_s:g} s "
                              f"decisions, the env steps {dt:g} s; evaluate it with "
                              f"--decision-period {self.decision_s:g} (or a divisor)")
        self.hold_steps = max(1, round(self.decision_s / dt))
        if self.primitives is not None and is_lane_set(self.primitives):
            self._lanes = LaneSteer()
            self._lanes.configure(u.cfg.decision_period_s, u.cfg.max_turn_rad_s,
                                  u.cfg.lidar_max_range_m, u.obs_layout["lidar"],
                                  u.footprint.radius_m)
            self._lanes.start(info["pose_est"])
        elif self.primitives is not None:
            self._routes = RoutePrimitives(env, turn=float(self.meta["turn"]))
            self._prim = PrimitiveSubset(self._routes, self.primitives)

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        """The observation as the model saw it in training (VecNormalize statistics)."""
        o = np.asarray(obs, np.float64)
        if self.meta.get("obs_norm") is not None:
            o = np.clip((o - self._mean) / self._std, -self._clip, self._clip)
        return o.astype(np.float32)

    def act(self, obs: np.ndarray, info: Info) -> np.ndarray:
        if self._held is None or self._k % self.hold_steps == 0:
            held, _ = self.model.predict(self.normalize(obs), deterministic=True)
            self._held = np.asarray(held)
        self._k += 1
        if self._lanes is not None and is_continuous_lane(self.primitives):
            return self._lanes.command_continuous(float(self._held.reshape(-1)[0]), obs,
                                                  np.asarray(info["pose_est"], float))
        if self._lanes is not None and self.primitives is not None:
            name = self.primitives[int(self._held.reshape(()))]
            return self._lanes.command(name, obs, np.asarray(info["pose_est"], float))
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
                         f"{', '.join([*ENV_ALIASES, *ENV_SPECS])} (else train with "
                         "--single-envs)")
    venv = gym.make_vec(env_id, num_envs=n_envs, vectorization_mode="vector_entry_point",
                        autoreset_mode=AutoresetMode.SAME_STEP, **env_options)
    return NativeVecEnv(venv, primitives, turn=turn, repeat=repeat)


def has_vector_entry_point(env_name: str) -> bool:
    """Whether `env_name` (an alias or id) is a registered relock id, which the native vector
    env serves; a scenario name or file is not."""
    from sim.envs import ENV_SPECS

    return ENV_ALIASES.get(env_name, env_name) in ENV_SPECS


def train(env_name: str, minutes: float, out: Path, seed: int = 0, n_envs: int = 4,
          primitives: tuple[str, ...] | None = DEFAULT_PRIMITIVES, turn: float = 0.5,
          repeat: int = 3,
          max_steps: int | None = None, ppo_kw: dict[str, Any] | None = None,
          verbose: int = 0, vector: bool | None = None, tb_dir: Path | None = None,
          curve: Path | None = None, progress_s: float | None = None, n_procs: int = 1,
          prior: tuple[str, float] | None = None,
          **env_options: Any) -> dict[str, Any]:
    """Train PPO for `minutes` of wall clock (or `max_steps` decisions) on `env_name`.

    A decision is one action of one robot (held for `repeat` env steps). Saves the model to
    `out` and its sidecar (`meta_path(out)`). `n_envs` envs step in one process: with
    `vector` (None: whenever `env_name` has a vector entry point) the native vector env's
    robots stepped together (`make_native_vec_env`; the same episodes for the same seed as
    single envs, up to the batched solver's rounding), else a `DummyVecEnv` of single envs;
    torch uses one thread. `env_options` go to the env constructor (e.g.
    ``reward={"collision": 50.0}``, ``time_budget_s=120``). `tb_dir`: TensorBoard event
    files there (stable-baselines3's scalars and `sim.policies.train_log`'s ``episode/*``);
    `curve`: the training curve PNG there and its episodes beside it (`.csv`);
    `progress_s`: a progress line with an ETA on stderr that often. `n_procs` > 1 (the
    native vector env only): the robots split over that many worker processes
    (`sim.policies.sb3_vec.SubprocNativeVecEnv`, one per core; the same episodes), the
    model's updates in this one; the CPU time counted is this process's and the workers'.
    Without ``gamma`` in `ppo_kw`, γ per decision is ``1 - t/HORIZON_S`` for a decision of
    t = `repeat` × ``decision_period_s`` seconds (0.97 for the default 3 s). `prior`
    ``(name, p)``: the initial policy picks the primitive `name` with probability p and the
    others evenly (the action head's bias set to `prior_logits`; its weights start near
    zero), a start from a scripted policy that PPO then moves away from only where its
    advantages say so.
    """
    # torch and stable-baselines3 (the optional `rl` extra, ~2 s) only when training
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecEnv, VecMonitor, VecNormalize

    torch.set_num_threads(1)
    decision_s = repeat * float(env_options.get("decision_period_s", DEFAULT_STEP_S))
    kw = {**PPO_KW, "gamma": round(1.0 - decision_s / HORIZON_S, 6), **(ppo_kw or {})}

    prior_bias = None
    if prior is not None:
        if primitives is None or is_continuous_lane(primitives) or prior[0] not in primitives:
            raise ValueError(f"prior {prior[0]!r}: not one of the discrete actions")
        prior_bias = prior_logits(len(primitives), primitives.index(prior[0]), prior[1])
    if vector is None:
        vector = has_vector_entry_point(env_name)
    if n_procs < 1 or n_procs > n_envs or (n_procs > 1 and not vector):
        raise ValueError(f"n_procs={n_procs}: expected 1..n_envs ({n_envs}), and more than "
                         "one only with the native vector env")
    venv: VecEnv
    workers: Any = None
    if vector and n_procs > 1:
        from sim.policies.sb3_vec import SubprocNativeVecEnv

        workers = SubprocNativeVecEnv(make_native_vec_env, n_envs, n_procs,
                                      env_name=env_name, primitives=primitives, turn=turn,
                                      repeat=repeat, **env_options)
        venv = VecMonitor(workers)
        venv.seed(seed)  # robot i: seed + i over the workers too
    elif vector:
        venv = VecMonitor(make_native_vec_env(env_name, n_envs, primitives, turn, repeat,
                                              **env_options))
        venv.seed(seed)  # robot i: seed + i, as make_vec_env seeds env i
    else:
        venv = make_vec_env(make_train_env, n_envs=n_envs, seed=seed,
                            env_kwargs={"env_name": env_name, "primitives": primitives,
                                        "turn": turn, "repeat": repeat, **env_options})
    norm = VecNormalize(venv, norm_obs=True, norm_reward=True, clip_obs=10.0,
                        gamma=kw["gamma"])
    policy_kw: dict[str, Any] = {"net_arch": [64, 64]}
    if kw.get("use_sde"):
        policy_kw["log_std_init"] = SDE_LOG_STD_INIT
    model = PPO("MlpPolicy", norm, seed=seed, device="cpu", verbose=verbose,
                policy_kwargs=policy_kw,
                tensorboard_log=None if tb_dir is None else str(tb_dir), **kw)
    if prior_bias is not None:
        head: Any = model.policy.action_net  # a torch.nn.Linear for discrete actions
        with torch.no_grad():
            head.bias.copy_(torch.as_tensor(prior_bias))
    rows: list[CurveRow] = []

    def cpu_time() -> float:  # this process's CPU time and its workers'
        return time.process_time() + (0.0 if workers is None else
                                      float(workers.worker_cpu_s.sum()))

    try:
        t0, cpu0 = time.perf_counter(), cpu_time()
        model.learn(total_timesteps=max_steps if max_steps is not None else 10**9,
                    callback=make_callback(rows, 60.0 * minutes, max_steps, progress_s,
                                           cpu_time=cpu_time),
                    tb_log_name="ppo")
        wall, cpu = time.perf_counter() - t0, cpu_time() - cpu0
        env_steps = int(sum(norm.get_attr("env_steps")))
    finally:
        norm.close()
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out, suffix=".zip") as tmp:  # the suffix keeps SB3 from appending one
        model.save(tmp)
    rms: Any = norm.obs_rms  # one RunningMeanStd (a Box observation)
    meta = {"env": env_name, "env_options": env_options, "seed": seed, "n_envs": n_envs,
            "vector": vector, "n_procs": n_procs,
            "primitives": None if primitives is None else list(primitives), "turn": turn,
            "repeat": repeat, "ppo": kw,
            "prior": None if prior is None else {"action": prior[0], "p": prior[1]},
            "decisions": int(model.num_timesteps), "episodes": len(rows),
            "env_steps": env_steps,
            "wall_s": wall, "cpu_s": cpu,
            "obs_norm": {"mean": rms.mean.tolist(), "var": rms.var.tolist(),
                         "clip": float(norm.clip_obs), "epsilon": float(norm.epsilon)}}
    atomic_write_text(meta_path(out), json.dumps(meta, indent=1, default=str) + "\n")
    if curve is not None:
        write_curve_csv(curve.with_suffix(".csv"), rows)
        write_curve_png(curve, rows, f"PPO on {env_name} ({n_envs} "
                        f"{'robots of the native vector env' if vector else 'single envs'}, "
                        f"seed {seed}): {meta['decisions']:,} decisions × {repeat} env steps "
                        f"in {format_duration(wall)}")
    return {"env": env_name, "timesteps": int(model.num_timesteps), "repeat": repeat,
            "env_steps": meta["env_steps"], "wall_s": wall, "cpu_s": cpu, "out": str(out),
            "episodes": len(rows), "vector": vector}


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
    from sim.envs import PROCGEN_IDS
    from sim.envs.procgen import TRAIN_LAYOUTS

    procgen = ENV_ALIASES.get(env_name, env_name) in PROCGEN_IDS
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


def _reward_weights(text: str) -> dict[str, float]:
    """`--reward K=W,...` as `RewardWeights` options (ValueError naming what is allowed)."""
    from sim.envs.config import RewardWeights

    out: dict[str, float] = {}
    for item in (t.strip() for t in text.split(",") if t.strip()):
        key, sep, val = item.partition("=")
        try:
            w = float(val)
        except ValueError:
            sep = ""
        if not sep or key.strip() not in RewardWeights.model_fields:
            raise ValueError(f"--reward {text!r}: expected K=W[,K=W], K one of "
                             f"{', '.join(RewardWeights.model_fields)}, W a number >= 0")
        out[key.strip()] = w
    try:
        RewardWeights(**out)
    except ValueError as exc:
        raise ValueError(f"--reward {text!r}: weights must be finite numbers >= 0 "
                         f"({type(exc).__name__})") from None
    return out


def main(argv: list[str] | None = None) -> int:
    """`python -m sim.policies.train_ppo ...`; returns the exit status (SIGTERM: 143)."""
    with handle_signals():
        return _main(argv)


def _main(argv: list[str] | None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim.policies.train_ppo",
                                 description="Train a PPO route policy on CPU for N minutes.")
    ap.add_argument("--minutes", type=float, default=5.0,
                    help="wall-clock budget (training stops there, or at --decisions)")
    ap.add_argument("--decisions", type=int, default=None, metavar="N",
                    help="stop after N decisions (one action of one robot) over all envs")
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
    ap.add_argument("--n-envs", type=int, default=4,
                    help="envs (robots) stepped in one process")
    vec = ap.add_mutually_exclusive_group()
    vec.add_argument("--vector", action="store_true",
                     help="require the native vector env (gymnasium.make_vec's vector entry "
                          "point: the --n-envs robots stepped together; --env an alias or a "
                          "relock id). The default whenever --env has one")
    vec.add_argument("--single-envs", action="store_true",
                     help="single envs in a DummyVecEnv instead (the default for a scenario "
                          "name or file)")
    ap.add_argument("--tb", type=Path, default=None, metavar="DIR",
                    help="write TensorBoard event files under DIR/ppo_<run>/")
    ap.add_argument("--curve", type=Path, default=None, metavar="PNG",
                    help="write the training curve (episode return, reliable tags, "
                         "collisions vs decisions) to PNG and its episodes to PNG's .csv")
    ap.add_argument("--progress-s", type=float, default=30.0, metavar="S",
                    help="a progress line with an ETA on stderr every S seconds "
                         "(0: none)")
    ap.add_argument("--repeat", type=int, default=3, help="env steps per decision")
    ap.add_argument("--decision-period", type=float, default=None, metavar="S",
                    help="the env's step [s] (EnvConfig.decision_period_s, default 1; "
                         "0.05 is Ant-v5's control period); a decision is --repeat steps")
    ap.add_argument("--n-steps", type=int, default=None, metavar="K",
                    help=f"decisions per robot in each PPO rollout (default "
                         f"{PPO_KW['n_steps']})")
    ap.add_argument("--batch-size", type=int, default=None, metavar="B",
                    help=f"PPO minibatch size (default {PPO_KW['batch_size']})")
    ap.add_argument("--n-epochs", type=int, default=None, metavar="E",
                    help=f"PPO epochs per update (default {PPO_KW['n_epochs']})")
    ap.add_argument("--gae-lambda", type=float, default=None, metavar="L",
                    help=f"GAE's lambda per decision (default {PPO_KW['gae_lambda']})")
    ap.add_argument("--gamma", type=float, default=None,
                    help=f"discount per decision (default 1 - t/{HORIZON_S:g} for a "
                         "decision of t seconds: 0.97 at --repeat 3)")
    ap.add_argument("--reward", default=None, metavar="K=W[,K=W]",
                    help="reward weights of the training env (sim.envs.config.RewardWeights: "
                         "newly_reliable, logdet, time, energy, collision; the others keep "
                         "their defaults), e.g. newly_reliable=5")
    ap.add_argument("--procs", type=int, default=1, metavar="K",
                    help="split the native vector env's --n-envs robots over K worker "
                         "processes (one per free core; the same episodes)")
    ap.add_argument("-v", "--verbose", action="count", default=0,
                    help="print stable-baselines3's progress table per update")
    ap.add_argument("--primitives", default=",".join(DEFAULT_PRIMITIVES),
                    help="comma-separated route primitives to choose from "
                         "(straight,left,right,slalom,stop), or lane actions "
                         "(hold,face0.15,face0.40,face0.80: the face follower holds the "
                         "lane chosen; to0.15,to0.40,to0.80: it eases towards it, for "
                         "decisions every step; sim.policies.lanes)")
    ap.add_argument("--continuous", action="store_true",
                    help="act on the raw (v, ω) box instead of the route primitives")
    ap.add_argument("--sde-sample-s", type=float, default=None, metavar="S",
                    help="explore with gSDE (state-dependent noise drawn anew every S s of "
                         "driving), for continuous actions: --primitives lane or --continuous")
    ap.add_argument("--prior", default=None, metavar="NAME=P",
                    help="start from a policy that picks the primitive NAME with "
                         "probability P (the others evenly), e.g. face0.40=0.85: "
                         "`face`'s lane")
    ap.add_argument("--ent-coef", type=float, default=None, metavar="C",
                    help=f"the entropy bonus (default {PPO_KW['ent_coef']})")
    a = ap.parse_args(sys.argv[1:] if argv is None else argv)
    if not a.minutes > 0 or a.n_envs < 1 or a.repeat < 1 or \
            (a.decisions is not None and a.decisions < 1) or not a.progress_s >= 0 or \
            (a.n_steps is not None and a.n_steps < 2) or \
            (a.batch_size is not None and a.batch_size < 2) or \
            (a.n_epochs is not None and a.n_epochs < 1) or \
            (a.gamma is not None and not 0.0 < a.gamma <= 1.0) or \
            (a.gae_lambda is not None and not 0.0 <= a.gae_lambda <= 1.0) or \
            (a.decision_period is not None and not 0.0 < a.decision_period <= 10.0) or \
            (a.sde_sample_s is not None and not a.sde_sample_s > 0.0) or \
            (a.ent_coef is not None and not 0.0 <= a.ent_coef < 1.0) or \
            not 1 <= a.procs <= a.n_envs:
        print("train_ppo: --minutes must be > 0, --n-envs, --repeat, --decisions and "
              "--n-epochs ≥ 1, --progress-s ≥ 0, --n-steps and --batch-size ≥ 2, --gamma "
              "in (0, 1], --gae-lambda in [0, 1], --decision-period in (0, 10] s, "
              "--sde-sample-s > 0 s, --ent-coef in [0, 1), --procs in 1..--n-envs",
              file=sys.stderr)
        return 2
    prims = tuple(p.strip() for p in a.primitives.split(",") if p.strip())
    if a.sde_sample_s is not None and not (a.continuous or is_continuous_lane(prims)):
        print(f"train_ppo: --sde-sample-s needs continuous actions (--primitives "
              f"{CONTINUOUS_LANE} or --continuous), not --primitives {a.primitives}",
              file=sys.stderr)
        return 2
    ppo_kw = {k: v for k, v in (("n_steps", a.n_steps), ("batch_size", a.batch_size),
                                ("n_epochs", a.n_epochs), ("gamma", a.gamma),
                                ("gae_lambda", a.gae_lambda), ("ent_coef", a.ent_coef))
              if v is not None}
    opts: dict[str, Any] = {} if a.budget is None else {"time_budget_s": a.budget}
    if a.decision_period is not None:
        opts["decision_period_s"] = a.decision_period
    if a.start_jitter_m is not None:
        opts["start_jitter_m"] = a.start_jitter_m
    if a.start_jitter_deg is not None:
        opts["start_jitter_deg"] = a.start_jitter_deg
    if a.sde_sample_s is not None:
        decision_s = a.repeat * (a.decision_period or DEFAULT_STEP_S)
        ppo_kw.update(use_sde=True, sde_sample_freq=max(1, round(a.sde_sample_s / decision_s)))
    try:
        if a.reward is not None:
            opts["reward"] = _reward_weights(a.reward)
        prior = None if a.prior is None else \
            parse_prior(a.prior, None if a.continuous else prims)
        layouts = _layout_range(a.env, a.layouts)
        if layouts is not None:
            opts["layout_seeds"] = layouts
        check_output_file(a.out, kind="a stable-baselines3 model (.zip)",
                          recognise=is_policy_file, force=a.force)
        check_output_file(meta_path(a.out), kind="a policy sidecar (JSON of train_ppo)",
                          recognise=is_meta_file, force=a.force, what="--out's sidecar")
        if a.curve is not None:
            check_output_file(a.curve, kind="a PNG", recognise=is_png, force=a.force,
                              what="--curve")
            check_output_file(a.curve.with_suffix(".csv"), kind="a training curve CSV",
                              recognise=is_curve_csv, force=a.force, what="--curve's CSV")
        if a.tb is not None and a.tb.exists() and not a.tb.is_dir():
            raise ValueError(f"--tb {a.tb}: exists and is not a folder")
        vector = True if a.vector else False if a.single_envs else None
        if a.procs > 1 and (a.single_envs or not has_vector_entry_point(a.env)):
            raise ValueError(f"--procs {a.procs}: needs the native vector env (--env an "
                             "alias or a relock id, not --single-envs)")
        res = train(a.env, a.minutes, a.out, seed=a.seed, n_envs=a.n_envs,
                    primitives=None if a.continuous else prims, repeat=a.repeat,
                    max_steps=a.decisions, verbose=a.verbose, vector=vector, tb_dir=a.tb,
                    curve=a.curve, progress_s=a.progress_s or None,
                    ppo_kw=ppo_kw or None, n_procs=a.procs, prior=prior, **opts)
    except (ImportError, ValueError, OutputError) as exc:
        print(f"train_ppo: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        print("train_ppo: interrupted; nothing written", file=sys.stderr)
        return exit_status(exc)
    print(f"trained PPO on {res['env']}"
          f"{' (native vector env)' if res['vector'] else ' (single envs)'}"
          f"{f' in {a.procs} worker processes' if a.procs > 1 else ''}: "
          f"{res['timesteps']} decisions × {res['repeat']} "
          f"({res['env_steps']} env steps, {res['episodes']} episodes) in "
          f"{res['wall_s']:.0f} s ({res['timesteps'] / max(res['wall_s'], 1e-9):.1f} "
          f"decisions/s; {res['cpu_s']:.0f} s of CPU, "
          f"{res['timesteps'] / max(res['cpu_s'], 1e-9):.1f} per CPU second); wrote "
          f"{res['out']} and {meta_path(res['out'])}"
          + (f", {a.curve} and {a.curve.with_suffix('.csv')}" if a.curve else "")
          + (f"; TensorBoard logs under {a.tb}" if a.tb else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
