"""`EnvCore`: n robots of one env configuration stepped together, the one code path of both
`RelockEnv` (n = 1) and `RelockVectorEnv` (n robots).

Each robot drives its own copy of the scene (robots do not see each other) with its own
episode: its own generators (drawn from the generator its env is seeded with, exactly as a
single env draws them), clock, reader (MAC, schedule, offsets, noise streams) and tracker
group. What is batched over the robots: the motion (one array operation for every arc and
collision test in fast fidelity), the readers (`sim.radio.reader.ReaderBatch`: one channel
evaluation for all robots' reads), the tracker (`relock.tracker.IncrementalLocator` groups:
one batched solve for every robot due), the reward and the observation. Robot i's episode is
therefore the single env's with the same seed, up to the batched solver's layout rounding.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from sim.envs.config import EnvConfig
from sim.envs.errors import EnvError
from sim.envs.motion import make_motion
from sim.envs.observation import Observer
from sim.envs.reward import REWARD_KEYS, Reward
from sim.envs.scene import EnvScene
from sim.envs.sensing import ReadFeed
from sim.envs.tracker import ReliabilityTracker
from sim.seeding import rngs


def commands(cfg: EnvConfig, actions: Any, n: int) -> np.ndarray:
    """(n, 2) normalised actions clipped to [-1, 1] (EnvError unless n rows of two finite
    numbers: NaN and ±inf have no command to clip to)."""
    try:
        a = np.asarray(actions, dtype=float)
    except (TypeError, ValueError):
        a = None
    if a is None or a.size != 2 * n or not bool(np.isfinite(a).all()):
        shown = repr(actions) if a is None or a.size > 8 else repr(a.tolist())
        shown = shown if len(shown) <= 60 else shown[:57] + "..."
        what = "2 finite numbers (v, ω)" if n == 1 else f"{n} rows of 2 finite numbers (v, ω)"
        raise EnvError(f"action {shown}: expected {what}, clipped to [-1, 1]")
    return np.minimum(np.maximum(a.reshape(n, 2), -1.0), 1.0)  # np.clip's


class StepResult:
    """What one `EnvCore.step` gives for its rows (k,): rewards, terms (k, 5), terminated,
    truncated, collided, newly reliable counts."""

    def __init__(self, reward: np.ndarray, terms: np.ndarray, terminated: np.ndarray,
                 truncated: np.ndarray, collided: np.ndarray, newly: np.ndarray) -> None:
        self.reward, self.terms = reward, terms
        self.terminated, self.truncated = terminated, truncated
        self.collided, self.newly = collided, newly


class EnvCore:
    """n robots of `cfg` in one scene (see the module docstring)."""

    def __init__(self, cfg: EnvConfig, n: int) -> None:
        self.cfg = cfg
        self.n = n
        self.scene = EnvScene(cfg)
        self.motion = make_motion(self.scene, cfg, n)
        self.observer = Observer(self.scene, cfg)
        self.reward_fn = Reward(cfg.reward, cfg.ci_threshold_m, n)
        sc = self.scene
        self.tracker = ReliabilityTracker(sc.tag_ids, sc.antenna_ids,
                                          cfg.tracker_config(sc.path_scale_sigma), groups=n)
        self.feed = ReadFeed(sc, self.motion, self.tracker)
        self.t_s = np.zeros(n)
        self.collisions = np.zeros(n, np.int64)
        self.started = np.zeros(n, bool)
        #: why each robot's episode ended ("" while it runs)
        self.ended = np.full(n, "", dtype=object)
        self.next_solve_s = np.zeros(n)
        self.last_cmd = np.zeros((n, 2))

    @property
    def space(self) -> gym.spaces.Box:
        """One robot's observation space (`Observer.space`)."""
        return self.observer.space

    # ------------------------------------------------------------------ episodes
    def reset(self, rows: np.ndarray, generators: list[np.random.Generator]) -> None:
        """Start new episodes for rows (k,), each drawing from its generator what a single
        env draws from its `np_random` at reset (the episode's seed, then the start pose)."""
        rows = np.asarray(rows, np.int64)
        episodes = [rngs(int(g.integers(0, 2**31 - 1))) for g in generators]
        self.tracker.reset_groups(rows)
        # the readers before the motion backend: full fidelity resets the world's state
        self.feed.reset(rows, [e["reader"] for e in episodes])
        self.t_s[rows] = 0.0
        self.next_solve_s[rows] = 0.0
        self.last_cmd[rows] = 0.0
        self.collisions[rows] = 0
        self.started[rows] = True
        self.ended[rows] = ""
        poses = np.array([self.scene.start_pose(g) for g in generators]).reshape(-1, 3)
        self.motion.reset(rows, poses, episodes)
        self.observer.reset()
        self.reward_fn.reset(self.tracker, rows)

    def step(self, rows: np.ndarray, actions: np.ndarray) -> StepResult:
        """One decision period for rows (k,) with normalised actions (k, 2) in [-1, 1]."""
        rows = np.asarray(rows, np.int64)
        moved = self.move(rows, actions)
        self.feed.advance(rows, self.t_s[rows])
        return self.finish(rows, moved)

    def move(self, rows: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`step`'s first part: the motion of rows (k,) over one decision period, their
        clocks moved on. Returns (collided (k,), the commands' squared norm (k,)) for
        `finish`, after the readers have run up to the new clocks."""
        cfg = self.cfg
        a0, a1 = actions[:, 0], actions[:, 1]
        v = cfg.max_speed_mps * (a0 + 1.0) / 2.0
        om = cfg.max_turn_rad_s * a1
        c0, c1 = v / cfg.max_speed_mps, om / cfg.max_turn_rad_s
        self.last_cmd[rows, 0] = c0
        self.last_cmd[rows, 1] = c1
        dt = float(cfg.decision_period_s)
        t0 = self.t_s[rows]
        collided = self.motion.move(rows, v, om, t0, dt)
        self.t_s[rows] = t0 + dt
        return collided, c0 * c0 + c1 * c1

    def finish(self, rows: np.ndarray, moved: tuple[np.ndarray, np.ndarray]) -> StepResult:
        """`step`'s last part (after `move` and the readers): the tracker, rewards and
        episode ends of rows (k,)."""
        cfg = self.cfg
        collided, effort = moved
        dt = float(cfg.decision_period_s)
        t1 = self.t_s[rows]
        last = t1 >= cfg.time_budget_s - 1e-9
        solve = collided | last | (t1 >= self.next_solve_s[rows] - 1e-9)
        newly = np.zeros(rows.size, np.int64)
        if solve.any():
            due = rows[solve]
            gained = self.tracker.update(due)
            if gained.size:
                per = np.bincount(self.tracker.group_of[gained], minlength=self.n)
                newly = per[rows]
            self.next_solve_s[due] = t1[solve] + cfg.solve_period_s
        reward, terms = self.reward_fn.step(self.tracker, rows, dt, effort, collided)
        self.collisions[rows] += collided
        terminated = collided | (self.tracker.group_counts()[0][rows]
                                 == self.tracker.tags_per_group)
        truncated = ~terminated & last
        for j in np.flatnonzero(terminated | truncated).tolist():
            self.ended[rows[j]] = (("terminated: collision" if collided[j]
                                    else "terminated: all reliable") if terminated[j]
                                   else "truncated: time budget")
        self.motion.trim_before(rows, t1 - 2.0 * dt)
        return StepResult(reward, terms, terminated, truncated, collided, newly)

    # ------------------------------------------------------------------ outputs
    def observe(self) -> np.ndarray:
        """(n, size) float32 observations of every robot."""
        return self.observer.observe(self.motion.pose, self.motion.est.last(), self.last_cmd,
                                     self.tracker, self.t_s)

    def info(self, newly: np.ndarray | None = None, collided: np.ndarray | None = None
             ) -> dict[str, np.ndarray]:
        """Every robot's info entries (the keys of `sim.envs.relock_env`'s docstring), arrays
        with the robots along the first axis."""
        n = self.n
        tr = self.tracker
        n_rel, n_heard = tr.group_counts()
        return {"t_s": self.t_s.copy(), "pose_est": self.motion.est.last(),
                "pose_gt": self.motion.pose.copy(), "distance_m": self.motion.distance_m.copy(),
                "n_tags": np.full(n, tr.tags_per_group),
                "n_heard": n_heard.copy(), "n_reliable": n_rel.copy(),
                "newly_reliable": np.zeros(n, np.int64) if newly is None else newly,
                "collided": np.zeros(n, bool) if collided is None else collided,
                "reads_total": self.feed.reads_total.copy()}


__all__ = ["REWARD_KEYS", "EnvCore", "StepResult", "commands"]
