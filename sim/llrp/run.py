"""The scenario's robot and simulated reader behind the LLRP server.

`ScenarioReader(scenario)` is built once per server and shared, read only, by every
connection: the MuJoCo world, the robot's ground-truth route (driven without lidar), the
reader's defaults and the tables it advertises (antennas, transmit powers, RF modes,
frequencies, EPCs). `RouteRun` is one connection's copy of the run: the simulated reader
(`sim.radio.reader.Reader`) it drives along the route, its clock, and the files it streams (robot
poses in TUM, the reads it reported).

The reads are those of `sim.testbed.simulate` for the same scenario and seed: the same
world, route and reader generator, the reader advanced in chunks (which does not change its
reads). What LLRP adds is its quantisation: timestamps in µs, phase in 1/4096 turn
(`ImpinjRFPhaseAngle`, exact for the reader's 12-bit phase), RSSI in 1/100 dBm, Doppler in
1/16 Hz. The poses file holds, for every reported read, the robot base pose at the read's
exact time under the read's µs timestamp, so `python -m relock import` finds the very pose
the reader used.
"""

from __future__ import annotations

import json
import math
import os
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np
from pydantic import ValidationError

import scenarios
from relock.primitives import C0_M_S
from scenarios.reader import Gen2Config, ReaderConfig
from scenarios.schema import Scenario
from sim import seeding
from sim.llrp.codec import VENDOR_IMPINJ, Status
from sim.llrp.spec import InventorySettings, SpecError
from sim.motion import simulate_motion
from sim.radio.host import run_faults
from sim.radio.reader import Reader
from sim.testbed import antenna_pose_fn
from sim.world import build

#: First four bytes of the EPC-96 given to a tag whose id is not already 24 hex digits
#: ("RLCK"), followed by the tag's index in the world (8 bytes, big-endian).
EPC_PREFIX = b"RLCK"
#: Transmit power table: from this power [dBm] up to the scenario's, in these steps [dB].
POWER_MIN_DBM = 10.0
POWER_STEP_DB = 0.25
#: Doppler: central difference of the antenna track over ± this time [s].
DOPPLER_DT_S = 1e-3
#: LLRP phase unit: ImpinjRFPhaseAngle counts 1/4096 of a turn.
PHASE_LEVELS = 4096


class RunError(RuntimeError):
    """The scenario cannot be served (bad scenario, unwritable output)."""


@dataclass(frozen=True)
class RFMode:
    """A Gen2 link the reader offers (one UHFC1G2RFModeTableEntry)."""

    mode_id: int
    miller_m: int  # 1 = FM0
    blf_hz: float
    tari_s: float
    divide_ratio: str  # "8" or "64/3"
    data1_tari: float

    @property
    def bdr_bps(self) -> int:
        """Backscatter data rate [bit/s] = BLF / M."""
        return int(round(self.blf_hz / self.miller_m))

    @property
    def tari_ns(self) -> int:
        return int(round(self.tari_s * 1e9))


#: The links offered besides the scenario's own (mode 0): (Miller M, BLF [Hz], Tari [s]).
EXTRA_MODES = ((1, 640e3, 6.25e-6), (2, 320e3, 12.5e-6), (4, 256e3, 25e-6), (8, 320e3, 12.5e-6))


@dataclass(frozen=True)
class ReadBatch:
    """Reads of one stretch of inventory, in time order, as LLRP reports them (arrays (N,))."""

    t_s: np.ndarray  # float64 [s], exact
    t_us: np.ndarray  # int64 [µs], the reported timestamp
    tag: np.ndarray  # int64 index into ScenarioReader.tag_ids / epcs
    antenna_id: np.ndarray  # int64 LLRP AntennaID (1-based)
    channel_index: np.ndarray  # int64 LLRP ChannelIndex (1-based, into the advertised table)
    freq_hz: np.ndarray  # float64
    phase_units: np.ndarray  # int64 0..4095 (1/4096 turn)
    rssi_cdbm: np.ndarray  # int64 [1/100 dBm]
    doppler_16hz: np.ndarray  # int64 [1/16 Hz]

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def take(self, k: int) -> ReadBatch:
        """The first k reads."""
        return ReadBatch(*(getattr(self, f)[:k] for f in _BATCH_FIELDS))

    @staticmethod
    def empty() -> ReadBatch:
        z = np.zeros(0)
        i = np.zeros(0, np.int64)
        return ReadBatch(z, i, i, i, i, z, i, i, i)


