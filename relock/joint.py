"""The joint fit: one problem per tag with every segment of its (good) antennas."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from relock.autocorrelation import track_tau
from relock.backend import use_numba
from relock.basin import CHI2_1_95, checked_solve
from relock.config import LocateConfig
from relock.fit import SolveOutput, main_offset, merge_rows, solve_problems
from relock.initial import Start, initial_frames
from relock.io import ReadTable
from relock.primitives import nan_to_num
from relock.problems import ProblemSet, build_problems, replicate
from relock.reliability import (
    NO_CI_STATUSES,
    RELIABLE_STATUSES,
    ci_and_cov,
    height_clusters,
    plausible_many,
    prior_range_ci,
    reliable_rows,
    side_constraint,
    status_of,
    z_bounds_of,
)
from relock.solver import lm_solve
from relock.unwrap import Unwrapped


def _projected_cost(probs: ProblemSet, p: np.ndarray) -> np.ndarray:
    """(G,) least-squares cost at positions p (G, 3) with every segment offset at its best."""
    G, S = probs.G, probs.pseg.size
    g = probs.pseg[probs.seg]
    v = p[g] - probs.pos
    r = probs.k * np.sqrt(np.einsum("ij,ij->i", v, v)) - probs.y
    ns = np.maximum(np.bincount(probs.seg, minlength=S), 1)
    sr = np.bincount(probs.seg, r, S)
    return np.bincount(g, r * r, G) - np.bincount(probs.pseg, sr * sr / ns, G)


def joint_start(probs: ProblemSet, cfg: LocateConfig, seeds: np.ndarray, hs: np.ndarray,
                 zb: np.ndarray | None = None, alternatives: bool = False,
                 initial: Start | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """Multi-start for the joint fit: (G, 3) the point of least cost among the plausible ones
    reached from the boresight start and the plausible ``seeds`` (K, G, 3) (per-antenna
    estimates and their mirrors; NaN = none; in front of the antennas, above the floor, on
    the known side, and at least ``joint.start_min_sep_m`` from an earlier start). Where no
    result is plausible: the boresight start's (on real data the least-cost implausible
    branch is often the farthest from the truth). ``alternatives``: LM from every distinct
    seed, plausible or not, and also return (G, 3) the least-cost minimum (above the floor,
    more than ``joint.alt_min_sep_m`` away) that fits better than the chosen one (NaN: none;
    without ``alternatives``: None). ``initial``: ``initial_frames(probs, cfg.solver)`` when
    already computed (its p0 is not modified)."""
    G = probs.G
    jc = cfg.joint
    p_def = (initial_frames(probs, cfg.solver) if initial is None else initial).p0
    starts = np.concatenate([p_def[None], seeds], axis=0)             # (K, G, 3)
    if zb is not None:
        starts[..., 2] = np.clip(starts[..., 2], zb[:, 0], zb[:, 1])
    have = np.all(np.isfinite(starts), axis=2)
    req = side_constraint(probs, cfg.solver, hs)
    some = np.flatnonzero(have[1:].any(axis=1)) + 1        # candidate starts with a seed
    if not alternatives and some.size:
        have[some] &= plausible_many(probs, nan_to_num(starts[some]), req, cfg.floor_z_m)
    for j in some.tolist():                               # loop over candidate starts only
        for i in range(j):
            near = np.linalg.norm(starts[j] - starts[i], axis=1) < jc.start_min_sep_m
            have[j] &= ~(near & have[i])
    have[0] = True
    # LM only from the default and the ``joint.top_seeds`` seeds of least joint cost (offsets
    # projected out): a per-antenna minimum that the other tracks disagree with costs more
    if starts.shape[0] > 1 + jc.top_seeds:
        cost0 = np.full(have.shape, np.inf)
        for j in range(1, starts.shape[0]):
            if have[j].any():
                cost0[j] = np.where(have[j], _projected_cost(probs, nan_to_num(starts[j])),
                                    np.inf)
        rank = np.argsort(np.argsort(cost0[1:], axis=0), axis=0)
        have[1:] &= rank < jc.top_seeds
    used = np.flatnonzero(have[1:].any(axis=1)) + 1
    none = np.full((G, 3), np.nan)
    if used.size == 0:
        return p_def, none if alternatives else None
    ks = np.concatenate([[0], used])
    K = ks.size
    hv = have[ks]
    multi = hv[1:].any(axis=0)                                        # (G,) tags with a choice
    hv[0] &= multi
    p0 = np.where(hv[..., None], starts[ks], p_def[None]).reshape(K * G, 3)
    sc = dataclasses.replace(cfg.solver, max_iter=jc.start_iter)
    zk = None if zb is None else np.concatenate([zb] * K)
    if use_numba(sc.backend):
        # the (start, problem) pairs with a start only (each problem is solved on its own:
        # the others' copies would only be carried along)
        on = np.flatnonzero(hv.ravel())
        sub = probs.gather(on % G)
        r = lm_solve(sub.pseg, sub.seg, sub.pos, sub.k, sub.y, p0[on], cfg=sc,
                     z_bounds=None if zk is None else zk[on], groups=sub.group)
        pf = p0.copy()
        if zk is not None:
            pf[:, 2] = np.clip(pf[:, 2], zk[:, 0], zk[:, 1])
        pf[on] = r.p
        cf = np.full(K * G, np.nan)
        cf[on] = r.cost
        P, cost_k = pf.reshape(K, G, 3), cf.reshape(K, G)
    else:                       # the numpy reference: K stacked copies in one solve
        rp = replicate(probs, K)
        res = lm_solve(rp.pseg, rp.seg, rp.pos, rp.k, rp.y, p0, cfg=sc, active=hv.ravel(),
                       z_bounds=zk, groups=rp.group)
        P, cost_k = res.p.reshape(K, G, 3), res.cost.reshape(K, G)
    ok = plausible_many(probs, P, req, cfg.floor_z_m)
    cost = np.where(hv & np.isfinite(cost_k), cost_k, np.inf)
    c_pl = np.where(ok, cost, np.inf)
    best = np.where(np.isfinite(c_pl).any(axis=0), np.argmin(c_pl, axis=0), 0)
    pk = P[best, np.arange(G)]
    p_out = np.where(multi[:, None], pk, p_def)
    if not alternatives:
        return p_out, None
    # a minimum that fits better than the chosen one but failed the plausibility prior
    # (e.g. "behind the antenna": back-lobe reads happen at short range)
    c_best = cost[best, np.arange(G)]
    far = np.linalg.norm(P - p_out[None], axis=2) > jc.alt_min_sep_m
    floor_ok = np.ones_like(far) if cfg.floor_z_m is None else P[..., 2] >= cfg.floor_z_m
    c_alt = np.where(far & floor_ok & np.isfinite(cost), cost, np.inf)
    a = np.argmin(c_alt, axis=0)
    better = multi & (c_alt[a, np.arange(G)] < c_best)
    return p_out, np.where(better[:, None], P[a, np.arange(G)], np.nan)


@dataclass(frozen=True)
class JointProblems:
    """One problem per solvable tag with the segments of its good antennas."""

    probs: ProblemSet
    tags: np.ndarray         # (G,) tag index of each problem
    halfspace: np.ndarray    # (G,) bool: the tilt half-space rule applies (``halfspace_rule``)
    z_bounds: np.ndarray     # (G, 2) [m] z range the known sides and the floor allow


def prior_bounds(G: int, cfg: LocateConfig) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(half-space rule mask (G,), z bounds (G, 2) [m]) the per-antenna solve of G problems
    takes from the priors: with ``tag_z_m`` z is fixed there and no half-space rule applies
    (the height is known); else (None, None), the solver's defaults."""
    if cfg.tag_z_m is None:
        return None, None
    z = float(cfg.tag_z_m)
    return np.zeros(G, bool), np.tile(np.array([z, z]), (G, 1))


