"""Frame helpers of the sensor read-out (Sec. 5.5.4: forces in the goal/object frame)."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxasm import dmp, sim
from jaxasm.sim import spatial


def _quat(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return jnp.asarray(np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis]))


def test_wrench_round_trip_and_rotation():
    q = _quat([0, 0, 1], np.pi / 2)  # frame turned 90 deg about z
    wrench = jnp.array([1.0, 0.0, 0.0, 0.0, 0.0, 2.0])
    local = sim.wrench_in_frame(wrench, q)
    np.testing.assert_allclose(local, [0, -1, 0, 0, 0, 2], atol=1e-6)
    np.testing.assert_allclose(sim.wrench_to_world(local, q), wrench, atol=1e-6)


def test_pose_in_frame():
    frame_q = _quat([1, 0, 0], 0.3)
    q = _quat([0, 1, 0], 0.7)
    pos, rel_q = sim.pose_in_frame(
        jnp.array([1.0, 2.0, 3.0]), q, jnp.array([1.0, 1.0, 1.0]), frame_q
    )
    back = spatial.rotate(frame_q, pos) + jnp.array([1.0, 1.0, 1.0])
    np.testing.assert_allclose(back, [1, 2, 3], atol=1e-6)
    np.testing.assert_allclose(spatial.quat_mul(frame_q, rel_q), q, atol=1e-6)


@pytest.mark.parametrize("angle", [0.1, 1.0, 3.0])
def test_orientation_error_is_the_short_rotation_vector(angle):
    q_des = _quat([0, 0, 1], angle)
    q = _quat([0, 0, 1], 0.0)
    err = np.asarray(spatial.orientation_error(q_des, q))
    np.testing.assert_allclose(err[:2], 0, atol=1e-7)
    assert err[2] > 0 and abs(err[2] - 2 * np.sin(angle / 2)) < 1e-6
    # -q is the same orientation: the error does not flip.
    np.testing.assert_allclose(spatial.orientation_error(-q_des, q), err, atol=1e-6)


def test_mat_to_quat_inverts_quat_to_mat():
    for axis, angle in (([1, 2, 3], 0.4), ([0, 1, 0], 3.1), ([1, 0, 0], -2.0)):
        q = _quat(axis, angle)
        q = jnp.where(q[0] < 0, -q, q)
        np.testing.assert_allclose(spatial.mat_to_quat(spatial.quat_to_mat(q)), q, atol=1e-6)


def test_rollout_config_validates():
    with pytest.raises(ValueError, match="3-D DMP"):
        sim.RolloutConfig(dmp=dmp.DMPConfig(7), n_steps=10)
    with pytest.raises(ValueError, match="space"):
        sim.RolloutConfig(dmp=dmp.DMPConfig(3), n_steps=10, space="task")
    with pytest.raises(ValueError, match="positive"):
        sim.RolloutConfig(dmp=dmp.DMPConfig(7), n_steps=0, space="joint")
