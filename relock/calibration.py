"""Calibrated covariance of Phase ReLock estimates for residuals correlated along the path.

The plain reliability metric of "Trajectory Planning of a Moving Robot Empowers 3D Localization
of RFID Tags with a Single Antenna" (Section III-A, eq. 8) is C = sigma^2 (J^T J)^-1: it assumes
independent phase errors. On a real robot the errors are not independent: multipath changes
slowly with the antenna position, so consecutive reads share nearly the same error, and the pose
error of the robot's own localisation is correlated over the whole pass. Both make the plain CI
far too narrow.

Method (an effective-sample-size sandwich, vectorised over tags, one loop over lags):

1. For every track (one antenna pass of one tag) the integrated autocorrelation time of the
   residuals in read order, tau = 1 + 2 sum_l rho_l, with the lag window chosen from the data by
   Geyer's initial monotone sequence (sum pairs rho_2m + rho_2m+1 while they stay positive and
   decreasing), after undoing the downward bias the fit puts into the residuals'
   autocorrelation (see `integrated_autocorrelation`). tau is the number of consecutive reads
   that carry one read's worth of independent information; clamped to >= 1 (never
   narrower than the plain CI).
2. Sandwich with per-track error variance and correlation:
   C = B (sum_k s2_k tau_k J_k^T J_k) B,  B = (J^T J)^-1.
   For a single track this is tau * sigma^2 (J^T J)^-1. The scalar-per-track form is the exact
   long-run covariance when J varies little over the correlation length (true for tags ~1 m
   away and correlation over a few cm of travel), is positive semi-definite by construction and
   keeps the null space of J^T J: a singular geometry stays singular.
3. The fit absorbs ~P effectively independent reads (tau P raw reads), so the residual
   variance is rescaled from sum r^2 / (n - P) to sum r^2 / (n - tau P).
4. Small sample: with N_eff = sum_k n_k / tau_k effectively independent reads, the 95% quantile
   is Student's t at N_eff - P degrees of freedom; C is scaled by (t / z)^2 so that the usual
   1.96 sqrt(diag C) is the 95% half-width. Fewer than P + 1 effective reads: infinite variance.
5. Pose floor: the antenna positions come from the robot's own localisation. A pose error that
   is constant over a pass is a rigid shift of the synthetic aperture, and the estimate shifts by
   exactly the same vector (the phase model is translation-equivariant), invisible to the
   residuals. Its covariance diag(s_h^2, s_h^2, s_z^2) is added to the position block.
6. Wandering path error (when the antenna positions are given): the localised path's shape is
   only known to ~2 cm; an Ornstein-Uhlenbeck error along the distance travelled is propagated
   exactly through the fit (B J^T S J B, S from the same Jacobian). It is what keeps a nearly
   straight pass, whose only "curvature" is localisation jitter, from looking confident.
   The flat form, given read times, also shares it across the antennas that read a tag at
   one time (it is the robot's error, not an antenna's).

Singular J^T J (straight path, too few reads, a tag exactly at the antenna height) gives an
infinite variance for every parameter touching the null space, never a tiny one.

Two plausibility helpers for the caller: `in_front_fraction` (an estimate behind its antenna's
plane for most reads is a wrong branch of the cost, not a location) and `mirror_half_width_m`
(a single antenna with a horizontal boresight and an assumed half-space cannot tell z from its
mirror about the antenna height).

This module holds the general padded form (`calibrated_covariance`, any parameters) and the
public names; the estimator's flat O(M) form is `relock.calibration_flat`, the autocorrelation
kernels `relock.autocorrelation`, the pieces both forms share `relock.sandwich`.
"""

from __future__ import annotations

import numpy as np

from relock.autocorrelation import track_tau
from relock.calibration_flat import DEFAULT_PATH_SCALE_SIGMA, calibrated_position_covariance
from relock.config import CalibrationConfig
from relock.primitives import Z95, nan_to_num
from relock.sandwich import (
    CalibrationError,
    check_floors,
    finish,
    implausible_estimates,
    in_front_fraction,
    mirror_half_width_m,
    observable_inverse,
    rescale_variance,
    small_sample_cov,
)

