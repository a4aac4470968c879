"""Ray channel between reader antennas and tags: LOS + first-order specular reflections.

Vectorised over links (antenna pose, tag) and over reflection paths. The forward (reader →
tag) channel of one link is the coherent sum over paths

    h_f = Σ_i sqrt(G_a(k_i)) · [t(k_i') · D_i · e_a(k_i)] · λ/(4π L_i) · e^{-j 2π L_i/λ} · T_i

with e_a the patch's unit complex polarisation toward the departure direction, t the tag's
effective dipole vector along the arrival direction, D_i the identity (LOS) or the TE/TM
reflection dyad of a face (image method; the reflection point must lie inside the finite
face), L_i the unfolded path length and T_i the transmission of the path's legs through
occluders (0 if blocked). The link is reciprocal, so the round trip is h_f².
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from relock.primitives import C0_M_S
from sim.radio.antenna import cosq_exponent, dipole_vector, patch_gain, patch_polarisation
from sim.radio.materials import slab_reflection
from sim.radio.scene import RadioScene, eps_table, segment_transmission

_add = np.add.reduce  # ndarray.sum's reduction without its Python wrapper


class ChannelError(ValueError):
    """Bad input to the channel model."""


@dataclass(frozen=True)
class Visibility:
    """Paths open for a set of links at one instant (blocking sampled, geometry not frozen).

    los_T: (N,) complex LOS transmission; row/face/leg_T: (P,) reflection paths: the link
    index, the face index and the product of both legs' transmissions.
    """

    los_T: np.ndarray
    row: np.ndarray
    face: np.ndarray
    leg_T: np.ndarray


#: Diffuse scatterers of N links: (positions (J, 3) [m], phases (J,) [rad], first (N,),
#: count (N,)): link i's are rows first[i] .. first[i] + count[i] - 1 (`Channel.forward`)
ScattererSets = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


class TagLegTable:
    """The scatterer-to-tag legs of links, kept across `Channel.forward` calls: a tag's
    legs depend only on its position, its dipole axis and its scatterers, which stay where
    they are while its reader does. Tags are (row, tag) of a batch of `rows` readers of at
    most `tags` tags each; a tag's legs take as many rows of `legs` as it has scatterers,
    filled by `sim.radio.kernels.diffuse_terms` on its first link (the values it would
    compute without the table, so the channel is the same bit for bit).

    Bounded: at most `max_pairs` (tag, scatterer) legs of 64 bytes. When they run out the
    kernel computes the rest without the table and `full` says so; `reset` then forgets
    every tag (they are filled again as they come). A row whose reader changes is
    `forget`-ten (its old rows stay unused until the next reset).
    """

    def __init__(self, rows: int, tags: int, max_pairs: int) -> None:
        #: (rows, tags) each tag's first row in `legs`, -1: none yet
        self.slot = np.full((rows, tags), -1, np.int64)
        #: (max_pairs, 8): d2 [m], 1/d2, k2 (3), u·k2, cos(π/2 u·k2), sin² (`diffuse_terms`)
        self.legs = np.empty((max_pairs, 8))
        #: [rows of `legs` in use, 1 if a tag found no room]
        self.state = np.zeros(2, np.int64)
        self.n_resets = 0

    @property
    def full(self) -> bool:
        return bool(self.state[1])

    def forget(self, row: int) -> None:
        self.slot[row] = -1

    def reset(self) -> None:
        self.slot[:] = -1
        self.state[:] = 0
        self.n_resets += 1


#: Tag populations that couple into N links (`TagCoupling`), stacked: (positions (M, 3) [m],
#: unit dipole axes (M, 3), neighbour lists in CSR form: start (M + 1,) and neighbours (P,)
#: (indices into the M), each link's own tag among the M (N,), -1: none) (`Channel.forward`)
CouplerSets = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]

#: a `TagLegTable` and the (row, tag) of each of N links (N,) int64 each (`Channel.forward`)
TagLegs = tuple[TagLegTable, np.ndarray, np.ndarray]
_NO_LEGS = (np.zeros((0, 0), np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64),
            np.zeros((0, 8)), np.zeros(2, np.int64))


@dataclass(frozen=True)
class Reflection:
    """Image-method geometry of (link, face) pairs, all (P, ...) arrays."""

    point: np.ndarray  # (P, 3) reflection point [m]
    valid: np.ndarray  # (P,) both ends in front of the face and point inside it
    length_m: np.ndarray  # (P,) unfolded path length
    k_dep: np.ndarray  # (P, 3) unit direction antenna → point
    k_arr: np.ndarray  # (P, 3) unit direction point → tag


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (P, 3) arrays (numpy.cross's arithmetic, less overhead)."""
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=1)


