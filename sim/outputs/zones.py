"""Tags grouped into faces ("zones"): the plane of tags a banner or a rack side shows.

A zone is a set of tags whose surface normals point the same way (to 15°) and whose
positions lie in one plane across that normal (gaps under `PLANE_GAP_M` merged): a
banner's front, one side of a rack row, the top of a stack. The x–z view of a run
(`sim.outputs.report.plot_elevation`) draws one panel per zone, and the run's summary
(`sim.outputs.diagnosis`) breaks its figures down by zone. Pure numpy.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

#: Normals within this azimuth step [deg] share a zone.
AZIMUTH_STEP_DEG = 15.0
#: Tags of one normal further apart across it than this [m] are in different planes.
PLANE_GAP_M = 0.5
#: At most this many zones; the smallest beyond are pooled as "other tags".
MAX_ZONES = 12
#: A normal with a vertical component above this is a horizontal face (floor, top of a box).
VERTICAL_NORMAL = 0.7


@dataclass(frozen=True)
class Zones:
    """zone (T,) int: each tag's zone; names (Z,); axis (Z, 3): each zone's horizontal
    axis along the face (unit, world frame; its dominant component positive); axis_label
    (Z,): "x [m]", "y [m]" or "along the face [m]"; normal (Z, 3): the zone's mean normal
    (zero for the pooled "other tags")."""

    zone: np.ndarray
    names: list[str]
    axis: np.ndarray
    axis_label: list[str]
    normal: np.ndarray

    def __len__(self) -> int:
        return len(self.names)


def _prefix_name(ids: list[str]) -> str:
    """The ids' common prefix without trailing separators and digits ("banner_left_000",
    "banner_right_049" -> "banner")."""
    p = os.path.commonprefix(ids) if ids else ""
    p = p.rstrip("0123456789").rstrip("_-. ")
    return p or "tags"


def _facing(n: np.ndarray) -> str:
    """'+y', '−x', 'up', or an azimuth in degrees, for a unit normal."""
    if n[2] > VERTICAL_NORMAL:
        return "up"
    if n[2] < -VERTICAL_NORMAL:
        return "down"
    az = float(np.degrees(np.arctan2(n[1], n[0])))
    for name, a in (("+x", 0.0), ("+y", 90.0), ("−x", 180.0), ("−x", -180.0), ("−y", -90.0)):
        if abs(az - a) < AZIMUTH_STEP_DEG / 2:
            return name
    return f"{az:.0f}°"


def _axis(n: np.ndarray) -> tuple[np.ndarray, str]:
    """The face's horizontal axis (dominant component positive) and its label."""
    if abs(n[2]) > VERTICAL_NORMAL or not np.any(n[:2]):
        return np.array([1.0, 0.0, 0.0]), "x [m]"
    u = np.array([-n[1], n[0], 0.0]) / np.hypot(n[0], n[1])
    k = int(np.argmax(np.abs(u[:2])))
    u = u * np.sign(u[k])
    if abs(u[k]) > np.cos(np.radians(AZIMUTH_STEP_DEG / 2)):
        return (np.eye(3)[k], "xy"[k] + " [m]")
    return u, "along the face [m]"


def zones(ids: np.ndarray, pos_m: np.ndarray, normal: np.ndarray) -> Zones:
    """Group tags (T,) with positions (T, 3) [m] and surface normals (T, 3) into faces."""
    ids = np.asarray(ids).astype(str)
    pos_m = np.asarray(pos_m, float).reshape(-1, 3)
    n = np.asarray(normal, float).reshape(-1, 3)
    T = len(ids)
    if T == 0:
        return Zones(np.zeros(0, int), [], np.zeros((0, 3)), [], np.zeros((0, 3)))
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    up = n[:, 2] > VERTICAL_NORMAL
    down = n[:, 2] < -VERTICAL_NORMAL
    az = np.degrees(np.arctan2(n[:, 1], n[:, 0]))
    n_bins = int(round(360.0 / AZIMUTH_STEP_DEG))
    key = np.mod(np.round(az / AZIMUTH_STEP_DEG).astype(int), n_bins)
    key = np.where(up, n_bins, np.where(down, n_bins + 1, key))
    groups: list[np.ndarray] = []
    for k in np.unique(key):
        idx = np.flatnonzero(key == k)
        if k >= n_bins:  # horizontal faces: one plane per height
            off = pos_m[idx, 2]
        else:
            a = np.radians(k * AZIMUTH_STEP_DEG)
            off = pos_m[idx, 0] * np.cos(a) + pos_m[idx, 1] * np.sin(a)
        order = np.argsort(off, kind="stable")
        cuts = np.flatnonzero(np.diff(off[order]) > PLANE_GAP_M) + 1
        groups.extend(np.split(idx[order], cuts))
    groups = [np.sort(g) for g in groups]
    if len(groups) > MAX_ZONES:
        groups.sort(key=lambda g: (-len(g), int(g[0])))
        rest = np.sort(np.concatenate(groups[MAX_ZONES - 1:]))
        groups = [*groups[:MAX_ZONES - 1], rest]
        pooled = len(groups) - 1
    else:
        pooled = -1
    # a stable reading order: by mean y, then mean x, then first tag
    order_key = [(round(float(pos_m[g, 1].mean()), 2), round(float(pos_m[g, 0].mean()), 2),
                  int(g[0])) for g in groups]
    reading = sorted(range(len(groups)), key=lambda i: (i == pooled, order_key[i]))
    zone = np.zeros(T, int)
    names, axes, labels, normals = [], [], [], []
    for z, gi in enumerate(reading):
        g = groups[gi]
        zone[g] = z
        if gi == pooled:
            names.append(f"other tags ({len(g)})")
            axes.append(np.array([1.0, 0.0, 0.0]))
            labels.append("x [m]")
            normals.append(np.zeros(3))
            continue
        nm = n[g].mean(axis=0)
        nm = nm / max(float(np.linalg.norm(nm)), 1e-12)
        ax, lab = _axis(nm)
        facing = _facing(nm)
        if facing in ("up", "down"):
            where = f"z = {pos_m[g, 2].mean():.2f} m"
        elif lab == "x [m]":
            where = f"y = {pos_m[g, 1].mean():.2f} m"
        elif lab == "y [m]":
            where = f"x = {pos_m[g, 0].mean():.2f} m"
        else:
            where = f"at ({pos_m[g, 0].mean():.1f}, {pos_m[g, 1].mean():.1f}) m"
        names.append(f"{_prefix_name(ids[g].tolist())}, facing {facing}, {where}")
        axes.append(ax)
        labels.append(lab)
        normals.append(nm)
    return Zones(zone, names, np.array(axes), labels, np.array(normals))
