"""The `slam` and `estimator` sections of a scenario: how a run localises the robot and the tags.

`slam` holds every field of `slam.SlamConfig` (same nesting, names, defaults and bounds) and
`estimator` the settings of the two relock configurations every `testbed run` compares
("ours" and "paper"). scenarios imports neither slam nor relock: these are plain values, and
`sim` turns them into `SlamConfig` / `relock.LocateConfig` (tests check that the fields and
defaults agree with those configs). A setting that may be off is written "none" in a file
(TOML has no null): `floor_z_m = "none"`, `--set slam.odometry.icp_threshold_m=none`.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    PlainSerializer,
    ValidationInfo,
    field_validator,
)

_FROZEN = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)  # finite floats


def _none_word(v: object) -> object:
    if isinstance(v, str):
        if v != "none":
            raise ValueError('expected a number, or "none" for off')
        return None
    return v


def _none_out(v: object) -> object:
    return "none" if v is None else v


#: The marks of a field that may be None: "none" in a file means None, and None is written
#: "none" (to TOML, through `model_dump(mode="json")`).
_NONE_WORD = (BeforeValidator(_none_word), PlainSerializer(_none_out, when_used="json"))


# --------------------------------------------------------------------------- slam
class SlamOdometry(BaseModel):
    """Lidar odometry (KISS-ICP fused with wheel odometry); lengths in m, angles in rad."""

    model_config = _FROZEN

    #: KISS-ICP voxel; none: range/100 clipped to [0.05, 0.1] (2D) or [0.1, 0.15] (3D)
    voxel_size_m: Annotated[float | None, Field(gt=0), *_NONE_WORD] = None
    max_points_per_voxel: int = Field(1, ge=1)
    #: fixed ICP kernel sigma (correspondences up to 3 sigma); none: KISS-ICP's adaptive one
    icp_threshold_m: Annotated[float | None, Field(gt=0), *_NONE_WORD] = 0.1
    max_iterations: int = Field(100, ge=1)
    #: thin the registered points to at most this many (speed); none: all
    max_source_points: Annotated[int | None, Field(ge=10), *_NONE_WORD] = 600
    convergence: float = Field(1e-4, gt=0)
    max_threads: int = Field(1, ge=0)  # ICP threads; 0: all cores
    min_range_m: float = Field(0.2, ge=0)
    planar: bool = True  # planar robot: z, roll and pitch stay fixed
    #: ICP's weight along a direction is c / (c + this), c the points constraining it
    min_constraining_points: float = Field(10.0, gt=0)
    normal_neighbours: int = Field(8, ge=3)
    point_to_plane_iterations: int = Field(0, ge=0)
    hessian_points: int = Field(400, ge=20)  # slice points for the constraint Hessian
    rotation_scale_m: float = Field(1.0, gt=0)  # length that turns yaw into metres
    max_correction_m: float = Field(0.5, gt=0)  # larger ICP corrections are rejected
    max_correction_rad: float = Field(0.2, gt=0)
    #: 3D scans: drop points this close to the floor; none: keep them
    ground_clearance_m: Annotated[float | None, Field(gt=0), *_NONE_WORD] = 0.1
    inlier_distance_m: float = Field(0.2, gt=0)  # map-match radius of a point
    #: a scan is suspect when it matches less than this ratio of the recent median ...
    lost_ratio: float = Field(0.5, gt=0, lt=1)
    lost_scans: int = Field(5, ge=1)  # ... and this many suspect scans in a row mean lost
    map_check_every: int = Field(10, ge=1)  # rebuild the map-match tree every N scans
    #: 3D scans: the horizontal slice around the lidar height used as a 2D scan (half height)
    slice_half_height_m: float = Field(0.25, gt=0)


class SlamGrid(BaseModel):
    """Occupancy grid (m; log-odds are natural-log ratios)."""

    model_config = _FROZEN

    resolution_m: float = Field(0.05, gt=0)
    margin_m: float = Field(0.5, ge=0)
    l_occ: float = Field(0.85, gt=0)  # log-odds added to a hit cell
    l_free: float = Field(0.4, gt=0)  # log-odds removed from a traversed cell
    l_min: float = Field(-4.0, lt=0)
    l_max: float = Field(4.0, gt=0)
    occupied_thresh: float = Field(0.65, gt=0, lt=1)
    free_thresh: float = Field(0.196, gt=0, lt=1)
    keyframe_dist_m: float = Field(0.1, ge=0)  # a keyframe after this travel ...
    keyframe_angle_rad: float = Field(0.05, ge=0)  # ... or this turn ...
    max_scans_between: int = Field(20, ge=1)  # ... or this many scans


class SlamCloud(BaseModel):
    """3D point-cloud map (voxel filter, then statistical outlier removal)."""

    model_config = _FROZEN

    voxel_m: float = Field(0.05, gt=0)
    outlier_neighbours: int = Field(20, ge=1)
    outlier_std_ratio: float = Field(2.0, gt=0)


class SlamMcl(BaseModel):
    """Particle filter on the map (m, rad); alpha1..4: the odometry motion model's noise."""

    model_config = _FROZEN

    n_min: int = Field(300, ge=10)
    n_max: int = Field(6000, ge=10)
    alpha1: float = Field(0.02, ge=0)  # rotation noise from rotation [rad²/rad²]
    alpha2: float = Field(0.02, ge=0)  # rotation noise from translation [rad²/m²]
    alpha3: float = Field(0.02, ge=0)  # translation noise from translation [m²/m²]
    alpha4: float = Field(0.02, ge=0)  # translation noise from rotation [m²/rad²]
    floor_xy_m: float = Field(0.002, ge=0)  # per-step position noise while moving
    floor_yaw_rad: float = Field(0.002, ge=0)
    sigma_hit_m: float = Field(0.05, gt=0)
    z_hit: float = Field(0.9, gt=0, le=1)
    z_rand: float = Field(0.1, ge=0, lt=1)
    n_beams: int = Field(60, ge=1)  # beams used per scan (evenly subsampled)
    beam_exponent: float = Field(0.3, gt=0, le=1)  # tempering of each beam's log-likelihood
    field_resolution_m: float = Field(0.02, gt=0)
    field_max_dist_m: float = Field(1.0, gt=0)
    neff_ratio: float = Field(0.5, gt=0, le=1)  # resample when N_eff < ratio N
    kld_epsilon: float = Field(0.05, gt=0)
    kld_z: float = Field(2.326, gt=0)  # upper 1 - delta normal quantile (delta = 0.01)
    kld_bin_m: float = Field(0.2, gt=0)
    kld_bin_rad: float = Field(0.17, gt=0)
    alpha_slow: float = Field(0.01, gt=0, lt=1)
    alpha_fast: float = Field(0.1, gt=0, lt=1)
    max_inject_fraction: float = Field(0.5, ge=0, le=1)
    inject_deadband: float = Field(0.15, ge=0, lt=1)  # inject when w_fast/w_slow < 1 - this
    #: lost when the short-term likelihood is below this ratio of the best long-term level
    lost_ratio: float = Field(0.8, ge=0, le=1)
    polish_injected: bool = True  # snap injected random poses to the map
    recovery_jitter_m: float = Field(0.03, ge=0)  # roughening while recovering
    recovery_jitter_rad: float = Field(0.03, ge=0)
    init_sigma_xy_m: float = Field(0.02, ge=0)
    init_sigma_yaw_rad: float = Field(0.02, ge=0)


