"""Campaign studies (ci-threshold, speed, antennas) on tiny synthetic presets."""

import numpy as np
import pytest

from sim.studies import antennas as ant_study
from sim.studies import ci_threshold as ci_study
from sim.studies import run_study
from sim.studies import speed as speed_study
from sim.studies.apertures import CampaignAperture, campaign_reads, downsample

SMALL = CampaignAperture(tags_per_banner=20)


def test_reader_rate_is_shared_and_speed_scales_reads():
    one = campaign_reads(SMALL, 3).table
    fast = campaign_reads(SMALL.model_copy(update={"speed_mps": 4 * SMALL.speed_mps}), 3).table
    assert 0.2 < len(fast.t_s) / len(one.t_s) < 0.3  # a quarter of the time in the beam
    # The tags in the beam share the reader's rate: ~rate x dwell reads per active dwell,
    # however many tags there are (twice as many tags: half the reads each).
    for setup in ("single", "back2back"):
        t = campaign_reads(SMALL.model_copy(update={"setup": setup}), 3).table
        per_dwell = np.bincount(np.floor(t.t_s / SMALL.dwell_s).astype(int))
        per_dwell = per_dwell[per_dwell > 0]
        expect = SMALL.read_rate_hz * SMALL.dwell_s
        assert abs(per_dwell.mean() - expect) < 0.05 * expect
    d = downsample(one, 4)
    for a in np.unique(one.antenna):
        n = int((one.antenna == a).sum())
        assert int((d.antenna == a).sum()) == (n + 3) // 4


def test_ci_threshold_counts_shrink(tmp_path):
    cfg = ci_study.Config(source="synthetic", setups=("single",), routes=("V",), iterations=1,
                          aperture=SMALL)
    res = run_study("ci-threshold", "tiny", tmp_path, engine="inline", config=cfg, seed=1,
                    progress=False)
    agg = ci_study.aggregate(cfg, res.stats.records)
    for k in ("1", "2", "3", "4"):
        rows = [r for r in agg if r["scope"] == "all" and r["antenna"] == k]
        counts = [r["n_tags"] for r in rows]  # none, 2, 1, 0.5, 0.2 m
        assert counts == sorted(counts, reverse=True) and counts[0] <= 20
    assert (tmp_path / "ci_threshold.png").stat().st_size > 0
    assert "| 1 | 20 |" in (tmp_path / "summary.md").read_text()


def test_speed_modes_agree_on_read_budget(tmp_path):
    cfg = speed_study.Config(source="synthetic", setups=("single",), multiples=(1, 4),
                             iterations=1, aperture=SMALL)
    res = run_study("speed", "tiny", tmp_path, engine="inline", config=cfg, seed=2,
                    progress=False)
    agg = speed_study.aggregate(cfg, res.stats.records)
    rpt = {(r["mode"], r["multiple"]): r["reads_per_tag"] for r in agg}
    assert rpt[("downsample", 1)] == rpt[("resimulate", 1)]  # same x1 simulation
    for mode in ("downsample", "resimulate"):
        assert 0.2 < rpt[(mode, 4)] / rpt[(mode, 1)] < 0.3
    use = speed_study.usable(cfg, agg)
    assert {u["mode"] for u in use} == {"downsample", "resimulate"}
    assert (tmp_path / "speed_usable.csv").exists()


@pytest.mark.slow
def test_antennas_joint_improves_with_antennas(tmp_path):
    cfg = ant_study.Config(source="synthetic", setups=("single",), routes=("S",),
                           iterations=1, methods=("kmeans", "joint"),
                           aperture=CampaignAperture(tags_per_banner=12))
    res = run_study("antennas", "tiny", tmp_path, engine="inline", config=cfg, seed=4,
                    progress=False)
    agg = ant_study.aggregate(cfg, res.stats.records)

    def p50(method, k):
        return next(r["p50_m"] for r in agg if r["view"] == "subsets" and r["method"] == method
                    and r["k"] == k and not r["reliable_only"])

    assert p50("joint", 4) < p50("joint", 1)
    n4 = next(r["n"] for r in agg if r["view"] == "subsets" and r["method"] == "joint"
              and r["k"] == 4 and not r["reliable_only"])
    assert n4 <= 12  # one subset of 4 antennas: at most one fused row per tag
    assert "| 4 |" in (tmp_path / "summary.md").read_text()


def test_lab_trial_contract():
    """A short testbed simulation through the lab trial: shapes, downsampling, unsolved=inf.
    The level antennas of `single_v` first reach the banner about 15 s into the V (before
    that, only a marginal tag at the edge of antenna 4's field, depending on where the open
    paths were last refreshed), so the trial runs 20 s."""
    from sim.studies import lab

    r = lab.run_trial({"scenario": "single_v", "overrides": {"duration_s": 20.0},
                       "antennas": ["4"], "downsample": [1, 2]}, 5)
    n = r["n_tags"]
    assert n == 50 and r["n_reads_a4_d1"] > 0
    assert r["n_reads_a4_d2"] == (r["n_reads_a4_d1"] + 1) // 2
    for k in ("a4_d1", "a4_d2"):
        err, ci = np.array(r[f"err_3d_{k}"]), np.array(r[f"ci_max_{k}"])
        assert err.shape == ci.shape == (n,)
        assert np.all(np.isinf(ci[np.isnan(err)]))


