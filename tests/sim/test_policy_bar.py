"""benchmarks/policy_bar.py: its pass share against the t-test's closed-form power, its blocks
and its bad input; benchmarks/planner_variants.py's bad input."""

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import nct
from scipy.stats import t as student_t

_BENCH = Path(__file__).resolve().parents[2] / "benchmarks"


def _module(name: str = "policy_bar"):
    spec = importlib.util.spec_from_file_location(name, _BENCH / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def _run(path: Path, gains: np.ndarray, seed0: int = 0) -> Path:
    """A policies.json where ppo beats straight and v by `gains` (n,) reliable tags per seed,
    and by 0.1 tags per metre everywhere."""
    eps = []
    for i, g in enumerate(gains):
        s = seed0 + i
        eps.append({"policy": "ppo", "seed": s, "n_reliable": float(g), "distance_m": 5.0,
                    "reliable_per_m": 0.1})
        for b in ("straight", "v"):
            eps.append({"policy": b, "seed": s, "n_reliable": 0.0, "distance_m": 5.4,
                        "reliable_per_m": 0.0})
    path.write_text(json.dumps({"episodes": eps}))
    return path


def test_pass_share_is_the_one_sided_t_tests_power():
    """Resampling n of many seeds whose gains are N(μ, σ²): the share of sets whose 95 %
    interval is above zero is the power of the one-sided t-test at 2.5 %, 1 − F(t*; n − 1,
    √n μ/σ) of the noncentral t."""
    mod = _module()
    rng = np.random.default_rng(1)
    d = rng.normal(1.0, 2.5, 4000)
    d = 1.0 + (d - d.mean()) * 2.5 / d.std()  # the sample's moments exactly μ and σ
    diff = {(b, m): (d if m == "n_reliable" else np.full(d.size, 0.1))
            for b in mod.BASELINES for m in mod.METRICS}
    for n in (10, 20, 40):
        power = 1.0 - nct.cdf(student_t.ppf(0.975, n - 1), n - 1, np.sqrt(n) * 1.0 / 2.5)
        share = mod.pass_share(diff, n, 20000, np.random.default_rng(2))
        assert share == pytest.approx(power, abs=0.015), n


def test_blocks_pool_and_refusals(tmp_path, capsys):
    mod = _module()
    a = _run(tmp_path / "a.json", np.array([2.0, 3.0] * 10))  # a clear win
    b = _run(tmp_path / "b.json", np.array([-1.0, 1.5] * 10), seed0=100)  # a coin flip
    assert mod.main([str(a), str(b), "--n", "20", "--draws", "200"]) == 0
    out = capsys.readouterr().out
    rows = {line.split(" (")[0]: line for line in out.splitlines() if "(20)" in line or
            "(40)" in line}
    m, lo, hi = mod.paired(np.array([2.0, 3.0] * 10))
    h = student_t.ppf(0.975, 19) * np.std([2.0, 3.0] * 10, ddof=1) / np.sqrt(20)
    assert (m, lo, hi) == pytest.approx((2.5, 2.5 - h, 2.5 + h), rel=1e-12)
    assert rows["0–19"].endswith("pass") and rows["100–119"].endswith("no")
    assert rows["pooled"].endswith("pass")
    # an episode that two runs disagree on, a plot that exists, too few seeds: one line, 2
    c = _run(tmp_path / "c.json", np.array([9.0] * 20))
    mine = tmp_path / "mine.png"
    mine.write_text("not a plot")
    for argv in ([str(a), str(c)], [str(a), "--plot", str(mine)],
                 [str(tmp_path / "missing.json")], [str(a), "--n", "1"]):
        assert mod.main(argv) == 2
        assert capsys.readouterr().err.count("\n") == 1
    assert mine.read_text() == "not a plot"


def test_repeats_pair_each_seeds_mean_over_common_repeats(tmp_path, capsys):
    """`testbed policies --repeats`: a seed's difference is its mean over the repeats the
    policy and both baselines played; a baseline's repeat without the policy's is left out."""
    mod = _module()
    eps = []
    for s in range(4):
        for k, g in enumerate((1.0 + s, 3.0 + s)):  # per-seed means 2, 3, 4, 5
            eps.append({"policy": "ppo", "seed": s, "repeat": k, "n_reliable": g,
                        "distance_m": 5.0, "reliable_per_m": 0.1})
            for b in ("straight", "v"):
                eps.append({"policy": b, "seed": s, "repeat": k, "n_reliable": 0.0,
                            "distance_m": 5.4, "reliable_per_m": 0.0})
    eps.append({"policy": "v", "seed": 0, "repeat": 2, "n_reliable": 99.0, "distance_m": 5.4,
                "reliable_per_m": 0.0})
    path = tmp_path / "rep.json"
    path.write_text(json.dumps({"episodes": eps}))
    by, order = mod.load_episodes([path])
    assert mod.common_repeats(by, "ppo", 0) == [0, 1]
    diff = mod.differences(by, "ppo", order)
    assert diff[("v", "n_reliable")] == pytest.approx([2.0, 3.0, 4.0, 5.0])
    assert mod.main([str(path), "--n", "4", "--draws", "10", "--block", "4"]) == 0
    assert "its mean over 2 repeats" in capsys.readouterr().out


def test_variance_split_of_layout_effects_and_noise(tmp_path, capsys):
    """ppo − baseline = a_s ± c on seed s's two repeats: the noise part is the within-seed
    variance 2c², the layouts' the variance of the a_s less c² (noise / 2 repeats); the
    first-repeat pass share uses repeat 0 alone."""
    mod = _module()
    a, c = np.arange(10.0), 1.0
    eps = []
    for s in range(10):
        for k in (0, 1):
            eps.append({"policy": "ppo", "seed": s, "repeat": k, "distance_m": 5.0,
                        "n_reliable": a[s] + (c if k == 0 else -c), "reliable_per_m": 0.1})
            for b in ("straight", "v"):
                eps.append({"policy": b, "seed": s, "repeat": k, "n_reliable": 0.0,
                            "distance_m": 5.4, "reliable_per_m": 0.0})
    path = tmp_path / "split.json"
    path.write_text(json.dumps({"episodes": eps}))
    by, order = mod.load_episodes([path])
    tot, noise, layout, k = mod.variance_split(by, "ppo", order, "v")
    values = np.concatenate([a + c, a - c])
    assert k == 2 and noise == pytest.approx(2 * c * c, rel=1e-12)
    assert layout == pytest.approx(np.var(a, ddof=1) - c * c, rel=1e-12)
    assert tot == pytest.approx(np.var(values, ddof=1), rel=1e-12)
    first = mod.differences(mod.first_repeats(by, "ppo", order, 1), "ppo", order)
    assert first[("v", "n_reliable")] == pytest.approx(a + c)
    assert mod.main([str(path), "--n", "10", "--draws", "10", "--block", "10"]) == 0
    out = capsys.readouterr().out
    assert "the first 1 repeats" in out and "the first 2 repeats" in out


def test_planner_variants_refuse_what_they_do_not_know(capsys):
    mod = _module("planner_variants")
    assert set(mod.VARIANTS) >= {"defaults", "40deg-gain3-no-turn-back"}
    for argv in (["--only", "fast"], ["--seeds", "2000"], ["--seeds", "x"], ["--jobs", "0"]):
        assert mod.main(argv) == 2
        assert capsys.readouterr().err.count("\n") == 1
