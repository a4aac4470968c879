"""Run outputs: report.json and the plots (matplotlib, Agg backend); run folders and atomic
writes are `sim.outputs.outdir`'s.

`report.json` keeps every figure the CLI prints. Wall-clock numbers live only under the
top-level key "timing", so `deterministic_part(report)` is identical for identical seeds.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sim.outputs.outdir import atomic_write_text

if TYPE_CHECKING:  # types only: matplotlib is imported on use (below)
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

#: Top-level report keys that hold wall-clock measurements (excluded from determinism).
NONDETERMINISTIC_KEYS: tuple[str, ...] = ("timing",)

REPORT_SCHEMA = "relock-testbed/report/1"


# ---------------------------------------------------------------- report.json


def to_jsonable(obj: Any) -> Any:
    """Plain-JSON copy of `obj`: numpy scalars/arrays to Python, non-finite floats to None."""
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer, int)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if obj is None or isinstance(obj, str):
        return obj
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"report: cannot store a {type(obj).__name__} in report.json")


def dumps_report(report: Mapping[str, Any]) -> str:
    """Canonical JSON text of a report (sorted keys, 2-space indent, trailing newline)."""
    return json.dumps(to_jsonable(report), indent=2, sort_keys=True, allow_nan=False) + "\n"


def write_report(path: str | os.PathLike[str], report: Mapping[str, Any]) -> None:
    """Write `report` as canonical JSON, atomically."""
    atomic_write_text(path, dumps_report(report))


def read_report(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Load a report.json."""
    with open(path, encoding="utf-8") as fh:
        return json.load(fh)


def deterministic_part(report: Mapping[str, Any]) -> dict[str, Any]:
    """The report without its wall-clock sections (what same-seed runs must reproduce)."""
    clean = to_jsonable(report)
    return {k: v for k, v in clean.items() if k not in NONDETERMINISTIC_KEYS}


# ---------------------------------------------------------------- plots


def _figure(w_in: float, h_in: float) -> tuple[Figure, Axes]:
    """A Figure on the Agg canvas (no pyplot: no global state, no GUI backend)."""
    # matplotlib (~0.2 s) on use: only runs that draw plots load it
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w_in, h_in), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    fig.subplots_adjust(left=0.12, right=0.97, bottom=0.13, top=0.92)
    return fig, ax


def plot_error_cdf(path: str | os.PathLike[str], errors_m: Mapping[str, np.ndarray],
                   *, title: str = "Localisation error CDF") -> None:
    """Empirical CDF of the 3D error [m] per label (e.g. antenna ids and "fused")."""
    fig, ax = _figure(6.4, 4.2)
    for label, e in errors_m.items():
        e = np.sort(np.asarray(e, float)[np.isfinite(e)])
        if e.size == 0:
            continue
        ax.step(e * 100, np.arange(1, e.size + 1) / e.size, where="post",
                label=f"{label} (n={e.size}, median {np.median(e) * 100:.0f} cm)")
    ax.set_xscale("symlog", linthresh=100)
    ax.set_xlabel("3D error [cm] (log above 1 m)")
    ax.set_ylabel("share of tags")
    ax.set_ylim(0, 1.02)
    ax.grid(True, alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, loc="lower right")
    ax.set_title(title)
    fig.savefig(path)


def plot_error_vs_ci(path: str | os.PathLike[str], err_m: np.ndarray, ci_max_m: np.ndarray,
                     labels: Sequence[str] | np.ndarray, *, threshold_m: float = 1.0,
                     title: str = "Error vs confidence interval") -> None:
    """Scatter of the 3D error [m] against the largest CI95 half-width [m] of each row."""
    err_m, ci_max_m = np.asarray(err_m, float), np.asarray(ci_max_m, float)
    lab_arr = np.asarray(labels).astype(str)
    fig, ax = _figure(6.4, 4.8)
    ok = np.isfinite(err_m) & np.isfinite(ci_max_m) & (ci_max_m > 0) & (err_m > 0)
    for lab in sorted(set(lab_arr[ok].tolist())):
        m = ok & (lab_arr == lab)
        ax.scatter(ci_max_m[m] * 100, err_m[m] * 100, s=10, alpha=0.6, label=lab)
    lo = 0.1
    hi = max(1e4, float(np.nanmax(np.r_[ci_max_m[ok], err_m[ok]] * 100)) if ok.any() else 1e4)
    ax.plot([lo, hi], [lo, hi], "k:", lw=0.8, label="error = CI")
    ax.axvline(threshold_m * 100, color="r", ls="--", lw=0.8,
               label=f"CI threshold {threshold_m:.2f} m")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("largest CI95 half-width [cm]")
    ax.set_ylabel("3D error [cm]")
    ax.grid(True, which="both", alpha=0.2)
    ax.legend(fontsize=8)
    ax.set_title(title)
    fig.savefig(path)


