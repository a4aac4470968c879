"""The env's two motion backends (its "physics") for n robots at once: how a (v, ω) command
per robot moves it over one decision period, the true planar tracks, the pose estimates'
tracks and the collision test.

- `KinematicMotion` (fidelity "fast"): exact unicycle arcs, no physics, every robot in one
  array operation; the estimate is the truth (pose_source "gt": one shared track) or
  dead-reckoned wheel odometry (one `WheelOdometry` per robot).
- `PhysicsMotion` (fidelity "full"): MuJoCo with the wheel actuators, one `MjData` per
  robot on the scene's model; the estimate is wheel odometry fused with lidar odometry
  (`sim.envs.localisation`).

Rows are robots; every method takes the rows it acts on (k,) and per-row arrays (k, ...).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import mujoco
import numpy as np

from relock.backend import use_numba
from sim.envs.config import EnvConfig
from sim.envs.geometry import BatchTrack
from sim.envs.localisation import LidarLocaliser
from sim.envs.scene import EnvScene
from sim.robot import TRACK_M, WHEEL_RADIUS_M, wheel_speeds
from sim.sensors.odometry import WheelOdometry
from sim.world import World


class Motion:
    """Common state of n robots: the true tracks `gt`, the estimates' `est` (the same object
    when the estimate is the truth), the true poses `pose` (n, 3) and the distance driven
    this episode `distance_m` (n,)."""

    def __init__(self, scene: EnvScene, cfg: EnvConfig, n: int) -> None:
        self.scene = scene
        self.cfg = cfg
        self.n = n
        self.shared_track = False
        self.pose = np.tile(scene.pose0, (n, 1))
        self.gt = self.est = BatchTrack(n)
        self.distance_m = np.zeros(n)
        #: a mixed core's scenes (`sim.envs.core.SceneTable`): each robot's solids are its
        #: own scene's (None: every robot in `scene`)
        self.table: Any = None

    def _start_tracks(self) -> None:
        self.gt = BatchTrack(self.n)
        self.est = self.gt if self.shared_track else BatchTrack(self.n)

    def reset(self, rows: np.ndarray, poses: np.ndarray,
              rngs: list[dict[str, np.random.Generator]]) -> None:
        """Start an episode for rows (k,) at planar poses (k, 3), with each row's generators."""
        self.pose[rows] = poses
        self.gt.start(rows, np.zeros(rows.size), poses)
        if not self.shared_track:
            self.est.start(rows, np.zeros(rows.size), poses)
        self.distance_m[rows] = 0.0

    def move(self, rows: np.ndarray, v_mps: np.ndarray, omega_rad_s: np.ndarray,
             t0_s: np.ndarray, dt_s: float) -> np.ndarray:
        """Drive rows (k,) with (v, ω) (k,) each from t0_s (k,) for dt_s [s]; (k,) True
        where the footprint hit a solid."""
        raise NotImplementedError

    def trim_before(self, rows: np.ndarray, t_s: np.ndarray) -> None:
        """Forget track samples of rows older than t_s (k,) (the reader never looks back
        further)."""
        self.gt.trim_before(rows, t_s)
        if not self.shared_track:
            self.est.trim_before(rows, t_s)


def arcs(pose0: np.ndarray, v_mps: np.ndarray, omega_rad_s: np.ndarray,
         tau_s: np.ndarray) -> np.ndarray:
    """Poses (k, m, 3) after driving (v, ω) (k,) for times tau_s (m,) [s] from poses
    pose0 (k, 3) (exact unicycle arcs; `geometry.arc` row by row)."""
    x0, y0, th0 = pose0[:, 0, None], pose0[:, 1, None], pose0[:, 2, None]
    v, om = v_mps[:, None], omega_rad_s[:, None]
    th = th0 + om * tau_s[None, :]
    turn = np.abs(omega_rad_s) > 1e-9
    out = np.empty((pose0.shape[0], tau_s.size, 3))
    out[:, :, 2] = th
    if turn.all():  # every row turning (the common case): no row selection
        r = v / om
        out[:, :, 0] = x0 + r * (np.sin(th) - np.sin(th0))
        out[:, :, 1] = y0 - r * (np.cos(th) - np.cos(th0))
        return out
    if turn.any():
        t = np.flatnonzero(turn)
        r = v[t] / om[t]
        out[t, :, 0] = x0[t] + r * (np.sin(th[t]) - np.sin(th0[t]))
        out[t, :, 1] = y0[t] - r * (np.cos(th[t]) - np.cos(th0[t]))
    if not turn.all():
        s = np.flatnonzero(~turn)
        vt = v[s] * tau_s[None, :]
        out[s, :, 0] = x0[s] + vt * np.cos(th0[s])
        out[s, :, 1] = y0[s] + vt * np.sin(th0[s])
    return out


