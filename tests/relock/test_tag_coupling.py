"""The calibrated CI's tag-to-tag coupling term (``relock.tag_coupling``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from relock.primitives import C0_M_S
from relock.tag_coupling import coupling_term, dipole_pair_pattern, neighbour_pairs

TAG = np.array([0.0, 1.0, 1.0])
#: neighbours on the banner plane y = 1 m, 12-25 cm from the tag
NEIGHBOURS = np.array([[0.15, 1.0, 1.0], [-0.12, 1.0, 1.08], [0.05, 1.0, 0.8],
                       [-0.2, 1.0, 0.88], [0.1, 1.0, 1.2]])


def _passes(heights: tuple[float, ...] = (0.63, 1.5), n: int = 400):
    a, bore = [], []
    for j, h in enumerate(heights):
        x = np.linspace(-1.5, 1.5, n) * (1 if j % 2 == 0 else -1)
        a.append(np.column_stack([x, 0.15 * np.sin(np.linspace(0, 2 * np.pi, n)),
                                  np.full(n, h)]))
        bore.append(np.tile([0.0, 1.0, 0.0], (n, 1)))
    return np.concatenate(a), np.concatenate(bore)


def _fit(extra: np.ndarray | None, pos: np.ndarray, bore: np.ndarray):
    """The free-space fit (noise-free reads + ``extra`` phase) of the tag: its position, and
    the centred Jacobian, bread, read tag and wavenumber of the calibration."""
    from relock import LocateConfig, SolverConfig, synth
    from relock.fit import solve_problems
    from relock.model import residuals_jacobian
    from relock.problems import prepare

    t = synth.simulate_reads(TAG[None], pos, bore, rng=np.random.default_rng(0), sigma_rad=0.0,
                             t_s=np.arange(pos.shape[0]) * 0.05)
    if extra is not None:
        t = dataclasses.replace(t, phase_rad=np.mod(t.phase_rad + extra, 2 * np.pi))
    cfg = LocateConfig(solver=SolverConfig(horizontal_side="above"))
    out = solve_problems(prepare(t, cfg).probs, cfg.solver, p_init=TAG[None])
    P = out.probs
    _, J = residuals_jacobian(out.lm.p, out.lm.c, P.pseg[P.seg], P.seg, P.pos, P.k, P.y)
    n_s = np.bincount(P.seg)
    gbar = np.stack([np.bincount(P.seg, J[:, q]) for q in range(3)], 1) / n_s[:, None]
    gt = J - gbar[P.seg]
    bread = np.linalg.inv(gt.T @ gt)[None]
    return out.lm.p[0], gt, bread, P


def test_no_neighbour_no_term_and_the_pairs_respect_radius_groups_and_use() -> None:
    """Without neighbours in the call (or radius 0, or another batch group) the term is 0;
    the pairs are every other finite estimate within the radius, both ways."""
    pos, bore = _passes(n=100)
    _, gt, bread, P = _fit(None, pos, bore)
    tag_of = np.zeros(P.pos.shape[0], np.int64)
    z = coupling_term(gt, bread, tag_of, P.pos, P.k, TAG[None], 1.0, 0.0, np.array([True]))
    np.testing.assert_array_equal(z, 0.0)
    tags = np.concatenate([TAG[None], NEIGHBOURS[:1]])
    brd = np.concatenate([bread, np.zeros((1, 3, 3))])
    on = coupling_term(gt, brd, tag_of, P.pos, P.k, tags, 1.0, 0.0, np.array([True, False]))
    assert np.all(np.linalg.eigvalsh(on[0]) >= -1e-15) and np.trace(on[0]) > 0
    for kw in ({"radius_m": 0.0}, {"group": np.array([0, 1])}):
        args = {"radius_m": 1.0, "group": None, **kw}
        np.testing.assert_array_equal(
            coupling_term(gt, brd, tag_of, P.pos, P.k, tags, args["radius_m"], 0.0,
                          np.array([True, False]), args["group"]), 0.0)
    pts = np.array([[0, 0, 0], [0.5, 0, 0], [2.0, 0, 0], [np.nan, 0, 0], [0.0, 0.9, 0]])
    t, n = neighbour_pairs(pts, 1.0, np.ones(5, bool))
    assert sorted(zip(*neighbour_pairs(pts, 1.0, np.ones(5, bool), max_neighbours=1))) == \
        [(0, 1), (1, 0), (4, 0)]
    assert sorted(zip(t.tolist(), n.tolist())) == [(0, 1), (0, 4), (1, 0), (4, 0)]
    t, n = neighbour_pairs(pts, 1.0, np.array([False, True, True, True, True]))
    assert sorted(zip(t.tolist(), n.tolist())) == [(1, 0), (4, 0)]
    np.testing.assert_allclose(dipole_pair_pattern(np.array([0.0, 1.0, -1.0, 0.5])),
                               [1.0, 0.0, 0.0, np.cos(np.pi / 4) ** 2 / 0.75])


def test_calibrated_covariance_adds_the_term_between_estimates_of_one_call() -> None:
    """Two tags 15 cm apart, each read from two antenna heights: with ``coupling_radius_m``
    the flat calibrated covariance of each grows by exactly ``coupling_term`` with the other
    estimate as its neighbour (1 m, the default); off it is the covariance without it, and
    a batch group of its own per tag removes it."""
    from relock.calibration import calibrated_position_covariance
    from relock.config import CalibrationConfig, LocateError

    pos, _ = _passes(n=150)
    tags = np.array([TAG, TAG + np.array([0.15, 0.0, 0.0])])
    k = np.full(pos.shape[0], 4 * np.pi * 866.9e6 / C0_M_S)
    rng = np.random.default_rng(3)
    g, r, seg, ap, tag_of = [], [], [], [], []
    for t in range(2):
        d = tags[t] - pos
        g.append(k[:, None] * d / np.linalg.norm(d, axis=1)[:, None])
        r.append(rng.normal(0.0, 0.05, pos.shape[0]))
        seg.append(2 * t + (pos[:, 2] > 1.0))
        ap.append(pos)
        tag_of.append(np.full(pos.shape[0], t))
    J, res, sg, A, to = (np.concatenate(v) for v in (g, r, seg, ap, tag_of))
    o = np.lexsort((np.arange(sg.size), sg))
    J, res, sg, A, to = J[o], res[o], sg[o], A[o], to[o]
    args = (J, res, sg, np.array([0, 0, 1, 1]), np.array([0.0025, 0.0025]))
    kw = {"antenna_pos_m": A, "tag_pos_m": tags, "floor_z_m": None, "polarisation": "off",
          "k_rad_m": k[:1].repeat(sg.size)}
    off = calibrated_position_covariance(*args, **kw, coupling_radius_m=0.0)
    on = calibrated_position_covariance(*args, **kw)
    sep = calibrated_position_covariance(*args, **kw, group=np.array([0, 1]))
    gt = J - (np.stack([np.bincount(sg, J[:, q]) for q in range(3)], 1)
              / np.bincount(sg)[:, None])[sg]
    bread = np.stack([np.linalg.inv(gt[to == t].T @ gt[to == t]) for t in range(2)])
    term = coupling_term(gt, bread, to, A, kw["k_rad_m"], tags, 1.0, 0.0, np.ones(2, bool))
    assert np.all(np.trace(term, axis1=1, axis2=2) > 0)
    np.testing.assert_allclose(on - off, term, rtol=1e-6, atol=1e-12)
    np.testing.assert_array_equal(sep, off)
    assert CalibrationConfig().coupling_radius_m == 1.0
    for bad in ({"coupling_radius_m": -1.0}, {"coupling_neighbours": 0},
                {"coupling_gain_dbi": float("nan")}):
        with pytest.raises(LocateError, match="coupling"):
            CalibrationConfig(**bad)


def _dipole(u: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Half-wave dipole (0 dBi) of axis u (3,) seen along unit directions k (M, 3): its part
    across k times cos(pi c / 2) / (1 - c^2), c = u . k (M, 3)."""
    c = k @ u
    return (u[None] - c[:, None] * k) * (np.cos(0.5 * np.pi * c) / (1.0 - c * c))[:, None]


