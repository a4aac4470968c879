"""Trajectory type: SE(3) round trips, TUM files, slerp invariants, ATE/RPE against evo."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from slam.trajectory import Trajectory, TrajectoryError, ate, read_tum, rpe, write_tum


def _random_traj(rng: np.random.Generator, n: int = 50) -> Trajectory:
    t = np.cumsum(rng.uniform(0.05, 0.2, n))
    p = rng.normal(size=(n, 3))
    q = rng.normal(size=(n, 4))
    return Trajectory(t, p, q)


def _s_curve(n: int = 200) -> Trajectory:
    t = np.linspace(0.0, 20.0, n)
    x = 0.1 * t
    y = 0.5 * np.sin(0.5 * t)
    yaw = np.arctan2(0.25 * np.cos(0.5 * t), 0.1)
    return Trajectory.from_planar(t, np.column_stack([x, y, yaw]), z_m=0.1)


def test_se3_round_trip_and_inverse_identity():
    rng = np.random.default_rng(0)
    tr = _random_traj(rng)
    T = tr.poses_se3()
    back = Trajectory.from_poses_se3(tr.t_s, T)
    np.testing.assert_allclose(back.poses_se3(), T, atol=1e-12)
    # q and -q are the same rotation; compare up to sign
    dots = np.abs(np.sum(back.quats_wxyz * tr.quats_wxyz, axis=1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-12)
    # T⁻¹ T = I
    eye = np.linalg.inv(T) @ T
    np.testing.assert_allclose(eye, np.broadcast_to(np.eye(4), eye.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(T[:, :3, :3]), 1.0, atol=1e-12)


def test_compose_with_mount_matches_matrix_product():
    rng = np.random.default_rng(1)
    tr = _random_traj(rng, 20)
    M = np.eye(4)
    M[:3, :3] = Rotation.from_euler("xyz", [0.3, -0.2, 1.0]).as_matrix()
    M[:3, 3] = [0.1, -0.2, 1.3]
    ant = tr.compose(M)
    np.testing.assert_allclose(ant.poses_se3(), tr.poses_se3() @ M, atol=1e-12)
    # composing with the inverse mount brings the base back
    np.testing.assert_allclose(
        ant.compose(np.linalg.inv(M)).poses_se3(), tr.poses_se3(), atol=1e-12
    )


def test_tum_round_trip(tmp_path):
    rng = np.random.default_rng(2)
    tr = _random_traj(rng)
    f = tmp_path / "sub" / "traj.tum"
    write_tum(f, tr)
    back = read_tum(f)
    np.testing.assert_allclose(back.t_s, tr.t_s, atol=1e-9)
    np.testing.assert_allclose(back.poses_se3(), tr.poses_se3(), atol=1e-8)
    assert not list(f.parent.glob(".*tmp"))  # atomic write leaves no tmp file
    first = [ln for ln in f.read_text().splitlines() if not ln.startswith("#")][0].split()
    # TUM order: t x y z qx qy qz qw
    np.testing.assert_allclose(float(first[7]), tr.quats_wxyz[0, 0], atol=1e-8)


def test_tum_errors(tmp_path):
    bad = tmp_path / "bad.tum"
    bad.write_text("0 1 2 3\n")
    with pytest.raises(TrajectoryError, match="bad.tum:1"):
        read_tum(bad)
    empty = tmp_path / "empty.tum"
    empty.write_text("# nothing\n")
    with pytest.raises(TrajectoryError, match="no poses"):
        read_tum(empty)
    with pytest.raises(TrajectoryError, match="no such"):
        read_tum(tmp_path / "missing.tum")


def test_validation():
    with pytest.raises(TrajectoryError, match="strictly increasing"):
        Trajectory(np.array([0.0, 0.0]), np.zeros((2, 3)), np.tile([1.0, 0, 0, 0], (2, 1)))
    with pytest.raises(TrajectoryError, match="shape"):
        Trajectory(np.array([0.0]), np.zeros((2, 3)), np.tile([1.0, 0, 0, 0], (1, 1)))


def test_interpolation_invariants():
    rng = np.random.default_rng(3)
    tr = _random_traj(rng, 30)
    # at the knots it reproduces the poses
    back = tr.interpolate(tr.t_s)
    np.testing.assert_allclose(back.poses_se3(), tr.poses_se3(), atol=1e-9)
    # slerp midpoint: equal angle to both ends; angle adds up; unit norm
    tm = 0.5 * (tr.t_s[:-1] + tr.t_s[1:])
    mid = tr.interpolate(tm)
    Ra = Rotation.from_quat(tr.quats_wxyz[:-1][:, [1, 2, 3, 0]])
    Rb = Rotation.from_quat(tr.quats_wxyz[1:][:, [1, 2, 3, 0]])
    Rm = Rotation.from_quat(mid.quats_wxyz[:, [1, 2, 3, 0]])
    a1 = (Ra.inv() * Rm).magnitude()
    a2 = (Rm.inv() * Rb).magnitude()
    np.testing.assert_allclose(a1, a2, atol=1e-9)
    np.testing.assert_allclose(a1 + a2, (Ra.inv() * Rb).magnitude(), atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(mid.quats_wxyz, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(
        mid.positions_xyz, 0.5 * (tr.positions_xyz[:-1] + tr.positions_xyz[1:]), atol=1e-12
    )
    # constant-rate yaw: slerp is exact
    t = np.array([0.0, 1.0])
    yaw = Trajectory.from_planar(t, np.array([[0, 0, 0.0], [1, 0, 1.2]]))
    np.testing.assert_allclose(yaw.interpolate(np.array([0.25])).yaw_rad(), [0.3], atol=1e-12)


def test_interpolation_range_and_sample():
    tr = _s_curve(20)
    with pytest.raises(TrajectoryError, match="outside='clamp'"):
        tr.interpolate(np.array([-1.0, 0.5]))
    cl = tr.interpolate(np.array([-1.0, 30.0]), outside="clamp")
    np.testing.assert_allclose(cl.positions_xyz[0], tr.positions_xyz[0])
    np.testing.assert_allclose(cl.positions_xyz[1], tr.positions_xyz[-1])
    # arbitrary order and repeats via sample / sample_se3
    q = np.array([5.0, 1.0, 5.0])
    T = tr.sample_se3(q)
    np.testing.assert_allclose(T[0], T[2])
    np.testing.assert_allclose(T[1], tr.interpolate(np.array([1.0])).poses_se3()[0], atol=1e-12)


def _evo(tr: Trajectory, path):
    from evo.tools import file_interface

    write_tum(path, tr)
    return file_interface.read_tum_trajectory_file(str(path))


def test_ate_matches_evo(tmp_path):
    from evo.core import metrics

    ref = _s_curve()
    rng = np.random.default_rng(4)
    # a rigidly displaced, noisy estimate
    M = np.eye(4)
    M[:3, :3] = Rotation.from_euler("z", 0.2).as_matrix()
    M[:3, 3] = [0.5, -0.3, 0.02]
    T = M @ ref.poses_se3()
    T[:, :3, 3] += rng.normal(scale=0.02, size=(len(ref), 3))
    est = Trajectory.from_poses_se3(ref.t_s, T)
    write_tum(tmp_path / "est.tum", est)
    write_tum(tmp_path / "ref.tum", ref)
    est_f, ref_f = read_tum(tmp_path / "est.tum"), read_tum(tmp_path / "ref.tum")

    for align in ("none", "se3"):
        e_ref, e_est = _evo(ref_f, tmp_path / "r.tum"), _evo(est_f, tmp_path / "e.tum")
        if align == "se3":
            e_est.align(e_ref, correct_scale=False)
        ape = metrics.APE(metrics.PoseRelation.translation_part)
        ape.process_data((e_ref, e_est))
        ours = ate(est_f, ref_f, align=align)
        assert ours.rmse_m == pytest.approx(
            ape.get_statistic(metrics.StatisticsType.rmse), rel=1e-9
        )
        assert ours.max_m == pytest.approx(ape.get_statistic(metrics.StatisticsType.max), rel=1e-9)
        assert ours.mean_m == pytest.approx(
            ape.get_statistic(metrics.StatisticsType.mean), rel=1e-9
        )
    # alignment undoes the rigid displacement: only the noise remains
    assert ate(est_f, ref_f, align="se3").rmse_m < 0.04
    assert ate(est_f, ref_f, align="se2").rmse_m < 0.04
    assert ate(est_f, ref_f).rmse_m > 0.3


def test_rpe_matches_evo(tmp_path):
    from evo.core import metrics

    ref = _s_curve()
    rng = np.random.default_rng(5)
    T = ref.poses_se3()
    T[:, :3, 3] += rng.normal(scale=0.01, size=(len(ref), 3))
    est = Trajectory.from_poses_se3(ref.t_s, T)
    for delta in (1, 7):
        r = metrics.RPE(metrics.PoseRelation.translation_part, delta=delta, all_pairs=False)
        r.process_data((_evo(ref, tmp_path / "r.tum"), _evo(est, tmp_path / "e.tum")))
        ours = rpe(read_tum(tmp_path / "e.tum"), read_tum(tmp_path / "r.tum"), delta)
        assert ours.rmse_m == pytest.approx(r.get_statistic(metrics.StatisticsType.rmse), rel=1e-6)
        assert ours.n == r.error.shape[0]


def test_ate_exact_and_heading():
    ref = _s_curve()
    res = ate(ref, ref)
    assert res.rmse_m == pytest.approx(0.0, abs=1e-12)
    # a constant yaw bias shows up in heading error, not after se2 alignment of position
    pl = ref.planar()
    pl[:, 2] += 0.01
    biased = Trajectory.from_planar(ref.t_s, pl, z_m=0.1)
    assert ate(biased, ref).heading_rmse_rad == pytest.approx(0.01, rel=1e-6)
    assert ate(biased, ref).rmse_m == pytest.approx(0.0, abs=1e-12)


def test_sampling_few_times_equals_scipy_slerp_bit_for_bit():
    from scipy.spatial.transform import Rotation, Slerp

    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.01, 0.2, 200))
    q = rng.normal(size=(200, 4))
    traj = Trajectory(t, rng.normal(size=(200, 3)), q)
    query = np.r_[t[0], rng.uniform(t[0], t[-1], 50), t[-1], t[10]]  # fewer than the poses
    _, quat = traj.sample(query)
    ref = Slerp(t, Rotation.from_quat(traj.quats_wxyz[:, [1, 2, 3, 0]]))(query).as_quat()
    ref = ref[:, [3, 0, 1, 2]]
    ref[ref[:, 0] < 0] *= -1
    np.testing.assert_array_equal(quat, ref)
