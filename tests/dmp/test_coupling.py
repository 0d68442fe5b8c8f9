"""Coupling terms: obstacles Eq. (3.13)-(3.19), sensor feedback Eq. (5.4), phase stopping."""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from jaxasm_testing import min_jerk

from jaxasm.dmp import DMPConfig, fit, init_state, rollout, step
from jaxasm.dmp.coupling import obstacle_coupling, phase_stopping_tau, sensor_feedback

vec3 = st.lists(st.floats(-2, 2), min_size=3, max_size=3).map(np.array)


def _reference(x, v, obstacles, obstacle_vel, gamma, beta):
    """Eq. (3.17)/(3.19) in float64 NumPy, with R built as an explicit rotation matrix."""
    out = np.zeros(3)
    for i, o in enumerate(obstacles):
        rel_v = v - (0 if obstacle_vel is None else obstacle_vel[i])
        a = o - x
        axis = np.cross(a, rel_v)
        axis /= np.linalg.norm(axis)
        k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        rot = np.eye(3) + k + k @ k  # Rodrigues, angle pi/2: I + sin K + (1 - cos) K^2
        phi = math.acos(a @ rel_v / (np.linalg.norm(a) * np.linalg.norm(rel_v)))
        d = np.linalg.norm(a)
        out += gamma * rot @ rel_v * phi * math.exp(-beta * phi) * math.exp(-d)
    return out


@settings(max_examples=40, deadline=None)
@given(vec3, vec3, st.lists(vec3, min_size=1, max_size=4), st.booleans())
def test_matches_float64_reference_and_only_turns_the_velocity(x, v, obstacles, moving):
    obstacles = np.array(obstacles)
    if np.linalg.norm(v) < 1e-2 or np.min(np.linalg.norm(obstacles - x, axis=1)) < 1e-2:
        return
    ovel = np.roll(obstacles, 1, axis=1) * 0.3 if moving else None
    rel = v - (0 if ovel is None else ovel)
    cosines = [np.cross(o - x, r) for o, r in zip(obstacles, np.broadcast_to(rel, obstacles.shape))]
    if min(np.linalg.norm(c) for c in cosines) < 1e-2:  # reference R undefined when parallel
        return
    with jax.enable_x64(True):
        ours = np.asarray(obstacle_coupling(x, v, obstacles, ovel, gamma=100.0, beta=2.0))
    ref = _reference(x, v, obstacles, ovel, 100.0, 2.0)
    np.testing.assert_allclose(ours, ref, rtol=1e-8, atol=1e-9 * (1 + np.abs(ref).max()))
    if not moving:  # v^T R v = 0: the Lyapunov argument of Sec. 3.8.3
        assert abs(ours @ v) <= 1e-9 * np.linalg.norm(ours) * np.linalg.norm(v) + 1e-12


def test_2d_is_the_3d_term_in_the_plane_and_pushes_away_from_the_obstacle():
    x, v, o = np.array([0.0, 0.0]), np.array([1.0, 0.0]), np.array([[1.0, 0.2]])
    c2 = np.asarray(obstacle_coupling(x, v, o))
    c3 = np.asarray(obstacle_coupling(np.append(x, 0), np.append(v, 0), np.append(o, [[0]], 1)))
    np.testing.assert_allclose(c2, c3[:2], rtol=1e-6)
    assert c2[1] < 0 and abs(c2[0]) < 1e-4 * abs(c2[1])  # obstacle to the left: turn right
    c_mirror = np.asarray(obstacle_coupling(x, v, np.array([[1.0, -0.2]])))
    assert c_mirror[1] == pytest.approx(-c2[1], rel=1e-5)


