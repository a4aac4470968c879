"""Scenario schema: frozen, validated pydantic models with defaults in code.

A scenario file names only what it overrides; unknown keys are errors. Units are SI except
angles in files, which are degrees and say so in their names (`yaw_deg`, `tilt_deg`).
World frame: z up, floor at z = 0, the room spans [0, size_x] × [0, size_y].
"""

from __future__ import annotations

import typing
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from scenarios.reader import ReaderConfig
from scenarios.routes import (
    polyline_length_m,
    route_bounds,
    route_points,
    route_polyline,
    sharp_turns,
)
from scenarios.settings import Estimator, Slam

Material = Literal["concrete", "metal", "wood", "cardboard", "plastic", "glass", "drywall"]
MATERIALS: tuple[str, ...] = typing.get_args(Material)

#: A derived duration is travel time × (1 + DURATION_MARGIN_FRAC) + DURATION_MARGIN_S: the
#: robot ramps up and down and slows where the route bends sharply.
DURATION_MARGIN_S = 2.0
DURATION_MARGIN_FRAC = 0.02

#: Most points a route's polyline may hold (`scenarios.routes.route_points`): ≈ 16 km of
#: route at the default spacing, ≈ 1.6 GB at the densest while it is built.
ROUTE_MAX_POINTS = 10_000_000

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]
PosFloat = Annotated[float, Field(gt=0)]
NonNeg = Annotated[float, Field(ge=0)]
PosVec3 = tuple[PosFloat, PosFloat, PosFloat]
#: The largest room side [m]: a building, not a country (every solid, tag and route point
#: must lie inside the room, so this bounds the whole world).
ROOM_MAX_M = 10_000.0
RoomSide = Annotated[float, Field(gt=0, le=ROOM_MAX_M)]
Name = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.\-]+$")]
#: A tag-id prefix: the characters of a `Name`, possibly empty.
Prefix = Annotated[str, Field(max_length=64, pattern=r"^[A-Za-z0-9_.\-]*$")]


class _Model(BaseModel):
    # every float of a scenario is finite: NaN and ±inf are refused where they are read
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


# --------------------------------------------------------------------------- space
class Room(_Model):
    """Rectangular room with four perimeter walls; interior spans [0, size_x] × [0, size_y]."""

    size_m: tuple[RoomSide, RoomSide, RoomSide] = (8.0, 6.0, 3.0)
    wall_thickness_m: Annotated[float, Field(gt=0, le=10)] = 0.2
    wall_material: Material = "concrete"
    floor_material: Material = "concrete"
    ceiling: bool = False
    ceiling_material: Material = "concrete"


class Wall(_Model):
    """Interior wall segment from `start_m` to `end_m` (xy), standing on the floor."""

    name: Name
    start_m: Vec2
    end_m: Vec2
    height_m: PosFloat = 2.5
    thickness_m: PosFloat = 0.1
    material: Material = "drywall"

    @model_validator(mode="after")
    def _length(self) -> Wall:
        if self.start_m == self.end_m:
            raise ValueError(f"start_m = end_m = {list(self.start_m)}: a wall needs a length")
        return self


class Box(_Model):
    """A free-standing box (desk, cabinet, machine): centre, full size, yaw about z."""

    name: Name
    center_m: Vec3
    size_m: PosVec3
    yaw_deg: float = 0.0
    material: Material = "wood"


class Rack(_Model):
    """A shelving rack: footprint centred at `center_m` (xy), long axis along its local x.

    Four uprights and `levels` shelf boards (the lowest at `first_level_m`); each board carries
    `boxes_per_level` boxes spread along its length.
    """

    name: Name
    center_m: Vec2
    yaw_deg: float = 0.0
    length_m: PosFloat = 2.0
    depth_m: PosFloat = 0.6
    height_m: PosFloat = 2.0
    levels: Annotated[int, Field(ge=1, le=12)] = 4
    first_level_m: NonNeg = 0.15
    material: Material = "metal"
    boxes_per_level: Annotated[int, Field(ge=0, le=50)] = 0
    box_size_m: PosVec3 = (0.4, 0.4, 0.3)
    box_material: Material = "cardboard"


