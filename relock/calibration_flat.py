"""The calibrated covariance on flat reads (the estimator's fast form), O(M) per batch.

``calibrated_position_covariance`` is the position block of ``relock.calibration``'s padded
``calibrated_covariance`` with the offsets eliminated (the Jacobian centred per segment), lag
sums by FFT (``relock.autocorrelation.track_tau``) and the path-shape term by a slot
recursion (``chain_sums``): O(M) instead of O(M P^2). Only this form has the path-scale term
(``path_scale_sigma``): the covariance of the shift an unmodelled relative excess path
length (a tag read through its carton) causes, from its prior and what the reads say.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from relock import dipole
from relock.autocorrelation import chain_sums, track_tau
from relock.config import CalibrationConfig
from relock.primitives import nan_to_num
from relock.sandwich import (
    CalibrationError,
    check_floors,
    finish,
    implausible_estimates,
    in_front_fraction,
    observable_inverse,
    rescale_variance,
    small_sample_cov,
)
from relock.tag_coupling import coupling_term

#: prior 1-sigma of an unmodelled relative excess path length: 0 is free space (see
#: ``relock.calibration.PACKAGED_PATH_SCALE_SIGMA``)
DEFAULT_PATH_SCALE_SIGMA = 0.0

_PI = np.array([0, 0, 0, 1, 1, 2])   # upper-triangle pairs xx, xy, xz, yy, yz, zz
_PJ = np.array([0, 1, 2, 1, 2, 2])


def _group_sums(group: np.ndarray, w: np.ndarray, n: int) -> np.ndarray:
    """(n, C) sums of the rows of w (M, C) by group (M,) ints in [0, n): one bincount over
    bins group * C + column, i.e. ``np.bincount(group, w[:, c], n)`` for every column c
    (each bin adds its rows in row order, from 0)."""
    C = w.shape[1]
    bins = (group[:, None] * C + np.arange(C)).ravel()
    return np.bincount(bins, np.ascontiguousarray(w).ravel(), n * C).reshape(n, C)


def _sym3(v6: np.ndarray) -> np.ndarray:
    """(n, 6) upper triangles xx, xy, xz, yy, yz, zz -> (n, 3, 3)."""
    out = np.empty((v6.shape[0], 3, 3))
    for q, (i, j) in enumerate(((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))):
        out[:, i, j] = out[:, j, i] = v6[:, q]
    return out


def calibrated_position_covariance(
    jac_p: np.ndarray,
    resid: np.ndarray,
    segment: np.ndarray,
    segment_tag: np.ndarray,
    sigma2: np.ndarray,
    *,
    track: np.ndarray | None = None,
    pose_sigma_m: float = CalibrationConfig.pose_sigma_m,
    height_sigma_m: float = CalibrationConfig.height_sigma_m,
    antenna_pos_m: np.ndarray | None = None,
    shape_sigma_m: float = CalibrationConfig.shape_sigma_m,
    shape_length_m: float = CalibrationConfig.shape_length_m,
    small_sample: bool = CalibrationConfig.small_sample,
    tag_pos_m: np.ndarray | None = None,
    boresight: np.ndarray | None = None,
    floor_z_m: float | None = 0.0,
    path_scale_sigma: float = DEFAULT_PATH_SCALE_SIGMA,
    between_tracks: bool = CalibrationConfig.between_tracks,
    cluster: np.ndarray | None = None,
    time_s: np.ndarray | None = None,
    polarisation: str = CalibrationConfig.polarisation,
    polarisation_axes: int = CalibrationConfig.polarisation_axes,
    polarisation_span_m: float = CalibrationConfig.polarisation_span_m,
    polarisation_profile_axes: int = CalibrationConfig.polarisation_profile_axes,
    coupling_radius_m: float = CalibrationConfig.coupling_radius_m,
    coupling_gain_dbi: float = CalibrationConfig.coupling_gain_dbi,
    coupling_span_m: float = CalibrationConfig.coupling_span_m,
    coupling_neighbours: int = CalibrationConfig.coupling_neighbours,
    k_rad_m: np.ndarray | None = None,
    group: np.ndarray | None = None,
    backend: str = "auto",
) -> np.ndarray:
    """Position block (T, 3, 3) [m^2] of the calibrated covariance for the phase model with
    one offset per segment, on flat reads (no padding, no offset columns).

    jac_p (M, 3): d residual / d tag position [rad/m]; resid (M,) [rad]; segment (M,) int
    offset id in [0, S); segment_tag (S,) int tag of each segment in [0, T); sigma2 (T,) the
    plain residual variance [rad^2] (sum r^2 / (n - P), P = 3 + segments). track (M,) int:
    the reads whose errors may be correlated (e.g. one antenna pass; segments nest in it),
    non-decreasing, read order within a track (None: track = segment, then ``segment`` must
    be non-decreasing). antenna_pos_m, boresight (M, 3); tag_pos_m (T, 3); other arguments
    as in ``calibrated_covariance``. coupling_*: the tag-to-tag coupling term
    (``relock.tag_coupling``; the other rows of tag_pos_m are the neighbours; needs
    antenna_pos_m and tag_pos_m), k_rad_m (M,) the reads' round-trip wavenumbers 4 pi /
    lambda [rad/m] (None: |jac_p|), group (T,) int the batch group of each tag (neighbours
    within one; None: one group). With the offsets eliminated (Schur complement) the
    sandwich needs only the Jacobian centred per segment: O(M) work instead of O(M P^2).
    path_scale_sigma: prior 1-sigma of an unmodelled relative excess path length (needs
    antenna_pos_m and tag_pos_m; 0: off), see ``_path_scale_term``. ``backend``: the
    autocorrelation and path-shape sums compiled or numpy (``relock.backend``).
    """
    check_floors(pose_sigma_m, height_sigma_m)
    if not (np.isfinite(path_scale_sigma) and path_scale_sigma >= 0):
        raise CalibrationError(f"calibration: path_scale_sigma must be >= 0, got "
                               f"{path_scale_sigma}")
    fr = _flat_reads(jac_p, resid, segment, segment_tag, sigma2, track)
    M, T = fr.r.shape[0], fr.T
    tau, s2_k, n_eff, n_fit, P_t = _flat_track_variances(fr, backend)
    gt, w_k, bread, cov, bad = _flat_sandwich(fr, tau, s2_k)
    if between_tracks and M:
        cl = None if cluster is None else np.asarray(cluster)
        if cl is not None and (cl.shape != (M,) or not np.issubdtype(cl.dtype, np.integer)):
            raise CalibrationError(f"calibration: cluster must be integer ({M},), got "
                                   f"{cl.shape}")
        ratio = between_track_ratio(fr, gt, w_k, bread, cl)
        cov = cov * np.maximum(ratio, 1.0)[:, None, None]
    bad = bad | ~(n_fit > 0)[:, None]
    if small_sample:
        cov, bad = small_sample_cov(cov, bad, n_eff, P_t)
    bad = bad | ~np.isfinite(fr.sigma2)[:, None]
    pos = None if antenna_pos_m is None else np.asarray(antenna_pos_m, dtype=np.float64)
    if pos is not None and pos.shape != (M, 3):
        raise CalibrationError(f"calibration: antenna_pos_m must be ({M}, 3), got {pos.shape}")
    if shape_sigma_m > 0 and pos is not None and M > 1:
        tm = None if time_s is None else np.asarray(time_s, dtype=np.float64)
        if tm is not None and tm.shape != (M,):
            raise CalibrationError(f"calibration: time_s must be ({M},), got {tm.shape}")
        cov = cov + _flat_shape_term(fr, gt, pos, bread, shape_sigma_m, shape_length_m,
                                     backend, tm)
    if path_scale_sigma > 0 and pos is not None and tag_pos_m is not None and M:
        tp0 = np.asarray(tag_pos_m, dtype=np.float64)
        if tp0.shape == (T, 3):
            diff = nan_to_num(tp0)[fr.ttag[fr.trk]] - pos          # p - a per read [m]
            cov = cov + _path_scale_term(fr.g, gt, fr.r, fr.sg, fr.S, fr.trk, fr.ttag, T, w_k,
                                         bread, diff, path_scale_sigma)
    if polarisation != "off" and pos is not None and tag_pos_m is not None \
            and boresight is not None and M:
        tp0 = np.asarray(tag_pos_m, dtype=np.float64)
        bs0 = np.asarray(boresight, dtype=np.float64)
        if tp0.shape == (T, 3) and bs0.shape == (M, 3):
            n_ax = polarisation_profile_axes if polarisation == "profile" else \
                polarisation_axes
            cov = cov + polarisation_term(fr, gt, bread, pos, bs0, tp0, polarisation,
                                          n_ax, polarisation_span_m, w_k)
    if coupling_radius_m > 0 and pos is not None and tag_pos_m is not None and M:
        tp0 = np.asarray(tag_pos_m, dtype=np.float64)
        if tp0.shape == (T, 3):
            kk = np.linalg.norm(fr.g, axis=1) if k_rad_m is None else \
                np.asarray(k_rad_m, dtype=np.float64)
            grp = None if group is None else np.asarray(group)
            if kk.shape != (M,) or (grp is not None and grp.shape != (T,)):
                raise CalibrationError(f"calibration: k_rad_m must be ({M},) and group "
                                       f"({T},)")
            cov = cov + coupling_term(gt, bread, fr.ttag[fr.trk], pos, kk, tp0,
                                      coupling_radius_m, coupling_gain_dbi,
                                      _height_span(fr, pos) >= coupling_span_m, grp,
                                      coupling_neighbours)
    cov[:, [0, 1, 2], [0, 1, 2]] += np.array([pose_sigma_m ** 2, pose_sigma_m ** 2,
                                              height_sigma_m ** 2])
    if tag_pos_m is not None:
        bad = bad | _flat_implausible(fr, tag_pos_m, pos, boresight, floor_z_m)[:, None]
    return finish(nan_to_num(cov, nan=0.0, posinf=0.0), bad)


@dataclass(frozen=True)
class _FlatReads:
    """Validated inputs of ``calibrated_position_covariance``, reads grouped by track."""

    g: np.ndarray        # (M, 3) d residual / d position [rad/m]
    r: np.ndarray        # (M,) residuals [rad]
    sg: np.ndarray       # (M,) segment of each read
    S: int
    T: int
    sigma2: np.ndarray   # (T,) plain residual variance [rad^2]
    stag: np.ndarray     # (S,) tag of each segment
    trk: np.ndarray      # (M,) track index of each read in [0, K), non-decreasing
    n_k: np.ndarray      # (K,) reads per track
    start: np.ndarray    # (K,) first read of each track
    ttag: np.ndarray     # (K,) tag of each track


def _height_span(fr: _FlatReads, pos: np.ndarray) -> np.ndarray:
    """(T,) the span of each tag's reads' antenna heights [m] (-inf: no read)."""
    tag_of = fr.ttag[fr.trk]
    zmax = np.full(fr.T, -np.inf)
    zmin = np.full(fr.T, np.inf)
    np.maximum.at(zmax, tag_of, pos[:, 2])
    np.minimum.at(zmin, tag_of, pos[:, 2])
    return zmax - zmin


def _flat_reads(jac_p: np.ndarray, resid: np.ndarray, segment: np.ndarray,
                segment_tag: np.ndarray, sigma2: np.ndarray, track: np.ndarray | None
                ) -> _FlatReads:
    g = np.asarray(jac_p, dtype=np.float64)
    r = np.asarray(resid, dtype=np.float64)
    sg = np.asarray(segment)
    stag = np.asarray(segment_tag)
    sigma2 = np.asarray(sigma2, dtype=np.float64)
    M, S, T = r.shape[0], stag.shape[0], sigma2.shape[0]
    trk_in = sg if track is None else np.asarray(track)
    for name, a in (("segment", sg), ("track", trk_in)):
        if a.shape != (M,) or not np.issubdtype(a.dtype, np.integer):
            raise CalibrationError(f"calibration: {name} must be integer ({M},), got {a.shape}")
    if g.shape != (M, 3):
        raise CalibrationError(f"calibration: jac_p must be ({M}, 3), got {g.shape}")
    if M and (sg.min() < 0 or sg.max() >= S):
        raise CalibrationError(f"calibration: segment ids must be in [0, {S})")
    if M and np.any(np.diff(trk_in) < 0):
        raise CalibrationError("calibration: reads must be grouped by track (non-decreasing)")
    if S and (not np.issubdtype(stag.dtype, np.integer) or stag.min() < 0 or stag.max() >= T):
        raise CalibrationError(f"calibration: segment_tag must be integer ids in [0, {T})")
    if not (np.isfinite(r).all() and np.isfinite(g).all()):
        raise CalibrationError("calibration: jac_p and resid must be finite")
    if M and np.any(stag[sg[1:]] != stag[sg[:-1]]) and \
            np.any((trk_in[1:] == trk_in[:-1]) & (stag[sg[1:]] != stag[sg[:-1]])):
        raise CalibrationError("calibration: a track spans two tags")
    _, trk = np.unique(trk_in, return_inverse=True)
    trk = trk.ravel().astype(np.int64)
    K = int(trk.max(initial=-1)) + 1
    n_k = np.bincount(trk, minlength=K).astype(np.int64)
    start = np.concatenate([[0], np.cumsum(n_k)[:-1]]).astype(np.int64)
    ttag = np.zeros(K, np.int64)
    if M:
        ttag[trk] = stag[sg]                                       # tag of each track
    return _FlatReads(g=g, r=r, sg=sg, S=S, T=T, sigma2=sigma2, stag=stag, trk=trk, n_k=n_k,
                      start=start, ttag=ttag)


def _flat_track_variances(fr: _FlatReads, backend: str = "auto") -> tuple[np.ndarray, ...]:
    """Per track: tau (K,) and the error variance s2_k (K,) [rad^2]; per tag: effective reads
    n_eff (T,), reads minus those the fit absorbed n_fit (T,), parameters P_t (T,)."""
    K, T, S = fr.n_k.size, fr.T, fr.S
    nk = fr.n_k.astype(np.float64)
    ss_k = np.bincount(fr.trk, fr.r * fr.r, K)
    n = np.bincount(fr.ttag, nk, T)
    ss = np.bincount(fr.ttag, ss_k, T)
    P_t = 3.0 + np.bincount(fr.stag, np.bincount(fr.sg, minlength=S) > 0, T)
    p_k = P_t[fr.ttag] * nk / np.where(n[fr.ttag] > 0, n[fr.ttag], 1.0)
    tau = track_tau(fr.r, fr.start, fr.n_k, p_k, backend=backend)
    n_eff = np.bincount(fr.ttag, nk / tau, T)
    n_fit, dof_factor = rescale_variance(fr.sigma2, n, P_t, n_eff, ss)
    with np.errstate(invalid="ignore", divide="ignore"):
        s2_k = np.where(fr.n_k > 0, ss_k / np.where(fr.n_k > 0, nk, 1.0), 0.0) * \
            dof_factor[fr.ttag]
    return tau, s2_k, n_eff, n_fit, P_t


def _flat_sandwich(fr: _FlatReads, tau: np.ndarray, s2_k: np.ndarray
                   ) -> tuple[np.ndarray, ...]:
    """The sandwich B (sum_k s2_k tau_k J_k^T J_k) B of the position with the offsets
    projected out: (Jacobian centred per segment (M, 3), per-track weights s2 tau (K,),
    bread B (T, 3, 3), covariance (T, 3, 3), unobservable (T, 3))."""
    g, sg, S, T = fr.g, fr.sg, fr.S, fr.T
    K = fr.n_k.size
    # Jacobian centred per segment: the offsets projected out
    n_s = np.maximum(np.bincount(sg, minlength=S), 1)
    # per-(group, column) sums by one bincount each (bins group * C + column; every bin
    # sums its rows in read order, as one bincount per column does)
    gbar = _group_sums(sg, g, S) / n_s[:, None]
    gt = g - gbar[sg]
    A_k = _group_sums(fr.trk, gt[:, _PI] * gt[:, _PJ], K)                      # (K, 6)
    w_k = nan_to_num(s2_k * tau, nan=0.0, posinf=0.0)
    jtj = _sym3(_group_sums(fr.ttag, A_k, T))
    meat = _sym3(_group_sums(fr.ttag, w_k[:, None] * A_k, T))
    bread, bad = observable_inverse(jtj)
    cov = np.einsum("tpa,tab,tbq->tpq", bread, meat, bread)
    cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
    return gt, w_k, bread, cov, bad


def between_track_ratio(fr: _FlatReads, gt: np.ndarray, w_k: np.ndarray, bread: np.ndarray,
                        cluster: np.ndarray | None = None) -> np.ndarray:
    """(T,) how much more the tracks of each tag disagree about its position than their own
    error model says: the Birge ratio Q / E[Q] of the track scores (1 where a tag has one
    track or no disagreement can be measured).

    Track k's score at the fit, u_k = J_k^T r_k (Jacobian centred per segment), is what the
    track alone would still pull the position by; the scores sum to zero over a tag. Under
    the per-track error model (s_k = J_k^T e_k independent across tracks, covariance
    M_k = s2_k tau_k A_k, A_k = J_k^T J_k) the fitted score u_k = s_k - A_k B sum_j s_j has
    covariance M_k - A_k B M_k - M_k B A_k + A_k B M B A_k (B = (sum A_k)^-1, M = sum M_k),
    so Q = sum_k u_k^T B u_k, the tracks' disagreement in the metric of the estimate's
    own covariance, has the expectation E[Q] = sum_k tr(B Cov u_k) exactly. Q / E[Q] > 1:
    the tracks' errors are larger or more alike within a track than the model says (a
    multipath or pose error that shifts a whole track), and the sandwich is scaled by it:
    a scalar (trace) form of the cluster-robust variance where it exceeds the model's.
    ``cluster`` (M,) int: tracks pooled per cluster (e.g. antenna height) first."""
    T = fr.T
    if cluster is None:
        K, grp, ctag = fr.n_k.size, fr.trk, fr.ttag
    else:                                      # tracks pooled per cluster (one tag each)
        _, grp = np.unique(fr.ttag[fr.trk] * (int(cluster.max(initial=0)) + 1)
                           + cluster, return_inverse=True)
        grp = grp.ravel()
        K = int(grp.max(initial=-1)) + 1
        ctag = np.zeros(K, np.int64)
        ctag[grp] = fr.ttag[fr.trk]
    wr = nan_to_num(w_k)[fr.trk]                                         # (M,)
    u = _group_sums(grp, gt * fr.r[:, None], K)                            # (K, 3)
    g2 = gt[:, _PI] * gt[:, _PJ]
    A = _sym3(_group_sums(grp, g2, K))                                     # (K, 3, 3)
    Mk = _sym3(_group_sums(grp, wr[:, None] * g2, K))
    Bk = bread[ctag]                                                       # (K, 3, 3)
    Mt = _sym3(_group_sums(ctag, Mk[:, _PI, _PJ], T))[ctag]                # (K, 3, 3)
    BA = np.einsum("kij,kjl->kil", Bk, A)
    BM = np.einsum("kij,kjl->kil", Bk, Mk)
    e_k = (np.einsum("kii->k", BM) - 2.0 * np.einsum("kij,kji->k", BA, BM)
           + np.einsum("kij,kjl,kli->k", BA, np.einsum("kij,kjl->kil", Bk, Mt), BA))
    q_k = np.einsum("ki,kij,kj->k", u, Bk, u)
    q = np.bincount(ctag, q_k, T)
    e = np.bincount(ctag, e_k, T)
    ref = np.bincount(ctag, np.einsum("kii->k", BM), T)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where((e > 1e-9 * ref) & np.isfinite(q), q / e, 1.0)
    return nan_to_num(ratio, nan=1.0, posinf=1.0)


def _flat_shape_term(fr: _FlatReads, gt: np.ndarray, pos: np.ndarray, bread: np.ndarray,
                     sigma_m: float, length_m: float, backend: str = "auto",
                     time_s: np.ndarray | None = None) -> np.ndarray:
    """``_shape_term`` on flat reads: the exponential kernel's sums along each track by
    ``chain_sums`` (O(M)), (T, 3, 3) [m^2].

    ``time_s`` (M,) read times [s]: the wandering error is the robot's, so one process for
    every antenna that reads a tag at a time; the kernel is then also chained along all of
    a tag's reads in time order (the horizontal step between consecutive reads of any
    antennas as the distance travelled), and the term is the larger of the two (the shared
    one plus the positive part of the difference): antennas stacked on one mast share
    their error, while reads that the time order cannot place on one path (clocks not
    aligned across antennas, antennas far apart on the robot) break the shared chain and
    leave the per-track term."""
    g, trk, T = fr.g, fr.trk, fr.T
    M = g.shape[0]
    tag_of = fr.ttag[trk]
    x = np.concatenate([gt * g[:, :1], gt * g[:, 1:2]], axis=1)     # (M, 6): h = x, y
    step = np.hypot(np.diff(pos[:, 0]), np.diff(pos[:, 1]))
    rho_in = np.zeros(M)
    rho_in[1:] = np.where(trk[1:] == trk[:-1], np.exp(-step / length_m), 0.0)
    y = chain_sums(x, rho_in, fr.start, fr.n_k, backend=backend)
    m = _shape_meat(x, y, tag_of, T)
    if time_s is not None and fr.n_k.size > fr.T:     # some tag has two tracks or more
        o = np.lexsort((time_s, tag_of))                               # by tag, then time
        po, to = pos[o], tag_of[o]
        step_o = np.hypot(np.diff(po[:, 0]), np.diff(po[:, 1]))
        rho_o = np.zeros(M)
        rho_o[1:] = np.where(to[1:] == to[:-1], np.exp(-step_o / length_m), 0.0)
        n_t = np.bincount(to, minlength=T).astype(np.int64)
        st = np.concatenate([[0], np.cumsum(n_t)[:-1]]).astype(np.int64)
        ys = np.empty_like(x)
        ys[o] = chain_sums(np.ascontiguousarray(x[o]), rho_o, st, n_t, backend=backend)
        d = _shape_meat(x, ys, tag_of, T) - m
        w, v = np.linalg.eigh(nan_to_num(d))
        m = m + np.einsum("tpk,tk,tqk->tpq", v, np.maximum(w, 0.0), v)
    return sigma_m ** 2 * np.einsum("tpa,tab,tbq->tpq", bread, m, bread)


def _shape_meat(x: np.ndarray, y: np.ndarray, tag_of: np.ndarray, T: int) -> np.ndarray:
    """(T, 3, 3): per tag, sum over h = x, y of x_h^T y_h (x, y (M, 6): the two horizontal
    components' columns side by side), symmetrised."""
    m0 = _group_sums(tag_of, (x[:, 0:3, None] * y[:, None, 0:3]).reshape(-1, 9), T)
    m3 = _group_sums(tag_of, (x[:, 3:6, None] * y[:, None, 3:6]).reshape(-1, 9), T)
    m = (m0 + m3).reshape(T, 3, 3)
    return 0.5 * (m + np.swapaxes(m, 1, 2))


def _flat_implausible(fr: _FlatReads, tag_pos_m: np.ndarray, pos: np.ndarray | None,
                      boresight: np.ndarray | None, floor_z_m: float | None) -> np.ndarray:
    """(T,) bool: no estimate, below the floor, or behind the antennas for most reads."""
    M, T = fr.r.shape[0], fr.T
    tp = np.asarray(tag_pos_m, dtype=np.float64)
    if tp.shape != (T, 3):
        raise CalibrationError(f"calibration: tag_pos_m must be {(T, 3)}, got {tp.shape}")
    implausible = implausible_estimates(tp, floor_z_m)
    if boresight is not None and pos is not None:
        bs = np.asarray(boresight, dtype=np.float64)
        if bs.shape != (M, 3):
            raise CalibrationError(f"calibration: boresight must be ({M}, 3), got {bs.shape}")
        frac = in_front_fraction(fr.ttag[fr.trk], nan_to_num(tp), pos, bs)
        implausible |= ~(frac >= 0.5)
    return implausible


def _path_scale_term(
    g: np.ndarray, gt: np.ndarray, r: np.ndarray, sg: np.ndarray, S: int, trk: np.ndarray,
    ttag: np.ndarray, T: int, w_k: np.ndarray, bread: np.ndarray, diff: np.ndarray,
    sigma: float,
) -> np.ndarray:
    """Covariance (T, 3, 3) [m^2] of the estimate from an unmodelled path-length scale.

    The phase of read i is modelled as k d_i + c; an electrical path (1 + e) d_i adds
    e k d_i = e J_i . (p - a_i) [rad], which the free-space fit turns into the shift
    e b, b = -B J^T j (j the scale column, offsets projected out per segment). What the
    reads say about e: its least-squares estimate from the residuals along the part of j
    the position cannot absorb (information I, variance of the estimate from the same
    per-track weights as the sandwich); combined with the prior N(0, sigma^2), the
    posterior mean m and variance v give the estimate's error b e with second moment
    b b^T (m^2 + v). Where the aperture separates scale from range (a pass on both sides
    of the tag) the data pin e down; where it does not (a one-sided or short aperture) the
    prior stays and the range CI widens.
    """
    gd = np.einsum("ij,ij->i", g, diff)            # k d_i [rad]: d residual / d e
    n_s = np.maximum(np.bincount(sg, minlength=S), 1)
    jc = gd - (np.bincount(sg, gd, S) / n_s)[sg]    # offsets projected out
    tag_of = ttag[trk]
    a_pk = np.stack([np.bincount(tag_of, gt[:, q] * jc, T) for q in range(3)], 1)  # (T, 3)
    b = -np.einsum("tpq,tq->tp", bread, a_pk)                                     # (T, 3)
    jp = jc + np.einsum("ij,ij->i", gt, b[tag_of])   # the part of j the position cannot absorb
    info = np.bincount(tag_of, jp * jp, T)
    noise = np.bincount(tag_of, w_k[trk] * jp * jp, T)  # per-track weights (s2 tau)
    proj = np.bincount(tag_of, jp * r, T)
    with np.errstate(invalid="ignore", divide="ignore"):
        e_hat = proj / info
        var_d = noise / (info * info)
        prec = 1.0 / sigma ** 2 + np.where((info > 0) & (var_d > 0), 1.0 / var_d, 0.0)
        mean = np.where((info > 0) & (var_d > 0), e_hat / var_d, 0.0) / prec
    second = mean * mean + 1.0 / prec
    return np.einsum("tp,tq->tpq", b, b) * nan_to_num(second)[:, None, None]


def polarisation_term(fr: _FlatReads, gt: np.ndarray, bread: np.ndarray, pos: np.ndarray,
                      boresight: np.ndarray, tag_pos_m: np.ndarray, prior: str,
                      n_axes: int, span_m: float = 0.0, w_k: np.ndarray | None = None
                      ) -> np.ndarray:
    """Second moment (T, 3, 3) [m^2] of the shift an unmodelled polarisation phase causes.

    A circularly polarised patch and a linear dipole tag add -2 arg(t.e) to the free-space
    phase (``relock.extras.polarisation_model``): t the dipole axis u across the arrival
    direction, e = x - j y the patch's circular vector. It changes along a pass as the
    arrival direction sweeps, and the part of it that looks like a position change (J's
    column space, the offsets projected out per segment) moves the estimate by
    b(u) = -B J^T dphi(u) without a trace in the residuals. Every antenna that reads the
    tag sees the same u, so the shift is shared and does not average down over antennas.
    u is unknown: its prior is "tag_plane" (uniform in the plane across the tag's mean
    arrival direction: a tag that faces the antennas) or "sphere" (uniform); the term is
    the mean of b b^T over ``n_axes`` axes of the prior. "profile": the "tag_plane" axes
    and both senses as a nuisance parameter of the fit (``relock.dipole.profile``, needs
    the per-track weights ``w_k`` (K,)): the mean of b b^T over the candidates the
    residuals cannot tell from the best one only. The patch's reference axis is
    taken as z x boresight (fixed to an antenna on a robot that only yaws); a roll about
    the boresight adds a constant per segment, which the offsets absorb, and the sense
    (RHCP or LHCP) only flips the sign of the phase. Tags whose reads' antenna heights span
    less than ``span_m`` [m] (one antenna's fit) get none (0: every tag); so does a tag
    whose mean arrival direction vanishes (read from opposite sides alike) under
    "tag_plane".
    """
    T, S = fr.T, fr.S
    tag_of = fr.ttag[fr.trk]
    zmax = np.full(T, -np.inf)
    zmin = np.full(T, np.inf)
    np.maximum.at(zmax, tag_of, pos[:, 2])
    np.minimum.at(zmin, tag_of, pos[:, 2])
    use = (zmax - zmin) >= span_m
    if not use.any():
        return np.zeros((T, 3, 3))
    if prior not in ("tag_plane", "sphere", "profile"):
        raise CalibrationError(f"calibration: polarisation={prior!r}; allowed: off, "
                               "tag_plane, sphere, profile")
    axes = dipole.candidate_axes(tag_of, pos, tag_pos_m, T,
                                 "sphere" if prior == "sphere" else "tag_plane", n_axes)
    q = dipole.coupling(pos, boresight, tag_pos_m, tag_of)
    if prior == "profile":
        w_read = np.zeros(fr.r.shape[0]) if w_k is None else nan_to_num(w_k)[fr.trk]
        prof = dipole.profile(gt, fr.r, fr.sg, S, tag_of, T, bread, w_read,
                              lambda: dipole.axis_phases(q, axes, tag_of, fr.sg, S))
        return nan_to_num(prof.term()) * use[:, None, None]
    m = np.zeros((T, 3, 3))
    for dphi in dipole.axis_phases(q, axes, tag_of, fr.sg, S):
        a_t = _group_sums(tag_of, gt * dphi[:, None], T)                  # (T, 3)
        sh = np.einsum("tpq,tq->tp", bread, a_t)
        m += sh[:, :, None] * sh[:, None, :]
    return nan_to_num(m / max(len(axes), 1)) * use[:, None, None]
