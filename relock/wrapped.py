"""Tags whose reads are too far apart to unwrap, solved on the wrapped phase (a holographic,
multi-hypothesis search).

When the antenna moves more than lambda/4 between two reads of a track, the 2 pi count
between them is lost, unwrapping cuts the track into segments of one or two reads and the
least-squares fit has no range left ("sparse_reads", "too_few_reads"). The wrapped phase
still holds the information: with one unknown offset c_s per segment s (here a whole
(tag, antenna, frequency) track, cut only at heading sectors and long time gaps), the
von Mises log-likelihood of a tag position p is, up to constants,

    l(p) = kappa * sum_s max_c sum_{i in s} cos(theta_i - k_i |p - a_i| - c)
         = kappa * sum_s |sum_{i in s} exp(j (theta_i - k_i |p - a_i|))| = kappa * H(p),

the offset profiled out in closed form (its best value is the argument of the segment's
phasor sum). ``H`` is the coherent ("holographic") sum of the reads; it has one sharp peak
per alias of the sampled phase history, so it is searched, not descended:

1. a grid in each tag's aperture frame (along the path, across it, up), bounded by the
   antennas' read range in front of them (the side their boresights face), the floor and a
   known side of the antenna heights (``tag_side``) or a known tag height (``tag_z_m``);
   the step along the path is finer (the phase varies fastest with it);
2. the grid's local maxima, thinned to at least ``nms_m`` apart, best ``top_k`` refined by
   a Levenberg-Marquardt descent on the wrapped residuals r_i = wrap(k_i d_i + c_s -
   theta_i) with the offsets projected out (``wrapped_lm``);
3. distinct basins: two refined maxima are one basin when ``H`` does not dip between them
   (sampled on the segment joining them); the best basin is unique when the next one's
   wrapped cost F = sum r_i^2 exceeds the best's by ``min_deviance`` residual variances.
   Why that margin: if the truth were the other basin's point, with i.i.d. Gaussian phase
   errors of variance s^2 the cost difference F_alt - F_best = -(|D|^2 + 2 e.D) with D the
   difference of the two models' predictions: P(F_alt - F_best >= M) = Phi(-(|D|^2 + M) /
   (2 s |D|)) <= Phi(-sqrt(M) / s) for any D. M = 25 s^2 gives 2.9e-7 per alternative
   (and 0.6 % for errors correlated over 4 reads); ``tests/relock/test_wrapped.py``
   checks the false-unique rate by Monte Carlo;
4. the best point, the phase re-unwrapped to it (each read on the 2 pi branch nearest the
   model), is solved and assessed as any other joint row (``relock.fit.solve_problems``,
   the calibrated CI of ``relock.reliability.ci_and_cov``, the plausibility statuses).

Status "wrapped" (reliable when its CI is within the threshold) or "wrapped_ambiguous"
(another basin fits nearly as well: CI infinite, never reliable); other statuses as the
assessment gives them. Pure numpy; the grid is evaluated in float32 chunks.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from relock.config import LocateConfig, UnwrapConfig, WrappedConfig
from relock.fit import SolveOutput, solve_problems
from relock.io import ReadTable
from relock.joint import JointProblems, TagRows, joint_problems, mark_pulled
from relock.primitives import TWO_PI, nan_to_num, wrap_pi
from relock.problems import Prepared, ProblemSet
from relock.reliability import (
    NO_CI_STATUSES,
    RELIABLE_STATUSES,
    ci_and_cov,
    reliable_rows,
    status_of,
)
from relock.unwrap import Unwrapped, reunwrap_to_model, unwrap_tracks

__all__ = ["WrappedConfig", "WrappedSearch", "coherent_sum", "rescue_rows", "search",
           "wrapped_cost", "wrapped_lm"]

#: statuses of the rows this path may take over (reads too far apart to unwrap)
RESCUE_STATUSES = ("sparse_reads", "too_few_reads")


# --------------------------------------------------------------------------- primitives

def coherent_sum(pts: np.ndarray, pos: np.ndarray, k: np.ndarray, theta: np.ndarray,
                 seg: np.ndarray, n_seg: int) -> np.ndarray:
    """H (P,) at points pts (P, 3) [m]: sum over segments of |sum_i exp(j(theta_i - k_i
    |p - a_i|))| for reads at antenna positions pos (M, 3) [m], k (M,) [rad/m], wrapped
    phases theta (M,) [rad], segment seg (M,) in [0, n_seg). float32 arithmetic."""
    ind = np.zeros((pos.shape[0], n_seg), np.float32)
    ind[np.arange(pos.shape[0]), seg] = 1.0
    a = pos.astype(np.float32)
    kk = k.astype(np.float32)
    th = theta.astype(np.float32)
    out = np.empty(pts.shape[0], np.float64)
    chunk = max(1, int(4_000_000 // max(pos.shape[0], 1)))
    for s in range(0, pts.shape[0], chunk):
        p = pts[s:s + chunk].astype(np.float32)
        d2 = np.zeros((p.shape[0], a.shape[0]), np.float32)
        for j in range(3):
            dj = p[:, j:j + 1] - a[None, :, j]
            d2 += dj * dj
        ph = th[None, :] - kk[None, :] * np.sqrt(d2)
        re = np.cos(ph) @ ind
        im = np.sin(ph) @ ind
        out[s:s + chunk] = np.sqrt(re * re + im * im).sum(axis=1)
    return out


def _profiled(p: np.ndarray, q: np.ndarray, pos: np.ndarray, k: np.ndarray,
              theta: np.ndarray, sq: np.ndarray, n_sq: int
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Wrapped residuals r (M,) [rad] with each (candidate, segment) offset at its circular
    best, their Jacobian d r / d p (M, 3) [rad/m] and the distances d (M,) [m]; p (Q, 3)
    candidate positions, q (M,) candidate of each read, sq (M,) its (candidate, segment)."""
    diff = p[q] - pos
    d = np.maximum(np.sqrt(np.einsum("ij,ij->i", diff, diff)), 1e-9)
    ph = theta - k * d
    c = np.arctan2(np.bincount(sq, np.sin(ph), n_sq), np.bincount(sq, np.cos(ph), n_sq))
    r = wrap_pi(k * d + c[sq] - theta)
    return r, diff * (k / d)[:, None], d


