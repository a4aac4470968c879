"""`testbed` CLI: bad input gives one line on stderr, a non-zero exit, and no files."""

import subprocess
import sys
from pathlib import Path

import pytest

from sim import cli


def _run(args, cwd):
    return subprocess.run([sys.executable, "-m", "sim.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=120)


def test_bad_scenario_one_line_nonzero_nothing_written(tmp_path: Path):
    out = tmp_path / "run"
    r = _run(["run", "no_such_scenario", "--out", str(out)], tmp_path)
    assert r.returncode == cli.EXIT_ERROR
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "no_such_scenario" in lines[0] and "Traceback" not in r.stderr
    assert list(tmp_path.iterdir()) == []


def test_bad_scenario_file_names_field(tmp_path: Path):
    bad = tmp_path / "bad.toml"
    bad.write_text('seed = -3\n')
    r = _run(["simulate", str(bad), "--out", str(tmp_path / "run")], tmp_path)
    assert r.returncode == cli.EXIT_ERROR
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "seed" in lines[0] and "bad.toml" in lines[0], r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]


def test_bad_override_is_one_line(tmp_path: Path):
    r = _run(["run", "--set", "robot.nosuch=1", "--out", str(tmp_path / "run")], tmp_path)
    assert r.returncode == cli.EXIT_ERROR
    assert len(r.stderr.strip().splitlines()) == 1 and "nosuch" in r.stderr, r.stderr
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("command", ["run", "simulate"])
def test_unwritable_dir_one_line_nonzero_nothing_written(tmp_path: Path, command: str):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    r = _run([command, "--out", str(blocker / "run")], tmp_path)
    assert r.returncode == cli.EXIT_ERROR
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "cannot write" in lines[0] and "Traceback" not in r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]


def test_slam_on_missing_dir(tmp_path: Path):
    r = _run(["slam", str(tmp_path / "nothing")], tmp_path)
    assert r.returncode == cli.EXIT_ERROR
    assert len(r.stderr.strip().splitlines()) == 1 and "not a run directory" in r.stderr


def test_scenarios_lists_builtins(capsys):
    import scenarios

    assert cli.main(["scenarios"]) == 0
    out = capsys.readouterr().out
    for name in scenarios.builtin():
        assert name in out


def test_parse_override_types():
    from scenarios import parse_override

    assert parse_override("duration_s=5") == ("duration_s", 5)
    assert parse_override("robot.speed_mps = 0.2") == ("robot.speed_mps", 0.2)
    assert parse_override("route.kind=v") == ("route.kind", "v")
    assert parse_override("faults.reads_lost_fraction=0.1") == ("faults.reads_lost_fraction", 0.1)


@pytest.mark.parametrize("command", ["study", "policies", "fidelity"])
def test_delegated_commands_reject_bad_input_in_one_line(command, capsys):
    """`testbed study|policies|fidelity` hand their arguments to their own command line."""
    from sim.cli import main

    try:
        code = main([command, "--no-such-option"])
    except SystemExit as exc:  # argparse exits from inside the delegated command line
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err and err[-1].startswith(f"testbed {command}: error:")


def test_tags_on_cartons_get_the_packaged_path_scale_prior():
    """A scenario whose tags sit on boxes (a `shelves` population) makes `testbed run`'s
    calibrated CI carry the packaged-tag path-scale prior; banner scenarios stay free space."""
    import scenarios
    from relock.calibration import PACKAGED_PATH_SCALE_SIGMA
    sigma = PACKAGED_PATH_SCALE_SIGMA
    assert scenarios.packaged_path_scale_sigma(scenarios.load("warehouse"), sigma) == sigma
    for name in ("default", "single_v", "back2back_v"):
        assert scenarios.packaged_path_scale_sigma(scenarios.load(name), sigma) == 0.0
