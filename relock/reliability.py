"""Reliability of a solve: CI95 half-widths (plain or calibrated), plausibility and status.

A row is reliable when its status is one of ``RELIABLE_STATUSES`` and all three CI95
half-widths are within the threshold (``reliable_rows``); an implausible status (a wrong
branch of the cost, not a location) gets an infinite CI.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy import special

from relock.calibration import calibrated_position_covariance
from relock.config import CalibrationConfig, LocateConfig, SolverConfig
from relock.fit import SolveOutput
from relock.initial import aperture_frames
from relock.model import residuals, residuals_jacobian
from relock.primitives import Z95, grouped_median, nan_to_num
from relock.problems import ProblemSet, in_front
from relock.solver import Covariance

#: statuses whose rows may be called reliable (all other statuses never are)
RELIABLE_STATUSES: tuple[str, ...] = ("ok", "z_side_assumed", "side_inferred", "z_given",
                                      "wrapped")
#: statuses of an estimate that is not a location (a wrong branch of the cost): CI = inf
IMPLAUSIBLE_STATUSES: tuple[str, ...] = ("wrong_half_space", "behind_antenna", "below_floor")
#: statuses whose rows get CI = inf: the implausible ones, and "sparse_reads" (a position
#: from isolated read pairs: its bias is beyond any covariance)
NO_CI_STATUSES: tuple[str, ...] = IMPLAUSIBLE_STATUSES + ("sparse_reads",)
#: an aperture whose lateral rms is within this many times the localised path's wandering
#: error (``CalibrationConfig.shape_sigma_m``) is nearly straight: the floor does not decide
#: its side (``floor_decides_side``); a 2 cm rms jitter (one such error) on a straight
#: pass was enough to make its floor-inferred row confidently wrong
STRAIGHT_SHAPE_FACTOR = 3.0


def plain_ci(cov: Covariance, quantile: str) -> np.ndarray:
    """(G, 3) 95% half-widths [m]; inf where singular or undefined."""
    if quantile == "t":
        z = special.stdtrit(np.maximum(cov.dof, 1), 0.975)   # Student t's 97.5 % quantile
    else:
        z = np.full(cov.dof.shape, Z95)
    var = np.diagonal(cov.cov_p, axis1=1, axis2=2)
    with np.errstate(invalid="ignore"):
        ci = z[:, None] * np.sqrt(var)
    bad = cov.singular | ~np.isfinite(cov.sigma2) | (cov.dof <= 0)
    ci = np.where(bad[:, None] | ~np.isfinite(ci), np.inf, ci)
    return ci


def calibrated_ci_cov(out: SolveOutput, floor_z_m: float | None = 0.0,
                      beam_half_angle_deg: float | None = None,
                      path_scale_sigma: float = 0.0,
                      terms: CalibrationConfig | None = None, backend: str = "auto"
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Calibrated CI95 half-widths (G, 3) [m] and position covariances (G, 3, 3) [m^2] of a
    solve, from ``relock.calibration.calibrated_position_covariance`` (its small-sample
    correction folded in, so the plain 1.96 applies; plausibility checks: behind the
    antennas' plane or below ``floor_z_m`` [m] is inf). ``beam_half_angle_deg``: the
    one-height mirror rule of ``LocateConfig`` widens the z CI (not the covariance); None:
    off. ``path_scale_sigma``: prior 1-sigma of an unmodelled relative excess path length
    (``LocateConfig.path_scale_sigma``; 0: free space); ``terms``: the pose, height and
    path-shape terms (``LocateConfig.calibration``); ``backend``: compiled sums or numpy
    (``SolverConfig.backend``). Singular geometry: inf."""
    if out.probs.G == 0:
        return np.zeros((0, 3)), np.zeros((0, 3, 3))
    pr = out.probs
    g = pr.pseg[pr.seg]
    r, J = residuals_jacobian(out.lm.p, out.lm.c, g, pr.seg, pr.pos, pr.k, pr.y)
    fz = np.zeros(pr.G, bool) if out.fixed_z is None else out.fixed_z
    if fz.any():               # z known there: not a parameter (its column out)
        J[fz[g], 2] = 0.0
    # one correlation track per segment (its own offset), reads in time order; grouping the
    # gap-split segments of a pass instead was measured: fewer reliable tags on the
    # simulated default run, no better coverage on the real data
    o = np.lexsort((pr.t_s, pr.seg))
    cal = terms or CalibrationConfig()
    C = np.asarray(calibrated_position_covariance(
        J[o], r[o], pr.seg[o], pr.pseg, out.cov.sigma2, antenna_pos_m=pr.pos[o],
        cluster=height_clusters(pr)[pr.seg[o]] if cal.between_tracks else None,
        time_s=pr.t_s[o],
        tag_pos_m=out.lm.p, boresight=pr.bore[o], floor_z_m=floor_z_m,
        path_scale_sigma=path_scale_sigma, k_rad_m=pr.k[o], group=pr.group,
        backend=backend, **dataclasses.asdict(cal)),
        float)
    var = np.diagonal(C, axis1=1, axis2=2)
    with np.errstate(invalid="ignore"):
        ci = Z95 * np.sqrt(var)
    bad = out.cov.singular | ~np.isfinite(out.cov.sigma2)
    if beam_half_angle_deg is not None:
        sig = (terms or CalibrationConfig()).shape_sigma_m
        amb = _tilt_assumed(out, beam_half_angle_deg) & ~floor_decides_side(
            out, floor_z_m, straight_tol_m(sig))
        ci[amb & ~fz, 2] += 2.0 * np.abs(out.lm.p[amb & ~fz, 2] - out.height_m[amb & ~fz])
    if fz.any():               # the pose floor's height term and the unobservable z: 0
        C = C.copy()
        C[fz, 2, :] = 0.0
        C[fz, :, 2] = 0.0
        ci[fz, 2] = 0.0
    return np.where(bad[:, None] | ~np.isfinite(ci), np.inf, ci), C


