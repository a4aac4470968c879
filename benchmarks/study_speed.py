"""Study engine throughput: trials/s of the local process pool with 1 and 2 workers.

Runs the same set of `trajectory` study trials (15 tags x 200 reads each, solved by
relock.locate) into fresh results files with 1 and then 2 worker processes and prints the
rates and the speed-up (target >= 1.8x on 2 free cores). Pool start-up (spawn + imports) is
included in the wall time; the second rate counts only the time spent inside trials.

    .venv/bin/python benchmarks/study_speed.py [--trials 1500] [--workers 1 2]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from sim.studies.engine import run_trials
from sim.studies.trajectory import TRIAL_FN, Config, trials


def bench(n_trials: int, workers: int) -> tuple[float, float, float, float]:
    cfg = Config(widths_m=(0.1, 0.3, 0.5, 1.0), iterations=max(1, n_trials // 40))
    ts = trials(cfg, seed=1)[:n_trials]
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        st = run_trials(TRIAL_FN, ts, Path(d) / "r.jsonl", engine="local", workers=workers,
                        progress=False)
        wall = time.perf_counter() - t0
    busy = sum(r["elapsed_s"] for r in st.records)  # wall time inside the trials
    cpu = sum(r["cpu_s"] for r in st.records)  # CPU time the workers actually got
    return len(ts) / wall, len(ts) / busy * workers, cpu / busy, len(ts) / cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=1500)  # enough to amortise pool start-up
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = ap.parse_args()
    rates = {}
    for w in args.workers:
        load = os.getloadavg()[0]
        wall_rate, busy_rate, cpu_share, cpu_rate = bench(args.trials, w)
        rates[w] = wall_rate
        print(f"local engine, {w} worker(s): {wall_rate:7.2f} trials/s wall "
              f"({busy_rate:7.2f} trials/s without pool overhead; {cpu_rate:6.1f} trials per "
              f"CPU-second; workers got {100 * cpu_share:3.0f}% of a CPU each; load average "
              f"before {load:.1f})")
    if len(rates) >= 2:
        lo, hi = min(rates), max(rates)
        print(f"speed-up {hi} vs {lo} worker(s): {rates[hi] / rates[lo]:.2f}x "
              f"(target >= 1.8x with {hi} free cores)")


if __name__ == "__main__":
    main()
