"""Lane actions (`sim.policies.lanes`): the face follower holding a lane a policy picks,
on a single env, on the native vector env's PPO adapter, and through a saved PPO model."""

import numpy as np
import pytest

from sim.envs.procgen import ProcgenEnv
from sim.policies.evaluate import run_episode
from sim.policies.lanes import EASED, LANES, LaneActions, LaneSteer, check_lanes
from sim.policies.scripted import FaceFollow, FaceMap

pytestmark = pytest.mark.slow  # seconds each

LANE_SET = ("hold", "face0.15", "face0.40", "face0.80")
#: generator-v2 layouts (the start lane drawn across the aisle), short episodes
V4 = {"scenario": "procgen:v2:0", "reward_version": 2, "time_budget_s": 24.0}


def _steer_after_reset(env, seed: int = 2003):
    """A `LaneSteer` configured for `env` (0.05 s steps) and started at its reset: (steer,
    first observation, first pose estimate)."""
    obs, info = env.reset(seed=seed)
    u = env.unwrapped
    steer = LaneSteer()
    steer.configure(0.05, u.cfg.max_turn_rad_s, u.cfg.lidar_max_range_m,
                    u.obs_layout["lidar"], u.footprint.radius_m)
    pose = np.asarray(info["pose_est"], float)
    steer.start(pose)
    return steer, obs, pose


def _episode_ends_of_equal_steps(nat, ref, actions, seed: int) -> int:
    """Step the native adapter `nat` and the single envs `ref` alike from `seed` through
    `actions` (one per step), asserting equal observations, rewards and dones; the number
    of episodes that ended."""
    nat.seed(seed)
    ref.seed(seed)
    np.testing.assert_allclose(nat.reset(), ref.reset(), rtol=1e-7, atol=1e-6)
    ends = 0
    for a in actions:
        o1, r1, d1, _ = nat.step(a)
        o2, r2, d2, _ = ref.step(a)
        np.testing.assert_allclose(o1, o2, rtol=1e-6, atol=1e-5)
        np.testing.assert_allclose(r1, r2, rtol=1e-5, atol=1e-5)
        assert np.array_equal(d1, d2)
        ends += int(d2.sum())
    return ends


@pytest.mark.parametrize("lane", ["face0.40", "to0.40"])
def test_the_lane_of_face_follow_plays_face_follows_episode(lane):
    """Always `face0.40` (or easing towards 0.40 from 0.40) is `FaceFollow` (clearance
    0.40): the same actions, step by step."""
    names = (*LANE_SET, "to0.40")
    env = LaneActions(ProcgenEnv(**V4), names)
    obs, info = env.reset(seed=2004)
    ref_env = ProcgenEnv(**V4)
    ref_obs, ref_info = ref_env.reset(seed=2004)
    face = FaceFollow()
    face.reset(ref_env, ref_info)
    done = False
    while not done:
        _, r, term, trunc, info = env.step(names.index(lane))
        ref_obs, r_ref, t2, tr2, ref_info = ref_env.step(face.act(ref_obs, ref_info))
        assert r == r_ref and term == t2 and trunc == tr2
        done = term or trunc
    assert info["t_s"] == 24.0
    np.testing.assert_array_equal(info["pose_gt"], ref_info["pose_gt"])


