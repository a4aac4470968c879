"""The env versions' reward weights against what the issue scores: reliable tags.

    python benchmarks/reward_versions.py [--layouts 1000000-1000013] [--weights K=W,...]

Runs the scripted routes (straight, V, S, lawnmower, the planner) and three probes on
`relock/Procgen-v1` training layouts (seeds of `sim.envs.procgen.TRAIN_LAYOUTS`, never the
held-out 2000-2019), fast fidelity, 180 s each, and keeps every episode's reward terms
unweighted (each info term over its v1 weight; the episodes do not depend on the weights).
The probes: ``crash@20`` and ``crash@120`` drive straight, then turn left into the aisle's
side and on (a collision ends the episode); ``slow`` drives straight at 65 % speed.

Printed: per route the mean reliable tags, per metre, the unweighted log-det and energy
sums, collisions and the mean return under each version of `REWARD_WEIGHTS` (and every
``--weights`` set, completed from v2's); then per weight set: the routes by mean return,
the share of (layout, route pair) with different reliable counts whose returns order the
same way, and the share of colliding episodes whose return is below that of every
non-colliding route on their layout.
"""

from __future__ import annotations

import argparse
import itertools
import sys
from typing import Any

import numpy as np

import sim  # noqa: F401  (registers the relock envs)
from sim.envs.config import REWARD_WEIGHTS, RewardWeights
from sim.envs.reward import REWARD_KEYS
from sim.policies.env_factory import make_env
from sim.policies.evaluate import make_policy

ROUTES = ("straight", "v", "s", "lawnmower", "planner")
PROBES = ("crash@20", "crash@120", "slow")
FIELDS = ("newly_reliable", "logdet", "time", "energy", "collision")


class Crash:
    """Straight until `t_turn_s`, a full left turn for 5 s, then straight on."""

    def __init__(self, t_turn_s: float) -> None:
        self.t_turn_s = t_turn_s
        self.name = f"crash@{t_turn_s:g}"
        self.straight = make_policy("straight")

    def reset(self, env: Any, info: dict[str, Any]) -> None:
        self.straight.reset(env, info)

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        t = info["t_s"]
        if t < self.t_turn_s:
            return self.straight.act(obs, info)
        return np.array([0.3, 1.0] if t < self.t_turn_s + 5 else [1.0, 0.0], np.float32)


class Slow:
    """Straight ahead at (a + 1) / 2 of full speed (a = 0.3: 65 %)."""

    name = "slow"

    def reset(self, env: Any, info: dict[str, Any]) -> None:
        pass

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        return np.array([0.3, 0.0], np.float32)


def policy(name: str) -> Any:
    if name.startswith("crash@"):
        return Crash(float(name[6:]))
    return Slow() if name == "slow" else make_policy(name)


def episode(env: Any, name: str, layout: int) -> dict[str, Any]:
    """One episode's reliable tags, distance and unweighted term sums (5,) in `FIELDS`
    order (the costs positive; the reliable term sums to the final reliable count)."""
    w1 = REWARD_WEIGHTS[1]
    pol = policy(name)
    obs, info = env.reset(seed=layout)
    pol.reset(env, info)
    sign = np.array([1.0, 1.0, -1.0, -1.0, -1.0])  # the costs' terms are negative
    raw = np.zeros(5)
    while True:
        obs, _, term, trunc, info = env.step(pol.act(obs, info))
        raw += sign * [info[k] / getattr(w1, f) for k, f in zip(REWARD_KEYS, FIELDS, strict=True)]
        if term or trunc:
            break
    return {"n_reliable": int(info["n_reliable"]), "dist_m": float(info["distance_m"]),
            "raw": raw}


def ret(e: dict[str, Any], w: RewardWeights) -> float:
    r = e["raw"]
    return float(w.newly_reliable * r[0] + w.logdet * r[1] - w.time * r[2] - w.energy * r[3]
                 - w.collision * r[4])


def weight_sets(texts: list[str]) -> dict[str, RewardWeights]:
    out = {f"v{v}": w for v, w in REWARD_WEIGHTS.items()}
    for text in texts:
        kv = dict(item.split("=") for item in text.split(","))
        out[text] = REWARD_WEIGHTS[2].model_copy(update={k: float(v) for k, v in kv.items()})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--layouts", default="1000000-1000013", metavar="A-B")
    ap.add_argument("--weights", action="append", default=[], metavar="K=W[,K=W]",
                    help="a candidate weight set, completed from v2's (repeatable)")
    a = ap.parse_args(argv)
    lo, _, hi = a.layouts.partition("-")
    layouts = list(range(int(lo), int(hi or lo) + 1))
    if not set(layouts) <= set(range(1_000_000, 2_000_000)):
        print("reward_versions: --layouts must lie in the training range 1000000-1999999",
              file=sys.stderr)
        return 2
    sets = weight_sets(a.weights)
    env = make_env("procgen")
    names = (*ROUTES, *PROBES)
    eps: dict[tuple[str, int], dict[str, Any]] = {}
    for layout in layouts:
        for name in names:
            eps[name, layout] = e = episode(env, name, layout)
            print(f"  layout {layout} {name:<10} {e['n_reliable']} reliable, "
                  f"{e['dist_m']:.2f} m, collision {int(e['raw'][4])}", file=sys.stderr)
    print(f"{len(layouts)} training layouts {layouts[0]}-{layouts[-1]}, fast fidelity, 180 s")
    print(f"{'route':<10} {'reliable':>8} {'per m':>6} {'log-det':>7} {'energy':>7} "
          f"{'collis.':>7} " + " ".join(f"{k:>10}" for k in sets))
    for name in names:
        es = [eps[name, s] for s in layouts]
        print(f"{name:<10} {np.mean([e['n_reliable'] for e in es]):8.2f} "
              f"{np.mean([e['n_reliable'] / e['dist_m'] for e in es]):6.2f} "
              f"{np.mean([e['raw'][1] for e in es]):7.2f} "
              f"{np.mean([e['raw'][3] for e in es]):7.1f} "
              f"{int(sum(e['raw'][4] for e in es)):7d} "
              + " ".join(f"{np.mean([ret(e, w) for e in es]):10.2f}" for w in sets.values()))
    calm = (*ROUTES, "slow")
    by_rel = sorted(calm, key=lambda n: -np.mean([eps[n, s]["n_reliable"] for s in layouts]))
    print(f"\nby reliable tags: {' > '.join(by_rel)}")
    for key, w in sets.items():
        agree = pairs = 0
        for s in layouts:
            for p, q in itertools.combinations(calm, 2):
                dn = eps[p, s]["n_reliable"] - eps[q, s]["n_reliable"]
                if dn:
                    pairs += 1
                    agree += int(np.sign(dn) == np.sign(ret(eps[p, s], w) - ret(eps[q, s], w)))
        hits = [(eps[c, s], s) for c in PROBES for s in layouts if eps[c, s]["raw"][4] > 0]
        lose = sum(ret(e, w) < min(ret(eps[n, s], w) for n in calm) for e, s in hits)
        order = sorted(calm, key=lambda n: -np.mean([ret(eps[n, s], w) for s in layouts]))
        print(f"{key}: by return {' > '.join(order)}; pairs ordered as their reliable tags "
              f"{agree}/{pairs} ({agree / max(pairs, 1):.0%}); colliding episodes below "
              f"every route {lose}/{len(hits)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
