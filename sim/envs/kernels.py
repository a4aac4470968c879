"""Compiled kernels of the env's step (numba), each beside its numpy reference.

- ``track_poses_at``: antenna poses along a planar track, ``PlanarTrack.at`` (linear
  interpolation, clamped) then ``AntennaMounts.poses_at`` in one pass (the same
  operations, no fast-math).

Compiled on first call and cached on disk (``cache=True``). This module imports numba:
callers import it only when ``relock.backend.use_numba`` says so.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["track_poses_at"]

jit = numba.njit(cache=True, error_model="numpy", nogil=True)
helper = numba.njit(cache=True, error_model="numpy", nogil=True, inline="always")


@jit
def track_poses_at(t: np.ndarray, P: np.ndarray, q: np.ndarray, col: np.ndarray,
                   T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(pos (K, 3) [m], R_world_antenna (K, 3, 3)) of antenna column col[k] (mount
    T (A, 4, 4) in the base frame) at time q[k] [s] on the planar track of samples t (N,),
    poses P (N, 3) (x, y, unwrapped yaw)."""
    K = q.shape[0]
    x = np.interp(q, t, P[:, 0])
    y = np.interp(q, t, P[:, 1])
    yaw = np.interp(q, t, P[:, 2])
    pos = np.empty((K, 3))
    R = np.empty((K, 3, 3))
    for k in range(K):
        c, s = math.cos(yaw[k]), math.sin(yaw[k])
        a = col[k]
        for j in range(3):
            R[k, 0, j] = c * T[a, 0, j] - s * T[a, 1, j]
            R[k, 1, j] = s * T[a, 0, j] + c * T[a, 1, j]
            R[k, 2, j] = T[a, 2, j]
        pos[k, 0] = (c * T[a, 0, 3] - s * T[a, 1, 3]) + x[k]
        pos[k, 1] = (s * T[a, 0, 3] + c * T[a, 1, 3]) + y[k]
        pos[k, 2] = T[a, 2, 3]
    return pos, R


@jit
def sectors(xy: np.ndarray, rel: np.ndarray, ci: np.ndarray, ex: float, ey: float,
            eyaw: float, S: int, range_m: float) -> np.ndarray:
    """``Observer._sectors``: (S, 3) per sector around the estimated pose (ex, ey, eyaw) of
    the tags at xy (H, 2) within range_m: heard n/(n+5), reliable (rel (H,) 0/1 summed)
    n/(n+5), median of ci (H,) (sorted ascending) or 1 when none."""
    out = np.zeros((S, 3))
    nh = np.zeros(S, np.int64)
    nr = np.zeros(S)
    H = xy.shape[0]
    k_of = np.full(H, -1, np.int64)
    two_pi = 2.0 * np.pi
    for i in range(H):
        dx = xy[i, 0] - ex
        dy = xy[i, 1] - ey
        if not math.hypot(dx, dy) <= range_m:
            continue
        x = math.atan2(dy, dx) - eyaw
        ang = (x - two_pi * math.floor((x + np.pi) / two_pi)) % two_pi
        k = min(int(ang / (two_pi / S)), S - 1)
        k_of[i] = k
        nh[k] += 1
        nr[k] += rel[i]
    seen = np.zeros(S, np.int64)
    lo = np.zeros(S)
    hi = np.zeros(S)
    for i in range(H):                  # each sector's run in CI order: its middle one or two
        k = k_of[i]
        if k < 0:
            continue
        j = seen[k]
        if j == (nh[k] - 1) // 2:
            lo[k] = ci[i]
        if j == nh[k] // 2:
            hi[k] = ci[i]
        seen[k] = j + 1
    for k in range(S):
        out[k, 0] = nh[k] / (nh[k] + 5.0)
        out[k, 1] = nr[k] / (nr[k] + 5.0)
        out[k, 2] = (lo[k] + hi[k]) / 2.0 if nh[k] > 0 else 1.0
    return out


