"""Quaternion DMPs of Sec. 5.3.2: error Eq. (5.1)/(5.2), system Eq. (5.3), pose DMPs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads
from jaxasm_testing import quat_matrix_np

from jaxasm.dmp import (
    DMPConfig,
    approach_orientation,
    fit_pose,
    fit_quaternion,
    goal_error,
    orientation_error,
    quat_exp,
    quat_log,
    quat_multiply,
    quat_to_matrix,
    rollout,
    rollout_pose,
    rollout_quaternion,
    rotation_angle,
    rotation_vector,
)

CFG = DMPConfig(3, n_basis=25)


def _np_quat(axis_angle):
    """Unit quaternion of a rotation vector, float64 NumPy (independent of our exp map)."""
    angle = np.linalg.norm(axis_angle)
    if angle == 0:
        return np.array([1.0, 0, 0, 0])
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis_angle / angle])


def _demo(n=201):
    """A 2.4 rad rotation about a tilted axis with a wobble; signs flipped halfway ."""
    t = np.linspace(0, 1, n)
    s = 10 * t**3 - 15 * t**4 + 6 * t**5
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    rotvec = 2.4 * s[:, None] * axis + 0.3 * np.sin(np.pi * t)[:, None] * np.array([1, 0, 0])
    quats = np.array([_np_quat(r) for r in rotvec])
    quats[n // 2 :] *= -1
    return quats, 1.0 / (n - 1)


def test_multiply_matches_rotation_matrix_composition():
    rng = np.random.default_rng(0)
    a, b = _np_quat(rng.normal(size=3)), _np_quat(rng.normal(size=3))
    ab = np.asarray(quat_multiply(jnp.asarray(a), jnp.asarray(b)))
    np.testing.assert_allclose(quat_matrix_np(ab), quat_matrix_np(a) @ quat_matrix_np(b), atol=1e-6)
    np.testing.assert_allclose(quat_to_matrix(jnp.asarray(a)), quat_matrix_np(a), atol=1e-6)
    batch = np.stack([a, b, ab])[None]  # [1, 3, 4]: leading axes are batch axes
    mats = np.asarray(quat_to_matrix(jnp.asarray(batch)))
    assert mats.shape == (1, 3, 3, 3)
    for i, q in enumerate(batch[0]):
        np.testing.assert_allclose(mats[0, i], quat_matrix_np(q), atol=1e-6)


def test_orientation_error_eq_5_1_and_its_world_frame_form():
    rng = np.random.default_rng(1)
    for _ in range(5):
        q1, q2 = _np_quat(rng.normal(size=3)), _np_quat(rng.normal(size=3))
        eta1, v1, eta2, v2 = q1[0], q1[1:], q2[0], q2[1:]
        ref = eta1 * v2 - eta2 * v1 - np.cross(v1, v2)  # Eq. (5.1), q^x u = q x u (Eq. 5.2)
        np.testing.assert_allclose(
            orientation_error(jnp.asarray(q1), jnp.asarray(q2)), ref, atol=1e-6
        )
        # World-frame goal error = R(q) (-e_o(g, q)) when g (x) conj(q) has w >= 0.
        g, q = q1, q2
        world = np.asarray(goal_error(jnp.asarray(g), jnp.asarray(q)))
        rel = quat_multiply(jnp.asarray(g), jnp.asarray(q * [1, -1, -1, -1]))
        sign = np.sign(float(rel[0]))
        np.testing.assert_allclose(world, sign * quat_matrix_np(q) @ (-ref), atol=1e-6)


@pytest.mark.parametrize(
    "q",
    [
        [1.0, 0.0, 0.0, 0.0],  # identity
        [-1.0, 0.0, 0.0, 0.0],  # identity, other sign
        [0.0, 1.0, 0.0, 0.0],  # rotation of pi
        [0.0, 0.6, 0.0, 0.8],  # rotation of pi about a tilted axis
        [1.0000001, 0.0, 0.0, 0.0],  # float32 rounding above 1
        [0.9999999, 1e-4, 0.0, 0.0],
    ],
)
def test_log_map_is_finite_with_finite_gradients(q):
    q = jnp.asarray(q, jnp.float32)
    identity = jnp.array([1.0, 0.0, 0.0, 0.0])
    r = quat_log(q)
    assert np.all(np.isfinite(r)) and float(jnp.linalg.norm(r)) <= np.pi / 2 + 1e-6
    assert np.all(np.isfinite(jax.jacobian(quat_log)(q)))
    assert np.all(np.isfinite(jax.jacobian(lambda a: goal_error(identity, a))(q)))
    with jax.enable_x64(True):
        q64 = jnp.asarray(q, jnp.float64)
        q64 = q64 / jnp.linalg.norm(q64)
        check_grads(quat_exp, (quat_log(q64),), order=1, modes=["rev"], atol=1e-5, rtol=1e-5)
        if abs(float(q64[0])) > 1e-3:  # at w = 0 (a rotation of pi) the short way flips
            check_grads(quat_log, (q64,), order=1, modes=["rev"], atol=1e-4, rtol=1e-4)
            check_grads(
                lambda a: goal_error(identity, a),
                (q64,),
                order=1,
                modes=["rev"],
                atol=1e-5,
                rtol=1e-5,
            )


def test_exp_and_log_are_inverse_and_match_numpy():
    rng = np.random.default_rng(2)
    for rotvec in rng.normal(size=(6, 3)):
        rotvec = rotvec / np.linalg.norm(rotvec) * rng.uniform(0, 3.0)
        q = np.asarray(quat_exp(jnp.asarray(rotvec / 2)))
        ref = _np_quat(rotvec)
        np.testing.assert_allclose(q, ref, atol=1e-6)
        np.testing.assert_allclose(2 * np.asarray(quat_log(jnp.asarray(q))), rotvec, atol=1e-5)


def test_fit_reproduces_the_demonstration_across_the_hemisphere():
    quats, dt = _demo()
    params = fit_quaternion(CFG, quats, dt)
    traj = rollout_quaternion(CFG, params, len(quats), dt)
    err = np.asarray(rotation_angle(traj.quat, jnp.asarray(quats)))
    assert np.sqrt(np.mean(err**2)) < 0.03  # rad, for a 2.4 rad rotation
    # Same demonstration with consistent signs gives the same DMP: no flip at the crossing.
    consistent = quats * np.where(np.arange(len(quats)) >= len(quats) // 2, -1, 1)[:, None]
    np.testing.assert_allclose(
        fit_quaternion(CFG, consistent, dt).weights, params.weights, rtol=1e-4, atol=1e-3
    )


@pytest.mark.parametrize("dt", [1e-2, 2e-3])
def test_unit_norm_convergence_and_omega_consistency_over_long_rollouts(dt):
    quats, _ = _demo()
    params = fit_quaternion(CFG, quats, 1.0 / 200)
    n = int(20.0 / dt)
    traj = rollout_quaternion(CFG, params, n, dt)
    norms = np.linalg.norm(np.asarray(traj.quat, np.float64), axis=1)
    # Issue 18: at float32 rounding at every step (it random-walked to 8.8e-5 over 2e5 steps;
    # 7.6e-7 after these 2000 without the per-step rescaling).
    assert np.abs(norms - 1).max() < 2 * np.finfo(np.float32).eps
    assert float(rotation_angle(traj.quat[-1], params.goal)) < 1e-3
    # The integrated quaternion agrees with the emitted angular velocity (world frame).
    finite_diff = np.asarray(rotation_vector(traj.quat[:-1], traj.quat[1:])) / dt
    np.testing.assert_allclose(
        finite_diff[:400], traj.omega[1:401], atol=2e-3 * (1 + np.abs(np.asarray(traj.omega)).max())
    )


def test_new_goal_and_goal_change_mid_movement_converge():
    quats, dt = _demo()
    params = fit_quaternion(CFG, quats, dt)
    new_goal = quat_multiply(quat_exp(jnp.array([0.0, 0.0, 0.8])), params.goal)
    traj = rollout_quaternion(CFG, params._replace(goal=new_goal), 800, dt)
    assert float(rotation_angle(traj.quat[-1], new_goal)) < 5e-3
    schedule = jnp.tile(params.goal, (800, 1)).at[60:].set(new_goal)
    for alpha_g in (None, 8.0):
        cfg = DMPConfig(3, n_basis=25, alpha_g=alpha_g)
        switched = rollout_quaternion(cfg, params, 800, dt, goal_schedule=schedule)
        assert float(rotation_angle(switched.quat[-1], new_goal)) < 5e-3


def test_antipodal_quaternions_give_the_same_rotations():
    quats, dt = _demo()
    params = fit_quaternion(CFG, quats, dt)
    flipped = params._replace(start=-params.start, goal=-params.goal)
    a = rollout_quaternion(CFG, params, 300, dt)
    b = rollout_quaternion(CFG, flipped, 300, dt)
    assert float(jnp.max(rotation_angle(a.quat, b.quat))) < 1e-3
    np.testing.assert_allclose(a.omega, b.omega, atol=1e-4)


def test_stable_far_from_identity():
    # Start and goal 170 degrees apart, zero forcing: converges without a flip or blow-up.
    start = jnp.asarray(_np_quat(np.array([0.0, 0.0, 0.0])))
    goal = jnp.asarray(_np_quat(np.array([0.0, 170.0 / 180 * np.pi, 0.0])))
    params = fit_quaternion(CFG, np.stack([start, start, start]), 0.5)._replace(goal=goal)
    traj = rollout_quaternion(CFG, params._replace(weights=jnp.zeros((3, 25))), 2000, 0.002)
    angles = np.asarray(rotation_angle(traj.quat, goal))
    assert angles[-1] < 1e-3 and np.all(np.diff(angles) < 1e-4)


def _turn(angle, n=201):
    """Minimum-jerk rotation by ``angle`` about a tilted axis, float64 quaternions [n, 4]."""
    t = np.linspace(0, 1, n)
    s = 10 * t**3 - 15 * t**4 + 6 * t**5
    axis = np.array([0.2, 0.3, 0.9]) / np.linalg.norm([0.2, 0.3, 0.9])
    return np.array([_np_quat(angle * si * axis) for si in s]), 1.0 / (n - 1)


def test_turns_of_more_than_half_a_revolution_are_refused_not_reversed():
    """Issue 18, defect 5: a 1.1 pi turn came back the other way round (3.1 rad off)."""
    quats, dt = _turn(1.1 * np.pi)
    with pytest.raises(ValueError, match="198.0 degrees to turn.*less than 180 degrees"):
        fit_quaternion(CFG, quats, dt)
    # Traced, nothing can be raised: NaN weights, never a DMP that turns the wrong way.
    traced = jax.jit(lambda q: fit_quaternion(CFG, q, dt))(jnp.asarray(quats, jnp.float32))
    assert np.all(np.isnan(np.asarray(traced.weights)))
    # Just under half a turn is reproduced (the two halves of the 1.1 pi turn, e.g.).
    quats, dt = _turn(0.95 * np.pi)
    params = fit_quaternion(CFG, quats, dt)
    err = np.asarray(rotation_angle(rollout_quaternion(CFG, params, len(quats), dt).quat, quats))
    assert err.max() < 0.05


def test_integer_quaternions_are_promoted():
    quats = np.tile([1, 0, 0, 0], (5, 1)).astype(np.int32)
    params = fit_quaternion(CFG, quats, 0.02)
    assert params.weights.dtype == jnp.result_type(float) and float(params.tau) == pytest.approx(
        0.08
    )
    assert np.all(np.isfinite(np.asarray(params.weights)))


def test_quaternion_bad_input():
    quats, dt = _demo(20)
    with pytest.raises(ValueError, match="unit quaternions"):
        fit_quaternion(CFG, quats * 1.1, dt)
    with pytest.raises(ValueError, match="NaN"):
        fit_quaternion(CFG, np.where(np.arange(20)[:, None] == 3, np.nan, quats), dt)
    with pytest.raises(ValueError, match=r"quats must have shape \[\*, 4\]"):
        fit_quaternion(CFG, quats[:, :3], dt)
    with pytest.raises(ValueError, match="n_dims=3"):
        fit_quaternion(DMPConfig(4), quats, dt)
    params = fit_quaternion(CFG, quats, dt)
    with pytest.raises(ValueError, match="params.goal must hold unit"):
        rollout_quaternion(CFG, params._replace(goal=jnp.zeros(4)), 10, dt)


def test_pose_dmp_and_approach_orientation():
    quats, dt = _demo()
    t = np.linspace(0, 1, len(quats))[:, None]
    positions = np.array([0.4, 0.0, 0.3]) + np.array([0.0, 0.3, -0.2]) * (
        10 * t**3 - 15 * t**4 + 6 * t**5
    )
    params = fit_pose(CFG, positions, quats, dt)
    pos_traj, rot_traj = rollout_pose(CFG, params, len(quats), dt)
    np.testing.assert_allclose(pos_traj.pos, rollout(CFG, params.position, len(quats), dt).pos)
    np.testing.assert_allclose(pos_traj.phase, rot_traj.phase, rtol=1e-6)
    # The approach direction (+y, -z) becomes the x axis of the goal orientation.
    q = approach_orientation(pos_traj.vel[: len(quats) // 2], 20)
    x_axis = np.asarray(quat_to_matrix(q))[:, 0]
    mean = np.asarray(pos_traj.vel[len(quats) // 2 - 20 : len(quats) // 2]).mean(0)
    np.testing.assert_allclose(x_axis, mean / np.linalg.norm(mean), atol=1e-5)
    assert np.asarray(quat_to_matrix(q))[2, 2] > 0  # z axis kept toward up
