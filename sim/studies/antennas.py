"""Study `antennas`: fused 3D error vs the number of antennas, k-means vs joint fusion.

Fig 21 of "Trajectory Planning of a Moving Robot Empowers 3D Localization of RFID Tags with
a Single Antenna" groups tags by how many single-antenna solutions were available. Here
two views, on full testbed simulations of the lab scenarios or on synthetic lab-campaign
apertures (four antennas at 0.63/1.07/1.53/1.93 m, tilted):

* subsets — every subset of k antennas (k = 1..4) is given to ``relock.locate`` with
  ``fuse="kmeans"`` and ``fuse="joint"``; the fused row of each tag is scored;
* available — all antennas are given; each tag's fused error is grouped by how many of its
  per-antenna estimates were reliable (the paper's reading of "available").
"""

from __future__ import annotations

from itertools import combinations
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field

from relock.io import ReadTable
from sim.outputs.outdir import atomic_path

from . import lab
from .apertures import CampaignAperture, Setup, campaign_reads, subset_rows
from .common import (
    PERCENTILES,
    CampaignStudyConfig,
    Route,
    estimator_params,
    fmt_cm,
    jsonable,
    locate,
    percentiles,
    pyplot,
    score,
    write_csv,
)
from .engine import Trial, seed_for

#: The fusion methods the antennas study compares.
Fusion = Literal["kmeans", "joint"]

NAME = "antennas"
DESCRIPTION = ("Fig 21: fused error percentiles vs the number of antennas (1-4), k-means "
               "and joint fusion side by side")
TRIAL_FN = "sim.studies.antennas:run_trial"
ROUTES = {"V": 1, "S": 2}


class Config(CampaignStudyConfig):
    """Resolved configuration of the antennas study."""

    setups: Annotated[tuple[Setup, ...], Field(min_length=1)] = ("back2back", "side2side", "single")
    routes: Annotated[tuple[Route, ...], Field(min_length=1)] = ("V", "S")
    iterations: int = Field(8, ge=1)
    methods: Annotated[tuple[Fusion, ...], Field(min_length=1)] = ("kmeans", "joint")
    ci_threshold_m: float = Field(1.0, gt=0.0)


PRESETS = {"quick": Config(iterations=1, setups=("side2side", "single"), routes=("V",)),
           "full": Config(iterations=3)}


def trial_fn(cfg: Config) -> str:
    return "sim.studies.antennas:run_testbed_trial" if cfg.source == "testbed" else TRIAL_FN


def trials(cfg: Config, seed: int) -> list[Trial]:
    base = cfg.aperture.model_dump(mode="json")
    out = []
    if cfg.source == "testbed":
        ants = [str(k + 1) for k in range(len(cfg.aperture.antenna_heights_m))]
        for i in range(cfg.iterations):
            for si, setup in enumerate(cfg.setups):
                for route in cfg.routes:
                    p = {"scenario": lab.SCENARIOS[(setup, route)], "setup": setup,
                         "route": route, "iteration": i, "antennas": ants,
                         "methods": list(cfg.methods), "ci_threshold_m": cfg.ci_threshold_m,
                         "pose_source": cfg.pose_source,
                         "estimator": estimator_params(cfg.estimator)}
                    out.append(Trial(p, seed_for(seed, i, si, ROUTES[route])))
        return out
    for i in range(cfg.iterations):
        for si, setup in enumerate(cfg.setups):
            for route in cfg.routes:
                p = dict(base, setup=setup, n_turns=ROUTES[route])
                p.update(route=route, iteration=i, methods=list(cfg.methods),
                         estimator=estimator_params(cfg.estimator),
                         ci_threshold_m=cfg.ci_threshold_m)
                out.append(Trial(p, seed_for(seed, i, si, ROUTES[route])))
    return out


