"""SLAM speed and accuracy on a synthetic 3-minute lab run (lidar 10 Hz).

Prints ms per scan for lidar odometry, mapping and the particle filter, the real-time factor
(simulated seconds per wall-clock second; the baseline is real time, measured in this run),
and ATE / heading RMSE against ground truth.

    .venv/bin/python benchmarks/slam_speed.py [--3d] [--duration 180] [--threads 1]
        [--every-scan]

By default SLAM registers only the scans taken after enough wheel-odometry motion (see
`SlamConfig.scan_min_m`); the per-scan figures are per registered scan, and the share of
scans registered is printed. `--every-scan` registers them all (the former behaviour).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from slam import SlamConfig, run_slam
from slam import synthetic as sy
from slam.odometry import OdometryConfig
from slam.trajectory import Trajectory, ate, rpe


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--3d", dest="three_d", action="store_true", help="16-ring 3D lidar")
    ap.add_argument(
        "--scene",
        choices=["lab", "warehouse"],
        default="lab",
        help="lab: 10x8 m room, 'S' route in --duration; warehouse: 40x24 m hall, 158 m of "
        "aisles at 0.5 m/s (--duration ignored)",
    )
    ap.add_argument("--duration", type=float, default=180.0, help="run length [s]")
    ap.add_argument("--threads", type=int, default=1, help="KISS-ICP threads (0: all)")
    ap.add_argument("--range-noise", type=float, default=0.01, help="lidar range noise [m]")
    ap.add_argument("--every-scan", action="store_true", help="register every scan")
    args = ap.parse_args()

    def path(speed_mps: float, rate_hz: float = 100.0) -> Trajectory:
        return sy.s_path((1.0, 4.0), 8.0, 1.2, 6.0, speed_mps, rate_hz)

    if args.scene == "lab":
        scene, max_range_m = sy.lab_room(), 8.0
        gt = path(path(1.0, 10.0).t_s[-1] / args.duration)  # the "S" in exactly `duration`
    else:
        scene, max_range_m = sy.warehouse(), 20.0
        aisles = [(1.5, 1.5), (38.5, 1.5), (38.5, 5.4), (2.0, 5.4), (2.0, 9.4), (38.5, 9.4)]
        aisles += [(38.5, 13.4), (2.0, 13.4)]
        gt = sy.waypoint_path(np.array(aisles), 0.5, 0.5)
    T_bl = np.eye(4)
    T_bl[:3, 3] = [0.1, 0.0, 0.3]
    t0 = time.perf_counter()
    scans = sy.simulate_scans(
        scene,
        gt,
        10.0,
        T_bl,
        np.random.default_rng(0),
        planar=not args.three_d,
        range_noise_m=args.range_noise,
        max_range_m=max_range_m,
        n_azimuth=360,
        n_rings=16,
    )
    t_sim = time.perf_counter() - t0
    odo = sy.wheel_odometry(
        gt,
        np.random.default_rng(1),
        trans_noise=0.02,
        yaw_noise_rad_per_sqrt_m=0.01,
        yaw_bias_rad_per_m=0.01,
        scale_bias=0.02,
    )
    cfg = SlamConfig(
        odometry=OdometryConfig(max_threads=args.threads),
        **({"scan_min_m": 0.0} if args.every_scan else {}),
    )
    t0, c0 = time.perf_counter(), time.process_time()
    res = run_slam(scans, odo, cfg, np.random.default_rng(2))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    sim_s = float(scans.t_s[-1] - scans.t_s[0])
    route_m = float(np.sum(np.linalg.norm(np.diff(gt.positions_xyz, axis=0), axis=1)))
    a, a_lio, a_odo = ate(res.trajectory, gt), ate(res.lidar_odometry, gt), ate(odo, gt)
    r = rpe(res.trajectory, gt, delta=10)
    st = res.stats
    kind = "3D 16-ring" if args.three_d else "planar"
    print(
        f"scene: {args.scene}, {kind} lidar 10 Hz, {len(scans)} scans, "
        f"route {route_m:.0f} m, "
        f"{len(scans.points_xyz) / len(scans):.0f} points/scan, {sim_s:.0f} s simulated "
        f"(scan synthesis {t_sim:.1f} s, not counted)"
    )
    print(
        f"registered {100 * st['registered_fraction']:.0f} % of the scans "
        "(per-scan figures below: per registered scan)"
    )
    print(f"odometry  {st['odometry_ms_per_scan']:7.2f} ms/scan  (KISS-ICP + wheel fusion)")
    print(
        f"mapping   {st['mapping_ms_per_scan']:7.2f} ms/scan  (grid + cloud, "
        f"{st['keyframes']:.0f} keyframes)"
    )
    print(
        f"filter    {st['filter_ms_per_scan']:7.2f} ms/scan  (MCL, mean "
        f"{st['mean_particles']:.0f} particles, {st['injection_steps']:.0f} injecting steps)"
    )
    print(f"total     {1e3 * wall / len(scans):7.2f} ms per scan of the log, wall {wall:.2f} s, "
          f"CPU {cpu:.2f} s")
    print(
        f"real-time factor: {sim_s / wall:.1f}x wall-clock, {sim_s / cpu:.1f}x per CPU-second "
        "(baseline: real time; target >= 10x on 2 cores; wall-clock suffers on a shared machine)"
    )
    print(
        f"ATE RMSE  slam {100 * a.rmse_m:.2f} cm (max {100 * a.max_m:.2f})  "
        f"lidar odometry {100 * a_lio.rmse_m:.2f} cm  wheel odometry {100 * a_odo.rmse_m:.2f} cm"
    )
    print(
        f"heading   slam {np.rad2deg(a.heading_rmse_rad):.3f} deg  "
        f"lidar odometry {np.rad2deg(a_lio.heading_rmse_rad):.3f} deg  "
        f"wheel odometry {np.rad2deg(a_odo.heading_rmse_rad):.3f} deg"
    )
    print(f"RPE (1 s) slam {100 * r.rmse_m:.2f} cm")


if __name__ == "__main__":
    main()
