"""Soak of `testbed reader-server`: N clients run one long inventory each at --speed 0.

    python benchmarks/llrp_soak.py [--scenario side2side_s] [--minutes 10] [--clients 2]
                                   [--client own|sllurp] [--bound-mb 25]

The server runs as its own process (its memory measured alone, from /proc: VmRSS sampled
every 0.2 s, VmHWM at the end) with `--set duration_s=60*minutes`, so the simulated route
lasts that long; every client enables a ROSpec reporting every 200 tags and reads until the
End_of_ROSpec event. Checks, printed with the figures:

- no dropped report: every client received as many TagReportData as the server logged for
  its session (`session-NNN/reads.csv`), and the same reads as every other client (same
  scenario and seed: the same reads, timestamp for timestamp);
- bounded memory: the server's RSS after the end of simulated minute 1 grows by at most
  --bound-mb over the rest of the run.

Exits 1 when a check fails. Wall-clock figures are printed for information only.
"""

from __future__ import annotations

import argparse
import csv
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from sim.llrp.client import LLRPClient, rospec, status, tag_reports  # noqa: E402
from sim.llrp.codec import Msg, P, tlv  # noqa: E402


def _kb(pid: int, key: str) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1])
    return 0


class Progress:
    """The latest simulated time each client has seen [µs]."""

    def __init__(self, n: int):
        self.t_us = [0] * n
        self.end_us = [0] * n  # the End_of_ROSpec event's timestamp

    @property
    def minute(self) -> float:
        return min(self.t_us) / 60e6


def own_client(port: int, k: int, prog: Progress, out: dict) -> None:
    reads: list[tuple[str, int, int, int]] = []
    reports = 0
    with LLRPClient("127.0.0.1", port, timeout_s=60) as c:
        c.expect(Msg.READER_EVENT_NOTIFICATION)
        ev = tlv(P.ReaderEventNotificationSpec,
                 subs=[tlv(P.EventNotificationState, "!HB", 2, 0x80)])
        assert status(c.call(Msg.SET_READER_CONFIG, b"\x00", [ev]))[0] == 0
        assert status(c.call(Msg.ADD_ROSPEC, params=[rospec(1, report_n=200)]))[0] == 0
        assert status(c.call(Msg.ENABLE_ROSPEC, struct.pack("!I", 1)))[0] == 0
        while True:
            m = c.recv(timeout_s=120)
            if m is None:
                raise RuntimeError(f"client {k}: nothing for 120 s")
            if m.type == Msg.RO_ACCESS_REPORT:
                reports += 1
                for r in tag_reports(m):
                    reads.append((r["epc"], r["antenna"], r["first_seen_us"], r["phase_units"]))
                if reads:
                    prog.t_us[k] = reads[-1][2]
            d = m.find(P.ReaderEventNotificationData)
            if d is not None and d.find(P.ROSpecEvent) is not None and \
                    d.find(P.ROSpecEvent).fields[0] == 1:
                (prog.end_us[k],) = struct.unpack("!Q", d.find(P.UTCTimestamp).fields)
                break
        c.call(Msg.CLOSE_CONNECTION)
    out[k] = dict(reads=reads, reports=reports)


