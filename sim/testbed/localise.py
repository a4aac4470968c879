"""Step 2, localise: the robot's poses (SLAM, or the truth), then the tags (both methods).

`localise(sim, pose_source)` gives the read table the estimator sees: the raw reads on the
SLAM trajectory ("slam"; on wheel odometry when there is no lidar to speak of) or on the true
antenna poses ("gt"). `locate_methods(reads, ...)` runs the two estimator configurations
every run compares (`METHODS`) and times them: Table V's per-antenna solves and Table VI's
fusion. The paper's method gets each tag's side of each antenna's height from the scene's
truth (`known_sides`), as the paper's experiments did; ours infers it.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal, TypedDict

import numpy as np

import relock
from relock import EstimateTable, ReadTable
from relock.sides import Side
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
#: The paper's method is also given each tag's side of each antenna's height
#: (`known_sides`, `side_prior`); ours infers it (the floor, the other antennas' heights).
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


#: tag id -> {antenna id -> side of the antenna's height} (`relock.locate(tag_side=...)`)
TagSides = dict[str, dict[str, Side]]


def known_sides(tag_ids: Sequence[str], tag_pos_m: np.ndarray,
                T_base_antenna: Mapping[str, np.ndarray]) -> TagSides:
    """The paper's experimental assumption: whether each tag lies "below" or "above" each
    antenna's height is known (the paper: "we considered the half-space known"). Here it
    comes from the scene's truth: tag id -> {antenna id -> side}, the tag's true z
    (tag_pos_m (N, 3) [m], world) against the antenna's height, the z of its mount
    (`World.T_base_antenna`, the mounts the estimator is given; the base moves on the floor,
    z = 0). A tag exactly at an antenna's height counts as "above"."""
    z = np.asarray(tag_pos_m, float)[:, 2]
    h = {a: float(np.asarray(T, float)[2, 3]) for a, T in T_base_antenna.items()}
    side: dict[bool, Side] = {True: "below", False: "above"}
    return {str(t): {a: side[bool(zt < ha)] for a, ha in h.items()}
            for t, zt in zip(tag_ids, z, strict=True)}


def side_prior(m: Method, reads: ReadTable, sides: TagSides | None
               ) -> TagSides | str | None:
    """The `relock.locate(tag_side=...)` a configuration gets on `reads`: the known sides
    (`known_sides`) of the tags and antennas in `reads` for the paper's method with its
    per-antenna fusion; otherwise the side its scenario states (`Method.tag_side`; None:
    relock's own rule)."""
    if sides is None or m.method != "paper" or m.fuse == "joint":
        return m.tag_side
    tags = set(np.asarray(reads.tag).astype(str).tolist())
    ants = set(np.asarray(reads.antenna).astype(str).tolist())
    return {t: {a: s for a, s in per.items() if a in ants}
            for t, per in sides.items() if t in tags}


@dataclass
class MethodResult:
    """One estimator configuration's estimates and timing [s]."""

    estimates: EstimateTable
    per_antenna_s: dict[str, float]
    fusion_s: float
    total_s: float


def locate_methods(reads: ReadTable, ci_threshold_m: float, worker: Worker | None,
                   methods: Mapping[str, Method], sides: TagSides | None = None
                   ) -> dict[str, MethodResult]:
    """Run the estimator configurations (`sim.settings.methods` of the scenario); time each
    antenna (Table V) and the fusion. sides: the scene's `known_sides` (given to the paper's
    method, `side_prior`; None: no configuration gets them).

    The per-antenna calls only time the per-antenna solves (the fused call repeats them);
    with a parallel `worker` they run in the helper while this process makes the fused calls.
    """
    warm_relock()
    job = worker.submit("relock_per_antenna", per_antenna_times, reads, ci_threshold_m,
                        methods, sides) if worker is not None and worker.parallel else None
    fused: dict[str, tuple[EstimateTable, float]] = {}
    for name, m in methods.items():
        t0 = time.perf_counter()
        est = relock.locate(reads, method=m.method, fuse=m.fuse, ci_threshold_m=ci_threshold_m,
                            ci_method=m.ci_method, config=m.config,
                            tag_side=side_prior(m, reads, sides))
        fused[name] = (est, time.perf_counter() - t0)
    per_all = job.result() if job is not None else per_antenna_times(reads, ci_threshold_m,
                                                                      methods, sides)
    out: dict[str, MethodResult] = {}
    for name, (est, total) in fused.items():
        per = per_all[name]
        # fusion cost (Table VI): the fused call minus its per-antenna solves, timed apart
        out[name] = MethodResult(est, per, max(total - sum(per.values()), 0.0), total)
    return out


def per_antenna_times(reads: ReadTable, ci_threshold_m: float, methods: Mapping[str, Method],
                      sides: TagSides | None = None) -> dict[str, dict[str, float]]:
    """Wall time [s] of `relock.locate` on each antenna's reads alone, per method (Table V);
    sides: as `locate_methods`'."""
    ant_ids = sorted(set(np.asarray(reads.antenna).tolist()), key=_antenna_key)
    out: dict[str, dict[str, float]] = {}
    for name, m in methods.items():
        per: dict[str, float] = {}
        for a in ant_ids:
            sub = reads.select(np.asarray(reads.antenna) == a)
            t0 = time.perf_counter()
            relock.locate(sub, method=m.method, fuse="none", ci_threshold_m=ci_threshold_m,
                          ci_method=m.ci_method, config=m.config,
                          tag_side=side_prior(m, sub, sides))
            per[a] = time.perf_counter() - t0
        out[name] = per
    return out


def _antenna_key(a: str) -> tuple[int, int, str]:
    return (0, int(a), a) if a.isdigit() else (1, 0, a)
