"""`relock/Procgen-v1`: the layout of each reset, its episodes against the plain env on the
same layout, the training range, the refusals; `testbed procgen` and `testbed policies
--scenario procgen`."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

import scenarios
import sim  # noqa: F401  (registers the relock envs)
from scenarios import procgen
from sim.envs import PROCGEN_ID, PROCGEN_IDS, PROCGEN_V4_ID
from sim.envs.procgen import ProcgenEnv, ProcgenVectorEnv
from sim.envs.relock_env import EnvError, RelockEnv
from sim.policies import cli_main as policies_main
from sim.policies.scripted import Straight
from tests.sim.test_vector_env import OneRobot, compare_runs

SHORT = {"time_budget_s": 12.0, "decision_period_s": 2.0}
#: short lively episodes (collisions and time-outs) on four training layouts
LIVELY = dict(time_budget_s=8.0, max_speed_mps=0.3, max_turn_rad_s=1.0, start_jitter_m=0.3,
              start_jitter_deg=20.0, layout_seeds=(1000, 1004))


def _episode(env, seed, options=None, steps=6):
    """(layout info, observations (K, n), rewards (K,)) of a fixed action sequence."""
    obs, info = env.reset(seed=seed, options=options)
    acts = [np.array([1.0, 0.3]), np.array([0.5, -0.5]), np.array([1.0, 0.0])]
    out, rew = [obs], []
    for k in range(steps):
        obs, r, term, trunc, info2 = env.step(acts[k % 3])
        out.append(obs)
        rew.append(r)
        if term or trunc:
            break
    return info, np.array(out), np.array(rew), info2


def test_reset_seed_picks_the_layout_and_matches_the_plain_env_on_it():
    env = ProcgenEnv(**SHORT)
    info, obs, rew, last = _episode(env, seed=5)
    assert info["layout_seed"] == 5 and last["layout_seed"] == 5
    assert env.scenario.space == procgen.layout(5).space
    plain = RelockEnv(scenario="procgen:5", **SHORT)
    _, obs_p, rew_p, last_p = _episode(plain, seed=5)
    np.testing.assert_allclose(obs, obs_p, atol=1e-6)
    np.testing.assert_allclose(rew, rew_p, atol=1e-9)
    assert last["n_tags"] == last_p["n_tags"] and last["reads_total"] == last_p["reads_total"]


@pytest.mark.slow
def test_a_layout_is_the_same_after_others_were_kept_and_evicted():
    env = ProcgenEnv(**SHORT)
    _, obs, rew, _ = _episode(env, seed=5)
    small = ProcgenEnv(layout_cache=1, **SHORT)
    for k in (5, 9, 3):
        _episode(small, seed=k, steps=1)
    _, obs_again, rew_again, _ = _episode(small, seed=5)
    np.testing.assert_allclose(obs_again, obs, atol=1e-6)
    np.testing.assert_allclose(rew_again, rew, atol=1e-9)


@pytest.mark.slow
def test_layout_option_and_training_range():
    env = ProcgenEnv(**SHORT)
    _, info = env.reset(seed=1, options={"layout_seed": 8})
    assert info["layout_seed"] == 8 and info["n_tags"] == len(env.tag_ids)
    assert env.scenario.space == procgen.layout(8).space
    train = ProcgenEnv(layout_seeds=(1000, 1010), **SHORT)
    assert train.layout_seed == 1000  # before the first reset
    seen = [train.reset(seed=s)[1]["layout_seed"] for s in range(6)]
    seen += [train.reset()[1]["layout_seed"] for _ in range(6)]
    assert all(1000 <= k < 1010 for k in seen) and len(set(seen)) >= 4
    again = ProcgenEnv(layout_seeds=(1000, 1010), **SHORT)
    assert [again.reset(seed=s)[1]["layout_seed"] for s in range(6)] == seen[:6]
    # seedless resets of the registered id draw new layouts from the env's generator
    free = gym.make(PROCGEN_ID, **SHORT).unwrapped
    free.reset(seed=3)
    assert free.layout_seed == 3
    ks = [free.reset()[1]["layout_seed"] for _ in range(3)]
    free.reset(seed=3)
    assert [free.reset()[1]["layout_seed"] for _ in range(3)] == ks and len(set(ks)) == 3


@pytest.mark.parametrize("kw, match", [
    ({"scenario": "warehouse"}, "layout comes from the reset"),
    ({"scenario": "procgen:x"}, "procgen:N"), ({"start_pose": (1.0, 1.0, 0.0)}, "start_pose"),
    ({"crop_x_m": (0.0, 5.0)}, "crop_x_m"), ({"layout_seeds": (5, 5)}, "layout_seeds"),
    ({"layout_seeds": (-1, 5)}, "layout_seeds"), ({"layout_seeds": "0-9"}, "layout_seeds"),
    ({"layout_cache": 0}, "layout_cache"), ({"max_speed_mps": -1.0}, "max_speed_mps")])
def test_bad_options_are_one_line_env_errors(kw, match):
    with pytest.raises(EnvError, match=match) as exc:
        ProcgenEnv(**kw)
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize("options, match", [
    ({"layout_seed": -1}, "layout_seed"), ({"layout_seed": 1.5}, "layout_seed"),
    ({"layout_seed": True}, "layout_seed"), ({"start": 1}, "unknown option")])
def test_bad_reset_options_are_refused(options, match):
    env = ProcgenEnv(**SHORT)
    with pytest.raises(EnvError, match=match):
        env.reset(seed=0, options=options)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_straight_drives_the_whole_budget_without_collision(seed):
    """The env's own footprint test: the start is free and a full-speed straight drive of
    the 180 s budget stays clear (10 s decisions: the motion is still sampled at 20 Hz)."""
    env = ProcgenEnv(decision_period_s=10.0)
    obs, info = env.reset(seed=seed)
    assert env.footprint.clearance_m(env.pose0[None, :2])[0] > 0.0
    pol = Straight()
    pol.reset(env, info)
    while True:
        obs, _, term, trunc, info = env.step(pol.act(obs, info))
        if term or trunc:
            break
    assert not info["collided"] and info["distance_m"] == pytest.approx(5.4, rel=0.02)
    assert info["n_heard"] >= 5


@pytest.mark.slow
def test_policies_cli_pairs_policies_on_the_seeds_layouts(capsys):
    rc = policies_main(["--scenario", "procgen", "--seeds", "3-4", "--policies", "straight,v",
                        "--budget", "8"])
    assert rc == 0
    out = capsys.readouterr()
    rows = [ln for ln in out.out.splitlines() if ln.startswith("procgen ")]
    # two policies, then their paired difference per metre and per episode
    assert len(rows) == 4 and sum("straight - v" in ln for ln in rows) == 2
    tags = {ln.split("seed ")[1].split(":")[0]: ln.split("/")[1].split(" ")[0]
            for ln in out.err.splitlines() if "straight" in ln and "seed" in ln}
    want = {str(s): str(len(RelockEnv(scenario=f"procgen:{s}").tag_ids)) for s in (3, 4)}
    assert tags == want


@pytest.mark.slow
def test_procgen_cli_writes_loads_and_keeps_foreign_files(tmp_path, capsys):
    from sim.cli import main

    out, png = tmp_path / "l.toml", tmp_path / "l.png"
    assert main(["procgen", "--seed", "4", "--out", str(out), "--png", str(png)]) == 0
    assert scenarios.load(out) == procgen.layout(4)
    assert png.read_bytes().startswith(b"\x89PNG")
    # an earlier output is replaced; a file that is not ours is kept (exit 2, one line)
    assert main(["procgen", "--seed", "6", "--out", str(out), "--png", str(png)]) == 0
    assert scenarios.load(out) == procgen.layout(6)
    mine = tmp_path / "mine.toml"
    mine.write_text("seed = 1\n", encoding="utf-8")
    capsys.readouterr()
    assert main(["procgen", "--seed", "4", "--out", str(mine)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--force" in err
    assert mine.read_text(encoding="utf-8") == "seed = 1\n"
    assert main(["procgen", "--seed", "4", "--out", str(mine), "--force"]) == 0
    assert scenarios.load(mine) == procgen.layout(4)
    # parameters, and bad input
    p = tmp_path / "p.toml"
    assert main(["procgen", "--seed", "2", "--out", str(p), "--param", "aisles=[1,1]",
                 "--param", "headings_deg=[90]"]) == 0
    sc = scenarios.load(p)
    assert sc == procgen.layout(2, procgen.ProcgenParams(aisles=(1, 1), headings_deg=(90,)))
    for bad in (["--seed", "-3"], ["--seed", "1", "--param", "aisles=[3,1]"],
                ["--seed", "1", "--param", "nope=1"], ["--seed", "1", "--param", "aisles"]):
        capsys.readouterr()
        assert main(["procgen", *bad, "--out", str(tmp_path / "x.toml")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("testbed procgen: ")
    assert not (tmp_path / "x.toml").exists()


@pytest.mark.slow
@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_vector_env_equals_single_procgen_envs_across_autoresets(mode):
    """Each robot on its own layout, a new one drawn at each autoreset, equal to
    SyncVectorEnv's ProcgenEnvs with the same seeds."""
    n = 3
    vec = gym.make_vec(PROCGEN_ID, num_envs=n, vectorization_mode="vector_entry_point",
                       autoreset_mode=mode, **LIVELY)
    ref = gym.make_vec(PROCGEN_ID, num_envs=n, vectorization_mode="sync",
                       vector_kwargs={"autoreset_mode": mode}, **LIVELY)
    assert isinstance(vec.unwrapped, ProcgenVectorEnv)
    assert vec.observation_space == ref.observation_space
    seen: set[int] = set()
    real_step = vec.step

    def step(a):
        out = real_step(a)
        seen.update(out[4]["layout_seed"].tolist())
        return out

    vec.step = step
    ends = compare_runs(vec, ref, steps=30, seed=11)
    assert ends >= n and len(seen) >= 3 and seen <= set(range(1000, 1004))
    # every robot's reader, whatever its layout, in the one mixed reader batch
    cores = vec.unwrapped.core
    batch = cores.reader_batch()
    assert batch is not None and batch.mixed and len(batch) == n
    for i in range(n):
        core, row = cores.where(i)
        assert batch.readers[i] is core.feed.reader(row)