class KinematicMotion(Motion):
    """Exact arcs sampled at `track_rate_hz`; a collision stops the robot at the last free
    sample. Odometry poses (pose_source "odometry") integrate the wheel angles the arc implies
    through the scenario's noisy wheel odometry."""

    def __init__(self, scene: EnvScene, cfg: EnvConfig, n: int) -> None:
        super().__init__(scene, cfg, n)
        self.shared_track = cfg.pose_source == "gt"
        self._start_tracks()
        self._tau: tuple[float, np.ndarray] | None = None  # (dt, sample times (m,))
        #: per row a disc (x, y, clearance [m]) known free of solids; clearance -1: none
        self._free = np.full((n, 3), -1.0)
        self._odo: list[WheelOdometry | None] = [None] * n
        self._enc = np.zeros((n, 2))  # wheel angles [rad] (left, right)
        #: the arcs, footprint test and distance compiled (`sim.envs.kernels`) or numpy
        #: (odometry poses always take the numpy path)
        self.compiled = use_numba("auto")

    def reset(self, rows: np.ndarray, poses: np.ndarray,
              rngs: list[dict[str, np.random.Generator]]) -> None:
        super().reset(rows, poses, rngs)
        self._free[rows] = -1.0
        self._enc[rows] = 0.0
        if not self.shared_track:
            for i, p, g in zip(rows.tolist(), poses, rngs):
                self._odo[i] = WheelOdometry(self.scene.scenario.robot.odometry, g["odometry"],
                                             (float(p[0]), float(p[1]), float(p[2])),
                                             self._enc[i].copy())

    def _substeps(self, dt: float) -> np.ndarray:
        c = self._tau
        if c is None or c[0] != dt:
            n = max(1, int(round(dt * self.cfg.track_rate_hz)))
            c = self._tau = (dt, np.linspace(dt / n, dt, n))
        return c[1]

    def move(self, rows: np.ndarray, v_mps: np.ndarray, omega_rad_s: np.ndarray,
             t0_s: np.ndarray, dt_s: float) -> np.ndarray:
        tau = self._substeps(dt_s)
        pose = self.pose[rows]
        t = t0_s[:, None] + tau[None, :]
        if self.compiled and self.shared_track:  # arcs, footprint test, distance compiled
            from sim.envs.kernels import kinematic_steps

            fp = self.scene.footprint
            free = self._free[rows]
            if self.table is None:
                poses, hit_k, dist = kinematic_steps(
                    np.ascontiguousarray(pose, np.float64), np.asarray(v_mps, np.float64),
                    np.asarray(omega_rad_s, np.float64), tau, fp.c, fp.cos, fp.sin, fp.h,
                    fp.radius_m, free)
            else:  # each robot against its own scene's solids, still one call
                from sim.envs.kernels import kinematic_steps_rows

                c, cos, sin, h, lo, hi = self.table.footprints()
                poses, hit_k, dist = kinematic_steps_rows(
                    np.ascontiguousarray(pose, np.float64), np.asarray(v_mps, np.float64),
                    np.asarray(omega_rad_s, np.float64), tau, c, cos, sin, h, lo[rows],
                    hi[rows], fp.radius_m, free)
            self._free[rows] = free
            self.distance_m[rows] += dist
            self.gt.append(rows, t, poses)
            self.pose[rows] = poses[:, -1]
            return np.asarray(hit_k, bool)
        poses = arcs(pose, v_mps, omega_rad_s, tau)  # (k, m, 3)
        hit = self.hits(rows, poses[:, :, :2])
        collided: np.ndarray = np.asarray(hit.any(axis=1))
        for r in np.flatnonzero(collided).tolist():
            k = int(np.argmax(hit[r]))
            poses[r, k:] = poses[r, k - 1] if k > 0 else pose[r]
        prev = np.concatenate([pose[:, None, :], poses[:, :-1]], axis=1)  # (k, m, 3)
        d = poses[:, :, :2] - prev[:, :, :2]  # np.diff's
        step = np.sqrt(d[:, :, 0] * d[:, :, 0] + d[:, :, 1] * d[:, :, 1])
        self.distance_m[rows] += step.sum(axis=1)
        self.gt.append(rows, t, poses)
        if not self.shared_track:
            dth = poses[:, :, 2] - prev[:, :, 2]
            for j, i in enumerate(rows.tolist()):
                odo = self._odo[i]
                assert odo is not None, "reset() first"
                ds = step[j] * np.sign(v_mps[j] if v_mps[j] != 0 else 1.0)
                enc = self._enc[i] + np.cumsum(np.column_stack(
                    [(ds - 0.5 * TRACK_M * dth[j]) / WHEEL_RADIUS_M,
                     (ds + 0.5 * TRACK_M * dth[j]) / WHEEL_RADIUS_M]), axis=0)
                est = np.array([odo.update(tk, e) for tk, e in zip(t[j], enc)])
                self._enc[i] = enc[-1]
                self.est.append(np.array([i]), t[j][None], est[None])
        self.pose[rows] = poses[:, -1]
        return collided

    def hits(self, rows: np.ndarray, xy: np.ndarray) -> np.ndarray:
        """(k, m) `footprint.hits` of the points xy (k, m, 2) of rows, skipped for a row whose
        points all lie inside the disc around its last tested point that the clearance there
        proves free (the clearance is 1-Lipschitz in the position)."""
        f = self._free[rows]
        dx, dy = xy[:, :, 0] - f[:, 0, None], xy[:, :, 1] - f[:, 1, None]
        inside = (f[:, 2] > 1e-6) & (dx * dx + dy * dy < (f[:, 2, None] - 1e-6) ** 2).all(axis=1)
        out = np.zeros(xy.shape[:2], bool)
        test = np.flatnonzero(~inside)
        if test.size:
            m = xy.shape[1]
            if self.table is None:
                c = self.scene.footprint.clearance_m(xy[test].reshape(-1, 2)).reshape(-1, m)
            else:  # each robot against its own scene's solids
                c = np.empty((test.size, m))
                for sl, js in self.table.by_slot(rows[test]):
                    c[js] = sl.scene.footprint.clearance_m(
                        xy[test[js]].reshape(-1, 2)).reshape(-1, m)
            k = np.argmax(c, axis=1)
            ar = np.arange(test.size)
            self._free[rows[test]] = np.column_stack([xy[test, k, 0], xy[test, k, 1],
                                                      c[ar, k]])
            out[test] = c < 0.0
        return out


