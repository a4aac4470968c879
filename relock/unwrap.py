"""Phase model and robust unwrapping of (tag, antenna, frequency) tracks, all tracks at once.

Phase model (after "Trajectory Planning of a Moving Robot Empowers 3D Localization of RFID
Tags with a Single Antenna", eq. 4, with a wavelength per read so hopping readers work):

    phi_i = k_i * |p - a_i| + c_s,   k_i = 4*pi*f_i / c0   [rad/m]

with one offset ``c_s`` per unwrapping segment ``s`` (a segment lies inside one track).

Unwrapping works per track in time order and handles:
- gaps: a new segment starts when the antenna moved more than ``gap_fraction * lambda/4``
  since the previous read of the track (then the round-trip phase may have changed by more
  than pi and the 2*pi count is lost; |delta d| <= |delta a| makes this a guarantee), or when
  more than ``max_gap_s`` passed;
- the pi ambiguity (readers reporting theta or theta+pi): a track with persistent jumps of
  pi (within ``pi_band_rad``, at least ``pi_min_events`` and ``pi_min_fraction`` of its read
  pairs) where the antenna barely moved is unwrapped in the doubled-phase domain (2*theta is
  blind to pi flips), then halved; the flip state is then absorbed by the segment offset.
  Such tracks use ``lambda/8`` instead of ``lambda/4`` for the gap rule;
- isolated outliers: a read that disagrees (in the doubled domain) with the midpoint of its
  two neighbours by more than ``outlier_rad`` and ``outlier_k_sigma`` robust sigmas of its
  track's disagreements, while the neighbours are close in space (so i.i.d. multipath,
  which moves every read, is not trimmed away);
- a stationary robot: repeated positions are just repeated samples (no special case needed).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from relock.config import UnwrapConfig
from relock.primitives import C0_M_S, TWO_PI, grouped_median, nan_to_num, run_cumsum, wrap_pi

__all__ = ["UnwrapConfig", "Unwrapped", "reunwrap_to_model", "unwrap_tracks"]


@dataclass(frozen=True)
class Unwrapped:
    """Unwrapped reads, sorted by (track, time); M kept reads, S segments."""

    src: np.ndarray        # (M,) int64 row index into the input arrays
    seg: np.ndarray        # (M,) int64 segment id in [0, S), contiguous and sorted
    track: np.ndarray      # (M,) int64 track id (index into the input's unique tracks)
    phase_u: np.ndarray    # (M,) unwrapped phase [rad]
    phase_w: np.ndarray    # (M,) reported wrapped phase [rad]
    k: np.ndarray          # (M,) 4*pi/lambda [rad/m]
    seg_flip: np.ndarray   # (S,) bool: segment from a pi-ambiguous track (halved domain)
    seg_track: np.ndarray  # (S,) int64 track of each segment
    n_outliers: int        # reads dropped as outliers
    n_short: int           # reads dropped in segments shorter than min_segment_reads


def _neighbour_outliers(psi: np.ndarray, pos: np.ndarray, lam: np.ndarray,
                        same_prev: np.ndarray, thr: float, tr: np.ndarray,
                        k_sigma: float) -> np.ndarray:
    """Bool (n,) outlier flags from doubled phases ``psi`` of time-sorted reads.

    A read is an outlier when it disagrees with the midpoint of its two (close) neighbours by
    more than ``thr`` and by more than ``k_sigma`` robust sigmas of that track's
    disagreements: under i.i.d. multipath every read deviates (two-ray: up to asin(rho) each),
    and such reads are data, not outliers."""
    n = psi.shape[0]
    out = np.zeros(n, bool)
    if n < 3:
        return out
    interior = same_prev[1:-1] & same_prev[2:]  # i-1, i, i+1 in one track
    span = np.linalg.norm(pos[2:] - pos[:-2], axis=1)
    ok = interior & (span < lam[1:-1] / 16.0)
    mid = psi[:-2] + 0.5 * wrap_pi(psi[2:] - psi[:-2])
    e = np.abs(wrap_pi(psi[1:-1] - mid))
    t_mid = tr[1:-1]
    nt = int(tr.max()) + 1
    scale = 1.4826 * grouped_median(e[ok], t_mid[ok], nt)
    lim = np.maximum(thr, k_sigma * nan_to_num(scale, nan=0.0))[t_mid]
    out[1:-1] = ok & (e > lim)
    return out


def unwrap_tracks(track: np.ndarray, t_s: np.ndarray, phase_rad: np.ndarray,
                  freq_hz: np.ndarray, pos_m: np.ndarray,
                  cfg: UnwrapConfig | None = None,
                  boresight: np.ndarray | None = None) -> Unwrapped:
    """Unwrap every track (reads sharing an int ``track`` id) in time order.

    track (N,) int; t_s (N,) [s]; phase_rad (N,) in [0, 2pi); freq_hz (N,); pos_m (N, 3);
    boresight (N, 3) unit vectors (used by ``cfg.turn_sector_deg`` only). Reads with equal
    time keep their input order.
    """
    cfg = cfg or UnwrapConfig()
    n = int(np.asarray(t_s).shape[0])
    order = np.lexsort((np.arange(n), t_s, track))
    ff = np.asarray(freq_hz, np.float64)[order]
    if cfg.turn_sector_deg is not None:
        if boresight is None:
            raise ValueError("unwrap_tracks: UnwrapConfig.turn_sector_deg needs boresight (N, 3)")
        bo = np.asarray(boresight, np.float64)[order]
        az = np.arctan2(bo[:, 1], bo[:, 0])                   # boresight azimuth [rad]
    else:
        az = np.zeros(n)
    rd = _Reads(tr=np.asarray(track)[order].astype(np.int64),
                th=np.asarray(phase_rad, np.float64)[order],
                tt=np.asarray(t_s, np.float64)[order], aa=np.asarray(pos_m, np.float64)[order],
                src=order.astype(np.int64), lam=C0_M_S / ff, az=az, flip=np.zeros(n, bool))
    rd, n_out = _drop_outliers(rd, cfg)
    m = rd.tr.shape[0]
    same = np.zeros(m, bool)
    same[1:] = rd.tr[1:] == rd.tr[:-1]
    da = np.zeros(m)
    dt = np.zeros(m)
    if m > 1:
        da[1:] = np.linalg.norm(rd.aa[1:] - rd.aa[:-1], axis=1)
        dt[1:] = rd.tt[1:] - rd.tt[:-1]
    rd = rd._replace(flip=_pi_flips(rd, same, da, cfg))
    new_seg = _new_segments(rd, same, da, dt, cfg)
    seg = np.cumsum(new_seg) - 1
    # --- drop short segments
    counts = np.bincount(seg, minlength=int(seg[-1]) + 1 if m else 0)
    keep = counts[seg] >= cfg.min_segment_reads
    n_short = int((~keep).sum())
    if n_short:
        rd = rd.take(keep)
        new_seg = new_seg[keep]
        seg = seg[keep]
        _, seg = np.unique(seg, return_inverse=True)
        seg = seg.ravel()
        new_seg = np.ones(seg.shape[0], bool)
        new_seg[1:] = seg[1:] != seg[:-1]
    m = rd.tr.shape[0]
    # --- unwrap: cumulative wrapped differences inside each segment
    flip, th = rd.flip, rd.th
    x = np.where(flip, (2.0 * th) % TWO_PI, th)
    d = np.zeros(m)
    if m > 1:
        d[1:] = wrap_pi(x[1:] - x[:-1])
    d[new_seg] = 0.0
    start = np.flatnonzero(new_seg)
    seg_start = start[seg] if m else start
    # each segment's own running sum: its phases do not depend on the reads before it
    u = x[seg_start] + run_cumsum(d, start)
    u = np.where(flip, 0.5 * u, u)
    seg_flip = flip[start] if m else np.zeros(0, bool)
    seg_track = rd.tr[start] if m else np.zeros(0, np.int64)
    return Unwrapped(src=rd.src, seg=seg.astype(np.int64), track=rd.tr, phase_u=u, phase_w=th,
                     k=4.0 * np.pi / rd.lam, seg_flip=seg_flip, seg_track=seg_track,
                     n_outliers=n_out, n_short=n_short)


class _Reads(NamedTuple):
    """Per-read columns sorted by (track, time): track, phase [rad], time [s], antenna
    position (n, 3) [m], input row, wavelength [m], boresight azimuth [rad], pi-ambiguous."""

    tr: np.ndarray
    th: np.ndarray
    tt: np.ndarray
    aa: np.ndarray
    src: np.ndarray
    lam: np.ndarray
    az: np.ndarray
    flip: np.ndarray

    def take(self, keep: np.ndarray) -> _Reads:
        return _Reads(*(v[keep] for v in self))


def _drop_outliers(rd: _Reads, cfg: UnwrapConfig) -> tuple[_Reads, int]:
    """Isolated outliers dropped (doubled domain, blind to pi flips), ``outlier_passes``
    times; returns the reads kept and the number dropped."""
    n_out = 0
    for _ in range(cfg.outlier_passes):
        same = np.zeros(rd.tr.shape[0], bool)
        same[1:] = rd.tr[1:] == rd.tr[:-1]
        bad = _neighbour_outliers((2.0 * rd.th) % TWO_PI, rd.aa, rd.lam, same,
                                  cfg.outlier_rad, rd.tr, cfg.outlier_k_sigma)
        if not bad.any():
            break
        n_out += int(bad.sum())
        rd = rd.take(~bad)
    return rd, n_out


def _pi_flips(rd: _Reads, same: np.ndarray, da: np.ndarray, cfg: UnwrapConfig) -> np.ndarray:
    """(m,) bool: the read's track is pi-ambiguous (``cfg.pi_ambiguity``; "auto": persistent
    near-pi jumps where the antenna barely moved). A reader's pi flip is a jump of pi
    (+ noise) where the antenna barely moved, and a flipping reader does it again and again.
    Two-ray multipath cannot fake that: each read deviates by at most asin(rho) < pi/2, so
    i.i.d. deviations jump by < 2 asin(rho) (2.24 rad at rho = 0.9), and near pi only in
    rare noise tails, never persistently."""
    tr, m = rd.tr, rd.tr.shape[0]
    n_tracks = int(tr.max()) + 1 if m else 0
    if cfg.pi_ambiguity == "on":
        flip_track = np.ones(n_tracks, bool)
    elif cfg.pi_ambiguity == "off":
        flip_track = np.zeros(n_tracks, bool)
    elif m:
        d_plain = np.zeros(m)
        d_plain[1:] = wrap_pi(rd.th[1:] - rd.th[:-1])
        still = same & (da < rd.lam / 16.0)
        ev = still & (np.abs(d_plain) > np.pi - cfg.pi_band_rad)
        n_ev = np.bincount(tr[ev], minlength=n_tracks)
        n_still = np.bincount(tr[still], minlength=n_tracks)
        flip_track = (n_ev >= cfg.pi_min_events) & (n_ev >= cfg.pi_min_fraction * n_still)
    else:
        flip_track = np.zeros(0, bool)
    return flip_track[tr] if m else np.zeros(0, bool)


def _new_segments(rd: _Reads, same: np.ndarray, da: np.ndarray, dt: np.ndarray,
                  cfg: UnwrapConfig) -> np.ndarray:
    """(m,) bool: the read starts a segment (a new track, a gap in space or time, or a new
    heading sector)."""
    m = rd.tr.shape[0]
    lim = np.where(rd.flip, rd.lam / 8.0, rd.lam / 4.0) * cfg.gap_fraction
    new_seg = ~same | (da > lim) | (dt > cfg.max_gap_s)
    if cfg.turn_sector_deg is not None and m > 1:
        az = rd.az
        daz = np.zeros(m)
        daz[1:] = np.where(same[1:], wrap_pi(az[1:] - az[:-1]), 0.0)
        # azimuth followed along each track from its first read (each track's own sum)
        c = run_cumsum(daz, np.flatnonzero(~same))
        sector = np.round(np.degrees(c) / cfg.turn_sector_deg)
        new_seg[1:] |= sector[1:] != sector[:-1]
    if m:
        new_seg[0] = True
    return new_seg


def reunwrap_to_model(phase_w: np.ndarray, pred: np.ndarray, flip: np.ndarray) -> np.ndarray:
    """Unwrapped phase nearest to a model prediction: 2*pi branch (pi branch where ``flip``)."""
    r = phase_w - pred
    return np.where(flip, pred + 0.5 * wrap_pi(2.0 * r), pred + wrap_pi(r))