@pytest.mark.slow
def test_vector_robots_follow_their_seeds_and_the_layout_option():
    """reset(seed=s) puts robot i on layout s + i (ProcgenEnv seeded s + i); the layout
    option puts the robots on one layout, stepped by one core, equal to single envs (each
    robot's solves are its own: relock's per-problem decisions); a sequence gives each robot
    its own."""
    kw = dict(time_budget_s=6.0)
    vec = ProcgenVectorEnv(num_envs=2, **kw)
    obs, info = vec.reset(seed=5)
    assert info["layout_seed"].tolist() == [5, 6]
    singles = [ProcgenEnv(**kw) for _ in range(2)]
    for i, e in enumerate(singles):
        o, inf = e.reset(seed=5 + i)
        assert np.array_equal(o, obs[i]) and inf["layout_seed"] == 5 + i
    obs, info = vec.reset(seed=5, options={"layout_seed": 7})
    assert info["layout_seed"].tolist() == [7, 7]
    assert vec.core.where(0)[0] is vec.core.where(1)[0]  # one core for the shared layout
    refs = [e.reset(seed=5 + i, options={"layout_seed": 7})[0] for i, e in enumerate(singles)]
    np.testing.assert_array_equal(obs, np.array(refs))
    a = np.array([[1.0, 0.2], [0.6, -0.4]], np.float32)
    for _ in range(6):
        obs, rew, te, tr, info = vec.step(a)
        for i, e in enumerate(singles):
            o, r, t1, t2, inf = e.step(a[i])
            np.testing.assert_allclose(obs[i], o, rtol=1e-7, atol=1e-6)
            assert rew[i] == pytest.approx(r, rel=1e-9, abs=1e-12)
            assert (te[i], tr[i]) == (t1, t2) and info["reads_total"][i] == inf["reads_total"]
    assert tr.all() and info["n_heard"].min() > 0
    _, info = vec.reset(seed=0, options={"layout_seed": [3, 9]})
    assert info["layout_seed"].tolist() == [3, 9]
    core, row = vec.core.where(0)
    assert core.scene_of(row).scenario.space == procgen.layout(3).space
    _, info = vec.reset(options={"layout_seed": 4, "reset_mask": np.array([False, True])})
    assert info["layout_seed"].tolist() == [3, 4] and info["_layout_seed"].tolist() == [0, 1]
    for bad, match in [({"layout_seed": -1}, "layout_seed"),
                       ({"layout_seed": [1, 2, 3]}, "sequence of 2"),
                       ({"layout": 1}, r"unknown option\(s\) \['layout'\]")]:
        with pytest.raises(EnvError, match=match):
            vec.reset(options=bad)
    with pytest.raises(EnvError, match="start_pose"):
        ProcgenVectorEnv(num_envs=2, start_pose=(1.0, 1.0, 0.0))


