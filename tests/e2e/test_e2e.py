"""End to end on a SHORT scenario (the built-in default, sped up and cut to a few seconds).

Real components only: world, motion, reader, SLAM, relock, evaluation, report, recording.
Checks the run-directory contracts and that the same seed gives the identical report.
"""

import csv
import json
from pathlib import Path

import numpy as np
import pytest

import scenarios
from relock.io import read_estimates, read_read_table
from sim import cli, testbed
from sim.outputs import outdir, recording, report
from slam.io import read_scans
from slam.trajectory import read_tum

pytestmark = pytest.mark.slow  # seconds each: `make test-fast` leaves them out

#: A few seconds of simulated driving at 25 cm/s along the default "S" route.
SHORT = {"duration_s": 8.0, "robot.speed_mps": 0.25}
SHORT_ARGS = ["--set", "duration_s=8.0", "--set", "robot.speed_mps=0.25"]


@pytest.fixture(scope="module")
def helper():
    """One helper process for this module's parallel runs."""
    with testbed.Worker(parallel=True) as w:
        yield w


@pytest.fixture(scope="module")
def runs(tmp_path_factory, helper):
    """The same short scenario twice: once through the CLI (everything written, one process:
    the run is too short for a helper), once in process with a helper process (SLAM beside
    the reader, the recording beside the other files) and without plots (for the
    determinism check)."""
    base = tmp_path_factory.mktemp("e2e")
    a = base / "a"
    assert cli.main(["run", *SHORT_ARGS, "--out", str(a), "--no-progress"]) == 0
    sc = scenarios.load_scenario(None, SHORT)
    rep_b = testbed.run(sc, base / "b", progress=False, write_plots=False, parallel=helper)
    return a, base / "b", rep_b, sc


def _header(path: Path) -> list[str]:
    with open(path, newline="") as fh:
        return next(csv.reader(fh))


def test_same_seed_identical_report(runs):
    a, b, rep_b, _ = runs
    ra, rb = report.read_report(a / "report.json"), report.read_report(b / "report.json")
    assert report.deterministic_part(ra) == report.deterministic_part(rb)
    assert report.deterministic_part(ra) == report.deterministic_part(rep_b.data)
    assert set(ra["timing"]["phases_s"]) == set(testbed.PHASES)
    # one process (a) and two (b) give the same files, byte for byte
    assert ra["timing"]["parallel"] is False and rb["timing"]["parallel"] is True
    assert rb["timing"]["jobs"]["slam"]["in_helper"]
    # every file both wrote (b has no plots), byte for byte, apart from the documented two:
    # report.json's "timing" (above) and recording.rrd's ids (its decoded content is equal)
    names_a, names_b = {p.name for p in a.iterdir()}, {p.name for p in b.iterdir()}
    assert names_b <= names_a and all(n.endswith(".png") for n in names_a - names_b)
    assert "tables.txt" in names_b and "recording.rrd" in names_b
    for name in sorted(names_b - {"report.json", "recording.rrd", outdir.MARKER}):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    assert recording.decoded_content(a / "recording.rrd") == recording.decoded_content(
        b / "recording.rrd")
    ma, mb = (outdir.read_marker(x) for x in (a, b))
    assert ma is not None and mb is not None
    assert [f for f in ma["files"] if not f.endswith(".png")] == mb["files"]
    sa, sb = read_scans(a / "scans.npz"), read_scans(b / "scans.npz")
    np.testing.assert_array_equal(sa.points_xyz, sb.points_xyz)
    np.testing.assert_array_equal(sa.offsets, sb.offsets)


def test_helper_process_errors_reach_the_caller(helper):
    """A job that fails in the helper raises the same exception in the caller."""
    job = helper.submit("bad", int, "not a number")
    with pytest.raises(ValueError, match="not a number"):
        job.result()
    assert helper.submit("ok", int, "7").result() == 7


def test_parallel_run_failing_mid_write_leaves_nothing(tmp_path, monkeypatch, helper):
    """The plots render in the helper while the main process writes; when the main process
    fails, the run directory does not appear and no temporaries are left behind."""
    sc = scenarios.load_scenario(None, {**SHORT, "duration_s": 2.0})

    def boom(*a, **k):
        raise OSError("disk full (simulated)")

    monkeypatch.setattr(testbed.write, "submit_recording", boom)
    with pytest.raises(OSError, match="disk full"):
        testbed.run(sc, tmp_path / "r", pose_source="gt", progress=False, parallel=helper)
    assert list(tmp_path.iterdir()) == []


