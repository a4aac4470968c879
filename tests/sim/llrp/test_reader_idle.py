"""`sim.radio.reader.Reader.idle`: no RF for a while, the inventory resumes after it."""

import numpy as np

from sim.radio.reader import RawReads
from tests.sim.llrp.helpers import model_of


def _same(a: RawReads, b: RawReads) -> None:
    for f in ("t_s", "tag", "antenna", "phase_rad", "rssi_dbm", "channel", "freq_hz"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)


def test_idle_to_the_clock_changes_nothing_and_idle_gaps_have_no_reads():
    md = model_of(12.0)
    straight = md.new_reader(md.cfg0).advance(12.0, md.poses)
    r = md.new_reader(md.cfg0)
    a = r.advance(5.0, md.poses)
    r.idle(2.0)  # before the clock: nothing happens
    r.idle(r.mac.t_s)
    b = r.advance(12.0, md.poses)
    _same(RawReads.concat([a, b]), straight)
    # a real gap: nothing is read in it, the inventory resumes after it
    r2 = md.new_reader(md.cfg0)
    before = r2.advance(5.0, md.poses)
    r2.idle(8.0)
    after = r2.advance(12.0, md.poses)
    _same(before, a)
    assert len(after) > 100 and after.t_s.min() >= 8.0


def test_s0_flags_fall_back_to_a_in_an_idle_gap():
    # single target A, one antenna: a tag read once stays in B while it is powered and is
    # not read again; an idle gap unpowers it, so it answers again right after the gap
    # (no diffuse clutter: a fading edge tag would be powered or not by chance after the gap)
    md = model_of(14.0, reader__gen2__target="A", reader__antenna_sequence=["1"],
                  reader__channel__scatterer_density_m3=0.0,
                  reader__channel__tag_coupling_radius_m=0.0)
    straight = md.new_reader(md.cfg0).advance(14.0, md.poses)
    r = md.new_reader(md.cfg0)
    before = r.advance(5.0, md.poses)
    r.idle(8.0)
    after = r.advance(14.0, md.poses)
    once = [t for t in set(before.tag.tolist()) if (straight.tag == t).sum() == 1]
    assert once  # read before the gap, never again without one
    soon = set(after.tag[after.t_s < 8.1].tolist())
    assert set(once) <= soon
