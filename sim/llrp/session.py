"""One LLRP connection's reader: the protocol state machine, no sockets.

`Session.receive(frame)` answers one whole message from the client; `Session.advance(t)`
runs the inventory of the active ROSpec up to simulated time t and returns the reports and
events due; both return encoded messages to send, in order. The server (`sim.llrp.server`)
owns the socket, the wall clock and the pacing.

What the reader does (LLRP 1.0.1 and 1.1, the subset inventory clients use):

- capabilities and configuration: GET_READER_CAPABILITIES, GET_READER_CONFIG,
  SET_READER_CONFIG (ResetToFactoryDefaults, event notifications, antenna configurations,
  the default ROReportSpec, keepalives), GET_SUPPORTED_VERSION, SET_PROTOCOL_VERSION, the
  Impinj IMPINJ_ENABLE_EXTENSIONS message;
- ROSpecs: ADD / ENABLE / START / STOP / DISABLE / DELETE / GET_ROSPECS; Null, Immediate and
  Periodic start triggers; Null and Duration stop triggers; AISpecs over antenna IDs with
  Null, Duration and tag-observation stop triggers; one InventoryParameterSpec with
  C1G2InventoryCommand (session, tag population, RF mode, Impinj search mode and fixed
  frequency list) and RFTransmitter (power, channel) per AISpec; one ROSpec at a time;
- reports: RO_ACCESS_REPORT of TagReportData (EPC-96, ROSpecID, SpecIndex,
  InventoryParameterSpecID, AntennaID, PeakRSSI, ChannelIndex, First/LastSeenTimestampUTC,
  TagSeenCount, C1G2PC, C1G2CRC, AccessSpecID, ImpinjRFPhaseAngle, ImpinjPeakRSSI,
  ImpinjRFDopplerFrequency), one per read, on every ROReportTrigger (0..6); GET_REPORT;
- events: ConnectionAttemptEvent, ConnectionCloseEvent, ROSpecEvent, AISpecEvent (with
  C1G2SingulationDetails when asked), HoppingEvent; KEEPALIVE / KEEPALIVE_ACK;
  CLOSE_CONNECTION;
- errors: unknown or unsupported message types get an ERROR_MESSAGE (M_UnsupportedMessage),
  versions other than 1 and 2 an ERROR_MESSAGE (M_UnsupportedVersion), malformed bodies the
  message's response (or an ERROR_MESSAGE) with an LLRPStatus naming the fault; AccessSpecs
  are refused (MaxNumAccessSpecs 0).

The simulated clock starts at 0 when the first ROSpec is armed (an Immediate or Periodic
start trigger enabled, or START_ROSPEC) and ends at the scenario's duration, where the active
ROSpec ends. UTC timestamps count µs from that start.

(About 1,000 lines, one class: every message handler reads and changes the same connection
state, so the state machine stays whole.)
"""

from __future__ import annotations

import math
import struct
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from scenarios.reader import ReaderConfig
from sim.llrp import codec
from sim.llrp.codec import (
    TYPE_CUSTOM,
    VENDOR_IMPINJ,
    CodecError,
    FramingError,
    Impinj,
    ImpinjMsg,
    Message,
    Msg,
    P,
    Param,
    Status,
    custom,
    tlv,
)
from sim.llrp.run import ReadBatch, RouteRun, ScenarioReader, differences
from sim.llrp.spec import (
    EVENT_TYPES,
    MAX_ROSPECS,
    MAX_SPECS_PER_ROSPEC,
    AISpecDef,
    AntennaSettings,
    ContentSelector,
    InventorySettings,
    ReportSpec,
    ROSpecDef,
    SpecError,
    event_data,
    event_spec_param,
    llrp_status,
    merge_antenna_settings,
    parse_antenna_configuration,
    parse_event_spec,
    parse_report_spec,
    parse_rospec,
    report_spec_param,
    rospec_param,
    status_of,
)

#: Response type of each request type.
RESPONSE_OF = {
    Msg.GET_READER_CAPABILITIES: Msg.GET_READER_CAPABILITIES_RESPONSE,
    Msg.GET_READER_CONFIG: Msg.GET_READER_CONFIG_RESPONSE,
    Msg.SET_READER_CONFIG: Msg.SET_READER_CONFIG_RESPONSE,
    Msg.CLOSE_CONNECTION: Msg.CLOSE_CONNECTION_RESPONSE,
    Msg.ADD_ROSPEC: Msg.ADD_ROSPEC_RESPONSE, Msg.DELETE_ROSPEC: Msg.DELETE_ROSPEC_RESPONSE,
    Msg.START_ROSPEC: Msg.START_ROSPEC_RESPONSE, Msg.STOP_ROSPEC: Msg.STOP_ROSPEC_RESPONSE,
    Msg.ENABLE_ROSPEC: Msg.ENABLE_ROSPEC_RESPONSE,
    Msg.DISABLE_ROSPEC: Msg.DISABLE_ROSPEC_RESPONSE, Msg.GET_ROSPECS: Msg.GET_ROSPECS_RESPONSE,
    Msg.ADD_ACCESSSPEC: Msg.ADD_ACCESSSPEC_RESPONSE,
    Msg.DELETE_ACCESSSPEC: Msg.DELETE_ACCESSSPEC_RESPONSE,
    Msg.ENABLE_ACCESSSPEC: Msg.ENABLE_ACCESSSPEC_RESPONSE,
    Msg.DISABLE_ACCESSSPEC: Msg.DISABLE_ACCESSSPEC_RESPONSE,
    Msg.GET_ACCESSSPECS: Msg.GET_ACCESSSPECS_RESPONSE,
    Msg.GET_SUPPORTED_VERSION: Msg.GET_SUPPORTED_VERSION_RESPONSE,
    Msg.SET_PROTOCOL_VERSION: Msg.SET_PROTOCOL_VERSION_RESPONSE,
}

#: Most TagReportData in one RO_ACCESS_REPORT message (a report is split beyond).
MAX_TAGS_PER_MESSAGE = 1000
#: Most TagReportData held for a report (N = 0, trigger None): beyond, a report goes out.
REPORT_BUFFER_MAX = 100_000
#: Longest inventory step [s] while a tag-observation trigger is armed (the AISpec ends at
#: the read that fires it; reads later in the step are not reported).
OBSERVATION_STEP_S = 0.02
#: The reader's firmware version string (GeneralDeviceCapabilities).
FIRMWARE = "relock-testbed simulated reader"
_EPS = 1e-9

