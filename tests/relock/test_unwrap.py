"""Unwrapping quirks: gaps, pi flips, outliers, a stationary robot, hopping frequencies."""

import numpy as np
import pytest
from conftest import TAGS

from relock import locate, synth
from relock.primitives import wavenumber_rad_m, wrap_pi
from relock.unwrap import UnwrapConfig, reunwrap_to_model, unwrap_tracks

K = wavenumber_rad_m(866.9e6)


def _line(n=400, step=0.005):
    x = np.arange(n) * step
    return np.stack([x, np.zeros(n), np.zeros(n)], 1)


def _phase(pos, tag, off=1.0, k=K):
    return k * np.linalg.norm(pos - tag, axis=1) + off


def test_plain_unwrap_recovers_true_phase_up_to_2pi_constant():
    pos = _line()
    true = _phase(pos, np.array([1.0, 0.5, 0.3]))
    u = unwrap_tracks(np.zeros(len(pos), int), np.arange(len(pos)) * 0.01, true % (2 * np.pi),
                      np.full(len(pos), 866.9e6), pos)
    assert u.seg.max() == 0 and u.n_outliers == 0
    d = u.phase_u - true[u.src]
    assert np.ptp(d) < 1e-9 and abs(wrap_pi(d[0])) < 1e-9


def test_gap_longer_than_quarter_wavelength_splits_segment():
    pos = _line()
    pos[200:] += np.array([0.3, 0.0, 0.0])            # antenna jumps 30 cm (> lambda/4)
    true = _phase(pos, np.array([1.0, 0.5, 0.3]))
    t = np.arange(len(pos)) * 0.01
    u = unwrap_tracks(np.zeros(len(pos), int), t, true % (2 * np.pi),
                      np.full(len(pos), 866.9e6), pos)
    assert u.seg.max() == 1 and np.bincount(u.seg).tolist() == [200, 200]
    for s in (0, 1):                                   # each segment exact up to its offset
        d = (u.phase_u - true[u.src])[u.seg == s]
        assert np.ptp(d) < 1e-9
    # a long pause with the antenna still is no gap in space but one in time
    t2 = t.copy()
    t2[200:] += 60.0
    u2 = unwrap_tracks(np.zeros(len(pos), int), t2, true % (2 * np.pi),
                       np.full(len(pos), 866.9e6), _line())
    assert u2.seg.max() == 1
    u3 = unwrap_tracks(np.zeros(len(pos), int), t2, true % (2 * np.pi),
                       np.full(len(pos), 866.9e6), _line(), UnwrapConfig(max_gap_s=100.0))
    assert u3.seg.max() == 0


def test_pi_flips_are_fixed():
    pos = _line()
    true = _phase(pos, np.array([1.0, 0.5, 0.3]))
    rng = np.random.default_rng(0)
    flip = rng.random(len(pos)) < 0.3
    meas = (true + np.pi * flip) % (2 * np.pi)
    u = unwrap_tracks(np.zeros(len(pos), int), np.arange(len(pos)) * 0.01, meas,
                      np.full(len(pos), 866.9e6), pos)
    assert u.seg_flip.all() and u.seg.max() == 0
    d = u.phase_u - true[u.src]
    assert np.ptp(d) < 1e-9                       # flips absorbed, one offset


def test_isolated_outliers_are_dropped_and_do_not_slip():
    pos = _line()
    true = _phase(pos, np.array([1.0, 0.5, 0.3]))
    meas = true.copy()
    bad = np.arange(20, 380, 37)
    meas[bad] += 2.0                              # 2 rad off: would slip a naive unwrap
    u = unwrap_tracks(np.zeros(len(pos), int), np.arange(len(pos)) * 0.01, meas % (2 * np.pi),
                      np.full(len(pos), 866.9e6), pos)
    assert u.n_outliers == bad.size and not np.isin(u.src, bad).any()
    assert np.ptp(u.phase_u - true[u.src]) < 1e-9


