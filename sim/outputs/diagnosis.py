"""What a run answers first: a headline, counts per status with their causes, breakdowns.

`diagnose(estimates, facts)` reads one method's estimates beside the truth and the read
table the estimator saw, and returns report.json's "summary" section:

- headline: tags reliable of tags present (and heard), the reliable tags' mean and median
  3D error, their CI95 coverage (all three axes inside);
- status: per tag (its fused row) and per track (a tag heard by one antenna: its
  per-antenna row), "reliable", "solved, CI95 > threshold", relock's status names, and
  "not heard" (a tag with no read, a track without a row);
- hints: for each status that holds a share of the tags or tracks, its cause where the data
  show it, e.g. the antenna moving more than λ/4 between reads of a track (the unwrapper
  then starts a new segment at nearly every read), with the speed that would keep it under
  λ/4 at the run's own read timing; a short aperture; a tag at the antenna's own height;
- breakdowns by height band (true z) and by zone (`sim.outputs.zones`).

`summary_text` prints it. Pure numpy: estimates are any object with the estimates-table
columns, reads any with the read-table columns (`relock.io`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from relock import RELIABLE_STATUSES
from sim.outputs import evaluation

#: Speed of light [m/s] (the wavelength of a read is C0 / its frequency).
C0_M_S = 299_792_458.0
#: A status named in the tables when it holds at least this share of the tags / tracks.
TAG_HINT_SHARE = 0.01
TRACK_HINT_SHARE = 0.10
#: A track whose consecutive reads are split (λ/4 or time gap) this often "moved".
MOVED_SHARE = 0.5
#: The run drives too fast for its reader timing when this share of all consecutive read
#: pairs of its tracks are more than λ/4 apart (the summary's first hint).
SPEED_SHARE = 0.2
#: Height bands [m] of the breakdown (a larger step when the tags span more than 12 bands).
BAND_STEPS_M = (0.5, 1.0, 2.0, 5.0)
MAX_BANDS = 12

#: Labels of the non-relock categories.
RELIABLE = "reliable"
WIDE_CI = "solved, CI95 too wide"
NOT_HEARD = "not heard"


@dataclass(frozen=True)
class RunFacts:
    """What the diagnosis needs besides the estimates.

    truth_tags (T,), truth_pos_m (T, 3) [m]; zone (T,) int and zone_names (Z,)
    (`sim.outputs.zones`); reads: the read table the estimator saw (tag, antenna, t_s,
    freq_hz, antenna_pos_m); route_xy_m (N, 2): the base's path [m]; speed_mps: the
    scenario's drive speed; ports: antenna ports multiplexed, dwell_s: time on each (NaN:
    the reader switches port at each round's end, `reader.port_switch`);
    min_reads, gap_fraction, max_gap_s: the estimator's track rules (`relock.config`);
    ci_threshold_m: the reliability threshold.
    """

    truth_tags: np.ndarray
    truth_pos_m: np.ndarray
    zone: np.ndarray
    zone_names: list[str]
    reads: Any
    route_xy_m: np.ndarray
    speed_mps: float
    ports: int
    dwell_s: float
    min_reads: int
    gap_fraction: float
    max_gap_s: float
    ci_threshold_m: float


# ---------------------------------------------------------------- per-track read facts


@dataclass(frozen=True)
class _Tracks:
    """Read facts per (tag, antenna) and per tag: reads, consecutive read pairs, pairs split
    by the unwrapper's rules, antenna path extent [m], median time of a split pair [s], the
    antenna's median height [m]."""

    keys: list[tuple[str, str]]
    n_reads: np.ndarray
    n_pairs: np.ndarray
    n_split: np.ndarray
    extent_m: np.ndarray
    antenna_z_m: np.ndarray
    split_dt_s: np.ndarray  # (P_split,) times between the reads of every split pair
    split_row: np.ndarray  # (P_split,) the (tag, antenna) row of each split pair
    tag_n_pairs: dict[str, int]
    tag_n_split: dict[str, int]


