"""The scene builders' array operations and caches (a reset's new layout) against their
per-item loops (``RELOCK_SCENE_BUILD=reference``, `scenarios.reference_build`): the same
solids, tags, compiled MuJoCo models, radio scenes, check verdicts and episodes."""

from __future__ import annotations

from dataclasses import fields

import mujoco
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import scenarios
from scenarios import procgen
from scenarios.layout import lidar_proxies, rack_solids
from sim.envs.procgen import ProcgenEnv, ProcgenVectorEnv
from sim.radio.scene import from_model, from_model_loop
from sim.seeding import rngs
from sim.world import build
from tests.sim.test_vector_env import compare_runs

#: procedural layouts of one and two aisles, every heading, and a hand-written warehouse
LAYOUTS = [1_000_001, 1_000_002, 7, 2003]
WAREHOUSE = pytest.param("warehouse", marks=pytest.mark.slow)


def _scenario(k: int | str) -> scenarios.Scenario:
    return procgen.layout(k) if isinstance(k, int) else scenarios.load(k)


def _model_bytes(m: mujoco.MjModel) -> np.ndarray:
    buf = np.zeros(mujoco.mj_sizeModel(m), np.uint8)
    mujoco.mj_saveModel(m, None, buf)
    return buf


def _reference(monkeypatch: pytest.MonkeyPatch, on: bool) -> None:
    if on:
        monkeypatch.setenv("RELOCK_SCENE_BUILD", "reference")
    else:
        monkeypatch.delenv("RELOCK_SCENE_BUILD", raising=False)
    assert scenarios.reference_build() is on


def _layout_parts(sc: scenarios.Scenario) -> tuple:
    tags = scenarios.tag_layout(sc, np.random.default_rng(3))
    racks = [rack_solids(r) for r in sc.space.racks]
    return (scenarios.solids(sc), lidar_proxies(sc), tags.ids, tags.pos_m, tags.R_world_tag,
            [(s, [np.concatenate([c, z, R.ravel()]) for c, z, R in b]) for s, b in racks])


@pytest.mark.parametrize("k", [*LAYOUTS, WAREHOUSE])
def test_solids_tags_and_world_equal_the_loops(k, monkeypatch):
    sc = _scenario(k)
    out = {}
    for on in (True, False, False):  # the second arrays pass: from the racks' cache
        _reference(monkeypatch, on)
        w = build(sc, rngs(int(sc.seed))["layout"])
        out.setdefault(on, []).append((_layout_parts(sc), w))
    (ref, w_ref), = out[True]
    for parts, w in out[False]:
        assert parts[0] == ref[0] and parts[1] == ref[1] and parts[2] == ref[2]
        assert np.array_equal(parts[3], ref[3]) and np.array_equal(parts[4], ref[4])
        for (s, boxes), (s_ref, boxes_ref) in zip(parts[5], ref[5]):
            assert s == s_ref and len(boxes) == len(boxes_ref)
            assert all(np.array_equal(a, b) for a, b in zip(boxes, boxes_ref))
        # the compiled worlds byte for byte: every geom, site, body and option
        assert np.array_equal(_model_bytes(w.model), _model_bytes(w_ref.model))
        assert np.array_equal(_model_bytes(w.lidar_model), _model_bytes(w_ref.lidar_model))
        assert np.array_equal(w.tag_pos_m, w_ref.tag_pos_m) and w.tag_ids == w_ref.tag_ids
        for a in w.antenna_ids:
            assert np.array_equal(w.T_base_antenna_true[a], w_ref.T_base_antenna_true[a])
    # the cached racks' boxes cannot be changed through what rack_solids returns
    boxes = rack_solids(sc.space.racks[0])[1]
    if boxes:
        with pytest.raises(ValueError):
            boxes[0][0][0] = 1.0


@pytest.mark.parametrize("k", [*LAYOUTS, WAREHOUSE])
def test_radio_scene_equals_the_geom_loop(k):
    sc = _scenario(k)
    w = build(sc, rngs(int(sc.seed))["layout"])
    a, b = from_model(w.model, w.data), from_model_loop(w.model, w.data)
    assert a.face_center.shape[0] == 6 * a.box_center.shape[0] + a.plane_point.shape[0]
    for f in fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(y, np.ndarray):
            assert x.dtype == y.dtype and np.array_equal(x, y), f.name
        else:
            assert x == y, f.name


def test_radio_scene_refuses_a_geom_without_a_radio_material():
    sc = procgen.layout(7)
    w = build(sc, rngs(int(sc.seed))["layout"])
    g = int(np.flatnonzero(w.model.geom_group == 3)[5])
    w.model.geom_matid[g] = -1
    name = w.model.geom(g).name
    for f in (from_model, from_model_loop):
        with pytest.raises(ValueError, match=f"radio geom '{name}' \\(group 3\\) has no "
                                             "material"):
            f(w.model, w.data)