@pytest.mark.slow
def test_check_env_and_frames_of_the_procgen_vector_entry_point():
    check_env(OneRobot(ProcgenVectorEnv, time_budget_s=3.0), skip_close_check=True)
    vec = gym.make_vec(PROCGEN_ID, num_envs=2, vectorization_mode="vector_entry_point",
                       render_mode="rgb_array", time_budget_s=3.0)
    vec.reset(seed=3)
    frames = vec.render()
    singles = []
    for k in (3, 4):
        e = ProcgenEnv(render_mode="rgb_array", time_budget_s=3.0)
        e.reset(seed=k)
        singles.append(e.render())
    assert [f.shape for f in frames] == [f.shape for f in singles]
    for f, g in zip(frames, singles):
        np.testing.assert_array_equal(f, g)


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_mixed_core_equals_a_core_per_layout(backend, monkeypatch):
    """Every robot in the one mixed core (each on its own layout: its own solids, lidar
    boxes, room and tags, padded in the tracker to the longest list) gives the episodes of a
    core per layout (`mix_layouts=False`), across autoresets onto new layouts; on the
    compiled kernels and on the numpy reference paths. The mixed core's lidar equals MuJoCo's
    casts in each robot's own scene."""
    from relock.backend import numba_available
    from sim.envs.geometry import planar_se3

    if backend == "numba" and not numba_available():
        pytest.skip("numba is not installed")
    monkeypatch.setenv("RELOCK_BACKEND", backend)
    kw = {**LIVELY, "layout_seeds": (1000, 1006)}
    n = 5
    vec = gym.make_vec(PROCGEN_ID, num_envs=n, vectorization_mode="vector_entry_point", **kw)
    ref = gym.make_vec(PROCGEN_ID, num_envs=n, vectorization_mode="vector_entry_point",
                       mix_layouts=False, **kw)
    cores = vec.unwrapped.core
    widths: set[int] = set()
    real_step = vec.step

    def step(a):
        out = real_step(a)
        widths.update(cores.mixed.core.tracker.group_n_tags.tolist())
        return out

    vec.step = step
    ends = compare_runs(vec, ref, steps=24, seed=3)
    assert ends >= n and len(widths) >= 3
    assert cores.groups == [cores.mixed] and ref.unwrapped.core.mixed is None
    core = cores.mixed.core
    tr = core.tracker
    assert tr.tags_per_group == max(widths) and len(core.table.slots) >= 2
    ld = tr.logdet_terms(0.1)
    assert (ld[~tr.known] == 0.0).all() and (~tr.known).any()
    rng = np.random.default_rng(0)
    room = core.table.room_m()
    P = np.column_stack([rng.uniform(0.3, room[:, 0] - 0.3), rng.uniform(0.3, room[:, 1] - 0.3),
                         rng.uniform(-4, 4, n)])
    got = core.table.ranges(P)
    mx = core.observer.lidar_cfg.max_range_m
    for i in range(n):
        ob = core.table.slot(i).observer
        want = ob.lidar.cast(planar_se3(P[i:i + 1])[0] @ core.scene.world.T_base_lidar)[0]
        np.testing.assert_allclose(np.where((got[i] < 0) | (got[i] > mx), mx, got[i]),
                                   np.where((want < 0) | (want > mx), mx, want),
                                   rtol=0, atol=1e-9)


