"""Say why: a count per status, one-line hints where the cause is known, and the score
against a known truth (``python -m relock locate ... --truth FILE``).

``hints`` looks for the causes a user can act on:

- tracks "too_few_reads" because the antenna moved more than lambda/4 between reads (the
  2 pi count is lost at every such step, each read starts a segment of its own): the speed
  below which the reader's read rate keeps the phase unwrappable;
- unreliable rows whose aperture is short (the antenna passed too little of the tag), or a
  straight pass (the tag anywhere on a circle about the path: give ``--tag-z``);
- rows whose reads are mostly isolated pairs ("sparse_reads"), with the same speed (and,
  where the wrapped-phase path was off, that ``--wrapped`` may solve them);
- rows the wrapped-phase path solved whose best position is not unique
  ("wrapped_ambiguous");
- rows on the wrong side of the antenna height (``--tag-side`` or the tilt wrong), below
  the floor, with one side assumed, or whose phase does not follow the distance.
"""

from __future__ import annotations

import numpy as np

from relock.io import EstimateTable, ReadTable
from relock.primitives import C0_M_S

__all__ = ["hints", "score", "status_counts", "truth_lines"]

#: a pass shorter than this [m] (bounding-box diagonal of the antenna positions) is "short"
SHORT_APERTURE_M = 0.5
#: a pass whose antenna positions lie within this [m] of a line is "straight"
STRAIGHT_TOL_M = 0.01


def status_counts(est: EstimateTable, fused: bool) -> dict[str, int]:
    """{status: rows} of the fused rows (``fused``) or of the per-antenna rows, most first."""
    m = (np.asarray(est.antenna) == "fused") == fused
    st, n = np.unique(np.asarray(est.status)[m].astype(str), return_counts=True)
    order = np.lexsort((st, -n))
    return {str(st[i]): int(n[i]) for i in order}


def _track_steps(table: ReadTable) -> dict[tuple[str, str], tuple[float, float, float, int]]:
    """Per (tag, antenna): (median antenna step between consecutive reads of a track [m],
    median time between them [s], share of steps longer than lambda/4, reads)."""
    tag = np.asarray(table.tag).astype(str)
    ant = np.asarray(table.antenna).astype(str)
    key = np.char.add(np.char.add(tag, "\x00"), ant)
    _, pair = np.unique(key, return_inverse=True)
    f_u, f_i = np.unique(np.asarray(table.freq_hz), return_inverse=True)
    track = pair.ravel() * max(f_u.size, 1) + f_i.ravel()
    o = np.lexsort((table.t_s, track))
    tr, t, pos = track[o], table.t_s[o], table.antenna_pos_m[o]
    lam4 = C0_M_S / np.asarray(table.freq_hz)[o] / 4.0
    same = np.zeros(tr.size, bool)
    same[1:] = tr[1:] == tr[:-1]
    step = np.zeros(tr.size)
    dt = np.zeros(tr.size)
    step[1:] = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    dt[1:] = np.diff(t)
    out: dict[tuple[str, str], tuple[float, float, float, int]] = {}
    pr = pair.ravel()[o]
    for p in np.unique(pr):
        m = pr == p
        s = same & m
        i = int(np.flatnonzero(m)[0])
        k = (str(tag[o][i]), str(ant[o][i]))
        if not s.any():
            out[k] = (np.nan, np.nan, np.nan, int(m.sum()))
            continue
        out[k] = (float(np.median(step[s])), float(np.median(dt[s])),
                  float(np.mean(step[s] > lam4[s])), int(m.sum()))
    return out


def _aperture(table: ReadTable) -> dict[tuple[str, str], tuple[float, float]]:
    """Per (tag, antenna) and (tag, "fused"): (bounding-box diagonal of the antenna positions
    in the horizontal plane [m], their largest distance from their principal line [m])."""
    tag = np.asarray(table.tag).astype(str)
    ant = np.asarray(table.antenna).astype(str)
    out: dict[tuple[str, str], tuple[float, float]] = {}
    for key_ant in (True, False):
        keys = np.char.add(np.char.add(tag, "\x00"), ant) if key_ant else tag
        u, inv = np.unique(keys, return_inverse=True)
        inv = inv.ravel()
        for j in range(u.size):
            m = inv == j
            p = table.antenna_pos_m[m][:, :2]
            diag = float(np.hypot(*(p.max(axis=0) - p.min(axis=0))))
            c = p - p.mean(axis=0)
            if c.shape[0] >= 2:
                _, _, vt = np.linalg.svd(c, full_matrices=False)
                off = float(np.abs(c @ vt[-1]).max()) if vt.shape[0] > 1 else 0.0
            else:
                off = 0.0
            i = int(np.flatnonzero(m)[0])
            out[(str(tag[i]), str(ant[i]) if key_ant else "fused")] = (diag, off)
    return out


