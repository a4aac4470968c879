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


def check_lanes(names: Sequence[str]) -> tuple[str, ...]:
    """`names` as a tuple if every one is a lane action (ValueError naming the allowed)."""
    out = tuple(names)
    bad = [n for n in out if n not in LANES]
    if bad or not out:
        raise ValueError(f"lane actions {list(out)}: allowed {', '.join(LANES)}")
    return out


def is_lane_set(names: Sequence[str]) -> bool:
    """Whether `names` are lane actions (all of them: a set mixing lanes with steering
    primitives is refused by `check_lanes`)."""
    return any(n in LANES for n in names)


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
            now = self.follower.clearance_m
            self.follower.clearance_m = now + float(np.clip(clearance - now, -self._ease_m,
                                                            self._ease_m))
        elif clearance is not None:
            self.follower.clearance_m = clearance
        return self.follower.act(obs, {"pose_est": pose_est}, hold=clearance is None)


class LaneActions(gym.Wrapper[np.ndarray, Any, np.ndarray, Any]):
    """`Discrete(len(names))` lane actions (`LANES` names) over a `RelockEnv`'s (v, ω)."""

    def __init__(self, env: gym.Env[np.ndarray, np.ndarray], names: Sequence[str]) -> None:
        super().__init__(env)
        self.names = check_lanes(names)
        self.action_space = gym.spaces.Discrete(len(self.names))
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

    def step(self, action: int | np.integer) -> tuple[np.ndarray, float, bool, bool,
                                                      dict[str, Any]]:
        k = int(action)
        if not 0 <= k < len(self.names):
            raise ValueError(f"lane action {action!r}: allowed 0..{len(self.names) - 1}")
        if self._obs is None or self._pose is None:
            raise RuntimeError("LaneActions.step before reset")
        cmd = self.steer.command(self.names[k], self._obs, self._pose)
        obs, r, term, trunc, info = self.env.step(cmd)
        self._obs, self._pose = obs, np.asarray(info["pose_est"], float)
        return obs, float(r), bool(term), bool(trunc), info


__all__ = ["EASED", "LANES", "LANE_EASE_M_S", "START_CLEARANCE_M", "LaneActions", "LaneSteer",
           "check_lanes", "is_lane_set"]