@pytest.mark.slow
def test_kept_scatterer_legs_leave_the_vector_episodes_as_they_were(monkeypatch):
    """The procedural vector env (every robot on its own layout, with its own clutter,
    across autoresets onto new layouts) gives the same reads, observations, rewards and
    infos, bit for bit, with the readers keeping each tag's scatterer-to-tag legs (the
    default) and computing them afresh (`ReaderBatch.leg_pairs_max = 0`)."""
    pytest.importorskip("numba")
    from sim.radio.reader import ReaderBatch

    advance, room = ReaderBatch.advance, ReaderBatch.leg_pairs_max
    tables = []

    def run(max_pairs):
        monkeypatch.setattr(ReaderBatch, "leg_pairs_max", max_pairs)
        reads = []

        def kept(self, *a, **kw):
            out = advance(self, *a, **kw)
            reads.append(out)
            if self._legs is not None:
                tables.append(self._legs)
            return out

        monkeypatch.setattr(ReaderBatch, "advance", kept)
        vec = gym.make_vec(PROCGEN_ID, num_envs=5, vectorization_mode="vector_entry_point",
                           **{**LIVELY, "layout_seeds": (1000, 1006)})
        steps = [vec.reset(seed=3)]
        rs = np.random.default_rng(3)
        for _ in range(24):
            a = rs.uniform(-1.0, 1.0, (5, 2)).astype(np.float32)
            a[:, 0] = np.maximum(a[:, 0], 0.2)
            steps.append(vec.step(a))
        monkeypatch.setattr(ReaderBatch, "advance", advance)
        return reads, steps

    ref_reads, ref = run(0)
    assert not tables
    got_reads, got = run(room)
    assert tables and int(tables[-1].state[0]) > 0
    assert len(got_reads) == len(ref_reads) and sum(len(b) for b in ref_reads) > 200
    for a, b in zip(got_reads, ref_reads):
        for f in ("row", "tag", "col", "t_s", "phase_rad", "rssi_dbm", "channel", "freq_hz"):
            assert np.array_equal(getattr(a, f), getattr(b, f)), f

    def same(x, y):
        if isinstance(x, dict):
            assert x.keys() == y.keys()
            for k in x:
                same(x[k], y[k])
        elif isinstance(x, (tuple, list)):
            for u, v in zip(x, y, strict=True):
                same(u, v)
        else:
            assert np.array_equal(np.asarray(x), np.asarray(y))

    ends = sum(int(np.count_nonzero(s[2] | s[3])) for s in got[1:])
    assert ends >= 5
    same(got, ref)

