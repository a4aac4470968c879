"""Priors a user knows (tag side, floor, tag height), straight aisles with a known height,
the side inferred from the geometry, the basin check and "say why" (issue 18).

Each prior: exact recovery on noise-free reads, and a Monte-Carlo coverage test where it
makes a statistical claim (the CI95 of a fixed-height fit)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import relock
from relock import RELIABLE_STATUSES, LocateConfig, LocateError, synth
from relock.basin import basin_check
from relock.cli import main
from relock.config import BasinConfig, CalibrationConfig, WrappedConfig
from relock.core import resolve_floor
from relock.diagnose import score
from relock.fit import solve_problems
from relock.io import EstimateTable, read_estimates, write_read_table
from relock.problems import prepare
from relock.reliability import ci_and_cov

#: the unwrapped path alone (the rules for reads farther apart than lambda/4 there)
NO_WRAPPED = LocateConfig(wrapped=WrappedConfig(enabled=False))
WRAPPED = LocateConfig(wrapped=WrappedConfig(enabled=True))

#: calibrated CI without the pose, height and path-shape floors: residual noise only, so
#: its coverage is a statistical claim about the sandwich alone (on i.i.d. noise: ~95 %)
NO_FLOORS = CalibrationConfig(pose_sigma_m=0.0, height_sigma_m=0.0, shape_sigma_m=0.0)


def _rail(n_pos: int = 300, z_m: float = 0.8) -> tuple[np.ndarray, np.ndarray]:
    """A 3 m straight pass along +x, antenna z_m high, boresight horizontal to +y."""
    base, hd = synth.straight_path(n_pos, 3.0)
    return synth.mount(base, hd, np.array([0.0, 0.0, z_m]), synth.tilted_boresight(0.0))


def _xyz(est, fused: bool = False):
    m = (np.asarray(est.antenna) == "fused") == fused
    return (np.stack([est.x, est.y, est.z], 1)[m], np.stack([est.ci_x, est.ci_y, est.ci_z], 1)[m],
            np.asarray(est.status)[m], np.asarray(est.reliable)[m])


RAIL_TAGS = np.array([[1.0, 1.0, 0.8], [1.5, 0.7, 0.8], [2.2, 1.5, 0.8], [0.8, 1.2, 0.8]])


def test_tag_z_on_a_straight_rail_noise_free_exact():
    """A straight pass alone cannot place a tag (a circle about the path); with the tags'
    height known, along-path and distance-from-path are exact, ci_z is 0, "z_given"."""
    pos, bore = _rail()
    tb = synth.simulate_reads(RAIL_TAGS, pos, bore, rng=np.random.default_rng(0), sigma_rad=0.0)
    free = relock.locate(tb)
    assert not free.reliable.any() and (free.status == "degenerate_geometry").all()
    for kw in ({"method": "ours"}, {"ci_method": "paper"}):
        est = relock.locate(tb, tag_z_m=0.8, **kw)
        for fused in (False, True):
            xyz, ci, st, _ = _xyz(est, fused)
            assert np.abs(xyz - RAIL_TAGS).max() < 1e-4
            assert (st == "z_given").all() and (ci[:, 2] == 0).all()
            assert (xyz[:, 2] == 0.8).all()      # exactly the prior: its CI is 0
    # the CLI says so too
    assert "z_given" in RELIABLE_STATUSES


def test_tag_z_is_reported_exactly_on_noisy_reads():
    """With the height known, every row (per antenna and fused, through the basin check's
    profiles) reports z as the prior itself, not a float near it: its CI is 0."""
    pos, bore = _rail()
    tb = synth.simulate_reads(RAIL_TAGS, pos, bore, rng=np.random.default_rng(3),
                              sigma_rad=0.15)
    est = relock.locate(tb, tag_z_m=0.8)
    z = np.asarray(est.z)
    assert np.isfinite(z).all() and (z == 0.8).all(), z - 0.8
    assert (np.asarray(est.ci_z) == 0).all()


@pytest.mark.slow
@pytest.mark.parametrize("ci_method", ["paper", "calibrated"])
def test_tag_z_ci_covers_95_percent(ci_method):
    """Monte Carlo, 600 tags at the antenna's height, sigma 0.1 rad: the x-y CI95 of the
    fixed-height fit (plain, or calibrated without its floors) covers the truth 93-97 %."""
    pos, bore = _rail(200)
    rng = np.random.default_rng(11)
    n = 600
    tags = np.column_stack([rng.uniform(1.0, 2.0, n), rng.uniform(0.6, 1.6, n), np.full(n, 0.8)])
    tb = synth.simulate_reads(tags, pos, bore, rng=rng, sigma_rad=0.1,
                              tag_ids=[f"T{i:04d}" for i in range(n)])
    cfg = LocateConfig(calibration=NO_FLOORS, basin=BasinConfig(enabled=False))
    est = relock.locate(tb, fuse="none", ci_method=ci_method, config=cfg, tag_z_m=0.8)
    xyz, ci, st, _ = _xyz(est)
    order = np.argsort(np.asarray(est.tag)[np.asarray(est.antenna) != "fused"])
    err = np.abs(xyz[order] - tags)
    cover = np.mean(err <= ci[order], axis=0)
    assert np.all((cover[:2] >= 0.93) & (cover[:2] <= 0.97)), cover
    assert (st == "z_given").all() and np.all(err[:, 2] == 0.0)


def test_tag_z_wrong_side_of_floor_and_bad_values_refused():
    with pytest.raises(LocateError, match="below floor"):
        LocateConfig(floor_z_m=1.0, tag_z_m=0.5)
    with pytest.raises(LocateError, match="tag_z_m"):
        LocateConfig(tag_z_m=float("nan"))
    pos, bore = _rail()
    tb = synth.simulate_reads(RAIL_TAGS, pos, bore, rng=np.random.default_rng(0), sigma_rad=0.0)
    with pytest.raises(LocateError, match="paper"):
        relock.locate(tb, method="paper", tag_z_m=0.8)
    with pytest.raises(LocateError, match="tag_side"):
        relock.locate(tb, tag_side="left")
    with pytest.raises(LocateError, match="method"):
        relock.locate(tb, method="magic")


def _one_height_s(elev_deg: float = 0.0):
    base, hd = synth.s_path(200, 3.0, 0.4, 1.0)
    return synth.mount(base, hd, np.array([0.0, 0.0, 1.0]), synth.tilted_boresight(elev_deg))


BELOW = np.array([[1.0, 1.2, 0.5], [2.0, 1.5, 0.3], [1.5, 1.0, 0.6]])


def test_tag_side_below_noise_free_exact_and_reliable():
    """A horizontal boresight cannot tell z from its mirror about the antenna height: with
    no side given, 'above' is assumed and the z CI reaches the mirror; with tag_side
    'below' the estimate is exact and the CI is the fit's own."""
    pos, bore = _one_height_s()
    tb = synth.simulate_reads(BELOW, pos, bore, rng=np.random.default_rng(1), sigma_rad=0.0)
    none = relock.locate(tb, fuse="none", ci_method="paper", floor_z_m=-5.0)
    xyz, ci, st, _ = _xyz(none)
    assert (st == "z_side_assumed").all() and np.all(xyz[:, 2] > 1.0)
    assert np.all(ci[:, 2] >= 2.0 * (xyz[:, 2] - 1.0) - 1e-9)
    for kw in ({"ci_method": "paper"}, {}):
        est = relock.locate(tb, fuse="none", tag_side="below", **kw)
        xyz, ci, st, rel = _xyz(est)
        assert np.abs(xyz - BELOW).max() < 1e-3, xyz - BELOW
        assert (st == "ok").all()


