"""report.json, plots and the rerun recording (run directories: test_outdir.py)."""

import json
import math
from pathlib import Path

import numpy as np

from sim.outputs import recording, report


def test_report_json_canonical_and_deterministic_part(tmp_path: Path):
    rep = {
        "b": np.float64(1.5),
        "a": {"n": np.int64(3), "bad": float("nan"), "arr": np.arange(3)},
        "timing": {"phases_s": {"world": 0.123}},
    }
    p = tmp_path / "report.json"
    report.write_report(p, rep)
    text = p.read_text()
    assert text == report.dumps_report(rep)
    back = json.loads(text)
    assert back["a"] == {"n": 3, "bad": None, "arr": [0, 1, 2]}
    assert list(back) == ["a", "b", "timing"]  # sorted keys
    other = dict(rep, timing={"phases_s": {"world": 9.9}})
    assert report.deterministic_part(rep) == report.deterministic_part(other)
    assert "timing" not in report.deterministic_part(rep)
    assert not list(tmp_path.glob(".report.json.*"))  # no temporary left behind


def test_plots_are_png(tmp_path: Path):
    rng = np.random.default_rng(1)
    err = rng.random(30)
    report.plot_error_cdf(tmp_path / "cdf.png", {"1": err, "fused": err / 2})
    report.plot_error_vs_ci(tmp_path / "ci.png", err, rng.random(30), ["1"] * 30)
    xy = rng.random((30, 2))
    report.plot_map(tmp_path / "map.png", true_xy_m=xy, est_xy_m=xy + 0.05,
                    ci_xy_m=np.full((30, 2), 0.1), reliable=err < 0.5,
                    trajectory_xy_m=np.c_[np.linspace(0, 1, 10), np.zeros(10)],
                    boxes_xy=[(0.5, 0.5, 0.2, 0.1)],
                    occupancy=(rng.random((20, 30)), 0.05, (-0.5, -0.5)))
    report.plot_trajectories(tmp_path / "traj.png", gt_xy_m=xy, est_xy_m=xy + 0.01,
                             odom_xy_m=xy * 1.01, ate_rmse_m=0.01)
    uz = rng.random((30, 2)) * 2
    panel = report.ElevationPanel("banner, facing −y", "x [m]", uz, err < 0.9, uz[:20] + 0.05,
                                  np.full((20, 2), 0.1), err[:20] < 0.5, np.arange(20))
    report.plot_elevation(tmp_path / "front.png", [panel, panel],
                          antenna_z_m={"1": 0.63, "2": 1.07})
    for name in ("cdf", "ci", "map", "traj", "front"):
        data = (tmp_path / f"{name}.png").read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000


def test_phase_colors_hue():
    c = recording.phase_colors(np.array([0.0, 2 * math.pi / 3, 4 * math.pi / 3, 2 * math.pi]))
    assert c.tolist() == [[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 0, 0]]


def test_time_series_counts():
    rate, rel = recording.time_series(
        np.array([1.0, 2.0, 3.0]), np.array([0.1, 0.5, 1.5, 1.6, 1.7, 2.9]),
        np.array([0.5, 1.7, 2.9]), np.array([True, True, False]),
    )
    assert rate.tolist() == [2.0, 3.0, 1.0]
    assert rel.tolist() == [1.0, 2.0, 2.0]


def test_recording_opens_with_rerun_reader(tmp_path: Path):
    n = 50
    t = np.linspace(0, 5, n)
    pos = np.c_[0.02 * t, 0.1 * np.sin(t), np.zeros(n)]
    q = np.tile([1.0, 0, 0, 0], (n, 1))
    base = recording.PoseSeries(t, pos, q)
    ant = pos[:, None, :] + np.array([[0, 0, 0.63], [0, 0, 1.07]])[None]
    rec_in = recording.RecordingInput(
        base_gt=base, base_est=recording.PoseSeries(t, pos + 0.01, q),
        antenna_ids=["1", "2"], antenna_gt_m=ant, antenna_est_m=ant + 0.01,
        box_centers_m=np.array([[1.0, 1.0, 0.5]]), box_half_sizes_m=np.array([[0.5, 0.2, 0.5]]),
        box_quats_wxyz=np.array([[1.0, 0, 0, 0]]),
        scan_t_s=t[:5], scan_points_m=np.random.default_rng(0).random((50, 3)),
        scan_offsets=np.arange(0, 51, 10),
        read_t_s=t, read_pos_m=ant[:, 0], read_phase_rad=np.linspace(0, 6, n),
        true_tags=np.array(["a", "b"]), true_pos_m=np.array([[1.0, 0.5, 1.0], [1.2, 0.5, 0.4]]),
        estimates={"paper": recording.TagLayer(np.array(["a", "b"]),
                                               np.array([[1.0, 0.6, 1.1], [np.nan] * 3]),
                                               np.array([[0.1, 0.2, 0.3], [np.nan] * 3]),
                                               np.array([True, False]))},
        series_t_s=t, reads_per_s=np.ones(n), reliable_tags=np.arange(n),
    )
    path = tmp_path / "recording.rrd"
    recording.write_recording(path, rec_in)
    ents = recording.recorded_entities(path)
    for e in ("/world/scene/boxes", "/world/robot/gt", "/world/robot/est", "/world/lidar",
              "/world/reads", "/world/tags/true", "/world/tags/paper", "/world/antennas/gt",
              "/world/antennas/est", "/plots/reads_per_s", "/plots/reliable_tags"):
        assert e in ents, e


def test_log_ticks_are_labelled_as_people_write_them():
    assert report.log_ticks(1.0, 100.0) == [1, 2, 5, 10, 20, 50, 100]
    assert report.log_ticks(0.5, 2000.0) == [1, 3, 10, 30, 100, 300, 1000]
    assert report.log_ticks(1.0, 1e6) == [1, 10, 100, 1e3, 1e4, 1e5, 1e6]
    labels = [report.tick_label(v) for v in (0.5, 2.0, 50.0, 2000.0, 1e4, 2e5)]
    assert labels == ["0.5", "2", "50", "2000", "10⁴", "2·10⁵"]
    assert report.short_number(1.3e5) == "1.3·10⁵" and report.short_number(1320.0) == "1320"


def test_robust_range_leaves_out_a_far_outlier():
    v = np.r_[np.linspace(5.0, 80.0, 99), 1.3e5]  # one CI of 1.3 km among tens of cm
    lo, hi = report.robust_range(v)
    assert lo < 5.0 and 80.0 < hi < 1e3
    assert report.robust_range(np.linspace(5.0, 80.0, 100))[1] > 80.0  # no outlier: all kept
