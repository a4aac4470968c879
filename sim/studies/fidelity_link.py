"""Is the real reads' geometry within the simulated reader's forward link? A check of the logs.

A passive tag replies only while the reader's field powers it, so every real read was made
where the real link budget sufficed. `forward_power_dbm` evaluates the simulator's line-of-
sight budget (`sim.radio.antenna`: the patch's cos^q pattern and circular polarisation, the
tag's half-wave dipole pattern and axis; conducted power − cable loss, no multipath) at the
antenna positions and boresights of the reads. The tags' dipole angles on the real banners
are unknown ("random orientations", the paper's Section IV), so `consistent_share` scans
the in-plane angle: the share of angles under which a tag's reads are powered (at least
`READ_SHARE` of them on every antenna that read it) for a given tag sensitivity. Its sum
over a dataset's tags is the number of them the model expects to be read as they were,
under uniformly random angles; every real tag was.

`benchmarks/fidelity.py --link-margin` prints it for every dataset (docs/fidelity.md,
"SBV_V antenna 1's high tags").
"""

from __future__ import annotations

import numpy as np

from relock.io import ReadTable
from relock.primitives import C0_M_S
from scenarios.reader import ReaderConfig
from sim.radio.antenna import cosq_exponent, dipole_vector, patch_gain, patch_polarisation

#: A dipole angle is consistent with a tag when at least this share of its reads on every
#: antenna are powered.
READ_SHARE = 0.95
#: In-plane dipole angles scanned [rad] (from the banner's long axis towards up).
ANGLES_RAD = np.radians(np.arange(0.0, 180.0, 5.0))


def forward_power_dbm(a_pos_m: np.ndarray, bore: np.ndarray, tag_m: np.ndarray,
                      axis: np.ndarray, reader: ReaderConfig, freq_hz: float) -> np.ndarray:
    """Line-of-sight power [dBm] (N,) delivered to a tag at `tag_m` (3,) with unit dipole
    `axis` (3,) by a level patch at `a_pos_m` (N, 3) facing the horizontal part of `bore`
    (N, 3) (its reference axis horizontal), with the reader's power, cable loss, patch and
    tag settings."""
    a = reader.antenna
    k = np.asarray(tag_m, float)[None, :] - np.asarray(a_pos_m, float)
    d = np.linalg.norm(k, axis=1)
    k = k / d[:, None]
    bz = np.array(bore, float)
    bz[:, 2] = 0.0
    bz /= np.maximum(np.linalg.norm(bz, axis=1, keepdims=True), 1e-12)
    xa = np.cross(np.array([0.0, 0.0, 1.0]), bz)
    ya = np.cross(bz, xa)
    R = np.stack([xa, ya, bz], axis=2)
    g = patch_gain(np.sum(k * bz, axis=1), a.gain_dbic, cosq_exponent(a.hpbw_deg),
                   a.front_to_back_db)
    e = patch_polarisation(R, k, a.handedness, a.axial_ratio_db)
    tv = dipole_vector(np.broadcast_to(np.asarray(axis, float), k.shape), k,
                       reader.tag.gain_dbi)
    lam = C0_M_S / freq_hz
    h = np.sqrt(g) * np.sum(tv * e, axis=1) * lam / (4 * np.pi * d)
    return reader.tx_power_dbm - a.cable_loss_db + 20 * np.log10(np.maximum(np.abs(h), 1e-30))


def consistent_share(table: ReadTable, tag: str, tag_m: np.ndarray, sheet_x: np.ndarray,
                     reader: ReaderConfig, sensitivity_dbm: float) -> float:
    """Share of in-plane dipole angles (`ANGLES_RAD`, from the horizontal unit `sheet_x`
    along the banner towards +z) under which at least `READ_SHARE` of the tag's reads on
    every antenna get `sensitivity_dbm` or more by line of sight; NaN without reads."""
    m = np.asarray(table.tag).astype(str) == tag
    if not m.any():
        return float("nan")
    ant = np.asarray(table.antenna).astype(str)[m]
    pos = np.asarray(table.antenna_pos_m, float)[m]
    bore = np.asarray(table.boresight, float)[m]
    f_hz = float(np.median(np.asarray(table.freq_hz, float)[m]))
    ex = np.array([sheet_x[0], sheet_x[1], 0.0]) / np.hypot(sheet_x[0], sheet_x[1])
    ok = 0
    for al in ANGLES_RAD:
        axis = np.cos(al) * ex + np.sin(al) * np.array([0.0, 0.0, 1.0])
        p = forward_power_dbm(pos, bore, tag_m, axis, reader, f_hz)
        ok += all(np.mean(p[ant == a] >= sensitivity_dbm) >= READ_SHARE for a in set(ant))
    return ok / ANGLES_RAD.size
