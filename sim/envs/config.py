"""Every option of `RelockEnv` and its one default (frozen, validated).

`EnvConfig()` is what the bare `RelockEnv()` runs, and what every registered id runs too:
an id (`sim.envs.ENV_SPECS`) sets only its scene (`SCENE_FIELDS`: scenario, start pose,
crop, antenna tilts), from v2 its version's reward (`reward_version`), and in v1 and v2 the
fixed port dwells (`port_switch`) and no tag coupling (`tag_coupling_radius_m`) that keep
their episodes, so the robot, estimator, reward
and observation settings have this one source.

Reward weights by env version (`REWARD_WEIGHTS`; `reward_version` picks the defaults a
`reward` option is completed from, so ``reward={"collision": 50}`` on a v2 id keeps v2's
other weights):
- v1 (`RewardWeights()`, the bare env's): a reliable tag 1, the log-det term 1, collision
  25. The log-det term is most of a return (~18 of straight's ~21 on procgen layouts), and
  weaving routes, which make fewer tags reliable, score highest.
- v2: a reliable tag 1, the log-det term 0.05 (shaping only), collision 25 (five to six
  episodes' reliable tags on procgen layouts), time 0.01/s, energy 0 (driving is how tags
  get read; v1's 0.005 made a full-speed episode cost ~0.9 tag). Chosen on 14 procgen
  training layouts so that the scripted routes' returns order as their reliable tags
  (`benchmarks/reward_versions.py`; `docs/policies.md`, "Round 3: reward v2").
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from relock import TrackerConfig

#: the estimator's defaults: the env's tracker options below start from relock's (one source)
_TRACKER = TrackerConfig()
Pos = Annotated[float, Field(gt=0)]
NonNeg = Annotated[float, Field(ge=0)]


class _Model(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)  # finite floats


#: the options that make a registered id's scene; every other option keeps its default here
SCENE_FIELDS = ("scenario", "start_pose", "crop_x_m", "crop_y_m", "antenna_tilts_deg")


class RewardWeights(_Model):
    """r = newly_reliable·Δn + logdet·Δu − time·dt − energy·(v̂² + ω̂²)·dt − collision·[hit].

    Δn: change of the number of reliable tags this step (negative when a tag loses its
    verdict after more reads); Δu: decrease of the summed per-tag
    log-det uncertainty (each tag in [0, 1], 1 = prior, 0 = at the floor or reliable);
    v̂, ω̂ the normalised commands; dt [s] the decision period. `step`'s info carries the
    five signed terms (`sim.envs.reward.REWARD_KEYS`: reward_reliable, reward_logdet,
    reward_time, reward_energy, reward_collision); they sum to the reward.
    """

    newly_reliable: NonNeg = 1.0
    logdet: NonNeg = 1.0
    time: NonNeg = 0.01
    energy: NonNeg = 0.005
    collision: NonNeg = 25.0


#: the env versions' reward weights (see the module docstring); v1's are `RewardWeights()`
REWARD_WEIGHTS: dict[int, RewardWeights] = {
    1: RewardWeights(),
    2: RewardWeights(newly_reliable=1.0, logdet=0.05, time=0.01, energy=0.0, collision=25.0),
}


class EnvConfig(_Model):
    """Options of `RelockEnv` (see its docstring)."""

    scenario: str = "single_v"
    fidelity: Literal["fast", "full"] = "fast"
    #: fast fidelity only: poses the estimator sees ("gt" or wheel "odometry").
    pose_source: Literal["gt", "odometry"] = "gt"
    #: start pose (x [m], y [m], yaw [deg]); None: the scenario route's start, facing along it.
    start_pose: tuple[float, float, float] | None = None
    #: reset noise: each episode starts within ±start_jitter_m [m] along and across the start
    #: heading and ±start_jitter_deg of it (drawn from the env's seeded generator, clear of
    #: obstacles); 0: the start pose exactly.
    start_jitter_m: Annotated[float, Field(ge=0, le=2)] = 0.0
    start_jitter_deg: Annotated[float, Field(ge=0, le=45)] = 0.0
    #: the env version whose reward weights (`REWARD_WEIGHTS`) complete the `reward` option
    reward_version: Literal[1, 2] = 1
    time_budget_s: Pos = 180.0
    decision_period_s: Annotated[float, Field(gt=0, le=10)] = 1.0
    #: at 0.03 m/s a tag's consecutive reads stay within λ/4 of each other (the phase unwraps)
    max_speed_mps: Annotated[float, Field(gt=0, le=2)] = 0.03
    max_turn_rad_s: Annotated[float, Field(gt=0, le=3)] = 0.3
    ci_threshold_m: Pos = _TRACKER.ci_threshold_m
    #: CI of the reliability verdict: "calibrated" (honest under correlated residuals, the
    #: testbed's "ours") or the paper's plain σ²(JᵀJ)⁻¹ ("paper", over-confident).
    ci_method: Literal["calibrated", "paper"] = _TRACKER.ci_method
    #: a tag is reliable only once its reads' antenna positions span this much horizontally [m]
    min_aperture_m: NonNeg = _TRACKER.min_aperture_m
    #: calibrated CI: prior 1-sigma of an unmodelled relative excess path length (0: free
    #: space); None: the scenario's (`scenarios.packaged_path_scale_sigma`: tags on boxes are
    #: partly read through their cartons, `relock.calibration.PACKAGED_PATH_SCALE_SIGMA`).
    path_scale_sigma: NonNeg | None = None
    #: unwrapping: a new segment (offset) when an antenna has turned into another sector of
    #: this width [deg] about its track's first heading (turning round rotates the
    #: polarisation phase: +-15 deg keeps its change within ~0.26 rad at a 30 deg tilt); None:
    #: off (`relock.unwrap.UnwrapConfig.turn_sector_deg`).
    turn_sector_deg: Annotated[float, Field(gt=0, le=360)] | None = _TRACKER.turn_sector_deg
    min_reads: Annotated[int, Field(ge=8)] = _TRACKER.min_reads
    #: the estimator re-solves (batched) at most once per this much simulated time [s], and
    #: at the episode's last step; between solves the reward's reliability terms wait.
    solve_period_s: Annotated[float, Field(gt=0, le=30)] = 2.0
    #: re-solve a tag only when its reads grew by this fraction since its last solve.
    resolve_growth: NonNeg = _TRACKER.resolve_growth
    #: a tag without an ok solution is retried (cold, batched with the others) every
    #: `cold_every` steps once its reads grew by `cold_growth`.
    cold_every: Annotated[int, Field(ge=1)] = _TRACKER.cold_every
    cold_growth: NonNeg = _TRACKER.cold_growth
    #: LM iterations per incremental solve.
    solver_max_iter: Annotated[int, Field(ge=1, le=200)] = _TRACKER.max_iter
    prior_std_m: Pos = _TRACKER.prior_std_m
    #: keep a reliable tag's estimate and stop re-solving it (cheaper; an early verdict sticks)
    freeze_reliable: bool = _TRACKER.freeze_reliable
    #: reward weights; a partial dict is completed from `REWARD_WEIGHTS[reward_version]`
    reward: RewardWeights = RewardWeights()
    #: observation: lidar beams (planar, evenly spaced over 360°), reliability sectors.
    lidar_beams: Annotated[int, Field(ge=4, le=360)] = 32
    lidar_max_range_m: Pos = 8.0
    sectors: Annotated[int, Field(ge=1, le=36)] = 8
    sector_range_m: Pos = 5.0
    #: antennas used (None: all of the scenario's); e.g. ["2"] for the paper's single antenna.
    antennas: tuple[str, ...] | None = None
    #: boresight tilt [deg, + up] per antenna id, in place of the scenario's (ids not named
    #: keep theirs; None: the scenario's): how `relock/Lab-v1` and `-v2` keep the tilted
    #: antennas `single_v` had when they shipped (`sim.envs.LAB_V1_TILTS_DEG`).
    antenna_tilts_deg: dict[str, Annotated[float, Field(ge=-90, le=90)]] | None = None
    #: fast fidelity radio: line of sight only and a coarser visibility refresh [m].
    fast_reflections: bool = False
    fast_visibility_step_m: Annotated[float, Field(ge=0, le=1)] = 0.2
    #: fast fidelity: the reader re-evaluates which tags are powered at most this often [s]
    #: (and at every antenna switch); the scenario's is 0.1 s. At the env's speeds the
    #: antennas move < 1 cm in 0.25 s, well inside the 5 cm power refresh step.
    fast_visibility_update_s: Annotated[float, Field(gt=0, le=5)] = 0.25
    #: when the reader moves to its next antenna port (`scenarios.ReaderConfig.port_switch`:
    #: "dwell" or "round_end"); None: the scenario's (round_end unless it says otherwise).
    #: The v1 and v2 ids set "dwell", the port timing they were registered with.
    port_switch: Literal["dwell", "round_end"] | None = None
    #: tag-to-tag coupling radius of the reader's channel [m]
    #: (`scenarios.ReaderConfig.channel.tag_coupling_radius_m`); None: the scenario's (1 m
    #: unless it says otherwise); the tracker's coupling term takes the same radius (None:
    #: relock's, 1 m). The v1 and v2 ids set 0, as when they were registered.
    tag_coupling_radius_m: Annotated[float, Field(ge=0, le=2)] | None = None
    #: keep only the scenario's racks whose centre x lies in [crop_x_m[0], crop_x_m[1]] and
    #: y in crop_y_m (None: keep all) — a smaller, faster slice of a large warehouse.
    crop_x_m: tuple[float, float] | None = None
    crop_y_m: tuple[float, float] | None = None
    #: full fidelity: lidar scans per second fed to the lidar odometry (KISS-ICP).
    #: (1 Hz: the robot moves ≤ 3 cm between scans at the envs' speeds)
    slam_scan_rate_hz: Annotated[float, Field(gt=0, le=20)] = 1.0
    #: planar pose sampling of the motion within a step [Hz].
    track_rate_hz: Annotated[float, Field(gt=0, le=1000)] = 20.0

    @model_validator(mode="before")
    @classmethod
    def _version_reward(cls, data: Any) -> Any:
        """Complete a `reward` dict (or none) from the weights of `reward_version`."""
        if not isinstance(data, dict):
            return data
        base = REWARD_WEIGHTS.get(data.get("reward_version", 1))  # type: ignore[call-overload]
        given = data.get("reward")
        if base is None or not (given is None or isinstance(given, dict)):
            return data  # a bad version, or a RewardWeights: the fields' own validation
        return {**data, "reward": {**base.model_dump(), **(given or {})}}

    def tracker_config(self, path_scale_sigma: float) -> TrackerConfig:
        """The estimator settings of the env's tracker (`relock.TrackerConfig`), with the
        calibrated CI's path-scale prior resolved (`path_scale_sigma`, the option or the
        scenario's); the floor is the world's z = 0."""
        return TrackerConfig(
            ci_threshold_m=self.ci_threshold_m, ci_method=self.ci_method,
            min_reads=self.min_reads, min_aperture_m=self.min_aperture_m,
            prior_std_m=self.prior_std_m, freeze_reliable=self.freeze_reliable,
            resolve_growth=self.resolve_growth, cold_growth=self.cold_growth,
            cold_every=self.cold_every, max_iter=self.solver_max_iter, floor_z_m=0.0,
            path_scale_sigma=float(path_scale_sigma), turn_sector_deg=self.turn_sector_deg,
            coupling_radius_m=(_TRACKER.coupling_radius_m if self.tag_coupling_radius_m is None
                               else float(self.tag_coupling_radius_m)))
