"""The `testbed` command line.

    testbed run [SCENARIO] --out DIR        the whole loop, tables, report.json, plots, .rrd
    testbed simulate [SCENARIO] --out DIR   world + motion + reader files only
    testbed slam DIR                        SLAM on a simulated DIR; prints ATE/RPE
    testbed campaign [--out DIR]            every lab replica; Tables I-VI beside the paper's
    testbed scenarios                       the built-in scenarios
    testbed regress [--update]              fast regression subset against the baseline
    testbed procgen --seed N --out F.toml   a procedural warehouse layout as a scenario file

Bad input (unknown scenario, bad override, unwritable directory) prints one line on stderr
and exits with status 2; nothing half-written is left behind. `--out DIR` takes a new or
empty folder or an earlier output of the same command (`--force` for any other folder: its
files are kept, those of the names the command writes replaced); see `sim.outputs.outdir`.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

import scenarios
from scenarios.loader import ALIASES
from sim.clihelp import HelpFormatter, add_version, examples
from sim.outputs import diagnosis, evaluation, outdir, paper_tables, report
from sim.progress import fmt_duration

#: Exit status for bad input / a failed run, and for a detected regression.
EXIT_ERROR = 2
EXIT_REGRESSION = 1

#: Where `testbed regress` finds the committed baseline (relative to the repository root).
BASELINE = Path(__file__).resolve().parent.parent / "benchmarks" / "baseline" / "regression.json"


#: Packages whose own exception types (ValueError / RuntimeError / OSError subclasses, one
#: type per module by house rule) mean bad input or an unusable run, not a bug.
_PROJECT = ("sim", "relock", "slam", "scenarios")


def _is_user_error(exc: BaseException) -> bool:
    """Bad input or an unwritable output: reported in one line, without a traceback."""
    if isinstance(exc, OSError):
        return True
    root = type(exc).__module__.split(".")[0]
    return root in _PROJECT and isinstance(exc, ValueError | RuntimeError)


def _message(exc: BaseException) -> str:
    if isinstance(exc, OSError) and not type(exc).__module__.startswith(("sim", "relock", "slam")):
        where = f" {exc.filename}" if getattr(exc, "filename", None) else ""
        return f"cannot write or read{where}: {exc.strerror or exc}"
    return " ".join(str(exc).split()) or type(exc).__name__


def _add_common(p: argparse.ArgumentParser, *, scenario: bool = True) -> None:
    if scenario:
        p.add_argument("scenario", nargs="?", default=None,
                       help="built-in name or TOML path (default: the built-in default)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", dest="overrides",
                   help="override a scenario field: dotted key, TOML value, a bare word as a "
                        "string, null for none (repeatable), e.g. --set duration_s=10 "
                        "--set robot.speed_mps=0.1")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")


_OUT_HELP = ("run directory: a new or empty folder, or an earlier output of this command "
             "(replaced atomically; files you added there are kept)")
_FORCE_HELP = ("write into a non-empty folder that is not an earlier output of this command: "
               "its files are kept, those of the names this command writes are replaced")


def _scenario_inputs(names: list[str | None]) -> list[str]:
    """The scenario arguments that are files (an output may neither be nor hold them)."""
    return [n for n in names if n and os.path.exists(n)]


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="testbed", formatter_class=HelpFormatter,
        description="ReLock Testbed: a simulated RFID inventory robot scored against ground\n"
                    "truth. `testbed COMMAND -h` for a command's options.",
        epilog=examples(
            "testbed scenarios                                 # what is built in",
            "testbed run --out out/default                     # the default scenario",
            "testbed run my_shelf.toml --out out/shelf         # your own scenario file",
            "testbed run warehouse --out out/wh --set robot.speed_mps=0.5",
            "testbed study speed --scenario my_shelf.toml      # how fast can it drive?",
            "testbed campaign --only single_v                  # a replica beside the paper",
            "python -m sim run --out out/default               # the same, as a module"))
    add_version(ap)
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(name: str, help_text: str, *lines: str) -> argparse.ArgumentParser:
        return sub.add_parser(name, help=help_text, description=help_text[:1].upper()
                              + help_text[1:] + ".", formatter_class=HelpFormatter,
                              epilog=examples(*lines) if lines else None)

    p = command("run", "the whole loop: simulate, SLAM, relock, evaluate, report",
                "testbed run --out out/default",
                "testbed run my_shelf.toml --out out/shelf --pose-source gt",
                "testbed run single_v --out out/fast --set robot.speed_mps=0.1",
                "testbed run warehouse --out out/wh --set 'estimator.ci_threshold_m=0.5' "
                "--no-recording")
    _add_common(p)
    p.add_argument("--out", required=True, metavar="DIR", help=_OUT_HELP)
    p.add_argument("--force", action="store_true", help=_FORCE_HELP)
    p.add_argument("--pose-source", choices=("slam", "gt"), default="slam",
                   help="antenna poses from SLAM (default) or ground truth")
    p.add_argument("--ci-threshold", type=float, default=None, metavar="METRES",
                   help="CI95 half-width below which a tag is reliable (default: the "
                        "scenario's estimator.ci_threshold_m, 1.0 unless it says otherwise)")
    p.add_argument("--no-recording", action="store_true", help="skip recording.rrd")

    p = command("simulate", "world, motion and reader; write the simulation files",
                "testbed simulate warehouse --out out/wh_sim",
                "testbed slam out/wh_sim                 # then SLAM on it")
    _add_common(p)
    p.add_argument("--out", required=True, metavar="DIR", help=_OUT_HELP)
    p.add_argument("--force", action="store_true", help=_FORCE_HELP)

    p = command("slam", "SLAM on a simulated run directory; print ATE/RPE",
                "testbed simulate single_v --out out/sv && testbed slam out/sv")
    p.add_argument("dir", metavar="DIR", help="a `testbed simulate` (or `run`) directory")
    p.add_argument("--force", action="store_true",
                   help="replace SLAM files of DIR that no earlier run wrote")

    p = command("campaign", "every lab replica; Tables I-VI beside the paper's",
                "testbed campaign                        # all lab replicas, out/campaign",
                "testbed campaign --only single_v --only side2side_s --pose-source gt")
    _add_common(p, scenario=False)
    p.add_argument("--out", default="out/campaign", metavar="DIR",
                   help="one run directory per replica, written and replaced as a whole "
                        "(default out/campaign)")
    p.add_argument("--force", action="store_true", help=_FORCE_HELP)
    p.add_argument("--pose-source", choices=("slam", "gt"), default="slam",
                   help="antenna poses from SLAM or ground truth")
    p.add_argument("--no-recording", action="store_true", help="skip recording.rrd")
    p.add_argument("--only", action="append", metavar="NAME",
                   help="restrict to these replicas (repeatable; default: every lab replica)")

    command("scenarios", "list the built-in scenarios", "testbed scenarios")

    p = command("regress", "fast end-to-end regression against the baseline",
                "testbed regress", "testbed regress --update   # accept today's figures")
    p.add_argument("--update", action="store_true",
                   help="rewrite the baseline with this run's figures (on purpose)")
    p.add_argument("--baseline", type=Path, default=BASELINE, metavar="PATH",
                   help="the baseline JSON (default: benchmarks/baseline/regression.json)")
    p.add_argument("--force", action="store_true",
                   help="with --update: overwrite a --baseline file that is not a baseline")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")

    for name, (_, help_text) in DELEGATED.items():
        p = sub.add_parser(name, help=help_text, add_help=False)
        p.add_argument("args", nargs=argparse.REMAINDER, help="its own options (-h)")
    return ap


def _cmd_run(a: argparse.Namespace) -> int:
    from sim import testbed  # the loop (MuJoCo, SLAM, relock): only for the commands that run it

    sc = scenarios.load_scenario(a.scenario, scenarios.parse_overrides(a.overrides))
    out = outdir.OutputDir(a.out, testbed.RUN_COMMAND, force=a.force,
                           inputs=_scenario_inputs([a.scenario]))
    rep = testbed.run(sc, out, pose_source=a.pose_source, progress=not a.no_progress,
                      ci_threshold_m=a.ci_threshold, write_recording=not a.no_recording)
    _note_slam_skipped("run", rep.data)
    print(rep.tables)
    peak = rep.data["timing"].get("peak_memory_bytes") or {}
    if peak:
        helper = peak.get("helper")
        print(f"\npeak memory {peak['total'] / 1e9:.2f} GB (this process "
              f"{peak['main'] / 1e9:.2f} GB" + (f", helper {helper / 1e9:.2f} GB)" if helper
                                                 else ")"))
    print(f"\nwrote {rep.out_dir}/ (report.json, tables.txt, tags.csv, plots, "
          f"{'' if a.no_recording else 'recording.rrd, '}trajectories, maps, read tables)")
    return 0


def _note_slam_skipped(command: str, data: dict[str, Any]) -> None:
    """One line on stderr when a run's SLAM was skipped for want of lidar data."""
    why = (data.get("slam") or {}).get("skipped")
    if why:
        print(f"testbed {command}: note: SLAM skipped, antenna poses from wheel odometry "
              f"({why})", file=sys.stderr)