def wrapped_cost(p: np.ndarray, q: np.ndarray, pos: np.ndarray, k: np.ndarray,
                 theta: np.ndarray, sq: np.ndarray, n_sq: int) -> np.ndarray:
    """(Q,) F = sum of squared wrapped residuals [rad^2] of each candidate p (Q, 3), offsets
    profiled (arguments as ``wrapped_lm``)."""
    r, _, _ = _profiled(p, q, pos, k, theta, sq, n_sq)
    return np.bincount(q, r * r, p.shape[0])


def wrapped_lm(p0: np.ndarray, q: np.ndarray, pos: np.ndarray, k: np.ndarray,
               theta: np.ndarray, sq: np.ndarray, n_sq: int,
               z_bounds: np.ndarray | None = None, max_iter: int = 30,
               xtol_m: float = 1e-5) -> tuple[np.ndarray, np.ndarray]:
    """Levenberg-Marquardt on the wrapped residuals, Q candidates at once: p0 (Q, 3) [m]
    starts; q (M,) candidate of each read (reads of a candidate need not be contiguous);
    pos (M, 3) [m], k (M,) [rad/m], theta (M,) wrapped phases [rad]; sq (M,) the read's
    (candidate, segment) offset id in [0, n_sq). Offsets are projected out (each at its
    circular best; the Jacobian centred per offset). ``z_bounds`` (Q, 2) [m] clips z (a
    zero-width bound fixes it). Returns (p (Q, 3), cost F (Q,) [rad^2])."""
    Q = p0.shape[0]
    p = np.array(p0, np.float64)
    zb = np.tile([-np.inf, np.inf], (Q, 1)) if z_bounds is None else np.asarray(z_bounds)
    fixz = np.isfinite(zb[:, 0]) & (zb[:, 0] == zb[:, 1])
    p[:, 2] = np.clip(p[:, 2], zb[:, 0], zb[:, 1])
    nsq = np.maximum(np.bincount(sq, minlength=n_sq), 1)
    mu = np.full(Q, 1e-3)
    r, J, _ = _profiled(p, q, pos, k, theta, sq, n_sq)
    F = np.bincount(q, r * r, Q)
    act = np.ones(Q, bool)
    eye = np.eye(3)
    for _ in range(max_iter):
        Jc = J - np.stack([np.bincount(sq, J[:, j], n_sq) / nsq for j in range(3)], 1)[sq]
        A = np.zeros((Q, 3, 3))
        for a in range(3):
            for b in range(a, 3):
                A[:, a, b] = A[:, b, a] = np.bincount(q, Jc[:, a] * Jc[:, b], Q)
        g = np.stack([np.bincount(q, Jc[:, j] * r, Q) for j in range(3)], 1)
        A[fixz, 2, :] = 0.0
        A[fixz, :, 2] = 0.0
        A[fixz, 2, 2] = 1.0
        g[fixz, 2] = 0.0
        dg = np.einsum("qii->qi", A)
        M = A + (mu[:, None] * np.maximum(dg, 1e-12))[:, :, None] * eye
        with np.errstate(invalid="ignore", divide="ignore"):
            step = -np.linalg.solve(M + 1e-12 * eye, g[..., None])[..., 0]
        n = np.linalg.norm(step, axis=1, keepdims=True)
        step = np.where(n > 0.05, step * 0.05 / np.maximum(n, 1e-300), step)   # trust 5 cm
        step[~act] = 0.0
        pt = p + step
        pt[:, 2] = np.clip(pt[:, 2], zb[:, 0], zb[:, 1])
        rt, Jt, _ = _profiled(pt, q, pos, k, theta, sq, n_sq)
        Ft = np.bincount(q, rt * rt, Q)
        better = (Ft < F) & act
        moved = np.linalg.norm(pt - p, axis=1)
        p[better] = pt[better]
        F[better] = Ft[better]
        rb = better[q]
        r = np.where(rb, rt, r)
        J = np.where(rb[:, None], Jt, J)
        mu = np.where(better, mu * 0.3, mu * 10.0)
        act &= ~((better & (moved < xtol_m)) | (mu > 1e8))
        if not act.any():
            break
    return p, F


