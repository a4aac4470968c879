"""The wrapped-phase path (``relock.wrapped``): reads farther apart than lambda/4, solved
without unwrapping; exact on noise-free reads, honest CIs under phase noise, ambiguous
passes never reliable."""

from __future__ import annotations

import numpy as np
import pytest

import relock
from relock import synth
from relock.config import CalibrationConfig, LocateConfig, WrappedConfig
from relock.primitives import C0_M_S, TWO_PI
from relock.wrapped import coherent_sum, wrapped_cost, wrapped_lm

FREQ_HZ = 866.9e6
LAMBDA_M = C0_M_S / FREQ_HZ
#: four antennas on one mast (the simulated robot's): height [m], tilt [deg]
MAST = ((0.63, 30.0), (1.07, 15.0), (1.53, -15.0), (1.93, -30.0))
OFF = LocateConfig()                                   # the default: the path off
ON = LocateConfig(wrapped=WrappedConfig(enabled=True))


def _pass(rng: np.random.Generator, tags: np.ndarray, *, step_m: float, curved: bool,
          sigma_rad: float, mast=MAST, lateral_jitter_m: float = 0.0,
          length_m: float = 3.0):
    """The mast driven along x (an S bend or straight), one read of every tag per antenna
    every ``step_m`` of travel, antennas in turn (so consecutive reads of one track are
    ``step_m`` apart); recorded positions with i.i.d. lateral jitter."""
    n = int(round(length_m / step_m)) + 1
    if curved:
        base, hd = synth.s_path(n, length_m, 0.3, 0.5)
    else:
        base, hd = synth.straight_path(n, length_m)
    tabs = []
    for a, (h, el) in enumerate(mast):
        pos, bore = synth.mount(base, hd, np.array([0.0, 0.0, h]), synth.tilted_boresight(el))
        tb = synth.simulate_reads(tags, pos, bore, rng=rng, sigma_rad=sigma_rad,
                                  freq_hz=FREQ_HZ, t_s=np.arange(n) * 1.0 + a * 0.25,
                                  antenna_id=str(a + 1), fov_deg=60.0)
        if lateral_jitter_m:
            rec = tb.antenna_pos_m.copy()
            rec[:, 1] += rng.normal(0.0, lateral_jitter_m, rec.shape[0])
            tb = relock.ReadTable(tag=tb.tag, antenna=tb.antenna, t_s=tb.t_s,
                                  phase_rad=tb.phase_rad, freq_hz=tb.freq_hz,
                                  antenna_pos_m=rec, boresight=tb.boresight)
        tabs.append(tb)
    return synth.sort_by_time(synth.concat(tabs))


def _fused(est):
    f = np.asarray(est.antenna) == "fused"
    order = np.argsort(np.asarray(est.tag)[f])
    xyz = np.stack([est.x, est.y, est.z], axis=1)[f][order]
    ci = np.stack([est.ci_x, est.ci_y, est.ci_z], axis=1)[f][order]
    return xyz, ci, np.asarray(est.status)[f][order], np.asarray(est.reliable)[f][order]


def _tags(rng: np.random.Generator, n: int, length_m: float = 3.0) -> np.ndarray:
    return np.stack([rng.uniform(0.8, length_m - 0.8, n), rng.uniform(0.7, 1.3, n),
                     rng.uniform(0.3, 2.2, n)], axis=1)


def test_coherent_sum_peaks_at_the_truth_and_the_descent_reaches_it():
    """Noise-free wrapped reads 25 cm apart (3 lambda/4): the coherent sum equals the read
    count at the tag (every phasor aligned, any offsets) and less anywhere else sampled;
    the wrapped-residual descent returns to the tag from 3 cm away (cost 0)."""
    rng = np.random.default_rng(3)
    tag = np.array([1.4, 1.0, 1.2])
    n = 13
    base, hd = synth.s_path(n, 3.0, 0.3, 0.5)
    pos, k, th, seg = [], [], [], []
    for s, (h, el) in enumerate(MAST):
        a, _ = synth.mount(base, hd, np.array([0.0, 0.0, h]), synth.tilted_boresight(el))
        kk = 4 * np.pi / LAMBDA_M
        d = np.linalg.norm(tag - a, axis=1)
        pos.append(a)
        k.append(np.full(n, kk))
        th.append((kk * d + rng.uniform(0, TWO_PI)) % TWO_PI)
        seg.append(np.full(n, s))
    P, K, TH, SG = (np.concatenate(v) for v in (pos, k, th, seg))
    assert np.all(np.linalg.norm(np.diff(P[:n], axis=0), axis=1) > LAMBDA_M / 4)
    h_true = coherent_sum(tag[None], P, K, TH, SG, 4)[0]
    assert h_true == pytest.approx(P.shape[0], rel=1e-5)
    others = tag + rng.uniform(-0.5, 0.5, (4000, 3))
    h = coherent_sum(others, P, K, TH, SG, 4)
    assert h.max() < h_true
    assert h[np.linalg.norm(others - tag, axis=1) > 0.2].max() < 0.9 * h_true
    q = np.zeros(P.shape[0], np.int64)
    p, F = wrapped_lm((tag + [0.03, -0.02, 0.02])[None], q, P, K, TH, SG, 4)
    np.testing.assert_allclose(p[0], tag, atol=1e-6)
    assert F[0] < 1e-10
    assert wrapped_cost(tag[None], q, P, K, TH, SG, 4)[0] < 1e-20


