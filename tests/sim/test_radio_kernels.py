"""The compiled MAC walk (numba) gives the Python walk's reads, bit for bit; the compiled channel
terms (line of sight, diffuse clutter, tag coupling) give the numpy terms within rounding."""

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
# tag coupling on (with the default reflections and clutter)
_COUPLED = ReaderConfig(channel={"tag_coupling_radius_m": 0.3})


@pytest.mark.parametrize("cfg", [ReaderConfig(), _PORTS, _CLOCK, _NO_FLOOR,
                                 pytest.param(_COUPLED, marks=pytest.mark.slow)],
                         ids=["default", "ports-S2", "clock-astig", "no-floor", "coupled"])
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


def _links(rng, n):
    """n random antenna poses (rotations about random axes) and tags in the lab room."""
    a_pos = rng.uniform([1, 1, 0.3], [9, 6, 1.5], (n, 3))
    t_pos = a_pos + rng.uniform(-2, 2, (n, 3))
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    R = np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], 1),
                  np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], 1),
                  np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], 1)],
                 axis=1)
    return a_pos, R, t_pos, axis, rng.uniform(0.32, 0.35, n)


def test_compiled_diffuse_term_of_links_sharing_antenna_poses():
    """Runs of links from one antenna pose (a powered-set evaluation's candidate tags),
    broken by a pose or scatterer-set change: the compiled term (reusing each run's
    antenna-to-scatterer legs) equals the numpy term, and exactly each link's term alone."""
    from sim.radio.channel import Channel
    from sim.radio.kernels import diffuse_terms
    from sim.radio.scene import from_model

    world, _, _ = lab_scene(np.random.default_rng(0), n_tags=5)
    scene = from_model(world.model, world.data)
    rng = np.random.default_rng(8)
    S = rng.uniform([0, 0, 0], [10, 7, 2.5], (40, 3))
    ph = rng.uniform(0, 2 * np.pi, 40)
    a_pos, R, t_pos, axis, lam = _links(rng, 120)
    pose = np.repeat(np.arange(12), 10)  # 12 runs of 10 links
    a_pos, R = a_pos[pose], R[pose]
    first = np.where(np.arange(120) % 10 < 7, 0, 25)  # each run's last 3: another set
    count = np.where(first == 0, 25, 15)
    sets = (S, ph, first, count)
    got = {c: Channel(scene, compiled=c, scatterer_rcs_m2=0.3)._diffuse(
        a_pos, R, t_pos, axis, lam, sets) for c in (False, True)}
    assert np.all(np.abs(got[False]) > 0)
    np.testing.assert_allclose(got[True], got[False], rtol=1e-11, atol=1e-16)
    prm = Channel(scene, compiled=True, scatterer_rcs_m2=0.3)._prm()
    from sim.radio.channel import _NO_LEGS

    alone = np.array([diffuse_terms(a_pos[i:i + 1], R[i:i + 1], t_pos[i:i + 1],
                                    axis[i:i + 1], lam[i:i + 1], S, ph, first[i:i + 1],
                                    count[i:i + 1], prm, *_NO_LEGS)[0] for i in range(120)])
    assert np.array_equal(got[True], alone)


@pytest.mark.parametrize("hand", ["rhcp", "lhcp"])
def test_compiled_diffuse_term_equals_numpy_with_a_scatterer_set_per_link(hand):
    """The diffuse clutter term compiled equals the numpy term, for each link over its own
    scatterer set (two readers' sets in one call), and a link's term does not depend on
    the other links of the call."""
    from sim.radio.channel import Channel
    from sim.radio.scene import from_model

    world, _, _ = lab_scene(np.random.default_rng(0), n_tags=5)
    scene = from_model(world.model, world.data)
    rng = np.random.default_rng(3)
    S = [rng.uniform([0, 0, 0], [10, 7, 2.5], (J, 3)) for J in (30, 17)]
    ph = [rng.uniform(0, 2 * np.pi, s.shape[0]) for s in S]
    kw = dict(handedness=hand, axial_ratio_db=1.5, scatterer_rcs_m2=0.3)
    n = 200
    a_pos, R, t_pos, axis, lam = _links(rng, n)
    set_of = rng.integers(0, 2, n)
    first = np.where(set_of == 0, 0, 30)
    count = np.where(set_of == 0, 30, 17)
    sets = (np.concatenate(S), np.concatenate(ph), first, count)
    got = {}
    for compiled in (False, True):
        ch = Channel(scene, compiled=compiled, **kw)
        got[compiled] = ch._diffuse(a_pos, R, t_pos, axis, lam, sets)
        for k in (0, 1):  # each set alone: the channel owning those scatterers
            own = Channel(scene, compiled=compiled, scatterer_pos_m=S[k],
                          scatterer_phase_rad=ph[k], **kw)
            m = set_of == k
            alone = own._diffuse(a_pos[m], R[m], t_pos[m], axis[m], lam[m])
            np.testing.assert_allclose(got[compiled][m], alone, rtol=1e-12, atol=1e-18)
    ref = got[False]
    assert np.all(np.abs(ref) > 0)
    np.testing.assert_allclose(got[True], ref, rtol=1e-11, atol=1e-16)


