"""Scenario schema, built-ins, loading, one-line errors and the TOML round trip."""

import tomllib

import numpy as np
import pytest

import scenarios
from scenarios import ScenarioError
from scenarios.budget import estimate
from scenarios.routes import polyline_length_m, route_polyline
from scenarios.schema import Route

# The paper-campaign replicas; `real_*` replicate the real measurements instead
# (sim/studies/fidelity.py).
LAB = [n for n in scenarios.builtin()
       if not n.startswith("warehouse") and not n.startswith("real_")]


def test_builtins_present():
    names = set(scenarios.builtin())
    for setup in ("back2back", "side2side", "single", "horizontal"):
        assert {f"{setup}_v", f"{setup}_s"} <= names
    assert "warehouse" in names
    assert scenarios.load("default") == scenarios.load("side2side_s")


@pytest.mark.parametrize("name", scenarios.builtin())
def test_builtin_loads_checks_and_round_trips(name):
    sc = scenarios.load(name)
    scenarios.check_scenario(sc)
    assert sc.name == name
    again = scenarios.from_dict(tomllib.loads(scenarios.dump_toml(sc)))
    assert again == sc


@pytest.mark.parametrize("name", LAB)
def test_lab_matches_the_paper_campaign(name):
    sc = scenarios.load(name)
    assert sc.robot.speed_mps == pytest.approx(0.02)
    heights = sorted(a.height_m for a in sc.robot.antennas)
    assert heights == pytest.approx([0.63, 1.07, 1.53, 1.93])
    assert {a.side for a in sc.robot.antennas} == {"left"}
    assert 160 < sc.duration_s < 200  # ≈ 3 min at 2 cm/s
    tags = scenarios.tag_layout(sc, np.random.default_rng(0))
    n_banners = len(sc.space.banners)
    assert len(tags.ids) == 50 * n_banners
    for b in sc.space.banners:
        assert sorted((b.width_m, b.height_m)) == pytest.approx([0.5, 2.0])
    # robot-to-banner distance within the paper's 0.5–1.5 m (banner planes at y = 3.5 m)
    xy = route_polyline(sc.route)
    d = 3.5 - xy[:, 1]
    assert d.min() == pytest.approx(0.5, abs=0.05)
    assert d.max() <= 1.5 + 1e-6
    materials = {s.material for s in scenarios.solids(sc)}
    assert {"metal", "wood", "concrete", "glass", "plastic", "cardboard"} <= materials


def test_warehouse_large_is_a_multi_aisle_warehouse_of_10k_tags():
    sc = scenarios.load("warehouse_large")
    tags = scenarios.tag_layout(sc, np.random.default_rng(1))
    assert len(tags.ids) >= 10_000 and len(set(tags.ids)) == len(tags.ids)
    rows = {r.center_m[1] for r in sc.space.racks}
    assert len(rows) >= 4 and len(sc.route.aisle_y_m) >= 4
    # antennas on both sides: every aisle pass reads the rack faces on either hand
    assert {a.side for a in sc.robot.antennas} == {"left", "right"}
    # every tag sits on a carton face toward an aisle the patrol drives
    aisles = np.asarray(sc.route.aisle_y_m)
    gap = np.abs(tags.pos_m[:, 1][:, None] - aisles[None, :]).min(axis=1)
    assert gap.max() < 1.5
    assert estimate(sc).memory_bytes < 4 * 2**30


def test_warehouse_size():
    sc = scenarios.load("warehouse")
    assert sc.space.room.size_m[0] >= 20 and sc.space.room.size_m[1] >= 10
    assert len(scenarios.tag_layout(sc, np.random.default_rng(1)).ids) >= 1000
    assert polyline_length_m(route_polyline(sc.route)) >= 100


