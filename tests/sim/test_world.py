"""World building from scenarios: names, groups, materials, tags and antenna frames."""

import mujoco
import numpy as np
import pytest

import scenarios
from sim import world as W
from sim.robot import antenna_rotation
from sim.seeding import rngs


@pytest.fixture(scope="module")
def lab():
    sc = scenarios.load("default")
    return sc, W.build(sc, rngs(sc.seed)["layout"])


def test_radio_geoms_group_and_materials(lab):
    sc, w = lab
    m = w.model
    floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    assert floor >= 0 and m.geom_type[floor] == mujoco.mjtGeom.mjGEOM_PLANE
    radio = np.flatnonzero(m.geom_group == W.RADIO_GEOM_GROUP)
    assert len(radio) == len(scenarios.solids(sc)) + 1  # + floor
    for g in radio:
        mat = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_MATERIAL, m.geom_matid[g])
        assert mat.startswith("rf_") and mat[3:] in scenarios.MATERIALS
        assert mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)
    robot = m.body_rootid[m.geom_bodyid] == w.base_body_id
    assert not np.any(m.geom_group[robot] == W.RADIO_GEOM_GROUP)
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST


def test_everything_named_and_steps_without_warnings(lab):
    sc, w = lab
    m = w.model
    for i in range(m.ngeom):
        assert mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, i)
    for i in range(1, m.nbody):
        assert mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, i)
    d = mujoco.MjData(m)
    d.qpos[:] = w.data.qpos
    d.ctrl[:] = 1.0
    mujoco.mj_step(m, d, nstep=int(1.0 / m.opt.timestep))
    assert np.all(d.warning.number == 0)


def test_tag_sites_match_layout(lab):
    sc, w = lab
    layout = scenarios.tag_layout(sc, rngs(sc.seed)["layout"])
    assert w.tag_ids == layout.ids and len(w.tag_ids) == 100
    np.testing.assert_allclose(w.data.site_xpos[w.tag_site_ids], layout.pos_m, atol=1e-9)
    R = w.data.site_xmat[w.tag_site_ids].reshape(-1, 3, 3)
    np.testing.assert_allclose(R, layout.R_world_tag, atol=1e-9)
    for t, sid in zip(w.tag_ids, w.tag_site_ids):
        assert mujoco.mj_id2name(w.model, mujoco.mjtObj.mjOBJ_SITE, sid) == f"tag_{t}"


def test_antenna_frames_follow_the_base(lab):
    sc, w = lab
    assert w.antenna_ids == ["1", "2", "3", "4"]
    pos, R = w.antenna_poses()
    T_wb = w.T_world_base()
    for k, a in enumerate(w.antenna_ids):
        T = T_wb @ w.T_base_antenna_true[a]  # the sites are the true phase centres
        np.testing.assert_allclose(pos[k], T[:3, 3], atol=1e-9)
        np.testing.assert_allclose(R[k], T[:3, :3], atol=1e-9)
        believed = (T_wb @ w.T_base_antenna[a])[:3, 3]
        assert believed[2] == pytest.approx(sc.robot.antennas[k].height_m, abs=1e-3)
        depth = sc.robot.calibration.phase_centre_depth_m  # behind the believed one
        np.testing.assert_allclose(pos[k], believed - depth * R[k][:, 2], atol=1e-9)
    x, y, yaw = w.base_planar()
    np.testing.assert_allclose([x, y], w.route_xy[0], atol=1e-9)
    p, R_l = w.lidar_pose()
    np.testing.assert_allclose(p, (T_wb @ w.T_base_lidar)[:3, 3], atol=1e-9)


def test_scenario_mounts_regenerate_antenna_sites():
    base = scenarios.load("single_v").model_dump()
    ants = [dict(id="a", height_m=0.8, side="right", yaw_deg=10.0, tilt_deg=20.0, x_m=0.05),
            dict(id="b", height_m=1.6, side="front", tilt_deg=-40.0)]
    sc = scenarios.from_dict(dict(base, robot=dict(base["robot"], antennas=ants)))
    w = W.build(sc, rngs(1)["layout"])
    assert w.antenna_ids == ["a", "b"]
    assert mujoco.mj_name2id(w.model, mujoco.mjtObj.mjOBJ_SITE, "antenna_1") < 0
    w.set_base_planar(2.0, 2.0, 0.0)
    pos, R = w.antenna_poses()
    bore = R[:, :, 2]
    az = np.deg2rad(-90 + 10)
    el = np.deg2rad(20)
    np.testing.assert_allclose(bore[0], [np.cos(el) * np.cos(az), np.cos(el) * np.sin(az),
                                         np.sin(el)], atol=1e-9)
    np.testing.assert_allclose(bore[1], [np.cos(np.deg2rad(40)), 0, -np.sin(np.deg2rad(40))],
                               atol=1e-9)
    depth = sc.robot.calibration.phase_centre_depth_m
    assert pos[0, 2] == pytest.approx(0.8 - depth * bore[0, 2])
    assert pos[1, 2] == pytest.approx(1.6 - depth * bore[1, 2])
    for side in ("left", "right", "front", "back"):
        Ra = antenna_rotation(side, 5.0, -25.0)
        np.testing.assert_allclose(Ra.T @ Ra, np.eye(3), atol=1e-12)
        assert np.linalg.det(Ra) == pytest.approx(1.0)


def test_warehouse_builds_with_every_tag():
    sc = scenarios.load("warehouse")
    w = W.build(sc, rngs(sc.seed)["layout"])
    assert len(w.tag_ids) >= 1000 and len(set(w.tag_ids)) == len(w.tag_ids)
    assert w.model.nsite >= len(w.tag_ids) + 5


@pytest.mark.slow
def test_warehouse_large_builds_with_every_tag():
    sc = scenarios.load("warehouse_large")
    w = W.build(sc, rngs(sc.seed)["layout"])
    assert len(w.tag_ids) >= 10_000 and len(set(w.tag_ids)) == len(w.tag_ids)
    assert w.model.nsite >= len(w.tag_ids) + 8
    assert list(w.antenna_ids) == [str(k) for k in range(1, 9)]
    # the lidar sees one box per rack level, not every carton
    assert w.lidar_model.ngeom < w.model.ngeom / 5

