"""A tiny pure trial for engine tests and benchmarks (no estimator involved).

Monte Carlo of the two-ray phase deviation, computed directly from its definition: the
resultant of a unit line-of-sight phasor and a phasor of ratio rho at a uniform phase.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np


def run_trial(params: dict[str, Any], seed: int) -> dict[str, Any]:
    """params: n (draws), rho (ratio), optional work (repeat count), sleep_s."""
    rng = np.random.default_rng(seed)
    n, rho = int(params["n"]), float(params["rho"])
    acc = 0.0
    for _ in range(int(params.get("work", 1))):
        d = rng.uniform(0.0, 2.0 * np.pi, n)
        phi = np.arctan2(rho * np.sin(d), 1.0 + rho * np.cos(d))
        acc = float(np.mean(phi**2))
    if params.get("sleep_s"):
        time.sleep(float(params["sleep_s"]))
    return {"msq_rad2": acc, "max_abs_rad": float(np.max(np.abs(phi))), "label": f"rho={rho}",
            "first": [float(v) for v in phi[:3]]}