def _tracks(facts: RunFacts) -> _Tracks:
    r = facts.reads
    tag = np.asarray(r.tag).astype(str)
    ant = np.asarray(r.antenna).astype(str)
    t = np.asarray(r.t_s, float)
    f = np.asarray(r.freq_hz, float)
    a = np.asarray(r.antenna_pos_m, float).reshape(-1, 3)
    if tag.size == 0:
        z = np.zeros(0)
        return _Tracks([], z.astype(int), z.astype(int), z.astype(int), z, z, z,
                       z.astype(int), {}, {})
    row_keys, row = np.unique(np.char.add(np.char.add(tag, "\x1f"), ant), return_inverse=True)
    _, chan = np.unique(f, return_inverse=True)
    order = np.lexsort((t, chan, row))
    row_s, chan_s, t_s, a_s, f_s = row[order], chan[order], t[order], a[order], f[order]
    same = (row_s[1:] == row_s[:-1]) & (chan_s[1:] == chan_s[:-1])  # a relock track
    dt = np.diff(t_s)
    da = np.linalg.norm(np.diff(a_s, axis=0), axis=1)
    quarter = facts.gap_fraction * C0_M_S / f_s[1:] / 4.0
    split = same & ((da > quarter) | (dt > facts.max_gap_s))
    R = len(row_keys)
    n_reads = np.bincount(row, minlength=R)
    n_pairs = np.bincount(row_s[1:], same, R).astype(int)
    n_split = np.bincount(row_s[1:], split, R).astype(int)
    lo = np.full((R, 3), np.inf)
    hi = np.full((R, 3), -np.inf)
    np.minimum.at(lo, row, a)
    np.maximum.at(hi, row, a)
    extent = np.linalg.norm(hi - lo, axis=1)
    az = np.bincount(row, a[:, 2], R) / np.maximum(n_reads, 1)  # mean antenna height
    keys = [tuple(k.split("\x1f", 1)) for k in row_keys.tolist()]
    tags_of_row = np.array([k[0] for k in keys])
    tag_pairs: dict[str, int] = {}
    tag_split: dict[str, int] = {}
    for tg, p, s in zip(tags_of_row.tolist(), n_pairs.tolist(), n_split.tolist()):
        tag_pairs[tg] = tag_pairs.get(tg, 0) + p
        tag_split[tg] = tag_split.get(tg, 0) + s
    return _Tracks([(k[0], k[1]) for k in keys], n_reads, n_pairs, n_split, extent, az,
                   dt[split], row_s[1:][split], tag_pairs, tag_split)


# ---------------------------------------------------------------- categories


def _category(status: np.ndarray, reliable: np.ndarray, solved: np.ndarray) -> np.ndarray:
    """RELIABLE, WIDE_CI (a trusted status — `relock.RELIABLE_STATUSES`: ok,
    z_side_assumed, side_inferred, z_given — solved, CI over the threshold) or the status."""
    st = np.asarray(status).astype(object)
    out = st.copy()
    out[reliable] = RELIABLE
    wide = ~reliable & solved & np.isin(st, RELIABLE_STATUSES)
    out[wide] = WIDE_CI
    return out.astype(str)


def _counts(cat: np.ndarray, n_not_heard: int) -> dict[str, int]:
    """Counts per category, largest first (reliable first, not heard last)."""
    names, k = np.unique(cat, return_counts=True)
    c = dict(sorted(zip(names.tolist(), k.tolist()), key=lambda x: (-x[1], x[0])))
    out = {RELIABLE: c.pop(RELIABLE, 0)}
    out.update(c)
    if n_not_heard:
        out[NOT_HEARD] = n_not_heard
    return out


def _pct(k: int, n: int) -> str:
    return f"{100.0 * k / n:.0f} %" if n else "—"


