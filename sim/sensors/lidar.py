"""Simulated spinning lidar from `mujoco.mj_multiRay`: planar or multi-channel 3D scans.

Rays leave the `lidar` site. By default they are cast in `World.lidar_model`, a static copy
of the world (shelf cartons merged per rack level) without the robot, because mj_multiRay
visits every geom of a model per ray; with `use_proxies=False` they are cast in the full
model, where the robot's own geoms are excluded twice over (its geom groups are not in
`LIDAR_GEOM_GROUPS`, and `bodyexclude` is the base). Either way it never sees itself.
Returns are kept between `min_range_m` and `max_range_m`; each ray drops out with
probability `dropout`; Gaussian range noise of std `range_noise_m` is added. Points are in
the lidar frame (x forward, y left, z up). A scan is a snapshot (no motion distortion).
"""

from __future__ import annotations

import copy

import mujoco
import numpy as np

from scenarios.schema import Lidar as LidarConfig
from sim.world import LIDAR_GEOM_GROUPS, World


class LidarError(ValueError):
    """Bad lidar input (one-line message)."""


def _multi_ray(m: mujoco.MjModel, d: mujoco.MjData, exclude: int, dirs_lidar: np.ndarray,
               T_world_lidar: np.ndarray, max_range_m: float, geomid: np.ndarray,
               dist: np.ndarray) -> None:
    """Cast rays dirs_lidar (R, 3) from the lidar pose (4, 4) into geomid / dist (R,)."""
    p = np.ascontiguousarray(T_world_lidar[:3, 3], dtype=np.float64)
    vec = (dirs_lidar @ T_world_lidar[:3, :3].T).reshape(-1)
    mujoco.mj_multiRay(m, d, p, vec, LIDAR_GEOM_GROUPS, 1, exclude, geomid, dist, None,
                       len(dirs_lidar), max_range_m)


def ray_directions(cfg: LidarConfig) -> np.ndarray:
    """Unit ray directions (channels·beams, 3) in the lidar frame, channel-major."""
    if cfg.fov_h_deg >= 360.0:
        az = np.arange(cfg.beams) * (2 * np.pi / cfg.beams)
    else:
        half = np.deg2rad(cfg.fov_h_deg) / 2
        az = np.linspace(-half, half, cfg.beams)
    if cfg.channels == 1:
        el = np.zeros(1)
    else:
        half_v = np.deg2rad(cfg.fov_v_deg) / 2
        el = np.linspace(-half_v, half_v, cfg.channels)
    E, A = np.meshgrid(el, az, indexing="ij")
    d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1)
    return d.reshape(-1, 3)


