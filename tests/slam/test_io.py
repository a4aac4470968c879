"""Scan log files: round trip, atomic write, clear errors for bad files."""

import zipfile

import numpy as np
import pytest

from slam.io import ScanLog, ScanLogError, read_scans, write_scans


def _log(rng: np.random.Generator, n_scans: int = 5) -> ScanLog:
    scans = [rng.normal(size=(int(rng.integers(0, 40)), 3)) for _ in range(n_scans)]
    T = np.eye(4)
    T[:3, 3] = [0.1, 0.0, 0.3]
    return ScanLog.from_scans(np.arange(n_scans) * 0.1, scans, T, planar=False, max_range_m=12.0)


def test_round_trip(tmp_path):
    log = _log(np.random.default_rng(0))
    f = tmp_path / "run" / "scans.npz"
    write_scans(f, log)
    back = read_scans(f)
    np.testing.assert_array_equal(back.t_s, log.t_s)
    np.testing.assert_array_equal(back.points_xyz, log.points_xyz)
    np.testing.assert_array_equal(back.offsets, log.offsets)
    np.testing.assert_array_equal(back.T_base_lidar, log.T_base_lidar)
    assert back.planar is False and back.max_range_m == 12.0
    assert back.points_xyz.dtype == np.float32 and back.offsets.dtype == np.int64
    for k in range(len(log)):
        np.testing.assert_array_equal(back.scan(k), log.scan(k))
    assert [p.name for p in f.parent.iterdir()] == ["scans.npz"]


def test_validation_on_construction():
    with pytest.raises(ScanLogError, match="offsets"):
        ScanLog(np.zeros(2), np.zeros((3, 3)), np.array([0, 1]), np.eye(4), True, 10.0)
    with pytest.raises(ScanLogError, match="offsets must rise"):
        ScanLog(np.zeros(2), np.zeros((3, 3)), np.array([0, 2, 1]), np.eye(4), True, 10.0)
    with pytest.raises(ScanLogError, match="max_range_m"):
        ScanLog(np.zeros(1), np.zeros((3, 3)), np.array([0, 3]), np.eye(4), True, -1.0)


def test_empty_file(tmp_path):
    f = tmp_path / "scans.npz"
    f.write_bytes(b"")
    with pytest.raises(ScanLogError, match=r"scans\.npz: scan file is empty"):
        read_scans(f)


def test_corrupt_file(tmp_path):
    f = tmp_path / "scans.npz"
    write_scans(f, _log(np.random.default_rng(1)))
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 2])  # truncated
    with pytest.raises(ScanLogError, match="not a readable .npz") as e:
        read_scans(f)
    assert "\n" not in str(e.value) and str(f) in str(e.value)
    f.write_bytes(b"this is not a zip file at all")
    with pytest.raises(ScanLogError, match="not a readable .npz"):
        read_scans(f)


def test_missing_and_malformed_arrays(tmp_path):
    f = tmp_path / "scans.npz"
    np.savez(f, t_s=np.zeros(2))
    with pytest.raises(ScanLogError, match="lacks array.*points_xyz"):
        read_scans(f)
    g = tmp_path / "bad.npz"
    np.savez(
        g,
        format=np.array("relock-scans/1"),
        t_s=np.zeros(2),
        points_xyz=np.zeros((4, 3), np.float32),
        offsets=np.array([0, 1, 9]),
        T_base_lidar=np.eye(4),
        planar=np.array(True),
        max_range_m=np.array(10.0),
    )
    with pytest.raises(ScanLogError, match=r"bad\.npz: ScanLog: offsets must rise"):
        read_scans(g)
    with pytest.raises(ScanLogError, match="no such scan file"):
        read_scans(tmp_path / "nope.npz")
    with zipfile.ZipFile(tmp_path / "z.npz", "w") as z:
        z.writestr("t_s.npy", b"garbage")
    with pytest.raises(ScanLogError, match="lacks array"):
        read_scans(tmp_path / "z.npz")
