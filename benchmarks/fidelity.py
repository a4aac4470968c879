"""Simulator fidelity: real banner measurements vs their simulated replicas, side by side.

    .venv/bin/python benchmarks/fidelity.py [--data DIR] [--dataset SBH_S] [--seeds 2] ...
    .venv/bin/python benchmarks/fidelity.py --fig15 [--data DIR]
    .venv/bin/python benchmarks/fidelity.py --height [--data DIR] [--seeds 2]

The first form is `testbed fidelity` (every option of it): reads the real datasets under
$RELOCK_REAL_DATA (never copied into the project), builds each one's replica from its own
geometry, simulates it with the robot's SLAM poses and prints every statistic real beside
simulated with their ratio; writes tables and plots to out/fidelity/. About 2 minutes for the
four datasets on 2 cores (one seed).

`--fig15`: the paper's Fig. 15 (upper antennas read few low tags, lower ones few high tags)
measured: reads per tag by tag height and antenna on the real vertical banner, on the lab
replica `single_v` as it is (level antennas, the real robot's) and on `single_v` with the
tilts it had until the antennas were levelled (+30/+15/−15/−30°, which `relock/Lab-v1` and
`-v2` keep). Level antennas reproduce the figure; with the tilts the upper antennas look
down at the low tags and read them more, inverting it. About 20 s.

`--height`: where the joint estimate's height error comes from
(`sim.studies.fidelity_height`): per dataset, the per-antenna range errors δρ and the joint
error's height std and horizontal rms, real and simulated (the replicas at the current
defaults), and the real residuals' common-mode fits (time offset, smooth height error).
About 2 minutes per seed.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from sim.studies.fidelity import cli_main  # noqa: E402

BANDS_M = (0.0, 0.8, 1.5, 10.0)


def _profile_sim(scenario) -> dict[str, dict[str, float]]:
    import numpy as np

    from sim.studies import fidelity as F
    from sim.testbed import Progress, simulate

    s = simulate(scenario, Progress(("world", "motion", "reader"), enabled=False))
    truth = {str(t): np.asarray(p) for t, p in zip(s.truth_tags, s.truth_pos_m, strict=True)}
    ants = [a.id for a in scenario.robot.antennas]
    return F.height_profile(s.reads_gt, truth, ants, BANDS_M)


def fig15(data: str | None) -> int:
    import scenarios
    from relock.datasets import missing_reason, real_data_root
    from sim.studies import fidelity as F

    root = real_data_root(data)
    rows = []
    if root is not None and (root / "SBV_V").is_dir():
        real, truth = F.load_real(root / "SBV_V")
        rows.append(("real SBV_V (level antennas)",
                     F.height_profile(real, truth, ["1", "2", "3", "4"], BANDS_M)))
    else:
        print(f"(no real SBV_V: {missing_reason()})")
    from sim.envs import LAB_V1_TILTS_DEG

    sc = scenarios.load("single_v")
    rows.append(("single_v as it is, tilts " + "/".join(f"{a.tilt_deg:+.0f}"
                                                      for a in sc.robot.antennas),
                 _profile_sim(sc)))
    tilted = tuple(a.model_copy(update={"tilt_deg": LAB_V1_TILTS_DEG.get(a.id, a.tilt_deg)})
                   for a in sc.robot.antennas)
    rows.append(("single_v with Lab-v1's tilts " + "/".join(f"{a.tilt_deg:+.0f}"
                                                           for a in tilted),
                 _profile_sim(sc.model_copy(update={
                     "robot": sc.robot.model_copy(update={"antennas": tilted})}))))
    for label, prof in rows:
        bands = list(next(iter(prof.values())))
        print(f"\n{label}: reads per tag by tag height")
        print(f"{'antenna':<10}" + "".join(f"{b:>16}" for b in bands))
        for a, p in prof.items():
            print(f"{a:<10}" + "".join(f"{p[b]:>16.1f}" for b in bands))
    return 0


def height(data: str | None, seeds: int) -> int:
    from relock.datasets import missing_reason, real_data_root
    from sim.studies import fidelity as F
    from sim.studies.fidelity_height import height_report

    root = real_data_root(data)
    if root is None:
        print(f"benchmarks/fidelity.py: {missing_reason()}", file=sys.stderr)
        return 2
    for ds in F.datasets_in(root):
        c = F.compare_full(root / ds, seeds=seeds)
        assert c.real_est is not None and c.sim_est is not None
        print("\n".join(height_report(ds, c.real, c.real_est, c.real_truth, c.sim, c.sim_est,
                                       c.sim_truth)), flush=True)
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(add_help=False)
    ap.add_argument("--fig15", action="store_true")
    ap.add_argument("--height", action="store_true")
    ap.add_argument("--data", default=None)
    ap.add_argument("--seeds", type=int, default=1)
    known, rest = ap.parse_known_args(sys.argv[1:])
    if known.fig15:
        raise SystemExit(fig15(known.data))
    if known.height:
        raise SystemExit(height(known.data, known.seeds))
    raise SystemExit(cli_main(sys.argv[1:]))
