"""The LLRP TCP server: one `Session` (reader state machine) per client, on its own thread.

`ReaderServer(model, options).bind()` listens (loopback by default; a port in use is a
`ServerError` with one line to show), `serve()` accepts clients until `stop()` (safe from a
signal handler). Each connection drives its own copy of the robot's run: simulated time
follows the wall clock times `speed` once the client arms its first ROSpec; with speed 0 it
moves on as fast as the client takes the reports, and only while a ROSpec is active or a
periodic start is pending. A connection beyond `max_clients` gets a ConnectionAttemptEvent
with a failure status and is closed. A stream that cannot be framed any more (length field
below 10 or above `max_message_bytes`) gets an ERROR_MESSAGE and its connection is closed;
every other bad message gets its LLRP error answer and the connection carries on. Nothing a
client sends reaches another client's session.
"""

from __future__ import annotations

import contextlib
import errno
import select
import socket
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from sim.llrp.codec import Framer, FramingError
from sim.llrp.run import RouteRun, RunError, ScenarioReader
from sim.llrp.session import Session

#: IANA port of LLRP.
LLRP_PORT = 5084
#: Wall-clock tick of a connection's loop [s] (pacing, keepalives, shutdown checks).
TICK_S = 0.05
#: Simulated time per step with speed 0 [s].
FAST_STEP_S = 0.5


class ServerError(RuntimeError):
    """The server cannot start (port in use, bad address); the message is one line."""


@dataclass(frozen=True)
class ServerOptions:
    """host, port (0: any free port); speed: simulated seconds per wall second (0: as fast
    as the client consumes); max_clients: connections at once; out_dir: where each
    connection's `session-NNN/` folder goes (None: no files); max_message_bytes: the longest
    message a client may send; send_timeout_s: a client that takes nothing for this long is
    disconnected."""

    host: str = "127.0.0.1"
    port: int = LLRP_PORT
    speed: float = 1.0
    max_clients: int = 2
    out_dir: Path | None = None
    max_message_bytes: int = 1 << 20
    send_timeout_s: float = 60.0


@dataclass
class ConnectionStats:
    """What one connection did."""

    number: int
    peer: str
    tags_sent: int = 0
    reports_sent: int = 0
    reads_logged: int = 0
    sim_s: float = 0.0
    reason: str = ""


@dataclass
class ServerStats:
    """What the server did (all connections, the refused ones counted apart)."""

    connections: list[ConnectionStats] = field(default_factory=list)
    refused: int = 0


