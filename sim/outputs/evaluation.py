"""Scoring tag estimates and trajectories against ground truth; the paper-style tables.

Pure numpy: estimates are any object with the estimates-table columns as attributes
(`relock.io.EstimateTable`: tag, antenna, x, y, z, ci_x, ci_y, ci_z, reliable, status);
trajectories any object with `t_s`, `positions_xyz`, `quats_wxyz` (`slam.trajectory.Trajectory`).
Errors are in metres in the returned dicts; the printed tables show cm as the paper does
("Trajectory Planning of a Moving Robot Empowers 3D Localization of RFID Tags with a Single
Antenna", Section IV, Tables I-VI).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TypeAlias

import numpy as np
from numpy.typing import ArrayLike

from sim.outputs import paper_tables

if TYPE_CHECKING:  # types only: this module imports neither at run time (see trajectory_errors)
    from relock.io import EstimateTable
    from slam.trajectory import Trajectory

#: What `score` takes: an estimates table, or its columns by name.
Estimates: TypeAlias = "EstimateTable | Mapping[str, ArrayLike]"

#: CI thresholds [m] of the paper's Fig. 18 sweep.
SWEEP_THRESHOLDS_M: tuple[float, ...] = (2.0, 1.0, 0.5, 0.2)


class EvaluationError(ValueError):
    """Bad input to the evaluation (unknown tag, mismatched shapes)."""


@dataclass(frozen=True)
class Scored:
    """Estimate rows joined with the truth. Arrays of length M (rows of the estimates table).

    est_m, true_m, ci_m, err_xyz_m: (M, 3) [m]; err_m: (M,) 3D error [m] (nan if unsolved);
    solved: a finite position (whatever the status note); reliable: the estimator's flag and
    solved.
    """

    tag: np.ndarray
    antenna: np.ndarray
    est_m: np.ndarray
    true_m: np.ndarray
    ci_m: np.ndarray
    err_xyz_m: np.ndarray
    err_m: np.ndarray
    solved: np.ndarray
    reliable: np.ndarray


def _col(table: Estimates, name: str) -> np.ndarray:
    value = table[name] if isinstance(table, Mapping) else getattr(table, name)
    return np.asarray(value)


def score(estimates: Estimates, truth_tags: ArrayLike, truth_pos_m: ArrayLike) -> Scored:
    """Join estimate rows with true tag positions `truth_pos_m` (T, 3) [m] by tag id."""
    truth_tags = np.asarray(truth_tags).astype(str)
    truth_pos_m = np.asarray(truth_pos_m, dtype=np.float64).reshape(-1, 3)
    if len(truth_tags) != len(truth_pos_m):
        raise EvaluationError(
            f"truth: {len(truth_tags)} tag ids but {len(truth_pos_m)} positions; need one each"
        )
    tag = _col(estimates, "tag").astype(str)
    antenna = _col(estimates, "antenna").astype(str)
    est_m = np.stack([_col(estimates, k).astype(np.float64) for k in ("x", "y", "z")], axis=-1)
    ci_m = np.stack([_col(estimates, k).astype(np.float64) for k in ("ci_x", "ci_y", "ci_z")], -1)
    status = _col(estimates, "status").astype(str)
    flag = _col(estimates, "reliable").astype(bool)
    order = np.argsort(truth_tags, kind="stable")
    sorted_tags = truth_tags[order]
    idx = np.searchsorted(sorted_tags, tag)
    idx_c = np.clip(idx, 0, max(len(sorted_tags) - 1, 0))
    known = (len(sorted_tags) > 0) & (sorted_tags[idx_c] == tag) if len(tag) else np.zeros(0, bool)
    if not np.all(known):
        bad = str(tag[~known][0])
        raise EvaluationError(f"estimates: tag {bad!r} is not in the truth table")
    true_m = truth_pos_m[order][idx_c] if len(tag) else np.zeros((0, 3))
    del status  # a failed solve has no finite position; any finite estimate is scored
    solved = np.all(np.isfinite(est_m), axis=-1)
    err_xyz = np.where(solved[:, None], est_m - true_m, np.nan)
    err = np.linalg.norm(err_xyz, axis=-1)
    return Scored(tag, antenna, est_m, true_m, ci_m, err_xyz, err, solved, flag & solved)


def error_stats(err_m: np.ndarray) -> dict[str, float | int | None]:
    """Count, mean, std (population, ddof=0), median, 25/75/99th percentile and max [m]."""
    e = np.asarray(err_m, dtype=np.float64)
    e = e[np.isfinite(e)]
    if e.size == 0:
        keys = ("mean_m", "std_m", "median_m", "p25_m", "p75_m", "p99_m", "max_m")
        return {"n": 0, **dict.fromkeys(keys)}
    p25, p50, p75, p99 = np.percentile(e, [25, 50, 75, 99])
    return {
        "n": int(e.size),
        "mean_m": float(e.mean()),
        "std_m": float(e.std()),
        "median_m": float(p50),
        "p25_m": float(p25),
        "p75_m": float(p75),
        "p99_m": float(p99),
        "max_m": float(e.max()),
    }


def coverage(sc: Scored, mask: np.ndarray) -> dict[str, float | int | None]:
    """Share of solved rows in `mask` whose true error on each axis lies inside its CI95.

    Keys x, y, z (per axis) and xyz (all three axes at once); None when no row qualifies.
    """
    m = np.asarray(mask, bool) & sc.solved & np.all(np.isfinite(sc.ci_m), axis=-1)
    n = int(m.sum())
    if n == 0:
        return {"n": 0, "x": None, "y": None, "z": None, "xyz": None}
    inside = np.abs(sc.err_xyz_m[m]) <= sc.ci_m[m]
    return {
        "n": n,
        "x": float(inside[:, 0].mean()),
        "y": float(inside[:, 1].mean()),
        "z": float(inside[:, 2].mean()),
        "xyz": float(np.all(inside, axis=-1).mean()),
    }


def threshold_sweep(
    sc: Scored, mask: np.ndarray, thresholds_m: Iterable[float] = SWEEP_THRESHOLDS_M
) -> list[dict[str, Any]]:
    """Error statistics of solved rows whose largest CI95 half-width is below each threshold."""
    m = np.asarray(mask, bool) & sc.solved
    ci_max = np.max(np.where(np.isfinite(sc.ci_m), sc.ci_m, np.inf), axis=-1)
    return [
        {"threshold_m": float(t), **error_stats(sc.err_m[m & (ci_max < t)])} for t in thresholds_m
    ]


def summarize(sc: Scored, mask: np.ndarray, *, wrong_m: float = 1.0) -> dict[str, Any]:
    """All / reliable error statistics, unsolved count, CI coverage and threshold sweep.

    `n_reliable_wrong`: rows called reliable whose 3D error nevertheless exceeds `wrong_m`
    ("confident and wrong", what a fault must never produce).
    """
    m = np.asarray(mask, bool)
    with np.errstate(invalid="ignore"):
        wrong = m & sc.reliable & (sc.err_m > wrong_m)
    return {
        "n_rows": int(m.sum()),
        "n_unsolved": int((m & ~sc.solved).sum()),
        "n_reliable_wrong": int(wrong.sum()),
        "all": error_stats(sc.err_m[m & sc.solved]),
        "reliable": error_stats(sc.err_m[m & sc.reliable]),
        "coverage": coverage(sc, m),
        "coverage_reliable": coverage(sc, m & sc.reliable),
        "sweep": threshold_sweep(sc, m),
    }


def antenna_ids(sc: Scored) -> list[str]:
    """Antenna ids of the per-antenna rows (not "fused"), numeric ids in numeric order."""
    ids = {a for a in sc.antenna.tolist() if a != "fused"}
    return sorted(ids, key=lambda a: (0, int(a), a) if a.isdigit() else (1, 0, a))


def evaluate_method(estimates: Estimates, truth_tags: ArrayLike, truth_pos_m: ArrayLike, *,
                    ci_threshold_m: float = 1.0) -> dict[str, Any]:
    """Per-antenna summaries, the pooled per-antenna rows, and the fused rows of one method."""
    sc = score(estimates, truth_tags, truth_pos_m)
    kw = {"wrong_m": ci_threshold_m}
    per = {a: summarize(sc, sc.antenna == a, **kw) for a in antenna_ids(sc)}
    fused_mask = sc.antenna == "fused"
    return {
        "per_antenna": per,
        "antennas_pooled": summarize(sc, ~fused_mask, **kw),
        "fused": summarize(sc, fused_mask, **kw) if fused_mask.any() else None,
    }


# ---------------------------------------------------------------- trajectories


def trajectory_errors(gt: Trajectory, est: Trajectory, *, rpe_delta_s: float = 1.0
                      ) -> dict[str, float | int]:
    """ATE and RPE of the estimated base trajectory `est` against `gt` (`slam.trajectory`).

    No alignment: both live in the world frame, the robot's start pose being known. ATE:
    RMSE / mean / max position error at est's timestamps [m], `ate_xy_rmse_m` planar,
    `heading_rmse_deg` yaw. RPE: translation RMSE over pose pairs about `rpe_delta_s` apart.
    """
    # scipy's rotations (~0.3 s) on use: `import sim.testbed`, which imports this, stays light
    from slam.trajectory import Trajectory, ate, rpe

    ref = Trajectory(np.asarray(gt.t_s), np.asarray(gt.positions_xyz), np.asarray(gt.quats_wxyz))
    e = Trajectory(np.asarray(est.t_s), np.asarray(est.positions_xyz), np.asarray(est.quats_wxyz))
    a = ate(e, ref, align="none")
    flat = Trajectory(e.t_s, e.positions_xyz * [1.0, 1.0, 0.0], e.quats_wxyz)
    ref_flat = Trajectory(ref.t_s, ref.positions_xyz * [1.0, 1.0, 0.0], ref.quats_wxyz)
    a_xy = ate(flat, ref_flat, align="none")
    dt = float(np.median(np.diff(e.t_s))) if len(e.t_s) > 1 else 1.0
    delta = max(1, int(round(rpe_delta_s / dt)))
    try:
        r = rpe(e, ref, delta=delta)
        rpe_m: float = r.rmse_m
    except ValueError:
        rpe_m = float("nan")
    return {
        "n_poses": a.n,
        "ate_rmse_m": a.rmse_m,
        "ate_mean_m": a.mean_m,
        "ate_max_m": a.max_m,
        "ate_xy_rmse_m": a_xy.rmse_m,
        "heading_rmse_deg": float(np.degrees(a.heading_rmse_rad)),
        "rpe_delta_s": delta * dt,
        "rpe_trans_rmse_m": rpe_m,
    }


# ---------------------------------------------------------------- pooling and tables


def pool_stats(parts: Iterable[Mapping[str, Any]]) -> dict[str, float | int | None]:
    """Exact pooled count / mean / std (ddof=0) of several `error_stats` results."""
    n_tot, s1, s2 = 0, 0.0, 0.0
    for p in parts:
        n = int(p.get("n") or 0)
        if n == 0:
            continue
        m, s = float(p["mean_m"]), float(p["std_m"])
        n_tot += n
        s1 += n * m
        s2 += n * (s * s + m * m)
    if n_tot == 0:
        return {"n": 0, "mean_m": None, "std_m": None}
    mean = s1 / n_tot
    return {"n": n_tot, "mean_m": mean, "std_m": float(np.sqrt(max(s2 / n_tot - mean**2, 0.0)))}


def _cm(v: float | str | None) -> str:
    if v is None:
        return "—"
    if isinstance(v, str):
        return v
    v = float(v) * 100.0
    if not np.isfinite(v):
        return "—"
    if abs(v) >= 1e4:
        return f"> 10^{int(np.floor(np.log10(abs(v))))}"
    return f"{v:.1f}"


def _num(v: float | str | None, fmt: str = "{:.1f}") -> str:
    if v is None:
        return "—"
    if isinstance(v, str):
        return v
    return fmt.format(v)


def format_table(title: str, headers: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """Plain aligned text table: first two columns left-aligned, the rest right-aligned."""
    cols = list(zip(headers, *rows)) if rows else [(h,) for h in headers]
    widths = [max(len(str(c)) for c in col) for col in cols]

    def line(cells: Sequence[str]) -> str:
        out = []
        for k, (c, w) in enumerate(zip(cells, widths)):
            out.append(str(c).ljust(w) if k < 2 else str(c).rjust(w))
        return "  ".join(out).rstrip()

    sep = "-" * (sum(widths) + 2 * (len(widths) - 1))
    return "\n".join([title, sep, line(headers), sep, *(line(r) for r in rows), sep])


def _paper_cm(v: paper_tables.Cell | None) -> str:
    if v is None:
        return "—"
    return v if isinstance(v, str) else f"{v:.1f}"


@dataclass(frozen=True)
class RunSummary:
    """What the campaign tables need from one run's report: its name and paper experiment."""

    name: str
    experiment: tuple[str, str] | None
    report: Mapping[str, Any]


