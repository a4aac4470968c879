"""Step 3, score: every estimate and the SLAM trajectory against the truth → the report.

`score(sim, poses, methods, ci_threshold_m)` evaluates both methods per antenna and fused
(`sim.outputs.evaluation`) and the SLAM and wheel-odometry trajectories (ATE/RPE);
`build_report` puts them with the run's counts and faults into report.json's dict, whose
wall-clock figures all sit under "timing". A finished run is a `Report`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from relock import EstimateTable
from scenarios import Scenario
from sim import settings
from sim.outputs import diagnosis, evaluation, paper_tables, report, zones
from sim.testbed.localise import Localisation, MethodResult, PoseSource
from sim.testbed.simulate import Simulation

#: report.json's content: a JSON object (nested dicts of numbers, strings, lists, None).
ReportData = dict[str, Any]


@dataclass(frozen=True)
class Scores:
    """methods: per method, `evaluation.evaluate_method`'s summaries; slam: SLAM's ATE/RPE
    (`evaluation.trajectory_errors`), or why it was skipped, or None (pose source "gt");
    odometry: wheel odometry's ATE/RPE; summary: what the run answers first, for the
    method "ours" (`sim.outputs.diagnosis.diagnose`), with the other methods' headlines
    under "others"."""

    methods: dict[str, dict[str, Any]]
    slam: dict[str, Any] | None
    odometry: dict[str, float | int]
    summary: dict[str, Any] = field(default_factory=dict)


def score(sim_: Simulation, poses: Localisation, methods: Mapping[str, MethodResult],
          ci_threshold_m: float) -> Scores:
    """Both methods' estimates and the trajectories against the truth."""
    gt = sim_.motion.trajectory_gt
    slam: dict[str, Any] | None = None
    if poses.slam_skipped is not None:
        slam = {"skipped": poses.slam_skipped, "poses": "wheel_odometry"}
    elif poses.slam is not None:
        slam = dict(evaluation.trajectory_errors(gt, poses.slam.trajectory))
    odometry = evaluation.trajectory_errors(gt, sim_.motion.odometry)
    evaluated = {
        name: evaluation.evaluate_method(mr.estimates, sim_.truth_tags, sim_.truth_pos_m,
                                         ci_threshold_m=ci_threshold_m)
        for name, mr in methods.items()
    }
    return Scores(evaluated, slam, odometry, run_summary(sim_, poses, methods, ci_threshold_m))


#: The method whose estimates the run's headline and status counts describe.
HEADLINE_METHOD = "ours"


def run_facts(sim_: Simulation, poses: Localisation, ci_threshold_m: float) -> diagnosis.RunFacts:
    """What `sim.outputs.diagnosis` needs of a run besides the estimates."""
    sc = sim_.scenario
    world = sim_.world
    z = tag_zones(sim_)
    cfg = settings.methods(sc)[HEADLINE_METHOD].config
    ports = len(sc.reader.antenna_sequence or world.antenna_ids)
    return diagnosis.RunFacts(
        truth_tags=sim_.truth_tags, truth_pos_m=sim_.truth_pos_m, zone=z.zone,
        zone_names=z.names, reads=poses.reads,
        route_xy_m=np.asarray(sim_.motion.trajectory_gt.positions_xyz)[:, :2],
        speed_mps=float(sc.robot.speed_mps), ports=ports,
        dwell_s=(float(sc.reader.antenna_dwell_s) if sc.reader.port_switch == "dwell"
                 else float("nan")), min_reads=int(cfg.min_reads),
        gap_fraction=float(cfg.unwrap.gap_fraction), max_gap_s=float(cfg.unwrap.max_gap_s),
        ci_threshold_m=float(ci_threshold_m))


def tag_zones(sim_: Simulation) -> zones.Zones:
    """The run's tags grouped into faces (`sim.outputs.zones`), from the world's tag frames."""
    normals = np.asarray(sim_.world.tag_R_world, float).reshape(-1, 3, 3)[:, :, 2]
    return zones.zones(sim_.truth_tags, sim_.truth_pos_m, normals)


def run_summary(sim_: Simulation, poses: Localisation, methods: Mapping[str, MethodResult],
                ci_threshold_m: float) -> dict[str, Any]:
    """report.json's "summary": the diagnosis of `HEADLINE_METHOD` (or the first method),
    the others' headlines under "others"."""
    if not methods:
        return {}
    name = HEADLINE_METHOD if HEADLINE_METHOD in methods else next(iter(methods))
    facts = run_facts(sim_, poses, ci_threshold_m)
    out = diagnosis.diagnose(methods[name].estimates, facts, method=name)
    out["others"] = {
        m: diagnosis.headline(evaluation.score(mr.estimates, sim_.truth_tags, sim_.truth_pos_m),
                              out["headline"]["tags"], out["headline"]["heard"])
        for m, mr in methods.items() if m != name
    }
    return out