def height_clusters(probs: ProblemSet, gap_m: float = 0.05) -> np.ndarray:
    """(S,) int cluster of each segment: within a problem, segments whose mean antenna
    heights lie within ``gap_m`` [m] of the next one are one cluster (one antenna, or
    antennas at one height: the tracks that see one multipath field), numbered from 0 per
    problem."""
    S = probs.pseg.size
    if S == 0:
        return np.zeros(0, np.int64)
    n = np.maximum(np.bincount(probs.seg, minlength=S), 1)
    h = np.bincount(probs.seg, probs.pos[:, 2], S) / n
    o = np.lexsort((h, probs.pseg))
    new = np.ones(S, bool)
    new[1:] = (probs.pseg[o][1:] != probs.pseg[o][:-1]) | (np.diff(h[o]) > gap_m)
    c = np.cumsum(new) - 1
    first = np.zeros(S, np.int64)
    first[o] = c
    # numbered per problem from 0 (subtract each problem's first cluster)
    start = np.full(probs.G, np.iinfo(np.int64).max)
    np.minimum.at(start, probs.pseg, first)
    return first - start[probs.pseg]


def ci_and_cov(out: SolveOutput, cfg: LocateConfig, ci_method: str
               ) -> tuple[np.ndarray, np.ndarray]:
    """CI95 half-widths (G, 3) [m] and position covariances (G, 3, 3) [m^2] of a solve by
    ``ci_method``: "calibrated" (``calibrated_ci_cov`` with ``cfg``'s floor, one-height
    mirror rule and path-scale prior) or "paper" (sigma^2 (J^T J)^-1 at ``cfg.ci_quantile``);
    where the z side was assumed, the z half-width reaches the mirror (``mirror_ci``)."""
    if ci_method == "calibrated":
        ci, cov = calibrated_ci_cov(out, cfg.floor_z_m, cfg.beam_half_angle_deg,
                                    cfg.path_scale_sigma, cfg.calibration, cfg.solver.backend)
        if cfg.arc_ci:
            ci = arc_ci(out, cov, ci)
    else:
        ci, cov = plain_ci(out.cov, cfg.ci_quantile), out.cov.cov_p
    ci = mirror_ci(out, ci, cfg.floor_z_m, straight_tol_m(cfg.calibration.shape_sigma_m))
    if ci_method == "calibrated":
        ci = prior_range_ci(out, ci, cfg)
    return ci, cov