class Banner(_Model):
    """A roll-up banner: a thin vertical sheet of `width_m` × `height_m`.

    `center_m` is the xy of the sheet's centre, `bottom_m` its lower edge above the floor,
    `yaw_deg` the direction of its front normal (0 = facing +x). Tags sit on the front face.
    """

    name: Name
    center_m: Vec2
    yaw_deg: float = 0.0
    width_m: PosFloat = 0.5
    height_m: PosFloat = 2.0
    bottom_m: NonNeg = 0.05
    thickness_m: PosFloat = 0.004
    material: Material = "plastic"
    stand: bool = True


class Space(_Model):
    room: Room = Room()
    walls: tuple[Wall, ...] = ()
    clutter: tuple[Box, ...] = ()  # desks, cabinets, machines, pillars...
    racks: tuple[Rack, ...] = ()
    banners: tuple[Banner, ...] = ()


# --------------------------------------------------------------------------- tags
class ExplicitTag(_Model):
    """One tag: position and dipole axis (world frame); the axis need not be unit."""

    id: Name
    pos_m: Vec3
    dipole: Vec3 = (1.0, 0.0, 0.0)

    @model_validator(mode="after")
    def _dipole(self) -> ExplicitTag:
        if not sum(c * c for c in self.dipole) > 1e-12:
            raise ValueError(f"dipole {list(self.dipole)} must be a non-zero vector")
        return self


class ExplicitTags(_Model):
    kind: Literal["explicit"] = "explicit"
    tags: tuple[ExplicitTag, ...]


class BannerTags(_Model):
    """`rows × cols` tags on a grid on a banner's front face, `margin_m` from its edges.

    orientation "random": dipole at a uniform random angle in the banner plane (layout rng);
    "horizontal" / "vertical": all dipoles along the banner's width / height.
    """

    kind: Literal["banner"] = "banner"
    banner: Name
    rows: Annotated[int, Field(ge=1, le=200)] = 10
    cols: Annotated[int, Field(ge=1, le=200)] = 5
    margin_m: NonNeg = 0.05
    orientation: Literal["random", "horizontal", "vertical"] = "random"
    prefix: Prefix = ""


class ShelfTags(_Model):
    """Tags on the aisle-facing side of every box of the named racks (all racks if empty).

    `fill` is the fraction of boxes that carry tags (chosen by the layout rng); each tagged
    box carries `rows × cols` tags on a grid of equal cells over that side (one: its centre),
    as cartons of tagged items do.
    """

    kind: Literal["shelves"] = "shelves"
    racks: tuple[Name, ...] = ()
    fill: Annotated[float, Field(gt=0, le=1)] = 1.0
    rows: Annotated[int, Field(ge=1, le=100)] = 1
    cols: Annotated[int, Field(ge=1, le=100)] = 1
    orientation: Literal["random", "horizontal", "vertical"] = "random"
    prefix: Prefix = ""


TagPopulation = Annotated[ExplicitTags | BannerTags | ShelfTags, Field(discriminator="kind")]


# --------------------------------------------------------------------------- robot
class AntennaMount(_Model):
    """A reader antenna on the mast.

    `height_m` above the floor; `side` the robot side it faces (boresight azimuth +90° left,
    −90° right, 0 front, 180 back); `yaw_deg` an extra azimuth offset; `tilt_deg` the
    boresight elevation (+ up); `x_m` its offset along the robot's forward axis.
    """

    id: Annotated[str, Field(pattern=r"^[0-9A-Za-z_]+$")]
    height_m: PosFloat
    side: Literal["left", "right", "front", "back"] = "left"
    yaw_deg: float = 0.0
    tilt_deg: Annotated[float, Field(ge=-90, le=90)] = 0.0
    x_m: float = 0.0


