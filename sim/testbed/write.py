"""Step 4, write: the run directory, put in place atomically (`sim.outputs.outdir`).

`write_run` writes every file of a `testbed run` directory into a staged temporary that
replaces the folder at the end, while a parallel worker casts the scans SLAM did not need
and renders the plots and the recording beside it. `write_simulation` is the part
`testbed simulate` writes, `write_slam_outputs` the part `testbed slam` adds.
"""

from __future__ import annotations

import csv
import json
import os
import time
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np

import scenarios
import slam
from relock import EstimateTable
from relock.io import write_estimates, write_read_table
from sim.outputs import evaluation, outdir, report
from sim.radio.reader import write_raw_reads
from sim.testbed.localise import Localisation, MethodResult
from sim.testbed.score import ReportData, run_text
from sim.testbed.simulate import Simulation
from sim.testbed.visuals import plot_inputs, recording_id, recording_input, render_plots, write_rrd
from sim.testbed.worker import Job, Worker, peak_rss_bytes
from slam.io import write_scans
from slam.pipeline import SlamResult
from slam.trajectory import write_tum

#: What identifies each command's run directories (their marker's `command`).
RUN_COMMAND = "testbed run"
SIMULATE_COMMAND = "testbed simulate"
SLAM_COMMAND = "testbed slam"
#: The files `testbed slam DIR` adds to a simulated run directory.
SLAM_FILES = ("trajectory_est.tum", "map.pgm", "map.yaml", "map.ply", "slam_config.json")

#: An output folder: a path, or one checked already.
OutDir = str | os.PathLike[str] | outdir.OutputDir


def output_dir(out_dir: OutDir, command: str, force: bool = False) -> outdir.OutputDir:
    """`out_dir` as a checked `sim.outputs.outdir.OutputDir` of `command` (OutputError if
    refused)."""
    if isinstance(out_dir, outdir.OutputDir):
        return out_dir
    return outdir.OutputDir(out_dir, command, force=force)


def write_run(target: outdir.OutputDir, sim_: Simulation, poses: Localisation,
              methods: Mapping[str, MethodResult], data: ReportData, worker: Worker, *,
              ci_threshold_m: float, plots: bool, recording: bool, cpu0: float,
              progress: Callable[[float], None] | None = None) -> None:
    """Every file of the run directory; `data`'s timing gains the write phase and the jobs.
    `progress(fraction)` hears how far it is (the run's progress bar)."""
    step = progress if progress is not None else (lambda frac: None)
    timing = data["timing"]
    t_write, c_write = time.perf_counter(), time.process_time()
    with target.staged() as d:
        # the helper casts the remaining scans, renders the plots and the recording
        # while this process writes the other files
        scans_job = sim_.scans_left.start(worker) if sim_.scans_left is not None else None
        jobs: list[Job[None] | Job[list[np.ndarray]]] = [scans_job] if scans_job else []
        try:
            if plots:
                ate_m = (data["slam"] or {}).get("ate_rmse_m")
                jobs.append(worker.submit("plots", render_plots, d, plot_inputs(
                    sim_, poses, methods, ci_threshold_m, ate_m)))
            # rough shares of the phase (the read tables' CSVs take most), for its ETA
            write_estimator_files(d, sim_, poses, methods)
            step(0.6)
            sim_ = sim_.with_all_scans()
            step(0.7)
            write_scans(d / "scans.npz", sim_.motion.scans)
            step(0.8)
            if recording:
                jobs.append(submit_recording(d, sim_, poses, methods, worker))
            for i, job in enumerate(jobs):
                job.result()
                step(0.8 + 0.19 * (i + 1) / len(jobs))
        finally:
            for job in jobs:
                job.settle()  # never leave the helper writing into a removed directory
        timing["phases_s"]["write"] = time.perf_counter() - t_write
        timing["phases_cpu_s"]["write"] = time.process_time() - c_write
        job_timing(timing, worker, cpu0)
        outdir.atomic_write_text(d / "tables.txt", run_text(data, timing=False) + "\n")
        report.write_report(d / "report.json", data)


def job_timing(timing: ReportData, worker: Worker, cpu0: float) -> None:
    """Wall and CPU seconds of the helper's jobs and of this process, into `timing`."""
    jobs = worker.timing()
    timing["jobs"] = jobs
    timing["cpu_s"]["main"] = time.process_time() - cpu0
    timing["cpu_s"]["helper"] = sum(j["cpu_s"] for j in jobs.values() if j["in_helper"])
    main, helper = peak_rss_bytes(), worker.helper_peak_rss_bytes()
    timing["peak_memory_bytes"] = {"main": main, "helper": helper,
                                   "total": main + (helper or 0)}


