"""Simulator fidelity: the real-data replicas and the real-vs-simulated statistics."""

import math

import numpy as np
import pytest

import scenarios
from relock.datasets import missing_reason, real_data_root
from relock.io import ReadTable
from scenarios.routes import polyline_length_m, route_polyline
from sim.studies import fidelity
from sim.studies.fidelity import FidelityError, Row

REAL_ROOT = real_data_root()
needs_real = pytest.mark.skipif(REAL_ROOT is None, reason=missing_reason())


def _table(t_s, pos_m, tag="a", antenna="1"):
    n = len(t_s)
    return ReadTable(
        tag=np.full(n, tag), antenna=np.full(n, antenna), t_s=np.asarray(t_s, float),
        phase_rad=np.zeros(n), freq_hz=np.full(n, 866e6), antenna_pos_m=np.asarray(pos_m, float),
        boresight=np.tile([0.0, 1.0, 0.0], (n, 1)),
    )


def _synthetic_dataset(yaw=0.3, shift=(5.0, -2.0), second="same"):
    """Two antennas' tracks past a line of tags (a straight pass 0.7 m from them), in a frame
    rotated by `yaw` and shifted; antenna 2 rides 0.44 m higher on the same drive ("same")
    or on another drive, 0.3 m further out and weaving ±10 cm ("other")."""
    c, s_ = np.cos(yaw), np.sin(yaw)
    Rm = np.array([[c, -s_], [s_, c]])
    t = np.arange(0.0, 150.0, 0.25)
    xy = np.stack([-1.0 + 0.015 * t, np.full_like(t, -0.7)], axis=1)
    rows = []
    weave = np.zeros_like(t) if second == "same" else -0.3 + 0.1 * np.sin(t / 15.0)
    for a, z, dy in (("1", 0.633, np.zeros_like(t)), ("2", 1.073, weave)):
        p = np.column_stack([(xy + np.column_stack([np.zeros_like(t), dy])) @ Rm.T + shift,
                             np.full(t.size, z)])
        b = np.tile(Rm @ [0.0, 1.0], (t.size, 1))
        rows.append((np.full(t.size, a), t, p, np.column_stack([b, np.zeros(t.size)])))
    ant, tt, pos, bore = (np.concatenate(x) for x in zip(*rows))
    tags_xy = np.stack([np.linspace(-0.6, 0.6, 5), np.zeros(5)], 1) @ Rm.T + shift
    truth = {f"T{i}": np.array([*tags_xy[i], 0.2 + 0.08 * i]) for i in range(5)}
    return ant, tt, pos, bore, truth


def test_replica_builder_keeps_the_geometry_and_is_frame_free():
    from scenarios.replica import replica_runs, tracks_from_reads

    ant, t, pos, bore, truth = _synthetic_dataset()
    runs = replica_runs(tracks_from_reads(ant, t, pos, bore), truth, "synthetic")
    assert len(runs) == 1 and runs[0].antennas == ("1", "2")  # one drive: one run
    sc = runs[0].scenario
    scenarios.check_scenario(sc)
    assert runs[0].port_groups == (("1", "2"),) and sc.reader.antenna_sequence == ("1", "2")
    heights = {a.id: a.height_m for a in sc.robot.antennas}
    assert heights == {"1": 0.633, "2": 1.073, "3": 1.528, "4": 1.928}
    assert all(a.side == "left" and a.tilt_deg == 0.0 for a in sc.robot.antennas)
    tags = scenarios.tag_layout(sc, np.random.default_rng(0))
    assert len(tags.ids) == 50  # the banner's 50, the dataset's 5 at their true places
    got = {i: np.asarray(p) for i, p in zip(tags.ids, tags.pos_m) if i in truth}
    for i in truth:
        for j in truth:  # distances between the tags are kept
            assert np.linalg.norm(got[i] - got[j]) == pytest.approx(
                np.linalg.norm(truth[i] - truth[j]), abs=2e-4)
    (b,) = sc.space.banners
    assert (b.width_m, b.height_m, b.stand) == (2.0, 0.5, False)  # wider than tall
    assert all(abs(p[1] - 3.5) < 1e-3 for p in got.values())  # the tag plane at y = 3.5
    xy = route_polyline(sc.route)
    d = 3.5 - xy[:, 1]  # the base: 0.7 m from the tag line and the 6 cm mast offset behind
    assert np.median(d) == pytest.approx(0.7 + 0.06, abs=0.01)
    assert polyline_length_m(xy) == pytest.approx(0.015 * 149.75, rel=0.03)
    assert sc.robot.speed_mps == pytest.approx(0.015, rel=0.03)
    # the same data in another frame: the same replica
    ant2, t2, pos2, bore2, truth2 = _synthetic_dataset(yaw=-1.2, shift=(-3.0, 7.0))
    sc2 = replica_runs(tracks_from_reads(ant2, t2, pos2, bore2), truth2, "synthetic")[0].scenario
    np.testing.assert_allclose(route_polyline(sc2.route), xy, atol=2e-3)
    assert sc2.tags == sc.tags


