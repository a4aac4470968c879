"""Scripted route baselines as policies over the env's (v, ω) action space.

Each follows a reference heading ψ_ref(s) (relative to its start heading) as a function of
the distance s it has driven, closed-loop on the env's *pose estimate*:
ω = clip(k_ψ · wrap(ψ_ref − ψ)), full speed unless the heading error is large.

- ``straight``: ψ_ref = 0.
- ``v``: one turn: +α for the first half of the path, −α for the second (α from the lateral
  swing `width_m` over half the path the time budget allows).
- ``s``: slalom, lateral offset (width_m/2)·sin(2π s/λ) with `turns` direction changes.
- ``lawnmower``: boustrophedon legs of `leg_m` joined by half-circle turns `spacing_m` apart,
  always stepping to the left (the antennas' side).
Turns are to the left (+y of the robot), towards the side the antennas face. Widths default
to what fits the free room beside the straight line ahead (`lateral_free_m`).
"""

from __future__ import annotations

import numpy as np

from sim.envs.relock_env import as_relock_env
from sim.policies.base import Env, Info


def wrap_heading(a: float) -> float:
    """Angle [rad] wrapped to [-π, π) as (a + π) mod 2π − π: the heading loops' own arithmetic.

    Not `relock.primitives.wrap_pi`, which rounds differently in the last bit: a closed
    heading loop turns that into different episodes (the V route at 0.05 s decisions: 0.8 in
    one step's reward), and the policies' episodes are kept as they are.
    """
    return float((a + np.pi) % (2 * np.pi) - np.pi)


def lateral_free_m(env: Env, pose: np.ndarray, path_m: float, side: float,
                   margin_m: float = 0.1, reach_m: float = 3.0,
                   part: tuple[float, float] = (0.15, 0.85)) -> float:
    """Free lateral room [m] beside the straight line of `path_m` ahead of `pose` (3,):
    the smallest, over the `part` of the line (fractions of its length), distance to the
    left (side=+1) or right (−1) the footprint can move with `margin_m` of clearance."""
    fp = as_relock_env(env).footprint
    s = np.linspace(part[0] * path_m, part[1] * path_m, max(int(path_m / 0.1), 2))
    lat = np.arange(0.0, reach_m + 1e-9, 0.05)
    c, sn = np.cos(pose[2]), np.sin(pose[2])
    x = pose[0] + s[:, None] * c - side * lat[None, :] * sn
    y = pose[1] + s[:, None] * sn + side * lat[None, :] * c
    ok = fp.clearance_m(np.column_stack([x.ravel(), y.ravel()])).reshape(x.shape) >= margin_m
    blocked = ~ok
    first = np.where(blocked.any(axis=1), np.argmax(blocked, axis=1), lat.size)
    return float(lat[max(int(first.min()) - 1, 0)])


class HeadingPolicy:
    """Base: follow ψ_ref(s); subclasses define `psi_ref(s_m)` [rad] and may use `path_m`."""

    name = "heading"

    def __init__(self, gain_1ps: float = 2.0) -> None:
        self.gain_1ps = float(gain_1ps)

    def reset(self, env: Env, info: Info) -> None:
        u = as_relock_env(env)
        self.max_turn = float(u.cfg.max_turn_rad_s)
        self.path_m = float(u.cfg.max_speed_mps * u.cfg.time_budget_s)
        p = np.asarray(info["pose_est"], float)
        self.yaw0 = float(p[2])
        self._last = p.copy()
        self.s_m = 0.0
        self.free_left_m = lateral_free_m(u, p, self.path_m, +1.0)
        self.free_right_m = lateral_free_m(u, p, self.path_m, -1.0)
        self.setup()

    free_left_m = free_right_m = np.inf

    def setup(self) -> None:
        """Derive the pattern's parameters once `path_m` (and the free room) is known."""

    def psi_ref(self, s_m: float) -> float:
        """Reference heading [rad] relative to the start heading after s_m [m] of driving."""
        return 0.0

    def act(self, obs: np.ndarray, info: Info, hold: bool = False) -> np.ndarray:
        """The (v, ω) action of this step; `hold`: keep the robot's lateral offset (drive
        parallel to the axis) whatever the face, still mapping it."""
        p = np.asarray(info["pose_est"], float)
        self.s_m += float(np.hypot(*(p[:2] - self._last[:2])))
        self._last = p.copy()
        # look a little ahead along the pattern (the heading loop lags by ~1/k)
        err = wrap_heading(self.yaw0 + self.psi_ref(self.s_m + 0.05) - p[2])
        om = np.clip(self.gain_1ps * err / self.max_turn, -1.0, 1.0)
        v_frac = 1.0 if abs(err) < 0.6 else max(0.25, float(np.cos(err)))
        return np.array([2.0 * v_frac - 1.0, om], np.float32)


class Straight(HeadingPolicy):
    name = "straight"


