"""Reader: determinism, chunking, faults, frequency plans, errors, file round trip."""


import numpy as np
import pytest
from pydantic import ValidationError

from scenarios.reader import FCC_CHANNELS_HZ, DeadAntennaWindow, ReaderConfig, ReaderFaults
from sim.radio.reader import (
    RawReads,
    Reader,
    ReaderError,
    read_raw_reads,
    to_read_table,
    write_raw_reads,
)
from sim.radio.scenes import (
    frame_from_axes,
    lab_scene,
    make_world,
    mount_transforms,
    path_poses,
    static_poses,
)

#: On lab_scene's slalom the antennas face away from the banners (the path starts 0.3 m before
#: banner 1 and swings away from it) until ≈ 8.5 s: with the default 33 dBm EIRP link budget no
#: tag is powered before then. Windows that must contain reads lie after T_IN_BEAM_S.
T_IN_BEAM_S = 9.0


@pytest.fixture(scope="module")
def lab():
    world, poses, _ = lab_scene(np.random.default_rng(0), n_tags=40)
    return world, poses


def _fields_equal(a: RawReads, b: RawReads):
    for f in ("t_s", "tag", "antenna", "phase_rad", "rssi_dbm", "channel", "freq_hz"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)


def test_same_seed_same_reads_and_chunking_does_not_matter(lab):
    world, poses = lab
    cfg = ReaderConfig()
    t_end = T_IN_BEAM_S + 7.0
    r1 = Reader(world, cfg, np.random.default_rng(11)).advance(t_end, poses)
    r2 = Reader(world, cfg, np.random.default_rng(11))
    # Chunk edges both before the tags enter the beam and inside the busy part, plus an empty chunk.
    cuts = (0.9, T_IN_BEAM_S + 0.5, T_IN_BEAM_S + 3.0, T_IN_BEAM_S + 3.0, t_end)
    parts = [r2.advance(t, poses) for t in cuts]
    assert len(parts[2]) > 100 and len(parts[3]) == 0
    _fields_equal(r1, RawReads.concat(parts))
    assert len(r1) > 700 and np.all(np.diff(r1.t_s) > 0)
    r3 = Reader(world, cfg, np.random.default_rng(12)).advance(t_end, poses)
    assert len(r3) != len(r1) or not np.array_equal(r3.phase_rad, r1.phase_rad)


def test_fields_evaluated_ahead_equal_segment_by_segment(lab):
    # One call evaluates the powered sets of all its schedule segments in one batched channel
    # call; calls of 10 ms evaluate them one segment at a time. Same reads, same evaluations.
    world, poses = lab
    cfg = ReaderConfig()
    t_end = T_IN_BEAM_S + 3.0
    r1 = Reader(world, cfg, np.random.default_rng(4))
    one = r1.advance(t_end, poses)
    r2 = Reader(world, cfg, np.random.default_rng(4))
    many = RawReads.concat([r2.advance(t, poses) for t in np.arange(0.01, t_end + 1e-9, 0.01)])
    assert len(one) > 300
    _fields_equal(one, many)
    assert (r1.n_field_evaluations, r1.n_power_evaluations) == (
        r2.n_field_evaluations,
        r2.n_power_evaluations,
    )
    assert r1.n_power_evaluations > 0


def test_antenna_multiplexing_and_upper_antennas_miss_low_tags(lab):
    world, _ = lab
    # Untilted patches at 0.63 / 1.07 / 1.53 / 1.93 m (as on the real robot) passing banner 1 at
    # 0.78 m: each beam covers only part of the 0.1-1.95 m tag column. (With lab_scene's tilted
    # mounts all four beams converge on the banner and every antenna powers nearly every tag, so
    # the MAC, not the geometry, sets the shares.)
    poses = path_poses("straight", 0.05, [3.3, 3.4], 0.0, mount_transforms(tilts_deg=(0.0,) * 4))
    cfg = ReaderConfig(port_switch="dwell", antenna_dwell_s=0.5)
    reads = Reader(world, cfg, np.random.default_rng(1)).advance(20.0, poses)
    # A read is stamped at the end of its slot; a slot opened before the switch may end after it.
    ids = np.array(["1", "2", "3", "4"])
    now = ids[np.floor(reads.t_s / 0.5).astype(int) % 4]
    before = ids[np.floor((reads.t_s - 0.005) / 0.5).astype(int) % 4]
    assert np.all((reads.antenna == now) | (reads.antenna == before))
    assert np.mean(reads.antenna == now) > 0.98
    z = world.data.site_xpos[np.asarray(world.tag_site_ids)][:, 2]
    tag_z = dict(zip(world.tag_ids, z))
    zr = np.array([tag_z[t] for t in reads.tag])
    low, high = zr < 0.6, zr > 1.5
    share = lambda m: np.mean(reads.antenna[m] == "1") / np.mean(reads.antenna[m] == "4")  # noqa: E731
    assert share(low) > 3.0 * share(high)  # the low antenna sees relatively more of the low tags


