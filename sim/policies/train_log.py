"""Training log of `sim.policies.train_ppo`: the episodes as they end, progress with an ETA,
TensorBoard scalars, and the training curve (PNG + CSV).

A decision is one action of one robot (one PPO time step of one env; it is held for the
training's `repeat` env steps). Per ended episode the log keeps a `CurveRow`: the decisions
taken over all robots so far, the episode's raw return (before `VecNormalize`), its
decisions, and from its last info the reliable / known tags, the distance driven and whether
it ended in a collision. The stable-baselines3 callback (`make_callback`, the optional `rl`
extra) fills the rows, records their means under ``episode/*`` in stable-baselines3's
logger (TensorBoard with ``--tb``), prints a progress line every `progress_s` seconds and
stops training at the wall-clock deadline.
"""

from __future__ import annotations

import csv
import math
import sys
import time
from collections.abc import Callable
from dataclasses import astuple, dataclass, fields
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from sim.outputs.outdir import atomic_path, atomic_write_text

__all__ = ["CurveRow", "format_duration", "is_curve_csv", "is_png", "make_callback",
           "read_curve_csv", "rolling_mean", "write_curve_csv", "write_curve_png"]


@dataclass(frozen=True)
class CurveRow:
    """One ended training episode."""

    decisions: int        # decisions over all robots when it ended
    wall_s: float         # training wall time when it ended
    episode_return: float  # the env's reward summed (not normalised)
    length: int           # its decisions
    n_reliable: int
    n_tags: int
    distance_m: float
    collided: bool


_HEADER = [f.name for f in fields(CurveRow)]


def format_duration(seconds: float) -> str:
    """'1h02m', '4m05s', '12s'."""
    s = max(0, int(round(seconds)))
    if s >= 3600:
        return f"{s // 3600}h{s % 3600 // 60:02d}m"
    if s >= 60:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s}s"


def rolling_mean(x: np.ndarray, window: int) -> np.ndarray:
    """Mean of the last `window` values at each index (fewer at the start); (n,) → (n,)."""
    x = np.asarray(x, float)
    if x.size == 0:
        return x
    c = np.concatenate([[0.0], np.cumsum(x)])
    i = np.arange(1, x.size + 1)
    lo = np.maximum(0, i - max(1, int(window)))
    return (c[i] - c[lo]) / (i - lo)


def write_curve_csv(path: str | Path, rows: list[CurveRow]) -> None:
    """The episodes as CSV (header `CurveRow`'s fields), written atomically."""
    lines = [",".join(_HEADER)]
    for r in rows:
        lines.append(",".join(str(int(v)) if isinstance(v, bool) else repr(v) if
                              isinstance(v, float) else str(v) for v in astuple(r)))
    atomic_write_text(Path(path), "\n".join(lines) + "\n")


def read_curve_csv(path: str | Path) -> list[CurveRow]:
    """The rows of `write_curve_csv` (ValueError on another file)."""
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        if reader.fieldnames != _HEADER:
            raise ValueError(f"{path}: not a training curve CSV (header {reader.fieldnames})")
        return [CurveRow(int(d["decisions"]), float(d["wall_s"]), float(d["episode_return"]),
                         int(d["length"]), int(d["n_reliable"]), int(d["n_tags"]),
                         float(d["distance_m"]), bool(int(d["collided"]))) for d in reader]


def is_curve_csv(path: Path) -> bool:
    """Whether `path` is a CSV written by `write_curve_csv`."""
    try:
        with open(path, encoding="utf-8") as f:
            return f.readline().strip() == ",".join(_HEADER)
    except (OSError, UnicodeDecodeError):
        return False


def is_png(path: Path) -> bool:
    """Whether `path` starts with the PNG signature."""
    try:
        with open(path, "rb") as f:
            return f.read(8) == b"\x89PNG\r\n\x1a\n"
    except OSError:
        return False


def write_curve_png(path: str | Path, rows: list[CurveRow], title: str,
                    window: int = 50) -> None:
    """The training curve: episode return, reliable tags (and the share of known tags) and
    the collision rate against decisions, each episode a dot and a rolling mean over the
    last `window` episodes."""
    # matplotlib (~0.2 s) only when a plot is drawn
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    d = np.array([r.decisions for r in rows], float)
    ret = np.array([r.episode_return for r in rows], float)
    rel = np.array([r.n_reliable for r in rows], float)
    share = np.array([r.n_reliable / r.n_tags if r.n_tags else 0.0 for r in rows], float)
    col = np.array([r.collided for r in rows], float)
    fig = Figure(figsize=(11, 7.5))
    FigureCanvasAgg(fig)
    axes = [fig.add_subplot(3, 1, k) for k in (1, 2, 3)]
    w = f"rolling mean of {window} episodes"
    axes[0].scatter(d, ret, s=3, c="0.6", label="episode")
    axes[0].plot(d, rolling_mean(ret, window), c="C0", lw=1.8, label=w)
    axes[0].set_ylabel("episode return")
    axes[1].scatter(d, rel, s=3, c="0.6", label="episode")
    axes[1].plot(d, rolling_mean(rel, window), c="C1", lw=1.8, label=w)
    axes[1].set_ylabel("reliable tags at the end")
    ax_share = axes[1].twinx()
    ax_share.plot(d, 100.0 * rolling_mean(share, window), c="C2", lw=1.2, ls="--",
                  label="% of the layout's tags (rolling)")
    ax_share.set_ylabel("% of tags")
    ax_share.set_ylim(0, 100)
    ax_share.legend(fontsize=7, loc="lower right")
    axes[2].plot(d, 100.0 * rolling_mean(col, window), c="C3", lw=1.8)
    axes[2].set_ylabel("episodes ended by\na collision [%] (rolling)")
    axes[2].set_ylim(bottom=0)
    axes[2].set_xlabel("decisions (one action of one robot)")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="lower right")
    axes[1].legend(fontsize=7, loc="upper left")
    axes[0].set_title(title, fontsize=10)
    fig.tight_layout()
    with atomic_path(Path(path), suffix=".png") as tmp:
        fig.savefig(tmp, dpi=100)