def _cp_field(k: np.ndarray) -> np.ndarray:
    """Unit circularly polarised field (M, 3) of a patch whose boresight is +y, reference
    axis +x, toward unit directions k (M, 3), projected across k."""
    p = np.array([1.0, 0.0, 0.0]) - 1j * np.array([0.0, 0.0, 1.0])
    pt = p[None] - (k @ p)[:, None] * k
    return pt / np.linalg.norm(pt, axis=1, keepdims=True)


def _simulator_like_phase(pos: np.ndarray, lam: float, nbrs: np.ndarray, u_tag: np.ndarray,
                          u_nb: np.ndarray) -> np.ndarray:
    """Round-trip phase change (M,) [rad] of the tag's reads (reader phase = -arg h^2):
    each neighbour (N, 3) of axis u_nb (N, 3) receives the patch's circular field and
    re-radiates it into the tag of axis u_tag as a matched minimum-scattering dipole; no
    phase is assumed, the pair's phase follows from the two axes' angles."""
    k0 = TAG - pos
    d0 = np.linalg.norm(k0, axis=1)
    k0 = k0 / d0[:, None]
    h0 = np.einsum("mi,mi->m", _dipole(u_tag, k0), _cp_field(k0)) / d0 \
        * np.exp(-2j * np.pi * d0 / lam)
    hc = np.zeros(pos.shape[0], complex)
    for nb, un in zip(nbrs, u_nb):
        k1 = nb - pos
        d1 = np.linalg.norm(k1, axis=1)
        k1 = k1 / d1[:, None]
        d2 = np.linalg.norm(TAG - nb)
        k2 = np.broadcast_to((TAG - nb) / d2, pos.shape)
        pair = np.einsum("mi,mi->m", _dipole(u_tag, k2), _dipole(un, k2))
        hc += (np.einsum("mi,mi->m", _dipole(un, k1), _cp_field(k1)) * pair * lam
               / (4 * np.pi * max(d2, lam / (2 * np.pi)) * d1)
               * np.exp(-2j * np.pi * (d1 + d2) / lam))
    return -2.0 * np.angle(1.0 + hc / h0)