def hints(table: ReadTable, est: EstimateTable, *, tag_side: str | None = None,
          floor_z_m: float | None = None, tag_z_m: float | None = None,
          ci_threshold_m: float = 1.0) -> list[str]:
    """One-line hints for the causes found (module docstring); [] when nothing to say."""
    st = np.asarray(est.status).astype(str)
    ant = np.asarray(est.antenna).astype(str)
    tag = np.asarray(est.tag).astype(str)
    rel = np.asarray(est.reliable, bool)
    ci = np.stack([est.ci_x, est.ci_y, est.ci_z], axis=1)
    out: list[str] = []
    per = ant != "fused"
    wrapped_on = bool(np.isin(st, ("wrapped", "wrapped_ambiguous")).any())
    tip = "" if wrapped_on else ("; or --wrapped: solve them on the wrapped phase (reliable "
                                 "only where one position fits clearly best; as good as "
                                 "the antenna poses)")
    sparse = st == "sparse_reads"
    if sparse.any():
        steps = _track_steps(table)
        lam4 = float(C0_M_S / np.median(np.asarray(table.freq_hz)) / 4.0)
        dts = [steps[(t, a)][1] for t, a in zip(tag[sparse & per], ant[sparse & per])
               if (t, a) in steps and np.isfinite(steps[(t, a)][1])]
        dt = float(np.median(dts)) if dts else float("nan")
        speed = f"; drive below {lam4 / dt:.2g} m/s at this read rate" if dt > 0 else ""
        out.append(f"{int(sparse.sum())} rows sparse_reads: most of their reads lie more than "
                   f"lambda/4 = {100 * lam4:.1f} cm apart, so their segments hold one or two "
                   "reads and the localisation's jitter decides the position (CI infinite)"
                   + speed + tip)
    few = per & (st == "too_few_reads")
    if few.any():
        steps = _track_steps(table)
        lam4 = float(C0_M_S / np.median(np.asarray(table.freq_hz)) / 4.0)
        moved = [steps[(t, a)] for t, a in zip(tag[few], ant[few])
                 if np.isfinite(steps[(t, a)][2]) and steps[(t, a)][2] > 0.5]
        if moved:
            d = float(np.median([m[0] for m in moved]))
            dt = float(np.median([m[1] for m in moved]))
            vmax = lam4 / dt if dt > 0 else float("nan")
            out.append(f"{len(moved)} of {int(few.sum())} too_few_reads tracks: the antenna "
                       f"moved more than lambda/4 = {100 * lam4:.1f} cm between reads (median "
                       f"{100 * d:.1f} cm every {dt:.3g} s), so the phase cannot be unwrapped: "
                       f"drive below {vmax:.2g} m/s at this read rate, or read these tags more "
                       "often")
        if moved and tip:
            out[-1] += tip
        rest = int(few.sum()) - len(moved)
        if rest:
            out.append(f"{rest} too_few_reads tracks: fewer than 8 reads (or no residual "
                       "degree of freedom) in the part of the pass that unwraps")
    n = int((st == "wrapped_ambiguous").sum())
    if n:
        out.append(f"{n} rows solved on the wrapped phase (reads more than lambda/4 apart) "
                   "have another position that fits nearly as well (wrapped_ambiguous, CI "
                   "infinite): more reads per tag, a curved pass, more antenna heights or a "
                   "prior (--tag-side, --floor-z, --tag-z) decide it")
    n = int((rel & (st == "wrapped")).sum())
    if n:
        out.append(f"{n} reliable rows come from the wrapped-phase path (status wrapped): "
                   "their CI assumes the antenna poses good to a few cm")
    ap = _aperture(table)
    weak = np.isin(st, ("ok", "z_side_assumed", "side_inferred", "z_given", "lack_of_fit")) \
        & ~rel & np.all(np.isfinite(np.stack([est.x, est.y, est.z], 1)), axis=1)
    straight = [i for i in np.flatnonzero(weak | (st == "degenerate_geometry"))
                if ap.get((tag[i], ant[i]), (np.inf, np.inf))[1] < STRAIGHT_TOL_M]
    if straight and tag_z_m is None:
        out.append(f"{len(straight)} rows from a straight pass (the antenna within "
                   f"{100 * STRAIGHT_TOL_M:.0f} cm of a line): the tag may lie anywhere on a "
                   "circle about it; give --tag-z if the tags share a known height (a shelf, "
                   "a banner row)")
    short = [i for i in np.flatnonzero(weak) if i not in set(straight)
             and ap.get((tag[i], ant[i]), (np.inf, np.inf))[0] < SHORT_APERTURE_M]
    if short:
        med = float(np.median([ap[(tag[i], ant[i])][0] for i in short]))
        out.append(f"{len(short)} unreliable rows with a short aperture (the antenna passed "
                   f"{100 * med:.0f} cm of them, median; under {100 * SHORT_APERTURE_M:.0f} cm): "
                   "drive past the tags over a longer stretch, ideally with a turn")
    wide = [i for i in np.flatnonzero(weak) if i not in set(straight) | set(short)
            and np.any(ci[i] > ci_threshold_m)]
    if wide:
        axis = "xyz"[int(np.bincount(np.argmax(ci[wide], axis=1), minlength=3).argmax())]
        out.append(f"{len(wide)} rows solved but not reliable: a CI95 half-width over "
                   f"{ci_threshold_m:g} m (mostly {axis}); a pass with a turn, more antenna "
                   "heights or a prior (--tag-side, --floor-z, --tag-z) narrows it")
    n = int((st == "wrong_half_space").sum())
    if n:
        by = f"--tag-side {tag_side}" if tag_side else "the antennas' tilt"
        out.append(f"{n} rows fit better on the other side of the antenna height than {by} "
                   "allows: check --tag-side (or the tilt in the mounts)")
    n = int((st == "below_floor").sum())
    if n:
        out.append(f"{n} rows lie below the floor (z = {floor_z_m:g}), or only the floor "
                   "holds them up: a wrong basin, or a wrong floor height (--floor-z)"
                   if floor_z_m is not None else f"{n} rows below the floor")
    n = int((per & (st == "z_side_assumed")).sum())
    if n and tag_side is None:
        out.append(f"{n} per-antenna rows cannot tell their side of the antenna height "
                   "(horizontal boresight): 'above' assumed, z CI reaching the mirror; give "
                   "--tag-side below|above if the tags lie below or above every antenna")
    n = int((st == "lack_of_fit").sum())
    if n:
        out.append(f"{n} rows: the phase does not follow the distance (lack_of_fit: a bad "
                   "track, or a reflection stronger than the line of sight)")
    n = int((st == "behind_antenna").sum())
    if n:
        out.append(f"{n} rows would lie behind the antennas (a wrong branch of the cost, or "
                   "back-lobe reads); their CI is infinite")
    return out