class VRoute(HeadingPolicy):
    """One turn: lateral swing `width_m` at mid-path."""

    name = "v"

    def __init__(self, width_m: float | None = None, gain_1ps: float = 2.0) -> None:
        super().__init__(gain_1ps)
        self.width_m = width_m

    def setup(self) -> None:
        w = self.width_m if self.width_m is not None else \
            min(1.0, 0.15 * self.path_m, 0.9 * self.free_left_m)
        self.alpha = float(np.arcsin(np.clip(w / max(self.path_m / 2, 1e-6), 0.0, 0.9)))

    def psi_ref(self, s_m: float) -> float:
        return self.alpha if s_m < self.path_m / 2 else -self.alpha


class Slalom(HeadingPolicy):
    """'S': lateral offset (width_m / 2)·sin(2π s / λ), `turns` direction changes."""

    name = "s"

    def __init__(self, width_m: float | None = None, turns: int = 4,
                 gain_1ps: float = 2.0) -> None:
        super().__init__(gain_1ps)
        self.width_m = width_m
        self.turns = int(turns)

    def setup(self) -> None:
        self.lam = 2.0 * self.path_m / max(self.turns, 1)
        w = self.width_m if self.width_m is not None else \
            min(0.6, 0.1 * self.path_m, 1.8 * min(self.free_left_m, self.free_right_m))
        self.amp = float(np.pi * w / self.lam)

    def psi_ref(self, s_m: float) -> float:
        return float(np.arcsin(np.clip(self.amp * np.cos(2 * np.pi * s_m / self.lam), -0.9, 0.9)))


