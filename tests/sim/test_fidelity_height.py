"""The height-error diagnostics of the fidelity study on synthetic straight passes with
known perturbations: a radial estimate error is its δρ, its mirror about the antenna height
has the same δρ, and the common-mode fits recover an injected clock offset and height error."""

import numpy as np
import pytest

from relock.io import EstimateTable, ReadTable
from relock.primitives import C0_M_S
from sim.studies.fidelity_height import common_mode_fits, joint_error_parts, range_errors

F_HZ = 866e6
K = 4 * np.pi * F_HZ / C0_M_S
TAGS = {"a": np.array([0.3, 0.8, 0.4]), "b": np.array([1.0, 0.9, 0.2]),
        "c": np.array([1.6, 0.7, 0.5])}
H_ANT = 0.63


def _table(tau_s=0.0, z_err=None, speed=0.02):
    """One antenna passing the tags along x at speed [m/s], reads every 0.1 s; the reads'
    stamps run tau_s behind the true times; z_err(t) [m]: true height minus the recorded."""
    t = np.arange(0.0, 100.0, 0.1)
    rows = {f: [] for f in ("tag", "t", "ph", "pos")}
    for tg, p in TAGS.items():
        x_true = -0.2 + speed * t
        z_true = np.full_like(t, H_ANT) + (z_err(t) if z_err is not None else 0.0)
        a_true = np.stack([x_true, np.zeros_like(t), z_true], 1)
        ph = K * np.linalg.norm(a_true - p, axis=1) + 1.0
        stamp = t + tau_s
        a_rec = np.stack([-0.2 + speed * stamp, np.zeros_like(t), np.full_like(t, H_ANT)], 1)
        rows["tag"].append(np.full(t.size, tg))
        rows["t"].append(stamp)
        rows["ph"].append(ph % (2 * np.pi))
        rows["pos"].append(a_rec)
    n = sum(x.size for x in rows["t"])
    return ReadTable(tag=np.concatenate(rows["tag"]), antenna=np.full(n, "1"),
                     t_s=np.concatenate(rows["t"]), phase_rad=np.concatenate(rows["ph"]),
                     freq_hz=np.full(n, F_HZ), antenna_pos_m=np.concatenate(rows["pos"]),
                     boresight=np.tile([0.0, 1.0, 0.0], (n, 1)))


def _est(points, antenna="1"):
    tags = list(points)
    p = np.array([points[t] for t in tags], float)
    n = len(tags)
    nan = np.full(n, np.nan)
    return EstimateTable(tag=np.array(tags), antenna=np.full(n, antenna), x=p[:, 0],
                         y=p[:, 1], z=p[:, 2], offset=np.zeros(n), ci_x=nan, ci_y=nan,
                         ci_z=nan, n_reads=np.full(n, 100), rms_residual=nan,
                         reliable=np.zeros(n, bool), status=np.full(n, "ok"))


def test_range_error_is_the_radial_offset_and_ignores_the_mirror():
    tb = _table()
    exact = range_errors(tb, _est(TAGS), TAGS)["1"]
    np.testing.assert_allclose(exact, 0.0, atol=1e-12)
    moved, mirror = {}, {}
    for tg, p in TAGS.items():
        r = p - np.array([p[0], 0.0, H_ANT])
        moved[tg] = p + 0.05 * r / np.linalg.norm(r)      # 5 cm farther from the path
        mirror[tg] = np.array([p[0], p[1], 2 * H_ANT - p[2]])  # mirror about the height
    np.testing.assert_allclose(range_errors(tb, _est(moved), TAGS)["1"], 0.05, atol=2e-4)
    np.testing.assert_allclose(range_errors(tb, _est(mirror), TAGS)["1"], 0.0, atol=2e-4)


def test_joint_error_parts_split_height_from_horizontal():
    est = _est({t: p + np.array([0.03, -0.04, 0.1 * (i - 1)]) for i, (t, p) in
                enumerate(TAGS.items())}, antenna="fused")
    z_std, xy = joint_error_parts(est, TAGS)
    assert z_std == pytest.approx(np.std([-0.1, 0.0, 0.1]))
    assert xy == pytest.approx(0.05)


def test_common_mode_fits_recover_a_clock_offset_and_a_height_error():
    clean = common_mode_fits(_table(), TAGS, "1")
    assert clean is not None and clean.rms_offset_rad < 1e-9
    late = common_mode_fits(_table(tau_s=0.5), TAGS, "1")
    assert late is not None and late.rms_offset_rad > 0.05
    # the stamps run 0.5 s late: the recorded antenna is 1 cm ahead; the fit finds −0.5 s
    assert late.tau_s == pytest.approx(-0.5, rel=0.05)
    assert late.rms_tau_rad < 0.1 * late.rms_offset_rad
    bump = common_mode_fits(_table(z_err=lambda t: 0.03 * np.sin(t / 15.0)), TAGS, "1")
    assert bump is not None and bump.rms_z_rad < 0.2 * bump.rms_offset_rad
    assert bump.z_range_m == pytest.approx(0.06, rel=0.15)
