"""The trajectory study (Sec. III-C) on a tiny seeded preset: the paper's shape, outputs."""

import json

import numpy as np
import pytest

from relock.primitives import C0_M_S
from sim.studies import STUDIES, cli_main, run_study
from sim.studies.apertures import (
    TrajectoryAperture,
    along_polyline,
    downsample,
    subset_rows,
    trajectory_reads,
    zigzag_vertices,
)
from sim.studies.trajectory import Config, aggregate, min_widths, run_trial

pytestmark = pytest.mark.slow  # seconds each: `make test-fast` leaves them out

TINY = Config(widths_m=(0.05, 0.3, 1.0), rhos=(0.1, 0.9), iterations=2)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("trajectory")
    return run_study("trajectory", "tiny", out, engine="inline", config=TINY, seed=7,
                     progress=False)


def _canon(records):
    """Records as canonical JSON (NaN of unsolved tags compares equal), timing left out."""
    return [json.dumps({k: r[k] for k in ("key", "seed", "params", "result")}, sort_keys=True)
            for r in records]


def _same_records(a, b, rtol=1e-9):
    """Records equal: keys, seeds and params exactly, results' numbers within rtol (a Ray
    worker runs BLAS on one thread, so sums may round differently in the last bits); NaN of
    unsolved tags and inf CIs compare equal."""
    assert [(r["key"], r["seed"], json.dumps(r["params"], sort_keys=True)) for r in a] == \
        [(r["key"], r["seed"], json.dumps(r["params"], sort_keys=True)) for r in b]

    def close(x, y, where):
        if isinstance(x, dict):
            assert isinstance(y, dict) and x.keys() == y.keys(), where
            for k in x:
                close(x[k], y[k], f"{where}.{k}")
        elif isinstance(x, list):
            assert isinstance(y, list) and len(x) == len(y), where
            for i, (u, v) in enumerate(zip(x, y)):
                close(u, v, f"{where}[{i}]")
        elif isinstance(x, float) or isinstance(y, float):
            np.testing.assert_allclose(y, x, rtol=rtol, atol=1e-12, err_msg=where)
        else:
            assert x == y, where

    for ra, rb in zip(a, b):
        close(ra["result"], rb["result"], ra["key"])


def _cell(agg, route, w, rho, col):
    return next(r[col] for r in agg if r["route"] == route and r["width_m"] == w
                and r["rho"] == rho)


def test_route_geometry():
    v = zigzag_vertices(2, 2.0, 0.4)
    assert np.allclose(v, [[0, 0], [2 / 3, 0.4], [4 / 3, 0], [2, 0.4]])
    pts, heading = along_polyline(v, np.array([0.0, 1e9]))
    assert np.allclose(pts, [[0, 0], [2, 0.4]])
    assert np.isclose(heading[0], np.arctan2(0.4, 2 / 3))


def test_noise_free_reads_match_round_trip_phase():
    run = trajectory_reads(TrajectoryAperture(rho=0.0, noise_rad=0.0, n_tags=3), 3)
    t = run.table
    d = np.linalg.norm(t.antenna_pos_m - run.tag_pos_m[np.searchsorted(run.tag_ids, t.tag)],
                       axis=1)
    lam = C0_M_S / t.freq_hz
    resid = np.angle(np.exp(1j * (t.phase_rad - 4 * np.pi * d / lam)))
    for tag in run.tag_ids:  # one constant offset per tag
        r = resid[t.tag == tag]
        assert np.ptp(np.angle(np.exp(1j * (r - r[0])))) < 1e-9
    assert np.allclose(np.linalg.norm(t.boresight, axis=1), 1.0)
    assert (t.phase_rad >= 0).all() and (t.phase_rad < 2 * np.pi).all()


def test_downsample_keeps_every_kth_read_per_antenna():
    t = trajectory_reads(TrajectoryAperture(n_tags=2, n_reads=50), 1).table
    d = downsample(t, 3)
    assert len(d.t_s) == int(np.ceil(len(t.t_s) / 3))
    assert np.array_equal(d.t_s, np.sort(t.t_s)[::3])


def test_trial_is_deterministic():
    p = dict(TrajectoryAperture(n_tags=4).model_dump(mode="json"), route="single", iteration=0)
    same = [json.dumps(run_trial(p, 11), sort_keys=True) for _ in range(2)]
    assert same[0] == same[1]  # (JSON: NaN of unsolved tags compares equal)
    assert same[0] != json.dumps(run_trial(p, 12), sort_keys=True)


