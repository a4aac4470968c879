"""What a scenario will cost before anything is built: counts, memory and CPU time.

`estimate(sc)` counts, from the schema alone (no tag layout, no polyline, no world), what a
`testbed run` of the scenario makes: control steps, lidar scans and rays, reads, occupancy-map
cells, MuJoCo geoms and sites, tags; and turns them into a peak-memory and a CPU-time
estimate with the per-item constants below. `check_budget(sc)` refuses (one-line
`ScenarioError` with the numbers) a scenario whose estimate exceeds `MEMORY_LIMIT_BYTES` or
`CPU_LIMIT_S`; `scenarios.check_scenario` calls it before any geometry is expanded.

The constants are upper-end figures measured on the development machine (2 cores, numpy,
MuJoCo 3) with `testbed run` and `testbed simulate` on the built-ins and on banner scenes of
10^4-5·10^4 tags; they are meant to be right within a factor of about 2-3, which is plenty
to tell a warehouse shift from a run that would take the machine's memory or a year.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from scenarios.loader import ScenarioError
from scenarios.routes import route_bounds
from scenarios.schema import BannerTags, ExplicitTags, Rack, Scenario, ShelfTags

# ------------------------------------------------------------------ limits
#: Peak memory a run may be estimated to need [bytes].
MEMORY_LIMIT_BYTES = 16 * 2**30
#: CPU time a run may be estimated to need [s] (two days).
CPU_LIMIT_S = 48 * 3600.0
#: MuJoCo geoms a world may hold: every lidar ray and every radio path is tested against
#: them (the 10^4-tag warehouse of a dozen aisles holds about 1.4·10^4).
GEOMS_LIMIT = 100_000

# ------------------------------------------------------------------ what the code does
#: MuJoCo timestep of the robot's world [s] (`assets/robot/robot.xml`); a control step is a
#: whole number of physics steps, as `sim.motion` rounds it.
PHYSICS_DT_S = 0.01
#: SLAM's occupancy-grid cell [m] and margin [m] (`slam.mapping.GridConfig` defaults).
MAP_CELL_M = 0.05
MAP_MARGIN_M = 0.5
#: Tag-to-reader bits of one singulation besides the EPC: RN16, PC and CRC-16.
READ_EXTRA_BITS = 48
#: MuJoCo geoms and sites of the robot itself (`assets/robot/robot.xml`), floor included.
ROBOT_GEOMS = 24
ROBOT_SITES = 8

# ------------------------------------------------------------------ memory per item [bytes]
#: Interpreter, numpy, MuJoCo, KISS-ICP, open3d, matplotlib loaded.
BASE_BYTES = 400 * 2**20
#: One control step: ground-truth pose, wheel angles, tracking error, SE(3) pose, and per
#: antenna its world pose twice (the drive's and the recording's): plus this × antennas.
STEP_BYTES = 512
STEP_BYTES_PER_ANTENNA = 384
#: One wheel-odometry sample (time, planar pose, its Trajectory row).
ODOMETRY_SAMPLE_BYTES = 128
#: One lidar ray of one scan: pre-drawn range noise and dropout uniform (float64 each), the
#: point (float32 x 3) held pending and in the scan log, the recording's share (measured ≈ 50).
RAY_BYTES = 64
#: One read, besides its tag id: raw read, two read tables (ground truth and SLAM poses),
#: estimator working arrays, CSV rows.
READ_BYTES = 512
#: One read's tag id, per character (numpy unicode: 4 bytes, in three tables).
READ_ID_BYTES_PER_CHAR = 12
#: One tag: layout, MuJoCo site, the reader's per-tag channel state over antennas and
#: paths, the MAC's population, the estimator's per-tag solve (measured ≈ 11-19 kB).
TAG_BYTES = 24 * 2**10
#: One MuJoCo geom or site (model + data) and its radio-scene / lidar entries.
BODY_BYTES = 4 * 2**10
#: One map cell: log-odds grid, masks, probabilities, the particle filter's likelihood field
#: (6.25 finer cells of 2 cm, distance transform), the map plot.
CELL_BYTES = 256

# ------------------------------------------------------------------ CPU time per item [s]
#: One control step: physics, path tracking, odometry (measured 50-120 µs).
STEP_CPU_S = 2e-4
#: One lidar ray: its cast (180-340 ns) and, when registered, KISS-ICP and the particle
#: filter on its point (0.7-1.5 µs per ray of the scans taken); plus, per geom of the world,
#: the cast's test against it (measured ≈ 0.4 ns).
RAY_CPU_S = 2.5e-6
RAY_CPU_S_PER_GEOM = 4e-10
#: One tag for one simulated second: the channel (paths, power), the MAC's slots over the
#: powered tags. Measured before the reader's culls and compiled ray walk: 3·10⁻⁵ on the
#: warehouse, 9·10⁻⁵ with 3-5·10⁴ tags in view at once, 2.8·10⁻⁴ with 10⁵ (the MAC's cost
#: grows with the tags in view at once); with them ≈ 8·10⁻⁶ on the 10,240-tag
#: `warehouse_large` (most tags out of reach or behind metal at any moment).
TAG_SECOND_CPU_S = 1e-4
#: One read through the estimator (both methods) and the files (measured 2-3·10⁻⁵).
READ_CPU_S = 5e-5
#: One MuJoCo geom or site: spec, compile, scene tables.
BODY_CPU_S = 1e-4
#: One map cell: grid, likelihood field, plot.
CELL_CPU_S = 1e-6


@dataclass(frozen=True)
class Estimate:
    """What a run of the scenario makes (counts) and needs (memory [bytes], CPU [s])."""

    duration_s: float
    control_steps: float
    odometry_samples: float
    scans: float
    rays: float
    reads: float
    tags: int
    geoms: int
    sites: int
    map_cells: float
    memory_bytes: float
    cpu_s: float

    def summary(self) -> str:
        """The counts and needs on one line."""
        return (f"{_g(self.duration_s)} s simulated: {_g(self.control_steps)} control steps, "
                f"{_g(self.scans)} lidar scans ({_g(self.rays)} rays), up to "
                f"{_g(self.reads)} reads, {self.tags} tags, {self.geoms} geoms + {self.sites} "
                f"sites, {_g(self.map_cells)} map cells -> about {_bytes(self.memory_bytes)} "
                f"of memory and {_time(self.cpu_s)} of CPU")


def _g(x: float) -> str:
    return f"{x:.3g}" if abs(x) >= 1e4 or x != int(x) else str(int(x))


def _bytes(b: float) -> str:
    for unit, k in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20)):
        if b >= k:
            return f"{b / k:.3g} {unit}"
    return f"{b / 2**10:.3g} KiB"


def _time(s: float) -> str:
    if s >= 86400:
        return f"{s / 86400:.3g} days"
    if s >= 3600:
        return f"{s / 3600:.3g} h"
    if s >= 60:
        return f"{s / 60:.3g} min"
    return f"{s:.3g} s"


def reads_per_s_max(sc: Scenario) -> float:
    """Reads per second the reader cannot exceed: one singulation takes at least the tag's
    backscatter of RN16 + PC + EPC + CRC at `miller_m` symbols per bit of 1/`blf_hz` (the
    defaults: 444/s; the built-ins read 140-160/s with 4 antennas multiplexed)."""
    g = sc.reader.gen2
    return g.blf_hz / (g.miller_m * (g.epc_bits + READ_EXTRA_BITS))


def rack_boxes(rack: Rack) -> int:
    """Cartons of a rack: `boxes_per_level` on every board but the top one (the roof)."""
    boards = rack.levels - 1 if rack.levels > 1 else rack.levels
    return rack.boxes_per_level * boards


def _tags(sc: Scenario) -> tuple[int, int]:
    """(number of tags at most, longest tag id [characters]) without the layout."""
    racks = {r.name: r for r in sc.space.racks}
    n, longest = 0, 0
    for popn in sc.tags:
        if isinstance(popn, ExplicitTags):
            n += len(popn.tags)
            longest = max([longest, *(len(t.id) for t in popn.tags)])
        elif isinstance(popn, BannerTags):
            k = popn.rows * popn.cols
            n += k
            stem = popn.prefix or f"{popn.banner}_"
            longest = max(longest, len(stem) + max(3, len(str(k))))
        elif isinstance(popn, ShelfTags):
            names = popn.racks or tuple(racks)
            k = sum(rack_boxes(racks[r]) for r in names if r in racks) * popn.rows * popn.cols
            n += k
            stem = popn.prefix or "item_"
            longest = max([longest, *(len(stem) + len(r) + 1 + max(4, len(str(k)))
                                      for r in names)])
    return n, longest


def _solids(sc: Scenario) -> int:
    """Static boxes of `scenarios.layout.solids` (room shell, walls, clutter, racks, boxes,
    banners and their cassettes), counted."""
    sp = sc.space
    n = 4 + int(sp.room.ceiling) + len(sp.walls) + len(sp.clutter)
    n += sum(4 + r.levels + rack_boxes(r) for r in sp.racks)
    n += sum(1 + int(b.stand and b.bottom_m > 0.0) for b in sp.banners)
    return n


def _map_cells(sc: Scenario) -> float:
    """Cells of SLAM's grid: the route's box grown by the lidar's range, inside the walls."""
    _, (x0, y0, x1, y1) = route_bounds(sc.route)
    if sc.robot.start_xy_m is not None:
        sx, sy = sc.robot.start_xy_m
        x0, y0, x1, y1 = min(x0, sx), min(y0, sy), max(x1, sx), max(y1, sy)
    r = sc.robot.lidar.max_range_m
    size_x, size_y, _ = sc.space.room.size_m
    t = sc.space.room.wall_thickness_m
    lo_x, hi_x = max(x0 - r, -t), min(x1 + r, size_x + t)
    lo_y, hi_y = max(y0 - r, -t), min(y1 + r, size_y + t)
    w = max(hi_x - lo_x, 0.0) + 2 * MAP_MARGIN_M
    h = max(hi_y - lo_y, 0.0) + 2 * MAP_MARGIN_M
    return (w / MAP_CELL_M + 2) * (h / MAP_CELL_M + 2)


