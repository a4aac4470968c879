"""Tiny analytic scenes for tests and benchmarks: boxes in a box, ray-cast exactly.

A scene is an interior room (axis-aligned box, the robot inside) plus solid axis-aligned
obstacle boxes. Ranges are exact (slab method), so noise-free scans have known answers.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from slam.io import ScanLog
from slam.trajectory import Trajectory

__all__ = [
    "Scene",
    "corridor",
    "lab_room",
    "waypoint_path",
    "warehouse",
    "lidar_directions",
    "s_path",
    "simulate_scans",
    "wheel_odometry",
]


@dataclass(frozen=True)
class Scene:
    """room_lo/room_hi: (3,) interior corners [m]; boxes: (K, 2, 3) solid boxes (lo, hi) [m]."""

    room_lo: np.ndarray
    room_hi: np.ndarray
    boxes: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 3)))

    def ray_cast(self, origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """Range [m] to the first surface along unit dirs (B, 3) from origin (3,); (B,)."""
        o = np.asarray(origin, dtype=np.float64)
        d = np.asarray(dirs, dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / d  # [B, 3]
            t1 = (self.room_lo - o) * inv
            t2 = (self.room_hi - o) * inv
        t_exit = np.nanmin(np.maximum(t1, t2), axis=1)  # [B]
        r = t_exit
        if len(self.boxes):
            with np.errstate(divide="ignore", invalid="ignore"):
                a = (self.boxes[None, :, 0, :] - o) * inv[:, None, :]  # [B, K, 3]
                b = (self.boxes[None, :, 1, :] - o) * inv[:, None, :]
            t_near = np.nanmax(np.minimum(a, b), axis=2)  # [B, K]
            t_far = np.nanmin(np.maximum(a, b), axis=2)
            hit = (t_near <= t_far) & (t_near > 1e-9)
            t_box = np.where(hit, t_near, np.inf).min(axis=1)
            r = np.minimum(r, t_box)
        return r


def lab_room() -> Scene:
    """A 10 m x 8 m x 3 m room with four boxes of different sizes (none symmetric)."""
    boxes = np.array(
        [
            [[2.0, 1.0, 0.0], [2.6, 1.8, 1.2]],
            [[7.0, 5.5, 0.0], [8.2, 6.0, 2.0]],
            [[4.5, 6.8, 0.0], [5.0, 8.0, 1.0]],
            [[8.8, 1.2, 0.0], [10.0, 1.6, 1.5]],
        ]
    )
    return Scene(np.array([0.0, 0.0, 0.0]), np.array([10.0, 8.0, 3.0]), boxes)


def corridor(length_m: float = 40.0, width_m: float = 2.0) -> Scene:
    """A long featureless corridor along x: interior [0, length] x [0, width] x [0, 3] m."""
    return Scene(np.array([0.0, 0.0, 0.0]), np.array([length_m, width_m, 3.0]))


def warehouse(n_rows: int = 5, length_m: float = 40.0, width_m: float = 24.0) -> Scene:
    """A hall with n_rows shelf rows (0.8 m deep, 12 m long, 3.2 m aisles), gaps staggered."""
    boxes = []
    for i in range(n_rows):
        y0 = 3.0 + i * 4.0
        x0 = 4.0 if i % 2 == 0 else 6.0
        boxes.append([[x0, y0, 0.0], [x0 + 12.0, y0 + 0.8, 2.5]])
        boxes.append([[x0 + 14.0, y0, 0.0], [x0 + 14.0 + 12.0 + 2.0 * (i % 3), y0 + 0.8, 2.5]])
    boxes.append([[36.0, 2.0, 0.0], [37.0, 3.0, 1.0]])  # odd pallets break the symmetry
    boxes.append([[2.0, 18.0, 0.0], [3.5, 19.0, 1.5]])
    return Scene(np.array([0.0, 0.0, 0.0]), np.array([length_m, width_m, 6.0]), np.array(boxes))


def waypoint_path(
    xy: np.ndarray, speed_mps: float, yaw_rate_rps: float = 0.5, rate_hz: float = 100.0
) -> Trajectory:
    """Drive straight between waypoints (W, 2) [m], turning on the spot at each one."""
    xy = np.asarray(xy, dtype=np.float64)
    t, px, py, yaw = [0.0], [xy[0, 0]], [xy[0, 1]], [np.arctan2(*(xy[1] - xy[0])[::-1])]
    for a, b in zip(xy[:-1], xy[1:]):
        heading = np.arctan2(b[1] - a[1], b[0] - a[0])
        turn = np.angle(np.exp(1j * (heading - yaw[-1])))
        n_turn = int(np.ceil(abs(turn) / yaw_rate_rps * rate_hz))
        for _ in range(n_turn):
            t.append(t[-1] + 1.0 / rate_hz)
            px.append(a[0])
            py.append(a[1])
            yaw.append(yaw[-1] + turn / n_turn)
        n_go = int(np.ceil(np.hypot(*(b - a)) / speed_mps * rate_hz))
        for k in range(1, n_go + 1):
            t.append(t[-1] + 1.0 / rate_hz)
            px.append(a[0] + (b[0] - a[0]) * k / n_go)
            py.append(a[1] + (b[1] - a[1]) * k / n_go)
            yaw.append(heading)
    return Trajectory.from_planar(np.array(t), np.column_stack([px, py, np.array(yaw)]))


def s_path(
    start_xy: tuple[float, float],
    length_m: float,
    amplitude_m: float,
    wavelength_m: float,
    speed_mps: float,
    rate_hz: float = 100.0,
    z_m: float = 0.0,
) -> Trajectory:
    """An "S" (sine) path along +x at constant speed, yaw along the motion, sampled at rate_hz."""
    s = np.linspace(0.0, length_m, 20001)
    y = amplitude_m * np.sin(2 * np.pi * s / wavelength_m)
    seg = np.hypot(np.diff(s), np.diff(y))
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.arange(0.0, arc[-1] / speed_mps, 1.0 / rate_hz)
    sx = np.interp(t * speed_mps, arc, s)
    px = start_xy[0] + sx
    py = start_xy[1] + amplitude_m * np.sin(2 * np.pi * sx / wavelength_m)
    dy = amplitude_m * 2 * np.pi / wavelength_m * np.cos(2 * np.pi * sx / wavelength_m)
    yaw = np.arctan2(dy, np.ones_like(dy))
    return Trajectory.from_planar(t, np.column_stack([px, py, yaw]), z_m=z_m)


def wheel_odometry(
    gt: Trajectory,
    rng: np.random.Generator,
    trans_noise: float = 0.01,
    yaw_noise_rad_per_sqrt_m: float = 0.005,
    yaw_bias_rad_per_m: float = 0.0,
    scale_bias: float = 0.0,
    jumps: np.ndarray | None = None,
) -> Trajectory:
    """Dead-reckoned odometry from gt's planar increments with multiplicative noise.

    trans_noise: relative std of each step length; yaw noise is a random walk
    [rad/sqrt(m)], yaw bias [rad/m] of distance travelled.
    jumps: optional boolean (N-1,) mask of steps to ignore (a teleport the wheels never felt).
    Starts at gt's first pose.
    """
    pl = gt.planar()
    d = np.diff(pl, axis=0)
    c, s = np.cos(pl[:-1, 2]), np.sin(pl[:-1, 2])
    fwd = c * d[:, 0] + s * d[:, 1]  # body-frame increments
    lat = -s * d[:, 0] + c * d[:, 1]
    dth = np.angle(np.exp(1j * d[:, 2]))
    if jumps is not None:
        fwd, lat, dth = (np.where(jumps, 0.0, v) for v in (fwd, lat, dth))
    dist = np.hypot(fwd, lat)
    k = 1.0 + scale_bias + trans_noise * rng.standard_normal(len(fwd))
    fwd, lat = fwd * k, lat * k
    dth = dth + yaw_bias_rad_per_m * dist
    dth = dth + yaw_noise_rad_per_sqrt_m * np.sqrt(dist) * rng.standard_normal(len(fwd))
    th = pl[0, 2] + np.concatenate([[0.0], np.cumsum(dth)])
    # integrate with the midpoint heading
    thm = th[:-1] + 0.5 * dth
    x = pl[0, 0] + np.concatenate([[0.0], np.cumsum(np.cos(thm) * fwd - np.sin(thm) * lat)])
    y = pl[0, 1] + np.concatenate([[0.0], np.cumsum(np.sin(thm) * fwd + np.cos(thm) * lat)])
    return Trajectory.from_planar(gt.t_s, np.column_stack([x, y, th]), z_m=gt.positions_xyz[0, 2])


def lidar_directions(planar: bool, n_azimuth: int = 360, n_rings: int = 16) -> np.ndarray:
    """Unit beam directions in the lidar frame, (B, 3): one ring at 0° or n_rings in ±15°."""
    az = np.linspace(-np.pi, np.pi, n_azimuth, endpoint=False)
    el = np.zeros(1) if planar else np.deg2rad(np.linspace(-15.0, 15.0, n_rings))
    A, E = np.meshgrid(az, el)
    return np.column_stack(
        [(np.cos(E) * np.cos(A)).ravel(), (np.cos(E) * np.sin(A)).ravel(), np.sin(E).ravel()]
    )


def simulate_scans(
    scene: Scene,
    gt: Trajectory,
    rate_hz: float,
    T_base_lidar: np.ndarray,
    rng: np.random.Generator,
    planar: bool = True,
    range_noise_m: float = 0.0,
    max_range_m: float = 12.0,
    n_azimuth: int = 360,
    n_rings: int = 16,
) -> ScanLog:
    """Instantaneous scans at rate_hz along gt (base poses); points in the lidar frame."""
    t = np.arange(gt.t_s[0], gt.t_s[-1] + 1e-9, 1.0 / rate_hz)
    T_wl = gt.sample_se3(t) @ T_base_lidar  # [S, 4, 4]
    d_l = lidar_directions(planar, n_azimuth, n_rings)
    scans = []
    for k in range(len(t)):
        R, o = T_wl[k, :3, :3], T_wl[k, :3, 3]
        r = scene.ray_cast(o, d_l @ R.T)
        if range_noise_m > 0:
            r = r + range_noise_m * rng.standard_normal(r.shape)
        ok = np.isfinite(r) & (r < max_range_m) & (r > 0.05)
        scans.append((d_l[ok] * r[ok, None]).astype(np.float32))
    return ScanLog.from_scans(t, scans, T_base_lidar, planar=planar, max_range_m=max_range_m)
