"""The PPO example: the action-repeat wrapper, and (with the optional `rl` extra) a short
training run's save → load → predict round trip through `testbed policies`' PPO policy."""

import json
from dataclasses import asdict

import numpy as np
import pytest

from sim.envs import ENV_SPECS, LAB_ID
from sim.envs.primitives import RoutePrimitives
from sim.envs.relock_env import RelockEnv
from sim.policies.train_ppo import (
    DEFAULT_PRIMITIVES,
    ActionRepeat,
    PrimitiveSubset,
    make_train_env,
    meta_path,
)

pytestmark = pytest.mark.slow  # seconds each: `make test-fast` leaves them out

LAB = ENV_SPECS[LAB_ID]


def test_action_repeat_holds_the_primitive_and_sums_rewards():
    env = ActionRepeat(RoutePrimitives(RelockEnv(**{**LAB, "time_budget_s": 7.0})), repeat=3)
    ref = RoutePrimitives(RelockEnv(**{**LAB, "time_budget_s": 7.0}))
    env.reset(seed=3)
    ref.reset(seed=3)
    for _ in range(2):
        _, r, term, trunc, info = env.step(0)
        r_ref = sum(ref.step(0)[1] for _ in range(3))
        assert r == pytest.approx(r_ref)
    assert info["t_s"] == 6.0 and env.env_steps == 6
    _, _, term, trunc, info = env.step(4)  # one step left in the budget: stops there
    assert trunc and info["t_s"] == 7.0 and env.env_steps == 7
    assert info["distance_m"] == pytest.approx(6 * env.unwrapped.cfg.max_speed_mps)


def test_train_env_is_discrete_with_the_env_observation():
    env = make_train_env("lab", repeat=2, time_budget_s=4.0)
    assert env.action_space.n == len(DEFAULT_PRIMITIVES) and "stop" not in DEFAULT_PRIMITIVES
    assert env.observation_space.shape == RelockEnv(**LAB).observation_space.shape
    sub = PrimitiveSubset(RoutePrimitives(env.unwrapped), ("stop", "left"))
    assert sub.action_space.n == 2 and [sub.action(k) for k in (0, 1)] == [4, 1]
    with pytest.raises(ValueError, match="allowed"):
        PrimitiveSubset(RoutePrimitives(env.unwrapped), ("teleport",))


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    pytest.importorskip("stable_baselines3")
    from sim.policies.train_ppo import train

    out = tmp_path_factory.mktemp("ppo") / "policy.zip"
    res = train("lab", 1.0, out, seed=0, n_envs=2, max_steps=64, time_budget_s=30.0,
                ppo_kw={"n_steps": 16, "batch_size": 32})
    return out, res


def test_short_training_saves_model_and_sidecar(trained):
    out, res = trained
    assert out.exists() and res["timesteps"] == 64
    meta = json.loads(meta_path(out).read_text())
    n = RelockEnv(**LAB).observation_space.shape[0]
    assert meta["primitives"] and meta["repeat"] == 3 and meta["env_options"]["time_budget_s"] == 30
    assert len(meta["obs_norm"]["mean"]) == n and min(meta["obs_norm"]["var"]) >= 0
    assert res["env_steps"] >= 64 * 3 - 2 * 3  # the last decision of an episode may be cut


def test_ppo_policy_round_trip_is_deterministic(trained):
    from sim.policies.evaluate import make_policy, run_episode

    out, _ = trained
    pol = make_policy(f"ppo:{out}")
    assert pol.primitives == DEFAULT_PRIMITIVES and pol.repeat == 3
    env = RelockEnv(**{**LAB, "time_budget_s": 9.0})
    a = asdict(run_episode(env, pol, seed=2000))
    b = asdict(run_episode(env, make_policy(f"ppo:{out}"), seed=2000))
    a.pop("wall_s"), b.pop("wall_s")
    assert repr(a) == repr(b) and a["steps"] == 9  # (repr: NaN errors when none is reliable)
    # each decision is held for `repeat` env steps, mapped to the env's (v, ω) box
    obs, info = env.reset(seed=1)
    pol.reset(env, info)
    calls = []
    predict = pol.model.predict
    pol.model.predict = lambda o, **kw: calls.append(o) or predict(o, **kw)
    acts = [pol.act(obs, info) for _ in range(6)]
    assert len(calls) == 2 and all(np.all(np.abs(x) <= 1.0) and x.shape == (2,) for x in acts)
    assert not np.allclose(calls[0], obs)  # normalised with the training statistics