@jit
def kinematic_step(pose: np.ndarray, v: float, om: float, tau: np.ndarray, bc: np.ndarray,
                   bcos: np.ndarray, bsin: np.ndarray, bh: np.ndarray, radius_m: float,
                   free: np.ndarray) -> tuple[np.ndarray, bool, float]:
    """``KinematicMotion.move``'s exact arc, footprint test and distance: poses (K, 3) after
    driving (v [m/s], om [rad/s]) for times tau (K,) [s] from pose (3,), cut at the first
    colliding substep (held at the pose before it); whether it collided; the distance
    driven [m]. Solid footprints: centres bc (B, 2), yaw cos / sin (B,), half sizes bh (B, 2).
    free (3,) (x, y, clearance [m]; clearance NaN: none) is the disc known free, updated in
    place as ``KinematicMotion.hits`` does."""
    K = tau.shape[0]
    x0, y0, th0 = pose[0], pose[1], pose[2]
    poses = np.empty((K, 3))
    for k in range(K):
        th = th0 + om * tau[k]
        if abs(om) > 1e-9:
            r = v / om
            poses[k, 0] = x0 + r * (math.sin(th) - math.sin(th0))
            poses[k, 1] = y0 - r * (math.cos(th) - math.cos(th0))
        else:
            poses[k, 0] = x0 + v * tau[k] * math.cos(th0)
            poses[k, 1] = y0 + v * tau[k] * math.sin(th0)
        poses[k, 2] = th
    inside = free[2] == free[2] and free[2] > 1e-6
    if inside:
        lim = (free[2] - 1e-6) ** 2
        for k in range(K):
            dx, dy = poses[k, 0] - free[0], poses[k, 1] - free[1]
            if not dx * dx + dy * dy < lim:
                inside = False
                break
    first_hit = -1
    if not inside:
        best, kbest = -np.inf, 0
        for k in range(K):
            c = np.inf
            for b in range(bc.shape[0]):
                dx, dy = poses[k, 0] - bc[b, 0], poses[k, 1] - bc[b, 1]
                du = max(abs(dx * bcos[b] + dy * bsin[b]) - bh[b, 0], 0.0)
                dw = max(abs(-dx * bsin[b] + dy * bcos[b]) - bh[b, 1], 0.0)
                c = min(c, math.sqrt(du * du + dw * dw))
            c -= radius_m
            if c > best:
                best, kbest = c, k
            if c < 0.0 and first_hit < 0:
                first_hit = k
        free[0], free[1], free[2] = poses[kbest, 0], poses[kbest, 1], best
    if first_hit >= 0:
        for k in range(first_hit, K):
            for j in range(3):
                poses[k, j] = poses[first_hit - 1, j] if first_hit > 0 else pose[j]
    dist = 0.0
    px, py = x0, y0
    for k in range(K):
        dx, dy = poses[k, 0] - px, poses[k, 1] - py
        dist += math.sqrt(dx * dx + dy * dy)
        px, py = poses[k, 0], poses[k, 1]
    return poses, first_hit >= 0, dist


@helper
def _clip(x: float, lo: float, hi: float) -> float:
    """``np.clip`` of a scalar (NaN stays NaN)."""
    if x != x:
        return x
    return min(max(x, lo), hi)


@jit
def heading_path(x: float, y: float, th: float, v: float, target: float, tau: np.ndarray,
                 yaw0: float, gain: float, max_turn: float, lanes: int, ox: float, oy: float,
                 lane_gain: float, psi_max: float, sub: int) -> np.ndarray:
    """``InfoPlanner._path``: (M, 3) poses at times tau (M,) [s] of the heading loop towards
    yaw0 + psi at v [m/s] from (x, y, th), ``sub`` exact arcs per interval; psi = target
    (lanes <= 0) or the lane steering clip(lane_gain (target - lateral offset from the axis
    through (ox, oy)), +-psi_max). The same operations as the Python loop."""
    out = np.zeros((tau.shape[0], 3))
    two_pi = 2 * np.pi
    t_prev = 0.0
    for i in range(tau.shape[0]):
        h = (tau[i] - t_prev) / sub
        for _ in range(sub):
            if lanes <= 0:
                psi = target
            else:
                lat = -math.sin(yaw0) * (x - ox) + math.cos(yaw0) * (y - oy)
                psi = _clip(lane_gain * (target - lat), -psi_max, psi_max)
            err = (yaw0 + psi - th + np.pi) % two_pi - np.pi
            om = _clip(gain * err, -max_turn, max_turn)
            th1 = th + om * h
            if abs(om) > 1e-9:
                r = v / om
                x = x + r * (math.sin(th1) - math.sin(th))
                y = y - r * (math.cos(th1) - math.cos(th))
            else:
                x = x + v * h * math.cos(th)
                y = y + v * h * math.sin(th)
            th = th1
        out[i, 0], out[i, 1], out[i, 2] = x, y, th
        t_prev = tau[i]
    return out