# ROSpec states
DISABLED, INACTIVE, ACTIVE = 0, 1, 2


@dataclass
class _ROSpec:
    spec: ROSpecDef
    state: int = DISABLED
    next_start_s: float | None = None  # a pending Periodic start [s]
    first_start_s: float | None = None


@dataclass
class _Active:
    rospec: _ROSpec
    start_s: float
    report: ReportSpec
    ai_index: int = 0
    ai_start_s: float = 0.0
    cfgs: tuple[ReaderConfig, ...] = ()
    seen: int = 0
    unique: set[int] = field(default_factory=set)
    last_seen_s: float = 0.0
    last_new_s: float = 0.0
    slots0: np.ndarray = field(default_factory=lambda: np.zeros(3, np.int64))

    @property
    def aispec(self) -> AISpecDef:
        return self.rospec.spec.aispecs[self.ai_index]

    @property
    def cfg(self) -> ReaderConfig:
        """The reader configuration of the current AISpec."""
        return self.cfgs[self.ai_index]

    def ro_stop_s(self) -> float:
        s = self.rospec.spec
        return self.start_s + s.stop_duration_ms / 1000.0 if s.stop_type == 1 else math.inf

    def ai_stop_s(self) -> float:
        a = self.aispec
        out = math.inf
        if a.stop_type == 1:
            out = self.ai_start_s + a.duration_ms / 1000.0
        if a.observation is not None:
            o = a.observation
            if o.timeout_ms:
                out = min(out, self.ai_start_s + o.timeout_ms / 1000.0)
            if o.kind == 1:
                out = min(out, max(self.last_seen_s, self.ai_start_s) + o.t_ms / 1000.0)
            if o.kind == 4:
                out = min(out, max(self.last_new_s, self.ai_start_s) + o.t_ms / 1000.0)
        return out


class _Report:
    """Encoded TagReportData waiting to go out: (bytes, record size, count) blocks."""

    def __init__(self) -> None:
        self.blocks: list[tuple[bytes, int, int]] = []
        self.n = 0

    def add(self, blob: bytes, size: int, count: int) -> None:
        if count:
            self.blocks.append((blob, size, count))
            self.n += count

    def take(self, k: int) -> list[bytes]:
        """Up to k records, as TagReportData byte strings grouped into chunks."""
        out: list[bytes] = []
        while k > 0 and self.blocks:
            blob, size, count = self.blocks[0]
            m = min(k, count)
            out.append(blob[:m * size])
            if m == count:
                self.blocks.pop(0)
            else:
                self.blocks[0] = (blob[m * size:], size, count - m)
            self.n -= m
            k -= m
        return out


