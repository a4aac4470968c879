"""Batched solver and reliability: exact recovery, straight-path degeneracy, CRLB, coverage,
mirror solution, agreement with scipy, per-tag status, determinism."""

import numpy as np
import pytest
from conftest import TAGS
from scipy.optimize import least_squares

from relock import RELIABLE_STATUSES, BatchConfig, LocateConfig, SolverConfig, locate, synth
from relock.backend import numba_available
from relock.fit import solve_problems
from relock.initial import initial_frames
from relock.layouts import padded_blocks
from relock.primitives import wavenumber_rad_m, wrap_pi
from relock.problems import prepare
from relock.reliability import status_of
from relock.solver import covariance, lm_solve

#: the batching layouts of lm_solve: variable projection on padded blocks (opt-in,
#: projection_max_segments), the general LM on padded blocks, the general LM on the flat reads
# the numpy reference layouts; the compiled loop (relock.kernels) where numba is installed
LAYOUTS = {"projection": SolverConfig(batch=BatchConfig(projection_max_segments=4),
                                      backend="numpy"),
           "padded": SolverConfig(batch=BatchConfig(projection_max_segments=0), backend="numpy"),
           "ragged": SolverConfig(batch=BatchConfig(projection_max_segments=0, layout="ragged"),
                                  backend="numpy")}
if numba_available():
    LAYOUTS["numba"] = SolverConfig(backend="numba")


def _xyz(est, antenna="1"):
    m = est.antenna == antenna
    return np.stack([est.x[m], est.y[m], est.z[m]], 1), \
        np.stack([est.ci_x[m], est.ci_y[m], est.ci_z[m]], 1), est.reliable[m], est.status[m]


def test_noise_free_curved_aperture_sub_mm(s_aperture):
    pos, bore = s_aperture
    tb = synth.simulate_reads(TAGS, pos, bore, rng=np.random.default_rng(0), sigma_rad=0.0)
    est = locate(tb, fuse="none", method="paper")      # the plain CI: 0 without noise
    xyz, ci, rel, st = _xyz(est)
    assert np.abs(xyz - TAGS).max() < 1e-3
    assert (st == "ok").all() and rel.all() and (ci < 1e-6).all()
    xyz, _, _, st = _xyz(locate(tb, fuse="none"))       # ours: the same positions
    assert np.abs(xyz - TAGS).max() < 1e-3 and np.isin(st, RELIABLE_STATUSES).all()


@pytest.mark.parametrize("sigma", [0.0, 0.1])
def test_straight_aperture_every_tag_unreliable_with_infinite_ci(straight_aperture, sigma):
    pos, bore = straight_aperture
    tb = synth.simulate_reads(TAGS, pos, bore, rng=np.random.default_rng(1), sigma_rad=sigma)
    for fuse in ("none", "joint"):
        est = locate(tb, fuse=fuse)
        assert not est.reliable.any()
        assert np.isinf(est.ci_x).all() and np.isinf(est.ci_y).all() and np.isinf(est.ci_z).all()
        assert (est.status == "degenerate_geometry").all()


def test_nearly_straight_aperture_gets_large_not_tiny_ci():
    base, hd = synth.s_path(200, 3.0, 0.0005, 1.0)      # 0.5 mm wiggle
    pos, bore = synth.mount(base, hd, np.array([0, 0, 1.0]), synth.tilted_boresight(30))
    tb = synth.simulate_reads(TAGS, pos, bore, rng=np.random.default_rng(2), sigma_rad=0.1)
    est = locate(tb, fuse="none")
    assert not est.reliable.any()
    ci = np.maximum(est.ci_y, est.ci_z)
    assert (ci > 1.0).all()               # large (or infinite), never a tiny one


def _crlb(tag, pos, sigma, k):
    d = np.linalg.norm(tag - pos, axis=1)
    J = np.concatenate([k * (tag - pos) / d[:, None], np.ones((pos.shape[0], 1))], axis=1)
    return sigma**2 * np.linalg.inv(J.T @ J)[:3, :3]


