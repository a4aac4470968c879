"""Monte Carlo localisation on a 2D map, vectorised over particles and beams.

The filter follows the recursive Bayes update of the pose posterior used for the robot in
"Trajectory Planning of a Moving Robot Empowers 3D Localization of RFID Tags with a Single
Antenna" (Section IV-A, eq. 18): predict with the motion model, weigh by the observation
model on the map, resample. Here: the standard odometry motion model (α1–α4), a
likelihood-field sensor model (Euclidean distance transform of the obstacles), low-variance
resampling, KLD-adaptive particle count, and augmented MCL (random particles injected when
the short-term average likelihood falls below the long-term one) for global localisation and
kidnapped-robot recovery.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy import ndimage

__all__ = ["LikelihoodField", "MclConfig", "MclError", "ParticleFilter"]


class MclError(ValueError):
    """Bad input to the particle filter."""


class MclConfig(BaseModel):
    """Particle-filter settings (m, rad)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    n_min: int = Field(300, ge=10)
    n_max: int = Field(6000, ge=10)
    alpha1: float = Field(0.02, ge=0, description="rotation noise from rotation [rad²/rad²]")
    alpha2: float = Field(0.02, ge=0, description="rotation noise from translation [rad²/m²]")
    alpha3: float = Field(0.02, ge=0, description="translation noise from translation [m²/m²]")
    alpha4: float = Field(0.02, ge=0, description="translation noise from rotation [m²/rad²]")
    floor_xy_m: float = Field(0.002, ge=0, description="per-step position noise while moving")
    floor_yaw_rad: float = Field(0.002, ge=0)
    sigma_hit_m: float = Field(0.05, gt=0)
    z_hit: float = Field(0.9, gt=0, le=1)
    z_rand: float = Field(0.1, ge=0, lt=1)
    n_beams: int = Field(60, ge=1, description="beams used per scan (evenly subsampled)")
    beam_exponent: float = Field(
        0.3, gt=0, le=1, description="tempering of each beam's log-likelihood (beams correlate)"
    )
    field_resolution_m: float = Field(0.02, gt=0)
    field_max_dist_m: float = Field(1.0, gt=0)
    neff_ratio: float = Field(0.5, gt=0, le=1, description="resample when N_eff < ratio·N")
    kld_epsilon: float = Field(0.05, gt=0)
    kld_z: float = Field(2.326, gt=0, description="upper 1-δ normal quantile (δ = 0.01)")
    kld_bin_m: float = Field(0.2, gt=0)
    kld_bin_rad: float = Field(0.17, gt=0)
    alpha_slow: float = Field(0.01, gt=0, lt=1)
    alpha_fast: float = Field(0.1, gt=0, lt=1)
    max_inject_fraction: float = Field(0.5, ge=0, le=1)
    inject_deadband: float = Field(
        0.15, ge=0, lt=1, description="inject only when w_fast/w_slow < 1 - this"
    )
    lost_ratio: float = Field(
        0.8,
        ge=0,
        le=1,
        description="lost when the short-term likelihood < ratio x the best long-term level",
    )
    polish_injected: bool = Field(
        True, description="snap injected random poses to the map (a few Gauss-Newton steps)"
    )
    recovery_jitter_m: float = Field(0.03, ge=0, description="roughening while recovering")
    recovery_jitter_rad: float = Field(0.03, ge=0)
    init_sigma_xy_m: float = Field(0.02, ge=0)
    init_sigma_yaw_rad: float = Field(0.02, ge=0)


