"""Maps from registered scans: a log-odds occupancy grid (PGM + YAML) and a 3D cloud (PLY).

Grid convention (ROS map_server): cell (row i, col j) covers x in origin_x + [j, j+1)·res,
y in origin_y + [i, i+1)·res; the PGM's first image row is the grid's last row (top = +y).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from slam._atomic import atomic_file, atomic_path

__all__ = [
    "CloudConfig",
    "GridConfig",
    "MapError",
    "OccupancyGrid",
    "build_cloud",
    "build_grid",
    "read_map",
    "write_map",
    "write_ply",
]


class MapError(ValueError):
    """Bad map input or map file; one line naming the file or argument and the problem."""


class GridConfig(BaseModel):
    """Occupancy-grid settings (m; log-odds are natural-log ratios)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    resolution_m: float = Field(0.05, gt=0)
    margin_m: float = Field(0.5, ge=0)
    l_occ: float = Field(0.85, gt=0, description="log-odds added to a hit cell")
    l_free: float = Field(0.4, gt=0, description="log-odds removed from a traversed cell")
    l_min: float = Field(-4.0, lt=0)
    l_max: float = Field(4.0, gt=0)
    occupied_thresh: float = Field(0.65, gt=0, lt=1)
    free_thresh: float = Field(0.196, gt=0, lt=1)
    keyframe_dist_m: float = Field(0.1, ge=0, description="insert a scan after this travel")
    keyframe_angle_rad: float = Field(0.05, ge=0)
    max_scans_between: int = Field(20, ge=1, description="...or after this many scans")


class CloudConfig(BaseModel):
    """3D point-cloud map settings."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    voxel_m: float = Field(0.05, gt=0)
    outlier_neighbours: int = Field(20, ge=1)
    outlier_std_ratio: float = Field(2.0, gt=0)


@dataclass(frozen=True)
class OccupancyGrid:
    """log_odds: (H, W) float32, row i = y; resolution_m; origin_xy: (2,) lower-left corner [m]."""

    log_odds: np.ndarray
    resolution_m: float
    origin_xy: np.ndarray
    occupied_thresh: float = 0.65
    free_thresh: float = 0.196

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.log_odds.shape[0]), int(self.log_odds.shape[1]))

    def probability(self) -> np.ndarray:
        """Occupancy probability per cell, (H, W); 0.5 where never observed."""
        return 1.0 / (1.0 + np.exp(-self.log_odds.astype(np.float64)))

    def occupied(self) -> np.ndarray:
        """(H, W) bool, p > occupied_thresh."""
        return self.probability() > self.occupied_thresh

    def free(self) -> np.ndarray:
        """(H, W) bool, p < free_thresh."""
        return self.probability() < self.free_thresh

    def cell_of(self, xy: np.ndarray) -> np.ndarray:
        """Integer (row, col) of points (n, 2) [m]; may fall outside the grid."""
        ij = np.floor((np.asarray(xy)[:, ::-1] - self.origin_xy[::-1]) / self.resolution_m)
        return ij.astype(np.int64)

    def centres(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Centres (n, 2) [m] of cells (rows, cols)."""
        return self.origin_xy + (np.column_stack([cols, rows]) + 0.5) * self.resolution_m


def _NEIGHBOURS(W: int) -> np.ndarray:
    return np.array([dr * W + dc for dr in (-1, 0, 1) for dc in (-1, 0, 1)], dtype=np.int64)