@pytest.mark.slow
def test_noise_free_sparse_reads_on_a_curved_path_are_recovered_exactly():
    """Reads 25 cm apart on every track: the unwrapped path leaves every tag unsolved
    (sparse_reads / too_few_reads); the wrapped path finds each exactly, unique, reliable,
    and says so in its status."""
    rng = np.random.default_rng(0)
    tags = _tags(rng, 4)
    tb = _pass(rng, tags, step_m=0.25, curved=True, sigma_rad=0.0)
    _, _, st_off, rel_off = _fused(relock.locate(tb, config=OFF))
    assert np.isin(st_off, ("sparse_reads", "too_few_reads")).all() and not rel_off.any()
    xyz, ci, st, rel = _fused(relock.locate(tb, config=ON))
    assert (st == "wrapped").all() and rel.all(), st
    np.testing.assert_allclose(xyz, tags, atol=1e-4)
    # noise-free reads: the CI is the pose and path-shape terms' (shared by the antennas)
    assert np.all(ci < 0.6)


@pytest.mark.slow
def test_an_ambiguous_straight_sparse_pass_is_not_reliable():
    """One antenna height, a straight pass with 1 cm localisation jitter, reads 25 cm
    apart: the tag may lie anywhere on a circle about the path, so neither the wrapped
    path nor anything else may call it reliable."""
    rng = np.random.default_rng(5)
    tags = _tags(rng, 3)
    tb = _pass(rng, tags, step_m=0.25, curved=False, sigma_rad=0.1, mast=((1.0, 20.0),),
               lateral_jitter_m=0.01)
    est = relock.locate(tb, config=ON)
    _, _, st, rel = _fused(est)
    assert not rel.any() and not np.asarray(est.reliable).any(), st


@pytest.mark.slow
def test_wrapped_ci_covers_the_truth_under_phase_noise_monte_carlo():
    """Monte Carlo under i.i.d. phase noise (0.3 rad) with reads 25 cm apart and no pose
    error. The peak's curvature (the plain CI, sigma^2 (J^T J)^-1 at the wrapped peak)
    covers an axis for about 95 % of the reliable rows (pooled over the axes: 90-99 %;
    measured 96 %); the calibrated CI,
    with its localisation terms off, is wider still (>= 95 %); no reliable row is more
    than 3x its CI off."""
    cfg = LocateConfig(calibration=CalibrationConfig(pose_sigma_m=0.0, height_sigma_m=0.0,
                                                     shape_sigma_m=0.0), wrapped=ON.wrapped)
    for ci_method, lo, hi in (("paper", 0.90, 0.99), ("calibrated", 0.95, 1.0)):
        inside, far, n_rel = [], 0, 0
        for seed in range(5):
            rng = np.random.default_rng(100 + seed)
            tags = _tags(rng, 8)
            tb = _pass(rng, tags, step_m=0.25, curved=True, sigma_rad=0.3)
            xyz, ci, st, rel = _fused(relock.locate(tb, config=cfg, ci_method=ci_method))
            assert set(st[rel]) <= {"wrapped"}
            e = np.abs(xyz - tags)[rel]
            inside.append(e <= ci[rel])
            far += int(np.any(e > 3 * ci[rel], axis=1).sum())
            n_rel += int(rel.sum())
        cov = float(np.concatenate(inside).mean())
        assert n_rel >= 25
        assert lo <= cov <= hi, (ci_method, cov)
        assert far == 0


@pytest.mark.slow
def test_unique_peaks_are_not_wrong_monte_carlo():
    """The likelihood-ratio margin: with heavy phase noise (0.5 rad) and reads 35 cm apart
    many tags have a second basin nearly as good (aliases lie >= ~20 cm apart). No row
    called unique ("wrapped") may lie in a wrong basin (> 20 cm off), while the margin
    leaves the doubtful ones ambiguous, never reliable."""
    wrong = unique = ambiguous = 0
    for seed in range(6):
        rng = np.random.default_rng(200 + seed)
        tags = _tags(rng, 8)
        tb = _pass(rng, tags, step_m=0.35, curved=True, sigma_rad=0.5)
        xyz, _, st, rel = _fused(relock.locate(tb, config=ON))
        u = st == "wrapped"
        unique += int(u.sum())
        ambiguous += int((st == "wrapped_ambiguous").sum())
        wrong += int((np.linalg.norm(xyz - tags, axis=1)[u] > 0.2).sum())
        assert not rel[st == "wrapped_ambiguous"].any()
    assert unique >= 10 and ambiguous >= 10, (unique, ambiguous)
    assert wrong == 0, (wrong, unique)


@pytest.mark.slow
def test_cli_wrapped_flag_statuses_and_hints(tmp_path, capsys):
    """``locate --wrapped`` solves sparse reads and says so per status; without it the
    sparse rows' hint names the flag; the paper's method refuses it (one line, exit 2)."""
    from relock.cli import main
    from relock.io import read_estimates, write_read_table

    rng = np.random.default_rng(1)
    tags = _tags(rng, 2)
    p = tmp_path / "reads.csv"
    write_read_table(p, _pass(rng, tags, step_m=0.25, curved=True, sigma_rad=0.05))
    out = tmp_path / "e.csv"
    assert main(["locate", str(p), "--out", str(out)]) == 0
    txt = capsys.readouterr().out
    assert "--wrapped" in txt and "lambda/4" in txt
    assert main(["locate", str(p), "--out", str(out), "--wrapped"]) == 0
    txt = capsys.readouterr().out
    est = read_estimates(out)
    f = np.asarray(est.antenna) == "fused"
    assert (np.asarray(est.status)[f] == "wrapped").all() and np.asarray(est.reliable)[f].all()
    assert "wrapped" in txt and "status wrapped" in txt
    rc = main(["locate", str(p), "--out", str(tmp_path / "e2.csv"), "--wrapped",
               "--method", "paper"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "--wrapped" in err and "\n" not in err
