"""Multipath statistics of the reader model: ρ per read and reads per tag per antenna.

    .venv/bin/python benchmarks/reader_rho.py [SCENARIO ...] [--synthetic] [--diffuse N]

ρ = |h_f − h_LOS| / |h_LOS| is the one-way multipath-to-LOS amplitude ratio of the forward
channel at each read (the two-ray model's ρ of "Trajectory Planning of a Moving Robot
Empowers 3D Localization of RFID Tags with a Single Antenna", Section III-B, for the
channel one way; the round trip's phase deviation is twice the one-way one). Reads with a
blocked LOS count as ρ = ∞. Default: every built-in scenario (world + route driven by
`sim.motion`); --synthetic: the lab-like scene of `sim.radio.scenes`.
"""

from __future__ import annotations

import argparse

import numpy as np


def _summary(label, reader, reads, duration_s):
    rho = np.concatenate(reader.read_rho) if reader.read_rho else np.zeros(0)
    fin = rho[np.isfinite(rho)]
    q = np.percentile(fin, [10, 25, 50, 75, 90]) if fin.size else [np.nan] * 5
    print(
        f"{label}: {len(reads)} reads in {duration_s:.0f} s | rho p10/25/50/75/90 = "
        + "/".join(f"{v:.2f}" for v in q)
        + f" | rho>1 {np.mean(fin > 1):.1%} | LOS blocked {np.mean(~np.isfinite(rho)):.1%}"
    )
    n_tags = len(reader.tag_ids)
    for a in reader.antenna_ids:
        m = reads.antenna == a
        _, counts = np.unique(reads.tag[m], return_counts=True)
        full = np.zeros(n_tags, int)
        full[: counts.size] = np.sort(counts)[::-1]
        print(
            f"    antenna {a}: tags read {counts.size}/{n_tags}, reads/tag median "
            f"{np.median(full):.0f} p10 {np.percentile(full, 10):.0f} "
            f"p90 {np.percentile(full, 90):.0f}"
            f", tags with >= 50 reads {np.sum(full >= 50)}"
        )


def run_scenario(name: str, diffuse: int | None) -> None:
    import scenarios
    from sim.motion import simulate_motion
    from sim.radio.reader import RawReads, Reader
    from sim.seeding import rngs
    from sim.testbed import antenna_pose_fn
    from sim.world import build

    sc = scenarios.load(name)
    cfg = sc.reader
    if diffuse is not None:
        cfg = cfg.model_copy(
            update={"channel": cfg.channel.model_copy(update={"diffuse_scatterers": diffuse})}
        )
    rg = rngs(sc.seed)
    world = build(sc, rg["layout"])
    motion = simulate_motion(sc, world, rg)
    poses = antenna_pose_fn(motion.trajectory_gt, list(world.antenna_ids), world.T_base_antenna)
    reader = Reader(world, cfg, rg["reader"], faults=scenarios.reader_faults(sc))
    T = float(sc.duration_s)
    reads = RawReads.concat(
        [reader.advance(min(T, 10.0 * k), poses) for k in range(1, int(np.ceil(T / 10)) + 1)]
    )
    _summary(name, reader, reads, T)


def run_synthetic(diffuse: int | None) -> None:
    from scenarios.reader import ChannelConfig, ReaderConfig
    from sim.radio.reader import Reader
    from sim.radio.scenes import lab_scene

    world, poses, T = lab_scene(np.random.default_rng(0), 100)
    cfg = ReaderConfig(channel=ChannelConfig(diffuse_scatterers=diffuse or 0))
    reader = Reader(world, cfg, np.random.default_rng(1))
    reads = reader.advance(T, poses)
    _summary("synthetic lab", reader, reads, T)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenarios", nargs="*")
    ap.add_argument("--synthetic", action="store_true")
    ap.add_argument("--diffuse", type=int, default=None, help="override diffuse_scatterers")
    args = ap.parse_args()
    if args.synthetic:
        run_synthetic(args.diffuse)
        return
    import scenarios

    for name in args.scenarios or [n for n in scenarios.builtin() if n != "warehouse"]:
        run_scenario(name, args.diffuse)


if __name__ == "__main__":
    main()
