"""A real LLRP client, sllurp, against `testbed reader-server` on loopback: an inventory with
Impinj phase reporting; its captured reads, turned into a reader log and imported with the
server's pose file (`python -m relock import`), localise to the estimates of the direct path
(`testbed run --pose-source gt`) of the same scenario and seed.

sllurp is GPL: it is a dev-extra dependency only, and this test skips without it.
"""

from __future__ import annotations

import csv
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

sllurp_llrp = pytest.importorskip("sllurp.llrp")

SCENARIO = "side2side_s"
DURATION_S = 40.0
PHASE_UNIT_RAD = 2 * np.pi / 4096  # one ImpinjRFPhaseAngle unit


def _serve(tmp: Path) -> tuple[subprocess.Popen, int]:
    p = subprocess.Popen([sys.executable, "-m", "sim.cli", "reader-server", SCENARIO,
                          "--set", f"duration_s={DURATION_S}", "--port", "0", "--speed", "0",
                          "--out", str(tmp / "server")],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert p.stdout is not None
    line = p.stdout.readline()
    assert "127.0.0.1:" in line, (line, p.poll())
    return p, int(line.split("127.0.0.1:", 1)[1].split(" ", 1)[0])


def _capture(port: int, gen2) -> tuple[list[dict], dict]:
    """Run sllurp's inventory to the end of the route with the scenario reader's own Gen2
    settings `gen2`; its tag reports and capabilities."""
    done = threading.Event()
    tags: list[dict] = []
    cfg = sllurp_llrp.LLRPReaderConfig(dict(
        antennas=[0],  # all antennas
        session=int(gen2.session[1]), tag_population=2 ** gen2.q_initial,
        mode_identifier=0,  # the scenario's own link (mode 0 of the reader's table)
        tx_power=0,  # sllurp's "maximum", the scenario's power
        impinj_search_mode=1 if gen2.target == "A" else 2,
        impinj_tag_content_selector={"EnableRFPhaseAngle": True, "EnablePeakRSSI": True,
                                     "EnableRFDopplerFrequency": True},
        tag_content_selector={
            "EnableROSpecID": False, "EnableSpecIndex": False,
            "EnableInventoryParameterSpecID": False, "EnableAntennaID": True,
            "EnableChannelIndex": True, "EnablePeakRSSI": True,
            "EnableFirstSeenTimestamp": True, "EnableLastSeenTimestamp": False,
            "EnableTagSeenCount": True, "EnableAccessSpecID": False},
        event_selector={"ROSpecEvent": True},
        keepalive_interval=0,
    ))
    reader = sllurp_llrp.LLRPReaderClient("127.0.0.1", port, cfg, timeout=10.0)
    make_spec = reader.llrp.getROSpec

    def every_200_tags(force_new: bool = False):  # sllurp's ROSpec, reporting every 200 tags
        spec = make_spec(force_new)
        spec["ROReportSpec"]["ROReportTrigger"] = "Upon_N_Tags_Or_End_Of_ROSpec"
        spec["ROReportSpec"]["N"] = 200
        return spec

    reader.llrp.getROSpec = every_200_tags
    reader.add_tag_report_callback(lambda _r, t: tags.extend(t))

    def on_event(_r, ev):
        if ev.get("ROSpecEvent", {}).get("EventType") == "End_of_ROSpec":
            done.set()

    reader.add_event_callback(on_event)
    reader.connect()
    try:
        assert done.wait(120), "the route did not end"
        caps = reader.llrp.capabilities
    finally:
        reader.disconnect()
        reader.join(10)
    return tags, caps


def _write_log(tags: list[dict], caps: dict, session: Path, path: Path) -> None:
    """sllurp's tag reports as an Impinj-style reader log (the columns relock imports)."""
    epc_tag = dict(csv.reader(open(session / "epcs.csv")))
    ant_name = dict(csv.reader(open(session / "antennas.csv")))
    info = caps["RegulatoryCapabilities"]["UHFBandCapabilities"]["FrequencyInformation"]
    table = info["FrequencyHopTable"][0] if info["Hopping"] else info["FixedFrequencyTable"]
    khz = table["Frequency"]
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["epc", "antenna_port", "timestamp_us", "phase_angle", "frequency_hz",
                    "peak_rssi_dbm"])
        for t in tags:
            assert t["TagSeenCount"] == 1
            epc = t["EPC-96"].decode()
            w.writerow([epc_tag[epc], ant_name[str(t["AntennaID"])],
                        t["FirstSeenTimestampUTC"],
                        repr(t["ImpinjRFPhaseAngle"] * PHASE_UNIT_RAD),
                        khz[t["ChannelIndex"] - 1] * 1000, t["ImpinjPeakRSSI"] / 100])


