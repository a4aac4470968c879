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
  into lane actions (`sim.policies.lanes.LANES` names: each robot's face follower steers,
  from its last observation and pose estimate, as `sim.policies.lanes.LaneActions` does a
  single env), or with ``primitives=None`` the raw (v, ω) box (N, 2);
- each action is held for `repeat` env steps, rewards summed; a robot whose episode ends
  stops there (`RelockVectorEnv.step_robots` steps only the robots still in their
  decision), and the native env's SAME_STEP autoreset starts its next episode in that same
  step, so `step_wait` returns the new episode's first observation, done True and, as
  stable-baselines3 expects, ``infos[i]["terminal_observation"]`` (the ended episode's last
  observation) and ``"TimeLimit.truncated"`` (truncated by the time budget, not terminated),
  besides the ended episode's last info entries (``n_reliable``, ``distance_m``, ...), as a
  single env's last step returns them;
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
from sim.policies.lanes import LaneSteer, check_lanes, is_continuous_lane, is_lane_set

__all__ = ["NativeVecEnv", "SubprocNativeVecEnv"]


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
        #: one lane follower per robot when the actions are lanes (`sim.policies.lanes`)
        self._lanes: list[LaneSteer] | None = None
        if primitives is not None and is_lane_set(primitives):
            self.primitives = check_lanes(primitives)
            space = (gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
                     if is_continuous_lane(self.primitives)
                     else gym.spaces.Discrete(len(self.primitives)))
            self._lanes = [LaneSteer() for _ in range(n)]
        elif primitives is not None:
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
        #: the robots' last observations (N, size) and pose estimates (N, 3), for the lanes
        self._obs: np.ndarray | None = None
        self._pose: np.ndarray | None = None
        self.env_steps = np.zeros(n, np.int64)
        self._actions: np.ndarray | None = None
        super().__init__(n, u.single_observation_space, space)

    # ------------------------------------------------------------------ actions
    def _commands(self, actions: np.ndarray, active: np.ndarray) -> np.ndarray:
        """(N, 2) float32 native actions of one env step; advances the active robots'
        slalom direction (`RoutePrimitives.action`'s)."""
        if self.primitives is None:
            return np.asarray(actions, np.float32).reshape(self.num_envs, 2)
        if self._lanes is not None and is_continuous_lane(self.primitives):
            a = np.asarray(actions, float).reshape(-1)
            if a.shape != (self.num_envs,) or not np.isfinite(a).all():
                raise ValueError(f"NativeVecEnv actions {actions!r}: expected {self.num_envs} "
                                 "finite continuous lane actions")
            assert self._obs is not None and self._pose is not None, "reset first"
            cmd = np.zeros((self.num_envs, 2), np.float32)
            for i in np.flatnonzero(active).tolist():
                cmd[i] = self._lanes[i].command_continuous(a[i], self._obs[i], self._pose[i])
            return cmd
        k = np.asarray(actions).reshape(-1).astype(np.int64)
        if k.shape != (self.num_envs,) or (k < 0).any() or (k >= len(self.primitives)).any():
            raise ValueError(f"NativeVecEnv actions {actions!r}: expected {self.num_envs} "
                             f"indices in 0..{len(self.primitives) - 1}")
        if self._lanes is not None:
            assert self._obs is not None and self._pose is not None, "reset first"
            cmd = np.zeros((self.num_envs, 2), np.float32)
            for i in np.flatnonzero(active).tolist():
                cmd[i] = self._lanes[i].command(self.primitives[k[i]], self._obs[i],
                                                self._pose[i])
            return cmd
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
        self._lanes_seen(obs, info, np.ones(self.num_envs, bool))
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
            # the lanes' followers see the step, a new episode's first pose restarts one
            self._lanes_seen(obs, info, active & (term | trunc))
            total[active] += r[active]
            self.env_steps[active] += 1
            ended = np.flatnonzero(active & (term | trunc))
            final = info.get("final_info", {})
            everyone = np.ones(n, bool)
            for i in ended.tolist():
                # the ended episode's last info (n_reliable, distance_m, ...), as the
                # DummyVecEnv of single envs returns it
                infos[i] = {k: v[i] for k, v in final.items()
                            if not k.startswith("_") and final.get("_" + k, everyone)[i]}
                infos[i].update({"terminal_observation": info["final_obs"][i],
                                 "TimeLimit.truncated": bool(trunc[i] and not term[i])})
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

    def _lanes_seen(self, obs: np.ndarray, info: dict[str, Any], started: np.ndarray) -> None:
        """Keep the observations and pose estimates the lane followers steer from; restart
        the followers of the robots in `started` (an episode begun: its first pose)."""
        if self._lanes is None:
            return
        self._obs = np.asarray(obs)
        self._pose = np.asarray(info["pose_est"], float).copy()
        u, lidar = self.vec, self.vec.obs_layout["lidar"]
        for i in np.flatnonzero(started).tolist():
            # the robot's settings again: a procedural layout may carry another robot
            self._lanes[i].configure(u.cfg.decision_period_s, u.cfg.max_turn_rad_s,
                                     u.cfg.lidar_max_range_m, lidar,
                                     u.robot_scene(i).footprint.radius_m)
            self._lanes[i].start(self._pose[i])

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


