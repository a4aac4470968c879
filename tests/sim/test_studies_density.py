"""Study `density`: reader variants, the usable rule, and a tiny end-to-end sweep."""

import json

import numpy as np
import pytest

from sim.studies import density as dens
from sim.studies import run_study
from sim.studies.runner import cli_main

SHELF = """
description = "one shelf of cartons, a short straight pass"
seed = 5
[space.room]
size_m = [6.0, 5.0, 3.0]
[[space.racks]]
name = "shelf"
center_m = [3.0, 4.2]
length_m = 1.2
levels = 3
boxes_per_level = 3
[[tags]]
kind = "shelves"
[robot]
speed_mps = 0.05
[route]
kind = "straight"
start_m = [2.2, 3.3]
length_m = 1.6
"""


def test_reader_variants_change_one_factor_at_a_time():
    cfg = dens.Config(sessions=("S0/AB", "S1/A", "S2/A"), rf_modes=("scenario", "FM0-640k"),
                      q_strategies=("scenario",), antennas=("all", "1+3"),
                      dwells_s=(0.5,))
    vs = dens.variants(cfg)
    base = {"reader.gen2.session": "S0", "reader.gen2.target": "AB",
            "reader.antenna_dwell_s": 0.5, "reader.port_switch": "dwell"}
    assert vs[0] == ("S0/AB, dwell 0.5 s", base)
    labels = [v[0] for v in vs[1:]]
    assert labels == ["S1/A", "S2/A", "FM0-640k", "antennas 1+3"]
    for (_, ov), changed in zip(vs[1:], [{"reader.gen2.session": "S1",
                                          "reader.gen2.target": "A"},
                                         {"reader.gen2.session": "S2",
                                          "reader.gen2.target": "A"},
                                         {"reader.gen2.miller_m": 1, "reader.gen2.blf_hz": 640e3,
                                          "reader.gen2.tari_s": 6.25e-6,
                                          "reader.gen2.divide_ratio": "64/3"},
                                         {"reader.antenna_sequence": ["1", "3"]}]):
        assert ov == {**base, **changed}
    with pytest.raises(ValueError, match="S9/A"):
        dens.Config(sessions=("S9/A",))
    with pytest.raises(ValueError, match="fixed:Q"):
        dens.Config(q_strategies=("fixed:16",))


def _record(rho: float, v: float, share: float, coverage: float = 1.0) -> dict:
    n = 100
    k = round(share * n)
    covered = [i < round(coverage * k) for i in range(k)]
    return {"params": {"scenario": "s", "variant": "r", "density_per_m2": rho,
                       "speed_cm_s": v},
            "result": {"tags_per_m2": rho, "n_tags": 10 * rho, "reads_per_s": 200.0,
                       "reads_per_s_per_tag": 20 / rho, "heard_share": 1.0,
                       "tags_in_beam": rho, "slot_efficiency": 0.34,
                       "n_scored": n, "scored_reads": [50 / v] * n,
                       "reliable_err_m": [0.1] * k, "reliable_covered": covered}}


