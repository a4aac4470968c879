"""Radio channel physics on tiny analytic scenes (free space, one metal wall, a floor)."""

import numpy as np
import pytest
from scipy import stats

from relock.primitives import C0_M_S
from scenarios.reader import ReaderConfig
from sim.radio.antenna import cosq_exponent, patch_gain, patch_polarisation
from sim.radio.channel import Channel, Visibility, reflect_geometry, reflection_dyad_apply
from sim.radio.materials import fresnel, permittivity, slab
from sim.radio.reader import Reader
from sim.radio.scene import from_model, segment_transmission
from sim.radio.scenes import Box, frame_from_axes, make_world, static_poses

F_HZ = 866.3e6
LAM = C0_M_S / F_HZ


def _los_vis(n):
    return Visibility(np.ones(n, complex), np.zeros(0, int), np.zeros(0, int), np.zeros(0, complex))


def facing_antenna(pos, boresight, x_ref=(1.0, 0.0, 0.0)):
    R = frame_from_axes(x_ref, boresight)
    return np.asarray(pos, float), R


def test_free_space_phase_is_round_trip_distance_plus_offsets():
    # Tag dipole along the antenna's reference axis x: the polarisation phase is zero.
    rng = np.random.default_rng(3)
    d = rng.uniform(0.5, 6.0, 40)
    tags = [(f"t{i}", [0.0, di, 1.0], [1.0, 0.0, 0.0]) for i, di in enumerate(d)]
    world = make_world(tags=tags, n_antennas=1)
    cfg = ReaderConfig(
        phase_noise_std_rad=0.0, rx_noise_floor_dbm=None, rssi_noise_std_db=0.0,
        antenna={"axial_ratio_db": 0.0}, channel={"scatterer_density_m3": 0.0,
                                                   "tag_coupling_radius_m": 0.0},
    )
    reader = Reader(world, cfg, np.random.default_rng(0))
    pos, R = facing_antenna([0.0, 0.0, 1.0], [0.0, 1.0, 0.0])
    reads = reader.advance(3.0, static_poses(pos[None], R[None]))
    assert len(reads) > 100 and set(reads.tag) == {t[0] for t in tags}
    k = np.array([int(t[1:]) for t in reads.tag])
    expect = 4 * np.pi * d[k] / (C0_M_S / reads.freq_hz) + reader.tag_offset_rad[k]
    expect += reader.antenna_offset_rad[0, reads.channel]
    err = np.angle(np.exp(1j * (reads.phase_rad - expect)))
    assert np.max(np.abs(err)) <= np.pi / 4096 + 1e-9  # 12-bit quantisation
    assert np.all((reads.phase_rad >= 0) & (reads.phase_rad < 2 * np.pi))


def test_cp_to_linear_loss_and_orientation_phase():
    ch = Channel(
        from_model(make_world().model), axial_ratio_db=0.0, gain_dbic=6.0, tag_gain_dbi=0.0
    )
    psi = np.linspace(0, np.pi, 7)
    n = psi.size
    axes = np.stack([np.cos(psi), np.zeros(n), np.sin(psi)], axis=1)  # rotate about the LOS (y)
    a = np.zeros((n, 3))
    R = np.broadcast_to(frame_from_axes([1, 0, 0], [0, 1, 0]), (n, 3, 3))
    t = np.tile([0.0, 2.0, 0.0], (n, 1))
    h = ch.forward(a, R, t, axes, np.full(n, F_HZ), _los_vis(n))
    # |h|^2 = G_a G_t (λ/4πd)^2 / 2: the CP-to-linear loss is exactly 3 dB, whatever ψ.
    friis = 10**0.6 * (LAM / (4 * np.pi * 2.0)) ** 2
    np.testing.assert_allclose(np.abs(h) ** 2, friis / 2, rtol=1e-9)
    # Round-trip phase turns with twice the dipole's rotation about the line of sight.
    rt = np.unwrap(np.angle(h * h))
    np.testing.assert_allclose(np.abs(rt - rt[0]), 2 * psi, atol=1e-9)


def test_patch_pattern_half_power_and_front_to_back():
    q = cosq_exponent(70.0)
    g = patch_gain(np.cos(np.radians([0.0, 35.0, 120.0])), 8.0, q, 20.0)
    np.testing.assert_allclose(10 * np.log10(g), [8.0, 8.0 - 3.0103, -12.0], atol=1e-3)


