"""A rerun (.rrd) recording of one run, from plain arrays (rerun-sdk 0.41).

Entities (timeline `sim_time`, a duration in s):
- `world/scene/boxes`            static Boxes3D of the radio-relevant boxes
- `world/robot/gt`, `world/robot/est`   Transform3D of the base over time (+ axes)
- `world/trajectory/gt`, `.../est`      static LineStrips3D of the base path
- `world/antennas/gt`, `.../est`        Points3D of the antenna phase centres over time
- `world/lidar`                  Points3D of each (decimated) scan in the world frame
- `world/reads`                  Points3D at the reading antenna, coloured by phase (hue)
- `world/tags/true`              static Points3D of the true tag positions
- `world/tags/<method>`          static Ellipsoids3D: estimate with CI95 half-widths
- `plots/reads_per_s`, `plots/reliable_tags`   Scalars over time
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the type only: rerun is imported on use (below)
    from rerun import RecordingStream

#: Name of the time axis in the recording.
TIMELINE = "sim_time"


class RecordingError(ValueError):
    """Inconsistent arrays handed to the recording writer."""


@dataclass(frozen=True)
class PoseSeries:
    """Base poses over time: t_s (N,), positions_xyz (N, 3) [m], quats_wxyz (N, 4)."""

    t_s: np.ndarray
    positions_xyz: np.ndarray
    quats_wxyz: np.ndarray


@dataclass(frozen=True)
class TagLayer:
    """Estimated tags of one method: positions (T, 3), CI95 half-widths (T, 3) [m]."""

    tags: np.ndarray
    pos_m: np.ndarray
    ci_m: np.ndarray
    reliable: np.ndarray


@dataclass(frozen=True)
class RecordingInput:
    """Everything the recording shows, as plain arrays (world frame, SI units)."""

    base_gt: PoseSeries
    base_est: PoseSeries | None = None
    antenna_ids: Sequence[str] = ()
    antenna_gt_m: np.ndarray | None = None  # (N, A, 3) at base_gt.t_s
    antenna_est_m: np.ndarray | None = None  # (N', A, 3) at base_est.t_s
    box_centers_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    box_half_sizes_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    box_quats_wxyz: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    scan_t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    scan_points_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # world frame
    scan_offsets: np.ndarray = field(default_factory=lambda: np.zeros(1, np.int64))
    read_t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    read_pos_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    read_phase_rad: np.ndarray = field(default_factory=lambda: np.zeros(0))
    true_tags: np.ndarray = field(default_factory=lambda: np.zeros(0, str))
    true_pos_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    estimates: Mapping[str, TagLayer] = field(default_factory=dict)
    series_t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    reads_per_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    reliable_tags: np.ndarray = field(default_factory=lambda: np.zeros(0))


def phase_colors(phase_rad: np.ndarray) -> np.ndarray:
    """RGB uint8 (N, 3) colours: hue = phase / 2π, full saturation and value."""
    h = np.mod(np.asarray(phase_rad, float), 2 * np.pi) / (2 * np.pi) * 6.0
    x = 1.0 - np.abs(np.mod(h, 2.0) - 1.0)
    sector = np.floor(h).astype(int) % 6
    one, zero = np.ones_like(h), np.zeros_like(h)
    table = [
        (one, x, zero), (x, one, zero), (zero, one, x),
        (zero, x, one), (x, zero, one), (one, zero, x),
    ]
    rgb = np.zeros((h.size, 3))
    for s, (r, g, b) in enumerate(table):
        m = sector == s
        rgb[m] = np.stack([r[m], g[m], b[m]], -1)
    return (rgb * 255).round().astype(np.uint8)


def _xyzw(q_wxyz: np.ndarray) -> np.ndarray:
    q = np.asarray(q_wxyz, float).reshape(-1, 4)
    return q[:, [1, 2, 3, 0]]


def write_recording(path: str | os.PathLike[str], rec_in: RecordingInput, *,
                    recording_id: str = "relock-testbed", max_scans: int = 300,
                    max_points_per_scan: int = 1000, pose_rate_hz: float = 10.0) -> None:
    """Write `rec_in` to the .rrd file `path` (scans and poses decimated to keep it small)."""
    # rerun (~0.2 s) on use: only runs that write a recording load it
    import rerun as rr

    rec = open_recording(path, recording_id)
    try:
        _log_all(rr, rec, rec_in, max_scans, max_points_per_scan, pose_rate_hz)
        rec.flush()
    finally:
        rec.disconnect()


def open_recording(path: str | os.PathLike[str], recording_id: str) -> RecordingStream:
    """A rerun RecordingStream saving to `path` whose content depends only on what is logged:
    the given recording id (never a random one), no wall-clock `log_time` timeline, no
    recording properties (they carry the start time), and chunks cut only by size (never
    by the batcher's clock). What still differs between two identical recordings is rerun's
    own bookkeeping: each row and chunk gets a time-based unique id, and the writer's byte
    order of Arrow metadata varies from process to process (see `decoded_content`)."""
    # rerun (~0.2 s) on use: only runs that write a recording load it
    import rerun as rr

    rec = rr.RecordingStream("relock_testbed", recording_id=recording_id, send_properties=False,
                             batcher_config=rr.ChunkBatcherConfig.NEVER())
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    rec.save(os.fspath(path))
    return rec


def decoded_content(path: str | os.PathLike[str]) -> list[tuple[str, bytes]]:
    """The content of an .rrd file without rerun's ids: per chunk, its entity path and its
    Arrow data (IPC bytes) with the row-id column and the chunk id left out; sorted."""
    # rerun (~0.2 s) on use: only runs that write a recording load it
    import pyarrow as pa
    from rerun.chunk import RrdReader

    out = []
    for c in RrdReader(os.fspath(path)).stream().to_chunks():
        rb = c.to_record_batch()
        keep = [i for i, f in enumerate(rb.schema) if f.name != "rerun.controls.RowId"]
        rb = rb.select(keep)
        md = {k: v for k, v in (rb.schema.metadata or {}).items() if k != b"rerun:id"}
        schema = pa.schema([f.with_metadata(dict(sorted((f.metadata or {}).items())))
                            for f in rb.schema], metadata=dict(sorted(md.items())))
        rb = pa.RecordBatch.from_arrays(rb.columns, schema=schema)
        sink = pa.BufferOutputStream()
        with pa.ipc.new_stream(sink, rb.schema) as w:
            w.write_batch(rb)
        out.append((c.entity_path, sink.getvalue().to_pybytes()))
    return sorted(out)


def scans_shown(n_scans: int, max_scans: int = 300) -> np.ndarray:
    """Indices of the scans a recording shows: at most max_scans, evenly spread."""
    if n_scans <= 0:
        return np.zeros(0, int)
    return np.unique(np.linspace(0, n_scans - 1, min(max_scans, n_scans)).round().astype(int))


def _decimate(t_s: np.ndarray, rate_hz: float) -> np.ndarray:
    """Indices of `t_s` keeping at most one sample per 1/rate_hz bin (first of each bin)."""
    if t_s.size == 0:
        return np.zeros(0, int)
    b = np.floor((t_s - t_s[0]) * rate_hz).astype(np.int64)
    return np.nonzero(np.r_[True, b[1:] != b[:-1]])[0]


def _log_all(rr: ModuleType, rec: RecordingStream, d: RecordingInput, max_scans: int,
             max_pts: int, rate_hz: float) -> None:
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    if len(d.box_centers_m):
        rec.log(
            "world/scene/boxes",
            rr.Boxes3D(
                centers=d.box_centers_m, half_sizes=d.box_half_sizes_m,
                quaternions=_xyzw(d.box_quats_wxyz), colors=[160, 160, 160],
                fill_mode="majorwireframe",
            ),
            static=True,
        )
    for name, ps, ant in (("gt", d.base_gt, d.antenna_gt_m), ("est", d.base_est, d.antenna_est_m)):
        if ps is None or len(ps.t_s) == 0:
            continue
        t = np.asarray(ps.t_s, float)
        k = _decimate(t, rate_hz)
        color = [0, 180, 0] if name == "gt" else [40, 90, 255]
        rec.send_columns(
            f"world/robot/{name}",
            indexes=[rr.TimeColumn(TIMELINE, duration=t[k])],
            columns=rr.Transform3D.columns(
                translation=np.asarray(ps.positions_xyz)[k], quaternion=_xyzw(ps.quats_wxyz)[k]
            ),
        )
        rec.log(f"world/robot/{name}", rr.TransformAxes3D(0.3), static=True)
        rec.log(
            f"world/robot/{name}/body",
            rr.Boxes3D(centers=[[0, 0, 0.15]], half_sizes=[[0.25, 0.2, 0.15]], colors=[color]),
            static=True,
        )
        rec.log(
            f"world/trajectory/{name}",
            rr.LineStrips3D([np.asarray(ps.positions_xyz)[k]], colors=[color]),
            static=True,
        )
        if ant is not None and len(ant):
            ant = np.asarray(ant, float)[k]  # (n, A, 3)
            n, a = ant.shape[:2]
            ids = np.asarray(list(d.antenna_ids), dtype=str)
            labels = np.tile(ids, n) if ids.size == a else None
            rec.send_columns(
                f"world/antennas/{name}",
                indexes=[rr.TimeColumn(TIMELINE, duration=t[k])],
                columns=rr.Points3D.columns(
                    positions=ant.reshape(-1, 3), colors=np.tile(color, (n * a, 1)),
                    radii=np.full(n * a, 0.03, np.float32),
                    **({"labels": labels} if labels is not None else {}),
                ).partition(np.full(n, a)),
            )
    # lidar
    s = np.asarray(d.scan_t_s, float)
    if s.size:
        offs = np.asarray(d.scan_offsets, np.int64)
        keep = scans_shown(s.size, max_scans)
        chunks, lens = [], []
        for i in keep:
            p = np.asarray(d.scan_points_m[offs[i]:offs[i + 1]], np.float32)
            if len(p) > max_pts:
                p = p[np.linspace(0, len(p) - 1, max_pts).round().astype(int)]
            chunks.append(p)
            lens.append(len(p))
        pts = np.concatenate(chunks) if chunks else np.zeros((0, 3), np.float32)
        rec.send_columns(
            "world/lidar",
            indexes=[rr.TimeColumn(TIMELINE, duration=s[keep])],
            columns=rr.Points3D.columns(
                positions=pts, colors=np.tile([230, 120, 0], (len(pts), 1)),
                radii=np.full(len(pts), 0.01, np.float32),
            ).partition(np.asarray(lens)),
        )
    # reads, grouped into 1/rate_hz bins
    rt = np.asarray(d.read_t_s, float)
    if rt.size:
        order = np.argsort(rt, kind="stable")
        rt = rt[order]
        b = np.floor((rt - rt[0]) * rate_hz).astype(np.int64)
        starts = np.nonzero(np.r_[True, b[1:] != b[:-1]])[0]
        lens = np.diff(np.r_[starts, rt.size])
        rec.send_columns(
            "world/reads",
            indexes=[rr.TimeColumn(TIMELINE, duration=rt[starts])],
            columns=rr.Points3D.columns(
                positions=np.asarray(d.read_pos_m, float)[order],
                colors=phase_colors(np.asarray(d.read_phase_rad)[order]),
                radii=np.full(rt.size, 0.02, np.float32),
            ).partition(lens),
        )
    # tags
    if len(d.true_tags):
        rec.log(
            "world/tags/true",
            rr.Points3D(d.true_pos_m, labels=np.asarray(d.true_tags).astype(str),
                        colors=[0, 200, 0], radii=0.02, show_labels=False),
            static=True,
        )
    for method, layer in d.estimates.items():
        pos = np.asarray(layer.pos_m, float)
        ok = np.all(np.isfinite(pos), axis=-1)
        ci = np.asarray(layer.ci_m, float)
        ci = np.where(np.isfinite(ci), np.clip(ci, 0.005, 5.0), 5.0)
        rel = np.asarray(layer.reliable, bool)
        colors = np.where(rel[:, None], [[40, 90, 255]], [[230, 40, 40]])
        rec.log(
            f"world/tags/{method}",
            rr.Ellipsoids3D(
                centers=pos[ok], half_sizes=ci[ok], colors=colors[ok],
                labels=np.asarray(layer.tags).astype(str)[ok], show_labels=False,
                fill_mode="majorwireframe",
            ),
            static=True,
        )
    st = np.asarray(d.series_t_s, float)
    if st.size:
        for name, values in (("reads_per_s", d.reads_per_s), ("reliable_tags", d.reliable_tags)):
            rec.send_columns(
                f"plots/{name}",
                indexes=[rr.TimeColumn(TIMELINE, duration=st)],
                columns=rr.Scalars.columns(scalars=np.asarray(values, float)),
            )


def recorded_entities(path: str | os.PathLike[str]) -> set[str]:
    """Entity paths present in an .rrd file, read back with rerun's own reader."""
    # rerun (~0.2 s) on use: only runs that write a recording load it
    from rerun.chunk import RrdReader

    return {c.entity_path for c in RrdReader(os.fspath(path)).stream().to_chunks()}


def time_series(t_s: np.ndarray, read_t_s: np.ndarray, tag_last_read_t_s: np.ndarray,
                tag_reliable: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reads per second (1 s bins ending at `t_s`) and reliable tags over time.

    A tag counts as reliable from the time of its last read onwards if its final estimate
    is reliable (the estimator itself runs once, after the drive).
    """
    t_s = np.asarray(t_s, float)
    rt = np.sort(np.asarray(read_t_s, float))
    rate = (np.searchsorted(rt, t_s, "right") - np.searchsorted(rt, t_s - 1.0, "right")) / 1.0
    last = np.sort(np.asarray(tag_last_read_t_s, float)[np.asarray(tag_reliable, bool)])
    return rate.astype(float), np.searchsorted(last, t_s, "right").astype(float)
