"""Run the robot along its route: physics + path tracking + wheel odometry + lidar.

`simulate_motion(scenario, world, rngs)` steps the MuJoCo world for `scenario.duration_s`,
records the ground-truth base pose (and hence every antenna pose) at each control step,
integrates wheel odometry from the encoders, and takes lidar scans at the lidar rate.
Faults: no scans inside `faults.lidar_blackout` windows; odometry scaled inside
`faults.wheel_slip` windows. Same scenario, world build and seed ⇒ identical outputs.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import mujoco
import numpy as np

from scenarios.schema import Scenario
from sim.robot import PathGeometry, PathTracker, wheel_speeds
from sim.sensors.lidar import Lidar, sector_time_fractions
from sim.sensors.odometry import WheelOdometry
from sim.world import World
from slam.io import ScanLog
from slam.trajectory import Trajectory

ProgressFn = Callable[[float, float], None]  # (t_s done, duration_s)


class MotionError(ValueError):
    """Bad input to simulate_motion (one-line message)."""


@dataclass
class PendingScans:
    """Lidar scans taken during the drive whose rays are not cast yet.

    t_s: (S,) scan times [s]; T_sectors: (S, K, 4, 4) the lidar's pose at each rolling
    sector's measurement (K = 1 for a snapshot lidar); noise_m / u: (S, R) each scan's
    pre-drawn range noise and dropout uniforms (`Lidar.draw_noise`, in stream order).
    Rays are cast in the lidar's static model, so casting later, in any order, gives the
    scans a cast during the drive would have given.
    """

    lidar: Lidar
    t_s: np.ndarray
    T_sectors: np.ndarray
    noise_m: np.ndarray
    u: np.ndarray
    T_base_lidar: np.ndarray
    max_range_m: float
    _points: dict[int, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.t_s)

    def cast(self, idx: Iterable[int] | None = None) -> None:
        """Cast the rays of scans idx (None: all) not cast yet."""
        for k in range(len(self)) if idx is None else idx:
            k = int(k)
            if k not in self._points:
                r, g = self.lidar.cast_rolling(self.T_sectors[k])
                self._points[k] = self.lidar.points(r, g, self.noise_m[k], self.u[k],
                                                    self.T_sectors[k])

    def cast_elsewhere(self, idx: Iterable[int]
                       ) -> tuple[Callable[..., list[np.ndarray]], tuple[np.ndarray, ...]] | None:
        """(function, args) that cast scans idx in another process (`add` the points it
        returns), or None when only this process can (rays in the full world)."""
        caster = self.lidar.caster()
        if caster is None:
            return None
        k = np.asarray(list(idx), dtype=np.intp)
        return caster.points, (self.T_sectors[k], self.noise_m[k], self.u[k])

    def add(self, idx: Iterable[int], points: list[np.ndarray]) -> None:
        """Points of scans idx cast elsewhere (see `cast_elsewhere`)."""
        for k, p in zip(idx, points):
            self._points[int(k)] = p

    def log(self, idx: Iterable[int] | None = None) -> ScanLog:
        """The scan log with the points of scans idx (None: all; cast as needed); the other
        scans keep their times but hold no points."""
        want = range(len(self)) if idx is None else [int(k) for k in idx]
        self.cast(want)
        empty = np.zeros((0, 3), np.float32)
        chosen = set(want)
        pts = [self._points[k] if k in chosen else empty for k in range(len(self))]
        return ScanLog.from_scans(self.t_s, pts, self.T_base_lidar, self.lidar.planar,
                                  self.max_range_m)


@dataclass(frozen=True)
class MotionResult:
    """Outputs of one run of the robot along its route.

    trajectory_gt: base pose in the world at every control step (t = 0, dt, …).
    odometry: wheel-odometry base pose at the same times (planar, z = 0).
    scans: lidar scans (lidar frame) at the lidar rate, minus blackout windows (with
    `cast_scans=False`: their times only, no points; `pending_scans` casts them).
    tracking_error_m: (N,) distance [m] from the base to the route at each control step.
    antenna_pos_m: (N, A, 3) and antenna_R_world: (N, A, 3, 3) ground-truth antenna poses
    (order of `antenna_ids`). wheel_angles_rad: (N, 2) encoder readings (left, right).
    reached_end: whether the robot arrived at the route's end within the duration.
    """

    trajectory_gt: Trajectory
    odometry: Trajectory
    scans: ScanLog
    tracking_error_m: np.ndarray
    antenna_ids: list[str]
    antenna_pos_m: np.ndarray
    antenna_R_world: np.ndarray
    wheel_angles_rad: np.ndarray
    reached_end: bool
    wall_time_s: float
    physics_steps: int
    rays_cast: int
    mujoco_warnings: int = 0  # sum of MjData.warning counters after the run (0 = clean)
    pending_scans: PendingScans | None = None

    def still_windows(self, min_s: float = 0.2, wheel_rate_rad_s: float = 0.02
                      ) -> tuple[tuple[float, float], ...]:
        """Windows (start, end) [s] of at least `min_s` where both wheels turn slower than
        `wheel_rate_rad_s` (≈ 1.6 mm/s at the rim): the robot neither drives nor turns."""
        t = np.asarray(self.trajectory_gt.t_s, float)
        w = np.asarray(self.wheel_angles_rad, float)
        if len(t) < 2 or len(w) != len(t):
            return ()
        rate = np.abs(np.diff(w, axis=0)) / np.maximum(np.diff(t), 1e-9)[:, None]
        still = np.all(rate < wheel_rate_rad_s, axis=1)  # (N-1,) per control interval
        edges = np.flatnonzero(np.diff(np.r_[0, still.astype(np.int8), 0]))
        out = []
        for a, b in zip(edges[::2], edges[1::2], strict=True):
            t0, t1 = float(t[a]), float(t[b])
            if t1 - t0 >= min_s:
                out.append((t0, t1))
        return tuple(out)

    @property
    def tracking_rms_m(self) -> float:
        return float(np.sqrt(np.mean(self.tracking_error_m**2)))

    @property
    def tracking_max_m(self) -> float:
        return float(np.max(self.tracking_error_m))

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        return float(self.trajectory_gt.t_s[-1] / max(self.wall_time_s, 1e-9))


def poses_at(t_log: np.ndarray, T: np.ndarray, t_s: np.ndarray) -> np.ndarray:
    """Poses (K, 4, 4) at times t_s (K,) from a pose log (N, 4, 4) at increasing t_log (N,):
    position interpolated linearly, rotation taken from the nearer logged pose (the log is
    at the control rate: < half a step of rotation off), clamped to the log's ends."""
    t = np.clip(np.asarray(t_s, float), t_log[0], t_log[-1])
    j = np.clip(np.searchsorted(t_log, t, side="right") - 1, 0, len(t_log) - 1)
    j1 = np.minimum(j + 1, len(t_log) - 1)
    span = np.where(j1 > j, t_log[j1] - t_log[j], 1.0)
    a = np.clip((t - t_log[j]) / span, 0.0, 1.0)
    out = T[np.where(a < 0.5, j, j1)].copy()
    out[:, :3, 3] = (1 - a)[:, None] * T[j, :3, 3] + a[:, None] * T[j1, :3, 3]
    return out


