"""Compiled kernels of the estimator (numba), each beside a pure-numpy reference path.

numba is optional: this module imports it, so callers import this module only when
``relock.backend.use_numba`` says so (without numba, or with ``backend="numpy"``, they take
their numpy path; the two agree within floating-point tolerance: summation order). Kernels
are compiled on first call and cached on disk (``cache=True``: numba's ``__pycache__``
beside this file, or ``NUMBA_CACHE_DIR``), so a later process loads them in milliseconds.

- ``lm_iterate``: the whole Levenberg-Marquardt loop of ``relock.lm.iterate`` (``judge``,
  ``propose`` and a layout's sums) for every problem at once, one loop over problems on the
  flat, ragged reads (no padding, no working-set compaction: each problem iterates until it
  converges). ``general=False`` is the variable projection of ``PaddedLayout``
  (offsets projected out per trial), ``general=True`` the offsets as unknowns (Schur
  complement), as the padded and ragged layouts have them.
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np

__all__ = ["FASTMATH", "lm_iterate"]

#: fast-math flags: reassociation (vectorised sums), fused multiply-add, signed zeros;
#: never nnan / ninf (NaN and inf carry meaning here: unsolvable problems stay NaN)
FASTMATH = {"reassoc", "contract", "nsz"}
#: every kernel: cached on disk, numpy's floating-point semantics (x / 0 = inf, no raise);
#: IEEE arithmetic as written (bookkeeping, checks), or with FASTMATH where long sums
#: vectorise (the LM's passes, the initial point's and the autocorrelation's sums)
jit = numba.njit(cache=True, error_model="numpy", nogil=True)
jit_fast = numba.njit(cache=True, fastmath=FASTMATH, error_model="numpy", nogil=True)
#: helpers inlined into their callers (no library of their own to load from the cache)
helper = numba.njit(cache=True, error_model="numpy", nogil=True, inline="always")
helper_fast = numba.njit(cache=True, fastmath=FASTMATH, error_model="numpy", nogil=True,
                         inline="always")


# ---------------------------------------------------------------------------------------
# LM: one problem's sums at a trial point, its step, the loop


@helper_fast
def _lm_sums(g: int, px: float, py: float, pz: float, pos: np.ndarray, k: np.ndarray,
             y: np.ndarray, seg_start: np.ndarray, seg_cnt: np.ndarray,
             prob_sstart: np.ndarray, prob_scnt: np.ndarray, sh: np.ndarray,
             c: np.ndarray, general: bool, segJ: np.ndarray, out9: np.ndarray) -> float:
    """Problem g at p: per segment s the sums of J (segJ[s, :3]) and of u (segJ[s, 3]) with
    u = k d + c_s - (y - sh_s) (c_s only if ``general``); out9 = the reduced normal
    equations A (6: xx xy xz yy yz zz) and gradient (3), offsets eliminated. Returns the
    cost: sum u^2 (general) or its offset-projected value (>= 0)."""
    a00 = a01 = a02 = a11 = a12 = a22 = 0.0
    g0 = g1 = g2 = 0.0
    uu = 0.0
    proj = 0.0
    s0 = prob_sstart[g]
    for s in range(s0, s0 + prob_scnt[g]):
        r0 = seg_start[s]
        n = seg_cnt[s]
        cs = c[s] if general else 0.0
        shs = sh[s]
        j0 = j1 = j2 = su = 0.0
        b00 = b01 = b02 = b11 = b12 = b22 = 0.0
        h0 = h1 = h2 = 0.0
        v2 = 0.0
        for i in range(r0, r0 + n):
            dx = px - pos[i, 0]
            dy = py - pos[i, 1]
            dz = pz - pos[i, 2]
            d = math.sqrt(max(dx * dx + dy * dy + dz * dz, 1e-24))
            t = k[i] / d
            u = k[i] * d + cs - (y[i] - shs)
            jx = t * dx
            jy = t * dy
            jz = t * dz
            j0 += jx
            j1 += jy
            j2 += jz
            su += u
            b00 += jx * jx
            b01 += jx * jy
            b02 += jx * jz
            b11 += jy * jy
            b12 += jy * jz
            b22 += jz * jz
            h0 += jx * u
            h1 += jy * u
            h2 += jz * u
            v2 += u * u
        segJ[s, 0] = j0
        segJ[s, 1] = j1
        segJ[s, 2] = j2
        segJ[s, 3] = su
        inv = 1.0 / n if n > 0 else 0.0
        a00 += b00 - j0 * j0 * inv
        a01 += b01 - j0 * j1 * inv
        a02 += b02 - j0 * j2 * inv
        a11 += b11 - j1 * j1 * inv
        a12 += b12 - j1 * j2 * inv
        a22 += b22 - j2 * j2 * inv
        g0 += h0 - j0 * su * inv
        g1 += h1 - j1 * su * inv
        g2 += h2 - j2 * su * inv
        uu += v2
        proj += v2 - su * su * inv
    out9[0] = a00
    out9[1] = a01
    out9[2] = a02
    out9[3] = a11
    out9[4] = a12
    out9[5] = a22
    out9[6] = g0
    out9[7] = g1
    out9[8] = g2
    if general:
        return uu
    return max(proj, 0.0)


@helper_fast
def _solve3(q: np.ndarray, b: np.ndarray, x: np.ndarray) -> None:
    """x = q^-1 b for a 3x3 q by the adjugate; zero where |det| <= 1e-14 |q00 q11 q22|
    (``relock.lm.solve3``)."""
    c00 = q[1, 1] * q[2, 2] - q[1, 2] * q[2, 1]
    c01 = q[0, 2] * q[2, 1] - q[0, 1] * q[2, 2]
    c02 = q[0, 1] * q[1, 2] - q[0, 2] * q[1, 1]
    c10 = q[1, 2] * q[2, 0] - q[1, 0] * q[2, 2]
    c11 = q[0, 0] * q[2, 2] - q[0, 2] * q[2, 0]
    c12 = q[0, 2] * q[1, 0] - q[0, 0] * q[1, 2]
    c20 = q[1, 0] * q[2, 1] - q[1, 1] * q[2, 0]
    c21 = q[0, 1] * q[2, 0] - q[0, 0] * q[2, 1]
    c22 = q[0, 0] * q[1, 1] - q[0, 1] * q[1, 0]
    det = q[0, 0] * c00 + q[0, 1] * c10 + q[0, 2] * c20
    scale = abs(q[0, 0] * q[1, 1] * q[2, 2])
    if abs(det) > 1e-14 * max(scale, 1e-300):
        inv = 1.0 / det
    else:
        inv = 0.0
    x[0] = (c00 * b[0] + c01 * b[1] + c02 * b[2]) * inv
    x[1] = (c10 * b[0] + c11 * b[1] + c12 * b[2]) * inv
    x[2] = (c20 * b[0] + c21 * b[1] + c22 * b[2]) * inv


@helper_fast
def _lm_one(g: int, p0x: float, p0y: float, p0z: float, lo: float, hi: float,
            has_zb: bool, sh: np.ndarray, ct: np.ndarray, ca: np.ndarray, segT: np.ndarray,
            segA: np.ndarray, pos: np.ndarray, k: np.ndarray, y: np.ndarray,
            seg_start: np.ndarray, seg_cnt: np.ndarray, prob_sstart: np.ndarray,
            prob_scnt: np.ndarray, fc: np.ndarray, ax: np.ndarray, general: bool,
            cylindrical: bool, opts: tuple[int, float, float, float, float, float],
            work: tuple[np.ndarray, ...]) -> int:
    """The LM of problem g from (p0x, p0y, p0z) [m] with z in [lo, hi] (``has_zb``): sh
    (S,) the phases' shift per segment (the start offsets on entry; ct, ca and segA of g's
    segments zero), ax (3, 3) its aperture axes (rows u, v, w), fc (3, G) the centres; the
    rest scratch. Writes res = [p (3), cost, converged] and leaves the accepted Gram in a9
    and segment sums in segA[s, :3], the offsets in sh + ca (general) or sh - segA[s, 3] /
    n_s. Returns the iterations. The arithmetic is ``relock.lm``'s. opts: (max_iter, xtol,
    ftol, mu0, max_step, recentre_rad); work: the scratch (t9, a9, Cm, q, gq, mg, dq, dp,
    res).

    Inlined into its two callers (``_lm_iterate``, ``basin_profile``), not a kernel of its
    own: a fast-math kernel called from another is compiled twice, its own library and the
    copy linked into the caller (optimised again there, so rounded differently), and which
    of the two a call runs depends on whether the callee's own library was loaded first,
    that is on whether the process compiled the kernels or loaded them from the cache. The
    tuples keep the call under CPython's 30 positional arguments, past which the call is
    compiled as ``f(*args)``, which numba cannot inline."""
    max_iter, xtol, ftol, mu0, max_step, recentre_rad = opts
    t9, a9, Cm, q, gq, mg, dq, dp, res = work
    s0 = prob_sstart[g]
    s1 = s0 + prob_scnt[g]
    pax, pay, paz = p0x, p0y, p0z                 # accepted
    ptx, pty, ptz = pax, pay, paz                 # trial
    cost_a = np.inf
    mu = mu0
    nu = 2.0
    rad = max_step
    pred = 0.0
    conv = False
    it = 0
    while it < max_iter:
        it += 1
        cost_t = _lm_sums(g, ptx, pty, ptz, pos, k, y, seg_start, seg_cnt, prob_sstart,
                          prob_scnt, sh, ct, general, segT, t9)
        # judge (relock.lm.judge)
        better = cost_t < cost_a
        worse = not better
        ddx, ddy, ddz = ptx - pax, pty - pay, ptz - paz
        step = math.sqrt(ddx * ddx + ddy * ddy + ddz * ddz)
        dcost = cost_a - cost_t
        rel = dcost / max(cost_a, 1e-300)
        small = step < xtol
        fin_old = math.isfinite(cost_a)
        newly = (better and fin_old and (small or rel < ftol)) or \
            (worse and (small or rel >= -1e-12 or mu > 1e10))
        if better:
            mu = max(mu / 3.0, 1e-12)
            nu = 2.0
        else:
            mu = mu * nu
            nu = nu * 2.0
        rho = dcost / pred if pred > 0 else -1.0
        if not fin_old:
            rho = 0.5
        if rho < 0.25:
            rad = 0.5 * max(step, 1e-9)
        elif rho > 0.75:
            rad = min(max_step, max(rad, 2.0 * step))
        # accept
        if better:
            pax, pay, paz = ptx, pty, ptz
            cost_a = cost_t
            for j in range(9):
                a9[j] = t9[j]
            for s in range(s0, s1):
                for j in range(4):
                    segA[s, j] = segT[s, j]
                ca[s] = ct[s]
        if not general:                    # re-centre the phases on the best offsets
            far = False
            for s in range(s0, s1):
                if abs(segA[s, 3] / seg_cnt[s]) > recentre_rad:
                    far = True
            if far:
                for s in range(s0, s1):
                    sh[s] -= segA[s, 3] / seg_cnt[s]
                    segA[s, 3] = 0.0
        # propose (relock.lm.propose) from the accepted point
        ex, ey, ez = pax - fc[0, g], pay - fc[1, g], paz - fc[2, g]
        pr0 = ax[0, 0] * ex + ax[0, 1] * ey + ax[0, 2] * ez
        sv = ax[1, 0] * ex + ax[1, 1] * ey + ax[1, 2] * ez
        sw = ax[2, 0] * ex + ax[2, 1] * ey + ax[2, 2] * ez
        rr = max(math.hypot(sv, sw), 1e-3)
        cph, sph = sv / rr, sw / rr
        if cylindrical:                    # columns: d p / d (x, r, phi)
            for r in range(3):
                Cm[r, 0] = ax[0, r]
                Cm[r, 1] = ax[1, r] * cph + ax[2, r] * sph
                Cm[r, 2] = -ax[1, r] * rr * sph + ax[2, r] * rr * cph
        else:
            for r in range(3):
                for j in range(3):
                    Cm[r, j] = 1.0 if r == j else 0.0
        A00, A01, A02, A11, A12, A22 = a9[0], a9[1], a9[2], a9[3], a9[4], a9[5]
        for j in range(3):                 # q = Cm^T A Cm, gq = Cm^T gr
            c0, c1, c2 = Cm[0, j], Cm[1, j], Cm[2, j]
            m0 = A00 * c0 + A01 * c1 + A02 * c2
            m1 = A01 * c0 + A11 * c1 + A12 * c2
            m2 = A02 * c0 + A12 * c1 + A22 * c2
            for i in range(3):
                q[i, j] = Cm[0, i] * m0 + Cm[1, i] * m1 + Cm[2, i] * m2
            gq[j] = c0 * a9[6] + c1 * a9[7] + c2 * a9[8]
        for j in range(3):
            mg[j] = -gq[j]
        d0, d1, d2 = q[0, 0], q[1, 1], q[2, 2]
        q[0, 0] = d0 * (1.0 + mu)
        q[1, 1] = d1 * (1.0 + mu)
        q[2, 2] = d2 * (1.0 + mu)
        _solve3(q, mg, dq)
        q[0, 0], q[1, 1], q[2, 2] = d0, d1, d2
        for r in range(3):
            dp[r] = Cm[r, 0] * dq[0] + Cm[r, 1] * dq[1] + Cm[r, 2] * dq[2]
        nrm = math.sqrt(dp[0] * dp[0] + dp[1] * dp[1] + dp[2] * dp[2])
        scale = min(1.0, rad / max(nrm, 1e-300))
        for r in range(3):
            dq[r] *= scale
            dp[r] *= scale
        pred = 0.0
        for i in range(3):
            pred -= (2.0 * gq[i] + q[i, 0] * dq[0] + q[i, 1] * dq[1]
                     + q[i, 2] * dq[2]) * dq[i]
        if cylindrical:
            r1 = max(rr + dq[1], 1e-3)
            ph1 = math.atan2(sph, cph) + dq[2]
            l0, l1, l2 = pr0 + dq[0], r1 * math.cos(ph1), r1 * math.sin(ph1)
            nx = fc[0, g] + ax[0, 0] * l0 + ax[1, 0] * l1 + ax[2, 0] * l2
            ny = fc[1, g] + ax[0, 1] * l0 + ax[1, 1] * l1 + ax[2, 1] * l2
            nz = fc[2, g] + ax[0, 2] * l0 + ax[1, 2] * l1 + ax[2, 2] * l2
        else:
            nx, ny, nz = pax + dp[0], pay + dp[1], paz + dp[2]
        if has_zb:                          # relock.lm.bounded_step
            if (paz <= lo and nz < lo) or (paz >= hi and nz > hi) or lo == hi:
                damp = 1.0 + mu
                a2, b2, e2 = A00 * damp, A01, A11 * damp
                det2 = a2 * e2 - b2 * b2
                inv2 = 1.0 / det2 if abs(det2) > 1e-300 else 0.0
                sx = -(e2 * a9[6] - b2 * a9[7]) * inv2
                sy = -(a2 * a9[7] - b2 * a9[6]) * inv2
                sc2 = min(1.0, rad / max(math.hypot(sx, sy), 1e-300))
                sx, sy = sx * sc2, sy * sc2
                nx, ny, nz = pax + sx, pay + sy, paz + 0.0 * sx
                nrm = math.hypot(sx, sy)
                pred = -(2.0 * (a9[6] * sx + a9[7] * sy) + A00 * sx * sx
                         + 2.0 * A01 * sx * sy + A11 * sy * sy)
            nz = min(max(nz, lo), hi)
            ddx, ddy, ddz = nx - pax, ny - pay, nz - paz
            nrm = min(nrm, math.sqrt(ddx * ddx + ddy * ddy + ddz * ddz))
            dp[0], dp[1], dp[2] = ddx, ddy, ddz
        conv = newly or (better and math.isfinite(cost_t) and nrm < xtol)
        if general and not conv:           # the offsets follow the position step
            for s in range(s0, s1):
                ct[s] = ca[s] - (segA[s, 3] + dp[0] * segA[s, 0] + dp[1] * segA[s, 1]
                                 + dp[2] * segA[s, 2]) / seg_cnt[s]
        if conv:
            break
        ptx, pty, ptz = nx, ny, nz
    res[0], res[1], res[2] = pax, pay, paz
    res[3] = cost_a
    res[4] = 1.0 if conv else 0.0
    return it


@jit_fast
def _lm_iterate(run: np.ndarray, p: np.ndarray, c: np.ndarray, pos: np.ndarray,
                k: np.ndarray, y: np.ndarray, seg_start: np.ndarray, seg_cnt: np.ndarray,
                prob_sstart: np.ndarray, prob_scnt: np.ndarray, fc: np.ndarray,
                fu: np.ndarray, fv: np.ndarray, fw: np.ndarray, zb: np.ndarray,
                has_zb: bool, general: bool, cylindrical: bool, max_iter: int,
                xtol: float, ftol: float, mu0: float, max_step: float,
                recentre_rad: float, cost_out: np.ndarray, conv_out: np.ndarray,
                jtj: np.ndarray, jsum: np.ndarray, iters: np.ndarray) -> int:
    """LM of every problem with ``run`` (G,) from p (G, 3) [m] and offsets c (S,) [rad]
    (both updated in place); writes cost_out (G,) (inf: nothing accepted), conv_out (G,),
    jtj (G, 3, 3) (reduced J^T J at p), jsum (S, 3) (segment sums of J) and iters (G,)
    (iterations) of the problems run. Frames fc, fu, fv, fw (3, G); zb (G, 2) z bounds if
    ``has_zb``. Returns the largest iteration count. Each problem is solved on its own
    (``_lm_one``): the arithmetic is ``relock.lm``'s, problem by problem."""
    S = c.shape[0]
    segT = np.zeros((S, 4))                     # trial segment sums [J (3), u]
    segA = np.zeros((S, 4))                     # accepted
    sh = c.copy()                               # shift of the phases per segment
    ct = np.zeros(S)                            # trial offsets (general), relative to sh
    ca = np.zeros(S)                            # accepted offsets (general), relative to sh
    t9 = np.zeros(9)
    a9 = np.zeros(9)
    ax = np.zeros((3, 3))
    Cm = np.zeros((3, 3))
    q = np.zeros((3, 3))
    gq = np.zeros(3)
    mg = np.zeros(3)
    dq = np.zeros(3)
    dp = np.zeros(3)
    res = np.zeros(5)
    opts = (max_iter, xtol, ftol, mu0, max_step, recentre_rad)
    work = (t9, a9, Cm, q, gq, mg, dq, dp, res)
    it_max = 0
    for g in range(run.shape[0]):
        if not run[g]:
            continue
        s0 = prob_sstart[g]
        s1 = s0 + prob_scnt[g]
        for r in range(3):
            ax[0, r] = fu[r, g]
            ax[1, r] = fv[r, g]
            ax[2, r] = fw[r, g]
        lo = zb[g, 0] if has_zb else -np.inf
        hi = zb[g, 1] if has_zb else np.inf
        it = _lm_one(g, p[g, 0], p[g, 1], p[g, 2], lo, hi, has_zb, sh, ct, ca, segT, segA,
                     pos, k, y, seg_start, seg_cnt, prob_sstart, prob_scnt, fc, ax, general,
                     cylindrical, opts, work)
        # finish: the accepted state
        p[g, 0], p[g, 1], p[g, 2] = res[0], res[1], res[2]
        cost_out[g] = res[3]
        conv_out[g] = res[4] > 0.0
        iters[g] = it
        jtj[g, 0, 0] = a9[0]
        jtj[g, 0, 1] = jtj[g, 1, 0] = a9[1]
        jtj[g, 0, 2] = jtj[g, 2, 0] = a9[2]
        jtj[g, 1, 1] = a9[3]
        jtj[g, 1, 2] = jtj[g, 2, 1] = a9[4]
        jtj[g, 2, 2] = a9[5]
        for s in range(s0, s1):
            c[s] = sh[s] + (ca[s] if general else -segA[s, 3] / seg_cnt[s])
            for j in range(3):
                jsum[s, j] = segA[s, j]
        if it > it_max:
            it_max = it
    return it_max


