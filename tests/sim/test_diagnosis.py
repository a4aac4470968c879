"""The run summary (`sim.outputs.diagnosis`) and tag zones on small tables with known answers."""

from types import SimpleNamespace

import numpy as np
import pytest

from sim.outputs import diagnosis, paper_tables, zones
from sim.outputs import evaluation as ev

C0 = diagnosis.C0_M_S
FREQ_HZ = 866.3e6
QUARTER_M = C0 / FREQ_HZ / 4


def _est(rows):
    cols = ["tag", "antenna", "x", "y", "z", "ci_x", "ci_y", "ci_z", "reliable", "status"]
    return SimpleNamespace(**{c: np.array([r[i] for r in rows]) for i, c in enumerate(cols)})


def _reads(tags, antenna, t_s, pos_m):
    return SimpleNamespace(tag=np.asarray(tags), antenna=np.asarray(antenna),
                           t_s=np.asarray(t_s, float), freq_hz=np.full(len(t_s), FREQ_HZ),
                           antenna_pos_m=np.asarray(pos_m, float))


def _facts(truth, pos, reads, *, speed=0.1, zone=None, dwell_s=0.25):
    T = len(truth)
    return diagnosis.RunFacts(
        truth_tags=np.asarray(truth), truth_pos_m=np.asarray(pos, float),
        zone=np.zeros(T, int) if zone is None else zone, zone_names=["all"],
        reads=reads, route_xy_m=np.array([[0.0, 0.0], [10.0, 0.0]]), speed_mps=speed,
        ports=4, dwell_s=dwell_s, min_reads=8, gap_fraction=1.0, max_gap_s=10.0,
        ci_threshold_m=1.0)


def _drive(tag, v_mps, dt_s, n):
    """n reads of `tag` by antenna 1 every dt_s while it drives along x at v_mps."""
    t = np.arange(n) * dt_s
    pos = np.c_[v_mps * t, np.zeros(n), np.full(n, 1.0)]
    return [tag] * n, ["1"] * n, t, pos


def _join(*parts):
    return _reads(*(np.concatenate([np.asarray(p[k]) for p in parts]) for k in range(4)))


TRUTH = np.array(["a", "b", "c"])
POS = np.array([[1.0, 1.0, 1.0], [2.0, 1.0, 0.4], [3.0, 1.0, 1.8]])


def test_counts_headline_and_not_heard_are_exact():
    est = _est([
        ("a", "1", 1.1, 1.0, 1.0, 0.2, 0.2, 0.2, True, "ok"),         # 10 cm, inside its CI
        ("a", "fused", 1.0, 1.0, 1.3, 0.1, 0.1, 0.2, True, "ok"),     # 30 cm, z outside
        ("b", "1", 2.0, 1.0, 0.4, 0.1, 0.1, 3.0, False, "ok"),        # CI too wide
        ("b", "fused", 2.0, 1.1, 0.4, 0.2, 0.2, 0.2, True, "ok"),     # 10 cm, inside
    ])  # tag c: no row (never heard)
    reads = _join(_drive("a", 0.01, 0.1, 20), _drive("b", 0.01, 0.1, 20))
    s = diagnosis.diagnose(est, _facts(TRUTH, POS, reads))
    h = s["headline"]
    assert (h["tags"], h["heard"], h["reliable"]) == (3, 2, 2)
    assert h["reliable_mean_m"] == pytest.approx(0.2)
    assert h["coverage_xyz"] == pytest.approx(0.5)
    assert s["tags"]["counts"] == {"reliable": 2, "not heard": 1}
    # tracks: 3 tags × 1 antenna; a's reliable, b's too wide, c's not heard
    assert s["tracks"]["n"] == 3
    assert s["tracks"]["counts"] == {"reliable": 1, diagnosis.WIDE_CI: 1, "not heard": 1}
    assert [g["tags"] for g in s["by_height"]] == [1, 1, 1]
    assert [g["reliable"] for g in s["by_height"]] == [1, 1, 0]
    text = diagnosis.summary_text("mine", s)
    assert text.splitlines()[0].startswith("mine: 2 of 3 tags reliable (CI95 ≤ 1.00 m), mean "
                                           "error 20.0 cm")
    assert any("of tags not heard" in x["text"] for x in s["hints"])


