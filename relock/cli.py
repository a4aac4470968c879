"""Command line: ``python -m relock locate READS --out EST ...`` and ``python -m relock demo``.

Bad input files give one line on stderr and exit code 2 (never a traceback); per-tag
problems go to the ``status`` column of the estimates.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from typing import NoReturn

import numpy as np

from relock import mounts
from relock.channel_plans import channel_plan
from relock.config import METHODS, method_defaults
from relock.core import LocateConfig, LocateError, locate, resolve_floor
from relock.datasets import DatasetError, read_truth
from relock.demo import coverage_study, errors, fusion_study, make_scene
from relock.diagnose import hints, status_counts, truth_lines
from relock.importer import ImportLogError, import_impinj
from relock.io import (
    ESTIMATE_COLUMNS,
    READ_COLUMNS,
    EstimateTable,
    ReadTable,
    ReadTableError,
    read_read_table,
    write_estimates,
    write_read_table,
)
from relock.outfile import OutputFileError, Terminated, check_output, handle_signals
from relock.tabular import one_line
from relock.unwrap import UnwrapConfig

EXIT_BAD_INPUT = 2


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, exit 2
        print(f"relock: {message}", file=sys.stderr)
        raise SystemExit(EXIT_BAD_INPUT)


def _float_or_none(text: str) -> float:
    """A finite height [m], or "none" (NaN: no floor)."""
    if text.strip().lower() == "none":
        return float("nan")
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r}: allowed: a height in metres or 'none'") from None
    if not (np.isfinite(v) and abs(v) <= 1e4):
        raise argparse.ArgumentTypeError(f"{text!r}: allowed: a finite height in metres "
                                         "or 'none'")
    return v


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m relock", description="Phase ReLock 3D RFID tag localisation")
    sub = p.add_subparsers(dest="cmd", required=True)
    lo = sub.add_parser("locate", help="read table -> estimates table")
    lo.add_argument("reads", help="read table (.csv or .parquet)")
    lo.add_argument("--out", required=True, help="estimates table (.csv or .parquet); an "
                    "existing file is replaced only if it is an estimates table")
    lo.add_argument("--force", action="store_true",
                    help="overwrite --out even if it is not an estimates table")
    lo.add_argument("--method", default="ours", choices=["ours", "paper"],
                    help="ours (default): joint fusion, calibrated CI, one phase offset per "
                         "30 deg heading sector, the basin check; paper: the paper's whole "
                         "method (per-antenna fits, plain CI, k-means fusion)")
    lo.add_argument("--tag-side", default=None, choices=["below", "above"],
                    help="the tags lie below (above) every antenna's height (the paper's known "
                         "half-space); default: not known")
    lo.add_argument("--floor-z", type=_float_or_none, default=None, metavar="M",
                    help="the floor's height in the reads' frame [m] (no tag below it), or "
                         "'none'; default: z = 0 when every antenna is above it")
    lo.add_argument("--tag-z", type=float, default=None, metavar="M",
                    help="every tag at this known height [m] (a shelf level, a banner row): z "
                         "is fixed, x and y are solved, a straight pass suffices; status "
                         "z_given")
    lo.add_argument("--truth", default=None, metavar="FILE",
                    help="tag,x,y,z CSV of the true positions: also print error, reliable "
                         "count and CI95 coverage per antenna and fused")
    lo.add_argument("--fuse", default=None, choices=["none", "kmeans", "exhaustive", "joint"],
                    help="default: the method's (ours: joint, paper: kmeans)")
    lo.add_argument("--ci-threshold", type=float, default=1.0, metavar="METRES",
                    help="reliable iff all CI95 half-widths <= this (default 1 m)")
    lo.add_argument("--ci-method", default=None, choices=["paper", "calibrated"],
                    help="default: the method's (ours: calibrated, paper: paper)")
    lo.add_argument("--path-scale-sigma", type=float, default=0.0, metavar="FRACTION",
                    help="calibrated CI: prior 1-sigma of an unmodelled relative excess path "
                         "(tags read through cartons: 0.2); default 0 = free space")
    lo.add_argument("--wrapped", action="store_true",
                    help="solve tags whose reads lie more than lambda/4 apart on the wrapped "
                         "phase (a grid search of the coherent sum, then a uniqueness test; "
                         "relock.wrapped); default off: its rows are only as good as the "
                         "antenna poses")
    lo.add_argument("--turn-sector-deg", type=float, default=None, metavar="DEG",
                    help="a new phase offset whenever an antenna has turned into another "
                         "sector of this width about its track's first heading (the "
                         "polarisation phase turns with the robot); default 30 (ours), off "
                         "(paper); 360 = one offset per track")
    de = sub.add_parser("demo", help="simulate an S-shaped aperture, localise, print errors")
    de.add_argument("--seed", type=int, default=0)
    de.add_argument("--tags", type=int, default=8)
    de.add_argument("--sigma", type=float, default=0.1, help="phase noise [rad]")
    de.add_argument("--hop", action="store_true", help="hop over 4 ETSI channels")
    de.add_argument("--fuse", default="joint", choices=["kmeans", "exhaustive", "joint"])
    de.add_argument("--compare-fusion", type=int, default=0, metavar="SCENES",
                    help="also compare kmeans / exhaustive / joint over this many scenes")
    de.add_argument("--coverage", type=int, default=0, metavar="TRIALS",
                    help="also measure RMSE/CRLB and CI95 coverage over this many trials")
    im = sub.add_parser("import", help="reader log + TUM trajectory + mounts -> read table",
                        description="A reader log (Impinj Octane, sllurp/LLRP or testbed "
                        "session names, or any CSV with --map), the robot base's TUM trajectory "
                        "and the antenna mounts -> a read table (docs/real-logs.md)")
    im.add_argument("log", help="reader log CSV with a header row (EPC, antenna, timestamp, "
                    "phase, frequency or channel index)")
    im.add_argument("--trajectory", required=True, help="TUM file of the robot base")
    im.add_argument("--mounts", required=True, help="mounts.json with antenna extrinsics "
                    "(python -m relock mounts writes one)")
    im.add_argument("--out", required=True, help="read table (.csv or .parquet); an existing "
                    "file is replaced only if it is a read table")
    im.add_argument("--force", action="store_true",
                    help="overwrite --out even if it is not a read table")
    im.add_argument("--phase-unit", default=None, choices=["rad", "deg", "llrp"],
                    help="unit of the log's phase column: rad, deg, or llrp (4096 per turn, "
                         "as LLRP's ImpinjRFPhaseAngle); default: the unit the column's name "
                         "states (PhaseAngleInRadians, ImpinjRFPhaseAngle), else rad; values "
                         "that do not fit the unit are refused")
    im.add_argument("--phase-sign", default="+1", choices=["+1", "-1", "1"],
                    help="-1 for readers that report -4πd/λ (a phase that falls as the "
                         "tag moves away); default +1")
    im.add_argument("--channel-plan", default=None, metavar="etsi|fcc|FILE",
                    help="channel index -> frequency, for logs with a channel index and no "
                         "frequency: etsi (1..4: 865.7-867.5 MHz), fcc (1..50: 902.75-927.25 "
                         "MHz ascending) or a CSV 'index,frequency_hz' (the reader's own "
                         "table: an FCC reader's hop table is usually in hop order)")
    im.add_argument("--time-offset-s", type=float, default=None, metavar="S",
                    help="t = log time + S [s]; default: 0 when the log and the trajectory "
                         "overlap, else the log's first read at the trajectory's start when "
                         "one clock is epoch time and the other relative (said on stderr)")
    im.add_argument("--map", action="append", default=[], metavar="COLUMN=FIELD",
                    help="read COLUMN as FIELD (repeatable): tag, antenna, time_us, time_ms, "
                         "time_s, phase, phase_rad, phase_deg, phase_llrp, frequency_hz, "
                         "frequency_khz, frequency_mhz, channel_index, tag_seen_count, ignore")
    im.add_argument("--outside", default="error", choices=["error", "drop"],
                    help="reads outside the trajectory's time span: refuse them (error) "
                         "or leave them out (drop)")
    mo = sub.add_parser("mounts", help="antenna heights, tilts and sides -> mounts.json",
                        description="Write mounts.json from each antenna's height, tilt and "
                        "side, in the testbed's conventions (base x forward, y left, z up; "
                        "the antenna frame's +z is its boresight)")
    mo.add_argument("--antenna", action="append", default=[], metavar="ID:height=M,...",
                    help="one antenna (repeatable): ID:height=M[,tilt=DEG][,side=left|right|"
                         "front|back][,yaw=DEG][,x=M][,y=M][,mast=M]; tilt + up, default 0; "
                         "side default left; mast: phase centre from the mast axis towards "
                         "the boresight, default 0.06 m (the testbed robot's)")
    mo.add_argument("--lidar", default=None, metavar="height=M[,x=M]",
                    help="also write the lidar's mount (axes along the base's)")
    mo.add_argument("--out", required=True, help="mounts.json to write; an existing file is "
                    "replaced only if it is a mounts file")
    mo.add_argument("--force", action="store_true",
                    help="overwrite --out even if it is not a mounts file")
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit code (SIGTERM: clean-up as on Ctrl-C, exit 143)."""
    with handle_signals():
        return _main(argv)