def plot_map(path: str | os.PathLike[str], *, true_xy_m: np.ndarray, est_xy_m: np.ndarray,
             ci_xy_m: np.ndarray, reliable: np.ndarray, trajectory_xy_m: np.ndarray | None = None,
             boxes_xy: Sequence[tuple[float, float, float, float]] = (),
             occupancy: tuple[np.ndarray, float, tuple[float, float]] | None = None,
             title: str = "Tags: truth and estimates") -> None:
    """Top view: true tags (x), estimates (dots, reliable filled) with CI95 ellipses.

    true_xy_m, est_xy_m, ci_xy_m: (T, 2) [m] (rows paired); boxes_xy: (cx, cy, hx, hy)
    axis-aligned footprints [m]; occupancy: (grid (H, W) in [0, 1] occupied probability,
    resolution m/cell, origin (x, y) of cell [0, 0]) drawn underneath.
    """
    # matplotlib (~0.2 s) on use: only runs that draw plots load it
    from matplotlib.collections import EllipseCollection, LineCollection
    from matplotlib.patches import Rectangle

    fig, ax = _figure(7.5, 6.0)
    if occupancy is not None:
        grid, res, (ox, oy) = occupancy
        h, w = grid.shape
        ax.imshow(grid, cmap="Greys", origin="lower", vmin=0, vmax=1, alpha=0.6,
                  extent=(ox, ox + w * res, oy, oy + h * res))
    for cx, cy, hx, hy in boxes_xy:
        ax.add_patch(Rectangle((cx - hx, cy - hy), 2 * hx, 2 * hy, fill=False, ec="0.5", lw=0.6))
    if trajectory_xy_m is not None and len(trajectory_xy_m):
        ax.plot(trajectory_xy_m[:, 0], trajectory_xy_m[:, 1], "k-", lw=1, label="robot")
    true_xy_m, est_xy_m = np.asarray(true_xy_m, float), np.asarray(est_xy_m, float)
    ci_xy_m, reliable = np.asarray(ci_xy_m, float), np.asarray(reliable, bool)
    ax.scatter(true_xy_m[:, 0], true_xy_m[:, 1], marker="x", c="g", s=18, label="true", zorder=5)
    fin = np.all(np.isfinite(est_xy_m), axis=-1)
    rel, unrel = fin & reliable, fin & ~reliable
    ax.scatter(est_xy_m[rel, 0], est_xy_m[rel, 1], c="b", s=10, label="estimate (reliable)")
    ax.scatter(est_xy_m[unrel, 0], est_xy_m[unrel, 1], facecolors="none", edgecolors="r",
               s=10, label="estimate (unreliable)")
    ell = rel & np.all(np.isfinite(ci_xy_m), axis=-1)
    if ell.any():
        ax.add_collection(EllipseCollection(
            2 * ci_xy_m[ell, 0], 2 * ci_xy_m[ell, 1], np.zeros(int(ell.sum())), units="xy",
            offsets=est_xy_m[ell], offset_transform=ax.transData, facecolors="none",
            edgecolors="b", linewidths=0.4, alpha=0.5,
        ))
    if fin.any():
        segs = np.stack([true_xy_m[fin], est_xy_m[fin]], axis=1)  # (n, 2, 2)
        ax.add_collection(LineCollection(list(segs), colors="0.6", linewidths=0.3))
    pts = np.r_[true_xy_m, est_xy_m[rel]] if rel.any() else true_xy_m
    if trajectory_xy_m is not None and len(trajectory_xy_m):
        pts = np.r_[pts, trajectory_xy_m]
    if len(pts):
        lo, hi = pts.min(0) - 1.0, pts.max(0) + 1.0
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(fontsize=7, loc="best")
    ax.set_title(title)
    fig.savefig(path)


def plot_trajectories(path: str | os.PathLike[str], *, gt_xy_m: np.ndarray,
                      est_xy_m: np.ndarray | None, odom_xy_m: np.ndarray | None = None,
                      ate_rmse_m: float | None = None) -> None:
    """Top view of the ground-truth, estimated (SLAM) and wheel-odometry base paths [m]."""
    fig, ax = _figure(6.4, 4.8)
    ax.plot(gt_xy_m[:, 0], gt_xy_m[:, 1], "g-", lw=2, label="ground truth")
    if odom_xy_m is not None:
        ax.plot(odom_xy_m[:, 0], odom_xy_m[:, 1], "0.6", lw=1, ls="--", label="wheel odometry")
    if est_xy_m is not None:
        lab = "SLAM" + (f" (ATE {ate_rmse_m * 100:.1f} cm)" if ate_rmse_m is not None else "")
        ax.plot(est_xy_m[:, 0], est_xy_m[:, 1], "b-", lw=1, label=lab)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Robot base trajectory")
    fig.savefig(path)
