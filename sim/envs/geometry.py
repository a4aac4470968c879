"""Planar helpers of the environment: unicycle arcs, pose tracks, planar compositions,
antenna poses of base poses, footprint collisions.

Poses are planar (x [m], y [m], yaw [rad]) in the world frame; the base stands on the floor.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from scenarios import Solid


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


class BatchTrack:
    """Time-stamped planar poses of n robots, appended in time order per robot; linear
    interpolation in unwrapped yaw, with `np.interp`'s arithmetic row by row.

    Row i keeps its live samples in `t[i, :cnt[i]]`, `p[i, :cnt[i]]` (the rest of `t` is
    +inf); `trim_before` forgets a row's samples older than a time, keeping one sample at or
    before it, so the buffers stay a few steps wide.
    """

    def __init__(self, n: int, cap: int = 8) -> None:
        self.t = np.full((n, cap), np.inf)  # (n, W) [s]
        self.p = np.zeros((n, cap, 3))  # (n, W, 3)
        self.cnt = np.zeros(n, np.int64)

    def start(self, rows: np.ndarray, t0_s: np.ndarray, pose0: np.ndarray) -> None:
        """Rows `rows` (k,) restart with one sample each: times t0_s (k,), poses (k, 3)."""
        self.t[rows] = np.inf
        self.t[rows, 0] = t0_s
        self.p[rows, 0] = pose0
        self.cnt[rows] = 1

    def _grow(self, need: int) -> None:
        W = self.t.shape[1]
        if need <= W:
            return
        cap = max(need, 2 * W)
        n = self.t.shape[0]
        t = np.full((n, cap), np.inf)
        p = np.zeros((n, cap, 3))
        t[:, :W], p[:, :W] = self.t, self.p
        self.t, self.p = t, p

    def append(self, rows: np.ndarray, t_s: np.ndarray, poses: np.ndarray) -> None:
        """Append to rows (k,) the samples t_s (k, m) [s], poses (k, m, 3); each row's yaw is
        kept continuous with its stored track (np.unwrap's arithmetic)."""
        k, m = t_s.shape
        if k == 0 or m == 0:
            return
        cnt = self.cnt[rows]
        self._grow(int(cnt.max()) + m)
        last = self.p[rows, cnt - 1, 2]  # (k,)
        yaw = poses[:, :, 2]
        if m == 1:
            step = yaw[:, 0] - last
        else:
            step = np.empty((k, m))
            step[:, 0] = yaw[:, 0] - last
            np.subtract(yaw[:, 1:], yaw[:, :-1], out=step[:, 1:])
        if bool((np.abs(step) < np.pi).all()):
            u = yaw  # what np.unwrap gives when no step reaches π (its corrections are 0)
        else:
            full = np.empty((k, m + 1))
            full[:, 0] = last
            full[:, 1:] = yaw
            u = np.unwrap(full, axis=1)[:, 1:]
        cols = cnt[:, None] + np.arange(m)  # (k, m)
        r = np.asarray(rows)[:, None]
        self.t[r, cols] = t_s
        self.p[r, cols, :2] = poses[:, :, :2]
        self.p[r, cols, 2] = last[:, None] + u - last[:, None]
        self.cnt[rows] = cnt + m

    def trim_before(self, rows: np.ndarray, t_s: np.ndarray) -> None:
        """Forget the samples of rows (k,) older than t_s (k,) [s], keeping one at or before
        it."""
        rows = np.asarray(rows)
        if rows.size == 1:  # one row: a slice of its samples
            r0, c = int(rows[0]), int(self.cnt[rows[0]])
            k = max(int(np.searchsorted(self.t[r0, :c], float(np.asarray(t_s).reshape(-1)[0]),
                                        side="right")) - 1, 0)
            if k:
                self.t[r0, :c - k] = self.t[r0, k:c]
                self.t[r0, c - k:c] = np.inf
                self.p[r0, :c - k] = self.p[r0, k:c]
                self.cnt[r0] = c - k
            return
        T = self.t[rows]
        drop = np.maximum(np.count_nonzero(T <= np.asarray(t_s)[:, None], axis=1) - 1, 0)
        if not drop.any():
            return
        W = T.shape[1]
        idx = np.arange(W)[None, :] + drop[:, None]
        ok = idx < W
        idx = np.minimum(idx, W - 1)
        r = np.asarray(rows)[:, None]
        self.t[rows] = np.where(ok, np.take_along_axis(T, idx, axis=1), np.inf)
        self.p[rows] = self.p[r, idx]
        self.cnt[rows] = self.cnt[rows] - drop

    def at(self, rows: np.ndarray, t_s: np.ndarray) -> np.ndarray:
        """(K, 3) poses of rows[k] at times t_s[k] (clamped to each row's stored range)."""
        q = np.asarray(t_s, float).reshape(-1)
        rows = np.asarray(rows)
        if rows.size and (self.t.shape[0] == 1 or bool((rows == rows[0]).all())):
            r0 = int(rows[0])  # one row: np.interp itself (the arithmetic below is its own)
            c = int(self.cnt[r0])
            t, p = self.t[r0, :c], self.p[r0, :c]
            out1 = np.empty((q.size, 3))
            for j in range(3):
                out1[:, j] = np.interp(q, t, p[:, j])
            return out1
        T = self.t[rows]  # (K, W)
        j = np.count_nonzero(T <= q[:, None], axis=1) - 1  # the last sample at or before q
        last = self.cnt[rows] - 1
        j0 = np.maximum(j, 0)
        ar = np.arange(q.size)
        x0 = T[ar, j0]
        out = self.p[rows, j0]  # (K, 3): fp[0] before the range, fp[j] at a sample
        mid = np.flatnonzero((j >= 0) & (j < last) & (x0 != q))
        if mid.size:
            rm = np.asarray(rows)[mid]
            jm = j0[mid]
            y0, y1 = out[mid], self.p[rm, jm + 1]
            xm0 = x0[mid]
            slope = (y1 - y0) / (T[mid, jm + 1] - xm0)[:, None]
            out[mid] = slope * (q[mid] - xm0)[:, None] + y0
        return out

    def last(self, rows: np.ndarray | None = None) -> np.ndarray:
        """(k, 3) the newest pose of each row (copies)."""
        if rows is None:
            return self.p[np.arange(self.cnt.size), self.cnt - 1]
        return self.p[rows, self.cnt[rows] - 1]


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


def compose_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Planar pose compositions a ∘ b, row by row: a, b (K, 3); yaw not wrapped.

    (slam's planar compose is private and one pose at a time, with a wrapped yaw.)"""
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    return np.column_stack([a[:, 0] + c * b[:, 0] - s * b[:, 1],
                            a[:, 1] + s * b[:, 0] + c * b[:, 1], a[:, 2] + b[:, 2]])


def between_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Planar relative poses a⁻¹ ∘ b, row by row: a, b (K, 3); yaw not wrapped."""
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    return np.column_stack([c * dx + s * dy, -s * dx + c * dy, b[:, 2] - a[:, 2]])


class AntennaMounts:
    """World poses of the robot's antennas at planar base poses (the base has z = 0 and no
    tilt): `T_base_antenna` (A, 4, 4), one per antenna column."""

    def __init__(self, T_base_antenna: np.ndarray) -> None:
        self.T = np.asarray(T_base_antenna, float).reshape(-1, 4, 4)  # (A, 4, 4)
        self._rows = tuple(np.ascontiguousarray(self.T[:, i]) for i in range(3))  # (A, 4) each

    def poses(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(pos (K, A, 3), R_world_antenna (K, A, 3, 3)) of every antenna at planar base
        poses p (K, 3)."""
        c, s = np.cos(p[:, 2])[:, None, None], np.sin(p[:, 2])[:, None, None]
        M = self.T
        # Rows of planar_se3(p) @ M, written out.
        rows = np.empty((p.shape[0], M.shape[0], 3, 4))
        rows[:, :, 0] = c * M[None, :, 0] - s * M[None, :, 1]
        rows[:, :, 1] = s * M[None, :, 0] + c * M[None, :, 1]
        rows[:, :, 2] = M[None, :, 2]
        rows[:, :, 0, 3] += p[:, 0, None]
        rows[:, :, 1, 3] += p[:, 1, None]
        return rows[..., 3], rows[..., :3]

    def poses_at(self, p: np.ndarray, col: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(pos (K, 3), R_world_antenna (K, 3, 3)) of antenna column col[k] at planar base
        pose p[k] (K, 3) (`poses`' arithmetic, one antenna per pose)."""
        c, s = np.cos(p[:, 2])[:, None], np.sin(p[:, 2])[:, None]
        m0, m1, m2 = self._rows
        col = np.asarray(col, np.intp)
        M0, M1 = m0[col], m1[col]  # (K, 4) rows 0 and 1 of each pose's mount
        rows = np.empty((p.shape[0], 3, 4))
        rows[:, 0] = c * M0 - s * M1
        rows[:, 1] = s * M0 + c * M1
        rows[:, 2] = m2[col]
        rows[:, 0, 3] += p[:, 0]
        rows[:, 1, 3] += p[:, 1]
        return rows[..., 3], rows[..., :3]


class Footprint:
    """Collision test of the robot's circular footprint against the scene's box footprints.

    Only solids whose vertical extent overlaps [0.05, robot_height_m] count (floor-level
    cassettes under 5 cm do not); the test is exact for circle vs rotated rectangle.
    """

    def __init__(self, solids: Sequence[Solid], radius_m: float,
                 robot_height_m: float = 2.1) -> None:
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
