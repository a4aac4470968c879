"""Planar helpers of the environment: unicycle arcs, pose tracks, footprint collisions.

Poses are planar (x [m], y [m], yaw [rad]) in the world frame; the base stands on the floor.
"""

from __future__ import annotations

import numpy as np


def arc(pose0: np.ndarray, v_mps: float, omega_rad_s: float, tau_s: np.ndarray) -> np.ndarray:
    """Poses (K, 3) after driving (v, ω) for times tau_s (K,) [s] from pose0 (3,) (exact)."""
    tau = np.asarray(tau_s, float)
    x0, y0, th0 = (float(c) for c in pose0)
    th = th0 + omega_rad_s * tau
    if abs(omega_rad_s) > 1e-9:
        r = v_mps / omega_rad_s
        x = x0 + r * (np.sin(th) - np.sin(th0))
        y = y0 - r * (np.cos(th) - np.cos(th0))
    else:
        x = x0 + v_mps * tau * np.cos(th0)
        y = y0 + v_mps * tau * np.sin(th0)
    return np.column_stack([x, y, th])


class PlanarTrack:
    """Time-stamped planar poses, appended in time order; linear interpolation (yaw unwrapped)."""

    def __init__(self, t0_s: float, pose0: np.ndarray) -> None:
        self._t = [np.array([t0_s], float)]
        self._p = [np.asarray(pose0, float).reshape(1, 3)]
        self._cache: tuple[np.ndarray, np.ndarray] | None = None

    def append(self, t_s: np.ndarray, poses: np.ndarray) -> None:
        t_s = np.asarray(t_s, float)
        if t_s.size == 0:
            return
        poses = np.asarray(poses, float).reshape(-1, 3).copy()
        last = self._p[-1][-1, 2]
        # keep yaw continuous with the stored track (interpolation in unwrapped yaw)
        poses[:, 2] = last + np.unwrap(np.concatenate([[last], poses[:, 2]]))[1:] - last
        self._t.append(t_s)
        self._p.append(poses)
        self._cache = None

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        if self._cache is None:
            self._cache = (np.concatenate(self._t), np.concatenate(self._p))
            self._t, self._p = [self._cache[0]], [self._cache[1]]
        return self._cache

    def trim_before(self, t_s: float) -> None:
        """Forget poses older than t_s, keeping one sample at or before it."""
        t, p = self.arrays()
        k = max(int(np.searchsorted(t, t_s, side="right")) - 1, 0)
        if k > 0:
            self._t, self._p = [t[k:]], [p[k:]]
            self._cache = None

    def at(self, t_s: np.ndarray) -> np.ndarray:
        """(K, 3) poses at times t_s (clamped to the stored range)."""
        t, p = self.arrays()
        q = np.asarray(t_s, float).reshape(-1)
        return np.column_stack([np.interp(q, t, p[:, j]) for j in range(3)])

    @property
    def last(self) -> np.ndarray:
        return self._p[-1][-1].copy()


def planar_se3(poses: np.ndarray) -> np.ndarray:
    """(K, 4, 4) homogeneous base poses of planar poses (K, 3) (z = 0)."""
    poses = np.asarray(poses, float).reshape(-1, 3)
    K = poses.shape[0]
    T = np.zeros((K, 4, 4))
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s, s, c
    T[:, 2, 2] = T[:, 3, 3] = 1.0
    T[:, 0, 3], T[:, 1, 3] = poses[:, 0], poses[:, 1]
    return T


class Footprint:
    """Collision test of the robot's circular footprint against the scene's box footprints.

    Only solids whose vertical extent overlaps [0.05, robot_height_m] count (floor-level
    cassettes under 5 cm do not); the test is exact for circle vs rotated rectangle.
    """

    def __init__(self, solids: list, radius_m: float, robot_height_m: float = 2.1) -> None:
        keep = [s for s in solids
                if s.center_m[2] - s.size_m[2] / 2 < robot_height_m
                and s.center_m[2] + s.size_m[2] / 2 > 0.05]
        self.radius_m = float(radius_m)
        self.c = np.array([s.center_m[:2] for s in keep], float).reshape(-1, 2)
        self.h = np.array([[s.size_m[0] / 2, s.size_m[1] / 2] for s in keep], float).reshape(-1, 2)
        yaw = np.array([s.yaw_rad for s in keep], float)
        self.cos, self.sin = np.cos(yaw), np.sin(yaw)
        self.names = [s.name for s in keep]

    def clearance_m(self, xy: np.ndarray) -> np.ndarray:
        """(K,) distance [m] from each point (K, 2) to the nearest solid, minus the radius."""
        xy = np.asarray(xy, float).reshape(-1, 2)
        if self.c.shape[0] == 0:
            return np.full(xy.shape[0], np.inf)
        d = xy[:, None, :] - self.c[None]  # (K, B, 2)
        u = d[..., 0] * self.cos + d[..., 1] * self.sin
        w = -d[..., 0] * self.sin + d[..., 1] * self.cos
        du = np.maximum(np.abs(u) - self.h[:, 0], 0.0)
        dw = np.maximum(np.abs(w) - self.h[:, 1], 0.0)
        return np.sqrt(du * du + dw * dw).min(axis=1) - self.radius_m

    def hits(self, xy: np.ndarray) -> np.ndarray:
        """(K,) bool: the footprint at each point overlaps a solid."""
        return self.clearance_m(xy) < 0.0