def _unit(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = np.sqrt(_add(v * v, axis=-1, keepdims=True))
    return v / np.maximum(n, 1e-12), n[..., 0]


def reflect_geometry(
    scene: RadioScene, face: np.ndarray, a_pos: np.ndarray, t_pos: np.ndarray, clearance_m: float
) -> Reflection:
    """Specular reflection of links a_pos → t_pos (P, 3) off faces `face` (P,), image method."""
    c = scene.face_center[face]
    n = scene.face_normal[face]
    dA = _add((a_pos - c) * n, axis=1)
    dT = _add((t_pos - c) * n, axis=1)
    image = a_pos - 2.0 * dA[:, None] * n
    s = dA / np.where(dA + dT > 0, dA + dT, 1.0)
    point = image + s[:, None] * (t_pos - image)
    rel = point - c
    half = scene.face_half[face]
    inside = (np.abs(_add(rel * scene.face_u[face], axis=1)) <= half[:, 0]) & (
        np.abs(_add(rel * scene.face_v[face], axis=1)) <= half[:, 1]
    )
    valid = (dA > clearance_m) & (dT > clearance_m) & inside
    k_dep, _ = _unit(point - a_pos)
    k_arr, _ = _unit(t_pos - point)
    d = t_pos - image
    length = np.sqrt(_add(d * d, axis=1))
    return Reflection(point, valid, length, k_dep, k_arr)


def reflection_dyad_apply(
    scene: RadioScene,
    face: np.ndarray,
    k_in: np.ndarray,
    k_out: np.ndarray,
    e: np.ndarray,
    freq_hz: np.ndarray,
) -> np.ndarray:
    """Field vector after reflecting complex field `e` (P, 3) travelling along k_in into k_out.

    D·e = R_s (ŝ·e) ŝ + R_p (p̂_in·e) p̂_out with ŝ = k_in × n̂ (normalised), p̂ = ŝ × k̂;
    R_s, R_p the slab (or half-space) coefficients of the face's material.
    """
    n = scene.face_normal[face]
    s_vec = _cross(k_in, n)
    s_norm = np.sqrt(_add(s_vec * s_vec, axis=1, keepdims=True))
    s_vec = np.where(s_norm > 1e-9, s_vec / np.maximum(s_norm, 1e-12), scene.face_u[face])
    p_in = _cross(s_vec, k_in)
    p_out = _cross(s_vec, k_out)
    cos_i = np.minimum(np.maximum(-_add(k_in * n, axis=1), 1e-9), 1.0)  # np.clip's values
    mat = scene.face_material[face]
    freq_hz = np.asarray(freq_hz, dtype=float)
    if freq_hz.size and bool((freq_hz == freq_hz[0]).all()):   # one carrier: one table row
        eps = eps_table(scene, freq_hz[:1])[0][mat]
    else:
        f_u, f_inv = np.unique(freq_hz, return_inverse=True)
        eps = eps_table(scene, f_u)[f_inv.reshape(-1), mat]
    R_s, R_p = slab_reflection(eps, cos_i, scene.face_thickness[face], freq_hz)
    a_s = _add(s_vec * e, axis=1)
    a_p = _add(p_in * e, axis=1)
    return (R_s * a_s)[:, None] * s_vec + (R_p * a_p)[:, None] * p_out


class TagCoupling:
    """Tag-to-tag coupling on dense tag populations: every other tag within `radius_m` of a
    link's tag re-radiates the field it receives (a matched tag is a minimum-scattering
    antenna, σ = λ²G²/4π: Nikitin & Rao, "Theory and measurement of backscattering from
    RFID tags", IEEE AP Magazine 48(6), 2006), so the tag sees the sum of the direct field and
    its neighbours' (`Channel._coupled`). A neighbour 10 cm away adds up to G·λ/(4π·0.1 m)
    ≈ 0.28 of the direct amplitude (0 dBi, 866 MHz); its path difference changes slowly with
    the viewing angle, so the phase error is smooth along a pass.

    pos_m / axis: (M, 3) every tag's position and unit dipole axis (a link's tag is found
    among them by position); radius 0: off.
    """

    #: Neighbour distances are floored at this fraction of λ (the reactive near field, λ/2π,
    #: where the far-field product no longer holds; banner tags are ≥ 5 cm apart).
    min_d_frac = 1.0 / (2.0 * np.pi)
    #: At most this many nearest neighbours per tag (within `radius_m`). A banner (50 tags,
    #: two back to back: 100) keeps all of them; a shelf at 400 tags/m² would pair every
    #: link with ~1,250 tags within 1 m (gigabytes per reader step), and the far ones add
    #: least (amplitude ∝ 1/d).
    max_neighbours = 128

    def __init__(self, pos_m: np.ndarray | None, axis: np.ndarray | None, radius_m: float,
                 gain_dbi: float) -> None:
        self.radius_m = float(radius_m)
        self.pos_m = np.zeros((0, 3)) if pos_m is None else np.asarray(pos_m, float)
        self.axis = np.zeros((0, 3)) if axis is None else np.asarray(axis, float)
        self.gain = 10.0 ** (gain_dbi / 10.0)
        self.active = self.radius_m > 0 and self.pos_m.shape[0] > 1
        self._tree: cKDTree | None = None
        self.start = np.zeros(1, dtype=np.int64)
        self.nbr = np.zeros(0, dtype=np.int64)
        #: (M,) Σ_j G·λ/(4π d_j) with λ of 800 MHz (longer than any UHF RFID carrier's) and
        #: d_j floored as in `Channel._coupled` at 1 GHz: bounds |h_coupled| / |h_LOS bound|
        #: times d/(d − radius) (`sim.radio.reader.Reader._los_floor`)
        self.bound = np.zeros(self.pos_m.shape[0])
        if not self.active:
            return
        self._tree = cKDTree(self.pos_m)
        lists = self._tree.query_ball_point(self.pos_m, self.radius_m)
        nbr, start = [], [0]
        lam_min, lam_max = C0_M_S / 1e9, C0_M_S / 0.8e9
        for i, js in enumerate(lists):
            js = np.asarray([j for j in js if j != i
                             and np.linalg.norm(self.pos_m[j] - self.pos_m[i]) > 1e-4], int)
            if js.size > self.max_neighbours:
                dj = np.linalg.norm(self.pos_m[js] - self.pos_m[i], axis=1)
                js = np.sort(js[np.argsort(dj, kind="stable")[:self.max_neighbours]])
            nbr.append(js)
            start.append(start[-1] + js.size)
            if js.size:
                d = np.maximum(np.linalg.norm(self.pos_m[js] - self.pos_m[i], axis=1),
                               self.min_d_frac * lam_min)
                self.bound[i] = float(np.sum(self.gain * lam_max / (4 * np.pi * d)))
        self.nbr = np.concatenate(nbr) if nbr else np.zeros(0, np.int64)
        self.start = np.asarray(start, np.int64)
        self.active = self.nbr.size > 0

    def table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(positions (M, 3) [m], axes (M, 3), start (M + 1,), neighbours (P,)): the
        neighbour lists in CSR form (`CouplerSets` without the links' tags); every list
        empty when off."""
        M = self.pos_m.shape[0]
        start = self.start if self.start.shape[0] == M + 1 else np.zeros(M + 1, np.int64)
        return self.pos_m, self.axis, start, self.nbr

    def index(self, t_pos: np.ndarray) -> np.ndarray:
        """Index (N,) of the tag at each position (-1: not a tag of the population)."""
        if self._tree is None or t_pos.shape[0] == 0:
            return np.full(t_pos.shape[0], -1)
        d, i = self._tree.query(t_pos)
        return np.where(d < 1e-6, i, -1)

    def pairs(self, t_pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(link row (P,), neighbour index (P,)) of every link's neighbours."""
        i = self.index(t_pos)
        ok = np.flatnonzero(i >= 0)
        n = self.start[i[ok] + 1] - self.start[i[ok]]
        row = np.repeat(ok, n)
        first = np.repeat(self.start[i[ok]], n)
        within = np.arange(row.size) - np.repeat(np.cumsum(n) - n, n)
        return row, self.nbr[first + within]


class Channel:
    """Forward channel of reader-antenna/tag links in a `RadioScene`.

    Parameters are plain numbers (unpacked from the reader config by the caller).
    """

    #: the compiled diffuse term's phase sines and cosines: by its SIMD polynomial pass
    #: (True) or libm's (False; the kernel before it, kept for comparisons: the values
    #: agree within 2.3e-16 per term, `sim.radio.kernels.diffuse_terms`)
    poly_trig: bool = True

    def __init__(
        self,
        scene: RadioScene,
        *,
        gain_dbic: float = 6.0,  # the scenario reader default (scenarios.reader)
        hpbw_deg: float = 70.0,
        front_to_back_db: float = 20.0,
        handedness: str = "rhcp",
        axial_ratio_db: float = 0.0,
        tag_gain_dbi: float = 2.15,
        reflections: bool = True,
        min_reflector_area_m2: float = 0.04,
        max_reflectors: int = 64,
        max_reflections_per_tag: int = 1000,
        shadow_db: float = np.inf,
        clearance_m: float = 0.02,
        scatterer_pos_m: np.ndarray | None = None,
        scatterer_phase_rad: np.ndarray | None = None,
        scatterer_rcs_m2: float = 0.05,
        compiled: bool = False,
        phase_astigmatism_m: float = 0.0,
        coupler_pos_m: np.ndarray | None = None,
        coupler_axis: np.ndarray | None = None,
        coupling_radius_m: float = 0.0,
    ) -> None:
        self.scene = scene
        self.coupling = TagCoupling(coupler_pos_m, coupler_axis, coupling_radius_m,
                                    tag_gain_dbi)
        #: segment transmissions by the compiled walk (`sim.radio.kernels.segment_hits`)
        self.compiled = compiled
        self.phase_astigmatism_m = phase_astigmatism_m
        self.scatterer_pos_m = (
            np.zeros((0, 3)) if scatterer_pos_m is None else np.asarray(scatterer_pos_m, float)
        )
        self.scatterer_phase_rad = (
            np.zeros(self.scatterer_pos_m.shape[0])
            if scatterer_phase_rad is None
            else np.asarray(scatterer_phase_rad, float)
        )
        self.scatterer_rcs_m2 = scatterer_rcs_m2
        self.gain_dbic = gain_dbic
        self.q = cosq_exponent(hpbw_deg)
        self.front_to_back_db = front_to_back_db
        self.handedness = handedness
        self.axial_ratio_db = axial_ratio_db
        self.tag_gain_dbi = tag_gain_dbi
        self.reflections = reflections
        self.min_area = min_reflector_area_m2
        self.max_reflectors = max_reflectors
        self.max_reflections_per_tag = max_reflections_per_tag
        self.shadow_db = shadow_db
        self.clearance_m = clearance_m
        self._face_ok = scene.face_area_m2 >= min_reflector_area_m2
        self._face_big = np.flatnonzero(self._face_ok)

    # -- blocking / candidate paths at one instant -------------------------------------
    def candidate_faces(self, a_pos: np.ndarray) -> np.ndarray:
        """Faces facing the antenna at `a_pos` (3,), by solid angle, at most max_reflectors."""
        sc = self.scene
        if not self.reflections or sc.face_center.shape[0] == 0:
            return np.zeros(0, dtype=int)
        big = self._face_big  # faces large enough to reflect (most of a warehouse's are not)
        rel_b = a_pos[None, :] - sc.face_center[big]
        height_b = (rel_b * sc.face_normal[big]).sum(axis=1)
        front = height_b > self.clearance_m
        idx = big[front]
        if idx.size <= self.max_reflectors:
            return idx
        r, height = rel_b[front], height_b[front]
        cu = np.clip(
            (r * sc.face_u[idx]).sum(axis=1), -sc.face_half[idx, 0], sc.face_half[idx, 0]
        )
        cv = np.clip(
            (r * sc.face_v[idx]).sum(axis=1), -sc.face_half[idx, 1], sc.face_half[idx, 1]
        )
        closest = sc.face_center[idx] + cu[:, None] * sc.face_u[idx] + cv[:, None] * sc.face_v[idx]
        dist2 = np.maximum(((a_pos - closest) ** 2).sum(axis=1), 1e-6)
        area = np.minimum(sc.face_area_m2[idx], 1e6)
        score = area * height / np.sqrt(dist2) / dist2
        top = np.argsort(-score, kind="stable")[: self.max_reflectors]
        return np.sort(idx[top])

    def visibility(self, a_pos: np.ndarray, t_pos: np.ndarray, freq_hz: float,
                   los_min_T: np.ndarray | None = None) -> Visibility:
        """Open paths from one antenna position (3,) to tags (K, 3) at `freq_hz`.

        los_min_T (K,), with the compiled walk: a LOS whose transmission is proven below it
        is closed (0) without walking the rest of it; the caller chooses it so that such a
        tag could not be powered (`sim.radio.reader.Reader._paths`).
        """
        a_pos = np.asarray(a_pos, dtype=float).reshape(3)
        t_pos = np.asarray(t_pos, dtype=float).reshape(-1, 3)
        K = t_pos.shape[0]
        a_rep = np.broadcast_to(a_pos, (K, 3))
        freqs = np.full(K, freq_hz)
        los_T = segment_transmission(self.scene, a_rep, t_pos, freqs, self.clearance_m,
                                     compiled=self.compiled,
                                     min_T=los_min_T if self.compiled else None)
        faces = self.candidate_faces(a_pos)
        rows = np.zeros(0, dtype=int)
        fidx = np.zeros(0, dtype=int)
        # Tags deep in an occluder's shadow get no specular paths either.
        lit = np.nonzero(np.abs(los_T) >= 10.0 ** (-self.shadow_db / 20.0))[0]
        if faces.size and lit.size:
            rr, ff = np.meshgrid(lit, faces, indexing="ij")
            rr, ff = rr.ravel(), ff.ravel()
            geo = reflect_geometry(self.scene, ff, a_rep[rr], t_pos[rr], self.clearance_m)
            keep = np.nonzero(geo.valid)[0]
            if keep.size:
                # At most max_reflections_per_tag per tag, shortest unfolded paths first.
                order = keep[np.lexsort((geo.length_m[keep], rr[keep]))]
                r_o = rr[order]
                first = np.searchsorted(r_o, r_o, side="left")
                keep = order[np.arange(order.size) - first < self.max_reflections_per_tag]
                keep = np.sort(keep)
            rows, fidx, pts = rr[keep], ff[keep], geo.point[keep]
        else:
            pts = np.zeros((0, 3))
        P = rows.size
        if P == 0:
            return Visibility(los_T, rows, fidx, np.zeros(0, dtype=complex))
        if self.compiled:  # the second legs of the paths whose first leg is open only
            T1 = segment_transmission(self.scene, a_rep[rows], pts, np.full(P, freq_hz),
                                      self.clearance_m, compiled=True)
            go = np.flatnonzero(T1 != 0)
            T2 = np.zeros(P, dtype=complex)
            T2[go] = segment_transmission(self.scene, pts[go], t_pos[rows[go]],
                                          np.full(go.size, freq_hz), self.clearance_m,
                                          compiled=True)
            leg_T = T1 * T2
        else:
            seg0 = np.concatenate([a_rep[rows], pts])
            seg1 = np.concatenate([pts, t_pos[rows]])
            T = segment_transmission(self.scene, seg0, seg1, np.full(2 * P, freq_hz),
                                     self.clearance_m)
            leg_T = T[:P] * T[P:]
        open_ = np.abs(leg_T) > 0
        return Visibility(los_T, rows[open_], fidx[open_], leg_T[open_])

    # -- exact channel for given link geometry --------------------------------------------
    def forward(
        self,
        a_pos: np.ndarray,
        R_world_antenna: np.ndarray,
        t_pos: np.ndarray,
        t_axis: np.ndarray,
        freq_hz: np.ndarray,
        vis: Visibility,
        return_paths: bool = False,
        scatterers: ScattererSets | None = None,
        tag_legs: TagLegs | None = None,
        couplers: CouplerSets | None = None,
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Forward channel h_f (N,) complex of N links; dimensionless (|h_f|² = power gain).

        a_pos (N, 3) [m]; R_world_antenna (N, 3, 3); t_pos (N, 3) [m]; t_axis (N, 3) unit
        dipole axes; freq_hz (N,); vis: paths per link (vis.row indexes the N links).
        With return_paths: also (h_los (N,), h_refl (P,)), the per-path terms.
        scatterers: each link's own diffuse scatterers (`ScattererSets`: e.g. the links of
        several readers of one scene and config, each with its own clutter, in one call);
        None: this channel's.
        tag_legs: the compiled diffuse term's kept scatterer-to-tag legs (`TagLegTable`) and
        each link's tag in it; the same channel (the numpy path ignores them).
        couplers: each link's tag and the tags that couple into it (`CouplerSets`: e.g. the
        links of several readers, each of its own tag population, in one call); None: this
        channel's `coupling`, each link's tag found by its position.
        """
        a_pos = np.asarray(a_pos, dtype=float)
        N = a_pos.shape[0]
        freq_hz = np.asarray(freq_hz, dtype=float)
        if freq_hz.shape != (N,):
            freq_hz = np.broadcast_to(freq_hz, (N,))
        if vis.los_T.shape[0] != N:
            raise ChannelError(f"visibility has {vis.los_T.shape[0]} links, geometry has {N}")
        lam = C0_M_S / freq_hz
        boresight = R_world_antenna[:, :, 2]
        if self.compiled:  # the same term in one compiled pass
            from sim.radio.kernels import los_terms

            c = np.ascontiguousarray
            h_los, d = los_terms(c(a_pos, np.float64), c(R_world_antenna, np.float64),
                                 c(t_pos, np.float64), c(t_axis, np.float64), c(lam),
                                 c(vis.los_T, np.complex128), self._prm(),
                                 float(self.phase_astigmatism_m))
            if (d <= 0).any():
                raise ChannelError("a tag coincides with an antenna phase centre (distance 0)")
        else:
            k_los, d = _unit(t_pos - a_pos)
            if (d <= 0).any():
                raise ChannelError("a tag coincides with an antenna phase centre (distance 0)")
            h_los = (self._term(R_world_antenna, boresight, k_los, k_los, t_axis, None, d, lam)
                     * vis.los_T)
        h = h_los.copy()
        h_ref = np.zeros(0, dtype=complex)
        if vis.row.size:
            r, f = vis.row, vis.face
            geo = reflect_geometry(self.scene, f, a_pos[r], t_pos[r], self.clearance_m)
            e = patch_polarisation(
                R_world_antenna[r], geo.k_dep, self.handedness, self.axial_ratio_db
            )
            e = reflection_dyad_apply(self.scene, f, geo.k_dep, geo.k_arr, e, freq_hz[r])
            h_ref = self._term(
                R_world_antenna[r],
                boresight[r],
                geo.k_dep,
                geo.k_arr,
                t_axis[r],
                e,
                geo.length_m,
                lam[r],
            )
            h_ref = h_ref * vis.leg_T * geo.valid
            h = h + np.bincount(r, h_ref.real, N) + 1j * np.bincount(r, h_ref.imag, N)
        if scatterers is not None or self.scatterer_pos_m.shape[0]:
            h = h + self._diffuse(a_pos, R_world_antenna, t_pos, t_axis, lam, scatterers,
                                  tag_legs)
        if couplers is not None or self.coupling.active:
            h = h + self._coupled(a_pos, R_world_antenna, t_pos, t_axis, lam,
                                  couplers) * vis.los_T
        if return_paths:
            return h, h_los, h_ref
        return h

    def _diffuse(
        self,
        a_pos: np.ndarray,
        R: np.ndarray,
        t_pos: np.ndarray,
        t_axis: np.ndarray,
        lam: np.ndarray,
        sets: ScattererSets | None = None,
        tag_legs: TagLegs | None = None,
    ) -> np.ndarray:
        """Diffuse term: point scatterers (bistatic radar equation, random phase, unblocked).

        Each scatterer re-radiates the incident field's component transverse to the new
        direction; amplitude sqrt(G_a)·λ·sqrt(σ)/((4π)^1.5 d1 d2). Each link over its own
        scatterers (`sets`; None: this channel's), compiled (`sim.radio.kernels.
        diffuse_terms`: one pass over every link, with `tag_legs` its scatterer-to-tag legs
        kept across calls) or in numpy (`_diffuse_set`, per set).
        """
        N = a_pos.shape[0]
        if sets is None:
            J = self.scatterer_pos_m.shape[0]
            sets = (self.scatterer_pos_m, self.scatterer_phase_rad, np.zeros(N, np.int64),
                    np.full(N, J, np.int64))
        S, S_phase, first, count = sets
        if self.compiled:
            from sim.radio.kernels import diffuse_terms

            prm = self._prm()
            c = np.ascontiguousarray
            legs = _NO_LEGS
            if tag_legs is not None:
                tab, l_row, l_tag = tag_legs
                legs = (tab.slot, c(l_row, np.int64), c(l_tag, np.int64), tab.legs, tab.state)
            return diffuse_terms(c(a_pos, np.float64), c(R, np.float64), c(t_pos, np.float64),
                                 c(t_axis, np.float64), c(lam, np.float64), c(S, np.float64),
                                 c(S_phase, np.float64), c(first, np.int64),
                                 c(count, np.int64), prm, *legs)
        out = np.zeros(N, dtype=complex)
        for f in np.unique(first).tolist():  # the links of each scatterer set at once
            idx = np.flatnonzero(first == f)
            J = int(count[idx[0]])
            if J:
                out[idx] = self._diffuse_set(a_pos[idx], R[idx], t_pos[idx], t_axis[idx],
                                             lam[idx], S[f:f + J], S_phase[f:f + J])
        return out

    def _prm(self) -> np.ndarray:
        """The pattern settings `sim.radio.kernels.diffuse_terms` and `los_terms` take."""
        ratio = 10.0 ** (-self.axial_ratio_db / 20.0)
        sign = -1.0 if self.handedness == "rhcp" else 1.0
        return np.array([10.0 ** (self.gain_dbic / 10.0), self.q,
                         10.0 ** (-self.front_to_back_db / 10.0), sign * ratio,
                         np.sqrt(10.0 ** (self.tag_gain_dbi / 10.0)),
                         np.sqrt(self.scatterer_rcs_m2), 1.0 if self.poly_trig else 0.0])

    def _diffuse_set(
        self,
        a_pos: np.ndarray,
        R: np.ndarray,
        t_pos: np.ndarray,
        t_axis: np.ndarray,
        lam: np.ndarray,
        S: np.ndarray,
        S_phase: np.ndarray,
        chunk: int = 4096,
    ) -> np.ndarray:
        """`_diffuse` of N links over the scatterers at S (J, 3) [m] with phases S_phase (J,)
        (the numpy reference)."""
        N, J = a_pos.shape[0], S.shape[0]
        out = np.zeros(N, dtype=complex)
        for i0 in range(0, N, max(1, chunk // max(J, 1) + 1)):
            sl = slice(i0, min(N, i0 + max(1, chunk // max(J, 1) + 1)))
            n = sl.stop - sl.start
            a = np.repeat(a_pos[sl], J, axis=0)
            t = np.repeat(t_pos[sl], J, axis=0)
            s = np.tile(S, (n, 1))
            Rr = np.repeat(R[sl], J, axis=0)
            k1, d1 = _unit(s - a)
            k2, d2 = _unit(t - s)
            g = patch_gain(
                (k1 * Rr[:, :, 2]).sum(axis=1), self.gain_dbic, self.q, self.front_to_back_db
            )
            e = patch_polarisation(Rr, k1, self.handedness, self.axial_ratio_db)
            e = e - (e * k2).sum(axis=1, keepdims=True) * k2
            tv = dipole_vector(np.repeat(t_axis[sl], J, axis=0), k2, self.tag_gain_dbi)
            lam_r = np.repeat(lam[sl], J)
            amp = (
                np.sqrt(g) * lam_r * np.sqrt(self.scatterer_rcs_m2) / ((4 * np.pi) ** 1.5 * d1 * d2)
            )
            ph = -2 * np.pi * (d1 + d2) / lam_r + np.tile(S_phase, n)
            term = amp * (tv * e).sum(axis=1) * np.exp(1j * ph)
            out[sl] = term.reshape(n, J).sum(axis=1)
        return out

    def _coupled(
        self,
        a_pos: np.ndarray,
        R: np.ndarray,
        t_pos: np.ndarray,
        t_axis: np.ndarray,
        lam: np.ndarray,
        sets: CouplerSets | None = None,
    ) -> np.ndarray:
        """Tag-to-tag coupling term (N,) of N links: the field that reaches each link's tag
        by way of its neighbours (`TagCoupling`), each a matched half-wave-dipole tag that
        receives the patch's field and re-radiates it (antenna mode, minimum-scattering
        antenna: the antenna → neighbour → tag product of the two Friis links,
        sqrt(G_a)·(v_j·e)·(t·v_j)·λ²/((4π)² d1 d2)). sets: the links' populations
        (`CouplerSets`), None: this channel's. Compiled (`sim.radio.kernels.coupled_terms`,
        one pass over every link's neighbours) or in numpy (the reference)."""
        if sets is None:
            sets = (*self.coupling.table(), self.coupling.index(t_pos))
        c_pos, c_axis, start, nbr, g = sets
        N = a_pos.shape[0]
        if self.compiled:
            from sim.radio.kernels import coupled_terms

            c = np.ascontiguousarray
            return coupled_terms(c(a_pos, np.float64), c(R, np.float64), c(t_pos, np.float64),
                                 c(t_axis, np.float64), c(lam, np.float64), c(g, np.int64),
                                 c(c_pos, np.float64), c(c_axis, np.float64),
                                 c(start, np.int64), c(nbr, np.int64), self._prm(),
                                 float(TagCoupling.min_d_frac))
        out = np.zeros(N, dtype=complex)
        ok = np.flatnonzero(g >= 0)
        n = start[g[ok] + 1] - start[g[ok]]
        row = np.repeat(ok, n)
        if row.size == 0:
            return out
        first = np.repeat(start[g[ok]], n)
        within = np.arange(row.size) - np.repeat(np.cumsum(n) - n, n)
        nb = nbr[first + within]
        k1, d1 = _unit(c_pos[nb] - a_pos[row])
        k2, d2 = _unit(t_pos[row] - c_pos[nb])
        d2 = np.maximum(d2, TagCoupling.min_d_frac * lam[row])
        Rr = R[row]
        gain = patch_gain(_add(k1 * Rr[:, :, 2], axis=1), self.gain_dbic, self.q,
                          self.front_to_back_db)
        e = patch_polarisation(Rr, k1, self.handedness, self.axial_ratio_db)
        ax = c_axis[nb]
        v1 = dipole_vector(ax, k1, self.tag_gain_dbi)
        v2 = dipole_vector(ax, k2, self.tag_gain_dbi)
        tv = dipole_vector(t_axis[row], k2, self.tag_gain_dbi)
        lr = lam[row]
        term = (np.sqrt(gain) * _add(v1 * e, axis=1) * _add(tv * v2, axis=1) * lr * lr
                / ((4 * np.pi) ** 2 * d1 * d2) * np.exp(-2j * np.pi * (d1 + d2) / lr))
        return np.bincount(row, term.real, N) + 1j * np.bincount(row, term.imag, N)

    def _term(
        self,
        R: np.ndarray,
        boresight: np.ndarray,
        k_dep: np.ndarray,
        k_arr: np.ndarray,
        t_axis: np.ndarray,
        e_field: np.ndarray | None,
        length_m: np.ndarray,
        lam: np.ndarray,
    ) -> np.ndarray:
        g = patch_gain(
            _add(k_dep * boresight, axis=1), self.gain_dbic, self.q, self.front_to_back_db
        )
        if e_field is None:
            e_field = patch_polarisation(R, k_dep, self.handedness, self.axial_ratio_db)
        t_vec = dipole_vector(t_axis, k_arr, self.tag_gain_dbi)
        coupling = _add(t_vec * e_field, axis=1)
        path = length_m
        if self.phase_astigmatism_m:
            # phase-centre variation: sin²θ·cos 2φ = (k·x)² − (k·y)² in the antenna frame
            cx = _add(k_dep * R[:, :, 0], axis=1)
            cy = _add(k_dep * R[:, :, 1], axis=1)
            path = length_m + self.phase_astigmatism_m * (cx * cx - cy * cy)
        return (
            np.sqrt(g)
            * coupling
            * lam
            / (4 * np.pi * length_m)
            * np.exp(-2j * np.pi * path / lam)
        )