def _heads(runs: Sequence[RunSummary]) -> list[str]:
    """The first two column headers: the paper's (experiment, path) when a run replicates
    one of its experiments, else the scenario's name."""
    return ["experiment", "path"] if any(r.experiment for r in runs) else ["scenario", ""]


def _label(run: RunSummary) -> tuple[str, str]:
    if run.experiment is None:
        return (run.name, "")
    return (run.experiment[0], f'"{run.experiment[1]}"')


#: What `tables_text(timing=False)` says instead of the wall-clock figures.
TIMING_NOTE = ("Wall-clock figures (Table V, the fusion seconds of Table VI, the loop's phases "
               "and real-time factor) are printed by the command and kept in report.json "
               "\"timing\"; this file holds only what the seed decides.")


def tables_text(runs: Sequence[RunSummary], *, method: str = "paper",
                timing: bool = True) -> str:
    """The error tables of one or more runs: beside the paper's published figures when a
    run replicates one of its experiments (Tables I-VI), else ours alone; then SLAM ATE and
    CI coverage.

    `runs`: one or more run reports (see `sim.outputs.report`); `method` the estimator whose
    per-antenna rows fill Tables I-IV ("paper": per-antenna Phase ReLock with its own CI).
    The published columns appear only when some run is a replica (`RunSummary.experiment`),
    and the published pooled rows only when the runs are all six experiments of the
    campaign. `timing` False leaves out every wall-clock figure (Table V, the fusion
    seconds, the loop's phases): the text is then the same for the same scenario and seed.
    """
    thr = runs[0].report.get("ci_threshold_m", 1.0) if runs else 1.0
    ids = _antenna_ids(runs, method)
    paper = any(r.experiment for r in runs)
    if paper:
        out = [per_antenna_table(runs, a, method, thr) for a in ids]
    else:
        out = [antenna_table(runs, thr)]
    if timing:
        out.append(exec_time_table(runs, ids, method, paper=paper))
    out.append(fusion_table(runs, timing, paper=paper))
    out.append(loop_table(runs, timing))
    out.append(coverage_table(runs))
    gain = fusion_gain_line(runs)
    if gain is not None:
        out.append(gain)
    if not timing:
        out.append(TIMING_NOTE)
    return "\n\n".join(out)


