"""The fidelity rows' tag-resampling intervals (`sim.studies.fidelity_bootstrap`)."""

import math

import numpy as np
import pytest

import relock
from relock.io import EstimateTable
from relock.synth import shelf_scene
from sim.studies.fidelity import Row, statistics
from sim.studies.fidelity_bootstrap import ratio_intervals, resample


def _dataset(seed: int, sigma_rad: float):
    table, xyz = shelf_scene(8, 150, np.random.default_rng(seed), sigma_rad=sigma_rad,
                             length_m=6.0, n_samples=2400)
    truth = {f"T{i:04d}": p for i, p in enumerate(xyz)}
    return table, truth, relock.locate(table)


@pytest.fixture(scope="module")
def real():
    return _dataset(0, 0.05)


def test_resample_keeps_each_drawn_tag_whole_under_a_new_name(real):
    table, truth, est = real
    draw = ["T0001", "T0003", "T0001"]
    reads, est2, truth2 = resample(table, est, truth, draw)
    assert list(truth2) == ["T0001#0", "T0003#1", "T0001#2"]
    for name, tag in zip(truth2, draw, strict=True):
        np.testing.assert_array_equal(truth2[name], truth[tag])
        mine, orig = reads.tag == name, table.tag == tag
        assert mine.sum() == orig.sum() > 0
        np.testing.assert_array_equal(reads.phase_rad[mine], table.phase_rad[orig])
        assert isinstance(est2, EstimateTable)
        np.testing.assert_array_equal(est2.x[est2.tag == name], est.x[est.tag == tag])


def test_a_sample_against_itself_has_every_interval_at_one(real):
    table, truth, est = real
    iv = ratio_intervals(statistics, table, truth, est, table, truth, est, ["1"],
                         resamples=20, seed=1)
    assert iv, "no rows"
    finite = {k: v for k, v in iv.items() if math.isfinite(v[0])}
    assert "ant 1: error mean m" in finite and "ant 1: gap p90 s" in finite
    for lo, hi in finite.values():
        assert lo == pytest.approx(1.0) and hi == pytest.approx(1.0)


def test_the_interval_holds_the_full_sample_ratio_and_is_seeded(real):
    table, truth, est = real
    # the same tags read with 6x the phase noise: the residual rows scale, the read rows stay
    noisy = _dataset(0, 0.30)
    s_table, s_est = noisy[0], noisy[2]
    full_r = statistics(table, truth, ["1"], None, True, est)
    full_s = statistics(s_table, truth, ["1"], None, True, s_est)
    a, b = (ratio_intervals(statistics, table, truth, est, s_table, truth, s_est, ["1"],
                            resamples=60, seed=3) for _ in range(2))
    assert a == b
    name = "ant 1: residual rms rad (median)"
    lo, hi = a[name]
    q = full_s[name] / full_r[name]
    assert q > 3.0 and lo <= q <= hi
    lo, hi = a["ant 1: reads/tag/m (median)"]
    assert lo <= 1.0 <= hi


def test_a_flagged_row_is_beyond_noise_only_when_its_whole_interval_is():
    assert Row("x", 1.0, 2.0).beyond_noise  # no interval: a flag stands
    assert Row("x", 1.0, 2.0, 1.5, 3.0).beyond_noise
    assert not Row("x", 1.0, 2.0, 1.2, 3.0).beyond_noise
    assert not Row("x", 1.0, 1.1, 1.5, 3.0).beyond_noise  # within ±30 %: never
    assert Row("x", 1.0, 0.2, 0.1, 0.6).beyond_noise
    assert Row("x", 0.1, 1.0, math.inf, math.inf).beyond_noise
