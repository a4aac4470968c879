"""The face follower's map: `FaceMap`'s binned query against a scan of every point.

    python benchmarks/face_map.py [--layout 2003] [--step-s 0.05]

Drives `face` through one Procgen-v4 episode, records what its map is given and asked, then
replays that stream through `sim.policies.scripted.FaceMap` and through a scan of every point
so far (what `FaceFollow` did before the map was binned), in this process. Prints CPU per
step for each over the episode's quarters, the ratio, and whether the answers agree (they
must, exactly).
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

from sim.envs import register_envs
from sim.policies.scripted import FaceFollow, FaceMap


class _Recorded(FaceMap):
    """A `FaceMap` that keeps the stream it is given and asked."""

    def __init__(self, stream: list) -> None:
        super().__init__()
        self.stream = stream

    def add(self, along_m: np.ndarray, left_m: np.ndarray) -> None:
        self.stream.append(("add", along_m.copy(), left_m.copy()))
        super().add(along_m, left_m)

    def nearest_left(self, lo_m: float, hi_m: float, above_m: float) -> float | None:
        self.stream.append(("ask", lo_m, hi_m, above_m))
        return super().nearest_left(lo_m, hi_m, above_m)


class _ScanAll:
    """Every point in one list, scanned whole at each query (the reference)."""

    def __init__(self) -> None:
        self._pts: list[np.ndarray] = []

    def add(self, along_m: np.ndarray, left_m: np.ndarray) -> None:
        self._pts.append(np.column_stack([along_m, left_m]))

    def nearest_left(self, lo_m: float, hi_m: float, above_m: float) -> float | None:
        pts = np.concatenate(self._pts)
        near = (pts[:, 0] > lo_m) & (pts[:, 0] < hi_m) & (pts[:, 1] > above_m)
        return float(pts[near, 1].min()) if near.any() else None


def record(layout: int, step_s: float) -> list:
    """The map stream of `face` on Procgen-v4 layout `layout` at `step_s` steps."""
    register_envs()
    env = gym.make("relock/Procgen-v4", decision_period_s=step_s)
    obs, info = env.reset(seed=layout)
    pol = FaceFollow()
    pol.reset(env, info)
    stream: list = []
    pol._map = _Recorded(stream)  # the episode's map, recording
    done = False
    while not done:
        obs, _, term, trunc, info = env.step(pol.act(obs, info))
        done = term or trunc
    env.close()
    return stream


def replay(stream: list, fmap, parts: int) -> tuple[list[float], list]:
    """CPU seconds per part of the stream and every answer."""
    cuts = np.linspace(0, len(stream), parts + 1).astype(int)
    cpu, answers = [], []
    for a, b in zip(cuts[:-1], cuts[1:]):
        t = time.process_time()
        for item in stream[a:b]:
            if item[0] == "add":
                fmap.add(item[1], item[2])
            else:
                answers.append(fmap.nearest_left(*item[1:]))
        cpu.append(time.process_time() - t)
    return cpu, answers


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--layout", type=int, default=2003)
    ap.add_argument("--step-s", type=float, default=0.05)
    a = ap.parse_args()
    stream = record(a.layout, a.step_s)
    steps = sum(1 for s in stream if s[0] == "add")
    parts = 4
    binned, ans_b = replay(stream, FaceMap(), parts)
    scan, ans_s = replay(stream, _ScanAll(), parts)
    per = steps / parts
    print(f"face on Procgen-v4 layout {a.layout}, {a.step_s:g} s steps: {steps} steps, "
          f"{sum(s[1].size for s in stream if s[0] == 'add'):,} map points")
    print(f"{'quarter':<8} {'scan all [ms/step]':>19} {'FaceMap [ms/step]':>18} {'ratio':>7}")
    for k in range(parts):
        print(f"{k + 1:<8} {scan[k] / per * 1e3:>19.3f} {binned[k] / per * 1e3:>18.3f} "
              f"{scan[k] / max(binned[k], 1e-12):>7.1f}")
    print(f"{'episode':<8} {sum(scan) / steps * 1e3:>19.3f} {sum(binned) / steps * 1e3:>18.3f} "
          f"{sum(scan) / max(sum(binned), 1e-12):>7.1f}")
    same = ans_b == ans_s
    print(f"answers: {len(ans_b)}, identical: {same}")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
