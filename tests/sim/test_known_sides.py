"""The testbed's paper configuration knows each tag's side of each antenna's height (the
paper's experiments), from the scene's truth; ours does not get it."""

from __future__ import annotations

import numpy as np
import pytest

from relock import synth
from scenarios import Scenario
from sim.settings import methods
from sim.testbed.localise import known_sides, locate_methods, per_antenna_times, side_prior

HEIGHTS_M = {"1": 0.63, "2": 1.07}
TAGS = np.array([[1.2, 1.1, 0.90], [1.8, 1.3, 0.35]])   # A: between the antennas, B: below


def _mounts() -> dict[str, np.ndarray]:
    out = {}
    for a, h in HEIGHTS_M.items():
        T = np.eye(4)
        T[2, 3] = h
        out[a] = T
    return out


def _reads():
    base, hd = synth.s_path(200, 3.0, 0.4, 1.0)
    tabs = []
    for a, h in HEIGHTS_M.items():
        pos, bore = synth.mount(base, hd, np.array([0.0, 0.0, h]), synth.tilted_boresight(20.0))
        tabs.append(synth.simulate_reads(TAGS, pos, bore, rng=np.random.default_rng(4),
                                         sigma_rad=0.0, antenna_id=a, tag_ids=["A", "B"]))
    return synth.concat(tabs)


def test_known_sides_from_truth_and_mount_heights():
    s = known_sides(["A", "B"], TAGS, _mounts())
    assert s == {"A": {"1": "above", "2": "below"}, "B": {"1": "below", "2": "below"}}


@pytest.mark.slow
def test_paper_rows_get_the_truth_side_ours_does_not():
    """Noise-free reads, antennas tilted up: the paper's per-antenna rows are on the tag
    (the tilt rule alone would mirror three of the four), in the fused and the per-antenna
    timing calls alike; ours' estimates are the same with or without the sides."""
    reads = _reads()
    ms = methods(Scenario())
    sides = known_sides(["A", "B"], TAGS, _mounts())
    assert side_prior(ms["ours"], reads, sides) is None
    one = reads.select(np.asarray(reads.antenna) == "2")
    assert side_prior(ms["paper"], one, sides) == {"A": {"2": "below"}, "B": {"2": "below"}}
    got = locate_methods(reads, 1.0, None, ms, sides)
    est = got["paper"].estimates
    per = np.asarray(est.antenna) != "fused"
    truth = np.where((np.asarray(est.tag) == "A")[:, None], TAGS[0], TAGS[1])
    xyz = np.stack([est.x, est.y, est.z], 1)
    assert np.abs(xyz - truth)[per].max() < 1e-3
    base = locate_methods(reads, 1.0, None, ms, None)
    bz = np.asarray(base["paper"].estimates.z)[per]
    assert np.sum(np.abs(bz - truth[per, 2]) > 0.1) == 3          # the tilt rule's mirrors
    a, b = got["ours"].estimates, base["ours"].estimates
    np.testing.assert_array_equal(np.stack([a.x, a.y, a.z]), np.stack([b.x, b.y, b.z]))
    assert set(per_antenna_times(reads, 1.0, ms, sides)["paper"]) == {"1", "2"}