class ReaderServer:
    """Serves a `ScenarioReader` over LLRP (see the module doc)."""

    def __init__(self, model: ScenarioReader, options: ServerOptions,
                 log: TextIO | None = None):
        self.model = model
        self.options = options
        self.stats = ServerStats()
        self._log = log if log is not None else sys.stderr
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._threads: list[threading.Thread] = []
        self._active: dict[int, socket.socket] = {}
        self._sock: socket.socket | None = None
        self._wake_r, self._wake_w = socket.socketpair()
        self._next_number = self._first_session_number()

    @property
    def n_connected(self) -> int:
        """Clients connected now."""
        with self._lock:
            return len(self._active)

    @property
    def next_session_number(self) -> int:
        """The number the next accepted connection's `session-NNN` folder gets."""
        return self._next_number

    # ------------------------------------------------------------ lifecycle
    def _first_session_number(self) -> int:
        out = self.options.out_dir
        if out is None or not out.is_dir():
            return 1
        nums = [int(p.name.split("-", 1)[1]) for p in out.glob("session-*")
                if p.name.split("-", 1)[1].isdigit()]
        return max(nums, default=0) + 1

    def bind(self) -> tuple[str, int]:
        """Listen; returns the (host, port) bound. ServerError on a port in use etc."""
        o = self.options
        try:
            infos = socket.getaddrinfo(o.host, o.port, type=socket.SOCK_STREAM)
        except socket.gaierror as exc:
            raise ServerError(f"cannot listen on {o.host!r}: {exc.strerror}") from None
        family, _, _, _, addr = infos[0]
        s = socket.socket(family, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(addr)
            s.listen(16)
        except OSError as exc:
            s.close()
            if exc.errno == errno.EADDRINUSE:
                raise ServerError(f"port {o.port} on {o.host} is in use; choose another "
                                  "with --port (0 picks a free one)") from None
            if exc.errno == errno.EACCES:
                raise ServerError(f"port {o.port} on {o.host} needs privileges; choose "
                                  "one above 1023 with --port") from None
            raise ServerError(f"cannot listen on {o.host}:{o.port}: "
                              f"{exc.strerror or exc}") from None
        self._sock = s
        host, port = s.getsockname()[:2]
        return str(host), int(port)

    def stop(self) -> None:
        """Stop accepting, close every connection politely (safe from a signal handler)."""
        self._stop.set()
        with contextlib.suppress(OSError):
            self._wake_w.send(b"x")

    def serve(self, on_ready: Callable[[], None] | None = None) -> ServerStats:
        """Accept clients until `stop()`; then wait for the connections to close."""
        if self._sock is None:
            self.bind()
        assert self._sock is not None
        if on_ready is not None:
            on_ready()
        try:
            while not self._stop.is_set():
                r, _, _ = select.select([self._sock, self._wake_r], [], [], 0.5)
                if self._sock in r:
                    try:
                        conn, addr = self._sock.accept()
                    except OSError:
                        continue
                    self._admit(conn, addr)
                self._threads = [t for t in self._threads if t.is_alive()]
        finally:
            self._sock.close()
            deadline = time.monotonic() + 10.0
            for t in list(self._threads):
                t.join(max(0.0, deadline - time.monotonic()))
            with self._lock:
                for s in self._active.values():  # still sending after 10 s: cut them off
                    with contextlib.suppress(OSError):
                        s.shutdown(socket.SHUT_RDWR)
            for t in list(self._threads):
                t.join(2.0)
            self._wake_r.close()
            self._wake_w.close()
        return self.stats

    def _say(self, text: str) -> None:
        with contextlib.suppress(OSError, ValueError):
            print(f"reader-server: {text}", file=self._log, flush=True)

    def _admit(self, conn: socket.socket, addr: Any) -> None:
        peer = f"{addr[0]}:{addr[1]}"
        with self._lock:
            full = len(self._active) >= self.options.max_clients
            number = 0 if full else self._next_number
            if not full:
                self._next_number += 1
                self._active[number] = conn
        if full:
            self.stats.refused += 1
            self._say(f"refused {peer}: {self.options.max_clients} clients connected already")
            try:
                conn.settimeout(2.0)
                conn.sendall(b"".join(Session(self.model, RouteRun(self.model))
                                      .greeting(accepted=False)))
            except OSError:
                pass
            finally:
                conn.close()
            return
        st = ConnectionStats(number, peer)
        self.stats.connections.append(st)
        t = threading.Thread(target=self._connection, args=(conn, st),
                             name=f"llrp-session-{number}", daemon=True)
        self._threads.append(t)
        t.start()

    # ------------------------------------------------------------ one connection
    def _connection(self, conn: socket.socket, st: ConnectionStats) -> None:
        o = self.options
        session: Session | None = None
        try:
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.settimeout(o.send_timeout_s)
            log_dir = o.out_dir / f"session-{st.number:03d}" if o.out_dir is not None else None
            try:
                run = RouteRun(self.model, log_dir)
            except RunError as exc:
                st.reason = str(exc)
                self._say(f"session {st.number} ({st.peer}) not started: {exc}")
                return
            session = Session(self.model, run)
            self._say(f"session {st.number} from {st.peer}"
                      + (f" -> {log_dir}" if log_dir is not None else ""))
            st.reason = self._loop(conn, session, st.number)
        except OSError as exc:  # the client went away or stopped reading (send timeout)
            st.reason = f"connection lost: {exc.strerror or type(exc).__name__}"
        except Exception as exc:  # a bug must not take the server down: log it, drop the client
            st.reason = f"internal error: {type(exc).__name__}: {exc}"
            self._say(f"session {st.number}: {st.reason}")
        finally:
            if session is not None:
                session.close()
                st.tags_sent = session.n_tags_sent
                st.reports_sent = session.n_reports_sent
                st.reads_logged = session.run.n_logged
                st.sim_s = session.t_s
            with contextlib.suppress(OSError):
                conn.close()
            with self._lock:
                self._active.pop(st.number, None)
            self._say(f"session {st.number} closed ({st.reason}): {st.tags_sent} tag reports "
                      f"in {st.reports_sent} reports over {st.sim_s:.1f} s simulated")

    def _loop(self, conn: socket.socket, session: Session, number: int) -> str:
        """Serve one connection; returns why it ended."""
        o = self.options
        framer = Framer(o.max_message_bytes)
        send = conn.sendall
        send(b"".join(session.greeting()))
        anchor: tuple[float, float] | None = None  # (wall, simulated) when the clock started
        next_keepalive: float | None = None
        while True:
            if self._stop.is_set():
                send(b"".join(session.farewell()))
                return "server stopped"
            now = time.monotonic()
            running = session.clock_started and not session.finished
            if o.speed == 0 and session.wants_time:
                timeout = 0.0
            elif o.speed > 0 and running:
                timeout = TICK_S
            else:
                timeout = 4 * TICK_S
            ka = session.keepalive_interval_s
            if ka is None:
                next_keepalive = None
            elif next_keepalive is None:
                next_keepalive = now + ka
            if next_keepalive is not None:
                timeout = max(0.0, min(timeout, next_keepalive - now))
            readable, _, _ = select.select([conn], [], [], timeout)
            if readable:
                try:
                    data = conn.recv(1 << 16)
                except (ConnectionResetError, TimeoutError):
                    return "connection reset"
                if not data:
                    return "client closed"
                framer.feed(data)
                out: list[bytes] = []
                try:
                    for frame in framer.frames():
                        out += session.receive(frame)
                        if session.closing:
                            break
                except FramingError as exc:
                    send(b"".join(out + session.framing_error(exc)))
                    return f"unframable stream: {exc.description}"
                if out:
                    send(b"".join(out))
                if session.closing:
                    return "CLOSE_CONNECTION"
            if session.clock_started and not session.finished:
                if o.speed > 0:
                    if anchor is None:
                        anchor = (time.monotonic(), session.t_s)
                    target = anchor[1] + (time.monotonic() - anchor[0]) * o.speed
                    out = session.advance(target)
                elif session.wants_time:
                    out = session.advance(session.t_s + FAST_STEP_S)
                else:
                    out = []
                if out:
                    send(b"".join(out))
            while session.notes:
                self._say(f"session {number}: {session.notes.pop(0)}")
            if next_keepalive is not None and time.monotonic() >= next_keepalive:
                send(session.keepalive())
                next_keepalive = time.monotonic() + (session.keepalive_interval_s or 1.0)
