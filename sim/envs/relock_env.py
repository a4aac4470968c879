"""`RelockEnv`: drive the RFID robot so that as many tags as possible become reliably located.

The loop per step (one decision period of simulated time, default 1 s):
(v, ω) command → robot motion (`sim.envs.motion`) → reader inventory along the true antenna
poses, the reads with antenna poses from the robot's *estimated* track (`sim.envs.sensing`) →
incremental Phase ReLock (`sim.envs.tracker`, batched every `solve_period_s`, default 2 s,
and at the last step) → reward from the progress in reliability (`sim.envs.reward`) →
observation (`sim.envs.observation`). The static scene is built once (`sim.envs.scene`);
every option and its default is in `sim.envs.config.EnvConfig`.

Reliability is honest by default: a tag is reliable when its joint (all antennas) fit is ok,
all three half-widths of its *calibrated* CI95 (`relock.calibration`, the testbed's "ours")
are ≤ `ci_threshold_m`, and its reads span `min_aperture_m` of one antenna's aperture driven
at a fixed heading; `reliable_coverage()` and `reliable_errors_m()` check the verdicts
against the truth.

Fidelity:
- ``fast``: ideal differential-drive kinematics (exact unicycle arcs, no physics), estimator
  poses from ground truth or wheel odometry (``pose_source``), line-of-sight radio channel
  with a coarser visibility refresh (``fast_reflections``, ``fast_visibility_step_m``).
- ``full``: MuJoCo physics with the wheel actuators, wheel odometry, 3D lidar scans fused by
  the lidar odometry of `slam` (KISS-ICP) for the estimator's poses, the scenario's radio.

Spaces (all bounded):
- action ``Box(-1, 1, (2,))``: v = max_speed·(a₀ + 1)/2 ∈ [0, max_speed] [m/s] (a₀ = −1 stops),
  ω = max_turn·a₁ [rad/s] (positive = left).
- observation ``Box(-1, 1, (6 + B + 3·S + 3,), float32)`` (65 by default), layout in
  `RelockEnv.obs_layout`; see `sim.envs.observation`.

Reward: `sim.envs.config.RewardWeights`; `step`'s info carries its five signed terms
(`sim.envs.reward.REWARD_KEYS`), which sum to the reward. Termination: a collision, or every
tag of the scenario reliable; truncation: the time budget.

Info (reset and step; [privileged] = ground truth a real robot does not know, for evaluation
and debugging, not for a policy's input):
- ``t_s`` elapsed simulated time [s];
- ``pose_est`` (3,) the estimated planar pose (x [m], y [m], yaw [rad]), what the robot knows;
- ``pose_gt`` (3,) [privileged] the true planar pose;
- ``distance_m`` [privileged] distance driven this episode along the true track [m];
- ``n_tags`` tags of the inventory list; ``n_heard`` tags read at least once; ``n_reliable``
  tags the estimator now calls reliable; ``newly_reliable`` tags that became reliable this
  step (0 at reset); ``reads_total`` reads reported this episode;
- ``collided`` the footprint hit a solid this step (a bumper would tell);
- step only: ``reward_reliable``, ``reward_logdet``, ``reward_time``, ``reward_energy``,
  ``reward_collision``, the reward's terms (`sim.envs.reward.REWARD_KEYS`), which sum to it.
Ground truth beyond ``pose_gt`` (true tag positions, the tracker's errors) is reached through
the env's methods (`truth_pos_m`, `reliable_errors_m`, `reliable_coverage`), never the info.

Rendering: ``render_mode="rgb_array"`` gives a top-down frame (H, W, 3) uint8 per call
(`sim.envs.render`: obstacles, tags by state, CI ellipses, the path, the robot);
``metadata["render_fps"]`` (10) is the video rate `gymnasium.wrappers.RecordVideo` uses, one
frame per step.

Vectorised: `gymnasium.make_vec(ID, num_envs=N, vectorization_mode="vector_entry_point")`
gives `sim.envs.vector.RelockVectorEnv`, N robots stepped together by the same core
(`sim.envs.core.EnvCore`; this env is its one-robot case), robot i equal to this env seeded
with seed + i.

Errors: every bad input is one `EnvError` (a ValueError, one line) — an option (validated by
`EnvConfig`, finite floats only), a scenario, a start pose that is not finite or not inside the
room by the footprint radius, an action that is not two finite numbers (finite values outside
[-1, 1] are clipped), `reset` options (it takes none: a non-empty dict is refused, never
ignored) or seed, a render mode other than None or "rgb_array", and `step` before `reset` or
after the episode ended (terminated or truncated) until the next `reset`.

Version history (ids `relock/Lab-vN`, `relock/Warehouse-vN`, `relock/Procgen-vN`; v1 to v4
are registered; v0 is not):
- v4: v3's reward and port switching, and the reader's channel as the scenario sets it:
  tag-to-tag coupling on (`scenarios.ReaderConfig.channel.tag_coupling_radius_m`, 1 m, and
  the tracker's matching CI term, `relock.CalibrationConfig.coupling_radius_m`:
  docs/fidelity.md), so the phases, estimates and observations differ from v3's; v1 to v3
  pin the radius to 0 and play the episodes they played. `relock/Procgen-v4` also plays
  other layouts, those of generator v2 (`scenarios.procgen.PRESETS[2]`, scenario names
  "procgen:v2:N"): the start lane is drawn across the aisle, from 0.55 m off the tagged
  face (on the antennas' side) up to 0.5 m short of the far side, instead of 0.55–1.4 m,
  so straight is no longer the best route by construction (docs/policies.md,
  "Procgen-v4"). Procgen-v1..v3 keep generator v1's layouts (`scenarios.procgen.
  PRESETS[1]`, "procgen:N").
- v3: v2's reward, and the reader as the scenario sets it: since the scenarios' readers
  switch antenna port at the end of each inventory round (`scenarios.ReaderConfig.
  port_switch` "round_end", as the real robot's reader does: docs/fidelity.md), each port
  is visited for one inventory round (milliseconds) instead of a fixed 0.25 s in a 1 s
  cycle, so the reads, estimates and observations differ from v2's. v1 and v2 pin
  `port_switch="dwell"` and play the episodes they played before (the bare `RelockEnv()`
  takes the scenario's reader, as v4).
- v2: the reward's default weights (`sim.envs.config.REWARD_WEIGHTS`, option
  `reward_version=2`); the episodes (motion, reads, estimates, observations, termination)
  are v1's. A reliable tag pays 1 and a collision costs 25 as in v1, the log-det term
  weighs 0.05 (v1: 1) and energy 0 (v1: 0.005): under v1's weights the log-det term made
  most of a return, and the routes that weave (S, lawnmower) out-scored those that make more
  tags reliable (straight, V). `relock/Procgen-v1` / `-v2` first appeared with v1 / v2 of
  this history (`scenarios.procgen` v1 layouts in both). The bare `RelockEnv()` keeps v1's
  weights. `relock/Lab-v1` and `-v2` keep the tilted antennas (+30/+15/−15/−30°) `single_v`
  had when they shipped (option `antenna_tilts_deg`, `sim.envs.LAB_V1_TILTS_DEG`); the
  scenario's antennas, and so the bare `RelockEnv()`'s, are level now, as the real robot's.
- v1: the v0 ids' episodes changed, so the ids were bumped (v1's episodes are v0's as of
  the bump, within 1e-9):
  - the estimator re-solves in one batch every `solve_period_s` (2 s) and at the last step,
    not after every step;
  - a reliable verdict needs `min_aperture_m` (0.3 m) of one antenna's aperture driven at a
    fixed heading (turning in place no longer gives one), and a first verdict is confirmed
    from a cold start;
  - each antenna track gets a new phase offset when the antenna turns into another 30°
    sector (`turn_sector_deg`);
  - Warehouse: the calibrated CI carries the packaged-tag path-scale prior (0.2);
  - fast fidelity: the reader refreshes the powered tags every 0.25 s
    (`fast_visibility_update_s`); full fidelity: lidar odometry at 1 Hz
    (`slam_scan_rate_hz`), a new episode no longer starts from the previous one's last scan,
    and a wheel-odometry motion prior longer than the wheels allow stops with `EnvError`;
  - options `start_jitter_m`, `start_jitter_deg` (reset noise, off by default);
  - every bad input is one `EnvError`, and `step` after the episode's end is refused;
  - `step`'s info carries the reward's terms; the options `known_tags` and `min_heard`
    (no users) are gone; the bare `RelockEnv()` has the ids' robot settings (0.03 m/s,
    0.3 rad/s, 180 s; it had 0.1 m/s, 0.5 rad/s, 60 s).
- v0: four antennas fused jointly, calibrated CI, 0.03 m/s, 0.3 rad/s, a 180 s budget.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from pydantic import ValidationError

from scenarios import Scenario
from scenarios.reader import ReaderConfig
from sim.envs.config import EnvConfig
from sim.envs.core import EnvCore, commands
from sim.envs.errors import EnvError, options_error
from sim.envs.geometry import Footprint
from sim.envs.motion import Motion
from sim.envs.observation import Observer
from sim.envs.reward import REWARD_KEYS, Reward
from sim.envs.scene import EnvScene, prepare_scenario
from sim.envs.sensing import ReadFeed
from sim.envs.tracker import ReliabilityTracker
from sim.radio.reader import Reader
from sim.world import World

__all__ = ["EnvError", "RelockEnv", "as_relock_env", "prepare_scenario"]

ObsType = np.ndarray
InfoType = dict[str, Any]
#: render modes and the video rate (frames per second, one frame per step)
RENDER_MODES = ["rgb_array"]
RENDER_FPS = 10


def env_config(config: EnvConfig | None, options: dict[str, Any], who: str) -> EnvConfig:
    """The `EnvConfig` of a constructor's `config` and keyword options (EnvError if bad)."""
    if config is not None and not isinstance(config, EnvConfig):
        raise EnvError(f"{who} config {type(config).__name__}: expected an EnvConfig "
                       "or None (options go as keywords)")
    base = config.model_dump() if config is not None else {}
    try:
        return EnvConfig(**{**base, **options})
    except ValidationError as exc:
        raise options_error(exc) from None


