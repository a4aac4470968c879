"""The reader's culls and the compiled segment walk change no read and no transmission."""

import numpy as np
import pytest

from relock.backend import numba_available
from scenarios.reader import ChannelConfig, PortConfig, ReaderConfig
from sim.radio.reader import Reader
from sim.radio.scene import from_model, segment_transmission
from sim.radio.scenes import Box, make_world, warehouse_scene

pytestmark = pytest.mark.skipif(not numba_available(), reason="numba is not installed")


def _rot_z(deg):
    c, s = np.cos(np.deg2rad(deg)), np.sin(np.deg2rad(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _dense_scene(rng):
    """Cartons in rows, metal boards, a few rotated boxes, a wall, a floor plane."""
    boxes = [Box([5.0, -0.5, 1.5], [6.0, 0.1, 1.5], "concrete", name="wall")]
    for i in range(60):
        boxes.append(Box([0.2 * i, 1.0, 0.4], [0.08, 0.3, 0.15], "cardboard"))
        boxes.append(Box([0.2 * i, 1.0, 1.0], [0.08, 0.3, 0.15], "wood"))
    boxes += [Box([6.0, 1.0, z], [6.0, 0.35, 0.01], "metal") for z in (0.2, 0.7, 1.3)]
    for k in range(8):  # rotated: the numpy narrow phase inside the compiled path
        boxes.append(Box([1.5 * k, 2.5, 0.8], [0.3, 0.2, 0.4], rng.choice(["metal", "plastic"]),
                         R=_rot_z(rng.uniform(5, 85))))
    return from_model(make_world(boxes, floor_material="concrete").model)


def test_compiled_segment_walk_equals_the_numpy_broad_phase():
    rng = np.random.default_rng(3)
    scene = _dense_scene(rng)
    S = 1000
    p0 = np.column_stack([rng.uniform(-1, 13, S), rng.uniform(-1, 4, S), rng.uniform(0, 2, S)])
    p1 = p0 + rng.normal(0.0, 3.0, (S, 3))
    p1[:100, 0] = p0[:100, 0]       # segments along the axes and through cell corners
    p1[100:200, 1] = p0[100:200, 1]
    p1[200:300, 2] = p0[200:300, 2]
    p1[300:320] = p0[300:320] + np.array([0.5, 0.5, 0.0])
    f = rng.choice([865.7e6, 867.5e6], S)
    ref = segment_transmission(scene, p0, p1, f)
    got = segment_transmission(scene, p0, p1, f, compiled=True)
    np.testing.assert_array_equal(got, ref)
    # both kinds of segments are there: clear, attenuated, blocked
    a = np.abs(ref)
    assert (a == 1).sum() > 50 and ((a > 0) & (a < 0.99)).sum() > 100 and (a == 0).sum() > 100
    # a floor on the transmission closes exactly the segments below it, and only those
    floor = rng.uniform(0.0, 1.0, S)
    cut = segment_transmission(scene, p0, p1, f, compiled=True, min_T=floor)
    closed = (cut == 0) & (ref != 0)
    assert closed.sum() > 50
    assert np.all(np.abs(ref[closed]) < floor[closed])
    np.testing.assert_array_equal(cut[~closed], ref[~closed])


#: per-port power and gain above and below the reader's own: each port's cull bound is its own
_PORTS = (PortConfig(antenna="1", tx_power_dbm=33.0, gain_dbic=11.0),
          PortConfig(antenna="2", tx_power_dbm=20.0, gain_dbic=2.0),
          PortConfig(antenna="3", gain_dbic=9.5))


@pytest.mark.parametrize("ports", [(), _PORTS], ids=["reader", "per-port"])
def test_culled_reads_equal_unculled_reads(ports):
    """A warehouse aisle of metal shelves and cartons: the culls drop many candidates of the
    free-space bound, and every read stays as it was, bit for bit (the reader's own settings
    on every port, or per-port power and gain)."""
    world, poses, _ = warehouse_scene(np.random.default_rng(4), n_tags=300)
    # no diffuse scatterers (the culls are off with them: every link has a scatterer path)
    cfg = ReaderConfig(ports=ports, channel=ChannelConfig(scatterer_density_m3=0.0))
    out, culled = {}, {}
    for cull in (True, False):
        r = Reader(world, cfg, np.random.default_rng(9), backend="numba")
        r.cull = cull
        out[cull] = [r.advance(t, poses) for t in (3.0, 6.0, 9.0)]
        culled[cull] = r.n_culled_tags
    assert culled[False] == 0 and culled[True] > 50
    n = 0
    for x, y in zip(out[True], out[False]):
        for f in ("t_s", "tag", "antenna", "phase_rad", "rssi_dbm", "channel", "freq_hz"):
            np.testing.assert_array_equal(getattr(x, f), getattr(y, f), err_msg=f)
        n += len(x)
    assert n > 300