@pytest.mark.slow
def test_tag_side_below_calibrated_ci_covers():
    """Monte Carlo, 400 tags below a horizontal antenna on an S path (sigma 0.1 rad): with
    the side given the calibrated CI (no floors) covers every axis 92-98 %."""
    pos, bore = _one_height_s()
    rng = np.random.default_rng(5)
    n = 400
    tags = np.column_stack([rng.uniform(1.0, 2.0, n), rng.uniform(0.9, 1.5, n),
                            rng.uniform(0.2, 0.7, n)])
    tb = synth.simulate_reads(tags, pos, bore, rng=rng, sigma_rad=0.1,
                              tag_ids=[f"T{i:04d}" for i in range(n)])
    cfg = LocateConfig(calibration=NO_FLOORS, basin=BasinConfig(enabled=False), arc_ci=False)
    est = relock.locate(tb, fuse="none", config=cfg, tag_side="below")
    xyz, ci, st, _ = _xyz(est)
    err = np.abs(xyz - tags)
    cover = np.mean(err <= ci, axis=0)
    assert np.all((cover >= 0.92) & (cover <= 0.98)), cover


def test_floor_decides_the_side_and_says_so():
    """One horizontal antenna 0.6 m high, a tag at 1.5 m: its mirror (-0.3 m) is under the
    floor, so the side is decided: exact, no mirror in the CI, status "side_inferred";
    without a floor the side stays assumed."""
    base, hd = synth.s_path(200, 3.0, 0.4, 1.0)
    pos, bore = synth.mount(base, hd, np.array([0.0, 0.0, 0.6]), synth.tilted_boresight(0.0))
    tag = np.array([[1.5, 1.2, 1.5]])
    tb = synth.simulate_reads(tag, pos, bore, rng=np.random.default_rng(2), sigma_rad=0.0)
    est = relock.locate(tb, fuse="none", ci_method="paper", floor_z_m=0.0)
    xyz, ci, st, _ = _xyz(est)
    assert st[0] == "side_inferred" and np.abs(xyz - tag).max() < 1e-3 and ci[0, 2] < 1e-6
    est = relock.locate(tb, fuse="none", ci_method="paper", config=LocateConfig(floor_auto=False))
    assert _xyz(est)[2][0] == "z_side_assumed"


