"""Constants and angle helpers of the phase model, defined once for every relock module."""

from __future__ import annotations

import numpy as np

#: speed of light in vacuum [m/s]
C0_M_S = 299_792_458.0
TWO_PI = 2.0 * np.pi
#: 95 % two-sided quantile of the standard normal, Phi^-1(0.975) (a CI95 half-width in sigmas)
Z95 = 1.959963984540054


def wrap_pi(x: float | np.ndarray) -> np.ndarray:
    """Wrap angles [rad] to [-pi, pi)."""
    x = np.asarray(x, dtype=np.float64)
    return x - TWO_PI * np.floor((x + np.pi) / TWO_PI)   # floor: much faster than %


def finite_rows(a: np.ndarray) -> np.ndarray:
    """(n,) bool: rows of a (n, 3) with every entry finite (np.all(np.isfinite(a), axis=1)'s
    values, by columns: a reduction along a short axis is slow)."""
    f = np.isfinite(a)
    return f[:, 0] & f[:, 1] & f[:, 2]


def nan_to_num(x: np.ndarray, nan: float = 0.0, posinf: float | None = None,
               neginf: float | None = None) -> np.ndarray:
    """``np.nan_to_num(x, nan=..., posinf=..., neginf=...)``'s values (a copy): where every
    entry of a float array is finite, just the copy (numpy's version pays for three masks and
    the float limits' lookup on every call)."""
    a = np.asarray(x)
    if a.ndim and a.dtype.kind == "f" and bool(np.isfinite(a).all()):
        return a.copy()
    return np.nan_to_num(a, nan=nan, posinf=posinf, neginf=neginf)


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of 3-vectors along the last axis (broadcast): ``np.cross(a, b)``'s
    values (the same products and differences), without its axis bookkeeping."""
    a = np.asarray(a)
    b = np.asarray(b)
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def wavenumber_rad_m(freq_hz: float | np.ndarray) -> np.ndarray:
    """Round-trip phase per metre of one-way distance, 4*pi/lambda [rad/m]."""
    return 4.0 * np.pi * np.asarray(freq_hz, dtype=np.float64) / C0_M_S


def grouped_median(v: np.ndarray, group: np.ndarray, n_groups: int) -> np.ndarray:
    """(n_groups,) median of the values v (n,) of each group id in 0..n_groups-1 (the mean
    of the two middle values for an even count; NaN for a group without values)."""
    med = np.full(n_groups, np.nan)
    if v.size == 0:
        return med
    order = np.lexsort((v, group))
    gs, vs = group[order], v[order]
    cnt = np.bincount(gs, minlength=n_groups)
    start = np.concatenate([[0], np.cumsum(cnt)[:-1]])
    has = cnt > 0
    lo = start + (cnt - 1) // 2
    hi = start + cnt // 2
    med[has] = 0.5 * (vs[lo[has]] + vs[hi[has]])
    return med


def run_cumsum(v: np.ndarray, first: np.ndarray) -> np.ndarray:
    """(n,) cumulative sums of v (n,) restarting at each run: ``first`` (R,) ascending
    indices where the runs start (first[0] == 0 when n > 0), each run up to the next start.

    Entry i is the sequential sum of its run's values up to i, the same value as
    ``np.cumsum`` of that run alone. (A cumsum over all runs less the sum before a run's
    start carries the earlier runs' rounding: a run's sums would depend on which runs come
    before it, e.g. on the other tags of a batch.) Runs of similar length are summed
    together in padded rows (at most twice their length)."""
    v = np.asarray(v, np.float64)
    n = v.shape[0]
    out = np.empty(n)
    if n == 0:
        return out
    first = np.asarray(first, np.int64)
    length = np.diff(np.append(first, n))
    width_log2 = np.frexp((length - 1).astype(np.float64))[1]  # 2**e >= length, < 2·length
    for e in np.unique(width_log2).tolist():
        sel = np.flatnonzero(width_log2 == e)
        cols = np.arange(1 << int(e))
        idx = first[sel, None] + cols
        valid = cols < length[sel, None]
        block = np.where(valid, v[np.minimum(idx, n - 1)], 0.0)
        out[idx[valid]] = np.cumsum(block, axis=1)[valid]
    return out
