"""The clutter kernel (`sim.radio.kernels.diffuse_terms`) with and without kept
scatterer-to-tag legs, on the calls of a procedural vector env (same process, CPU time).

    python benchmarks/clutter_legs.py [--robots 64] [--steps 100] [--rounds 5]

Steps `--robots` robots of `relock/Procgen-v1` (0.05 s decisions, straight on) and records
every call of the kernel (the powered sets ahead and the reports) over `--steps` steps, each
with a copy of its batch's leg table; replays them with the tables filled (every tag's legs
kept: the steady state within an episode) and without (`leg_pairs_max = 0`: each leg
computed on each call), and with the tables filled and libm's phase sines and cosines
(`Channel.poly_trig` False: the kernel before its SIMD pass), in interleaved rounds. Prints
the CPU ns per (link, scatterer) pair of each round, the ratios of the fastest rounds, and
checks the terms with and without the table agree bit for bit.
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
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--rounds", type=int, default=5)
    a = ap.parse_args()
    import gymnasium as gym

    import sim.radio.kernels as kernels
    from sim.envs import PROCGEN_ID, register_envs
    from sim.radio.channel import _NO_LEGS

    register_envs()
    print("load average at start: {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))
    n = a.robots
    env = gym.make_vec(PROCGEN_ID, num_envs=n, vectorization_mode="vector_entry_point",
                       decision_period_s=0.05).unwrapped
    act = np.tile([1.0, 0.0], (n, 1))
    env.reset(seed=0)
    for _ in range(40):  # warm-up: compiles, first fields
        env.step(act)
    kernel = kernels.diffuse_terms
    calls: list[tuple] = []

    def record(*args):
        calls.append(tuple(x.copy() if isinstance(x, np.ndarray) else x for x in args))
        return kernel(*args)

    kernels.diffuse_terms = record
    try:
        for _ in range(a.steps):
            env.step(act)
    finally:
        kernels.diffuse_terms = kernel
    if not calls or not calls[0][11].size:
        print("no kernel calls with a leg table: nothing to compare")
        return 1
    pairs = sum(int(c[8].sum()) for c in calls)
    for c in calls:  # fills each call's copy of its table
        kernel(*c)
    kept = [kernel(*c) for c in calls]  # read from it
    fresh = [kernel(*c[:10], *_NO_LEGS) for c in calls]
    same = all(np.array_equal(x, y) for x, y in zip(kept, fresh))
    libm_calls = []
    for c in calls:  # the same calls with libm's sines and cosines (`Channel.poly_trig`)
        prm = c[9].copy()
        prm[6] = 0.0
        libm_calls.append(c[:9] + (prm,) + c[10:])
    libm = [kernel(*c) for c in libm_calls]
    rel = max(float(np.max(np.abs(x - y), initial=0.0)
                    / max(float(np.max(np.abs(y), initial=0.0)), 1e-300))
              for x, y in zip(kept, libm))
    ns: dict[str, list[float]] = {"kept legs": [], "fresh legs": [], "kept, libm": []}
    for _ in range(a.rounds):
        for name in ns:
            c0 = time.process_time()
            if name == "kept legs":
                for c in calls:
                    kernel(*c)
            elif name == "fresh legs":
                for c in calls:
                    kernel(*c[:10], *_NO_LEGS)
            else:
                for c in libm_calls:
                    kernel(*c)
            ns[name].append((time.process_time() - c0) / pairs * 1e9)
    print(f"{len(calls)} calls, {pairs} (link, scatterer) pairs, terms bit for bit: {same}")
    for name, v in ns.items():
        print(f"{name:<11} CPU ns per pair: " + " ".join(f"{x:.1f}" for x in v))
    print(f"fresh / kept (fastest rounds): {min(ns['fresh legs']) / min(ns['kept legs']):.2f}x")
    print(f"libm / SIMD trig, kept legs (fastest rounds): "
          f"{min(ns['kept, libm']) / min(ns['kept legs']):.2f}x; largest difference of a "
          f"call's terms {rel:.1e} of its largest term")
    print("load average at end: {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