def _old_plausible_many(probs, P, req_side, floor_z_m):
    """The loop `relock.reliability.plausible_many` replaced: `plausible` of each candidate
    as it was written before (every read's offset, numpy's nan_to_num)."""
    from relock.problems import in_front

    G = probs.G
    g = probs.pseg[probs.seg]
    out = np.zeros((P.shape[0], G), bool)
    for k, p in enumerate(P):
        v = p[g] - probs.pos
        ok = in_front(probs, np.nan_to_num(p))
        if floor_z_m is not None:
            ok &= p[:, 2] >= floor_z_m
        con = req_side != 0
        nc = np.bincount(g, con, G)
        good = np.bincount(g, con & (req_side * v[:, 2] > 0), G)
        ok &= (nc == 0) | (good >= 0.5 * nc)
        out[k] = ok & np.all(np.isfinite(p), axis=1)
    return out


def _run(env, steps, seed):
    """Observations, rewards, ends and the tracker's infos of `steps` seeded random steps."""
    obs, _ = env.reset(seed=seed)
    rs = np.random.default_rng(seed)
    out = [obs]
    for _ in range(steps):
        a = np.column_stack([rs.uniform(0.3, 1.0, env.num_envs),
                             rs.uniform(-0.1, 0.1, env.num_envs)]).astype(np.float32)
        obs, r, te, tr, info = env.step(a)
        out += [obs, r, te, tr, info["n_reliable"], info["n_heard"], info["newly_reliable"]]
    return out


@pytest.mark.slow
def test_tracker_short_cuts_give_the_old_paths_episodes(monkeypatch):
    """The tracker's cheaper helpers (`plausible_many`, `cross3`, relock's `nan_to_num`)
    leave the procedural vector env's episodes as the helpers they replaced gave them
    (the old ones patched back in): several robots, varied actions, autoresets onto new
    layouts, tags becoming reliable."""
    import relock.primitives

    # slow, nearly straight drives: tags become reliable within an episode
    kw = dict(decision_period_s=1.0, time_budget_s=30.0, max_speed_mps=0.1)
    n, steps = 4, 50
    new = _run(gym.make_vec(PROCGEN_ID, num_envs=n, vectorization_mode="vector_entry_point",
                            **kw), steps, seed=5)
    with monkeypatch.context() as m:
        for mod in ("joint", "basin", "reliability"):
            m.setattr(f"relock.{mod}.plausible_many", _old_plausible_many)
        for mod in ("initial", "dipole"):
            m.setattr(f"relock.{mod}.cross3", np.cross)
        for mod in ("basin", "calibration", "calibration_flat", "dipole", "fit", "fusion",
                    "joint", "reliability", "unwrap", "wrapped"):
            m.setattr(f"relock.{mod}.nan_to_num", np.nan_to_num)
        m.setattr(relock.primitives, "cross3", np.cross)
        old = _run(gym.make_vec(PROCGEN_ID, num_envs=n, vectorization_mode="vector_entry_point",
                                **kw), steps, seed=5)
    ends = sum(int(np.count_nonzero(x)) for x in new[3::7] + new[4::7])
    assert ends >= n and int(np.max(new[5::7])) > 0      # autoresets, reliable tags
    for x, y in zip(new, old):
        np.testing.assert_allclose(np.asarray(x, float), np.asarray(y, float), rtol=1e-12,
                                   atol=1e-12)


