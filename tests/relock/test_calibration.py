"""Calibrated covariance: coverage under i.i.d. and AR(1) phase noise, singular geometry."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from relock.calibration import (
    CalibrationError,
    calibrated_covariance,
    effective_reads,
    in_front_fraction,
    integrated_autocorrelation,
    mirror_half_width_m,
    plain_covariance,
)
from relock.primitives import C0_M_S, Z95, wavenumber_rad_m

LAMBDA_M = C0_M_S / 866e6
K_RAD_PER_M = 4 * np.pi / LAMBDA_M
NO_POSE = {"pose_sigma_m": 0.0, "height_sigma_m": 0.0}


def _curved_path(n: int) -> np.ndarray:
    """An 'S'-like antenna path, (n, 3) [m], 2.4 m long, height 0.63 m."""
    s = np.linspace(0.0, 2.4, n)
    return np.stack([s, 0.25 * np.sin(2 * np.pi * s / 2.4), np.full(n, 0.63)], axis=1)


def _fit_batch(a_m: np.ndarray, phase_u: np.ndarray, x0: np.ndarray, iters: int = 8):
    """Gauss-Newton for many noise draws at once; a_m (N, 3), phase_u (T, N), x0 (4,)."""
    T = phase_u.shape[0]
    p = np.tile(x0, (T, 1))
    for _ in range(iters):
        d = a_m[None] - p[:, None, :3]  # (T, N, 3)
        dist = np.linalg.norm(d, axis=2)
        model = K_RAD_PER_M * dist + p[:, 3:4]
        jac = np.concatenate(
            [-K_RAD_PER_M * d / dist[..., None], np.ones((T, a_m.shape[0], 1))], axis=2
        )
        r = phase_u - model
        jtr = np.einsum("tnp,tn->tp", jac, r)[..., None]
        step = np.linalg.solve(np.einsum("tnp,tnq->tpq", jac, jac), jtr)[..., 0]
        p = p + step
    d = a_m[None] - p[:, None, :3]
    dist = np.linalg.norm(d, axis=2)
    jac = np.concatenate(
        [-K_RAD_PER_M * d / dist[..., None], np.ones((T, a_m.shape[0], 1))], axis=2
    )
    resid = phase_u - (K_RAD_PER_M * dist + p[:, 3:4])
    return p, jac, resid


def _ar1(rng: np.random.Generator, T: int, N: int, rho: float, sigma: float) -> np.ndarray:
    e = np.empty((T, N))
    innov = rng.normal(0.0, sigma * np.sqrt(1 - rho**2), size=(T, N))
    e[:, 0] = rng.normal(0.0, sigma, size=T)
    for i in range(1, N):
        e[:, i] = rho * e[:, i - 1] + innov[:, i]
    return e


def _coverage(p: np.ndarray, truth: np.ndarray, cov: np.ndarray) -> np.ndarray:
    half = Z95 * np.sqrt(np.einsum("tpp->tp", cov)[:, :3])
    return np.mean(np.abs(p[:, :3] - truth[:3]) <= half, axis=0)


def _simulate(noise: str, T: int = 1500, N: int = 300, seed: int = 7, rho: float = 0.9):
    rng = np.random.default_rng(seed)
    a = _curved_path(N)
    truth = np.array([1.2, 1.1, 0.35, 0.7])
    clean = K_RAD_PER_M * np.linalg.norm(a - truth[:3], axis=1) + truth[3]
    if noise == "iid":
        e = rng.normal(0.0, 0.1, size=(T, N))
    else:
        e = _ar1(rng, T, N, rho=rho, sigma=0.1)
    p, jac, resid = _fit_batch(a, clean[None] + e, truth)
    mask = np.ones((T, N), dtype=bool)
    sigma2 = np.sum(resid**2, axis=1) / (N - 4)
    return a, truth, p, jac, resid, mask, sigma2


def test_iid_noise_calibrated_equals_plain_and_covers_95() -> None:
    a, truth, p, jac, resid, mask, sigma2 = _simulate("iid")
    plain = plain_covariance(jac, mask, sigma2)
    cal = calibrated_covariance(jac, resid, mask, sigma2, **NO_POSE)
    ratio = np.einsum("tpp->tp", cal)[:, :3] / np.einsum("tpp->tp", plain)[:, :3]
    assert 0.97 <= np.median(ratio) <= 1.15, np.median(ratio)
    tau = integrated_autocorrelation(resid, mask)
    assert np.median(tau) < 1.15
    # 93-97% to the Monte Carlo precision of 1,500 draws (+-0.6%)
    for c in (_coverage(p, truth, plain), _coverage(p, truth, cal)):
        assert np.all((c >= 0.93) & (c <= 0.975)), c


def test_ar1_noise_plain_undercovers_calibrated_covers() -> None:
    # rho = 0.9: tau = 19 reads, 600 reads = 32 effectively independent ones
    a, truth, p, jac, resid, mask, sigma2 = _simulate("ar1", T=700, N=600)
    plain = plain_covariance(jac, mask, sigma2)
    cal = calibrated_covariance(jac, resid, mask, sigma2, **NO_POSE)
    c_plain = _coverage(p, truth, plain)
    c_cal = _coverage(p, truth, cal)
    assert np.all(c_plain < 0.7), c_plain  # the textbook CI is ~sqrt(19) too narrow
    assert np.all((c_cal >= 0.92) & (c_cal <= 0.98)), c_cal
    # tau of AR(1) is (1 + rho) / (1 - rho) = 19; fitted residuals see a little less
    tau = integrated_autocorrelation(resid, mask)[:, 0]
    assert 13 < np.median(tau) < 22, np.median(tau)
    assert np.allclose(effective_reads(resid, mask), 600 / tau)


def test_straight_path_is_infinite_never_tiny() -> None:
    rng = np.random.default_rng(3)
    N = 200
    s = np.linspace(0.0, 2.0, N)
    a = np.stack([s, np.zeros(N), np.full(N, 0.63)], axis=1)
    truth = np.array([1.0, 1.0, 0.3, 0.2])
    clean = K_RAD_PER_M * np.linalg.norm(a - truth[:3], axis=1) + truth[3]
    d = a - truth[:3]
    dist = np.linalg.norm(d, axis=1)
    jac = np.concatenate([-K_RAD_PER_M * d / dist[:, None], np.ones((N, 1))], axis=1)[None]
    resid = (rng.normal(0, 0.1, N) + clean - clean)[None]
    mask = np.ones((1, N), dtype=bool)
    sigma2 = np.array([0.01])
    for cov in (
        plain_covariance(jac, mask, sigma2),
        calibrated_covariance(jac, resid, mask, sigma2),
        calibrated_covariance(jac, resid, mask, sigma2, antenna_pos_m=a[None]),
    ):
        var = np.diag(cov[0])
        assert np.isposinf(var[1]) and np.isposinf(var[2])  # the circle: y and z unknown
        assert not np.any(np.isnan(cov))


def test_tag_at_antenna_height_and_too_few_reads_are_infinite() -> None:
    N = 120
    a = _curved_path(N)
    tag = np.array([1.2, 1.1, 0.63])  # in the antenna's plane: d(phase)/dz = 0 for every read
    d = a - tag
    dist = np.linalg.norm(d, axis=1)
    jac = np.concatenate([-K_RAD_PER_M * d / dist[:, None], np.ones((N, 1))], axis=1)
    rng = np.random.default_rng(5)
    resid = rng.normal(0, 0.1, N)
    jac2 = np.stack([jac, jac])
    resid2 = np.stack([resid, resid])
    mask = np.ones((2, N), dtype=bool)
    mask[1, 3:] = False  # three reads for four parameters
    cov = calibrated_covariance(jac2, resid2, mask, np.array([0.01, 0.01]))
    assert np.isposinf(cov[0, 2, 2]) and np.isfinite(cov[0, 0, 0])
    assert np.all(np.isposinf(np.diag(cov[1])))


def test_padding_floor_and_tracks() -> None:
    a, truth, p, jac, resid, mask, sigma2 = _simulate("ar1", T=3, N=300, seed=11)
    base = calibrated_covariance(jac, resid, mask, sigma2, **NO_POSE)
    # padding a tag with garbage rows that the mask excludes changes nothing
    jac_p = np.concatenate([jac, np.full((3, 50, 4), 7.0)], axis=1)
    res_p = np.concatenate([resid, np.full((3, 50), 9.0)], axis=1)
    mask_p = np.concatenate([mask, np.zeros((3, 50), dtype=bool)], axis=1)
    padded = calibrated_covariance(jac_p, res_p, mask_p, sigma2, **NO_POSE)
    np.testing.assert_allclose(padded, base, rtol=1e-12)
    # the pose floor adds its variance to the position block only
    floor = calibrated_covariance(jac, resid, mask, sigma2, pose_sigma_m=0.05, height_sigma_m=0.01)
    np.testing.assert_allclose(
        np.einsum("tpp->tp", floor - base), np.tile([0.0025, 0.0025, 1e-4, 0.0], (3, 1)),
        atol=1e-15,
    )
    # two tracks stacked (correlation estimated per track): about half the variance
    jac2 = np.concatenate([jac, jac], axis=1)
    res2 = np.concatenate([resid, resid], axis=1)
    mask2 = np.ones((3, 600), dtype=bool)
    track = np.repeat(np.array([[0, 1]]), 300, axis=1).repeat(3, axis=0)
    sigma2_2 = np.sum(res2**2, axis=1) / (600 - 4)
    two = calibrated_covariance(jac2, res2, mask2, sigma2_2, track=track, small_sample=False,
                                **NO_POSE)
    one = calibrated_covariance(jac, resid, mask, sigma2, small_sample=False, **NO_POSE)
    ratio = np.einsum("tpp->tp", two) / np.einsum("tpp->tp", one)
    assert np.all((ratio > 0.25) & (ratio < 0.6)), ratio


def test_shape_error_term_is_psd_and_grows_for_straighter_paths() -> None:
    N = 300
    rng = np.random.default_rng(2)
    covs = []
    for bend_m in (0.25, 0.02):
        s = np.linspace(0.0, 2.4, N)
        a = np.stack([s, bend_m * np.sin(2 * np.pi * s / 2.4), np.full(N, 0.63)], axis=1)
        tag = np.array([1.2, 1.1, 0.35])
        d = a - tag
        dist = np.linalg.norm(d, axis=1)
        jac = np.concatenate([-K_RAD_PER_M * d / dist[:, None], np.ones((N, 1))], axis=1)[None]
        resid = rng.normal(0, 0.1, (1, N))
        mask = np.ones((1, N), dtype=bool)
        kw = {"pose_sigma_m": 0.0, "height_sigma_m": 0.0}
        without = calibrated_covariance(jac, resid, mask, np.array([0.01]), **kw)
        with_ = calibrated_covariance(
            jac, resid, mask, np.array([0.01]), antenna_pos_m=a[None], **kw
        )
        extra = with_[0] - without[0]
        assert np.linalg.eigvalsh(extra).min() > -1e-12 * np.abs(extra).max()
        covs.append(np.trace(extra[:3, :3]))
    assert covs[1] > 10 * covs[0]


def test_bad_input() -> None:
    with pytest.raises(CalibrationError, match="jac"):
        calibrated_covariance(np.zeros((2, 3)), np.zeros((2, 3)), np.ones((2, 3), bool), np.ones(2))
    with pytest.raises(CalibrationError, match="sigma2"):
        calibrated_covariance(np.zeros((2, 3, 4)), np.zeros((2, 3)), np.ones((2, 3), bool),
                              np.ones(3))
    with pytest.raises(CalibrationError, match="pose_sigma_m"):
        calibrated_covariance(np.zeros((2, 3, 4)), np.zeros((2, 3)), np.ones((2, 3), bool),
                              np.ones(2), pose_sigma_m=-1.0)


def test_tracks_inferred_from_offset_columns_and_interleaving_is_harmless() -> None:
    a, truth, p, jac, resid, mask, sigma2 = _simulate("ar1", T=2, N=300, seed=13)
    # a joint fit: two tracks (the same path twice, independent AR(1) noise), one offset each
    rng = np.random.default_rng(4)
    r2 = np.concatenate([resid, _ar1(rng, 2, 300, 0.9, 0.1)], axis=1)
    j2 = np.zeros((2, 600, 5))
    j2[:, :300, :4] = jac
    j2[:, 300:, :3] = jac[:, :, :3]
    j2[:, 300:, 4] = 1.0
    m2 = np.ones((2, 600), dtype=bool)
    s2 = np.sum(r2**2, axis=1) / (600 - 5)
    grouped = calibrated_covariance(j2, r2, m2, s2, **NO_POSE)
    explicit = calibrated_covariance(
        j2, r2, m2, s2, track=np.repeat([[0, 1]], 300, axis=1).repeat(2, axis=0), **NO_POSE
    )
    np.testing.assert_allclose(grouped, explicit, rtol=1e-12)
    inter = np.stack([np.arange(300), np.arange(300) + 300], axis=1).ravel()  # time order
    interleaved = calibrated_covariance(j2[:, inter], r2[:, inter], m2, s2, **NO_POSE)
    np.testing.assert_allclose(interleaved, grouped, rtol=1e-10)


def test_plausibility_helpers() -> None:
    ant = np.array([[0.0, 0.0, 0.6], [1.0, 0.0, 0.6], [2.0, 0.0, 0.6]])
    bore = np.tile([0.0, 1.0, 0.0], (3, 1))
    group = np.array([0, 0, 0])
    front = in_front_fraction(group, np.array([[1.0, 1.0, 0.3]]), ant, bore)
    behind = in_front_fraction(group, np.array([[1.0, -0.2, 0.3]]), ant, bore)
    assert front[0] == 1.0 and behind[0] == 0.0
    np.testing.assert_allclose(mirror_half_width_m(np.array([0.2, 1.0]), 0.6), [0.8, 0.8])


def test_implausible_estimates_get_no_confidence_and_mirror_is_covered() -> None:
    N = 300
    a = _curved_path(N)
    bore = np.tile([0.0, 1.0, 0.0], (N, 1))  # facing +y, horizontal
    tags = np.array([[1.2, 1.1, 0.35], [1.2, -0.9, 0.35], [1.2, 1.1, -0.2]])
    jac = np.zeros((3, N, 4))
    for i, tag in enumerate(tags):
        d = a - tag
        jac[i, :, :3] = -K_RAD_PER_M * d / np.linalg.norm(d, axis=1)[:, None]
        jac[i, :, 3] = 1.0
    rng = np.random.default_rng(8)
    resid = rng.normal(0, 0.1, (3, N))
    mask = np.ones((3, N), dtype=bool)
    kw = {"antenna_pos_m": np.stack([a] * 3), "tag_pos_m": tags,
          "boresight": np.stack([bore] * 3)}
    cov = calibrated_covariance(jac, resid, mask, np.full(3, 0.01), **kw)
    assert np.all(np.isfinite(np.diag(cov[0])))
    assert np.isposinf(cov[1, 0, 0]) and np.isposinf(cov[2, 2, 2])  # behind; below the floor
    side = calibrated_covariance(jac, resid, mask, np.full(3, 0.01),
                                 side_assumed=np.array([True, False, False]), **kw)
    assert Z95 * np.sqrt(side[0, 2, 2]) >= 2 * (0.63 - 0.35) - 1e-12
    assert side[0, 0, 0] == cov[0, 0, 0]


def test_flat_position_covariance_equals_padded_form_and_covers() -> None:
    """calibrated_position_covariance (offsets eliminated, flat reads, FFT lag sums, slot
    recursion) gives the padded form's position block, shape term and floors included, and
    covers 92-98% under AR(1) noise."""
    from relock.calibration import calibrated_position_covariance

    T, N = 400, 500
    a, truth, p, jac, resid, mask, sigma2 = _simulate("ar1", T=T, N=N, seed=11)
    apos = np.broadcast_to(a, (T, N, 3))
    tp = p[:, :3]
    bore = np.broadcast_to(np.array([0.0, 1.0, 0.0]), (T, N, 3))
    flats = []
    for kw in ({**NO_POSE, "shape_sigma_m": 0.0}, {}):
        full = calibrated_covariance(jac, resid, mask, sigma2, antenna_pos_m=apos,
                                     tag_pos_m=tp, boresight=bore, **kw)[:, :3, :3]
        flat = calibrated_position_covariance(
            jac[:, :, :3].reshape(-1, 3), resid.ravel(), np.repeat(np.arange(T), N),
            np.arange(T), sigma2, antenna_pos_m=apos.reshape(-1, 3), tag_pos_m=tp,
            boresight=bore.reshape(-1, 3), path_scale_sigma=0.0, **kw)
        np.testing.assert_allclose(flat, full, rtol=1e-8, atol=1e-14)
        flats.append(flat)
    c = _coverage(p, truth, flats[0])          # no pose floor: the noise alone
    assert np.all((c >= 0.92) & (c <= 0.98)), c
    # bad input: one line naming the argument
    with pytest.raises(CalibrationError, match="grouped by track"):
        calibrated_position_covariance(np.zeros((3, 3)), np.zeros(3), np.array([1, 0, 1]),
                                       np.zeros(2, int), np.ones(1),
                                       track=np.array([1, 0, 1]))
    with pytest.raises(CalibrationError, match="finite"):
        calibrated_position_covariance(np.zeros((2, 3)), np.array([0.0, np.nan]),
                                       np.zeros(2, int), np.zeros(1, int), np.ones(1))


def test_flat_position_covariance_two_offsets_per_tag_and_singular_geometry() -> None:
    """Two segments per tag (each its own offset) match the padded form with two offset
    columns; a straight path stays infinite in y and z."""
    from relock.calibration import calibrated_position_covariance

    rng = np.random.default_rng(4)
    N = 240
    a = _curved_path(N)
    truth = np.array([1.2, 1.1, 0.35])
    d = a - truth
    dist = np.linalg.norm(d, axis=1)
    g = -K_RAD_PER_M * d / dist[:, None]
    seg = (np.arange(N) >= N // 2).astype(int)
    jac = np.concatenate([g, (seg == 0)[:, None], (seg == 1)[:, None]], axis=1)[None] * 1.0
    resid = rng.normal(0, 0.1, (1, N))
    resid -= np.array([resid[0, seg == s].mean() for s in (0, 1)])[seg][None]
    sigma2 = np.array([np.sum(resid ** 2) / (N - 5)])
    full = calibrated_covariance(jac, resid, np.ones((1, N), bool), sigma2, **NO_POSE)
    flat = calibrated_position_covariance(g, resid[0], seg, np.zeros(2, int), sigma2,
                                          **NO_POSE)
    np.testing.assert_allclose(flat, full[:, :3, :3], rtol=1e-8)
    s = np.linspace(0.0, 2.0, N)
    line = np.stack([s, np.zeros(N), np.full(N, 0.63)], axis=1)
    dl = line - truth
    gl = -K_RAD_PER_M * dl / np.linalg.norm(dl, axis=1)[:, None]
    cov = calibrated_position_covariance(gl, rng.normal(0, 0.1, N), np.zeros(N, int),
                                         np.zeros(1, int), np.array([0.01]),
                                         antenna_pos_m=line)
    assert np.isposinf(cov[0, 1, 1]) and np.isposinf(cov[0, 2, 2]) and not np.isnan(cov).any()


def _slab_fit(excess: float, x0_m: float, x1_m: float, seed: int):
    """One antenna on a pass x0..x1 at y = 0, weaving in height (z = 1 +- 0.3 m), a tag at
    (0, 1.2, 1.1) m whose
    electrical path is (1 + excess) times the geometric one (read through a dielectric
    slab parallel to the pass); returns the free-space fit (``solve_problems``), its flat
    calibration inputs and the truth."""
    from relock import LocateConfig, SolverConfig, synth
    from relock.fit import solve_problems
    from relock.model import residuals_jacobian
    from relock.problems import prepare

    n = 600
    x = np.linspace(x0_m, x1_m, n)
    a = np.column_stack([x, np.zeros(n), 1.0 + 0.3 * np.sin(np.linspace(0, 4 * np.pi, n))])
    bore = np.broadcast_to(np.array([0.0, 1.0, 0.0]), (n, 3)).copy()
    truth = np.array([[0.0, 1.2, 1.1]])
    t = synth.simulate_reads(truth, a, bore, rng=np.random.default_rng(seed), sigma_rad=0.05,
                             t_s=np.arange(n) * 0.05)
    d = np.linalg.norm(truth - t.antenna_pos_m, axis=1)
    k = wavenumber_rad_m(t.freq_hz)
    t = dataclasses.replace(t, phase_rad=np.mod(t.phase_rad + excess * k * d, 2 * np.pi))
    cfg = LocateConfig(solver=SolverConfig(horizontal_side="above"))
    pr = prepare(t, cfg)
    out = solve_problems(pr.probs, cfg.solver, p_init=truth)
    P = out.probs
    g = P.pseg[P.seg]
    r, J = residuals_jacobian(out.lm.p, out.lm.c, g, P.seg, P.pos, P.k, P.y)
    o = np.lexsort((P.t_s, P.seg))
    args = (J[o], r[o], P.seg[o], P.pseg, out.cov.sigma2)
    kw = {"antenna_pos_m": P.pos[o], "tag_pos_m": out.lm.p, "floor_z_m": None}
    return out.lm.p[0], truth[0], args, kw


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_path_scale_term_covers_a_slab_excess_on_a_one_sided_pass(seed: int) -> None:
    """A tag read through a slab (electrical path 5 % long) from a pass that ends before its
    broadside: the free-space fit pulls the range in, the path-scale term widens the range
    CI by >= 30 % and it covers; a pass on both sides of a free-space tag lets the reads pin
    the scale down (CI at most 30 % wider than without the term)."""
    from relock.calibration import PACKAGED_PATH_SCALE_SIGMA, calibrated_position_covariance

    p, truth, args, kw = _slab_fit(0.05, -2.0, -0.2, seed)
    ci0 = Z95 * np.sqrt(np.diag(calibrated_position_covariance(*args, **kw,
                                                               path_scale_sigma=0.0)[0]))
    ci = Z95 * np.sqrt(np.diag(calibrated_position_covariance(
        *args, **kw, path_scale_sigma=PACKAGED_PATH_SCALE_SIGMA)[0]))
    assert p[1] < truth[1] - 0.1                      # range pulled in towards the pass
    assert ci[1] >= 1.3 * ci0[1]
    assert np.all(np.abs(p - truth) <= ci), (p - truth, ci)
    p, truth, args, kw = _slab_fit(0.0, -1.5, 1.5, seed)
    ci0 = Z95 * np.sqrt(np.diag(calibrated_position_covariance(*args, **kw,
                                                               path_scale_sigma=0.0)[0]))
    ci = Z95 * np.sqrt(np.diag(calibrated_position_covariance(
        *args, **kw, path_scale_sigma=PACKAGED_PATH_SCALE_SIGMA)[0]))
    assert np.all(ci <= 1.3 * ci0) and np.all(np.abs(p - truth) <= ci)
    with pytest.raises(CalibrationError, match="path_scale_sigma"):
        calibrated_position_covariance(*args, **kw, path_scale_sigma=-1.0)


def _chain_sums_loop(x, rho_in, start, n_k):
    """The recurrence written out per track (reference)."""
    fwd, bwd = x.copy(), x.copy()
    for s, n in zip(start, n_k):
        for i in range(s + 1, s + n):
            fwd[i] += rho_in[i] * fwd[i - 1]
        for i in range(s + n - 2, s - 1, -1):
            bwd[i] += rho_in[i + 1] * bwd[i + 1]
    return fwd + bwd - x


def _chain_sums_kernel(x, rho_in, start, n_k):
    """The exponential kernel's row sums written as the O(n^2) double sum per track:
    y_i = sum_j prod(rho between i and j) x_j."""
    out = np.zeros_like(x)
    for s, n in zip(start, n_k):
        logr = np.concatenate([[0.0], np.cumsum(np.log(np.maximum(rho_in[s + 1:s + n], 1e-300)))])
        K = np.exp(-np.abs(logr[:, None] - logr[None, :]))
        out[s:s + n] = K @ x[s:s + n]
    return out


def test_chain_sums_equal_the_per_track_recurrence_and_the_kernel_sums():
    from relock.autocorrelation import chain_sums

    rs = np.random.default_rng(5)
    n_k = rs.integers(1, 40, 25)
    start = np.concatenate([[0], np.cumsum(n_k)[:-1]])
    M = int(n_k.sum())
    x = rs.normal(size=(M, 6))
    rho = rs.uniform(0.05, 1.0, M)
    rho[start] = 0.0
    y = chain_sums(x, rho, start, n_k)
    np.testing.assert_allclose(y, _chain_sums_loop(x, rho, start, n_k), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(y, _chain_sums_kernel(x, rho, start, n_k), rtol=1e-9, atol=1e-9)



def _segment_fits(rng: np.random.Generator, T: int, shift_m: float, S: int = 4, N: int = 240):
    """T tags on the curved path, S segments (own offsets) each; phase noise 0.1 rad plus,
    per segment, the phase of the tag seen shifted by N(0, shift_m^2 I) (a track-wide
    error). Linearised least squares at the truth: flat (jac_p, resid, segment,
    segment_tag, sigma2) and the estimation errors (T, 3)."""
    a = _curved_path(N)
    truth = np.array([1.2, 1.1, 0.35])
    d = a - truth
    dist = np.linalg.norm(d, axis=1)
    g = -K_RAD_PER_M * d / dist[:, None]                   # d phase / d tag position
    seg = np.minimum(np.arange(N) * S // N, S - 1)
    J = np.concatenate([-g, (seg[:, None] == np.arange(S)).astype(float)], axis=1)
    err = np.empty((T, 3))
    res = np.empty((T, N))
    for t in range(T):
        sh = rng.normal(0.0, shift_m, (S, 3)) if shift_m > 0 else np.zeros((S, 3))
        e = rng.normal(0.0, 0.1, N) + K_RAD_PER_M * (
            np.linalg.norm(a - truth - sh[seg], axis=1) - dist)
        x = np.linalg.lstsq(J, e, rcond=None)[0]
        err[t] = x[:3]
        res[t] = e - J @ x
    jac_p = np.tile(J[:, :3], (T, 1))
    sigma2 = np.sum(res ** 2, axis=1) / (N - 3 - S)
    segment = (np.arange(T)[:, None] * S + seg[None]).ravel()
    return jac_p, res.ravel(), segment, np.repeat(np.arange(T), S), sigma2, err


@pytest.mark.slow
def test_between_track_ratio_covers_track_wide_errors_and_costs_little_without() -> None:
    """The Birge ratio of the track scores (``between_tracks``, opt-in) never narrows: with
    i.i.d. noise it widens the CI little (mean variance factor < 1.3, coverage kept); with an
    error that shifts each track as a whole (invisible to the residuals' autocorrelation)
    the per-track sandwich under-covers (28 %) and the ratio widens it (> 2x variance) but
    recovers only part (39 %): one scalar cannot give the shifts' covariance its shape, and
    a direction that one track alone fixes has no replicate to disagree with. One track
    per tag is left exactly as it was."""
    from relock.calibration import calibrated_position_covariance

    rng = np.random.default_rng(21)
    kw = {**NO_POSE, "shape_sigma_m": 0.0}
    for shift_m in (0.0, 0.03):
        jac_p, r, seg, stag, s2, err = _segment_fits(rng, 300, shift_m)
        cov = {bt: calibrated_position_covariance(jac_p, r, seg, stag, s2, between_tracks=bt,
                                                  **kw) for bt in (False, True)}
        cover = {bt: np.mean(np.all(np.abs(err) <= Z95 * np.sqrt(np.einsum("tpp->tp", c)),
                                    axis=1)) for bt, c in cov.items()}
        factor = np.einsum("tpp->t", cov[True]) / np.einsum("tpp->t", cov[False])
        assert np.all(factor >= 1.0 - 1e-12)
        if shift_m == 0.0:
            assert cover[False] >= 0.85 and cover[True] >= cover[False], cover
            assert factor.mean() < 1.3, factor.mean()
        else:
            assert cover[False] < 0.75 and cover[True] > cover[False] + 0.05, cover
            assert factor.mean() > 2.0, factor.mean()
    # one segment per tag: nothing to compare, the covariance is unchanged
    jac_p, r, seg, stag, s2, _ = _segment_fits(rng, 20, 0.03, S=1)
    np.testing.assert_array_equal(
        calibrated_position_covariance(jac_p, r, seg, stag, s2, between_tracks=True, **kw),
        calibrated_position_covariance(jac_p, r, seg, stag, s2, between_tracks=False, **kw))


def _two_antenna_reads(rng: np.random.Generator, shift_m: float = 0.0, n: int = 120):
    """One tag read by two antennas stacked on one mast (0.63 and 1.07 m) at the same times
    along the curved path; the second antenna's path shifted sideways by ``shift_m``."""
    a1 = _curved_path(n)
    a2 = a1 + np.array([0.0, shift_m, 0.44])
    truth = np.array([1.2, 1.1, 0.35])
    pos = np.concatenate([a1, a2])
    d = pos - truth
    g = -K_RAD_PER_M * d / np.linalg.norm(d, axis=1)[:, None]
    seg = np.repeat([0, 1], n)
    t = np.tile(np.arange(n) * 0.1, 2)
    r = rng.normal(0.0, 0.1, 2 * n)
    r -= np.array([r[seg == s].mean() for s in (0, 1)])[seg]
    return g, r, seg, pos, t


def test_shared_path_error_follows_the_robot_across_antennas() -> None:
    """With read times, the wandering path error is one process for the antennas that read a
    tag at a time (stacked on a mast): its term equals the exact double sum over all read
    pairs of both antennas with the kernel exp(-|s_i - s_j| / L) in the distance travelled,
    and exceeds the per-track one. Antennas far apart on the robot break the shared chain
    and leave the per-track term; numpy and compiled sums agree."""
    from relock.calibration import calibrated_position_covariance

    rng = np.random.default_rng(8)
    kw = {**NO_POSE, "shape_sigma_m": 0.02, "shape_length_m": 0.3, "small_sample": False}
    g, r, seg, pos, t = _two_antenna_reads(rng)
    s2 = np.array([np.sum(r ** 2) / (r.size - 5)])
    base = {**kw, "shape_sigma_m": 0.0}
    args = (g, r, seg, np.zeros(2, int), s2)
    c0 = calibrated_position_covariance(*args, antenna_pos_m=pos, **base)[0]
    per = calibrated_position_covariance(*args, antenna_pos_m=pos, **kw)[0] - c0
    shared = calibrated_position_covariance(*args, antenna_pos_m=pos, time_s=t, **kw)[0] - c0
    # exact: B (sum_ij x_i K_ij x_j^T) B over both antennas' reads, s along the path
    n = t.size // 2
    step = np.hypot(*np.diff(pos[:n, :2], axis=0).T)
    s = np.tile(np.concatenate([[0.0], np.cumsum(step)]), 2)
    gt = g - np.array([g[seg == k].mean(axis=0) for k in (0, 1)])[seg]
    B = np.linalg.inv(gt.T @ gt)
    K = np.exp(-np.abs(s[:, None] - s[None, :]) / 0.3)
    m = sum((gt * g[:, h:h + 1]).T @ K @ (gt * g[:, h:h + 1]) for h in (0, 1))
    np.testing.assert_allclose(shared, 0.02 ** 2 * B @ m @ B, rtol=1e-6, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(shared - per) > -1e-15)
    assert np.trace(shared) > 1.2 * np.trace(per)
    # antennas 1 m apart sideways: the time order jumps between them, the chain breaks
    g, r, seg, pos, t = _two_antenna_reads(rng, shift_m=1.0)
    args = (g, r, seg, np.zeros(2, int), s2)
    far = [calibrated_position_covariance(*args, antenna_pos_m=pos, time_s=tt, **kw)
           for tt in (None, t)]
    np.testing.assert_allclose(far[1], far[0], rtol=1e-9)
    np.testing.assert_allclose(
        calibrated_position_covariance(*args, antenna_pos_m=pos, time_s=t, backend="numba",
                                       **kw),
        calibrated_position_covariance(*args, antenna_pos_m=pos, time_s=t, backend="numpy",
                                       **kw), rtol=1e-9)


def test_height_clusters_group_segments_by_antenna_height() -> None:
    """Segments of one problem whose mean antenna heights lie within 5 cm of the next are
    one cluster, numbered from 0 per problem."""
    from relock.problems import ProblemSet
    from relock.reliability import height_clusters

    h = np.array([0.63, 1.07, 0.64, 1.93, 1.07, 0.30, 0.33, 0.50])   # per segment [m]
    pseg = np.array([0, 0, 0, 0, 0, 1, 1, 1])
    seg = np.repeat(np.arange(8), 3)
    M = seg.size
    pos = np.zeros((M, 3))
    pos[:, 2] = h[seg]
    z = np.zeros(M)
    probs = ProblemSet(pseg=pseg, seg=seg, pos=pos, bore=np.tile([0.0, 1.0, 0.0], (M, 1)),
                       k=z + 18.0, y=z, phase_w=z, flip=z.astype(bool), t_s=z, G=2)
    np.testing.assert_array_equal(height_clusters(probs), [0, 1, 0, 2, 1, 0, 0, 1])


def _two_height_fit(axis: np.ndarray | None, heights: tuple[float, ...] = (0.63, 1.5)):
    """Passes along x at each antenna height (an S of 15 cm), boresights tilted towards a tag
    at (0, 1, 1) m, phases with the polarisation phase of a dipole along ``axis`` (None:
    free space) and 0.1 rad noise (one seed); returns the free-space fit's error, its flat
    calibration inputs (``calibrated_position_covariance``) and the number of segments."""
    from relock import LocateConfig, SolverConfig, synth
    from relock.extras.polarisation_model import polarisation_phase
    from relock.fit import solve_problems
    from relock.model import residuals_jacobian
    from relock.problems import prepare

    n = 400
    a, bore = [], []
    for j, h in enumerate(heights):
        x = np.linspace(-1.5, 1.5, n) * (1 if j % 2 == 0 else -1)
        a.append(np.column_stack([x, 0.15 * np.sin(np.linspace(0, 2 * np.pi, n)),
                                  np.full(n, h)]))
        bore.append(np.broadcast_to(synth.tilted_boresight(15.0 if h < 1.0 else -15.0),
                                    (n, 3)))
    pos, bs = np.concatenate(a), np.concatenate(bore)
    truth = np.array([[0.0, 1.0, 1.0]])
    t = synth.simulate_reads(truth, pos, bs, rng=np.random.default_rng(0), sigma_rad=0.1,
                             t_s=np.arange(pos.shape[0]) * 0.05)
    if axis is not None:
        ref = np.cross([0.0, 0.0, 1.0], t.boresight)
        ref /= np.linalg.norm(ref, axis=1)[:, None]
        pol = polarisation_phase(t.antenna_pos_m, ref, t.boresight, truth[0], axis)
        t = dataclasses.replace(t, phase_rad=np.mod(t.phase_rad + pol, 2 * np.pi))
    cfg = LocateConfig(solver=SolverConfig(horizontal_side="above"))
    out = solve_problems(prepare(t, cfg).probs, cfg.solver, p_init=truth)
    P = out.probs
    r, J = residuals_jacobian(out.lm.p, out.lm.c, P.pseg[P.seg], P.seg, P.pos, P.k, P.y)
    o = np.lexsort((P.t_s, P.seg))
    args = (J[o], r[o], P.seg[o], P.pseg, out.cov.sigma2)
    kw = {"antenna_pos_m": P.pos[o], "tag_pos_m": out.lm.p, "floor_z_m": None,
          "boresight": P.bore[o], "shape_sigma_m": 0.0, **NO_POSE}
    return out.lm.p[0] - truth[0], args, kw, P.pseg.size


@pytest.mark.slow
def test_polarisation_term_is_the_shift_an_unknown_dipole_axis_causes() -> None:
    """Two antenna heights, one tag whose dipole lies at any angle in its plane (facing the
    pass): the free-space fit moves by the shift the polarisation phase's absorbed part
    causes (up to ~9 cm in range here). The term, the mean of b b^T over the tag-plane
    prior, matches the second moment of those shifts over 24 axes (trace within 20 %, each
    axis within a factor 2; first order in the shift)."""
    from relock.calibration import calibrated_position_covariance

    e0, args, kw, n_seg = _two_height_fit(None)
    assert n_seg == 2
    shifts = []
    for al in (np.arange(24) + 0.5) * np.pi / 24:
        shifts.append(_two_height_fit(np.array([np.cos(al), 0.0, np.sin(al)]))[0] - e0)
    b = np.array(shifts)
    mc = np.einsum("ai,aj->ij", b, b) / b.shape[0]
    assert np.sqrt(mc[1, 1]) > 0.03                    # the effect is cm-scale in range
    on = calibrated_position_covariance(*args, **kw, polarisation="tag_plane",
                                        polarisation_span_m=0.05)[0]
    off = calibrated_position_covariance(*args, **kw, polarisation="off")[0]
    term = on - off
    assert 0.8 <= np.trace(term) / np.trace(mc) <= 1.2, (np.diag(term), np.diag(mc))
    assert np.all((np.diag(term) >= 0.5 * np.diag(mc)) & (np.diag(term) <= 2 * np.diag(mc)))


def test_polarisation_term_only_for_several_heights_and_bad_settings_refused() -> None:
    """The term widens a two-height fit, leaves a one-height fit alone
    (``polarisation_span_m``; span 0: it widens that too), and bad settings are refused."""
    from relock.calibration import calibrated_position_covariance
    from relock.config import CalibrationConfig, LocateError

    _, args, kw, _ = _two_height_fit(None)
    on = calibrated_position_covariance(*args, **kw, polarisation="tag_plane",
                                        polarisation_span_m=0.05)[0]
    off = calibrated_position_covariance(*args, **kw, polarisation="off")[0]
    assert np.all(np.diag(on) > np.diag(off))
    one = {**kw, "antenna_pos_m": kw["antenna_pos_m"] * np.array([1.0, 1.0, 0.0])}
    np.testing.assert_array_equal(
        calibrated_position_covariance(*args, **one, polarisation="tag_plane",
                                       polarisation_span_m=0.05),
        calibrated_position_covariance(*args, **one, polarisation="off"))
    assert np.trace(calibrated_position_covariance(
        *args, **one, polarisation="tag_plane", polarisation_span_m=0.0)[0]) > np.trace(
        calibrated_position_covariance(*args, **one, polarisation="off")[0])
    with pytest.raises(CalibrationError, match="polarisation"):
        calibrated_position_covariance(*args, **kw, polarisation="dipole")
    for bad in ({"polarisation": "x"}, {"polarisation_axes": 0},
                {"polarisation_span_m": -1.0}):
        with pytest.raises(LocateError, match="polarisation"):
            CalibrationConfig(**bad)