class Lidar:
    """One verb: `scan()` casts every ray from the current lidar pose of `world.data`."""

    def __init__(self, world: World, cfg: LidarConfig, rng: np.random.Generator,
                 use_proxies: bool = True) -> None:
        self.world = world
        self.use_proxies = use_proxies
        self.cfg = cfg
        self.rng = rng
        self.dirs_lidar = ray_directions(cfg)  # (R, 3)
        n = len(self.dirs_lidar)
        self.n_rays = n
        self._geomid = np.zeros(n, dtype=np.int32)
        self._dist = np.zeros(n, dtype=np.float64)
        self.rays_cast = 0
        #: (model, data) the rays are cast in after `cull_to_plane` (None: the usual model)
        self.culled: tuple[mujoco.MjModel, mujoco.MjData] | None = None

    def cull_to_plane(self, z_m: float, margin_m: float = 0.01) -> int:
        """Cast later rays in a copy of the proxy model without the boxes that a horizontal
        ray at height z_m [m] cannot hit (world z extent farther than margin_m from z_m):
        the same ranges and geom ids for such rays, fewer geoms visited per ray. Only for
        planar lidars whose rays stay horizontal at z_m (the caller's promise). Returns the
        number of geoms culled (0 without a proxy model)."""
        m0, d0 = self.world.lidar_model, self.world.lidar_data
        if not self.use_proxies or m0 is None or d0 is None or self.cfg.channels != 1:
            return 0
        R = d0.geom_xmat.reshape(-1, 3, 3)
        hz = (np.abs(R[:, 2, :]) * m0.geom_size).sum(axis=1)  # box half-height in world z
        far = (m0.geom_type == mujoco.mjtGeom.mjGEOM_BOX) & \
            (np.abs(d0.geom_xpos[:, 2] - z_m) > hz + margin_m)
        off = [g for g in range(6) if not LIDAR_GEOM_GROUPS[g]]
        if not far.any() or not off:
            return 0
        m = copy.deepcopy(m0)
        m.geom_group[far] = off[0]
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        self.culled = (m, d)
        return int(far.sum())

    @property
    def planar(self) -> bool:
        return self.cfg.channels == 1

    def cast(self, T_world_lidar: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Noise-free ranges (R,) [m] (-1: no hit within max range) and hit geom ids (R,).

        The pose defaults to the current base pose (qpos) composed with T_base_lidar.
        """
        if self.culled is not None:
            (m, d), exclude = self.culled, -1
        elif self.use_proxies and self.world.lidar_model is not None:
            m, d, exclude = self.world.lidar_model, self.world.lidar_data, -1
        else:
            m, d, exclude = self.world.model, self.world.data, self.world.base_body_id
        if T_world_lidar is None:
            T_world_lidar = self.world.T_world_base() @ self.world.T_base_lidar
        _multi_ray(m, d, exclude, self.dirs_lidar, T_world_lidar, self.cfg.max_range_m,
                   self._geomid, self._dist)
        self.rays_cast += self.n_rays
        return self._dist.copy(), self._geomid.copy()

    def caster(self) -> ScanCaster | None:
        """A picklable stand-in that casts this lidar's scans in another process (None when
        the rays need the full, moving world: `use_proxies=False` or no proxy model)."""
        if not self.use_proxies or self.world.lidar_model is None:
            return None
        return ScanCaster(self.world.lidar_model, self.cfg)

    def scan(self, T_world_lidar: np.ndarray | None = None) -> np.ndarray:
        """Points (n, 3) float32 [m] in the lidar frame for the returns of one scan."""
        r, _ = self.cast(T_world_lidar)
        return self.points(r, *self.draw_noise())

    def draw_noise(self) -> tuple[np.ndarray, np.ndarray]:
        """One scan's share of the generator: range noise (R,) [m] and kept rays (R,) bool.

        Draws exactly what `scan` draws, so noise drawn now and rays cast later (`points`)
        give the scan `scan` would have given at the same point in the stream.
        """
        n = self.n_rays
        noise = self.rng.normal(0.0, self.cfg.range_noise_m, size=n) if self.cfg.range_noise_m \
            else np.zeros(n)
        keep = self.rng.random(n) >= self.cfg.dropout if self.cfg.dropout else np.ones(n, bool)
        return noise, keep

    def points(self, r: np.ndarray, noise: np.ndarray, keep: np.ndarray) -> np.ndarray:
        """Points (n, 3) float32 [m], lidar frame, from ranges (R,) and `draw_noise` output."""
        return _points(self.cfg, self.dirs_lidar, r, noise, keep)


class ScanCaster:
    """Casts scans of a `Lidar` in its static proxy model; picklable (for a helper process).

    `points(T_world_lidar (K, 4, 4), noise_m (K, R), keep (K, R))` gives the K scans the
    lidar's `cast` + `points` give for the same poses and pre-drawn noise.
    """

    def __init__(self, lidar_model: mujoco.MjModel, cfg: LidarConfig):
        self.model = lidar_model
        self.cfg = cfg

    def points(self, T_world_lidar: np.ndarray, noise_m: np.ndarray,
               keep: np.ndarray) -> list[np.ndarray]:
        d = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, d)  # static proxies: placed once
        dirs = ray_directions(self.cfg)
        n = len(dirs)
        geomid, dist = np.zeros(n, np.int32), np.zeros(n, np.float64)
        out = []
        for T, noise, kp in zip(T_world_lidar, noise_m, keep):
            _multi_ray(self.model, d, -1, dirs, T, self.cfg.max_range_m, geomid, dist)
            out.append(_points(self.cfg, dirs, dist, noise, kp))
        return out


def _points(cfg: LidarConfig, dirs: np.ndarray, r: np.ndarray, noise: np.ndarray,
            keep: np.ndarray) -> np.ndarray:
    keep = keep & (r >= cfg.min_range_m) & (r <= cfg.max_range_m)
    rn = r + noise
    keep &= rn > 0
    return (dirs[keep] * rn[keep, None]).astype(np.float32)