def test_replica_builder_drives_separate_passes_separately():
    from scenarios.replica import replica_runs, tracks_from_reads

    ant, t, pos, bore, truth = _synthetic_dataset(second="other")
    runs = replica_runs(tracks_from_reads(ant, t, pos, bore), truth, "two_passes")
    assert [r.antennas for r in runs] == [("1",), ("2",)]
    assert all(r.port_groups == (("1", "2"),) for r in runs)  # each with its reader
    d = [np.median(3.5 - route_polyline(r.scenario.route)[:, 1]) for r in runs]
    assert 0.2 < d[1] - d[0] < 0.4  # the second drive 0.3 m further out, weaving


@needs_real
def test_builtin_replicas_are_the_builders_output():
    """scenarios/builtin/real_*.toml = `testbed fidelity --write-builtins` of the real data."""
    from scenarios.replica import builtin_scenario

    for ds in fidelity.datasets_in(REAL_ROOT):
        real, truth = fidelity.load_real(REAL_ROOT / ds)
        want = builtin_scenario(fidelity.replica_of(real, truth, ds), f"real_{ds.lower()}")
        assert scenarios.load(f"real_{ds.lower()}") == want, ds


def test_row_flags_beyond_30_percent():
    assert Row("x", 100.0, 131.0).flag and Row("x", 100.0, 69.0).flag
    assert not Row("x", 100.0, 129.0).flag and not Row("x", 100.0, 71.0).flag
    assert not Row("x", math.nan, 5.0).flag and math.isnan(Row("x", 0.0, 1.0).rel_diff)
    assert Row("x", 2.0, 3.0).ratio == pytest.approx(1.5) and math.isnan(Row("x", 0.0, 1.0).ratio)


def test_phase_noise_statistic_recovers_white_noise_on_uneven_reads():
    """The read-to-read noise of a track moving at 1.5 cm/s with a reader's bursty timing."""
    rng = np.random.default_rng(0)
    gaps = np.where(rng.random(3000) < 0.5, 0.03, 0.3) * rng.uniform(0.5, 1.5, 3000)
    t = np.cumsum(gaps)
    x = 0.015 * t
    pos = np.column_stack([x, np.zeros_like(x), np.full_like(x, 0.6)])
    d = np.hypot(x - x.mean(), 0.7)
    for sigma in (0.0, 0.02, 0.1):
        phase = np.mod(4 * np.pi / (299792458.0 / 866e6) * d + rng.normal(0, sigma, t.size),
                       2 * np.pi)
        tab = _table(t, pos)
        tab = ReadTable(tag=tab.tag, antenna=tab.antenna, t_s=tab.t_s, phase_rad=phase,
                        freq_hz=tab.freq_hz, antenna_pos_m=tab.antenna_pos_m,
                        boresight=tab.boresight)
        got = fidelity.phase_noise_rad(tab, "1", ["a"])
        assert got == pytest.approx(sigma, rel=0.1, abs=0.002), sigma


