"""simulate_motion: every built-in runs; determinism; faults; contract shapes."""

import numpy as np
import pytest

import scenarios
from sim import world as W
from sim.motion import simulate_motion
from sim.seeding import rngs
from slam.io import ScanLog
from slam.trajectory import Trajectory


def _run(sc, duration_s):
    r = rngs(sc.seed)
    w = W.build(sc, r["layout"])
    return w, simulate_motion(sc, w, r, duration_s=duration_s)


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n == "warehouse_large"
                                  else n for n in scenarios.builtin()])
def test_every_builtin_simulates(name):
    sc = scenarios.load(name)
    dur = 2.0
    w, res = _run(sc, dur)
    assert isinstance(res.trajectory_gt, Trajectory) and isinstance(res.scans, ScanLog)
    n = len(res.trajectory_gt)
    dt = 1.0 / sc.robot.control_rate_hz
    assert n == int(round(dur / dt)) + 1
    assert res.trajectory_gt.t_s[-1] == pytest.approx(dur)
    np.testing.assert_allclose(res.trajectory_gt.positions_xyz[0, :2], w.route_xy[0], atol=1e-9)
    assert len(res.odometry) == n
    assert res.mujoco_warnings == 0
    assert res.tracking_error_m.shape == (n,) and res.tracking_max_m < 0.02
    # the robot moves forward at its speed (after a short ramp)
    moved = np.linalg.norm(res.trajectory_gt.positions_xyz[-1, :2] - w.route_xy[0])
    assert 0.5 * sc.robot.speed_mps * dur < moved <= sc.robot.speed_mps * dur + 1e-3
    # lidar: one scan per period, non-empty, within range, lidar frame
    assert len(res.scans) == int(np.floor(dur * sc.robot.lidar.rate_hz + 1e-9)) + 1
    assert all(len(res.scans.scan(k)) > 0.5 * sc.robot.lidar.beams for k in range(len(res.scans)))
    rng_m = np.linalg.norm(res.scans.points_xyz, axis=1)
    assert rng_m.max() <= sc.robot.lidar.max_range_m + 0.2
    np.testing.assert_allclose(res.scans.T_base_lidar, w.T_base_lidar)
    assert res.scans.planar == (sc.robot.lidar.channels == 1)
    # antenna ground truth = trajectory ∘ mount
    for k, a in enumerate(res.antenna_ids):
        T = res.trajectory_gt.poses_se3() @ w.T_base_antenna_true[a]
        np.testing.assert_allclose(res.antenna_pos_m[:, k], T[:, :3, 3], atol=1e-9)
        np.testing.assert_allclose(res.antenna_R_world[:, k], T[:, :3, :3], atol=1e-9)


def test_same_seed_identical_poses_and_scans():
    sc = scenarios.load("default")
    _, a = _run(sc, 1.5)
    _, b = _run(sc, 1.5)
    np.testing.assert_array_equal(a.trajectory_gt.positions_xyz, b.trajectory_gt.positions_xyz)
    np.testing.assert_array_equal(a.trajectory_gt.quats_wxyz, b.trajectory_gt.quats_wxyz)
    np.testing.assert_array_equal(a.odometry.positions_xyz, b.odometry.positions_xyz)
    np.testing.assert_array_equal(a.scans.points_xyz, b.scans.points_xyz)
    np.testing.assert_array_equal(a.scans.offsets, b.scans.offsets)
    sc2 = scenarios.from_dict(dict(sc.model_dump(), seed=sc.seed + 1))
    _, c = _run(sc2, 1.5)
    assert not np.array_equal(a.scans.points_xyz, c.scans.points_xyz)


def test_lidar_blackout_window_has_no_scans():
    base = scenarios.load("single_s").model_dump()
    base["robot"]["lidar"]["rate_hz"] = 10.0
    sc = scenarios.from_dict(dict(base, faults=dict(lidar_blackout=[(0.55, 1.25)])))
    _, res = _run(sc, 2.0)
    t = res.scans.t_s
    assert not np.any((t >= 0.55) & (t < 1.25))
    np.testing.assert_allclose(t, [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 1.3, 1.4, 1.5, 1.6, 1.7, 1.8,
                                   1.9, 2.0], atol=1e-9)


def test_progress_and_default_duration():
    sc = scenarios.from_dict(dict(scenarios.load("single_v").model_dump(), duration_s=2.5))
    calls = []
    r = rngs(sc.seed)
    w = W.build(sc, r["layout"])
    res = simulate_motion(sc, w, r, progress=lambda t, d: calls.append((t, d)))
    assert res.trajectory_gt.t_s[-1] == pytest.approx(2.5)
    assert calls[-1] == (2.5, 2.5) and len(calls) >= 3
    assert res.real_time_factor > 0 and res.physics_steps > 0 and res.rays_cast > 0


def test_scans_cast_later_in_any_order_are_the_scans_cast_during_the_drive():
    sc = scenarios.load("default")
    _, now = _run(sc, 1.5)
    r = rngs(sc.seed)
    w = W.build(sc, r["layout"])
    later = simulate_motion(sc, w, r, duration_s=1.5, cast_scans=False)
    pending = later.pending_scans
    assert pending is not None and len(pending) == len(now.scans)
    assert later.scans.points_xyz.shape == (0, 3)  # times only until cast
    np.testing.assert_array_equal(later.scans.t_s, now.scans.t_s)
    n = len(pending)
    part = pending.log([n - 1, 0])  # out of order, a subset: the others hold no points
    assert len(part.scan(1)) == 0 and len(part.scan(0)) == len(now.scans.scan(0))
    full = pending.log()
    np.testing.assert_array_equal(full.points_xyz, now.scans.points_xyz)
    np.testing.assert_array_equal(full.offsets, now.scans.offsets)
    np.testing.assert_array_equal(later.odometry.positions_xyz, now.odometry.positions_xyz)
