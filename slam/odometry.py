"""Lidar odometry: KISS-ICP scan-to-map registration fused with wheel odometry.

Each scan is registered by KISS-ICP (point-to-point ICP against its voxel-hash local map)
starting from the wheel-odometry prediction. The correction ICP applies to that prediction is
then kept only along the planar directions (x, y, yaw) the scan geometry actually constrains:
the point-to-line Hessian of the scan's horizontal slice tells how many points constrain each
direction, and a direction seen by few points (a featureless corridor's axis) falls back on
wheel odometry. A planar robot keeps z, roll and pitch fixed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.spatial import cKDTree

from slam.io import ScanLog
from slam.trajectory import Trajectory

__all__ = [
    "LidarOdometry",
    "OdometryConfig",
    "OdometryError",
    "OdometryResult",
    "planar_slice",
    "run_odometry",
]


class OdometryError(ValueError):
    """Bad input to the lidar odometry (scans and odometry that do not fit together)."""


class OdometryConfig(BaseModel):
    """Lidar-odometry settings (lengths in m, angles in rad)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    voxel_size_m: float | None = Field(
        None,
        gt=0,
        description="KISS-ICP voxel; None: range/100 in [0.05, 0.1] (2D), [0.1, 0.15] (3D)",
    )
    max_points_per_voxel: int = Field(1, ge=1)
    icp_threshold_m: float | None = Field(
        0.1,
        gt=0,
        description="fixed KISS-ICP kernel sigma (max correspondence 3 sigma); None: adaptive",
    )
    max_iterations: int = Field(100, ge=1)
    max_source_points: int | None = Field(
        600, ge=10, description="thin the registered points to at most this many (speed)"
    )
    convergence: float = Field(1e-4, gt=0)
    max_threads: int = Field(1, ge=0, description="ICP threads; 0: all cores")
    min_range_m: float = Field(0.2, ge=0)
    planar: bool = Field(True, description="planar robot: z, roll, pitch fixed")
    min_constraining_points: float = Field(
        10.0, gt=0, description="ICP weight along a direction = c / (c + this), c its point count"
    )
    normal_neighbours: int = Field(8, ge=3)
    hessian_points: int = Field(400, ge=20, description="slice points used for the Hessian")
    rotation_scale_m: float = Field(1.0, gt=0, description="length turning yaw into metres")
    max_correction_m: float = Field(0.5, gt=0, description="larger ICP corrections are rejected")
    max_correction_rad: float = Field(0.2, gt=0)
    ground_clearance_m: float | None = Field(
        0.1, gt=0, description="3D scans: drop points this close to the floor (None: keep)"
    )
    inlier_distance_m: float = Field(0.2, gt=0, description="map-match radius of a point")
    lost_ratio: float = Field(
        0.5, gt=0, lt=1, description="suspect a scan matching < ratio x the recent median"
    )
    lost_scans: int = Field(5, ge=1, description="consecutive suspect scans that mean lost")
    map_check_every: int = Field(10, ge=1, description="rebuild the map-match tree every N scans")
    slice_half_height_m: float = Field(
        0.25, gt=0, description="3D scans: horizontal slice around the lidar height for 2D use"
    )


