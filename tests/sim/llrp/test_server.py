"""The LLRP server on loopback TCP: malformed streams, isolation, client limits, keepalives,
pacing, output folders. The server runs on a thread of the test process."""

from __future__ import annotations

import contextlib
import socket
import struct
import threading
import time

import numpy as np
import pytest

from sim.llrp.cli import READER_SERVER_COMMAND
from sim.llrp.client import ClientError, LLRPClient, rospec, status, tag_reports
from sim.llrp.codec import Msg, P, Status, tlv
from sim.outputs.outdir import OutputDir, OutputError, read_marker
from tests.sim.llrp.helpers import direct_reads, frame, model_of, running_server


@pytest.fixture(scope="module")
def model():
    return model_of(6.0)


def _good_client_works(port: int) -> None:
    """A fresh client is greeted and gets its capabilities."""
    with LLRPClient("127.0.0.1", port) as c:
        g = c.expect(Msg.READER_EVENT_NOTIFICATION)
        ev = g.find(P.ReaderEventNotificationData).find(P.ConnectionAttemptEvent)
        assert struct.unpack("!H", ev.fields) == (0,)
        r = c.call(Msg.GET_READER_CAPABILITIES, b"\x00")
        assert r.type == Msg.GET_READER_CAPABILITIES_RESPONSE and status(r)[0] == 0


def _raw(port: int) -> socket.socket:
    s = socket.create_connection(("127.0.0.1", port), timeout=5)
    return s


def _recv_messages(s: socket.socket, wait_s: float = 1.0, n: int | None = None,
                   ) -> tuple[list, bool]:
    """Messages the server sent until it paused wait_s, closed, or n came; (messages, closed)."""
    from sim.llrp import codec

    fr = codec.Framer(max_message_bytes=1 << 30)
    out, closed = [], False
    s.settimeout(wait_s)
    while n is None or len(out) < n:
        try:
            data = s.recv(1 << 16)
        except TimeoutError:
            break
        except ConnectionResetError:
            closed = True
            break
        if not data:
            closed = True
            break
        fr.feed(data)
        out += [codec.decode_message(f) for f in fr.frames()]
    return out, closed


@pytest.fixture(scope="module")
def port(model):
    with running_server(model, max_clients=8) as (_, p):
        yield p


BAD_FRAMES = {
    # name: (bytes, expected message type and status, connection closed after)
    "unknown type": (frame(555), Msg.ERROR_MESSAGE, Status.M_UnsupportedMessage, False),
    "version 7": (frame(Msg.GET_READER_CAPABILITIES, b"\x00", version=7), Msg.ERROR_MESSAGE,
                  Status.M_UnsupportedVersion, False),
    "version 0": (frame(Msg.KEEPALIVE_ACK, version=0), Msg.ERROR_MESSAGE,
                  Status.M_UnsupportedVersion, False),
    "malformed body": (frame(Msg.ADD_ROSPEC)[:2] + struct.pack("!I", 14) + frame(1)[6:10]
                       + struct.pack("!HH", P.ROSpec, 300), Msg.ADD_ROSPEC_RESPONSE,
                       Status.M_ParameterError, False),
    "truncated fields": (frame(Msg.START_ROSPEC, b"\x01"), Msg.START_ROSPEC_RESPONSE,
                         Status.M_FieldError, False),
    "reader-only message": (frame(Msg.RO_ACCESS_REPORT), Msg.ERROR_MESSAGE,
                            Status.M_UnsupportedMessage, False),
    "oversize length": (struct.pack("!HII", (1 << 10) | 1, 0xFFFFFFFF, 7), Msg.ERROR_MESSAGE,
                        Status.M_FieldError, True),
    "length below header": (struct.pack("!HII", (1 << 10) | 1, 4, 7), Msg.ERROR_MESSAGE,
                            Status.M_FieldError, True),
}


