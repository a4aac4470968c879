"""Study `trajectory`: route curvature (width W, one or two turns) vs multipath ratio rho.

Section III-C, Figs 9-10 of "Trajectory Planning of a Moving Robot Empowers 3D Localization
of RFID Tags with a Single Antenna": one tilted antenna, N reads per tag along a single-turn
or double-turn route of length L and width W, tags uniform in a box beside the route,
phase = LOS + i.i.d. two-ray multipath deviation (``relock.multipath.sample``) + Gaussian
noise; each iteration is solved by ``relock.locate(fuse="none")``.

Iteration i uses the same seed for every (route, W, rho) cell (common random numbers): the
same tags, offsets and uniform draws, so curves differ by the condition, not by luck.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from relock.io import ReadTable
from sim.outputs import report as run_report
from sim.outputs.outdir import atomic_path

from . import lab
from .apertures import TrajectoryAperture, subset_rows, trajectory_reads
from .common import (
    EstimatorOptions,
    estimator_params,
    finite_mean,
    finite_median,
    fmt_cm,
    group,
    jsonable,
    locate,
    pooled,
    pyplot,
    score,
    write_csv,
)
from .engine import Trial, seed_for

NAME = "trajectory"
DESCRIPTION = (
    "Figs 9-10: single- vs double-turn routes, width W 0-1 m, multipath rho 0.1-0.9: "
    "mean error and CI95 vs W, minimum W for a CI target vs rho"
)
TRIAL_FN = "sim.studies.trajectory:run_trial"
ROUTES = {"single": 1, "double": 2}


class LabRun(BaseModel):
    """The second run: full testbed simulations of a lab scene with the route reshaped."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    scenario: str = "single_v"
    widths_m: tuple[float, ...] = (0.1, 0.3, 0.6, 1.0)
    iterations: int = Field(1, ge=1)
    antenna: str = "1"
    max_reads_per_tag: int = Field(200, ge=8)  # the paper's N, evenly subsampled
    pose_source: Literal["gt", "slam"] = "gt"


#: Route overrides of the lab scene per route type (scenario route generators).
LAB_ROUTES: dict[str, dict[str, Any]] = {
    "single": {"route.kind": "v"}, "double": {"route.kind": "s", "route.turns": 2}}