def test_floor_auto_only_when_every_antenna_is_above_it():
    pos, bore = _one_height_s()
    tb = synth.simulate_reads(BELOW, pos, bore, rng=np.random.default_rng(1), sigma_rad=0.0)

    assert resolve_floor(LocateConfig(), tb).floor_z_m == 0.0
    low = dataclasses.replace(tb, antenna_pos_m=tb.antenna_pos_m - np.array([0, 0, 2.0]))
    assert resolve_floor(LocateConfig(), low).floor_z_m is None
    assert resolve_floor(LocateConfig(floor_auto=False), tb).floor_z_m is None
    assert resolve_floor(LocateConfig(tag_z_m=0.4), tb).floor_z_m is None


def test_side_inferred_for_an_antenna_from_the_joint_row():
    """Two horizontal antennas 0.6 and 1.6 m high on an S path, a tag at 1.1 m between them:
    each antenna alone cannot tell its side, the joint fit can: both per-antenna rows are
    solved on the side the joint row decides (exact without noise, "side_inferred")."""
    base, hd = synth.s_path(200, 3.0, 0.4, 1.0)
    tags = np.array([[1.5, 1.3, 1.1], [1.0, 1.1, 1.25]])
    tabs = []
    for a, h in (("1", 0.6), ("2", 1.6)):
        pos, bore = synth.mount(base, hd, np.array([0.0, 0.0, h]), synth.tilted_boresight(0.0))
        tabs.append(synth.simulate_reads(tags, pos, bore, rng=np.random.default_rng(3),
                                         sigma_rad=0.0, antenna_id=a))
    tb = synth.concat(tabs)
    est = relock.locate(tb, config=LocateConfig(floor_auto=False))
    xyz, ci, st, _ = _xyz(est)
    order = np.lexsort((np.asarray(est.antenna)[est.antenna != "fused"],
                        np.asarray(est.tag)[est.antenna != "fused"]))
    assert (st == "side_inferred").all(), st
    assert np.abs(xyz[order] - np.repeat(tags, 2, axis=0)).max() < 1e-3
    fxyz, _, fst, _ = _xyz(est, fused=True)
    assert np.abs(fxyz - tags).max() < 1e-3 and (fst == "ok").all()


