"""What the plots and the rerun recording of a run show, as plain picklable arrays.

`plot_inputs` and `recording_input` gather them in the main process (they need the MuJoCo
world); `render_plots` and `write_rrd` turn them into files wherever a `Worker` runs them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from relock import ReadTable
from sim.outputs import evaluation, recording, report, zones
from sim.testbed.localise import Localisation, MethodResult
from sim.testbed.score import tag_zones
from sim.testbed.simulate import Simulation, antenna_pose_fn
from sim.world import RADIO_GEOM_GROUP, World
from slam.pipeline import SlamResult

#: An occupancy grid as `report.plot_map` draws it: (probability (H, W), m/cell, origin xy).
Occupancy = tuple[np.ndarray, float, tuple[float, float]]
#: A box footprint: centre x, y and half extents along x, y [m].
Footprint = tuple[float, float, float, float]


@dataclass(frozen=True)
class MethodPlot:
    """One method's scored estimate rows (M rows: `evaluation.Scored`'s arrays)."""

    antennas: list[str]
    tag: np.ndarray  # (M,) str
    antenna: np.ndarray  # (M,) str
    err_m: np.ndarray  # (M,)
    ci_m: np.ndarray  # (M, 3)
    true_m: np.ndarray  # (M, 3)
    est_m: np.ndarray  # (M, 3)
    reliable: np.ndarray  # (M,) bool


@dataclass(frozen=True)
class PlotInputs:
    """Everything the plots show."""

    methods: dict[str, MethodPlot]
    ci_threshold_m: float
    ate_m: float | None
    gt_xy_m: np.ndarray  # (N, 2)
    est_xy_m: np.ndarray | None  # (N', 2)
    odom_xy_m: np.ndarray  # (N'', 2)
    boxes_xy: list[Footprint]
    occupancy: Occupancy | None
    truth_tags: np.ndarray  # (T,) str
    truth_pos_m: np.ndarray  # (T, 3)
    zones: zones.Zones
    antenna_z_m: dict[str, float]


def plot_inputs(sim_: Simulation, poses: Localisation, methods: Mapping[str, MethodResult],
                ci_threshold_m: float, ate_m: float | None) -> PlotInputs:
    """What the plots show, from the run's steps."""
    per_method = {}
    for name, mr in methods.items():
        sc = evaluation.score(mr.estimates, sim_.truth_tags, sim_.truth_pos_m)
        per_method[name] = MethodPlot(list(evaluation.antenna_ids(sc)), np.asarray(sc.tag),
                                      np.asarray(sc.antenna), sc.err_m, sc.ci_m, sc.true_m,
                                      sc.est_m, sc.reliable)
    est = poses.slam.trajectory if poses.slam is not None else None
    return PlotInputs(
        per_method, ci_threshold_m, ate_m,
        gt_xy_m=np.asarray(sim_.motion.trajectory_gt.positions_xyz)[:, :2],
        est_xy_m=np.asarray(est.positions_xyz)[:, :2] if est is not None else None,
        odom_xy_m=np.asarray(sim_.motion.odometry.positions_xyz)[:, :2],
        boxes_xy=box_footprints(sim_.world), occupancy=_occupancy(poses.slam),
        truth_tags=np.asarray(sim_.truth_tags).astype(str),
        truth_pos_m=np.asarray(sim_.truth_pos_m, float), zones=tag_zones(sim_),
        antenna_z_m=antenna_heights(sim_),
    )


def antenna_heights(sim_: Simulation) -> dict[str, float]:
    """Each antenna's median height over the drive [m]."""
    pos = sim_.motion.antenna_pos_m  # (N, A, 3)
    ids = list(sim_.world.antenna_ids)
    if pos is None or len(pos) == 0:
        return {}
    return {a: float(np.median(pos[:, k, 2])) for k, a in enumerate(ids)}


