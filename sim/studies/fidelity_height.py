"""Where the joint estimate's height error comes from: the fidelity study's diagnostics.

The phase history of a nearly straight pass fixes a tag's range to the antenna's path (the
closest-approach distance ρ) and its position along it, not the angle around it; the height
comes from intersecting the antennas' circles, at a shallow angle when the tags lie below
(or between) the antennas. So the joint height error is the per-antenna range error times a
geometric factor of 2–3. These functions measure the pieces on a read table with truth, real
or simulated (`benchmarks/fidelity.py --height` prints them for every dataset):

- `range_errors`: δρ = ρ(estimate) − ρ(truth) of every per-antenna estimate, ρ the shortest
  distance from the point to the track's recorded antenna positions (the mirror solution
  about the antenna height has the same ρ on a straight pass, so δρ ignores the mirror).
- `joint_error_parts`: the joint (fused) error's height std and horizontal rms.
- `common_mode_fits`: the phase residual against the truth, per antenna, least-squares
  fitted by sources common to every tag of a drive (what a pose error of the robot or a
  clock offset would be): a track offset only, + a time offset τ (antenna displacement
  v(t)·τ), + a smooth height error z(t) (piecewise linear, knots every `knot_s`). A source
  that explains the residual must take most of it with a plausible magnitude.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from relock.io import EstimateTable, ReadTable
from relock.primitives import C0_M_S

#: Tracks shorter than this many reads are skipped.
MIN_READS = 30


def _rows(table: ReadTable, tag: str, antenna: str) -> np.ndarray:
    m = np.flatnonzero((np.asarray(table.tag).astype(str) == tag)
                       & (np.asarray(table.antenna).astype(str) == antenna))
    return m[np.argsort(np.asarray(table.t_s)[m], kind="stable")]


def range_errors(table: ReadTable, est: EstimateTable,
                 truth: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """{antenna: δρ (K,) [m]} of the per-antenna estimates with a finite position."""
    out: dict[str, list[float]] = {}
    ea = np.asarray(est.antenna).astype(str)
    et = np.asarray(est.tag).astype(str)
    for i in np.flatnonzero(ea != "fused"):
        p = np.array([est.x[i], est.y[i], est.z[i]], float)
        if et[i] not in truth or not np.all(np.isfinite(p)):
            continue
        m = _rows(table, et[i], ea[i])
        if m.size < MIN_READS:
            continue
        a = np.asarray(table.antenna_pos_m)[m]
        rho_t = float(np.min(np.linalg.norm(a - truth[et[i]], axis=1)))
        out.setdefault(ea[i], []).append(float(np.min(np.linalg.norm(a - p, axis=1))) - rho_t)
    return {k: np.asarray(v) for k, v in out.items()}


def joint_error_parts(est: EstimateTable, truth: dict[str, np.ndarray]) -> tuple[float, float]:
    """(height std [m], horizontal rms [m]) of the joint rows' errors (NaN if none)."""
    ea = np.asarray(est.antenna).astype(str)
    et = np.asarray(est.tag).astype(str)
    e = []
    for i in np.flatnonzero(ea == "fused"):
        p = np.array([est.x[i], est.y[i], est.z[i]], float)
        if et[i] in truth and np.all(np.isfinite(p)):
            e.append(p - truth[et[i]])
    if not e:
        return math.nan, math.nan
    err = np.asarray(e)
    return float(np.std(err[:, 2])), float(np.sqrt(np.mean(np.sum(err[:, :2] ** 2, axis=1))))


@dataclasses.dataclass(frozen=True)
class CommonModeFit:
    """Residual rms [rad] left by each model of one antenna's drive, and the fitted values."""

    antenna: str
    n_tracks: int
    rms_offset_rad: float
    rms_tau_rad: float
    tau_s: float
    rms_z_rad: float
    z_range_m: float


