"""Importer: Impinj-style reader log + TUM base trajectory + antenna mounts -> ReadTable.

Log: CSV with a header; columns found by (case/punctuation-insensitive) name:
  EPC            epc | tag | epcid | tagid
  antenna port   antenna_port | antennaport | antennaportnumber | antenna | port
  timestamp [us] timestamp_us | firstseentimestamp | firstseentime | lastseentime |
                 timestamp | time_us
  RSSI [dBm]     peak_rssi_dbm | peakrssiindbm | rssi | rssi_dbm   (optional, not used)
  phase          phase_angle | phaseangle | phaseangleinradians | phase | phase_rad |
                 phase_deg   (unit: ``phase_unit``)
  and either     frequency | frequency_hz  [Hz]  or  channelinmhz | frequency_mhz [MHz]
  or             channel_index | channelindex | channel  (index into ``channel_plan_hz``)
Trajectory: TUM lines ``t x y z qx qy qz qw`` of the robot base in the world frame (parsed
here; relock imports nothing from slam). Mounts: JSON ``{"antennas": {"1": 4x4, ...}}``
(``T_base_antenna``; the site's +z axis is the boresight), as the testbed writes it.
Antenna pose of each read: trajectory interpolated at the read time (linear position,
slerp orientation), composed with the mount.
"""

from __future__ import annotations

import csv
import json
import os
import re
from pathlib import Path

import numpy as np

from relock.io import ReadTable, ReadTableError

#: FCC Part 15 plan: 50 channels, 902.75 MHz + 0.5 MHz * (index - 1), index 1..50.
FCC_CHANNELS_HZ = {i: 902.75e6 + 0.5e6 * (i - 1) for i in range(1, 51)}

_ALIASES = {
    "epc": ("epc", "tag", "epcid", "tagid"),
    "antenna": ("antennaport", "antennaportnumber", "antenna", "port"),
    "time_us": ("timestampus", "firstseentimestamp", "firstseentime", "lastseentime",
                "timestamp", "timeus"),
    "phase": ("phaseangle", "phaseangleinradians", "phase", "phaserad", "phasedeg"),
    "freq_hz": ("frequency", "frequencyhz"),
    "freq_mhz": ("channelinmhz", "frequencymhz"),
    "channel": ("channelindex", "channel"),
}


class ImportLogError(ReadTableError):
    """Bad reader log, trajectory or mounts file; one line naming file, where, allowed."""


def _norm(name: str) -> str:
    return re.sub(r"[^a-z0-9]", "", name.lower())