def make_callback(rows: list[CurveRow], seconds: float, max_steps: int | None,
                  progress_s: float | None = 30.0, stream: TextIO | None = None,
                  cpu_time: Callable[[], float] = time.process_time) -> Any:
    """A stable-baselines3 callback that appends a `CurveRow` per ended episode to `rows`,
    records ``episode/*`` means and ``time/decisions_per_s`` in the model's logger, prints a
    progress line (decisions, rate, ETA, the last 50 episodes) every `progress_s` seconds
    of wall clock to `stream` (stderr; None: never), and stops after `seconds`. The rate is
    also given per second of this process's CPU time (a shared machine's wall clock
    understates it): `cpu_time`, this process's by default (with worker processes, theirs
    too)."""
    from stable_baselines3.common.callbacks import BaseCallback

    out = sys.stderr if stream is None else stream

    class _TrainLog(BaseCallback):
        def _on_training_start(self) -> None:
            self.t0 = time.perf_counter()
            self.cpu0 = cpu_time()
            self.t_end = self.t0 + seconds
            self.next_print = self.t0 + (progress_s or 0.0)
            self.n0 = int(self.model.num_timesteps)
            self.lengths = np.zeros(self.training_env.num_envs, np.int64)

        def _on_step(self) -> bool:
            now = time.perf_counter()
            n = int(self.num_timesteps)
            self.lengths += 1
            infos = self.locals.get("infos", [])
            dones = np.asarray(self.locals.get("dones", []))
            for i in np.flatnonzero(dones).tolist():
                info = infos[i]
                ep = info.get("episode", {})
                row = CurveRow(n, now - self.t0, float(ep.get("r", math.nan)),
                               int(self.lengths[i]), int(info.get("n_reliable", 0)),
                               int(info.get("n_tags", 0)), float(info.get("distance_m", 0.0)),
                               bool(info.get("collided", False)))
                self.lengths[i] = 0
                rows.append(row)
                lg = self.logger
                lg.record_mean("episode/return", row.episode_return)
                lg.record_mean("episode/n_reliable", row.n_reliable)
                lg.record_mean("episode/reliable_share",
                               row.n_reliable / row.n_tags if row.n_tags else 0.0)
                lg.record_mean("episode/distance_m", row.distance_m)
                lg.record_mean("episode/collision", float(row.collided))
            rate = (n - self.n0) / max(now - self.t0, 1e-9)
            self.logger.record("time/decisions_per_s", rate)
            self.logger.record("time/decisions_per_cpu_s",
                               (n - self.n0) / max(cpu_time() - self.cpu0, 1e-9))
            if progress_s is not None and now >= self.next_print:
                self.next_print = now + progress_s
                out.write(self.line(n, now, rate) + "\n")
                out.flush()
            return now < self.t_end

        def line(self, n: int, now: float, rate: float) -> str:
            left_s = self.t_end - now
            why = "deadline"
            if max_steps is not None and rate > 0:
                by_steps = (max_steps - n) / rate
                if by_steps < left_s:
                    left_s, why = by_steps, "decisions"
            goal = f"/{max_steps:,}" if max_steps is not None else ""
            last = rows[-50:]
            tail = ""
            if last:
                tail = (f"; last {len(last)} episodes: return "
                        f"{np.mean([r.episode_return for r in last]):.1f}, reliable "
                        f"{np.mean([r.n_reliable for r in last]):.1f} of "
                        f"{np.mean([r.n_tags for r in last]):.0f}, collisions "
                        f"{100 * np.mean([r.collided for r in last]):.0f}%")
            cpu = cpu_time() - self.cpu0
            return (f"train_ppo: {n:,}{goal} decisions, {rate:.1f}/s "
                    f"({(n - self.n0) / max(cpu, 1e-9):.1f} per CPU second, "
                    f"{100 * cpu / max(now - self.t0, 1e-9):.0f}% of a core), "
                    f"{format_duration(now - self.t0)} elapsed, ETA "
                    f"{format_duration(max(left_s, 0.0))} ({why}); {len(rows)} episodes{tail}")

    return _TrainLog()