def test_basin_check_finds_the_better_basin_of_a_trapped_solve():
    """A solve held at a wrong height (z bound 0.6 m above the truth) is not the minimum:
    the basin check profiles heights with x-y re-solved and returns a plausible point that
    fits better, within 5 cm of the truth (noise 0.05 rad)."""

    pos, bore = _one_height_s(30.0)
    tag = np.array([[1.5, 1.2, 1.5]])
    tb = synth.simulate_reads(tag, pos, bore, rng=np.random.default_rng(4), sigma_rad=0.05)
    cfg = LocateConfig(floor_z_m=0.0)
    pr = prepare(tb, cfg)
    zt = np.array([[2.1, 2.1]])
    out = solve_problems(pr.probs, cfg.solver, z_bounds=zt)
    ci, cov = ci_and_cov(out, cfg, "calibrated")
    bc = basin_check(out, cov, ci, cfg, np.ones(1, bool), None, np.ones(1, bool))
    assert np.all(np.isfinite(bc.better)) and np.abs(bc.better[0] - tag[0]).max() < 0.05


def test_basin_check_widens_a_ci_that_a_flat_valley_does_not_reach():
    """A nearly straight pass (2 cm wiggle) and a tag whose other circle point fits as
    well: the calibrated CI after the basin check reaches the truth on every axis."""
    base, hd = synth.s_path(300, 3.0, 0.02, 1.0)
    pos, bore = synth.mount(base, hd, np.array([0.0, 0.0, 1.0]), synth.tilted_boresight(0.0))
    tag = np.array([[1.5, 1.0, 0.7]])
    tb = synth.simulate_reads(tag, pos, bore, rng=np.random.default_rng(6), sigma_rad=0.1)
    est = relock.locate(tb, fuse="none", tag_side="below", floor_z_m=0.0)
    xyz, ci, st, rel = _xyz(est)
    assert np.all(np.abs(xyz[0] - tag[0]) <= ci[0]), (xyz - tag, ci)


def _jittered_sparse_pass(seed: int):
    """Four tilted antennas (0.63-1.93 m) on a 5 m straight pass, a read every 10 cm (more
    than lambda/4), 80 tags 1.2 m away; the recorded antenna positions carry 1 cm of
    localisation jitter per read (the simulated SLAM warehouse's regime)."""
    rng = np.random.default_rng(seed)
    n = 80
    tags = np.column_stack([rng.uniform(1.5, 3.5, n), 1.2 + rng.uniform(-0.2, 0.2, n),
                            rng.uniform(0.3, 1.9, n)])
    tabs = []
    for a, (h, el) in enumerate(((0.63, 30), (1.07, 15), (1.53, -15), (1.93, -30))):
        base, hd = synth.straight_path(50, 5.0)
        pos, bore = synth.mount(base, hd, np.array([0.0, 0.0, h]), synth.tilted_boresight(el))
        tabs.append(synth.simulate_reads(tags, pos, bore, rng=rng, sigma_rad=0.1,
                                         antenna_id=str(a + 1), t_s=np.arange(50) * 0.4 + a * 0.1,
                                         tag_ids=[f"T{i:03d}" for i in range(n)]))
    tb = synth.concat(tabs)
    rec = tb.antenna_pos_m.copy()
    rec[:, :2] += rng.normal(0.0, 0.01, (rec.shape[0], 2))
    return dataclasses.replace(tb, antenna_pos_m=rec), tags


