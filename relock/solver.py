"""Batched Levenberg-Marquardt for the unwrapped phase model, all problems at once.

A *problem* g has one position p_g (3,) and S_g segment offsets c_s; each read i belongs to
one segment s(i) of one problem g(i):

    r_i = k_i * |p_g - a_i| + c_s - y_i            [rad]

The normal equations are reduced by the Schur complement over the offsets (their block is
diagonal), so each LM step solves one 3x3 system per problem; all sums are ``np.bincount``
over reads, with no Python loop over problems. Least-squares and covariance follow
"Trajectory Planning of a Moving Robot Empowers 3D Localization of RFID Tags with a Single
Antenna" (eqs. 5, 8, 10): C = sigma^2 (J^T J)^-1, sigma^2 = sum r^2 / (N - P).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from relock.unwrap import wrap_pi


@dataclass(frozen=True)
class SolverConfig:
    """Solver parameters (defaults in code)."""

    max_iter: int = 60
    xtol_m: float = 1e-6           # converged when the accepted step is below this [m]
    ftol: float = 1e-10            # ... or the relative cost decrease is below this
    mu0: float = 1e-3              # initial Marquardt damping
    max_step_m: float = 0.5        # longest position step per iteration [m]
    cond_rtol: float = 1e-10       # eig_min / eig_max of the reduced J^T J below: singular
    init_range_m: float = 1.5      # initial point: this far along the mean boresight [m]
    init_min_height_m: float = 0.3 # initial point at least this far from the antenna height
    horizontal_tol_deg: float = 5.0  # |boresight elevation| below this: horizontal
    horizontal_side: str | None = None  # horizontal boresight: "above"/"below" if known;
    #                                     None: assume "above" and flag "z_side_assumed"
    outlier_k: float = 5.0         # post-fit trim: |r| > k * robust sigma ...
    outlier_floor_rad: float = 0.05  # ... and > this [rad]
    refine: bool = True            # re-unwrap against the model and trim outliers, re-solve
    cylindrical: bool = True       # LM steps in cylindrical coordinates about the aperture

    def __post_init__(self) -> None:
        if self.horizontal_side not in (None, "above", "below"):
            raise ValueError(f"SolverConfig.horizontal_side={self.horizontal_side!r}; "
                             "allowed: None, 'above', 'below'")
        if self.max_iter < 1 or self.init_range_m <= 0 or not 0 < self.cond_rtol < 1:
            raise ValueError("SolverConfig: max_iter >= 1, init_range_m > 0, 0 < cond_rtol < 1")


@dataclass(frozen=True)
class LMResult:
    """Result of ``lm_solve``: G problems, S segments."""

    p: np.ndarray          # (G, 3) positions [m]
    c: np.ndarray          # (S,) offsets [rad] (unwrapped-domain, not wrapped)
    cost: np.ndarray       # (G,) sum of squared residuals [rad^2]
    converged: np.ndarray  # (G,) bool
    n_iter: int


def _sums(g: np.ndarray, seg: np.ndarray, G: int, S: int, J: np.ndarray, r: np.ndarray):
    """Normal-equation pieces: A (G,6) upper triangle xx,xy,xz,yy,yz,zz; gp (G,3);
    B (S,3); gc (S,); cost (G,)."""
    jx, jy, jz = J[:, 0], J[:, 1], J[:, 2]
    A = np.stack([np.bincount(g, w, G) for w in
                  (jx * jx, jx * jy, jx * jz, jy * jy, jy * jz, jz * jz)], axis=1)
    gp = np.stack([np.bincount(g, jx * r, G), np.bincount(g, jy * r, G),
                   np.bincount(g, jz * r, G)], axis=1)
    B = np.stack([np.bincount(seg, jx, S), np.bincount(seg, jy, S),
                  np.bincount(seg, jz, S)], axis=1)
    gc = np.bincount(seg, r, S)
    cost = np.bincount(g, r * r, G)
    return A, gp, B, gc, cost


def _eval(p: np.ndarray, c: np.ndarray, g: np.ndarray, seg: np.ndarray, pos: np.ndarray,
          k: np.ndarray, y: np.ndarray):
    diff = p[g] - pos                      # (M, 3)
    d = np.sqrt(np.einsum("ij,ij->i", diff, diff))
    d = np.maximum(d, 1e-12)
    r = k * d + c[seg] - y                 # (M,)
    J = diff * (k / d)[:, None]            # (M, 3) d r / d p
    return r, J


def _resid(p: np.ndarray, c: np.ndarray, g: np.ndarray, seg: np.ndarray, pos: np.ndarray,
           k: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Residuals (M,) only (no Jacobian) [rad]."""
    diff = p[g] - pos
    return k * np.maximum(np.sqrt(np.einsum("ij,ij->i", diff, diff)), 1e-12) + c[seg] - y


