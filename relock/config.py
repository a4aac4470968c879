"""Every setting of the estimator, in frozen dataclasses with their defaults (one source each).

``LocateConfig`` (``locate``) nests ``UnwrapConfig``, ``SolverConfig`` (which nests
``BatchConfig``, how the batched LM lays its problems out), ``JointConfig`` (the joint
multi-start) and ``CalibrationConfig`` (the calibrated CI's error terms); ``TrackerConfig``
holds the incremental tracker's settings and builds its ``LocateConfig``. Plain data
(numbers, strings, tuples, nested configs): ``dataclasses.asdict`` gives a nested dict, and
``from_dict`` rebuilds a config from one (unknown keys are errors). A bad value raises
``ValueError`` (``LocateError`` / ``TrackerError``) with a one-line message.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass, field
from typing import Any, Literal, TypeVar

import numpy as np

from relock.backend import BACKENDS

C = TypeVar("C")


class LocateError(ValueError):
    """Bad argument to ``locate``; one-line message."""


class TrackerError(ValueError):
    """Bad input to the incremental tracker (one-line message)."""


@dataclass(frozen=True)
class UnwrapConfig:
    """Unwrapping parameters (defaults in code)."""

    gap_fraction: float = 1.0      # split when |delta a| > gap_fraction * lambda/4
    max_gap_s: float = 10.0        # split when more time than this passed [s]
    outlier_rad: float = 1.2       # doubled-domain midpoint disagreement for an outlier [rad]
    outlier_k_sigma: float = 5.0   # ... and this many robust sigmas of the track's ones
    outlier_passes: int = 2
    pi_ambiguity: str = "auto"     # "auto" | "on" | "off"
    pi_band_rad: float = 0.5       # auto: a pi jump is within this of +-pi [rad] ...
    pi_min_events: int = 3         # ... and a track needs this many of them ...
    pi_min_fraction: float = 0.05  # ... and this share of its near-stationary read pairs
    min_segment_reads: int = 2
    #: split a track where its antenna's boresight azimuth, followed continuously from the
    #: track's first read, enters another sector of this width [deg] centred on that first
    #: azimuth (None: off). A robot that turns round rotates its circularly polarised
    #: antennas, and with them the polarisation phase, which the phase model does not carry;
    #: one offset per sector absorbs it, while steering within +-width/2 keeps one segment.
    #: Needs ``boresight`` in ``unwrap_tracks``.
    turn_sector_deg: float | None = None

    def __post_init__(self) -> None:
        if self.turn_sector_deg is not None and not 0.0 < self.turn_sector_deg <= 360.0:
            raise ValueError(f"UnwrapConfig.turn_sector_deg={self.turn_sector_deg}; allowed: "
                             "None or (0, 360]")
        if not 0.0 < self.gap_fraction <= 2.0:
            raise ValueError(f"UnwrapConfig.gap_fraction={self.gap_fraction}; allowed: (0, 2]")
        if not self.max_gap_s > 0.0:
            raise ValueError(f"UnwrapConfig.max_gap_s={self.max_gap_s}; allowed: > 0")
        if not self.outlier_k_sigma >= 0.0:
            raise ValueError(f"UnwrapConfig.outlier_k_sigma={self.outlier_k_sigma}; allowed: >= 0")
        if not self.outlier_rad > 0.0:
            raise ValueError(f"UnwrapConfig.outlier_rad={self.outlier_rad}; allowed: > 0")
        if self.pi_ambiguity not in ("auto", "on", "off"):
            raise ValueError(
                f"UnwrapConfig.pi_ambiguity={self.pi_ambiguity!r}; allowed: auto, on, off")
        if not 0.0 < self.pi_band_rad < np.pi / 2 or self.pi_min_events < 1 \
                or not 0.0 <= self.pi_min_fraction <= 1.0:
            raise ValueError("UnwrapConfig: 0 < pi_band_rad < pi/2, pi_min_events >= 1, "
                             "0 <= pi_min_fraction <= 1")
        if self.min_segment_reads < 1 or self.outlier_passes < 0:
            raise ValueError("UnwrapConfig: min_segment_reads >= 1 and outlier_passes >= 0")


BATCH_LAYOUTS = ("padded", "ragged")
#: the known sides of the tags relative to every antenna's height (None: not known)
TAG_SIDES = (None, "below", "above")
#: ``LocateConfig``'s default heading-sector width [deg]: on the real robot's turning routes
#: one phase offset per 30 deg sector raised the joint rows from 18 to 21 of 35 reliable and
#: their coverage from 89 to 96 % (benchmarks/real_data.py); the paper's method has none
TURN_SECTOR_DEG = 30.0


@dataclass(frozen=True)
class BatchConfig:
    """How ``lm_solve`` lays a batch of problems out; the LM step is the same in every
    layout (``relock.lm``), the layout only decides how the sums of an iteration are formed.

    - variable projection (offsets projected out in closed form per trial) for each problem
      with at most ``projection_max_segments`` segments (decided per problem, so a problem's
      iterates do not depend on its batch-mates), on padded blocks by read count. Default 0:
      none. With 4 (the old batch-wide rule's bound) the real logs' per-antenna rows of
      SBV_V antenna 4 land in other minima (mean error 103 -> 112 cm) and the no-floor
      joint ablation loses 4 of 18 reliable tags (``benchmarks/real_data.py``);
    - the others by the general LM (offsets as unknowns, Schur complement) on the ``layout``:
      "padded" blocks by read count (each padded to at most 1 + ``max_waste`` times its reads
      plus ``small_slots`` slots, at most ``max_blocks`` blocks, no problem with more than
      ``padded_max_segments`` segments; otherwise ragged), or "ragged" flat reads.
    """

    projection_max_segments: int = 0
    max_waste: float = 0.3
    layout: Literal["padded", "ragged"] = "padded"
    padded_max_segments: int = 32
    small_slots: int = 16384
    max_blocks: int = 6
    #: variable projection: re-centre the phases on the offsets when one moved this much [rad]
    recentre_rad: float = 5.0

    def __post_init__(self) -> None:
        if self.layout not in BATCH_LAYOUTS:
            raise ValueError(f"BatchConfig.layout={self.layout!r}; allowed: "
                             f"{', '.join(BATCH_LAYOUTS)}")
        if self.projection_max_segments < 0 or self.padded_max_segments < 0 \
                or self.small_slots < 0 or self.max_blocks < 1 or not self.max_waste >= 0 \
                or not self.recentre_rad > 0:
            raise ValueError("BatchConfig: projection_max_segments, padded_max_segments, "
                             "small_slots >= 0, max_blocks >= 1, max_waste >= 0, "
                             "recentre_rad > 0")


@dataclass(frozen=True)
class SolverConfig:
    """Solver parameters (defaults in code)."""

    max_iter: int = 60
    xtol_m: float = 1e-5           # converged when the accepted step is below this [m]
    ftol: float = 1e-10            # ... or the relative cost decrease is below this
    mu0: float = 1e-3              # initial Marquardt damping
    max_step_m: float = 0.5        # longest position step per iteration [m]
    cond_rtol: float = 1e-10       # eig_min / eig_max of the reduced J^T J below: singular
    init_range_m: float = 1.5      # initial point: this far along the mean boresight [m]
    init_min_height_m: float = 0.3 # initial point at least this far from the antenna height
    #: fallback initial point (no closed form): candidates at these elevations relative to
    #: the boresight [deg] and ranges [m], and at these multiples of the phase-curvature
    #: range; the least offset-projected cost on a quarter of the reads wins (a 5 x 8 sweep
    #: measured slower on benchmarks/relock_speed.py: more LM iterations)
    init_elevations_deg: tuple[float, ...] = (0.0,)
    init_ranges_m: tuple[float, ...] = ()
    init_range_factors: tuple[float, ...] = (1.0,)
    #: closed-form initial point: in-plane spread (std, both axes) it needs [m], and the
    #: spread (std) of segment heights above which the height is solved linearly [m]
    linear_min_spread_m: float = 0.01
    linear_min_heights_m: float = 0.1
    horizontal_tol_deg: float = 5.0  # |boresight elevation| below this: horizontal
    horizontal_side: str | None = None  # horizontal boresight: "above"/"below" if known;
    #                                     None: assume "above" and flag "z_side_assumed"
    #: the tags lie "below" (or "above") every antenna's height, whatever the tilts say
    #: (the paper's known half-space; ``locate(tag_side=...)``); None: not known
    tag_side: str | None = None
    outlier_k: float = 5.0         # post-fit trim: |r| > k * robust sigma ...
    outlier_floor_rad: float = 0.05  # ... and > this [rad]
    refine: bool = True            # re-unwrap against the model and trim outliers, re-solve
    cylindrical: bool = True       # LM steps in cylindrical coordinates about the aperture
    batch: BatchConfig = field(default_factory=BatchConfig)
    #: the LM loop: "numba" (``relock.kernels``), "numpy" (the reference, ``relock.lm``) or
    #: "auto" (numba when installed); they agree within floating-point tolerance
    backend: Literal["auto", "numpy", "numba"] = "auto"

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ValueError(f"SolverConfig.backend={self.backend!r}; allowed: "
                             f"{', '.join(BACKENDS)}")
        if self.horizontal_side not in (None, "above", "below"):
            raise ValueError(f"SolverConfig.horizontal_side={self.horizontal_side!r}; "
                             "allowed: None, 'above', 'below'")
        if self.tag_side not in TAG_SIDES:
            raise ValueError(f"SolverConfig.tag_side={self.tag_side!r}; "
                             "allowed: None, 'below', 'above'")
        if self.max_iter < 1 or self.init_range_m <= 0 or not 0 < self.cond_rtol < 1:
            raise ValueError("SolverConfig: max_iter >= 1, init_range_m > 0, 0 < cond_rtol < 1")
        if not self.init_elevations_deg or not self.init_range_factors + self.init_ranges_m:
            raise ValueError("SolverConfig: init_elevations_deg and one of init_range_factors, "
                             "init_ranges_m must not be empty")


@dataclass(frozen=True)
class JointConfig:
    """The joint fit's multi-start (``fuse="joint"``)."""

    start_min_sep_m: float = 0.05  # starts closer than this to an earlier one are dropped [m]
    start_iter: int = 8            # LM iterations spent on each start
    top_seeds: int = 2             # LM from the default start and this many seeds of least cost
    alt_min_sep_m: float = 0.3     # a distinct alternative minimum is this far away [m]
    #: weight each antenna's (height cluster's) reads in the joint fit by the inverse of its
    #: own error level at the joint solution (``relock.joint.reweighted``): "none" (every read
    #: counts the same), "variance" (1 / mean squared residual), "info" (1 / (mean squared
    #: residual x autocorrelation time): smooth residuals carry less information per read).
    #: Measured on the four real logs (``benchmarks/real_data.py``): pooled joint error
    #: 27.4 -> 26.7 cm, SBV_V 26.3 -> 23.9 cm; per segment instead of per antenna: worse
    track_weights: str = "info"
    weight_iter: int = 1           # re-solves, each with weights from the previous solve
    weight_floor_rad: float = 0.05  # rms below this counts as this [rad] (no infinite weight)
    weight_unit: str = "antenna"   # "antenna" (height cluster) or "segment"
    #: the fused row's point: "profile_mean" (where the basin check profiled the row: the
    #: height profile's point at its mean height under the likelihood the residuals alone
    #: support, exact on noise-free reads; the CI about it at least the minimum's;
    #: ``relock.basin``) or "minimum" (the least-squares minimum). Measured on the four real
    #: logs: pooled joint error 26.7 -> 21.5 cm, SBV_V 23.9 -> 22.0 cm, coverage unchanged
    #: (with ``BasinConfig.centre_between_tracks``: 20.9 cm, SBV_V 21.6 cm)
    estimate: str = "profile_mean"

    def __post_init__(self) -> None:
        if self.start_iter < 1 or self.top_seeds < 0 or not self.start_min_sep_m >= 0 \
                or not self.alt_min_sep_m >= 0:
            raise LocateError("JointConfig: start_iter >= 1, top_seeds >= 0, "
                              "start_min_sep_m >= 0, alt_min_sep_m >= 0")
        if self.track_weights not in ("none", "variance", "info"):
            raise LocateError(f"JointConfig.track_weights={self.track_weights!r}; allowed: "
                              "none, variance, info")
        if self.weight_unit not in ("antenna", "segment"):
            raise LocateError(f"JointConfig.weight_unit={self.weight_unit!r}; allowed: "
                              "antenna, segment")
        if self.estimate not in ("profile_mean", "minimum"):
            raise LocateError(f"JointConfig.estimate={self.estimate!r}; allowed: "
                              "profile_mean, minimum")
        if self.weight_iter < 1 or not self.weight_floor_rad > 0:
            raise LocateError("JointConfig: weight_iter >= 1, weight_floor_rad > 0 rad")


@dataclass(frozen=True)
class CalibrationConfig:
    """The error terms of the calibrated CI (``relock.calibration``) besides the residuals'."""

    #: 1-sigma error of the antenna positions common to a whole pass [m]: a 2D lidar particle
    #: filter localises a robot to a few cm, plus a heading error of ~1 deg at ~1 m range
    pose_sigma_m: float = 0.05
    #: 1-sigma antenna height error [m]: a mount constant; floor tilt and mount flex ~1 cm
    height_sigma_m: float = 0.01
    #: wandering horizontal error of the localised antenna path (a Markov process in the
    #: distance travelled): rms [m] and decorrelation length [m] (a lidar particle filter's
    #: error changes as the scan sees different features). It removes the confidence a fit
    #: draws from path wiggles no larger than the localisation error (a "straight" path
    #: with SLAM jitter). It is the robot's error: antennas that read a tag at one time share
    #: it (``relock.calibration_flat``, ``time_s``). 0: off
    shape_sigma_m: float = 0.02
    shape_length_m: float = 0.3
    #: Student-t correction at the effective degrees of freedom, folded into the covariance
    small_sample: bool = True
    #: scale the residuals' sandwich by how much more a tag's tracks (pooled per antenna
    #: height) disagree about its position than their own error model says, when more (the
    #: Birge ratio of the track scores, ``relock.calibration_flat.between_track_ratio``;
    #: flat form only). Off: measured on the lab campaign (fused coverage +1.4 points) and
    #: the real logs, where it widens good fused rows and costs reliable tags
    between_tracks: bool = False
    #: the shift an unknown tag dipole axis's polarisation phase causes (shared by every
    #: antenna that reads the tag, so fusion does not average it down;
    #: ``relock.calibration_flat.polarisation_term``): the axis's prior "tag_plane"
    #: (uniform across the tag's mean arrival direction: a tag facing the antennas) or
    #: "sphere", averaged over ``polarisation_axes`` axes; "off": not counted. Measured
    #: (docs/fidelity.md): lab campaign fused coverage 92.5 -> 94.4 %, real logs' fused
    #: rows kept; "sphere" costs the vertical banner 3 of its 9 reliable fused tags
    polarisation: str = "tag_plane"
    polarisation_axes: int = 12
    #: "profile": the dipole axis a nuisance parameter of the fit instead
    #: (``relock.dipole.profile``: ``polarisation_profile_axes`` axes of the "tag_plane"
    #: prior x both patch senses; the term is the second moment of the shifts of the
    #: candidates the residuals cannot tell from the best one). Off by default: on the real
    #: logs the residuals identify no axis (the set keeps most candidates: the same CIs),
    #: and on the lab campaign fused coverage is 95.1 -> 94.7 % (docs/real-logs.md)
    polarisation_profile_axes: int = 36
    #: ... only for fits whose antenna heights span at least this [m] (0: every fit): the
    #: per-antenna rows' CIs cover >= 98 % without it, and it cost them 21 % of their
    #: reliable rows on the lab campaign
    polarisation_span_m: float = 0.05
    #: the shift tag-to-tag coupling causes (``relock.tag_coupling``): every other estimate
    #: of the call within ``coupling_radius_m`` [m] of a tag re-radiates into it as a matched
    #: minimum-scattering tag of gain ``coupling_gain_dbi`` (0 dBi: a compact label's dipole),
    #: its constant phase unknown, the two tags' dipole axes independent in the tag's plane;
    #: shared by the antennas, so fusion does not average it down. Only fits whose antenna
    #: heights span at least ``coupling_span_m`` [m] get it (the per-antenna rows cover
    #: >= 97 % without it), from at most the ``coupling_neighbours`` nearest (a truncation
    #: for dense item tags; a 2 m x 0.5 m banner of 50 tags is whole). 1 m, the default, as
    #: the simulator's `reader.channel.tag_coupling_radius_m`; 0: off. Measured on the lab
    #: campaign with the simulator's coupling on (docs/fidelity.md): fused coverage
    #: 95.4 -> 95.9 % for 13 of 429 reliable fused tags
    coupling_radius_m: float = 1.0
    coupling_gain_dbi: float = 0.0
    coupling_span_m: float = 0.05
    coupling_neighbours: int = 64

    def __post_init__(self) -> None:
        if self.polarisation not in ("off", "tag_plane", "sphere", "profile"):
            raise LocateError(f"CalibrationConfig.polarisation={self.polarisation!r}; "
                              "allowed: off, tag_plane, sphere, profile")
        if not (np.isfinite(self.polarisation_span_m) and self.polarisation_span_m >= 0):
            raise LocateError(f"CalibrationConfig.polarisation_span_m="
                              f"{self.polarisation_span_m}; allowed: >= 0 m")
        if self.polarisation_axes < 1:
            raise LocateError(f"CalibrationConfig.polarisation_axes="
                              f"{self.polarisation_axes}; allowed: >= 1")
        if self.coupling_neighbours < 1:
            raise LocateError(f"CalibrationConfig.coupling_neighbours="
                              f"{self.coupling_neighbours}; allowed: >= 1")
        if self.polarisation_profile_axes < 1:
            raise LocateError(f"CalibrationConfig.polarisation_profile_axes="
                              f"{self.polarisation_profile_axes}; allowed: >= 1")
        for name in ("pose_sigma_m", "height_sigma_m", "shape_sigma_m", "coupling_radius_m",
                     "coupling_span_m"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise LocateError(f"CalibrationConfig.{name}={v}; allowed: >= 0 m")
        if not (np.isfinite(self.coupling_gain_dbi) and -20.0 <= self.coupling_gain_dbi <= 6.0):
            raise LocateError(f"CalibrationConfig.coupling_gain_dbi={self.coupling_gain_dbi}; "
                              "allowed: -20 .. 6 dBi")
        if not self.shape_length_m > 0:
            raise LocateError(f"CalibrationConfig.shape_length_m={self.shape_length_m}; "
                              "allowed: > 0 m")


@dataclass(frozen=True)
class BasinConfig:
    """The basin check of the calibrated CI (``relock.basin``): before a row is called
    reliable, its cost is profiled over a grid of heights (z fixed, x and y re-solved from
    starts along the range direction); every plausible point whose cost excess is within
    chi-square(1) at 95 % of the residual variance, scaled by the calibrated-to-plain
    variance ratio along its direction, widens the CI to reach it, and a point that fits
    better replaces the estimate (``rounds`` times at most). The same over positions along
    the pass (the horizontal tangent of its aperture), the edge interpolated between grid
    points."""

    enabled: bool = True
    z_step_m: float = 0.1            # height grid step [m] ...
    z_half_m: float = 1.5            # ... over +-this about the estimate [m]
    #: x-y starts at each height: these offsets [m] along the horizontal range direction
    range_offsets_m: tuple[float, ...] = (-2.0, -1.0, -0.5, 0.0, 0.5, 1.0, 2.0)
    #: the along-path profile: the position along the pass's horizontal tangent fixed on a
    #: grid of this step [m] over +-``along_half_m`` [m] (0: off), the rest re-solved from
    #: starts at ``along_offsets_m`` [m] along the range direction (a short pass)
    along_step_m: float = 0.2
    along_half_m: float = 1.0
    along_offsets_m: tuple[float, ...] = (-0.5, 0.0, 0.5)
    max_iter: int = 25               # LM iterations per profile point
    max_reads: int = 300             # profile every m-th read, at most this many a problem
    rounds: int = 2                  # re-solves from a better-fitting point at most
    #: the other rows with a finite CI get a lighter profile (this many z steps apart, from
    #: the estimate's x-y only), so that their CIs hold too (a straight pass's x-y CI
    #: follows the circle its z may lie on); 0: off
    light_step_factor: int = 2
    #: the profile mean's residual likelihood (``relock.basin.residual_covariance``) also
    #: scaled by how much more the antennas' tracks disagree than their own error model says
    #: (the Birge ratio, ``CalibrationConfig.between_tracks``): a residual statistic, 1 (no
    #: scaling) where they agree, so noise-free reads keep the minimum. Measured: real logs'
    #: fused mean 21.5 -> 20.9 cm pooled (SBH_S 16.5 -> 15.5, SBV_V 22.0 -> 21.6), coverage
    #: unchanged; lab campaign fused coverage 95.4 -> 95.2 % (one row)
    centre_between_tracks: bool = True

    def __post_init__(self) -> None:
        if not (self.z_step_m > 0 and self.z_half_m >= 0 and self.max_iter >= 1
                and self.rounds >= 0 and len(self.range_offsets_m) >= 1
                and self.light_step_factor >= 0 and self.max_reads >= 10
                and self.along_step_m > 0 and self.along_half_m >= 0
                and len(self.along_offsets_m) >= 1):
            raise LocateError("BasinConfig: z_step_m > 0, z_half_m >= 0, max_iter >= 1, "
                              "rounds >= 0, range_offsets_m not empty, "
                              "light_step_factor >= 0, max_reads >= 10, along_step_m > 0, "
                              "along_half_m >= 0, along_offsets_m not empty")


@dataclass(frozen=True)
class WrappedConfig:
    """The wrapped-phase path (``relock.wrapped``): tags whose reads lie too far apart to
    unwrap ("sparse_reads", "too_few_reads"), solved by a grid search of the coherent sum
    of their wrapped phases, a descent on the wrapped residuals and a uniqueness test.

    Off by default: exact and covered with true antenna poses (the simulated warehouse:
    130 reliable tags, 97 % covered), but its rows inherit the localisation's error, and
    under the simulated warehouse's SLAM (ATE 37-56 cm) they came out confident and wrong,
    which the calibrated CI's 5 cm pose term cannot cover (``--wrapped`` turns it on)."""

    enabled: bool = False
    step_along_m: float = 0.04       # grid step along the path [m] (the phase's fast axis)
    step_across_m: float = 0.1       # grid step across it and in height [m]
    margin_m: float = 0.3            # the grid reaches this far beyond the reads' ends [m]
    range_m: float = 2.5             # ... this far in front of the antennas [m]
    min_range_m: float = 0.05        # ... from this distance in front of them [m]
    z_margin_m: float = 2.0          # ... and this far above / below them (no prior) [m]
    max_grid_points: int = 150_000   # more: every step scaled up alike
    top_k: int = 12                  # grid maxima refined per tag
    nms_m: float = 0.1               # grid maxima at least this far apart [m]
    same_point_m: float = 0.03       # refined maxima closer than this: one [m]
    max_iter: int = 30               # descent iterations
    #: the best basin is unique when the next one's wrapped cost is higher by this many
    #: residual variances (module docstring of ``relock.wrapped``)
    min_deviance: float = 25.0
    min_reads: int = 12              # a tag needs this many reads in segments of >= 2 ...
    min_dof: int = 6                 # ... and reads - 3 - segments at least this

    def __post_init__(self) -> None:
        if not (self.step_along_m > 0 and self.step_across_m > 0 and self.margin_m >= 0
                and self.range_m > 0 and self.min_range_m >= 0 and self.z_margin_m >= 0
                and self.max_grid_points >= 8 and self.top_k >= 1 and self.nms_m >= 0
                and self.same_point_m > 0 and self.max_iter >= 1 and self.min_deviance >= 0
                and self.min_reads >= 4 and self.min_dof >= 1):
            raise LocateError("WrappedConfig: steps, range_m, same_point_m > 0; margin_m, "
                              "min_range_m, z_margin_m, nms_m, min_deviance >= 0; "
                              "max_grid_points >= 8, top_k, max_iter, min_dof >= 1, "
                              "min_reads >= 4")


@dataclass(frozen=True)
class LocateConfig:
    """Parameters of ``locate`` beyond its keyword arguments (defaults in code)."""

    min_reads: int = 8               # fewer reads for a (tag, antenna): "too_few_reads"
    ci_quantile: str = "normal"      # "normal" (1.96) or "t" (Student t with N-P dof)
    #: one offset per heading sector of ``TURN_SECTOR_DEG`` (the paper's method: none)
    unwrap: UnwrapConfig = field(
        default_factory=lambda: UnwrapConfig(turn_sector_deg=TURN_SECTOR_DEG))
    solver: SolverConfig = field(default_factory=SolverConfig)
    joint_halfspace_span_m: float = 0.05  # joint: apply the tilt half-space rule only when
    #                                       the antennas' heights span less than this [m]
    joint: JointConfig = field(default_factory=JointConfig)
    max_rms_rad: float = 0.6         # lack of fit: rms residual above this [rad] ...
    lack_of_fit_vn: float = 1.0      # ... and the residuals are smooth (von Neumann ratio
    #   below this; ~2 for independent errors): see ``lack_of_fit``
    path_scale_sigma: float = 0.0    # calibrated CI: prior 1-sigma of an unmodelled relative
    #   excess path length (0: free space; ~0.2: tags read through their cartons), see
    #   ``relock.calibration.DEFAULT_PATH_SCALE_SIGMA``
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)  # its other terms
    floor_z_m: float | None = None   # the floor's height [m] when known: estimates below
    #   it are implausible ("below_floor") and the joint fit is bounded by it; None: no floor
    #   (unless ``floor_auto``)
    floor_auto: bool = True          # no floor given: take z = 0 as the floor when every
    #   read's antenna lies above it (a ground robot's world frame, the importer's output)
    tag_z_m: float | None = None     # every tag at this known height [m] (a shelf level, a
    #   banner row): z is fixed there, x and y are solved (a straight pass suffices), ci_z
    #   is 0 and the status "z_given"; None: z is solved
    basin: BasinConfig = field(default_factory=BasinConfig)  # the calibrated CI's basin check
    #: a row whose segments hold fewer reads than this at the median is "sparse_reads" (never
    #: reliable; 0: off): reads farther apart than lambda/4 break a pass into segments of one
    #: or two reads, each giving one phase difference over a few cm that the localisation's
    #: jitter dominates, and such a pair only survives where the recorded step came out short
    #: (a selection that pulls the range in): the simulated SLAM warehouse's confident 1-2 m
    #: errors; the real logs (reads ~1 cm apart) are unaffected
    min_segment_median_reads: int = 3
    arc_ci: bool = True              # calibrated CI of a one-height fit: cover the arc of its
    #   valley about the aperture axis (``relock.reliability.arc_ci``)
    infer_side: bool = True          # calibrated CI, joint fusion: a per-antenna row whose
    #   side of its antenna's height the joint row decides is solved on that side
    prior_range_ci: bool = True      # calibrated CI: where the priors bound z on both
    #   sides (``solver.tag_side`` and the floor), the z half-width reaches no farther than
    #   the farther bound (``relock.reliability.prior_range_ci``)
    beam_half_angle_deg: float = 180.0  # calibrated CI: a fit from one antenna height
    #   whose mirror (about that height) is within this angle of the boresight for most
    #   reads gets a z CI that reaches the mirror, unless the side is given (solver's
    #   horizontal_side). 180: always (the phase cost is symmetric about the aperture plane,
    #   and tags are read from behind the antenna at short range too: a tilt's half-space is
    #   a prior, not a measurement); 90: mirrors in front of the antenna only
    #: rows whose reads lie too far apart to unwrap, solved on the wrapped phase
    #: (``relock.wrapped``; joint fusion with the calibrated CI only)
    wrapped: WrappedConfig = field(default_factory=WrappedConfig)

    def __post_init__(self) -> None:
        if self.ci_quantile not in ("normal", "t"):
            raise LocateError(f"ci_quantile={self.ci_quantile!r}; allowed: normal, t")
        if self.min_reads < 4:
            raise LocateError(f"min_reads={self.min_reads}; allowed: >= 4")
        if not self.max_rms_rad > 0:
            raise LocateError(f"max_rms_rad={self.max_rms_rad}; allowed: > 0 rad")
        if not (np.isfinite(self.path_scale_sigma) and self.path_scale_sigma >= 0):
            raise LocateError(f"path_scale_sigma={self.path_scale_sigma}; allowed: >= 0")
        for name in ("floor_z_m", "tag_z_m"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, (int, float)) and np.isfinite(v)
                                      and abs(v) <= 1e4):
                raise LocateError(f"{name}={v!r}; allowed: None or a finite height in metres")
        if self.tag_z_m is not None and self.floor_z_m is not None \
                and self.tag_z_m < self.floor_z_m:
            raise LocateError(f"tag_z_m={self.tag_z_m} is below floor_z_m={self.floor_z_m}; "
                              "allowed: a tag height at or above the floor")
        if self.min_segment_median_reads < 0:
            raise LocateError(f"min_segment_median_reads={self.min_segment_median_reads}; "
                              "allowed: >= 0")
        if not 0 < self.beam_half_angle_deg <= 180:
            raise LocateError(f"beam_half_angle_deg={self.beam_half_angle_deg}; "
                              "allowed: (0, 180] deg")


