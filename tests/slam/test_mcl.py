"""Particle filter: kidnapped-robot recovery, resampling and KLD invariants, determinism."""

import numpy as np
import pytest

from slam import synthetic as sy
from slam.mapping import build_grid
from slam.mcl import LikelihoodField, MclConfig, ParticleFilter
from slam.trajectory import Trajectory


@pytest.fixture(scope="module")
def room_map():
    """Map of the lab room from a ground-truth survey: (field, free cell centres)."""
    survey = sy.s_path((1.0, 4.0), 8.0, 2.0, 8.0, 0.5)
    scans = sy.simulate_scans(
        sy.lab_room(), survey, 2, np.eye(4), np.random.default_rng(0), max_range_m=8.0
    )
    T = survey.sample_se3(scans.t_s)
    ends = [scans.scan(k)[:, :2] @ T[k][:2, :2].T + T[k][:2, 3] for k in range(len(scans))]
    grid = build_grid(T[:, :2, 3], ends)
    fr, fc = np.nonzero(grid.free())
    return LikelihoodField(np.concatenate(ends), 0.02, 1.0), grid.centres(fr, fc)


def _kidnap_run(room_map, seed: int):
    field, free = room_map
    a = sy.s_path((1.0, 4.0), 3.0, 0.5, 3.0, 0.2)
    b = sy.s_path((5.5, 3.0), 3.0, 0.5, 3.0, 0.2)
    t_kidnap = a.t_s[-1]
    gt = Trajectory(
        np.concatenate([a.t_s, b.t_s + t_kidnap + 0.01]),
        np.concatenate([a.positions_xyz, b.positions_xyz]),
        np.concatenate([a.quats_wxyz, b.quats_wxyz]),
    )
    jumps = np.zeros(len(gt) - 1, bool)
    jumps[len(a) - 1] = True  # the wheels never felt the teleport
    rng = np.random.default_rng(10)
    odo = sy.wheel_odometry(gt, rng, jumps=jumps)
    scans = sy.simulate_scans(
        sy.lab_room(), gt, 10, np.eye(4), rng, range_noise_m=0.01, max_range_m=8.0
    )
    pf = ParticleFilter(
        field, free, MclConfig(), np.random.default_rng(seed), init_pose=gt.planar()[0]
    )
    mo = odo.interpolate(scans.t_s, outside="clamp").planar()
    truth = gt.interpolate(scans.t_s, outside="clamp").planar()
    est = np.zeros((len(scans), 3))
    n = np.zeros(len(scans), int)
    for i in range(len(scans)):
        if i:
            pf.predict(mo[i - 1], mo[i])
        n[i] = pf.update(scans.scan(i)[:, :2].astype(float)).n_particles
        est[i] = pf.estimate()[0]
    return scans.t_s, est, truth, n, t_kidnap


def test_kidnapped_robot_relocalised_within_10_s(room_map):
    t, est, truth, n, t_k = _kidnap_run(room_map, seed=1)
    err = np.hypot(*(est[:, :2] - truth[:, :2]).T)
    before = t < t_k
    assert err[before].max() < 0.05  # tracking
    k = int(np.argmax(t > t_k))
    assert np.hypot(*(truth[k, :2] - truth[k - 1, :2])) > 1.0  # the teleport is real
    after = t > t_k + 10.0
    assert err[after].max() < 0.10
    dyaw = np.angle(np.exp(1j * (est[after, 2] - truth[after, 2])))
    assert np.abs(dyaw).max() < np.deg2rad(3.0)
    # KLD: few particles while tracking, many while lost
    assert n[before].max() <= 2 * MclConfig().n_min
    assert n[(t > t_k) & (t < t_k + 3)].max() > 1.5 * MclConfig().n_min


def test_same_seed_same_estimates(room_map):
    field, free = room_map
    cfg = MclConfig(n_max=800)
    runs = []
    for _ in range(2):
        pf = ParticleFilter(field, free, cfg, np.random.default_rng(7), init_pose=None)
        beams = np.column_stack([np.cos(np.linspace(0, 6, 60)), np.sin(np.linspace(0, 6, 60))])
        for k in range(5):
            pf.predict(np.array([0.0, 0, 0]), np.array([0.01 * (k + 1), 0, 0]))
            pf.update(beams)
        runs.append(pf.particles.copy())
    np.testing.assert_array_equal(runs[0], runs[1])


def test_low_variance_resampling_is_proportional(room_map):
    field, free = room_map
    cfg = MclConfig(n_min=10, n_max=1000, kld_epsilon=1e-6)  # KLD keeps all 1000
    pf = ParticleFilter(field, free, cfg, np.random.default_rng(0), init_pose=np.zeros(3))
    pf.particles = np.array([[0.0, 0, 0], [10.0, 0, 0], [20.0, 0, 0], [30.0, 0, 0]])
    w = np.array([0.1, 0.2, 0.3, 0.4])
    pf._resample(w, 0.0)
    counts = np.array([np.sum(pf.particles[:, 0] == x) for x in (0, 10, 20, 30)])
    # systematic resampling: each count within 1 of its expectation
    assert np.all(np.abs(counts - 1000 * w) <= 1)


def test_likelihood_field_distances():
    wall = np.column_stack([np.linspace(0, 5, 501), np.zeros(501)])
    f = LikelihoodField(wall, 0.02, 1.0)
    q = np.array([[2.5, 0.3], [2.5, -0.55], [2.5, 5.0]])
    np.testing.assert_allclose(f.distance(q), [0.3, 0.55, 1.0], atol=0.02)


def test_global_localisation_from_uniform(room_map):
    """No initial pose: particles uniform over free space converge on the true pose."""
    field, free = room_map
    gt = sy.s_path((1.5, 4.0), 1.6, 0.3, 3.0, 0.2)  # 8 s
    rng = np.random.default_rng(11)
    scans = sy.simulate_scans(sy.lab_room(), gt, 10, np.eye(4), rng, max_range_m=8.0)
    odo = sy.wheel_odometry(gt, rng)
    pf = ParticleFilter(field, free, MclConfig(), np.random.default_rng(2), init_pose=None)
    mo = odo.interpolate(scans.t_s, outside="clamp").planar()
    for i in range(len(scans)):
        if i:
            pf.predict(mo[i - 1], mo[i])
        pf.update(scans.scan(i)[:, :2].astype(float))
    e = pf.estimate()[0]
    truth = gt.interpolate(scans.t_s[-1:]).planar()[0]
    assert np.hypot(*(e[:2] - truth[:2])) < 0.1