@pytest.mark.slow
def test_sllurp_capture_localises_like_the_direct_path(tmp_path):
    import scenarios
    from relock import cli as relock_cli
    from relock import locate
    from relock.calibration import PACKAGED_PATH_SCALE_SIGMA
    from relock.core import LocateConfig
    from relock.datasets import read_truth
    from relock.importer import read_mounts
    from relock.io import read_estimates, read_read_table
    from sim import cli as sim_cli
    from sim import testbed
    from sim.settings import methods as sim_methods
    from sim.testbed.localise import known_sides, side_prior

    sc = scenarios.load_scenario(SCENARIO, {"duration_s": DURATION_S})
    server, port = _serve(tmp_path)
    try:
        tags, caps = _capture(port, sc.reader.gen2)
        server.send_signal(2)  # SIGINT: finish the session files and stop
        assert server.wait(30) == 0, server.stderr.read() if server.stderr else ""
    finally:
        if server.poll() is None:
            server.kill()
    session = tmp_path / "server" / "session-001"
    sent = list(csv.DictReader(open(session / "reads.csv")))
    assert len(tags) == len(sent) > 2000  # no report lost
    assert all(t["ImpinjRFPhaseAngle"] == int(s["phase_units"]) for t, s in zip(tags, sent))

    log = tmp_path / "sllurp_log.csv"
    _write_log(tags, caps, session, log)
    reads = tmp_path / "reads.csv"
    assert relock_cli.main(["import", str(log), "--trajectory", str(session / "poses.tum"),
                            "--mounts", str(session / "mounts.json"), "--out", str(reads)]) == 0

    direct = tmp_path / "direct"
    assert sim_cli.main(["run", SCENARIO, "--set", f"duration_s={DURATION_S}",
                         "--pose-source", "gt", "--no-recording", "--no-progress",
                         "--out", str(direct)]) == 0

    # the read tables: same reads, phases and frequencies exact, poses to rounding
    a, b = read_read_table(reads), read_read_table(direct / "reads_gt.csv")
    assert len(a) == len(b)
    np.testing.assert_array_equal(a.tag, b.tag)
    np.testing.assert_array_equal(a.antenna, b.antenna)
    np.testing.assert_array_equal(a.phase_rad, b.phase_rad)
    np.testing.assert_array_equal(a.freq_hz, b.freq_hz)
    np.testing.assert_allclose(a.t_s, b.t_s, rtol=0, atol=0.5e-6 + 1e-12)  # µs stamps
    np.testing.assert_allclose(a.antenna_pos_m, b.antenna_pos_m, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.boresight, b.boresight, rtol=0, atol=1e-12)

    # the estimates: the paper's method (given each tag's side of each antenna's height from
    # the truth, as the testbed gives it: `known_sides`) and ours by the relock API. The
    # estimator is not steady everywhere under last-bit changes of its input: unconverged or
    # degenerate solves end on an arbitrary iterate (their status may switch between those
    # two, their offset and residual jump), and a few poorly placed tags move by micrometres.
    # So: the same rows and reliable verdicts everywhere; every row solved ("ok") in one is
    # solved in the other, with the same reads used, and each estimate field agrees to 1e-9
    # (relative to max(1, |value|)) or, where the estimator itself moves the value when the
    # direct path's antenna positions change by 1e-15 relative, to 10 times that spread.
    truth = read_truth(direct / "tags_truth.csv")
    sides = known_sides(list(truth), np.array(list(truth.values())),
                        read_mounts(session / "mounts.json"))
    pm = sim_methods(sc)["paper"]
    m = testbed.METHODS["ours"]

    def ours(table):
        return locate(table, fuse=m["fuse"], ci_method=m["ci_method"], config=LocateConfig(
            floor_z_m=m["floor_z_m"], path_scale_sigma=scenarios.packaged_path_scale_sigma(
                sc, PACKAGED_PATH_SCALE_SIGMA)))

    def paper(table):
        return locate(table, method="paper", tag_side=side_prior(pm, table, sides))

    for method, got, want in (
            (paper, paper(a), read_estimates(direct / "estimates_paper.csv")),
            (ours, ours(a), read_estimates(direct / "estimates_ours.csv"))):
        assert len(got.tag) == len(want.tag) > 100
        for f in ("tag", "antenna", "reliable"):
            np.testing.assert_array_equal(getattr(got, f), getattr(want, f), err_msg=f)
        spread, flips = _spread(method, b)
        # rows whose solved verdict the 1e-15 moves themselves switch are left out of it
        steady = ~flips
        assert flips.sum() <= 2, flips.sum()
        solved = (want.status == "ok") & steady
        np.testing.assert_array_equal((got.status == "ok")[steady], solved[steady])
        np.testing.assert_array_equal(got.n_reads[solved], want.n_reads[solved])
        # ours calls far fewer rows reliable since issue 18 (honest defaults): none here
        # since the calibrated CI's polarisation term (4 before, one of them 0.5 m off with
        # a 0.25 m CI); the verdicts themselves are compared above
        # enough solved rows to compare (paper, level antennas, round-end reader: 19)
        assert solved.sum() > 15 and (method is not paper or got.reliable.sum() > 10)
        for f in ESTIMATE_FIELDS:
            g, w = getattr(got, f)[solved], getattr(want, f)[solved]
            np.testing.assert_array_equal(np.isfinite(g), np.isfinite(w), err_msg=f)
            err = _rel(g, w)
            assert np.all(err <= np.maximum(1e-9, 10 * spread[f][solved])), (f, err.max())
            if f in ("x", "y", "z"):  # positions: all but a few poorly placed tags to 1e-9
                # (the others, ill-conditioned, are held to 10x the spread above; which and
                # how many depends on the reads: 2 of 37 and 4 of 74 with the T4 timing)
                assert (err <= 1e-9).mean() >= 0.9, (f, (err > 1e-9).sum(), err.size)