@pytest.mark.parametrize("status", ["ok", "z_side_assumed", "side_inferred", "z_given"])
def test_a_trusted_status_with_a_wide_ci_counts_as_solved_ci_too_wide(status):
    """Every status relock trusts is one category when its CI is too wide, not a status of
    its own beside the real failures."""
    est = _est([("a", "1", 1.0, 1.0, 1.0, 0.1, 0.1, 3.0, False, status),
                ("a", "fused", 1.0, 1.0, 1.0, 0.1, 0.1, 3.0, False, status)])
    s = diagnosis.diagnose(est, _facts(TRUTH[:1], POS[:1], _join(_drive("a", 0.01, 0.1, 20))))
    assert s["tags"]["counts"] == {"reliable": 0, diagnosis.WIDE_CI: 1}
    assert s["tracks"]["counts"] == {"reliable": 0, diagnosis.WIDE_CI: 1}


@pytest.mark.parametrize("v_mps, too_fast", [(0.30, True), (0.02, False)])
def test_speed_hint_is_lambda_over_four_per_read_interval(v_mps, too_fast):
    dt = 1.0  # one read of the tag per second on its antenna (4 ports × 0.25 s)
    reads = _join(_drive("a", v_mps, dt, 40), _drive("b", v_mps, dt, 40))
    est = _est([(t, a, np.nan, np.nan, np.nan, np.inf, np.inf, np.inf, False, "too_few_reads")
                for t in ("a", "b") for a in ("1", "fused")])
    s = diagnosis.diagnose(est, _facts(TRUTH[:2], POS[:2], reads, speed=v_mps))
    sp = s["speed"]
    assert sp["too_fast"] is too_fast
    if too_fast:  # every pair is 30 cm apart > λ/4: the limit is λ/4 per second exactly
        assert sp["split_share"] == 1.0
        assert sp["max_speed_mps"] == pytest.approx(QUARTER_M / dt, rel=1e-12)
        first = s["hints"][0]
        assert first["category"] == "speed" and f"drive ≤ {QUARTER_M:.3f} m/s" in first["text"]
        assert "4 ports × 0.25 s dwell" in first["text"]
        # a reader switching port at round ends has no dwell to shorten
        s2 = diagnosis.diagnose(est, _facts(TRUTH[:2], POS[:2], reads, speed=v_mps,
                                            dwell_s=float("nan")))
        text = s2["hints"][0]["text"]
        assert "one inventory round each" in text and "antenna_dwell_s" not in text
    else:
        assert sp["split_share"] == 0.0 and not any(h["category"] == "speed"
                                                     for h in s["hints"])


def test_tags_at_the_antennas_height_are_named_as_the_cause():
    truth = np.array([f"t{i}" for i in range(10)])
    z = np.r_[np.full(5, 1.02), np.full(5, 2.0)]  # five at the antenna's height (1 m)
    pos = np.c_[np.arange(10.0), np.ones(10), z]
    parts = [_drive(t, 0.01, 0.1, 30) for t in truth]
    rows = [(t, "1", *pos[i], 0.1, 0.1, 0.1, True, "ok") if i >= 5 else
            (t, "1", *pos[i], np.inf, np.inf, np.inf, False, "degenerate_geometry")
            for i, t in enumerate(truth)]
    s = diagnosis.diagnose(_est(rows), _facts(truth, pos, _join(*parts)))
    hint = next(h for h in s["hints"] if h["category"] == "degenerate_geometry")
    assert hint["scope"] == "tracks" and "antenna's own height" in hint["text"]


