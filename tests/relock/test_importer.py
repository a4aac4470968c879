"""Impinj-style log + TUM trajectory + mounts -> ReadTable."""

import json

import numpy as np
import pytest

from relock import locate
from relock.importer import FCC_CHANNELS_HZ, ImportLogError, import_impinj, interpolate_pose
from relock.primitives import C0_M_S


def _imp(*args, **kw):
    """import_impinj with the FCC plan for the log's channel_index column."""
    kw.setdefault("channel_plan_hz", FCC_CHANNELS_HZ)
    return import_impinj(*args, **kw)


def _yaw_quat(yaw):
    return np.stack([np.cos(yaw / 2), np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2)], 1)


def _write(tmp_path, unit="rad", freq_col="channel_index", n=300):
    # base on an S path, antenna 1 mounted 1 m up, facing left (+y), tilted 30 deg up
    t = np.linspace(0.0, 30.0, n)
    x = t / 10.0
    y = 0.4 * np.sin(2 * np.pi * x / 3.0)
    yaw = np.arctan2(np.gradient(y, x), 1.0)
    q = _yaw_quat(yaw)
    with open(tmp_path / "traj.tum", "w") as fh:
        fh.write("# t x y z qx qy qz qw\n")
        for i in range(n):
            fh.write(f"{t[i]:.6f} {x[i]:.9f} {y[i]:.9f} 0 {q[i,1]} {q[i,2]} {q[i,3]} {q[i,0]}\n")
    e = np.deg2rad(30.0)
    T = np.eye(4)
    # site +z (boresight) = (0, cos e, sin e) in the base frame; +x = forward
    zb = np.array([0.0, np.cos(e), np.sin(e)])
    xb = np.array([1.0, 0.0, 0.0])
    T[:3, 0], T[:3, 1], T[:3, 2] = xb, np.cross(zb, xb), zb
    T[:3, 3] = [0.0, 0.0, 1.0]
    (tmp_path / "mounts.json").write_text(json.dumps({"antennas": {"1": T.tolist()},
                                                      "lidar": np.eye(4).tolist()}))
    # reads at times between the poses
    tr = np.linspace(0.05, 29.95, 400)
    p, R = interpolate_pose(t, np.stack([x, y, np.zeros(n)], 1), q, tr)
    a = p + R @ T[:3, 3]
    tag = np.array([1.5, 1.3, 1.6])
    ch = 1 + (np.arange(tr.size) // 100) % 4
    f = np.array([FCC_CHANNELS_HZ[c] for c in ch])
    ph = (4 * np.pi * f / C0_M_S * np.linalg.norm(a - tag, axis=1) + 0.7 * ch) % (2 * np.pi)
    vals = np.rad2deg(ph) if unit == "deg" else ph
    with open(tmp_path / "log.csv", "w") as fh:
        col = {"channel_index": ch, "ChannelInMhz": f / 1e6, "frequency": f}[freq_col]
        fh.write(f"EPC,Antenna Port,Timestamp_us,Peak RSSI dBm,Phase Angle,{freq_col}\n")
        for i in range(tr.size):
            fh.write(f"E200ABCD,1,{int(round(tr[i] * 1e6))},-60.5,{float(vals[i])!r},"
                     f"{float(col[i])!r}\n")
    return tag


@pytest.mark.parametrize("unit,freq_col", [("rad", "channel_index"), ("deg", "ChannelInMhz"),
                                           ("rad", "frequency")])
def test_import_then_locate(tmp_path, unit, freq_col):
    tag = _write(tmp_path, unit, freq_col)
    tb = _imp(tmp_path / "log.csv", tmp_path / "traj.tum", tmp_path / "mounts.json",
                       phase_unit=unit)
    assert len(tb) == 400 and set(tb.tag) == {"E200ABCD"} and set(tb.antenna) == {"1"}
    np.testing.assert_allclose(np.linalg.norm(tb.boresight, axis=1), 1.0)
    assert (tb.boresight[:, 2] > 0.45).all()              # tilted up 30 deg
    est = locate(tb, fuse="none")
    assert est.status[0] == "ok"
    assert np.abs(np.array([est.x[0], est.y[0], est.z[0]]) - tag).max() < 5e-3


def test_import_errors_are_one_line(tmp_path):
    _write(tmp_path)
    with pytest.raises(ImportLogError, match="outside the trajectory"):
        _imp(tmp_path / "log.csv", tmp_path / "traj.tum", tmp_path / "mounts.json",
                      time_offset_s=100.0)
    tb = _imp(tmp_path / "log.csv", tmp_path / "traj.tum", tmp_path / "mounts.json",
                       time_offset_s=10.0, outside="drop")
    assert 0 < len(tb) < 400
    (tmp_path / "m2.json").write_text(json.dumps({"antennas": {"2": np.eye(4).tolist()}}))
    with pytest.raises(ImportLogError, match="antenna port '1' has no mount"):
        _imp(tmp_path / "log.csv", tmp_path / "traj.tum", tmp_path / "m2.json")
    (tmp_path / "bad.tum").write_text("0 0 0 0 0 0 0 1\n0 1 0 0 0 0 0 1\n")
    with pytest.raises(ImportLogError, match="strictly increasing"):
        _imp(tmp_path / "log.csv", tmp_path / "bad.tum", tmp_path / "mounts.json")
    lines = (tmp_path / "log.csv").read_text().splitlines()
    lines[5] = lines[5].replace(",1,", ",1,", 1).rsplit(",", 1)[0] + ",99"
    (tmp_path / "log2.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(ImportLogError, match="line 6: channel index 99"):
        _imp(tmp_path / "log2.csv", tmp_path / "traj.tum", tmp_path / "mounts.json")


def _edit_log(tmp_path, fn, header=None):
    lines = (tmp_path / "log.csv").read_text().splitlines()
    rows = [ln.split(",") for ln in lines[1:]]
    rows = fn(rows)
    (tmp_path / "log2.csv").write_text("\n".join([header or lines[0]]
                                                 + [",".join(r) for r in rows]) + "\n")
    return tmp_path / "log2.csv"


def _col(i, f):
    def fn(rows):
        for r in rows:
            r[i] = f(r[i])
        return rows
    return fn


@pytest.mark.parametrize("fn,unit,needle", [
    (_col(4, lambda v: repr(float(v) * 180 / np.pi)), "rad",
     "outside [-2π, 2π] for --phase-unit rad; looks like degrees (--phase-unit deg)"),
    (_col(4, lambda v: str(int(float(v) / (2 * np.pi) * 4096))), "deg",
     "looks like LLRP units (--phase-unit llrp)"),
    (lambda rows: rows, "deg", "all 400 values of 'Phase Angle' lie within one turn in radians"),
    (_col(2, lambda v: repr(int(v) / 1e6)), "rad", "not a whole number of µs (seconds or ms?)"),
    (_col(2, lambda v: str(int(v) // 1000)), "rad",
     "allowed: at most 5000 reads/s: the timestamps look like seconds or ms, not µs"),
    (lambda rows: rows[:10] + [rows[9]] + rows[10:], "rad",
     "line 12: repeats line 11 exactly (1 of 401 lines"),
    (lambda rows: rows[:7] + [rows[9], rows[8], rows[7]] + rows[10:], "rad",
     "column 'Timestamp_us' goes backwards within track"),
    (lambda rows: rows[:3] + [[" "] + rows[3][1:]] + rows[4:], "rad",
     "line 5: column 'EPC' is empty"),
])
def test_log_refusals_name_line_and_unit(tmp_path, fn, unit, needle):
    _write(tmp_path)
    log = _edit_log(tmp_path, fn)
    with pytest.raises(ImportLogError) as ei:
        _imp(log, tmp_path / "traj.tum", tmp_path / "mounts.json", phase_unit=unit)
    msg = str(ei.value)
    assert "\n" not in msg and str(log) in msg and needle in msg, msg


def test_llrp_phase_unit_is_4096_per_turn(tmp_path):
    _write(tmp_path)
    ref = _imp(tmp_path / "log.csv", tmp_path / "traj.tum", tmp_path / "mounts.json")
    log = _edit_log(tmp_path, _col(4, lambda v: repr(float(v) / (2 * np.pi) * 4096)))
    with pytest.raises(ImportLogError, match="allowed for --phase-unit llrp: whole numbers"):
        _imp(log, tmp_path / "traj.tum", tmp_path / "mounts.json", phase_unit="llrp")
    log = _edit_log(tmp_path, _col(4, lambda v: str(int(round(float(v) / (2 * np.pi) * 4096))
                                                    % 4096)))
    tb = _imp(log, tmp_path / "traj.tum", tmp_path / "mounts.json", phase_unit="llrp")
    d = np.angle(np.exp(1j * (tb.phase_rad - ref.phase_rad)))
    assert np.abs(d).max() <= np.pi / 4096 + 1e-12        # quantised to half a step


def test_all_reads_dropped_and_ambiguous_columns_are_refused(tmp_path):
    _write(tmp_path)
    with pytest.raises(ImportLogError, match="no read inside the trajectory"):
        _imp(tmp_path / "log.csv", tmp_path / "traj.tum", tmp_path / "mounts.json",
                      time_offset_s=1000.0, outside="drop")
    log = _edit_log(tmp_path, lambda rows: [r + [r[4]] for r in rows],
                    header="EPC,Antenna Port,Timestamp_us,Peak RSSI dBm,Phase Angle,"
                           "channel_index,phase_rad")
    with pytest.raises(ImportLogError, match="columns 'Phase Angle' and 'phase_rad' both"):
        _imp(log, tmp_path / "traj.tum", tmp_path / "mounts.json")


@pytest.mark.parametrize("edit,needle", [
    (lambda d: d.update(base=1), "unknown key 'base'; allowed: antennas, lidar"),
    (lambda d: d.pop("antennas"), "no 'antennas' mapping"),
    (lambda d: d["antennas"].update({"fused": np.eye(4).tolist()}), "'fused', a reserved name"),
    (lambda d: d["antennas"]["1"].__setitem__(1, [0, 1, 0]), "not a 4x4 list of numbers"),
    (lambda d: d["antennas"]["1"][0].__setitem__(0, True), "not a 4x4 list of numbers"),
    (lambda d: d["antennas"]["1"].__setitem__(3, [0, 0, 1, 1]), "last row is"),
    (lambda d: [row.__setitem__(0, -row[0]) for row in d["antennas"]["1"][:3]],
     "determinant -1 (a reflection)"),
])
def test_mount_refusals(tmp_path, edit, needle):
    _write(tmp_path)
    d = json.loads((tmp_path / "mounts.json").read_text())
    edit(d)
    (tmp_path / "m.json").write_text(json.dumps(d))
    with pytest.raises(ImportLogError) as ei:
        _imp(tmp_path / "log.csv", tmp_path / "traj.tum", tmp_path / "m.json")
    assert needle in str(ei.value) and str(tmp_path / "m.json") in str(ei.value)


def test_mount_file_syntax_refusals(tmp_path):
    _write(tmp_path)
    m = tmp_path / "m.json"
    m.write_text('{"antennas": {"1": %s, "1": %s}}' % ((json.dumps(np.eye(4).tolist()),) * 2))
    with pytest.raises(ImportLogError, match="key '1' appears twice"):
        _imp(tmp_path / "log.csv", tmp_path / "traj.tum", m)
    m.write_bytes(b'{"antennas": {"\xe9": 1}}')
    with pytest.raises(ImportLogError, match="line 1: byte 0xe9 at offset 15 is not UTF-8"):
        _imp(tmp_path / "log.csv", tmp_path / "traj.tum", m)
    m.write_text("[" * 10000 + "]" * 10000)
    with pytest.raises(ImportLogError, match="nested too deeply"):
        _imp(tmp_path / "log.csv", tmp_path / "traj.tum", m)


def test_trajectory_refusals_name_the_line(tmp_path):
    _write(tmp_path)
    lines = (tmp_path / "traj.tum").read_text().splitlines()
    bad = lines[:5] + [lines[5].rsplit(" ", 1)[0] + " nan"] + lines[6:]
    (tmp_path / "t.tum").write_text("\n".join(bad) + "\n")
    with pytest.raises(ImportLogError, match="t.tum line 6: field 'qw' is 'nan'"):
        _imp(tmp_path / "log.csv", tmp_path / "t.tum", tmp_path / "mounts.json")
    (tmp_path / "t.tum").write_bytes(b"\xef\xbb\xbf" + (tmp_path / "traj.tum").read_bytes())
    assert len(_imp(tmp_path / "log.csv", tmp_path / "t.tum",
                             tmp_path / "mounts.json")) == 400        # a BOM is fine
    (tmp_path / "t.tum").write_bytes(b"# \xff\n" + (tmp_path / "traj.tum").read_bytes())
    with pytest.raises(ImportLogError, match="t.tum line 1: byte 0xff"):
        _imp(tmp_path / "log.csv", tmp_path / "t.tum", tmp_path / "mounts.json")
