"""Does a process that compiles the numba kernels cold give the episodes a cached one gives?

    python benchmarks/cold_cache.py [--layouts 1000001,1000003] [--route straight] [--tol 1e-12]

Makes a new empty numba cache directory, runs the same seeded `relock/Procgen-v1` episodes
(fast fidelity, the scripted route on each training layout, one env reused as
`benchmarks/reward_versions.py` reuses it) in two child processes on it: the first compiles
every kernel (estimator, reader, env), the second loads them from the cache. Printed per
layout: the reliable tags of each, the worst difference of the observations, rewards and
the tracker's final estimates and CIs, and each child's CPU time. Exits 1 if any array
differs by more than `--tol` (NaN patterns must match), 0 if they agree; the cache directory
is removed afterwards (`--keep` keeps it). A cold compile costs ~30-45 s of CPU here, so this
is a check script, not a test; `tests/relock/test_kernels.py` checks the estimator's kernels
alone (`test_a_cold_compile_gives_what_the_cache_gives`).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
ROUTES = ("straight", "v", "s", "lawnmower", "planner")


def child(out: str, layouts: list[int], route: str) -> None:
    """Run the episodes and save each one's arrays to `out` (npz)."""
    import sim  # noqa: F401  (registers the relock envs)
    from sim.policies.env_factory import make_env
    from sim.policies.evaluate import make_policy

    t0 = time.process_time()
    env = make_env("procgen")
    arrays: dict[str, np.ndarray] = {}
    for layout in layouts:
        pol = make_policy(route)
        obs, info = env.reset(seed=layout)
        pol.reset(env, info)
        obs_k, rew_k = [obs], []
        while True:
            obs, r, term, trunc, info = env.step(pol.act(obs, info))
            obs_k.append(obs)
            rew_k.append(r)
            if term or trunc:
                break
        tr = env.unwrapped.tracker
        arrays.update({f"{layout}/obs": np.array(obs_k), f"{layout}/reward": np.array(rew_k),
                       f"{layout}/pos_m": tr.pos_m.copy(), f"{layout}/ci_m": tr.ci_m.copy(),
                       f"{layout}/reliable": np.asarray(tr.reliable).copy(),
                       f"{layout}/n_reliable": np.array(int(info["n_reliable"]))})
    arrays["cpu_s"] = np.array(time.process_time() - t0)
    np.savez(out, **arrays)


def worst(a: np.ndarray, b: np.ndarray) -> float:
    """Largest absolute difference (inf: shapes or NaN patterns differ)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape or not np.array_equal(np.isnan(a), np.isnan(b)):
        return float("inf")
    with np.errstate(invalid="ignore"):
        d = np.where((a == b) | np.isnan(a), 0.0, np.abs(a - b))
    return float(d.max(initial=0.0))


def parse_layouts(text: str) -> list[int] | None:
    try:
        layouts = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        return None
    lo, hi = 1_000_000, 2_000_000
    return layouts if layouts and all(lo <= s < hi for s in layouts) else None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--layouts", default="1000001,1000003", metavar="A,B,...")
    ap.add_argument("--route", default="straight", choices=ROUTES)
    ap.add_argument("--tol", type=float, default=1e-12, help="largest difference allowed")
    ap.add_argument("--keep", action="store_true", help="keep the cache directory")
    ap.add_argument("--child", metavar="OUT", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    layouts = parse_layouts(a.layouts)
    if layouts is None:
        print(f"cold_cache: --layouts {a.layouts!r}: give comma-separated training layouts "
              "in 1000000-1999999", file=sys.stderr)
        return 2
    if a.child:
        child(a.child, layouts, a.route)
        return 0
    if not a.tol >= 0:
        print(f"cold_cache: --tol {a.tol}: must be >= 0", file=sys.stderr)
        return 2
    work = Path(tempfile.mkdtemp(prefix="relock_cold_cache_"))
    cache = work / "numba"
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache),
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    env.pop("RELOCK_BACKEND", None)   # "auto": every kernel compiled
    runs = {}
    try:
        for name in ("cold", "cached"):
            out = work / f"{name}.npz"
            r = subprocess.run([sys.executable, __file__, "--child", str(out), "--layouts",
                                a.layouts, "--route", a.route], env=env, cwd=ROOT)
            if r.returncode:
                print(f"cold_cache: the {name} run failed (exit {r.returncode})",
                      file=sys.stderr)
                return 1
            with np.load(out) as f:
                runs[name] = {k: f[k] for k in f.files}
        n_kernels = len(list(cache.rglob("*.nbi")))
    finally:
        if a.keep:
            print(f"(cache kept in {cache})")
        else:
            shutil.rmtree(work)
    cold, cached = runs["cold"], runs["cached"]
    print(f"procgen layouts {layouts}, route {a.route}, fast fidelity; {n_kernels} kernels "
          f"compiled by the cold run ({float(cold['cpu_s']):.1f} s CPU), loaded by the "
          f"cached one ({float(cached['cpu_s']):.1f} s CPU)")
    print(f"{'layout':>8} {'reliable cold':>13} {'cached':>6} {'obs':>9} {'reward':>9} "
          f"{'pos_m':>9} {'ci_m':>9}")
    bad = 0
    for s in layouts:
        d = {f: worst(cold[f"{s}/{f}"], cached[f"{s}/{f}"])
             for f in ("obs", "reward", "pos_m", "ci_m", "reliable", "n_reliable")}
        bad += sum(v > a.tol for v in d.values())
        print(f"{s:>8} {int(cold[f'{s}/n_reliable']):>13} {int(cached[f'{s}/n_reliable']):>6} "
              + " ".join(f"{d[f]:9.2g}" for f in ("obs", "reward", "pos_m", "ci_m")))
    print("same episodes" if not bad else f"DIFFERENT: {bad} arrays beyond {a.tol:g}")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
