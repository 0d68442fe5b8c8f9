"""Online modulation (Sec. 3.4, 3.5.1): goal switching, filters Eq. (3.8)-(3.11), sequencing."""

import jax.numpy as jnp
import numpy as np
import pytest
from jaxasm_testing import min_jerk

from jaxasm.dmp import DMPConfig, fit, rollout, rollout_sequence


@pytest.fixture
def demo():
    pos, _, _ = min_jerk([0.0, 0.0], [1.0, 0.5], 101)
    return pos, 0.01


@pytest.mark.parametrize("alpha_g", [None, 10.0])
def test_goal_switch_mid_movement_converges_to_new_goal(demo, alpha_g):
    # Fig. 3.5 (right): the goal jumps after onset; the ATS still converges to the new goal.
    pos, dt = demo
    cfg = DMPConfig(2, alpha_g=alpha_g)
    params = fit(cfg, pos, dt)
    n = 300
    new_goal = np.array([0.3, 1.2], np.float32)
    schedule = np.tile(np.asarray(params.goal), (n, 1))
    schedule[30:] = new_goal
    traj = rollout(cfg, params, n, dt, goal_schedule=jnp.asarray(schedule))
    np.testing.assert_allclose(traj.pos[-1], new_goal, atol=5e-3)
    plain = rollout(cfg, params, n, dt)
    np.testing.assert_allclose(traj.pos[:30], plain.pos[:30], atol=1e-6)


def test_goal_filter_removes_the_acceleration_jump(demo):
    pos, dt = demo
    schedule = np.tile(pos[-1], (200, 1)).astype(np.float32)
    schedule[40:] += [0.5, -0.5]
    jumps = {}
    for alpha_g in (None, 20.0):
        cfg = DMPConfig(2, alpha_g=alpha_g)
        traj = rollout(cfg, fit(cfg, pos, dt), 200, dt, goal_schedule=jnp.asarray(schedule))
        jumps[alpha_g] = np.abs(np.diff(np.asarray(traj.acc), axis=0)[39]).max()
    # Without Eq. (3.8) tau vdot jumps by K * 0.5 at once; with it by K * 0.5 * (1 - e^-a dt/tau).
    assert jumps[None] > 50 and jumps[20.0] < 0.25 * jumps[None]


def test_goal_filter_matches_its_closed_form(demo):
    # Eq. (3.8) with constant g0: g(t) = g0 + (g(0) - g0) exp(-alpha_g t / tau).
    pos, dt = demo
    cfg = DMPConfig(2, alpha_g=5.0)
    params = fit(cfg, pos, dt)
    g0 = np.array([2.0, -1.0], np.float32)
    traj, state = rollout(
        cfg, params, 50, dt, goal_schedule=jnp.tile(g0, (50, 1)), return_state=True
    )
    expected = g0 + (np.asarray(params.goal) - g0) * np.exp(-5.0 * 50 * dt / float(params.tau))
    np.testing.assert_allclose(state.goal, expected, rtol=1e-5)


def test_tau_changed_online_slows_the_movement_and_still_converges(demo):
    pos, dt = demo
    cfg = DMPConfig(2)
    params = fit(cfg, pos, dt)
    taus = np.full(400, float(params.tau), np.float32)
    taus[20:] *= 2.0
    slow = rollout(cfg, params, 400, dt, tau_schedule=jnp.asarray(taus))
    fast = rollout(cfg, params, 400, dt)
    np.testing.assert_allclose(slow.pos[:21], fast.pos[:21], atol=1e-6)
    assert float(slow.phase[100]) > float(fast.phase[100])
    np.testing.assert_allclose(slow.pos[-1], params.goal, atol=5e-3)


def test_tau_filter_eq_3_11_keeps_velocity_continuous(demo):
    pos, dt = demo
    taus = np.full(300, 1.0, np.float32)
    taus[50:] = 0.5
    jump = {}
    for alpha_tau in (None, 20.0):
        cfg = DMPConfig(2, alpha_tau=alpha_tau, beta_tau=None if alpha_tau is None else 5.0)
        traj = rollout(cfg, fit(cfg, pos, dt), 300, dt, tau_schedule=jnp.asarray(taus))
        jump[alpha_tau] = np.abs(np.diff(np.asarray(traj.vel), axis=0)[49]).max()
        np.testing.assert_allclose(traj.pos[-1], pos[-1], atol=5e-3)
    assert jump[20.0] < 0.1 * jump[None]


def _corners():
    return [np.array(p, np.float32) for p in ([0, 0], [1, 0], [1, 1], [0, 1], [0, 0])]


def test_sequencing_keeps_velocity_continuous():
    # Fig. 3.6: four straight minimum-jerk segments, each switched before it has converged.
    cfg = DMPConfig(2)
    corners = _corners()
    params = [fit(cfg, min_jerk(a, b, 101)[0], 0.01) for a, b in zip(corners, corners[1:])]
    steps = [80, 80, 80, 200]
    blended = rollout_sequence(cfg, params, steps, 0.01)
    naive = rollout_sequence(cfg, params, steps, 0.01, blend=False)
    switches = np.cumsum(steps)[:-1]
    dv_blend = np.linalg.norm(np.diff(np.asarray(blended.vel), axis=0), axis=1)
    dv_naive = np.linalg.norm(np.diff(np.asarray(naive.vel), axis=0), axis=1)
    typical = np.median(dv_blend)
    for k in switches:  # the step into the switch is an ordinary integration step
        assert dv_blend[k - 1] < 10 * typical + 1e-6
        assert dv_naive[k - 1] > 0.1  # restarting from rest drops the speed at once
    np.testing.assert_allclose(blended.pos[-1], corners[-1], atol=5e-3)
    assert blended.pos.shape == (sum(steps), 2)


def test_init_vel_starts_the_dmp_moving(demo):
    pos, dt = demo
    cfg = DMPConfig(2)
    params = fit(cfg, pos, dt)
    v0 = jnp.array([0.7, -0.3])
    traj = rollout(cfg, params, 100, dt, init_vel=v0)
    np.testing.assert_allclose(traj.vel[0], v0, rtol=1e-6)