#: a multi-channel (spinning 3-D) lidar's defaults: full turn, Velodyne-class divergence
SPINNING_FOV_H_DEG = 360.0
SPINNING_SPOT_MRAD = 3.0


class Lidar(_Model):
    """Scanning lidar: `beams` azimuth samples × `channels` elevation rings per scan.

    `channels = 1` gives a planar scan at elevation 0; otherwise channels are spread evenly
    over `fov_v_deg` (centred on the horizontal). `dropout` is the per-ray probability of no
    return; `range_noise_m` the std of additive Gaussian range noise.

    Defaults: a common indoor-robot 2D lidar, the SICK TiM571 (data sheet and technical
    information 8015883: 270° aperture at 0.33° steps, 15 Hz, 0.05–25 m, 8 m on a 10 %
    remission target, statistical error 20 mm (1σ), systematic error ±60 mm). Physics on top
    of the ray cast (`sim.sensors.lidar`): a range bias per surface material drawn once per
    run with std `systematic_m` (the data sheet's systematic band as ±2σ); no return where
    the echo of the surface's near-infrared remission at that range and incidence falls below
    what a 10 % target gives at `range_10pct_m` (0 = off; the TiM571: 8 m), except a glint within
    `glint_deg` of normal incidence on metal and glass; on a surface hit at incidence i the
    echo's leading edge comes from the near side of the light spot (width `spot_mrad` × r:
    the TiM's 8.6 mrad single-pulse divergence + 5.8 mrad multi-pulse supplement), so the
    range reads short by r·tan(i)·spot/2; `rolling`: each beam is measured at its own time
    of the rotation, from the pose the robot has then (no deskew). With `channels` > 1 the
    unset `fov_h_deg` and `spot_mrad` are a spinning 3-D lidar's (`_spinning_defaults`).
    """

    beams: Annotated[int, Field(ge=8, le=4096)] = 811
    channels: Annotated[int, Field(ge=1, le=128)] = 1
    fov_h_deg: Annotated[float, Field(gt=0, le=360)] = 270.0
    fov_v_deg: Annotated[float, Field(ge=0, le=180)] = 0.0
    rate_hz: Annotated[float, Field(gt=0, le=100)] = 15.0
    min_range_m: NonNeg = 0.05
    max_range_m: PosFloat = 25.0
    range_noise_m: NonNeg = 0.02
    dropout: Annotated[float, Field(ge=0, lt=1)] = 0.0
    systematic_m: NonNeg = 0.03
    range_10pct_m: NonNeg = 0.0
    glint_deg: Annotated[float, Field(ge=0, le=90)] = 2.0
    spot_mrad: NonNeg = 14.4
    rolling: bool = False
    height_m: PosFloat = 0.45
    x_m: float = 0.1

    @model_validator(mode="before")
    @classmethod
    def _spinning_defaults(cls, data: typing.Any) -> typing.Any:
        """A lidar of several channels is a spinning 3-D one, not the planar TiM571 the
        defaults describe: unless given, it sees the full turn (`fov_h_deg` 360) with a
        Velodyne-class divergence (`spot_mrad` 3.0: the VLS-128 manual's 3.0 mrad
        horizontal). With the TiM's 270° and 14.4 mrad, KISS-ICP drifted metres along the
        warehouses' racks and the grazing floor ring read ~0.4 m short."""
        ch = data.get("channels", 1) if isinstance(data, dict) else 1
        if isinstance(ch, int) and not isinstance(ch, bool) and ch > 1:
            data = {"fov_h_deg": SPINNING_FOV_H_DEG, "spot_mrad": SPINNING_SPOT_MRAD, **data}
        return data

    @model_validator(mode="after")
    def _ranges(self) -> Lidar:
        if self.min_range_m >= self.max_range_m:
            raise ValueError(f"min_range_m = {self.min_range_m} must be below max_range_m = "
                             f"{self.max_range_m}")
        return self


