"""Route generators: a scenario's route as a dense xy polyline (numpy only)."""

from __future__ import annotations

from typing import Protocol

import numpy as np


class RouteFields(Protocol):
    """The route fields these generators read (`scenarios.schema.Route` has them). A protocol,
    not the model itself: the schema validates a route with these functions, so this module
    imports nothing from it."""

    @property
    def kind(self) -> str: ...
    @property
    def waypoints_m(self) -> tuple[tuple[float, float], ...]: ...
    @property
    def start_m(self) -> tuple[float, float]: ...
    @property
    def heading_deg(self) -> float: ...
    @property
    def length_m(self) -> float: ...
    @property
    def width_m(self) -> float: ...
    @property
    def turns(self) -> int: ...
    @property
    def corner_radius_m(self) -> float: ...
    @property
    def aisle_y_m(self) -> tuple[float, ...]: ...
    @property
    def end_x_m(self) -> float: ...
    @property
    def spacing_m(self) -> float: ...


_ARC_STEP_M = 0.002  # arcs are sampled this finely before resampling (smooth curvature)


def polyline_length_m(xy: np.ndarray) -> float:
    """Total length [m] of an (N, 2) polyline."""
    return float(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1)))


def route_bounds(route: RouteFields) -> tuple[float, tuple[float, float, float, float]]:
    """(upper bound of the route's length [m], xy bounding box (x0, y0, x1, y1) [m]).

    Cheap (no polyline): what `route_points` and the resource estimate need before the
    polyline is built. The bound is the length of the corner polygon (waypoints, straight,
    v), forward length + lateral travel (s), legs + half-circle turns (aisle_patrol).
    """
    L, W = route.length_m, route.width_m
    if route.kind == "waypoints":
        pts = np.asarray(route.waypoints_m, dtype=float).reshape(-1, 2)
    elif route.kind == "straight":
        pts = _local_to_world(route, np.array([[0.0, 0.0], [L, 0.0]]))
    elif route.kind == "v":
        pts = _local_to_world(route, np.array([[0.0, 0.0], [L / 2, W], [L, 0.0]]))
    elif route.kind == "s":
        corners = np.array([[0.0, -W / 2], [0.0, W / 2], [L, -W / 2], [L, W / 2]])
        pts = _local_to_world(route, corners)
        return float(L + route.turns * abs(W)), _box(pts)
    else:  # aisle_patrol
        x0, x1 = route.start_m[0], route.end_x_m
        ys = np.asarray(route.aisle_y_m, dtype=float)
        r = np.abs(np.diff(ys)) / 2
        length = (abs(route.start_m[1] - ys[0]) + len(ys) * abs(x1 - x0)
                  + float(np.pi * r.sum()))
        rmax = float(r.max()) if r.size else 0.0
        lo = (min(x0, x1) - rmax, float(min(ys.min(), route.start_m[1])))
        hi = (max(x0, x1) + rmax, float(max(ys.max(), route.start_m[1])))
        return float(length), (float(lo[0]), lo[1], float(hi[0]), hi[1])
    return float(np.sum(np.hypot(*np.diff(pts, axis=0).T))), _box(pts)


def _box(pts: np.ndarray) -> tuple[float, float, float, float]:
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def route_points(route: RouteFields) -> int:
    """An upper bound of the number of points `route_polyline` holds at its densest (the
    arcs' fine sampling before resampling, plus the resampled polyline)."""
    length, _ = route_bounds(route)
    corners = 8 * len(route.waypoints_m) + 48 * len(route.aisle_y_m)  # arcs' least samples
    return int(np.ceil(length / _ARC_STEP_M + length / route.spacing_m)) + corners + 400


def resample(xy: np.ndarray, spacing_m: float) -> np.ndarray:
    """Resample an (N, 2) polyline at (nearly) uniform arc-length spacing; keeps both ends."""
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-12])
    xy = xy[keep]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    n = max(int(np.ceil(s[-1] / spacing_m)), 1)
    s_new = np.linspace(0.0, s[-1], n + 1)
    return np.column_stack([np.interp(s_new, s, xy[:, 0]), np.interp(s_new, s, xy[:, 1])])


def _fillet(p0: np.ndarray, p1: np.ndarray, p2: np.ndarray, r_m: float) -> np.ndarray:
    """Points replacing the corner p1 of p0→p1→p2 by a circular arc of radius r_m."""
    a = p0 - p1
    b = p2 - p1
    la, lb = np.linalg.norm(a), np.linalg.norm(b)
    if la < 1e-12 or lb < 1e-12:  # a repeated waypoint: no corner to round
        return p1[None, :]
    a, b = a / la, b / lb
    cos_t = float(np.clip(a @ b, -1.0, 1.0))
    theta = np.arccos(cos_t)  # interior angle
    if r_m <= 0 or theta < 1e-6 or np.pi - theta < 1e-6:
        return p1[None, :]
    d = min(r_m / np.tan(theta / 2), 0.45 * la, 0.45 * lb)
    r = d * np.tan(theta / 2)
    t0 = p1 + a * d
    t1 = p1 + b * d
    bis = (a + b) / np.linalg.norm(a + b)
    c = p1 + bis * (r / np.sin(theta / 2))
    ang0 = np.arctan2(*(t0 - c)[::-1])
    ang1 = np.arctan2(*(t1 - c)[::-1])
    dang = (ang1 - ang0 + np.pi) % (2 * np.pi) - np.pi
    n = max(int(np.ceil(abs(dang) * r / _ARC_STEP_M)), 8)
    ang = ang0 + np.linspace(0.0, 1.0, n) * dang
    return c + r * np.column_stack([np.cos(ang), np.sin(ang)])