def test_a_discrete_model_without_its_sidecar_is_refused(trained, tmp_path):
    from sim.policies.evaluate import PolicyError, make_policy

    out, _ = trained
    lone = tmp_path / "lone.zip"
    lone.write_bytes(out.read_bytes())
    with pytest.raises(PolicyError, match="sidecar"):
        make_policy(f"ppo:{lone}")


def test_the_shipped_lab_policy_drives_past_the_banner_without_collision():
    """assets/policies/ppo_lab.zip (5 min of training, seed 0) on a held-out seed: no
    collision, and more reliable tags per metre than the straight route of the same seed."""
    pytest.importorskip("stable_baselines3")
    from pathlib import Path

    from sim.policies.evaluate import make_policy, run_episode

    path = Path(__file__).resolve().parents[2] / "assets" / "policies" / "ppo_lab.zip"
    env = RelockEnv(**LAB)
    ppo = run_episode(env, make_policy(f"ppo:{path}"), seed=2000)
    straight = run_episode(env, make_policy("straight"), seed=2000)
    assert ppo.collisions == 0 and ppo.n_reliable >= 45
    assert ppo.n_reliable / ppo.distance_m > straight.n_reliable / straight.distance_m


def test_a_policy_file_with_a_foreign_pickled_entry_is_refused_without_unpickling(tmp_path):
    """The zip's pickled entries are replaced, never unpickled; an unknown one is refused."""
    pytest.importorskip("stable_baselines3")
    import base64
    import pickle
    import zipfile
    from pathlib import Path

    from sim.policies.evaluate import PolicyError, make_policy

    shipped = Path(__file__).resolve().parents[2] / "assets" / "policies" / "ppo_lab.zip"
    marker = tmp_path / "ran"

    class Boom:
        def __reduce__(self):
            return (Path.touch, (marker,))

    bad = tmp_path / "bad.zip"
    with zipfile.ZipFile(shipped) as src, zipfile.ZipFile(bad, "w") as dst:
        for name in src.namelist():
            blob = src.read(name)
            if name == "data":
                d = json.loads(blob)
                payload = base64.b64encode(pickle.dumps(Boom())).decode()
                d["action_space"] = {":serialized:": payload}  # replaced: never unpickled
                blob = json.dumps(d).encode()
            dst.writestr(name, blob)
    (tmp_path / "bad.meta.json").write_text(
        (shipped.parent / "ppo_lab.meta.json").read_text())
    make_policy(f"ppo:{bad}")
    assert not marker.exists()
    with zipfile.ZipFile(bad) as src:
        d = json.loads(src.read("data"))
    d["sneaky"] = {":serialized:": base64.b64encode(pickle.dumps(Boom())).decode()}
    worse = tmp_path / "worse.zip"
    with zipfile.ZipFile(bad) as src, zipfile.ZipFile(worse, "w") as dst:
        for name in src.namelist():
            dst.writestr(name, json.dumps(d).encode() if name == "data" else src.read(name))
    with pytest.raises(PolicyError, match="sneaky"):
        make_policy(f"ppo:{worse}")
    assert not marker.exists()


def test_procgen_training_env_draws_its_layouts_from_the_range(tmp_path, capsys):
    from sim.envs.procgen import TRAIN_LAYOUTS
    from sim.policies.train_ppo import _layout_range, main

    env = make_train_env("procgen", layout_seeds=(10, 12), time_budget_s=4.0)
    seen = {env.reset(seed=s)[1]["layout_seed"] for s in range(4)}
    assert seen <= {10, 11}
    assert _layout_range("procgen", None) == TRAIN_LAYOUTS
    assert _layout_range("relock/Procgen-v1", "5-9") == (5, 10)
    assert _layout_range("procgen-v2", None) == _layout_range("relock/Procgen-v2", None) \
        == TRAIN_LAYOUTS
    assert _layout_range("lab", None) is None
    for argv in (["--env", "lab", "--layouts", "1-2"], ["--env", "procgen", "--layouts", "9-1"],
                 ["--env", "procgen", "--layouts", "x"]):
        assert main([*argv, "--out", str(tmp_path / "p.zip")]) == 2
        assert capsys.readouterr().err.count("\n") == 1
    assert not (tmp_path / "p.zip").exists()


@pytest.mark.parametrize("env_name, kw", [
    ("lab", {"time_budget_s": 7.0}),
    ("procgen", {"time_budget_s": 5.0, "layout_seeds": (1000, 1003)})])