# --------------------------------------------------------------------------- the search

@dataclass(frozen=True)
class WrappedSearch:
    """Per problem (G): the best basin's point, its cost, the next distinct basin's cost
    and the residual variance at the best point."""

    p: np.ndarray          # (G, 3) [m] best refined maximum (NaN: no grid)
    cost: np.ndarray       # (G,) wrapped cost F at p [rad^2]
    cost_alt: np.ndarray   # (G,) F of the best other basin (inf: none found) [rad^2]
    p_alt: np.ndarray      # (G, 3) [m] its point (NaN: none)
    sigma2: np.ndarray     # (G,) F / (reads - 3 - segments) [rad^2]
    deviance: np.ndarray   # (G,) (cost_alt - cost) / sigma2
    n_grid: np.ndarray     # (G,) grid points evaluated


def _frame(pos: np.ndarray, bore: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                      bool]:
    """Aperture frame of one tag's reads: centre (3,), horizontal unit along the path u,
    horizontal unit v across it towards the side the boresights face, and whether they
    face one side (else both sides are searched)."""
    c = pos.mean(axis=0)
    xy = pos[:, :2] - c[:2]
    if xy.shape[0] >= 2 and np.any(xy):
        _, _, vt = np.linalg.svd(xy, full_matrices=False)
        u2 = vt[0]
    else:
        u2 = np.array([1.0, 0.0])
    u = np.array([u2[0], u2[1], 0.0])
    v = np.array([-u2[1], u2[0], 0.0])
    bh = bore[:, :2] @ v[:2]
    if bh.mean() < 0:
        v = -v
        bh = -bh
    one_side = bool(np.mean(bh > 0) > 0.9)
    return c, u, v, one_side


