"""Lane actions: route choices one level above steering, for learned policies.

A lane action names a lane along the left row's face, and the face follower
(`sim.policies.scripted.FaceFollow`, from the observation's lidar and the pose estimate)
steers the robot into it and along it at full speed, stopping for anything ahead:

- ``face0.15`` / ``face0.40`` / ``face0.80``: the lane with that clearance [m] between the
  footprint and the nearest solid seen on the left (`FaceFollow`'s is 0.40);
- ``hold``: keep the present lateral offset (drive parallel to the start heading);
- ``to0.15`` / ``to0.40`` / ``to0.80``: ease the lane's clearance towards that value at
  `LANE_EASE_M_S`, for policies that decide every env step (0.05 s): a lane then moves as
  far per decision as the robot can follow, so that a new choice each step never asks for
  a turn in place, and a random policy wanders about the middle lane instead of spinning.

- ``lane`` (alone, a `Box(-1, 1, (1,))` action): the continuous form of the eased lanes,
  the clearance it eases towards spanning `LANE_SPAN_M` from -1 to 1 (0: 0.475 m, close to
  `FaceFollow`'s lane), for Gaussian policies that decide every env step.

A policy that picks one of these every few seconds chooses standoffs and lane changes (a
weave towards and away from the face is two of them in turn), which the steering primitives
(`sim.envs.primitives`) reach only through long chains of small arcs. `LaneSteer` is one
robot's follower; `LaneActions` the gymnasium wrapper over a single env; the native vector
env's PPO adapter (`sim.policies.sb3_vec.NativeVecEnv`) keeps one `LaneSteer` per robot.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from sim.policies.scripted import FaceFollow

#: lane action → the face follower's clearance [m] (None: hold the present offset); the
#: ``to`` lanes ease towards theirs (`EASED`)
LANES: dict[str, float | None] = {"hold": None, "face0.15": 0.15, "face0.40": 0.40,
                                  "face0.80": 0.80, "to0.15": 0.15, "to0.40": 0.40,
                                  "to0.80": 0.80}
#: the lane actions whose clearance eases towards the named one
EASED: frozenset[str] = frozenset({"to0.15", "to0.40", "to0.80"})
#: how fast an eased lane's clearance moves [m/s]: the robot's lateral speed at full speed
#: (`EnvConfig.max_speed_mps`, 0.03 m/s) about 20° off the axis, the largest heading change
#: `FaceFollow` makes without stopping to turn in place
LANE_EASE_M_S = 0.01
#: the clearance [m] an episode's eased lanes start from (`FaceFollow`'s default)
START_CLEARANCE_M = 0.40
#: the continuous lane action's name (`lane_target_m`); it is a set's only action
CONTINUOUS_LANE = "lane"
#: the clearances [m] the continuous lane action -1 and 1 name (the discrete lanes' span)
LANE_SPAN_M = (0.15, 0.80)


def lane_target_m(action: float) -> float:
    """The clearance [m] a continuous lane action names: `action` clipped to [-1, 1], mapped
    linearly onto `LANE_SPAN_M`."""
    lo, hi = LANE_SPAN_M
    return lo + 0.5 * (float(np.clip(action, -1.0, 1.0)) + 1.0) * (hi - lo)


def check_lanes(names: Sequence[str]) -> tuple[str, ...]:
    """`names` as a tuple if every one is a lane action (ValueError naming the allowed)."""
    out = tuple(names)
    bad = [n for n in out if n not in LANES and n != CONTINUOUS_LANE]
    if bad or not out or (CONTINUOUS_LANE in out and len(out) > 1):
        raise ValueError(f"lane actions {list(out)}: allowed {', '.join(LANES)}, or "
                         f"{CONTINUOUS_LANE!r} alone (the continuous lane)")
    return out


def is_lane_set(names: Sequence[str]) -> bool:
    """Whether `names` are lane actions (all of them: a set mixing lanes with steering
    primitives is refused by `check_lanes`)."""
    return any(n in LANES or n == CONTINUOUS_LANE for n in names)


def is_continuous_lane(names: Sequence[str] | None) -> bool:
    """Whether `names` is the continuous lane action (a Box action, not Discrete)."""
    return names is not None and tuple(names) == (CONTINUOUS_LANE,)


class LaneSteer:
    """One robot's lane actions: a `FaceFollow` whose clearance each step's action sets.

    `configure` with the env's settings (or `reset` from a single env), `start` with each
    episode's first pose estimate, then `command(name, obs, pose_est)` every env step (the
    follower maps the face from every step's lidar, whichever lane is chosen).
    """

    def __init__(self) -> None:
        self.follower = FaceFollow()

    def configure(self, decision_period_s: float, max_turn_rad_s: float,
                  lidar_max_range_m: float, lidar: slice, footprint_radius_m: float) -> None:
        """`FaceFollow.configure`'s settings."""
        self.follower.configure(decision_period_s, max_turn_rad_s, lidar_max_range_m, lidar,
                                footprint_radius_m)
        self._ease_m = LANE_EASE_M_S * float(decision_period_s)

    def start(self, pose_est: np.ndarray) -> None:
        """A new episode from its first pose estimate (3,) [m, m, rad]."""
        self.follower.start(pose_est)
        self.follower.clearance_m = START_CLEARANCE_M

    def command(self, name: str, obs: np.ndarray, pose_est: np.ndarray) -> np.ndarray:
        """(2,) float32 normalised (v, ω) of one env step in lane `name` (`LANES`)."""
        clearance = LANES[name]
        if name in EASED and clearance is not None:
            self._ease(clearance)
        elif clearance is not None:
            self.follower.clearance_m = clearance
        return self.follower.act(obs, {"pose_est": pose_est}, hold=clearance is None)

    def command_continuous(self, action: float, obs: np.ndarray,
                           pose_est: np.ndarray) -> np.ndarray:
        """(2,) float32 normalised (v, ω) of one env step easing towards the continuous
        lane action's clearance (`lane_target_m`)."""
        self._ease(lane_target_m(action))
        return self.follower.act(obs, {"pose_est": pose_est})

    def _ease(self, clearance_m: float) -> None:
        now = self.follower.clearance_m
        self.follower.clearance_m = now + float(np.clip(clearance_m - now, -self._ease_m,
                                                        self._ease_m))


