"""Demonstrations shared by the DMP tests."""

import numpy as np
import pytest
from jaxasm_testing import min_jerk


@pytest.fixture
def demo_2d():
    """A curved 2-D demonstration (minimum-jerk in x, a bump in y), 1 s at dt = 0.01."""
    n, dt = 101, 0.01
    t = np.linspace(0.0, 1.0, n)
    pos, _, _ = min_jerk([0.0, 0.0], [1.0, 0.5], n)
    pos[:, 1] += 0.4 * np.sin(np.pi * t) ** 2 * np.sin(2 * np.pi * t)
    return pos, dt