def _cm(v: float | None) -> str:
    return "—" if v is None or not np.isfinite(v) else f"{100 * v:.1f} cm"


# ---------------------------------------------------------------- the summary


def headline(sc: evaluation.Scored, n_tags: int, n_heard: int) -> dict[str, Any]:
    """Tags reliable of tags present, the reliable tags' error and CI95 coverage (fused)."""
    f = sc.antenna == "fused"
    rel = f & sc.reliable
    st = evaluation.error_stats(sc.err_m[rel])
    cov = evaluation.coverage(sc, rel)
    return {"tags": int(n_tags), "heard": int(n_heard), "reliable": int(rel.sum()),
            "reliable_mean_m": st["mean_m"], "reliable_median_m": st["median_m"],
            "coverage_xyz": cov["xyz"], "coverage_n": cov["n"]}


def diagnose(estimates: evaluation.Estimates, facts: RunFacts, *,
             method: str = "ours") -> dict[str, Any]:
    """report.json's "summary" of one method's estimates (see the module docstring)."""
    truth = np.asarray(facts.truth_tags).astype(str)
    T = len(truth)
    sc = evaluation.score(estimates, truth, facts.truth_pos_m)
    tr = _tracks(facts)
    heard = set(np.asarray(facts.reads.tag).astype(str).tolist())
    status = np.asarray(estimates.status if not isinstance(estimates, Mapping)
                        else estimates["status"]).astype(str)
    thr = float(facts.ci_threshold_m)
    ci_max = np.max(np.where(np.isfinite(sc.ci_m), sc.ci_m, np.inf), axis=1)
    cat = _category(status, sc.reliable, sc.solved)
    fused = sc.antenna == "fused"
    per = ~fused
    tag_idx = {t: i for i, t in enumerate(truth.tolist())}
    # tags: the fused row of each heard tag; the others are not heard
    ftags = sc.tag[fused]
    n_tags_not_heard = T - len(set(ftags.tolist()))
    tag_counts = _counts(cat[fused], n_tags_not_heard)
    # tracks: a (tag, antenna) pair heard, or an antenna that heard nothing of a tag
    ants = sorted({a for a in sc.antenna[per].tolist()}, key=_antenna_key)
    n_tracks = T * len(ants)
    track_counts = _counts(cat[per], n_tracks - int(per.sum()))
    head = headline(sc, T, len(heard & set(truth.tolist())))
    hints, speed = _hints(sc, cat, ci_max, tr, facts, tag_counts, track_counts, T, n_tracks,
                          heard)
    tag_cat = np.full(T, NOT_HEARD, dtype=object)
    tag_err = np.full(T, np.nan)
    tag_rel = np.zeros(T, bool)
    tag_inside = np.zeros(T, bool)
    rows = np.flatnonzero(fused)
    inside = np.all(np.abs(sc.err_xyz_m) <= sc.ci_m, axis=1) & sc.solved
    for i in rows:
        k = tag_idx[str(sc.tag[i])]
        tag_cat[k], tag_err[k], tag_rel[k], tag_inside[k] = (cat[i], sc.err_m[i],
                                                            sc.reliable[i], inside[i])
    tag_heard = np.isin(truth, list(heard))
    return {
        "method": method,
        "ci_threshold_m": thr,
        "headline": head,
        "tags": {"n": T, "counts": tag_counts},
        "tracks": {"n": n_tracks, "antennas": ants, "counts": track_counts},
        "hints": hints,
        "speed": {k: v for k, v in speed.items() if k != "text"},
        "by_height": _by_height(np.asarray(facts.truth_pos_m, float)[:, 2], tag_heard,
                                tag_rel, tag_err, tag_inside),
        "by_zone": _by_zone(facts, tag_heard, tag_rel, tag_err, tag_inside),
    }


def _antenna_key(a: str) -> tuple[int, int, str]:
    return (0, int(a), a) if a.isdigit() else (1, 0, a)


