"""Headroom of route choice on procedural layouts: what the best route finds against straight.

    nice -n 15 python benchmarks/route_headroom.py [--seeds 1000000-1000011] [--jobs 2]
        [--fidelity fast] [--quick]

Runs parametrised route families on procedural warehouse layouts (`procgen-v2`, or `--env
procgen-v4`: generator v2's layouts; the seeds
pick the layouts; the default seeds are training layouts, [10^6, 2·10^6)) through the public
entry points (`sim.policies.evaluate.make_env` / `run_episode`), the env's 180 s budget:

- `straight`, `v` (the registered scripted routes);
- lanes: straight at a lateral offset from the start line (left +, the antennas' side), or
  following the left row's face at a clearance, reached at most `max_dev` off the axis;
- a lane change mid-aisle (in towards the face, or out);
- weaving about a lane (amplitude, period);
- slow then full speed, and slow throughout;
- turn-backs: out, turn in place, back along the right row's face (both faces) or the start
  line, and out again (re-passing the left face in another lane);
- with `--only`, the registered policies s, lawnmower, planner and face (the lidar face
  follower, `sim.policies.scripted.FaceFollow`) besides the variants;
- the oracle: per layout, the best of all the variants (an upper bound for a policy that
  picks one variant per layout).

Prints per variant: reliable tags (mean), the paired difference to straight with its 95 %
Student-t interval and wins/ties/losses, reliable tags per metre, CI coverage of the
reliable tags (pooled), collisions; then the oracle and the best variant per layout.
`--quick`: 2 layouts and a handful of variants (a smoke run).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

#: a lane: ("line", l) l [m] left of the start line; ("face", c) / ("right", c): along the
#: left / right row's face with c [m] of clearance between the footprint and the solids
Lane = tuple[str, float]


@dataclass(frozen=True)
class Leg:
    """One leg of a route: driven forwards (+1) or back (−1) along the start axis until the
    along-axis coordinate reaches `until_m` (None: the end of the budget), on `lanes`
    ((from along [m], lane), the last whose `from` is passed applies) plus a weave of
    `weave` (amplitude [m], period [m]) and speed fractions `speeds` ((from along, frac))."""

    direction: int = 1
    until_m: float | None = None
    lanes: tuple[tuple[float, Lane], ...] = ((0.0, ("line", 0.0)),)
    weave: tuple[float, float] = (0.0, 1.0)
    speeds: tuple[tuple[float, float], ...] = ((0.0, 1.0),)


@dataclass(frozen=True)
class RouteSpec:
    name: str
    legs: tuple[Leg, ...] = (Leg(),)
    #: largest heading off the axis [deg] while changing lanes (< 15: one 30° turn sector)
    max_dev_deg: float = 14.0
    #: look-ahead of the lateral loop [m]
    lookahead_m: float = 0.3
    description: str = field(default="", compare=False)


class AisleRoute:
    """A scripted route of `RouteSpec` legs over the env's (v, ω) actions, closed-loop on the
    pose estimate. The lateral room beside the start line (to each row's face, the robot's
    footprint against the scene's solids) is measured once at reset, every 0.1 m along."""

    def __init__(self, spec: RouteSpec) -> None:
        self.spec = spec
        self.name = spec.name

    def reset(self, env: Any, info: dict[str, Any]) -> None:
        from sim.envs.relock_env import as_relock_env

        u = as_relock_env(env)
        self.dt = float(u.cfg.decision_period_s)
        self.max_turn = float(u.cfg.max_turn_rad_s)
        p = np.asarray(info["pose_est"], float)
        self.x0, self.y0, self.yaw0 = float(p[0]), float(p[1]), float(p[2])
        reach = float(u.cfg.max_speed_mps * u.cfg.time_budget_s)
        self.s_grid = np.arange(-0.5, reach + 1.0, 0.1)
        self.free = {+1: self._free(u, +1.0), -1: self._free(u, -1.0)}
        self.leg = 0

    def _free(self, u: Any, side: float) -> np.ndarray:
        """(S,) lateral room [m] to `side` (+1 left) at each `s_grid` point: the largest
        offset whose footprint clearance stays ≥ 0, minimum over ±0.4 m along."""
        fp = u.footprint
        lat = np.arange(0.0, 3.0 + 1e-9, 0.02)
        c, sn = np.cos(self.yaw0), np.sin(self.yaw0)
        s = self.s_grid
        x = self.x0 + s[:, None] * c - side * lat[None, :] * sn
        y = self.y0 + s[:, None] * sn + side * lat[None, :] * c
        ok = fp.clearance_m(np.column_stack([x.ravel(), y.ravel()])).reshape(x.shape) >= 0.0
        blocked = ~ok
        first = np.where(blocked.any(axis=1), np.argmax(blocked, axis=1), lat.size)
        room = lat[np.maximum(first - 1, 0)]
        k = 4  # ±0.4 m
        pad = np.pad(room, k, mode="edge")
        return np.array([pad[i:i + 2 * k + 1].min() for i in range(room.size)])

    def _lane_m(self, leg: Leg, a: float) -> float:
        lane = leg.lanes[0][1]
        for start, ln in leg.lanes:
            if (a >= start) if leg.direction > 0 else (a <= start):
                lane = ln
        kind, val = lane
        if kind == "line":
            target = val
        else:
            side = +1 if kind == "face" else -1
            room = float(np.interp(a, self.s_grid, self.free[side]))
            target = side * max(room - val, 0.0)
        amp, period = leg.weave
        if amp > 0:
            target += amp * np.sin(2 * np.pi * a / period)
        # never closer than 0.05 m of clearance to either face
        hi = float(np.interp(a, self.s_grid, self.free[+1])) - 0.05
        lo = -float(np.interp(a, self.s_grid, self.free[-1])) + 0.05
        return float(np.clip(target, lo, max(hi, lo)))

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        from sim.policies.scripted import wrap_heading

        p = np.asarray(info["pose_est"], float)
        c, sn = np.cos(self.yaw0), np.sin(self.yaw0)
        dx, dy = p[0] - self.x0, p[1] - self.y0
        a, lat = dx * c + dy * sn, -dx * sn + dy * c
        legs = self.spec.legs
        while self.leg + 1 < len(legs):
            leg = legs[self.leg]
            end = leg.until_m
            if end is None or (a < end if leg.direction > 0 else a > end):
                break
            self.leg += 1
        leg = legs[self.leg]
        d = leg.direction
        la = self.spec.lookahead_m
        want = self._lane_m(leg, a + d * la)
        dev = np.arctan2(want - lat, la)  # off the leg's axis, towards the lane (left +)
        cap = np.deg2rad(self.spec.max_dev_deg)
        dev = float(np.clip(dev, -cap, cap))
        base = self.yaw0 if d > 0 else self.yaw0 + np.pi
        psi = base + (dev if d > 0 else -dev)
        err = wrap_heading(psi - p[2])
        om = float(np.clip(err / (self.max_turn * self.dt), -1.0, 1.0))  # deadbeat
        frac = leg.speeds[0][1]
        for start, f in leg.speeds:
            if (a >= start) if d > 0 else (a <= start):
                frac = f
        if abs(err) > 0.35:  # turning round: in place
            frac = 0.0
        return np.array([2.0 * frac - 1.0, om], np.float32)


def variants(quick: bool = False) -> list[RouteSpec]:
    """The route families (`--quick`: a few of them)."""
    L = Leg
    out: list[RouteSpec] = []
    for off in (-0.3, 0.15, 0.3, 0.5):
        out.append(RouteSpec(f"line {off:+.2f}", (L(lanes=((0.0, ("line", off)),)),)))
    for cl in (0.1, 0.25, 0.4):
        out.append(RouteSpec(f"face {cl:.2f}", (L(lanes=((0.0, ("face", cl)),)),)))
        out.append(RouteSpec(f"face {cl:.2f} fast-in", (L(lanes=((0.0, ("face", cl)),)),),
                             max_dev_deg=40.0))
    out.append(RouteSpec("right 0.25", (L(lanes=((0.0, ("right", 0.25)),)),)))
    # a lane change mid-aisle
    out.append(RouteSpec("in at 2.7", (L(lanes=((0.0, ("line", 0.0)), (2.7, ("face", 0.1)))),),
                         max_dev_deg=40.0))
    out.append(RouteSpec("out at 2.7", (L(lanes=((0.0, ("face", 0.1)), (2.7, ("line", 0.0)))),),
                         max_dev_deg=40.0))
    # weaving
    for amp, per in ((0.1, 1.8), (0.2, 1.8), (0.2, 3.6), (0.4, 5.4)):
        out.append(RouteSpec(f"weave {amp:.1f}/{per:.1f}",
                             (L(weave=(amp, per)),), max_dev_deg=40.0))
    out.append(RouteSpec("weave 0.15/2.7 @face 0.25",
                         (L(lanes=((0.0, ("face", 0.25)),), weave=(0.15, 2.7)),),
                         max_dev_deg=40.0))
    # speed profiles
    out.append(RouteSpec("slow 0.5 then full", (L(speeds=((0.0, 0.5), (1.0, 1.0))),)))
    out.append(RouteSpec("slow 0.7", (L(speeds=((0.0, 0.7),)),)))
    out.append(RouteSpec("face 0.1 slow 0.7", (L(lanes=((0.0, ("face", 0.1)),),
                                                  speeds=((0.0, 0.7),)),)))
    # turn-backs
    out.append(RouteSpec("back at 2.5 on right face", (
        L(until_m=2.5), L(direction=-1, lanes=((2.5, ("right", 0.25)),)))))
    out.append(RouteSpec("back at 2.5 on line", (L(until_m=2.5), L(direction=-1))))
    out.append(RouteSpec("repass 1.6: line, back, face", (
        L(until_m=1.6), L(direction=-1, until_m=0.05), L(lanes=((0.0, ("face", 0.1)),)))))
    out.append(RouteSpec("repass 1.6: face, back, line", (
        L(until_m=1.6, lanes=((0.0, ("face", 0.1)),)), L(direction=-1, until_m=0.05),
        L(lanes=((0.0, ("line", 0.0)),)))))
    if quick:
        keep = {"line +0.30", "face 0.10", "in at 2.7", "weave 0.2/1.8", "slow 0.7",
                "back at 2.5 on right face"}
        out = [v for v in out if v.name in keep]
    return out


#: registered policies `--only` also takes (besides straight and v)
REGISTERED = ("s", "lawnmower", "planner", "face")


def _policy(name: str) -> Any:
    from sim.policies.evaluate import make_policy

    for v in variants():
        if v.name == name:
            return AisleRoute(v)
    return make_policy(name)


def _on_layout(env: Any, layout: int) -> Any:
    """`env` (a procgen env) whose every reset plays `layout`, the reset's seed giving only
    the episode's noise streams (reader MAC and noise, phase offsets)."""
    import gymnasium as gym

    class OnLayout(gym.Wrapper):  # type: ignore[type-arg]
        def reset(self, *, seed: int | None = None,
                  options: dict[str, Any] | None = None) -> Any:
            return self.env.reset(seed=seed, options={"layout_seed": layout})

    return OnLayout(env)


Spec = tuple[str, int, str, "int | None", "str | None", str]


def _run(spec: Spec) -> dict[str, Any]:
    """One episode: variant `name` on layout `seed` at `fidelity`; with `noise` set, the
    episode's noise streams are seeded `noise` (layout still `seed`); with `params` (JSON of
    `scenarios.procgen.ProcgenParams` fields), on that generator's layout `seed`, played from
    a scenario file (`scenarios.procgen.toml_text`; the same episode as the procgen env's
    when the parameters are the defaults)."""
    import json
    import tempfile

    from scenarios import procgen
    from sim.policies.evaluate import make_env, run_episode

    name, seed, fidelity, noise, params, env_name = spec
    t0 = time.process_time()
    if params is None:
        env = make_env(env_name, fidelity=fidelity)
        if noise is None:
            r = run_episode(env, _policy(name), seed)
        else:
            r = run_episode(_on_layout(env, seed), _policy(name), noise)
    else:
        p = procgen.params_from_dict(json.loads(params), "--params")
        with tempfile.TemporaryDirectory(prefix="route_headroom_") as d:
            path = os.path.join(d, f"layout_{seed}.toml")
            with open(path, "w", encoding="utf-8") as f:
                f.write(procgen.toml_text(procgen.layout(seed, p), p))
            env = make_env(path, fidelity=fidelity)
        r = run_episode(env, _policy(name), seed if noise is None else noise)
    return {"name": name, "seed": seed, "noise": noise, "reliable": r.n_reliable,
            "covered": r.n_covered, "distance_m": r.distance_m, "collisions": r.collisions,
            "n_tags": r.n_tags, "n_heard": r.n_heard, "cpu_s": time.process_time() - t0}


def student(d: np.ndarray) -> tuple[float, float, float]:
    """(mean, low, high) of the 95 % Student-t interval of the mean of d."""
    from sim.policies.evaluate import paired_interval

    return paired_interval(d)


def table(rows: list[dict[str, Any]], names: Sequence[str], seeds: Sequence[int],
          reference: str = "straight") -> str:
    by = {(r["name"], r["seed"]): r for r in rows}
    ref = np.array([by[reference, s]["reliable"] for s in seeds], float)
    head = (f"{'variant':<30} {'reliable':>8} {'- straight [95 % CI]':>24} {'w/t/l':>8} "
            f"{'per m':>6} {'CI cov.':>7} {'collis.':>7} {'dist':>5}")
    lines = [head, "-" * len(head)]

    def line(label: str, n: np.ndarray, cov: float, coll: int, dist: np.ndarray) -> str:
        m, lo, hi = student(n - ref)
        d = n - ref
        wtl = f"{int((d > 0).sum())}/{int((d == 0).sum())}/{int((d < 0).sum())}"
        per_m = float(np.mean(n / np.maximum(dist, 1e-9)))
        return (f"{label:<30} {n.mean():8.2f} {m:+7.2f} [{lo:+6.2f}, {hi:+6.2f}] {wtl:>8} "
                f"{per_m:6.2f} {cov:6.0f}% {coll:7d} {dist.mean():5.2f}")

    for name in names:
        rs = [by[name, s] for s in seeds]
        n = np.array([r["reliable"] for r in rs], float)
        cov = 100.0 * sum(r["covered"] for r in rs) / max(n.sum(), 1)
        lines.append(line(name, n, cov, sum(r["collisions"] for r in rs),
                          np.array([r["distance_m"] for r in rs])))
    # the oracle: per layout, the best variant without a collision
    best = []
    for s in seeds:
        ok = [by[nm, s] for nm in names if by[nm, s]["collisions"] == 0]
        # ties go to the earlier variant (straight first): the oracle's wins are real ones
        best.append(max(ok, key=lambda r: r["reliable"]))
    n = np.array([r["reliable"] for r in best], float)
    lines.append(line("oracle (best per layout)", n,
                      100.0 * sum(r["covered"] for r in best) / max(n.sum(), 1), 0,
                      np.array([r["distance_m"] for r in best])))
    lines.append("")
    lines.append("per layout: straight, v, oracle and its variant")
    for s, b in zip(seeds, best, strict=True):
        lines.append(f"  {s}: straight {by[reference, s]['reliable']:3d}, v "
                     f"{by['v', s]['reliable']:3d}, oracle {b['reliable']:3d} ({b['name']}); "
                     f"{b['n_heard']} of {b['n_tags']} heard")
    return "\n".join(lines)


def noise_table(rows: list[dict[str, Any]], seeds: Sequence[int], k: int) -> str:
    """Straight on each layout under K + 1 noise seeds: the spread of its reliable count, and
    what picking the best of them gains (the oracle's margin from episode noise alone)."""
    per = {s: [r["reliable"] for r in rows if r["name"] == "straight" and r["seed"] == s
               and (r["noise"] is None or r["noise"] >= 1)] for s in seeds}
    ref = {s: next(r["reliable"] for r in rows if r["name"] == "straight" and r["seed"] == s
                   and r["noise"] is None) for s in seeds}
    sd = np.sqrt(np.mean([np.var(v, ddof=1) for v in per.values()]))
    gain = np.array([max(per[s]) - ref[s] for s in seeds], float)
    m, lo, hi = student(gain)
    lines = ["", f"straight under {k + 1} noise seeds per layout (the layout fixed): "
             f"within-layout std {sd:.2f} reliable tags; best of the {k + 1} minus the "
             f"default seed {m:+.2f} [{lo:+.2f}, {hi:+.2f}]"]
    for s in seeds:
        lines.append(f"  {s}: {' '.join(str(x) for x in per[s])}")
    return "\n".join(lines)


def parse_seeds(text: str) -> list[int]:
    from sim.policies.evaluate import parse_seeds as parse

    return parse(text)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1000000-1000011",
                    help="layouts (default: 12 training layouts)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (at most 2)")
    ap.add_argument("--fidelity", choices=("fast", "full"), default="fast")
    ap.add_argument("--env", choices=("procgen-v2", "procgen-v4"), default="procgen-v2",
                    help="the env whose layouts the seeds pick (procgen-v4: generator v2's "
                         "layouts, v3's reader; default procgen-v2, the study's)")
    ap.add_argument("--only", help="comma-separated variant names (default: all)")
    ap.add_argument("--noise", type=int, default=0, metavar="K",
                    help="also run straight K more times per layout with other noise seeds "
                         "(1..K; the layout fixed): the spread a route change must beat")
    ap.add_argument("--params", metavar="JSON",
                    help='other layout parameters (scenarios.procgen.ProcgenParams fields), '
                         'e.g. \'{"standoff_m": [0.55, 2.3]}\': the layouts of that generator')
    ap.add_argument("--quick", action="store_true", help="2 layouts, a few variants")
    a = ap.parse_args(argv)
    try:
        seeds = parse_seeds(a.seeds)
    except ValueError as exc:
        print(f"route_headroom: {exc}", file=sys.stderr)
        return 2
    if a.quick:
        seeds = seeds[:2]
    if not 1 <= a.jobs <= 2:
        print(f"route_headroom: --jobs {a.jobs}: allowed 1 or 2", file=sys.stderr)
        return 2
    vs = variants(a.quick)
    names = ["straight", "v"] + [v.name for v in vs]
    if a.only:
        want = [n.strip() for n in a.only.split(",") if n.strip()]
        # the registered policies too (`sim.policies.evaluate.make_policy`)
        names += [n for n in REGISTERED if n not in names]
        bad = [n for n in want if n not in names]
        if bad:
            print(f"route_headroom: --only {bad[0]!r}: allowed {', '.join(names)}",
                  file=sys.stderr)
            return 2
        names = ["straight", "v"] + [n for n in want if n not in ("straight", "v")]
    if a.noise < 0:
        print(f"route_headroom: --noise {a.noise}: allowed K >= 0", file=sys.stderr)
        return 2
    params = None
    if a.params is not None:
        import json

        from scenarios import procgen
        from scenarios.loader import ScenarioError

        try:
            data = json.loads(a.params)
            if not isinstance(data, dict):
                raise ValueError(f"{a.params!r} is not a JSON object")
        except ValueError as exc:
            print(f"route_headroom: --params: {exc}", file=sys.stderr)
            return 2
        try:
            procgen.params_from_dict(data, "--params")
        except ScenarioError as exc:
            print(f"route_headroom: {' '.join(str(exc).split())}", file=sys.stderr)
            return 2
        params = json.dumps(data)
    specs: list[Spec] = [(n, s, a.fidelity, None, params, a.env) for s in seeds
                         for n in names]
    specs += [("straight", s, a.fidelity, k, params, a.env) for s in seeds
              for k in range(1, a.noise + 1)]
    t0 = time.perf_counter()
    load0 = os.getloadavg()[0]
    with ProcessPoolExecutor(a.jobs) as ex:
        rows = []
        for i, r in enumerate(ex.map(_run, specs), 1):
            rows.append(r)
            print(f"  {i}/{len(specs)} {r['name']} on {r['seed']}: {r['reliable']} reliable, "
                  f"{r['distance_m']:.2f} m, {r['collisions']} collisions "
                  f"({r['cpu_s']:.1f} s CPU)", file=sys.stderr)
    print(f"route headroom on {a.env} layouts {a.seeds if not a.quick else seeds}"
          + (f" of the generator with {params}" if params else "")
          + f", {a.fidelity} fidelity, 180 s budget")
    main_rows = [r for r in rows if r["noise"] is None]
    print(table(main_rows, names, seeds))
    if a.noise:
        print(noise_table(rows, seeds, a.noise))
    wall = time.perf_counter() - t0
    cpu = sum(r["cpu_s"] for r in rows)
    print(f"\n({len(rows)} episodes, {wall:.0f} s wall, {cpu:.0f} s CPU in the workers; "
          f"1-min load {load0:.1f} -> {os.getloadavg()[0]:.1f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
