"""Expand a Scenario's space and tag populations into primitives (numpy only).

`solids(sc)` gives every static box of the world (room walls, interior walls, racks, shelf
boxes, banners, clutter) with its material; `tag_layout(sc, rng)` gives every tag's id,
position and orientation. `sim.world` turns these into MuJoCo geoms and sites; the checker
and the truth files use them too, so there is one source of geometry.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from scenarios.schema import Banner, BannerTags, ExplicitTags, Rack, Scenario, ShelfTags

TAG_STANDOFF_M = 0.002  # a tag's centre sits this far in front of the surface it is stuck on


def reference_build() -> bool:
    """Whether ``RELOCK_SCENE_BUILD=reference`` is set: then the scene builders whose array
    operations replaced per-item Python loops (this module's racks, the check's solids,
    `sim.world`'s and the radio scene's geoms) run those loops instead. The same scenes; the
    reference the tests compare against, and the "before" of benchmarks/reset_cost.py."""
    return os.environ.get("RELOCK_SCENE_BUILD", "") == "reference"


@dataclass(frozen=True)
class Solid:
    """A static box: centre [m] (3,), full size [m] (3,), yaw about z [rad], material."""

    name: str
    center_m: tuple[float, float, float]
    size_m: tuple[float, float, float]
    yaw_rad: float
    material: str
    kind: str  # "wall", "rack", "shelf_box", "banner", "box"
    cluster: str = ""  # spatial group (rack, banner, box name); "" = the room shell

    def corners_xy(self) -> np.ndarray:
        """Footprint corners (4, 2) [m]."""
        c, s = np.cos(self.yaw_rad), np.sin(self.yaw_rad)
        hx, hy = self.size_m[0] / 2, self.size_m[1] / 2
        local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
        R = np.array([[c, -s], [s, c]])
        return local @ R.T + np.asarray(self.center_m[:2])


@dataclass(frozen=True)
class TagLayout:
    """Tags of a scenario: ids (N,), positions (N, 3) [m], R_world_tag (N, 3, 3).

    Column 0 of R_world_tag (site +x) is the dipole axis; column 2 the surface normal.
    """

    ids: list[str]
    pos_m: np.ndarray
    R_world_tag: np.ndarray


def _rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


Box = tuple[np.ndarray, np.ndarray, np.ndarray]


def rack_solids(rack: Rack) -> tuple[list[Solid], list[Box]]:
    """Uprights and boards of a rack, and its shelf boxes.

    Returns (solids, boxes) where each box is (centre (3,), size (3,), R_world_rack (3, 3));
    the arrays are read-only, shared by every call with an equal rack (`_rack_parts`).
    """
    if reference_build():
        return _rack_solids(rack)
    parts = _rack_parts(rack)
    return list(parts.solids), list(parts.boxes)


@dataclass(frozen=True)
class _RackParts:
    """What a rack expands to, built once per distinct rack (`_rack_parts`)."""

    solids: tuple[Solid, ...]  # uprights and boards
    boxes: tuple[Box, ...]  # read-only arrays
    box_solids: tuple[Solid, ...]  # the shelf boxes as `solids` lists them
    proxies: tuple[Solid, ...]  # the shelf boxes as `lidar_proxies` lists them


@lru_cache(maxsize=512)
def _rack_parts(rack: Rack) -> _RackParts:
    """A rack's solids, boxes, box solids and lidar proxies: a function of the rack's fields
    alone (frozen and hashable), so racks equal in every field share one expansion (a
    layout's scenario and the env's copy of it, the check and the world builder). The last
    512 distinct racks are kept (~20 kB each; a default procedural layout has at most 20)."""
    sol, boxes = _rack_solids(rack)
    for box in boxes:
        for a in box:
            a.setflags(write=False)
    return _RackParts(tuple(sol), tuple(boxes), tuple(_box_solids(rack, boxes)),
                      tuple(_level_proxies(rack, boxes)))


def _box_solids(rack: Rack, boxes: list[Box] | tuple[Box, ...]) -> list[Solid]:
    return [Solid(f"{rack.name}_box{j}", tuple(pc), tuple(size),
                  float(np.deg2rad(rack.yaw_deg)), rack.box_material, "shelf_box", rack.name)
            for j, (pc, size, _R) in enumerate(boxes)]


def _level_proxies(rack: Rack, boxes: list[Box] | tuple[Box, ...]) -> list[Solid]:
    out = []
    n = rack.boxes_per_level
    for lvl, i0 in enumerate(range(0, len(boxes), max(n, 1))):
        chunk = boxes[i0:i0 + n]
        if not chunk:
            continue
        R = chunk[0][2]
        first, last = chunk[0], chunk[-1]
        c = 0.5 * (first[0] + last[0])
        span = float(np.linalg.norm(last[0] - first[0])) + float(first[1][0])
        size = (span, float(first[1][1]), float(first[1][2]))
        out.append(Solid(f"{rack.name}_level{lvl}_boxes", tuple(c), size,
                         float(np.arctan2(R[1, 0], R[0, 0])), rack.box_material, "shelf_box",
                         rack.name))
    return out


def _rack_solids(rack: Rack) -> tuple[list[Solid], list[Box]]:
    """`rack_solids`, built (the reference path, and what `_rack_parts` keeps)."""
    yaw = np.deg2rad(rack.yaw_deg)
    R = _rot_z(yaw)
    c0 = np.array([rack.center_m[0], rack.center_m[1], 0.0])
    post = 0.05
    board = 0.03
    out: list[Solid] = []
    for i, (sx, sy) in enumerate([(-1, -1), (1, -1), (1, 1), (-1, 1)]):
        p = c0 + R @ np.array(
            [sx * (rack.length_m - post) / 2, sy * (rack.depth_m - post) / 2, rack.height_m / 2]
        )
        out.append(
            Solid(f"{rack.name}_post{i}", tuple(p), (post, post, rack.height_m), yaw,
                  rack.material, "rack", rack.name)
        )
    if rack.levels > 1:
        dz = (rack.height_m - board - rack.first_level_m) / (rack.levels - 1)
    else:
        dz = 0.0
    boxes: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    bx, by, bz = rack.box_size_m
    for k in range(rack.levels):
        z = rack.first_level_m + k * dz + board / 2
        p = c0 + R @ np.array([0.0, 0.0, z])
        out.append(
            Solid(f"{rack.name}_board{k}", tuple(p), (rack.length_m, rack.depth_m, board), yaw,
                  rack.material, "rack", rack.name)
        )
        n = rack.boxes_per_level
        if n == 0 or (k == rack.levels - 1 and rack.levels > 1):  # top board is the roof
            continue
        usable = rack.length_m - 2 * post
        pitch = usable / n
        for j in range(n):
            u = -usable / 2 + (j + 0.5) * pitch
            pc = c0 + R @ np.array([u, 0.0, z + board / 2 + bz / 2 + 0.001])
            boxes.append((pc, np.array([min(bx, 0.95 * pitch), min(by, rack.depth_m), bz]), R))
    return out, boxes


def _banner_frame(b: Banner) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(centre of the front face (3,), normal n, width axis w, height axis h)."""
    yaw = np.deg2rad(b.yaw_deg)
    n = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    w = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
    h = np.array([0.0, 0.0, 1.0])
    c = np.array([b.center_m[0], b.center_m[1], b.bottom_m + b.height_m / 2])
    c = c + n * b.thickness_m / 2
    return c, n, w, h


