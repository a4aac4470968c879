"""The basin check: is the minimum a row would be called reliable at the only one its data
allow, within its CI? (``relock.config.BasinConfig``; the calibrated CI only.)

The calibrated CI is a local, linearised statement: the curvature of the cost at the
minimum, inflated for correlated residuals and pose error. Where the cost is not quadratic
over the CI (a nearly straight pass, few reads per segment, a robot's localisation jitter
that bends a straight path), another minimum or a long flat valley can lie outside that
CI, and a solve started in the wrong basin comes out confident and wrong.

For each candidate problem (one that would be reliable), the cost is profiled over heights
z = z_hat + j dz (|j dz| <= ``z_half_m``, inside the problem's z bounds; only z_hat when z
is fixed) with x and y re-solved by the batched LM from starts along the horizontal range
direction (``range_offsets_m``). A profile point p_k (plausible: in front of the antennas,
above the floor, on the known side) whose cost excess over the minimum is

    cost_k - cost_hat <= chi2_1(95 %) * sigma^2 * v_k,
    v_k = (d^T (J^T J) d) / (d^T C^-1 d) * ... = (d^T C_plain^-1 d) / (d^T C^-1 d), d = p_k - p_hat,

(C_plain = sigma^2 (J^T J)^-1, C the calibrated covariance; v_k is the calibrated-to-plain
variance ratio along d) is as compatible with the data as the calibrated CI's own edge:
for a quadratic cost this accepts exactly the CI's ellipsoid, so the CI only grows where the
cost is flatter or has another minimum. Each axis's half-width becomes at least the largest
|p_k - p_hat| of an accepted point (plus half a grid step in z). A plausible point that fits
better than the minimum is returned: the caller re-solves from it.

The same along the path (``along_*``): on a short pass the position along it is weakly
determined and the cost flatter than quadratic (the valley bends as the tag slides along).
The coordinate along the aperture's horizontal tangent t is fixed at t . p_hat + s_j and
the rest re-solved (the reads rotated so that t is the solver's z: distances, hence the
cost, do not change), the best plausible end point per s_j kept; the accepted reach is
interpolated to where the excess crosses its threshold between grid steps. There the
threshold's v leaves out the pose floor (a rigid shift of the aperture: the estimate moves
with it one for one, no cost sees it), which is added to the reach instead: for a
quadratic cost the reach stays inside the calibrated CI.

The height profile also gives a point estimate that does not rest on the minimum alone
(``BasinCheck.centre``, with ``centre_cov``): the profile's point at its mean height, the
accepted points (the best of each height step) weighted by the likelihood the residuals
support, exp(-q_r / 2), q_r = (cost_k - cost_hat) / (sigma^2 v_r,k), v_r the variance ratio
of the residuals' own sandwich (correlated residuals, scaled by the Birge ratio where the
antennas' tracks disagree more than their own errors allow: the calibrated covariance
without the pose, height, path-shape, polarisation and path-scale priors, errors that move
the minimum with them and that no cost sees). Those priors stay out of the weights on
purpose: an error that shifts the whole likelihood (a pose offset) convolves the posterior
with its own distribution, which widens it (the CI) but leaves its mean where the
likelihood's is; weights tempered by them instead (the calibrated statistic) move the
real logs' fused rows closer to the truth (pooled 21.5 -> 19.6 cm, SBV_V 22.0 -> 19.7 cm)
but keep a profile of finite width on noise-free reads, off the minimum wherever the cost
is not quadratic. For a quadratic cost the weighted mean is the minimum itself (noise-free
reads: exactly); where the cost is flat or skewed along the profile (a tag between antenna
heights whose tracks disagree about its height) the mean sits inside the set of heights the
residuals do not tell apart instead of at whichever end the systematic phase errors favour.
The CI about it (``BasinCheck.centre_ci``) is at least the CI about the minimum and reaches
every accepted point from it. ``checked_solve(centred=True)`` reports it
(``JointConfig.estimate``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from relock.backend import use_numba
from relock.config import BasinConfig, LocateConfig, SolverConfig
from relock.fit import SolveOutput, merge_rows
from relock.initial import aperture_frames
from relock.primitives import Z95, nan_to_num
from relock.problems import IN_FRONT_MIN_SHARE, ProblemSet, replicate
from relock.reliability import (
    RELIABLE_STATUSES,
    calibrated_ci_cov,
    plausible,
    plausible_many,
    side_constraint,
    tilt_side_assumed,
)
from relock.solver import lm_solve, projection_methods

#: 95 % quantile of chi-square with 1 degree of freedom (one axis's CI)
CHI2_1_95 = 3.841458820694124

__all__ = ["BasinCheck", "CHI2_1_95", "basin_check", "checked_solve"]

#: a solve's (CI95 (G, 3) [m], covariance (G, 3, 3) [m^2], status (G,))
Assessed = tuple[np.ndarray, np.ndarray, np.ndarray]


class BasinCheck(NamedTuple):
    """``basin_check``'s answer for the G problems of a solve."""

    ci: np.ndarray      # (G, 3) CI95 half-widths [m]: the input's, widened where checked
    better: np.ndarray  # (G, 3) [m] a plausible point that fits better (NaN: none)
    #: (G, 3) [m] the height profile's point at its likelihood-weighted mean height (NaN:
    #: not profiled, or no ``centre_cov``)
    centre: np.ndarray
    #: (G, 3) CI95 half-widths [m] about ``centre``: at least ``ci``, reaching every
    #: accepted profile point from it (``ci`` where not profiled)
    centre_ci: np.ndarray


