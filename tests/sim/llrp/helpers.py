"""Shared pieces of the LLRP tests: a short scenario, an in-process server, ROSpec drives."""

from __future__ import annotations

import contextlib
import io
import struct
import threading
from collections.abc import Iterator
from typing import Any

import numpy as np

import scenarios
from sim.llrp import codec
from sim.llrp.client import tag_reports
from sim.llrp.codec import Message, Msg, P, Param
from sim.llrp.run import ScenarioReader
from sim.llrp.server import ReaderServer, ServerOptions
from sim.llrp.session import Session

SCENARIO = "side2side_s"


def model_of(duration_s: float = 12.0, **overrides: Any) -> ScenarioReader:
    """The ScenarioReader of the short test scenario (overrides: dotted scenario fields)."""
    ov = {"duration_s": duration_s, **{k.replace("__", "."): v for k, v in overrides.items()}}
    return ScenarioReader(scenarios.load_scenario(SCENARIO, ov))


def direct_reads(model: ScenarioReader, t_end_s: float | None = None) -> Any:
    """The scenario's reads, by a reader advanced straight to the end (no LLRP)."""
    rd = model.new_reader(model.cfg0)
    return rd.advance(model.duration_s if t_end_s is None else t_end_s, model.poses)


@contextlib.contextmanager
def running_server(model: ScenarioReader, **opts: Any) -> Iterator[tuple[ReaderServer, int]]:
    """A ReaderServer on a free loopback port, serving on a thread; stopped on exit."""
    srv = ReaderServer(model, ServerOptions(port=0, **opts), log=io.StringIO())
    _, port = srv.bind()
    th = threading.Thread(target=srv.serve, daemon=True)
    th.start()
    try:
        yield srv, port
    finally:
        srv.stop()
        th.join(30)
        assert not th.is_alive(), "the server did not stop"


def frame(type_: int, fields: bytes = b"", params: tuple[Param, ...] = (), msg_id: int = 7,
          version: int = 1) -> bytes:
    """One encoded message."""
    return codec.encode_message(Message(type_, msg_id, fields, params, version))


def decode_all(frames: list[bytes]) -> list[Message]:
    return [codec.decode_message(f) for f in frames]


def status_code(m: Message) -> int:
    p = m.find(P.LLRPStatus)
    assert p is not None, f"{codec.msg_name(m.type)} without LLRPStatus"
    return int(struct.unpack_from("!H", p.fields)[0])


def run_session(s: Session, rospec: Param, steps_s: list[float] | None = None,
                start: bool = True) -> list[Message]:
    """Add and enable a ROSpec (Immediate start), run simulated time to the end in the given
    step sizes (default 0.7 s), return every message the session sent after ENABLE."""
    out = decode_all(s.receive(frame(Msg.ADD_ROSPEC, params=(rospec,))))
    assert status_code(out[0]) == 0, out
    rid = struct.unpack_from("!I", rospec.fields)[0]
    sent = decode_all(s.receive(frame(Msg.ENABLE_ROSPEC, struct.pack("!I", rid))))
    assert status_code(sent[0]) == 0
    if start and not s.clock_started:
        sent += decode_all(s.receive(frame(Msg.START_ROSPEC, struct.pack("!I", rid))))
    steps = iter(steps_s or [])
    guard = 0
    while not s.finished and guard < 10_000:
        guard += 1
        dt = next(steps, 0.7)
        sent += decode_all(s.advance(s.t_s + dt))
    return sent


def reads_of(messages: list[Message]) -> list[dict[str, Any]]:
    """Every TagReportData of the RO_ACCESS_REPORTs, in order."""
    out: list[dict[str, Any]] = []
    for m in messages:
        if m.type == Msg.RO_ACCESS_REPORT:
            out += tag_reports(m)
    return out


def tag_index(model: ScenarioReader) -> dict[str, int]:
    return {e.tobytes().hex(): k for k, e in enumerate(model.epcs)}


def as_arrays(model: ScenarioReader, reads: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    idx = tag_index(model)
    return {
        "t_us": np.array([r["first_seen_us"] for r in reads], np.int64),
        "tag": np.array([model.tag_ids[idx[r["epc"]]] for r in reads]),
        "antenna": np.array([model.antenna_ids[r["antenna"] - 1] for r in reads]),
        "channel_index": np.array([r["channel_index"] for r in reads], np.int64),
        "phase_units": np.array([r["phase_units"] for r in reads], np.int64),
        "rssi_cdbm": np.array([r["peak_rssi_cdbm"] for r in reads], np.int64),
        "doppler_16hz": np.array([r["doppler_16hz"] for r in reads], np.int64),
    }