@pytest.mark.slow
def test_isolated_read_pairs_under_pose_jitter_are_never_reliable():
    """Reads farther apart than lambda/4 leave pairs where the jittered recorded step came
    out short: those pairs pull the range in by ~0.7 m while the CI says ~0.3 m. With the
    "sparse_reads" rule no such row is reliable (without it and the basin check, six or
    seven of 80 are, none covered: measured). The wrapped-phase path (``relock.wrapped``,
    ``--wrapped``) solves these rows without unwrapping: every reliable one is covered."""
    for seed in (0, 1):
        tb, tags = _jittered_sparse_pass(seed)
        order = None
        for cfg in (NO_WRAPPED, WRAPPED):
            est = relock.locate(tb, config=cfg)
            xyz, ci, st, rel = _xyz(est, fused=True)
            order = np.argsort(np.asarray(est.tag)[np.asarray(est.antenna) == "fused"])
            covered = np.all(np.abs(xyz[order] - tags) <= ci[order], axis=1)
            assert covered[rel[order]].all()
            if cfg is NO_WRAPPED:
                assert (st == "sparse_reads").sum() >= 10
            else:
                assert (st == "wrapped").sum() >= 40 and rel.sum() >= 40
        off = relock.locate(tb, config=LocateConfig(min_segment_median_reads=0,
                                                    basin=BasinConfig(enabled=False),
                                                    wrapped=WrappedConfig(enabled=False)))
        _, _, _, rel_off = _xyz(off, fused=True)
        assert rel_off.sum() >= 3


def _cli_reads(tmp_path, spacing_m: float):
    """One antenna passing 3 tags, one read every ``spacing_m`` of travel."""
    n = int(3.0 / spacing_m)
    pos, bore = _one_height_s()
    idx = np.linspace(0, pos.shape[0] - 1, n).astype(int)
    tb = synth.simulate_reads(BELOW, pos[idx], bore[idx], rng=np.random.default_rng(0),
                              sigma_rad=0.05, t_s=np.arange(idx.size) * 0.5)
    p = tmp_path / "reads.csv"
    write_read_table(p, tb)
    return p


def test_cli_hint_names_the_speed_for_lambda_over_4(tmp_path, capsys):
    p = _cli_reads(tmp_path, 0.15)                     # 15 cm between reads > lambda/4
    assert main(["locate", str(p), "--out", str(tmp_path / "e.csv")]) == 0
    out = capsys.readouterr().out
    assert "too_few_reads" in out and "lambda/4" in out and "m/s" in out


def test_cli_priors_truth_and_a_straight_pass_hint(tmp_path, capsys):
    pos, bore = _rail()
    tb = synth.simulate_reads(RAIL_TAGS, pos, bore, rng=np.random.default_rng(8), sigma_rad=0.05)
    p = tmp_path / "reads.csv"
    write_read_table(p, tb)
    truth = tmp_path / "truth.csv"
    truth.write_text("tag,x,y,z\n" + "".join(f"T{i:03d},{x},{y},{z}\n"
                                            for i, (x, y, z) in enumerate(RAIL_TAGS)))
    assert main(["locate", str(p), "--out", str(tmp_path / "e.csv")]) == 0
    out = capsys.readouterr().out
    assert "straight pass" in out and "--tag-z" in out
    assert main(["locate", str(p), "--out", str(tmp_path / "e.csv"), "--tag-z", "0.8",
                 "--truth", str(truth)]) == 0
    out = capsys.readouterr().out
    assert "z_given" in out and "truth, fused: 4 tags" in out
    est = read_estimates(tmp_path / "e.csv")
    assert (est.status == "z_given").all() and (est.ci_z == 0).all()
    # bad priors and truth files: one line, exit 2
    for extra, needle in ((["--tag-side", "left"], "invalid choice"),
                          (["--floor-z", "x"], "--floor-z"),
                          (["--method", "paper", "--tag-z", "0.8"], "paper"),
                          (["--truth", str(tmp_path / "nope.csv")], "nope.csv")):
        capsys.readouterr()
        try:
            rc = main(["locate", str(p), "--out", str(tmp_path / "e2.csv")] + extra)
        except SystemExit as e:
            rc = int(e.code or 0)
        err = capsys.readouterr().err.strip()
        assert rc == 2 and needle in err and "\n" not in err, (extra, err)