def _main(argv: list[str] | None) -> int:
    args = _parser().parse_args(argv)

    try:
        if args.cmd == "locate":
            return _locate(args)
        if args.cmd == "demo":
            return _demo(args)
        if args.cmd == "import":
            return _import(args)
        if args.cmd == "mounts":
            return _mounts(args)
    except KeyboardInterrupt as exc:
        print(f"relock: {'terminated' if isinstance(exc, Terminated) else 'interrupted'}",
              file=sys.stderr)
        return 143 if isinstance(exc, Terminated) else 130
    except OutputFileError as exc:
        print(f"relock: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (ReadTableError, LocateError) as exc:
        _error(str(exc))
        return EXIT_BAD_INPUT
    except OSError as exc:
        _error(f"{exc.filename or ''}: {exc.strerror or exc}")
        return EXIT_BAD_INPUT
    return EXIT_BAD_INPUT


def _error(message: str) -> None:
    """One stderr line, whatever the message quotes (control characters escaped, cut)."""
    print(f"relock: {one_line(message, 1000)}", file=sys.stderr)


def _locate(args: argparse.Namespace) -> int:
    check_output(args.out, columns=ESTIMATE_COLUMNS, kind="an estimates table",
                 inputs=[args.reads] + ([args.truth] if args.truth else []), force=args.force)
    ci_method = args.ci_method or method_defaults(args.method)[1]
    if args.path_scale_sigma and ci_method != "calibrated":
        raise LocateError(f"--path-scale-sigma {args.path_scale_sigma}: needs the calibrated "
                          "CI (--method ours, or --ci-method calibrated)")
    if args.tag_z is not None and not (np.isfinite(args.tag_z) and abs(args.tag_z) <= 1e4):
        raise LocateError(f"--tag-z {args.tag_z}: allowed: a finite height in metres")
    no_floor = args.floor_z is not None and np.isnan(args.floor_z)
    floor = None if no_floor else args.floor_z
    for flag, v in (("--floor-z", floor), ("--tag-z", args.tag_z)):
        if v is not None and args.method == "paper":
            raise LocateError(f"{flag}: the paper's method has no such prior (it knows only "
                              "the half-space, --tag-side); allowed with --method ours")
    cfg = LocateConfig(floor_auto=not no_floor)
    if args.turn_sector_deg is not None:

        try:
            unwrap = UnwrapConfig(turn_sector_deg=args.turn_sector_deg)
        except ValueError as exc:
            raise LocateError(f"--turn-sector-deg {args.turn_sector_deg}: {exc}") from None
        cfg = dataclasses.replace(cfg, unwrap=unwrap)
    cfg = dataclasses.replace(cfg, path_scale_sigma=args.path_scale_sigma)
    if args.wrapped:
        if args.method == "paper":
            raise LocateError("--wrapped: the paper's method has no wrapped-phase path; "
                              "allowed with --method ours")
        cfg = dataclasses.replace(cfg, wrapped=dataclasses.replace(cfg.wrapped, enabled=True))
    truth = None
    if args.truth:
        try:
            truth = read_truth(args.truth)
        except DatasetError as exc:
            raise LocateError(str(exc)) from None
    table = read_read_table(args.reads)
    if len(table) == 0:
        raise LocateError(f"{args.reads}: no reads (a header only); allowed: at least one read")
    assert args.method in METHODS
    t0 = time.perf_counter()
    est = locate(table, method=args.method, fuse=args.fuse, ci_threshold_m=args.ci_threshold,
                 ci_method=args.ci_method, config=cfg, tag_side=args.tag_side,
                 floor_z_m=floor, tag_z_m=args.tag_z)
    if args.method == "ours":
        args.floor_used = resolve_floor(dataclasses.replace(cfg, floor_z_m=floor,
                                                            tag_z_m=args.tag_z), table).floor_z_m
    dt = time.perf_counter() - t0
    write_estimates(args.out, est)
    _report(args, table, est, truth, dt)
    return 0


def _report(args: argparse.Namespace, table: ReadTable, est: EstimateTable,
            truth: dict[str, np.ndarray] | None, dt: float) -> None:
    """The summary, a count per status, the hints and (``--truth``) the score, on stdout."""
    per_ant = est.antenna != "fused"
    fused = ~per_ant
    n_tags = np.unique(est.tag).size
    rel = est.reliable
    print(f"relock: {len(table)} reads, {n_tags} tags -> {args.out} "
          f"({int(rel[per_ant].sum())}/{int(per_ant.sum())} per-antenna and "
          f"{int(rel[fused].sum())}/{int(fused.sum())} fused estimates reliable; "
          f"method {args.method}; {dt * 1e3:.0f} ms)")
    fl = getattr(args, "floor_used", None)
    if args.method == "ours" and args.floor_z is None and args.tag_z is None:
        print("floor: " + ("z = 0 assumed (every antenna is above it; --floor-z M to set it, "
                           "--floor-z none for no floor)" if fl is not None else
                           "none (an antenna at or below z = 0; --floor-z M to set it)"))
    for label, is_fused in (("per-antenna", False), ("fused", True)):
        c = status_counts(est, is_fused)
        if c:
            print(f"status, {label}: " + ", ".join(f"{k} {v}" for k, v in c.items()))
    for h in hints(table, est, tag_side=args.tag_side, floor_z_m=fl,
                   tag_z_m=args.tag_z, ci_threshold_m=args.ci_threshold):
        print(f"hint: {h}")
    if truth is not None:
        for line in truth_lines(est, truth):
            print(line)


def _demo(args: argparse.Namespace) -> int:
    sc = make_scene(args.seed, n_tags=args.tags, sigma_rad=args.sigma, hop=args.hop)
    t0 = time.perf_counter()
    est = locate(sc.table, fuse=args.fuse)
    dt = time.perf_counter() - t0
    err, ci, rel = errors(est, sc)
    print(f"relock demo: seed {args.seed}, S-shaped aperture 4 m x 0.4 m, 4 tilted antennas, "
          f"{len(sc.table)} reads, sigma {args.sigma} rad, "
          f"{'4-channel hopping' if args.hop else '866.9 MHz'}, fusion '{args.fuse}'")
    print(f"{'tag':6} {'x':>6} {'y':>6} {'z':>6} | {'err [cm]':>8} {'ci_x':>6} {'ci_y':>6} "
          f"{'ci_z':>6} [cm] reliable  antennas")
    for i, tid in enumerate(sc.tag_ids):
        rows = (est.tag == tid) & (est.antenna != "fused")
        ants = ",".join(f"{a}{'*' if r else ''}" for a, r in
                        zip(est.antenna[rows], est.reliable[rows]))
        e = np.linalg.norm(err[i]) * 100
        x, y, z = sc.tags_xyz_m[i]
        print(f"{tid:6} {x:6.2f} {y:6.2f} {z:6.2f} | {e:8.2f} "
              + " ".join(f"{c * 100:6.2f}" if np.isfinite(c) else f"{'inf':>6}" for c in ci[i])
              + f"      {'yes' if rel[i] else 'no ':3}  {ants}")
    e3 = np.linalg.norm(err, axis=1)
    cover = np.mean(np.abs(err[rel]) <= ci[rel], axis=0) if rel.any() else np.full(3, np.nan)
    print(f"summary: {int(rel.sum())}/{len(sc.tag_ids)} tags reliable; 3D error of reliable "
          f"tags mean {np.nanmean(e3[rel]) * 100 if rel.any() else np.nan:.2f} cm, "
          f"max {np.nanmax(e3[rel]) * 100 if rel.any() else np.nan:.2f} cm; "
          f"|err| <= CI95 per axis {np.round(cover * 100).astype(int).tolist()} %; "
          f"localised in {dt * 1e3:.0f} ms ('*' = reliable per-antenna estimate)")
    if args.compare_fusion:
        for hs in (True, False):
            res = fusion_study(args.seed, n_scenes=args.compare_fusion, sigma_rad=args.sigma,
                               halfspace=hs)
            print(f"fusion over {args.compare_fusion} scenes x 20 tags, "
                  + ("each antenna reads only its tilt's half-space:" if hs else
                     "antennas also read tags on the other side of their height:"))
            for m, r in res.items():
                print(f"  {m:10}: {int(r['fused'])} tags, 3D error mean "
                      f"{r['mean_m'] * 100:.3f} cm, median {r['median_m'] * 100:.3f} cm, "
                      f"p90 {r['p90_m'] * 100:.3f} cm, >10 cm {r['over_10cm'] * 100:.1f} %; "
                      f"reliable {int(r['reliable'])}")
    if args.coverage:
        c = coverage_study(args.coverage, seed=args.seed, sigma_rad=args.sigma)
        rx = np.round(np.asarray(c["rmse_over_crlb_xyz"]), 3).tolist()
        cov = np.round(np.asarray(c["coverage_xyz"]) * 100, 1).tolist()
        print(f"coverage over {args.coverage} trials (sigma {args.sigma} rad): RMSE/CRLB "
              f"{c['rmse_over_crlb']:.3f} (x,y,z {rx}); CI95 covers truth x,y,z {cov} %; "
              f"status ok {c['ok_fraction'] * 100:.1f} %")
    return 0


def _import(args: argparse.Namespace) -> int:
    column_map: dict[str, str] = {}
    for item in args.map:
        column, eq, field = item.rpartition("=")
        if not eq or not column or not field:
            raise ImportLogError(f"--map {item!r}: allowed: COLUMN=FIELD, e.g. --map "
                                 "'Tag ID=tag'")
        if column in column_map:
            raise ImportLogError(f"--map {item!r}: column {column!r} mapped twice; allowed: "
                                 "each column once")
        column_map[column] = field.strip().lower()
    inputs = [args.log, args.trajectory, args.mounts]
    plan = None
    if args.channel_plan is not None:
        if args.channel_plan.strip().lower() not in ("etsi", "fcc"):
            inputs.append(args.channel_plan)
        plan = channel_plan(args.channel_plan)
    check_output(args.out, columns=READ_COLUMNS, kind="a read table", inputs=inputs,
                 force=args.force)
    table = import_impinj(args.log, args.trajectory, args.mounts, phase_unit=args.phase_unit,
                          phase_sign=-1.0 if args.phase_sign == "-1" else 1.0,
                          channel_plan_hz=plan, time_offset_s=args.time_offset_s,
                          outside=args.outside, column_map=column_map, note=_error)
    write_read_table(args.out, table)
    n_tags = np.unique(table.tag).size
    n_ant = np.unique(table.antenna).size
    print(f"relock: {len(table)} reads ({n_tags} tags, {n_ant} antennas, t "
          f"{float(table.t_s.min()):.6f}-{float(table.t_s.max()):.6f} s) -> {args.out}")
    return 0


def _mounts(args: argparse.Namespace) -> int:
    content = mounts.build(args.antenna, args.lidar)
    force = args.force or (os.path.isfile(args.out) and mounts.is_mounts_file(args.out))
    check_output(args.out, columns=(), kind="a mounts file", force=force)
    mounts.write_mounts(args.out, content)
    for line in mounts.summary(content):
        print(line)
    print(f"relock: {len(content['antennas'])} antennas"
          f"{' and the lidar' if 'lidar' in content else ''} -> {args.out}")
    return 0