ESTIMATE_FIELDS = ("x", "y", "z", "offset", "ci_x", "ci_y", "ci_z", "rms_residual")


def _rel(g: np.ndarray, w: np.ndarray) -> np.ndarray:
    """|g - w| / max(1, |w|) where both are finite, else 0."""
    fin = np.isfinite(g) & np.isfinite(w)
    gg, ww = np.where(fin, g, 0.0), np.where(fin, w, 0.0)
    return np.abs(gg - ww) / np.maximum(1.0, np.abs(ww))


def _spread(method, table) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Per estimate field and row: the largest relative change when the table's antenna
    positions move by 1e-15 relative (eight draws); and the rows whose "ok" status one of
    those moves switches."""
    import dataclasses

    base = method(table)
    out = {f: np.zeros(len(base.tag)) for f in ESTIMATE_FIELDS}
    flips = np.zeros(len(base.tag), bool)
    for seed in range(8):
        rng = np.random.default_rng(seed)
        pert = method(dataclasses.replace(table, antenna_pos_m=table.antenna_pos_m * (
            1 + rng.normal(0, 1e-15, table.antenna_pos_m.shape))))
        flips |= (pert.status == "ok") != (base.status == "ok")
        for f in ESTIMATE_FIELDS:
            out[f] = np.maximum(out[f], _rel(getattr(pert, f), getattr(base, f)))
    return out, flips
