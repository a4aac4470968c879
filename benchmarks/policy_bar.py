"""How often does a 20-layout evaluation find a route better than straight and V?

    python benchmarks/policy_bar.py RUN [RUN ...] [--policy ppo] [--block 20] [--n 20,40]
        [--draws 20000] [--plot PNG]

Reads the `policies.json` of one or more `testbed policies` runs (the same env, policies
paired by seed; an episode found in two runs must agree, since a seed's episode is the same
on one machine) and asks, for `--policy` against straight and V, the learned policy's bar of
issue 20: per episode, the paired 95 % Student-t interval above zero; per metre, the mean
difference at least zero.

Prints, per block of `--block` consecutive seeds in the order given (e.g. 2000–2019, then
4000–4019), and pooled over all seeds: the mean difference, its interval and wins / ties /
losses against each baseline, and whether the block passes. Then the share of `--draws`
random sets of N of the evaluated seeds (`--n`; drawn without replacement, with
replacement where N is more than half of them) on which the bar holds: how likely an
evaluator's own N layouts are to pass, given what these layouts show. `--plot`: the blocks'
and the pool's intervals per episode against both baselines, one panel per baseline.

A run of `testbed policies --repeats K` pairs each seed's mean over the repeats that the
policy and both baselines played (runs may add repeats to one another's seeds). With two or
more repeats on every seed it also splits one episode's paired variance into the noise's
part and the layouts', and gives the pass share using only each seed's first 1, 2, ... K
repeats.

Example (the five held-out sets of docs/policies.md, each ~4 min at 1 s steps):

    for S in 2000 4000 5000 6000 7000; do testbed policies --scenario procgen-v4 \
        --seeds $S-$((S + 19)) --fidelity fast --policies straight,v,face \
        --ppo assets/policies/ppo_procgen_v4_lanes.zip --reference ppo --out bar_$S; done
    python benchmarks/policy_bar.py bar_*/policies.json --policy ppo
    python benchmarks/policy_bar.py bar_*/policies.json --policy face
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import t as student_t

BASELINES = ("straight", "v")
METRICS = ("n_reliable", "reliable_per_m")


Key = tuple[str, int, int]  # (policy, seed, repeat)


def load_episodes(paths: list[Path]) -> tuple[dict[Key, dict[str, Any]], list[int]]:
    """(policy, seed, repeat) → episode over the runs (repeat 0 where a run has none), and
    the seeds in the order first seen."""
    by: dict[Key, dict[str, Any]] = {}
    order: list[int] = []
    for p in paths:
        try:
            eps = json.loads(p.read_text())["episodes"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ValueError(f"{p}: not the policies.json of testbed policies ({exc})") from None
        for e in eps:
            key = (str(e["policy"]), int(e["seed"]), int(e.get("repeat", 0)))
            old = by.get(key)
            if old is not None and (old["n_reliable"], old["distance_m"]) != \
                    (e["n_reliable"], e["distance_m"]):
                rep = f" repeat {key[2]}" if key[2] else ""
                raise ValueError(f"{p}: {key[0]} on seed {key[1]}{rep} differs from an earlier "
                                 f"run's ({e['n_reliable']} against {old['n_reliable']} "
                                 "reliable): not the same code or machine")
            by[key] = e
            if key[1] not in order:
                order.append(key[1])
    return by, order


def paired(d: np.ndarray) -> tuple[float, float, float]:
    """Mean of the paired differences d (n,) and its 95 % Student-t interval."""
    from sim.policies.evaluate import paired_interval

    return paired_interval(d)


def common_repeats(by: dict[Key, dict[str, Any]], policy: str, seed: int) -> list[int]:
    """The repeats of `seed` that `policy` and every baseline played."""
    reps = [{k for (p, s, k) in by if p == q and s == seed} for q in (policy, *BASELINES)]
    return sorted(set.intersection(*reps))


def differences(by: dict[Key, dict[str, Any]], policy: str, seeds: list[int]
                ) -> dict[tuple[str, str], np.ndarray]:
    """(baseline, metric) → policy − baseline per seed (n,): a seed's mean over the
    repeats all of them played (`testbed policies --repeats`)."""
    reps = {s: common_repeats(by, policy, s) for s in seeds}
    return {(b, m): np.array([np.mean([by[(policy, s, k)][m] - by[(b, s, k)][m]
                                       for k in reps[s]]) for s in seeds], float)
            for b in BASELINES for m in METRICS}


def first_repeats(by: dict[Key, dict[str, Any]], policy: str, seeds: list[int], k: int
                  ) -> dict[Key, dict[str, Any]]:
    """`by` with each seed's first `k` common repeats only (policy and baselines)."""
    keep = {(s, r) for s in seeds for r in common_repeats(by, policy, s)[:k]}
    return {key: e for key, e in by.items() if (key[1], key[2]) in keep}