def _filleted(pts: np.ndarray, r_m: float) -> np.ndarray:
    out = [pts[:1]]
    for i in range(1, len(pts) - 1):
        out.append(_fillet(pts[i - 1], pts[i], pts[i + 1], r_m))
    out.append(pts[-1:])
    return np.concatenate(out, axis=0)


def _local_to_world(route: RouteFields, uv: np.ndarray) -> np.ndarray:
    h = np.deg2rad(route.heading_deg)
    c, s = np.cos(h), np.sin(h)
    x = route.start_m[0] + c * uv[:, 0] - s * uv[:, 1]
    y = route.start_m[1] + s * uv[:, 0] + c * uv[:, 1]
    return np.column_stack([x, y])


def route_polyline(route: RouteFields) -> np.ndarray:
    """The route as a dense (N, 2) xy polyline [m], points `route.spacing_m` apart."""
    L, W = route.length_m, route.width_m
    if route.kind == "waypoints":
        pts = _filleted(np.asarray(route.waypoints_m, dtype=float), route.corner_radius_m)
    elif route.kind == "straight":
        pts = _local_to_world(route, np.array([[0.0, 0.0], [L, 0.0]]))
    elif route.kind == "v":
        uv = np.array([[0.0, 0.0], [L / 2, W], [L, 0.0]])
        pts = _filleted(_local_to_world(route, uv), route.corner_radius_m)
    elif route.kind == "s":
        u = np.linspace(0.0, L, max(int(L / 0.002), 200))
        v = 0.5 * W * np.sin(np.pi * route.turns * u / L)
        pts = _local_to_world(route, np.column_stack([u, v]))
    elif route.kind == "aisle_patrol":
        x0, x1 = route.start_m[0], route.end_x_m
        ys = route.aisle_y_m
        parts: list[np.ndarray] = [np.array([[route.start_m[0], route.start_m[1]], [x0, ys[0]]])]
        for i, y in enumerate(ys):
            a, b = (x0, x1) if i % 2 == 0 else (x1, x0)
            parts.append(np.array([[a, y], [b, y]]))
            if i + 1 < len(ys):
                yn = ys[i + 1]
                r = abs(yn - y) / 2
                out = 1.0 if b >= a else -1.0  # bulge beyond the aisle end
                n_arc = max(int(np.ceil(np.pi * r / _ARC_STEP_M)), 48)
                ang = np.linspace(-np.pi / 2, np.pi / 2, n_arc) * np.sign(yn - y)
                cy = (y + yn) / 2
                parts.append(np.column_stack([b + out * r * np.cos(ang), cy + r * np.sin(ang)]))
        pts = np.concatenate(parts, axis=0)
    else:  # pragma: no cover - Literal guards this
        raise ValueError(route.kind)
    return resample(pts, route.spacing_m)


def sharp_turns(xy: np.ndarray, max_radius_m: float, min_turn_deg: float,
                merge_m: float = 0.05) -> list[tuple[int, int, float]]:
    """The corners of an (N, 2) polyline that a differential drive turns in place at.

    A corner is a run of points where the path turns tighter than `max_radius_m` (heading
    change per length > 1/max_radius_m), runs less than `merge_m` apart merged, whose net
    heading change, from `merge_m` before the run to `merge_m` after it, is at least
    `min_turn_deg`. Returns (first point, last point, net turn [rad], signed, left positive)
    per corner, that span included, in path order; the robot stops at the middle point of
    the run and turns to the heading of the segment after its last point.
    """
    xy = np.asarray(xy, dtype=float)
    if len(xy) < 3 or max_radius_m <= 0:
        return []
    d = np.diff(xy, axis=0)
    seg = np.linalg.norm(d, axis=1)
    h = np.arctan2(d[:, 1], d[:, 0])  # (N-1,) heading of each segment
    dh = (np.diff(h) + np.pi) % (2 * np.pi) - np.pi  # (N-2,) turn at points 1..N-2
    ds = np.maximum(0.5 * (seg[1:] + seg[:-1]), 1e-12)
    tight = np.abs(dh) > ds / max_radius_m
    s = np.concatenate([[0.0], np.cumsum(seg)])  # (N,) arc length
    runs: list[list[int]] = []  # [first, last] point index (into xy)
    for k in np.flatnonzero(tight):
        i = int(k) + 1
        if runs and s[i] - s[runs[-1][1]] < merge_m:
            runs[-1][1] = i
        else:
            runs.append([i, i])
    out = []
    for i0, i1 in runs:
        # the turn from `merge_m` before the run to `merge_m` after it (a rounded corner's
        # arc starts and ends with turns gentler than the threshold)
        j0 = max(int(np.searchsorted(s, s[i0] - merge_m, side="right")) - 1, 1)
        j1 = min(int(np.searchsorted(s, s[i1] + merge_m, side="left")), len(xy) - 2)
        turn = float(np.sum(dh[j0 - 1:j1]))
        if abs(turn) >= np.deg2rad(min_turn_deg):
            out.append((j0, j1, turn))
    return out
