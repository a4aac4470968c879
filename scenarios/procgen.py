"""Procedural warehouses: `layout(seed, params) -> Scenario`, a pure function of its arguments.

A layout is drawn in a local frame, u along the aisles and v across them (to the robot's
left), then turned as a whole to one of `ProcgenParams.headings_deg` in the room:

- rows of racks run along u, with aisles between them (`aisles`, `aisle_width_m`); the rows
  at the two walls are single racks (each present with `outer_row_prob`, the robot's own
  left row always), an inner row is two racks back to back with `double_row_prob`;
- each row holds `racks_per_row` racks of one length, height and shelf count, staggered
  (`row_offset_m`), with an occasional cross-aisle gap between two of them;
- each rack carries cartons of one size and material (`box_*`) on every board but the top
  one, or none (`empty_rack_prob`); tags sit on the cartons (one `shelves` population per
  tagged rack, its own `tag_fill` and dipole orientation), about `max_tags` at most;
- clutter (pallets, pillars, cabinets, bins) stands in the cross aisles and along the walls,
  never in the corridor around the robot's route;
- the robot starts in one aisle, `standoff_m` from the face of the row on its left (the side
  its antennas face), a little before that row's first rack (`start_before_m`), heading
  along the aisle within ±`start_yaw_jitter_deg`; the route is a straight line of `reach_m`
  (the env's 0.03 m/s over its 180 s budget), clear of every solid, so the racks beside it
  are within the reader's reach for the whole episode;
- from generator v2 (`PRESETS[2]`): the standoff is drawn across the whole aisle (0.55 m up to
  its width − 0.5 m, `standoff_across_aisle`), so the start is often far from the lane that
  pays; with `start_flip_prob` (0 in v1 and v2) the robot starts at the same place facing out
  of the aisle (the tagged row on its right, behind it; the room extended so that the
  straight line of `reach_m` stays clear): a route must turn round to drive along the
  tagged face.

Versions: `PRESETS[v]` are the parameters of generator version v, `layout(seed, version=v)`
its layouts, named "procgen:N" (v1) and "procgen:vV:N" (v2 on). `ProcgenParams()` is v1's
preset, and a new field's default keeps v1's draws (it makes no draw in v1), so every v1
layout stays what it was.

`layout` checks its result with `scenarios.check_scenario` (geometry and the resource budget)
and raises `ScenarioError` if that ever fails. The same (seed, params) give the same
scenario on every machine (numpy's seeded generator; no floating-point reductions decide a
branch but comparisons of drawn values). `GENERATOR_VERSION` is the newest version; a new
one is added whenever a seed's layout would change. `scenarios.load("procgen:N")` is
`layout(N)` (v1), `scenarios.load("procgen:v2:N")` is `layout(N, version=2)`; `toml_text`
writes one as a scenario file that loads back equal.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, TypeVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from scenarios.check import check_scenario
from scenarios.loader import (
    PROCGEN_PREFIX,
    ScenarioError,
    dump_toml,
    format_validation_error,
    from_dict,
)
from scenarios.schema import Material, Scenario

#: The newest generator version (`PRESETS`); a new version is added whenever the layout of
#: some seed would change, the old ones kept (the env ids `relock/Procgen-v1..v3`: v1,
#: `relock/Procgen-v4`: v2).
GENERATOR_VERSION = 2
#: `scenarios.load(PREFIX + "N")` is `layout(N)` (v1), `PREFIX + "vV:N"` `layout(N, version=V)`.
PREFIX = PROCGEN_PREFIX
#: First line of every file `toml_text` writes (how a procgen file is recognised).
HEADER = "# relock-testbed procedural warehouse layout"
#: Largest seed (a TOML 64-bit integer, as `Scenario.seed`).
SEED_MAX = 2**63 - 1
#: Entropy word that keeps the generator's stream apart from the scenario's own seed streams.
_STREAM = 0x70726F63  # "proc"

Pos = Annotated[float, Field(gt=0)]
NonNeg = Annotated[float, Field(ge=0)]
Prob = Annotated[float, Field(ge=0, le=1)]


class _Model(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


def _ordered(name: str, lo: float, hi: float) -> None:
    if lo > hi:
        raise ValueError(f"{name} = [{lo}, {hi}]: the low end must not exceed the high end")


class ProcgenParams(_Model):
    """The ranges a layout is drawn from ([lo, hi], uniform; integers inclusive) [m, deg].

    The defaults make one or two aisles that the env's robot (0.03 m/s, 180 s) can drive:
    its route is `reach_m` long and tags stand beside it from the start.
    """

    aisles: tuple[Annotated[int, Field(ge=1, le=4)], Annotated[int, Field(ge=1, le=4)]] = (1, 2)
    aisle_width_m: tuple[Annotated[float, Field(ge=1.3, le=6)], Pos] = (1.7, 2.8)
    outer_row_prob: Prob = 0.9
    double_row_prob: Prob = 0.5
    flue_m: tuple[NonNeg, NonNeg] = (0.1, 0.3)  # gap between back-to-back racks
    wall_gap_m: tuple[Annotated[float, Field(ge=0.01)], Pos] = (0.1, 0.5)  # behind a wall row
    racks_per_row: tuple[Annotated[int, Field(ge=1, le=12)],
                         Annotated[int, Field(ge=1, le=12)]] = (2, 5)
    rack_length_m: tuple[Annotated[float, Field(ge=0.8)], Annotated[float, Field(le=6)]] = \
        (1.8, 3.0)
    rack_depth_m: tuple[Annotated[float, Field(ge=0.4)], Annotated[float, Field(le=2)]] = \
        (0.6, 1.1)
    rack_height_m: tuple[Annotated[float, Field(ge=1.0)], Annotated[float, Field(le=8)]] = \
        (2.0, 3.2)
    levels: tuple[Annotated[int, Field(ge=2, le=12)], Annotated[int, Field(ge=2, le=12)]] = \
        (4, 6)
    first_level_m: tuple[NonNeg, Annotated[float, Field(le=1)]] = (0.08, 0.3)
    rack_gap_prob: Prob = 0.25  # a cross-aisle gap after a rack
    rack_gap_m: tuple[NonNeg, NonNeg] = (0.4, 1.2)
    row_offset_m: tuple[NonNeg, NonNeg] = (0.0, 0.6)  # stagger of a row's first rack
    rack_materials: dict[Material, NonNeg] = {"metal": 0.85, "wood": 0.15}
    empty_rack_prob: Prob = 0.1
    boxes_per_level: tuple[Annotated[int, Field(ge=1, le=50)],
                           Annotated[int, Field(ge=1, le=50)]] = (4, 10)
    box_width_m: tuple[Annotated[float, Field(ge=0.05)], Pos] = (0.25, 0.6)  # along the rack
    box_depth_m: tuple[Annotated[float, Field(ge=0.05)], Pos] = (0.3, 0.8)
    box_height_m: tuple[Annotated[float, Field(ge=0.05)], Pos] = (0.15, 0.5)
    box_materials: dict[Material, NonNeg] = {"cardboard": 0.7, "plastic": 0.2, "wood": 0.1}
    tagged_rack_prob: Prob = 0.85
    tag_fill: tuple[Annotated[float, Field(gt=0, le=1)], Annotated[float, Field(gt=0, le=1)]] = \
        (0.5, 1.0)
    tag_orientations: dict[str, NonNeg] = {"random": 0.6, "horizontal": 0.2, "vertical": 0.2}
    #: the tag fills are scaled down so that about this many tags are expected at most
    max_tags: Annotated[int, Field(ge=1, le=20_000)] = 400
    clutter: tuple[Annotated[int, Field(ge=0, le=40)], Annotated[int, Field(ge=0, le=40)]] = \
        (0, 4)
    cross_aisle_m: tuple[Annotated[float, Field(ge=0.8)], Pos] = (1.2, 3.0)  # at the row ends
    #: the route's start lies this far before the first rack of the row on its left
    start_before_m: tuple[float, float] = (-0.5, 0.6)
    #: the route's distance to the face of the row on its left (the antennas' side)
    standoff_m: tuple[Annotated[float, Field(ge=0.45)], Pos] = (0.55, 1.4)
    #: False (v1): the standoff drawn from `standoff_m`, then clipped to the aisle width −
    #: 0.5 m; True: drawn from `standoff_m` cut to that width (across the aisle, no pile-up)
    standoff_across_aisle: bool = False
    #: the chance that the robot starts facing out of the aisle, the tagged row on its right
    #: (0: no draw, v1's stream); the room grows so that the straight route stays clear
    start_flip_prob: Prob = 0.0
    start_yaw_jitter_deg: Annotated[float, Field(ge=0, le=20)] = 4.0
    headings_deg: tuple[Annotated[int, Field(ge=0, lt=360, multiple_of=90)], ...] = \
        (0, 90, 180, 270)
    #: the straight route's length: the env's 0.03 m/s over its 180 s budget
    reach_m: Annotated[float, Field(gt=0, le=50)] = 5.4
    speed_mps: Annotated[float, Field(gt=0, le=2)] = 0.03
    room_height_m: tuple[Annotated[float, Field(ge=2)], Annotated[float, Field(le=30)]] = \
        (4.0, 8.0)
    ceiling_prob: Prob = 0.3
    wall_materials: dict[Material, NonNeg] = {"concrete": 0.7, "metal": 0.3}

    @model_validator(mode="after")
    def _ranges(self) -> ProcgenParams:
        for name, value in self:
            if isinstance(value, tuple) and len(value) == 2 and name != "headings_deg":
                _ordered(name, *value)
            if isinstance(value, dict):
                if not value or sum(value.values()) <= 0:
                    raise ValueError(f"{name} = {value}: needs a positive total weight")
        bad = sorted(set(self.tag_orientations) - {"random", "horizontal", "vertical"})
        if bad:
            raise ValueError(f"tag_orientations: unknown {bad}; allowed random, horizontal, "
                             "vertical")
        if not self.headings_deg:
            raise ValueError("headings_deg = []: needs at least one heading")
        return self


#: The parameters of each generator version. v1: `ProcgenParams()` (the field defaults are
#: v1's and stay so); v2: the start lane drawn across the aisle, 0.55 m from the tagged face
#: up to the aisle width − 0.5 m (docs/policies.md, "Procgen-v4").
PRESETS: dict[int, ProcgenParams] = {
    1: ProcgenParams(),
    2: ProcgenParams(standoff_m=(0.55, 6.0), standoff_across_aisle=True),
}
VERSIONS = tuple(sorted(PRESETS))


def check_version(version: Any) -> int:
    """`version` as a generator version of `PRESETS`, or a one-line `ScenarioError`."""
    if isinstance(version, bool) or not isinstance(version, int | np.integer) \
            or int(version) not in PRESETS:
        raise ScenarioError(f"procgen generator version {version!r}: allowed "
                            f"{', '.join(map(str, VERSIONS))}")
    return int(version)


def layout_name(seed: int, version: int = 1) -> str:
    """The scenario name of layout `seed` of generator `version`: "procgen:N" (v1),
    "procgen:vV:N" (later versions)."""
    return f"{PREFIX}{seed}" if version == 1 else f"{PREFIX}v{version}:{seed}"


def parse_name(name: str) -> tuple[int, int]:
    """(version, seed) of a name "procgen:N" or "procgen:vV:N"; a one-line `ScenarioError`
    otherwise."""
    text = name[len(PREFIX):] if name.startswith(PREFIX) else ""
    version_text, sep, seed_text = text.rpartition(":")
    ok = name.startswith(PREFIX) and seed_text.isascii() and seed_text.isdigit() \
        and int(seed_text) <= SEED_MAX and (not sep or (
            version_text[:1] == "v" and version_text[1:].isascii()
            and version_text[1:].isdigit() and int(version_text[1:]) in PRESETS
            and int(version_text[1:]) != 1))
    if not ok:
        later = ", ".join(f"v{v}" for v in VERSIONS if v != 1)
        raise ScenarioError(f"scenario '{name}': expected {PREFIX}N (generator v1) or "
                            f"{PREFIX}vV:N (V one of {later}), N an integer in [0, 2^63)")
    return (int(version_text[1:]) if sep else 1), int(seed_text)


def params_from_dict(data: dict[str, Any], source: str = "<params>") -> ProcgenParams:
    """Validate a dict into `ProcgenParams`; errors become one-line `ScenarioError`s."""
    try:
        return ProcgenParams.model_validate(data)
    except ValidationError as err:
        raise ScenarioError(format_validation_error(source, err, ProcgenParams)) from None


# --------------------------------------------------------------------------- local frame
@dataclass(frozen=True)
class _Rect:
    """An axis-aligned footprint in the local frame [m]: u0 ≤ u ≤ u1, v0 ≤ v ≤ v1."""

    u0: float
    u1: float
    v0: float
    v1: float

    def grown(self, m: float) -> _Rect:
        return _Rect(self.u0 - m, self.u1 + m, self.v0 - m, self.v1 + m)

    def overlaps(self, o: _Rect) -> bool:
        return self.u0 < o.u1 and o.u0 < self.u1 and self.v0 < o.v1 and o.v0 < self.v1


def _dist_to_rect(uv: np.ndarray, r: _Rect) -> np.ndarray:
    """Distance (N,) [m] from local points (N, 2) to a footprint (0 inside)."""
    du = np.maximum(np.maximum(r.u0 - uv[:, 0], uv[:, 0] - r.u1), 0.0)
    dv = np.maximum(np.maximum(r.v0 - uv[:, 1], uv[:, 1] - r.v1), 0.0)
    return np.hypot(du, dv)


_K = TypeVar("_K", bound=str)


class _Draw:
    """The generator's draws, each named by what it is for (one seeded stream)."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def uniform(self, lo_hi: tuple[float, float]) -> float:
        lo, hi = lo_hi
        return float(lo + (hi - lo) * self.rng.random())

    def integer(self, lo_hi: tuple[int, int]) -> int:
        lo, hi = lo_hi
        return int(self.rng.integers(lo, hi + 1))

    def chance(self, p: float) -> bool:
        return bool(self.rng.random() < p)

    def choice(self, weights: Mapping[_K, float]) -> _K:
        keys = list(weights)
        w = np.array([weights[k] for k in keys], float)
        return keys[int(self.rng.choice(len(keys), p=w / w.sum()))]