def _grid(pos: np.ndarray, bore: np.ndarray, zlo: float, zhi: float, cfg: WrappedConfig
          ) -> tuple[np.ndarray, tuple[int, int, int], np.ndarray]:
    """Grid points (P, 3) [m] of one tag, its shape (nu, nv, nz) and steps (3,) [m]."""
    c, u, v, one = _frame(pos, bore)
    su = (pos - c) @ u
    sv = (pos - c) @ v
    u_lo, u_hi = su.min() - cfg.margin_m, su.max() + cfg.margin_m
    v_lo = (sv.min() + cfg.min_range_m) if one else (sv.min() - cfg.range_m)
    v_hi = sv.max() + cfg.range_m
    steps = np.array([cfg.step_along_m, cfg.step_across_m, cfg.step_across_m])
    span = np.array([u_hi - u_lo, v_hi - v_lo, max(zhi - zlo, 0.0)])
    n = np.floor(span / steps).astype(int) + 1
    if n.prod() > cfg.max_grid_points:          # coarser, the same proportions
        f = (n.prod() / cfg.max_grid_points) ** (1.0 / max(int((n > 1).sum()), 1))
        steps = steps * f
        n = np.floor(span / steps).astype(int) + 1
    gu = u_lo + steps[0] * np.arange(n[0])
    gv = v_lo + steps[1] * np.arange(n[1])
    gz = zlo + steps[2] * np.arange(n[2]) if zhi > zlo else np.array([zlo])
    n[2] = gz.size
    U, Vv, Z = np.meshgrid(gu, gv, gz, indexing="ij")
    pts = (c[None, :] + U.reshape(-1, 1) * u[None, :] + Vv.reshape(-1, 1) * v[None, :])
    pts[:, 2] = Z.ravel()
    return pts, (int(n[0]), int(n[1]), int(n[2])), steps


def _maxima(H: np.ndarray, shape: tuple[int, int, int], pts: np.ndarray, nms_m: float,
            top_k: int) -> np.ndarray:
    """Indices of the grid's local maxima (26-neighbourhood), best first, at least nms_m
    [m] apart, at most top_k + 1 (the last one unrefined: a bound on the rest)."""
    Hg = H.reshape(shape)
    mx = ndimage.maximum_filter(Hg, size=3, mode="nearest")
    idx = np.flatnonzero((Hg == mx).ravel())
    idx = idx[np.argsort(-H[idx], kind="stable")]
    keep: list[int] = []
    for i in idx:
        if all(np.linalg.norm(pts[i] - pts[j]) >= nms_m for j in keep):
            keep.append(int(i))
            if len(keep) > top_k:
                break
    return np.array(keep, np.int64)


def _same_basin(p1: np.ndarray, p2: np.ndarray, pos: np.ndarray, k: np.ndarray,
                theta: np.ndarray, seg: np.ndarray, n_seg: int, n_line: int = 9,
                dip: float = 0.05) -> bool:
    """H does not dip between p1 and p2 by more than ``dip`` of the lower end's value
    below it: one basin."""
    t = np.linspace(0.0, 1.0, n_line)
    line = p1[None, :] + t[:, None] * (p2 - p1)[None, :]
    h = coherent_sum(line, pos, k, theta, seg, n_seg)
    return bool(h.min() >= min(h[0], h[-1]) * (1.0 - dip))