def _whole_campaign(runs: Sequence[RunSummary]) -> bool:
    """True when the runs are the paper's six experiments, each once: only then do the
    published pooled figures ("All experiments") compare with ours."""
    exps = [r.experiment for r in runs]
    return sorted(e for e in exps if e) == sorted(paper_tables.EXPERIMENTS) and None not in exps


def _antenna_ids(runs: Sequence[RunSummary], method: str) -> list[str]:
    """The per-antenna ids of `method` over all runs, in first-seen order."""
    ids: list[str] = []
    for r in runs:
        for a in r.report["methods"][method]["per_antenna"]:
            if a not in ids:
                ids.append(a)
    return ids


def antenna_table(runs: Sequence[RunSummary], thr: float) -> str:
    """Per run, method and antenna (and fused): the solved tags' error and the reliable
    ones' (no published figures: for scenarios that are not the paper's replicas)."""
    rows = []
    for r in runs:
        for m in ("ours", "paper"):
            mm = r.report["methods"].get(m)
            if mm is None:
                continue
            scopes = [(f"antenna {a}", s) for a, s in mm["per_antenna"].items()]
            if mm.get("fused"):
                scopes.append(("fused", mm["fused"]))
            for scope, s in scopes:
                rows.append([
                    *_label(r), m, scope,
                    _cm(s["all"]["mean_m"]), _cm(s["all"]["median_m"]), str(s["all"]["n"]),
                    _cm(s["reliable"]["mean_m"]), _cm(s["reliable"]["median_m"]),
                    _cm(s["reliable"]["p75_m"]), str(s["reliable"]["n"]),
                ])
    return format_table(
        f"Error per antenna and fused [cm]: solved tags, and reliable ones (CI95 ≤ {thr:.2f} m)",
        ["scenario", "", "method", "rows", "mean", "median", "solved", "rel mean",
         "rel median", "rel p75", "reliable"],
        rows,
    )


