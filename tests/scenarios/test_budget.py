"""The up-front resource estimate: exact counts, the limits, refusals with the numbers."""

import numpy as np
import pytest

import scenarios
from scenarios import ScenarioError
from scenarios.budget import (
    CPU_LIMIT_S,
    GEOMS_LIMIT,
    MEMORY_LIMIT_BYTES,
    check_budget,
    estimate,
)
from scenarios.layout import solids, tag_layout


def warehouse_10k(duration_s: float | None = None) -> scenarios.Scenario:
    """The planned multi-aisle warehouse: 12 rows × 30 racks × 28 tagged cartons = 10,080
    tags in a 90 m × 40 m hall, an aisle patrol through its 11 aisles at 0.3 m/s."""
    racks = [{"name": f"r{i}_{j}", "center_m": [4.0 + 2.75 * j, 2.0 + 3.2 * i], "length_m": 2.7,
              "depth_m": 1.0, "height_m": 3.0, "levels": 5, "boxes_per_level": 7,
              "box_size_m": [0.33, 0.6, 0.4]} for i in range(12) for j in range(30)]
    data = {
        "name": "warehouse_10k", "space": {"room": {"size_m": [90.0, 40.0, 6.0]},
                                           "racks": racks},
        "tags": [{"kind": "shelves"}],
        "robot": {"speed_mps": 0.3, "lidar": {"beams": 720, "channels": 8, "rate_hz": 10.0}},
        "route": {"kind": "aisle_patrol", "start_m": [2.0, 3.6], "end_x_m": 86.0,
                  "aisle_y_m": [3.6 + 3.2 * k for k in range(11)]},
    }
    if duration_s is not None:
        data["duration_s"] = duration_s
    return scenarios.from_dict(data)


def banner_tags(n_pops: int, duration_s: float) -> scenarios.Scenario:
    """n_pops grids of 200 × 100 tags on one banner (the reader alone has work)."""
    return scenarios.from_dict({
        "duration_s": duration_s,
        "space": {"banners": [{"name": "b", "center_m": [3.0, 3.5], "yaw_deg": -90.0,
                               "width_m": 2.0, "height_m": 2.0}]},
        "tags": [{"kind": "banner", "banner": "b", "rows": 200, "cols": 100,
                  "prefix": f"p{k}_"} for k in range(n_pops)],
        "route": {"kind": "straight", "start_m": [1.5, 2.5], "length_m": 4.0},
    })


@pytest.mark.parametrize("name", scenarios.builtin())
def test_counts_are_the_layouts(name):
    sc = scenarios.load(name)
    e = estimate(sc)
    assert e.tags == len(tag_layout(sc, np.random.default_rng(0)).ids)  # fill = 1 everywhere
    assert e.geoms - 24 == len(solids(sc))  # the robot's geoms besides
    assert e.scans == np.floor(sc.duration_s * sc.robot.lidar.rate_hz) + 1
    assert e.rays == e.scans * sc.robot.lidar.beams * sc.robot.lidar.channels
    assert e.control_steps == pytest.approx(sc.duration_s * sc.robot.control_rate_hz, abs=2)
    # every built-in runs comfortably inside the limits
    assert e.memory_bytes < MEMORY_LIMIT_BYTES / 4 and e.cpu_s < CPU_LIMIT_S / 100
    assert check_budget(sc) == e


def test_planned_warehouse_and_a_reader_alone_run_fit():
    wh = warehouse_10k()
    e = check_budget(wh)
    assert e.tags == 12 * 30 * 28 and e.geoms < GEOMS_LIMIT
    assert 2000 < e.duration_s < 5000  # ≈ 1 km of aisles at 0.3 m/s
    assert e.memory_bytes > 2**30  # it is big, and it is admitted
    e = check_budget(banner_tags(5, 600.0))  # 10^5 tags for 10 minutes
    assert e.tags == 100_000


@pytest.mark.parametrize("case, what", [
    ("duration", "memory"),
    ("tags", "memory"),
    ("lidar", "memory"),
    ("geoms", "geoms"),
    ("tag_seconds", "CPU"),
    ("map", "memory"),
])
def test_too_large_is_refused_up_front_with_the_numbers(case, what):
    base = scenarios.load("single_v")
    if case == "duration":
        sc = base.model_copy(update={"duration_s": 1e9})
    elif case == "tags":
        sc = banner_tags(50, 10.0)  # 10^6 tags
    elif case == "lidar":
        sc = scenarios.from_dict({"duration_s": 7200.0, "robot": {"lidar": {
            "beams": 4096, "channels": 128}}})
    elif case == "geoms":
        sc = scenarios.from_dict({"duration_s": 3.0, "space": {"racks": [
            {"name": f"r{k}", "center_m": [4.0, 5.0], "levels": 12, "boxes_per_level": 50}
            for k in range(200)]}})
    elif case == "tag_seconds":
        sc = banner_tags(5, 1e5)
    else:  # a kilometre hall crossed end to end: its map
        sc = scenarios.from_dict({"space": {"room": {"size_m": [1000.0, 1000.0, 3.0]}},
                                  "robot": {"speed_mps": 2.0},
                                  "route": {"kind": "v", "start_m": [1.0, 1.0],
                                            "length_m": 998.0, "width_m": 997.0}})
    with pytest.raises(ScenarioError) as err:
        scenarios.check_scenario(sc)
    msg = str(err.value)
    assert "\n" not in msg and "too large to run" in msg and what in msg
    assert "allowed: at most 16 GiB" in msg and "control steps" in msg
