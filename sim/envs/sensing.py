"""The env's readers: one per robot, stepped together (`sim.radio.reader.ReaderBatch`); the
inventory runs along each robot's *true* antenna poses, its reads reach the tracker with
antenna poses from the robot's *estimated* track (what a real robot knows)."""

from __future__ import annotations

from typing import Any

import numpy as np

from relock.backend import use_numba
from relock.tracker import index_of
from scenarios import reader_faults
from sim.envs.motion import Motion
from sim.envs.scene import EnvScene
from sim.envs.tracker import ReliabilityTracker
from sim.radio.reader import BatchReads, Reader, ReaderBatch


class ReadFeed:
    """The readers of n robots (row i: robot i's episode reader, on its own generator)
    feeding the tracker's group i.

    Called as the batch's poses function (`sim.radio.reader.BatchPosesFn`) it gives the
    antenna of column col[k] of robot row[k] along its true track at t_s[k].
    """

    def __init__(self, scene: EnvScene, motion: Motion, tracker: ReliabilityTracker,
                 backend: str = "auto", table: Any = None) -> None:
        self.scene, self.motion, self.tracker = scene, motion, tracker
        #: a mixed core's scenes (`sim.envs.core.SceneTable`): robot i's reader is of its
        #: own scene's world, all in one mixed batch (None: every robot in `scene`)
        self.table = table
        self.n = motion.n
        #: compiled kernels (`sim.envs.kernels`, the readers' MAC and report) or numpy
        self.backend = backend
        self.compiled = use_numba(backend)
        self.batch: ReaderBatch | None = None
        self.reads_total = np.zeros(self.n, np.int64)
        self._rows: np.ndarray | None = None  # reader tag order -> the scene's (None: same)
        self._cols: np.ndarray | None = None

    def reader(self, i: int) -> Reader:
        """Robot i's reader (`sim.radio.reader.Reader`)."""
        assert self.batch is not None, "reset() first"
        return self.batch.readers[i]

    def reset(self, rows: np.ndarray, rngs: list[np.random.Generator]) -> None:
        """New episode readers for rows (k,), each on its generator."""
        if self.table is not None:
            self._reset_mixed(rows, rngs)
            return
        sc = self.scene
        for i, g in zip(rows.tolist(), rngs):
            share = self.batch.readers[0] if self.batch is not None else None
            rd = Reader(sc.world, sc.reader_cfg, g, faults=reader_faults(sc.scenario),
                        share=share, backend=self.backend)
            rd.record_rho = False  # a diagnostic the env does not use
            if self.batch is None:
                self.batch = ReaderBatch([rd] * self.n, stack_macs=True)
                if list(rd.tag_ids) != sc.tag_ids:
                    self._rows = index_of(np.asarray(rd.tag_ids).astype(str),
                                          np.asarray(sc.tag_ids))
                if list(rd.antenna_ids) != sc.antenna_ids:
                    self._cols = index_of(np.asarray(rd.antenna_ids), np.asarray(sc.antenna_ids))
            self.batch.set(i, rd)
        self.reads_total[rows] = 0

    def _reset_mixed(self, rows: np.ndarray, rngs: list[np.random.Generator]) -> None:
        """`reset` of a mixed core: each row's reader of its own scene (sharing the static
        parts of the scene's first reader), in one mixed batch."""
        tab = self.table
        for i, g in zip(rows.tolist(), rngs):
            sl = tab.slot(i)
            sc = sl.scene
            rd = Reader(sc.world, sc.reader_cfg, g, faults=reader_faults(sc.scenario),
                        share=sl.reader, backend=self.backend)
            rd.record_rho = False  # a diagnostic the env does not use
            if sl.reader is None:
                sl.reader = rd
                if list(rd.tag_ids) != sc.tag_ids:
                    sl.tag_rows = index_of(np.asarray(rd.tag_ids).astype(str),
                                           np.asarray(sc.tag_ids))
            if self.batch is None:
                self.batch = ReaderBatch([rd] * self.n, stack_macs=True, mixed=True)
                if list(rd.antenna_ids) != sc.antenna_ids:  # every scene's (the mix key)
                    self._cols = index_of(np.asarray(rd.antenna_ids), np.asarray(sc.antenna_ids))
            self.batch.set(i, rd)
        self.reads_total[rows] = 0

    def at_columns(self, row: np.ndarray, t_s: np.ndarray, col: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
        """(pos (K, 3) [m], R_world_antenna (K, 3, 3)) of antenna column col[k] of robot
        row[k] along its true track at t_s[k] [s]."""
        if self.compiled:  # the same interpolation and composition in one compiled pass
            from sim.envs.kernels import track_poses_at

            gt = self.motion.gt
            return track_poses_at(np.asarray(row, np.int64).reshape(-1),
                                  np.asarray(t_s, np.float64).reshape(-1),
                                  np.asarray(col, np.int64).reshape(-1), gt.t, gt.p, gt.cnt,
                                  self.scene.mounts.T)
        return self.scene.mounts.poses_at(self.motion.gt.at(row, t_s), col)

    def __call__(self, row: np.ndarray, t_s: np.ndarray, col: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
        return self.at_columns(row, t_s, col)

    def advance(self, rows: np.ndarray, t_s: np.ndarray) -> None:
        """Run the inventories of rows (k,) up to t_s (k,) [s] and add their reads to the
        tracker."""
        assert self.batch is not None, "reset() first"
        self.ingest(self.batch.advance(t_s, self, rows))

    def ingest(self, reads: BatchReads) -> None:
        """Add a batch's reads to the tracker (robot r's to group r), with antenna poses from
        the estimated tracks."""
        n = len(reads)
        if n == 0:
            return
        self.reads_total += np.bincount(reads.row, minlength=self.n)
        T = self.tracker.tags_per_group
        tag = reads.tag if self._rows is None else self._rows[reads.tag]
        if self.table is not None and any(sl.tag_rows is not None for sl in self.table.slots):
            tag = tag.copy()
            at = self.table.of[reads.row]
            for j, sl in enumerate(self.table.slots):
                if sl.tag_rows is not None:
                    sel = at == j
                    tag[sel] = sl.tag_rows[tag[sel]]
        col = reads.col if self._cols is None else self._cols[reads.col]
        ti = np.where(tag >= 0, reads.row * T + tag, -1)
        if self.motion.shared_track:
            pos, bore = reads.a_pos, reads.a_R[:, :, 2]
        else:
            pos, R = self.scene.mounts.poses_at(self.motion.est.at(reads.row, reads.t_s), col)
            bore = R[:, :, 2]
        self.tracker.add_read_rows(ti, col, reads.t_s, reads.phase_rad, reads.freq_hz, pos,
                                   bore)
