"""Turns in place at sharp corners and the host's read pause while the robot stands still.

Closed forms: a corner's standstills last the commanded pauses (less the wheels' settling),
the turn takes |turn| / rate plus its acceleration ramps, the derived duration adds both;
no read falls inside a standstill, each standstill is a gap of every tag's reads, and with
the switch off (`reads_while_still`) the reader gets the scenario's own faults unchanged.
"""

import math

import numpy as np
import pytest

import scenarios
from scenarios.reader import DeadAntennaWindow, ReaderFaults
from scenarios.routes import route_polyline, sharp_turns
from scenarios.schema import turns_in_place_s
from sim import world as W
from sim.motion import simulate_motion
from sim.radio.host import pause_while_still, run_faults
from sim.robot import PathTracker
from sim.seeding import rngs
from sim.testbed.simulate import read

TURN_DEG = 60.0


def _corner_scenario(turn_deg: float = TURN_DEG, **robot):
    """single_s's room and banner, a 0.3 m + 0.3 m route with one corner of `turn_deg`."""
    d = scenarios.load("single_s").model_dump()
    a = math.radians(turn_deg)
    p0, p1 = (2.75, 2.6), (3.05, 2.6)
    p2 = (p1[0] + 0.3 * math.cos(a), p1[1] + 0.3 * math.sin(a))
    d["route"] = dict(kind="waypoints", waypoints_m=[p0, p1, p2], corner_radius_m=0.05)
    d["robot"] = dict(d["robot"], speed_mps=0.05, **robot)
    d.pop("duration_s", None)
    return scenarios.from_dict(d)


def test_sharp_turns_finds_waypoint_corners_not_rounded_bends():
    sc = _corner_scenario()
    turns = sharp_turns(route_polyline(sc.route), 0.1, 30.0)
    assert len(turns) == 1 and math.degrees(turns[0][2]) == pytest.approx(TURN_DEG, abs=2.0)
    # the same corner rounded at 0.25 m (the lab V's apex) is driven through
    wide = sc.route.model_copy(update={"corner_radius_m": 0.25})
    assert sharp_turns(route_polyline(wide), 0.1, 30.0) == []
    # a shallow corner is not one either
    assert sharp_turns(route_polyline(_corner_scenario(20.0).route), 0.1, 30.0) == []
    # two corners 3 cm apart, −33° then +98°, are one turn in place of their net 65°
    c, s = math.cos, math.sin
    h1, h2 = math.radians(-33), math.radians(65)
    q1 = (3.0 + 0.03 * c(h1), 2.6 + 0.03 * s(h1))
    pts = np.array([(2.7, 2.6), (3.0, 2.6), q1, (q1[0] + 0.3 * c(h2), q1[1] + 0.3 * s(h2))])
    dense = route_polyline(sc.route.model_copy(update={"waypoints_m": tuple(map(tuple, pts))}))
    (got,) = sharp_turns(dense, 0.1, 30.0)
    assert math.degrees(got[2]) == pytest.approx(65.0, abs=2.0)
    for name in ("single_v", "side2side_s", "horizontal_v", "warehouse"):
        assert sharp_turns(route_polyline(scenarios.load(name).route), 0.1, 30.0) == []


def test_derived_duration_adds_the_turns():
    on, off = _corner_scenario(), _corner_scenario(turn_in_place={"enabled": False})
    tip = on.robot.turn_in_place
    extra = tip.pause_before_s + tip.pause_after_s + math.radians(TURN_DEG) / tip.rate_rad_s
    assert turns_in_place_s(route_polyline(on.route), on.robot) == pytest.approx(
        extra, rel=0.05)
    assert turns_in_place_s(route_polyline(off.route), off.robot) == 0.0
    assert on.duration_s - off.duration_s == pytest.approx(extra * 1.02, rel=0.05)


