"""Lidar: analytic ranges in a tiny scene, noise/dropout statistics, never sees the robot."""

import numpy as np
import pytest

import scenarios
from sim import world as W
from sim.seeding import rngs
from sim.sensors.lidar import Lidar, ray_directions

ROOM = (6.0, 4.0, 3.0)
BOX = dict(name="crate", center_m=(4.5, 1.0, 0.5), size_m=(0.6, 0.8, 1.0), material="wood")


def _tiny(lidar=None, boxes=(BOX,)):
    lidar = lidar or {}
    return scenarios.from_dict(dict(
        name="tiny", duration_s=1.0,
        space=dict(room=dict(size_m=ROOM, ceiling=False), clutter=list(boxes)),
        robot=dict(lidar=dict(dict(beams=360, channels=1, fov_h_deg=360.0, range_noise_m=0.0,
                                   dropout=0.0, systematic_m=0.0, range_10pct_m=0.0, spot_mrad=0.0,
                                   rolling=False, max_range_m=20.0, height_m=0.5, x_m=0.0),
                              **lidar)),
        route=dict(kind="straight", start_m=(2.0, 1.0), length_m=1.0)))


def _analytic_planar(p, dirs):
    """Distance along planar rays from p (3,) to the room walls / BOX, (R,)."""
    t = np.full(len(dirs), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for axis, lo, hi in ((0, 0.0, ROOM[0]), (1, 0.0, ROOM[1])):
            dv = dirs[:, axis]
            tt = np.where(dv > 0, (hi - p[axis]) / dv, np.where(dv < 0, (lo - p[axis]) / dv,
                                                                  np.inf))
            t = np.minimum(t, tt)
        c, h = np.asarray(BOX["center_m"]), np.asarray(BOX["size_m"]) / 2
        t0 = (c - h - p) / dirs
        t1 = (c + h - p) / dirs
        tmin = np.nanmax(np.minimum(t0, t1)[:, :2], axis=1)
        tmax = np.nanmin(np.maximum(t0, t1)[:, :2], axis=1)
        hit = (tmax >= tmin) & (tmin > 0)
    return np.where(hit, np.minimum(t, tmin), t)


@pytest.mark.parametrize("use_proxies", [True, False])
def test_planar_ranges_match_geometry(use_proxies):
    sc = _tiny()
    w = W.build(sc, rngs(0)["layout"])
    w.set_base_planar(2.0, 1.0, 0.3)
    lidar = Lidar(w, sc.robot.lidar, rngs(0)["lidar"], use_proxies=use_proxies)
    r, gid = lidar.cast()
    T = w.T_world_base() @ w.T_base_lidar
    dirs_w = lidar.dirs_lidar @ T[:3, :3].T
    expect = _analytic_planar(T[:3, 3], dirs_w)
    assert np.all(r > 0)
    np.testing.assert_allclose(r, expect, atol=1e-6)  # ≪ 1 mm
    # the beam straight at the crate (world +x) hits its near face at x = 4.2
    k = int(np.argmin(np.abs(np.arctan2(dirs_w[:, 1], dirs_w[:, 0]))))
    assert r[k] * dirs_w[k, 0] == pytest.approx(4.2 - 2.0, abs=1e-6)
    # points are reported in the lidar frame: planar → z = 0, ranges preserved
    pts = lidar.scan()
    np.testing.assert_allclose(np.linalg.norm(pts, axis=1), r, atol=1e-5)
    assert np.all(pts[:, 2] == 0)


def test_3d_floor_hits_match_height():
    sc = _tiny(dict(channels=16, fov_v_deg=60.0), boxes=())
    w = W.build(sc, rngs(0)["layout"])
    w.set_base_planar(3.0, 2.0, 0.7)  # room centre: walls ≥ 2 m away
    lidar = Lidar(w, sc.robot.lidar, rngs(0)["lidar"])
    r, _ = lidar.cast()
    d = lidar.dirs_lidar
    down = d[:, 2] < -0.3
    # z of the sensor / sin(depression) for rays that reach the floor inside the room
    np.testing.assert_allclose(r[down], 0.5 / -d[down, 2], atol=1e-6)


def test_noise_dropout_and_max_range_statistics():
    sc = _tiny(dict(beams=2000, range_noise_m=0.02, dropout=0.1, max_range_m=3.0))
    w = W.build(sc, rngs(0)["layout"])
    w.set_base_planar(2.0, 1.0, 0.0)
    clean = Lidar(w, sc.robot.lidar.model_copy(update=dict(range_noise_m=0.0, dropout=0.0)),
                  rngs(0)["lidar"])
    r0, _ = clean.cast()
    noisy = Lidar(w, sc.robot.lidar, np.random.default_rng(5))
    n_valid = np.sum((r0 > 0) & (r0 <= 3.0))
    counts, errs = [], []
    for _ in range(20):
        pts = noisy.scan()
        counts.append(len(pts))
        rn = np.linalg.norm(pts, axis=1)
        assert rn.max() <= 3.0 + 0.2
        # match each point to its beam by azimuth
        az = np.arctan2(pts[:, 1], pts[:, 0]) % (2 * np.pi)
        k = np.round(az / (2 * np.pi / 2000)).astype(int) % 2000
        errs.append(rn - r0[k])
    frac = np.mean(counts) / n_valid
    assert frac == pytest.approx(0.9, abs=0.02)
    e = np.concatenate(errs)
    assert np.std(e) == pytest.approx(0.02, rel=0.1)
    assert abs(np.mean(e)) < 0.002


@pytest.mark.parametrize("use_proxies", [True, False])
def test_never_sees_itself(use_proxies):
    sc = _tiny(dict(channels=64, fov_v_deg=180.0, beams=180, min_range_m=0.0), boxes=())
    w = W.build(sc, rngs(0)["layout"])
    lidar = Lidar(w, sc.robot.lidar, rngs(0)["lidar"], use_proxies=use_proxies)
    r, gid = lidar.cast()
    hit = gid >= 0
    assert hit.mean() > 0.45  # the floor and walls (no ceiling: the upper rays escape)
    m = w.model if not use_proxies else w.lidar_model
    if not use_proxies:
        bodies = m.geom_bodyid[gid[hit]]
        assert not np.any(np.isin(bodies, w.robot_body_ids))
    # the robot's mast, chassis and wheels are within 0.5 m of the sensor: nothing that close
    assert r[hit].min() > 0.45


def _yaw(a):
    T = np.eye(4)
    T[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    return T


def test_ray_directions_layout():
    cfg = _tiny(dict(channels=4, beams=90, fov_v_deg=20.0)).robot.lidar
    d = ray_directions(cfg)
    assert d.shape == (360, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    el = np.rad2deg(np.arcsin(d[:, 2]))
    np.testing.assert_allclose(np.unique(np.round(el, 6)), [-10, -10 / 3, 10 / 3, 10], atol=1e-6)


def test_scan_caster_in_another_process_gives_the_same_scans():
    """A pickled ScanCaster (what a helper process gets) casts the lidar's own scans."""
    import pickle

    sc = scenarios.load("default")
    w = W.build(sc, rngs(0)["layout"])
    lidar = Lidar(w, sc.robot.lidar, np.random.default_rng(4))
    poses, noise, keep, ref = [], [], [], []
    for k in range(3):
        w.set_base_planar(2.0 + 0.5 * k, 1.0, 0.4 * k)
        T = w.T_world_base() @ w.T_base_lidar
        Ts = np.stack([T, T @ _yaw(0.01)])[: 1 + int(sc.robot.lidar.rolling)]
        Ts = np.repeat(Ts, 6, axis=0) if sc.robot.lidar.rolling else Ts
        nz, kp = lidar.draw_noise()
        r, g = lidar.cast_rolling(Ts)
        poses.append(Ts), noise.append(nz), keep.append(kp)
        ref.append(lidar.points(r, g, nz, kp, Ts))
    caster = pickle.loads(pickle.dumps(lidar.caster()))
    got = caster.points(np.array(poses), np.array(noise), np.array(keep))
    for a, b in zip(got, ref):
        np.testing.assert_array_equal(a, b)
    assert Lidar(w, sc.robot.lidar, np.random.default_rng(4), use_proxies=False).caster() is None


def _one_wall(material="concrete", yaw_deg=0.0, x=4.0, **lidar):
    """A room of `material` walls with one big box wall at x (rotated by yaw_deg)."""
    box = dict(name="wall_box", center_m=(x, 2.0, 1.0), size_m=(0.2, 3.0, 2.0),
               yaw_deg=yaw_deg, material=material)
    sc = _tiny(dict(dict(beams=720), **lidar), boxes=(box,))
    return sc.model_copy(update={"space": sc.space.model_copy(update={
        "room": sc.space.room.model_copy(update={"wall_material": material})})})


def _beam_towards(lidar, T, direction):
    d = lidar.dirs_lidar @ T[:3, :3].T
    return int(np.argmax(d @ np.asarray(direction, float)))


def test_spot_bias_is_r_tan_i_times_half_the_spot():
    """A beam hitting a wall at incidence i reads short by r·tan(i)·spot/2 (leading edge)."""
    sc = _one_wall(yaw_deg=30.0, spot_mrad=14.4)
    w = W.build(sc, rngs(0)["layout"])
    w.set_base_planar(2.0, 2.0, 0.0)
    lidar = Lidar(w, sc.robot.lidar, rngs(0)["lidar"])
    T = w.T_world_base() @ w.T_base_lidar
    r, g = lidar.cast(T)
    k = _beam_towards(lidar, T, (1.0, 0.0, 0.0))
    pts = lidar.points(r, g, np.zeros(lidar.n_rays), np.ones(lidar.n_rays), T[None])
    clean = _tiny(dict(beams=720), boxes=()).robot.lidar  # no spot: the same beam's geometry
    assert clean.spot_mrad == 0.0
    rng_k = np.linalg.norm(pts, axis=1)
    az = np.arctan2(pts[:, 1], pts[:, 0])
    j = int(np.argmin(np.abs(az - np.arctan2(*lidar.dirs_lidar[k, 1::-1]))))
    i = np.deg2rad(30.0)
    assert rng_k[j] == pytest.approx(r[k] - r[k] * np.tan(i) * 7.2e-3, abs=1e-5)


def test_dark_far_surfaces_drop_out_and_metal_glints_only_near_normal():
    # 10 % remission returns out to range_10pct_m at normal incidence: concrete (0.35) to
    # 8·sqrt(3.5) ≈ 15 m, so a wall 2 m away returns; bare metal (0.05) only to 5.7 m and
    # not at all beyond the glint at grazing angles far away
    for material, expect_far in (("concrete", True), ("metal", False)):
        sc = _one_wall(material=material, x=4.0, range_10pct_m=2.0)
        w = W.build(sc, rngs(0)["layout"])
        w.set_base_planar(2.0, 2.0, 0.0)
        lidar = Lidar(w, sc.robot.lidar, rngs(0)["lidar"])
        T = w.T_world_base() @ w.T_base_lidar
        r, g = lidar.cast(T)
        pts = lidar.points(r, g, np.zeros(lidar.n_rays), np.ones(lidar.n_rays), T[None])
        ahead = np.abs(np.arctan2(pts[:, 1], pts[:, 0])) < np.deg2rad(1.0)
        # the wall 1.9 m ahead at normal incidence: concrete ρ/r² = 0.097 > 0.1/4; metal glints
        assert ahead.sum() >= 1, material
        az = np.abs(np.arctan2(pts[:, 1], pts[:, 0]))
        # the side walls 2 m away at 10-40° incidence: concrete returns, metal does not
        side = (az > np.deg2rad(50.0)) & (az < np.deg2rad(80.0))
        assert (side.sum() > 10) == expect_far, material


def test_material_bias_is_fixed_per_run_and_scaled_by_systematic_m():
    sc = _one_wall(systematic_m=0.03)
    w = W.build(sc, rngs(0)["layout"])
    biases = [Lidar(w, sc.robot.lidar, np.random.default_rng(s)).surfaces.bias_m
              for s in range(300)]
    b = np.array([x[x != 0][0] for x in biases])  # the first biased geom's material
    assert np.std(b) == pytest.approx(0.03, rel=0.15) and abs(np.mean(b)) < 0.006
    lid = Lidar(w, sc.robot.lidar, np.random.default_rng(1))
    T = w.T_world_base() @ w.T_base_lidar
    r, g = lid.cast(T)
    one = lid.points(r, g, np.zeros(lid.n_rays), np.ones(lid.n_rays), T[None])
    two = lid.points(r, g, np.zeros(lid.n_rays), np.ones(lid.n_rays), T[None])
    np.testing.assert_array_equal(one, two)  # the same run, the same bias


def test_rolling_scan_sectors_use_their_own_poses():
    """A turning robot: each sector is cast from the pose of its moment; a snapshot from one."""
    from sim.motion import poses_at
    from sim.sensors.lidar import ROLLING_SECTORS, ray_sectors, sector_time_fractions

    cfg = _tiny(dict(rolling=True, fov_h_deg=270.0, beams=810)).robot.lidar
    f = sector_time_fractions(cfg)
    assert f.shape == (ROLLING_SECTORS,) and np.all(np.diff(f) > 0) and f[-1] < 0.75
    s = ray_sectors(cfg)
    assert s.min() == 0 and s.max() == ROLLING_SECTORS - 1 and np.all(np.diff(s) >= 0)
    # pose log: turning at 1 rad/s, moving along x at 1 m/s, logged at 50 Hz
    t_log = np.arange(0, 1.0001, 0.02)
    T = np.tile(np.eye(4), (len(t_log), 1, 1))
    T[:, 0, 3] = t_log
    T[:, 0, 0] = T[:, 1, 1] = np.cos(t_log)
    T[:, 1, 0], T[:, 0, 1] = np.sin(t_log), -np.sin(t_log)
    q = poses_at(t_log, T, np.array([0.31, 0.5, 2.0]))
    np.testing.assert_allclose(q[:, 0, 3], [0.31, 0.5, 1.0])  # linear position, clamped
    assert np.arctan2(q[0, 1, 0], q[0, 0, 0]) == pytest.approx(0.32)  # nearer logged pose
    sc = _tiny(dict(rolling=True))
    w = W.build(sc, rngs(0)["layout"])
    lidar = Lidar(w, sc.robot.lidar, rngs(0)["lidar"])
    w.set_base_planar(2.0, 1.0, 0.0)
    T0 = w.T_world_base() @ w.T_base_lidar
    same = np.repeat(T0[None], ROLLING_SECTORS, axis=0)
    np.testing.assert_array_equal(lidar.cast_rolling(same)[0], lidar.cast(T0)[0])
    moved = same.copy()
    moved[6:, 0, 3] += 0.5  # the second half of the sweep half a metre further on
    r1, _ = lidar.cast_rolling(moved)
    r0, _ = lidar.cast(T0)
    late = ray_sectors(sc.robot.lidar) >= 6
    assert np.all(r1[~late] == r0[~late]) and np.any(r1[late] != r0[late])
