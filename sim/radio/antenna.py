"""Reader patch and tag dipole: gain patterns and complex polarisation (Jones) vectors.

Polarisation is carried as 3D complex field vectors in the world frame, transverse to the
propagation direction. The coupling between a field E and a receiving antenna with effective
vector h is the plain (unconjugated) product h·E, which makes the link reciprocal and makes a
mirror reflection turn RHCP into LHCP (an RHCP patch does not hear its own wave off a metal
plate at normal incidence).
"""

from __future__ import annotations

import math

import numpy as np

_add = np.add.reduce  # ndarray.sum's reduction without its Python wrapper


def cosq_exponent(hpbw_deg: float) -> float:
    """Exponent q of the cos^q(θ) power pattern whose half-power beamwidth is `hpbw_deg`."""
    half = math.radians(hpbw_deg) / 2.0
    return math.log(0.5) / math.log(math.cos(half))


def patch_gain(
    cos_theta: np.ndarray, gain_dbic: float, q: float, front_to_back_db: float
) -> np.ndarray:
    """Linear power gain of the patch at off-boresight cosine `cos_theta` (any shape).

    G(θ) = G0·max(cos^q θ, 10^(-FBR/10)) in front, G0·10^(-FBR/10) behind.
    """
    back = 10.0 ** (-front_to_back_db / 10.0)
    c = np.minimum(np.maximum(cos_theta, 0.0), 1.0)  # np.clip's values, without its wrapper
    return 10.0 ** (gain_dbic / 10.0) * np.maximum(c**q, back)


def patch_polarisation(
    R_world_antenna: np.ndarray, k_out: np.ndarray, handedness: str, axial_ratio_db: float
) -> np.ndarray:
    """Unit complex field vector radiated by the patch toward unit directions `k_out`.

    R_world_antenna: (N, 3, 3), columns = antenna x (reference axis), y, z (boresight).
    k_out: (N, 3) unit vectors from the antenna. Returns (N, 3) complex, transverse to k_out.
    The local vector is (x̂ ∓ j·r·ŷ)/norm with r = 1/AR (r = 1 is ideal CP; − is RHCP in the
    IEEE sense for e^{jωt} and propagation along +z); off boresight it is projected on the
    transverse plane, so the axial ratio degrades away from the beam as a real patch's does.
    """
    ratio = 10.0 ** (-axial_ratio_db / 20.0)
    sign = -1.0 if handedness == "rhcp" else 1.0
    x = R_world_antenna[..., :, 0]
    y = R_world_antenna[..., :, 1]
    p = x + 1j * sign * ratio * y  # (N, 3)
    p_t = p - _add(p * k_out, axis=-1, keepdims=True) * k_out
    norm = np.sqrt(_add(np.abs(p_t) ** 2, axis=-1, keepdims=True))
    return p_t / np.maximum(norm, 1e-12)


def dipole_vector(u_axis: np.ndarray, k_dir: np.ndarray, gain_dbi: float) -> np.ndarray:
    """Effective (amplitude-weighted) real vector of a half-wave dipole seen along `k_dir`.

    u_axis, k_dir: (N, 3) unit vectors (dipole axis; propagation direction at the tag).
    Magnitude = sqrt(G)·cos(π/2·cosθ)/sinθ (the half-wave dipole pattern, θ from the axis),
    direction = the axis projected on the transverse plane. Returns (N, 3).
    """
    cos_t = _add(u_axis * k_dir, axis=-1, keepdims=True)
    u_t = u_axis - cos_t * k_dir  # |u_t| = sinθ
    sin2 = np.maximum(1.0 - cos_t**2, 1e-12)
    amp = np.sqrt(10.0 ** (gain_dbi / 10.0)) * np.cos(0.5 * np.pi * cos_t) / sin2
    return u_t * amp
