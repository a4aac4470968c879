"""Initial points of the solver: a closed form from the squared ranges, and aperture frames.

``linear_init`` (closed form) and ``aperture_frames`` work on the solver's arrays (reads
grouped by segment, segments by problem, as ``relock.solver.lm_solve`` takes them);
``initial_frames`` gives a ``ProblemSet``'s initial points (the closed form where the
aperture allows it, else a boresight / phase-curvature start), antenna heights and sides.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from relock.backend import use_numba
from relock.config import SolverConfig
from relock.primitives import cross3
from relock.problems import ProblemSet


def aperture_frames(pseg: np.ndarray, seg: np.ndarray, pos: np.ndarray, G: int,
                    backend: str = "auto"
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per problem: centre (3, G) and orthonormal axes u (principal direction of the antenna
    positions), v (horizontal, perpendicular to u), w = u x v, each (3, G).

    Moments by one ``np.add.reduceat`` over the reads (grouped by problem, as ``lm_solve``
    requires); the covariance is taken about a per-problem reference read, so large
    coordinates cost no precision. ``backend`` (``relock.backend``): the moments by the
    compiled pass (``relock.kernels.frame_moments``) or numpy."""
    g = pseg[seg]
    n = np.bincount(g, minlength=G)
    nn = np.maximum(n, 1).astype(np.float64)
    X = np.asarray(pos, np.float64).T                                    # (3, M) view
    S = np.zeros((9, G))
    if g.size and use_numba(backend):
        from relock.kernels import frame_moments

        err, ref, S = frame_moments(np.ascontiguousarray(g, np.int64),
                                    np.ascontiguousarray(pos, np.float64), int(G))
        if err:
            raise ValueError("aperture_frames: reads must be grouped by problem")
    elif g.size:
        if np.any(np.diff(g) < 0):
            raise ValueError("aperture_frames: reads must be grouped by problem")
        has = n > 0
        start = np.concatenate([[0], np.cumsum(n)[:-1]])[has]
        ref = np.zeros((3, G))
        ref[:, has] = X[:, start]
        P = np.empty((9, g.size))
        for j in range(3):                                  # 1-D passes
            np.subtract(X[j], ref[j][g], out=P[j])
        q = 3
        for i in range(3):
            for j in range(i, 3):
                np.multiply(P[i], P[j], out=P[q])
                q += 1
        S[:, has] = np.add.reduceat(P, start, axis=1)
    else:
        ref = np.zeros((3, G))
    m, C = _mean_cov(S, nn)
    return (ref + m, *_frame_axes(C))


# ---------------------------------------------------------------------------------------
# Closed-form initial point. With rho = y / k [m] and b_s = c_s / k, the model reads
# rho_i - b_s = |p - a_i|; squaring gives an equation linear in p, b_s and
# e_s = b_s^2 - |p|^2:   2 a_i . p - 2 rho_i b_s + e_s = |a_i|^2 - rho_i^2.
# A ground robot's antennas move in horizontal planes, so within one segment the height
# term is constant and goes into e_s: the linear system gives the in-plane coordinates, and
# each segment then gives the squared height difference (p_w - h_s)^2 to its antenna.
# Several antenna heights fix p_w linearly; one height leaves the mirror pair, of which the
# antenna tilt picks one.