def test_native_vec_env_plays_what_dummy_vec_env_plays(env_name, kw):
    """The SB3 adapter over the native vector env against DummyVecEnv of the single-env
    training stack, same seeds and actions (slalom included): observations, summed
    rewards, dones, terminal observations and truncation flags, across autoresets."""
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sim.policies.train_ppo import make_native_vec_env

    prims = ("straight", "left", "slalom", "stop")
    nat = make_native_vec_env(env_name, 2, prims, repeat=3, **kw)
    ref = DummyVecEnv([lambda: make_train_env(env_name, prims, repeat=3, **kw)] * 2)
    assert nat.action_space == ref.action_space
    assert nat.observation_space == ref.observation_space
    nat.seed(3)
    ref.seed(3)
    np.testing.assert_allclose(nat.reset(), ref.reset(), rtol=1e-7, atol=1e-6)
    acts = np.array([[2, 0], [2, 1], [0, 2], [1, 3], [2, 2], [3, 2], [0, 1]])
    ends = 0
    for a in acts:
        o1, r1, d1, i1 = nat.step(a)
        o2, r2, d2, i2 = ref.step(a)
        np.testing.assert_allclose(o1, o2, rtol=1e-7, atol=1e-6)
        np.testing.assert_allclose(r1, r2, rtol=1e-6, atol=1e-6)
        assert np.array_equal(d1, d2)
        for i in np.flatnonzero(d2):
            np.testing.assert_allclose(i1[i]["terminal_observation"],
                                       i2[i]["terminal_observation"], rtol=1e-7, atol=1e-6)
            assert i1[i]["TimeLimit.truncated"] == i2[i]["TimeLimit.truncated"]
            # the ended episode's last info, as the single env's last step gives it
            for k in ("n_reliable", "n_tags", "collided"):
                assert i1[i][k] == i2[i][k], k
            assert i1[i]["distance_m"] == pytest.approx(i2[i]["distance_m"], abs=1e-9)
            ends += 1
    assert ends >= 2
    assert nat.get_attr("env_steps") == ref.get_attr("env_steps")
    with pytest.raises(ValueError, match="indices"):
        nat.step(np.array([0, 7]))


def test_vector_training_saves_a_model_that_loads_and_acts(tmp_path):
    pytest.importorskip("stable_baselines3")
    from sim.policies.evaluate import make_policy, run_episode
    from sim.policies.train_log import is_png, read_curve_csv
    from sim.policies.train_ppo import main, train

    out = tmp_path / "vec.zip"
    res = train("procgen", 1.0, out, seed=0, n_envs=4, max_steps=256, vector=True,
                time_budget_s=15.0, layout_seeds=(1000, 1010),
                ppo_kw={"n_steps": 32, "batch_size": 64}, tb_dir=tmp_path / "tb",
                curve=tmp_path / "curve.png")
    assert out.exists() and res["timesteps"] == 256
    # the log: one curve row per ended episode (5 decisions each, 15 s / 3 s), TensorBoard
    rows = read_curve_csv(tmp_path / "curve.csv")
    assert is_png(tmp_path / "curve.png") and len(rows) == res["episodes"] >= 256 // 5 - 4
    assert all(r.length <= 5 and 0 <= r.n_reliable <= r.n_tags for r in rows)
    assert [r.decisions for r in rows] == sorted(r.decisions for r in rows) and \
        rows[-1].decisions <= 256
    assert list((tmp_path / "tb").glob("ppo_1/events.out.tfevents.*"))
    meta = json.loads(meta_path(out).read_text())
    assert meta["vector"] is True and meta["n_envs"] == 4 and meta["ppo"]["gamma"] == 0.97
    assert res["env_steps"] >= 256 * 3 - 4 * 3 * 12  # episodes of 5 decisions, the last cut
    pol = make_policy(f"ppo:{out}")
    from sim.envs.procgen import ProcgenEnv

    ep = run_episode(ProcgenEnv(time_budget_s=6.0), pol, seed=7)
    assert ep.steps == 6
    # the CLI's vector path, and its refusal of a scenario (no vector entry point)
    assert main(["--env", "lab", "--vector", "--minutes", "0.05", "--n-envs", "2",
                 "--out", str(tmp_path / "cli.zip"), "--budget", "6"]) == 0
    assert (tmp_path / "cli.zip").exists()
    assert main(["--env", "single_v", "--vector", "--out", str(tmp_path / "x.zip")]) == 2
    assert not (tmp_path / "x.zip").exists()
    # a --curve that is someone else's file is refused before any training, and kept
    mine = tmp_path / "notes.png"
    mine.write_text("not a plot")
    assert main(["--env", "procgen", "--out", str(tmp_path / "y.zip"), "--curve",
                 str(mine)]) == 2
    assert mine.read_text() == "not a plot" and not (tmp_path / "y.zip").exists()