def search(probs: ProblemSet, z_bounds: np.ndarray, cfg: WrappedConfig) -> WrappedSearch:
    """The grid search, refinement and basin comparison of every problem (module
    docstring). ``probs``: reads grouped by problem and segment (``relock.joint``'s
    layout); ``z_bounds`` (G, 2) [m] the z range the priors allow (+-inf: free)."""
    G = probs.G
    p_best = np.full((G, 3), np.nan)
    p_alt = np.full((G, 3), np.nan)
    cost = np.full(G, np.inf)
    cost_alt = np.full(G, np.inf)
    sigma2 = np.full(G, np.nan)
    n_grid = np.zeros(G, np.int64)
    g_of = probs.pseg[probs.seg]
    bounds = np.searchsorted(g_of, np.arange(G + 1))
    cands: list[np.ndarray] = []
    cand_g: list[np.ndarray] = []
    bound_h: dict[int, float] = {}
    info: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for g in range(G):
        a, b = bounds[g], bounds[g + 1]
        if b - a < 4:
            continue
        pos, k, th = probs.pos[a:b], probs.k[a:b], probs.phase_w[a:b]
        _, sl = np.unique(probs.seg[a:b], return_inverse=True)
        sl = sl.ravel()
        zlo, zhi = z_bounds[g]
        zlo = pos[:, 2].min() - cfg.z_margin_m if not np.isfinite(zlo) else zlo
        zhi = pos[:, 2].max() + cfg.z_margin_m if not np.isfinite(zhi) else zhi
        if zhi < zlo:
            continue
        pts, shape, _ = _grid(pos, probs.bore[a:b], float(zlo), float(zhi), cfg)
        H = coherent_sum(pts, pos, k, th, sl, int(sl.max()) + 1)
        n_grid[g] = pts.shape[0]
        mi = _maxima(H, shape, pts, cfg.nms_m, cfg.top_k)
        if mi.size > cfg.top_k:          # the best unrefined maximum left out: a bound
            bound_h[g] = float(H[mi[-1]])
            mi = mi[:-1]
        info[g] = (pts[mi], H[mi])
        cands.append(pts[mi])
        cand_g.append(np.full(mi.size, g))
    if not cands:
        return WrappedSearch(p_best, cost, cost_alt, p_alt, sigma2, np.full(G, np.nan),
                             n_grid)
    P0 = np.concatenate(cands)
    qg = np.concatenate(cand_g)
    # reads of each candidate (replicated per candidate of its problem)
    q_parts, r_parts = [], []
    for qi, g in enumerate(qg):
        rr = np.arange(bounds[g], bounds[g + 1])
        q_parts.append(np.full(rr.size, qi))
        r_parts.append(rr)
    q = np.concatenate(q_parts)
    ri = np.concatenate(r_parts)
    seg_local = probs.seg[ri]
    key = q.astype(np.int64) * (probs.pseg.size + 1) + seg_local
    _, sq = np.unique(key, return_inverse=True)
    sq = sq.ravel()
    n_sq = int(sq.max()) + 1
    P, F = wrapped_lm(P0, q, probs.pos[ri], probs.k[ri], probs.phase_w[ri], sq, n_sq,
                      z_bounds=z_bounds[qg], max_iter=cfg.max_iter)
    for g in info:
        sel = np.flatnonzero(qg == g)
        if sel.size == 0:
            continue
        a, b = bounds[g], bounds[g + 1]
        pos, k, th = probs.pos[a:b], probs.k[a:b], probs.phase_w[a:b]
        _, sl = np.unique(probs.seg[a:b], return_inverse=True)
        sl = sl.ravel()
        ns = int(sl.max()) + 1
        order = sel[np.argsort(F[sel], kind="stable")]
        best = order[0]
        p_best[g], cost[g] = P[best], F[best]
        dof = (b - a) - 3 - ns
        sigma2[g] = F[best] / dof if dof > 0 else np.nan
        for o in order[1:]:
            if np.linalg.norm(P[o] - P[best]) < cfg.same_point_m:
                continue
            if _same_basin(P[best], P[o], pos, k, th, sl, ns):
                continue
            cost_alt[g], p_alt[g] = F[o], P[o]
            break
        if g in bound_h:
            # the maxima not refined: at best their grid value plus the largest gain a
            # refinement gave here (the cost form of H: F ~ 2 (n - H))
            h0 = info[g][1]
            gain = np.max(2.0 * (b - a - h0) - F[sel])
            f_bound = 2.0 * ((b - a) - bound_h[g]) - max(float(gain), 0.0)
            if f_bound < cost_alt[g]:
                cost_alt[g] = max(f_bound, cost[g])
    with np.errstate(invalid="ignore", divide="ignore"):
        dev = (cost_alt - cost) / sigma2
    return WrappedSearch(p_best, cost, cost_alt, p_alt, sigma2, dev, n_grid)


