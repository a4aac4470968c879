"""Replica scenarios of a real robot measurement, built from the measurement's own geometry.

`replica_runs(tracks, truth, name)` turns what a real dataset records — every antenna's
positions over time and the tags' true positions — into the scenarios that replay it in the
simulated lab (`scenarios/rooms/lab.toml`, the paper's Section IV room): the same banner
plane and tag positions, each recorded pass driven as a route at its own speed, the real
robot's ("Frida") four antennas and reader. Nothing in it is specific to one dataset, so a
new recording of the same robot gets its replica with no edits (`testbed fidelity` builds
them on the fly; `scenarios/builtin/real_*.toml` are this function's output, kept for the
policies and the env).

Rules, all from the data or the robot:
- Passes: an antenna's reads share one pose track (one SLAM output per antenna file). Two
  antennas whose tracks keep a fixed offset in the robot frame (std < `SAME_PASS_STD_M`
  over their common time) were recorded in the same drive and get one run; otherwise each
  antenna's own track is driven (the real files of one dataset need not share a drive).
- Frame: the tag plane (a vertical plane through the tags' horizontal positions) becomes
  y = `BANNER_Y_M`, facing −y, its middle at x = `BANNER_X_M`; the route runs below it.
- Route: the pass's antenna track, median-filtered over `SMOOTH_S` (SLAM jitter, pose
  jumps), moved to the base by the mast offset along the boresight, one waypoint every
  `WAYPOINT_S`; points that would put the robot's footprint into the banner are pushed
  out to clear it. Speed = the track's length / its duration.
- Banner: the real roll-up banners are 2 m × 0.5 m with 50 tags; vertical when the tags
  span more height than width. The dataset's tags keep their true positions (and the EPCs
  as ids); the rest of the 50 fill a 10 × 5 grid on the sheet (the MAC's population and the
  neighbours' multipath, as in the real banner); dipoles at random angles in the sheet.
- Robot: antennas at the recorded heights (Frida's for the others), untilted, on the side
  the boresights point to; the reader cycles the pair of ports (1, 2) or (3, 4) that holds
  the pass's antenna (the robot carries two readers), switching port at the end of each
  inventory round as the real logs' port timing shows (`reader.port_switch` "round_end",
  `benchmarks/real_port_timing.py`; the per-tag read rates and gaps, `testbed fidelity`).
"""

from __future__ import annotations

import math
import tomllib
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scenarios.loader import ScenarioError
from scenarios.schema import (
    AntennaMount,
    Banner,
    ExplicitTag,
    ExplicitTags,
    Route,
    Scenario,
    Space,
)

ROOMS_DIR = Path(__file__).parent / "rooms"
#: The real robot's four left-side antenna heights [m] (the paper's Tables I–IV).
FRIDA_ANTENNA_HEIGHTS_M: dict[str, float] = {"1": 0.633, "2": 1.073, "3": 1.528, "4": 1.928}
#: Ports of one reader: the robot's two readers serve antennas (1, 2) and (3, 4).
READER_PORTS: tuple[tuple[str, ...], ...] = (("1", "2"), ("3", "4"))
#: Phase centre to mast axis [m] (the robot asset's mast offset, `sim.robot.MAST_OFFSET_M`).
MAST_OFFSET_M = 0.06
#: Two antennas' tracks are one drive when their robot-frame offset varies less than this [m].
SAME_PASS_STD_M = 0.03
SMOOTH_S = 5.0
WAYPOINT_S = 10.0
BANNER_X_M, BANNER_Y_M = 4.6, 3.5
BANNER_LONG_M, BANNER_SHORT_M = 2.0, 0.5
BANNER_TAGS = 50
BANNER_GRID = (10, 5)  # tags along the long side × the short side
BANNER_MARGIN_M = 0.04
#: Route points keep at least the robot radius + this from the banner sheet [m].
CLEARANCE_MARGIN_M = 0.02