def linear_init(pseg: np.ndarray, seg: np.ndarray, pos: np.ndarray, k: np.ndarray,
                y: np.ndarray, up: np.ndarray, min_out_m: float = 0.0,
                frames_only: bool = False,
                min_spread_m: float = SolverConfig.linear_min_spread_m,
                min_heights_m: float = SolverConfig.linear_min_heights_m,
                backend: str = "auto"
                ) -> tuple[tuple[np.ndarray, ...], np.ndarray, np.ndarray]:
    """Aperture frames and a closed-form position per problem from the squared ranges.

    Arrays as in ``lm_solve`` (reads grouped by segment, segments by problem, every
    segment non-empty); ``up`` (G,) +1/-1: the side of the aperture plane (along +z) the
    tag is on, used when all segments share one height; the height difference is then at
    least ``min_out_m`` [m]. Returns (frames as ``aperture_frames``, p (G, 3) [m], ok (G,)
    bool); ok is False for too few reads, a nearly straight aperture or a singular system
    (p is NaN there). One pass of segment sums about each problem's first read serves both.
    ``frames_only``: stop after the frames (p NaN, ok False). ``min_spread_m``: in-plane
    spread (std, both axes) the closed form needs [m]; ``min_heights_m``: spread (std) of
    the segment heights above which the height is solved linearly [m] (``SolverConfig``'s
    ``linear_min_spread_m`` and ``linear_min_heights_m``); ``backend``: the segment sums
    compiled or numpy (``relock.backend``).
    """
    pseg = np.asarray(pseg, np.int64)
    seg = np.asarray(seg, np.int64)
    S = pseg.shape[0]
    G = up.shape[0]
    cnt = np.bincount(seg, minlength=S)
    nseg = np.bincount(pseg, minlength=G)
    nread = np.bincount(pseg, weights=cnt, minlength=G).astype(np.int64)
    has = nseg > 0
    p = np.full((G, 3), np.nan)
    if seg.size == 0 or S == 0:
        return aperture_frames(pseg, seg, pos, G, backend), p, np.zeros(G, bool)
    start = np.concatenate([[0], np.cumsum(cnt)[:-1]]).astype(np.intp)
    pst = np.concatenate([[0], np.cumsum(nseg)[:-1]]).astype(np.intp)[has]
    X = np.asarray(pos, np.float64).T
    ref = np.zeros((3, G))
    ref[:, has] = X[:, start[pst]]
    if use_numba(backend):
        from relock.kernels import segment_sums

        Ss = segment_sums(np.asarray(pos, np.float64), np.asarray(k, np.float64),
                          np.asarray(y, np.float64), pseg, start, cnt, ref)
    else:
        Ss = _segment_sums(X, ref, nread, y, k, start)
    n = cnt.astype(np.float64)
    nn = np.maximum(nread, 1).astype(np.float64)
    # aperture frames from the per-problem first and second moments
    Pm = np.zeros((9, G))
    Pm[:, has] = np.add.reduceat(Ss[[0, 1, 2, 9, 10, 11, 12, 13, 14]], pst, axis=1)
    mg, Cg = _mean_cov(Pm, nn)
    fu, fv, fw = _frame_axes(Cg)
    frames = (ref + mg, fu, fv, fw)
    if frames_only:
        return frames, p, np.zeros(G, bool)
    # segment moments about the segment means; [1, rho] projected out of x and t
    mx, mr, mt = Ss[:3] / n, Ss[3] / n, Ss[4] / n
    C_rr = Ss[5] - n * mr * mr
    inv_rr = np.where(C_rr > 0, 1.0 / np.where(C_rr > 0, C_rr, 1.0), 0.0)
    C_xr = Ss[6:9] - n * mx * mr                          # (3, S)
    C_tr = Ss[15] - n * mt * mr
    T, ev, (eu, ev_, ew) = _projected_moments(Ss, n, nn, mx, C_xr, C_tr, inv_rr, pst, has,
                                              backend)
    # normal equations in the plane, columns 2 x.u and 2 x.v
    a_uu, a_uv, a_vv = 4 * _quad(T, eu, eu), 4 * _quad(T, eu, ev_), 4 * _quad(T, ev_, ev_)
    r_u = 2 * (T[6:9] * eu).sum(0)
    r_v = 2 * (T[6:9] * ev_).sum(0)
    det = a_uu * a_vv - a_uv * a_uv
    ok = has & (nread >= 6) & (ev[:, 1] > min_spread_m ** 2)
    ok &= det > 1e-12 * np.maximum(a_uu * a_vv, 1e-300)
    with np.errstate(all="ignore"):
        pu = (a_vv * r_u - a_uv * r_v) / det
        pv = (a_uu * r_v - a_uv * r_u) / det
        pp = pu * eu + pv * ev_                           # (3, G) in-plane, about ref
        pps = pp[:, pseg]
        b = -(C_tr - 2.0 * (C_xr * pps).sum(0)) * inv_rr / 2.0
        e = mt - 2.0 * (mx * pps).sum(0) + 2.0 * b * mr
        h = (mx * ew[:, pseg]).sum(0)                     # segment height along w
        D = b * b - e - (pu * pu + pv * pv)[pseg] + h * h  # (p_w - h_s)^2 per segment
        pw = _height(n, h, D, nn, pst, has, np.where(ew[2] >= 0, 1.0, -1.0) *
                     np.where(up >= 0, 1.0, -1.0), min_out_m, min_heights_m)
    ok &= np.isfinite(pu) & np.isfinite(pv) & np.isfinite(pw)
    qp = ref + pp + pw * ew
    p[ok] = qp.T[ok]
    return frames, p, ok


