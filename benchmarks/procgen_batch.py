"""The procedural vector env's robots, each on its own layout, in one mixed core against a
core per layout (with one mixed reader batch, and with each core's own readers), in the same
process (interleaved rounds, CPU time).

    python benchmarks/procgen_batch.py [--robots 64] [--steps 100] [--rounds 3]
                                       [--decision-s 0.05] [--training] [--per-reader]
                                       [--no-legs] [--only-mixed]

Three `ProcgenVectorEnv`s of `--robots` robots (seeds 0.. pick the layouts: every robot on
its own): "mixed core" (the default: one `EnvCore` over every robot whatever its layout, each
batched call spanning them all), "core per layout" (``mix_layouts=False``: a core per layout,
their readers in one mixed batch) and "readers per core" (``mix_layouts=False`` and
``ProcgenCores.batch_readers = False``: each core runs its own readers). The same episodes;
all drive straight on at `--decision-s` decisions (default 0.05 s), reset to the same seeds
before every timed round; `--training` draws every episode's layout from PPO's training
range (`sim.envs.procgen.TRAIN_LAYOUTS`: each autoreset builds a new layout, as in
training), else seeds 0.. pick them. `--per-reader` adds "per-reader path": the mixed core
with its reader batch on the per-reader path (`ReaderBatch.fast = False`, the same reads)
instead of its rows in array operations (`ReaderBatch._advance_rows`). `--no-legs` adds
"no kept legs": the mixed core with its reader batch keeping no scatterer-to-tag legs
(`ReaderBatch.leg_pairs_max = 0`: the clutter kernel computes every leg on every call, the
same reads). `--only-mixed` leaves out the two per-layout cores.
Prints the CPU ms per robot-step of each round (and of it the readers' `ReaderBatch.advance`,
the mixed cases) and the ratios of the fastest rounds (the load average at the start and the
end).
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=64)
    ap.add_argument("--steps", type=int, default=100, help="timed steps per round")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--decision-s", type=float, default=0.05)
    ap.add_argument("--training", action="store_true",
                    help="layouts drawn from PPO's training range at every reset")
    ap.add_argument("--per-reader", action="store_true",
                    help="add the mixed core on the readers' per-reader path")
    ap.add_argument("--no-legs", action="store_true",
                    help="add the mixed core without kept scatterer-to-tag legs")
    ap.add_argument("--only-mixed", action="store_true",
                    help="leave out the core-per-layout cases")
    a = ap.parse_args()
    import gymnasium as gym

    from sim.envs import PROCGEN_ID, register_envs
    from sim.envs.procgen import TRAIN_LAYOUTS
    from sim.radio.reader import ReaderBatch

    register_envs()
    n = a.robots
    print("load average at start: {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))
    act = np.tile([1.0, 0.0], (n, 1))
    # (mix layouts, one reader batch, rows path, kept legs)
    cases = {"mixed core": (True, True, True, True)}
    if not a.only_mixed:
        cases["core per layout"] = (False, True, True, True)
        cases["readers per core"] = (False, False, True, True)
    if a.per_reader:
        cases["per-reader path"] = (True, True, False, True)
    if a.no_legs:
        cases["no kept legs"] = (True, True, True, False)
    envs = {}

    def rows_path(env, case: tuple) -> None:  # the reader batch's settings (it may be rebuilt)
        if case[2] and case[3]:
            return  # every batch's defaults
        batch = env.core.reader_batch()
        if batch is not None:
            batch.fast = case[2]
            batch.leg_pairs_max = ReaderBatch.leg_pairs_max if case[3] else 0

    for name, case in cases.items():
        mix, batched = case[0], case[1]
        env = gym.make_vec(PROCGEN_ID, num_envs=n, vectorization_mode="vector_entry_point",
                           decision_period_s=a.decision_s, mix_layouts=mix,
                           layout_seeds=TRAIN_LAYOUTS if a.training else None).unwrapped
        env.core.batch_readers = batched
        env.reset(seed=10_000)
        for _ in range(40):  # warm-up (compiles, first solves), not timed
            rows_path(env, case)
            env.step(act)
        envs[name] = env
    ms: dict[str, list[float]] = {k: [] for k in cases}
    rd: dict[str, list[float]] = {k: [] for k in cases}
    spent = [0.0]
    advance = ReaderBatch.advance

    def timed(self, *args, **kw):  # the readers' CPU time
        c = time.process_time()
        try:
            return advance(self, *args, **kw)
        finally:
            spent[0] += time.process_time() - c

    ReaderBatch.advance = timed  # type: ignore[method-assign]
    for r in range(a.rounds):
        for name, env in envs.items():
            case = cases[name]
            env.reset(seed=100 * r)
            for _ in range(10):
                rows_path(env, case)
                env.step(act)
            spent[0] = 0.0
            c0 = time.process_time()
            for _ in range(a.steps):
                rows_path(env, case)
                env.step(act)
            ms[name].append((time.process_time() - c0) / (a.steps * n) * 1e3)
            rd[name].append(spent[0] / (a.steps * n) * 1e6)
    for name in cases:
        print(f"{name:<18} CPU ms per robot-step: " + " ".join(f"{x:.4f}" for x in ms[name]))
        if cases[name][0]:
            print(f"{'':<18} of it the readers, us: " + " ".join(f"{x:.1f}" for x in rd[name]))
    best = {k: min(v) for k, v in ms.items()}
    for name in cases:
        if name != "mixed core":
            print(f"{name} / mixed core (fastest rounds): "
                  f"{best[name] / best['mixed core']:.2f}x")
    print("load average at end: {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