def test_track_stats_and_longest_pass_on_a_synthetic_track():
    # 101 reads, 1 cm apart along x over 1 m, 0.5 s apart; then a 30 s gap and 5 more reads
    t = np.r_[np.arange(101) * 0.5, 80.0 + np.arange(5) * 0.5]
    x = np.r_[np.arange(101) * 0.01, 2.0 + np.arange(5) * 0.01]
    pos = np.column_stack([x, np.zeros_like(x), np.full_like(x, 0.6)])
    kept = fidelity.longest_passes(_table(t, pos))
    assert len(kept.t_s) == 101 and kept.t_s.max() == pytest.approx(50.0)
    st = fidelity.track_stats(kept)[("a", "1")]
    assert st.length_m == pytest.approx(1.0) and st.rate_per_m == pytest.approx(101.0)
    assert st.speed_mps == pytest.approx(0.02) and np.allclose(st.gaps_s, 0.5)
    stats = fidelity.statistics(kept, {"a": np.zeros(3)}, ["1"], estimate=False)
    assert stats["ant 1: gap p50 cm"] == pytest.approx(1.0)
    assert stats["ant 1: tags read [%]"] == 100.0


def test_replica_seed_draws_the_random_parts_again_and_keeps_the_geometry():
    ant, t, pos, bore, truth = _synthetic_dataset()
    table = ReadTable(tag=np.full(len(t), "T0"), antenna=ant, t_s=t, phase_rad=np.zeros(len(t)),
                      freq_hz=np.full(len(t), 866e6), antenna_pos_m=pos, boresight=bore)
    built = fidelity.replica_of(table, truth, "synthetic")
    again = fidelity.replica_of(table, truth, "synthetic")
    other = fidelity.replica_of(table, truth, "synthetic", seed=7)
    assert again[0].scenario == built[0].scenario  # the built-in draw is fixed
    a = {tg.id: tg for tg in built[0].scenario.tags[0].tags}
    b = {tg.id: tg for tg in other[0].scenario.tags[0].tags}
    for i in truth:  # the dataset's tags stay where they are; their dipoles are drawn again
        assert a[i].pos_m == b[i].pos_m
    assert any(a[i].dipole != b[i].dipole for i in truth)
    assert other[0].scenario.route == built[0].scenario.route
    assert other[0].scenario.seed == 7 != built[0].scenario.seed


def test_bad_dataset_is_a_clear_error(tmp_path, capsys):
    with pytest.raises(FidelityError, match="reads.csv"):
        fidelity.load_real(tmp_path)
    (tmp_path / "SBH_S").mkdir()
    assert fidelity.cli_main(["--real-root", str(tmp_path), "--dataset", "SBH_S",
                              "--no-estimate", "--out", str(tmp_path / "out")]) == 2
    assert "reads.csv" in capsys.readouterr().err
    assert fidelity.cli_main(["--real-root", str(tmp_path), "--dataset", "nope",
                              "--out", str(tmp_path / "out")]) == 2
    assert "--dataset nope: no such folder" in capsys.readouterr().err
    assert fidelity.cli_main(["--real-root", str(tmp_path), "--dataset", "SBH_S",
                              "--replica-seed", "-1", "--out", str(tmp_path / "out")]) == 2
    assert "--replica-seed -1: allowed 0 to 4294967295" in capsys.readouterr().err
    with pytest.raises(FidelityError, match="replica_seed"):
        fidelity.compare(tmp_path / "SBH_S", replica_seed=-3)
    assert not (tmp_path / "out").exists()