class LikelihoodField:
    """Distance [m] from any point to the nearest obstacle, bilinear on a fine raster."""

    def __init__(
        self,
        obstacles_xy: np.ndarray,
        resolution_m: float,
        max_dist_m: float,
        margin_m: float = 1.0,
    ):
        pts = np.asarray(obstacles_xy, dtype=np.float64).reshape(-1, 2)
        if len(pts) == 0:
            raise MclError("LikelihoodField: the map has no obstacle cells")
        self.res = float(resolution_m)
        self.max_dist = float(max_dist_m)
        self.lo = pts.min(axis=0) - margin_m
        W, H = (np.ceil((pts.max(axis=0) + margin_m - self.lo) / self.res).astype(int) + 1).tolist()
        occ = np.zeros((H, W), bool)
        ij = np.floor((pts - self.lo) / self.res).astype(int)
        occ[ij[:, 1], ij[:, 0]] = True
        d = ndimage.distance_transform_edt(~occ) * self.res
        self.dist = np.minimum(d, self.max_dist).astype(np.float32)  # [H, W]

    def distance(self, xy: np.ndarray) -> np.ndarray:
        """Distances (...,) [m] at points (..., 2); max_dist outside the raster."""
        H, W = self.dist.shape
        g = (xy - self.lo) / self.res - 0.5  # cell-centre coordinates
        gx, gy = g[..., 0], g[..., 1]
        x0, y0 = np.floor(gx), np.floor(gy)
        fx, fy = gx - x0, gy - y0
        inside = (x0 >= 0) & (y0 >= 0) & (x0 < W - 1) & (y0 < H - 1)
        flat = np.where(inside, y0 * W + x0, 0).astype(np.intp)
        D = self.dist.ravel()
        d00, d01 = D[flat], D[flat + 1]
        d10, d11 = D[flat + W], D[flat + W + 1]
        v = (d00 + (d01 - d00) * fx) * (1 - fy) + (d10 + (d11 - d10) * fx) * fy
        return np.where(inside, v, self.max_dist)


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


@dataclass
class Step:
    """Diagnostics of one filter update."""

    n_particles: int
    w_avg: float
    injected: int
    resampled: bool


