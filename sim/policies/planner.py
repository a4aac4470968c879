"""Information-driven planner: steer where the predicted reads shrink the unreliable tags'
CIs the most per metre driven.

Each decision scores candidate lanes (lateral offsets from the start line) or headings over a
60 s horizon (at most 1.8 m of driving): the expected decrease of the tags' per-axis CI
uncertainty, from their current Fisher information and the reads the path would bring, per
metre. The model and the fallback rules (standing still, re-anchoring, turning back) are
explained in `docs/planner.md`.
"""

from __future__ import annotations

import numpy as np

from relock.backend import use_numba
from relock.primitives import C0_M_S, Z95, wavenumber_rad_m
from sim.envs.geometry import arc
from sim.envs.relock_env import RelockEnv, as_relock_env
from sim.envs.tracker import ReliabilityTracker
from sim.policies.base import Env, Info
from sim.policies.scripted import lateral_free_m, wrap_heading
from sim.radio.scene import segment_transmission


class InfoPlanner:
    """Greedy expected-Fisher-information planner over (heading, speed) candidates."""

    name = "planner"

    def __init__(self, headings_deg: tuple[float, ...] = (-30.0, -15.0, 0.0, 15.0, 30.0),
                 speed_levels: tuple[float, ...] = (1.0,), horizon_s: float = 60.0,
                 horizon_m: float = 1.8,
                 samples: int = 15, read_range_m: float = 4.0,
                 sigma_rad: float = 0.15, cross_bonus: float = 1.0, keep_bonus: float = 0.2,
                 clearance_m: float = 0.05, time_m_per_s: float | None = None,
                 gain_1ps: float = 2.0, commit_s: float = 0.0,
                 default_tau: float = 20.0, fade_db: float = 10.0,
                 measure: str = "axes", turn_back_at: float | None = 0.5,
                 turn_back_unheard: float = 0.5, turn_back_quiet_s: float = 30.0,
                 fit_room: bool = True,
                 stop_when_done: bool = True, lanes: int = 6,
                 lane_gain_rad_m: float = 1.5, model_path_scale: bool = True,
                 occlusion: bool = False) -> None:
        self.cands0 = np.array([(v, np.deg2rad(h)) for v in speed_levels for h in headings_deg],
                               float)  # (C, 2): speed fraction, heading relative to the axis
        self.cands = self.cands0.copy()
        #: narrow the headings to the lateral room beside the aisle axis (see `reset`)
        self.fit_room = bool(fit_room)
        self.horizon_s = float(horizon_s)
        #: ... and at most this far at the env's top speed [m] (a faster robot in a small
        #: room otherwise finds every candidate blocked)
        self.horizon_m = float(horizon_m)
        self._h_s = self.horizon_s
        self.samples = int(samples)
        self.read_range_m = float(read_range_m)
        self.sigma_rad = float(sigma_rad)
        self.cross_bonus = float(cross_bonus)
        self.keep_bonus = float(keep_bonus)
        self.clearance_m = float(clearance_m)
        #: metres a second of time is worth in the score's denominator (None: half the
        #: env's top speed, so half speed must gain ≥ 2/3 of full speed's information)
        self.time_m_per_s = time_m_per_s
        self.gain_1ps = float(gain_1ps)
        #: a chosen candidate is kept this long [s] (unless it becomes blocked): greedy
        #: re-planning every step zig-zags on noisy scores
        self.commit_s = float(commit_s)
        #: plain-to-calibrated information deflation before any tag is solved
        self.default_tau = float(default_tau)
        self.fade_db = float(fade_db)
        #: per-tag uncertainty of the score: "axes" (per-axis CI, the reliability rule) or
        #: "logdet" (the env reward's term)
        self.measure = str(measure)
        #: reverse the aisle axis once at this fraction of the budget when at least
        #: `turn_back_unheard` of the known tags are unheard (None: never)
        self.turn_back_at = turn_back_at
        self.turn_back_unheard = float(turn_back_unheard)
        #: ... and no new tag has been heard for this long [s] (the way out has stopped
        #: bringing tags into view; in a long aisle it keeps doing so)
        self.turn_back_quiet_s = float(turn_back_quiet_s)
        #: stand still once every tag of the inventory is heard and no candidate is expected
        #: to teach anything (driving on only adds metres)
        self.stop_when_done = bool(stop_when_done)
        #: lanes > 0: candidates are (speed, target lateral offset [m] from the aisle axis
        #: line), `lanes` offsets spread over the free room on both sides, followed by
        #: ψ = clip(lane_gain · offset error, ±widest heading); 0: fixed headings
        self.lanes = int(lanes)
        self.lane_gain_rad_m = float(lane_gain_rad_m)
        #: model the env's path-scale prior (RelockEnv.path_scale_sigma > 0) as a nuisance
        #: parameter of every tag's information (see `_pos_info`)
        self.model_path_scale = bool(model_path_scale)
        self.scale_sigma = 0.0
        #: read model with line-of-sight occlusion by the scene's boxes (off: free space)
        self.occlusion = bool(occlusion)
        self.f_hz = 0.0  # the reader's mean carrier [Hz] (set by `reset`)
        self.speed_levels = tuple(float(v) for v in speed_levels)
        self.psi_max = float(np.max(np.abs(self.cands0[:, 1])))
        self.last_scores: np.ndarray | None = None
        self._n_heard, self._t_new_s = 0, 0.0
        self._reanchoring = False

    def reset(self, env: Env, info: Info) -> None:
        self.env: RelockEnv = as_relock_env(env)
        self._prev = -1
        self._until_s = -np.inf
        self._turned = False
        self._reanchoring = False
        self._n_heard, self._t_new_s = 0, 0.0
        pose = np.asarray(info["pose_est"], float)
        cfg = self.env.cfg
        h_s = self.horizon_m / max(cfg.max_speed_mps, 1e-9)
        # the shorter of the two horizons (equal ones: the time one, bit for bit)
        self._h_s = self.horizon_s if h_s >= self.horizon_s * (1 - 1e-9) else float(h_s)
        self._set_axis(pose, cfg.max_speed_mps * cfg.time_budget_s)
        sig = float(getattr(self.env, "path_scale_sigma", 0.0) or 0.0)
        self.scale_sigma = sig if self.model_path_scale else 0.0
        rc = self.env.reader_cfg
        self.f_hz = f_hz = float(np.mean(rc.channels_hz))
        self.k_rad_m = float(wavenumber_rad_m(f_hz))
        self.gap_m = C0_M_S / f_hz / 4.0  # relock's unwrapping gap rule (λ/4)
        reader = self.env.reader
        #: columns of the antennas in the reader's port cycle (None: all of them, in order)
        cols = list(dict.fromkeys(int(c) for c in reader.port_cols))
        self.ports = None if cols == list(range(len(self.env.antenna_ids))) else np.array(cols)
        #: the longest a port waits for its next visit [s]: a fixed-dwell reader's cycle; a
        #: reader switching at round ends is back after one round of each other port
        #: (milliseconds), so the tags' own read rates set the interval (`_predicted_info`)
        self.cycle_s = 0.0 if reader.round_switch else reader.cycle_s
        # forward link: power at the tag at boresight and 1 m minus its sensitivity [dB]
        # (circular to linear polarisation: −3 dB), and the patch's cos^q power pattern
        lam_m = C0_M_S / f_hz
        ant = rc.antenna
        self.margin_1m_db = (rc.tx_power_dbm - ant.cable_loss_db + ant.gain_dbic - 3.0
                             + rc.tag.gain_dbi - 20 * np.log10(4 * np.pi / lam_m)
                             - rc.tag.sensitivity_dbm)
        self.pattern_q = float(np.log(0.5) / np.log(np.cos(np.deg2rad(ant.hpbw_deg / 2))))

    def _set_axis(self, pose: np.ndarray, path_m: float) -> None:
        """Take the aisle axis from planar pose (3,) and fit the candidates to the lateral room
        beside `path_m` [m] of it."""
        self.yaw0 = float(pose[2])
        self.cands = self.cands0.copy()
        self.origin = np.asarray(pose[:2], float).copy()
        self.psi_max = float(np.max(np.abs(self.cands0[:, 1])))
        if self.fit_room or self.lanes > 0:
            free_m = lateral_free_m(self.env, pose, path_m, +1.0)
        if self.fit_room:
            # the widest heading swings the robot by no more than the free room on the
            # antennas' side over half the path the budget allows (the V route's rule): in a
            # narrow aisle a wide heading only trades forward progress for a rack face too
            # close to read well
            psi_max = float(np.arcsin(np.clip(free_m / max(0.5 * path_m, 1e-6), 0.0, 1.0)))
            widest = float(np.max(np.abs(self.cands0[:, 1])))
            if widest > psi_max > 0:
                self.cands[:, 1] *= psi_max / widest
                self.psi_max = psi_max
        if self.lanes > 0:
            self.free_m = (free_m, lateral_free_m(self.env, pose, path_m, -1.0))
            self._set_lanes()

    def _set_lanes(self) -> None:
        """Lane candidates (speed, lateral offset [m]) over the free room (left, right)."""
        left, right = self.free_m
        offs = np.linspace(-0.5 * right, left, self.lanes) if self.lanes > 1 else np.zeros(1)
        self.cands = np.array([(v, o) for v in self.speed_levels for o in offs], float)

    def _lateral_m(self, pose: np.ndarray) -> float:
        """Signed offset [m] of a planar pose (3,) to the left of the aisle axis line."""
        d = np.asarray(pose[:2], float) - self.origin
        return float(-np.sin(self.yaw0) * d[0] + np.cos(self.yaw0) * d[1])

    def _psi_ref(self, target: float, pose: np.ndarray) -> float:
        """Heading [rad] relative to the aisle axis a candidate asks for at pose (3,)."""
        if self.lanes <= 0:
            return float(target)
        err = target - self._lateral_m(pose)
        return float(np.clip(self.lane_gain_rad_m * err, -self.psi_max, self.psi_max))

    # ------------------------------------------------------------------ information
    def _sigma2(self, tags: np.ndarray) -> np.ndarray:
        """(n,) phase residual variance [rad²] per tag: the tracker's, else the median of the
        solved tags', else sigma_rad²."""
        s2 = self.env.tracker.sigma2
        fin = np.isfinite(s2)
        default = float(np.median(s2[fin])) if fin.any() else self.sigma_rad**2
        out = s2[tags].copy()
        return np.where(np.isfinite(out), np.maximum(out, self.sigma_rad**2 / 4), default)

    @staticmethod
    def _schur(J: np.ndarray, grp: np.ndarray, tag_of_grp: np.ndarray, n: int,
               w: np.ndarray) -> np.ndarray:
        """(n, D, D) Σ_groups (Σ w jjᵀ − (Σ w j)(Σ w j)ᵀ / Σ w) of Jacobian rows J (N, D): one
        unknown offset per group (an unwrapping segment of one tag and antenna), summed per
        tag (no 1/σ²)."""
        G = tag_of_grp.size
        D = J.shape[1]
        cnt = np.bincount(grp, w, G)
        s = np.stack([np.bincount(grp, w * J[:, i], G) for i in range(D)], axis=1)  # (G, D)
        out = np.zeros((G, D, D))
        for i in range(D):
            for j in range(i, D):
                v = np.bincount(grp, w * J[:, i] * J[:, j], G)
                out[:, i, j] = out[:, j, i] = v
        out -= np.einsum("gi,gj->gij", s, s) / np.maximum(cnt, 1e-9)[:, None, None]
        res = np.zeros((n, D, D))
        np.add.at(res, tag_of_grp, out)
        return res

    def _reads_info(self, tags: np.ndarray, guess: np.ndarray) -> np.ndarray:
        """(n, 3, 3) plain Fisher information ΣJᵀJ/σ² of the reads collected so far about
        each tag's position at `guess` (n, 3), one offset per unwrapping segment (a new one
        wherever the antenna moved more than λ/4 between two reads)."""
        tr = self.env.tracker
        b = tr.buf
        n = tags.size
        D = 4 if self.scale_sigma > 0 else 3
        out = np.zeros((n, D, D))
        local = np.full(tr.n_tags, -1)
        local[tags] = np.arange(n)
        sel = np.flatnonzero(local[b.tag[: b.n]] >= 0)
        if sel.size == 0:
            return out
        li = local[b.tag[sel]]
        ai = b.ant[sel]
        order = np.lexsort((b.t[sel], ai, li))
        sel, li, ai = sel[order], li[order], ai[order]
        pos = b.pos[sel]
        brk = np.ones(sel.size, bool)
        brk[1:] = (li[1:] != li[:-1]) | (ai[1:] != ai[:-1]) | \
            (np.linalg.norm(np.diff(pos, axis=0), axis=1) > self.gap_m)
        grp = np.cumsum(brk) - 1
        tag_of_grp = li[brk]
        d = guess[li] - pos
        r = np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-6)
        J = self._jac(d, r[:, 0])
        I_raw = self._schur(J, grp, tag_of_grp, n, np.ones(sel.size))
        return I_raw / self._sigma2(tags)[:, None, None]

    def _jac(self, d: np.ndarray, r: np.ndarray) -> np.ndarray:
        """(N, D) phase Jacobian rows [rad/m] of antenna-to-tag vectors d (N, 3), ranges r (N,)
        [m]: ∂φ/∂p = k d/r, and with the path-scale nuisance e (φ = k r (1 + e)) ∂φ/∂e = k r."""
        J = self.k_rad_m * d / r[:, None]
        if self.scale_sigma > 0:
            J = np.column_stack([J, self.k_rad_m * r])
        return J

    def _pos_info(self, info: np.ndarray) -> np.ndarray:
        """(n, 3, 3) position information of (n, D, D) matrices: with the path-scale nuisance
        (D = 4; the env's calibrated CI carries a prior N(0, path_scale_sigma²) on a common
        relative excess path length of a tag's reads) its Schur complement — a one-sided,
        constant-standoff pass cannot tell the scale from the range, so the CI keeps ≈ 1.96 σ
        × the standoff across the pass (the warehouse's back-of-box tags); range diversity
        (changing the standoff) or a nearer pass shrinks it."""
        if info.shape[-1] == 3:
            return info
        c = info[:, :3, 3]
        return info[:, :3, :3] - np.einsum("ni,nj->nij", c, c) / info[:, 3, 3][:, None, None]

    def _current_info(self, tags: np.ndarray, guess: np.ndarray) -> tuple[np.ndarray, float]:
        """(n, D, D) information about each tag's position (and the path scale, D = 4) now,
        and the deflation τ ≥ 1 of plain information: the prior plus the plain information
        of its reads / τ; where the tag has an ok solution, the position block is set so that
        `_pos_info` gives the inverse of the tracker's (calibrated) covariance, the scale
        coupling staying the model's. τ = median over the solved tags of tr(plain) /
        tr(calibrated) position information — how many correlated reads the calibrated CI
        counts as one (`default_tau` before any solve)."""
        tr = self.env.tracker
        n = tags.size
        plain = self._reads_info(tags, guess)
        D = plain.shape[-1]
        prior = np.full(D, 1.0 / tr.prior_std_m**2)
        if D == 4:
            prior[3] = 1.0 / self.scale_sigma**2
        info = np.tile(np.diag(prior), (n, 1, 1))
        solved = np.all(np.isfinite(tr.pos_m[tags]), axis=1)
        tau = self.default_tau
        cal = None
        if solved.any():
            cal = np.linalg.inv(tr.cov_m2[tags[solved]])
            with np.errstate(invalid="ignore", divide="ignore"):
                ratio = np.trace(plain[solved, :3, :3], axis1=1, axis2=2) / \
                    np.trace(cal, axis1=1, axis2=2)
            ratio = ratio[np.isfinite(ratio) & (ratio > 0)]
            if ratio.size:
                tau = float(np.clip(np.median(ratio), 1.0, 1e4))
        info += plain / tau
        if cal is not None:
            if D == 4:
                c = info[solved, :3, 3]
                cal = cal + np.einsum("ni,nj->nij", c, c) / info[solved, 3, 3][:, None, None]
            info[solved, :3, :3] = cal
        return info, tau

    def _p_read(self, pos_m: np.ndarray, a: np.ndarray, bore: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
        """Read probability (n, M, A) of tags at pos_m (n, 3) from antennas at a (M, A, 3)
        with boresights bore (M, A, 3), and the tag-to-antenna vectors (n, M, A, 3): from
        the forward-link margin, 0 at the tag's sensitivity, 1 at `fade_db` above it."""
        d = pos_m[:, None, None, :] - a[None]
        r = np.maximum(np.linalg.norm(d, axis=-1), 1e-6)
        cosb = np.einsum("nmai,mai->nma", d, bore) / r
        margin = self.margin_1m_db - 20 * np.log10(r) + \
            10 * self.pattern_q * np.log10(np.maximum(cosb, 1e-3))
        live = (cosb > 0) & (r <= self.read_range_m)
        if self.occlusion and live.any():
            # line-of-sight loss through the scene's boxes (metal: blocked; cardboard: its
            # slab loss), from the env's radio scene, i.e. a known 3D map of the racks
            ch = self.env.reader.channel
            a_b = np.broadcast_to(a[None], d.shape)[live]
            t_b = np.broadcast_to(pos_m[:, None, None, :], d.shape)[live]
            T = np.abs(segment_transmission(ch.scene, a_b, t_b, np.full(a_b.shape[0], self.f_hz),
                                            ch.clearance_m))
            margin[live] += 20 * np.log10(np.maximum(T, 1e-12))
        p = np.clip(margin / self.fade_db, 0.0, 1.0) * live
        return p, d

    def _read_rates(self, guess: np.ndarray, poses: np.ndarray, rate_hz: float,
                    crowd_m: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Expected reads per second (n, M, A) of tags at `guess` (n, 3) from the antennas of
        the reader's port cycle along planar poses (M, 3), the tag-to-antenna vectors
        (n, M, A, 3) and the antenna positions (M, A, 3).

        Without `crowd_m`, rate_hz is the reads per second of one (tag, antenna) pair in
        view. With it (the positions (N, 3) of every tag the reader may power), rate_hz is
        the reader's total throughput [reads/s]: slotted Aloha shares it among the tags an
        antenna powers, each antenna being active 1/A of the time."""
        a, R = self.env.mount_poses(poses)  # (M, A, 3), (M, A, 3, 3)
        if self.ports is not None:  # only the antennas in the reader's port cycle read
            a, R = a[:, self.ports], R[:, self.ports]
        bore = R[..., 2]
        p_read, d = self._p_read(guess, a, bore)
        if crowd_m is None:
            return rate_hz * p_read, d, a
        n_powered = self._p_read(crowd_m, a, bore)[0].sum(axis=0)  # (M, A)
        return rate_hz / a.shape[1] * p_read / np.maximum(n_powered, 1.0)[None], d, a

    def _predicted_info(self, tags: np.ndarray, guess: np.ndarray, poses: np.ndarray,
                        rate_hz: float, sigma2: np.ndarray,
                        crowd_m: np.ndarray | None = None) -> np.ndarray:
        """(n, 3, 3) expected information of the reads along planar poses (M, 3) sampled
        over the horizon (rate_hz and crowd_m: see `_read_rates`)."""
        rate, d, a = self._read_rates(guess, poses, rate_hz, crowd_m)
        M, A = a.shape[:2]
        dt = self._h_s / M
        r = np.maximum(np.linalg.norm(d, axis=-1), 1e-6)
        # antenna travel between two reads of a tag beyond λ/4 breaks the unwrapping: a read
        # past a break is its own segment (no position information); the linked reads
        # between two breaks share one offset
        interval_s = np.maximum(self.cycle_s, 1.0 / np.maximum(rate, 1e-6))
        step = np.linalg.norm(np.diff(np.concatenate([a[:1], a]), axis=0), axis=2)  # (M, A)
        broken = step[None] / dt * interval_s > self.gap_m  # (n, M, A)
        seg = np.cumsum(broken, axis=1)
        w = rate * ~broken * dt  # expected reads per (tag, sample, antenna)
        n = tags.size
        S = int(seg.max()) + 1
        J = self._jac(d.reshape(-1, 3), r.reshape(-1))
        grp = (np.arange(n)[:, None, None] * A + np.arange(A)[None, None, :]) * S + seg
        tag_of_grp = np.repeat(np.arange(n), A * S)
        I = self._schur(J, grp.reshape(-1), tag_of_grp, n, w.reshape(-1).astype(float))
        return I / sigma2[:, None, None]

    def _path(self, pose: np.ndarray, v_mps: float, target: float, tau: np.ndarray
              ) -> np.ndarray:
        """(M, 3) poses at times tau (M,) of the heading loop towards yaw0 + ψ at v (ψ: the
        candidate's heading, or its lane's steering, `_psi_ref`)."""
        cfg = self.env.cfg
        sub = 4
        if use_numba("auto"):  # the same loop compiled (`sim.envs.kernels.heading_path`)
            from sim.envs.kernels import heading_path

            return heading_path(float(pose[0]), float(pose[1]), float(pose[2]), float(v_mps),
                                float(target), np.asarray(tau, np.float64), float(self.yaw0),
                                self.gain_1ps, float(cfg.max_turn_rad_s), self.lanes,
                                float(self.origin[0]), float(self.origin[1]),
                                self.lane_gain_rad_m, self.psi_max, sub)
        out = np.zeros((tau.size, 3))
        p = np.asarray(pose, float)
        t_prev = 0.0
        for i, t in enumerate(tau):
            h = (t - t_prev) / sub
            for _ in range(sub):
                err = wrap_heading(self.yaw0 + self._psi_ref(target, p) - p[2])
                om = float(np.clip(self.gain_1ps * err, -cfg.max_turn_rad_s, cfg.max_turn_rad_s))
                p = arc(p, v_mps, om, np.array([h]))[0]
            out[i] = p
            t_prev = t
        return out

    def _uncertainty(self, info: np.ndarray, tr: ReliabilityTracker) -> np.ndarray:
        """(n,) uncertainty in [0, 1] (1 = prior, 0 = reliable) of information matrices
        (n, 3, 3).

        ``measure="axes"``: the mean over the three axes of log(CI95/threshold) /
        log(CI95 of the prior/threshold), clipped to [0, 1] per axis — the reliability rule
        asks every axis's half-width to be below the threshold, and a thin ellipsoid (small
        determinant, one long axis) is not reliable. ``measure="logdet"``: the env reward's
        log-det term."""
        if self.measure == "logdet":
            _, ld = np.linalg.slogdet(info)
            lo = 3.0 * np.log((tr.ci_threshold_m / Z95) ** 2)
            hi = 3.0 * np.log(tr.prior_std_m**2)
            return np.clip((-ld - lo) / (hi - lo), 0.0, 1.0)
        ci = self._ci95(info)
        span = np.log(Z95 * tr.prior_std_m / tr.ci_threshold_m)
        with np.errstate(divide="ignore"):
            u = np.clip(np.log(np.maximum(ci, 1e-12) / tr.ci_threshold_m) / span, 0.0, 1.0)
        return u.mean(axis=1)

    @staticmethod
    def _ci95(info: np.ndarray) -> np.ndarray:
        """(n, 3) CI95 half-widths [m] of information matrices (n, 3, 3) (inf if singular)."""
        try:
            cov = np.linalg.inv(info)
        except np.linalg.LinAlgError:
            cov = np.linalg.pinv(info)
        d = np.diagonal(cov, axis1=1, axis2=2)
        return np.where(d > 0, Z95 * np.sqrt(np.abs(d)), np.inf)

    # ------------------------------------------------------------------ decision
    def act(self, obs: np.ndarray, info: Info) -> np.ndarray:
        env = self.env
        cfg = env.cfg
        tr = env.tracker
        pose = np.asarray(info["pose_est"], float)
        self._maybe_turn_back(tr, env.t_s, cfg.time_budget_s)
        h_s = self._h_s
        tau = np.linspace(h_s / self.samples, h_s, self.samples)
        C = self.cands.shape[0]
        paths = np.stack([self._path(pose, cfg.max_speed_mps * v, psi, tau)
                          for v, psi in self.cands])  # (C, M, 3)
        clear = env.footprint.clearance_m(paths[:, :, :2].reshape(-1, 2)).reshape(C, -1)
        feasible = clear.min(axis=1) >= self.clearance_m
        if self._prev >= 0 and env.t_s < self._until_s - 1e-9 and feasible[self._prev]:
            return self._command(self._prev, pose)
        guess = tr.guess_pos_m()
        todo = np.flatnonzero(tr.heard & ~tr.reliable & np.all(np.isfinite(guess), axis=1))
        scores = np.zeros(C)
        if todo.size:
            g = guess[todo]
            near = np.linalg.norm(g[:, :2] - pose[:2], axis=1) <= self.read_range_m + \
                cfg.max_speed_mps * h_s
            todo, g = todo[near], g[near]
        if todo.size:
            I0, tau_corr = self._current_info(todo, g)
            u0 = self._uncertainty(self._pos_info(I0), tr)
            s2 = self._sigma2(todo)
            # the reader's throughput, shared among the tags each antenna powers
            rate = env.reads_total / env.t_s if env.t_s > 0 else 50.0
            crowd = guess[tr.heard & np.all(np.isfinite(guess), axis=1)]
            thr = tr.ci_threshold_m
            t_w = (0.5 * cfg.max_speed_mps if self.time_m_per_s is None
                   else self.time_m_per_s)
            for c in range(C):
                if not feasible[c]:
                    continue
                I1 = I0 + self._predicted_info(todo, g, paths[c], rate, s2, crowd) / tau_corr
                P1 = self._pos_info(I1)
                u1 = self._uncertainty(P1, tr)
                ci = self._ci95(P1)
                cross = np.all(ci <= thr, axis=1)
                gain = float(np.sum(u0 - u1)) + self.cross_bonus * float(cross.sum())
                metres = cfg.max_speed_mps * self.cands[c, 0] * h_s
                scores[c] = gain / (metres + t_w * h_s)
        if self._prev >= 0:
            # hysteresis: switch only for a clear gain (noisy scores otherwise zig-zag)
            scores[self._prev] *= 1.0 + self.keep_bonus
        self.last_scores = scores
        if not feasible.any():
            if not self._reanchoring and self._reanchor(pose, tau):
                self._reanchoring = True  # once per decision: the new axis's lanes may be
                try:                      # blocked too, and then the robot turns in place
                    return self.act(obs, info)
                finally:
                    self._reanchoring = False
            # boxed in: turn in place (the circular footprint cannot hit anything) towards
            # the side whose paths end most open
            self._prev = -1
            c_open = int(np.argmax(clear[:, -1]))
            side = np.sign(self._psi_ref(self.cands[c_open, 1], pose)) or 1.0
            return np.array([-1.0, side], np.float32)
        if not np.any(scores[feasible] > 1e-12):
            if self.stop_when_done and bool(tr.heard.all()):
                # the whole inventory heard and nothing left to learn: stand still
                self._prev = -1
                return np.array([-1.0, 0.0], np.float32)
            # nothing to learn in reach: along the axis at full speed if free, else the most
            # open candidate
            psi0 = np.array([self._psi_ref(t, pose) for t in self.cands[:, 1]])
            ahead = int(np.argmin(np.abs(psi0) - self.cands[:, 0]))
            best = ahead if feasible[ahead] else int(np.argmax(clear.min(axis=1)))
        else:
            best = int(np.argmax(np.where(feasible, scores, -np.inf)))
        self._prev = best
        self._until_s = env.t_s + self.commit_s
        return self._command(best, pose)

    def _reanchor(self, pose: np.ndarray, tau: np.ndarray) -> bool:
        """Boxed in on the current axis (every candidate's path hits something): if the
        straight path ahead of the current heading is clear over the horizon, make it the new
        aisle axis (lanes fitted to the room beside the path the budget has left) and return
        True; the robot then turns in place until one is."""
        env = self.env
        cfg = env.cfg
        ahead = arc(np.asarray(pose, float), cfg.max_speed_mps, 0.0, tau)
        if env.footprint.clearance_m(ahead[:, :2]).min() < self.clearance_m:
            return False
        self._set_axis(pose, cfg.max_speed_mps * max(cfg.time_budget_s - env.t_s, 1.0))
        self._prev = -1
        return True

    def _maybe_turn_back(self, tr: ReliabilityTracker, t_s: float, budget_s: float) -> None:
        """The aisle's other side: the antennas look to the left only, so the tags on the
        right of the aisle axis are never heard on the way out. Once `turn_back_at` of the
        budget has elapsed and at least `turn_back_unheard` of the inventory is still unheard,
        reverse the aisle axis once (the heading loop turns the robot round, nearly in
        place: the turn costs time, not metres) and let the planner drive the way back with
        the other side in view."""
        if self._turned or self.turn_back_at is None:
            return
        n_heard = int(np.sum(tr.heard))
        if n_heard > self._n_heard:
            self._n_heard, self._t_new_s = n_heard, float(t_s)
        if t_s < self.turn_back_at * budget_s - 1e-9:
            return
        if np.mean(~tr.heard) < self.turn_back_unheard:
            return
        if t_s - self._t_new_s < self.turn_back_quiet_s - 1e-9:
            return  # the way out still brings new tags into view
        self._turned = True
        self.yaw0 = wrap_heading(self.yaw0 + np.pi)
        self._prev = -1
        if self.lanes > 0:
            self.free_m = self.free_m[::-1]  # the old right-hand room is now on the left
            self._set_lanes()

    def _command(self, c: int, pose: np.ndarray) -> np.ndarray:
        """The normalised action of candidate c from the estimated pose (3,)."""
        cfg = self.env.cfg
        v, target = self.cands[c]
        err = wrap_heading(self.yaw0 + self._psi_ref(target, pose) - pose[2])
        om = float(np.clip(self.gain_1ps * err / cfg.max_turn_rad_s, -1.0, 1.0))
        return np.array([2.0 * v - 1.0, om], np.float32)
