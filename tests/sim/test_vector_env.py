"""The native vector env (`relock/*` vector entry point): equal to gymnasium's SyncVectorEnv of
single envs with the same seeds, across autoresets; the checker; options; rendering; info."""

import re

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

import sim  # noqa: F401  (registers the relock envs)
from relock.backend import numba_available
from sim.envs import ENV_SPECS, LAB_ID
from sim.envs.relock_env import EnvError, RelockEnv
from sim.envs.vector import RelockVectorEnv

RELOCK_IDS = sorted(k for k in gym.registry if k.startswith("relock/"))
#: fast, short, lively episodes: collisions and time-outs end them at different steps
LIVELY = dict(time_budget_s=8.0, max_speed_mps=0.3, max_turn_rad_s=1.0, start_jitter_m=0.3,
              start_jitter_deg=20.0)


def compare_runs(vec, ref, steps: int, seed: int, rtol: float = 1e-7) -> int:
    """Step both vector envs with the same random actions; assert equal observations,
    rewards, terminations, truncations and infos (values where the masks say); returns the
    number of episode ends seen."""
    o1, i1 = vec.reset(seed=seed)
    o2, i2 = ref.reset(seed=seed)
    np.testing.assert_allclose(o1, o2, rtol=rtol, atol=1e-6)
    same_info(i1, i2, rtol)
    rs = np.random.default_rng(seed)
    ends = 0
    for _ in range(steps):
        a = rs.uniform(-1.0, 1.0, (vec.num_envs, 2)).astype(np.float32)
        a[:, 0] = np.maximum(a[:, 0], 0.2)  # mostly driving: collisions happen
        o1, r1, te1, tr1, i1 = vec.step(a)
        o2, r2, te2, tr2, i2 = ref.step(a)
        np.testing.assert_allclose(o1, o2, rtol=rtol, atol=1e-6)
        np.testing.assert_allclose(r1, r2, rtol=rtol, atol=1e-9)
        assert np.array_equal(te1, te2) and np.array_equal(tr1, tr2)
        same_info(i1, i2, rtol)
        ends += int(np.count_nonzero(te1 | tr1))
    return ends


def same_info(a: dict, b: dict, rtol: float) -> None:
    for k, v in b.items():
        if k.startswith("_"):
            assert np.array_equal(a[k], v), k
            continue
        m = b["_" + k]
        if k == "final_info":
            same_info(a[k], v, rtol)
            continue
        if k == "final_obs":
            for x, y in zip(a[k][m], v[m]):
                np.testing.assert_allclose(x, y, rtol=rtol, atol=1e-6)
            continue
        x, y = np.asarray(a[k])[m], np.asarray(v)[m]
        np.testing.assert_allclose(x.astype(float), y.astype(float), rtol=rtol, atol=1e-9,
                                   err_msg=k)


@pytest.mark.slow
@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_vector_env_equals_single_envs_with_the_same_seeds_across_autoresets(mode):
    n = 3
    vec = gym.make_vec(LAB_ID, num_envs=n, vectorization_mode="vector_entry_point",
                       autoreset_mode=mode, **LIVELY)
    ref = gym.make_vec(LAB_ID, num_envs=n, vectorization_mode="sync",
                       vector_kwargs={"autoreset_mode": mode}, **LIVELY)
    assert isinstance(vec.unwrapped, RelockVectorEnv)
    assert vec.metadata["autoreset_mode"] is mode
    assert vec.single_observation_space == ref.single_observation_space
    assert vec.observation_space == ref.observation_space
    assert vec.action_space == ref.action_space
    ends = compare_runs(vec, ref, steps=30, seed=11)
    assert ends >= n  # every robot's episode ended at least once: autoreset was exercised


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_vector_robot_is_the_single_env_with_its_seed(monkeypatch, backend):
    """Robot i of reset(seed=s) plays RelockEnv's episode with seed s + i, step by step, at
    the 0.05 s control period (solves batched across robots), on the numpy reference paths
    and with the compiled kernels (`RELOCK_BACKEND`)."""
    if backend == "numba" and not numba_available():
        pytest.skip("numba is not installed")
    monkeypatch.setenv("RELOCK_BACKEND", backend)
    n, kw = 2, dict(time_budget_s=4.0, decision_period_s=0.05)
    vec = RelockVectorEnv(num_envs=n, **ENV_SPECS[LAB_ID], **kw)
    singles = [RelockEnv(**ENV_SPECS[LAB_ID], **kw) for _ in range(n)]
    obs, _ = vec.reset(seed=5)
    for i, e in enumerate(singles):
        o, _ = e.reset(seed=5 + i)
        assert np.array_equal(o, obs[i])
    a = np.array([[1.0, 0.0], [0.6, 0.4]], np.float32)
    for _ in range(40):
        obs, rew, _, _, info = vec.step(a)
        for i, e in enumerate(singles):
            o, r, _, _, inf = e.step(a[i])
            np.testing.assert_allclose(obs[i], o, rtol=1e-7, atol=1e-6)
            assert rew[i] == pytest.approx(r, rel=1e-9, abs=1e-12)
            assert info["reads_total"][i] == inf["reads_total"]
            assert info["n_heard"][i] == inf["n_heard"]
    assert info["n_heard"].min() > 0