def _group_row(label: str, m: np.ndarray, heard: np.ndarray, rel: np.ndarray,
               err: np.ndarray, inside: np.ndarray) -> dict[str, Any]:
    r = m & rel
    st = evaluation.error_stats(err[r])
    return {"label": label, "tags": int(m.sum()), "heard": int((m & heard).sum()),
            "reliable": int(r.sum()), "mean_m": st["mean_m"], "median_m": st["median_m"],
            "coverage_xyz": float(inside[r].mean()) if r.any() else None}


def _by_height(z: np.ndarray, heard: np.ndarray, rel: np.ndarray, err: np.ndarray,
               inside: np.ndarray) -> list[dict[str, Any]]:
    if z.size == 0:
        return []
    for step in BAND_STEPS_M:
        lo = np.floor(z.min() / step) * step
        hi = max(np.ceil(z.max() / step) * step, lo + step)
        if (hi - lo) / step <= MAX_BANDS:
            break
    edges = np.arange(lo, hi + step / 2, step)
    band = np.clip(np.searchsorted(edges, z, side="right") - 1, 0, len(edges) - 2)
    return [_group_row(f"{edges[b]:.1f}–{edges[b + 1]:.1f} m", band == b, heard, rel, err,
                       inside)
            for b in range(len(edges) - 1) if np.any(band == b)]


def _by_zone(facts: RunFacts, heard: np.ndarray, rel: np.ndarray, err: np.ndarray,
             inside: np.ndarray) -> list[dict[str, Any]]:
    zone = np.asarray(facts.zone, int)
    return [_group_row(name, zone == z, heard, rel, err, inside)
            for z, name in enumerate(facts.zone_names) if np.any(zone == z)]


# ---------------------------------------------------------------- hints


@dataclass(frozen=True)
class _Ctx:
    """What the hints read: the scored rows (M), their categories, their largest CI95
    half-width, their (tag, antenna) read-facts row (-1: none; fused rows: -1), the read
    facts, the run's facts, the tags heard and λ [m]."""

    sc: evaluation.Scored
    cat: np.ndarray
    ci_max: np.ndarray
    track_row: np.ndarray
    tr: _Tracks
    facts: RunFacts
    heard: set[str]
    wavelength_m: float

    def rows_of(self, m: np.ndarray, scope: str) -> np.ndarray:
        """The read-facts rows of the estimate rows `m`: their own (tracks) or all of their
        tags' (tags)."""
        if scope == "tracks":
            r = self.track_row[m]
            return r[r >= 0]
        tags = set(self.sc.tag[m].tolist())
        return np.array([i for i, k in enumerate(self.tr.keys) if k[0] in tags], int)

    def moved_share(self, rows: np.ndarray) -> float:
        """Share of the consecutive read pairs of `rows` that the unwrapper splits."""
        pairs = int(self.tr.n_pairs[rows].sum())
        return int(self.tr.n_split[rows].sum()) / pairs if pairs else 0.0


