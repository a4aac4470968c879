"""The env's compiled kernels (numba) give what the numpy path gives: the antenna poses the
reader asks for along the true track, and whole seeded episodes' reads."""

import numpy as np
import pytest

from relock.backend import numba_available
from sim.envs import ENV_SPECS, LAB_ID
from sim.envs.relock_env import RelockEnv
from sim.envs.sensing import ReadFeed

pytestmark = pytest.mark.skipif(not numba_available(), reason="numba is not installed")


def test_antenna_poses_along_the_track_equal_numpy():
    env = RelockEnv(**ENV_SPECS[LAB_ID])
    env.reset(seed=0)
    for _ in range(12):
        env.step(np.array([1.0, 0.4], np.float32))
    u = env.unwrapped
    feeds = {be: ReadFeed(u.scene, np.random.default_rng(0), u.motion, u.tracker, backend=be)
             for be in ("numpy", "numba")}
    t, _ = u.motion.gt.arrays()
    q = np.linspace(t[0] - 1.0, t[-1] + 1.0, 400)          # clamped at both ends too
    col = np.arange(q.size) % len(u.scene.antenna_ids)
    pa, Ra = feeds["numpy"].at_columns(q, col)
    pb, Rb = feeds["numba"].at_columns(q, col)
    np.testing.assert_allclose(pb, pa, rtol=0, atol=1e-12)
    np.testing.assert_allclose(Rb, Ra, rtol=0, atol=1e-12)
    assert np.ptp(pa[:, 0]) > 0.005                  # the robot moved (the track kept)


@pytest.mark.parametrize("backend", ["numba"])
def test_episode_reads_equal_numpy_with_the_estimator_on_numpy(monkeypatch, backend):
    """With the estimator's arithmetic fixed (numpy), the simulator's kernels (MAC walk,
    report, antenna poses, tracker bookkeeping) leave a 0.05 s episode's reads, rewards
    and observations bit for bit as they were."""
    import relock.autocorrelation
    import relock.fit
    import relock.initial
    import relock.solver

    for mod in (relock.solver, relock.fit, relock.initial, relock.autocorrelation):
        monkeypatch.setattr(mod, "use_numba", lambda b: False)

    def episode(radio: str):
        runs = []
        monkeypatch.setenv("RELOCK_BACKEND", radio)
        env = RelockEnv(**{**ENV_SPECS[LAB_ID], "decision_period_s": 0.05})
        obs, _ = env.reset(seed=3)
        for i in range(160):
            a = np.array([1.0, 0.3 * np.sin(i / 20)], np.float32)
            obs, rew, *_ = env.step(a)
            runs.append((obs.copy(), rew))
        return runs, env.unwrapped.feed.reads_total

    (a, na), (b, nb) = episode("numpy"), episode(backend)
    assert na == nb and na > 100
    for (oa, ra), (ob, rb) in zip(a, b):
        np.testing.assert_array_equal(oa, ob)
        assert ra == rb


def test_kinematic_motion_into_a_wall_equals_numpy(monkeypatch):
    """1 s decisions (50 substeps each) driving and turning until the footprint hits
    something: the same poses, the same collision step, the same distance (to rounding)."""
    out = {}
    for be in ("numpy", "numba"):
        monkeypatch.setenv("RELOCK_BACKEND", be)
        env = RelockEnv(**ENV_SPECS[LAB_ID], max_speed_mps=0.4, max_turn_rad_s=0.5)
        env.reset(seed=2)
        u = env.unwrapped
        assert u.motion.compiled == (be == "numba")
        hist = []
        for i in range(120):
            _, _, term, trunc, info = env.step(np.array([1.0, 0.25 * np.cos(i / 7)],
                                                        np.float32))
            hist.append((u.motion.pose.copy(), info["collided"], info["distance_m"]))
            if term or trunc:
                break
        out[be] = hist
    a, b = out["numpy"], out["numba"]
    assert len(a) == len(b) and any(h[1] for h in a)
    for (pa, ca, da), (pb, cb, db) in zip(a, b):
        np.testing.assert_allclose(pb, pa, rtol=0, atol=1e-12)
        assert ca == cb and abs(da - db) < 1e-12


def test_planner_paths_and_actions_equal_numpy(monkeypatch):
    """The planner's predicted paths (the heading loop integrated by exact arcs) compiled:
    the same actions over a 0.05 s episode, with lanes and without."""
    import relock.autocorrelation
    import relock.fit
    import relock.initial
    import relock.solver
    from sim.policies.planner import InfoPlanner

    for mod in (relock.solver, relock.fit, relock.initial, relock.autocorrelation):
        monkeypatch.setattr(mod, "use_numba", lambda b: False)   # the estimator on numpy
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