def test_dead_antenna_window_and_read_loss(lab):
    world, poses = lab
    # The dead window lies where the tags are in the beam, with live time on either side of it
    # (port 2's first read on this path is at ≈ 10.3 s); its edges fall inside other ports' dwells.
    t0, t1, t_end = T_IN_BEAM_S + 2.0, T_IN_BEAM_S + 5.0, T_IN_BEAM_S + 8.0
    faults = ReaderFaults(read_loss_prob=0.3,
                          dead_antennas=[DeadAntennaWindow(antenna="2", start_s=t0, end_s=t1)])
    base = Reader(world, ReaderConfig(), np.random.default_rng(5)).advance(t_end, poses)
    in_base = (base.t_s >= t0) & (base.t_s < t1) & (base.antenna == "2")
    assert in_base.sum() > 50  # without the fault, port 2 reads plenty in the window
    rd = Reader(world, ReaderConfig(), np.random.default_rng(5), faults=faults)
    reads = rd.advance(t_end, poses)
    in_win = (reads.t_s >= t0) & (reads.t_s < t1)
    assert not np.any(in_win & (reads.antenna == "2"))
    assert np.any((reads.t_s < t0) & (reads.antenna == "2"))
    assert np.any((reads.t_s >= t1) & (reads.antenna == "2"))
    # Outside the window, about 30 % of the reads are lost.
    keep = lambda r: ((r.t_s < t0) | (r.t_s >= t1)) | (r.antenna != "2")  # noqa: E731
    assert keep(base).sum() > 500
    ratio = keep(reads).sum() / keep(base).sum()
    assert 0.6 < ratio < 0.8
    # The same fault from the reader's own config section.
    cfg = ReaderConfig(faults={"dead_antennas": [{"antenna": "2", "start_s": t0, "end_s": t1}]})
    r_cfg = Reader(world, cfg, np.random.default_rng(5))
    reads2 = r_cfg.advance(t_end, poses)
    assert not np.any((reads2.t_s >= t0) & (reads2.t_s < t1) & (reads2.antenna == "2"))
    assert np.any((reads2.t_s >= t1) & (reads2.antenna == "2"))


def test_fcc_hopping_reports_plan_channels(lab):
    world, poses = lab
    cfg = ReaderConfig(region="fcc", hop_dwell_s=0.1)
    reads = Reader(world, cfg, np.random.default_rng(2)).advance(T_IN_BEAM_S + 7.0, poses)
    assert np.unique(reads.channel).size > 20
    np.testing.assert_array_equal(reads.freq_hz, np.asarray(FCC_CHANNELS_HZ)[reads.channel])


def test_pi_flips_shift_phase_by_pi():
    tags = [("a", [0.0, 2.0, 1.0], [1.0, 0.0, 0.0])]
    world = make_world(tags=tags, n_antennas=1)
    poses = static_poses(np.array([[0.0, 0.0, 1.0]]), frame_from_axes([1, 0, 0], [0, 1, 0])[None])
    cfg = ReaderConfig(phase_noise_std_rad=0.0, rx_noise_floor_dbm=None, pi_flip_prob=0.5,
                       channel={"scatterer_density_m3": 0.0, "tag_coupling_radius_m": 0.0})
    reads = Reader(world, cfg, np.random.default_rng(0)).advance(2.0, poses)
    d = np.angle(np.exp(1j * (reads.phase_rad - reads.phase_rad[0])))
    near0, nearpi = np.abs(d) < 1e-3, np.abs(np.abs(d) - np.pi) < 1e-3
    assert np.all(near0 | nearpi) and 0.3 < nearpi.mean() < 0.7


def test_bad_config_errors_are_one_line(lab):
    world, _ = lab
    with pytest.raises(ReaderError) as e:
        Reader(world, ReaderConfig(antenna_sequence=("1", "9")), np.random.default_rng(0))
    assert "antenna_sequence" in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(ValidationError, match="tx_power_dbm"):
        ReaderConfig(tx_power_dbm=45.0)
    with pytest.raises(ValidationError, match="etsi_channels"):
        ReaderConfig(etsi_channels=(7,))
    with pytest.raises(ValidationError, match="extra"):
        ReaderConfig(txpower=30)
    with pytest.raises(ValidationError):
        ReaderConfig(region="fcc", hop_dwell_s=1.0)


def test_raw_reads_csv_round_trip(tmp_path, lab):
    world, poses = lab
    reads = Reader(world, ReaderConfig(), np.random.default_rng(3)).advance(2.0, poses)
    path = tmp_path / "reads.csv"
    write_raw_reads(path, reads)
    assert path.read_text().splitlines()[0] == "t,tag,antenna,phase,rssi_dbm,channel,frequency"
    _fields_equal(read_raw_reads(path), reads)
    assert list(tmp_path.iterdir()) == [path]  # atomic: no temp file left
    bad = tmp_path / "bad.csv"
    bad.write_text("t,tag\n1,a\n")
    with pytest.raises(ReaderError, match="header"):
        read_raw_reads(bad)