def _hints(sc: evaluation.Scored, cat: np.ndarray, ci_max: np.ndarray, tr: _Tracks,
           facts: RunFacts, tag_counts: Mapping[str, int], track_counts: Mapping[str, int],
           T: int, n_tracks: int, heard: set[str]
           ) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """One hint per category with a share of the tags (≥ TAG_HINT_SHARE) or of the tracks
    (≥ TRACK_HINT_SHARE), its cause where the data show one."""
    row_of = {k: i for i, k in enumerate(tr.keys)}
    fused = sc.antenna == "fused"
    track_row = np.array([-1 if a == "fused" else row_of.get((t, a), -1)
                          for t, a in zip(sc.tag.tolist(), sc.antenna.tolist())], int)
    f = np.asarray(facts.reads.freq_hz, float)
    lam = C0_M_S / float(np.median(f)) if f.size else float("nan")
    ctx = _Ctx(sc, cat, ci_max, track_row, tr, facts, heard, lam)
    out: list[dict[str, Any]] = []
    speed = speed_check(ctx)
    if speed["too_fast"]:
        out.append({"scope": "run", "category": "speed", "n": speed["n_split"],
                    "share": speed["split_share"], "text": speed["text"]})
    for scope, counts, n, base, min_share in (
        ("tags", tag_counts, T, fused, TAG_HINT_SHARE),
        ("tracks", track_counts, n_tracks, ~fused, TRACK_HINT_SHARE),
    ):
        for name, k in counts.items():
            if name == RELIABLE or not n or k == 0 or k / n < min_share:
                continue
            text = _cause(name, scope, base & (cat == name), ctx, speed["too_fast"])
            if text:
                out.append({"scope": scope, "category": name, "n": int(k), "share": k / n,
                            "text": f"{_pct(k, n)} of {scope} {_label(name, facts)}: {text}"})
    return out, speed


def _label(name: str, facts: RunFacts) -> str:
    return (WIDE_CI.replace("too wide", f"> {facts.ci_threshold_m:.2f} m") if name == WIDE_CI
            else name)


def speed_check(ctx: _Ctx) -> dict[str, Any]:
    """Whether the antenna moves more than gap_fraction·λ/4 between consecutive reads of a
    track (tag, antenna, channel) often enough (SPEED_SHARE) to break the tracks, and the
    speed that would keep it under λ/4 at the run's own read timing."""
    tr, facts = ctx.tr, ctx.facts
    pairs, split = int(tr.n_pairs.sum()), int(tr.n_split.sum())
    share = split / pairs if pairs else 0.0
    limit = _speed_limit(ctx, np.arange(len(tr.keys)))
    out: dict[str, Any] = {"split_share": share, "n_split": split, "n_pairs": pairs,
                           "max_speed_mps": limit[0] if limit else None,
                           "revisit_s": limit[1] if limit else None,
                           "too_fast": bool(share >= SPEED_SHARE and limit is not None),
                           "text": ""}
    if out["too_fast"] and limit is not None:
        v, dt = limit
        quarter_cm = facts.gap_fraction * ctx.wavelength_m / 4 * 100
        out["text"] = (
            f"too fast for the reader's timing: {100 * share:.0f} % of consecutive reads of a "
            f"tag on one antenna and channel are more than λ/4 ({quarter_cm:.1f} cm) of antenna "
            f"travel apart (typically {dt:.2f} s: {_timing(facts)}), where the phase cannot "
            "be unwrapped, so tracks break into short pieces; "
            f"drive ≤ {v:.3f} m/s (now {facts.speed_mps:.3f} m/s), or revisit each port "
            f"sooner ({_sooner(facts)})")
    return out


def _timing(facts: RunFacts) -> str:
    """How the reader shares its time between ports, in a few words."""
    if np.isfinite(facts.dwell_s):
        return f"{facts.ports} ports × {facts.dwell_s:.2f} s dwell"
    return f"{facts.ports} ports, one inventory round each in turn"


def _sooner(facts: RunFacts) -> str:
    """How to revisit each port sooner."""
    if np.isfinite(facts.dwell_s):
        return "fewer ports, a shorter reader.antenna_dwell_s"
    return "fewer ports, or fewer tags in each port's field"


def _speed_limit(ctx: _Ctx, rows: np.ndarray) -> tuple[float, float] | None:
    """(the speed [m/s] that keeps the antenna within gap_fraction·λ/4 between the split
    reads of these read-facts rows, the median time between those reads [s]); None if
    none."""
    tr, facts = ctx.tr, ctx.facts
    m = np.isin(tr.split_row, rows) & (tr.split_dt_s <= facts.max_gap_s)
    if not m.any():
        return None
    dt = float(np.median(tr.split_dt_s[m]))
    return facts.gap_fraction * ctx.wavelength_m / 4.0 / dt, dt


