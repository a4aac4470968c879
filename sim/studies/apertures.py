"""Synthetic apertures and reads for the studies (no MuJoCo, no ray casting).

Two generators, both vectorised over reads and tags:

* :func:`trajectory_reads` — Section III-C of "Trajectory Planning of a Moving Robot
  Empowers 3D Localization of RFID Tags with a Single Antenna": one antenna, N reads per
  tag spread evenly (in arc length) along a zig-zag route of length L along x and width W
  along y; phase = line of sight + i.i.d. two-ray multipath deviation + Gaussian noise.
* :func:`campaign_reads` — a lab-campaign stand-in for Section IV: four tilted antennas on
  the robot's left at the paper's heights, rollup banners of tags, a beam and range limit,
  and a reader whose read rate is shared by the tags in the beam (so tag density and robot
  speed matter, as with a Gen2 reader). Antennas are multiplexed round-robin.

Phases are round-trip ``4π d / λ + c`` with one constant offset per (tag, antenna), wrapped
to [0, 2π), as a reader reports them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from relock import multipath
from relock.io import ReadTable
from relock.primitives import C0_M_S


class ApertureError(ValueError):
    """Bad input to a synthetic aperture generator."""


def zigzag_vertices(n_turns: int, length_m: float, width_m: float) -> np.ndarray:
    """Polyline vertices (n_turns + 2, 2) [m]: x from 0 to L, y alternating 0, W, 0, ...

    n_turns = 0 is a straight line, 1 the single-turn ("V") and 2 the double-turn route.
    """
    if n_turns < 0 or length_m <= 0 or width_m < 0:
        raise ApertureError(
            f"route needs n_turns >= 0, length_m > 0, width_m >= 0; got {n_turns}, "
            f"{length_m}, {width_m}"
        )
    k = n_turns + 2
    x = np.linspace(0.0, length_m, k)
    y = np.where(np.arange(k) % 2 == 1, width_m, 0.0)
    if n_turns == 0:
        y[:] = 0.0
    return np.stack([x, y], axis=1)


def along_polyline(vertices: np.ndarray, s_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points (K, 2) and headings (K,) [rad] at arc lengths s_m (K,) along the polyline."""
    seg = np.diff(vertices, axis=0)  # [S, 2]
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    s = np.clip(s_m, 0.0, cum[-1])
    idx = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    frac = (s - cum[idx]) / np.where(seg_len[idx] > 0, seg_len[idx], 1.0)
    pts = vertices[idx] + frac[:, None] * seg[idx]
    heading = np.arctan2(seg[idx, 1], seg[idx, 0])
    return pts, heading


def polyline_length(vertices: np.ndarray) -> float:
    seg = np.diff(vertices, axis=0)
    return float(np.hypot(seg[:, 0], seg[:, 1]).sum())


def antenna_frames(
    heading_rad: np.ndarray, height_m: float, tilt_deg: float
) -> tuple[np.ndarray, np.ndarray]:
    """Phase-centre z offset and unit boresights (K, 3) of a left-facing antenna.

    The antenna looks to the robot's left (+y in the base frame), tilted up by tilt_deg.
    """
    e = np.deg2rad(tilt_deg)
    left = np.stack([-np.sin(heading_rad), np.cos(heading_rad)], axis=1)
    b = np.concatenate([np.cos(e) * left, np.full((len(heading_rad), 1), np.sin(e))], axis=1)
    return np.full(len(heading_rad), height_m), b


def wrapped_phase(
    ant_pos_m: np.ndarray,
    tag_pos_m: np.ndarray,
    offset_rad: np.ndarray,
    freq_hz: float,
    rho: float,
    noise_rad: float,
    rng_mult: np.random.Generator,
    rng_noise: np.random.Generator,
) -> np.ndarray:
    """Reported phase (R,) in [0, 2π): LOS + two-ray deviation (ratio rho) + N(0, noise²)."""
    d = np.linalg.norm(ant_pos_m - tag_pos_m, axis=1)
    lam = C0_M_S / freq_hz
    phi = 4.0 * np.pi * d / lam + offset_rad
    if rho > 0:
        phi = phi + multipath.sample(rho, len(d), rng_mult)
    if noise_rad > 0:
        phi = phi + rng_noise.normal(0.0, noise_rad, len(d))
    phi = np.mod(phi, 2.0 * np.pi)
    return np.where(phi >= 2.0 * np.pi, 0.0, phi)