def elevation_panels(inp: PlotInputs, m: MethodPlot) -> list[report.ElevationPanel]:
    """One `report.ElevationPanel` per zone of the run's tags, with method m's fused rows."""
    z = inp.zones
    fused = m.antenna == "fused"
    idx = {t: i for i, t in enumerate(inp.truth_tags.tolist())}
    est_tag = np.array([idx.get(str(t), -1) for t in m.tag[fused]], int)
    heard = np.zeros(len(inp.truth_tags), bool)
    heard[est_tag[est_tag >= 0]] = True
    est, ci, rel = m.est_m[fused], m.ci_m[fused], m.reliable[fused]
    panels = []
    for k, name in enumerate(z.names):
        members = np.flatnonzero(z.zone == k)
        if members.size == 0:
            continue
        u = z.axis[k]
        local = np.full(len(inp.truth_tags), -1)
        local[members] = np.arange(members.size)
        sel = (est_tag >= 0) & np.isin(est_tag, members)
        ci_u = np.hypot(*(ci[sel, j] * u[j] if u[j] else np.zeros(int(sel.sum()))
                          for j in (0, 1)))
        panels.append(report.ElevationPanel(
            name=name, u_label=z.axis_label[k],
            truth_uz=np.c_[inp.truth_pos_m[members] @ u, inp.truth_pos_m[members, 2]],
            heard=heard[members], est_uz=np.c_[est[sel] @ u, est[sel, 2]],
            ci_uz=np.c_[ci_u, ci[sel, 2]], reliable=rel[sel],
            truth_of_est=local[est_tag[sel]]))
    return panels


def render_plots(d: Path, inp: PlotInputs) -> None:
    """The run's PNG plots into directory d."""
    for name, m in inp.methods.items():
        ant = m.antenna
        labels = [f"antenna {a}" for a in m.antennas] + ["fused"]
        errs = {lab: m.err_m[ant == (lab.split()[-1] if lab != "fused" else "fused")]
                for lab in labels}
        report.plot_error_cdf(d / f"error_cdf_{name}.png", errs,
                              title=f"Localisation error CDF — method {name!r}")
        ci = m.ci_m
        ci_max = np.max(np.where(np.isfinite(ci), ci, np.inf), axis=-1)
        report.plot_error_vs_ci(d / f"error_vs_ci_{name}.png", m.err_m, ci_max,
                                np.where(ant == "fused", "fused", "antenna " + ant),
                                threshold_m=inp.ci_threshold_m,
                                title=f"Error vs CI95 — method {name!r}")
        fused = ant == "fused"
        if fused.any():
            report.plot_map(
                d / f"map_tags_{name}.png", true_xy_m=m.true_m[fused, :2],
                est_xy_m=m.est_m[fused, :2], ci_xy_m=ci[fused, :2],
                reliable=m.reliable[fused], trajectory_xy_m=inp.gt_xy_m,
                boxes_xy=inp.boxes_xy, occupancy=inp.occupancy,
                title=f"Tags (fused, method {name!r}): truth x, estimates with CI95",
            )
            report.plot_elevation(
                d / f"elevation_tags_{name}.png", elevation_panels(inp, m),
                antenna_z_m=inp.antenna_z_m,
                title=f"Tags seen from the front, one panel per face (fused, method {name!r})")
    report.plot_trajectories(
        d / "trajectory.png", gt_xy_m=inp.gt_xy_m, est_xy_m=inp.est_xy_m,
        odom_xy_m=inp.odom_xy_m, ate_rmse_m=inp.ate_m,
    )


def _occupancy(slam_result: SlamResult | None) -> Occupancy | None:
    grid = slam_result.grid if slam_result is not None else None
    if grid is None:
        return None
    o = np.asarray(grid.origin_xy, float)
    return (np.asarray(grid.probability(), float), float(grid.resolution_m), (o[0], o[1]))


def scene_boxes(world: World) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centres (B, 3), half sizes (B, 3), quats wxyz (B, 4) of radio box geoms (group 3)."""
    m, dd = world.model, world.data
    mujoco.mj_kinematics(m, dd)
    sel = (m.geom_type == mujoco.mjtGeom.mjGEOM_BOX) & (m.geom_group == RADIO_GEOM_GROUP)
    idx = np.nonzero(sel)[0]
    centers = np.array(dd.geom_xpos[idx], float).reshape(-1, 3)
    half = np.array(m.geom_size[idx], float).reshape(-1, 3)
    quats = np.zeros((idx.size, 4))
    for k, g in enumerate(idx):  # one conversion per static box, once per run
        mujoco.mju_mat2Quat(quats[k], dd.geom_xmat[g])
    return centers, half, quats


def box_footprints(world: World) -> list[Footprint]:
    """Footprints of the world's radio boxes taller than 2 cm (axis-aligned bounds)."""
    c, h, q = scene_boxes(world)
    out = []
    for ci, hi, qi in zip(c, h, q):
        w, x, y, z = qi
        yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        hx = abs(np.cos(yaw)) * hi[0] + abs(np.sin(yaw)) * hi[1]
        hy = abs(np.sin(yaw)) * hi[0] + abs(np.cos(yaw)) * hi[1]
        if hi[2] > 0.02:
            out.append((float(ci[0]), float(ci[1]), float(hx), float(hy)))
    return out