class PhysicsMotion(Motion):
    """MuJoCo steps at the robot's control rate with the wheel speeds of (v, ω), one world
    state per robot (row 0 the scene's world, the others copies sharing its model); the true
    track is the simulated base pose, the estimate wheel odometry fused with lidar odometry
    at `slam_scan_rate_hz`. The collision test runs once per decision on all control
    ticks."""

    def __init__(self, scene: EnvScene, cfg: EnvConfig, n: int) -> None:
        super().__init__(scene, cfg, n)
        self._start_tracks()
        w = scene.world
        #: each robot's world: the scene's model, its own MjData
        self.worlds: list[World] = [w] + [
            dataclasses.replace(w, data=_copy_data(w)) for _ in range(n - 1)]
        self.localiser: list[LidarLocaliser | None] = [None] * n
        self._odo: list[WheelOdometry | None] = [None] * n

    def reset(self, rows: np.ndarray, poses: np.ndarray,
              rngs: list[dict[str, np.random.Generator]]) -> None:
        super().reset(rows, poses, rngs)
        sc = self.scene.scenario
        for i, pose, g in zip(rows.tolist(), poses, rngs):
            w = self.worlds[i]
            key = mujoco.mj_name2id(w.model, mujoco.mjtObj.mjOBJ_KEY, "home")
            mujoco.mj_resetDataKeyframe(w.model, w.data, key)
            w.set_base_planar(*pose)
            self._odo[i] = WheelOdometry(sc.robot.odometry, g["odometry"],
                                         (float(pose[0]), float(pose[1]), float(pose[2])),
                                         w.wheel_angles_rad())
            # a new localiser per episode: the previous episode's last scan is no motion prior
            loc = LidarLocaliser(w, sc.robot.lidar, g["lidar"], self.cfg.slam_scan_rate_hz,
                                 pose.copy())
            loc.scan(0.0, pose.copy())
            self.localiser[i] = loc

    def move(self, rows: np.ndarray, v_mps: np.ndarray, omega_rad_s: np.ndarray,
             t0_s: np.ndarray, dt_s: float) -> np.ndarray:
        collided = np.zeros(rows.size, bool)
        for j, i in enumerate(rows.tolist()):
            collided[j] = self._move_one(i, float(v_mps[j]), float(omega_rad_s[j]),
                                         float(t0_s[j]), dt_s)
        return collided

    def _move_one(self, i: int, v_mps: float, omega_rad_s: float, t0_s: float,
                  dt_s: float) -> bool:
        loc, odo_fn = self.localiser[i], self._odo[i]
        assert loc is not None and odo_fn is not None, "reset() first"
        w, sc = self.worlds[i], self.scene.scenario
        m, d = w.model, w.data
        n_sub = max(int(round(1.0 / (sc.robot.control_rate_hz * m.opt.timestep))), 1)
        dt_ctrl = n_sub * m.opt.timestep
        n_ctrl = max(int(round(dt_s / dt_ctrl)), 1)
        wl, wr = wheel_speeds(v_mps, omega_rad_s)
        d.ctrl[w.wheel_actuator_ids[0]] = wl
        d.ctrl[w.wheel_actuator_ids[1]] = wr
        ts, gt, odo_k, ref_k, anchor_k = [], [], [], [], []
        for k in range(1, n_ctrl + 1):
            mujoco.mj_step(m, d, nstep=n_sub)
            t = t0_s + k * dt_ctrl
            gt.append(w.base_planar())
            odo = odo_fn.update(t, w.wheel_angles_rad())
            if loc.due(t):
                loc.scan(t, odo)
            ts.append(t)
            odo_k.append(odo)
            ref_k.append(loc.odo_pose)
            anchor_k.append(loc.anchor)
        gt_a = np.array(gt)
        est = loc.estimate(np.array(anchor_k), np.array(ref_k), np.array(odo_k))
        steps = np.hypot(*(np.diff(np.vstack([self.pose[i][None], gt_a]), axis=0)[:, :2].T))
        dist = float(self.distance_m[i])
        for s in steps.tolist():
            dist += s
        self.distance_m[i] = dist
        self.pose[i] = gt_a[-1]
        collided = bool(self.scene.footprint.hits(gt_a[:, :2]).any())  # one batched test
        row = np.array([i])
        self.gt.append(row, np.array(ts)[None], gt_a[None])
        self.est.append(row, np.array(ts)[None], est[None])
        if collided:
            d.ctrl[w.wheel_actuator_ids] = 0.0
        return collided


def _copy_data(w: World) -> mujoco.MjData:
    d = mujoco.MjData(w.model)
    d.qpos[:] = w.data.qpos
    mujoco.mj_forward(w.model, d)
    return d


def make_motion(scene: EnvScene, cfg: EnvConfig, n: int = 1) -> Motion:
    """The backend of `cfg.fidelity` for n robots."""
    cls = KinematicMotion if cfg.fidelity == "fast" else PhysicsMotion
    return cls(scene, cfg, n)
