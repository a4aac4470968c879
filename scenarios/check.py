"""Geometric sanity checks of a Scenario (numpy only)."""

from __future__ import annotations

from collections import Counter

import numpy as np

from scenarios.budget import check_budget
from scenarios.derived import reader_faults_conflict
from scenarios.layout import Solid, reference_build, solids, tag_layout
from scenarios.loader import ScenarioError
from scenarios.routes import route_polyline
from scenarios.schema import BannerTags, Scenario, ShelfTags

_EPS = 1e-6


def _point_box_distance_xy(pts: np.ndarray, s: Solid) -> np.ndarray:
    """Distance (N,) [m] from xy points (N, 2) to a solid's footprint (0 inside)."""
    c, sn = np.cos(s.yaw_rad), np.sin(s.yaw_rad)
    d = pts - np.asarray(s.center_m[:2])
    lx = c * d[:, 0] + sn * d[:, 1]
    ly = -sn * d[:, 0] + c * d[:, 1]
    qx = np.maximum(np.abs(lx) - s.size_m[0] / 2, 0.0)
    qy = np.maximum(np.abs(ly) - s.size_m[1] / 2, 0.0)
    return np.hypot(qx, qy)


def _duplicates(items: list[str]) -> list[str]:
    return sorted(k for k, n in Counter(items).items() if n > 1)