def solids(sc: Scenario) -> list[Solid]:
    """Every static box of the world, perimeter walls first."""
    room = sc.space.room
    sx, sy, sz = room.size_m
    t = room.wall_thickness_m
    m = room.wall_material
    out = [
        Solid("wall_south", (sx / 2, -t / 2, sz / 2), (sx + 2 * t, t, sz), 0.0, m, "wall"),
        Solid("wall_north", (sx / 2, sy + t / 2, sz / 2), (sx + 2 * t, t, sz), 0.0, m, "wall"),
        Solid("wall_west", (-t / 2, sy / 2, sz / 2), (t, sy, sz), 0.0, m, "wall"),
        Solid("wall_east", (sx + t / 2, sy / 2, sz / 2), (t, sy, sz), 0.0, m, "wall"),
    ]
    if room.ceiling:
        out.append(
            Solid("ceiling", (sx / 2, sy / 2, sz + t / 2), (sx + 2 * t, sy + 2 * t, t), 0.0,
                  room.ceiling_material, "wall")
        )
    for w in sc.space.walls:
        pa, pb = np.asarray(w.start_m), np.asarray(w.end_m)
        d = pb - pa
        c = (pa + pb) / 2
        out.append(
            Solid(w.name, (c[0], c[1], w.height_m / 2), (float(np.linalg.norm(d)), w.thickness_m,
                  w.height_m), float(np.arctan2(d[1], d[0])), w.material, "wall", w.name)
        )
    for bx in sc.space.clutter:
        out.append(Solid(bx.name, bx.center_m, bx.size_m, float(np.deg2rad(bx.yaw_deg)),
                         bx.material, "box", bx.name))
    ref = reference_build()
    for rack in sc.space.racks:
        if ref:
            rs, boxes = _rack_solids(rack)
            out.extend(rs)
            out.extend(_box_solids(rack, boxes))
        else:
            parts = _rack_parts(rack)
            out.extend(parts.solids)
            out.extend(parts.box_solids)
    for b in sc.space.banners:
        yaw = float(np.deg2rad(b.yaw_deg))
        # sheet: local x along the normal (thickness), local y along the width
        out.append(Solid(b.name, (b.center_m[0], b.center_m[1], b.bottom_m + b.height_m / 2),
                         (b.thickness_m, b.width_m, b.height_m), yaw, b.material, "banner",
                         b.name))
        if b.stand and b.bottom_m > 0.0:
            h = b.bottom_m
            out.append(Solid(f"{b.name}_cassette", (b.center_m[0], b.center_m[1], h / 2),
                             (0.2, b.width_m + 0.06, h), yaw, "metal", "banner", b.name))
    return out


