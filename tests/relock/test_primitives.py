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


def test_cross3_is_numpys_cross_bit_for_bit():
    from relock.primitives import cross3

    rng = np.random.default_rng(5)
    a = rng.normal(size=(300, 3))
    b = rng.normal(size=(300, 3)) * 1e3
    a[4] = [np.inf, 0.0, 1.0]
    b[9] = [np.nan, 2.0, -0.0]
    z = np.array([0.0, 0.0, 1.0])
    for x, y in ((a, b), (z, a), (a, z), (a[:, None], b[None, :7])):
        np.testing.assert_array_equal(cross3(x, y), np.cross(x, y))
    assert np.signbit(cross3(z, -np.eye(3)[1:2] * 0.0)).tolist() == \
        np.signbit(np.cross(z, -np.eye(3)[1:2] * 0.0)).tolist()


def test_nan_to_num_is_numpys_and_a_copy():
    from relock.primitives import nan_to_num

    rng = np.random.default_rng(6)
    a = rng.normal(size=(50, 3))
    got = nan_to_num(a)
    np.testing.assert_array_equal(got, np.nan_to_num(a))
    assert got is not a and not np.shares_memory(got, a)
    a[[1, 2, 3], [0, 1, 2]] = [np.nan, np.inf, -np.inf]
    for kw in ({}, {"nan": 1.0, "posinf": 1e12}, {"nan": np.inf}):
        np.testing.assert_array_equal(nan_to_num(a, **kw), np.nan_to_num(a, **kw))
    assert nan_to_num(np.float64(np.nan)) == 0.0
    np.testing.assert_array_equal(nan_to_num(np.array([1, 2])), [1, 2])
