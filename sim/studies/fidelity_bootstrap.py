"""How much of a fidelity row's sim/real ratio is the tag sample's own noise.

A real dataset has about ten tags, so a row such as "joint: error mean m" is the mean of
ten numbers on each side, and its sim/real ratio moves by tens of percent when other tags
happen to be drawn. The replica reads the same physical tags at the same positions, so the
two sides pair tag by tag. `ratio_intervals(statistics, ...)` resamples the tags with
replacement (the same draw for both sides), recomputes every row with the comparison's own
`statistics` (`sim.studies.fidelity.statistics`) on the resampled reads and estimates, and
returns the percentile interval of the ratio per row. A row whose interval lies wholly outside
[1 − 30 %, 1 + 30 %] differs from the real one by more than the band whichever tags had been
labelled; a row whose interval straddles the band's edge cannot be told apart from it with
this many tags.

The estimates are not recomputed: every estimate row belongs to one tag, so a resampled
tag keeps its own rows (renamed `<tag>#<k>` when drawn more than once).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from relock.io import EstimateTable, ReadTable

#: Resamples per dataset (`testbed fidelity --bootstrap`); percentile intervals at 95 %.
DEFAULT_RESAMPLES = 200
LEVEL = 0.95


def _index_by_tag(tags: np.ndarray) -> dict[str, np.ndarray]:
    order = np.argsort(tags, kind="stable")
    uniq, first = np.unique(tags[order], return_index=True)
    bounds = [*first[1:], order.size]
    return {str(u): order[a:b] for u, a, b in zip(uniq, first, bounds, strict=True)}


def resample(table: ReadTable, est: EstimateTable | None, truth: dict[str, np.ndarray],
             draw: Sequence[str], copies: dict[str, list[str]] | None = None,
             ) -> tuple[ReadTable, EstimateTable | None, dict[str, np.ndarray]]:
    """The reads, estimates and truth of the tags in `draw` (with repeats), the k-th copy
    of a tag renamed `<tag>#<k>`; tags without reads keep their truth entry only.

    copies: tag -> its ids in `table` (the simulated side pools seeds as `<tag>~s<seed>`);
    default: the tag itself.
    """
    by_tag = _index_by_tag(np.asarray(table.tag))
    est_by_tag = _index_by_tag(np.asarray(est.tag)) if est is not None else {}
    empty = np.zeros(0, np.int64)
    idx, names, e_idx, e_names = [], [], [], []
    new_truth: dict[str, np.ndarray] = {}
    for k, tag in enumerate(draw):
        for c in (copies or {}).get(tag, [tag]):
            name = f"{c}#{k}"
            new_truth[name] = truth[c]
            rows = by_tag.get(c, empty)
            idx.append(rows)
            names.append(np.full(rows.size, name))
            er = est_by_tag.get(c, empty)
            e_idx.append(er)
            e_names.append(np.full(er.size, name))
    i = np.concatenate(idx) if idx else empty
    t = table
    reads = ReadTable(np.concatenate(names) if names else np.zeros(0, str), t.antenna[i],
                      t.t_s[i], t.phase_rad[i], t.freq_hz[i], t.antenna_pos_m[i],
                      t.boresight[i])
    out_est = None
    if est is not None:
        j = np.concatenate(e_idx) if e_idx else empty
        cols = {name: np.asarray(v)[j] for name, v in est.columns().items()}
        cols["tag"] = np.concatenate(e_names) if e_names else np.zeros(0, str)
        out_est = EstimateTable(**cols)
    return reads, out_est, new_truth


#: The rows of one side: (reads, truth, antennas, rssi_dbm, estimate, estimates) -> row name
#: -> value (`sim.studies.fidelity.statistics`).
Statistics = Callable[[ReadTable, dict[str, np.ndarray], Sequence[str], None, bool,
                       EstimateTable | None], dict[str, float]]

#: Separator of a pooled simulated seed's copy of a tag: `<tag>~s<seed>`.
SEED_SEP = "~s"


def ratio_intervals(statistics: Statistics, real: ReadTable, real_truth: dict[str, np.ndarray],
                    real_est: EstimateTable | None, sim: ReadTable,
                    sim_truth: dict[str, np.ndarray], sim_est: EstimateTable | None,
                    antennas: Sequence[str], *, resamples: int = DEFAULT_RESAMPLES,
                    seed: int = 0) -> dict[str, tuple[float, float]]:
    """Row name -> (low, high) of the sim/real ratio of every row `statistics` computes,
    over `resamples` paired draws of the tags both sides share (a simulated `<tag>~s<seed>`
    is a copy of `<tag>`: every seed's copy goes with it); (NaN, NaN) where fewer than half
    the draws define the ratio."""
    copies: dict[str, list[str]] = {}
    for sid in sorted(sim_truth):
        copies.setdefault(sid.split(SEED_SEP)[0], []).append(sid)
    tags = sorted(set(real_truth) & set(copies))
    if not tags or resamples < 1:
        return {}
    rng = np.random.default_rng(seed)
    estimate = real_est is not None and sim_est is not None
    ratios: dict[str, list[float]] = {}
    for _ in range(resamples):
        draw = [tags[i] for i in rng.integers(0, len(tags), len(tags))]
        r_reads, r_est, r_truth = resample(real, real_est, real_truth, draw)
        s_reads, s_est, s_truth = resample(sim, sim_est, sim_truth, draw, copies)
        sr = statistics(r_reads, r_truth, antennas, None, estimate, r_est)
        ss = statistics(s_reads, s_truth, antennas, None, estimate, s_est)
        for name, rv in sr.items():
            ratios.setdefault(name, []).append(_ratio(ss.get(name, np.nan), rv))
    q = (1.0 - LEVEL) / 2.0
    out = {}
    for name, v in ratios.items():
        a = np.asarray(v, float)
        a = a[~np.isnan(a)]
        # order statistics, not interpolation: a ratio may be +inf (real 0, simulated > 0)
        out[name] = ((float(np.quantile(a, q, method="inverted_cdf")),
                      float(np.quantile(a, 1.0 - q, method="inverted_cdf")))
                     if a.size >= resamples / 2 else (np.nan, np.nan))
    return out


def _ratio(sim: float, real: float) -> float:
    """sim / real of one resample; 1 when both are 0, +inf when only real is 0, NaN when
    either is undefined or negative."""
    if not (np.isfinite(sim) and np.isfinite(real)) or sim < 0 or real < 0:
        return np.nan
    if real == 0:
        return 1.0 if sim == 0 else np.inf
    return sim / real
