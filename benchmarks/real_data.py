"""Phase ReLock on the paper group's real robot data: the paper's method beside ours.

Reads <data>/<dataset>/{reads.csv,truth.csv} (``--data DIR``, default ``$RELOCK_REAL_DATA``)
and prints, per dataset and antenna, a markdown table of the paper's method
(``relock.locate(method="paper")``: per-antenna fits, plain CI sigma^2 (J^T J)^-1, CI < 1 m,
k-means fusion) beside ours (``relock.locate()``'s defaults: joint fusion with each antenna
weighted by its residual level, calibrated CI, heading sectors, the basin check, side
inference, the fused point at its height profile's mean (its likelihood scaled by the
antennas' disagreement), the z CI within the priors' range), each with the one true prior
a user of these logs knows: ``tag_side="below"`` for the horizontal banner (the paper
"considered the half-space known"), nothing for the vertical one (ours also takes the floor
at z = 0, its default where every antenna is above it). Columns: mean / median error over
all tags, reliable count, mean error of the reliable ones, reliable tags more than 3x their
CI off (any axis), CI95 coverage (every axis inside; an infinite CI covers; of all rows / of
the reliable ones), and the paper's Tables I, II and VI for the same setups.

Then, pooled over the four datasets, what each part of ours buys (``--no-ablation`` skips):
each row switches one more part on.

    .venv/bin/python benchmarks/real_data.py [--data DIR] [--no-ablation]
        [--turn-sector-deg DEG] [--polarisation rhcp|lhcp]
        [--polarisation-term off|tag_plane|sphere|profile]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from collections.abc import Callable

import numpy as np

import relock
from relock.config import BasinConfig, JointConfig, LocateConfig, UnwrapConfig
from relock.datasets import missing_reason, read_truth, real_data_root
from relock.diagnose import score
from relock.extras.polarisation import PolarisationConfig, locate_polarised
from relock.io import EstimateTable, ReadTable, read_read_table

DATASETS = ("SBH_straight", "SBH_S", "SBH_V", "SBV_V")
# (dataset, antenna) -> the paper's mean error [cm] with CI < 1 m (tags); fused: Table VI
PAPER_CM = {
    ("SBH_S", "1"): "43.5 (46/50)",
    ("SBH_S", "2"): "51.6 (42/50)",
    ("SBH_S", "fused"): "45.2",
    ("SBH_V", "1"): "52.1 (50/50)",
    ("SBH_V", "fused"): "50.0",
    ("SBV_V", "1"): "51.5 (43/50)",
    ("SBV_V", "2"): "42.2 (49/50)",
    ("SBV_V", "3"): "37.2 (45/50)",
    ("SBV_V", "4"): "39.7 (34/50)",
    ("SBV_V", "fused"): "34.1",
}


def tag_side(ds: str) -> str | None:
    """The prior a user of these logs knows: the horizontal banner lies below both antennas
    (their boresights are horizontal, so no tilt tells); the vertical one spans them."""
    return "below" if ds.startswith("SBH") else None


def _cm(v: float) -> str:
    return "—" if not np.isfinite(v) else f"{100 * v:.1f}"


def _pct(v: float) -> str:
    return "—" if not np.isfinite(v) else f"{v:.0%}"


Locator = Callable[[str, ReadTable], EstimateTable]

#: pooled ablation: each row switches one more part of ours on (the priors as above)
_OFF = dict(unwrap=UnwrapConfig(turn_sector_deg=None), basin=BasinConfig(enabled=False),
            arc_ci=False, infer_side=False, prior_range_ci=False,
            joint=JointConfig(track_weights="none", estimate="minimum"))
ABLATION: dict[str, dict] = {
    "joint + calibrated CI, no floor": dict(_OFF, floor_auto=False),
    "+ floor z = 0 (the default where every antenna is above it; = main's 'ours')": dict(_OFF),
    "+ 30 deg heading sectors": dict(_OFF, unwrap=UnwrapConfig(turn_sector_deg=30.0)),
    "+ basin check": dict(_OFF, unwrap=UnwrapConfig(turn_sector_deg=30.0),
                          basin=BasinConfig()),
    "+ arc CI of one-height fits": dict(_OFF, unwrap=UnwrapConfig(turn_sector_deg=30.0),
                                        basin=BasinConfig(), arc_ci=True),
    "+ side inferred from the joint row": dict(joint=JointConfig(track_weights="none",
                                                                 estimate="minimum"),
                                               prior_range_ci=False),
    "+ each antenna weighted by its joint residual level": dict(
        joint=JointConfig(estimate="minimum"), prior_range_ci=False),
    "+ the fused point at its height profile's mean": dict(
        prior_range_ci=False, basin=BasinConfig(centre_between_tracks=False)),
    "+ that mean's likelihood scaled by the antennas' disagreement (Birge ratio)": dict(
        prior_range_ci=False),
    "+ the z CI within the priors' range (floor to antennas; = ours)": {},
}


def pooled(locators: dict[str, Locator], tables: dict[str, tuple[ReadTable, dict]]) -> None:
    """One row per locator: per-antenna and fused reliable count, mean error of all and of
    the reliable, reliable > 3x CI, coverage; all datasets together."""
    print("\n| variant (all four datasets) | per-antenna: mean cm / reliable / mean reliable cm"
          " / > 3x CI / coverage | fused: mean cm / reliable / mean reliable cm / > 3x CI / "
          "coverage |")
    print("|---|---|---|")
    for name, fn in locators.items():
        cells = []
        sums: dict[str, list[tuple[dict, int]]] = {"single": [], "fused": []}
        for ds, (table, truth) in tables.items():
            for a, s in score(fn(ds, table), truth).items():
                sums["fused" if a == "fused" else "single"].append((s, s["n"]))
        for key in ("single", "fused"):
            rows = sums[key]
            n = sum(w for _, w in rows)
            n_rel = sum(s["n_rel"] for s, _ in rows)
            n_est = sum(s["n_est"] for s, _ in rows)
            mean = sum(s["mean"] * s["n_est"] for s, _ in rows if s["n_est"]) / max(n_est, 1)
            mrel = (sum(s["mean_rel"] * s["n_rel"] for s, _ in rows if s["n_rel"]) / n_rel
                    if n_rel else float("nan"))
            far = sum(s["far_rel"] for s, _ in rows)
            cov = sum(s["coverage"] * w for s, w in rows) / max(n, 1)
            cells.append(f"{_cm(mean)} / {n_rel}/{n} / {_cm(mrel)} / {far} / {cov:.0%}")
        print(f"| {name} | {cells[0]} | {cells[1]} |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--no-ablation", action="store_true", help="skip the pooled ablation")
    ap.add_argument("--turn-sector-deg", type=float, default=None, metavar="DEG",
                    help="ours: this heading-sector width instead of the default 30 deg")
    ap.add_argument("--polarisation", choices=["rhcp", "lhcp"], default=None,
                    help="ours: also fit and remove the dipole-tag polarisation phase "
                         "(relock.extras.polarisation; patch reference axis = z x boresight)")
    ap.add_argument("--polarisation-term", choices=["off", "tag_plane", "sphere", "profile"],
                    default=None, help="ours (and the ablation): the calibrated CI's "
                    "polarisation term (CalibrationConfig.polarisation; default tag_plane)")
    ap.add_argument("--data", default=None, metavar="DIR",
                    help="folder of the real datasets (default: $RELOCK_REAL_DATA)")
    opt = ap.parse_args(argv)
    root = real_data_root(opt.data)
    if root is None:
        print(missing_reason(), file=sys.stderr)
        return 2
    base = LocateConfig()
    if opt.polarisation_term is not None:
        base = dataclasses.replace(base, calibration=dataclasses.replace(
            base.calibration, polarisation=opt.polarisation_term))
    if opt.turn_sector_deg is not None:
        base = dataclasses.replace(base, unwrap=UnwrapConfig(turn_sector_deg=opt.turn_sector_deg))

    def ours(ds: str, table: ReadTable) -> EstimateTable:
        if opt.polarisation:
            b = np.asarray(table.boresight, float)
            ref = np.cross(np.array([0.0, 0.0, 1.0]), b)
            ref /= np.linalg.norm(ref, axis=1, keepdims=True)
            cfg = dataclasses.replace(base, solver=dataclasses.replace(
                base.solver, tag_side=tag_side(ds)))
            return locate_polarised(table, ref, config=cfg, fuse="joint", ci_method="calibrated",
                                    pol=PolarisationConfig(handedness=opt.polarisation)
                                    ).estimates
        return relock.locate(table, config=base, tag_side=tag_side(ds))

    def paper(ds: str, table: ReadTable) -> EstimateTable:
        return relock.locate(table, method="paper", tag_side=tag_side(ds))

    tables = {ds: (read_read_table(root / ds / "reads.csv"), read_truth(root / ds / "truth.csv"))
              for ds in DATASETS}
    print("| dataset | antenna | method | mean cm | median cm | reliable | mean reliable cm | "
          "reliable > 3x CI | CI95 coverage (all / reliable) | paper's tables cm |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    t0 = time.perf_counter()
    for ds, (table, truth) in tables.items():
        res = {"paper": score(paper(ds, table), truth), "ours": score(ours(ds, table), truth)}
        for a in res["ours"]:
            for name, r in res.items():
                s = r.get(a)
                if s is None:
                    continue
                print(f"| {ds} | {a} | {name} | {_cm(s['mean'])} | {_cm(s['median'])} | "
                      f"{s['n_rel']}/{s['n']} | {_cm(s['mean_rel'])} | {s['far_rel']} | "
                      f"{_pct(s['coverage'])} / {_pct(s['coverage_rel'])} | "
                      f"{PAPER_CM.get((ds, a), '—')} |")
    print(f"\n(wall time {time.perf_counter() - t0:.1f} s; priors: tag_side='below' for SBH_*, "
          "none for SBV_V; 'mean' over tags with a finite estimate, 'median' over all (an "
          "unsolved tag counts as infinitely far); an infinite CI covers)")
    if not opt.no_ablation:
        locs: dict[str, Locator] = {"the paper's method": paper}
        for name, kw in ABLATION.items():
            cfg = dataclasses.replace(base, **kw)
            locs[name] = (lambda c: lambda ds, t: relock.locate(t, config=c,
                                                                tag_side=tag_side(ds)))(cfg)
        pooled(locs, tables)
    return 0


if __name__ == "__main__":
    sys.exit(main())
