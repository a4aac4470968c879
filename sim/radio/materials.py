"""Radio materials: complex permittivity at the carrier, Fresnel and thin-slab coefficients.

Permittivity model ε_r = a·f_GHz^b − j·σ/(ω ε0) with σ = c·f_GHz^d (the form of ITU-R P.2040;
parameters rounded, good to a few percent near 0.9 GHz). Metal is a good conductor
(σ = 1e7 S/m), which the same formulas turn into a perfect reflector.

Sign convention (used by `sim.radio.channel`): for an incidence direction k̂ on a surface with
normal n̂, ŝ = k̂ × n̂ / |k̂ × n̂| (TE), p̂ = ŝ × k̂ (TM, taken on each side with its own k̂).
With that basis a perfect conductor has r_s = -1 and r_p = +1 at normal incidence.
"""

from __future__ import annotations

import numpy as np

from relock.primitives import C0_M_S

EPS0 = 8.8541878128e-12

#: name -> (a, b, c, d): ε' = a f^b, σ = c f^d [S/m], f in GHz.
MATERIALS: dict[str, tuple[float, float, float, float]] = {
    "concrete": (5.24, 0.0, 0.0462, 0.7822),
    "metal": (1.0, 0.0, 1.0e7, 0.0),
    "wood": (1.99, 0.0, 0.0047, 1.0718),
    "cardboard": (2.0, 0.0, 0.005, 1.0),
    "plastic": (2.5, 0.0, 0.002, 1.0),
    "glass": (6.31, 0.0, 0.0036, 1.3394),
    "drywall": (2.73, 0.0, 0.0085, 0.9395),
}

#: Materials that stop the wave outright (transmission 0).
OPAQUE = frozenset({"metal"})


class MaterialError(ValueError):
    """Unknown material name."""


def permittivity(material: str, freq_hz: float | np.ndarray) -> np.ndarray:
    """Complex relative permittivity ε' − jε'' of `material` at `freq_hz` (any shape)."""
    if material not in MATERIALS:
        raise MaterialError(f"unknown radio material {material!r}; allowed: {sorted(MATERIALS)}")
    a, b, c, d = MATERIALS[material]
    f_ghz = np.asarray(freq_hz, dtype=float) / 1e9
    sigma = c * f_ghz**d
    return a * f_ghz**b - 1j * sigma / (2 * np.pi * f_ghz * 1e9 * EPS0)


def fresnel(eps: np.ndarray, cos_i: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Half-space reflection (r_s, r_p) for incidence cosine `cos_i` ∈ (0, 1]; broadcast shapes."""
    cos_i = np.asarray(cos_i, dtype=float)
    root = np.sqrt(eps - (1.0 - cos_i**2) + 0j)
    r_s = (cos_i - root) / (cos_i + root)
    r_p = (eps * cos_i - root) / (eps * cos_i + root)
    return r_s, r_p


def slab(
    eps: np.ndarray, cos_i: np.ndarray, thickness_m: np.ndarray, freq_hz: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Slab of thickness d in air: reflection (R_s, R_p) and transmission (T_s, T_p).

    T is relative to the free-space path across the slab (phase of the plane wave that would
    have crossed d·cosθ of air removed), so a lossless vacuum slab gives T = 1 exactly.
    Infinite thickness gives the half-space Fresnel reflection and zero transmission.
    """
    eps = np.asarray(eps)
    cos_i = np.asarray(cos_i, dtype=float)
    r_s, r_p = fresnel(eps, cos_i)
    k0 = 2 * np.pi * np.asarray(freq_hz, dtype=float) / C0_M_S
    root = np.sqrt(eps - (1.0 - cos_i**2) + 0j)
    d = np.asarray(thickness_m, dtype=float)
    finite = np.isfinite(d)
    delta = k0 * np.where(finite, d, 0.0) * root  # one-way phase thickness inside
    # Pick the decaying branch (Im(delta) ≤ 0 for e^{-j delta}).
    delta = np.where(delta.imag > 0, -delta, delta)
    e1 = np.exp(-1j * delta)
    e2 = e1 * e1
    air = np.exp(1j * k0 * np.where(finite, d, 0.0) * cos_i)
    out = []
    for r in (r_s, r_p):
        den = 1.0 - r * r * e2
        refl = r * (1.0 - e2) / den
        trans = (1.0 - r * r) * e1 / den * air
        out.append((np.where(finite, refl, r), np.where(finite, trans, 0.0)))
    (R_s, T_s), (R_p, T_p) = out
    return R_s, R_p, T_s, T_p


def slab_reflection(
    eps: np.ndarray, cos_i: np.ndarray, thickness_m: np.ndarray, freq_hz: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(R_s, R_p) of `slab` (the same arithmetic), without its transmission terms."""
    eps = np.asarray(eps)
    cos_i = np.asarray(cos_i, dtype=float)
    root = np.sqrt(eps - (1.0 - cos_i**2) + 0j)  # fresnel's (and slab's) root
    r_s = (cos_i - root) / (cos_i + root)
    r_p = (eps * cos_i - root) / (eps * cos_i + root)
    k0 = 2 * np.pi * np.asarray(freq_hz, dtype=float) / C0_M_S
    d = np.asarray(thickness_m, dtype=float)
    finite = np.isfinite(d)
    delta = k0 * np.where(finite, d, 0.0) * root
    delta = np.where(delta.imag > 0, -delta, delta)
    e1 = np.exp(-1j * delta)
    e2 = e1 * e1
    out = []
    for r in (r_s, r_p):
        den = 1.0 - r * r * e2
        out.append(np.where(finite, r * (1.0 - e2) / den, r))
    return out[0], out[1]
