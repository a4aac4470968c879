"""Importer: a reader log + a TUM base trajectory + antenna mounts -> ReadTable.

Log: CSV with a header row; the columns are found by name (case, spaces and punctuation
ignored), in these dialects as they are, or named with ``column_map`` (``--map COLUMN=FIELD``):

  field           names (first match wins)                                  unit
  tag             EPC, EPC-96 (sllurp), Epc (Octane), tag, epcid, tagid      text
  antenna         AntennaPortNumber (Octane), AntennaID (sllurp),             text
                  antenna_port, antenna, port
  time_us         timestamp_us, FirstSeenTimestampUTC / ...Uptime (sllurp),   µs
                  FirstSeenTime (Octane), LastSeen... (same order), timestamp, time_us
  time_ms         timestamp_ms, time_ms                                       ms
  time_s          timestamp_s, time_s                                         s
  phase           PhaseAngleInRadians (Octane, rad), ImpinjRFPhaseAngle       ``phase_unit``,
                  (sllurp, LLRP units), phase_units (testbed LLRP sessions),   else the name's,
                  phase_angle, phase, phase_rad, phase_deg, phase_llrp         else rad
  frequency       frequency, frequency_hz [Hz]; ChannelInMhz (Octane),
                  frequency_mhz [MHz]; frequency_khz [kHz]; or ChannelIndex
                  (sllurp), channel_index, channel: an index into ``channel_plan_hz``
  tag_seen_count  TagSeenCount: when present, every report must be one read (1)

Other columns (RSSI: PeakRSSI, ImpinjPeakRSSI in 1/100 dBm, PeakRssiInDbm; Doppler) are not
used. sllurp's ``b'...'`` text of an EPC's bytes is read as the text inside, and the Octane
SDK's ``E280 1160 ...`` (hex in groups of four) as the groups joined.
Trajectory: TUM lines ``t x y z qx qy qz qw`` of the robot base in the world frame (parsed
here; relock imports nothing from slam). Mounts: JSON ``{"antennas": {"1": 4x4, ...},
"lidar": 4x4}`` (``T_base_antenna``; the antenna frame's +z axis is the boresight), as the
testbed and ``python -m relock mounts`` write it (``relock.mounts``). Antenna pose of each
read: the trajectory interpolated at the read time (linear position, slerp orientation),
composed with the mount.

Clocks: t = log time [s] + ``time_offset_s``. Without an offset, a log whose span does not
overlap the trajectory's is aligned when one clock is epoch time (from 2001 on) and the other
is relative (a TUM from 0, a reader's uptime): the log's first read goes to the trajectory's
start, and a note says so. Other non-overlapping spans are refused, naming both.

Every input is checked before use (``relock.tabular`` for sizes, UTF-8 and ids): one
``ImportLogError`` line names the file, line and column and what is allowed. Beyond the
values, the importer refuses what a wrong unit looks like: phases outside one turn of the unit
(degrees read as radians, LLRP's 0..4095 read as degrees; values within rounding of a turn
above it are wrapped, with a warning) or, with 20 reads or more, all inside a much smaller
unit's turn (radians read as degrees); µs timestamps that are not whole (seconds or ms written
as decimals); timestamps that put more than ``MAX_READ_RATE_HZ`` reads into a second (seconds
or ms read as µs); reads repeated exactly; time going back within a (tag, antenna, channel)
track; reads outside the trajectory (unless dropped); and no read at all.
"""

from __future__ import annotations

import os
import re
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

import relock.tabular as tabular
from relock.channel_plans import ETSI_CHANNELS_HZ, FCC_CHANNELS_HZ
from relock.io import (
    FREQ_MAX_HZ,
    FREQ_MIN_HZ,
    MAX_ABS_POS_M,
    MAX_ABS_T_S,
    RESERVED_ANTENNA_IDS,
    ReadTable,
    ReadTableError,
    check_duplicate_reads,
    check_frequency,
    check_time_order,
)
from relock.tabular import Where

#: Names (normalised: lower case, letters and digits only) of each field's columns, in the
#: order they are preferred; a family is one quantity in several units.
_ALIASES: dict[str, tuple[str, ...]] = {
    "epc": ("epc", "epc96", "tag", "epcid", "tagid"),
    "antenna": ("antennaport", "antennaportnumber", "antennaid", "antenna", "port"),
    "time_us": ("timestampus", "firstseentimestamputc", "firstseentimestamp", "firstseentime",
                "firstseentimestampuptime", "lastseentimestamputc", "lastseentimestamp",
                "lastseentime", "lastseentimestampuptime", "timestamp", "timeus"),
    "time_ms": ("timestampms", "timems"),
    "time_s": ("timestamps", "times"),
    "phase": ("phaseangle", "phaseangleinradians", "phase", "phaserad", "phasedeg",
              "phasellrp", "impinjrfphaseangle", "impinjphase", "phaseunits"),
    "freq_hz": ("frequency", "frequencyhz"),
    "freq_mhz": ("channelinmhz", "frequencymhz"),
    "freq_khz": ("frequencykhz",),
    "channel": ("channelindex", "channel"),
    "seen_count": ("tagseencount",),
}
_FAMILIES: dict[str, tuple[str, ...]] = {
    "epc": ("epc",), "antenna": ("antenna",), "time": ("time_us", "time_ms", "time_s"),
    "phase": ("phase",), "frequency": ("freq_hz", "freq_mhz", "freq_khz", "channel"),
    "seen_count": ("seen_count",),
}
#: How messages name each family.
_SHOWN = {"epc": "tag", "antenna": "antenna", "time": "time", "phase": "phase",
          "frequency": "frequency", "seen_count": "tag seen count"}
