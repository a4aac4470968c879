"""LLRP binary codec: messages and parameters as bytes, in and out. No sockets, no state.

The binary encoding of LLRP 1.0.1 and 1.1 (EPCglobal), all integers big-endian:

- message: u16 = 3 reserved bits | 3-bit version | 10-bit type, u32 length of the whole
  message (header included, so at least 10), u32 message ID, then the body. A custom message
  (type 1023) carries u32 vendor (IANA enterprise number) and u8 subtype before its body.
- TLV parameter: u16 = 6 reserved bits | 10-bit type (128..1023), u16 length of the whole
  parameter (header included), its fixed fields, then its sub-parameters. A custom parameter
  (type 1023) carries u32 vendor and u32 subtype before its fields.
- TV parameter: u8 = 1 | 7-bit type (1..127), then a value of a length fixed by the type;
  no sub-parameters. TV parameters appear in reports and notifications.

A body is split into fixed fields and sub-parameters by the per-type field lengths below (some
depend on a count inside the fields). Parameters this codec does not know the layout of are
kept opaque: their whole body is `fields`, with no sub-parameters. Malformed input raises
`CodecError`, which carries the LLRP status code a reader answers it with. The type numbers
and status codes themselves: `sim.llrp.numbers`.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field

# the protocol's numbers, re-exported: this module's names before sim.llrp.numbers
from sim.llrp.numbers import TYPE_CUSTOM as TYPE_CUSTOM
from sim.llrp.numbers import VENDOR_IMPINJ as VENDOR_IMPINJ
from sim.llrp.numbers import VERSION_1_0_1 as VERSION_1_0_1
from sim.llrp.numbers import VERSION_1_1 as VERSION_1_1
from sim.llrp.numbers import Impinj as Impinj
from sim.llrp.numbers import ImpinjMsg as ImpinjMsg
from sim.llrp.numbers import Msg as Msg
from sim.llrp.numbers import P as P
from sim.llrp.numbers import Status as Status

#: Length of a message header [bytes] (a custom message's is 15).
HEADER_BYTES = 10


class CodecError(ValueError):
    """Bytes that are not a well-formed LLRP message or parameter.

    status: the LLRP status code to answer with; param_type: the parameter at fault, if any.
    """

    def __init__(self, description: str, status: int = Status.M_ParameterError,
                 param_type: int | None = None):
        super().__init__(description)
        self.description = description
        self.status = int(status)
        self.param_type = param_type


# ---------------------------------------------------------------- field lengths

#: Value length [bytes] of each TV parameter.
TV_LENGTH: dict[int, int] = {
    1: 2, 2: 8, 3: 8, 4: 8, 5: 8, 6: 1, 7: 2, 8: 2, 9: 4, 10: 2, 11: 2, 12: 2, 13: 12, 14: 2,
    15: 2, 16: 4, 17: 2, 18: 4, 19: 2, 20: 2,
}

LengthRule = int | Callable[[bytes], int]


def _counted(count_at: int, count_fmt: str, head: int, item_bytes: int) -> Callable[[bytes], int]:
    """Fields of `head` bytes plus `count` items of `item_bytes`, the count a `count_fmt`
    integer at byte `count_at`."""
    size = struct.calcsize(count_fmt)

    def rule(body: bytes) -> int:
        if len(body) < count_at + size:
            return head  # too short: the caller reports it
        (n,) = struct.unpack_from(count_fmt, body, count_at)
        return head + n * item_bytes

    return rule


def _bits(count_at: int, head: int) -> Callable[[bytes], int]:
    """Fields of `head` bytes plus a bit array whose bit count is a u16 at `count_at`."""

    def rule(body: bytes) -> int:
        if len(body) < count_at + 2:
            return head
        (n,) = struct.unpack_from("!H", body, count_at)
        return head + (n + 7) // 8

    return rule


#: Fixed-field length of each TLV parameter whose layout is known (fields, then sub-parameters).
TLV_FIELDS: dict[int, LengthRule] = {
    P.UTCTimestamp: 8, P.Uptime: 8,
    P.GeneralDeviceCapabilities: _counted(12, "!H", 14, 1),
    P.MaximumReceiveSensitivity: 2, P.ReceiveSensitivityTableEntry: 4,
    P.PerAntennaAirProtocol: _counted(2, "!H", 4, 1), P.GPIOCapabilities: 4,
    P.LLRPCapabilities: 24, P.RegulatoryCapabilities: 4, P.UHFBandCapabilities: 0,
    P.TransmitPowerLevelTableEntry: 4, P.FrequencyInformation: 1,
    P.FrequencyHopTable: _counted(2, "!H", 4, 4), P.FixedFrequencyTable: _counted(0, "!H", 2, 4),
    P.PerAntennaReceiveSensitivityRange: 6, P.RFSurveyFrequencyCapabilities: 8,
    P.ROSpec: 6, P.ROBoundarySpec: 0, P.ROSpecStartTrigger: 1, P.PeriodicTriggerValue: 8,
    P.GPITriggerValue: 7, P.ROSpecStopTrigger: 5, P.AISpec: _counted(0, "!H", 2, 2),
    P.AISpecStopTrigger: 5, P.TagObservationTrigger: 12, P.InventoryParameterSpec: 3,
    P.RFSurveySpec: 10, P.RFSurveySpecStopTrigger: 9, P.LoopSpec: 4,
    P.AccessSpec: 12, P.AccessSpecStopTrigger: 3, P.AccessCommand: 0, P.ClientRequestOpSpec: 2,
    P.LLRPConfigurationStateValue: 4, P.Identification: _counted(1, "!H", 3, 1),
    P.GPOWriteData: 3, P.KeepaliveSpec: 5, P.AntennaProperties: 5, P.AntennaConfiguration: 2,
    P.RFReceiver: 2, P.RFTransmitter: 6, P.GPIPortCurrentState: 4, P.EventsAndReports: 1,
    P.ROReportSpec: 3, P.TagReportContentSelector: 2, P.AccessReportSpec: 1,
    P.TagReportData: 0, P.EPCData: _bits(0, 2), P.RFSurveyReportData: 0,
    P.FrequencyRSSILevelEntry: 10, P.ReaderEventNotificationSpec: 0,
    P.EventNotificationState: 3, P.ReaderEventNotificationData: 0, P.HoppingEvent: 4,
    P.GPIEvent: 3, P.ROSpecEvent: 9, P.ReportBufferLevelWarningEvent: 1,
    P.ReportBufferOverflowErrorEvent: 0, P.ReaderExceptionEvent: _counted(0, "!H", 2, 1),
    P.RFSurveyEvent: 7, P.AISpecEvent: 7, P.AntennaEvent: 3, P.ConnectionAttemptEvent: 2,
    P.ConnectionCloseEvent: 0, P.SpecLoopEvent: 8,
    P.LLRPStatus: _counted(2, "!H", 4, 1), P.FieldError: 4, P.ParameterError: 4,
    P.C1G2LLRPCapabilities: 3, P.UHFC1G2RFModeTable: 0, P.UHFC1G2RFModeTableEntry: 28,
    P.C1G2InventoryCommand: 1, P.C1G2Filter: 1, P.C1G2TagInventoryMask: _bits(3, 5),
    P.C1G2TagInventoryStateAwareFilterAction: 2, P.C1G2TagInventoryStateUnawareFilterAction: 1,
    P.C1G2RFControl: 4, P.C1G2SingulationControl: 7,
    P.C1G2TagInventoryStateAwareSingulationAction: 1, P.C1G2TagSpec: 0,
    P.C1G2EPCMemorySelector: 1,
}

#: Parameters known by type whose bodies are kept whole (access operations: not supported).
TLV_OPAQUE: frozenset[int] = frozenset({
    P.C1G2TargetTag, P.C1G2Read, P.C1G2Write, P.C1G2Kill, P.C1G2Lock, P.C1G2LockPayload,
    P.C1G2BlockErase, P.C1G2BlockWrite, P.C1G2Recommission, P.C1G2BlockPermalock,
    P.C1G2GetBlockPermalockStatus, P.ClientRequestResponse,
    *range(349, 355), *range(360, 363),  # the C1G2 OpSpec results
})

#: Fixed-field length of the Impinj custom parameters used here, by subtype.
IMPINJ_FIELDS: dict[int, LengthRule] = {
    Impinj.RequestedData: 4, Impinj.SubRegulatoryRegion: 2, Impinj.InventorySearchMode: 2,
    Impinj.FixedFrequencyList: _counted(4, "!H", 6, 2), Impinj.TagReportContentSelector: 0,
    Impinj.EnableSerializedTID: 2, Impinj.EnableRFPhaseAngle: 2, Impinj.EnablePeakRSSI: 2,
    Impinj.EnableGPSCoordinates: 2, Impinj.RFPhaseAngle: 2, Impinj.PeakRSSI: 2,
    Impinj.EnableRFDopplerFrequency: 2, Impinj.RFDopplerFrequency: 2, Impinj.EnableTxPower: 2,
    Impinj.TxPower: 2,
}

#: Fixed-field length of each message body (then parameters); unknown types are opaque.
MSG_FIELDS: dict[int, int] = {
    Msg.GET_READER_CAPABILITIES: 1, Msg.GET_READER_CONFIG: 7, Msg.SET_READER_CONFIG: 1,
    Msg.CLOSE_CONNECTION_RESPONSE: 0, Msg.GET_READER_CAPABILITIES_RESPONSE: 0,
    Msg.GET_READER_CONFIG_RESPONSE: 0, Msg.SET_READER_CONFIG_RESPONSE: 0,
    Msg.CLOSE_CONNECTION: 0, Msg.ADD_ROSPEC: 0, Msg.DELETE_ROSPEC: 4, Msg.START_ROSPEC: 4,
    Msg.STOP_ROSPEC: 4, Msg.ENABLE_ROSPEC: 4, Msg.DISABLE_ROSPEC: 4, Msg.GET_ROSPECS: 0,
    Msg.ADD_ROSPEC_RESPONSE: 0, Msg.DELETE_ROSPEC_RESPONSE: 0, Msg.START_ROSPEC_RESPONSE: 0,
    Msg.STOP_ROSPEC_RESPONSE: 0, Msg.ENABLE_ROSPEC_RESPONSE: 0, Msg.DISABLE_ROSPEC_RESPONSE: 0,
    Msg.GET_ROSPECS_RESPONSE: 0, Msg.ADD_ACCESSSPEC: 0, Msg.DELETE_ACCESSSPEC: 4,
    Msg.ENABLE_ACCESSSPEC: 4, Msg.DISABLE_ACCESSSPEC: 4, Msg.GET_ACCESSSPECS: 0,
    Msg.CLIENT_REQUEST_OP: 0, Msg.GET_SUPPORTED_VERSION: 0, Msg.SET_PROTOCOL_VERSION: 1,
    Msg.ADD_ACCESSSPEC_RESPONSE: 0, Msg.DELETE_ACCESSSPEC_RESPONSE: 0,
    Msg.ENABLE_ACCESSSPEC_RESPONSE: 0, Msg.DISABLE_ACCESSSPEC_RESPONSE: 0,
    Msg.GET_ACCESSSPECS_RESPONSE: 0, Msg.CLIENT_REQUEST_OP_RESPONSE: 0,
    Msg.GET_SUPPORTED_VERSION_RESPONSE: 2, Msg.SET_PROTOCOL_VERSION_RESPONSE: 0,
    Msg.GET_REPORT: 0, Msg.RO_ACCESS_REPORT: 0, Msg.KEEPALIVE: 0,
    Msg.READER_EVENT_NOTIFICATION: 0, Msg.ENABLE_EVENTS_AND_REPORTS: 0, Msg.KEEPALIVE_ACK: 0,
    Msg.ERROR_MESSAGE: 0,
}

#: Fixed-field length of the Impinj custom messages used here, by subtype.
IMPINJ_MSG_FIELDS: dict[int, int] = {ImpinjMsg.ENABLE_EXTENSIONS: 4,
                                     ImpinjMsg.ENABLE_EXTENSIONS_RESPONSE: 0}

#: Deepest parameter nesting accepted (LLRP's deepest is about 8).
MAX_DEPTH = 16


# ---------------------------------------------------------------- data


@dataclass(frozen=True, slots=True)
class Param:
    """One LLRP parameter: type, fixed fields (raw bytes), sub-parameters.

    type 1..127 is TV (`fields` is the value, no sub-parameters), 128..1023 TLV; a custom
    parameter (type 1023) has `vendor` and `subtype`. `known` is False for a TLV parameter
    this codec has no layout for (then `fields` is its whole body).
    """

    type: int
    fields: bytes = b""
    subs: tuple[Param, ...] = ()
    vendor: int = 0
    subtype: int = 0
    known: bool = True

    def is_custom(self, vendor: int, subtype: int) -> bool:
        """A custom parameter of this vendor and subtype?"""
        return self.type == TYPE_CUSTOM and self.vendor == vendor and self.subtype == subtype

    def unpack(self, fmt: str, offset: int = 0) -> tuple:
        """`struct.unpack_from(fmt, fields, offset)`; too short fields raise CodecError."""
        need = offset + struct.calcsize(fmt)
        if len(self.fields) < need:
            raise CodecError(f"{name_of(self)}: {len(self.fields)} bytes of fields, need {need}",
                             Status.P_FieldError, self.type)
        return struct.unpack_from(fmt, self.fields, offset)

    def find(self, type_: int, vendor: int = 0, subtype: int = 0) -> Param | None:
        """First sub-parameter of a type (and vendor, subtype for custom ones), or None."""
        return first(self.subs, type_, vendor, subtype)

    def find_all(self, type_: int, vendor: int = 0, subtype: int = 0) -> list[Param]:
        """All sub-parameters of a type (and vendor, subtype for custom ones)."""
        return every(self.subs, type_, vendor, subtype)


@dataclass(frozen=True, slots=True)
class Message:
    """One LLRP message: type, ID, fixed fields (raw bytes), parameters.

    version 1 = LLRP 1.0.1, 2 = LLRP 1.1. A custom message (type 1023) has `vendor` and
    `subtype`. `known` is False for a message type this codec has no layout for.
    """

    type: int
    msg_id: int
    fields: bytes = b""
    params: tuple[Param, ...] = ()
    version: int = VERSION_1_0_1
    vendor: int = 0
    subtype: int = 0
    known: bool = True

    def unpack(self, fmt: str, offset: int = 0) -> tuple:
        """`struct.unpack_from(fmt, fields, offset)`; too short fields raise CodecError."""
        need = offset + struct.calcsize(fmt)
        if len(self.fields) < need:
            raise CodecError(f"message type {self.type}: {len(self.fields)} bytes of fields, "
                             f"need {need}", Status.M_FieldError)
        return struct.unpack_from(fmt, self.fields, offset)

    def find(self, type_: int, vendor: int = 0, subtype: int = 0) -> Param | None:
        """First parameter of a type (and vendor, subtype for custom ones), or None."""
        return first(self.params, type_, vendor, subtype)

    def find_all(self, type_: int, vendor: int = 0, subtype: int = 0) -> list[Param]:
        """All parameters of a type (and vendor, subtype for custom ones)."""
        return every(self.params, type_, vendor, subtype)


def first(params: Iterable[Param], type_: int, vendor: int = 0, subtype: int = 0) -> Param | None:
    """First of `params` of a type (and vendor, subtype), or None."""
    for p in params:
        if p.type == type_ and (type_ != TYPE_CUSTOM or (p.vendor, p.subtype) == (vendor, subtype)):
            return p
    return None


def every(params: Iterable[Param], type_: int, vendor: int = 0, subtype: int = 0) -> list[Param]:
    """All of `params` of a type (and vendor, subtype)."""
    return [p for p in params if p.type == type_
            and (type_ != TYPE_CUSTOM or (p.vendor, p.subtype) == (vendor, subtype))]


def name_of(p: Param) -> str:
    """A readable name of a parameter: its LLRP name, or 'Impinj<subtype name>'."""
    if p.type == TYPE_CUSTOM:
        if p.vendor == VENDOR_IMPINJ:
            try:
                return "Impinj" + Impinj(p.subtype).name
            except ValueError:
                pass
        return f"Custom(vendor {p.vendor}, subtype {p.subtype})"
    try:
        return P(p.type).name
    except ValueError:
        return f"parameter type {p.type}"


def msg_name(type_: int) -> str:
    """The LLRP name of a message type, or 'message type N'."""
    try:
        return Msg(type_).name
    except ValueError:
        return f"message type {type_}"


def tv(type_: int, fmt: str, *values: int | bytes) -> Param:
    """A TV parameter from a struct format and its values."""
    return Param(type_, struct.pack(fmt, *values))


def tlv(type_: int, fmt: str = "", *values: int | bytes, subs: Iterable[Param] = ()) -> Param:
    """A TLV parameter from a struct format, its values and sub-parameters."""
    return Param(type_, struct.pack(fmt, *values) if fmt else b"", tuple(subs))


def custom(vendor: int, subtype: int, fmt: str = "", *values: int | bytes,
           subs: Iterable[Param] = ()) -> Param:
    """A custom parameter (type 1023)."""
    return Param(TYPE_CUSTOM, struct.pack(fmt, *values) if fmt else b"", tuple(subs),
                 vendor, subtype)


# ---------------------------------------------------------------- encode


def encode_param(p: Param) -> bytes:
    """Bytes of one parameter (TV or TLV, sub-parameters included)."""
    if 0 < p.type < 128:
        want = TV_LENGTH.get(p.type)
        if want is None or len(p.fields) != want or p.subs:
            raise CodecError(f"TV parameter type {p.type}: value of {len(p.fields)} bytes "
                             f"(expected {want}), no sub-parameters allowed", param_type=p.type)
        return bytes((0x80 | p.type,)) + p.fields
    if not 128 <= p.type <= TYPE_CUSTOM:
        raise CodecError(f"parameter type {p.type} outside 1..1023", param_type=p.type)
    body = p.fields + b"".join(encode_param(s) for s in p.subs)
    if p.type == TYPE_CUSTOM:
        head = struct.pack("!HHII", p.type, 12 + len(body), p.vendor, p.subtype)
    else:
        head = struct.pack("!HH", p.type, 4 + len(body))
    if len(head) + len(body) > 0xFFFF:
        raise CodecError(f"{name_of(p)}: {len(head) + len(body)} bytes exceed the 65535 of "
                         "a TLV parameter", param_type=p.type)
    return head + body


def encode_message(m: Message) -> bytes:
    """Bytes of one message (header, fields, parameters)."""
    if not 0 <= m.version <= 7 or not 0 <= m.type <= TYPE_CUSTOM:
        raise CodecError(f"message version {m.version} / type {m.type} out of range")
    body = m.fields + b"".join(encode_param(p) for p in m.params)
    word = (m.version << 10) | m.type
    if m.type == TYPE_CUSTOM:
        return struct.pack("!HIIIB", word, 15 + len(body), m.msg_id, m.vendor, m.subtype) + body
    return struct.pack("!HII", word, HEADER_BYTES + len(body), m.msg_id) + body


# ---------------------------------------------------------------- decode


@dataclass(frozen=True, slots=True)
class Header:
    """A message header: version, type, total length [bytes], ID."""

    version: int
    type: int
    length: int
    msg_id: int
    reserved: int


def decode_header(data: bytes | bytearray | memoryview) -> Header:
    """The header of the message at the start of `data` (at least 10 bytes)."""
    if len(data) < HEADER_BYTES:
        raise CodecError(f"message header of {len(data)} bytes; need 10", Status.M_FieldError)
    word, length, msg_id = struct.unpack_from("!HII", data, 0)
    return Header((word >> 10) & 0x7, word & 0x3FF, length, msg_id, word >> 13)


def _field_len(rule: LengthRule, body: bytes) -> int:
    return rule if isinstance(rule, int) else rule(body)


def decode_params(data: bytes, depth: int = 0, top: bool = True) -> tuple[Param, ...]:
    """All parameters packed in `data` (which they must fill exactly)."""
    if depth > MAX_DEPTH:
        raise CodecError(f"parameters nested deeper than {MAX_DEPTH}")
    out: list[Param] = []
    i, n = 0, len(data)
    err = Status.M_ParameterError if top else Status.P_ParameterError
    while i < n:
        b0 = data[i]
        if b0 & 0x80:  # TV
            t = b0 & 0x7F
            size = TV_LENGTH.get(t)
            if size is None:
                raise CodecError(f"unknown TV parameter type {t} at byte {i}",
                                 Status.M_UnknownParameter if top else Status.P_UnknownParameter,
                                 t)
            if i + 1 + size > n:
                raise CodecError(f"TV parameter type {t} at byte {i} runs past its container",
                                 err, t)
            out.append(Param(t, bytes(data[i + 1:i + 1 + size])))
            i += 1 + size
            continue
        if i + 4 > n:
            raise CodecError(f"{n - i} stray bytes after the last parameter", err)
        word, length = struct.unpack_from("!HH", data, i)
        t, rsvd = word & 0x3FF, word >> 10
        if rsvd:
            raise CodecError(f"parameter type {t} at byte {i}: reserved bits set", err, t)
        head = 12 if t == TYPE_CUSTOM else 4
        if length < head or i + length > n:
            why = "shorter than its header" if length < head else "runs past its container"
            raise CodecError(f"parameter type {t} at byte {i}: length {length} ({why})", err, t)
        if t < 128:
            raise CodecError(f"TLV parameter with type {t} (TV range) at byte {i}", err, t)
        vendor = subtype = 0
        if t == TYPE_CUSTOM:
            vendor, subtype = struct.unpack_from("!II", data, i + 4)
        body = bytes(data[i + head:i + length])
        rule: LengthRule | None
        if t == TYPE_CUSTOM:
            rule = IMPINJ_FIELDS.get(subtype) if vendor == VENDOR_IMPINJ else None
        else:
            rule = TLV_FIELDS.get(t)
        if rule is None:
            known = t in TLV_OPAQUE
            out.append(Param(t, body, (), vendor, subtype, known=known))
        else:
            k = _field_len(rule, body)
            if k > len(body):
                raise CodecError(f"parameter type {t} at byte {i}: {len(body)} bytes, its fields "
                                 f"need {k}", Status.P_FieldError, t)
            subs = decode_params(body[k:], depth + 1, top=False) if k < len(body) else ()
            out.append(Param(t, body[:k], subs, vendor, subtype))
        i += length
    return tuple(out)


def decode_message(frame: bytes) -> Message:
    """One whole message (exactly its bytes) -> Message.

    A message type without a known layout comes back with `known` False and its whole body as
    `fields` (the caller answers M_UnsupportedMessage). Header problems (reserved bits, a
    length that is not the frame's) and malformed parameters raise CodecError.
    """
    h = decode_header(frame)
    if h.length != len(frame):
        raise CodecError(f"message length field {h.length} but {len(frame)} bytes",
                         Status.M_FieldError)
    if h.reserved:
        raise CodecError("reserved bits of the message header are set", Status.M_FieldError)
    vendor = subtype = 0
    start = HEADER_BYTES
    if h.type == TYPE_CUSTOM:
        if len(frame) < 15:
            raise CodecError("custom message shorter than its 15-byte header", Status.M_FieldError)
        vendor, subtype = struct.unpack_from("!IB", frame, HEADER_BYTES)
        start = 15
        k = IMPINJ_MSG_FIELDS.get(subtype) if vendor == VENDOR_IMPINJ else None
    else:
        k = MSG_FIELDS.get(h.type)
    body = bytes(frame[start:])
    if k is None:
        return Message(h.type, h.msg_id, body, (), h.version, vendor, subtype, known=False)
    if k > len(body):
        raise CodecError(f"{msg_name(h.type)}: {len(body)} bytes of body, its fields need {k}",
                         Status.M_FieldError)
    params = decode_params(body[k:]) if k < len(body) else ()
    return Message(h.type, h.msg_id, body[:k], params, h.version, vendor, subtype)


class FramingError(CodecError):
    """A stream that cannot be split into messages any more (its length field is unusable):
    the connection must be closed after answering."""

    def __init__(self, description: str, header: Header | None):
        super().__init__(description, Status.M_FieldError)
        self.header = header


@dataclass
class Framer:
    """Splits a byte stream into whole messages by their length fields.

    max_message_bytes: longest message accepted; a length field below 10 or above it makes
    the stream unusable (FramingError: the caller answers and closes the connection).
    """

    max_message_bytes: int = 1 << 20
    _buf: bytearray = field(default_factory=bytearray)

    def feed(self, data: bytes) -> None:
        """Append received bytes."""
        self._buf += data

    @property
    def pending(self) -> int:
        """Bytes received that are not a whole message yet."""
        return len(self._buf)

    def frames(self) -> Iterator[bytes]:
        """Whole messages received so far, in order (each exactly its bytes)."""
        while len(self._buf) >= HEADER_BYTES:
            h = decode_header(self._buf)
            if h.length < HEADER_BYTES or h.length > self.max_message_bytes:
                raise FramingError(
                    f"message length field {h.length}; allowed 10..{self.max_message_bytes}",
                    h)
            if len(self._buf) < h.length:
                return
            frame = bytes(self._buf[:h.length])
            del self._buf[:h.length]
            yield frame
