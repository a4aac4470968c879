"""The basin check's along-path profile (``relock.basin``, ``BasinConfig.along_*``): a short
pass leaves the position along the path weakly determined and the cost flatter than its
curvature says; the profile along the pass's tangent widens the CI to the cost's own reach.
A long pass, whose cost is quadratic over the CI, keeps its CI."""

from __future__ import annotations

import numpy as np
import pytest

import relock
from relock import LocateConfig, synth
from relock.backend import numba_available
from relock.config import BasinConfig, CalibrationConfig, SolverConfig

#: calibrated CI without the pose, height and path-shape floors: residual noise only, so
#: coverage on i.i.d. noise is a statistical claim about the CI alone
NO_FLOORS = CalibrationConfig(pose_sigma_m=0.0, height_sigma_m=0.0, shape_sigma_m=0.0)
ALONG_OFF = BasinConfig(along_half_m=0.0)


def _xyz_ci(est):
    return (np.stack([est.x, est.y, est.z], 1), np.stack([est.ci_x, est.ci_y, est.ci_z], 1))


def _short_pass():
    """A 0.6 m pass along +x bowed 5 cm, one antenna 1.07 m high, horizontal boresight."""
    base, hd = synth.s_path(120, 0.6, 0.05, 0.5)
    return synth.mount(base, hd, np.array([0.0, 0.0, 1.07]), synth.tilted_boresight(0.0))


@pytest.mark.slow
def test_short_pass_along_path_ci_covers_in_monte_carlo():
    """200 seeded trials of one tag 0.4 m beyond the end of a 0.6 m pass (0.6 m from it,
    0.43 m above the antenna), 0.2 rad noise (the real logs' residual level): the CI95 along
    the path and on every axis covers the truth in >= 95 % of the trials, and more than
    without the along-path profile (measured: 98.5 % along / 98 % every axis, against
    92.5 % / 92 %), at nearly the same reliable count (108 against 111 of the 200)."""
    pos, bore = _short_pass()
    n = 200
    tags = np.repeat(np.array([[1.0, 0.6, 1.5]]), n, axis=0)
    tb = synth.simulate_reads(tags, pos, bore, rng=np.random.default_rng(1), sigma_rad=0.2,
                              tag_ids=[f"T{i:03d}" for i in range(n)])
    res = {}
    for name, bc in (("on", BasinConfig()), ("off", ALONG_OFF)):
        est = relock.locate(tb, fuse="none", tag_side="above",
                            config=LocateConfig(basin=bc, calibration=NO_FLOORS))
        xyz, ci = _xyz_ci(est)
        inside = np.abs(xyz - tags) <= ci
        res[name] = (inside[:, 0].mean(), inside.all(axis=1).mean(), int(est.reliable.sum()))
    along, every, n_rel = res["on"]
    assert along >= 0.95 and every >= 0.95, res
    assert along > res["off"][0] and every > res["off"][1], res
    assert n_rel >= 0.9 * res["off"][2] and n_rel > 100, res


def test_long_pass_exact_and_ci_unchanged():
    """A 3 m S pass with the tags below the antenna (known side): noise-free, the estimates
    are exact and the along-path profile leaves the CI as it was; at 0.1 rad noise every
    row stays reliable with the CI within 1 % of the one without the profile (the cost is
    quadratic over the CI, so its reach is the CI's own)."""
    base, hd = synth.s_path(300, 3.0, 0.4, 1.0)
    pos, bore = synth.mount(base, hd, np.array([0.0, 0.0, 1.0]), synth.tilted_boresight(0.0))
    tags = np.array([[1.0, 1.2, 0.5], [2.0, 1.5, 0.3], [1.5, 1.0, 0.6]])
    for sigma, rtol in ((0.0, 1e-9), (0.1, 0.01)):
        tb = synth.simulate_reads(tags, pos, bore, rng=np.random.default_rng(2),
                                  sigma_rad=sigma)
        on = relock.locate(tb, fuse="none", tag_side="below")
        off = relock.locate(tb, fuse="none", tag_side="below",
                            config=LocateConfig(basin=ALONG_OFF))
        (xa, ca), (xb, cb) = _xyz_ci(on), _xyz_ci(off)
        assert on.reliable.all()
        np.testing.assert_allclose(xa, xb, atol=1e-9)
        np.testing.assert_allclose(ca, cb, rtol=rtol)
        if sigma == 0.0:
            assert np.abs(xa - tags).max() < 1e-4


@pytest.mark.skipif(not numba_available(), reason="numba is not installed")
def test_along_profile_numba_equals_numpy():
    """The along-path profile runs the z-fixed solves of the compiled kernel
    (``relock.kernels.basin_profile``) or the numpy reference on rotated reads: the same
    widened CIs and estimates, and the profile widens them (short passes)."""
    pos, bore = _short_pass()
    rng = np.random.default_rng(4)
    tags = np.column_stack([rng.uniform(0.9, 1.1, 8), rng.uniform(0.5, 0.7, 8),
                            rng.uniform(1.4, 1.6, 8)])
    tb = synth.simulate_reads(tags, pos, bore, rng=rng, sigma_rad=0.2)
    out = {}
    for be in ("numpy", "numba"):
        for name, bc in (("on", BasinConfig()), ("off", ALONG_OFF)):
            cfg = LocateConfig(basin=bc, calibration=NO_FLOORS,
                               solver=SolverConfig(backend=be))
            out[be, name] = _xyz_ci(relock.locate(tb, fuse="none", tag_side="above",
                                                  config=cfg))
    (xa, ca), (xb, cb) = out["numba", "on"], out["numpy", "on"]
    np.testing.assert_allclose(xa, xb, atol=1e-6)
    np.testing.assert_allclose(ca, cb, rtol=1e-6, atol=1e-9)
    fin = np.all(np.isfinite(ca), axis=1)
    assert fin.sum() >= 4
    assert np.any(ca[fin] > out["numba", "off"][1][fin] * (1 + 1e-3))