def check_render_mode(render_mode: str | None, who: str) -> None:
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise EnvError(f"render_mode={render_mode!r}: {who} renders {RENDER_MODES} or None")


def check_seed(seed: Any) -> None:
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int | np.integer)
                             or seed < 0):
        raise EnvError(f"reset(seed={seed!r}): expected None or an integer >= 0")


class RelockEnv(gym.Env[np.ndarray, np.ndarray]):
    """Gymnasium environment of the RFID inventory robot (see the module docstring).

    Construct with an `EnvConfig` or its fields as keywords, e.g.
    ``RelockEnv(scenario="warehouse", fidelity="full", time_budget_s=120,
    reward={"collision": 10.0})``; unset options are `EnvConfig`'s defaults, as in every
    registered id.
    """

    metadata: dict[str, Any] = {"render_modes": RENDER_MODES, "render_fps": RENDER_FPS}

    def __init__(self, config: EnvConfig | None = None, render_mode: str | None = None,
                 **options: Any) -> None:
        self.cfg = env_config(config, options, "RelockEnv")
        check_render_mode(render_mode, "RelockEnv")
        self.render_mode = render_mode
        self.core = EnvCore(self.cfg, 1)
        self.observation_space = self.core.observer.space
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._renderer: Any = None
        self._rows = np.zeros(1, np.int64)

    # ------------------------------------------------------------------ the parts
    @property
    def scene(self) -> EnvScene:
        return self.core.scene

    @property
    def motion(self) -> Motion:
        return self.core.motion

    @property
    def observer(self) -> Observer:
        return self.core.observer

    @property
    def reward_fn(self) -> Reward:
        return self.core.reward_fn

    @property
    def tracker(self) -> ReliabilityTracker:
        """The estimator's state (`sim.envs.tracker.ReliabilityTracker`, one group)."""
        return self.core.tracker

    @property
    def feed(self) -> ReadFeed:
        return self.core.feed

    @property
    def t_s(self) -> float:
        """Elapsed simulated time of the episode [s]."""
        return float(self.core.t_s[0])

    @property
    def collisions(self) -> int:
        """Collisions this episode."""
        return int(self.core.collisions[0])

    # ------------------------------------------------------------------ the scene
    @property
    def scenario(self) -> Scenario:
        """The env's scenario (`scenarios.Scenario`, cropped, antennas chosen)."""
        return self.scene.scenario

    @property
    def world(self) -> World:
        """The MuJoCo world (`sim.world.World`)."""
        return self.scene.world

    @property
    def tag_ids(self) -> list[str]:
        return self.scene.tag_ids

    @property
    def antenna_ids(self) -> list[str]:
        return self.scene.antenna_ids

    @property
    def truth_pos_m(self) -> np.ndarray:
        """(T, 3) true tag positions [m]."""
        return self.scene.truth_pos_m

    @property
    def footprint(self) -> Footprint:
        """The collision test (`sim.envs.geometry.Footprint`)."""
        return self.scene.footprint

    @property
    def pose0(self) -> np.ndarray:
        """The start pose (3,) without reset noise."""
        return self.scene.pose0

    @property
    def room_m(self) -> np.ndarray:
        """(2,) room size [m] (x, y)."""
        return self.scene.room_m

    @property
    def reader_cfg(self) -> ReaderConfig:
        """The reader's settings (`scenarios.reader.ReaderConfig`; fast: its coarser channel)."""
        return self.scene.reader_cfg

    @property
    def path_scale_sigma(self) -> float:
        """The calibrated CI's path-scale prior (the option, else the scenario's)."""
        return self.scene.path_scale_sigma

    @property
    def obs_layout(self) -> dict[str, slice]:
        """Slices of the observation: pose, command, lidar, sectors, global."""
        return self.observer.layout

    def mount_poses(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(pos (K, A, 3), R_world_antenna (K, A, 3, 3)) of the antennas at planar base
        poses p (K, 3) (x [m], y [m], yaw [rad])."""
        return self.scene.mounts.poses(p)

    def command(self, action: Any) -> tuple[float, float]:
        """(v [m/s], ω [rad/s]) of a normalised action (EnvError unless 2 finite numbers)."""
        a0, a1 = commands(self.cfg, action, 1)[0].tolist()
        return (self.cfg.max_speed_mps * (a0 + 1.0) / 2.0, self.cfg.max_turn_rad_s * a1)

    # ------------------------------------------------------------------ the episode
    @property
    def distance_m(self) -> float:
        """Distance driven this episode [m]."""
        return float(self.motion.distance_m[0])

    @property
    def reads_total(self) -> int:
        """Reads reported this episode."""
        return int(self.feed.reads_total[0])

    @property
    def reader(self) -> Reader:
        """This episode's reader (`sim.radio.reader.Reader`)."""
        return self.feed.reader(0)

    def pose_estimate(self) -> np.ndarray:
        """Current estimated planar pose (3,)."""
        return self.motion.est.last()[0]

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[ObsType, InfoType]:
        check_seed(seed)
        if options:  # RelockEnv.reset takes no options: refuse rather than ignore them
            if not isinstance(options, dict):
                raise EnvError(f"reset(options={options!r}): expected a dict or None")
            raise EnvError(f"reset(options=...): unknown option(s) {sorted(map(str, options))}; "
                           "RelockEnv.reset takes none (set options at construction)")
        super().reset(seed=seed)
        self.core.reset(self._rows, [self.np_random])
        return self.core.observe()[0], self._info(self.core.info())

    def step(self, action: Any) -> tuple[ObsType, float, bool, bool, InfoType]:
        core = self.core
        if not core.started[0]:
            raise EnvError("step() before reset(): call reset() first")
        if core.ended[0]:
            raise EnvError(f"step() after the episode ended ({core.ended[0]} at t = "
                           f"{self.t_s:g} s): call reset() first")
        res = core.step(self._rows, commands(self.cfg, action, 1))
        info = self._info(core.info(res.newly, res.collided))
        info.update({k: float(v) for k, v in zip(REWARD_KEYS, res.terms[0].tolist())})
        return core.observe()[0], float(res.reward[0]), bool(res.terminated[0]), \
            bool(res.truncated[0]), info

    @staticmethod
    def _info(rows: dict[str, np.ndarray]) -> InfoType:
        """Robot 0's entries of `EnvCore.info` as Python numbers (poses as arrays)."""
        out: InfoType = {}
        for k, v in rows.items():
            x = v[0]
            out[k] = x.copy() if isinstance(x, np.ndarray) else x.item()
        return out

    def render(self) -> np.ndarray | None:  # type: ignore[override]
        """A top-down frame (H, W, 3) uint8 with render_mode "rgb_array", else None."""
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            from sim.envs.render import TopDown

            self._renderer = TopDown(self.core)
        return self._renderer.frame(0)

    # ------------------------------------------------------------------ evaluation
    def reliable_coverage(self) -> tuple[int, int]:
        """(covered, reliable): reliable tags whose true position lies inside their CI95 box
        on all three axes, and the number of reliable tags."""
        tr = self.tracker
        err = np.abs(tr.pos_m - self.truth_pos_m)[tr.reliable]
        return int(np.all(err <= tr.ci_m[tr.reliable], axis=1).sum()), int(tr.reliable.sum())

    def reliable_errors_m(self) -> np.ndarray:
        """3D errors [m] of the tags currently reliable, against the world's true positions."""
        tr = self.tracker
        e = np.linalg.norm(tr.pos_m - self.truth_pos_m, axis=1)
        return e[tr.reliable]


def as_relock_env(env: gym.Env[Any, Any]) -> RelockEnv:
    """The `RelockEnv` under `env`'s wrappers (TypeError if there is none)."""
    u = env.unwrapped
    if not isinstance(u, RelockEnv):
        raise TypeError(f"{type(u).__name__}: expected a RelockEnv (possibly wrapped)")
    return u