def per_antenna_table(runs: Sequence[RunSummary], a: str, method: str, thr: float) -> str:
    """Tables I-IV: antenna `a`'s errors per run (all tags, reliable tags) beside the paper's,
    and pooled over the runs (published pooled figures: only over the whole campaign)."""
    rows = []
    parts_all, parts_rel = [], []
    for r in runs:
        s = r.report["methods"][method]["per_antenna"].get(a)
        pap = paper_tables.PER_ANTENNA.get(a, {}).get(r.experiment) if r.experiment else None
        if s is None:
            ours = ["—"] * 6
        else:
            parts_all.append(s["all"])
            parts_rel.append(s["reliable"])
            ours = [
                _cm(s["all"]["mean_m"]), _cm(s["all"]["std_m"]), str(s["all"]["n"]),
                _cm(s["reliable"]["mean_m"]), _cm(s["reliable"]["std_m"]),
                str(s["reliable"]["n"]),
            ]
        if pap is None:
            theirs = ["—"] * 6
        else:
            theirs = [
                _paper_cm(pap.mean_all_cm), _paper_cm(pap.std_all_cm), str(pap.n_all),
                _paper_cm(pap.mean_rel_cm), _paper_cm(pap.std_rel_cm), str(pap.n_rel),
            ]
        rows.append([*_label(r), *ours, *theirs])
    if len(runs) > 1:
        pa, pr = pool_stats(parts_all), pool_stats(parts_rel)
        p_all = paper_tables.PER_ANTENNA_ALL.get(a) if _whole_campaign(runs) else None
        rows.append(
            [
                "All runs", "",
                _cm(pa["mean_m"]), _cm(pa["std_m"]), str(pa["n"]),
                _cm(pr["mean_m"]), _cm(pr["std_m"]), str(pr["n"]),
                "", "", "",
                *([f"{p_all[0]:.1f}", f"{p_all[1]:.1f}", str(p_all[2])] if p_all
                  else ["—", "—", "—"]),
            ]
        )
    z = paper_tables.ANTENNA_HEIGHT_M.get(a)
    ztxt = f" (paper z={z:.2f} m)" if z is not None else ""
    roman = {"1": "I", "2": "II", "3": "III", "4": "IV"}.get(a, "")
    return format_table(
        f"Table {roman} — antenna {a}{ztxt}, method {method!r}, error [cm]; "
        f"'rel' = CI95 < {thr:.2f} m",
        [
            "experiment", "path", "mean", "std", "tags", "rel mean", "rel std", "rel tags",
            "paper mean", "paper std", "paper tags",
            "p rel mean", "p rel std", "p rel tags",
        ],
        rows,
    )


