"""The fidelity study's line-of-sight link check against closed forms: the boresight budget,
the patch's polarisation against a dipole seen from 55° above the boresight, and the share of
dipole angles that power a tag."""

import math

import numpy as np
import pytest

from relock.io import ReadTable
from relock.primitives import C0_M_S
from scenarios.reader import ReaderConfig
from sim.radio.antenna import cosq_exponent
from sim.studies.fidelity_link import ANGLES_RAD, consistent_share, forward_power_dbm

F_HZ = 866e6
LAM = C0_M_S / F_HZ
RD = ReaderConfig()
R_AR = 10 ** (-RD.antenna.axial_ratio_db / 20)  # the patch's minor/major field ratio


def test_boresight_budget_is_the_friis_closed_form():
    # a patch at the origin facing +y, a horizontal dipole (along x) 1 m in front
    p = forward_power_dbm(np.zeros((1, 3)), np.array([[0.0, 1.0, 0.0]]),
                          np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0]), RD, F_HZ)
    # its field's component along the patch's x axis: 1 / sqrt(1 + r²) (elliptical CP)
    want = (RD.tx_power_dbm - RD.antenna.cable_loss_db + RD.antenna.gain_dbic
            + RD.tag.gain_dbi + 20 * math.log10(LAM / (4 * math.pi) / math.sqrt(1 + R_AR**2)))
    assert p[0] == pytest.approx(want, abs=1e-9)


def test_a_vertical_dipole_seen_from_below_gets_less_than_a_horizontal_one():
    el = math.radians(55.0)
    tag = np.array([0.0, math.cos(el), math.sin(el)])  # 1 m away, 55° above the boresight
    args = (np.zeros((1, 3)), np.array([[0.0, 1.0, 0.0]]), tag)
    horiz = forward_power_dbm(*args, np.array([1.0, 0.0, 0.0]), RD, F_HZ)[0]
    vert = forward_power_dbm(*args, np.array([0.0, 0.0, 1.0]), RD, F_HZ)[0]
    psi = math.pi / 2 - el  # the vertical dipole's axis is 35° from the line of sight
    amp = math.cos(math.pi / 2 * math.cos(psi)) / math.sin(psi)
    # the patch's vertical field component is foreshortened by cos(el) on that line
    assert vert - horiz == pytest.approx(20 * math.log10(R_AR * math.cos(el) * amp), abs=1e-9)
    # and both lose the cos^q pattern of 55° off boresight against the boresight budget
    q = cosq_exponent(RD.antenna.hpbw_deg)
    front = forward_power_dbm(np.zeros((1, 3)), np.array([[0.0, 1.0, 0.0]]),
                              np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0]), RD, F_HZ)[0]
    norm = math.sqrt(1 + R_AR**2 * math.cos(el) ** 2) / math.sqrt(1 + R_AR**2)
    assert horiz - front == pytest.approx(10 * q * math.log10(math.cos(el))
                                          - 20 * math.log10(norm), abs=1e-9)


def _reads(pos: np.ndarray, tag: str = "t") -> ReadTable:
    n = pos.shape[0]
    return ReadTable(tag=np.full(n, tag), antenna=np.full(n, "1"), t_s=np.arange(n, dtype=float),
                     phase_rad=np.zeros(n), freq_hz=np.full(n, F_HZ), antenna_pos_m=pos,
                     boresight=np.tile([0.0, 1.0, 0.0], (n, 1)))


def test_consistent_share_counts_the_angles_whose_budget_clears_the_sensitivity():
    tag = np.array([0.0, 1.0, 0.0])
    tb = _reads(np.zeros((5, 3)))
    front = forward_power_dbm(np.zeros((1, 3)), np.array([[0.0, 1.0, 0.0]]), tag,
                              np.array([1.0, 0.0, 0.0]), RD, F_HZ)[0]
    assert consistent_share(tb, "t", tag, np.array([1.0, 0.0]), RD, front - 30) == 1.0
    assert consistent_share(tb, "t", tag, np.array([1.0, 0.0]), RD, front + 0.01) == 0.0
    # facing the sheet, an axis at α gets |cos α|² + r² sin² α of the x-aligned power
    thr = front + 10 * math.log10(0.85)  # between r² = 0.79 and 1, on no scanned angle
    gain = np.cos(ANGLES_RAD) ** 2 + R_AR**2 * np.sin(ANGLES_RAD) ** 2
    want = float(np.mean(front + 10 * np.log10(gain) >= thr))
    assert 0.0 < want < 1.0
    assert consistent_share(tb, "t", tag, np.array([1.0, 0.0]), RD, thr) == pytest.approx(want)
    assert math.isnan(consistent_share(tb, "other", tag, np.array([1.0, 0.0]), RD, -18.0))
