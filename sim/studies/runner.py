"""Run a named study: build its trials, run them resumably, write CSV, plots and a summary."""

from __future__ import annotations

import argparse
import importlib
import json
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import TypeVar

from pydantic import BaseModel, ValidationError

import scenarios
from sim.clihelp import HelpFormatter, examples
from sim.outputs.outdir import OutputDir, exit_status

from .common import flat_records, write_csv, write_json, write_text
from .engine import ENGINES, EngineError, RunStats, Trial, run_trials
from .lab import testbed_available

#: Study name -> module implementing it (NAME, DESCRIPTION, Config, PRESETS, TRIAL_FN,
#: trials(cfg, seed), run_trial(params, seed), report(cfg, records, out_dir) -> markdown).
MODULES = {
    "trajectory": "sim.studies.trajectory",
    "ci-threshold": "sim.studies.ci_threshold",
    "antennas": "sim.studies.antennas",
    "speed": "sim.studies.speed",
    "density": "sim.studies.density",
}


class StudyError(ValueError):
    """Bad study name, preset or option."""


def study_module(name: str) -> ModuleType:
    if name not in MODULES:
        raise StudyError(f"unknown study {name!r}; available: {', '.join(MODULES)}")
    return importlib.import_module(MODULES[name])


@dataclass(frozen=True)
class StudyResult:
    """Where a study wrote its files and what the engine did."""

    out_dir: Path
    summary_path: Path
    stats: RunStats
    config: BaseModel


def run_study(
    name: str,
    preset: str = "quick",
    out_dir: str | Path | None = None,
    *,
    workers: int = 1,
    engine: str = "local",
    address: str | None = None,
    seed: int = 0,
    config: BaseModel | None = None,
    progress: bool = True,
    force: bool = False,
) -> StudyResult:
    """Run study `name` (preset "quick"/"full", or an explicit Config) into out_dir.

    Files: results.jsonl (one record per trial, resumable), trials.csv (scalars per trial),
    seeds.csv (trial key -> seed), config.json (resolved), study CSVs and PNGs, summary.md.
    out_dir is written in place (so that a killed study resumes): a new or empty folder or
    an earlier output of the same study; any other folder needs `force` (`sim.outputs.outdir`).
    """
    mod = study_module(name)
    if config is None:
        if preset not in mod.PRESETS:
            raise StudyError(f"study {name!r} has no preset {preset!r}; "
                             f"available: {', '.join(mod.PRESETS)}")
        config = mod.PRESETS[preset]
    label = f"{name}-{preset}" + (f"-{config.source}" if hasattr(config, "source") else "")
    out = Path(out_dir) if out_dir is not None else Path("out") / "studies" / label
    target = OutputDir(out, f"testbed study {name}", force=force)
    trials = mod.trials(config, seed)
    fn = mod.trial_fn(config) if hasattr(mod, "trial_fn") else mod.TRIAL_FN
    if getattr(config, "source", "synthetic") == "testbed" or getattr(config, "lab", None):
        if not testbed_available():
            hint = "--set lab=null" if name == "trajectory" else "--source synthetic"
            raise StudyError(f"study {name!r}: testbed runs need sim.testbed, sim.world and "
                             f"sim.radio.reader; use {hint}")
    with target.in_place(STUDY_FILES):
        return _run_study(mod, name, preset, target.path, trials, fn, workers=workers,
                          engine=engine, address=address, seed=seed, config=config,
                          progress=progress)


#: A study's frozen config (each study module's ``Config``).
StudyConfig = TypeVar("StudyConfig", bound=BaseModel)

#: The files every study writes (besides its own CSVs and PNGs).
STUDY_FILES = ("config.json", "seeds.csv", "results.jsonl", "trials.csv", "summary.md")