#: What a status means, in a few words (the start of its hint when a feature explains it).
MEANING = {
    "degenerate_geometry": "the reads leave a direction of the position unfixed",
    "behind_antenna": "the estimate lies behind the antenna",
    "wrong_half_space": "the fit prefers the side of the antenna's height its tilt excludes",
    "below_floor": "the estimate fell under the floor",
    "lack_of_fit": "the phase does not follow the path as the model says",
    "not_converged": "the solver found no stable position",
    "too_few_reads": "too few reads to solve from",
}

#: The cause of a status when no feature of the reads stands out.
FALLBACK = {
    "below_floor": ("the fit took the tag's mirror image about the antenna's height (a level "
                    "path cannot tell above from below); fusing antennas at other heights "
                    "resolves it"),
    "behind_antenna": ("the estimate lies behind the antenna for most of its reads: a "
                       "reflection stronger than the line of sight, or reads through the back "
                       "lobe"),
    "wrong_half_space": ("the reads fit best on the side of the antenna's height that its tilt "
                         "excludes: a mirror solution, or an antenna tilted away from the tags"),
    "lack_of_fit": ("the phase does not follow the path as the model says: a reflector "
                    "stronger than the line of sight, or a pose error (compare with "
                    "--pose-source gt)"),
    # reached only when neither few reads nor a short aperture explains it
    "not_converged": ("the solver found no stable position, though its reads are not few and "
                      "its aperture not short: the cost is flat along a direction the path "
                      "leaves open (a straight level pass fixes only the distance from it); "
                      "antennas at other heights (the fused estimate) or a route that turns "
                      "fix the rest"),
    "degenerate_geometry": ("the reads leave a direction of the position unfixed: a straight "
                            "pass, or too little of it"),
    "no_reliable_antenna": ("no single antenna's estimate was reliable, so k-means fusion had "
                            "none to fuse"),
}


def _median(x: np.ndarray) -> float:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.median(x)) if x.size else float("nan")


def _cause(name: str, scope: str, m: np.ndarray, ctx: _Ctx, too_fast: bool = False) -> str:
    """The cause of category `name` for the estimate rows `m`, in words ("" if unknown):
    the first feature of their reads that stands out against the solved tracks' (the antenna
    moving more than λ/4 between reads, few reads, a short aperture, tags at the antenna's
    height), else what the status says. too_fast: the run-level speed hint is given (a
    category whose reads are split as often refers to it)."""
    sc, tr, facts = ctx.sc, ctx.tr, ctx.facts
    if name == NOT_HEARD:
        return _not_heard(scope, ctx)
    if name == WIDE_CI:
        return _wide_ci(scope, m, ctx)
    rows = ctx.rows_of(m, scope)
    share = ctx.moved_share(rows)
    limit = _speed_limit(ctx, rows)
    meaning = MEANING.get(name, name)
    if too_fast and share >= SPEED_SHARE:
        return (f"{meaning}: {100 * share:.0f} % of their consecutive reads are more than λ/4 "
                "of antenna travel apart (too fast, above)")
    if share >= MOVED_SHARE and limit is not None:
        v, dt = limit
        quarter_cm = facts.gap_fraction * ctx.wavelength_m / 4 * 100
        return (f"the antenna moved more than λ/4 ({quarter_cm:.1f} cm) between reads of a "
                f"tag on one antenna and channel ({100 * share:.0f} % of read pairs, "
                f"typically {dt:.2f} s apart: {_timing(facts)}), so its phase cannot be "
                f"unwrapped; drive ≤ {v:.3f} m/s (now {facts.speed_mps:.3f} m/s), or revisit "
                f"each port sooner ({_sooner(facts)})")
    n_reads = _median(tr.n_reads[rows]) if rows.size else float("nan")
    if name == "too_few_reads" or n_reads < facts.min_reads:
        return (f"fewer than {facts.min_reads} reads to solve from (a median {n_reads:.0f} "
                "per track): heard briefly or only at the edge of a beam; a slower drive or a "
                "closer pass gives more")
    solved = ctx.track_row[(sc.antenna != "fused") & np.isin(ctx.cat, (RELIABLE, WIDE_CI))]
    solved = solved[solved >= 0]
    ext, ext_ref = _median(tr.extent_m[rows]), _median(tr.extent_m[solved])
    if ext < 0.5 * ext_ref:
        return (f"{meaning}: too short an aperture (the antenna covered a median {ext:.2f} m "
                f"while it heard them; solved tracks: {ext_ref:.2f} m); a longer pass or a "
                "route that turns in front of them")
    if scope == "tracks":
        dz = _dz(m, ctx)
        dz_ref = _dz((sc.antenna != "fused") & np.isin(ctx.cat, (RELIABLE, WIDE_CI)), ctx)
        if dz < 0.5 * dz_ref and dz < 0.3:
            return (f"{meaning}: these tags sit at about the antenna's own height (a median "
                    f"{dz:.2f} m from it; solved tracks: {dz_ref:.2f} m), where a level path "
                    "gives the phase no height information and mirror solutions fit as "
                    "well; antennas at other heights fix them (the fused estimate)")
    return FALLBACK.get(name, "")


