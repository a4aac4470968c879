"""The env's observation (layout in `Observer.layout`, all entries in [-1, 1], float32):
pose estimate, last command, planar lidar ranges, per-sector reliability summary and the
global progress.

- pose: x, y scaled to the room, cos yaw, sin yaw of the estimated pose; command: v̂, ω̂;
- lidar: B ranges / max range (planar, evenly over 360° from the robot's true heading, CCW);
- sectors: per sector around the estimated pose (S sectors of 360°/S from its heading, CCW,
  the tags whose estimated position lies within sector_range_m): tags heard n/(n+5), tags
  reliable n/(n+5), median max-axis CI95 / (4·threshold) clipped to 1 (1 when none);
- global: reliable fraction of the known tags, heard fraction, elapsed fraction of the budget.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from relock.backend import use_numba
from relock.primitives import TWO_PI, finite_rows, wrap_pi
from sim.envs.config import EnvConfig
from sim.envs.geometry import planar_se3
from sim.envs.scene import EnvScene
from sim.envs.tracker import ReliabilityTracker
from sim.sensors.lidar import Lidar

#: (xy (H, 2) [m], reliable (H,) float, normalised max-axis CI (H,), robot (H,)) of the
#: heard tags, each robot's sorted by that CI
SectorTags = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def obs_layout(cfg: EnvConfig) -> dict[str, slice]:
    """Slices of the observation vector: pose, command, lidar (`lidar_beams`), sectors
    (3 per sector), global; it depends on the config only."""
    B, S = cfg.lidar_beams, cfg.sectors
    n = 6 + B + 3 * S + 3
    return {"pose": slice(0, 4), "command": slice(4, 6), "lidar": slice(6, 6 + B),
            "sectors": slice(6 + B, 6 + B + 3 * S), "global": slice(6 + B + 3 * S, n)}


def planar_boxes(lidar: Lidar) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """What horizontal rays of `lidar` can hit in the model it casts in, when that is boxes
    only (and planes with a vertical normal, which such rays never meet): (centres (G, 3)
    [m], rotations world <- box (G, 3, 3), half sizes (G, 3) [m]); None otherwise. The
    geoms `mujoco.mj_multiRay` tests with the lidar's settings: its groups, static geoms
    included, none excluded, visible ones (alpha > 0)."""
    import mujoco

    from sim.sensors.lidar import LIDAR_GEOM_GROUPS

    m, d, exclude = lidar._model()
    if exclude != -1:
        return None
    on = (np.asarray(LIDAR_GEOM_GROUPS)[m.geom_group] != 0) & (m.geom_rgba[:, 3] != 0)
    R = d.geom_xmat.reshape(-1, 3, 3)
    box = on & (m.geom_type == mujoco.mjtGeom.mjGEOM_BOX)
    flat = on & (m.geom_type == mujoco.mjtGeom.mjGEOM_PLANE) & (np.abs(R[:, 2, 2]) == 1.0)
    if bool((on & ~box & ~flat).any()):
        return None
    g = np.flatnonzero(box)
    return (np.ascontiguousarray(d.geom_xpos[g]), np.ascontiguousarray(R[g]),
            np.ascontiguousarray(m.geom_size[g]))


class Observer:
    """Builds the observations of n robots from their true poses (lidar), estimates and the
    tracker's groups (robot i: group i)."""

    def __init__(self, scene: EnvScene, cfg: EnvConfig, backend: str = "auto") -> None:
        self.scene, self.cfg = scene, cfg
        #: the sectors compiled (`sim.envs.kernels`) or numpy
        self.compiled = use_numba(backend)
        w = scene.world
        #: the observation's lidar: one noise-free planar ring of `lidar_beams` rays
        self.lidar_cfg = scene.scenario.robot.lidar.model_copy(update={
            "beams": cfg.lidar_beams, "channels": 1, "fov_h_deg": 360.0,
            "max_range_m": cfg.lidar_max_range_m, "dropout": 0.0, "range_noise_m": 0.0})
        # cast() draws nothing (noise-free rays), so this generator is never used
        self.lidar = Lidar(w, self.lidar_cfg, np.random.default_rng(0))
        R_bl = w.T_base_lidar[:3, :3]
        #: the lidar model's boxes (centres (G, 3), rotations (G, 3, 3), half sizes (G, 3))
        #: when its rays meet nothing else, for the compiled cast of every robot's rays at
        #: once (`sim.envs.kernels.box_ray_ranges`); None: MuJoCo's casts, robot by robot
        self.boxes: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        if np.array_equal(R_bl[2], [0.0, 0.0, 1.0]) and np.array_equal(R_bl[:2, 2], [0, 0]):
            # the observation's rays stay horizontal at the lidar's height (planar poses)
            self.lidar.cull_to_plane(float(w.T_base_lidar[2, 3]))
            if self.compiled and bool((self.lidar.dirs_lidar[:, 2] == 0.0).all()):
                self.boxes = planar_boxes(self.lidar)
        self.layout = obs_layout(cfg)
        self.size = n = self.layout["global"].stop
        self.space = gym.spaces.Box(-1.0, 1.0, (n,), np.float32)
        #: ((revision, heard_revision, guess_revision), tag rows, `_sector_tags` output)
        self._tags_cache: tuple[tuple[int, int, int], np.ndarray | None,
                                SectorTags | None] | None = None
        #: (reliable, CI arrays of `_sector_tags`, (near, key) bytes, `_sectors` output)
        self._sectors_cache: tuple[np.ndarray, np.ndarray, tuple[bytes, bytes],
                                   np.ndarray] | None = None

    def reset(self) -> None:
        """Forget the cached tag summaries."""
        self._tags_cache = None
        self._sectors_cache = None

    def observe(self, pose_gt: np.ndarray, est: np.ndarray, command: np.ndarray,
                tracker: ReliabilityTracker, t_s: np.ndarray, room_m: np.ndarray | None = None,
                ranges: np.ndarray | None = None) -> np.ndarray:
        """The observations (n, size) float32 of the n robots (every group of the tracker) at
        true poses pose_gt (n, 3), estimated poses est (n, 3), last normalised commands
        (n, 2) and elapsed times t_s (n,) [s]; robots in other scenes than this observer's
        (`sim.envs.core.SceneTable`) give their rooms room_m (n, 2) [m] and their lidar
        ranges (n, B) [m] (-1: none)."""
        cfg = self.cfg
        n = pose_gt.shape[0]
        room = np.broadcast_to(self.scene.room_m, (n, 2)) if room_m is None else room_m
        obs = np.empty((n, self.size), np.float32)
        n_tags = tracker.group_n_tags
        if ranges is not None:
            r = ranges
        else:
            r = self.ranges(pose_gt)
        sec = self._sectors(est, tracker).reshape(n, -1)
        if self.compiled:  # the same values in one compiled pass
            from sim.envs.kernels import observation_rows

            observation_rows(obs, np.ascontiguousarray(est, np.float64),
                             np.ascontiguousarray(room, np.float64),
                             np.ascontiguousarray(command, np.float64), r,
                             float(cfg.lidar_max_range_m), sec, tracker.reliable.reshape(n, -1),
                             tracker.n_reads.reshape(n, -1), np.asarray(t_s, np.float64),
                             float(cfg.time_budget_s), n_tags)
            return obs
        L = self.layout
        obs[:, L["pose"]] = np.column_stack([2 * est[:, 0] / room[:, 0] - 1,
                                             2 * est[:, 1] / room[:, 1] - 1,
                                             np.cos(est[:, 2]), np.sin(est[:, 2])])
        obs[:, L["command"]] = command
        r = np.where(r < 0, cfg.lidar_max_range_m, r)  # (n, B)
        obs[:, L["lidar"]] = np.minimum(np.maximum(r / cfg.lidar_max_range_m, 0.0), 1.0)
        obs[:, L["sectors"]] = sec
        T = np.maximum(n_tags, 1)
        obs[:, L["global"]] = np.column_stack([
            np.count_nonzero(tracker.reliable.reshape(n, -1), axis=1) / T,
            np.count_nonzero(tracker.n_reads.reshape(n, -1), axis=1) / T,
            np.minimum(t_s / cfg.time_budget_s, 1.0)])
        return np.minimum(np.maximum(obs, -1.0, out=obs), 1.0, out=obs)  # np.clip's values

    def ranges(self, pose_gt: np.ndarray) -> np.ndarray:
        """(n, B) lidar ranges [m] (-1: none) of robots at true poses pose_gt (n, 3) in this
        observer's scene."""
        n = pose_gt.shape[0]
        T_wl = planar_se3(pose_gt) @ self.scene.world.T_base_lidar
        if self.boxes is not None:  # every robot's rays in one compiled pass
            from sim.envs.kernels import box_ray_ranges

            r = box_ray_ranges(np.ascontiguousarray(T_wl[:, :3, 3]),
                               np.ascontiguousarray(T_wl[:, :3, :3]), self.lidar.dirs_lidar,
                               *self.boxes)
        else:
            cast = self.lidar.cast
            r = cast(T_wl[0])[0][None] if n == 1 else np.stack([cast(T)[0] for T in T_wl])
        return r

    def _sector_tags(self, tr: ReliabilityTracker) -> SectorTags | None:
        """Per-tag inputs of `_sectors` that change only with the tracker's guesses or CIs:
        (xy (H, 2) [m], reliable (H,) float, normalised max-axis CI (H,), robot (H,)) of the
        heard tags with a finite guess, each robot's sorted by that CI (stable); None when
        there are none."""
        key = (tr.revision, tr.heard_revision, tr.guess_revision)
        c = self._tags_cache
        if c is not None and c[0] == key:
            return c[2]
        g = tr.guess_pos_m(copy=False)
        if c is not None and c[0][:2] == key[:2] and c[1] is not None:
            # same tags and CIs, moved guesses: re-gather the positions
            sel = c[1]
            if bool(np.isfinite(g[sel]).all()):
                out = (g[sel, :2], *c[2][1:]) if c[2] is not None else None
                self._tags_cache = (key, sel, out)
                return out
        heard = tr.heard & finite_rows(g)
        out = None
        rows = None
        if heard.any():
            rows = np.flatnonzero(heard)
            ci_n = np.minimum(np.max(tr.ci_m[rows], axis=1) / (4 * self.cfg.ci_threshold_m),
                              1.0)
            grp = tr.group_of[rows]
            o = np.argsort(ci_n, kind="stable") if tr.n_groups == 1 else \
                np.lexsort((ci_n, grp))
            rows = rows[o]
            out = (g[rows, :2], tr.reliable[rows].astype(float), ci_n[o], grp[o])
        self._tags_cache = (key, rows, out)
        return out

    def _sectors(self, est: np.ndarray, tr: ReliabilityTracker) -> np.ndarray:
        """(n, S, 3) per robot and sector: tags heard n/(n+5), reliable n/(n+5), median
        normalised CI (1 when none)."""
        cfg = self.cfg
        S = cfg.sectors
        n = est.shape[0]
        out = np.zeros((n * S, 3))
        out[:, 2] = 1.0
        tags = self._sector_tags(tr)
        if tags is None:
            return out.reshape(n, S, 3)
        xy, rel_all, ci_all, grp = tags
        if self.compiled:  # the same values in one compiled pass (cheap: no cache needed)
            from sim.envs.kernels import sectors

            return sectors(np.ascontiguousarray(xy), rel_all, ci_all,
                           np.asarray(grp, np.int64), np.ascontiguousarray(est, np.float64),
                           S, float(cfg.sector_range_m)).reshape(n, S, 3)
        e = est[grp]
        d = xy - e[:, :2]
        near = np.hypot(d[:, 0], d[:, 1]) <= cfg.sector_range_m
        if not near.any():
            return out.reshape(n, S, 3)
        d = d[near]
        ang = wrap_pi(np.arctan2(d[:, 1], d[:, 0]) - e[near, 2]) % TWO_PI
        k = np.minimum((ang / (TWO_PI / S)).astype(int), S - 1)
        if n > 1:
            k += grp[near] * S
        # the counts and medians depend only on which tags fall in which sector: reuse the
        # last result while that assignment and the tags' values are unchanged
        ck = (near.tobytes(), k.tobytes())
        c = self._sectors_cache
        if c is not None and c[0] is rel_all and c[1] is ci_all and c[2] == ck:
            return c[3].reshape(n, S, 3).copy()
        nh = np.bincount(k, minlength=n * S)
        nr = np.bincount(k, rel_all[near], minlength=n * S)
        out[:, 0] = nh / (nh + 5.0)
        out[:, 1] = nr / (nr + 5.0)
        # Median per (robot, sector): each robot's tags are sorted by CI, so a stable sort by
        # (robot, sector) orders each run by value; take the middle one or two of each run.
        v = ci_all[near][np.argsort(k, kind="stable")]
        occ = np.flatnonzero(nh)
        start = np.cumsum(nh)[occ] - nh[occ]
        lo, hi = start + (nh[occ] - 1) // 2, start + nh[occ] // 2
        out[occ, 2] = (v[lo] + v[hi]) / 2.0
        self._sectors_cache = (rel_all, ci_all, ck, out.copy())
        return out.reshape(n, S, 3)