def test_fresnel_limits_and_slab():
    eps_metal = permittivity("metal", F_HZ)
    r_s, r_p = fresnel(eps_metal, np.array([1.0]))
    np.testing.assert_allclose([r_s[0], r_p[0]], [-1.0, 1.0], atol=1e-3)
    eps = permittivity("concrete", F_HZ)
    r_s, r_p = fresnel(eps, np.array([1.0, 1e-6]))
    np.testing.assert_allclose(r_s[0], -r_p[0])  # normal incidence: TE = -TM
    np.testing.assert_allclose([r_s[1], r_p[1]], [-1.0, -1.0], atol=1e-3)  # grazing
    # Lossless slab conserves energy; a vacuum slab is transparent.
    R_s, R_p, T_s, T_p = slab(
        np.array([4.0 + 0j]), np.array([0.6]), np.array([0.07]), np.array([F_HZ])
    )
    np.testing.assert_allclose(abs(R_s[0]) ** 2 + abs(T_s[0]) ** 2, 1.0, atol=1e-12)
    np.testing.assert_allclose(abs(R_p[0]) ** 2 + abs(T_p[0]) ** 2, 1.0, atol=1e-12)
    _, _, T0, _ = slab(np.array([1.0 + 0j]), np.array([0.8]), np.array([0.3]), np.array([F_HZ]))
    np.testing.assert_allclose(T0, 1.0, atol=1e-12)


def _wall_world(material="metal", tags=()):
    wall = Box([0.0, 4.0, 1.5], [3.0, 0.05, 1.5], material, name="wall")
    return make_world([wall], list(tags), n_antennas=1)


def test_reflection_point_on_face_and_law_of_reflection():
    sc = from_model(_wall_world().model)
    rng = np.random.default_rng(1)
    n = 300
    a = np.column_stack([rng.uniform(-1, 1, n), rng.uniform(0, 3, n), rng.uniform(0.3, 2.5, n)])
    t = np.column_stack([rng.uniform(-1, 1, n), rng.uniform(0, 3, n), rng.uniform(0.3, 2.5, n)])
    face = np.full(n, int(np.nonzero(sc.face_normal[:, 1] < -0.99)[0][0]))  # the face toward y=0
    geo = reflect_geometry(sc, face, a, t, 0.0)
    assert geo.valid.mean() > 0.5
    v = geo.valid
    np.testing.assert_allclose(geo.point[v, 1], 3.95, atol=1e-12)  # on the face plane
    assert np.all(np.abs(geo.point[v, 0]) <= 3.0) and np.all(np.abs(geo.point[v, 2] - 1.5) <= 1.5)
    nrm = sc.face_normal[face[v]]
    k_in, k_out = geo.k_dep[v], geo.k_arr[v]
    np.testing.assert_allclose(k_out, k_in - 2 * np.sum(k_in * nrm, 1)[:, None] * nrm, atol=1e-9)
    np.testing.assert_allclose(
        geo.length_m[v],
        np.linalg.norm(geo.point[v] - a[v], axis=1) + np.linalg.norm(t[v] - geo.point[v], axis=1),
        rtol=1e-12,
    )
    # Reciprocity of geometry: the same point and length from the other end.
    back = reflect_geometry(sc, face, t, a, 0.0)
    np.testing.assert_allclose(back.point[v], geo.point[v], atol=1e-9)
    np.testing.assert_allclose(back.length_m[v], geo.length_m[v], rtol=1e-12)


@pytest.mark.parametrize("material", ["metal", "concrete", "glass"])
def test_reflection_dyad_reciprocity(material):
    sc = from_model(_wall_world(material).model)
    rng = np.random.default_rng(2)
    n = 50
    face = np.full(n, int(np.nonzero(sc.face_normal[:, 1] < -0.99)[0][0]))
    a = np.column_stack([rng.uniform(-1, 1, n), rng.uniform(0, 3, n), rng.uniform(0.5, 2.5, n)])
    t = np.column_stack([rng.uniform(-1, 1, n), rng.uniform(0, 3, n), rng.uniform(0.5, 2.5, n)])
    geo = reflect_geometry(sc, face, a, t, 0.0)
    e1 = rng.normal(size=(n, 3)) + 1j * rng.normal(size=(n, 3))
    e2 = rng.normal(size=(n, 3)) + 1j * rng.normal(size=(n, 3))
    f = np.full(n, F_HZ)
    fwd = np.sum(e2 * reflection_dyad_apply(sc, face, geo.k_dep, geo.k_arr, e1, f), axis=1)
    rev = np.sum(e1 * reflection_dyad_apply(sc, face, -geo.k_arr, -geo.k_dep, e2, f), axis=1)
    np.testing.assert_allclose(fwd, rev, rtol=1e-10, atol=1e-14)


