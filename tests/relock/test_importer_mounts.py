"""``python -m relock mounts``: mounts.json from height, tilt and side, in the testbed's
conventions (base x forward, y left, z up; the antenna frame's +z is its boresight)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from relock import mounts
from relock.cli import main
from relock.importer import import_impinj, read_mounts


def _args(sc) -> list[str]:
    """The command line describing a scenario's robot as a user would."""
    out = []
    for m in sc.robot.antennas:
        out += ["--antenna", f"{m.id}:height={m.height_m!r},tilt={m.tilt_deg!r},side={m.side},"
                             f"yaw={m.yaw_deg!r},x={m.x_m!r}"]
    lid = sc.robot.lidar
    return out + ["--lidar", f"height={lid.height_m!r},x={lid.x_m!r}"]


def test_builtin_scenarios_mounts_are_reproduced(tmp_path, capsys):
    """For every built-in scenario, the command writes the mounts the simulator uses."""
    import scenarios
    from sim import robot

    for name in scenarios.builtin():
        sc = scenarios.load(name)
        out = tmp_path / f"{name}.json"
        assert main(["mounts", *_args(sc), "--out", str(out)]) == 0
        got = json.loads(out.read_text())
        assert list(got["antennas"]) == [m.id for m in sc.robot.antennas]
        for m in sc.robot.antennas:
            np.testing.assert_array_equal(got["antennas"][m.id], robot.T_base_antenna(m))
        np.testing.assert_array_equal(got["lidar"], robot.T_base_lidar(sc.robot.lidar))
    assert mounts.TESTBED_MAST_OFFSET_M == robot.MAST_OFFSET_M
    assert "-> " in capsys.readouterr().out


@pytest.mark.slow
def test_reproduces_the_file_testbed_simulate_writes(tmp_path, capsys):
    import scenarios
    from sim import cli as sim_cli

    assert sim_cli.main(["simulate", "single_s", "--set", "duration_s=1", "--no-progress",
                         "--out", str(tmp_path / "sim")]) == 0
    sc = scenarios.load("single_s")
    out = tmp_path / "mine.json"
    assert main(["mounts", *_args(sc), "--out", str(out)]) == 0
    assert json.loads(out.read_text()) == json.loads((tmp_path / "sim" / "mounts.json")
                                                     .read_text())


def test_the_example_command_gives_the_testbed_robot(tmp_path, capsys):
    """The testbed's default robot with the documented command: left side, 0.06 m from the
    mast, tilted up 30°; its frame is a proper rotation with +z the boresight."""
    out = tmp_path / "mounts.json"
    assert main(["mounts", "--antenna", "1:height=0.63,tilt=30,side=left", "--antenna",
                 "2:height=1.07,tilt=-15,side=right,x=0.2", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "antenna 1: phase centre (0.000, 0.060, 0.630) m, boresight (0.000, 0.866, 0.500)" \
        in text
    T = read_mounts(out)
    np.testing.assert_allclose(T["1"][:3, 3], [0.0, 0.06, 0.63], atol=1e-15)
    np.testing.assert_allclose(T["1"][:3, 2], [0.0, np.cos(np.pi / 6), 0.5], atol=1e-15)
    np.testing.assert_allclose(T["2"][:3, 3], [0.2, -0.06, 1.07], atol=1e-15)
    np.testing.assert_allclose(T["2"][:3, 2], [0.0, -np.cos(np.pi / 12), -np.sin(np.pi / 12)],
                               atol=1e-15)
    for R in (T["1"][:3, :3], T["2"][:3, :3]):
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-15)
        assert np.linalg.det(R) == pytest.approx(1.0)
        assert R[2, 0] == 0.0  # the frame's x axis is horizontal
    assert "lidar" not in json.loads(out.read_text())


def test_imported_reads_sit_on_the_mount(tmp_path):
    """A base at (1, 2, 0) facing +y (yaw 90°): the left antenna, 0.63 m up, sits at
    (1 - 0.06, 2, 0.63) and looks towards -x, tilted up 30°."""
    out = tmp_path / "mounts.json"
    assert main(["mounts", "--antenna", "1:height=0.63,tilt=30", "--out", str(out)]) == 0
    s = float(np.sin(np.pi / 4))
    (tmp_path / "base.tum").write_text(f"0 1 2 0 0 0 {s!r} {s!r}\n10 1 2 0 0 0 {s!r} {s!r}\n")
    (tmp_path / "log.csv").write_text("EPC,AntennaPortNumber,FirstSeenTime,PhaseAngleInRadians,"
                                      "ChannelInMhz\nE1,1,1000000,1.0,866.9\n")
    tb = import_impinj(tmp_path / "log.csv", tmp_path / "base.tum", out)
    np.testing.assert_allclose(tb.antenna_pos_m[0], [0.94, 2.0, 0.63], atol=1e-12)
    np.testing.assert_allclose(tb.boresight[0], [-np.cos(np.pi / 6), 0.0, 0.5], atol=1e-12)


@pytest.mark.parametrize("argv,needle", [
    (["--antenna", "1:tilt=30"], "no height"),
    (["--antenna", "1:height=0.6,tilt=95"], "tilt=95; allowed: -90..90"),
    (["--antenna", "1:height=0.6,side=up"], "side='up'; allowed: left, right, front, back"),
    (["--antenna", "1:height=abc"], "height='abc' is not a number"),
    (["--antenna", "1:height=nan"], "allowed: a finite number"),
    (["--antenna", "1:height=-1"], "height=-1; allowed: 0 < height"),
    (["--antenna", "1:height=0.6,roll=3"], "unknown key 'roll'; allowed: height, tilt"),
    (["--antenna", "1:height=0.6,height=0.7"], "height given twice"),
    (["--antenna", "height=0.6"], "no ':' after the antenna id"),
    (["--antenna", "fused:height=0.6"], "reserved name"),
    (["--antenna", "1:height=0.6", "--antenna", "1:height=0.9"], "antenna id given twice"),
    ([], "no --antenna"),
    (["--antenna", "1:height=0.6", "--lidar", "x=0.1"], "--lidar 'x=0.1': no height"),
])
def test_bad_descriptions_are_one_line(tmp_path, capsys, argv, needle):
    out = tmp_path / "mounts.json"
    assert main(["mounts", *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("relock: ") and needle in err[0], err
    assert not out.exists()


def test_out_replaces_only_a_mounts_file(tmp_path, capsys):
    out = tmp_path / "mounts.json"
    out.write_text('{"my": "notes"}\n')
    argv = ["mounts", "--antenna", "1:height=0.6", "--out", str(out)]
    assert main(argv) == 2
    assert "exists and is not a mounts file; use --force" in capsys.readouterr().err
    assert out.read_text() == '{"my": "notes"}\n'
    assert main([*argv, "--force"]) == 0
    before = json.loads(out.read_text())
    argv[2] = "1:height=0.9"
    assert main(argv) == 0  # an earlier mounts file is replaced without --force
    after = json.loads(out.read_text())
    assert before["antennas"]["1"][2][3] == 0.6 and after["antennas"]["1"][2][3] == 0.9
    assert sorted(p.name for p in Path(tmp_path).iterdir()) == ["mounts.json"]
