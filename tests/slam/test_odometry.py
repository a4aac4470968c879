"""Lidar odometry (KISS-ICP + wheel fusion) on analytic scenes with known ground truth."""

import numpy as np
import pytest

from slam import synthetic as sy
from slam.odometry import OdometryConfig, constraint_hessian, run_odometry
from slam.trajectory import Trajectory, ate

T_BL = np.eye(4)
T_BL[:3, 3] = [0.1, 0.0, 0.3]


def _noisy_odometry(gt: Trajectory, seed: int) -> Trajectory:
    return sy.wheel_odometry(
        gt,
        np.random.default_rng(seed),
        trans_noise=0.02,
        yaw_noise_rad_per_sqrt_m=0.01,
        yaw_bias_rad_per_m=0.01,
        scale_bias=0.02,
    )


@pytest.mark.slow
def test_noise_free_scans_give_sub_cm_ate():
    gt = sy.s_path((1.0, 4.0), 4.0, 1.0, 4.0, 0.1)  # 40 s
    scans = sy.simulate_scans(
        sy.lab_room(), gt, 10, T_BL, np.random.default_rng(0), max_range_m=8.0
    )
    odo = _noisy_odometry(gt, 1)
    assert ate(odo, gt).rmse_m > 0.05  # odometry alone drifts
    res = run_odometry(scans, odo)
    a = ate(res.trajectory, gt)
    assert a.rmse_m < 0.01
    assert np.rad2deg(a.heading_rmse_rad) < 0.2
    assert not res.degenerate.any() and not res.icp_rejected.any()
    # planar constraint: z stays where it started
    np.testing.assert_allclose(res.trajectory.positions_xyz[:, 2], 0.0, atol=1e-12)


@pytest.mark.slow
def test_corridor_survives_on_wheel_odometry():
    """In a featureless corridor ICP cannot see motion along the axis; odometry fills in."""
    scene = sy.corridor(40.0, 2.0)
    gt = sy.s_path((2.0, 1.0), 20.0, 0.3, 10.0, 0.5)  # 40 s, 20 m
    scans = sy.simulate_scans(
        scene, gt, 10, T_BL, np.random.default_rng(2), range_noise_m=0.005, max_range_m=6.0
    )
    odo = sy.wheel_odometry(
        gt, np.random.default_rng(3), trans_noise=0.01, yaw_bias_rad_per_m=0.01, scale_bias=0.005
    )
    res = run_odometry(scans, odo)
    a = ate(res.trajectory, gt)
    # mid-corridor scans are degenerate along x
    assert res.degenerate.mean() > 0.5
    assert res.constraint_counts[len(res.constraint_counts) // 2, 0] < 10
    assert a.rmse_m < 0.1  # the along-track error is the odometry's scale error only
    assert np.rad2deg(a.heading_rmse_rad) < 0.5  # lidar still fixes heading
    assert ate(odo, gt).rmse_m > 3 * a.rmse_m  # and beats wheel odometry by far
    # lidar alone (constant odometry prior, ICP fully trusted) sees almost no motion
    still = Trajectory(
        odo.t_s,
        np.tile(odo.positions_xyz[0], (len(odo), 1)),
        odo.quats_wxyz * 0 + odo.quats_wxyz[0],
    )
    icp_only = run_odometry(scans, still, OdometryConfig(min_constraining_points=1e-9))
    travelled = icp_only.trajectory.positions_xyz[-1, 0] - icp_only.trajectory.positions_xyz[0, 0]
    assert travelled < 0.5 * (gt.positions_xyz[-1, 0] - gt.positions_xyz[0, 0])


def test_3d_scans_keep_z_fixed():
    gt = sy.s_path((1.0, 4.0), 2.0, 0.5, 4.0, 0.2, z_m=0.05)  # 10 s
    scans = sy.simulate_scans(
        sy.lab_room(),
        gt,
        10,
        T_BL,
        np.random.default_rng(4),
        planar=False,
        n_azimuth=180,
        n_rings=8,
    )
    res = run_odometry(scans, _noisy_odometry(gt, 5))
    np.testing.assert_allclose(res.trajectory.positions_xyz[:, 2], 0.05, atol=1e-12)
    R = res.trajectory.poses_se3()[:, :3, :3]
    np.testing.assert_allclose(R[:, 2, 2], 1.0, atol=1e-12)  # no roll / pitch
    assert ate(res.trajectory, gt).rmse_m < 0.02


def test_constraint_hessian_counts_directions():
    # one wall along x: constrains y only; adding a wall along y constrains x too
    x = np.linspace(-3, 3, 200)
    wall = np.column_stack([x, np.full_like(x, 1.0)])
    c1 = np.linalg.eigvalsh(constraint_hessian(wall, 8, 1.0))
    assert c1[0] < 1e-6 and c1[-1] > 100
    end = np.column_stack([np.full(100, 3.0), np.linspace(-1, 1, 100)])
    c2 = np.linalg.eigvalsh(constraint_hessian(np.concatenate([wall, end]), 8, 1.0))
    assert c2[0] > 10
    assert constraint_hessian(wall[:3], 8, 1.0) == pytest.approx(np.zeros((3, 3)))


@pytest.mark.slow
def test_corridor_point_to_plane_prior_follows_the_wheels():
    """Point-to-plane refinement with the wheel prior: in a featureless corridor the
    along-axis motion comes from the wheels, the cross-axis position and heading from the
    walls, and the estimate is at least as good as the default fusion's bound."""
    scene = sy.corridor(40.0, 2.0)
    gt = sy.s_path((2.0, 1.0), 20.0, 0.3, 10.0, 0.5)  # 40 s, 20 m
    scans = sy.simulate_scans(
        scene, gt, 10, T_BL, np.random.default_rng(2), range_noise_m=0.005, max_range_m=6.0
    )
    odo = sy.wheel_odometry(
        gt, np.random.default_rng(3), trans_noise=0.01, yaw_bias_rad_per_m=0.01, scale_bias=0.005
    )
    res = run_odometry(scans, odo, OdometryConfig(point_to_plane_iterations=5))
    a = ate(res.trajectory, gt)
    assert a.rmse_m < 0.1
    assert np.rad2deg(a.heading_rmse_rad) < 0.5
    assert ate(odo, gt).rmse_m > 3 * a.rmse_m
    # along the axis the estimate travels what the wheels say (within their 0.5 % scale)
    travelled = res.trajectory.positions_xyz[-1, 0] - res.trajectory.positions_xyz[0, 0]
    assert travelled == pytest.approx(gt.positions_xyz[-1, 0] - gt.positions_xyz[0, 0], rel=0.02)