def test_stationary_robot_repeated_positions():
    pos = np.repeat(_line(100, 0.02), 4, axis=0)      # 4 reads at each position
    true = _phase(pos, np.array([1.0, 0.5, 0.3]))
    rng = np.random.default_rng(1)
    meas = true + rng.normal(0, 0.1, len(pos))
    u = unwrap_tracks(np.zeros(len(pos), int), np.arange(len(pos)) * 0.01, meas % (2 * np.pi),
                      np.full(len(pos), 866.9e6), pos)
    assert u.seg.max() == 0 and u.n_outliers == 0
    assert np.abs(wrap_pi(u.phase_u - meas[u.src] - (u.phase_u[0] - meas[u.src[0]]))).max() \
        < 1e-9


def test_reunwrap_to_model_picks_nearest_branch():
    pred = np.array([0.0, 10.0, 20.0])
    w = np.array([0.2, (10.0 - 0.3) % (2 * np.pi), (20.0 + np.pi + 0.1) % (2 * np.pi)])
    y = reunwrap_to_model(w, pred, np.array([False, False, True]))
    np.testing.assert_allclose(y, [0.2, 9.7, 20.1], atol=1e-12)


def test_locate_end_to_end_with_quirks_and_hopping(s_aperture):
    """Flips, outliers, repeated positions and 4 hopping channels, all at once."""
    pos, bore = s_aperture
    pos = np.repeat(pos, 2, axis=0)
    bore = np.repeat(bore, 2, axis=0)
    n = pos.shape[0]
    t = np.arange(n) * 0.01
    chans = np.array([865.7e6, 866.3e6, 866.9e6, 867.5e6])
    freq = chans[(t // 0.5).astype(int) % 4]
    rng = np.random.default_rng(2)
    tb = synth.simulate_reads(TAGS, pos, bore, rng=rng, sigma_rad=0.05, freq_hz=freq, t_s=t)
    ph = tb.phase_rad.copy()
    ph[rng.random(ph.size) < 0.2] += np.pi                  # pi ambiguity
    out = rng.choice(ph.size, 30, replace=False)
    ph[out] += rng.uniform(1.5, 4.5, out.size)              # outliers
    tb = synth.ReadTable(tb.tag, tb.antenna, tb.t_s, ph % (2 * np.pi), tb.freq_hz,
                         tb.antenna_pos_m, tb.boresight)
    # the plain CI (one antenna height: the calibrated z CI reaches the mirror)
    est = locate(tb, fuse="none", ci_method="paper")
    xyz = np.stack([est.x, est.y, est.z], 1)
    assert np.abs(xyz - TAGS).max() < 0.03, xyz - TAGS
    assert (est.status == "ok").all() and est.reliable.all()
    ci = np.stack([est.ci_x, est.ci_y, est.ci_z], 1)
    assert (np.abs(xyz - TAGS) <= 3 * ci).all()


def _zigzag_reads(rho: float, seed: int, n_tags: int = 15, n_reads: int = 200):
    """The Section III-C setup of the studies (double turn, W = 1 m, L = 2 m, one antenna
    1 m high tilted 45 deg up): LOS phase + i.i.d. two-ray deviation (ratio rho) + 0.1 rad."""
    from relock import multipath
    from relock.io import ReadTable

    rng = np.random.default_rng(seed)
    verts = np.array([[0.0, 0.0], [2 / 3, 1.0], [4 / 3, 0.0], [2.0, 1.0]])
    seg = np.diff(verts, axis=0)
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*seg.T))])
    s = np.linspace(0.0, cum[-1], n_reads)
    i = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, 2)
    pts = verts[i] + ((s - cum[i]) / np.hypot(*seg[i].T))[:, None] * seg[i]
    hd = np.arctan2(seg[i, 1], seg[i, 0])
    e = np.deg2rad(45.0)
    bore = np.stack([-np.sin(hd) * np.cos(e), np.cos(hd) * np.cos(e),
                     np.full(n_reads, np.sin(e))], 1)
    ant = np.concatenate([pts, np.ones((n_reads, 1))], axis=1)
    tags = np.array([0.0, 1.5, 1.2]) + np.array([2.0, 1.0, 0.8]) * rng.random((n_tags, 3))
    off = rng.uniform(0, 2 * np.pi, n_tags)
    a = np.tile(ant, (n_tags, 1))
    ti = np.repeat(np.arange(n_tags), n_reads)
    ph = K * np.linalg.norm(a - tags[ti], axis=1) + off[ti]
    ph = ph + multipath.sample(rho, ph.size, rng) + rng.normal(0.0, 0.1, ph.size)
    t = np.tile(np.arange(n_reads, dtype=float), n_tags) + ti / (n_tags + 1.0)
    table = ReadTable(tag=np.array([f"T{j:02d}" for j in ti]), antenna=np.full(ti.size, "1"),
                      t_s=t, phase_rad=ph % (2 * np.pi), freq_hz=np.full(ti.size, 866.9e6),
                      antenna_pos_m=a, boresight=np.tile(bore, (n_tags, 1)))
    return table, tags


