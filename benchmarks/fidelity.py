"""Simulator fidelity: real banner measurements vs their simulated replicas, side by side.

    .venv/bin/python benchmarks/fidelity.py [--data DIR] [--dataset SBH_S] [--seeds 2] ...
    .venv/bin/python benchmarks/fidelity.py --fig15 [--data DIR]
    .venv/bin/python benchmarks/fidelity.py --height [--data DIR] [--seeds 2]
    .venv/bin/python benchmarks/fidelity.py --pose-tracks [--data DIR] [--seeds 2]
    .venv/bin/python benchmarks/fidelity.py --link-margin [--data DIR]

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

`--pose-tracks`: do the logged poses of one drive agree (`sim.studies.fidelity_poses`)? For
every dataset with two antennas recorded in one drive (`SBH_straight`): the peak-to-peak of
their robot-frame offset (0 on a rigid mast), the phase's rms against the truth with each
antenna's own logged positions and with the other antenna's track (+ their median offset),
and the estimate rows of `testbed fidelity` with each antenna re-tracked on the other's
poses beside the logged ones and the replica's. About 1 minute per seed.

`--link-margin`: are the real reads inside the simulated reader's forward link
(`sim.studies.fidelity_link`)? Per dataset, the number of its tags whose reads the model's
line-of-sight budget powers (≥ 95 % of them on every antenna) under a uniformly random
dipole angle in the banner, at the default tag sensitivity and 3, 6 and 9 dB below it; for a
tall banner, antenna 1's high tags alone. A few seconds.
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


POSE_ROWS = ("error mean m", "error median m", "estimates returned [%]",
             "residual rms rad (median)")


def pose_tracks(data: str | None, seeds: int) -> int:
    import numpy as np

    from relock.datasets import missing_reason, real_data_root
    from scenarios.replica import same_pass, tracks_from_reads
    from sim.studies import fidelity as F
    from sim.studies.fidelity_bootstrap import ratio_intervals
    from sim.studies.fidelity_poses import (
        drive_offsets,
        lateral_wiggle_m,
        path_offsets_m,
        phase_rms_to_truth,
        retracked,
    )

    def points(est, antenna):
        m = np.asarray(est.antenna).astype(str) == antenna
        return {str(t): np.array([x, y, z]) for t, x, y, z in
                zip(np.asarray(est.tag)[m], est.x[m], est.y[m], est.z[m], strict=True)}

    def counts(rp, est):
        iv = ratio_intervals(F.statistics, rp, truth, est, c.sim, c.sim_truth, c.sim_est, ants)
        st = F.statistics(rp, truth, ants, None, True, est)
        rows_ = [F.Row(k, st[k], sim[k], *iv.get(k, (np.nan, np.nan))) for k in st]
        return sum(r.flag for r in rows_), sum(r.beyond_noise for r in rows_)

    root = real_data_root(data)
    if root is None:
        print(f"benchmarks/fidelity.py: {missing_reason()}", file=sys.stderr)
        return 2
    for ds in F.datasets_in(root):
        real, truth = F.load_real(root / ds)
        tr = tracks_from_reads(real.antenna, real.t_s, real.antenna_pos_m, real.boresight)
        ants = sorted(tr, key=lambda a: (len(a), a))
        pairs = [(a, b) for i, a in enumerate(ants) for b in ants[i + 1:]
                 if same_pass(tr[a], tr[b])]
        if not pairs:
            print(f"\n{ds}: no two antennas in one drive (nothing to check)")
            continue
        c = F.compare_full(root / ds, seeds=seeds)
        assert c.sim_est is not None
        sim = F.statistics(c.sim, c.sim_truth, ants, None, True, c.sim_est)
        logged = F.statistics(c.real, truth, ants, None, True, c.real_est)
        for a, b in pairs:
            off = drive_offsets(real, a, b)
            lp = 100 * np.percentile(off.left_m, [5, 50, 95])
            fp_ = 100 * np.percentile(off.forward_m, [5, 50, 95])
            print(f"\n{ds}: antennas {a} and {b}, one drive; offset of {b} from {a} in {a}'s "
                  f"frame [cm], p5 / median / p95: left {lp[0]:.1f} / {lp[1]:.1f} / {lp[2]:.1f},"
                  f" forward {fp_[0]:.1f} / {fp_[1]:.1f} / {fp_[2]:.1f}; largest departure "
                  f"from the median: left {100 * np.max(np.abs(off.left_m - lp[1] / 100)):.1f},"
                  f" forward {100 * np.max(np.abs(off.forward_m - fp_[1] / 100)):.1f}")
            rows = {}
            for x, y in ((a, b), (b, a)):
                fixed = retracked(real, x, y)
                r0, r1 = phase_rms_to_truth(real, truth, x), phase_rms_to_truth(fixed, truth, x)
                both = sorted(set(r0) & set(r1))
                lower = sum(r1[t] < r0[t] for t in both)
                print(f"  antenna {x}'s phase vs truth, rms [rad] median over tags: own track "
                      f"{np.median([r0[t] for t in both]):.2f}, on {y}'s "
                      f"{np.median([r1[t] for t in both]):.2f} (lower on {lower} of "
                      f"{len(both)} tags)")
                fp = F.longest_passes(fixed)
                est_x = F.locate_ours(fp)
                rows[x] = F.statistics(fp, truth, ants, None, True, est_x)
                w_r = lateral_wiggle_m(c.real, truth, x)
                w_s = lateral_wiggle_m(c.sim, c.sim_truth, x)
                o_r = path_offsets_m(c.real, points(c.real_est, x), truth, x)
                o_f = path_offsets_m(fp, points(est_x, x), truth, x)
                o_s = path_offsets_m(c.sim, points(c.sim_est, x), c.sim_truth, x)
                o_t = path_offsets_m(c.real, truth, truth, x)
                med = {k: float(np.median(list(v.values()))) for k, v in
                       (("wr", w_r), ("ws", w_s), ("or", o_r), ("of", o_f), ("os", o_s),
                        ("ot", o_t))}
                print(f"  antenna {x}: lateral wiggle of the logged track (std about a "
                      f"quadratic, median over tags) real {100 * med['wr']:.2f} cm, replica "
                      f"{100 * med['ws']:.2f} cm; its estimates' offset from the path, "
                      f"median: real {med['or']:.2f} m, re-tracked on {y} {med['of']:.2f} m, "
                      f"replica {med['os']:.2f} m (the truth's {med['ot']:.2f} m)")
                f0, b0 = counts(c.real, c.real_est)
                f1, b1 = counts(fp, est_x)
                print(f"  {ds}'s rows beyond ±30 % / whatever the tags: logged {f0} / {b0}, "
                      f"antenna {x} re-tracked on {y} {f1} / {b1}")
            cols = (logged, rows[a], rows[b])
            print(f"  {'row':<36}{'logged':>9}{'ant ' + a + ' on ' + b:>12}"
                  f"{'ant ' + b + ' on ' + a:>12}{'replica':>9}   sim/real of the three")
            for k in logged:
                if not (k.startswith(("joint", f"ant {a}:", f"ant {b}:"))
                        and (k.startswith("joint") or k.endswith(POSE_ROWS))):
                    continue
                v = [col[k] for col in cols]
                print(f"  {k:<36}{v[0]:>9.3g}{v[1]:>12.3g}{v[2]:>12.3g}{sim[k]:>9.3g}   "
                      + ", ".join(f"{sim[k] / x:.2f}" if x else "—" for x in v))
    return 0


def link_margin(data: str | None) -> int:
    import numpy as np

    from relock.datasets import missing_reason, real_data_root
    from sim.studies import fidelity as F
    from sim.studies.fidelity_link import consistent_share

    root = real_data_root(data)
    if root is None:
        print(f"benchmarks/fidelity.py: {missing_reason()}", file=sys.stderr)
        return 2
    total: dict[float, float] = {}
    n_tags = 0
    for ds in F.datasets_in(root):
        real, truth = F.load_real(root / ds)
        runs = F.replica_of(real, truth, ds)
        reader = runs[0].scenario.reader
        sheet_x = np.array(runs[0].frame[0])  # the banner's long axis in the data frame
        s0 = reader.tag.sensitivity_dbm
        sens = (s0, s0 - 3, s0 - 6, s0 - 9)
        rp = F.longest_passes(real)
        got = {s: sum(consistent_share(rp, t, truth[t], sheet_x, reader, s) for t in truth)
               for s in sens}
        for s in sens:
            total[s - s0] = total.get(s - s0, 0.0) + got[s]
        n_tags += len(truth)
        print(f"{ds}: {len(truth)} tags; expected read as logged (uniform dipole angle), tag "
              "sensitivity " + ", ".join(f"{s:.0f} dBm: {got[s]:.1f}" for s in sens))
        z = {t: float(p[2]) for t, p in truth.items()}
        if max(z.values()) - min(z.values()) > 1.0:
            one = rp.select(np.asarray(rp.antenna).astype(str) == "1")
            high = [t for t in sorted(truth, key=z.get) if z[t] > F.HIGH_TAG_MIN_M]
            shares = [consistent_share(one, t, truth[t], sheet_x, reader, s0) for t in high]
            print(f"  antenna 1, tags above {F.HIGH_TAG_MIN_M} m: share of dipole angles "
                  f"that power their reads at {s0:.0f} dBm: " + ", ".join(
                      f"…{t[-4:]} (z {z[t]:.2f} m) {v:.2f}" for t, v in zip(high, shares)))
    print(f"all {n_tags} tags: " + ", ".join(f"{d:+.0f} dB: {v:.1f}" for d, v in total.items()))
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(add_help=False)
    ap.add_argument("--fig15", action="store_true")
    ap.add_argument("--height", action="store_true")
    ap.add_argument("--pose-tracks", action="store_true")
    ap.add_argument("--link-margin", action="store_true")
    ap.add_argument("--data", default=None)
    ap.add_argument("--seeds", type=int, default=1)
    known, rest = ap.parse_known_args(sys.argv[1:])
    if known.fig15:
        raise SystemExit(fig15(known.data))
    if known.height:
        raise SystemExit(height(known.data, known.seeds))
    if known.link_margin:
        raise SystemExit(link_margin(known.data))
    if known.pose_tracks:
        raise SystemExit(pose_tracks(known.data, known.seeds))
    raise SystemExit(cli_main(sys.argv[1:]))
