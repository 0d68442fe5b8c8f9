"""Data shared by the GP tests."""

import numpy as np
import pytest
from gp_testing import smooth_data


@pytest.fixture(scope="module")
def data():
    """A small 3-D, two-output regression problem (n = 40) and query points."""
    x, y = smooth_data(40)
    x_star = np.random.default_rng(1).uniform(-1.2, 1.2, (15, 3))
    return x, y, x_star