def test_v4_plays_generator_v2_layouts_and_the_older_ids_v1():
    """`relock/Procgen-v4` (alias procgen-v4): each reset's seed picks layout "procgen:v2:k",
    the episode of the plain env on it; v1..v3 (and the alias procgen) keep v1's layouts."""
    from sim.policies.env_factory import ENV_ALIASES, make_env

    assert ENV_ALIASES["procgen-v4"] == PROCGEN_V4_ID and ENV_ALIASES["procgen"] == PROCGEN_ID
    env = gym.make(PROCGEN_V4_ID, **SHORT).unwrapped
    assert env.generator_version == 2 and env.cfg.reward_version == 2
    info, obs, rew, last = _episode(env, seed=5)
    assert info["layout_seed"] == 5 and env.cfg.scenario == "procgen:v2:5"
    assert env.scenario.space == procgen.layout(5, version=2).space
    assert env.scenario.space != procgen.layout(5).space or \
        env.scenario.route != procgen.layout(5).route
    plain = RelockEnv(scenario="procgen:v2:5", reward_version=2, **SHORT)
    _, obs_p, rew_p, _ = _episode(plain, seed=5)
    np.testing.assert_allclose(obs, obs_p, atol=1e-6)
    np.testing.assert_allclose(rew, rew_p, atol=1e-9)
    _, info = env.reset(seed=1, options={"layout_seed": 9})
    assert env.cfg.scenario == "procgen:v2:9"
    for env_id in PROCGEN_IDS[:3]:
        old = gym.make(env_id, **SHORT).unwrapped
        old.reset(seed=5)
        assert old.generator_version == 1 and old.cfg.scenario == "procgen:5"
    assert make_env("procgen-v4", **SHORT).cfg.scenario.startswith("procgen:v2:")
    with pytest.raises(EnvError, match="procgen:vV:N"):
        ProcgenEnv(scenario="procgen:v7:1")


@pytest.mark.slow
def test_v4_vector_robots_get_generator_v2_layouts():
    vec = gym.make_vec(PROCGEN_V4_ID, num_envs=2, vectorization_mode="vector_entry_point",
                       time_budget_s=4.0).unwrapped
    obs, info = vec.reset(seed=7)
    assert info["layout_seed"].tolist() == [7, 8]
    for i in range(2):
        core, row = vec.core.where(i)
        assert core.scene_of(row).scenario.space == procgen.layout(7 + i, version=2).space
    single = gym.make(PROCGEN_V4_ID, time_budget_s=4.0).unwrapped
    o, _ = single.reset(seed=8)
    np.testing.assert_array_equal(o, obs[1])


def test_procgen_cli_writes_a_generator_v2_layout(tmp_path, capsys):
    from sim.cli import main

    out = tmp_path / "g2.toml"
    assert main(["procgen", "--seed", "4", "--generator", "2", "--out", str(out)]) == 0
    assert scenarios.load(out) == procgen.layout(4, version=2)
    # --param over generator 2's preset
    assert main(["procgen", "--seed", "4", "--generator", "2", "--param", "aisles=[1,1]",
                 "--out", str(out)]) == 0
    p = procgen.PRESETS[2].model_copy(update={"aisles": (1, 1)})
    assert scenarios.load(out) == procgen.layout(4, p, version=2)
    capsys.readouterr()
    assert main(["procgen", "--seed", "4", "--generator", "9", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "allowed 1, 2" in err
