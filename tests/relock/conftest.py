"""Shared fixtures for relock tests: small analytic apertures."""

import numpy as np
import pytest

from relock import synth


@pytest.fixture
def s_aperture():
    """Antenna positions / boresights of a 3 m S path, antenna 1 m high tilted 30 deg up."""
    base, hd = synth.s_path(200, 3.0, 0.4, 1.0)
    return synth.mount(base, hd, np.array([0.0, 0.0, 1.0]), synth.tilted_boresight(30.0))


@pytest.fixture
def straight_aperture():
    base, hd = synth.straight_path(200, 3.0)
    return synth.mount(base, hd, np.array([0.0, 0.0, 1.0]), synth.tilted_boresight(30.0))


TAGS = np.array([[1.0, 1.2, 1.5], [2.0, 1.5, 1.8], [1.5, 1.0, 1.2], [0.6, 0.9, 2.0]])
