"""`testbed regress`: the fast end-to-end regression subset against its committed baseline."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import scenarios
from sim.outputs import evaluation, outdir, report
from sim.testbed.pipeline import run
from sim.testbed.simulate import TestbedError
from sim.testbed.worker import Worker, auto_parallel

#: The fast regression subset: (built-in scenario, overrides). Full lab replicas (SLAM poses),
#: chosen to finish in well under 5 minutes on 2 cores.
REGRESSION_SUBSET: tuple[tuple[str, dict[str, object]], ...] = (
    ("side2side_s", {}),
    ("single_v", {}),
    ("horizontal_v", {}),
)

REGRESSION_SCHEMA = "relock-testbed/regression/1"


def _is_baseline(path: Path) -> bool:
    try:
        return report.read_report(path).get("schema") == REGRESSION_SCHEMA
    except (OSError, ValueError, AttributeError):
        return False


def regress(baseline_path: str | os.PathLike[str], *, update: bool = False,
            progress: bool = True, force: bool = False) -> tuple[bool, str]:
    """Run the regression subset; compare with (or, with `update`, rewrite) the baseline.

    `update` never overwrites a file that is not a regression baseline unless `force`
    (checked before the runs)."""
    if update:
        outdir.check_output_file(baseline_path, kind="a regression baseline (JSON with schema "
                                 f"{REGRESSION_SCHEMA})", recognise=_is_baseline, force=force,
                                 what="--baseline")
    current: dict[str, dict[str, Any]] = {}
    walls: dict[str, float] = {}
    subset = [(name, ov, scenarios.load_scenario(name, ov)) for name, ov in REGRESSION_SUBSET]
    # one helper process for the whole subset (when its runs are long enough for one)
    with Worker(any(auto_parallel(sc) for _, _, sc in subset)) as worker:
        for name, ov, sc in subset:
            t0 = time.perf_counter()
            rep = run(sc, None, pose_source="slam", progress=progress, parallel=worker)
            walls[name] = time.perf_counter() - t0
            current[name] = {"overrides": ov, **evaluation.regression_metrics(rep.data)}
    wall_txt = ", ".join(f"{k} {v:.1f} s" for k, v in walls.items())
    path = Path(baseline_path)
    if update:
        path.parent.mkdir(parents=True, exist_ok=True)
        report.write_report(path, {
            "schema": REGRESSION_SCHEMA,
            "note": "regenerate on purpose with `testbed regress --update`",
            "tolerances": evaluation.REGRESSION_TOLERANCES,
            "scenarios": current,
        })
        return True, f"baseline rewritten: {path} (wall: {wall_txt})"
    if not path.is_file():
        raise TestbedError(f"{path}: no baseline; create it with `testbed regress --update`")
    base = report.read_report(path)
    tol = base.get("tolerances") or evaluation.REGRESSION_TOLERANCES
    ok, text = evaluation.compare_regression(current, base.get("scenarios", {}), tol)
    return ok, text + f"\n(wall: {wall_txt})"
