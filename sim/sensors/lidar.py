"""Simulated scanning lidar from `mujoco.mj_multiRay`: planar or multi-channel 3D scans.

Rays leave the `lidar` site. By default they are cast in `World.lidar_model`, a static copy
of the world (shelf cartons merged per rack level) without the robot, because mj_multiRay
visits every geom of a model per ray; with `use_proxies=False` they are cast in the full
model, where the robot's own geoms are excluded twice over (its geom groups are not in
`LIDAR_GEOM_GROUPS`, and `bodyexclude` is the base). Either way it never sees itself.
Points are in the lidar frame (x forward, y left, z up).

What a real time-of-flight scanner adds to the geometry (`scenarios.schema.Lidar`; defaults
from the SICK TiM571 data sheet):
- **Return or not.** The echo of a diffuse surface falls with its near-infrared remission
  ρ, the cosine of the incidence angle and 1/r²; a beam returns when ρ·cos(i)/r² reaches
  what a 10 % target gives at `range_10pct_m`. Metal and glass have low diffuse remission
  (`REMISSION`) but glint back within `glint_deg` of normal incidence: shiny racks and
  windows drop out at grazing angles and far away, dark concrete far away, as in the
  Hokuyo URG-04LX characterisation of Kneip et al. (ICRA 2009: faulty or missing returns on
  dark surfaces and on shiny ones at high incidence). Then each ray drops out at random with
  probability `dropout`.
- **Range error.** A bias per surface material, drawn once per run (std `systematic_m`:
  the data sheet's systematic band, which covers remission and temperature); on inclined
  surfaces the near edge of the light spot (`spot_mrad`, SICK TiM3xx/4xx/8xx operating
  instructions: 8.6 + 5.8 mrad) returns first, so the range reads short by r·tan(i)·spot/2;
  plus Gaussian noise of std `range_noise_m` per ray.
- **Rolling scan.** With `rolling`, the beams of a scan are measured over the rotation
  (azimuth sector k at k/`ROLLING_SECTORS` of the sweep, the sweep lasting fov/360 of the
  period), each sector cast from the pose of that moment, and reported in the frame of that
  moment: the skew a moving robot's scans really have (`sim.motion` supplies the poses).
"""

from __future__ import annotations

import copy

import mujoco
import numpy as np

from scenarios.layout import lidar_proxies
from scenarios.schema import MATERIALS
from scenarios.schema import Lidar as LidarConfig
from sim.world import LIDAR_GEOM_GROUPS, World

#: Diffuse near-infrared (850–905 nm) remission per material: white drywall paint and the
#: banner's white PVC ~0.8, cardboard and wood ~0.5, grey concrete ~0.35 (the data sheet's
#: reference targets are 10 % black and 90 % white); bare metal and glass reflect mostly
#: specularly (little diffuse echo, `glint_deg`).
REMISSION: dict[str, float] = {"concrete": 0.35, "metal": 0.05, "wood": 0.5, "cardboard": 0.55,
                               "plastic": 0.8, "glass": 0.04, "drywall": 0.85}
SHINY = frozenset({"metal", "glass"})
#: A rolling scan is cast in this many azimuth sectors, each from its own pose.
ROLLING_SECTORS = 12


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


def ray_sectors(cfg: LidarConfig) -> np.ndarray:
    """Rolling-scan sector (R,) int of each ray (azimuth order of the sweep); all 0 when the
    scan is a snapshot."""
    if not cfg.rolling:
        return np.zeros(cfg.beams * cfg.channels, dtype=np.int64)
    a = np.arange(cfg.beams) * ROLLING_SECTORS // cfg.beams
    return np.tile(a, cfg.channels).astype(np.int64)


def sector_time_fractions(cfg: LidarConfig) -> np.ndarray:
    """Times (K,) of the rolling sectors' measurement after the scan's start, in periods."""
    if not cfg.rolling:
        return np.zeros(1)
    sweep = min(cfg.fov_h_deg, 360.0) / 360.0
    return (np.arange(ROLLING_SECTORS) + 0.5) / ROLLING_SECTORS * sweep


class SurfaceModel:
    """Per-geom optical properties of the model the rays are cast in (picklable arrays):
    remission, shininess, the run's range bias, and what it takes to find a hit's normal."""

    def __init__(self, m: mujoco.MjModel, d: mujoco.MjData, material_of: dict[str, str],
                 bias_m: dict[str, float]):
        n = m.ngeom
        self.remission = np.full(n, 0.5)
        self.shiny = np.zeros(n, bool)
        self.bias_m = np.zeros(n)
        self.is_box = m.geom_type == mujoco.mjtGeom.mjGEOM_BOX
        self.center = d.geom_xpos.copy()
        self.R = d.geom_xmat.reshape(-1, 3, 3).copy()
        self.half = m.geom_size.copy()
        for g in range(n):
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
            mat = material_of.get(name)
            if mat is None:
                continue
            self.remission[g] = REMISSION[mat]
            self.shiny[g] = mat in SHINY
            self.bias_m[g] = bias_m.get(mat, 0.0)


