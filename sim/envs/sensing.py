"""The env's reader: the inventory runs along the robot's *true* antenna poses; its reads reach
the tracker with antenna poses from the *estimated* track (what a real robot knows)."""

from __future__ import annotations

import numpy as np

from relock.backend import use_numba
from relock.tracker import index_of
from scenarios import reader_faults
from sim.envs.motion import Motion
from sim.envs.scene import EnvScene
from sim.envs.tracker import ReliabilityTracker
from sim.radio.reader import RawReads, Reader


class ReadFeed:
    """One episode's reader (`reader`, on its own generator) feeding `tracker`.

    Called as the reader's `antenna_poses` (see `sim.radio.reader.Reader.advance`) it gives
    the antennas along the true track, with `at_columns` for one antenna per time.
    """

    def __init__(self, scene: EnvScene, rng: np.random.Generator, motion: Motion,
                 tracker: ReliabilityTracker, backend: str = "auto") -> None:
        self.scene, self.motion, self.tracker = scene, motion, tracker
        #: compiled kernels (`sim.envs.kernels`, the reader's MAC) or the numpy references
        self.compiled = use_numba(backend)
        self.reader = Reader(scene.world, scene.reader_cfg, rng,
                             faults=reader_faults(scene.scenario), backend=backend)
        self.reader.record_rho = False  # a diagnostic the env does not use
        #: the reader's tag / antenna orders are the tracker's: its row indices carry over
        self._same_rows = (list(self.reader.tag_ids) == scene.tag_ids
                           and list(self.reader.antenna_ids) == scene.antenna_ids)
        self.reads_total = 0

    def __call__(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.scene.mounts.poses(self.motion.gt.at(t_s))

    def at_columns(self, t_s: np.ndarray, col: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.compiled:  # the same interpolation and composition in one compiled pass
            from sim.envs.kernels import track_poses_at

            t, p = self.motion.gt.arrays()
            return track_poses_at(t, p, np.asarray(t_s, np.float64).reshape(-1),
                                  np.asarray(col, np.int64), self.scene.mounts.T)
        return self.scene.mounts.poses_at(self.motion.gt.at(t_s), col)

    def advance(self, t_s: float) -> None:
        """Run the inventory up to t_s [s] and add its reads to the tracker."""
        self.ingest(self.reader.advance(t_s, self))

    def ingest(self, raw: RawReads) -> None:
        """Add reads of this episode's reader (its last `advance`) to the tracker, with
        antenna poses from the estimated track."""
        n = len(raw)
        if n == 0:
            return
        self.reads_total += n
        # (tag index, antenna column) of these reads, when the reader's orders are ours
        rows = self.reader.last_rows if self._same_rows else None
        poses = self.reader.last_antenna_poses  # the reads' antenna poses on the true track
        if rows is not None and poses is not None and self.motion.shared_track:
            ti, col = rows
            a_pos, a_R = poses
            self.tracker.add_read_rows(ti, col, raw.t_s, raw.phase_rad, raw.freq_hz,
                                       a_pos, a_R[:, :, 2])
            return
        pos, R = self.scene.mounts.poses(self.motion.est.at(raw.t_s))
        if rows is not None:
            ti, col = rows
        else:
            ti = index_of(np.asarray(raw.tag).astype(str), np.asarray(self.scene.tag_ids))
            col = index_of(np.asarray(raw.antenna).astype(str),
                           np.asarray(self.scene.antenna_ids))
        i = np.arange(n)
        self.tracker.add_read_rows(ti, col, raw.t_s, raw.phase_rad, raw.freq_hz,
                                   pos[i, col], R[i, col, :, 2])
