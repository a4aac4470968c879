"""Simulator fidelity: real measurements side by side with a simulated replica of their setup.

`compare(real_dir)` reads a real dataset (`reads.csv` in the read-table contract and
`truth.csv`, found through `relock.datasets`), builds its replica from the dataset's own
geometry (`scenarios.replica.replica_runs`: banner plane, tag positions, each recorded
drive's route and speed, the real robot's antennas and readers), simulates it with the
robot's own pose estimate (`sim.studies.fidelity_sim`: SLAM on the simulated lidar and wheel
odometry, as the real logs carry the real robot's SLAM poses), computes the same statistics
on both over the dataset's tags and returns a `FidelityTable`; rows where the simulation
differs from reality by more than `FLAG_REL_DIFF` (30 %) are flagged. `cli_main(argv)` is
`testbed fidelity`; plots: `sim.studies.fidelity_plots`.

Statistics (per antenna unless said otherwise; a *track* = the reads of one (tag, antenna)):
- reads per metre: a track's reads / the distance its antenna travelled between the track's
  first and last read (positions thinned to ≥ 5 cm steps, so pose jitter does not add
  length); median over tracks.
- tags read [%]: share of the ground-truth tags with a track of ≥ `MIN_TRACK_READS` reads.
- reads per low / high tag (tall banners only): median reads of a tag at
  [`LOW_TAG_MIN_M`, `LOW_TAG_MAX_M`) / above `HIGH_TAG_MIN_M` (the paper's Fig. 15: upper
  antennas read fewer low tags, lower ones fewer high tags).
- Both sides are first cut to each track's longest pass (`longest_passes`); the simulated
  tracks also to the stretch of route the real file of their (tag, antenna) covers
  (`file_windows`: the authors kept one pass per file, some cut short).
- track length [m]: median travelled distance of a track.
- gaps: time between consecutive reads of a track [s] pooled over tracks (p50/p90/max), and
  the same in cm of travel (gap × the track's mean speed).
- phase noise [rad]: read-to-read noise of the reported phase (`phase_noise_rad`).
- RSSI p10/p50/p90 [dBm]: the real converted data have no RSSI column (README), so only the
  simulated value is printed and the row is never flagged.
- residual rms [rad]: median of `relock.locate`'s per-track rms residual.
- estimates returned [%]: share of tags with a finite per-antenna estimate.
- error mean/median [m]: `relock.locate` (the testbed's "ours" configuration) against truth,
  per antenna and for the fused (joint) row.
- joint reliable [%]: share of the tags whose fused row is called reliable; joint CI95
  coverage [%]: share of the fused rows with a finite CI whose truth lies inside it on all
  three axes (`sim.outputs.evaluation.coverage`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

import relock
import scenarios
from relock.datasets import DatasetError, load_dataset, missing_reason, real_data_root
from relock.io import EstimateTable, ReadTable
from scenarios.replica import (
    ReplicaRun,
    builtin_scenario,
    builtin_toml,
    replica_runs,
    tracks_from_reads,
)
from scenarios.routes import route_polyline
from scenarios.schema import Scenario
from sim.outputs import outdir
from sim.settings import methods
from sim.studies.fidelity_bootstrap import DEFAULT_RESAMPLES, SEED_SEP, ratio_intervals
from sim.studies.fidelity_sim import simulate_run

#: Relative difference above which a row is flagged.
FLAG_REL_DIFF = 0.30
#: A (tag, antenna) track needs this many reads to count as "read" (a usable aperture).
MIN_TRACK_READS = 10
#: Positions closer than this to the last kept one are skipped when measuring distance [m].
PATH_STEP_M = 0.05
#: A track is cut at gaps longer than this [s] and only its longest pass is kept, on both
#: sides: the real files hold the one continuous pass per (tag, antenna) that the authors kept
#: (max gap 9.5 s); the simulated tracks also hold re-entries into the field (S route).
PASS_SPLIT_GAP_S = 10.0
#: Height bands [m] for the "upper antennas see little of low tags" rows (tall banners only).
LOW_TAG_MIN_M, LOW_TAG_MAX_M = 0.4, 0.8  # the real vertical banner's lowest tag: 0.465 m
HIGH_TAG_MIN_M = 1.5
#: A simulated read counts when within this margin of its real file's stretch of route [m].
WINDOW_MARGIN_M = 0.05
#: Reads of a phase-noise second difference lie within this span [s].
NOISE_SPAN_S = 1.0
# SEED_SEP (`sim.studies.fidelity_bootstrap`): each simulated tag gets it and the seed
# index as a suffix, so seeds pool as distinct tags.
#: The `--out` marker command.
COMMAND = "testbed fidelity"


class FidelityError(ValueError):
    """Bad input to the fidelity comparison (missing dataset, unknown replica, bad option)."""


@dataclasses.dataclass(frozen=True)
class Row:
    """One statistic: real and simulated value; `flag` when they differ by > 30 %."""

    name: str
    real: float
    sim: float
    #: 95 % interval of sim/real over paired resamples of the tags
    #: (`sim.studies.fidelity_bootstrap`); NaN when not computed.
    ratio_lo: float = math.nan
    ratio_hi: float = math.nan

    @property
    def rel_diff(self) -> float:
        """(sim − real) / |real|; NaN when either is missing or real is 0."""
        if not (math.isfinite(self.real) and math.isfinite(self.sim)) or self.real == 0:
            return math.nan
        return (self.sim - self.real) / abs(self.real)

    @property
    def ratio(self) -> float:
        """sim / real; NaN when undefined."""
        d = self.rel_diff
        return d + 1.0 if math.isfinite(d) and self.real > 0 else math.nan

    @property
    def flag(self) -> bool:
        d = self.rel_diff
        return math.isfinite(d) and abs(d) > FLAG_REL_DIFF

    @property
    def beyond_noise(self) -> bool:
        """Flagged, and the ratio's tag-resampling interval lies wholly outside the ±30 %
        band (a flagged row without an interval counts as beyond)."""
        if not self.flag:
            return False
        if not (math.isfinite(self.ratio_lo) or math.isinf(self.ratio_hi)):
            return True
        return self.ratio_hi < 1.0 - FLAG_REL_DIFF or self.ratio_lo > 1.0 + FLAG_REL_DIFF


@dataclasses.dataclass(frozen=True)
class FidelityTable:
    """Rows of one dataset's comparison plus the simulated reads per tag by antenna/height."""

    dataset: str
    scenario: str
    rows: tuple[Row, ...]
    #: Simulated reads per tag [count] by antenna (keys) and tag-height band (inner keys).
    height_profile: dict[str, dict[str, float]]
    wall_s: float
    note: str = ""

    def flagged(self) -> list[Row]:
        return [r for r in self.rows if r.flag]

    def beyond_noise(self) -> list[Row]:
        """Flagged rows whose difference the tag sample's own noise does not explain."""
        return [r for r in self.rows if r.beyond_noise]

    @property
    def has_intervals(self) -> bool:
        return any(math.isfinite(r.ratio_lo) for r in self.rows)

    def format(self) -> str:
        """The side-by-side table as text."""
        lines = [f"== {self.dataset}  vs  replica {self.scenario}{self.note}"
                 f"  (sim {self.wall_s:.0f} s wall)",
                 f"{'statistic':<36}{'real':>9}{'sim':>9}{'ratio':>7}{'diff':>7}"
                 + (f"{'ratio 95%':>14}" if self.has_intervals else "") + "  flag"]
        for r in self.rows:
            d, q = r.rel_diff, r.ratio
            band = ""
            if self.has_intervals:
                band = (f"{_fmt_ratio(r.ratio_lo)}–{_fmt_ratio(r.ratio_hi)}"
                        if math.isfinite(r.ratio_lo) else "—")
                band = f"{band:>14}"
            mark = ">30%" + ("*" if r.beyond_noise and self.has_intervals else "")
            lines.append(f"{r.name:<36}{_fmt(r.real):>9}{_fmt(r.sim):>9}"
                         f"{(f'{q:.2f}' if math.isfinite(q) else '—'):>7}"
                         f"{(f'{d * 100:+.0f}%' if math.isfinite(d) else '—'):>7}"
                         f"{band}  {mark if r.flag else ''}")
        if self.has_intervals:
            lines.append("ratio 95%: sim/real over paired resamples of the tags; * = the "
                         "whole interval is outside ±30 %")
        if self.height_profile:
            bands = list(next(iter(self.height_profile.values())))
            lines.append("simulated reads per tag by tag height (Fig. 15 check):")
            lines.append(f"{'antenna':<10}" + "".join(f"{b:>14}" for b in bands))
            for a, prof in self.height_profile.items():
                lines.append(f"{a:<10}" + "".join(f"{prof[b]:>14.1f}" for b in bands))
        return "\n".join(lines)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready: every row's real, simulated, ratio and flag."""
        def num(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None
        return {"dataset": self.dataset, "replica": self.scenario, "note": self.note,
                "rows": [{"name": r.name, "real": num(r.real), "sim": num(r.sim),
                          "ratio": num(r.ratio), "ratio_lo": num(r.ratio_lo),
                          "ratio_hi": num(r.ratio_hi), "flag": bool(r.flag),
                          "beyond_noise": bool(r.beyond_noise)} for r in self.rows],
                "flagged": len(self.flagged()), "beyond_noise": len(self.beyond_noise())}


def _fmt_ratio(v: float) -> str:
    return "inf" if math.isinf(v) else f"{v:.2f}"


def _fmt(v: float) -> str:
    if not math.isfinite(v):
        return "—"
    return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"


def _antenna_sort(ids: Any) -> list[str]:
    return sorted({str(a) for a in ids}, key=lambda a: (len(a), a))


# ---------------------------------------------------------------- statistics


def _path_length_m(pos_m: np.ndarray) -> float:
    """Length [m] of an (N, 3) position sequence thinned to steps ≥ PATH_STEP_M."""
    if len(pos_m) < 2:
        return 0.0
    kept = [pos_m[0]]
    for p in pos_m[1:]:  # a few hundred points per track: cheap
        if np.linalg.norm(p[:2] - kept[-1][:2]) >= PATH_STEP_M:
            kept.append(p)
    if np.linalg.norm(pos_m[-1, :2] - kept[-1][:2]) > 0:
        kept.append(pos_m[-1])
    k = np.asarray(kept)
    return float(np.sum(np.linalg.norm(np.diff(k[:, :2], axis=0), axis=1)))


@dataclasses.dataclass(frozen=True)
class TrackStats:
    n_reads: int
    length_m: float
    rate_per_m: float
    gaps_s: np.ndarray
    speed_mps: float


def track_stats(table: ReadTable) -> dict[tuple[str, str], TrackStats]:
    """Per (tag, antenna) track statistics of a `relock.io.ReadTable`."""
    out: dict[tuple[str, str], TrackStats] = {}
    tag = np.asarray(table.tag).astype(str)
    ant = np.asarray(table.antenna).astype(str)
    key = np.char.add(np.char.add(tag, "\x00"), ant)
    order = np.lexsort((table.t_s, key))
    key_s = key[order]
    bounds = np.flatnonzero(np.r_[True, key_s[1:] != key_s[:-1], True])
    for i0, i1 in zip(bounds[:-1], bounds[1:], strict=True):
        idx = order[i0:i1]
        t = np.asarray(table.t_s)[idx]
        length = _path_length_m(np.asarray(table.antenna_pos_m)[idx])
        dur = float(t[-1] - t[0])
        out[(tag[idx[0]], ant[idx[0]])] = TrackStats(
            n_reads=len(idx), length_m=length,
            rate_per_m=len(idx) / length if length > PATH_STEP_M else math.nan,
            gaps_s=np.diff(t), speed_mps=length / dur if dur > 0 else math.nan)
    return out


def longest_passes(table: ReadTable, split_gap_s: float = PASS_SPLIT_GAP_S) -> ReadTable:
    """The read table restricted to each (tag, antenna) track's longest pass.

    A pass is a run of reads with no gap longer than `split_gap_s`; "longest" = most reads.
    """
    tag = np.asarray(table.tag).astype(str)
    ant = np.asarray(table.antenna).astype(str)
    t = np.asarray(table.t_s, float)
    if t.size == 0:
        return table
    key = np.char.add(np.char.add(tag, "\x00"), ant)
    order = np.lexsort((t, key))
    ks, ts = key[order], t[order]
    new_track = np.r_[True, ks[1:] != ks[:-1]]
    new_pass = new_track | np.r_[True, np.diff(ts) > split_gap_s]
    pass_id = np.cumsum(new_pass) - 1
    track_id = np.cumsum(new_track) - 1
    n_pass = np.bincount(pass_id)
    # best pass of each track: the one with most reads (first on ties)
    pass_track = track_id[new_pass]
    best = np.full(track_id.max() + 1, -1)
    op = np.lexsort((np.arange(n_pass.size), -n_pass, pass_track))
    first = np.r_[True, pass_track[op][1:] != pass_track[op][:-1]]
    best[pass_track[op][first]] = op[first]
    keep_sorted = pass_id == best[track_id]
    keep = np.zeros(len(t), bool)
    keep[order] = keep_sorted
    return table.select(keep)


def phase_noise_rad(table: ReadTable, antenna: str, tags: Sequence[str]) -> float:
    """Read-to-read phase noise [rad] of one antenna's tracks: each read's departure from
    the straight line through its two neighbours (wrapped; reads within `NOISE_SPAN_S`),
    scaled to unit variance for white noise (the motion's own curvature is far smaller),
    its robust std (1.4826 × median absolute deviation) per track; median over tracks."""
    tag = np.asarray(table.tag).astype(str)
    ant = np.asarray(table.antenna).astype(str)
    out = []
    for tg in tags:
        m = np.flatnonzero((tag == tg) & (ant == antenna))
        if m.size < 3 * MIN_TRACK_READS:
            continue
        m = m[np.argsort(table.t_s[m], kind="stable")]
        y, t = np.unwrap(table.phase_rad[m]), table.t_s[m]
        d1, d2 = t[1:-1] - t[:-2], t[2:] - t[1:-1]
        ok = (d1 > 0) & (d2 > 0) & (d1 + d2 < NOISE_SPAN_S)
        d1, d2 = d1[ok], d2[ok]
        w = d1 + d2
        e = y[1:-1][ok] - (y[:-2][ok] * d2 + y[2:][ok] * d1) / w
        e = np.angle(np.exp(1j * e)) / np.sqrt(1.0 + (d1 * d1 + d2 * d2) / (w * w))
        if e.size >= 2 * MIN_TRACK_READS:
            out.append(1.4826 * np.median(np.abs(e - np.median(e))))
    return float(np.median(out)) if out else math.nan


def _errors(est: EstimateTable, truth: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Position error [m] per estimate row's antenna ("1".., "fused")."""
    out: dict[str, list[float]] = {}
    for i in range(len(est.tag)):
        p = np.array([est.x[i], est.y[i], est.z[i]], float)
        if str(est.tag[i]) not in truth or not np.all(np.isfinite(p)):
            continue
        e = float(np.linalg.norm(p - truth[str(est.tag[i])]))
        out.setdefault(str(est.antenna[i]), []).append(e)
    return {a: np.asarray(v) for a, v in out.items()}


def _joint_ci_rows(est: EstimateTable, truth: dict[str, np.ndarray]) -> dict[str, float]:
    """The joint rows' reliable share and CI95 coverage [%] over the truth tags."""
    m = (np.asarray(est.antenna).astype(str) == "fused") & np.isin(
        np.asarray(est.tag).astype(str), list(truth))
    tags = np.asarray(est.tag).astype(str)[m]
    p = np.stack([est.x[m], est.y[m], est.z[m]], axis=1).astype(float)
    ci = np.stack([est.ci_x[m], est.ci_y[m], est.ci_z[m]], axis=1).astype(float)
    rel = np.asarray(est.reliable, bool)[m]
    ok = np.all(np.isfinite(p), axis=1) & np.all(np.isfinite(ci), axis=1)
    out = {"joint: reliable [%]": 100.0 * rel.sum() / max(len(truth), 1)}
    if ok.any():
        err = p[ok] - np.array([truth[t] for t in tags[ok]])
        out["joint: CI95 coverage [%]"] = 100.0 * float(np.mean(np.all(np.abs(err) <= ci[ok],
                                                                       axis=1)))
    else:
        out["joint: CI95 coverage [%]"] = math.nan
    return out


def locate_ours(table: ReadTable, scenario: Scenario | None = None) -> EstimateTable:
    """`relock.locate` as a run's "ours" configuration (`sim.settings.methods`: the
    scenario's `estimator` section; default: the schema's) — real and simulated alike."""
    m = methods(scenario or Scenario())["ours"]
    return relock.locate(table, method=m.method, fuse=m.fuse, ci_method=m.ci_method,
                         config=m.config, tag_side=m.tag_side)


def statistics(table: ReadTable, truth: dict[str, np.ndarray], antennas: Sequence[str],
               rssi_dbm: np.ndarray | None = None, estimate: bool = True,
               est: EstimateTable | None = None) -> dict[str, float]:
    """Named statistics of one read table (see the module docstring); NaN where undefined.

    est: the table's estimates (`locate_ours`), computed here when not given (with the
    schema's estimator settings).
    """
    s: dict[str, float] = {}
    tracks = track_stats(table)
    z_all = np.array([p[2] for p in truth.values()])
    z_span = float(np.ptp(z_all)) if z_all.size else 0.0
    for a in antennas:
        tr = [v for (tg, aa), v in tracks.items() if aa == a and tg in truth]
        good = [v for v in tr if v.n_reads >= MIN_TRACK_READS]
        rates = [v.rate_per_m for v in good if math.isfinite(v.rate_per_m)]
        s[f"ant {a}: reads/tag/m (median)"] = float(np.median(rates)) if rates else math.nan
        s[f"ant {a}: tags read [%]"] = 100.0 * len(good) / max(len(truth), 1)
        if z_span > 1.0:  # a tall banner: the Fig. 15 rows (reads per tag by tag height)
            for lab, sel in (("low", lambda z: LOW_TAG_MIN_M <= z < LOW_TAG_MAX_M),
                             ("high", lambda z: z > HIGH_TAG_MIN_M)):
                sel_tags = [tg for tg in truth if sel(truth[tg][2])]
                n = [tracks[(tg, a)].n_reads if (tg, a) in tracks else 0 for tg in sel_tags]
                s[f"ant {a}: reads per {lab} tag (median)"] = float(np.median(n)) if n else 0.0
        s[f"ant {a}: track length m (median)"] = (
            float(np.median([v.length_m for v in good])) if good else math.nan)
        gaps = np.concatenate([v.gaps_s for v in good]) if good else np.zeros(0)
        gaps_cm = (np.concatenate([v.gaps_s * v.speed_mps * 100 for v in good
                                   if math.isfinite(v.speed_mps)]) if good else np.zeros(0))
        for q, lab in ((50, "p50"), (90, "p90"), (100, "max")):
            s[f"ant {a}: gap {lab} s"] = float(np.percentile(gaps, q)) if gaps.size else math.nan
        for q, lab in ((50, "p50"), (90, "p90"), (100, "max")):
            s[f"ant {a}: gap {lab} cm"] = (float(np.percentile(gaps_cm, q))
                                         if gaps_cm.size else math.nan)
        s[f"ant {a}: phase noise rad (read to read)"] = phase_noise_rad(table, a, list(truth))
    for q in (10, 50, 90):
        s[f"RSSI p{q} dBm"] = (float(np.percentile(rssi_dbm, q))
                               if rssi_dbm is not None and len(rssi_dbm) else math.nan)
    if estimate:
        est = est if est is not None else locate_ours(table)
        err = _errors(est, truth)
        in_truth = np.isin(np.asarray(est.tag).astype(str), list(truth))
        for a in [*antennas, "fused"]:
            m = (np.asarray(est.antenna).astype(str) == a) & in_truth
            rms = np.asarray(est.rms_residual, float)[m]
            rms = rms[np.isfinite(rms)]
            lab = "joint" if a == "fused" else f"ant {a}"
            s[f"{lab}: residual rms rad (median)"] = float(np.median(rms)) if rms.size else math.nan
        for a in antennas:
            s[f"ant {a}: estimates returned [%]"] = (
                100.0 * err.get(a, np.zeros(0)).size / max(len(truth), 1))
        for a in [*antennas, "fused"]:
            e = err.get(a, np.zeros(0))
            lab = "joint" if a == "fused" else f"ant {a}"
            s[f"{lab}: error mean m"] = float(np.mean(e)) if e.size else math.nan
            s[f"{lab}: error median m"] = float(np.median(e)) if e.size else math.nan
        s.update(_joint_ci_rows(est, truth))
    return s


def height_profile(
    table: ReadTable, truth: dict[str, np.ndarray], antennas: Sequence[str],
    edges_m: Sequence[float] = (0.0, 0.3, 0.45, 10.0),
) -> dict[str, dict[str, float]]:
    """Mean reads per tag by antenna and tag-height band [reads]."""
    tags = np.array(sorted(truth))
    z = np.array([truth[t][2] for t in tags])
    tag = np.asarray(table.tag).astype(str)
    ant = np.asarray(table.antenna).astype(str)
    out: dict[str, dict[str, float]] = {}
    for a in antennas:
        counts = {t: 0 for t in tags}
        u, c = np.unique(tag[ant == a], return_counts=True)
        for t, k in zip(u, c, strict=True):
            if t in counts:
                counts[t] = int(k)
        row = {}
        for lo, hi in zip(edges_m[:-1], edges_m[1:], strict=True):
            m = (z >= lo) & (z < hi)
            lab = f"z {lo:.2f}-{min(hi, 9.99):.2f} m" if hi < 10 else f"z ≥ {lo:.2f} m"
            row[lab] = float(np.mean([counts[t] for t in tags[m]])) if m.any() else math.nan
        out[f"ant {a}"] = row
    return out


# ---------------------------------------------------------------- real and simulated


def load_real(real_dir: str | Path) -> tuple[ReadTable, dict[str, np.ndarray]]:
    """(ReadTable, truth {tag: xyz}) of a real dataset folder."""
    try:
        return load_dataset(real_dir)
    except DatasetError as e:
        raise FidelityError(str(e)) from None


def datasets_in(root: str | Path) -> list[str]:
    """Names of the dataset folders under `root` (those holding reads.csv and truth.csv)."""
    r = Path(root)
    return sorted(p.name for p in r.iterdir()
                  if p.is_dir() and (p / "reads.csv").is_file() and (p / "truth.csv").is_file())


def replica_of(real: ReadTable, truth: dict[str, np.ndarray], name: str,
               seed: int | None = None) -> list[ReplicaRun]:
    """The replica runs (`scenarios.replica.ReplicaRun`) of a real dataset's geometry; seed:
    the replica's base seed (its random parts: the tags' dipole angles, the banner's filler
    tags, the runs' seeds; default: from the name, `scenarios.replica.replica_runs`)."""
    tracks = tracks_from_reads(real.antenna, real.t_s, real.antenna_pos_m, real.boresight)
    runs = replica_runs(tracks, truth, name, seed=seed)
    for r in runs:
        scenarios.check_scenario(r.scenario)
    return runs


def single_run(scenario: Scenario, antennas: Sequence[str]) -> list[ReplicaRun]:
    """A scenario given by hand as the one run of a replica (all its reader's ports)."""
    ports = tuple(scenario.reader.antenna_sequence or [a.id for a in scenario.robot.antennas])
    return [ReplicaRun(scenario, tuple(antennas), (ports,))]


@dataclasses.dataclass(frozen=True)
class SimulatedReplica:
    """Every run of a replica, `seeds` times over, merged: reads (tags renamed
    `<id>~s<k>` per seed), truth of the dataset's tags, RSSI, SLAM ATE per run [m]."""

    reads: ReadTable
    truth: dict[str, np.ndarray]
    rssi_dbm: np.ndarray
    ate_m: list[float]
    names: list[str]


def file_windows(real: ReadTable, run: ReplicaRun) -> dict[tuple[str, str], tuple[float, float]]:
    """{(tag, antenna): (first, last) position along the run's route [m]} of the real files of
    the run's antennas: each file holds the one pass the authors kept, some cut short (the
    datasets' README). Positions are the reads' antenna positions mapped into the room
    (`ReplicaRun.to_room`) and projected on the route."""
    route = route_polyline(run.scenario.route)
    s_route = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(route, axis=0), axis=1))]
    tree = cKDTree(route)
    tag = np.asarray(real.tag).astype(str)
    ant = np.asarray(real.antenna).astype(str)
    out: dict[tuple[str, str], tuple[float, float]] = {}
    for k in set(zip(tag.tolist(), ant.tolist())):
        if k[1] not in run.antennas:
            continue
        m = (tag == k[0]) & (ant == k[1])
        _, i = tree.query(run.to_room(real.antenna_pos_m[m, :2]))
        out[k] = (float(s_route[i].min()), float(s_route[i].max()))
    return out