def basin_check(out: SolveOutput, cov: np.ndarray, ci: np.ndarray, cfg: LocateConfig,
                halfspace: np.ndarray, z_bounds: np.ndarray | None,
                candidates: np.ndarray, centre_cov: np.ndarray | None = None) -> BasinCheck:
    """Profile the cost of the ``candidates`` (G,) bool problems of ``out`` (their reads
    ``out.probs``, as finally used) about their minima; ``cov`` (G, 3, 3) [m^2] their
    calibrated covariances, ``ci`` (G, 3) their CI95 half-widths [m], ``halfspace`` (G,)
    where the half-space rule applies and ``z_bounds`` (G, 2) [m] (None: free) as in the
    solve. Returns the widened CIs and the better-fitting points (module docstring), and with
    ``centre_cov`` (G, 3, 3) [m^2] (the residuals' own covariance, ``residual_covariance``)
    the profile's mean point and the CI about it."""
    G = out.probs.G
    ci = np.array(ci, dtype=np.float64)
    better = np.full((G, 3), np.nan)
    bc = cfg.basin
    p_hat = out.lm.p
    C_plain = out.cov.cov_p
    ok = (np.asarray(candidates, bool) & np.all(np.isfinite(p_hat), axis=1)
          & np.all(np.isfinite(cov.reshape(G, 9)), axis=1)
          & np.all(np.isfinite(C_plain.reshape(G, 9)), axis=1)
          & np.isfinite(out.cov.sigma2) & (out.cov.sigma2 > 0))
    gsel = np.flatnonzero(ok)
    if gsel.size == 0:
        return BasinCheck(ci, better, better.copy(), ci.copy())
    A = _safe_inv(C_plain[gsel])
    B = _safe_inv(cov[gsel])
    sub, m = _decimated(out.probs.take_problems(gsel), bc.max_reads)
    n = gsel.size
    P = p_hat[gsel]
    zb = (np.tile(np.array([-np.inf, np.inf]), (G, 1)) if z_bounds is None
          else np.asarray(z_bounds, np.float64))[gsel]
    fixed = np.isfinite(zb[:, 0]) & (zb[:, 0] == zb[:, 1])
    e1 = _range_direction(sub, P)
    steps = np.arange(-bc.z_half_m, bc.z_half_m + 1e-9, bc.z_step_m)
    offs = np.asarray(bc.range_offsets_m, np.float64)
    Z = P[:, 2][None, :] + np.repeat(steps, offs.size)[:, None]           # (K, n)
    Z = np.where(fixed[None, :], P[:, 2][None, :], Z)
    lo, hi = zb[:, 0][None, :], zb[:, 1][None, :]
    inside = (Z >= lo - 1e-9) & (Z <= hi + 1e-9)
    Zc = np.clip(Z, lo, hi)
    offk = np.tile(offs, steps.size)                                       # (K,)
    sc = dataclasses.replace(cfg.solver, max_iter=bc.max_iter)
    # where only the tilt rule put the tag on its side of a one-height aperture (the mirror
    # in the beam, no prior: ``tilt_side_assumed``), the other side is a candidate too
    hs = np.asarray(halfspace, bool) & ~tilt_side_assumed(out, cfg)
    req = side_constraint(sub, cfg.solver, hs[gsel])                       # (M_sub,)
    cost, pk, pl = _profile(sub, P, offk, Zc, e1, req, cfg.floor_z_m, sc)
    pl &= inside & np.isfinite(cost)
    d = pk - P[None]
    v = _variance_ratio(d, A, B)
    c0 = out.lm.cost[gsel]
    if (m > 1).any():  # the decimated reads' own minimum near the estimate (z free)
        c0 = np.where(m > 1, lm_solve(sub.pseg, sub.seg, sub.pos, sub.k, sub.y, P, cfg=sc,
                                      z_bounds=zb, groups=sub.group).cost, c0)
    # every m-th read: cost differences ~1/m of the full reads' (the reads' errors are
    # correlated over many reads on a real robot, so little is lost)
    excess = cost - c0[None]
    s2m = out.cov.sigma2[gsel] / m                                          # (n,)
    acc = pl & (excess <= CHI2_1_95 * s2m[None] * v)
    dev = np.where(acc[..., None], np.abs(d), 0.0).max(axis=0)             # (n, 3)
    dev[:, 2] = np.where(acc.any(axis=0) & ~fixed, dev[:, 2] + 0.5 * bc.z_step_m, 0.0)
    gain = np.where(pl & (excess < -1e-9 * np.maximum(c0[None], 1.0)), excess, np.inf)
    if bc.along_half_m > 0 and (~fixed).any():
        ca, pa, pla = _along_profile(sub, P, e1, req, zb, cfg.floor_z_m, sc, bc, ~fixed)
        # the pose floor is a rigid shift of the aperture: the estimate moves with it, the
        # cost does not see it. The profile's threshold scales with the rest of the
        # calibrated covariance (correlated residuals, the path's shape), the floor is added
        # to its reach (a quadratic cost: inside the calibrated CI)
        floor = np.array([cfg.calibration.pose_sigma_m, cfg.calibration.pose_sigma_m,
                          cfg.calibration.height_sigma_m]) ** 2
        Br = _psd_inverse(cov[gsel] - floor[None, :, None] * np.eye(3)[None])
        ext = _along_extent(ca - c0[None], pa - P[None], pla, A, Br, s2m)
        dev = np.maximum(dev, np.where(ext > 0, np.sqrt(ext ** 2 + Z95 ** 2 * floor), 0.0))
        excess_a = ca - c0[None]
        gain = np.concatenate([gain, np.where(
            pla & (excess_a < -1e-9 * np.maximum(c0[None], 1.0)), excess_a, np.inf)])
        pk = np.concatenate([pk, pa])
    ci[gsel] = np.maximum(ci[gsel], dev)
    centre = np.full((G, 3), np.nan)
    centre_ci = ci.copy()
    if centre_cov is not None:
        K = acc.shape[0]                  # the height profile's points (pk: then the along)
        Cr = np.asarray(centre_cov, np.float64)[gsel]
        fin = np.all(np.isfinite(Cr.reshape(n, 9)), axis=1)
        vr = np.where(fin[None], _variance_ratio(d[:K], A, _safe_inv(np.where(
            fin[:, None, None], Cr, np.eye(3)[None]))), v)
        mean = _profile_mean(excess / np.maximum(s2m[None] * vr, 1e-300), acc, pk[:K],
                             steps.size, P)
        # a known height (``tag_z_m``) has no height profile: the point stays the minimum,
        # its z exactly the prior's (the fixed coordinate's CI is 0)
        mean[fixed] = P[fixed]
        dev_c = np.where(acc[..., None], np.abs(pk[:K] - mean[None]), 0.0).max(axis=0)
        dev_c[:, 2] = np.where(acc.any(axis=0) & ~fixed, dev_c[:, 2] + 0.5 * bc.z_step_m,
                               0.0)
        centre[gsel] = mean
        centre_ci[gsel] = np.maximum(ci[gsel], dev_c)
    j = np.argmin(gain, axis=0)
    found = np.isfinite(gain[j, np.arange(n)])
    better[gsel[found]] = pk[j[found], np.flatnonzero(found)]
    return BasinCheck(ci, better, centre, centre_ci)