def _hat(t: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """Piecewise-linear basis (N, len(knots)): partition of unity on [knots[0], knots[-1]]."""
    B = np.zeros((t.size, knots.size))
    for j in range(knots.size):
        if j > 0:
            m = (t >= knots[j - 1]) & (t <= knots[j])
            B[m, j] = (t[m] - knots[j - 1]) / (knots[j] - knots[j - 1])
        if j + 1 < knots.size:
            m = (t >= knots[j]) & (t <= knots[j + 1])
            B[m, j] = np.maximum(B[m, j], (knots[j + 1] - t[m]) / (knots[j + 1] - knots[j]))
    return B


def common_mode_fits(table: ReadTable, truth: dict[str, np.ndarray], antenna: str,
                     knot_s: float = 10.0, vel_span_s: float = 3.0) -> CommonModeFit | None:
    """Fit one antenna's residuals against the truth by common sources (module docstring);
    None with fewer than two tracks."""
    tracks = []
    for tg in sorted(truth):
        m = _rows(table, tg, antenna)
        if m.size < MIN_READS:
            continue
        a = np.asarray(table.antenna_pos_m)[m]
        t = np.asarray(table.t_s)[m]
        k = 4 * np.pi * np.asarray(table.freq_hz)[m] / C0_M_S
        d = np.linalg.norm(a - truth[tg], axis=1)
        r = np.unwrap(np.angle(np.exp(1j * (np.asarray(table.phase_rad)[m] - k * d))))
        tracks.append((t, a, k, (a - truth[tg]) / d[:, None], r - r.mean()))
    if len(tracks) < 2:
        return None
    t_all = np.concatenate([x[0] for x in tracks])
    a_all = np.concatenate([x[1] for x in tracks])
    o = np.argsort(t_all, kind="stable")
    ts, as_ = t_all[o], a_all[o]

    def velocity(t: np.ndarray) -> np.ndarray:
        j0 = np.clip(np.searchsorted(ts, t - vel_span_s), 0, ts.size - 1)
        j1 = np.clip(np.searchsorted(ts, t + vel_span_s), 0, ts.size - 1)
        return (as_[j1] - as_[j0]) / np.maximum(ts[j1] - ts[j0], 1e-3)[:, None]

    knots = np.arange(ts[0], ts[-1] + knot_s, knot_s)
    n = len(tracks)
    y = np.concatenate([x[4] for x in tracks])

    def fit(cols: list[np.ndarray] | None) -> tuple[float, np.ndarray]:
        blocks = []
        for i, x in enumerate(tracks):
            off = np.zeros((x[0].size, n))
            off[:, i] = 1.0
            blocks.append(off if cols is None else np.hstack([off, cols[i]]))
        A = np.vstack(blocks)
        sol = np.linalg.lstsq(A, y, rcond=None)[0]
        return float(np.sqrt(np.mean((y - A @ sol) ** 2))), sol[n:]

    rms0, _ = fit(None)
    rms_tau, tau = fit([(x[2] * np.sum(x[3] * velocity(x[0]), axis=1))[:, None]
                        for x in tracks])
    rms_z, z = fit([x[2][:, None] * x[3][:, 2:3] * _hat(x[0], knots) for x in tracks])
    return CommonModeFit(antenna, n, rms0, rms_tau, float(tau[0]), rms_z, float(np.ptp(z)))


def height_report(name: str, real: ReadTable, real_est: EstimateTable,
                  real_truth: dict[str, np.ndarray], sim: ReadTable, sim_est: EstimateTable,
                  sim_truth: dict[str, np.ndarray]) -> list[str]:
    """Text lines: median |δρ| per antenna and the joint error's parts, real and simulated;
    the common-mode fits of the real residuals."""
    lines = [f"== {name}"]
    for side, tb, est, tr in (("real", real, real_est, real_truth),
                              ("sim ", sim, sim_est, sim_truth)):
        dr = range_errors(tb, est, tr)
        z_std, xy_rms = joint_error_parts(est, tr)
        med = "  ".join(f"{a}: {100 * float(np.median(np.abs(v))):4.1f}"
                        for a, v in sorted(dr.items()))
        lines.append(f"  {side}: median |δρ| per antenna [cm]  {med}   |  joint error: height "
                     f"std {100 * z_std:5.1f} cm, horizontal rms {100 * xy_rms:5.1f} cm")
    ants = sorted({str(a) for a in np.asarray(real.antenna)}, key=lambda a: (len(a), a))
    for a in ants:
        f = common_mode_fits(real, real_truth, a)
        if f is None:
            continue
        lines.append(f"  real ant {a} residual vs truth ({f.n_tracks} tracks): rms "
                     f"{f.rms_offset_rad:.2f} rad; + time offset {f.rms_tau_rad:.2f} rad "
                     f"(τ {f.tau_s:+.2f} s); + common height z(t) {f.rms_z_rad:.2f} rad "
                     f"(z range {100 * f.z_range_m:.0f} cm)")
    return lines
