"""Solve a ``ProblemSet``: initial point, LM, half-space check, refinement and covariance."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np

from relock.backend import use_numba
from relock.config import SolverConfig
from relock.initial import Start, initial_frames
from relock.primitives import nan_to_num
from relock.problems import ProblemSet, in_front
from relock.solver import (
    Covariance,
    LMResult,
    covariance,
    lm_solve,
    robust_sigma,
    wrapped_offset,
)
from relock.unwrap import reunwrap_to_model


@dataclass(frozen=True)
class SolveOutput:
    """Per-problem solution of a ProblemSet."""

    lm: LMResult
    cov: Covariance
    probs: ProblemSet          # the reads finally used (after trimming)
    height_m: np.ndarray       # (G,) mean antenna height [m]
    side: np.ndarray           # (G,) +1 above / -1 below the antenna height
    horizontal: np.ndarray     # (G,) bool: side was assumed (horizontal boresight)
    wrong_side: np.ndarray     # (G,) bool: solution stayed in the wrong half-space
    behind: np.ndarray         # (G,) bool: behind the antenna plane for most reads
    n_reads: np.ndarray        # (G,) reads used
    side_given: np.ndarray | None = None  # (G,) bool: side from the configured
    fixed_z: np.ndarray | None = None     # (G,) bool: z fixed by a zero-width z bound


def solve_problems(probs: ProblemSet, cfg: SolverConfig, p_init: np.ndarray | None = None,
                   halfspace: np.ndarray | None = None,
                   z_bounds: np.ndarray | None = None, initial: Start | None = None
                   ) -> SolveOutput:
    """Initial point, LM, half-space check, refinement and covariance for a ProblemSet.

    ``p_init`` (G, 3) overrides the boresight initial point where finite; ``halfspace``
    (G,) bool says where the tilt half-space rule is enforced (default everywhere);
    ``z_bounds`` (G, 2) [m] constrains z (see ``lm_solve``). ``initial``: the result of
    ``initial_frames(probs, cfg)`` when already computed (not modified).
    """
    st = _start(probs, cfg, p_init, initial)
    hs = np.ones(probs.G, bool) if halfspace is None else np.asarray(halfspace, bool)
    res = lm_solve(probs.pseg, probs.seg, probs.pos, probs.k, probs.y, st.p0, cfg=cfg,
                   frames=st.frames, z_bounds=z_bounds, groups=probs.group)
    res = _fix_mirror(probs, res, st.height_m, st.side, hs, cfg, st.frames, z_bounds)
    # p - a per read, for the numpy passes (the compiled ones form it on the fly)
    D = None if use_numba(cfg.backend) else _offsets(res.p, probs)
    if cfg.refine:
        probs, res, D = _refine(probs, res, D, st, hs, cfg, z_bounds)
    return _output(probs, res, D, st, hs, cfg, z_bounds)


def _start(probs: ProblemSet, cfg: SolverConfig, p_init: np.ndarray | None,
           initial: Start | None) -> Start:
    """``initial`` (its p0 copied) or ``initial_frames``, with p_init where finite."""
    use = None if p_init is None else np.all(np.isfinite(p_init), axis=1)
    if initial is not None:
        st = initial._replace(p0=initial.p0.copy())
    elif use is not None and use.all():       # every start given: no boresight start needed
        st = initial_frames(probs, cfg, p_given=p_init)
    else:
        st = initial_frames(probs, cfg)
    if p_init is not None:
        st.p0[use] = p_init[use]
    return st


def _refine(probs: ProblemSet, res: LMResult, D: np.ndarray | None, st: Start,
            hs: np.ndarray, cfg: SolverConfig, z_bounds: np.ndarray | None
            ) -> tuple[ProblemSet, LMResult, np.ndarray | None]:
    """Re-unwrap against the model (a read moved to another 2pi (pi) branch), trim reads
    beyond ``outlier_k`` robust sigmas (and ``outlier_floor_rad``), re-solve the touched
    problems. D (3, M): p - a per read [m] (None: the compiled pass). Returns the reads
    used, the solution, its D."""
    G = probs.G
    if D is None:
        from relock.kernels import refine_marks

        keep, y2, touched = refine_marks(res.p, res.c, probs.pos, probs.k, probs.y,
                                         probs.phase_w, probs.flip, probs.seg, probs.pseg, G,
                                         float(cfg.outlier_k), float(cfg.outlier_floor_rad))
    else:
        g = probs.pseg[probs.seg]
        pred = probs.k * np.maximum(np.sqrt((D * D).sum(axis=0)), 1e-12) + res.c[probs.seg]
        y2 = reunwrap_to_model(probs.phase_w, pred, probs.flip)
        r2 = pred - y2
        s_rob = robust_sigma(r2, g, G)
        thr = np.maximum(cfg.outlier_k * s_rob, cfg.outlier_floor_rad)
        keep = np.abs(r2) <= thr[g]
        jumped = np.abs(y2 - probs.y) > 1.0      # a read moved to another 2pi (pi) branch
        y2 = np.where(jumped, y2, probs.y)
        touched = np.bincount(g, (~keep) | jumped, G) > 0
    if not touched.any():
        return probs, res, D
    # re-solve only the touched problems; segment ids survive for non-empty segments
    seg_keep = np.unique(probs.seg[keep])
    probs = probs.select_reads(keep, y=y2)
    c_old = res.c[seg_keep]
    fr = st.frames
    new = lm_solve(probs.pseg, probs.seg, probs.pos, probs.k, probs.y, res.p,
                   c0=c_old, cfg=cfg, active=touched, frames=fr, z_bounds=z_bounds,
                   groups=probs.group)
    res = LMResult(p=new.p, c=new.c, cost=np.where(touched, new.cost, res.cost),
                   converged=np.where(touched, new.converged, res.converged),
                   n_iter=res.n_iter + new.n_iter,
                   **_merge_gram(res, new, touched, probs.pseg, seg_keep))
    # the re-solved problems only (a problem's solution must not depend on whether another
    # problem of the batch was touched)
    res = _fix_mirror(probs, res, st.height_m, st.side, hs & touched, cfg, fr, z_bounds)
    return probs, res, None if D is None else _offsets(res.p, probs)


def _output(probs: ProblemSet, res: LMResult, D: np.ndarray | None, st: Start,
            hs: np.ndarray, cfg: SolverConfig, z_bounds: np.ndarray | None = None
            ) -> SolveOutput:
    """Covariance and the half-space and in-front checks of a solution (a zero-width z
    bound fixes z: its covariance is that of x and y alone, z's is 0). D: p - a per read
    or None (unused here: the in-front check forms it per side)."""
    G = probs.G
    h, side, horizontal = st.height_m, st.side, st.horizontal
    fixed = fixed_z_of(z_bounds, G)
    cov = covariance(probs.pseg, probs.seg, probs.pos, probs.k, probs.y, res, cfg,
                     fixed_z=fixed)
    wrong = hs & (side * (res.p[:, 2] - h) < 0)
    gr = probs.pseg[probs.seg]
    # a patch antenna reads from the side its boresight faces: an estimate behind the
    # antenna plane for most of its reads is a wrong branch of the cost, not a location
    n_reads = np.bincount(gr, minlength=G)
    # (p - a) . boresight < 0 for most reads of a side the antennas read it from
    behind = ~in_front(probs, nan_to_num(res.p), backend=cfg.backend)
    known = cfg.tag_side is not None
    assumed = horizontal & hs & (cfg.horizontal_side is None) & (not known)
    return SolveOutput(lm=res, cov=cov, probs=probs, height_m=h, side=side,
                       horizontal=assumed, wrong_side=wrong, n_reads=n_reads, behind=behind,
                       side_given=(horizontal & hs & (cfg.horizontal_side is not None))
                       | (hs & known), fixed_z=fixed)


def fixed_z_of(z_bounds: np.ndarray | None, G: int) -> np.ndarray:
    """(G,) bool: the z bound (G, 2) [m] has zero width (z fixed, e.g. ``tag_z_m``)."""
    if z_bounds is None:
        return np.zeros(G, bool)
    zb = np.asarray(z_bounds, float)
    return np.isfinite(zb[:, 0]) & (zb[:, 0] == zb[:, 1])


def _offsets(p: np.ndarray, probs: ProblemSet) -> np.ndarray:
    """p - a per read (3, M) [m]; reads grouped by problem (as ``lm_solve`` requires)."""
    n = np.bincount(probs.pseg, weights=np.bincount(probs.seg, minlength=probs.pseg.size),
                    minlength=probs.G).astype(np.int64)
    D = np.empty((3, probs.seg.size))
    for j in range(3):                       # 1-D passes
        np.subtract(np.repeat(p[:, j], n), probs.pos[:, j], out=D[j])
    return D


def _fix_mirror(probs: ProblemSet, res: LMResult, h: np.ndarray, side: np.ndarray,
                hs: np.ndarray, cfg: SolverConfig,
                frames: tuple[np.ndarray, ...] | None = None,
                z_bounds: np.ndarray | None = None) -> LMResult:
    """Re-solve from the mirror point (about the antenna height) where the tilt says the
    solution is on the wrong side."""
    wrong = hs & (side * (res.p[:, 2] - h) < 0)
    if not wrong.any():
        return res
    pm = res.p.copy()
    pm[wrong, 2] = 2.0 * h[wrong] - pm[wrong, 2]
    r2 = lm_solve(probs.pseg, probs.seg, probs.pos, probs.k, probs.y, pm, c0=None, cfg=cfg,
                  active=wrong, frames=frames, z_bounds=z_bounds, groups=probs.group)
    w = wrong
    ws = w[probs.pseg]
    p = np.where(w[:, None], r2.p, res.p)
    c = np.where(ws, r2.c, res.c)
    return LMResult(p=p, c=c, cost=np.where(w, r2.cost, res.cost),
                    converged=np.where(w, r2.converged, res.converged),
                    n_iter=res.n_iter + r2.n_iter,
                    **_merge_gram(res, r2, w, probs.pseg))


def _merge_gram(old: LMResult, new: LMResult, take: np.ndarray, pseg: np.ndarray,
                seg_old: np.ndarray | None = None) -> dict[str, np.ndarray | None]:
    """LMResult Gram fields: ``new``'s for problems ``take`` (G,), ``old``'s elsewhere;
    ``seg_old`` (S_new,): the index in ``old`` of each segment of ``new`` (default: same)."""
    if old.jtj is None or new.jtj is None or old.jsum is None or new.jsum is None:
        return {"jtj": None, "jsum": None}
    js_old = old.jsum if seg_old is None else old.jsum[seg_old]
    return {"jtj": np.where(take[:, None, None], new.jtj, old.jtj),
            "jsum": np.where(take[pseg][:, None], new.jsum, js_old)}


def main_offset(out: SolveOutput) -> np.ndarray:
    """(G,) wrapped offset [rad] of each problem's segment with the most reads."""
    pr = out.probs
    G = pr.G
    cnt = np.bincount(pr.seg, minlength=pr.pseg.size)
    order = np.lexsort((-cnt, pr.pseg))
    first = np.full(G, -1)
    ps = pr.pseg[order]
    isfirst = np.ones(order.size, bool)
    isfirst[1:] = ps[1:] != ps[:-1]
    first[ps[isfirst]] = order[isfirst]
    off = np.full(G, np.nan)
    okg = first >= 0
    off[okg] = wrapped_offset(out.lm.c[first[okg]])
    return off


_R = TypeVar("_R", LMResult, Covariance)
#: the fields of ``LMResult`` and ``Covariance`` with one entry per segment (the others with
#: one per problem, but ``n_iter``)
_SEGMENT_FIELDS = {"c", "jsum", "var_c", "cov_pc"}


def merge_rows(base: SolveOutput, sub: SolveOutput, rows: np.ndarray) -> SolveOutput:
    """``base`` (G problems) with the problems ``rows`` (sorted indices or a (G,) bool mask)
    replaced by ``sub``'s: either a solve of ``base.probs.take_problems(rows)``-like
    problems (len(rows) of them, in that order) or of all G (then its ``rows`` are taken).
    Reads, segments and every per-problem and per-segment result follow their problem."""
    pa, pb = base.probs, sub.probs
    G = pa.G
    rows = np.flatnonzero(rows) if np.asarray(rows).dtype == bool else \
        np.asarray(rows, np.int64)
    if pb.G == G and rows.size != G:               # a full solve: take its rows
        sub = _take_rows(sub, rows)
        pb = sub.probs
    inb = np.zeros(G, bool)
    inb[rows] = True
    keep_a = ~inb[pa.pseg]                          # (S_a,) base segments kept
    seg_g = np.concatenate([pa.pseg[keep_a], rows[pb.pseg]])
    seg_src = np.concatenate([np.flatnonzero(keep_a), pa.pseg.size + np.arange(pb.pseg.size)])
    order = np.argsort(seg_g, kind="stable")        # new segment j: seg_src[order[j]]
    new_id = np.empty(pa.pseg.size + pb.pseg.size, np.int64)
    new_id[seg_src[order]] = np.arange(order.size)
    ra = keep_a[pa.seg]
    rseg = np.concatenate([new_id[pa.seg[ra]], new_id[pa.pseg.size + pb.seg]])
    rord = np.argsort(rseg, kind="stable")

    def reads(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.concatenate([a[ra], b])[rord]

    probs = ProblemSet(pseg=seg_g[order], seg=rseg[rord], pos=reads(pa.pos, pb.pos),
                       bore=reads(pa.bore, pb.bore), k=reads(pa.k, pb.k), y=reads(pa.y, pb.y),
                       phase_w=reads(pa.phase_w, pb.phase_w), flip=reads(pa.flip, pb.flip),
                       t_s=reads(pa.t_s, pb.t_s), G=G, group=pa.group)

    def per_problem(a: np.ndarray | None, b: np.ndarray | None) -> np.ndarray | None:
        if a is None or b is None:
            return None
        out = np.array(a, copy=True)
        out[rows] = b
        return out

    def per_segment(a: np.ndarray | None, b: np.ndarray | None) -> np.ndarray | None:
        if a is None or b is None:
            return None
        return np.concatenate([a[keep_a], b])[order]

    def merged(a: _R, b: _R) -> _R:
        kw: dict[str, Any] = {}
        for f in dataclasses.fields(a):
            va, vb = getattr(a, f.name), getattr(b, f.name)
            if f.name == "n_iter":
                kw[f.name] = max(int(va), int(vb))
            elif f.name in _SEGMENT_FIELDS:
                kw[f.name] = per_segment(va, vb)
            else:
                kw[f.name] = per_problem(va, vb)
        return dataclasses.replace(a, **kw)

    out_kw: dict[str, Any] = {f.name: per_problem(getattr(base, f.name), getattr(sub, f.name))
              for f in dataclasses.fields(base) if f.name not in ("lm", "cov", "probs")}
    return dataclasses.replace(base, lm=merged(base.lm, sub.lm), cov=merged(base.cov, sub.cov),
                               probs=probs, **out_kw)


def _take_rows(out: SolveOutput, rows: np.ndarray) -> SolveOutput:
    """The problems ``rows`` (sorted indices) of ``out`` alone, renumbered."""
    pr = out.probs
    mine = np.zeros(pr.G, bool)
    mine[rows] = True
    segs = mine[pr.pseg]

    def pick(name: str, v: Any) -> Any:
        if v is None or name == "n_iter":
            return v
        return v[segs] if name in _SEGMENT_FIELDS else v[rows]

    def sub(a: _R) -> _R:
        return dataclasses.replace(a, **{f.name: pick(f.name, getattr(a, f.name))
                                         for f in dataclasses.fields(a)})

    kw = {f.name: pick(f.name, getattr(out, f.name)) for f in dataclasses.fields(out)
          if f.name not in ("lm", "cov", "probs")}
    return dataclasses.replace(out, lm=sub(out.lm), cov=sub(out.cov),
                               probs=pr.take_problems(rows), **kw)


def solve_rows(probs: ProblemSet, cfg: SolverConfig, base: SolveOutput, rows: np.ndarray,
               p_init: np.ndarray, halfspace: np.ndarray | None = None,
               z_bounds: np.ndarray | None = None) -> SolveOutput:
    """``base`` (a solve of ``probs``) with the problems ``rows`` ((G,) bool or sorted
    indices) solved again from ``p_init`` (G, 3) [m] (``solve_problems`` on those problems
    alone: each problem's solve is its own, so the others keep theirs)."""
    rows = np.flatnonzero(rows) if np.asarray(rows).dtype == bool else \
        np.asarray(rows, np.int64)
    if rows.size == 0:
        return base
    hs = None if halfspace is None else np.asarray(halfspace, bool)[rows]
    zb = None if z_bounds is None else np.asarray(z_bounds, np.float64)[rows]
    sub = solve_problems(probs.take_problems(rows), cfg, p_init=np.asarray(p_init)[rows],
                         halfspace=hs, z_bounds=zb)
    return merge_rows(base, sub, rows)