def _in_plane_frames(u: np.ndarray, v: np.ndarray, n: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """R (K, 3, 3) with x = cos α u + sin α v, z = n, y = z × x; u, v, n (K, 3) or (3,)."""
    x = np.cos(alpha)[:, None] * u + np.sin(alpha)[:, None] * v
    z = np.broadcast_to(n, x.shape)
    if reference_build():
        y = np.cross(z, x)
    else:  # np.cross's products and differences, without its axis handling
        y = np.stack([z[:, 1] * x[:, 2] - z[:, 2] * x[:, 1], z[:, 2] * x[:, 0] - z[:, 0] * x[:, 2],
                      z[:, 0] * x[:, 1] - z[:, 1] * x[:, 0]], axis=-1)
    return np.stack([x, y, z], axis=-1)


def _angles(orientation: str, k: int, rng: np.random.Generator) -> np.ndarray:
    if orientation == "random":
        return rng.uniform(0.0, np.pi, size=k)
    if orientation == "horizontal":
        return np.zeros(k)
    return np.full(k, np.pi / 2)


def tag_layout(sc: Scenario, rng: np.random.Generator) -> TagLayout:
    """All tags of the scenario; random orientations (and shelf fill) drawn from `rng`."""
    ids: list[str] = []
    pos: list[np.ndarray] = []
    rot: list[np.ndarray] = []
    banners = {b.name: b for b in sc.space.banners}
    racks = {r.name: r for r in sc.space.racks}
    for pi_, popn in enumerate(sc.tags):
        if isinstance(popn, ExplicitTags):
            for t in popn.tags:
                d = np.asarray(t.dipole, dtype=float)
                d = d / np.linalg.norm(d)
                helper = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0, 0])
                y = np.cross(helper, d)
                y /= np.linalg.norm(y)
                z = np.cross(d, y)
                ids.append(t.id)
                pos.append(np.asarray(t.pos_m, dtype=float)[None])
                rot.append(np.stack([d, y, z], axis=-1)[None])
        elif isinstance(popn, BannerTags):
            b = banners[popn.banner]
            c, n, w, h = _banner_frame(b)
            cu = np.linspace(-1, 1, popn.cols) * max(b.width_m / 2 - popn.margin_m, 0.0)
            cv = np.linspace(-1, 1, popn.rows) * max(b.height_m / 2 - popn.margin_m, 0.0)
            if popn.cols == 1:
                cu = np.zeros(1)
            if popn.rows == 1:
                cv = np.zeros(1)
            V, U = np.meshgrid(cv[::-1], cu, indexing="ij")  # row 0 at the top
            uf, vf = U.ravel(), V.ravel()
            p = c + n * TAG_STANDOFF_M + uf[:, None] * w + vf[:, None] * h
            k = len(uf)
            alpha = _angles(popn.orientation, k, rng)
            prefix = popn.prefix or f"{b.name}_"
            ids.extend(f"{prefix}{i:03d}" for i in range(k))
            pos.append(p)
            rot.append(_in_plane_frames(w, h, n, alpha))
        elif isinstance(popn, ShelfTags):
            names = popn.racks or tuple(racks)
            prefix = popn.prefix or "item_"
            count = 0
            for rn in names:
                rack = racks[rn]
                _, boxes = rack_solids(rack)
                if not boxes:
                    continue
                take = rng.random(len(boxes)) < popn.fill if popn.fill < 1 else np.ones(
                    len(boxes), bool)
                idx = np.flatnonzero(take)
                if len(idx) == 0:
                    continue
                C = np.stack([boxes[i][0] for i in idx])
                S = np.stack([boxes[i][1] for i in idx])
                R = boxes[0][2]
                side = np.where(np.arange(len(idx)) % 2 == 0, 1.0, -1.0)  # alternate faces
                n = (side[:, None] * R[:, 1][None, :])  # ±rack local y
                w = R[:, 0][None, :] * -side[:, None]  # w × h = n
                # grid cell centres on the face, as fractions of its width and height
                fu = (np.arange(popn.cols) + 0.5) / popn.cols - 0.5
                fv = 0.5 - (np.arange(popn.rows) + 0.5) / popn.rows  # row 0 at the top
                FV, FU = np.meshgrid(fv, fu, indexing="ij")
                fu, fv = FU.ravel(), FV.ravel()  # (k,)
                k = fu.size
                face = C + n * (S[:, 1:2] / 2 + TAG_STANDOFF_M)  # (B, 3) face centres
                p = (face[:, None, :] + (fu[None, :, None] * S[:, None, 0:1]) * w[:, None, :]
                     + (fv[None, :, None] * S[:, None, 2:3]) * np.array([0.0, 0.0, 1.0])
                     ).reshape(-1, 3)  # (B * k, 3), box by box
                n = np.repeat(n, k, axis=0)
                w = np.repeat(w, k, axis=0)
                h = np.broadcast_to(np.array([0.0, 0.0, 1.0]), p.shape)
                alpha = _angles(popn.orientation, len(p), rng)
                frames = _in_plane_frames(w, h, n, alpha)
                ids.extend(f"{prefix}{rn}_{count + i:04d}" for i in range(len(p)))
                count += len(p)
                pos.append(p)
                rot.append(frames)
        del pi_
    if not ids:
        return TagLayout([], np.zeros((0, 3)), np.zeros((0, 3, 3)))
    return TagLayout(ids, np.concatenate(pos, axis=0), np.concatenate(rot, axis=0))


def lidar_proxies(sc: Scenario) -> list[Solid]:
    """The solids as the lidar sees them: shelf boxes merged into one box per rack level.

    Ray-cast cost grows with the number of geoms; a level of cartons seen from an aisle is
    nearly a solid block, so each rack level's boxes become their bounding box. Everything
    else is as in `solids(sc)`.
    """
    out = [s for s in solids(sc) if s.kind != "shelf_box"]
    ref = reference_build()
    for rack in sc.space.racks:
        out.extend(_level_proxies(rack, _rack_solids(rack)[1]) if ref
                   else _rack_parts(rack).proxies)
    return out