__all__ = [
    "CalibrationError",
    "in_front_fraction",
    "mirror_half_width_m",
    "calibrated_covariance",
    "calibrated_position_covariance",
    "effective_reads",
    "integrated_autocorrelation",
    "plain_covariance",
    "DEFAULT_POSE_SIGMA_M",
    "DEFAULT_HEIGHT_SIGMA_M",
    "DEFAULT_SHAPE_SIGMA_M",
    "DEFAULT_SHAPE_LENGTH_M",
    "DEFAULT_PATH_SCALE_SIGMA",
    "PACKAGED_PATH_SCALE_SIGMA",
]

# The defaults of the pose, height and path-shape terms (``relock.config.CalibrationConfig``,
# where each is explained).
DEFAULT_POSE_SIGMA_M = CalibrationConfig.pose_sigma_m
DEFAULT_HEIGHT_SIGMA_M = CalibrationConfig.height_sigma_m
DEFAULT_SHAPE_SIGMA_M = CalibrationConfig.shape_sigma_m
DEFAULT_SHAPE_LENGTH_M = CalibrationConfig.shape_length_m
# Prior 1-sigma of the relative excess of the electrical path over the geometric one
# (``DEFAULT_PATH_SCALE_SIGMA`` = 0 is free space: the phase model's k = 4 pi f / c exactly,
# tags on banners, in air). A tag read through its own carton or packaging (a dielectric slab
# of thickness t and index n between tag and aperture) has a phase path longer by
# (n - 1) t / cos(theta), nearly proportional to the distance: (n - 1) t / h of it at
# stand-off h, ~0.2 for 0.6 m of cardboard at 1.2 m. The free-space fit turns it into a range
# error the residuals cannot show, and a CI without this term misses it.
PACKAGED_PATH_SCALE_SIGMA = 0.2