def lm_iterate(run: np.ndarray, p: np.ndarray, c: np.ndarray, pos: np.ndarray,
               k: np.ndarray, y: np.ndarray, seg_start: np.ndarray, seg_cnt: np.ndarray,
               prob_sstart: np.ndarray, prob_scnt: np.ndarray,
               frames: tuple[np.ndarray, ...], z_bounds: np.ndarray | None, general: bool,
               cfg: Any) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                  np.ndarray]:
    """The compiled LM of ``relock.solver.lm_solve`` on the flat reads: problems ``run``
    (G,) bool from p (G, 3) [m] and offsets c (S,) [rad], both updated in place; pos
    (M, 3) [m], k, y (M,); the grouping as ``lm_solve`` has it; frames as
    ``aperture_frames``; z_bounds (G, 2) [m] or None; ``general``: offsets as unknowns
    (else projected out); cfg a ``SolverConfig``. Returns (iterations, cost (G,) (inf where
    nothing was accepted or not run), converged (G,), jtj (G, 3, 3), jsum (S, 3), iterations
    (G,)) with NaN Gram rows (0 iterations) for the problems not run."""
    G, S = p.shape[0], c.shape[0]
    fc, fu, fv, fw = (np.ascontiguousarray(f, dtype=np.float64) for f in frames)
    has_zb = z_bounds is not None
    zb = np.ascontiguousarray(z_bounds, np.float64) if has_zb else np.zeros((G, 2))
    cost = np.full(G, np.inf)
    conv = np.zeros(G, np.bool_)
    jtj = np.full((G, 3, 3), np.nan)
    jsum = np.full((S, 3), np.nan)
    iters = np.zeros(G, np.int64)
    f8, i8 = np.float64, np.int64
    it = _lm_iterate(np.ascontiguousarray(run, np.bool_), p, c, np.ascontiguousarray(pos, f8),
                     np.ascontiguousarray(k, f8), np.ascontiguousarray(y, f8),
                     np.ascontiguousarray(seg_start, i8), np.ascontiguousarray(seg_cnt, i8),
                     np.ascontiguousarray(prob_sstart, i8), np.ascontiguousarray(prob_scnt, i8),
                     fc, fu, fv, fw, zb, has_zb, bool(general), bool(cfg.cylindrical),
                     int(cfg.max_iter), float(cfg.xtol_m), float(cfg.ftol), float(cfg.mu0),
                     float(cfg.max_step_m), float(cfg.batch.recentre_rad), cost, conv, jtj,
                     jsum, iters)
    return int(it), cost, conv, jtj, jsum, iters


