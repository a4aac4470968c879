"""Lidar odometry: KISS-ICP scan-to-map registration fused with wheel odometry.

Each scan is registered by KISS-ICP (point-to-point ICP against its voxel-hash local map)
starting from the wheel-odometry prediction. The correction ICP applies to that prediction is
then kept only along the planar directions (x, y, yaw) the scan geometry actually constrains:
the point-to-line Hessian of the scan's horizontal slice tells how many points constrain each
direction, and a direction seen by few points (a featureless corridor's axis) falls back on
wheel odometry. A planar robot keeps z, roll and pitch fixed. `KissScanMatcher` holds the
KISS-ICP parts (built by its public factories from `kiss_config`); `LidarOdometry` drives
them one scan at a time.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from kiss_icp.config import KISSConfig
from kiss_icp.config.config import (
    AdaptiveThresholdConfig,
    DataConfig,
    MappingConfig,
    RegistrationConfig,
)
from kiss_icp.mapping import get_voxel_hash_map
from kiss_icp.registration import get_registration
from kiss_icp.threshold import get_threshold_estimator
from kiss_icp.voxelization import voxel_down_sample
from pydantic import BaseModel, ConfigDict, Field
from scipy.spatial import cKDTree

from slam.io import ScanLog
from slam.trajectory import Trajectory

__all__ = [
    "KissScanMatcher",
    "LidarOdometry",
    "OdometryConfig",
    "OdometryError",
    "OdometryResult",
    "planar_slice",
    "kiss_config",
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
    point_to_plane_iterations: int = Field(
        0,
        ge=0,
        description="point-to-plane refinements of ICP's answer with the wheel prior (0: off)",
    )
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


class KissScanMatcher:
    """KISS-ICP's voxel-hash local map, ICP threshold and point-to-point ICP, one step each.

    Built from kiss-icp's public factories (`get_registration`, `get_voxel_hash_map`,
    `get_threshold_estimator`, `voxel_down_sample`) rather than `KissICP.register_frame`,
    which takes no initial guess (PRBonn/kiss-icp#183) and always maps its raw ICP pose,
    while this odometry seeds ICP with wheel odometry and maps the fused pose, or none.
    """

    def __init__(self, config: KISSConfig):
        self.config = config
        self._threshold = get_threshold_estimator(config)
        self._registration = get_registration(config)
        self._map = get_voxel_hash_map(config)

    @property
    def max_range_m(self) -> float:
        return float(self.config.data.max_range)

    def voxelize(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(source, map points) of a scan (n, 3): KISS-ICP's two voxel grids (1.5, 0.5 voxel)."""
        voxel_m = float(self.config.mapping.voxel_size or 0.0)
        frame_down = voxel_down_sample(points, voxel_m * 0.5)
        return voxel_down_sample(frame_down, voxel_m * 1.5), frame_down

    def threshold_m(self) -> float:
        """The ICP kernel sigma [m] the next alignment uses."""
        return float(self._threshold.get_threshold())

    def align(self, source: np.ndarray, guess: np.ndarray) -> np.ndarray:
        """ICP of source (n, 3) onto the local map from guess (4, 4): the pose T_world_base."""
        sigma = self._threshold.get_threshold()
        icp = self._registration.align_points_to_map(
            points=source,
            voxel_map=self._map,
            initial_guess=guess,
            max_correspondance_distance=3.0 * sigma,
            kernel=sigma,
        )
        self._threshold.update_model_deviation(np.linalg.inv(guess) @ icp)
        return np.asarray(icp)

    def insert(self, frame_down: np.ndarray, pose: np.ndarray) -> None:
        """Add a scan's map points (base frame) at pose (4, 4); far voxels are dropped."""
        self._map.update(frame_down, pose)

    def empty(self) -> bool:
        return bool(self._map.empty())

    def map_points(self) -> np.ndarray:
        """The local map's points, (m, 3) world frame."""
        return self._map.point_cloud()


def kiss_config(
    config: OdometryConfig, max_range_m: float, planar_scans: bool | None = None
) -> KISSConfig:
    """The KISS-ICP settings of a lidar odometry (no deskew; voxel from range when unset)."""
    if config.voxel_size_m is not None:
        voxel_m = float(config.voxel_size_m)
    elif planar_scans is None or planar_scans:
        voxel_m = float(np.clip(max_range_m / 100.0, 0.05, 0.1))
    else:
        voxel_m = float(np.clip(max_range_m / 100.0, 0.1, 0.15))
    return KISSConfig(
        data=DataConfig(
            max_range=float(max_range_m), min_range=float(config.min_range_m), deskew=False
        ),
        mapping=MappingConfig(
            voxel_size=voxel_m, max_points_per_voxel=config.max_points_per_voxel
        ),
        registration=RegistrationConfig(
            max_num_iterations=config.max_iterations,
            convergence_criterion=config.convergence,
            max_num_threads=config.max_threads,
        ),
        adaptive_threshold=AdaptiveThresholdConfig(fixed_threshold=config.icp_threshold_m),
    )


@dataclass(frozen=True)
class _Registered:
    """One scan's outcome before the tracking check: pose (4, 4), constraint counts (3,)."""

    pose: np.ndarray
    counts: np.ndarray
    degenerate: bool = False
    rejected: bool = False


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
        self.config = config
        self.matcher = KissScanMatcher(kiss_config(config, max_range_m, planar_scans))
        T0 = np.asarray(T_world_base0, dtype=np.float64)
        self.z_m = float(T0[2, 3])
        self.pose = _project_planar(T0, self.z_m) if config.planar else T0.copy()
        self._first = True
        self._planar_scans = planar_scans
        self._lidar_z_m = lidar_z_m
        self._cut_z: float | None = None  # 3D scans: points below are floor and dropped
        self._tree: cKDTree | None = None
        self._tree_pts = np.zeros((0, 3))
        self._since_tree = 0
        self._recent_q: list[float] = []
        self._suspect = 0
        self.lost = False  # sticky: once lost, wheel odometry only and no map updates
        self.last_inlier_fraction = 1.0

    def register(
        self, points_base: np.ndarray, odom_delta: np.ndarray, slice_xy: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, bool, bool]:
        """Register one scan (base frame, (n, 3)) given the wheel-odometry increment (4, 4).

        slice_xy: (m, 2) horizontal-slice points for the degeneracy analysis (default: all xy).
        Returns the fused pose (4, 4), the constraint counts (3,), degenerate, rejected.
        """
        guess = self._predict(odom_delta)
        source, frame_down = self._source(self._crop(np.asarray(points_base, dtype=np.float64)))
        insert = True
        if self.lost:
            reg, insert = _Registered(guess, np.zeros(3)), False
        elif self._first or len(source) < 3 or self.matcher.empty():
            reg = _Registered(guess, np.zeros(3))
            self._first = False
        else:
            reg = self._match(source, guess, source[:, :2] if slice_xy is None else slice_xy)
        new_pose = reg.pose
        if not self.lost and not self._first and len(source) >= 3:
            new_pose, insert = self._check_tracking(source, new_pose, guess)
        if insert:
            self.matcher.insert(frame_down, new_pose)
        self.pose = new_pose
        return new_pose, reg.counts, reg.degenerate, reg.rejected

    def _predict(self, odom_delta: np.ndarray) -> np.ndarray:
        """The wheel-odometry prediction of the next pose (4, 4), planar if the robot is."""
        guess = self.pose @ np.asarray(odom_delta, dtype=np.float64)
        return _project_planar(guess, self.z_m) if self.config.planar else guess

    def _crop(self, pts: np.ndarray) -> np.ndarray:
        """The scan's points (n, 3) worth registering: no floor (3D scans), within range.

        The first scan with points decides whether scans are planar (unless told) and where
        the floor of 3D scans lies.
        """
        cfg = self.config
        if self._first and len(pts):
            if self._planar_scans is None:  # auto-detect: a 2D scanner's points share one z
                self._planar_scans = bool(np.ptp(pts[:, 2]) < 0.05)
            if not self._planar_scans and cfg.ground_clearance_m is not None:
                fz = floor_height(pts, self._lidar_z_m)
                self._cut_z = None if fz is None else fz + cfg.ground_clearance_m
        if self._cut_z is not None:
            pts = pts[pts[:, 2] > self._cut_z]
        r = np.linalg.norm(pts, axis=1)
        return pts[(r >= cfg.min_range_m) & (r <= self.matcher.max_range_m)]

    def _source(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(ICP source points, map points) of a cropped scan, the source thinned evenly."""
        source, frame_down = self.matcher.voxelize(pts)
        n_max = self.config.max_source_points
        if n_max is not None and len(source) > n_max:
            keep = np.linspace(0, len(source) - 1, n_max).astype(np.intp)
            source = source[keep]  # even thinning: ICP cost is linear in the source points
        return source, frame_down

    def _match(self, source: np.ndarray, guess: np.ndarray, xy: np.ndarray) -> _Registered:
        """ICP from the prediction; a too large correction is rejected, the rest fused.

        With point_to_plane_iterations > 0 the planar correction is re-estimated
        point-to-plane against the local map with the wheel prediction as a prior
        (`_prior_refined`): along a direction the scene leaves free (a racked aisle)
        KISS-ICP's nearest-point matches stick to where earlier scans put the points, and its
        answer lags the robot; point-to-plane residuals carry no pull along a wall.
        """
        cfg = self.config
        corr = np.linalg.inv(guess) @ self.matcher.align(source, guess)  # predicted body frame
        ex, ey, eth = _planar_of(corr)
        if np.hypot(ex, ey) > cfg.max_correction_m or abs(eth) > cfg.max_correction_rad:
            return _Registered(guess, np.zeros(3), rejected=True)
        counts, kept = self._constrained_correction(np.array([ex, ey, eth]), xy)
        if cfg.point_to_plane_iterations > 0:
            refined = self._prior_refined(source, guess, np.array([ex, ey, eth]))
            if refined is not None:
                kept = _se2(*refined)
        w = counts / (counts + cfg.min_constraining_points)
        degenerate = bool(np.any(w < 0.5))
        if cfg.planar:
            return _Registered(_project_planar(guess @ kept, self.z_m), counts, degenerate)
        # keep ICP's z/roll/pitch, replace its planar correction by the fused one
        full = corr.copy()
        full[:3, :3] = kept[:3, :3] @ _se2(0, 0, -eth)[:3, :3] @ corr[:3, :3]
        full[:2, 3] = kept[:2, 3]
        return _Registered(guess @ full, counts, degenerate)

    def _constrained_correction(
        self, e_planar: np.ndarray, xy: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The planar ICP correction (dx, dy, dyaw) kept along the directions the scan's
        slice xy (m, 2) constrains: (constraint counts (3,), correction as SE(2) (4, 4)).

        Each eigen-direction of the point-to-line Hessian keeps the share c / (c + c_min)
        of the correction, c the number of points constraining it.
        """
        cfg = self.config
        scale = 1.0
        if len(xy) > cfg.hessian_points:  # thin evenly, count in full-scan points
            scale = len(xy) / cfg.hessian_points
            xy = xy[np.linspace(0, len(xy) - 1, cfg.hessian_points).astype(np.intp)]
        H = scale * constraint_hessian(xy, cfg.normal_neighbours, cfg.rotation_scale_m)
        c, V = np.linalg.eigh(H)
        c = np.maximum(c, 0.0)
        w = c / (c + cfg.min_constraining_points)
        L = cfg.rotation_scale_m
        e = np.array([e_planar[0], e_planar[1], L * e_planar[2]])
        ef = V @ (w * (V.T @ e))
        return c, _se2(ef[0], ef[1], ef[2] / L)

    def _prior_refined(
        self, source: np.ndarray, guess: np.ndarray, e0: np.ndarray
    ) -> np.ndarray | None:
        """Planar correction (dx, dy, dyaw) (3,) of guess (4, 4), predicted body frame:
        point-to-plane Gauss-Newton on the local map from ICP's correction e0 (3,), with the
        prior min_constraining_points · |(dx, dy, L·dyaw)|² pulling toward the prediction.

        Each source point (n, 3) is matched to its nearest map point; the residual is the
        distance along that map point's horizontal normal (PCA of its neighbours' xy),
        Geman-McClure weighted with the ICP kernel. A direction constrained by c points keeps
        about c / (c + c_min) of what the map says. None when the map is too small to match against.
        """
        cfg = self.config
        tree, pts = self._map_tree()
        k = cfg.normal_neighbours
        if tree is None or len(pts) < k + 1 or len(source) < 3:
            return None
        L = cfg.rotation_scale_m
        sigma = self.matcher.threshold_m()
        gate = 3.0 * sigma
        e = e0.astype(np.float64).copy()
        for _ in range(cfg.point_to_plane_iterations):
            T = guess @ _se2(*e)
            R2 = T[:2, :2]
            p = source @ T[:3, :3].T + T[:3, 3]  # [n, 3] world
            d, j = tree.query(p, k=1, distance_upper_bound=gate)
            ok = np.isfinite(d)
            if np.count_nonzero(ok) < k:
                return None
            q = pts[j[ok]]  # [m, 3]
            _, nb_idx = tree.query(q, k=k)
            nb = pts[nb_idx][:, :, :2]  # [m, k, 2]: horizontal normals (planar motion)
            nb = nb - nb.mean(axis=1, keepdims=True)
            C = np.einsum("mki,mkj->mij", nb, nb) / k
            evals, evecs = np.linalg.eigh(C)
            normal = evecs[:, :, 0]  # [m, 2] world
            planarity = 1.0 - evals[:, 0] / np.maximum(evals[:, 1], 1e-12)
            r = np.einsum("mi,mi->m", normal, p[ok, :2] - q[:, :2])  # [m]
            # planar motion in the predicted body frame: d p / d(dx, dy) = R2 and
            # d p / d dyaw = R2 · perp(rotated body point)
            pb = source[ok, :2] @ _se2(0, 0, e[2])[:2, :2].T  # [m, 2] pred. frame
            nw = normal @ R2  # normals in the predicted frame, [m, 2]
            J = np.column_stack(
                [nw[:, 0], nw[:, 1], pb[:, 0] * nw[:, 1] - pb[:, 1] * nw[:, 0]]
            )  # [m, 3] wrt (dx, dy, dyaw)
            J[:, 2] /= L
            w = planarity * (sigma**2 / (sigma**2 + r**2)) ** 2
            H = np.einsum("m,mi,mj->ij", w, J, J)
            g = np.einsum("m,mi,m->i", w, J, r)
            es = np.array([e[0], e[1], L * e[2]])
            lam = cfg.min_constraining_points
            step = np.linalg.solve(H + lam * np.eye(3), -(g + lam * es))
            es = es + step
            e = np.array([es[0], es[1], es[2] / L])
            if np.hypot(step[0], step[1]) < 1e-5 and abs(step[2]) < 1e-5:
                break
        return e

    def _map_tree(self) -> tuple[cKDTree | None, np.ndarray]:
        """KD-tree of the local map's points and those points (m, 3), rebuilt every
        map_check_every scans."""
        if self._tree is None or self._since_tree >= self.config.map_check_every:
            pts = self.matcher.map_points()
            self._tree_pts = np.asarray(pts, dtype=np.float64)
            self._tree = cKDTree(self._tree_pts) if len(pts) else None
            self._since_tree = 0
        return self._tree, self._tree_pts

    def _check_tracking(
        self, source: np.ndarray, pose: np.ndarray, guess: np.ndarray
    ) -> tuple[np.ndarray, bool]:
        """(pose, map it?) after checking the scan still matches the local map.

        A scan matching far fewer points than the recent ones is suspect and not mapped;
        `lost_scans` suspect scans in a row mean tracking is lost (a kidnap): from then on
        the prediction, unmapped.
        """
        cfg = self.config
        q = self._inlier_fraction(source, pose)
        self.last_inlier_fraction = q
        ref = float(np.median(self._recent_q)) if self._recent_q else q
        if len(self._recent_q) >= 5 and q < cfg.lost_ratio * ref:
            self._suspect += 1
            if self._suspect >= cfg.lost_scans:
                self.lost = True
                return guess, False
            return pose, False  # never map a scan that does not fit
        self._suspect = 0
        self._recent_q = (self._recent_q + [q])[-20:]
        return pose, True

    def _inlier_fraction(self, source: np.ndarray, pose: np.ndarray) -> float:
        """Fraction of the scan's points within inlier_distance_m of the local map."""
        self._map_tree()
        self._since_tree += 1
        if self._tree is None or len(source) == 0:
            return 1.0
        p = source @ pose[:3, :3].T + pose[:3, 3]
        d, _ = self._tree.query(p, k=1, distance_upper_bound=self.config.inlier_distance_m)
        return float(np.mean(np.isfinite(d)))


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