def test_score_counts_coverage_and_far_reliable_rows():

    est = EstimateTable(
        tag=np.array(["a", "b", "c"]), antenna=np.array(["fused"] * 3),
        x=np.array([0.0, 1.0, np.nan]), y=np.zeros(3), z=np.zeros(3), offset=np.zeros(3),
        ci_x=np.array([0.1, 0.1, np.inf]), ci_y=np.array([0.1, 0.1, np.inf]),
        ci_z=np.array([0.1, 0.1, np.inf]), n_reads=np.ones(3, np.int64),
        rms_residual=np.zeros(3), reliable=np.array([True, True, False]),
        status=np.array(["ok", "ok", "too_few_reads"]))
    truth = {"a": np.array([0.05, 0.0, 0.0]), "b": np.array([0.0, 0.0, 0.0]),
             "c": np.zeros(3)}
    s = score(est, truth)["fused"]
    assert s["n"] == 3 and s["n_est"] == 2 and s["n_rel"] == 2 and s["far_rel"] == 1
    assert s["coverage"] == pytest.approx(2 / 3) and s["coverage_rel"] == 0.5
    assert s["over_1m_rel"] == 0 and s["mean"] == pytest.approx(0.525)


def test_touching_the_known_side_is_not_the_wrong_half_space():
    """tag_side 'below' bounds the joint fit at the lowest antenna's height: a tag 1 cm under
    it, which noise pushes onto the bound, stays a location ("ok"); a tag 40 cm above it
    (the prior is wrong) is pulled across by the data: "wrong_half_space", CI infinite.
    The pull is judged against the calibrated variance, so with the polarisation term (an
    unmodelled shift shared by the antennas, which this S path's swing makes ~20 cm in z)
    the same pull may be within what that shift allows: then the row's CI covers the
    truth."""
    base, hd = synth.s_path(200, 3.0, 0.4, 1.0)
    tags = np.array([[1.5, 1.3, 0.59], [1.0, 1.1, 1.0]])
    tabs = []
    for a, h in (("1", 0.6), ("2", 1.2)):
        pos, bore = synth.mount(base, hd, np.array([0.0, 0.0, h]), synth.tilted_boresight(0.0))
        tabs.append(synth.simulate_reads(tags, pos, bore, rng=np.random.default_rng(12),
                                         sigma_rad=0.1, antenna_id=a))
    no_pol = LocateConfig(calibration=CalibrationConfig(polarisation="off"))
    est = relock.locate(synth.concat(tabs), tag_side="below", config=no_pol)
    xyz, ci, st, _ = _xyz(est, fused=True)
    assert abs(xyz[0, 2] - 0.6) < 1e-6           # this seed's fit touches the bound
    assert st[0] == "ok" and np.isfinite(ci[0]).all(), (st, xyz)
    assert st[1] == "wrong_half_space" and np.isinf(ci[1]).all(), (st, ci)
    xyz, ci, st, _ = _xyz(relock.locate(synth.concat(tabs), tag_side="below"), fused=True)
    assert st[0] == "ok" and np.all(np.abs(xyz - tags)[0] <= ci[0])
    assert st[1] == "wrong_half_space" or np.all(np.abs(xyz - tags)[1] <= ci[1]), (st, ci)


