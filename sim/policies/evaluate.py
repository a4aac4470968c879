"""Run policies on `RelockEnv` episodes and compare them (`testbed policies`).

Per episode: reliable tags at the end, per metre driven and per second, mean 3D error of the
reliable tags against ground truth, collisions, reads, wall time. Seeds select the episode's
random streams (reader MAC and noise, phase offsets, odometry, lidar); the layout is the
scenario's, except on `procgen` (`relock/Procgen-v1`, `-v2`, `-v3`, `-v4`), where the seed
picks the layout too (`scenarios.procgen.layout(seed)`; v4: `layout(seed, version=2)`), so
policies are paired on the same layouts.

`--repeats K` plays each seed K times: repeat 0 is the seed's own episode, repeat k ≥ 1 the
same layout (the same scenario, on `procgen` the seed's layout through `reset(options=
{"layout_seed": seed})`) under the noise streams of `repeat_seed(seed, k)`. Every policy gets
the same noise seeds, and the paired tables pair a seed's means over its repeats, so a
difference between policies is measured against the layouts' spread, not the episodes'
radio luck.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy.stats import t as student_t

from sim.clihelp import HelpFormatter
from sim.envs.relock_env import as_relock_env
from sim.outputs.outdir import OutputDir, atomic_write_text
from sim.policies import planner, scripted
from sim.policies.base import Env, Policy

# ENV_ALIASES: re-exported, a public name of this module before env_factory
from sim.policies.env_factory import ENV_ALIASES as ENV_ALIASES
from sim.policies.env_factory import PolicyError, make_env
from sim.policies.outputs import EpisodeTrace, write_plot, write_recording
from sim.progress import Bar, fmt_duration


@dataclass(frozen=True)
class EpisodeResult:
    """One episode of one policy."""

    env: str
    policy: str
    seed: int
    steps: int
    time_s: float
    distance_m: float
    n_tags: int
    n_heard: int
    n_reliable: int
    reliable_per_m: float
    reliable_per_s: float
    mean_error_reliable_m: float
    median_error_reliable_m: float
    #: reliable tags whose true position lies inside their CI95 box (all three axes)
    n_covered: int
    collisions: int
    reads: int
    episode_return: float
    wall_s: float
    #: 0: the seed's own episode; k ≥ 1: the same layout under `repeat_seed(seed, k)`'s noise
    repeat: int = 0


def repeat_seed(seed: int, repeat: int) -> int:
    """The reset seed of repeat `repeat` of `seed`: `seed` itself for repeat 0, else a 32-bit
    seed drawn from `numpy.random.SeedSequence([seed, repeat])` (distinct streams for every
    (seed, repeat), the same on every machine)."""
    if repeat == 0:
        return int(seed)
    if repeat < 0 or seed < 0:
        raise PolicyError(f"repeat {repeat} of seed {seed}: expected seed, repeat ≥ 0")
    return int(np.random.SeedSequence([int(seed), int(repeat)]).generate_state(1)[0])


def make_policy(name: str) -> Policy:
    """A policy by name: straight, v, s, lawnmower, face (the lidar face follower), planner,
    or ppo:PATH (stable-baselines3)."""
    table: dict[str, Callable[[], Policy]] = {
        "straight": scripted.Straight, "v": scripted.VRoute, "s": scripted.Slalom,
        "lawnmower": scripted.Lawnmower, "face": scripted.FaceFollow,
        "planner": planner.InfoPlanner}
    if name in table:
        return table[name]()
    if name.startswith("ppo:"):
        # train_ppo on use: `python -m sim.policies.train_ppo` then runs it as __main__
        # without a second copy already imported through this package
        from sim.policies.train_ppo import PPOPolicy

        return PPOPolicy(name[4:])
    raise PolicyError(f"policy {name!r}: allowed {', '.join(table)} or ppo:PATH")


def run_episode(env: Env, policy: Policy, seed: int, env_name: str = "",
                traces: list[EpisodeTrace] | None = None, repeat: int = 0) -> EpisodeResult:
    """Run one episode to termination or truncation; returns its scores (and appends its
    `sim.policies.outputs.EpisodeTrace` to `traces` if given). Repeat k ≥ 1 plays seed's
    layout under `repeat_seed(seed, k)`'s noise (module docstring)."""
    t0 = time.perf_counter()
    if repeat == 0:
        obs, info = env.reset(seed=int(seed))
    else:
        from sim.envs.procgen import ProcgenEnv

        procedural = isinstance(getattr(env, "unwrapped", env), ProcgenEnv)
        obs, info = env.reset(seed=repeat_seed(seed, repeat),
                              options={"layout_seed": int(seed)} if procedural else None)
    policy.reset(env, info)
    ret, steps = 0.0, 0
    rows = [(info["t_s"], *info["pose_gt"], info["distance_m"], info["n_reliable"])]
    while True:
        obs, r, term, trunc, info = env.step(policy.act(obs, info))
        ret += float(r)
        steps += 1
        if traces is not None:
            rows.append((info["t_s"], *info["pose_gt"], info["distance_m"], info["n_reliable"]))
        if term or trunc:
            break
    u = as_relock_env(env)
    pname = policy.name
    if traces is not None:
        h = np.asarray(rows, float)
        tr = u.tracker
        traces.append(EpisodeTrace(
            env=env_name or u.cfg.scenario, policy=pname, seed=int(seed), repeat=int(repeat),
            t_s=h[:, 0],
            pose_gt=h[:, 1:4], distance_m=h[:, 4], n_reliable=h[:, 5].astype(int),
            true_pos_m=np.asarray(u.truth_pos_m, float), est_pos_m=tr.pos_m.copy(),
            ci_m=tr.ci_m.copy(), reliable=tr.reliable.copy()))
    err = u.reliable_errors_m()
    n_cov, _ = u.reliable_coverage()
    n_rel = int(info["n_reliable"])
    dist = float(info["distance_m"])
    t = float(info["t_s"])
    return EpisodeResult(
        env=env_name or u.cfg.scenario, policy=pname,
        seed=int(seed), steps=steps, time_s=t, distance_m=dist, n_tags=int(info["n_tags"]),
        n_heard=int(info["n_heard"]), n_reliable=n_rel,
        reliable_per_m=n_rel / dist if dist > 1e-9 else 0.0,
        reliable_per_s=n_rel / t if t > 0 else 0.0,
        mean_error_reliable_m=float(err.mean()) if err.size else float("nan"),
        median_error_reliable_m=float(np.median(err)) if err.size else float("nan"),
        n_covered=n_cov, collisions=int(u.collisions), reads=int(u.reads_total),
        episode_return=ret,
        wall_s=time.perf_counter() - t0, repeat=int(repeat))


