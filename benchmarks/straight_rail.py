"""Straight rail with the tags at the antenna's height: ``relock.locate(tag_z_m=...)`` on a
simulated validation set (issue 18's straight-aisle target, which no real log here covers).

The scenario is the replica of the real straight run (``scenarios/builtin/real_sbh_straight``:
the lab, the banner on the left, a 3.35 m straight route) with the 10 tags of the real
dataset (x-y kept: a line 0.7 m from the path, 1.35 m long) lifted to antenna 1's height
(0.633 m), only antenna 1 in the reader's cycle and the robot at 5 cm/s. It is
simulated once (``sim.testbed.run``) and located three ways, each with ``tag_z_m`` = 0.633:

- ``gt``: the true antenna poses;
- ``gt + pose error``: the true poses plus a localisation error common to all reads at a time,
  like the simulated SLAM's in the warehouse (along the path 1.9 cm rms wandering over 1.3 m
  plus a 4.7 cm offset, across it 0.7 cm over 4 cm; seed 0), and the same without the
  offset (``gt + pose jitter``: a rigid offset moves every estimate by itself);
- ``slam``: the poses the testbed's SLAM estimated in the same run.

Printed per variant: tags, along-path error median [cm], distance-from-path error median
[cm] (horizontal, perpendicular to the path), CI95 coverage (every axis; ci_z is 0 and z
exact), reliable count, and without the prior (``free``): reliable count. Targets: along
<= 3 cm, distance <= 10 cm, coverage >= 90 %.

    .venv/bin/python benchmarks/straight_rail.py [--keep DIR]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import tomllib
from pathlib import Path

import numpy as np

import relock
from relock.datasets import read_truth
from relock.io import ReadTable, read_read_table
from scenarios.loader import BUILTIN_DIR, from_dict
from sim.testbed import run

TAG_Z_M = 0.633   # antenna 1's height in the replica


def scenario():
    """The replica straight run, re-dressed as a rail: its tags at antenna 1's height."""
    data = tomllib.loads((BUILTIN_DIR / "real_sbh_straight.toml").read_text())
    ban = data["space"]["banners"][0]
    ban["height_m"] = 0.1
    ban["bottom_m"] = TAG_Z_M - 0.05          # the banner: one row about the tags' height
    # the replica's first 10 tags (the real dataset's ten), lifted to that height
    data["tags"][0]["tags"] = [{**t, "pos_m": [t["pos_m"][0], t["pos_m"][1], TAG_Z_M]}
                               for t in data["tags"][0]["tags"][:10]]
    data["reader"]["antenna_sequence"] = ["1"]
    data["robot"]["speed_mps"] = 0.05
    data["description"] = "straight rail, 10 tags at antenna 1's height"
    return from_dict(data, source="benchmarks/straight_rail.py")


def ou(s: np.ndarray, sigma: float, length: float, rng: np.random.Generator) -> np.ndarray:
    """An Ornstein-Uhlenbeck error of rms ``sigma`` [m] and correlation length ``length``
    [m] along the distance ``s`` (sorted) [m]."""
    out = np.zeros(s.size)
    out[0] = rng.normal(0.0, sigma)
    for i in range(1, s.size):
        r = np.exp(-(s[i] - s[i - 1]) / length)
        out[i] = r * out[i - 1] + np.sqrt(1.0 - r * r) * rng.normal(0.0, sigma)
    return out


def with_pose_error(table: ReadTable, rng: np.random.Generator, offset_m: float = 0.047
                    ) -> ReadTable:
    """The reads with a localisation error common to all reads at one time (module doc;
    ``offset_m`` the constant part along the path [m])."""
    t = np.asarray(table.t_s)
    tu, inv = np.unique(t, return_inverse=True)
    pos = np.asarray(table.antenna_pos_m)
    first = np.zeros(tu.size, np.int64)
    first[inv[::-1]] = np.arange(t.size)[::-1]
    p = pos[first]
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(p[:, :2], axis=0).T))])
    along = offset_m + ou(s, 0.019, 1.3, rng)
    across = ou(s, 0.007, 0.04, rng)
    d = np.diff(p[:, :2], axis=0, prepend=p[:1, :2])
    d[0] = d[1] if d.shape[0] > 1 else (1.0, 0.0)
    u = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    n = np.stack([-u[:, 1], u[:, 0]], axis=1)
    err = along[:, None] * u + across[:, None] * n
    new = pos.copy()
    new[:, :2] += err[inv]
    return dataclasses.replace(table, antenna_pos_m=new)


def rail_scores(table: ReadTable, truth: dict[str, np.ndarray], path_y: float) -> str:
    """One table row's cells for the reads ``table`` of a path along +x at ``path_y``."""
    est = relock.locate(table, tag_z_m=TAG_Z_M)
    f = np.asarray(est.antenna) == "fused"
    tags = np.asarray(est.tag)[f].astype(str)
    xyz = np.stack([est.x, est.y, est.z], 1)[f]
    ci = np.stack([est.ci_x, est.ci_y, est.ci_z], 1)[f]
    t = np.stack([truth[k] for k in tags])
    along = np.abs(xyz[:, 0] - t[:, 0])
    dist = np.abs(np.abs(xyz[:, 1] - path_y) - np.abs(t[:, 1] - path_y))
    with np.errstate(invalid="ignore"):
        cover = np.mean(np.all(np.abs(xyz - t) <= ci, axis=1) | np.all(np.isinf(ci), axis=1))
    free = relock.locate(table)
    fr = np.asarray(free.reliable)[np.asarray(free.antenna) == "fused"]
    return (f"{tags.size} | {100 * np.nanmedian(along):.1f} | {100 * np.nanmedian(dist):.1f} | "
            f"{cover:.0%} | {int(np.asarray(est.reliable)[f].sum())}/{tags.size} | "
            f"{int(fr.sum())}/{fr.size}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--keep", default=None, metavar="DIR",
                    help="write the simulated run there (default: a temporary folder)")
    opt = ap.parse_args(argv)

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(opt.keep) if opt.keep else Path(tmp) / "rail"
        run(scenario(), out, pose_source="slam", progress=False, write_recording=False,
            write_plots=False, force=bool(opt.keep))
        truth = read_truth(out / "tags_truth.csv")
        gt = read_read_table(out / "reads_gt.csv")
        slam = read_read_table(out / "reads_est.csv")
    path_y = float(np.median(np.asarray(gt.antenna_pos_m)[:, 1]))
    print("| poses | tags | along-path median cm | distance-from-path median cm | CI95 coverage "
          "| reliable (--tag-z) | reliable (no prior) |")
    print("|---|---|---|---|---|---|---|")
    for name, tb in (("gt", gt),
                     ("gt + pose jitter (no offset)",
                      with_pose_error(gt, np.random.default_rng(0), offset_m=0.0)),
                     ("gt + pose error", with_pose_error(gt, np.random.default_rng(0))),
                     ("slam", slam)):
        print(f"| {name} | {rail_scores(tb, truth, path_y)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
