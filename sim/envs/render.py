"""Top-down RGB frames of an env's robots (``render_mode="rgb_array"``), drawn with numpy.

A frame (H, W, 3) uint8 shows one robot's copy of the scene, x to the right and y up, at
`px_per_m` pixels per metre (at most `max_px` pixels along the longer side):
- the obstacles' footprints (grey), the room's outline;
- each solved tag's estimate (blue dot) with its CI95 ellipse in x-y (blue outline);
- the tags at their true positions (on top): unheard dark grey, heard orange, reliable
  green;
- the robot's path (the true poses at the frames drawn so far this episode, dark grey);
- the robot: its footprint disc (red) with a heading tick at the true pose, and the pose
  estimate (black ring).
"""

from __future__ import annotations

import numpy as np

from sim.envs.core import EnvCore
from sim.envs.scene import EnvScene

_BG = (255, 255, 255)
_SOLID = (200, 200, 200)
_WALL = (60, 60, 60)
_UNHEARD = (95, 95, 95)
_HEARD = (245, 150, 20)
_RELIABLE = (30, 170, 60)
_EST = (40, 90, 220)
_PATH = (90, 90, 90)
_ROBOT = (220, 30, 30)
_EST_POSE = (0, 0, 0)


class TopDown:
    """Frames of the robots of an `EnvCore` (robot i's copy of the scene per call)."""

    def __init__(self, core: EnvCore, max_px: int = 480, scene: EnvScene | None = None
                 ) -> None:
        self.core = core
        #: the scene drawn (a mixed core's robots: the scene of the robots drawn)
        self.scene = core.scene if scene is None else scene
        room = self.scene.room_m
        self.px_per_m = float(max_px / max(float(room[0]), float(room[1])))
        self.W = max(int(np.ceil(room[0] * self.px_per_m)), 8)
        self.H = max(int(np.ceil(room[1] * self.px_per_m)), 8)
        self._bg = self._background()
        self._paths: list[list[np.ndarray]] = [[] for _ in range(core.n)]
        self._last_t = np.full(core.n, np.inf)

    def _px(self, xy: np.ndarray) -> np.ndarray:
        """(K, 2) float pixel (column, row) of world points (K, 2) [m]."""
        xy = np.asarray(xy, float).reshape(-1, 2)
        return np.column_stack([xy[:, 0] * self.px_per_m,
                                self.H - 1 - xy[:, 1] * self.px_per_m])

    def _world(self) -> tuple[np.ndarray, np.ndarray]:
        """(H, W) world x and y [m] of every pixel centre."""
        c = np.arange(self.W) / self.px_per_m
        r = (self.H - 1 - np.arange(self.H)) / self.px_per_m
        return np.meshgrid(c, r)

    def _background(self) -> np.ndarray:
        img = np.empty((self.H, self.W, 3), np.uint8)
        img[:] = _BG
        fp = self.scene.footprint
        X, Y = self._world()
        for c, h, cs, sn in zip(fp.c, fp.h, fp.cos, fp.sin):
            dx, dy = X - c[0], Y - c[1]
            u, w = dx * cs + dy * sn, -dx * sn + dy * cs
            img[(np.abs(u) <= h[0]) & (np.abs(w) <= h[1])] = _SOLID
        img[[0, -1], :] = _WALL
        img[:, [0, -1]] = _WALL
        return img

    def _disc(self, img: np.ndarray, xy: np.ndarray, r_px: float, color: tuple[int, ...],
              ring: float = 0.0) -> None:
        """Discs (or rings of width `ring` px) of radius r_px at world points xy (K, 2)."""
        R = int(np.ceil(r_px)) + 1
        off = np.arange(-R, R + 1)
        dc, dr = np.meshgrid(off, off)
        d = np.hypot(dc, dr)
        sel = (d <= r_px) & (d >= r_px - ring) if ring > 0 else d <= r_px
        dc, dr = dc[sel], dr[sel]
        p = np.rint(self._px(xy)).astype(int)
        cc = (p[:, 0, None] + dc[None]).ravel()
        rr = (p[:, 1, None] + dr[None]).ravel()
        ok = (cc >= 0) & (cc < self.W) & (rr >= 0) & (rr < self.H)
        img[rr[ok], cc[ok]] = color

    def _polyline(self, img: np.ndarray, xy: np.ndarray, color: tuple[int, ...]) -> None:
        """A polyline through world points xy (K, 2), one pixel wide."""
        if xy.shape[0] < 2:
            return
        p = self._px(xy)
        seg = np.diff(p, axis=0)
        n = np.maximum(np.ceil(np.abs(seg).max(axis=1)), 1).astype(int)
        s = np.concatenate([np.arange(k) / k for k in n])
        i = np.repeat(np.arange(n.size), n)
        q = np.rint(p[i] + s[:, None] * seg[i]).astype(int)
        ok = (q[:, 0] >= 0) & (q[:, 0] < self.W) & (q[:, 1] >= 0) & (q[:, 1] < self.H)
        img[q[ok, 1], q[ok, 0]] = color

    def frame(self, i: int) -> np.ndarray:
        """Robot i's frame (H, W, 3) uint8."""
        core = self.core
        img = self._bg.copy()
        t = float(core.t_s[i])
        if t < self._last_t[i]:  # a new episode
            self._paths[i] = []
        self._last_t[i] = t
        pose = core.motion.pose[i].copy()
        self._paths[i].append(pose)
        tr = core.tracker
        T = tr.tags_per_group
        truth = self.scene.truth_pos_m[:, :2]
        rows = slice(i * T, i * T + truth.shape[0])  # a mixed core's padding rows after
        heard = tr.heard[rows]
        rel = tr.reliable[rows]
        pos, ci = tr.pos_m[rows], tr.ci_m[rows]
        solved = np.all(np.isfinite(pos), axis=1) & np.all(np.isfinite(ci[:, :2]), axis=1)
        ang = np.linspace(0.0, 2 * np.pi, 48)
        for p, c in zip(pos[solved], ci[solved]):
            ell = p[None, :2] + np.column_stack([c[0] * np.cos(ang), c[1] * np.sin(ang)])
            self._polyline(img, ell, _EST)
        if solved.any():
            self._disc(img, pos[solved, :2], max(1.0, 0.012 * self.px_per_m), _EST)
        dot = max(1.5, 0.02 * self.px_per_m)
        for mask, color in ((~heard, _UNHEARD), (heard & ~rel, _HEARD), (rel, _RELIABLE)):
            if mask.any():
                self._disc(img, truth[mask], dot, color)
        path = np.array(self._paths[i])[:, :2]
        self._polyline(img, path, _PATH)
        r_px = self.scene.scenario.robot.footprint_radius_m * self.px_per_m
        self._disc(img, pose[None, :2], r_px, _ROBOT)
        tip = pose[:2] + 1.3 * self.scene.scenario.robot.footprint_radius_m * np.array(
            [np.cos(pose[2]), np.sin(pose[2])])
        self._polyline(img, np.vstack([pose[:2], tip]), _EST_POSE)
        est = core.motion.est.last(np.array([i]))[0]
        self._disc(img, est[None, :2], max(2.0, 0.4 * r_px), _EST_POSE, ring=1.5)
        return img