def test_gaussian_noise_rmse_at_crlb_and_ci_covers_95(s_aperture):
    pos, bore = s_aperture
    n, sigma = 1000, 0.1
    tag = np.array([1.5, 1.2, 1.5])
    tb = synth.simulate_reads(np.repeat(tag[None], n, 0), pos, bore,
                              rng=np.random.default_rng(12345), sigma_rad=sigma,
                              tag_ids=[f"T{i:04d}" for i in range(n)])
    # the plain sigma^2 (J^T J)^-1 of the paper's method, one offset per track
    xyz, ci, rel, st = _xyz(locate(tb, fuse="none", method="paper"))
    err = xyz - tag
    C = _crlb(tag, pos, sigma, wavenumber_rad_m(866.9e6))
    ratio = np.sqrt(np.mean(np.sum(err**2, axis=1)) / np.trace(C))
    assert ratio <= 1.1, ratio
    cover = np.mean(np.abs(err) <= ci, axis=0)
    assert np.all((cover >= 0.93) & (cover <= 0.97)), cover
    assert (st == "ok").all() and rel.all()


def test_mirror_solution_not_returned():
    # planar aperture: z and its mirror about the antenna height fit equally well; whatever
    # the start, the solution is on the side the tilt selects
    base, hd = synth.s_path(200, 3.0, 0.4, 1.0)
    tags = np.array([[1.5, 1.2, 1.6], [1.0, 1.0, 1.3], [2.0, 1.4, 2.1]])
    for elev, tz in ((30.0, +1), (-30.0, -1)):
        t = tags.copy()
        t[:, 2] = 1.0 + tz * (t[:, 2] - 1.0)
        pos, bore = synth.mount(base, hd, np.array([0, 0, 1.0]), synth.tilted_boresight(elev))
        tb = synth.simulate_reads(t, pos, bore, rng=np.random.default_rng(3), sigma_rad=0.05)
        xyz, _, rel, st = _xyz(locate(tb, fuse="none"))
        assert np.all(np.sign(xyz[:, 2] - 1.0) == tz) and np.abs(xyz - t).max() < 0.05
        # start exactly at the mirror image: still the tilt's side
        probs = prepare(tb, LocateConfig()).probs
        mirror = t.copy()
        mirror[:, 2] = 2.0 - mirror[:, 2]
        out = solve_problems(probs, SolverConfig(), p_init=mirror)
        xyz2 = out.lm.p
        rel2 = np.isin(status_of(out, LocateConfig()), RELIABLE_STATUSES)
        assert np.all(np.sign(xyz2[:, 2] - 1.0) == tz), xyz2
        assert np.abs(xyz2 - t).max() < 0.05 and rel2.all()


def test_horizontal_boresight_uses_documented_default_and_marks_it():
    base, hd = synth.s_path(200, 3.0, 0.4, 1.0)
    pos, bore = synth.mount(base, hd, np.array([0, 0, 1.0]), synth.tilted_boresight(0.0))
    tag = np.array([[1.5, 1.2, 0.6]])             # below the antenna
    tb = synth.simulate_reads(tag, pos, bore, rng=np.random.default_rng(4), sigma_rad=0.05)
    xyz, _, _, st = _xyz(locate(tb, fuse="none"))
    assert st[0] == "z_side_assumed" and xyz[0, 2] > 1.0          # default: above (mirror)
    cfg = LocateConfig(solver=SolverConfig(horizontal_side="below"))    # known: not flagged
    xyz, _, _, st = _xyz(locate(tb, fuse="none", config=cfg))
    assert st[0] == "ok" and np.abs(xyz[0] - tag[0]).max() < 0.05


def _scipy_fit(pos, k, y, seg, p0):
    S = int(seg.max()) + 1
    d0 = np.linalg.norm(p0 - pos, axis=1)
    c0 = np.bincount(seg, y - k * d0, S) / np.bincount(seg, minlength=S)

    def f(x):
        return k * np.linalg.norm(x[:3] - pos, axis=1) + x[3:][seg] - y
    return least_squares(f, np.concatenate([p0, c0]), method="lm", xtol=1e-15, ftol=1e-15,
                         gtol=1e-15).x


