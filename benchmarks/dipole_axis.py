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
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

import relock
from relock.config import LocateConfig, SolverConfig
from relock.datasets import missing_reason, read_truth, real_data_root
from relock.dipole import fit_candidates
from relock.io import read_read_table
from relock.joint import joint_problems
from relock.problems import prepare

DATASETS = ("SBH_straight", "SBH_S", "SBH_V", "SBV_V")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--data", default=None, metavar="DIR",
                    help="folder of the real datasets (default: $RELOCK_REAL_DATA)")
    ap.add_argument("--axes", type=int, default=12, help="candidate axes (default 12)")
    opt = ap.parse_args(argv)
    if opt.axes < 1:
        print(f"--axes {opt.axes}: allowed >= 1", file=sys.stderr)
        return 2
    root = real_data_root(opt.data)
    if root is None:
        print(missing_reason(), file=sys.stderr)
        return 2
    print("| dataset | fused rows | mean cm: fused | best candidate | best of the log's sense "
          "| RSS lowered by the best candidate (median) |")
    print("|---|---|---|---|---|---|")
    pooled: dict[str, list[float]] = {"fused": [], "best": [], "sense": []}
    for ds in DATASETS:
        table = read_read_table(root / ds / "reads.csv")
        truth = read_truth(root / ds / "truth.csv")
        side = "below" if ds.startswith("SBH") else None
        est = relock.locate(table, tag_side=side)
        cfg = LocateConfig(solver=SolverConfig(tag_side=side))
        pr = prepare(table, cfg)
        nT, nA = pr.tags.size, pr.ants.size
        jp = joint_problems(pr.uw, table, pr.seg_pair // nA, nT, cfg, cfg.min_reads,
                            seg_good=~pr.bad_pair[pr.seg_pair])
        fused = np.asarray(est.antenna) == "fused"
        row = {str(t): i for i, t in enumerate(np.asarray(est.tag)[fused])}
        xyz = np.stack([est.x, est.y, est.z], 1)[fused]
        names = pr.tags[jp.tags].astype(str)
        keep = np.array([n in row and n in truth and np.isfinite(xyz[row[n]]).all()
                         for n in names], bool)
        if not keep.any():
            continue
        P = jp.probs.take_problems(keep)
        p0 = np.stack([xyz[row[n]] for n in names[keep]])
        tr = np.stack([truth[n] for n in names[keep]])
        fit = fit_candidates(P.pseg, P.seg, P.pos, P.bore, P.k, P.y, p0, n_axes=opt.axes,
                             z_bounds=jp.z_bounds[keep])
        rss0 = fit_candidates(P.pseg, P.seg, P.pos, P.bore, P.k, P.y, p0,
                              axes=[np.zeros_like(p0)], iters=0).rss[:, 0]
        s = int(fit.rss[:, 1::2].min(1).sum() < fit.rss[:, 0::2].min(1).sum())
        sense = np.argmin(fit.rss[:, s::2], axis=1) * 2 + s
        G = p0.shape[0]
        e = {"fused": np.linalg.norm(p0 - tr, axis=1),
             "best": np.linalg.norm(fit.p_m[np.arange(G), fit.best] - tr, axis=1),
             "sense": np.linalg.norm(fit.p_m[np.arange(G), sense] - tr, axis=1)}
        for k, v in e.items():
            pooled[k].extend(v.tolist())
        drop = 1.0 - fit.rss[np.arange(G), fit.best] / np.where(rss0 > 0, rss0, np.nan)
        print(f"| {ds} | {G} | {100 * e['fused'].mean():.1f} | {100 * e['best'].mean():.1f} | "
              f"{100 * e['sense'].mean():.1f} ({'LHCP' if s else 'RHCP'}) | "
              f"{np.nanmedian(drop):.0%} |")
    print(f"| all four | {len(pooled['fused'])} | {100 * np.mean(pooled['fused']):.1f} | "
          f"{100 * np.mean(pooled['best']):.1f} | {100 * np.mean(pooled['sense']):.1f} | |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