_BATCH_FIELDS = ("t_s", "t_us", "tag", "antenna_id", "channel_index", "freq_hz", "phase_units",
                 "rssi_cdbm", "doppler_16hz")


def epc96_of(tag_ids: list[str]) -> np.ndarray:
    """EPC-96 of each tag (T, 12) uint8: the id itself when every id is 24 hex digits, else
    EPC_PREFIX + the tag's index."""
    def hex24(s: str) -> bool:
        return len(s) == 24 and all(c in "0123456789abcdefABCDEF" for c in s)

    if tag_ids and all(hex24(t) for t in tag_ids):
        raw = [bytes.fromhex(t) for t in tag_ids]
    else:
        raw = [EPC_PREFIX + i.to_bytes(8, "big") for i in range(len(tag_ids))]
    if len(set(raw)) != len(raw):
        raise RunError("two tags share an EPC")
    return np.frombuffer(b"".join(raw), np.uint8).reshape(-1, 12).copy()


def crc16_gen2(data: bytes) -> int:
    """EPC Gen2 CRC-16 (polynomial x^16 + x^12 + x^5 + 1, preset 0xFFFF, complemented)."""
    crc = 0xFFFF
    for b in data:
        crc ^= b << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc ^ 0xFFFF


class ScenarioReader:
    """A scenario's world, route and reader tables, shared by all connections (read only).

    LLRP AntennaID k is the world's k-th antenna (`antenna_ids[k - 1]`); ChannelIndex indexes
    `freq_table_khz` (the FrequencyHopTable in hop order for FCC, the FixedFrequencyTable of
    the four ETSI channels otherwise); TransmitPower k is `power_table_dbm[k - 1]`.
    """

    def __init__(self, scenario: Scenario):
        self.scenario = scenario
        self.seed = int(scenario.seed)
        self.duration_s = float(scenario.duration_s)
        rngs = seeding.rngs(self.seed)
        self.world = build(scenario, rngs["layout"])
        motion = simulate_motion(scenario, self.world, rngs, cast_scans=False)
        self.trajectory = motion.trajectory_gt
        self.antenna_ids = [str(a) for a in self.world.antenna_ids]
        self.poses = antenna_pose_fn(self.trajectory, self.antenna_ids,
                                     self.world.T_base_antenna_true)
        self.faults = run_faults(scenario, self.antenna_ids, motion.still_windows())
        self._lock = threading.Lock()
        self.cfg0 = scenario.reader
        ref = self.new_reader(self.cfg0)
        self.tag_ids = [str(t) for t in ref.tag_ids]
        self.tag_pos_m = np.asarray(ref.tag_pos_m, float)
        self.epcs = epc96_of(self.tag_ids)
        self.crc = np.array([crc16_gen2(b"\x30\x00" + e.tobytes()) for e in self.epcs],
                            np.int64)
        # the frequencies advertised are the scenario reader's plan: the FCC channels in the
        # reader's hop order, or its ETSI channels (a hop table when it cycles through
        # several, a fixed-frequency table of one otherwise)
        self.fcc = self.cfg0.region == "fcc"
        self.hopping = self.fcc or len(self.cfg0.etsi_channels) > 1
        plan = np.asarray(ref.plan_hz)[np.asarray(ref.hop_order, np.int64)]
        self.freq_table_khz = tuple(int(round(f / 1e3)) for f in plan)
        order = np.argsort(self.freq_table_khz)
        self._khz_keys = (np.asarray(self.freq_table_khz, float)[order],
                          (order + 1).astype(np.int64))  # sorted kHz -> ChannelIndex
        # the steps up to the highest port's power, and every port's own power
        port_dbm = sorted({self.cfg0.port(a)[0] for a in self.antenna_ids}
                          | {self.cfg0.tx_power_dbm})
        top = float(port_dbm[-1])
        n = int(math.floor((top - POWER_MIN_DBM) / POWER_STEP_DB + 1e-9)) + 1 \
            if top >= POWER_MIN_DBM else 0
        powers = [POWER_MIN_DBM + k * POWER_STEP_DB for k in range(n)]
        for p in port_dbm:
            if all(abs(p - q) > 1e-9 for q in powers):
                powers.append(float(p))
        self.power_table_dbm = tuple(sorted(powers))
        g = self.cfg0.gen2
        own = RFMode(0, int(g.miller_m), float(g.blf_hz), float(g.tari_s), str(g.divide_ratio),
                     float(g.data1_tari))
        modes = [own]
        for m, blf, tari in EXTRA_MODES:
            cand = RFMode(len(modes), m, blf, tari, "64/3", float(g.data1_tari))
            if self._gen2_of(cand) is not None:
                modes.append(cand)
        self.modes = tuple(modes)

    # ------------------------------------------------------------ reader configurations
    def new_reader(self, cfg: ReaderConfig) -> Reader:
        """A `sim.radio.reader.Reader` for `cfg` on this world, from the scenario's reader stream
        (so the per-tag and per-(antenna, channel) phase offsets are the scenario's)."""
        with self._lock:  # building reads the shared MuJoCo world
            return Reader(self.world, cfg, seeding.rngs(self.seed)["reader"],
                          faults=self.faults)

    def _gen2_of(self, mode: RFMode) -> Gen2Config | None:
        d = self.cfg0.gen2.model_dump()
        d.update(miller_m=mode.miller_m, blf_hz=mode.blf_hz, tari_s=mode.tari_s,
                 divide_ratio=mode.divide_ratio)
        try:
            return Gen2Config.model_validate(d)
        except ValidationError:
            return None

    def sequence(self) -> list[str]:
        """The scenario's antenna multiplexing order, then the world's other antennas."""
        seq = list(self.cfg0.antenna_sequence or self.antenna_ids)
        return seq + [a for a in self.antenna_ids if a not in seq]

    def reader_config(self, s: InventorySettings, antenna_ids: tuple[int, ...]
                      ) -> ReaderConfig:
        """The ReaderConfig for LLRP antenna IDs (0 = all) and settings (SpecError if the
        simulated reader cannot do them). No setting and every antenna: the scenario's own."""
        cfg = self.cfg0
        upd: dict[str, Any] = {}
        gen2: dict[str, Any] = {}
        if 0 not in antenna_ids:
            want = {self.antenna_ids[a - 1] for a in antenna_ids}
            seq = tuple(a for a in self.sequence() if a in want)
            if list(seq) != list(cfg.antenna_sequence or self.antenna_ids):
                upd["antenna_sequence"] = seq
        if s.session is not None:
            if s.session not in (0, 1, 2, 3):
                raise SpecError(f"C1G2SingulationControl: Session {s.session}; allowed 0..3",
                                Status.A_OutOfRange)
            gen2["session"] = f"S{s.session}"
        if s.search_mode not in (None, 0):
            if s.search_mode not in (1, 2):
                raise SpecError(f"ImpinjInventorySearchMode {s.search_mode}; the simulated "
                                "reader does 0 (its own), 1 (single target) and 2 (dual "
                                "target)", Status.A_OutOfRange)
            gen2["target"] = "A" if s.search_mode == 1 else "AB"
        if s.tag_population is not None:
            gen2["q_initial"] = min(15, int(math.ceil(math.log2(max(1, s.tag_population)))))
        if s.mode_index is not None:
            if not 0 <= s.mode_index < len(self.modes):
                raise SpecError(f"C1G2RFControl: ModeIndex {s.mode_index}; the mode table has "
                                f"0..{len(self.modes) - 1}", Status.A_OutOfRange)
            m = self.modes[s.mode_index]
            if s.mode_index != 0:
                gen2.update(miller_m=m.miller_m, blf_hz=m.blf_hz, tari_s=m.tari_s,
                            divide_ratio=m.divide_ratio)
            if s.tari_ns is not None and s.tari_ns != m.tari_ns:
                raise SpecError(f"C1G2RFControl: Tari {s.tari_ns} ns; mode {m.mode_id} runs at "
                                f"{m.tari_ns} ns (0 = the mode's)", Status.A_OutOfRange)
        elif s.tari_ns is not None and s.tari_ns != self.modes[0].tari_ns:
            raise SpecError(f"C1G2RFControl: Tari {s.tari_ns} ns; the reader's mode runs at "
                            f"{self.modes[0].tari_ns} ns", Status.A_OutOfRange)
        if s.power_index not in (None, 0):
            if not 1 <= s.power_index <= len(self.power_table_dbm):
                raise SpecError(f"RFTransmitter: TransmitPower {s.power_index}; the table has "
                                f"1..{len(self.power_table_dbm)}", Status.A_OutOfRange)
            p = self.power_table_dbm[s.power_index - 1]
            own = [pc for pc in cfg.ports if pc.tx_power_dbm is not None]
            if p != cfg.tx_power_dbm or own:  # the client's power, on every port
                upd["tx_power_dbm"] = p
                upd["ports"] = [dict(pc.model_dump(), tx_power_dbm=None) for pc in cfg.ports]
        if s.receiver_sensitivity not in (None, 0, 1):
            raise SpecError(f"RFReceiver: ReceiverSensitivity {s.receiver_sensitivity}; the "
                            "table has 1", Status.A_OutOfRange)
        if self.hopping and s.hop_table not in (None, 0, 1):
            raise SpecError(f"RFTransmitter: HopTableId {s.hop_table}; the reader has hop "
                            "table 1", Status.A_OutOfRange)
        chans: tuple[int, ...] | None = None  # indices into the advertised table
        if s.channel_list is not None:
            if self.fcc:
                raise SpecError("ImpinjFixedFrequencyList: the FCC reader hops; fixed "
                                "frequencies are not allowed", Status.A_Invalid)
            chans = s.channel_list
        elif not self.hopping and not s.channel_auto and s.channel_index not in (None, 0):
            chans = (int(s.channel_index),)  # type: ignore[arg-type]
        if chans is not None:
            n = len(self.freq_table_khz)
            bad = [c for c in chans if not 1 <= c <= n]
            if bad:
                raise SpecError(f"channel indices {bad}; the reader's frequency table has "
                                f"1..{n}", Status.A_OutOfRange)
            etsi = tuple(int(cfg.etsi_channels[c - 1]) for c in chans)
            if etsi != tuple(cfg.etsi_channels):
                upd["etsi_channels"] = etsi
        if gen2:
            g = cfg.gen2.model_dump()
            g.update(gen2)
            if g != cfg.gen2.model_dump():
                upd["gen2"] = g
        if not upd:
            return cfg
        d = cfg.model_dump()
        d.update(upd)
        try:
            return ReaderConfig.model_validate(d)
        except ValidationError as exc:
            first = exc.errors()[0]
            where = ".".join(str(x) for x in first.get("loc", ()))
            raise SpecError(f"reader settings not possible: {where}: {first.get('msg')}",
                            Status.A_Invalid) from None

    def channel_index(self, cfg: ReaderConfig, channel: np.ndarray) -> np.ndarray:
        """LLRP ChannelIndex (1-based, into `freq_table_khz`) of reads on plan channels
        `channel` (indices into `cfg.channels_hz`)."""
        khz = np.round(np.asarray(cfg.channels_hz)[np.asarray(channel, np.int64)] / 1e3)
        keys, vals = self._khz_keys
        return vals[np.searchsorted(keys, khz)]

    def power_index(self, cfg: ReaderConfig, antenna: int = 0) -> int:
        """TransmitPower index of a config's power (`antenna` 1..N: that port's own)."""
        p = cfg.port(self.antenna_ids[antenna - 1])[0] if antenna else cfg.tx_power_dbm
        return int(np.argmin(np.abs(np.asarray(self.power_table_dbm) - p))) + 1

    def port_gain_dbi(self, antenna: int) -> float:
        """AntennaGain of LLRP antenna `antenna` (1..N): its port's peak gain less the cable
        loss [dB]."""
        return self.cfg0.port(self.antenna_ids[antenna - 1])[1] - self.cfg0.antenna.cable_loss_db

    # ------------------------------------------------------------ files
    def mounts_json(self) -> str:
        return json.dumps(self.world.mounts, indent=2) + "\n"

    def epcs_csv(self) -> str:
        rows = ["epc,tag"] + [f"{e.tobytes().hex()},{t}" for e, t in zip(self.epcs, self.tag_ids)]
        return "\n".join(rows) + "\n"