def score(est: EstimateTable, truth: dict[str, np.ndarray]) -> dict[str, dict[str, float]]:
    """Per antenna id (and "fused"), over the rows whose tag the truth has: rows ``n``,
    finite estimates ``n_est``, error ``mean``/``median`` [m] (over the finite ones; median
    of all, an unsolved row counting as infinitely far), ``n_rel`` reliable rows and their
    ``mean_rel`` error [m], ``coverage`` (share of rows with every axis inside its CI95;
    an infinite CI covers) and ``coverage_rel``, ``far_rel`` (reliable rows more than 3
    times their CI off on some axis) and ``over_1m_rel`` (reliable rows > 1 m off)."""
    tag = np.asarray(est.tag).astype(str)
    ant = np.asarray(est.antenna).astype(str)
    known = np.array([t in truth for t in tag], bool)
    xyz = np.stack([est.x, est.y, est.z], axis=1)
    ci = np.stack([est.ci_x, est.ci_y, est.ci_z], axis=1)
    t = np.stack([truth[s] if s in truth else np.full(3, np.nan) for s in tag]) \
        if tag.size else np.zeros((0, 3))
    e = xyz - t
    with np.errstate(invalid="ignore"):
        err = np.where(np.isfinite(e).all(axis=1), np.linalg.norm(e, axis=1), np.inf)
        cover = np.all(np.abs(e) <= ci, axis=1) | np.all(np.isinf(ci), axis=1)
        far = np.any(np.abs(e) > 3.0 * ci, axis=1) & np.isfinite(err)
    rel = np.asarray(est.reliable, bool)
    out: dict[str, dict[str, float]] = {}
    for a in sorted(set(ant[known]), key=lambda s: (s == "fused", len(s), s)):
        m = known & (ant == a)
        er, rl, cv = err[m], rel[m], cover[m]
        fin = er[np.isfinite(er)]
        out[a] = {"n": int(m.sum()), "n_est": int(fin.size),
                  "mean": float(np.mean(fin)) if fin.size else float("nan"),
                  "median": float(np.median(er)) if er.size else float("nan"),
                  "n_rel": int(rl.sum()),
                  "mean_rel": float(np.mean(er[rl])) if rl.any() else float("nan"),
                  "coverage": float(np.mean(cv)) if cv.size else float("nan"),
                  "coverage_rel": float(np.mean(cv[rl])) if rl.any() else float("nan"),
                  "far_rel": int(np.sum(rl & far[m])),
                  "over_1m_rel": int(np.sum(rl & (er > 1.0)))}
    return out


def _cm(v: float) -> str:
    return "—" if not np.isfinite(v) else f"{100 * v:.1f}"


def truth_lines(est: EstimateTable, truth: dict[str, np.ndarray]) -> list[str]:
    """The ``score`` as one line per antenna (and "fused"), plus the tags the truth lacks."""
    tag = np.unique(np.asarray(est.tag).astype(str))
    missing = [t for t in tag if t not in truth]
    lines = []
    for a, s in score(est, truth).items():
        lines.append(
            f"truth, {'fused' if a == 'fused' else 'antenna ' + a}: {s['n']} tags, error mean "
            f"{_cm(s['mean'])} cm, median {_cm(s['median'])} cm; reliable {s['n_rel']}/{s['n']}"
            f" (mean {_cm(s['mean_rel'])} cm, {s['far_rel']} more than 3x their CI off); CI95 "
            f"covers {s['coverage']:.0%} of rows"
            + ("" if not s["n_rel"] else f", {s['coverage_rel']:.0%} of the reliable"))
    if missing:
        lines.append(f"truth: {len(missing)} of {tag.size} tags have no true position there "
                     "(not scored)")
    return lines
