"""The LLRP session (reader state machine) in process: tables, reads, triggers, settings,
errors. No sockets here (see test_server.py)."""

from __future__ import annotations

import struct
from collections import Counter

import numpy as np
import pytest

from scenarios.reader import ETSI_CHANNELS_HZ
from sim.llrp import codec
from sim.llrp.client import rospec
from sim.llrp.codec import VENDOR_IMPINJ, Impinj, Msg, P, Param, Status, custom, tlv
from sim.llrp.run import PHASE_LEVELS, RouteRun
from sim.llrp.session import MAX_TAGS_PER_MESSAGE, Session
from sim.llrp.spec import parse_status
from tests.sim.llrp.helpers import (
    as_arrays,
    decode_all,
    direct_reads,
    frame,
    model_of,
    reads_of,
    run_session,
    status_code,
)


@pytest.fixture(scope="module")
def model():
    return model_of(12.0)


def _one(s: Session, data: bytes):
    out = decode_all(s.receive(data))
    assert len(out) == 1, out
    return out[0]


def _table(m, *path):
    p = m
    for t in path:
        p = p.find(t)
        assert p is not None, t
    return p


def test_greeting_is_a_successful_connection_attempt(model):
    (m,) = decode_all(Session(model).greeting())
    assert m.type == Msg.READER_EVENT_NOTIFICATION
    ev = _table(m, P.ReaderEventNotificationData, P.ConnectionAttemptEvent)
    assert struct.unpack("!H", ev.fields) == (0,)


def test_capabilities_carry_the_scenarios_tables(model):
    s = Session(model)
    m = _one(s, frame(Msg.GET_READER_CAPABILITIES, b"\x00"))
    assert m.type == Msg.GET_READER_CAPABILITIES_RESPONSE and status_code(m) == 0
    gdc = _table(m, P.GeneralDeviceCapabilities)
    n_ant, flags = struct.unpack_from("!HH", gdc.fields)
    assert n_ant == len(model.antenna_ids) == 4 and flags & 0x4000  # UTC clock
    assert len(gdc.find_all(P.PerAntennaAirProtocol)) == 4
    band = _table(m, P.RegulatoryCapabilities, P.UHFBandCapabilities)
    powers = [struct.unpack("!Hh", p.fields) for p in band.find_all(P.TransmitPowerLevelTableEntry)]
    assert [i for i, _ in powers] == list(range(1, len(powers) + 1))
    assert powers[0][1] == 1000 and powers[-1][1] == round(model.cfg0.tx_power_dbm * 100)
    assert np.all(np.diff([v for _, v in powers]) == 25)
    info = _table(band, P.FrequencyInformation)
    assert info.fields == b"\x00"  # one ETSI channel: not hopping
    fixed = _table(info, P.FixedFrequencyTable)
    n = struct.unpack_from("!H", fixed.fields)[0]
    khz = struct.unpack_from(f"!{n}I", fixed.fields, 2)
    assert [k * 1000 for k in khz] == list(model.cfg0.channels_hz) == [ETSI_CHANNELS_HZ[1]]
    modes = _table(band, P.UHFC1G2RFModeTable).find_all(P.UHFC1G2RFModeTableEntry)
    mid, dr, mod, _, _, bdr, pie, tmin, tmax, _ = struct.unpack("!IBBBBIIIII", modes[0].fields)
    g = model.cfg0.gen2
    assert mid == 0 and dr == 0x80 and mod == {1: 0, 2: 1, 4: 2, 8: 3}[g.miller_m]
    assert bdr == round(g.blf_hz / g.miller_m) and tmin == tmax == round(g.tari_s * 1e9)
    assert pie == round(g.data1_tari * 1000)
    assert m.find(P.LLRPCapabilities) and m.find(P.C1G2LLRPCapabilities)
    only = _one(s, frame(Msg.GET_READER_CAPABILITIES, b"\x03"))
    assert [p.type for p in only.params] == [P.LLRPStatus, P.RegulatoryCapabilities]


