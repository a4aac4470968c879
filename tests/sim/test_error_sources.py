"""The physical error sources of issue 19 against closed forms and Monte Carlo: the reader's
RSSI-dependent phase noise and clock, the patch's phase-centre variation, wheel slip, and
the antenna mounts' calibration error."""

import numpy as np
import pytest

import scenarios
from relock.primitives import C0_M_S as C0
from scenarios.reader import ReaderConfig
from scenarios.schema import Odometry
from sim.radio.channel import Channel, Visibility
from sim.radio.reader import Reader
from sim.radio.scene import from_model
from sim.radio.scenes import frame_from_axes, make_world, static_poses
from sim.robot import T_base_antenna
from sim.sensors.odometry import WheelOdometry
from sim.world import build, true_mounts

F_HZ = 866.3e6


def _static_reads(d_m, cfg, seed=0, t_end=6.0):
    """Reads of one tag d_m ahead of one static antenna (dipole along the antenna's x)."""
    world = make_world(tags=[("t", [0.0, d_m, 1.0], [1.0, 0.0, 0.0])], n_antennas=1)
    R = frame_from_axes([1, 0, 0], [0, 1, 0])
    reader = Reader(world, cfg, np.random.default_rng(seed))
    return reader.advance(t_end, static_poses(np.array([[0.0, 0.0, 1.0]]), R[None])), reader


def _centred(phase):
    """Phases (N,) less their circular mean, wrapped to (-π, π]."""
    return np.angle(np.exp(1j * (phase - np.angle(np.mean(np.exp(1j * phase))))))


def test_phase_noise_grows_as_the_echo_weakens():
    """std = sqrt(σ0² + 1/(2·SNR)), SNR = RSSI − noise floor (noise-free RSSI)."""
    base = dict(rssi_noise_std_db=0.0, rssi_step_db=0.0, phase_bits=24,
                antenna={"axial_ratio_db": 0.0}, tag_phase_offsets=False,
                antenna_phase_offsets=False, etsi_channels=(1,))
    for d, n0 in ((0.8, -91.0), (2.5, -91.0), (2.5, -80.0)):
        cfg = ReaderConfig(**base, phase_noise_std_rad=0.013, rx_noise_floor_dbm=n0)
        reads, _ = _static_reads(d, cfg)
        assert len(reads) > 300
        e = _centred(reads.phase_rad)
        snr = 10 ** ((np.median(reads.rssi_dbm) - n0) / 10)
        expect = np.sqrt(0.013**2 + 0.5 / snr)
        assert np.std(e) == pytest.approx(expect, rel=0.1), (d, n0)
    # without a noise floor the std is the floor alone, whatever the range
    cfg = ReaderConfig(**base, phase_noise_std_rad=0.05, rx_noise_floor_dbm=None)
    reads, _ = _static_reads(2.5, cfg)
    assert np.std(_centred(reads.phase_rad)) == pytest.approx(0.05, rel=0.1)


def test_reader_clock_offset_and_jitter_shift_the_stamps_only():
    cfg0 = ReaderConfig()
    cfg1 = ReaderConfig(clock_offset_s=0.25, timestamp_jitter_s=0.001)
    a, _ = _static_reads(1.0, cfg0, seed=3)
    b, _ = _static_reads(1.0, cfg1, seed=3)
    assert len(a) == len(b) > 100
    np.testing.assert_array_equal(a.phase_rad, b.phase_rad)  # the physics at the true times
    dt = b.t_s - a.t_s
    # reads ~1 ms apart: the never-backwards rule takes a little of the jitter's spread
    assert np.mean(dt) == pytest.approx(0.25, abs=0.0015)
    assert 0.0002 < np.std(dt) < 0.0012
    assert np.all(np.diff(b.t_s) >= 0)  # stamps never go backwards