def sllurp_client(port: int, k: int, prog: Progress, out: dict) -> None:
    from sllurp.llrp import LLRPReaderClient, LLRPReaderConfig

    done = threading.Event()
    reads: list[tuple[str, int, int, int]] = []
    counter = {"reports": 0}
    cfg = LLRPReaderConfig(dict(
        antennas=[0], session=0, tag_population=16, impinj_search_mode=2,
        impinj_tag_content_selector={"EnableRFPhaseAngle": True, "EnablePeakRSSI": True,
                                     "EnableRFDopplerFrequency": False},
        tag_content_selector={"EnableAntennaID": True, "EnableFirstSeenTimestamp": True,
                              "EnableChannelIndex": True, "EnableTagSeenCount": True},
        event_selector={"ROSpecEvent": True}, keepalive_interval=0,
        frequencies={"HopTableId": 1, "ChannelList": [1], "Automatic": True}))
    rd = LLRPReaderClient("127.0.0.1", port, cfg, timeout=60)
    make = rd.llrp.getROSpec

    def every_200(force_new: bool = False):
        spec = make(force_new)
        spec["ROReportSpec"]["ROReportTrigger"] = "Upon_N_Tags_Or_End_Of_ROSpec"
        spec["ROReportSpec"]["N"] = 200
        return spec

    rd.llrp.getROSpec = every_200

    def on_tags(_r, tags):
        counter["reports"] += 1
        for t in tags:
            reads.append((t["EPC-96"].decode(), t["AntennaID"], t["FirstSeenTimestampUTC"],
                          t["ImpinjRFPhaseAngle"]))
        if reads:
            prog.t_us[k] = reads[-1][2]

    def on_event(_r, ev):
        if ev.get("ROSpecEvent", {}).get("EventType") == "End_of_ROSpec":
            prog.end_us[k] = ev.get("UTCTimestamp", {}).get("Microseconds", 0)
            done.set()

    rd.add_tag_report_callback(on_tags)
    rd.add_event_callback(on_event)
    rd.connect()
    if not done.wait(3600):
        raise RuntimeError(f"sllurp client {k}: the route did not end")
    rd.disconnect()
    rd.join(10)
    out[k] = dict(reads=reads, reports=counter["reports"])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="side2side_s")
    ap.add_argument("--minutes", type=float, default=10.0, help="simulated minutes")
    ap.add_argument("--clients", type=int, default=2)
    ap.add_argument("--client", choices=("own", "sllurp"), default="own")
    ap.add_argument("--keep", action="store_true", help="keep the server's session files")
    ap.add_argument("--bound-mb", type=float, default=25.0,
                    help="allowed RSS growth of the server after simulated minute 1 [MB]")
    a = ap.parse_args()
    import scenarios

    sc = scenarios.load_scenario(a.scenario)
    # the route stretched over the whole soak (slower robot): tags in view to the end
    speed_mps = sc.robot.speed_mps * sc.duration_s / (a.minutes * 60)
    tmp = Path(tempfile.mkdtemp(prefix="llrp_soak_"))
    cmd = [sys.executable, "-m", "sim.cli", "reader-server", a.scenario, "--port", "0",
           "--speed", "0", "--max-clients", str(a.clients), "--out", str(tmp / "server"),
           "--set", f"duration_s={a.minutes * 60}", "--set", f"robot.speed_mps={speed_mps}"]
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    srv = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           env=env)
    assert srv.stdout is not None
    line = srv.stdout.readline()
    if "127.0.0.1:" not in line:
        print(f"server did not start: {line}{srv.stderr.read() if srv.stderr else ''}")
        return 1
    port = int(line.split("127.0.0.1:", 1)[1].split(" ", 1)[0])
    prog = Progress(a.clients)
    samples: list[tuple[float, float, int]] = []  # (wall s, simulated minute, RSS kB)
    stop = threading.Event()
    t0 = time.monotonic()

    def sample() -> None:
        while not stop.is_set():
            samples.append((time.monotonic() - t0, prog.minute, _kb(srv.pid, "VmRSS")))
            time.sleep(0.2)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    results: dict[int, dict] = {}
    run = own_client if a.client == "own" else sllurp_client
    threads = [threading.Thread(target=run, args=(port, k, prog, results))
               for k in range(a.clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall = time.monotonic() - t0
    hwm_kb = _kb(srv.pid, "VmHWM")
    stop.set()
    sampler.join()
    srv.send_signal(2)
    rc = srv.wait(60)

    sim_min = min(prog.end_us) / 60e6
    ok = len(results) == a.clients and rc == 0 and sim_min >= a.minutes - 1e-6
    sessions = sorted((tmp / "server").glob("session-*"))
    logged = [sum(1 for _ in csv.reader(open(s / "reads.csv"))) - 1 for s in sessions]
    got = [len(results[k]["reads"]) for k in sorted(results)]
    same = all(results[k]["reads"] == results[0]["reads"] for k in results)
    no_drop = sorted(got) == sorted(logged) and same
    after1 = [r for _, m, r in samples if m >= 1.0]
    base_kb = after1[0] if after1 else 0
    growth_mb = (max(after1) - base_kb) / 1024 if after1 else float("nan")
    bounded = bool(after1) and growth_mb <= a.bound_mb
    print(f"llrp soak: {a.scenario} (robot at {speed_mps * 100:.2f} cm/s: the route over "
          f"{a.minutes:g} min), {a.clients} {a.client} clients, --speed 0: "
          f"{sim_min:.2f} simulated minutes each, last read at "
          f"{min(prog.t_us) / 60e6:.2f} min")
    for k in sorted(results):
        print(f"  client {k + 1}: {got[k]} tag reports in {results[k]['reports']} "
              f"RO_ACCESS_REPORTs")
    print(f"  server logged {logged} reads; clients identical: {same}; "
          f"no dropped report: {no_drop}")
    print(f"  server RSS: {base_kb / 1024:.1f} MB after minute 1, max after it "
          f"{max(after1) / 1024 if after1 else float('nan'):.1f} MB (growth {growth_mb:.1f} MB, "
          f"bound {a.bound_mb:g} MB: {'ok' if bounded else 'EXCEEDED'}), peak VmHWM "
          f"{hwm_kb / 1024:.1f} MB")
    per_min = {}
    for _, m, r in samples:
        per_min.setdefault(int(m), r)
    print("  RSS at the start of each simulated minute [MB]: "
          + " ".join(f"{per_min[k] / 1024:.0f}" for k in sorted(per_min)))
    print(f"  wall time {wall:.1f} s (information only; machine load varies)"
          + (f"; files in {tmp}" if a.keep else ""))
    if not a.keep:
        shutil.rmtree(tmp, ignore_errors=True)
    ok = ok and no_drop and bounded
    print("PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
