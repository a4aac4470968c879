"""EPC Gen2 inventory MAC: link timing from the spec's formulas and the Q-algorithm.

The MAC decides *when* each tag is singulated; the channel decides what is reported.
Time advances slot by slot (a scalar walk over slots). At each Query / QueryAdjust every
participating tag draws a slot counter uniform in [0, 2^Q); instead of drawing all counters
up front, the walk draws, slot by slot, how many of the tags still ahead reply in this slot
(`slot_replies`: binomial, the exact law of iid uniform counters) and, for a single reply
or a collision, which of them (uniformly). A (sub)round then costs O(1) however many tags
take part, and only the slots actually walked cost anything: under the Q-algorithm a
(sub)round lasts a handful of slots before the next QueryAdjust.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from relock.backend import use_numba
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
    t4_s: float
    rn16_s: float
    epc_s: float

    def gaps_s(self) -> tuple[float, float, float]:
        """What a slot takes besides its opening command [s]: (empty, single, collided).

        Empty: T1 + T3; collided: T1 + RN16 + T2; single: that, then ACK, T1 + EPC + T2. Every
        wait between two reader commands is at least T4.
        """
        t4 = self.t4_s
        empty = max(self.t1_s + self.t3_s, t4)
        coll = max(self.t1_s + self.rn16_s + self.t2_s, t4)
        single = coll + self.ack_s + max(self.t1_s + self.epc_s + self.t2_s, t4)
        return empty, single, coll

    def slot_s(self, command_s: float, kind: int) -> float:
        """Slot duration after a `command_s` command; kind 0 empty, 1 single, 2 collided."""
        empty, single, coll = self.gaps_s()
        return command_s + (empty, single, coll)[kind]


def slot_replies(r: int, n_left: int, u: float) -> int:
    """Replies in the current slot when r tags still have their counters ahead, uniform over
    the n_left slots from this one on: Binomial(r, 1/n_left), by inversion of the uniform u.
    """
    if r == 0:
        return 0
    if n_left <= 1:
        return r
    p = 1.0 / n_left
    q = 1.0 - p
    pk = q**r
    cum = pk
    if u < cum:
        return 0
    ratio = p / q
    k = 0
    while k < r:
        pk *= (r - k) / (k + 1) * ratio
        k += 1
        cum += pk
        if u < cum:
            return k
    return r


def link_timing(cfg: Gen2Config) -> LinkTiming:
    """Gen2 timing: reader symbols from Tari/RTcal/TRcal, tag symbols M/BLF, T1 from RTcal/Tpri,
    T4 (the least time between two reader commands) = 2 RTcal."""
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
        t4_s=2.0 * rtcal,
        rn16_s=reply(RN16_BITS),
        epc_s=reply(epc_bits),
    )


class Gen2Inventory:
    """Resumable Gen2 inventory state machine over `n_tags` tags (one reader, one session).

    State: MAC clock `t_s`, Qfp, the current (sub)round (the participants whose slot is
    still ahead, those that collided, the slot), the session's inventoried flags (False = A,
    True = B), when each flag was set, which tags are powered and since when each unpowered
    one has been. Randomness: one uniform stream (buffered) from `rng`, one draw per walked
    slot with tags ahead plus one per replying tag.

    Flags by session (`cfg.session`): S0 falls back to A when the tag loses power; S1
    `s1_persistence_s` after it was set, powered or not (applied at each Query); S2 and S3
    hold while powered and fall back when the tag is powered again after more than
    `s23_persistence_s` without power (applied by `set_powered`).

    `backend` ("auto", "numpy" = this Python walk, "numba"): the compiled walk
    (`sim.radio.kernels.gen2_run`) keeps the same state in arrays and gives the same reads
    from the same stream (its uniforms are drawn in the same blocks of 4096, a block ahead).
    It covers every setting of the Python walk: all four sessions (S2/S3 fall back in
    `set_powered`, shared by both walks), single and dual target, dynamic and fixed Q, T4.
    The scalar state (clock, Qfp, round) lives in two small arrays (`_si`, `_sf`, the
    compiled walk's) in both walks. `attach` moves a compiled inventory's arrays into a row
    of a `MacRows`, whose rows `sim.radio.kernels.gen2_run_rows` walks in one call.
    """

    # the scalar state, stored in _si / _sf (gen2_run's layout; see `_state_arrays`)
    t_s = property(lambda self: float(self._sf[0]),
                   lambda self, v: self._sf.__setitem__(0, v), doc="the MAC clock [s]")
    qfp = property(lambda self: float(self._sf[1]),
                   lambda self, v: self._sf.__setitem__(1, v), doc="the Q-algorithm's Qfp")
    _command_s = property(lambda self: float(self._sf[2]),
                          lambda self, v: self._sf.__setitem__(2, v))
    _query_s = property(lambda self: float(self._sf[3]),
                        lambda self, v: self._sf.__setitem__(3, v))
    _slot = property(lambda self: int(self._si[0]), lambda self, v: self._si.__setitem__(0, v))
    _n_slots = property(lambda self: int(self._si[1]),
                        lambda self, v: self._si.__setitem__(1, v))
    _q_round = property(lambda self: int(self._si[2]),
                        lambda self, v: self._si.__setitem__(2, v))
    _replies = property(lambda self: int(self._si[6]),
                        lambda self, v: self._si.__setitem__(6, v))
    target_b = property(lambda self: bool(self._si[7]),
                        lambda self, v: self._si.__setitem__(7, int(v)),
                        doc="dual target: the round inventories B flags")

    def __init__(self, n_tags: int, cfg: Gen2Config, rng: np.random.Generator, t0_s: float = 0.0,
                 backend: str = "auto"):
        self.cfg = cfg
        self.timing = link_timing(cfg)
        self.rng = rng
        self.n_tags = n_tags
        #: [slot, n_slots, q_round, n_ahead, n_passed, ui, replies, target_b, n_out,
        #: n_powered, n_uniforms] (`sim.radio.kernels.gen2_run`'s first nine)
        self._si = np.zeros(11, dtype=np.int64)
        self._sf = np.zeros(4)  # [t, qfp, command, query_time]
        self.t_s = t0_s
        self.qfp = float(cfg.q_initial)
        self._flag: list[bool] = [False] * n_tags  # inventoried flag per tag (True = B)
        self._flag_set: list[float] = [-np.inf] * n_tags  # when each flag was last set [s]
        self._query_s = -np.inf  # time of the last Query (S1 expiry applied up to it)
        self._ahead: list[int] = []  # unread participants whose slot is still ahead
        self._passed: list[int] = []  # unread participants whose slot collided
        self._u: list[float] = []  # buffered uniforms
        self._ui = 0
        self.slots = np.zeros(3, dtype=np.int64)  # counts of empty, single, collided slots
        self._pw_idx: list[int] = []  # powered tag indices, ascending
        self._powered = np.zeros(n_tags, dtype=bool)  # (n_tags,) powered now
        self._off_s = np.full(n_tags, -np.inf)  # (n_tags,) when each tag last lost power [s]
        self.compiled = use_numba(backend)
        self._stop_round = False
        #: (MacRows, row) while attached (compiled walk)
        self.rows: tuple[MacRows, int] | None = None
        if self.compiled:  # the same state as arrays (lists above unused)
            self._flag_a = np.zeros(n_tags, dtype=bool)
            self._flag_set_a = np.full(n_tags, -np.inf)
            self._ahead_a = np.zeros(n_tags, dtype=np.int64)
            self._passed_a = np.zeros(n_tags, dtype=np.int64)
            #: powered tags ascending: the first _si[9]; uniforms: the first _si[10]
            self._pw_buf = np.zeros(n_tags, dtype=np.int64)
            self._u_buf = np.zeros(uniform_capacity(n_tags))
            lt = self.timing
            base_empty, base_single, base_coll = lt.gaps_s()
            c = cfg.q_c if cfg.q_strategy == "dynamic" else 0.0  # fixed: Qfp stays put
            self._pf = np.array([c, lt.query_rep_s, base_empty, base_coll, base_single,
                                 lt.query_s, lt.query_adjust_s, cfg.s1_persistence_s, 0.0])
            self._out = (np.empty(0, dtype=np.int64), np.empty(0))  # gen2_run's output

    @property
    def stop_at_round_end(self) -> bool:
        """Does `run` return at the end of each complete round (the next slot a Query)?

        Set by a reader that switches port at round ends. Then a run with no tag powered
        walks a round of empty slots too (otherwise it skips to `start_before_s`)."""
        return self._stop_round

    @stop_at_round_end.setter
    def stop_at_round_end(self, on: bool) -> None:
        self._stop_round = bool(on)
        if self.compiled:
            self._pf[8] = 1.0 if on else 0.0

    @property
    def n_powered(self) -> int:
        """Number of tags powered now."""
        return int(self._si[9]) if self.compiled else len(self._pw_idx)

    def carrier_off(self) -> None:
        """The carrier is off for a moment (e.g. an antenna port switch): every S0 flag falls
        back to A (S1-S3 flags outlast so short a gap); the round is aborted. The powered
        tags stay as they were set (the caller sets the next ones)."""
        self.end_round()
        if self.cfg.session == "S0":
            if self.compiled:
                self._flag_a[:] = False
            else:
                self._flag = [False] * self.n_tags

    def round_over(self) -> bool:
        """Is the round over (the next slot starts with a Query)?"""
        return self._n_slots == 0

    def _state_arrays(self) -> tuple[np.ndarray, ...]:
        """The compiled walk's state arrays, in `MacRows`' order."""
        return (self._flag_a, self._flag_set_a, self._ahead_a, self._passed_a, self._pw_buf,
                self._u_buf, self.slots, self._si, self._sf)

    def _set_state_arrays(self, arrays: tuple[np.ndarray, ...]) -> None:
        (self._flag_a, self._flag_set_a, self._ahead_a, self._passed_a, self._pw_buf,
         self._u_buf, self.slots, self._si, self._sf) = arrays

    def attach(self, rows: MacRows, row: int) -> None:
        """Move this compiled inventory's state into row `row` of `rows` (its arrays become
        views of that row; the row's previous inventory gets its own copies back)."""
        if not self.compiled:
            raise ValueError("Gen2Inventory.attach: only the compiled walk has array state")
        self.detach()
        old = rows.owner[row]
        if old is not None:
            old.detach()
        views = rows.views(row, self.n_tags)
        for v, a in zip(views, self._state_arrays()):
            v[...] = a
        self._set_state_arrays(views)
        rows.owner[row] = self
        self.rows = (rows, row)

    def detach(self) -> None:
        """Own copies of the state again (no longer a row of a `MacRows`)."""
        if self.rows is None:
            return
        rows, row = self.rows
        self._set_state_arrays(tuple(a.copy() for a in self._state_arrays()))
        rows.owner[row] = None
        self.rows = None

    @property
    def _pw_a(self) -> np.ndarray:
        """(P,) the powered tags, ascending (compiled walk)."""
        return self._pw_buf[: self._si[9]]

    def _refill_compiled(self) -> None:
        """The next block of the uniform stream after the unused ones (as `_refill`)."""
        si, buf = self._si, self._u_buf
        ui, nu = int(si[5]), int(si[10])
        rest = nu - ui
        buf[:rest] = buf[ui:nu].copy()
        buf[rest:rest + 4096] = self.rng.random(4096)
        si[5], si[10] = 0, rest + 4096

    @property
    def q(self) -> int:
        """Current Q = round(Qfp)."""
        return int(np.floor(self.qfp + 0.5))

    @property
    def flag_b(self) -> np.ndarray:
        """(n_tags,) bool inventoried flags (True = B), S1 expiry applied at the last Query."""
        f = np.array(self._flag_a if self.compiled else self._flag, dtype=bool).reshape(-1)
        if self.cfg.session == "S1":
            with np.errstate(invalid="ignore"):  # -inf - -inf: no Query yet, flag never set
                f &= self._query_s - self.flag_set_s < self.cfg.s1_persistence_s
        return f

    @property
    def flag_set_s(self) -> np.ndarray:
        """(n_tags,) time each tag's flag was last set by a read [s] (-inf: never)."""
        return np.array(self._flag_set_a if self.compiled else self._flag_set,
                        dtype=float).reshape(-1)

    def end_round(self) -> None:
        """Abort the current round (e.g. antenna switch): the next slot starts with a Query."""
        if self.compiled:
            self._si[3] = self._si[4] = 0
        self._ahead, self._passed = [], []
        self._slot = self._n_slots = 0

    def set_powered(self, powered: np.ndarray) -> None:
        """Tags powered from now on (the clock `t_s`); unpowered tags leave the round.

        S0 flags of unpowered tags fall back to A; S2/S3 flags of tags powered again after
        more than `s23_persistence_s` without power fall back to A.
        """
        powered = np.asarray(powered, dtype=bool).reshape(-1)
        session = self.cfg.session
        if session in ("S2", "S3"):
            was = self._powered
            self._off_s[was & ~powered] = self.t_s
            back = np.flatnonzero(~was & powered)
            if back.size:
                gone = back[self.t_s - self._off_s[back] > self.cfg.s23_persistence_s]
                if self.compiled:
                    self._flag_a[gone] = False
                else:
                    flag = self._flag
                    for k in gone.tolist():
                        flag[k] = False
        self._powered = powered.copy()
        if self.compiled:
            if session == "S0" and not powered.all():
                self._flag_a &= powered
            for arr, i in ((self._ahead_a, 3), (self._passed_a, 4)):
                n = int(self._si[i])
                if n:  # keep the powered ones, in order
                    kept = arr[:n][powered[arr[:n]]]
                    arr[: kept.size] = kept
                    self._si[i] = kept.size
            idx = np.flatnonzero(powered)
            self._pw_buf[: idx.size] = idx
            self._si[9] = idx.size
            return
        if session == "S0" and not powered.all():
            self._flag = (np.asarray(self._flag, dtype=bool) & powered).tolist()
        if self._ahead or self._passed:
            pw = powered.tolist()
            self._ahead = [k for k in self._ahead if pw[k]]
            self._passed = [k for k in self._passed if pw[k]]
        self._pw_idx = np.flatnonzero(powered).tolist()

    def _refill(self) -> list[float]:
        self._u = self.rng.random(4096).tolist()
        self._ui = 0
        return self._u

    def _start_round(self, adjust: bool) -> None:
        if not adjust:
            flag, tb = self._flag, self.target_b
            if self.cfg.session == "S1":
                t, fs, pers = self.t_s, self._flag_set, self.cfg.s1_persistence_s
                for k in self._pw_idx:
                    if flag[k] and t - fs[k] >= pers:
                        flag[k] = False
                self._query_s = t
            self._ahead = [k for k in self._pw_idx if flag[k] == tb]
            self._passed = []
            self._command_s = self.timing.query_s
            self._replies = 0
        else:
            # QueryAdjust: every unread participant (incl. collided) redraws.
            self._ahead.extend(self._passed)
            self._passed = []
            self._command_s = self.timing.query_adjust_s
        self._q_round = self.q
        self._n_slots = 1 << self._q_round
        self._slot = 0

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
        if self.compiled:
            return self._run_compiled(start_before_s, end_by_s)
        if not self._pw_idx and not self._stop_round:
            self.end_round()
            self.t_s = max(self.t_s, start_before_s)
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        tags: list[int] = []
        times: list[float] = []
        tm = self.timing
        c = self.cfg.q_c if self.cfg.q_strategy == "dynamic" else 0.0  # fixed: Qfp stays put
        rep = tm.query_rep_s
        base_empty, base_single, base_coll = tm.gaps_s()
        flag, flag_set = self._flag, self._flag_set
        n_empty = n_single = n_coll = 0
        t, qfp = self.t_s, self.qfp
        slot, n_slots, command, q_round = self._slot, self._n_slots, self._command_s, self._q_round
        ahead, passed = self._ahead, self._passed
        u, ui = self._u, self._ui
        nu = len(u)
        while t < start_before_s:
            if slot >= n_slots:
                self.t_s, self.qfp = t, qfp
                self._start_round(adjust=False)
                slot, n_slots, command, q_round = 0, self._n_slots, self._command_s, self._q_round
                ahead, passed = self._ahead, self._passed
            r = len(ahead)
            if r:
                if ui >= nu:
                    u, ui = self._refill(), 0
                    nu = len(u)
                uu = u[ui]
                ui += 1
                n_left = n_slots - slot
                if n_left <= 1:
                    n = r
                elif uu < (1.0 - 1.0 / n_left) ** r:  # slot_replies' first test: no reply
                    n = 0
                else:
                    n = slot_replies(r, n_left, uu)
            else:
                n = 0
            if n == 0:
                t_next = t + command + base_empty
                if t_next > end_by_s:
                    ui -= r > 0  # the slot is not walked: give its draw back
                    break
                n_empty += 1
                qfp = qfp - c if qfp > c else 0.0
            else:
                t_next = t + command + (base_single if n == 1 else base_coll)
                if t_next > end_by_s:
                    ui -= 1
                    break
                # Which of the tags ahead reply: n uniform picks without replacement.
                picked = []
                for _ in range(n):
                    if ui >= nu:
                        u, ui = self._refill(), 0
                        nu = len(u)
                    i = int(u[ui] * r)  # r = len(ahead)
                    ui += 1
                    picked.append(ahead[i])
                    ahead[i] = ahead[-1]
                    ahead.pop()
                    r -= 1
                self._replies += 1
                if n == 1:
                    n_single += 1
                    k = picked[0]
                    tags.append(k)
                    times.append(t_next)
                    flag[k] = not flag[k]
                    flag_set[k] = t_next
                else:
                    n_coll += 1
                    passed.extend(picked)
                    qfp = qfp + c if qfp < 15.0 - c else 15.0
            t = t_next
            command = rep
            slot += 1
            if int(qfp + 0.5) != q_round and slot < n_slots:
                self.t_s, self.qfp, self._slot = t, qfp, slot
                self._start_round(adjust=True)
                slot, n_slots, command, q_round = 0, self._n_slots, self._command_s, self._q_round
                ahead, passed = self._ahead, self._passed
            elif slot >= n_slots:
                self.t_s, self.qfp = t, qfp
                self._finish_round()
                slot, n_slots = 0, 0
                ahead, passed = self._ahead, self._passed
                if self._stop_round:
                    break
        self._u, self._ui = u, ui
        self.t_s, self.qfp, self._slot, self._command_s = t, qfp, slot, command
        self.slots += (n_empty, n_single, n_coll)
        return np.asarray(tags, dtype=np.int64), np.asarray(times, dtype=float)

    def _run_compiled(self, start_before_s: float, end_by_s: float
                      ) -> tuple[np.ndarray, np.ndarray]:
        """`run` by `sim.radio.kernels.gen2_run` on the array state."""
        from sim.radio.kernels import NEED_UNIFORMS, gen2_run

        if not self._pw_a.size and not self._stop_round:
            self.end_round()
            self.t_s = max(self.t_s, start_before_s)
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        si = self._si
        si[8] = 0
        cap = 64 + int(max(start_before_s - self.t_s, 0.0) * 2000.0)
        tags, times = self._out
        if tags.size < cap:  # output buffers kept between calls (the reads are copied out)
            tags, times = self._out = (np.empty(cap, dtype=np.int64), np.empty(cap))
        s1, dual = self.cfg.session == "S1", self.cfg.target == "AB"
        while True:
            status = gen2_run(self._flag_a, self._flag_set_a, self._ahead_a, self._passed_a,
                              self._pw_a, self._u_buf[: si[10]], tags, times, self.slots, si,
                              self._sf, self._pf, s1, dual, float(start_before_s),
                              float(end_by_s))
            if status == 0:
                break
            if status == NEED_UNIFORMS:  # the next block of the stream, as `_refill` draws it
                self._refill_compiled()
            else:
                tags = np.concatenate([tags, np.empty(tags.size, dtype=np.int64)])
                times = np.concatenate([times, np.empty(times.size)])
                self._out = (tags, times)
        n = int(si[8])
        return tags[:n].copy(), times[:n].copy()


def uniform_capacity(n_tags: int) -> int:
    """Room of a compiled inventory's uniform buffer: a block of 4096 after the unused
    ones, fewer than a slot may draw (n_tags + 1)."""
    return 4096 + n_tags + 64


class MacRows:
    """The state arrays of B compiled inventories of up to n_tags tags each, row by row, so
    that `sim.radio.kernels.gen2_run_rows` walks any of them in one call
    (`Gen2Inventory.attach` puts an inventory in a row, as views of the row's first
    `Gen2Inventory.n_tags` entries: inventories of different tag counts share one stack;
    the walk touches only a row's powered tags). `owner[row]` is the inventory there, or
    None."""

    def __init__(self, B: int, n_tags: int) -> None:
        T = n_tags
        #: the most tags an inventory of a row may have
        self.n_tags = T
        self.flag = np.zeros((B, T), dtype=bool)
        self.flag_set = np.full((B, T), -np.inf)
        self.ahead = np.zeros((B, T), dtype=np.int64)
        self.passed = np.zeros((B, T), dtype=np.int64)
        self.pw = np.zeros((B, T), dtype=np.int64)
        self.u = np.zeros((B, uniform_capacity(T)))
        self.slots = np.zeros((B, 3), dtype=np.int64)
        self.si = np.zeros((B, 11), dtype=np.int64)
        self.sf = np.zeros((B, 4))
        self.owner: list[Gen2Inventory | None] = [None] * B

    def views(self, row: int, n_tags: int | None = None) -> tuple[np.ndarray, ...]:
        """Row `row` of every array (`Gen2Inventory._state_arrays`' order), for an inventory
        of `n_tags` tags (default: the stack's)."""
        T = self.n_tags if n_tags is None else n_tags
        if T > self.n_tags:
            raise ValueError(f"MacRows: an inventory of {T} tags in rows of {self.n_tags}")
        U = uniform_capacity(T)
        return (self.flag[row, :T], self.flag_set[row, :T], self.ahead[row, :T],
                self.passed[row, :T], self.pw[row, :T], self.u[row, :U], self.slots[row],
                self.si[row], self.sf[row])
