"""``python -m relock import``: each option's effect and the field-name dialects, through
``relock.cli.main`` on small files. Reads are exact LLRP phase units of a known geometry, so
every way of writing the same reads must give the same read table."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from relock import mounts as mounts_mod
from relock.channel_plans import ETSI_CHANNELS_HZ, FCC_CHANNELS_HZ
from relock.cli import main
from relock.importer import interpolate_pose
from relock.io import read_read_table
from relock.primitives import C0_M_S

EPOCH_S = 1_700_000_000  # a log clock in epoch time [s]
TAGS = {"E2801160600002040A1B0001": np.array([1.6, 1.3, 0.5]),
        "E2801160600002040A1B0002": np.array([2.2, 1.4, 1.6])}
UNIT_RAD = 2 * np.pi / 4096  # one LLRP phase unit


def _yaw_quat(yaw):
    z = np.zeros_like(yaw)
    return np.stack([np.cos(yaw / 2), z, z, np.sin(yaw / 2)], 1)


def _scene(n_poses=301, n_reads=480):
    """An S path of the base (30 s), two antennas of the testbed's mast, reads of two tags on
    the four ETSI channels: t_us, epc, antenna, channel, frequency_hz, phase units."""
    t = np.linspace(0.0, 30.0, n_poses)
    x = t / 10.0
    y = 0.4 * np.sin(2 * np.pi * x / 3.0)
    yaw = np.arctan2(np.gradient(y, x), 1.0)
    q = _yaw_quat(yaw)
    content = mounts_mod.build(["1:height=0.63,tilt=30", "2:height=1.07,tilt=15"])
    T = {k: np.asarray(v) for k, v in content["antennas"].items()}
    t_us = np.round(np.linspace(0.0, 29.9, n_reads) * 1e6).astype(np.int64)
    p, R = interpolate_pose(t, np.stack([x, y, 0 * x], 1), q, t_us * 1e-6)
    ant = np.where(np.arange(n_reads) % 2 == 0, "1", "2")
    epc = np.where(np.arange(n_reads) % 4 < 2, *TAGS)
    ch = 1 + (np.arange(n_reads) // 40) % 4
    f = np.array([ETSI_CHANNELS_HZ[c] for c in ch])
    a = np.stack([p[i] + R[i] @ T[ant[i]][:3, 3] for i in range(n_reads)])
    d = np.linalg.norm(a - np.stack([TAGS[e] for e in epc]), axis=1)
    units = np.round((4 * np.pi * f / C0_M_S * d + 0.9 * ch) / UNIT_RAD).astype(np.int64) % 4096
    return {"t": t, "pos": np.stack([x, y, 0 * x], 1), "q": q, "mounts": content,
            "t_us": t_us, "epc": epc, "ant": ant, "ch": ch, "f": f, "units": units}


@pytest.fixture(scope="module")
def scene():
    return _scene()


def _tum(path: Path, sc, t_shift_s=0.0, n=None):
    t, pos, q = sc["t"], sc["pos"], sc["q"]
    n = n or t.size
    with open(path, "w") as fh:
        fh.write("# t x y z qx qy qz qw\n")
        for i in range(n):
            fh.write(f"{float(t[i]) + t_shift_s!r} {float(pos[i, 0])!r} {float(pos[i, 1])!r} 0 0 0 "
                     f"{float(q[i, 3])!r} {float(q[i, 0])!r}\n")
    return path


def _csv(path: Path, header: list[str], rows: list[list[object]]):
    path.write_text(",".join(header) + "\n" + "".join(",".join(str(v) for v in r) + "\n"
                                                     for r in rows))
    return path


def _rad(units):
    return [repr(float(u * UNIT_RAD)) for u in units]


def _generic(sc, path: Path, t_us=None, phase=None):
    t_us = sc["t_us"] if t_us is None else t_us
    phase = _rad(sc["units"]) if phase is None else phase
    return _csv(path, ["EPC", "Antenna Port", "Timestamp_us", "Phase Angle", "frequency_hz"],
                [[e, a, int(t), p, repr(float(f))] for e, a, t, p, f in
                 zip(sc["epc"], sc["ant"], t_us, phase, sc["f"])])


@pytest.fixture
def files(tmp_path, scene):
    (tmp_path / "mounts.json").write_text(json.dumps(scene["mounts"]))
    _tum(tmp_path / "base.tum", scene)
    return tmp_path


def _import(files: Path, log: Path, *extra: str, traj="base.tum", out="reads.csv"):
    rc = main(["import", str(log), "--trajectory", str(files / traj), "--mounts",
               str(files / "mounts.json"), "--out", str(files / out), *extra])
    return rc, files / out


def _one_line(capsys, *needles):
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("relock: "), err
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def _assert_same(a, b, atol_phase=0.0):
    np.testing.assert_array_equal(a.tag, b.tag)
    np.testing.assert_array_equal(a.antenna, b.antenna)
    np.testing.assert_array_equal(a.t_s, b.t_s)
    np.testing.assert_array_equal(a.freq_hz, b.freq_hz)
    d = np.angle(np.exp(1j * (a.phase_rad - b.phase_rad)))
    assert np.abs(d).max() <= atol_phase
    np.testing.assert_array_equal(a.antenna_pos_m, b.antenna_pos_m)
    np.testing.assert_array_equal(a.boresight, b.boresight)


@pytest.fixture
def ref(files, scene, capsys):
    rc, out = _import(files, _generic(scene, files / "generic.csv"), out="ref.csv")
    assert rc == 0, capsys.readouterr().err
    capsys.readouterr()
    return read_read_table(out)


def test_reference_import_is_the_geometry(ref, scene):
    """The generic log's table: the reads' phases are 4πfd/λ of the tags plus the offsets."""
    assert len(ref) == scene["t_us"].size
    np.testing.assert_array_equal(ref.t_s, scene["t_us"] * 1e-6)
    d = np.linalg.norm(ref.antenna_pos_m - np.stack([TAGS[e] for e in ref.tag]), axis=1)
    model = (4 * np.pi * ref.freq_hz / C0_M_S * d + 0.9 * scene["ch"]) % (2 * np.pi)
    assert np.abs(np.angle(np.exp(1j * (ref.phase_rad - model)))).max() <= UNIT_RAD / 2 + 1e-9
    up = {"1": np.sin(np.deg2rad(30)), "2": np.sin(np.deg2rad(15))}
    np.testing.assert_allclose(ref.boresight[:, 2], [up[a] for a in ref.antenna], atol=1e-12)
    np.testing.assert_allclose(ref.antenna_pos_m[:, 2], np.where(ref.antenna == "1", 0.63, 1.07),
                               atol=1e-12)


# ----------------------------------------------------------------------- dialects

def _octane(sc, path):
    """Octane SDK property names; FirstSeenTime/LastSeenTime in µs, frequency in MHz, the EPC
    as its Epc.ToString() (hex in groups of four)."""
    return _csv(path, ["Epc", "AntennaPortNumber", "ChannelInMhz", "FirstSeenTime",
                       "LastSeenTime", "PeakRssiInDbm", "TagSeenCount", "PhaseAngleInRadians",
                       "RfDopplerFrequency"],
                [[" ".join(e[k:k + 4] for k in range(0, len(e), 4)), a, repr(float(f) / 1e6),
                  int(t), int(t), -61.5, 1, p, 0.0] for e, a, f, t, p in
                 zip(sc["epc"], sc["ant"], sc["f"], sc["t_us"], _rad(sc["units"]))])


def _sllurp(sc, path):
    """sllurp's tag-report keys as a csv.DictWriter writes them: EPC-96 bytes as b'...',
    ChannelIndex (1-based), ImpinjRFPhaseAngle in 1/4096 turn, ImpinjPeakRSSI in 1/100 dBm."""
    return _csv(path, ["EPC-96", "AntennaID", "PeakRSSI", "ChannelIndex",
                       "FirstSeenTimestampUTC", "TagSeenCount", "ImpinjRFPhaseAngle",
                       "ImpinjPeakRSSI", "EPC"],
                [[f"b'{e}'", a, -62, c, int(t), 1, int(u), -6150, f"b'{e}'"]
                 for e, a, c, t, u in zip(sc["epc"], sc["ant"], sc["ch"], sc["t_us"],
                                          sc["units"])])


def _session(sc, path):
    """The testbed's LLRP session log (`sim/llrp/run.py`, `reads.csv`)."""
    return _csv(path, ["timestamp_us", "epc", "tag", "antenna_port", "channel_index",
                       "frequency_hz", "phase_units", "rssi_cdbm", "doppler_16hz"],
                [[int(t), e, f"tag{e[-2:]}", a, c, repr(float(f)), int(u), -6150, 3]
                 for t, e, a, c, f, u in zip(sc["t_us"], sc["epc"], sc["ant"], sc["ch"], sc["f"],
                                             sc["units"])])


