"""Simulator fidelity: real measurements side by side with a simulated replica of their setup.

`compare(real_dir, scenario)` reads a real dataset (`reads.csv` in the read-table contract and
`truth.csv`, found through `relock.datasets`), simulates the replica scenario with
ground-truth poses (`sim.testbed.simulate`), computes the same statistics on both and returns
a `FidelityTable`; rows where the simulation differs from reality by more than
`FLAG_REL_DIFF` (30 %) are flagged. `cli_main(argv)` is `testbed fidelity`.

Statistics (per antenna unless said otherwise; a *track* = the reads of one (tag, antenna)):
- reads per metre: a track's reads / the distance its antenna travelled between the track's
  first and last read (positions thinned to ≥ 5 cm steps, so pose jitter does not add
  length); median over tracks.
- tags read [%]: share of the ground-truth tags with a track of ≥ `MIN_TRACK_READS` reads.
- reads per low / high tag (tall banners only): median reads of a tag at
  [`LOW_TAG_MIN_M`, `LOW_TAG_MAX_M`) / above `HIGH_TAG_MIN_M` (the paper's Fig. 15: upper
  antennas read fewer low tags, lower ones fewer high tags).
- Both sides are first cut to each track's longest pass (`longest_passes`).
- track length [m]: median travelled distance of a track.
- gaps: time between consecutive reads of a track [s] pooled over tracks (p50/p90/max), and
  the same in cm of travel (gap × the track's mean speed).
- RSSI p10/p50/p90 [dBm]: the real converted data have no RSSI column (README), so only the
  simulated value is printed and the row is never flagged.
- residual rms [rad]: median of `relock.locate`'s per-track rms residual.
- error mean/median [m]: `relock.locate` (the testbed's "ours" configuration) against truth,
  per antenna and for the fused (joint) row.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

import relock
import scenarios
from relock.datasets import DatasetError, load_dataset, missing_reason, real_data_root
from relock.io import EstimateTable, ReadTable
from scenarios.schema import Scenario
from sim.testbed import METHODS, Progress, simulate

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
#: Real dataset -> built-in replica scenario.
REPLICAS: dict[str, str] = {"SBH_straight": "real_sbh_straight", "SBH_S": "real_sbh_s",
                            "SBV_V": "real_sbv_v"}
#: Datasets recorded by more than one reader: the antenna ports of each (simulated as that many
#: readers over the same motion). The real vertical-banner run reads each of its four antennas
#: as often as the two-antenna horizontal runs do (≈ 200 reads per tag per metre), which one
#: reader cycling four ports cannot; the robot carries two readers.
READER_GROUPS: dict[str, tuple[tuple[str, ...], ...]] = {"SBV_V": (("1", "2"), ("3", "4"))}
#: Height bands [m] for the "upper antennas see little of low tags" rows (tall banners only).
LOW_TAG_MIN_M, LOW_TAG_MAX_M = 0.4, 0.8  # the real vertical banner's lowest tag: 0.465 m
HIGH_TAG_MIN_M = 1.5


class FidelityError(ValueError):
    """Bad input to the fidelity comparison (missing dataset, unknown replica, bad option)."""


@dataclasses.dataclass(frozen=True)
class Row:
    """One statistic: real and simulated value; `flag` when they differ by > 30 %."""

    name: str
    real: float
    sim: float

    @property
    def rel_diff(self) -> float:
        """(sim − real) / |real|; NaN when either is missing or real is 0."""
        if not (math.isfinite(self.real) and math.isfinite(self.sim)) or self.real == 0:
            return math.nan
        return (self.sim - self.real) / abs(self.real)

    @property
    def flag(self) -> bool:
        d = self.rel_diff
        return math.isfinite(d) and abs(d) > FLAG_REL_DIFF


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

    def format(self) -> str:
        """The side-by-side table as text."""
        lines = [f"== {self.dataset}  vs  scenario {self.scenario}{self.note}"
                 f"  (sim {self.wall_s:.0f} s wall)",
                 f"{'statistic':<34}{'real':>10}{'sim':>10}{'diff':>8}  flag"]
        for r in self.rows:
            d = r.rel_diff
            lines.append(f"{r.name:<34}{_fmt(r.real):>10}{_fmt(r.sim):>10}"
                         f"{(f'{d * 100:+.0f}%' if math.isfinite(d) else '—'):>8}"
                         f"  {'>30%' if r.flag else ''}")
        if self.height_profile:
            bands = list(next(iter(self.height_profile.values())))
            lines.append("simulated reads per tag by tag height (Fig. 15 check):")
            lines.append(f"{'antenna':<10}" + "".join(f"{b:>14}" for b in bands))
            for a, prof in self.height_profile.items():
                lines.append(f"{a:<10}" + "".join(f"{prof[b]:>14.1f}" for b in bands))
        return "\n".join(lines)


def _fmt(v: float) -> str:
    if not math.isfinite(v):
        return "—"
    return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"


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
    best = np.full(track_id.max() + 1 if len(t) else 0, -1)
    op = np.lexsort((np.arange(n_pass.size), -n_pass, pass_track))
    first = np.r_[True, pass_track[op][1:] != pass_track[op][:-1]]
    best[pass_track[op][first]] = op[first]
    keep_sorted = pass_id == best[track_id]
    keep = np.zeros(len(t), bool)
    keep[order] = keep_sorted
    return ReadTable(tag=table.tag[keep], antenna=table.antenna[keep], t_s=table.t_s[keep],
                     phase_rad=table.phase_rad[keep], freq_hz=table.freq_hz[keep],
                     antenna_pos_m=table.antenna_pos_m[keep], boresight=table.boresight[keep])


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


def statistics(table: ReadTable, truth: dict[str, np.ndarray], antennas: Sequence[str],
               rssi_dbm: np.ndarray | None = None, estimate: bool = True) -> dict[str, float]:
    """Named statistics of one read table (see the module docstring); NaN where undefined."""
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
    if rssi_dbm is not None and len(rssi_dbm):
        for q in (10, 50, 90):
            s[f"RSSI p{q} dBm"] = float(np.percentile(rssi_dbm, q))
    else:
        for q in (10, 50, 90):
            s[f"RSSI p{q} dBm"] = math.nan
    if estimate:
        m_cfg = METHODS["ours"]
        est = relock.locate(table, fuse=m_cfg["fuse"], ci_method=m_cfg["ci_method"])
        err = _errors(est, truth)
        for a in [*antennas, "fused"]:
            m = np.asarray(est.antenna).astype(str) == a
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


def simulate_replica(scenario: Scenario) -> tuple[ReadTable, dict[str, np.ndarray], np.ndarray]:
    """(ReadTable with ground-truth poses, truth, RSSI of every read) of a scenario."""
    sim_ = simulate(scenario, Progress(("world", "motion", "reader"), enabled=False))
    truth = {str(t): np.asarray(p, float) for t, p in zip(sim_.truth_tags, sim_.truth_pos_m,
                                                         strict=True)}
    return sim_.reads_gt, truth, np.asarray(sim_.raw.rssi_dbm, float)


def simulate_readers(scenario: Scenario, groups: Sequence[Sequence[str]] | None
                     ) -> tuple[ReadTable, dict[str, np.ndarray], np.ndarray]:
    """`simulate_replica`, once per reader (antenna-port group) when `groups` is given, merged."""
    if not groups:
        return simulate_replica(scenario)
    parts = []
    for ports in groups:
        r = scenario.reader.model_copy(update={"antenna_sequence": tuple(ports)})
        parts.append(simulate_replica(scenario.model_copy(update={"reader": r})))
    tabs = [p[0] for p in parts]
    cat = {f: np.concatenate([getattr(t, f) for t in tabs]) for f in
           ("tag", "antenna", "t_s", "phase_rad", "freq_hz", "antenna_pos_m", "boresight")}
    return ReadTable(**cat), parts[0][1], np.concatenate([p[2] for p in parts])


def perturb_poses(table: ReadTable, sigma_m: float, tau_s: float, rng: np.random.Generator
                  ) -> ReadTable:
    """`table` with a smooth horizontal pose error added to every antenna position.

    The error is an Ornstein-Uhlenbeck process in x and y (std `sigma_m` [m], correlation time
    `tau_s` [s]; common to all antennas, as a base-pose error is), sampled at 10 Hz and
    interpolated to the read times: a stand-in for SLAM's pose error, which the real data carry.
    """
    if sigma_m <= 0 or len(table.t_s) == 0:
        return table
    t = np.asarray(table.t_s, float)
    dt = 0.1
    tg = np.arange(t.min(), t.max() + dt, dt)
    a = math.exp(-dt / max(tau_s, 1e-9))
    w = rng.normal(size=(tg.size, 2)) * sigma_m
    e = np.empty_like(w)
    e[0] = w[0]
    for k in range(1, tg.size):  # a recursive filter over ~2,000 samples
        e[k] = a * e[k - 1] + math.sqrt(1 - a * a) * w[k]
    pos = np.array(table.antenna_pos_m, float)
    pos[:, 0] += np.interp(t, tg, e[:, 0])
    pos[:, 1] += np.interp(t, tg, e[:, 1])
    return dataclasses.replace(table, antenna_pos_m=pos)


def compare(real_dir: str | Path, scenario: str | Path | Scenario, *, estimate: bool = True,
            pose_error_m: float = 0.0, pose_error_tau_s: float = 10.0) -> FidelityTable:
    """Real dataset `real_dir` vs the simulated `scenario` (name, path or Scenario).

    `pose_error_m` > 0 adds a smooth SLAM-like pose error (`perturb_poses`, seeded by the
    scenario) to the simulated antenna positions; 0 = ground-truth poses.
    """
    sc = scenarios.load(scenario) if isinstance(scenario, str | Path) else scenario
    real, truth_r = load_real(real_dir)
    antennas = sorted(set(np.asarray(real.antenna).astype(str)), key=lambda a: (len(a), a))
    t0 = time.perf_counter()
    simt, truth_s, rssi = simulate_readers(sc, READER_GROUPS.get(Path(real_dir).name))
    simt = perturb_poses(simt, pose_error_m, pose_error_tau_s,
                         np.random.default_rng([int(sc.seed), 9]))
    wall = time.perf_counter() - t0
    real, simt = longest_passes(real), longest_passes(simt)
    sr = statistics(real, truth_r, antennas, None, estimate)
    ss = statistics(simt, truth_s, antennas, rssi, estimate)
    rows = tuple(Row(k, sr[k], ss[k]) for k in sr)
    all_ants = sorted(set(np.asarray(simt.antenna).astype(str)), key=lambda a: (len(a), a))
    z = np.array([p[2] for p in truth_s.values()])
    tall = np.ptp(z) > 1.0
    edges = (0.0, LOW_TAG_MAX_M, HIGH_TAG_MIN_M, 10.0) if tall else (0.0, 0.3, 0.45, 10.0)
    return FidelityTable(Path(real_dir).name, str(sc.name or scenario), rows,
                         height_profile(simt, truth_s, all_ants, edges), wall,
                         f", pose error {pose_error_m * 100:g} cm" if pose_error_m > 0 else "")


# ---------------------------------------------------------------- CLI


def cli_main(argv: Sequence[str] | None = None) -> int:
    """`testbed fidelity [--dataset SBH_S ...] [--real-root DIR] [--duration-s S]`."""
    ap = argparse.ArgumentParser(prog="testbed fidelity",
                                 description="real measurements vs the simulated replica")
    ap.add_argument("--dataset", action="append", choices=sorted(REPLICAS),
                    help="real dataset (repeatable; default: all with a replica)")
    ap.add_argument("--data", "--real-root", dest="real_root", default=None, metavar="DIR",
                    help="folder of the real datasets (default: $RELOCK_REAL_DATA)")
    ap.add_argument("--scenario", default=None,
                    help="replica scenario to use instead of the built-in (one dataset only)")
    ap.add_argument("--duration-s", type=float, default=None,
                    help="shorten the simulated run (quick look; statistics get noisier)")
    ap.add_argument("--no-estimate", action="store_true", help="skip the relock rows")
    ap.add_argument("--pose-error-m", type=float, default=0.0,
                    help="smooth SLAM-like pose error std added to the simulated poses [m]")
    ap.add_argument("--pose-error-tau-s", type=float, default=10.0,
                    help="correlation time of that pose error [s]")
    args = ap.parse_args(list(argv) if argv is not None else None)
    try:
        root = real_data_root(args.real_root)
    except DatasetError as e:
        print(f"testbed fidelity: {e}", file=sys.stderr)
        return 2
    if root is None:
        print(f"testbed fidelity: {missing_reason()}", file=sys.stderr)
        return 2
    datasets = args.dataset or list(REPLICAS)
    if args.scenario and len(datasets) != 1:
        print("testbed fidelity: --scenario needs exactly one --dataset", file=sys.stderr)
        return 2
    n_flag = 0
    for ds in datasets:
        try:
            sc = scenarios.load(args.scenario or REPLICAS[ds])
            if args.duration_s is not None:
                sc = sc.model_copy(update={"duration_s": float(args.duration_s)})
            table = compare(root / ds, sc, estimate=not args.no_estimate,
                            pose_error_m=args.pose_error_m,
                            pose_error_tau_s=args.pose_error_tau_s)
        except (FidelityError, scenarios.ScenarioError) as e:
            print(f"testbed fidelity: {e}", file=sys.stderr)
            return 2
        print(table.format(), flush=True)
        n_flag += len(table.flagged())
    print(f"{n_flag} row(s) differ by more than {FLAG_REL_DIFF:.0%}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(cli_main())