def check_scenario(sc: Scenario, *, resources: bool = True) -> None:
    """Raise ScenarioError (one line) unless the scenario is geometrically sound.

    Checks: unique names and antenna ids; references to banners/racks/antennas exist; with
    `resources`, the memory and CPU time a run needs within the limits
    (`scenarios.budget.check_budget`, before any geometry is expanded); every solid and tag
    inside the room; antennas and lidar below the ceiling; the whole route inside the room
    and at least the robot's footprint radius from every solid; fault windows well-formed.
    """
    name = sc.name
    sx, sy, sz = sc.space.room.size_m
    # names
    names = [w.name for w in sc.space.walls] + [b.name for b in sc.space.clutter]
    names += [r.name for r in sc.space.racks] + [b.name for b in sc.space.banners]
    dup = _duplicates(names)
    if dup:
        raise ScenarioError(f"{name}: space: duplicate item name '{dup[0]}'; names must be unique")
    ids = [a.id for a in sc.robot.antennas]
    if not ids:
        raise ScenarioError(f"{name}: robot.antennas: empty; at least one antenna is required")
    dup = _duplicates(ids)
    if dup:
        raise ScenarioError(f"{name}: robot.antennas: duplicate id '{dup[0]}'; ids must be unique")
    for i, a in enumerate(sc.robot.antennas):
        if a.height_m >= sz:
            raise ScenarioError(
                f"{name}: robot.antennas.{i}.height_m = {a.height_m}: must be below the room "
                f"height {sz}"
            )
    if sc.robot.lidar.height_m >= sz:
        raise ScenarioError(f"{name}: robot.lidar.height_m = {sc.robot.lidar.height_m}: must be "
                            f"below the room height {sz}")
    banners = {b.name for b in sc.space.banners}
    racks = {r.name for r in sc.space.racks}
    for i, popn in enumerate(sc.tags):
        if isinstance(popn, BannerTags) and popn.banner not in banners:
            raise ScenarioError(f"{name}: tags.{i}.banner = '{popn.banner}': no such banner "
                                f"(banners: {', '.join(sorted(banners)) or 'none'})")
        if isinstance(popn, ShelfTags):
            for rn in popn.racks:
                if rn not in racks:
                    raise ScenarioError(f"{name}: tags.{i}.racks: '{rn}' is not a rack "
                                        f"(racks: {', '.join(sorted(racks)) or 'none'})")
    for i, f in enumerate(sc.faults.antenna_dead):
        if f.antenna not in ids:
            raise ScenarioError(f"{name}: faults.antenna_dead.{i}.antenna = '{f.antenna}': no "
                                f"such antenna (antennas: {', '.join(ids)})")
    twice = reader_faults_conflict(sc)
    if twice:
        raise ScenarioError(f"{name}: {twice}")
    for i, win in enumerate(sc.reader.faults.dead_antennas):
        if win.antenna not in ids:
            raise ScenarioError(f"{name}: reader.faults.dead_antennas.{i}.antenna = "
                                f"'{win.antenna}': no such antenna (antennas: {', '.join(ids)})")
    for i, port in enumerate(sc.reader.antenna_sequence or ()):
        if port not in ids:
            raise ScenarioError(f"{name}: reader.antenna_sequence.{i} = '{port}': no such "
                                f"antenna (antennas: {', '.join(ids)})")
    for i, pc in enumerate(sc.reader.ports):
        if pc.antenna not in ids:
            raise ScenarioError(f"{name}: reader.ports.{i}.antenna = '{pc.antenna}': no such "
                                f"antenna (antennas: {', '.join(ids)})")
    if resources:
        check_budget(sc)
    # solids inside the room (perimeter walls excluded)
    sol = [s for s in solids(sc)
           if not (s.kind == "wall" and s.name.startswith(("wall_", "ceiling")))]
    ref = reference_build()
    if ref:
        for s in sol:
            cxy = s.corners_xy()
            zlo = s.center_m[2] - s.size_m[2] / 2
            zhi = s.center_m[2] + s.size_m[2] / 2
            if (cxy.min() < -_EPS or cxy[:, 0].max() > sx + _EPS or cxy[:, 1].max() > sy + _EPS
                    or zlo < -_EPS or zhi > sz + _EPS):
                raise ScenarioError(f"{name}: space: '{s.name}' extends outside the room "
                                    f"[0, {sx}] × [0, {sy}] × [0, {sz}] m")
    elif sol:  # every solid at once: centres, sizes (N, 3), yaw cos and sin (N, 1)
        C = np.array([s.center_m for s in sol], float)
        S = np.array([s.size_m for s in sol], float)
        yaw = np.array([s.yaw_rad for s in sol], float)
        cos, sin = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
        lx = np.array([-1.0, 1.0, 1.0, -1.0]) * (S[:, :1] / 2)  # (N, 4) the corners
        ly = np.array([-1.0, -1.0, 1.0, 1.0]) * (S[:, 1:2] / 2)
        cx = lx * cos - ly * sin + C[:, :1]
        cy = lx * sin + ly * cos + C[:, 1:2]
        zlo = C[:, 2] - S[:, 2] / 2
        zhi = C[:, 2] + S[:, 2] / 2
        out = ((np.minimum(cx.min(1), cy.min(1)) < -_EPS) | (cx.max(1) > sx + _EPS)
               | (cy.max(1) > sy + _EPS) | (zlo < -_EPS) | (zhi > sz + _EPS))
        if out.any():
            s = sol[int(np.argmax(out))]
            raise ScenarioError(f"{name}: space: '{s.name}' extends outside the room "
                                f"[0, {sx}] × [0, {sy}] × [0, {sz}] m")
    # tags
    tags = tag_layout(sc, np.random.default_rng(0))
    seen: set[str] = set()
    for t in tags.ids:
        if t in seen:
            raise ScenarioError(f"{name}: tags: duplicate tag id '{t}'; ids must be unique")
        seen.add(t)
    if len(tags.ids):
        p = tags.pos_m
        bad = np.flatnonzero((p[:, 0] < 0) | (p[:, 0] > sx) | (p[:, 1] < 0) | (p[:, 1] > sy)
                             | (p[:, 2] < 0) | (p[:, 2] > sz))
        if len(bad):
            k = int(bad[0])
            raise ScenarioError(f"{name}: tags: tag '{tags.ids[k]}' at "
                                f"({p[k, 0]:.3f}, {p[k, 1]:.3f}, {p[k, 2]:.3f}) m is outside the "
                                f"room [0, {sx}] × [0, {sy}] × [0, {sz}] m")
    # route
    xy = route_polyline(sc.route)
    if sc.robot.start_xy_m is not None:
        xy = np.vstack([np.asarray(sc.robot.start_xy_m, dtype=float)[None], xy])
    r = sc.robot.footprint_radius_m
    out = np.flatnonzero((xy[:, 0] < r) | (xy[:, 0] > sx - r) | (xy[:, 1] < r)
                         | (xy[:, 1] > sy - r))
    if len(out):
        k = int(out[0])
        raise ScenarioError(f"{name}: route: point ({xy[k, 0]:.2f}, {xy[k, 1]:.2f}) m is not "
                            f"inside the room by the robot radius {r} m "
                            f"(room {sx} × {sy} m)")
    if ref:
        for s in sol:
            d = _point_box_distance_xy(xy, s)
            k = int(np.argmin(d))
            if d[k] < r:
                raise ScenarioError(f"{name}: route: point ({xy[k, 0]:.2f}, {xy[k, 1]:.2f}) m "
                                    f"is {d[k]:.2f} m from '{s.name}'; clearance must be ≥ "
                                    f"the robot radius {r} m")
    elif sol:
        # the solids that may come within r of the route: a lower bound of their distance
        # (centre to the route's bounding box, less the footprint's half diagonal) below r
        lo, hi = xy.min(0), xy.max(0)
        gap = np.hypot(*np.maximum(np.maximum(lo - C[:, :2], C[:, :2] - hi), 0.0).T) \
            - np.hypot(S[:, 0], S[:, 1]) / 2
        cand = np.flatnonzero(gap < r + 1e-6)
        # (n, K) their distances to every route point, as the loop computes them
        dx = xy[None, :, 0] - C[cand, :1]
        dy = xy[None, :, 1] - C[cand, 1:2]
        c, sn = cos[cand], sin[cand]
        qx = np.maximum(np.abs(c * dx + sn * dy) - S[cand, :1] / 2, 0.0)
        qy = np.maximum(np.abs(-sn * dx + c * dy) - S[cand, 1:2] / 2, 0.0)
        d = np.hypot(qx, qy)
        near = d.min(1, initial=np.inf) < r
        if near.any():
            i = int(np.argmax(near))
            j, k = int(cand[i]), int(np.argmin(d[i]))
            raise ScenarioError(f"{name}: route: point ({xy[k, 0]:.2f}, {xy[k, 1]:.2f}) m is "
                                f"{d[i, k]:.2f} m from '{sol[j].name}'; clearance must be ≥ "
                                f"the robot radius {r} m")
    if not sc.duration_s > 0:
        raise ScenarioError(f"{name}: duration_s = {sc.duration_s}: must be > 0")