def halfspace_rule(probs: ProblemSet, span_m: float) -> np.ndarray:
    """(G,) bool: the antenna heights of a problem's reads span less than ``span_m`` [m], so
    the tilt's half-space rule applies (several heights fix the side by themselves)."""
    g = probs.pseg[probs.seg]
    zmax = np.full(probs.G, -np.inf)
    zmin = np.full(probs.G, np.inf)
    np.maximum.at(zmax, g, probs.pos[:, 2])
    np.minimum.at(zmin, g, probs.pos[:, 2])
    return (zmax - zmin) < span_m


def joint_problems(uw: Unwrapped, table: ReadTable, seg_tag: np.ndarray, n_tags: int,
                   cfg: LocateConfig, min_reads: int, seg_good: np.ndarray | None = None,
                   candidates: np.ndarray | None = None) -> JointProblems:
    """Joint problems from unwrapped reads of ``table``: seg_tag (S,) tag index of each
    segment of ``uw``; ``seg_good`` (S,) bool segments to use (default all); ``candidates``
    (n_tags,) bool tags to consider (default all). A tag is solvable with at least
    ``min_reads`` reads and one residual degree of freedom."""
    good = np.ones(seg_tag.size, bool) if seg_good is None else seg_good
    n_used = np.bincount(seg_tag[uw.seg], weights=good[uw.seg], minlength=n_tags)
    n_seg = np.bincount(seg_tag, weights=good, minlength=n_tags)
    solvable = (n_used >= min_reads) & (n_used - 3 - n_seg >= 1)
    if candidates is not None:
        solvable &= candidates
    prob_of_tag = np.full(n_tags, -1)
    st_idx = np.flatnonzero(solvable)
    prob_of_tag[st_idx] = np.arange(st_idx.size)
    probs = build_problems(prob_of_tag[seg_tag], uw, table, good & solvable[seg_tag],
                           st_idx.size)
    hs = halfspace_rule(probs, cfg.joint_halfspace_span_m) | (cfg.solver.tag_side is not None)
    zb = z_bounds_of(probs, side_constraint(probs, cfg.solver, hs), cfg.floor_z_m)
    if cfg.tag_z_m is not None:          # z known: fixed there, no half-space rule
        hs = np.zeros(probs.G, bool)
        zb = np.tile(np.array([cfg.tag_z_m, cfg.tag_z_m], float), (probs.G, 1))
    return JointProblems(probs=probs, tags=st_idx, halfspace=hs, z_bounds=zb)