@pytest.mark.slow
@pytest.mark.parametrize("env_id", RELOCK_IDS)
def test_check_env_with_rendering_on_every_registered_id(env_id):
    env = gym.make(env_id, time_budget_s=3.0, render_mode="rgb_array").unwrapped
    check_env(env)  # also re-makes the env for every declared render mode


class OneRobot(gym.Env):
    """The vector entry point's single-env equivalent: RelockVectorEnv with one robot (no
    autoreset), seen through the single-env API, for gymnasium's checker."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, cls=RelockVectorEnv, **kw):
        self.vec = cls(num_envs=1, autoreset_mode=AutoresetMode.DISABLED,
                       render_mode="rgb_array", **kw)
        self.observation_space = self.vec.single_observation_space
        self.action_space = self.vec.single_action_space
        self.render_mode = "rgb_array"

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        obs, info = self.vec.reset(seed=seed, options=options)
        return obs[0], {k: v[0] for k, v in info.items() if not k.startswith("_")}

    def step(self, action):
        obs, r, te, tr, info = self.vec.step(np.asarray(action)[None])
        return obs[0], float(r[0]), bool(te[0]), bool(tr[0]), \
            {k: v[0] for k, v in info.items() if not k.startswith("_")}

    def render(self):
        return self.vec.render()[0]


def test_check_env_on_the_vector_entry_points_single_env_equivalent():
    env = OneRobot(**ENV_SPECS[LAB_ID], time_budget_s=3.0)
    check_env(env, skip_close_check=True)


def test_make_vec_vector_entry_point_spaces_and_bad_input():
    envs = gym.make_vec(LAB_ID, num_envs=3, vectorization_mode="vector_entry_point",
                        time_budget_s=2.0)
    u = envs.unwrapped
    assert isinstance(u, RelockVectorEnv) and u.num_envs == 3 and u.spec.id == LAB_ID
    assert envs.observation_space.shape == (3,) + u.single_observation_space.shape
    assert envs.action_space.shape == (3, 2)
    obs, info = envs.reset(seed=0)
    assert obs.shape == (3, 65) and obs.dtype == np.float32 and info["_t_s"].all()
    with pytest.raises(EnvError, match=r"3 rows of 2 finite numbers"):
        envs.step(np.zeros((2, 2)))
    with pytest.raises(EnvError, match="finite"):
        envs.step(np.full((3, 2), np.nan))
    with pytest.raises(EnvError, match="num_envs"):
        RelockVectorEnv(num_envs=0)
    with pytest.raises(EnvError, match="autoreset_mode"):
        RelockVectorEnv(num_envs=1, autoreset_mode="sometimes")
    with pytest.raises(EnvError, match="render_mode"):
        RelockVectorEnv(num_envs=1, render_mode="human")
    with pytest.raises(EnvError, match="step\\(\\) before reset"):
        RelockVectorEnv(num_envs=1, **ENV_SPECS[LAB_ID]).step(np.zeros((1, 2)))


def test_reset_options_are_honoured_or_refused():
    single = RelockEnv(**ENV_SPECS[LAB_ID], time_budget_s=3.0)
    with pytest.raises(EnvError, match=r"unknown option\(s\) \['layout'\]"):
        single.reset(options={"layout": 3})
    single.reset(options={})  # empty: nothing to honour
    vec = RelockVectorEnv(num_envs=3, autoreset_mode="Disabled", **ENV_SPECS[LAB_ID],
                          time_budget_s=3.0)
    with pytest.raises(EnvError, match=r"unknown option\(s\) \['layout'\]"):
        vec.reset(options={"layout": 3})
    with pytest.raises(EnvError, match="reset_mask"):
        vec.reset(options={"reset_mask": np.array([1, 0, 1])})  # not bool
    obs0, _ = vec.reset(seed=1)
    act = np.tile([1.0, 0.0], (3, 1))
    for _ in range(3):
        obs, _, te, tr, info = vec.step(act)
    assert (te | tr).all()
    with pytest.raises(EnvError, match="reset it with reset"):
        vec.step(act)  # DISABLED: the caller resets
    mask = np.array([True, False, True])
    obs, info = vec.reset(options={"reset_mask": mask})
    assert np.array_equal(info["_t_s"], mask)
    assert info["t_s"].tolist() == [0.0, 3.0, 0.0]
    np.testing.assert_array_equal(obs[[0, 2]], obs0[[0, 2]])  # the seeded robots start over
    with pytest.raises(EnvError, match="reset it with reset"):
        vec.step(act)  # robot 1 still ended
    vec.reset(options={"reset_mask": np.array([False, True, False])})
    vec.step(act)


def test_rgb_array_frames_show_the_robot_where_it_is():
    env = RelockEnv(**ENV_SPECS[LAB_ID], time_budget_s=30.0, render_mode="rgb_array",
                    max_speed_mps=0.3)
    env.reset(seed=0)
    f0 = env.render()
    assert f0.ndim == 3 and f0.shape[2] == 3 and f0.dtype == np.uint8
    r = env._renderer
    for _ in range(10):
        env.step(np.array([1.0, 0.0], np.float32))
    f1 = env.render()
    assert f1.shape == f0.shape

    def red_at(frame, pose):
        c, rr = np.rint(r._px(pose[None, :2])[0]).astype(int)
        patch = frame[rr - 2:rr + 3, c - 2:c + 3].reshape(-1, 3).astype(int)
        return bool(((patch[:, 0] > 180) & (patch[:, 1] < 80) & (patch[:, 2] < 80)).any())

    pose0, pose1 = env.pose0, env.motion.pose[0]
    assert np.linalg.norm(pose1[:2] - pose0[:2]) > 2.5  # it drove 3 m
    assert red_at(f1, pose1) and not red_at(f1, pose0)  # drawn where it is, not where it was
    assert red_at(f0, pose0)
    assert RelockEnv(**ENV_SPECS[LAB_ID]).render() is None  # render_mode None: nothing
    with pytest.raises(EnvError, match="render_mode"):
        RelockEnv(**ENV_SPECS[LAB_ID], render_mode="human")


def test_record_video_writes_a_file(tmp_path):
    """gymnasium's RecordVideo needs moviepy; without it, the frames go to a file through
    imageio (a GIF), the way to keep a video of an episode here."""
    env = gym.make(LAB_ID, time_budget_s=4.0, render_mode="rgb_array")
    assert env.metadata["render_fps"] == 10
    try:
        import moviepy  # noqa: F401
    except ImportError:
        import imageio.v2 as imageio

        env.reset(seed=0)
        frames = [env.render()]
        done = False
        while not done:
            *_, te, tr, _ = env.step(np.array([1.0, 0.0], np.float32))
            frames.append(env.render())
            done = te or tr
        path = tmp_path / "episode.gif"
        imageio.mimsave(path, frames, duration=1.0 / env.metadata["render_fps"])
        back = imageio.mimread(path)
        assert len(back) == len(frames) == 5 and back[0].shape[:2] == frames[0].shape[:2]
        return
    rec = gym.wrappers.RecordVideo(env, str(tmp_path), episode_trigger=lambda k: True,
                                   disable_logger=True)
    rec.reset(seed=0)
    done = False
    while not done:
        *_, te, tr, _ = rec.step(np.array([1.0, 0.0], np.float32))
        done = te or tr
    rec.close()
    files = list(tmp_path.glob("*.mp4"))
    assert files and files[0].stat().st_size > 0


def test_every_info_key_is_documented_and_ground_truth_is_marked():
    from sim.envs import relock_env

    doc = relock_env.__doc__
    env = RelockEnv(**ENV_SPECS[LAB_ID], time_budget_s=2.0)
    _, info0 = env.reset(seed=0)
    *_, info1 = env.step(np.array([1.0, 0.0], np.float32))
    for k in set(info0) | set(info1):
        assert f"``{k}``" in doc, k
    for k in ("pose_gt", "distance_m"):
        assert re.search(rf"``{k}``[^;]*\[privileged\]", doc), k
    for k in ("pose_est", "n_reliable", "n_heard", "reads_total"):
        assert not re.search(rf"``{k}``[^;]*\[privileged\]", doc), k
