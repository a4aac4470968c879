"""The end-to-end loop: world → motion → reader → SLAM → relock → evaluation → report.

A short pipeline of named steps with plain data between them (`pipeline.run`, modelled on
KISS-ICP's `OdometryPipeline`):

    simulate.py   simulate(scenario) -> Simulation     world, route, reader; SLAM started
    localise.py   localise(sim) -> Localisation        robot poses (SLAM / odometry / truth)
                  locate_methods(reads) -> MethodResult  tags, by both estimator methods
    score.py      score(...) -> Scores; build_report   against the truth; report.json's dict
    write.py      write_run(...)                       the run directory, atomically
    visuals.py    plot / recording inputs              rendered by the worker
    worker.py     Worker, Job                          the helper process beside the loop
    progress.py   Progress                             the progress bar and phase clocks
    commands.py   simulate_to, slam_dir                `testbed simulate`, `testbed slam`
    regress.py    regress                              `testbed regress`

One verb per component, wired here and nowhere else: `sim.world.build`,
`sim.motion.simulate_motion`, `sim.radio.reader.Reader.advance`, `slam.run_slam`,
`relock.locate`, `sim.outputs.evaluation`, `sim.outputs.report`, `sim.outputs.recording`.
Scenario loading and `--set` overrides are `scenarios.load_scenario` / `parse_override`.

The paper's method ("Trajectory Planning of a Moving Robot Empowers 3D Localization of RFID
Tags with a Single Antenna", Sections II-V) runs as `fuse="kmeans", ci_method="paper"`; ours
as `fuse="joint", ci_method="calibrated"`, on the same read table (`METHODS`).

Two processes (`run(parallel=...)`, on by default for runs of 30 s or more on 2+ CPUs): the
main process drives the robot, simulates the reader, runs the estimator and writes the
files; a spawned helper (`Worker`) runs SLAM beside the reader, times the per-antenna
solves beside the fused ones, and casts the lidar scans SLAM did not register and renders
the plots and the recording beside the other files. Every job is a function of picklable
inputs (generators included), so both ways give identical results and files.
"""

from sim.testbed.commands import simulate_to, slam_dir
from sim.testbed.localise import (
    METHODS,
    Localisation,
    MethodConfig,
    MethodResult,
    PoseSource,
    localise,
    locate_methods,
    per_antenna_times,
    run_slam_on,
)
from sim.testbed.pipeline import PHASES, run
from sim.testbed.progress import Progress
from sim.testbed.regress import REGRESSION_SUBSET, regress
from sim.testbed.score import Report, ReportData, Scores, build_report, score, summary
from sim.testbed.simulate import (
    READER_CHUNK_S,
    Simulation,
    TestbedError,
    antenna_pose_fn,
    read_table,
    simulate,
)
from sim.testbed.worker import PARALLEL_MIN_DURATION_S, Job, Worker, auto_parallel
from sim.testbed.write import (
    RUN_COMMAND,
    SIMULATE_COMMAND,
    SLAM_COMMAND,
    SLAM_FILES,
    write_simulation,
    write_slam_outputs,
    write_tags_csv,
)

__all__ = [
    "METHODS",
    "PARALLEL_MIN_DURATION_S",
    "PHASES",
    "READER_CHUNK_S",
    "REGRESSION_SUBSET",
    "RUN_COMMAND",
    "SIMULATE_COMMAND",
    "SLAM_COMMAND",
    "SLAM_FILES",
    "Job",
    "Localisation",
    "MethodConfig",
    "MethodResult",
    "PoseSource",
    "Progress",
    "Report",
    "ReportData",
    "Scores",
    "Simulation",
    "TestbedError",
    "Worker",
    "antenna_pose_fn",
    "auto_parallel",
    "build_report",
    "locate_methods",
    "localise",
    "per_antenna_times",
    "read_table",
    "regress",
    "run",
    "run_slam_on",
    "score",
    "simulate",
    "simulate_to",
    "slam_dir",
    "summary",
    "write_simulation",
    "write_slam_outputs",
    "write_tags_csv",
]
