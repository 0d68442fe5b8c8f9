"""Helpers shared by tests (importable because pytest puts tests/ on sys.path)."""

import os
import subprocess
import sys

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


def run_on_emulated_devices(script: str, n_devices: int = 4, timeout: float = 900) -> str:
    """Run ``script`` in a fresh Python whose JAX sees ``n_devices`` emulated CPU devices (the
    device count is fixed when JAX starts, so it needs its own process). Asserts a zero exit
    status and that the script's last line starts with "OK"; returns that line."""
    env = dict(os.environ)
    env["XLA_FLAGS"] = (
        env.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={n_devices}"
    )
    env["JAX_PLATFORMS"] = "cpu"
    out = subprocess.run(
        [sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=timeout
    )
    assert out.returncode == 0, out.stderr[-3000:]
    # mujoco.mjx prints its optional-backend notices to stdout before the script's own line.
    lines = out.stdout.strip().splitlines()
    assert lines and lines[-1].startswith("OK"), out.stdout
    return lines[-1]