def variance_split(by: dict[Key, dict[str, Any]], policy: str, seeds: list[int],
                   baseline: str) -> tuple[float, float, float, int]:
    """(total, noise, layout, k): the variance of one episode's paired difference in reliable
    tags (policy − baseline, over all seeds × their first k common repeats, k the fewest any
    seed has, ≥ 2), the noise's part (the mean variance within a seed) and the layouts' (the
    variance of the seeds' means less noise / k)."""
    k = min(len(common_repeats(by, policy, s)) for s in seeds)
    if k < 2 or len(seeds) < 2:
        raise ValueError(f"{policy}: {k} common repeats on some seed; the split needs ≥ 2")
    d = np.array([[by[(policy, s, r)]["n_reliable"] - by[(baseline, s, r)]["n_reliable"]
                   for r in common_repeats(by, policy, s)[:k]] for s in seeds], float)
    noise = float(d.var(axis=1, ddof=1).mean())
    return float(d.var(ddof=1)), noise, float(d.mean(axis=1).var(ddof=1) - noise / k), k


def bar_holds(diff: dict[tuple[str, str], np.ndarray]) -> bool:
    """Per episode the interval above zero, per metre the mean ≥ 0, against every baseline."""
    return all(paired(diff[(b, "n_reliable")])[1] > 0 and diff[(b, "reliable_per_m")].mean()
               >= 0 for b in BASELINES)


