"""Reader port switching at the end of each inventory round (`reader.port_switch`)."""

import copy

import numpy as np
import pytest
from pydantic import ValidationError

from scenarios.reader import ChannelConfig, ReaderConfig
from sim.radio.gen2 import link_timing
from sim.radio.reader import RawReads, Reader, ReaderBatch
from sim.radio.scenes import frame_from_axes, lab_scene, make_world, static_poses

N_TAGS = 5


def _banner_and_two_ports(second_faces_away: bool):
    """N_TAGS tags 2 m in front of port 1; port 2 at the same spot, facing them or away."""
    world = make_world(tags=[(f"t{k}", [0.1 * k, 2.0, 1.0], [1.0, 0.0, 0.0])
                             for k in range(N_TAGS)], n_antennas=2)
    R1 = frame_from_axes([1, 0, 0], [0, 1, 0])
    R2 = frame_from_axes([1, 0, 0], [0, -1, 0]) if second_faces_away else R1
    return world, static_poses(np.array([[0.0, 0.0, 1.0]] * 2), np.stack([R1, R2]))


def _reference_rounds(mac, powered_of_round, t_end_s, n_ports=2):
    """Run a copy of a reader's MAC alone, one complete round per call, the ports taking
    turns, each with its own dual target and Qfp, no tag powered in between: (read times
    (R,), round of each read (R,), round end times, slot counts (empty, single, collided)
    of each round)."""
    times, rounds, ends, slots = [], [], [], []
    state = [(mac.target_b, mac.qfp)] * n_ports
    j = 0
    while mac.t_s < t_end_s:
        mac.target_b, mac.qfp = state[j % n_ports]
        mac.set_powered(np.zeros(N_TAGS, bool))  # the carrier off for the switch
        mac.set_powered(powered_of_round(j))
        before = mac.slots.copy()
        _, tm = mac.run(mac.t_s + 1.0, mac.t_s + 1.0)  # a round is far shorter
        times.append(tm)
        rounds.append(np.full(tm.size, j))
        ends.append(mac.t_s)
        slots.append(mac.slots - before)
        state[j % n_ports] = (mac.target_b, mac.qfp)
        j += 1
    return np.concatenate(times), np.concatenate(rounds), np.array(ends), np.array(slots)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
@pytest.mark.parametrize("away", [False, True], ids=["both-see-tags", "port-2-empty"])
def test_each_port_visit_is_one_complete_round(backend, away):
    # Static scene: every tag powered on port 1, on port 2 too or none. The reader's MAC
    # then walks exactly the rounds of a lone copy of it that is given those powered sets
    # round by round: the same read times, every read of round j on port j mod 2, so every
    # port change falls on a round end.
    world, poses = _banner_and_two_ports(away)
    cfg = ReaderConfig(port_switch="round_end")
    reader = Reader(world, cfg, np.random.default_rng(4), backend=backend)
    ref_mac = copy.deepcopy(reader.mac)
    reads = reader.advance(1.5, poses)
    full, none = np.ones(N_TAGS, bool), np.zeros(N_TAGS, bool)
    t_ref, round_ref, ends, _ = _reference_rounds(
        ref_mac, lambda j: full if j % 2 == 0 or not away else none, 1.5)
    keep = t_ref <= 1.5
    assert len(reads) > 150
    np.testing.assert_allclose(reads.t_s, t_ref[keep], rtol=0, atol=1e-12)
    port = np.where(round_ref[keep] % 2 == 0, "1", "2")
    np.testing.assert_array_equal(reads.antenna, port)
    n_rounds = int(np.searchsorted(ends, 1.5, side="right"))
    assert reader.n_port_switches in (n_rounds, n_rounds + 1)
    if away:
        assert not np.any(reads.antenna == "2")
    else:  # the ports take turns every round: many port changes, each at a round end
        assert np.count_nonzero(reads.antenna[1:] != reads.antenna[:-1]) > 30