def write_estimator_files(d: Path, sim_: Simulation, poses: Localisation,
                          methods: Mapping[str, MethodResult]) -> None:
    """The run directory's files except scans, plots, recording, report and tables."""
    write_simulation(d, sim_, scans=False)
    if poses.slam is not None:
        write_slam_outputs(d, poses.slam)
    write_read_table(d / "reads_est.csv", poses.reads)
    for name, mr in methods.items():
        write_estimates(d / f"estimates_{name}.csv", mr.estimates)
    write_tags_csv(d / "tags.csv", {n: m.estimates for n, m in methods.items()},
                   sim_.truth_tags, sim_.truth_pos_m)


def submit_recording(d: Path, sim_: Simulation, poses: Localisation,
                     methods: Mapping[str, MethodResult], worker: Worker) -> Job[None]:
    """`recording.rrd`: its inputs gathered here, written by the worker (`Job.result`)."""
    inp = recording_input(sim_, poses, methods)
    return worker.submit("recording", write_rrd, d / "recording.rrd", inp, recording_id(sim_))


def write_simulation(d: Path, sim_: Simulation, scans: bool = True) -> None:
    """The `testbed simulate` files into directory `d` (scans False: all but `scans.npz`)."""
    world, motion = sim_.world, sim_.motion
    write_raw_reads(d / "reads.csv", sim_.raw)
    write_read_table(d / "reads_gt.csv", sim_.reads_gt)
    _write_csv(d / "tags_truth.csv", ["tag", "x", "y", "z"],
               [sim_.truth_tags, *sim_.truth_pos_m.T], ["s", "17", "17", "17"])
    write_tum(d / "trajectory_gt.tum", motion.trajectory_gt)
    write_tum(d / "odometry.tum", motion.odometry)
    if scans:
        write_scans(d / "scans.npz", motion.scans)
    mounts = {
        "antennas": {a: np.asarray(world.T_base_antenna[a]).tolist() for a in world.antenna_ids},
        "lidar": np.asarray(world.T_base_lidar).tolist(),
    }
    outdir.atomic_write_text(d / "mounts.json", json.dumps(mounts, indent=2) + "\n")
    outdir.atomic_write_text(d / "scenario.toml", scenarios.dump_toml(sim_.scenario))


def write_slam_outputs(d: Path, result: SlamResult) -> None:
    """`trajectory_est.tum`, `map.pgm` + `map.yaml`, `map.ply` of a SLAM result into `d`."""
    slam.write_outputs(result, d)


def write_tags_csv(path: Path, methods: Mapping[str, EstimateTable], truth_tags: np.ndarray,
                   truth_pos_m: np.ndarray) -> None:
    """`tags.csv`: every estimate row of every method with the true position and the error."""
    header = ["method", "tag", "antenna", "x", "y", "z", "offset", "ci_x", "ci_y", "ci_z",
              "n_reads", "rms_residual", "reliable", "status", "x_true", "y_true", "z_true",
              "error"]
    cols: list[list[np.ndarray]] = [[] for _ in header]
    for name, est in methods.items():
        sc = evaluation.score(est, truth_tags, truth_pos_m)
        vals = [np.full(len(est), name), est.tag, est.antenna, est.x, est.y, est.z, est.offset,
                est.ci_x, est.ci_y, est.ci_z, est.n_reads, est.rms_residual, est.reliable,
                est.status, *sc.true_m.T, sc.err_m]
        for c, v in zip(cols, vals):
            c.append(np.asarray(v))
    fmts = ["s", "s", "s", "10", "10", "10", "10", "6", "6", "6", "d", "6", "b", "s",
            "10", "10", "10", "6"]
    _write_csv(path, header, [np.concatenate(c) for c in cols], fmts)


def _write_csv(path: Path, header: list[str], columns: list[np.ndarray], fmts: list[str]) -> None:
    """A CSV of equal-length columns, each formatted by its code: "s" text, "b" true/false,
    "d" integer, digits N: `%.Ng`."""
    n = len(columns[0]) if columns else 0
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(header)
        cols = []
        for c, f in zip(columns, fmts):
            c = np.asarray(c)
            if f == "s":
                cols.append(c.astype(str))
            elif f == "b":
                cols.append(np.where(c.astype(bool), "true", "false"))
            elif f == "d":
                cols.append(c.astype(np.int64).astype(str))
            else:
                cols.append(np.char.mod(f"%.{f}g", c.astype(float)))
        for i in range(n):
            w.writerow([c[i] for c in cols])
