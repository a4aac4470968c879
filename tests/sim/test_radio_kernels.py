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


@pytest.mark.parametrize("cfg", [ReaderConfig(), _PORTS], ids=["default", "ports-S2"])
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