@pytest.mark.parametrize("rho,n_reads", [(0.5, 200), (0.9, 200), (0.5, 800), (0.9, 800)])
def test_defaults_survive_iid_two_ray_multipath(rho, n_reads):
    """Under i.i.d. two-ray multipath no read pair jumps by ~pi persistently: the default
    unwrapping must not take the track for a pi-ambiguous one (which doubles the deviations
    and slips the unwrap) nor trim its reads as outliers (dense reads: every read deviates),
    and the defaults must do as well as pi_ambiguity="off" without outlier trimming."""
    from relock.core import LocateConfig

    table, tags = _zigzag_reads(rho, seed=7, n_reads=n_reads)
    u = unwrap_tracks(np.unique(table.tag, return_inverse=True)[1].ravel(), table.t_s,
                      table.phase_rad, table.freq_hz, table.antenna_pos_m)
    assert not u.seg_flip.any() and u.n_outliers <= 0.01 * len(table)
    errs = {}
    plain = UnwrapConfig(pi_ambiguity="off", outlier_passes=0)
    for mode, ucfg in (("auto", UnwrapConfig()), ("off", plain)):
        est = locate(table, fuse="none", config=LocateConfig(unwrap=ucfg))
        xyz = np.stack([est.x, est.y, est.z], 1)
        e = np.linalg.norm(xyz - tags[[int(t[1:]) for t in est.tag]], axis=1)
        errs[mode] = np.mean(e)
    bound = {0.5: 0.05, 0.9: 0.1}[rho]
    assert errs["auto"] <= bound and errs["auto"] <= 1.2 * errs["off"] + 1e-3, errs


def _turn(az_deg):
    """An antenna turning on the spot (a few mm of travel) through the azimuths az_deg."""
    n, tag = az_deg.size, np.array([1.0, 0.5, 0.3])
    pos = np.stack([np.linspace(0, 0.004, n), np.zeros(n), np.zeros(n)], 1)
    a = np.radians(az_deg)
    bore = np.stack([np.cos(a), np.sin(a), np.zeros(n)], 1)
    ph = _phase(pos, tag) % (2 * np.pi)
    return np.zeros(n, int), np.arange(n) * 0.01, ph, np.full(n, 866.9e6), pos, bore


def test_turn_sectors_split_a_turn_on_the_spot_and_nothing_else():
    cfg = UnwrapConfig(turn_sector_deg=30.0)
    # half a turn: sectors of 30 deg centred on the first azimuth -> 0, 1, ..., 6
    tr, t, ph, f, pos, bore = _turn(np.linspace(0.0, 180.0, 361))
    u = unwrap_tracks(tr, t, ph, f, pos, cfg, boresight=bore)
    assert u.seg.max() + 1 == 7
    az = np.degrees(np.arctan2(bore[u.src, 1], bore[u.src, 0]))
    cuts = az[np.flatnonzero(np.diff(u.seg)) + 1]
    np.testing.assert_allclose(cuts, [15, 45, 75, 105, 135, 165], atol=0.5)
    # steering within +-15 deg of the first heading, across the +-180 deg wrap: one segment
    tr, t, ph, f, pos, bore = _turn(180.0 + 14.0 * np.sin(np.linspace(0, 6 * np.pi, 300)))
    u = unwrap_tracks(tr, t, ph, f, pos, cfg, boresight=bore)
    assert u.seg.max() == 0
    # off (default): the same turn stays one segment, as before
    tr, t, ph, f, pos, bore = _turn(np.linspace(0.0, 180.0, 361))
    assert unwrap_tracks(tr, t, ph, f, pos).seg.max() == 0
    with pytest.raises(ValueError, match="needs boresight"):
        unwrap_tracks(tr, t, ph, f, pos, cfg)
    with pytest.raises(ValueError, match="turn_sector_deg"):
        UnwrapConfig(turn_sector_deg=0.0)
