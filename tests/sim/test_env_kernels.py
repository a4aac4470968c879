"""The env's compiled kernels (numba) give what the numpy path gives, for one robot and for
the vector env's n robots per call: the antenna poses the reader asks for along the true
tracks, the motion, and whole seeded episodes' reads and observations."""

import gymnasium as gym
import numpy as np
import pytest

from relock.backend import numba_available
from sim.envs import ENV_SPECS, LAB_ID
from sim.envs.relock_env import RelockEnv
from sim.envs.sensing import ReadFeed

pytestmark = pytest.mark.skipif(not numba_available(), reason="numba is not installed")


def _estimator_on_numpy(monkeypatch):
    import relock.autocorrelation
    import relock.fit
    import relock.initial
    import relock.solver

    for mod in (relock.solver, relock.fit, relock.initial, relock.autocorrelation):
        monkeypatch.setattr(mod, "use_numba", lambda b: False)


def test_antenna_poses_along_the_tracks_equal_numpy():
    """Three robots' tracks, asked at times before, inside and after each (clamped)."""
    envs = gym.make_vec(LAB_ID, num_envs=3, vectorization_mode="vector_entry_point")
    envs.reset(seed=0)
    for i in range(12):
        envs.step(np.array([[1.0, 0.4], [0.5, -0.3], [1.0, 0.1 * (i % 3)]], np.float32))
    core = envs.unwrapped.core
    feeds = {be: ReadFeed(core.scene, core.motion, core.tracker, backend=be)
             for be in ("numpy", "numba")}
    assert not feeds["numpy"].compiled and feeds["numba"].compiled
    gt = core.motion.gt
    t0, t1 = float(gt.t[:, 0].min()), float(gt.t[np.arange(3), gt.cnt - 1].max())
    q = np.linspace(t0 - 1.0, t1 + 1.0, 600)
    q[::7] = gt.t[0, 0]                                 # exactly at a sample too
    row = np.arange(q.size) % 3
    col = (np.arange(q.size) // 3) % len(core.scene.antenna_ids)
    pa, Ra = feeds["numpy"].at_columns(row, q, col)
    pb, Rb = feeds["numba"].at_columns(row, q, col)
    np.testing.assert_allclose(pb, pa, rtol=0, atol=1e-12)
    np.testing.assert_allclose(Rb, Ra, rtol=0, atol=1e-12)
    assert np.ptp(pa[row == 1, 0]) > 0.005              # the robots moved (the tracks kept)
    envs.close()


@pytest.mark.parametrize("n", [1, 3])
def test_episode_reads_equal_numpy_with_the_estimator_on_numpy(monkeypatch, n):
    """With the estimator's arithmetic fixed (numpy), the simulator's kernels (MAC walk,
    report, diffuse clutter, antenna poses, lidar rays, sectors and the observation's
    assembly, tracker bookkeeping) leave a 0.05 s episode's reads,
    rewards and observations bit for bit as they were: the single env, and the vector env's
    robots stepped together."""
    _estimator_on_numpy(monkeypatch)

    def episode(radio: str):
        runs = []
        monkeypatch.setenv("RELOCK_BACKEND", radio)
        if n == 1:
            env = RelockEnv(**{**ENV_SPECS[LAB_ID], "decision_period_s": 0.05})
            assert env.feed.compiled == (radio == "numba")
            obs, _ = env.reset(seed=3)
            for i in range(160):
                a = np.array([1.0, 0.3 * np.sin(i / 20)], np.float32)
                obs, rew, *_ = env.step(a)
                runs.append((obs.copy(), rew))
            return runs, np.array([env.reads_total])
        envs = gym.make_vec(LAB_ID, num_envs=n, vectorization_mode="vector_entry_point",
                            decision_period_s=0.05)
        obs, _ = envs.reset(seed=3)
        for i in range(160):
            a = np.array([[1.0, 0.3 * np.sin(i / 20 + j)] for j in range(n)], np.float32)
            obs, rew, *_ = envs.step(a)
            runs.append((obs.copy(), rew.copy()))
        return runs, envs.unwrapped.core.feed.reads_total.copy()

    (a, na), (b, nb) = episode("numpy"), episode("numba")
    np.testing.assert_array_equal(na, nb)
    assert (na > 100).all()
    for (oa, ra), (ob, rb) in zip(a, b):
        np.testing.assert_array_equal(oa, ob)
        np.testing.assert_array_equal(ra, rb)


def test_kinematic_motion_into_a_wall_equals_numpy(monkeypatch):
    """1 s decisions (50 substeps each) driving and turning until the footprint hits
    something: the same poses, the same collision step, the same distance (to rounding),
    for one robot and for three stepped together (the vector env, no autoreset)."""
    from gymnasium.vector import AutoresetMode

    for n in (1, 3):
        out = {}
        for be in ("numpy", "numba"):
            monkeypatch.setenv("RELOCK_BACKEND", be)
            envs = gym.make_vec(LAB_ID, num_envs=n, vectorization_mode="vector_entry_point",
                                max_speed_mps=0.4, max_turn_rad_s=0.5,
                                autoreset_mode=AutoresetMode.DISABLED)
            envs.reset(seed=2)
            motion = envs.unwrapped.core.motion
            assert motion.compiled == (be == "numba")
            hist = []
            live = np.ones(n, bool)
            for i in range(120):
                a = np.array([[1.0, 0.25 * np.cos(i / 7 + j)] for j in range(n)], np.float32)
                _, _, term, trunc, info = envs.unwrapped.step_robots(a, live)
                hist.append((motion.pose.copy(), info["collided"].copy(),
                             info["distance_m"].copy()))
                live &= ~(term | trunc)
                if not live.any():
                    break
            out[be] = hist
            envs.close()
        a_, b_ = out["numpy"], out["numba"]
        assert len(a_) == len(b_) and any(h[1].any() for h in a_)
        for (pa, ca, da), (pb, cb, db) in zip(a_, b_):
            np.testing.assert_allclose(pb, pa, rtol=0, atol=1e-12)
            np.testing.assert_array_equal(ca, cb)
            np.testing.assert_allclose(db, da, rtol=0, atol=1e-12)


def test_planner_paths_and_actions_equal_numpy(monkeypatch):
    """The planner's predicted paths (the heading loop integrated by exact arcs) compiled:
    the same actions over a 0.05 s episode, with lanes and without."""
    from sim.policies.planner import InfoPlanner

    _estimator_on_numpy(monkeypatch)
    for lanes in (0, 3):
        acts = {}
        for be in ("numpy", "numba"):
            monkeypatch.setenv("RELOCK_BACKEND", be)
            env = RelockEnv(**{**ENV_SPECS[LAB_ID], "decision_period_s": 0.05})
            pol = InfoPlanner(lanes=lanes)
            obs, info = env.reset(seed=4)
            pol.reset(env, info)
            out = []
            for _ in range(60):
                a = pol.act(obs, info)
                out.append(np.asarray(a).copy())
                obs, _, term, trunc, info = env.step(a)
                if term or trunc:
                    break
            acts[be] = out
        assert len(acts["numpy"]) == len(acts["numba"])
        for x, y in zip(acts["numpy"], acts["numba"]):
            np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("env_id", ["relock/Lab-v1", "relock/Warehouse-v1"])
def test_compiled_lidar_rays_equal_mujoco_casts(env_id):
    """The observation's rays cast against the lidar model's boxes (every robot at once)
    give MuJoCo's ranges within the observation's max range (beyond it both read as max),
    from poses all over the room, inside obstacles too."""
    from sim.envs import ENV_SPECS
    from sim.envs.geometry import planar_se3
    from sim.envs.kernels import box_ray_ranges
    from sim.envs.relock_env import RelockEnv

    env = RelockEnv(**ENV_SPECS[env_id])
    ob = env.core.observer
    assert ob.boxes is not None and ob.boxes[0].shape[0] > 10
    rng = np.random.default_rng(1)
    room = env.core.scene.room_m
    n = 200
    P = np.column_stack([rng.uniform(0.3, room[0] - 0.3, n), rng.uniform(0.3, room[1] - 0.3, n),
                         rng.uniform(-4, 4, n)])
    T = planar_se3(P) @ env.core.scene.world.T_base_lidar
    got = box_ray_ranges(np.ascontiguousarray(T[:, :3, 3]), np.ascontiguousarray(T[:, :3, :3]),
                         ob.lidar.dirs_lidar, *ob.boxes)
    want = np.stack([ob.lidar.cast(t)[0] for t in T])
    mx = ob.lidar_cfg.max_range_m

    def capped(r):
        return np.where((r < 0) | (r > mx), mx, r)

    near = want[(want >= 0) & (want < mx)]
    assert near.size > 0.3 * want.size
    np.testing.assert_allclose(capped(got), capped(want), rtol=0, atol=1e-9)
