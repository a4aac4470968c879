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


# --------------------------------------------------------------------------- versions
#: v1 layouts as the generator drew them before v2 existed: (seed, route start (x, y) [m],
#: heading [deg], room (x, y, z) [m], racks, first / last rack centre (x, y) [m], last rack
#: height [m], tag populations, sum of fills, clutter items)
V1_DRAWS = [
    (0, (1.5967, 1.8076), -2.635, (15.3044, 3.6449, 7.5447), 5, (2.8792, 2.9735),
     (11.7138, 2.9735), 2.5132, 5, 3.8475, 3),
    (7, (2.7515, 3.0206), 1.707, (19.6888, 6.9977, 5.3971), 9, (4.1913, 0.796),
     (11.8748, 4.2621), 2.356, 7, 4.5955, 1),
    (2000, (14.3389, 6.6396), 178.853, (16.8636, 8.9657, 4.8894), 13, (13.0187, 8.1864),
     (3.8053, 0.9497), 2.502, 11, 8.323, 4),
    (1000003, (17.0922, 2.7064), 182.784, (19.2152, 9.0471, 4.4045), 13, (15.2041, 8.3482),
     (3.0891, 0.892), 2.2059, 11, 8.1869, 1),
]


@pytest.mark.parametrize("draw", V1_DRAWS, ids=lambda d: f"seed{d[0]}")
def test_v1_layouts_are_what_they_were(draw):
    """Generator v1 (the ids Procgen-v1..v3, "procgen:N") draws the layouts it drew before
    v2 was added, by name, by version and by `PRESETS[1]`."""
    seed, start, heading, room, n_racks, first, last, height, n_pops, fill, n_clutter = draw
    for sc in (procgen.layout(seed), procgen.layout(seed, version=1),
               procgen.layout(seed, procgen.PRESETS[1]), scenarios.load(f"procgen:{seed}")):
        assert sc.name == f"procgen:{seed}" and "procgen v1," in sc.description
        np.testing.assert_allclose(sc.route.start_m, start, atol=1e-4)
        assert sc.route.heading_deg == pytest.approx(heading, abs=1e-3)
        np.testing.assert_allclose(sc.space.room.size_m, room, atol=1e-4)
        assert len(sc.space.racks) == n_racks and len(sc.space.clutter) == n_clutter
        np.testing.assert_allclose(sc.space.racks[0].center_m, first, atol=1e-4)
        np.testing.assert_allclose(sc.space.racks[-1].center_m, last, atol=1e-4)
        assert sc.space.racks[-1].height_m == pytest.approx(height, abs=1e-4)
        assert len(sc.tags) == n_pops
        assert sum(t.fill for t in sc.tags) == pytest.approx(fill, abs=1e-3)
    assert procgen.PRESETS[1] == procgen.ProcgenParams()


def _side_room_m(sc: scenarios.Scenario, side: float) -> float:
    """The smallest lateral distance [m] from the route's line to the solids (and walls) on
    `side` (+1 left) over the route's reach, on a 2 cm grid."""
    p0, fwd, left = _frame(sc)
    obstacles = _obstacles(sc)
    s = np.linspace(0.0, P.reach_m, 28)
    lat = np.arange(0.0, 4.0, 0.02)
    pts = p0 + s[:, None, None] * fwd + side * lat[None, :, None] * left
    d = np.min([_box_distance(pts.reshape(-1, 2), o) for o in obstacles], axis=0)
    sx, sy = sc.space.room.size_m[:2]
    flat = pts.reshape(-1, 2)
    d = np.minimum(d, np.min(np.column_stack([flat, sx - flat[:, 0], sy - flat[:, 1]]), axis=1))
    hit = (d <= 0.0).reshape(s.size, lat.size)
    first = np.where(hit.any(axis=1), np.argmax(hit, axis=1), lat.size - 1)
    return float(lat[first].min())