def _in_windows(reads: ReadTable, windows: dict[tuple[str, str], tuple[float, float]],
                run: ReplicaRun) -> np.ndarray:
    """Reads (N,) bool whose antenna position, projected on the run's route, lies within the
    window of their (tag, antenna) ± `WINDOW_MARGIN_M`; reads of pairs without one are
    dropped."""
    route = route_polyline(run.scenario.route)
    s_route = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(route, axis=0), axis=1))]
    _, i = cKDTree(route).query(np.asarray(reads.antenna_pos_m)[:, :2])
    s = s_route[i] if len(reads.t_s) else np.zeros(0)
    tag = np.asarray(reads.tag).astype(str)
    ant = np.asarray(reads.antenna).astype(str)
    keep = np.zeros(len(s), bool)
    for k, (a, b) in windows.items():
        m = (tag == k[0]) & (ant == k[1])
        keep |= m & (s >= a - WINDOW_MARGIN_M) & (s <= b + WINDOW_MARGIN_M)
    return keep


def simulate_replica(runs: Sequence[ReplicaRun], dataset_tags: Sequence[str], *,
                     pose_source: str = "slam", seeds: int = 1,
                     duration_s: float | None = None,
                     real: ReadTable | None = None) -> SimulatedReplica:
    """Simulate the runs of a replica (`sim.studies.fidelity_sim.simulate_run`) `seeds` times
    with shifted seeds; keep the reads of the dataset's tags, and given the `real` reads only
    those within the stretch of the route the real file of their (tag, antenna) covers
    (`file_windows`): like with like."""
    keep_tags = set(dataset_tags)
    windows = {id(run): file_windows(real, run) for run in runs} if real is not None else {}
    tables, rssi, ate = [], [], []
    truth: dict[str, np.ndarray] = {}
    for k in range(seeds):
        for run in runs:
            r = run if duration_s is None else dataclasses.replace(
                run, scenario=run.scenario.model_copy(update={"duration_s": float(duration_s)}))
            out = simulate_run(r, pose_source, seed_offset=1000 * k)
            tag = np.asarray(out.reads.tag).astype(str)
            m = np.isin(tag, list(keep_tags))
            if real is not None:
                m &= _in_windows(out.reads, windows[id(run)], run)
            sub = out.reads.select(m)
            sub = dataclasses.replace(sub, tag=np.char.add(tag[m], f"{SEED_SEP}{k}"))
            tables.append(sub)
            rssi.append(out.rssi_dbm[m])
            ate.append(out.ate_m)
            for t in keep_tags & set(out.truth):
                truth[f"{t}{SEED_SEP}{k}"] = out.truth[t]
    fields = ("tag", "antenna", "t_s", "phase_rad", "freq_hz", "antenna_pos_m", "boresight")
    reads = ReadTable(**{f: np.concatenate([getattr(t, f) for t in tables]) for f in fields})
    return SimulatedReplica(reads, truth, np.concatenate(rssi), ate,
                            [str(r.scenario.name) for r in runs])


