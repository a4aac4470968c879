"""Gen2 MAC: timing formulas, Q-algorithm efficiency, rates vs population, sessions."""

import numpy as np
import pytest
from pydantic import ValidationError
from scipy import stats

from scenarios.reader import Gen2Config
from sim.radio.gen2 import Gen2Inventory, link_timing, slot_replies


def _run(n, seconds, cfg=None, seed=0):
    cfg = cfg or Gen2Config()
    m = Gen2Inventory(n, cfg, np.random.default_rng(seed))
    m.set_powered(np.ones(n, bool))
    tags, t = m.run(seconds, seconds)
    return m, tags, t


def test_link_timing_follows_the_spec_formulas():
    cfg = Gen2Config()  # Tari 25 us, data-1 = 2 Tari, BLF 256 kHz, DR 64/3, M = 4, pilot
    lt = link_timing(cfg)
    rtcal = 3 * 25e-6
    tpri = 1 / 256e3
    assert lt.t1_s == pytest.approx(max(rtcal, 10 * tpri))
    assert lt.t2_s == pytest.approx(5 * tpri)
    assert lt.rn16_s == pytest.approx((22 + 16 + 1) * 4 * tpri)
    assert lt.epc_s == pytest.approx((22 + 128 + 1) * 4 * tpri)
    assert lt.query_s == pytest.approx(12.5e-6 + 25e-6 + rtcal + (64 / 3) / 256e3 + 22 * 37.5e-6)
    assert lt.query_rep_s == pytest.approx(12.5e-6 + 25e-6 + rtcal + 4 * 37.5e-6)
    assert (
        lt.slot_s(lt.query_rep_s, 0) < lt.slot_s(lt.query_rep_s, 2) < lt.slot_s(lt.query_rep_s, 1)
    )


def test_slot_efficiency_tends_to_one_over_e():
    m, _, _ = _run(300, 20.0)
    eff = m.slots[1] / m.slots.sum()
    assert 0.30 < eff < 1 / np.e + 0.02, m.slots


def test_read_rate_for_tens_of_tags_and_per_tag_rate_falls():
    rates = {}
    for n in (10, 30, 100, 300):
        _, tags, _ = _run(n, 10.0, seed=n)
        rates[n] = tags.size / 10.0
        counts = np.bincount(tags, minlength=n)
        assert counts.min() > 0  # everyone gets read (fairness of dual-target S0)
    assert 130 < rates[30] < 400  # a couple of hundred reads/s in total
    per_tag = [rates[n] / n for n in (10, 30, 100, 300)]
    assert all(a > b for a, b in zip(per_tag, per_tag[1:]))


def test_s1_single_target_reads_each_tag_once_per_persistence():
    cfg = Gen2Config(session="S1", target="A", s1_persistence_s=1.0)
    _, tags, t = _run(20, 5.0, cfg)
    for k in range(20):
        tk = t[tags == k]
        assert tk.size >= 3 and np.all(np.diff(tk) >= 1.0)


def test_s0_flags_reset_when_unpowered():
    cfg = Gen2Config(session="S0", target="A")
    m = Gen2Inventory(5, cfg, np.random.default_rng(1))
    m.set_powered(np.ones(5, bool))
    tags, _ = m.run(1.0, 1.0)
    assert sorted(tags.tolist()) == list(range(5))  # once each while powered
    m.set_powered(np.zeros(5, bool))
    m.run(1.5, 1.5)
    m.set_powered(np.ones(5, bool))
    tags2, _ = m.run(2.5, 2.5)
    assert sorted(tags2.tolist()) == list(range(5))  # power cycle: read again


def test_resumable_runs_equal_one_run():
    a, tags_a, t_a = _run(40, 3.0, seed=3)
    m = Gen2Inventory(40, Gen2Config(), np.random.default_rng(3))
    m.set_powered(np.ones(40, bool))
    parts = [m.run(s, s) for s in (0.7, 1.1, 2.0, 3.0)]
    np.testing.assert_array_equal(np.concatenate([p[0] for p in parts]), tags_a)
    np.testing.assert_array_equal(np.concatenate([p[1] for p in parts]), t_a)


def test_bad_link_parameters_are_rejected():
    with pytest.raises(ValidationError, match="TRcal"):
        Gen2Config(blf_hz=640e3, divide_ratio="8", tari_s=25e-6)
    with pytest.raises(ValidationError, match="miller_m"):
        Gen2Config(miller_m=3)


@pytest.mark.parametrize("m, n_slots", [(1, 1), (3, 2), (12, 16), (40, 32), (200, 256)])
def test_slot_walk_has_the_law_of_iid_uniform_counters(m, n_slots):
    # The MAC draws the replies slot by slot (binomial among the tags still ahead) instead of
    # all counters up front; a full walk must give the slot-count law of m iid uniform
    # counters: same distribution of (empty, single, collided) slots per (sub)round.
    rng = np.random.default_rng(m)
    N = 4000
    walk = np.zeros((N, 3), int)
    u = rng.random((N, n_slots))
    for i in range(N):
        r = m
        for s in range(n_slots):
            n = slot_replies(r, n_slots - s, u[i, s])
            r -= n
            walk[i, min(n, 2)] += 1
        assert r == 0
    cnt = np.stack([np.bincount(rng.integers(0, n_slots, m), minlength=n_slots) for _ in range(N)])
    iid = np.stack([(cnt == 0).sum(1), (cnt == 1).sum(1), (cnt >= 2).sum(1)], axis=1)
    # Exact mean of the singles: n_slots * m/n_slots * (1 - 1/n_slots)^(m - 1).
    mean_single = m * (1 - 1 / n_slots) ** (m - 1)
    sd = max(walk[:, 1].std(), 1e-9) / np.sqrt(N)
    assert abs(walk[:, 1].mean() - mean_single) < 4 * sd + 1e-12
    for k in range(3):
        if walk[:, k].std() == 0:
            np.testing.assert_array_equal(walk[:, k], iid[:, k])
        else:
            assert stats.ks_2samp(walk[:, k], iid[:, k]).pvalue > 1e-3


def test_singulation_picks_every_participant_alike():
    # Which tag answers a single slot is uniform among those ahead: over many one-slot
    # rounds of 4 powered tags (Q = 0 after a while) every tag gets about a quarter of reads.
    m, tags, _ = _run(4, 30.0, Gen2Config(q_initial=0), seed=9)
    counts = np.bincount(tags, minlength=4)
    assert stats.chisquare(counts).pvalue > 1e-3 and counts.sum() > 2000
