"""Antenna mounts from height, tilt and side -> ``mounts.json`` (``python -m relock mounts``).

The conventions are the testbed's (``scenarios.schema.AntennaMount``, ``sim.robot``), so a file
written here for a robot described like a scenario's is the ``mounts.json`` that
``testbed simulate`` writes for it:

- robot base frame: x forward, y left, z up; origin on the floor between the wheels;
- an antenna faces azimuth ``side`` + ``yaw`` (from base x towards y: left 90°, right −90°,
  front 0°, back 180°) at elevation ``tilt`` (positive up); its frame's +z is the boresight,
  its +x the horizontal axis to the right of the boresight seen from behind;
- its phase centre is at (x + mast cos az, y + mast sin az, height): ``mast`` is the centre's
  distance from the mast axis towards the boresight azimuth (the testbed robot's 0.06 m by
  default).

``mounts.json`` (read by ``relock.importer.read_mounts``): a JSON object with
``"antennas"``: {antenna id: T_base_antenna as 4 rows of 4 numbers} and optionally
``"lidar"``: T_base_lidar, no other key.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import relock.tabular as tabular
from relock.io import RESERVED_ANTENNA_IDS, ReadTableError

#: Boresight azimuth of each side [deg], from base x towards base y.
SIDE_AZIMUTH_DEG = {"left": 90.0, "right": -90.0, "front": 0.0, "back": 180.0}
#: The testbed robot's phase-centre distance from its mast axis [m] (``sim.robot``).
TESTBED_MAST_OFFSET_M = 0.06
#: Largest |coordinate| of a mount [m] (the importer's limit too).
MAX_OFFSET_M = 100.0


class MountsError(ReadTableError):
    """A bad ``--antenna``/``--lidar`` description; one line naming it and what is allowed."""


@dataclass(frozen=True)
class AntennaMount:
    """One antenna on the robot: ``height_m`` above the floor, ``tilt_deg`` boresight
    elevation (+ up, within ±90), ``side`` it faces, ``yaw_deg`` extra azimuth, ``x_m`` /
    ``y_m`` offsets of the mast in the base frame, ``mast_m`` the phase centre's distance
    from the mast axis towards the boresight azimuth."""

    id: str
    height_m: float
    tilt_deg: float = 0.0
    side: str = "left"
    yaw_deg: float = 0.0
    x_m: float = 0.0
    y_m: float = 0.0
    mast_m: float = TESTBED_MAST_OFFSET_M


def antenna_rotation(side: str, yaw_deg: float, tilt_deg: float) -> np.ndarray:
    """R_base_antenna (3, 3): columns = antenna x (horizontal), y, z (boresight)."""
    az = np.deg2rad(SIDE_AZIMUTH_DEG[side] + yaw_deg)
    el = np.deg2rad(tilt_deg)
    z = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    x = np.array([np.sin(az), -np.cos(az), 0.0])
    return np.column_stack([x, np.cross(z, x), z])


def T_base_antenna(m: AntennaMount) -> np.ndarray:
    """T_base_antenna (4, 4) of a mount."""
    az = np.deg2rad(SIDE_AZIMUTH_DEG[m.side] + m.yaw_deg)
    T = np.eye(4)
    T[:3, :3] = antenna_rotation(m.side, m.yaw_deg, m.tilt_deg)
    T[:3, 3] = [m.x_m + m.mast_m * np.cos(az), m.y_m + m.mast_m * np.sin(az), m.height_m]
    return T


def T_base_lidar(height_m: float, x_m: float = 0.0) -> np.ndarray:
    """T_base_lidar (4, 4): axes along the base's, at (x_m, 0, height_m)."""
    T = np.eye(4)
    T[:3, 3] = [x_m, 0.0, height_m]
    return T


def mounts_content(antennas: list[AntennaMount],
                   lidar: tuple[float, float] | None = None) -> dict[str, Any]:
    """The ``mounts.json`` object of the antennas (and a lidar (height_m, x_m))."""
    out: dict[str, Any] = {"antennas": {m.id: T_base_antenna(m).tolist() for m in antennas}}
    if lidar is not None:
        out["lidar"] = T_base_lidar(*lidar).tolist()
    return out