def _profile_mean(q: np.ndarray, pl: np.ndarray, pk: np.ndarray, n_steps: int,
                  P: np.ndarray) -> np.ndarray:
    """(n, 3) [m] the point of a height profile (``pk`` (K, n, 3) [m], K = ``n_steps``
    heights x starts, height-major; ``q`` (K, n) the calibrated statistic of each point)
    at its mean height under the weights exp(-q / 2) of the accepted points (``pl`` (K, n):
    plausible and within the CI's threshold; P itself, q = 0, where no height step is at
    its height), of each height the one of least q; x and y
    P's plus the valley's shift from P's height to the mean height, interpolated between
    the profile's points, so the point stays in the cost's valley (a mean of x and y too
    would cut across a curved valley, off it). P (n, 3) where no point is accepted."""
    K, n = q.shape
    O = K // n_steps
    qs = np.where(pl & np.isfinite(q), q, np.inf).reshape(n_steps, O, n)
    j = np.argmin(qs, axis=1)                                               # (steps, n)
    qb = np.take_along_axis(qs, j[:, None], axis=1)[:, 0]                   # (steps, n)
    pb = np.take_along_axis(pk.reshape(n_steps, O, n, 3),
                            j[:, None, :, None], axis=1)[:, 0]              # (steps, n, 3)
    fin = np.isfinite(qb)
    zb = np.where(fin, pb[..., 2], 0.0)
    # the minimum itself (q = 0) is a point of the profile: where no height step is at its
    # height (a grid that skips it), it is added, so the mean cannot leave a sharp minimum
    on_p = (fin & (np.abs(zb - P[None, :, 2]) < 1e-9)).any(axis=0)
    q0 = np.minimum(np.where(fin, qb, np.inf).min(axis=0, initial=np.inf), 0.0)
    w = np.where(fin, np.exp(-0.5 * (np.where(fin, qb, 0.0) - q0[None])), 0.0)
    w_p = np.where(fin.any(axis=0) & ~on_p, np.exp(0.5 * q0), 0.0)         # (n,)
    sw = w.sum(axis=0) + w_p
    zm = ((w * zb).sum(axis=0) + w_p * P[:, 2]) / np.maximum(sw, 1e-300)    # (n,)
    out = P.copy()
    for g in np.flatnonzero(sw > 0):                  # per problem: its accepted heights
        ks = np.flatnonzero(fin[:, g])
        z, pts = pb[ks, g, 2], pb[ks, g]
        o = np.argsort(z)
        z, pts = z[o], pts[o]
        # the valley's x-y shift from the minimum's height to the mean height (the profile
        # runs on decimated reads: its own point at the minimum's height is not quite P)
        dxy = [np.interp(zm[g], z, pts[:, i]) - np.interp(P[g, 2], z, pts[:, i])
               for i in (0, 1)]
        out[g] = [P[g, 0] + dxy[0], P[g, 1] + dxy[1], zm[g]]
    return out