def test_a_visit_lasts_its_rounds_slots():
    # Fixed Q (no QueryAdjust): a round is 2^Q slots, a Query then 2^Q - 1 QueryReps, each
    # followed by its empty, single or collided gap; the port's visit is exactly that long.
    # The port with no tag in its field: a round of 2^Q empty slots.
    world, poses = _banner_and_two_ports(second_faces_away=True)
    q = 3
    cfg = ReaderConfig(port_switch="round_end",
                       gen2={"q_strategy": "fixed", "q_initial": q})
    reader = Reader(world, cfg, np.random.default_rng(9), backend="numpy")
    ref_mac = copy.deepcopy(reader.mac)
    reads = reader.advance(1.0, poses)
    full, none = np.ones(N_TAGS, bool), np.zeros(N_TAGS, bool)
    t_ref, _, ends, slots = _reference_rounds(
        ref_mac, lambda j: full if j % 2 == 0 else none, 1.0)
    np.testing.assert_allclose(reads.t_s, t_ref[t_ref <= 1.0], rtol=0, atol=1e-12)
    lt = link_timing(cfg.gen2)
    gaps = np.array(lt.gaps_s())
    dwell = np.diff(np.concatenate([[0.0], ends]))
    want = lt.query_s + (2**q - 1) * lt.query_rep_s + slots @ gaps
    assert np.all(slots.sum(1) == 2**q)
    np.testing.assert_allclose(dwell, want, rtol=1e-9)
    np.testing.assert_allclose(dwell[1::2], lt.query_s + (2**q - 1) * lt.query_rep_s
                               + 2**q * gaps[0], rtol=1e-9)  # the empty port's rounds
    done = ends <= 1.0  # every single reply of the rounds done by then is a read
    assert slots[done, 1].sum() <= reads.t_s.size <= slots[:, 1].sum()


def test_round_end_reads_are_seeded_and_do_not_depend_on_chunking():
    world, poses, _ = lab_scene(np.random.default_rng(0), n_tags=40)
    cfg = ReaderConfig(port_switch="round_end")
    one = Reader(world, cfg, np.random.default_rng(11)).advance(14.0, poses)
    chunks = Reader(world, cfg, np.random.default_rng(11))
    parts = [chunks.advance(t, poses) for t in (0.9, 9.5, 9.5, 11.03, 14.0)]
    many = RawReads.concat(parts)
    assert len(one) > 500
    for f in ("t_s", "tag", "antenna", "phase_rad", "rssi_dbm", "channel"):
        np.testing.assert_array_equal(getattr(one, f), getattr(many, f), err_msg=f)
    other = Reader(world, cfg, np.random.default_rng(12)).advance(14.0, poses)
    assert len(other) != len(one) or not np.array_equal(other.t_s, one.t_s)
    # the ports take turns far more often than a fixed dwell would have them
    fixed = Reader(world, ReaderConfig(port_switch="dwell"), np.random.default_rng(11)).advance(
        14.0, poses)

    def changes(r):
        return np.count_nonzero(r.antenna[1:] != r.antenna[:-1])

    assert changes(one) > 3 * changes(fixed)


@pytest.mark.parametrize("stack", [False, True], ids=["own-macs", "stacked-macs"])
@pytest.mark.parametrize("reflections", [True, False], ids=["reflections", "los-only"])
def test_reader_batch_equals_single_round_end_readers(stack, reflections):
    # los-only with stacked MACs is a batch the array path over rows would take with fixed
    # dwells; round-end readers must keep to their own schedule there too
    world, poses, _ = lab_scene(np.random.default_rng(0), n_tags=40)
    cfg = ReaderConfig(port_switch="round_end",
                       channel=ChannelConfig(reflections=reflections))
    shift = [0.0, 0.7, 1.9]

    def poses_of(i):
        return lambda t: poses(np.asarray(t, float) + shift[i])

    alone = [Reader(world, cfg, np.random.default_rng(30 + i)) for i in range(3)]
    first = Reader(world, cfg, np.random.default_rng(30))
    batch = ReaderBatch([first] + [Reader(world, cfg, np.random.default_rng(30 + i),
                                          share=first) for i in (1, 2)], stack_macs=stack)

    def bposes(row, t, col):
        out_p, out_R = np.zeros((t.size, 3)), np.zeros((t.size, 3, 3))
        for i in range(3):
            m = row == i
            if m.any():
                pos, R = poses_of(i)(t[m])
                k = np.arange(int(m.sum()))
                out_p[m], out_R[m] = pos[k, col[m]], R[k, col[m]]
        return out_p, out_R

    rs = np.random.default_rng(5)
    ends = np.full(3, 8.0)
    got: list[list[RawReads]] = [[], [], []]
    want: list[list[RawReads]] = [[], [], []]
    for _ in range(12):
        ends = ends + rs.uniform(0.05, 0.6, 3)
        rows = np.flatnonzero(rs.random(3) < 0.8)
        if rows.size == 0:
            continue
        reads = batch.advance(ends[rows], bposes, rows)
        for i in rows.tolist():
            got[i].append(reads.raw(i, batch.readers[i]))
            want[i].append(alone[i].advance(float(ends[i]), poses_of(i)))
    for i in range(3):
        a, b = RawReads.concat(got[i]), RawReads.concat(want[i])
        assert len(b) > 100
        for f in ("t_s", "tag", "antenna", "phase_rad", "rssi_dbm"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)


