"""Study `speed`: localization error and tags localized vs robot speed (x1..x15 of the x1).

Fig 19 of "Trajectory Planning of a Moving Robot Empowers 3D Localization of RFID Tags with
a Single Antenna" downsamples recorded reads (1 of every m reads ~ speed x m) of antenna 1
(z = 0.63 m) and judges tags by the paper's CI. By default this study answers for the robot
as it is used: all four antennas fused (``antenna = "fused"``, relock's joint fusion) and the
calibrated CI (``estimator.ci_method = "calibrated"``); ``--set antenna=1 --set
estimator.ci_method=paper`` is the paper's figure. It sweeps the paper's lab setups (built-in
replicas, or synthetic apertures with ``--source synthetic``) or any scenario (``--scenario
FILE|NAME``, the ``scenarios`` field: x1 is the scenario's own ``robot.speed_mps``). Two
modes:

* downsample — the x1 read stream of each antenna, every m-th read kept (works on any read
  table: :func:`sim.studies.apertures.downsample`);
* resimulate — the campaign generated again at m x the speed: the reader's read rate is
  shared by the tags in the beam, so tag density acts as it does with a real reader.

A tag is localized when its CI95 is below ``ci_threshold_m`` on every coordinate. A speed is
usable for a setup when it localizes at least ``min_fraction`` of the tags localized at x1
and its median error is at most ``max_error_ratio`` times the x1 median (and so are all
lower speeds).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
from pydantic import Field, field_validator

import scenarios
from sim.outputs import report as run_report
from sim.outputs.outdir import atomic_path

from .apertures import CampaignAperture, Setup, campaign_reads, downsample, subset_rows
from .common import (
    PERCENTILES,
    CampaignStudyConfig,
    EstimatorOptions,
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
from .lab import SCENARIOS

#: How the speed study makes a faster drive.
Mode = Literal["downsample", "resimulate"]

NAME = "speed"
DESCRIPTION = ("Fig 19's sweep: error percentiles and share of tags localized vs robot speed, "
               "by downsampling reads and by re-simulating, on the paper's setups or any "
               "scenario; highest usable speed per setup")
TRIAL_FN = "sim.studies.speed:run_trial"
ROUTES = {"V": 1, "S": 2}
#: Banner area [m²] per setup (0.5 m x 2 m banners), for tags per m².
AREA_M2 = {"back2back": 1.0, "side2side": 2.0, "single": 1.0, "horizontal": 1.0}


class Config(CampaignStudyConfig):
    """Resolved configuration of the speed study."""

    setups: Annotated[tuple[Setup, ...], Field(min_length=1)] = (
        "back2back", "side2side", "single", "horizontal")
    routes: Annotated[tuple[Route, ...], Field(min_length=1)] = ("V",)
    multiples: Annotated[tuple[Annotated[int, Field(ge=1)], ...], Field(min_length=1)] = tuple(
        range(1, 16))
    modes: Annotated[tuple[Mode, ...], Field(min_length=1)] = ("downsample", "resimulate")
    #: Scenarios (built-in names or TOML files) swept instead of the lab setups; testbed only.
    scenarios: tuple[str, ...] = ()
    #: "fused" (every antenna, fused by `fuse`) or one antenna id ("1" is the paper's).
    antenna: str = "fused"
    fuse: Literal["joint", "kmeans"] = "joint"
    estimator: EstimatorOptions = EstimatorOptions(ci_method="calibrated")
    iterations: int = Field(6, ge=1)
    ci_threshold_m: float = Field(1.0, gt=0.0)
    min_fraction: float = Field(0.5, ge=0.0, le=1.0)
    max_error_ratio: float = Field(2.0, ge=1.0)

    SOURCE_ONLY: ClassVar[dict[str, str]] = {**CampaignStudyConfig.SOURCE_ONLY,
                                             "scenarios": "testbed"}

    @field_validator("scenarios")
    @classmethod
    def _scenarios_load(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        for name in v:
            try:
                scenarios.load(name)
            except scenarios.ScenarioError as exc:
                raise ValueError(" ".join(str(exc).split())) from None
        return v

    @field_validator("antenna")
    @classmethod
    def _antenna_id(cls, v: str) -> str:
        if not v or (v != "fused" and not v.replace("_", "").replace("-", "").isalnum()):
            raise ValueError("allowed 'fused' or an antenna id such as '1'")
        return v


PRESETS = {
    "quick": Config(multiples=(1, 2, 3, 4, 6, 8, 10, 12, 15), iterations=1,
                    setups=("back2back", "single")),
    "full": Config(iterations=3),
}


def trial_fn(cfg: Config) -> str:
    return "sim.studies.lab:run_trial" if cfg.source == "testbed" else TRIAL_FN


def cases(cfg: Config) -> list[tuple[str, str, str]]:
    """(setup label, scenario, route) of each testbed case: the `scenarios` when given (label:
    the scenario's name, route "-"), else the built-in lab replica of each setup and route."""
    if cfg.scenarios:
        return [(scenarios.load(n).name, n, "-") for n in cfg.scenarios]
    return [(s, SCENARIOS[(s, r)], r) for s in cfg.setups for r in cfg.routes]


def setups(cfg: Config) -> list[str]:
    """The setup labels of the report, in order."""
    if cfg.source == "testbed":
        return list(dict.fromkeys(c[0] for c in cases(cfg)))
    return list(cfg.setups)


def _file_digest(name: str) -> str | None:
    """SHA-1 of a scenario file (part of its trials' keys: an edited file is run again)."""
    if not os.path.isfile(name):
        return None
    with open(name, "rb") as fh:
        return hashlib.sha1(fh.read()).hexdigest()


def trials(cfg: Config, seed: int) -> list[Trial]:
    base = cfg.aperture.model_dump(mode="json")
    fused = {"fuse": cfg.fuse} if cfg.antenna == "fused" else {}
    out = []
    if cfg.source == "testbed":
        # downsample: one simulation at x1 solved at every factor; resimulate: one per speed.
        for i in range(cfg.iterations):
            for ci, (setup, name, route) in enumerate(cases(cfg)):
                s = (seed_for(seed, i, 100 + ci) if cfg.scenarios
                     else seed_for(seed, i, cfg.setups.index(setup), ROUTES[route]))
                p = {"scenario": name, "setup": setup, "route": route,
                     "iteration": i, "antennas": [cfg.antenna],
                     "pose_source": cfg.pose_source,
                     "estimator": estimator_params(cfg.estimator), **fused}
                digest = _file_digest(name)
                if digest is not None:
                    p["scenario_sha1"] = digest
                # the simulated seconds: a trial's cost for the ETA
                dur = float(scenarios.load(name).duration_s)
                if "downsample" in cfg.modes:
                    out.append(Trial(dict(p, mode="downsample",
                                          downsample=[int(m) for m in cfg.multiples]), s,
                                     cost=dur * 1.2, kind="testbed"))
                if "resimulate" in cfg.modes:
                    for m in cfg.multiples:
                        out.append(Trial(dict(p, mode="resimulate", speed_multiple=int(m),
                                              downsample=[1]), s, cost=dur / m,
                                         kind="testbed"))
        return out
    for i in range(cfg.iterations):
        for si, setup in enumerate(cfg.setups):
            for route in cfg.routes:
                s = seed_for(seed, i, si, ROUTES[route])
                for mode in cfg.modes:
                    for m in cfg.multiples:
                        p = dict(base, setup=setup, n_turns=ROUTES[route])
                        p.update(route=route, iteration=i, mode=mode, multiple=int(m),
                                 estimator=estimator_params(cfg.estimator),
                                 antenna=cfg.antenna, **fused)
                        out.append(Trial(p, s, cost=1.0 / m if mode == "resimulate" else 1.0,
                                         kind="synthetic"))
    return out


def run_trial(params: dict[str, Any], seed: int) -> dict[str, Any]:
    """Per-tag 3D error and max CI [m] of the chosen antenna at speed x multiple."""
    keys = ("route", "iteration", "mode", "multiple", "antenna", "estimator", "fuse")
    cfg = CampaignAperture(**{k: v for k, v in params.items() if k not in keys})
    m, ant = int(params["multiple"]), str(params["antenna"])
    fuse = str(params.get("fuse", "none")) if ant == "fused" else "none"
    if params["mode"] == "resimulate":
        run = campaign_reads(cfg.model_copy(update={"speed_mps": cfg.speed_mps * m}), seed)
        table = run.table
    else:
        run = campaign_reads(cfg, seed)
        table = downsample(run.table, m)
    if ant != "fused":
        table = subset_rows(table, table.antenna == ant)
    s_out: dict[str, Any] = {"n_tags": len(run.tag_ids), "n_reads": len(table.t_s)}
    if len(table.t_s) == 0:
        s_out["err_3d"] = [float("nan")] * len(run.tag_ids)
        s_out["ci_max"] = [float("inf")] * len(run.tag_ids)
        return s_out
    est = locate(table, params.get("estimator"), fuse=fuse)
    s = score(est, run.tag_ids, run.tag_pos_m, ant)
    s_out["err_3d"] = jsonable(s["err_3d"])
    s_out["ci_max"] = jsonable(np.where(s["ok"], s["ci_max"], np.inf))
    return s_out


def observations(cfg: Config, records: list[dict]) -> list[dict[str, Any]]:
    """(setup, mode, multiple, err_3d, ci_max, n_tags, n_reads) from either kind of record."""
    obs = []
    for r in records:
        p, res = r["params"], r["result"]
        if "scenario" not in p:  # synthetic trial: one speed per record
            obs.append({"setup": p["setup"], "mode": p["mode"], "multiple": p["multiple"],
                        "err_3d": res["err_3d"], "ci_max": res["ci_max"],
                        "n_tags": res["n_tags"], "n_reads": res["n_reads"]})
            continue
        a = p["antennas"][0]
        for f in p["downsample"]:
            m = int(f) if p["mode"] == "downsample" else int(p["speed_multiple"])
            k = f"a{a}_d{int(f)}"
            obs.append({"setup": p["setup"], "mode": p["mode"], "multiple": m,
                        "err_3d": res[f"err_3d_{k}"], "ci_max": res[f"ci_max_{k}"],
                        "n_tags": res["n_tags"], "n_reads": res[f"n_reads_{k}"]})
    return obs


def aggregate(cfg: Config, records: list[dict]) -> list[dict[str, Any]]:
    """Rows per (setup, mode, multiple): percentiles of localized tags, fraction localized."""
    rows = []
    cells: dict[tuple, list[dict]] = {}
    for o in observations(cfg, records):
        cells.setdefault((o["setup"], o["mode"], o["multiple"]), []).append(o)
    for (setup, mode, m), recs in cells.items():
        err = np.concatenate([np.asarray(r["err_3d"], float) for r in recs])
        ci = np.concatenate([np.asarray(r["ci_max"], float) for r in recs])
        loc = np.isfinite(err) & (ci < cfg.ci_threshold_m)
        n_tags = int(sum(r["n_tags"] for r in recs))
        row: dict[str, Any] = {
            "setup": setup, "mode": mode, "multiple": m,
            "speed_mps": base_speed_mps(cfg, setup) * m,
            "n_tags": n_tags / len(recs),
            "tags_per_m2": (n_tags / len(recs) / AREA_M2[setup] if setup in AREA_M2
                            and not cfg.scenarios else float("nan")),
            "reads_per_tag": sum(r["n_reads"] for r in recs) / max(n_tags, 1),
            "fraction_localized": float(loc.sum() / max(n_tags, 1)), "n_localized": int(loc.sum()),
        }
        row.update(percentiles(err[loc]))
        rows.append(row)
    order = setups(cfg)
    rows.sort(key=lambda r: (order.index(r["setup"]) if r["setup"] in order else len(order),
                             cfg.modes.index(r["mode"]), r["multiple"]))
    return rows


def usable(cfg: Config, agg: list[dict]) -> list[dict[str, Any]]:
    """Highest usable multiple per (setup, mode) by the rule in the module docstring."""
    out = []
    for setup in setups(cfg):
        for mode in cfg.modes:
            rs = [r for r in agg if r["setup"] == setup and r["mode"] == mode]
            if not rs:
                continue
            base, n1 = rs[0]["p50_m"], rs[0]["n_localized"]
            ok = [r["multiple"] for r in rs if n1 > 0
                  and r["n_localized"] >= cfg.min_fraction * n1
                  and np.isfinite(r["p50_m"]) and r["p50_m"] <= cfg.max_error_ratio * base]
            # Highest multiple such that every lower one is usable too.
            best = 0
            for r in rs:
                if r["multiple"] in ok:
                    best = r["multiple"]
                else:
                    break
            out.append({"setup": setup, "mode": mode, "n_tags": rs[0]["n_tags"],
                        "tags_per_m2": rs[0]["tags_per_m2"],
                        "max_multiple": best,
                        "max_speed_mps": best * base_speed_mps(cfg, setup)})
    return out


def base_speed_mps(cfg: Config, setup: str) -> float:
    """The x1 speed of a setup [m/s]: its scenario's (testbed) or the aperture's."""
    if cfg.source == "testbed":
        name = next((c[1] for c in cases(cfg) if c[0] == setup), None)
        if name is not None:
            return float(scenarios.load(name).robot.speed_mps)
    return float(cfg.aperture.speed_mps)


def _plot(cfg: Config, agg: list[dict], out_dir: Path) -> str:
    """speed.png: per setup, the localized tags' error percentiles (median line, p25-p75
    band, p99 dotted) and the share localized against the speed in cm/s, with the usable
    rule's thresholds and each mode's highest usable speed marked."""
    plt = pyplot()
    # matplotlib's legend proxies, on use like pyplot (a study that plots nothing never loads it)
    from matplotlib.patches import Patch

    use = usable(cfg, agg)
    labels = setups(cfg)
    n = len(labels)
    fig, axes = plt.subplots(2, n, figsize=(3.6 * n + 2.4, 6.0), squeeze=False, sharex="col")
    for j, setup in enumerate(labels):
        v0 = 100 * base_speed_mps(cfg, setup)
        top, bot = axes[0, j], axes[1, j]
        ys: list[float] = []
        for mi, mode in enumerate(cfg.modes):
            rs = [r for r in agg if r["setup"] == setup and r["mode"] == mode]
            if not rs:
                continue
            c = f"C{mi}"
            x = np.array([v0 * r["multiple"] for r in rs])
            p = {q: np.array([100 * r[f"p{q}_m"] for r in rs]) for q in PERCENTILES}
            few = np.array([r["n_localized"] < 5 for r in rs])
            ys += [float(v) for q in PERCENTILES for v in p[q]]
            top.fill_between(x, p[25], p[75], color=c, alpha=0.15, lw=0)
            top.plot(x, p[50], "-", color=c, lw=1.6)
            top.plot(x[~few], p[50][~few], "o", color=c, ms=4)
            top.plot(x[few], p[50][few], "o", mfc="white", mec=c, ms=4)
            top.plot(x, p[99], ":", color=c, lw=1)
            frac = np.array([r["fraction_localized"] for r in rs])
            bot.plot(x, frac, "o-", color=c, ms=4)
            base = rs[0]
            if np.isfinite(base["p50_m"]):
                top.axhline(100 * cfg.max_error_ratio * base["p50_m"], color=c, ls="--", lw=0.8)
            bot.axhline(cfg.min_fraction * base["fraction_localized"], color=c, ls="--",
                        lw=0.8)
            u = next((u for u in use if u["setup"] == setup and u["mode"] == mode), None)
            if u is not None and u["max_multiple"] > 0:
                vmax = v0 * u["max_multiple"]
                for ax in (top, bot):
                    ax.axvline(vmax, color=c, ls="-.", lw=0.9, alpha=0.8)
                bot.annotate(f"{mode}: ≤ {vmax:.0f} cm/s", (vmax, 1.0 - 0.09 * mi),
                             xytext=(3, 0), textcoords="offset points", fontsize=7, color=c,
                             va="top")
        v = np.array(ys)
        v = v[np.isfinite(v) & (v > 0)]
        if v.size:
            run_report.log_axis(top, "y", float(v.min()) / 1.3, float(v.max()) * 1.3)
        top.set_title(_setup_title(agg, setup), fontsize=9)
        top.grid(True, which="major", alpha=0.35)
        top.grid(True, which="minor", alpha=0.1)
        bot.grid(True, alpha=0.3)
        bot.set_xlabel("robot speed [cm/s]")
        bot.set_ylim(0, 1.05)
    axes[0, 0].set_ylabel("3D error of localized tags [cm]")
    axes[1, 0].set_ylabel("share of tags localized")
    handles = []
    for mi, mode in enumerate(cfg.modes):
        handles.append(plt.Line2D([], [], color=f"C{mi}", marker="o", lw=1.6,
                                  label=f"{mode}: median"))
    handles += [
        Patch(color="0.5", alpha=0.3, label="p25–p75 band"),
        plt.Line2D([], [], color="0.3", ls=":", lw=1, label="p99"),
        plt.Line2D([], [], color="0.3", marker="o", mfc="white", ls="",
                   label="median of < 5 tags"),
        plt.Line2D([], [], color="0.3", ls="--", lw=0.8,
                   label=f"usable limit: median ≤ {cfg.max_error_ratio:g}× and\n"
                         f"share ≥ {cfg.min_fraction:g}× those at x1"),
        plt.Line2D([], [], color="0.3", ls="-.", lw=0.9, label="highest usable speed"),
    ]
    fig.legend(handles=handles, loc="upper right", fontsize=8, frameon=False,
               bbox_to_anchor=(1.0, 0.95))
    fig.suptitle(f"Speed: {_robot_text(cfg)}, {cfg.estimator.ci_method} CI95 < "
                 f"{100 * cfg.ci_threshold_m:.0f} cm localizes a tag", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1 - 2.4 / (3.6 * n + 2.4), 1))
    with atomic_path(out_dir / "speed.png", suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return "speed.png"


def agg_density(agg: list[dict], setup: str) -> float:
    """Tags per m² of a setup's banners, from its aggregated rows (NaN for a scenario)."""
    return next((float(r["tags_per_m2"]) for r in agg if r["setup"] == setup), float("nan"))


def _setup_title(agg: list[dict], setup: str) -> str:
    n = next((float(r["n_tags"]) for r in agg if r["setup"] == setup), float("nan"))
    d = agg_density(agg, setup)
    return f"{setup} ({n:.0f} tags" + (f", {d:.0f}/m²)" if np.isfinite(d) else ")")


def _robot_text(cfg: Config) -> str:
    if cfg.antenna == "fused":
        return f"all antennas fused ({cfg.fuse})"
    return f"antenna {cfg.antenna}"


def _source_text(cfg: Config) -> str:
    if cfg.source == "testbed":
        what = (f"the scenario(s) {', '.join(f'`{n}`' for n in cfg.scenarios)}"
                if cfg.scenarios else "the built-in lab scenarios")
        return (f"full testbed simulations of {what} (ray-cast reader, Gen2 "
                "MAC; `resimulate` drives the robot at the higher speed, so the MAC and tag "
                f"density act; {'true' if cfg.pose_source == 'gt' else 'SLAM'} antenna poses)")
    return ("synthetic lab-campaign apertures (`resimulate` re-generates them at the higher "
            "speed with the shared read-rate reader model)")


def report(cfg: Config, records: list[dict], out_dir: Path) -> str:
    agg = aggregate(cfg, records)
    use = usable(cfg, agg)
    write_csv(out_dir / "speed.csv", agg)
    write_csv(out_dir / "speed_usable.csv", use)
    png = _plot(cfg, agg, out_dir)
    lines = [
        f"Source: {_source_text(cfg)}; {_robot_text(cfg)}; {cfg.estimator.ci_method} CI95 "
        f"< {100 * cfg.ci_threshold_m:g} cm localizes a tag"
        + ("" if cfg.scenarios else f"; routes {', '.join(cfg.routes)}")
        + f"; {cfg.iterations} iteration(s)."
        + (" The paper's Fig 19 is antenna 1 with the paper's CI (`--set antenna=1 --set "
           "estimator.ci_method=paper`)." if (cfg.antenna, cfg.estimator.ci_method)
           != ("1", "paper") else ""),
        "",
        f"Highest usable speed (tags localized >= {cfg.min_fraction} x those at x1, median "
        f"<= {cfg.max_error_ratio} x the x1 median; x0: {_robot_text(cfg)} localizes no "
        "tag of the setup even at x1):",
        "",
        "| setup | tags | tags/m² | mode | max multiple | max speed [cm/s] |",
        "|---|---|---|---|---|---|",
    ]
    for u in use:
        dens = f"{u['tags_per_m2']:.0f}" if np.isfinite(u["tags_per_m2"]) else "—"
        lines.append(f"| {u['setup']} | {u['n_tags']:.0f} | {dens} | {u['mode']} | "
                     f"x{u['max_multiple']} | {100 * u['max_speed_mps']:.1f} |")
    lines += ["", "| setup | mode | x | speed [cm/s] | localized | p25 | p50 | p75 | p99 [cm] |",
              "|---|---|---|---|---|---|---|---|---|"]
    for r in agg:
        lines.append(f"| {r['setup']} | {r['mode']} | {r['multiple']} | "
                     f"{100 * r['speed_mps']:.1f} | "
                     f"{r['fraction_localized']:.2f} | "
                     + " | ".join(fmt_cm(r[f"p{p}_m"]) for p in PERCENTILES) + " |")
    lines += ["", f"Files: speed.csv, speed_usable.csv, {png}"]
    return "\n".join(lines)