# --------------------------------------------------------------------------- locate's hook

def wrapped_segments(table: ReadTable, pr: Prepared, cfg: LocateConfig
                     ) -> tuple[np.ndarray, np.ndarray, Unwrapped]:
    """Segments for the wrapped path: whole (tag, antenna, frequency) tracks, cut only where
    the heading enters another sector (``cfg.unwrap.turn_sector_deg``) or more than
    ``cfg.unwrap.max_gap_s`` passed; one-read segments dropped (they carry no phase
    difference). Returns (seg_pair (S,), seg_tag (S,), the ``relock.unwrap.Unwrapped``
    whose ``phase_u`` is meaningless: only the wrapped phase is used)."""
    nA = pr.ants.size
    _, ant_i = np.unique(table.antenna, return_inverse=True)
    pair = pr.tag_i * nA + ant_i.ravel()
    _, f_i = np.unique(table.freq_hz, return_inverse=True)
    fq = np.unique(table.freq_hz).size
    _, track = np.unique(pair * fq + f_i.ravel(), return_inverse=True)
    track = track.ravel()
    track_pair = np.zeros(int(track.max()) + 1 if track.size else 0, np.int64)
    track_pair[track] = pair
    ucfg = UnwrapConfig(gap_fraction=2.0, max_gap_s=cfg.unwrap.max_gap_s, outlier_passes=0,
                        pi_ambiguity="off", min_segment_reads=2,
                        turn_sector_deg=cfg.unwrap.turn_sector_deg)
    # antenna positions all 0: no cut for the distance moved (the point of this path)
    uw = unwrap_tracks(track, table.t_s, table.phase_rad, table.freq_hz,
                       np.zeros((len(table), 3)), ucfg, boresight=table.boresight)
    seg_pair = track_pair[uw.seg_track]
    return seg_pair, seg_pair // nA, uw


def rescue_rows(cfg: LocateConfig, table: ReadTable, pr: Prepared, fused: TagRows,
                thr: float, ci_method: str = "calibrated") -> TagRows:
    """``fused`` (one row per tag of ``pr``) with the rows whose status is one of
    ``RESCUE_STATUSES`` solved on the wrapped phase where that gives a solution (module
    docstring), their CI by ``ci_method`` ("calibrated" or the plain "paper"); other rows
    unchanged."""
    wc = cfg.wrapped
    nT = pr.tags.size
    cand = np.isin(np.asarray(fused.status, str), RESCUE_STATUSES)
    if not cand.any():
        return fused
    seg_pair, seg_tag, uw = wrapped_segments(table, pr, cfg)
    jp = joint_problems(uw, table, seg_tag, nT, cfg, max(wc.min_reads, cfg.min_reads),
                        seg_good=~pr.bad_pair[seg_pair], candidates=cand)
    G = jp.probs.G
    if G == 0:
        return fused
    dof = (np.bincount(jp.probs.pseg[jp.probs.seg], minlength=G) - 3
           - np.bincount(jp.probs.pseg, minlength=G))
    ok = dof >= wc.min_dof
    if not ok.all():
        jp = _subset(jp, ok)
        G = jp.probs.G
        if G == 0:
            return fused
    sr = search(jp.probs, jp.z_bounds, wc)
    found = np.all(np.isfinite(sr.p), axis=1)
    # the phases on the 2 pi branch nearest the best point; then the usual joint solve
    probs = jp.probs
    g = probs.pseg[probs.seg]
    p0 = nan_to_num(sr.p)
    d = np.linalg.norm(p0[g] - probs.pos, axis=1)
    ph = probs.phase_w - probs.k * d
    S = probs.pseg.size
    c = np.arctan2(np.bincount(probs.seg, np.sin(ph), S), np.bincount(probs.seg, np.cos(ph), S))
    pred = probs.k * d + c[probs.seg]
    y = reunwrap_to_model(probs.phase_w, pred, probs.flip)
    probs = dataclasses.replace(probs, y=y)
    out = solve_problems(probs, cfg.solver, p_init=np.where(found[:, None], sr.p, np.nan),
                         halfspace=jp.halfspace, z_bounds=jp.z_bounds)
    out, ci, status = _assess(out, cfg, jp, ci_method)
    # the final solve must stay in the best basin (it re-unwraps and trims)
    moved = np.linalg.norm(out.lm.p - p0, axis=1) > wc.same_point_m
    unique = (sr.deviance >= wc.min_deviance) & ~moved & found
    reliable_st = np.isin(status, RELIABLE_STATUSES)
    status = np.where(reliable_st, np.where(unique, "wrapped", "wrapped_ambiguous"), status)
    ci = np.where((status == "wrapped_ambiguous")[:, None], np.inf, ci)
    take = found & out.lm.converged
    return _merge(fused, jp.tags[take], out, ci, status, take, thr)