@pytest.mark.parametrize("name", sorted(BAD_FRAMES))
def test_bad_frames_get_llrp_errors_and_the_next_client_is_served(port, name):
    data, kind, code, closes = BAD_FRAMES[name]
    s = _raw(port)
    greet, _ = _recv_messages(s, 5.0, n=1)
    assert greet and greet[0].type == Msg.READER_EVENT_NOTIFICATION
    s.sendall(data)
    got, _ = _recv_messages(s, 5.0, n=1)
    assert got, name
    m = got[0]
    assert m.type == kind and m.msg_id == 7, (name, m)
    st = m.find(P.LLRPStatus)
    assert struct.unpack_from("!H", st.fields)[0] == code, name
    if closes:  # the stream cannot be framed any more: the server hangs up
        more, closed = _recv_messages(s, 5.0)
        assert closed and not more, name
    else:  # the same connection carries on
        s.sendall(frame(Msg.GET_READER_CAPABILITIES, b"\x00", msg_id=8))
        more, closed = _recv_messages(s, 5.0, n=1)
        assert more and more[0].type == Msg.GET_READER_CAPABILITIES_RESPONSE and not closed
    s.close()
    _good_client_works(port)


def test_garbage_streams_never_stop_the_server(port):
    rng = np.random.default_rng(5)
    for k in range(12):
        s = _raw(port)
        n = int(rng.integers(1, 400))
        junk = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        if k % 3 == 0:  # a plausible header first, garbage after
            junk = struct.pack("!HII", (1 << 10) | int(rng.integers(0, 1024)), 10 + n, k) + junk
        try:
            s.sendall(junk)
            _recv_messages(s, 0.05)
        except OSError:
            pass
        if k % 2:
            s.close()  # half close mid-message, half after
        else:
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)
            s.close()
    _good_client_works(port)


def test_a_bad_stream_does_not_affect_another_client(model):
    # client A floods junk and broken frames while client B runs the whole route;
    # B receives exactly the scenario's reads
    raw = direct_reads(model)
    stop = threading.Event()

    def vandal(port: int) -> None:
        rng = np.random.default_rng(9)
        while not stop.is_set():
            try:
                s = _raw(port)
                for _ in range(20):
                    s.sendall(frame(int(rng.integers(0, 1024)), bytes(rng.integers(0, 256, 7,
                                                                        dtype=np.uint8))))
                s.sendall(struct.pack("!HII", (1 << 10) | 3, 0xFFFFFF00, 1))
                time.sleep(0.01)
                s.close()
            except OSError:
                pass

    with running_server(model, speed=0.0, max_clients=4) as (_, port):
        th = threading.Thread(target=vandal, args=(port,), daemon=True)
        th.start()
        try:
            with LLRPClient("127.0.0.1", port) as c:
                c.expect(Msg.READER_EVENT_NOTIFICATION)
                ev = tlv(P.ReaderEventNotificationSpec,
                         subs=[tlv(P.EventNotificationState, "!HB", 2, 0x80)])
                assert status(c.call(Msg.SET_READER_CONFIG, b"\x00", [ev]))[0] == 0
                assert status(c.call(Msg.ADD_ROSPEC, params=[rospec(1, report_n=50)]))[0] == 0
                assert status(c.call(Msg.ENABLE_ROSPEC, struct.pack("!I", 1)))[0] == 0
                reads = []
                while True:
                    m = c.recv(timeout_s=20)
                    assert m is not None, "the run did not end"
                    if m.type == Msg.RO_ACCESS_REPORT:
                        reads += tag_reports(m)
                    ro = m.find(P.ReaderEventNotificationData)
                    if ro is not None and ro.find(P.ROSpecEvent) is not None and \
                            ro.find(P.ROSpecEvent).fields[0] == 1:
                        break
        finally:
            stop.set()
            th.join(5)
    t_us = np.array([r["first_seen_us"] for r in reads])
    np.testing.assert_array_equal(t_us, np.round(raw.t_s * 1e6))
    np.testing.assert_array_equal([r["phase_units"] for r in reads],
                                  np.round(raw.phase_rad / (2 * np.pi) * 4096) % 4096)