class Session:
    """The reader one client talks to: configuration, ROSpecs, reports (see module doc).

    model: the shared scenario reader; run: this connection's run of the route (its files).
    """

    def __init__(self, model: ScenarioReader, run: RouteRun | None = None):
        self.model = model
        self.run = run if run is not None else RouteRun(model)
        self.version = codec.VERSION_1_0_1
        self.negotiated = False
        self.rospecs: dict[int, _ROSpec] = {}
        self.active: _Active | None = None
        self.waiting: list[int] = []
        self.clock_started = False
        self.finished = False
        self.closing = False
        self.report = _Report()
        self.last_report_s = 0.0
        self.n_tags_sent = 0
        self.n_reports_sent = 0
        self.keepalive_acks = 0
        #: Remarks for the server's log (settings that differ from the scenario's reader).
        self.notes: list[str] = []
        self._msg_id = 0
        self._reset_config()

    # ------------------------------------------------------------ configuration state
    def _reset_config(self) -> None:
        self.events: dict[int, bool] = {k: False for k in EVENT_TYPES}
        self.default_report = ReportSpec()
        self.antenna_configs: dict[int, AntennaSettings] = {}
        self.access_report_trigger = 0
        self.keepalive_ms = 0
        self.hold_events = False

    @property
    def keepalive_interval_s(self) -> float | None:
        """Period of the KEEPALIVE messages [s] (wall clock), None: none."""
        return self.keepalive_ms / 1000.0 if self.keepalive_ms else None

    @property
    def wants_time(self) -> bool:
        """Does simulated time have something to do (a ROSpec active or a start pending)?"""
        if not self.clock_started or self.finished:
            return False
        return self.active is not None or any(
            r.next_start_s is not None for r in self.rospecs.values())

    @property
    def t_s(self) -> float:
        """The simulated clock [s] (0 until the first ROSpec is armed)."""
        return self.run.t_s

    def _next_id(self) -> int:
        self._msg_id = (self._msg_id % 0xFFFFFFFF) + 1
        return self._msg_id

    def _msg(self, type_: int, params: Sequence[Param] = (), fields: bytes = b"",
             msg_id: int | None = None, version: int | None = None) -> bytes:
        return codec.encode_message(Message(
            type_, self._next_id() if msg_id is None else msg_id, fields, tuple(params),
            self.version if version is None else version))

    def _event(self, *events: Param) -> bytes:
        return self._msg(Msg.READER_EVENT_NOTIFICATION,
                         [event_data(self._now_us(), *events)])

    def _now_us(self) -> int:
        return int(round(self.run.t_s * 1e6))

    # ------------------------------------------------------------ connection
    def greeting(self, accepted: bool = True) -> list[bytes]:
        """The READER_EVENT_NOTIFICATION a reader sends on connection (ConnectionAttemptEvent:
        0 success; 2 refused, a client connection already exists)."""
        return [self._event(tlv(P.ConnectionAttemptEvent, "!H", 0 if accepted else 2))]

    def farewell(self) -> list[bytes]:
        """What the reader sends when it closes the connection itself (shutdown): the final
        reports of the active ROSpec, then a ConnectionCloseEvent."""
        out: list[bytes] = []
        if self.active is not None:
            out += self._end_rospec()
        out.append(self._event(tlv(P.ConnectionCloseEvent)))
        return out

    def keepalive(self) -> bytes:
        """A KEEPALIVE message."""
        return self._msg(Msg.KEEPALIVE)

    def close(self) -> None:
        """Finish the connection's files."""
        self.run.close()

    def framing_error(self, err: FramingError) -> list[bytes]:
        """ERROR_MESSAGE for a stream that cannot be split into messages (then close)."""
        h = err.header
        ver = h.version if h is not None else self.version
        mid = h.msg_id if h is not None else 0
        return [self._msg(Msg.ERROR_MESSAGE, [status_of(err)], msg_id=mid, version=ver)]

    # ------------------------------------------------------------ messages in
    def receive(self, frame: bytes) -> list[bytes]:
        """Answer one whole message (its exact bytes); returns the messages to send."""
        h = codec.decode_header(frame)
        if h.version not in (codec.VERSION_1_0_1, codec.VERSION_1_1):
            return [self._msg(Msg.ERROR_MESSAGE,
                              [llrp_status(Status.M_UnsupportedVersion,
                                           f"LLRP version {h.version}; this reader speaks "
                                           "1 (LLRP 1.0.1) and 2 (LLRP 1.1)")],
                              msg_id=h.msg_id, version=h.version)]
        resp_type = RESPONSE_OF.get(h.type)  # type: ignore[call-overload]
        try:
            m = codec.decode_message(frame)
        except CodecError as exc:
            kind = resp_type if resp_type is not None else Msg.ERROR_MESSAGE
            return [self._msg(kind, [status_of(exc)], msg_id=h.msg_id, version=h.version)]
        if m.type == Msg.ERROR_MESSAGE:
            return []  # never answered
        handler = _HANDLERS.get(m.type)
        if m.type == TYPE_CUSTOM:
            if (m.vendor, m.subtype) == (VENDOR_IMPINJ, ImpinjMsg.ENABLE_EXTENSIONS):
                return [codec.encode_message(Message(
                    TYPE_CUSTOM, m.msg_id, b"", (llrp_status(),), m.version, VENDOR_IMPINJ,
                    ImpinjMsg.ENABLE_EXTENSIONS_RESPONSE))]
            return [self._msg(Msg.ERROR_MESSAGE,
                              [llrp_status(Status.M_UnsupportedMessage,
                                           f"custom message of vendor {m.vendor}, subtype "
                                           f"{m.subtype} is not supported")],
                              msg_id=m.msg_id, version=m.version)]
        if handler is None or not m.known:
            what = codec.msg_name(m.type)
            why = "is sent by readers, not clients" if m.known else "is not supported"
            return [self._msg(Msg.ERROR_MESSAGE,
                              [llrp_status(Status.M_UnsupportedMessage, f"{what} {why}")],
                              msg_id=m.msg_id, version=m.version)]
        try:
            return handler(self, m)
        except CodecError as exc:
            if resp_type is None:
                return [self._msg(Msg.ERROR_MESSAGE, [status_of(exc)], msg_id=m.msg_id,
                                  version=m.version)]
            return [self._reply(m, resp_type, status_of(exc))]

    def _reply(self, m: Message, type_: int, status: Param | None = None,
               params: Sequence[Param] = (), fields: bytes = b"") -> bytes:
        return self._msg(type_, [status or llrp_status(), *params], fields, msg_id=m.msg_id,
                         version=m.version)

    def _no_params(self, m: Message) -> None:
        if m.params:
            raise SpecError(f"{codec.msg_name(m.type)} takes no parameters, got "
                            f"{codec.name_of(m.params[0])}", Status.M_UnexpectedParameter)

    # ---- version negotiation
    def _get_supported_version(self, m: Message) -> list[bytes]:
        self._no_params(m)
        return [self._reply(m, Msg.GET_SUPPORTED_VERSION_RESPONSE,
                            fields=struct.pack("!BB", self.version, codec.VERSION_1_1))]

    def _set_protocol_version(self, m: Message) -> list[bytes]:
        (v,) = m.unpack("!B")
        if self.negotiated:
            st = llrp_status(Status.M_UnexpectedMessage, "the protocol version was already set")
        elif v not in (codec.VERSION_1_0_1, codec.VERSION_1_1):
            st = llrp_status(Status.M_UnsupportedVersion, f"version {v}; supported: 1, 2")
        else:
            self.version, self.negotiated = int(v), True
            st = llrp_status()
        return [self._reply(m, Msg.SET_PROTOCOL_VERSION_RESPONSE, st)]

    # ---- capabilities and configuration
    def _get_capabilities(self, m: Message) -> list[bytes]:
        (req,) = m.unpack("!B")
        if req > 4:
            raise SpecError(f"RequestedData {req}; allowed 0..4", Status.A_OutOfRange)
        self._check_custom(m.params, (Impinj.RequestedData,))
        parts = []
        if req in (0, 1):
            parts.append(self._general_capabilities())
        if req in (0, 2):
            parts.append(tlv(P.LLRPCapabilities, "!BBHIIIII", 0, 0, 0, MAX_ROSPECS,
                             MAX_SPECS_PER_ROSPEC, 1, 0, 0))
        if req in (0, 3):
            parts.append(self._regulatory_capabilities())
        if req in (0, 4):
            parts.append(tlv(P.C1G2LLRPCapabilities, "!BH", 0, 0))
        return [self._reply(m, Msg.GET_READER_CAPABILITIES_RESPONSE, params=parts)]

    def _check_custom(self, params: Sequence[Param], allowed: Sequence[int]) -> None:
        for p in params:
            if p.type != TYPE_CUSTOM:
                raise SpecError(f"{codec.name_of(p)} not allowed here",
                                Status.M_UnexpectedParameter, p.type)
            if p.vendor != VENDOR_IMPINJ or p.subtype not in allowed:
                raise SpecError(f"{codec.name_of(p)} is not supported",
                                Status.M_UnsupportedParameter, p.type)

    def _general_capabilities(self) -> Param:
        md = self.model
        fw = FIRMWARE.encode()
        n_ant = len(md.antenna_ids)
        subs = [tlv(P.ReceiveSensitivityTableEntry, "!Hh", 1, 0),
                tlv(P.GPIOCapabilities, "!HH", 0, 0)]
        subs += [tlv(P.PerAntennaAirProtocol, "!HHB", k + 1, 1, 1) for k in range(n_ant)]
        return Param(P.GeneralDeviceCapabilities,
                     struct.pack("!HHIIH", n_ant, 0x4000, VENDOR_IMPINJ, 0, len(fw)) + fw,
                     tuple(subs))

    def _regulatory_capabilities(self) -> Param:
        md = self.model
        powers = [tlv(P.TransmitPowerLevelTableEntry, "!Hh", k + 1, int(round(p * 100)))
                  for k, p in enumerate(md.power_table_dbm)]
        n = len(md.freq_table_khz)
        if md.hopping:
            table = tlv(P.FrequencyHopTable, f"!BBH{n}I", 1, 0, n, *md.freq_table_khz)
            freq = tlv(P.FrequencyInformation, "!B", 0x80, subs=[table])
        else:
            table = tlv(P.FixedFrequencyTable, f"!H{n}I", n, *md.freq_table_khz)
            freq = tlv(P.FrequencyInformation, "!B", 0, subs=[table])
        modes = [tlv(P.UHFC1G2RFModeTableEntry, "!IBBBBIIIII", mo.mode_id,
                     0x80 if mo.divide_ratio == "64/3" else 0,
                     {1: 0, 2: 1, 4: 2, 8: 3}[mo.miller_m], 0, 0, mo.bdr_bps,
                     int(round(mo.data1_tari * 1000)), mo.tari_ns, mo.tari_ns, 0)
                 for mo in md.modes]
        band = tlv(P.UHFBandCapabilities, subs=[*powers, freq,
                                                tlv(P.UHFC1G2RFModeTable, subs=modes)])
        return tlv(P.RegulatoryCapabilities, "!HH", 0, 1 if md.fcc else 2, subs=[band])

    def _reader_settings(self, antenna: int) -> InventorySettings:
        """The reader-level settings of one antenna (SET_READER_CONFIG), as configured."""
        base = self.antenna_configs.get(0, AntennaSettings(0, InventorySettings())).settings
        own = self.antenna_configs.get(antenna)
        return own.settings.over(base) if own is not None else base

    def _antenna_configuration(self, antenna: int) -> Param:
        md = self.model
        s = self._reader_settings(antenna)
        try:
            cfg = md.reader_config(s, (0,))
        except SpecError:
            cfg = md.cfg0
        g = cfg.gen2
        mode = s.mode_index or 0
        ch = 0 if md.hopping else 1
        cmd = tlv(P.C1G2InventoryCommand, "!B", 0, subs=[
            tlv(P.C1G2RFControl, "!HH", mode, int(round(g.tari_s * 1e9))),
            tlv(P.C1G2SingulationControl, "!BHI", int(g.session[1]) << 6,
                min(0xFFFF, 1 << int(g.q_initial)), 0),
            custom(VENDOR_IMPINJ, Impinj.InventorySearchMode, "!H",
                   1 if g.target == "A" else 2),
        ])
        return tlv(P.AntennaConfiguration, "!H", antenna, subs=[
            tlv(P.RFReceiver, "!H", 1),
            tlv(P.RFTransmitter, "!HHH", 1 if md.hopping else 0, ch,
                md.power_index(cfg, antenna)),
            cmd])

    def _config_state(self) -> int:
        key = repr((sorted(self.events.items()), self.default_report,
                    sorted(self.antenna_configs.items()), self.keepalive_ms, self.hold_events,
                    self.access_report_trigger))
        return zlib.crc32(key.encode())

    def _get_config(self, m: Message) -> list[bytes]:
        ant, req, gpi, gpo = m.unpack("!HBHH")
        if req > 11:
            raise SpecError(f"RequestedData {req}; allowed 0..11", Status.A_OutOfRange)
        n_ant = len(self.model.antenna_ids)
        if req in (0, 2, 3) and ant > n_ant:
            raise SpecError(f"AntennaID {ant}; this reader has 1..{n_ant} (0 = all)",
                            Status.A_Invalid)
        if (req in (0, 9) and gpi) or (req in (0, 10) and gpo):
            raise SpecError("this reader has no GPI or GPO ports", Status.A_Invalid)
        self._check_custom(m.params, (Impinj.RequestedData,))
        ants = range(1, n_ant + 1) if ant == 0 else [ant]
        out: list[Param] = []
        if req in (0, 1):
            rid = bytes((0x02, 0x00)) + b"RLCK"
            out.append(Param(P.Identification, struct.pack("!BH", 0, len(rid)) + rid))
        if req in (0, 2):
            out += [tlv(P.AntennaProperties, "!BHh", 0x80, k,
                        int(round(self.model.port_gain_dbi(k) * 100))) for k in ants]
        if req in (0, 3):
            out += [self._antenna_configuration(k) for k in ants]
        if req in (0, 5):
            ev = {k: v for k, v in self.events.items() if k != 9 or self.version >= 2}
            out.append(event_spec_param(ev))
        if req in (0, 4):
            out.append(report_spec_param(self.default_report))
        if req in (0, 6):
            out.append(tlv(P.AccessReportSpec, "!B", self.access_report_trigger))
        if req in (0, 7):
            out.append(tlv(P.LLRPConfigurationStateValue, "!I", self._config_state()))
        if req in (0, 8):
            out.append(tlv(P.KeepaliveSpec, "!BI", 1 if self.keepalive_ms else 0,
                           self.keepalive_ms))
        if req in (0, 11):
            out.append(tlv(P.EventsAndReports, "!B", 0x80 if self.hold_events else 0))
        # GET_READER_CONFIG_RESPONSE orders ReaderEventNotificationSpec before ROReportSpec
        order = [P.Identification, P.AntennaProperties, P.AntennaConfiguration,
                 P.ReaderEventNotificationSpec, P.ROReportSpec, P.AccessReportSpec,
                 P.LLRPConfigurationStateValue, P.KeepaliveSpec, P.EventsAndReports]
        out.sort(key=lambda p: order.index(P(p.type)))
        return [self._reply(m, Msg.GET_READER_CONFIG_RESPONSE, params=out)]

    def _set_config(self, m: Message) -> list[bytes]:
        (b,) = m.unpack("!B")
        if b & 0x7F:
            raise SpecError("SET_READER_CONFIG: reserved bits set", Status.M_FieldError)
        reset = bool(b & 0x80)
        # validate everything first: a message with an error changes nothing
        events: dict[int, bool] = {}
        configs: list[AntennaSettings] = []
        report: ReportSpec | None = None
        keepalive: int | None = None
        access: int | None = None
        hold: bool | None = None
        n_ant = len(self.model.antenna_ids)
        for p in m.params:
            if p.type == P.ReaderEventNotificationSpec:
                events.update(parse_event_spec(p))
            elif p.type == P.AntennaProperties:
                raise SpecError("AntennaProperties cannot be set (CanSetAntennaProperties is "
                                "false)", Status.P_UnsupportedParameter, p.type)
            elif p.type == P.AntennaConfiguration:
                ac = parse_antenna_configuration(p)
                if ac.antenna_id > n_ant:
                    raise SpecError(f"AntennaConfiguration: AntennaID {ac.antenna_id}; this "
                                    f"reader has 1..{n_ant} (0 = all)", Status.A_Invalid,
                                    p.type)
                self.model.reader_config(ac.settings, (0,))  # possible at all?
                configs.append(ac)
            elif p.type == P.ROReportSpec:
                report = parse_report_spec(p)
            elif p.type == P.AccessReportSpec:
                (access,) = p.unpack("!B")
                if access > 1:
                    raise SpecError(f"AccessReportTrigger {access}; allowed 0, 1",
                                    Status.A_OutOfRange, p.type)
            elif p.type == P.KeepaliveSpec:
                kt, interval = p.unpack("!BI")
                if kt > 1:
                    raise SpecError(f"KeepaliveTriggerType {kt}; allowed 0, 1",
                                    Status.A_OutOfRange, p.type)
                if kt == 1 and interval == 0:
                    raise SpecError("periodic keepalive of 0 ms", Status.A_OutOfRange, p.type)
                keepalive = int(interval) if kt == 1 else 0
            elif p.type in (P.GPOWriteData, P.GPIPortCurrentState):
                raise SpecError(f"{codec.name_of(p)}: this reader has no GPI or GPO ports",
                                Status.A_Invalid, p.type)
            elif p.type == P.EventsAndReports:
                (hb,) = p.unpack("!B")
                hold = bool(hb & 0x80)
            elif p.type == TYPE_CUSTOM:
                raise SpecError(f"{codec.name_of(p)} is not supported",
                                Status.M_UnsupportedParameter, p.type)
            else:
                raise SpecError(f"{codec.name_of(p)} not allowed in SET_READER_CONFIG",
                                Status.M_UnexpectedParameter, p.type)
        out: list[bytes] = []
        if reset:
            # factory defaults: no ROSpecs, default configuration
            if self.active is not None:
                out += self._end_rospec()
            self.rospecs.clear()
            self.waiting.clear()
            self._reset_config()
        self.events.update(events)
        for ac in configs:
            if ac.antenna_id == 0:
                self.antenna_configs = {0: ac}
            else:
                self.antenna_configs[ac.antenna_id] = ac
        if report is not None:
            self.default_report = report
        if keepalive is not None:
            self.keepalive_ms = keepalive
        if access is not None:
            self.access_report_trigger = int(access)
        if hold is not None:
            self.hold_events = hold
        return [self._reply(m, Msg.SET_READER_CONFIG_RESPONSE), *out]

    # ---- ROSpecs
    def _rospec_id(self, m: Message) -> int:
        self._no_params(m)
        (rid,) = m.unpack("!I")
        if rid != 0 and rid not in self.rospecs:
            raise SpecError(f"no ROSpec {rid}", Status.A_Invalid)
        return int(rid)

    def _ids(self, rid: int) -> list[int]:
        return list(self.rospecs) if rid == 0 else [rid]

    def _settings_for(self, a: AISpecDef) -> InventorySettings:
        n_ant = len(self.model.antenna_ids)
        ants = range(1, n_ant + 1) if 0 in a.antenna_ids else a.antenna_ids
        own = merge_antenna_settings(a.antenna_configs, ants)
        reader_level = [self._reader_settings(k) for k in ants]
        if any(r != reader_level[0] for r in reader_level):
            raise SpecError("the antennas of this AISpec were configured differently "
                            "(SET_READER_CONFIG); the simulated reader drives all alike",
                            Status.A_Invalid, P.AISpec)
        return own.over(reader_level[0])

    def _add_rospec(self, m: Message) -> list[bytes]:
        specs = m.find_all(P.ROSpec)
        if len(specs) != 1 or len(m.params) != 1:
            raise SpecError("ADD_ROSPEC carries exactly one ROSpec",
                            Status.M_MissingParameter if not specs
                            else Status.M_UnexpectedParameter)
        r = parse_rospec(specs[0], len(self.model.antenna_ids))
        if r.rospec_id in self.rospecs:
            raise SpecError(f"ROSpec {r.rospec_id} exists already", Status.A_Invalid, P.ROSpec)
        if len(self.rospecs) >= MAX_ROSPECS:
            raise SpecError(f"{MAX_ROSPECS} ROSpecs exist already (MaxNumROSpecs)",
                            Status.M_OverflowParameter, P.ROSpec)
        for a in r.aispecs:  # every AISpec must be something the reader can do
            self.model.reader_config(self._settings_for(a), a.antenna_ids)
        self.rospecs[r.rospec_id] = _ROSpec(r)
        return [self._reply(m, Msg.ADD_ROSPEC_RESPONSE)]

    def _enable_rospec(self, m: Message) -> list[bytes]:
        rid = self._rospec_id(m)
        out = [self._reply(m, Msg.ENABLE_ROSPEC_RESPONSE)]
        for i in self._ids(rid):
            r = self.rospecs[i]
            if r.state != DISABLED:
                continue
            r.state = INACTIVE
            s = r.spec
            if s.start_type == 1:
                self.clock_started = True
                if self.finished:
                    continue
                if self.active is None:
                    out += self._start(r)
                elif i not in self.waiting:
                    self.waiting.append(i)
            elif s.start_type == 2:
                self.clock_started = True
                if s.period_utc_us is not None:
                    first = s.period_utc_us / 1e6 + s.period_offset_ms / 1000.0
                else:
                    first = self.run.t_s + s.period_offset_ms / 1000.0
                r.first_start_s = r.next_start_s = max(first, self.run.t_s)
        return out

    def _start_rospec(self, m: Message) -> list[bytes]:
        rid = self._rospec_id(m)
        if rid == 0:
            raise SpecError("START_ROSPEC needs a ROSpecID (0 is not allowed)", Status.A_Invalid)
        r = self.rospecs[rid]
        if r.state == DISABLED:
            raise SpecError(f"ROSpec {rid} is disabled; ENABLE_ROSPEC it first",
                            Status.A_Invalid)
        if r.state == ACTIVE:
            raise SpecError(f"ROSpec {rid} is active already", Status.A_Invalid)
        if self.active is not None:
            raise SpecError(f"ROSpec {self.active.rospec.spec.rospec_id} is active; this "
                            "reader runs one ROSpec at a time", Status.A_Invalid)
        if self.finished:
            raise SpecError(f"the scenario's run ended at t = {self.model.duration_s:.3f} s; "
                            "reconnect for a new run", Status.A_Invalid)
        self.clock_started = True
        return [self._reply(m, Msg.START_ROSPEC_RESPONSE), *self._start(r)]

    def _stop_rospec(self, m: Message) -> list[bytes]:
        rid = self._rospec_id(m)
        if rid == 0:
            raise SpecError("STOP_ROSPEC needs a ROSpecID (0 is not allowed)", Status.A_Invalid)
        if self.active is None or self.active.rospec.spec.rospec_id != rid:
            raise SpecError(f"ROSpec {rid} is not active", Status.A_Invalid)
        return [self._reply(m, Msg.STOP_ROSPEC_RESPONSE), *self._end_rospec()]

    def _disable_rospec(self, m: Message) -> list[bytes]:
        rid = self._rospec_id(m)
        out = [self._reply(m, Msg.DISABLE_ROSPEC_RESPONSE)]
        for i in self._ids(rid):
            out += self._disable(i)
        return out

    def _disable(self, i: int) -> list[bytes]:
        out: list[bytes] = []
        if self.active is not None and self.active.rospec.spec.rospec_id == i:
            out += self._end_rospec()
        r = self.rospecs[i]
        r.state, r.next_start_s = DISABLED, None
        if i in self.waiting:
            self.waiting.remove(i)
        return out

    def _delete_rospec(self, m: Message) -> list[bytes]:
        rid = self._rospec_id(m)
        out = [self._reply(m, Msg.DELETE_ROSPEC_RESPONSE)]
        for i in self._ids(rid):
            out += self._disable(i)
            del self.rospecs[i]
        return out

    def _get_rospecs(self, m: Message) -> list[bytes]:
        self._no_params(m)
        specs = [rospec_param(r.spec, r.state) for r in self.rospecs.values()]
        return [self._reply(m, Msg.GET_ROSPECS_RESPONSE, params=specs)]

    # ---- access specs: refused (the simulated tags have no memory to access)
    def _add_accessspec(self, m: Message) -> list[bytes]:
        raise SpecError("AccessSpecs are not simulated (MaxNumAccessSpecs 0)",
                        Status.M_OverflowParameter, P.AccessSpec)

    def _accessspec_id(self, m: Message, resp: int) -> list[bytes]:
        self._no_params(m)
        (aid,) = m.unpack("!I")
        if aid != 0:
            raise SpecError(f"no AccessSpec {aid} (this reader holds none)", Status.A_Invalid)
        return [self._reply(m, resp)]

    def _get_accessspecs(self, m: Message) -> list[bytes]:
        self._no_params(m)
        return [self._reply(m, Msg.GET_ACCESSSPECS_RESPONSE)]

    # ---- reports, events, connection
    def _get_report(self, m: Message) -> list[bytes]:
        self._no_params(m)
        out = self._flush(self.report.n, first_id=m.msg_id)
        return out or [self._msg(Msg.RO_ACCESS_REPORT, msg_id=m.msg_id, version=m.version)]

    def _enable_events_and_reports(self, m: Message) -> list[bytes]:
        self._no_params(m)
        return []  # nothing is held: this reader does not keep reports across connections

    def _keepalive_ack(self, m: Message) -> list[bytes]:
        self.keepalive_acks += 1
        return []

    def _close_connection(self, m: Message) -> list[bytes]:
        self._no_params(m)
        out: list[bytes] = []
        if self.active is not None:
            out += self._end_rospec()
        self.closing = True
        return [*out, self._reply(m, Msg.CLOSE_CONNECTION_RESPONSE)]

    # ------------------------------------------------------------ running
    def _start(self, r: _ROSpec) -> list[bytes]:
        """Make ROSpec r active at the clock (SpecError, and nothing changed, if the reader
        cannot run one of its AISpecs with the reader-level settings of now)."""
        t = self.run.t_s
        cfgs = tuple(self.model.reader_config(self._settings_for(ai), ai.antenna_ids)
                     for ai in r.spec.aispecs)
        a = _Active(r, t, r.spec.report or self.default_report, cfgs=cfgs)
        for k, c in enumerate(cfgs):
            diff = differences(c, self.model.cfg0)
            if diff:
                self.notes.append(f"ROSpec {r.spec.rospec_id} AISpec {k + 1} differs from the "
                                  f"scenario's reader: {'; '.join(diff)}")
        r.state = ACTIVE
        self.active = a
        self.last_report_s = t
        out: list[bytes] = []
        if self.events.get(2):
            out.append(self._event(tlv(P.ROSpecEvent, "!BII", 0, r.spec.rospec_id, 0)))
        self._begin_aispec(a, 0, t)
        return out

    def _begin_aispec(self, a: _Active, k: int, t: float) -> None:
        a.ai_index, a.ai_start_s = k, t
        a.seen, a.unique = 0, set()
        a.last_seen_s = a.last_new_s = t
        rd = self.run.reader
        a.slots0 = np.array(rd.mac.slots, np.int64) if rd is not None and a.cfg == self.run.cfg \
            else np.zeros(3, np.int64)

    def _end_aispec(self, a: _Active) -> list[bytes]:
        out: list[bytes] = []
        if a.report.at_aispec_end:
            out += self._flush(self.report.n)
        ev = self.events.get(6) or self.events.get(7)
        if ev:
            subs: list[Param] = []
            if self.events.get(7) and self.run.reader is not None:
                d = np.array(self.run.reader.mac.slots, np.int64) - a.slots0
                subs.append(codec.tv(P.C1G2SingulationDetails, "!HH", min(int(d[2]), 0xFFFF),
                                     min(int(d[0]), 0xFFFF)))
            out.append(self._event(Param(P.AISpecEvent, struct.pack(
                "!BIH", 0, a.rospec.spec.rospec_id, a.ai_index + 1), tuple(subs))))
        return out

    def _end_rospec(self, aispec_done: bool = False) -> list[bytes]:
        """End the active ROSpec at the clock: the reports and events of its AISpec (unless
        `aispec_done`) and its own; then the next waiting ROSpec starts."""
        a = self.active
        if a is None:
            return []
        out = [] if aispec_done else self._end_aispec(a)
        if a.report.trigger != 0:
            out += self._flush(self.report.n)
        r = a.rospec
        r.state = INACTIVE
        self.active = None
        if r.spec.start_type == 2 and r.spec.period_ms and r.first_start_s is not None:
            period = r.spec.period_ms / 1000.0
            k = math.floor((self.run.t_s - r.first_start_s) / period + _EPS) + 1
            r.next_start_s = r.first_start_s + k * period
        if self.events.get(2):
            out.append(self._event(tlv(P.ROSpecEvent, "!BII", 1, r.spec.rospec_id, 0)))
        while self.waiting and not self.finished and self.active is None:
            nxt = self.rospecs.get(self.waiting.pop(0))
            if nxt is not None and nxt.state == INACTIVE:
                out += self._try_start(nxt)
        return out

    def _try_start(self, r: _ROSpec) -> list[bytes]:
        """Start a ROSpec on a trigger (no client request to answer): a ROSpec that cannot
        run stays inactive, with a ReaderExceptionEvent when those are enabled."""
        try:
            return self._start(r)
        except SpecError as exc:
            r.next_start_s = None
            if not self.events.get(4):
                return []
            text = f"ROSpec {r.spec.rospec_id} not started: {exc.description}".encode()
            return [self._event(Param(P.ReaderExceptionEvent,
                                      struct.pack("!H", len(text)) + text,
                                      (codec.tv(P.ROSpecID, "!I", r.spec.rospec_id),)))]

    def _flush(self, k: int, first_id: int | None = None) -> list[bytes]:
        """Up to k buffered TagReportData as RO_ACCESS_REPORT messages."""
        out: list[bytes] = []
        while k > 0 and self.report.n:
            m = min(k, MAX_TAGS_PER_MESSAGE)
            chunks = self.report.take(m)
            body = b"".join(chunks)
            mid = first_id if (first_id is not None and not out) else self._next_id()
            word = (self.version << 10) | Msg.RO_ACCESS_REPORT
            out.append(struct.pack("!HII", word, codec.HEADER_BYTES + len(body), mid) + body)
            self.n_tags_sent += m
            k -= m
        if out:
            self.n_reports_sent += 1
            self.last_report_s = self.run.t_s
        return out

    def _collect(self, a: _Active, batch: ReadBatch) -> list[bytes]:
        """Encode reads into the report buffer; count triggers send what is due."""
        if not len(batch):
            return []
        blob, size = encode_tag_reports(self.model, batch, a.report.content,
                                        a.rospec.spec.rospec_id, a.ai_index + 1,
                                        a.aispec.ipspec_id)
        self.report.add(blob, size, len(batch))
        out: list[bytes] = []
        n = a.report.count
        if n:
            while self.report.n >= n:
                out += self._flush(n)
        if self.report.n >= REPORT_BUFFER_MAX:
            out += self._flush(self.report.n)
        return out

    def _observe(self, a: _Active, batch: ReadBatch) -> int | None:
        """Index of the read at which the AISpec's N-tags trigger fires, or None; counts the
        reads up to it (tags seen, unique tags, times of the last and last new tag)."""
        o = a.aispec.observation
        cut: int | None = None
        if o is not None and o.kind == 0 and o.n_tags and o.n_tags - a.seen <= len(batch):
            cut = max(o.n_tags - a.seen, 1) - 1
        seen_now = set(a.unique)
        last_new: float | None = None
        tags = batch.tag.tolist()
        ts = batch.t_s.tolist()
        end = len(tags) if cut is None else cut + 1
        for i in range(end):
            if tags[i] not in seen_now:
                seen_now.add(tags[i])
                last_new = ts[i]
                if o is not None and o.kind == 3 and o.n_tags and len(seen_now) >= o.n_tags:
                    cut, end = i, i + 1
                    break
        a.unique = seen_now
        a.seen += end
        if end:
            a.last_seen_s = ts[end - 1]
        if last_new is not None:
            a.last_new_s = last_new
        return cut

    def _next_hop_s(self, a: _Active, t: float) -> float | None:
        """Time of the next channel change after t [s] when HoppingEvents are enabled."""
        if not self.events.get(0) or len(a.cfg.channels_hz) < 2:
            return None
        dwell = float(a.cfg.hop_dwell_s)
        return (math.floor(t / dwell + _EPS) + 1) * dwell

    def _hop_event(self, a: _Active, t_hop: float) -> bytes:
        """HoppingEvent announcing the channel from t_hop [s] on."""
        rd = self.model.new_reader(a.cfg) if self.run.reader is None else self.run.reader
        ch = rd.channel_index(np.array([t_hop + _EPS]))
        nxt = int(self.model.channel_index(a.cfg, ch)[0])
        return self._msg(Msg.READER_EVENT_NOTIFICATION, [event_data(
            int(round(t_hop * 1e6)), tlv(P.HoppingEvent, "!HH", 1, nxt))])

    def advance(self, t_target_s: float) -> list[bytes]:
        """Run simulated time to `t_target_s` [s] (at most the scenario's duration): the
        inventory of the active ROSpec, its triggers, reports and events."""
        out: list[bytes] = []
        if not self.clock_started or self.finished:
            return out
        dur = self.model.duration_s
        target = min(float(t_target_s), dur)
        guard = 0
        while self.run.t_s < target - _EPS and guard < 1_000_000:
            guard += 1
            t = self.run.t_s
            a = self.active
            if a is None:
                due = [r.next_start_s for r in self.rospecs.values()
                       if r.next_start_s is not None and r.state == INACTIVE]
                t_next = min([target, *due])
                self.run.idle(t_next)
                for r in list(self.rospecs.values()):
                    if (self.active is None and r.next_start_s is not None
                            and r.next_start_s <= self.run.t_s + _EPS):
                        r.next_start_s = None
                        out += self._try_start(r)
                continue
            stop = min(target, a.ro_stop_s(), a.ai_stop_s())
            if a.aispec.observation is not None:
                stop = min(stop, t + OBSERVATION_STEP_S)
            per = a.report.period_s
            if per:
                stop = min(stop, self.last_report_s + per)
            hop = self._next_hop_s(a, t)
            if hop is not None:  # the reads of a channel go between its HoppingEvents
                stop = min(stop, hop)
            stop = max(stop, t)
            batch = self.run.inventory(stop, a.cfg)
            cut = self._observe(a, batch)
            if cut is not None:
                batch = batch.take(cut + 1)
            self.run.commit(batch)
            out += self._collect(a, batch)
            now = self.run.t_s
            if hop is not None and now >= hop - _EPS and hop < self.model.duration_s - _EPS:
                out.append(self._hop_event(a, hop))
            if per and now >= self.last_report_s + per - _EPS:
                out += self._flush(self.report.n)
                self.last_report_s = now
            if now >= a.ro_stop_s() - _EPS:
                out += self._end_rospec()
            elif cut is not None or now >= a.ai_stop_s() - _EPS:
                out += self._end_aispec(a)
                if a.ai_index + 1 < len(a.rospec.spec.aispecs):
                    self._begin_aispec(a, a.ai_index + 1, now)
                else:  # all specs done: the ROSpec ends
                    out += self._end_rospec(aispec_done=True)
        if self.run.t_s >= dur - _EPS:
            self.finished = True
            out += self._end_rospec()
            for r in self.rospecs.values():
                r.next_start_s = None
            self.waiting.clear()
        return out