class Odometry(_Model):
    """Wheel-encoder odometry.

    `wheel_noise_frac`: std of the multiplicative noise on each wheel's angle increment;
    `wheel_radius_error_frac` / `track_error_frac`: systematic calibration errors of the
    radius and track the odometry believes in (typical of a real base: distance off by
    ~0.5 %, turns by ~1 %).
    """

    rate_hz: Annotated[float, Field(gt=0, le=1000)] = 50.0
    wheel_noise_frac: NonNeg = 0.01
    wheel_radius_error_frac: Annotated[float, Field(gt=-0.5, lt=0.5)] = 0.005
    track_error_frac: Annotated[float, Field(gt=-0.5, lt=0.5)] = 0.01
    #: Wheel slip: each wheel's travel differs from its encoder's by a slowly varying
    #: fraction, an Ornstein-Uhlenbeck process of std `slip_std_frac` and correlation
    #: time `slip_tau_s` (floor, load and tyre deformation changing along the route).
    slip_std_frac: NonNeg = 0.0
    slip_tau_s: PosFloat = 5.0


def _default_antennas() -> tuple[AntennaMount, ...]:
    return (
        AntennaMount(id="1", height_m=0.63, tilt_deg=30.0),
        AntennaMount(id="2", height_m=1.07, tilt_deg=15.0),
        AntennaMount(id="3", height_m=1.53, tilt_deg=-15.0),
        AntennaMount(id="4", height_m=1.93, tilt_deg=-30.0),
    )


class MountCalibration(_Model):
    """How far the antenna mounts the robot believes in (the scenario's `antennas`) are from
    the true ones: per antenna, fixed for a run, drawn from zero-mean normals of these
    stds — lever arm per axis [m], boresight yaw and tilt [deg]. The reader's physics uses
    the true mounts, the read table the believed ones."""

    lever_m: NonNeg = 0.0
    yaw_deg: NonNeg = 0.0
    tilt_deg: NonNeg = 0.0
    #: The true phase centres sit this far behind the believed ones along each boresight [m]
    #: (systematic: the same for every antenna and run). The real logs' joint estimates sit
    #: 6.9–8.4 cm beyond their tags, away from the antennas, on three of the four datasets,
    #: as 0.08 here puts them; off by default (scenarios/README.md).
    phase_centre_depth_m: Annotated[float, Field(ge=-0.5, le=0.5)] = 0.0


class TurnInPlace(_Model):
    """Corners the robot turns in place at, and how it drives them (the real robot's, from
    its logs: `python benchmarks/real_pauses.py`, docs/fidelity.md).

    Where the route turns by at least `min_turn_deg` tighter than `max_radius_m` (a waypoint
    corner; the lab routes' rounded bends and slaloms are wider), the robot stops, stands
    `pause_before_s`, turns in place at up to `rate_rad_s` to the heading after the corner,
    stands `pause_after_s` and drives on. The real logs hold 6 such corners with both stops
    measurable (SBV_V's four V apexes, two of SBH_S antenna 2's three S corners; 40–92°):
    stops of 1.46–1.97 s (median 1.62) before the turn and 2.53–6.71 s (median 3.77) after
    it, turns at a median 0.19 rad/s; the smooth drives (SBH_straight, SBH_S antenna 1,
    SBH_V) hold none. Their replica routes hold no vertex over 15°, the stop-and-turn
    drives' one of 40–98° per corner: 30° tells them apart.
    The pauses are commanded: the wheels' velocity servos settle for 0.1–0.2 s of them, so
    1.8 and 3.9 s give the logs' 1.6 and 3.8 s of standstill.
    """

    enabled: bool = True
    min_turn_deg: Annotated[float, Field(gt=0, le=180)] = 30.0
    max_radius_m: PosFloat = 0.1
    rate_rad_s: Annotated[float, Field(gt=0, le=5.0)] = 0.19
    pause_before_s: NonNeg = 1.8
    pause_after_s: NonNeg = 3.9


