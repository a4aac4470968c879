"""Short cuts in relock's pipeline give exactly (bitwise) what the long way gives."""

import numpy as np
from conftest import TAGS

from relock import synth
from relock.calibration import _group_sums
from relock.core import (
    LocateConfig,
    _initial_frames,
    _joint_start,
    prepare,
    side_constraint,
    solve_problems,
    z_bounds_of,
)


def _probs(s_aperture):
    pos, bore = s_aperture
    tb = synth.simulate_reads(TAGS, pos, bore, rng=np.random.default_rng(3), sigma_rad=0.1)
    return prepare(tb, LocateConfig()).probs


def _same_out(a, b):
    for x, y in ((a.lm.p, b.lm.p), (a.lm.c, b.lm.c), (a.lm.cost, b.lm.cost),
                 (a.cov.cov_p, b.cov.cov_p), (a.cov.sigma2, b.cov.sigma2), (a.lm.jtj, b.lm.jtj)):
        assert np.array_equal(x, y, equal_nan=True)


def test_group_sums_equal_one_bincount_per_column():
    rs = np.random.default_rng(0)
    for n, C, M in ((7, 3, 500), (1, 6, 1), (40, 9, 2000), (5, 6, 0)):
        g = rs.integers(0, n, M)
        w = rs.normal(size=(M, C)) * rs.choice([1e-8, 1.0, 1e8], (M, C))
        want = np.stack([np.bincount(g, w[:, c], n) for c in range(C)], 1) if M else \
            np.zeros((n, C))
        assert np.array_equal(_group_sums(g, w, n), want)


def test_given_starts_give_the_same_heights_sides_and_frames(s_aperture):
    probs = _probs(s_aperture)
    cfg = LocateConfig().solver
    full = _initial_frames(probs, cfg)
    p = full[0] + np.random.default_rng(1).normal(0.0, 0.3, full[0].shape)
    lean = _initial_frames(probs, cfg, p_given=p)
    assert np.array_equal(lean[0], p) and lean[0] is not p
    for a, b in zip(full[1:4], lean[1:4]):
        assert np.array_equal(a, b)
    for a, b in zip(full[4], lean[4]):
        assert np.array_equal(a, b)


def test_solve_problems_short_cuts_equal_the_long_way(s_aperture, monkeypatch):
    probs = _probs(s_aperture)
    cfg = LocateConfig().solver
    p_init = _initial_frames(probs, cfg)[0] + 0.05
    # every start given: heights, sides and frames only (no boresight / closed-form start)
    lean = solve_problems(probs, cfg, p_init=p_init)
    ini = _initial_frames(probs, cfg)
    shared = solve_problems(probs, cfg, p_init=p_init, initial=ini)
    _same_out(lean, shared)
    # the long way: the full initial point (boresight / closed-form starts), then overridden
    import relock.core as core

    asked = []
    orig = core._initial_frames

    def full_only(pr, c, p_given=None):
        asked.append(p_given is not None)
        return orig(pr, c)

    monkeypatch.setattr(core, "_initial_frames", full_only)
    long = core.solve_problems(probs, cfg, p_init=p_init)
    assert asked == [True]               # solve_problems asked for the lean path
    _same_out(lean, long)


def test_joint_start_with_a_shared_initial_point_equals_its_own(s_aperture):
    probs = _probs(s_aperture)
    cfg = LocateConfig(floor_z_m=0.0)
    hs = np.ones(probs.G, bool)
    zb = z_bounds_of(probs, side_constraint(probs, cfg.solver, hs), cfg.floor_z_m)
    seeds = _initial_frames(probs, cfg.solver)[0][None] + np.array([0.2, -0.1, 0.3])
    ini = _initial_frames(probs, cfg.solver)
    for alt in (False, True):
        a = _joint_start(probs, cfg, seeds, hs, zb, alternatives=alt)
        b = _joint_start(probs, cfg, seeds, hs, zb, alternatives=alt,
                         initial=(ini[0].copy(), *ini[1:]))
        for x, y in zip(a if alt else (a,), b if alt else (b,)):
            assert np.array_equal(x, y, equal_nan=True)


def test_student_t_quantile_is_stats_t_ppf():
    from scipy import special, stats

    d = np.concatenate([np.linspace(1.0, 50.0, 999), [1e6, 1e12]])
    assert np.array_equal(special.stdtrit(d, 0.975), stats.t.ppf(0.975, d))
