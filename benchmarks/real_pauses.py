"""The real logs' reading pauses: when every tag of an antenna falls silent at once, and why.

Reads <data>/<dataset>/reads.csv (``--data DIR``, default ``$RELOCK_REAL_DATA``). Per antenna
file (one pass of the robot, its own clock), a *pause* is a gap longer than ``--min-s``
(1 s) in the union of that antenna's reads over all tags, spanned by at least two tags'
passes (so not one tag fading, nor the ends of the files). For each pause it prints its
length, how far the antenna moved across it and how fast it moved in the second before and
after (the positions are the robot's SLAM poses at the reads), and the share of spanning
tags that fell silent. Consecutive pauses under 15 s apart are a stop-turn-stop: the heading
change between them (from the boresights) and the mean turn rate. Then, pooled: pauses per
100 s, durations, and the drives without any. The table shows what the pauses are: the
antenna moves a few mm across them, against several cm at the pass's own speed (the robot
stands still), and moves at that speed in the second before and after.

    .venv/bin/python benchmarks/real_pauses.py [--data DIR] [--min-s 1.0]
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from relock.datasets import load_dataset, missing_reason, real_data_root

DATASETS = ("SBH_straight", "SBH_S", "SBH_V", "SBV_V")
PAIR_S = 15.0  # two pauses closer than this are the stops around one turn in place


def _speed_cm_s(t: np.ndarray, xy: np.ndarray, t0: float, t1: float) -> float:
    m = (t >= t0) & (t <= t1)
    if m.sum() < 2:
        return float("nan")
    return float(np.linalg.norm(xy[m][-1] - xy[m][0]) / max(t[m][-1] - t[m][0], 1e-9) * 100)


def _heading_deg(t: np.ndarray, bore: np.ndarray, t0: float, t1: float) -> float:
    m = (t >= t0) & (t <= t1)
    b = bore[m, :2].mean(axis=0)
    return float(np.degrees(np.arctan2(b[1], b[0])))


def pauses_of(t: np.ndarray, tag: np.ndarray, min_s: float) -> list[tuple[float, float, int]]:
    """(start, end [s], tags spanning) of the pauses of one antenna's reads (t sorted)."""
    names = np.unique(tag)
    first = {n: t[tag == n].min() for n in names}
    last = {n: t[tag == n].max() for n in names}
    out = []
    for i in np.flatnonzero(np.diff(t) > min_s):
        a, b = float(t[i]), float(t[i + 1])
        n = sum(1 for k in names if first[k] < a and last[k] > b)
        if n >= 2:
            out.append((a, b, n))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=None, help="folder of the datasets ($RELOCK_REAL_DATA)")
    ap.add_argument("--min-s", type=float, default=1.0, help="shortest pause [s] (1.0)")
    args = ap.parse_args(argv)
    if not args.min_s > 0:
        print(f"real_pauses: --min-s {args.min_s}: must be > 0", file=sys.stderr)
        return 2
    root = real_data_root(args.data)
    if root is None:
        print(f"real_pauses: {missing_reason()}", file=sys.stderr)
        return 2
    total_s, n_pauses, durations, quiet = 0.0, 0, [], []
    turns: list[tuple[str, str, float, float, float, float]] = []
    starts: list[float] = []
    print("| dataset | antenna | pass [s] | pause start [s] | length [s] | moved [cm] | "
          "at the pass's speed [cm] | speed before / after [cm/s] | tags spanning |")
    print("|---|---|---:|---:|---:|---:|---:|---|---:|")
    for ds in DATASETS:
        if not (root / ds / "reads.csv").is_file():
            continue
        table, _ = load_dataset(root / ds)
        ant_all = np.asarray(table.antenna).astype(str)
        for a in sorted(set(ant_all.tolist())):
            m = ant_all == a
            order = np.argsort(np.asarray(table.t_s)[m], kind="stable")
            t = np.asarray(table.t_s, float)[m][order]
            tag = np.asarray(table.tag).astype(str)[m][order]
            xy = np.asarray(table.antenna_pos_m, float)[m][order, :2]
            bore = np.asarray(table.boresight, float)[m][order]
            span = float(t[-1] - t[0])
            total_s += span
            v_pass = float(np.sum(np.linalg.norm(np.diff(xy[::30], axis=0), axis=1))) / span
            ps = pauses_of(t, tag, args.min_s)
            if not ps:
                quiet.append(f"{ds} antenna {a} ({span:.0f} s)")
            for t0, t1, n in ps:
                i0, i1 = np.searchsorted(t, t0), np.searchsorted(t, t1)
                moved = float(np.linalg.norm(xy[i1] - xy[i0]) * 100)
                print(f"| {ds} | {a} | {span:.0f} | {t0:.2f} | {t1 - t0:.2f} | {moved:.1f} | "
                      f"{100 * v_pass * (t1 - t0):.1f} | "
                      f"{_speed_cm_s(t, xy, t0 - 1, t0):.1f} / "
                      f"{_speed_cm_s(t, xy, t1, t1 + 1):.1f} | {n} |")
                durations.append(t1 - t0)
                starts.append(t0)
            n_pauses += len(ps)
            k = 0
            while k + 1 < len(ps):
                (a0, a1, _), (b0, b1, _) = ps[k], ps[k + 1]
                if b0 - a1 < PAIR_S:
                    dh = (_heading_deg(t, bore, b1 + 0.5, b1 + 3.5)
                          - _heading_deg(t, bore, a0 - 3, a0) + 180) % 360 - 180
                    turns.append((ds, a, a1 - a0, b0 - a1, b1 - b0, dh))
                    k += 2
                else:
                    k += 1
    print()
    print("| dataset | antenna | stop before [s] | turning [s] | stop after [s] | turn [deg] "
          "| mean rate [rad/s] |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for ds, a, pb, rot, pa, dh in turns:
        print(f"| {ds} | {a} | {pb:.2f} | {rot:.2f} | {pa:.2f} | {dh:.0f} | "
              f"{abs(np.radians(dh)) / rot:.3f} |")
    print()
    d = np.asarray(durations)
    print(f"pauses: {n_pauses} in {total_s:.0f} s of passes ({100 * n_pauses / total_s:.2f} per "
          f"100 s); length min / median / max {d.min():.2f} / {np.median(d):.2f} / "
          f"{d.max():.2f} s" if d.size else "pauses: none")
    if turns:
        tt = np.array([r[2:] for r in turns])
        rate = np.abs(np.radians(tt[:, 3])) / tt[:, 1]
        print(f"stop-turn-stop: {len(turns)}; median stop before {np.median(tt[:, 0]):.2f} s, "
              f"turning {np.median(tt[:, 1]):.2f} s, stop after {np.median(tt[:, 2]):.2f} s, "
              f"rate {np.median(rate):.3f} rad/s; unpaired pauses: "
              f"{n_pauses - 2 * len(turns)}")
    print("passes without a pause: " + ("; ".join(quiet) if quiet else "none"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
