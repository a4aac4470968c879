"""The paper's studies as reproducible, resumable sweeps (local process pool or Ray).

``testbed study NAME [--quick|--full] [--out DIR] [--workers N] [--engine local|ray]
[--address HOST:PORT] [--seed N]`` is :func:`cli_main`; :func:`run_study` is the same from
Python. Studies regenerate figures of "Trajectory Planning of a Moving Robot Empowers 3D
Localization of RFID Tags with a Single Antenna".
"""

from .engine import EngineError, ResultStore, Trial, run_trials, trial_key
from .runner import MODULES, StudyError, StudyResult, cli_main, run_study

#: Study name -> one-line description.
STUDIES: dict[str, str] = {
    "trajectory": "Figs 9-10: single- vs double-turn route, width W, multipath rho",
    "ci-threshold": "Fig 18: error percentiles and tag counts vs CI threshold 2/1/0.5/0.2 m",
    "antennas": "Fig 21: fused error vs number of antennas, k-means vs joint fusion",
    "speed": "Fig 19: error and tags localized vs robot speed x1..x15 of 2 cm/s",
    "density": "highest usable speed vs tag density on any --scenario, fused robot, "
               "calibrated CI",
}

__all__ = [
    "MODULES", "STUDIES", "EngineError", "ResultStore", "StudyError", "StudyResult", "Trial",
    "cli_main", "run_study", "run_trials", "trial_key",
]
