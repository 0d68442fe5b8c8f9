"""The gradient-vs-PI² experiment (issue 25) at quick scale honours its contract."""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
KEYS = ("cost_pi2", "cost_grad", "rollouts_pi2", "rollouts_grad", "grad_fd_rel_error")


def check_metrics(metrics: dict) -> None:
    """The contract of ``metrics.json`` (shared with a manual check of a finished run)."""
    for key in KEYS:
        assert metrics[key] is not None, key
    for curve in ("cost_pi2", "cost_grad"):
        assert all(math.isfinite(c) for c in metrics[curve])
        assert metrics[curve][-1] < metrics[curve][0]  # both learners lower the cost
    assert metrics["cost_pi2"][0] == pytest.approx(metrics["cost_grad"][0], rel=1e-9)  # same start
    assert len(metrics["rollouts_pi2"]) == len(metrics["cost_pi2"])
    assert len(metrics["rollouts_grad"]) == len(metrics["cost_grad"])
    # Forward mode through the smooth reach agrees with central differences (float64).
    assert metrics["grad_fd_rel_error"] < 1e-2
    # The contact task: both learners start from the same reaching stroke (finite cost below
    # the 4500 of a ball that stops short), and its checks are fractions of the directions.
    assert metrics["pool_cost_pi2"][0] == pytest.approx(metrics["pool_cost_grad"][0], rel=1e-9)
    assert metrics["pool_cost_grad"][0] < 4500
    assert all(math.isfinite(c) for c in metrics["pool_cost_grad"] + metrics["pool_cost_pi2"])
    assert len(metrics["pool_rollouts_grad"]) == len(metrics["pool_cost_grad"])
    for key in ("grad_sign_agreement", "grad_fd_exact_fraction", "grad_zero_fraction"):
        assert 0.0 <= metrics[key] <= 1.0, key
    # AD is the derivative of the simulated cost: central differences at h = 1e-6 find it.
    assert metrics["grad_fd_exact_fraction"] >= 0.5


@pytest.mark.slow
def test_gradient_vs_pi2_quick_run(tmp_path):
    """The whole experiment (MJX, ~10 min on the loaded 2-core VM) in its own process (it turns
    on jax_enable_x64 for the whole process)."""
    cmd = [sys.executable, "-m", "experiments.gradient_vs_pi2", "--quick", "--out", str(tmp_path)]
    subprocess.run(cmd, cwd=ROOT, check=True)
    out = tmp_path / "gradient_vs_pi2"
    check_metrics(json.loads((out / "metrics.json").read_text()))
    assert (out / "gradient_vs_pi2.png").exists()
    renders = json.loads((out / "renders.json").read_text())
    assert renders["reach"] and renders["stroke"]