@jit
def in_front_counts(p: np.ndarray, pos: np.ndarray, bore: np.ndarray, g_of_read: np.ndarray,
                    G: int, min_share: float) -> np.ndarray:
    """``relock.problems.in_front``: (G,) bool, p (G, 3) [m] in front of the antennas
    (``(p - a) . b > 0``) for at least half the reads of every side (horizontal boresight
    along or against the problem's main one) holding ``min_share`` of its reads; pos, bore
    (M, 3), g_of_read (M,) the problem of each read (any order)."""
    M = g_of_read.shape[0]
    acc = np.zeros((G, 7))        # sum bore x, y; reads; along; along & front; op & front
    for i in range(M):
        g = g_of_read[i]
        acc[g, 0] += bore[i, 0]
        acc[g, 1] += bore[i, 1]
        acc[g, 2] += 1.0
    for g in range(G):
        n = max(acc[g, 2], 1.0)
        bx, by = acc[g, 0], acc[g, 1]
        if not math.sqrt(bx * bx + by * by) > 1e-9 * n:
            if abs(by) > abs(bx):
                bx, by = 0.0, 1.0
            else:
                bx, by = 1.0, 0.0
        acc[g, 0], acc[g, 1] = bx, by
    for i in range(M):
        g = g_of_read[i]
        front = ((p[g, 0] - pos[i, 0]) * bore[i, 0] + (p[g, 1] - pos[i, 1]) * bore[i, 1]
                 + (p[g, 2] - pos[i, 2]) * bore[i, 2]) > 0.0
        if bore[i, 0] * acc[g, 0] + bore[i, 1] * acc[g, 1] >= 0.0:
            acc[g, 3] += 1.0
            acc[g, 4] += front
        else:
            acc[g, 5] += front
    ok = np.empty(G, np.bool_)
    for g in range(G):
        n = max(acc[g, 2], 1.0)
        n_al = acc[g, 3]
        n_op = acc[g, 2] - n_al
        good = (n_al < min_share * n) or (acc[g, 4] / max(n_al, 1.0) >= 0.5)
        ok[g] = good and ((n_op < min_share * n) or (acc[g, 5] / max(n_op, 1.0) >= 0.5))
    return ok


