"""The tag's dipole axis fitted per tag on the real logs: does it correct the fused estimates?

For every fused row of ``relock.locate()`` (the priors of ``benchmarks/real_data.py``) the
joint problem's reads (every antenna of the tag, unwrapped as ``locate`` does) are fitted
again once per dipole candidate (``relock.dipole.fit_candidates``: ``--axes`` axes in the
plane facing the antennas x both patch senses, the candidate's polarisation phase in the
model, Gauss-Newton from the fused estimate within the joint fit's z bounds). Printed per
dataset and pooled: the mean error of the fused rows, of the least-RSS candidate's position
per tag, and of the least-RSS candidate of the sense that fits the whole log best (the
readers' sense is one constant), and how much the best candidate lowers the residual sum of
squares.

    RELOCK_REAL_DATA=... .venv/bin/python benchmarks/dipole_axis.py [--data DIR] [--axes 12]
    .venv/bin/python benchmarks/dipole_axis.py --campaign DIR     # a simulated campaign
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

import relock
from relock.config import LocateConfig, SolverConfig
from relock.datasets import missing_reason, read_truth, real_data_root
from relock.dipole import fit_candidates
from relock.io import ReadTable, read_read_table
from relock.joint import joint_problems
from relock.problems import prepare

DATASETS = ("SBH_straight", "SBH_S", "SBH_V", "SBV_V")


def measure(table: ReadTable, truth: dict[str, np.ndarray], cfg: LocateConfig,
            n_axes: int) -> tuple[dict[str, np.ndarray], str, float]:
    """Per fused row with a finite estimate and a truth: the errors [m] of the fused row
    ("fused"), of the least-RSS candidate ("best") and of the least-RSS candidate of the
    log's best sense ("sense"); that sense; the median relative RSS drop of the best."""
    est = relock.locate(table, config=cfg)
    pr = prepare(table, cfg)
    nT, nA = pr.tags.size, pr.ants.size
    jp = joint_problems(pr.uw, table, pr.seg_pair // nA, nT, cfg, cfg.min_reads,
                        seg_good=~pr.bad_pair[pr.seg_pair])
    fused = np.asarray(est.antenna) == "fused"
    row = {str(t): i for i, t in enumerate(np.asarray(est.tag)[fused])}
    xyz = np.stack([est.x, est.y, est.z], 1)[fused]
    names = pr.tags[jp.tags].astype(str)
    keep = np.array([n in row and n in truth and bool(np.isfinite(xyz[row[n]]).all())
                     for n in names], bool)
    if not keep.any():
        return {k: np.zeros(0) for k in ("fused", "best", "sense")}, "-", float("nan")
    P = jp.probs.take_problems(keep)
    p0 = np.stack([xyz[row[n]] for n in names[keep]])
    tr = np.stack([truth[n] for n in names[keep]])
    fit = fit_candidates(P.pseg, P.seg, P.pos, P.bore, P.k, P.y, p0, n_axes=n_axes,
                         z_bounds=jp.z_bounds[keep])
    rss0 = fit_candidates(P.pseg, P.seg, P.pos, P.bore, P.k, P.y, p0,
                          axes=[np.zeros_like(p0)], iters=0).rss[:, 0]
    s = int(fit.rss[:, 1::2].min(1).sum() < fit.rss[:, 0::2].min(1).sum())
    sense = np.argmin(fit.rss[:, s::2], axis=1) * 2 + s
    G = np.arange(p0.shape[0])
    e = {"fused": np.linalg.norm(p0 - tr, axis=1),
         "best": np.linalg.norm(fit.p_m[G, fit.best] - tr, axis=1),
         "sense": np.linalg.norm(fit.p_m[G, sense] - tr, axis=1)}
    drop = 1.0 - fit.rss[G, fit.best] / np.where(rss0 > 0, rss0, np.nan)
    return e, "LHCP" if s else "RHCP", float(np.nanmedian(drop))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--data", default=None, metavar="DIR",
                    help="folder of the real datasets (default: $RELOCK_REAL_DATA)")
    ap.add_argument("--campaign", default=None, metavar="DIR", type=Path,
                    help="a `testbed campaign --out` folder instead (its reads_est.csv, "
                         "tags_truth.csv; floor z = 0, no side prior)")
    ap.add_argument("--axes", type=int, default=12, help="candidate axes (default 12)")
    opt = ap.parse_args(argv)
    if opt.axes < 1:
        print(f"--axes {opt.axes}: allowed >= 1", file=sys.stderr)
        return 2
    runs: list[tuple[str, Path, Path, LocateConfig]] = []
    if opt.campaign is not None:
        for d in sorted(opt.campaign.iterdir()) if opt.campaign.is_dir() else []:
            if (d / "reads_est.csv").exists() and (d / "tags_truth.csv").exists():
                runs.append((d.name, d / "reads_est.csv", d / "tags_truth.csv",
                             LocateConfig(floor_z_m=0.0)))
        if not runs:
            print(f"{opt.campaign}: no replica folder with reads_est.csv and tags_truth.csv",
                  file=sys.stderr)
            return 2
    else:
        root = real_data_root(opt.data)
        if root is None:
            print(missing_reason(), file=sys.stderr)
            return 2
        for ds in DATASETS:
            side = "below" if ds.startswith("SBH") else None
            runs.append((ds, root / ds / "reads.csv", root / ds / "truth.csv",
                         LocateConfig(solver=SolverConfig(tag_side=side))))
    print("| dataset | fused rows | mean cm: fused | best candidate | best of the log's sense "
          "| RSS lowered by the best candidate (median) |")
    print("|---|---|---|---|---|---|")
    pooled: dict[str, list[float]] = {"fused": [], "best": [], "sense": []}
    for name, reads, truth, cfg in runs:
        e, sense, drop = measure(read_read_table(reads), read_truth(truth), cfg, opt.axes)
        if not e["fused"].size:
            continue
        for k, v in e.items():
            pooled[k].extend(v.tolist())
        print(f"| {name} | {e['fused'].size} | {100 * e['fused'].mean():.1f} | "
              f"{100 * e['best'].mean():.1f} | {100 * e['sense'].mean():.1f} ({sense}) | "
              f"{drop:.0%} |")
    print(f"| all | {len(pooled['fused'])} | {100 * np.mean(pooled['fused']):.1f} | "
          f"{100 * np.mean(pooled['best']):.1f} | {100 * np.mean(pooled['sense']):.1f} | |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
