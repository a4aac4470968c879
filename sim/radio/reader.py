"""Simulated EPC Gen2 UHF RFID reader: ray channel + Gen2 MAC → raw reads as a reader reports.

`Reader(world, cfg, rng).advance(t_end_s, antenna_poses)` runs the inventory from the
reader's clock to `t_end_s`. The MAC decides when each tag is singulated; the channel is
evaluated exactly at every read's time (batched) for the reported phase and RSSI. Which
paths are open (blocking) and which tags are powered is refreshed every
`cfg.channel.visibility_update_s`, at every antenna switch and at dead-window edges. The
reads' type, file and read table: `sim.radio.raw_reads`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Protocol

import mujoco
import numpy as np

from relock.backend import use_numba
from relock.primitives import C0_M_S
from scenarios.reader import ReaderConfig, ReaderFaults
from sim.radio.antenna import patch_gain
from sim.radio.channel import Channel, Visibility
from sim.radio.gen2 import Gen2Inventory

# the raw reads' names, re-exported: this module's before sim.radio.raw_reads was split off
from sim.radio.raw_reads import RAW_COLUMNS as RAW_COLUMNS
from sim.radio.raw_reads import PosesFn, RawReads, ReaderError
from sim.radio.raw_reads import read_raw_reads as read_raw_reads
from sim.radio.raw_reads import to_read_table as to_read_table
from sim.radio.raw_reads import write_raw_reads as write_raw_reads
from sim.radio.scene import from_model


class ReaderWorld(Protocol):
    """What the reader reads of a world: `sim.world.World`, or a test scene's
    `sim.radio.scenes.SceneWorld`."""

    @property
    def model(self) -> mujoco.MjModel: ...
    @property
    def data(self) -> mujoco.MjData: ...
    @property
    def tag_ids(self) -> Sequence[str]: ...
    @property
    def tag_site_ids(self) -> Sequence[int] | np.ndarray: ...
    @property
    def antenna_ids(self) -> Sequence[str]: ...


_NO_INT = np.zeros(0, int)  # shared empty path arrays (read only)
_NO_COMPLEX = np.zeros(0, complex)
_NO_INT.flags.writeable = False
_NO_COMPLEX.flags.writeable = False


def _moved(
    p_old: list[float], R_old: list[float], p: list[float], R: list[float], step_m: float,
    step_deg: float,
) -> bool:
    """Has an antenna pose (position [m] (3,), row-major rotation (9,)) moved more than
    step_m or turned more than step_deg since (p_old, R_old)?"""
    dx, dy, dz = p[0] - p_old[0], p[1] - p_old[1], p[2] - p_old[2]
    if math.sqrt(dx * dx + dy * dy + dz * dz) > step_m:
        return True
    trace = sum(a * b for a, b in zip(R_old, R))  # trace(R_old^T R)
    cos_turn = min(max((trace - 1.0) / 2.0, -1.0), 1.0)
    return math.degrees(math.acos(cos_turn)) > step_deg


class Reader:
    """Simulated reader bound to a world (tags and radio geoms) and a config.

    world: object with `.model`, `.data`, `.tag_ids`, `.tag_site_ids`, `.antenna_ids`
    (the `sim.world.World` fields). rng: the reader's generator (spawned into streams).
    faults: the reader's faults, a scenario's as `scenarios.reader_faults(scenario)` resolves
    them (its `faults` section or its `reader.faults`); None: `cfg.faults`.
    """

    def __init__(self, world: ReaderWorld, cfg: ReaderConfig, rng: np.random.Generator,
                 faults: ReaderFaults | None = None, backend: str = "auto"):
        # backend: "numba" (compiled MAC walk, `sim.radio.kernels`), "numpy" (the Python
        # reference) or "auto" (numba when installed); the reads are the same
        self.cfg = cfg
        self.faults = faults if faults is not None else cfg.faults
        model: mujoco.MjModel = world.model
        self.scene = from_model(model, world.data)
        d = mujoco.MjData(model)
        d.qpos[:] = world.data.qpos
        mujoco.mj_kinematics(model, d)
        sites = np.asarray(world.tag_site_ids, dtype=int)
        self.tag_ids = np.asarray([str(t) for t in world.tag_ids])
        self.tag_pos_m = d.site_xpos[sites].copy() if sites.size else np.zeros((0, 3))
        self.tag_axis = (
            d.site_xmat[sites].reshape(-1, 3, 3)[:, :, 0].copy() if sites.size else np.zeros((0, 3))
        )
        self.antenna_ids = [str(a) for a in world.antenna_ids]
        seq = cfg.antenna_sequence or tuple(self.antenna_ids)
        unknown = [a for a in seq if a not in self.antenna_ids]
        if unknown:
            raise ReaderError(
                f"reader.antenna_sequence names antennas {unknown}; "
                f"the world has {self.antenna_ids}"
            )
        bad = [w.antenna for w in self.faults.dead_antennas if w.antenna not in self.antenna_ids]
        if bad:
            raise ReaderError(
                f"dead_antennas name antennas {bad}; the world has {self.antenna_ids}"
            )
        self.port_cols = np.array([self.antenna_ids.index(a) for a in seq])
        self._antenna_id_array = np.asarray(self.antenna_ids)
        self.port_ids = list(seq)
        a = cfg.antenna
        s_mac, s_noise, s_flip, s_loss, s_rssi, s_off, s_clutter = rng.spawn(7)
        scat_pos, scat_phase = self._scatterers(s_clutter)
        self.channel = Channel(
            self.scene,
            gain_dbic=a.gain_dbic,
            hpbw_deg=a.hpbw_deg,
            front_to_back_db=a.front_to_back_db,
            handedness=a.handedness,
            axial_ratio_db=a.axial_ratio_db,
            tag_gain_dbi=cfg.tag.gain_dbi,
            reflections=cfg.channel.reflections,
            min_reflector_area_m2=cfg.channel.min_reflector_area_m2,
            max_reflectors=cfg.channel.max_reflectors,
            max_reflections_per_tag=cfg.channel.max_reflections_per_tag,
            shadow_db=cfg.channel.shadow_db,
            clearance_m=cfg.channel.endpoint_clearance_m,
            scatterer_pos_m=scat_pos,
            scatterer_phase_rad=scat_phase,
            scatterer_rcs_m2=cfg.channel.scatterer_rcs_m2,
            compiled=use_numba(backend),
        )
        self._rng_noise, self._rng_flip, self._rng_loss, self._rng_rssi = (
            s_noise,
            s_flip,
            s_loss,
            s_rssi,
        )
        n_tags = self.tag_ids.shape[0]
        chans = np.asarray(cfg.channels_hz)
        self.hop_order = (
            s_off.permutation(chans.size) if cfg.region == "fcc" else np.arange(chans.size)
        )
        self.plan_hz = chans
        self.tag_offset_rad = np.asarray(
            s_off.uniform(0, 2 * np.pi, n_tags) if cfg.tag_phase_offsets else np.zeros(n_tags)
        )
        n_ant = len(self.antenna_ids)
        self.antenna_offset_rad: np.ndarray = (
            s_off.uniform(0, 2 * np.pi, (n_ant, chans.size))
            if cfg.antenna_phase_offsets
            else np.zeros((n_ant, chans.size))
        )
        self.mac = Gen2Inventory(n_tags, cfg.gen2, s_mac, backend=backend)
        #: exact culls before and during the ray walk (`_paths`); False: every candidate of
        #: the free-space bound is walked in full and kept (the same reads, more work)
        self.cull = True
        #: candidates of the free-space bound dropped by those culls (summed over evaluations)
        self.n_culled_tags = 0
        self.compiled = self.mac.compiled  # `_report`'s compiled passes too
        self._seg_key: tuple[int, int, bool] | None = None
        self._seg_vis: Visibility | None = None
        self._csr: tuple[Visibility, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._cache: dict[tuple[int, int], dict[str, Any]] = {}
        #: Fields evaluated ahead, by segment key: (open paths, powered mask (n_tags,)).
        self._fields: dict[tuple, tuple[Visibility, np.ndarray]] = {}
        #: Per advance call: one-way multipath-to-LOS amplitude ratio |h - h_LOS| / |h_LOS| of
        #: every returned read (inf when the LOS is blocked), aligned with the reads; kept
        #: while `record_rho` is True.
        self.read_rho: list[np.ndarray] = []
        self.record_rho = True
        #: Of the last advance call's reads: (tag index into `tag_ids` (N,), antenna column
        #: (N,)), and the antenna poses they were evaluated at ((N, 3) [m], (N, 3, 3)).
        self.last_rows: tuple[np.ndarray, np.ndarray] | None = None
        self.last_antenna_poses: tuple[np.ndarray, np.ndarray] | None = None
        #: Number of open-path (blocking) evaluations and of extra powered-set evaluations.
        self.n_field_evaluations = 0
        self.n_power_evaluations = 0
        self._fwd_const_db = cfg.tx_power_dbm - a.cable_loss_db

    def _scatterers(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Diffuse point scatterers, uniform in the radio geoms' bounding box (z in 0 .. 2.5 m)."""
        n = self.cfg.channel.diffuse_scatterers
        if n == 0:
            return np.zeros((0, 3)), np.zeros(0)
        sc = self.scene
        pts = np.concatenate(
            [
                sc.box_center - sc.box_half.max(1, keepdims=True),
                sc.box_center + sc.box_half.max(1, keepdims=True),
                self.tag_pos_m,
            ]
        )
        lo, hi = pts.min(0), pts.max(0)
        lo[2], hi[2] = 0.0, 2.5
        return rng.uniform(lo, hi, (n, 3)), rng.uniform(0, 2 * np.pi, n)

    # -- schedule --------------------------------------------------------------------------
    def channel_index(self, t_s: np.ndarray) -> np.ndarray:
        """Channel index (into the plan) in use at times t_s [s]."""
        slot = np.floor(np.asarray(t_s) / self.cfg.hop_dwell_s).astype(np.int64)
        return self.hop_order[slot % self.hop_order.size]

    def _port_at(self, t: float) -> tuple[int, float, float]:
        dwell = self.cfg.antenna_dwell_s
        j = math.floor(t / dwell + 1e-12)
        return j % len(self.port_ids), j * dwell, (j + 1) * dwell

    def _dead(self, col: int, t0: float, t1: float) -> tuple[bool, float]:
        """Is antenna column `col` dead at t0, and the next dead-window edge after t0 (< t1)."""
        aid = self.antenna_ids[col]
        dead = False
        edge = t1
        for w in self.faults.dead_antennas:
            if w.antenna != aid:
                continue
            if w.start_s <= t0 < w.end_s:
                dead = True
            for e in (w.start_s, w.end_s):
                if t0 < e < edge:
                    edge = e
        return dead, edge

    # -- main verb -------------------------------------------------------------------------
    def advance(self, t_end_s: float, antenna_poses: PosesFn) -> RawReads:
        """Simulate the inventory up to `t_end_s` [s]; returns the reads in time order.

        antenna_poses(t_s (K,)) -> (pos_m (K, A, 3), R_world_antenna (K, A, 3, 3)), antenna
        columns in `world.antenna_ids` order, +z of R = boresight, +x = patch reference axis.
        It may have `at_columns(t_s (K,), col (K,)) -> (pos_m (K, 3), R (K, 3, 3))`, the same
        poses of one antenna column per time (then used instead: less work per call).
        The fields (open paths, powered tags) of every schedule segment up to `t_end_s` are
        evaluated first, the powered sets of all of them in one batched channel call; then the
        MAC runs through the segments.
        """
        if not np.isfinite(t_end_s):
            raise ReaderError(f"advance: t_end_s must be finite, got {t_end_s}")
        self._poses_fn = antenna_poses
        plan = self._plan(self.mac.t_s, t_end_s)
        if plan:
            self._evaluate_fields(plan)
        segs: list[tuple[int, Visibility, np.ndarray, np.ndarray, int]] = []
        while self.mac.t_s < t_end_s:
            port, col, anchor, dead, stop, p1, key = self._segment_at(self.mac.t_s)
            if key != self._seg_key:
                self._seg_key = key
                field = self._fields.pop(key, None)
                if field is None:  # not planned (a slot overran a whole segment)
                    self._evaluate_fields([(col, anchor, key, dead)])
                    field = self._fields.pop(key)
                self._seg_vis, powered = field
                self.mac.set_powered(powered)
            tags, times = self.mac.run(stop, t_end_s)
            if tags.size:
                assert self._seg_vis is not None
                segs.append((col, self._seg_vis, tags, times, port))
            if self.mac.t_s < stop and self.mac.t_s < t_end_s:
                break  # the next slot would end after t_end_s
            if self.mac.t_s >= p1 - 1e-12:
                self.mac.end_round()
        # Fields evaluated ahead for segments the MAC has passed are dropped.
        now = self._seg_key[1] if self._seg_key is not None else -1
        if any(k[1] < now for k in self._fields):
            self._fields = {k: v for k, v in self._fields.items() if k[1] >= now}
        return self._report(segs, antenna_poses)

    def idle(self, t_end_s: float) -> None:
        """Transmit nothing up to `t_end_s` [s] (e.g. between two LLRP ROSpecs).

        No tag is powered meanwhile: S0 flags fall back to A, S1 flags keep only their timed
        persistence. The MAC clock moves to `t_end_s`, where the next `advance` starts; a time
        not after the clock changes nothing.
        """
        if not np.isfinite(t_end_s):
            raise ReaderError(f"idle: t_end_s must be finite, got {t_end_s}")
        if t_end_s <= self.mac.t_s:
            return
        self.mac.set_powered(np.zeros(self.tag_ids.shape[0], dtype=bool))
        self.mac.end_round()
        self.mac.t_s = float(t_end_s)
        self._seg_key = None  # the next advance re-applies the powered set of its segment

    def _segment_at(self, t: float) -> tuple[int, int, float, bool, float, float, tuple]:
        """Schedule segment at time t [s]: (port, antenna column, anchor time [s], dead,
        segment end [s], port dwell end [s], key (port, anchor [ns], dead))."""
        upd = self.cfg.channel.visibility_update_s
        port, p0, p1 = self._port_at(t)
        col = int(self.port_cols[port])
        k = math.floor(t / upd + 1e-12)
        anchor = max(k * upd, p0)
        dead, stop = self._dead(col, t, min(p1, (k + 1) * upd))
        return port, col, anchor, dead, stop, p1, (port, int(round(anchor * 1e9)), dead)

    def _plan(self, t0: float, t1: float) -> list[tuple[int, float, tuple, bool]]:
        """(antenna column, anchor time [s], key, dead) of the schedule segments that start
        before t1 [s], from the one holding t0, in time order, skipping those evaluated."""
        out: list[tuple[int, float, tuple, bool]] = []
        t = t0
        while t < t1:
            _, col, anchor, dead, stop, _, key = self._segment_at(t)
            if key != self._seg_key and key not in self._fields:
                out.append((col, anchor, key, dead))
            t = stop
        return out

    def _channel_at(self, t_s: float) -> int:
        """Channel index (into the plan) in use at time t_s [s] (scalar `channel_index`)."""
        order = self.hop_order
        return int(order[math.floor(t_s / self.cfg.hop_dwell_s) % order.size])

    def _evaluate_fields(self, plan: list[tuple[int, float, tuple, bool]]) -> None:
        """Open paths and powered tags of the planned segments, into `self._fields[key]`.

        In segment order, per (antenna column, channel): the open paths (blocking, candidate
        reflections: the costly part) are recomputed when the antenna moved more than
        `visibility_step_m` or turned more than `visibility_step_deg` since they were last
        computed; the powered set (coherent forward power, exact geometry on those paths) when
        it moved more than `power_step_m` or turned more than `power_step_deg`. All powered
        sets due are computed in one batched channel evaluation.
        """
        n = self.tag_ids.shape[0]
        c = self.cfg.channel
        jobs: list[tuple[dict[str, Any], dict[str, Any], np.ndarray, np.ndarray, float]] = []
        pending: list[tuple[tuple, Visibility, Any]] = []
        # antenna poses at the anchors of the live segments, in one call
        live = [(t_s, col) for col, t_s, _, dead in plan if not (dead or n == 0)]
        if live:
            pos_k, R_k = self._column_poses(self._poses_fn, np.array([t for t, _ in live]),
                                            np.array([c for _, c in live], np.int64))
        i = 0
        for col, t_s, key, dead in plan:
            if dead or n == 0:
                self._fields[key] = (self._empty_vis(), np.zeros(n, dtype=bool))
                continue
            a_pos, a_R = pos_k[i], R_k[i]
            i += 1
            ap, aR = a_pos.tolist(), a_R.ravel().tolist()
            ch = self._channel_at(t_s)
            hit = self._cache.get((col, ch))
            if hit is None or _moved(hit["pos"], hit["R"], ap, aR, c.visibility_step_m,
                                     c.visibility_step_deg):
                vis, cand = self._paths(a_pos, a_R, t_s)
                self.n_field_evaluations += 1
                hit = dict(pos=ap, R=aR, vis=vis, cand=cand, p_pos=ap, p_R=aR, powered=None)
                self._cache[(col, ch)] = hit
            elif _moved(hit["p_pos"], hit["p_R"], ap, aR, c.power_step_m, c.power_step_deg):
                hit["p_pos"], hit["p_R"], hit["powered"] = ap, aR, None
                self.n_power_evaluations += 1
            if hit["powered"] is None:
                job: dict[str, Any] = dict(powered=None)
                hit["powered"] = job
                jobs.append((hit, job, a_pos, a_R, t_s))
            pending.append((key, hit["vis"], hit["powered"]))
        if jobs:
            batch = [(a, R, t, h["vis"], h["cand"]) for h, _, a, R, t in jobs]
            for (_, job, _, _, _), p in zip(jobs, self._power_batch(batch)):
                job["powered"] = p
        for key, vis, pw in pending:
            self._fields[key] = (vis, pw["powered"] if isinstance(pw, dict) else pw)
        for h, _, _, _, _ in jobs:  # keep the arrays in the cache, not the job records
            if isinstance(h["powered"], dict):
                h["powered"] = h["powered"]["powered"]

    def _empty_vis(self) -> Visibility:
        n = self.tag_ids.shape[0]
        return Visibility(
            np.zeros(n, complex), np.zeros(0, int), np.zeros(0, int), np.zeros(0, complex)
        )

    def _paths(
        self, a_pos: np.ndarray, a_R: np.ndarray, t_s: float
    ) -> tuple[Visibility, np.ndarray]:
        """Open paths (global tag rows) and the candidate tags from antenna pose (a_pos, a_R)."""
        n = self.tag_ids.shape[0]
        freq = float(self.plan_hz[self.channel_index(np.array([t_s]))[0]])
        # Cull tags that even an unblocked LOS (+ margin for constructive multipath) cannot power.
        ch = self.channel
        rel = self.tag_pos_m - a_pos
        d = np.maximum(np.linalg.norm(rel, axis=1), 1e-6)
        g = patch_gain(rel @ a_R[:, 2] / d, ch.gain_dbic, ch.q, ch.front_to_back_db)
        lam = C0_M_S / freq
        bound_db = (
            self._fwd_const_db
            + 10 * np.log10(g)
            + self.cfg.tag.gain_dbi
            + 20 * np.log10(lam / (4 * np.pi * d))
            + self.cfg.channel.cull_margin_db
        )
        cand = np.nonzero(bound_db >= self.cfg.tag.sensitivity_dbm)[0]
        if cand.size == 0:
            return self._empty_vis(), cand
        min_T = self._los_floor(d[cand], lam) if self.cull else None
        vis_c = ch.visibility(a_pos, self.tag_pos_m[cand], freq, los_min_T=min_T)
        los_T = np.zeros(n, complex)
        los_T[cand] = vis_c.los_T
        vis = Visibility(los_T, cand[vis_c.row], vis_c.face, vis_c.leg_T)
        if self.cull and ch.scatterer_pos_m.shape[0] == 0:
            # A tag with neither a LOS nor a reflection has h = 0: it is never powered.
            alive = vis_c.los_T != 0
            alive[vis_c.row] = True
            self.n_culled_tags += int(cand.size - np.count_nonzero(alive))
            cand = cand[alive]
        return vis, cand

    def _los_floor(self, d_m: np.ndarray, lam_m: float) -> np.ndarray:
        """(K,) LOS transmission below which a tag at distance d_m [m] can neither be powered
        nor get reflection paths while this visibility is in use (the antenna within
        `visibility_step_m` of here), whatever its gains and polarisation: a tighter cull
        than the free-space bound's, exact (0: no cull; diffuse scatterers: none)."""
        c = self.cfg.channel
        if self.channel.scatterer_pos_m.shape[0] or not self.channel.compiled:
            return np.zeros(d_m.shape)
        near = np.maximum(d_m - c.visibility_step_m, 1e-3)
        # |h| <= sqrt(G_a G_t) λ / (4π d) |T|: patch gain at most its peak, |t·e| <= sqrt(G_t)
        peak_db = (self._fwd_const_db + self.cfg.antenna.gain_dbic + self.cfg.tag.gain_dbi
                   + 20 * np.log10(lam_m / (4 * np.pi * near)))
        need = 10.0 ** ((self.cfg.tag.sensitivity_dbm - peak_db) / 20.0)
        shadow = 10.0 ** (-self.channel.shadow_db / 20.0)  # below it: no reflections either
        out = np.minimum(need, shadow) * (1.0 - 1e-6)
        return np.where(d_m - c.visibility_step_m > 1e-3, out, 0.0)

    def _power_batch(
        self, jobs: list[tuple[np.ndarray, np.ndarray, float, Visibility, np.ndarray]]
    ) -> list[np.ndarray]:
        """Powered masks (n_tags,) from the coherent forward power, one per job
        (antenna position (3,), R_world_antenna (3, 3), time [s], paths, candidate tags),
        all jobs in one channel evaluation."""
        n = self.tag_ids.shape[0]
        out = [np.zeros(n, dtype=bool) for _ in jobs]
        live = [(i, j) for i, j in enumerate(jobs) if j[4].size]
        if not live:
            return out
        local = np.full(n, -1)
        los, rows, faces, legs, a_pos, a_R, freq, tags = [], [], [], [], [], [], [], []
        base = 0
        for _, (p, R, t_s, vis, cand) in live:
            K = cand.size
            local[cand] = np.arange(K)
            los.append(vis.los_T[cand])
            if vis.row.size:
                rows.append(local[vis.row] + base)
                faces.append(vis.face)
                legs.append(vis.leg_T)
            a_pos.append(np.broadcast_to(p, (K, 3)))
            a_R.append(np.broadcast_to(R, (K, 3, 3)))
            freq.append(np.full(K, float(self.plan_hz[self._channel_at(t_s)])))
            tags.append(cand)
            base += K
        vis_all = Visibility(
            np.concatenate(los),
            np.concatenate(rows) if rows else np.zeros(0, int),
            np.concatenate(faces) if faces else np.zeros(0, int),
            np.concatenate(legs) if legs else np.zeros(0, complex),
        )
        cand_all = np.concatenate(tags)
        h = self.channel.forward(
            np.concatenate(a_pos),
            np.concatenate(a_R),
            self.tag_pos_m[cand_all],
            self.tag_axis[cand_all],
            np.concatenate(freq),
            vis_all,
        )
        p_tag = self._fwd_const_db + 20 * np.log10(np.maximum(np.abs(h), 1e-30))
        ok = p_tag >= self.cfg.tag.sensitivity_dbm
        start = 0
        for i, cand in zip((i for i, _ in live), tags):
            out[i][cand] = ok[start : start + cand.size]
            start += cand.size
        return out

    _poses_fn: PosesFn

    def _report(self, segs: list, antenna_poses: PosesFn) -> RawReads:
        """Evaluate the channel at every read (batched) and build what the reader reports."""
        if not segs:
            if self.record_rho:
                self.read_rho.append(np.zeros(0))
            self.last_rows = (np.zeros(0, np.int64), np.zeros(0, np.int64))
            self.last_antenna_poses = (np.zeros((0, 3)), np.zeros((0, 3, 3)))
            return RawReads.empty()
        if len(segs) == 1:
            col = np.full(segs[0][2].size, segs[0][0])
            tags, t = segs[0][2], segs[0][3]
        else:
            col = np.concatenate([np.full(s[2].size, s[0]) for s in segs])
            tags = np.concatenate([s[2] for s in segs])
            t = np.concatenate([s[3] for s in segs])
        # Reflection pairs of each read, gathered from its segment's visibility (CSR by tag).
        rows, faces, legs, los = [], [], [], []
        base = 0
        for _, vis, tg, _, _ in segs:
            los.append(vis.los_T[tg])
            if vis.row.size and self.compiled:
                from sim.radio.kernels import csr_gather

                rr, pair = csr_gather(*self._csr_of(vis), tg, base)
                if rr.size:
                    rows.append(rr)
                    faces.append(vis.face[pair])
                    legs.append(vis.leg_T[pair])
            elif vis.row.size:
                order, first, n_of = self._csr_of(vis)
                start = first[tg]
                count = n_of[tg]
                tot = int(count.sum())
                if tot:
                    read_local = np.repeat(np.arange(tg.size), count)
                    offs = np.arange(tot) - np.repeat(np.cumsum(count) - count, count)
                    pair = order[np.repeat(start, count) + offs]
                    rows.append(read_local + base)
                    faces.append(vis.face[pair])
                    legs.append(vis.leg_T[pair])
            base += tg.size
        N = t.size
        vis_all = Visibility(
            np.concatenate(los) if len(los) > 1 else los[0],
            np.concatenate(rows) if rows else _NO_INT,
            np.concatenate(faces) if faces else _NO_INT,
            np.concatenate(legs) if legs else _NO_COMPLEX,
        )
        a_pos, a_R = self._column_poses(antenna_poses, t, col)
        ch_idx = self.channel_index(t)
        freq = self.plan_hz[ch_idx]
        h, h_los, _ = self.channel.forward(
            a_pos, a_R, self.tag_pos_m[tags], self.tag_axis[tags], freq, vis_all, return_paths=True
        )
        rho = None
        if self.record_rho:
            a_los = np.abs(h_los)
            with np.errstate(divide="ignore", invalid="ignore"):
                rho = np.where(a_los > 0, np.abs(h - h_los) / a_los, np.inf)
        cfg = self.cfg
        if self.compiled:  # the same values in one compiled pass (draws as below)
            from sim.radio.kernels import report_values

            z_noise = self._rng_noise.normal(0.0, 1.0, N)
            u_flip = self._rng_flip.random(N)
            u_loss = self._rng_loss.random(N)
            z_rssi = self._rng_rssi.normal(0.0, 1.0, N)
            ok, phase_q, rssi = report_values(
                np.ascontiguousarray(h), col, ch_idx, tags, z_noise, u_flip, u_loss, z_rssi,
                self.antenna_offset_rad, self.tag_offset_rad, self._report_params(),
                1 << cfg.phase_bits)
            return self._reads_out(ok, tags, col, a_pos, a_R, t, phase_q, rssi, ch_idx, freq,
                                   rho)
        amp_db = 20 * np.log10(np.maximum(np.abs(h), 1e-30))
        p_tag = self._fwd_const_db + amp_db
        rssi = (
            cfg.tx_power_dbm
            - 2 * cfg.antenna.cable_loss_db
            + 2 * amp_db
            + cfg.tag.backscatter_loss_db
        )
        ok = (p_tag >= cfg.tag.sensitivity_dbm) & (rssi >= cfg.reader_sensitivity_dbm)
        # Random streams are drawn for every singulated read, kept or not, for determinism.
        noise: np.ndarray = self._rng_noise.normal(0.0, 1.0, N) * cfg.phase_noise_std_rad
        flips = self._rng_flip.random(N) < cfg.pi_flip_prob
        lost = self._rng_loss.random(N) < self.faults.read_loss_prob
        rssi = rssi + self._rng_rssi.normal(0.0, 1.0, N) * cfg.rssi_noise_std_db
        ok &= ~lost
        phase = (
            -np.angle(h * h)
            + self.antenna_offset_rad[col, ch_idx]
            + self.tag_offset_rad[tags]
            + noise
            + np.pi * flips
        )
        levels = 1 << cfg.phase_bits
        q = np.mod(np.round(np.mod(phase, 2 * np.pi) / (2 * np.pi) * levels), levels)
        phase_q = q * (2 * np.pi / levels)
        if cfg.rssi_step_db > 0:
            rssi = np.round(rssi / cfg.rssi_step_db) * cfg.rssi_step_db
        return self._reads_out(ok, tags, col, a_pos, a_R, t, phase_q, rssi, ch_idx, freq, rho)

    def _report_params(self) -> np.ndarray:
        """The link budget and noise settings `sim.radio.kernels.report_values` takes."""
        c = self.cfg
        return np.array([self._fwd_const_db, c.tx_power_dbm, c.antenna.cable_loss_db,
                         c.tag.backscatter_loss_db, c.tag.sensitivity_dbm,
                         c.reader_sensitivity_dbm, c.phase_noise_std_rad, c.pi_flip_prob,
                         self.faults.read_loss_prob, c.rssi_noise_std_db, c.rssi_step_db],
                        dtype=np.float64)

    def _reads_out(self, ok: np.ndarray, tags: np.ndarray, col: np.ndarray, a_pos: np.ndarray,
                   a_R: np.ndarray, t: np.ndarray, phase_q: np.ndarray, rssi: np.ndarray,
                   ch_idx: np.ndarray, freq: np.ndarray, rho: np.ndarray | None) -> RawReads:
        """The reads kept (ok), recorded as the last ones, as `RawReads`."""
        ids = self._antenna_id_array
        if not ok.all():
            tags, col, a_pos, a_R = tags[ok], col[ok], a_pos[ok], a_R[ok]
            t, phase_q, rssi, ch_idx, freq = t[ok], phase_q[ok], rssi[ok], ch_idx[ok], freq[ok]
            rho = None if rho is None else rho[ok]
        if rho is not None:
            self.read_rho.append(rho)
        self.last_rows = (tags, col)
        self.last_antenna_poses = (a_pos, a_R)
        return RawReads(
            t_s=t,
            tag=self.tag_ids[tags],
            antenna=ids[col],
            phase_rad=phase_q,
            rssi_dbm=rssi,
            channel=ch_idx.astype(np.int64),
            freq_hz=freq,
        )

    def _csr_of(self, vis: Visibility) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Reflection paths of `vis` grouped by tag: (stable order of `vis.row`, first
        position and count of each tag's paths in that order), kept while `vis` is the
        segment's (the same values as searchsorted on the sorted rows)."""
        c = self._csr
        if c is not None and c[0] is vis:
            return c[1], c[2], c[3]
        order = np.argsort(vis.row, kind="stable")
        n_of = np.bincount(vis.row, minlength=self.tag_ids.shape[0])
        first = np.cumsum(n_of) - n_of
        self._csr = (vis, order, first, n_of)
        return order, first, n_of

    def _column_poses(self, antenna_poses: PosesFn, t: np.ndarray, col: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
        """Pose of antenna column col[k] at time t[k]: (pos (K, 3) [m], R (K, 3, 3))."""
        K = t.shape[0]
        at = getattr(antenna_poses, "at_columns", None)
        if at is not None:
            pos, R = at(t, col)
            if pos.shape != (K, 3) or R.shape != (K, 3, 3):
                raise ReaderError(f"antenna_poses.at_columns returned shapes {pos.shape}, "
                                  f"{R.shape}; expected ({K}, 3) and ({K}, 3, 3)")
            return pos, R
        pos, R = antenna_poses(t)
        self._check_poses(pos, R, K)
        idx = np.arange(K)
        return pos[idx, col], R[idx, col]

    def _check_poses(self, pos: np.ndarray, R: np.ndarray, K: int) -> None:
        A = len(self.antenna_ids)
        if pos.shape != (K, A, 3) or R.shape != (K, A, 3, 3):
            raise ReaderError(
                f"antenna_poses returned shapes {pos.shape}, {R.shape}; expected ({K}, {A}, 3) "
                f"and ({K}, {A}, 3, 3)"
            )
