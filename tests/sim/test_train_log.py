"""The training log of `sim.policies.train_ppo` (`sim.policies.train_log`): rolling means,
the curve's CSV and PNG, and the paired per-episode table of `testbed policies`."""

from __future__ import annotations

import numpy as np
import pytest

from sim.policies.train_log import (
    CurveRow,
    format_duration,
    is_curve_csv,
    is_png,
    read_curve_csv,
    rolling_mean,
    write_curve_csv,
    write_curve_png,
)


def test_rolling_mean_is_the_mean_of_the_last_window_values():
    x = np.random.default_rng(3).normal(size=37)
    for w in (1, 5, 50):
        want = [x[max(0, i + 1 - w):i + 1].mean() for i in range(x.size)]
        np.testing.assert_allclose(rolling_mean(x, w), want, rtol=1e-12, atol=1e-12)
    assert rolling_mean(np.array([]), 5).size == 0


def test_format_duration():
    assert [format_duration(s) for s in (0, 12.4, 65, 3725, -3)] == \
        ["0s", "12s", "1m05s", "1h02m", "0s"]


def _rows(n: int) -> list[CurveRow]:
    rng = np.random.default_rng(0)
    return [CurveRow(64 * (k + 1), 0.5 * k, float(rng.normal()), 60, int(rng.integers(0, 50)),
                     50, float(rng.uniform(0, 5)), bool(k % 3 == 0)) for k in range(n)]


def test_curve_csv_round_trips_and_is_recognised(tmp_path):
    rows = _rows(7)
    p = tmp_path / "c.csv"
    write_curve_csv(p, rows)
    assert is_curve_csv(p) and read_curve_csv(p) == rows
    other = tmp_path / "o.csv"
    other.write_text("a,b\n1,2\n")
    assert not is_curve_csv(other)
    with pytest.raises(ValueError, match="not a training curve"):
        read_curve_csv(other)


def test_curve_png_is_a_png(tmp_path):
    p = tmp_path / "c.png"
    write_curve_png(p, _rows(30), "test", window=5)
    assert is_png(p) and p.stat().st_size > 10_000
    assert not is_png(tmp_path / "missing.png")


def test_paired_table_per_episode_counts_tags_not_metres():
    """ppo − v in reliable tags per episode: +2, +4, +6 (mean +4, sd 2, n 3) while per metre
    ppo drives twice as far and loses; equal counts are ties."""
    from scipy.stats import t as student_t

    from sim.policies.evaluate import EpisodeResult, paired_table

    def ep(pol, seed, n_rel, dist):
        return EpisodeResult("procgen", pol, seed, 10, 10.0, dist, 50, 50, n_rel, n_rel / dist,
                             0.1, 0.1, 0.1, n_rel, 0, 10, 0.0, 0.0)

    res = [ep("ppo", s, 10 + 2 * s, 4.0) for s in (1, 2, 3)]
    res += [ep("v", s, 10, 1.0) for s in (1, 2, 3)]
    res += [ep("straight", s, 10 + 2 * s, 2.0) for s in (1, 2, 3)]
    text = paired_table(res, "ppo", "n_reliable")
    assert "per ep." in text.splitlines()[0]
    rows = {line.split()[3]: (_numbers(line), line.split()[-1])
            for line in text.splitlines()[2:]}
    half = student_t.ppf(0.975, 2) * 2.0 / np.sqrt(3)
    (mean, lo, hi), wtl = rows["v"]
    assert mean == pytest.approx(4.0)
    assert lo == pytest.approx(4.0 - half, abs=0.01) and hi == pytest.approx(4.0 + half, abs=0.01)
    assert wtl == "3/0/0" and rows["straight"][1] == "0/3/0"
    per_m = {line.split()[3]: _numbers(line) for line in
             paired_table(res, "ppo").splitlines()[2:]}
    assert per_m["v"][0] < 0  # fewer per metre: it drove 4 m for what v found in 1 m


def _numbers(line: str) -> list[float]:
    import re

    return [float(x) for x in re.findall(r"[+-]\d+\.\d+", line)]
