"""The simulator's tag-to-tag coupling against relock's coupling term, on identical reads.

A replica of a coupling-on ``testbed campaign`` is located twice from its own reads
(``reads_gt.csv``): as read, and with the simulator's coupling phase 2 arg(1 + h_c / h_LOS)
removed from every read (``sim.radio.channel.TagCoupling``'s formula recomputed from the
scenario's tag positions and dipole axes, the LOS term as the reference, the patch frame
level). The fused shift between the two is the coupling's alone (same reads, same noise);
it is compared with the term's predicted sigma (the CI95 with the term against without,
``CalibrationConfig.coupling_radius_m``) and with the whole CI. Printed per replica: the
median and p90 of |shift| / sigma per axis (a Gaussian: 0.67 and 1.64), |shift| / the CI's
sigma, and the fused CI95 coverage with the coupling phase removed and as read.

    testbed campaign --no-recording --out DIR          # coupling on (the default)
    python benchmarks/coupling_shift.py DIR [--only NAME ...]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

import relock
import scenarios
from relock.config import CalibrationConfig, LocateConfig
from relock.datasets import read_truth
from relock.io import ReadTable, read_read_table
from sim.procgen import world_tags
from sim.radio.antenna import dipole_vector, patch_polarisation
from sim.settings import methods

C0_M_S = 299_792_458.0


def coupling_phase(tab: ReadTable, ids: list[str], pos: np.ndarray, axis: np.ndarray,
                   radius_m: float, gain_dbi: float, ar_db: float, handedness: str
                   ) -> np.ndarray:
    """2 arg(1 + h_c / h_LOS) (N,) [rad] of each read (the round trip), every tag within
    ``radius_m`` of the read one a re-radiating neighbour (pos (T, 3), axis (T, 3))."""
    idx = {t: i for i, t in enumerate(ids)}
    ti = np.array([idx[t] for t in tab.tag])
    a, b = tab.antenna_pos_m, tab.boresight
    x = np.cross(np.array([0.0, 0.0, 1.0]), b)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    R = np.stack([x, np.cross(b, x), b], axis=2)                    # (N, 3, 3) level patch
    lam = C0_M_S / tab.freq_hz
    t = pos[ti]
    k0 = t - a
    d0 = np.linalg.norm(k0, axis=1)
    k0 /= d0[:, None]
    h0 = (np.sum(dipole_vector(axis[ti], k0, gain_dbi) * patch_polarisation(
        R, k0, handedness, ar_db), 1) / d0 * np.exp(-2j * np.pi * d0 / lam))
    ratio = np.zeros(len(tab), complex)
    D = np.linalg.norm(pos[:, None] - pos[None], axis=2)
    for j in range(len(ids)):
        m = (D[ti, j] < radius_m) & (D[ti, j] > 1e-4)
        if not m.any():
            continue
        k1 = pos[j] - a[m]
        d1 = np.linalg.norm(k1, axis=1)
        k1 /= d1[:, None]
        k2 = t[m] - pos[j]
        d2 = np.linalg.norm(k2, axis=1)
        k2 /= d2[:, None]
        u = np.broadcast_to(axis[j], k1.shape)
        hc = (np.sum(dipole_vector(u, k1, gain_dbi) * patch_polarisation(
            R[m], k1, handedness, ar_db), 1)
            * np.sum(dipole_vector(axis[ti[m]], k2, gain_dbi) * dipole_vector(u, k2, gain_dbi),
                     1)
            * lam[m] / (4 * np.pi * d1 * np.maximum(d2, lam[m] / (2 * np.pi)))
            * np.exp(-2j * np.pi * (d1 + d2) / lam[m]))
        ratio[m] += hc / h0[m]
    return 2.0 * np.angle(1.0 + ratio)


def _fused(tab: ReadTable, side: str | None, radius_m: float
           ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    cfg = LocateConfig(floor_z_m=0.0, calibration=CalibrationConfig(coupling_radius_m=radius_m))
    est = relock.locate(tab, config=cfg, tag_side=side)
    return {str(est.tag[i]): (np.array([est.x[i], est.y[i], est.z[i]]),
                              np.array([est.ci_x[i], est.ci_y[i], est.ci_z[i]]))
            for i in np.flatnonzero(np.asarray(est.antenna) == "fused")}


def _coverage(e: dict[str, tuple[np.ndarray, np.ndarray]], truth: dict[str, np.ndarray]
              ) -> str:
    ins = [bool(np.all(np.abs(p - truth[t]) <= c)) for t, (p, c) in e.items()
           if np.all(np.isfinite(p)) and np.all(np.isfinite(c))]
    return f"{100 * np.mean(ins):.1f} % of {len(ins)}" if ins else "-"


def replica(d: Path) -> None:
    sc = scenarios.load(str(d / "scenario.toml"))
    ch, ant = sc.reader.channel, sc.reader.antenna
    if ch.tag_coupling_radius_m <= 0:
        print(f"{d.name}: coupling off in its scenario, skipped")
        return
    lay = world_tags(sc)
    pos = np.asarray(lay.pos_m)
    tab = read_read_table(d / "reads_gt.csv")
    dphi = coupling_phase(tab, list(lay.ids), pos, np.asarray(lay.R_world_tag)[:, :, 0],
                          ch.tag_coupling_radius_m, sc.reader.tag.gain_dbi,
                          ant.axial_ratio_db, ant.handedness)
    clean = dataclasses.replace(tab, phase_rad=np.mod(tab.phase_rad + dphi, 2 * np.pi))
    truth = read_truth(d / "tags_truth.csv")
    side = methods(sc)["ours"].tag_side
    r = ch.tag_coupling_radius_m
    e_clean, e_raw, e_term = (_fused(clean, side, 0.0), _fused(tab, side, 0.0),
                              _fused(tab, side, r))
    rows = []
    for t, (p1, c1) in e_raw.items():
        p0, _ = e_clean.get(t, (np.full(3, np.nan), None))
        pt, ct = e_term[t]
        ok = np.all(np.isfinite(np.concatenate([p0, p1, c1, ct])))
        if ok and np.allclose(pt, p1, atol=1e-9):      # the term moved no basin decision
            rows.append(np.concatenate([p1 - p0, np.sqrt(np.maximum(ct ** 2 - c1 ** 2, 0.0)),
                                        ct]) / np.repeat([1.0, 1.96, 1.96], 3))
    print(f"== {d.name}: {len(tab)} reads, coupling phase rms "
          f"{np.sqrt(np.mean(dphi ** 2)):.2f} rad, fused coverage (no term) with it removed "
          f"{_coverage(e_clean, truth)}, as read {_coverage(e_raw, truth)}")
    if not rows:
        return
    a = np.array(rows)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.abs(a[:, :3]) / a[:, 3:6]
        w = np.abs(a[:, :3]) / a[:, 6:9]
    z = z[np.isfinite(z).all(1)]
    print(f"  {len(a)} rows; |shift| / term sigma x y z: median "
          f"{np.round(np.median(z, 0), 2)}, p90 {np.round(np.quantile(z, 0.9, 0), 2)}; "
          f"|shift| / CI sigma (worst axis): median {np.median(w.max(1)):.2f}, p90 "
          f"{np.quantile(w.max(1), 0.9):.2f}, beyond 1.96 {int((w > 1.96).sum())} row-axes")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root", type=Path, help="a `testbed campaign --out` folder")
    ap.add_argument("--only", action="append", help="these replicas only (repeatable)")
    a = ap.parse_args(argv)
    need = ("reads_gt.csv", "scenario.toml", "tags_truth.csv")
    runs = sorted(p for p in a.root.iterdir() if all((p / f).exists() for f in need)) \
        if a.root.is_dir() else []
    runs = [p for p in runs if not a.only or p.name in a.only]
    if not runs:
        print(f"{a.root}: no replica folder with {', '.join(need)} (a `testbed campaign "
              "--out` folder)", file=sys.stderr)
        return 2
    for d in runs:
        replica(d)
    return 0


if __name__ == "__main__":
    sys.exit(main())