def test_sparse_reads_is_the_status_whether_or_not_the_lm_converged():
    """"sparse_reads" is decided by the reads (reads farther apart than lambda/4 on every
    track), before any solve: the same rows carry it with the full LM and with a one-step
    LM that converges nowhere, so a user sees the cause and not "not_converged". An
    unconverged iterate still gives no position; no such row is reliable."""
    pos, bore = _one_height_s()
    # bursts of two reads ~2 cm apart every ~20 cm (a reader cycling its antennas)
    idx = (np.arange(0, pos.shape[0] - 1, 12)[:, None] + np.array([0, 1])).ravel()
    tb = synth.simulate_reads(BELOW, pos[idx], bore[idx], rng=np.random.default_rng(0),
                              sigma_rad=0.05, t_s=np.arange(idx.size) * 0.1)
    full = relock.locate(tb, config=NO_WRAPPED)
    one = relock.locate(tb, config=dataclasses.replace(
        NO_WRAPPED, solver=relock.SolverConfig(max_iter=1)))
    st_full, st_one = np.asarray(full.status), np.asarray(one.status)
    assert (st_full == "sparse_reads").all()
    np.testing.assert_array_equal(st_one, st_full)
    assert np.isnan(one.x).all() and np.isinf(one.ci_x).all()
    assert not np.asarray(full.reliable).any() and not np.asarray(one.reliable).any()
    # dense reads of the same pass: the one-step LM's rows are "not_converged", no position
    dense = relock.locate(synth.simulate_reads(BELOW, pos, bore, rng=np.random.default_rng(0),
                                               sigma_rad=0.05),
                          config=LocateConfig(solver=relock.SolverConfig(max_iter=1)))
    assert (np.asarray(dense.status) == "not_converged").all() and np.isnan(dense.x).all()


def _jittered_straight_pass(seed: int, wiggle_m: float = 0.02
                            ) -> tuple[relock.ReadTable, np.ndarray]:
    """A 2.7 m straight pass of an antenna 0.63 m high tilted 30 deg up, 50 reads (0.1 rad
    noise) of a tag 1.14 m to its side and 0.25 m below it; the localised path the
    estimator gets is the true line plus a slow lateral wiggle of ``wiggle_m`` rms (a random
    walk, the SLAM jitter of the simulated warehouse). Returns (reads, truth (1, 3))."""
    n = 50
    base, hd = synth.straight_path(n, 2.7)
    pos, bore = synth.mount(base, hd, np.array([0.0, 0.0, 0.63]), synth.tilted_boresight(30.0))
    rng = np.random.default_rng(seed)
    tag = np.array([[1.2, 1.14, 0.38]])
    tb = synth.simulate_reads(tag, pos, bore, rng=rng, sigma_rad=0.1, t_s=np.arange(n) * 0.5)
    w = np.cumsum(rng.normal(0.0, 1.0, n))
    w = (w - w.mean()) * wiggle_m / w.std()
    jitter = np.stack([np.zeros(n), w, np.zeros(n)], axis=1)
    return dataclasses.replace(tb, antenna_pos_m=tb.antenna_pos_m + jitter), tag


def test_floor_does_not_decide_the_side_of_a_jittered_straight_pass():
    """Confidently wrong before the fix (the warehouse at 0.1 m/s under SLAM poses): a
    nearly straight pass leaves the tag on a circle about its line, the lateral jitter of
    the localised path pulls the fit to the top of it (z ~1.8 m, where the range does not
    feel a horizontal wiggle), and its mirror lies under the floor; the row was
    "side_inferred", reliable, its CI missing the tag 1.4 m below. The floor excludes only
    the circle's part under it: such a row covers the truth or is not reliable."""
    for seed in range(6):
        tb, tag = _jittered_straight_pass(seed)
        est = relock.locate(tb, fuse="none", floor_z_m=0.0)
        xyz, ci, st, rel = _xyz(est)
        assert xyz[0, 2] > 1.5                      # the fit is at the top of the circle
        inside = np.all(np.abs(xyz[0] - tag[0]) <= ci[0])
        assert inside or not rel[0], (seed, st[0], xyz[0], ci[0])
        assert st[0] != "side_inferred"
    # a curved single-height pass still lets the floor decide (its bend is information)
    base, hd = synth.s_path(200, 3.0, 0.4, 1.0)
    pos, bore = synth.mount(base, hd, np.array([0.0, 0.0, 0.6]), synth.tilted_boresight(30.0))
    tag = np.array([[1.5, 1.2, 1.5]])
    tb = synth.simulate_reads(tag, pos, bore, rng=np.random.default_rng(2), sigma_rad=0.0)
    st = _xyz(relock.locate(tb, fuse="none", floor_z_m=0.0))[2]
    assert st[0] == "side_inferred"