def test_fcc_capabilities_list_the_readers_hop_sequence():
    md = model_of(3.0, reader__region="fcc", reader__hop_dwell_s=0.2)
    m = _one(Session(md), frame(Msg.GET_READER_CAPABILITIES, b"\x00"))
    info = _table(m, P.RegulatoryCapabilities, P.UHFBandCapabilities, P.FrequencyInformation)
    assert info.fields == b"\x80"
    hop = _table(info, P.FrequencyHopTable)
    tid, _, n = struct.unpack_from("!BBH", hop.fields)
    khz = np.array(struct.unpack_from(f"!{n}I", hop.fields, 4))
    rd = md.new_reader(md.cfg0)
    assert tid == 1 and n == 50
    np.testing.assert_array_equal(khz * 1000.0, rd.plan_hz[rd.hop_order])
    assert len(set(khz.tolist())) == 50 and not np.all(np.diff(khz) > 0)  # hop order, not sorted


def test_etsi_reader_cycling_channels_advertises_a_hop_table():
    md = model_of(3.0, reader__etsi_channels=[2, 0, 3])
    m = _one(Session(md), frame(Msg.GET_READER_CAPABILITIES, b"\x03"))
    reg = _table(m, P.RegulatoryCapabilities)
    assert struct.unpack_from("!HH", reg.fields) == (0, 2)  # ETSI 302-208
    info = _table(reg, P.UHFBandCapabilities, P.FrequencyInformation)
    hop = _table(info, P.FrequencyHopTable)
    tid, _, n = struct.unpack_from("!BBH", hop.fields)
    khz = struct.unpack_from(f"!{n}I", hop.fields, 4)
    assert info.fields == b"\x80" and [k * 1000 for k in khz] == [ETSI_CHANNELS_HZ[i]
                                                                  for i in (2, 0, 3)]


def test_reports_carry_the_direct_readers_reads_exactly(model):
    # the scenario's own settings (no C1G2 parameters): the reads are those of a reader
    # advanced straight to the end, whatever the steps of simulated time
    s = Session(model)
    sent = run_session(s, rospec(1, report_trigger=1, report_n=37),
                       steps_s=[0.013, 2.5, 0.001, 0.3, 4.0])
    got = as_arrays(model, reads_of(sent))
    raw = direct_reads(model)
    assert len(raw) > 700 and len(got["t_us"]) == len(raw)
    np.testing.assert_array_equal(got["t_us"], np.round(raw.t_s * 1e6).astype(np.int64))
    np.testing.assert_array_equal(got["tag"], raw.tag)
    np.testing.assert_array_equal(got["antenna"], raw.antenna)
    table_hz = np.asarray(model.freq_table_khz) * 1000.0
    np.testing.assert_array_equal(table_hz[got["channel_index"] - 1], raw.freq_hz)
    # 12-bit phase: the LLRP units give the reader's phase back bit for bit
    np.testing.assert_array_equal(got["phase_units"] * (2 * np.pi / PHASE_LEVELS),
                                  raw.phase_rad)
    np.testing.assert_array_equal(got["rssi_cdbm"], np.round(raw.rssi_dbm * 100))
    assert s.n_tags_sent == len(raw) == s.run.n_logged
    # N = 37 per report, the rest at the end of the AISpec
    sizes = [len(reads_of([m])) for m in sent if m.type == Msg.RO_ACCESS_REPORT]
    assert all(k == 37 for k in sizes[:-1]) and 0 < sizes[-1] <= 37


def test_doppler_is_the_phase_rate_of_a_moving_antenna():
    # noise-free phase, no reflections, a fast robot: the reported Doppler (1/16 Hz) is
    # -(dφ/dt) / 2π of the same tag on the same antenna and channel
    md = model_of(6.0, robot__speed_mps=0.4, reader__phase_noise_std_rad=0.0,
                  reader__rx_noise_floor_dbm=None, reader__channel__reflections=False,
                  reader__channel__scatterer_density_m3=0.0, reader__phase_bits=24,
                  reader__channel__tag_coupling_radius_m=0.0,
                  robot__calibration__phase_centre_depth_m=0.0)
    raw = direct_reads(md)
    sent = run_session(Session(md), rospec(1, report_trigger=2, report_n=500))
    got = as_arrays(md, reads_of(sent))
    t = got["t_us"] * 1e-6
    ratios = []
    for key in set(zip(got["tag"].tolist(), got["antenna"].tolist())):
        k = np.flatnonzero((got["tag"] == key[0]) & (got["antenna"] == key[1]))
        if k.size < 2:
            continue
        dt = np.diff(t[k])
        dphi = np.angle(np.exp(1j * np.diff(raw.phase_rad[k])))
        ok = (dt > 0.002) & (dt < 0.08)  # under 0.2 cycle at the top Doppler (2.3 Hz)
        fd = got["doppler_16hz"][k][1:][ok] / 16.0
        rate = -dphi[ok] / dt[ok] / (2 * np.pi)
        big = np.abs(rate) > 1.0
        ratios += (fd[big] / rate[big]).tolist()
    assert len(ratios) > 50
    assert abs(np.median(ratios) - 1.0) < 0.05


