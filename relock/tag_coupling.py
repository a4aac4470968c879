"""The shift an unmodelled tag-to-tag coupling causes: a prior term of the calibrated CI.

On a banner of tags a few centimetres apart every neighbour n of the read tag t re-radiates
the field it receives. A matched tag is a minimum-scattering antenna (Nikitin & Rao, IEEE
AP Magazine 48(6), 2006): the field that reaches t by way of n is the direct one times

    rho = G / (4 pi d) * lambda * (a_perp . b_perp) g(a . s) g(b . s),
    times exp(-j kappa Delta + j psi),

d = |t - n| (floored at lambda / 2 pi, the reactive near field), G the tags' gain, a and
b the two tags' dipole axes, a_perp their parts across s = (t - n) / d, g(c) = cos(pi c /
2) / (1 - c^2) (a half-wave dipole's field pattern over sin theta), kappa = 2 pi / lambda,
Delta = |n - A| + d - |t - A| the excess path from the antenna A (the amplitude also
scaled by |t - A| / |n - A|) and psi the pair's constant phase. The read phase, a round
trip, changes by 2 Im(rho exp(...)): smooth along a pass (Delta turns slowly with the
viewing direction), different for each antenna height, and shared by every antenna that
reads the tag through the same neighbour.

The estimator knows the neighbours only as the other estimates of its call (centimetres to
decimetres off), which fixes kappa Delta's variation along the pass, and nothing of the
axes. A banner's labels sit at any angle in their sheet, each its own: a and b are taken
independent and uniform in the plane across the tag's mean arrival direction (the
polarisation term's "tag_plane" prior, ``independent_axes_pattern``), and psi, which for
circularly polarised antennas carries the angle between a and b, uniform and independent
per neighbour. (Parallel axes would give the mean of the squared pattern instead of the
square of its mean: 1.6 times the variance, and one psi for all.) The part of the phase
that looks like a position change moves the estimate by -B J^T dphi; with c_n = sum_i J~_i
rho_i exp(-j kappa_i Delta_in) (J~ the Jacobian centred per segment: the offsets absorb a
constant) its second moment is

    B (sum_n 2 Re(c_n c_n^H)) B,

with rho^2 averaged over the axes' prior. It vanishes with no neighbour in the call.
Checked against the simulator's coupling (``sim.radio.channel.TagCoupling``: the
patch's circular field, both dipoles, no assumed phase) on a banner grid with random
angles: trace within 30 % (``tests/relock/test_tag_coupling.py``).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

#: pairs (read, neighbour) handled at once (memory: ~30 floats each)
_CHUNK = 1 << 20


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.sqrt(np.einsum("...i,...i->...", v, v))
    return v / np.where(n > 0, n, 1.0)[..., None]


def dipole_pair_pattern(c: np.ndarray) -> np.ndarray:
    """Power pattern P (n,) of two parallel half-wave dipoles coupled along a direction at
    cosine c (n,) from their axis: cos^2(pi c / 2) / (1 - c^2), 1 broadside, 0 end-on."""
    c = np.clip(np.asarray(c, dtype=np.float64), -1.0, 1.0)
    s2 = 1.0 - c * c
    with np.errstate(invalid="ignore", divide="ignore"):
        p = np.cos(0.5 * np.pi * c) ** 2 / s2
    return np.where(s2 > 1e-12, p, 0.0)


def independent_axes_pattern(t1: np.ndarray, t2: np.ndarray, n1: np.ndarray, n2: np.ndarray,
                             s_hat: np.ndarray, n_axes: int = 12) -> np.ndarray:
    """Mean (P,) over the read tag's axis a uniform on the half-turn of the plane (t1, t2)
    and, independently, the neighbour's axis b on the plane (n1, n2) (all (P, 3) unit, b
    and a each ``n_axes`` angles) of the squared coupling of two half-wave dipoles along
    s_hat (P, 3): (a_perp . b_perp)^2 g(a . s)^2 g(b . s)^2, a_perp the axis's part across
    s and g(c) = cos(pi c / 2) / (1 - c^2) (the field pattern over sin theta). Parallel
    axes in a plane that holds s give ``dipole_pair_pattern(a . s)`` before the mean."""
    ang = (np.arange(n_axes) + 0.5) * np.pi / n_axes
    ca, sa = np.cos(ang), np.sin(ang)
    a = ca[None, :, None] * t1[:, None] + sa[None, :, None] * t2[:, None]    # (P, K, 3)
    b = ca[None, :, None] * n1[:, None] + sa[None, :, None] * n2[:, None]
    cs_a = np.einsum("pki,pi->pk", a, s_hat)
    cs_b = np.einsum("pki,pi->pk", b, s_hat)

    def g(c: np.ndarray) -> np.ndarray:
        s2 = 1.0 - c * c
        with np.errstate(invalid="ignore", divide="ignore"):
            v = np.cos(0.5 * np.pi * c) / s2
        return np.where(s2 > 1e-12, v, 0.0)

    cross = np.einsum("pki,pli->pkl", a, b) - cs_a[:, :, None] * cs_b[:, None, :]
    w = cross * g(cs_a)[:, :, None] * g(cs_b)[:, None, :]
    return np.mean(w * w, axis=(1, 2))


def neighbour_pairs(tag_pos_m: np.ndarray, radius_m: float, use: np.ndarray,
                    group: np.ndarray | None = None, max_neighbours: int = 64
                    ) -> tuple[np.ndarray, np.ndarray]:
    """(tag (P,), neighbour (P,)) index pairs, sorted: for each tag in ``use`` (T,) bool
    with a finite estimate, the ``max_neighbours`` nearest other finite estimates within
    ``radius_m`` [m] of the same ``group`` (T,) int (None: one group)."""
    tp = np.asarray(tag_pos_m, dtype=np.float64)
    none = (np.zeros(0, np.int64), np.zeros(0, np.int64))
    fin = np.all(np.isfinite(tp), axis=1)
    grp = np.zeros(tp.shape[0], np.int64) if group is None else np.asarray(group, np.int64)
    ts, ns = [], []
    for gv in np.unique(grp[fin]):
        idx = np.flatnonzero(fin & (grp == gv))
        mine = idx[use[idx]]
        if idx.size < 2 or mine.size == 0 or radius_m <= 0:
            continue
        k = min(max_neighbours + 1, idx.size)
        d, j = cKDTree(tp[idx]).query(tp[mine], k=k, distance_upper_bound=radius_m)
        d, j = d.reshape(mine.size, k), j.reshape(mine.size, k)
        ok = np.isfinite(d) & (j < idx.size)
        t = np.repeat(mine, k).reshape(mine.size, k)[ok]
        n = idx[np.where(ok, j, 0)][ok]
        keep = np.linalg.norm(tp[t] - tp[n], axis=1) > 1e-6      # itself (or a duplicate)
        ts.append(t[keep])
        ns.append(n[keep])
    if not ts:
        return none
    t, n = np.concatenate(ts), np.concatenate(ns)
    o = np.lexsort((n, t))
    return t[o].astype(np.int64), n[o].astype(np.int64)


def coupling_term(gt: np.ndarray, bread: np.ndarray, tag_of: np.ndarray, pos: np.ndarray,
                  k_rad_m: np.ndarray, tag_pos_m: np.ndarray, radius_m: float,
                  gain_dbi: float, use: np.ndarray, group: np.ndarray | None = None,
                  max_neighbours: int = 64, n_axes: int = 12) -> np.ndarray:
    """Second moment (T, 3, 3) [m^2] of the estimate's shift from tag-to-tag coupling (the
    module's docstring). gt (M, 3) the Jacobian centred per segment [rad/m], bread (T, 3, 3)
    (J^T J)^-1, tag_of (M,) tag of each read, pos (M, 3) antenna positions [m], k_rad_m
    (M,) the round-trip wavenumber 4 pi / lambda, tag_pos_m (T, 3) the estimates of the
    call (the neighbours: the ``max_neighbours`` nearest within ``radius_m``), ``use`` (T,)
    the tags that get the term, ``group`` (T,) batch group (neighbours only within one),
    ``n_axes`` axes of the prior."""
    T = bread.shape[0]
    out = np.zeros((T, 3, 3))
    tp = np.asarray(tag_pos_m, dtype=np.float64)
    pt, pn = neighbour_pairs(tp, radius_m, use, group, max_neighbours)
    if pt.size == 0 or gt.shape[0] == 0:
        return out
    g_lin = 10.0 ** (gain_dbi / 10.0)
    # the prior's axes: a half-turn in the plane across each tag's mean arrival direction
    arr = _unit(np.nan_to_num(tp)[tag_of] - pos)                                 # (M, 3)
    nrm = _unit(np.stack([np.bincount(tag_of, arr[:, c], T) for c in range(3)], 1))
    ref = np.where((np.abs(nrm[:, 2]) < 0.9)[:, None], np.array([0.0, 0.0, 1.0]),
                   np.array([1.0, 0.0, 0.0]))
    e1 = _unit(np.cross(nrm, ref))
    e2 = np.cross(nrm, e1)
    s_vec = tp[pt] - tp[pn]                                                       # (P, 3)
    dist = np.linalg.norm(s_vec, axis=1)
    s_hat = s_vec / dist[:, None]
    # both axes on the read tag's plane (the neighbour is seen from about the same side),
    # each at its own angle: a banner's labels are stuck at any angle
    amp_p = g_lin / (4.0 * np.pi) * np.sqrt(independent_axes_pattern(
        e1[pt], e2[pt], e1[pt], e2[pt], s_hat, n_axes))            # (P,) rho / lambda * d
    # reads grouped by tag: each pair takes every read of its tag
    order = np.argsort(tag_of, kind="stable")
    n_t = np.bincount(tag_of, minlength=T)
    start = np.concatenate([[0], np.cumsum(n_t)[:-1]])
    cnt = n_t[pt]
    P = pt.size
    meat = np.zeros((P, 3, 3))
    first = 0
    while first < P:
        # pairs [first, last) with at most _CHUNK (read, pair) entries (at least one pair)
        cum = np.cumsum(cnt[first:])
        last = first + max(int(np.searchsorted(cum, _CHUNK, side="right")), 1)
        sl = np.arange(first, last)
        rep = np.repeat(sl, cnt[sl])
        within = np.arange(rep.size) - np.repeat(np.cumsum(cnt[sl]) - cnt[sl], cnt[sl])
        i = order[start[pt[rep]] + within]                                     # reads
        k = k_rad_m[i]
        lam = 4.0 * np.pi / k
        d0 = np.linalg.norm(tp[pt[rep]] - pos[i], axis=1)                 # antenna -> tag
        d1 = np.linalg.norm(tp[pn[rep]] - pos[i], axis=1)           # antenna -> neighbour
        delta = d1 + dist[rep] - d0                                              # excess path
        rho = amp_p[rep] * lam / np.maximum(dist[rep], lam / (2.0 * np.pi)) * d0 / d1
        ph = 0.5 * k * delta
        w_re, w_im = rho * np.cos(ph), -rho * np.sin(ph)
        loc = rep - first
        n_loc = last - first
        cre = np.stack([np.bincount(loc, gt[i, q] * w_re, n_loc) for q in range(3)], 1)
        cim = np.stack([np.bincount(loc, gt[i, q] * w_im, n_loc) for q in range(3)], 1)
        meat[sl] = 2.0 * (cre[:, :, None] * cre[:, None, :] + cim[:, :, None] * cim[:, None, :])
        first = last
    m_t = np.zeros((T, 9))
    np.add.at(m_t, pt, meat.reshape(P, 9))
    m = m_t.reshape(T, 3, 3)
    out = np.einsum("tpa,tab,tbq->tpq", bread, m, bread)
    return np.nan_to_num(0.5 * (out + np.swapaxes(out, 1, 2)))