_HANDLERS: dict[int, Callable[[Session, Message], list[bytes]]] = {
    Msg.GET_SUPPORTED_VERSION: Session._get_supported_version,
    Msg.SET_PROTOCOL_VERSION: Session._set_protocol_version,
    Msg.GET_READER_CAPABILITIES: Session._get_capabilities,
    Msg.GET_READER_CONFIG: Session._get_config,
    Msg.SET_READER_CONFIG: Session._set_config,
    Msg.ADD_ROSPEC: Session._add_rospec,
    Msg.ENABLE_ROSPEC: Session._enable_rospec,
    Msg.START_ROSPEC: Session._start_rospec,
    Msg.STOP_ROSPEC: Session._stop_rospec,
    Msg.DISABLE_ROSPEC: Session._disable_rospec,
    Msg.DELETE_ROSPEC: Session._delete_rospec,
    Msg.GET_ROSPECS: Session._get_rospecs,
    Msg.ADD_ACCESSSPEC: Session._add_accessspec,
    Msg.DELETE_ACCESSSPEC: lambda s, m: s._accessspec_id(m, Msg.DELETE_ACCESSSPEC_RESPONSE),
    Msg.ENABLE_ACCESSSPEC: lambda s, m: s._accessspec_id(m, Msg.ENABLE_ACCESSSPEC_RESPONSE),
    Msg.DISABLE_ACCESSSPEC: lambda s, m: s._accessspec_id(m, Msg.DISABLE_ACCESSSPEC_RESPONSE),
    Msg.GET_ACCESSSPECS: Session._get_accessspecs,
    Msg.GET_REPORT: Session._get_report,
    Msg.ENABLE_EVENTS_AND_REPORTS: Session._enable_events_and_reports,
    Msg.KEEPALIVE_ACK: Session._keepalive_ack,
    Msg.CLOSE_CONNECTION: Session._close_connection,
}