def make_table(
    tag: np.ndarray,
    antenna: np.ndarray,
    t_s: np.ndarray,
    phase_rad: np.ndarray,
    freq_hz: np.ndarray,
    antenna_pos_m: np.ndarray,
    boresight: np.ndarray,
) -> ReadTable:
    """A relock.io.ReadTable from arrays (sorted by time, stable)."""
    o = np.argsort(t_s, kind="stable")
    return ReadTable(
        tag=np.asarray(tag)[o].astype(str),
        antenna=np.asarray(antenna)[o].astype(str),
        t_s=np.asarray(t_s, dtype=np.float64)[o],
        phase_rad=np.asarray(phase_rad, dtype=np.float64)[o],
        freq_hz=np.asarray(freq_hz, dtype=np.float64)[o],
        antenna_pos_m=np.asarray(antenna_pos_m, dtype=np.float64)[o],
        boresight=np.asarray(boresight, dtype=np.float64)[o],
    )


# ----------------------------------------------------------------------------- trajectory


class TrajectoryAperture(BaseModel):
    """One synthetic single-antenna experiment of Section III-C (SI units)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    n_turns: int = Field(1, ge=0, le=6)
    width_m: float = Field(0.5, ge=0.0, le=5.0)
    length_m: float = Field(2.0, gt=0.0)
    rho: float = Field(0.5, ge=0.0, lt=1.0)
    noise_rad: float = Field(0.1, ge=0.0)
    n_reads: int = Field(200, ge=8)
    n_tags: int = Field(15, ge=1)
    freq_hz: float = Field(866.3e6, gt=0.0)
    antenna_height_m: float = 1.0
    tilt_deg: float = Field(45.0, ge=-90.0, le=90.0)
    # Tags uniformly in this box [m] (x along the route, y to the antenna's side, z up).
    tag_min_m: tuple[float, float, float] = (0.0, 1.5, 1.2)
    tag_max_m: tuple[float, float, float] = (2.0, 2.5, 2.0)


@dataclass(frozen=True)
class SyntheticRun:
    """Reads plus the truth they came from."""

    table: ReadTable
    tag_ids: np.ndarray  # (T,) str
    tag_pos_m: np.ndarray  # (T, 3)


def trajectory_reads(cfg: TrajectoryAperture, seed: int) -> SyntheticRun:
    """Tags, route and reads of one Section III-C iteration (seeded, vectorised)."""
    ss = np.random.SeedSequence(seed).spawn(4)
    rng_layout, rng_offset, rng_mult, rng_noise = (np.random.default_rng(s) for s in ss)
    lo, hi = np.array(cfg.tag_min_m), np.array(cfg.tag_max_m)
    tags = lo + (hi - lo) * rng_layout.random((cfg.n_tags, 3))  # [T, 3]
    offsets = rng_offset.uniform(0.0, 2 * np.pi, cfg.n_tags)
    verts = zigzag_vertices(cfg.n_turns, cfg.length_m, cfg.width_m)
    s = np.linspace(0.0, polyline_length(verts), cfg.n_reads)
    pts, heading = along_polyline(verts, s)  # [N, 2], [N]
    z, b = antenna_frames(heading, cfg.antenna_height_m, cfg.tilt_deg)
    ant = np.concatenate([pts, z[:, None]], axis=1)  # [N, 3]
    T, N = cfg.n_tags, cfg.n_reads
    ant_r = np.tile(ant, (T, 1))  # [T*N, 3], tag-major
    b_r = np.tile(b, (T, 1))
    tag_idx = np.repeat(np.arange(T), N)
    phase = wrapped_phase(ant_r, tags[tag_idx], offsets[tag_idx], cfg.freq_hz, cfg.rho,
                          cfg.noise_rad, rng_mult, rng_noise)
    ids = np.array([f"T{i:03d}" for i in range(T)])
    # Time: read i of every tag at i seconds' worth of travel (spacing irrelevant here);
    # a small per-tag stagger keeps the time column strictly ordered per tag.
    t = np.tile(np.arange(N, dtype=np.float64), T) + tag_idx / (T + 1.0)
    table = make_table(ids[tag_idx], np.full(T * N, "1"), t, phase,
                       np.full(T * N, cfg.freq_hz), ant_r, b_r)
    return SyntheticRun(table, ids, tags)


# ------------------------------------------------------------------------------- campaign

Setup = Literal["back2back", "side2side", "single", "horizontal"]


class CampaignAperture(BaseModel):
    """A synthetic stand-in for one lab experiment of Section IV (SI units)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    setup: Setup = "side2side"
    n_turns: int = Field(1, ge=0, le=6)  # 1: "V", 2: "S"
    length_m: float = Field(3.0, gt=0.0)
    width_m: float = Field(0.5, ge=0.0)
    speed_mps: float = Field(0.02, gt=0.0)
    rho: float = Field(0.2, ge=0.0, lt=1.0)  # i.i.d. two-ray deviation per read
    scatter_rho: float = Field(0.25, ge=0.0, lt=1.0)  # one fixed point scatterer per tag
    floor_rho: float = Field(0.2, ge=0.0, lt=1.0)  # floor (z = 0) image of each tag
    pose_error_m: float = Field(0.02, ge=0.0)  # smooth SLAM-like error of reported poses
    noise_rad: float = Field(0.1, ge=0.0)
    freq_hz: float = Field(866.3e6, gt=0.0)
    antenna_heights_m: tuple[float, ...] = (0.63, 1.07, 1.53, 1.93)
    tilts_deg: tuple[float, ...] = (45.0, 20.0, -20.0, -45.0)
    beam_half_angle_deg: float = Field(45.0, gt=0.0, le=90.0)
    read_range_m: float = Field(4.0, gt=0.0)
    dwell_s: float = Field(0.05, gt=0.0)  # per antenna, round-robin
    read_rate_hz: float = Field(400.0, gt=0.0)  # successful reads/s of the active antenna
    banner_y_m: float = 1.3  # plane of the (front) banner
    tags_per_banner: int = Field(50, ge=1)