def evaluate(envs: list[str], policies: list[str], seeds: list[int],
             env_options: dict[str, Any] | None = None, progress: bool = True,
             traces: list[EpisodeTrace] | None = None, repeats: int = 1, jobs: int = 1
             ) -> list[EpisodeResult]:
    """Every policy on every env and seed, each seed `repeats` times (`run_episode`'s
    repeats 0..repeats − 1), in that order; with `traces`, each episode's `EpisodeTrace` is
    appended to it. `jobs` > 1 runs the episodes in that many spawned processes (one env
    instance per env name in each); an episode depends only on its env, policy, seed and
    repeat, so the results are the same in any number of processes."""
    if not 1 <= repeats <= MAX_REPEATS:
        raise PolicyError(f"--repeats {repeats}: expected 1..{MAX_REPEATS}")
    if not 1 <= jobs <= MAX_JOBS:
        raise PolicyError(f"--jobs {jobs}: expected 1..{MAX_JOBS}")
    tasks = [(name, pname, s, k) for name in envs for pname in policies for s in seeds
             for k in range(repeats)]
    count = Bar("policies", len(tasks), enabled=False)
    done: list[tuple[EpisodeResult, EpisodeTrace | None]] = []

    def report(res: EpisodeResult) -> None:
        count.update(len(done))
        if progress:
            left = ("" if len(done) == count.total else
                    f", ETA {fmt_duration(count.rate_eta_s())}")
            rep = f" repeat {res.repeat}" if repeats > 1 else ""
            print(f"  {res.env:<10} {res.policy:<10} seed {res.seed}{rep}: {res.n_reliable}/"
                  f"{res.n_tags} reliable, {res.distance_m:.1f} m, "
                  f"{res.collisions} collisions ({res.wall_s:.1f} s; episode "
                  f"{len(done)} of {count.total:.0f}{left})", file=sys.stderr)

    want = traces is not None
    if jobs == 1:
        made: dict[str, Env] = {}
        for task in tasks:
            done.append(_episode(task, env_options or {}, want, made))
            report(done[-1][0])
    else:
        from concurrent.futures import ProcessPoolExecutor, as_completed
        from multiprocessing import get_context

        from sim.studies.engine import thread_env

        slot: list[tuple[EpisodeResult, EpisodeTrace | None] | None] = [None] * len(tasks)
        # one BLAS thread per process, inherited at spawn
        with thread_env(), ProcessPoolExecutor(max_workers=jobs,
                                               mp_context=get_context("spawn")) as pool:
            futures = {pool.submit(_episode, task, env_options or {}, want): i
                       for i, task in enumerate(tasks)}
            for fut in as_completed(futures):
                slot[futures[fut]] = fut.result()
                done.append(fut.result())
                report(done[-1][0])
        done = [x for x in slot if x is not None]
    if traces is not None:
        traces.extend(t for _, t in done if t is not None)
    return [r for r, _ in done]