def exec_time_table(runs: Sequence[RunSummary], ids: Sequence[str], method: str, *,
                    paper: bool = True) -> str:
    """Table V: estimation time per antenna, ours beside the paper's when `paper` (wall
    clock)."""
    rows = []
    for r in runs:
        tm = r.report.get("timing", {}).get("locate_per_antenna_s", {}).get(method, {})
        pap_t = paper_tables.EXEC_TIME_S.get(r.experiment) if r.experiment else None
        ours_t = [_num(tm.get(a), "{:.3f}") for a in ids]
        theirs_t = [_num(pap_t[1].get(a)) if pap_t else "—" for a in ids] if paper else []
        rows.append([*_label(r), str(r.report["counts"]["n_tags"]), *ours_t, *theirs_t])
    return format_table(
        f"Table V — estimation time per antenna [s], method {method!r} (ours | paper)" if paper
        else f"Estimation time per antenna [s], method {method!r}",
        [*_heads(runs), "tags",
         *[f"ant {a}" for a in ids], *([f"paper {a}" for a in ids] if paper else [])],
        rows,
    )


def fusion_table(runs: Sequence[RunSummary], timing: bool, *, paper: bool = True) -> str:
    """Table VI: the fused reliable tags of both methods beside the paper's when `paper`,
    pooled over the runs (with the fusion seconds when `timing`; the published pooled
    figures only over the whole campaign)."""
    rows = []
    parts: dict[str, list[Mapping[str, Any]]] = {"paper": [], "ours": []}
    for r in runs:
        cells = []
        for m in ("paper", "ours"):
            f = r.report["methods"].get(m, {}).get("fused")
            cost = r.report.get("timing", {}).get("fusion_s", {}).get(m)
            st = f["reliable"] if f else None
            if st:
                parts[m].append(st)
            cells += [
                *([_num(cost, "{:.3f}")] if timing else []),
                _cm(st["mean_m"]) if st else "—",
                _cm(st["std_m"]) if st else "—",
                str(st["n"]) if st else "—",
            ]
        pf = paper_tables.FUSED.get(r.experiment) if r.experiment else None
        if paper:
            cells += ([f"{pf.cost_s:.1f}", f"{pf.mean_cm:.1f}", f"{pf.std_cm:.1f}"] if pf
                      else ["—"] * 3)
        rows.append([*_label(r), *cells])
    if len(runs) > 1:
        pp, po = pool_stats(parts["paper"]), pool_stats(parts["ours"])
        fa = paper_tables.FUSED_ALL
        t_cell = [""] if timing else []
        published = ([f"{fa[0]:.1f}", f"{fa[1]:.1f}"] if _whole_campaign(runs) else ["—", "—"])
        rows.append(
            [
                "All runs", "",
                *t_cell, _cm(pp["mean_m"]), _cm(pp["std_m"]), str(pp["n"]),
                *t_cell, _cm(po["mean_m"]), _cm(po["std_m"]), str(po["n"]),
                *(["", *published] if paper else []),
            ]
        )
    title = ("Table VI — multi-antenna fusion of reliable tags, error [cm]: paper method "
             "(k-means of CI-accepted antennas) | ours (joint fusion, calibrated CI)")
    return format_table(
        title + " | published" if paper else title.replace("Table VI — m", "M"),
        [
            *_heads(runs),
            *(["k-means s"] if timing else []), "mean", "std", "tags",
            *(["joint s"] if timing else []), "mean", "std", "tags",
            *(["paper s", "paper mean", "paper std"] if paper else []),
        ],
        rows,
    )