def _psd_inverse(C: np.ndarray) -> np.ndarray:
    """Inverses of (n, 3, 3) symmetric matrices, eigenvalues clipped to >= 1e-12 of the
    largest (a covariance less its floor: positive semi-definite up to rounding)."""
    w, V = np.linalg.eigh(0.5 * (C + np.swapaxes(C, 1, 2)))
    w = np.maximum(w, 1e-12 * np.maximum(w[:, -1:], 1e-300))
    return np.einsum("nij,nj,nkj->nik", V, 1.0 / w, V)


def _variance_ratio(d: np.ndarray, A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """(K, n) calibrated-to-plain variance ratio along the displacements d (K, n, 3) [m]
    (A (n, 3, 3) the plain, B the calibrated inverse covariances), at least 1."""
    qa = np.einsum("kni,nij,knj->kn", d, A, d)
    qb = np.einsum("kni,nij,knj->kn", d, B, d)
    with np.errstate(invalid="ignore", divide="ignore"):
        v = np.where(qb > 0, qa / qb, 1.0)
    return np.maximum(nan_to_num(v, nan=1.0, posinf=1e12), 1.0)


def _along_profile(sub: ProblemSet, P: np.ndarray, e1: np.ndarray, req: np.ndarray,
                   zb: np.ndarray, floor_z_m: float | None, sc: SolverConfig,
                   bc: BasinConfig, rows: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The along-path profile of the n problems of ``sub`` about P (n, 3) [m]: the position
    along each problem's horizontal aperture tangent t fixed at t . P + s_j (s_j = j
    ``along_step_m``, |s_j| <= ``along_half_m``), the rest re-solved from P + s_j t + o e1
    for every start o of ``along_offsets_m``, the best plausible end point per s_j kept.
    The phase model depends on distances only, so each problem's reads are rotated to a
    frame whose third axis is t and the z-fixed solve of ``_profile`` (compiled, or the
    numpy reference) does the work; plausibility (in front, the floor, the side ``req``
    (M,) requires, the z bounds ``zb`` (n, 2) [m]) is judged back in the map frame. Only
    ``rows`` (n,) bool are profiled (others: NaN). Returns cost (J, n) [rad^2] (NaN: none
    plausible), p (J, n, 3) [m], plausible (J, n), J = 2 N + 1 steps in order of s."""
    n = P.shape[0]
    N = int(np.floor(bc.along_half_m / bc.along_step_m + 1e-9))
    s = bc.along_step_m * np.arange(-N, N + 1)                              # (J,)
    offs = np.asarray(bc.along_offsets_m, np.float64)
    J, O = s.size, offs.size
    fr = aperture_frames(sub.pseg, sub.seg, sub.pos, n, sc.backend)
    t = fr[1].T.copy()                                                      # (n, 3)
    t[:, 2] = 0.0
    tn = np.linalg.norm(t, axis=1, keepdims=True)
    t = np.where(tn > 1e-9, t / np.maximum(tn, 1e-12), np.array([1.0, 0.0, 0.0]))
    a = np.stack([-t[:, 1], t[:, 0], np.zeros(n)], axis=1)                 # horizontal normal
    R = np.stack([a, np.tile([0.0, 0.0, 1.0], (n, 1)), t], axis=1)         # (n, 3, 3): q = R p
    g = sub.pseg[sub.seg]
    rot = dataclasses.replace(sub, pos=np.einsum("mij,mj->mi", R[g], sub.pos),
                              bore=np.einsum("mij,mj->mi", R[g], sub.bore))
    PR = np.einsum("nij,nj->ni", R, P)
    e1R = np.einsum("nij,nj->ni", R, e1)
    offk = np.tile(offs, J)                                                 # (K,)
    Zc = PR[:, 2][None, :] + np.repeat(s, O)[:, None]                       # (K, n)
    cost, q, _ = _profile(rot, PR, offk, Zc, e1R, np.zeros(sub.k.size), None, sc)
    p = np.einsum("nji,knj->kni", R, q)                                     # back: R^T q
    pl = plausible_many(sub, p, req, floor_z_m)
    pl &= (rows[None] & np.isfinite(cost) & (p[..., 2] >= zb[:, 0][None] - 1e-9)
           & (p[..., 2] <= zb[:, 1][None] + 1e-9))
    c = np.where(pl, cost, np.inf).reshape(J, O, n)
    best = np.argmin(c, axis=1)                                             # (J, n)
    jj, nn = np.meshgrid(np.arange(J), np.arange(n), indexing="ij")
    cb = c[jj, best, nn]
    pb = p.reshape(J, O, n, 3)[jj, best, nn]
    ok = np.isfinite(cb)
    return np.where(ok, cb, np.nan), pb, ok


def _along_extent(excess: np.ndarray, d: np.ndarray, pl: np.ndarray, A: np.ndarray,
                  B: np.ndarray, s2m: np.ndarray) -> np.ndarray:
    """(n, 3) [m] per-axis reach of the along-path profile (``_along_profile``'s J steps,
    ``excess`` (J, n) [rad^2] over the minimum, displacements d (J, n, 3) [m]): the largest
    |d| of an accepted point (as in ``basin_check``, ``s2m`` (n,) [rad^2] the residual
    variance per decimation), and where an accepted step's outer neighbour is plausible but
    not accepted, the point between them where the excess crosses its threshold (linear in
    both)."""
    thr = CHI2_1_95 * s2m[None] * _variance_ratio(d, A, B)                  # (J, n)
    gap = np.where(pl, excess - thr, np.inf)                                # <= 0: accepted
    acc = gap <= 0
    dev = np.where(acc[..., None], np.abs(d), 0.0).max(axis=0)
    c = (excess.shape[0] - 1) // 2
    inner = np.r_[np.arange(c, excess.shape[0] - 1), np.arange(c, 0, -1)]
    outer = np.r_[np.arange(c + 1, excess.shape[0]), np.arange(c - 1, -1, -1)]
    edge = acc[inner] & pl[outer] & ~acc[outer]                             # (E, n)
    with np.errstate(invalid="ignore", divide="ignore"):
        f = np.clip(-gap[inner] / (gap[outer] - gap[inner]), 0.0, 1.0)
    f = np.where(edge, nan_to_num(f), 0.0)
    mid = d[inner] + f[..., None] * (d[outer] - d[inner])
    return np.maximum(dev, np.where(edge[..., None], np.abs(mid), 0.0).max(axis=0))


def checked_solve(out: SolveOutput, cfg: LocateConfig, ci_threshold_m: float,
                  halfspace: np.ndarray, z_bounds: np.ndarray | None,
                  assess: Callable[[SolveOutput], Assessed],
                  resolve: Callable[[np.ndarray, np.ndarray], SolveOutput],
                  reliable: Callable[[np.ndarray, np.ndarray], np.ndarray],
                  centred: bool = False
                  ) -> tuple[SolveOutput, np.ndarray, np.ndarray, np.ndarray]:
    """``assess(out)`` (CI, covariance, status), then the basin check on the rows that
    ``reliable(status, ci)`` would call reliable (at ``ci_threshold_m``): where a plausible
    point fits better, ``resolve(p_init (G, 3), rows (G,) bool)`` solves those rows again
    from it (a solve of all G problems in which ``rows`` are solved from ``p_init``; only
    those rows of it are taken), they are assessed again and, if they would still be
    reliable, checked again; at most ``cfg.basin.rounds`` times. Every decision is made per
    row: a row's result does not depend on the other rows of the batch. The rows that would
    not be reliable but have a reliable status and a finite CI get the lighter check
    (``light_step_factor``). ``centred``: every row the check profiled (in full or lightly)
    reports its height profile's mean point (``BasinCheck.centre`` under
    ``residual_covariance``; the offsets and cost re-evaluated there) with the CI about it
    (``centre_ci``). Returns (out, ci, cov, status)."""
    ci, cov, status = assess(out)
    if not cfg.basin.enabled:
        return out, ci, cov, status
    ci, cov, status = ci.copy(), cov.copy(), np.array(status, copy=True)
    G = out.probs.G
    todo = np.asarray(reliable(status, ci), bool)
    full = np.zeros(G, bool)          # rows whose final solution had the full check
    for rnd in range(cfg.basin.rounds + 1):
        if not todo.any():
            break
        bc = basin_check(out, cov, ci, cfg, halfspace, z_bounds, todo,
                         residual_covariance(out, cfg) if centred else None)
        moved = todo & np.all(np.isfinite(bc.better), axis=1)
        if rnd == cfg.basin.rounds:
            moved[:] = False          # the last round: no re-solve
        final = todo & ~moved
        if centred:
            go = final & np.all(np.isfinite(bc.centre), axis=1)
            ci[final] = np.where(go[final, None], bc.centre_ci[final], bc.ci[final])
            out = moved_to(out, np.where(go[:, None], bc.centre, out.lm.p), go)
        else:
            ci[final] = bc.ci[final]
        full |= final
        if not moved.any():
            break
        new = resolve(np.where(moved[:, None], bc.better, out.lm.p), moved)
        out = merge_rows(out, new, moved)
        ci2, cov2, st2 = assess(out)
        ci[moved], cov[moved], status[moved] = ci2[moved], cov2[moved], st2[moved]
        todo = moved & np.asarray(reliable(status, ci), bool)
    f = cfg.basin.light_step_factor
    rest = ~full & np.all(np.isfinite(ci), axis=1) & np.isin(status, RELIABLE_STATUSES)
    if f and rest.any():
        light = dataclasses.replace(cfg, basin=dataclasses.replace(
            cfg.basin, z_step_m=cfg.basin.z_step_m * f, range_offsets_m=(0.0,),
            along_step_m=cfg.basin.along_step_m * f, along_offsets_m=(0.0,)))
        if centred:
            bl = basin_check(out, cov, ci, light, halfspace, z_bounds, rest,
                             residual_covariance(out, cfg))
            go = rest & np.all(np.isfinite(bl.centre), axis=1)
            ci = np.where(go[:, None], bl.centre_ci, bl.ci)
            out = moved_to(out, np.where(go[:, None], bl.centre, out.lm.p), go)
        else:
            ci = basin_check(out, cov, ci, light, halfspace, z_bounds, rest).ci
    return out, ci, cov, status


def residual_covariance(out: SolveOutput, cfg: LocateConfig) -> np.ndarray:
    """(G, 3, 3) [m^2] the calibrated position covariance of ``out`` from its residuals
    alone (their level and correlation): without the priors for what no cost sees (pose,
    height, path shape, polarisation, coupling, path scale). With
    ``BasinConfig.centre_between_tracks`` the sandwich is scaled by the Birge ratio of the
    tracks (pooled per antenna height) where it exceeds 1
    (``relock.calibration_flat.between_track_ratio``): a cluster-robust variance, what the
    residuals themselves say about tracks that disagree more than their within-track errors
    allow (an antenna whose multipath pulls its track away); it is a statistic of the
    residuals, so it vanishes with them."""
    terms = dataclasses.replace(cfg.calibration, pose_sigma_m=0.0, height_sigma_m=0.0,
                                shape_sigma_m=0.0, polarisation="off", coupling_radius_m=0.0,
                                between_tracks=(cfg.calibration.between_tracks
                                                or cfg.basin.centre_between_tracks))
    return calibrated_ci_cov(out, cfg.floor_z_m, None, 0.0, terms, cfg.solver.backend)[1]


def moved_to(out: SolveOutput, p: np.ndarray, rows: np.ndarray) -> SolveOutput:
    """``out`` with the problems ``rows`` ((G,) bool) at positions p (G, 3) [m]: their
    segment offsets at their best there (the mean phase difference) and the cost
    re-evaluated; everything else (covariance, statuses) as it was."""
    if not np.any(rows):
        return out
    pr = out.probs
    G, S = pr.G, pr.pseg.size
    g = pr.pseg[pr.seg]
    pos = np.where(rows[:, None], p, out.lm.p)
    kd = pr.k * np.linalg.norm(pos[g] - pr.pos, axis=1)
    ns = np.maximum(np.bincount(pr.seg, minlength=S), 1)
    c_new = np.bincount(pr.seg, pr.y - kd, S) / ns
    r = kd + c_new[pr.seg] - pr.y
    c = np.where(rows[pr.pseg], c_new, out.lm.c)
    cost = np.where(rows, np.bincount(g, r * r, G), out.lm.cost)
    return dataclasses.replace(out, lm=dataclasses.replace(out.lm, p=pos, c=c, cost=cost))


def _profile(sub: ProblemSet, P: np.ndarray, offk: np.ndarray, Zc: np.ndarray,
             e1: np.ndarray, req: np.ndarray, floor_z_m: float | None, sc: SolverConfig
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The profile's solves: for every problem g of ``sub`` (n) and start j (K), the LM
    from P[g] + offk[j] e1[g] [m] with z fixed at Zc[j, g] [m], and whether its end point is
    plausible (``plausible`` with the side ``req`` (M,) requires and the floor). Returns
    cost (K, n) [rad^2], p (K, n, 3) [m], plausible (K, n) bool. Compiled
    (``relock.kernels.basin_profile``, no copies of the reads) or numpy (the reference: K
    stacked copies of the problems in one ``lm_solve``)."""
    K, n = Zc.shape
    if use_numba(sc.backend) and n:
        from relock.kernels import basin_profile

        cnt = np.bincount(sub.seg, minlength=sub.pseg.size).astype(np.int64)
        scnt = np.bincount(sub.pseg, minlength=n).astype(np.int64)
        proj = projection_methods(scnt > 0, scnt, sc.batch)
        fc, fu, fv, fw = (np.ascontiguousarray(f, np.float64)
                          for f in aperture_frames(sub.pseg, sub.seg, sub.pos, n, sc.backend))
        f8 = np.float64
        return basin_profile(
            np.ascontiguousarray(P, f8), np.ascontiguousarray(offk, f8),
            np.ascontiguousarray(Zc, f8), np.ascontiguousarray(e1, f8),
            np.ascontiguousarray(sub.pos, f8), np.ascontiguousarray(sub.bore, f8),
            np.ascontiguousarray(sub.k, f8), np.ascontiguousarray(sub.y, f8),
            _starts(cnt), cnt, _starts(scnt), scnt, fc, fu, fv, fw, ~proj, proj,
            np.ascontiguousarray(req, f8), 0.0 if floor_z_m is None else float(floor_z_m),
            floor_z_m is not None, IN_FRONT_MIN_SHARE, bool(sc.cylindrical), int(sc.max_iter),
            float(sc.xtol_m), float(sc.ftol), float(sc.mu0), float(sc.max_step_m),
            float(sc.batch.recentre_rad))
    p0 = np.repeat(P[None], K, axis=0) + offk[:, None, None] * e1[None]
    p0[..., 2] = Zc
    rp = replicate(sub, K)
    res = lm_solve(rp.pseg, rp.seg, rp.pos, rp.k, rp.y, p0.reshape(-1, 3), cfg=sc,
                   z_bounds=np.stack([Zc.ravel(), Zc.ravel()], axis=1), groups=rp.group)
    pl = plausible(rp, res.p, np.concatenate([req] * K), floor_z_m).reshape(K, n)
    return res.cost.reshape(K, n), res.p.reshape(K, n, 3), pl


