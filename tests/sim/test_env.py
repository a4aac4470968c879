"""The gymnasium environment: checker, determinism, vectorisation, reward sign, contracts."""

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sim  # noqa: F401  (registers the relock envs)
from relock import Z95
from sim.envs import (
    ENV_SPECS,
    LAB_ID,
    LAB_V2_ID,
    LAB_V3_ID,
    LAB_V4_ID,
    PROCGEN_ID,
    PROCGEN_V2_ID,
    PROCGEN_V3_ID,
    PROCGEN_V4_ID,
    WAREHOUSE_ID,
    WAREHOUSE_V2_ID,
    WAREHOUSE_V3_ID,
    WAREHOUSE_V4_ID,
)
from sim.envs.relock_env import EnvError, RelockEnv

LAB = ENV_SPECS[LAB_ID]


def _lab(**kw):
    return RelockEnv(**{**LAB, **kw})


RELOCK_IDS = sorted(k for k in gym.registry if k.startswith("relock/"))


def test_import_sim_is_cheap_and_registers_envs():
    code = ("import sys, sim, gymnasium; from gymnasium.envs.registration import registry; "
            "assert {f'relock/{n}-v{v}' for n in ('Warehouse', 'Lab', 'Procgen') "
            "for v in (1, 2, 3, 4)} <= set(registry); "
            "assert 'mujoco' not in sys.modules and 'sim.envs.relock_env' not in sys.modules; "
            "assert 'pydantic' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.filterwarnings("ignore:.*out of date")
def test_every_registered_id_is_a_spec_and_v0_is_refused_naming_v4():
    assert RELOCK_IDS == sorted(ENV_SPECS) == sorted(
        [LAB_ID, WAREHOUSE_ID, PROCGEN_ID, LAB_V2_ID, WAREHOUSE_V2_ID, PROCGEN_V2_ID,
         LAB_V3_ID, WAREHOUSE_V3_ID, PROCGEN_V3_ID, LAB_V4_ID, WAREHOUSE_V4_ID, PROCGEN_V4_ID])
    for name in ("Lab", "Warehouse"):
        with pytest.raises(gym.error.DeprecatedEnv, match=f"relock/{name}-v4"):
            gym.make(f"relock/{name}-v0")


@pytest.mark.parametrize("env_id", RELOCK_IDS)
def test_check_env_passes_on_every_registered_id(env_id):
    env = gym.make(env_id, time_budget_s=3.0).unwrapped
    assert env.spec is not None and env.spec.id == env_id
    check_env(env, skip_render_check=True)


def test_registered_ids_set_only_their_scene_over_the_bare_defaults():
    """One source for every default: the bare `RelockEnv()` runs `EnvConfig()`, and each
    registered id differs from it only in its scene (scenario, start pose, crop), from v2
    its version's reward weights (v3, v4: v2's), and the pins they were registered with: v1
    and v2 the fixed port dwells and no tag coupling, v3 no tag coupling (v4 and the bare
    env: the scenario's reader, round-end switching, coupling 1 m)."""
    from sim.envs.config import REWARD_WEIGHTS, SCENE_FIELDS, EnvConfig, RewardWeights

    bare = EnvConfig()
    assert RelockEnv().cfg == bare and bare.reward == REWARD_WEIGHTS[1] == RewardWeights()
    assert bare.port_switch is None and RelockEnv().reader_cfg.port_switch == "round_end"
    own = {*SCENE_FIELDS, "reward_version", "reward", "port_switch", "tag_coupling_radius_m"}
    for env_id in RELOCK_IDS:
        env = gym.make(env_id).unwrapped
        cfg = env.cfg
        version = int(env_id.rsplit("-v", 1)[1])
        assert set(ENV_SPECS[env_id]) <= set(SCENE_FIELDS) | {"reward_version", "port_switch",
                                                              "tag_coupling_radius_m"}
        assert cfg == EnvConfig(**ENV_SPECS[env_id])
        reward = min(version, 2)
        assert cfg.reward_version == reward and cfg.reward == REWARD_WEIGHTS[reward]
        assert cfg.port_switch == ("dwell" if version < 3 else None)
        assert env.reader_cfg.port_switch == ("dwell" if version < 3 else "round_end")
        assert cfg.tag_coupling_radius_m == (0.0 if version < 4 else None)
        assert env.reader_cfg.channel.tag_coupling_radius_m == (0.0 if version < 4 else 1.0)
        assert cfg.model_dump(exclude=own) == bare.model_dump(exclude=own)
    # v2 pays mostly for reliable tags: the log-det term is shaping only
    v2 = REWARD_WEIGHTS[2]
    assert v2.logdet <= 0.1 * v2.newly_reliable and v2.collision >= 10 * v2.newly_reliable
    # the robot settings the README names, in the bare env and in a scenario-only one
    lab = RelockEnv(scenario="single_v").cfg
    assert (lab.max_speed_mps, lab.max_turn_rad_s, lab.time_budget_s) == (0.03, 0.3, 180.0)


def test_lab_v1_and_v2_keep_their_tilted_antennas_while_single_v_is_level():
    """gymnasium's versioning: Lab-v1 and -v2 play the episodes they shipped with, on
    `single_v` with the antennas tilted +30/+15/-15/-30 deg (up positive); the scenario, and
    the bare env on it, now mount them level at the same heights and side. Checked on the
    world's antenna frames (their +z is the boresight), which the reader casts from."""
    import scenarios

    def boresights(env):  # antenna id -> (height [m], boresight elevation [deg], y of it)
        out = {}
        for a, T in env.unwrapped.world.T_base_antenna.items():
            b = np.asarray(T, float)[:3, 2]
            out[a] = (float(T[2, 3]), float(np.degrees(np.arcsin(b[2]))), float(b[1]))
        return out

    heights = {"1": 0.63, "2": 1.07, "3": 1.53, "4": 1.93}
    pinned = {"1": 30.0, "2": 15.0, "3": -15.0, "4": -30.0}
    sc = scenarios.load("single_v")
    assert {a.id: (a.height_m, a.side, a.tilt_deg) for a in sc.robot.antennas} == \
        {a: (h, "left", 0.0) for a, h in heights.items()}
    for env_id in (LAB_ID, LAB_V2_ID):
        got = boresights(gym.make(env_id))
        assert got.keys() == pinned.keys()
        for a, (h, el, y) in got.items():
            assert h == pytest.approx(heights[a], abs=1e-9) and y > 0  # left side
            assert el == pytest.approx(pinned[a], abs=1e-6)
    for env in (RelockEnv(), RelockEnv(scenario="single_v")):
        for a, (h, el, y) in boresights(env).items():
            assert h == pytest.approx(heights[a], abs=1e-9) and y > 0
            assert el == pytest.approx(0.0, abs=1e-6)


def test_reward_terms_in_info_sum_to_the_reward_and_follow_their_weights():
    """`step`'s info carries the reward's five signed terms: their sum is the reward, time and
    energy follow the decision period and the command, the reliability terms follow the
    tracker's counts and log-det sum, and a collision costs its weight."""
    from sim.envs.reward import REWARD_KEYS

    w = {"newly_reliable": 2.0, "logdet": 3.0, "time": 0.5, "energy": 0.25, "collision": 7.0}
    # 80 s: the first tags turn reliable after ~64 s of this drive (the basin check's
    # along-path profile; ~56 s without it)
    env = _lab(time_budget_s=80.0, start_pose=(3.0, 2.0, 0.0), decision_period_s=2.0,
               reward=w)
    floor = env.cfg.ci_threshold_m / Z95
    env.reset(seed=3)
    tr = env.tracker
    n_prev, u_prev = 0, tr.logdet_sum(floor)
    seen_reliable = seen_logdet = False
    for k in range(40):
        a = np.array([1.0 if k % 3 else 0.0, 0.2 if k % 2 else -0.1], np.float32)
        _, r, term, trunc, info = env.step(a)
        terms = {key: info[key] for key in REWARD_KEYS}
        assert sum(terms.values()) == pytest.approx(r, abs=1e-12)
        c0, c1 = (a[0] + 1.0) / 2.0, a[1]
        assert terms["reward_time"] == pytest.approx(-0.5 * 2.0, abs=1e-12)
        assert terms["reward_energy"] == pytest.approx(-0.25 * (c0**2 + c1**2) * 2.0, rel=1e-6)
        n = info["n_reliable"]
        u = tr.logdet_sum(floor)
        assert terms["reward_reliable"] == pytest.approx(2.0 * (n - n_prev), abs=1e-12)
        assert terms["reward_logdet"] == pytest.approx(3.0 * (u_prev - u), abs=1e-12)
        assert terms["reward_collision"] == 0.0
        seen_reliable |= n != n_prev
        seen_logdet |= u != u_prev
        n_prev, u_prev = n, u
        if term or trunc:
            break
    assert seen_reliable and seen_logdet
    # a collision: its weight, once
    env = RelockEnv(scenario="single_v", start_pose=(0.6, 1.0, 180.0), time_budget_s=10.0,
                    max_speed_mps=0.5, reward=w)
    _, info0 = env.reset(seed=0)
    assert not set(REWARD_KEYS) & set(info0)  # reset's info has no reward
    _, r, term, _, info = env.step(np.array([1.0, 0.0], np.float32))
    assert term and info["collided"] and info["reward_collision"] == -7.0
    assert sum(info[k] for k in REWARD_KEYS) == pytest.approx(r, abs=1e-12)


def test_seeded_runs_are_identical():
    actions = np.array([[1.0, 0.4]] * 6, np.float32)

    def run(seed):
        env = _lab(time_budget_s=6.0)
        obs, _ = env.reset(seed=seed)
        out = [obs]
        rews = []
        for a in actions:
            obs, r, term, trunc, info = env.step(a)
            out.append(obs)
            rews.append(r)
        return np.array(out), np.array(rews), info, env.tracker.pos_m.copy()

    o1, r1, i1, p1 = run(7)
    o2, r2, i2, p2 = run(7)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(r1, r2)
    np.testing.assert_array_equal(p1, p2)
    assert i1["reads_total"] == i2["reads_total"] > 0
    o3, _, i3, _ = run(8)
    assert i3["reads_total"] != i1["reads_total"] or not np.array_equal(o1, o3)


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_make_vec_works(mode):
    envs = gym.make_vec(LAB_ID, num_envs=2, vectorization_mode=mode, time_budget_s=3.0)
    try:
        obs, info = envs.reset(seed=[1, 2])
        assert obs.shape == (2,) + envs.single_observation_space.shape
        act = np.tile([[1.0, 0.0]], (2, 1)).astype(np.float32)
        for _ in range(4):  # runs past one episode (3 steps): autoreset
            obs, rew, term, trunc, info = envs.step(act)
            assert obs.shape[0] == 2 and rew.shape == (2,)
            assert envs.single_observation_space.contains(obs[0].astype(np.float32))
    finally:
        envs.close()


@pytest.mark.slow
def test_curved_drive_past_tags_beats_standing_still():
    from sim.policies import run_episode
    from sim.policies.scripted import Straight, VRoute

    class Still(Straight):
        def act(self, obs, info):
            return np.array([-1.0, 0.0], np.float32)

    # the V passes the banner (x = 4 m) 1.5 m → ~0.9 m → 1.5 m away, four antennas facing it
    opts = {**LAB, "time_budget_s": 60.0, "start_pose": (3.0, 2.0, 0.0)}
    still = run_episode(RelockEnv(**opts), Still(), seed=3)
    curve = run_episode(RelockEnv(**opts), VRoute(), seed=3)
    assert still.distance_m == 0.0 and still.n_reliable == 0
    assert curve.collisions == 0 and curve.distance_m == pytest.approx(1.8, rel=0.02)
    assert curve.n_reliable >= 10 > still.n_reliable
    assert curve.episode_return > still.episode_return + 10.0


@pytest.mark.slow
def test_reliable_tags_are_inside_their_calibrated_ci():
    """The env's promise: a tag it calls reliable is within its CI95. The calibrated CI keeps
    it on the simulated lab (multipath-correlated residuals); the plain σ²(JᵀJ)⁻¹ does not."""
    from sim.policies import run_episode
    from sim.policies.scripted import VRoute

    opts = {**LAB, "time_budget_s": 60.0, "start_pose": (3.0, 2.0, 0.0)}
    cal = RelockEnv(**opts)
    run_episode(cal, VRoute(), seed=3)
    covered, n_rel = cal.reliable_coverage()
    # 25 reliable (24 covered) before 2026-12-24; 24 with the joint fit's antenna weights
    # (relock.config.JointConfig) or the calibrated CI's polarisation term, which widen one
    assert n_rel >= 24 and covered >= 0.95 * n_rel
    # reliable tags stay accurate: 0.2 m (0.15 before the default clutter rose to 0.2 /m^3,
    # which gives 0.157 m here; the real logs' joint errors are 0.26-0.59 m)
    assert cal.reliable_errors_m().mean() < 0.2
    plain = RelockEnv(**{**opts, "ci_method": "paper"})
    run_episode(plain, VRoute(), seed=3)
    covered_p, n_rel_p = plain.reliable_coverage()
    assert n_rel_p > n_rel and covered_p < 0.5 * n_rel_p  # over-confident


def test_collision_terminates_with_penalty():
    # facing the room's west wall 0.5 m away: the first metre of driving hits it
    env = RelockEnv(scenario="single_v", start_pose=(0.6, 1.0, 180.0), time_budget_s=10.0,
                    max_speed_mps=0.5)
    env.reset(seed=0)
    _, r, term, trunc, info = env.step(np.array([1.0, 0.0], np.float32))
    assert term and not trunc and info["collided"]
    assert r <= -env.cfg.reward.collision + 1e-6
    assert env.footprint.clearance_m(info["pose_gt"][None, :2])[0] >= 0.0


def test_spaces_and_bad_options():
    env = _lab(time_budget_s=2.0)
    assert env.action_space.shape == (2,) and env.observation_space.shape[0] == 6 + 32 + 24 + 3
    assert env.command(np.array([-1.0, 0.0])) == (0.0, 0.0)
    v, w = env.command(np.array([5.0, -5.0]))  # clipped
    assert v == pytest.approx(env.cfg.max_speed_mps) and w == pytest.approx(-env.cfg.max_turn_rad_s)
    with pytest.raises(EnvError, match="fidelity"):
        RelockEnv(fidelity="slow")
    with pytest.raises(EnvError, match="antennas"):
        RelockEnv(antennas=("9",))
    with pytest.raises(EnvError, match="step\\(\\) before reset"):
        env.step(np.zeros(2, np.float32))


def test_full_fidelity_runs_with_slam_poses():
    env = _lab(fidelity="full", time_budget_s=3.0, max_speed_mps=0.1)
    obs, info = env.reset(seed=0)
    for _ in range(3):
        obs, r, term, trunc, info = env.step(np.array([1.0, 0.3], np.float32))
    assert trunc and env.observation_space.contains(obs)
    # the estimate comes from lidar odometry, the truth from physics: close, not identical
    err = np.hypot(*(info["pose_est"][:2] - info["pose_gt"][:2]))
    assert err < 0.05 and info["distance_m"] > 0.1


def test_full_fidelity_episode_does_not_depend_on_the_previous_one():
    """Full fidelity, one env instance: an episode after another one (which ended elsewhere)
    equals the same seed's episode on a fresh instance, pose estimates bit for bit. The lidar
    odometry's motion prior used to start from the previous episode's last scan, so a second
    episode's SLAM began with a jump of metres (in the warehouse: 1 reliable tag 5.4 m off
    and a collision where the first episode had 11)."""
    actions = [np.array([1.0, 0.3], np.float32)] * 4

    def run(env, seed):
        env.reset(seed=seed)
        return np.array([env.step(a)[4]["pose_est"] for a in actions])

    fresh = run(_lab(fidelity="full", time_budget_s=4.0, max_speed_mps=0.1), 3)
    env = _lab(fidelity="full", time_budget_s=4.0, max_speed_mps=0.1)
    run(env, 4)
    np.testing.assert_array_equal(run(env, 3), fresh)


def test_full_fidelity_refuses_a_motion_prior_the_wheels_cannot_make():
    """A wheel-odometry prior of metres between two 1 Hz scans (what the stale-scan bug fed
    the lidar odometry) stops the episode with one line instead of localising tags on it."""
    env = _lab(fidelity="full", time_budget_s=4.0, max_speed_mps=0.1)
    env.reset(seed=0)
    env.step(np.array([1.0, 0.0], np.float32))
    loc = env.motion.localiser[0]
    stale = loc.odo_scan_prev.copy()
    stale[0, 3] += 5.0
    loc.odo_scan_prev = stale
    with pytest.raises(EnvError, match=r"motion prior of [45]\.\d+ m since the last scan"):
        for _ in range(3):
            env.step(np.array([1.0, 0.0], np.float32))


@pytest.mark.filterwarnings("ignore:.*different from the unwrapped")
def test_route_primitives_wrapper():
    from sim.envs.primitives import RoutePrimitives

    env = RoutePrimitives(_lab(time_budget_s=4.0), turn=0.5)
    check_env(env, skip_render_check=True)
    env.reset(seed=0)
    assert env.action(0).tolist() == [1.0, 0.0] and env.action(4).tolist() == [-1.0, 0.0]
    assert [float(env.action(3)[1]) for _ in range(3)] == [0.5, -0.5, 0.5]
    with pytest.raises(ValueError, match="route primitive"):
        env.action(9)


def test_turning_in_place_never_makes_a_tag_reliable():
    """Turning in place sweeps the antennas round a 6 cm circle: the circle about their
    vertical line stays unresolved, so no verdict may be given (`min_aperture_m`)."""
    from sim.policies import run_episode
    from sim.policies.scripted import Straight

    class Spin(Straight):
        def act(self, obs, info):
            return np.array([-1.0, 1.0], np.float32)

    env = _lab(time_budget_s=90.0)
    res = run_episode(env, Spin(), seed=1000)
    assert res.distance_m == 0.0 and res.n_heard > 10
    b = env.tracker.buf   # every heard tag's reads span < min_aperture_m horizontally
    xy, tag = b.pos[: b.n, :2], b.tag[: b.n]
    span = [np.hypot(*np.ptp(xy[tag == i], axis=0)) for i in np.unique(tag)]
    assert np.all(np.array(span) < env.cfg.min_aperture_m)
    assert res.n_reliable == 0


def test_warehouse_env_widens_the_ci_for_packaged_tags():
    """Warehouse-v1 passes the packaged-tag path-scale prior to its estimator; the lab does not."""
    from relock.calibration import PACKAGED_PATH_SCALE_SIGMA

    wh = RelockEnv(**ENV_SPECS[WAREHOUSE_ID])
    wh.reset(seed=0)
    assert wh.tracker.locate_cfg.path_scale_sigma == PACKAGED_PATH_SCALE_SIGMA
    lab = RelockEnv(**ENV_SPECS[LAB_ID])
    lab.reset(seed=0)
    assert lab.tracker.locate_cfg.path_scale_sigma == 0.0