def test_run_directory_contract_files(runs):
    a, _, _, sc = runs
    assert _header(a / "reads.csv") == ["t", "tag", "antenna", "phase", "rssi_dbm", "channel",
                                        "frequency"]
    read_cols = ["tag", "antenna", "t", "phase", "frequency", "ax", "ay", "az", "bx", "by", "bz"]
    assert _header(a / "reads_gt.csv") == read_cols
    assert _header(a / "reads_est.csv") == read_cols
    assert _header(a / "tags_truth.csv") == ["tag", "x", "y", "z"]
    est_cols = ["tag", "antenna", "x", "y", "z", "offset", "ci_x", "ci_y", "ci_z", "n_reads",
                "rms_residual", "reliable", "status"]
    for m in testbed.METHODS:
        assert _header(a / f"estimates_{m}.csv") == est_cols
        est = read_estimates(a / f"estimates_{m}.csv")
        assert "fused" in set(est.antenna.tolist())
    tags_hdr = _header(a / "tags.csv")
    assert tags_hdr[:2] == ["method", "tag"] and {"x_true", "y_true", "z_true", "error"} <= set(
        tags_hdr)
    gt, est_reads = read_read_table(a / "reads_gt.csv"), read_read_table(a / "reads_est.csv")
    assert len(gt) == len(est_reads) > 0
    np.testing.assert_allclose(np.linalg.norm(gt.boresight, axis=1), 1.0, atol=1e-9)
    # estimated antenna positions are close to the true ones (SLAM error only)
    assert np.max(np.linalg.norm(gt.antenna_pos_m - est_reads.antenna_pos_m, axis=1)) < 0.3
    tg, te, od = (read_tum(a / f) for f in ("trajectory_gt.tum", "trajectory_est.tum",
                                            "odometry.tum"))
    assert tg.t_s[-1] == pytest.approx(8.0, abs=0.1) and len(te) > 10 and len(od) > 10
    scans = read_scans(a / "scans.npz")
    assert scans.n_scans > 10
    mounts = json.loads((a / "mounts.json").read_text())
    assert sorted(mounts["antennas"]) == ["1", "2", "3", "4"]
    assert np.asarray(mounts["lidar"]).shape == (4, 4)
    resolved = scenarios.load(str(a / "scenario.toml"))
    assert resolved == sc
    for f in ("map.pgm", "map.yaml", "map.ply", "tables.txt"):
        assert (a / f).stat().st_size > 0, f
    for f in ("error_cdf_paper", "error_cdf_ours", "error_vs_ci_paper", "map_tags_paper",
              "elevation_tags_ours", "trajectory"):
        assert (a / f"{f}.png").read_bytes()[:4] == b"\x89PNG", f
    assert not [p for p in a.parent.iterdir() if p.name.startswith(".")]  # no temporaries


def test_report_figures(runs):
    a, _, _, sc = runs
    r = report.read_report(a / "report.json")
    assert r["scenario"]["name"] == sc.name and r["scenario"]["seed"] == sc.seed
    assert r["scenario"]["paper_experiment"] == ["Side2Side", "S"]
    assert r["counts"]["n_tags"] == 100
    assert sum(r["counts"]["reads_per_antenna"].values()) == r["counts"]["n_reads"]
    assert 0 <= r["slam"]["ate_rmse_m"] < 0.1
    for m in ("paper", "ours"):
        per = r["methods"][m]["per_antenna"]
        assert sorted(per) == ["1", "2", "3", "4"]
        for s in per.values():
            assert s["n_rows"] == s["n_unsolved"] + s["all"]["n"]
            assert s["reliable"]["n"] <= s["all"]["n"]
    # tags.csv errors agree with the report's
    with open(a / "tags.csv", newline="") as fh:
        rows = [row for row in csv.DictReader(fh) if row["method"] == "paper"
                and row["antenna"] == "1" and row["error"] != "nan"]
    assert len(rows) == r["methods"]["paper"]["per_antenna"]["1"]["all"]["n"]


