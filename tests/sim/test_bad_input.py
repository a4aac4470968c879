"""Bad and degenerate inputs of `testbed run/simulate/slam`: `--set` overrides (property
tests), short runs, no lidar, broken run directories. Each is refused in one line with exit 2,
or works, saying so where the data were degenerate; nothing is written on a refusal."""

from __future__ import annotations

import hashlib
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import scenarios
from scenarios import ScenarioError, load_scenario, parse_override
from sim import cli

SETTINGS = settings(max_examples=150, derandomize=True, deadline=None, database=None)


def _cli(args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "sim.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


def _one_line(r: subprocess.CompletedProcess[str]) -> str:
    assert r.returncode == cli.EXIT_ERROR, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    return lines[0]


def _tree(d: Path) -> dict[str, str]:
    return {str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(d.rglob("*")) if p.is_file()}


def _finite(node: Any) -> bool:
    if isinstance(node, float):
        return math.isfinite(node)
    if isinstance(node, dict):
        return all(_finite(v) for v in node.values())
    if isinstance(node, list | tuple):
        return all(_finite(v) for v in node)
    return True


def _dotted(node: Any, prefix: str = "") -> list[str]:
    out = []
    if isinstance(node, dict):
        for k, v in node.items():
            key = f"{prefix}.{k}" if prefix else k
            out.append(key)
            out += _dotted(v, key)
    return out


KEYS = _dotted(scenarios.load("single_v").model_dump(mode="python"))
RAW_VALUES = st.one_of(
    st.sampled_from(["nan", "inf", "-inf", "-1", "0", "1e9", "1e308", "[1,", "{", "'x'", '"x"',
                     "true", "[]", "{}", "[nan, 1.0]", "[1.0, 2.0]", "[1.0, 2.0, 3.0]",
                     "99999999999999999999999", "fcc", "s", "a b", "", "\\udce9", "caf\udce9",
                     "[[0.0, 1e3]]", "{x = 1}", "0.5"]),
    st.text(max_size=12),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
)


@SETTINGS
@given(text=st.text(max_size=40))
def test_parse_override_returns_a_pair_or_one_line(text):
    try:
        key, _ = parse_override(text)
    except ScenarioError as err:
        assert str(err).strip() and "\n" not in str(err)
    else:
        assert key == text.split("=", 1)[0].strip() and key


@pytest.mark.slow
@SETTINGS
@given(key=st.one_of(st.sampled_from(KEYS), st.sampled_from(KEYS).map(lambda k: k + "x"),
                     st.text(max_size=10)),
       raw=RAW_VALUES, more=st.lists(st.tuples(st.sampled_from(KEYS), RAW_VALUES), max_size=2))
def test_random_overrides_load_or_fail_in_one_line(key, raw, more):
    items = [f"{key}={raw}"] + [f"{k}={v}" for k, v in more]
    try:
        ov = dict(parse_override(s) for s in items)
        sc = load_scenario("single_v", ov)
    except ScenarioError as err:
        msg = str(err)
        assert msg.strip() and "\n" not in msg, msg
    else:
        assert _finite(sc.model_dump()) and sc.duration_s > 0
        assert scenarios.from_dict(sc.model_dump()) == sc


def test_unknown_override_key_is_named_as_given():
    with pytest.raises(ScenarioError, match=r"--set robot\.speed: unknown key 'speed' in "
                                            r"robot; allowed keys: speed_mps"):
        load_scenario(None, {"robot.speed": 0.1})
    with pytest.raises(ScenarioError, match="tags is a list"):
        load_scenario(None, {"tags.0.rows": 5})
    with pytest.raises(ScenarioError, match="not a TOML value"):
        parse_override("name=[1,")
    assert parse_override("reader.region=fcc") == ("reader.region", "fcc")  # a bare word


# ---------------------------------------------------------------- degenerate runs


@pytest.mark.slow
@pytest.mark.parametrize("duration_s", [8.0])
def test_short_runs_work(tmp_path: Path, duration_s: float):
    r = _cli(["run", "--set", f"duration_s={duration_s}", "--out", "run", "--no-recording",
              "--no-progress"], tmp_path)
    assert r.returncode == 0, r.stderr
    rep = json.loads((tmp_path / "run" / "report.json").read_text())
    assert rep["slam"]["ate_rmse_m"] < 0.05  # SLAM ran, on a few scans
    assert (tmp_path / "run" / "map.pgm").is_file()


@pytest.mark.slow
def test_lidar_blackout_over_the_whole_run_falls_back_to_wheel_odometry(tmp_path: Path):
    r = _cli(["run", "--set", "duration_s=5", "--set", "faults.lidar_blackout=[[0.0, 100.0]]",
              "--out", "run", "--no-recording", "--no-progress"], tmp_path)
    assert r.returncode == 0, r.stderr
    note = [ln for ln in r.stderr.splitlines() if "note:" in ln]
    assert len(note) == 1 and "wheel odometry" in note[0] and "0 of the 0" in note[0]
    rep = json.loads((tmp_path / "run" / "report.json").read_text())
    assert rep["slam"]["poses"] == "wheel_odometry" and rep["counts"]["n_scans"] == 0
    assert not (tmp_path / "run" / "map.pgm").exists()  # no map without a lidar
    assert rep["odometry"]["ate_rmse_m"] is not None


@pytest.fixture(scope="module")
def sim_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("sim") / "run"
    r = _cli(["simulate", "--set", "duration_s=6", "--out", str(d), "--no-progress"], d.parent)
    assert r.returncode == 0, r.stderr
    return d


def _edit_scans(kind: str):
    def edit(d: Path) -> None:
        from slam.io import ScanLog, read_scans, write_scans

        log = read_scans(d / "scans.npz")
        keep = 0 if kind == "none" else 1
        write_scans(d / "scans.npz", ScanLog.from_scans(
            log.t_s[:keep], [log.scan(k) for k in range(keep)], log.T_base_lidar,
            log.planar, log.max_range_m))

    return edit


@pytest.mark.slow
@pytest.mark.parametrize("case, edit, expect", [
    ("valid", None, "ATE RMSE"),
    ("no scans", _edit_scans("none"), "SLAM needs 2"),
    ("one scan", _edit_scans("one"), "SLAM needs 2"),
    ("corrupt scans", lambda d: (d / "scans.npz").write_bytes(b"PK\x03\x04" + bytes(200)),
     "scans.npz"),
    ("truncated odometry", lambda d: (d / "odometry.tum").write_text("0.0 1.0 2.0\n"),
     "odometry.tum:1"),
    ("non-UTF-8 odometry", lambda d: (d / "odometry.tum").write_bytes(b"0 \xff\n"),
     "not UTF-8"),
    ("NaN in odometry", lambda d: (d / "odometry.tum").write_text(
        "0 nan 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n"), "finite"),
    ("corrupt truth", lambda d: (d / "trajectory_gt.tum").write_text("0 1\n"),
     "trajectory_gt.tum:1"),
    ("non-UTF-8 scenario", lambda d: (d / "scenario.toml").write_bytes(b"seed = 1 \xe9\n"),
     "not UTF-8"),
])
def test_slam_on_a_broken_run_dir_is_one_line_and_writes_nothing(sim_dir, tmp_path, case,
                                                                 edit, expect):
    d = tmp_path / "run"
    shutil.copytree(sim_dir, d)
    if edit is not None:
        edit(d)
    before = _tree(tmp_path)
    r = _cli(["slam", str(d)], tmp_path)
    if case == "valid":
        assert r.returncode == 0 and expect in r.stdout, r.stderr
        assert (d / "map.pgm").is_file()
        return
    assert expect in _one_line(r)
    assert _tree(tmp_path) == before  # nothing written, nothing changed


def test_resource_refusal_is_one_line_and_writes_nothing(tmp_path: Path):
    r = _cli(["simulate", "--set", "duration_s=1e9", "--out", "run"], tmp_path)
    msg = _one_line(r)
    assert "too large to run" in msg and "5e+10 control steps" in msg
    assert list(tmp_path.iterdir()) == []


def test_non_utf8_scenario_names_file_and_line(tmp_path: Path):
    (tmp_path / "s.toml").write_bytes(b'name = "x"\n# caf\xe9\n')
    msg = _one_line(_cli(["simulate", "s.toml", "--out", "run"], tmp_path))
    assert "s.toml:2: not UTF-8" in msg


def test_overrides_leave_valid_scenarios_as_they_were():
    sc = scenarios.load("single_v")
    assert load_scenario("single_v", {}) == sc
    again = load_scenario("single_v", {"duration_s": sc.duration_s, "seed": sc.seed})
    assert again == sc
    assert np.isclose(load_scenario("single_v", {"robot.speed_mps": 0.04}).duration_s,
                      (sc.duration_s - 2.0) / 2 + 2.0, rtol=1e-6)
