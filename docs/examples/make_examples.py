"""Write the example reader logs, trajectory, mounts and truth of docs/real-logs.md.

    python docs/examples/make_examples.py [--out docs/examples]

A robot base drives an "S" (3 m in 30 s) past two tags on its left; two antennas on the
testbed's mast (0.63 m tilted up 30°, 1.07 m tilted up 15°) read them on the four ETSI
channels (7.5 s each). The tags are above both antennas, the half-space their upward tilt
assumes (a flat route cannot tell a tag from its mirror image about the antenna's height).
The reads are written twice, as an Impinj Octane SDK application and as a sllurp client would
log them; the trajectory is a TUM file in epoch seconds, the logs' timestamps epoch µs.
Phases: 4π·f·d/c plus a constant per (antenna, channel) and per tag, Gaussian noise
(0.05 rad), quantised to LLRP's 4096 steps. Seeded: the same files on one machine.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from relock.channel_plans import ETSI_CHANNELS_HZ
from relock.importer import interpolate_pose
from relock.mounts import build
from relock.primitives import C0_M_S

T0_S = 1_718_000_000  # the run's start, epoch seconds
TAGS = {"E28011606000020E5A2C0101": (1.40, 1.35, 1.25),
        "E28011606000020E5A2C0102": (2.10, 1.25, 1.55)}
ANTENNAS = ["1:height=0.63,tilt=30,side=left", "2:height=1.07,tilt=15,side=left"]
UNIT_RAD = 2 * np.pi / 4096


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent))
    out = Path(ap.parse_args().out)
    rng = np.random.default_rng(18)
    # the base: an S along x, 0.1 m/s, poses at 10 Hz
    t = np.round(np.linspace(0.0, 30.0, 301), 6)
    x = t / 10.0
    y = 0.3 * np.sin(2 * np.pi * x / 3.0)
    yaw = np.arctan2(np.gradient(y, x), 1.0)
    q = np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], 1)  # wxyz
    mounts = build(ANTENNAS)
    T = {k: np.asarray(v) for k, v in mounts["antennas"].items()}
    # reads: every tag by every antenna about 4 times a second, in time order
    n = 480
    t_us = np.sort(rng.choice(np.arange(100_000, 29_900_000, 1000), n, replace=False))
    ant = rng.choice(["1", "2"], n)
    epc = rng.choice(list(TAGS), n)
    ch = 1 + np.minimum(t_us // 7_500_000, 3)
    f = np.array([ETSI_CHANNELS_HZ[c] for c in ch])
    p, R = interpolate_pose(t, np.stack([x, y, 0 * x], 1), q, t_us * 1e-6)
    a = np.stack([p[i] + R[i] @ T[ant[i]][:3, 3] for i in range(n)])
    d = np.linalg.norm(a - np.array([TAGS[e] for e in epc]), axis=1)
    off_ac = rng.uniform(0, 2 * np.pi, (3, 5))
    off_tag = {e: rng.uniform(0, 2 * np.pi) for e in TAGS}
    phase = (4 * np.pi * f / C0_M_S * d + off_ac[ant.astype(int), ch]
             + np.array([off_tag[e] for e in epc]) + rng.normal(0, 0.05, n))
    units = np.round(phase / UNIT_RAD).astype(np.int64) % 4096
    rssi = np.round(-38.0 - 20 * np.log10(d) + rng.normal(0, 1.0, n), 1)
    stamp = T0_S * 10**6 + t_us

    (out / "base.tum").write_text(
        "# robot base in the map frame: t [s, epoch] x y z [m] qx qy qz qw\n" + "".join(
            f"{T0_S + float(t[i])!r} {float(x[i]):.6f} {float(y[i]):.6f} 0.0 0.0 0.0 "
            f"{float(q[i, 3]):.9f} {float(q[i, 0]):.9f}\n" for i in range(t.size)))
    (out / "mounts.json").write_text(json.dumps(mounts, indent=2) + "\n")
    (out / "truth.csv").write_text("tag,x,y,z\n" + "".join(
        f"{e},{v[0]},{v[1]},{v[2]}\n" for e, v in TAGS.items()))
    (out / "octane_log.csv").write_text(
        "Epc,AntennaPortNumber,ChannelInMhz,FirstSeenTime,LastSeenTime,PeakRssiInDbm,"
        "PhaseAngleInRadians,TagSeenCount\n" + "".join(
            f"{epc[i]},{ant[i]},{ETSI_CHANNELS_HZ[ch[i]] / 1e6:g},{stamp[i]},{stamp[i]},"
            f"{rssi[i]:g},{float(units[i] * UNIT_RAD)!r},1\n" for i in range(n)))
    (out / "sllurp_log.csv").write_text(
        "EPC-96,AntennaID,ChannelIndex,FirstSeenTimestampUTC,PeakRSSI,ImpinjRFPhaseAngle,"
        "ImpinjPeakRSSI,TagSeenCount\n" + "".join(
            f"b'{epc[i].lower()}',{ant[i]},{ch[i]},{stamp[i]},{int(np.round(rssi[i]))},"
            f"{units[i]},{int(np.round(rssi[i] * 100))},1\n" for i in range(n)))


if __name__ == "__main__":
    main()
