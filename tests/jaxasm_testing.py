"""Helpers shared by tests (importable because pytest puts tests/ on sys.path)."""

import numpy as np

# Tolerances keyed by dtype, for comparisons against float64 NumPy references.
RTOL = {np.dtype("float32"): 2e-4, np.dtype("float64"): 1e-9}


def min_jerk(start, goal, n, duration=1.0):
    """Minimum-jerk movement and its exact derivatives, each [n, d] (float64)."""
    start, goal = np.atleast_1d(start).astype(float), np.atleast_1d(goal).astype(float)
    t = np.linspace(0.0, 1.0, n)[:, None]
    amp = goal - start
    pos = start + amp * (10 * t**3 - 15 * t**4 + 6 * t**5)
    vel = amp * (30 * t**2 - 60 * t**3 + 30 * t**4) / duration
    acc = amp * (60 * t - 180 * t**2 + 120 * t**3) / duration**2
    return pos, vel, acc