#: Board thickness of a rack (`scenarios.layout.rack_solids`) and the air above a carton [m].
_BOARD_M = 0.03
_CARTON_HEADROOM_M = 0.05
#: Clearance between clutter and anything else, and the corridor kept free around the route.
_CLUTTER_GAP_M = 0.1
_CORRIDOR_ALONG_M = 0.8
_CORRIDOR_ACROSS_M = 1.3


def _rack(d: _Draw, p: ProcgenParams, name: str, u0: float, length: float, v0: float,
          depth: float, height: float, levels: int, first: float, must_tag: bool,
          ) -> tuple[dict[str, Any], dict[str, Any] | None, float]:
    """(rack dict in the local frame, its tag population or None, expected tags)."""
    dz = (height - _BOARD_M - first) / (levels - 1)
    rack: dict[str, Any] = {"name": name, "center_m": (u0 + length / 2, v0 + depth / 2),
                            "length_m": length, "depth_m": depth, "height_m": height,
                            "levels": levels, "first_level_m": first,
                            "material": d.choice(p.rack_materials)}
    empty = d.chance(p.empty_rack_prob) and not must_tag
    bw = d.uniform(p.box_width_m)
    bd = min(d.uniform(p.box_depth_m), depth - 0.05)
    bh_hi = min(p.box_height_m[1], dz - _BOARD_M - _CARTON_HEADROOM_M)
    bh = d.uniform((min(p.box_height_m[0], bh_hi), bh_hi))
    usable = length - 0.1  # between the uprights
    n_fit = max(int(usable // (bw + 0.02)), 1)
    n = min(d.integer(p.boxes_per_level), n_fit)
    material = d.choice(p.box_materials)
    tagged = d.chance(p.tagged_rack_prob) or must_tag
    fill = d.uniform(p.tag_fill)
    orientation = d.choice(p.tag_orientations)
    if empty or bh_hi < 0.05:  # no cartons (or none fit between the boards)
        return rack, None, 0.0
    rack.update(boxes_per_level=n, box_size_m=(bw, bd, bh), box_material=material)
    if not tagged:
        return rack, None, 0.0
    pop = {"kind": "shelves", "racks": (name,), "fill": fill, "orientation": orientation}
    return rack, pop, fill * n * (levels - 1)


def _clutter_item(d: _Draw, k: int, room_h: float) -> tuple[str, tuple[float, float, float],
                                                            str]:
    """(name, size (u, v, z) [m], material) of the k-th clutter item."""
    kind = d.choice({"pallet": 0.4, "pillar": 0.2, "cabinet": 0.2, "bin": 0.2})
    if kind == "pallet":
        size = (1.2, 1.0, d.uniform((0.15, 1.6)))
        if d.chance(0.5):
            size = (size[1], size[0], size[2])
        return f"pallet_{k}", size, "wood"
    if kind == "pillar":
        s = d.uniform((0.3, 0.5))
        return f"pillar_{k}", (s, s, room_h), "concrete"
    if kind == "cabinet":
        return f"cabinet_{k}", (d.uniform((0.6, 1.2)), d.uniform((0.4, 0.6)),
                                d.uniform((1.8, 2.2))), "metal"
    s = d.uniform((0.4, 0.8))
    return f"bin_{k}", (s, s, d.uniform((0.5, 1.0))), "plastic"


def _local(d: _Draw, p: ProcgenParams) -> dict[str, Any]:
    """One layout in the local frame: racks, tag populations, clutter, room, route."""
    n_aisles = d.integer(p.aisles)
    robot_aisle = int(d.rng.integers(0, n_aisles))
    left_row = robot_aisle + 1
    # rows and aisles across v, from the wall at v = 0
    base_depth = d.uniform(p.rack_depth_m)
    rows: list[dict[str, Any]] = []  # per row: v0, depth, parts [(v0, depth)] or [] if absent
    aisle_v: list[tuple[float, float]] = []
    v = d.uniform(p.wall_gap_m)
    for i in range(n_aisles + 1):
        outer = i in (0, n_aisles)
        present = i == left_row or not outer or d.chance(p.outer_row_prob)
        depth = float(np.clip(base_depth + d.uniform((-0.1, 0.1)), *p.rack_depth_m))
        if not present:
            if i == 0:
                v = 0.0  # the aisle reaches the wall
            rows.append({"v0": v, "depth": 0.0, "parts": []})
        elif not outer and d.chance(p.double_row_prob):
            flue = d.uniform(p.flue_m)
            rows.append({"v0": v, "depth": 2 * depth + flue,
                         "parts": [(v, depth), (v + depth + flue, depth)]})
            v += 2 * depth + flue
        else:
            rows.append({"v0": v, "depth": depth, "parts": [(v, depth)]})
            v += depth
        if i < n_aisles:
            w = d.uniform(p.aisle_width_m)
            aisle_v.append((v, v + w))
            v += w
    last_present = bool(rows[-1]["parts"])
    room_v = v + (d.uniform(p.wall_gap_m) if last_present else 0.0)
    # racks along u
    c0 = d.uniform(p.cross_aisle_m)
    racks: list[dict[str, Any]] = []
    pops: list[dict[str, Any]] = []
    expected: list[float] = []
    rects: list[_Rect] = []
    row_span: list[tuple[float, float]] = []
    a0, a1 = aisle_v[robot_aisle]
    # the route: lateral position from the left row's face, start before its first rack
    if p.standoff_across_aisle:
        hi = max(min(p.standoff_m[1], (a1 - a0) - 0.5), 0.45)
        standoff = d.uniform((min(max(p.standoff_m[0], 0.45), hi), hi))
    else:
        standoff = float(np.clip(d.uniform(p.standoff_m), 0.45, (a1 - a0) - 0.5))
    v_route = a1 - standoff
    for i, row in enumerate(rows):
        n = d.integer(p.racks_per_row)
        length = d.uniform(p.rack_length_m)
        height = d.uniform(p.rack_height_m)
        first = d.uniform(p.first_level_m)
        levels = d.integer(p.levels)
        # fewer boards when the cartons would not fit between them
        while levels > 2 and (height - _BOARD_M - first) / (levels - 1) \
                < p.box_height_m[0] + _BOARD_M + _CARTON_HEADROOM_M:
            levels -= 1
        u = c0 + d.uniform(p.row_offset_m)
        u_first = u
        for k in range(n):
            for j, (pv0, pdepth) in enumerate(row["parts"]):
                side = "" if len(row["parts"]) == 1 else "ab"[j]
                name = f"r{i}{side}_{k}"
                # the robot's left row beside the route always holds tagged cartons
                must = i == left_row
                rack, pop, n_exp = _rack(d, p, name, u, length, pv0, pdepth, height,
                                         levels, first, must)
                racks.append(rack)
                rects.append(_Rect(u, u + length, pv0, pv0 + pdepth))
                if pop is not None:
                    pops.append(pop)
                    expected.append(n_exp)
            u += length
            if k + 1 < n and d.chance(p.rack_gap_prob):
                u += d.uniform(p.rack_gap_m)
        row_span.append((u_first, u) if row["parts"] else (np.inf, -np.inf))
    # the route
    r_fp = 0.3  # the robot's footprint radius (`scenarios.schema.Robot`)
    left_start = row_span[left_row][0]
    u_start = max(left_start - d.uniform(p.start_before_m), r_fp + 0.3)
    # facing out of the aisle (v2 on): every solid moves along u so that the straight
    # route's reach fits between the start and the wall behind the rows' starts
    flip = p.start_flip_prob > 0 and d.chance(p.start_flip_prob)
    if flip:
        shift = max(p.reach_m + r_fp + 0.6 - u_start, 0.0)
        u_start += shift
        for rack in racks:
            rack["center_m"] = (rack["center_m"][0] + shift, rack["center_m"][1])
        rects = [_Rect(r.u0 + shift, r.u1 + shift, r.v0, r.v1) for r in rects]
        row_span = [(a + shift, b + shift) for a, b in row_span]
    u_end_needed = u_start + (0.0 if flip else p.reach_m) + r_fp + 0.6
    ends = [s[1] for s in row_span if np.isfinite(s[1])]
    room_u = max(max(ends) + d.uniform(p.cross_aisle_m), u_end_needed)
    # the start heading: jitter only while the straight route stays clear of every rack
    base_deg = 180.0 if flip else 0.0
    yaw_deg = base_deg
    for _ in range(20):
        cand = base_deg + d.uniform((-p.start_yaw_jitter_deg, p.start_yaw_jitter_deg))
        s = np.linspace(0.0, p.reach_m, 109)
        uv = np.column_stack([u_start + s * np.cos(np.deg2rad(cand)),
                              v_route + s * np.sin(np.deg2rad(cand))])
        clear = min(float(_dist_to_rect(uv, r).min()) for r in rects)
        inside = bool(np.all((uv[:, 1] > r_fp + 0.1) & (uv[:, 1] < room_v - r_fp - 0.1)))
        if flip:
            inside = inside and bool(np.all(uv[:, 0] > r_fp + 0.1))
        if clear >= r_fp + 0.15 and inside:
            yaw_deg = cand
            break
    # clutter in the cross aisles and along the walls, never in the route's corridor
    room_h = max(d.uniform(p.room_height_m), max(r["height_m"] for r in racks) + 0.5)
    end_u = u_start + p.reach_m * np.cos(np.deg2rad(yaw_deg))
    end_v = v_route + p.reach_m * np.sin(np.deg2rad(yaw_deg))
    corridor = _Rect(min(u_start, end_u) - _CORRIDOR_ALONG_M,
                     max(u_start, end_u) + _CORRIDOR_ALONG_M,
                     min(v_route, end_v) - _CORRIDOR_ACROSS_M,
                     max(v_route, end_v) + _CORRIDOR_ACROSS_M)
    clutter: list[dict[str, Any]] = []
    for k in range(d.integer(p.clutter)):
        name, size, material = _clutter_item(d, k, room_h)
        for _ in range(30):
            cu = d.uniform((size[0] / 2 + 0.05, room_u - size[0] / 2 - 0.05))
            cv = d.uniform((size[1] / 2 + 0.05, room_v - size[1] / 2 - 0.05))
            rect = _Rect(cu - size[0] / 2, cu + size[0] / 2, cv - size[1] / 2, cv + size[1] / 2)
            if rect.overlaps(corridor) or any(rect.overlaps(o.grown(_CLUTTER_GAP_M))
                                              for o in rects):
                continue
            rects.append(rect)
            clutter.append({"name": name, "center_m": (cu, cv, size[2] / 2), "size_m": size,
                            "material": material})
            break
    # about max_tags at most: scale every fill alike
    total = float(sum(expected))
    if total > p.max_tags:
        scale = p.max_tags / total
        pops = [dict(pop, fill=max(pop["fill"] * scale, 1e-3)) for pop in pops]
    return {"racks": racks, "tags": pops, "clutter": clutter, "room": (room_u, room_v, room_h),
            "start": (u_start, v_route), "yaw_deg": yaw_deg, "n_aisles": n_aisles,
            "ceiling": d.chance(p.ceiling_prob), "wall_material": d.choice(p.wall_materials),
            "heading_deg": int(p.headings_deg[int(d.rng.integers(0, len(p.headings_deg)))])}


def _to_world(heading_deg: int, room_uv: tuple[float, float]) -> Any:
    """(uv → xy map, room size (x, y)) of a layout turned to `heading_deg` (0/90/180/270)."""
    U, V = room_uv
    h = heading_deg % 360

    def xy(u: float, v: float) -> tuple[float, float]:
        if h == 0:
            return (u, v)
        if h == 90:
            return (V - v, u)
        if h == 180:
            return (U - u, V - v)
        return (v, U - u)

    return xy, ((U, V) if h in (0, 180) else (V, U))


def _r(x: float) -> float:
    """Positions and sizes rounded to 0.1 mm (short, exact TOML; no solid moves by more)."""
    return round(float(x), 4)


def _heading(deg: float) -> float:
    """A route heading [deg] below 360 (v1's are all in [-4, 274], kept as they are)."""
    return float(deg - 360.0 if deg >= 360.0 else deg)


def _scenario_dict(seed: int, loc: dict[str, Any], version: int) -> dict[str, Any]:
    h = loc["heading_deg"]
    U, V, H = loc["room"]
    xy, (sx, sy) = _to_world(h, (U, V))
    racks = []
    for r in loc["racks"]:
        cx, cy = xy(*r["center_m"])
        racks.append({**r, "center_m": (_r(cx), _r(cy)), "yaw_deg": float(h),
                      **{k: _r(r[k]) for k in ("length_m", "depth_m", "height_m",
                                                 "first_level_m")},
                      **({"box_size_m": tuple(_r(x) for x in r["box_size_m"])}
                         if "box_size_m" in r else {})})
    clutter = []
    for c in loc["clutter"]:
        cx, cy = xy(c["center_m"][0], c["center_m"][1])
        size = tuple(_r(x) for x in c["size_m"])
        # on the floor: the centre from the rounded height, so the bottom stays at z = 0
        clutter.append({**c, "center_m": (_r(cx), _r(cy), size[2] / 2), "size_m": size,
                        "yaw_deg": float(h)})
    start = xy(*loc["start"])
    tags = [{**t, "fill": round(float(t["fill"]), 4)} for t in loc["tags"]]
    return {
        "name": layout_name(seed, version),
        "description": (f"procedural warehouse (scenarios.procgen v{version}, seed "
                        f"{seed}): {loc['n_aisles']} aisle(s), {len(racks)} racks, "
                        f"{len(clutter)} clutter items"),
        "seed": int(seed),
        "space": {"room": {"size_m": (_r(sx), _r(sy), _r(H)), "wall_thickness_m": 0.3,
                           "wall_material": loc["wall_material"], "ceiling": loc["ceiling"],
                           "ceiling_material": "metal"},
                  "racks": racks, "clutter": clutter},
        "tags": tags,
        "robot": {"lidar": {"beams": 720, "channels": 8, "range_noise_m": 0.02,
                            "dropout": 0.01}},
        "route": {"kind": "straight", "start_m": (_r(start[0]), _r(start[1])),
                  "heading_deg": round(_heading(h + loc["yaw_deg"]), 3),
                  "length_m": float(loc["reach_m"])},
    }


def layout(seed: int, params: ProcgenParams | None = None, version: int = 1) -> Scenario:
    """The procedural warehouse of `seed` (an integer in [0, 2^63)) of generator `version`
    (`PRESETS`; its name and description carry it), under `params` (default: that version's
    preset); a valid scenario (`check_scenario`, resources included)."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) \
            or not 0 <= int(seed) <= SEED_MAX:
        raise ScenarioError(f"procgen seed {seed!r}: expected an integer in [0, 2^63)")
    seed = int(seed)
    version = check_version(version)
    p = params if params is not None else PRESETS[version]
    rng = np.random.default_rng(np.random.SeedSequence([seed & 0xFFFFFFFF, seed >> 32,
                                                        _STREAM]))
    loc = _local(_Draw(rng), p)
    loc["reach_m"] = p.reach_m
    data = _scenario_dict(seed, loc, version)
    data["robot"]["speed_mps"] = p.speed_mps
    sc = from_dict(data, layout_name(seed, version))
    try:
        check_scenario(sc)
    except ScenarioError as exc:  # a generator bug: say which seed
        raise ScenarioError(f"procgen seed {seed}: the generated layout fails its check "
                            f"({exc})") from None
    return sc


def load_name(name: str) -> Scenario:
    """`layout(N)` for a name "procgen:N", `layout(N, version=V)` for "procgen:vV:N"
    (`scenarios.load` calls this)."""
    version, seed = parse_name(name)
    return layout(seed, version=version)


def toml_text(sc: Scenario, params: ProcgenParams | None = None) -> str:
    """A scenario file of a generated layout: a header naming the generator version, the
    seed and the parameters (when not the version's preset), then the resolved scenario
    (`dump_toml`)."""
    try:
        version = parse_name(sc.name)[0]
    except ScenarioError:
        version = 1
    own = params is not None and params != PRESETS[version]
    lines = [HEADER, f"# generator v{version}, seed {sc.seed}; "
             f"`scenarios.load('{layout_name(int(sc.seed), version)}')` gives the same "
             "scenario" + (" with the default parameters" if own else "")]
    if params is not None and own:
        lines.append("# params: " + json.dumps(params.model_dump(mode="json"),
                                               separators=(",", ":")))
    return "\n".join(lines) + "\n" + dump_toml(sc)


def is_procgen_file(path: str | Path) -> bool:
    """Whether `path` is a file `toml_text` wrote (its first line is `HEADER`)."""
    try:
        with open(path, "rb") as f:
            head = f.read(len(HEADER) + 1)
    except OSError:
        return False
    return head.decode("utf-8", "replace").rstrip("\r\n") == HEADER
