"""The env's reward (see `sim.envs.config.RewardWeights`), term by term."""

from __future__ import annotations

import numpy as np

from relock.primitives import Z95
from sim.envs.config import RewardWeights
from sim.envs.tracker import ReliabilityTracker

#: `step`'s info keys of the reward's signed terms, in the order they are summed
REWARD_KEYS = ("reward_reliable", "reward_logdet", "reward_time", "reward_energy",
               "reward_collision")


class Reward:
    """Progress in reliability minus time, energy and collision costs, one step at a time,
    for the n robots of a tracker's groups.

    The log-det term's floor is a tag whose CI95 half-width is `ci_threshold_m` on every
    axis (standard deviation threshold / 1.96): a tag at or below it counts 0.
    """

    def __init__(self, weights: RewardWeights, ci_threshold_m: float, n: int = 1) -> None:
        self.weights = weights
        self.floor_std_m = ci_threshold_m / Z95
        self._u_prev = np.zeros(n)
        self._n_rel_prev = np.zeros(n, np.int64)

    def reset(self, tracker: ReliabilityTracker, rows: np.ndarray) -> None:
        """Start an episode for rows (k,) from the tracker's state (no tag reliable yet)."""
        self._u_prev[rows] = tracker.logdet_sums(self.floor_std_m)[rows]
        self._n_rel_prev[rows] = 0

    def step(self, tracker: ReliabilityTracker, rows: np.ndarray, dt_s: float,
             cmd_sq: np.ndarray, collided: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(rewards (k,), their terms (k, 5) by `REWARD_KEYS`) of a step of dt_s [s] of rows
        (k,) with squared normalised commands cmd_sq = v̂² + ω̂² (k,) that ended in the
        tracker's state; collided (k,) bool."""
        rw = self.weights
        u = tracker.logdet_sums(self.floor_std_m)[rows]
        n_rel = tracker.group_counts()[0][rows]
        terms = np.empty((rows.size, 5))
        terms[:, 0] = rw.newly_reliable * (n_rel - self._n_rel_prev[rows])
        terms[:, 1] = rw.logdet * (self._u_prev[rows] - u)
        terms[:, 2] = 0.0 - rw.time * dt_s
        terms[:, 3] = 0.0 - rw.energy * cmd_sq * dt_s
        terms[:, 4] = 0.0 - rw.collision * collided.astype(float)
        self._u_prev[rows] = u
        self._n_rel_prev[rows] = n_rel
        # summed left to right: the same float as a + b - c - d - e
        reward = terms[:, 0] + terms[:, 1] + terms[:, 2] + terms[:, 3] + terms[:, 4]
        return reward, terms
