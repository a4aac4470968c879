"""Compiled kernels of the env's step (numba), each beside its numpy reference.

Every kernel takes the batched shapes of `sim.envs.core.EnvCore` (n robots per call):

- ``track_poses_at``: antenna poses along the robots' planar tracks, ``BatchTrack.at``
  (linear interpolation, clamped) then ``AntennaMounts.poses_at`` in one pass (the same
  operations, no fast-math);
- ``sectors``: the observation's per-robot sector summary (``Observer._sectors``);
- ``kinematic_steps``: the exact arcs, footprint test and distance of
  ``KinematicMotion.move``;
- ``heading_path``: the planner's predicted path (``InfoPlanner._path``);
- ``box_ray_ranges``: the observation's planar lidar rays of every robot against the
  lidar model's boxes (``Observer``; MuJoCo's ``mj_multiRay`` is its reference);
- ``observation_rows``: the rest of ``Observer.observe`` (pose, command, lidar scaling,
  sectors, global progress, the clip) in one pass.

Compiled on first call and cached on disk (``cache=True``). This module imports numba:
callers import it only when ``relock.backend.use_numba`` says so.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["box_ray_ranges", "heading_path", "kinematic_steps", "observation_rows", "sectors",
           "track_poses_at"]

jit = numba.njit(cache=True, error_model="numpy", nogil=True)
helper = numba.njit(cache=True, error_model="numpy", nogil=True, inline="always")


@jit
def track_poses_at(row: np.ndarray, q: np.ndarray, col: np.ndarray, t: np.ndarray,
                   P: np.ndarray, cnt: np.ndarray, T: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(pos (K, 3) [m], R_world_antenna (K, 3, 3)) of antenna column col[k] (mount
    T (A, 4, 4) in the base frame) of robot row[k] at time q[k] [s], on that robot's planar
    track (`sim.envs.geometry.BatchTrack`: samples t (n, W) [s], poses P (n, W, 3) (x, y,
    unwrapped yaw), the first cnt (n,) live): its `at` (np.interp's arithmetic: clamped,
    a sample's own pose at its time) then `AntennaMounts.poses_at`."""
    K = q.shape[0]
    pos = np.empty((K, 3))
    R = np.empty((K, 3, 3))
    pose = np.empty(3)
    for k in range(K):
        r = row[k]
        n = cnt[r]
        x = q[k]
        j = -1                              # the last sample at or before x
        lo, hi = 0, n
        while lo < hi:
            mid = (lo + hi) // 2
            if t[r, mid] <= x:
                lo = mid + 1
            else:
                hi = mid
        j = lo - 1
        if j < 0:
            for d in range(3):
                pose[d] = P[r, 0, d]
        elif j >= n - 1 or t[r, j] == x:
            for d in range(3):
                pose[d] = P[r, j, d]
        else:
            x0 = t[r, j]
            dx = t[r, j + 1] - x0
            for d in range(3):
                y0 = P[r, j, d]
                pose[d] = (P[r, j + 1, d] - y0) / dx * (x - x0) + y0
        c, s = math.cos(pose[2]), math.sin(pose[2])
        a = col[k]
        for j2 in range(3):
            R[k, 0, j2] = c * T[a, 0, j2] - s * T[a, 1, j2]
            R[k, 1, j2] = s * T[a, 0, j2] + c * T[a, 1, j2]
            R[k, 2, j2] = T[a, 2, j2]
        pos[k, 0] = (c * T[a, 0, 3] - s * T[a, 1, 3]) + pose[0]
        pos[k, 1] = (s * T[a, 0, 3] + c * T[a, 1, 3]) + pose[1]
        pos[k, 2] = T[a, 2, 3]
    return pos, R


@jit
def sectors(xy: np.ndarray, rel: np.ndarray, ci: np.ndarray, grp: np.ndarray,
            est: np.ndarray, S: int, range_m: float) -> np.ndarray:
    """``Observer._sectors``: (n S, 3) per robot and sector around robot i's estimated pose
    est[i] (n, 3) (x, y, yaw) of the tags at xy (H, 2) of robot grp (H,) within range_m:
    heard n/(n+5), reliable (rel (H,) 0/1 summed) n/(n+5), median of ci (H,) (each robot's
    sorted ascending) or 1 when none."""
    nS = est.shape[0] * S
    out = np.zeros((nS, 3))
    nh = np.zeros(nS, np.int64)
    nr = np.zeros(nS)
    H = xy.shape[0]
    k_of = np.full(H, -1, np.int64)
    two_pi = 2.0 * np.pi
    for i in range(H):
        g = grp[i]
        dx = xy[i, 0] - est[g, 0]
        dy = xy[i, 1] - est[g, 1]
        if not math.hypot(dx, dy) <= range_m:
            continue
        x = math.atan2(dy, dx) - est[g, 2]
        ang = (x - two_pi * math.floor((x + np.pi) / two_pi)) % two_pi
        k = min(int(ang / (two_pi / S)), S - 1) + g * S
        k_of[i] = k
        nh[k] += 1
        nr[k] += rel[i]
    seen = np.zeros(nS, np.int64)
    lo = np.zeros(nS)
    hi = np.zeros(nS)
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
    for k in range(nS):
        out[k, 0] = nh[k] / (nh[k] + 5.0)
        out[k, 1] = nr[k] / (nr[k] + 5.0)
        out[k, 2] = (lo[k] + hi[k]) / 2.0 if nh[k] > 0 else 1.0
    return out