def test_lanes_are_where_they_say():
    """Along a face the robot settles where the lane says: the closer lane keeps it closer
    to the face on its left (lidar beam at +90°), `hold` keeps the start heading's offset."""
    left: dict[str, float] = {}
    lateral: dict[str, float] = {}
    for name in ("face0.15", "face0.80", "hold"):
        env = LaneActions(ProcgenEnv(**{**V4, "time_budget_s": 90.0}), LANE_SET)
        obs, info = env.reset(seed=2008)
        p0 = np.asarray(info["pose_est"], float)
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(LANE_SET.index(name))
            done = term or trunc
        assert not info["collided"], name
        u = env.unwrapped
        lidar = obs[u.obs_layout["lidar"]]
        left[name] = float(lidar[lidar.size // 4]) * u.cfg.lidar_max_range_m
        d = np.asarray(info["pose_est"], float)[:2] - p0[:2]
        lateral[name] = float(-d[0] * np.sin(p0[2]) + d[1] * np.cos(p0[2]))
    assert left["face0.15"] + 0.4 < left["face0.80"]
    assert abs(lateral["hold"]) < 0.05
    assert lateral["face0.15"] > lateral["face0.80"] + 0.4  # nearer the face: further left


def test_native_vec_env_lanes_play_what_single_envs_play():
    """The PPO adapter's per-robot followers against `LaneActions` on single envs, same
    seeds and lane sequence, across an autoreset (a new episode restarts the follower)."""
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sim.policies.train_ppo import make_native_vec_env, make_train_env

    kw = {"time_budget_s": 12.0, "layout_seeds": (1000, 1003)}
    nat = make_native_vec_env("procgen-v4", 2, LANE_SET, repeat=3, **kw)
    ref = DummyVecEnv([lambda: make_train_env("procgen-v4", LANE_SET, repeat=3, **kw)] * 2)
    assert nat.action_space == ref.action_space
    actions = np.array([[1, 2], [1, 0], [3, 1], [2, 2], [0, 3], [1, 1], [3, 0]])
    assert _episode_ends_of_equal_steps(nat, ref, actions, seed=5) >= 2
    with pytest.raises(ValueError, match="indices"):
        nat.step(np.array([0, 4]))


def test_lane_sets_refuse_unknown_and_mixed_names():
    assert check_lanes(LANE_SET) == LANE_SET and set(LANE_SET) | EASED == set(LANES)
    for bad in (("face0.40", "left"), ("lane7",), ()):
        with pytest.raises(ValueError, match="allowed hold, face0.15"):
            check_lanes(bad)


def test_a_lane_model_trains_saves_and_acts_through_testbed_policies(tmp_path):
    """A few PPO updates on lane actions: the model's sidecar names them, and the loaded
    policy drives an episode with the face follower (the same episode twice)."""
    pytest.importorskip("stable_baselines3")
    from sim.policies.evaluate import make_policy
    from sim.policies.train_ppo import main, meta_path

    out = tmp_path / "lanes.zip"
    assert main(["--env", "procgen-v4", "--minutes", "1", "--decisions", "64", "--n-envs",
                 "2", "--n-steps", "16", "--batch-size", "32", "--budget", "12",
                 "--primitives", ",".join(LANE_SET), "--out", str(out),
                 "--progress-s", "0"]) == 0
    assert '"face0.80"' in meta_path(out).read_text()
    eps = [run_episode(ProcgenEnv(**V4), make_policy(f"ppo:{out}"), seed=2001)
           for _ in range(2)]
    assert eps[0].steps == 24 and eps[0].collisions == 0
    assert eps[0].distance_m == pytest.approx(eps[1].distance_m, abs=1e-12)
    # a set mixing lanes with steering primitives: one line, exit 2, nothing written
    bad = tmp_path / "mixed.zip"
    assert main(["--env", "procgen-v4", "--minutes", "1", "--primitives", "hold,left",
                 "--out", str(bad)]) == 2
    assert not bad.exists()


def test_the_shipped_procgen_v4_lane_policy_beats_straight_on_a_held_out_layout():
    """assets/policies/ppo_procgen_v4_lanes.zip (PPO on lane actions, docs/policies.md) on
    layout 2012, outside its training range: no collision, and more reliable tags than the
    straight route of the same layout (7 against 3 when it shipped)."""
    pytest.importorskip("stable_baselines3")
    from pathlib import Path

    from sim.policies.evaluate import make_policy

    path = (Path(__file__).resolve().parents[2] / "assets" / "policies"
            / "ppo_procgen_v4_lanes.zip")
    pol = make_policy(f"ppo:{path}")
    assert pol.primitives == LANE_SET and pol.repeat == 12
    v4 = {k: v for k, v in V4.items() if k != "time_budget_s"}
    ppo = run_episode(ProcgenEnv(**v4), pol, seed=2012)
    straight = run_episode(ProcgenEnv(**v4), make_policy("straight"), seed=2012)
    assert ppo.collisions == 0 and ppo.n_reliable >= straight.n_reliable + 2


def test_a_model_keeps_its_decisions_length_in_seconds(tmp_path, capsys):
    """A model trained on 0.5 s steps holds each decision 0.5 s in a 0.25 s env (two steps)
    and is refused, naming the flag, in an env whose steps are longer than its decisions."""
    pytest.importorskip("stable_baselines3")
    from sim.policies.env_factory import PolicyError
    from sim.policies.evaluate import cli_main, make_policy
    from sim.policies.train_ppo import main

    out = tmp_path / "half.zip"
    assert main(["--env", "procgen-v4", "--minutes", "1", "--decisions", "32", "--n-envs",
                 "2", "--n-steps", "16", "--batch-size", "32", "--budget", "6",
                 "--repeat", "1", "--decision-period", "0.5",
                 "--primitives", ",".join(LANE_SET), "--out", str(out),
                 "--progress-s", "0"]) == 0
    pol = make_policy(f"ppo:{out}")
    assert pol.decision_s == pytest.approx(0.5)
    ep = run_episode(ProcgenEnv(**{**V4, "time_budget_s": 6.0, "decision_period_s": 0.25}),
                     pol, seed=2001)
    assert pol.hold_steps == 2 and ep.steps == 24 and ep.collisions == 0
    with pytest.raises(PolicyError, match="--decision-period 0.5"):
        run_episode(ProcgenEnv(**V4), pol, seed=2001)
    # testbed policies steps every policy at the model's training step unless told
    capsys.readouterr()
    assert cli_main(["--scenario", "procgen-v4", "--seeds", "2001", "--policies", "straight",
                     "--ppo", str(out), "--budget", "6"]) == 0
    assert "every policy steps 0.5 s" in capsys.readouterr().err
    # a step outside (0, 10] s: one line, exit 2
    assert cli_main(["--scenario", "procgen-v4", "--seeds", "2001", "--policies",
                     "straight", "--decision-period", "0"]) == 2
    assert main(["--env", "procgen-v4", "--decision-period", "-1",
                 "--out", str(tmp_path / "no.zip")]) == 2
    assert not (tmp_path / "no.zip").exists()


def test_eased_lanes_move_as_fast_as_the_robot_follows():
    """An eased lane's clearance moves `LANE_EASE_M_S` × the step per decision from
    `START_CLEARANCE_M` and stops at its target; an instant lane jumps; `hold` keeps it."""
    from sim.policies.lanes import LANE_EASE_M_S, START_CLEARANCE_M

    steer, obs, pose = _steer_after_reset(ProcgenEnv(**{**V4, "decision_period_s": 0.05}))
    seen = []
    for k in range(1, 31):
        steer.command("to0.80" if k <= 20 else "hold", obs, pose)
        seen.append(steer.follower.clearance_m)
    np.testing.assert_allclose(seen[:20], START_CLEARANCE_M
                               + LANE_EASE_M_S * 0.05 * np.arange(1, 21), atol=1e-12)
    assert seen[20:] == [seen[19]] * 10
    for _ in range(2000):
        steer.command("to0.15", obs, pose)
    assert steer.follower.clearance_m == pytest.approx(0.15, abs=1e-12)
    steer.command("face0.80", obs, pose)
    assert steer.follower.clearance_m == 0.80


def test_face_map_window_query_is_the_scan_of_every_point():
    """`FaceMap.nearest_left` reads only the bins its window overlaps; it must return what a
    scan of all the points returns, including windows whose ends sit on bin edges."""
    rng = np.random.default_rng(3)
    fmap = FaceMap()
    along, left = np.empty(0), np.empty(0)
    assert fmap.nearest_left(-1.0, 1.5, 0.0) is None
    for step in range(60):
        a = rng.uniform(-3.0, 9.0, 40)
        a[:4] = np.round(a[:4] * 2) / 2  # points exactly on bin edges
        lf = rng.uniform(0.15, 3.0, 40)
        fmap.add(a, lf)
        along, left = np.r_[along, a], np.r_[left, lf]
        for lo, thr in [(rng.uniform(-4.0, 9.0), rng.uniform(0.0, 2.0)),
                        (float(np.round(rng.uniform(-4, 9) * 2) / 2), 0.5)]:
            hi = lo + 2.5
            near = (along > lo) & (along < hi) & (left > thr)
            want = float(left[near].min()) if near.any() else None
            assert fmap.nearest_left(lo, hi, thr) == want, (step, lo, thr)
    assert len(fmap) == along.size
    fmap.add(np.empty(0), np.empty(0))
    assert len(fmap) == along.size


def test_the_continuous_lane_eases_towards_the_clearance_its_action_names():
    """`lane` maps [-1, 1] linearly onto `LANE_SPAN_M` (clipped), eases there at
    `LANE_EASE_M_S` like the `to` lanes, and is a Box(-1, 1, (1,)) action of one number."""
    from sim.policies.lanes import (
        LANE_EASE_M_S,
        LANE_SPAN_M,
        START_CLEARANCE_M,
        lane_target_m,
    )

    lo, hi = LANE_SPAN_M
    assert lane_target_m(-1.0) == lo and lane_target_m(1.0) == hi
    assert lane_target_m(0.0) == pytest.approx(0.5 * (lo + hi), abs=1e-15)
    assert lane_target_m(7.0) == hi and lane_target_m(-7.0) == lo
    env = LaneActions(ProcgenEnv(**{**V4, "decision_period_s": 0.05}), ("lane",))
    assert env.action_space.shape == (1,) and env.action_space.low[0] == -1.0
    steer, obs, pose = _steer_after_reset(env)
    seen = []
    for _ in range(10):
        steer.command_continuous(1.0, obs, pose)
        seen.append(steer.follower.clearance_m)
    np.testing.assert_allclose(seen, START_CLEARANCE_M + LANE_EASE_M_S * 0.05
                               * np.arange(1, 11), atol=1e-12)
    for _ in range(3000):
        steer.command_continuous(-1.0, obs, pose)
    assert steer.follower.clearance_m == pytest.approx(lo, abs=1e-12)
    for bad in (np.nan, [0.1, 0.2]):
        with pytest.raises(ValueError, match="continuous lane action"):
            env.step(bad)
    with pytest.raises(ValueError, match="'lane' alone"):
        check_lanes(("lane", "hold"))


def test_native_vec_env_continuous_lanes_play_what_single_envs_play():
    """The continuous lane through the PPO adapter against `LaneActions` on single envs,
    same seeds and actions (some beyond [-1, 1], clipped alike), across an autoreset."""
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sim.policies.train_ppo import make_native_vec_env, make_train_env

    kw = {"time_budget_s": 6.0, "layout_seeds": (1000, 1003)}
    nat = make_native_vec_env("procgen-v4", 2, ("lane",), repeat=2, **kw)
    ref = DummyVecEnv([lambda: make_train_env("procgen-v4", ("lane",), repeat=2, **kw)] * 2)
    assert nat.action_space == ref.action_space
    actions = np.array([[1.0, -1.0], [0.3, 2.5], [-3.0, 0.0], [1.0, 1.0], [0.0, -0.5]],
                       np.float32)[:, :, None]
    assert _episode_ends_of_equal_steps(nat, ref, actions, seed=9) >= 2
    with pytest.raises(ValueError, match="continuous lane actions"):
        nat.step(np.array([[0.0], [np.nan]], np.float32))


def test_a_continuous_lane_model_trains_with_gsde_and_acts(tmp_path):
    """gSDE on the continuous lane (`--sde-sample-s`): the sidecar records it, the loaded
    policy plays its mean (the same episode twice), and gSDE with discrete actions is one
    line, exit 2, nothing written."""
    pytest.importorskip("stable_baselines3")
    import json

    from sim.policies.evaluate import make_policy
    from sim.policies.train_ppo import main, meta_path

    out = tmp_path / "lane.zip"
    assert main(["--env", "procgen-v4", "--minutes", "1", "--decisions", "64", "--n-envs",
                 "2", "--n-steps", "16", "--batch-size", "32", "--budget", "6",
                 "--repeat", "1", "--decision-period", "0.5", "--primitives", "lane",
                 "--sde-sample-s", "2", "--out", str(out), "--progress-s", "0"]) == 0
    ppo = json.loads(meta_path(out).read_text())["ppo"]
    assert ppo["use_sde"] is True and ppo["sde_sample_freq"] == 4
    eps = [run_episode(ProcgenEnv(**{**V4, "time_budget_s": 6.0, "decision_period_s": 0.5}),
                       make_policy(f"ppo:{out}"), seed=2001) for _ in range(2)]
    assert eps[0].steps == 12 and eps[0].collisions == 0 and eps[0].distance_m > 0.1
    assert eps[0].distance_m == pytest.approx(eps[1].distance_m, abs=1e-12)
    bad = tmp_path / "sde.zip"
    assert main(["--env", "procgen-v4", "--primitives", ",".join(LANE_SET),
                 "--sde-sample-s", "2", "--out", str(bad)]) == 2
    assert main(["--env", "procgen-v4", "--primitives", "lane", "--sde-sample-s", "0",
                 "--out", str(bad)]) == 2
    assert not bad.exists() and not meta_path(bad).exists()


def test_a_prior_starts_ppo_from_face_and_is_refused_where_it_names_no_lane(tmp_path, capsys):
    """`--prior face0.40=P`: before any update the model picks face0.40 with probability P
    (the others evenly), so its deterministic episode is `face`'s; a prior on a name that
    is not one of the discrete actions, or with P out of [1/n, 1), is one line, exit 2."""
    pytest.importorskip("stable_baselines3")
    import json

    import torch
    from stable_baselines3 import PPO

    from sim.policies.evaluate import make_policy
    from sim.policies.train_ppo import main, meta_path, prior_logits, train

    logits = prior_logits(4, 2, 0.85)
    np.testing.assert_allclose(np.exp(logits), [0.05, 0.05, 0.85, 0.05], rtol=1e-12)
    out = tmp_path / "prior.zip"
    train("procgen-v4", 1.0, out, n_envs=2, primitives=LANE_SET, repeat=2, max_steps=32,
          time_budget_s=12.0, layout_seeds=(1000, 1003), prior=("face0.40", 0.85),
          ppo_kw={"n_steps": 16, "batch_size": 32, "learning_rate": 0.0})
    assert json.loads(meta_path(out).read_text())["prior"] == {"action": "face0.40", "p": 0.85}
    model = PPO.load(out, device="cpu")
    obs = torch.as_tensor(np.random.default_rng(0).normal(size=(64, 65)), dtype=torch.float32)
    probs = model.policy.get_distribution(obs).distribution.probs.detach().numpy()
    np.testing.assert_allclose(probs, np.broadcast_to([0.05, 0.05, 0.85, 0.05], (64, 4)),
                               atol=0.02)
    env_kw = {**V4, "time_budget_s": 12.0}
    ep = run_episode(ProcgenEnv(**env_kw), make_policy(f"ppo:{out}"), seed=2004)
    ref = run_episode(ProcgenEnv(**env_kw), FaceFollow(), seed=2004)
    assert ep.distance_m == pytest.approx(ref.distance_m, abs=1e-9) and ep.distance_m > 0.1
    assert ep.n_reliable == ref.n_reliable
    for prior in ("face0.25=0.8", "face0.40=1.0", "face0.40=0.2", "face0.40", "face0.40=x"):
        assert main(["--env", "procgen-v4", "--primitives", ",".join(LANE_SET), "--prior",
                     prior, "--out", str(tmp_path / "x.zip")]) == 2
        assert capsys.readouterr().err.count("\n") == 1
    assert main(["--env", "procgen-v4", "--primitives", "lane", "--prior", "lane=0.9",
                 "--out", str(tmp_path / "x.zip")]) == 2
    assert not (tmp_path / "x.zip").exists()
