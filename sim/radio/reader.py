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
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from typing import Any, NamedTuple, Protocol

import mujoco
import numpy as np

from relock.backend import use_numba
from relock.primitives import C0_M_S
from scenarios.reader import ReaderConfig, ReaderFaults
from sim.radio.antenna import patch_gain
from sim.radio.channel import Channel, CouplerSets, TagLegs, TagLegTable, Visibility
from sim.radio.gen2 import Gen2Inventory, MacRows

# the raw reads' names, re-exported: this module's before sim.radio.raw_reads was split off
from sim.radio.raw_reads import RAW_COLUMNS as RAW_COLUMNS
from sim.radio.raw_reads import PosesFn, RawReads, ReaderError
from sim.radio.raw_reads import read_raw_reads as read_raw_reads
from sim.radio.raw_reads import to_read_table as to_read_table
from sim.radio.raw_reads import write_raw_reads as write_raw_reads
from sim.radio.scene import RadioScene, from_model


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
    # trace(R_old^T R), left to right (Python 3.11's sum() of the products; 3.12's compensates)
    trace = (R_old[0] * R[0] + R_old[1] * R[1] + R_old[2] * R[2] + R_old[3] * R[3]
             + R_old[4] * R[4] + R_old[5] * R[5] + R_old[6] * R[6] + R_old[7] * R[7]
             + R_old[8] * R[8])
    cos_turn = min(max((trace - 1.0) / 2.0, -1.0), 1.0)
    return math.degrees(math.acos(cos_turn)) > step_deg