def test_metal_plate_flips_handedness():
    # RHCP patch facing a metal wall at normal incidence hears nothing back from the image.
    sc = from_model(_wall_world("metal").model)
    face = np.array([int(np.nonzero(sc.face_normal[:, 1] < -0.99)[0][0])])
    R = frame_from_axes([1, 0, 0], [0, 1, 0])[None]
    k = np.array([[0.0, 1.0, 0.0]])
    e = patch_polarisation(R, k, "rhcp", 0.0)
    e_ref = reflection_dyad_apply(sc, face, k, -k, e, np.array([F_HZ]))
    assert abs(np.sum(e * e_ref)) < 1e-6  # cross-polarised
    assert abs(np.sum(np.conj(e) * e_ref)) > 0.99  # but all the power is still there


def _two_ray_samples(n, seed):
    rng = np.random.default_rng(seed)
    world = _wall_world("metal")
    sc = from_model(world.model)
    ch = Channel(sc, axial_ratio_db=0.0, min_reflector_area_m2=0.0)
    a = np.tile([0.0, 0.5, 1.5], (n, 1))
    t = np.column_stack(
        [rng.uniform(-0.8, 0.8, n), rng.uniform(1.8, 2.4, n), rng.uniform(1.2, 1.8, n)]
    )
    axes = np.tile([0.0, 0.0, 1.0], (n, 1))
    R = np.broadcast_to(frame_from_axes([1, 0, 0], [0, 1, 0]), (n, 3, 3))
    vis = ch.visibility(a[0], t, F_HZ)
    assert np.all(vis.los_T == 1.0) and np.array_equal(np.sort(vis.row), np.arange(n))
    h, h_los, h_ref = ch.forward(a, R, t, axes, np.full(n, F_HZ), vis, return_paths=True)
    r = np.zeros(n, complex)
    r[vis.row] = h_ref / h_los[vis.row]
    return h, h_los, r


def test_one_reflector_deviation_is_two_ray_closed_form():
    h, h_los, r = _two_ray_samples(500, 5)
    rho, delta = np.abs(r), np.angle(r)
    assert 0.05 < rho.min() and rho.max() < 1.0
    one_way = np.arctan2(rho * np.sin(delta), 1 + rho * np.cos(delta))
    dev = np.angle((h * h) / (h_los * h_los))  # round-trip deviation
    np.testing.assert_allclose(np.angle(np.exp(1j * (dev - 2 * one_way))), 0.0, atol=1e-9)


def test_deviation_distribution_matches_two_ray_monte_carlo():
    h, h_los, r = _two_ray_samples(3000, 6)
    rho = np.abs(r)
    dev = np.angle(h / h_los)  # one-way deviation over positions
    mc_rng = np.random.default_rng(7)
    rho_mc = mc_rng.choice(rho, 20000)
    delta = mc_rng.uniform(0, 2 * np.pi, 20000)
    mc = np.arctan2(rho_mc * np.sin(delta), 1 + rho_mc * np.cos(delta))
    ks = stats.ks_2samp(dev, mc)
    assert ks.statistic < 0.05, ks


def test_blocking_numpy_matches_mujoco_multiray():
    import mujoco

    boxes = [
        Box([0.0, 2.0, 1.0], [0.3, 0.05, 0.5], "metal", name="m1"),
        Box(
            [1.0, 3.0, 0.5],
            [0.2, 0.2, 0.5],
            "metal",
            name="m2",
            R=frame_from_axes([np.cos(0.4), np.sin(0.4), 0.0]),
        ),
    ]
    world = make_world(boxes, floor_material="concrete", n_antennas=1)
    sc = from_model(world.model)
    rng = np.random.default_rng(4)
    n = 400
    a = np.array([0.2, 0.0, 1.0])
    t = np.column_stack([rng.uniform(-2, 3, n), rng.uniform(2.5, 5, n), rng.uniform(0.1, 2, n)])
    T = segment_transmission(sc, np.tile(a, (n, 1)), t, np.full(n, F_HZ), clearance_m=0.0)
    vec = (t - a).ravel()
    gid = np.zeros(n, np.int32)
    dist = np.zeros(n)
    group = np.zeros(6, np.uint8)
    group[3] = 1
    mujoco.mj_multiRay(world.model, world.data, a, vec, group, 1, -1, gid, dist, None, n, 1e3)
    hit = (gid >= 0) & (dist < 1.0)  # dist in units of the segment length
    assert 20 < hit.sum() < n - 20
    np.testing.assert_array_equal(T == 0, hit)


