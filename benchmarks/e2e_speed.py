"""End-to-end speed of the testbed loop on the built-in default scenario.

Prints wall time per phase (world, motion, reader, slam, relock, evaluate, write) and the
loop's real-time factor (simulated seconds per wall second; target >= 20x on 2 cores).

    .venv/bin/python benchmarks/e2e_speed.py [SCENARIO] [--set KEY=VALUE ...] [--no-write]
        [--serial | --parallel]

Phases run one after the other in the main process; with a helper process (`--parallel`, the
default for long runs on 2+ CPUs) SLAM runs beside the reader and the plots beside the other
outputs, so the main process's "slam" phase is only the wait for it. The helper's own wall
and CPU time per job, and the CPU time of both processes, are printed below the phases.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

import scenarios
from sim import testbed
from sim.outputs.evaluation import PHASES

TARGET_RTF = 20.0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", default=None)
    ap.add_argument("--set", action="append", dest="overrides", default=[])
    ap.add_argument("--no-write", action="store_true", help="skip the run directory")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--serial", dest="parallel", action="store_false", default=None,
                      help="everything in one process")
    mode.add_argument("--parallel", dest="parallel", action="store_true",
                      help="SLAM and plots in a helper process")
    a = ap.parse_args(argv)
    sc = scenarios.load_scenario(a.scenario, scenarios.parse_overrides(a.overrides))
    load0 = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    with tempfile.TemporaryDirectory() as tmp:
        out = None if a.no_write else os.path.join(tmp, "run")
        t0 = time.perf_counter()
        rep = testbed.run(sc, out, progress=False, parallel=a.parallel)
        wall = time.perf_counter() - t0
    timing = rep.data["timing"]
    ph = timing["phases_s"]
    dur = float(sc.duration_s)
    print(f"e2e speed: scenario {sc.name}, {dur:.1f} s simulated, "
          f"{rep.data['counts']['n_reads']} reads, {rep.data['counts']['n_tags']} tags, "
          f"{os.cpu_count()} CPUs")
    cpu_ph = timing.get("phases_cpu_s", {})
    print(f"  {'phase':<9} {'wall':>8}     {'RTF':>9}    CPU of the main process")
    for k in PHASES:
        if k in ph:
            print(f"  {k:<9} {ph[k]:8.2f} s   {dur / ph[k] if ph[k] > 0 else float('inf'):9.1f}x"
                  f"   {cpu_ph.get(k, float('nan')):6.2f} s")
    for m, tot in timing["locate_total_s"].items():
        per = timing["locate_per_antenna_s"][m]
        print(f"    relock {m:<6} fused call {tot:6.2f} s (fusion {timing['fusion_s'][m]:6.2f} s), "
              f"per antenna " + ", ".join(f"{a}: {v:.2f}" for a, v in per.items()) + " s")
    for name, j in timing.get("jobs", {}).items():
        where = "helper process" if j["in_helper"] else "main process"
        print(f"    job {name:<6} {j['wall_s']:6.2f} s wall, {j['cpu_s']:6.2f} s CPU ({where})")
    cpu = timing.get("cpu_s", {})
    if cpu:
        print(f"  CPU       main {cpu.get('main', 0.0):.2f} s "
              f"(loop {cpu.get('main_loop', 0.0):.2f} s)"
              f", helper {cpu.get('helper', 0.0):.2f} s; parallel: {timing.get('parallel')}")
    loop = timing["loop_s"]
    rtf = dur / loop
    print(f"  loop      {loop:8.2f} s   {rtf:9.1f}x real time (without writing outputs)")
    print(f"  total     {wall:8.2f} s   {dur / wall:9.1f}x real time (with outputs)")
    main_cpu = float(cpu.get("main_loop", 0.0)) if cpu else 0.0
    if main_cpu > 0:
        print(f"  loop CPU  {main_cpu:8.2f} s   {dur / main_cpu:9.1f}x per CPU-second of the main "
              "process (the loop's wall time on 2 idle cores, if the helper keeps up)")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"  target >= {TARGET_RTF:.0f}x: {'met' if rtf >= TARGET_RTF else 'NOT met'} "
          f"(load average before the run {load0:.1f}, after {load:.1f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