def _cmd_simulate(a: argparse.Namespace) -> int:
    from sim import testbed  # the loop (MuJoCo, SLAM, relock): only for the commands that run it

    sc = scenarios.load_scenario(a.scenario, scenarios.parse_overrides(a.overrides))
    target = outdir.OutputDir(a.out, testbed.SIMULATE_COMMAND, force=a.force,
                              inputs=_scenario_inputs([a.scenario]))
    out = testbed.simulate_to(sc, target, progress=not a.no_progress)
    print(f"wrote {out}/ (reads.csv, reads_gt.csv, tags_truth.csv, trajectory_gt.tum, "
          "odometry.tum, scans.npz, mounts.json, scenario.toml)")
    return 0


def _cmd_slam(a: argparse.Namespace) -> int:
    from sim import testbed  # the loop (MuJoCo, SLAM, relock): only for the commands that run it

    t0 = time.perf_counter()
    err = testbed.slam_dir(a.dir, force=a.force)
    wall = time.perf_counter() - t0
    print(f"wrote {a.dir}/ (trajectory_est.tum, map.pgm, map.yaml, map.ply) in {wall:.1f} s")
    if err:
        print(
            f"ATE RMSE {err['ate_rmse_m'] * 100:.2f} cm (mean {err['ate_mean_m'] * 100:.2f}, "
            f"max {err['ate_max_m'] * 100:.2f}; xy {err['ate_xy_rmse_m'] * 100:.2f} cm), "
            f"heading RMSE {err['heading_rmse_deg']:.3f} deg, "
            f"RPE({err['rpe_delta_s']:.1f} s) {err['rpe_trans_rmse_m'] * 100:.2f} cm, "
            f"{err['n_poses']} poses"
        )
    return 0


