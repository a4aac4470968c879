"""The readers' CPU per robot-step of a vector env with the compiled diffuse clutter term's
phase sines and cosines by libm (the kernel before) and by its SIMD pass (now), and with
the readers' channel on numpy (the reference), in one process (interleaved rounds, CPU time).

    python benchmarks/reader_kernel.py [--env procgen|lab|warehouse] [--robots 64]
                                       [--steps 100] [--rounds 3] [--no-numpy]

One env of `--robots` robots (0.05 s decisions, every robot driving straight on, seeds
0.. pick the layouts of `relock/Procgen-v1`), reset to the same seed before each case of
a round, so every case steps the same episodes. Cases: "simd" (`Channel.poly_trig` True,
the default), "libm" (False: `sim.radio.kernels.diffuse_terms` with libm's sin and cos,
as before), "numpy" (every reader's `Channel.compiled` False: the numpy channel terms and
segment walk, set by a wrapper of `ReaderBatch.advance`; the MAC walk and report stay
compiled; the same reads). Prints, per round,
the CPU µs per robot-step of the readers (`ReaderBatch.advance`) and ms of the whole step,
the ratios of the fastest rounds, and the load average at the start and the end.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", choices=("procgen", "lab", "warehouse"), default="procgen")
    ap.add_argument("--robots", type=int, default=64)
    ap.add_argument("--steps", type=int, default=100, help="timed steps per round")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--no-numpy", action="store_true", help="leave out the numpy case")
    a = ap.parse_args()
    if a.robots < 1 or a.steps < 1 or a.rounds < 1:
        print("reader_kernel: --robots, --steps and --rounds must be >= 1", file=sys.stderr)
        return 2
    import gymnasium as gym

    from relock.backend import numba_available
    from sim.envs import LAB_ID, PROCGEN_ID, WAREHOUSE_ID, register_envs
    from sim.radio.channel import Channel
    from sim.radio.reader import ReaderBatch

    if not numba_available():
        print("reader_kernel: numba is not installed (nothing compiled to compare)",
              file=sys.stderr)
        return 2
    register_envs()
    env_id = {"procgen": PROCGEN_ID, "lab": LAB_ID, "warehouse": WAREHOUSE_ID}[a.env]
    print("load average at start: {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))
    n = a.robots
    act = np.tile([1.0, 0.0], (n, 1))
    env = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point",
                       decision_period_s=0.05).unwrapped
    cases = ["simd", "libm"] + ([] if a.no_numpy else ["numpy"])

    mode = ["simd"]

    def setup(case: str) -> None:
        mode[0] = case
        Channel.poly_trig = case != "libm"

    spent = [0.0]
    advance = ReaderBatch.advance

    def timed(self, *args, **kw):  # the readers' CPU time; their channels' backend
        c = time.process_time()
        for rd in self.readers:  # autoresets bring new readers
            rd.channel.compiled = mode[0] != "numpy"
        try:
            return advance(self, *args, **kw)
        finally:
            spent[0] += time.process_time() - c

    ReaderBatch.advance = timed  # type: ignore[method-assign]
    env.reset(seed=10_000)
    for case in cases:  # warm-up (compiles, first solves), not timed
        setup(case)
        for _ in range(20):
            env.step(act)
    step_ms: dict[str, list[float]] = {k: [] for k in cases}
    read_us: dict[str, list[float]] = {k: [] for k in cases}
    try:
        for r in range(a.rounds):
            for case in cases:
                setup(case)
                env.reset(seed=100 * r)
                for _ in range(10):
                    env.step(act)
                spent[0] = 0.0
                c0 = time.process_time()
                for _ in range(a.steps):
                    env.step(act)
                step_ms[case].append((time.process_time() - c0) / (a.steps * n) * 1e3)
                read_us[case].append(spent[0] / (a.steps * n) * 1e6)
    finally:
        ReaderBatch.advance = advance  # type: ignore[method-assign]
        setup("simd")
    print(f"{env_id} x {n}, 0.05 s decisions, {a.steps} steps a round, CPU per robot-step:")
    for case in cases:
        print(f"{case:<6} readers us: " + " ".join(f"{x:7.1f}" for x in read_us[case])
              + "   step ms: " + " ".join(f"{x:.4f}" for x in step_ms[case]))
    best_r = {k: min(v) for k, v in read_us.items()}
    best_s = {k: min(v) for k, v in step_ms.items()}
    for case in cases:
        if case != "simd":
            print(f"{case} / simd (fastest rounds): readers {best_r[case] / best_r['simd']:.2f}x,"
                  f" step {best_s[case] / best_s['simd']:.2f}x")
    print("load average at end: {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
