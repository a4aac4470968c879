"""Polarisation phase model (relock.extras.polarisation): agreement with the simulator's channel and
reader, invariants, and exact recovery of position and dipole axis on noise-free reads."""

import numpy as np
import pytest

from relock import locate
from relock.extras.polarisation import (
    PolarisationConfig,
    PolarisationError,
    locate_polarised,
    polarisation_phase,
)
from relock.importer import quat_to_rot
from relock.io import ReadTable
from relock.primitives import C0_M_S, TWO_PI
from relock.synth import mount, straight_path, tilted_boresight


def _rotations(rng, n):
    """n random rotation matrices (n, 3, 3) from unit quaternions."""
    q = rng.normal(size=(n, 4))
    return quat_to_rot(q / np.linalg.norm(q, axis=1, keepdims=True))


def _units(rng, n):
    u = rng.normal(size=(n, 3))
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def _axis_error_deg(a, b):
    """(n,) angle [deg] between axis rows a and b (n, 3), sign-free."""
    return np.degrees(np.arccos(np.clip(np.abs((a * b).sum(axis=1)), 0, 1)))


def _wrap(x):
    return np.angle(np.exp(1j * x))


@pytest.mark.parametrize("handedness", ["rhcp", "lhcp"])
@pytest.mark.parametrize("axial_ratio_db", [0.0, 1.0, 4.0])
def test_matches_the_simulated_los_channel(handedness, axial_ratio_db):
    from sim.radio.channel import Channel, Visibility
    from sim.radio.scene import from_model
    from sim.radio.scenes import make_world

    rng = np.random.default_rng(11)
    n = 500
    ch = Channel(from_model(make_world().model), handedness=handedness,
                 axial_ratio_db=axial_ratio_db)
    R = _rotations(rng, n)
    a = rng.uniform(-2, 2, (n, 3))
    t = a + rng.normal(size=(n, 3)) * 2.0
    u = _units(rng, n)
    f = rng.uniform(860e6, 928e6, n)
    vis = Visibility(np.ones(n, complex), np.zeros(0, int), np.zeros(0, int),
                     np.zeros(0, complex))
    h = ch.forward(a, R, t, u, f, vis)
    geo = 4 * np.pi * np.linalg.norm(t - a, axis=1) * f / C0_M_S
    sim_pol = _wrap(-np.angle(h * h) - geo)      # the reader reports -arg(h^2) + offsets
    ours = polarisation_phase(a, R[:, :, 0], R[:, :, 2], t, u, handedness=handedness,
                              axial_ratio_db=axial_ratio_db)
    assert np.max(np.abs(_wrap(sim_pol - ours))) < 1e-6


def test_matches_the_simulated_reader_phase():
    """End to end through sim.radio.reader.Reader: noise-free, no offsets, 24-bit phase."""
    from scenarios.reader import ReaderConfig
    from sim.radio.reader import Reader
    from sim.radio.scenes import frame_from_axes, make_world, static_poses

    rng = np.random.default_rng(5)
    n = 30
    pos = np.column_stack([rng.uniform(-1, 1, n), rng.uniform(0.6, 2.0, n),
                           rng.uniform(0.3, 1.7, n)])
    axes = _units(rng, n)
    world = make_world(tags=[(f"t{i}", pos[i], axes[i]) for i in range(n)], n_antennas=1)
    cfg = ReaderConfig(phase_noise_std_rad=0.0, rx_noise_floor_dbm=None, rssi_noise_std_db=0.0,
                       phase_bits=24, tag_phase_offsets=False, antenna_phase_offsets=False,
                       antenna={"axial_ratio_db": 1.0}, channel={"scatterer_density_m3": 0.0,
                                                                  "tag_coupling_radius_m": 0.0})
    reader = Reader(world, cfg, np.random.default_rng(0))
    a = np.array([0.0, 0.0, 1.0])
    R = frame_from_axes([0.8, 0.0, 0.6], [0.0, 1.0, 0.2])
    reads = reader.advance(2.0, static_poses(a[None], R[None]))
    i = np.array([int(t[1:]) for t in reads.tag])
    assert np.unique(i).size > n // 2
    m = i.size
    geo = 4 * np.pi * np.linalg.norm(reader.tag_pos_m[i] - a, axis=1) * reads.freq_hz / C0_M_S
    ours = polarisation_phase(np.tile(a, (m, 1)), np.tile(R[:, 0], (m, 1)),
                              np.tile(R[:, 2], (m, 1)), reader.tag_pos_m[i],
                              reader.tag_axis[i], axial_ratio_db=1.0)
    err = _wrap(reads.phase_rad - geo - ours)
    assert np.max(np.abs(err)) < 1e-6          # quantisation step 2 pi / 2^24 = 3.7e-7


def test_axis_sign_and_boresight_rotation_invariants():
    rng = np.random.default_rng(2)
    n = 200
    R = _rotations(rng, n)
    a = rng.normal(size=(n, 3))
    t = a + rng.normal(size=(n, 3))
    u = _units(rng, n)
    ph = polarisation_phase(a, R[:, :, 0], R[:, :, 2], t, u)
    ph_neg = polarisation_phase(a, R[:, :, 0], R[:, :, 2], t, -u)
    assert np.max(np.abs(_wrap(ph - ph_neg))) < 1e-12
    assert np.all((ph >= -np.pi) & (ph < np.pi))
    # a tag on the boresight: turning the patch about it by delta turns the phase by 2 delta
    delta = rng.uniform(-1.5, 1.5, n)
    on_axis = a + R[:, :, 2] * rng.uniform(0.5, 3.0, (n, 1))
    c, s = np.cos(delta)[:, None], np.sin(delta)[:, None]
    x_rot = c * R[:, :, 0] + s * R[:, :, 1]
    for hand, sign in (("rhcp", -1.0), ("lhcp", 1.0)):
        p0 = polarisation_phase(a, R[:, :, 0], R[:, :, 2], on_axis, u, handedness=hand)
        p1 = polarisation_phase(a, x_rot, R[:, :, 2], on_axis, u, handedness=hand)
        assert np.max(np.abs(_wrap(p1 - p0 - sign * 2 * delta))) < 1e-9