def _two_heights_low_tags(seed: int, n: int = 60):
    """Two level antennas (0.65, 1.05 m) on a gentle S pass, n tags between the floor and
    the lower antenna (0.1-0.6 m), sigma 0.3 rad: z is loose, the priors bound it."""
    rng = np.random.default_rng(seed)
    base, hd = synth.s_path(240, 3.0, 0.15, 1.0)
    tags = np.column_stack([rng.uniform(0.8, 2.2, n), rng.uniform(0.9, 1.6, n),
                            rng.uniform(0.1, 0.6, n)])
    ids = [f"T{i:03d}" for i in range(n)]
    tabs = []
    for j, h in enumerate((0.65, 1.05)):
        pos, bore = synth.mount(base, hd, np.array([0.0, 0.0, h]), synth.tilted_boresight(0.0))
        tabs.append(synth.simulate_reads(tags, pos, bore, rng=rng, sigma_rad=0.3,
                                         antenna_id=str(j + 1), tag_ids=ids))
    return synth.concat(tabs), dict(zip(ids, tags))


@pytest.mark.slow
def test_prior_range_ci_is_the_ci_cut_to_the_floor_and_the_antennas():
    """tag_side 'below' and the floor bound z on both sides: each row's z half-width is the
    unbounded one cut to the farther bound, max(z - floor, lowest antenna - z), and nothing
    else changes (the basin check off: same points). Every row the unbounded CI covers
    stays covered (the truth lies within the bounds), rows only become reliable, and some
    do; with only the floor (no side) nothing is cut."""
    tb, truth = _two_heights_low_tags(3)
    off_cfg = LocateConfig(prior_range_ci=False, basin=BasinConfig(enabled=False))
    on_cfg = dataclasses.replace(off_cfg, prior_range_ci=True)
    off = relock.locate(tb, config=off_cfg, tag_side="below")
    on = relock.locate(tb, config=on_cfg, tag_side="below")
    np.testing.assert_array_equal(on.tag, off.tag)
    np.testing.assert_array_equal(on.antenna, off.antenna)
    for k in ("x", "y", "z", "ci_x", "ci_y"):
        np.testing.assert_array_equal(getattr(on, k), getattr(off, k))
    h_min = np.where(on.antenna == "2", 1.05, 0.65)
    reach = np.maximum(on.z - 0.0, h_min - on.z)
    fin = np.isfinite(on.z) & np.isfinite(off.ci_z)
    np.testing.assert_allclose(on.ci_z[fin], np.minimum(off.ci_z[fin], reach[fin]),
                               rtol=0, atol=1e-9)
    np.testing.assert_array_equal(on.ci_z[~fin], off.ci_z[~fin])
    assert (on.ci_z[fin] < off.ci_z[fin] - 1e-6).sum() >= 10
    T = np.array([truth[t] for t in on.tag])

    def covered(e: EstimateTable) -> np.ndarray:
        err = np.abs(np.column_stack([e.x, e.y, e.z]) - T)
        return np.all(err <= np.column_stack([e.ci_x, e.ci_y, e.ci_z]), axis=1)

    np.testing.assert_array_equal(covered(on), covered(off))
    assert not np.any(off.reliable & ~on.reliable)
    assert on.reliable.sum() > off.reliable.sum()
    no_side = [relock.locate(tb, config=c) for c in (off_cfg, on_cfg)]
    for k in ("z", "ci_z"):
        np.testing.assert_array_equal(getattr(no_side[0], k), getattr(no_side[1], k))