def _impinj_header(subtype: int, fmt: str) -> list[tuple[str, str]]:
    """numpy fields of an Impinj custom parameter's header."""
    return [(f"h{subtype}_t", ">u2"), (f"h{subtype}_l", ">u2"), (f"h{subtype}_v", ">u4"),
            (f"h{subtype}_s", ">u4"), (f"v{subtype}", fmt)]


def encode_tag_reports(model: ScenarioReader, b: ReadBatch, c: ContentSelector, rospec_id: int,
                       spec_index: int, ipspec_id: int) -> tuple[bytes, int]:
    """TagReportData of every read (one per read, TagSeenCount 1), as one byte string of
    records of equal size; returns (bytes, record size)."""
    fields: list[tuple[str, str]] = [("type", ">u2"), ("len", ">u2"), ("epc_t", "u1"),
                                     ("epc", "V12")]
    tv_fields = [  # (enabled, name, TV type, numpy format)
        (c.rospec_id, "rospec", P.ROSpecID, ">u4"), (c.spec_index, "spec", P.SpecIndex, ">u2"),
        (c.ipspec_id, "ips", P.InventoryParameterSpecID, ">u2"),
        (c.antenna_id, "ant", P.AntennaID, ">u2"), (c.peak_rssi, "rssi", P.PeakRSSI, "i1"),
        (c.channel_index, "chan", P.ChannelIndex, ">u2"),
        (c.first_seen, "first", P.FirstSeenTimestampUTC, ">u8"),
        (c.last_seen, "last", P.LastSeenTimestampUTC, ">u8"),
        (c.seen_count, "count", P.TagSeenCount, ">u2"), (c.pc, "pc", P.C1G2PC, ">u2"),
        (c.crc, "crc", P.C1G2CRC, ">u2"), (c.access_spec_id, "acc", P.AccessSpecID, ">u4"),
    ]
    for on, name, _, fmt in tv_fields:
        if on:
            fields += [(name + "_t", "u1"), (name, fmt)]
    impinj = [(c.impinj_phase, Impinj.RFPhaseAngle, ">u2"),
              (c.impinj_peak_rssi, Impinj.PeakRSSI, ">i2"),
              (c.impinj_doppler, Impinj.RFDopplerFrequency, ">i2")]
    for on, sub, fmt in impinj:
        if on:
            fields += _impinj_header(sub, fmt)
    dt = np.dtype(fields)
    n = len(b)
    rec = np.zeros(n, dt)
    rec["type"] = P.TagReportData
    rec["len"] = dt.itemsize
    rec["epc_t"] = 0x80 | P.EPC96
    rec["epc"] = model.epcs[b.tag].view("V12").reshape(-1)
    values = {"rospec": rospec_id, "spec": spec_index, "ips": ipspec_id, "ant": b.antenna_id,
              "rssi": np.clip(np.round(b.rssi_cdbm / 100.0), -128, 127), "chan": b.channel_index,
              "first": b.t_us, "last": b.t_us, "count": 1, "pc": 0x3000,
              "crc": model.crc[b.tag], "acc": 0}
    for on, name, t, _ in tv_fields:
        if on:
            rec[name + "_t"] = 0x80 | t
            rec[name] = values[name]
    vals = {Impinj.RFPhaseAngle: b.phase_units,
            Impinj.PeakRSSI: np.clip(b.rssi_cdbm, -32768, 32767),
            Impinj.RFDopplerFrequency: b.doppler_16hz}
    for on, sub, _ in impinj:
        if on:
            rec[f"h{sub}_t"] = TYPE_CUSTOM
            rec[f"h{sub}_l"] = 14
            rec[f"h{sub}_v"] = VENDOR_IMPINJ
            rec[f"h{sub}_s"] = sub
            rec[f"v{sub}"] = vals[sub]
    return rec.tobytes(), dt.itemsize