def test_bad_input_is_refused_in_one_line():
    with pytest.raises(PolarisationError, match="handedness"):
        polarisation_phase(np.zeros((1, 3)), [[1, 0, 0]], [[0, 1, 0]], [0, 2, 0], [0, 0, 1],
                           handedness="linear")
    with pytest.raises(PolarisationError, match="parallel"):
        polarisation_phase(np.zeros((1, 3)), [[0, 1, 0]], [[0, 1, 0]], [0, 2, 0], [0, 0, 1])
    with pytest.raises(PolarisationError, match="axial_ratio_db"):
        PolarisationConfig(axial_ratio_db=-1.0)


def _straight_pass(rng, tags, axes, n=300):
    """Noise-free reads of a straight 3 m pass by two left-facing antennas (0.6 m, 1.3 m,
    tilted 20 deg up; reference axis along the motion), polarisation phase included."""
    base, hd = straight_path(n, 3.0)
    cols = {k: [] for k in ("tag", "ant", "t", "ph", "pos", "bore", "ref")}
    f = 866.9e6
    for aid, h in (("1", 0.6), ("2", 1.3)):
        pos, bore = mount(base, hd, np.array([0.0, 0.0, h]), tilted_boresight(20.0))
        ref = np.tile([1.0, 0.0, 0.0], (n, 1))
        for i, (p, u) in enumerate(zip(tags, axes)):
            ph = (4 * np.pi * f / C0_M_S * np.linalg.norm(p - pos, axis=1)
                  + polarisation_phase(pos, ref, bore, p, u) + rng.uniform(0, TWO_PI))
            for k, v in (("tag", np.full(n, f"T{i:02d}")), ("ant", np.full(n, aid)),
                         ("t", np.arange(n) * 0.05), ("ph", np.mod(ph, TWO_PI)),
                         ("pos", pos), ("bore", bore), ("ref", ref)):
                cols[k].append(v)
    c = {k: np.concatenate(v) for k, v in cols.items()}
    table = ReadTable(tag=c["tag"], antenna=c["ant"], t_s=c["t"], phase_rad=c["ph"],
                      freq_hz=np.full(c["t"].size, f), antenna_pos_m=c["pos"],
                      boresight=c["bore"])
    return table, c["ref"]


def test_noise_free_pass_recovers_position_and_axis():
    rng = np.random.default_rng(1)
    T = 4
    tags = np.column_stack([rng.uniform(1.0, 2.0, T), rng.uniform(0.8, 1.4, T),
                            rng.uniform(0.6, 1.6, T)])
    axes = _units(rng, T)
    table, ref = _straight_pass(rng, tags, axes)
    raw = locate(table, fuse="joint")
    fz = raw.antenna == "fused"
    err_raw = np.linalg.norm(np.column_stack([raw.x, raw.y, raw.z])[fz] - tags, axis=1)
    assert err_raw.max() > 0.05 and err_raw.mean() > 0.03    # the free-space model is biased
    res = locate_polarised(table, ref, fuse="joint", pol=PolarisationConfig(alternations=2))
    est = res.estimates
    fz = est.antenna == "fused"
    assert est.tag[fz].tolist() == res.tags.tolist()
    err = np.linalg.norm(np.column_stack([est.x, est.y, est.z])[fz] - tags, axis=1)
    assert err.max() < 1e-3
    assert _axis_error_deg(res.axis, axes).max() < 1.0
    assert np.all(res.spread_rad < 1e-3) and np.all(res.spread0_rad > 0.1)


def test_axis_fit_at_the_true_positions_is_exact_for_all_tags_at_once():
    from relock.extras.polarisation import coupling_vectors, estimate_dipole_axes
    from relock.io import track_ids
    from relock.primitives import wavenumber_rad_m

    rng = np.random.default_rng(4)
    T = 12
    tags = np.column_stack([rng.uniform(0.8, 2.2, T), rng.uniform(0.7, 1.6, T),
                            rng.uniform(0.4, 1.8, T)])
    axes = _units(rng, T)
    table, ref = _straight_pass(rng, tags, axes, n=120)
    ti = np.unique(table.tag, return_inverse=True)[1].ravel()
    q = coupling_vectors(table.antenna_pos_m, ref, table.boresight, tags[ti])
    r = table.phase_rad - wavenumber_rad_m(table.freq_hz) * np.linalg.norm(
        tags[ti] - table.antenna_pos_m, axis=1)
    fit = estimate_dipole_axes(ti, track_ids(table.tag, table.antenna, table.freq_hz), T, q, r)
    assert _axis_error_deg(fit.axis, axes).max() < 0.1 and np.all(fit.axis[:, 2] >= 0)
    assert np.all(fit.spread_rad < 1e-3) and np.all(fit.spread0_rad > 0.05)