@needs_real
@pytest.mark.slow
def test_s_replica_reads_like_the_real_run():
    """Whole S replica (≈ 3 s of reader time): the read statistics are in the real regime."""
    table = fidelity.compare(REAL_ROOT / "SBH_S", estimate=False, pose_source="gt")
    v = {r.name: r for r in table.rows}
    for a in ("1", "2"):
        r = v[f"ant {a}: reads/tag/m (median)"]
        assert 0.5 < r.sim / r.real < 2.0, r
        assert v[f"ant {a}: tags read [%]"].sim >= 80.0  # both antennas read most tags
        g = v[f"ant {a}: gap p50 s"]
        assert 0.5 < g.sim / g.real < 2.0, g
    r = v["ant 1: track length m (median)"]
    assert 0.5 < r.sim / r.real < 2.0, r
    assert math.isnan(v["RSSI p50 dBm"].real) and -90 < v["RSSI p50 dBm"].sim < -20
    assert "SBH_S" in table.format()


@needs_real
@pytest.mark.slow
def test_vertical_replica_upper_antenna_reads_few_low_tags_as_in_reality():
    """The paper's Fig. 15 on the real vertical banner and on its replica (two readers)."""
    table = fidelity.compare(REAL_ROOT / "SBV_V", estimate=False, pose_source="gt")
    v = {r.name: r for r in table.rows}
    for side in ("real", "sim"):
        low4 = getattr(v["ant 4: reads per low tag (median)"], side)
        high4 = getattr(v["ant 4: reads per high tag (median)"], side)
        low1 = getattr(v["ant 1: reads per low tag (median)"], side)
        assert low4 < 0.5 * high4 and low4 < 0.5 * low1, side
    for a in "1234":
        r = v[f"ant {a}: reads/tag/m (median)"]
        assert 0.5 < r.sim / r.real < 2.0, r


def test_simulated_tracks_are_cut_to_the_stretch_the_real_file_covers():
    """A real file that holds only the second half of a pass keeps only the simulated reads
    of that half of the route (like with like: the authors cut some files short)."""
    from scenarios.replica import replica_runs, tracks_from_reads

    ant, t, pos, bore, truth = _synthetic_dataset()
    run = replica_runs(tracks_from_reads(ant, t, pos, bore), truth, "cut")[0]
    half = (ant == "1") & (t > 75.0)  # the real file of (T0, 1): the second half only
    real = ReadTable(tag=np.full(half.sum(), "T0"), antenna=ant[half], t_s=t[half],
                     phase_rad=np.zeros(half.sum()), freq_hz=np.full(half.sum(), 866e6),
                     antenna_pos_m=pos[half], boresight=bore[half])
    win = fidelity.file_windows(real, run)
    route = route_polyline(run.scenario.route)
    length = polyline_length_m(route)
    (a, b), = win.values()
    assert a == pytest.approx(length / 2, abs=0.1) and b == pytest.approx(length, abs=0.1)
    # simulated reads of (T0, 1) and (T1, 1) all along the route (antenna 6 cm off it)
    n = len(route)
    sim_pos = np.column_stack([route[:, 0], route[:, 1] + 0.06, np.full(n, 0.633)])
    sim = ReadTable(tag=np.r_[np.full(n, "T0"), np.full(n, "T1")], antenna=np.full(2 * n, "1"),
                    t_s=np.r_[np.arange(n), np.arange(n)] * 1.0, phase_rad=np.zeros(2 * n),
                    freq_hz=np.full(2 * n, 866e6), antenna_pos_m=np.r_[sim_pos, sim_pos],
                    boresight=np.tile([0.0, 1.0, 0.0], (2 * n, 1)))
    keep = fidelity._in_windows(sim, win, run)
    assert not keep[n:].any()  # (T1, 1) has no real file: dropped
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(route, axis=0), axis=1))]
    np.testing.assert_array_equal(keep[:n], (s >= a - 0.05) & (s <= b + 0.05))