@dataclasses.dataclass(frozen=True)
class Comparison:
    """A `FidelityTable` with what it was computed from (for the plots)."""

    table: FidelityTable
    real: ReadTable
    real_truth: dict[str, np.ndarray]
    real_est: EstimateTable | None
    sim: ReadTable
    sim_truth: dict[str, np.ndarray]
    sim_est: EstimateTable | None


def compare(real_dir: str | Path, scenario: str | Path | Scenario | None = None, *,
            estimate: bool = True, pose_source: str = "slam", seeds: int = 1,
            duration_s: float | None = None, bootstrap: int = 0,
            replica_seed: int | None = None) -> FidelityTable:
    """Real dataset `real_dir` vs its simulated replica; see `compare_full`."""
    return compare_full(real_dir, scenario, estimate=estimate, pose_source=pose_source,
                        seeds=seeds, duration_s=duration_s, bootstrap=bootstrap,
                        replica_seed=replica_seed).table


def compare_full(real_dir: str | Path, scenario: str | Path | Scenario | None = None, *,
                 estimate: bool = True, pose_source: str = "slam", seeds: int = 1,
                 duration_s: float | None = None, bootstrap: int = 0,
                 replica_seed: int | None = None) -> Comparison:
    """Real dataset `real_dir` vs its simulated replica, with the inputs of the table.

    scenario: None builds the replica from the dataset (`replica_of`); a name, path or
    Scenario is simulated instead (its reader's ports, once). pose_source: "slam" (the
    simulated robot's own estimate, default) or "gt" (true poses). seeds: simulate each
    run this many times (seed + 1000·k) and pool them (steadier simulated statistics).
    bootstrap: resamples of the tags for each row's ratio interval
    (`sim.studies.fidelity_bootstrap`); 0: none. replica_seed: another draw of the
    replica's random parts (`replica_of`; None: the built-in one).
    """
    if pose_source not in ("slam", "gt"):
        raise FidelityError(f"pose_source = {pose_source!r}: allowed 'slam' or 'gt'")
    if not (isinstance(seeds, int) and 1 <= seeds <= 100):
        raise FidelityError(f"seeds = {seeds!r}: allowed a whole number from 1 to 100")
    if not (isinstance(bootstrap, int) and 0 <= bootstrap <= 10_000):
        raise FidelityError(f"bootstrap = {bootstrap!r}: allowed a whole number from 0 to "
                            "10000")
    if replica_seed is not None and not (isinstance(replica_seed, int)
                                         and 0 <= replica_seed < 2**32):
        raise FidelityError(f"replica_seed = {replica_seed!r}: allowed a whole number from 0 "
                            "to 4294967295")
    real, truth_r = load_real(real_dir)
    name = Path(real_dir).name
    antennas = _antenna_sort(np.asarray(real.antenna))
    if scenario is None:
        runs = replica_of(real, truth_r, name, seed=replica_seed)
        label = "+".join(str(r.scenario.name) for r in runs)
    else:
        sc = scenarios.load(scenario) if isinstance(scenario, str | Path) else scenario
        runs = single_run(sc, antennas)
        label = str(sc.name)
    t0 = time.perf_counter()
    sim = simulate_replica(runs, list(truth_r), pose_source=pose_source, seeds=seeds,
                           duration_s=duration_s, real=real if scenario is None else None)
    wall = time.perf_counter() - t0
    real_p, sim_p = longest_passes(real), longest_passes(sim.reads)
    est_sc = runs[0].scenario  # one estimator configuration for both sides
    real_est = locate_ours(real_p, est_sc) if estimate else None
    sim_est = locate_ours(sim_p, est_sc) if estimate else None
    sr = statistics(real_p, truth_r, antennas, None, estimate, real_est)
    ss = statistics(sim_p, sim.truth, antennas, sim.rssi_dbm, estimate, sim_est)
    iv = ratio_intervals(statistics, real_p, truth_r, real_est, sim_p, sim.truth, sim_est, antennas,
                         resamples=bootstrap) if bootstrap else {}
    nan2 = (math.nan, math.nan)
    rows = tuple(Row(k, sr[k], ss[k], *iv.get(k, nan2)) for k in sr)
    z = np.array([p[2] for p in sim.truth.values()])
    tall = np.ptp(z) > 1.0 if z.size else False
    edges = (0.0, LOW_TAG_MAX_M, HIGH_TAG_MIN_M, 10.0) if tall else (0.0, 0.3, 0.45, 10.0)
    ate = [a for a in sim.ate_m if math.isfinite(a)]
    note = (f", SLAM poses (ATE {100 * float(np.mean(ate)):.1f} cm)" if ate
            else ", true poses") + (f", {seeds} seeds" if seeds > 1 else "")
    table = FidelityTable(name, label, rows, height_profile(sim_p, sim.truth, antennas, edges),
                          wall, note)
    return Comparison(table, real_p, truth_r, real_est, sim_p, sim.truth, sim_est)


