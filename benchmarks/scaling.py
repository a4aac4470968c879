"""Warehouse scale: the reader's speed and peak memory against the number of tags.

    .venv/bin/python benchmarks/scaling.py [--seconds 60] [--tags 1000,3000,10240,30720,102400]
                                           [--loop] [--no-ratio]

Every row is the geometry of the built-in `warehouse_large` (four rows of 16 racks, 10,240
item cartons, the floor, walls and clutter: the radio scene of `sim.world.build`) with N
tags on the cartons' aisle faces: below 10,240 a random subset of the scenario's tags, above
it k tags per face (item-level tagging: 3 or 10 items per carton, spread over the face,
random dipoles). The robot drives the scenario's patrol for `--seconds` (the motion is not
timed); `Reader.advance` runs over it in 10 s chunks, as the testbed calls it. Each row runs
in its own process, so its peak memory (the process's peak RSS: interpreter, MuJoCo model,
motion, reader) is its own. Columns: the reader's real-time factor in CPU time (simulated
seconds per CPU second of `advance`; the steadier figure on a shared machine) and in wall
time, reads, tags read, and, with the ratio on (rows up to 10,240 tags), the same reader
with its culls off (`Reader.cull = False`: every candidate of the free-space bound walked in
full) in the same process: the culls' speed-up, with identical reads checked.
`--loop` adds the whole loop, `testbed run warehouse_large` (SLAM and the estimator; plots,
recording and files included), its real-time factor and peak memory from its report.json.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SCENARIO = "warehouse_large"


def _world_with_tags(n_tags: int, seed: int = 0):
    """(reader world, scenario, world of the scenario) with n_tags tags on the carton faces."""
    import scenarios
    from sim.radio.scenes import Box, make_world
    from sim.seeding import rngs
    from sim.world import build

    sc = scenarios.load(SCENARIO)
    world = build(sc, rngs(sc.seed)["layout"])
    lay = scenarios.tag_layout(sc, rngs(sc.seed)["layout"])
    rng = np.random.default_rng(seed)
    n0 = len(lay.ids)
    if n_tags <= n0:
        pick = np.sort(rng.choice(n0, n_tags, replace=False))
        pos, axis = lay.pos_m[pick], lay.R_world_tag[pick, :, 0]
    else:
        k = int(np.ceil(n_tags / n0))
        normal = np.repeat(lay.R_world_tag[:, :, 2], k, axis=0)
        width = np.cross(normal, np.array([0.0, 0.0, 1.0]))  # horizontal, in the face
        up = np.array([0.0, 0.0, 1.0])
        base = np.repeat(lay.pos_m, k, axis=0)
        off_w = rng.uniform(-0.025, 0.025, (base.shape[0], 1))
        off_h = rng.uniform(-0.12, 0.12, (base.shape[0], 1))
        pos = (base + off_w * width + off_h * up)[:n_tags]
        ang = rng.uniform(0.0, np.pi, (base.shape[0], 1))
        axis = (np.cos(ang) * width + np.sin(ang) * up)[:n_tags]
    boxes = []
    for s in scenarios.solids(sc):
        c, sn = np.cos(s.yaw_rad), np.sin(s.yaw_rad)
        R = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
        boxes.append(Box(list(s.center_m), [0.5 * v for v in s.size_m], s.material, R=R))
    tags = [(f"t{i:06d}", p, a) for i, (p, a) in enumerate(zip(pos.tolist(), axis.tolist()))]
    rworld = make_world(boxes, tags, floor_material=sc.space.room.floor_material,
                        n_antennas=len(world.antenna_ids))
    assert rworld.antenna_ids == list(world.antenna_ids)
    return rworld, sc, world


def row(n_tags: int, seconds: float, ratio: bool, numpy: bool = False) -> dict:
    """One row, in this process (see the module docstring)."""
    import scenarios
    from sim.motion import simulate_motion
    from sim.radio.reader import RawReads, Reader
    from sim.seeding import rngs
    from sim.testbed import antenna_pose_fn
    from sim.testbed.worker import peak_rss_bytes

    rworld, sc, world = _world_with_tags(n_tags)
    motion = simulate_motion(sc, world, rngs(sc.seed), duration_s=seconds)
    poses = antenna_pose_fn(motion.trajectory_gt, list(world.antenna_ids), world.T_base_antenna)
    out: dict = {"tags": n_tags, "seconds": seconds}
    for cull in (True, False):  # compile (or load) every kernel first, not timed
        warm = Reader(rworld, sc.reader, rngs(sc.seed)["reader"])
        warm.cull = cull
        warm.advance(min(seconds, 3.0), poses)
    cases = [(True, "auto"), (False, "auto")] if ratio else [(True, "auto")]
    if numpy:
        cases.append((False, "numpy"))
    for cull, backend in cases:
        reader = Reader(rworld, sc.reader, rngs(sc.seed)["reader"],
                        faults=scenarios.reader_faults(sc), backend=backend)
        reader.cull = cull
        c0, w0 = time.process_time(), time.perf_counter()
        n_chunks = int(np.ceil(seconds / 10.0))
        parts = [reader.advance(min(seconds, 10.0 * k), poses) for k in range(1, n_chunks + 1)]
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        reads = RawReads.concat(parts)
        key = "numpy" if backend == "numpy" else "culled" if cull else "unculled"
        out[key] = {"cpu_s": cpu, "wall_s": wall, "reads": len(reads),
                    "tags_read": int(np.unique(reads.tag).size),
                    "culled_tags": reader.n_culled_tags}
        if cull:
            out["peak_rss_bytes"] = peak_rss_bytes()
            first = reads
        else:
            out[f"same_reads_{key}"] = bool(
                len(first) == len(reads) and np.array_equal(first.t_s, reads.t_s)
                and np.array_equal(first.tag, reads.tag)
                and np.array_equal(first.phase_rad, reads.phase_rad))
    return out


def loop(out_dir: Path) -> dict:
    """`testbed run warehouse_large` in a child process; its report's timing."""
    env = dict(os.environ)
    cmd = [sys.executable, "-m", "sim.cli", "run", SCENARIO, "--out", str(out_dir),
           "--no-progress"]
    w0 = time.perf_counter()
    subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - w0
    rep = json.loads((out_dir / "report.json").read_text())
    tm = rep["timing"]
    return {"duration_s": rep["scenario"]["duration_s"], "wall_s": wall,
            "loop_s": tm["loop_s"], "realtime_factor": tm["realtime_factor"],
            "cpu_s": tm["cpu_s"], "peak": tm.get("peak_memory_bytes"),
            "tags": rep["counts"]["n_tags"], "reads": rep["counts"]["n_reads"],
            "tags_read": rep["counts"]["tags_read"]}