def loop_table(runs: Sequence[RunSummary], timing: bool) -> str:
    """Each run's simulated seconds and SLAM ATE / heading error (with the wall time per
    phase and the real-time factor when `timing`)."""
    rows = []
    for r in runs:
        ph = r.report.get("timing", {}).get("phases_s", {})
        slam = r.report.get("slam") or {}
        rows.append(
            [
                *_label(r),
                _num(r.report["scenario"].get("duration_s")),
                *([_num(ph.get(k), "{:.2f}") for k in PHASES] if timing else []),
                *([_num(r.report.get("timing", {}).get("realtime_factor"), "{:.1f}"),
                   _gb(r.report.get("timing", {}).get("peak_memory_bytes"))]
                  if timing else []),
                _cm(slam.get("ate_rmse_m")),
                _num(slam.get("heading_rmse_deg"), "{:.2f}"),
            ]
        )
    return format_table(
        "Loop — wall time per phase [s], real-time factor, peak memory of the run's processes "
        "[GB], SLAM ATE RMSE [cm], heading [deg]"
        if timing else "Loop — SLAM ATE RMSE [cm], heading [deg]",
        [*_heads(runs), "sim s", *(PHASES if timing else ()),
         *(["RTF", "peak GB"] if timing else []), "ATE", "head"],
        rows,
    )


