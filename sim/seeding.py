"""One seeded random generator per stochastic component, spawned from the scenario seed."""

import numpy as np

#: Fixed order of the spawned streams: appending is safe, reordering changes every run.
STREAMS = ("layout", "odometry", "lidar", "reader", "slam", "relock", "faults", "policy",
           "calibration")


def rngs(seed: int) -> dict[str, np.random.Generator]:
    """Generators keyed by component name, from `SeedSequence(seed).spawn`."""
    children = np.random.SeedSequence(seed).spawn(len(STREAMS))
    pairs = zip(STREAMS, children, strict=True)
    return {name: np.random.default_rng(child) for name, child in pairs}