def _child(n: int, seconds: float, ratio: bool, numpy: bool) -> dict:
    cmd = [sys.executable, __file__, "--row", str(n), "--seconds", str(seconds)]
    if not ratio:
        cmd.append("--no-ratio")
    if numpy:
        cmd.append("--numpy")
    res = subprocess.run(cmd, check=True, capture_output=True, text=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="simulated seconds per row")
    ap.add_argument("--tags", default="1000,3000,10240,30720,102400",
                    help="comma-separated tag counts")
    ap.add_argument("--ratio-max", type=int, default=10240,
                    help="the culls-off ratio on rows up to this many tags")
    ap.add_argument("--no-ratio", action="store_true", help="no culls-off runs")
    ap.add_argument("--numpy-max", type=int, default=1000,
                    help="the numpy reference reader (no kernels, no culls: the reader before "
                         "this work) on rows up to this many tags")
    ap.add_argument("--numpy", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--loop", action="store_true", help="also the whole loop (minutes)")
    ap.add_argument("--row", type=int, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.row is not None:
        print(json.dumps(row(a.row, a.seconds, not a.no_ratio, a.numpy)))
        return
    print(f"load: {os.getloadavg()[0]:.1f} {os.getloadavg()[1]:.1f} "
          f"{os.getloadavg()[2]:.1f} (1/5/15 min) on {os.cpu_count()} CPUs")
    print(f"reader alone, {SCENARIO} geometry, {a.seconds:.0f} s of its patrol")
    print("| tags | reader × real time (CPU) | (wall) | peak memory | reads | tags read "
          "| culls off (CPU) | culls' speed-up | numpy reference (CPU) | speed-up over it "
          "| same reads |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    for n in [int(x) for x in a.tags.split(",")]:
        r = _child(n, a.seconds, not a.no_ratio and n <= a.ratio_max, n <= a.numpy_max)
        c = r["culled"]
        extra = ""
        for key in ("unculled", "numpy"):
            u = r.get(key)
            extra += (f"{a.seconds / u['cpu_s']:.1f}× | {u['cpu_s'] / c['cpu_s']:.1f}× | "
                      if u else "— | — | ")
        same = [v for k, v in r.items() if k.startswith("same_reads")]
        extra += ("yes" if all(same) else "NO") if same else "—"
        print(f"| {n:,} | {a.seconds / c['cpu_s']:.1f}× | {a.seconds / c['wall_s']:.1f}× | "
              f"{r['peak_rss_bytes'] / 1e9:.2f} GB | {c['reads']:,} | {c['tags_read']:,} | "
              f"{extra} |", flush=True)
    if a.loop:
        with tempfile.TemporaryDirectory(prefix="scaling-") as tmp:
            r = loop(Path(tmp) / "run")
        cpu = r["cpu_s"].get("main", 0.0) + r["cpu_s"].get("helper", 0.0)
        pk = r["peak"] or {}
        print(f"\nwhole loop, testbed run {SCENARIO}: {r['tags']:,} tags, "
              f"{r['duration_s']:.0f} s simulated, {r['reads']:,} reads of {r['tags_read']:,} "
              f"tags | loop {r['loop_s']:.0f} s wall -> {r['realtime_factor']:.1f}× real "
              f"time; with the files {r['wall_s']:.0f} s -> {r['duration_s'] / r['wall_s']:.1f}×; "
              f"CPU {cpu:.0f} s (both processes) -> {r['duration_s'] / cpu:.1f}× | peak memory "
              f"{pk.get('total', 0) / 1e9:.2f} GB (main {pk.get('main', 0) / 1e9:.2f}, helper "
              f"{(pk.get('helper') or 0) / 1e9:.2f})")
    print(f"load after: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