@dataclass(frozen=True)
class AntennaTrack:
    """One antenna's recorded poses: times (N,) [s], horizontal positions (N, 2) [m],
    height [m] and horizontal boresights (N, 2) (unit)."""

    antenna: str
    t_s: np.ndarray
    xy_m: np.ndarray
    z_m: float
    boresight_xy: np.ndarray


@dataclass(frozen=True)
class ReplicaRun:
    """One simulated drive of a replica: the scenario, the antennas whose reads stand for
    the dataset's (`antennas`), the reader port groups to run over the same drive, and the
    recorded time [s] at which the drive starts (its route's first point); `frame`: the
    dataset-to-room map, room xy = R @ data xy + t, as ((R00, R01), (R10, R11), (t0, t1))."""

    scenario: Scenario
    antennas: tuple[str, ...]
    port_groups: tuple[tuple[str, ...], ...]
    t0_s: float = 0.0
    frame: tuple[tuple[float, float], ...] = ((1.0, 0.0), (0.0, 1.0), (0.0, 0.0))

    def to_room(self, xy: np.ndarray) -> np.ndarray:
        """Dataset-frame horizontal positions (N, 2) [m] in the replica's room frame."""
        R = np.array(self.frame[:2], float)
        return np.asarray(xy, float) @ R.T + np.array(self.frame[2], float)


def tracks_from_reads(antenna: np.ndarray, t_s: np.ndarray, pos_m: np.ndarray,
                      boresight: np.ndarray) -> dict[str, AntennaTrack]:
    """Per-antenna pose tracks from the columns of a read table (one row per read)."""
    ant = np.asarray(antenna).astype(str)
    out: dict[str, AntennaTrack] = {}
    for a in sorted(set(ant.tolist()), key=lambda s: (len(s), s)):
        m = ant == a
        t = np.asarray(t_s, float)[m]
        t_u, first = np.unique(t, return_index=True)
        p = np.asarray(pos_m, float)[m][first]
        b = np.asarray(boresight, float)[m][first, :2]
        n = np.linalg.norm(b, axis=1, keepdims=True)
        b = np.where(n > 1e-9, b / np.maximum(n, 1e-12), 0.0)
        out[a] = AntennaTrack(a, t_u, p[:, :2], float(np.median(p[:, 2])), b)
    return out


# ---------------------------------------------------------------- geometry


def _smooth(t: np.ndarray, v: np.ndarray, step_s: float, half_s: float) -> tuple[np.ndarray,
                                                                                   np.ndarray]:
    """Running median of v (N, k) over ±half_s, sampled every step_s: (times, values)."""
    grid = np.arange(t[0], t[-1] + 1e-9, step_s)
    if grid[-1] < t[-1] - 1e-9:
        grid = np.r_[grid, t[-1]]
    lo = np.searchsorted(t, grid - half_s)
    hi = np.searchsorted(t, grid + half_s, side="right")
    vals = np.array([np.median(v[a:max(b, a + 1)], axis=0) for a, b in zip(lo, hi)])
    return grid, vals


def same_pass(a: AntennaTrack, b: AntennaTrack) -> bool:
    """Were two antennas' tracks recorded in one drive (a fixed offset in the robot frame)?"""
    lo, hi = max(a.t_s[0], b.t_s[0]), min(a.t_s[-1], b.t_s[-1])
    shorter = min(a.t_s[-1] - a.t_s[0], b.t_s[-1] - b.t_s[0])
    if hi - lo < 0.5 * shorter or hi - lo < 10.0:
        return False
    tg = np.arange(lo, hi, 1.0)
    d = np.stack([np.interp(tg, b.t_s, b.xy_m[:, k]) - np.interp(tg, a.t_s, a.xy_m[:, k])
                  for k in range(2)], axis=1)
    bx, by = np.interp(tg, a.t_s, a.boresight_xy[:, 0]), np.interp(tg, a.t_s, a.boresight_xy[:, 1])
    left = d[:, 0] * bx + d[:, 1] * by
    fwd = d[:, 0] * by - d[:, 1] * bx
    return bool(np.std(left) < SAME_PASS_STD_M and np.std(fwd) < SAME_PASS_STD_M)