def _segment_sums(X: np.ndarray, ref: np.ndarray, nread: np.ndarray, y: np.ndarray,
                  k: np.ndarray, start: np.ndarray) -> np.ndarray:
    """(19, S) segment sums of [x (3), rho, t, rho^2, x rho (3), x x^T (6, upper), t rho,
    x t (3)] with x = a - ref (the problem's first read) [m], rho = y / k [m] and
    t = |x|^2 - rho^2; X (3, M) antenna positions, ref (3, G)."""
    W = np.empty((19, X.shape[1]))
    for j in range(3):                                   # x = a - ref (first read)
        np.subtract(X[j], np.repeat(ref[j], nread), out=W[j])
    rho, t, rho2 = W[3], W[4], W[5]
    np.divide(y, k, out=rho)
    np.multiply(rho, rho, out=rho2)
    np.multiply(W[0], W[0], out=t)
    t += W[1] * W[1]
    t += W[2] * W[2]
    t -= rho2
    for j in range(3):
        np.multiply(W[j], rho, out=W[6 + j])             # x rho
        np.multiply(W[j], t, out=W[16 + j])              # x t
    q = 9
    for i in range(3):
        for j in range(i, 3):
            np.multiply(W[i], W[j], out=W[q])            # x x^T (upper triangle)
            q += 1
    np.multiply(t, rho, out=W[15])                       # t rho
    return np.add.reduceat(W, start, axis=1)


_IX = ((0, 1, 2), (1, 3, 4), (2, 4, 5))   # (i, j) -> index of an upper-triangle 6-vector


def _projected_moments(Ss: np.ndarray, n: np.ndarray, nn: np.ndarray, mx: np.ndarray,
                       C_xr: np.ndarray, C_tr: np.ndarray, inv_rr: np.ndarray,
                       pst: np.ndarray, has: np.ndarray, backend: str = "auto"
                       ) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, ...]]:
    """Per problem (G): T (15, G) the sums over its segments of R_xx (6), R_xt (3) (the
    segment moments with [1, rho] projected out) and of the within-segment covariance (6);
    the eigenvalues (G, 3) of the pooled covariance and its axes u, v, w (each (3, G),
    largest spread first): the plane of motion is (u, v)."""
    S, G = Ss.shape[1], has.size
    R = np.empty((9, S))                                  # R_xx (6), R_xt (3)
    q = 0
    for i in range(3):
        for j in range(i, 3):
            R[q] = Ss[9 + q] - n * mx[i] * mx[j] - C_xr[i] * C_xr[j] * inv_rr
            q += 1
    mt = Ss[4] / n
    R[6:9] = Ss[16:19] - n * mx * mt - C_xr * (C_tr * inv_rr)
    # the plane of motion: eigenvectors of the pooled within-segment covariance
    Cw6 = np.empty((6, S))
    q = 0
    for i in range(3):
        for j in range(i, 3):
            Cw6[q] = Ss[9 + q] - n * mx[i] * mx[j]
            q += 1
    T = np.zeros((15, G))
    T[:, has] = np.add.reduceat(np.concatenate([R, Cw6]), pst, axis=1)
    Cw = np.empty((G, 3, 3))
    for i in range(3):
        for j in range(3):
            Cw[:, i, j] = T[9 + _IX[i][j]] / nn
    if use_numba(backend):   # the plane's basis only enters through its span and normal
        from relock.kernels import eigh_sym3

        ev, vec = eigh_sym3(Cw)
    else:
        ev, vec = np.linalg.eigh(Cw)
    return T, ev, (vec[:, :, 2].T, vec[:, :, 1].T, vec[:, :, 0].T)