def banner_tags(cfg: CampaignAperture, rng: np.random.Generator) -> np.ndarray:
    """Tag positions (T, 3) [m] on the setup's rollup banners (0.5 m x 2 m each)."""
    n = cfg.tags_per_banner
    xc = cfg.length_m / 2.0

    def vertical(x0: float, y0: float) -> np.ndarray:
        u = rng.random((n, 2))
        return np.stack([x0 - 0.25 + 0.5 * u[:, 0], np.full(n, y0), 0.05 + 2.0 * u[:, 1]], 1)

    if cfg.setup == "single":
        return vertical(xc, cfg.banner_y_m)
    if cfg.setup == "side2side":
        return np.concatenate([vertical(xc - 0.25, cfg.banner_y_m),
                               vertical(xc + 0.25, cfg.banner_y_m)])
    if cfg.setup == "back2back":
        return np.concatenate([vertical(xc, cfg.banner_y_m),
                               vertical(xc, cfg.banner_y_m + 0.05)])
    u = rng.random((n, 2))  # horizontal: 2 m along x, 0.5 m tall
    return np.stack([xc - 1.0 + 2.0 * u[:, 0], np.full(n, cfg.banner_y_m), 0.05 + 0.5 * u[:, 1]],
                    1)


def geometric_deviation(ant_m: np.ndarray, tag_m: np.ndarray, scat_m: np.ndarray,
                        scatter_rho: float, floor_rho: float, freq_hz: float) -> np.ndarray:
    """Phase deviation (R,) [rad] of LOS + a point scatterer + the floor image.

    Spatially correlated (it follows the geometry), unlike the i.i.d. model: each extra
    path adds rho * exp(j * 2k * excess) to the unit LOS phasor, excess = extra path [m]
    (the floor bounce adds pi).
    """
    k2 = 4.0 * np.pi * freq_hz / C0_M_S
    d = np.linalg.norm(ant_m - tag_m, axis=1)
    ex_s = np.linalg.norm(ant_m - scat_m, axis=1) + np.linalg.norm(scat_m - tag_m, axis=1) - d
    img = tag_m * np.array([1.0, 1.0, -1.0])
    ex_f = np.linalg.norm(ant_m - img, axis=1) - d
    h = 1.0 + scatter_rho * np.exp(1j * k2 * ex_s) + floor_rho * np.exp(1j * (k2 * ex_f + np.pi))
    return np.angle(h)