def test_phase_centre_variation_is_k_delta_sin2_cos2phi():
    """One-way phase off a point phase centre: 2π/λ·Δ·sin²θ·cos 2φ; none on boresight."""
    scene = from_model(make_world().model)
    delta = 0.02
    ch0 = Channel(scene, axial_ratio_db=0.0)
    ch1 = Channel(scene, axial_ratio_db=0.0, phase_astigmatism_m=delta)
    R = frame_from_axes([1, 0, 0], [0, 1, 0])  # boresight +y, reference axis +x
    th = np.deg2rad([0.0, 30.0, 45.0, 45.0, 60.0])
    ph = np.deg2rad([0.0, 0.0, 0.0, 90.0, 45.0])
    # directions in the antenna frame (x, y_a, z_boresight) -> world (x, z, y)
    k_a = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], 1)
    k_w = k_a @ R.T
    t = 2.0 * k_w
    n = len(th)
    vis = Visibility(np.ones(n, complex), np.zeros(0, int), np.zeros(0, int), np.zeros(0, complex))
    args = (np.zeros((n, 3)), np.broadcast_to(R, (n, 3, 3)), t, np.tile([0.0, 0.0, 1.0], (n, 1)),
            np.full(n, F_HZ), vis)
    dphi = np.angle(ch1.forward(*args) / ch0.forward(*args))
    expect = -2 * np.pi * F_HZ / C0 * delta * np.sin(th) ** 2 * np.cos(2 * ph)
    np.testing.assert_allclose(dphi, expect, atol=1e-9)


def test_wheel_slip_is_an_ou_fraction_of_the_given_std():
    cfg = Odometry(wheel_noise_frac=0.0, wheel_radius_error_frac=0.0, track_error_frac=0.0,
                   slip_std_frac=0.02, slip_tau_s=2.0)
    odo = WheelOdometry(cfg, np.random.default_rng(0), (0.0, 0.0, 0.0), np.zeros(2))
    slips = []
    for k in range(1, 20001):  # 400 s at 50 Hz, equal wheel turns: straight ahead
        odo.update(0.02 * k, np.full(2, 0.01 * k))
        slips.append(odo._slip.copy())
    s = np.array(slips)[500:]
    assert np.std(s) == pytest.approx(0.02, rel=0.15)
    lag = int(2.0 / 0.02)  # one correlation time: autocorrelation e^-1
    rho = np.corrcoef(s[:-lag, 0], s[lag:, 0])[0, 1]
    assert rho == pytest.approx(np.exp(-1.0), abs=0.1)
    # the odometry over-reports the travel by the mean slip of the two wheels
    travel = 0.01 * 20000 * 0.08
    assert abs(odo.pose[0] / travel - 1) < 0.01


def test_mount_calibration_error_moves_only_the_true_mounts():
    sc = scenarios.load("single_v")
    nominal = {m.id: T_base_antenna(m) for m in sc.robot.antennas}
    depth = sc.robot.calibration.phase_centre_depth_m
    for a, T in true_mounts(sc).items():  # the default: the phase-centre depth alone
        np.testing.assert_allclose(T[:3, 3], nominal[a][:3, 3] - depth * nominal[a][:3, 2])
        np.testing.assert_allclose(T[:3, :3], nominal[a][:3, :3])
    cal = sc.robot.calibration.model_copy(update={"lever_m": 0.01, "yaw_deg": 1.0,
                                                  "tilt_deg": 1.0, "phase_centre_depth_m": 0.0})
    lever, yaw = [], []
    for seed in range(60):
        s = sc.model_copy(update={"seed": seed, "robot": sc.robot.model_copy(
            update={"calibration": cal})})
        for a, T in true_mounts(s).items():
            lever.append(T[:3, 3] - nominal[a][:3, 3])
            b0, b1 = nominal[a][:2, 2], T[:2, 2]
            yaw.append(np.degrees(np.arctan2(b0[0] * b1[1] - b0[1] * b1[0], b0 @ b1)))
    lever = np.array(lever)
    assert np.std(lever) == pytest.approx(0.01, rel=0.15) and np.abs(lever.mean()) < 0.002
    assert np.std(yaw) == pytest.approx(1.0, rel=0.15)
    w = build(s, np.random.default_rng(0))
    assert all(np.array_equal(w.T_base_antenna[a], nominal[a]) for a in nominal)  # believed
    assert not np.allclose(w.T_base_antenna_true["1"], nominal["1"])