def run_trial(params: dict[str, Any], seed: int) -> dict[str, Any]:
    """Synthetic campaign: fused errors [m] per method and subset size."""
    keys = ("route", "iteration", "methods", "ci_threshold_m", "estimator")
    cfg = CampaignAperture(**{k: v for k, v in params.items() if k not in keys})
    run = campaign_reads(cfg, seed)
    ids = [str(k + 1) for k in range(len(cfg.antenna_heights_m))]
    return fusion_results(run.table, run.tag_ids, run.tag_pos_m, ids, params)


def run_testbed_trial(params: dict[str, Any], seed: int) -> dict[str, Any]:
    """Testbed simulation of params["scenario"]: fused errors [m] per method and subset."""
    table, tag_ids, tag_pos = lab.simulate(params["scenario"], params.get("overrides", {}),
                                           seed, params.get("pose_source", "gt"))
    return fusion_results(table, tag_ids, tag_pos, [str(a) for a in params["antennas"]], params)


def fusion_results(table: ReadTable, tag_ids: np.ndarray, tag_pos_m: np.ndarray, ids: list[str],
                   params: dict[str, Any]) -> dict[str, Any]:
    """Per method m: all-antenna fused errors grouped by reliable antennas (avail_*), and
    fused errors of every k-subset of antennas (sub_*), lists over subsets x tags."""
    thr = float(params["ci_threshold_m"])
    est_opts = params.get("estimator")
    out: dict[str, Any] = {"n_tags": len(tag_ids)}
    for m in params["methods"]:
        est = locate(table, est_opts, fuse=m, ci_threshold_m=thr)
        fused = score(est, tag_ids, tag_pos_m, "fused")
        n_avail = np.zeros(len(tag_ids), dtype=np.int64)
        for a in ids:
            s = score(est, tag_ids, tag_pos_m, a)
            n_avail += (s["ok"] & (s["ci_max"] < thr)).astype(np.int64)
        out[f"avail_err_{m}"] = jsonable(np.where(fused["ok"], fused["err_3d"], np.nan))
        out[f"avail_n_{m}"] = [int(v) for v in n_avail]
        out[f"avail_reliable_{m}"] = jsonable(fused["ok"] & (fused["ci_max"] < thr))
        for k in range(1, len(ids) + 1):
            errs, rel = [], []
            for sub in combinations(ids, k):
                t = subset_rows(table, np.isin(table.antenna, sub))
                e = locate(t, est_opts, fuse=m, ci_threshold_m=thr)
                s = score(e, tag_ids, tag_pos_m, "fused")
                if k == 1 and not s["ok"].any():  # no fused row for one antenna
                    s = score(e, tag_ids, tag_pos_m, sub[0])
                errs.append(np.where(s["ok"], s["err_3d"], np.nan))
                rel.append(s["ok"] & (s["ci_max"] < thr))
            out[f"sub_err_{m}_k{k}"] = jsonable(np.concatenate(errs))
            out[f"sub_reliable_{m}_k{k}"] = jsonable(np.concatenate(rel))
    return out


def aggregate(cfg: Config, records: list[dict]) -> list[dict[str, Any]]:
    """Percentile rows per (view, method, k), pooled over setups, routes, iterations."""
    n_ant = len(cfg.aperture.antenna_heights_m)
    rows = []

    def cat(field: str) -> np.ndarray:
        return np.concatenate([np.asarray(r["result"][field], float) for r in records])

    for m in cfg.methods:
        for k in range(1, n_ant + 1):
            err = cat(f"sub_err_{m}_k{k}")
            rel = cat(f"sub_reliable_{m}_k{k}") > 0.5
            for only_rel in (False, True):
                sel = np.isfinite(err) & (rel if only_rel else True)
                row: dict[str, Any] = {"view": "subsets", "method": m, "k": k,
                                       "reliable_only": only_rel, "n": int(sel.sum())}
                row.update(percentiles(err[sel]))
                rows.append(row)
        err, n = cat(f"avail_err_{m}"), cat(f"avail_n_{m}")
        rel = cat(f"avail_reliable_{m}") > 0.5
        for k in range(0, n_ant + 1):
            sel = np.isfinite(err) & (n == k)
            row = {"view": "available", "method": m, "k": k, "reliable_only": False,
                   "n": int(sel.sum())}
            row.update(percentiles(err[sel]))
            rows.append(row)
            sel = sel & rel
            row = {"view": "available", "method": m, "k": k, "reliable_only": True,
                   "n": int(sel.sum())}
            row.update(percentiles(err[sel]))
            rows.append(row)
    return rows