def prior_range_ci(out: SolveOutput, ci: np.ndarray, cfg: LocateConfig) -> np.ndarray:
    """CI95 half-widths (G, 3) [m] ``ci`` with the z half-width cut to the range the user's
    priors leave the tag: with ``cfg.solver.tag_side`` "below" (every antenna above the
    tag) and a floor (``cfg.floor_z_m``), z lies in [floor, lowest antenna height of the
    problem's reads]; "above": [highest antenna height, +inf) has no second bound. Where z
    is bounded on both sides, [lo, hi] and the estimate z_hat inside it, the half-width
    becomes min(ci_z, max(z_hat - lo, hi - z_hat)).

    Why this stays a 95 % interval: the intersection of a 95 % confidence interval with the
    set the parameter is known to lie in covers the true value whenever the interval does
    (the true value is in that set), and the symmetric interval about z_hat with the new
    half-width contains that intersection. So coverage is unchanged where the priors are
    true, and the interval only narrows where the linearised one reached past a bound (a
    tag between the floor and the antennas, whose height the aperture leaves loose). x and
    y keep their half-widths (the basin check already widened them to reach every accepted
    profile point, which lies within the same bounds). Only the user's side prior and the
    floor count: a side the tilt rule assumes or the joint row infers is a guess, not a
    known bound. Off: ``LocateConfig.prior_range_ci``; rows with z fixed or an infinite CI
    are left as they are."""
    side = cfg.solver.tag_side
    if not cfg.prior_range_ci or side != "below" or cfg.floor_z_m is None or out.probs.G == 0:
        return ci
    pr = out.probs
    G = pr.G
    g = pr.pseg[pr.seg]
    hi = np.full(G, np.inf)
    np.minimum.at(hi, g, pr.pos[:, 2])
    lo = float(cfg.floor_z_m)
    z = out.lm.p[:, 2]
    reach = np.maximum(z - lo, hi - z)
    ok = (np.isfinite(z) & np.isfinite(hi) & np.isfinite(ci[:, 2]) & (z >= lo - 1e-9)
          & (z <= hi + 1e-9) & (hi > lo))
    ci = np.array(ci, dtype=np.float64, copy=True)
    ci[ok, 2] = np.minimum(ci[ok, 2], reach[ok])
    return ci


def arc_ci(out: SolveOutput, cov: np.ndarray, ci: np.ndarray, n_arc: int = 33
           ) -> np.ndarray:
    """CI95 half-widths (G, 3) [m] that also cover the arc of the valley about the aperture
    axis. A nearly straight pass leaves the tag on a circle about its line: the cost's
    valley is that circle, and a linear CI, tangent to it at the estimate, misses the
    circle's bend (at the top of the circle a z CI of metres comes with a y CI of cm). In
    cylindrical coordinates (along the axis x, radius r, angle phi; ``aperture_frames``) the
    covariance ``cov`` (G, 3, 3) gives phi's half-width 1.96 sigma_phi; every axis's
    half-width is made to reach the points of that arc (plus the x and r half-widths along
    it). A curved aperture pins phi down: the arc is short and the CI unchanged. Only fits
    from one antenna height (spread < 5 cm): several heights' circles cross, there is no
    circular valley (the basin check follows what there is). Rows with z fixed or an
    infinite CI are left as they are."""
    G = out.probs.G
    ci = np.array(ci, dtype=np.float64)
    fz = np.zeros(G, bool) if out.fixed_z is None else out.fixed_z
    ok = (np.all(np.isfinite(ci), axis=1) & ~fz & np.all(np.isfinite(out.lm.p), axis=1)
          & np.all(np.isfinite(cov.reshape(G, 9)), axis=1) & (height_spread(out) < 0.05))
    if not ok.any():
        return ci
    with np.errstate(invalid="ignore", divide="ignore"):
        return _arc_ci(out, cov, ci, ok, n_arc)


