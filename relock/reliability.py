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
from relock.model import residuals, residuals_jacobian
from relock.primitives import Z95
from relock.problems import ProblemSet
from relock.solver import Covariance

#: statuses whose rows may be called reliable (all other statuses never are)
RELIABLE_STATUSES: tuple[str, ...] = ("ok", "z_side_assumed")
#: statuses of an estimate that is not a location (a wrong branch of the cost): CI = inf
IMPLAUSIBLE_STATUSES: tuple[str, ...] = ("wrong_half_space", "behind_antenna", "below_floor")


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
    # one correlation track per segment (its own offset), reads in time order; grouping the
    # gap-split segments of a pass instead was measured: fewer reliable tags on the
    # simulated default run, no better coverage on the real data
    o = np.lexsort((pr.t_s, pr.seg))
    C = np.asarray(calibrated_position_covariance(
        J[o], r[o], pr.seg[o], pr.pseg, out.cov.sigma2, antenna_pos_m=pr.pos[o],
        tag_pos_m=out.lm.p, boresight=pr.bore[o], floor_z_m=floor_z_m,
        path_scale_sigma=path_scale_sigma, backend=backend,
        **dataclasses.asdict(terms or CalibrationConfig())),
        float)
    var = np.diagonal(C, axis1=1, axis2=2)
    with np.errstate(invalid="ignore"):
        ci = Z95 * np.sqrt(var)
    bad = out.cov.singular | ~np.isfinite(out.cov.sigma2)
    if beam_half_angle_deg is not None:
        amb = mirror_in_beam(out, beam_half_angle_deg) & ~out.horizontal
        if out.side_given is not None:
            amb &= ~out.side_given
        ci[amb, 2] += 2.0 * np.abs(out.lm.p[amb, 2] - out.height_m[amb])
    return np.where(bad[:, None] | ~np.isfinite(ci), np.inf, ci), C


def ci_and_cov(out: SolveOutput, cfg: LocateConfig, ci_method: str
               ) -> tuple[np.ndarray, np.ndarray]:
    """CI95 half-widths (G, 3) [m] and position covariances (G, 3, 3) [m^2] of a solve by
    ``ci_method``: "calibrated" (``calibrated_ci_cov`` with ``cfg``'s floor, one-height
    mirror rule and path-scale prior) or "paper" (sigma^2 (J^T J)^-1 at ``cfg.ci_quantile``);
    where the z side was assumed, the z half-width reaches the mirror (``mirror_ci``)."""
    if ci_method == "calibrated":
        ci, cov = calibrated_ci_cov(out, cfg.floor_z_m, cfg.beam_half_angle_deg,
                                    cfg.path_scale_sigma, cfg.calibration, cfg.solver.backend)
    else:
        ci, cov = plain_ci(out.cov, cfg.ci_quantile), out.cov.cov_p
    return mirror_ci(out, ci), cov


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


def mirror_ci(out: SolveOutput, ci: np.ndarray) -> np.ndarray:
    """Where the z side was assumed (horizontal boresight, no prior), the mirror about the
    antenna height fits as well: the z half-width must reach it and its own interval,
    ci_z + 2 |z - h|."""
    ci = ci.copy()
    a = out.horizontal
    ci[a, 2] = ci[a, 2] + 2.0 * np.abs(out.lm.p[a, 2] - out.height_m[a])
    return ci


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
    st[lack_of_fit(out, cfg)] = "lack_of_fit"
    if cfg.floor_z_m is not None:
        st[out.lm.p[:, 2] < cfg.floor_z_m] = "below_floor"
    st[out.wrong_side] = "wrong_half_space"
    st[out.behind] = "behind_antenna"
    st[out.cov.singular] = "degenerate_geometry"
    st[~out.lm.converged] = "not_converged"
    st[~(out.cov.dof > 0)] = "too_few_reads"
    return st


def side_constraint(probs: ProblemSet, cfg: SolverConfig, halfspace: np.ndarray) -> np.ndarray:
    """(M,) required side of each read's antenna height: +1 above, -1 below, 0 unknown.

    A horizontal boresight gives the configured ``horizontal_side`` (0 if None); a tilted one
    its tilt's sign where ``halfspace`` (G,) says the tilt rule applies."""
    g = probs.pseg[probs.seg]
    horiz = np.abs(probs.bore[:, 2]) < np.sin(np.deg2rad(cfg.horizontal_tol_deg))
    known = {"above": 1.0, "below": -1.0}.get(cfg.horizontal_side or "", 0.0)
    tilt = np.where(halfspace[g], np.sign(probs.bore[:, 2]), 0.0)
    return np.where(horiz, known, tilt)


def plausible(probs: ProblemSet, p: np.ndarray, req_side: np.ndarray,
              floor_z_m: float | None) -> np.ndarray:
    """(G,) bool: estimate p (G, 3) in front of the antennas for most reads, above the floor,
    and on the required side of the antenna height (``req_side`` (M,)) for most constrained
    reads. A patch antenna reads from the half-space its boresight faces; a tag is not under
    the floor."""
    G = probs.G
    g = probs.pseg[probs.seg]
    n = np.maximum(np.bincount(g, minlength=G), 1)
    v = p[g] - probs.pos
    front = np.bincount(g, np.einsum("ij,ij->i", v, probs.bore) > 0, G) / n
    ok = front >= 0.5
    if floor_z_m is not None:
        ok &= p[:, 2] >= floor_z_m
    con = req_side != 0
    nc = np.bincount(g, con, G)
    good = np.bincount(g, con & (req_side * v[:, 2] > 0), G)
    ok &= (nc == 0) | (good >= 0.5 * nc)
    return ok & np.all(np.isfinite(p), axis=1)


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