class Config(BaseModel):
    """Resolved configuration of the trajectory study."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    routes: tuple[str, ...] = ("single", "double")
    widths_m: tuple[float, ...] = tuple(np.round(np.linspace(0.0, 1.0, 21), 3).tolist())
    rhos: tuple[float, ...] = (0.1, 0.3, 0.5, 0.7, 0.9)
    iterations: int = Field(100, ge=1)
    ci_targets_m: tuple[float, ...] = (0.1, 0.2, 0.5)
    aperture: TrajectoryAperture = TrajectoryAperture()
    estimator: EstimatorOptions = EstimatorOptions()
    lab: LabRun | None = None  # second run: ray-cast reader in a lab scene (sim.testbed)


PRESETS: dict[str, Config] = {
    "quick": Config(widths_m=(0.0, 0.05, 0.1, 0.2, 0.3, 0.5, 0.7, 1.0), iterations=6,
                    lab=LabRun()),
    "full": Config(iterations=100, lab=LabRun(widths_m=(0.05, 0.1, 0.2, 0.3, 0.5, 0.7, 1.0),
                                              iterations=3)),
}


def trials(cfg: Config, seed: int) -> list[Trial]:
    """One trial per (iteration, route, W, rho); iteration i's seed is shared by all cells.
    With cfg.lab, first one testbed trial per (lab iteration, route, W)."""
    base = cfg.aperture.model_dump(mode="json")
    out = []
    if cfg.lab is not None:  # heavy testbed trials first: better packing, honest ETA
        lab = cfg.lab
        for i in range(lab.iterations):
            s = seed_for(seed, 10_000 + i)
            for route in cfg.routes:
                for w in lab.widths_m:
                    ov = dict(LAB_ROUTES[route], **{"route.width_m": float(w)})
                    out.append(Trial({
                        "reader": "lab", "scenario": lab.scenario, "overrides": ov,
                        "route": route, "width_m": float(w), "rho": None, "iteration": i,
                        "antenna": lab.antenna, "max_reads_per_tag": lab.max_reads_per_tag,
                        "pose_source": lab.pose_source,
                        "estimator": estimator_params(cfg.estimator)}, s, kind="lab"))
    for i in range(cfg.iterations):
        s = seed_for(seed, i)
        for route in cfg.routes:
            for w in cfg.widths_m:
                for rho in cfg.rhos:
                    p = dict(base, n_turns=ROUTES[route], width_m=float(w), rho=float(rho))
                    p.update(route=route, iteration=i,
                             estimator=estimator_params(cfg.estimator))
                    out.append(Trial(p, s, kind="two-ray"))
    return out


def cap_reads(table: ReadTable, n_max: int) -> ReadTable:
    """At most n_max reads per tag, evenly spread over each tag's time-ordered reads."""
    o = np.lexsort((table.t_s, table.tag))
    tag = table.tag[o]
    starts = np.r_[0, np.flatnonzero(tag[1:] != tag[:-1]) + 1] if len(o) else np.zeros(0, int)
    counts = np.diff(np.r_[starts, len(o)])
    n = np.repeat(counts, counts)
    rank = np.arange(len(o)) - np.repeat(starts, counts)
    keep_sorted = (n <= n_max) | ((rank + 1) * n_max // n > rank * n_max // n)
    keep = np.zeros(len(o), dtype=bool)
    keep[o[keep_sorted]] = True
    return subset_rows(table, keep)


def _run_lab_trial(params: dict[str, Any], seed: int) -> dict[str, Any]:
    table, ids, pos = lab.simulate(params["scenario"], params["overrides"], seed,
                                   params.get("pose_source", "gt"))
    table = subset_rows(table, table.antenna == params["antenna"])
    table = cap_reads(table, int(params["max_reads_per_tag"]))
    est = locate(table, params.get("estimator"), fuse="none")
    return _result(score(est, ids, pos, params["antenna"]))


def run_trial(params: dict[str, Any], seed: int) -> dict[str, Any]:
    """Simulate and solve one iteration; per-tag errors and CIs [m] as lists.

    params["reader"] == "lab": a testbed simulation of a lab scene (see LabRun); otherwise
    the paper's synthetic two-ray aperture (TrajectoryAperture fields).
    """
    if params.get("reader") == "lab":
        return _run_lab_trial(params, seed)
    p = {k: v for k, v in params.items() if k not in ("route", "iteration", "estimator")}
    cfg = TrajectoryAperture(**p)
    run = trajectory_reads(cfg, seed)
    est = locate(run.table, params.get("estimator"), fuse="none")
    return _result(score(est, run.tag_ids, run.tag_pos_m, "1"))


def _result(s: dict[str, np.ndarray]) -> dict[str, Any]:
    bad = ~s["ok"]  # unsolved tags (e.g. degenerate geometry) are counted, not averaged
    for k in ("err_x", "err_y", "err_z", "err_3d"):
        s[k][bad] = np.nan
    for k in ("ci_x", "ci_y", "ci_z"):
        s[k][bad] = np.inf
    out: dict[str, Any] = {k: jsonable(s[k]) for k in
                           ("err_x", "err_y", "err_z", "err_3d", "ci_x", "ci_y", "ci_z")}
    out["n_ok"] = int(s["ok"].sum())
    out["mean_err_3d_m"] = finite_mean(s["err_3d"])
    return out


def aggregate(cfg: Config, records: list[dict], reader: str = "two-ray"
              ) -> list[dict[str, Any]]:
    """One row per (route, W, rho) of one reader ("two-ray" or "lab"): mean and median
    errors and CIs [m] per axis, counts."""
    rows = []
    mine = [r for r in records if r["params"].get("reader", "two-ray") == reader]
    for (route, w, rho), recs in group(mine, ("route", "width_m", "rho")).items():
        row: dict[str, Any] = {"reader": reader, "route": route, "width_m": w, "rho": rho,
                               "iterations": len(recs)}
        for k in ("err_x", "err_y", "err_z", "err_3d"):
            row[f"mean_{k}_m"] = finite_mean(pooled(recs, k))
            row[f"median_{k}_m"] = finite_median(pooled(recs, k))
        for k in ("ci_x", "ci_y", "ci_z"):
            row[f"mean_{k}_m"] = finite_mean(pooled(recs, k))
            row[f"median_{k}_m"] = finite_median(pooled(recs, k))
        ci_max = np.maximum.reduce([pooled(recs, k) for k in ("ci_x", "ci_y", "ci_z")])
        row["median_ci_max_m"] = finite_median(ci_max)
        row["mean_ci_max_m"] = max(row["mean_ci_x_m"], row["mean_ci_y_m"], row["mean_ci_z_m"])
        row["n_tags"] = int(pooled(recs, "err_3d").size)
        row["n_ok"] = int(sum(r["result"]["n_ok"] for r in recs))
        rows.append(row)
    rows.sort(key=lambda r: (cfg.routes.index(r["route"]), r["width_m"], r["rho"] or 0.0))
    return rows


def min_widths(cfg: Config, agg: list[dict]) -> list[dict[str, Any]]:
    """Smallest W whose mean CI of every coordinate is below each target: the first grid
    point (min_width_grid_m) and the crossing interpolated in log CI from the grid point
    before it (min_width_m). NaN when no W of the grid reaches the target."""
    out = []
    for route in cfg.routes:
        for rho in cfg.rhos:
            cells = sorted((r for r in agg if r["route"] == route and r["rho"] == rho),
                           key=lambda r: r["width_m"])
            w = np.array([r["width_m"] for r in cells], dtype=float)
            ci = np.array([r["mean_ci_max_m"] for r in cells], dtype=float)
            for target in cfg.ci_targets_m:
                hit = np.flatnonzero(np.isfinite(ci) & (ci < target))
                grid = interp = float("nan")
                if hit.size:
                    i = int(hit[0])
                    grid = interp = float(w[i])
                    if i > 0 and np.isfinite(ci[i - 1]) and ci[i - 1] > ci[i] > 0:
                        f = (np.log(ci[i - 1]) - np.log(target)) / (np.log(ci[i - 1])
                                                                     - np.log(ci[i]))
                        interp = float(w[i - 1] + f * (w[i] - w[i - 1]))
                out.append({"route": route, "rho": rho, "ci_target_m": target,
                            "min_width_m": interp, "min_width_grid_m": grid})
    return out


def _y_range(values: list[float]) -> tuple[float, float]:
    v = np.asarray(values, float)
    v = v[np.isfinite(v) & (v > 0)]
    return (float(v.min()) / 1.3, float(v.max()) * 1.3) if v.size else (1.0, 10.0)


#: What the study plots draw: medians over tags (one tag's CI of 10⁴ cm can make a mean).
MEDIAN_NOTE = "medians over tags (means, which a few outliers dominate: trajectory_summary.csv)"


def _plots(cfg: Config, agg: list[dict], mw: list[dict], out_dir: Path) -> list[str]:
    plt = pyplot()
    cmap = plt.get_cmap("viridis")
    colors = {rho: cmap(i / max(len(cfg.rhos) - 1, 1)) for i, rho in enumerate(cfg.rhos)}
    files = []
    for kind, cols, ylabel in (
        ("error", ("median_err_x_m", "median_err_y_m", "median_err_z_m", "median_err_3d_m"),
         "median error [cm]"),
        ("ci", ("median_ci_x_m", "median_ci_y_m", "median_ci_z_m"),
         "median CI95 half-width [cm]"),
    ):
        fig, axes = plt.subplots(len(cfg.routes), len(cols), figsize=(3.2 * len(cols) + 1.2,
                                 2.8 * len(cfg.routes) + 0.4), squeeze=False, sharex=True)
        for i, route in enumerate(cfg.routes):
            for j, col in enumerate(cols):
                ax = axes[i, j]
                ys = []
                for rho in cfg.rhos:
                    cells = sorted((r for r in agg if r["route"] == route and r["rho"] == rho),
                                   key=lambda r: r["width_m"])
                    y = [100 * r[col] for r in cells]
                    ys += y
                    ax.plot([100 * r["width_m"] for r in cells], y, "o-", ms=3,
                            color=colors[rho], label=f"ρ = {rho}")
                run_report.log_axis(ax, "y", *_y_range(ys))
                ax.set_title(f"{route}-turn: {col.split('_')[2]}", fontsize=9)
                ax.grid(True, which="major", alpha=0.35)
                ax.grid(True, which="minor", alpha=0.1)
                if i == len(cfg.routes) - 1:
                    ax.set_xlabel("W [cm]")
                if j == 0:
                    ax.set_ylabel(ylabel)
        run_report.legend_outside(axes[0, -1], title="multipath")
        fig.text(0.01, 0.005, MEDIAN_NOTE, fontsize=7, color="0.3", va="bottom")
        fig.tight_layout(rect=(0, 0.03, 1, 1))
        name = f"trajectory_{kind}.png"
        with atomic_path(out_dir / name, suffix=".png") as tmp:
            fig.savefig(tmp, dpi=110)
        plt.close(fig)
        files.append(name)
    fig, axes = plt.subplots(1, len(cfg.routes), figsize=(4 * len(cfg.routes) + 1.3, 3),
                             squeeze=False, sharey=True)
    for i, route in enumerate(cfg.routes):
        ax = axes[0, i]
        for target, marker in zip(cfg.ci_targets_m, "sdo^v"):
            cells = [r for r in mw if r["route"] == route and r["ci_target_m"] == target]
            ax.plot([r["rho"] for r in cells], [100 * r["min_width_m"] for r in cells],
                    marker + "-", label=f"mean CI95 < {100 * target:.0f} cm")
        ax.set_title(f"{route}-turn: minimum W", fontsize=9)
        ax.set_xlabel("ρ")
        ax.grid(True, alpha=0.3)
    axes[0, 0].set_ylabel("W [cm]")
    run_report.legend_outside(axes[0, -1], title="target (paper's rule)")
    fig.tight_layout()
    with atomic_path(out_dir / "trajectory_min_width.png", suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    files.append("trajectory_min_width.png")
    return files


#: Section III-C's quoted numbers at W = 10 cm [m] (mean 3D error, CI), for the summary.
PAPER_W10 = {"single": (0.18, 0.80), "double": (0.08, 0.35)}


def report(cfg: Config, records: list[dict], out_dir: Path) -> str:
    """Write trajectory_summary.csv, trajectory_min_width.csv and plots; return markdown."""
    agg = aggregate(cfg, records)
    mw = min_widths(cfg, agg)
    write_csv(out_dir / "trajectory_summary.csv", agg)
    write_csv(out_dir / "trajectory_min_width.csv", mw)
    files = _plots(cfg, agg, mw, out_dir)
    lines = [
        "Reader model: the paper's two-ray model (i.i.d. multipath deviation + N(0, "
        f"{cfg.aperture.noise_rad} rad)); {cfg.aperture.n_tags} tags, "
        f"{cfg.aperture.n_reads} reads per tag, L = {cfg.aperture.length_m} m, "
        f"{cfg.iterations} iterations per cell.",
        "",
        "Mean 3D error / mean CI95 (max over x, y, z) [cm], averaged over ρ:",
        "",
        "| W [cm] | " + " | ".join(f"{r}-turn err | {r}-turn CI" for r in cfg.routes) + " |",
        "|---|" + "---|---|" * len(cfg.routes),
    ]
    for w in cfg.widths_m:
        cells = []
        for route in cfg.routes:
            rs = [r for r in agg if r["route"] == route and r["width_m"] == w]
            cells += [fmt_cm(float(np.mean([r["mean_err_3d_m"] for r in rs]))),
                      fmt_cm(float(np.mean([r["mean_ci_max_m"] for r in rs])))]
        lines.append(f"| {100 * w:.0f} | " + " | ".join(cells) + " |")
    if 0.1 in cfg.widths_m:
        lines += ["", "At W = 10 cm (paper, Sec. III-C: single-turn 18 cm / 80 cm, "
                  "double-turn 8 cm / 35 cm, mean error / CI):", ""]
        for route in cfg.routes:
            rs = [r for r in agg if r["route"] == route and r["width_m"] == 0.1]
            per = ", ".join(f"ρ={r['rho']}: {fmt_cm(r['mean_err_3d_m'])} / "
                            f"{fmt_cm(r['mean_ci_max_m'])}" for r in rs)
            lines.append(f"- {route}-turn: {per}")
    lines += ["", "Minimum W [cm] with mean CI95 < target for every coordinate (interpolated "
              "between grid points; paper, ρ = 0.9, CI < 20 cm: single 60, double 30):", "",
              "| route | target [cm] | " + " | ".join(f"ρ={r}" for r in cfg.rhos) + " |",
              "|---|---|" + "---|" * len(cfg.rhos)]
    for route in cfg.routes:
        for target in cfg.ci_targets_m:
            vals = [fmt_cm(r["min_width_m"]) for r in mw
                    if r["route"] == route and r["ci_target_m"] == target]
            lines.append(f"| {route} | {100 * target:.0f} | " + " | ".join(vals) + " |")
    if cfg.lab is not None:
        lab_agg = aggregate(cfg, records, reader="lab")
        write_csv(out_dir / "trajectory_lab.csv", lab_agg)
        files.append(_lab_plot(cfg, agg, lab_agg, out_dir))
        lab = cfg.lab
        lines += ["", f"Second run, ray-cast reader in the lab scene `{lab.scenario}` (route "
                  f"reshaped: single = `v`, double = `s` with 2 turns; antenna {lab.antenna}; "
                  f"at most {lab.max_reads_per_tag} reads per tag; {lab.iterations} "
                  f"iteration(s); {'true' if lab.pose_source == 'gt' else 'SLAM'} poses). "
                  "Mean 3D error / mean CI95 max [cm] (tags solved / tags):", "",
                  "| W [cm] | " + " | ".join(f"{r}-turn" for r in cfg.routes) + " |",
                  "|---|" + "---|" * len(cfg.routes)]
        for w in lab.widths_m:
            cells = []
            for route in cfg.routes:
                r = next((a for a in lab_agg if a["route"] == route and a["width_m"] == w), None)
                cells.append("—" if r is None else f"{fmt_cm(r['mean_err_3d_m'])} / "
                             f"{fmt_cm(r['mean_ci_max_m'])} ({r['n_ok']}/{r['n_tags']})")
            lines.append(f"| {100 * w:.0f} | " + " | ".join(cells) + " |")
        files.append("trajectory_lab.csv")
    lines += ["", "Files: trajectory_summary.csv, trajectory_min_width.csv, "
              + ", ".join(files)]
    return "\n".join(lines)


def _lab_plot(cfg: Config, agg: list[dict], lab_agg: list[dict], out_dir: Path) -> str:
    """Lab-scene medians (solid) beside the two-ray model's at each rho (faint, dashed)."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10.5, 3.6), squeeze=False)
    for j, (col, label) in enumerate((("median_err_3d_m", "median 3D error [cm]"),
                                      ("median_ci_max_m", "median CI95 (max of x, y, z) [cm]"))):
        ax = axes[0, j]
        ys: list[float] = []
        for ri, route in enumerate(cfg.routes):
            for rho in cfg.rhos:
                cells = sorted((r for r in agg if r["route"] == route and r["rho"] == rho),
                               key=lambda r: r["width_m"])
                y = [100 * r[col] for r in cells]
                ys += y
                ax.plot([100 * r["width_m"] for r in cells], y, "--", color=f"C{ri}",
                        alpha=0.25 + 0.5 * rho, lw=1)
            cells = sorted((r for r in lab_agg if r["route"] == route),
                           key=lambda r: r["width_m"])
            y = [100 * r[col] for r in cells]
            ys += y
            ax.plot([100 * r["width_m"] for r in cells], y, "o-", color=f"C{ri}", lw=2,
                    label=f"{route}-turn, lab scene")
        run_report.log_axis(ax, "y", *_y_range(ys))
        ax.set_xlabel("W [cm]")
        ax.set_ylabel(label)
        ax.grid(True, which="major", alpha=0.35)
        ax.grid(True, which="minor", alpha=0.1)
    for ri, route in enumerate(cfg.routes):
        axes[0, 1].plot([], [], "--", color=f"C{ri}", lw=1,
                        label=f"{route}-turn, two-ray model\n(ρ 0.1 faint → 0.9 dark)")
    run_report.legend_outside(axes[0, 1])
    fig.text(0.01, 0.005, MEDIAN_NOTE.replace("trajectory_summary.csv",
                                              "trajectory_lab.csv"), fontsize=7, color="0.3")
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    with atomic_path(out_dir / "trajectory_lab.png", suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return "trajectory_lab.png"
