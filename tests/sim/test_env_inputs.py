"""`RelockEnv`'s inputs: every bad action, call, option or start pose is the one `EnvError`
(one line), and a valid step always gives an observation inside the observation space.

The property test drives one env with random actions (NaN, ±inf, out of range, wrong shape,
not numbers) for random step counts that run past the end of the episode: each step is a
valid step or `EnvError`, a refused action changes nothing, the episode's end is final until
`reset`. Derandomised and bounded.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import sim  # noqa: F401  (registers the envs)
from sim.envs import ENV_SPECS, LAB_ID
from sim.envs.relock_env import EnvError, RelockEnv

LAB = ENV_SPECS[LAB_ID]
BUDGET_S = 4.0


@pytest.fixture(scope="module")
def env() -> RelockEnv:
    return RelockEnv(**{**LAB, "time_budget_s": BUDGET_S})


NUMBERS = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                    st.floats(-1.0, 1.0), st.sampled_from([-1.0, 1.0, 0.0, 1e300, -5.0]))
ACTIONS = st.one_of(
    st.tuples(NUMBERS, NUMBERS).map(lambda a: np.array(a, np.float64)),
    st.tuples(st.floats(-3, 3), st.floats(-3, 3)).map(lambda a: np.array(a, np.float32)),
    st.lists(NUMBERS, min_size=0, max_size=4).map(np.array),
    st.sampled_from([None, "go", [1.0, "x"], {"v": 1.0}, [[1.0, 0.0]], 1.0]),
)


def _valid(a) -> bool:
    try:
        x = np.asarray(a, dtype=float)
    except (TypeError, ValueError):
        return False
    return x.size == 2 and bool(np.isfinite(x).all())


@pytest.mark.slow
@settings(max_examples=40, derandomize=True, deadline=None, database=None)
@given(seed=st.integers(0, 2**31 - 1), actions=st.lists(ACTIONS, min_size=1, max_size=9))
def test_random_steps_are_valid_or_the_one_error(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    assert env.observation_space.contains(obs)
    ended = False
    for a in actions:
        pose, t = env.pose_estimate().copy(), env.t_s
        try:
            obs, r, term, trunc, info = env.step(a)
        except EnvError as err:
            msg = str(err)
            assert msg.strip() and "\n" not in msg
            assert ended or not _valid(a), msg
            assert "reset()" in msg if ended else "action" in msg
            np.testing.assert_array_equal(env.pose_estimate(), pose)  # nothing moved
            assert env.t_s == t
            continue
        assert not ended and _valid(a)
        assert env.observation_space.contains(obs), obs
        assert math.isfinite(r) and isinstance(term, bool) and isinstance(trunc, bool)
        assert np.isfinite(info["pose_gt"]).all() and np.isfinite(env.pose_estimate()).all()
        ended = term or trunc
    if not ended:
        assert env.t_s < BUDGET_S


def test_nan_action_is_refused_and_the_pose_stays_finite(env):
    env.reset(seed=0)
    with pytest.raises(EnvError, match=r"action \[nan, 0\.0\]: expected 2 finite numbers"):
        env.step(np.array([np.nan, 0.0], np.float32))
    obs, *_ = env.step(np.array([1.0, 0.0], np.float32))
    assert np.isfinite(obs).all() and np.isfinite(env.pose_estimate()).all()
    v, w = env.command(np.array([7.0, -7.0]))  # finite and out of range: clipped
    assert (v, w) == (env.cfg.max_speed_mps, -env.cfg.max_turn_rad_s)


def test_stepping_after_the_end_is_refused_until_reset(env):
    env.reset(seed=0)
    for _ in range(int(BUDGET_S)):
        _, _, term, trunc, _ = env.step(np.array([1.0, 0.0], np.float32))
    assert trunc and not term
    for _ in range(2):  # refused every time, never a repeated penalty
        with pytest.raises(EnvError, match=r"after the episode ended \(truncated: time budget "
                                           r"at t = 4 s\): call reset\(\) first"):
            env.step(np.array([1.0, 0.0], np.float32))
    env.reset(seed=1)
    env.step(np.array([1.0, 0.0], np.float32))


def test_stepping_after_a_collision_is_refused():
    env = RelockEnv(scenario="single_v", start_pose=(0.6, 1.0, 180.0), time_budget_s=10.0,
                    max_speed_mps=0.5)
    env.reset(seed=0)
    _, _, term, _, info = env.step(np.array([1.0, 0.0], np.float32))
    assert term and info["collided"]
    with pytest.raises(EnvError, match="terminated: collision"):
        env.step(np.array([1.0, 0.0], np.float32))
    assert env.collisions == 1


@pytest.mark.parametrize("options, match", [
    ({"start_pose": (float("nan"), 2.0, 0.0)}, r"start_pose\.0 = nan: Input should be a finite"),
    ({"start_pose": (2.0, 2.0, float("inf"))}, r"start_pose\.2 = inf"),
    ({"start_pose": (50.0, 2.0, 0.0)}, r"start pose \[50\.0, 2\.0, 0\.0\] .* outside the room"),
    ({"start_pose": (-1.0, 2.0, 0.0)}, "outside the room"),
    ({"start_pose": (0.1, 2.0, 0.0)}, "outside the room"),  # closer to a wall than the robot
    ({"colour": "red"}, "colour = 'red': unknown option"),
    ({"time_budget_s": float("nan")}, "time_budget_s = nan"),
    ({"time_budget_s": -1.0}, "time_budget_s = -1.0: Input should be greater than 0"),
    ({"ci_threshold_m": float("inf")}, "ci_threshold_m = inf"),
    ({"reward": {"collision": float("nan")}}, r"reward\.collision = nan"),
    ({"crop_x_m": (float("nan"), 5.0)}, r"crop_x_m\.0 = nan"),
    ({"scenario": "nope"}, "RelockEnv scenario: unknown scenario 'nope'"),
    ({"antennas": ()}, "antennas"),
    ({"antenna_tilts_deg": {"9": 10.0}}, r"antenna_tilts_deg names antennas \['9'\]: .* has "
                                         r"antennas \['1', '2', '3', '4'\]"),
    ({"antenna_tilts_deg": {"1": 95.0}}, r"antenna_tilts_deg\.1 = 95\.0"),
])
def test_bad_options_are_one_line(options, match):
    with pytest.raises(EnvError, match=match) as err:
        RelockEnv(**{**LAB, "time_budget_s": BUDGET_S, **options})
    assert "\n" not in str(err.value)


def test_bad_scenario_file_is_an_env_error(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_bytes(b"seed = 1\n# caf\xe9\n")
    with pytest.raises(EnvError, match="bad.toml:2: not UTF-8"):
        RelockEnv(scenario=str(p))


@pytest.mark.parametrize("kw, match", [
    ({"options": {"colour": "red"}}, r"unknown option\(s\) \['colour'\]"),
    ({"options": 5}, "expected a dict or None"),
    ({"seed": -1}, r"reset\(seed=-1\): expected None or an integer >= 0"),
    ({"seed": 1.5}, "expected None or an integer"),
])
def test_bad_reset_arguments_are_refused(env, kw, match):
    with pytest.raises(EnvError, match=match):
        env.reset(**kw)
    obs, _ = env.reset(seed=0, options={})  # and the env is still usable
    assert env.observation_space.contains(obs)