def _plot(cfg: Config, agg: list[dict], out_dir: Path) -> str:
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4), squeeze=False, sharey=True)
    for ax, view in zip(axes[0], ("subsets", "available")):
        for mi, m in enumerate(cfg.methods):
            rs = [r for r in agg if r["view"] == view and r["method"] == m
                  and r["reliable_only"] == (view == "available") and r["k"] >= 1]
            x = np.array([r["k"] for r in rs]) + (mi - 0.5) * 0.18
            for p, mk in zip(PERCENTILES, "v^os"):
                ax.semilogy(x, [100 * r[f"p{p}_m"] for r in rs], mk, ms=5,
                            color=f"C{mi}", label=f"{m} p{p}" if p == 50 else None,
                            alpha=1.0 if p == 50 else 0.5)
            ax.plot(x, [100 * r["p50_m"] for r in rs], "-", color=f"C{mi}")
        ax.set_xticks(range(1, len(cfg.aperture.antenna_heights_m) + 1))
        ax.set_xlabel("number of antennas" if view == "subsets"
                      else "reliable single-antenna solutions")
        ax.set_title(f"{view} (markers: p25 v, p50 ^, p75 o, p99 s)", fontsize=8)
        ax.grid(True, which="both", alpha=0.3)
    axes[0, 0].set_ylabel("fused 3D error [cm]")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(out_dir / "antennas.png", suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return "antennas.png"


def _source_text(cfg: Config) -> str:
    if cfg.source == "testbed":
        return ("full testbed simulations of the built-in lab scenarios (ray-cast reader, Gen2 "
                f"MAC; {'true' if cfg.pose_source == 'gt' else 'SLAM'} antenna poses)")
    return "synthetic lab-campaign apertures"


def report(cfg: Config, records: list[dict], out_dir: Path) -> str:
    agg = aggregate(cfg, records)
    write_csv(out_dir / "antennas.csv", agg)
    png = _plot(cfg, agg, out_dir)
    lines = [
        f"Source: {_source_text(cfg)} (setups {', '.join(cfg.setups)}; routes "
        f"{', '.join(cfg.routes)}; {cfg.iterations} iteration(s); CI threshold "
        f"{cfg.ci_threshold_m} m).",
        "",
        "Subsets of k antennas, all fused rows (p25 / p50 / p75 / p99 [cm], n):",
        "",
        "| k | " + " | ".join(cfg.methods) + " |",
        "|---|" + "---|" * len(cfg.methods),
    ]
    n_ant = len(cfg.aperture.antenna_heights_m)
    for k in range(1, n_ant + 1):
        cells = []
        for m in cfg.methods:
            r = next(a for a in agg if a["view"] == "subsets" and a["method"] == m
                     and a["k"] == k and not a["reliable_only"])
            cells.append(" / ".join(fmt_cm(r[f"p{p}_m"]) for p in PERCENTILES) + f" ({r['n']})")
        lines.append(f"| {k} | " + " | ".join(cells) + " |")
    lines += ["", "Grouped by reliable single-antenna solutions (paper's view), reliable fused "
              "rows only:", "", "| available | " + " | ".join(cfg.methods) + " |",
              "|---|" + "---|" * len(cfg.methods)]
    for k in range(1, n_ant + 1):
        cells = []
        for m in cfg.methods:
            r = next(a for a in agg if a["view"] == "available" and a["method"] == m
                     and a["k"] == k and a["reliable_only"])
            cells.append(" / ".join(fmt_cm(r[f"p{p}_m"]) for p in PERCENTILES) + f" ({r['n']})")
        lines.append(f"| {k} | " + " | ".join(cells) + " |")
    lines += ["", f"Files: antennas.csv, {png}"]
    return "\n".join(lines)