def _passes(tracks: Mapping[str, AntennaTrack]) -> list[tuple[str, ...]]:
    """Antennas grouped by drive, the first of each group the one its route comes from."""
    groups: list[list[str]] = []
    for a in tracks:
        for g in groups:
            if same_pass(tracks[g[0]], tracks[a]):
                g.append(a)
                break
        else:
            groups.append([a])
    return [tuple(g) for g in groups]


def _frame(truth_xy: np.ndarray, tracks: Mapping[str, AntennaTrack]
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(R (2, 2), t (2,), u (2,)): room = R @ data + t puts the tag line at y = BANNER_Y_M
    facing −y (towards the antennas), its middle at x = BANNER_X_M; u: the line's direction
    in the data frame."""
    c = truth_xy.mean(axis=0)
    ant_xy = np.concatenate([tr.xy_m for tr in tracks.values()])
    if len(truth_xy) >= 2 and np.ptp(truth_xy, axis=0).max() > 0.05:
        _, _, vt = np.linalg.svd(truth_xy - c)
        u = vt[0]
    else:  # one column of tags: the line runs across the mean boresight
        b = np.concatenate([tr.boresight_xy for tr in tracks.values()]).mean(axis=0)
        u = np.array([-b[1], b[0]])
    u = u / np.linalg.norm(u)
    n = np.array([-u[1], u[0]])
    if np.mean((ant_xy - c) @ n) > 0:  # n: from the antennas towards the tags
        n = -n
    # room axes: +y = n (antennas below the line, tags above), +x = u (sign: right-handed)
    ex = np.array([n[1], -n[0]])
    R = np.stack([ex, n])  # rows: room x, room y in data coordinates
    s = (truth_xy - c) @ ex
    mid = c + ex * 0.5 * (s.min() + s.max())
    t = np.array([BANNER_X_M, BANNER_Y_M]) - R @ mid
    return R, t, ex


def _banner(truth_room: np.ndarray) -> Banner:
    """The sheet the tags (room frame, (T, 3)) sit on: 2 m × 0.5 m, vertical when the tags
    span more height than width, grown to hold them all."""
    s, z = truth_room[:, 0], truth_room[:, 2]
    vertical = np.ptp(z) > np.ptp(s)
    w, h = (BANNER_SHORT_M, BANNER_LONG_M) if vertical else (BANNER_LONG_M, BANNER_SHORT_M)
    w = max(w, float(np.ptp(s)) + 2 * BANNER_MARGIN_M)
    h = max(h, float(np.ptp(z)) + 2 * BANNER_MARGIN_M)
    bottom = max(0.0, 0.5 * (z.min() + z.max()) - h / 2)
    return Banner(name="banner", center_m=(BANNER_X_M, BANNER_Y_M), yaw_deg=-90.0, width_m=w,
                  height_m=h, bottom_m=round(bottom, 4), material="plastic", stand=bool(vertical))


def _tags(ids: Sequence[str], truth_room: np.ndarray, banner: Banner,
          rng: np.random.Generator) -> ExplicitTags:
    """The dataset's tags at their true places plus grid fillers up to BANNER_TAGS, every
    dipole at a random angle in the banner plane (x along the sheet, z up)."""
    long_, short = BANNER_GRID
    nx, nz = (short, long_) if banner.height_m > banner.width_m else (long_, short)
    gx = np.linspace(-banner.width_m / 2 + BANNER_MARGIN_M, banner.width_m / 2 - BANNER_MARGIN_M,
                     nx)
    gz = np.linspace(banner.bottom_m + BANNER_MARGIN_M,
                     banner.bottom_m + banner.height_m - BANNER_MARGIN_M, nz)
    X, Z = np.meshgrid(BANNER_X_M + gx, gz, indexing="ij")
    grid = np.stack([X.ravel(), np.full(X.size, BANNER_Y_M), Z.ravel()], axis=1)
    far = np.min(np.linalg.norm(grid[:, None, :] - truth_room[None, :, :], axis=2), axis=1) \
        > 0.03 if len(truth_room) else np.ones(len(grid), bool)
    fill = grid[far][rng.permutation(int(far.sum()))[:max(0, BANNER_TAGS - len(ids))]]
    pos = np.concatenate([truth_room, fill]) if len(fill) else truth_room
    names = [*ids, *(f"fill{k:02d}" for k in range(len(fill)))]
    ang = rng.uniform(0.0, math.pi, len(pos))
    tags = tuple(ExplicitTag(id=str(i), pos_m=(round(float(p[0]), 4), round(float(p[1]), 4),
                                                 round(float(p[2]), 4)),
                             dipole=(round(math.cos(a), 6), 0.0, round(math.sin(a), 6)))
                 for i, p, a in zip(names, pos, ang))
    return ExplicitTags(tags=tags)


def _route(track: AntennaTrack, R: np.ndarray, t: np.ndarray, banner: Banner,
           clearance_m: float) -> tuple[list[tuple[float, float]], float, str]:
    """(waypoints in the room [m], speed [m/s], mount side) of one antenna's track."""
    base = track.xy_m - MAST_OFFSET_M * track.boresight_xy
    tg, sm = _smooth(track.t_s, base, WAYPOINT_S, SMOOTH_S / 2)
    room = sm @ R.T + t
    # push points out of the banner's clearance (the sheet lies on y = BANNER_Y_M)
    half = banner.width_m / 2 + clearance_m
    y_max = BANNER_Y_M - clearance_m - (0.1 if banner.stand else banner.thickness_m / 2)
    near = np.abs(room[:, 0] - BANNER_X_M) < half
    room[near, 1] = np.minimum(room[near, 1], y_max)
    keep = [0]
    for k in range(1, len(room)):
        if np.linalg.norm(room[k] - room[keep[-1]]) >= 0.02:
            keep.append(k)
    room = room[keep]
    if len(room) < 2:
        raise ScenarioError(f"replica: antenna {track.antenna}'s track does not move (< 2 cm)")
    length = float(np.sum(np.linalg.norm(np.diff(room, axis=0), axis=1)))
    speed = length / max(float(tg[keep[-1]] - tg[0]), 1e-6)
    travel = np.diff(room, axis=0).mean(axis=0)
    bore = (R @ track.boresight_xy.mean(axis=0))
    side = "left" if travel[0] * bore[1] - travel[1] * bore[0] > 0 else "right"
    return [(round(float(x), 4), round(float(y), 4)) for x, y in room], speed, side


def load_room(name: str = "lab") -> Space:
    """A room template of `scenarios/rooms/` (a `space` section without banners)."""
    path = ROOMS_DIR / f"{name}.toml"
    if not path.is_file():
        allowed = ", ".join(sorted(p.stem for p in ROOMS_DIR.glob("*.toml")))
        raise ScenarioError(f"unknown room '{name}' (rooms: {allowed})")
    with open(path, "rb") as f:
        return Space.model_validate(tomllib.load(f))


def replica_runs(tracks: Mapping[str, AntennaTrack], truth: Mapping[str, np.ndarray],
                 name: str, *, room: str = "lab", seed: int | None = None,
                 base: Scenario | None = None) -> list[ReplicaRun]:
    """The simulated drives that replay a real dataset (see the module docstring).

    tracks: per-antenna pose tracks (`tracks_from_reads`); truth: {tag: (x, y, z) [m]} in the
    same frame. seed: the scenarios' base seed (default: from `name`). base: a scenario whose
    robot sensors, reader and faults the replicas keep (default: the schema's defaults).
    """
    if not tracks:
        raise ScenarioError(f"replica {name}: no antenna tracks")
    if not truth:
        raise ScenarioError(f"replica {name}: no tag positions")
    ids = sorted(truth)
    P = np.array([np.asarray(truth[k], float) for k in ids])
    R, t, _ = _frame(P[:, :2], tracks)
    truth_room = np.concatenate([P[:, :2] @ R.T + t, P[:, 2:3]], axis=1)
    banner = _banner(truth_room)
    base_sc = base or Scenario()
    seed0 = zlib.crc32(name.encode()) if seed is None else int(seed)
    space = load_room(room)
    space = space.model_copy(update={"banners": (*space.banners, banner)})
    clearance = base_sc.robot.footprint_radius_m + CLEARANCE_MARGIN_M
    runs: list[ReplicaRun] = []
    for k, group in enumerate(_passes(tracks)):
        lead = tracks[group[0]]
        rng = np.random.default_rng([seed0, k])
        tags = _tags(ids, truth_room, banner, rng)
        waypoints, speed, side = _route(lead, R, t, banner, clearance)
        heights = dict(FRIDA_ANTENNA_HEIGHTS_M)
        heights.update({a: round(tr.z_m, 4) for a, tr in tracks.items()})
        mounts = tuple(AntennaMount(id=a, height_m=h, side=side) for a, h in heights.items())
        ports = tuple(p for p in READER_PORTS if set(p) & set(group))
        ports += tuple((a,) for a in group if not any(a in p for p in READER_PORTS))
        reader = base_sc.reader.model_copy(update={
            "antenna_sequence": ports[0], "port_switch": "round_end",
            "gen2": base_sc.reader.gen2.model_copy(update={"blf_hz": 256e3, "miller_m": 2})})
        robot = base_sc.robot.model_copy(update={"speed_mps": round(speed, 5),
                                                 "antennas": mounts})
        label = "+".join(group)
        data = dict(
            name=f"real_{name.lower()}" + (f"_{label}" if len(tracks) > 1 else ""),
            description=f"Replica of the real {name} run, antenna(s) {label}'s drive",
            seed=seed0 + k, space=space, tags=(tags,), robot=robot,
            route=Route(kind="waypoints", waypoints_m=tuple(waypoints), corner_radius_m=0.05),
            reader=reader, faults=base_sc.faults)
        sc = Scenario.model_validate({f: v for f, v in data.items()})
        frame = (tuple(R[0].tolist()), tuple(R[1].tolist()), tuple(t.tolist()))
        runs.append(ReplicaRun(sc, group, ports, float(lead.t_s[0]), frame))
    return runs


def builtin_scenario(runs: Sequence[ReplicaRun], name: str) -> Scenario:
    """One scenario standing for a replica (`scenarios/builtin/real_*.toml`, for the env and
    the policies): its first drive, named `name`, its reader cycling every port the
    replica's readers use over all its drives (in antenna order)."""
    first = runs[0]
    used = {p for r in runs for group in r.port_groups for p in group}
    ports = tuple(a.id for a in first.scenario.robot.antennas if a.id in used)
    sc = first.scenario
    reader = sc.reader.model_copy(update={"antenna_sequence": ports})
    return sc.model_copy(update={"name": name, "reader": reader})


def builtin_toml(sc: Scenario, dataset: str) -> str:
    """`sc` as a built-in file: a header naming its source, then only what differs from the
    schema's defaults (the duration is derived again on load)."""
    from scenarios.loader import to_toml

    data = sc.model_dump(mode="json", exclude_defaults=True)
    for key in ("name", "duration_s"):
        data.pop(key, None)
    for pop, model in zip(data.get("tags", []), sc.tags):
        pop["kind"] = model.kind  # the discriminator, even where it is the default
    head = (f"# Replica of the real measurements in $RELOCK_REAL_DATA/{dataset}/ "
            "(robot \"Frida\",\n"
            "# see that folder's README),"
            " written by `testbed fidelity --write-builtins scenarios/builtin`\n"
            "# from the dataset's own geometry "
            "(scenarios/replica.py: banner plane, tag\n# positions, the first drive's route "
            "and speed).\n"
            "# Do not edit by hand; `testbed fidelity` builds the replica from the data.\n")
    return head + to_toml(data)
