"""`testbed reader-server`: one-line errors (exit 2), loopback by default, clean shutdown on
SIGINT / SIGTERM with the session files finished."""

from __future__ import annotations

import os
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sim import cli
from sim.llrp import cli as llrp_cli
from sim.llrp.client import ClientError, LLRPClient, rospec, status
from sim.llrp.codec import Msg, P
from sim.outputs.outdir import read_marker


def test_port_in_use_is_one_line_and_exit_2(capsys, tmp_path):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        port = busy.getsockname()[1]
        out = tmp_path / "srv"
        rc = cli.main(["reader-server", "side2side_s", "--port", str(port), "--set",
                       "duration_s=2", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert "in use" in err[0] and str(port) in err[0] and "--port" in err[0]
    assert not out.exists()  # nothing written


@pytest.mark.parametrize("args, words", [
    (["--speed", "-1"], "--speed"),
    (["--port", "70000"], "--port"),
    (["--max-clients", "0"], "--max-clients"),
    (["no_such_scenario"], "no_such_scenario"),
    (["--set", "robot.nosuch=1"], "nosuch"),
])
def test_bad_options_are_one_line_and_exit_2(capsys, args, words):
    rc = llrp_cli.cli_main(args)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and words in err[0], err


def test_foreign_out_dir_is_refused(capsys, tmp_path):
    (tmp_path / "keep.txt").write_text("x")
    rc = llrp_cli.cli_main(["--port", "0", "--set", "duration_s=1", "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "not empty" in err[0] and "--force" in err[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.txt"]


def _start(tmp_path: Path, *args: str) -> tuple[subprocess.Popen, int, str]:
    p = subprocess.Popen([sys.executable, "-m", "sim.cli", "reader-server", "side2side_s",
                          "--port", "0", "--set", "duration_s=30", *args],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         cwd=tmp_path)
    assert p.stdout is not None
    line = p.stdout.readline()
    assert " on " in line, (line, p.stderr.read() if p.poll() is not None else "")
    addr = line.split(" on ", 1)[1].split(" ", 1)[0]
    host, port = addr.rsplit(":", 1)
    return p, int(port), host


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_stops_cleanly_and_finishes_the_files(tmp_path, sig):
    out = tmp_path / "srv"
    p, port, host = _start(tmp_path, "--out", str(out))
    try:
        assert host == "127.0.0.1"  # loopback by default
        with LLRPClient("127.0.0.1", port) as c:
            c.expect(Msg.READER_EVENT_NOTIFICATION)
            assert status(c.call(Msg.ADD_ROSPEC, params=[rospec(1, report_n=1)]))[0] == 0
            assert status(c.call(Msg.ENABLE_ROSPEC, struct.pack("!I", 1)))[0] == 0
            c.expect(Msg.RO_ACCESS_REPORT, timeout_s=15)
            os.kill(p.pid, sig)
            closing = None
            try:
                while closing is None:
                    m = c.recv(timeout_s=10)
                    assert m is not None, "no ConnectionCloseEvent"
                    d = m.find(P.ReaderEventNotificationData)
                    if d is not None and d.find(P.ConnectionCloseEvent) is not None:
                        closing = m
            except ClientError:
                pytest.fail("closed without a ConnectionCloseEvent")
        rc = p.wait(timeout=20)
    finally:
        if p.poll() is None:
            p.kill()
    assert rc == 0, p.stderr.read()
    d = out / "session-001"
    names = sorted(x.name for x in d.iterdir())
    assert "poses.tum" in names and "reads.csv" in names and not any(
        n.endswith(".part") for n in names)
    assert len((d / "reads.csv").read_text().splitlines()) > 1
    # the folder is marked like every command's output, listing the session's files
    m = read_marker(out)
    assert m is not None and m["command"] == "testbed reader-server"
    assert {"session-001/poses.tum", "session-001/reads.csv"} <= set(m["files"])


@pytest.mark.slow
def test_help_lists_the_command():
    r = subprocess.run([sys.executable, "-m", "sim.cli", "--help"], capture_output=True,
                       text=True, timeout=60)
    assert "reader-server" in r.stdout
    r = subprocess.run([sys.executable, "-m", "sim.cli", "reader-server", "--help"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "--speed" in r.stdout and "127.0.0.1" in r.stdout
    time.sleep(0)
