"""Procedural warehouses (`scenarios.procgen`): valid, in range, drivable, deterministic per
seed, different across seeds; loading by name and the scenario file round trip.

The geometry of the properties is computed here from `scenarios.solids` with its own
arithmetic (a footprint's distance to a rotated box), not with the checker's.
"""

from __future__ import annotations

import tomllib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import scenarios
from scenarios import ScenarioError, procgen
from scenarios.budget import CPU_LIMIT_S, GEOMS_LIMIT, MEMORY_LIMIT_BYTES, estimate

SEEDS = st.integers(min_value=0, max_value=procgen.SEED_MAX)
FAST = settings(max_examples=6, derandomize=True, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow])
MANY = settings(max_examples=60, derandomize=True, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow])
P = procgen.ProcgenParams()


def _box_distance(pts: np.ndarray, s: scenarios.Solid) -> np.ndarray:
    """Distance (N,) [m] of xy points (N, 2) to the footprint of a solid (0 inside)."""
    corners = s.corners_xy()
    ex = corners[1] - corners[0]  # the box's own x edge
    ey = corners[3] - corners[0]
    lx, ly = np.linalg.norm(ex), np.linalg.norm(ey)
    d = pts - corners[0]
    a = d @ (ex / lx)
    b = d @ (ey / ly)
    da = np.where(a < 0, -a, np.where(a > lx, a - lx, 0.0))
    db = np.where(b < 0, -b, np.where(b > ly, b - ly, 0.0))
    return np.sqrt(da * da + db * db)


def _obstacles(sc: scenarios.Scenario) -> list[scenarios.Solid]:
    return [s for s in scenarios.solids(sc)
            if not (s.kind == "wall" and s.name.startswith(("wall_", "ceiling")))]


