"""A problem's result does not depend on the other problems of its batch (issue 20): the
solver's method, start, stopping, refinement and mirror passes, the calibrated CI's
autocorrelation window and the basin check are decided per problem, so a robot's tags are
solved the same alone or batched with other robots' (the native vector env)."""

import dataclasses

import numpy as np
import pytest

from relock import LocateConfig, locate, synth
from relock.autocorrelation import track_tau
from relock.backend import numba_available
from relock.config import BatchConfig, CalibrationConfig, SolverConfig
from relock.demo import make_scene
from relock.fit import merge_rows, solve_problems
from relock.problems import prepare

BACKENDS = ["numpy"] + (["numba"] if numba_available() else [])


def _shelf(n_tags: int = 40, seed: int = 2):
    """An S pass with heading sectors (LocateConfig's default): 2-8 segments per problem, so
    a batch mixes variable projection (<= 4 segments) and the general LM."""
    table, truth = synth.shelf_scene(n_tags, 120, np.random.default_rng(seed))
    return table, truth


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_problem_solves_the_same_alone_as_in_a_batch(backend):
    table, _ = _shelf()
    cfg = SolverConfig(backend=backend, batch=BatchConfig(projection_max_segments=4))
    probs = prepare(table, LocateConfig(solver=cfg)).probs
    nseg = np.bincount(probs.pseg, minlength=probs.G)
    assert (nseg <= cfg.batch.projection_max_segments).any() and \
        (nseg > cfg.batch.projection_max_segments).any()
    full = solve_problems(probs, cfg)
    for rows in (np.flatnonzero(nseg <= 4)[:5], np.flatnonzero(nseg > 4)[:5],
                 np.array([0, 7, 19, 33])):
        sub = solve_problems(probs.take_problems(rows), cfg)
        np.testing.assert_allclose(sub.lm.p, full.lm.p[rows], rtol=0, atol=1e-9)
        np.testing.assert_allclose(sub.lm.cost, full.lm.cost[rows], rtol=1e-9)
        np.testing.assert_allclose(sub.cov.cov_p, full.cov.cov_p[rows], rtol=1e-7, atol=1e-15)
        np.testing.assert_array_equal(sub.n_reads, full.n_reads[rows])
        # merging the rows' own solve back gives the batch's result
        m = merge_rows(full, sub, rows)
        np.testing.assert_allclose(m.lm.p, full.lm.p, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(m.probs.seg, full.probs.seg)
        np.testing.assert_array_equal(m.probs.pseg, full.probs.pseg)
        np.testing.assert_allclose(m.probs.y, full.probs.y, rtol=0, atol=1e-9)
        np.testing.assert_allclose(m.lm.c, full.lm.c, rtol=0, atol=1e-6)


def test_merge_rows_puts_each_problems_reads_and_results_in_place():
    """Rows from a different solve (other reads kept): each problem keeps its own reads and
    segments, in problem order, and its own results."""
    table, _ = _shelf(12)
    cfg = SolverConfig(backend="numpy")
    probs = prepare(table, LocateConfig(solver=cfg)).probs
    base = solve_problems(probs, cfg)
    rows = np.array([1, 4, 5, 10])
    sub = solve_problems(probs.take_problems(rows), dataclasses.replace(cfg, refine=False))
    m = merge_rows(base, sub, rows)
    g = m.probs.pseg[m.probs.seg]
    assert np.all(np.diff(m.probs.seg) >= 0) and np.all(np.diff(m.probs.pseg) >= 0)
    n = np.bincount(g, minlength=probs.G)
    other = np.setdiff1d(np.arange(probs.G), rows)
    np.testing.assert_array_equal(n[rows], sub.n_reads)
    np.testing.assert_array_equal(n[other], base.n_reads[other])
    np.testing.assert_array_equal(m.lm.p[rows], sub.lm.p)
    np.testing.assert_array_equal(m.lm.p[other], base.lm.p[other])
    seg_rows = np.isin(m.probs.pseg, rows)
    np.testing.assert_array_equal(m.lm.c[seg_rows], sub.lm.c)
    np.testing.assert_array_equal(m.cov.var_c[~seg_rows], base.cov.var_c[~np.isin(
        base.probs.pseg, rows)])


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_tracks_autocorrelation_time_does_not_depend_on_the_other_tracks(backend):
    """An odd-length track whose residuals share one sign (Geyer's sequence runs to its
    last lag): its tau alone equals its tau beside a longer track of the same FFT size (the
    window is its own lags; it was the longest track's of that size)."""
    rng = np.random.default_rng(3)
    a = 1.0 + 0.1 * rng.normal(size=9)                           # 9 and 15 reads: FFT size 32
    b = rng.normal(size=15)
    alone = track_tau(a, np.array([0]), np.array([9]), np.array([1.0]), backend=backend)
    both = track_tau(np.concatenate([a, b]), np.array([0, 9]), np.array([9, 15]),
                     np.array([1.0, 1.0]), backend=backend)
    assert alone[0] > 5.0                                       # correlated: tau well above 1
    np.testing.assert_allclose(both[0], alone[0], rtol=1e-12)
    ref = track_tau(np.concatenate([a, b]), np.array([0, 9]), np.array([9, 15]),
                    np.array([1.0, 1.0]), backend="numpy")
    np.testing.assert_allclose(both, ref, rtol=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize("fuse", ["none", "joint"])
def test_locate_rows_are_the_same_with_or_without_other_tags(fuse):
    """``locate`` (calibrated CI, the basin check) on five tags' reads, and on those and five
    other tags': the five tags' rows agree (positions 1e-9 m, CIs 1e-9 relative, statuses
    and verdicts). The tag-coupling term is off: it makes a row's CI depend on the other
    tags of the call on purpose (they are its neighbours)."""
    scene = make_scene(seed=4, n_tags=10, hop=True)
    tb = scene.table
    ids = np.unique(tb.tag)
    keep = np.isin(tb.tag, ids[:5])
    few = dataclasses.replace(tb, **{f.name: getattr(tb, f.name)[keep]
                                     for f in dataclasses.fields(tb)})
    cfg = LocateConfig(floor_z_m=0.0, calibration=CalibrationConfig(coupling_radius_m=0.0))
    a = locate(few, fuse=fuse, config=cfg)
    b = locate(tb, fuse=fuse, config=cfg)
    rows = np.isin(b.tag, ids[:5])
    assert list(a.tag) == list(b.tag[rows]) and list(a.status) == list(b.status[rows])
    np.testing.assert_array_equal(a.reliable, b.reliable[rows])
    for f in ("x", "y", "z"):
        np.testing.assert_allclose(getattr(a, f), getattr(b, f)[rows], rtol=0, atol=1e-9)
    for f in ("ci_x", "ci_y", "ci_z"):
        np.testing.assert_allclose(getattr(a, f), getattr(b, f)[rows], rtol=1e-9, atol=1e-12)
    assert a.reliable.any()


def test_checked_solve_rows_moved_or_not_are_their_own():
    """checked_solve on a batch with one row trapped at a wrong height (its first solve
    held by a z bound; the re-solve from the better point the basin check finds is free)
    and two rows too uncertain to be reliable (the lighter profile): every row's CI, status
    and estimate equal those of the same row checked alone; the trapped row moved to within
    5 cm of its tag."""
    from relock.basin import checked_solve
    from relock.fit import solve_rows
    from relock.reliability import ci_and_cov, reliable_rows, status_of

    base, hd = synth.s_path(200, 3.0, 0.4, 1.0)
    pos, bore = synth.mount(base, hd, np.array([0.0, 0.0, 1.0]), synth.tilted_boresight(30.0))
    tags = np.array([[1.5, 1.2, 1.5], [1.0, 1.0, 1.9], [2.2, 1.4, 1.3]])
    tb = synth.simulate_reads(tags, pos, bore, rng=np.random.default_rng(4), sigma_rad=0.05)
    cfg = LocateConfig(floor_z_m=0.0)
    probs = prepare(tb, cfg).probs
    zb0 = np.array([[2.1, 2.1], [-np.inf, np.inf], [-np.inf, np.inf]])
    thr = 0.5                    # the trapped row would be reliable, the others not

    def run(rows):
        pr = probs.take_problems(rows)
        out = solve_problems(pr, cfg.solver, z_bounds=zb0[rows])
        hs = np.ones(pr.G, bool)

        def assess(o):
            ci, cov = ci_and_cov(o, cfg, "calibrated")
            return ci, cov, status_of(o, cfg)

        return checked_solve(out, cfg, thr, hs, None, assess,
                             lambda p0, r: solve_rows(pr, cfg.solver, out, r, p0, hs),
                             lambda st, c: reliable_rows(st, c, thr))

    out, ci, _, st = run(np.arange(3))
    assert np.abs(out.lm.p[0] - tags[0]).max() < 0.05          # the trapped row moved
    for g in range(3):
        o1, ci1, _, st1 = run(np.array([g]))
        np.testing.assert_allclose(o1.lm.p[0], out.lm.p[g], rtol=0, atol=1e-9)
        np.testing.assert_allclose(ci1[0], ci[g], rtol=1e-9, atol=1e-12)
        assert st1[0] == st[g]


@pytest.mark.parametrize("sector_deg", [None, 30.0])
def test_a_tracks_unwrapped_phases_are_its_own_to_the_last_bit(sector_deg):
    """`unwrap_tracks` of one tag's track, alone and after other tracks (another robot's
    tags in a batch): the same phases and segments exactly. A solve of a degenerate
    geometry (one antenna's short track) turns a last-bit change of its phases into
    decimetres, so "close" is not enough (the native vector env's robots differed so)."""
    from relock.unwrap import UnwrapConfig, unwrap_tracks

    rng = np.random.default_rng(7)
    n = 300
    t = np.arange(n) * 0.02
    yaw = np.linspace(0.0, 2.0, n)  # a turn: several heading sectors
    pos = np.column_stack([np.linspace(0.0, 3.0, n), 0.1 * np.sin(yaw), np.full(n, 1.0)])
    bore = np.column_stack([np.cos(yaw), np.sin(yaw), np.zeros(n)])
    k = 4 * np.pi * 866.9e6 / 299_792_458.0
    tracks = []
    for j in range(4):  # tag j's track: its true phase plus noise
        tag = np.array([0.5 + j, 1.5 + 0.3 * j, 0.8])
        ph = (k * np.linalg.norm(pos - tag, axis=1) + rng.normal(0, 0.05, n)) % (2 * np.pi)
        tracks.append(ph)
    cfg = UnwrapConfig(turn_sector_deg=sector_deg)
    last = unwrap_tracks(np.zeros(n, np.int64), t, tracks[-1], np.full(n, 866.9e6), pos, cfg,
                         boresight=bore)
    tr = np.repeat(np.arange(4), n)
    every = unwrap_tracks(tr, np.tile(t, 4), np.concatenate(tracks), np.full(4 * n, 866.9e6),
                          np.tile(pos, (4, 1)), cfg, boresight=np.tile(bore, (4, 1)))
    mine = every.track == 3
    if sector_deg:
        assert last.seg.max() >= 1  # the turn split the track into sectors
    np.testing.assert_array_equal(every.src[mine] - 3 * n, last.src)
    np.testing.assert_array_equal(every.phase_u[mine], last.phase_u)
    seg = every.seg[mine]
    np.testing.assert_array_equal(seg - seg[0], last.seg)