def _number(text: str, key: str, what: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise MountsError(f"{what}: {key}={tabular.short(text)} is not a number") from None
    if not math.isfinite(v):
        raise MountsError(f"{what}: {key}={text}; allowed: a finite number")
    return v


_KEYS = {"height": "height_m", "tilt": "tilt_deg", "side": "side", "yaw": "yaw_deg",
         "x": "x_m", "y": "y_m", "mast": "mast_m"}
_ANTENNA_FORM = ("ID:height=M[,tilt=DEG][,side=left|right|front|back][,yaw=DEG][,x=M][,y=M]"
                 "[,mast=M]")


def _pairs(text: str, what: str, allowed: tuple[str, ...]) -> dict[str, str]:
    out: dict[str, str] = {}
    for part in text.split(","):
        key, eq, value = part.partition("=")
        key, value = key.strip().lower(), value.strip()
        if not eq or not key:
            raise MountsError(f"{what}: {tabular.short(part.strip())} is not KEY=VALUE; "
                              f"allowed keys: {', '.join(allowed)}")
        if key not in allowed:
            raise MountsError(f"{what}: unknown key {tabular.short(key)}; allowed: "
                              f"{', '.join(allowed)}")
        if key in out:
            raise MountsError(f"{what}: {key} given twice; allowed: each key once")
        out[key] = value
    return out


def parse_antenna(text: str) -> AntennaMount:
    """``ID:height=0.63,tilt=30,side=left`` -> AntennaMount (checked)."""
    what = f"--antenna {tabular.short(text, 60)}"
    aid, colon, rest = text.partition(":")
    aid = aid.strip()
    if not colon:
        raise MountsError(f"{what}: no ':' after the antenna id; allowed: {_ANTENNA_FORM}")
    try:
        tabular.check_id_text(aid, "antenna id", what, RESERVED_ANTENNA_IDS)
    except ReadTableError as exc:
        raise MountsError(str(exc)) from None
    kv = _pairs(rest, what, tuple(_KEYS))
    if "height" not in kv:
        raise MountsError(f"{what}: no height; allowed: {_ANTENNA_FORM}")
    args: dict[str, Any] = {}
    for key, value in kv.items():
        if key == "side":
            side = value.lower()
            if side not in SIDE_AZIMUTH_DEG:
                raise MountsError(f"{what}: side={tabular.short(value)}; allowed: "
                                  f"{', '.join(SIDE_AZIMUTH_DEG)}")
            args["side"] = side
            continue
        v = _number(value, key, what)
        if key == "tilt" and not -90.0 <= v <= 90.0:
            raise MountsError(f"{what}: tilt={v:g}; allowed: -90..90 degrees (+ up)")
        if key == "height" and not 0.0 < v <= MAX_OFFSET_M:
            raise MountsError(f"{what}: height={v:g}; allowed: 0 < height <= "
                              f"{MAX_OFFSET_M:g} m above the floor")
        if key == "mast" and not 0.0 <= v <= MAX_OFFSET_M:
            raise MountsError(f"{what}: mast={v:g}; allowed: 0..{MAX_OFFSET_M:g} m")
        if key in ("x", "y") and abs(v) > MAX_OFFSET_M:
            raise MountsError(f"{what}: {key}={v:g}; allowed: within ±{MAX_OFFSET_M:g} m")
        if key == "yaw" and abs(v) > 360.0:
            raise MountsError(f"{what}: yaw={v:g}; allowed: -360..360 degrees")
        args[_KEYS[key]] = v
    return AntennaMount(id=aid, **args)


def parse_lidar(text: str) -> tuple[float, float]:
    """``height=0.45[,x=0.1]`` -> (height_m, x_m)."""
    what = f"--lidar {tabular.short(text, 60)}"
    kv = _pairs(text, what, ("height", "x"))
    if "height" not in kv:
        raise MountsError(f"{what}: no height; allowed: height=M[,x=M]")
    h = _number(kv["height"], "height", what)
    x = _number(kv.get("x", "0"), "x", what)
    if not 0.0 < h <= MAX_OFFSET_M or abs(x) > MAX_OFFSET_M:
        raise MountsError(f"{what}: allowed: 0 < height <= {MAX_OFFSET_M:g} m, |x| <= "
                          f"{MAX_OFFSET_M:g} m")
    return h, x


def build(antennas: list[str], lidar: str | None = None) -> dict[str, Any]:
    """The ``--antenna`` texts (and a ``--lidar`` text) -> the ``mounts.json`` object."""
    if not antennas:
        raise MountsError(f"no --antenna; allowed: one or more --antenna {_ANTENNA_FORM}")
    mounts = [parse_antenna(a) for a in antennas]
    seen: set[str] = set()
    for m in mounts:
        if m.id in seen:
            raise MountsError(f"--antenna {m.id}: antenna id given twice; allowed: each id once")
        seen.add(m.id)
    return mounts_content(mounts, None if lidar is None else parse_lidar(lidar))


def is_mounts_file(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a readable, valid ``mounts.json`` (an earlier output)."""
    from relock.importer import read_mounts

    try:
        read_mounts(path)
    except (ReadTableError, OSError):
        return False
    return True


def write_mounts(path: str | os.PathLike[str], content: dict[str, Any]) -> None:
    """Write ``content`` as ``mounts.json`` atomically (2-space indent, as the testbed)."""
    from relock.outfile import atomic_write

    text = json.dumps(content, indent=2) + "\n"
    atomic_write(Path(path), lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))


def summary(content: dict[str, Any]) -> list[str]:
    """One line per antenna: phase centre and boresight in the base frame."""
    lines = []
    for aid, T in content["antennas"].items():
        T = np.asarray(T)
        p, b = T[:3, 3], T[:3, 2]
        lines.append(f"antenna {aid}: phase centre ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m, "
                     f"boresight ({b[0]:.3f}, {b[1]:.3f}, {b[2]:.3f}) in the base frame")
    return lines
