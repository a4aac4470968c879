"""Contracts behind the env's fast paths: each short cut gives exactly what the long way gives."""

import numpy as np
import pytest

from sim.envs import ENV_SPECS
from sim.envs.geometry import PlanarTrack, arc
from sim.envs.relock_env import RelockEnv
from sim.reader import RawReads, Reader
from sim.seeding import rngs

FIELDS = ("t_s", "tag", "antenna", "phase_rad", "rssi_dbm", "channel", "freq_hz")


@pytest.fixture(scope="module")
def lab():
    env = RelockEnv(**{**ENV_SPECS["relock/Lab-v0"], "time_budget_s": 20.0})
    env.reset(seed=0)
    return env


def _same(a: RawReads, b: RawReads) -> bool:
    return len(a) == len(b) and all(np.array_equal(getattr(a, f), getattr(b, f)) for f in FIELDS)


def test_reader_output_does_not_depend_on_time_slicing(lab):
    p0 = lab.pose0.copy()

    def poses(t):
        return lab.mount_poses(arc(p0, 0.03, 0.01, np.asarray(t, float)))

    def run(edges):
        rd = Reader(lab.world, lab.reader_cfg, rngs(7)["reader"], faults=lab.scenario.faults)
        return RawReads.concat([rd.advance(float(e), poses) for e in edges])

    T = 12.0
    ref = run([T])
    assert len(ref) > 100
    cuts = np.sort(np.append(np.random.default_rng(0).uniform(0.0, T, 300), T))
    for edges in (np.arange(1, 13) * 1.0, np.arange(1, 241) * 0.05, cuts):
        assert _same(run(edges), ref)


def test_reader_at_columns_poses_equal_the_full_pose_function(lab):
    p0 = lab.pose0.copy()

    class WithColumns:
        def __call__(self, t):
            return lab.mount_poses(arc(p0, 0.03, -0.02, np.asarray(t, float)))

        def at_columns(self, t, col):
            return lab.mount_poses_at(arc(p0, 0.03, -0.02, np.asarray(t, float)), col)

    def run(fn):
        rd = Reader(lab.world, lab.reader_cfg, rngs(3)["reader"], faults=lab.scenario.faults)
        parts = [rd.advance(t, fn) for t in (2.0, 4.0, 6.0)]
        return RawReads.concat(parts), parts[-1], rd, rd.last_rows, rd.last_antenna_poses

    fn = WithColumns()
    a, _, _, rows_a, poses_a = run(fn)
    b, last, rd, rows_b, poses_b = run(fn.__call__)  # a plain function: the generic path
    assert len(a) > 0 and _same(a, b)
    for x, y in zip(rows_a + poses_a, rows_b + poses_b):
        assert np.array_equal(x, y)
    # last_rows / last_antenna_poses describe the reads the last call reported
    ti, col = rows_b
    assert np.array_equal(rd.tag_ids[ti], last.tag)
    assert np.array_equal(np.asarray(rd.antenna_ids)[col], last.antenna)
    pos, R = fn(last.t_s)
    k = np.arange(len(last))
    assert np.array_equal(poses_b[0], pos[k, col]) and np.array_equal(poses_b[1], R[k, col])


def test_culled_lidar_casts_the_same_rays(lab):
    from sim.lidar import Lidar

    cfg = lab._obs_lidar_cfg
    full = Lidar(lab.world, cfg, np.random.default_rng(0))
    cull = Lidar(lab.world, cfg, np.random.default_rng(0))
    assert cull.cull_to_plane(float(lab.world.T_base_lidar[2, 3])) > 0
    rs = np.random.default_rng(1)
    for _ in range(200):
        x, y = rs.uniform(0.0, lab.room_m[0]), rs.uniform(0.0, lab.room_m[1])
        th = rs.uniform(-np.pi, np.pi)
        T = np.eye(4)
        T[:2, :2] = [[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]]
        T[:2, 3] = x, y
        T = T @ lab.world.T_base_lidar
        r1, g1 = full.cast(T)
        r2, g2 = cull.cast(T)
        assert np.array_equal(r1, r2) and np.array_equal(g1, g2)


def _reference_track(t0, p0, chunks):
    """The plain version: concatenate, unwrap yaw against the last stored sample."""
    t, p = [np.array([t0])], [np.asarray(p0, float).reshape(1, 3)]
    for tc, pc in chunks:
        pc = pc.copy()
        last = p[-1][-1, 2]
        pc[:, 2] = last + np.unwrap(np.concatenate([[last], pc[:, 2]]))[1:] - last
        t.append(tc)
        p.append(pc)
    return np.concatenate(t), np.concatenate(p)


