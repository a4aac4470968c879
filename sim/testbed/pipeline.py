"""The run: simulate → localise → score → write, one named step each (`run`).

Modelled on KISS-ICP's `OdometryPipeline.run()`: the orchestrator below reads as the list of
its steps, and plain data passes between them (`Simulation`, `Localisation`, the methods'
`MethodResult`s, `Scores`, the report dict). Each step lives in its own module of this
package; the `Worker` runs the heavy parts beside the main loop, the `Progress` bar times
them.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from scenarios import Scenario
from sim import settings
from sim.outputs import evaluation, outdir
from sim.testbed.localise import PoseSource, known_sides, localise, locate_methods
from sim.testbed.progress import Progress
from sim.testbed.score import Report, build_report, run_text, score
from sim.testbed.simulate import TestbedError, simulate
from sim.testbed.worker import Worker, auto_parallel
from sim.testbed.write import RUN_COMMAND, OutDir, job_timing, output_dir, write_run

#: The loop's phases, in order (the progress bar's and report.json's "timing").
PHASES = evaluation.PHASES


def run(scenario: Scenario, out_dir: OutDir | None, pose_source: PoseSource = "slam",
        progress: bool = True, *, ci_threshold_m: float | None = None,
        write_recording: bool = True,
        write_plots: bool = True, parallel: bool | Worker | None = None,
        force: bool = False) -> Report:
    """Run the whole loop on `scenario`; write the run directory `out_dir` atomically.

    pose_source: "slam" (estimated poses, the real pipeline) or "gt" (ground-truth antenna
    poses: isolates the radio error; SLAM is skipped). out_dir None: nothing is written;
    a path: checked before the run (`sim.outputs.outdir`: a new or empty folder, or an earlier
    `testbed run`; another folder needs `force`), replaced atomically after it.
    parallel: True runs SLAM (beside the reader) and the plots (beside the other outputs) in
    a helper process, False keeps everything in this one, None decides (`auto_parallel`);
    a `Worker`: use it (and leave it open, for the next run). All give identical results.
    ci_threshold_m: None takes the scenario's `estimator.ci_threshold_m`; a number replaces
    it (in the scenario.toml written too).
    """
    if pose_source not in ("slam", "gt"):
        raise TestbedError(f"pose_source={pose_source!r}; allowed 'slam' or 'gt'")
    if ci_threshold_m is None:
        ci_threshold_m = float(scenario.estimator.ci_threshold_m)
    elif not (isinstance(ci_threshold_m, int | float) and np.isfinite(ci_threshold_m)
              and ci_threshold_m > 0):
        raise TestbedError(f"ci_threshold_m = {ci_threshold_m!r}: allowed a finite number of "
                           "metres > 0 (--ci-threshold)")
    else:
        scenario = _with_ci_threshold(scenario, float(ci_threshold_m))
    target = output_dir(out_dir, RUN_COMMAND, force) if out_dir is not None else None
    steps = _Steps(scenario, target, pose_source, float(ci_threshold_m), write_plots,
                   write_recording, progress)
    if isinstance(parallel, Worker):
        parallel.jobs = {}
        return steps.run(parallel)
    with Worker(auto_parallel(scenario) if parallel is None else parallel) as worker:
        return steps.run(worker)


def _with_ci_threshold(scenario: Scenario, ci_threshold_m: float) -> Scenario:
    """The scenario with its `estimator.ci_threshold_m` replaced."""
    est = scenario.estimator.model_copy(update={"ci_threshold_m": ci_threshold_m})
    return scenario.model_copy(update={"estimator": est})


@dataclass(frozen=True)
class _Steps:
    """One run's options; `run(worker)` takes the steps in order."""

    scenario: Scenario
    target: outdir.OutputDir | None
    pose_source: PoseSource
    ci_threshold_m: float
    plots: bool
    recording: bool
    progress: bool

    def run(self, worker: Worker) -> Report:
        cpu0 = time.process_time()
        prog = Progress(PHASES, enabled=self.progress)
        sim_ = simulate(self.scenario, prog, all_scans=self.target is not None,
                        slam_on=worker if self.pose_source == "slam" else None)
        with prog.phase("slam"):
            poses = localise(sim_)
        with prog.phase("relock"):
            w = sim_.world
            methods = locate_methods(poses.reads, self.ci_threshold_m, worker,
                                     settings.methods(self.scenario),
                                     known_sides(w.tag_ids, w.tag_pos_m, w.T_base_antenna))
        with prog.phase("evaluate"):
            scores = score(sim_, poses, methods, self.ci_threshold_m)
        data = build_report(sim_, scores, methods, pose_source=self.pose_source,
                            ci_threshold_m=self.ci_threshold_m, phases_s=dict(prog.wall_s))
        timing = data["timing"]
        timing["parallel"] = worker.parallel
        timing["cpu_s"] = {"main_loop": time.process_time() - cpu0}
        timing["phases_cpu_s"] = dict(prog.cpu_s)
        if self.target is not None:
            with prog.phase("write") as update:
                write_run(self.target, sim_, poses, methods, data, worker,
                          ci_threshold_m=self.ci_threshold_m, plots=self.plots,
                          recording=self.recording, cpu0=cpu0, progress=update)
        else:
            job_timing(timing, worker, cpu0)
        return Report(data, run_text(data),
                      self.target.path if self.target is not None else None,
                      {n: m.estimates for n, m in methods.items()})
