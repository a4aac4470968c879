"""Do the logged antenna poses of one drive agree? A check of the real logs' pose tracks.

Two antennas on one rigid mast keep a fixed horizontal offset in the robot frame, whatever
the robot's pose error: both positions come from the one robot pose (∘ a fixed mount). A
real dataset whose two antenna files were recorded in one drive (`scenarios.replica
.same_pass`: `SBH_straight`) can therefore be checked against itself:

- `drive_offsets`: the robot-frame offset (left, forward) of antenna `b`'s track from
  antenna `a`'s over their common time, every `step_s`; on a rigid mast it is constant
  (up to the speed × the two files' clock difference along the direction of travel), so
  its lateral spread is pose error that one file's poses carry and the other's do not.
- `retracked`: the read table with antenna `a`'s positions (and boresights) taken from
  antenna `b`'s track plus their median offset (reads outside `b`'s time span dropped): the
  reads of `a` as they would be logged with `b`'s poses.
- `phase_rms_to_truth`: per tag, the rms of the unwrapped phase minus 4π/λ × the distance
  from the logged antenna positions to the tag's truth (its mean removed): the poses the
  phase follows give the smaller value.

`benchmarks/fidelity.py --pose-tracks` prints the three and the fidelity rows with antenna
1's reads on antenna 2's track (docs/fidelity.md, "Antenna 1's pose track in SBH_straight").
"""

from __future__ import annotations

import dataclasses

import numpy as np

from relock.io import ReadTable
from relock.primitives import C0_M_S

#: Tracks shorter than this many reads are skipped.
MIN_READS = 30


@dataclasses.dataclass(frozen=True)
class Track:
    """One antenna's logged poses: unique times (N,) [s], positions (N, 3) [m], horizontal
    boresights (N, 2)."""

    t_s: np.ndarray
    pos_m: np.ndarray
    bore_xy: np.ndarray


def track(table: ReadTable, antenna: str) -> Track:
    """The logged pose track of one antenna (one pose per distinct read time)."""
    m = np.asarray(table.antenna).astype(str) == antenna
    if not m.any():
        raise ValueError(f"antenna {antenna!r}: no reads")
    t, first = np.unique(np.asarray(table.t_s, float)[m], return_index=True)
    return Track(t, np.asarray(table.antenna_pos_m, float)[m][first],
                 np.asarray(table.boresight, float)[m][first, :2])


@dataclasses.dataclass(frozen=True)
class DriveOffsets:
    """Robot-frame offset of antenna b from antenna a (in a's frame: left = along a's
    boresight, forward = 90° clockwise of it) at times t_s (K,) [s], [m]."""

    t_s: np.ndarray
    left_m: np.ndarray
    forward_m: np.ndarray

    @property
    def left_spread_m(self) -> float:
        """Peak-to-peak of the lateral offset [m] (0 on a rigid mast with one pose)."""
        return float(np.ptp(self.left_m)) if self.left_m.size else float("nan")


def drive_offsets(table: ReadTable, a: str, b: str, step_s: float = 1.0) -> DriveOffsets:
    """Offset of antenna b's logged track from antenna a's every `step_s` of their common
    time (both interpolated linearly; see the module docstring)."""
    ta, tb = track(table, a), track(table, b)
    lo, hi = max(ta.t_s[0], tb.t_s[0]), min(ta.t_s[-1], tb.t_s[-1])
    tg = np.arange(lo, hi, step_s) if hi > lo else np.zeros(0)

    def at(tr: Track, v: np.ndarray) -> np.ndarray:
        return np.stack([np.interp(tg, tr.t_s, v[:, k]) for k in range(v.shape[1])], axis=1)

    d = at(tb, tb.pos_m[:, :2]) - at(ta, ta.pos_m[:, :2])
    bo = at(ta, ta.bore_xy)
    bo /= np.maximum(np.linalg.norm(bo, axis=1, keepdims=True), 1e-12)
    left = d[:, 0] * bo[:, 0] + d[:, 1] * bo[:, 1]
    fwd = d[:, 0] * bo[:, 1] - d[:, 1] * bo[:, 0]
    return DriveOffsets(tg, left, fwd)