def _gb(peak: object) -> str:
    """Peak memory [GB] of `timing["peak_memory_bytes"]` (main + helper), or "—"."""
    total = peak.get("total") if isinstance(peak, dict) else None
    return f"{total / 1e9:.2f}" if isinstance(total, int | float) else "—"


def coverage_table(runs: Sequence[RunSummary]) -> str:
    """Per run, method and scope (antennas pooled, fused): the CI95's coverage per axis and
    what it calls reliable."""
    rows = []
    for r in runs:
        for m in ("paper", "ours"):
            mm = r.report["methods"].get(m)
            if mm is None:
                continue
            for scope, s in (("antennas", mm["antennas_pooled"]), ("fused", mm["fused"])):
                if s is None:
                    continue
                c = s["coverage"]
                rows.append(
                    [
                        *_label(r), m, scope, str(c["n"]),
                        *[_num(c[k] * 100 if c[k] is not None else None, "{:.0f}%")
                          for k in ("x", "y", "z", "xyz")],
                        str(s["reliable"]["n"]), _cm(s["reliable"]["mean_m"]),
                    ]
                )
    return format_table(
        "CI95 coverage (share of solved rows whose true error lies inside the CI, per axis; "
        "nominal 95%) and what each CI calls reliable",
        [*_heads(runs), "method", "scope", "n", "x", "y", "z", "xyz", "reliable",
         "rel mean"],
        rows,
    )


def fusion_gain_line(runs: Sequence[RunSummary]) -> str | None:
    """One line: ours vs the paper's method on the fused reliable tags of all runs (None when
    either has none)."""
    pp_all = pool_stats([r.report["methods"]["paper"]["fused"]["reliable"] for r in runs
                         if r.report["methods"].get("paper", {}).get("fused")])
    po_all = pool_stats([r.report["methods"]["ours"]["fused"]["reliable"] for r in runs
                         if r.report["methods"].get("ours", {}).get("fused")])
    if not (pp_all["n"] and po_all["n"]):
        return None
    pp_mean, po_mean = float(pp_all["mean_m"] or 0.0), float(po_all["mean_m"] or 0.0)
    gain = pp_mean - po_mean
    return (
        f"Ours vs the paper's method (fused, reliable tags"
        f"{', all runs' if len(runs) > 1 else ''}): mean error "
        f"{_cm(pp_all['mean_m'])} -> {_cm(po_all['mean_m'])} cm "
        f"({'-' if gain >= 0 else '+'}{abs(gain) * 100:.1f} cm, "
        f"{-100 * gain / pp_mean:+.0f}%), std {_cm(pp_all['std_m'])} -> "
        f"{_cm(po_all['std_m'])} cm, tags called reliable {pp_all['n']} -> {po_all['n']}"
    )


