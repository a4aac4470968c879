"""The compiled MAC walk (numba) gives the Python walk's reads, bit for bit."""

import numpy as np
import pytest

from relock.backend import numba_available
from scenarios.reader import Gen2Config, ReaderConfig
from sim.radio.gen2 import Gen2Inventory
from sim.radio.reader import Reader
from sim.radio.scenes import lab_scene

pytestmark = pytest.mark.skipif(not numba_available(), reason="numba is not installed")


def _walk(backend, cfg, n, seed):
    """Runs of random lengths, powered sets changing and rounds aborted along the way."""
    m = Gen2Inventory(n, cfg, np.random.default_rng(seed), backend=backend)
    assert m.compiled == (backend == "numba")
    rng = np.random.default_rng(seed + 100)
    out, t = [], 0.0
    for step in range(120):
        if step % 17 == 0:
            m.set_powered(rng.random(n) < 0.7)
        if step % 23 == 5:
            m.end_round()
        t += rng.uniform(0.01, 0.2)
        tags, times = m.run(t, t + rng.uniform(0.0, 0.01))
        out.append((tags, times, m.flag_set_s, m.flag_b, m.t_s, m.qfp, m.q, m.target_b))
    return out, m.slots.copy()


@pytest.mark.parametrize("cfg", [Gen2Config(), Gen2Config(session="S1", target="A"),
                                 Gen2Config(session="S1"), Gen2Config(target="A"),
                                 Gen2Config(session="S2", s23_persistence_s=2.5),
                                 Gen2Config(session="S3", target="A", s23_persistence_s=2.5),
                                 Gen2Config(q_strategy="fixed", q_initial=3),
                                 Gen2Config(session="S2", q_strategy="fixed", target="A",
                                            s23_persistence_s=2.5)],
                         ids=["S0-AB", "S1-A", "S1-AB", "S0-A", "S2-AB", "S3-A", "fixedQ",
                              "S2-A-fixedQ"])
@pytest.mark.parametrize("n", [1, 7, 120])
def test_compiled_mac_walk_equals_the_python_walk(cfg, n):
    (a, slots_a), (b, slots_b) = _walk("numpy", cfg, n, n), _walk("numba", cfg, n, n)
    np.testing.assert_array_equal(slots_a, slots_b)
    assert slots_a[1] > 0
    for x, y in zip(a, b):
        for u, v in zip(x, y):
            np.testing.assert_array_equal(u, v)


# per-port power, gain and dwell: the report's per-column link constants on both paths
_PORTS = ReaderConfig(ports=[{"antenna": "2", "tx_power_dbm": 24.0, "gain_dbic": 8.0,
                              "dwell_s": 0.1},
                             {"antenna": "3", "dwell_s": 0.4, "gain_dbic": 4.0}],
                      gen2=Gen2Config(session="S2", s23_persistence_s=2.5))


# fidelity's reader physics: the clock's offset and jitter (stamped per reader after the
# report), the antenna's phase astigmatism, denser clutter and no noise floor
_CLOCK = ReaderConfig(clock_offset_s=0.02, timestamp_jitter_s=0.005,
                      antenna={"phase_astigmatism_m": 0.01},
                      channel={"scatterer_density_m3": 0.5, "scatterer_height_m": 2.0})
_NO_FLOOR = ReaderConfig(rx_noise_floor_dbm=None, phase_noise_std_rad=0.1)


@pytest.mark.parametrize("cfg", [ReaderConfig(), _PORTS, _CLOCK, _NO_FLOOR],
                         ids=["default", "ports-S2", "clock-astig", "no-floor"])
def test_reader_advance_same_reads_with_either_backend(cfg):
    world, poses, _ = lab_scene(np.random.default_rng(0), n_tags=40)
    out = {}
    for be in ("numpy", "numba"):
        r = Reader(world, cfg, np.random.default_rng(11), backend=be)
        out[be] = [r.advance(t, poses) for t in (5.0, 9.5, 12.0, 16.0)]
    n = 0
    for x, y in zip(out["numpy"], out["numba"]):
        for f in ("t_s", "tag", "antenna", "phase_rad", "rssi_dbm", "channel", "freq_hz"):
            np.testing.assert_array_equal(getattr(x, f), getattr(y, f), err_msg=f)
        n += len(x)
    assert n > 500


@pytest.mark.parametrize("hand, ar_db", [("rhcp", 0.0), ("lhcp", 2.5)])
def test_compiled_diffuse_term_equals_the_numpy_path(hand, ar_db):
    # Random antenna frames, tags and dipole axes around 50 point scatterers (some behind the
    # antennas, some near a tag): the fused loop gives the numpy formulas' channel.
    from scipy.spatial.transform import Rotation

    from sim.radio.channel import Channel, Visibility
    from sim.radio.scene import from_model
    from sim.radio.scenes import make_world

    rng = np.random.default_rng(5)
    N, J = 300, 50
    scene = from_model(make_world().model)
    kw = dict(scatterer_pos_m=rng.uniform([-3, -3, 0], [3, 3, 3], (J, 3)),
              scatterer_phase_rad=rng.uniform(0, 2 * np.pi, J), scatterer_rcs_m2=0.3,
              handedness=hand, axial_ratio_db=ar_db, gain_dbic=8.0, front_to_back_db=20.0)
    a = rng.uniform([-1, -1, 0.3], [1, 1, 1.5], (N, 3))
    R = Rotation.random(N, random_state=6).as_matrix()
    t = rng.uniform([-3, -3, 0], [3, 3, 3], (N, 3))
    u = rng.normal(size=(N, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    f = rng.choice([865.7e6, 866.3e6, 866.9e6, 867.5e6], N)
    vis = Visibility(np.zeros(N, complex), np.zeros(0, int), np.zeros(0, int),
                     np.zeros(0, complex))  # LOS closed: the diffuse term alone
    h = {c: Channel(scene, compiled=c, **kw).forward(a, R, t, u, f, vis) for c in (False, True)}
    assert np.all(np.abs(h[False]) > 0)
    np.testing.assert_allclose(h[True], h[False], rtol=1e-11, atol=1e-15)