def retracked(table: ReadTable, a: str, b: str) -> ReadTable:
    """The table with antenna a's horizontal positions and boresights taken from antenna
    b's track (interpolated at a's read times) plus their median horizontal offset; a's
    reads outside b's time span are dropped, the other antennas' reads kept as they are."""
    tb = track(table, b)
    ant = np.asarray(table.antenna).astype(str)
    t = np.asarray(table.t_s, float)
    ma = ant == a
    keep = ~ma | ((t >= tb.t_s[0]) & (t <= tb.t_s[-1]))
    sub = table.select(keep)
    ma = np.asarray(sub.antenna).astype(str) == a
    ts = np.asarray(sub.t_s, float)[ma]
    xb = np.stack([np.interp(ts, tb.t_s, tb.pos_m[:, k]) for k in range(2)], axis=1)
    pos = np.array(sub.antenna_pos_m, float)
    off = np.median(pos[ma, :2] - xb, axis=0)
    pos[ma, :2] = xb + off
    bore = np.array(sub.boresight, float)
    bxy = np.stack([np.interp(ts, tb.t_s, tb.bore_xy[:, k]) for k in range(2)], axis=1)
    bxy /= np.maximum(np.linalg.norm(bxy, axis=1, keepdims=True), 1e-12)
    bore[ma] = np.concatenate([bxy, np.zeros((bxy.shape[0], 1))], axis=1)
    return dataclasses.replace(sub, antenna_pos_m=pos, boresight=bore)


def phase_rms_to_truth(table: ReadTable, truth: dict[str, np.ndarray],
                       antenna: str) -> dict[str, float]:
    """{tag: rms [rad] of unwrap(phase) − 4π/λ·|antenna − truth|, mean removed} of one
    antenna's tracks (time order, at least `MIN_READS` reads)."""
    tag = np.asarray(table.tag).astype(str)
    ant = np.asarray(table.antenna).astype(str)
    out: dict[str, float] = {}
    for tg in sorted(truth):
        m = np.flatnonzero((tag == tg) & (ant == antenna))
        if m.size < MIN_READS:
            continue
        m = m[np.argsort(np.asarray(table.t_s)[m], kind="stable")]
        k = 4 * np.pi * np.asarray(table.freq_hz, float)[m] / C0_M_S
        d = np.linalg.norm(np.asarray(table.antenna_pos_m, float)[m] - truth[tg], axis=1)
        r = np.unwrap(np.asarray(table.phase_rad, float)[m]) - k * d
        out[tg] = float(np.sqrt(np.mean((r - r.mean()) ** 2)))
    return out


def _track_frame(a_xy: np.ndarray, toward_xy: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(centre (2,), along (2,), across (2,)) of a nearly straight track's positions (K, 2):
    its principal direction, and the normal pointing to `toward_xy`'s side."""
    c = a_xy.mean(axis=0)
    _, _, vt = np.linalg.svd(a_xy - c)
    u = vt[0]
    n = np.array([-u[1], u[0]])
    if (toward_xy - c) @ n < 0:
        n = -n
    return c, u, n


def lateral_wiggle_m(table: ReadTable, truth: dict[str, np.ndarray],
                     antenna: str) -> dict[str, float]:
    """{tag: std [m] of the track's logged lateral position about a quadratic in the
    along-track position} (the sub-decimetre weave a straight pass's angle around the path
    is fitted from), tracks of at least `MIN_READS` reads."""
    tag = np.asarray(table.tag).astype(str)
    ant = np.asarray(table.antenna).astype(str)
    out: dict[str, float] = {}
    for tg in sorted(truth):
        m = (tag == tg) & (ant == antenna)
        if m.sum() < MIN_READS:
            continue
        xy = np.asarray(table.antenna_pos_m, float)[m, :2]
        c, u, n = _track_frame(xy, truth[tg][:2])
        s, lat = (xy - c) @ u, (xy - c) @ n
        out[tg] = float(np.std(lat - np.polyval(np.polyfit(s, lat, 2), s)))
    return out


def path_offsets_m(table: ReadTable, points: dict[str, np.ndarray],
                   truth: dict[str, np.ndarray], antenna: str) -> dict[str, float]:
    """{tag: horizontal offset [m] of `points[tag]` from the straight line through its track,
    positive on the truth's side} (a straight pass's estimate on the circle of candidates
    about the path: the truth's offset, or less when the fit drifted round the circle)."""
    tag = np.asarray(table.tag).astype(str)
    ant = np.asarray(table.antenna).astype(str)
    out: dict[str, float] = {}
    for tg, p in points.items():
        m = (tag == tg) & (ant == antenna)
        if tg not in truth or m.sum() < MIN_READS or not np.all(np.isfinite(p)):
            continue
        c, _, n = _track_frame(np.asarray(table.antenna_pos_m, float)[m, :2], truth[tg][:2])
        out[tg] = float((np.asarray(p, float)[:2] - c) @ n)
    return out