def test_report_triggers_none_get_report_and_time(model):
    s = Session(model)
    sent = run_session(s, rospec(1, report_trigger=0, report_n=0))
    assert not reads_of(sent)  # trigger None: nothing until asked
    got = decode_all(s.receive(frame(Msg.GET_REPORT, msg_id=99)))
    n = len(direct_reads(model))
    assert len(reads_of(got)) == n and got[0].msg_id == 99
    assert len(got) == -(-n // MAX_TAGS_PER_MESSAGE)  # split into messages of <= 1000
    empty = decode_all(s.receive(frame(Msg.GET_REPORT)))
    assert len(empty) == 1 and empty[0].type == Msg.RO_ACCESS_REPORT and not empty[0].params
    # every 2000 ms of simulated time (trigger 6)
    s2 = Session(model)
    sent = run_session(s2, rospec(1, report_trigger=6, report_n=2000))
    reports = [reads_of([m]) for m in sent if m.type == Msg.RO_ACCESS_REPORT]
    spans = [(r[0]["first_seen_us"], r[-1]["first_seen_us"]) for r in reports if r]
    assert len(spans) >= 5
    for k, (a, b) in enumerate(spans[:-1]):
        assert b < (k + 1) * 2_000_000 + 1 and a >= k * 2_000_000 - 1


def test_duration_stop_events_and_restart(model):
    s = Session(model)
    decode_all(s.receive(frame(Msg.SET_READER_CONFIG, b"\x00", (tlv(
        P.ReaderEventNotificationSpec, subs=[tlv(P.EventNotificationState, "!HB", 2, 0x80),
                                             tlv(P.EventNotificationState, "!HB", 6, 0x80)]),))))
    spec = rospec(5, report_trigger=2, report_n=0, stop_ms=3000, start_type=0)
    assert status_code(_one(s, frame(Msg.ADD_ROSPEC, params=(spec,)))) == 0
    assert status_code(_one(s, frame(Msg.ENABLE_ROSPEC, struct.pack("!I", 5)))) == 0
    assert not s.clock_started  # Null start trigger: waits for START_ROSPEC
    first = decode_all(s.receive(frame(Msg.START_ROSPEC, struct.pack("!I", 5))))
    assert status_code(first[0]) == 0 and first[1].type == Msg.READER_EVENT_NOTIFICATION
    out = decode_all(s.advance(10.0))
    kinds = [m.type for m in out]
    reads = reads_of(out)
    assert reads and max(r["first_seen_us"] for r in reads) < 3_000_000
    ev = [m.find(P.ReaderEventNotificationData) for m in out
          if m.type == Msg.READER_EVENT_NOTIFICATION]
    assert ev[0].find(P.AISpecEvent) is not None and ev[1].find(P.ROSpecEvent) is not None
    assert struct.unpack_from("!Q", ev[1].find(P.UTCTimestamp).fields) == (3_000_000,)
    # trigger 2 (end of ROSpec): the AISpec's end event, the report, the ROSpec's end event
    assert kinds == [Msg.READER_EVENT_NOTIFICATION, Msg.RO_ACCESS_REPORT,
                     Msg.READER_EVENT_NOTIFICATION]
    # idle since: no ROSpec active, speed > 0 keeps the clock running
    assert s.t_s == pytest.approx(10.0) and s.active is None
    again = decode_all(s.receive(frame(Msg.START_ROSPEC, struct.pack("!I", 5))))
    out = decode_all(s.advance(12.0))
    t2 = [r["first_seen_us"] for r in reads_of(again + out)]
    assert t2 and min(t2) >= 10_000_000
    rs = _one(s, frame(Msg.GET_ROSPECS))
    assert [struct.unpack_from("!IBB", p.fields)[2] for p in rs.find_all(P.ROSpec)] == [1]


def test_tag_observation_trigger_ends_the_aispec_at_the_nth_read(model):
    s = Session(model)
    spec = rospec(2, report_trigger=1, report_n=0)
    ai = spec.find(P.AISpec)
    obs = tlv(P.AISpecStopTrigger, "!BI", 3, 0,
              subs=[tlv(P.TagObservationTrigger, "!BBHHHI", 0, 0, 25, 0, 0, 0)])
    ai2 = Param(P.AISpec, ai.fields, (obs, *ai.subs[1:]))
    spec2 = Param(P.ROSpec, spec.fields, tuple(ai2 if p.type == P.AISpec else p
                                               for p in spec.subs))
    sent = run_session(s, spec2)
    assert len(reads_of(sent)) == 25 and s.active is None
    raw = direct_reads(model)
    got = as_arrays(model, reads_of(sent))
    np.testing.assert_array_equal(got["tag"], raw.tag[:25])


def test_client_settings_reach_the_simulated_reader(model):
    s = Session(model)
    spec = rospec(3, antennas=(2, 3), session=1, tag_population=100, search_mode=1,
                  mode_index=1)
    assert status_code(_one(s, frame(Msg.ADD_ROSPEC, params=(spec,)))) == 0
    decode_all(s.receive(frame(Msg.ENABLE_ROSPEC, struct.pack("!I", 3))))
    reads = reads_of(decode_all(s.advance(12.0)))
    cfg = s.run.cfg
    assert cfg.gen2.session == "S1" and cfg.gen2.target == "A" and cfg.gen2.q_initial == 7
    m1 = model.modes[1]
    assert (cfg.gen2.miller_m, cfg.gen2.blf_hz, cfg.gen2.tari_s) == \
        (m1.miller_m, m1.blf_hz, m1.tari_s)
    assert cfg.antenna_sequence == ("2", "3")
    assert reads and {r["antenna"] for r in reads} == {2, 3}
    # S1 with single target A: a tag answers once per flag persistence (2 s) at most
    t = {}
    for r in reads:
        t.setdefault((r["epc"], r["antenna"]), []).append(r["first_seen_us"])
    gaps = [b - a for v in t.values() for a, b in zip(v, v[1:])]
    assert gaps and min(gaps) >= 0.25e6
    # power and ETSI channels through an RFTransmitter / Impinj channel list
    md4 = model_of(3.0, reader__etsi_channels=[0, 1, 2, 3])
    s2 = Session(md4)
    acfg = tlv(P.AntennaConfiguration, "!H", 0, subs=[
        tlv(P.RFTransmitter, "!HHH", 0, 3, 5),
        tlv(P.C1G2InventoryCommand, "!B", 0, subs=[
            custom(VENDOR_IMPINJ, Impinj.FixedFrequencyList, "!HHHHH", 2, 0, 2, 1, 4)])])
    base = rospec(4)
    ai = base.find(P.AISpec)
    ips = tlv(P.InventoryParameterSpec, "!HB", 1, 1, subs=[acfg])
    spec = Param(P.ROSpec, base.fields, tuple(
        Param(P.AISpec, ai.fields, (ai.subs[0], ips)) if p.type == P.AISpec else p
        for p in base.subs))
    assert status_code(_one(s2, frame(Msg.ADD_ROSPEC, params=(spec,)))) == 0
    decode_all(s2.receive(frame(Msg.ENABLE_ROSPEC, struct.pack("!I", 4))))
    decode_all(s2.advance(1.0))
    assert s2.run.cfg.tx_power_dbm == md4.power_table_dbm[4]
    assert s2.run.cfg.etsi_channels == (0, 3)  # the RFTransmitter's ChannelIndex: ignored
    # one fixed ETSI channel: ChannelIndex 1 is it, 2 does not exist
    bad = Session(model)
    acfg2 = tlv(P.AntennaConfiguration, "!H", 0, subs=[tlv(P.RFTransmitter, "!HHH", 0, 2, 0)])
    ips2 = tlv(P.InventoryParameterSpec, "!HB", 1, 1, subs=[acfg2])
    spec2 = Param(P.ROSpec, base.fields, tuple(
        Param(P.AISpec, ai.fields, (ai.subs[0], ips2)) if p.type == P.AISpec else p
        for p in base.subs))
    code, text = parse_status(_one(bad, frame(Msg.ADD_ROSPEC, params=(spec2,))).find(
        P.LLRPStatus))
    assert code != 0 and "channel indices [2]" in text


@pytest.mark.parametrize("session", [2, 3])
def test_sessions_2_and_3_reach_the_reader_and_hold_flags_while_powered(model, session):
    # S2/S3 with single target A: a flag holds while the tag is powered and through the
    # antenna switches (unpowered < 2 s): a tag answers again only after more than the
    # persistence (5 s) without power; in S0 it answers after every antenna switch
    s = Session(model)
    got = Counter(r["epc"] for r in reads_of(run_session(s, rospec(5, session=session,
                                                                   search_mode=1))))
    assert s.run.cfg.gen2.session == f"S{session}" and s.run.cfg.gen2.target == "A"
    persist = model.cfg0.gen2.s23_persistence_s
    assert got and max(got.values()) <= 1 + model.duration_s / persist
    s0 = Counter(r["epc"] for r in reads_of(run_session(Session(model), rospec(5, session=0,
                                                                               search_mode=1))))
    assert max(s0.values()) >= 10 and sum(s0.values()) > 3 * sum(got.values())
    # no search mode (sllurp's default): the scenario's dual target, tags keep answering
    s = Session(model)
    dual = Counter(r["epc"] for r in reads_of(run_session(s, rospec(5, session=session))))
    assert s.run.cfg.gen2.target == model.cfg0.gen2.target == "AB"
    assert max(dual.values()) >= 10 and sum(dual.values()) > 3 * sum(got.values())


@pytest.mark.parametrize("change, words", [
    (dict(search_mode=3), "InventorySearchMode 3"),
    (dict(mode_index=99), "ModeIndex 99"),
    (dict(antennas=(9,)), "antenna IDs [9]"),
])
def test_settings_the_reader_cannot_do_are_refused(model, change, words):
    s = Session(model)
    m = _one(s, frame(Msg.ADD_ROSPEC, params=(rospec(1, **change),)))
    assert m.type == Msg.ADD_ROSPEC_RESPONSE and m.msg_id == 7
    code, text = parse_status(m.find(P.LLRPStatus))
    assert code != 0 and words in text, text
    assert not s.rospecs


def _with(spec: Param, path: tuple[int, ...], new: Param) -> Param:
    """spec with the sub-parameter at a type path replaced."""
    if not path:
        return new
    head, rest = path[0], path[1:]
    return Param(spec.type, spec.fields, tuple(_with(p, rest, new) if p.type == head else p
                                               for p in spec.subs), spec.vendor, spec.subtype)


@pytest.mark.parametrize("mutate, words", [
    (lambda sp: Param(P.ROSpec, struct.pack("!IBB", 1, 3, 0), sp.subs), "Priority 3"),
    (lambda sp: Param(P.ROSpec, struct.pack("!IBB", 0, 0, 0), sp.subs), "ROSpecID 0"),
    (lambda sp: _with(sp, (P.ROBoundarySpec, P.ROSpecStartTrigger),
                      tlv(P.ROSpecStartTrigger, "!B", 3)), "GPI"),
    (lambda sp: Param(P.ROSpec, sp.fields, tuple(p for p in sp.subs if p.type != P.AISpec)),
     "no AISpec"),
    (lambda sp: _with(sp, (P.AISpec, P.InventoryParameterSpec), tlv(
        P.InventoryParameterSpec, "!HB", 1, 1, subs=[tlv(P.AntennaConfiguration, "!H", 0, subs=[
            tlv(P.C1G2InventoryCommand, "!B", 0, subs=[tlv(P.C1G2Filter, "!B", 0)])])])),
     "Select filters"),
    (lambda sp: _with(sp, (P.AISpec, P.InventoryParameterSpec),
                      tlv(P.InventoryParameterSpec, "!HB", 1, 2)), "ProtocolID 2"),
])
def test_rospecs_the_reader_cannot_run_are_refused(model, mutate, words):
    s = Session(model)
    m = _one(s, frame(Msg.ADD_ROSPEC, params=(mutate(rospec(1)),)))
    code, text = parse_status(m.find(P.LLRPStatus))
    assert code != 0 and words in text, text


def test_access_specs_are_refused_but_deleting_none_succeeds(model):
    s = Session(model)
    spec = tlv(P.AccessSpec, "!IHBBI", 1, 0, 1, 0, 0)
    m = _one(s, frame(Msg.ADD_ACCESSSPEC, params=(spec,)))
    assert m.type == Msg.ADD_ACCESSSPEC_RESPONSE and status_code(m) == Status.M_OverflowParameter
    assert status_code(_one(s, frame(Msg.DELETE_ACCESSSPEC, b"\0\0\0\0"))) == 0
    assert status_code(_one(s, frame(Msg.DELETE_ACCESSSPEC, b"\0\0\0\5"))) != 0


def test_set_reader_config_get_reader_config_and_factory_reset(model):
    s = Session(model)
    keep = tlv(P.KeepaliveSpec, "!BI", 1, 1500)
    rep = tlv(P.ROReportSpec, "!BH", 2, 7, subs=[tlv(P.TagReportContentSelector, "!H", 0x1000)])
    ev = tlv(P.ReaderEventNotificationSpec, subs=[tlv(P.EventNotificationState, "!HB", 2, 0x80)])
    assert status_code(_one(s, frame(Msg.SET_READER_CONFIG, b"\x00", (keep, rep, ev)))) == 0
    assert s.keepalive_interval_s == 1.5 and s.default_report.n == 7 and s.events[2]
    assert status_code(_one(s, frame(Msg.ADD_ROSPEC, params=(rospec(1),)))) == 0
    cfg = _one(s, frame(Msg.GET_READER_CONFIG, struct.pack("!HBHH", 0, 0, 0, 0)))
    assert struct.unpack("!BI", cfg.find(P.KeepaliveSpec).fields) == (1, 1500)
    assert struct.unpack_from("!BH", cfg.find(P.ROReportSpec).fields) == (2, 7)
    assert len(cfg.find_all(P.AntennaConfiguration)) == 4
    state0 = cfg.find(P.LLRPConfigurationStateValue).fields
    one = _one(s, frame(Msg.GET_READER_CONFIG, struct.pack("!HBHH", 3, 3, 0, 0)))
    ac = one.find_all(P.AntennaConfiguration)
    assert len(ac) == 1 and struct.unpack("!H", ac[0].fields) == (3,)
    tx = struct.unpack("!HHH", ac[0].find(P.RFTransmitter).fields)
    assert tx[2] == len(model.power_table_dbm)  # the scenario's power is the table's top
    # a message with one bad parameter changes nothing
    bad = _one(s, frame(Msg.SET_READER_CONFIG, b"\x00", (tlv(P.KeepaliveSpec, "!BI", 1, 99),
                                                          tlv(P.GPOWriteData, "!HB", 1, 0))))
    assert status_code(bad) != 0 and s.keepalive_interval_s == 1.5
    assert status_code(_one(s, frame(Msg.SET_READER_CONFIG, b"\x80"))) == 0
    assert s.keepalive_interval_s is None and not s.rospecs and not s.events[2]
    cfg2 = _one(s, frame(Msg.GET_READER_CONFIG, struct.pack("!HBHH", 0, 0, 0, 0)))
    assert cfg2.find(P.LLRPConfigurationStateValue).fields != state0
    assert status_code(_one(s, frame(Msg.SET_READER_CONFIG, b"\x01"))) != 0  # reserved bits


def test_version_negotiation(model):
    s = Session(model)
    m = _one(s, frame(Msg.GET_SUPPORTED_VERSION, version=2))
    assert m.version == 2 and m.fields == bytes((1, 2)) and status_code(m) == 0
    assert status_code(_one(s, frame(Msg.SET_PROTOCOL_VERSION, b"\x05", version=2))) == \
        Status.M_UnsupportedVersion
    assert status_code(_one(s, frame(Msg.SET_PROTOCOL_VERSION, b"\x02", version=2))) == 0
    assert status_code(_one(s, frame(Msg.SET_PROTOCOL_VERSION, b"\x02", version=2))) == \
        Status.M_UnexpectedMessage
    r = _one(s, frame(Msg.GET_SUPPORTED_VERSION, version=2))
    assert r.fields == bytes((2, 2))


@pytest.mark.parametrize("data, code", [
    (frame(999), Status.M_UnsupportedMessage),
    (frame(Msg.RO_ACCESS_REPORT), Status.M_UnsupportedMessage),
    (frame(Msg.KEEPALIVE, version=5), Status.M_UnsupportedVersion),
    (frame(Msg.GET_READER_CAPABILITIES, b"\x00", version=0), Status.M_UnsupportedVersion),
    (codec.encode_message(codec.Message(1023, 7, b"", (), 1, 12345, 9)),
     Status.M_UnsupportedMessage),
    (b"\xe4\x0b" + frame(11)[2:], Status.M_FieldError),  # reserved header bits
])
def test_unsupported_messages_get_an_error_message(model, data, code):
    m = _one(Session(model), data)
    assert m.type == Msg.ERROR_MESSAGE and m.msg_id == 7 and status_code(m) == code
    if code == Status.M_UnsupportedVersion:
        assert m.version == codec.decode_header(data).version
        assert not m.find(P.LLRPStatus).subs  # no FieldError / ParameterError


def test_malformed_bodies_get_their_response_with_an_error(model):
    s = Session(model)
    m = _one(s, b"\xe4\x01" + frame(1, b"\x00")[2:])  # reserved header bits
    assert m.type == Msg.GET_READER_CAPABILITIES_RESPONSE
    assert status_code(m) == Status.M_FieldError
    good = codec.encode_param(rospec(1))
    cut = good[:4] + good[4:-3]  # a parameter shorter than its length field says
    cut = struct.pack("!HH", P.ROSpec, len(cut) + 3) + cut[4:]
    m = _one(s, frame(Msg.ADD_ROSPEC))  # no ROSpec at all
    assert m.type == Msg.ADD_ROSPEC_RESPONSE and status_code(m) == Status.M_MissingParameter
    data = frame(Msg.ADD_ROSPEC)
    data = data[:2] + struct.pack("!I", 10 + len(cut)) + data[6:] + cut
    m = _one(s, data)
    assert m.type == Msg.ADD_ROSPEC_RESPONSE and status_code(m) == Status.M_ParameterError
    short = frame(Msg.START_ROSPEC, b"\x00\x01")
    assert status_code(_one(s, short)) == Status.M_FieldError
    assert s.receive(frame(Msg.ERROR_MESSAGE)) == []  # never answered


def test_periodic_start_trigger(model):
    s = Session(model)
    spec = _with(rospec(1, stop_ms=1000, report_trigger=2, report_n=0),
                 (P.ROBoundarySpec, P.ROSpecStartTrigger),
                 tlv(P.ROSpecStartTrigger, "!B", 2,
                     subs=[tlv(P.PeriodicTriggerValue, "!II", 500, 3000)]))
    sent = run_session(s, spec)
    t = np.array([r["first_seen_us"] for r in reads_of(sent)]) * 1e-6
    assert t.size > 50
    phase = np.mod(t - 0.5, 3.0)
    assert np.all(phase < 1.0 + 1e-6)  # reads only in [0.5 + 3k, 1.5 + 3k)
    assert len(set(np.floor((t - 0.5) / 3.0).astype(int).tolist())) == 4


def test_hopping_events_announce_the_channels_of_the_reads():
    md = model_of(2.0, reader__region="fcc", reader__hop_dwell_s=0.2)
    s = Session(md)
    decode_all(s.receive(frame(Msg.SET_READER_CONFIG, b"\x00", (tlv(
        P.ReaderEventNotificationSpec, subs=[tlv(P.EventNotificationState, "!HB", 0, 0x80)]),))))
    sent = run_session(s, rospec(1, report_trigger=1, report_n=1))
    hops = []
    for m in sent:
        d = m.find(P.ReaderEventNotificationData)
        if d is not None and d.find(P.HoppingEvent) is not None:
            t = struct.unpack("!Q", d.find(P.UTCTimestamp).fields)[0]
            hops.append((t, struct.unpack("!HH", d.find(P.HoppingEvent).fields)[1]))
    assert [t for t, _ in hops] == [k * 200_000 for k in range(1, 10)]
    reads = reads_of(sent)
    for (t0, ch), (t1, _) in zip(hops, hops[1:] + [(2_000_000, 0)]):
        inside = [r["channel_index"] for r in reads if t0 <= r["first_seen_us"] < t1 - 1]
        assert set(inside) <= {ch}


def test_run_ends_with_the_scenario_and_refuses_restart(model):
    s = Session(model)
    run_session(s, rospec(1))
    assert s.finished and s.t_s == pytest.approx(model.duration_s)
    m = _one(s, frame(Msg.START_ROSPEC, struct.pack("!I", 1)))
    code, text = parse_status(m.find(P.LLRPStatus))
    assert code != 0 and "ended" in text


def test_route_run_files_hold_a_pose_at_every_read(model, tmp_path):
    s = Session(model, RouteRun(model, tmp_path / "session-001"))
    sent = run_session(s, rospec(1))
    s.close()
    d = tmp_path / "session-001"
    assert sorted(p.name for p in d.iterdir()) == sorted(
        ["antennas.csv", "epcs.csv", "mounts.json", "poses.tum", "reads.csv", "scenario.toml"])
    rows = np.loadtxt(d / "poses.tum")
    assert np.all(np.diff(rows[:, 0]) > 0)
    labels = set(np.round(rows[:, 0] * 1e6).astype(np.int64).tolist())
    reads = reads_of(sent)
    assert {r["first_seen_us"] for r in reads} <= labels
    assert rows[-1, 0] == pytest.approx(model.duration_s, abs=0.021)
    pos, _ = model.trajectory.sample(np.array([reads[10]["first_seen_us"] * 1e-6]))
    k = np.flatnonzero(np.round(rows[:, 0] * 1e6) == reads[10]["first_seen_us"])[0]
    np.testing.assert_allclose(rows[k, 1:4], pos[0], atol=1e-7)  # 0.5 µs of motion
    assert len((d / "reads.csv").read_text().splitlines()) == len(reads) + 1


def test_per_port_power_and_gain_are_reported():
    # reader.ports: antenna 2 at 27.3 dBm through an 8 dBic patch; the others the reader's
    md = model_of(3.0, reader__ports=[{"antenna": "2", "tx_power_dbm": 27.3, "gain_dbic": 8.0}])
    s = Session(md)
    caps = _one(s, frame(Msg.GET_READER_CAPABILITIES, b"\x00"))
    band = _table(caps, P.RegulatoryCapabilities, P.UHFBandCapabilities)
    powers = [struct.unpack("!Hh", p.fields)[1]
              for p in band.find_all(P.TransmitPowerLevelTableEntry)]
    assert 2730 in powers and powers[-1] == 3000 and powers == sorted(powers)
    cfg = _one(s, frame(Msg.GET_READER_CONFIG, struct.pack("!HBHH", 0, 0, 0, 0)))
    gains = {struct.unpack("!BHh", p.fields)[1]: struct.unpack("!BHh", p.fields)[2]
             for p in cfg.find_all(P.AntennaProperties)}
    cable = md.cfg0.antenna.cable_loss_db
    assert gains == {1: round((6.0 - cable) * 100), 2: round((8.0 - cable) * 100),
                     3: round((6.0 - cable) * 100), 4: round((6.0 - cable) * 100)}
    tx = {struct.unpack("!H", a.fields)[0]:
          powers[struct.unpack("!HHH", a.find(P.RFTransmitter).fields)[2] - 1]
          for a in cfg.find_all(P.AntennaConfiguration)}
    assert tx == {1: 3000, 2: 2730, 3: 3000, 4: 3000}
    # a client's TransmitPower applies to every port, the one with its own power included
    from sim.llrp.spec import InventorySettings
    c = md.reader_config(InventorySettings(power_index=1), (0,))
    assert {c.port(a)[0] for a in md.antenna_ids} == {md.power_table_dbm[0]}
    assert c.port("2")[1] == 8.0  # its gain stays
