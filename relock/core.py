"""``locate``: read table -> estimates table (per antenna, plus fused), all tags batched.

Pipeline: per (tag, antenna, frequency) track unwrap (``relock.unwrap``) -> one problem per
(tag, antenna) with a shared position and one offset per segment (``relock.problems``) ->
batched LM (``relock.fit``, ``relock.solver``) with a closed-form / boresight initial point
(``relock.initial``) and a half-space check -> refine (re-unwrap against the model, trim
outliers, re-solve) -> covariance, CI95 and status (``relock.reliability``) -> fusion across
antennas (``relock.fusion``: "kmeans", or the "joint" solve of ``relock.joint``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import numpy as np

from relock.basin import checked_solve
from relock.config import (
    CI_METHODS,
    METHODS,
    TAG_SIDES,
    LocateConfig,
    LocateError,
    method_defaults,
    paper_config,
)
from relock.fit import SolveOutput, main_offset, solve_problems, solve_rows
from relock.fusion import fuse_candidates
from relock.initial import initial_frames
from relock.io import EstimateTable, ReadTable
from relock.joint import TagRows, joint_estimates, prior_bounds
from relock.primitives import Z95
from relock.problems import Prepared, prepare
from relock.reliability import (
    NO_CI_STATUSES,
    RELIABLE_STATUSES,
    ci_and_cov,
    prior_range_ci,
    reliable_rows,
    status_of,
)
from relock.sides import TagSides, known_side_start, pair_sides, problem_sides
from relock.wrapped import rescue_rows

__all__ = ["FUSE_METHODS", "METHODS", "LocateConfig", "LocateError", "locate"]


FUSE_METHODS = ("joint", "kmeans", "exhaustive", "none")


def locate(table: ReadTable, *, method: str = "ours", fuse: str | None = None,
           ci_threshold_m: float = 1.0, ci_method: str | None = None,
           config: LocateConfig | None = None, tag_side: str | TagSides | None = None,
           floor_z_m: float | None = None, tag_z_m: float | None = None) -> EstimateTable:
    """Localise every tag of ``table``: one row per (tag, antenna), plus a "fused" row per tag
    unless ``fuse="none"``. Per-tag problems go to ``status``; other tags are unaffected.

    method: "ours" (default: joint fusion, calibrated CI, one offset per heading sector, the
    basin check) or "paper" (the paper's whole method: per-antenna fits, plain CI, k-means
    fusion, no lack-of-fit test, no floor, no sectors; ``config`` then loses what the paper
    does not have, ``relock.config.paper_config``). fuse: "joint" (one position for all
    antennas' tracks), "kmeans" (the paper's clustering of mirrored per-antenna candidates),
    "exhaustive" (minimum-total-distance combination) or "none"; default: the method's.
    ci_threshold_m: reliable iff all three CI95 half-widths <= this [m]. ci_method: "paper"
    (sigma^2 (J^T J)^-1) or "calibrated" (relock.calibration); default: the method's.

    Priors a user knows (each overrides ``config``'s): ``tag_side`` "below"/"above" (the
    tags lie below / above every antenna's height), or per tag a mapping tag id -> side or
    tag id -> {antenna id -> side} (``relock.sides``: the paper's known half-space; pairs it
    does not name keep the tilt rule; not with ``fuse="joint"`` or ``tag_z_m``),
    ``floor_z_m`` (no tag below it; not given: z = 0 when every antenna is above it,
    ``LocateConfig.floor_auto``), ``tag_z_m`` (every tag at this height: z fixed, the
    status says "z_given").
    """
    fuse_d, ci_d = method_defaults(method)
    fuse = fuse_d if fuse is None else fuse
    ci_method = ci_d if ci_method is None else ci_method
    side_map = tag_side if isinstance(tag_side, Mapping) else None
    one_side = None if isinstance(tag_side, Mapping) else tag_side
    cfg = _with_priors(config or LocateConfig(), method, one_side, floor_z_m, tag_z_m)
    cfg = resolve_floor(cfg, table)
    if fuse not in FUSE_METHODS:
        raise LocateError(f"fuse={fuse!r}; allowed: {', '.join(FUSE_METHODS)}")
    if side_map is not None and (fuse == "joint" or cfg.tag_z_m is not None):
        raise LocateError("tag_side as a mapping (a side per tag) works with the per-antenna "
                          "fits; allowed with it: fuse kmeans, exhaustive or none, no tag_z_m")
    pair_side = None if side_map is None else pair_sides(
        side_map, np.unique(table.tag), np.unique(table.antenna))   # (nT * nA,) as prepare's
    if ci_method not in CI_METHODS:
        raise LocateError(f"ci_method={ci_method!r}; allowed: {', '.join(CI_METHODS)}")
    if not (0 < ci_threshold_m < np.inf):
        raise LocateError(f"ci_threshold_m={ci_threshold_m}; allowed: a finite number > 0 "
                          "metres (an infinite threshold would call an infinite CI reliable)")
    if len(table) == 0:
        z = np.zeros(0)
        return EstimateTable(tag=z.astype(str), antenna=z.astype(str), x=z, y=z, z=z, offset=z,
                             ci_x=z, ci_y=z, ci_z=z, n_reads=z.astype(np.int64),
                             rms_residual=z, reliable=z.astype(bool), status=z.astype(str))
    pr = prepare(table, cfg)
    hs, zb = prior_bounds(pr.probs.G, cfg)
    if pair_side is None:
        out = solve_problems(pr.probs, cfg.solver, halfspace=hs, z_bounds=zb)
    else:
        side = problem_sides(pair_side, pr.prob_of_pair, pr.probs.G)
        st, hs = known_side_start(initial_frames(pr.probs, cfg.solver), side, hs)
        out = solve_problems(pr.probs, cfg.solver, halfspace=hs, z_bounds=zb, initial=st)
        given = (np.zeros(side.size, bool) if out.side_given is None else out.side_given)
        out = dataclasses.replace(out, side_given=given | (side != 0),
                                  horizontal=out.horizontal & (side == 0))
    out, ci, status = _checked(pr, out, cfg, ci_method, hs, zb, ci_threshold_m)
    per = _antenna_rows(pr, out, ci, status, ci_threshold_m)
    nT, nA = pr.tags.size, pr.ants.size
    ti, ai = pr.present // nA, pr.present % nA
    rows: dict[str, list[np.ndarray]] = {k: [] for k in (
        "tag", "antenna", "x", "y", "z", "offset", "ci_x", "ci_y", "ci_z", "n_reads",
        "rms_residual", "reliable", "status")}
    if fuse == "none":
        _append(rows, pr.tags[ti], pr.ants[ai], per)
    elif fuse in ("kmeans", "exhaustive"):
        _append(rows, pr.tags[ti], pr.ants[ai], per)
        _append(rows, pr.tags, np.full(nT, "fused"),
                _fused_rows(pr, out, per, fuse, ci_threshold_m))
    else:
        # padded per-tag arrays over antennas: estimates, their antenna heights and whether
        # the antenna's own fit exists and is not "lack_of_fit"
        Pp = np.full((nT, nA, 3), np.nan)
        Hp = np.full((nT, nA), np.nan)
        Fp = np.zeros((nT, nA), bool)
        Pp[ti, ai] = per.x
        Hp[ti, ai] = _per_pair(pr, out.height_m, np.nan)
        Fp[ti, ai] = np.isfinite(per.rms) & (per.status != "lack_of_fit")
        fused = joint_estimates(cfg, table, pr.uw, pr.seg_pair, pr.bad_pair, nT, nA, Pp, Hp,
                                Fp, ci_threshold_m, ci_method)
        if ci_method == "calibrated" and cfg.tag_z_m is None and cfg.infer_side:
            per = _infer_sides(pr, out, per, fused, cfg, ci_method, ci_threshold_m)
        if cfg.wrapped.enabled:
            fused = rescue_rows(cfg, table, pr, fused, ci_threshold_m, ci_method)
        _append(rows, pr.tags[ti], pr.ants[ai], per)
        _append(rows, pr.tags, np.full(nT, "fused"), fused)
    cols = {k: np.concatenate(v) if v else np.zeros(0) for k, v in rows.items()}
    order = np.lexsort((cols["antenna"] == "fused", cols["antenna"], cols["tag"]))
    cols = {k: v[order] for k, v in cols.items()}
    return EstimateTable(**cols)


def _checked(pr: Prepared, out: SolveOutput, cfg: LocateConfig, ci_method: str,
             hs: np.ndarray | None, zb: np.ndarray | None, thr: float
             ) -> tuple[SolveOutput, np.ndarray, np.ndarray]:
    """The per-antenna solve's CI95 (G, 3) [m] and status (G,), with the calibrated CI's
    basin check (``relock.basin.checked_solve``) on the rows it would call reliable."""
    def assess(o: SolveOutput) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        ci, cov = ci_and_cov(o, cfg, ci_method)
        return ci, cov, status_of(o, cfg)

    if ci_method != "calibrated":
        ci, _, status = assess(out)
        return out, ci, status
    out, ci, _, status = checked_solve(
        out, cfg, thr, np.ones(pr.probs.G, bool) if hs is None else hs, zb, assess,
        lambda p0, rows: solve_rows(pr.probs, cfg.solver, out, rows, p0, hs, zb),
        lambda st, c: reliable_rows(st, c, thr))
    return out, prior_range_ci(out, ci, cfg), status


def _infer_sides(pr: Prepared, out: SolveOutput, per: TagRows, fused: TagRows,
                 cfg: LocateConfig, ci_method: str, thr: float) -> TagRows:
    """Per-antenna rows whose side of their antenna's height no prior gave, where the joint
    row decides it (its z interval lies on one side of that height): solved again on that
    side (z bounded by the height), their CI without the mirror, status "side_inferred".
    One antenna cannot tell z from its mirror; the other antennas' heights can."""
    G = pr.probs.G
    if G == 0:
        return per
    nA = pr.ants.size
    pair_of = np.full(G, -1)
    has = pr.prob_of_pair[pr.present] >= 0
    pair_of[pr.prob_of_pair[pr.present][has]] = pr.present[has]
    tag_of = pair_of // nA
    zf, czf = fused.x[tag_of, 2], fused.ci[tag_of, 2]
    ok_f = np.isin(fused.status[tag_of], RELIABLE_STATUSES) & np.isfinite(czf)
    h = out.height_m
    given = np.zeros(G, bool) if out.side_given is None else out.side_given
    side = np.sign(zf - h)
    sel = (ok_f & ~given & (np.abs(zf - h) > czf) & np.all(np.isfinite(out.lm.p), axis=1)
           & np.isin(status_of(out, cfg), RELIABLE_STATUSES + ("wrong_half_space",)))
    if not sel.any():
        return per
    p0 = out.lm.p.copy()
    flip = sel & (np.sign(p0[:, 2] - h) != side)
    p0[flip, 2] = 2.0 * h[flip] - p0[flip, 2]             # start on the side decided
    zb = np.tile(np.array([-np.inf, np.inf]), (G, 1))
    zb[sel & (side > 0), 0] = h[sel & (side > 0)]
    zb[sel & (side < 0), 1] = h[sel & (side < 0)]
    hs = ~sel                                             # the tilt rule: not for these
    out2 = solve_problems(pr.probs, cfg.solver, halfspace=hs, z_bounds=zb, p_init=p0)
    given2 = (np.zeros(G, bool) if out2.side_given is None else out2.side_given) | sel
    out2 = dataclasses.replace(out2, side_given=given2, horizontal=out2.horizontal & ~sel)
    out2, ci2, st2 = _checked(pr, out2, cfg, ci_method, hs, zb, thr)
    st2 = np.asarray(st2, dtype=object)
    st2[sel & np.isin(st2, RELIABLE_STATUSES)] = "side_inferred"
    new = _antenna_rows(pr, out2, ci2, st2, thr)
    take = np.zeros(pr.present.size, bool)
    take[has] = sel[pr.prob_of_pair[pr.present][has]]
    return TagRows(**{f.name: np.where(take.reshape((-1,) + (1,) * (getattr(per, f.name).ndim - 1)),
                                       getattr(new, f.name), getattr(per, f.name))
                      for f in dataclasses.fields(TagRows)})


def resolve_floor(cfg: LocateConfig, table: ReadTable) -> LocateConfig:
    """``cfg`` with ``floor_auto`` resolved: no floor and no tag height given, every read's
    antenna above z = 0: the floor is z = 0 (a ground robot's world frame); else none."""
    if cfg.floor_z_m is not None or not cfg.floor_auto or cfg.tag_z_m is not None:
        return dataclasses.replace(cfg, floor_auto=False)
    pos = np.asarray(table.antenna_pos_m)
    above = bool(pos.shape[0]) and bool(np.all(pos[:, 2] > 0.0))
    return dataclasses.replace(cfg, floor_z_m=0.0 if above else None, floor_auto=False)


def _with_priors(cfg: LocateConfig, method: str, tag_side: str | None,
                 floor_z_m: float | None, tag_z_m: float | None) -> LocateConfig:
    """``cfg`` with the method's settings and the priors given applied."""
    if tag_side not in TAG_SIDES:
        raise LocateError(f"tag_side={tag_side!r}; allowed: below, above, a mapping tag id -> "
                          "side or tag id -> {antenna id -> side} (or None)")
    if method == "paper" and (floor_z_m is not None or tag_z_m is not None):
        raise LocateError("method='paper' has no floor or tag-height prior (the paper's "
                          "whole method knows only the half-space); allowed: tag_side")
    if tag_side is not None:
        cfg = dataclasses.replace(cfg, solver=dataclasses.replace(cfg.solver,
                                                                  tag_side=tag_side))
    if floor_z_m is not None or tag_z_m is not None:
        cfg = dataclasses.replace(
            cfg, floor_z_m=cfg.floor_z_m if floor_z_m is None else floor_z_m,
            tag_z_m=cfg.tag_z_m if tag_z_m is None else tag_z_m)
    return paper_config(cfg) if method == "paper" else cfg


def _per_pair(pr: Prepared, values: np.ndarray, fill: float) -> np.ndarray:
    """(P, ...) per present (tag, antenna) pair: ``values`` (G, ...) of its problem, ``fill``
    where the pair has none."""
    ps = pr.prob_of_pair[pr.present]
    okp = ps >= 0
    out = np.full((pr.present.size,) + values.shape[1:], fill)
    out[okp] = values[ps[okp]]
    return out


def _antenna_rows(pr: Prepared, out: SolveOutput, ci: np.ndarray, status: np.ndarray,
                  thr: float) -> TagRows:
    """One row per (tag, antenna) pair present in the table (``Prepared.present``)."""
    P = pr.present.size
    st = np.full(P, "too_few_reads", dtype=object)
    st[pr.bad_pair[pr.present]] = "time_backwards"
    ps = pr.prob_of_pair[pr.present]
    okp = ps >= 0
    st[okp] = status[ps[okp]]
    x = _per_pair(pr, out.lm.p, np.nan)
    cip = _per_pair(pr, ci, np.inf)
    nr = pr.n_pair_reads[pr.present].astype(np.int64)
    nr[okp] = out.n_reads[ps[okp]]
    rms = _per_pair(pr, np.sqrt(out.lm.cost / np.maximum(out.n_reads, 1)), np.nan)
    rel = reliable_rows(st, cip, thr)
    # no position where there is no solution (a non-converged LM iterate is not one, also
    # where the status names the cause, "sparse_reads")
    unconv = _per_pair(pr, (~out.lm.converged).astype(float), 0.0) > 0
    unsolved = np.isin(st, ("too_few_reads", "time_backwards", "not_converged")) | unconv
    x[unsolved] = np.nan
    cip[unsolved | np.isin(st, NO_CI_STATUSES)] = np.inf
    return TagRows(x=x, ci=cip, offset=_per_pair(pr, main_offset(out), np.nan), n_reads=nr,
                   rms=rms, reliable=rel, status=st)


def _fused_rows(pr: Prepared, out: SolveOutput, per: TagRows, method: str, thr: float
                ) -> TagRows:
    """One "fused" row per tag from the reliable per-antenna rows (``relock.fusion``)."""
    nT, nA = pr.tags.size, pr.ants.size
    ti, ai = pr.present // nA, pr.present % nA
    Pp = np.full((nT, nA, 3), np.nan)
    Cp = np.full((nT, nA, 3, 3), np.inf)
    Hp = np.full((nT, nA), np.nan)
    valid = np.zeros((nT, nA), bool)
    Pp[ti, ai] = per.x
    Cp[ti, ai] = _per_pair(pr, out.cov.cov_p, np.inf)
    Hp[ti, ai] = _per_pair(pr, out.height_m, np.nan)
    valid[ti, ai] = per.reliable
    fz = fuse_candidates(Pp, Hp, Cp, valid, method=method)
    fci = Z95 * np.sqrt(np.diagonal(fz.cov, axis1=1, axis2=2))
    fci = np.where(np.isfinite(fci), fci, np.inf)
    fst = np.where(fz.n_used > 0, "ok", "no_reliable_antenna").astype(object)
    frel = (fz.n_used > 0) & np.all(fci <= thr, axis=1)
    fn = np.bincount(pr.tag_i, minlength=nT).astype(np.int64)
    return TagRows(x=fz.p, ci=fci, offset=np.full(nT, np.nan), n_reads=fn,
                   rms=np.full(nT, np.nan), reliable=frel, status=fst)


def _append(rows: dict[str, list[np.ndarray]], tag: np.ndarray, ant: np.ndarray,
            r: TagRows) -> None:
    rows["tag"].append(np.asarray(tag, str))
    rows["antenna"].append(np.asarray(ant, str))
    for j, name in enumerate(("x", "y", "z")):
        rows[name].append(r.x[:, j])
        rows["ci_" + name].append(r.ci[:, j])
    rows["offset"].append(r.offset)
    rows["n_reads"].append(np.asarray(r.n_reads, np.int64))
    rows["rms_residual"].append(r.rms)
    rows["reliable"].append(np.asarray(r.reliable, bool))
    rows["status"].append(np.asarray(r.status, str))
