"""The env's reliability tracker: relock's incremental locator plus the reward's log-det term.

`relock.tracker.IncrementalLocator` re-solves the tags with new reads (warm-started, batched)
and gives estimates, calibrated CIs and the reliability verdict; `ReliabilityTracker` adds the
per-tag uncertainty the reward and the planner use (`logdet_terms`). Its settings are one
`relock.TrackerConfig` (the env builds it with `EnvConfig.tracker_config`).
"""

from __future__ import annotations

import numpy as np

from relock import IncrementalLocator, TrackerConfig

__all__ = ["ReliabilityTracker"]


class ReliabilityTracker(IncrementalLocator):
    """Per-tag estimates, covariances and reliability, updated incrementally (see
    `relock.tracker.IncrementalLocator`), with the log-det uncertainty of each tag.

    tag_ids: the known tags (inventory list), length T; antenna_ids: reader antenna ids;
    config: `relock.TrackerConfig`; its prior_std_m is the position uncertainty assumed for
    an unsolved tag (covariance prior_std_m² I), used by the reward's log-det term and by
    the planner. groups: robots, each its own inventory of the T tags (rows g·T + t).
    """

    def __init__(self, tag_ids: list[str] | np.ndarray, antenna_ids: list[str] | np.ndarray,
                 config: TrackerConfig | None = None, groups: int = 1) -> None:
        super().__init__(tag_ids, antenna_ids, config, groups=groups)
        self._logdet: tuple[int, float, np.ndarray, np.ndarray] | None = None
        self._counts: tuple[tuple[int, int], np.ndarray, np.ndarray] | None = None

    def group_counts(self) -> tuple[np.ndarray, np.ndarray]:
        """((G,) reliable tags, (G,) heard tags) of each group (cached while the tracker's
        revisions stay: a verdict changes only with `revision`, a first read only with
        `heard_revision`; read-only arrays)."""
        key = (self.revision, self.heard_revision)
        c = self._counts
        if c is None or c[0] != key:
            G = self.n_groups
            rel = np.add.reduce(self.reliable.reshape(G, -1), axis=1)
            heard = np.add.reduce(self.n_reads.reshape(G, -1) > 0, axis=1)
            rel.flags.writeable = heard.flags.writeable = False
            c = self._counts = (key, rel, heard)
        return c[1], c[2]

    def logdet_terms(self, floor_std_m: float) -> np.ndarray:
        """(T,) per-tag uncertainty in [0, 1]: log det of the covariance between the floor
        (floor_std_m² I, 0) and the prior (prior_std_m² I, 1); a reliable tag (and a group's
        padding row, `set_group_tags`) counts 0."""
        return self._logdet_cached(floor_std_m)[0].copy()

    def logdet_sum(self, floor_std_m: float) -> float:
        """Sum of `logdet_terms` (cached between solves; one group)."""
        return float(self._logdet_cached(floor_std_m)[1][0])

    def logdet_sums(self, floor_std_m: float) -> np.ndarray:
        """(G,) sum of `logdet_terms` per group (cached between solves)."""
        return self._logdet_cached(floor_std_m)[1]

    def _logdet_cached(self, floor_std_m: float) -> tuple[np.ndarray, np.ndarray]:
        c = self._logdet
        if c is not None and c[0] == self.revision and c[1] == floor_std_m:
            return c[2], c[3]
        sign, ld = np.linalg.slogdet(self.cov_m2)
        lo = 3.0 * np.log(floor_std_m**2)
        hi = 3.0 * np.log(self.prior_std_m**2)
        ld = np.where(sign > 0, ld, hi)
        u = np.clip((ld - lo) / (hi - lo), 0.0, 1.0)
        out = np.where(self.reliable | ~self.known, 0.0, u)  # padding rows count 0
        sums = out.reshape(self.n_groups, -1).sum(axis=1)
        self._logdet = (self.revision, float(floor_std_m), out, sums)
        return out, sums