@pytest.mark.parametrize("astig", [0.0, 0.01])
def test_compiled_line_of_sight_term_equals_numpy(astig):
    """The forward channel's line-of-sight term compiled equals the numpy term (any
    transmission, polarisation, phase-centre astigmatism), and a tag on the antenna's
    phase centre is refused by both."""
    from sim.radio.channel import Channel, ChannelError, Visibility
    from sim.radio.scene import from_model

    world, _, _ = lab_scene(np.random.default_rng(0), n_tags=5)
    scene = from_model(world.model, world.data)
    rng = np.random.default_rng(4)
    n = 300
    a_pos, R, t_pos, axis, lam = _links(rng, n)
    los_T = rng.uniform(0.2, 1.0, n) * np.exp(1j * rng.uniform(-np.pi, np.pi, n))
    los_T[:20] = 0.0
    vis = Visibility(los_T, np.zeros(0, int), np.zeros(0, int), np.zeros(0, complex))
    freq = 299792458.0 / lam
    h = {}
    for compiled in (False, True):
        ch = Channel(scene, compiled=compiled, axial_ratio_db=2.0, phase_astigmatism_m=astig)
        h[compiled] = ch.forward(a_pos, R, t_pos, axis, freq, vis)
        with pytest.raises(ChannelError):
            ch.forward(a_pos[:2], R[:2], a_pos[:2], axis[:2], freq[:2],
                       Visibility(los_T[:2], vis.row, vis.face, vis.leg_T))
    assert np.all(h[False][:20] == 0) and np.all(np.abs(h[False][20:]) > 0)
    np.testing.assert_allclose(h[True], h[False], rtol=1e-12, atol=1e-20)


def test_compiled_coupling_term_equals_numpy_and_each_population_alone():
    """The tag-to-tag coupling term compiled equals the numpy term, and links of two tag
    populations in one call with their populations stacked (`CouplerSets`) get what each
    population's own channel gives them; a link whose tag is in no population gets no
    coupling, and a pair closer than λ/2π keeps the floored distance."""
    from sim.radio.channel import Channel, Visibility
    from sim.radio.scene import from_model

    world, _, _ = lab_scene(np.random.default_rng(0), n_tags=5)
    scene = from_model(world.model, world.data)
    rng = np.random.default_rng(8)
    pops = []
    for m in (30, 20):
        pos = rng.uniform([2, 2, 0.2], [3, 2.6, 1.8], (m, 3))
        ax = rng.normal(size=(m, 3))
        pops.append((pos, ax / np.linalg.norm(ax, axis=1, keepdims=True)))
    pos1 = pops[1][0]
    pos1[1] = pos1[0] + [0.01, 0.0, 0.0]   # 1 cm apart: under the λ/2π floor
    n = 200
    a_pos, R, _, _, lam = _links(rng, n)
    which = rng.integers(0, 2, n)
    tag = np.array([rng.integers(0, pops[w][0].shape[0]) for w in which])
    tag[:2] = [0, 1]
    which[:2] = 1
    t_pos = np.array([pops[w][0][k] for w, k in zip(which, tag)])
    t_axis = np.array([pops[w][1][k] for w, k in zip(which, tag)])
    t_pos[-1] += 0.5   # no tag of either population
    freq = 299792458.0 / lam
    vis = Visibility(np.exp(1j * rng.uniform(-np.pi, np.pi, n)), np.zeros(0, int),
                     np.zeros(0, int), np.zeros(0, complex))
    kw = dict(axial_ratio_db=2.0, coupling_radius_m=0.4)
    own = {c: [Channel(scene, compiled=c, coupler_pos_m=p, coupler_axis=a, **kw)
               for p, a in pops] for c in (False, True)}
    plain = Channel(scene, axial_ratio_db=2.0).forward(a_pos, R, t_pos, t_axis, freq, vis)
    tabs = [ch.coupling.table() for ch in own[False]]
    m0, p0 = tabs[0][0].shape[0], tabs[0][3].shape[0]
    g = np.where(which == 0, tag, tag + m0)
    g[-1] = -1
    sets = (np.concatenate([tabs[0][0], tabs[1][0]]), np.concatenate([tabs[0][1], tabs[1][1]]),
            np.concatenate([tabs[0][2][:-1], tabs[1][2] + p0]),
            np.concatenate([tabs[0][3], tabs[1][3] + m0]), g)
    h = {c: own[c][0].forward(a_pos, R, t_pos, t_axis, freq, vis, couplers=sets)
         for c in (False, True)}
    np.testing.assert_allclose(h[True], h[False], rtol=1e-12, atol=1e-20)
    for w in (0, 1):
        k = np.flatnonzero((which == w) & (np.arange(n) < n - 1))
        for c in (False, True):
            alone = own[c][w].forward(a_pos[k], R[k], t_pos[k], t_axis[k], freq[k],
                                      Visibility(vis.los_T[k], vis.row, vis.face, vis.leg_T))
            np.testing.assert_allclose(h[c][k], alone, rtol=1e-12, atol=1e-20)
    coupled = np.abs(h[False] - plain)
    assert coupled[-1] == 0 and np.mean(coupled[:-1] > 0) > 0.9
    # the 1 cm pair: each sees the other at the floored distance, a bounded field
    assert np.all(np.abs(h[False][:2] - plain[:2]) < 5 * np.abs(plain[:2]))