def test_batched_agrees_with_scipy_least_squares(s_aperture):
    pos, bore = s_aperture
    rng = np.random.default_rng(5)
    T = 12
    tags = np.stack([rng.uniform(0.5, 2.5, T), rng.uniform(0.8, 1.8, T),
                     rng.uniform(1.2, 2.2, T)], 1)
    k = wavenumber_rad_m(866.9e6) * np.ones(pos.shape[0])
    d = np.linalg.norm(tags[:, None] - pos[None], axis=2)
    y = k * d + rng.normal(0, 0.1, d.shape) + rng.uniform(0, 6, (T, 1))
    # two segments per tag (a split in the middle), all tags in one batch
    seg1 = (np.arange(pos.shape[0]) >= 120).astype(int)
    seg = (np.arange(T)[:, None] * 2 + seg1[None]).ravel()
    pseg = np.repeat(np.arange(T), 2)
    p0 = tags + rng.normal(0, 0.2, tags.shape)
    res = lm_solve(pseg, seg, np.tile(pos, (T, 1)), np.tile(k, T), y.ravel(), p0)
    assert res.converged.all()
    for i in range(T):
        x = _scipy_fit(pos, k, y[i], seg1, p0[i])
        assert np.abs(x[:3] - res.p[i]).max() < 1e-3
        assert np.abs(x[:3] - res.p[i]).max() < 2e-5        # in fact the same minimum (xtol 10 um)
    cov = covariance(pseg, seg, np.tile(pos, (T, 1)), np.tile(k, T), y.ravel(), res)
    assert (cov.dof == 200 - 5).all() and not cov.singular.any()


def test_per_tag_problems_in_status_others_unaffected(s_aperture, straight_aperture):
    pos, bore = s_aperture
    rng = np.random.default_rng(6)
    good = synth.simulate_reads(TAGS[:2], pos, bore, rng=rng, tag_ids=["G0", "G1"])
    few = synth.simulate_reads(TAGS[2:3], pos[:5], bore[:5], rng=rng, tag_ids=["FEW"])
    sp, sb = straight_aperture
    flat = synth.simulate_reads(TAGS[3:4], sp, sb, rng=rng, tag_ids=["FLAT"])
    back = synth.simulate_reads(TAGS[0:1], pos, bore, rng=rng, tag_ids=["BACK"])
    t = back.t_s.copy()
    t[50], t[51] = t[51], t[50] - 1.0                    # time goes backwards in its track
    back = synth.ReadTable(back.tag, back.antenna, t, back.phase_rad, back.freq_hz,
                           back.antenna_pos_m, back.boresight)
    tb = synth.concat([good, few, flat, back])
    est = locate(tb, fuse="joint")
    st = {(a, b): s for a, b, s in zip(est.tag, est.antenna, est.status)}
    assert st[("G0", "1")] == st[("G1", "1")] == "ok"
    assert st[("FEW", "1")] == "too_few_reads" and st[("FEW", "fused")] == "too_few_reads"
    assert st[("FLAT", "1")] == "degenerate_geometry"
    assert st[("BACK", "1")] == "time_backwards"
    alone = locate(good, fuse="joint")
    m = np.isin(est.tag, ["G0", "G1"])
    np.testing.assert_allclose(est.x[m], alone.x, atol=1e-9)
    np.testing.assert_allclose(est.ci_z[m], alone.ci_z, rtol=1e-6)


def test_deterministic(s_aperture):
    pos, bore = s_aperture
    tb = synth.simulate_reads(TAGS, pos, bore, rng=np.random.default_rng(7), sigma_rad=0.1)
    a, b = locate(tb), locate(tb)
    for k, v in a.columns().items():
        np.testing.assert_array_equal(v, b.columns()[k])
    tb2 = synth.simulate_reads(TAGS, pos, bore, rng=np.random.default_rng(7), sigma_rad=0.1)
    np.testing.assert_array_equal(tb.phase_rad, tb2.phase_rad)


def test_ci_methods_and_bad_arguments(s_aperture):
    pos, bore = s_aperture
    tb = synth.simulate_reads(TAGS, pos, bore, rng=np.random.default_rng(8), sigma_rad=0.1)
    plain = locate(tb, fuse="none", ci_method="paper")
    cal = locate(tb, fuse="none", ci_method="calibrated")
    assert np.isfinite(cal.ci_x).all() and (cal.ci_x >= plain.ci_x * 0.5).all()
    np.testing.assert_array_equal(plain.x, cal.x)
    from relock.core import LocateError
    with pytest.raises(LocateError, match="fuse="):
        locate(tb, fuse="bogus")
    with pytest.raises(LocateError, match="ci_method="):
        locate(tb, ci_method="bogus")
    with pytest.raises(LocateError, match="ci_threshold_m="):
        locate(tb, ci_threshold_m=0.0)