class Robot(_Model):
    """The robot: speed along the route, mounts and sensors.

    The start pose defaults to the route's first point, facing along the route; `start_xy_m`
    / `start_yaw_deg` override it (the tracker then converges onto the route).
    """

    speed_mps: Annotated[float, Field(gt=0, le=2.0)] = 0.02
    start_xy_m: Vec2 | None = None
    start_yaw_deg: float | None = None
    antennas: tuple[AntennaMount, ...] = Field(default_factory=_default_antennas)
    lidar: Lidar = Lidar()
    odometry: Odometry = Odometry()
    calibration: MountCalibration = MountCalibration()
    control_rate_hz: Annotated[float, Field(gt=0, le=1000)] = 50.0
    tracking_settle_m: PosFloat = 0.12  # path tracker: distance to settle a lateral error
    footprint_radius_m: PosFloat = 0.3
    turn_in_place: TurnInPlace = TurnInPlace()
    #: False: the robot records no reads while its base stands still (neither driving nor
    #: turning), as in every real log: all its 13 standstills inside a pass (the stops around
    #: the turns in place) hold no read of any tag, and the reads come back as the wheels
    #: move (docs/fidelity.md). True: the reader reads throughout.
    reads_while_still: bool = False


def turns_in_place_s(xy: np.ndarray, robot: Robot) -> float:
    """Time [s] the robot spends stopped and turning in place along the (N, 2) route `xy`
    (`Robot.turn_in_place`; 0 when off): both pauses and the turn at its rate, per corner."""
    tip = robot.turn_in_place
    if not tip.enabled:
        return 0.0
    return float(sum(tip.pause_before_s + tip.pause_after_s + abs(turn) / tip.rate_rad_s
                     for _, _, turn in sharp_turns(xy, tip.max_radius_m, tip.min_turn_deg)))


# --------------------------------------------------------------------------- route
class Route(_Model):
    """The path the robot follows, as explicit waypoints or a generator.

    kind "waypoints": `waypoints_m` (xy). Generators start at `start_m`, head along
    `heading_deg` for `length_m` of forward progress and swing `width_m` to the left
    (negative: right): "straight"; "v" (one turn, apex at mid-length); "s" (slalom with
    `turns` direction changes, sinusoidal). "aisle_patrol": boustrophedon along x from
    `start_m[0]` to `end_x_m` through each y in `aisle_y_m`.
    """

    kind: Literal["waypoints", "straight", "v", "s", "aisle_patrol"] = "s"
    waypoints_m: tuple[Vec2, ...] = ()
    start_m: Vec2 = (1.0, 1.0)
    heading_deg: float = 0.0
    length_m: PosFloat = 3.0
    width_m: float = 0.8
    turns: Annotated[int, Field(ge=1, le=50)] = 4
    corner_radius_m: NonNeg = 0.15
    aisle_y_m: tuple[float, ...] = ()
    end_x_m: float = 0.0
    spacing_m: Annotated[float, Field(ge=0.001, le=0.5)] = 0.01

    @model_validator(mode="after")
    def _kind_fields(self) -> Route:
        if self.kind == "waypoints" and len(self.waypoints_m) < 2:
            raise ValueError("kind 'waypoints' needs at least 2 waypoints_m")
        if self.kind == "aisle_patrol" and len(self.aisle_y_m) < 1:
            raise ValueError("kind 'aisle_patrol' needs at least 1 aisle_y_m")
        n = route_points(self)
        if n > ROUTE_MAX_POINTS:
            raise ValueError(f"a route of up to {route_bounds(self)[0]:.3g} m at spacing_m = "
                             f"{self.spacing_m} needs {n:.3g} polyline points, more than "
                             f"{ROUTE_MAX_POINTS:.0e}: shorten the route or raise spacing_m")
        return self