def _subset(jp: JointProblems, keep: np.ndarray) -> JointProblems:
    """The problems ``keep`` (G,) of a JointProblems (reads, segments renumbered)."""
    pr = jp.probs
    new_g = np.cumsum(keep) - 1
    rk = keep[pr.pseg[pr.seg]]
    sk = keep[pr.pseg]
    used, seg = np.unique(pr.seg[rk], return_inverse=True)
    probs = ProblemSet(pseg=new_g[pr.pseg[used]], seg=seg.ravel().astype(np.int64),
                       pos=pr.pos[rk], bore=pr.bore[rk], k=pr.k[rk], y=pr.y[rk],
                       phase_w=pr.phase_w[rk], flip=pr.flip[rk], t_s=pr.t_s[rk],
                       G=int(keep.sum()), group=None if pr.group is None else pr.group[keep])
    assert sk.sum() == used.size
    return JointProblems(probs=probs, tags=jp.tags[keep], halfspace=jp.halfspace[keep],
                         z_bounds=jp.z_bounds[keep])


def _assess(out: SolveOutput, cfg: LocateConfig, jp: JointProblems, ci_method: str
            ) -> tuple[SolveOutput, np.ndarray, np.ndarray]:
    """CI95 (G, 3) [m] and status (G,) of the wrapped rows' final solve, as a joint row's
    (no "sparse_reads": that is what this path solves)."""
    c2 = dataclasses.replace(cfg, min_segment_median_reads=0)
    ci, cov = ci_and_cov(out, c2, ci_method)
    status = status_of(out, c2)
    if ci_method == "calibrated":
        status = mark_pulled(status, out, cov, c2, jp.z_bounds)
    return out, ci, np.asarray(status, dtype=object)


def _merge(fused: TagRows, tags: np.ndarray, out: SolveOutput, ci: np.ndarray,
           status: np.ndarray, take: np.ndarray, thr: float) -> TagRows:
    x = fused.x.copy()
    cit = fused.ci.copy()
    st = np.array(fused.status, dtype=object)
    nr = np.array(fused.n_reads)
    rms = fused.rms.copy()
    off = fused.offset.copy()
    x[tags] = out.lm.p[take]
    cit[tags] = ci[take]
    st[tags] = status[take]
    nr[tags] = out.n_reads[take]
    rms[tags] = np.sqrt(out.lm.cost / np.maximum(out.n_reads, 1))[take]
    seg_first = np.searchsorted(out.probs.pseg, np.arange(out.probs.G))
    off[tags] = np.mod(out.lm.c[np.minimum(seg_first, out.lm.c.size - 1)], TWO_PI)[take]
    cit[np.isin(st, NO_CI_STATUSES)] = np.inf
    return TagRows(x=x, ci=cit, offset=off, n_reads=nr, rms=rms,
                   reliable=reliable_rows(st, cit, thr), status=st)
