"""The robot: its MJCF, mount frames, and a path-tracking controller for the differential drive.

Frames: base x forward, y left, z up; the base origin is on the floor midway between the
wheels. Antenna site frames: +z boresight, +x horizontal in-plane reference axis.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from relock.primitives import wrap_pi
from scenarios.layout import reference_build
from scenarios.routes import resample, sharp_turns
from scenarios.schema import AntennaMount, Lidar, TurnInPlace

ASSETS_DIR = Path(__file__).resolve().parent.parent / "assets"
ROBOT_XML = ASSETS_DIR / "robot" / "robot.xml"
SCENE_XML = ASSETS_DIR / "robot" / "scene.xml"

WHEEL_RADIUS_M = 0.08
TRACK_M = 0.42  # distance between the wheel contact points
MAST_OFFSET_M = 0.06  # antenna phase centre distance from the mast axis
MAX_WHEEL_SPEED_RAD_S = 10.0
_SIDE_AZIMUTH_DEG = {"left": 90.0, "right": -90.0, "front": 0.0, "back": 180.0}


def antenna_rotation(side: str, yaw_deg: float, tilt_deg: float) -> np.ndarray:
    """R_base_antenna (3, 3): columns = site x (horizontal), y, z (boresight).

    The boresight points at azimuth side + yaw_deg (from base x towards y) and elevation
    tilt_deg (positive up).
    """
    az = np.deg2rad(_SIDE_AZIMUTH_DEG[side] + yaw_deg)
    el = np.deg2rad(tilt_deg)
    z = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    x = np.array([np.sin(az), -np.cos(az), 0.0])
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


def T_base_antenna(mount: AntennaMount) -> np.ndarray:
    """Pose (4, 4) of an antenna site in the base frame, from its scenario mount (a new
    array; computed once per distinct mount, or every time with
    `scenarios.reference_build`)."""
    if reference_build():
        return _T_base_antenna.__wrapped__(mount)
    return _T_base_antenna(mount).copy()


@lru_cache(maxsize=256)
def _T_base_antenna(mount: AntennaMount) -> np.ndarray:
    az = np.deg2rad(_SIDE_AZIMUTH_DEG[mount.side] + mount.yaw_deg)
    T = np.eye(4)
    T[:3, :3] = antenna_rotation(mount.side, mount.yaw_deg, mount.tilt_deg)
    T[:3, 3] = [mount.x_m + MAST_OFFSET_M * np.cos(az), MAST_OFFSET_M * np.sin(az),
                mount.height_m]
    return T


def T_base_lidar(lidar: Lidar) -> np.ndarray:
    """Pose (4, 4) of the lidar site in the base frame (axes aligned with the base)."""
    T = np.eye(4)
    T[:3, 3] = [lidar.x_m, 0.0, lidar.height_m]
    return T


@dataclass(frozen=True)
class PathGeometry:
    """A dense route polyline with arc length s (N,), heading (N,) [rad], curvature (N,) [1/m]."""

    xy: np.ndarray
    s_m: np.ndarray
    heading_rad: np.ndarray
    curvature_1pm: np.ndarray

    @classmethod
    def from_polyline(cls, xy: np.ndarray) -> PathGeometry:
        xy = np.asarray(xy, dtype=float)
        d = np.diff(xy, axis=0)
        seg = np.linalg.norm(d, axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        h_seg = np.arctan2(d[:, 1], d[:, 0])
        h = np.concatenate([h_seg, h_seg[-1:]])
        dh = wrap_pi(np.diff(h_seg))
        ds = 0.5 * (seg[1:] + seg[:-1])
        k_mid = np.asarray(dh) / np.maximum(ds, 1e-9)
        k = np.concatenate([[k_mid[0] if len(k_mid) else 0.0], k_mid,
                            [k_mid[-1] if len(k_mid) else 0.0]])
        # light smoothing over ±2 points removes the polyline's discretisation noise
        ker = np.ones(5) / 5
        k = np.convolve(np.pad(k, 2, mode="edge"), ker, mode="valid")
        return cls(xy, s, h, k)

    @property
    def length_m(self) -> float:
        return float(self.s_m[-1])

    def speed_limit(self, v_max_mps: float, a_lat_mps2: float = 0.5,
                    yaw_accel_rad_s2: float = 2.0, accel_mps2: float = 0.2) -> np.ndarray:
        """Speed profile (N,) [m/s] keeping the wheels' grip.

        v ≤ v_max; v² |κ| ≤ a_lat (lateral acceleration); v² |dκ/ds| ≤ yaw_accel (the
        angular acceleration a curvature change asks for); then a backward pass so that
        braking into each limit needs at most `accel_mps2`.
        """
        k = self.curvature_1pm
        ds = np.diff(self.s_m)
        dk = np.abs(np.gradient(k, self.s_m)) if len(k) > 2 else np.zeros_like(k)
        with np.errstate(divide="ignore"):
            v = np.minimum.reduce([
                np.full_like(k, v_max_mps),
                np.sqrt(a_lat_mps2 / np.maximum(np.abs(k), 1e-9)),
                np.sqrt(yaw_accel_rad_s2 / np.maximum(dk, 1e-9)),
            ])
        # a curvature change is felt from a little before: take the min over ±5 cm
        w = max(int(round(0.05 / max(float(np.mean(ds)) if len(ds) else 0.01, 1e-4))), 1)
        pad = np.pad(v, w, mode="edge")
        v = np.min(np.lib.stride_tricks.sliding_window_view(pad, 2 * w + 1), axis=1)
        for i in range(len(v) - 2, -1, -1):
            v[i] = min(v[i], np.sqrt(v[i + 1] ** 2 + 2 * accel_mps2 * ds[i]))
        return v


class PathTracker:
    """Path-tracking control of a differential drive (unicycle feedback linearisation).

    Angular rate ω = v·(κ_ref − k_y·e_y − k_θ·sin e_θ) with k_y = 1/ℓ², k_θ = 2/ℓ: a critically
    damped response in *distance travelled* (scale ℓ = `settle_m`), so the same gains hold
    the path at any speed. e_y is the signed lateral error (left positive), e_θ the heading
    error, κ_ref the path curvature at the closest point. Speed ramps up at the start, slows
    where |κ| would exceed the wheels' speed limit, and ramps down into the end point.

    turn_in_place: at each corner of the path (`scenarios.routes.sharp_turns` with its
    `max_radius_m`, `min_turn_deg`; the rounded span is replaced by the two straight legs
    meeting at the corner, the waypoint) the robot brakes to a stop at the corner,
    stands `pause_before_s`, turns in place to the heading after the corner (at up to
    `rate_rad_s`, angular acceleration `YAW_ACCEL_RAD_S2`), stands `pause_after_s` and
    drives on. None or disabled: every corner is driven through.
    """

    #: Angular acceleration of a turn in place [rad/s²], and the heading error that ends it.
    YAW_ACCEL_RAD_S2 = 0.5
    TURN_DONE_RAD = 0.005
    #: No curvature feed-forward this close to a corner [m] (its kink is the turn in place).
    FF_GAP_M = 0.03

    def __init__(self, path: PathGeometry, speed_mps: float, settle_m: float = 0.12,
                 accel_mps2: float = 0.2, turn_in_place: TurnInPlace | None = None) -> None:
        self.path = path
        self.speed_mps = float(speed_mps)
        self.k_y = 1.0 / settle_m**2
        self.k_th = 2.0 / settle_m
        self.accel_mps2 = accel_mps2
        self.v_profile = path.speed_limit(speed_mps, accel_mps2=accel_mps2)
        self._i = 0
        self._v = 0.0
        self.done = False
        self.turn = turn_in_place if turn_in_place is not None and turn_in_place.enabled \
            else None
        #: (stop point index, arc length of the stop [m], heading after the corner [rad]) of
        #: each corner ahead, in path order
        self.corners: list[tuple[int, float, float]] = []
        #: (N,) no curvature feed-forward here (the ends of a corner's legs)
        self._no_ff = np.zeros(len(path.s_m), dtype=bool)
        if self.turn is not None:
            self._sharpen(sharp_turns(path.xy, self.turn.max_radius_m, self.turn.min_turn_deg))
        self._k = 0  # the next corner
        #: "drive", "before" (standing before a turn), "turn", "after" (standing after it)
        self.phase = "drive"
        self._timer = 0.0
        self._w = 0.0

    def closest(self, x: float, y: float) -> tuple[int, float]:
        """Index of the closest path point near the last one, and the signed lateral error."""
        n = len(self.path.s_m)
        lo = max(self._i - 20, 0)
        hi = min(self._i + 200, n)
        seg = self.path.xy[lo:hi]
        d2 = (seg[:, 0] - x) ** 2 + (seg[:, 1] - y) ** 2
        i = lo + int(np.argmin(d2))
        self._i = i
        h = self.path.heading_rad[i]
        dx, dy = x - self.path.xy[i, 0], y - self.path.xy[i, 1]
        e_y = -np.sin(h) * dx + np.cos(h) * dy
        return i, float(e_y)

    def _sharpen(self, found: list[tuple[int, int, float]]) -> None:
        """Replace each corner's rounded span by its two straight legs meeting at the corner
        (the waypoint the robot stops and turns at) and note the corners."""
        if not found:
            return
        xy = self.path.xy
        pieces, vertices, last = [], [], 0
        for j0, j1, _ in found:
            u0 = xy[j0] - xy[j0 - 1]
            u1 = xy[j1 + 1] - xy[j1]
            u0, u1 = u0 / np.linalg.norm(u0), u1 / np.linalg.norm(u1)
            A = np.column_stack([u0, -u1])
            vtx = 0.5 * (xy[j0] + xy[j1])
            if abs(np.linalg.det(A)) > 1e-6:  # the legs' intersection, if between the ends
                a, b = np.linalg.solve(A, xy[j1] - xy[j0])
                if a >= 0 and b <= 0:
                    vtx = xy[j0] + a * u0
            pieces += [xy[last:j0 + 1], vtx[None, :]]
            vertices.append((vtx, float(np.arctan2(u1[1], u1[0]))))
            last = j1
        pieces.append(xy[last:])
        step = float(np.mean(np.diff(self.path.s_m)))
        self.path = PathGeometry.from_polyline(resample(np.concatenate(pieces), step))
        self.v_profile = self.path.speed_limit(self.speed_mps, accel_mps2=self.accel_mps2)
        self._no_ff = np.zeros(len(self.path.s_m), dtype=bool)
        for vtx, h_out in vertices:
            k = int(np.argmin(np.sum((self.path.xy - vtx) ** 2, axis=1)))
            s_k = float(self.path.s_m[k])
            self.corners.append((k, s_k, h_out))
            self._no_ff |= np.abs(self.path.s_m - s_k) < self.FF_GAP_M

    def command(self, x: float, y: float, yaw: float, dt_s: float) -> tuple[float, float, float]:
        """(v [m/s], ω [rad/s], lateral error [m]) for the pose (x, y, yaw)."""
        i, e_y = self.closest(x, y)
        remaining = self.path.length_m - self.path.s_m[i]
        # projection of the position beyond the last point counts as arrival
        if i == len(self.path.s_m) - 1:
            h = self.path.heading_rad[i]
            ahead = np.cos(h) * (x - self.path.xy[i, 0]) + np.sin(h) * (y - self.path.xy[i, 1])
            remaining = -ahead
        if remaining <= 0.002:
            self.done = True
        if self.done:
            self._v = 0.0
            return 0.0, 0.0, e_y
        if self.phase != "drive":
            return self._turning(yaw, dt_s, e_y)
        kappa = 0.0 if self._no_ff[i] else float(self.path.curvature_1pm[i])
        e_th = float(wrap_pi(yaw - self.path.heading_rad[i]))
        # speed: ramp, curvature limit, stop at the end (and at the next corner)
        v_max_wheel = MAX_WHEEL_SPEED_RAD_S * WHEEL_RADIUS_M * 0.8
        v_curve = v_max_wheel / (1.0 + 0.5 * TRACK_M * abs(kappa))
        v_end = np.sqrt(2 * self.accel_mps2 * max(remaining, 0.0)) + 0.005
        if self._k < len(self.corners):
            to_corner = self.corners[self._k][1] - float(self.path.s_m[i])
            if to_corner <= 0.002:
                assert self.turn is not None
                self.phase, self._timer, self._v = "before", self.turn.pause_before_s, 0.0
                return self._turning(yaw, dt_s, e_y)
            v_end = min(v_end, np.sqrt(2 * self.accel_mps2 * to_corner) + 0.005)
        v_target = min(self.speed_mps, v_curve, v_end, float(self.v_profile[i]))
        self._v = min(v_target, self._v + self.accel_mps2 * dt_s)
        v = self._v
        omega = v * (kappa * np.cos(e_th) / max(1.0 - kappa * e_y, 0.2)
                     - self.k_y * e_y - self.k_th * np.sin(e_th))
        return v, float(omega), e_y

    def _turning(self, yaw: float, dt_s: float, e_y: float) -> tuple[float, float, float]:
        """The command of a stop and turn in place (phases "before", "turn", "after")."""
        turn = self.turn
        assert turn is not None
        if self.phase in ("before", "after"):
            self._timer -= dt_s
            if self._timer > 1e-9:
                return 0.0, 0.0, e_y
            if self.phase == "after":
                self.phase = "drive"
                self._k += 1
                return 0.0, 0.0, e_y
            self.phase, self._w = "turn", 0.0
        err = float(wrap_pi(self.corners[self._k][2] - yaw))
        if abs(err) < self.TURN_DONE_RAD:
            self.phase, self._timer, self._w = "after", turn.pause_after_s, 0.0
            return 0.0, 0.0, e_y
        # up to the rate, accelerating and braking at YAW_ACCEL_RAD_S2 into the heading
        a = self.YAW_ACCEL_RAD_S2
        w_max = min(turn.rate_rad_s, np.sqrt(2 * a * abs(err)), abs(err) / max(dt_s, 1e-9))
        self._w = float(np.sign(err)) * min(w_max, abs(self._w) + a * dt_s)
        return 0.0, self._w, e_y


def wheel_speeds(v_mps: float, omega_rad_s: float) -> tuple[float, float]:
    """(left, right) wheel angular velocities [rad/s] for a body twist (v, ω)."""
    wl = (v_mps - 0.5 * TRACK_M * omega_rad_s) / WHEEL_RADIUS_M
    wr = (v_mps + 0.5 * TRACK_M * omega_rad_s) / WHEEL_RADIUS_M
    return wl, wr