def test_zones_split_faces_and_pool_beyond_the_limit():
    # two banners side by side facing −y, one behind them facing +y, a shelf top facing up
    ids = [f"front_{i}" for i in range(6)] + [f"back_{i}" for i in range(3)] + ["top_0"]
    pos = np.r_[np.c_[np.linspace(3, 5, 6), np.full(6, 3.5), np.ones(6)],
                np.c_[np.linspace(3, 4, 3), np.full(3, 3.52), np.ones(3)], [[1.0, 1.0, 1.0]]]
    n = np.r_[np.tile([0.0, -1.0, 0.0], (6, 1)), np.tile([0.0, 1.0, 0.0], (3, 1)),
              [[0.0, 0.0, 1.0]]]
    z = zones.zones(np.array(ids), pos, n)
    assert len(z) == 3
    names = [z.names[k] for k in z.zone]
    assert names[0].startswith("front, facing −y, y = 3.50 m")
    assert names[6].startswith("back, facing +y") and names[9].startswith("top, facing up")
    assert z.axis_label[z.zone[0]] == "x [m]"
    # a face along y (normal −x) is drawn against y
    zz = zones.zones(np.array(["w0", "w1"]), np.array([[0.1, 1.0, 1.0], [0.1, 2.0, 1.0]]),
                     np.tile([1.0, 0.0, 0.0], (2, 1)))
    assert zz.axis_label == ["y [m]"] and np.allclose(zz.axis[0], [0.0, 1.0, 0.0])
    # planes 1 m apart with the same normal are separate faces; beyond MAX_ZONES, pooled
    k = zones.MAX_ZONES + 3
    many = zones.zones(np.array([f"r{i}" for i in range(k)]),
                       np.c_[np.zeros(k), np.arange(k, dtype=float), np.ones(k)],
                       np.tile([0.0, -1.0, 0.0], (k, 1)))
    assert len(many) == zones.MAX_ZONES and many.names[-1] == "other tags (4)"


def _run(name, exp):
    est = _est([("a", "1", 1.1, 1.0, 1.0, 0.2, 0.2, 0.2, True, "ok"),
                ("a", "fused", 1.0, 1.0, 1.3, 0.1, 0.1, 0.2, True, "ok")])
    m = ev.evaluate_method(est, TRUTH, POS)
    rep = {"ci_threshold_m": 1.0, "scenario": {"name": name, "duration_s": 10.0},
           "counts": {"n_tags": 3}, "methods": {"paper": m, "ours": m},
           "slam": {"ate_rmse_m": 0.02, "heading_rmse_deg": 0.25},
           "timing": {"phases_s": {}, "locate_per_antenna_s": {"paper": {"1": 0.5}},
                      "fusion_s": {"paper": 0.01, "ours": 0.2}}}
    return ev.RunSummary(name, exp, rep)


def test_published_figures_only_on_the_papers_replicas():
    published_all = f"{paper_tables.FUSED_ALL[0]:.1f}"
    mine = ev.tables_text([_run("my_shelf", None)])
    assert "paper mean" not in mine and "Table I " not in mine and "—" not in mine.split(
        "Loop")[0]
    assert published_all not in mine and "All runs" not in mine
    assert "Error per antenna and fused" in mine and "scenario" in mine
    # one replica: its published row, no pooled row
    one = ev.tables_text([_run("side2side_s", ("Side2Side", "S"))])
    assert "paper mean" in one and "All runs" not in one
    # two replicas: pooled rows, but the published pooled figures need the whole campaign
    two = ev.tables_text([_run("side2side_s", ("Side2Side", "S")),
                          _run("single_v", ("Single", "V"))])
    assert "All runs" in two and published_all not in two
    six = ev.tables_text([_run(f"r{i}", e) for i, e in enumerate(paper_tables.EXPERIMENTS)])
    assert published_all in six


def test_not_converged_with_many_reads_is_not_blamed_on_few_reads():
    # a's track: 200 reads over 2 m at a slow drive (no λ/4 gaps), not converged; b's track
    # of the same length is solved. The hint must not claim few reads or a short path.
    est = _est([("a", "1", np.nan, np.nan, np.nan, np.inf, np.inf, np.inf, False,
                 "not_converged"),
                ("b", "1", 2.0, 1.0, 0.4, 0.1, 0.1, 3.0, False, "ok")])
    reads = _join(_drive("a", 0.01, 1.0, 200), _drive("b", 0.01, 1.0, 200))
    pos = np.array([[1.0, 1.0, 0.3], [2.0, 1.0, 0.4]])  # both well below the antenna
    s = diagnosis.diagnose(est, _facts(TRUTH[:2], pos, reads))
    hint = [x["text"] for x in s["hints"] if "not_converged" in x["text"]]
    assert hint and "not few" in hint[0] and "too little path" not in hint[0]
