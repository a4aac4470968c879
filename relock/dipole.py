"""The tag's dipole axis as a nuisance parameter of the fit: a profile over candidate axes.

A circularly polarised patch reading a linear dipole adds -2 arg(u.q) to the free-space phase
(``relock.extras.polarisation_model``; u the dipole axis, q the patch's circular vector
across the arrival direction). ``axis_phases`` gives that phase for candidate axes of a prior
(centred per segment: the offsets absorb its mean), ``profile`` fits each candidate to the
residuals of a free-space solve: with the term added to the model the residuals become
r + d (r = model - phase, d the candidate's phase), and one Gauss-Newton step from the
solution (the offsets projected out) moves the position by -B J^T d and leaves

    RSS(d) = |r + d|^2 - (J^T (r + d))^T B (J^T (r + d)),    B = (J^T J)^-1.

Candidates whose RSS is within chi-square(1) at 95 % of the effective error variance along
their difference from the best (the per-track weights s^2 tau of the calibrated CI, as the
basin check's threshold) are indistinguishable from it: the position's profile-likelihood
set is their shifts. The sense of the patches (RHCP or LHCP) only flips the sign of d, so
both signs are candidates: when no candidate stands out the set is symmetric about the
free-space solution and its second moment is ``relock.calibration_flat.polarisation_term``'s
average; when the data pick one axis the set shrinks to it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from relock.primitives import cross3, nan_to_num
from relock.sandwich import CalibrationError

#: chi-square(1) at 95 %: a candidate within this many effective error variances of the best
#: one's RSS is indistinguishable from it
CHI2_1_95 = 3.841458820694124


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.sqrt(np.einsum("...i,...i->...", v, v))
    return v / np.where(n > 0, n, 1.0)[..., None]


def _bins(group: np.ndarray, w: np.ndarray, n: int) -> np.ndarray:
    """(n, C) sums of the rows of w (M, C) by group (M,)."""
    C = w.shape[1]
    bins = (group[:, None] * C + np.arange(C)).ravel()
    return np.bincount(bins, np.ascontiguousarray(w).ravel(), n * C).reshape(n, C)


def candidate_axes(tag_of: np.ndarray, pos: np.ndarray, tag_pos_m: np.ndarray, T: int,
                   prior: str, n_axes: int) -> list[np.ndarray]:
    """``n_axes`` dipole axes (T, 3) each of the prior: "tag_plane" (evenly spaced half-turn
    in the plane across the tag's mean arrival direction) or "sphere" (a Fibonacci
    hemisphere, the same for every tag). tag_of (M,) tag of each read, pos (M, 3) antenna
    positions, tag_pos_m (T, 3) [m]."""
    if prior == "tag_plane":
        k = _unit(nan_to_num(tag_pos_m)[tag_of] - pos)
        nrm = _unit(-np.stack([np.bincount(tag_of, k[:, c], T) for c in range(3)], 1))
        ref = np.where((np.abs(nrm[:, 2]) < 0.9)[:, None], np.array([0.0, 0.0, 1.0]),
                       np.array([1.0, 0.0, 0.0]))
        e1 = _unit(cross3(nrm, ref))
        e2 = cross3(nrm, e1)
        ang = (np.arange(n_axes) + 0.5) * np.pi / n_axes
        return [np.cos(a) * e1 + np.sin(a) * e2 for a in ang]
    if prior == "sphere":
        i = np.arange(n_axes) + 0.5
        zz = 1.0 - i / n_axes
        ph = i * np.pi * (3.0 - np.sqrt(5.0))
        ss = np.sqrt(np.maximum(1.0 - zz * zz, 0.0))
        return [np.broadcast_to(np.array([ss[j] * np.cos(ph[j]), ss[j] * np.sin(ph[j]),
                                          zz[j]]), (T, 3)) for j in range(n_axes)]
    raise CalibrationError(f"calibration: polarisation prior {prior!r}; allowed: tag_plane, "
                           "sphere")


def coupling(pos: np.ndarray, boresight: np.ndarray, tag_pos_m: np.ndarray,
             tag_of: np.ndarray) -> np.ndarray:
    """(M, 3) complex q: the RHCP patch vector x - j y across the arrival direction, the
    reference axis x = z x boresight (x world for a vertical boresight)."""
    k = _unit(nan_to_num(tag_pos_m)[tag_of] - pos)
    b = _unit(boresight)
    x = cross3(np.array([0.0, 0.0, 1.0]), b)
    flat = np.einsum("ij,ij->i", x, x) < 1e-12                          # vertical boresight
    x[flat] = np.array([1.0, 0.0, 0.0])
    x = _unit(x - np.einsum("ij,ij->i", x, b)[:, None] * b)
    y = cross3(b, x)
    e = x - 1j * y
    return e - np.einsum("ij,ij->i", e, k)[:, None] * k


def axis_phases(q: np.ndarray, axes: list[np.ndarray], tag_of: np.ndarray, sg: np.ndarray,
                S: int) -> Iterator[np.ndarray]:
    """For each axis (T, 3) of ``axes``: the RHCP polarisation phase -2 arg(u.q) (M,) [rad],
    unwrapped about each segment's circular mean and centred per segment (sg (M,) segment
    of each read in [0, S))."""
    n_s = np.maximum(np.bincount(sg, minlength=S), 1)
    for u in axes:
        z = np.einsum("ij,ij->i", u[tag_of], q) ** 2                     # (M,) complex
        zn = z / np.maximum(np.abs(z), 1e-300)
        zbar = np.bincount(sg, zn.real, S) + 1j * np.bincount(sg, zn.imag, S)
        dphi = -np.angle(zn * np.conj(zbar[sg]))        # about the segment's circular mean
        yield dphi - (np.bincount(sg, dphi, S) / n_s)[sg]


@dataclass(frozen=True)
class DipoleProfile:
    """``profile``'s result; candidates c = (axis, sign) in the order axis-major, sign +1, -1."""

    rss: np.ndarray        # (T, C) linearised residual sum of squares with candidate c [rad^2]
    shift_m: np.ndarray    # (T, C, 3) position change that candidate's term causes [m]
    accepted: np.ndarray   # (T, C) bool: indistinguishable from the best candidate
    best: np.ndarray       # (T,) int index of the best candidate
    rss0: np.ndarray       # (T,) the residual sum of squares without a term [rad^2]

    def term(self) -> np.ndarray:
        """(T, 3, 3) [m^2]: the second moment of the accepted candidates' shifts (about the
        free-space solution, which stays the estimate)."""
        w = self.accepted / np.maximum(self.accepted.sum(axis=1, keepdims=True), 1)
        return np.einsum("tc,tci,tcj->tij", w, self.shift_m, self.shift_m)