CI_METHODS = ("paper", "calibrated")
#: ``locate(method=...)``: "ours" (joint fusion, calibrated CI, heading sectors, the basin
#: check) or "paper" (per-antenna fits, plain CI, k-means fusion, no lack-of-fit test, no
#: floor, no sectors: Sections II-III and V of the paper)
METHODS = ("ours", "paper")


def method_defaults(method: str) -> tuple[str, str]:
    """(fuse, ci_method) of a ``locate`` method."""
    if method not in METHODS:
        raise LocateError(f"method={method!r}; allowed: {', '.join(METHODS)}")
    return ("joint", "calibrated") if method == "ours" else ("kmeans", "paper")


def paper_config(cfg: LocateConfig | None = None) -> LocateConfig:
    """``cfg`` (default ``LocateConfig()``) with what the paper's method does not have
    switched off: heading sectors, the lack-of-fit test, the floor, the tag-height prior,
    the basin check and the wrapped-phase path. The known half-space
    (``solver.tag_side``/``horizontal_side``) stays: the paper assumed it."""
    cfg = cfg or LocateConfig()
    return dataclasses.replace(
        cfg, unwrap=dataclasses.replace(cfg.unwrap, turn_sector_deg=None),
        max_rms_rad=float("inf"), floor_z_m=None, floor_auto=False, tag_z_m=None,
        arc_ci=False, infer_side=False, prior_range_ci=False,
        min_segment_median_reads=0, basin=dataclasses.replace(cfg.basin, enabled=False),
        wrapped=dataclasses.replace(cfg.wrapped, enabled=False))