def test_to_read_table_uses_poses_at_read_times(lab):
    import relock.io  # noqa: F401  (the read-table contract this converts to)
    world, poses = lab
    reads = Reader(world, ReaderConfig(), np.random.default_rng(4)).advance(3.0, poses)
    table = to_read_table(reads, poses)
    pos, R = poses(reads.t_s)
    col = reads.antenna.astype(int) - 1
    idx = np.arange(len(reads))
    np.testing.assert_allclose(table.antenna_pos_m, pos[idx, col])
    np.testing.assert_allclose(table.boresight, R[idx, col, :, 2])
    np.testing.assert_array_equal(table.phase_rad, reads.phase_rad)


def test_tags_enter_and_leave_the_field_as_the_antenna_passes():
    tags = [("a", [0.0, 1.0, 1.0], [1.0, 0.0, 0.0]), ("b", [30.0, 1.0, 1.0], [1.0, 0.0, 0.0])]
    world = make_world(tags=tags, n_antennas=1)
    R = frame_from_axes([1, 0, 0], [0, 1, 0])

    def poses(t_s):
        t = np.asarray(t_s, float)
        pos = np.stack([-30.0 + 2.0 * t, np.zeros_like(t), np.ones_like(t)], axis=1)[:, None]
        return pos, np.broadcast_to(R, (t.size, 1, 3, 3)).copy()

    reader = Reader(world, ReaderConfig(), np.random.default_rng(0))
    reads = reader.advance(40.0, poses)
    # Patch beam x the tag dipole's null along the path: a field of about ±1.2 m along x.
    for tag, x_tag in (("a", 0.0), ("b", 30.0)):
        x = poses(reads.t_s[reads.tag == tag])[0][:, 0, 0]
        assert x.size > 100
        assert np.min(x - x_tag) < -0.5 and np.max(x - x_tag) > 0.5  # read on both sides
        d = np.hypot(x - x_tag, 1.0)
        assert d.max() < 2.0 and d.min() < 1.05  # read only while within range


def _two_ports_facing_one_tag(distance_m: float = 2.0):
    """One tag in free space and two antennas at the same spot facing it (static)."""
    world = make_world(tags=[("a", [0.0, distance_m, 1.0], [1.0, 0.0, 0.0])], n_antennas=2)
    R = frame_from_axes([1, 0, 0], [0, 1, 0])
    return world, static_poses(np.array([[0.0, 0.0, 1.0]] * 2), np.stack([R, R]))


def test_port_power_and_gain_shift_rssi_by_the_link_budget():
    # Same geometry on both ports: a port's gain difference enters the round trip twice, its
    # power difference once (noise-free, unquantised RSSI).
    world, poses = _two_ports_facing_one_tag()
    quiet = dict(rssi_noise_std_db=0.0, rssi_step_db=0.0)
    cfg = ReaderConfig(**quiet, ports=[{"antenna": "2", "gain_dbic": 8.5, "tx_power_dbm": 27.0}])
    reads = Reader(world, cfg, np.random.default_rng(3)).advance(4.0, poses)
    r1, r2 = reads.rssi_dbm[reads.antenna == "1"], reads.rssi_dbm[reads.antenna == "2"]
    assert r1.size > 100 and r2.size > 100
    assert np.ptp(r1) < 1e-9 and np.ptp(r2) < 1e-9
    assert r2[0] - r1[0] == pytest.approx(2 * (8.5 - 6.0) + (27.0 - 30.0), abs=1e-9)
    # Forward link: a tag 5 m away is powered by 30 dBm but not by 20 dBm on the same patch
    world5, poses5 = _two_ports_facing_one_tag(5.0)
    cfg5 = ReaderConfig(**quiet, ports=[{"antenna": "2", "tx_power_dbm": 20.0}])
    far = Reader(world5, cfg5, np.random.default_rng(3)).advance(4.0, poses5)
    assert (far.antenna == "1").sum() > 100 and not np.any(far.antenna == "2")


def test_port_dwells_set_the_multiplexing_schedule():
    world, poses = _two_ports_facing_one_tag()
    cfg = ReaderConfig(port_switch="dwell",
                       ports=[{"antenna": "1", "dwell_s": 0.1}, {"antenna": "2", "dwell_s": 0.3}])
    rd = Reader(world, cfg, np.random.default_rng(4))
    reads = rd.advance(8.0, poses)
    assert rd.cycle_s == pytest.approx(0.4)
    phase = np.mod(reads.t_s, 0.4)
    # a read is stamped at its slot's end: a slot (< 5 ms) opened before a switch may end
    # after it
    assert np.all(phase[reads.antenna == "1"] < 0.1 + 0.005)
    p2 = phase[reads.antenna == "2"]
    assert np.all((p2 > 0.1) | (p2 < 0.005))
    share = np.mean(reads.antenna == "2")
    assert 0.70 < share < 0.80  # 3/4 of the time on port 2


def test_ports_must_name_each_antenna_once():
    with pytest.raises(ValidationError, match="more than once"):
        ReaderConfig(ports=[{"antenna": "1"}, {"antenna": "1", "dwell_s": 1.0}])
