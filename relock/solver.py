"""Batched Levenberg-Marquardt for the unwrapped phase model, all problems at once.

A *problem* g has one position p_g (3,) and S_g segment offsets c_s; each read i belongs to
one segment s(i) of one problem g(i) (``relock.model``):

    r_i = k_i * |p_g - a_i| + c_s - y_i            [rad]

The normal equations are reduced by the Schur complement over the offsets (their block is
diagonal), so each LM step solves one 3x3 system per problem; no Python loop over problems.
The step is ``relock.lm``'s; how the sums of an iteration are formed is the batching layout
(``relock.layouts``, chosen by ``SolverConfig.batch``). Least-squares and covariance follow
"Trajectory Planning of a Moving Robot Empowers 3D Localization of RFID Tags with a Single
Antenna" (eqs. 5, 8, 10): C = sigma^2 (J^T J)^-1, sigma^2 = sum r^2 / (N - P).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from relock.backend import use_numba
from relock.config import BatchConfig, SolverConfig
from relock.initial import aperture_frames
from relock.layouts import (
    LMOutput,
    PaddedLayout,
    RaggedBlock,
    RaggedLayout,
    padded_blocks,
)
from relock.lm import iterate
from relock.model import residuals_jacobian
from relock.primitives import TWO_PI, wrap_pi

__all__ = ["Covariance", "LMResult", "SolverConfig", "covariance", "full_covariance",
           "lm_solve", "robust_sigma", "wrapped_offset"]


@dataclass(frozen=True)
class LMResult:
    """Result of ``lm_solve``: G problems, S segments."""

    p: np.ndarray          # (G, 3) positions [m]
    c: np.ndarray          # (S,) offsets [rad] (unwrapped-domain, not wrapped)
    cost: np.ndarray       # (G,) sum of squared residuals [rad^2]
    converged: np.ndarray  # (G,) bool
    n_iter: int
    # at p, from the padded fast path (None otherwise; NaN rows for problems not iterated):
    jtj: np.ndarray | None = None   # (G, 3, 3) J^T J with the offsets projected out [rad^2/m^2]
    jsum: np.ndarray | None = None  # (S, 3) per-segment sum of d r / d p [rad/m]
    iters: np.ndarray | None = None  # (G,) iterations of each problem (compiled loop only)


def _sums(g: np.ndarray, seg: np.ndarray, G: int, S: int, J: np.ndarray, r: np.ndarray
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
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


_GROUPING_ERRORS = ("", "lm_solve: reads must be sorted by segment and segments by problem",
                    "lm_solve: segment or problem id out of range",
                    "lm_solve: every segment needs at least one read")


def _check_contiguous(pseg: np.ndarray, seg: np.ndarray, G: int, backend: str = "numpy"
                      ) -> np.ndarray:
    """Validate the grouping ``lm_solve`` requires; returns the reads per segment (S,)."""
    if use_numba(backend):
        from relock.kernels import grouping_counts

        err, cnt = grouping_counts(pseg, seg, int(G))
        if err:
            raise ValueError(_GROUPING_ERRORS[err])
        return cnt
    S = pseg.shape[0]
    if seg.size and (bool((seg[1:] < seg[:-1]).any()) or bool((pseg[1:] < pseg[:-1]).any())):
        raise ValueError("lm_solve: reads must be sorted by segment and segments by problem")
    if seg.size and (seg[0] < 0 or seg[-1] >= S) or (S and (pseg[0] < 0 or pseg[-1] >= G)):
        raise ValueError("lm_solve: segment or problem id out of range")
    seg_cnt = np.bincount(seg, minlength=S)
    if S and seg_cnt.min() == 0:
        raise ValueError("lm_solve: every segment needs at least one read")
    return seg_cnt


def _starts(cnt: np.ndarray) -> np.ndarray:
    """First index of each run of a grouping with run lengths cnt."""
    return np.concatenate([[0], np.cumsum(cnt)[:-1]]).astype(np.intp)


def lm_solve(pseg: np.ndarray, seg: np.ndarray, pos: np.ndarray, k: np.ndarray, y: np.ndarray,
             p0: np.ndarray, c0: np.ndarray | None = None,
             cfg: SolverConfig | None = None, active: np.ndarray | None = None,
             frames: tuple[np.ndarray, ...] | None = None,
             z_bounds: np.ndarray | None = None,
             groups: np.ndarray | None = None) -> LMResult:
    """Batched LM over G problems.

    pseg (S,) problem of each segment (non-decreasing); seg (M,) segment of each read
    (non-decreasing, every segment non-empty); pos (M,3) antenna positions [m]; k (M,)
    4*pi/lambda [rad/m]; y (M,) unwrapped phases [rad]; p0 (G,3) initial positions; c0 (S,)
    initial offsets (default: best for p0). ``active`` (G,) bool restricts the problems that
    are iterated (others stay at p0). Converged problems drop out of the loop (the working
    set is compacted when it halves). ``frames``: ``aperture_frames(...)`` to reuse.
    ``z_bounds`` (G, 2) [m]: box constraint lo <= z <= hi per problem (projected steps;
    +-inf = free), e.g. the half-space a known antenna side and the floor allow.
    ``groups`` (G,) int: batch groups (``relock.problems.batch_groups``), accepted for the
    callers' sake only: the method (variable projection, ``projection_methods``, or the
    general LM), the initial offsets and the stopping are decided per problem, and the
    compiled loop iterates each problem on its own, so a problem's solution does not depend
    on the other problems of the batch (the numpy layouts: beyond the rounding of their
    shared padded blocks).
    """
    cfg = cfg or SolverConfig()
    pseg = np.asarray(pseg, np.int64)
    seg = np.asarray(seg, np.int64)
    G, S = p0.shape[0], pseg.shape[0]
    seg_cnt = _check_contiguous(pseg, seg, G, cfg.backend)
    seg_start = _starts(seg_cnt)
    prob_scnt = np.bincount(pseg, minlength=G)
    prob_sstart = _starts(prob_scnt)
    pos = np.asarray(pos, np.float64)
    k = np.asarray(k, np.float64)
    y = np.asarray(y, np.float64)
    p_acc = np.array(p0, dtype=np.float64)
    run = np.ones(G, bool) if active is None else np.asarray(active, bool)
    run = run & (prob_scnt > 0)
    zb = None if z_bounds is None else np.asarray(z_bounds, np.float64)
    prob_rcnt = np.bincount(pseg, weights=seg_cnt, minlength=G).astype(np.int64)
    bc = cfg.batch
    del groups          # every choice below is made per problem: no batch group matters
    proj = projection_methods(run, prob_scnt, bc)
    centred = proj      # started from centred offsets (the others: the best ones)
    gen = run & ~proj
    compiled = bool(run.any()) and use_numba(cfg.backend)
    blocks: list[tuple[np.ndarray, bool]] = []         # (problem ids, general LM)
    if proj.any() and not compiled:
        pb = padded_blocks(np.flatnonzero(proj), prob_rcnt, prob_scnt,
                           dataclasses.replace(bc, max_blocks=max(1, int(proj.sum()))))
        blocks += [(bk, False) for bk in (pb or [np.flatnonzero(proj)])]
    ragged = np.zeros(G, bool)
    if gen.any() and not compiled:
        gb = padded_blocks(np.flatnonzero(gen), prob_rcnt, prob_scnt, bc) \
            if bc.layout == "padded" else None
        if gb is None:
            ragged = gen
        else:
            blocks += [(bk, True) for bk in gb]
    if c0 is None:
        every = bool(centred.all())
        if compiled and not every:                 # the best offsets, compiled
            from relock.kernels import best_offsets

            c_acc = best_offsets(p_acc, pseg, pos, k, y, seg_start.astype(np.int64),
                                 seg_cnt.astype(np.int64))
        else:
            c_acc = _initial_offsets(p_acc, pseg, pos, k, y, seg_cnt, seg_start, prob_rcnt,
                                     centre_only=every)
        if not every and centred.any():                # projected: centred offsets
            c_p = _initial_offsets(p_acc, pseg, pos, k, y, seg_cnt, seg_start, prob_rcnt,
                                   centre_only=True)
            on = centred[pseg]
            c_acc[on] = c_p[on]
    else:
        c_acc = np.array(c0, dtype=np.float64)
    fr = frames if frames is not None else aperture_frames(pseg, seg, pos, G, cfg.backend)
    if zb is not None:
        p_acc[:, 2] = np.clip(p_acc[:, 2], zb[:, 0], zb[:, 1])
    if compiled:                                   # the compiled loop (same arithmetic)
        return _lm_compiled(proj, gen, p_acc, c_acc, pos, k, y, seg_start, seg_cnt,
                            prob_sstart, prob_scnt, pseg, fr, zb, run, cfg)
    padded = bool(blocks)
    out = LMOutput(p=p_acc, c=c_acc, cost=np.full(G, np.inf), converged=np.zeros(G, bool),
                   jtj=np.full((G, 3, 3), np.nan) if padded else None,
                   jsum=np.full((S, 3), np.nan) if padded else None)
    it = 0
    for bk, general in blocks:
        lay = PaddedLayout(bk, p_acc[bk].copy(), c_acc, pos, k, y, seg_start, seg_cnt,
                           prob_sstart, prob_scnt, fr, zb, out, general=general,
                           recentre_rad=bc.recentre_rad)
        it = max(it, iterate(lay, p_acc[bk].copy(), cfg))
    if ragged.any():
        gids = np.flatnonzero(ragged)
        rag = RaggedLayout(gids, p_acc[gids].copy(), c_acc, pseg, seg,
                           np.ascontiguousarray(pos.T), k, y, seg_start, seg_cnt,
                           prob_sstart, prob_scnt, fr, zb, out)
        it = max(it, iterate(rag, p_acc[gids].copy(), cfg))
    cost = out.cost
    return LMResult(p=p_acc, c=c_acc, cost=np.where(np.isfinite(cost), cost, np.nan),
                    converged=out.converged | ~run, n_iter=it, jtj=out.jtj, jsum=out.jsum)


def _lm_compiled(proj: np.ndarray, gen: np.ndarray, p_acc: np.ndarray, c_acc: np.ndarray,
                 pos: np.ndarray, k: np.ndarray, y: np.ndarray, seg_start: np.ndarray,
                 seg_cnt: np.ndarray, prob_sstart: np.ndarray, prob_scnt: np.ndarray,
                 pseg: np.ndarray, fr: tuple[np.ndarray, ...], zb: np.ndarray | None,
                 run: np.ndarray, cfg: SolverConfig) -> LMResult:
    """`lm_solve`'s compiled path: the kernel's LM over the problems of ``proj`` (G,) by
    variable projection and over those of ``gen`` (G,) with the offsets as unknowns (each
    problem is iterated on its own, so the two calls make one batch); p_acc, c_acc in
    place."""
    from relock.kernels import lm_iterate as lm_kernel

    G, S = p_acc.shape[0], c_acc.shape[0]
    cost = np.full(G, np.inf)
    conv = np.zeros(G, bool)
    jtj = np.full((G, 3, 3), np.nan)
    jsum = np.full((S, 3), np.nan)
    iters = np.zeros(G, np.int64)
    it = 0
    for mask, general in ((proj, False), (gen, True)):
        if not mask.any():
            continue
        it_k, cost_k, conv_k, jtj_k, jsum_k, iters_k = lm_kernel(
            mask, p_acc, c_acc, pos, k, y, seg_start, seg_cnt, prob_sstart, prob_scnt, fr,
            zb, general=general, cfg=cfg)
        on_s = mask[pseg]
        cost[mask], conv[mask], jtj[mask] = cost_k[mask], conv_k[mask], jtj_k[mask]
        iters[mask] = iters_k[mask]
        jsum[on_s] = jsum_k[on_s]
        it = max(it, it_k)
    return LMResult(p=p_acc, c=c_acc, cost=np.where(np.isfinite(cost), cost, np.nan),
                    converged=conv | ~run, n_iter=it, jtj=jtj, jsum=jsum, iters=iters)


def projection_methods(run: np.ndarray, prob_scnt: np.ndarray, bc: BatchConfig
                       ) -> np.ndarray:
    """(G,) bool: the problems ``run`` (G,) that ``lm_solve`` solves by variable projection
    (at most ``bc.projection_max_segments`` segments), the others with the offsets as
    unknowns. Decided per problem, so a problem's method (and with it its iterates) does not
    depend on the other problems of its batch."""
    return np.asarray(run, bool) & (np.asarray(prob_scnt) <= bc.projection_max_segments)


def _initial_offsets(p: np.ndarray, pseg: np.ndarray, pos: np.ndarray, k: np.ndarray,
                     y: np.ndarray, seg_cnt: np.ndarray, seg_start: np.ndarray,
                     prob_rcnt: np.ndarray, centre_only: bool) -> np.ndarray:
    """(S,) offsets [rad] to start from at positions p (G, 3): the best ones (the mean of
    y - k d per segment), or with ``centre_only`` the first read's (variable projection
    re-solves every offset exactly, this only centres the phases)."""
    S = pseg.shape[0]
    if centre_only:
        fr_ = seg_start[seg_cnt > 0]
        dv = p[pseg[seg_cnt > 0]] - pos[fr_]
        c = np.zeros(S)
        c[seg_cnt > 0] = y[fr_] - k[fr_] * np.sqrt((dv * dv).sum(axis=1))
        return c
    d0 = np.zeros(pos.shape[0])
    for j in range(3):                                 # 1-D passes over the reads
        dj = np.repeat(p[:, j], prob_rcnt) - pos[:, j]   # reads grouped by problem
        d0 += dj * dj
    return (np.add.reduceat(y - k * np.sqrt(d0), seg_start) if S else np.zeros(0)) \
        / np.maximum(seg_cnt, 1)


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
               y: np.ndarray, res: LMResult, cfg: SolverConfig | None = None,
               fixed_z: np.ndarray | None = None) -> Covariance:
    """Covariance of (p, offsets) at the LM solution; singular geometry -> inf.
    ``fixed_z`` (G,) bool: z is known there (not a parameter): the x-y block alone is
    inverted (a straight pass is then regular) and z's row and column are 0."""
    cfg = cfg or SolverConfig()
    G, S = res.p.shape[0], pseg.shape[0]
    Dn = np.bincount(seg, minlength=S).astype(np.float64)
    n = np.bincount(pseg, weights=Dn, minlength=G).astype(np.int64)
    ns = np.bincount(pseg, minlength=G)
    from_lm = (res.jtj is not None and res.jsum is not None and res.jsum.shape[0] == S
               and bool(np.isfinite(res.jtj).all()) and bool(np.isfinite(res.jsum).all()))
    contiguous = not from_lm and (
        seg.size > 0 and bool(np.all(np.diff(seg) >= 0)) and bool(np.all(np.diff(pseg) >= 0))
        and Dn.min(initial=1) > 0 and ns.min(initial=1) > 0)
    Sm = None
    if from_lm:      # the LM's Gram at p (offsets projected out): nothing to recompute
        assert res.jtj is not None and res.jsum is not None
        Sm, B, cost = res.jtj, res.jsum, np.where(np.isfinite(res.cost), res.cost, np.inf)
    elif contiguous:   # the fast path of the LM loop (reduceat over contiguous blocks)
        seg_start = np.concatenate([[0], np.cumsum(Dn.astype(np.int64))[:-1]]).astype(np.intp)
        sstart = np.concatenate([[0], np.cumsum(ns)[:-1]]).astype(np.intp)
        blk = RaggedBlock(np.arange(G), np.asarray(pseg, np.int64), np.asarray(seg, np.int64),
                     np.ascontiguousarray(np.asarray(pos, np.float64).T),
                     np.asarray(k, np.float64), np.asarray(y, np.float64), seg_start,
                     Dn.astype(np.int64), sstart, ns)
        A6, _, Bt, _, cost = blk.sums(np.ascontiguousarray(res.p.T), res.c)
        A, B = A6.T, Bt.T
    else:
        g = pseg[seg]
        r, J = residuals_jacobian(res.p, res.c, g, seg, pos, k, y)
        A, _, B, _, cost = _sums(g, seg, G, S, J, r)
    fz = np.zeros(G, bool) if fixed_z is None else np.asarray(fixed_z, bool)
    P = 3 + np.bincount(pseg, minlength=G) - fz
    dof = n - P
    sigma2 = np.where(dof > 0, cost / np.maximum(dof, 1), np.nan)
    if Sm is None:
        Sm = _reduced(A, B, np.maximum(Dn, 1), pseg, G)
    if use_numba(cfg.backend) and not fz.any():   # (a fixed z: the numpy path below)
        from relock.kernels import gram_covariance

        cov_p, var_c, cov_pc, singular, ratio = gram_covariance(
            np.ascontiguousarray(Sm, np.float64), np.ascontiguousarray(B, np.float64), Dn,
            np.asarray(pseg, np.int64), np.asarray(sigma2, np.float64), float(cfg.cond_rtol))
        return Covariance(sigma2=sigma2, dof=dof, cov_p=cov_p, var_c=var_c, cov_pc=cov_pc,
                          singular=singular, eig_ratio=ratio)
    if fz.any():        # z known: only x and y are parameters (z's row and column -> unit)
        Sm = Sm.copy()
        Sm[fz, 2, :] = 0.0
        Sm[fz, :, 2] = 0.0
        Sm[fz, 2, 2] = np.maximum(Sm[fz, 0, 0] + Sm[fz, 1, 1], 1e-300)
    # conditioning on the scale-normalised matrix (units of k^2 everywhere, so no scaling)
    ev = np.linalg.eigvalsh(Sm)
    emax = np.maximum(ev[:, 2], 1e-300)
    ratio = ev[:, 0] / emax
    singular = ~(ratio > cfg.cond_rtol) | ~np.isfinite(ratio) | (ev[:, 2] <= 0)
    Sm_safe = np.where(singular[:, None, None], np.eye(3)[None], Sm)
    try:
        inv = np.linalg.inv(Sm_safe)
    except np.linalg.LinAlgError:   # exactly singular despite its eigenvalues (rounding noise)
        inv, exact = _safe_inv(Sm_safe)
        singular |= exact
    inv = 0.5 * (inv + np.transpose(inv, (0, 2, 1)))
    if fz.any():
        inv[fz, 2, :] = 0.0
        inv[fz, :, 2] = 0.0
    cov_p = inv * sigma2[:, None, None]
    cov_p[singular] = np.inf
    b = B / np.maximum(Dn, 1)[:, None]                  # (S, 3)
    if fz.any():
        b = b.copy()
        b[fz[pseg], 2] = 0.0
    ib = np.einsum("sij,sj->si", inv[pseg], b)          # (S, 3)
    var_c = sigma2[pseg] * (1.0 / np.maximum(Dn, 1) + np.einsum("si,si->s", b, ib))
    cov_pc = -sigma2[pseg][:, None] * ib
    var_c[singular[pseg]] = np.inf
    cov_pc[singular[pseg]] = np.inf
    return Covariance(sigma2=sigma2, dof=dof, cov_p=cov_p, var_c=var_c, cov_pc=cov_pc,
                      singular=singular, eig_ratio=ratio)


def _safe_inv(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverses of M (G, 3, 3), the identity's where a matrix is exactly singular; and which
    were (G,) bool."""
    out = np.empty_like(M)
    bad = np.zeros(M.shape[0], bool)
    for i, m in enumerate(M):
        try:
            out[i] = np.linalg.inv(m)
        except np.linalg.LinAlgError:
            out[i], bad[i] = np.eye(3), True
    return out, bad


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
    kth = np.maximum(cnt - 1, 0) // 2
    pad.partition(np.unique(kth), axis=1)   # the medians' ranks in place (O(N), not a sort)
    med = pad[np.arange(G), kth]
    return np.where(cnt > 0, 1.4826 * med, np.nan)


def wrapped_offset(c: np.ndarray) -> np.ndarray:
    """Offsets wrapped to [0, 2pi)."""
    return wrap_pi(c) % TWO_PI