@dataclass(frozen=True)
class TrackerConfig:
    """Settings of the incremental tracker (``relock.tracker.IncrementalLocator``); the gym
    env's options take their defaults from here.

    Verdict: a tag is reliable when its joint fit's status is reliable, all three CI95
    half-widths are <= ``ci_threshold_m`` and one antenna's reads span ``min_aperture_m``
    horizontally at a fixed heading (within one ``heading_bin_deg`` bin).
    """

    #: reliable: all three CI95 half-widths at most this [m]
    ci_threshold_m: float = 0.5
    #: "calibrated" (honest under correlated residuals) or the paper's plain sigma^2 (J^T J)^-1
    ci_method: Literal["calibrated", "paper"] = "calibrated"
    #: a tag is solved once it has this many reads
    min_reads: int = 12
    #: ... and reliable only once one antenna's reads span this much at a fixed heading [m]
    min_aperture_m: float = 0.3
    #: heading bin of that aperture [deg]
    heading_bin_deg: float = 10.0
    #: 1-sigma position uncertainty of an unsolved tag [m] (its covariance: prior_std_m^2 I)
    prior_std_m: float = 2.0
    #: keep a reliable tag's estimate and stop re-solving it (cheaper; an early verdict sticks)
    freeze_reliable: bool = False
    #: re-solve a solved tag when its reads grew by this fraction since its last solve
    resolve_growth: float = 0.15
    #: a tag without an ok solution is retried (cold, batched) every ``cold_every`` updates
    #: once its reads grew by ``cold_growth``
    cold_growth: float = 0.5
    cold_every: int = 3
    #: solve a tag cold again when its reads grew by this factor since its last cold solve
    refresh_factor: float = 2.0
    #: before a first reliable verdict, re-solve from a cold start (calibrated CI only)
    confirm_cold: bool = True
    #: LM iterations and tolerances per incremental solve
    max_iter: int = 20
    xtol_m: float = 1e-6
    ftol: float = 1e-9
    #: the floor's height [m] (None: no floor), see ``LocateConfig.floor_z_m``
    floor_z_m: float | None = 0.0
    #: calibrated CI: prior 1-sigma of an unmodelled relative excess path length
    path_scale_sigma: float = 0.0
    #: unwrapping: a new offset per heading sector of this width [deg] (None: off), see
    #: ``UnwrapConfig.turn_sector_deg``
    turn_sector_deg: float | None = 30.0
    #: calibrated CI: the tag-to-tag coupling term's radius [m] (0: off), see
    #: ``CalibrationConfig.coupling_radius_m``
    coupling_radius_m: float = CalibrationConfig.coupling_radius_m
    #: compiled kernels or numpy, see ``SolverConfig.backend``
    backend: Literal["auto", "numpy", "numba"] = "auto"

    def __post_init__(self) -> None:
        if not self.ci_threshold_m > 0:
            raise TrackerError(f"ci_threshold_m={self.ci_threshold_m}; allowed: > 0 m")
        if self.ci_method not in CI_METHODS:
            raise TrackerError(f"ci_method={self.ci_method!r}; allowed: calibrated, paper")
        if not self.prior_std_m > 0 or not self.heading_bin_deg > 0 or self.min_reads < 1:
            raise TrackerError("TrackerConfig: prior_std_m > 0, heading_bin_deg > 0, "
                               "min_reads >= 1")
        self.locate_config()   # the nested settings are validated there (LocateError)

    def solver_config(self) -> SolverConfig:
        """The solver settings of the incremental solves."""
        return SolverConfig(max_iter=int(self.max_iter), xtol_m=self.xtol_m, ftol=self.ftol,
                            backend=self.backend)

    def locate_config(self) -> LocateConfig:
        """The ``LocateConfig`` of the tracker's solves (cold and warm). Its joint fit is
        unweighted (``JointConfig.track_weights="none"``): the warm and basin re-solves do
        not re-weight, so the cold ones do not either."""
        return LocateConfig(solver=self.solver_config(),
                            joint=JointConfig(track_weights="none"),
                            floor_z_m=None if self.floor_z_m is None else float(self.floor_z_m),
                            floor_auto=False,
                            path_scale_sigma=float(self.path_scale_sigma),
                            unwrap=UnwrapConfig(turn_sector_deg=self.turn_sector_deg),
                            calibration=CalibrationConfig(
                                coupling_radius_m=float(self.coupling_radius_m)))


def from_dict(cls: type[C], data: dict[str, Any]) -> C:
    """A config of dataclass ``cls`` from a (nested) dict such as ``dataclasses.asdict``
    gives or a TOML table holds: nested configs from nested dicts, tuples from lists;
    fields not given keep their defaults. An unknown key raises ``ValueError``."""
    if not isinstance(data, dict):
        raise ValueError(f"{cls.__name__}: expected a table of settings, got {data!r}")
    # (typeshed's DataclassInstance, the bound C would need, exists only for type checkers)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown setting(s) {', '.join(unknown)}; allowed: "
                         f"{', '.join(fields)}")
    hints = typing.get_type_hints(cls)
    kw: dict[str, Any] = {}
    for name, value in data.items():
        tp = hints[name]
        if dataclasses.is_dataclass(tp) and isinstance(tp, type):
            kw[name] = from_dict(tp, value)
        elif typing.get_origin(tp) is tuple and isinstance(value, list):
            kw[name] = tuple(value)
        else:
            kw[name] = value
    return cls(**kw)
