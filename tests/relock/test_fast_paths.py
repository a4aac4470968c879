"""Short cuts in relock's pipeline give what the long way gives (public entry points)."""

import numpy as np
from conftest import TAGS

from relock import LocateConfig, synth
from relock.fit import solve_problems
from relock.initial import initial_frames
from relock.joint import joint_start
from relock.problems import prepare
from relock.reliability import side_constraint, z_bounds_of


def _probs(s_aperture):
    pos, bore = s_aperture
    tb = synth.simulate_reads(TAGS, pos, bore, rng=np.random.default_rng(3), sigma_rad=0.1)
    return prepare(tb, LocateConfig()).probs


def _close(a, b, atol):
    for x, y in ((a.lm.p, b.lm.p), (a.lm.cost, b.lm.cost), (a.cov.cov_p, b.cov.cov_p),
                 (a.cov.sigma2, b.cov.sigma2)):
        np.testing.assert_allclose(x, y, rtol=1e-9, atol=atol)


def test_given_starts_give_the_same_heights_sides_and_frames(s_aperture):
    probs = _probs(s_aperture)
    cfg = LocateConfig().solver
    full = initial_frames(probs, cfg)
    p = full.p0 + np.random.default_rng(1).normal(0.0, 0.3, full.p0.shape)
    lean = initial_frames(probs, cfg, p_given=p)
    np.testing.assert_allclose(lean.p0, p, rtol=0, atol=0)
    assert lean.p0 is not p
    for a, b in zip(full[1:4], lean[1:4]):
        np.testing.assert_allclose(a, b, rtol=1e-12)
    for a, b in zip(full.frames, lean.frames):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


def test_solve_problems_short_cuts_equal_the_long_way(s_aperture):
    """Every start given (heights, sides and frames only), the initial state passed in, and
    the long way (one start missing: the full boresight / closed-form start is computed and
    the given starts override it) reach the same solutions for the problems with a start;
    the batch's problems are independent of each other."""
    probs = _probs(s_aperture)
    cfg = LocateConfig().solver
    p_init = initial_frames(probs, cfg).p0 + 0.05
    lean = solve_problems(probs, cfg, p_init=p_init)
    shared = solve_problems(probs, cfg, p_init=p_init, initial=initial_frames(probs, cfg))
    _close(lean, shared, atol=1e-12)
    gap = p_init.copy()
    gap[0] = np.nan
    long = solve_problems(probs, cfg, p_init=gap)
    rows = np.arange(1, probs.G)
    np.testing.assert_allclose(long.lm.p[rows], lean.lm.p[rows], rtol=0, atol=1e-9)
    np.testing.assert_allclose(long.cov.cov_p[rows], lean.cov.cov_p[rows], rtol=1e-8)
    assert lean.lm.converged.all() and np.isfinite(long.lm.p[0]).all()


