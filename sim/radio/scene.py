"""Radio view of a MuJoCo model: specular reflector faces and occluders, from group-3 geoms.

Conventions (shared with the world builder): radio-relevant geoms are in geom group 3 and
carry a material named ``rf_<material>``; a box geom gives six faces (centre, outward normal,
in-plane axes, half-extents, thickness along its normal) and one occluder; a plane geom gives
one face (half-space) and blocks any segment that crosses it; other geom types block as their
local bounding box but do not reflect specularly.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property, lru_cache

import mujoco
import numpy as np

from relock.primitives import C0_M_S
from scenarios import reference_build
from sim.radio.materials import MATERIALS, OPAQUE, permittivity, slab

RADIO_GEOM_GROUP = 3
_INF_HALF = 1.0e6


class SceneError(ValueError):
    """The model's radio geoms do not follow the naming conventions."""


@dataclass(frozen=True)
class BoxIndex:
    """Uniform xy grid over the boxes' world AABBs (broad phase for segment tests).

    Boxes are registered in every cell their xy AABB, grown by a quarter cell, touches; a
    segment is sampled every half cell, so every box whose AABB the segment crosses shares
    a cell with one of its samples. Boxes covering many cells are tested against all segments.
    """

    bmin: np.ndarray  # (B, 3) world AABB min
    bmax: np.ndarray  # (B, 3) world AABB max
    origin: np.ndarray  # (2,) grid origin (x, y) [m]
    cell_m: float
    shape: tuple[int, int]  # (nx, ny)
    cell_start: np.ndarray  # (nx*ny + 1,) CSR offsets into cell_boxes
    cell_boxes: np.ndarray  # box ids, grouped by cell
    large: np.ndarray  # ids of boxes covering many cells (tested against every segment)
    center: np.ndarray  # (B, 3) box centres
    aligned: np.ndarray  # (B,) box axes are a signed permutation of the world axes
    half_aligned: np.ndarray  # (B, 3) half-extents: world-frame for aligned boxes, else local

    @staticmethod
    def build(center: np.ndarray, R: np.ndarray, half: np.ndarray, cell_m: float = 1.0) -> BoxIndex:
        B = center.shape[0]
        half_w = np.einsum("bij,bj->bi", np.abs(R), half) if B else np.zeros((0, 3))
        bmin, bmax = center - half_w, center + half_w
        grow = 0.25 * cell_m
        origin = (bmin[:, :2].min(axis=0) - grow) if B else np.zeros(2)
        top = (bmax[:, :2].max(axis=0) + grow) if B else np.ones(2)
        nx, ny = (np.floor((top - origin) / cell_m).astype(int) + 1).tolist()
        i0 = np.floor((bmin[:, :2] - grow - origin) / cell_m).astype(int)
        i1 = np.floor((bmax[:, :2] + grow - origin) / cell_m).astype(int)
        n_cells = np.prod(i1 - i0 + 1, axis=1)
        large = np.nonzero(n_cells > 16)[0]
        small = np.nonzero(n_cells <= 16)[0]
        cells, own = _expand_rects(i0[small], i1[small])
        boxes = small[own]
        flat = cells[:, 0] * ny + cells[:, 1]
        order = np.argsort(flat, kind="stable")
        start = np.searchsorted(flat[order], np.arange(nx * ny + 1))
        aligned = (
            np.all(np.isclose(np.abs(R).max(axis=1), 1.0, atol=1e-12), axis=1)
            if B
            else np.zeros(0, dtype=bool)
        )
        half_al = np.where(aligned[:, None], half_w, half)
        return BoxIndex(
            bmin,
            bmax,
            origin,
            cell_m,
            (nx, ny),
            start,
            boxes[order],
            large,
            center,
            aligned,
            half_al,
        )

    #: Up to this many segment x box pairs, `candidates` tests every pair's AABBs directly
    #: (a few whole-array comparisons) instead of walking the grid.
    DENSE_PAIRS = 1 << 18

    def candidates(self, p0: np.ndarray, p1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(segment, box) pairs, sorted, that may cross: p0, p1 (S, 3) [m].

        Every pair whose segment crosses the box is returned. Few pairs: exactly the pairs
        whose world AABBs overlap; many: those among them that share a grid cell.
        """
        S, B = p0.shape[0], self.bmin.shape[0]
        if S * B <= self.DENSE_PAIRS:
            smin, smax = np.minimum(p0, p1), np.maximum(p0, p1)
            ok = smin[:, None, 0] <= self.bmax[None, :, 0]
            ok &= smax[:, None, 0] >= self.bmin[None, :, 0]
            for a in (1, 2):
                ok &= smin[:, None, a] <= self.bmax[None, :, a]
                ok &= smax[:, None, a] >= self.bmin[None, :, a]
            si, bi = np.nonzero(ok)
            return si, bi
        nx, ny = self.shape
        step = 0.5 * self.cell_m
        n = np.floor(np.linalg.norm(p1[:, :2] - p0[:, :2], axis=1) / step).astype(int) + 2
        seg = np.repeat(np.arange(S), n)
        k = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
        t = k / (n[seg] - 1.0)
        xy = p0[seg, :2] + t[:, None] * (p1[seg, :2] - p0[seg, :2])
        ij = np.floor((xy - self.origin) / self.cell_m).astype(int)
        inside = (ij[:, 0] >= 0) & (ij[:, 0] < nx) & (ij[:, 1] >= 0) & (ij[:, 1] < ny)
        flat = np.where(inside, ij[:, 0] * ny + ij[:, 1], -1)
        new = np.ones(flat.size, dtype=bool)
        new[1:] = (flat[1:] != flat[:-1]) | (seg[1:] != seg[:-1])
        keep = new & inside
        seg, flat = seg[keep], flat[keep]
        cnt = self.cell_start[flat + 1] - self.cell_start[flat]
        tot = int(cnt.sum())
        si = np.repeat(seg, cnt)
        offs = np.arange(tot) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        bi = self.cell_boxes[np.repeat(self.cell_start[flat], cnt) + offs]
        key = si.astype(np.int64) * B + bi
        if S * B <= 64_000_000:
            mark = np.zeros(S * B, dtype=bool)
            mark[key] = True
            if self.large.size:
                mark.reshape(S, B)[:, self.large] = True
            key = np.flatnonzero(mark)
        else:
            if self.large.size:
                extra = np.arange(S, dtype=np.int64)[:, None] * B + self.large[None, :]
                key = np.concatenate([key, extra.ravel()])
            key = np.unique(key)
        si, bi = key // B, key % B
        smin, smax = np.minimum(p0, p1), np.maximum(p0, p1)
        ok = smin[:, 0].take(si) <= self.bmax[:, 0].take(bi)
        for a, lo in ((0, False), (1, True), (1, False), (2, True), (2, False)):
            if lo:
                ok &= smin[:, a].take(si) <= self.bmax[:, a].take(bi)
            else:
                ok &= smax[:, a].take(si) >= self.bmin[:, a].take(bi)
        return si[ok], bi[ok]


@dataclass(frozen=True)
class VoxelGrid:
    """Uniform 3D grid over the boxes' world AABBs, for the compiled segment walk
    (`sim.radio.kernels.segment_hits`): a segment visits the cells it passes through, in
    order, and tests the boxes registered there.

    Boxes are registered in every cell their AABB, grown by `GROW_M`, touches; boxes covering
    more than `LARGE_CELLS` cells (walls) are tested against every segment instead.
    """

    origin: np.ndarray  # (3,) grid origin [m]
    cell_m: float
    shape: tuple[int, int, int]  # (nx, ny, nz)
    cell_start: np.ndarray  # (nx*ny*nz + 1,) CSR offsets into cell_boxes
    cell_boxes: np.ndarray  # box ids, grouped by cell (flat index (ix*ny + iy)*nz + iz)
    large: np.ndarray  # ids of boxes tested against every segment

    GROW_M = 0.02
    LARGE_CELLS = 64

    @staticmethod
    def build(bmin: np.ndarray, bmax: np.ndarray, cell_m: float = 0.5) -> VoxelGrid:
        B = bmin.shape[0]
        g = VoxelGrid.GROW_M
        origin = (bmin.min(axis=0) - g) if B else np.zeros(3)
        top = (bmax.max(axis=0) + g) if B else np.ones(3)
        shape = np.floor((top - origin) / cell_m).astype(int) + 1
        i0 = np.clip(np.floor((bmin - g - origin) / cell_m).astype(int), 0, shape - 1)
        i1 = np.clip(np.floor((bmax + g - origin) / cell_m).astype(int), 0, shape - 1)
        ext = i1 - i0 + 1
        n = np.prod(ext, axis=1)
        large = np.flatnonzero(n > VoxelGrid.LARGE_CELLS)
        small = np.flatnonzero(n <= VoxelGrid.LARGE_CELLS)
        cnt = n[small]
        own = np.repeat(small, cnt)
        k = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        ey, ez = ext[own, 1], ext[own, 2]
        cx = i0[own, 0] + k // (ey * ez)
        cy = i0[own, 1] + (k // ez) % ey
        cz = i0[own, 2] + k % ez
        nx, ny, nz = shape.tolist()
        flat = (cx * ny + cy) * nz + cz
        order = np.argsort(flat, kind="stable")
        start = np.searchsorted(flat[order], np.arange(nx * ny * nz + 1))
        return VoxelGrid(origin, float(cell_m), (nx, ny, nz), start.astype(np.int64),
                         own[order].astype(np.int64), large.astype(np.int64))


def _expand_rects(i0: np.ndarray, i1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All integer cells of rectangles [i0, i1] (N, 2): (cells (P, 2), owner index (P,))."""
    w = i1[:, 0] - i0[:, 0] + 1
    h = i1[:, 1] - i0[:, 1] + 1
    cnt = w * h
    owner = np.repeat(np.arange(i0.shape[0]), cnt)
    k = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    wr = w[owner]
    cells = np.stack([i0[owner, 0] + k % wr, i0[owner, 1] + k // wr], axis=1)
    return cells, owner


@dataclass(frozen=True)
class RadioScene:
    """Static radio geometry, world frame. F faces, B boxes, L planes; M material names."""

    materials: tuple[str, ...]  # (M,)
    face_center: np.ndarray  # (F, 3) [m]
    face_normal: np.ndarray  # (F, 3) outward unit normal
    face_u: np.ndarray  # (F, 3) in-plane unit axis
    face_v: np.ndarray  # (F, 3) in-plane unit axis
    face_half: np.ndarray  # (F, 2) half-extents along u, v [m]
    face_thickness: np.ndarray  # (F,) slab thickness along the normal [m] (inf: half-space)
    face_material: np.ndarray  # (F,) int index into materials
    face_geom: np.ndarray  # (F,) MuJoCo geom id
    box_center: np.ndarray  # (B, 3)
    box_R: np.ndarray  # (B, 3, 3) columns = box axes in world
    box_half: np.ndarray  # (B, 3)
    box_material: np.ndarray  # (B,) int
    box_geom: np.ndarray  # (B,) MuJoCo geom id
    plane_point: np.ndarray  # (L, 3)
    plane_normal: np.ndarray  # (L, 3)

    @cached_property
    def voxel_grid(self) -> VoxelGrid:
        """3D grid of the boxes for the compiled segment walk (built on first use)."""
        idx = self.box_index
        return VoxelGrid.build(idx.bmin, idx.bmax)

    @cached_property
    def box_index(self) -> BoxIndex:
        """Broad-phase index of the boxes (built on first use)."""
        return BoxIndex.build(self.box_center, self.box_R, self.box_half)

    @cached_property
    def face_area_m2(self) -> np.ndarray:
        """(F,) face areas [m^2]."""
        return 4.0 * self.face_half[:, 0] * self.face_half[:, 1]


def material_of(model: mujoco.MjModel, geom_id: int) -> str:
    """Radio material name of a geom from its ``rf_<material>`` MuJoCo material."""
    mat_id = int(model.geom_matid[geom_id])
    gname = model.geom(geom_id).name or f"#{geom_id}"
    if mat_id < 0:
        raise SceneError(f"radio geom {gname!r} (group 3) has no material; expected rf_<material>")
    name = model.mat(mat_id).name
    if not name.startswith("rf_") or name[3:] not in MATERIALS:
        raise SceneError(
            f"radio geom {gname!r} has material {name!r}; "
            f"expected rf_<m> with m in {sorted(MATERIALS)}"
        )
    return name[3:]


#: (axis, sign) of a box's six faces, in the order `from_model` lists them
_BOX_FACES = tuple((ax, sgn) for ax in range(3) for sgn in (1.0, -1.0))


def from_model(model: mujoco.MjModel, data: mujoco.MjData | None = None) -> RadioScene:
    """Extract the radio scene (faces, boxes, planes) from the group-3 geoms of `model`.

    Geom poses are taken from a kinematics pass on a copy of `data` (qpos0 if None); radio
    geoms are assumed static for the run. The box and plane geoms in array operations (the
    same values as `from_model_loop`, geom by geom; ``RELOCK_SCENE_BUILD=reference`` runs
    that instead, `scenarios.reference_build`).
    """
    if reference_build():
        return from_model_loop(model, data)
    d = mujoco.MjData(model)
    if data is not None:
        d.qpos[:] = data.qpos
    mujoco.mj_kinematics(model, d)
    gids = np.nonzero(model.geom_group == RADIO_GEOM_GROUP)[0]
    mats = tuple(sorted(MATERIALS))
    # every material's index into mats (-1: not a radio material; its geoms fail below)
    of_mat = np.array([mats.index(nm[3:]) if nm.startswith("rf_") and nm[3:] in MATERIALS
                       else -1 for nm in (model.mat(i).name for i in range(model.nmat))]
                      + [-1], np.int64)  # [-1]: geom_matid -1 (no material)
    m_idx = of_mat[model.geom_matid[gids]]
    for g in gids[m_idx < 0].tolist()[:1]:
        material_of(model, int(g))  # raises SceneError naming the geom
    gtype = model.geom_type[gids]
    plane = gtype == mujoco.mjtGeom.mjGEOM_PLANE
    box = gtype == mujoco.mjtGeom.mjGEOM_BOX
    pos = d.geom_xpos[gids]  # (G, 3)
    R = d.geom_xmat[gids].reshape(-1, 3, 3)  # (G, 3, 3)
    size = model.geom_size[gids]  # (G, 3)
    # faces: a plane's one, a box's six (`_BOX_FACES`), geom by geom
    n_face = np.where(plane, 1, np.where(box, 6, 0))
    start = np.cumsum(n_face) - n_face
    F = int(n_face.sum())
    fc, fn, fu, fv = (np.empty((F, 3)) for _ in range(4))
    fh = np.empty((F, 2))
    ft = np.empty(F)
    fm = np.empty(F, np.int64)
    fg = np.empty(F, np.int64)
    at = start[plane]
    fc[at], fn[at], fu[at], fv[at] = pos[plane], R[plane, :, 2], R[plane, :, 0], R[plane, :, 1]
    hp = size[plane, :2]
    fh[at] = np.where(hp > 0, hp, _INF_HALF)
    ft[at] = np.inf
    fm[at], fg[at] = m_idx[plane], gids[plane]
    half_b, c_b, R_b = size[box], pos[box], R[box]
    for k, (ax, sgn) in enumerate(_BOX_FACES):
        a1, a2 = [i for i in range(3) if i != ax]
        at = start[box] + k
        fc[at] = c_b + (sgn * half_b[:, ax])[:, None] * R_b[:, :, ax]
        fn[at] = sgn * R_b[:, :, ax]
        fu[at], fv[at] = R_b[:, :, a1], R_b[:, :, a2]
        fh[at, 0], fh[at, 1] = half_b[:, a1], half_b[:, a2]
        ft[at] = 2.0 * half_b[:, ax]
        fm[at], fg[at] = m_idx[box], gids[box]
    # boxes: every geom but the planes (other types as their local bounding box)
    solid = np.flatnonzero(~plane)  # (B,) into gids
    bc = pos[solid]
    bh = size[solid]
    for j in np.flatnonzero(~box[solid]).tolist():
        i = int(solid[j])
        aabb = model.geom_aabb[gids[i]]
        bc[j] = pos[i] + R[i] @ aabb[:3]
        bh[j] = aabb[3:]
    return RadioScene(
        materials=mats,
        face_center=fc, face_normal=fn, face_u=fu, face_v=fv, face_half=fh,
        face_thickness=ft, face_material=fm, face_geom=fg,
        box_center=bc, box_R=R[solid].copy(), box_half=bh, box_material=m_idx[solid].copy(),
        box_geom=gids[solid].astype(np.int64),
        plane_point=pos[plane].copy(), plane_normal=R[plane, :, 2].copy(),
    )


def from_model_loop(model: mujoco.MjModel, data: mujoco.MjData | None = None) -> RadioScene:
    """`from_model` geom by geom (the reference its array operations are tested against)."""
    d = mujoco.MjData(model)
    if data is not None:
        d.qpos[:] = data.qpos
    mujoco.mj_kinematics(model, d)
    gids = np.nonzero(model.geom_group == RADIO_GEOM_GROUP)[0]
    mats = tuple(sorted(MATERIALS))
    fc, fn, fu, fv, fh, ft, fm, fg = ([] for _ in range(8))
    bc, bR, bh, bm, bg = ([] for _ in range(5))
    pp, pn = [], []
    for g in gids:
        m_idx = mats.index(material_of(model, int(g)))
        pos = d.geom_xpos[g].copy()
        R = d.geom_xmat[g].reshape(3, 3).copy()
        size = model.geom_size[g]
        gtype = model.geom_type[g]
        if gtype == mujoco.mjtGeom.mjGEOM_PLANE:
            hx = size[0] if size[0] > 0 else _INF_HALF
            hy = size[1] if size[1] > 0 else _INF_HALF
            fc.append(pos)
            fn.append(R[:, 2])
            fu.append(R[:, 0])
            fv.append(R[:, 1])
            fh.append([hx, hy])
            ft.append(np.inf)
            fm.append(m_idx)
            fg.append(g)
            pp.append(pos)
            pn.append(R[:, 2])
            continue
        if gtype == mujoco.mjtGeom.mjGEOM_BOX:
            half = size[:3].copy()
            center = pos
            for ax in range(3):
                a1, a2 = [i for i in range(3) if i != ax]
                for sgn in (1.0, -1.0):
                    fc.append(center + sgn * half[ax] * R[:, ax])
                    fn.append(sgn * R[:, ax])
                    fu.append(R[:, a1])
                    fv.append(R[:, a2])
                    fh.append([half[a1], half[a2]])
                    ft.append(2.0 * half[ax])
                    fm.append(m_idx)
                    fg.append(g)
        else:
            aabb = model.geom_aabb[g]
            center = pos + R @ aabb[:3]
            half = aabb[3:].copy()
        bc.append(center)
        bR.append(R)
        bh.append(half)
        bm.append(m_idx)
        bg.append(g)

    def arr(x: list, shape: tuple[int, ...], dtype: type = float) -> np.ndarray:
        return np.asarray(x, dtype=dtype).reshape(shape)

    return RadioScene(
        materials=mats,
        face_center=arr(fc, (-1, 3)),
        face_normal=arr(fn, (-1, 3)),
        face_u=arr(fu, (-1, 3)),
        face_v=arr(fv, (-1, 3)),
        face_half=arr(fh, (-1, 2)),
        face_thickness=arr(ft, (-1,)),
        face_material=arr(fm, (-1,), int),
        face_geom=arr(fg, (-1,), int),
        box_center=arr(bc, (-1, 3)),
        box_R=arr(bR, (-1, 3, 3)),
        box_half=arr(bh, (-1, 3)),
        box_material=arr(bm, (-1,), int),
        box_geom=arr(bg, (-1,), int),
        plane_point=arr(pp, (-1, 3)),
        plane_normal=arr(pn, (-1, 3)),
    )


def eps_table(scene: RadioScene, freq_hz: np.ndarray) -> np.ndarray:
    """(N, M) complex permittivity of every material at each frequency."""
    rows = [_eps_row(scene.materials, float(f)) for f in np.asarray(freq_hz).tolist()]
    return np.array(rows).reshape(-1, len(scene.materials))


@lru_cache(maxsize=4096)
def _eps_row(materials: tuple[str, ...], freq_hz: float) -> np.ndarray:
    """(M,) complex permittivity of `materials` at one frequency (cached: plans are short)."""
    row = np.stack([permittivity(m, np.array([freq_hz]))[0] for m in materials])
    row.setflags(write=False)
    return row


def segment_transmission(
    scene: RadioScene,
    p0: np.ndarray,
    p1: np.ndarray,
    freq_hz: np.ndarray,
    clearance_m: float = 0.02,
    chunk_pairs: int = 500_000,
    compiled: bool = False,
    min_T: np.ndarray | None = None,
) -> np.ndarray:
    """Complex transmission of straight segments p0 → p1 through the scene's occluders.

    p0, p1: (S, 3) [m]; freq_hz: (S,). Returns (S,) complex: 1 for a clear segment, 0 if an
    opaque (metal) box or a plane is crossed, else the product of normal-incidence slab
    transmissions over the chord of every box crossed. Crossings within `clearance_m` of
    either end point are ignored.

    compiled: find the crossings with `sim.radio.kernels.segment_hits` (a walk over the box
    grid's cells, each segment's walk ended at its first opaque box) instead of the numpy
    broad phase; the same crossings and the same arithmetic, so the same values.
    min_T (S,) (compiled only): a segment whose transmission the walk proves below min_T[s]
    (the magnitudes of the slabs crossed so far multiply to less) stops there and gets 0.
    """
    p0 = np.asarray(p0, dtype=float)
    p1 = np.asarray(p1, dtype=float)
    S = p0.shape[0]
    freq_hz = np.broadcast_to(np.asarray(freq_hz, dtype=float), (S,))
    out_log = np.zeros(S)
    out_arg = np.zeros(S)
    blocked = np.zeros(S, dtype=bool)
    seg = p1 - p0
    length = np.linalg.norm(seg, axis=1)
    safe_len = np.maximum(length, 1e-9)
    t_lo = np.minimum(clearance_m / safe_len, 0.5)
    t_hi = 1.0 - t_lo
    # Planes: crossing = end points strictly on opposite sides beyond the clearance.
    for q, n in zip(scene.plane_point, scene.plane_normal):
        s0 = (p0 - q) @ n
        s1 = (p1 - q) @ n
        blocked |= ((s0 > clearance_m) & (s1 < -clearance_m)) | (
            (s0 < -clearance_m) & (s1 > clearance_m)
        )
    B = scene.box_center.shape[0]
    if B == 0 or S == 0:
        return np.where(blocked, 0.0, np.exp(out_log + 1j * out_arg))
    opaque_mat = np.array([m in OPAQUE for m in scene.materials])
    idx = scene.box_index
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_seg = 1.0 / np.where(np.abs(seg) < 1e-15, 1e-15, seg)  # (S, 3)
    if compiled:
        from sim.radio.kernels import segment_hits

        vg = scene.voxel_grid
        if min_T is None:
            log_min = np.full(S, -np.inf)
            root_tab, f_idx, k0 = np.ones((1, 1), complex), np.zeros(S, np.int64), np.zeros(S)
        else:
            with np.errstate(divide="ignore"):
                log_min = np.log(np.broadcast_to(np.asarray(min_T, dtype=float), (S,)))
            f_u, f_inv = np.unique(freq_hz, return_inverse=True)
            root_tab = np.sqrt(eps_table(scene, f_u) + 0j)
            f_idx = f_inv.reshape(-1).astype(np.int64)
            k0 = 2 * np.pi * freq_hz / C0_M_S
        gi, bi, chord, r_si, r_bi = segment_hits(
            p0, p1, inv_seg, length, t_lo, t_hi, blocked, vg.origin, vg.cell_m,
            np.array(vg.shape, np.int64), vg.cell_start, vg.cell_boxes, vg.large, idx.center,
            idx.half_aligned, idx.aligned, idx.bmin, idx.bmax, opaque_mat[scene.box_material],
            scene.box_material.astype(np.int64), log_min, root_tab, f_idx, np.ascontiguousarray(k0))
        if r_si.size:  # rotated boxes: the numpy narrow phase
            rg, rb, rc = _crossings(scene, p0, seg, inv_seg, length, t_lo, t_hi, r_si, r_bi)
            op = opaque_mat[scene.box_material[rb]]
            blocked[rg[op]] = True
            gi, bi, chord = (np.concatenate([gi, rg[~op]]), np.concatenate([bi, rb[~op]]),
                             np.concatenate([chord, rc[~op]]))
            keep = ~blocked[gi]
            order = np.argsort(gi[keep] * B + bi[keep], kind="stable")  # the numpy path's order
            gi, bi, chord = gi[keep][order], bi[keep][order], chord[keep][order]
        else:  # the walk's order within a segment; sort it as the broad phase gives it
            order = np.argsort(gi * B + bi, kind="stable")
            gi, bi, chord = gi[order], bi[order], chord[order]
        _accumulate(scene, gi, scene.box_material[bi], chord, freq_hz, out_log, out_arg)
        return np.where(blocked, 0.0, np.exp(out_log + 1j * out_arg))
    si_all, bi_all = idx.candidates(p0, p1)
    for c0 in range(0, si_all.size, chunk_pairs):
        gi, bi = si_all[c0 : c0 + chunk_pairs], bi_all[c0 : c0 + chunk_pairs]
        gi, bi, chord = _crossings(scene, p0, seg, inv_seg, length, t_lo, t_hi, gi, bi)
        if gi.size == 0:
            continue
        mat = scene.box_material[bi]
        op = opaque_mat[mat]
        blocked[gi[op]] = True
        keep = ~op
        if np.any(keep):
            _accumulate(scene, gi[keep], mat[keep], chord[keep], freq_hz, out_log, out_arg)
    return np.where(blocked, 0.0, np.exp(out_log + 1j * out_arg))


def _crossings(scene: RadioScene, p0: np.ndarray, seg: np.ndarray, inv_seg: np.ndarray,
               length: np.ndarray, t_lo: np.ndarray, t_hi: np.ndarray, gi: np.ndarray,
               bi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Narrow phase: of the (segment gi, box bi) pairs, those that cross (a slab test in the
    box frame; axis-aligned boxes in the world frame): (segment, box, chord [m])."""
    idx = scene.box_index
    q0 = p0[gi] - idx.center[bi]
    h = idx.half_aligned[bi]
    inv = inv_seg[gi]
    rot = ~idx.aligned[bi]
    if rot.any():
        Rb = scene.box_R[bi[rot]]  # (P', 3, 3)
        q0[rot] = np.einsum("pkj,pk->pj", Rb, q0[rot])
        dq = np.einsum("pkj,pk->pj", Rb, seg[gi[rot]])
        with np.errstate(divide="ignore", invalid="ignore"):
            inv[rot] = 1.0 / np.where(np.abs(dq) < 1e-15, 1e-15, dq)
    ta = (-h - q0) * inv
    tb = (h - q0) * inv
    lo, hi = np.minimum(ta, tb), np.maximum(ta, tb)
    tmin = np.maximum(np.maximum(lo[:, 0], lo[:, 1]), lo[:, 2])
    tmax = np.minimum(np.minimum(hi[:, 0], hi[:, 1]), hi[:, 2])
    enter = np.maximum(tmin, t_lo[gi])
    leave = np.minimum(tmax, t_hi[gi])
    hit = np.flatnonzero(leave > enter)
    gi, bi = gi[hit], bi[hit]
    return gi, bi, (leave[hit] - enter[hit]) * length[gi]


def _accumulate(scene: RadioScene, gk: np.ndarray, mk: np.ndarray, ck: np.ndarray,
                freq_hz: np.ndarray, out_log: np.ndarray, out_arg: np.ndarray) -> None:
    """Add the log-magnitude and phase of the slab transmissions of crossings (segment gk,
    material mk, chord ck [m]) into out_log, out_arg (S,), in the crossings' order."""
    if gk.size == 0:
        return
    f_u, f_inv = np.unique(freq_hz[gk], return_inverse=True)
    eps = eps_table(scene, f_u)[f_inv.reshape(-1), mk]
    _, _, T, _ = slab(eps, np.ones_like(ck), ck, freq_hz[gk])
    T = np.where(np.abs(T) > 0, T, 1e-300)
    np.add.at(out_log, gk, np.log(np.abs(T)))
    np.add.at(out_arg, gk, np.angle(T))
