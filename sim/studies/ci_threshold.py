"""Study `ci-threshold`: error percentiles and tag counts vs the CI rejection threshold.

Fig 18 of "Trajectory Planning of a Moving Robot Empowers 3D Localization of RFID Tags with
a Single Antenna": per antenna, estimates whose CI95 half-width exceeds the threshold on any
coordinate are rejected; the 25/50/75/99th percentiles of the remaining 3D errors and how
many tags remain. Runs on synthetic lab-campaign apertures (``apertures.campaign_reads``:
four tilted antennas, rollup banners, beam-limited reads) or on full testbed simulations of
the built-in lab scenarios (``sim.studies.lab``: MuJoCo world, ray-cast reader, Gen2 MAC);
each estimate comes from ``relock.locate(fuse="none")``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import numpy as np
from pydantic import Field

from sim.outputs.outdir import atomic_path

from .apertures import CampaignAperture, Setup, campaign_reads
from .common import (
    PERCENTILES,
    CampaignStudyConfig,
    Route,
    estimator_params,
    fmt_cm,
    group,
    jsonable,
    locate,
    percentiles,
    pyplot,
    score,
    write_csv,
)
from .engine import Trial, seed_for
from .lab import SCENARIOS

NAME = "ci-threshold"
DESCRIPTION = ("Fig 18: per-antenna error percentiles (25/50/75/99) and tag counts when "
               "estimates with CI95 above 2, 1, 0.5, 0.2 m are rejected")
TRIAL_FN = "sim.studies.ci_threshold:run_trial"
ROUTES = {"V": 1, "S": 2}


class Config(CampaignStudyConfig):
    """Resolved configuration of the ci-threshold study."""

    setups: Annotated[tuple[Setup, ...], Field(min_length=1)] = (
        "back2back", "side2side", "single", "horizontal")
    routes: Annotated[tuple[Route, ...], Field(min_length=1)] = ("V", "S")
    iterations: int = Field(10, ge=1)
    thresholds_m: tuple[float, ...] = (2.0, 1.0, 0.5, 0.2)


PRESETS = {"quick": Config(iterations=1, routes=("V",)), "full": Config(iterations=3)}


def trial_fn(cfg: Config) -> str:
    return "sim.studies.lab:run_trial" if cfg.source == "testbed" else TRIAL_FN


def trials(cfg: Config, seed: int) -> list[Trial]:
    base = cfg.aperture.model_dump(mode="json")
    out = []
    if cfg.source == "testbed":
        ants = [str(k + 1) for k in range(len(cfg.aperture.antenna_heights_m))]
        for i in range(cfg.iterations):
            for si, setup in enumerate(cfg.setups):
                for route in cfg.routes:
                    p = {"scenario": SCENARIOS[(setup, route)], "setup": setup, "route": route,
                         "iteration": i, "antennas": ants, "downsample": [1],
                         "pose_source": cfg.pose_source,
                         "estimator": estimator_params(cfg.estimator)}
                    out.append(Trial(p, seed_for(seed, i, si, ROUTES[route])))
        return out
    for i in range(cfg.iterations):
        for si, setup in enumerate(cfg.setups):
            for route in cfg.routes:
                p = dict(base, setup=setup, n_turns=ROUTES[route])
                p.update(route=route, iteration=i,
                         estimator=estimator_params(cfg.estimator))
                out.append(Trial(p, seed_for(seed, i, si, ROUTES[route])))
    return out


def run_trial(params: dict[str, Any], seed: int) -> dict[str, Any]:
    """Per-antenna lists (aligned with the tags) of 3D error [m], max CI [m] and ok flags."""
    keys = ("route", "iteration", "estimator")
    cfg = CampaignAperture(**{k: v for k, v in params.items() if k not in keys})
    run = campaign_reads(cfg, seed)
    est = locate(run.table, params.get("estimator"), fuse="none")
    out: dict[str, Any] = {"n_tags": len(run.tag_ids), "n_reads": len(run.table.t_s)}
    for k in range(len(cfg.antenna_heights_m)):
        s = score(est, run.tag_ids, run.tag_pos_m, str(k + 1))
        out[f"err_3d_a{k + 1}"] = jsonable(s["err_3d"])
        out[f"ci_max_a{k + 1}"] = jsonable(np.where(s["ok"], s["ci_max"], np.inf))
    return out


def _field(rec: dict, name: str, k: int) -> np.ndarray:
    """Per-tag list of antenna k from a synthetic (`*_a1`) or testbed (`*_a1_d1`) record."""
    res = rec["result"]
    v = res.get(f"{name}_a{k}", res.get(f"{name}_a{k}_d1"))
    if v is None:
        return np.zeros(0)
    return np.asarray(v, dtype=np.float64)


def aggregate(cfg: Config, records: list[dict]) -> list[dict[str, Any]]:
    """Rows per (antenna, threshold), pooled over setups, routes and iterations; threshold
    inf is the initial (nothing rejected) distribution of the solved tags."""
    rows = []
    n_ant = len(cfg.aperture.antenna_heights_m)
    scopes = [("all", records)] + [(s, recs) for (s,), recs in group(records, ("setup",)).items()]
    for scope, recs in scopes:
        total = int(sum(r["result"]["n_tags"] for r in recs))
        for k in range(1, n_ant + 1):
            err = np.concatenate([_field(r, "err_3d", k) for r in recs])
            ci = np.concatenate([_field(r, "ci_max", k) for r in recs])
            solved = np.isfinite(err)
            for thr in (float("inf"), *cfg.thresholds_m):
                keep = solved & (ci < thr) if np.isfinite(thr) else solved
                row: dict[str, Any] = {"scope": scope, "antenna": str(k),
                                       "height_m": cfg.aperture.antenna_heights_m[k - 1],
                                       "threshold_m": thr, "n_tags": int(keep.sum()),
                                       "n_total": total}
                row.update(percentiles(err[keep]))
                row["mean_m"] = float(err[keep].mean()) if keep.any() else float("nan")
                rows.append(row)
    return rows


def _plot(cfg: Config, agg: list[dict], out_dir: Path) -> str:
    plt = pyplot()
    n_ant = len(cfg.aperture.antenna_heights_m)
    fig, axes = plt.subplots(1, n_ant, figsize=(3.3 * n_ant, 3.2), squeeze=False, sharey=True)
    labels = ["none"] + [f"{100 * t:.0f}" for t in cfg.thresholds_m]
    for k in range(1, n_ant + 1):
        ax = axes[0, k - 1]
        rs = [r for r in agg if r["scope"] == "all" and r["antenna"] == str(k)]
        x = np.arange(len(rs))
        for p, m in zip(PERCENTILES, "v^os"):
            ax.semilogy(x, [100 * r[f"p{p}_m"] for r in rs], m + "-", ms=4, label=f"p{p}")
        for xi, r in zip(x, rs):
            ax.annotate(str(r["n_tags"]), (xi, 100 * r["p25_m"]) if np.isfinite(r["p25_m"])
                        else (xi, 1.0), textcoords="offset points", xytext=(0, -12),
                        ha="center", fontsize=7)
        ax.set_xticks(x, labels)
        ax.set_xlabel("CI threshold [cm]")
        ax.set_title(f"antenna {k} (z={cfg.aperture.antenna_heights_m[k - 1]} m)", fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
    axes[0, 0].set_ylabel("3D error [cm] (numbers: tags kept)")
    axes[0, -1].legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(out_dir / "ci_threshold.png", suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return "ci_threshold.png"


def _source_text(cfg: Config) -> str:
    if cfg.source == "testbed":
        return (f"full testbed simulations of the built-in lab scenarios (ray-cast reader, Gen2 "
                f"MAC; {'true' if cfg.pose_source == 'gt' else 'SLAM'} antenna poses)")
    a = cfg.aperture
    return (f"synthetic lab-campaign apertures (rho {a.rho} i.i.d. + scatterer {a.scatter_rho} "
            f"+ floor {a.floor_rho}; pose error {a.pose_error_m} m)")


def report(cfg: Config, records: list[dict], out_dir: Path) -> str:
    agg = aggregate(cfg, records)
    write_csv(out_dir / "ci_threshold.csv", agg)
    png = _plot(cfg, agg, out_dir)
    lines = [
        f"Source: {_source_text(cfg)} (setups {', '.join(cfg.setups)}; routes "
        f"{', '.join(cfg.routes)}; {cfg.iterations} iteration(s)).",
        "",
        "| antenna | CI threshold [cm] | tags kept / solved | p25 | p50 | p75 | p99 [cm] |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in agg:
        if r["scope"] != "all":
            continue
        thr = "none" if not np.isfinite(r["threshold_m"]) else f"{100 * r['threshold_m']:.0f}"
        solved = next(a["n_tags"] for a in agg if a["scope"] == "all"
                      and a["antenna"] == r["antenna"] and not np.isfinite(a["threshold_m"]))
        lines.append(f"| {r['antenna']} | {thr} | {r['n_tags']} / {solved} | "
                     + " | ".join(fmt_cm(r[f"p{p}_m"]) for p in PERCENTILES) + " |")
    lines += ["", f"Files: ci_threshold.csv (also per setup), {png}"]
    return "\n".join(lines)