def test_at_most_n_clients(model):
    with running_server(model, max_clients=1) as (srv, port):
        a = LLRPClient("127.0.0.1", port)
        a.expect(Msg.READER_EVENT_NOTIFICATION)
        b = _raw(port)
        got, closed = _recv_messages(b, 5.0)
        assert closed and len(got) == 1
        ev = got[0].find(P.ReaderEventNotificationData).find(P.ConnectionAttemptEvent)
        assert struct.unpack("!H", ev.fields) == (2,)  # a client connection already exists
        assert status(a.call(Msg.GET_READER_CAPABILITIES, b"\x02"))[0] == 0  # A unaffected
        a.close()
        deadline = time.monotonic() + 5
        while srv.n_connected and time.monotonic() < deadline:
            time.sleep(0.02)
        _good_client_works(port)
        assert srv.stats.refused == 1


def test_keepalives_and_close_connection(model):
    with running_server(model) as (_, port), LLRPClient("127.0.0.1", port) as c:
        c.expect(Msg.READER_EVENT_NOTIFICATION)
        ka = tlv(P.KeepaliveSpec, "!BI", 1, 100)
        assert status(c.call(Msg.SET_READER_CONFIG, b"\x00", [ka]))[0] == 0
        for _ in range(3):
            k = c.expect(Msg.KEEPALIVE, timeout_s=2.0)
            c.send(Msg.KEEPALIVE_ACK, msg_id=k.msg_id)
        r = c.call(Msg.CLOSE_CONNECTION)
        assert r.type == Msg.CLOSE_CONNECTION_RESPONSE and status(r)[0] == 0
        with pytest.raises(ClientError):
            while True:
                c.recv(timeout_s=3.0) or pytest.fail("the server kept the connection")


@pytest.mark.slow
def test_simulated_time_never_runs_ahead_of_the_wall_clock(model):
    speed = 2.0
    with running_server(model, speed=speed) as (_, port), LLRPClient("127.0.0.1", port) as c:
        c.expect(Msg.READER_EVENT_NOTIFICATION)
        assert status(c.call(Msg.ADD_ROSPEC, params=[rospec(1, report_trigger=1,
                                                            report_n=1)]))[0] == 0
        t0 = time.monotonic()
        assert status(c.call(Msg.ENABLE_ROSPEC, struct.pack("!I", 1)))[0] == 0
        latest = 0
        while time.monotonic() - t0 < 1.0:
            m = c.recv(timeout_s=0.2)
            if m is not None and m.type == Msg.RO_ACCESS_REPORT:
                wall = time.monotonic() - t0
                latest = max(r["first_seen_us"] for r in tag_reports(m))
                assert latest * 1e-6 <= speed * wall + 0.05
        assert latest > 0


def test_out_dir_is_an_output_folder_like_every_commands(tmp_path):
    """--out takes a new folder or an earlier reader-server output (sessions numbered after
    its own); a user's folder needs --force, which keeps its files."""
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    with pytest.raises(OutputError, match="not empty"):
        OutputDir(foreign, READER_SERVER_COMMAND)
    assert (foreign / "notes.txt").read_text() == "keep me"
    ours = tmp_path / "srv"
    with OutputDir(ours, READER_SERVER_COMMAND).in_place() as d:
        (d / "session-004").mkdir()
        (d / "session-004" / "reads.csv").write_text("timestamp_us\n")
    marker = read_marker(ours)
    assert marker is not None and marker["command"] == READER_SERVER_COMMAND
    assert "session-004/reads.csv" in marker["files"]
    OutputDir(ours, READER_SERVER_COMMAND)  # an earlier reader-server output: fine
    with OutputDir(foreign, READER_SERVER_COMMAND, force=True).in_place():
        pass
    assert (foreign / "notes.txt").read_text() == "keep me"
    model = model_of(1.0)
    from sim.llrp.server import ReaderServer, ServerOptions

    srv = ReaderServer(model, ServerOptions(port=0, out_dir=ours))
    assert srv.next_session_number == 5