def build_report(sim_: Simulation, scores: Scores, methods: Mapping[str, MethodResult], *,
                 pose_source: PoseSource, ci_threshold_m: float,
                 phases_s: Mapping[str, float]) -> ReportData:
    """The report dict; wall-clock numbers only under "timing"."""
    sc = sim_.scenario
    tr = np.asarray(sim_.motion.tracking_error_m, float).ravel()
    exp = paper_tables.experiment_of(sc.name)
    loop_s = sum(v for k, v in phases_s.items() if k != "write")
    dur = float(sc.duration_s)
    return {
        "schema": report.REPORT_SCHEMA,
        "scenario": {
            "name": sc.name, "seed": int(sc.seed), "duration_s": dur,
            "paper_experiment": list(exp) if exp else None,
        },
        "pose_source": pose_source,
        "ci_threshold_m": float(ci_threshold_m),
        "methods_config": settings.methods_config(sc),
        "counts": _counts(sim_),
        "faults": _faults(sc),
        "motion": {
            "tracking_error_rms_m": float(np.sqrt(np.mean(tr**2))) if tr.size else None,
            "tracking_error_max_m": float(np.max(np.abs(tr))) if tr.size else None,
        },
        "slam": scores.slam,
        "odometry": scores.odometry,
        "methods": dict(scores.methods),
        "comparison": _comparison(scores.methods),
        "summary": scores.summary,
        "timing": {
            "phases_s": dict(phases_s),
            "loop_s": loop_s,
            "realtime_factor": dur / loop_s if loop_s > 0 else None,
            "locate_per_antenna_s": {m: r.per_antenna_s for m, r in methods.items()},
            "fusion_s": {m: r.fusion_s for m, r in methods.items()},
            "locate_total_s": {m: r.total_s for m, r in methods.items()},
        },
    }


def _counts(sim_: Simulation) -> dict[str, Any]:
    raw = sim_.raw
    ant = np.asarray(raw.antenna).astype(str)
    ids, n = np.unique(ant, return_counts=True)
    dur = float(sim_.scenario.duration_s)
    return {
        "n_tags": int(len(sim_.truth_tags)),
        "n_reads": int(len(ant)),
        "reads_per_s": float(len(ant) / dur) if dur > 0 else None,
        "reads_per_antenna": {str(a): int(k) for a, k in zip(ids, n)},
        "tags_read": int(len(np.unique(np.asarray(raw.tag)))),
        "n_scans": int(len(sim_.motion.scans.t_s)),
    }


def _faults(sc: Scenario) -> dict[str, Any]:
    return sc.faults.model_dump(mode="json")


def _comparison(methods_eval: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    fp = (methods_eval.get("paper") or {}).get("fused")
    fo = (methods_eval.get("ours") or {}).get("fused")
    if fp and fo:
        mp, mo = fp["reliable"]["mean_m"], fo["reliable"]["mean_m"]
        out = {
            "fused_reliable_mean_m": {"paper": mp, "ours": mo},
            "fused_reliable_n": {"paper": fp["reliable"]["n"], "ours": fo["reliable"]["n"]},
            "fused_all_mean_m": {"paper": fp["all"]["mean_m"], "ours": fo["all"]["mean_m"]},
            "mean_gain_m": (mp - mo) if (mp is not None and mo is not None) else None,
            "mean_gain_pct": (100 * (mp - mo) / mp) if (mp and mo is not None) else None,
        }
    return out


def summary(data: Mapping[str, Any]) -> evaluation.RunSummary:
    """What the campaign tables need of a run's report (`evaluation.tables_text`)."""
    exp = data["scenario"].get("paper_experiment")
    return evaluation.RunSummary(data["scenario"]["name"], tuple(exp) if exp else None, data)


def run_text(data: Mapping[str, Any], *, timing: bool = True) -> str:
    """What `testbed run` prints (and `tables.txt` holds, with `timing` False): the
    summary first (headline, status and causes, breakdowns), then the tables."""
    s = data.get("summary")
    tables = evaluation.tables_text([summary(data)], timing=timing)
    if not s:
        return tables
    return diagnosis.summary_text(data["scenario"]["name"], s, s.get("others")) + "\n\n" + tables


@dataclass
class Report:
    """A finished run: the report dict (report.json), the printed tables, where it went, and
    each method's estimates."""

    data: ReportData
    tables: str
    out_dir: Path | None
    estimates: dict[str, EstimateTable] = field(default_factory=dict)
