"""The dipole axis as a nuisance parameter (``relock.dipole``): exact recovery of the axis and
the position from noise-free reads, and the calibrated CI's "profile" term, which narrows to
the identified axis and keeps the average over axes where the reads cannot tell them apart."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from relock import dipole

NO_POSE = {"pose_sigma_m": 0.0, "height_sigma_m": 0.0}
TRUTH = np.array([[0.0, 1.0, 1.0]])


def _reads(axis_deg: float, sigma_rad: float, sense: float = 1.0, seed: int = 0):
    """Two antenna heights (0.63, 1.5 m), S passes along x (15 cm), boresights tilted towards
    a tag at (0, 1, 1) m whose dipole lies at ``axis_deg`` from x in the x-z plane (the plane
    facing the passes); phases with its polarisation phase (``sense`` +1 RHCP, -1 LHCP) and
    ``sigma_rad`` noise. Returns the problem set, the free-space fit and the axis."""
    from relock import LocateConfig, SolverConfig, synth
    from relock.extras.polarisation_model import polarisation_phase
    from relock.fit import solve_problems
    from relock.problems import prepare

    n = 400
    a, bore = [], []
    for j, h in enumerate((0.63, 1.5)):
        x = np.linspace(-1.5, 1.5, n) * (1 if j % 2 == 0 else -1)
        a.append(np.column_stack([x, 0.15 * np.sin(np.linspace(0, 2 * np.pi, n)),
                                  np.full(n, h)]))
        bore.append(np.broadcast_to(synth.tilted_boresight(15.0 if h < 1.0 else -15.0),
                                    (n, 3)))
    pos, bs = np.concatenate(a), np.concatenate(bore)
    t = synth.simulate_reads(TRUTH, pos, bs, rng=np.random.default_rng(seed),
                             sigma_rad=sigma_rad, t_s=np.arange(pos.shape[0]) * 0.05)
    al = np.radians(axis_deg)
    axis = np.array([np.cos(al), 0.0, np.sin(al)])
    ref = np.cross([0.0, 0.0, 1.0], t.boresight)
    ref /= np.linalg.norm(ref, axis=1)[:, None]
    pol = polarisation_phase(t.antenna_pos_m, ref, t.boresight, TRUTH[0], axis)
    t = dataclasses.replace(t, phase_rad=np.mod(t.phase_rad + sense * pol, 2 * np.pi))
    cfg = LocateConfig(solver=SolverConfig(horizontal_side="above"))
    out = solve_problems(prepare(t, cfg).probs, cfg.solver, p_init=TRUTH)
    return out.probs, out, axis


def _covariances(out, modes: tuple[str, ...], n_axes: int = 36) -> dict[str, np.ndarray]:
    from relock.calibration import calibrated_position_covariance
    from relock.model import residuals_jacobian

    P = out.probs
    r, J = residuals_jacobian(out.lm.p, out.lm.c, P.pseg[P.seg], P.seg, P.pos, P.k, P.y)
    o = np.lexsort((P.t_s, P.seg))
    return {m: calibrated_position_covariance(
        J[o], r[o], P.seg[o], P.pseg, out.cov.sigma2, antenna_pos_m=P.pos[o],
        tag_pos_m=out.lm.p, floor_z_m=None, boresight=P.bore[o], shape_sigma_m=0.0,
        small_sample=False, polarisation=m, polarisation_axes=n_axes,
        polarisation_profile_axes=n_axes,
        **NO_POSE)[0] for m in modes}


@pytest.mark.slow
def test_fit_candidates_recovers_a_known_axis_and_the_position_noise_free() -> None:
    """Noise-free reads with a dipole's polarisation phase: the free-space fit is cm off; among
    24 candidate axes (the true one included) x both senses the least-RSS candidate is the
    true axis and sense, its RSS ~0 and its position the truth (1e-6 m); an LHCP patch
    picks the same axis with the other sign; on the prior's 36-axis grid (the truth off the
    grid) the best axis is within one grid step and the position within 1 cm."""
    for sense in (1.0, -1.0):
        P, out, axis = _reads(40.0, 0.0, sense)
        assert np.linalg.norm(out.lm.p[0] - TRUTH[0]) > 0.02        # biased without the term
        angles = np.radians(np.arange(24) * 7.5 + 40.0)               # index 0: the truth
        cands = [np.array([[np.cos(b), 0.0, np.sin(b)]]) for b in angles]
        fit = dipole.fit_candidates(P.pseg, P.seg, P.pos, P.bore, P.k, P.y, out.lm.p,
                                    axes=cands)
        assert fit.best[0] == (0 if sense > 0 else 1)
        assert fit.rss[0, fit.best[0]] < 1e-12
        np.testing.assert_allclose(fit.p_m[0, fit.best[0]], TRUTH[0], atol=1e-6)
        grid = dipole.fit_candidates(P.pseg, P.seg, P.pos, P.bore, P.k, P.y, out.lm.p,
                                     n_axes=36)
        b = grid.best[0]
        assert (b % 2 == 0) == (sense > 0)
        u = grid.axes[b // 2, 0]
        assert np.degrees(np.arccos(min(abs(u @ axis), 1.0))) <= 5.0
        assert np.linalg.norm(grid.p_m[0, b] - TRUTH[0]) < 0.01


@pytest.mark.slow
def test_profile_term_narrows_to_the_axis_the_reads_identify() -> None:
    """A dipole at 157.5 deg, 0.3 rad noise: the residuals single out its axis, and the
    "profile" term is that axis's shift, which is the free-space fit's actual bias (6.9 cm
    in range: within 10 %), where the prior's average (5.7 cm) falls 18 % short; across the
    range (z) the term is the identified axis's, a third of the average's."""
    _, out, _ = _reads(157.5, 0.3)
    e0 = out.lm.p[0] - TRUTH[0]
    C = _covariances(out, ("off", "tag_plane", "profile"))
    prof = np.sqrt(np.diag(C["profile"] - C["off"]))
    avg = np.sqrt(np.diag(C["tag_plane"] - C["off"]))
    assert abs(prof[1] / abs(e0[1]) - 1.0) < 0.1, (prof, e0)
    assert abs(avg[1] / abs(e0[1]) - 1.0) > 0.15, (avg, e0)
    assert prof[2] < 0.5 * avg[2], (prof, avg)


@pytest.mark.slow
def test_profile_term_keeps_the_average_where_the_axis_is_unidentifiable() -> None:
    """A dipole at 97.5 deg, 0.3 rad noise: its phase changes little along the passes (the
    bias is 1 cm) and no candidate's fit stands out against the correlated residuals: every
    candidate is kept, and the "profile" term is the "tag_plane" average exactly (the set is
    symmetric in the patch's sense): the CI stays as wide as without the profile."""
    _, out, _ = _reads(97.5, 0.3)
    C = _covariances(out, ("off", "tag_plane", "profile"))
    assert np.trace(C["tag_plane"] - C["off"]) > 0.002          # a 5 cm-scale term
    np.testing.assert_allclose(C["profile"], C["tag_plane"], rtol=1e-9, atol=1e-15)


def test_profile_setting_is_checked() -> None:
    from relock.config import CalibrationConfig, LocateError

    assert CalibrationConfig().polarisation == "tag_plane"          # the default unchanged
    CalibrationConfig(polarisation="profile")
    with pytest.raises(LocateError, match="polarisation_profile_axes"):
        CalibrationConfig(polarisation_profile_axes=0)
