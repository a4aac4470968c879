"""What the components read off a scenario beyond its fields: one rule each, used by every
command and the env alike.

- `reader_faults`: the reader's faults. A file may give them in `faults`
  (`reads_lost_fraction`, `antenna_dead`) or in `reader.faults` (`read_loss_prob`,
  `dead_antennas`); when `faults` injects any, they are the reader's, else `reader.faults`
  are. A file that sets both is refused (`check_scenario`): one of them would be lost.
- `tags_on_boxes`: whether the tags sit on cartons (read partly through them).
- `packaged_path_scale_sigma`: the calibrated CI's path-scale prior that follows from it.
"""

from __future__ import annotations

from scenarios.reader import DeadAntennaWindow, ReaderFaults
from scenarios.schema import Faults, Scenario


def _injects_reader_faults(f: Faults) -> bool:
    return bool(f.reads_lost_fraction) or bool(f.antenna_dead)


def reader_faults(sc: Scenario) -> ReaderFaults:
    """The reader's faults of `sc` (see the module docstring), in the reader's schema."""
    f = sc.faults
    if not _injects_reader_faults(f):
        return sc.reader.faults
    return ReaderFaults(
        read_loss_prob=float(f.reads_lost_fraction),
        dead_antennas=tuple(DeadAntennaWindow(antenna=str(w.antenna), start_s=float(w.t_start_s),
                                              end_s=float(w.t_end_s)) for w in f.antenna_dead),
    )


def reader_faults_conflict(sc: Scenario) -> str | None:
    """Why `sc` gives reader faults twice (in `faults` and in `reader.faults`), or None."""
    if _injects_reader_faults(sc.faults) and sc.reader.faults != ReaderFaults():
        return ("reader faults are given both in faults (reads_lost_fraction, antenna_dead) "
                "and in reader.faults (read_loss_prob, dead_antennas); give them in one place")
    return None


def tags_on_boxes(sc: Scenario) -> bool:
    """Whether a scenario's tags sit on cartons (a `shelves` tag population)."""
    return any(pop.kind == "shelves" for pop in sc.tags)


def packaged_path_scale_sigma(sc: Scenario, sigma_packaged: float) -> float:
    """The calibrated CI's path-scale prior for `sc`: `sigma_packaged` (the estimator's
    `relock.calibration.PACKAGED_PATH_SCALE_SIGMA`, passed in: scenarios imports no relock)
    when its tags sit on cartons (`tags_on_boxes`: partly read through them, a longer
    electrical path the free-space fit turns into a short range), else 0."""
    return float(sigma_packaged) if tags_on_boxes(sc) else 0.0