class ParticleFilter:
    """Particles (M, 3) = (x, y, yaw) with log-weights; `predict`, `update`, `estimate`.

    free_xy: (F, 2) centres of free map cells, where random particles are drawn.
    init_pose: (3,) known start pose, or None for global localisation (uniform in free space).
    """

    def __init__(
        self,
        field: LikelihoodField,
        free_xy: np.ndarray,
        config: MclConfig,
        rng: np.random.Generator,
        init_pose: np.ndarray | None = None,
        free_cell_m: float = 0.05,
    ):
        self.cfg = config
        self.field = field
        self.free_xy = np.asarray(free_xy, dtype=np.float64).reshape(-1, 2)
        if len(self.free_xy) == 0:
            raise MclError("ParticleFilter: the map has no free cells to draw particles from")
        self.free_cell_m = float(free_cell_m)
        self.rng = rng
        self.w_slow = 0.0
        self.w_fast = 0.0
        self.w_best = 0.0  # best long-term likelihood level seen (the map's "good match")
        if init_pose is None:
            self.particles = self._random(config.n_max)
        else:
            p = np.asarray(init_pose, dtype=np.float64).reshape(3)
            n = config.n_min
            self.particles = p + self.rng.standard_normal((n, 3)) * [
                config.init_sigma_xy_m,
                config.init_sigma_xy_m,
                config.init_sigma_yaw_rad,
            ]
        self.logw = np.zeros(len(self.particles))

    def _random(self, n: int) -> np.ndarray:
        k = self.rng.integers(0, len(self.free_xy), n)
        jitter = (self.rng.random((n, 2)) - 0.5) * self.free_cell_m
        yaw = self.rng.uniform(-np.pi, np.pi, n)
        return np.column_stack([self.free_xy[k] + jitter, yaw])

    # ------------------------------------------------------------ motion model
    def predict(self, odom_prev: np.ndarray, odom_cur: np.ndarray) -> None:
        """Move particles by the odometry increment between planar poses (3,) (x, y, yaw)."""
        c = self.cfg
        self._last_estimate = None
        dx, dy = odom_cur[0] - odom_prev[0], odom_cur[1] - odom_prev[1]
        trans = float(np.hypot(dx, dy))
        dth = float(_wrap(np.asarray(odom_cur[2] - odom_prev[2])))
        if trans < 1e-6 and abs(dth) < 1e-7:
            return  # standing still: no motion, no diffusion
        if trans < 1e-6:
            rot1 = 0.0
        else:
            rot1 = float(_wrap(np.asarray(np.arctan2(dy, dx) - odom_prev[2])))
            if abs(rot1) > np.pi / 2:  # driving backwards
                rot1 = float(_wrap(np.asarray(rot1 - np.pi)))
                trans = -trans
        rot2 = float(_wrap(np.asarray(dth - rot1)))
        M = len(self.particles)
        n = self.rng.standard_normal((M, 3))
        s_rot1 = np.sqrt(c.alpha1 * rot1**2 + c.alpha2 * trans**2 + c.floor_yaw_rad**2)
        s_trans = np.sqrt(c.alpha3 * trans**2 + c.alpha4 * (rot1**2 + rot2**2) + c.floor_xy_m**2)
        s_rot2 = np.sqrt(c.alpha1 * rot2**2 + c.alpha2 * trans**2 + c.floor_yaw_rad**2)
        r1 = rot1 + s_rot1 * n[:, 0]
        tr = trans + s_trans * n[:, 1]
        r2 = rot2 + s_rot2 * n[:, 2]
        th = self.particles[:, 2]
        self.particles[:, 0] += tr * np.cos(th + r1)
        self.particles[:, 1] += tr * np.sin(th + r1)
        self.particles[:, 2] = _wrap(th + r1 + r2)

    # ------------------------------------------------------------ sensor model
    def log_likelihood(
        self, beams_xy: np.ndarray, particles: np.ndarray | None = None
    ) -> np.ndarray:
        """Σ over beams of log p(beam | particle), (M,); beams_xy (B, 2) end points, base frame."""
        P = self.particles if particles is None else particles
        c, s = np.cos(P[:, 2]), np.sin(P[:, 2])
        bx, by = beams_xy[:, 0], beams_xy[:, 1]
        wx = P[:, 0, None] + c[:, None] * bx - s[:, None] * by  # [M, B]
        wy = P[:, 1, None] + s[:, None] * bx + c[:, None] * by
        d = self.field.distance(np.stack([wx, wy], axis=-1))
        cfg = self.cfg
        p = cfg.z_hit * np.exp(-0.5 * (d / cfg.sigma_hit_m) ** 2) + cfg.z_rand
        return np.log(p).sum(axis=1)

    def _select_beams(self, beams_xy: np.ndarray) -> np.ndarray:
        B = len(beams_xy)
        if B <= self.cfg.n_beams:
            return beams_xy
        idx = np.linspace(0, B - 1, self.cfg.n_beams).round().astype(np.intp)
        return beams_xy[idx]

    def update(self, beams_xy: np.ndarray) -> Step:
        """Weigh by one 2D scan (end points (B, 2), base frame), then resample if needed."""
        cfg = self.cfg
        b = self._select_beams(np.asarray(beams_xy, dtype=np.float64).reshape(-1, 2))
        if len(b) == 0:
            return Step(len(self.particles), float("nan"), 0, False)
        self._beams = b
        ll = self.log_likelihood(b)
        self.logw = self.logw + cfg.beam_exponent * ll
        self.logw -= self.logw.max()
        w = np.exp(self.logw)
        w /= w.sum()
        # how well the posterior explains the scan: its mean per-beam likelihood, in
        # (z_rand, z_hit + z_rand]; random particles with no weight do not drag it down
        w_avg = float(w @ np.exp(ll / len(b)))
        if self.w_slow == 0.0:
            self.w_slow = self.w_fast = w_avg
        else:
            self.w_slow += cfg.alpha_slow * (w_avg - self.w_slow)
            self.w_fast += cfg.alpha_fast * (w_avg - self.w_fast)
        neff = 1.0 / np.sum(w**2)
        # augmented MCL (short-term vs long-term average), plus a test against the best level
        # seen: a posterior that explains the scan poorly keeps searching even once the two
        # averages agree (a wrong lock after a kidnap)
        p_aug = 1.0 - self.w_fast / self.w_slow - cfg.inject_deadband
        self.w_best = max(self.w_best, self.w_slow)
        p_lost = 1.0 - self.w_fast / (cfg.lost_ratio * self.w_best) if cfg.lost_ratio > 0 else 0.0
        p_inject = min(cfg.max_inject_fraction, max(0.0, p_aug, p_lost))
        self._last_estimate = self._weighted_estimate(w)
        injected = 0
        resampled = False
        if neff < cfg.neff_ratio * len(w) or p_inject > 0.01:
            self._resample(w, p_inject)
            resampled = True
            injected = self._last_injected
        return Step(len(self.particles), w_avg, injected, resampled)

    # ------------------------------------------------------------ resampling
    def _kld_count(self, cand: np.ndarray) -> int:
        """Smallest n with n ≥ n_χ(k_n), k_n the distinct bins among the first n candidates."""
        cfg = self.cfg
        bx = np.floor(cand[:, 0] / cfg.kld_bin_m).astype(np.int64)
        by = np.floor(cand[:, 1] / cfg.kld_bin_m).astype(np.int64)
        bt = np.floor(cand[:, 2] / cfg.kld_bin_rad).astype(np.int64)
        key = ((bx + (1 << 20)) << 22) ^ ((by + (1 << 20)) << 6) ^ (bt + 32)  # one int per bin
        _, first = np.unique(key, return_index=True)
        first.sort()
        n = np.arange(1, len(cand) + 1)
        k = np.searchsorted(first, n, side="left")  # distinct bins among the first n
        km1 = np.maximum(k - 1, 1).astype(np.float64)
        a = 2.0 / (9.0 * km1)
        need = km1 / (2 * cfg.kld_epsilon) * (1 - a + np.sqrt(a) * cfg.kld_z) ** 3
        need = np.maximum(np.where(k > 1, need, 1.0), cfg.n_min)  # sample at least n_min
        ok = np.nonzero(n >= need)[0]
        m = int(n[ok[0]]) if len(ok) else len(cand)
        return int(np.clip(m, cfg.n_min, cfg.n_max))

    def _resample(self, w: np.ndarray, p_inject: float) -> None:
        cfg = self.cfg
        n_cand = cfg.n_max
        # low-variance (systematic) resampling: one uniform offset, n_cand evenly spaced pointers
        u = (self.rng.random() + np.arange(n_cand)) / n_cand
        idx = np.searchsorted(np.cumsum(w), u, side="right")
        idx = np.minimum(idx, len(w) - 1)
        cand = self.particles[idx[self.rng.permutation(n_cand)]]
        m = self._kld_count(cand)
        # augmented MCL: each of the n_max slots is a random pose with probability p_inject,
        # added to the m resampled ones (the total capped at n_max)
        n_rand = int(self.rng.binomial(cfg.n_max, p_inject)) if p_inject > 0 else 0
        m = min(m, cfg.n_max - n_rand) if n_rand else m
        new = cand[:m].copy()
        if p_inject > 0:
            # roughen the survivors, in proportion to how lost the filter is, so that a lucky
            # random pose refines quickly while a false alarm barely disturbs tracking
            k = 1.0 if p_inject >= 0.1 * cfg.max_inject_fraction else 0.0
            new[:, :2] += k * cfg.recovery_jitter_m * self.rng.standard_normal((m, 2))
            new[:, 2] = _wrap(new[:, 2] + k * cfg.recovery_jitter_rad * self.rng.standard_normal(m))
        if n_rand:
            rnd = self._random(n_rand)
            if cfg.polish_injected and self._beams is not None:
                rnd, _ = refine_poses(self.field, self._beams, rnd, iterations=4, inlier_m=0.3)
            new = np.concatenate([new, rnd])
        self._last_injected = n_rand
        self.particles = new
        self.logw = np.zeros(len(new))

    _last_injected: int = 0
    _beams: np.ndarray | None = None

    # ------------------------------------------------------------ estimate
    _last_estimate: tuple[np.ndarray, float] | None = None

    def _weighted_estimate(self, w: np.ndarray) -> tuple[np.ndarray, float]:
        P = self.particles
        best = P[np.argmax(w)]
        near = np.hypot(P[:, 0] - best[0], P[:, 1] - best[1]) < 0.5
        near &= np.abs(_wrap(P[:, 2] - best[2])) < 0.5
        wn = w * near
        wn = wn / wn.sum()
        x = float(wn @ P[:, 0])
        y = float(wn @ P[:, 1])
        yaw = float(np.arctan2(wn @ np.sin(P[:, 2]), wn @ np.cos(P[:, 2])))
        spread = float(np.sqrt(np.sum(w * ((P[:, 0] - x) ** 2 + (P[:, 1] - y) ** 2))))
        return np.array([x, y, yaw]), spread

    def estimate(self) -> tuple[np.ndarray, float]:
        """Pose (3,) = weighted mean of the particles near the most likely one (taken at the
        last update, before resampling), and the weighted position spread of all particles [m]."""
        if self._last_estimate is not None:
            return self._last_estimate
        w = np.exp(self.logw - self.logw.max())
        return self._weighted_estimate(w / w.sum())