def _arc_ci(out: SolveOutput, cov: np.ndarray, ci: np.ndarray, ok: np.ndarray, n_arc: int
            ) -> np.ndarray:
    pr = out.probs
    G = pr.G
    c, u, v, w = (a.T for a in aperture_frames(pr.pseg, pr.seg, pr.pos, G))   # (G, 3)
    d = nan_to_num(out.lm.p) - c
    x, a, b = (np.einsum("gi,gi->g", d, e) for e in (u, v, w))
    r = np.maximum(np.hypot(a, b), 1e-6)
    phi = np.arctan2(b, a)
    er = (a[:, None] * v + b[:, None] * w) / r[:, None]               # d r / d p
    ephi = (a[:, None] * w - b[:, None] * v) / (r * r)[:, None]       # d phi / d p
    Jc = np.stack([u, er, ephi], axis=1)                               # (G, 3, 3)
    Cc = np.einsum("gai,gij,gbj->gab", Jc, nan_to_num(cov), Jc)
    hw = Z95 * np.sqrt(np.maximum(np.einsum("gaa->ga", Cc), 0.0))       # x, r, phi
    half = np.minimum(hw[:, 2], np.pi)
    t = np.linspace(-1.0, 1.0, n_arc)
    ph = phi[:, None] + half[:, None] * t[None, :]                      # (G, n_arc)
    pts = (c + x[:, None] * u)[:, None, :] + r[:, None, None] * (
        np.cos(ph)[..., None] * v[:, None, :] + np.sin(ph)[..., None] * w[:, None, :])
    dev = np.abs(pts - nan_to_num(out.lm.p)[:, None, :]).max(axis=1)   # (G, 3)
    lin = np.abs(u) * hw[:, :1] + np.abs(er) * hw[:, 1:2]
    new = dev + lin
    ok = ok & np.all(np.isfinite(new), axis=1)
    ci[ok] = np.maximum(ci[ok], new[ok])
    return ci


def reliable_rows(status: np.ndarray, ci_m: np.ndarray, ci_threshold_m: float) -> np.ndarray:
    """(n,) bool: a reliable status and all three CI95 half-widths ci_m (n, 3) [m] within
    the threshold [m]."""
    return np.isin(status, RELIABLE_STATUSES) & np.all(ci_m <= ci_threshold_m, axis=1)


def mirror_in_beam(out: SolveOutput, half_angle_deg: float, height_span_m: float = 0.05
                   ) -> np.ndarray:
    """(G,) bool: the reads come from one antenna height (spread < height_span_m [m]) and
    the mirror of the estimate about that height lies within half_angle_deg of the
    boresight for at least half of them: the phase data fit it as well as the estimate
    (a planar aperture's cost is symmetric about its plane), and only the antenna pattern,
    which the estimator does not model, prefers one of the two."""
    pr = out.probs
    G = pr.G
    g = pr.pseg[pr.seg]
    n = np.maximum(np.bincount(g, minlength=G), 1)
    zm = np.bincount(g, pr.pos[:, 2], G) / n
    zs = np.sqrt(np.maximum(np.bincount(g, pr.pos[:, 2] ** 2, G) / n - zm * zm, 0.0))
    pm = out.lm.p.copy()
    pm[:, 2] = 2.0 * out.height_m - pm[:, 2]
    v = pm[g] - pr.pos
    with np.errstate(invalid="ignore", divide="ignore"):
        cosang = np.einsum("ij,ij->i", v, pr.bore) / (
            np.linalg.norm(v, axis=1) * np.linalg.norm(pr.bore, axis=1))
        inside = np.bincount(g, cosang >= np.cos(np.deg2rad(half_angle_deg)), G) / n
    return (zs < height_span_m) & (inside >= 0.5) & np.all(np.isfinite(out.lm.p), axis=1)