# ---------------------------------------------------------------- CLI


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog=COMMAND,
                                 description="real measurements vs their simulated replicas")
    ap.add_argument("--dataset", action="append", metavar="NAME",
                    help="dataset folder under --data (repeatable; default: all of them)")
    ap.add_argument("--data", "--real-root", dest="real_root", default=None, metavar="DIR",
                    help="folder of the real datasets (default: $RELOCK_REAL_DATA)")
    ap.add_argument("--scenario", default=None,
                    help="simulate this scenario instead of the dataset's replica (one dataset)")
    ap.add_argument("--duration-s", type=float, default=None,
                    help="shorten the simulated runs (quick look; statistics get noisier)")
    ap.add_argument("--no-estimate", action="store_true", help="skip the relock rows")
    ap.add_argument("--pose-source", choices=("slam", "gt"), default="slam",
                    help="antenna poses of the simulated reads: the robot's SLAM (default, "
                         "as in the real logs) or the true ones")
    ap.add_argument("--seeds", type=int, default=1,
                    help="simulate each replica run this many times and pool (default 1)")
    ap.add_argument("--bootstrap", type=int, default=DEFAULT_RESAMPLES, metavar="N",
                    help="resample the tags N times for each row's sim/real interval and "
                         f"mark rows outside ±30 %% whatever the tags (default "
                         f"{DEFAULT_RESAMPLES}; 0: off)")
    ap.add_argument("--replica-seed", type=int, default=None, metavar="N",
                    help="another draw of each replica's random parts (the tags' dipole "
                         "angles, the banner's filler tags, the runs' seeds; default: the "
                         "built-in draw, from the dataset's name)")
    ap.add_argument("--out", default="out/fidelity", metavar="DIR",
                    help="folder for the tables and plots (default out/fidelity)")
    ap.add_argument("--force", action="store_true",
                    help="write into a non-empty folder that is not an earlier output")
    ap.add_argument("--no-plots", action="store_true", help="tables only")
    ap.add_argument("--write-builtins", default=None, metavar="DIR",
                    help="write each dataset's replica as DIR/real_<name>.toml and stop "
                         "(the built-ins are these files; an existing file is replaced only "
                         "if it is one)")
    return ap


