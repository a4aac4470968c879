"""EPC Gen2 inventory MAC: link timing from the spec's formulas and the Q-algorithm.

The MAC decides *when* each tag is singulated; the channel decides what is reported.
Time advances slot by slot (a scalar walk over slots), with the tags of a round handled as
arrays: at each Query / QueryAdjust every participating tag draws its slot counter, and the
number of replies per slot (0, 1, ≥2) follows from a bincount.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scenarios.reader import Gen2Config

DELIMITER_S = 12.5e-6
QUERY_BITS = 22
QUERY_REP_BITS = 4
QUERY_ADJUST_BITS = 9
ACK_BITS = 18
RN16_BITS = 16


@dataclass(frozen=True)
class LinkTiming:
    """Durations of Gen2 commands, replies and slots [s]."""

    query_s: float
    query_rep_s: float
    query_adjust_s: float
    ack_s: float
    t1_s: float
    t2_s: float
    t3_s: float
    rn16_s: float
    epc_s: float

    def slot_s(self, command_s: float, kind: int) -> float:
        """Slot duration after a `command_s` command; kind 0 empty, 1 single, 2 collided."""
        if kind == 0:
            return command_s + self.t1_s + self.t3_s
        if kind == 2:
            return command_s + self.t1_s + self.rn16_s + self.t2_s
        return (
            command_s
            + self.t1_s
            + self.rn16_s
            + self.t2_s
            + self.ack_s
            + self.t1_s
            + self.epc_s
            + self.t2_s
        )


def link_timing(cfg: Gen2Config) -> LinkTiming:
    """Gen2 timing: reader symbols from Tari/RTcal/TRcal, tag symbols M/BLF, T1 from RTcal/Tpri."""
    tari = cfg.tari_s
    data1 = cfg.data1_tari * tari
    bit_r = 0.5 * (tari + data1)  # mean reader bit (equiprobable 0/1)
    rtcal, trcal = cfg.rtcal_s, cfg.trcal_s
    frame_sync = DELIMITER_S + tari + rtcal
    preamble = frame_sync + trcal
    tpri = 1.0 / cfg.blf_hz
    t_sym = cfg.miller_m * tpri
    pre_syms = (16 if cfg.pilot_tone else 4) + 6  # Miller: pilot (or 4 zeros) + 010111
    if cfg.miller_m == 1:
        pre_syms = (12 if cfg.pilot_tone else 0) + 6  # FM0 preamble 1010v1 (+ 12-zero pilot)
    reply = lambda bits: (pre_syms + bits + 1) * t_sym  # noqa: E731  (+1: end-of-signaling)
    epc_bits = 16 + cfg.epc_bits + 16  # PC + EPC + CRC-16
    return LinkTiming(
        query_s=preamble + QUERY_BITS * bit_r,
        query_rep_s=frame_sync + QUERY_REP_BITS * bit_r,
        query_adjust_s=frame_sync + QUERY_ADJUST_BITS * bit_r,
        ack_s=frame_sync + ACK_BITS * bit_r,
        t1_s=max(rtcal, 10.0 * tpri),
        t2_s=cfg.t2_tpri * tpri,
        t3_s=cfg.t3_tpri * tpri,
        rn16_s=reply(RN16_BITS),
        epc_s=reply(epc_bits),
    )


class Gen2Inventory:
    """Resumable Gen2 inventory state machine over `n_tags` tags (one reader, one session).

    State: MAC clock `t_s`, Qfp, the current (sub)round (participants, their slot counters,
    which of them are done), the session's inventoried flags (False = A, True = B) and when
    each flag was set.
    """

    def __init__(self, n_tags: int, cfg: Gen2Config, rng: np.random.Generator, t0_s: float = 0.0):
        self.cfg = cfg
        self.timing = link_timing(cfg)
        self.rng = rng
        self.n_tags = n_tags
        self.t_s = t0_s
        self.qfp = float(cfg.q_initial)
        self.flag_b = np.zeros(n_tags, dtype=bool)
        self.flag_set_s = np.full(n_tags, -np.inf)
        self.target_b = False
        self._part = np.zeros(0, dtype=np.int64)  # participating tag indices
        self._counter = np.zeros(0, dtype=np.int64)  # slot each participant replies in
        self._done = np.zeros(0, dtype=bool)  # singulated in this (sub)round
        self._slot = 0
        self._n_slots = 0
        self._q_round = 0
        self._command_s = 0.0
        self._replies = 0
        self._counts: list[int] = []
        self._buf = np.zeros(0)
        self._buf_pos = 0
        self.slots = np.zeros(3, dtype=np.int64)  # counts of empty, single, collided slots
        self._powered = np.zeros(n_tags, dtype=bool)

    @property
    def q(self) -> int:
        """Current Q = round(Qfp)."""
        return int(np.floor(self.qfp + 0.5))

    def end_round(self) -> None:
        """Abort the current round (e.g. antenna switch): the next slot starts with a Query."""
        self._part = self._part[:0]
        self._counter = self._counter[:0]
        self._done = self._done[:0]
        self._slot = self._n_slots = 0

    def set_powered(self, powered: np.ndarray) -> None:
        """Tags powered from now on; unpowered tags leave the round (S0 flags reset to A)."""
        powered = np.asarray(powered, dtype=bool)
        if self.cfg.session == "S0":
            self.flag_b &= powered
        if self._part.size:
            keep = powered[self._part] & ~self._done
            self._part, self._counter = self._part[keep], self._counter[keep]
            self._done = self._done[keep]
            self._index_slots()
        self._powered = powered

    def _draw_slots(self, m: int, n_slots: int) -> np.ndarray:
        """m independent uniform slot counters in [0, n_slots), from a buffered uniform stream."""
        if self._buf_pos + m > self._buf.size:
            self._buf = np.concatenate([self._buf[self._buf_pos :], self.rng.random(max(4096, m))])
            self._buf_pos = 0
        u = self._buf[self._buf_pos : self._buf_pos + m]
        self._buf_pos += m
        return (u * n_slots).astype(np.int64)

    def _index_slots(self) -> None:
        self._counts = np.bincount(self._counter, minlength=self._n_slots).tolist()

    def _start_round(self, adjust: bool) -> None:
        if not adjust:
            if self.cfg.session == "S1":
                expired = self.t_s - self.flag_set_s >= self.cfg.s1_persistence_s
                self.flag_b &= ~expired
            self._part = np.nonzero(self._powered & (self.flag_b == self.target_b))[0]
            self._command_s = self.timing.query_s
            self._replies = 0
        else:
            self._part = self._part[~self._done]
            self._command_s = self.timing.query_adjust_s
        self._q_round = self.q
        self._n_slots = 1 << self._q_round
        self._counter = self._draw_slots(self._part.size, self._n_slots)
        self._done = np.zeros(self._part.size, dtype=bool)
        self._slot = 0
        self._index_slots()

    def _finish_round(self) -> None:
        # Dual target: switch A <-> B once a round drew no reply (that state is exhausted).
        if self.cfg.target == "AB" and self._replies == 0:
            self.target_b = not self.target_b
        self._replies = 0
        self.end_round()

    def run(self, start_before_s: float, end_by_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Run slots that start before `start_before_s` and end by `end_by_s`.

        Returns (tag indices (R,) int64, read times (R,) [s], end of the EPC reply).
        """
        tags: list[int] = []
        times: list[float] = []
        if not self._powered.any():
            self.end_round()
            self.t_s = max(self.t_s, start_before_s)
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        tm = self.timing
        c = self.cfg.q_c
        rep = tm.query_rep_s
        base_empty = tm.t1_s + tm.t3_s
        base_coll = tm.t1_s + tm.rn16_s + tm.t2_s
        base_single = base_coll + tm.ack_s + tm.t1_s + tm.epc_s + tm.t2_s
        flag_b, flag_set = self.flag_b, self.flag_set_s
        n_empty = n_single = n_coll = 0
        t, qfp = self.t_s, self.qfp
        slot, n_slots, counts, command = self._slot, self._n_slots, self._counts, self._command_s
        while t < start_before_s:
            if slot >= n_slots:
                self.t_s, self.qfp = t, qfp
                self._start_round(adjust=False)
                slot, n_slots, counts, command = (
                    self._slot,
                    self._n_slots,
                    self._counts,
                    self._command_s,
                )
            n = counts[slot]
            if n == 0:
                t_next = t + command + base_empty
                if t_next > end_by_s:
                    break
                n_empty += 1
                qfp = qfp - c if qfp > c else 0.0
            elif n == 1:
                t_next = t + command + base_single
                if t_next > end_by_s:
                    break
                n_single += 1
                j = int(np.flatnonzero(self._counter == slot)[0])
                k = int(self._part[j])
                tags.append(k)
                times.append(t_next)
                flag_b[k] = not flag_b[k]
                flag_set[k] = t_next
                self._done[j] = True
                self._replies += 1
            else:
                t_next = t + command + base_coll
                if t_next > end_by_s:
                    break
                n_coll += 1
                qfp = qfp + c if qfp < 15.0 - c else 15.0
                self._replies += 1
            t = t_next
            command = rep
            slot += 1
            if int(qfp + 0.5) != self._q_round and slot < n_slots:
                # QueryAdjust: every unread participant (incl. collided) redraws.
                self.t_s, self.qfp, self._slot = t, qfp, slot
                self._start_round(adjust=True)
                slot, n_slots, counts, command = (
                    self._slot,
                    self._n_slots,
                    self._counts,
                    self._command_s,
                )
            elif slot >= n_slots:
                self.t_s, self.qfp = t, qfp
                self._finish_round()
                slot, n_slots, counts = 0, 0, self._counts
        self.t_s, self.qfp, self._slot, self._command_s = t, qfp, slot, command
        self.slots += (n_empty, n_single, n_coll)
        return np.asarray(tags, dtype=np.int64), np.asarray(times, dtype=float)