class Lawnmower(HeadingPolicy):
    """Boustrophedon patrol: legs of `leg_m`, half-circle turns of diameter `spacing_m`."""

    name = "lawnmower"

    def __init__(self, leg_m: float | None = None, spacing_m: float = 0.6,
                 gain_1ps: float = 2.0) -> None:
        super().__init__(gain_1ps)
        self.leg_m = leg_m
        self.spacing_m = float(spacing_m)

    def setup(self) -> None:
        self.leg = self.leg_m if self.leg_m is not None else 0.5 * self.path_m
        self.spacing = min(self.spacing_m, 0.9 * self.free_left_m)
        self.turn = np.pi * max(self.spacing, 0.05) / 2.0

    def psi_ref(self, s_m: float) -> float:
        period = self.leg + self.turn
        k = int(s_m // period)
        r = s_m - k * period
        sign = 1.0 if k % 2 == 0 else -1.0  # left turn from 0 to π, right turn from π to 0
        base = 0.0 if k % 2 == 0 else np.pi
        if r < self.leg:
            return base
        return base + sign * np.pi * (r - self.leg) / self.turn


class FaceMap:
    """Points (along, left) [m] in an axis frame, binned by `along` in `BIN_M` bins.

    `nearest_left` reads only the bins its window overlaps, so a step's query costs the
    points near the robot, not every point of the episode so far. It returns exactly what a
    scan of all the points returns: a point inside the open window lies in one of the bins
    the window's ends fall in or between.
    """

    #: the bins' length along the axis [m]
    BIN_M = 0.5

    def __init__(self) -> None:
        self._bins: dict[int, np.ndarray] = {}  # bin → (n, 2) (along, left) [m]
        self._new: dict[int, list[np.ndarray]] = {}  # bin → points added since it was read

    def __len__(self) -> int:
        return sum(len(a) for a in self._bins.values()) + sum(
            len(c) for cs in self._new.values() for c in cs)

    def add(self, along_m: np.ndarray, left_m: np.ndarray) -> None:
        """Add the points (along_m[i], left_m[i]) [m]."""
        if along_m.size == 0:
            return
        pts = np.column_stack([along_m, left_m])
        k = np.floor(pts[:, 0] / self.BIN_M).astype(np.int64)
        order = np.argsort(k, kind="stable")
        k, pts = k[order], pts[order]
        cut = (np.flatnonzero(np.diff(k)) + 1).tolist()
        for b, i, j in zip(k[[0, *cut]].tolist(), [0, *cut], [*cut, len(k)]):
            self._new.setdefault(b, []).append(pts[i:j])

    def _bin(self, b: int) -> np.ndarray | None:
        new = self._new.pop(b, None)
        if new is not None:
            old = self._bins.get(b)
            self._bins[b] = np.concatenate(new if old is None else [old, *new])
        return self._bins.get(b)

    def nearest_left(self, lo_m: float, hi_m: float, above_m: float) -> float | None:
        """The least `left` [m] above `above_m` of the points with lo_m < along < hi_m;
        None when there is none."""
        best = np.inf
        for b in range(int(np.floor(lo_m / self.BIN_M)), int(np.floor(hi_m / self.BIN_M)) + 1):
            pts = self._bin(b)
            if pts is None:
                continue
            near = (pts[:, 0] > lo_m) & (pts[:, 0] < hi_m) & (pts[:, 1] > above_m)
            if near.any():
                best = min(best, float(pts[near, 1].min()))
        return None if best == np.inf else best


class FaceFollow:
    """Drive along the left row's face in a lane `clearance_m` clear of it, from the lidar.

    The observation's planar lidar (beam k at 2πk/B from the robot's heading, CCW; ranges
    normalised by `lidar_max_range_m`) gives the points its beams hit; placed with the pose
    estimate in the frame of the start heading (the axis), those on the left make a map of
    the left face. The policy follows the axis, steering at most `max_dev_deg` off it
    towards the lane `clearance_m` (plus the footprint's radius) right of the nearest mapped
    point on its left within `window_m` along and `face_seen_m` across (uprights, board
    edges and cartons: the planar lidar sees through a rack between its boards); with none
    (before a row, past its end) it holds its offset. It stops while anything is within
    `stop_m` of the footprint ahead. The heading is closed-loop on the pose estimate
    (deadbeat on ω, turning in place while more than 20° off). The headroom study's "face
    0.40 fast-in" route (`benchmarks/route_headroom.py`), with the lidar instead of the map.
    """

    name = "face"

    def __init__(self, clearance_m: float = 0.40, max_dev_deg: float = 40.0,
                 lookahead_m: float = 0.3, window_m: tuple[float, float] = (-1.0, 1.5),
                 face_seen_m: float = 3.0, stop_m: float = 0.15) -> None:
        self.clearance_m = float(clearance_m)
        self.max_dev = float(np.deg2rad(max_dev_deg))
        self.lookahead_m = float(lookahead_m)
        self.window_m = window_m
        self.face_seen_m = float(face_seen_m)
        self.stop_m = float(stop_m)

    def reset(self, env: Env, info: Info) -> None:
        u = as_relock_env(env)
        self.configure(u.cfg.decision_period_s, u.cfg.max_turn_rad_s, u.cfg.lidar_max_range_m,
                       u.obs_layout["lidar"], u.footprint.radius_m)
        self.start(info["pose_est"])

    def configure(self, decision_period_s: float, max_turn_rad_s: float,
                  lidar_max_range_m: float, lidar: slice, footprint_radius_m: float) -> None:
        """The env's settings the follower needs (what `reset` reads from the env), so that
        it can steer a robot of the vector env, which is not a gymnasium Env of its own."""
        self.dt = float(decision_period_s)
        self.max_turn = float(max_turn_rad_s)
        self.max_range = float(lidar_max_range_m)
        self.lidar = lidar
        self.r_fp = float(footprint_radius_m)

    def start(self, pose_est: np.ndarray) -> None:
        """A new episode from the pose estimate (3,) of its first step: the axis and an
        empty map."""
        p = np.asarray(pose_est, float)
        self.x0, self.y0, self.axis = float(p[0]), float(p[1]), float(p[2])
        #: the map of the points seen on the left, in the axis frame
        self._map = FaceMap()
        #: the lane's lateral offset [m] from the start line the policy last aimed at
        self.lane_m = 0.0

    def _points(self, obs: np.ndarray, rel: float) -> tuple[np.ndarray, np.ndarray]:
        """(along (K,), left (K,)) [m] of the beams that hit, in a frame turned `rel` [rad]
        from the robot's heading (the robot at the origin)."""
        r = np.asarray(obs[self.lidar], float) * self.max_range
        th = 2 * np.pi * np.arange(r.size) / r.size + rel
        hit = r < 0.999 * self.max_range
        return r[hit] * np.cos(th[hit]), r[hit] * np.sin(th[hit])

    def act(self, obs: np.ndarray, info: Info, hold: bool = False) -> np.ndarray:
        """The (v, ω) action of this step; `hold`: keep the robot's lateral offset (drive
        parallel to the axis) whatever the face, still mapping it."""
        p = np.asarray(info["pose_est"], float)
        c, sn = np.cos(self.axis), np.sin(self.axis)
        dx, dy = p[0] - self.x0, p[1] - self.y0
        along, lat = dx * c + dy * sn, -dx * sn + dy * c  # the robot in the axis frame
        x, y = self._points(obs, wrap_heading(p[2] - self.axis))
        left = (y > 0.15) & (y < self.face_seen_m)
        self._map.add(along + x[left], lat + y[left])
        lo, hi = self.window_m
        nearest = None if hold else self._map.nearest_left(along + lo, along + hi, lat + 0.15)
        if nearest is not None:
            self.lane_m = nearest - self.r_fp - self.clearance_m
            err_lat = self.lane_m - lat  # > 0: the lane is further left
        else:
            err_lat = 0.0  # holding, or nothing beside: keep the offset
        dev = float(np.clip(np.arctan2(err_lat, self.lookahead_m), -self.max_dev,
                            self.max_dev))
        err = wrap_heading(self.axis + dev - p[2])
        om = float(np.clip(err / (self.max_turn * self.dt), -1.0, 1.0))
        frac = 1.0 if abs(err) <= 0.35 else 0.0  # a large heading change: in place
        # anything in the footprint's way ahead (robot frame): stop
        xr, yr = self._points(obs, 0.0)
        if bool(np.any((xr > 0) & (xr < self.r_fp + self.stop_m + 0.1)
                       & (np.abs(yr) < self.r_fp + 0.05))):
            frac = 0.0
        return np.array([2.0 * frac - 1.0, om], np.float32)