@jit
def kinematic_steps(pose: np.ndarray, v: np.ndarray, om: np.ndarray, tau: np.ndarray,
                    bc: np.ndarray, bcos: np.ndarray, bsin: np.ndarray, bh: np.ndarray,
                    radius_m: float, free: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``KinematicMotion.move`` of k robots: `kinematic_step` row by row from poses
    (k, 3) with commands v, om (k,) and free discs (k, 3) (clearance <= 1e-6: none), updated
    in place. Returns poses (k, K, 3), collided (k,), distances (k,) [m]."""
    n = pose.shape[0]
    out = np.empty((n, tau.shape[0], 3))
    hit = np.zeros(n, np.bool_)
    dist = np.zeros(n)
    for i in range(n):
        p, h, d = kinematic_step(pose[i], v[i], om[i], tau, bc, bcos, bsin, bh, radius_m,
                                 free[i])
        out[i] = p
        hit[i] = h
        dist[i] = d
    return out, hit, dist


@jit
def kinematic_steps_rows(pose: np.ndarray, v: np.ndarray, om: np.ndarray, tau: np.ndarray,
                         bc: np.ndarray, bcos: np.ndarray, bsin: np.ndarray, bh: np.ndarray,
                         lo: np.ndarray, hi: np.ndarray, radius_m: float, free: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`kinematic_steps` of k robots in different scenes: row i against the solid
    footprints lo[i]:hi[i] (k,) of the stacked boxes (each scene's boxes in a run)."""
    n = pose.shape[0]
    out = np.empty((n, tau.shape[0], 3))
    hit = np.zeros(n, np.bool_)
    dist = np.zeros(n)
    for i in range(n):
        a, b = lo[i], hi[i]
        p, h, d = kinematic_step(pose[i], v[i], om[i], tau, bc[a:b], bcos[a:b], bsin[a:b],
                                 bh[a:b], radius_m, free[i])
        out[i] = p
        hit[i] = h
        dist[i] = d
    return out, hit, dist


@jit
def kinematic_step(pose: np.ndarray, v: float, om: float, tau: np.ndarray, bc: np.ndarray,
                   bcos: np.ndarray, bsin: np.ndarray, bh: np.ndarray, radius_m: float,
                   free: np.ndarray) -> tuple[np.ndarray, bool, float]:
    """``KinematicMotion.move``'s exact arc, footprint test and distance: poses (K, 3) after
    driving (v [m/s], om [rad/s]) for times tau (K,) [s] from pose (3,), cut at the first
    colliding substep (held at the pose before it); whether it collided; the distance
    driven [m]. Solid footprints: centres bc (B, 2), yaw cos / sin (B,), half sizes bh (B, 2).
    free (3,) (x, y, clearance [m]; clearance NaN: none) is the disc known free, updated in
    place as ``KinematicMotion.hits`` does (clearance <= 1e-6, -1 or NaN: none)."""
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


@jit
def box_ray_ranges_rows(origin: np.ndarray, Rw: np.ndarray, dirs: np.ndarray, bc: np.ndarray,
                        bR: np.ndarray, bh: np.ndarray, lo: np.ndarray, hi: np.ndarray
                        ) -> np.ndarray:
    """`box_ray_ranges` of n sensors in different scenes: sensor i's rays against the boxes
    lo[i]:hi[i] (n,) of the stacked boxes (each scene's boxes in a run)."""
    n, B = origin.shape[0], dirs.shape[0]
    out = np.empty((n, B))
    for i in range(n):
        a, b = lo[i], hi[i]
        out[i] = box_ray_ranges(origin[i:i + 1], Rw[i:i + 1], dirs, bc[a:b], bR[a:b],
                                bh[a:b])[0]
    return out


@jit
def box_ray_ranges(origin: np.ndarray, Rw: np.ndarray, dirs: np.ndarray, bc: np.ndarray,
                   bR: np.ndarray, bh: np.ndarray) -> np.ndarray:
    """Ranges (n, B) [m] of rays dirs (B, 3) (unit, in the sensor frame) cast from n sensor
    poses (origins (n, 3) [m], rotations Rw (n, 3, 3) world <- sensor) to the nearest of
    the boxes (centres bc (G, 3) [m], rotations bR (G, 3, 3) world <- box, half sizes
    bh (G, 3) [m]); -1 where a ray hits none. A ray starting inside a box hits its exit
    face (`mujoco.mj_ray`'s boxes, by the slab test).

    Each sensor's boxes are walked nearest first (by the distance to their bounding
    sphere, a lower bound of any hit's range) and a ray's walk stops at the first box whose
    bound is beyond its nearest hit so far: the same ranges as testing every box (the
    minimum over the boxes, the same slab test)."""
    n, B, G = origin.shape[0], dirs.shape[0], bc.shape[0]
    out = np.full((n, B), -1.0)
    lo = np.empty((G, 3))
    lv = np.empty(3)
    bound = np.empty(G)
    rad = np.empty(G)
    for g in range(G):
        rad[g] = math.sqrt(bh[g, 0] * bh[g, 0] + bh[g, 1] * bh[g, 1] + bh[g, 2] * bh[g, 2])
    for i in range(n):
        for g in range(G):
            px = origin[i, 0] - bc[g, 0]
            py = origin[i, 1] - bc[g, 1]
            pz = origin[i, 2] - bc[g, 2]
            for a in range(3):  # into the box frame (R^T)
                lo[g, a] = bR[g, 0, a] * px + bR[g, 1, a] * py + bR[g, 2, a] * pz
            bound[g] = math.sqrt(px * px + py * py + pz * pz) - rad[g]
        order = np.argsort(bound)
        for b in range(B):
            vx = Rw[i, 0, 0] * dirs[b, 0] + Rw[i, 0, 1] * dirs[b, 1] + Rw[i, 0, 2] * dirs[b, 2]
            vy = Rw[i, 1, 0] * dirs[b, 0] + Rw[i, 1, 1] * dirs[b, 1] + Rw[i, 1, 2] * dirs[b, 2]
            vz = Rw[i, 2, 0] * dirs[b, 0] + Rw[i, 2, 1] * dirs[b, 1] + Rw[i, 2, 2] * dirs[b, 2]
            best = np.inf
            for k in range(G):
                g = order[k]
                if bound[g] > best * (1.0 + 1e-9) + 1e-9:
                    break  # this box and every later one lie beyond the nearest hit
                for a in range(3):
                    lv[a] = bR[g, 0, a] * vx + bR[g, 1, a] * vy + bR[g, 2, a] * vz
                t0, t1 = -np.inf, np.inf
                hit = True
                for a in range(3):
                    h = bh[g, a]
                    if lv[a] == 0.0:
                        if abs(lo[g, a]) > h:
                            hit = False
                            break
                        continue
                    ta = (-h - lo[g, a]) / lv[a]
                    tb = (h - lo[g, a]) / lv[a]
                    if ta > tb:
                        ta, tb = tb, ta
                    t0 = max(t0, ta)
                    t1 = min(t1, tb)
                    if t0 > t1:
                        hit = False
                        break
                if not hit or t1 < 0.0:
                    continue
                t = t0 if t0 >= 0.0 else t1
                if t < best:
                    best = t
            if best < np.inf:
                out[i, b] = best
    return out


@jit
def observation_rows(obs: np.ndarray, est: np.ndarray, room: np.ndarray, command: np.ndarray,
                     ranges: np.ndarray, max_range_m: float, sectors: np.ndarray,
                     reliable: np.ndarray, n_reads: np.ndarray, t_s: np.ndarray,
                     budget_s: float, n_tags: np.ndarray) -> None:
    """``Observer.observe``'s rows into obs (n, 6 + B + 3 S + 3) float32: pose estimates
    est (n, 3) in each robot's room (n, 2) [m], commands (n, 2), lidar ranges (n, B) [m]
    (-1: none), sector summaries (n, 3 S), each robot's tags' verdicts reliable and read
    counts n_reads (n, T) (its first n_tags[i] known, the rest padding), elapsed times t_s
    (n,) [s] of budget_s; the numpy path's operations, then clipped to [-1, 1] in float32
    (NaN kept)."""
    n, B, S3, T = est.shape[0], ranges.shape[1], sectors.shape[1], reliable.shape[1]
    for i in range(n):
        Tn = max(n_tags[i], 1)
        row = np.empty(obs.shape[1])
        row[0] = 2 * est[i, 0] / room[i, 0] - 1
        row[1] = 2 * est[i, 1] / room[i, 1] - 1
        row[2] = math.cos(est[i, 2])
        row[3] = math.sin(est[i, 2])
        row[4] = command[i, 0]
        row[5] = command[i, 1]
        for b in range(B):
            r = ranges[i, b]
            if r < 0:
                r = max_range_m
            row[6 + b] = min(max(r / max_range_m, 0.0), 1.0)
        for k in range(S3):
            row[6 + B + k] = sectors[i, k]
        nr = 0
        nh = 0
        for t in range(T):
            nr += reliable[i, t]
            nh += n_reads[i, t] != 0
        g = 6 + B + S3
        row[g] = nr / Tn
        row[g + 1] = nh / Tn
        row[g + 2] = min(t_s[i] / budget_s, 1.0)
        for k in range(obs.shape[1]):
            x = np.float32(row[k])
            if x < -1.0:
                x = np.float32(-1.0)
            elif x > 1.0:
                x = np.float32(1.0)
            obs[i, k] = x