def test_tag_coupling_is_the_product_of_the_two_friis_links():
    """A neighbour d2 beside the tag, both dipoles along z, broadside to the antenna and to
    each other: h_coupled / h_LOS = G·λ·d / (4π·d1·d2) · e^{-jk(d1 + d2 − d)} (matched
    minimum-scattering tag, σ = λ²G²/4π); beyond the radius, and for the tag itself, nothing."""
    scene = from_model(make_world().model)
    R = frame_from_axes([1, 0, 0], [0, 1, 0])  # boresight +y
    d, d2 = 1.5, 0.1
    tags = np.array([[0.0, d, 0.0], [d2, d, 0.0], [0.0, d, 0.9]])  # tag, neighbour, far one
    axes = np.tile([0.0, 0.0, 1.0], (3, 1))
    ch0 = Channel(scene, axial_ratio_db=0.0, tag_gain_dbi=0.0)
    ch1 = Channel(scene, axial_ratio_db=0.0, tag_gain_dbi=0.0, coupler_pos_m=tags,
                  coupler_axis=axes, coupling_radius_m=0.5)
    vis = Visibility(np.ones(1, complex), np.zeros(0, int), np.zeros(0, int), np.zeros(0, complex))
    args = (np.zeros((1, 3)), R[None], tags[:1], axes[:1], np.full(1, F_HZ), vis)
    h0, h1 = ch0.forward(*args), ch1.forward(*args)
    lam = C0 / F_HZ
    d1 = np.hypot(d, d2)
    expect = lam * d / (4 * np.pi * d1 * d2) * np.exp(-2j * np.pi * (d1 + d2 - d) / lam)
    # the first leg leaves the patch at cos a = d/d1 off boresight: pattern sqrt(cos^q a),
    # and the CP field's z component there is 1/sqrt(1 + cos² a) instead of 1/sqrt(2)
    cos_a, q = d / d1, np.log(0.5) / np.log(np.cos(np.deg2rad(35.0)))
    expect = expect * np.sqrt(cos_a**q) * np.sqrt(2.0 / (1.0 + cos_a**2))
    np.testing.assert_allclose((h1 - h0) / h0, expect, rtol=1e-9)
    # a blocked LOS takes the neighbours' fields with it (they ride on its transmission)
    vis0 = Visibility(np.zeros(1, complex), np.zeros(0, int), np.zeros(0, int),
                      np.zeros(0, complex))
    assert ch1.forward(*args[:5], vis0)[0] == 0
    # off (radius 0): the channel without couplers
    ch2 = Channel(scene, axial_ratio_db=0.0, tag_gain_dbi=0.0, coupler_pos_m=tags,
                  coupler_axis=axes, coupling_radius_m=0.0)
    assert ch2.forward(*args)[0] == h0[0]


def test_tag_coupling_keeps_the_culled_reads_exact():
    """The reader's LOS cull bounds the neighbours' fields too: culling changes no read."""
    rows = [(f"t{i}", [0.6 + 0.1 * (i % 5), 1.2 + 0.05 * (i // 5), 1.0], [1.0, 0.0, 0.0])
            for i in range(15)]
    world = make_world(tags=rows, n_antennas=1)
    R = frame_from_axes([1, 0, 0], [0, 1, 0])
    cfg = ReaderConfig(channel={"scatterer_density_m3": 0.0, "tag_coupling_radius_m": 0.3})
    out = []
    for cull in (True, False):
        reader = Reader(world, cfg, np.random.default_rng(5))
        reader.cull = cull
        out.append(reader.advance(3.0, static_poses(np.array([[0.0, 0.0, 1.0]]), R[None])))
    assert len(out[0]) > 100
    np.testing.assert_array_equal(out[0].tag, out[1].tag)
    np.testing.assert_array_equal(out[0].phase_rad, out[1].phase_rad)