def _quad(M6: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a^T M b per problem: M6 (>=6, G) upper triangles, a, b (3, G)."""
    out = np.zeros(M6.shape[1])
    for i in range(3):
        for j in range(3):
            out += a[i] * M6[_IX[i][j]] * b[j]
    return out


def _height(n: np.ndarray, h: np.ndarray, D: np.ndarray, nn: np.ndarray, pst: np.ndarray,
            has: np.ndarray, sign: np.ndarray, min_out_m: float, min_heights_m: float
            ) -> np.ndarray:
    """(G,) tag coordinate along w from each segment's squared height difference D (S,)
    [m^2] to its antenna at height h (S,) [m]: a weighted fit of D - h^2 = p_w^2 - 2 h p_w
    (linear in p_w) where the heights spread, else the mean height plus ``sign`` (G,) times
    the root of the mean D (at least ``min_out_m``)."""
    G = has.size
    Z = np.zeros((5, G))
    Z[:, has] = np.add.reduceat(np.stack([n, n * h, n * h * h, n * (D - h * h),
                                          n * h * (D - h * h)]), pst, axis=1)
    mh = Z[1] / nn
    var_h = Z[2] / nn - mh * mh
    cov_hd = Z[4] / nn - mh * Z[3] / nn
    pw_lin = -0.5 * cov_hd / var_h
    D_bar = (Z[3] + Z[2]) / nn - mh * mh              # mean D about the mean height
    pw_one = mh + sign * np.sqrt(np.maximum(D_bar, min_out_m ** 2))
    return np.where(var_h > min_heights_m ** 2, pw_lin, pw_one)


def _mean_cov(S9: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean (3, G) and covariance (G, 3, 3) from sums S9 (9, G) = [x, y, z, xx, xy, xz, yy,
    yz, zz] over n (G,) points."""
    m = S9[:3] / n
    C = np.empty((n.size, 3, 3))
    q = 3
    for i in range(3):
        for j in range(i, 3):
            C[:, i, j] = C[:, j, i] = S9[q] / n - m[i] * m[j]
            q += 1
    return m, C


def _frame_axes(C: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Axes u (principal), v (horizontal, perpendicular to u), w = u x v of covariances
    C (G, 3, 3); each (3, G)."""
    _, vec = np.linalg.eigh(C)
    u = vec[:, :, 2]
    v = cross3(np.array([0.0, 0.0, 1.0]), u)
    nv = np.linalg.norm(v, axis=1, keepdims=True)
    v = np.where(nv > 1e-6, v / np.maximum(nv, 1e-12), np.array([0.0, 1.0, 0.0]))
    w = cross3(u, v)
    return u.T.copy(), v.T.copy(), w.T.copy()


class Start(NamedTuple):
    """Initial state of a ``ProblemSet``'s G problems (``initial_frames``)."""

    p0: np.ndarray                  # (G, 3) initial positions [m]
    height_m: np.ndarray            # (G,) mean antenna height [m]
    side: np.ndarray                # (G,) +1 above / -1 below that height (the tilt's)
    horizontal: np.ndarray          # (G,) bool: horizontal mean boresight (side assumed)
    frames: tuple[np.ndarray, ...]  # ``aperture_frames``


def initial_frames(probs: ProblemSet, cfg: SolverConfig, p_given: np.ndarray | None = None
                   ) -> Start:
    """Initial points, antenna heights, half-space sides, horizontal flags and the aperture
    frames. ``p_given`` (G, 3) finite: the initial points are these (a copy); only heights,
    sides, flags and frames are computed.

    The closed form of ``linear_init`` where the aperture allows it (in the half-space the
    mean boresight's tilt selects when all reads share one antenna height). Elsewhere:
    ``_closest_approach_start``; then put in the half-space the mean boresight's tilt
    selects, at least ``init_min_height_m`` from the antenna height.
    """
    a_mean, b_mean = _mean_antenna(probs, cfg.backend)
    elev = np.arcsin(np.clip(b_mean[:, 2], -1, 1))
    horizontal = np.abs(elev) < np.deg2rad(cfg.horizontal_tol_deg)
    default = -1.0 if cfg.horizontal_side == "below" else 1.0
    side = np.where(horizontal, default, np.sign(b_mean[:, 2]))
    if cfg.tag_side is not None:           # known for every antenna, whatever its tilt
        side = np.full(side.shape, -1.0 if cfg.tag_side == "below" else 1.0)
    h = a_mean[:, 2]
    if p_given is not None:
        frames = linear_init(probs.pseg, probs.seg, probs.pos, probs.k, probs.y, side,
                             cfg.init_min_height_m, frames_only=True,
                             backend=cfg.backend)[0]
        return Start(np.array(p_given, dtype=np.float64), h, side, horizontal, frames)
    p0 = a_mean + cfg.init_range_m * b_mean
    frames, p_lin, ok = linear_init(probs.pseg, probs.seg, probs.pos, probs.k, probs.y, side,
                                    cfg.init_min_height_m,
                                    min_spread_m=cfg.linear_min_spread_m,
                                    min_heights_m=cfg.linear_min_heights_m,
                                    backend=cfg.backend)
    if probs.seg.size and not ok.all():
        gi, p = _closest_approach_start(probs, side, h, cfg)
        p0[gi] = p
    dz = side * (p0[:, 2] - h)
    p0[:, 2] = np.where(dz < cfg.init_min_height_m, h + side * cfg.init_min_height_m, p0[:, 2])
    p0[ok] = p_lin[ok]
    return Start(p0, h, side, horizontal, frames)


def _mean_antenna(probs: ProblemSet, backend: str = "auto"
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(G, 3) mean antenna position [m] and mean boresight (unit) of each problem's reads."""
    g = probs.pseg[probs.seg]
    G = probs.G
    if use_numba(backend):
        from relock.kernels import mean_antenna

        return mean_antenna(probs.pos, probs.bore, g, G)
    cnt_g = np.bincount(g, minlength=G)
    n = np.maximum(cnt_g, 1)[:, None]
    if g.size and cnt_g.min() > 0 and not np.any(g[1:] < g[:-1]):   # grouped: contiguous sums
        st = np.concatenate([[0], np.cumsum(cnt_g)[:-1]])
        # 1-D reductions per column (reduceat along axis 0 of an (M, 3) array is slow)
        a_mean = np.stack([np.add.reduceat(probs.pos[:, j], st) for j in range(3)], 1) / n
        b_mean = np.stack([np.add.reduceat(probs.bore[:, j], st) for j in range(3)], 1) / n
    else:
        a_mean = np.stack([np.bincount(g, probs.pos[:, j], G) for j in range(3)], 1) / n
        b_mean = np.stack([np.bincount(g, probs.bore[:, j], G) for j in range(3)], 1) / n
    b_mean /= np.maximum(np.linalg.norm(b_mean, axis=1, keepdims=True), 1e-12)
    return a_mean, b_mean


def _closest_approach_start(probs: ProblemSet, side: np.ndarray, h: np.ndarray,
                            cfg: SolverConfig) -> tuple[np.ndarray, np.ndarray]:
    """(problem index (n,), start (n, 3) [m]) of every problem with reads: the read of
    closest approach (smallest unwrapped phase in the problem's largest segment), moved
    along its boresight by the range from the phase curvature there
    (y ~ y_min + k |a - a_min|^2 / (2 R)), clamped to [0.2, 5] m (``_best_candidate``)."""
    S = probs.pseg.size
    cnt = np.bincount(probs.seg, minlength=S)
    start = np.concatenate([[0], np.cumsum(cnt)[:-1]])
    order = np.lexsort((-cnt, probs.pseg))
    first = np.ones(S, bool)
    first[1:] = probs.pseg[order][1:] != probs.pseg[order][:-1]
    big = order[first]                                   # largest segment per problem
    ymin = np.minimum.reduceat(probs.y, start)
    at_min = np.flatnonzero(probs.y == ymin[probs.seg])
    _, fi = np.unique(probs.seg[at_min], return_index=True)
    imin = np.zeros(S, np.int64)
    imin[probs.seg[at_min[fi]]] = at_min[fi]
    gi = probs.pseg[big]
    i0 = imin[big]
    # range from the curvature near the closest approach, within the big segments
    in_big = np.zeros(S, bool)
    in_big[big] = True
    sel = in_big[probs.seg]
    sg = probs.seg
    pmin = probs.pos[imin]                                   # (S, 3) closest approach
    u = np.zeros(sg.size)
    for j in range(3):                                       # 1-D passes, all reads
        dj = probs.pos[:, j] - pmin[sg, j]
        u += dj * dj
    v = probs.y - ymin[sg]
    w = sel & (u < 0.25)
    suv = np.bincount(sg, np.where(w, u * v, 0.0), S)[big]
    suu = np.bincount(sg, np.where(w, u * u, 0.0), S)[big]
    with np.errstate(all="ignore"):
        slope = suv / suu
        R = probs.k[i0] / (2.0 * slope)
    R = np.where(np.isfinite(R) & (R > 0), np.clip(R, 0.2, 5.0), cfg.init_range_m)
    return gi, _best_candidate(probs, gi, probs.pos[i0], probs.bore[i0], R, side[gi], h[gi],
                               cfg)


def _best_candidate(probs: ProblemSet, gi: np.ndarray, a0: np.ndarray, b0: np.ndarray,
                    R: np.ndarray, side: np.ndarray, h: np.ndarray, cfg: SolverConfig
                    ) -> np.ndarray:
    """Pick, per problem, the candidate with the least offset-projected cost on a quarter of
    the reads: ranges {R} + init_ranges_m x init_elevations_deg around the boresight b0 from
    a0 (rows indexed like ``gi``)."""
    G = probs.G
    bh = b0.copy()
    bh[:, 2] = 0.0
    nh = np.linalg.norm(bh, axis=1, keepdims=True)
    bh = np.where(nh > 1e-9, bh / np.maximum(nh, 1e-12), np.array([1.0, 0.0, 0.0]))
    el = np.arcsin(np.clip(b0[:, 2], -1, 1))
    cands = []
    for de in np.deg2rad(cfg.init_elevations_deg):
        e = el + de
        dvec = bh * np.cos(e)[:, None]
        dvec[:, 2] = np.sin(e)
        for rr in [R * f for f in cfg.init_range_factors] + [np.full_like(R, v)
                                                             for v in cfg.init_ranges_m]:
            c = a0 + rr[:, None] * dvec
            dz = side * (c[:, 2] - h)
            c[:, 2] = np.where(dz < cfg.init_min_height_m, h + side * cfg.init_min_height_m,
                               c[:, 2])
            cands.append(c)
    C = np.stack(cands)                                    # (H, G', 3)
    if C.shape[0] == 1:
        return C[0]
    full = np.full((C.shape[0], G, 3), np.nan)
    full[:, gi] = C
    sub = np.zeros(probs.seg.size, bool)
    sub[::4] = True
    seg = probs.seg[sub]
    g = probs.pseg[seg]
    pos, k, y = probs.pos[sub], probs.k[sub], probs.y[sub]
    S = probs.pseg.size
    ns = np.bincount(seg, minlength=S).astype(float)
    cost = np.empty((C.shape[0], G))
    for j in range(C.shape[0]):                            # loop over candidates only
        r = k * np.linalg.norm(full[j, g] - pos, axis=1) - y
        sr = np.bincount(seg, r, S)
        cost[j] = np.bincount(g, r * r, G) - np.bincount(probs.pseg, sr * sr / np.maximum(ns, 1), G)
    best = np.argmin(np.where(np.isfinite(cost[:, gi]), cost[:, gi], np.inf), axis=0)
    return C[best, np.arange(gi.size)]
