"""The Ch. 6 experiments: where their errors come from (cheap) and end-to-end runs (slow).

The cheap tests check that the errors the GPs learn come out of the MuJoCo simulation (joint
compliance and the counterbalancing spring under gravity), not from a formula: switch the physics
off and the error vanishes; change it and the error changes as mechanics says. The end-to-end
``--quick`` runs (minutes each) are marked slow and run in a subprocess (the scripts switch on
``jax_enable_x64`` in ``main``).
"""

import json
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

pytest.importorskip("mujoco")

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def arm_module():
    from experiments import calibration_arm

    return calibration_arm


@pytest.fixture(scope="module")
def head_module():
    from experiments import calibration_head

    return calibration_head


def _arm_posture(arm):
    """The home posture turned and bent a little (marker well above the table)."""
    return arm.home[arm.arm_qpos] + np.array([0.3, -0.2, 0.1, -0.3, 0.2, 0.3, 0.0])


def test_arm_deflection_comes_from_gravity_on_the_joint_stiffness(arm_module):
    mod = arm_module
    with jax.enable_x64(True):
        arm = mod.ArmSim(mod.QUICK)
        q_m = _arm_posture(arm)
        pos, _, q_link, steps = arm.settle(q_m)
        fk_pos, _ = arm.fk(q_m)
        deflection = q_link - q_m
        assert steps < mod.QUICK.max_settle_steps  # settled, not cut off
        # gravity sags the shoulder and elbow by a visible amount and moves the marker
        assert np.max(np.abs(deflection)) > np.deg2rad(0.1)
        assert np.linalg.norm(pos - fk_pos) > 1e-3

        # twice the stiffness, about half the deflection (linear spring, small angles)
        stiffer = mod.ArmSim(mod.Settings(stiffness=tuple(2 * k for k in mod.QUICK.stiffness)))
        _, _, q_stiff, _ = stiffer.settle(q_m)
        big = np.abs(deflection) > 0.2 * np.max(np.abs(deflection))
        ratio = (q_stiff - q_m)[big] / deflection[big]
        np.testing.assert_allclose(ratio, 0.5, atol=0.05)

        # no gravity: the springs hold the links at the encoder readings
        arm.model.opt.gravity[:] = 0.0
        pos0, _, q0, _ = arm.settle(q_m)
        assert np.max(np.abs(q0 - q_m)) < 1e-3 * np.max(np.abs(deflection))
        assert np.linalg.norm(pos0 - fk_pos) < 1e-6


def test_arm_deflection_depends_on_posture(arm_module):
    """The error is a function of the configuration (what the GP learns), not a constant."""
    mod = arm_module
    with jax.enable_x64(True):
        arm = mod.ArmSim(mod.QUICK)
        q_a = _arm_posture(arm)
        q_b = q_a + np.array([0.0, 0.4, 0.0, 0.5, 0.0, -0.4, 0.0])
        d_a = arm.settle(q_a)[2] - q_a
        d_b = arm.settle(q_b)[2] - q_b
        assert np.max(np.abs(d_a - d_b)) > 0.1 * np.max(np.abs(d_a))


def test_head_error_comes_from_spring_and_gravity(head_module):
    mod = head_module
    with jax.enable_x64(True):
        head = mod.HeadSim(mod.QUICK)
        configs = [np.array([0.0, 0.0, 0.2, 0.3]), np.array([0.0, 0.6, -0.3, 0.9])]
        errors = []
        for c in configs:
            settled, _ = head.settle(c)
            err = np.asarray(mod.gp.pose_error(head.fk(c), settled))
            errors.append(err)
        # the chain bends by millimetres to degrees, and differently in each configuration
        assert all(np.linalg.norm(e[3:]) > np.deg2rad(0.05) for e in errors)
        assert np.linalg.norm(errors[0] - errors[1]) > 0.2 * np.linalg.norm(errors[0])

        # no gravity and no spring: the servos reach the commanded angles, FK is exact
        head.model.opt.gravity[:] = 0.0
        head.model.tendon_stiffness[head.model.tendon("tilt_spring").id] = 0.0
        for c in configs:
            settled, _ = head.settle(c)
            err = np.asarray(mod.gp.pose_error(head.fk(c), settled))
            assert np.linalg.norm(err) < 1e-6


def test_marker_spread_matches_numpy(head_module):
    """Per-marker and pooled position std of marker_spread against a direct NumPy computation."""
    mod = head_module
    rng = np.random.default_rng(0)
    marker = np.repeat(np.arange(mod.N_MARKERS), 5)
    pos = rng.normal(size=(marker.size, 3)) * 0.01 + marker[:, None] * 0.06
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (marker.size, 1))
    with jax.enable_x64(True):
        per_p, per_r, counts, pooled_p, pooled_r = mod.marker_spread(mod.rigid(pos, quat), marker)
    ref = np.stack([pos[marker == j].std(axis=0) for j in range(mod.N_MARKERS)])
    np.testing.assert_allclose(per_p, 100 * ref, rtol=1e-9)
    dev = np.concatenate([pos[marker == j] - pos[marker == j].mean(0) for j in range(32)])
    np.testing.assert_allclose(pooled_p, 100 * np.sqrt(np.mean(dev**2, axis=0)), rtol=1e-9)
    np.testing.assert_allclose(pooled_r, 0.0, atol=1e-9)
    np.testing.assert_array_equal(counts, 5)


def _run(name, out):
    cmd = [sys.executable, "-m", f"experiments.{name}", "--quick", "--out", str(out)]
    subprocess.run(cmd, cwd=ROOT, check=True, timeout=1800)
    return json.loads((out / name / "metrics.json").read_text())


@pytest.mark.slow
def test_calibration_arm_quick(tmp_path):
    pytest.importorskip("matplotlib")
    metrics = _run("calibration_arm", tmp_path)
    for tag in ("fk", "fko", "fkogp"):
        assert len(metrics[f"err_{tag}_cm"]) == 3 and len(metrics[f"err_{tag}_deg"]) == 3
    # the offset removes the systematic error, the GP most of the rest (Table 6.2)
    assert sum(metrics["err_fko_cm"]) < sum(metrics["err_fk_cm"])
    assert sum(metrics["err_fkogp_cm"]) < sum(metrics["err_fko_cm"])
    assert sum(metrics["err_fkogp_deg"]) < sum(metrics["err_fko_deg"])
    assert (tmp_path / "calibration_arm" / "fig6_6_arm_errors.png").exists()


@pytest.mark.slow
def test_calibration_head_quick(tmp_path):
    pytest.importorskip("matplotlib")
    metrics = _run("calibration_head", tmp_path)
    for key in ("std_fk_cm", "std_fkgp_cm", "std_fk_deg", "std_fkgp_deg"):
        assert len(metrics[key]) == 3
    assert sum(metrics["std_fkgp_cm"]) < sum(metrics["std_fk_cm"])  # Table 6.1
    assert (tmp_path / "calibration_head" / "fig6_4_head_marker_std.png").exists()
