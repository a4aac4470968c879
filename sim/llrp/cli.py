"""`testbed reader-server [SCENARIO] [--port 5084] [--host 127.0.0.1] [--speed X] ...`

Serves the scenario's simulated reader over LLRP until Ctrl-C / SIGTERM. Prints, first, one
line `testbed reader-server: SCENARIO on HOST:PORT ...` (port 0 picks a free port: read it
there). Bad input (unknown scenario, bad option value, a port in use, an unusable --out)
prints one line on stderr and exits with status 2. `--out DIR` is an output folder like every
other command's (`sim.outputs.outdir`): a new or empty folder or an earlier reader-server
output (new sessions are numbered after its own); any other folder needs `--force`.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import signal
import sys
from pathlib import Path
from types import FrameType

import scenarios
from sim.clihelp import HelpFormatter
from sim.llrp.run import ScenarioReader
from sim.llrp.server import ReaderServer, ServerError, ServerOptions
from sim.outputs.outdir import OutputDir

EXIT_ERROR = 2
#: The marker command of `testbed reader-server --out` folders.
READER_SERVER_COMMAND = "testbed reader-server"


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="testbed reader-server", formatter_class=HelpFormatter,
        description="The scenario's simulated reader over LLRP 1.0.1/1.1 on TCP: reader "
                    "software talks to it as to a real reader (each client gets its own run "
                    "of the robot's route).")
    ap.add_argument("scenario", nargs="?", default=None,
                    help="built-in name or TOML path (default: the built-in default)")
    ap.add_argument("--port", type=int, default=5084, help="TCP port (default 5084, the LLRP "
                    "port; 0 picks a free one and prints it)")
    ap.add_argument("--host", default="127.0.0.1",
                    help="address to listen on (default 127.0.0.1: this machine only)")
    ap.add_argument("--speed", type=float, default=1.0,
                    help="simulated seconds per wall second (default 1; 0: as fast as the "
                         "client takes the reports)")
    ap.add_argument("--max-clients", type=int, default=2, metavar="N",
                    help="connections at once (default 2); more are refused")
    ap.add_argument("--out", type=Path, default=None, metavar="DIR",
                    help="write each connection's robot poses (TUM), reads, mounts and EPC map "
                         "to DIR/session-NNN/ (default: no files): a new or empty folder, or an "
                         "earlier reader-server output (new sessions numbered after its own)")
    ap.add_argument("--force", action="store_true",
                    help="write sessions into an --out folder that is not an earlier "
                         "reader-server output (its files are kept)")
    ap.add_argument("--set", action="append", metavar="KEY=VALUE", dest="overrides",
                    help="override a scenario field, dotted, TOML value (repeatable)")
    return ap


def _fail(text: str) -> int:
    print(f"testbed reader-server: {' '.join(text.split())}", file=sys.stderr)
    return EXIT_ERROR


def cli_main(argv: list[str] | None = None) -> int:
    """Entry point of `testbed reader-server`; returns the exit status."""
    a = build_parser().parse_args(argv)
    if not (math.isfinite(a.speed) and a.speed >= 0):
        return _fail(f"--speed {a.speed}: allowed a number >= 0 (0 = as fast as the client "
                     "consumes)")
    if not 0 <= a.port <= 65535:
        return _fail(f"--port {a.port}: allowed 0..65535")
    if a.max_clients < 1:
        return _fail(f"--max-clients {a.max_clients}: allowed 1 or more")

    try:
        scenario = scenarios.load_scenario(a.scenario, scenarios.parse_overrides(a.overrides))
        # checked before anything is written; the marker is written when serving starts
        target = None if a.out is None else OutputDir(
            a.out, READER_SERVER_COMMAND, force=a.force,
            inputs=[a.scenario] if a.scenario and os.path.exists(a.scenario) else [])
    except (ValueError, RuntimeError, OSError) as exc:
        return _fail(str(exc))
    opts = ServerOptions(host=a.host, port=a.port, speed=a.speed, max_clients=a.max_clients,
                         out_dir=target.path if target is not None else None)
    try:
        server = ReaderServer(ScenarioReader(scenario), opts)
        host, port = server.bind()  # a port in use fails here, before any file is written
    except (ServerError, ValueError, RuntimeError) as exc:
        return _fail(str(exc))
    except KeyboardInterrupt:
        print("testbed reader-server: interrupted", file=sys.stderr)
        return 130
    try:
        with target.in_place() if target is not None else contextlib.nullcontext():
            return _serve(server, scenario, a, host, port)
    except OSError as exc:  # the output folder became unwritable
        return _fail(str(exc))


def _serve(server: ReaderServer, scenario: scenarios.Scenario, a: argparse.Namespace, host: str,
           port: int) -> int:
    """Serve until stopped (SIGINT / SIGTERM); print the first and the last line."""
    opts = server.options

    def on_signal(signum: int, frame: FrameType | None) -> None:
        server.stop()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    speed = "as fast as clients consume" if a.speed == 0 else f"{a.speed:g}x wall time"
    print(f"testbed reader-server: {scenario.name} on {host}:{port} (LLRP), {speed}, "
          f"{scenario.duration_s:.1f} s route, at most {a.max_clients} clients"
          + (f", sessions in {opts.out_dir}" if opts.out_dir is not None else "")
          + "; Ctrl-C stops", flush=True)
    try:
        stats = server.serve()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    n = len(stats.connections)
    tags = sum(c.tags_sent for c in stats.connections)
    print(f"testbed reader-server: stopped; {n} sessions, {tags} tag reports sent, "
          f"{stats.refused} connections refused", flush=True)
    return 0