def _starts(cnt: np.ndarray) -> np.ndarray:
    """First index of each run of a grouping with run lengths cnt (int64)."""
    return np.concatenate([[0], np.cumsum(cnt)[:-1]]).astype(np.int64)


def _decimated(probs: ProblemSet, max_reads: int) -> tuple[ProblemSet, np.ndarray]:
    """Every m-th read of each problem (m the least with at most ``max_reads`` reads, per
    problem: a problem's profile does not depend on the other problems), and m (G,)."""
    g = probs.pseg[probs.seg]
    cnt = np.bincount(g, minlength=probs.G)
    m = np.maximum(1, -(-cnt // max(max_reads, 1))).astype(np.int64)
    if not (m > 1).any():
        return probs, m
    start = np.concatenate([[0], np.cumsum(cnt)[:-1]])
    keep = (np.arange(g.size) - start[g]) % m[g] == 0
    return probs.select_reads(keep), m


def _safe_inv(C: np.ndarray) -> np.ndarray:
    """Inverses of (n, 3, 3) covariances; a zero row/column (a fixed coordinate) stays 0."""
    d = np.einsum("nii->ni", C)
    keep = d > 0
    Cs = np.where(keep[:, :, None] & keep[:, None, :], C, 0.0)
    Cs = Cs + np.where(keep, 0.0, 1.0)[:, :, None] * np.eye(3)[None]
    inv = np.linalg.inv(Cs)
    return np.where(keep[:, :, None] & keep[:, None, :], inv, 0.0)


def _range_direction(probs: ProblemSet, p: np.ndarray) -> np.ndarray:
    """(G, 3) horizontal unit vector from each problem's mean antenna position to p (G, 3)."""
    G = probs.G
    g = probs.pseg[probs.seg]
    cnt = np.maximum(np.bincount(g, minlength=G), 1)
    e = np.zeros((G, 3))
    for j in range(2):
        e[:, j] = p[:, j] - np.bincount(g, probs.pos[:, j], G) / cnt
    nrm = np.linalg.norm(e, axis=1, keepdims=True)
    return np.where(nrm > 1e-9, e / np.maximum(nrm, 1e-12), np.array([1.0, 0.0, 0.0]))
