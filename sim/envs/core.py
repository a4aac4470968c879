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

A mixed core (``EnvCore(cfg, n, mixed=True)``, fast fidelity) lets each robot's episode run
in a scene of its own (`SceneTable`: e.g. one procedural layout per robot, chosen at each
reset): the same batched calls span every robot whatever its scene (the motion and the
observation's lidar against each robot's own boxes, one tracker whose groups hold each
robot's own tags, padded to the longest list, the readers in one mixed batch).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from sim.envs.config import EnvConfig
from sim.envs.errors import EnvError
from sim.envs.geometry import planar_se3
from sim.envs.motion import make_motion
from sim.envs.observation import Observer
from sim.envs.reward import REWARD_KEYS, Reward
from sim.envs.scene import EnvScene
from sim.envs.sensing import ReadFeed
from sim.envs.tracker import ReliabilityTracker
from sim.radio.reader import Reader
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


class SceneSlot:
    """A scene robots of a mixed core can run in: the scene, its observation lidar (an
    `Observer` of it), the reader its episode readers share static parts with (the first
    one made, `sim.envs.sensing.ReadFeed`), and a key (e.g. the layout seed)."""

    def __init__(self, scene: EnvScene, observer: Observer, key: Any = None) -> None:
        self.scene, self.observer, self.key = scene, observer, key
        self.reader: Reader | None = None
        #: the scene's tag of each of its readers' tags (None: the same order)
        self.tag_rows: np.ndarray | None = None

    @classmethod
    def build(cls, cfg: EnvConfig, key: Any = None) -> SceneSlot:
        scene = EnvScene(cfg)
        return cls(scene, Observer(scene, cfg), key)


def _mix_key(slot: SceneSlot, cfg: EnvConfig) -> tuple[Any, ...]:
    """What every scene of one mixed core shares: the tracker's settings, the robot (antenna
    mounts, lidar, footprint) and the reader's settings."""
    sc = slot.scene
    return (cfg.tracker_config(sc.path_scale_sigma), tuple(sc.antenna_ids),
            sc.mounts.T.tobytes(), sc.world.T_base_lidar.tobytes(),
            sc.scenario.robot.footprint_radius_m, slot.observer.lidar_cfg, sc.reader_cfg,
            slot.observer.boxes is None)


class SceneTable:
    """The scenes of a mixed core's n robots: robot i runs in ``slots[of[i]]``; each
    scene's solid footprints and lidar boxes stacked in runs, so that one call serves every
    robot against its own (kept until the scenes change)."""

    def __init__(self, slot: SceneSlot, n: int, cfg: EnvConfig) -> None:
        self.cfg = cfg
        self.slots = [slot]
        self.of = np.zeros(n, np.int64)
        self.key = _mix_key(slot, cfg)
        self._fp: tuple[np.ndarray, ...] | None = None
        self._boxes: tuple[np.ndarray, ...] | None = None
        self._room: np.ndarray | None = None

    def fits(self, slot: SceneSlot) -> bool:
        """Whether robots in `slot` can join this table (the same `_mix_key`)."""
        return _mix_key(slot, self.cfg) == self.key

    def slot(self, i: int) -> SceneSlot:
        return self.slots[int(self.of[i])]

    def assign(self, rows: np.ndarray, slots: list[SceneSlot]) -> None:
        """Robots rows (k,) run in slots (k,) from now on (slots no robot runs in leave)."""
        for i, sl in zip(np.asarray(rows).tolist(), slots):
            j = next((j for j, s in enumerate(self.slots) if s is sl), -1)
            if j < 0:
                j = len(self.slots)
                self.slots.append(sl)
            self.of[i] = j
        used = np.unique(self.of)
        if used.size < len(self.slots):
            remap = np.zeros(len(self.slots), np.int64)
            remap[used] = np.arange(used.size)
            self.slots = [self.slots[j] for j in used.tolist()]
            self.of = remap[self.of]
        self._fp = self._boxes = self._room = None

    def by_slot(self, rows: np.ndarray) -> list[tuple[SceneSlot, np.ndarray]]:
        """(slot, positions in rows) of the robots rows (k,) of each slot they run in."""
        of = self.of[rows]
        if bool((of == of[0]).all()):
            return [(self.slots[int(of[0])], np.arange(rows.size))]
        return [(self.slots[j], np.flatnonzero(of == j)) for j in np.unique(of).tolist()]

    def footprints(self) -> tuple[np.ndarray, ...]:
        """Every scene's solid footprints stacked: centres (B, 2), yaw cos, sin (B,), half
        sizes (B, 2), and each robot's run lo, hi (n,)."""
        if self._fp is None:
            fps = [s.scene.footprint for s in self.slots]
            cnt = np.array([f.c.shape[0] for f in fps], np.int64)
            end = np.cumsum(cnt)
            self._fp = (np.concatenate([f.c for f in fps]).reshape(-1, 2),
                        np.concatenate([f.cos for f in fps]),
                        np.concatenate([f.sin for f in fps]),
                        np.concatenate([f.h for f in fps]).reshape(-1, 2),
                        (end - cnt)[self.of], end[self.of])
        return self._fp

    def room_m(self) -> np.ndarray:
        """(n, 2) each robot's room size [m]."""
        if self._room is None:
            self._room = np.stack([s.scene.room_m for s in self.slots])[self.of]
        return self._room

    def ranges(self, pose_gt: np.ndarray) -> np.ndarray:
        """(n, B) each robot's observation lidar ranges [m] (-1: none) at its true pose
        pose_gt (n, 3), against its own scene: one compiled pass over every scene's boxes,
        else each scene's robots through its observer."""
        if self.slots[0].observer.boxes is not None:  # then every scene's (`_mix_key`)
            if self._boxes is None:
                bxs = [s.observer.boxes for s in self.slots]
                cnt = np.array([b[0].shape[0] for b in bxs], np.int64)  # type: ignore[index]
                end = np.cumsum(cnt)
                self._boxes = (*(np.ascontiguousarray(np.concatenate(
                    [b[k] for b in bxs])) for k in range(3)),  # type: ignore[index]
                    (end - cnt)[self.of], end[self.of])
            from sim.envs.kernels import box_ray_ranges_rows

            ob = self.slots[0].observer
            T_wl = planar_se3(pose_gt) @ ob.scene.world.T_base_lidar
            return box_ray_ranges_rows(np.ascontiguousarray(T_wl[:, :3, 3]),
                                       np.ascontiguousarray(T_wl[:, :3, :3]),
                                       ob.lidar.dirs_lidar, *self._boxes)
        out = np.empty((pose_gt.shape[0], self.slots[0].observer.cfg.lidar_beams))
        for sl, js in self.by_slot(np.arange(pose_gt.shape[0])):
            out[js] = sl.observer.ranges(pose_gt[js])
        return out


class EnvCore:
    """n robots of `cfg` in one scene, or (mixed) each in its own (see the module
    docstring)."""

    def __init__(self, cfg: EnvConfig, n: int, mixed: bool = False, key: Any = None) -> None:
        self.cfg = cfg
        self.n = n
        self.scene = EnvScene(cfg)
        self.motion = make_motion(self.scene, cfg, n)
        self.observer = Observer(self.scene, cfg)
        #: mixed: each robot's scene (None: every robot in `scene`)
        self.table: SceneTable | None = None
        if mixed:
            if cfg.fidelity != "fast":
                raise EnvError("EnvCore mixed: only fast fidelity runs robots in other "
                               "scenes in one core")
            self.table = SceneTable(SceneSlot(self.scene, self.observer, key), n, cfg)
            self.motion.table = self.table
        self.reward_fn = Reward(cfg.reward, cfg.ci_threshold_m, n)
        sc = self.scene
        self.tracker = ReliabilityTracker(sc.tag_ids, sc.antenna_ids,
                                          cfg.tracker_config(sc.path_scale_sigma), groups=n)
        self.feed = ReadFeed(sc, self.motion, self.tracker, table=self.table)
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
    def scene_of(self, i: int) -> EnvScene:
        """Robot i's scene."""
        return self.scene if self.table is None else self.table.slot(i).scene

    def reset(self, rows: np.ndarray, generators: list[np.random.Generator],
              slots: list[SceneSlot] | None = None) -> None:
        """Start new episodes for rows (k,), each drawing from its generator what a single
        env draws from its `np_random` at reset (the episode's seed, then the start pose);
        a mixed core's rows run in slots (k,) (None: where they ran)."""
        rows = np.asarray(rows, np.int64)
        episodes = [rngs(int(g.integers(0, 2**31 - 1))) for g in generators]
        self.tracker.reset_groups(rows)
        if self.table is not None and slots is not None:
            moved = [j for j, sl in enumerate(slots) if self.table.slot(int(rows[j])) is not sl
                     or self.tracker.group_n_tags[rows[j]] != len(sl.scene.tag_ids)]
            self.table.assign(rows, slots)
            if moved:
                self.tracker.set_group_tags(rows[moved], [slots[j].scene.tag_ids
                                                          for j in moved])
        # the readers before the motion backend: full fidelity resets the world's state
        self.feed.reset(rows, [e["reader"] for e in episodes])
        self.t_s[rows] = 0.0
        self.next_solve_s[rows] = 0.0
        self.last_cmd[rows] = 0.0
        self.collisions[rows] = 0
        self.started[rows] = True
        self.ended[rows] = ""
        poses = np.array([self.scene_of(i).start_pose(g)
                          for i, g in zip(rows.tolist(), generators)]).reshape(-1, 3)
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
                                 == self.tracker.group_n_tags[rows])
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
        if self.table is None:
            return self.observer.observe(self.motion.pose, self.motion.est.last(),
                                         self.last_cmd, self.tracker, self.t_s)
        return self.observer.observe(self.motion.pose, self.motion.est.last(), self.last_cmd,
                                     self.tracker, self.t_s, room_m=self.table.room_m(),
                                     ranges=self.table.ranges(self.motion.pose))

    def info(self, newly: np.ndarray | None = None, collided: np.ndarray | None = None
             ) -> dict[str, np.ndarray]:
        """Every robot's info entries (the keys of `sim.envs.relock_env`'s docstring), arrays
        with the robots along the first axis."""
        n = self.n
        tr = self.tracker
        n_rel, n_heard = tr.group_counts()
        return {"t_s": self.t_s.copy(), "pose_est": self.motion.est.last(),
                "pose_gt": self.motion.pose.copy(), "distance_m": self.motion.distance_m.copy(),
                "n_tags": tr.group_n_tags.copy(),
                "n_heard": n_heard.copy(), "n_reliable": n_rel.copy(),
                "newly_reliable": np.zeros(n, np.int64) if newly is None else newly,
                "collided": np.zeros(n, bool) if collided is None else collided,
                "reads_total": self.feed.reads_total.copy()}


__all__ = ["REWARD_KEYS", "EnvCore", "SceneSlot", "SceneTable", "StepResult", "commands"]
