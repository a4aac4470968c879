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
from dataclasses import dataclass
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


def _figure(w_in: float, h_in: float, *, legend_in: float = 0.0) -> tuple[Figure, Axes]:
    """A Figure on the Agg canvas (no pyplot: no global state, no GUI backend); legend_in
    inches on the right are kept free for a legend outside the data."""
    # matplotlib (~0.2 s) on use: only runs that draw plots load it
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w_in + legend_in, h_in), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    right = 1.0 - (legend_in + 0.2) / (w_in + legend_in)
    fig.subplots_adjust(left=0.8 / (w_in + legend_in), right=right, bottom=0.13, top=0.9)
    return fig, ax


def legend_outside(ax: Axes, **kw: Any) -> None:
    """The axes' legend to the right of them, outside the data."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0,
                  fontsize=8, frameon=False, **kw)


_SUPERSCRIPT = str.maketrans("0123456789-", "⁰¹²³⁴⁵⁶⁷⁸⁹⁻")


def tick_label(v: float) -> str:
    """A log-axis tick as people write it: 0.5, 2, 50, 2000; 10⁴, 2·10⁵ from 10⁴ up."""
    if v <= 0 or not math.isfinite(v):
        return ""
    e = math.floor(math.log10(v) + 1e-9)
    if e < 4:
        return f"{v:g}"
    m = v / 10**e
    power = "10" + str(e).translate(_SUPERSCRIPT)
    return power if abs(m - 1) < 1e-6 else f"{m:g}·{power}"


def short_number(v: float) -> str:
    """3 significant digits, powers of ten from 10⁴ up (1.3·10⁵)."""
    if not math.isfinite(v) or abs(v) < 1e3:
        return f"{v:.3g}"
    if abs(v) < 1e4:
        return f"{v:.0f}"
    e = math.floor(math.log10(abs(v)))
    return f"{v / 10**e:.2g}·10" + str(e).translate(_SUPERSCRIPT)


def log_ticks(lo: float, hi: float) -> list[float]:
    """Major ticks of a log axis over [lo, hi]: 1-2-5 per decade over at most two decades,
    1-3 over up to four, powers of ten beyond."""
    lo, hi = max(lo, 1e-12), max(hi, lo * 1.0001)
    span = math.log10(hi / lo)
    mants = (1.0, 2.0, 5.0) if span <= 2.2 else (1.0, 3.0) if span <= 4.5 else (1.0,)
    out = []
    for e in range(math.floor(math.log10(lo)) - 1, math.ceil(math.log10(hi)) + 1):
        out += [m * 10.0**e for m in mants if lo <= m * 10.0**e <= hi * (1 + 1e-9)]
    return out


def log_axis(ax: Axes, which: str, lo: float, hi: float) -> None:
    """A log x or y axis over [lo, hi] with `log_ticks` labelled by `tick_label`."""
    # matplotlib (~0.2 s) on use: only runs that draw plots load it
    from matplotlib.ticker import FixedLocator, FuncFormatter, LogLocator, NullFormatter

    axis = ax.xaxis if which == "x" else ax.yaxis
    (ax.set_xscale if which == "x" else ax.set_yscale)("log")
    (ax.set_xlim if which == "x" else ax.set_ylim)(lo, hi)
    axis.set_major_locator(FixedLocator(log_ticks(lo, hi)))
    axis.set_major_formatter(FuncFormatter(lambda v, _pos: tick_label(v)))
    axis.set_minor_locator(LogLocator(subs=tuple(range(2, 10))))
    axis.set_minor_formatter(NullFormatter())


#: `robust_range` leaves out at most this share of the largest values ...
OUTLIER_SHARE = 0.02
#: ... when they lie this many times beyond the next smaller value.
OUTLIER_GAP = 10.0


def robust_range(values: np.ndarray, *, floor: float = 0.0) -> tuple[float, float]:
    """(lo, hi) of positive values on a log axis: from the smallest (at least `floor`) to
    the largest, leaving out the largest few (at most OUTLIER_SHARE) when they lie more
    than OUTLIER_GAP times beyond the rest, so that one far outlier does not squeeze the
    others into a corner. A margin of 30 % each side."""
    v = np.sort(np.asarray(values, float))
    v = v[np.isfinite(v) & (v > 0)]
    if v.size == 0:
        return (1.0, 10.0)
    n = v.size
    top = n - 1
    for k in range(max(n - int(np.ceil(OUTLIER_SHARE * n)), 1), n):
        if v[k] > OUTLIER_GAP * v[k - 1]:
            top = k - 1
            break
    lo = max(float(v[0]), floor) if floor > 0 else float(v[0])
    hi = float(v[top])
    lo = min(lo, hi / 1.5)
    return (lo / 1.3, hi * 1.3)


def plot_error_cdf(path: str | os.PathLike[str], errors_m: Mapping[str, np.ndarray],
                   *, title: str = "Localisation error CDF") -> None:
    """Empirical CDF of the 3D error [m] per label (e.g. antenna ids and "fused"), on a log
    axis in cm clipped to the errors but their far outliers (`robust_range`; a note says how
    many lie beyond)."""
    fig, ax = _figure(6.0, 4.2, legend_in=2.6)
    finite = {k: np.sort(np.asarray(e, float)[np.isfinite(e)]) for k, e in errors_m.items()}
    pooled = np.concatenate([e for e in finite.values()]) * 100 if finite else np.zeros(0)
    lo, hi = robust_range(np.maximum(pooled, 0.05), floor=0.1)
    for label, e in finite.items():
        if e.size == 0:
            continue
        cm = np.maximum(e * 100, lo)
        ax.step(np.r_[lo, cm], np.r_[0.0, np.arange(1, e.size + 1) / e.size], where="post",
                label=f"{label}: n={e.size}, median {np.median(e) * 100:.0f} cm")
    log_axis(ax, "x", lo, hi)
    beyond = int((pooled > hi).sum())
    ax.set_xlabel("3D error [cm], log scale")
    ax.set_ylabel("share of solved estimates")
    ax.set_ylim(0, 1.02)
    ax.grid(True, which="major", alpha=0.35)
    ax.grid(True, which="minor", alpha=0.12)
    if beyond:
        fig.text(0.01, 0.01, f"{beyond} estimate{'s' if beyond > 1 else ''} beyond "
                 f"{short_number(hi)} cm not shown (largest {short_number(pooled.max())} cm)",
                 ha="left", va="bottom", fontsize=7, color="0.3")
    legend_outside(ax)
    ax.set_title(title)
    fig.savefig(path)


def plot_error_vs_ci(path: str | os.PathLike[str], err_m: np.ndarray, ci_max_m: np.ndarray,
                     labels: Sequence[str] | np.ndarray, *, threshold_m: float = 1.0,
                     title: str = "Error vs confidence interval") -> None:
    """Scatter of the 3D error [m] against the largest CI95 half-width [m] of each row, in
    cm on log axes clipped to the data but their far outliers (`robust_range`): points
    beyond are drawn on the edge as open triangles and counted in a note."""
    err_m, ci_max_m = np.asarray(err_m, float), np.asarray(ci_max_m, float)
    lab_arr = np.asarray(labels).astype(str)
    fig, ax = _figure(5.6, 4.8, legend_in=2.0)
    ok = np.isfinite(err_m) & np.isfinite(ci_max_m) & (ci_max_m > 0) & (err_m > 0)
    x, y = ci_max_m * 100, err_m * 100
    xlo, xhi = robust_range(x[ok])
    ylo, yhi = robust_range(y[ok])
    xlo, xhi = min(xlo, threshold_m * 100 / 1.5), max(xhi, threshold_m * 100 * 1.5)
    out = ok & ((x > xhi) | (y > yhi) | (x < xlo) | (y < ylo))
    for k, lab in enumerate(sorted(set(lab_arr[ok].tolist()))):
        m = ok & (lab_arr == lab)
        ax.scatter(x[m & ~out], y[m & ~out], s=10, alpha=0.6, color=f"C{k}", label=lab)
        if (m & out).any():
            ax.scatter(np.clip(x[m & out], xlo * 1.05, xhi / 1.05),
                       np.clip(y[m & out], ylo * 1.05, yhi / 1.05), s=22, marker="^",
                       facecolors="none", edgecolors=f"C{k}", alpha=0.9)
    lo, hi = min(xlo, ylo), max(xhi, yhi)
    ax.plot([lo, hi], [lo, hi], "k:", lw=0.8, label="error = CI")
    ax.axvline(threshold_m * 100, color="r", ls="--", lw=0.8,
               label=f"CI threshold {threshold_m * 100:.0f} cm\n(reliable: left of it)")
    log_axis(ax, "x", xlo, xhi)
    log_axis(ax, "y", ylo, yhi)
    if out.any():
        ax.scatter([], [], s=22, marker="^", facecolors="none", edgecolors="0.3",
                   label="outside the axes,\ndrawn on the edge")
        fig.text(0.01, 0.01, f"{int(out.sum())} of {int(ok.sum())} points outside the axes, "
                 f"drawn on their edge (largest CI {short_number(x[ok].max())} cm, largest "
                 f"error {short_number(y[ok].max())} cm)", ha="left", va="bottom", fontsize=7,
                 color="0.3")
    ax.set_xlabel("largest CI95 half-width [cm]")
    ax.set_ylabel("3D error [cm]")
    ax.grid(True, which="major", alpha=0.35)
    ax.grid(True, which="minor", alpha=0.1)
    legend_outside(ax)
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

    true_xy_m, est_xy_m = np.asarray(true_xy_m, float), np.asarray(est_xy_m, float)
    pts0 = np.r_[true_xy_m, trajectory_xy_m] if trajectory_xy_m is not None and len(
        trajectory_xy_m) else true_xy_m
    span = np.ptp(pts0, axis=0) + 2.0 if len(pts0) else np.array([6.0, 5.0])
    w_in = 7.0
    h_in = float(np.clip(w_in * span[1] / max(span[0], 1e-9), 2.5, 8.0)) + 0.8
    fig, ax = _figure(w_in, h_in, legend_in=2.2)
    if occupancy is not None:
        grid, res, (ox, oy) = occupancy
        h, w = grid.shape
        ax.imshow(grid, cmap="Greys", origin="lower", vmin=0, vmax=1, alpha=0.6,
                  extent=(ox, ox + w * res, oy, oy + h * res))
    for cx, cy, hx, hy in boxes_xy:
        ax.add_patch(Rectangle((cx - hx, cy - hy), 2 * hx, 2 * hy, fill=False, ec="0.5", lw=0.6))
    if trajectory_xy_m is not None and len(trajectory_xy_m):
        ax.plot(trajectory_xy_m[:, 0], trajectory_xy_m[:, 1], "k-", lw=1, label="robot")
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
        ax.plot([], [], color="b", lw=0.6, alpha=0.6, label="CI95 (reliable)")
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
    legend_outside(ax, title="top view")
    ax.set_title(title, fontsize=10)
    fig.savefig(path)


@dataclass(frozen=True)
class ElevationPanel:
    """One zone of tags seen from the front: horizontal coordinate along the face (u) and
    height (z) [m].

    truth_uz (T, 2), heard (T,) bool: the zone's true tags; est_uz (E, 2), ci_uz (E, 2)
    [m], reliable (E,) bool, truth_of_est (E,) int (index into truth_uz): the fused
    estimates of its tags; u_label: the u axis ("x [m]", "y [m]", "along the face [m]").
    """

    name: str
    u_label: str
    truth_uz: np.ndarray
    heard: np.ndarray
    est_uz: np.ndarray
    ci_uz: np.ndarray
    reliable: np.ndarray
    truth_of_est: np.ndarray


def plot_elevation(path: str | os.PathLike[str], panels: Sequence[ElevationPanel], *,
                   antenna_z_m: Mapping[str, float] | None = None,
                   title: str = "Tags seen from the front") -> None:
    """Front (x–z) view, one panel per zone of tags (`sim.outputs.zones`): true tags (x;
    grey when never heard), fused estimates (reliable filled with their CI95 ellipse in
    u–z, unreliable open), a line from each tag to its estimate, the antennas' heights.
    Each panel spans its tags with a margin; estimates beyond are drawn on its edge as
    triangles and counted in its title."""
    # matplotlib (~0.2 s) on use: only runs that draw plots load it
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import EllipseCollection, LineCollection
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    panels = [p for p in panels if len(p.truth_uz)]
    if not panels:
        panels = [ElevationPanel("no tags", "x [m]", np.zeros((0, 2)), np.zeros(0, bool),
                                 np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, bool),
                                 np.zeros(0, int))]
    ant = dict(antenna_z_m or {})
    z_top = max([*(float(p.truth_uz[:, 1].max()) for p in panels if len(p.truth_uz)),
                 *ant.values(), 0.5])
    spans = [max(float(np.ptp(p.truth_uz[:, 0])) if len(p.truth_uz) else 1.0, 0.5) + 0.6
             for p in panels]
    n = len(panels)
    cols = 1 if n <= 3 else 2
    rows = math.ceil(n / cols)
    ratio = max(spans) / (z_top + 0.3)  # width / height of the widest panel's data
    h_in = 3.4 if n <= 2 else 2.4 if n <= 6 else 1.8
    w_in = float(np.clip(h_in * ratio, 2.5, 12.0 / cols))
    h_in = float(np.clip(w_in / ratio, 1.0, h_in))
    fig_w, fig_h = cols * (w_in + 0.9) + 2.4, rows * (h_in + 0.75) + 0.7
    fig = Figure(figsize=(fig_w, fig_h), dpi=100)
    FigureCanvasAgg(fig)
    gs = fig.add_gridspec(rows, cols, left=0.7 / fig_w, right=1 - 2.5 / fig_w,
                          bottom=0.5 / fig_h, top=1 - 0.8 / fig_h, hspace=0.75 / h_in,
                          wspace=0.9 / w_in)
    shown_outside = 0
    for k, p in enumerate(panels):
        ax = fig.add_subplot(gs[k // cols, k % cols])
        tu = p.truth_uz
        u_lo, u_hi = (float(tu[:, 0].min()) - 0.3, float(tu[:, 0].max()) + 0.3) if len(tu) \
            else (0.0, 1.0)
        z_lo, z_hi = 0.0, z_top + 0.3
        for a, z in sorted(ant.items()):
            ax.axhline(z, color="0.55", ls="--", lw=0.6)
            ax.text(u_hi, z, f" ant {a}", va="center", ha="left", fontsize=6, color="0.4",
                    clip_on=False)
        if len(tu):
            ax.scatter(tu[p.heard, 0], tu[p.heard, 1], marker="x", c="g", s=16, zorder=5)
            ax.scatter(tu[~p.heard, 0], tu[~p.heard, 1], marker="x", c="0.7", s=16, zorder=5)
        e = p.est_uz
        fin = np.all(np.isfinite(e), axis=1) if len(e) else np.zeros(0, bool)
        inside = fin & (e[:, 0] >= u_lo) & (e[:, 0] <= u_hi) & (e[:, 1] >= z_lo) & (
            e[:, 1] <= z_hi) if len(e) else fin
        outside = fin & ~inside
        shown_outside += int(outside.sum())
        if fin.any():
            ec = np.c_[np.clip(e[fin, 0], u_lo, u_hi), np.clip(e[fin, 1], z_lo, z_hi)]
            segs = np.stack([tu[p.truth_of_est[fin]], ec], axis=1)
            ax.add_collection(LineCollection(list(segs), colors="0.6", linewidths=0.4))
        rel, unrel = inside & p.reliable, inside & ~p.reliable
        ax.scatter(e[rel, 0], e[rel, 1], c="b", s=9, zorder=6)
        ax.scatter(e[unrel, 0], e[unrel, 1], facecolors="none", edgecolors="r", s=10, zorder=6)
        ell = rel & np.all(np.isfinite(p.ci_uz), axis=1)
        if ell.any():
            ax.add_collection(EllipseCollection(
                2 * p.ci_uz[ell, 0], 2 * p.ci_uz[ell, 1], np.zeros(int(ell.sum())), units="xy",
                offsets=e[ell], offset_transform=ax.transData, facecolors="none",
                edgecolors="b", linewidths=0.4, alpha=0.35))
        if outside.any():
            oc = np.c_[np.clip(e[outside, 0], u_lo, u_hi), np.clip(e[outside, 1], z_lo, z_hi)]
            ax.scatter(oc[:, 0], oc[:, 1], marker="^", facecolors="none",
                       edgecolors=np.where(p.reliable[outside], "b", "r").tolist(), s=20,
                       zorder=6, clip_on=False)
        ax.set_xlim(u_lo, u_hi)
        ax.set_ylim(z_lo, z_hi)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel(p.u_label, fontsize=8)
        ax.set_ylabel("z [m]", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(True, alpha=0.25)
        note = f", {int(outside.sum())} outside (edge ▲)" if outside.any() else ""
        ax.set_title(f"{p.name}: {len(tu)} tags, {int(rel.sum() + (outside & p.reliable).sum())}"
                     f" reliable{note}", fontsize=8)
    any_ = {
        "unheard": any((~p.heard).any() for p in panels),
        "rel": any(p.reliable.any() for p in panels),
        "unrel": any((~p.reliable & np.all(np.isfinite(p.est_uz), axis=1)).any()
                     for p in panels if len(p.est_uz)),
        "out": bool(shown_outside),
    }
    handles = [
        Line2D([], [], marker="x", color="g", ls="", label="true tag (heard)"),
        *([Line2D([], [], marker="x", color="0.7", ls="", label="true tag (never heard)")]
          if any_["unheard"] else []),
        *([Line2D([], [], marker="o", color="b", ls="", ms=4, label="estimate (reliable)"),
           Line2D([], [], color="b", lw=0.6, alpha=0.6, label="its CI95 in this view")]
          if any_["rel"] else []),
        *([Line2D([], [], marker="o", mfc="none", mec="r", ls="", ms=4,
                  label="estimate (unreliable)")] if any_["unrel"] else []),
        *([Line2D([], [], marker="^", mfc="none", mec="0.3", ls="",
                  label="estimate outside the\npanel, on its edge")] if any_["out"] else []),
        *([Line2D([], [], color="0.55", ls="--", lw=0.6, label="antenna height")]
          if ant else []),
    ]
    fig.legend(handles=handles, loc="upper right", fontsize=8, frameon=False,
               bbox_to_anchor=(1.0, 1 - 0.8 / fig_h))
    fig.suptitle(title, fontsize=10)
    fig.savefig(path)


def plot_trajectories(path: str | os.PathLike[str], *, gt_xy_m: np.ndarray,
                      est_xy_m: np.ndarray | None, odom_xy_m: np.ndarray | None = None,
                      ate_rmse_m: float | None = None) -> None:
    """Top view of the ground-truth, estimated (SLAM) and wheel-odometry base paths [m]."""
    fig, ax = _figure(6.0, 4.8, legend_in=2.0)
    ax.plot(gt_xy_m[:, 0], gt_xy_m[:, 1], "g-", lw=2, label="ground truth")
    if odom_xy_m is not None:
        ax.plot(odom_xy_m[:, 0], odom_xy_m[:, 1], "0.6", lw=1, ls="--", label="wheel odometry")
    if est_xy_m is not None:
        lab = "SLAM" + (f"\n(ATE {ate_rmse_m * 100:.1f} cm)" if ate_rmse_m is not None else "")
        ax.plot(est_xy_m[:, 0], est_xy_m[:, 1], "b-", lw=1, label=lab)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, alpha=0.3)
    legend_outside(ax)
    ax.set_title("Robot base trajectory")
    fig.savefig(path)
