"""The simulated side of `testbed fidelity`: drive a replica run, read it, localise the robot.

`simulate_run(run, pose_source)` builds the world of one `scenarios.replica.ReplicaRun`,
drives its route (physics, wheel odometry, lidar), runs SLAM on the robot's own scans and
odometry (KISS-ICP + the particle filter, as `testbed run` does) and one simulated reader
per port group over that same drive. It returns the reads of the run's antennas with the
antenna poses the robot believes (SLAM trajectory ∘ nominal mounts), as a real log has them,
or the true ones (`pose_source="gt"`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from relock.io import ReadTable
from scenarios.replica import ReplicaRun
from sim.motion import simulate_motion
from sim.outputs import evaluation
from sim.radio.host import run_faults
from sim.radio.reader import RawReads, Reader
from sim.seeding import rngs as make_rngs
from sim.settings import slam_config
from sim.testbed import antenna_pose_fn, read_table
from sim.testbed.simulate import tag_truth
from sim.world import build
from slam.pipeline import run_slam, scans_used

#: The reader is advanced in chunks of this many simulated seconds.
CHUNK_S = 5.0


@dataclass(frozen=True)
class RunReads:
    """The reads of one replica run: read table (poses as `pose_source`), the RSSI of each
    read (N,) [dBm], true tag positions and the SLAM ATE [m] (NaN with true poses)."""

    reads: ReadTable
    rssi_dbm: np.ndarray
    truth: dict[str, np.ndarray]
    ate_m: float


def _concat(tables: list[ReadTable]) -> ReadTable:
    fields = ("tag", "antenna", "t_s", "phase_rad", "freq_hz", "antenna_pos_m", "boresight")
    return ReadTable(**{f: np.concatenate([getattr(t, f) for t in tables]) for f in fields})


def simulate_run(run: ReplicaRun, pose_source: str = "slam", seed_offset: int = 0) -> RunReads:
    """Simulate one replica run (see the module docstring); `seed_offset` shifts its seed."""
    sc = run.scenario
    if seed_offset:
        sc = sc.model_copy(update={"seed": int(sc.seed) + int(seed_offset)})
    rngs = make_rngs(int(sc.seed))
    world = build(sc, rngs["layout"])
    ids, pos = tag_truth(world)
    truth = {str(t): np.asarray(p, float) for t, p in zip(ids, pos, strict=True)}
    motion = simulate_motion(sc, world, rngs, cast_scans=False)
    traj, ate = motion.trajectory_gt, float("nan")
    if pose_source == "slam":
        pending = motion.pending_scans
        assert pending is not None
        cfg = slam_config(sc)
        used = scans_used(pending.t_s, motion.odometry, cfg)
        res = run_slam(pending.log(used), motion.odometry, cfg, rng=rngs["slam"])
        traj = res.trajectory
        ate = float(evaluation.trajectory_errors(motion.trajectory_gt, traj)["ate_rmse_m"])
    poses = antenna_pose_fn(motion.trajectory_gt, list(world.antenna_ids),
                            world.T_base_antenna_true)
    duration = float(sc.duration_s)
    still = motion.still_windows()
    tables, rssi = [], []
    for k, ports in enumerate(run.port_groups):
        rcfg = sc.reader.model_copy(update={"antenna_sequence": tuple(ports)})
        rng = rngs["reader"] if k == 0 else np.random.default_rng([int(sc.seed), 7919, k])
        reader = Reader(world, rcfg, rng, faults=run_faults(sc, list(world.antenna_ids), still))
        n = max(1, int(np.ceil(duration / CHUNK_S)))
        raw = RawReads.concat([reader.advance(min(duration, j * CHUNK_S), poses)
                               for j in range(1, n + 1)])
        keep = np.isin(np.asarray(raw.antenna).astype(str), list(run.antennas))
        # the poses the robot believes: its trajectory (SLAM, or the truth) ∘ nominal mounts
        tab = read_table(raw, traj, world.T_base_antenna if pose_source == "slam"
                         else world.T_base_antenna_true)
        tables.append(tab.select(keep))
        rssi.append(np.asarray(raw.rssi_dbm, float)[keep])
    return RunReads(_concat(tables), np.concatenate(rssi), truth, ate)