def test_highest_usable_speed_needs_every_slower_speed_usable():
    # usable: reliable >= 90 % of the best cell's share, coverage >= 90 %
    cfg = dens.Config(usable=dens.Usable(min_reliable=0.9))
    recs = [_record(10, 1, 0.80), _record(10, 2, 0.78), _record(10, 4, 0.50),
            _record(50, 1, 0.70), _record(50, 2, 0.74), _record(50, 4, 0.20),
            _record(100, 1, 0.75), _record(100, 2, 0.30), _record(100, 4, 0.74),
            _record(1000, 1, 0.80, coverage=0.5), _record(1000, 2, 0.1),
            _record(1000, 4, 0.1)]
    rows = dens.aggregate(cfg, recs)
    # made non-increasing in speed: 0.70, 0.74 pool to 0.72 (usable); 0.30, 0.74 to 0.52
    fitted = [r["fitted_share"] for r in rows]
    assert fitted == pytest.approx([0.8, 0.78, 0.5, 0.72, 0.72, 0.2, 0.75, 0.52, 0.52,
                                    0.8, 0.1, 0.1])
    assert [r["usable"] for r in rows] == [True, True, False, True, True, False,
                                           True, False, False, False, False, False]
    assert all(r["threshold_share"] == pytest.approx(0.72) for r in rows)
    use = {u["density_per_m2"]: u for u in dens.highest_usable(rows)}
    assert {k: u["max_speed_cm_s"] for k, u in use.items()} == {10: 2, 50: 2, 100: 1,
                                                                1000: 0}
    assert not any(u["at_top_of_sweep"] for u in use.values())
    strict = cfg.model_copy(update={"usable": dens.Usable(reference="tags", min_reliable=0.75)})
    use = {u["density_per_m2"]: u["max_speed_cm_s"]
           for u in dens.highest_usable(dens.aggregate(strict, recs))}
    assert use == {10: 2, 50: 0, 100: 1, 1000: 0}


@pytest.mark.slow
def test_a_tiny_sweep_shares_the_read_rate_and_resumes(tmp_path):
    path = tmp_path / "shelf.toml"
    path.write_text(SHELF)
    cfg = dens.PRESETS["quick"].model_copy(update={
        "scenarios": (str(path),), "densities_per_m2": (10.0, 400.0),
        "speeds_cm_s": (2.0, 16.0), "score_tags": 40,
        # 6-10 reliable tags in the usable cell: one tag is 10-17 points of coverage (9/10
        # covered before the joint fit's antenna weights, 8/9 with them, 5/6 with tag-to-tag
        # coupling on)
        "usable": dens.PRESETS["quick"].usable.model_copy(update={"min_coverage": 0.8})})
    out = tmp_path / "out"
    res = run_study("density", "quick", out, engine="inline", config=cfg, progress=False)
    assert res.stats.n_run == 4
    rows = {(r["density_per_m2"], r["speed_cm_s"]): r
            for r in dens.aggregate(cfg, res.stats.records)}
    lo, hi = rows[(10.0, 2.0)], rows[(400.0, 2.0)]
    assert abs(hi["tags_per_m2"] / lo["tags_per_m2"] / 40 - 1) < 0.25
    # the reader's rate stays (the MAC's slot efficiency holds), the tags in the beam share it
    assert 0.8 < hi["reads_per_s"] / lo["reads_per_s"] < 1.25
    assert 0.25 < hi["slot_efficiency"] < 0.37 and 0.2 < lo["slot_efficiency"] < 0.37
    assert hi["tags_in_beam"] > 20 * lo["tags_in_beam"]
    # lo: 6 of its 24 tags with tag-to-tag coupling on (the default) and the reader switching
    # port at round ends (the default), 7 without coupling, 10 on fixed 0.25 s dwells, though
    # round ends give more reads (median 580 against 548 per tag, all reliable tags inside
    # their CI either way); one tag is 0.04 of the share
    assert lo["reliable_share"] > 0.2 and hi["reliable_share"] < 0.5 * lo["reliable_share"]
    use = {u["density_per_m2"]: u["max_speed_cm_s"]
           for u in dens.highest_usable(dens.aggregate(cfg, res.stats.records))}
    assert use[10.0] >= 2.0 and use[400.0] == 0.0
    text = (out / "summary.md").read_text()
    assert "## Highest usable speed per density" in text and "| shelf |" in text
    for f in ("density_curve.png", "density_heatmap.png", "density_rates.png",
              "density.csv", "density_usable.csv"):
        assert (out / f).stat().st_size > 0
    again = run_study("density", "quick", out, engine="inline", config=cfg, progress=False)
    assert again.stats.n_run == 0 and again.stats.n_cached == 4
    assert json.loads((out / "config.json").read_text())["config"]["scenarios"] == [str(path)]