@pytest.mark.parametrize(
    "x, v",
    [
        ([0.0, 0.0, 0.0], [0.0, 0.0, 0.0]),  # zero velocity
        ([0.0, 0.0, 0.0], [1.0, 1.0, 0.0]),  # heading straight at the obstacle
        ([0.0, 0.0, 0.0], [-1.0, -1.0, 0.0]),  # straight away from it
        ([0.5, 0.5, 0.0], [1.0, 0.0, 0.0]),  # on top of it
    ],
)
def test_degenerate_geometry_is_zero_with_finite_gradients(x, v, x64):
    o = jnp.array([[0.5, 0.5, 0.0]])
    x, v = jnp.asarray(x), jnp.asarray(v)
    c = obstacle_coupling(x, v, o)
    np.testing.assert_array_equal(c, np.zeros(3))
    grads = jax.jacobian(lambda x, v: obstacle_coupling(x, v, o), argnums=(0, 1))(x, v)
    assert all(np.all(np.isfinite(g)) for g in grads)


def test_near_parallel_heading_is_continuous():
    o = jnp.array([[1.0, 0.0, 0.0]])
    x = jnp.zeros(3)
    values = [obstacle_coupling(x, jnp.array([1.0, e, 0.0]), o)[1] for e in (1e-2, 1e-4, 1e-6)]
    assert abs(float(values[2])) < abs(float(values[1])) < abs(float(values[0]))
    assert abs(float(values[2])) < 1e-3


def _demo():
    return min_jerk([0.0, 0.0], [1.0, 1.0], 101)[0], 0.01


def _coupled_rollout(cfg, params, obstacles, n, dt):
    coupling = functools.partial(_static_coupling, obstacles=obstacles)
    return jax.jit(
        lambda p, o: rollout(cfg, p, n, dt, coupling=lambda x, v, s: coupling(x, v, s, obstacles=o))
    )(params, obstacles)


def _static_coupling(x, v, s, obstacles):
    return obstacle_coupling(x, v, obstacles)


def test_static_obstacles_keep_convergence_and_increase_clearance():
    pos, dt = _demo()
    cfg = DMPConfig(2)
    params = fit(cfg, pos, dt)
    obstacles = jnp.array([[0.52, 0.48], [0.3, 0.25], [0.75, 0.8]])
    coupled = _coupled_rollout(cfg, params, obstacles, 3000, 1e-3)
    plain = rollout(cfg, params, 3000, 1e-3)

    def clearance(p):
        return np.linalg.norm(np.asarray(p)[:, None] - np.asarray(obstacles)[None], axis=-1).min()

    assert clearance(coupled.pos) > 2 * clearance(plain.pos)
    np.testing.assert_allclose(coupled.pos[-1], params.goal, atol=2e-3)


def test_gradient_through_a_rollout_with_obstacles_is_finite():
    pos, dt = _demo()
    cfg = DMPConfig(2, n_basis=8)
    params = fit(cfg, pos, dt)
    obstacles = jnp.array([[0.5, 0.5], [0.0, 0.0]])  # one on the straight path, one at the start

    def loss(weights, obstacles):
        traj = rollout(
            cfg,
            params._replace(weights=weights),
            400,
            2.5e-3,
            coupling=lambda x, v, s: obstacle_coupling(x, v, obstacles),
        )
        return jnp.sum(traj.pos[-1] ** 2) + jnp.sum(traj.pos[200])

    gw, go = jax.jit(jax.grad(loss, argnums=(0, 1)))(params.weights, obstacles)
    assert np.all(np.isfinite(gw)) and np.all(np.isfinite(go))
    assert np.abs(np.asarray(go[0])).max() > 0


def test_obstacle_bad_input():
    with pytest.raises(ValueError, match=r"obstacles must have shape \[\*, 2\]"):
        obstacle_coupling(jnp.zeros(2), jnp.ones(2), jnp.zeros((3, 3)))
    with pytest.raises(ValueError, match="pos must have shape"):
        obstacle_coupling(jnp.zeros(4), jnp.ones(4), jnp.zeros((3, 4)))
    with pytest.raises(ValueError, match="gamma must be positive"):
        obstacle_coupling(jnp.zeros(2), jnp.ones(2), jnp.zeros((1, 2)), gamma=-1.0)
    with pytest.raises(ValueError, match="obstacle_vel"):
        obstacle_coupling(jnp.zeros(2), jnp.ones(2), jnp.zeros((2, 2)), jnp.zeros((1, 2)))


