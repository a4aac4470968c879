"""Tag density of a scenario's populations and the same scenario at another density."""

import math

import numpy as np
import pytest

import scenarios
from scenarios.density import at_density, densities
from scenarios.layout import tag_layout


def _shelf(rows: int = 1, cols: int = 1, fill: float = 1.0) -> scenarios.Scenario:
    return scenarios.from_dict({
        "space": {"room": {"size_m": [8.0, 5.0, 3.0]},
                  "racks": [{"name": "r", "center_m": [4.0, 4.2], "length_m": 2.0,
                             "levels": 4, "boxes_per_level": 4}]},
        "tags": [{"kind": "shelves", "racks": ["r"], "rows": rows, "cols": cols,
                  "fill": fill},
                 {"kind": "explicit", "tags": [{"id": "x", "pos_m": [1.0, 1.0, 1.0]}]}],
        "route": {"kind": "straight", "start_m": [2.5, 3.3], "length_m": 3.0},
    })


def test_banner_density_is_its_grid_over_its_front():
    sc = scenarios.load("single_v")  # one 0.5 m x 2 m banner, 50 tags
    (d,) = densities(sc)
    assert d.kind == "banner" and d.n_tags == 50 and d.area_m2 == pytest.approx(1.0)
    assert d.tags_per_m2 == pytest.approx(50.0)


def test_shelf_density_counts_cartons_on_both_long_faces():
    sc = _shelf()
    d, e = densities(sc)
    # 3 levels of 4 cartons (none on the top board), one tag each
    assert d.kind == "shelves" and d.n_tags == 12
    assert len(tag_layout(sc, np.random.default_rng(0)).ids) == 13
    assert 2 * 2.0 * 1.0 < d.area_m2 < 2 * 2.0 * 2.0  # both sides x the carton column
    assert e.kind == "explicit" and math.isnan(e.tags_per_m2)
    half = densities(_shelf(fill=0.5))[0]
    assert half.n_tags == pytest.approx(6) and half.area_m2 == d.area_m2
    grid = densities(_shelf(rows=3, cols=4))[0]
    assert grid.n_tags == 12 * 12 and grid.tags_per_m2 == pytest.approx(12 * d.tags_per_m2)


@pytest.mark.parametrize("name", ["single_v", "side2side_s", "warehouse"])
@pytest.mark.parametrize("rho", [10.0, 100.0, 1000.0])
def test_at_density_reaches_the_density_by_the_populations_own_grids(name, rho):
    sc = scenarios.load(name)
    out = at_density(sc, rho)
    scaled = [d for d in densities(out) if d.kind != "explicit"]
    assert scaled
    for d in scaled:
        assert abs(d.tags_per_m2 / rho - 1) < 0.2, (d, rho)
    # nothing else changes: the same space, route, robot and reader
    for k in ("space", "route", "robot", "reader"):
        assert getattr(out, k) == getattr(sc, k)
    if sum(d.n_tags for d in scaled) < 1e5:  # beyond: the resource budget refuses it
        scenarios.check_scenario(out)


def test_at_density_keeps_explicit_tags_and_cell_aspect():
    sc = _shelf()
    out = at_density(sc, 500.0)
    assert out.tags[1] == sc.tags[1]
    p = out.tags[0]
    w, h = 0.4, 0.3  # the carton's side facing the aisle: a grid of near-square cells
    assert abs(math.log(p.cols / p.rows / (w / h))) < math.log(1.2)
    n = len(tag_layout(out, np.random.default_rng(0)).ids) - 1
    assert n == 12 * p.rows * p.cols


def test_densities_out_of_reach_are_one_line_errors():
    with pytest.raises(scenarios.ScenarioError, match="at most 100 × 100"):
        at_density(_shelf(), 1e6)
    with pytest.raises(scenarios.ScenarioError, match="must be > 0"):
        at_density(_shelf(), 0.0)
    only = scenarios.from_dict({
        "tags": [{"kind": "explicit", "tags": [{"id": "x", "pos_m": [1.0, 1.0, 1.0]}]}]})
    with pytest.raises(scenarios.ScenarioError, match="no banner or shelf"):
        at_density(only, 10.0)