def lab_replicas() -> list[str]:
    """Built-in scenarios that replicate the paper's lab campaign.

    Not the warehouse, nor the `real_*` replicas of the real-robot measurements (those run
    at the real robot's speed and belong to `testbed fidelity`).
    """
    return [n for n in scenarios.builtin()
            if "warehouse" not in n.lower() and not n.startswith("real_")]


#: The marker command of `testbed campaign` folders.
CAMPAIGN_COMMAND = "testbed campaign"


def _cmd_campaign(a: argparse.Namespace) -> int:
    from sim import testbed  # the loop (MuJoCo, SLAM, relock): only for the commands that run it

    names = a.only or lab_replicas()
    ov = scenarios.parse_overrides(a.overrides)
    scs = [scenarios.load_scenario(n, ov) for n in names]  # fail fast on a bad name / override
    target = outdir.OutputDir(a.out, CAMPAIGN_COMMAND, force=a.force,
                              inputs=_scenario_inputs(list(names)))
    dirs: list[str] = []  # one safe folder name per replica, whatever its scenario's name
    for sc in scs:
        dirs.append(outdir.safe_name(sc.name, used=[*dirs, "campaign_tables.txt",
                                                   "campaign.json"], fallback="scenario"))
    runs = []
    with target.staged() as d, \
            testbed.Worker(any(testbed.auto_parallel(sc) for sc in scs)) as worker:  # one helper
        total_s, done_s, t0 = sum(float(sc.duration_s) for sc in scs), 0.0, time.perf_counter()
        for k, (sc, sub) in enumerate(zip(scs, dirs)):
            # the campaign's ETA: its wall time so far per simulated second, over what is left
            left_s = (time.perf_counter() - t0) * (total_s - done_s) / done_s if done_s else None
            eta = f", campaign ETA {fmt_duration(left_s)}" if left_s is not None else ""
            print(f"== {sc.name} ({k + 1}/{len(scs)}, {sc.duration_s:.0f} s simulated{eta})",
                  file=sys.stderr)
            done_s += float(sc.duration_s)
            rep = testbed.run(sc, d / sub, pose_source=a.pose_source,
                              progress=not a.no_progress, write_recording=not a.no_recording,
                              parallel=worker)
            _note_slam_skipped("campaign", rep.data)
            runs.append(testbed.summary(rep.data))
        heads = diagnosis.headline_rows([(r.name, r.report["summary"]) for r in runs
                                         if r.report.get("summary")])
        text = evaluation.tables_text(runs)
        print(heads + "\n\n" + text if heads else text)
        quiet = evaluation.tables_text(runs, timing=False)
        outdir.atomic_write_text(d / "campaign_tables.txt",
                                 (heads + "\n\n" + quiet if heads else quiet) + "\n")
        report.write_report(d / "campaign.json", {
            "runs": {sub: r.report for sub, r in zip(dirs, runs)},
        })
    print(f"\nwrote {target.path}/ (one run directory per replica: {', '.join(dirs)}; "
          "campaign_tables.txt, campaign.json)")
    return 0