def smooth_error(s_m: np.ndarray, amp_m: float, rng: np.random.Generator) -> np.ndarray:
    """Smooth (K, 2) xy error [m] along arc length s_m: three random sinusoids per axis."""
    if amp_m <= 0:
        return np.zeros((len(s_m), 2))
    wl = np.array([0.7, 1.6, 3.3])  # wavelengths along the route [m]
    ph = rng.uniform(0, 2 * np.pi, (2, 3))
    a = amp_m * rng.uniform(0.5, 1.0, (2, 3)) / np.sqrt(1.5)
    arg = 2 * np.pi * s_m[:, None, None] / wl[None, None, :] + ph[None]  # [K, 2, 3]
    return (a[None] * np.sin(arg)).sum(axis=2)


def campaign_reads(cfg: CampaignAperture, seed: int) -> SyntheticRun:
    """Reads of all antennas along one route at cfg.speed_mps (seeded, vectorised).

    Antenna k is active during dwell j when j mod A == k. During a dwell, the tags inside
    its beam (angle to boresight <= beam_half_angle_deg, range <= read_range_m) share
    read_rate_hz: each gets Poisson(read_rate_hz * dwell_s / n_visible) reads at uniform
    times within the dwell. Phase = LOS + geometric multipath (a scatterer per tag, the
    floor) + i.i.d. two-ray deviation + noise; the reported antenna positions carry a
    smooth SLAM-like error (pose_error_m), the phases come from the true ones.
    """
    if len(cfg.antenna_heights_m) != len(cfg.tilts_deg) or not cfg.antenna_heights_m:
        raise ApertureError("campaign: antenna_heights_m and tilts_deg need the same length >= 1")
    ss = np.random.SeedSequence(seed).spawn(6)
    rng_layout, rng_offset, rng_mac, rng_mult, rng_noise, rng_pose = (
        np.random.default_rng(s) for s in ss)
    tags = banner_tags(cfg, rng_layout)  # [T, 3]
    u = rng_layout.normal(size=(len(tags), 3))
    u[:, 1] = np.abs(u[:, 1])  # scatterers behind or beside the banner, not in the aisle
    scat = tags + u / np.linalg.norm(u, axis=1, keepdims=True) * rng_layout.uniform(
        0.3, 1.5, (len(tags), 1))
    T, A = len(tags), len(cfg.antenna_heights_m)
    offsets = rng_offset.uniform(0.0, 2 * np.pi, (T, A))
    verts = zigzag_vertices(cfg.n_turns, cfg.length_m, cfg.width_m)
    duration_s = polyline_length(verts) / cfg.speed_mps
    n_dwell = max(int(np.ceil(duration_s / cfg.dwell_s)), 1)
    t0 = np.arange(n_dwell) * cfg.dwell_s  # [D]
    ant_of = np.arange(n_dwell) % A
    heights = np.asarray(cfg.antenna_heights_m)
    tilts = np.asarray(cfg.tilts_deg)
    # Visibility at the dwell midpoint.
    pts, heading = along_polyline(verts, (t0 + cfg.dwell_s / 2) * cfg.speed_mps)
    _, b = antenna_frames(heading, 0.0, 0.0)
    e = np.deg2rad(tilts[ant_of])
    b = np.concatenate([np.cos(e)[:, None] * b[:, :2], np.sin(e)[:, None]], axis=1)  # [D, 3]
    ant = np.concatenate([pts, heights[ant_of][:, None]], axis=1)  # [D, 3]
    rel = tags[None, :, :] - ant[:, None, :]  # [D, T, 3]
    rng_m = np.linalg.norm(rel, axis=2)
    cosang = np.einsum("dtk,dk->dt", rel, b) / np.maximum(rng_m, 1e-9)
    vis = (rng_m <= cfg.read_range_m) & (cosang >= np.cos(np.deg2rad(cfg.beam_half_angle_deg)))
    n_vis = vis.sum(axis=1, keepdims=True)
    lam = np.where(vis, cfg.read_rate_hz * cfg.dwell_s / np.maximum(n_vis, 1), 0.0)
    counts = rng_mac.poisson(lam)  # [D, T]
    d_idx, t_idx = np.nonzero(counts)
    rep = counts[d_idx, t_idx]
    d_r, tag_r = np.repeat(d_idx, rep), np.repeat(t_idx, rep)
    t_r = t0[d_r] + cfg.dwell_s * rng_mac.random(len(d_r))
    t_r = np.minimum(t_r, duration_s)
    a_r = ant_of[d_r]
    pts_r, head_r = along_polyline(verts, t_r * cfg.speed_mps)
    _, b_r = antenna_frames(head_r, 0.0, 0.0)
    e_r = np.deg2rad(tilts[a_r])
    b_r = np.concatenate([np.cos(e_r)[:, None] * b_r[:, :2], np.sin(e_r)[:, None]], axis=1)
    ant_r = np.concatenate([pts_r, heights[a_r][:, None]], axis=1)
    phase = wrapped_phase(ant_r, tags[tag_r], offsets[tag_r, a_r], cfg.freq_hz, cfg.rho,
                          cfg.noise_rad, rng_mult, rng_noise)
    if cfg.scatter_rho > 0 or cfg.floor_rho > 0:
        phase = np.mod(phase + geometric_deviation(ant_r, tags[tag_r], scat[tag_r],
                                                   cfg.scatter_rho, cfg.floor_rho,
                                                   cfg.freq_hz), 2 * np.pi)
        phase = np.where(phase >= 2 * np.pi, 0.0, phase)
    err = smooth_error(t_r * cfg.speed_mps, cfg.pose_error_m, rng_pose)
    ant_r = ant_r + np.concatenate([err, np.zeros((len(err), 1))], axis=1)
    ids = np.array([f"T{i:03d}" for i in range(T)])
    antenna_ids = np.array([str(k + 1) for k in range(A)])
    table = make_table(ids[tag_r], antenna_ids[a_r], t_r, phase, np.full(len(t_r), cfg.freq_hz),
                       ant_r, b_r)
    return SyntheticRun(table, ids, tags)


def subset_rows(table: ReadTable, mask: np.ndarray) -> ReadTable:
    """A table of the same type with only the rows where mask (N,) is true."""
    n = len(table.t_s)
    kw: dict[str, Any] = {}
    for f in dataclasses.fields(table):
        v = getattr(table, f.name)
        kw[f.name] = v[mask] if isinstance(v, np.ndarray) and v.shape[:1] == (n,) else v
    return type(table)(**kw)


def downsample(table: ReadTable, factor: int) -> ReadTable:
    """Keep every factor-th read of each antenna's time-ordered stream (speed x factor)."""
    if factor < 1:
        raise ApertureError(f"downsample factor must be >= 1, got {factor}")
    o = np.lexsort((table.t_s, table.antenna))
    ant = table.antenna[o]
    starts = np.r_[0, np.flatnonzero(ant[1:] != ant[:-1]) + 1]
    rank = np.arange(len(o)) - np.repeat(starts, np.diff(np.r_[starts, len(o)]))
    keep = np.zeros(len(o), dtype=bool)
    keep[o[rank % factor == 0]] = True
    return subset_rows(table, keep)
