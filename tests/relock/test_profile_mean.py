"""The fused row's point at its height profile's mean (``JointConfig.estimate``), through
``relock.locate``: exact on noise-free reads, and otherwise a point inside the minimum's CI
whose own CI is never narrower than the minimum's."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import relock
from relock import synth
from relock.config import JointConfig, LocateConfig, LocateError
from relock.primitives import C0_M_S, TWO_PI

TAGS = np.array([[1.0, 1.1, 0.9], [1.6, 1.3, 1.35], [2.2, 1.2, 0.55]])


def _table(sigma_rad: float, seed: int, bias_m: float = 0.0):
    """Three antennas (0.6, 1.0, 1.4 m, level, facing left) on a 3 m S path; the top
    antenna's phase optionally carries a smooth range bias (``bias_m`` amplitude, a sine
    of 0.8 m period along the path), a systematic error the model does not have."""
    rng = np.random.default_rng(seed)
    base, hd = synth.s_path(240, 3.0, 0.3, 1.0)
    tabs = []
    for j, h in enumerate((0.6, 1.0, 1.4)):
        pos, bore = synth.mount(base, hd, np.array([0.0, 0.0, h]), synth.tilted_boresight(0.0))
        tb = synth.simulate_reads(TAGS, pos, bore, rng=rng, sigma_rad=sigma_rad,
                                  antenna_id=str(j + 1))
        if bias_m and j == 2:
            k = 4.0 * np.pi * tb.freq_hz / C0_M_S
            bias = bias_m * np.sin(TWO_PI * tb.antenna_pos_m[:, 0] / 0.8)
            tb = dataclasses.replace(tb, phase_rad=(tb.phase_rad + k * bias) % TWO_PI)
        tabs.append(tb)
    return synth.concat(tabs)


def _fused(table, estimate: str):
    est = relock.locate(table, config=LocateConfig(joint=JointConfig(estimate=estimate)))
    f = est.antenna == "fused"
    o = np.argsort(est.tag[f])
    return (np.column_stack([est.x[f], est.y[f], est.z[f]])[o],
            np.column_stack([est.ci_x[f], est.ci_y[f], est.ci_z[f]])[o], est.reliable[f][o])


@pytest.mark.slow
def test_noise_free_reads_are_recovered_exactly_by_either_estimate():
    """No noise: the residuals' likelihood is a spike at the minimum, so the profile's mean
    is the minimum, which is the truth, with the same CI (the CI itself stays finite: its
    priors for pose and polarisation do not vanish with the noise)."""
    table = _table(0.0, 0)
    (p_c, ci_c, rel_c), (p_m, ci_m, rel_m) = (_fused(table, e)
                                              for e in ("profile_mean", "minimum"))
    np.testing.assert_allclose(p_c, TAGS, atol=1e-6)
    np.testing.assert_allclose(p_m, TAGS, atol=1e-6)
    np.testing.assert_allclose(ci_c, ci_m, rtol=1e-9)
    assert rel_c.sum() >= 2 and (rel_c == rel_m).all()


@pytest.mark.slow
@pytest.mark.parametrize("bias_m", [0.0, 0.03])
def test_profile_mean_stays_inside_the_minimum_ci_and_never_narrows_it(bias_m):
    """With noise (and one antenna smoothly biased): every fused row's point lies within
    the minimum's CI of the minimum, its CI is at least the minimum's on every axis (so a
    row is reliable only if the minimum's is), and rows the profile does not move keep the
    minimum's CI exactly."""
    for seed in range(3):
        table = _table(0.15, seed, bias_m)
        p_m, ci_m, rel_m = _fused(table, "minimum")
        p_c, ci_c, rel_c = _fused(table, "profile_mean")
        assert np.all(np.isfinite(p_m)) and np.all(np.isfinite(p_c))
        assert np.all(np.abs(p_c - p_m) <= ci_m + 1e-12), (seed, p_c - p_m, ci_m)
        assert np.all(ci_c >= ci_m - 1e-12), (seed, ci_c, ci_m)
        assert not np.any(rel_c & ~rel_m)
        same = np.all(p_c == p_m, axis=1)
        np.testing.assert_array_equal(ci_c[same], ci_m[same])


def test_joint_estimate_setting_is_checked():
    with pytest.raises(LocateError, match="estimate"):
        JointConfig(estimate="median")