@pytest.mark.parametrize("dialect,extra", [
    (_octane, ()),
    (_sllurp, ("--channel-plan", "etsi")),
    (_session, ()),
])
def test_dialects_give_the_same_read_table(files, scene, ref, capsys, dialect, extra):
    rc, out = _import(files, dialect(scene, files / "log.csv"), *extra)
    assert rc == 0, capsys.readouterr().err
    assert capsys.readouterr().err == ""
    _assert_same(read_read_table(out), ref)


def test_session_log_tag_names_by_map(files, scene, ref, capsys):
    """--map picks the session log's scenario tag names instead of its hex EPCs."""
    rc, out = _import(files, _session(scene, files / "log.csv"), "--map", "tag=tag")
    assert rc == 0, capsys.readouterr().err
    got = read_read_table(out)
    np.testing.assert_array_equal(got.tag, [f"tag{e[-2:]}" for e in ref.tag])
    np.testing.assert_array_equal(got.antenna_pos_m, ref.antenna_pos_m)


def test_map_reads_arbitrary_columns(files, scene, ref, capsys):
    deg = [repr(float(u * 360 / 4096)) for u in scene["units"]]
    log = _csv(files / "mine.csv", ["when [s]", "id", "reader antenna", "phi (deg)", "MHz",
                                    "Phase Angle"],
               [[repr(int(t) * 1e-6), e, a, p, repr(float(f) / 1e6), "junk"] for t, e, a, p, f in
                zip(scene["t_us"], scene["epc"], scene["ant"], deg, scene["f"])])
    rc, out = _import(files, log, "--map", "when [s]=time_s", "--map", "id=tag", "--map",
                      "reader antenna=antenna", "--map", "phi (deg)=phase_deg", "--map",
                      "MHz=frequency_mhz")
    assert rc == 0, capsys.readouterr().err
    got = read_read_table(out)
    np.testing.assert_allclose(got.t_s, ref.t_s, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(got.freq_hz, ref.freq_hz)
    assert np.abs(np.angle(np.exp(1j * (got.phase_rad - ref.phase_rad)))).max() < 1e-12
    np.testing.assert_allclose(got.antenna_pos_m, ref.antenna_pos_m, rtol=0, atol=1e-9)


@pytest.mark.parametrize("maps,needle", [
    (["id=tagg"], "unknown field; allowed: tag, antenna"),
    (["ID=tag"], "has no column 'ID' (did you mean 'id'?)"),
    (["nope=tag"], "has no column 'nope'; its columns: 'id', 'x'"),
    (["id=tag", "x=tag"], "already gives the tag"),
    (["id"], "allowed: COLUMN=FIELD"),
    (["id=tag", "id=antenna"], "mapped twice"),
])
def test_map_errors_are_one_line(files, capsys, maps, needle):
    log = _csv(files / "mine.csv", ["id", "x"], [["E1", "1"]])
    argv = [a for m in maps for a in ("--map", m)]
    rc, out = _import(files, log, *argv)
    assert rc == 2 and not out.exists()
    _one_line(capsys, needle)


# ----------------------------------------------------------------------- phase unit and sign

def test_phase_units_and_sign_give_the_same_read_table(files, scene, ref, capsys):
    u = scene["units"]
    cases = {
        "deg": (_generic(scene, files / "deg.csv", phase=[repr(float(k * 360 / 4096))
                                                          for k in u]), ("--phase-unit", "deg")),
        "llrp": (_generic(scene, files / "llrp.csv", phase=[str(int(k)) for k in u]),
                 ("--phase-unit", "llrp")),
        "rad -1": (_generic(scene, files / "neg.csv", phase=_rad((-u) % 4096)),
                   ("--phase-sign", "-1")),
        "llrp -1": (_generic(scene, files / "negl.csv", phase=[str(int(k)) for k in (-u) % 4096]),
                    ("--phase-unit", "llrp", "--phase-sign", "-1")),
    }
    for name, (log, extra) in cases.items():
        rc, out = _import(files, log, *extra, out=f"out_{name.replace(' ', '_')}.csv")
        assert rc == 0, (name, capsys.readouterr().err)
        _assert_same(read_read_table(out), ref, atol_phase=1e-12)
    # the sign matters: a -1 log read as +1 is the mirrored phase
    rc, out = _import(files, cases["rad -1"][0], out="wrong.csv")
    assert rc == 0
    d = np.angle(np.exp(1j * (read_read_table(out).phase_rad + ref.phase_rad)))
    assert np.abs(d).max() < 1e-12


def test_phase_unit_from_the_column_name(files, scene, capsys):
    """ImpinjRFPhaseAngle states LLRP units: read so by default, refused against rad."""
    log = _sllurp(scene, files / "log.csv")
    rc, out = _import(files, log, "--channel-plan", "etsi", "--phase-unit", "rad")
    assert rc == 2 and not out.exists()
    _one_line(capsys, "'ImpinjRFPhaseAngle' says llrp, but the phase unit is rad")
    rc, _ = _import(files, log, "--channel-plan", "etsi", "--phase-unit", "llrp")
    assert rc == 0


def test_radians_just_above_two_pi_warn_and_wrap(files, scene, ref, capsys):
    """A log printing 4 decimals writes 6.2832 for phases just below 2π: one warning line,
    the value wrapped; 7.0 rad is refused (degrees?)."""
    phase = _rad(scene["units"])
    k = int(np.argmax(scene["units"]))
    phase[k] = "6.2832"
    rc, out = _import(files, _generic(scene, files / "round.csv", phase=phase))
    assert rc == 0
    line = _one_line(capsys, "warning:", "beyond ±2π", "6.2832", f"line {k + 2}", "wrapped")
    assert "round.csv" in line
    got = read_read_table(out)
    assert 0 <= got.phase_rad[k] < 1e-4
    phase[k] = "7.0"
    rc, out = _import(files, _generic(scene, files / "bad.csv", phase=phase), out="bad_out.csv")
    assert rc == 2 and not out.exists()
    _one_line(capsys, f"line {k + 2}", "looks like degrees")


# ----------------------------------------------------------------------- channel plans

def test_channel_plans_give_the_right_frequencies(files, scene, capsys):
    log = _sllurp(scene, files / "log.csv")
    rc, out = _import(files, log, "--channel-plan", "etsi", out="etsi.csv")
    assert rc == 0
    got = read_read_table(out)
    np.testing.assert_array_equal(got.freq_hz, [{1: 865.7e6, 2: 866.3e6, 3: 866.9e6,
                                                 4: 867.5e6}[c] for c in scene["ch"]])
    rc, out = _import(files, log, "--channel-plan", "FCC", out="fcc.csv")
    assert rc == 0
    np.testing.assert_array_equal(read_read_table(out).freq_hz,
                                  902.75e6 + 0.5e6 * (scene["ch"] - 1))
    assert FCC_CHANNELS_HZ[50] == 927.25e6
    # a reader's own (hop-ordered) table
    table = {1: 910.25e6, 2: 903.25e6, 3: 926.75e6, 4: 915.75e6}
    plan = _csv(files / "plan.csv", ["index", "frequency_hz"], [[k, f] for k, f in table.items()])
    rc, out = _import(files, log, "--channel-plan", str(plan), out="own.csv")
    assert rc == 0
    np.testing.assert_array_equal(read_read_table(out).freq_hz, [table[c] for c in scene["ch"]])
    capsys.readouterr()
    # no plan for a log of channel indices: refused, naming the option
    rc, out = _import(files, log, out="none.csv")
    assert rc == 2 and not out.exists()
    _one_line(capsys, "'ChannelIndex' gives channel indices only", "--channel-plan etsi")


@pytest.mark.parametrize("rows,needle", [
    ([["1", "866.3"]], "looks like MHz"),
    ([["1", "866300000"], ["1", "866900000"]], "line 3: index 1 repeats line 2"),
    ([["1.5", "866300000"]], "index is 1.5; allowed: a whole number"),
    ([], "no channels"),
])
def test_channel_plan_file_errors_name_the_line(files, scene, capsys, rows, needle):
    plan = _csv(files / "plan.csv", ["index", "frequency_hz"], rows)
    rc, out = _import(files, _sllurp(scene, files / "log.csv"), "--channel-plan", str(plan))
    assert rc == 2 and not out.exists()
    _one_line(capsys, "plan.csv", needle)


def test_channel_index_outside_the_plan_gets_a_hint(files, scene, capsys):
    log = _csv(files / "log.csv", ["EPC", "AntennaID", "FirstSeenTimestampUTC",
                                   "ImpinjRFPhaseAngle", "ChannelIndex"],
               [[e, a, int(t), int(u), c - 1] for e, a, t, u, c in
                zip(scene["epc"], scene["ant"], scene["t_us"], scene["units"], scene["ch"])])
    rc, _ = _import(files, log, "--channel-plan", "etsi")
    assert rc == 2
    _one_line(capsys, "channel index 0 not in the channel plan", "0-based?")
    rc, _ = _import(files, log, "--channel-plan", "nowhere.csv")
    assert rc == 2
    _one_line(capsys, "--channel-plan 'nowhere.csv': neither a plan name nor a file")


# ----------------------------------------------------------------------- clocks

def test_epoch_log_against_tum_from_zero_is_aligned(files, scene, ref, capsys):
    """Octane/sllurp timestamps are epoch µs; a TUM from 0: the log's first read goes to the
    trajectory's start (here the truth: the first read is at t = 0), said in one line."""
    log = _generic(scene, files / "epoch.csv", t_us=scene["t_us"] + EPOCH_S * 10**6)
    rc, out = _import(files, log)
    assert rc == 0
    line = _one_line(capsys, "note:", "(epoch)", "(relative)", "aligned the log's first read",
                     f"--time-offset-s {-float(EPOCH_S)!r}")
    assert "epoch.csv" in line and "base.tum" in line
    got = read_read_table(out)
    np.testing.assert_allclose(got.t_s, ref.t_s, rtol=0, atol=1e-6)
    np.testing.assert_allclose(got.antenna_pos_m, ref.antenna_pos_m, rtol=0, atol=1e-7)
    # the offset the note gives, passed explicitly, gives the same (and no note)
    rc, out2 = _import(files, log, "--time-offset-s", repr(-float(EPOCH_S)), out="explicit.csv")
    assert rc == 0 and capsys.readouterr().err == ""
    np.testing.assert_allclose(read_read_table(out2).antenna_pos_m, ref.antenna_pos_m,
                               rtol=0, atol=1e-7)


def test_relative_log_against_epoch_tum_is_aligned(files, scene, ref, capsys):
    _tum(files / "epoch.tum", scene, t_shift_s=float(EPOCH_S))
    rc, out = _import(files, _generic(scene, files / "log.csv"), traj="epoch.tum")
    assert rc == 0
    _one_line(capsys, "(relative)", "(epoch)", "aligned")
    got = read_read_table(out)
    np.testing.assert_allclose(got.t_s, ref.t_s + EPOCH_S, rtol=0, atol=1e-6)
    np.testing.assert_allclose(got.antenna_pos_m, ref.antenna_pos_m, rtol=0, atol=1e-7)


def test_time_offset_puts_a_shifted_log_on_the_trajectory(files, scene, ref, capsys):
    """A log 12.5 s late on the trajectory's clock (overlapping): no automatic shift, the
    late reads are outside; --time-offset-s -12.5 restores the antenna positions."""
    log = _generic(scene, files / "late.csv", t_us=scene["t_us"] + 12_500_000)
    rc, out = _import(files, log)
    assert rc == 2 and not out.exists()
    _one_line(capsys, "outside the trajectory", "--time-offset-s")
    rc, out = _import(files, log, "--time-offset-s", "-12.5")
    assert rc == 0, capsys.readouterr().err
    got = read_read_table(out)
    np.testing.assert_allclose(got.t_s, ref.t_s, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got.antenna_pos_m, ref.antenna_pos_m, rtol=0, atol=1e-9)
    rc, out = _import(files, log, "--outside", "drop", out="dropped.csv")
    assert rc == 0 and 0 < len(read_read_table(out)) < len(ref)


@pytest.mark.parametrize("shift_log_s,shift_tum_s,tum_poses,needle", [
    (EPOCH_S, EPOCH_S - 10**6, None, "both clocks are epoch"),
    (1000.0, 0.0, None, "both clocks are relative"),
    (EPOCH_S, 0.0, 100, "longer than the trajectory's"),
])
def test_ambiguous_clocks_are_refused_naming_both_spans(files, scene, capsys, shift_log_s,
                                                        shift_tum_s, tum_poses, needle):
    log = _generic(scene, files / "log.csv",
                   t_us=scene["t_us"] + int(round(shift_log_s * 1e6)))
    _tum(files / "t.tum", scene, t_shift_s=shift_tum_s, n=tum_poses)
    rc, out = _import(files, log, traj="t.tum")
    assert rc == 2 and not out.exists()
    line = _one_line(capsys, needle, "do not overlap", "--time-offset-s S")
    assert "log.csv spans [" in line and "t.tum [" in line


def test_time_offset_must_be_finite(files, scene, capsys):
    rc, _ = _import(files, _generic(scene, files / "log.csv"), "--time-offset-s", "nan")
    assert rc == 2
    _one_line(capsys, "--time-offset-s")


# ----------------------------------------------------------------------- no reads

def test_zero_reads_out_is_an_error(files, scene, capsys):
    log = _generic(scene, files / "log.csv")
    head = files / "head.csv"
    head.write_text(log.read_text().splitlines()[0] + "\n")
    rc, out = _import(files, head)
    assert rc == 2 and not out.exists()
    _one_line(capsys, "no reads")
    late = _generic(scene, files / "late.csv", t_us=scene["t_us"] + 100_000_000)
    rc, out = _import(files, late, "--outside", "drop", "--time-offset-s", "0")
    assert rc == 2 and not out.exists()
    _one_line(capsys, "no read inside the trajectory, so nothing to import")


def test_aggregated_reports_are_refused(files, scene, capsys):
    log = _octane(scene, files / "log.csv")
    lines = log.read_text().splitlines()
    cells = lines[7].split(",")
    cells[6] = "3"  # TagSeenCount
    lines[7] = ",".join(cells)
    log.write_text("\n".join(lines) + "\n")
    rc, _ = _import(files, log)
    assert rc == 2
    _one_line(capsys, "line 8: column 'TagSeenCount' is 3", "one read per report")
    rc, _ = _import(files, log, "--map", "TagSeenCount=ignore")
    assert rc == 0


def test_itemtest_export_gets_a_hint(files, capsys):
    log = files / "itemtest.csv"
    log.write_text("// 20/10/2025 14:40:07\n// Timestamp, EPC, TID, Antenna, RSSI, Frequency\n"
                   "2025-10-20T14:25:39.2458050-03:00;331A;;3;-53;918,75\n")
    rc, _ = _import(files, log)
    assert rc == 2
    _one_line(capsys, "itemtest.csv", "ItemTest export")


def test_a_refused_import_gives_only_its_error(files, scene, capsys):
    """A warning is said only when the import succeeds: a wrapped phase in a log whose reads
    fall outside the trajectory gives the one error line."""
    phase = _rad(scene["units"])
    phase[3] = "6.2832"
    log = _generic(scene, files / "log.csv", t_us=scene["t_us"] + 12_500_000, phase=phase)
    rc, _ = _import(files, log)
    assert rc == 2
    _one_line(capsys, "outside the trajectory")


def test_api_notes_are_warnings(files, scene):
    from relock.importer import ImportLogWarning, import_impinj

    log = _generic(scene, files / "epoch.csv", t_us=scene["t_us"] + EPOCH_S * 10**6)
    with pytest.warns(ImportLogWarning, match="aligned the log's first read"):
        import_impinj(log, files / "base.tum", files / "mounts.json")
    got: list[str] = []
    import_impinj(log, files / "base.tum", files / "mounts.json", note=got.append)
    assert len(got) == 1 and got[0].startswith("note: ")
