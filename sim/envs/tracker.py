"""Incremental Phase ReLock: re-solve only the tags that got new reads, warm-started.

`ReliabilityTracker` keeps every read the robot has collected (tag index, antenna, time,
phase, frequency, antenna position and boresight from the robot's *estimated* pose) and, on
`update()`, re-solves the joint multi-antenna problem ("fused" position of each tag) for the
tags with reads since the last update, all of them in one batch:

- a tag solved before is warm-started from its previous estimate (`relock.core.solve_problems`
  with `p_init`), so the batched LM converges in a few iterations;
- a tag never solved goes through `relock.locate(fuse="joint")` (the estimator's own
  per-antenna initialisation and half-space rule), then is warm from the next update on;
  cold solves are batched every `cold_every` updates, and a solved tag is solved cold again
  whenever its reads grew by `refresh_factor` since its last cold solve (so an early,
  wrong basin cannot trap the warm starts; O(log n) cold solves per tag). The cold solve
  only places a tag (plain CI, cheap); with the calibrated CI the tag is then solved warm
  from there in the same update, batched with the others, and that solve's CI decides.

Reliability rule: status ok, all three CI95 half-widths ≤ `ci_threshold_m`, and one antenna's
reads spanning at least `min_aperture_m` horizontally *at a fixed heading*
(`translation_aperture_m`: boresight azimuths within one 10° bin). A robot standing or
turning in place sweeps its antennas over a short arc round its own axis: the tag's range is
unresolved there, the local fit finds confident minima near the robot, and both CIs can
miss them (seen on the warehouse planner's turn-back: 2-3 m errors with 0.12 m CIs). The CI is
`ci_method="calibrated"` by default: `relock.core.calibrated_ci_cov` (an
effective-sample-size sandwich that accounts for residuals correlated along the path, plus
antenna-pose and path-shape error terms and plausibility checks), the CI of the testbed's
"ours" method; `path_scale_sigma` (default 0: free space) is its prior on an unmodelled
relative excess path length, ~0.2 where tags are read through their cartons (the warehouse's
back-of-box tags: the free-space fit pulls them 0.3-0.9 m towards the aisle, and only this
term makes their CI reach the truth). `ci_method="paper"` is the plain σ²(JᵀJ)⁻¹ of
"Trajectory Planning of a Moving Robot Empowers 3D Localization of RFID Tags with a Single
Antenna" (eqs. 7-10), which is over-confident on multipath-correlated residuals (tags it
calls reliable can be a metre off). A tag that became reliable can be frozen
(`freeze_reliable`): it keeps its estimate and is no longer re-solved.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

Z95 = 1.959963984540054
#: heading bin of the translation aperture [deg] (see `translation_aperture_m`)
HEADING_BIN_DEG = 10.0
#: 95 % quantile of chi-square with 3 degrees of freedom (a position's likelihood ratio)
CHI2_3_95 = 7.814727903251178
_SIX = np.arange(6)


class TrackerError(ValueError):
    """Bad input to the reliability tracker (one-line message)."""


@dataclass(frozen=True)
class TrackerState:
    """Snapshot of all tags (T known tags): what the robot believes now."""

    pos_m: np.ndarray  # (T, 3) estimated position [m], NaN if unsolved
    cov_m2: np.ndarray  # (T, 3, 3) position covariance [m²] (prior where unsolved)
    ci_m: np.ndarray  # (T, 3) CI95 half-widths [m], inf if unsolved
    reliable: np.ndarray  # (T,) bool
    heard: np.ndarray  # (T,) bool: at least one read
    n_reads: np.ndarray  # (T,) int reads collected


class _Buffer:
    """Growable column store of reads (amortised O(1) append)."""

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


class ReliabilityTracker:
    """Per-tag estimates, covariances and reliability, updated incrementally.

    tag_ids: the known tags (inventory list), length T; antenna_ids: reader antenna ids.
    prior_std_m: the position uncertainty assumed for an unsolved tag (its covariance is
    prior_std_m² I), used by the reward's log-det term and by the planner.
    """

    def __init__(self, tag_ids: list[str], antenna_ids: list[str], *, ci_threshold_m: float = 1.0,
                 min_reads: int = 12, prior_std_m: float = 2.0, freeze_reliable: bool = True,
                 resolve_growth: float = 0.15, cold_growth: float = 0.5, cold_every: int = 3,
                 refresh_factor: float = 2.0, max_iter: int = 20,
                 ci_method: str = "calibrated", floor_z_m: float | None = 0.0,
                 min_aperture_m: float = 0.0, path_scale_sigma: float = 0.0,
                 confirm_cold: bool = True, turn_sector_deg: float | None = None):
        if not ci_threshold_m > 0:
            raise TrackerError(f"ci_threshold_m={ci_threshold_m}; allowed: > 0 m")
        if ci_method not in ("calibrated", "paper"):
            raise TrackerError(f"ci_method={ci_method!r}; allowed: calibrated, paper")
        self.ci_method = ci_method
        self.min_aperture_m = float(min_aperture_m)
        self.confirm_cold = bool(confirm_cold)
        self.confirmations = 0  # tags re-solved from a cold start before a first verdict
        if ci_method == "calibrated":
            # import once here (it pulls scipy.stats, ~1-3 s), not in the first step
            from relock import calibration  # noqa: F401
        self.floor_z_m = None if floor_z_m is None else float(floor_z_m)
        self.tag_ids = np.asarray(tag_ids).astype(str)
        self.antenna_ids = np.asarray(antenna_ids).astype(str)
        self.ci_threshold_m = float(ci_threshold_m)
        self.min_reads = int(min_reads)
        self.prior_std_m = float(prior_std_m)
        self.freeze_reliable = bool(freeze_reliable)
        self.resolve_growth = float(resolve_growth)
        self.cold_growth = float(cold_growth)
        self.cold_every = max(int(cold_every), 1)
        self.refresh_factor = float(refresh_factor)
        self._updates = 0
        from relock.core import LocateConfig
        from relock.solver import SolverConfig
        from relock.unwrap import UnwrapConfig

        self.solver_cfg = SolverConfig(max_iter=int(max_iter), xtol_m=1e-6, ftol=1e-9)
        self.unwrap_cfg = UnwrapConfig(turn_sector_deg=turn_sector_deg)
        self.locate_cfg = LocateConfig(solver=self.solver_cfg, floor_z_m=self.floor_z_m,
                                       path_scale_sigma=float(path_scale_sigma),
                                       unwrap=self.unwrap_cfg)
        T = self.tag_ids.size
        self.buf = _Buffer()
        self.pos_m = np.full((T, 3), np.nan)
        self.raw_pos_m = np.full((T, 3), np.nan)  # last finite solution, whatever its status
        self.cov_m2 = np.tile(np.eye(3) * self.prior_std_m**2, (T, 1, 1))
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
        self.mean_pos_m = self._mean6[:, :3]  # mean antenna position of the tag's reads
        self.mean_bore = self._mean6[:, 3:]  # mean boresight of the tag's reads
        # caches of what only changes at a solve (`_set`) or with new reads of unplaced tags
        self._tag_order = np.argsort(self.tag_ids)
        self._ant_order = np.argsort(self.antenna_ids)
        self.revision = 0  # bumped whenever a tag's estimate, CI or verdict may change
        self.guess_revision = 0  # bumped whenever `guess_pos_m` may change
        self.heard_revision = 0  # bumped when a tag is heard for the first time (or may be)
        self._placed = np.zeros(T, bool)  # raw_pos_m finite: the guess ignores new reads
        self._logdet: tuple[int, float, np.ndarray, float] | None = None
        self._guess: tuple[int, np.ndarray] | None = None

    @property
    def n_tags(self) -> int:
        return int(self.tag_ids.size)

    @property
    def heard(self) -> np.ndarray:
        return self.n_reads > 0

    def state(self) -> TrackerState:
        return TrackerState(self.pos_m.copy(), self.cov_m2.copy(), self.ci_m.copy(),
                            self.reliable.copy(), self.heard.copy(), self.n_reads.copy())

    def add_reads(self, tag: np.ndarray, antenna: np.ndarray, t_s: np.ndarray,
                  phase_rad: np.ndarray, freq_hz: np.ndarray, antenna_pos_m: np.ndarray,
                  boresight: np.ndarray) -> None:
        """Append reads (length K arrays; tag/antenna as ids); reads of unknown tags are dropped."""
        k = np.asarray(t_s).shape[0]
        if k == 0:
            return
        ti = self._lookup(np.asarray(tag).astype(str), self.tag_ids, self._tag_order)
        ai = self._lookup(np.asarray(antenna).astype(str), self.antenna_ids, self._ant_order)
        self.add_read_rows(ti, ai, t_s, phase_rad, freq_hz, antenna_pos_m, boresight)

    def add_read_rows(self, ti: np.ndarray, ai: np.ndarray, t_s: np.ndarray,
                      phase_rad: np.ndarray, freq_hz: np.ndarray, antenna_pos_m: np.ndarray,
                      boresight: np.ndarray) -> None:
        """`add_reads` with tags and antennas as indices into `tag_ids` / `antenna_ids`
        (int (K,), -1: unknown, dropped)."""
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
        cnt = np.bincount(ti, minlength=T)
        u = np.flatnonzero(cnt)                       # the tags read (ascending)
        n_old = self.n_reads[u].astype(float)
        n_new = n_old + cnt[u]
        # per-tag sums of (pos, bore) in read order (np.bincount's, one pass for 6 columns),
        # in one bin per read tag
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
            newly_heard = not bool((n_old > 0).all())
            if newly_heard:
                self.heard_revision += 1
            if current and not newly_heard and self._guess is not None:
                # only the mean-boresight guesses of unplaced tags moved: refresh those rows
                rows = u[~self._placed[u]]
                g = self._guess[1]
                g[rows] = self._boresight_guess(rows)
                self._guess = (self.guess_revision, g)

    @staticmethod
    def _lookup(names: np.ndarray, universe: np.ndarray,
                order: np.ndarray | None = None) -> np.ndarray:
        """Index of each name in universe (-1: absent); order: argsort(universe) if known."""
        if order is None:
            order = np.argsort(universe)
        srt = universe[order]
        j = np.searchsorted(srt, names)
        j = np.clip(j, 0, max(srt.size - 1, 0))
        ok = srt.size > 0
        hit = (srt[j] == names) if ok else np.zeros(names.shape, bool)
        return np.where(hit, order[j] if ok else -1, -1).astype(np.int64)

    def guess_pos_m(self) -> np.ndarray:
        """(T, 3) best position guess: the ok estimate, else the last finite solution, else
        1.2 m along the mean boresight of the tag's reads; NaN if never heard."""
        return self._guess_array().copy()

    def _guess_array(self) -> np.ndarray:
        """`guess_pos_m` without the copy (do not modify)."""
        if self._guess is not None and self._guess[0] == self.guess_revision:
            return self._guess[1]
        g = self.pos_m.copy()
        need = ~np.all(np.isfinite(g), axis=1)
        raw_ok = need & np.all(np.isfinite(self.raw_pos_m), axis=1)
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
    def update(self) -> np.ndarray:
        """Re-solve the tags with new reads; returns the indices of tags that became reliable."""
        dirty = self._dirty & (self.n_reads >= self.min_reads)
        # re-solve only when the reads grew enough since the last solve (cost control)
        solved = np.all(np.isfinite(self.pos_m), axis=1)
        growth = np.where(solved, self.resolve_growth, self.cold_growth)
        dirty &= self.n_reads >= np.ceil(self._n_at_solve * (1.0 + growth))
        if self.freeze_reliable:
            dirty &= ~self.reliable
        # never-solved tags are solved cold in batches, every `cold_every` updates
        self._updates += 1
        if self._updates % self.cold_every != 1 and self.cold_every > 1:
            dirty &= solved
        self._dirty &= ~dirty
        idx = np.flatnonzero(dirty)
        if idx.size == 0:
            return idx
        was = self.reliable.copy()
        # warm start from an ok solution, except when the reads doubled since the tag's last
        # cold solve: then a cold solve again, so an early basin cannot trap the estimate
        cold_turn = self.cold_every == 1 or self._updates % self.cold_every == 1
        refresh = cold_turn & (self.n_reads >= self.refresh_factor * self._n_at_cold)
        warm = idx[np.all(np.isfinite(self.pos_m[idx]), axis=1) & ~refresh[idx]]
        cold = np.setdiff1d(idx, warm)
        self._n_at_cold[cold] = self.n_reads[cold]
        if cold.size:
            self._solve_cold(cold)
            if self.ci_method == "calibrated":
                # the cold solve placed the tags (plain CI: cheap); their calibrated CI comes
                # from a warm solve from there, batched with the other warm tags
                placed = cold[np.all(np.isfinite(self.pos_m[cold]), axis=1)]
                warm = np.union1d(warm, placed)
        if warm.size:
            self._solve_warm(warm)
        self._n_at_solve[idx] = self.n_reads[idx]
        self.solves += int(idx.size)
        return np.flatnonzero(self.reliable & ~was)

    def _table(self, tags: np.ndarray):
        from relock.io import ReadTable

        b = self.buf
        n = b.n
        mask = np.zeros(self.n_tags, bool)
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
        prior = np.eye(3) * self.prior_std_m**2
        c = np.where(finite[:, None, None], cov, prior)
        # never more uncertain than the prior (keeps the log-det term bounded)
        self.cov_m2[tags] = c
        # an aperture swept by turning (in place or nearly) leaves the tag's range
        # unresolved, whatever a local CI says: only translation at a fixed heading counts
        cand = good & np.all(ci <= self.ci_threshold_m, axis=1)
        wide = np.zeros(tags.size, bool)
        if cand.any():
            wide[cand] = self.translation_aperture_m(tags[cand]) >= self.min_aperture_m
        self.reliable[tags] = cand & wide
        self._placed[tags] = np.all(np.isfinite(self.raw_pos_m[tags]), axis=1)

    def _solve_cold(self, tags: np.ndarray) -> None:
        est, fused, j, pos = self._locate_fused(tags)
        ci = np.column_stack([est.ci_x[fused], est.ci_y[fused], est.ci_z[fused]])
        st = np.asarray(est.status)[fused]
        ok = np.isin(st, ("ok", "z_side_assumed"))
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
        from relock import core
        from relock.unwrap import unwrap_tracks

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
        seg_tag = track_tag[uw.seg_track]  # (S,) global tag index
        T = self.n_tags
        n_used = np.bincount(seg_tag[uw.seg], minlength=T)
        n_seg = np.bincount(seg_tag, minlength=T)
        solvable = np.zeros(T, bool)
        solvable[tags] = True
        solvable &= (n_used >= self.min_reads) & (n_used - 3 - n_seg >= 1)
        st_idx = np.flatnonzero(solvable)
        if st_idx.size == 0:
            return
        prob_of_tag = np.full(T, -1)
        prob_of_tag[st_idx] = np.arange(st_idx.size)
        seg_ok = solvable[seg_tag]
        probs = core._build(prob_of_tag[seg_tag], uw, table, seg_ok, st_idx.size)
        g = probs.pseg[probs.seg]
        zmax = np.full(probs.G, -np.inf)
        zmin = np.full(probs.G, np.inf)
        np.maximum.at(zmax, g, probs.pos[:, 2])
        np.minimum.at(zmin, g, probs.pos[:, 2])
        hs = (zmax - zmin) < self.locate_cfg.joint_halfspace_span_m
        zb = core.z_bounds_of(probs, core.side_constraint(probs, self.solver_cfg, hs),
                              self.floor_z_m)
        sol = self._fit(probs, self.pos_m[st_idx], hs, zb)
        if self.confirm_cold and self.ci_method == "calibrated":
            sol = self._confirm(st_idx, probs, hs, zb, sol)
        out, ci, cov, status = sol
        ok = np.isin(status, ("ok", "z_side_assumed"))
        self.status[st_idx] = status
        self.sigma2[st_idx] = out.cov.sigma2
        self._set(st_idx, out.lm.p, cov, ci, ok)

    def _fit(self, probs, p_init: np.ndarray, hs: np.ndarray, zb: np.ndarray):
        """(out, ci (G, 3), cov (G, 3, 3), status (G,)) of one batched solve from p_init."""
        from relock import core

        out = core.solve_problems(probs, self.solver_cfg, p_init=p_init, halfspace=hs,
                                  z_bounds=zb)
        if self.ci_method == "calibrated":
            ci, cov = self._calibrated(out)
        else:
            ci, cov = core._ci(out.cov, "normal"), out.cov.cov_p
        ci = core._mirror_ci(out, ci)   # assumed z side (horizontal boresight): reach the mirror
        return out, ci, cov, core._status(out, self.locate_cfg)

    def _confirm(self, st_idx: np.ndarray, probs, hs: np.ndarray, zb: np.ndarray, sol):
        """Before a first reliable verdict, solve again from a start that knows no history
        (``relock.locate``'s own, cold): a warm start can sit in a wrong basin. A distinct
        minimum (outside the CI) that fits better replaces the warm one; one that fits
        nearly as well (likelihood ratio below the 95 % chi-square with 3 dof, the cost
        difference in units of sigma^2 times the calibrated-to-plain variance ratio, i.e.
        how many correlated reads count as one) widens the CI to reach it."""

        out, ci, cov, status = sol
        thr = self.ci_threshold_m
        new = (np.isin(status, ("ok", "z_side_assumed")) & np.all(ci <= thr, axis=1)
               & ~self.reliable[st_idx])
        if not new.any():
            return sol
        p_cold = self._cold_positions(st_idx[new])
        have = np.all(np.isfinite(p_cold), axis=1)
        rows = np.flatnonzero(new)[have]
        if rows.size == 0:
            return sol
        p0 = out.lm.p.copy()
        p0[rows] = p_cold[have]
        out2, ci2, cov2, status2 = self._fit(probs, p0, hs, zb)
        p1, p2 = out.lm.p[rows], out2.lm.p[rows]
        far = ~np.all(np.abs(p2 - p1) <= ci[rows], axis=1)
        ok2 = np.isin(status2[rows], ("ok", "z_side_assumed"))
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
        return out, ci, cov, status

    def _locate_fused(self, tags: np.ndarray):
        """``relock.locate`` (joint, plain CI: cheap) on the tags' reads: (estimates, mask of
        the fused rows, tracker index of each fused row (-1: unknown), their xyz (n, 3) [m])."""
        import relock

        table, _ = self._table(tags)
        # one antenna: its own row is the fused estimate (the joint solve would repeat it)
        single = self.antenna_ids.size == 1
        est = relock.locate(table, fuse="none" if single else "joint",
                            ci_threshold_m=self.ci_threshold_m, ci_method="paper",
                            config=self.locate_cfg)
        fused = np.asarray(est.antenna) == (self.antenna_ids[0] if single else "fused")
        j = self._lookup(np.asarray(est.tag)[fused].astype(str), self.tag_ids)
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

    def _calibrated(self, out) -> tuple[np.ndarray, np.ndarray]:
        """(G, 3) CI95 half-widths and (G, 3, 3) position covariances of a solve, from
        `relock.core.calibrated_ci_cov` (the calibrated CI of `relock.locate`, with its
        one-height mirror rule)."""
        from relock import core

        return core.calibrated_ci_cov(out, self.floor_z_m,
                                      self.locate_cfg.beam_half_angle_deg,
                                      self.locate_cfg.path_scale_sigma)

    # ------------------------------------------------------------------ summaries
    def translation_aperture_m(self, tags: np.ndarray) -> np.ndarray:
        """(len(tags),) horizontal extent [m] of each tag's aperture driven at a fixed heading:
        the largest xy bounding-box diagonal of the antenna positions of one antenna's reads
        whose boresight azimuths lie within one `HEADING_BIN_DEG` bin (two bin grids offset
        by half a bin). Turning moves an antenna by its lever arm times the angle, at most
        ~lever · bin here; a sweep made by turning is a short arc round the robot's axis, on
        which a local fit finds confident minima near the robot (a wrong basin)."""
        tags = np.asarray(tags, np.int64)
        out = np.zeros(tags.size)
        if tags.size == 0:
            return out
        b = self.buf
        n = b.n
        slot = np.full(self.n_tags, -1)
        slot[tags] = np.arange(tags.size)
        sel = np.flatnonzero(slot[b.tag[:n]] >= 0)
        if sel.size == 0:
            return out
        row = slot[b.tag[sel]]
        az = np.arctan2(b.bore[sel, 1], b.bore[sel, 0])
        w = np.deg2rad(HEADING_BIN_DEG)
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

    def logdet_terms(self, floor_std_m: float) -> np.ndarray:
        """(T,) per-tag uncertainty in [0, 1]: log det of the covariance between the floor
        (floor_std_m² I, 0) and the prior (prior_std_m² I, 1); a reliable tag counts 0."""
        return self._logdet_cached(floor_std_m)[0].copy()

    def logdet_sum(self, floor_std_m: float) -> float:
        """Sum of `logdet_terms` (cached between solves)."""
        return self._logdet_cached(floor_std_m)[1]

    def _logdet_cached(self, floor_std_m: float) -> tuple[np.ndarray, float]:
        c = self._logdet
        if c is not None and c[0] == self.revision and c[1] == floor_std_m:
            return c[2], c[3]
        sign, ld = np.linalg.slogdet(self.cov_m2)
        lo = 3.0 * np.log(floor_std_m**2)
        hi = 3.0 * np.log(self.prior_std_m**2)
        ld = np.where(sign > 0, ld, hi)
        u = np.clip((ld - lo) / (hi - lo), 0.0, 1.0)
        out = np.where(self.reliable, 0.0, u)
        self._logdet = (self.revision, float(floor_std_m), out, float(out.sum()))
        return out, self._logdet[3]