def read_tum(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """TUM file -> (t_s (N,), pos_m (N, 3), quat_wxyz (N, 4) unit). Strictly increasing t."""
    path = Path(path)
    if not path.is_file():
        raise ImportLogError(f"{path}: file not found")
    rows = []
    with open(path, encoding="utf-8") as fh:
        for ln, line in enumerate(fh, 1):
            s = line.strip()
            if not s or s.startswith("#"):
                continue
            parts = s.replace(",", " ").split()
            if len(parts) != 8:
                raise ImportLogError(
                    f"{path} line {ln}: {len(parts)} fields; allowed: 8 (t x y z qx qy qz qw)")
            try:
                rows.append([float(v) for v in parts])
            except ValueError:
                raise ImportLogError(f"{path} line {ln}: non-numeric field; allowed: numbers") \
                    from None
    if len(rows) < 2:
        raise ImportLogError(f"{path}: {len(rows)} poses; allowed: at least 2")
    a = np.asarray(rows)
    if not np.all(np.isfinite(a)):
        raise ImportLogError(f"{path}: NaN/inf in poses; allowed: finite numbers")
    t = a[:, 0]
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        raise ImportLogError(f"{path}: time not strictly increasing at pose {bad[0] + 2}; "
                             "allowed: strictly increasing t")
    q = a[:, [7, 4, 5, 6]]                                   # wxyz
    n = np.linalg.norm(q, axis=1)
    if np.any(np.abs(n - 1.0) > 1e-2):
        i = int(np.argmax(np.abs(n - 1.0) > 1e-2))
        raise ImportLogError(f"{path}: quaternion of pose {i + 1} has norm {n[i]:.4g}; "
                             "allowed: unit quaternions")
    return t, a[:, 1:4], q / n[:, None]


def read_mounts(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """mounts.json -> {antenna id: T_base_antenna (4, 4)}."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ImportLogError(f"{path}: file not found") from None
    except json.JSONDecodeError as exc:
        raise ImportLogError(f"{path}: not JSON ({exc.msg} at line {exc.lineno})") from None
    ants = data.get("antennas", data) if isinstance(data, dict) else None
    if not isinstance(ants, dict) or not ants:
        raise ImportLogError(f"{path}: no 'antennas' mapping; allowed: "
                             '{"antennas": {"1": 4x4 list, ...}}')
    out = {}
    for k, v in ants.items():
        T = np.asarray(v, dtype=float) if isinstance(v, list) else np.zeros(0)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ImportLogError(f"{path}: antenna '{k}' mount is not a finite 4x4 matrix")
        R = T[:3, :3]
        if np.abs(R @ R.T - np.eye(3)).max() > 1e-3:
            raise ImportLogError(f"{path}: antenna '{k}' mount rotation is not orthonormal")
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


def _read_log(path: Path) -> dict[str, list[str]]:
    if not path.is_file():
        raise ImportLogError(f"{path}: file not found")
    with open(path, newline="", encoding="utf-8") as fh:
        rd = csv.reader(fh)
        try:
            header = next(rd)
        except StopIteration:
            raise ImportLogError(f"{path}: empty file; allowed: CSV with a header") from None
        rows = list(rd)
    cols: dict[str, list[str]] = {h: [] for h in header}
    for ln, r in enumerate(rows, 2):
        if len(r) != len(header):
            raise ImportLogError(f"{path} line {ln}: {len(r)} fields; header has {len(header)}")
        for h, v in zip(header, r):
            cols[h].append(v)
    return cols


def _find(cols: dict[str, list[str]], key: str) -> str | None:
    normed = {_norm(h): h for h in cols}
    for alias in _ALIASES[key]:
        if alias in normed:
            return normed[alias]
    return None


def _floats(vals: list[str], name: str, path: Path) -> np.ndarray:
    out = np.empty(len(vals))
    for i, v in enumerate(vals):
        try:
            out[i] = float(v)
        except ValueError:
            raise ImportLogError(
                f"{path} line {i + 2}: column '{name}' is {v!r}; allowed: a number") from None
    if not np.all(np.isfinite(out)):
        i = int(np.argmax(~np.isfinite(out)))
        raise ImportLogError(f"{path} line {i + 2}: column '{name}' is {vals[i]!r}; "
                             "allowed: a finite number")
    return out


def import_impinj(log_path: str | os.PathLike[str], trajectory_path: str | os.PathLike[str],
                  mounts_path: str | os.PathLike[str], *, phase_unit: str = "rad",
                  phase_sign: float = 1.0, channel_plan_hz: dict[int, float] | None = None,
                  time_offset_s: float = 0.0, outside: str = "error") -> ReadTable:
    """Build a ReadTable from a reader log, a TUM base trajectory and antenna mounts.

    phase_unit "rad" or "deg"; phase_sign -1 for readers whose phase decreases with
    distance; channel_plan_hz maps channel index -> Hz (default FCC 50-channel plan);
    t_s = timestamp_us * 1e-6 + time_offset_s (clock alignment with the trajectory);
    outside "error" or "drop" for reads outside the trajectory's time span.
    """
    log_path = Path(log_path)
    if phase_unit not in ("rad", "deg"):
        raise ImportLogError(f"phase_unit={phase_unit!r}; allowed: rad, deg")
    if outside not in ("error", "drop"):
        raise ImportLogError(f"outside={outside!r}; allowed: error, drop")
    cols = _read_log(log_path)
    names = {k: _find(cols, k) for k in _ALIASES}
    for need, label in (("epc", "EPC"), ("antenna", "antenna port"),
                        ("time_us", "timestamp in us"), ("phase", "phase angle")):
        if names[need] is None:
            raise ImportLogError(f"{log_path}: no {label} column; allowed names: "
                                 + ", ".join(_ALIASES[need]))
    epc = np.asarray(cols[str(names["epc"])], dtype=str)
    ant = np.asarray([v.strip() for v in cols[str(names["antenna"])]], dtype=str)
    t_s = _floats(cols[str(names["time_us"])], str(names["time_us"]), log_path) * 1e-6 \
        + time_offset_s
    ph = _floats(cols[str(names["phase"])], str(names["phase"]), log_path)
    if phase_unit == "deg":
        ph = np.deg2rad(ph)
    ph = (phase_sign * ph) % (2.0 * np.pi)
    ph = np.where(ph >= 2.0 * np.pi, 0.0, ph)
    if names["freq_hz"] is not None:
        f = _floats(cols[str(names["freq_hz"])], str(names["freq_hz"]), log_path)
    elif names["freq_mhz"] is not None:
        f = _floats(cols[str(names["freq_mhz"])], str(names["freq_mhz"]), log_path) * 1e6
    elif names["channel"] is not None:
        plan = FCC_CHANNELS_HZ if channel_plan_hz is None else channel_plan_hz
        ch = _floats(cols[str(names["channel"])], str(names["channel"]), log_path)
        keys = np.array(sorted(plan), dtype=float)
        vals = np.array([plan[int(k)] for k in keys], dtype=float)
        j = np.clip(np.searchsorted(keys, ch), 0, keys.size - 1)
        bad = keys[j] != ch
        if bad.any():
            i = int(np.argmax(bad))
            raise ImportLogError(
                f"{log_path} line {i + 2}: channel index {ch[i]:g} not in the channel plan "
                f"(indices {min(plan)}..{max(plan)})")
        f = vals[j]
    else:
        raise ImportLogError(f"{log_path}: no frequency or channel index column; allowed names: "
                             + ", ".join(_ALIASES["freq_hz"] + _ALIASES["freq_mhz"]
                                         + _ALIASES["channel"]))
    tt, tp, tq = read_tum(trajectory_path)
    mounts = read_mounts(mounts_path)
    unknown = sorted(set(ant.tolist()) - set(mounts))
    if unknown:
        raise ImportLogError(f"{log_path}: antenna port '{unknown[0]}' has no mount in "
                             f"{mounts_path}; known: {', '.join(sorted(mounts))}")
    inside = (t_s >= tt[0]) & (t_s <= tt[-1])
    if not inside.all():
        if outside == "error":
            i = int(np.argmax(~inside))
            raise ImportLogError(
                f"{log_path} line {i + 2}: read at t={t_s[i]:.6f} s is outside the trajectory "
                f"[{tt[0]:.6f}, {tt[-1]:.6f}] s; use outside='drop' or time_offset_s")
        epc, ant, t_s, ph, f = epc[inside], ant[inside], t_s[inside], ph[inside], f[inside]
    p_base, R_base = interpolate_pose(tt, tp, tq, t_s)
    pos = np.empty((t_s.size, 3))
    bore = np.empty((t_s.size, 3))
    for aid, T in mounts.items():  # loop over antennas only
        m = ant == aid
        if m.any():
            pos[m] = p_base[m] + R_base[m] @ T[:3, 3]
            bore[m] = R_base[m] @ T[:3, 2]
    bore /= np.linalg.norm(bore, axis=1, keepdims=True)
    return ReadTable(tag=epc, antenna=ant, t_s=t_s, phase_rad=ph, freq_hz=f,
                     antenna_pos_m=pos, boresight=bore)