def _check(
    jac: np.ndarray, resid: np.ndarray, mask: np.ndarray, sigma2: np.ndarray,
    track: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    jac = np.asarray(jac, dtype=np.float64)
    resid = np.asarray(resid, dtype=np.float64)
    mask = np.asarray(mask, dtype=bool)
    sigma2 = np.asarray(sigma2, dtype=np.float64)
    if jac.ndim != 3:
        raise CalibrationError(f"calibration: jac must be (T, N, P), got shape {jac.shape}")
    T, N, _ = jac.shape
    if resid.shape != (T, N) or mask.shape != (T, N):
        raise CalibrationError(
            f"calibration: resid and mask must be {(T, N)}, got {resid.shape} and {mask.shape}"
        )
    if sigma2.shape != (T,):
        raise CalibrationError(f"calibration: sigma2 must be ({T},), got {sigma2.shape}")
    if track is None:
        trk = np.zeros((T, N), dtype=np.int64)
    else:
        trk = np.asarray(track)
        if trk.shape != (T, N) or not np.issubdtype(trk.dtype, np.integer):
            raise CalibrationError(f"calibration: track must be integer {(T, N)}, got {trk.shape}")
        if trk.size and trk[mask].min(initial=0) < 0:
            raise CalibrationError("calibration: track ids must be >= 0")
        trk = trk.astype(np.int64)
    ok = mask & np.isfinite(resid) & np.all(np.isfinite(jac), axis=2)
    resid = np.where(ok, resid, 0.0)
    jac = np.where(ok[..., None], jac, 0.0)
    trk = np.where(ok, trk, 0)
    return jac, resid, ok, sigma2, trk


def _infer_tracks(jac: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """Track of every row from the offset columns (3:) of jac when they are indicator columns
    (one non-zero per valid row, the d(phase)/d(offset) = 1 of its own segment); else 0."""
    off = jac[:, :, 3:] != 0.0  # (T, N, P-3)
    one = off.sum(axis=2) == 1
    trk = np.argmax(off, axis=2).astype(np.int64)
    usable = np.all(one | ~ok, axis=1)  # (T,)
    return np.where(usable[:, None] & ok, trk, 0)


def _track_index(ok: np.ndarray, trk: np.ndarray) -> tuple[np.ndarray, int]:
    """Flat (tag, track) index of every row, (T, N), and the number of tracks per tag K."""
    K = int(trk.max(initial=0)) + 1
    T = ok.shape[0]
    idx = np.arange(T)[:, None] * K + trk
    return idx, K


def integrated_autocorrelation(
    resid: np.ndarray,
    mask: np.ndarray,
    track: np.ndarray | None = None,
    max_lag: int | None = None,
    n_params: int | np.ndarray = 4,
) -> np.ndarray:
    """Integrated autocorrelation time of the errors behind the residuals, (T, K), >= 1.

    resid, mask: (T, N) residuals [rad] in read order per tag, valid rows. track: (T, N) int
    track id (rows of a track in order; lags pair reads of the same track only; None = one
    track per tag). Tracks without reads get tau = 1. n_params: parameters the fit absorbed,
    scalar or (T,).

    The sample autocorrelation of fitted residuals is biased low: the fit absorbs about P
    effectively independent reads, which lowers every rho_l by b (1 - rho_l), b = P tau / n.
    The bias is undone, rho = (rho_hat + b) / (1 + b), in one step from the raw tau (b capped
    at 0.3, where the first-order correction stops being trustworthy); Geyer's initial
    monotone sequence picks the lag window. Lag sums per track by FFT (``_track_tau``), up
    to the track's own length - 1 (and ``max_lag``).
    """
    T, N = np.shape(resid)
    dummy = np.zeros((T, N, 1))
    _, r, ok, _, trk = _check(dummy, resid, mask, np.ones(T), track)
    idx, K = _track_index(ok, trk)
    M = T * K
    flat = idx[ok]                                   # valid rows, row-major: read order kept
    order = np.argsort(flat, kind="stable")          # grouped by (tag, track)
    n_k = np.bincount(flat, minlength=M).astype(np.int64)
    start = np.concatenate([[0], np.cumsum(n_k)[:-1]]).astype(np.int64)
    n_tag = n_k.reshape(T, K).sum(axis=1, keepdims=True).astype(np.float64)
    n_par = np.broadcast_to(np.asarray(n_params, dtype=np.float64), (T,))[:, None]
    p_k = (n_par * n_k.reshape(T, K) / np.where(n_tag > 0, n_tag, 1.0)).ravel()
    cap = 5000 if max_lag is None else int(max_lag)
    tau = track_tau(r[ok][order], start, n_k, p_k, cap=max(1, cap))
    return tau.reshape(T, K)


def effective_reads(
    resid: np.ndarray, mask: np.ndarray, track: np.ndarray | None = None
) -> np.ndarray:
    """Effective number of independent reads per tag, sum_k n_k / tau_k, (T,)."""
    T, N = np.shape(resid)
    dummy = np.zeros((T, N, 1))
    _, _, ok, _, trk = _check(dummy, resid, mask, np.ones(T), track)
    tau = integrated_autocorrelation(resid, mask, track)
    idx, K = _track_index(ok, trk)
    n = np.bincount(idx.ravel(), weights=ok.ravel().astype(np.float64), minlength=T * K)
    return (n.reshape(T, K) / tau).sum(axis=1)


def _shape_term(
    jac: np.ndarray, ok: np.ndarray, trk: np.ndarray, pos_m: np.ndarray, bread: np.ndarray,
    sigma_m: float, length_m: float,
) -> np.ndarray:
    """Covariance from a wandering error of the antenna positions along each pass, (T, P, P).

    Displacing the antenna of read i by delta_i changes its phase by -J_i[:3] . delta_i (the
    model depends on antenna minus tag only), so the estimate moves by B J^T (J[:, :3] delta).
    delta is a horizontal Ornstein-Uhlenbeck process in the distance travelled s [m]:
    Cov(delta_i, delta_j) = sigma_m^2 exp(-|s_i - s_j| / length_m) I_2, independent per track.
    The sum over read pairs is done exactly in O(N) by a forward and a backward recursion
    (a loop over read slots, vectorised over tags).
    """
    T, N, P = jac.shape
    step = np.linalg.norm(np.diff(pos_m[:, :, :2], axis=1), axis=2)  # (T, N-1)
    same = ok[:, 1:] & ok[:, :-1] & (trk[:, 1:] == trk[:, :-1])
    # reads are in order per tag but a track may interleave with another: chain only
    # consecutive rows of the same track (others are treated as uncorrelated)
    rho = np.where(same, np.exp(-step / length_m), 0.0)  # (T, N-1)
    out = np.zeros((T, P, P))
    for h in (0, 1):
        x = jac * (jac[:, :, h] * ok)[:, :, None]  # (T, N, P)
        fwd = np.empty_like(x)
        bwd = np.empty_like(x)
        fwd[:, 0] = x[:, 0]
        for i in range(1, N):
            fwd[:, i] = x[:, i] + rho[:, i - 1, None] * fwd[:, i - 1]
        bwd[:, N - 1] = x[:, N - 1]
        for i in range(N - 2, -1, -1):
            bwd[:, i] = x[:, i] + rho[:, i, None] * bwd[:, i + 1]
        y = fwd + bwd - x
        m = np.einsum("tnp,tnq->tpq", x, y)
        m = 0.5 * (m + np.swapaxes(m, 1, 2))
        out += sigma_m**2 * np.einsum("tpa,tab,tbq->tpq", bread, m, bread)
    return out


def plain_covariance(jac: np.ndarray, mask: np.ndarray, sigma2: np.ndarray) -> np.ndarray:
    """The paper's C = sigma^2 (J^T J)^-1, (T, P, P), infinite where J^T J is singular."""
    T, N = np.shape(mask)
    jac, _, ok, sigma2, _ = _check(jac, np.zeros((T, N)), mask, sigma2, None)
    jtj = np.einsum("tnp,tnq->tpq", jac, jac)
    bread, bad = observable_inverse(jtj)
    cov = bread * sigma2[:, None, None]
    bad = bad | ~np.isfinite(sigma2)[:, None]
    return finish(nan_to_num(cov, nan=0.0, posinf=0.0), bad)


def calibrated_covariance(
    jac: np.ndarray,
    resid: np.ndarray,
    mask: np.ndarray,
    sigma2: np.ndarray,
    *,
    track: np.ndarray | None = None,
    pose_sigma_m: float = DEFAULT_POSE_SIGMA_M,
    height_sigma_m: float = DEFAULT_HEIGHT_SIGMA_M,
    antenna_pos_m: np.ndarray | None = None,
    shape_sigma_m: float = DEFAULT_SHAPE_SIGMA_M,
    shape_length_m: float = DEFAULT_SHAPE_LENGTH_M,
    small_sample: bool = True,
    tag_pos_m: np.ndarray | None = None,
    boresight: np.ndarray | None = None,
    side_assumed: np.ndarray | None = None,
    floor_z_m: float | None = 0.0,
) -> np.ndarray:
    """Covariance of (x, y, z, offsets...) honest under residuals correlated along the path.

    jac: (T, N, P) Jacobian of the unwrapped-phase model [rad per unit parameter], padded per
    tag; the first three parameters are the tag position [m], the others offsets (all-zero
    padding columns allowed). resid: (T, N) residuals [rad]. mask: (T, N) valid rows.
    sigma2: (T,) the plain residual variance [rad^2] (sum r^2 / (n - P)).
    track: (T, N) int track id of each row (one per antenna pass / unwrapping segment;
    correlation is only estimated within a track). None: taken from the offset columns when
    they are indicator columns (each row has its own segment's d(phase)/d(offset) = 1), else
    one track per tag. Rows must be in read order within a track; tracks may interleave.
    pose_sigma_m, height_sigma_m: 1-sigma horizontal / vertical antenna position error common
    to a pass (0 for ground-truth poses). antenna_pos_m: (T, N, 3) antenna positions [m] of
    the rows; enables the wandering path-error term (shape_sigma_m rms, decorrelating over
    shape_length_m of travel). small_sample: Student-t correction at N_eff - P dof, folded
    into the covariance (so 1.96 sqrt(diag) is the 95% half-width; apply no t again).
    Plausibility (optional, needs antenna_pos_m): tag_pos_m (T, 3) the estimates [m]; with
    boresight (T, N, 3) an estimate behind its antennas' plane for most reads gets an infinite
    variance; below floor_z_m [m] (None: no floor) likewise; side_assumed (T,) bool marks
    single-antenna fits whose half-space was assumed (horizontal boresight, no prior): their
    z variance is raised so that the CI95 reaches the mirror about the mean antenna height.
    Returns (T, P, P); unobservable parameters get an infinite variance.
    """
    check_floors(pose_sigma_m, height_sigma_m)
    jac, r, ok, sigma2, trk = _check(jac, resid, mask, sigma2, track)
    T, N, P = jac.shape
    if track is None and P > 3:
        trk = _infer_tracks(jac, ok)
    order, jac, r, ok, trk = _by_track(jac, r, ok, trk)
    pos_sorted = None
    if antenna_pos_m is not None:
        pos = np.asarray(antenna_pos_m, dtype=np.float64)
        if pos.shape != (T, N, 3):
            raise CalibrationError(
                f"calibration: antenna_pos_m must be {(T, N, 3)}, got {pos.shape}"
            )
        pos_sorted = np.take_along_axis(pos, order[:, :, None], axis=1)
    # parameters actually used by each tag (padding adds all-zero offset columns)
    P_t = np.sum(np.any(jac != 0.0, axis=1), axis=1).astype(np.float64)  # (T,)
    wrow, n, n_eff, n_fit = _padded_track_weights(r, ok, trk, sigma2, P_t)
    jtj = np.einsum("tnp,tnq->tpq", jac, jac)
    meat = np.einsum("tn,tnp,tnq->tpq", wrow, jac, jac)
    bread, bad = observable_inverse(jtj)
    cov = np.einsum("tpa,tab,tbq->tpq", bread, meat, bread)
    cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
    bad = bad | ~(n_fit > 0)[:, None]
    if small_sample:
        cov, bad = small_sample_cov(cov, bad, n_eff, P_t)
    bad = bad | ~np.isfinite(sigma2)[:, None]
    if P >= 3 and shape_sigma_m > 0 and pos_sorted is not None:
        pos = np.where(ok[..., None], nan_to_num(pos_sorted), 0.0)
        cov = cov + _shape_term(jac, ok, trk, pos, bread, shape_sigma_m, shape_length_m)
    if P >= 3:
        floor = np.array([pose_sigma_m**2, pose_sigma_m**2, height_sigma_m**2])
        cov[:, [0, 1, 2], [0, 1, 2]] += floor
    if tag_pos_m is not None and P >= 3:
        tp = np.asarray(tag_pos_m, dtype=np.float64)
        if tp.shape != (T, 3):
            raise CalibrationError(f"calibration: tag_pos_m must be {(T, 3)}, got {tp.shape}")
        bs = None
        if boresight is not None and pos_sorted is not None:
            bs = np.asarray(boresight, dtype=np.float64)
            if bs.shape != (T, N, 3):
                raise CalibrationError(
                    f"calibration: boresight must be {(T, N, 3)}, got {bs.shape}"
                )
            bs = np.take_along_axis(bs, order[:, :, None], axis=1)
        bad = bad | _padded_implausible(tp, ok, pos_sorted, bs, floor_z_m)[:, None]
        if side_assumed is not None and pos_sorted is not None:
            cov = _mirror_z(cov, tp, ok, pos_sorted, n, side_assumed)
    return finish(nan_to_num(cov, nan=0.0, posinf=0.0), bad)


def _by_track(jac: np.ndarray, r: np.ndarray, ok: np.ndarray, trk: np.ndarray
              ) -> tuple[np.ndarray, ...]:
    """Rows grouped by track (stable: read order kept within a track), invalid rows last:
    (the order (T, N), jac, r, ok, trk in that order)."""
    order = np.argsort(np.where(ok, trk, np.iinfo(np.int64).max), axis=1, kind="stable")
    return (order, np.take_along_axis(jac, order[:, :, None], axis=1),
            np.take_along_axis(r, order, axis=1), np.take_along_axis(ok, order, axis=1),
            np.take_along_axis(trk, order, axis=1))


def _padded_track_weights(r: np.ndarray, ok: np.ndarray, trk: np.ndarray, sigma2: np.ndarray,
                          P_t: np.ndarray) -> tuple[np.ndarray, ...]:
    """Per read (T, N), the weight s2_k tau_k of its track (its error variance times its
    integrated autocorrelation time); per tag (T,): reads n, effective reads n_eff, and
    reads minus those the fit absorbed n_fit. The caller's sigma2 is spread over the tracks
    in proportion to their mean square residual."""
    T = r.shape[0]
    tau = integrated_autocorrelation(r, ok, trk, n_params=P_t)  # (T, K)
    idx, K = _track_index(ok, trk)
    flat = idx.ravel()
    n_k = np.bincount(flat, weights=ok.ravel().astype(np.float64), minlength=T * K).reshape(T, K)
    ss_k = np.bincount(flat, weights=(r * r).ravel(), minlength=T * K).reshape(T, K)
    n = n_k.sum(axis=1)
    ss = ss_k.sum(axis=1)
    n_eff = (n_k / tau).sum(axis=1)
    n_fit, dof_factor = rescale_variance(sigma2, n, P_t, n_eff, ss)
    with np.errstate(invalid="ignore", divide="ignore"):
        s2_k = np.where(n_k > 0, ss_k / np.where(n_k > 0, n_k, 1.0), 0.0) * dof_factor[:, None]
    wrow = np.take_along_axis((s2_k * tau), trk, axis=1) * ok  # (T, N) weight per read
    return wrow, n, n_eff, n_fit


def _padded_implausible(tp: np.ndarray, ok: np.ndarray, pos: np.ndarray | None,
                        bs: np.ndarray | None, floor_z_m: float | None) -> np.ndarray:
    """(T,) bool: no estimate tp (T, 3), below the floor, or behind the antennas (padded
    rows pos, bs (T, N, 3), valid where ok) for most reads."""
    implausible = implausible_estimates(tp, floor_z_m)
    if bs is not None and pos is not None:
        T, N = ok.shape
        rows = np.broadcast_to(np.arange(T)[:, None], (T, N))[ok]
        frac = in_front_fraction(rows, nan_to_num(tp), pos[ok], bs[ok])
        implausible |= ~(frac >= 0.5)
    return implausible


def _mirror_z(cov: np.ndarray, tp: np.ndarray, ok: np.ndarray, pos: np.ndarray, n: np.ndarray,
              side_assumed: np.ndarray) -> np.ndarray:
    """z variance of the single-antenna fits whose half-space was assumed raised so that the
    CI95 reaches the mirror about the mean antenna height."""
    T = tp.shape[0]
    sa = np.asarray(side_assumed, dtype=bool)
    if sa.shape != (T,):
        raise CalibrationError(f"calibration: side_assumed must be ({T},), got {sa.shape}")
    h = np.sum(np.where(ok, pos[:, :, 2], 0.0), axis=1) / np.maximum(n, 1)
    need = (mirror_half_width_m(tp[:, 2], h) / Z95) ** 2
    cov[:, 2, 2] = np.where(sa, np.maximum(cov[:, 2, 2], need), cov[:, 2, 2])
    return cov






