def test_worker_processes_play_what_one_native_vec_env_plays():
    """`SubprocNativeVecEnv` (robots split over 2 processes) against one `NativeVecEnv` of
    the same robots, seeds and actions: observations, rewards, dones, terminal observations
    and the ended episodes' info; a worker that cannot build its env is reported."""
    pytest.importorskip("stable_baselines3")
    from sim.policies.sb3_vec import SubprocNativeVecEnv
    from sim.policies.train_ppo import make_native_vec_env

    kw = {"time_budget_s": 5.0, "layout_seeds": (1000, 1003)}
    prims = ("straight", "left", "slalom", "stop")
    # fork: the workers start in a second, not a spawn's ~10 s of imports (the training's
    # default, spawn, is what the next test runs)
    sub = SubprocNativeVecEnv(make_native_vec_env, 3, 2, "fork", env_name="procgen",
                              primitives=prims, repeat=3, **kw)
    try:
        nat = make_native_vec_env("procgen", 3, prims, repeat=3, **kw)
        assert sub.offsets.tolist() == [0, 2, 3]
        assert sub.observation_space == nat.observation_space
        assert sub.action_space == nat.action_space
        assert sub.seed(3) == nat.seed(3) == [3, 4, 5]
        np.testing.assert_allclose(sub.reset(), nat.reset(), rtol=1e-7, atol=1e-6)
        rng = np.random.default_rng(0)
        ends = 0
        for _ in range(6):
            a = rng.integers(0, len(prims), 3)
            o1, r1, d1, i1 = sub.step(a)
            o2, r2, d2, i2 = nat.step(a)
            np.testing.assert_allclose(o1, o2, rtol=1e-7, atol=1e-6)
            np.testing.assert_allclose(r1, r2, rtol=1e-6, atol=1e-6)
            assert np.array_equal(d1, d2)
            for i in np.flatnonzero(d1):
                np.testing.assert_allclose(i1[i]["terminal_observation"],
                                           i2[i]["terminal_observation"], atol=1e-6)
                assert i1[i]["n_reliable"] == i2[i]["n_reliable"]
                assert i1[i]["TimeLimit.truncated"] == i2[i]["TimeLimit.truncated"]
                ends += 1
        assert ends >= 3  # every robot's 5 s episode ended at least once
        assert sub.get_attr("env_steps") == nat.get_attr("env_steps")
        assert sub.get_attr("env_steps", [2]) == nat.get_attr("env_steps", [2])
        assert sub.get_attr("cpu_s")[0] > 0
    finally:
        sub.close()
    with pytest.raises(ValueError, match="time_budget_s"):  # the env's own message
        SubprocNativeVecEnv(make_native_vec_env, 2, 2, "fork", env_name="procgen",
                            primitives=prims, time_budget_s=-1.0)
    with pytest.raises(ValueError, match="n_procs"):
        SubprocNativeVecEnv(make_native_vec_env, 2, 3, env_name="procgen", primitives=prims)


def test_training_in_worker_processes_with_one_second_decisions(tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    from sim.policies.train_ppo import main, train

    out = tmp_path / "p2.zip"
    res = train("procgen", 1.0, out, seed=0, n_envs=2, n_procs=2, repeat=1, max_steps=32,
                time_budget_s=5.0, layout_seeds=(1000, 1010), reward={"newly_reliable": 5.0},
                ppo_kw={"n_steps": 16, "batch_size": 32})
    meta = json.loads(meta_path(out).read_text())
    # one env step a decision; γ per 1 s decision from the 100 s horizon
    assert res["timesteps"] == res["env_steps"] == 32
    assert meta["n_procs"] == 2 and meta["repeat"] == 1 and meta["ppo"]["gamma"] == 0.99
    assert 0 < meta["cpu_s"] and meta["env_options"]["reward"] == {"newly_reliable": 5.0}
    for argv in (["--procs", "3", "--n-envs", "2"], ["--procs", "2", "--single-envs"],
                 ["--gamma", "0"], ["--batch-size", "1"], ["--n-epochs", "0"],
                 ["--reward", "newly=3"], ["--reward", "logdet=-1"]):
        assert main(["--env", "procgen", *argv, "--out", str(tmp_path / "x.zip")]) == 2
        assert capsys.readouterr().err.count("\n") == 1
    assert main(["--env", "procgen", "--procs", "2", "--n-envs", "2", "--budget", "-1",
                 "--out", str(tmp_path / "x.zip")]) == 2  # refused by the workers' env
    assert "time_budget_s" in capsys.readouterr().err
    assert main(["--env", "single_v", "--procs", "2", "--out", str(tmp_path / "x.zip")]) == 2
    assert "--procs" in capsys.readouterr().err
    assert not (tmp_path / "x.zip").exists()