#: a worker process's env instances, one per env name and options (`_episode`)
_WORKER_ENVS: dict[str, Env] = {}


def _episode(task: tuple[str, str, int, int], env_options: dict[str, Any], want_trace: bool,
             envs: dict[str, Env] | None = None) -> tuple[EpisodeResult, EpisodeTrace | None]:
    """One episode of `evaluate` (name, policy, seed, repeat) on the env of `envs` (made on
    first use; a worker process's own `_WORKER_ENVS` by default)."""
    name, pname, seed, repeat = task
    envs = _WORKER_ENVS if envs is None else envs
    key = json.dumps([name, env_options], sort_keys=True, default=str)
    if key not in envs:
        envs[key] = make_env(name, **env_options)
    out: list[EpisodeTrace] = []
    res = run_episode(envs[key], make_policy(pname), seed, env_name=name,
                      traces=out if want_trace else None, repeat=repeat)
    return res, (out[0] if out else None)


#: the most processes `evaluate` plays episodes in
MAX_JOBS = 64


#: the most repeats per seed `evaluate` plays
MAX_REPEATS = 100


def summary_table(results: list[EpisodeResult]) -> str:
    """Side-by-side means over seeds (reliable: mean ± std), one row per (env, policy);
    CI cov.: share of all the reliable tags (pooled over seeds) inside their CI95 box."""
    head = (f"{'env':<12} {'policy':<10} {'episodes':>8} {'reliable':>13} {'per m':>7} "
            f"{'per s':>7} {'err [m]':>8} {'med err':>8} {'CI cov.':>7} {'collis.':>7} "
            f"{'dist [m]':>8} {'return':>8}")
    lines = [head, "-" * len(head)]
    keys: list[tuple[str, str]] = []
    for r in results:
        if (r.env, r.policy) not in keys:
            keys.append((r.env, r.policy))
    for env, pol in keys:
        rs = [r for r in results if r.env == env and r.policy == pol]
        errs = [r.mean_error_reliable_m for r in rs if np.isfinite(r.mean_error_reliable_m)]
        err = f"{np.mean(errs):8.3f}" if errs else f"{'—':>8}"
        meds = [r.median_error_reliable_m for r in rs if np.isfinite(r.median_error_reliable_m)]
        med = f"{np.mean(meds):8.3f}" if meds else f"{'—':>8}"
        nrel = [r.n_reliable for r in rs]
        cov = (f"{100.0 * sum(r.n_covered for r in rs) / sum(nrel):6.0f}%" if sum(nrel)
               else f"{'—':>7}")
        lines.append(
            f"{env:<12} {pol:<10} {len(rs):>8d} "
            f"{np.mean(nrel):7.1f} ± {np.std(nrel):3.0f} "
            f"{np.mean([r.reliable_per_m for r in rs]):7.2f} "
            f"{np.mean([r.reliable_per_s for r in rs]):7.3f} {err} {med} {cov} "
            f"{sum(r.collisions for r in rs):7d} "
            f"{np.mean([r.distance_m for r in rs]):8.2f} "
            f"{np.mean([r.episode_return for r in rs]):8.2f}")
    return "\n".join(lines)


