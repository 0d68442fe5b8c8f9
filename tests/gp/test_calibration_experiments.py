"""Smoke tests of the Ch. 6 experiments (MuJoCo simulations, minutes): ``pytest -m slow``.

Each runs in a subprocess: the experiment scripts switch on ``jax_enable_x64`` at import.
"""

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("mujoco")
pytest.importorskip("matplotlib")

ROOT = Path(__file__).resolve().parents[2]


def _run(name, out):
    cmd = [sys.executable, "-m", f"experiments.{name}", "--quick", "--out", str(out)]
    subprocess.run(cmd, cwd=ROOT, check=True, timeout=1800)
    return json.loads((out / name / "metrics.json").read_text())


@pytest.mark.slow
def test_calibration_arm_quick(tmp_path):
    metrics = _run("calibration_arm", tmp_path)
    for key in ("err_fk_cm", "err_fko_cm", "err_fkogp_cm", "err_fk_deg", "err_fkogp_deg"):
        assert len(metrics[key]) == 3
    # the offset removes the systematic error, the GP most of the rest (Table 6.2)
    assert sum(metrics["err_fko_cm"]) < sum(metrics["err_fk_cm"])
    assert sum(metrics["err_fkogp_cm"]) < sum(metrics["err_fko_cm"])
    assert (tmp_path / "calibration_arm" / "fig6_6_arm_errors.png").exists()


@pytest.mark.slow
def test_calibration_head_quick(tmp_path):
    metrics = _run("calibration_head", tmp_path)
    for key in ("std_fk_cm", "std_fkgp_cm", "std_fk_deg", "std_fkgp_deg"):
        assert len(metrics[key]) == 3
    assert sum(metrics["std_fkgp_cm"]) < sum(metrics["std_fk_cm"])  # Table 6.1
    assert (tmp_path / "calibration_head" / "fig6_4_head_marker_std.png").exists()
