"""Wheel odometry from the wheel encoders (hinge qpos) of a differential drive.

Each update takes the encoder increments (left, right) [rad], corrupts them with
multiplicative Gaussian noise (`wheel_noise_frac`) and a slowly varying slip of each wheel
(`slip_std_frac`, `slip_tau_s`: an Ornstein-Uhlenbeck fraction) and, inside a wheel-slip
fault window,
scales them by the fault's `factor` (the odometry over- or under-reports the motion), then
integrates the unicycle model with the *believed* wheel radius and track (systematic errors
`wheel_radius_error_frac`, `track_error_frac`). The odometry frame starts at the true
initial pose.
"""

from __future__ import annotations

import numpy as np

from scenarios.schema import Odometry as OdometryConfig
from scenarios.schema import WheelSlip
from sim.robot import TRACK_M, WHEEL_RADIUS_M


def slip_factor(t_s: float, slips: tuple[WheelSlip, ...]) -> float:
    """Product of the factors of the wheel-slip windows containing t_s (1 outside all)."""
    f = 1.0
    for s in slips:
        if s.t_start_s <= t_s < s.t_end_s:
            f *= s.factor
    return f


class WheelOdometry:
    """Dead reckoning: `update(t_s, encoders_rad)` → planar pose (x, y, yaw)."""

    def __init__(self, cfg: OdometryConfig, rng: np.random.Generator,
                 x0: tuple[float, float, float], encoders0_rad: np.ndarray,
                 slips: tuple[WheelSlip, ...] = ()) -> None:
        self.cfg = cfg
        self.rng = rng
        self.slips = slips
        self.radius_m = WHEEL_RADIUS_M * (1.0 + cfg.wheel_radius_error_frac)
        self.track_m = TRACK_M * (1.0 + cfg.track_error_frac)
        self.pose = np.array(x0, dtype=float)
        self._last = np.asarray(encoders0_rad, dtype=float).copy()
        self._slip = np.zeros(2)  # current slip fraction of each wheel
        self._t_last: float | None = None

    def update(self, t_s: float, encoders_rad: np.ndarray) -> np.ndarray:
        """Integrate the increment since the last call; returns the pose (3,) (a copy)."""
        enc = np.asarray(encoders_rad, dtype=float)
        d = enc - self._last
        self._last = enc.copy()
        noise = self.rng.normal(0.0, self.cfg.wheel_noise_frac, size=2)
        if self.cfg.slip_std_frac > 0:
            dt = 0.0 if self._t_last is None else max(t_s - self._t_last, 0.0)
            a = np.exp(-dt / self.cfg.slip_tau_s)
            self._slip = a * self._slip + np.sqrt(1 - a * a) * self.cfg.slip_std_frac * \
                self.rng.normal(0.0, 1.0, size=2)
        self._t_last = t_s
        # the encoders turn by the wheels' travel plus their slip: the odometry, which
        # counts encoder turns, over-reports by the slip fraction
        d = d * (1.0 + noise) * (1.0 + self._slip) * slip_factor(t_s, self.slips)
        dl, dr = d * self.radius_m
        ds = 0.5 * (dl + dr)
        dth = (dr - dl) / self.track_m
        x, y, th = self.pose
        mid = th + 0.5 * dth
        self.pose = np.array([x + ds * np.cos(mid), y + ds * np.sin(mid), th + dth])
        return self.pose.copy()