def _reduced(A6: np.ndarray, B: np.ndarray, Dn: np.ndarray, pseg: np.ndarray, G: int,
             damp: np.ndarray | None = None) -> np.ndarray:
    """Schur complement (G,3,3): A(+damping) - sum_s B_s B_s^T / D_s."""
    Sm = np.empty((G, 3, 3))
    idx = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
    bb = [B[:, i] * B[:, j] / Dn for i, j in idx]
    for q, (i, j) in enumerate(idx):
        v = A6[:, q] - np.bincount(pseg, bb[q], G)
        if damp is not None and i == j:
            v = v + damp * A6[:, q]
        Sm[:, i, j] = v
        Sm[:, j, i] = v
    return Sm


def _solve3(Sm: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Batched 3x3 solve by the adjugate; zero step where the matrix is singular."""
    a, b, c = Sm[:, 0, 0], Sm[:, 0, 1], Sm[:, 0, 2]
    e, f, i = Sm[:, 1, 1], Sm[:, 1, 2], Sm[:, 2, 2]
    c00 = e * i - f * f
    c01 = c * f - b * i
    c02 = b * f - c * e
    c11 = a * i - c * c
    c12 = b * c - a * f
    c22 = a * e - b * b
    det = a * c00 + b * c01 + c * c02
    scale = np.maximum(np.abs(a * e * i), 1e-300)
    ok = np.abs(det) > 1e-14 * scale
    inv_det = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    x0 = c00 * rhs[:, 0] + c01 * rhs[:, 1] + c02 * rhs[:, 2]
    x1 = c01 * rhs[:, 0] + c11 * rhs[:, 1] + c12 * rhs[:, 2]
    x2 = c02 * rhs[:, 0] + c12 * rhs[:, 1] + c22 * rhs[:, 2]
    return np.stack([x0, x1, x2], axis=1) * inv_det[:, None]




class _Block:
    """Compact, contiguous arrays of a subset of problems for the LM inner loop."""

    def __init__(self, gids: np.ndarray, pseg: np.ndarray, seg: np.ndarray, pos_t: np.ndarray,
                 k: np.ndarray, y: np.ndarray, seg_start: np.ndarray, seg_cnt: np.ndarray,
                 prob_sstart: np.ndarray, prob_scnt: np.ndarray):
        self.gids = gids                                     # (g,) global problem ids
        ns = prob_scnt[gids]
        self.sids = _ranges(prob_sstart[gids], ns)            # (s,) global segment ids
        nr = seg_cnt[self.sids]
        self.rids = _ranges(seg_start[self.sids], nr)         # (m,) global read ids
        self.seg_cnt = nr.astype(np.float64)                  # reads per local segment
        self.seg_cnt_i = nr
        self.seg_start = np.concatenate([[0], np.cumsum(nr)[:-1]]).astype(np.intp)
        self.prob_scnt = ns
        self.prob_sstart = np.concatenate([[0], np.cumsum(ns)[:-1]]).astype(np.intp)
        self.prob_rcnt = np.add.reduceat(nr, self.prob_sstart) if ns.size else nr[:0]
        self.lp = np.repeat(np.arange(gids.size), ns)          # (s,) local problem of segment
        if self.rids.size == k.size:                           # every read: views, no gather
            self.Xt, self.k, self.y = pos_t, k, y
        else:
            self.Xt = pos_t[:, self.rids]
            self.k = k[self.rids]
            self.y = y[self.rids]
        m = self.rids.size
        self.W = np.empty((14, m))
        self.D = np.empty((3, m))
        self.d = np.empty(m)
        self.tmp = np.empty(m)

    def sums(self, pt: np.ndarray, c: np.ndarray):
        """At local positions pt (3, g) and offsets c (s,): A (6, g), gp (3, g), B (3, s),
        gc (s,), cost (g,)."""
        W, D, d, tmp = self.W, self.D, self.d, self.tmp
        np.subtract(np.repeat(pt, self.prob_rcnt, axis=1), self.Xt, out=D)
        np.multiply(D[0], D[0], out=d)
        np.multiply(D[1], D[1], out=tmp)
        d += tmp
        np.multiply(D[2], D[2], out=tmp)
        d += tmp
        np.sqrt(d, out=d)
        np.maximum(d, 1e-12, out=d)
        r = W[12]                                              # residuals, in place
        np.multiply(self.k, d, out=r)
        r += np.repeat(c, self.seg_cnt_i)
        r -= self.y
        np.divide(self.k, d, out=tmp)
        J = W[9:12]
        np.multiply(D, tmp, out=J)
        np.multiply(J[0], J[0], out=W[0])
        np.multiply(J[0], J[1], out=W[1])
        np.multiply(J[0], J[2], out=W[2])
        np.multiply(J[1], J[1], out=W[3])
        np.multiply(J[1], J[2], out=W[4])
        np.multiply(J[2], J[2], out=W[5])
        np.multiply(J, r, out=W[6:9])
        np.multiply(r, r, out=W[13])
        Ss = np.add.reduceat(W, self.seg_start, axis=1)        # (14, s)
        Sg = np.add.reduceat(Ss[[0, 1, 2, 3, 4, 5, 6, 7, 8, 13]], self.prob_sstart, axis=1)
        return Sg[:6], Sg[6:9], Ss[9:12], Ss[12], Sg[9]


def _ranges(start: np.ndarray, cnt: np.ndarray) -> np.ndarray:
    """Concatenation of arange(start_i, start_i + cnt_i)."""
    tot = int(cnt.sum())
    if tot == 0:
        return np.zeros(0, np.intp)
    off = np.repeat(start - np.concatenate([[0], np.cumsum(cnt)[:-1]]), cnt)
    return (np.arange(tot) + off).astype(np.intp)


def _check_contiguous(pseg: np.ndarray, seg: np.ndarray, G: int) -> None:
    S = pseg.shape[0]
    if seg.size and (np.any(np.diff(seg) < 0) or np.any(np.diff(pseg) < 0)):
        raise ValueError("lm_solve: reads must be sorted by segment and segments by problem")
    if seg.size and (seg[0] < 0 or seg[-1] >= S) or (S and (pseg[0] < 0 or pseg[-1] >= G)):
        raise ValueError("lm_solve: segment or problem id out of range")
    if S and np.bincount(seg, minlength=S).min() == 0:
        raise ValueError("lm_solve: every segment needs at least one read")


def lm_solve(pseg: np.ndarray, seg: np.ndarray, pos: np.ndarray, k: np.ndarray, y: np.ndarray,
             p0: np.ndarray, c0: np.ndarray | None = None,
             cfg: SolverConfig | None = None, active: np.ndarray | None = None,
             frames: tuple[np.ndarray, ...] | None = None,
             z_bounds: np.ndarray | None = None) -> LMResult:
    """Batched LM over G problems.

    pseg (S,) problem of each segment (non-decreasing); seg (M,) segment of each read
    (non-decreasing, every segment non-empty); pos (M,3) antenna positions [m]; k (M,)
    4*pi/lambda [rad/m]; y (M,) unwrapped phases [rad]; p0 (G,3) initial positions; c0 (S,)
    initial offsets (default: best for p0). ``active`` (G,) bool restricts the problems that
    are iterated (others stay at p0). Converged problems drop out of the loop (the working
    set is compacted when it halves). ``frames``: ``aperture_frames(...)`` to reuse.
    ``z_bounds`` (G, 2) [m]: box constraint lo <= z <= hi per problem (projected steps;
    +-inf = free), e.g. the half-space a known antenna side and the floor allow.
    """
    cfg = cfg or SolverConfig()
    pseg = np.asarray(pseg, np.int64)
    seg = np.asarray(seg, np.int64)
    G, S = p0.shape[0], pseg.shape[0]
    _check_contiguous(pseg, seg, G)
    seg_cnt = np.bincount(seg, minlength=S)
    seg_start = np.concatenate([[0], np.cumsum(seg_cnt)[:-1]]).astype(np.intp)
    prob_scnt = np.bincount(pseg, minlength=G)
    prob_sstart = np.concatenate([[0], np.cumsum(prob_scnt)[:-1]]).astype(np.intp)
    pos_t = np.ascontiguousarray(np.asarray(pos, np.float64).T)
    k = np.asarray(k, np.float64)
    y = np.asarray(y, np.float64)
    p_acc = np.array(p0, dtype=np.float64)
    if c0 is None:
        rep = np.repeat(p_acc.T, np.bincount(pseg[seg], minlength=G), axis=1) - pos_t
        d0 = np.sqrt(np.einsum("ij,ij->j", rep, rep))
        c_acc = np.bincount(seg, y - k * d0, S) / np.maximum(seg_cnt, 1)
    else:
        c_acc = np.array(c0, dtype=np.float64)
    cost_acc = np.full(G, np.inf)
    converged = np.zeros(G, bool)
    run = np.ones(G, bool) if active is None else np.asarray(active, bool)
    run = run & (prob_scnt > 0)
    # state carried across working-set compactions
    mu_g = np.full(G, cfg.mu0)
    nu_g = np.full(G, 2.0)
    rad_g = np.full(G, cfg.max_step_m)   # trust radius [m], from the gain ratio
    pred_g = np.zeros(G)                 # predicted cost decrease of the pending step
    A_g = np.zeros((6, G))
    gp_g = np.zeros((3, G))
    B_g = np.zeros((3, S))
    gc_g = np.zeros(S)
    pt_g = p_acc.T.copy()
    ct_g = c_acc.copy()
    fc, fu, fv, fw = frames if frames is not None else aperture_frames(pseg, seg, pos, G)
    zb = None if z_bounds is None else np.asarray(z_bounds, np.float64)
    if zb is not None:
        p_acc[:, 2] = np.clip(p_acc[:, 2], zb[:, 0], zb[:, 1])
        pt_g = p_acc.T.copy()
    gids = np.flatnonzero(run)
    it = 0
    while gids.size and it < cfg.max_iter:
        blk = _Block(gids, pseg, seg, pos_t, k, y, seg_start, seg_cnt, prob_sstart, prob_scnt)
        sids = blk.sids
        pa, ca, costa = p_acc[gids].T.copy(), c_acc[sids].copy(), cost_acc[gids].copy()
        mu, nu, rad = mu_g[gids], nu_g[gids], rad_g[gids]
        A, gp, B, gc = A_g[:, gids], gp_g[:, gids], B_g[:, sids], gc_g[sids]
        pt, ct = pt_g[:, gids], ct_g[sids]
        pred = pred_g[gids]
        conv = np.zeros(gids.size, bool)
        n0 = gids.size
        while it < cfg.max_iter:
            it += 1
            A_t, gp_t, B_t, gc_t, cost_t = blk.sums(pt, ct)
            better = ~conv & (cost_t < costa)
            worse = ~conv & ~better
            step = np.sqrt(((pt - pa) ** 2).sum(axis=0))
            with np.errstate(invalid="ignore"):
                rel = (costa - cost_t) / np.maximum(costa, 1e-300)
            newly = better & np.isfinite(costa) & ((step < cfg.xtol_m) | (rel < cfg.ftol))
            newly |= worse & ((step < cfg.xtol_m) | (-rel <= 1e-12) | (mu > 1e10))
            bs = better[blk.lp]
            costa_old = costa.copy()
            pa[:, better] = pt[:, better]
            ca[bs] = ct[bs]
            costa[better] = cost_t[better]
            A[:, better], gp[:, better] = A_t[:, better], gp_t[:, better]
            B[:, bs], gc[bs] = B_t[:, bs], gc_t[bs]
            mu = np.where(better, np.maximum(mu / 3.0, 1e-12), np.where(worse, mu * nu, mu))
            nu = np.where(better, 2.0, np.where(worse, nu * 2.0, nu))
            # trust radius from the gain ratio (actual / predicted decrease)
            with np.errstate(invalid="ignore", divide="ignore"):
                rho = np.where(pred > 0, (costa_old - cost_t) / pred, -1.0)
            rho = np.where(np.isfinite(costa_old) & ~conv, rho, 0.5)   # first look: keep
            rad = np.where(rho < 0.25, 0.5 * np.maximum(step, 1e-9),
                           np.where(rho > 0.75, np.minimum(cfg.max_step_m,
                                                           np.maximum(rad, 2.0 * step)), rad))
            # LM step from the accepted state, offsets eliminated (Schur complement);
            # Marquardt damping on the diagonal of the reduced 3x3 matrix, so the weak
            # directions of the position are not slowed down by the offsets' share of A.
            # The step is taken in cylindrical coordinates (x along, r, phi around) about
            # the problem's aperture axis: the valley of a nearly straight aperture is a
            # circle about that axis, straight in these coordinates (no crawling along it).
            Dd = blk.seg_cnt
            BB = np.stack([B[0] * B[0], B[0] * B[1], B[0] * B[2], B[1] * B[1], B[1] * B[2],
                           B[2] * B[2], B[0] * gc, B[1] * gc, B[2] * gc]) / Dd
            R = np.add.reduceat(BB, blk.prob_sstart, axis=1)          # (9, g)
            Sp = A[:6] - R[:6]                                        # (6, g) reduced J^T J
            gr = gp - R[6:9]                                          # (3, g) reduced grad
            U, V, W = fu[:, gids], fv[:, gids], fw[:, gids]
            dd = pa - fc[:, gids]
            x_ax = (dd * U).sum(0)
            sv, sw = (dd * V).sum(0), (dd * W).sum(0)
            rr = np.maximum(np.hypot(sv, sw), 1e-3)
            cph, sph = sv / rr, sw / rr
            if not cfg.cylindrical:
                cols = [np.array([1.0, 0, 0])[:, None] + 0 * U,
                        np.array([0, 1.0, 0])[:, None] + 0 * U,
                        np.array([0, 0, 1.0])[:, None] + 0 * U]
            else:
                cols = [U, cph * V + sph * W, rr * (cph * W - sph * V)]
            SM = [np.stack([Sp[0] * m[0] + Sp[1] * m[1] + Sp[2] * m[2],
                            Sp[1] * m[0] + Sp[3] * m[1] + Sp[4] * m[2],
                            Sp[2] * m[0] + Sp[4] * m[1] + Sp[5] * m[2]]) for m in cols]
            q = [[(cols[i] * SM[j]).sum(0) for j in range(3)] for i in range(3)]
            gq = np.stack([(m * gr).sum(0) for m in cols])
            damp = 1.0 + mu
            dq = _solve3_soa(q[0][0] * damp, q[0][1], q[0][2], q[1][1] * damp, q[1][2],
                             q[2][2] * damp, -gq)
            dp = cols[0] * dq[0] + cols[1] * dq[1] + cols[2] * dq[2]   # linear displacement
            nrm = np.sqrt((dp * dp).sum(axis=0))
            scale = np.minimum(1.0, rad / np.maximum(nrm, 1e-300))   # trust radius
            dq *= scale
            dp *= scale
            # predicted decrease of the linearised (undamped, reduced) model
            qd = np.stack([q[i][0] * dq[0] + q[i][1] * dq[1] + q[i][2] * dq[2]
                           for i in range(3)])
            pred = -(2.0 * (gq * dq).sum(axis=0) + (dq * qd).sum(axis=0))
            if cfg.cylindrical:
                r1 = np.maximum(rr + dq[1], 1e-3)
                ph1 = np.arctan2(sph, cph) + dq[2]
                p_new = fc[:, gids] + (x_ax + dq[0]) * U + r1 * (np.cos(ph1) * V
                                                                  + np.sin(ph1) * W)
            else:
                p_new = pa + dp
            if zb is not None:
                # active bound (at it and pushed out): Cartesian LM step in x, y only
                lo_b, hi_b = zb[gids, 0], zb[gids, 1]
                act = (((pa[2] <= lo_b) & (p_new[2] < lo_b))
                       | ((pa[2] >= hi_b) & (p_new[2] > hi_b)))
                if act.any():
                    a2, b2, e2 = Sp[0] * damp, Sp[1], Sp[3] * damp
                    det2 = a2 * e2 - b2 * b2
                    ok2 = act & (np.abs(det2) > 1e-300)
                    inv2 = np.where(ok2, 1.0 / np.where(ok2, det2, 1.0), 0.0)
                    dx = -(e2 * gr[0] - b2 * gr[1]) * inv2
                    dy = -(a2 * gr[1] - b2 * gr[0]) * inv2
                    n2 = np.hypot(dx, dy)
                    sc2 = np.minimum(1.0, rad / np.maximum(n2, 1e-300))
                    dx, dy = dx * sc2, dy * sc2
                    p_new = np.where(act, pa + np.stack([dx, dy, 0.0 * dx]), p_new)
                    pred = np.where(act, -(2.0 * (gr[0] * dx + gr[1] * dy)
                                           + Sp[0] * dx * dx + 2.0 * Sp[1] * dx * dy
                                           + Sp[3] * dy * dy), pred)
                p_new[2] = np.clip(p_new[2], lo_b, hi_b)
                dp = p_new - pa
                nrm = np.minimum(nrm, np.sqrt((dp * dp).sum(axis=0)))  # projected step
            # a just-accepted point whose next step is negligible is converged
            newly |= better & np.isfinite(cost_t) & (nrm < cfg.xtol_m)
            conv |= newly
            dc = -(gc + (B * np.repeat(dp, blk.prob_scnt, axis=1)).sum(axis=0)) / Dd
            pt = np.where(conv, pa, p_new)
            ct = np.where(conv[blk.lp], ca, ca + dc)
            if conv.all() or (conv.sum() * 2 > n0 and n0 > 64):
                break
        # write back
        p_acc[gids], c_acc[sids], cost_acc[gids] = pa.T, ca, costa
        mu_g[gids], nu_g[gids], rad_g[gids], pred_g[gids] = mu, nu, rad, pred
        A_g[:, gids], gp_g[:, gids], B_g[:, sids], gc_g[sids] = A, gp, B, gc
        pt_g[:, gids], ct_g[sids] = pt, ct
        converged[gids] = conv
        gids = gids[~conv]
    return LMResult(p=p_acc, c=c_acc, cost=np.where(np.isfinite(cost_acc), cost_acc, np.nan),
                    converged=converged | ~run, n_iter=it)


def aperture_frames(pseg: np.ndarray, seg: np.ndarray, pos: np.ndarray, G: int):
    """Per problem: centre (3, G) and orthonormal axes u (principal direction of the antenna
    positions), v (horizontal, perpendicular to u), w = u x v, each (3, G).

    Moments by one ``np.add.reduceat`` over the reads (grouped by problem, as ``lm_solve``
    requires); the covariance is taken about a per-problem reference read, so large
    coordinates cost no precision."""
    g = pseg[seg]
    n = np.bincount(g, minlength=G)
    nn = np.maximum(n, 1).astype(np.float64)
    X = np.ascontiguousarray(np.asarray(pos, np.float64).T)              # (3, M)
    S = np.zeros((9, G))
    if g.size:
        if np.any(np.diff(g) < 0):
            raise ValueError("aperture_frames: reads must be grouped by problem")
        has = n > 0
        start = np.concatenate([[0], np.cumsum(n)[:-1]])[has]
        ref = np.zeros((3, G))
        ref[:, has] = X[:, start]
        Xc = X - ref[:, g]
        P = np.stack([Xc[0], Xc[1], Xc[2], Xc[0] * Xc[0], Xc[0] * Xc[1], Xc[0] * Xc[2],
                      Xc[1] * Xc[1], Xc[1] * Xc[2], Xc[2] * Xc[2]])
        S[:, has] = np.add.reduceat(P, start, axis=1)
    else:
        ref = np.zeros((3, G))
    m = S[:3] / nn
    C = np.empty((G, 3, 3))
    q = 3
    for i in range(3):
        for j in range(i, 3):
            C[:, i, j] = C[:, j, i] = S[q] / nn - m[i] * m[j]
            q += 1
    c = ref + m
    _, vec = np.linalg.eigh(C)
    u = vec[:, :, 2]                                                          # (G, 3)
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(z, u)
    nv = np.linalg.norm(v, axis=1, keepdims=True)
    v = np.where(nv > 1e-6, v / np.maximum(nv, 1e-12), np.array([0.0, 1.0, 0.0]))
    w = np.cross(u, v)
    return c, u.T.copy(), v.T.copy(), w.T.copy()


def _solve3_soa(a, b, c, e, f, i, rhs):
    """Solve symmetric [[a,b,c],[b,e,f],[c,f,i]] x = rhs (3, g) by the adjugate; 0 if singular."""
    c00 = e * i - f * f
    c01 = c * f - b * i
    c02 = b * f - c * e
    c11 = a * i - c * c
    c12 = b * c - a * f
    c22 = a * e - b * b
    det = a * c00 + b * c01 + c * c02
    scale = np.maximum(np.abs(a * e * i), 1e-300)
    ok = np.abs(det) > 1e-14 * scale
    inv_det = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    x0 = c00 * rhs[0] + c01 * rhs[1] + c02 * rhs[2]
    x1 = c01 * rhs[0] + c11 * rhs[1] + c12 * rhs[2]
    x2 = c02 * rhs[0] + c12 * rhs[1] + c22 * rhs[2]
    return np.stack([x0, x1, x2]) * inv_det


@dataclass(frozen=True)
class Covariance:
    """Gauss-Newton covariance C = sigma^2 (J^T J)^-1 per problem, in blocks."""

    sigma2: np.ndarray     # (G,) residual variance [rad^2], N - P degrees of freedom
    dof: np.ndarray        # (G,) int N - P
    cov_p: np.ndarray      # (G, 3, 3) position block [m^2]; inf where singular
    var_c: np.ndarray      # (S,) offset variances [rad^2]
    cov_pc: np.ndarray     # (S, 3) cross-covariance of p_g(s) and c_s [m rad]
    singular: np.ndarray   # (G,) bool: reduced J^T J rank-deficient / ill-conditioned
    eig_ratio: np.ndarray  # (G,) eig_min / eig_max of the reduced J^T J


def covariance(pseg: np.ndarray, seg: np.ndarray, pos: np.ndarray, k: np.ndarray,
               y: np.ndarray, res: LMResult, cfg: SolverConfig | None = None) -> Covariance:
    """Covariance of (p, offsets) at the LM solution; singular geometry -> inf."""
    cfg = cfg or SolverConfig()
    G, S = res.p.shape[0], pseg.shape[0]
    g = pseg[seg]
    Dn = np.bincount(seg, minlength=S).astype(np.float64)
    n = np.bincount(g, minlength=G)
    ns = np.bincount(pseg, minlength=G)
    contiguous = (seg.size > 0 and bool(np.all(np.diff(seg) >= 0)) and bool(
        np.all(np.diff(pseg) >= 0)) and Dn.min(initial=1) > 0 and ns.min(initial=1) > 0)
    if contiguous:   # the fast path of the LM loop (reduceat over contiguous blocks)
        seg_start = np.concatenate([[0], np.cumsum(Dn.astype(np.int64))[:-1]]).astype(np.intp)
        sstart = np.concatenate([[0], np.cumsum(ns)[:-1]]).astype(np.intp)
        blk = _Block(np.arange(G), np.asarray(pseg, np.int64), np.asarray(seg, np.int64),
                     np.ascontiguousarray(np.asarray(pos, np.float64).T),
                     np.asarray(k, np.float64), np.asarray(y, np.float64), seg_start,
                     Dn.astype(np.int64), sstart, ns)
        A6, _, Bt, _, cost = blk.sums(np.ascontiguousarray(res.p.T), res.c)
        A, B = A6.T, Bt.T
    else:
        r, J = _eval(res.p, res.c, g, seg, pos, k, y)
        A, _, B, _, cost = _sums(g, seg, G, S, J, r)
    P = 3 + np.bincount(pseg, minlength=G)
    dof = n - P
    sigma2 = np.where(dof > 0, cost / np.maximum(dof, 1), np.nan)
    Sm = _reduced(A, B, np.maximum(Dn, 1), pseg, G)
    # conditioning on the scale-normalised matrix (units of k^2 everywhere, so no scaling)
    ev = np.linalg.eigvalsh(Sm)
    emax = np.maximum(ev[:, 2], 1e-300)
    ratio = ev[:, 0] / emax
    singular = ~(ratio > cfg.cond_rtol) | ~np.isfinite(ratio) | (ev[:, 2] <= 0)
    Sm_safe = np.where(singular[:, None, None], np.eye(3)[None], Sm)
    inv = np.linalg.inv(Sm_safe)
    inv = 0.5 * (inv + np.transpose(inv, (0, 2, 1)))
    cov_p = inv * sigma2[:, None, None]
    cov_p[singular] = np.inf
    b = B / np.maximum(Dn, 1)[:, None]                  # (S, 3)
    ib = np.einsum("sij,sj->si", inv[pseg], b)          # (S, 3)
    var_c = sigma2[pseg] * (1.0 / np.maximum(Dn, 1) + np.einsum("si,si->s", b, ib))
    cov_pc = -sigma2[pseg][:, None] * ib
    var_c[singular[pseg]] = np.inf
    cov_pc[singular[pseg]] = np.inf
    return Covariance(sigma2=sigma2, dof=dof, cov_p=cov_p, var_c=var_c, cov_pc=cov_pc,
                      singular=singular, eig_ratio=ratio)


def full_covariance(cov: Covariance, pseg: np.ndarray, g: int) -> np.ndarray:
    """Full (3+S_g, 3+S_g) covariance of problem g: [x, y, z, offsets of its segments...]."""
    segs = np.flatnonzero(pseg == g)
    P = 3 + segs.size
    C = np.zeros((P, P))
    C[:3, :3] = cov.cov_p[g]
    C[:3, 3:] = cov.cov_pc[segs].T
    C[3:, :3] = cov.cov_pc[segs]
    # offset-offset block: sigma2 (delta_st / n_s + b_s^T S^-1 b_t); the cross term equals
    # cov_pc_s^T cov_p^-1 cov_pc_t, the diagonal is var_c.
    if not cov.singular[g] and np.isfinite(cov.sigma2[g]) and cov.sigma2[g] > 0:
        C[3:, 3:] = cov.cov_pc[segs] @ np.linalg.inv(cov.cov_p[g]) @ cov.cov_pc[segs].T
        C[3 + np.arange(segs.size), 3 + np.arange(segs.size)] = cov.var_c[segs]
    else:
        C[3:, 3:] = np.inf
    return C


def robust_sigma(r: np.ndarray, g: np.ndarray, G: int) -> np.ndarray:
    """Per-problem robust residual scale 1.4826 * median|r|; reads grouped by problem
    (``g`` non-decreasing). NaN for a problem without reads."""
    cnt = np.bincount(g, minlength=G)
    if r.size == 0:
        return np.full(G, np.nan)
    start = np.concatenate([[0], np.cumsum(cnt)[:-1]])
    col = np.arange(r.size) - start[g]
    pad = np.full((G, int(cnt.max())), np.inf)
    pad[g, col] = np.abs(r)
    pad.sort(axis=1)
    med = pad[np.arange(G), np.maximum(cnt - 1, 0) // 2]
    return np.where(cnt > 0, 1.4826 * med, np.nan)


def wrapped_offset(c: np.ndarray) -> np.ndarray:
    """Offsets wrapped to [0, 2pi)."""
    return wrap_pi(c) % (2.0 * np.pi)
