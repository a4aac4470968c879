"""Two-ray multipath phase deviation: closed forms vs Monte Carlo of the model itself."""

import numpy as np
import pytest

from relock import multipath as mp

RHOS = [0.05, 0.3, 0.5, 0.9, 0.99, 0.9999, 1.0, 1.5]


def _ks(x: np.ndarray, cdf) -> float:
    x = np.sort(x)
    n = x.size
    F = cdf(x)
    return float(max(np.max(np.arange(1, n + 1) / n - F), np.max(F - np.arange(n) / n)))


@pytest.mark.parametrize("rho", RHOS)
def test_cdf_matches_monte_carlo_ks(rho):
    rng = np.random.default_rng(int(rho * 1e4))
    x = mp.sample(rho, 1_000_000, rng)
    assert _ks(x, lambda p: mp.phase_cdf(p, rho)) < 0.01
    # and the sampler is the model: atan2 of the two-ray sum
    d = np.random.default_rng(0).uniform(0, 2 * np.pi, 5)
    np.testing.assert_allclose(np.angle(1 + rho * np.exp(1j * d)),
                               np.arctan2(rho * np.sin(d), 1 + rho * np.cos(d)))


@pytest.mark.parametrize("rho", [0.3, 0.7, 0.95, 1.5])
def test_pdf_is_derivative_of_cdf_and_matches_histogram(rho):
    m = float(mp.max_deviation(rho))
    g = np.linspace(-m, m, 2001)[1:-1] * 0.999
    h = 1e-6
    num = (mp.phase_cdf(g + h, rho) - mp.phase_cdf(g - h, rho)) / (2 * h)
    np.testing.assert_allclose(mp.phase_pdf(g, rho), num, rtol=1e-4, atol=1e-6)
    x = mp.sample(rho, 400_000, np.random.default_rng(1))
    edges = np.linspace(-0.8 * m, 0.8 * m, 21)
    hist, _ = np.histogram(x, edges)
    prob = np.diff(mp.phase_cdf(edges, rho))
    np.testing.assert_allclose(hist / x.size, prob, atol=3e-3)


def test_max_deviation_and_support():
    for rho in (0.1, 0.5, 0.9):
        x = mp.sample(rho, 200_000, np.random.default_rng(2))
        m = float(mp.max_deviation(rho))
        assert np.abs(x).max() <= m + 1e-12 and np.abs(x).max() > m - 1e-3
        assert np.isclose(m, np.arcsin(rho))
        assert mp.phase_pdf(m * 1.01, rho) == 0.0
        assert mp.phase_cdf(m, rho) == 1.0 and mp.phase_cdf(-m, rho) == 0.0
    assert float(mp.max_deviation(1.0)) == pytest.approx(np.pi / 2)
    assert float(mp.max_deviation(2.0)) == pytest.approx(np.pi)
    assert mp.phase_cdf(0.3, 0.0) == 1.0 and mp.phase_cdf(-0.3, 0.0) == 0.0
    with pytest.raises(mp.MultipathError):
        mp.phase_pdf(0.0, -0.1)


def test_papers_printed_equations_checked():
    rho = 0.5
    phi = np.linspace(-0.5, 0.5, 101)
    # (15): the same density as ours for rho < 1
    paper15 = 1.0 / (np.pi * np.sqrt(rho**2 + (rho**2 - 1) * np.tan(phi) ** 2))
    np.testing.assert_allclose(paper15, mp.phase_pdf(phi, rho), rtol=1e-12)
    # (16) as printed equals 2F - 1: it runs from -1 to 1, not a CDF; KS against the model fails
    np.testing.assert_allclose(mp.paper_cdf_printed(phi, rho), 2 * mp.phase_cdf(phi, rho) - 1,
                               atol=1e-12)
    x = mp.sample(rho, 100_000, np.random.default_rng(3))
    assert _ks(x, lambda p: mp.paper_cdf_printed(p, rho)) > 0.4
    # (17) read as atan(rho sin(acos(-rho)) / (1 - rho^2)) is asin(rho)
    r = np.array([0.1, 0.5, 0.9])
    np.testing.assert_allclose(np.arctan(r * np.sin(np.arccos(-r)) / (1 - r**2)),
                               mp.max_deviation(r))
