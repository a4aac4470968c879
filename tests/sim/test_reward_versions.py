"""Env versions v1 / v2: the same episodes, different reward weights; v2's returns order the
scripted routes as their reliable tags, and a collision loses."""

import gymnasium as gym
import numpy as np
import pytest

import sim  # noqa: F401  (registers the relock envs)
from sim.envs import ENV_SPECS, LAB_ID, LAB_V2_ID
from sim.envs.config import REWARD_WEIGHTS, EnvConfig, RewardWeights
from sim.envs.relock_env import EnvError, RelockEnv
from sim.envs.reward import REWARD_KEYS
from sim.policies.env_factory import make_env
from sim.policies.evaluate import make_policy, run_episode

#: `RewardWeights` field of each info term, in `REWARD_KEYS` order
FIELDS = ("newly_reliable", "logdet", "time", "energy", "collision")


def test_a_partial_reward_option_is_completed_from_the_ids_version():
    """An id's options are its spec's plus the caller's (what `gym.make` passes, checked
    equal to the env's config in test_env); a partial reward keeps the id's other weights."""
    def cfg(env_id, **kw):
        return EnvConfig(**{**ENV_SPECS[env_id], **kw})

    v2 = cfg(LAB_V2_ID, reward={"collision": 50.0}).reward
    assert v2 == REWARD_WEIGHTS[2].model_copy(update={"collision": 50.0})
    assert cfg(LAB_ID, reward={"collision": 50.0}).reward == RewardWeights(collision=50.0)
    full = RewardWeights(logdet=0.5)  # a RewardWeights is taken as it is, in any version
    assert cfg(LAB_V2_ID, reward=full).reward == full
    with pytest.raises(EnvError, match="reward_version") as err:
        RelockEnv(reward_version=3)
    assert "\n" not in str(err.value)


@pytest.mark.slow
def test_v2_plays_v1s_episode_with_each_term_reweighted():
    """Same seed, same actions: the same observations and counts; every reward term is v1's
    times the ratio of the two versions' weights (v2's energy term: 0)."""
    kw = {"time_budget_s": 12.0, "start_pose": (3.0, 2.0, 0.0)}
    e1, e2 = gym.make(LAB_ID, **kw).unwrapped, gym.make(LAB_V2_ID, **kw).unwrapped
    o1, _ = e1.reset(seed=4)
    o2, _ = e2.reset(seed=4)
    np.testing.assert_array_equal(o1, o2)
    rng = np.random.default_rng(0)
    w1, w2 = REWARD_WEIGHTS[1], REWARD_WEIGHTS[2]
    logdet_v1 = 0.0
    while True:
        a = rng.uniform(-1, 1, 2).astype(np.float32)
        o1, r1, t1, u1, i1 = e1.step(a)
        o2, r2, t2, u2, i2 = e2.step(a)
        np.testing.assert_array_equal(o1, o2)
        assert (t1, u1, i1["n_reliable"], i1["n_heard"]) == (t2, u2, i2["n_reliable"],
                                                             i2["n_heard"])
        for key, f in zip(REWARD_KEYS, FIELDS, strict=True):
            ratio = getattr(w2, f) / getattr(w1, f)
            assert i2[key] == pytest.approx(i1[key] * ratio, rel=1e-12, abs=1e-15)
        assert r2 == pytest.approx(sum(i2[k] for k in REWARD_KEYS), rel=1e-12, abs=1e-12)
        logdet_v1 += i1["reward_logdet"]
        if t1 or u1:
            break
    assert logdet_v1 > 0.1  # the log-det term did move, so its ratio was checked


class _Crash:
    """Straight for `t_turn_s`, then a full left turn into the aisle's side and on."""

    name = "crash"

    def __init__(self, t_turn_s: float) -> None:
        self.t_turn_s = t_turn_s
        self.straight = make_policy("straight")

    def reset(self, env, info):
        self.straight.reset(env, info)

    def act(self, obs, info):
        t = info["t_s"]
        if t < self.t_turn_s:
            return self.straight.act(obs, info)
        return np.array([0.3, 1.0] if t < self.t_turn_s + 5 else [1.0, 0.0], np.float32)


@pytest.mark.slow
def test_v2_returns_order_routes_as_their_reliable_tags_and_a_collision_loses():
    """Procgen training layout 10^6 (outside the held-out seeds): straight makes more tags
    reliable than S; v2's returns say so, v1's (log-det-dominated) do not. A route that
    drives straight and then into a rack loses to both under v2."""
    layout = 1_000_000
    res = {}
    for version in ("procgen", "procgen-v2"):
        env = make_env(version)
        for name in ("straight", "s"):
            res[version, name] = run_episode(env, make_policy(name), layout)
    res["procgen-v2", "crash"] = run_episode(env, _Crash(120.0), layout)
    for name in ("straight", "s"):  # the same episodes under both versions
        assert res["procgen", name].n_reliable == res["procgen-v2", name].n_reliable
    straight, s, crash = (res["procgen-v2", n] for n in ("straight", "s", "crash"))
    assert straight.collisions == s.collisions == 0 and crash.collisions == 1
    assert straight.n_reliable > s.n_reliable
    assert straight.episode_return > s.episode_return > crash.episode_return
    assert res["procgen", "s"].episode_return > res["procgen", "straight"].episode_return