#: The phase unit a column's (normalised) name states.
_NAME_UNIT = {"phaseangleinradians": "rad", "phaserad": "rad", "phasedeg": "deg",
              "phasellrp": "llrp", "impinjrfphaseangle": "llrp", "impinjphase": "llrp",
              "phaseunits": "llrp"}
#: ``--map COLUMN=FIELD``: FIELD -> (internal key, phase unit it states); "ignore": unused.
MAP_FIELDS: dict[str, tuple[str | None, str | None]] = {
    "tag": ("epc", None), "antenna": ("antenna", None),
    "time_us": ("time_us", None), "time_ms": ("time_ms", None), "time_s": ("time_s", None),
    "phase": ("phase", None), "phase_rad": ("phase", "rad"), "phase_deg": ("phase", "deg"),
    "phase_llrp": ("phase", "llrp"),
    "frequency_hz": ("freq_hz", None), "frequency_khz": ("freq_khz", None),
    "frequency_mhz": ("freq_mhz", None), "channel_index": ("channel", None),
    "tag_seen_count": ("seen_count", None), "ignore": (None, None),
}
#: Seconds per unit of each time field.
_TIME_SCALE_S = {"time_us": 1e-6, "time_ms": 1e-3, "time_s": 1.0}
_TIME_UNIT = {"time_us": "µs", "time_ms": "ms", "time_s": "s"}
#: Hz per unit of each frequency field.
_FREQ_SCALE_HZ = {"freq_hz": 1.0, "freq_khz": 1e3, "freq_mhz": 1e6}
#: A clock reading at or after this [s] is epoch time (2001-09-09), before it relative.
EPOCH_MIN_S = 1e9


#: One full turn of phase in each ``phase_unit``.
PHASE_TURN = {"rad": 2.0 * np.pi, "deg": 360.0, "llrp": 4096.0}
#: Values up to this fraction of a turn beyond ±one turn are rounding: wrapped, with a
#: warning (a log printing 4 decimals writes 6.2832 for phases just below 2π).
PHASE_ROUNDING_TURNS = 2e-3
#: Most reads per second a log may hold (a Gen2 reader manages about 1,000; faster means
#: the timestamps are not µs).
MAX_READ_RATE_HZ = 5000.0
#: Reads needed before the unit checks that look at the whole log apply.
MIN_READS_FOR_UNIT_CHECK = 20
#: Largest trajectory (TUM) and mounts files [bytes].
MAX_TRAJECTORY_BYTES = 256 * 2**20
MAX_MOUNTS_BYTES = 2**20
#: Largest distance of an antenna from the base origin in a mount [m].
MAX_MOUNT_OFFSET_M = 100.0
#: Top-level keys of mounts.json.
MOUNTS_KEYS = ("antennas", "lidar")


class ImportLogError(ReadTableError):
    """Bad reader log, trajectory or mounts file; one line naming file, where, allowed."""


class ImportLogWarning(UserWarning):
    """Something the importer did that the user should know (a clock alignment, phases
    wrapped from just above a turn); the command line prints it as one stderr line."""


def _norm(name: str) -> str:
    return re.sub(r"[^a-z0-9]", "", name.lower())