def test_joint_start_with_a_shared_initial_point_equals_its_own(s_aperture):
    probs = _probs(s_aperture)
    cfg = LocateConfig(floor_z_m=0.0)
    hs = np.ones(probs.G, bool)
    zb = z_bounds_of(probs, side_constraint(probs, cfg.solver, hs), cfg.floor_z_m)
    ini = initial_frames(probs, cfg.solver)
    seeds = ini.p0[None] + np.array([0.2, -0.1, 0.3])
    p0 = ini.p0.copy()
    for alt in (False, True):
        a = joint_start(probs, cfg, seeds, hs, zb, alternatives=alt)
        b = joint_start(probs, cfg, seeds, hs, zb, alternatives=alt, initial=ini)
        np.testing.assert_allclose(a[0], b[0], rtol=0, atol=1e-12)
        assert (a[1] is None) == (b[1] is None) == (not alt)
        if alt:
            np.testing.assert_allclose(a[1], b[1], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(ini.p0, p0)          # the shared start is not modified


def test_plausible_many_is_plausible_of_each_candidate(s_aperture):
    """The stacked plausibility test equals `plausible` row by row (candidates in front,
    behind, under the floor, non-finite, on either side of the antennas' height)."""
    from relock.reliability import plausible, plausible_many

    probs = _probs(s_aperture)
    cfg = LocateConfig()
    rng = np.random.default_rng(8)
    p0 = initial_frames(probs, cfg.solver).p0
    P = p0[None] + rng.normal(0.0, 1.5, (9, probs.G, 3))
    P[2, 0] = np.nan
    P[3, 1, 2] = np.inf
    P[4, :, 2] = -0.5                                      # under the floor
    for hs in (np.ones(probs.G, bool), np.zeros(probs.G, bool)):
        req = side_constraint(probs, cfg.solver, hs)
        got = plausible_many(probs, P, req, cfg.floor_z_m)
        for k in range(P.shape[0]):
            np.testing.assert_array_equal(got[k], plausible(probs, P[k], req, cfg.floor_z_m))
            np.testing.assert_array_equal(got[k], _plausible_reference(probs, P[k], req,
                                                                       cfg.floor_z_m))
        assert got.any() and not got.all()


def _plausible_reference(probs, p, req_side, floor_z_m):
    """`plausible` as it was written before the stacked version (every read's offset)."""
    from relock.problems import in_front

    G = probs.G
    g = probs.pseg[probs.seg]
    v = p[g] - probs.pos
    ok = in_front(probs, np.nan_to_num(p))
    if floor_z_m is not None:
        ok &= p[:, 2] >= floor_z_m
    con = req_side != 0
    nc = np.bincount(g, con, G)
    good = np.bincount(g, con & (req_side * v[:, 2] > 0), G)
    ok &= (nc == 0) | (good >= 0.5 * nc)
    return ok & np.all(np.isfinite(p), axis=1)


def test_gather_takes_problems_in_any_order_with_repeats(s_aperture):
    """`ProblemSet.gather` equals `replicate` for whole copies and `take_problems` for sorted
    rows, and gives each gathered problem its own reads and segments in order."""
    from relock.problems import replicate

    probs = _probs(s_aperture)
    G = probs.G
    fields = ("pseg", "seg", "pos", "bore", "k", "y", "phase_w", "flip", "t_s")

    def same(a, b):
        assert a.G == b.G
        for f in fields:
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)

    same(probs.gather(np.tile(np.arange(G), 3)), replicate(probs, 3))
    rows = np.array([0, 2, G - 1])
    same(probs.gather(rows), probs.take_problems(rows))
    pick = np.array([G - 1, 0, G - 1, 1])
    got = probs.gather(pick)
    for q, g in enumerate(pick):
        same(got.take_problems(np.array([q])), probs.take_problems(np.array([g])))
    assert probs.gather(np.zeros(0, np.int64)).G == 0


def test_joint_start_compiled_equals_the_stacked_reference(s_aperture, monkeypatch):
    """The compiled joint start (only the starts a problem has, gathered) picks the same
    points as the numpy reference's stacked copies, within the two paths' rounding."""
    from relock.backend import numba_available

    if not numba_available():
        import pytest

        pytest.skip("numba is not installed")
    probs = _probs(s_aperture)
    cfg = LocateConfig()
    rng = np.random.default_rng(9)
    p0 = initial_frames(probs, cfg.solver).p0
    seeds = p0[None] + rng.normal(0.0, 0.4, (4, probs.G, 3))
    seeds[1, ::2] = np.nan
    hs = np.ones(probs.G, bool)
    zb = z_bounds_of(probs, side_constraint(probs, cfg.solver, hs), cfg.floor_z_m)
    fast, alt_f = joint_start(probs, cfg, seeds, hs, zb, alternatives=True)
    monkeypatch.setenv("RELOCK_BACKEND", "numpy")
    ref, alt_r = joint_start(probs, cfg, seeds, hs, zb, alternatives=True)
    np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-7)
    np.testing.assert_allclose(alt_f, alt_r, rtol=0, atol=1e-7)