def surface_model(world: World, cfg: LidarConfig, use_proxies: bool,
                  rng: np.random.Generator) -> SurfaceModel:
    """The surfaces of the model the lidar casts in, with this run's range biases (drawn from
    `rng`, one per material, in `MATERIALS` order)."""
    sc = world.scenario
    bias = rng.normal(0.0, 1.0, len(MATERIALS)) * cfg.systematic_m
    bias_m = dict(zip(MATERIALS, bias.tolist()))
    if use_proxies and world.lidar_model is not None:
        m, d = world.lidar_model, world.lidar_data
        material_of = {f"lidar_{s.name}": s.material for s in lidar_proxies(sc)}
    else:
        from scenarios.layout import solids

        m, d = world.model, world.data
        material_of = {s.name: s.material for s in solids(sc)}
    material_of["floor"] = sc.space.room.floor_material
    assert d is not None
    return SurfaceModel(m, d, material_of, bias_m)


class Lidar:
    """One verb: `scan()` casts every ray from the current lidar pose of `world.data`."""

    def __init__(self, world: World, cfg: LidarConfig, rng: np.random.Generator,
                 use_proxies: bool = True) -> None:
        self.world = world
        self.use_proxies = use_proxies
        self.cfg = cfg
        self.rng = rng
        self.dirs_lidar = ray_directions(cfg)  # (R, 3)
        self.sector = ray_sectors(cfg)  # (R,)
        n = len(self.dirs_lidar)
        self.n_rays = n
        self.surfaces = surface_model(world, cfg, use_proxies, rng)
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

    def _model(self) -> tuple[mujoco.MjModel, mujoco.MjData, int]:
        if self.culled is not None:
            return self.culled[0], self.culled[1], -1
        if self.use_proxies and self.world.lidar_model is not None:
            assert self.world.lidar_data is not None
            return self.world.lidar_model, self.world.lidar_data, -1
        return self.world.model, self.world.data, self.world.base_body_id

    def cast(self, T_world_lidar: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Noise-free ranges (R,) [m] (-1: no hit within max range) and hit geom ids (R,),
        every ray from one pose (default: the current base pose ∘ T_base_lidar)."""
        m, d, exclude = self._model()
        if T_world_lidar is None:
            T_world_lidar = self.world.T_world_base() @ self.world.T_base_lidar
        _multi_ray(m, d, exclude, self.dirs_lidar, T_world_lidar, self.cfg.max_range_m,
                   self._geomid, self._dist)
        self.rays_cast += self.n_rays
        return self._dist.copy(), self._geomid.copy()

    def cast_rolling(self, T_sectors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`cast` with each rolling sector's rays from its own pose (K, 4, 4)."""
        m, d, exclude = self._model()
        r, g = _cast_sectors(m, d, exclude, self.dirs_lidar, self.sector, T_sectors,
                             self.cfg.max_range_m)
        self.rays_cast += self.n_rays
        return r, g

    def caster(self) -> ScanCaster | None:
        """A picklable stand-in that casts this lidar's scans in another process (None when
        the rays need the full, moving world: `use_proxies=False` or no proxy model)."""
        if not self.use_proxies or self.world.lidar_model is None:
            return None
        return ScanCaster(self.world.lidar_model, self.cfg, self.surfaces)

    def scan(self, T_world_lidar: np.ndarray | None = None) -> np.ndarray:
        """Points (n, 3) float32 [m] in the lidar frame for the returns of one scan (a
        snapshot from one pose)."""
        if T_world_lidar is None:
            T_world_lidar = self.world.T_world_base() @ self.world.T_base_lidar
        r, g = self.cast(T_world_lidar)
        noise, u = self.draw_noise()
        return self.points(r, g, noise, u, T_world_lidar[None])

    def draw_noise(self) -> tuple[np.ndarray, np.ndarray]:
        """One scan's share of the generator: range noise (R,) [m] and dropout uniforms (R,).

        Draws exactly what `scan` draws, so noise drawn now and rays cast later (`points`)
        give the scan `scan` would have given at the same point in the stream.
        """
        n = self.n_rays
        noise = self.rng.normal(0.0, self.cfg.range_noise_m, size=n) if self.cfg.range_noise_m \
            else np.zeros(n)
        u = self.rng.random(n) if self.cfg.dropout else np.ones(n)
        return noise, u

    def points(self, r: np.ndarray, gid: np.ndarray, noise: np.ndarray, u: np.ndarray,
               T_sectors: np.ndarray) -> np.ndarray:
        """Points (n, 3) float32 [m], lidar frame, from the cast (ranges, geom ids (R,)), the
        `draw_noise` output and the pose(s) the rays left from ((K, 4, 4), K = 1 or the
        rolling sectors)."""
        return _points(self.cfg, self.dirs_lidar, self.sector, self.surfaces, r, gid, noise, u,
                       T_sectors)


def _cast_sectors(m: mujoco.MjModel, d: mujoco.MjData, exclude: int, dirs: np.ndarray,
                  sector: np.ndarray, T_sectors: np.ndarray, max_range_m: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    n = len(dirs)
    r, g = np.empty(n), np.empty(n, np.int32)
    if len(T_sectors) == 1:
        _multi_ray(m, d, exclude, dirs, T_sectors[0], max_range_m, g, r)
        return r, g
    for k, T in enumerate(T_sectors):
        idx = np.flatnonzero(sector == k)
        if idx.size == 0:
            continue
        gk, rk = np.empty(idx.size, np.int32), np.empty(idx.size)
        _multi_ray(m, d, exclude, np.ascontiguousarray(dirs[idx]), T, max_range_m, gk, rk)
        r[idx], g[idx] = rk, gk
    return r, g


class ScanCaster:
    """Casts scans of a `Lidar` in its static proxy model; picklable (for a helper process).

    `points(T_sectors (S, K, 4, 4), noise_m (S, R), u (S, R))` gives the S scans the lidar's
    `cast_rolling` + `points` give for the same poses and pre-drawn noise.
    """

    def __init__(self, lidar_model: mujoco.MjModel, cfg: LidarConfig, surfaces: SurfaceModel):
        self.model = lidar_model
        self.cfg = cfg
        self.surfaces = surfaces

    def points(self, T_sectors: np.ndarray, noise_m: np.ndarray,
               u: np.ndarray) -> list[np.ndarray]:
        d = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, d)  # static proxies: placed once
        dirs = ray_directions(self.cfg)
        sector = ray_sectors(self.cfg)
        out = []
        for T, noise, uu in zip(T_sectors, noise_m, u):
            r, g = _cast_sectors(self.model, d, -1, dirs, sector, T, self.cfg.max_range_m)
            out.append(_points(self.cfg, dirs, sector, self.surfaces, r, g, noise, uu, T))
        return out


def _points(cfg: LidarConfig, dirs: np.ndarray, sector: np.ndarray, surf: SurfaceModel,
            r: np.ndarray, gid: np.ndarray, noise: np.ndarray, u: np.ndarray,
            T_sectors: np.ndarray) -> np.ndarray:
    keep = (gid >= 0) & (r >= cfg.min_range_m) & (r <= cfg.max_range_m) & (u >= cfg.dropout)
    rn = r.copy()
    if keep.any():
        g = gid[keep]
        k = sector[keep] if len(T_sectors) > 1 else np.zeros(int(keep.sum()), np.int64)
        Rw = T_sectors[k, :3, :3]  # (n, 3, 3)
        dw = np.einsum("nij,nj->ni", Rw, dirs[keep])
        origin = T_sectors[k, :3, 3]
        ok = np.ones(g.size, bool)
        rk = r[keep]
        bias = surf.bias_m[g]
        if cfg.range_10pct_m > 0 or cfg.spot_mrad > 0:
            cos_i = np.clip(_cos_incidence(surf, g, origin, dw, rk), 0.087, 1.0)  # i ≤ 85°
            if cfg.range_10pct_m > 0:
                echo = surf.remission[g] * cos_i / np.maximum(rk, 1e-6) ** 2
                glint = surf.shiny[g] & (cos_i >= np.cos(np.deg2rad(cfg.glint_deg)))
                ok = (echo >= 0.10 / cfg.range_10pct_m ** 2) | glint
            if cfg.spot_mrad > 0:
                tan_i = np.sqrt(1.0 - cos_i**2) / cos_i
                bias = bias - rk * tan_i * (0.5e-3 * cfg.spot_mrad)
        rn[keep] = rk + bias
        keep[np.flatnonzero(keep)[~ok]] = False
    rn = rn + noise
    keep &= rn > 0
    return (dirs[keep] * rn[keep, None]).astype(np.float32)


def _cos_incidence(surf: SurfaceModel, g: np.ndarray, origin: np.ndarray, dirs_w: np.ndarray,
                   r: np.ndarray) -> np.ndarray:
    """`SurfaceModel.cos_incidence` with a per-ray origin (n, 3)."""
    p = origin + dirs_w * r[:, None]
    R = surf.R[g]
    local = np.einsum("nji,nj->ni", R, p - surf.center[g])
    frac = np.abs(local) / np.maximum(surf.half[g], 1e-9)
    axis = np.where(surf.is_box[g], np.argmax(frac, axis=1), 2)
    normal = R[np.arange(g.size), :, axis]
    return np.abs(np.einsum("ni,ni->n", normal, dirs_w))
