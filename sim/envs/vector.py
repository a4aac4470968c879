"""`RelockVectorEnv`: N robots of one `RelockEnv` configuration as one gymnasium `VectorEnv`.

    envs = gymnasium.make_vec("relock/Warehouse-v1", num_envs=64,
                              vectorization_mode="vector_entry_point")

Every robot drives its own copy of the scene; all of them are stepped together by
`sim.envs.core.EnvCore` (the same code as `RelockEnv`, its one-robot case): one motion
update, one reader batch, one tracker update whose batched solves span every robot due, one
observation and reward computation. Robot i with seed s + i (``reset(seed=s)``; or a list of
seeds) plays the episode `RelockEnv` plays with that seed, as `gymnasium.vector.SyncVectorEnv`
of `RelockEnv`s would, up to the batched solver's rounding.

Spaces: `single_observation_space` / `single_action_space` are `RelockEnv`'s; the batched
spaces stack them (N, ...). `step` takes actions (N, 2) and returns observations (N, size)
float32, rewards (N,) float64, terminations and truncations (N,) bool and the info dict of
gymnasium's vector convention: each `RelockEnv` info key (see `sim.envs.relock_env`, with
its privileged keys) as an array with the robots along the first axis, and ``_key`` the
(N,) mask of the robots that have it this step (the reward's terms only for robots that
stepped).

Autoreset (gymnasium 1.x, `metadata["autoreset_mode"]`; option ``autoreset_mode``):
- ``NEXT_STEP`` (default): a robot that terminated or truncated is reset by the next
  `step`, which ignores its action and returns its first observation, reward 0, False,
  False and its reset info;
- ``SAME_STEP``: it is reset in the step it ended, whose observation and info are then the
  new episode's first (its reward, terminated and truncated those of the ended step); the
  ended episode's last observation and info are in ``info["final_obs"]`` (an object array)
  and ``info["final_info"]`` (a vector info dict of its own), masks ``_final_obs`` /
  ``_final_info``;
- ``DISABLED``: the caller resets with ``reset(options={"reset_mask": mask})``; stepping a
  robot whose episode ended is an `EnvError`.

`reset(options=...)`: ``{"reset_mask": (N,) bool}`` resets only those robots (the others
keep their state and observation); any other option is refused with `EnvError`
(`sim.envs.procgen.ProcgenVectorEnv`, Procgen's vector entry point, also takes
``layout_seed``). `step_robots(actions, active)` steps only the robots of a mask.
Rendering: ``render_mode="rgb_array"``: `render()` gives one top-down frame per robot (a
tuple), as `SyncVectorEnv` does.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from sim.envs.config import EnvConfig
from sim.envs.core import EnvCore, commands
from sim.envs.errors import EnvError
from sim.envs.observation import obs_layout
from sim.envs.relock_env import (
    RENDER_FPS,
    RENDER_MODES,
    check_render_mode,
    check_seed,
    env_config,
)
from sim.envs.reward import REWARD_KEYS
from sim.envs.scene import EnvScene

__all__ = ["RelockVectorEnv"]


def _mode(mode: Any) -> AutoresetMode:
    if isinstance(mode, AutoresetMode):
        return mode
    for m in AutoresetMode:
        if mode in (m.value, m.name):
            return m
    allowed = ", ".join(m.name for m in AutoresetMode)
    raise EnvError(f"autoreset_mode={mode!r}: allowed {allowed} (gymnasium.vector."
                   "AutoresetMode)")


class RelockVectorEnv(VectorEnv[np.ndarray, np.ndarray, np.ndarray]):
    """N robots of one env configuration (see the module docstring). Construct with
    ``num_envs`` and `RelockEnv`'s options (an `EnvConfig` or its fields as keywords)."""

    metadata: dict[str, Any] = {"render_modes": RENDER_MODES, "render_fps": RENDER_FPS,
                                "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, config: EnvConfig | None = None,
                 render_mode: str | None = None,
                 autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
                 **options: Any) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) \
                or num_envs < 1:
            raise EnvError(f"num_envs={num_envs!r}: expected an integer >= 1")
        self.cfg = env_config(config, options, "RelockVectorEnv")
        check_render_mode(render_mode, "RelockVectorEnv")
        self.render_mode = render_mode
        self.autoreset_mode = _mode(autoreset_mode)
        self.metadata = {**type(self).metadata, "autoreset_mode": self.autoreset_mode}
        self.num_envs = n = int(num_envs)
        self.core = self._make_core(n)
        self.single_observation_space = self.core.space
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, n)
        self.action_space = batch_space(self.single_action_space, n)
        self._gens: list[np.random.Generator | None] = [None] * n
        self._autoreset = np.zeros(n, bool)
        self._renderer: Any = None

    def _make_core(self, n: int) -> EnvCore:
        """The core stepping the n robots (one scene for all)."""
        return EnvCore(self.cfg, n)

    @property
    def obs_layout(self) -> dict[str, slice]:
        """Slices of each robot's observation (`RelockEnv.obs_layout`'s)."""
        return obs_layout(self.cfg)

    def robot_scene(self, i: int) -> EnvScene:
        """The static scene of robot i's episode (its world, tags, footprint, start pose);
        the same for every robot here, its layout's in a procedural vector env."""
        return self.core.scene_of(i)

    # ------------------------------------------------------------------ gym API
    #: the options `reset` takes besides ``reset_mask`` (a subclass's, given to `_reset_rows`)
    reset_options: tuple[str, ...] = ()

    def reset(self, *, seed: int | list[int | None] | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        n = self.num_envs
        mask = np.ones(n, bool)
        extra: dict[str, Any] = {}
        if options:
            if not isinstance(options, dict):
                raise EnvError(f"reset(options={options!r}): expected a dict or None")
            takes = ("reset_mask", *self.reset_options)
            bad = sorted(str(k) for k in options if k not in takes)
            if bad:
                raise EnvError(f"reset(options=...): unknown option(s) {bad}; "
                               f"{type(self).__name__}.reset takes only {', '.join(takes)}")
            extra = {k: v for k, v in options.items() if k != "reset_mask"}
            m = options.get("reset_mask")
            if m is not None:
                if not isinstance(m, np.ndarray) or m.dtype != np.bool_ or m.shape != (n,) \
                        or not m.any():
                    raise EnvError(f"reset(options={{'reset_mask': ...}}): expected a bool "
                                   f"array of shape ({n},) with at least one True")
                mask = m.copy()
        if seed is None:
            seeds: list[int | None] = [None] * n
        elif isinstance(seed, int | np.integer) and not isinstance(seed, bool):
            seeds = [int(seed) + i for i in range(n)]
        elif isinstance(seed, list | tuple) and len(seed) == n:
            seeds = list(seed)
        else:
            raise EnvError(f"reset(seed={seed!r}): expected None, an integer >= 0 or a list "
                           f"of {n} such seeds")
        for s in seeds:
            check_seed(s)
        if isinstance(seed, int | np.integer):
            super().reset(seed=int(seed))
        rows = np.flatnonzero(mask)
        for i in rows.tolist():
            if seeds[i] is not None or self._gens[i] is None:
                self._gens[i] = seeding.np_random(seeds[i])[0]
        self._reset_rows(rows, [seeds[i] for i in rows.tolist()], extra)
        info = self._info(self.core.info(), mask)
        return self.core.observe(), info

    def _generators(self, rows: np.ndarray) -> list[np.random.Generator]:
        """The generators of robots rows (k,) (a robot never seeded gets a random seed, as
        an unseeded env would draw)."""
        gens: list[np.random.Generator] = []
        for i in rows.tolist():
            g = self._gens[i]
            if g is None:
                g = self._gens[i] = seeding.np_random(None)[0]
            gens.append(g)
        return gens

    def _reset_rows(self, rows: np.ndarray, seeds: list[int | None] | None = None,
                    options: dict[str, Any] | None = None) -> None:
        """New episodes for robots rows (k,): from `reset` with their seeds (k,) (their
        generators are seeded already) and the options besides ``reset_mask``, or an
        autoreset (None, None)."""
        self.core.reset(rows, self._generators(rows))
        self._autoreset[rows] = False

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                          dict[str, Any]]:
        return self.step_robots(actions, None)

    def step_robots(self, actions: Any, active: np.ndarray | None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """`step` of the robots of the (N,) bool mask `active` only (None: all): the others
        keep their state and observation (reward 0, not terminated or truncated, no reward
        terms, their action ignored; a pending NEXT_STEP autoreset waits for their next
        step). E.g. an action repeat that stops each robot at the end of its episode."""
        core, n = self.core, self.num_envs
        if not core.started.all():
            raise EnvError("step() before reset(): call reset() first")
        a = commands(self.cfg, actions, n)
        act = np.ones(n, bool)
        if active is not None:
            act = np.asarray(active)
            if act.dtype != np.bool_ or act.shape != (n,):
                raise EnvError(f"step_robots active: expected a bool array of shape ({n},)")
        mode = self.autoreset_mode
        if mode is AutoresetMode.NEXT_STEP:
            redo = self._autoreset & act
        else:
            redo = np.zeros(n, bool)
            ended = (core.ended != "") & act
            if mode is AutoresetMode.DISABLED and ended.any():
                i = int(np.flatnonzero(ended)[0])
                raise EnvError(f"step() after robot {i}'s episode ended ({core.ended[i]}): "
                               "reset it with reset(options={'reset_mask': mask})")
        rows = np.flatnonzero(act & ~redo)
        if redo.any():
            self._reset_rows(np.flatnonzero(redo))
        rew = np.zeros(n)
        term = np.zeros(n, bool)
        trunc = np.zeros(n, bool)
        newly = np.zeros(n, np.int64)
        collided = np.zeros(n, bool)
        terms = np.zeros((n, len(REWARD_KEYS)))
        if rows.size:
            res = core.step(rows, a[rows])
            rew[rows], term[rows], trunc[rows] = res.reward, res.terminated, res.truncated
            newly[rows], collided[rows], terms[rows] = res.newly, res.collided, res.terms
        stepped = act & ~redo
        info = self._info(core.info(newly, collided), np.ones(n, bool))
        for j, k in enumerate(REWARD_KEYS):
            info[k], info["_" + k] = terms[:, j].copy(), stepped.copy()
        obs = core.observe()
        done = term | trunc
        if mode is AutoresetMode.NEXT_STEP:
            self._autoreset = np.where(act, done, self._autoreset)
        elif mode is AutoresetMode.SAME_STEP and done.any():
            final_obs = np.full(n, None, dtype=object)
            for i in np.flatnonzero(done).tolist():
                final_obs[i] = obs[i].copy()
            # the ended episodes' last infos, as a vector info of their own (gymnasium's)
            final_info: dict[str, Any] = {}
            for k, v in info.items():
                if not k.startswith("_"):
                    final_info[k] = v.copy()
                    final_info["_" + k] = info["_" + k] & done
            ended = np.flatnonzero(done)
            self._reset_rows(ended)
            reset_info = self._info(core.info(), done)
            for k, v in reset_info.items():
                if not k.startswith("_"):
                    info[k][done] = v[done]
            for k in REWARD_KEYS:  # the new episode's info has no reward yet
                info["_" + k][done] = False
            obs = core.observe()
            info["final_obs"], info["_final_obs"] = final_obs, done.copy()
            info["final_info"], info["_final_info"] = final_info, done.copy()
        return obs, rew, term, trunc, info

    @staticmethod
    def _info(values: dict[str, np.ndarray], mask: np.ndarray) -> dict[str, Any]:
        """gymnasium's vector info: each key's array and its `_key` mask (robots that have it)."""
        out: dict[str, Any] = {}
        for k, v in values.items():
            out[k] = v
            out["_" + k] = mask.copy()
        return out

    def render(self) -> tuple[np.ndarray, ...] | None:
        """One top-down frame (H, W, 3) uint8 per robot with render_mode "rgb_array"."""
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            from sim.envs.render import TopDown

            self._renderer = TopDown(self.core)
        return tuple(self._renderer.frame(i) for i in range(self.num_envs))
