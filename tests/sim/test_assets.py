"""Robot assets (Menagerie conventions): compile, step 1 s warning-free, everything named."""

import mujoco
import numpy as np
import pytest

from sim.robot import ROBOT_XML, SCENE_XML

OBJ = [
    (mujoco.mjtObj.mjOBJ_BODY, "nbody"),
    (mujoco.mjtObj.mjOBJ_JOINT, "njnt"),
    (mujoco.mjtObj.mjOBJ_GEOM, "ngeom"),
    (mujoco.mjtObj.mjOBJ_SITE, "nsite"),
    (mujoco.mjtObj.mjOBJ_ACTUATOR, "nu"),
    (mujoco.mjtObj.mjOBJ_SENSOR, "nsensor"),
    (mujoco.mjtObj.mjOBJ_MATERIAL, "nmat"),
    (mujoco.mjtObj.mjOBJ_KEY, "nkey"),
]


@pytest.fixture(params=[ROBOT_XML, SCENE_XML], ids=["robot", "scene"])
def model(request):
    return mujoco.MjModel.from_xml_path(str(request.param))


def test_compiles_with_implicitfast(model):
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST


def test_everything_named(model):
    for kind, count in OBJ:
        first = 1 if kind == mujoco.mjtObj.mjOBJ_BODY else 0  # body 0 is the world
        for i in range(first, getattr(model, count)):
            assert mujoco.mj_id2name(model, kind, i), f"unnamed {kind.name} {i}"
    for name, kind in [("base", mujoco.mjtObj.mjOBJ_BODY),
                       ("left_wheel", mujoco.mjtObj.mjOBJ_JOINT),
                       ("right_wheel", mujoco.mjtObj.mjOBJ_JOINT),
                       ("left_wheel", mujoco.mjtObj.mjOBJ_ACTUATOR),
                       ("right_wheel", mujoco.mjtObj.mjOBJ_ACTUATOR),
                       ("lidar", mujoco.mjtObj.mjOBJ_SITE), ("home", mujoco.mjtObj.mjOBJ_KEY)]:
        assert mujoco.mj_name2id(model, kind, name) >= 0, name
    for i in range(1, 5):
        assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f"antenna_{i}") >= 0


def test_robot_geoms_never_in_radio_group(model):
    base = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "base")
    robot = model.body_rootid[model.geom_bodyid] == base
    assert robot.sum() > 5
    assert not np.any(model.geom_group[robot] == 3)


def test_steps_one_second_without_warnings(model):
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    data.ctrl[:] = [3.0, 4.0]  # drive forward while turning left
    n = int(round(1.0 / model.opt.timestep))
    mujoco.mj_step(model, data, nstep=n)
    assert data.time == pytest.approx(1.0)
    assert np.all(data.warning.number == 0), data.warning.number
    assert np.all(np.isfinite(data.qpos))
    if model.ngeom and mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor") >= 0:
        # on the scene's floor: the base stays on the floor and drives forward
        assert abs(data.qpos[2]) < 0.005
        assert data.qpos[0] > 0.1


def test_home_antennas_tilted_towards_the_middle():
    model = mujoco.MjModel.from_xml_path(str(ROBOT_XML))
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    mujoco.mj_forward(model, data)
    heights, tilts = [], []
    for i in range(1, 5):
        s = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f"antenna_{i}")
        R = data.site_xmat[s].reshape(3, 3)
        z = R[:, 2]
        heights.append(data.site_xpos[s, 2])
        tilts.append(np.rad2deg(np.arcsin(z[2])))
        assert z[1] > 0.8  # looks to the left (+y)
        assert abs(R[2, 0]) < 1e-9  # reference axis horizontal
    np.testing.assert_allclose(heights, [0.63, 1.07, 1.53, 1.93], atol=1e-9)
    np.testing.assert_allclose(tilts, [30.0, 15.0, -15.0, -30.0], atol=1e-4)
