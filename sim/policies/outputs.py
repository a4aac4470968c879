"""What `testbed policies --out DIR` leaves beside its tables: a rerun recording and a plot.

- `policies.rrd` (rerun-sdk 0.41, timeline `sim_time`): per env `<env>/tags/true` (static
  Points3D) and per episode `<env>/<policy>/seed<N>/` (`seed<N>/repeat<K>/` for repeats
  K ≥ 1 of `testbed policies --repeats`): `path` (static LineStrips3D of the
  true base path), `robot` (Points3D of the base over time), `tags` (static Ellipsoids3D of
  the final estimates with their CI95 half-widths, reliable ones green) and the Scalars
  `plots/<env>/<policy>/seed<N>/reliable_tags` over time.
- `policies.png`: per env, the first seed's true base path (its repeat 0) of every policy over
  the true tags (top view), and its reliable tags against metres driven.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from sim.outputs.outdir import atomic_path
from sim.outputs.recording import open_recording

#: Name of the time axis in the recording (as in `sim.outputs.recording`).
TIMELINE = "sim_time"


@dataclass(frozen=True)
class EpisodeTrace:
    """One episode step by step (K steps) and its final tag estimates (T tags)."""

    env: str
    policy: str
    seed: int
    t_s: np.ndarray  # (K,) [s]
    pose_gt: np.ndarray  # (K, 3) x [m], y [m], yaw [rad]
    distance_m: np.ndarray  # (K,) cumulative [m]
    n_reliable: np.ndarray  # (K,)
    true_pos_m: np.ndarray  # (T, 3)
    est_pos_m: np.ndarray  # (T, 3), NaN where unsolved
    ci_m: np.ndarray  # (T, 3) CI95 half-widths, inf where unsolved
    reliable: np.ndarray  # (T,) bool
    repeat: int = 0  # `sim.policies.evaluate.run_episode`'s repeat


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in text)


def write_recording(path: str | os.PathLike[str], traces: list[EpisodeTrace]) -> None:
    """Write the episodes to the .rrd file `path`."""
    import rerun as rr  # the SDK (~0.3 s) only when a recording is written

    rec = open_recording(path, "relock-testbed-policies")
    try:
        rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        done_envs: set[str] = set()
        for tr in traces:
            env = _slug(tr.env)
            if env not in done_envs:
                rec.log(f"{env}/tags/true", rr.Points3D(tr.true_pos_m, radii=0.02,
                                                       colors=[[200, 200, 200]]), static=True)
                done_envs.add(env)
            episode = f"seed{tr.seed}" + (f"/repeat{tr.repeat}" if tr.repeat else "")
            root = f"{env}/{_slug(tr.policy)}/{episode}"
            xyz = np.column_stack([tr.pose_gt[:, :2], np.zeros(tr.t_s.size)])
            rec.log(f"{root}/path", rr.LineStrips3D([xyz], colors=[[60, 120, 220]]), static=True)
            if tr.t_s.size:
                rec.send_columns(f"{root}/robot",
                                 indexes=[rr.TimeColumn(TIMELINE, duration=tr.t_s)],
                                 columns=rr.Points3D.columns(positions=xyz).partition(
                                     np.ones(tr.t_s.size, int)))
                rec.send_columns(f"plots/{env}/{_slug(tr.policy)}/{episode}/reliable_tags",
                                 indexes=[rr.TimeColumn(TIMELINE, duration=tr.t_s)],
                                 columns=rr.Scalars.columns(
                                     scalars=tr.n_reliable.astype(float)))
            ok = np.all(np.isfinite(tr.est_pos_m), axis=1) & np.all(np.isfinite(tr.ci_m), axis=1)
            if ok.any():
                colors = np.where(tr.reliable[ok, None], [[40, 180, 60]], [[230, 140, 30]])
                rec.log(f"{root}/tags", rr.Ellipsoids3D(
                    centers=tr.est_pos_m[ok], half_sizes=np.maximum(tr.ci_m[ok], 1e-3),
                    colors=colors.astype(np.uint8)), static=True)
        rec.flush()
    finally:
        rec.disconnect()


def write_plot(path: str | os.PathLike[str], traces: list[EpisodeTrace]) -> None:
    """Write `policies.png`: per env, top view of the paths and reliable tags vs metres."""
    # matplotlib (~0.2 s) only when a plot is drawn
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    envs = list(dict.fromkeys(t.env for t in traces))
    fig = Figure(figsize=(11, 4.2 * max(len(envs), 1)))
    FigureCanvasAgg(fig)
    for row, env in enumerate(envs):
        first: dict[str, EpisodeTrace] = {}
        for t in traces:
            if t.env == env and t.policy not in first:
                first[t.policy] = t
        ax_map = fig.add_subplot(len(envs), 2, 2 * row + 1)
        ax_rel = fig.add_subplot(len(envs), 2, 2 * row + 2)
        any_t = next(iter(first.values()))
        ax_map.scatter(any_t.true_pos_m[:, 0], any_t.true_pos_m[:, 1], s=6, c="0.7",
                       label="tags (true)")
        for name, t in first.items():
            ax_map.plot(t.pose_gt[:, 0], t.pose_gt[:, 1], lw=1.5, label=name)
            ax_rel.plot(t.distance_m, t.n_reliable, lw=1.5, label=name)
        ax_map.set_aspect("equal", adjustable="datalim")
        ax_map.set_xlabel("x [m]")
        ax_map.set_ylabel("y [m]")
        ax_map.set_title(f"{env}: true base paths (seed {any_t.seed})")
        ax_map.legend(fontsize=7, loc="best")
        ax_rel.set_xlabel("metres driven")
        ax_rel.set_ylabel("reliable tags")
        ax_rel.set_title(f"{env}: reliable tags vs distance (seed {any_t.seed})")
        ax_rel.grid(alpha=0.3)
        ax_rel.legend(fontsize=7, loc="best")
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110)
