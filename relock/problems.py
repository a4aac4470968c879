"""Reads grouped into problems: one position per problem, one offset per segment.

``prepare`` unwraps a read table and builds one problem per (tag, antenna); ``build_problems``
makes a ``ProblemSet`` from any mapping of unwrapped segments to problems (the joint fit's:
one per tag).
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Callable, Iterator
from contextvars import ContextVar
from dataclasses import dataclass

import numpy as np

from relock.backend import use_numba
from relock.config import LocateConfig
from relock.io import ReadTable, time_backwards_rows
from relock.unwrap import Unwrapped, unwrap_tracks

#: while set (`batch_groups`): tag ids (n,) -> batch group of each (int (n,)); problem sets
#: built meanwhile carry the group of each problem's tag (`ProblemSet.group`)
_TAG_GROUPS: ContextVar[Callable[[np.ndarray], np.ndarray] | None] = ContextVar(
    "relock_tag_groups", default=None)


@contextlib.contextmanager
def batch_groups(tag_group: Callable[[np.ndarray], np.ndarray]) -> Iterator[None]:
    """Within this block, the problems of tags in different batch groups (``tag_group``:
    tag ids (n,) -> group (n,) int) are solved as if each group were batched alone: the
    solver's choice of method is made per group (``relock.solver.lm_solve``). For solving
    independent inventories (e.g. one per simulated robot) in one batch."""
    token = _TAG_GROUPS.set(tag_group)
    try:
        yield
    finally:
        _TAG_GROUPS.reset(token)


@dataclass(frozen=True)
class ProblemSet:
    """Reads grouped into G problems (position each) and S segments (offset each);
    ``group`` (G,) the batch group of each problem (None: one group, see `batch_groups`)."""

    pseg: np.ndarray      # (S,) problem of each segment
    seg: np.ndarray       # (M,) segment of each read
    pos: np.ndarray       # (M, 3) antenna positions [m]
    bore: np.ndarray      # (M, 3) boresights
    k: np.ndarray         # (M,) 4 pi / lambda [rad/m]
    y: np.ndarray         # (M,) unwrapped phases [rad]
    phase_w: np.ndarray   # (M,) wrapped phases [rad]
    flip: np.ndarray      # (M,) bool: read of a pi-ambiguous segment
    t_s: np.ndarray       # (M,) read times [s]
    G: int
    group: np.ndarray | None = None  # (G,) int batch group of each problem

    def select_reads(self, keep: np.ndarray, y: np.ndarray | None = None) -> ProblemSet:
        """Subset of reads; empty segments are removed and segments renumbered."""
        seg = self.seg[keep]
        used, new_seg = np.unique(seg, return_inverse=True)
        return ProblemSet(pseg=self.pseg[used], seg=new_seg.ravel().astype(np.int64),
                          pos=self.pos[keep], bore=self.bore[keep], k=self.k[keep],
                          y=(self.y if y is None else y)[keep], phase_w=self.phase_w[keep],
                          flip=self.flip[keep], t_s=self.t_s[keep], G=self.G,
                          group=self.group)

    def take_problems(self, rows: np.ndarray) -> ProblemSet:
        """The problems ``rows`` (sorted indices, or a (G,) bool mask) with their reads,
        renumbered 0 .. len - 1 in that order."""
        rows = np.flatnonzero(rows) if np.asarray(rows).dtype == bool else \
            np.asarray(rows, np.int64)
        mine = np.zeros(self.G, bool)
        mine[rows] = True
        ps = self.select_reads(mine[self.pseg[self.seg]])
        remap = np.full(self.G, -1, np.int64)
        remap[rows] = np.arange(rows.size)
        return dataclasses.replace(ps, pseg=remap[ps.pseg], G=int(rows.size),
                                   group=None if ps.group is None else ps.group[rows])

    def gather(self, rows: np.ndarray) -> ProblemSet:
        """The problems ``rows`` (Q,) (indices in any order, repeats allowed) with their
        segments and reads, as problems 0 .. Q - 1 in that order (``replicate(self, K)`` is
        ``gather(np.tile(np.arange(G), K))``)."""
        rows = np.asarray(rows, np.int64).reshape(-1)
        scnt = np.bincount(self.pseg, minlength=self.G)                 # (G,) segments
        rcnt = np.bincount(self.seg, minlength=self.pseg.size)          # (S,) reads
        s0 = np.concatenate([[0], np.cumsum(scnt)[:-1]]).astype(np.int64)
        ns = scnt[rows]
        segs = _runs(s0[rows], ns)                                      # old segment ids
        r0 = np.concatenate([[0], np.cumsum(rcnt)[:-1]]).astype(np.int64)
        nr = rcnt[segs]
        reads = _runs(r0[segs], nr)                                     # old read ids
        pseg = np.repeat(np.arange(rows.size, dtype=np.int64), ns)
        seg = np.repeat(np.arange(segs.size, dtype=np.int64), nr)
        return ProblemSet(pseg=pseg, seg=seg, pos=self.pos[reads], bore=self.bore[reads],
                          k=self.k[reads], y=self.y[reads], phase_w=self.phase_w[reads],
                          flip=self.flip[reads], t_s=self.t_s[reads], G=int(rows.size),
                          group=None if self.group is None else self.group[rows])


def _runs(start: np.ndarray, length: np.ndarray) -> np.ndarray:
    """The indices start[i] .. start[i] + length[i] - 1 of every run i, concatenated."""
    n = int(length.sum())
    if n == 0:
        return np.zeros(0, np.int64)
    ends = np.cumsum(length)
    first = np.repeat(start - (ends - length), length)
    return first + np.arange(n, dtype=np.int64)


def build_problems(pairs_prob: np.ndarray, uw: Unwrapped, table: ReadTable, seg_ok: np.ndarray,
           G: int) -> ProblemSet:
    """ProblemSet from unwrapped reads whose segments map to problems (pairs_prob per seg)."""
    keep_read = seg_ok[uw.seg]
    src = uw.src[keep_read]
    seg_old = uw.seg[keep_read]
    used, seg = np.unique(seg_old, return_inverse=True)
    pseg = pairs_prob[used].astype(np.int64)
    seg = seg.ravel().astype(np.int64)
    group = None
    tag_group = _TAG_GROUPS.get()
    if tag_group is not None and G:
        # one read per problem names its tag (every read of a problem is of one tag)
        prob = pseg[seg]
        first = np.full(G, -1, np.int64)
        first[prob[::-1]] = np.arange(prob.size - 1, -1, -1)
        group = np.zeros(G, np.int64)
        have = first >= 0
        group[have] = tag_group(np.asarray(table.tag)[src[first[have]]])
    return ProblemSet(pseg=pseg, seg=seg, pos=table.antenna_pos_m[src],
                      bore=table.boresight[src], k=uw.k[keep_read], y=uw.phase_u[keep_read],
                      phase_w=uw.phase_w[keep_read], flip=uw.seg_flip[seg_old],
                      t_s=table.t_s[src], G=G, group=group)


#: ``in_front``'s default share of a problem's reads that makes a side count
IN_FRONT_MIN_SHARE = 0.25


def in_front(probs: ProblemSet, p: np.ndarray, min_share: float = IN_FRONT_MIN_SHARE,
             backend: str = "auto") -> np.ndarray:
    """(G,) bool: p (G, 3) [m] lies in front of the antennas (``(p - a) . b > 0``) for most
    reads of every side they read it from. A patch antenna reads the half-space its
    boresight faces; a tag read from two opposite sides (two aisles, a pass there and back)
    lies in front of both, so each group of reads whose horizontal boresight points the
    same way (within 90 deg of the problem's main one, or against it) holding at least
    ``min_share`` of the problem's reads must see p in front for at least half its reads.
    ``backend`` (``relock.backend``): the compiled pass (``relock.kernels``) or numpy."""
    G = probs.G
    g = probs.pseg[probs.seg]
    if use_numba(backend) and G:
        from relock.kernels import in_front_counts

        return in_front_counts(np.ascontiguousarray(p, np.float64),
                               np.ascontiguousarray(probs.pos, np.float64),
                               np.ascontiguousarray(probs.bore, np.float64),
                               np.ascontiguousarray(g, np.int64), int(G), float(min_share))
    n = np.maximum(np.bincount(g, minlength=G), 1)
    v = p[g] - probs.pos
    front = np.einsum("ij,ij->i", v, probs.bore) > 0
    bx = np.bincount(g, probs.bore[:, 0], G)
    by = np.bincount(g, probs.bore[:, 1], G)
    main = np.stack([bx, by], axis=1)
    big = np.argmax(np.abs(main), axis=1)            # fall back to an axis if they cancel
    main = np.where(np.linalg.norm(main, axis=1, keepdims=True) > 1e-9 * n[:, None], main,
                    np.eye(2)[big])
    along = np.einsum("ij,ij->i", probs.bore[:, :2], main[g]) >= 0
    ok = np.ones(G, bool)
    for side in (True, False):
        m = along == side
        cnt = np.bincount(g, m, G)
        fr = np.bincount(g, m & front, G) / np.maximum(cnt, 1)
        ok &= (cnt < min_share * n) | (fr >= 0.5)
    return ok


def replicate(probs: ProblemSet, K: int) -> ProblemSet:
    """K stacked copies of a ProblemSet (copy j's problems are j*G .. j*G + G - 1)."""
    S, G = probs.pseg.size, probs.G
    rep = lambda a: np.concatenate([a] * K)  # noqa: E731
    return ProblemSet(pseg=np.concatenate([probs.pseg + j * G for j in range(K)]),
                      seg=np.concatenate([probs.seg + j * S for j in range(K)]),
                      pos=rep(probs.pos), bore=rep(probs.bore), k=rep(probs.k), y=rep(probs.y),
                      phase_w=rep(probs.phase_w), flip=rep(probs.flip), t_s=rep(probs.t_s),
                      G=K * G, group=None if probs.group is None else rep(probs.group))


@dataclass(frozen=True)
class Prepared:
    """A read table unwrapped and grouped into one problem per (tag, antenna)."""

    tags: np.ndarray          # (nT,) tag ids (sorted)
    ants: np.ndarray          # (nA,) antenna ids (sorted)
    tag_i: np.ndarray         # (N,) tag index of each read
    present: np.ndarray       # (P,) pair ids tag * nA + antenna present in the table
    n_pair_reads: np.ndarray  # (nT * nA,) reads per pair in the table
    bad_pair: np.ndarray      # (nT * nA,) bool: time goes backwards in one of its tracks
    prob_of_pair: np.ndarray  # (nT * nA,) problem index or -1 (not solvable)
    uw: Unwrapped                   # relock.unwrap.Unwrapped
    seg_pair: np.ndarray      # (S_all,) pair of each unwrapped segment
    probs: ProblemSet         # the solvable pairs' problems


def prepare(table: ReadTable, cfg: LocateConfig | None = None) -> Prepared:
    """Unwrap every (tag, antenna, frequency) track and build the per-antenna problems."""
    cfg = cfg or LocateConfig()
    tags, tag_i = np.unique(table.tag, return_inverse=True)
    ants, ant_i = np.unique(table.antenna, return_inverse=True)
    tag_i, ant_i = tag_i.ravel(), ant_i.ravel()
    nT, nA = tags.size, ants.size
    pair = tag_i * nA + ant_i                                  # (N,)
    fq, f_i = np.unique(table.freq_hz, return_inverse=True)
    track_key = pair * fq.size + f_i.ravel()
    _, track = np.unique(track_key, return_inverse=True)
    track = track.ravel()
    track_pair = np.zeros(track.max() + 1 if track.size else 0, np.int64)
    track_pair[track] = pair

    # pairs present and per-pair problems
    present = np.unique(pair)
    n_pair_reads = np.bincount(pair, minlength=nT * nA)
    back = time_backwards_rows(track, table.t_s)
    bad_pair = np.zeros(nT * nA, bool)
    bad_pair[pair[back]] = True

    uw = unwrap_tracks(track, table.t_s, table.phase_rad, table.freq_hz, table.antenna_pos_m,
                       cfg.unwrap, boresight=table.boresight)
    seg_pair = track_pair[uw.seg_track]                        # (S,)
    n_used = np.bincount(seg_pair[uw.seg], minlength=nT * nA)
    n_seg = np.bincount(seg_pair, minlength=nT * nA)
    few = (n_used < cfg.min_reads) | (n_used - 3 - n_seg < 1)
    solvable = np.zeros(nT * nA, bool)
    solvable[present] = True
    solvable &= ~bad_pair & ~few
    prob_of_pair = np.full(nT * nA, -1)
    sp = np.flatnonzero(solvable)
    prob_of_pair[sp] = np.arange(sp.size)
    seg_ok = solvable[seg_pair]
    probs = build_problems(prob_of_pair[seg_pair], uw, table, seg_ok, sp.size)
    return Prepared(tags=tags, ants=ants, tag_i=tag_i, present=present,
                    n_pair_reads=n_pair_reads, bad_pair=bad_pair, prob_of_pair=prob_of_pair,
                    uw=uw, seg_pair=seg_pair, probs=probs)