class LaneActions(gym.Wrapper[np.ndarray, Any, np.ndarray, Any]):
    """`Discrete(len(names))` lane actions (`LANES` names) over a `RelockEnv`'s (v, ω), or
    with ``names=("lane",)`` the continuous lane, `Box(-1, 1, (1,))`."""

    def __init__(self, env: gym.Env[np.ndarray, np.ndarray], names: Sequence[str]) -> None:
        super().__init__(env)
        self.names = check_lanes(names)
        self.continuous = is_continuous_lane(self.names)
        self.action_space = (gym.spaces.Box(-1.0, 1.0, (1,), np.float32) if self.continuous
                             else gym.spaces.Discrete(len(self.names)))
        self.steer = LaneSteer()
        self._obs: np.ndarray | None = None
        self._pose: np.ndarray | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        from sim.envs.relock_env import as_relock_env

        obs, info = self.env.reset(seed=seed, options=options)
        u = as_relock_env(self.env)
        self.steer.configure(u.cfg.decision_period_s, u.cfg.max_turn_rad_s,
                             u.cfg.lidar_max_range_m, u.obs_layout["lidar"],
                             u.footprint.radius_m)
        self.steer.start(info["pose_est"])
        self._obs, self._pose = obs, np.asarray(info["pose_est"], float)
        return obs, info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._obs is None or self._pose is None:
            raise RuntimeError("LaneActions.step before reset")
        if self.continuous:
            a = np.asarray(action, float).reshape(-1)
            if a.size != 1 or not np.isfinite(a[0]):
                raise ValueError(f"continuous lane action {action!r}: expected one finite "
                                 "number in [-1, 1]")
            cmd = self.steer.command_continuous(float(a[0]), self._obs, self._pose)
        else:
            k = int(action)
            if not 0 <= k < len(self.names):
                raise ValueError(f"lane action {action!r}: allowed 0..{len(self.names) - 1}")
            cmd = self.steer.command(self.names[k], self._obs, self._pose)
        obs, r, term, trunc, info = self.env.step(cmd)
        self._obs, self._pose = obs, np.asarray(info["pose_est"], float)
        return obs, float(r), bool(term), bool(trunc), info


__all__ = ["CONTINUOUS_LANE", "EASED", "LANES", "LANE_EASE_M_S", "LANE_SPAN_M",
           "START_CLEARANCE_M", "LaneActions", "LaneSteer", "check_lanes",
           "is_continuous_lane", "is_lane_set", "lane_target_m"]