# ---------------------------------------------------------------------- worker processes
def _worker(remote: Any, parent: Any, make: Any, kwargs: dict[str, Any]) -> None:
    """A worker process's loop: builds `make(**kwargs)` (a `NativeVecEnv`) and serves the
    parent's commands until "close" (or the pipe closes)."""
    import time
    import traceback

    parent.close()
    try:
        env = make(**kwargs)
    except ValueError as exc:  # a bad option: the parent raises it as a ValueError
        remote.send(("bad", " ".join(str(exc).split())))
        remote.close()
        return
    except Exception:  # noqa: BLE001 - reported to the parent, which raises it
        remote.send(("error", traceback.format_exc()))
        remote.close()
        return
    remote.send(("ok", (env.num_envs, env.observation_space, env.action_space,
                        time.process_time())))
    while True:
        try:
            cmd, arg = remote.recv()
        except (EOFError, KeyboardInterrupt):
            break
        try:
            if cmd == "step":
                env.step_async(arg)
                out: Any = (env.step_wait(), env.reset_infos, time.process_time())
            elif cmd == "reset":
                out = (env.reset(), env.reset_infos, time.process_time())
            elif cmd == "seed":
                out = env.seed(arg)
            elif cmd == "get_attr":
                out = env.get_attr(arg)
            elif cmd == "set_attr":
                out = env.set_attr(*arg)
            elif cmd == "env_method":
                name, args, kw = arg
                out = env.env_method(name, *args, **kw)
            elif cmd == "get_images":
                out = env.get_images()
            elif cmd == "close":
                env.close()
                remote.send(("ok", None))
                break
            else:
                raise ValueError(f"unknown command {cmd!r}")
            remote.send(("ok", out))
        except Exception:  # noqa: BLE001
            remote.send(("error", traceback.format_exc()))
    remote.close()