def test_planar_track_buffer_matches_the_plain_version():
    rs = np.random.default_rng(2)
    tr = PlanarTrack(0.0, np.array([1.0, 2.0, 3.1]))
    chunks, t = [], 0.0
    for _ in range(300):
        k = int(rs.integers(1, 5))
        tc = t + np.cumsum(rs.uniform(0.01, 0.1, k))
        pc = np.column_stack([rs.normal(size=k), rs.normal(size=k),
                              rs.uniform(-np.pi, np.pi, k)])
        t = float(tc[-1])
        chunks.append((tc, pc))
        tr.append(tc, pc)
    tref, pref = _reference_track(0.0, [1.0, 2.0, 3.1], chunks)
    tb, pb = tr.arrays()
    assert np.array_equal(tb, tref) and np.array_equal(pb, pref)
    tr.trim_before(t - 1.0)
    k = max(int(np.searchsorted(tref, t - 1.0, side="right")) - 1, 0)
    q = rs.uniform(t - 1.5, t + 0.5, 50)  # also outside the kept range (clamped)
    want = np.column_stack([np.interp(q, tref[k:], pref[k:, j]) for j in range(3)])
    assert np.array_equal(tr.at(q), want)
    assert np.array_equal(tr.last, pref[-1])


def test_tracker_caches_equal_fresh_computations():
    env = RelockEnv(**{**ENV_SPECS["relock/Warehouse-v0"], "time_budget_s": 30.0})
    env.reset(seed=0)
    tr = env.tracker
    for k in range(30):
        env.step(np.array([1.0, 0.1 if k > 15 else 0.0], np.float32))
        g, terms = tr.guess_pos_m(), tr.logdet_terms(env._floor_std())
        tr._guess = tr._logdet = None
        assert np.array_equal(g, tr.guess_pos_m(), equal_nan=True)
        assert np.array_equal(terms, tr.logdet_terms(env._floor_std()))
        obs = env._observation()
        env._sector_cache = None
        env._sector_out = None
        assert np.array_equal(obs, env._observation())
    assert tr.heard.any() and np.isfinite(tr.pos_m).any()


def test_free_disc_collision_short_cut_agrees_with_the_footprint(lab):
    rs = np.random.default_rng(4)
    lab._free = None
    xy = np.array([lab.pose0[:2]])
    for _ in range(2000):
        xy = xy + rs.normal(0.0, 0.05, (1, 2))
        if rs.random() < 0.05:
            xy = rs.uniform(0.0, lab.room_m, (1, 2))
        pts = xy + rs.normal(0.0, 0.01, (3, 2))
        assert np.array_equal(lab._hits(pts), lab.footprint.hits(pts))


def _chain_sums_loop(x, rho_in, start, n_k):
    """The recurrence written out per track (reference)."""
    fwd, bwd = x.copy(), x.copy()
    for s, n in zip(start, n_k):
        for i in range(s + 1, s + n):
            fwd[i] += rho_in[i] * fwd[i - 1]
        for i in range(s + n - 2, s - 1, -1):
            bwd[i] += rho_in[i + 1] * bwd[i + 1]
    return fwd + bwd - x


def test_chain_sums_equal_the_per_track_recurrence():
    from relock.calibration import _chain_sums

    rs = np.random.default_rng(5)
    n_k = rs.integers(1, 40, 25)
    start = np.concatenate([[0], np.cumsum(n_k)[:-1]])
    M = int(n_k.sum())
    x = rs.normal(size=(M, 6))
    rho = rs.uniform(0.0, 1.0, M)
    rho[start] = 0.0
    assert np.array_equal(_chain_sums(x, rho, start, n_k), _chain_sums_loop(x, rho, start, n_k))


def test_sector_reuse_equals_a_fresh_computation_along_a_slow_drive():
    env = RelockEnv(**{**ENV_SPECS["relock/Lab-v0"], "time_budget_s": 40.0,
                       "decision_period_s": 0.05})
    env.reset(seed=2)
    reused = 0
    for k in range(600):
        env.step(np.array([1.0, 0.3 if k % 200 > 150 else 0.0], np.float32))
        est = env.pose_estimate()
        before = env._sector_out
        got = env._sectors(est)
        reused += env._sector_out is before
        env._sector_out = None
        assert np.array_equal(got, env._sectors(est))
    assert reused > 0