def differences(cfg: ReaderConfig, base: ReaderConfig) -> list[str]:
    """What a reader configuration changes from `base` (the scenario's), as 'field: a -> b'."""
    out = []
    for name in ("tx_power_dbm", "etsi_channels", "antenna_sequence", "ports"):
        a, b = getattr(base, name), getattr(cfg, name)
        if a != b:
            out.append(f"{name}: {a} -> {b}")
    ga, gb = base.gen2, cfg.gen2
    for name in ("session", "target", "q_initial", "miller_m", "blf_hz", "tari_s",
                 "divide_ratio"):
        if getattr(ga, name) != getattr(gb, name):
            out.append(f"gen2.{name}: {getattr(ga, name)} -> {getattr(gb, name)}")
    return out


def _atomic_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


class RouteRun:
    """One connection's run of the route: its simulated reader, clock and output files.

    log_dir: where to stream `poses.tum` (robot base, TUM, at every logged read's µs
    timestamp and at the route's own samples) and `reads.csv` (every read put into a report);
    written as `.part` files and renamed by `close`. None: no files.
    """

    def __init__(self, model: ScenarioReader, log_dir: Path | None = None):
        self.model = model
        self.t_s = 0.0
        self.reader: Reader | None = None
        self.cfg: ReaderConfig | None = None
        self.n_logged = 0
        self._tum_us = -1  # last µs label written
        self._tum_t = 0.0  # route samples written up to (exclusive) this time [s]
        self._files: dict[str, TextIO] = {}
        self.log_dir = log_dir
        if log_dir is not None:
            try:
                log_dir.mkdir(parents=True, exist_ok=False)
                _atomic_text(log_dir / "mounts.json", model.mounts_json())
                _atomic_text(log_dir / "epcs.csv", model.epcs_csv())
                _atomic_text(log_dir / "antennas.csv", "antenna_id,antenna\n" + "".join(
                    f"{k + 1},{a}\n" for k, a in enumerate(model.antenna_ids)))
                _atomic_text(log_dir / "scenario.toml", scenarios.dump_toml(model.scenario))
                self._files["tum"] = open(log_dir / "poses.tum.part", "w", encoding="utf-8")
                self._files["tum"].write("# timestamp tx ty tz qx qy qz qw (robot base, world "
                                         "frame; t = LLRP UTC timestamp [us] * 1e-6)\n")
                self._files["reads"] = open(log_dir / "reads.csv.part", "w", encoding="utf-8")
                self._files["reads"].write("timestamp_us,epc,tag,antenna_port,channel_index,"
                                           "frequency_hz,phase_units,rssi_cdbm,doppler_16hz\n")
            except OSError as exc:
                self.close()
                raise RunError(f"cannot write {log_dir}: {exc.strerror or exc}") from None

    def _use(self, cfg: ReaderConfig) -> Reader:
        if self.reader is None or cfg != self.cfg:
            self.reader = self.model.new_reader(cfg)
            self.reader.record_rho = False  # a long session must not keep every read's ρ
            self.cfg = cfg
            self.reader.idle(self.t_s)
        return self.reader

    def inventory(self, t_end_s: float, cfg: ReaderConfig) -> ReadBatch:
        """Run the reader with `cfg` from the clock to `t_end_s` [s]; the reads, not logged yet
        (`commit` them, or the part of them that is reported)."""
        reader = self._use(cfg)
        raw = reader.advance(t_end_s, self.model.poses)
        self.t_s = max(self.t_s, float(t_end_s))
        n = len(raw)
        if n == 0:
            return ReadBatch.empty()
        assert reader.last_rows is not None and reader.last_antenna_poses is not None
        tag, col = reader.last_rows
        a_pos = reader.last_antenna_poses[0]
        t = np.asarray(raw.t_s, float)
        t_us = np.round(t * 1e6).astype(np.int64)
        q = np.mod(np.round(np.asarray(raw.phase_rad) / (2 * np.pi) * PHASE_LEVELS),
                   PHASE_LEVELS).astype(np.int64)
        rssi = np.round(np.asarray(raw.rssi_dbm) * 100).astype(np.int64)
        freq = np.asarray(raw.freq_hz, float)
        # line-of-sight Doppler of the reply: f_D = -2 (dr/dt) / λ, the antenna track's
        # velocity by central difference (approaching tags: positive)
        p_plus, _ = self.model.poses(t + DOPPLER_DT_S)
        p_minus, _ = self.model.poses(t - DOPPLER_DT_S)
        idx = np.arange(n)
        vel = (p_plus[idx, col] - p_minus[idx, col]) / (2 * DOPPLER_DT_S)
        rel = a_pos - self.model.tag_pos_m[tag]
        rate = np.einsum("ij,ij->i", rel, vel) / np.maximum(np.linalg.norm(rel, axis=1), 1e-9)
        doppler = np.clip(np.round(-2.0 * rate * freq / C0_M_S * 16), -32768, 32767)
        ant = np.asarray(col, np.int64) + 1  # reader columns are the world antennas
        return ReadBatch(t, t_us, np.asarray(tag, np.int64), np.asarray(ant, np.int64),
                         self.model.channel_index(cfg, raw.channel), freq, q, rssi,
                         doppler.astype(np.int64))

    def idle(self, t_end_s: float) -> None:
        """No inventory up to `t_end_s` [s]: the robot drives on, the reader is silent."""
        if t_end_s <= self.t_s:
            return
        if self.reader is not None:
            self.reader.idle(t_end_s)
        self.t_s = float(t_end_s)
        self.commit(ReadBatch.empty())

    def commit(self, batch: ReadBatch) -> None:
        """Log reads that go into reports, and the route's poses up to the clock."""
        self.n_logged += len(batch)
        if not self._files:
            return
        traj = self.model.trajectory
        ts = np.asarray(traj.t_s)
        samp = ts[(ts >= self._tum_t) & (ts < self.t_s)]
        self._tum_t = self.t_s
        s_us = np.round(samp * 1e6).astype(np.int64)
        s_us = s_us[~np.isin(s_us, batch.t_us)]
        label = np.concatenate([batch.t_us, s_us])
        t_q = np.concatenate([batch.t_s, s_us * 1e-6])
        order = np.argsort(label, kind="stable")
        label, t_q = label[order], t_q[order]
        keep = label > self._tum_us
        if keep.any():
            label, t_q = label[keep], t_q[keep]
            _, first = np.unique(label, return_index=True)
            label, t_q = label[first], t_q[first]
            pos, quat = traj.sample(t_q, outside="clamp")
            lines = [f"{u * 1e-6!r} {p[0]!r} {p[1]!r} {p[2]!r} {q[1]!r} {q[2]!r} {q[3]!r} "
                     f"{q[0]!r}\n" for u, p, q in zip(label.tolist(), pos.tolist(),
                                                       quat.tolist())]
            self._files["tum"].write("".join(lines))
            self._tum_us = int(label[-1])
        if len(batch):
            epcs = self.model.epcs
            tags = self.model.tag_ids
            rows = [
                f"{u},{epcs[k].tobytes().hex()},{tags[k]},{a},{c},{f!r},{ph},{r},{d}\n"
                for u, k, a, c, f, ph, r, d in zip(
                    batch.t_us.tolist(), batch.tag.tolist(), batch.antenna_id.tolist(),
                    batch.channel_index.tolist(), batch.freq_hz.tolist(),
                    batch.phase_units.tolist(), batch.rssi_cdbm.tolist(),
                    batch.doppler_16hz.tolist())]
            self._files["reads"].write("".join(rows))
        for f in self._files.values():
            f.flush()

    def close(self) -> None:
        """Finish the files (rename the `.part` files)."""
        files, self._files = self._files, {}
        for key, f in files.items():
            f.close()
            name = "poses.tum" if key == "tum" else "reads.csv"
            part = Path(f.name)
            try:
                os.replace(part, part.with_name(name))
            except OSError:
                pass


__all__ = ["RFMode", "ReadBatch", "RouteRun", "RunError", "ScenarioReader", "VENDOR_IMPINJ",
           "crc16_gen2", "epc96_of"]
