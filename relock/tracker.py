"""Incremental Phase ReLock: re-solve only the tags that got new reads, warm-started.

``IncrementalLocator`` keeps every read collected so far (tag index, antenna, time, phase,
frequency, antenna position and boresight) and, on ``update()``, re-solves the joint
multi-antenna problem (one position per tag from all its antennas' tracks) of the tags with
reads since the last update, all of them in one batch:

- a tag solved before is warm-started from its previous estimate (``solve_problems`` with
  ``p_init``), so the batched LM converges in a few iterations;
- a tag never solved goes through ``relock.locate(fuse="joint")`` (the estimator's own
  per-antenna initialisation and half-space rule), then is warm from the next update on;
  cold solves are batched every ``cold_every`` updates, and a solved tag is solved cold again
  whenever its reads grew by ``refresh_factor`` since its last cold solve (so an early,
  wrong basin cannot trap the warm starts; O(log n) cold solves per tag). The cold solve
  only places a tag (plain CI, cheap); with the calibrated CI the tag is then solved warm
  from there in the same update, batched with the others, and that solve's CI decides.

Reliability rule: a reliable status (``RELIABLE_STATUSES``), all three CI95 half-widths
<= ``ci_threshold_m``, and one antenna's reads spanning at least ``min_aperture_m``
horizontally *at a fixed heading* (``translation_aperture_m``: boresight azimuths within one
``heading_bin_deg`` bin). A robot standing or turning in place sweeps its antennas over a
short arc round its own axis: the tag's range is unresolved there, the local fit finds
confident minima near the robot, and both CIs can miss them (seen on a warehouse turn-back:
2-3 m errors with 0.12 m CIs). The CI is ``ci_method="calibrated"`` by default (the
effective-sample-size sandwich of ``relock.calibration``, which accounts for residuals
correlated along the path, antenna-pose and path-shape errors, with plausibility checks);
``path_scale_sigma`` (default 0: free space) is its prior on an unmodelled relative excess
path length, ~0.2 where tags are read through their cartons. ``ci_method="paper"`` is the
plain sigma^2 (J^T J)^-1 of "Trajectory Planning of a Moving Robot Empowers 3D Localization
of RFID Tags with a Single Antenna" (eqs. 7-10), over-confident on multipath-correlated
residuals. A tag that became reliable can be frozen (``freeze_reliable``): it keeps its
estimate and is no longer re-solved. Settings: ``relock.config.TrackerConfig``.

Groups: one locator can hold ``groups`` independent inventories of the same tags (e.g. one
per simulated robot). Tag ``t`` of group ``g`` is row ``g * T + t`` of every per-tag array;
``update(groups=...)`` re-solves the due tags of the chosen groups in one batch (the solver's
problems of every group concatenated), each group keeping its own update count, and
``reset_groups`` starts chosen groups afresh. A group's results do not depend on the other
groups: every choice of the solver and the basin check is made per problem (on numpy, the
padded layout's sums still round with the block they share).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from relock.backend import use_numba
from relock.basin import checked_solve
from relock.config import TrackerConfig
from relock.core import locate
from relock.fit import SolveOutput, merge_rows, solve_problems, solve_rows
from relock.io import EstimateTable, ReadTable
from relock.joint import joint_problems, mark_pulled
from relock.primitives import Z95, finite_rows
from relock.problems import ProblemSet, batch_groups
from relock.reliability import RELIABLE_STATUSES, ci_and_cov, reliable_rows, status_of
from relock.unwrap import unwrap_tracks

__all__ = ["IncrementalLocator", "ReadBuffer", "TrackerConfig", "TrackerState", "index_of"]

#: 95 % quantile of chi-square with 3 degrees of freedom (a position's likelihood ratio)
CHI2_3_95 = 7.814727903251178
_SIX = np.arange(6)


@dataclass(frozen=True)
class TrackerState:
    """Snapshot of all tags (T known tags): what the tracker believes now."""

    pos_m: np.ndarray  # (T, 3) estimated position [m], NaN if unsolved
    cov_m2: np.ndarray  # (T, 3, 3) position covariance [m²] (prior where unsolved)
    ci_m: np.ndarray  # (T, 3) CI95 half-widths [m], inf if unsolved
    reliable: np.ndarray  # (T,) bool
    heard: np.ndarray  # (T,) bool: at least one read
    n_reads: np.ndarray  # (T,) int reads collected
    status: np.ndarray  # (T,) str: the last solve's status ("unsolved" before one)


class ReadBuffer:
    """Growable column store of reads (amortised O(1) append); the first ``n`` rows are
    valid: tag, ant (int indices), t [s], ph [rad], f [Hz], pos (n, 3) [m], bore (n, 3)."""

    def __init__(self) -> None:
        self.n = 0
        cap = 4096
        self.tag = np.zeros(cap, np.int64)
        self.ant = np.zeros(cap, np.int64)
        self.t = np.zeros(cap)
        self.ph = np.zeros(cap)
        self.f = np.zeros(cap)
        self.pos = np.zeros((cap, 3))
        self.bore = np.zeros((cap, 3))

    def append(self, tag: np.ndarray, ant: np.ndarray, t: np.ndarray, ph: np.ndarray,
               f: np.ndarray, pos: np.ndarray, bore: np.ndarray) -> None:
        k = tag.shape[0]
        need = self.n + k
        if need > self.tag.shape[0]:
            cap = max(need, 2 * self.tag.shape[0])
            for name in ("tag", "ant", "t", "ph", "f", "pos", "bore"):
                old = getattr(self, name)
                new = np.zeros((cap,) + old.shape[1:], old.dtype)
                new[: self.n] = old[: self.n]
                setattr(self, name, new)
        s = slice(self.n, need)
        self.tag[s], self.ant[s], self.t[s], self.ph[s], self.f[s] = tag, ant, t, ph, f
        self.pos[s], self.bore[s] = pos, bore
        self.n = need

    def keep(self, rows: np.ndarray) -> None:
        """Keep only the valid rows ``rows`` (bool (n,)), in their order."""
        sel = np.flatnonzero(rows)
        k = sel.size
        for name in ("tag", "ant", "t", "ph", "f", "pos", "bore"):
            a = getattr(self, name)
            a[:k] = a[sel]
        self.n = k


def index_of(names: np.ndarray, universe: np.ndarray,
             order: np.ndarray | None = None) -> np.ndarray:
    """Index of each name (str array) in universe (-1: absent), int64; ``order``:
    argsort(universe) if known."""
    if order is None:
        order = np.argsort(universe)
    srt = universe[order]
    j = np.searchsorted(srt, names)
    j = np.clip(j, 0, max(srt.size - 1, 0))
    ok = srt.size > 0
    hit = (srt[j] == names) if ok else np.zeros(names.shape, bool)
    return np.where(hit, order[j] if ok else -1, -1).astype(np.int64)


class IncrementalLocator:
    """Per-tag estimates, covariances and reliability, updated incrementally.

    tag_ids: the known tags (inventory list), length T; antenna_ids: reader antenna ids;
    config: ``TrackerConfig``. Reads go in with ``add_reads`` (ids) or ``add_read_rows``
    (indices); ``update()`` re-solves; the per-tag arrays below (and ``state()``) say what
    the tracker believes: pos_m (T, 3) [m] (NaN: no ok solution), raw_pos_m (T, 3) the last
    finite solution whatever its status, cov_m2 (T, 3, 3) [m^2] (the prior
    prior_std_m^2 I where unsolved), ci_m (T, 3) [m], reliable (T,), status (T,), sigma2
    (T,) residual variance [rad^2], n_reads (T,), mean_pos_m / mean_bore (T, 3) the mean
    antenna position and boresight of each tag's reads. Counters: ``revision`` (bumped
    whenever an estimate, CI or verdict may change), ``guess_revision`` (``guess_pos_m``
    may change), ``heard_revision`` (a tag may have been heard for the first time),
    ``solves`` (tags solved, cumulative), ``confirmations`` (cold re-solves before a first
    verdict).
    """

    def __init__(self, tag_ids: list[str] | np.ndarray, antenna_ids: list[str] | np.ndarray,
                 config: TrackerConfig | None = None, groups: int = 1) -> None:
        cfg = config or TrackerConfig()
        self.config = cfg
        G = int(groups)
        if G < 1:
            raise ValueError(f"IncrementalLocator groups={groups!r}: expected an integer >= 1")
        #: the known tags of one group (T,); ``tag_ids`` has every row's (G * T,): these
        #: when there is one group, else "g|tag" (unique across groups)
        self.group_tag_ids = np.asarray(tag_ids).astype(str)
        self.n_groups = G
        self.tags_per_group = int(self.group_tag_ids.size)
        self.tag_ids = self.group_tag_ids if G == 1 else np.char.add(
            np.repeat(np.char.add(np.arange(G).astype(str), "|"), self.tags_per_group),
            np.tile(self.group_tag_ids, G))
        #: group of each row (G * T,)
        self.group_of = np.repeat(np.arange(G, dtype=np.int64), self.tags_per_group)
        self.antenna_ids = np.asarray(antenna_ids).astype(str)
        self.locate_cfg = cfg.locate_config()
        self.solver_cfg = self.locate_cfg.solver
        self.unwrap_cfg = self.locate_cfg.unwrap
        self.floor_z_m = self.locate_cfg.floor_z_m
        self.cold_every = max(int(cfg.cold_every), 1)
        self.confirmations = 0  # tags re-solved from a cold start before a first verdict
        self._updates = np.zeros(G, np.int64)  # updates per group
        T = self.tag_ids.size
        self.buf = ReadBuffer()
        self.pos_m = np.full((T, 3), np.nan)
        self.raw_pos_m = np.full((T, 3), np.nan)  # last finite solution, whatever its status
        self.cov_m2 = np.tile(np.eye(3) * cfg.prior_std_m**2, (T, 1, 1))
        self.ci_m = np.full((T, 3), np.inf)
        self.reliable = np.zeros(T, bool)
        self.n_reads = np.zeros(T, np.int64)
        self.sigma2 = np.full(T, np.nan)
        self.status = np.full(T, "unsolved", dtype=object)  # last solve's relock status
        self._dirty = np.zeros(T, bool)
        self._n_at_solve = np.zeros(T, np.int64)  # reads when the tag was last solved
        self._n_at_cold = np.zeros(T, np.int64)  # reads at the tag's last cold solve
        self.solves = 0  # tags solved (cumulative), a cost counter
        self._mean6 = np.zeros((T, 6))
        self._slot = np.zeros(T, np.int64)  # scratch: rank of each read tag in add_read_rows
        #: the bookkeeping of add_read_rows compiled (relock.kernels) or numpy
        self._compiled = use_numba(self.solver_cfg.backend)
        self._scratch: np.ndarray | None = None
        self.mean_pos_m = self._mean6[:, :3]  # mean antenna position of the tag's reads
        self.mean_bore = self._mean6[:, 3:]  # mean boresight of the tag's reads
        # caches of what only changes at a solve (`_set`) or with new reads of unplaced tags
        self._tag_order = np.argsort(self.tag_ids)
        self._ant_order = np.argsort(self.antenna_ids)
        self.revision = 0  # bumped whenever a tag's estimate, CI or verdict may change
        self.guess_revision = 0  # bumped whenever `guess_pos_m` may change
        self.heard_revision = 0  # bumped when a tag is heard for the first time (or may be)
        self._placed = np.zeros(T, bool)  # raw_pos_m finite: the guess ignores new reads
        self._guess: tuple[int, np.ndarray] | None = None
        self._dead_reads = 0  # buffer rows of reset groups not yet compacted away
        #: (G,) known tags of each group: its first ``group_n_tags[g]`` rows (the rest of its
        #: ``tags_per_group`` rows are padding, never read: `set_group_tags`)
        self.group_n_tags = np.full(G, self.tags_per_group, np.int64)
        #: (G * T,) whether each row is a known tag (False: a group's padding)
        self.known = np.ones(T, bool)

    @property
    def n_tags(self) -> int:
        return int(self.tag_ids.size)

    @property
    def heard(self) -> np.ndarray:
        return self.n_reads > 0

    @property
    def ci_threshold_m(self) -> float:
        return float(self.config.ci_threshold_m)

    @property
    def prior_std_m(self) -> float:
        return float(self.config.prior_std_m)

    def state(self) -> TrackerState:
        return TrackerState(self.pos_m.copy(), self.cov_m2.copy(), self.ci_m.copy(),
                            self.reliable.copy(), self.heard.copy(), self.n_reads.copy(),
                            self.status.astype(str))

    def add_reads(self, tag: np.ndarray, antenna: np.ndarray, t_s: np.ndarray,
                  phase_rad: np.ndarray, freq_hz: np.ndarray, antenna_pos_m: np.ndarray,
                  boresight: np.ndarray) -> None:
        """Append reads (length K arrays; tag/antenna as ids); reads of unknown tags are dropped."""
        k = np.asarray(t_s).shape[0]
        if k == 0:
            return
        ti = index_of(np.asarray(tag).astype(str), self.tag_ids, self._tag_order)
        ai = index_of(np.asarray(antenna).astype(str), self.antenna_ids, self._ant_order)
        self.add_read_rows(ti, ai, t_s, phase_rad, freq_hz, antenna_pos_m, boresight)

    def add_read_rows(self, ti: np.ndarray, ai: np.ndarray, t_s: np.ndarray,
                      phase_rad: np.ndarray, freq_hz: np.ndarray, antenna_pos_m: np.ndarray,
                      boresight: np.ndarray) -> None:
        """`add_reads` with tags and antennas as indices into `tag_ids` / `antenna_ids`
        (int (K,), -1: unknown, dropped); t_s (K,) [s], phase_rad (K,) in [0, 2 pi),
        freq_hz (K,), antenna_pos_m and boresight (K, 3)."""
        ti = np.asarray(ti, np.int64)
        ai = np.asarray(ai, np.int64)
        if ti.size == 0:
            return
        keep = (ti >= 0) & (ai >= 0)
        if keep.all():
            sel: slice | np.ndarray = slice(None)
        else:
            sel = np.flatnonzero(keep)
            ti, ai = ti[sel], ai[sel]
        pos = np.asarray(antenna_pos_m, float)[sel]
        bore = np.asarray(boresight, float)[sel]
        self.buf.append(ti, ai, np.asarray(t_s, float)[sel], np.asarray(phase_rad, float)[sel],
                        np.asarray(freq_hz, float)[sel], pos, bore)
        T = self.n_tags
        if self._compiled:                            # the same sums, one compiled pass
            from relock.kernels import add_read_stats

            if self._scratch is None:
                self._scratch = np.zeros((T, 7))
            u, newly = add_read_stats(ti, np.ascontiguousarray(pos), np.ascontiguousarray(bore),
                                      self.n_reads, self._mean6, self._dirty, self._scratch)
        else:
            cnt = np.bincount(ti, minlength=T)
            u = np.flatnonzero(cnt)                       # the tags read (ascending)
            n_old = self.n_reads[u].astype(float)
            n_new = n_old + cnt[u]
            newly = not bool((n_old > 0).all())
            # per-tag sums of (pos, bore) in read order (np.bincount's, one pass for 6
            # columns), in one bin per read tag
            slot = self._slot
            slot[u] = np.arange(u.size)
            w = np.concatenate([pos, bore], axis=1)
            s6 = np.bincount((slot[ti][:, None] * 6 + _SIX).ravel(), w.ravel(), 6 * u.size)
            m6 = self._mean6
            m6[u] = (m6[u] * n_old[:, None] + s6.reshape(-1, 6)) / n_new[:, None]
            self.n_reads[u] += cnt[u]
            self._dirty[u] = True
        if not self._placed[ti].all():
            current = self._guess is not None and self._guess[0] == self.guess_revision
            self.guess_revision += 1
            newly_heard = newly
            if newly_heard:
                self.heard_revision += 1
            if current and not newly_heard and self._guess is not None:
                # only the mean-boresight guesses of unplaced tags moved: refresh those rows
                rows = u[~self._placed[u]]
                g = self._guess[1]
                g[rows] = self._boresight_guess(rows)
                self._guess = (self.guess_revision, g)

    def guess_pos_m(self, copy: bool = True) -> np.ndarray:
        """(T, 3) best position guess: the ok estimate, else the last finite solution, else
        1.2 m along the mean boresight of the tag's reads; NaN if never heard. ``copy``
        False: the tracker's cached array (read-only; valid until ``guess_revision``
        changes)."""
        g = self._guess_array()
        return g.copy() if copy else g

    def _guess_array(self) -> np.ndarray:
        if self._guess is not None and self._guess[0] == self.guess_revision:
            return self._guess[1]
        g = self.pos_m.copy()
        need = ~finite_rows(g)
        raw_ok = need & finite_rows(self.raw_pos_m)
        g[raw_ok] = self.raw_pos_m[raw_ok]
        need &= ~raw_ok & self.heard
        g[need] = self._boresight_guess(need)
        self._guess = (self.guess_revision, g)
        return g

    def _boresight_guess(self, rows: np.ndarray) -> np.ndarray:
        """(n, 3) guess [m] of never-placed tags `rows` (indices or mask): 1.2 m along the
        mean boresight of their reads from the mean antenna position."""
        b = self.mean_bore[rows]
        b = b / np.maximum(np.linalg.norm(b, axis=1, keepdims=True), 1e-9)
        return self.mean_pos_m[rows] + 1.2 * b

    # ------------------------------------------------------------------ the verb
    def update(self, groups: np.ndarray | None = None) -> np.ndarray:
        """Re-solve the tags with new reads (of ``groups``: bool (G,) or indices; None: all),
        all in one batch; returns the rows of the tags that became reliable."""
        gsel = self._group_mask(groups)
        idx = self._due(gsel)
        if idx.size == 0:
            return idx
        if self.n_groups == 1:
            return self._update(idx)
        with batch_groups(self._group_of_ids):
            return self._update(idx)

    def _group_of_ids(self, names: np.ndarray) -> np.ndarray:
        """Group of each tag id (n,) of this locator's ``tag_ids``."""
        return self.group_of[index_of(np.asarray(names).astype(str), self.tag_ids,
                                      self._tag_order)]

    def _update(self, idx: np.ndarray) -> np.ndarray:
        """Solve the due tags ``idx``; the rows that became reliable."""
        was = self.reliable.copy()
        # warm start from an ok solution, except when the reads doubled since the tag's last
        # cold solve: then a cold solve again, so an early basin cannot trap the estimate
        cold_turn = (self.cold_every == 1) | (self._updates % self.cold_every == 1)
        refresh = cold_turn[self.group_of] & (
            self.n_reads >= self.config.refresh_factor * self._n_at_cold)
        warm = idx[np.all(np.isfinite(self.pos_m[idx]), axis=1) & ~refresh[idx]]
        cold = np.setdiff1d(idx, warm)
        self._n_at_cold[cold] = self.n_reads[cold]
        if cold.size:
            self._solve_cold(cold)
            if self.config.ci_method == "calibrated":
                # the cold solve placed the tags (plain CI: cheap); their calibrated CI comes
                # from a warm solve from there, batched with the other warm tags
                placed = cold[np.all(np.isfinite(self.pos_m[cold]), axis=1)]
                warm = np.union1d(warm, placed)
        if warm.size:
            self._solve_warm(warm)
        self._n_at_solve[idx] = self.n_reads[idx]
        self.solves += int(idx.size)
        return np.flatnonzero(self.reliable & ~was)

    def _group_mask(self, groups: np.ndarray | None) -> np.ndarray:
        """(G,) bool of ``groups`` (bool (G,), indices or None: all)."""
        G = self.n_groups
        if groups is None:
            return np.ones(G, bool)
        g = np.asarray(groups)
        if g.dtype == bool:
            if g.shape != (G,):
                raise ValueError(f"groups mask of shape {g.shape}: expected ({G},)")
            return g
        m = np.zeros(G, bool)
        m[g.astype(np.int64)] = True
        return m

    def _due(self, gsel: np.ndarray) -> np.ndarray:
        """Indices of the tags of groups ``gsel`` (G,) to solve in this update (and count the
        update of those groups)."""
        cfg = self.config
        dirty = self._dirty & (self.n_reads >= cfg.min_reads)
        if not gsel.all():
            dirty &= gsel[self.group_of]
        # re-solve only when the reads grew enough since the last solve (cost control)
        solved = np.all(np.isfinite(self.pos_m), axis=1)
        growth = np.where(solved, cfg.resolve_growth, cfg.cold_growth)
        dirty &= self.n_reads >= np.ceil(self._n_at_solve * (1.0 + growth))
        if cfg.freeze_reliable:
            dirty &= ~self.reliable
        # never-solved tags are solved cold in batches, every `cold_every` updates
        self._updates[gsel] += 1
        if self.cold_every > 1:
            off = self._updates % self.cold_every != 1  # (G,) not a cold turn
            if off.any():
                dirty &= solved | ~off[self.group_of]
        self._dirty &= ~dirty
        return np.flatnonzero(dirty)

    def _table(self, tags: np.ndarray) -> tuple[ReadTable, np.ndarray]:
        """The reads of ``tags`` as a read table, and their rows in the buffer."""
        b = self.buf
        n = b.n
        mask = np.zeros(self.n_tags + 1, bool)  # the last row: reads of a reset group
        mask[tags] = True
        sel = np.flatnonzero(mask[b.tag[:n]])
        table = ReadTable(tag=self.tag_ids[b.tag[sel]], antenna=self.antenna_ids[b.ant[sel]],
                          t_s=b.t[sel], phase_rad=b.ph[sel], freq_hz=b.f[sel],
                          antenna_pos_m=b.pos[sel], boresight=b.bore[sel])
        return table, sel

    def _set(self, tags: np.ndarray, pos: np.ndarray, cov: np.ndarray, ci: np.ndarray,
             ok: np.ndarray) -> None:
        finite_p = np.all(np.isfinite(pos), axis=1)
        good = ok & finite_p
        self.revision += 1
        self.guess_revision += 1
        ci = np.where(good[:, None], ci, np.inf)
        self.ci_m[tags] = ci
        # only an ok solution is a warm start; a failed tag is retried cold (`cold_growth`)
        self.pos_m[tags] = np.where(good[:, None], pos, np.nan)
        self.raw_pos_m[tags] = np.where(finite_p[:, None], pos, self.raw_pos_m[tags])
        finite = good & np.all(np.isfinite(cov.reshape(-1, 9)), axis=1)
        prior = np.eye(3) * self.config.prior_std_m**2
        c = np.where(finite[:, None, None], cov, prior)
        # never more uncertain than the prior (keeps the log-det term bounded)
        self.cov_m2[tags] = c
        # an aperture swept by turning (in place or nearly) leaves the tag's range
        # unresolved, whatever a local CI says: only translation at a fixed heading counts
        cand = good & np.all(ci <= self.config.ci_threshold_m, axis=1)
        wide = np.zeros(tags.size, bool)
        if cand.any():
            wide[cand] = self.translation_aperture_m(tags[cand]) >= self.config.min_aperture_m
        self.reliable[tags] = cand & wide
        self._placed[tags] = np.all(np.isfinite(self.raw_pos_m[tags]), axis=1)

    def _solve_cold(self, tags: np.ndarray) -> None:
        est, fused, j, pos = self._locate_fused(tags)
        ci = np.column_stack([est.ci_x[fused], est.ci_y[fused], est.ci_z[fused]])
        st = np.asarray(est.status)[fused]
        ok = np.isin(st, RELIABLE_STATUSES)
        self.status[j[j >= 0]] = st[j >= 0]
        with np.errstate(invalid="ignore"):
            var = (ci / Z95) ** 2
        cov = np.zeros((j.size, 3, 3))
        cov[:, [0, 1, 2], [0, 1, 2]] = var
        keep = j >= 0
        rms = np.asarray(est.rms_residual, float)[fused]
        self.sigma2[j[keep]] = np.where(np.isfinite(rms[keep]), rms[keep] ** 2, np.nan)
        self._set(j[keep], pos[keep], cov[keep], ci[keep], ok[keep])

    def _solve_warm(self, tags: np.ndarray) -> None:
        """One joint problem per tag of ``tags`` from all its reads, warm-started from its
        ok estimate (``_fit``; before a first verdict also ``_confirm``)."""
        table, sel = self._table(tags)
        b = self.buf
        ti = b.tag[sel]
        ai = b.ant[sel]
        fq, fi = np.unique(b.f[sel], return_inverse=True)
        nA = self.antenna_ids.size
        key = (ti * nA + ai) * fq.size + fi.ravel()
        _, track = np.unique(key, return_inverse=True)
        track = track.ravel()
        track_tag = np.zeros(int(track.max()) + 1, np.int64)
        track_tag[track] = ti
        uw = unwrap_tracks(track, table.t_s, table.phase_rad, table.freq_hz,
                           table.antenna_pos_m, self.unwrap_cfg, boresight=table.boresight)
        T = self.n_tags
        cand = np.zeros(T, bool)
        cand[tags] = True
        jp = joint_problems(uw, table, track_tag[uw.seg_track], T, self.locate_cfg,
                            self.config.min_reads, candidates=cand)
        st_idx = jp.tags
        if st_idx.size == 0:
            return
        sol = self._fit(jp.probs, self.pos_m[st_idx], jp.halfspace, jp.z_bounds)
        if self.config.confirm_cold and self.config.ci_method == "calibrated":
            sol = self._confirm(st_idx, jp.probs, jp.halfspace, jp.z_bounds, sol)
        ok = np.isin(sol.status, RELIABLE_STATUSES)
        self.status[st_idx] = sol.status
        self.sigma2[st_idx] = sol.out.cov.sigma2
        self._set(st_idx, sol.out.lm.p, sol.cov, sol.ci, ok)

    def _fit(self, probs: ProblemSet, p_init: np.ndarray, hs: np.ndarray, zb: np.ndarray | None
             ) -> _Fit:
        """One batched solve from p_init (G, 3) [m] with its CI, covariance and status; with
        the calibrated CI, a solution its z bounds hold against the data is "below_floor" /
        "wrong_half_space" (``relock.joint.mark_pulled``) and the rows that would be
        reliable pass the basin check (``relock.basin``: a warm start in a wrong basin is
        found, or its CI widened)."""
        cfg, calibrated = self.locate_cfg, self.config.ci_method == "calibrated"
        thr = self.config.ci_threshold_m

        def assess(o: SolveOutput) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            ci, cov = ci_and_cov(o, cfg, self.config.ci_method)
            st = status_of(o, cfg)
            if calibrated:
                st = mark_pulled(st, o, cov, cfg, zb)
            return ci, cov, st

        out = solve_problems(probs, self.solver_cfg, p_init=p_init, halfspace=hs,
                             z_bounds=zb)
        if not calibrated:
            return _Fit(out, *assess(out))

        def resolve(p0: np.ndarray, rows: np.ndarray) -> SolveOutput:
            return solve_rows(probs, self.solver_cfg, out, rows, p0, hs, zb)

        out, ci, cov, st = checked_solve(out, cfg, thr, hs, zb, assess, resolve,
                                         lambda s, c: reliable_rows(s, c, thr))
        return _Fit(out, ci, cov, st)

    def _confirm(self, st_idx: np.ndarray, probs: ProblemSet, hs: np.ndarray,
                 zb: np.ndarray | None,
                 sol: _Fit) -> _Fit:
        """Before a first reliable verdict, solve again from a start that knows no history
        (``relock.locate``'s own, cold): a warm start can sit in a wrong basin. A distinct
        minimum (outside the CI) that fits better replaces the warm one; one that fits
        nearly as well (likelihood ratio below the 95 % chi-square with 3 dof, the cost
        difference in units of sigma^2 times the calibrated-to-plain variance ratio, i.e.
        how many correlated reads count as one) widens the CI to reach it."""
        out, ci, cov, status = sol
        thr = self.config.ci_threshold_m
        new = (np.isin(status, RELIABLE_STATUSES) & np.all(ci <= thr, axis=1)
               & ~self.reliable[st_idx])
        if not new.any():
            return sol
        p_cold = self._cold_positions(st_idx[new])
        have = np.all(np.isfinite(p_cold), axis=1)
        rows = np.flatnonzero(new)[have]
        if rows.size == 0:
            return sol
        # the rows to confirm alone (each problem's solve is its own: the others' results
        # would be discarded)
        f2 = self._fit(probs.take_problems(rows), p_cold[have], hs[rows],
                       None if zb is None else zb[rows])
        out2 = merge_rows(out, f2.out, rows)
        ci2, cov2, status2 = ci.copy(), cov.copy(), np.array(status, copy=True)
        ci2[rows], cov2[rows], status2[rows] = f2.ci, f2.cov, f2.status
        p1, p2 = out.lm.p[rows], out2.lm.p[rows]
        far = ~np.all(np.abs(p2 - p1) <= ci[rows], axis=1)
        ok2 = np.isin(status2[rows], RELIABLE_STATUSES)
        plain = np.trace(out.cov.cov_p[rows], axis1=1, axis2=2)
        vif = np.maximum(np.trace(cov[rows], axis1=1, axis2=2) / np.where(plain > 0, plain,
                                                                         np.inf), 1.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            lr = np.abs(out2.lm.cost[rows] - out.lm.cost[rows]) / (out.cov.sigma2[rows] * vif)
        close = ~(lr >= CHI2_3_95)                      # NaN (undefined): treat as close
        better = far & ok2 & (out2.lm.cost[rows] < out.lm.cost[rows])
        gap = np.abs(p2 - p1)
        ci = ci.copy()
        cov = cov.copy()
        status = status.copy()
        take = rows[better]
        ci[take] = ci2[take] + np.where(close[better, None], gap[better], 0.0)
        cov[take] = cov2[take]
        status[take] = status2[take]
        amb = rows[far & ~better & close & ok2]
        ci[amb] = ci[amb] + gap[far & ~better & close & ok2]
        if take.size:
            lm = out.lm
            p = lm.p.copy()
            p[take] = out2.lm.p[take]
            cost = lm.cost.copy()
            cost[take] = out2.lm.cost[take]
            lm = dataclasses.replace(lm, p=p, cost=cost)
            sig = out.cov.sigma2.copy()
            sig[take] = out2.cov.sigma2[take]
            out = dataclasses.replace(out, lm=lm, cov=dataclasses.replace(out.cov, sigma2=sig))
        self.confirmations += int(rows.size)
        return _Fit(out, ci, cov, status)

    def _locate_fused(self, tags: np.ndarray
                      ) -> tuple[EstimateTable, np.ndarray, np.ndarray, np.ndarray]:
        """``relock.locate`` (joint, plain CI: cheap) on the tags' reads: (estimates, mask of
        the fused rows, tracker index of each fused row (-1: unknown), their xyz (n, 3) [m])."""
        table, _ = self._table(tags)
        # one antenna: its own row is the fused estimate (the joint solve would repeat it)
        single = self.antenna_ids.size == 1
        est = locate(table, fuse="none" if single else "joint",
                     ci_threshold_m=self.config.ci_threshold_m, ci_method="paper",
                     config=self.locate_cfg)
        fused = np.asarray(est.antenna) == (self.antenna_ids[0] if single else "fused")
        j = index_of(np.asarray(est.tag)[fused].astype(str), self.tag_ids)
        pos = np.column_stack([est.x[fused], est.y[fused], est.z[fused]])
        return est, fused, j, pos

    def _cold_positions(self, tags: np.ndarray) -> np.ndarray:
        """(len(tags), 3) fused positions [m] of ``relock.locate`` (joint, plain CI: cheap)
        on the tags' reads, NaN where it finds none."""
        _, _, j, pos = self._locate_fused(tags)
        slot = np.full(self.n_tags, -1)
        slot[tags] = np.arange(tags.size)
        out = np.full((tags.size, 3), np.nan)
        keep = (j >= 0) & (slot[np.maximum(j, 0)] >= 0)
        out[slot[j[keep]]] = pos[keep]
        return out

    def reset_groups(self, groups: np.ndarray) -> None:
        """Start ``groups`` (bool (G,) or indices) afresh, as a new locator would: their
        reads are forgotten and their tags unsolved, unheard and unreliable."""
        gsel = self._group_mask(groups)
        if not gsel.any():
            return
        rows = gsel[self.group_of]
        cfg = self.config
        self.pos_m[rows] = np.nan
        self.raw_pos_m[rows] = np.nan
        self.cov_m2[rows] = np.eye(3) * cfg.prior_std_m**2
        self.ci_m[rows] = np.inf
        self.reliable[rows] = False
        self.n_reads[rows] = 0
        self.sigma2[rows] = np.nan
        self.status[rows] = "unsolved"
        self._dirty[rows] = False
        self._n_at_solve[rows] = 0
        self._n_at_cold[rows] = 0
        self._mean6[rows] = 0.0
        self._placed[rows] = False
        self._updates[gsel] = 0
        b = self.buf
        n = b.n
        if gsel.all():
            b.n = 0
            self._dead_reads = 0
        elif n:
            tg = b.tag[:n]
            live = tg < self.n_tags
            dead = live & gsel[self.group_of[np.minimum(tg, self.n_tags - 1)]]
            tg[dead] = self.n_tags  # a row no selection picks
            self._dead_reads += int(dead.sum())
            if 2 * self._dead_reads > n:
                b.keep(tg < self.n_tags)
                self._dead_reads = 0
        self.revision += 1
        self.guess_revision += 1
        self.heard_revision += 1

    def set_group_tags(self, groups: np.ndarray, tag_ids: list[list[str] | np.ndarray]
                       ) -> None:
        """Give groups (k,) their own known tags, tag_ids[j] for groups[j] (each unique),
        which start afresh (`reset_groups`); a group's first len(tag_ids[j]) rows are its
        tags, the rest padding (rows never read). Widens every group's rows
        (`tags_per_group`, keeping every group's state) when a list is longer."""
        groups = np.asarray(groups, np.int64).reshape(-1)
        if groups.size == 0:
            return
        names = [np.asarray(t).astype(str).reshape(-1) for t in tag_ids]
        self.reset_groups(groups)
        need = max(int(t.size) for t in names)
        if need > self.tags_per_group:
            self._widen(need)
        T, G = self.tags_per_group, self.n_groups
        ids = self.tag_ids.astype(object)
        for g, t in zip(groups.tolist(), names):
            pre = "" if G == 1 else f"{g}|"  # the constructor's row names
            ids[g * T:(g + 1) * T] = [pre + x for x in t.tolist()] + [
                f"{pre}~pad{j}" for j in range(t.size, T)]
            self.group_n_tags[g] = t.size
            self.known[g * T:(g + 1) * T] = np.arange(T) < t.size
        self.tag_ids = ids.astype(str)
        self._tag_order = np.argsort(self.tag_ids)
        self._guess = None
        self.revision += 1
        self.guess_revision += 1
        self.heard_revision += 1

    #: per-row arrays (G * T, ...) and the value of a padding row
    _ROW_FILL = (("pos_m", np.nan), ("raw_pos_m", np.nan), ("ci_m", np.inf),
                 ("reliable", False), ("n_reads", 0), ("sigma2", np.nan),
                 ("status", "unsolved"), ("_dirty", False), ("_n_at_solve", 0),
                 ("_n_at_cold", 0), ("_mean6", 0.0), ("_slot", 0), ("_placed", False),
                 ("known", False))

    def _widen(self, T1: int) -> None:
        """Every group's rows widened to T1 tags (row g·T + t becomes g·T1 + t), each
        group's state kept; the new rows are padding."""
        G, T0 = self.n_groups, self.tags_per_group
        old = (np.arange(G)[:, None] * T1 + np.arange(T0)[None]).reshape(-1)  # (G * T0,)
        for name, fill in self._ROW_FILL:
            a = getattr(self, name)
            b = np.full((G * T1, *a.shape[1:]), fill, a.dtype)
            b[old] = a
            setattr(self, name, b)
        cov = np.tile(np.eye(3) * self.config.prior_std_m**2, (G * T1, 1, 1))
        cov[old] = self.cov_m2
        self.cov_m2 = cov
        self.mean_pos_m = self._mean6[:, :3]
        self.mean_bore = self._mean6[:, 3:]
        self._scratch = None
        buf = self.buf
        tg = buf.tag[:buf.n]
        dead = tg >= G * T0
        tg[:] = np.where(dead, G * T1, old[np.minimum(tg, G * T0 - 1)])
        self.tags_per_group = T1
        self.group_of = np.repeat(np.arange(G, dtype=np.int64), T1)
        ids = np.empty(G * T1, object)
        ids[old] = self.tag_ids.astype(object)
        for g in range(G):
            pre = "" if G == 1 else f"{g}|"
            ids[g * T1 + T0:(g + 1) * T1] = [f"{pre}~pad{j}" for j in range(T0, T1)]
        self.tag_ids = ids.astype(str)

    # ------------------------------------------------------------------ summaries
    def translation_aperture_m(self, tags: np.ndarray) -> np.ndarray:
        """(len(tags),) horizontal extent [m] of each tag's aperture driven at a fixed heading:
        the largest xy bounding-box diagonal of the antenna positions of one antenna's reads
        whose boresight azimuths lie within one ``heading_bin_deg`` bin (two bin grids offset
        by half a bin). Turning moves an antenna by its lever arm times the angle, at most
        ~lever · bin here; a sweep made by turning is a short arc round the robot's axis, on
        which a local fit finds confident minima near the robot (a wrong basin)."""
        tags = np.asarray(tags, np.int64)
        out = np.zeros(tags.size)
        if tags.size == 0:
            return out
        b = self.buf
        n = b.n
        slot = np.full(self.n_tags + 1, -1)  # the last row: reads of a reset group
        slot[tags] = np.arange(tags.size)
        sel = np.flatnonzero(slot[b.tag[:n]] >= 0)
        if sel.size == 0:
            return out
        row = slot[b.tag[sel]]
        az = np.arctan2(b.bore[sel, 1], b.bore[sel, 0])
        w = np.deg2rad(self.config.heading_bin_deg)
        nA = self.antenna_ids.size
        nb = int(np.ceil(2 * np.pi / w)) + 2
        for shift in (0.0, 0.5):
            key = (row * nA + b.ant[sel]) * nb + np.floor((az + np.pi) / w + shift).astype(int)
            u, inv = np.unique(key, return_inverse=True)
            inv = inv.ravel()
            lo = np.full((u.size, 2), np.inf)
            hi = np.full((u.size, 2), -np.inf)
            for j in range(2):
                np.minimum.at(lo[:, j], inv, b.pos[sel, j])
                np.maximum.at(hi[:, j], inv, b.pos[sel, j])
            d = np.hypot(hi[:, 0] - lo[:, 0], hi[:, 1] - lo[:, 1])
            np.maximum.at(out, u // (nA * nb), d)
        return out


class _Fit(NamedTuple):
    """One batched solve of the tracker with its CI95 (G, 3), covariance (G, 3, 3), status."""

    out: SolveOutput
    ci: np.ndarray
    cov: np.ndarray
    status: np.ndarray
