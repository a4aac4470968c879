"""Step 2, localise: the robot's poses (SLAM, or the truth), then the tags (both methods).

`localise(sim, pose_source)` gives the read table the estimator sees: the raw reads on the
SLAM trajectory ("slam"; on wheel odometry when there is no lidar to speak of) or on the true
antenna poses ("gt"). `locate_methods(reads, ...)` runs the two estimator configurations
every run compares (`METHODS`) and times them: Table V's per-antenna solves and Table VI's
fusion.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal, TypedDict

import numpy as np

import relock
from relock import EstimateTable, ReadTable
from sim.motion import MotionResult
from sim.settings import Method
from sim.testbed.simulate import Simulation, read_table, slam_job
from sim.testbed.worker import Worker, warm_relock
from slam.pipeline import LidarDataError, SlamConfig, SlamResult

PoseSource = Literal["slam", "gt"]


class MethodConfig(TypedDict):
    """One estimator configuration of `relock.locate` (as report.json lists it)."""

    method: Literal["paper", "ours"]
    fuse: Literal["kmeans", "joint"]
    ci_method: Literal["paper", "calibrated"]
    floor_z_m: float | None


#: The two estimator configurations every run compares, as the defaults of a scenario's
#: `estimator` section name them (a run uses its scenario's: `sim.settings.methods`): the
#: paper's method, and ours, which also knows where the floor is (z = 0 in every scene).
METHODS: dict[str, MethodConfig] = {
    "paper": {"method": "paper", "fuse": "kmeans", "ci_method": "paper", "floor_z_m": None},
    "ours": {"method": "ours", "fuse": "joint", "ci_method": "calibrated", "floor_z_m": 0.0},
}


@dataclass(frozen=True)
class Localisation:
    """The robot's poses as the run's pose source gives them.

    reads: the read table on those poses (what the estimator sees); slam: SLAM's result
    (None with pose source "gt", or when SLAM was skipped); slam_skipped: why SLAM was
    skipped (no usable lidar: the poses are wheel odometry's), else None.
    """

    reads: ReadTable
    slam: SlamResult | None = None
    slam_skipped: str | None = None


def localise(sim_: Simulation) -> Localisation:
    """The read table on SLAM's poses when `simulate` started SLAM (`sim_.slam_job`), else on
    the true ones (pose source "gt")."""
    if sim_.slam_job is None:
        return Localisation(sim_.reads_gt)
    mounts = sim_.world.T_base_antenna
    try:
        result = sim_.slam_job.result()
    except LidarDataError as exc:  # no lidar to speak of: carry on, saying so
        return Localisation(read_table(sim_.raw, sim_.motion.odometry, mounts),
                            slam_skipped=" ".join(str(exc).split()))
    return Localisation(read_table(sim_.raw, result.trajectory, mounts), slam=result)


def run_slam_on(motion: MotionResult, rng: np.random.Generator,
                config: SlamConfig | None = None) -> SlamResult:
    """`slam.run_slam` on the simulated scans and wheel odometry (config: a `SlamConfig`,
    None: the defaults)."""
    return slam_job(motion.scans, motion.odometry, rng, config)


@dataclass
class MethodResult:
    """One estimator configuration's estimates and timing [s]."""

    estimates: EstimateTable
    per_antenna_s: dict[str, float]
    fusion_s: float
    total_s: float


def locate_methods(reads: ReadTable, ci_threshold_m: float, worker: Worker | None,
                   methods: Mapping[str, Method]) -> dict[str, MethodResult]:
    """Run the estimator configurations (`sim.settings.methods` of the scenario); time each
    antenna (Table V) and the fusion.

    The per-antenna calls only time the per-antenna solves (the fused call repeats them);
    with a parallel `worker` they run in the helper while this process makes the fused calls.
    """
    warm_relock()
    job = worker.submit("relock_per_antenna", per_antenna_times, reads, ci_threshold_m,
                        methods) if worker is not None and worker.parallel else None
    fused: dict[str, tuple[EstimateTable, float]] = {}
    for name, m in methods.items():
        t0 = time.perf_counter()
        est = relock.locate(reads, method=m.method, fuse=m.fuse, ci_threshold_m=ci_threshold_m,
                            ci_method=m.ci_method, config=m.config)
        fused[name] = (est, time.perf_counter() - t0)
    per_all = job.result() if job is not None else per_antenna_times(reads, ci_threshold_m,
                                                                      methods)
    out: dict[str, MethodResult] = {}
    for name, (est, total) in fused.items():
        per = per_all[name]
        # fusion cost (Table VI): the fused call minus its per-antenna solves, timed apart
        out[name] = MethodResult(est, per, max(total - sum(per.values()), 0.0), total)
    return out


def per_antenna_times(reads: ReadTable, ci_threshold_m: float,
                      methods: Mapping[str, Method]) -> dict[str, dict[str, float]]:
    """Wall time [s] of `relock.locate` on each antenna's reads alone, per method (Table V)."""
    ant_ids = sorted(set(np.asarray(reads.antenna).tolist()), key=_antenna_key)
    out: dict[str, dict[str, float]] = {}
    for name, m in methods.items():
        per: dict[str, float] = {}
        for a in ant_ids:
            sub = reads.select(np.asarray(reads.antenna) == a)
            t0 = time.perf_counter()
            relock.locate(sub, method=m.method, fuse="none", ci_threshold_m=ci_threshold_m,
                          ci_method=m.ci_method, config=m.config)
            per[a] = time.perf_counter() - t0
        out[name] = per
    return out


def _antenna_key(a: str) -> tuple[int, int, str]:
    return (0, int(a), a) if a.isdigit() else (1, 0, a)