@pytest.mark.parametrize("which", [0, 1])  # written in one process, and by the helper
def test_recording_entities(runs, which):
    ents = recording.recorded_entities(runs[which] / "recording.rrd")
    for e in ("/world/scene/boxes", "/world/robot/gt", "/world/robot/est", "/world/lidar",
              "/world/reads", "/world/tags/true", "/world/tags/paper", "/world/tags/ours",
              "/plots/reads_per_s", "/plots/reliable_tags"):
        assert e in ents, e


FAULTS = {
    "faults.reads_lost_fraction": 0.5,
    "faults.antenna_dead": [{"antenna": "1", "t_start_s": 2.0, "t_end_s": 5.0}],
    "faults.lidar_blackout": [[3.0, 6.0]],
    "faults.wheel_slip": [{"t_start_s": 1.0, "t_end_s": 4.0, "factor": 1.3}],
}


def test_faults_are_wired_and_the_loop_completes(runs, tmp_path):
    """Every fault knob reaches its component; the loop still completes and scores."""
    a = runs[0]
    sc = scenarios.load_scenario(None, {**SHORT, **FAULTS})
    rep = testbed.run(sc, tmp_path / "f", progress=False, write_plots=False,
                      write_recording=False)
    raw = read_read_table(tmp_path / "f" / "reads_gt.csv")
    clean = read_read_table(a / "reads_gt.csv")
    # reads lost at random: about half of the clean count (the dead port loses more)
    assert 0.2 * len(clean) < len(raw) < 0.65 * len(clean)
    # dead antenna port: no reads from antenna 1 inside its window, some outside
    in_win = (raw.antenna == "1") & (raw.t_s >= 2.0) & (raw.t_s <= 5.0)
    assert not in_win.any() and (raw.antenna == "1").any()
    # lidar blackout: no scans inside the window
    scans = read_scans(tmp_path / "f" / "scans.npz")
    assert not np.any((scans.t_s > 3.0) & (scans.t_s < 6.0))
    # wheel slip: odometry drifts more than without slip
    clean_rep = report.read_report(a / "report.json")
    assert rep.data["odometry"]["ate_rmse_m"] > 2 * clean_rep["odometry"]["ate_rmse_m"]
    assert rep.data["faults"]["reads_lost_fraction"] == 0.5
    for m in testbed.METHODS:
        f = rep.data["methods"][m]["fused"]
        assert f is not None and f["n_reliable_wrong"] == 0


def test_simulate_then_slam_commands(tmp_path, capsys):
    d = tmp_path / "sim"
    assert cli.main(["simulate", *SHORT_ARGS, "--out", str(d), "--no-progress"]) == 0
    names = {p.name for p in d.iterdir()}
    assert {"reads.csv", "reads_gt.csv", "tags_truth.csv", "trajectory_gt.tum", "odometry.tum",
            "scans.npz", "mounts.json", "scenario.toml"} <= names
    assert "trajectory_est.tum" not in names
    capsys.readouterr()
    assert cli.main(["slam", str(d)]) == 0
    out = capsys.readouterr().out
    assert "ATE RMSE" in out and "RPE" in out
    for f in ("trajectory_est.tum", "map.pgm", "map.yaml", "map.ply"):
        assert (d / f).stat().st_size > 0
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_helper_does_not_rerun_a_script_without_main_guard(tmp_path):
    """The helper process never executes the caller's script again (a script without an
    `if __name__ == "__main__"` guard would otherwise repeat its side effects there)."""
    import os
    import subprocess
    import sys

    marker = tmp_path / "ran.txt"
    script = tmp_path / "no_guard.py"
    script.write_text(
        "from pathlib import Path\n"
        "import scenarios\n"
        "from sim import testbed\n"
        f"with open({str(marker)!r}, 'a') as fh:\n"
        "    fh.write('x')\n"
        "sc = scenarios.load_scenario(None, {'duration_s': 1.0})\n"
        "rep = testbed.run(sc, None, pose_source='gt', progress=False, parallel=True)\n"
        "assert rep.data['timing']['jobs']['relock_per_antenna']['in_helper']\n"
    )
    root = Path(testbed.__file__).resolve().parents[2]
    proc = subprocess.run([sys.executable, str(script)], cwd=root, capture_output=True,
                          text=True, timeout=120, env={**os.environ, "PYTHONPATH": str(root)})
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert marker.read_text() == "x"