def _in_windows(t_s: float, windows: tuple[tuple[float, float], ...]) -> bool:
    return any(a <= t_s < b for a, b in windows)


def simulate_motion(scenario: Scenario, world: World, rngs: dict[str, np.random.Generator],
                    progress: ProgressFn | None = None,
                    duration_s: float | None = None, cast_scans: bool = True) -> MotionResult:
    """Drive the robot along the scenario's route for its duration (or `duration_s`).

    rngs: the streams of `sim.seeding.rngs(seed)`; uses "odometry" and "lidar".
    progress: called about once per simulated second with (t_s, duration_s).
    cast_scans: False leaves the lidar rays to `result.pending_scans` (cast them when and
    where convenient: the result is the same).
    """
    t_wall0 = time.perf_counter()
    dur = float(scenario.duration_s) if duration_s is None else float(duration_s)
    if not dur > 0:
        raise MotionError(f"{scenario.name}: duration_s = {dur}: must be > 0")
    m, d = world.model, world.data
    dt_phys = float(m.opt.timestep)
    rob = scenario.robot
    n_sub = max(int(round(1.0 / (rob.control_rate_hz * dt_phys))), 1)
    dt_ctrl = n_sub * dt_phys
    n_ctrl = int(np.ceil(dur / dt_ctrl - 1e-9))
    tracker = PathTracker(PathGeometry.from_polyline(world.route_xy), rob.speed_mps,
                          settle_m=rob.tracking_settle_m, turn_in_place=rob.turn_in_place)
    lidar = Lidar(world, rob.lidar, rngs["lidar"])
    x0 = world.base_planar()
    odo = WheelOdometry(rob.odometry, rngs["odometry"], x0, world.wheel_angles_rad(),
                        scenario.faults.wheel_slip)
    scan_period = 1.0 / rob.lidar.rate_hz
    odo_period = 1.0 / rob.odometry.rate_hz
    blackout = scenario.faults.lidar_blackout

    t_log = np.zeros(n_ctrl + 1)
    qpos_adr = m.jnt_qposadr[m.body_jntadr[world.base_body_id]]
    base_q = np.zeros((n_ctrl + 1, 7))
    wheels = np.zeros((n_ctrl + 1, 2))
    err = np.zeros(n_ctrl + 1)
    odo_t: list[float] = []
    odo_pose: list[np.ndarray] = []
    scan_t: list[float] = []
    scan_noise: list[np.ndarray] = []
    scan_u: list[np.ndarray] = []
    next_scan = 0.0
    next_odo = 0.0
    next_progress = 1.0
    act = world.wheel_actuator_ids
    wadr = world.wheel_qpos_adr
    T_bl = world.T_base_lidar
    start_step = int(round(d.time / dt_phys))

    for k in range(n_ctrl + 1):
        t = k * dt_ctrl
        base_q[k] = d.qpos[qpos_adr:qpos_adr + 7]
        wheels[k] = d.qpos[wadr]
        t_log[k] = t
        x, y = base_q[k, 0], base_q[k, 1]
        qw, qx, qy, qz = base_q[k, 3:]
        yaw = float(np.arctan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz)))
        if t >= next_odo - 1e-9:
            odo_t.append(t)
            odo_pose.append(odo.update(t, wheels[k]))
            next_odo += odo_period
        if t >= next_scan - 1e-9:
            if not _in_windows(t, blackout):
                scan_t.append(t)
                noise, u = lidar.draw_noise()
                scan_noise.append(noise)
                scan_u.append(u)
            next_scan += scan_period
        v, w, e_y = tracker.command(float(x), float(y), yaw, dt_ctrl)
        err[k] = abs(e_y)
        if k == n_ctrl:
            break
        wl, wr = wheel_speeds(v, w)
        d.ctrl[act[0]] = wl
        d.ctrl[act[1]] = wr
        mujoco.mj_step(m, d, nstep=n_sub)
        if progress is not None and t + dt_ctrl >= next_progress:
            progress(t + dt_ctrl, dur)
            next_progress += 1.0
    mujoco.mj_forward(m, d)

    T = np.tile(np.eye(4), (n_ctrl + 1, 1, 1))
    Rf = np.zeros(9)
    for k in range(n_ctrl + 1):
        q = base_q[k, 3:]
        mujoco.mju_quat2Mat(Rf, q / np.linalg.norm(q))
        T[k, :3, :3] = Rf.reshape(3, 3)
    T[:, :3, 3] = base_q[:, :3]
    gt = Trajectory.from_poses_se3(t_log, T)
    T_ba = np.stack([world.T_base_antenna_true[a] for a in world.antenna_ids])  # (A, 4, 4)
    T_wa = np.einsum("nij,ajk->naik", T, T_ba)
    odometry = Trajectory.from_planar(np.asarray(odo_t), np.asarray(odo_pose))
    R = lidar.n_rays
    t_scan = np.asarray(scan_t, float)
    fractions = sector_time_fractions(rob.lidar)
    t_sect = t_scan[:, None] + fractions[None, :] / rob.lidar.rate_hz
    T_sect = poses_at(t_log, T, t_sect.reshape(-1)) @ np.asarray(T_bl, float)
    pending = PendingScans(
        lidar, t_scan, T_sect.reshape(len(t_scan), len(fractions), 4, 4),
        np.asarray(scan_noise, float).reshape(-1, R), np.asarray(scan_u, float).reshape(-1, R),
        np.asarray(T_bl, float), float(rob.lidar.max_range_m),
    )
    scans = pending.log(None if cast_scans else ())
    if progress is not None:
        progress(dur, dur)
    return MotionResult(
        trajectory_gt=gt,
        odometry=odometry,
        scans=scans,
        tracking_error_m=err,
        antenna_ids=list(world.antenna_ids),
        antenna_pos_m=T_wa[:, :, :3, 3].copy(),
        antenna_R_world=T_wa[:, :, :3, :3].copy(),
        wheel_angles_rad=wheels,
        reached_end=tracker.done,
        wall_time_s=time.perf_counter() - t_wall0,
        physics_steps=int(round(d.time / dt_phys)) - start_step,
        rays_cast=len(pending) * R,
        mujoco_warnings=int(np.sum(d.warning.number)),
        pending_scans=None if cast_scans else pending,
    )