def test_sensor_feedback_eq_5_4():
    rng = np.random.default_rng(0)
    f, f_des = rng.normal(size=4), rng.normal(size=4)
    k1, k2, jac = rng.uniform(0.5, 2, 3), rng.uniform(0.5, 2, 4), rng.normal(size=(4, 3))
    ref = np.diag(k1) @ jac.T @ np.diag(k2) @ (f - f_des)
    np.testing.assert_allclose(sensor_feedback(f, f_des, k1, k2, jac), ref, rtol=1e-5)
    np.testing.assert_allclose(
        sensor_feedback(f, f_des, np.diag(k1), np.diag(k2), jac), ref, rtol=1e-5
    )
    np.testing.assert_allclose(sensor_feedback(f, f_des, k2, k2), k2 * k2 * (f - f_des), rtol=1e-5)
    with pytest.raises(ValueError, match="gain_task"):
        sensor_feedback(f, f_des, k1, k2)  # identity Jacobian needs [4] gains
    with pytest.raises(ValueError, match="gain_sensor must be positive"):
        sensor_feedback(f, f_des, k2, -k2)


def test_sensor_feedback_moves_the_plan_away_from_a_contact_force():
    # An object on the +y side pushes back on the robot with F = -5 N y: zeta moves the plan to -y,
    # away from the object (F is the wrench acting on the robot, Eq. 5.8 convention).
    pos, dt = _demo()
    cfg = DMPConfig(2)
    params = fit(cfg, pos, dt)
    force = jnp.array([0.0, -5.0])

    def coupling(x, v, s):
        return sensor_feedback(force, jnp.zeros(2), jnp.ones(2) * 20.0, jnp.ones(2))

    adapted = rollout(cfg, params, 200, dt, coupling=coupling)
    plain = rollout(cfg, params, 200, dt)
    assert float(adapted.pos[100, 1] - plain.pos[100, 1]) < -0.05
    np.testing.assert_allclose(adapted.pos[:, 0], plain.pos[:, 0], atol=1e-6)


def test_phase_stopping_pauses_and_resumes():
    # The robot is held still between steps 60 and 160; the plan waits for it, then converges.
    pos, dt = _demo()
    cfg = DMPConfig(2)
    params = fit(cfg, pos, dt)
    state, held, actual, phases, plans = init_state(cfg, params), None, None, [], []
    jstep = jax.jit(lambda st, tau: step(cfg, params, st, dt, tau=tau))
    for t in range(500):
        if t == 60:
            held = state.pos
        actual = held if 60 <= t < 160 else state.pos
        state = jstep(state, phase_stopping_tau(params.tau, actual, state.pos, 1e5))
        phases.append(float(state.phase))
        plans.append(np.asarray(state.pos))
    plans = np.array(plans)
    free = rollout(cfg, params, 500, dt)
    drift = np.linalg.norm(plans[159] - np.asarray(held))
    free_progress = np.linalg.norm(np.asarray(free.pos[160] - free.pos[60]))
    assert drift < 0.2 * free_progress  # the plan waited near the robot
    assert phases[159] > 3 * float(free.phase[160])  # phase was slowed
    np.testing.assert_allclose(plans[-1], params.goal, atol=5e-3)  # delayed, not prevented


def test_single_obstacle_term_matches_movement_primitives():
    # movement_primitives implements Eq. (3.15) (no distance factor): our term with l -> inf.
    coupling_terms = pytest.importorskip("movement_primitives.dmp._coupling_terms")
    rng = np.random.default_rng(5)
    for _ in range(5):
        x, v, o = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
        ref = coupling_terms.obstacle_avoidance_acceleration_3d(x, v, o, 1000.0, 20 / np.pi)
        with jax.enable_x64(True):
            ours = obstacle_coupling(x, v, o[None], gamma=1000.0, length_scale=1e12)
        np.testing.assert_allclose(ours, ref, rtol=1e-6, atol=1e-9)