#: |difference| [reliable tags per metre] counted as a tie (well under one tag over a 5 m
#: episode: the same count over distances that differ by millimetres)
TIE_PER_M = 0.01

#: the paired tables' metrics: EpisodeResult field → (column title, |difference| that ties)
PAIRED_METRICS: dict[str, tuple[str, float]] = {"reliable_per_m": ("per m", TIE_PER_M),
                                                "n_reliable": ("per ep.", 0.0)}


def paired_interval(d: np.ndarray) -> tuple[float, float, float]:
    """(mean, low, high): the mean of paired differences d (n,) and its two-sided 95 %
    Student-t interval (low and high NaN for n < 2)."""
    d = np.asarray(d, float)
    m = float(d.mean())
    if d.size < 2:
        return m, float("nan"), float("nan")
    half = float(student_t.ppf(0.975, d.size - 1) * d.std(ddof=1) / np.sqrt(d.size))
    return m, m - half, m + half


def paired_table(results: list[EpisodeResult], reference: str,
                 metric: str = "reliable_per_m") -> str:
    """Per env, `reference` minus every other policy in `metric` (`PAIRED_METRICS`: reliable
    tags per metre, or per episode), paired by seed (a seed's value: its mean over the
    repeats both policies played): mean difference, its 95 % Student-t interval over the
    seeds (n ≥ 2) and wins / ties / losses. Empty when the reference is missing or no seed
    is shared."""
    title, tie_at = PAIRED_METRICS[metric]
    lines: list[str] = []
    envs = list(dict.fromkeys(r.env for r in results))
    for env in envs:
        ref = {(r.seed, r.repeat): float(getattr(r, metric)) for r in results
               if r.env == env and r.policy == reference}
        if not ref:
            continue
        for pol in dict.fromkeys(r.policy for r in results if r.env == env):
            if pol == reference:
                continue
            other = {(r.seed, r.repeat): float(getattr(r, metric)) for r in results
                     if r.env == env and r.policy == pol}
            both = set(ref) & set(other)
            seeds = sorted({s for s, _ in both})
            if not seeds:
                continue
            d = np.array([np.mean([ref[k] - other[k] for k in both if k[0] == s])
                          for s in seeds])
            n = d.size
            if n >= 2:
                _, low, high = paired_interval(d)
                ci = f"[{low:+6.2f}, {high:+6.2f}]"
            else:
                ci = f"{'—':>16}"
            tie = np.abs(d) <= tie_at
            w, t_, lo = int(np.sum(~tie & (d > 0))), int(np.sum(tie)), int(np.sum(~tie & (d < 0)))
            lines.append(f"{env:<12} {reference + ' - ' + pol:<22} {n:>5d} {d.mean():+8.2f} "
                         f"{ci:>18} {w:>3d}/{t_:d}/{lo:d}")
    if not lines:
        return ""
    head = (f"{'env':<12} {'difference':<22} {'seeds':>5} {title:>8} {'95 % CI':>18} "
            f"{'w/t/l':>7}")
    return "\n".join([head, "-" * len(head), *lines])


def training_steps(policies: list[Policy]) -> set[float]:
    """The env steps [s] the PPO models among `policies` were trained on, where a model's
    sidecar sets one (`env_options.decision_period_s`); models on the env's default step
    add nothing."""
    out: set[float] = set()
    for p in policies:
        meta = getattr(p, "meta", None)
        dt = ((meta or {}).get("env_options") or {}).get("decision_period_s")
        if dt is not None:
            out.add(float(dt))
    return out