#: Loop phases timed by `sim.testbed.run`, in order.
PHASES: tuple[str, ...] = ("world", "motion", "reader", "slam", "relock", "evaluate", "write")


# ---------------------------------------------------------------- regression comparison

#: Tolerances of `testbed regress`: a metric regresses when it is worse than the baseline by
#: more than rel × |baseline| + abs, in the direction `worse` ("higher" or "lower").
REGRESSION_TOLERANCES: dict[str, dict[str, Any]] = {
    "fused_mean_m": {"rel": 0.15, "abs": 0.02, "worse": "higher"},
    "fused_mean_m_paper": {"rel": 0.15, "abs": 0.02, "worse": "higher"},
    "reliable_tags": {"rel": 0.10, "abs": 2, "worse": "lower"},
    "reliable_tags_paper": {"rel": 0.10, "abs": 2, "worse": "lower"},
    "slam_ate_m": {"rel": 0.25, "abs": 0.005, "worse": "higher"},
}


def regression_metrics(rep: Mapping[str, Any]) -> dict[str, float | int | None]:
    """The figures `testbed regress` guards, from one run's report."""

    def fused(method: str, key: str) -> float | int | None:
        f = (rep["methods"].get(method) or {}).get("fused")
        return f["reliable"][key] if f else None

    slam = rep.get("slam") or {}
    return {
        "fused_mean_m": fused("ours", "mean_m"),
        "fused_mean_m_paper": fused("paper", "mean_m"),
        "reliable_tags": fused("ours", "n"),
        "reliable_tags_paper": fused("paper", "n"),
        "slam_ate_m": slam.get("ate_rmse_m"),
    }


def compare_regression(
    current: Mapping[str, Mapping[str, Any]], baseline: Mapping[str, Mapping[str, Any]],
    tolerances: Mapping[str, Mapping[str, Any]] = REGRESSION_TOLERANCES,
) -> tuple[bool, str]:
    """Compare per-scenario metrics with the baseline. Returns (passed, printable table)."""
    rows, ok = [], True
    for name in sorted(set(current) | set(baseline)):
        cur, base = current.get(name, {}), baseline.get(name)
        if base is None:
            rows.append([name, "(all)", "—", "—", "—", "NEW (not in baseline)"])
            continue
        for key, tol in tolerances.items():
            b, c = base.get(key), cur.get(key)
            if b is None:
                rows.append([name, key, "—", _num(c, "{:.4g}"), "—", "no baseline"])
                continue
            limit = float(tol["rel"]) * abs(float(b)) + float(tol["abs"])
            if tol["worse"] == "higher":
                bound, bad = float(b) + limit, c is None or float(c) > float(b) + limit
                btxt = f"<= {bound:.4g}"
            else:
                bound, bad = float(b) - limit, c is None or float(c) < float(b) - limit
                btxt = f">= {bound:.4g}"
            ok &= not bad
            # "same": equal at the precision the baseline stores and the table prints
            same = c is not None and _num(c, "{:.4g}") == _num(b, "{:.4g}")
            verdict = "REGRESSED" if bad else ("same" if same else "ok")
            rows.append([name, key, _num(b, "{:.4g}"), _num(c, "{:.4g}"), btxt, verdict])
    table = format_table(
        "Regression: this run vs benchmarks/baseline/regression.json",
        ["scenario", "metric", "baseline", "now", "allowed", "verdict"], rows,
    )
    return ok, table + ("\nPASS" if ok else "\nFAIL: end-to-end figures regressed")