def test_port_switch_is_checked():
    with pytest.raises(ValidationError, match="port_switch"):
        ReaderConfig(port_switch="rounds")


def test_ports_with_nothing_in_view_skip_to_the_next_field_refresh():
    # Both ports face away from every tag: one empty round, then the clock moves to the next
    # field refresh (0.1 s), about one port change per refresh instead of one per empty
    # round (a fraction of a millisecond each); the tags in view again are read again.
    world = make_world(tags=[(f"t{k}", [0.1 * k, 2.0, 1.0], [1.0, 0.0, 0.0])
                             for k in range(N_TAGS)], n_antennas=2)
    away = frame_from_axes([1, 0, 0], [0, -1, 0])
    facing = frame_from_axes([1, 0, 0], [0, 1, 0])

    def poses(t):
        t = np.asarray(t, float)
        R = np.where((t < 2.0)[:, None, None, None], away, facing)
        return np.zeros((t.size, 2, 3)) + [0.0, 0.0, 1.0], np.broadcast_to(R, (t.size, 2, 3, 3))

    reader = Reader(world, ReaderConfig(port_switch="round_end"), np.random.default_rng(2))
    assert len(reader.advance(2.0, poses)) == 0
    upd = reader.cfg.channel.visibility_update_s
    assert reader.n_port_switches <= 2.0 / upd + 2
    reads = reader.advance(2.5, poses)
    assert len(reads) > 40 and set(reads.antenna) == {"1", "2"}


def test_no_read_ends_inside_a_dead_window():
    # A port going dead ends the slot in progress: no read is stamped inside the window.
    from scenarios.reader import DeadAntennaWindow, ReaderFaults

    world, poses = _banner_and_two_ports(second_faces_away=False)
    windows = [(0.3 + 0.2 * k + 0.0013 * k, 0.4 + 0.2 * k) for k in range(8)]
    faults = ReaderFaults(dead_antennas=tuple(
        DeadAntennaWindow(antenna=a, start_s=s, end_s=e) for s, e in windows for a in "12"))
    reader = Reader(world, ReaderConfig(port_switch="round_end"), np.random.default_rng(5),
                    faults=faults)
    t = reader.advance(2.0, poses).t_s
    assert t.size > 150
    for s, e in windows:
        assert not np.any((t > s) & (t < e))
        assert np.any((t > s - 0.1) & (t < s)) and np.any((t > e) & (t < e + 0.1))


@pytest.mark.slow
def test_native_vec_env_of_round_end_readers_equals_its_robots_split():
    """The native vector env with round-end readers (`port_switch` set by the env's
    option) against the same robots in two vector envs (robots 0-1 and robot 2, seeded
    as in the one: the worker processes' split) over the same actions: the same
    observations and rewards, an autoreset onto new layouts included. (Each robot's reads
    were its own already; its tracker's solves of a batch of several robots' tags were
    not, to the last bit of the unwrapped phases, which a degenerate solve magnifies.)"""
    pytest.importorskip("stable_baselines3")
    from sim.policies.train_ppo import make_native_vec_env

    kw = {"time_budget_s": 5.0, "layout_seeds": (1000, 1003), "port_switch": "round_end"}
    prims = ("straight", "left", "slalom", "stop")
    one = make_native_vec_env("procgen", 3, prims, repeat=3, **kw)
    parts = [make_native_vec_env("procgen", n, prims, repeat=3, **kw) for n in (2, 1)]
    one.seed(3)
    parts[0].seed(3)
    parts[1].seed(5)
    np.testing.assert_array_equal(one.reset(), np.concatenate([p.reset() for p in parts]))
    cores = one.vec.core
    assert all(g.core.feed.reader(int(r)).round_switch
               for g, r in zip(cores.group_of, cores.row_of.tolist()))
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(4):
        a = rng.integers(0, len(prims), 3)
        o1, r1, d1, _ = one.step(a)
        got = [p.step(b) for p, b in zip(parts, (a[:2], a[2:]))]
        np.testing.assert_allclose(o1, np.concatenate([g[0] for g in got]), rtol=1e-7,
                                   atol=1e-6)
        np.testing.assert_allclose(r1, np.concatenate([g[1] for g in got]), rtol=1e-6,
                                   atol=1e-6)
        assert np.array_equal(d1, np.concatenate([g[2] for g in got]))
        ends += int(d1.sum())
    assert ends >= 3  # every robot's 5 s episode ended: the next ones on new layouts