# --------------------------------------------------------------------------- faults
class WheelSlip(_Model):
    """Between t_start_s and t_end_s wheel odometry reports `factor` × the true wheel motion."""

    t_start_s: NonNeg
    t_end_s: NonNeg
    factor: Annotated[float, Field(ge=0, le=5)] = 1.2

    @model_validator(mode="after")
    def _order(self) -> WheelSlip:
        if self.t_end_s <= self.t_start_s:
            raise ValueError("t_end_s must be greater than t_start_s")
        return self


class AntennaDead(_Model):
    """Antenna port `antenna` returns no reads between t_start_s and t_end_s."""

    antenna: str
    t_start_s: NonNeg
    t_end_s: NonNeg

    @model_validator(mode="after")
    def _order(self) -> AntennaDead:
        if self.t_end_s <= self.t_start_s:
            raise ValueError("t_end_s must be greater than t_start_s")
        return self


class Faults(_Model):
    """Injected faults. `lidar_blackout`: [t_start_s, t_end_s] windows with no scans.

    `reads_lost_fraction` and `antenna_dead` are the reader's faults, as `reader.faults` may
    also give them (one or the other: `scenarios.reader_faults`)."""

    lidar_blackout: tuple[tuple[NonNeg, NonNeg], ...] = ()
    wheel_slip: tuple[WheelSlip, ...] = ()
    #: below 1, as the reader's `read_loss_prob` (a run that loses every read reads nothing)
    reads_lost_fraction: Annotated[float, Field(ge=0, lt=1)] = 0.0
    antenna_dead: tuple[AntennaDead, ...] = ()

    @model_validator(mode="after")
    def _windows(self) -> Faults:
        for a, b in self.lidar_blackout:
            if b <= a:
                raise ValueError(f"lidar_blackout window [{a}, {b}] must have t_end > t_start")
        return self


# --------------------------------------------------------------------------- scenario
class Scenario(_Model):
    """A complete, validated scenario.

    `duration_s` defaults to the route's travel time (length / speed) plus a margin to start,
    stop and slow in bends; a file may set it explicitly (shorter: the robot stops part-way;
    the robot stands still once it has arrived).
    """

    name: str = "unnamed"
    description: str = ""
    seed: Annotated[int, Field(ge=0, le=2**63 - 1)] = 0  # a TOML (64-bit) integer
    duration_s: Annotated[float, Field(gt=0)] = 1.0  # derived when absent (see below)
    space: Space = Space()
    tags: tuple[TagPopulation, ...] = ()
    robot: Robot = Robot()
    route: Route = Route()
    reader: ReaderConfig = ReaderConfig()
    faults: Faults = Faults()
    slam: Slam = Slam()  # how the robot's poses are estimated (`slam.SlamConfig`'s fields)
    estimator: Estimator = Estimator()  # the relock configurations a run compares

    @model_validator(mode="before")
    @classmethod
    def _resolve_duration(cls, data: object) -> object:
        if not isinstance(data, dict) or data.get("duration_s") is not None:
            return data
        try:
            route = data.get("route", Route())
            route = route if isinstance(route, Route) else Route.model_validate(route)
            robot = data.get("robot", Robot())
            robot = robot if isinstance(robot, Robot) else Robot.model_validate(robot)
        except (ValidationError, TypeError, ValueError):
            # the field validation that follows reports the real error (a None left here
            # would be reported first, as if duration_s were the key at fault)
            return {k: v for k, v in data.items() if k != "duration_s"}
        xy = route_polyline(route)
        travel_s = polyline_length_m(xy) / robot.speed_mps + turns_in_place_s(xy, robot)
        return dict(data, duration_s=float(travel_s * (1 + DURATION_MARGIN_FRAC)
                                           + DURATION_MARGIN_S))