def _tilt_assumed(out: SolveOutput, beam_half_angle_deg: float) -> np.ndarray:
    """(G,) bool: a tilted boresight's sign alone put the fit on its side of a one-height
    aperture whose mirror lies in the beam (``mirror_in_beam``), no prior gave the side."""
    amb = mirror_in_beam(out, beam_half_angle_deg) & ~out.horizontal
    if out.side_given is not None:
        amb &= ~out.side_given
    return amb


def tilt_side_assumed(out: SolveOutput, cfg: LocateConfig) -> np.ndarray:
    """(G,) bool: ``cfg``'s one-height mirror rule applies (``beam_half_angle_deg``): only the
    tilt rule, not the data, a prior or the floor, says which side of the antenna height
    the tag is on. The floor excluding the mirror does not make the rest of that side a
    location: a nearly straight pass leaves a circle of candidates about its line, and its
    points between the fit and the floor can fit as well (the basin check profiles them)."""
    fz = np.zeros(out.probs.G, bool) if out.fixed_z is None else out.fixed_z
    return _tilt_assumed(out, cfg.beam_half_angle_deg) & ~fz


def mirror_ci(out: SolveOutput, ci: np.ndarray, floor_z_m: float | None = None,
              straight_m: float = 0.0) -> np.ndarray:
    """Where the z side was assumed (horizontal boresight, no prior), the mirror about the
    antenna height fits as well: the z half-width must reach it and its own interval,
    ci_z + 2 |z - h| (unless the floor excludes the mirror, ``floor_decides_side``)."""
    ci = ci.copy()
    a = out.horizontal & ~floor_decides_side(out, floor_z_m, straight_m)
    if out.fixed_z is not None:
        a = a & ~out.fixed_z
    ci[a, 2] = ci[a, 2] + 2.0 * np.abs(out.lm.p[a, 2] - out.height_m[a])
    return ci


def median_segment_reads(probs: ProblemSet) -> np.ndarray:
    """(G,) median number of reads per segment of each problem (0 without segments)."""
    S = probs.pseg.size
    cnt = np.bincount(probs.seg, minlength=S).astype(np.float64)
    return nan_to_num(grouped_median(cnt, probs.pseg, probs.G), nan=0.0)


def height_spread(out: SolveOutput) -> np.ndarray:
    """(G,) standard deviation [m] of the antenna heights of each problem's reads."""
    pr = out.probs
    G = pr.G
    g = pr.pseg[pr.seg]
    n = np.maximum(np.bincount(g, minlength=G), 1)
    zm = np.bincount(g, pr.pos[:, 2], G) / n
    return np.sqrt(np.maximum(np.bincount(g, pr.pos[:, 2] ** 2, G) / n - zm * zm, 0.0))


def straight_tol_m(shape_sigma_m: float) -> float:
    """Lateral rms [m] of an aperture below which its bend is no information: within
    ``STRAIGHT_SHAPE_FACTOR`` times the localised path's wandering error (the calibrated
    CI's ``shape_sigma_m`` [m])."""
    return STRAIGHT_SHAPE_FACTOR * float(shape_sigma_m)


def lateral_rms_m(out: SolveOutput) -> np.ndarray:
    """(G,) rms distance [m] of each problem's antenna positions from its aperture axis (the
    line through their centre along their principal direction, ``aperture_frames``)."""
    pr = out.probs
    G = pr.G
    g = pr.pseg[pr.seg]
    c, u, _, _ = (a.T for a in aperture_frames(pr.pseg, pr.seg, pr.pos, G))   # (G, 3)
    d = pr.pos - c[g]
    lat = d - np.einsum("ij,ij->i", d, u[g])[:, None] * u[g]
    n = np.maximum(np.bincount(g, minlength=G), 1)
    return np.sqrt(np.bincount(g, np.einsum("ij,ij->i", lat, lat), G) / n)