BUILTIN_HEAD = "# Replica of the real measurements in"


def write_builtins(root: Path, datasets: Sequence[str], folder: str | Path) -> list[Path]:
    """Write `real_<dataset>.toml` replicas (`scenarios.replica.builtin_toml`) into folder."""
    d = Path(folder)
    if not d.is_dir():
        raise FidelityError(f"--write-builtins {d}: no such folder")
    out = []
    for ds in datasets:
        real, truth = load_real(root / ds)
        name = f"real_{ds.lower()}"
        path = d / f"{name}.toml"
        if path.exists() and not path.read_text(errors="replace").startswith(BUILTIN_HEAD):
            raise FidelityError(f"{path}: exists and is not a replica this command wrote; "
                                "allowed: a new file or an earlier replica")
        text = builtin_toml(builtin_scenario(replica_of(real, truth, ds), name), ds)
        outdir.atomic_write_text(path, text)
        out.append(path)
    return out


def cli_main(argv: Sequence[str] | None = None) -> int:
    """`testbed fidelity [--data DIR] [--dataset NAME ...] [--out DIR] ...`."""
    args = _parser().parse_args(list(argv) if argv is not None else None)

    def fail(msg: str) -> int:
        print(f"{COMMAND}: {msg}", file=sys.stderr)
        return 2

    try:
        root = real_data_root(args.real_root)
    except DatasetError as e:
        return fail(str(e))
    if root is None:
        return fail(missing_reason())
    found = datasets_in(root)
    datasets = args.dataset or found
    if not datasets:
        return fail(f"{root}: no dataset folders (each needs reads.csv and truth.csv)")
    for ds in datasets:
        if not (root / ds).is_dir():
            return fail(f"--dataset {ds}: no such folder in {root} (datasets: "
                        f"{', '.join(found) or 'none'})")
    if args.scenario and len(datasets) != 1:
        return fail("--scenario needs exactly one --dataset")
    if args.write_builtins is not None:
        try:
            for p in write_builtins(root, datasets, args.write_builtins):
                print(f"wrote {p}")
        except (FidelityError, scenarios.ScenarioError) as e:
            return fail(str(e))
        return 0
    if args.duration_s is not None and not (math.isfinite(args.duration_s)
                                            and args.duration_s > 0):
        return fail(f"--duration-s {args.duration_s}: allowed a number of seconds > 0")
    if not 1 <= args.seeds <= 100:
        return fail(f"--seeds {args.seeds}: allowed 1 to 100")
    if not 0 <= args.bootstrap <= 10_000:
        return fail(f"--bootstrap {args.bootstrap}: allowed 0 to 10000")
    if args.replica_seed is not None and not 0 <= args.replica_seed < 2**32:
        return fail(f"--replica-seed {args.replica_seed}: allowed 0 to 4294967295")
    if args.replica_seed is not None and args.scenario:
        return fail("--replica-seed draws a replica again; it cannot go with --scenario")
    try:
        target = outdir.OutputDir(args.out, COMMAND, force=args.force,
                                  inputs=[root / ds for ds in datasets])
    except outdir.OutputError as e:
        return fail(str(e))
    n_flag, n_beyond, results = 0, 0, []
    for ds in datasets:
        try:
            comp = compare_full(root / ds, args.scenario, estimate=not args.no_estimate,
                                pose_source=args.pose_source, seeds=args.seeds,
                                duration_s=args.duration_s, bootstrap=args.bootstrap,
                                replica_seed=args.replica_seed)
        except (FidelityError, scenarios.ScenarioError) as e:
            return fail(str(e))
        print(comp.table.format(), flush=True)
        n_flag += len(comp.table.flagged())
        n_beyond += len(comp.table.beyond_noise())
        results.append(comp)
    print(f"{n_flag} row(s) differ by more than {FLAG_REL_DIFF:.0%}"
          + (f"; {n_beyond} of them whatever the tags (the whole 95 % interval of "
             f"{args.bootstrap} resamples outside)" if args.bootstrap else ""))
    with target.staged() as d:
        text = "\n\n".join(c.table.format() for c in results)
        outdir.atomic_write_text(d / "fidelity_tables.txt", text + "\n")
        outdir.atomic_write_text(d / "fidelity.json", json.dumps(
            {"tables": [c.table.as_dict() for c in results], "flagged": n_flag,
             "beyond_noise": n_beyond if args.bootstrap else None}, indent=1) + "\n")
        if not args.no_plots and not args.no_estimate:
            # matplotlib loads only when plots are wanted
            from sim.studies.fidelity_plots import plot_comparison

            for c in results:
                plot_comparison(c, d / f"fidelity_{outdir.safe_name(c.table.dataset)}.png")
    print(f"wrote {target.path}/")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(cli_main())