def estimate(sc: Scenario) -> Estimate:
    """Counts and needs of a `testbed run` of `sc` (see the module docstring)."""
    dur = float(sc.duration_s)
    rob = sc.robot
    n_sub = max(round(1.0 / (rob.control_rate_hz * PHYSICS_DT_S)), 1)
    steps = math.ceil(dur / (n_sub * PHYSICS_DT_S)) + 1
    odo = math.floor(dur * rob.odometry.rate_hz) + 1
    scans = math.floor(dur * rob.lidar.rate_hz) + 1
    rays = float(scans) * rob.lidar.beams * rob.lidar.channels
    n_tags, id_len = _tags(sc)
    reads = dur * reads_per_s_max(sc) if n_tags else 0.0
    geoms = _solids(sc) + ROBOT_GEOMS
    sites = n_tags + len(rob.antennas) + ROBOT_SITES
    cells = _map_cells(sc)
    n_ant = len(rob.antennas)
    memory = (BASE_BYTES + steps * (STEP_BYTES + STEP_BYTES_PER_ANTENNA * n_ant)
              + odo * ODOMETRY_SAMPLE_BYTES + rays * RAY_BYTES
              + reads * (READ_BYTES + READ_ID_BYTES_PER_CHAR * id_len)
              + n_tags * TAG_BYTES + (geoms + sites) * BODY_BYTES + cells * CELL_BYTES)
    cpu = (steps * STEP_CPU_S + rays * (RAY_CPU_S + geoms * RAY_CPU_S_PER_GEOM)
           + n_tags * dur * TAG_SECOND_CPU_S
           + reads * READ_CPU_S + (geoms + sites) * BODY_CPU_S + cells * CELL_CPU_S)
    return Estimate(dur, float(steps), float(odo), float(scans), rays, reads, n_tags, geoms,
                    sites, cells, float(memory), float(cpu))


def check_budget(sc: Scenario) -> Estimate:
    """`estimate(sc)`, or a one-line ScenarioError when it exceeds the limits."""
    e = estimate(sc)
    over = []
    if e.memory_bytes > MEMORY_LIMIT_BYTES:
        over.append(f"memory {_bytes(e.memory_bytes)} > {_bytes(MEMORY_LIMIT_BYTES)}")
    if e.cpu_s > CPU_LIMIT_S:
        over.append(f"CPU {_time(e.cpu_s)} > {_time(CPU_LIMIT_S)}")
    if e.geoms > GEOMS_LIMIT:
        over.append(f"{e.geoms} geoms > {GEOMS_LIMIT}")
    if over:
        raise ScenarioError(
            f"{sc.name}: too large to run ({', '.join(over)}): {e.summary()}; allowed: at most "
            f"{_bytes(MEMORY_LIMIT_BYTES)}, {_time(CPU_LIMIT_S)} and {GEOMS_LIMIT} geoms — "
            "shorten duration_s, lower robot.lidar.rate_hz / beams / channels, or use fewer "
            "tags or solids"
        )
    return e