class Slam(BaseModel):
    """The SLAM pipeline of `testbed run` / `testbed slam` (the fields of `slam.SlamConfig`)."""

    model_config = _FROZEN

    odometry: SlamOdometry = SlamOdometry()
    grid: SlamGrid = SlamGrid()
    cloud: SlamCloud = SlamCloud()
    mcl: SlamMcl = SlamMcl()
    localise: bool = True  # run the particle filter on the built map
    global_init: bool = False  # start the filter without the first pose
    #: increments that drive the filter's motion model
    motion_source: Literal["lidar_odometry", "wheel"] = "lidar_odometry"
    cloud_every: int = Field(5, ge=1)  # every k-th scan goes into the 3D cloud
    #: register a scan after this wheel-odometry travel (0: every scan) ...
    scan_min_m: float = Field(0.025, ge=0)
    scan_min_rad: float = Field(0.03, ge=0)  # ... or this rotation ...
    scan_max_interval_s: float = Field(1.5, gt=0)  # ... or this long after the last one
    update_min_m: float = Field(0.02, ge=0)  # filter sensor update after this travel ...
    update_min_rad: float = Field(0.02, ge=0)  # ... or this rotation ...
    update_max_scans: int = Field(5, ge=1)  # ... or this many scans
    refine: bool = True  # polish each estimate on the map's distance field
    refine_gate_m: float = Field(0.1, gt=0)  # reject polishes that move further
    refine_gate_rad: float = Field(0.05, gt=0)
    refine_beams: int = Field(120, ge=10)  # beams used by the polish (subsampled)
    #: output = the odometry-carried, map-polished pose, supervised by the filter
    track: bool = True
    relocalise_m: float = Field(0.25, gt=0)  # filter/output disagreement that counts ...
    relocalise_rad: float = Field(0.1, gt=0)
    relocalise_updates: int = Field(3, ge=1)  # ... for this many filter updates ...
    relocalise_spread_m: float = Field(0.2, gt=0)  # ... while the filter is this sure