@pytest.mark.parametrize("ar_db", [0.0, 80.0])
def test_compiled_diffuse_term_along_the_polarisation_axis(ar_db):
    """Scatterers on and next to each antenna's x axis (where a nearly linear patch's field
    transverse to the incident direction all but vanishes: the compiled term's direct
    projections, not its rearranged dot products): the compiled term equals numpy's."""
    from scipy.spatial.transform import Rotation

    from sim.radio.channel import Channel
    from sim.radio.scene import from_model
    from sim.radio.scenes import make_world

    rng = np.random.default_rng(8)
    N = 60
    scene = from_model(make_world().model)
    a = rng.uniform([-1, -1, 0.3], [1, 1, 1.5], (N, 3))
    R = Rotation.random(N, random_state=9).as_matrix()
    t = a + 1.5 * R[:, :, 2] + rng.uniform(-0.5, 0.5, (N, 3))  # in front of each antenna
    u = rng.normal(size=(N, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    x, y = R[:, :, 0], R[:, :, 1]
    S = np.stack([a + 2.0 * x, a - 1.5 * x, a + 2.0 * (x + 1e-4 * y), a + 2.0 * (x + 0.3 * y)],
                 axis=1).reshape(-1, 3)
    sets = (S, rng.uniform(0, 2 * np.pi, 4 * N), 4 * np.arange(N), np.full(N, 4))
    lam = rng.uniform(0.32, 0.35, N)
    got = {c: Channel(scene, compiled=c, axial_ratio_db=ar_db, scatterer_rcs_m2=0.3)
           ._diffuse(a, R, t, u, lam, sets) for c in (False, True)}
    assert np.all(np.abs(got[False]) > 0)
    np.testing.assert_allclose(got[True], got[False], rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("max_pairs", [100_000, 700], ids=["room", "runs-full"])
def test_kept_tag_legs_give_the_same_diffuse_term(max_pairs):
    """The compiled clutter term with its scatterer-to-tag legs kept across calls
    (`TagLegTable`: filled on a tag's first link, read on the later ones; with little room
    it runs full, the rest computed, and is reset between calls) equals the term computed
    afresh bit for bit, and the numpy term within rounding: three readers' scatterer
    sets, each reader's tags heard again and again from moving antennas."""
    from sim.radio.channel import Channel, TagLegTable
    from sim.radio.scene import from_model

    world, _, _ = lab_scene(np.random.default_rng(0), n_tags=5)
    scene = from_model(world.model, world.data)
    rng = np.random.default_rng(12)
    J = np.array([30, 17, 41])
    S = rng.uniform([0, 0, 0], [10, 7, 2.5], (int(J.sum()), 3))
    ph = rng.uniform(0, 2 * np.pi, S.shape[0])
    first0 = np.concatenate([[0], np.cumsum(J)[:-1]])
    n_tags = 9
    tags_pos = rng.uniform([1, 1, 0.2], [9, 6, 2.0], (3, n_tags, 3))
    tags_axis = rng.normal(size=(3, n_tags, 3))
    tags_axis /= np.linalg.norm(tags_axis, axis=2, keepdims=True)
    ch = {c: Channel(scene, compiled=c, scatterer_rcs_m2=0.3, axial_ratio_db=1.0)
          for c in (False, True)}
    tab = TagLegTable(3, n_tags, max_pairs)
    n_full = 0
    for call in range(6):
        n = 80
        a_pos, R, _, _, lam = _links(rng, n)
        pose = np.repeat(np.arange(n // 4), 4)  # runs of links from one antenna pose
        a_pos, R = a_pos[pose], R[pose]
        row = rng.integers(0, 3, n)
        tag = rng.integers(0, n_tags, n)
        sets = (S, ph, first0[row], J[row])
        t_pos, t_axis = tags_pos[row, tag], tags_axis[row, tag]
        fresh = ch[True]._diffuse(a_pos, R, t_pos, t_axis, lam, sets)
        used = int(tab.state[0])
        kept = ch[True]._diffuse(a_pos, R, t_pos, t_axis, lam, sets, (tab, row, tag))
        ref = ch[False]._diffuse(a_pos, R, t_pos, t_axis, lam, sets, (tab, row, tag))
        assert np.array_equal(kept, fresh)
        assert np.all(np.abs(ref) > 0)
        np.testing.assert_allclose(kept, ref, rtol=1e-11, atol=1e-16)
        if call == 0:  # every tag heard gets its legs, once
            heard = np.unique(row * n_tags + tag)
            assert used == 0 and int(tab.state[0]) == min(
                int(J[heard // n_tags].sum()), max_pairs) or tab.full
        assert (tab.slot[row, tag] >= 0).any()  # kept, some at least
        if tab.full:
            n_full += 1
            tab.reset()
    assert (n_full > 0) == (max_pairs < n_tags * int(J.sum()))
    # a forgotten row (its reader replaced) keeps no legs, the others keep theirs
    ch[True]._diffuse(a_pos[:3], R[:3], tags_pos[:, 0], tags_axis[:, 0], lam[:3],
                      (S, ph, first0, J), (tab, np.arange(3), np.zeros(3, np.int64)))
    assert (tab.slot[:, 0] >= 0).all()
    tab.forget(1)
    assert not (tab.slot[1] >= 0).any() and (tab.slot[[0, 2], 0] >= 0).all()


def test_polynomial_sincos_is_libms_to_the_last_bits():
    """The diffuse term's SIMD sine and cosine (`sim.radio.kernels.sincos`) are within
    2.3e-16 of numpy's (libm) over the phases a link takes, on quadrant edges and up to
    the bound of its exact reduction."""
    from sim.radio.kernels import SINCOS_MAX_ARG, sincos

    rng = np.random.default_rng(21)
    edges = np.arange(-2000, 2001) * (np.pi / 2)
    x = np.concatenate([rng.uniform(-4e3, 4e3, 200_000), np.linspace(-7, 7, 20_001),
                        edges, np.nextafter(edges, np.inf), np.nextafter(edges, -np.inf),
                        rng.uniform(-SINCOS_MAX_ARG, SINCOS_MAX_ARG, 20_000), [0.0, -0.0]])
    c, s = sincos(x)
    assert np.abs(c - np.cos(x)).max() <= 2.3e-16
    assert np.abs(s - np.sin(x)).max() <= 2.3e-16
    assert np.all(np.abs(c) <= 1.0) and np.all(np.abs(s) <= 1.0)


@pytest.mark.parametrize("hand", ["rhcp", "lhcp"])
def test_diffuse_term_with_simd_trig_equals_libms(hand):
    """The diffuse term with its phases' sines and cosines by the SIMD pass equals the term
    with libm's (`Channel.poly_trig` False) to rounding, and numpy's, on random links:
    scatterers behind the patch (back lobe), at grazing angles to its face, along a tag's
    dipole axis, and far enough for the phases to pass the SIMD pass's bound (libm's)."""
    from sim.radio.channel import Channel
    from sim.radio.scene import from_model

    world, _, _ = lab_scene(np.random.default_rng(0), n_tags=5)
    scene = from_model(world.model, world.data)
    rng = np.random.default_rng(22)
    n = 90
    a_pos, R, t_pos, axis, lam = _links(rng, n)
    bs, x_ax = R[:, :, 2], R[:, :, 0]
    S = np.concatenate([
        a_pos[:30] - rng.uniform(0.5, 3, (30, 1)) * bs[:30],             # behind
        a_pos[30:60] + rng.uniform(0.5, 3, (30, 1)) * x_ax[30:60]        # in the face's plane
        + 1e-4 * bs[30:60],
        t_pos[60:90] + rng.uniform(0.3, 2, (30, 1)) * axis[60:90],       # along the dipole
        rng.uniform([0, 0, 0], [10, 7, 2.5], (40, 3)),
        rng.uniform([2e4, 0, 0], [3e4, 7, 2.5], (3, 3))])                # phases > 1e5 rad
    ph = rng.uniform(0, 2 * np.pi, S.shape[0])
    sets = (S, ph, np.zeros(n, np.int64), np.full(n, S.shape[0], np.int64))
    far = (S.shape[0] - 3, S.shape[0])
    got = {}
    for mode in ("numpy", "libm", "simd"):
        ch = Channel(scene, compiled=mode != "numpy", handedness=hand, axial_ratio_db=1.0,
                     scatterer_rcs_m2=0.3)
        ch.poly_trig = mode == "simd"
        got[mode] = ch._diffuse(a_pos, R, t_pos, axis, lam, sets)
        # the far scatterers alone: past the SIMD bound, libm's values exactly
        got[mode + " far"] = ch._diffuse(a_pos, R, t_pos, axis, lam,
                                         (S[far[0]:far[1]], ph[far[0]:far[1]],
                                          sets[2], np.full(n, 3, np.int64)))
    assert np.all(np.abs(got["numpy"]) > 0)
    np.testing.assert_allclose(got["simd"], got["libm"], rtol=1e-13, atol=1e-20)
    np.testing.assert_allclose(got["simd"], got["numpy"], rtol=1e-11, atol=1e-16)
    assert np.array_equal(got["simd far"], got["libm far"])
    np.testing.assert_allclose(got["libm far"], got["numpy far"], rtol=1e-9, atol=1e-20)


def test_forward_channel_with_reflections_and_coupling_on_either_backend():
    """The whole forward channel (line of sight, specular reflections, tag coupling, diffuse
    clutter) of a lab room's tags from antenna poses all around (tags behind the patch and
    at grazing angles among them): compiled with the SIMD trig, with libm's, and on numpy,
    equal to rounding."""
    from sim.radio.channel import Channel, Visibility

    world, _, _ = lab_scene(np.random.default_rng(0), n_tags=40)
    rng = np.random.default_rng(23)
    probe = Reader(world, ReaderConfig(), np.random.default_rng(1), backend="numpy")
    t_pos, t_axis = probe.tag_pos_m, probe.tag_axis
    S = rng.uniform([0, 0, 0], [10, 7, 2.5], (60, 3))
    ph = rng.uniform(0, 2 * np.pi, 60)
    kw = dict(reflections=True, max_reflections_per_tag=4, axial_ratio_db=1.0,
              scatterer_pos_m=S, scatterer_phase_rad=ph, scatterer_rcs_m2=0.3,
              coupler_pos_m=t_pos, coupler_axis=t_axis, coupling_radius_m=0.3)
    a_pos, R, _, _, _ = _links(rng, 6)
    a_pos[:, 1] = rng.uniform(2.5, 6.0, 6)    # around the banners (y = 4.4 m)
    R[0] = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # boresight along -y: grazing
    got: dict[str, np.ndarray] = {}
    n_refl = 0
    for mode in ("numpy", "libm", "simd"):
        ch = Channel(probe.scene, compiled=mode != "numpy", **kw)
        ch.poly_trig = mode == "simd"
        assert ch.coupling.active
        h = []
        for k in range(a_pos.shape[0]):
            vis = ch.visibility(a_pos[k], t_pos, 866.3e6)
            n_refl += vis.row.size
            K = t_pos.shape[0]
            h.append(ch.forward(np.repeat(a_pos[k:k + 1], K, 0), np.repeat(R[k:k + 1], K, 0),
                                t_pos, t_axis, np.full(K, 866.3e6),
                                Visibility(vis.los_T, vis.row, vis.face, vis.leg_T)))
        got[mode] = np.concatenate(h)
    assert n_refl > 0 and np.all(np.abs(got["numpy"]) > 0)
    back = np.einsum("ij,ij->i", np.repeat(R[:, :, 2], 40, 0),
                     np.tile(t_pos, (6, 1)) - np.repeat(a_pos, 40, 0)) < 0
    assert back.any() and (~back).any()       # tags behind some patches, in front of others
    np.testing.assert_allclose(got["simd"], got["libm"], rtol=1e-12, atol=1e-20)
    np.testing.assert_allclose(got["simd"], got["numpy"], rtol=1e-10, atol=1e-16)