@pytest.mark.parametrize("seed", [0, 1, 7, 2000, 2**63 - 1])
def test_v2_layouts_are_valid_drivable_named_and_deterministic(seed):
    sc = procgen.layout(seed, version=2)
    scenarios.check_scenario(sc)
    assert sc.name == f"procgen:v2:{seed}" and "procgen v2," in sc.description
    assert sc == procgen.layout(seed, version=2) == scenarios.load(f"procgen:v2:{seed}")
    assert sc == procgen.layout(seed, procgen.PRESETS[2], version=2)
    p0, fwd, left = _frame(sc)
    r_fp = sc.robot.footprint_radius_m
    obstacles = _obstacles(sc)
    assert min(float(_box_distance(p0[None], s)[0]) for s in obstacles) >= r_fp + 0.1
    line = p0 + np.linspace(0.0, P.reach_m, 200)[:, None] * fwd
    assert min(float(_box_distance(line, s).min()) for s in obstacles) >= r_fp
    sx, sy = sc.space.room.size_m[:2]
    assert np.all((line > r_fp) & (line < np.array([sx, sy]) - r_fp))
    assert 0.0 <= sc.route.heading_deg < 360.0 or abs(sc.route.heading_deg) <= 4.0 + 1e-9
    # tags on the antennas' side along the drive (the tagged row, at any standoff)
    tags = scenarios.tag_layout(sc, np.random.default_rng(0))
    d = tags.pos_m[:, :2] - p0
    along, across = d @ fwd, d @ left
    assert np.count_nonzero((along >= 0) & (along <= P.reach_m) & (across > 0)
                            & (across < 3.5)) >= 5
    text = procgen.toml_text(sc)
    assert "generator v2" in text and "procgen:v2:" in text
    assert scenarios.from_dict(tomllib.loads(text)) == sc


@pytest.mark.slow
def test_v2_draws_the_start_lane_across_the_aisle():
    """v1's start is 0.55-1.4 m from the tagged face; v2's from 0.55 m to 0.5 m short of the
    far side (its right keeps >= 0.5 m minus the heading jitter's drift), often beyond
    1.4 m; the rest of a v2 layout is drawn as v1's (the same stream up to the standoff)."""
    v1, v2 = [], []
    for seed in range(24):
        a, b = procgen.layout(seed), procgen.layout(seed, version=2)
        v1.append(_side_room_m(a, +1.0))
        v2.append(_side_room_m(b, +1.0))
        assert _side_room_m(b, -1.0) >= 0.5 - 0.4  # 5.4 m at <= 4 deg: 0.38 m of drift
        assert len(a.space.racks) == len(b.space.racks)
        assert [r.length_m for r in a.space.racks] == [r.length_m for r in b.space.racks]
    v1_a, v2_a = np.array(v1), np.array(v2)
    # the route's line to the face: the standoff, less the heading jitter's drift
    assert v1_a.max() <= 1.4 + 0.03
    assert v2_a.max() > 1.6 and np.mean(v2_a > 1.4 + 0.03) > 0.1
    assert v2_a.min() >= 0.55 - 0.4


@pytest.mark.parametrize("seed", [3, 11, 2001])
def test_a_flipped_start_faces_out_of_the_aisle_with_a_clear_straight_route(seed):
    """`start_flip_prob=1`: the start heading is reversed along the aisle (the racks' yaw
    + 180 deg within the jitter), the straight route still clear, the tagged face behind
    on the right; `start_flip_prob=0` (v1, v2) draws nothing, so the layout is v1's."""
    p = procgen.ProcgenParams(start_flip_prob=1.0)
    sc = procgen.layout(seed, p)
    scenarios.check_scenario(sc)
    dev = (sc.route.heading_deg - sc.space.racks[0].yaw_deg + 180.0) % 360.0 - 180.0
    assert abs(abs(dev) - 180.0) <= P.start_yaw_jitter_deg + 1e-6
    p0, fwd, left = _frame(sc)
    r_fp = sc.robot.footprint_radius_m
    obstacles = _obstacles(sc)
    line = p0 + np.linspace(0.0, P.reach_m, 200)[:, None] * fwd
    assert min(float(_box_distance(line, s).min()) for s in obstacles) >= r_fp
    sx, sy = sc.space.room.size_m[:2]
    assert np.all((line > r_fp) & (line < np.array([sx, sy]) - r_fp))
    tags = scenarios.tag_layout(sc, np.random.default_rng(0))
    d = tags.pos_m[:, :2] - p0
    along, across = d @ fwd, d @ left
    assert np.count_nonzero((along < 0) & (along > -P.reach_m) & (across < 0)
                            & (across > -2.5)) >= 5
    assert procgen.layout(seed, procgen.ProcgenParams(start_flip_prob=0.0)) == \
        procgen.layout(seed)


@pytest.mark.parametrize("name", ["procgen:v1:3", "procgen:v9:3", "procgen:v2:", "procgen:v2:x",
                                  "procgen:vx:2", "procgen:2:3", f"procgen:v2:{2**63}"])
def test_bad_versioned_names_are_one_line_errors(name):
    with pytest.raises(ScenarioError, match="procgen:vV:N") as exc:
        scenarios.load(name)
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize("version", [0, 3, True, "2", 1.0])
def test_bad_versions_are_refused(version):
    with pytest.raises(ScenarioError, match="generator version"):
        procgen.layout(1, version=version)
