"""Reader speed: simulated seconds per CPU second for the default run and the warehouse.

    .venv/bin/python benchmarks/reader_speed.py [--quick]

For each scenario: build the world, drive the route (`sim.motion.simulate_motion`, not
timed), then time `Reader.advance` over the whole run in 10 s chunks (as the testbed calls
it). Prints the real-time factor (simulated time / reader CPU time, and / wall time), reads,
tags read, slot counts and the number of channel evaluations. Targets: default ≥ 100×,
warehouse ≥ 10×. `--quick` uses the synthetic scenes of `sim.radio.scenes` instead.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def _time_reader(world, cfg, rng, poses, duration_s, label, faults=None):
    from sim.radio.reader import RawReads, Reader

    reader = Reader(world, cfg, rng, faults=faults)
    n_chunks = max(1, int(np.ceil(duration_s / 10.0)))
    c0, w0 = time.process_time(), time.perf_counter()
    parts = [reader.advance(min(duration_s, 10.0 * k), poses) for k in range(1, n_chunks + 1)]
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    reads = RawReads.concat(parts)
    n_tags = len(reader.tag_ids)
    print(
        f"{label}: {duration_s:.0f} s simulated, {n_tags} tags, "
        f"{len(reader.antenna_ids)} antennas | "
        f"reader CPU {cpu:.2f} s -> {duration_s / cpu:.0f}x real time (wall {wall:.2f} s, "
        f"{duration_s / wall:.0f}x) | {len(reads)} reads ({len(reads) / duration_s:.0f}/s), "
        f"{np.unique(reads.tag).size} tags read | "
        f"slots empty/single/collided {reader.mac.slots.tolist()} "
        f"| path evaluations {reader.n_field_evaluations}, power {reader.n_power_evaluations}"
    )
    return duration_s / cpu


def scenario_run(name: str) -> float:
    import scenarios
    from sim.motion import simulate_motion
    from sim.seeding import rngs
    from sim.testbed import antenna_pose_fn
    from sim.world import build

    sc = scenarios.load(name)
    rg = rngs(sc.seed)
    world = build(sc, rg["layout"])
    motion = simulate_motion(sc, world, rg)
    poses = antenna_pose_fn(motion.trajectory_gt, list(world.antenna_ids), world.T_base_antenna)
    return _time_reader(
        world,
        sc.reader,
        rg["reader"],
        poses,
        float(sc.duration_s),
        f"scenario {name!r}",
        faults=scenarios.reader_faults(sc),
    )


def synthetic_run(kind: str) -> float:
    from scenarios.reader import ReaderConfig
    from sim.radio.scenes import lab_scene, warehouse_scene

    rng = np.random.default_rng(0)
    if kind == "lab":
        world, poses, T = lab_scene(rng, 100)
    else:
        world, poses, T = warehouse_scene(rng, 1200)
    return _time_reader(
        world, ReaderConfig(), np.random.default_rng(1), poses, T, f"synthetic {kind}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="synthetic scenes, no world/motion")
    args = ap.parse_args()
    if args.quick:
        rt_default, rt_wh = synthetic_run("lab"), synthetic_run("warehouse")
    else:
        rt_default, rt_wh = scenario_run("default"), scenario_run("warehouse")
    print(
        f"SUMMARY default {rt_default:.0f}x (target >= 100x) | "
        f"warehouse {rt_wh:.0f}x (target >= 10x)"
    )


if __name__ == "__main__":
    main()