def joint_estimates(cfg: LocateConfig, table: ReadTable, uw: Unwrapped, seg_pair: np.ndarray,
                    bad_pair: np.ndarray, nT: int, nA: int, Pp: np.ndarray, Hp: np.ndarray,
                    Fp: np.ndarray, thr: float, ci_method: str) -> TagRows:
    """The "fused" rows of ``locate(fuse="joint")``, one per tag (nT): one problem per tag
    with every segment of its good antennas (``seg_pair`` (S,) the (tag, antenna) pair of
    each segment, ``bad_pair`` (nT * nA,) pairs whose time goes backwards), started from the
    best of the boresight start and the per-antenna estimates Pp (nT, nA, 3) and their
    mirrors about the antenna heights Hp (nT, nA). ``Fp`` (nT, nA) bool: the antenna's own
    fit exists and is not "lack_of_fit"; the joint row is "lack_of_fit" when no antenna's
    track fits the phase model on its own (the joint residuals also measure how well the
    tracks agree with each other, which pose errors spoil on a real robot; the calibrated
    CI accounts for that part)."""
    jp = joint_problems(uw, table, seg_pair // nA, nT, cfg, cfg.min_reads,
                        seg_good=~bad_pair[seg_pair])
    st_idx = jp.tags
    # seeds: every per-antenna estimate and its mirror about that antenna's height
    mir = Pp.copy()
    mir[..., 2] = 2.0 * Hp - Pp[..., 2]
    seeds = np.concatenate([Pp, mir], axis=1).transpose(1, 0, 2)[:, st_idx]  # (2A, G, 3)
    calibrated = ci_method == "calibrated"
    out, p_alt = _joint_solve(jp, cfg, seeds, calibrated)
    any_fit = np.asarray(Fp.any(axis=1))[st_idx]                       # (G,)
    if not calibrated:
        ci, _, status = _assess(out, cfg, ci_method, p_alt, any_fit, jp.z_bounds)
        return _tag_rows(nT, st_idx, out, ci, status, thr)
    alt, first = [p_alt], out

    def assess(o: SolveOutput) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return _assess(o, cfg, ci_method, alt[0], any_fit, jp.z_bounds)

    def resolve(p0: np.ndarray, rows: np.ndarray) -> SolveOutput:
        """The rows ``rows`` solved again from p0 (only those: checked_solve takes them)."""
        if alt[0] is not None:           # a moved solution: the old alternative is moot
            alt[0] = np.where(rows[:, None], np.nan, alt[0])
        return weighted_rows(jp.probs, cfg, first, rows, p0, jp.halfspace, jp.z_bounds,
                             finish=lambda o, hs: _wrong_side(o, cfg, hs))

    out, ci, _, status = checked_solve(out, cfg, thr, jp.halfspace, jp.z_bounds, assess,
                                       resolve, lambda st, c: reliable_rows(st, c, thr),
                                       centred=cfg.joint.estimate == "profile_mean")
    # the basin check's widening (and its moved point) within the priors' z range too
    ci = prior_range_ci(out, ci, cfg)
    return _tag_rows(nT, st_idx, out, ci, status, thr)