def parse_seeds(text: str) -> list[int]:
    """'100,101' or '100-104' or a mix → list of ints."""
    out: list[int] = []
    try:
        for part in text.split(","):
            part = part.strip()
            if "-" in part:
                a, b = part.split("-", 1)
                out.extend(range(int(a), int(b) + 1))
            elif part:
                out.append(int(part))
    except ValueError:
        raise PolicyError(f"--seeds {text!r}: expected e.g. 100,101 or 100-104") from None
    if not out:
        raise PolicyError(f"--seeds {text!r}: no seed given")
    return out


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="testbed policies", formatter_class=HelpFormatter,
        description="Evaluate route policies on held-out seeds: reliable tags per metre and "
                    "per second, mean error of reliable tags, collisions.")
    ap.add_argument("--scenario", action="append", metavar="NAME",
                    help="env alias (lab, warehouse, procgen: the seeds pick procedural "
                         "layouts; lab-v2, warehouse-v2, procgen-v2: the same episodes, v2's "
                         "reward; lab-v3, warehouse-v3, procgen-v3: v2's reward, the reader "
                         "switching ports at round ends; procgen-v4: v3's reward and reader "
                         "on generator v2's layouts, the start lane drawn across the "
                         "aisle), registered id, scenario name "
                         "or file, or procgen:N, procgen:v2:N (repeatable; default: lab and "
                         "warehouse)")
    ap.add_argument("--seeds", default="1000-1002", help="held-out seeds (default 1000-1002)")
    ap.add_argument("--policies", default=",".join(("straight", "v", "s", "lawnmower",
                                                    "planner")),
                    help="comma-separated: straight,v,s,lawnmower,face,planner,ppo:PATH")
    ap.add_argument("--ppo", metavar="PATH",
                    help="also evaluate this trained PPO policy (.zip; its pickled entries are "
                         "replaced, never unpickled, and a file with others is refused)")
    ap.add_argument("--repeats", type=int, default=1, metavar="K",
                    help="play each seed K times: its own episode, then its layout under K − 1 "
                         "other noise seeds (reader, phase offsets, odometry, lidar; the same "
                         "for every policy); the paired tables pair the seeds' means "
                         f"(default 1, at most {MAX_REPEATS})")
    ap.add_argument("--jobs", type=int, default=1, metavar="N",
                    help="play the episodes in N processes (the same results; default 1)")
    ap.add_argument("--budget", type=float, metavar="S", help="time budget per episode [s]")
    ap.add_argument("--fidelity", choices=("fast", "full"), default=None)
    ap.add_argument("--decision-period", type=float, default=None, metavar="S",
                    help="every policy's env step [s] (default: the env's, 1 s; a PPO model "
                         "trained on shorter decisions needs its own, e.g. 0.05)")
    ap.add_argument("--start-jitter-m", type=float, default=None, metavar="M",
                    help="reset noise: start within +-M m along and across the start heading "
                         "(seeded per episode; default: the env's fixed start)")
    ap.add_argument("--start-jitter-deg", type=float, default=None, metavar="DEG",
                    help="reset noise: start heading within +-DEG")
    ap.add_argument("--reference", metavar="POLICY",
                    help="policy the paired differences are taken from (default: planner if "
                         "evaluated, else the first policy)")
    ap.add_argument("--out", metavar="DIR",
                    help="write policies.json, policies.txt, policies.png (paths, reliable tags "
                         "vs metres) and policies.rrd (rerun recording) here: a new or empty "
                         "folder, or an earlier output of this command (replaced atomically; "
                         "files you added there are kept)")
    ap.add_argument("--force", action="store_true",
                    help="write into a non-empty folder that is not an earlier output of this "
                         "command: its files are kept, those of the names written replaced")
    return ap


#: The marker command of `testbed policies --out` folders.
POLICIES_COMMAND = "testbed policies"


def policies_json(res: list[EpisodeResult], seeds: list[int], envs: list[str],
                  pols: list[str], opts: dict[str, Any], repeats: int = 1) -> str:
    """`policies.json`: the episodes and the options; wall-clock seconds only under
    "timing", so the rest is the same for the same seeds."""
    episodes = [{k: v for k, v in asdict(r).items() if k != "wall_s"} for r in res]
    return json.dumps({"episodes": episodes, "seeds": seeds, "repeats": repeats, "envs": envs,
                       "policies": pols, "env_options": opts,
                       "timing": {"episode_wall_s": [r.wall_s for r in res]}},
                      indent=2, default=float) + "\n"