def refine_poses(
    field: LikelihoodField,
    beams_xy: np.ndarray,
    poses: np.ndarray,
    iterations: int = 5,
    inlier_m: float = 0.15,
) -> tuple[np.ndarray, np.ndarray]:
    """Polish planar poses (K, 3) by Gauss-Newton on the beams' distances to the map.

    Minimises, for each pose, Σ d(R(θ) b_j + t)² over the beams (B, 2) whose end point lies
    within inlier_m of an obstacle; the distance gradient comes from central differences.
    Vectorised over poses and beams. Returns the poses (K, 3) and inlier counts (K,).
    """
    b = np.asarray(beams_xy, dtype=np.float64).reshape(-1, 2)
    x = np.array(poses, dtype=np.float64).reshape(-1, 3)
    K, B = len(x), len(b)
    h = 0.5 * field.res
    n_in = np.zeros(K, dtype=np.int64)
    offs = np.array([[0.0, 0.0], [h, 0.0], [-h, 0.0], [0.0, h], [0.0, -h]])
    for _ in range(iterations):
        c, s = np.cos(x[:, 2:3]), np.sin(x[:, 2:3])  # [K, 1]
        px = x[:, 0:1] + c * b[:, 0] - s * b[:, 1]  # [K, B]
        py = x[:, 1:2] + s * b[:, 0] + c * b[:, 1]
        p = np.stack([px, py], axis=-1)  # [K, B, 2]
        d_all = field.distance(p[None] + offs[:, None, None, :])  # [5, K, B]
        d = d_all[0]
        gx = (d_all[1] - d_all[2]) / (2 * h)
        gy = (d_all[3] - d_all[4]) / (2 * h)
        ok = d < inlier_m
        n_in = ok.sum(axis=1)
        dpx = -s * b[:, 0] - c * b[:, 1]  # ∂p/∂θ, [K, B]
        dpy = c * b[:, 0] - s * b[:, 1]
        J = np.stack([gx, gy, gx * dpx + gy * dpy], axis=-1) * ok[..., None]  # [K, B, 3]
        A = np.einsum("kbi,kbj->kij", J, J)
        # damping keeps unobservable directions (a corridor's axis) from taking wild steps
        lam = 1e-3 * np.trace(A, axis1=1, axis2=2)[:, None, None] / 3 + 1e-6
        A = A + lam * np.eye(3)
        g = np.einsum("kbi,kb->ki", J, d * ok)
        step = -np.linalg.solve(A, g[..., None])[..., 0]  # [K, 3]
        step[n_in < 10] = 0.0
        x += step
        x[:, 2] = _wrap(x[:, 2])
        if np.all(np.abs(step[:, :2]).sum(axis=1) < 1e-5) and np.all(np.abs(step[:, 2]) < 1e-6):
            break
    del K, B
    return x, n_in


def refine_pose(
    field: LikelihoodField,
    beams_xy: np.ndarray,
    pose: np.ndarray,
    iterations: int = 5,
    inlier_m: float = 0.15,
) -> tuple[np.ndarray, int]:
    """One pose (3,) polished by `refine_poses`; returns it and its inlier-beam count."""
    x, n = refine_poses(field, beams_xy, np.asarray(pose).reshape(1, 3), iterations, inlier_m)
    return x[0], int(n[0])
