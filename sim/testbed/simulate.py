"""Step 1, simulate: build the world, drive the route, run the reader → a `Simulation`.

`simulate(scenario)` gives the true tag positions, the robot's motion (ground truth, wheel
odometry, lidar scans) and the reader's raw reads with their read table on the true antenna
poses. With `slam_on=worker` SLAM starts as soon as the scans it registers are cast, so that
it runs beside the reader; the scans it does not need are cast when the files are written
(`ScansLeft`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from relock import ReadTable
from scenarios import Scenario
from sim.motion import MotionResult, PendingScans, simulate_motion
from sim.radio.host import run_faults
from sim.radio.reader import RawReads, Reader
from sim.seeding import rngs as make_rngs
from sim.settings import slam_config
from sim.testbed.progress import Progress
from sim.testbed.worker import Job, Worker, warm_outputs
from sim.world import World, build
from slam.io import ScanLog
from slam.pipeline import SlamConfig, SlamResult, run_slam, scans_used
from slam.trajectory import Trajectory

#: Reader simulation is advanced in chunks of this many simulated seconds (progress bar).
READER_CHUNK_S = 5.0

#: `antenna_poses(t_s (K,)) -> (pos_m (K, A, 3), R_world_antenna (K, A, 3, 3))`.
AntennaPoses = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


class TestbedError(RuntimeError):
    """A run that cannot proceed (bad options, a component returned unusable data)."""


@dataclass
class ScansLeft:
    """The scans a run with SLAM has not cast yet (SLAM registers only some of them).

    pending: the drive's scans; idx: (S',) the indices not cast yet. `start` has a parallel
    worker cast the first half of them while this process writes its other files; `finish`
    casts the rest here and returns the whole scan log.
    """

    pending: PendingScans
    idx: np.ndarray
    job: Job[list[np.ndarray]] | None = None
    theirs: np.ndarray | None = None  # the indices the worker casts

    def start(self, worker: Worker) -> Job[list[np.ndarray]] | None:
        if self.job is None and worker.parallel:
            theirs = self.idx[: len(self.idx) // 2]
            elsewhere = self.pending.cast_elsewhere(theirs)
            if elsewhere is not None:
                fn, args = elsewhere
                self.job, self.theirs = worker.submit("scans", fn, *args), theirs
                return self.job
        return None

    def finish(self) -> ScanLog:
        if self.job is not None and self.theirs is not None:
            self.pending.cast(np.setdiff1d(self.idx, self.theirs))
            self.pending.add(self.theirs, self.job.result())
        return self.pending.log()


@dataclass(frozen=True)
class Simulation:
    """What `simulate` produced (in memory).

    truth_tags (T,), truth_pos_m (T, 3) [m]: the true tag positions; raw: the reader's reads;
    reads_gt: their read table on the true antenna poses; rngs: the run's generators by
    component (`sim.seeding.rngs`); slam_job: SLAM on (scans, odometry) when `simulate` was
    asked to start it; scans_left: the scans not cast yet (`motion.scans` keeps their times
    but holds no points for them until `with_all_scans`).
    """

    scenario: Scenario
    world: World
    motion: MotionResult
    raw: RawReads
    reads_gt: ReadTable
    truth_tags: np.ndarray
    truth_pos_m: np.ndarray
    rngs: dict[str, np.random.Generator]
    slam_job: Job[SlamResult] | None = None
    scans_left: ScansLeft | None = None

    def with_all_scans(self) -> Simulation:
        """This simulation with every scan of `motion.scans` cast."""
        if self.scans_left is None:
            return self
        return replace(self, motion=replace(self.motion, scans=self.scans_left.finish()),
                       scans_left=None)


def simulate(scenario: Scenario, progress: Progress | None = None, slam_on: Worker | None = None,
             all_scans: bool = True) -> Simulation:
    """Build the world, drive the route, simulate the reader over the whole duration.

    progress: the bar its phases "world", "motion", "reader" draw on (None: none).
    slam_on: also run SLAM there (`Simulation.slam_job`), started as soon as the scans it
    registers are cast, so that it overlaps the rest of the simulation. The other scans are
    then cast later, when the files are written (`Simulation.scans_left`); all_scans False:
    never (a run that writes no files never looks at them).
    """
    progress = progress if progress is not None else Progress((), enabled=False)
    rngs = make_rngs(int(scenario.seed))
    with progress.phase("world"):
        world = build(scenario, rngs["layout"])
        truth_tags, truth_pos = tag_truth(world)
    with progress.phase("motion") as update:
        motion = simulate_motion(scenario, world, rngs,
                                 progress=lambda t, dur: update(t / dur if dur > 0 else 1.0),
                                 cast_scans=slam_on is None)
        slam, left = None, None
        if slam_on is not None:
            motion, slam, left = _start_slam(motion, rngs["slam"], slam_on, all_scans,
                                             slam_config(scenario))
    with progress.phase("reader") as update:
        raw = read(scenario, world, motion.trajectory_gt, rngs["reader"], update,
                   still_s=motion.still_windows())
        reads_gt = read_table(raw, motion.trajectory_gt, world.T_base_antenna_true)
    return Simulation(scenario, world, motion, raw, reads_gt, truth_tags, truth_pos, rngs,
                      slam, left)


def _start_slam(motion: MotionResult, rng: np.random.Generator, worker: Worker, all_scans: bool,
                config: SlamConfig) -> tuple[MotionResult, Job[SlamResult], ScansLeft | None]:
    """Cast the scans SLAM registers (chosen from times and odometry) and submit SLAM."""
    pending = motion.pending_scans
    assert pending is not None  # the drive was asked not to cast them
    used = scans_used(pending.t_s, motion.odometry, config)
    part = pending.log(used)
    job = worker.submit("slam", slam_job, part, motion.odometry, rng, config)
    left = ScansLeft(pending, np.setdiff1d(np.arange(len(pending)), used)) if all_scans else None
    if worker.parallel:
        worker.submit("warm", warm_outputs)
    return replace(motion, scans=part, pending_scans=None), job, left


def slam_job(scans: ScanLog, odometry: Trajectory, rng: np.random.Generator,
             config: SlamConfig | None = None) -> SlamResult:
    """`slam.run_slam` on lidar scans and wheel odometry (a `Worker` job; config: the
    scenario's `slam` section, `sim.settings.slam_config`; None: the defaults)."""
    return run_slam(scans, odometry, config, rng=rng)


def read(scenario: Scenario, world: World, trajectory_gt: Trajectory,
         rng: np.random.Generator, update: Callable[[float], None] | None = None,
         still_s: Sequence[tuple[float, float]] = ()) -> RawReads:
    """The reader's raw reads over the whole duration, the antennas moving with the base
    along `trajectory_gt`; `update(fraction_done)` after each `READER_CHUNK_S`. still_s: the
    robot's standstill windows [s] (`MotionResult.still_windows`), read through as the
    scenario says (`sim.radio.host.run_faults`)."""
    reader = Reader(world, scenario.reader, rng,
                    faults=run_faults(scenario, list(world.antenna_ids), still_s))
    poses = antenna_pose_fn(trajectory_gt, list(world.antenna_ids), world.T_base_antenna_true)
    duration = float(scenario.duration_s)
    n_chunks = max(1, int(np.ceil(duration / READER_CHUNK_S)))
    parts = []
    for k in range(1, n_chunks + 1):
        parts.append(reader.advance(min(duration, k * READER_CHUNK_S), poses))
        if update is not None:
            update(k / n_chunks)
    return parts[0] if len(parts) == 1 else RawReads.concat(parts)


def tag_truth(world: World) -> tuple[np.ndarray, np.ndarray]:
    """True tag ids (T,) and site positions (T, 3) [m] of the world."""
    return np.asarray(world.tag_ids).astype(str), np.array(world.tag_pos_m, float)


def antenna_pose_fn(traj: Trajectory, antenna_ids: Sequence[str],
                    T_base_antenna: Mapping[str, np.ndarray]) -> AntennaPoses:
    """`antenna_poses(t_s (K,)) -> (pos_m (K, A, 3), R_world_antenna (K, A, 3, 3))` of the
    antennas `antenna_ids` (in that order) on the base moving along `traj`."""
    mounts = np.stack([np.asarray(T_base_antenna[a], float) for a in antenna_ids])  # (A, 4, 4)

    def antenna_poses(t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        T_wb = traj.sample_se3(np.asarray(t_s, float), outside="clamp")  # (K, 4, 4)
        T = np.einsum("kij,ajl->kail", T_wb, mounts)  # (K, A, 4, 4)
        return T[..., :3, 3], T[..., :3, :3]

    return antenna_poses


def read_table(raw: RawReads, traj: Trajectory, T_base_antenna: Mapping[str, np.ndarray]
               ) -> ReadTable:
    """`relock.io.ReadTable` of raw reads with antenna poses from `traj` ∘ mount.

    Position = mount origin (phase centre); boresight = mount +z axis, both world frame.
    """
    t = np.asarray(raw.t_s, float)
    ant = np.asarray(raw.antenna).astype(str)
    T_wb = traj.sample_se3(t, outside="clamp") if t.size else np.zeros((0, 4, 4))
    pos = np.zeros((t.size, 3))
    bore = np.zeros((t.size, 3))
    for a in np.unique(ant):
        if a not in T_base_antenna:
            raise TestbedError(
                f"reads: antenna {a!r} has no mount (mounts: {list(T_base_antenna)})"
            )
        m = ant == a
        T = T_wb[m] @ np.asarray(T_base_antenna[a], float)
        pos[m] = T[:, :3, 3]
        bore[m] = T[:, :3, 2]
    return ReadTable(
        tag=np.asarray(raw.tag).astype(str), antenna=ant, t_s=t,
        phase_rad=np.asarray(raw.phase_rad, float), freq_hz=np.asarray(raw.freq_hz, float),
        antenna_pos_m=pos, boresight=bore,
    )