def test_dielectric_wall_attenuates_but_passes():
    world = make_world([Box([0.0, 2.0, 1.0], [2.0, 0.1, 2.0], "concrete")], n_antennas=1)
    sc = from_model(world.model)
    T = segment_transmission(
        sc, np.array([[0.0, 0.0, 1.0]]), np.array([[0.0, 4.0, 1.0]]), np.array([F_HZ])
    )
    loss_db = -20 * np.log10(abs(T[0]))
    assert 3.0 < loss_db < 30.0


def test_diffuse_scatterer_follows_bistatic_radar_equation():
    sc = from_model(make_world().model)
    s_pos = np.array([[0.0, 1.0, 0.0]])
    kw = dict(
        axial_ratio_db=0.0, gain_dbic=0.0, tag_gain_dbi=0.0, front_to_back_db=0.0, hpbw_deg=169.0
    )
    plain = Channel(sc, **kw)
    a = np.zeros((1, 3))
    R = frame_from_axes([1, 0, 0], [0, 1, 0])[None]
    t = np.array([[0.0, 2.0, 0.0]])
    u = np.array([[1.0, 0.0, 0.0]])
    f = np.array([F_HZ])
    h0 = plain.forward(a, R, t, u, f, _los_vis(1))
    out = []
    for rcs in (0.01, 0.04):
        ch = Channel(
            sc, scatterer_pos_m=s_pos, scatterer_phase_rad=np.zeros(1), scatterer_rcs_m2=rcs, **kw
        )
        out.append(ch.forward(a, R, t, u, f, _los_vis(1)) - h0)
    np.testing.assert_allclose(abs(out[1][0]) / abs(out[0][0]), 2.0, rtol=1e-9)
    # Scatterer on the axis: |h| = sqrt(G)·λ·sqrt(σ)·|t·e| / ((4π)^1.5 d1 d2).
    g = patch_gain(np.array([1.0]), 0.0, cosq_exponent(169.0), 0.0)[0]
    # Dipole ⟂ path (pattern 1), CP -> linear coupling 1/√2, d1 = d2 = 1 m, sqrt(σ) = 0.1.
    expect = np.sqrt(g) * LAM * 0.1 / np.sqrt(2) / ((4 * np.pi) ** 1.5 * 1.0 * 1.0)
    np.testing.assert_allclose(abs(out[0][0]), expect, rtol=1e-9)


def test_dense_and_grid_broad_phases_give_the_same_transmission(monkeypatch):
    # Racks of dielectric cartons and metal posts, some rotated: the dense AABB test (few
    # pairs) and the grid walk (many pairs) must find every crossed box, so the products of
    # slab transmissions agree exactly.
    rng = np.random.default_rng(3)
    boxes = []
    for i in range(40):
        c = [rng.uniform(-4, 4), rng.uniform(1, 6), rng.uniform(0.2, 2.0)]
        yaw = rng.uniform(0, np.pi) if i % 5 == 0 else 0.0
        boxes.append(Box(c, [0.2, 0.15, 0.2], "metal" if i % 7 == 0 else "cardboard",
                         name=f"b{i}", R=frame_from_axes([np.cos(yaw), np.sin(yaw), 0.0])))
    sc = from_model(make_world(boxes, n_antennas=1).model)
    n = 300
    a = np.column_stack([rng.uniform(-4, 4, n), np.zeros(n), rng.uniform(0.3, 2, n)])
    t = np.column_stack([rng.uniform(-4, 4, n), rng.uniform(1, 7, n), rng.uniform(0.1, 2, n)])
    f = np.full(n, F_HZ)
    dense = segment_transmission(sc, a, t, f)
    monkeypatch.setattr(type(sc.box_index), "DENSE_PAIRS", 0)
    grid = segment_transmission(sc, a, t, f)
    assert np.count_nonzero(dense == 0) > 10 and np.count_nonzero((dense != 0) & (dense != 1)) > 20
    np.testing.assert_array_equal(dense, grid)