@jit_fast
def best_offsets(p: np.ndarray, pseg: np.ndarray, pos: np.ndarray, k: np.ndarray,
                 y: np.ndarray, seg_start: np.ndarray, seg_cnt: np.ndarray) -> np.ndarray:
    """``relock.solver._initial_offsets`` (not centre-only): (S,) the mean of y - k |p - a|
    over each segment's reads [rad], at the positions p (G, 3) of their problems."""
    S = seg_start.shape[0]
    c = np.zeros(S)
    for s in range(S):
        g = pseg[s]
        px, py, pz = p[g, 0], p[g, 1], p[g, 2]
        acc = 0.0
        for i in range(seg_start[s], seg_start[s] + seg_cnt[s]):
            dx, dy, dz = px - pos[i, 0], py - pos[i, 1], pz - pos[i, 2]
            acc += y[i] - k[i] * math.sqrt(dx * dx + dy * dy + dz * dz)
        c[s] = acc / max(seg_cnt[s], 1)
    return c


# ---------------------------------------------------------------------------------------
# The basin check's profile (``relock.basin.basin_check``)


@jit_fast
def basin_profile(P: np.ndarray, offk: np.ndarray, Zc: np.ndarray, e1: np.ndarray,
                  pos: np.ndarray, bore: np.ndarray, k: np.ndarray, y: np.ndarray,
                  seg_start: np.ndarray, seg_cnt: np.ndarray, prob_sstart: np.ndarray,
                  prob_scnt: np.ndarray, fc: np.ndarray, fu: np.ndarray, fv: np.ndarray,
                  fw: np.ndarray, general: np.ndarray, centred: np.ndarray,
                  req: np.ndarray, floor_z: float, has_floor: bool, min_share: float,
                  cylindrical: bool, max_iter: int, xtol: float, ftol: float, mu0: float,
                  max_step: float, recentre_rad: float
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The profile solves of ``basin_check`` without replicating the reads: for every
    problem g (n of them, reads grouped as ``lm_solve`` has them) and start j (K of them):
    the LM from P[g] + offk[j] e1[g] with z fixed at Zc[j, g] (``lm_solve`` with
    z_bounds (Zc, Zc), offsets started as it starts them: centred where ``centred``, else
    the best ones; ``general`` per problem) and the plausibility of its end point
    (``relock.reliability.plausible``: in front of the antennas for most reads of each side
    holding ``min_share`` of them, above the floor, on the side ``req`` (M,) requires).
    Returns cost (K, n) [rad^2] (NaN: nothing accepted), p (K, n, 3) [m], plausible (K, n)."""
    n = P.shape[0]
    K = offk.shape[0]
    S = seg_cnt.shape[0]
    M = k.shape[0]
    cost = np.full((K, n), np.nan)
    pk = np.empty((K, n, 3))
    pl = np.zeros((K, n), np.bool_)
    segT = np.zeros((S, 4))
    segA = np.zeros((S, 4))
    sh = np.zeros(S)
    ct = np.zeros(S)
    ca = np.zeros(S)
    t9 = np.zeros(9)
    a9 = np.zeros(9)
    ax = np.zeros((3, 3))
    Cm = np.zeros((3, 3))
    q = np.zeros((3, 3))
    gq = np.zeros(3)
    mg = np.zeros(3)
    dq = np.zeros(3)
    dp = np.zeros(3)
    res = np.zeros(5)
    opts = (max_iter, xtol, ftol, mu0, max_step, recentre_rad)
    work = (t9, a9, Cm, q, gq, mg, dq, dp, res)
    along = np.zeros(M, np.bool_)
    for g in range(n):
        s0 = prob_sstart[g]
        s1 = s0 + prob_scnt[g]
        if s1 == s0:
            continue
        r0 = seg_start[s0]
        r1 = seg_start[s1 - 1] + seg_cnt[s1 - 1]
        # the main horizontal boresight (``relock.problems.in_front``) and each read's side
        bx = 0.0
        by = 0.0
        for i in range(r0, r1):
            bx += bore[i, 0]
            by += bore[i, 1]
        nr = max(r1 - r0, 1)
        if not math.sqrt(bx * bx + by * by) > 1e-9 * nr:
            if abs(by) > abs(bx):
                bx, by = 0.0, 1.0
            else:
                bx, by = 1.0, 0.0
        n_al = 0
        n_con = 0
        for i in range(r0, r1):
            along[i] = bore[i, 0] * bx + bore[i, 1] * by >= 0.0
            n_al += along[i]
            n_con += req[i] != 0.0
        n_op = (r1 - r0) - n_al
        for r in range(3):
            ax[0, r] = fu[r, g]
            ax[1, r] = fv[r, g]
            ax[2, r] = fw[r, g]
        for j in range(K):
            px = P[g, 0] + offk[j] * e1[g, 0]
            py = P[g, 1] + offk[j] * e1[g, 1]
            pz = Zc[j, g]
            for s in range(s0, s1):              # start offsets (``lm_solve``'s)
                a = seg_start[s]
                if centred[g]:
                    dx, dy, dz = px - pos[a, 0], py - pos[a, 1], pz - pos[a, 2]
                    sh[s] = y[a] - k[a] * math.sqrt(dx * dx + dy * dy + dz * dz)
                else:
                    acc = 0.0
                    for i in range(a, a + seg_cnt[s]):
                        dx, dy, dz = px - pos[i, 0], py - pos[i, 1], pz - pos[i, 2]
                        acc += y[i] - k[i] * math.sqrt(dx * dx + dy * dy + dz * dz)
                    sh[s] = acc / max(seg_cnt[s], 1)
                ct[s] = 0.0
                ca[s] = 0.0
                for c4 in range(4):
                    segA[s, c4] = 0.0
            _lm_one(g, px, py, pz, pz, pz, True, sh, ct, ca, segT, segA, pos, k, y,
                    seg_start, seg_cnt, prob_sstart, prob_scnt, fc, ax, general[g],
                    cylindrical, opts, work)
            qx, qy, qz = res[0], res[1], res[2]
            pk[j, g, 0], pk[j, g, 1], pk[j, g, 2] = qx, qy, qz
            if math.isfinite(res[3]):
                cost[j, g] = res[3]
            if not (math.isfinite(qx) and math.isfinite(qy) and math.isfinite(qz)):
                continue
            if has_floor and not qz >= floor_z:
                continue
            f_al = 0
            f_op = 0
            good = 0
            for i in range(r0, r1):
                vz = qz - pos[i, 2]
                front = ((qx - pos[i, 0]) * bore[i, 0] + (qy - pos[i, 1]) * bore[i, 1]
                         + vz * bore[i, 2]) > 0.0
                if along[i]:
                    f_al += front
                else:
                    f_op += front
                good += (req[i] != 0.0) and req[i] * vz > 0.0
            ok = (n_al < min_share * nr) or (f_al / max(n_al, 1) >= 0.5)
            ok = ok and ((n_op < min_share * nr) or (f_op / max(n_op, 1) >= 0.5))
            ok = ok and (n_con == 0 or good >= 0.5 * n_con)
            pl[j, g] = ok
    return cost, pk, pl


# ---------------------------------------------------------------------------------------
# Initial point, refinement and checks of ``relock.fit.solve_problems``: passes over reads


@jit_fast
def segment_sums(pos: np.ndarray, k: np.ndarray, y: np.ndarray, pseg: np.ndarray,
                 seg_start: np.ndarray, seg_cnt: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``relock.initial._segment_sums``: (19, S) segment sums of [x (3), rho, t, rho^2,
    x rho (3), x x^T (6, upper), t rho, x t (3)] with x = a - ref of the segment's problem
    [m], rho = y / k [m], t = |x|^2 - rho^2; pos (M, 3), ref (3, G)."""
    S = seg_start.shape[0]
    out = np.zeros((19, S))
    acc = np.zeros(19)
    for s in range(S):
        g = pseg[s]
        rx, ry, rz = ref[0, g], ref[1, g], ref[2, g]
        acc[:] = 0.0
        for i in range(seg_start[s], seg_start[s] + seg_cnt[s]):
            x0 = pos[i, 0] - rx
            x1 = pos[i, 1] - ry
            x2 = pos[i, 2] - rz
            rho = y[i] / k[i]
            rho2 = rho * rho
            t = x0 * x0 + x1 * x1 + x2 * x2 - rho2
            acc[0] += x0
            acc[1] += x1
            acc[2] += x2
            acc[3] += rho
            acc[4] += t
            acc[5] += rho2
            acc[6] += x0 * rho
            acc[7] += x1 * rho
            acc[8] += x2 * rho
            acc[9] += x0 * x0
            acc[10] += x0 * x1
            acc[11] += x0 * x2
            acc[12] += x1 * x1
            acc[13] += x1 * x2
            acc[14] += x2 * x2
            acc[15] += t * rho
            acc[16] += x0 * t
            acc[17] += x1 * t
            acc[18] += x2 * t
        for j in range(19):
            out[j, s] = acc[j]
    return out


@jit
def frame_moments(g_of_read: np.ndarray, pos: np.ndarray, G: int
                  ) -> tuple[bool, np.ndarray, np.ndarray]:
    """``relock.initial.aperture_frames``' moments: (reads not grouped by problem, the
    reference (3, G) (each problem's first read; 0 without reads), the sums (9, G) of
    [x (3), x x^T (6, upper)] with x = a - reference [m])."""
    M = g_of_read.shape[0]
    ref = np.zeros((3, G))
    S = np.zeros((9, G))
    for i in range(1, M):
        if g_of_read[i] < g_of_read[i - 1]:
            return True, ref, S
    i = 0
    while i < M:
        g = g_of_read[i]
        r0, r1, r2 = pos[i, 0], pos[i, 1], pos[i, 2]
        ref[0, g], ref[1, g], ref[2, g] = r0, r1, r2
        s0 = s1 = s2 = s3 = s4 = s5 = s6 = s7 = s8 = 0.0
        j = i
        while j < M and g_of_read[j] == g:
            x0, x1, x2 = pos[j, 0] - r0, pos[j, 1] - r1, pos[j, 2] - r2
            s0 += x0
            s1 += x1
            s2 += x2
            s3 += x0 * x0
            s4 += x0 * x1
            s5 += x0 * x2
            s6 += x1 * x1
            s7 += x1 * x2
            s8 += x2 * x2
            j += 1
        S[0, g], S[1, g], S[2, g] = s0, s1, s2
        S[3, g], S[4, g], S[5, g], S[6, g], S[7, g], S[8, g] = s3, s4, s5, s6, s7, s8
        i = j
    return False, ref, S


@jit
def mean_antenna(pos: np.ndarray, bore: np.ndarray, g_of_read: np.ndarray,
                 G: int) -> tuple[np.ndarray, np.ndarray]:
    """``relock.initial._mean_antenna``: (G, 3) mean antenna position [m] and mean boresight
    (unit) of each problem's reads; g_of_read (M,) the problem of each read (runs of a
    problem are summed in registers)."""
    acc = np.zeros((G, 7))                      # sums of pos (3), bore (3), count
    M = g_of_read.shape[0]
    i = 0
    while i < M:
        g = g_of_read[i]
        a0 = a1 = a2 = b0 = b1 = b2 = 0.0
        j = i
        while j < M and g_of_read[j] == g:
            a0 += pos[j, 0]
            a1 += pos[j, 1]
            a2 += pos[j, 2]
            b0 += bore[j, 0]
            b1 += bore[j, 1]
            b2 += bore[j, 2]
            j += 1
        acc[g, 0] += a0
        acc[g, 1] += a1
        acc[g, 2] += a2
        acc[g, 3] += b0
        acc[g, 4] += b1
        acc[g, 5] += b2
        acc[g, 6] += j - i
        i = j
    a = np.empty((G, 3))
    b = np.empty((G, 3))
    for g in range(G):
        m = max(acc[g, 6], 1.0)
        for c in range(3):
            a[g, c] = acc[g, c] / m
            b[g, c] = acc[g, 3 + c] / m
        nb = max(math.sqrt(b[g, 0] ** 2 + b[g, 1] ** 2 + b[g, 2] ** 2), 1e-12)
        for c in range(3):
            b[g, c] /= nb
    return a, b


@helper
def _wrap_pi(x: float) -> float:
    two_pi = 2.0 * np.pi
    return x - two_pi * math.floor((x + np.pi) / two_pi)


@helper
def _select(a: np.ndarray, n: int, kth: int, tmp: np.ndarray) -> float:
    """The kth smallest of a[:n] as ``np.partition`` orders it (NaN last); a is reordered,
    tmp (>= n,) scratch. Quickselect with a branch-free three-way partition."""
    m = 0
    for i in range(n):                          # the non-NaN values first
        x = a[i]
        a[m] = x
        m += x == x
    if kth >= m:
        return np.nan
    lo, hi = 0, m
    while hi - lo > 1:
        x0, x1, x2 = a[lo], a[lo + (hi - lo) // 2], a[hi - 1]
        piv = max(min(x0, x1), min(max(x0, x1), x2))   # median of three
        size = hi - lo
        nl, r = 0, size
        for i in range(lo, hi):                 # less to the front, greater to the back
            x = a[i]
            tmp[nl] = x
            nl += x < piv
            tmp[r - 1] = x
            r -= x > piv
        k = kth - lo
        if k < nl:
            for i in range(nl):
                a[lo + i] = tmp[i]
            hi = lo + nl
        elif k >= r:
            for i in range(r, size):
                a[lo + i] = tmp[i]
            lo = lo + r
        else:
            return piv
    return a[lo]


@jit
def refine_marks(p: np.ndarray, c: np.ndarray, pos: np.ndarray, k: np.ndarray,
                 y: np.ndarray, phase_w: np.ndarray, flip: np.ndarray, seg: np.ndarray,
                 pseg: np.ndarray, G: int, outlier_k: float, floor_rad: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The re-unwrapping and trimming of ``relock.fit._refine`` at the solution p (G, 3),
    c (S,): each read re-unwrapped to the model's branch (2 pi, pi where ``flip``), kept
    when its residual is within ``outlier_k`` robust sigmas (1.4826 median |r|, the lower
    median) or ``floor_rad``. Reads grouped by problem. Returns keep (M,) bool, y2 (M,) (the
    new branch where it moved by more than 1 rad, else y) and touched (G,) bool."""
    M = seg.shape[0]
    keep = np.ones(M, np.bool_)
    y2 = y.copy()
    r2 = np.empty(M)
    touched = np.zeros(G, np.bool_)
    cnt = np.zeros(G, np.int64)
    for i in range(M):
        cnt[pseg[seg[i]]] += 1
    nmax = 0
    for g in range(G):
        nmax = max(nmax, cnt[g])
    buf = np.empty(nmax)
    tmp = np.empty(nmax)
    i0 = 0
    for g in range(G):
        n = cnt[g]
        for i in range(i0, i0 + n):
            dx = p[g, 0] - pos[i, 0]
            dy = p[g, 1] - pos[i, 1]
            dz = p[g, 2] - pos[i, 2]
            pred = k[i] * max(math.sqrt(dx * dx + dy * dy + dz * dz), 1e-12) + c[seg[i]]
            r = phase_w[i] - pred
            yy = pred + 0.5 * _wrap_pi(2.0 * r) if flip[i] else pred + _wrap_pi(r)
            r2[i] = pred - yy
            buf[i - i0] = abs(r2[i])
            if abs(yy - y[i]) > 1.0:                 # moved to another branch
                y2[i] = yy
                touched[g] = True
        if n > 0:
            kth = (n - 1) // 2
            # short cut: if the median is surely above max |r| / (1.4826 k) no read is
            # trimmed, and the median itself is not needed (one counting pass)
            x_max = 0.0
            finite = True
            for i in range(n):
                x_max = max(x_max, buf[i])
                finite = finite and buf[i] == buf[i]
            if finite and outlier_k > 0:
                cut = x_max / (1.4826 * outlier_k) * (1.0 + 1e-12)
                below = 0
                for i in range(n):
                    below += buf[i] < cut
                if below <= kth:                    # the kth smallest is >= c
                    i0 += n
                    continue
            med = _select(buf, n, kth, tmp)
            thr = max(outlier_k * (1.4826 * med), floor_rad)
            for i in range(i0, i0 + n):
                if not abs(r2[i]) <= thr:
                    keep[i] = False
                    touched[g] = True
        i0 += n
    return keep, y2, touched


@helper
def _eigvals_sym3(a: np.ndarray, w: np.ndarray) -> None:
    """Eigenvalues, ascending, of the symmetric 3x3 a (cyclic Jacobi rotations on a copy)
    into w (3,); NaN if a is not finite."""
    m = a.copy()
    for i in range(3):
        for j in range(3):
            if not math.isfinite(m[i, j]):
                w[:] = np.nan
                return
    for _ in range(50):
        off = m[0, 1] ** 2 + m[0, 2] ** 2 + m[1, 2] ** 2
        diag = m[0, 0] ** 2 + m[1, 1] ** 2 + m[2, 2] ** 2
        if off <= 1e-36 * diag or off == 0.0:
            break
        for p, q in ((0, 1), (0, 2), (1, 2)):
            apq = m[p, q]
            if apq == 0.0:
                continue
            theta = (m[q, q] - m[p, p]) / (2.0 * apq)
            t = (1.0 if theta >= 0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
            c = 1.0 / math.sqrt(t * t + 1.0)
            s = t * c
            for k in range(3):                   # rotate columns p, q
                mkp, mkq = m[k, p], m[k, q]
                m[k, p] = c * mkp - s * mkq
                m[k, q] = s * mkp + c * mkq
            for k in range(3):                   # and rows p, q
                mpk, mqk = m[p, k], m[q, k]
                m[p, k] = c * mpk - s * mqk
                m[q, k] = s * mpk + c * mqk
    d0, d1, d2 = m[0, 0], m[1, 1], m[2, 2]
    lo = min(d0, d1, d2)
    hi = max(d0, d1, d2)
    w[0], w[1], w[2] = lo, d0 + d1 + d2 - lo - hi, hi


@jit
def gram_covariance(Sm: np.ndarray, B: np.ndarray, Dn: np.ndarray, pseg: np.ndarray,
                    sigma2: np.ndarray, cond_rtol: float
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``relock.solver.covariance`` from the reduced J^T J Sm (G, 3, 3), the segment sums of
    J B (S, 3), reads per segment Dn (S,), pseg (S,) and sigma2 (G,): (cov_p (G, 3, 3),
    var_c (S,), cov_pc (S, 3), singular (G,), eig_ratio (G,)); singular (eig_min / eig_max
    <= cond_rtol, not finite, or eig_max <= 0): inf."""
    G, S = Sm.shape[0], B.shape[0]
    cov_p = np.empty((G, 3, 3))
    inv = np.empty((G, 3, 3))
    singular = np.zeros(G, np.bool_)
    ratio = np.empty(G)
    w = np.empty(3)
    q = np.empty((3, 3))
    for g in range(G):
        for i in range(3):
            for j in range(3):
                q[i, j] = Sm[g, i, j]
        _eigvals_sym3(q, w)
        rt = w[0] / max(w[2], 1e-300)
        ratio[g] = rt
        sing = not (rt > cond_rtol) or not math.isfinite(rt) or not (w[2] > 0)
        singular[g] = sing
        if sing:
            for i in range(3):
                for j in range(3):
                    q[i, j] = 1.0 if i == j else 0.0
        c00 = q[1, 1] * q[2, 2] - q[1, 2] * q[2, 1]
        c01 = q[0, 2] * q[2, 1] - q[0, 1] * q[2, 2]
        c02 = q[0, 1] * q[1, 2] - q[0, 2] * q[1, 1]
        c11 = q[0, 0] * q[2, 2] - q[0, 2] * q[2, 0]
        c12 = q[0, 2] * q[1, 0] - q[0, 0] * q[1, 2]
        c22 = q[0, 0] * q[1, 1] - q[0, 1] * q[1, 0]
        det = q[0, 0] * c00 + q[0, 1] * (q[1, 2] * q[2, 0] - q[1, 0] * q[2, 2]) \
            + q[0, 2] * (q[1, 0] * q[2, 1] - q[1, 1] * q[2, 0])
        c10 = q[1, 2] * q[2, 0] - q[1, 0] * q[2, 2]
        c20 = q[1, 0] * q[2, 1] - q[1, 1] * q[2, 0]
        c21 = q[0, 1] * q[2, 0] - q[0, 0] * q[2, 1]
        if det == 0.0 or not math.isfinite(det):   # exactly singular (rounding noise)
            sing = True
            singular[g] = True
            c00 = c11 = c22 = det = 1.0
            c01 = c10 = c02 = c20 = c12 = c21 = 0.0
        idet = 1.0 / det
        inv[g, 0, 0] = c00 * idet
        inv[g, 1, 1] = c11 * idet
        inv[g, 2, 2] = c22 * idet
        inv[g, 0, 1] = inv[g, 1, 0] = 0.5 * (c01 + c10) * idet
        inv[g, 0, 2] = inv[g, 2, 0] = 0.5 * (c02 + c20) * idet
        inv[g, 1, 2] = inv[g, 2, 1] = 0.5 * (c12 + c21) * idet
        for i in range(3):
            for j in range(3):
                cov_p[g, i, j] = np.inf if sing else inv[g, i, j] * sigma2[g]
    var_c = np.empty(S)
    cov_pc = np.empty((S, 3))
    for s in range(S):
        g = pseg[s]
        n = max(Dn[s], 1.0)
        b0, b1, b2 = B[s, 0] / n, B[s, 1] / n, B[s, 2] / n
        i0 = inv[g, 0, 0] * b0 + inv[g, 0, 1] * b1 + inv[g, 0, 2] * b2
        i1 = inv[g, 1, 0] * b0 + inv[g, 1, 1] * b1 + inv[g, 1, 2] * b2
        i2 = inv[g, 2, 0] * b0 + inv[g, 2, 1] * b1 + inv[g, 2, 2] * b2
        if singular[g]:
            var_c[s] = np.inf
            cov_pc[s, 0] = cov_pc[s, 1] = cov_pc[s, 2] = np.inf
        else:
            var_c[s] = sigma2[g] * (1.0 / n + b0 * i0 + b1 * i1 + b2 * i2)
            cov_pc[s, 0] = -sigma2[g] * i0
            cov_pc[s, 1] = -sigma2[g] * i1
            cov_pc[s, 2] = -sigma2[g] * i2
    return cov_p, var_c, cov_pc, singular, ratio


# ---------------------------------------------------------------------------------------
# Autocorrelation of residuals along tracks (``relock.autocorrelation``)


@helper_fast
def _geyer_direct(x: np.ndarray, n: int, c0: float, acf: np.ndarray, have: int, lmax: int,
                  bias: float, max_lag: int) -> tuple[float, int, bool]:
    """Geyer's initial monotone sequence over lags 0..lmax of rho_l = acf_l / c0 (0 from lag
    n on), bias-corrected as (rho + bias) / (1 + bias) at lags < n; acf (>= max_lag + 1,)
    holds the lags computed so far (``have`` of them) and grows on demand by direct sums.
    Returns (1 + 2 sum, lags held, False if it needed a lag beyond max_lag)."""
    total = 0.0
    run_min = np.inf
    for m in range((lmax + 1) // 2):
        gamma = 0.0
        for l in (2 * m, 2 * m + 1):
            if l >= n:
                continue
            if l >= have:
                if l > max_lag:
                    return 0.0, have, False
                s = 0.0
                for i in range(n - l):
                    s += x[i] * x[i + l]
                acf[l] = s
                have = l + 1
            gamma += (acf[l] / c0 + bias) / (1.0 + bias)
        if not gamma > 0:
            break
        run_min = min(run_min, gamma)
        total += run_min
    return -1.0 + 2.0 * total, have, True


@jit_fast
def track_tau(r: np.ndarray, start: np.ndarray, n_k: np.ndarray, p_k: np.ndarray,
              cap: int, max_bias: float, max_lag: int) -> tuple[np.ndarray, np.ndarray]:
    """``relock.autocorrelation.track_tau`` with the lag sums summed directly, lag by lag,
    as far as Geyer's sequence goes (at most ``max_lag``): (tau (K,), done (K,) bool); a
    track not done needs the FFT path. The lag window of a track is the numpy path's: its
    own lags up to its length - 1 (and ``cap``), an even number of lags."""
    K = n_k.shape[0]
    tau = np.ones(K)
    done = np.ones(K, np.bool_)
    acf = np.empty(max_lag + 1)
    for k in range(K):
        n = n_k[k]
        if n <= 1:
            continue
        x = r[start[k]:start[k] + n]
        c0 = 0.0
        for i in range(n):
            c0 += x[i] * x[i]
        if not c0 > 0:
            continue
        lb = min(cap, n - 1)
        lmax = lb if (lb + 1) % 2 == 0 else lb - 1
        acf[0] = c0
        t_raw, have, ok = _geyer_direct(x, n, c0, acf, 1, lmax, 0.0, max_lag)
        if ok:
            t_raw = max(t_raw, 1.0)
            bias = min(max(p_k[k] * t_raw / n, 0.0), max_bias)
            t, have, ok = _geyer_direct(x, n, c0, acf, have, lmax, bias, max_lag)
        if ok:
            tau[k] = max(t, 1.0)
        else:
            done[k] = False
    return tau, done


@jit_fast
def chain_sums(x: np.ndarray, rho_in: np.ndarray, start: np.ndarray, n_k: np.ndarray
               ) -> np.ndarray:
    """``relock.autocorrelation.chain_sums``: y_i = sum_j prod(rho along i..j) x_j over the
    reads j of i's track, x (M, C); a forward and a backward recursion per track."""
    M, C = x.shape
    fwd = x.copy()
    bwd = x.copy()
    for k in range(start.shape[0]):
        a, n = start[k], n_k[k]
        for i in range(a + 1, a + n):
            for c in range(C):
                fwd[i, c] += rho_in[i] * fwd[i - 1, c]
        for i in range(a + n - 2, a - 1, -1):
            for c in range(C):
                bwd[i, c] += rho_in[i + 1] * bwd[i + 1, c]
    out = np.empty((M, C))
    for i in range(M):
        for c in range(C):
            out[i, c] = fwd[i, c] + bwd[i, c] - x[i, c]
    return out


# ---------------------------------------------------------------------------------------
# The incremental tracker's bookkeeping (``relock.tracker.IncrementalLocator``)


@jit
def add_read_stats(ti: np.ndarray, pos: np.ndarray, bore: np.ndarray, n_reads: np.ndarray,
                   mean6: np.ndarray, dirty: np.ndarray, scratch: np.ndarray
                   ) -> tuple[np.ndarray, bool]:
    """New reads of tags ti (K,) with antenna positions and boresights (K, 3): the running
    means mean6 (T, 6) [pos, bore], n_reads (T,) and dirty (T,) of the tags read, updated in
    place as ``add_read_rows`` does (per-tag sums in read order). scratch (T, 7) zeros
    (left zero). Returns (the tags read, ascending; whether one was read for the first
    time)."""
    K = ti.shape[0]
    T = n_reads.shape[0]
    for i in range(K):
        g = ti[i]
        scratch[g, 6] += 1.0
        for c in range(3):
            scratch[g, c] += pos[i, c]
            scratch[g, 3 + c] += bore[i, c]
    n_u = 0
    for g in range(T):
        if scratch[g, 6] > 0:
            n_u += 1
    u = np.empty(n_u, np.int64)
    j = 0
    newly = False
    for g in range(T):
        cnt = scratch[g, 6]
        if cnt > 0:
            u[j] = g
            j += 1
            n_old = float(n_reads[g])
            newly = newly or not n_old > 0
            n_new = n_old + cnt
            for c in range(6):
                mean6[g, c] = (mean6[g, c] * n_old + scratch[g, c]) / n_new
                scratch[g, c] = 0.0
            scratch[g, 6] = 0.0
            n_reads[g] += int(cnt)
            dirty[g] = True
    return u, newly


# ---------------------------------------------------------------------------------------
# Small checks and decompositions


@jit
def grouping_counts(pseg: np.ndarray, seg: np.ndarray, G: int) -> tuple[int, np.ndarray]:
    """``relock.solver._check_contiguous`` in one pass: (0 ok, 1 not sorted, 2 an id out of
    range, 3 an empty segment; the reads per segment (S,))."""
    S = pseg.shape[0]
    cnt = np.zeros(S, np.int64)
    M = seg.shape[0]
    for i in range(1, M):
        if seg[i] < seg[i - 1]:
            return 1, cnt
    for s in range(1, S):
        if pseg[s] < pseg[s - 1]:
            return 1, cnt
    if (M and (seg[0] < 0 or seg[M - 1] >= S)) or (S and (pseg[0] < 0 or pseg[S - 1] >= G)):
        return 2, cnt
    for i in range(M):
        cnt[seg[i]] += 1
    if M:
        for s in range(S):
            if cnt[s] == 0:
                return 3, cnt
    elif S:
        return 3, cnt
    return 0, cnt


@jit
def eigh_sym3(C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (G, 3), ascending, and unit eigenvectors (G, 3, 3) (columns, as
    ``np.linalg.eigh`` gives them; signs arbitrary) of symmetric 3x3 matrices C (G, 3, 3),
    by cyclic Jacobi rotations; NaN where C is not finite."""
    G = C.shape[0]
    w = np.empty((G, 3))
    V = np.empty((G, 3, 3))
    m = np.empty((3, 3))
    v = np.empty((3, 3))
    for g in range(G):
        fin = True
        for i in range(3):
            for j in range(3):
                m[i, j] = C[g, i, j]
                v[i, j] = 1.0 if i == j else 0.0
                fin = fin and math.isfinite(m[i, j])
        if not fin:
            w[g, :] = np.nan
            V[g, :, :] = np.nan
            continue
        for _ in range(50):
            off = m[0, 1] ** 2 + m[0, 2] ** 2 + m[1, 2] ** 2
            if off == 0.0 or off <= 1e-36 * (m[0, 0] ** 2 + m[1, 1] ** 2 + m[2, 2] ** 2):
                break
            for p, q in ((0, 1), (0, 2), (1, 2)):
                apq = m[p, q]
                if apq == 0.0:
                    continue
                theta = (m[q, q] - m[p, p]) / (2.0 * apq)
                t = (1.0 if theta >= 0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                for k in range(3):
                    mkp, mkq = m[k, p], m[k, q]
                    m[k, p] = c * mkp - s * mkq
                    m[k, q] = s * mkp + c * mkq
                for k in range(3):
                    mpk, mqk = m[p, k], m[q, k]
                    m[p, k] = c * mpk - s * mqk
                    m[q, k] = s * mpk + c * mqk
                for k in range(3):
                    vkp, vkq = v[k, p], v[k, q]
                    v[k, p] = c * vkp - s * vkq
                    v[k, q] = s * vkp + c * vkq
        o0, o1, o2 = 0, 1, 2                    # ascending order of the diagonal (stable)
        if m[o1, o1] < m[o0, o0]:
            o0, o1 = o1, o0
        if m[o2, o2] < m[o1, o1]:
            o1, o2 = o2, o1
            if m[o1, o1] < m[o0, o0]:
                o0, o1 = o1, o0
        for j, o in enumerate((o0, o1, o2)):
            w[g, j] = m[o, o]
            for i in range(3):
                V[g, i, j] = v[i, o]
    return w, V