def _cmd_scenarios(a: argparse.Namespace) -> int:
    rows = []
    for name in scenarios.builtin():
        try:
            sc = scenarios.load(name)
            exp = paper_tables.experiment_of(name)
            n_tags = len(scenarios.tag_layout(sc, np.random.default_rng(0)).ids)
            rows.append((name, f"{sc.duration_s:.0f} s", f"{n_tags} tags",
                         f"{exp[0]} \"{exp[1]}\"" if exp else "—", sc.description))
        except Exception as exc:  # a broken built-in is listed, not fatal
            rows.append((name, "?", "?", "?", f"(does not load: {_message(exc)})"))
    default = scenarios.DEFAULT
    w = [max(len(r[k]) for r in rows) for k in range(4)] if rows else [0] * 4
    print(f"built-in scenarios ('{default}' = {_default_name()}):")
    for r in rows:
        print("  " + "  ".join(r[k].ljust(w[k]) for k in range(4)) + "  " + r[4])
    return 0


def _default_name() -> str:
    return ALIASES.get(scenarios.DEFAULT, scenarios.DEFAULT)


def _cmd_regress(a: argparse.Namespace) -> int:
    from sim import testbed  # the loop (MuJoCo, SLAM, relock): only for the commands that run it

    ok, text = testbed.regress(a.baseline, update=a.update, progress=not a.no_progress,
                               force=a.force)
    print(text)
    return 0 if ok else EXIT_REGRESSION


COMMANDS = {
    "run": _cmd_run, "simulate": _cmd_simulate, "slam": _cmd_slam, "campaign": _cmd_campaign,
    "scenarios": _cmd_scenarios, "regress": _cmd_regress,
}


#: Subcommands with a command line of their own: name -> (module, help).
DELEGATED = {
    "study": ("sim.studies", "the paper's studies as resumable sweeps (testbed study -h)"),
    "policies": ("sim.policies", "evaluate route policies side by side (testbed policies -h)"),
    "procgen": ("sim.procgen", "write a procedural warehouse layout as a scenario file "
                "(testbed procgen -h)"),
    "fidelity": ("sim.studies.fidelity",
                 "simulated vs real-robot statistics (testbed fidelity -h)"),
    "reader-server": ("sim.llrp.cli", "the simulated reader over LLRP on TCP "
                      "(testbed reader-server -h)"),
}


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `testbed` console script; returns the exit status.

    SIGTERM is handled as Ctrl-C is (temporaries removed, exit 143) while it runs.
    """
    with outdir.handle_signals():
        return _main(argv)


def _main(argv: list[str] | None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    command = argv[0] if argv else ""
    try:
        if command in DELEGATED:
            module = importlib.import_module(DELEGATED[command][0])
            return int(module.cli_main(argv[1:]))
        args = build_parser().parse_args(argv)
        try:
            return COMMANDS[args.command](args)
        except Exception as exc:
            if not _is_user_error(exc):
                raise
            print(f"testbed {args.command}: {_message(exc)}", file=sys.stderr)
            return EXIT_ERROR
    except KeyboardInterrupt as exc:
        what = "terminated" if isinstance(exc, outdir.Terminated) else "interrupted"
        print(f"testbed {command}: {what}", file=sys.stderr)
        return outdir.exit_status(exc)


if __name__ == "__main__":
    raise SystemExit(main())