def _ray_cells(
    o_ij: np.ndarray, e_ij: np.ndarray, shape: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """Cells traversed by rays from one origin cell to end cells, excluding the end cells.

    Vectorised digital differential analyser over all rays at once (a supercover-free
    Bresenham equivalent: one cell per step along the dominant axis). Returns flat indices of
    the free cells and of the end cells (each may repeat).
    """
    H, W = shape
    d = e_ij - o_ij  # [R, 2]
    n = np.abs(d).max(axis=1)  # steps per ray
    ray = np.repeat(np.arange(len(d)), n)
    # step index 0..n-1 within each ray
    start = np.concatenate([[0], np.cumsum(n)[:-1]])
    k = np.arange(int(n.sum())) - np.repeat(start, n)
    frac = k / np.maximum(n[ray], 1)
    cells = np.rint(o_ij + d[ray] * frac[:, None]).astype(np.int64)
    ok = (cells[:, 0] >= 0) & (cells[:, 0] < H) & (cells[:, 1] >= 0) & (cells[:, 1] < W)
    free = cells[ok, 0] * W + cells[ok, 1]
    eok = (e_ij[:, 0] >= 0) & (e_ij[:, 0] < H) & (e_ij[:, 1] >= 0) & (e_ij[:, 1] < W)
    hit = e_ij[eok, 0] * W + e_ij[eok, 1]
    return free, hit


def keyframes(poses_xy_yaw: np.ndarray, cfg: GridConfig) -> np.ndarray:
    """Indices of scans to insert: after keyframe_dist_m / _angle_rad of motion or N scans."""
    keep = [0]
    last = poses_xy_yaw[0]
    for k in range(1, len(poses_xy_yaw)):
        p = poses_xy_yaw[k]
        dth = abs(np.angle(np.exp(1j * (p[2] - last[2]))))
        if (
            np.hypot(*(p[:2] - last[:2])) >= cfg.keyframe_dist_m
            or dth >= cfg.keyframe_angle_rad
            or k - keep[-1] >= cfg.max_scans_between
        ):
            keep.append(k)
            last = p
    return np.asarray(keep, dtype=np.int64)


def build_grid(
    origins_xy: np.ndarray, endpoints_xy: list[np.ndarray], cfg: GridConfig | None = None
) -> OccupancyGrid:
    """Log-odds grid from 2D scans in the world frame.

    origins_xy: (K, 2) sensor positions [m]; endpoints_xy: K arrays (n_k, 2) of beam end
    points [m]. Each scan adds l_occ to its end cells and subtracts l_free from the cells its
    beams cross (each cell at most once per scan).
    """
    cfg = cfg or GridConfig()
    origins_xy = np.asarray(origins_xy, dtype=np.float64).reshape(-1, 2)
    if len(origins_xy) != len(endpoints_xy):
        raise MapError(
            f"build_grid: {len(origins_xy)} origins but {len(endpoints_xy)} scans of end points"
        )
    allp = np.concatenate([origins_xy, *[np.asarray(e).reshape(-1, 2) for e in endpoints_xy]])
    if len(allp) == 0:
        raise MapError("build_grid: no scans to map")
    res = cfg.resolution_m
    lo = np.floor((allp.min(axis=0) - cfg.margin_m) / res) * res
    hi = allp.max(axis=0) + cfg.margin_m
    W, H = (np.ceil((hi - lo) / res).astype(np.int64) + 1).tolist()
    grid = OccupancyGrid(
        np.zeros((H, W), np.float32), res, lo, cfg.occupied_thresh, cfg.free_thresh
    )
    L = grid.log_odds.reshape(-1)
    free_m = np.zeros(H * W, bool)  # cells of one scan, each counted once (masks, not sorts)
    hit_m = np.zeros(H * W, bool)
    for o, e in zip(origins_xy, endpoints_xy):
        e = np.asarray(e, dtype=np.float64).reshape(-1, 2)
        if len(e) == 0:
            continue
        o_ij = grid.cell_of(o[None])[0]
        e_ij = grid.cell_of(e)
        free, hit = _ray_cells(o_ij, e_ij, (H, W))
        free_m[:] = False
        hit_m[:] = False
        free_m[free] = True
        hit_m[hit] = True
        # a hit cell and its 8 neighbours are never freed by the same scan: grazing beams
        # would otherwise erase the wall cells next to their own end points
        nb = (hit[:, None] + _NEIGHBOURS(W)[None, :]).ravel()
        free_m[nb[(nb >= 0) & (nb < H * W)]] = False
        L[free_m] -= cfg.l_free
        L[hit_m] += cfg.l_occ
    np.clip(L, cfg.l_min, cfg.l_max, out=L)
    return grid


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    with atomic_file(path, "wb") as f:
        f.write(data)


def write_map(yaml_path: str | os.PathLike[str], grid: OccupancyGrid) -> None:
    """Write `<name>.pgm` (binary P5, trinary 0/205/254) and the map_server YAML beside it."""
    yaml_path = Path(yaml_path)
    pgm_path = yaml_path.with_suffix(".pgm")
    img = np.full(grid.shape, 205, np.uint8)  # unknown
    img[grid.free()] = 254
    img[grid.occupied()] = 0
    img = img[::-1]  # first image row = top = largest y
    H, W = grid.shape
    header = f"P5\n# relock-testbed occupancy grid {grid.resolution_m} m/cell\n{W} {H}\n255\n"
    _atomic_write_bytes(pgm_path, header.encode() + img.tobytes())
    text = (
        f"image: {pgm_path.name}\n"
        f"mode: trinary\n"
        f"resolution: {grid.resolution_m:.6f}\n"
        f"origin: [{grid.origin_xy[0]:.6f}, {grid.origin_xy[1]:.6f}, 0.0]\n"
        f"negate: 0\n"
        f"occupied_thresh: {grid.occupied_thresh}\n"
        f"free_thresh: {grid.free_thresh}\n"
    )
    _atomic_write_bytes(yaml_path, text.encode())


def _parse_yaml(path: Path) -> dict[str, str]:
    out: dict[str, str] = {}
    for line in path.read_text().splitlines():
        s = line.split("#", 1)[0].strip()
        if s and ":" in s:
            k, v = s.split(":", 1)
            out[k.strip()] = v.strip()
    return out


def read_map(yaml_path: str | os.PathLike[str]) -> OccupancyGrid:
    """Read a map_server YAML + PGM (P5, 8 bit) into a grid (log-odds ±l=2 for occ/free, 0 else)."""
    yaml_path = Path(yaml_path)
    if not yaml_path.is_file():
        raise MapError(f"{yaml_path}: no such map YAML file")
    meta = _parse_yaml(yaml_path)
    try:
        res = float(meta["resolution"])
        origin = [float(v) for v in meta["origin"].strip("[]").split(",")]
        negate = int(meta.get("negate", "0"))
        occ_t = float(meta.get("occupied_thresh", "0.65"))
        free_t = float(meta.get("free_thresh", "0.196"))
        image = meta["image"]
    except (KeyError, ValueError) as e:
        raise MapError(f"{yaml_path}: bad or missing map field ({e})") from None
    pgm = yaml_path.parent / image
    if not pgm.is_file():
        raise MapError(f"{yaml_path}: image {image!r} not found beside it")
    raw = pgm.read_bytes()
    parts: list[bytes] = []
    pos = 0
    while len(parts) < 4:
        while pos < len(raw) and raw[pos : pos + 1].isspace():
            pos += 1
        if raw[pos : pos + 1] == b"#":
            pos = raw.index(b"\n", pos) + 1
            continue
        end = pos
        while end < len(raw) and not raw[end : end + 1].isspace():
            end += 1
        parts.append(raw[pos:end])
        pos = end
    if parts[0] != b"P5" or int(parts[3]) != 255:
        raise MapError(f"{pgm}: only binary 8-bit PGM (P5, maxval 255) is supported")
    W, H = int(parts[1]), int(parts[2])
    img = np.frombuffer(raw[pos + 1 : pos + 1 + W * H], np.uint8)
    if img.size != W * H:
        raise MapError(f"{pgm}: image truncated ({img.size} of {W * H} pixels)")
    img = img.reshape(H, W)[::-1].astype(np.float64)
    p = img / 255.0 if negate else (255.0 - img) / 255.0
    L = np.zeros((H, W), np.float32)
    L[p > occ_t] = 2.0
    L[p < free_t] = -2.0
    return OccupancyGrid(L, res, np.array(origin[:2]), occ_t, free_t)


def build_cloud(points_world: np.ndarray, cfg: CloudConfig | None = None) -> np.ndarray:
    """Voxel-downsampled, outlier-filtered 3D map (open3d), (n, 3) float64 [m]."""
    import open3d as o3d  # ~1 s to import: only runs that build the 3D map load it

    cfg = cfg or CloudConfig()
    pts = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0:
        return np.zeros((0, 3))
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pc = pc.voxel_down_sample(cfg.voxel_m)
    if len(pc.points) > cfg.outlier_neighbours:
        pc, _ = pc.remove_statistical_outlier(cfg.outlier_neighbours, cfg.outlier_std_ratio)
    return np.asarray(pc.points)


def write_ply(path: str | os.PathLike[str], points: np.ndarray) -> None:
    """Write a point cloud (n, 3) [m] as binary PLY via open3d, atomically."""
    import open3d as o3d  # ~1 s to import: only runs that write the 3D map load it

    path = Path(path)
    with atomic_path(path, suffix=".ply") as tmp:  # open3d picks the format by suffix
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
        if not o3d.io.write_point_cloud(tmp, pc, write_ascii=False):  # type: ignore[arg-type]
            raise MapError(f"{path}: open3d could not write the point cloud")
