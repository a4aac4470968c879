"""What the robot's host does to its reader: no reads while the robot stands still.

Every standstill inside a real pass (the 13 stops around the real robot's turns in place,
`python benchmarks/real_pauses.py`, docs/fidelity.md) holds no read of any tag, on every
antenna, and the reads come back as soon as the wheels move (they do while the robot turns
in place). A reader does not know whether it moves, so this is the host's doing: it stops
the inventory (an LLRP ROSpec stopped and started again; GPI stop triggers do the same) or
drops the reads it cannot give a fresh pose, while the drive stands still. Modelled as the
reader transmitting nothing on any port over the standstill windows (the `dead_antennas`
fault windows, merged with the scenario's own): tags lose power, S0 flags fall back.
`Robot.reads_while_still = True` turns it off.
"""

from __future__ import annotations

from collections.abc import Sequence

from scenarios import reader_faults
from scenarios.reader import DeadAntennaWindow, ReaderFaults
from scenarios.schema import Scenario


def pause_while_still(faults: ReaderFaults, still_s: Sequence[tuple[float, float]],
                      antenna_ids: Sequence[str]) -> ReaderFaults:
    """`faults` with every antenna of `antenna_ids` dead over each standstill window
    (start, end) [s] of `still_s`; the same `faults` when there are none."""
    extra = tuple(DeadAntennaWindow(antenna=str(a), start_s=float(t0), end_s=float(t1))
                  for t0, t1 in still_s if t1 > t0 for a in antenna_ids)
    if not extra:
        return faults
    return faults.model_copy(update={"dead_antennas": (*faults.dead_antennas, *extra)})


def run_faults(scenario: Scenario, antenna_ids: Sequence[str],
               still_s: Sequence[tuple[float, float]]) -> ReaderFaults:
    """The reader faults of one run of `scenario`: its own (`scenarios.reader_faults`) and,
    unless `robot.reads_while_still`, no transmission over its standstill windows `still_s`
    (`sim.motion.MotionResult.still_windows`)."""
    faults = reader_faults(scenario)
    if scenario.robot.reads_while_still:
        return faults
    return pause_while_still(faults, still_s, antenna_ids)