def pass_share(diff: dict[tuple[str, str], np.ndarray], n: int, draws: int,
               rng: np.random.Generator) -> float:
    """Share of `draws` random n-subsets of the seeds on which `bar_holds`."""
    size = next(iter(diff.values())).size
    idx = np.stack([rng.choice(size, n, replace=n > size // 2) for _ in range(draws)])
    q = float(student_t.ppf(0.975, n - 1))
    ok = np.ones(draws, bool)
    for b in BASELINES:
        d = diff[(b, "n_reliable")][idx]
        ok &= d.mean(axis=1) - q * d.std(axis=1, ddof=1) / np.sqrt(n) > 0
        ok &= diff[(b, "reliable_per_m")][idx].mean(axis=1) >= 0
    return float(ok.mean())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+", type=Path, help="policies.json of testbed policies")
    ap.add_argument("--policy", default="ppo")
    ap.add_argument("--block", type=int, default=20, help="seeds per block (default 20)")
    ap.add_argument("--n", default="20,40", help="set sizes to resample (default 20,40)")
    ap.add_argument("--draws", type=int, default=20000)
    ap.add_argument("--seed", type=int, default=0, help="the resampling's generator")
    ap.add_argument("--plot", type=Path, default=None, metavar="PNG")
    a = ap.parse_args(argv)
    try:
        sizes = [int(x) for x in a.n.split(",") if x.strip()]
        by, order = load_episodes(a.runs)
        seeds = [s for s in order if common_repeats(by, a.policy, s)]
        if len(seeds) < 2 or a.block < 2 or a.draws < 1 or not sizes or \
                any(not 2 <= n <= 5 * len(seeds) for n in sizes):
            raise ValueError(f"{len(seeds)} seeds with {a.policy}, straight and v; need ≥ 2, "
                             "--block ≥ 2, --draws ≥ 1 and --n in 2..5 × the seeds")
        if a.plot is not None and a.plot.exists():
            raise ValueError(f"--plot {a.plot}: exists; not overwritten")
    except ValueError as exc:
        print(f"policy_bar: {exc}", file=sys.stderr)
        return 2
    blocks = [seeds[i:i + a.block] for i in range(0, len(seeds), a.block)]
    blocks = [b for b in blocks if len(b) >= 2]
    rows: list[tuple[str, dict[tuple[str, str], tuple[float, float, float]], bool]] = []
    for name, ss in [*[(f"{b[0]}–{b[-1]}", b) for b in blocks], ("pooled", seeds)]:
        diff = differences(by, a.policy, ss)
        rows.append((f"{name} ({len(ss)})", {k: paired(v) for k, v in diff.items()},
                     bar_holds(diff)))
    nrep = sorted({len(common_repeats(by, a.policy, s)) for s in seeds})
    span = f"{nrep[0]}" if len(nrep) == 1 else f"{nrep[0]}–{nrep[-1]}"
    each = "" if nrep == [1] else f"; a seed's value: its mean over {span} repeats"
    print(f"{a.policy} minus straight and V, paired by seed (per episode: 95 % interval; "
          f"per metre: mean{each})")
    print(f"{'seeds':<22} {'- straight / ep.':>26} {'/ m':>6} {'- v / ep.':>26} {'/ m':>6}  bar")
    for name, st, ok in rows:
        cells = "".join(f" {st[(b, 'n_reliable')][0]:+6.2f} [{st[(b, 'n_reliable')][1]:+6.2f}, "
                        f"{st[(b, 'n_reliable')][2]:+6.2f}] {st[(b, 'reliable_per_m')][0]:+6.2f}"
                        for b in BASELINES)
        print(f"{name:<22}{cells}  {'pass' if ok else 'no'}")
    rng = np.random.default_rng(a.seed)
    diff = differences(by, a.policy, seeds)
    for n in sizes:
        print(f"random sets of {n} of these {len(seeds)} seeds ({a.draws} draws): the bar "
              f"holds on {pass_share(diff, n, a.draws, rng):.0%}")
    if nrep[0] > 1:
        print("one episode's paired difference in reliable tags, its variance = noise (within "
              "a seed, over its repeats) + layout (between the seeds' means)")
        for b in BASELINES:
            tot, noise, lay, k = variance_split(by, a.policy, seeds, b)
            print(f"  {a.policy} - {b}: {tot:.2f} ≈ {noise:.2f} + {lay:.2f} (first {k} "
                  "repeats of every seed)")
        for k in range(1, nrep[0] + 1):
            sub = first_repeats(by, a.policy, seeds, k)
            dk = differences(sub, a.policy, seeds)
            shares = ", ".join(f"{pass_share(dk, n, a.draws, np.random.default_rng(a.seed)):.0%}"
                               f" of sets of {n}" for n in sizes)
            print(f"  the first {k} repeats: the bar holds on {shares}")
    if a.plot is not None:
        _plot(a.plot, a.policy, rows, "" if nrep == [1] else f"; a seed: its mean over {span} "
              "repeats")
        print(f"wrote {a.plot}")
    return 0


def _plot(path: Path, policy: str,
          rows: list[tuple[str, dict[tuple[str, str], tuple[float, float, float]], bool]],
          note: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 0.5 * len(rows) + 1.6), sharey=True)
    y = np.arange(len(rows))[::-1]
    for ax, b in zip(axes, BASELINES):
        for yi, (name, st, _) in zip(y, rows):
            m, lo, hi = st[(b, "n_reliable")]
            colour = "tab:green" if lo > 0 else "tab:red"
            ax.errorbar(m, yi, xerr=[[m - lo], [hi - m]], fmt="o", color=colour, capsize=3,
                        mfc="black" if name.startswith("pooled") else colour)
        ax.axvline(0.0, color="grey", lw=1)
        ax.set_xlabel(f"{policy} − {b}: reliable tags per episode (95 % CI)")
        ax.grid(alpha=0.3)
    axes[0].set_yticks(y, [r[0] for r in rows])
    fig.suptitle(f"{policy} against straight and V, per set of held-out layouts "
                 f"(green: interval above zero{note})", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    raise SystemExit(main())