def test_monotone_fit_is_the_weighted_pool_adjacent_violators_fit():
    assert dens.monotone_fit([3, 2, 1], [1, 1, 1]) == [3, 2, 1]
    assert dens.monotone_fit([1, 3], [1, 1]) == [2, 2]
    assert dens.monotone_fit([1, 3], [3, 1]) == pytest.approx([1.5, 1.5])
    assert dens.monotone_fit([5, 1, 2, 3], [1, 1, 1, 1]) == [5, 2, 2, 2]
    rng = np.random.default_rng(0)
    for _ in range(50):  # non-increasing, and no non-increasing sequence is closer
        y, w = rng.random(6), rng.random(6) + 0.1
        f = np.array(dens.monotone_fit(list(y), list(w)))
        assert np.all(np.diff(f) <= 1e-12)
        cost = float(np.sum(w * (f - y) ** 2))
        for _ in range(20):
            g = np.sort(rng.random(6))[::-1]
            assert cost <= np.sum(w * (g - y) ** 2) + 1e-12
        assert np.isclose(np.sum(w * f), np.sum(w * y))  # pooling keeps the weighted mean


def test_bad_scenarios_and_options_are_one_line_errors(tmp_path, capsys):
    only = tmp_path / "explicit.toml"
    only.write_text('[[tags]]\nkind = "explicit"\ntags = [{ id = "x", pos_m = [1.0, 1.0, 1.0] '
                    "}]\n")
    cases = [
        (["trajectory", "--scenario", "single_v"], "--scenario applies to speed, density"),
        (["density", "--scenario", str(tmp_path / "nope.toml")], "--scenario"),
        (["density", "--scenario", str(only)], "no banner or shelf"),
        (["density", "--set", 'sessions=["S9/A"]'], "S9/A"),
        (["density", "--scenario", "single_v", "--set", "densities_per_m2=[1e7]"],
         "at most 200 × 200"),
    ]
    for argv, msg in cases:
        assert cli_main([*argv, "--out", str(tmp_path / "o"), "--no-progress"]) == 2, argv
        err = capsys.readouterr().err.strip()
        assert msg in err and len(err.splitlines()) == 1, (argv, err)
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_trial_parameters_survive_the_trial():
    # the engine keys a result by its parameters: building a trial's scenario leaves them be
    _, data = dens.scenario_data("single_v")
    before = json.dumps(data, sort_keys=True)
    sc = dens.build_scenario(data, 100.0, 4.0, {"reader.gen2.session": "S1"}, 3)
    assert json.dumps(data, sort_keys=True) == before
    assert sc.robot.speed_mps == pytest.approx(0.04) and sc.reader.gen2.session == "S1"
    assert np.isclose(sc.duration_s, dens.build_scenario(data, 100.0, 2.0, {}, 3).duration_s
                      / 2, rtol=0.05)


def test_densities_out_of_reach_are_left_out_and_named():
    cfg = dens.Config(scenarios=("single_v",), densities_per_m2=(10.0, 400.0, 1e7),
                      speeds_cm_s=(4.0,), sessions=("scenario",), rf_modes=("scenario",),
                      q_strategies=("scenario",), antennas=("all",), dwells_s=("scenario",),
                      max_tags=300)
    ts = dens.trials(cfg, 0)
    assert [t.params["density_per_m2"] for t in ts] == [10.0]
    out = dens.left_out(cfg)
    assert [(o[2], o[3].split(":")[0]) for o in out] == [(400.0, "396 tags > max_tags = 300"),
                                                         (1e7, "single_v")]
    assert "at most 200 × 200" in out[1][3]
    bad = cfg.model_copy(update={"antennas": ("9",)})  # the scenario or variant at fault
    with pytest.raises(dens.DensityStudyError, match="9"):
        dens.trials(bad, 0)
