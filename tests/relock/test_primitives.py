"""relock.primitives: the grouped median against numpy's; finite rows."""

import numpy as np
import pytest


def test_grouped_median_is_numpys_median_per_group():
    from relock.primitives import grouped_median

    rng = np.random.default_rng(4)
    g = rng.integers(0, 9, 200)
    g[g == 3] = 4                      # group 3 has no values
    v = rng.normal(size=200)
    med = grouped_median(v, g, 10)     # group 9: none either
    for k in range(10):
        if np.any(g == k):
            assert med[k] == pytest.approx(np.median(v[g == k]), abs=1e-15)
        else:
            assert np.isnan(med[k])
    assert np.isnan(grouped_median(np.zeros(0), np.zeros(0, np.int64), 3)).all()


def test_finite_rows_is_every_entry_finite():
    from relock.primitives import finite_rows

    rng = np.random.default_rng(2)
    a = rng.normal(size=(500, 3))
    a[rng.random((500, 3)) < 0.1] = np.nan
    a[rng.random((500, 3)) < 0.05] = -np.inf
    a[7] = np.inf
    want = np.all(np.isfinite(a), axis=1)
    assert 0 < want.sum() < 500
    assert np.array_equal(finite_rows(a), want)
    assert np.array_equal(finite_rows(np.asfortranarray(a[::2])), want[::2])


def test_run_cumsum_sums_each_run_as_alone():
    """`run_cumsum`: each run's running sums equal `np.cumsum` of that run alone, bit for
    bit, for runs of every length (1 to 70, in any order) and none."""
    from relock.primitives import run_cumsum

    rng = np.random.default_rng(3)
    lengths = rng.permutation(np.r_[np.arange(1, 71), [1, 1, 2, 64, 65]])
    v = rng.normal(0.0, 1.0, int(lengths.sum())) * 10.0 ** rng.integers(-3, 4, lengths.sum())
    first = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    got = run_cumsum(v, first)
    for a, m in zip(first.tolist(), lengths.tolist()):
        np.testing.assert_array_equal(got[a:a + m], np.cumsum(v[a:a + m]))
    assert run_cumsum(np.zeros(0), np.zeros(0, np.int64)).shape == (0,)