def _run_study(mod: ModuleType, name: str, preset: str, out: Path, trials: list[Trial], fn: str,
               *, workers: int, engine: str, address: str | None, seed: int,
               config: BaseModel,
               progress: bool) -> StudyResult:
    write_json(out / "config.json", {
        "study": name, "preset": preset, "seed": seed, "engine": engine, "workers": workers,
        "address": address, "trial_fn": fn, "n_trials": len(trials),
        "config": config.model_dump(mode="json"),
        "python": platform.python_version(), "started_utc": time.strftime(
            "%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    })
    write_csv(out / "seeds.csv", [{"key": t.key(fn), "seed": t.seed} for t in trials])
    stats = run_trials(fn, trials, out / "results.jsonl", engine=engine,
                       workers=workers, address=address, progress=progress, label=name)
    write_csv(out / "trials.csv", flat_records(stats.records))
    body = mod.report(config, stats.records, out)
    head = [
        f"# Study `{name}` ({preset})",
        "",
        f"{mod.DESCRIPTION}.",
        "",
        f"Trials: {len(trials)} ({stats.n_run} run now, {stats.n_cached} reused from "
        f"results.jsonl) in {stats.elapsed_s:.1f} s on engine `{engine}` with {workers} "
        f"worker(s); {sum(r.get('elapsed_s', 0.0) for r in stats.records):.0f} s of trial "
        f"time in all; study seed {seed} (trial seeds in seeds.csv, configuration in "
        "config.json).",
        "",
    ]
    summary = out / "summary.md"
    write_text(summary, "\n".join(head) + body + "\n")
    return StudyResult(out, summary, stats, config)


def override(config: StudyConfig, items: list[str]) -> StudyConfig:
    """A copy of a frozen study config with ``KEY=VALUE`` items applied and re-validated:
    the `--set` syntax of every command (`scenarios.parse_override`: dotted key, TOML value,
    a bare word as a string, `null` for none). A field that does not apply to the config's
    source (its `SOURCE_ONLY`: the synthetic aperture under the testbed, the testbed's pose
    source under synthetic apertures) is refused, never ignored."""
    data = config.model_dump(mode="json")
    try:
        ov = scenarios.parse_overrides(items)
        scenarios.apply_overrides(data, ov, root="the config")
    except scenarios.ScenarioError as exc:
        raise StudyError(str(exc)) from None
    new = type(config).model_validate(data)
    only: dict[str, str] = getattr(type(new), "SOURCE_ONLY", {})
    source = getattr(new, "source", None)
    for key in ov:
        need = only.get(key.split(".")[0])
        if need is not None and source != need:
            flag = "--scenario" if key == "scenarios" else f"--set {key}"
            raise StudyError(f"{flag}: applies to --source {need} only; this study runs "
                             f"with source {source!r} (add --source {need}, or leave it out)")
    return new


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="testbed study", formatter_class=HelpFormatter,
        description="Run a study as a resumable sweep: trials in results.jsonl, then CSVs,\n"
                    "plots and summary.md (docs/studies.md). Re-running the same command\n"
                    "resumes; progress with an ETA on stderr.",
        epilog=examples(
            "testbed study speed --scenario my_shelf.toml   # fused robot, calibrated CI",
            "testbed study speed --set antenna=1 --set estimator.ci_method=paper  # Fig 19",
            "testbed study speed --source synthetic --set 'setups=[\"single\"]'",
            "testbed study trajectory --full --workers 2 --out out/studies/traj",
            "testbed study ci-threshold --engine ray --address HOST:6379"))
    p.add_argument("name", choices=list(MODULES), help="study to run")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--quick", dest="preset", action="store_const", const="quick",
                   help="small preset (minutes on 2 cores; default)")
    g.add_argument("--full", dest="preset", action="store_const", const="full",
                   help="the full sweep (hours; not the default)")
    p.set_defaults(preset="quick")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output folder (default out/studies/NAME-PRESET): a new or empty "
                        "folder or an earlier output of the same study; re-running resumes")
    p.add_argument("--force", action="store_true",
                   help="write into a non-empty folder that is not an earlier output of this "
                        "study: its files are kept, those of the names the study writes "
                        "replaced")
    p.add_argument("--workers", type=int, default=2, help="worker processes")
    p.add_argument("--engine", choices=list(ENGINES), default="local",
                   help="local process pool (default), ray, or inline (this process)")
    p.add_argument("--address", default=None, help="Ray cluster HOST:PORT (engine ray)")
    p.add_argument("--seed", type=int, default=0, help="study seed")
    p.add_argument("--source", choices=["testbed", "synthetic"], default=None,
                   help="campaign studies: full testbed simulations or synthetic apertures "
                   "(default: the preset's)")
    p.add_argument("--scenario", dest="scenarios", action="append", default=[],
                   metavar="FILE|NAME", help="speed, density: a scenario to sweep instead of "
                   "the preset's (a TOML file or a built-in name; repeat for several)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field of the preset: dotted key, TOML value, a bare "
                   "word as a string, null for none (as `testbed run --set`), e.g. "
                   "--set iterations=500 --set aperture.rho=0.3")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    return p


def cli_main(argv: list[str]) -> int:
    """`testbed study NAME [--quick|--full] [--out DIR] [--workers N] [--engine local|ray]
    [--address HOST:PORT] [--seed N] [--source testbed|synthetic] [--set KEY=VALUE ...]`;
    returns the exit code."""
    p = _parser()
    try:
        args = p.parse_args(argv)
    except SystemExit as exc:  # argparse already printed the one-line error / help
        return int(exc.code or 0)
    if args.workers < 1:
        print("testbed study: --workers must be >= 1", file=sys.stderr)
        return 2
    if args.address and args.engine != "ray":
        print("testbed study: --address needs --engine ray", file=sys.stderr)
        return 2
    try:
        config = None
        if args.source is not None or args.overrides or args.scenarios:
            base = study_module(args.name).PRESETS[args.preset]
            sets = list(args.overrides)
            if args.source is not None:
                if "source" not in type(base).model_fields:
                    raise StudyError("--source applies to ci-threshold, antennas and speed")
                sets.append(f"source={args.source}")
            if args.scenarios:
                if "scenarios" not in type(base).model_fields:
                    raise StudyError("--scenario applies to " + ", ".join(
                        n for n in MODULES
                        if "scenarios" in study_module(n).Config.model_fields))
                sets.append(f"scenarios={json.dumps(list(args.scenarios))}")  # a TOML array
            config = override(base, sets)
        res = run_study(args.name, args.preset, args.out, workers=args.workers,
                        engine=args.engine, address=args.address, seed=args.seed,
                        config=config, progress=not args.no_progress, force=args.force)
    except ValidationError as exc:
        e = exc.errors()[0]
        where = ".".join(str(x) for x in e["loc"])
        print(f"testbed study {args.name}: config field {where}={e.get('input')!r}: "
              f"{e['msg']}", file=sys.stderr)
        return 2
    except (StudyError, EngineError, OSError) as exc:  # OSError: OutputError, unwritable
        msg = str(exc).splitlines()[0]
        print(f"testbed study {args.name}: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        print(f"testbed study {args.name}: interrupted; finished trials are kept, re-run the "
              "same command to resume", file=sys.stderr)
        return exit_status(exc)
    print(res.summary_path)
    return 0