def _frame(sc: scenarios.Scenario) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(start xy (2,), heading unit (2,), left unit (2,)) of the route."""
    h = np.deg2rad(sc.route.heading_deg)
    return (np.asarray(sc.route.start_m, float), np.array([np.cos(h), np.sin(h)]),
            np.array([-np.sin(h), np.cos(h)]))


def _assert_layout_properties(seed: int) -> scenarios.Scenario:
    sc = procgen.layout(seed)
    scenarios.check_scenario(sc)  # geometry and resources (it raises otherwise)
    e = estimate(sc)
    assert e.memory_bytes < MEMORY_LIMIT_BYTES / 4 and e.cpu_s < CPU_LIMIT_S / 100
    assert e.geoms < GEOMS_LIMIT / 20
    assert sc.seed == seed and sc.name == f"procgen:{seed}"
    sx, sy, sz = sc.space.room.size_m
    # in range
    assert 1 <= len(sc.space.racks)
    for r in sc.space.racks:
        assert P.rack_length_m[0] - 1e-3 <= r.length_m <= P.rack_length_m[1] + 1e-3
        assert P.rack_height_m[0] - 1e-3 <= r.height_m <= P.rack_height_m[1] + 1e-3
        assert 2 <= r.levels <= P.levels[1]
        assert r.boxes_per_level <= P.boxes_per_level[1]
        assert r.height_m < sz
        assert r.yaw_deg % 90 == 0
    assert len(sc.space.clutter) <= P.clutter[1]
    for pop in sc.tags:
        assert pop.kind == "shelves" and 0 < pop.fill <= 1
    # the start pose is free: the footprint (and a margin) clear of every solid, in the room
    p0, fwd, left = _frame(sc)
    r_fp = sc.robot.footprint_radius_m
    obstacles = _obstacles(sc)
    assert r_fp <= p0[0] <= sx - r_fp and r_fp <= p0[1] <= sy - r_fp
    assert min(float(_box_distance(p0[None], s)[0]) for s in obstacles) >= r_fp + 0.1
    # a straight drive of the whole reach stays clear: the env's budget at full speed
    line = p0 + np.linspace(0.0, P.reach_m, 200)[:, None] * fwd
    assert min(float(_box_distance(line, s).min()) for s in obstacles) >= r_fp
    assert np.all((line > r_fp) & (line < np.array([sx, sy]) - r_fp))
    # the heading is a room axis within the jitter
    dev = (sc.route.heading_deg + 45.0) % 90.0 - 45.0
    assert abs(dev) <= P.start_yaw_jitter_deg + 1e-9
    # tags on the antennas' side within reach: near the start, and along the whole drive
    tags = scenarios.tag_layout(sc, np.random.default_rng(0))
    d = tags.pos_m[:, :2] - p0
    along, across = d @ fwd, d @ left
    assert np.count_nonzero((np.hypot(d[:, 0], d[:, 1]) < 3.0) & (across > 0)) >= 2
    assert np.count_nonzero((along >= 0) & (along <= P.reach_m) & (across > 0)
                            & (across < 2.5)) >= 5
    return sc


@pytest.mark.parametrize("seed", [0, 1, 7, 2**63 - 1])
def test_fixed_seeds_are_valid_in_range_and_drivable(seed):
    _assert_layout_properties(seed)


@FAST
@given(SEEDS)
def test_any_seed_is_valid_in_range_and_drivable(seed):
    _assert_layout_properties(seed)


@pytest.mark.slow
@MANY
@given(SEEDS)
def test_many_seeds_are_valid_in_range_and_drivable(seed):
    _assert_layout_properties(seed)


@FAST
@given(SEEDS)
def test_deterministic_per_seed(seed):
    a, b = procgen.layout(seed), procgen.layout(seed)
    assert a == b
    assert procgen.toml_text(a) == procgen.toml_text(b)
    ta = scenarios.tag_layout(a, np.random.default_rng(3))
    tb = scenarios.tag_layout(b, np.random.default_rng(3))
    assert ta.ids == tb.ids and np.array_equal(ta.pos_m, tb.pos_m)


@FAST
@given(SEEDS, SEEDS)
def test_different_seeds_give_different_layouts(a, b):
    if a == b:
        b = (a + 1) % (procgen.SEED_MAX + 1)
    la, lb = procgen.layout(a), procgen.layout(b)
    # the geometry differs, not just the name and seed
    assert la.space != lb.space or la.route != lb.route


@pytest.mark.slow
def test_layouts_vary_over_seeds():
    """Across 40 seeds every heading, 1 and 2 aisles, every carton material, clutter and
    none, empty racks and double rows all occur; sizes spread over their ranges."""
    headings, aisles, materials, clutter = set(), set(), set(), set()
    lengths, tags, double = [], [], False
    for seed in range(40):
        sc = procgen.layout(seed)
        headings.add(round(sc.route.heading_deg / 90.0) % 4)
        aisles.add(sc.description.split(": ")[1].split(" aisle")[0])
        materials |= {r.box_material for r in sc.space.racks if r.boxes_per_level}
        clutter.add(len(sc.space.clutter) > 0)
        lengths += [r.length_m for r in sc.space.racks]
        tags.append(len(scenarios.tag_layout(sc, np.random.default_rng(0)).ids))
        double |= any("a_" in r.name for r in sc.space.racks)
    assert headings == {0, 1, 2, 3} and aisles == {"1", "2"}
    assert materials == {"cardboard", "plastic", "wood"} and clutter == {True, False}
    assert double
    assert np.ptp(lengths) > 0.8 * np.ptp(P.rack_length_m)
    assert min(tags) < 80 < max(tags) <= 1.3 * P.max_tags


def test_params_narrow_the_draws():
    p = procgen.ProcgenParams(aisles=(1, 1), headings_deg=(0,), start_yaw_jitter_deg=0.0,
                              racks_per_row=(3, 3), rack_length_m=(2.0, 2.0), clutter=(0, 0),
                              outer_row_prob=1.0, tagged_rack_prob=1.0, empty_rack_prob=0.0)
    for seed in range(5):
        sc = procgen.layout(seed, p)
        assert sc.route.heading_deg == 0.0 and not sc.space.clutter
        assert len(sc.space.racks) == 6  # two rows of three
        assert all(r.length_m == 2.0 and r.boxes_per_level > 0 for r in sc.space.racks)
        assert len(sc.tags) == 6


def test_max_tags_scales_the_fills_down():
    p = procgen.ProcgenParams(max_tags=30)
    for seed in range(5):
        n = len(scenarios.tag_layout(procgen.layout(seed, p), np.random.default_rng(0)).ids)
        assert n <= 60  # about 30 expected (binomial fill draws)


@pytest.mark.parametrize("data, match", [
    ({"aisles": [2, 1]}, "aisles"), ({"rack_length_m": [1.0, "x"]}, "rack_length_m"),
    ({"headings_deg": [45]}, "headings_deg"), ({"tag_orientations": {"diagonal": 1.0}},
                                               "tag_orientations"),
    ({"box_materials": {"steel": 1.0}}, "box_materials"), ({"nope": 1}, "nope"),
    ({"reach_m": float("nan")}, "reach_m")])
def test_bad_params_are_one_line_errors(data, match):
    with pytest.raises(ScenarioError, match=match) as exc:
        procgen.params_from_dict(data)
    assert "\n" not in str(exc.value)


def test_an_unknown_params_key_names_the_generators_keys():
    with pytest.raises(ScenarioError, match="allowed keys: .*rack_length_m") as exc:
        procgen.params_from_dict({"nope": 1})
    assert "description" not in str(exc.value)  # not the scenario file's keys


@pytest.mark.parametrize("seed", [-1, 2**63, 1.5, True, "3"])
def test_bad_seeds_are_refused(seed):
    with pytest.raises(ScenarioError, match="seed"):
        procgen.layout(seed)


def test_load_by_name_and_file_round_trip(tmp_path):
    sc = procgen.layout(11)
    assert scenarios.load("procgen:11") == sc
    text = procgen.toml_text(sc)
    assert text.startswith(procgen.HEADER + "\n")
    f = tmp_path / "layout.toml"
    f.write_text(text, encoding="utf-8")
    assert procgen.is_procgen_file(f)
    assert scenarios.load(f) == sc
    assert scenarios.from_dict(tomllib.loads(text)) == sc
    other = tmp_path / "other.toml"
    other.write_text(scenarios.dump_toml(sc), encoding="utf-8")
    assert not procgen.is_procgen_file(other)
    for bad in ("procgen:", "procgen:x", "procgen:-1", f"procgen:{2**63}"):
        with pytest.raises(ScenarioError) as exc:
            scenarios.load(bad)
        assert "procgen:" in str(exc.value) and "\n" not in str(exc.value)


def test_custom_params_are_named_in_the_file():
    p = procgen.ProcgenParams(aisles=(1, 1))
    text = procgen.toml_text(procgen.layout(2, p), p)
    params_line = [ln for ln in text.splitlines() if ln.startswith("# params: ")]
    assert len(params_line) == 1
    import json

    again = procgen.ProcgenParams.model_validate(json.loads(params_line[0][len("# params: "):]))
    assert again == p
    assert "# params" not in procgen.toml_text(procgen.layout(2))
