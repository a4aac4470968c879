"""`--set KEY=VALUE`: one syntax (a TOML value, a bare word as a string, `null` for none)
for every command, applied to a scenario (`load_scenario`) or to any nested config."""

import pytest

import scenarios
from scenarios import ScenarioError, apply_overrides, load_scenario, parse_override


@pytest.mark.parametrize("text, expected", [
    ("duration_s=5", ("duration_s", 5)),
    ("robot.speed_mps = 0.2", ("robot.speed_mps", 0.2)),
    ("route.kind=v", ("route.kind", "v")),  # a bare word is a string
    ('name="two words"', ("name", "two words")),
    ("reader.tag_phase_offsets=false", ("reader.tag_phase_offsets", False)),
    ("space.room.size_m=[9.0, 7, 3]", ("space.room.size_m", [9.0, 7, 3])),
    ("faults.antenna_dead=[{antenna = '1', t_start_s = 2.0, t_end_s = 5.0}]",
     ("faults.antenna_dead", [{"antenna": "1", "t_start_s": 2.0, "t_end_s": 5.0}])),
    ("robot.start_xy_m=null", ("robot.start_xy_m", None)),  # no value: the field's None
    ('name="null"', ("name", "null")),
])
def test_values_are_toml(text, expected):
    assert parse_override(text) == expected


@pytest.mark.parametrize("text, words", [
    ("duration_s", "expected KEY=VALUE"),
    ("=3", "no key before '='"),
    ("name=[1,", "not a TOML value"),
    ("name=two words", "quote a string"),
])
def test_bad_items_are_one_line(text, words):
    with pytest.raises(ScenarioError, match=words) as err:
        parse_override(text)
    assert "\n" not in str(err.value)


def test_apply_refuses_a_path_the_data_does_not_have():
    data = {"a": {"b": 1}, "c": [1, 2]}
    apply_overrides(data, {"a.b": 2})
    assert data == {"a": {"b": 2}, "c": [1, 2]}
    with pytest.raises(ScenarioError, match=r"--set a\.x: unknown key 'x' in a; allowed keys: b"):
        apply_overrides(data, {"a.x": 1})
    with pytest.raises(ScenarioError, match="unknown key 'z' in the config"):
        apply_overrides(data, {"z": 1}, root="the config")
    with pytest.raises(ScenarioError, match="c is a list"):
        apply_overrides(data, {"c.0": 1})
    with pytest.raises(ScenarioError, match="empty part"):
        apply_overrides(data, {"a..b": 1})


def test_load_scenario_applies_checks_and_rederives_the_duration():
    base = scenarios.load("single_v")
    assert load_scenario("single_v") == base
    assert load_scenario(None) == scenarios.load(scenarios.DEFAULT)
    slower = load_scenario("single_v", {"robot.speed_mps": base.robot.speed_mps / 2})
    assert slower.duration_s > 1.9 * (base.duration_s - 2.0)
    kept = load_scenario("single_v", {"robot.speed_mps": 0.01, "duration_s": 7.0})
    assert kept.duration_s == 7.0
    # null: back to "absent", here the derived duration
    assert load_scenario("single_v", {"duration_s": None}) == base
    # the geometry is checked too, and the error names the scenario as given
    with pytest.raises(ScenarioError, match="single_v with overrides: faults.antenna_dead"):
        load_scenario("single_v", {"faults.antenna_dead": [
            {"antenna": "9", "t_start_s": 0.0, "t_end_s": 1.0}]})


def test_reader_faults_in_both_places_are_refused():
    """One fault schema: `faults` or `reader.faults` gives the reader's faults, not both (one
    of them would be silently dropped)."""
    one = load_scenario("single_v", {"faults.reads_lost_fraction": 0.2})
    other = load_scenario("single_v", {"reader.faults.read_loss_prob": 0.2})
    assert scenarios.reader_faults(one) == scenarios.reader_faults(other)
    assert scenarios.reader_faults(one).read_loss_prob == 0.2
    dead = load_scenario("single_v", {"faults.antenna_dead": [
        {"antenna": "1", "t_start_s": 2.0, "t_end_s": 5.0}]})
    (w,) = scenarios.reader_faults(dead).dead_antennas
    assert (w.antenna, w.start_s, w.end_s) == ("1", 2.0, 5.0)
    with pytest.raises(ScenarioError, match="both in faults .* and in reader.faults"):
        load_scenario("single_v", {"faults.reads_lost_fraction": 0.1,
                                   "reader.faults.read_loss_prob": 0.2})