def write_rrd(path: Path, inp: recording.RecordingInput, recording_id: str) -> None:
    """`recording.rrd` from `recording_input`."""
    recording.write_recording(path, inp, recording_id=recording_id)


def recording_id(sim_: Simulation) -> str:
    return f"{sim_.scenario.name}-seed{int(sim_.scenario.seed)}"


def recording_input(sim_: Simulation, poses: Localisation,
                    methods: Mapping[str, MethodResult]) -> recording.RecordingInput:
    """What the recording shows (the simulation with every scan cast)."""
    world, motion, reads = sim_.world, sim_.motion, poses.reads
    gt = motion.trajectory_gt
    ids = list(world.antenna_ids)
    ant_gt = motion.antenna_pos_m  # (N, A, 3) at gt.t_s, from the drive
    if ant_gt is None or len(ant_gt) != len(gt.t_s):
        ant_gt, _ = antenna_pose_fn(gt, ids, world.T_base_antenna)(gt.t_s)
    base_est, ant_est = None, None
    est_traj = poses.slam.trajectory if poses.slam is not None else None
    if est_traj is not None:
        base_est = recording.PoseSeries(est_traj.t_s, est_traj.positions_xyz, est_traj.quats_wxyz)
        ant_est, _ = antenna_pose_fn(est_traj, ids, world.T_base_antenna)(est_traj.t_s)
    scan_t, pts_w, offs = _scans_shown(sim_)
    centers, half, quats = scene_boxes(world)
    layers = {}
    for name, mr in methods.items():
        e = mr.estimates
        f = np.asarray(e.antenna) == "fused"
        layers[name] = recording.TagLayer(
            np.asarray(e.tag)[f], np.c_[e.x, e.y, e.z][f], np.c_[e.ci_x, e.ci_y, e.ci_z][f],
            np.asarray(e.reliable)[f],
        )
    st, rate, nrel = _time_series(sim_, reads, layers)
    return recording.RecordingInput(
        base_gt=recording.PoseSeries(gt.t_s, gt.positions_xyz, gt.quats_wxyz),
        base_est=base_est, antenna_ids=ids, antenna_gt_m=ant_gt, antenna_est_m=ant_est,
        box_centers_m=centers, box_half_sizes_m=half, box_quats_wxyz=quats,
        scan_t_s=scan_t, scan_points_m=pts_w, scan_offsets=offs,
        read_t_s=np.asarray(reads.t_s), read_pos_m=np.asarray(reads.antenna_pos_m),
        read_phase_rad=np.asarray(reads.phase_rad),
        true_tags=sim_.truth_tags, true_pos_m=sim_.truth_pos_m, estimates=layers,
        series_t_s=st, reads_per_s=rate, reliable_tags=nrel,
    )


def _scans_shown(sim_: Simulation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Times (S,), world-frame points (P, 3) [m] and offsets (S + 1,) of the scans the
    recording shows."""
    scans, gt = sim_.motion.scans, sim_.motion.trajectory_gt
    shown = recording.scans_shown(len(scans))
    scan_t = np.asarray(scans.t_s)[shown]
    T_wl = gt.sample_se3(scan_t, outside="clamp") @ np.asarray(scans.T_base_lidar, float)
    parts = [np.asarray(scans.scan(int(k)), float) for k in shown]
    counts = np.array([len(p) for p in parts], np.int64)
    offs = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    which = np.repeat(np.arange(len(counts)), counts)
    pts = np.concatenate(parts) if parts else np.zeros((0, 3))
    pts_w = np.einsum("nij,nj->ni", T_wl[which, :3, :3], pts) + T_wl[which, :3, 3]
    return scan_t, pts_w, offs


def _time_series(sim_: Simulation, reads: ReadTable, layers: Mapping[str, recording.TagLayer]
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Seconds (K,), reads per second (K,) and reliable tags (K,) over the run: the fused
    estimate of our method counts from each tag's last read."""
    dur = float(sim_.scenario.duration_s)
    st = np.arange(1.0, max(dur, 1.0) + 1e-9, 1.0)
    tags_r = np.asarray(reads.tag)
    t_r = np.asarray(reads.t_s)
    order = np.argsort(tags_r, kind="stable")
    u, first = np.unique(tags_r[order], return_index=True)
    last_t = np.maximum.reduceat(t_r[order], first) if u.size else np.zeros(0)
    rel_layer = layers.get("ours") or next(iter(layers.values()), None)
    rel_tags = rel_layer.tags[rel_layer.reliable] if rel_layer else np.zeros(0, str)
    tag_rel = np.isin(u, rel_tags)
    rate, nrel = recording.time_series(st, t_r, last_t, tag_rel)
    return st, rate, nrel
