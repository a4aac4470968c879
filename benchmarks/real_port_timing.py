"""The real logs' antenna-port timing: how the reader shares its time between its ports.

Reads <data>/<dataset>/reads.csv (``--data DIR``, default ``$RELOCK_REAL_DATA``). Per
dataset and antenna: the per-tag read gaps (p10 / p50 / p90, the shortest), each tag's read
rate over its pass (median), and the gaps of the union of that antenna's reads over the
labelled tags. For the drives that carry two ports of one reader (one clock, the same
drive: only SBH_straight in the four datasets), over the time both ports are read: the
median / p90 time from a read to the nearest read of the other port, the mean length of a
same-port run (per tag and in the union), the ports' shares, and the consecutive reads of
the union binned by their spacing with the share that changes port (0.5 = the two ports'
reads mixed at random; 1.0 = strict alternation). A reader that stays a fixed dwell on each
port would show runs of many reads and a nearest other-port read about half a dwell away.

    .venv/bin/python benchmarks/real_port_timing.py [--data DIR]
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from relock.datasets import load_dataset, missing_reason, real_data_root

DATASETS = ("SBH_straight", "SBH_S", "SBH_V", "SBV_V")
#: drives whose two antenna files share one reader and one clock (datasets README)
TWO_PORT = {"SBH_straight": ("1", "2")}
BINS_S = (0.0, 0.004, 0.008, 0.016, 0.032, 0.064, 0.128, 1.0)


def _runs(labels: np.ndarray) -> np.ndarray:
    """Lengths of the runs of equal consecutive labels."""
    if labels.size == 0:
        return np.zeros(0, int)
    edges = np.flatnonzero(labels[1:] != labels[:-1]) + 1
    return np.diff(np.concatenate([[0], edges, [labels.size]]))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=None, help="folder of the datasets ($RELOCK_REAL_DATA)")
    args = ap.parse_args(argv)
    root = real_data_root(args.data)
    if root is None:
        print(f"real_port_timing: {missing_reason()}", file=sys.stderr)
        return 2
    print("| dataset | antenna | reads | per-tag gap p10 / p50 / p90 [s] | shortest [s] | "
          "reads/s per tag (median) | union gap p50 / p90 [ms] |")
    print("|---|---|---:|---|---:|---:|---|")
    two: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]] = []
    for ds in DATASETS:
        if not (root / ds / "reads.csv").is_file():
            continue
        table, _ = load_dataset(root / ds)
        ant = np.asarray(table.antenna).astype(str)
        tag = np.asarray(table.tag).astype(str)
        t = np.asarray(table.t_s, float)
        for a in sorted(set(ant)):
            m = ant == a
            gaps, rates = [], []
            for g in sorted(set(tag[m])):
                ts = np.sort(t[m & (tag == g)])
                if ts.size < 2:
                    continue
                gaps.append(np.diff(ts))
                rates.append(ts.size / max(ts[-1] - ts[0], 1e-9))
            gp = np.concatenate(gaps)
            gp = gp[gp > 0]
            du = np.diff(np.sort(t[m]))
            p10, p50, p90 = np.percentile(gp, [10, 50, 90])
            print(f"| {ds} | {a} | {m.sum()} | {p10:.3f} / {p50:.3f} / {p90:.3f} | "
                  f"{gp.min():.3f} | {np.median(rates):.2f} | "
                  f"{np.median(du) * 1e3:.0f} / {np.percentile(du, 90) * 1e3:.0f} |")
        if ds in TWO_PORT:
            two.append((ds, ant, tag, t))
    for ds, ant, tag, t in two:
        p, q = TWO_PORT[ds]
        tp, tq = np.sort(t[ant == p]), np.sort(t[ant == q])
        lo, hi = max(tp[0], tq[0]), min(tp[-1], tq[-1])
        keep = (t >= lo) & (t <= hi) & np.isin(ant, (p, q))
        order = np.argsort(t[keep], kind="stable")
        tu, au, gu = t[keep][order], ant[keep][order], tag[keep][order]
        a_p, a_q = tu[au == p], tu[au == q]
        i = np.clip(np.searchsorted(a_q, a_p), 1, a_q.size - 1)
        near = np.minimum(np.abs(a_p - a_q[i - 1]), np.abs(a_q[i] - a_p))
        per_tag = [_runs(au[gu == g]) for g in sorted(set(gu))]
        dt = np.diff(tu)
        sw = au[1:] != au[:-1]
        print(f"\n{ds}, ports {p} and {q} of one reader, {hi - lo:.0f} s both read: "
              f"{tu.size} reads ({tu.size / (hi - lo):.1f} /s over the labelled tags), "
              f"port {p}'s share {np.mean(au == p):.3f}")
        print(f"  nearest port-{q} read from a port-{p} read: median {np.median(near) * 1e3:.0f}"
              f" ms, p90 {np.percentile(near, 90) * 1e3:.0f} ms")
        print(f"  same-port runs: per tag mean {np.mean(np.concatenate(per_tag)):.2f} reads, "
              f"union mean {np.mean(_runs(au)):.2f} reads")
        print("  consecutive union reads by spacing: | spacing [ms] | pairs | port changes |")
        for b0, b1 in zip(BINS_S[:-1], BINS_S[1:]):
            mk = (dt >= b0) & (dt < b1)
            share = f"{sw[mk].mean():.2f}" if mk.any() else "—"
            print(f"  | {b0 * 1e3:.0f}–{b1 * 1e3:.0f} | {mk.sum()} | {share} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
