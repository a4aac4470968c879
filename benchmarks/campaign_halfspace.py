"""Tables I-IV of a ``testbed campaign`` output under two half-space rules, re-located.

The campaign's Tables I-IV are the paper's per-antenna method (``relock.locate(method=
"paper")`` on one antenna's reads). One antenna moving at one height cannot tell a tag from
its mirror about that height; the method takes the side from the antenna's tilt (up: every
tag above it). The paper's own tables were made with the half-space known for each tag
(its Section II). This script re-locates each replica's saved reads (``reads_est.csv``:
SLAM poses; ``--poses gt``: ``reads_gt.csv``) per antenna both ways and scores the rows
with CI95 < 1 m against ``tags_truth.csv``:

- "tilt": the campaign's rule (it reproduces the campaign's Tables I-IV); also how many of
  the reliable rows lie on the wrong side of the antenna's height and their mean error;
- "known": each tag's true side of the antenna's height given (``tag_side``), the paper's
  protocol.

"All runs" pools every replica and antenna as the campaign does; "paper's cells" only the
(experiment, antenna) cells the paper published (six experiments; the horizontal banner
with antennas 1-2 only), beside its "All experiments" row.

    testbed campaign --no-recording --out DIR          # once, several minutes
    python benchmarks/campaign_halfspace.py DIR [--poses est|gt] [--only NAME ...]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import relock  # noqa: E402
from relock.datasets import read_truth  # noqa: E402
from relock.io import read_read_table  # noqa: E402
from sim.outputs import paper_tables  # noqa: E402


def _rows(est: relock.EstimateTable, truth: dict[str, np.ndarray], height_m: float
          ) -> np.ndarray:
    """(n, 3) per reliable row: error [m], wrong side of the antenna height (0/1), the
    error of its mirror about that height [m]."""
    rel = np.asarray(est.reliable, bool)
    p = np.stack([est.x, est.y, est.z], 1)[rel]
    t = np.stack([truth[str(g)] for g in np.asarray(est.tag)[rel]]) if rel.any() \
        else np.zeros((0, 3))
    err = np.linalg.norm(p - t, axis=1)
    wrong = np.sign(p[:, 2] - height_m) != np.sign(t[:, 2] - height_m)
    pm = p.copy()
    pm[:, 2] = 2.0 * height_m - pm[:, 2]
    return np.column_stack([err, wrong, np.linalg.norm(pm - t, axis=1)])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root", type=Path, help="a `testbed campaign --out` folder")
    ap.add_argument("--only", action="append", help="these replicas only (repeatable)")
    ap.add_argument("--poses", choices=("est", "gt"), default="est")
    a = ap.parse_args(argv)
    src = f"reads_{a.poses}.csv"
    runs = sorted(p for p in a.root.iterdir() if (p / src).exists()) if a.root.is_dir() else []
    runs = [p for p in runs if not a.only or p.name in a.only]
    if not runs:
        print(f"{a.root}: no replica folder with {src} (a `testbed campaign --out` folder)",
              file=sys.stderr)
        return 2
    # (rule, run, antenna) -> (n, 3) rows
    cells: dict[tuple[str, str, str], np.ndarray] = {}
    exps: dict[str, tuple[str, str] | None] = {}
    for d in runs:
        reads = read_read_table(d / src)
        truth = read_truth(d / "tags_truth.csv")
        exps[d.name] = paper_tables.experiment_of(d.name)
        ant = np.asarray(reads.antenna).astype(str)
        tag = np.asarray(reads.tag).astype(str)
        tz = np.array([truth[t][2] if t in truth else np.nan for t in tag])
        for aid in sorted(set(ant.tolist()), key=lambda s: (len(s), s)):
            sel = ant == aid
            h = float(np.median(np.asarray(reads.antenna_pos_m)[sel, 2]))
            cells[("tilt", d.name, aid)] = _rows(
                relock.locate(reads.select(sel), method="paper", fuse="none"), truth, h)
            parts = []
            for side, m in (("below", tz < h), ("above", tz >= h)):
                if (sel & m).any():
                    parts.append(_rows(relock.locate(reads.select(sel & m), method="paper",
                                                     fuse="none", tag_side=side), truth, h))
            cells[("known", d.name, aid)] = np.concatenate(parts) if parts else np.zeros((0, 3))
    ants = sorted({k[2] for k in cells}, key=lambda s: (len(s), s))

    def cm(v: np.ndarray) -> str:
        return f"{100 * v.mean():5.1f}" if v.size else "    —"

    print(f"rows with CI95 < 1 m, mean error [cm] ({a.poses} poses); n in brackets")
    print(f"{'replica':14s} {'rule':6s} " + "".join(f"{'ant ' + x:>14s}" for x in ants))
    for d in runs:
        for rule in ("tilt", "known"):
            print(f"{d.name:14s} {rule:6s} " + "".join(
                f"{cm(cells[(rule, d.name, x)][:, 0]):>8s} ({cells[(rule, d.name, x)].shape[0]:3d})"
                for x in ants))
    pub = paper_tables.PER_ANTENNA
    for scope in ("All runs", "paper's cells"):
        print(f"\n{scope}:")
        for rule in ("tilt", "known"):
            line = []
            for x in ants:
                keep = [r for r in runs if scope == "All runs" or (
                    exps[r.name] is not None and pub.get(x, {}).get(exps[r.name]) is not None)]
                rows = [cells[(rule, r.name, x)] for r in keep]
                v = np.concatenate(rows) if rows else np.zeros((0, 3))
                s = f"ant {x} {cm(v[:, 0])} ({v.shape[0]})"
                if rule == "tilt" and v.size:
                    w = v[:, 1] > 0
                    s += (f" [wrong side {100 * w.mean():.0f} %: {cm(v[w, 0]).strip()} cm; "
                          f"right side {cm(v[~w, 0]).strip()} cm]")
                line.append(s)
            print(f"  {rule:6s} " + " | ".join(line))
    print("  paper  " + " | ".join(f"ant {x} {paper_tables.PER_ANTENNA_ALL[x][0]:5.1f} "
                                   f"({paper_tables.PER_ANTENNA_ALL[x][2]})"
                                   for x in ants if x in paper_tables.PER_ANTENNA_ALL))
    return 0


if __name__ == "__main__":
    sys.exit(main())