def floor_decides_side(out: SolveOutput, floor_z_m: float | None, straight_m: float = 0.0
                       ) -> np.ndarray:
    """(G,) bool: a fit from one antenna height (spread < 5 cm) whose mirror about that
    height lies below the floor by more than twice its plain z CI95: the mirror is no
    location, so the floor has decided the side of the antenna height the tag is on.

    Not for an aperture within ``straight_m`` [m] rms of a line (``lateral_rms_m``; 0: any):
    a nearly straight pass leaves the tag anywhere on a circle about its line, and the
    localisation's jitter, not the data, picks the fit's point on it (a horizontal wiggle
    favours the top of the circle, where the range does not feel it). The floor then rules
    out only the circle's part below it; the rest, between the fit and the floor and in
    front of the antenna, is as good a location, and the mirror is not the only other one."""
    G = out.probs.G
    if floor_z_m is None or G == 0:
        return np.zeros(G, bool)
    spread = height_spread(out)
    with np.errstate(invalid="ignore"):
        margin = 2.0 * Z95 * np.sqrt(np.abs(np.diagonal(out.cov.cov_p, axis1=1, axis2=2)[:, 2]))
        mirror = 2.0 * out.height_m - out.lm.p[:, 2]
        dec = (spread < 0.05) & np.isfinite(margin) & (mirror + margin < floor_z_m)
    if straight_m > 0 and dec.any():
        dec &= lateral_rms_m(out) > straight_m
    if out.fixed_z is not None:
        dec &= ~out.fixed_z
    return dec


def lack_of_fit(out: SolveOutput, cfg: LocateConfig) -> np.ndarray:
    """(G,) bool: the phase model does not describe the reads.

    The rms residual exceeds ``cfg.max_rms_rad`` AND the residuals are smooth along the
    path (von Neumann ratio mean((r[i+1] - r[i])^2) / mean(r^2) < ``cfg.lack_of_fit_vn``,
    about 2 for independent errors). Large independent errors (i.i.d. two-ray multipath,
    noise) average out and the CI accounts for them; a large error that varies slowly with
    the antenna position is a systematic misfit (a bad track, a reflector stronger than the
    line of sight) that biases the position and that no sigma^2 (J^T J)^-1 describes."""
    pr = out.probs
    G = pr.G
    rms = np.sqrt(out.lm.cost / np.maximum(out.n_reads, 1))
    big = rms > cfg.max_rms_rad
    if not big.any():
        return big
    g = pr.pseg[pr.seg]
    r = residuals(out.lm.p, out.lm.c, g, pr.seg, pr.pos, pr.k, pr.y)
    same = pr.seg[1:] == pr.seg[:-1]
    dr2 = np.where(same, np.diff(r) ** 2, 0.0)
    n_d = np.bincount(g[1:], same, G)
    with np.errstate(invalid="ignore", divide="ignore"):
        vn = (np.bincount(g[1:], dr2, G) / n_d) / (out.lm.cost / np.maximum(out.n_reads, 1))
    return big & (n_d > 0) & (vn < cfg.lack_of_fit_vn)


def status_of(out: SolveOutput, cfg: LocateConfig | None = None) -> np.ndarray:
    """Per-problem status; later checks take precedence (see relock/README.md)."""
    cfg = cfg or LocateConfig()
    G = out.lm.p.shape[0]
    st = np.full(G, "ok", dtype=object)
    st[out.horizontal] = "z_side_assumed"
    given = np.zeros(G, bool) if out.side_given is None else out.side_given
    straight = straight_tol_m(cfg.calibration.shape_sigma_m)
    st[floor_decides_side(out, cfg.floor_z_m, straight) & ~given] = "side_inferred"
    if out.fixed_z is not None:
        st[out.fixed_z] = "z_given"
    st[lack_of_fit(out, cfg)] = "lack_of_fit"
    if cfg.floor_z_m is not None:
        st[out.lm.p[:, 2] < cfg.floor_z_m] = "below_floor"
    st[out.wrong_side] = "wrong_half_space"
    st[out.behind] = "behind_antenna"
    st[out.cov.singular] = "degenerate_geometry"
    st[~out.lm.converged] = "not_converged"
    # the reads decide this before any solve, and it is why such a row fails: its cost is
    # flat where one- and two-read segments carry no range, so the LM often creeps to
    # ``max_iter`` (the simulated warehouse: 303 of 477 "not_converged" joint rows)
    if cfg.min_segment_median_reads > 0:
        st[median_segment_reads(out.probs) < cfg.min_segment_median_reads] = "sparse_reads"
    st[~(out.cov.dof > 0)] = "too_few_reads"
    return st