def profile(gt: np.ndarray, r: np.ndarray, sg: np.ndarray, S: int, tag_of: np.ndarray,
            T: int, bread: np.ndarray, w_read: np.ndarray,
            phases: Callable[[], Iterator[np.ndarray]], q_chi2: float = CHI2_1_95
            ) -> DipoleProfile:
    """Profile the candidates' phases over each tag's reads.

    gt (M, 3) d residual / d position centred per segment [rad/m]; r (M,) residuals of the
    free-space solve (model - phase) [rad]; sg (M,) segment in [0, S); tag_of (M,) tag in
    [0, T); bread (T, 3, 3) (J^T J)^-1 of gt; w_read (M,) effective error variance of each
    read's track (s^2 tau) [rad^2]; ``phases()``: a fresh iterator over the candidate axes'
    phases ((M,) each, centred per segment; ``axis_phases``), called once per pass instead
    of holding A x M floats; ``q_chi2``: the indistinguishability threshold."""
    axes_iter = phases

    n_s = np.maximum(np.bincount(sg, minlength=S), 1)
    rc = r - (np.bincount(sg, r, S) / n_s)[sg]
    b0 = _bins(tag_of, gt * rc[:, None], T)                              # (T, 3) J^T r
    rr = np.bincount(tag_of, rc * rc, T)
    rss0 = rr - np.einsum("ti,tij,tj->t", b0, bread, b0)
    rss_l, sh_l = [], []
    for d in axes_iter():
        bd = _bins(tag_of, gt * d[:, None], T)                           # (T, 3) J^T d
        rd = np.bincount(tag_of, rc * d, T)
        dd = np.bincount(tag_of, d * d, T)
        for s in (1.0, -1.0):
            b = b0 + s * bd
            rss_l.append(rr + 2.0 * s * rd + dd - np.einsum("ti,tij,tj->t", b, bread, b))
            sh_l.append(-s * np.einsum("tij,tj->ti", bread, bd))
    rss = nan_to_num(np.stack(rss_l, 1), nan=np.inf)                  # (T, C)
    shift = np.stack(sh_l, 1)                                            # (T, C, 3)
    C = rss.shape[1]
    best = np.argmin(rss, axis=1) if C else np.zeros(T, np.int64)
    # the best candidate's phase per read, then each candidate's distance from it
    d_best = np.zeros(r.shape[0])
    ba, bs = best // 2, np.where(best % 2 == 0, 1.0, -1.0)
    for a, d in enumerate(axes_iter()):
        on = ba[tag_of] == a
        d_best[on] = bs[tag_of][on] * d[on]
    accepted = np.zeros((T, C), bool)
    for a, d in enumerate(axes_iter()):
        for j, s in enumerate((1.0, -1.0)):
            c = 2 * a + j
            dlt = s * d - d_best
            bl = _bins(tag_of, gt * dlt[:, None], T)
            proj = dlt - np.einsum("ij,ij->i", gt, np.einsum("tij,tj->ti", bread, bl)[tag_of])
            p2 = proj * proj
            num = np.bincount(tag_of, w_read * p2, T)
            den = np.bincount(tag_of, p2, T)
            with np.errstate(invalid="ignore", divide="ignore"):
                s2_eff = np.where(den > 0, num / den, 0.0)
            excess = rss[:, c] - rss[np.arange(T), best]
            accepted[:, c] = (excess <= q_chi2 * nan_to_num(s2_eff)) | (c == best)
    return DipoleProfile(rss=rss, shift_m=nan_to_num(shift), accepted=accepted,
                         best=best, rss0=rss0)


