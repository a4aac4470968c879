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
    """A short testbed simulation through the lab trial: shapes, downsampling, unsolved=inf."""
    from sim.studies import lab

    r = lab.run_trial({"scenario": "single_v", "overrides": {"duration_s": 10.0},
                       "antennas": ["1"], "downsample": [1, 2]}, 5)
    n = r["n_tags"]
    assert n == 50 and r["n_reads_a1_d1"] > 0
    assert r["n_reads_a1_d2"] == (r["n_reads_a1_d1"] + 1) // 2
    for k in ("a1_d1", "a1_d2"):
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
])
def test_a_set_that_does_not_apply_is_one_line_and_nothing_runs(tmp_path, capsys, sets, says):
    from sim.studies import cli_main

    out = tmp_path / "s"
    assert cli_main(["speed", "--quick", "--out", str(out), "--no-progress", *sets]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and says in err, err
    assert not out.exists()