def test_cli_runs_a_tiny_synthetic_speed_study(tmp_path, capsys):
    from sim.studies import cli_main

    argv = ["speed", "--quick", "--source", "synthetic", "--engine", "inline", "--out",
            str(tmp_path), "--no-progress", "--seed", "3", "--set", 'setups=["single"]',
            "--set", "multiples=[1,2]", "--set", "aperture.tags_per_banner=8"]
    assert cli_main(argv) == 0
    assert capsys.readouterr().out.strip() == str(tmp_path / "summary.md")
    cfg = (tmp_path / "config.json").read_text()
    assert '"source": "synthetic"' in cfg and '"tags_per_banner": 8' in cfg
    assert len((tmp_path / "results.jsonl").read_text().splitlines()) == 4


@pytest.mark.parametrize("sets, says", [
    (["--set", "aperture.tags_per_banner=200"], "--set aperture.tags_per_banner: applies to "
                                                "--source synthetic only"),
    (["--source", "synthetic", "--set", "pose_source=slam"], "--set pose_source: applies to "
                                                             "--source testbed only"),
    (["--set", 'setups=["shelf"]'], "setups.0='shelf': Input should be 'back2back'"),
    (["--set", "setups=[]"], "setups=[]"),
    (["--set", "multiples=[0]"], "multiples.0=0"),
    (["--set", "robot.speed=0.1"], "--set robot.speed: unknown key 'robot' in the config"),
    (["--scenario", "no_such_shelf.toml"], "no_such_shelf.toml: scenario file not found"),
    (["--source", "synthetic", "--scenario", "single_v"], "--scenario: applies to --source "
                                                          "testbed only"),
    (["--set", "antenna=fused+1"], "config field antenna='fused+1'"),
])
def test_a_set_that_does_not_apply_is_one_line_and_nothing_runs(tmp_path, capsys, sets, says):
    from sim.studies import cli_main

    out = tmp_path / "s"
    assert cli_main(["speed", "--quick", "--out", str(out), "--no-progress", *sets]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and says in err, err
    assert not out.exists()


def test_speed_defaults_to_the_fused_robot_with_the_calibrated_ci(tmp_path):
    """The default answers for the robot as used (four antennas fused, calibrated CI); the
    paper's antenna 1 with its CI stays one --set away. Fused, more tags are localized than
    by antenna 1 alone on the same reads."""
    cfg = speed_study.PRESETS["quick"]
    assert (cfg.antenna, cfg.fuse, cfg.estimator.ci_method) == ("fused", "joint", "calibrated")
    small = dict(source="synthetic", setups=("single",), multiples=(1, 3), iterations=1,
                 modes=("downsample",), aperture=SMALL)
    fused = run_study("speed", "tiny", tmp_path / "f", engine="inline", seed=2, progress=False,
                      config=speed_study.Config(**small))
    one = run_study("speed", "tiny", tmp_path / "a", engine="inline", seed=2, progress=False,
                    config=speed_study.Config(**small, antenna="1"))
    n = {k: {r["multiple"]: r["n_localized"] for r in speed_study.aggregate(r.config,
                                                                          r.stats.records)}
         for k, r in (("fused", fused), ("1", one))}
    assert n["fused"][1] > n["1"][1] and n["fused"][1] <= 20
    text = (tmp_path / "f" / "summary.md").read_text()
    assert "all antennas fused (joint)" in text and "calibrated CI95" in text
    assert "| speed [cm/s] |" in text


@pytest.mark.slow
def test_speed_study_on_a_scenario_file(tmp_path):
    """`--scenario FILE`: the file's own speed is x1, its name labels the rows, an edited file
    is a new trial (its digest is in the key), and a file's duration is scaled with the
    speed."""
    from sim.studies import cli_main

    f = tmp_path / "shelf.toml"
    f.write_text('''description = "a short shelf"
duration_s = 30.0
[space.room]
size_m = [6.0, 4.0, 3.0]
[[space.racks]]
name = "shelf"
center_m = [3.0, 2.9]
length_m = 2.0
depth_m = 0.4
height_m = 1.5
levels = 3
boxes_per_level = 4
box_size_m = [0.4, 0.3, 0.3]
[[tags]]
kind = "shelves"
[robot]
speed_mps = 0.1
[route]
kind = "straight"
start_m = [1.0, 1.9]
length_m = 4.0
''')
    out = tmp_path / "s"
    argv = ["speed", "--scenario", str(f), "--set", "multiples=[1,2]", "--set", "iterations=1",
            "--set", 'modes=["resimulate"]', "--engine", "inline", "--no-progress", "--out",
            str(out)]
    assert cli_main(argv) == 0
    rows = (out / "speed.csv").read_text().splitlines()
    assert rows[1].startswith("shelf,resimulate,1,0.1,")
    assert rows[2].startswith("shelf,resimulate,2,0.2,")
    recs = [__import__("json").loads(ln) for ln in (out / "results.jsonl").read_text()
            .splitlines()]
    assert all(r["params"]["antennas"] == ["fused"] and "scenario_sha1" in r["params"]
               for r in recs)
    assert all(len(r["result"]["err_3d_afused_d1"]) == 8 for r in recs)  # 2 levels x 4
    summary = (out / "summary.md").read_text()
    assert f"`{f}`" in summary and "| shelf | 8 | — | resimulate |" in summary