# --------------------------------------------------------------------------- estimator
#: The fusion methods of `relock.locate`.
Fuse = Literal["joint", "kmeans", "exhaustive", "none"]


class EstimatorMethod(BaseModel):
    """One relock configuration: fusion, CI method and the priors it uses.

    path_scale_sigma: the calibrated CI's prior 1-sigma of an unmodelled relative excess
    path length (0: free space); "auto": relock's packaged value when the scenario's tags
    sit on cartons (a `shelves` population) and the CI is calibrated, else 0.
    turn_sector_deg: a new phase offset per heading sector of this width (none: off;
    default: relock's 30 deg).
    wrapped: solve sparse-read tags on the wrapped phase (only with method "ours").
    """

    model_config = _FROZEN

    #: relock's method: "ours" (its honest defaults: heading sectors, lack-of-fit test, basin
    #: check) or "paper" (the paper's whole method; `relock.config.paper_config`)
    method: Literal["ours", "paper"]
    fuse: Fuse
    ci_method: Literal["calibrated", "paper"]
    #: the floor's height [m]: no estimate below it, and it bounds the joint fit; none: unknown
    floor_z_m: Annotated[float | None, *_NONE_WORD] = None
    path_scale_sigma: Annotated[float, Field(ge=0)] | Literal["auto"] = "auto"
    turn_sector_deg: Annotated[float | None, Field(gt=0, le=360), *_NONE_WORD] = 30.0
    #: relock's wrapped-phase path for tags whose reads are too far apart to unwrap
    #: (`relock.config.WrappedConfig`; its rows are only as good as the poses; off: relock's
    #: default)
    wrapped: bool = False
    #: what the operator knows of every tag: it lies "below" (or "above") every antenna's
    #: height (`relock.locate(tag_side=...)`; with a floor, "below" also bounds the z CI);
    #: "none": unknown, relock infers it. `testbed` gives the paper's method each tag's true
    #: side instead (`sim.testbed.localise.known_sides`)
    tag_side: Literal["above", "below", "none"] = "none"

    @field_validator("path_scale_sigma")
    @classmethod
    def _prior_needs_calibrated(cls, pss: float | str, info: ValidationInfo) -> float | str:
        if not isinstance(pss, str) and pss > 0 and info.data.get("ci_method") == "paper":
            raise ValueError("needs ci_method = 'calibrated' (the paper's CI has no such "
                             "prior); allowed: 0 or 'auto'")
        return pss

    @field_validator("wrapped")
    @classmethod
    def _wrapped_needs_ours(cls, w: bool, info: ValidationInfo) -> bool:
        if w and info.data.get("method") == "paper":
            raise ValueError("needs method = 'ours' (the paper's method has no wrapped-phase "
                             "path); allowed: false")
        return w


class Estimator(BaseModel):
    """The two relock configurations every `testbed run` compares, and the verdict."""

    model_config = _FROZEN

    #: a tag is reliable when all three CI95 half-widths are at most this [m]
    ci_threshold_m: float = Field(1.0, gt=0)
    #: ours: joint fusion, calibrated CI, the floor at z = 0 (true of every scene), one phase
    #: offset per 30 deg heading sector (relock's default)
    ours: EstimatorMethod = EstimatorMethod(method="ours", fuse="joint", ci_method="calibrated",
                                            floor_z_m=0.0)
    #: the paper's: k-means fusion of mirrored candidates, plain CI, no floor, no sectors
    paper: EstimatorMethod = EstimatorMethod(method="paper", fuse="kmeans", ci_method="paper",
                                             turn_sector_deg=None)