@dataclass(frozen=True)
class CandidateFit:
    """``fit_candidates``' result; candidates c = (axis, sign) axis-major, sign +1, -1."""

    p_m: np.ndarray       # (G, C, 3) position fitted with candidate c's phase [m]
    rss: np.ndarray       # (G, C) residual sum of squares there [rad^2]
    best: np.ndarray      # (G,) int index of the least-RSS candidate
    axes: np.ndarray      # (A, G, 3) the candidate axes (C = 2 A)


def fit_candidates(pseg: np.ndarray, seg: np.ndarray, pos: np.ndarray, bore: np.ndarray,
                   k: np.ndarray, y: np.ndarray, p0: np.ndarray,
                   axes: list[np.ndarray] | None = None, n_axes: int = 12,
                   iters: int = 50, step_max_m: float = 0.05, tol_m: float = 1e-10,
                   z_bounds: np.ndarray | None = None) -> CandidateFit:
    """Fit every problem's position once per dipole candidate, the candidate's phase in the
    model: phi = k |p - a| + s (-2 arg(u.q(p))) + c per segment (u the axis, s = +1 for an
    RHCP patch, -1 for LHCP), by Gauss-Newton with the offsets projected out (the
    polarisation phase's slow change with p left out of the Jacobian: the fixed point is
    the least-squares solution's, the steps only converge more slowly), steps capped at
    ``step_max_m`` [m].

    pseg (S,) problem of each segment; seg (M,) segment of each read (reads in time order
    within a segment); pos, bore (M, 3) antenna positions [m] and boresights; k (M,)
    [rad/m]; y (M,) unwrapped phases [rad]; p0 (G, 3) start [m]; ``axes``: candidate axes
    (G, 3) each (None: ``n_axes`` of the "tag_plane" prior at p0); ``z_bounds`` (G, 2)
    [m]: lo <= z <= hi per problem (projected steps; None or +-inf: free)."""
    pseg = np.asarray(pseg, np.int64)
    seg = np.asarray(seg, np.int64)
    G, S = p0.shape[0], pseg.shape[0]
    g = pseg[seg]
    ax = candidate_axes(g, pos, p0, G, "tag_plane", n_axes) if axes is None else axes
    zb = None if z_bounds is None else np.asarray(z_bounds, np.float64)
    n_s = np.maximum(np.bincount(seg, minlength=S), 1)
    first = np.ones(seg.size, bool)
    first[1:] = seg[1:] != seg[:-1]

    def centred(v: np.ndarray) -> np.ndarray:
        return v - (np.bincount(seg, v, S) / n_s)[seg]

    def resid(p: np.ndarray, u: np.ndarray, s: float) -> tuple[np.ndarray, np.ndarray]:
        diff = p[g] - pos
        d = np.maximum(np.sqrt(np.einsum("ij,ij->i", diff, diff)), 1e-12)
        z = np.einsum("ij,ij->i", u[g], coupling(pos, bore, p, g)) ** 2
        pol = -np.angle(z)
        step = np.diff(pol, prepend=pol[:1])
        step[first] = 0.0               # continuous along each segment, offsets free
        pol = np.cumsum(step - 2.0 * np.pi * np.round(step / (2.0 * np.pi)))
        r = centred(k * d + s * pol - y)
        J = diff * (k / d)[:, None]
        return r, np.stack([centred(J[:, c]) for c in range(3)], 1)

    ps, rs = [], []
    for u in ax:
        for s in (1.0, -1.0):
            p = np.array(p0, dtype=np.float64)
            for _ in range(iters):
                r, J = resid(p, u, s)
                jtj = _bins(g, J[:, _I] * J[:, _J], G).reshape(G, 3, 3)
                jtr = _bins(g, J * r[:, None], G)
                dp = -np.linalg.solve(jtj + 1e-12 * np.eye(3), jtr[..., None])[..., 0]
                nrm = np.linalg.norm(dp, axis=1)
                dp *= np.minimum(1.0, step_max_m / np.maximum(nrm, 1e-300))[:, None]
                p = p + nan_to_num(dp)
                if zb is not None:
                    p[:, 2] = np.clip(p[:, 2], zb[:, 0], zb[:, 1])
                if np.all(~(nrm > tol_m)):
                    break
            r, _ = resid(p, u, s)
            ps.append(p)
            rs.append(np.bincount(g, r * r, G))
    p_m = np.stack(ps, 1)
    rss = nan_to_num(np.stack(rs, 1), nan=np.inf)
    return CandidateFit(p_m=p_m, rss=rss, best=np.argmin(rss, axis=1), axes=np.stack(ax))


_I = np.array([0, 0, 0, 1, 1, 1, 2, 2, 2])
_J = np.array([0, 1, 2, 0, 1, 2, 0, 1, 2])