def test_paper_shape(tiny):
    agg = aggregate(TINY, tiny.stats.records)
    for route in TINY.routes:
        for rho in TINY.rhos:
            for col in ("mean_err_3d_m", "mean_ci_max_m"):  # fall as W grows
                assert _cell(agg, route, 1.0, rho, col) < _cell(agg, route, 0.05, rho, col)
        for w in TINY.widths_m:  # rise with rho
            for col in ("mean_err_3d_m", "mean_ci_max_m"):
                assert _cell(agg, route, w, 0.9, col) > _cell(agg, route, w, 0.1, col)
    for rho in TINY.rhos:  # double-turn beats single-turn at small W
        for col in ("mean_err_3d_m", "mean_ci_max_m", "mean_err_y_m", "mean_err_z_m"):
            assert _cell(agg, "double", 0.05, rho, col) < _cell(agg, "single", 0.05, rho, col)
    # Stronger multipath needs a wider route for the same CI target (NaN: not reached).
    mw = {(r["route"], r["rho"], r["ci_target_m"]): r["min_width_m"]
          for r in min_widths(TINY, agg)}
    for route in TINY.routes:
        for target in TINY.ci_targets_m:
            lo, hi = mw[(route, 0.1, target)], mw[(route, 0.9, target)]
            assert np.isnan(hi) or hi >= lo
    assert np.isfinite(mw[("double", 0.1, 0.2)])
    # The motion axis x is the easy one: its error is below y's and z's at small W.
    assert _cell(agg, "single", 0.05, 0.1, "mean_err_x_m") < _cell(
        agg, "single", 0.05, 0.1, "mean_err_z_m")


def test_outputs_and_resume(tiny, tmp_path):
    out = tiny.out_dir
    for name in ("results.jsonl", "trials.csv", "seeds.csv", "config.json", "summary.md",
                 "trajectory_summary.csv", "trajectory_min_width.csv", "trajectory_error.png",
                 "trajectory_ci.png", "trajectory_min_width.png"):
        assert (out / name).stat().st_size > 0, name
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["seed"] == 7 and cfg["config"]["iterations"] == 2
    assert "W = 10 cm" not in (out / "summary.md").read_text()  # 0.1 m is not on this grid
    again = run_study("trajectory", "tiny", out, engine="inline", config=TINY, seed=7,
                      progress=False)
    assert again.stats.n_run == 0 and again.stats.n_cached == len(tiny.stats.records)


def test_ray_engine_equals_local_on_tiny_study(tiny, tmp_path):
    import ray  # the `cluster` extra

    cfg = Config(widths_m=(0.3,), rhos=(0.9,), iterations=2)
    a = run_study("trajectory", "tiny", tmp_path / "a", engine="inline", config=cfg, seed=7,
                  progress=False)
    b = run_study("trajectory", "tiny", tmp_path / "b", engine="ray", workers=1, config=cfg,
                  seed=7, progress=False)
    assert not ray.is_initialized()
    _same_records(a.stats.records, b.stats.records)
    # Same seed as the tiny study's iterations: the W = 0.3 m cells are the same records.
    keys = {r["key"]: r for r in tiny.stats.records}
    assert _canon(a.stats.records) == _canon([keys[r["key"]] for r in a.stats.records])


def test_cli_errors_and_registry(capsys):
    assert set(STUDIES) == {"trajectory", "ci-threshold", "antennas", "speed", "density"}
    assert cli_main(["nope"]) == 2
    assert cli_main(["trajectory", "--workers", "0"]) == 2
    assert cli_main(["trajectory", "--address", "h:1"]) == 2
    assert "--address needs --engine ray" in capsys.readouterr().err
    assert cli_main(["trajectory", "--set", "iterations=0"]) == 2
    assert "config field iterations=0" in capsys.readouterr().err
    assert cli_main(["trajectory", "--set", "nope=1"]) == 2
    assert cli_main(["trajectory", "--source", "synthetic"]) == 2


def test_cap_reads_keeps_at_most_n_spread_over_the_track():
    from sim.studies.trajectory import cap_reads

    t = trajectory_reads(TrajectoryAperture(n_tags=3, n_reads=50), 2).table
    keep = np.isin(t.tag, ["T000", "T001"]) | (np.arange(len(t.t_s)) % 5 == 0)
    t = subset_rows(t, keep)  # T000, T001: 50 reads; T002: ~10 reads
    c = cap_reads(t, 20)
    for tag in ("T000", "T001"):
        ts = np.sort(c.t_s[c.tag == tag])
        assert len(ts) == 20
        full = np.sort(t.t_s[t.tag == tag])
        assert ts[-1] == full[-1] and np.ptp(np.diff(ts)) <= np.diff(full).max() + 1e-9
    assert (c.tag == "T002").sum() == (t.tag == "T002").sum()


def test_set_takes_the_same_toml_syntax_as_testbed_run(capsys):
    """`testbed study --set` parses values as `testbed run --set` does (TOML, a bare word,
    `null`); a bad item is one line and exit 2."""
    from sim.studies.runner import override
    from sim.studies.trajectory import PRESETS

    cfg = override(PRESETS["quick"], ["iterations=3", "routes=['single']", "lab=null",
                                      "aperture.rho=0.3", "estimator.pi_ambiguity=null"])
    assert cfg.iterations == 3 and cfg.routes == ("single",) and cfg.lab is None
    assert cfg.aperture.rho == 0.3 and cfg.estimator.pi_ambiguity is None
    for item, words in [("iterations=[1,", "not a TOML value"),
                        ("aperture.nope=1", "unknown key 'nope' in aperture"),
                        ("iterations", "expected KEY=VALUE")]:
        assert cli_main(["trajectory", "--set", item]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and words in err[0], err