def test_tag_frames_are_rotations_with_dipole_in_the_surface():
    sc = scenarios.load("side2side_s")
    tags = scenarios.tag_layout(sc, np.random.default_rng(3))
    R = tags.R_world_tag
    eye = np.einsum("nji,njk->nik", R, R)
    np.testing.assert_allclose(eye, np.broadcast_to(np.eye(3), eye.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    # banner faces -y: normal (site z) is -y, dipole (site x) in the x-z plane
    np.testing.assert_allclose(R[:, :, 2], np.tile([0.0, -1.0, 0.0], (len(R), 1)), atol=1e-12)
    np.testing.assert_allclose(R[:, 1, 0], 0.0, atol=1e-12)
    # random orientations differ between tags, and are reproducible for the same rng
    assert np.std(np.arctan2(R[:, 2, 0], R[:, 0, 0])) > 0.3
    again = scenarios.tag_layout(sc, np.random.default_rng(3))
    np.testing.assert_array_equal(again.R_world_tag, R)
    wh = scenarios.load("warehouse")
    tw = scenarios.tag_layout(wh, np.random.default_rng(3))
    np.testing.assert_allclose(np.linalg.det(tw.R_world_tag), 1.0, atol=1e-12)


def test_shelf_tags_grid_on_each_carton_face():
    # rows x cols tags on equal cells of each carton's aisle-facing side; 1 x 1: its centre
    base = scenarios.load("warehouse")
    one = scenarios.tag_layout(base, np.random.default_rng(3))
    pop = base.tags[0].model_copy(update={"rows": 3, "cols": 2})
    sc = base.model_copy(update={"tags": (pop,)})
    many = scenarios.tag_layout(sc, np.random.default_rng(3))
    assert len(many.ids) == 6 * len(one.ids) == scenarios.budget.estimate(sc).tags
    assert len(set(many.ids)) == len(many.ids)
    P = many.pos_m.reshape(len(one.ids), 6, 3)  # box by box
    # the six cell centres of a box average to its single centred tag, on the same face
    np.testing.assert_allclose(P.mean(axis=1), one.pos_m, atol=1e-9)
    n = many.R_world_tag[:, :, 2].reshape(len(one.ids), 6, 3)
    np.testing.assert_allclose(np.einsum("bkj,bj->bk", P - one.pos_m[:, None], n[:, 0]), 0.0,
                               atol=1e-9)
    rack = base.space.racks[0]
    w, h = rack.box_size_m[0], rack.box_size_m[2]
    d = P - one.pos_m[:, None]
    assert np.allclose(np.sort(np.unique(np.round(d[..., 2], 9))), [-h / 3, 0.0, h / 3])
    np.testing.assert_allclose(np.abs(d[..., 0]), w / 4, atol=1e-9)  # racks run along x


def test_route_generators():
    v = route_polyline(Route(kind="v", start_m=(0.0, 0.0), length_m=2.0, width_m=0.6,
                             corner_radius_m=0.0))
    assert v[:, 1].max() == pytest.approx(0.6, abs=0.01)
    assert polyline_length_m(v) == pytest.approx(2 * np.hypot(1.0, 0.6), rel=1e-3)
    s = route_polyline(Route(kind="s", start_m=(0.0, 0.0), length_m=3.0, width_m=1.0, turns=5))
    dy = np.diff(s[:, 1])
    turns = np.sum(np.diff(np.sign(dy[np.abs(dy) > 1e-9])) != 0)
    assert turns == 5
    assert s[:, 1].max() == pytest.approx(0.5, abs=1e-3)
    st = route_polyline(Route(kind="straight", start_m=(1.0, 2.0), heading_deg=90.0,
                              length_m=1.5))
    np.testing.assert_allclose(st[-1], [1.0, 3.5], atol=1e-9)
    step = np.linalg.norm(np.diff(s, axis=0), axis=1)
    assert step.max() <= 0.0101


def _write(tmp_path, text):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    return p


def test_bad_value_error_is_one_line_naming_file_field_value_and_allowed(tmp_path):
    p = _write(tmp_path, '[[space.clutter]]\nname = "b"\ncenter_m = [1, 1, 0.5]\n'
                         'size_m = [1, 1, 1]\nmaterial = "unobtainium"\n')
    with pytest.raises(ScenarioError) as ei:
        scenarios.load(p)
    msg = str(ei.value)
    assert "\n" not in msg
    assert str(p) in msg and "space.clutter.0.material" in msg and "unobtainium" in msg
    assert "concrete" in msg and "metal" in msg  # what is allowed


def test_unknown_key_lists_allowed_keys(tmp_path):
    p = _write(tmp_path, "[robot]\nsped_mps = 0.1\n")
    with pytest.raises(ScenarioError) as ei:
        scenarios.load(p)
    msg = str(ei.value)
    assert "\n" not in msg and "robot.sped_mps" in msg and "speed_mps" in msg


def test_out_of_range_and_bad_toml(tmp_path):
    p = _write(tmp_path, "[robot]\nspeed_mps = -1\n")
    with pytest.raises(ScenarioError, match=r"robot\.speed_mps = -1.*greater than 0"):
        scenarios.load(p)
    p = _write(tmp_path, "[robot\n")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        scenarios.load(p)
    with pytest.raises(ScenarioError, match="built-ins"):
        scenarios.load("no_such_scenario")


def test_check_rejects_unsound_geometry():
    base = scenarios.load("single_v").model_dump()
    bad = dict(base, route=dict(base["route"], start_m=(0.1, 2.0)))
    with pytest.raises(ScenarioError, match="route"):
        scenarios.check_scenario(scenarios.from_dict(bad))
    ants = list(base["robot"]["antennas"])
    bad = dict(base, robot=dict(base["robot"], antennas=ants + [dict(ants[0])]))
    with pytest.raises(ScenarioError, match="duplicate id '1'"):
        scenarios.check_scenario(scenarios.from_dict(bad))
    box = dict(name="desk_block", center_m=(4.0, 2.9, 0.4), size_m=(1.0, 0.4, 0.8),
               material="wood")
    bad = dict(base, space=dict(base["space"], clutter=list(base["space"]["clutter"]) + [box]))
    with pytest.raises(ScenarioError, match="desk_block"):
        scenarios.check_scenario(scenarios.from_dict(bad))
    tag = dict(kind="explicit", tags=[dict(id="x", pos_m=(50.0, 1.0, 1.0))])
    bad = dict(base, tags=list(base["tags"]) + [tag])
    with pytest.raises(ScenarioError, match="outside the room"):
        scenarios.check_scenario(scenarios.from_dict(bad))


def test_scenarios_imports_no_sim_or_mujoco():
    import subprocess
    import sys

    code = ("import sys, scenarios; scenarios.load('default'); "
            "bad = [m for m in sys.modules if m.split('.')[0] in ('sim', 'mujoco', 'relock', "
            "'slam', 'gymnasium')]; print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