def _dz(m: np.ndarray, ctx: _Ctx) -> float:
    """Median |true z − the antenna's mean height| of the per-antenna rows `m` [m]."""
    r = ctx.track_row[m]
    ok = r >= 0
    if not ok.any():
        return float("nan")
    return _median(np.abs(ctx.sc.true_m[m][ok, 2] - ctx.tr.antenna_z_m[r[ok]]))


def _not_heard(scope: str, ctx: _Ctx) -> str:
    if scope == "tracks":
        return ("an antenna heard nothing of these tags (out of its beam or range); the "
                "other antennas may have")
    facts = ctx.facts
    truth = np.asarray(facts.truth_tags).astype(str)
    pos = np.asarray(facts.truth_pos_m, float).reshape(-1, 3)
    route = np.asarray(facts.route_xy_m, float).reshape(-1, 2)
    gone = ~np.isin(truth, list(ctx.heard))
    if route.size == 0 or not gone.any():
        return "out of every antenna's reach"
    route = route[:: max(len(route) // 2000, 1)]
    d = np.array([np.min(np.linalg.norm(route - p[:2], axis=1)) for p in pos])  # (T,)
    near = f" (heard tags: {np.median(d[~gone]):.1f} m)" if (~gone).any() else ""
    return (f"out of every antenna's reach: a median {np.median(d[gone]):.1f} m from the "
            f"route{near}, or shadowed; a route past them, antennas facing them, or more power")


def _wide_ci(scope: str, m: np.ndarray, ctx: _Ctx) -> str:
    ci = ctx.sc.ci_m[m]
    widest = np.argmax(np.where(np.isfinite(ci), ci, np.inf), axis=1)
    k = np.bincount(widest, minlength=3)
    i = int(np.argmax(k))
    txt = (f"a median largest CI95 half-width of {np.median(ctx.ci_max[m]) * 100:.0f} cm "
           f"against {ctx.facts.ci_threshold_m * 100:.0f} cm, widest in {'xyz'[i]} for "
           f"{100 * k[i] / max(len(widest), 1):.0f} %")
    if scope == "tags":
        rows = ctx.rows_of(m, "tags")
        tags = [ctx.tr.keys[r][0] for r in rows.tolist()]
        per = np.unique(tags, return_counts=True)[1] if tags else np.zeros(1)
        n_ant = len({a for _, a in ctx.tr.keys})
        txt += f"; heard by a median {np.median(per):.0f} of {n_ant} antennas"
        if i == 2:
            return txt + (": those did not fix their height (antennas at more heights, or a "
                          "route that climbs or turns, would)")
        return txt + ": a longer aperture past the tags, or more reads (a slower drive)"
    if i == 2:
        return txt + ("; one antenna on a level path does not fix a tag's height: the fused "
                      "estimate combines antennas at other heights")
    return txt + "; a longer aperture past the tags, or more reads (a slower drive)"


# ---------------------------------------------------------------- text


def _head_line(name: str, h: Mapping[str, Any], thr: float) -> str:
    cov = h.get("coverage_xyz")
    cov_txt = (f", CI95 coverage {100 * cov:.0f} % (nominal 95 %)" if cov is not None
               else "")
    return (f"{name}: {h['reliable']} of {h['tags']} tags reliable"
            f" (CI95 ≤ {thr:.2f} m), mean error {_cm(h['reliable_mean_m'])} "
            f"(median {_cm(h['reliable_median_m'])}){cov_txt}")


def summary_text(name: str, summary: Mapping[str, Any],
                 other: Mapping[str, Mapping[str, Any]] | None = None) -> str:
    """The headline, the status table with its hints, and the breakdowns, as text.

    other: {method: its headline dict} printed under the headline for comparison.
    """
    thr = float(summary["ci_threshold_m"])
    h = summary["headline"]
    lines = [
        _head_line(name, h, thr),
        f"  method {summary['method']!r} (fused estimates); {h['heard']} of {h['tags']} "
        "tags heard",
    ]
    for m, oh in (other or {}).items():
        cov = oh.get("coverage_xyz")
        lines.append(f"  method {m!r}: {oh['reliable']} reliable, mean error "
                     f"{_cm(oh['reliable_mean_m'])}, CI95 coverage "
                     f"{'—' if cov is None else f'{100 * cov:.0f} %'}")
    tags, tracks = summary["tags"], summary["tracks"]
    names = list(dict.fromkeys([*tags["counts"], *tracks["counts"]]))
    nt, nk = tags["n"], tracks["n"]
    rows = []
    for c in names:
        a, b = tags["counts"].get(c, 0), tracks["counts"].get(c, 0)
        label = WIDE_CI.replace("too wide", f"> {thr:.2f} m") if c == WIDE_CI else c
        rows.append([label, "", f"{a} ({_pct(a, nt)})" if a else "0",
                     f"{b} ({_pct(b, nk)})" if b else "0"])
    lines += ["", evaluation.format_table(
        f"Status of the {nt} tags (fused) and {nk} tracks (tag × antenna "
        f"{', '.join(tracks['antennas'])})", ["status", "", "tags", "tracks"], rows)]
    if summary["hints"]:
        lines += ["Why:"] + [f"  - {x['text']}" for x in summary["hints"]]
    for key, title in (("by_height", "By height of the tag (true z)"),
                       ("by_zone", "By zone (a face of tags: `sim.outputs.zones`)")):
        groups = summary[key]
        if key == "by_zone" and len(groups) < 2:
            continue
        body = [[g["label"], "", str(g["tags"]), str(g["heard"]), str(g["reliable"]),
                 _cm(g["mean_m"]).replace(" cm", ""), _cm(g["median_m"]).replace(" cm", ""),
                 "—" if g["coverage_xyz"] is None else f"{100 * g['coverage_xyz']:.0f}%"]
                for g in groups]
        lines += ["", evaluation.format_table(
            f"{title}: reliable tags' error [cm]",
            [key.split("_")[1], "", "tags", "heard", "reliable", "mean", "median",
             "coverage"], body)]
    return "\n".join(lines)


def headline_rows(runs: Sequence[tuple[str, Mapping[str, Any]]]) -> str:
    """One headline line per run (a campaign's first lines)."""
    return "\n".join(_head_line(n, s["headline"], float(s["ci_threshold_m"])) for n, s in runs)