@pytest.mark.slow
def test_term_matches_the_shift_of_a_banner_whose_labels_sit_at_random_angles() -> None:
    """A banner grid (10.5 cm x 21 cm, the lab banners') around the read tag, every label's
    dipole at its own uniform angle in the sheet, the coupling computed as the simulator
    does (circular patch field, both dipoles' patterns and their misalignment, no assumed
    phase): the second moment of the noise-free fit's moves over 192 drawings of the angles
    is the term's (trace within 30 %; each axis within a factor 3: the term gives the
    along-pass x twice the simulator's). A term that takes every label's axis parallel
    (E P^2 instead of (E P)^2 of the dipoles' pattern: 1.6 times larger) fails."""
    pos, bore = _passes()
    lam = C0_M_S / 866.9e6
    p0, gt, bread, P = _fit(None, pos, bore)
    gx, gz = np.meshgrid(np.arange(-2, 3) * 0.105, np.arange(-2, 3) * 0.21)
    nbrs = TAG + np.column_stack([gx.ravel(), np.zeros(gx.size), gz.ravel()])
    nbrs = nbrs[np.linalg.norm(nbrs - TAG, axis=1) > 1e-9]                       # (24, 3)
    rng = np.random.default_rng(11)
    shifts = []
    for _ in range(192):
        al = rng.uniform(0.0, np.pi, nbrs.shape[0] + 1)
        u = np.column_stack([np.cos(al), np.zeros(al.size), np.sin(al)])
        shifts.append(_fit(_simulator_like_phase(pos, lam, nbrs, u[0], u[1:]), pos, bore)[0]
                      - p0)
    b = np.array(shifts)
    mc = b.T @ b / b.shape[0]
    assert np.sqrt(np.trace(mc)) > 0.01                     # a cm-scale effect
    tags = np.concatenate([TAG[None], nbrs])
    use = np.array([True] + [False] * nbrs.shape[0])
    brd = np.concatenate([bread, np.zeros((nbrs.shape[0], 3, 3))])
    term = coupling_term(gt, brd, np.zeros(P.pos.shape[0], np.int64), P.pos, P.k, tags, 1.0,
                         0.0, use)[0]
    assert 0.7 <= np.trace(term) / np.trace(mc) <= 1.3, (np.diag(term), np.diag(mc))
    assert np.all((np.diag(term) >= np.diag(mc) / 3) & (np.diag(term) <= 3 * np.diag(mc)))