class SubprocNativeVecEnv(VecEnv):
    """N robots of the native vector env split over `n_procs` worker processes (one per
    core), each stepping its share as one `NativeVecEnv`; the same VecEnv API and episodes.

    Worker w holds robots ``offsets[w] .. offsets[w + 1] - 1`` (`np.array_split` of N) and
    `seed(s)` seeds it with ``s + offsets[w]``, so robot i is seeded s + i, as in one
    `NativeVecEnv` of N robots: the same episodes for the same actions, in less wall time on
    a machine with a free core per worker. `make(n_envs=..., **kwargs)` builds a worker's
    `NativeVecEnv` (a module-level function: it is pickled to the worker, started with
    `start_method`); an option its env refuses raises that ValueError here, any other
    failure a RuntimeError with the worker's traceback. Every worker process has BLAS on
    one thread. ``get_attr("cpu_s")`` is
    the CPU time the workers have used so far (their own clocks, at their last step).
    """

    def __init__(self, make: Any, n_envs: int, n_procs: int, start_method: str = "spawn",
                 **kwargs: Any) -> None:
        import multiprocessing as mp

        from sim.studies.engine import environ_set

        if not 1 <= n_procs <= n_envs:
            raise ValueError(f"SubprocNativeVecEnv: n_procs={n_procs}: expected 1..n_envs "
                             f"({n_envs})")
        sizes = [len(a) for a in np.array_split(np.arange(n_envs), n_procs)]
        self.offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        ctx: Any = mp.get_context(start_method)
        # the children inherit the environment: one BLAS / OpenMP / numba thread each
        pinned = {k: "1" for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                                   "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")}
        self.remotes: list[Any] = []
        self.procs: list[Any] = []
        self.closed = False
        with environ_set(pinned):
            for n in sizes:
                parent, child = ctx.Pipe()
                p = ctx.Process(target=_worker, args=(child, parent, make,
                                                      {**kwargs, "n_envs": n}), daemon=True)
                p.start()
                child.close()
                self.remotes.append(parent)
                self.procs.append(p)
        first = [self._recv(r) for r in self.remotes]
        _, obs_space, act_space, _ = first[0]
        #: each worker's CPU time [s] at its last reply
        self.worker_cpu_s = np.array([f[3] for f in first])
        self.waiting = False
        super().__init__(n_envs, obs_space, act_space)

    def _recv(self, remote: Any) -> Any:
        try:
            status, out = remote.recv()
        except EOFError:
            self.close()
            raise RuntimeError("SubprocNativeVecEnv: a worker process died") from None
        if status == "bad":
            self.close()
            raise ValueError(out)
        if status == "error":
            self.close()
            raise RuntimeError(f"SubprocNativeVecEnv: a worker failed:\n{out}")
        return out

    def _call(self, cmd: str, arg: Any = None) -> list[Any]:
        for r in self.remotes:
            r.send((cmd, arg))
        return [self._recv(r) for r in self.remotes]

    def _split(self, x: np.ndarray) -> list[np.ndarray]:
        return [x[a:b] for a, b in zip(self.offsets[:-1], self.offsets[1:])]

    def seed(self, seed: int | None = None) -> Sequence[None | int]:  # type: ignore[override]
        for w, r in enumerate(self.remotes):
            r.send(("seed", None if seed is None else int(seed) + int(self.offsets[w])))
        return [s for r in self.remotes for s in self._recv(r)]

    def reset(self) -> VecEnvObs:
        outs = self._call("reset")
        self.reset_infos = [i for _, infos, _ in outs for i in infos]
        self.worker_cpu_s = np.array([c for _, _, c in outs])
        return np.concatenate([o for o, _, _ in outs])

    def step_async(self, actions: np.ndarray) -> None:
        a = np.asarray(actions)
        for r, part in zip(self.remotes, self._split(a)):
            r.send(("step", part))
        self.waiting = True

    def step_wait(self) -> VecEnvStepReturn:
        outs = [self._recv(r) for r in self.remotes]
        self.waiting = False
        obs = np.concatenate([o[0][0] for o in outs])
        rew = np.concatenate([o[0][1] for o in outs])
        dones = np.concatenate([o[0][2] for o in outs])
        infos = [i for o in outs for i in o[0][3]]
        self.reset_infos = [i for o in outs for i in o[1]]
        self.worker_cpu_s = np.array([o[2] for o in outs])
        return obs, rew, dones, infos

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        for r in self.remotes:
            try:
                r.send(("close", None))
            except (BrokenPipeError, OSError):
                pass
        for p in self.procs:
            p.join(timeout=10)
            if p.is_alive():
                p.terminate()
        for r in self.remotes:
            r.close()

    def _workers_of(self, indices: VecEnvIndices) -> list[tuple[int, list[int]]]:
        """(worker, its local indices) for the global indices."""
        idx = (list(range(self.num_envs)) if indices is None else [indices]
               if isinstance(indices, int) else list(indices))
        out: dict[int, list[int]] = {}
        for i in idx:
            w = int(np.searchsorted(self.offsets, i, side="right") - 1)
            out.setdefault(w, []).append(i - int(self.offsets[w]))
        return list(out.items())

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        if attr_name == "cpu_s":
            return [float(self.worker_cpu_s.sum())]
        res: list[Any] = []
        for w, local in self._workers_of(indices):
            self.remotes[w].send(("get_attr", attr_name))
            vals = self._recv(self.remotes[w])
            res.extend(vals[j] for j in local)
        return res

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        self._call("set_attr", (attr_name, value))

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        res: list[Any] = []
        for w, local in self._workers_of(indices):
            self.remotes[w].send(("env_method", (method_name, method_args, method_kwargs)))
            vals = self._recv(self.remotes[w])
            res.extend(vals[j] for j in local)
        return res

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper[Any, Any, Any, Any]],
                       indices: VecEnvIndices = None) -> list[bool]:
        return [False] * len(self._indices(indices))

    def _indices(self, indices: VecEnvIndices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [f for fr in self._call("get_images") for f in fr]