def read_tum(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """TUM file -> (t_s (N,), pos_m (N, 3), quat_wxyz (N, 4) unit). Strictly increasing t."""
    path = Path(path)
    text = _guard(lambda: tabular.read_text(path, MAX_TRAJECTORY_BYTES, "TUM trajectory"))
    rows: list[list[float]] = []
    lines: list[int] = []
    names = ("t", "x", "y", "z", "qx", "qy", "qz", "qw")
    for ln, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.replace(",", " ").split()
        if len(parts) != 8:
            raise ImportLogError(
                f"{path} line {ln}: {len(parts)} fields; allowed: 8 (t x y z qx qy qz qw)")
        vals = []
        for name, v in zip(names, parts):
            try:
                x = float(v)
            except ValueError:
                raise ImportLogError(f"{path} line {ln}: field '{name}' is "
                                     f"{tabular.short(v)}; allowed: a number") from None
            if not np.isfinite(x):
                raise ImportLogError(f"{path} line {ln}: field '{name}' is {v!r}; allowed: "
                                     "a finite number")
            vals.append(x)
        rows.append(vals)
        lines.append(ln)
    if len(rows) < 2:
        raise ImportLogError(f"{path}: {len(rows)} poses; allowed: at least 2")
    a = np.asarray(rows)
    t = a[:, 0]
    bad = np.abs(t) > MAX_ABS_T_S
    if bad.any():
        i = int(np.argmax(bad))
        raise ImportLogError(f"{path} line {lines[i]}: t = {float(t[i])!r} s; allowed: |t| <= "
                             f"{MAX_ABS_T_S:.0e} s (seconds)")
    bad = np.any(np.abs(a[:, 1:4]) > MAX_ABS_POS_M, axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        raise ImportLogError(f"{path} line {lines[i]}: position {a[i, 1:4].tolist()} m; "
                             f"allowed: coordinates within ±{MAX_ABS_POS_M:.0e} m")
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise ImportLogError(f"{path} line {lines[i]}: t = {float(t[i])!r} s after "
                             f"{float(t[i - 1])!r} s; allowed: strictly increasing t")
    q = a[:, [7, 4, 5, 6]]                                   # wxyz
    n = np.linalg.norm(q, axis=1)
    bad = np.abs(n - 1.0) > 1e-2
    if bad.any():
        i = int(np.argmax(bad))
        raise ImportLogError(f"{path} line {lines[i]}: quaternion (qx qy qz qw) has norm "
                             f"{n[i]:.4g}; allowed: unit quaternions (norm within 0.01 of 1)")
    return t, a[:, 1:4], q / n[:, None]


def _guard(fn: Any) -> Any:
    """Run a tabular reader; its ReadTableError becomes an ImportLogError (same line)."""
    try:
        return fn()
    except ImportLogError:
        raise
    except ReadTableError as exc:
        raise ImportLogError(str(exc)) from None


def _matrix4(v: Any) -> np.ndarray | None:
    """A JSON 4x4 list of numbers (not booleans) -> (4, 4) float, else None."""
    if not (isinstance(v, list) and len(v) == 4):
        return None
    for row in v:
        if not (isinstance(row, list) and len(row) == 4):
            return None
        for x in row:
            if isinstance(x, bool) or not isinstance(x, int | float):
                return None
    try:
        return np.asarray(v, dtype=float)
    except (OverflowError, ValueError):
        return None


def read_mounts(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """mounts.json -> {antenna id: T_base_antenna (4, 4)}."""
    path = Path(path)
    data = _guard(lambda: tabular.read_json(path, MAX_MOUNTS_BYTES, "mounts file"))
    layout = '{"antennas": {"1": 4x4 list, ...}, "lidar": 4x4 list (optional)}'
    if not isinstance(data, dict) or "antennas" not in data:
        raise ImportLogError(f"{path}: no 'antennas' mapping; allowed: {layout}")
    extra = [k for k in data if k not in MOUNTS_KEYS]
    if extra:
        raise ImportLogError(f"{path}: unknown key {tabular.short(extra[0])}; allowed: "
                             f"{', '.join(MOUNTS_KEYS)}")
    ants = data["antennas"]
    if not isinstance(ants, dict) or not ants:
        raise ImportLogError(f"{path}: 'antennas' is {'empty' if ants == {} else 'not a mapping'}"
                             f"; allowed: {layout}")
    out = {}
    for k, v in ants.items():
        _guard(lambda k=k: tabular.check_id_text(k, "antenna id", f"{path}: antennas",
                                                 RESERVED_ANTENNA_IDS))
        what = f"{path}: antennas.{k}"
        T = _matrix4(v)
        if T is None:
            raise ImportLogError(f"{what}: not a 4x4 list of numbers; allowed: T_base_antenna "
                                 "as 4 rows of 4 numbers")
        if not np.all(np.isfinite(T)):
            raise ImportLogError(f"{what}: mount has a non-finite entry; allowed: finite "
                                 "numbers")
        if np.abs(T[3] - [0.0, 0.0, 0.0, 1.0]).max() > 1e-9:
            raise ImportLogError(f"{what}: last row is {T[3].tolist()}; allowed: [0, 0, 0, 1]")
        R = T[:3, :3]
        if np.abs(R @ R.T - np.eye(3)).max() > 1e-3:
            raise ImportLogError(f"{what}: mount rotation is not orthonormal; allowed: a "
                                 "rotation matrix (R R^T = I within 1e-3)")
        if np.linalg.det(R) < 0:
            raise ImportLogError(f"{what}: mount rotation has determinant -1 (a reflection); "
                                 "allowed: a proper rotation (det +1)")
        with np.errstate(over="ignore"):
            dist_m = float(np.linalg.norm(T[:3, 3]))
        if dist_m > MAX_MOUNT_OFFSET_M:
            raise ImportLogError(f"{what}: translation {T[:3, 3].tolist()} m; allowed: an "
                                 f"antenna at most {MAX_MOUNT_OFFSET_M:g} m from the base")
        out[str(k)] = T
    return out


def quat_to_rot(q_wxyz: np.ndarray) -> np.ndarray:
    """(N, 4) unit quaternions (w, x, y, z) -> (N, 3, 3) rotation matrices."""
    w, x, y, z = q_wxyz.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], axis=1)


def interpolate_pose(t_traj: np.ndarray, pos: np.ndarray, q_wxyz: np.ndarray,
                     t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pose at t_s (inside [t0, t_end]): linear position, slerp orientation.
    Returns pos (M, 3), R_world_base (M, 3, 3)."""
    i = np.clip(np.searchsorted(t_traj, t_s, side="right") - 1, 0, t_traj.size - 2)
    u = ((t_s - t_traj[i]) / (t_traj[i + 1] - t_traj[i]))[:, None]
    p = pos[i] * (1 - u) + pos[i + 1] * u
    q0, q1 = q_wxyz[i], q_wxyz[i + 1].copy()
    dot = np.sum(q0 * q1, axis=1)
    q1[dot < 0] *= -1.0
    dot = np.abs(dot)
    om = np.arccos(np.clip(dot, -1.0, 1.0))[:, None]
    so = np.sin(om)
    small = so[:, 0] < 1e-9
    with np.errstate(invalid="ignore", divide="ignore"):
        a = np.where(small[:, None], 1 - u, np.sin((1 - u) * om) / so)
        b = np.where(small[:, None], u, np.sin(u * om) / so)
    q = a * q0 + b * q1
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return p, quat_to_rot(q)


class _Columns:
    """Which log column gives each field (internal key -> header name) and the phase unit
    the columns' names (or the map) state."""

    def __init__(self) -> None:
        self.col: dict[str, str] = {}
        self.ignored: set[str] = set()
        self.stated_unit: str | None = None

    def get(self, key: str) -> str | None:
        return self.col.get(key)

    def family(self, fam: str) -> tuple[str, str] | None:
        """(key, column) of the family's field in use, if any."""
        for key in _FAMILIES[fam]:
            if key in self.col:
                return key, self.col[key]
        return None


def _resolve_map(column_map: dict[str, str], names: list[str], path: Path) -> _Columns:
    """Check ``--map COLUMN=FIELD`` against the header; the mapped fields and ignored columns."""
    cols = _Columns()
    for column, field in column_map.items():
        what = f"--map {tabular.short(f'{column}={field}', 60)}"
        if field not in MAP_FIELDS:
            raise ImportLogError(f"{what}: unknown field; allowed: {', '.join(MAP_FIELDS)}")
        if column not in names:
            near = [h for h in names if _norm(h) == _norm(column)]
            hint = (f" (did you mean {near[0]!r}?)" if near else
                    f"; its columns: {', '.join(tabular.short(h, 30) for h in names[:20])}")
            raise ImportLogError(f"{what}: {path} has no column {column!r}{hint}")
        key, unit = MAP_FIELDS[field]
        if key is None:
            cols.ignored.add(column)
            continue
        fam = next(f for f, keys in _FAMILIES.items() if key in keys)
        got = cols.family(fam)
        if got is not None:
            raise ImportLogError(f"{what}: column {got[1]!r} already gives the {_SHOWN[fam]} "
                                 f"(--map {got[1]}={column_map[got[1]]}); allowed: one column "
                                 "per field")
        cols.col[key] = column
        if key == "phase":
            cols.stated_unit = unit
    return cols


def _find_columns(names: list[str], path: Path, column_map: dict[str, str]) -> _Columns:
    """The column of each field: mapped ones first, then by name (``_ALIASES`` order) among
    the columns not mapped. Two columns with one normalised name, or two phase columns
    (their units may differ), are refused."""
    cols = _resolve_map(column_map, names, path)
    taken = set(cols.col.values()) | cols.ignored
    by_alias: dict[str, list[str]] = {}
    for h in names:
        if h not in taken:
            by_alias.setdefault(_norm(h), []).append(h)
    for fam, keys in _FAMILIES.items():
        if cols.family(fam) is not None:
            continue
        hits = [(key, by_alias[a]) for key in keys for a in _ALIASES[key] if a in by_alias]
        if not hits:
            continue
        if len(hits[0][1]) > 1 or (fam == "phase" and len(hits) > 1):
            both = [h for _, hs in hits for h in hs][:2]
            raise ImportLogError(f"{path}: columns {both[0]!r} and {both[1]!r} both give the "
                                 f"{_SHOWN[fam]}; allowed: one such column (--map "
                                 f"'{both[1]}=ignore' leaves one out)")
        key, (column,) = hits[0]
        cols.col[key] = column
        if fam == "phase":
            cols.stated_unit = _NAME_UNIT.get(_norm(column))
    return cols


def _check_phase(ph: np.ndarray, unit: str, col: str, where: Where, from_name: bool
                 ) -> str | None:
    """Phases [unit] must lie within one turn of their unit (rounding beyond it is wrapped:
    the warning text is returned); with enough reads they must also use more than a smaller
    unit's turn (radians read as degrees, degrees as LLRP)."""
    turn = PHASE_TURN[unit]
    tol = 0.0 if unit == "llrp" else PHASE_ROUNDING_TURNS * turn
    lo = 0.0 if unit == "llrp" else -turn - tol
    allowed = "[0, 4096)" if unit == "llrp" else ("[-2π, 2π]" if unit == "rad" else
                                                   "[-360, 360]")
    bad = ~((ph >= lo) & ((ph < turn) if unit == "llrp" else (ph <= turn + tol)))
    if bad.any():
        i = int(np.argmax(bad))
        a = abs(float(ph[i]))
        hint = ("; looks like degrees (--phase-unit deg)" if unit == "rad" and a <= 360.0 else
                "; looks like LLRP units (--phase-unit llrp)" if unit != "llrp" and a < 4096.0
                else "")
        raise ImportLogError(f"{where.at(i)}: column {col!r} is {float(ph[i])!r}, outside "
                             f"{allowed} for --phase-unit {unit}{hint}; allowed: one turn of "
                             f"phase in {unit}")
    if unit == "llrp":
        bad = ~tabular.is_whole(ph)
        if bad.any():
            i = int(np.argmax(bad))
            raise ImportLogError(f"{where.at(i)}: column {col!r} is {float(ph[i])!r}; allowed "
                                 "for --phase-unit llrp: whole numbers 0..4095")
    if ph.size >= MIN_READS_FOR_UNIT_CHECK:
        top = float(np.max(np.abs(ph)))
        for small, name in (("rad", "radians"), ("deg", "degrees")):
            if PHASE_TURN[small] < turn and top <= PHASE_TURN[small] * (1 + PHASE_ROUNDING_TURNS):
                fix = (f"--map '{col}=phase_{small}'" if from_name else
                       f"--phase-unit {small}")
                said = " as the column's name says" if from_name else ""
                raise ImportLogError(
                    f"{where.source}: all {ph.size} values of {col!r} lie within one turn in "
                    f"{name} (max {top:.4g}); they look like {name} ({fix}), not {unit}{said}")
    over = np.abs(ph) > turn
    if unit != "llrp" and over.any():
        i = int(np.argmax(np.abs(ph)))
        sym = {"rad": "2π", "deg": "360°"}[unit]
        return (f"warning: {where.source}: {int(over.sum())} of {ph.size} values of {col!r} lie "
                f"beyond ±{sym} (largest {float(ph[i])!r}, {where.unit} {i + where.base}), within "
                "rounding of one turn; wrapped into [0, 2π)")
    return None


def _check_time(t: np.ndarray, key: str, col: str, where: Where) -> None:
    """Timestamps in the unit of ``key``: whole µs for time_us, |t| <= MAX_ABS_T_S, and at
    most MAX_READ_RATE_HZ reads per second."""
    unit = _TIME_UNIT[key]
    scale = _TIME_SCALE_S[key]
    if key == "time_us":
        bad = ~tabular.is_whole(t)
        if bad.any():
            i = int(np.argmax(bad))
            raise ImportLogError(f"{where.at(i)}: column {col!r} is {float(t[i])!r}, not a "
                                 "whole number of µs (seconds or ms?); allowed: timestamps in "
                                 "whole µs (--map COLUMN=time_s or time_ms for others)")
    bad = np.abs(t) * scale > MAX_ABS_T_S
    if bad.any():
        i = int(np.argmax(bad))
        raise ImportLogError(f"{where.at(i)}: column {col!r} is {float(t[i])!r} {unit}; "
                             f"allowed: |t| <= {MAX_ABS_T_S:.0e} s (timestamps in {unit})")
    n = t.size
    if n >= MIN_READS_FOR_UNIT_CHECK:
        span_s = float(t.max() - t.min()) * scale
        if span_s <= 0 or (n - 1) / span_s > MAX_READ_RATE_HZ:
            rate = "all at one instant" if span_s <= 0 else f"{(n - 1) / span_s:.3g} reads/s"
            looks = {"time_us": "seconds or ms, not µs", "time_ms": "seconds, not ms",
                     "time_s": "broken"}[key]
            raise ImportLogError(
                f"{where.source}: column {col!r} puts {n} reads within {span_s:.3g} s "
                f"({rate}); allowed: at most {MAX_READ_RATE_HZ:g} reads/s: the timestamps "
                f"look like {looks}")


def _frequencies(cols: _Columns, channel_plan_hz: dict[int, float] | None,
                 num: Callable[[str], np.ndarray], where: Where, path: Path
                 ) -> tuple[np.ndarray, str]:
    """Carrier frequency [Hz] of every read, and the column it comes from."""
    got = cols.family("frequency")
    if got is None:
        allowed = [a for k in _FAMILIES["frequency"] for a in _ALIASES[k]]
        raise ImportLogError(f"{path}: no frequency or channel index column; allowed names: "
                             + ", ".join(allowed) + " (or --map COLUMN=frequency_hz|"
                             "frequency_mhz|frequency_khz|channel_index)")
    key, name = got
    if key in _FREQ_SCALE_HZ:
        v = num(key)
        scale = _FREQ_SCALE_HZ[key]
        unit = {1.0: "Hz", 1e3: "kHz", 1e6: "MHz"}[scale]
        f = np.round(v * scale, 3) if scale != 1.0 else v
        bad = ~((f >= FREQ_MIN_HZ) & (f <= FREQ_MAX_HZ))
        if bad.any():
            i = int(np.argmax(bad))
            x = float(v[i])
            guess = next(((u, fld) for u, fld, s in (("Hz", "frequency_hz", 1.0),
                                                     ("kHz", "frequency_khz", 1e3),
                                                     ("MHz", "frequency_mhz", 1e6))
                          if FREQ_MIN_HZ <= x * s <= FREQ_MAX_HZ and s != scale), None)
            hint = (f" (looks like {guess[0]}: --map '{name}={guess[1]}')" if guess else
                    f" (looks like a channel index: --map '{name}=channel_index' with "
                    "--channel-plan)" if 0 <= x <= 100 else "")
            raise ImportLogError(f"{where.at(i)}: column {name!r} is {x!r} {unit}{hint}; "
                                 f"allowed: carrier frequency in {unit} within "
                                 f"[{FREQ_MIN_HZ / scale:g}, {FREQ_MAX_HZ / scale:g}]")
        return f, name
    ch = num("channel")
    if channel_plan_hz is None:
        raise ImportLogError(
            f"{path}: column {name!r} gives channel indices only, and no channel plan was "
            "given; allowed: --channel-plan etsi (1..4: 865.7-867.5 MHz), fcc (1..50: "
            "902.75-927.25 MHz, ascending) or FILE (CSV index,frequency_hz: the reader's own "
            "table, as LLRP's FrequencyHopTable)")
    plan = channel_plan_hz
    keys = np.array(sorted(plan), dtype=float)
    vals = np.array([plan[int(k)] for k in keys], dtype=float)
    j = np.clip(np.searchsorted(keys, ch), 0, keys.size - 1)
    bad = keys[j] != ch
    if bad.any():
        i = int(np.argmax(bad))
        present = np.unique(ch)
        hint = ""
        if np.isin(present + 1, keys).all() and not np.isin(present, keys).all():
            hint = " (0-based? LLRP's ChannelIndex counts from 1)"
        elif plan == ETSI_CHANNELS_HZ and tabular.is_whole(present).all() and \
                np.isin(present, list(FCC_CHANNELS_HZ)).all():
            hint = " (an FCC reader? --channel-plan fcc or FILE)"
        raise ImportLogError(
            f"{where.at(i)}: channel index {ch[i]:g} not in the channel plan "
            f"(indices {min(plan)}..{max(plan)}){hint}")
    return vals[j], name


_BYTES_TEXT = re.compile(r"""^b(['"])(.*)\1$""")
_HEX_GROUPS = re.compile(r"^[0-9A-Fa-f]{4}(?: [0-9A-Fa-f]{4})+$")


def _epc_text(value: str) -> str:
    """sllurp's EPC bytes written as text (``b'3034...'``): the text inside; the Octane
    SDK's ``Epc.ToString()`` (hex in groups of four, ``E280 1160 ...``): the groups joined."""
    m = _BYTES_TEXT.match(value)
    if m:
        return m.group(2)
    return value.replace(" ", "") if _HEX_GROUPS.match(value) else value


def _unwrap_bytes_text(epc: np.ndarray, col: str, where: Where) -> np.ndarray:
    """Every EPC through ``_epc_text`` (each distinct value once)."""
    uniq, inv = np.unique(epc, return_inverse=True)
    inner = [_epc_text(str(u)) for u in uniq]
    if inner == [str(u) for u in uniq]:
        return epc
    for k, v in enumerate(inner):
        if v == "":
            i = int(np.flatnonzero(inv == k)[0])
            raise ImportLogError(f"{where.at(i)}: column {col!r} is {tabular.short(str(uniq[k]))}"
                                 ", an empty EPC; allowed: a non-empty id")
    return np.asarray(inner)[inv]


def _starts_with_comment(path: Path) -> bool:
    """Whether a file's first bytes (after a UTF-8 BOM) are '//'; False if unreadable."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(5)
    except OSError:
        return False
    return head.removeprefix(b"\xef\xbb\xbf").startswith(b"//")


def _clock_offset(t_log: np.ndarray, tt: np.ndarray, log_path: Path, traj_path: Path,
                  note: Callable[[str], None]) -> float:
    """Offset [s] that puts the log's clock on the trajectory's, when none is given (module
    docstring): 0 when the spans overlap; epoch against relative: the log's first read at the
    trajectory's start (noted); else refused."""
    l0, l1 = float(t_log.min()), float(t_log.max())
    t0, t1 = float(tt[0]), float(tt[-1])
    if l1 >= t0 and l0 <= t1:
        return 0.0
    kind = {True: "epoch", False: "relative"}
    log_epoch, tum_epoch = l0 >= EPOCH_MIN_S, t0 >= EPOCH_MIN_S
    spans = (f"the log {log_path} spans [{l0:.6f}, {l1:.6f}] s ({kind[log_epoch]}) and the "
             f"trajectory {traj_path} [{t0:.6f}, {t1:.6f}] s ({kind[tum_epoch]})")
    if log_epoch != tum_epoch and l1 - l0 <= t1 - t0:
        offset = t0 - l0
        note(f"note: {spans}: aligned the log's first read to the trajectory's start "
             f"(--time-offset-s {offset!r}); give --time-offset-s to set the offset yourself")
        return offset
    why = (f"the log lasts {l1 - l0:.6g} s, longer than the trajectory's {t1 - t0:.6g} s"
           if log_epoch != tum_epoch else f"both clocks are {kind[log_epoch]}, so no "
           "alignment can be assumed")
    if l1 - l0 > 100 * (t1 - t0) > 0:
        why += (f" (the log lasts {(l1 - l0) / (t1 - t0):.3g} times as long as the "
                "trajectory: is its time column in a smaller unit? --map COLUMN=time_us, "
                "time_ms or time_s)")
    raise ImportLogError(f"{spans}: they do not overlap and {why}; allowed: --time-offset-s S "
                         "(t = log time + S) to put the reads on the trajectory's clock")


def import_impinj(log_path: str | os.PathLike[str], trajectory_path: str | os.PathLike[str],
                  mounts_path: str | os.PathLike[str], *, phase_unit: str | None = None,
                  phase_sign: float = 1.0, channel_plan_hz: dict[int, float] | None = None,
                  time_offset_s: float | None = None, outside: str = "error",
                  column_map: dict[str, str] | None = None,
                  note: Callable[[str], None] | None = None) -> ReadTable:
    """Build a ReadTable from a reader log, a TUM base trajectory and antenna mounts.

    phase_unit "rad", "deg" or "llrp" (4096 per turn); None: the unit the phase column's
    name states (``PhaseAngleInRadians`` rad, ``ImpinjRFPhaseAngle`` llrp, ...), else rad.
    phase_sign -1 for readers whose phase decreases with distance. channel_plan_hz maps the
    log's channel index -> Hz (``relock.channel_plans``); needed only when the log has no
    frequency column. t_s = log time [s] + time_offset_s; None: align automatically (module
    docstring). outside "error" or "drop" for reads outside the trajectory's time span.
    column_map {column name: field} as ``MAP_FIELDS``. note(text): where the importer's
    notes and warnings go, once the import has succeeded (default: ``warnings.warn`` with
    ``ImportLogWarning``); a refused import gives only its error.
    """
    log_path = Path(log_path)
    trajectory_path = Path(trajectory_path)
    notes: list[str] = []
    if phase_unit is not None and phase_unit not in PHASE_TURN:
        raise ImportLogError(f"phase_unit={phase_unit!r}; allowed: {', '.join(PHASE_TURN)}")
    if outside not in ("error", "drop"):
        raise ImportLogError(f"outside={outside!r}; allowed: error, drop")
    if phase_sign not in (1.0, -1.0):
        raise ImportLogError(f"phase_sign={phase_sign!r}; allowed: 1, -1")
    if time_offset_s is not None and not (np.isfinite(time_offset_s)
                                          and abs(time_offset_s) <= MAX_ABS_T_S):
        raise ImportLogError(f"--time-offset-s {time_offset_s!r}: allowed: a finite offset, "
                             f"|S| <= {MAX_ABS_T_S:.0e} s")
    if _starts_with_comment(log_path):
        raise ImportLogError(f"{log_path} line 1: starts with '//', as an Impinj ItemTest "
                             "export ('//' comment lines, ';' between fields); allowed: a CSV "
                             "log with one header row of column names first")
    log = _guard(lambda: tabular.read_csv(log_path, what="reader log"))
    cols = _find_columns(log.names, log_path, dict(column_map or {}))
    for fam, label in (("epc", "EPC"), ("antenna", "antenna port"), ("time", "timestamp"),
                       ("phase", "phase angle")):
        if cols.family(fam) is None:
            allowed = [a for k in _FAMILIES[fam] for a in _ALIASES[k]]
            raise ImportLogError(f"{log_path}: no {label} column; allowed names: "
                                 + ", ".join(allowed) + " (or --map COLUMN=FIELD)")
    if log.n_rows == 0:
        raise ImportLogError(f"{log_path}: no reads (a header only); allowed: at least one read")
    src = str(log_path)
    where = Where(src, "line", 2)

    def name(key: str) -> str:
        return str(cols.get(key))

    def num(key: str) -> np.ndarray:
        v = _guard(lambda: tabular.float_column(log.columns[name(key)], name(key), where))
        _guard(lambda: tabular.finite_or_raise(v, name(key), where))
        return v

    epc = _guard(lambda: tabular.id_column(log.columns[name("epc")], name("epc"), where,
                                           strip=True))
    epc = _unwrap_bytes_text(epc, name("epc"), where)
    ant = _guard(lambda: tabular.id_column(log.columns[name("antenna")], name("antenna"),
                                           where, RESERVED_ANTENNA_IDS, strip=True))
    if cols.get("seen_count") is not None:
        n_seen = num("seen_count")
        bad = n_seen != 1
        if bad.any():
            i = int(np.argmax(bad))
            raise ImportLogError(
                f"{where.at(i)}: column {name('seen_count')!r} is {float(n_seen[i]):g}: the "
                "report stands for several reads with one phase and time; allowed: one read "
                "per report (TagSeenCount 1: report every tag, e.g. sllurp's "
                "report_every_n_tags=1, Octane's ReportMode Individual)")
    tkey, tcol = cols.family("time")  # type: ignore[misc]
    t_raw = num(tkey)
    _check_time(t_raw, tkey, tcol, where)
    ph_raw = num("phase")
    pcol = name("phase")
    stated = cols.stated_unit
    if phase_unit is not None and stated is not None and stated != phase_unit:
        how = "is mapped as" if cols.get("phase") in (column_map or {}) else "says"
        raise ImportLogError(f"{log_path}: column {pcol!r} {how} {stated}, but the phase "
                             f"unit is {phase_unit}; allowed: --phase-unit {stated} for it")
    unit = phase_unit or stated or "rad"
    warn = _check_phase(ph_raw, unit, pcol, where,
                        from_name=phase_unit is None and stated is not None
                        and pcol not in (column_map or {}))
    f, fname = _frequencies(cols, channel_plan_hz, num, where, log_path)
    _guard(lambda: check_frequency(f, where, fname))
    keys = {"tag": epc, "antenna": ant, "t": t_raw, "phase": ph_raw, "frequency": f}
    _guard(lambda: check_duplicate_reads(keys, src, 2, "line",
                                         ("tag", "antenna", "t", "phase", "frequency")))
    t_log = t_raw * _TIME_SCALE_S[tkey]
    _guard(lambda: check_time_order({**keys, "t": t_log}, src, 2, "line", tcol))
    ph = (phase_sign * ph_raw * (2.0 * np.pi / PHASE_TURN[unit])) % (2.0 * np.pi)
    ph = np.where(ph >= 2.0 * np.pi, 0.0, ph)
    tt, tp, tq = read_tum(trajectory_path)
    mounts = read_mounts(mounts_path)
    unknown = sorted(set(ant.tolist()) - set(mounts))
    if unknown:
        i = int(np.argmax(ant == unknown[0]))
        raise ImportLogError(f"{where.at(i)}: antenna port '{unknown[0]}' has no mount in "
                             f"{mounts_path}; known: {', '.join(sorted(mounts))}")
    if time_offset_s is None:
        offset = _clock_offset(t_log, tt, log_path, trajectory_path, notes.append)
        t_s = t_log + offset if offset == 0.0 else (t_log - t_log.min()) + tt[0]
    else:
        offset = float(time_offset_s)
        t_s = t_log + offset
    if warn is not None:
        notes.append(warn)
    inside = (t_s >= tt[0]) & (t_s <= tt[-1])
    if not inside.all():
        scale = {"time_us": "value * 1e-6", "time_ms": "value * 1e-3", "time_s": "value"}[tkey]
        span = (f"the trajectory {trajectory_path} spans [{tt[0]:.6f}, {tt[-1]:.6f}] s; the "
                f"reads [{t_s.min():.6f}, {t_s.max():.6f}] s (t = {scale} + {offset!r} s)")
        if outside == "error":
            i = int(np.argmax(~inside))
            raise ImportLogError(
                f"{where.at(i)}: read at t={t_s[i]:.6f} s is outside the trajectory: {span}; "
                "use --outside drop to leave such reads out, or --time-offset-s")
        if not inside.any():
            raise ImportLogError(f"{log_path}: no read inside the trajectory, so nothing to "
                                 f"import ({span}); allowed: reads within the trajectory's "
                                 "time span (--time-offset-s S shifts the log's clock)")
        epc, ant, t_s, ph, f = epc[inside], ant[inside], t_s[inside], ph[inside], f[inside]
    if t_s.size == 0:
        raise ImportLogError(f"{log_path}: no reads to import; allowed: at least one read")
    p_base, R_base = interpolate_pose(tt, tp, tq, t_s)
    pos = np.empty((t_s.size, 3))
    bore = np.empty((t_s.size, 3))
    for aid, T in mounts.items():  # loop over antennas only
        m = ant == aid
        if m.any():
            pos[m] = p_base[m] + R_base[m] @ T[:3, 3]
            bore[m] = R_base[m] @ T[:3, 2]
    bore /= np.linalg.norm(bore, axis=1, keepdims=True)
    try:
        table = ReadTable(tag=epc, antenna=ant, t_s=t_s, phase_rad=ph, freq_hz=f,
                          antenna_pos_m=pos, boresight=bore)
    except ReadTableError as exc:
        raise ImportLogError(f"{log_path}: the imported reads are not a valid read table "
                             f"({exc})") from None
    for text in notes:
        if note is not None:
            note(text)
        else:
            warnings.warn(text, ImportLogWarning, stacklevel=2)
    return table


#: The same function under a name that does not suggest one vendor.
import_log = import_impinj
