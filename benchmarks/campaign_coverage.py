"""CI95 coverage of a ``testbed campaign`` output, re-located without re-simulating.

Each replica's reads (``reads_est.csv``: SLAM poses; ``--poses gt``: ``reads_gt.csv``) go
through ``relock.locate`` as the campaign's "ours" calls it (floor at z = 0), optionally with
``CalibrationConfig`` fields changed (``--calibration polarisation=off``), and are scored
against ``tags_truth.csv``: per replica and in total, per antenna (pooled) and fused, the
rows with a finite CI, the share with all three axes inside (and per axis), the reliable
count and the share of reliable rows inside, and the fused rows more than 3 sigma off on
some axis (sigma = CI95 / 1.96). On the default campaign it reproduces the campaign's own
tables ("CI95 coverage" there is the reliable rows').

    testbed campaign --no-recording --out DIR          # once, several minutes
    python benchmarks/campaign_coverage.py DIR [--only NAME] [--poses est|gt]
                                               [--calibration KEY=VALUE ...]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

import relock
from relock.config import CalibrationConfig, LocateConfig
from relock.datasets import read_truth
from relock.io import read_read_table


class _BadInput(Exception):
    pass


def _calibration(items: list[str]) -> CalibrationConfig:
    kinds = {f.name: f.type for f in dataclasses.fields(CalibrationConfig)}
    kw: dict[str, object] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or key not in kinds:
            raise _BadInput(f"--calibration {item!r}: KEY=VALUE with KEY one of "
                            f"{', '.join(kinds)}")
        kind = str(kinds[key])
        try:
            kw[key] = (value if kind == "str" else value.lower() == "true" if kind == "bool"
                       else int(value) if kind == "int" else float(value))
        except ValueError:
            raise _BadInput(f"--calibration {item!r}: {key} takes a {kind}") from None
    try:
        return CalibrationConfig(**kw)  # type: ignore[arg-type]
    except ValueError as e:
        raise _BadInput(f"--calibration: {e}") from None


def _stated_side(run_dir: Path) -> str | None:
    """`estimator.ours.tag_side` of a run directory's scenario.toml (None: none stated)."""
    import scenarios
    from sim.settings import methods

    f = run_dir / "scenario.toml"
    return methods(scenarios.load(str(f)))["ours"].tag_side if f.exists() else None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root", type=Path, help="a `testbed campaign --out` folder")
    ap.add_argument("--only", action="append", help="these replicas only (repeatable)")
    ap.add_argument("--poses", choices=("est", "gt"), default="est")
    ap.add_argument("--calibration", action="append", default=[], metavar="KEY=VALUE")
    a = ap.parse_args(argv)
    try:
        cfg = LocateConfig(floor_z_m=0.0, calibration=_calibration(a.calibration))
    except _BadInput as e:
        print(e, file=sys.stderr)
        return 2
    src = f"reads_{a.poses}.csv"
    runs = sorted(p for p in a.root.iterdir() if (p / src).exists()) if a.root.is_dir() else []
    runs = [p for p in runs if not a.only or p.name in a.only]
    if not runs:
        print(f"{a.root}: no replica folder with {src} (a `testbed campaign --out` folder)",
              file=sys.stderr)
        return 2
    tot: dict[str, list[np.ndarray]] = {"antennas": [], "fused": []}
    for d in runs:
        # the side the replica's scenario states for ours (`estimator.ours.tag_side`)
        side = _stated_side(d)
        est = relock.locate(read_read_table(d / src), config=cfg, tag_side=side)
        truth = read_truth(d / "tags_truth.csv")
        xyz = np.stack([est.x, est.y, est.z], 1)
        ci = np.stack([est.ci_x, est.ci_y, est.ci_z], 1)
        err = np.abs(xyz - np.stack([truth[str(t)] for t in est.tag]))
        ok = np.all(np.isfinite(xyz), 1) & np.all(np.isfinite(ci), 1)
        fused = np.asarray(est.antenna) == "fused"
        line = [f"{d.name:14s}"]
        for key, m in (("antennas", ~fused), ("fused", fused)):
            rows = np.column_stack([err <= ci, np.asarray(est.reliable, bool),
                                    err > 3.0 * ci / 1.96])[m & ok]
            tot[key].append(rows)
            line.append(_summary(key, rows))
        print(" | ".join(line))
    print("total:         " + " | ".join(_summary(k, np.concatenate(v)) for k, v in tot.items()))
    return 0


def _summary(key: str, rows: np.ndarray) -> str:
    """rows (n, 7): inside x, y, z; reliable; beyond 3 sigma x, y, z."""
    n = rows.shape[0]
    if n == 0:
        return f"{key}: no finite CI"
    inside = np.asarray(rows[:, :3].all(axis=1), bool)
    rel = np.asarray(rows[:, 3], bool)
    per = ", ".join(f"{100 * v:.1f}" for v in rows[:, :3].mean(0))
    rc = f"{100 * inside[rel].mean():.1f} %" if rel.any() else "-"
    far = 100 * np.asarray(rows[:, 4:].any(axis=1), bool).mean()
    return (f"{key}: {n} rows, coverage {100 * inside.mean():.1f} % (x, y, z {per}), "
            f"reliable {rel.sum()} ({rc} inside), > 3 sigma {far:.1f} %")


if __name__ == "__main__":
    sys.exit(main())