def side_constraint(probs: ProblemSet, cfg: SolverConfig, halfspace: np.ndarray) -> np.ndarray:
    """(M,) required side of each read's antenna height: +1 above, -1 below, 0 unknown.

    A known ``tag_side`` gives its sign to every read; else a horizontal boresight gives the
    configured ``horizontal_side`` (0 if None), a tilted one its tilt's sign where
    ``halfspace`` (G,) says the tilt rule applies."""
    g = probs.pseg[probs.seg]
    if cfg.tag_side is not None:           # known for every antenna, whatever its tilt
        return np.full(g.size, -1.0 if cfg.tag_side == "below" else 1.0)
    horiz = np.abs(probs.bore[:, 2]) < np.sin(np.deg2rad(cfg.horizontal_tol_deg))
    known = {"above": 1.0, "below": -1.0}.get(cfg.horizontal_side or "", 0.0)
    tilt = np.where(halfspace[g], np.sign(probs.bore[:, 2]), 0.0)
    return np.where(horiz, known, tilt)


def plausible(probs: ProblemSet, p: np.ndarray, req_side: np.ndarray,
              floor_z_m: float | None) -> np.ndarray:
    """(G,) bool: estimate p (G, 3) in front of the antennas for most reads of each side
    they read it from (``relock.problems.in_front``), above the floor, and on the required
    side of the antenna height (``req_side`` (M,)) for most constrained reads. A patch
    antenna reads from the half-space its boresight faces; a tag is not under the floor."""
    return plausible_many(probs, np.asarray(p)[None], req_side, floor_z_m)[0]


def plausible_many(probs: ProblemSet, P: np.ndarray, req_side: np.ndarray,
                   floor_z_m: float | None) -> np.ndarray:
    """(K, G) bool: ``plausible(probs, P[k], req_side, floor_z_m)`` for each of K candidate
    estimates P (K, G, 3) [m] of the G problems (what depends on the reads alone computed
    once)."""
    G, K = probs.G, P.shape[0]
    g = probs.pseg[probs.seg]
    con = req_side != 0
    nc = np.bincount(g, con, G)
    free = nc == 0
    half = 0.5 * nc
    sz = req_side[con]
    gc = g[con]
    zc = probs.pos[con, 2]
    out = np.empty((K, G), bool)
    for k in range(K):
        p = P[k]
        fin = np.isfinite(p)
        ok = in_front(probs, p if fin.all() else nan_to_num(p))
        if floor_z_m is not None:
            ok &= p[:, 2] >= floor_z_m
        # the reads with a required side: on it (p - a)_z has that side's sign
        good = np.bincount(gc, sz * (p[gc, 2] - zc) > 0, G)
        ok &= free | (good >= half)
        out[k] = ok & fin[:, 0] & fin[:, 1] & fin[:, 2]
    return out


def z_bounds_of(probs: ProblemSet, req_side: np.ndarray, floor_z_m: float | None
                ) -> np.ndarray:
    """(G, 2) [m] z range a problem's known sides and the floor allow: below the lowest
    antenna that must be above the tag, above the highest one that must be below it and
    the floor (+-inf where free; lo > hi, contradictory knowledge, leaves z free)."""
    G = probs.G
    g = probs.pseg[probs.seg]
    z = probs.pos[:, 2]
    hi = np.full(G, np.inf)
    lo = np.full(G, -np.inf)
    np.minimum.at(hi, g[req_side < 0], z[req_side < 0])
    np.maximum.at(lo, g[req_side > 0], z[req_side > 0])
    if floor_z_m is not None:
        lo = np.maximum(lo, floor_z_m)
    bad = lo > hi
    return np.stack([np.where(bad, -np.inf, lo), np.where(bad, np.inf, hi)], axis=1)