def test_empty_and_tiny_tables():
    from relock import ReadTable

    z = np.zeros(0)
    empty = ReadTable(tag=z.astype(str), antenna=z.astype(str), t_s=z, phase_rad=z, freq_hz=z,
                      antenna_pos_m=np.zeros((0, 3)), boresight=np.zeros((0, 3)))
    for fuse in ("none", "joint", "kmeans"):
        assert len(locate(empty, fuse=fuse)) == 0
    tiny = ReadTable(tag=["a"] * 3, antenna=["1"] * 3, t_s=[0, 1, 2], phase_rad=[0.1, 0.2, 0.3],
                     freq_hz=[866e6] * 3, antenna_pos_m=[[0, 0, 0], [0.01, 0, 0], [0.02, 0, 0]],
                     boresight=[[0, 1, 0]] * 3)
    est = locate(tiny, fuse="kmeans")
    assert est.status.tolist() == ["too_few_reads", "no_reliable_antenna"]
    assert not est.reliable.any() and np.isnan(est.x).all()


def test_relock_imports_nothing_from_the_other_rooms():
    import subprocess
    import sys

    code = ("import sys, pkgutil, importlib, relock; "
            "[importlib.import_module(m.name) for m in "
            "pkgutil.walk_packages(relock.__path__, 'relock.') "
            "if not m.name.endswith('__main__')]; "
            "bad = [m for m in sys.modules if m.split('.')[0] in "
            "('sim', 'slam', 'scenarios', 'mujoco', 'gymnasium')]; print(bad); "
            "sys.exit(1 if bad else 0)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_schur_covariance_equals_dense_inverse(s_aperture):
    from relock.solver import full_covariance

    pos, _ = s_aperture
    rng = np.random.default_rng(9)
    tag = np.array([1.4, 1.1, 1.6])
    k = wavenumber_rad_m(866.9e6) * np.ones(pos.shape[0])
    y = k * np.linalg.norm(tag - pos, axis=1) + rng.normal(0, 0.1, pos.shape[0])
    seg = (np.arange(pos.shape[0]) >= 80).astype(int) + (np.arange(pos.shape[0]) >= 150)
    pseg = np.zeros(3, int)
    res = lm_solve(pseg, seg, pos, k, y, tag[None] + 0.1)
    cov = covariance(pseg, seg, pos, k, y, res)
    C = full_covariance(cov, pseg, 0)
    d = np.linalg.norm(res.p[0] - pos, axis=1)
    J = np.concatenate([k[:, None] * (res.p[0] - pos) / d[:, None], np.eye(3)[seg]], axis=1)
    r = k * d + res.c[seg] - y
    dense = (r @ r / (len(y) - 6)) * np.linalg.inv(J.T @ J)
    np.testing.assert_allclose(C, dense, rtol=1e-6, atol=1e-14)


def test_not_converged_rows_carry_no_position(s_aperture):
    """An LM iterate that did not converge is not an estimate: NaN position, inf CI."""
    pos, bore = s_aperture
    tb = synth.simulate_reads(TAGS, pos, bore, rng=np.random.default_rng(0), sigma_rad=0.1)
    est = locate(tb, fuse="joint", config=LocateConfig(solver=SolverConfig(max_iter=1)))
    nc = est.status == "not_converged"
    assert nc.any()
    assert np.isnan(est.x[nc]).all() and np.isinf(est.ci_x[nc]).all()
    assert not est.reliable[nc].any()


def test_lack_of_fit_smooth_misfit_vs_iid_errors(s_aperture):
    """Same rms residual (~0.9 rad), two kinds: i.i.d. errors average out (status ok, the CI
    widens), a slowly varying misfit along the path biases the fit (status lack_of_fit)."""
    pos, bore = s_aperture
    rng = np.random.default_rng(4)
    iid = synth.simulate_reads(TAGS, pos, bore, rng=rng, sigma_rad=0.9)
    est = locate(iid, fuse="none")
    assert (est.status == "ok").all() and (est.rms_residual > 0.6).all()
    clean = synth.simulate_reads(TAGS, pos, bore, rng=rng, sigma_rad=0.02)
    s = np.cumsum(np.r_[0.0, np.linalg.norm(np.diff(pos, axis=0), axis=1)])   # path [m]
    idx = np.searchsorted(np.unique(clean.t_s), clean.t_s)
    bend = 1.3 * np.sin(2 * np.pi * s[idx] / 0.7 + 0.5 * np.arange(len(TAGS)).repeat(len(s)))
    smooth = synth.ReadTable(clean.tag, clean.antenna, clean.t_s,
                             (clean.phase_rad + bend) % (2 * np.pi), clean.freq_hz,
                             clean.antenna_pos_m, clean.boresight)
    est2 = locate(smooth, fuse="none")
    big = est2.rms_residual > 0.6
    assert big.any() and (est2.status[big] == "lack_of_fit").all()
    assert not est2.reliable[big].any()


@pytest.mark.parametrize("layout", list(LAYOUTS))
def test_z_bounds_give_the_bounded_least_squares_solution(s_aperture, layout):
    """A bound that excludes the unconstrained optimum: lm_solve ends on the bound at the
    same point as scipy's bounded least squares (trust-region reflective), in every batching
    layout (variable projection, general LM padded and on the flat reads)."""
    pos, bore = s_aperture
    rng = np.random.default_rng(6)
    T = 6
    tags = np.stack([rng.uniform(0.8, 2.2, T), rng.uniform(1.0, 1.6, T),
                     rng.uniform(1.6, 2.0, T)], 1)
    k = wavenumber_rad_m(866.9e6) * np.ones(pos.shape[0])
    d = np.linalg.norm(tags[:, None] - pos[None], axis=2)
    y = k * d + rng.normal(0, 0.1, d.shape) + rng.uniform(0, 6, (T, 1))
    seg = np.repeat(np.arange(T), pos.shape[0])
    hi = tags[:, 2] - 0.2                                   # the truth is excluded
    zb = np.stack([np.full(T, -np.inf), hi], 1)
    p0 = tags + np.array([0.05, -0.05, -0.3])
    res = lm_solve(np.arange(T), seg, np.tile(pos, (T, 1)), np.tile(k, T), y.ravel(), p0,
                   cfg=LAYOUTS[layout], z_bounds=zb)
    assert res.converged.all() and np.allclose(res.p[:, 2], hi)
    assert (res.jtj is None) == (layout == "ragged")           # padded, numba: Gram kept
    for i in range(T):
        def f(x, i=i):
            return k * np.linalg.norm(x[:3] - pos, axis=1) + x[3] - y[i]
        c0 = np.mean(y[i] - k * np.linalg.norm(p0[i] - pos, axis=1))
        lo_b = np.array([-np.inf, -np.inf, -np.inf, -np.inf])
        hi_b = np.array([np.inf, np.inf, hi[i], np.inf])
        x = least_squares(f, np.r_[p0[i], c0], bounds=(lo_b, hi_b), xtol=1e-14,
                          ftol=1e-14, gtol=1e-14).x
        assert np.abs(x[:3] - res.p[i]).max() < 1e-3, (x[:3], res.p[i])


def test_variable_projection_matches_the_general_lm():
    """Variable projection (regular read counts, few segments; offsets projected out in
    closed form) reaches the same minimum as the general LM (offsets as unknowns), padded
    and ragged: same positions, offsets and cost, on a shelf scene with 1-3 segments per tag
    and an active subset."""
    table, _ = synth.shelf_scene(60, 120, np.random.default_rng(11))
    pr = prepare(table, LocateConfig()).probs
    n_seg = np.bincount(pr.pseg, minlength=pr.G)
    assert n_seg.max() > 1                               # the segment elimination is exercised
    p0 = initial_frames(pr, SolverConfig()).p0
    active = np.arange(pr.G) % 3 != 1
    runs = {name: [lm_solve(pr.pseg, pr.seg, pr.pos, pr.k, pr.y, p0, cfg=cfg, active=a)
                   for a in (None, active)] for name, cfg in LAYOUTS.items()}
    for name in ("padded", "ragged"):
        for fast, general in zip(runs["projection"], runs[name]):
            assert fast.converged.all() and general.converged.all()
            same = np.linalg.norm(fast.p - general.p, axis=1) < 1e-5       # [m]
            assert same.mean() >= 0.95                   # a rare tag may take another basin
            np.testing.assert_allclose(fast.cost[same], general.cost[same], rtol=1e-6,
                                       atol=1e-9)
            ds = np.abs(wrap_pi(fast.c - general.c))[same[pr.pseg]]
            assert ds.max() < 1e-3                                          # [rad]
        # inactive problems stay at p0
        assert np.array_equal(runs[name][1].p[~active], p0[~active])


def _ragged_scene(seed: int = 12):
    """Shelf-scene problems with uneven read counts (a random third of each tag's reads
    dropped, at least one read kept per segment) and 1-3 segments: off the projection
    path."""
    table, _ = synth.shelf_scene(40, 150, np.random.default_rng(seed))
    pr = prepare(table, LocateConfig()).probs
    rng = np.random.default_rng(seed + 1)
    keep = rng.random(pr.seg.size) > rng.uniform(0.0, 0.8, pr.G)[pr.pseg[pr.seg]]
    first = np.ones(pr.seg.size, bool)
    first[1:] = pr.seg[1:] != pr.seg[:-1]
    pr = pr.select_reads(keep | first)
    return pr, initial_frames(pr, SolverConfig()).p0


@pytest.mark.parametrize("max_iter", [3, 60])
def test_general_lm_padded_equals_ragged(max_iter):
    """The general LM on padded blocks takes the same iterates as on the flat reads (one
    step, two layouts of the sums): after 3 iterations (not converged) and at convergence,
    with z bounds and an active subset; uneven read counts and several segments per
    problem."""
    import dataclasses

    pr, p0 = _ragged_scene()
    n = np.bincount(pr.pseg[pr.seg], minlength=pr.G)
    assert n.size * n.max() > 1.3 * n.sum() and np.bincount(pr.pseg).max() > 1
    zb = np.stack([np.full(pr.G, -np.inf), p0[:, 2] + 0.02], 1)      # some bounds active
    active = np.arange(pr.G) % 4 != 1
    runs = {}
    for name in ("padded", "ragged"):
        cfg = dataclasses.replace(LAYOUTS[name], max_iter=max_iter)
        runs[name] = [lm_solve(pr.pseg, pr.seg, pr.pos, pr.k, pr.y, p0, cfg=cfg, active=a,
                               z_bounds=b) for a, b in ((None, None), (active, zb))]
    for pad, flat in zip(runs["padded"], runs["ragged"]):
        assert pad.jtj is not None and flat.jtj is None              # padded: Gram kept
        assert pad.n_iter == flat.n_iter
        np.testing.assert_array_equal(pad.converged, flat.converged)
        assert np.abs(pad.p - flat.p).max() < 1e-9                  # [m]
        np.testing.assert_allclose(pad.cost, flat.cost, rtol=1e-9)
        assert np.abs(pad.c - flat.c).max() < 1e-7                  # [rad]
    if max_iter == 60:
        assert runs["padded"][0].converged.all()
    else:
        assert not runs["padded"][0].converged.all()


def test_general_lm_blocks_and_covariance():
    """Read counts spread over a wide range give several padded blocks (each within the
    waste rule); the Gram the blocks return gives the same covariance as recomputing it."""
    pr, p0 = _ragged_scene(14)
    bc = BatchConfig(projection_max_segments=0, small_slots=0)
    n = np.bincount(pr.pseg[pr.seg], minlength=pr.G)
    blocks = padded_blocks(np.arange(pr.G), n, np.bincount(pr.pseg, minlength=pr.G), bc)
    assert blocks is not None and len(blocks) > 1
    assert np.array_equal(np.sort(np.concatenate(blocks)), np.arange(pr.G))
    for b in blocks:
        assert b.size * n[b].max() <= (1 + bc.max_waste) * n[b].sum()
    res = lm_solve(pr.pseg, pr.seg, pr.pos, pr.k, pr.y, p0, cfg=SolverConfig(batch=bc))
    assert res.converged.all() and res.jtj is not None
    cov = covariance(pr.pseg, pr.seg, pr.pos, pr.k, pr.y, res)
    bare = type(res)(p=res.p, c=res.c, cost=res.cost, converged=res.converged,
                     n_iter=res.n_iter)
    cov2 = covariance(pr.pseg, pr.seg, pr.pos, pr.k, pr.y, bare)
    np.testing.assert_allclose(cov.cov_p, cov2.cov_p, rtol=1e-6)
    np.testing.assert_allclose(cov.sigma2, cov2.sigma2, rtol=1e-9)


def test_closed_form_initial_point_is_exact_on_noise_free_reads():
    """linear_init: exact on noise-free reads for one antenna height (the tilt picks the side)
    and for several heights (no mirror: p_w is linear); NaN/ok=False on a straight path."""
    from relock.initial import linear_init

    rng = np.random.default_rng(5)
    tags = np.array([[1.0, 1.2, 1.4], [2.0, 0.9, 0.3], [0.5, 1.5, 2.0]])
    s = np.linspace(0.0, 3.0, 120)
    path = np.stack([s, 0.15 * np.sin(2.0 * s), np.zeros_like(s)], 1)
    k = np.full(s.size, wavenumber_rad_m(866e6))
    for heights in ([0.8], [0.4, 0.9, 1.3]):
        pos = np.concatenate([path + [0, 0, h] for h in heights])
        seg_r = np.repeat(np.arange(len(heights)), s.size)
        P = []
        for t in tags:
            d = np.linalg.norm(t - pos, axis=1)
            P.append(k[0] * d + rng.uniform(-50, 50, len(heights))[seg_r])
        G, S = len(tags), len(tags) * len(heights)
        seg = np.repeat(np.arange(S), s.size)
        pseg = np.repeat(np.arange(G), len(heights))
        up = np.sign(tags[:, 2] - np.mean(heights))
        kk = np.tile(np.tile(k, len(heights)), G)
        _, p, ok = linear_init(pseg, seg, np.tile(pos, (G, 1)), kk, np.concatenate(P), up)
        assert ok.all() and np.abs(p - tags).max() < 1e-6
    straight = np.stack([s, np.zeros_like(s), np.full_like(s, 0.8)], 1)
    d = np.linalg.norm(tags[0] - straight, axis=1)
    _, p, ok = linear_init(np.zeros(1, int), np.zeros(s.size, int), straight, k, k * d,
                           np.ones(1))
    assert not ok[0] and np.isnan(p[0]).all()


def test_covariance_from_the_lm_gram_equals_the_recomputed_one():
    import dataclasses

    table, _ = synth.shelf_scene(60, 150, np.random.default_rng(3))
    cfg = LocateConfig()
    sol = solve_problems(prepare(table, cfg).probs, cfg.solver)
    assert sol.lm.jtj is not None
    pr = sol.probs
    c1 = covariance(pr.pseg, pr.seg, pr.pos, pr.k, pr.y, sol.lm, cfg.solver)
    c2 = covariance(pr.pseg, pr.seg, pr.pos, pr.k, pr.y,
                    dataclasses.replace(sol.lm, jtj=None), cfg.solver)
    for f in ("sigma2", "cov_p", "var_c", "cov_pc", "eig_ratio"):
        a, b = getattr(c1, f), getattr(c2, f)
        assert (np.isfinite(a) == np.isfinite(b)).all()
        m = np.isfinite(b)
        np.testing.assert_allclose(a[m], b[m], rtol=1e-8, atol=1e-14)


def test_calibrated_z_ci_reaches_the_mirror_of_a_one_height_fit(s_aperture):
    """A tag below an up-tilted antenna (read from behind, as real patches are at short
    range): the tilt's half-space picks the mirror about the antenna height. The paper's CI
    is tiny there (confident and wrong); the calibrated z CI reaches the truth."""
    pos, bore = s_aperture                     # 1 m high, tilted 30 deg up
    tag = np.array([[1.5, 1.1, 0.55]])
    tb = synth.simulate_reads(tag, pos, bore, rng=np.random.default_rng(2), sigma_rad=0.05)
    paper = locate(tb, fuse="none", method="paper")
    cal = locate(tb, fuse="none", ci_method="calibrated")
    for est in (paper, cal):
        assert abs(est.z[0] - (2.0 - 0.55)) < 0.05          # the mirror, 0.9 m too high
    assert paper.reliable[0] and paper.ci_z[0] < 0.1
    assert cal.ci_z[0] >= abs(cal.z[0] - 0.55) and not cal.reliable[0]
    # the same geometry above the antenna: the mirror rule widens z by 2 |z - h| (and the
    # basin check's profile, which finds the mirror, by at most half its 10 cm z step)
    up = np.array([[1.5, 1.1, 1.25]])
    tb_up = synth.simulate_reads(up, pos, bore, rng=np.random.default_rng(2), sigma_rad=0.05)
    c_up = locate(tb_up, fuse="none", ci_method="calibrated")
    assert abs(c_up.z[0] - 1.25) < 0.05 and 0.5 <= c_up.ci_z[0] < 1.1
    with pytest.raises(ValueError, match="beam_half_angle_deg"):
        LocateConfig(beam_half_angle_deg=0.0)