def cli_main(argv: list[str] | None = None) -> int:
    """`testbed policies ...`; returns the exit status (2 on bad input)."""
    a = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    try:
        envs = a.scenario or ["lab", "warehouse"]
        pols = [p.strip() for p in a.policies.split(",") if p.strip()]
        if a.ppo:
            pols.append(f"ppo:{a.ppo}")
        made = [make_policy(p) for p in pols]  # fail fast on a bad name
        names = [m.name for m in made]
        seeds = parse_seeds(a.seeds)
        if not 1 <= a.repeats <= MAX_REPEATS:
            raise PolicyError(f"--repeats {a.repeats}: expected 1..{MAX_REPEATS}")
        if not 1 <= a.jobs <= MAX_JOBS:
            raise PolicyError(f"--jobs {a.jobs}: expected 1..{MAX_JOBS}")
        if a.reference is not None and a.reference not in names:
            raise PolicyError(f"--reference {a.reference!r}: not among the evaluated policies")
        opts: dict[str, Any] = {}
        if a.budget is not None:
            opts["time_budget_s"] = a.budget
        if a.fidelity is not None:
            opts["fidelity"] = a.fidelity
        if a.decision_period is not None:
            if not 0.0 < a.decision_period <= 10.0:
                raise PolicyError(f"--decision-period {a.decision_period:g}: expected a "
                                  "step in (0, 10] s")
            opts["decision_period_s"] = a.decision_period
        else:
            trained = training_steps(made)
            if len(trained) > 1:
                raise PolicyError(f"--ppo models trained on env steps of "
                                  f"{', '.join(f'{t:g}' for t in sorted(trained))} s: "
                                  "evaluate them apart, or pick one with --decision-period")
            if trained:
                opts["decision_period_s"] = trained.pop()
                print(f"testbed policies: every policy steps {opts['decision_period_s']:g} s, "
                      "the PPO model's training step (--decision-period to choose)",
                      file=sys.stderr)
        if a.start_jitter_m is not None:
            opts["start_jitter_m"] = a.start_jitter_m
        if a.start_jitter_deg is not None:
            opts["start_jitter_deg"] = a.start_jitter_deg
        out = None
        if a.out is not None:
            inputs = [p for p in (a.scenario or []) if os.path.exists(p)]
            for p in pols:
                if p.startswith("ppo:"):
                    from sim.policies.train_ppo import meta_path

                    inputs += [p[4:], os.fspath(meta_path(p[4:]))]
            out = OutputDir(a.out, POLICIES_COMMAND, force=a.force, inputs=inputs)
        t0 = time.perf_counter()
        traces: list[EpisodeTrace] | None = [] if out is not None else None
        res = evaluate(envs, pols, seeds, opts, traces=traces, repeats=a.repeats, jobs=a.jobs)
        text = summary_table(res)
        reference = a.reference or ("planner" if "planner" in names else names[0])
        paired = paired_table(res, reference)
        if paired:
            each = (f"; a seed's value: its mean over {a.repeats} repeats" if a.repeats > 1
                    else "")
            text += (f"\n\npaired by seed (reliable tags per metre; w/t/l: seeds the first "
                     f"policy wins / ties / loses{each})\n" + paired)
            text += ("\n\npaired by seed (reliable tags per episode, the same time "
                     "budget)\n" + paired_table(res, reference, "n_reliable"))
        print(text)
        print(f"\n({len(res)} episodes, {time.perf_counter() - t0:.0f} s wall; per m / per s: "
              "reliable tags per metre driven / per second; err / med err: mean / median 3D "
              "error of the reliable tags, averaged over seeds; CI cov.: reliable tags inside "
              "their CI95 on all three axes, pooled)")
        if out is not None:
            with out.staged() as d:
                atomic_write_text(d / "policies.txt", text + "\n")
                atomic_write_text(d / "policies.json", policies_json(res, seeds, envs, pols,
                                                                     opts, a.repeats))
                write_plot(d / "policies.png", traces or [])
                write_recording(d / "policies.rrd", traces or [])
            print(f"wrote {out.path}/policies.txt, policies.json, policies.png, policies.rrd")
        return 0
    except (ValueError, OSError, ImportError) as exc:
        print(f"testbed policies: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