class Reader:
    """Simulated reader bound to a world (tags and radio geoms) and a config.

    world: object with `.model`, `.data`, `.tag_ids`, `.tag_site_ids`, `.antenna_ids`
    (the `sim.world.World` fields). rng: the reader's generator (spawned into streams).
    faults: the reader's faults, a scenario's as `scenarios.reader_faults(scenario)` resolves
    them (its `faults` section or its `reader.faults`); None: `cfg.faults`. `faults_source`
    says which.
    share: a reader of the same world and config whose static parts (radio scene, tags and,
    without diffuse scatterers, the channel) this one reuses: the same reads as building them
    anew, less set-up, and readers sharing a channel are evaluated together by
    `ReaderBatch`.
    """

    scene: RadioScene
    tag_ids: np.ndarray
    tag_pos_m: np.ndarray
    tag_axis: np.ndarray
    antenna_ids: list[str]
    channel: Channel

    def __init__(self, world: ReaderWorld, cfg: ReaderConfig, rng: np.random.Generator,
                 faults: ReaderFaults | None = None, share: Reader | None = None,
                 backend: str = "auto"):
        # backend: "numba" (compiled MAC walk and report, `sim.radio.kernels`), "numpy" (the
        # Python reference) or "auto" (numba when installed); the reads are the same
        self.cfg = cfg
        self.faults = faults if faults is not None else cfg.faults
        self.faults_source = "scenario" if faults is not None else "reader"
        if share is not None and (share.cfg != cfg or list(share.antenna_ids)
                                  != [str(a) for a in world.antenna_ids]):
            raise ReaderError("Reader share: another config or world")
        model: mujoco.MjModel = world.model
        if share is not None:
            self.scene = share.scene
            self.tag_ids = share.tag_ids
            self.tag_pos_m, self.tag_axis = share.tag_pos_m, share.tag_axis
        else:
            self.scene = from_model(model, world.data)
            d = mujoco.MjData(model)
            d.qpos[:] = world.data.qpos
            mujoco.mj_kinematics(model, d)
            sites = np.asarray(world.tag_site_ids, dtype=int)
            self.tag_ids = np.asarray([str(t) for t in world.tag_ids])
            self.tag_pos_m = d.site_xpos[sites].copy() if sites.size else np.zeros((0, 3))
            self.tag_axis = (
                d.site_xmat[sites].reshape(-1, 3, 3)[:, :, 0].copy() if sites.size
                else np.zeros((0, 3))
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
        s_mac, s_noise, s_flip, s_loss, s_rssi, s_off, s_clutter, s_clock = rng.spawn(8)
        self._rng_clock = s_clock
        scat_pos, scat_phase = self._scatterers(s_clutter)
        self.channel = share.channel if share is not None and scat_pos.shape[0] == 0 \
            and share.channel.scatterer_pos_m.shape[0] == 0 \
            and share.channel.phase_astigmatism_m == a.phase_astigmatism_m else Channel(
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
            phase_astigmatism_m=a.phase_astigmatism_m,
            coupler_pos_m=self.tag_pos_m,
            coupler_axis=self.tag_axis,
            coupling_radius_m=cfg.channel.tag_coupling_radius_m,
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
        #: `cfg.port_switch` "round_end": the port changes when the MAC ends a round
        self.round_switch = cfg.port_switch == "round_end"
        self.mac.stop_at_round_end = self.round_switch
        #: round_end: the port in use (index into `port_ids`)
        self._port_k = 0
        #: round_end: each port's own inventory state, (dual target B, Qfp), kept while the
        #: other ports have their rounds (a port with no tag in view would otherwise flip
        #: the target on every visit, in step with the others' rounds)
        self._port_state = [(False, float(cfg.gen2.q_initial))] * len(self.port_ids)
        #: Port changes so far (round_end: one per round; dwell: not counted).
        self.n_port_switches = 0
        #: exact culls before and during the ray walk (`_paths`); False: every candidate of
        #: the free-space bound is walked in full and kept (the same reads, more work)
        self.cull = True
        #: candidates of the free-space bound dropped by those culls (summed over evaluations)
        self.n_culled_tags = 0
        self.compiled = self.mac.compiled  # `_report`'s compiled passes too
        self._seg_key: tuple[int, int, bool] | None = None
        self._seg_vis: Visibility | None = None
        self._csr: list[tuple[Visibility, np.ndarray, np.ndarray, np.ndarray]] = []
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
        self._last_stamp = -np.inf
        #: Schedule segments the MAC has entered, and their powered tags summed (the tags in
        #: the beam of the active port: `n_powered_sum / n_segments` on average).
        self.n_segments = 0
        self.n_powered_sum = 0
        # Per antenna column (world order): the port's power and gain (`cfg.port`); its gain's
        # difference to `cfg.antenna.gain_dbic` (the channel's pattern) is added in dB, once
        # on the forward link and twice on the round trip.
        port = [cfg.port(aid) for aid in self.antenna_ids]
        d_gain = np.array([g - a.gain_dbic for _, g, _ in port])
        tx = np.array([p for p, _, _ in port])
        #: (A,) forward power constant [dBm]: tx - cable loss + gain difference
        self._fwd_db = tx - a.cable_loss_db + d_gain
        #: (A,) round-trip RSSI constant [dBm]: tx - 2 cable loss + 2 gain difference
        #: + backscatter loss
        self._rssi_db = tx - 2 * a.cable_loss_db + 2 * d_gain + cfg.tag.backscatter_loss_db
        #: Dwell of each port of the sequence [s] (`port_ids` order) and when each starts
        #: within a cycle through them.
        self.port_dwell_s = [cfg.port(aid)[2] for aid in self.port_ids]
        self._port_start_s = np.concatenate([[0.0], np.cumsum(self.port_dwell_s)])
        self._uniform_dwell = all(d == self.port_dwell_s[0] for d in self.port_dwell_s)
        #: the last two `_segment_at` answers: (from [s], until [s], the answer), each the
        #: answer for every time in [from, until)
        self._seg_memo: list[tuple[float, float, tuple[int, int, float, bool, float, float,
                                                        tuple]]] = []
        self._solo: ReaderBatch | None = None  # this reader alone, for `advance`
        self._streams: _Streams | None = None

    def _scatterers(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Diffuse point scatterers, uniform in the radio geoms' bounding box (z from the floor
        to `scatterer_height_m`):
        `diffuse_scatterers` plus `scatterer_density_m3` per m^3 of that box."""
        ch = self.cfg.channel
        n = ch.diffuse_scatterers
        if n == 0 and ch.scatterer_density_m3 == 0:
            return np.zeros((0, 3)), np.zeros(0)
        sc = self.scene
        if ch.scatterer_density_m3 > 0:  # the boxes' own extents (a room's inner walls)
            ext = np.einsum("bij,bj->bi", np.abs(sc.box_R), sc.box_half)
            pts = np.concatenate([sc.box_center - ext, sc.box_center + ext, self.tag_pos_m])
        else:  # as before the density existed (seeded runs stay as they were)
            pts = np.concatenate(
                [
                    sc.box_center - sc.box_half.max(1, keepdims=True),
                    sc.box_center + sc.box_half.max(1, keepdims=True),
                    self.tag_pos_m,
                ]
            )
        lo, hi = pts.min(0), pts.max(0)
        lo[2], hi[2] = 0.0, ch.scatterer_height_m
        n += int(round(ch.scatterer_density_m3 * float(np.prod(hi - lo))))
        if n == 0:
            return np.zeros((0, 3)), np.zeros(0)
        return rng.uniform(lo, hi, (n, 3)), rng.uniform(0, 2 * np.pi, n)

    # -- schedule --------------------------------------------------------------------------
    def channel_index(self, t_s: np.ndarray) -> np.ndarray:
        """Channel index (into the plan) in use at times t_s [s]."""
        slot = np.floor(np.asarray(t_s) / self.cfg.hop_dwell_s).astype(np.int64)
        return self.hop_order[slot % self.hop_order.size]

    @property
    def cycle_s(self) -> float:
        """Time of one pass through the antenna sequence [s] (the ports' dwells summed;
        with `port_switch` "round_end" the dwells are unused and a pass lasts one round per
        port, typically far less)."""
        return float(self._port_start_s[-1])

    def _port_at(self, t: float) -> tuple[int, float, float]:
        """(port index into `port_ids`, start [s], end [s]) of the dwell holding time t."""
        dwells = self.port_dwell_s
        dwell = dwells[0]
        if self._uniform_dwell:
            j = math.floor(t / dwell + 1e-12)
            return j % len(self.port_ids), j * dwell, (j + 1) * dwell
        cyc = self.cycle_s
        c = math.floor(t / cyc + 1e-12)
        r = t - c * cyc
        k = int(np.searchsorted(self._port_start_s, r + 1e-12, side="right")) - 1
        k = min(max(k, 0), len(dwells) - 1)
        t0 = c * cyc + float(self._port_start_s[k])
        return k, t0, t0 + dwells[k]

    def _next_dead_start(self, col: int, t: float) -> float:
        """When antenna column `col`'s next dead window after time t starts [s] (inf: none)."""
        aid = self.antenna_ids[col]
        return min((w.start_s for w in self.faults.dead_antennas
                    if w.antenna == aid and w.start_s > t), default=math.inf)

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
        MAC runs through the segments. One reader is the one-row case of
        `ReaderBatch.advance` (the same code).
        """
        if not np.isfinite(t_end_s):
            raise ReaderError(f"advance: t_end_s must be finite, got {t_end_s}")

        def poses(_: np.ndarray, t: np.ndarray, col: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
            return self._column_poses(antenna_poses, t, col)

        if self._solo is None:
            self._solo = ReaderBatch([self])
        reads = self._solo.advance(np.array([float(t_end_s)]), poses)
        self.last_rows = (reads.tag, reads.col)
        self.last_antenna_poses = (reads.a_pos, reads.a_R)
        return reads.raw(0, self)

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
        segment end [s], port dwell end [s], key (port, anchor [ns], dead)).

        round_end (`round_switch`): the port is the one in use (`_port_k`, moved on by the
        MAC's round ends), with no dwell end (inf); the anchor is the start of the field
        refresh interval holding t, for every port (so the fields of all ports can be
        evaluated ahead, `_plan`)."""
        if self.round_switch:
            upd = self.cfg.channel.visibility_update_s
            port = self._port_k
            col = int(self.port_cols[port])
            k = math.floor(t / upd + 1e-12)
            anchor = k * upd
            dead, stop = self._dead(col, t, (k + 1) * upd)
            return (port, col, anchor, dead, stop, math.inf,
                    (port, int(round(anchor * 1e9)), dead))
        for lo, hi, seg in self._seg_memo:
            if lo <= t < hi:
                return seg
        upd = self.cfg.channel.visibility_update_s
        port, p0, p1 = self._port_at(t)
        col = int(self.port_cols[port])
        k = math.floor(t / upd + 1e-12)
        anchor = max(k * upd, p0)
        dead, stop = self._dead(col, t, min(p1, (k + 1) * upd))
        out = (port, col, anchor, dead, stop, p1, (port, int(round(anchor * 1e9)), dead))
        # The same answer for every later time up to a bound whose dwell and refresh indices
        # (the floors above, monotone in time) are still t's and that is before `stop` (no
        # dead-window edge in between); close to a dwell or refresh edge: no memo.
        if self._uniform_dwell:
            dwell = self.port_dwell_s[0]
            j = math.floor(t / dwell + 1e-12)
            hi = min(stop, (j + 1 - 1e-9) * dwell, (k + 1 - 1e-9) * upd)
            if hi > t and math.floor(hi / dwell + 1e-12) == j \
                    and math.floor(hi / upd + 1e-12) == k:
                memo = self._seg_memo
                if len(memo) == 2:
                    memo.pop(0)
                memo.append((t, hi, out))
        return out

    def _plan(self, t0: float, t1: float) -> list[tuple[int, float, tuple, bool]]:
        """(antenna column, anchor time [s], key, dead) of the schedule segments that start
        before t1 [s], from the one holding t0, in time order, skipping those evaluated."""
        out: list[tuple[int, float, tuple, bool]] = []
        if self.round_switch:  # which port holds when is the MAC's: every port, every interval
            upd = self.cfg.channel.visibility_update_s
            k = math.floor(t0 / upd + 1e-12)
            seen: set[tuple] = set()
            while k * upd < t1:
                anchor, hi = k * upd, (k + 1) * upd
                for port, col in enumerate(self.port_cols.tolist()):
                    t = max(t0, anchor)
                    while t < hi:
                        dead, stop = self._dead(col, t, hi)
                        key = (port, int(round(anchor * 1e9)), dead)
                        if key not in self._fields and key not in seen:
                            seen.add(key)
                            out.append((col, anchor, key, dead))
                        t = stop
                k += 1
            return out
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

    def _field_jobs(self, row: int, plan: list[tuple[int, float, tuple, bool]],
                    pos_k: np.ndarray, R_k: np.ndarray, k: int, jobs: list[_PowerJob],
                    pending: list[tuple[Reader, tuple, Visibility, Any]]) -> int:
        """This reader's (batch row `row`) part of `_evaluate_fields`: the planned segments'
        fields, with the antenna poses of the live ones from row k on of pos_k / R_k; the
        powered sets due go to `jobs`, the segments waiting for them to `pending`. Returns
        the next row of pos_k.

        In segment order, per (antenna column, channel): the open paths (blocking, candidate
        reflections: the costly part) are recomputed when the antenna moved more than
        `visibility_step_m` or turned more than `visibility_step_deg` since they were last
        computed; the powered set (coherent forward power, exact geometry on those paths) when
        it moved more than `power_step_m` or turned more than `power_step_deg`.
        """
        n = self.tag_ids.shape[0]
        c = self.cfg.channel
        for col, t_s, key, dead in plan:
            if dead or n == 0:
                self._fields[key] = (self._empty_vis(), np.zeros(n, dtype=bool))
                continue
            a_pos, a_R = pos_k[k], R_k[k]
            k += 1
            ap, aR = a_pos.tolist(), a_R.ravel().tolist()
            ch = self._channel_at(t_s)
            hit = self._cache.get((col, ch))
            if hit is None or _moved(hit["pos"], hit["R"], ap, aR, c.visibility_step_m,
                                     c.visibility_step_deg):
                vis, cand = self._paths(a_pos, a_R, t_s, col)
                self.n_field_evaluations += 1
                hit = dict(pos=ap, R=aR, vis=vis, cand=cand, p_pos=ap, p_R=aR, powered=None)
                self._cache[(col, ch)] = hit
            elif _moved(hit["p_pos"], hit["p_R"], ap, aR, c.power_step_m, c.power_step_deg):
                hit["p_pos"], hit["p_R"], hit["powered"] = ap, aR, None
                self.n_power_evaluations += 1
            if hit["powered"] is None:
                job: dict[str, Any] = dict(powered=None)
                hit["powered"] = job
                jobs.append(_PowerJob(row, self, hit, job, a_pos, a_R, t_s, col))
            pending.append((self, key, hit["vis"], hit["powered"]))
        return k

    def _empty_vis(self) -> Visibility:
        n = self.tag_ids.shape[0]
        return Visibility(
            np.zeros(n, complex), np.zeros(0, int), np.zeros(0, int), np.zeros(0, complex)
        )

    def _paths(
        self, a_pos: np.ndarray, a_R: np.ndarray, t_s: float, col: int
    ) -> tuple[Visibility, np.ndarray]:
        """Open paths (global tag rows) and the candidate tags from the pose (a_pos, a_R) of
        antenna column `col`."""
        n = self.tag_ids.shape[0]
        freq = float(self.plan_hz[self.channel_index(np.array([t_s]))[0]])
        # Cull tags that even an unblocked LOS (+ margin for constructive multipath) cannot power.
        ch = self.channel
        rel = self.tag_pos_m - a_pos
        d = np.maximum(np.linalg.norm(rel, axis=1), 1e-6)
        g = patch_gain(rel @ a_R[:, 2] / d, ch.gain_dbic, ch.q, ch.front_to_back_db)
        lam = C0_M_S / freq
        bound_db = (
            self._fwd_db[col]
            + 10 * np.log10(g)
            + self.cfg.tag.gain_dbi
            + 20 * np.log10(lam / (4 * np.pi * d))
            + self.cfg.channel.cull_margin_db
        )
        cand = np.nonzero(bound_db >= self.cfg.tag.sensitivity_dbm)[0]
        if cand.size == 0:
            return self._empty_vis(), cand
        min_T = self._los_floor(d[cand], lam, col) if self.cull else None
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

    def _los_floor(self, d_m: np.ndarray, lam_m: float, col: int) -> np.ndarray:
        """(K,) LOS transmission below which a tag at distance d_m [m] can neither be powered
        nor get reflection paths while this visibility of antenna column `col` is in use (the
        antenna within `visibility_step_m` of here), whatever its gains and polarisation (the
        port's power and peak gain: `cfg.port`): a tighter cull than the free-space bound's,
        exact (0: no cull; diffuse scatterers: none)."""
        c = self.cfg.channel
        if self.channel.scatterer_pos_m.shape[0] or not self.channel.compiled:
            return np.zeros(d_m.shape)
        near = np.maximum(d_m - c.visibility_step_m, 1e-3)
        tc = self.channel.coupling
        if tc.active:  # the neighbours' fields ride on the LOS: |h| <= bound·(1 + coupling)
            far = np.maximum(near - tc.radius_m, 1e-3)
            near = near / (1.0 + float(tc.bound.max()) * near / far)
        # |h| <= sqrt(G_a G_t) λ / (4π d) |T|: patch gain at most its peak, |t·e| <= sqrt(G_t)
        # (_fwd_db[col] holds the port's gain less the pattern's peak, gain_dbic)
        peak_db = (self._fwd_db[col] + self.cfg.antenna.gain_dbic + self.cfg.tag.gain_dbi
                   + 20 * np.log10(lam_m / (4 * np.pi * near)))
        need = 10.0 ** ((self.cfg.tag.sensitivity_dbm - peak_db) / 20.0)
        shadow = 10.0 ** (-self.channel.shadow_db / 20.0)  # below it: no reflections either
        out = np.minimum(need, shadow) * (1.0 - 1e-6)
        return np.where(d_m - c.visibility_step_m > 1e-3, out, 0.0)

    def _enter_segment(self, row: int, key: tuple, col: int, anchor: float, dead: bool,
                       poses: BatchPosesFn) -> None:
        """Make the schedule segment `key` the MAC's: its fields (evaluated ahead, or now
        when a slot overran a whole segment) and powered tags."""
        self._seg_key = key
        # round_end: a port comes back within one refresh interval (its field kept until
        # the interval is passed, `_drop_passed_fields`)
        take = self._fields.get if self.round_switch else self._fields.pop
        field = take(key, None)
        if field is None:  # not planned (a slot overran a whole segment)
            _evaluate_fields([(row, self, [(col, anchor, key, dead)])], poses)
            field = take(key, None)
            assert field is not None
        self._seg_vis, powered = field
        self.mac.set_powered(powered)
        self.n_segments += 1
        self.n_powered_sum += int(np.count_nonzero(powered))

    def _next_port(self) -> None:
        """round_end: the MAC ended a round, the next port of the sequence takes over, with
        its own dual target and Qfp where its last round left them, after the carrier was
        off for the switch (no tag powered: S0 flags back to A). When the round powered
        no tag and neither does any port's field of this refresh interval, the MAC's clock
        skips to the interval's end (or the next dead-window edge of any port), where the
        fields change: the empty rounds in between would read nothing (the port in use
        there is then the next one, not the one those rounds would have reached)."""
        assert self._seg_key is not None
        n_ports = len(self.port_ids)
        m = self.mac
        was_powered = m.n_powered
        if n_ports > 1:
            self._port_state[self._port_k] = (m.target_b, m.qfp)
            self._port_k = (self._port_k + 1) % n_ports
            m.target_b, m.qfp = self._port_state[self._port_k]
            self.n_port_switches += 1
            # the carrier is off while the RF switch changes port: every tag loses power
            # (S0 flags fall back to A), and the next port's segment powers its own tags
            m.carrier_off()
        if was_powered:
            return
        anchor_ns = self._seg_key[1]
        for port in range(n_ports):  # every port's field of this interval powers nothing?
            live = self._fields.get((port, anchor_ns, False))
            if live is None:
                if (port, anchor_ns, True) not in self._fields:
                    return  # not evaluated ahead: walk on
            elif live[1].any():
                return
        upd = self.cfg.channel.visibility_update_s
        t = self.mac.t_s
        edge = (math.floor(t / upd + 1e-12) + 1) * upd
        for col in self.port_cols.tolist():
            edge = self._dead(col, t, edge)[1]
        self.mac.t_s = edge

    def _drop_passed_fields(self) -> None:
        """Forget the fields evaluated ahead for segments the MAC has passed."""
        now = self._seg_key[1] if self._seg_key is not None else -1
        if any(k[1] < now for k in self._fields):
            self._fields = {k: v for k, v in self._fields.items() if k[1] >= now}

    def _draws(self, n: int) -> np.ndarray:
        """(4, n): phase noise, flip uniforms, loss uniforms, RSSI noise, standard normal or
        uniform, from this reader's four streams (buffered together, `_Streams`: the same
        values as one call of each generator per advance)."""
        if self._streams is None:
            self._streams = _Streams((self._rng_noise, self._rng_flip, self._rng_loss,
                                      self._rng_rssi), (True, False, False, True))
        return self._streams.take(n)

    def _report_params(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The link budget and noise settings `sim.radio.kernels.report_values` takes: the
        per-column forward and round-trip RSSI constants (A,) [dBm] (each port's power and
        gain) and the scalar settings (the receiver's noise floor NaN when it has none)."""
        c = self.cfg
        floor = np.nan if c.rx_noise_floor_dbm is None else c.rx_noise_floor_dbm
        pr = np.array([c.tag.sensitivity_dbm, c.reader_sensitivity_dbm, c.phase_noise_std_rad,
                       c.pi_flip_prob, self.faults.read_loss_prob, c.rssi_noise_std_db,
                       c.rssi_step_db, floor], dtype=np.float64)
        return self._fwd_db, self._rssi_db, pr

    def _csr_of(self, vis: Visibility) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Reflection paths of `vis` grouped by tag: (stable order of `vis.row`, first
        position and count of each tag's paths in that order), kept while `vis` is the
        segment's (the same values as searchsorted on the sorted rows)."""
        for c in self._csr:  # the latest few (round_end: the ports take turns)
            if c[0] is vis:
                return c[1], c[2], c[3]
        order = np.argsort(vis.row, kind="stable")
        n_of = np.bincount(vis.row, minlength=self.tag_ids.shape[0])
        first = np.cumsum(n_of) - n_of
        if len(self._csr) > len(self.port_ids):
            self._csr.pop(0)
        self._csr.append((vis, order, first, n_of))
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


#: (reader row (K,), t_s (K,), antenna column (K,)) -> (pos_m (K, 3), R_world_antenna
#: (K, 3, 3)): the pose of antenna column col[k] of the reader in row row[k] at t_s[k]
BatchPosesFn = Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
#: (batch rows (N,), tags (N,)) of links -> their kept scatterer-to-tag legs, or None
LegsFn = Callable[[np.ndarray, np.ndarray], TagLegs | None]
#: (batch rows (N,), tags (N,)) -> the links' coupling populations (`ReaderBatch._couplers`)
CouplersFn = Callable[[np.ndarray, np.ndarray], CouplerSets | None]
#: a schedule segment with reads: (antenna column, its open paths, tags (R,), times (R,), port)
_Segment = tuple[int, Visibility, np.ndarray, np.ndarray, int]


class _PowerJob(NamedTuple):
    row: int  # the reader's batch row
    reader: Reader
    hit: dict[str, Any]
    job: dict[str, Any]
    a_pos: np.ndarray
    a_R: np.ndarray
    t_s: float
    col: int  # antenna column


class _Streams:
    """Draws of several generators taken together (n of each at a time), from one buffer:
    `take(n)` gives (G, n), row g the next n values of generator g (its `standard_normal`
    or `random`: the values of calling it at every take, which the buffering keeps)."""

    def __init__(self, rngs: Sequence[np.random.Generator], normal: Sequence[bool],
                 chunk: int = 2048) -> None:
        self.rngs, self.normal, self.chunk = list(rngs), list(normal), chunk
        self.buf = np.zeros((len(self.rngs), 0))
        self.i = 0

    def take(self, n: int) -> np.ndarray:
        i = self.i
        if i + n > self.buf.shape[1]:
            m = max(self.chunk, n)
            new = np.stack([g.standard_normal(m) if z else g.random(m)
                            for g, z in zip(self.rngs, self.normal)])
            self.buf = np.concatenate([self.buf[:, i:], new], axis=1)
            i = 0
        self.i = i + n
        return self.buf[:, i:i + n]


@dataclass(frozen=True)
class BatchReads:
    """Reads of a `ReaderBatch.advance`, arrays of length N: grouped by reader row, each
    reader's in time order, as `RawReads` plus where they came from."""

    row: np.ndarray  # (N,) int64 reader row in the batch
    tag: np.ndarray  # (N,) int64 tag index into the reader's `tag_ids`
    col: np.ndarray  # (N,) int64 antenna column
    t_s: np.ndarray  # (N,) float64 [s]
    phase_rad: np.ndarray  # (N,) float64 in [0, 2π), quantised
    rssi_dbm: np.ndarray  # (N,) float64
    channel: np.ndarray  # (N,) int64 channel index in the plan
    freq_hz: np.ndarray  # (N,) float64
    a_pos: np.ndarray  # (N, 3) the reads' true antenna positions [m]
    a_R: np.ndarray  # (N, 3, 3) their R_world_antenna

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    @staticmethod
    def empty() -> BatchReads:
        z, i = np.zeros(0), np.zeros(0, np.int64)
        return BatchReads(i, i.copy(), i.copy(), z, z.copy(), z.copy(), i.copy(), z.copy(),
                          np.zeros((0, 3)), np.zeros((0, 3, 3)))

    def raw(self, row: int, reader: Reader) -> RawReads:
        """The reads of reader row `row` (`reader`) as the reader reports them."""
        if self.row.size and bool((self.row == row).all()):
            sel: slice | np.ndarray = slice(None)
        else:
            sel = np.flatnonzero(self.row == row)
        tags, col = self.tag[sel], self.col[sel]
        return RawReads(t_s=self.t_s[sel], tag=reader.tag_ids[tags],
                        antenna=reader._antenna_id_array[col], phase_rad=self.phase_rad[sel],
                        rssi_dbm=self.rssi_dbm[sel], channel=self.channel[sel],
                        freq_hz=self.freq_hz[sel])


class ReaderBatch:
    """Readers of one world and one config stepped together (e.g. one per simulated robot):
    each keeps its own MAC, schedule, field caches, offsets and random streams, and
    `advance` runs every reader's MAC, then evaluates the channel of all their reads in one
    batched call (and the powered sets due, likewise), so reader i's reads are those of
    `readers[i].advance` alone (the channel's arithmetic is per link).

    mixed: the readers may be of different worlds (their own tags, walls and clutter; one
    config, faults, antennas and backend), e.g. one robot per procedural layout. Readers
    whose channel has no specular reflections and no tag coupling (every term per link:
    the line of sight through its own reader's walls, evaluated ahead, and its own
    reader's scatterers) are evaluated together across worlds; the others by world."""

    def __init__(self, readers: Sequence[Reader], stack_macs: bool = False,
                 mixed: bool = False) -> None:
        if not readers:
            raise ReaderError("ReaderBatch: no readers")
        self.readers = list(readers)
        self.mixed = mixed
        for i in range(1, len(self.readers)):
            self._check(self.readers[i])
        self._stack()
        #: stack_macs (compiled readers): the readers' MAC states in rows of one `MacRows`
        #: (row i: readers[i]'s, `set` moves a new reader in), walked in one call per round
        self.macs: MacRows | None = None
        r0 = self.readers[0]
        if stack_macs and r0.mac.compiled:
            self.macs = MacRows(len(self.readers), self._n_tags())
            for i, r in enumerate(self.readers):
                r.mac.attach(self.macs, i)
        #: every row's diffuse scatterers stacked (`_row_scatterers`), None: to be built
        self._scat: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        #: `advance` by `_advance_rows` (the schedule, MAC rounds and report in array
        #: operations over the rows) where `_fast_ok`; False: the per-reader path (the same
        #: reads, for comparisons)
        self.fast = True

    #: the most (tag, scatterer) legs a batch keeps (`sim.radio.channel.TagLegTable`, 64
    #: bytes each: 1 << 20 is 64 MiB; a batch needing fewer takes what it needs); 0: none
    #: kept (the compiled diffuse term then computes every leg on every call, the same values)
    leg_pairs_max: int = 1 << 20
    #: the kept scatterer-to-tag legs of the rows' tags (`_tag_legs`), None: to be built
    _legs: TagLegTable | None

    #: every row's coupling population stacked (`_couplers`), None: to be built, (): no
    #: reader's channel couples
    _coup: tuple[np.ndarray, ...] | None

    def _n_tags(self) -> int:
        return max(int(r.tag_ids.shape[0]) for r in self.readers)

    def _tag_legs(self, row: np.ndarray, tags: np.ndarray) -> TagLegs | None:
        """The kept scatterer-to-tag legs of links to tags `tags` (N,) of batch rows `row`
        (N,), for `Channel.forward`; None on numpy, without scatterers or with
        `leg_pairs_max` 0. The table holds every row's tags' legs if they fit in
        `leg_pairs_max`, else it is refilled whenever it runs full (the tags of the latest
        calls)."""
        if self.leg_pairs_max <= 0 or not self.readers[0].channel.compiled:
            return None
        tab = self._legs
        if tab is None or tab.full:
            need = sum(int(r.tag_ids.shape[0]) * int(r.channel.scatterer_pos_m.shape[0])
                       for r in self.readers)
            if need == 0:
                return None
            # room for the rows' own tags and those of a few new readers (`set`)
            size = min(self.leg_pairs_max, need + need // 2)
            if tab is None or size > tab.legs.shape[0]:
                tab = TagLegTable(len(self.readers), self.tag_pos_m.shape[1], size)
                self._legs = tab
            else:
                tab.reset()
        return tab, row, tags

    def _couplers(self, row: np.ndarray, tags: np.ndarray) -> CouplerSets | None:
        """The tag populations that couple into links to tags `tags` (N,) of batch rows
        `row` (N,), for `Channel.forward`: every row's population (`TagCoupling`) stacked
        once (rebuilt when a reader changes), each link's tag in it; None when no reader's
        channel couples."""
        if self._coup is None:
            pos, axis, start, nbr = [], [], [], []
            # readers of one world have one population (their tags), each in its channel
            first: dict[tuple[int, int, float], int] = {}
            off = np.zeros(len(self.readers), np.int64)
            m = p = 0
            for i, r in enumerate(self.readers):
                tc = r.channel.coupling
                key = (id(tc.pos_m), id(tc.axis), tc.radius_m)
                if key not in first:
                    c_pos, c_axis, c_start, c_nbr = tc.table()
                    first[key] = m
                    pos.append(c_pos)
                    axis.append(c_axis)
                    start.append(c_start[:-1] + p)
                    nbr.append(c_nbr + m)
                    m += c_pos.shape[0]
                    p += c_nbr.shape[0]
                off[i] = first[key]
            active = any(r.channel.coupling.active for r in self.readers)
            self._coup = (np.concatenate(pos).reshape(-1, 3),
                          np.concatenate(axis).reshape(-1, 3),
                          np.concatenate([*start, [p]]).astype(np.int64),
                          np.concatenate(nbr).astype(np.int64), off) if active else ()
        if not self._coup:
            return None
        c_pos, c_axis, c_start, c_nbr, off = self._coup
        return c_pos, c_axis, c_start, c_nbr, off[np.asarray(row, np.int64)] + tags

    def _check(self, r: Reader) -> None:
        r0 = self.readers[0]
        if r.cfg != r0.cfg or r.faults != r0.faults or r.antenna_ids != r0.antenna_ids \
                or (not self.mixed and r.tag_ids.shape != r0.tag_ids.shape) \
                or r.compiled != r0.compiled:
            raise ReaderError("ReaderBatch: every reader needs the same config, faults, "
                              "antennas and backend (and, unless mixed, tags)")

    def _stack(self) -> None:
        rs = self.readers
        self.hop_order = np.stack([r.hop_order for r in rs])  # (B, C)
        self.antenna_offset_rad = np.stack([r.antenna_offset_rad for r in rs])  # (B, A, C)
        T = self._n_tags()
        #: (B, T) each row's tag offsets (mixed: the first n_tags of its row)
        self.tag_offset_rad = np.zeros((len(rs), T))
        #: (B, T, 3) each row's tag positions [m] and dipole axes (mixed: the first n_tags)
        self.tag_pos_m = np.zeros((len(rs), T, 3))
        self.tag_axis = np.zeros((len(rs), T, 3))
        for i, r in enumerate(rs):
            self.tag_offset_rad[i, :r.tag_offset_rad.shape[0]] = r.tag_offset_rad
            self.tag_pos_m[i, :r.tag_pos_m.shape[0]] = r.tag_pos_m
            self.tag_axis[i, :r.tag_axis.shape[0]] = r.tag_axis
        self._fast_rows: bool | None = None  # `_fast_ok`'s answer, None: to be found
        #: (B, T) complex: each row's LOS transmissions of its current segment, and the
        #: `Visibility` they were copied from (`_advance_rows`)
        self._los = np.zeros((len(rs), T), complex)
        self._los_of: list[Visibility | None] = [None] * len(rs)
        self._legs = None
        self._coup = None

    def __len__(self) -> int:
        return len(self.readers)

    def set(self, row: int, reader: Reader) -> None:
        """Put `reader` in row `row` (e.g. a robot's new episode)."""
        self._check(reader)
        self.readers[row] = reader
        self._scat = None
        self._coup = None
        if self._legs is not None:
            self._legs.forget(row)
        T = int(reader.tag_ids.shape[0])
        if T > self.tag_offset_rad.shape[1]:  # mixed: a world with more tags
            self._stack()
            if self.macs is not None:
                self.macs = MacRows(len(self.readers), T)
                for i, r in enumerate(self.readers):
                    r.mac.attach(self.macs, i)
            return
        if self.macs is not None:
            reader.mac.attach(self.macs, row)
        self.hop_order[row] = reader.hop_order
        self.antenna_offset_rad[row] = reader.antenna_offset_rad
        self.tag_offset_rad[row, :T] = reader.tag_offset_rad
        self.tag_pos_m[row, :T] = reader.tag_pos_m
        self.tag_axis[row, :T] = reader.tag_axis
        self._fast_rows = None

    def _group_key(self, r: Reader) -> int:
        """Readers of one key are evaluated in one channel call: one radio scene, or (mixed)
        every reader whose channel's terms are all per link (tag coupling included: each
        link carries its own population, `_couplers`)."""
        ch = r.channel
        if self.mixed and not ch.reflections:
            return 0
        return id(r.scene)

    def _row_scatterers(self, row: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
        """`_scatterer_sets` of links of batch rows row (N,): every row's scatterers stacked
        once (rebuilt when a reader changes), or None when every reader has one channel."""
        if self._scat is None:
            chans: list[Channel] = []
            slot: dict[int, int] = {}
            for r in self.readers:
                if id(r.channel) not in slot:
                    slot[id(r.channel)] = len(chans)
                    chans.append(r.channel)
            if len(chans) == 1:
                self._scat = (np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int64),
                              np.zeros(0, np.int64))
            else:
                J = np.array([c.scatterer_pos_m.shape[0] for c in chans], np.int64)
                k = np.array([slot[id(r.channel)] for r in self.readers], np.int64)
                self._scat = (np.concatenate([c.scatterer_pos_m for c in chans]).reshape(-1, 3),
                              np.concatenate([c.scatterer_phase_rad for c in chans]),
                              np.concatenate([[0], np.cumsum(J)[:-1]]).astype(np.int64)[k],
                              J[k])
        S, ph, first, count = self._scat
        if first.size == 0:
            return None
        return S, ph, first[row], count[row]

    def advance(self, t_end_s: np.ndarray, poses: BatchPosesFn,
                rows: np.ndarray | None = None) -> BatchReads:
        """Run the readers of `rows` (indices, default all) up to t_end_s [s] (one per row);
        `poses` gives the antennas of every reader (by row), called once for all the fields
        due and once for all the reads."""
        rows_ = np.arange(len(self.readers)) if rows is None else np.asarray(rows, np.int64)
        t_end = np.asarray(t_end_s, float).reshape(-1)
        if t_end.shape != rows_.shape:
            raise ReaderError(f"ReaderBatch.advance: {t_end.size} end times for "
                              f"{rows_.size} readers")
        if not bool(np.isfinite(t_end).all()):
            raise ReaderError(f"advance: t_end_s must be finite, got {t_end.tolist()}")
        if self.fast and self._fast_ok():
            return self._advance_rows(rows_, t_end, poses)
        ends = t_end.tolist()
        items = [(int(i), self.readers[int(i)], e) for i, e in zip(rows_.tolist(), ends)]
        plans = [(i, r, r._plan(r.mac.t_s, e)) for i, r, e in items]
        plans = [p for p in plans if p[2]]
        if plans:
            _evaluate_fields(plans, poses, self._group_key, self._tag_legs, self._couplers)
        run = self._run_ports if self._ports_ok(items) else self._run_macs
        segs = [s for s in run(items, poses) if s[2]]
        if not segs:
            for _, r, _ in items:
                if r.record_rho:
                    r.read_rho.append(np.zeros(0))
            return BatchReads.empty()
        out = []
        # readers of one radio scene (one config: `_check`) are evaluated together, each
        # link with its own reader's diffuse scatterers
        by_scene: dict[int, list[tuple[int, Reader, list[_Segment]]]] = {}
        for s in segs:
            by_scene.setdefault(self._group_key(s[1]), []).append(s)
        for group in by_scene.values():
            out.append(self._report(group, poses))
        quiet = {i for i, _, _ in items} - {i for i, _, _ in segs}
        for i in quiet:
            r = self.readers[i]
            if r.record_rho:
                r.read_rho.append(np.zeros(0))
        if len(out) == 1:
            return out[0]
        return BatchReads(*(np.concatenate([getattr(o, f.name) for o in out])
                            for f in fields(BatchReads)))

    def _fast_ok(self) -> bool:
        """Whether `_advance_rows` serves this batch: compiled MACs stacked in `macs`
        (every reader in its own row), fixed dwells (`port_switch` "dwell"), every port's
        the same, no dead antennas and one channel group (`_group_key`) without reflection
        paths."""
        if self._fast_rows is None:
            rs, macs = self.readers, self.macs
            r0 = rs[0]
            self._fast_rows = bool(
                macs is not None and not r0.round_switch and r0._uniform_dwell
                and not r0.faults.dead_antennas
                and all(r.mac.rows is not None and r.mac.rows[0] is macs
                        and r.mac.rows[1] == i for i, r in enumerate(rs))
                and not any(r.channel.reflections for r in rs)
                and len({self._group_key(r) for r in rs}) == 1)
        return self._fast_rows

    def _segments(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """`Reader._segment_at` of every reader at times t (K,) [s] (uniform dwells, no dead
        antennas: one schedule for all, `_fast_ok`; the same arithmetic): (port, antenna
        column, anchor [s], anchor [ns] (the key's), segment end [s], port dwell end [s]),
        (K,) each."""
        r0 = self.readers[0]
        dwell = r0.port_dwell_s[0]
        upd = r0.cfg.channel.visibility_update_s
        j = np.floor(t / dwell + 1e-12).astype(np.int64)
        k = np.floor(t / upd + 1e-12).astype(np.int64)
        port = j % len(r0.port_ids)
        p1 = (j + 1) * dwell
        anchor = np.maximum(k * upd, j * dwell)
        stop = np.minimum(p1, (k + 1) * upd)
        return (port, r0.port_cols[port], anchor, np.rint(anchor * 1e9).astype(np.int64),
                stop, p1)

    def _advance_rows(self, rows: np.ndarray, t_end: np.ndarray, poses: BatchPosesFn
                      ) -> BatchReads:
        """`advance` in array operations over the rows (`_fast_ok`): each reader's plan,
        segment entries, MAC walks (one `gen2_run_rows` call per round) and report as the
        per-reader path makes them, the same reads."""
        from sim.radio.kernels import NEED_UNIFORMS, gen2_run, gen2_run_rows

        rs, macs = self.readers, self.macs
        assert macs is not None
        # each row's current segment key (port, anchor [ns]; never dead here), -1: none
        cur = np.array([(-1, -1) if r._seg_key is None else r._seg_key[:2]
                        for r in (rs[i] for i in rows.tolist())], np.int64).reshape(-1, 2)
        cur_port, cur_ns = cur[:, 0], cur[:, 1]
        # -- the fields of the segments ahead (`Reader._plan`), evaluated together
        t = macs.sf[rows, 0].copy()
        plans: dict[int, list[tuple[int, float, tuple, bool]]] = {}
        go = np.flatnonzero(t < t_end)
        while go.size:
            port, col, anchor, ns, stop, _ = self._segments(t[go])
            new = np.flatnonzero((port != cur_port[go]) | (ns != cur_ns[go]))
            for q in new.tolist():
                j = int(go[q])
                r = rs[int(rows[j])]
                key = (int(port[q]), int(ns[q]), False)
                if key not in r._fields:
                    plans.setdefault(j, []).append((int(col[q]), float(anchor[q]), key, False))
            t[go] = stop
            go = go[stop < t_end[go]]
        if plans:
            _evaluate_fields([(int(rows[j]), rs[int(rows[j])], p)
                              for j, p in sorted(plans.items())], poses, self._group_key,
                             self._tag_legs, self._couplers)
        # -- the MACs, in rounds (`_run_macs`, `_walk`)
        m0 = rs[0].mac
        s1, dual = m0.cfg.session == "S1", m0.cfg.target == "AB"
        got_j: list[np.ndarray] = []
        got_tag: list[np.ndarray] = []
        got_t: list[np.ndarray] = []
        got_col: list[np.ndarray] = []
        got_los: list[np.ndarray] = []
        live = np.flatnonzero(macs.sf[rows, 0] < t_end)
        while live.size:
            br = rows[live]
            port, col, anchor, ns, stop, p1 = self._segments(macs.sf[br, 0])
            for q in np.flatnonzero((port != cur_port[live]) | (ns != cur_ns[live])).tolist():
                j = int(live[q])
                i = int(rows[j])
                key = (int(port[q]), int(ns[q]), False)
                rs[i]._enter_segment(i, key, int(col[q]), float(anchor[q]), False, poses)
                cur_port[j], cur_ns[j] = key[0], key[1]
            e = t_end[live]
            on = macs.si[br, 9] > 0
            off = br[~on]
            if off.size:  # nothing powered (`Gen2Inventory.run`): the round ends, time runs
                macs.si[off[:, None], [0, 1, 3, 4]] = 0
                macs.sf[off, 0] = np.maximum(macs.sf[off, 0], stop[~on])
            if on.any():
                wr, ws, we = br[on], stop[on], e[on]
                macs.si[wr, 8] = 0
                cap = 64 + int(max(float((ws - macs.sf[wr, 0]).max()), 0.0) * 2000.0)
                tags = np.empty((wr.size, cap), np.int64)
                times = np.empty((wr.size, cap))
                status = np.zeros(wr.size, np.int64)
                gen2_run_rows(wr, macs.flag, macs.flag_set, macs.ahead, macs.passed, macs.pw,
                              macs.u, tags, times, macs.slots, macs.si, macs.sf, m0._pf, s1,
                              dual, ws, we, status)
                n = macs.si[wr, 8].copy()
                if status.any():  # a stretch of stream or room for the reads, then go on
                    tags_l, times_l = list(tags), list(times)
                    for q in np.flatnonzero(status).tolist():
                        m = rs[int(wr[q])].mac
                        tg, tm = tags[q], times[q]
                        st = int(status[q])
                        while st:
                            if st == NEED_UNIFORMS:
                                m._refill_compiled()
                            else:  # the reads so far kept (gen2_run goes on from _si[8])
                                tg = np.concatenate([tg, np.empty(tg.size, np.int64)])
                                tm = np.concatenate([tm, np.empty(tm.size)])
                            st = gen2_run(m._flag_a, m._flag_set_a, m._ahead_a, m._passed_a,
                                          m._pw_a, m._u_buf[: m._si[10]], tg, tm, m.slots,
                                          m._si, m._sf, m._pf, s1, dual, float(ws[q]),
                                          float(we[q]))
                        n[q] = int(m._si[8])
                        tags_l[q], times_l[q] = tg, tm
                    sel = [np.arange(int(c)) for c in n.tolist()]
                    tg_all = np.concatenate([a[s] for a, s in zip(tags_l, sel)])
                    tm_all = np.concatenate([a[s] for a, s in zip(times_l, sel)])
                else:
                    keep = np.arange(cap) < n[:, None]
                    tg_all, tm_all = tags[keep], times[keep]
                if tg_all.size:
                    jw = np.repeat(live[on], n)
                    for q in np.flatnonzero(n).tolist():  # the current segments' LOS
                        i = int(wr[q])
                        vis = rs[i]._seg_vis
                        if self._los_of[i] is not vis:
                            assert vis is not None
                            self._los[i, :vis.los_T.shape[0]] = vis.los_T
                            self._los_of[i] = vis
                    got_j.append(jw)
                    got_tag.append(tg_all)
                    got_t.append(tm_all)
                    got_col.append(np.repeat(col[on], n))
                    got_los.append(self._los[rows[jw], tg_all])
            tn = macs.sf[br, 0]
            rest = ~((tn < stop) & (tn < e))  # else the next slot would end after its end
            ended = br[rest & (tn >= p1 - 1e-12)]
            if ended.size:  # `Gen2Inventory.end_round`
                macs.si[ended[:, None], [0, 1, 3, 4]] = 0
            live = live[rest & (tn < e)]
        for i in rows.tolist():
            r = rs[i]
            if r._fields:
                r._drop_passed_fields()
        if not got_j:
            for i in rows.tolist():
                if rs[i].record_rho:
                    rs[i].read_rho.append(np.zeros(0))
            return BatchReads.empty()
        if len(got_j) == 1:
            jj, tags_r, t_r, col_r, los_r = got_j[0], got_tag[0], got_t[0], got_col[0], got_los[0]
        else:  # each reader's reads together, in time order (its rounds in order)
            o = np.argsort(np.concatenate(got_j), kind="stable")
            jj, tags_r, t_r, col_r, los_r = (np.concatenate(g)[o] for g in
                                             (got_j, got_tag, got_t, got_col, got_los))
        per = np.bincount(jj, minlength=rows.size)
        heard = np.flatnonzero(per)
        members = [(rs[int(rows[j])], int(per[j])) for j in heard.tolist()]
        row = rows[jj]
        vis_all = Visibility(los_r, _NO_INT, _NO_INT, _NO_COMPLEX)
        out = self._report_links(members, row, col_r, tags_r, t_r, vis_all,
                                 self.tag_pos_m[row, tags_r], self.tag_axis[row, tags_r], poses)
        if per.size > heard.size:
            for j in np.flatnonzero(per == 0).tolist():
                r = rs[int(rows[j])]
                if r.record_rho:
                    r.read_rho.append(np.zeros(0))
        return out

    def _run_macs(self, items: list[tuple[int, Reader, float]], poses: BatchPosesFn
                  ) -> list[tuple[int, Reader, list[_Segment]]]:
        """Every (row, reader, end time [s]) of items: its MAC through the schedule segments
        up to its end time: the segments with reads. In rounds: each reader still short of
        its end enters the segment of its clock, then all of them walk to that segment's end
        or their end (the readers in their rows of `macs` in one compiled call), and those
        whose segment ended go round again (round_end: or whose round ended, on the next
        port)."""
        segs: dict[int, list[_Segment]] = {i: [] for i, _, _ in items}
        live = [(i, r, e) for i, r, e in items if r.mac.t_s < e]
        while live:
            todo = []
            cuts = []
            for i, r, e in live:
                port, col, anchor, dead, stop, p1, key = r._segment_at(r.mac.t_s)
                if key != r._seg_key:
                    r._enter_segment(i, key, col, anchor, dead, poses)
                # round_end: a port going dead ends the slot in progress (no read of a slot
                # that would end in its dead window)
                cut_s = r._next_dead_start(col, r.mac.t_s) if r.round_switch \
                    and r.faults.dead_antennas and not dead else math.inf
                cut = cut_s < e
                cuts.append(cut)
                todo.append((i, r, cut_s if cut else e, stop, p1, col, port))
            walked = self._walk(todo)
            live = []
            for (i, r, e, stop, p1, col, port), cut, (tags, times) in zip(todo, cuts, walked):
                if tags.size:
                    assert r._seg_vis is not None
                    segs[i].append((col, r._seg_vis, tags, times, port))
                switched = r.round_switch and r.mac.round_over()
                if switched:  # round_end: the round is over, so is the port's visit
                    r._next_port()
                elif cut and r.mac.t_s < stop:  # the slot in progress is lost
                    r.mac.end_round()
                    r.mac.t_s = stop
                if cut:
                    e = next(x for j, _, x in items if j == i)
                t = r.mac.t_s
                if t < stop and t < e and not switched:
                    continue  # the next slot would end after its end time
                if t >= p1 - 1e-12:
                    r.mac.end_round()
                if r.mac.t_s < e:
                    live.append((i, r, e))
        for _, r, _ in items:
            r._drop_passed_fields()
        return [(i, r, segs[i]) for i, r, _ in items]

    def _ports_ok(self, items: list[tuple[int, Reader, float]]) -> bool:
        """Whether `_run_ports` serves these (row, reader, end): readers that switch port at
        round ends, compiled and stacked in `macs` (each in its own row), with no dead
        antennas, in session S0 or S1 (S2 and S3 keep each tag's power history: the
        per-reader path)."""
        macs = self.macs
        if macs is None or not self.fast:
            return False
        for i, r, _ in items:
            m = r.mac
            if not (r.round_switch and m.rows is not None and m.rows[0] is macs
                    and m.rows[1] == i and not r.faults.dead_antennas
                    and m.cfg.session in ("S0", "S1")):
                return False
        return True

    def _run_ports(self, items: list[tuple[int, Reader, float]], poses: BatchPosesFn
                   ) -> list[tuple[int, Reader, list[_Segment]]]:
        """`_run_macs` of readers that switch port at round ends (`_ports_ok`), one field-
        refresh interval at a time: each reader enters the segment of its clock, then every
        one walks its rounds, port after port, to the interval's end or its end time in one
        compiled call (`sim.radio.kernels.gen2_ports_rows`: the rounds, port switches and
        segment entries of the per-reader loop). A reader whose ports' fields of the
        interval are not all evaluated goes on by `_run_macs`."""
        from sim.radio.kernels import NEED_UNIFORMS, gen2_ports_rows

        macs = self.macs
        assert macs is not None
        r0 = items[0][1]
        cfg, m0 = r0.cfg, r0.mac
        upd = cfg.channel.visibility_update_s
        n_ports = len(r0.port_ids)
        s1, s0, dual = m0.cfg.session == "S1", m0.cfg.session == "S0", m0.cfg.target == "AB"
        segs: dict[int, list[_Segment]] = {i: [] for i, _, _ in items}
        rest: list[tuple[int, Reader, float]] = []
        live = [(i, r, e) for i, r, e in items if r.mac.t_s < e]
        while live:
            go: list[tuple[int, Reader, float, int, list[tuple[Visibility, np.ndarray]]]] = []
            for i, r, e in live:
                t = r.mac.t_s
                _, col, anchor, dead, _, _, key = r._segment_at(t)
                if key != r._seg_key:
                    r._enter_segment(i, key, col, anchor, dead, poses)
                got = [r._fields.get((p, key[1], False)) for p in range(n_ports)]
                fields = [f for f in got if f is not None]
                if len(fields) < n_ports:
                    rest.append((i, r, e))
                else:
                    go.append((i, r, e, math.floor(t / upd + 1e-12), fields))
            if not go:
                break
            K = len(go)
            rows = np.array([g[0] for g in go], np.int64)
            ends = np.array([g[2] for g in go])
            interval = np.array([g[3] for g in go], np.int64)
            port_k = np.array([g[1]._port_k for g in go], np.int64)
            seg_port = np.array([_key_of(g[1])[0] for g in go], np.int64)
            port_tb = np.array([[int(s[0]) for s in g[1]._port_state] for g in go], np.int64)
            port_qfp = np.array([[float(s[1]) for s in g[1]._port_state] for g in go])
            # each (reader, port)'s powered tags ascending, first: a stable sort of the masks
            mask = np.zeros((K, n_ports, macs.n_tags), bool)
            for q, g in enumerate(go):
                for p, f in enumerate(g[4]):
                    mask[q, p, :f[1].shape[0]] = f[1]
            pw_ports = np.argsort(~mask, axis=2, kind="stable")
            pw_n = np.count_nonzero(mask, axis=2)
            counts = np.zeros((K, 3), np.int64)
            status = np.zeros(K, np.int64)
            cap = 64 + int(max(float(((interval + 1) * upd - macs.sf[rows, 0]).max()), 0.0)
                           * 2000.0)
            tags = np.empty((K, cap), np.int64)
            times = np.empty((K, cap))
            port_of = np.empty((K, cap), np.int64)
            macs.si[rows, 8] = 0
            todo = np.arange(K)
            while todo.size:
                gen2_ports_rows(rows, macs.flag, macs.flag_set, macs.ahead, macs.passed,
                                macs.pw, macs.u, tags, times, port_of, macs.slots, macs.si,
                                macs.sf, m0._pf, s1, s0, dual, interval, upd, ends, port_k,
                                seg_port, port_tb, port_qfp, pw_ports, pw_n, counts, todo,
                                status)
                todo = np.flatnonzero(status)
                for q in todo.tolist():  # a stretch of stream, or room for the reads
                    if status[q] == NEED_UNIFORMS:
                        go[q][1].mac._refill_compiled()
                if (status[todo] != NEED_UNIFORMS).any():
                    cap *= 2
                    tags = np.concatenate([tags, np.empty_like(tags)], axis=1)
                    times = np.concatenate([times, np.empty_like(times)], axis=1)
                    port_of = np.concatenate([port_of, np.empty_like(port_of)], axis=1)
                status[:] = 0
            live = []
            for q, (i, r, e, _, fields) in enumerate(go):
                m = r.mac
                n = int(macs.si[i, 8])
                if n:
                    pq = port_of[q, :n]
                    cut = np.flatnonzero(np.diff(pq)) + 1
                    for a, b in zip([0, *cut.tolist()], [*cut.tolist(), n]):
                        p = int(pq[a])
                        segs[i].append((int(r.port_cols[p]), fields[p][0],
                                        tags[q, a:b].copy(), times[q, a:b].copy(), p))
                r._port_k = int(port_k[q])
                r._port_state = [(bool(port_tb[q, p]), float(port_qfp[q, p]))
                                 for p in range(n_ports)]
                r.n_segments += int(counts[q, 0])
                r.n_powered_sum += int(counts[q, 1])
                r.n_port_switches += int(counts[q, 2])
                sk = _key_of(r)
                if int(seg_port[q]) != sk[0]:
                    key = (int(seg_port[q]), sk[1], False)
                    r._seg_key = key
                    r._seg_vis = fields[key[0]][0]
                    m._powered = fields[key[0]][1].copy()
                # on at the next interval, unless the next slot would end after the end
                if m.t_s < e and math.floor(m.t_s / upd + 1e-12) != interval[q]:
                    live.append((i, r, e))
        if rest:
            for i, _, more in self._run_macs(rest, poses):
                segs[i].extend(more)
        for _, r, _ in items:
            r._drop_passed_fields()
        return [(i, r, segs[i]) for i, r, _ in items]

    def _walk(self, todo: list[tuple[int, Reader, float, float, float, int, int]]
              ) -> list[tuple[np.ndarray, np.ndarray]]:
        """`Gen2Inventory.run(stop, end)` of each (row, reader, end, stop, ...) of todo:
        (tags, times) each; the inventories in their rows of `macs` in one call of
        `sim.radio.kernels.gen2_run_rows` (the same walk)."""
        macs = self.macs
        out: list[tuple[np.ndarray, np.ndarray] | None] = [None] * len(todo)
        ks: list[int] = []
        for k, (i, r, e, stop, _, _, _) in enumerate(todo):
            m = r.mac
            if macs is not None and m.rows is not None and m.rows[0] is macs \
                    and m.rows[1] == i and m._si[9] > 0:
                ks.append(k)
            else:
                out[k] = m.run(stop, e)
        if ks:
            from sim.radio.kernels import NEED_UNIFORMS, gen2_run, gen2_run_rows

            assert macs is not None
            rows = np.array([todo[k][0] for k in ks], np.int64)
            ends = np.array([todo[k][2] for k in ks])
            stops = np.array([todo[k][3] for k in ks])
            macs.si[rows, 8] = 0
            cap = 64 + int(max(float((stops - macs.sf[rows, 0]).max()), 0.0) * 2000.0)
            tags = np.empty((rows.size, cap), np.int64)
            times = np.empty((rows.size, cap))
            status = np.zeros(rows.size, np.int64)
            m0 = todo[ks[0]][1].mac
            s1, dual = m0.cfg.session == "S1", m0.cfg.target == "AB"
            gen2_run_rows(rows, macs.flag, macs.flag_set, macs.ahead, macs.passed, macs.pw,
                          macs.u, tags, times, macs.slots, macs.si, macs.sf, m0._pf, s1, dual,
                          stops, ends, status)
            for j, k in enumerate(ks):
                m = todo[k][1].mac
                tg, tm = tags[j], times[j]
                while status[j]:  # a stretch of stream or room for the reads, then go on
                    if status[j] == NEED_UNIFORMS:
                        m._refill_compiled()
                    else:  # the reads so far kept (gen2_run goes on from _si[8])
                        tg = np.concatenate([tg, np.empty(tg.size, np.int64)])
                        tm = np.concatenate([tm, np.empty(tm.size)])
                    status[j] = gen2_run(m._flag_a, m._flag_set_a, m._ahead_a, m._passed_a,
                                         m._pw_a, m._u_buf[: m._si[10]], tg, tm, m.slots,
                                         m._si, m._sf, m._pf, s1, dual, float(stops[j]),
                                         float(ends[j]))
                n = int(m._si[8])
                out[k] = (tg[:n], tm[:n])
        return out  # type: ignore[return-value]

    def _report(self, group: list[tuple[int, Reader, list[_Segment]]],
                poses: BatchPosesFn) -> BatchReads:
        """Evaluate the channel at every read of readers of one radio scene (batched, each
        read with its reader's scatterers) and build what each reports."""
        tgs, ts, rows, faces, legs, los, counts = [], [], [], [], [], [], []
        r0 = group[0][1]
        # mixed worlds: each read's tag from its own reader's tags
        own = any(r.tag_pos_m is not r0.tag_pos_m for _, r, _ in group)
        tpos: list[np.ndarray] = []
        taxis: list[np.ndarray] = []
        seg_cols: list[int] = []
        seg_n: list[int] = []
        ids: list[int] = []
        base = 0
        for i, r, segs in group:
            n_r = 0
            for c_s, vis, tg, times, _ in segs:
                los.append(vis.los_T[tg])
                if vis.row.size and r.compiled:
                    from sim.radio.kernels import csr_gather

                    rr, pair = csr_gather(*r._csr_of(vis), tg, base)
                    if rr.size:
                        rows.append(rr)
                        faces.append(vis.face[pair])
                        legs.append(vis.leg_T[pair])
                elif vis.row.size:
                    # reflection pairs of each read, gathered from its segment's visibility
                    order, first, n_of = r._csr_of(vis)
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
                seg_cols.append(c_s)
                seg_n.append(tg.size)
                if own:
                    tpos.append(r.tag_pos_m[tg])
                    taxis.append(r.tag_axis[tg])
                tgs.append(tg)
                ts.append(times)
                base += tg.size
                n_r += tg.size
            ids.append(i)
            counts.append(n_r)
        one = len(ts) == 1
        row = np.repeat(np.array(ids, np.int64), counts)
        col = np.repeat(np.array(seg_cols, np.int64), seg_n)
        tags = tgs[0] if one else np.concatenate(tgs)
        t = ts[0] if one else np.concatenate(ts)
        vis_all = Visibility(
            los[0] if one else np.concatenate(los),
            np.concatenate(rows) if rows else _NO_INT,
            np.concatenate(faces) if faces else _NO_INT,
            np.concatenate(legs) if legs else _NO_COMPLEX,
        )
        if own:
            t_pos = tpos[0] if one else np.concatenate(tpos)
            t_axis = taxis[0] if one else np.concatenate(taxis)
        else:
            t_pos, t_axis = r0.tag_pos_m[tags], r0.tag_axis[tags]
        return self._report_links([(r, n) for (_, r, _), n in zip(group, counts)], row, col,
                                  tags, t, vis_all, t_pos, t_axis, poses)

    def _report_links(self, members: list[tuple[Reader, int]], row: np.ndarray,
                      col: np.ndarray, tags: np.ndarray, t: np.ndarray, vis_all: Visibility,
                      t_pos: np.ndarray, t_axis: np.ndarray, poses: BatchPosesFn
                      ) -> BatchReads:
        """`_report`'s channel and report of its reads (N,), gathered: their batch rows,
        antenna columns, tags, times [s], open paths, tag positions and axes (N, 3), members
        the (reader, number of reads) of each row in the reads' order (rows of one channel
        group, each reader's reads consecutive and in time order)."""
        r0 = members[0][0]
        cfg = r0.cfg
        a_pos, a_R = poses(row, t, col)
        slot = np.floor(t / cfg.hop_dwell_s).astype(np.int64)
        ch_idx = self.hop_order[row, slot % self.hop_order.shape[1]]
        freq = r0.plan_hz[ch_idx]
        h, h_los, _ = r0.channel.forward(
            a_pos, a_R, t_pos, t_axis, freq, vis_all, return_paths=True,
            scatterers=self._row_scatterers(row), tag_legs=self._tag_legs(row, tags),
            couplers=self._couplers(row, tags))
        rho = None
        if any(r.record_rho for r, _ in members):
            a_los = np.abs(h_los)
            with np.errstate(divide="ignore", invalid="ignore"):
                rho = np.where(a_los > 0, np.abs(h - h_los) / a_los, np.inf)
        # Random streams are drawn for every singulated read, kept or not, for determinism:
        # each reader's from its own generators.
        draws = [r._draws(n) for r, n in members]
        z_ph, u_flip, u_loss, z_rssi = draws[0] if len(draws) == 1 else np.concatenate(
            draws, axis=1)
        if r0.compiled:  # the same values in one compiled pass
            from sim.radio.kernels import report_values

            fwd_db, rssi_db, pr = r0._report_params()
            ok, phase_q, rssi = report_values(
                np.ascontiguousarray(h), z_ph, u_flip, u_loss, z_rssi,
                self.antenna_offset_rad[row, col, ch_idx], self.tag_offset_rad[row, tags],
                np.ascontiguousarray(col, dtype=np.int64), fwd_db, rssi_db, pr,
                1 << cfg.phase_bits)
        else:
            ok, phase_q, rssi = self._report_numpy(r0, h, row, col, tags, ch_idx, z_ph,
                                                   u_flip, u_loss, z_rssi)
        if rho is not None:
            s0 = 0
            for r, n in members:
                if r.record_rho:
                    r.read_rho.append(rho[s0:s0 + n][ok[s0:s0 + n]])
                s0 += n
        if cfg.clock_offset_s or cfg.timestamp_jitter_s:
            # stamped on each reader's clock: late by the offset, jittered, never backwards
            # (every singulated read drawn, kept or not, as `Reader` alone draws them)
            t = t.copy()
            s0 = 0
            for r, n in members:
                stamp = t[s0:s0 + n] + cfg.clock_offset_s \
                    + r._rng_clock.normal(0.0, 1.0, n) * cfg.timestamp_jitter_s
                t[s0:s0 + n] = np.maximum.accumulate(np.maximum(stamp, r._last_stamp))
                r._last_stamp = float(t[s0 + n - 1])
                s0 += n
        if not ok.all():
            row, tags, col, a_pos, a_R = row[ok], tags[ok], col[ok], a_pos[ok], a_R[ok]
            t, phase_q, rssi, ch_idx, freq = t[ok], phase_q[ok], rssi[ok], ch_idx[ok], freq[ok]
        return BatchReads(row=row, tag=tags, col=col, t_s=t, phase_rad=phase_q, rssi_dbm=rssi,
                          channel=ch_idx.astype(np.int64), freq_hz=freq, a_pos=a_pos, a_R=a_R)

    def _report_numpy(self, r0: Reader, h: np.ndarray, row: np.ndarray, col: np.ndarray,
                      tags: np.ndarray, ch_idx: np.ndarray, z_ph: np.ndarray,
                      u_flip: np.ndarray, u_loss: np.ndarray, z_rssi: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(kept (N,) bool, quantised phase (N,) [rad], RSSI (N,) [dBm]) of reads with
        channel h (N,) and draws (N,) each (the reference of `sim.radio.kernels.report_values`)."""
        cfg = r0.cfg
        amp_db = 20 * np.log10(np.maximum(np.abs(h), 1e-30))
        p_tag = r0._fwd_db[col] + amp_db  # each port's power and gain
        rssi = r0._rssi_db[col] + 2 * amp_db
        ok = (p_tag >= cfg.tag.sensitivity_dbm) & (rssi >= cfg.reader_sensitivity_dbm)
        sigma: float | np.ndarray = cfg.phase_noise_std_rad
        if cfg.rx_noise_floor_dbm is not None:  # thermal phase noise of a weak echo
            snr = 10.0 ** ((rssi - cfg.rx_noise_floor_dbm) / 10.0)
            sigma = np.sqrt(cfg.phase_noise_std_rad ** 2 + 0.5 / np.maximum(snr, 1e-3))
        noise: np.ndarray = z_ph * sigma
        flips = u_flip < cfg.pi_flip_prob
        lost = u_loss < r0.faults.read_loss_prob
        rssi = rssi + z_rssi * cfg.rssi_noise_std_db
        ok &= ~lost
        phase = (
            -np.angle(h * h)
            + self.antenna_offset_rad[row, col, ch_idx]
            + self.tag_offset_rad[row, tags]
            + noise
            + np.pi * flips
        )
        levels = 1 << cfg.phase_bits
        q = np.mod(np.round(np.mod(phase, 2 * np.pi) / (2 * np.pi) * levels), levels)
        phase_q = q * (2 * np.pi / levels)
        if cfg.rssi_step_db > 0:
            rssi = np.round(rssi / cfg.rssi_step_db) * cfg.rssi_step_db
        return ok, phase_q, rssi


def _key_of(r: Reader) -> tuple[int, int, bool]:
    """The key of the schedule segment r's MAC is in (entered)."""
    assert r._seg_key is not None
    return r._seg_key


def _by_scene(r: Reader) -> int:
    return id(r.scene)


def _evaluate_fields(items: list[tuple[int, Reader, list[tuple[int, float, tuple, bool]]]],
                     poses: BatchPosesFn, group_key: Callable[[Reader], int] = _by_scene,
                     tag_legs: LegsFn | None = None, couplers: CouplersFn | None = None
                     ) -> None:
    """Open paths and powered tags of the planned segments of (reader row, reader, plan),
    into each reader's `_fields[key]`: the antenna poses at the anchors of every live
    segment in one `poses` call, then per reader its caches (`Reader._field_jobs`), then all
    the powered sets due in one batched channel evaluation per key (`ReaderBatch.
    _group_key`: by radio scene unless the batch is mixed; `tag_legs`: the batch's kept
    scatterer-to-tag legs, `ReaderBatch._tag_legs`; `couplers`: its links' coupling
    populations, `ReaderBatch._couplers`)."""
    rr: list[int] = []
    tt: list[float] = []
    cc: list[int] = []
    for i, r, plan in items:
        if r.tag_ids.shape[0] == 0:
            continue
        for col, t_s, _, dead in plan:
            if not dead:
                rr.append(i)
                tt.append(t_s)
                cc.append(col)
    pos_k = R_k = np.zeros((0, 3))
    if tt:
        pos_k, R_k = poses(np.array(rr, np.int64), np.array(tt), np.array(cc, np.int64))
    jobs: list[_PowerJob] = []
    pending: list[tuple[Reader, tuple, Visibility, Any]] = []
    k = 0
    for i, r, plan in items:
        k = r._field_jobs(i, plan, pos_k, R_k, k, jobs, pending)
    if jobs:
        for jb, p in zip(jobs, _power(jobs, group_key, tag_legs, couplers)):
            jb.job["powered"] = p
    for r, key, vis, pw in pending:
        r._fields[key] = (vis, pw["powered"] if isinstance(pw, dict) else pw)
    for jb in jobs:  # keep the arrays in the cache, not the job records
        if isinstance(jb.hit["powered"], dict):
            jb.hit["powered"] = jb.hit["powered"]["powered"]


#: `_scatterer_sets`' stacks of recent reader lists: key (the readers' channels' ids) -> (the
#: channels (kept, so that their ids stay theirs), positions (J, 3), phases (J,), each
#: reader's first row and count)
_SETS: dict[tuple[int, ...], tuple[list[Channel], np.ndarray, np.ndarray, np.ndarray,
                                   np.ndarray]] = {}


def _scatterer_sets(readers: Sequence[Reader], counts: Sequence[int]
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """The diffuse scatterers of links of readers of one scene, counts[k] consecutive links
    of readers[k] each (`sim.radio.channel.ScattererSets`), or None when every reader has
    the first one's channel (its own scatterers serve them all)."""
    key = tuple(id(r.channel) for r in readers)
    hit = _SETS.get(key)
    if hit is None:
        ch0 = readers[0].channel
        if all(r.channel is ch0 for r in readers):
            return None
        chans: list[Channel] = []
        slot: dict[int, int] = {}
        for r in readers:
            if id(r.channel) not in slot:
                slot[id(r.channel)] = len(chans)
                chans.append(r.channel)
        J = np.array([c.scatterer_pos_m.shape[0] for c in chans], np.int64)
        k = np.array([slot[id(r.channel)] for r in readers], np.int64)
        hit = (chans, np.concatenate([c.scatterer_pos_m for c in chans]).reshape(-1, 3),
               np.concatenate([c.scatterer_phase_rad for c in chans]),
               np.concatenate([[0], np.cumsum(J)[:-1]]).astype(np.int64)[k], J[k])
        if len(_SETS) >= 8:
            _SETS.pop(next(iter(_SETS)))
        _SETS[key] = hit
    n = np.asarray(counts, np.int64)
    return hit[1], hit[2], np.repeat(hit[3], n), np.repeat(hit[4], n)


def _power(jobs: list[_PowerJob], key: Callable[[Reader], int] = _by_scene,
           tag_legs: LegsFn | None = None, couplers: CouplersFn | None = None
           ) -> list[np.ndarray]:
    """Powered masks (n_tags,) from the coherent forward power, one per job (a reader, an
    antenna position (3,), R_world_antenna (3, 3), a time [s], the paths and candidate tags
    of its cache entry, the antenna column whose port's power and gain apply), the jobs of
    readers of one radio scene in one evaluation (each with its reader's scatterers, and
    `tag_legs` the batch's kept legs of its jobs' (row, tag), `couplers` their coupling
    populations; None: the first job's channel's, which must then serve every job of a
    group)."""
    out = [np.zeros(jb.reader.tag_ids.shape[0], dtype=bool) for jb in jobs]
    groups: dict[int, list[int]] = {}
    for j, jb in enumerate(jobs):
        if jb.hit["cand"].size:
            groups.setdefault(key(jb.reader), []).append(j)
    for live in groups.values():
        js = [jobs[j] for j in live]
        cands = [jb.hit["cand"] for jb in js]
        K = np.array([c.size for c in cands])
        rep = np.repeat(np.arange(len(js)), K)  # each link's job
        los, rows, faces, legs, tpos, taxis = [], [], [], [], [], []
        base = 0
        for jb, cand in zip(js, cands):
            r, vis = jb.reader, jb.hit["vis"]
            los.append(vis.los_T[cand])
            if vis.row.size:
                local = np.full(r.tag_ids.shape[0], -1)
                local[cand] = np.arange(cand.size)
                rows.append(local[vis.row] + base)
                faces.append(vis.face)
                legs.append(vis.leg_T)
            tpos.append(r.tag_pos_m[cand])
            taxis.append(r.tag_axis[cand])
            base += cand.size
        vis_all = Visibility(
            np.concatenate(los),
            np.concatenate(rows) if rows else np.zeros(0, int),
            np.concatenate(faces) if faces else np.zeros(0, int),
            np.concatenate(legs) if legs else np.zeros(0, complex),
        )
        # per job: antenna pose, frequency, port power and gain, tag sensitivity
        freq = np.array([float(jb.reader.plan_hz[jb.reader._channel_at(jb.t_s)]) for jb in js])
        const = np.array([jb.reader._fwd_db[jb.col] for jb in js])
        sens = np.array([jb.reader.cfg.tag.sensitivity_dbm for jb in js])
        rows_rep = np.array([jb.row for jb in js], np.int64)[rep]
        tags_rep = np.concatenate(cands)
        h = js[0].reader.channel.forward(
            np.array([jb.a_pos for jb in js])[rep], np.array([jb.a_R for jb in js])[rep],
            np.concatenate(tpos), np.concatenate(taxis), freq[rep], vis_all,
            scatterers=_scatterer_sets([jb.reader for jb in js], K.tolist()),
            tag_legs=None if tag_legs is None else tag_legs(rows_rep, tags_rep),
            couplers=None if couplers is None else couplers(rows_rep, tags_rep),
        )
        p_tag = const[rep] + 20 * np.log10(np.maximum(np.abs(h), 1e-30))
        ok = p_tag >= sens[rep]
        start = 0
        for j, cand in zip(live, cands):
            out[j][cand] = ok[start : start + cand.size]
            start += cand.size
    return out