def _se2(x: float, y: float, yaw: float, z: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = [x, y, z]
    return T


def _planar_of(T: np.ndarray) -> tuple[float, float, float]:
    return float(T[0, 3]), float(T[1, 3]), float(np.arctan2(T[1, 0], T[0, 0]))


def _project_planar(T: np.ndarray, z_m: float) -> np.ndarray:
    x, y, yaw = _planar_of(T)
    return _se2(x, y, yaw, z_m)


def planar_slice(
    points_base: np.ndarray, planar: bool, lidar_z_m: float, half_m: float
) -> np.ndarray:
    """The scan's points usable as a 2D scan (base frame), (n, 3).

    Planar scans: all points. 3D scans: those within ±half_m of the lidar height.
    """
    if planar:
        return points_base
    keep = np.abs(points_base[:, 2] - lidar_z_m) <= half_m
    return points_base[keep]


def constraint_hessian(xy: np.ndarray, k: int, rotation_scale_m: float) -> np.ndarray:
    """Point-to-line information of 2D points (n, 2) for planar motion (x, y, L·yaw), (3, 3).

    Normals by PCA over each point's k nearest neighbours, weighted by how line-like the
    neighbourhood is. Eigenvalues count the points constraining each direction.
    """
    n = xy.shape[0]
    if n < k + 1:
        return np.zeros((3, 3))
    tree = cKDTree(xy)
    _, idx = tree.query(xy, k=k)
    nb = xy[idx]  # [n, k, 2]
    nb = nb - nb.mean(axis=1, keepdims=True)
    C = np.einsum("nki,nkj->nij", nb, nb) / k  # [n, 2, 2]
    evals, evecs = np.linalg.eigh(C)  # ascending
    normal = evecs[:, :, 0]  # [n, 2]
    lin = 1.0 - evals[:, 0] / np.maximum(evals[:, 1], 1e-12)
    J = np.column_stack(
        [
            normal[:, 0],
            normal[:, 1],
            (xy[:, 0] * normal[:, 1] - xy[:, 1] * normal[:, 0]) / rotation_scale_m,
        ]
    )  # [n, 3]
    return np.einsum("n,ni,nj->ij", lin, J, J)


@dataclass(frozen=True)
class OdometryResult:
    """Fused lidar odometry at the scan times.

    trajectory: base poses in the odometry's world frame; constraint_counts: (S, 3) sorted
    eigenvalues of the constraint Hessian (points constraining the weakest..strongest
    direction); degenerate: (S,) True where some direction fell back on wheel odometry;
    icp_rejected: (S,) True where the ICP correction exceeded the limits; lost: True once the
    scans stopped matching the local map (a kidnap): from there on wheel odometry only.
    """

    trajectory: Trajectory
    constraint_counts: np.ndarray
    degenerate: np.ndarray
    icp_rejected: np.ndarray
    ms_per_scan: float
    inlier_fraction: np.ndarray | None = None  # (S,) scan points matching the local map
    lost: np.ndarray | None = None  # (S,) True from the scan where tracking was lost


class LidarOdometry:
    """One verb: `register(points_base, odom_delta)` → fused base pose T_world_base (4, 4).

    planar_scans: True for a 2D scanner, False for 3D, None to detect it on the first scan;
    lidar_z_m: lidar height in the base frame (helps find the floor of 3D scans, whose
    points within ground_clearance_m of it are dropped before registration).
    """

    def __init__(
        self,
        config: OdometryConfig,
        max_range_m: float,
        T_world_base0: np.ndarray,
        planar_scans: bool | None = None,
        lidar_z_m: float | None = None,
    ):
        from kiss_icp.config import load_config
        from kiss_icp.kiss_icp import KissICP

        self.config = config
        kc = load_config(None)
        kc.data.max_range = float(max_range_m)
        kc.data.min_range = float(config.min_range_m)
        kc.data.deskew = False
        kc.mapping.voxel_size = float(
            config.voxel_size_m
            if config.voxel_size_m is not None
            else (
                np.clip(max_range_m / 100.0, 0.05, 0.1)
                if planar_scans is None or planar_scans
                else np.clip(max_range_m / 100.0, 0.1, 0.15)
            )
        )
        kc.mapping.max_points_per_voxel = config.max_points_per_voxel
        kc.registration.max_num_iterations = config.max_iterations
        kc.registration.convergence_criterion = config.convergence
        kc.registration.max_num_threads = config.max_threads
        kc.adaptive_threshold.fixed_threshold = config.icp_threshold_m
        self.kiss = KissICP(kc)
        T0 = np.asarray(T_world_base0, dtype=np.float64)
        self.z_m = float(T0[2, 3])
        self.pose = _project_planar(T0, self.z_m) if config.planar else T0.copy()
        self.kiss.last_pose = self.pose.copy()
        self._first = True
        self._planar_scans = planar_scans
        self._lidar_z_m = lidar_z_m
        self._cut_z: float | None = None  # 3D scans: points below are floor and dropped
        self._tree: cKDTree | None = None
        self._since_tree = 0
        self._recent_q: list[float] = []
        self._suspect = 0
        self.lost = False  # sticky: once lost, wheel odometry only and no map updates
        self.last_inlier_fraction = 1.0

    def _inlier_fraction(self, source: np.ndarray, pose: np.ndarray) -> float:
        """Fraction of the scan's points within inlier_distance_m of the local map."""
        if self._tree is None or self._since_tree >= self.config.map_check_every:
            pts = self.kiss.local_map.point_cloud()
            self._tree = cKDTree(pts) if len(pts) else None
            self._since_tree = 0
        self._since_tree += 1
        if self._tree is None or len(source) == 0:
            return 1.0
        p = source @ pose[:3, :3].T + pose[:3, 3]
        d, _ = self._tree.query(p, k=1, distance_upper_bound=self.config.inlier_distance_m)
        return float(np.mean(np.isfinite(d)))

    def register(
        self, points_base: np.ndarray, odom_delta: np.ndarray, slice_xy: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, bool, bool]:
        """Register one scan (base frame, (n, 3)) given the wheel-odometry increment (4, 4).

        slice_xy: (m, 2) horizontal-slice points for the degeneracy analysis (default: all xy).
        Returns the fused pose (4, 4), the constraint counts (3,), degenerate, rejected.
        """
        cfg = self.config
        guess = self.pose @ np.asarray(odom_delta, dtype=np.float64)
        if cfg.planar:
            guess = _project_planar(guess, self.z_m)
        pts = np.asarray(points_base, dtype=np.float64)
        if self._first and len(pts):
            if self._planar_scans is None:  # auto-detect: a 2D scanner's points share one z
                self._planar_scans = bool(np.ptp(pts[:, 2]) < 0.05)
            if not self._planar_scans and cfg.ground_clearance_m is not None:
                fz = floor_height(pts, self._lidar_z_m)
                self._cut_z = None if fz is None else fz + cfg.ground_clearance_m
        if self._cut_z is not None:
            pts = pts[pts[:, 2] > self._cut_z]
        r = np.linalg.norm(pts, axis=1)
        pts = pts[(r >= cfg.min_range_m) & (r <= self.kiss.config.data.max_range)]
        source, frame_down = self.kiss.voxelize(pts)
        if cfg.max_source_points is not None and len(source) > cfg.max_source_points:
            keep = np.linspace(0, len(source) - 1, cfg.max_source_points).astype(np.intp)
            source = source[keep]  # even thinning: ICP cost is linear in the source points
        counts = np.zeros(3)
        degenerate, rejected = False, False
        insert = True
        if self.lost:
            new_pose, insert = guess, False
        elif self._first or len(source) < 3 or self.kiss.local_map.empty():
            new_pose = guess
            self._first = False
        else:
            sigma = self.kiss.adaptive_threshold.get_threshold()
            icp = self.kiss.registration.align_points_to_map(
                points=source,
                voxel_map=self.kiss.local_map,
                initial_guess=guess,
                max_correspondance_distance=3.0 * sigma,
                kernel=sigma,
            )
            self.kiss.adaptive_threshold.update_model_deviation(np.linalg.inv(guess) @ icp)
            corr = np.linalg.inv(guess) @ icp  # correction in the predicted body frame
            ex, ey, eth = _planar_of(corr)
            if np.hypot(ex, ey) > cfg.max_correction_m or abs(eth) > cfg.max_correction_rad:
                rejected = True
                new_pose = guess
            else:
                xy = source[:, :2] if slice_xy is None else slice_xy
                scale = 1.0
                if len(xy) > cfg.hessian_points:  # thin evenly, count in full-scan points
                    scale = len(xy) / cfg.hessian_points
                    xy = xy[np.linspace(0, len(xy) - 1, cfg.hessian_points).astype(np.intp)]
                H = scale * constraint_hessian(xy, cfg.normal_neighbours, cfg.rotation_scale_m)
                c, V = np.linalg.eigh(H)
                c = np.maximum(c, 0.0)
                counts = c
                w = c / (c + cfg.min_constraining_points)
                degenerate = bool(np.any(w < 0.5))
                L = cfg.rotation_scale_m
                e = np.array([ex, ey, L * eth])
                ef = V @ (w * (V.T @ e))
                kept = _se2(ef[0], ef[1], ef[2] / L)
                if cfg.planar:
                    new_pose = _project_planar(guess @ kept, self.z_m)
                else:
                    # keep ICP's z/roll/pitch, replace its planar correction by the fused one
                    full = corr.copy()
                    full[:3, :3] = kept[:3, :3] @ _se2(0, 0, -eth)[:3, :3] @ corr[:3, :3]
                    full[:2, 3] = ef[:2]
                    new_pose = guess @ full
        if not self.lost and not self._first and len(source) >= 3:
            q = self._inlier_fraction(source, new_pose)
            self.last_inlier_fraction = q
            ref = float(np.median(self._recent_q)) if self._recent_q else q
            if len(self._recent_q) >= 5 and q < cfg.lost_ratio * ref:
                self._suspect += 1
                insert = False  # never map a scan that does not fit
                if self._suspect >= cfg.lost_scans:
                    self.lost = True
                    new_pose = guess
            else:
                self._suspect = 0
                self._recent_q = (self._recent_q + [q])[-20:]
        if insert:
            self.kiss.local_map.update(frame_down, new_pose)
        self.kiss.last_delta = np.linalg.inv(self.pose) @ new_pose
        self.kiss.last_pose = new_pose
        self.pose = new_pose
        return new_pose, counts, degenerate, rejected


def floor_height(points_base: np.ndarray, lidar_z_m: float | None = None) -> float | None:
    """Height [m] of the floor in the base frame: the densest 2 cm z-bin below the lidar
    (below the median point height when lidar_z_m is None), if it holds ≥ 10 % of them."""
    zall = points_base[:, 2]
    top = (lidar_z_m - 0.1) if lidar_z_m is not None else float(np.median(zall))
    z = zall[zall < top]
    if len(z) < 20:
        return None
    edges = np.arange(z.min(), z.max() + 0.04, 0.02)
    hist, edges = np.histogram(z, bins=edges)
    k = int(np.argmax(hist))
    if hist[k] < 0.1 * len(z):
        return None
    return float(0.5 * (edges[k] + edges[k + 1]))


def base_points(scans: ScanLog, k: int) -> np.ndarray:
    """Scan k in the base frame, (n, 3) float64."""
    p = scans.scan(k).astype(np.float64)
    T = scans.T_base_lidar
    return p @ T[:3, :3].T + T[:3, 3]


def run_odometry(
    scans: ScanLog, odometry: Trajectory, config: OdometryConfig | None = None
) -> OdometryResult:
    """Fused lidar + wheel odometry at every scan time (odometry interpolated, held at its ends)."""
    import time

    cfg = config or OdometryConfig()
    if len(scans) == 0:
        raise OdometryError("run_odometry: the scan log holds no scans")
    if len(odometry) == 0:
        raise OdometryError("run_odometry: the wheel odometry is empty")
    T_odo = odometry.sample_se3(scans.t_s, outside="clamp")  # [S, 4, 4]
    lidar_z = float(scans.T_base_lidar[2, 3])
    lo = LidarOdometry(
        cfg, scans.max_range_m, T_odo[0], planar_scans=scans.planar, lidar_z_m=lidar_z
    )
    S = len(scans)
    poses = np.zeros((S, 4, 4))
    counts = np.zeros((S, 3))
    degen = np.zeros(S, dtype=bool)
    rej = np.zeros(S, dtype=bool)
    inl = np.ones(S)
    lost = np.zeros(S, dtype=bool)
    t0 = time.perf_counter()
    prev = T_odo[0]
    for k in range(S):
        pts = base_points(scans, k)
        sl = planar_slice(pts, scans.planar, lidar_z, cfg.slice_half_height_m)
        delta = np.linalg.inv(prev) @ T_odo[k]
        prev = T_odo[k]
        poses[k], counts[k], degen[k], rej[k] = lo.register(pts, delta, sl[:, :2])
        inl[k], lost[k] = lo.last_inlier_fraction, lo.lost
    ms = 1e3 * (time.perf_counter() - t0) / S
    t_s = scans.t_s
    keep = np.concatenate([[True], np.diff(t_s) > 0])  # drop repeated scan times
    traj = Trajectory.from_poses_se3(t_s[keep], poses[keep])
    return OdometryResult(traj, counts[keep], degen[keep], rej[keep], ms, inl[keep], lost[keep])