def _assess(out: SolveOutput, cfg: LocateConfig, ci_method: str, p_alt: np.ndarray | None,
            any_fit: np.ndarray, z_bounds: np.ndarray | None = None
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """CI95 (G, 3) [m], covariance (G, 3, 3) [m^2] and status (G,) of a joint solve:
    ``p_alt`` (G, 3) a better-fitting minimum the plausibility prior rejected (the CI
    covers it; NaN: none), ``any_fit`` (G,) some antenna's own fit is free of lack of fit
    (else the joint row is "lack_of_fit"); a solution its z bounds (``z_bounds`` (G, 2))
    hold against the data is "below_floor" / "wrong_half_space" (``mark_pulled``)."""
    ci, cov = ci_and_cov(out, cfg, ci_method)
    if p_alt is not None:        # the data prefer a minimum the prior rejected: cover both
        alt = np.all(np.isfinite(p_alt), axis=1)
        ci[alt] = ci[alt] + np.abs(p_alt[alt] - out.lm.p[alt])
    status = status_of(out, cfg)
    joint_lof = (status == "lack_of_fit") & any_fit
    status[joint_lof] = np.where(out.horizontal[joint_lof], "z_side_assumed", "ok")
    status[np.isin(status, RELIABLE_STATUSES) & ~any_fit] = "lack_of_fit"
    if ci_method == "calibrated":
        status = mark_pulled(status, out, cov, cfg, z_bounds)
    return ci, cov, status


def pulled_beyond_bounds(out: SolveOutput, cov: np.ndarray, cfg: LocateConfig,
                         z_bounds: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """((G,) bool below, (G,) bool above): the solution sits on its lower (upper) z bound
    and, solved again without the bounds, moves beyond it to a cost lower by more than
    chi-square(1) at 95 % of the residual variance times the calibrated-to-plain variance
    ratio along that move. The data then put the tag under the floor or on the excluded
    side of an antenna: only the prior holds it there (a wrong basin, or a tag the model
    cannot describe), so the bounded point is no location. A solution that merely touches
    its bound (a tag just below the antenna, noise pushing it up) is not."""
    G = out.probs.G
    none = np.zeros(G, bool)
    if z_bounds is None or G == 0:
        return none, none
    zb = np.asarray(z_bounds, float)
    fz = np.zeros(G, bool) if out.fixed_z is None else out.fixed_z
    z = out.lm.p[:, 2]
    at_lo = np.isfinite(zb[:, 0]) & (np.abs(z - zb[:, 0]) < 1e-6) & ~fz
    at_hi = np.isfinite(zb[:, 1]) & (np.abs(z - zb[:, 1]) < 1e-6) & ~fz
    at = at_lo | at_hi
    if not at.any():
        return none, none
    pr = out.probs
    free = lm_solve(pr.pseg, pr.seg, pr.pos, pr.k, pr.y, out.lm.p, c0=out.lm.c,
                    cfg=cfg.solver, active=at, groups=pr.group)
    d = free.p - out.lm.p
    with np.errstate(invalid="ignore", divide="ignore"):
        qa = np.einsum("gi,gij,gj->g", d, _pinv(out.cov.cov_p), d)
        qb = np.einsum("gi,gij,gj->g", d, _pinv(cov), d)
        v = np.maximum(nan_to_num(np.where(qb > 0, qa / qb, 1.0), nan=1.0), 1.0)
        gain = out.lm.cost - free.cost
        pulled = gain > CHI2_1_95 * out.cov.sigma2 * v
    return (at_lo & (free.p[:, 2] < zb[:, 0]) & pulled,
            at_hi & (free.p[:, 2] > zb[:, 1]) & pulled)


def mark_pulled(status: np.ndarray, out: SolveOutput, cov: np.ndarray, cfg: LocateConfig,
                z_bounds: np.ndarray | None) -> np.ndarray:
    """``status`` with ``pulled_beyond_bounds`` applied to its reliable rows: pulled under
    the floor: "below_floor"; beyond a known side's bound: "wrong_half_space"."""
    lo, hi = pulled_beyond_bounds(out, cov, cfg, z_bounds)
    st = np.array(status, dtype=object)
    ok = np.isin(st, RELIABLE_STATUSES)
    if cfg.floor_z_m is not None and z_bounds is not None:
        floor = np.abs(np.asarray(z_bounds, float)[:, 0] - cfg.floor_z_m) < 1e-9
    else:
        floor = np.zeros(st.size, bool)
    st[ok & lo & floor] = "below_floor"
    st[ok & ((lo & ~floor) | hi)] = "wrong_half_space"
    return st


def _pinv(C: np.ndarray) -> np.ndarray:
    """Batched pseudo-inverse of (G, 3, 3) covariances (0 where not finite)."""
    Cf = np.where(np.isfinite(C), C, 0.0)
    return np.linalg.pinv(Cf)


def _joint_solve(jp: JointProblems, cfg: LocateConfig, seeds: np.ndarray, alternatives: bool
                 ) -> tuple[SolveOutput, np.ndarray | None]:
    """Multi-start, then the full solve; the solution on the wrong side of the antenna that
    must be above (below) it for most constrained reads is "wrong_half_space". Returns the
    solve and (``alternatives``) the better-fitting minimum the prior rejected (G, 3)."""
    probs, hs, zb = jp.probs, jp.halfspace, jp.z_bounds
    ini = initial_frames(probs, cfg.solver)      # the joint start's and the joint solve's
    p_init, p_alt = joint_start(probs, cfg, seeds, hs, zb, alternatives=alternatives,
                                initial=ini)
    out = solve_problems(probs, cfg.solver, p_init=p_init, halfspace=hs, z_bounds=zb,
                         initial=ini)
    return _wrong_side(reweighted(out, cfg, hs, zb), cfg, hs), p_alt


def read_weights(probs: ProblemSet, p: np.ndarray, cfg: LocateConfig) -> np.ndarray:
    """(M,) weight of each read of ``probs`` for a joint fit at positions p (G, 3) [m]:
    the inverse of its unit's (``JointConfig.weight_unit``: the antenna height cluster or
    the segment of the read, within its problem) error level at p with every segment's
    offset at its best, the mean squared residual (rms at least
    ``JointConfig.weight_floor_rad``), times the unit's mean autocorrelation time for
    ``track_weights="info"``; normalised to mean 1 over each problem's reads. 1 where p
    is not finite."""
    jc = cfg.joint
    M, S, G = probs.seg.size, probs.pseg.size, probs.G
    if M == 0:
        return np.ones(0)
    g = probs.pseg[probs.seg]
    v = nan_to_num(p)[g] - probs.pos
    r = probs.k * np.sqrt(np.einsum("ij,ij->i", v, v)) - probs.y
    ns = np.maximum(np.bincount(probs.seg, minlength=S), 1)
    r = r - (np.bincount(probs.seg, r, S) / ns)[probs.seg]
    if jc.weight_unit == "segment":
        unit_of_seg = np.arange(S)
    else:
        cl = height_clusters(probs)
        unit_of_seg = probs.pseg * (int(cl.max(initial=0)) + 1) + cl
    _, unit_of_seg = np.unique(unit_of_seg, return_inverse=True)
    unit_of_seg = unit_of_seg.ravel()
    U = int(unit_of_seg.max(initial=-1)) + 1
    u = unit_of_seg[probs.seg]
    n_u = np.bincount(u, minlength=U).astype(float)
    dof_u = np.maximum(n_u - np.bincount(unit_of_seg, minlength=U), 1.0)
    s2_u = np.maximum(np.bincount(u, r * r, U) / dof_u, jc.weight_floor_rad ** 2)
    if jc.track_weights == "info":
        o = np.lexsort((probs.t_s, probs.seg))
        start = np.concatenate([[0], np.cumsum(ns)[:-1]]).astype(np.int64)
        n_g = np.maximum(np.bincount(g, minlength=G), 1)
        P_g = 3.0 + np.bincount(probs.pseg, minlength=G)
        p_k = P_g[probs.pseg] * ns / n_g[probs.pseg]
        tau = track_tau(r[o], start, ns.astype(np.int64), p_k, backend=cfg.solver.backend)
        tau_u = np.bincount(unit_of_seg, tau * ns, U) / np.maximum(
            np.bincount(unit_of_seg, ns, U), 1)
        s2_u = s2_u * np.maximum(tau_u, 1.0)
    w = 1.0 / s2_u[u]
    w = w / (np.bincount(g, w, G) / np.maximum(np.bincount(g, minlength=G), 1))[g]
    ok = np.all(np.isfinite(p), axis=1)[g] & np.isfinite(w)
    return np.where(ok, w, 1.0)


def reweighted(out: SolveOutput, cfg: LocateConfig, hs: np.ndarray,
               zb: np.ndarray | None) -> SolveOutput:
    """``out`` (a joint solve) solved again, ``JointConfig.weight_iter`` times, with each
    read weighted by ``read_weights`` at the previous solution (``track_weights="none"``:
    ``out`` itself). A weight w scales the read's residual by sqrt(w): its k and phase are
    scaled (the segment offsets are free, so they follow), so the solver, the calibrated
    sandwich (per-track variances of the weighted residuals) and the basin check all see
    the weighted problem; the reads are ``out``'s (re-unwrapped and trimmed), the
    re-solves do not refine again. The trick needs one weight per segment (the offset c_s
    becomes sqrt(w) c_s): the weight units hold whole segments; a weight varying within a
    segment (a per-read robust loss) would change the model, not weight it. ``hs`` (G,),
    ``zb`` (G, 2): as the solve's."""
    jc = cfg.joint
    if jc.track_weights == "none" or out.probs.G == 0:
        return out
    base = out.probs
    sc = dataclasses.replace(cfg.solver, refine=False)
    cur = out
    for _ in range(jc.weight_iter):
        s = np.sqrt(read_weights(base, cur.lm.p, cfg))
        pw = dataclasses.replace(base, k=base.k * s, y=base.y * s)
        cur = solve_problems(pw, sc, p_init=cur.lm.p, halfspace=hs, z_bounds=zb)
    return cur


def weighted_rows(probs: ProblemSet, cfg: LocateConfig, base: SolveOutput, rows: np.ndarray,
                  p_init: np.ndarray, halfspace: np.ndarray, z_bounds: np.ndarray | None,
                  finish: Callable[[SolveOutput, np.ndarray], SolveOutput] | None = None
                  ) -> SolveOutput:
    """``base`` (a joint solve of the G problems ``probs``) with the problems ``rows`` ((G,)
    bool) solved again from ``p_init`` (G, 3) [m] on their own, then ``reweighted`` (and
    ``finish(out, halfspace)`` applied to the rows' solve); the other rows keep ``base``'s.
    The basin check's re-solve of a weighted joint fit."""
    idx = np.flatnonzero(rows)
    if idx.size == 0:
        return base
    hs = np.asarray(halfspace, bool)[idx]
    zb = None if z_bounds is None else np.asarray(z_bounds, np.float64)[idx]
    sub = solve_problems(probs.take_problems(idx), cfg.solver, p_init=np.asarray(p_init)[idx],
                         halfspace=hs, z_bounds=zb)
    sub = reweighted(sub, cfg, hs, zb)
    return merge_rows(base, sub if finish is None else finish(sub, hs), idx)


def _wrong_side(out: SolveOutput, cfg: LocateConfig, hs: np.ndarray) -> SolveOutput:
    """``out`` with "wrong side" also where the solution is not on the required side of the
    antenna height for most constrained reads (a bounded fit sits on the boundary)."""
    req = side_constraint(out.probs, cfg.solver, hs)
    gr = out.probs.pseg[out.probs.seg]
    G = out.probs.G
    nc = np.bincount(gr, req != 0, G)
    # a solution on the bound (the lowest antenna's height) touches it: not the wrong side;
    # ``mark_pulled`` says whether the data pull it across
    good = np.bincount(gr, (req != 0) & (req * (out.lm.p[gr, 2] - out.probs.pos[:, 2])
                                         > -1e-6), G)
    return dataclasses.replace(out, wrong_side=out.wrong_side | ((nc > 0) & (good < 0.5 * nc)))


@dataclass(frozen=True)
class TagRows:
    """Estimate-table columns of one row per tag (T tags)."""

    x: np.ndarray          # (T, 3) [m], NaN where unsolved
    ci: np.ndarray         # (T, 3) CI95 half-widths [m]
    offset: np.ndarray     # (T,) [rad]
    n_reads: np.ndarray    # (T,)
    rms: np.ndarray        # (T,) [rad]
    reliable: np.ndarray   # (T,) bool
    status: np.ndarray     # (T,) str


def _tag_rows(nT: int, st_idx: np.ndarray, out: SolveOutput, ci: np.ndarray,
              status: np.ndarray, thr: float) -> TagRows:
    x = np.full((nT, 3), np.nan)
    cit = np.full((nT, 3), np.inf)
    off = np.full(nT, np.nan)
    nr = np.zeros(nT, np.int64)
    rms = np.full(nT, np.nan)
    st = np.full(nT, "too_few_reads", dtype=object)
    x[st_idx] = out.lm.p
    cit[st_idx] = ci
    off[st_idx] = main_offset(out)
    nr[st_idx] = out.n_reads
    rms[st_idx] = np.sqrt(out.lm.cost / np.maximum(out.n_reads, 1))
    st[st_idx] = status
    # no position from an unconverged LM iterate, whichever status names the cause
    unsolved = st == "not_converged"
    unsolved[st_idx] |= ~out.lm.converged
    x[unsolved] = np.nan
    cit[unsolved | np.isin(st, NO_CI_STATUSES)] = np.inf
    return TagRows(x=x, ci=cit, offset=off, n_reads=nr, rms=rms,
                   reliable=reliable_rows(st, cit, thr), status=st)