def _broken(kind: str) -> scenarios.Scenario:
    sc = procgen.layout(1_000_002)
    data = sc.model_dump(mode="python")
    if kind == "route":  # the route's start inside a rack of the robot's row
        rack = data["space"]["racks"][3]
        data["route"]["start_m"] = (rack["center_m"][0], rack["center_m"][1])
    elif kind == "outside":  # a clutter item moved past the room's far wall
        data["space"]["clutter"] = [{"name": "stray", "center_m": (1.0, 40.0, 0.5),
                                     "size_m": (0.5, 0.5, 1.0), "material": "plastic"}]
    else:  # the route shifted so that it passes 0.1 m from a rack's face
        data["space"]["clutter"] = [{"name": "bin_x", "center_m": (*data["route"]["start_m"],
                                                                   0.5),
                                     "size_m": (0.2, 0.2, 1.0), "material": "plastic",
                                     "yaw_deg": 30.0}]
        data["route"]["start_m"] = (data["route"]["start_m"][0] + 0.35,
                                    data["route"]["start_m"][1] + 0.35)
    return scenarios.from_dict(data)


@pytest.mark.parametrize("kind, match", [
    ("route", r"route: point .* m from 'r\d"), ("outside", "'stray' extends outside"),
    ("near", "m from 'bin_x'; clearance")])
def test_check_refuses_as_the_loops_do(kind, match, monkeypatch):
    sc = _broken(kind)
    msgs = []
    for on in (True, False):
        _reference(monkeypatch, on)
        with pytest.raises(scenarios.ScenarioError, match=match) as err:
            scenarios.check_scenario(sc, resources=False)
        msgs.append(str(err.value))
    assert msgs[0] == msgs[1]


def _first_steps(env: ProcgenEnv, k: int) -> tuple[np.ndarray, np.ndarray]:
    obs, _ = env.reset(seed=3, options={"layout_seed": k})
    out, rew = [obs], []
    for a in ([1.0, 0.3], [0.5, -0.5], [1.0, 0.0]):
        obs, r, *_ = env.step(np.array(a))
        out.append(obs)
        rew.append(r)
    return np.array(out), np.array(rew)


@pytest.mark.slow
def test_a_reset_onto_a_layout_gives_the_reference_build_s_episode(monkeypatch):
    runs = {}
    for on in (True, False):
        _reference(monkeypatch, on)
        env = ProcgenEnv(time_budget_s=12.0, decision_period_s=2.0)  # a scene of its own
        runs[on] = [_first_steps(env, k) for k in (1_000_003, 11)]
    for (o, r), (o_ref, r_ref) in zip(runs[False], runs[True]):
        np.testing.assert_allclose(o, o_ref, rtol=0, atol=1e-12)
        np.testing.assert_allclose(r, r_ref, rtol=0, atol=1e-12)


class _UnderReference:
    """A vector env whose resets and steps (autoresets: new layouts) build with the
    reference loops."""

    def __init__(self, env: ProcgenVectorEnv, monkeypatch: pytest.MonkeyPatch) -> None:
        self.env, self.mp = env, monkeypatch
        self.num_envs = env.num_envs

    def _run(self, f, *a, **kw):
        self.mp.setenv("RELOCK_SCENE_BUILD", "reference")
        try:
            return f(*a, **kw)
        finally:
            self.mp.delenv("RELOCK_SCENE_BUILD")

    def reset(self, **kw):
        return self._run(self.env.reset, **kw)

    def step(self, a):
        return self._run(self.env.step, a)


@pytest.mark.slow
def test_vector_autoresets_build_the_reference_s_layouts(monkeypatch):
    """Short lively episodes on a training range: each autoreset's new layout built by the
    arrays equals the loops' (observations, rewards, infos across the autoresets)."""
    monkeypatch.delenv("RELOCK_SCENE_BUILD", raising=False)
    kw = dict(time_budget_s=6.0, max_speed_mps=0.3, max_turn_rad_s=1.0, start_jitter_m=0.3,
              start_jitter_deg=20.0, layout_seeds=(1_200_000, 1_300_000), layout_cache=1,
              autoreset_mode=AutoresetMode.SAME_STEP)
    vec = ProcgenVectorEnv(3, **kw)
    ref = _UnderReference(ProcgenVectorEnv(3, **kw), monkeypatch)
    seen: set[int] = set()
    real = vec.step

    def step(a):
        out = real(a)
        seen.update(out[4]["layout_seed"].tolist())
        return out

    vec.step = step  # type: ignore[method-assign]
    ends = compare_runs(vec, ref, steps=16, seed=5, rtol=1e-12)
    assert ends >= 3 and len(seen) >= 5
