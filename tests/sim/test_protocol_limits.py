"""The Gen2 MAC's limits against closed forms: framed ALOHA, the Q-algorithm, link timing per
RF mode, and the sessions' flag persistence as the specification defines it.

Everything goes through `sim.radio.gen2.Gen2Inventory`'s public verbs (`set_powered`, `run`)
and counters (`slots`, `flag_b`, `t_s`); the expected values are computed here from the
formulas, independently of the MAC's own timing code.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from scenarios.reader import Gen2Config
from sim.radio.gen2 import Gen2Inventory

DELIMITER_S = 12.5e-6  # Gen2: the delimiter that opens every reader command


def _mac(n: int, cfg: Gen2Config, seed: int = 0, powered: bool = True) -> Gen2Inventory:
    m = Gen2Inventory(n, cfg, np.random.default_rng(seed))
    m.set_powered(np.full(n, powered))
    return m


def _step(m: Gen2Inventory) -> None:
    """Walk exactly one slot (the one starting at the MAC's clock)."""
    m.run(m.t_s + 1e-12, math.inf)


# ------------------------------------------------------------------ framed slotted ALOHA
@pytest.mark.parametrize("q", [4, 6, 8])
def test_framed_aloha_at_the_matched_frame_size_tends_to_one_over_e(q):
    # Fixed Q, n = L = 2^Q tags, one frame: each tag picks one of L slots uniformly, so
    # E[single slots] = n (1 - 1/L)^(n - 1) exactly, and the share of singles -> 1/e.
    L = 1 << q
    cfg = Gen2Config(q_strategy="fixed", q_initial=q, session="S2", target="A")
    trials = max(40, 12800 // L)
    singles = np.zeros(trials)
    empties = np.zeros(trials)
    for k in range(trials):
        m = _mac(L, cfg, seed=k)
        for _ in range(L):
            _step(m)
        assert m.slots.sum() == L and m.q == q  # fixed: no QueryAdjust, Q stays put
        empties[k], singles[k] = m.slots[0], m.slots[1]
    exact_single = L * (1 - 1 / L) ** (L - 1)
    exact_empty = L * (1 - 1 / L) ** L
    for got, want in ((singles, exact_single), (empties, exact_empty)):
        se = got.std(ddof=1) / np.sqrt(trials)
        assert abs(got.mean() - want) < 4 * se + 1e-9, (got.mean(), want, se)
    # the exact share tends to 1/e as about 1/(2eL): within 0.1 % of it at L = 256
    assert 0 < exact_single / L - 1 / math.e < 0.25 / L
    assert abs(singles.mean() / L - 1 / math.e) < 0.25 / L + 4 * singles.std() / L / np.sqrt(
        trials)


def test_a_mismatched_frame_is_less_efficient_than_the_matched_one():
    # share of singles n/L (1 - 1/L)^(n - 1) peaks at n = L: a frame 4x too small or large
    # wastes slots in collisions or idle slots
    q, L = 6, 64
    cfg = Gen2Config(q_strategy="fixed", q_initial=q, session="S2", target="A")
    share = {}
    for n in (16, 64, 256):
        s = 0
        for k in range(60):
            m = _mac(n, cfg, seed=100 + k)
            for _ in range(L):
                _step(m)
            s += m.slots[1]
        share[n] = s / (60 * L)
        exact = n / L * (1 - 1 / L) ** (n - 1)
        assert abs(share[n] - exact) < 0.02
    assert share[64] > share[16] + 0.05 and share[64] > share[256] + 0.2


# ------------------------------------------------------------------ the Q-algorithm
def _q_algorithm_slots(n: int, q0: float, c: float) -> float:
    """Expected slots to identify n tags (each answers until read once) under the Q-algorithm,
    from the Markov chain on (unread tags m, Qfp): per slot each unread tag answers with
    probability 2^-round(Qfp); empty: Qfp - C (floor 0), collision: Qfp + C (cap 15), single:
    m - 1. E_m(q) = 1 + P0 E_m(q-) + P1 E_(m-1)(q) + Pc E_m(q+), solved for m = 1..n."""
    key = lambda v: round(v, 9)  # noqa: E731
    vals: dict[float, float] = {}
    todo = [float(q0)]
    while todo:
        v = todo.pop()
        if key(v) in vals:
            continue
        vals[key(v)] = v
        todo += [v - c if v > c else 0.0, v + c if v < 15.0 - c else 15.0]
    ks = sorted(vals)
    idx = {k: i for i, k in enumerate(ks)}
    S = len(ks)
    dn = np.array([idx[key(vals[k] - c if vals[k] > c else 0.0)] for k in ks])
    up = np.array([idx[key(vals[k] + c if vals[k] < 15.0 - c else 15.0)] for k in ks])
    p = np.array([2.0 ** -math.floor(vals[k] + 0.5) for k in ks])
    E = np.zeros(S)
    rows = np.arange(S)
    for m in range(1, n + 1):
        P0 = (1 - p) ** m
        P1 = m * p * (1 - p) ** (m - 1)
        A = np.zeros((S, S))
        A[rows, dn] += P0
        A[rows, up] += 1 - P0 - P1
        E = np.linalg.solve(np.eye(S) - A, 1 + P1 * E)
    return float(E[idx[key(q0)]])


def _slots_to_read_all(n: int, cfg: Gen2Config, seed: int) -> int:
    """Slots the MAC walks until its n-th distinct tag is read (S2, target A: once each)."""
    m = _mac(n, cfg, seed)
    tags, times = m.run(0.0, 0.0)
    t = 0.0
    while np.unique(tags).size < n:
        t += 0.5
        more, tm = m.run(t, t)
        tags, times = np.concatenate([tags, more]), np.concatenate([times, tm])
    t_last = float(times[np.unique(tags, return_index=True)[1].max()])
    again = _mac(n, cfg, seed)  # same draws: stop right after the slot of the last read
    again.run(t_last, t_last)
    return int(again.slots.sum())


@pytest.mark.slow
def test_q_algorithm_efficiency_matches_the_markov_chain_and_published_overhead():
    """The Q-algorithm's slot efficiency (tags read / slots) against two published results.

    1. The discrete-time Markov chain of C. Wang, M. Daneshmand, K. Sohraby and B. Li,
       "Performance analysis of RFID Generation-2 protocol", IEEE Trans. Wireless Commun. 8(5),
       2009 (Qfp as the chain's state, each unread tag answering a slot with probability
       2^-Q; `_q_algorithm_slots`): the MAC, whose tags draw real slot counters and redraw at
       each QueryAdjust, agrees within 3 %.
    2. V. Namboodiri et al., "An extensive study of slotted Aloha-based RFID anti-collision
       protocols", Computer Communications 35(16), 2012, find the standard's mechanisms cost
       about 10 % over ideal framed slotted ALOHA (1/e): here 1/(e·efficiency) lies within
       1.10 ± 0.05.
    """
    cfg = Gen2Config(session="S2", target="A")  # Q0 = 4, C = 0.3, dynamic
    for n, trials in ((64, 300), (256, 80)):
        slots = np.array([_slots_to_read_all(n, cfg, seed) for seed in range(trials)])
        eff_mac = n / slots.mean()
        eff_dtmc = n / _q_algorithm_slots(n, cfg.q_initial, cfg.q_c)
        assert abs(eff_mac / eff_dtmc - 1) < 0.03, (n, eff_mac, eff_dtmc)
        assert abs(1 / (math.e * eff_mac) - 1.10) < 0.05, (n, eff_mac)


# ------------------------------------------------------------------ link timing per RF mode
#: (Miller M, BLF [Hz], Tari [s], divide ratio): FM0 and Miller modes of common readers.
RF_MODES = [
    (1, 640e3, 6.25e-6, "64/3"),
    (2, 320e3, 12.5e-6, "64/3"),
    (4, 256e3, 25e-6, "64/3"),
    (4, 320e3, 20e-6, "64/3"),
    (8, 160e3, 25e-6, "64/3"),
    (4, 40e3, 25e-6, "8"),
]


def _spec_times(m: int, blf: float, tari: float, dr: str) -> dict[str, float]:
    """Command, reply and wait durations [s] from the Gen2 specification's definitions, for
    data-1 = 2 Tari, the pilot tone on, T2 = 5 Tpri, T3 = 2 Tpri (the simulated reader's)."""
    rtcal = tari + 2 * tari  # data-0 + data-1
    trcal = (64 / 3 if dr == "64/3" else 8.0) / blf
    bit = 1.5 * tari  # mean of data-0 and data-1
    sync = DELIMITER_S + tari + rtcal
    tpri = 1 / blf
    pre = 6 + (12 if m == 1 else 16)  # FM0 1010v1 + 12 pilot zeros; Miller 010111 + 16
    reply = lambda bits: (pre + bits + 1) * m * tpri  # noqa: E731  (+1 dummy/end bit)
    return {
        "query": sync + trcal + 22 * bit, "rep": sync + 4 * bit, "ack": sync + 18 * bit,
        "rn16": reply(16), "epc": reply(16 + 96 + 16),
        "t1": max(rtcal, 10 * tpri), "t2": 5 * tpri, "t3": 2 * tpri, "t4": 2 * rtcal,
    }


@pytest.mark.parametrize("mode", RF_MODES, ids=lambda m: f"M{m[0]}-{m[1] / 1e3:.0f}k-"
                         f"{m[2] * 1e6:g}us" if isinstance(m, tuple) else str(m))
def test_single_tag_read_rate_of_each_rf_mode_follows_the_link_timing(mode):
    # One tag, S0 dual target: a Query that reads it (flag A -> B), then a Query (target A)
    # that finds nobody and switches to target B, and so on. Reads per second =
    # 1 / (Query + T1 + RN16 + T2 + ACK + T1 + EPC + T2 + Query + max(T1 + T3, T4)).
    m, blf, tari, dr = mode
    cfg = Gen2Config(miller_m=m, blf_hz=blf, tari_s=tari, divide_ratio=dr)
    s = _spec_times(m, blf, tari, dr)
    g = lambda x: max(x, s["t4"])  # noqa: E731  (T4: the least wait between two commands)
    read = s["query"] + g(s["t1"] + s["rn16"] + s["t2"]) + s["ack"] + g(s["t1"] + s["epc"]
                                                                         + s["t2"])
    empty = s["query"] + g(s["t1"] + s["t3"])
    want = 1 / (read + empty)
    mac = _mac(1, cfg)
    tags, t = mac.run(6.0, 6.0)
    steady = t > 1.0  # after the first rounds at Q0 = 4
    got = (steady.sum() - 1) / (t[steady][-1] - t[steady][0])
    assert got == pytest.approx(want, rel=0.05)
    assert 20 < want < 1500  # a single tag: tens to hundreds of reads per second


@pytest.mark.parametrize("mode", RF_MODES[:3], ids=["FM0-640k", "M2-320k", "M4-256k"])
def test_population_read_rate_of_a_matched_frame_follows_the_link_timing(mode):
    # Fixed Q, n = L = 64 tags, one frame: reads per second = E[singles] / E[frame time],
    # E[frame time] = Query + (L - 1) QueryRep + E0·empty + E1·single + Ec·collided waits.
    m, blf, tari, dr = mode
    q, L = 6, 64
    cfg = Gen2Config(miller_m=m, blf_hz=blf, tari_s=tari, divide_ratio=dr, q_strategy="fixed",
                     q_initial=q, session="S2", target="A")
    s = _spec_times(m, blf, tari, dr)
    g = lambda x: max(x, s["t4"])  # noqa: E731
    w_empty = g(s["t1"] + s["t3"])
    w_coll = g(s["t1"] + s["rn16"] + s["t2"])
    w_single = w_coll + s["ack"] + g(s["t1"] + s["epc"] + s["t2"])
    e1 = L * (1 - 1 / L) ** (L - 1)
    e0 = L * (1 - 1 / L) ** L
    t_frame = s["query"] + (L - 1) * s["rep"] + e0 * w_empty + e1 * w_single + (L - e0 - e1) \
        * w_coll
    want = e1 / t_frame
    reads, time_s = 0, 0.0
    for k in range(150):
        mac = _mac(L, cfg, seed=k)
        for _ in range(L):
            _step(mac)
        reads += int(mac.slots[1])
        time_s += mac.t_s
    assert reads / time_s == pytest.approx(want, rel=0.05)


# ------------------------------------------------------------------ sessions and flags
def test_flag_persistence_bounds_are_the_specifications():
    Gen2Config(s1_persistence_s=0.5)
    Gen2Config(s1_persistence_s=5.0)
    for bad in (0.4, 5.1):
        with pytest.raises(ValidationError, match="s1_persistence_s"):
            Gen2Config(s1_persistence_s=bad)
    with pytest.raises(ValidationError, match="s23_persistence_s"):
        Gen2Config(s23_persistence_s=2.0)  # S2/S3: more than 2 s unpowered
    Gen2Config(session="S3", s23_persistence_s=2.01)


@pytest.mark.parametrize("session", ["S0", "S2", "S3"])
def test_single_target_reads_each_powered_tag_once(session):
    # S0, S2 and S3 hold the flag indefinitely while the tag is powered: target A reads a
    # powered population exactly once, then every flag is B
    m = _mac(30, Gen2Config(session=session, target="A"))
    tags, _ = m.run(20.0, 20.0)
    assert sorted(tags.tolist()) == list(range(30))
    assert m.flag_b.all()


def test_s1_flag_falls_back_after_its_persistence_powered_or_not():
    cfg = Gen2Config(session="S1", target="A", s1_persistence_s=1.5)
    m = _mac(10, cfg)
    tags, t = m.run(1.0, 1.0)
    assert sorted(tags.tolist()) == list(range(10))
    first = {int(k): float(tt) for k, tt in zip(tags, t)}
    m.set_powered(np.zeros(10, bool))  # a power gap shorter than the persistence ...
    m.run(1.3, 1.3)
    m.set_powered(np.ones(10, bool))
    tags2, t2 = m.run(6.0, 6.0)
    for k in range(10):  # ... changes nothing: each tag answers again >= 1.5 s after a read
        tk = np.concatenate([[first[k]], t2[tags2 == k]])
        assert tk.size >= 3
        gaps = np.diff(tk)
        assert np.all(gaps >= 1.5) and np.all(gaps < 1.5 + 0.3)


def test_s0_flag_resets_whenever_the_tag_is_unpowered():
    m = _mac(5, Gen2Config(session="S0", target="A"))
    tags, _ = m.run(1.0, 1.0)
    assert sorted(tags.tolist()) == list(range(5))
    m.set_powered(np.zeros(5, bool))
    m.run(1.01, 1.01)  # unpowered for an instant
    m.set_powered(np.ones(5, bool))
    tags2, _ = m.run(2.0, 2.0)
    assert sorted(tags2.tolist()) == list(range(5))


@pytest.mark.parametrize("session", ["S2", "S3"])
def test_s2_s3_flags_survive_short_power_gaps_and_fall_back_after_long_ones(session):
    cfg = Gen2Config(session=session, target="A", s23_persistence_s=3.0)
    m = _mac(8, cfg)
    tags, _ = m.run(1.0, 1.0)
    assert sorted(tags.tolist()) == list(range(8))
    half = np.arange(8) < 4
    m.set_powered(~half)  # tags 0-3 lose power at t = 1 s ...
    m.run(3.5, 3.5)  # ... for 2.5 s (< 3 s): they keep B
    m.set_powered(np.ones(8, bool))
    tags2, _ = m.run(6.0, 6.0)
    assert tags2.size == 0 and m.flag_b.all()
    m.set_powered(~half)  # now for 3.5 s (> 3 s): they fall back to A and answer again
    m.run(9.5, 9.5)
    m.set_powered(np.ones(8, bool))
    tags3, _ = m.run(11.0, 11.0)
    assert sorted(tags3.tolist()) == [0, 1, 2, 3]
    # unpowered between reader sessions (`Reader.idle` does this): the same rule
    m.set_powered(np.zeros(8, bool))
    m.run(20.0, 20.0)
    m.set_powered(np.ones(8, bool))
    assert sorted(m.run(22.0, 22.0)[0].tolist()) == list(range(8))


@pytest.mark.parametrize("session", ["S0", "S2"])
def test_dual_target_flips_between_a_and_b_so_tags_keep_answering(session):
    # AB: once a round draws no reply the reader switches target; each read flips the tag's
    # flag, so a powered population is read over and over, every tag about equally
    m = _mac(20, Gen2Config(session=session, target="AB"))
    flags_seen = []
    reads = []
    for t in np.arange(0.5, 10.01, 0.5):
        tags, _ = m.run(float(t), float(t))
        reads.append(tags)
        flags_seen.append(m.flag_b.copy())
    counts = np.bincount(np.concatenate(reads), minlength=20)
    assert counts.min() > 20 and counts.max() < 1.6 * counts.min()
    # each tag's flag is B after an odd number of reads, A after an even number
    total = np.zeros(20, int)
    for tags, f in zip(reads, flags_seen):
        total += np.bincount(tags, minlength=20)
        np.testing.assert_array_equal(f, total % 2 == 1)


def test_fixed_q_keeps_q_while_the_q_algorithm_adapts():
    fixed = _mac(200, Gen2Config(q_strategy="fixed", q_initial=3))
    fixed.run(2.0, 2.0)
    assert fixed.q == 3 and fixed.slots[2] > fixed.slots[1]  # 8 slots for 200 tags: collisions
    dyn = _mac(200, Gen2Config(q_initial=3))
    dyn.run(2.0, 2.0)
    assert dyn.q >= 6 and dyn.slots[1] > 2 * fixed.slots[1]
