"""`testbed simulate` (the simulation files alone) and `testbed slam DIR` (SLAM added to them)."""

from __future__ import annotations

import os
from pathlib import Path

import scenarios
from sim.outputs import evaluation, outdir
from sim.seeding import rngs as make_rngs
from sim.settings import slam_config
from sim.testbed.progress import Progress
from sim.testbed.simulate import TestbedError, simulate, slam_job
from sim.testbed.write import (
    RUN_COMMAND,
    SIMULATE_COMMAND,
    SLAM_COMMAND,
    SLAM_FILES,
    OutDir,
    output_dir,
    write_simulation,
    write_slam_outputs,
)
from slam.io import read_scans
from slam.pipeline import LidarDataError
from slam.trajectory import read_tum


def simulate_to(scenario: scenarios.Scenario, out_dir: OutDir, progress: bool = True, *,
                force: bool = False) -> Path:
    """`testbed simulate`: world, motion and reader; write the simulation files atomically
    (the run directory is checked first, as in `run`)."""
    target = output_dir(out_dir, SIMULATE_COMMAND, force)
    prog = Progress(("world", "motion", "reader", "write"), enabled=progress)
    sim_ = simulate(scenario, prog)
    with prog.phase("write"), target.staged() as d:
        write_simulation(d, sim_)
    return target.path


def slam_dir(run_dir: str | os.PathLike[str], *, force: bool = False
             ) -> dict[str, float | int]:
    """`testbed slam DIR`: SLAM on DIR's scans + odometry; add its outputs to DIR.

    All or nothing: the inputs (and the ground truth, for the errors) are read and SLAM runs
    before anything is written; the outputs then join DIR in one atomic swap
    (`sim.outputs.outdir.OutputDir.update`), DIR's other files carried over as they are. DIR is a
    `testbed simulate` or `testbed run` directory (by its marker), or a folder holding none
    of `SLAM_FILES`; anything else needs `force`. Returns ATE/RPE against
    DIR/trajectory_gt.tum (if present).
    """
    d = Path(run_dir)
    if not d.is_dir():
        raise TestbedError(f"{d}: not a run directory (run `testbed simulate --out {d}` first)")
    for need in ("scans.npz", "odometry.tum"):
        if not (d / need).is_file():
            raise TestbedError(f"{d / need}: missing; a run directory holds it (written by "
                               "`testbed simulate`)")
    marker = outdir.read_marker(d)
    if marker is not None and marker["command"] in (SIMULATE_COMMAND, RUN_COMMAND, SLAM_COMMAND):
        command = marker["command"]
    else:
        command = SLAM_COMMAND
        if marker is None and not any(os.path.lexists(d / f) for f in SLAM_FILES):
            force = True  # only new names are added: nothing there can be lost
    target = outdir.OutputDir(d, command, force=force, what="DIR")
    seed, config = 0, None
    if (d / "scenario.toml").is_file():  # its seed and `slam` section
        sc = scenarios.load(str(d / "scenario.toml"))
        seed, config = int(sc.seed), slam_config(sc)
    scans = read_scans(d / "scans.npz")
    odom = read_tum(d / "odometry.tum")
    # every input is read (and refused, if bad) before anything is written
    gt = read_tum(d / "trajectory_gt.tum") if (d / "trajectory_gt.tum").is_file() else None
    try:
        result = slam_job(scans, odom, make_rngs(seed)["slam"], config)
    except LidarDataError as exc:  # name the file whose scans fall short
        raise LidarDataError(f"{d / 'scans.npz'}: {exc}") from None
    out: dict[str, float | int] = {}
    if gt is not None:
        out = evaluation.trajectory_errors(gt, result.trajectory)
    with target.update(SLAM_FILES) as tmp:
        write_slam_outputs(tmp, result)
    return out
