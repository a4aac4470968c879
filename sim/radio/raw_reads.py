"""Raw reads, as a reader reports them: the `RawReads` arrays, their CSV file and the read
table they give with the antenna poses of their times (`to_read_table`)."""

from __future__ import annotations

import csv
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from relock.io import ReadTable
from sim.outputs.outdir import atomic_path

#: The antenna poses at times t (K,): positions (K, A, 3) [m] and rotations (K, A, 3, 3), the
#: boresight being each rotation's third column; A antennas in the reader's column order.
PosesFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
RAW_COLUMNS = ("t", "tag", "antenna", "phase", "rssi_dbm", "channel", "frequency")


class ReaderError(ValueError):
    """Bad reader input (config vs world, poses, raw-read files)."""


@dataclass(frozen=True)
class RawReads:
    """Reads as a reader reports them, arrays of length N, in time order."""

    t_s: np.ndarray  # (N,) float64 [s]
    tag: np.ndarray  # (N,) str
    antenna: np.ndarray  # (N,) str
    phase_rad: np.ndarray  # (N,) float64 in [0, 2π), quantised
    rssi_dbm: np.ndarray  # (N,) float64
    channel: np.ndarray  # (N,) int64 channel index in the plan
    freq_hz: np.ndarray  # (N,) float64

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    @staticmethod
    def empty() -> RawReads:
        """No reads."""
        z = np.zeros(0)
        s = np.zeros(0, dtype=str)
        return RawReads(z, s, s.copy(), z.copy(), z.copy(), np.zeros(0, np.int64), z.copy())

    @staticmethod
    def concat(parts: Sequence[RawReads]) -> RawReads:
        """Concatenate in the given order."""
        if not parts:
            return RawReads.empty()
        return RawReads(*(np.concatenate([getattr(p, f) for p in parts]) for f in _FIELDS))


_FIELDS = ("t_s", "tag", "antenna", "phase_rad", "rssi_dbm", "channel", "freq_hz")


def write_raw_reads(path: str | os.PathLike, reads: RawReads) -> None:
    """Write raw reads to CSV (t,tag,antenna,phase,rssi_dbm,channel,frequency), atomically."""
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(RAW_COLUMNS)
        w.writerows(
            zip(
                (repr(float(x)) for x in reads.t_s),
                reads.tag,
                reads.antenna,
                (repr(float(x)) for x in reads.phase_rad),
                (repr(float(x)) for x in reads.rssi_dbm),
                (int(x) for x in reads.channel),
                (repr(float(x)) for x in reads.freq_hz),
            )
        )


def read_raw_reads(path: str | os.PathLike) -> RawReads:
    """Read a raw-reads CSV written by `write_raw_reads` (or a real reader's log in that form)."""
    path = Path(path)
    try:
        with open(path, newline="") as f:
            r = csv.reader(f)
            header = next(r, None)
            rows = list(r)
    except OSError as e:
        raise ReaderError(f"cannot read raw reads {path}: {e.strerror}") from None
    if header is None or tuple(header) != RAW_COLUMNS:
        raise ReaderError(f"{path}: header {header} is not {','.join(RAW_COLUMNS)}")
    if not rows:
        return RawReads.empty()
    try:
        cols = list(zip(*rows))
        return RawReads(
            t_s=np.asarray(cols[0], dtype=float),
            tag=np.asarray(cols[1], dtype=str),
            antenna=np.asarray(cols[2], dtype=str),
            phase_rad=np.asarray(cols[3], dtype=float),
            rssi_dbm=np.asarray(cols[4], dtype=float),
            channel=np.asarray(cols[5], dtype=np.int64),
            freq_hz=np.asarray(cols[6], dtype=float),
        )
    except ValueError as e:
        raise ReaderError(f"{path}: bad value in raw reads ({e})") from None


def to_read_table(raw: RawReads, antenna_poses: PosesFn,
                  antenna_ids: Sequence[str] | None = None) -> ReadTable:
    """relock.io.ReadTable of `raw` with each read's antenna position and boresight.

    antenna_poses as in `Reader.advance`; antenna_ids: the order of its antenna columns
    (default "1", "2", ... by column).
    """
    n = len(raw)
    if n == 0:
        z = np.zeros(0)
        return ReadTable(
            tag=raw.tag,
            antenna=raw.antenna,
            t_s=z,
            phase_rad=z.copy(),
            freq_hz=z.copy(),
            antenna_pos_m=np.zeros((0, 3)),
            boresight=np.zeros((0, 3)),
        )
    pos, R = antenna_poses(raw.t_s)
    ids = (
        list(antenna_ids) if antenna_ids is not None else [str(i + 1) for i in range(pos.shape[1])]
    )
    uniq, inv = np.unique(np.asarray(raw.antenna, dtype=str), return_inverse=True)
    missing = [a for a in uniq if a not in ids]
    if missing:
        raise ReaderError(f"to_read_table: antennas {missing} not among {ids}")
    col = np.array([ids.index(a) for a in uniq])[inv]
    idx = np.arange(n)
    return ReadTable(
        tag=raw.tag,
        antenna=raw.antenna,
        t_s=raw.t_s,
        phase_rad=raw.phase_rad,
        freq_hz=raw.freq_hz,
        antenna_pos_m=pos[idx, col],
        boresight=R[idx, col, :, 2],
    )