@pytest.mark.slow
def test_the_robot_stops_turns_in_place_and_stops_again():
    sc = _corner_scenario()
    r = rngs(sc.seed)
    w = W.build(sc, r["layout"])
    m = simulate_motion(sc, w, r, cast_scans=False)
    assert m.reached_end
    tip = sc.robot.turn_in_place
    still = m.still_windows()
    # before, after the turn, and at the end of the route (the duration's margin)
    assert len(still) == 3
    (b0, b1), (a0, a1), _ = still
    # the commanded pauses less the wheels' settling (a few control steps)
    assert tip.pause_before_s - 0.3 < b1 - b0 <= tip.pause_before_s + 0.05
    assert tip.pause_after_s - 0.3 < a1 - a0 <= tip.pause_after_s + 0.05
    # between them a turn in place: the base stays put while its heading turns by 60°
    T = m.trajectory_gt
    i0, i1 = np.searchsorted(T.t_s, [b1, a0])
    xy = T.positions_xyz[i0:i1 + 1, :2]
    assert np.ptp(xy, axis=0).max() < 0.005
    q = T.quats_wxyz[[i0, i1]]
    yaw = np.arctan2(2 * (q[:, 0] * q[:, 3] + q[:, 1] * q[:, 2]),
                     1 - 2 * (q[:, 2] ** 2 + q[:, 3] ** 2))
    assert math.degrees(yaw[1] - yaw[0]) == pytest.approx(TURN_DEG, abs=1.5)
    # at the rate, plus the acceleration ramps (two of rate / accel, half their time lost)
    ramp = tip.rate_rad_s / PathTracker.YAW_ACCEL_RAD_S2
    assert a0 - b1 == pytest.approx(math.radians(TURN_DEG) / tip.rate_rad_s + ramp, abs=0.3)
    # the corner is a stop at the vertex, not a swerve: the route is held
    assert m.tracking_max_m < 0.02
    # off: the corner is driven through without stopping
    sc_off = _corner_scenario(turn_in_place={"enabled": False})
    r = rngs(sc_off.seed)
    w = W.build(sc_off, r["layout"])
    m_off = simulate_motion(sc_off, w, r, cast_scans=False)
    assert len(m_off.still_windows()) == 1  # only the end


def test_pause_while_still_and_the_switch_off():
    f = ReaderFaults(read_loss_prob=0.1, dead_antennas=(
        DeadAntennaWindow(antenna="2", start_s=1.0, end_s=2.0),))
    assert pause_while_still(f, (), ["1", "2"]) is f
    g = pause_while_still(f, ((3.0, 4.5), (7.0, 7.0)), ["1", "2"])
    assert g.read_loss_prob == 0.1 and g.dead_antennas[0] == f.dead_antennas[0]
    assert [(w.antenna, w.start_s, w.end_s) for w in g.dead_antennas[1:]] == [
        ("1", 3.0, 4.5), ("2", 3.0, 4.5)]
    sc = scenarios.load("single_s")
    off = sc.model_copy(update={"robot": sc.robot.model_copy(
        update={"reads_while_still": True})})
    assert run_faults(off, ["1", "2"], ((3.0, 4.5),)) == scenarios.reader_faults(off)
    assert run_faults(sc, ["1"], ((3.0, 4.5),)).dead_antennas == (
        DeadAntennaWindow(antenna="1", start_s=3.0, end_s=4.5),)


@pytest.mark.slow
def test_no_read_while_still_and_every_tag_gapped():
    sc = _corner_scenario()
    r = rngs(sc.seed)
    w = W.build(sc, r["layout"])
    m = simulate_motion(sc, w, r, cast_scans=False)
    still = m.still_windows()
    raw = read(sc, w, m.trajectory_gt, rngs(sc.seed)["reader"], still_s=still)
    t = np.asarray(raw.t_s, float)
    assert t.size > 500
    for t0, t1 in still:
        assert not np.any((t >= t0) & (t < t1))
    # each pause is a gap of the union of all reads, the window and less than a read apart
    (b0, b1), (a0, a1), _ = still
    for t0, t1 in ((b0, b1), (a0, a1)):
        before, after = t[t < t0].max(), t[t >= t1].min()
        assert 0 <= t0 - before < 0.3 and 0 <= after - t1 < 0.3
    # reads during the turn in place (the antennas move on the mast's offset)
    assert np.any((t > b1) & (t < a0))
    # switched off: the same reader as with the scenario's own faults, reads in the stops
    sc_on = sc.model_copy(update={"robot": sc.robot.model_copy(
        update={"reads_while_still": True})})
    raw_on = read(sc_on, w, m.trajectory_gt, rngs(sc.seed)["reader"], still_s=still)
    raw_ref = read(sc_on, w, m.trajectory_gt, rngs(sc.seed)["reader"])
    np.testing.assert_array_equal(raw_on.t_s, raw_ref.t_s)
    np.testing.assert_array_equal(raw_on.phase_rad, raw_ref.phase_rad)
    t_on = np.asarray(raw_on.t_s, float)
    assert np.sum((t_on >= b0) & (t_on < b1)) > 10
