"""Correlation of residuals along a track: integrated autocorrelation times and the row
sums of an exponential correlation kernel, for many tracks at once (numpy, or the compiled
kernels of ``relock.kernels``).

A *track* is a run of reads whose errors may be correlated (one antenna pass of one tag),
given as contiguous rows of a flat array: ``start`` (K,) its first row, ``n_k`` (K,) its
reads. ``track_tau`` is the integrated autocorrelation time tau = 1 + 2 sum_l rho_l of the
errors behind fitted residuals (fit-bias corrected, lag window by Geyer's initial monotone
sequence, lag sums by FFT or, compiled, directly); ``chain_sums`` the sums that an
Ornstein-Uhlenbeck error along each track needs (``relock.calibration``'s path-shape term).
"""

from __future__ import annotations

import numpy as np

from relock.backend import use_numba

__all__ = ["MAX_BIAS", "chain_sums", "geyer_tau", "track_tau"]


def geyer_tau(rho: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Geyer's initial monotone sequence estimate of 1 + 2 sum rho_l; rho (M, L+1), rho_0 = 1.

    Returns tau (M,) and whether the sequence ended (a non-positive pair) within the lags given.
    """
    M, L1 = rho.shape
    if L1 % 2:
        rho = rho[:, :-1]
    gamma = rho[:, 0::2] + rho[:, 1::2]  # (M, m)
    keep = np.cumprod(gamma > 0, axis=1).astype(bool)
    gamma = np.minimum.accumulate(np.where(keep, gamma, 0.0), axis=1)
    return -1.0 + 2.0 * np.sum(np.where(keep, gamma, 0.0), axis=1), ~keep[:, -1]


# largest fit-induced autocorrelation bias corrected (first order in b: valid for b << 1)
MAX_BIAS = 0.3


#: the compiled path sums lags directly up to this lag; a track whose sequence goes on
#: longer takes the FFT path
DIRECT_MAX_LAG = 256


def track_tau(r: np.ndarray, start: np.ndarray, n_k: np.ndarray, p_k: np.ndarray,
              cap: int = 5000, backend: str = "auto") -> np.ndarray:
    """Integrated autocorrelation time per track, (K,) >= 1 (the method of
    ``relock.calibration.integrated_autocorrelation``: fit-bias correction, Geyer's monotone
    sequence), with the lag sums of each track by FFT and lags only up to the track's
    length - 1 (and ``cap``), an even number of lags (Geyer's pairs), whatever the other
    tracks given.

    r (M,) residuals [rad] grouped by track (read order within a track); start, n_k (K,)
    first row and reads of each track; p_k (K,) parameters the fit absorbed, per track.
    ``backend`` (``relock.backend``): the compiled path sums the lags directly, as far as
    the sequence goes (``DIRECT_MAX_LAG``; longer ones by FFT), the same values within
    rounding."""
    n_k = np.asarray(n_k, np.int64)
    if use_numba(backend) and n_k.size:
        from relock.kernels import track_tau as direct

        tau, done = direct(np.ascontiguousarray(r, np.float64), np.asarray(start, np.int64),
                           n_k, np.asarray(p_k, np.float64), int(cap), MAX_BIAS,
                           DIRECT_MAX_LAG)
        if not done.all():
            rest = ~done
            tau[rest] = _track_tau_fft(r, start, n_k, p_k, cap, rest)[rest]
        return tau
    return _track_tau_fft(r, start, n_k, p_k, cap, None)


def _track_tau_fft(r: np.ndarray, start: np.ndarray, n_k: np.ndarray, p_k: np.ndarray,
                   cap: int, only: np.ndarray | None) -> np.ndarray:
    """``track_tau`` by FFT, of the tracks ``only`` (K,) bool (None: all; the others 1)."""
    K = n_k.size
    tau = np.ones(K)
    nfft = 2 ** np.ceil(np.log2(np.maximum(2 * n_k, 2))).astype(np.int64)
    for v in np.unique(nfft[n_k > 1] if only is None else nfft[(n_k > 1) & only]):
        grp = (nfft == v) & (n_k > 1)
        Lb = int(min(cap, n_k[grp].max() - 1))          # the longest window of the group
        ids = np.flatnonzero(grp if only is None else grp & only)
        n = n_k[ids]
        # each track's own window: lags up to min(cap, n - 1), an even number of lags
        # (Geyer's pairs), whatever the other tracks of the batch
        own = np.minimum(cap, n - 1)
        own = np.where(own % 2 == 1, own, own - 1)
        rows = np.repeat(np.arange(ids.size), n)
        cols = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
        X = np.zeros((ids.size, int(v)))
        X[rows, cols] = r[np.repeat(start[ids], n) + cols]
        F = np.fft.rfft(X, axis=1)
        acf = np.fft.irfft(F.real ** 2 + F.imag ** 2, n=int(v), axis=1)[:, :Lb + 1]
        c0 = acf[:, 0]
        live = c0 > 0
        lag = np.arange(Lb + 1)[None, :]
        inside = lag <= own[:, None]
        rho = np.where(inside, acf / np.where(live, c0, 1.0)[:, None], 0.0)
        tau_raw, _ = geyer_tau(rho)
        tau_raw = np.maximum(tau_raw, 1.0)
        bias = np.clip(p_k[ids] * tau_raw / n, 0.0, MAX_BIAS)[:, None]
        t, _ = geyer_tau(np.where(inside, (rho + bias) / (1.0 + bias), 0.0))
        tau[ids] = np.where(live, np.maximum(t, 1.0), 1.0)
    return tau


def chain_sums(x: np.ndarray, rho_in: np.ndarray, start: np.ndarray, n_k: np.ndarray,
               backend: str = "auto") -> np.ndarray:
    """y_i = sum_j prod(rho along i..j) x_j over the reads j of i's track (the exponential
    kernel's row sums), for x (M, C) grouped by track; rho_in (M,) the factor between read
    i - 1 and read i (0 at a track's first read). A loop over read slots, vectorised over
    tracks (longest first); ``backend``: or the compiled recursion per track."""
    if use_numba(backend):
        from relock.kernels import chain_sums as chains

        return chains(np.ascontiguousarray(x, np.float64), np.asarray(rho_in, np.float64),
                      np.asarray(start, np.int64), np.asarray(n_k, np.int64))
    order = np.argsort(-n_k, kind="stable")
    st, ln = start[order], n_k[order]
    L = int(ln.max(initial=0))
    live = np.searchsorted(-ln, -np.arange(L + 1), side="left")   # tracks longer than j
    # Reads in slot-major order (slot j of every live track, longest track first): slot j's
    # reads are one contiguous run, and its first live[j + 1] rows pair with slot j + 1's.
    kk = np.repeat(np.arange(ln.size), ln)
    jj = np.arange(kk.size) - np.repeat(np.cumsum(ln) - ln, ln)
    perm = (st[kk] + jj)[np.lexsort((kk, jj))]
    off = np.concatenate([[0], np.cumsum(live[:L])]).tolist()
    nl = live.tolist()
    xs = x[perm]
    rs = rho_in[perm][:, None]
    fwd = xs.copy()
    bwd = xs.copy()
    tmp = np.empty((nl[1] if L > 1 else 0, x.shape[1]))
    mul, add = np.multiply, np.add
    for j in range(1, L):            # fwd_i += rho_i * fwd_(i-1), per track
        a, b, n = off[j], off[j - 1], nl[j]
        t = mul(rs[a:a + n], fwd[b:b + n], out=tmp[:n])
        add(fwd[a:a + n], t, out=fwd[a:a + n])
    for j in range(L - 2, -1, -1):   # bwd_i += rho_(i+1) * bwd_(i+1), per track
        a, b, n = off[j], off[j + 1], nl[j + 1]
        t = mul(rs[b:b + n], bwd[b:b + n], out=tmp[:n])
        add(bwd[a:a + n], t, out=bwd[a:a + n])
    out = np.empty_like(fwd)
    out[perm] = fwd + bwd - xs
    return out
