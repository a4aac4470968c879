"""Trials on full testbed simulations (MuJoCo world, ray-cast reader + Gen2 MAC).

One trial simulates one built-in lab scenario (``sim.testbed.simulate``) with the trial's
seed and optional overrides (robot speed multiple, route width/kind, ...), optionally runs
SLAM for the antenna poses, then solves the read table with ``relock.locate`` once per
downsampling factor. Results are per-tag lists per antenna, like the synthetic trials, so
the studies' reports work on either source.
"""

from __future__ import annotations

from typing import Any

import numpy as np

import scenarios
from relock.io import ReadTable

from .apertures import downsample, subset_rows
from .common import jsonable, locate, score

#: One built-in scenario per lab setup and route of Section IV (paper's naming).
SCENARIOS = {
    ("back2back", "V"): "back2back_v", ("back2back", "S"): "back2back_s",
    ("side2side", "V"): "side2side_v", ("side2side", "S"): "side2side_s",
    ("single", "V"): "single_v", ("single", "S"): "single_s",
    ("horizontal", "V"): "horizontal_v", ("horizontal", "S"): "horizontal_s",
}


def testbed_available() -> bool:
    """True when sim.testbed, sim.world and sim.radio.reader import (the full loop exists)."""
    try:
        # a probe: whether the full loop (MuJoCo world, reader, testbed) imports here
        import sim.radio.reader  # noqa: F401
        import sim.testbed  # noqa: F401
        import sim.world  # noqa: F401
    except Exception:
        return False
    return True


def simulate(scenario: str, overrides: dict[str, Any], seed: int, pose_source: str = "gt"
             ) -> tuple[ReadTable, np.ndarray, np.ndarray]:
    """Read table (on true or SLAM poses), tag ids (T,) and true positions (T, 3) [m]."""
    # the full loop on use: synthetic study trials never load it
    from sim import testbed

    ov = dict(overrides)
    ov["seed"] = int(seed) % (2**31 - 1)
    sc = scenarios.load_scenario(scenario, ov)
    sim_ = testbed.simulate(sc)
    table = sim_.reads_gt
    if pose_source == "slam":
        # SLAM's settings (slam.pipeline) on use: only SLAM-pose trials load them
        from sim.settings import slam_config

        res = testbed.run_slam_on(sim_.motion, sim_.rngs["slam"], slam_config(sc))
        table = testbed.read_table(sim_.raw, res.trajectory, sim_.world.T_base_antenna)
    return table, np.asarray(sim_.truth_tags).astype(str), np.asarray(sim_.truth_pos_m, float)


def run_trial(params: dict[str, Any], seed: int) -> dict[str, Any]:
    """params: scenario, overrides (dict), speed_multiple (int, re-simulate faster),
    downsample (list of factors), antennas (list of ids, or ["fused"]: every antenna's reads
    fused by `fuse`, "joint" unless it says), pose_source, estimator.

    Result: n_tags, and per antenna a (or "fused") and factor f: err_3d_a{a}_d{f} (m, NaN
    unsolved), ci_max_a{a}_d{f} (m, inf unsolved) and n_reads_a{a}_d{f}.
    """
    ov = dict(params.get("overrides", {}))
    m = int(params.get("speed_multiple", 1))
    if m != 1:
        base = scenarios.load_scenario(params["scenario"], dict(ov))
        ov["robot.speed_mps"] = float(base.robot.speed_mps) * m
        if scenarios.load_scenario(params["scenario"], dict(ov)).duration_s == base.duration_s:
            ov["duration_s"] = float(base.duration_s) / m  # a file's own duration, scaled too
    table, ids, pos = simulate(params["scenario"], ov, seed, params.get("pose_source", "gt"))
    ants = [str(a) for a in params.get("antennas", ["1", "2", "3", "4"])]
    fused = ants == ["fused"]
    if not fused:
        table = subset_rows(table, np.isin(table.antenna, ants))
    fuse = str(params.get("fuse", "joint")) if fused else "none"
    out: dict[str, Any] = {"n_tags": len(ids)}
    for f in params.get("downsample", [1]):
        t = downsample(table, int(f)) if int(f) > 1 else table
        est = locate(t, params.get("estimator"), fuse=fuse) if len(t.t_s) else None
        for a in ants:
            key = f"a{a}_d{int(f)}"
            out[f"n_reads_{key}"] = int(len(t.t_s) if fused else (t.antenna == a).sum())
            if est is None:
                out[f"err_3d_{key}"] = [float("nan")] * len(ids)
                out[f"ci_max_{key}"] = [float("inf")] * len(ids)
                continue
            s = score(est, ids, pos, a)
            out[f"err_3d_{key}"] = jsonable(np.where(s["ok"], s["err_3d"], np.nan))
            out[f"ci_max_{key}"] = jsonable(np.where(s["ok"], s["ci_max"], np.inf))
    return out
