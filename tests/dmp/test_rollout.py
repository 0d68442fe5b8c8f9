"""Integration: properties of Sec. 3.4 and an independent float64 integration of Eq. (3.1)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from jaxasm_testing import min_jerk
from scipy.integrate import solve_ivp

from jaxasm.dmp import (
    DMPConfig,
    DMPParams,
    basis_centers_widths,
    fit,
    init_state,
    rollout,
    rollout_batch,
    step,
)

CFG = DMPConfig(2, n_basis=10)
HYP = settings(max_examples=25, deadline=None)
weights_st = st.lists(st.floats(-300, 300), min_size=20, max_size=20).map(
    lambda w: np.array(w, np.float32).reshape(2, 10)
)
point_st = st.lists(st.floats(-2, 2), min_size=2, max_size=2).map(lambda p: np.array(p, np.float32))
tau_st = st.floats(0.3, 2.0)


def _params(w, start, goal, tau):
    return DMPParams(jnp.asarray(w), jnp.asarray(start), jnp.asarray(goal), jnp.asarray(tau))


@HYP
@given(weights_st, point_st, point_st, tau_st)
def test_converges_to_goal_once_phase_has_decayed(w, start, goal, tau):
    dt = 0.005
    traj = rollout(CFG, _params(w, start, goal, tau), int(3 * tau / dt), dt)
    assert np.abs(np.asarray(traj.pos[-1]) - goal).max() < 1e-2 * (1 + np.abs(goal - start).max())
    assert np.abs(np.asarray(traj.vel[-1])).max() < 0.1


@HYP
@given(weights_st, point_st, point_st, st.lists(st.floats(-3, 3), min_size=2, max_size=2))
def test_translation_invariance(w, start, goal, offset):
    offset = np.array(offset, np.float32)
    for formulation in ("ats", "bts"):
        cfg = DMPConfig(2, n_basis=10, formulation=formulation)
        a = rollout(cfg, _params(w, start, goal, 1.0), 150, 0.01)
        b = rollout(cfg, _params(w, start + offset, goal + offset, 1.0), 150, 0.01)
        scale = 1 + np.abs(np.asarray(a.pos)).max() + np.abs(offset).max()
        np.testing.assert_allclose(b.pos, np.asarray(a.pos) + offset, atol=1e-5 * scale)
        np.testing.assert_allclose(b.vel, a.vel, atol=1e-4 * (1 + np.abs(np.asarray(a.vel)).max()))


@HYP
@given(weights_st, point_st, point_st)
def test_doubling_tau_doubles_duration_on_the_same_path(w, start, goal):
    dt = 0.001
    a = rollout(CFG, _params(w, start, goal, 0.5), 500, dt)
    b = rollout(CFG, _params(w, start, goal, 1.0), 1000, dt)
    amp = 1 + np.abs(np.asarray(a.pos) - start).max()
    np.testing.assert_allclose(b.pos[::2], a.pos, atol=2e-2 * amp)  # O(dt / tau) apart
    np.testing.assert_allclose(b.phase[::2], a.phase, rtol=1e-4)
    np.testing.assert_allclose(
        2 * np.asarray(b.vel[::2]), a.vel, atol=4e-2 * (1 + np.abs(np.asarray(a.vel)).max())
    )


def _bts_reference(cfg, w, start, goal, tau, t_eval):
    """Eq. (3.1) + (3.2) as one float64 ODE, integrated by an adaptive Runge-Kutta solver."""
    c, h = basis_centers_widths(cfg)

    def rhs(_, z):
        s, x, v = z[0], z[1:3], z[3:5]
        psi = np.exp(-h * (s - c) ** 2)
        f = (w @ psi) * s / psi.sum()
        vdot = (cfg.K * (goal - x) - cfg.damping * v + (goal - start) * f) / tau
        return np.concatenate([[-cfg.alpha * s / tau], v / tau, vdot])

    z0 = np.concatenate([[1.0], start, [0.0, 0.0]])
    sol = solve_ivp(rhs, (0, t_eval[-1]), z0, t_eval=t_eval, rtol=1e-10, atol=1e-12)
    return sol.y[1:3].T


def test_bts_matches_independent_float64_integration_and_converges_in_dt():
    cfg = DMPConfig(2, n_basis=10, formulation="bts")
    rng = np.random.default_rng(3)
    w, start, goal, tau = (
        rng.normal(size=(2, 10)) * 100,
        np.array([0.2, -0.1]),
        np.array([1.0, 0.7]),
        1.2,
    )
    errors = []
    with jax.enable_x64(True):
        for dt in (4e-3, 2e-3, 1e-3):
            n = int(round(1.5 * tau / dt)) + 1
            ref = _bts_reference(cfg, w, start, goal, tau, np.arange(n) * dt)
            ours = rollout(cfg, _params(w, start, goal, tau), n, dt)
            errors.append(np.abs(np.asarray(ours.pos) - ref).max() / np.ptp(ref, axis=0).max())
    assert errors[-1] < 1e-2  # relative to the movement's extent, at dt = 1e-3
    # Semi-implicit Euler is first order: halving dt halves the error.
    assert 1.6 < errors[0] / errors[1] < 2.4 and 1.6 < errors[1] / errors[2] < 2.4


def test_outputs_are_time_derivatives_of_position():
    pos, _, _ = min_jerk([0.0, 0.0], [1.0, -1.0], 101)
    params = fit(CFG, pos, 0.01)
    dt = 1e-3
    traj = rollout(CFG, params, 1001, dt)
    np.testing.assert_allclose(traj.pos[0], params.start)
    np.testing.assert_allclose(np.diff(traj.pos, axis=0) / dt, traj.vel[1:], atol=1e-3)
    np.testing.assert_allclose(np.diff(traj.vel, axis=0) / dt, traj.acc[:-1], atol=2e-2)


def test_step_loop_equals_rollout_and_rollout_vmaps():
    rng = np.random.default_rng(0)
    params = _params(rng.normal(size=(2, 10)) * 50, [0.0, 1.0], [1.0, 0.0], 0.8)
    traj = rollout(CFG, params, 50, 0.01)
    state = init_state(CFG, params)
    jstep = jax.jit(lambda s: step(CFG, params, s, 0.01))
    scale = np.abs(np.asarray(traj.pos)).max()
    for t in range(50):  # float32 rounding differs between the fused scan and single steps
        np.testing.assert_allclose(state.pos, traj.pos[t], rtol=0, atol=4e-6 * scale)
        state = jstep(state)
    batch = jax.tree.map(lambda *x: jnp.stack(x), params, params._replace(goal=params.goal * 2))
    trajs = jax.jit(jax.vmap(lambda p: rollout(CFG, p, 50, 0.01)))(batch)
    np.testing.assert_allclose(trajs.pos[0], traj.pos, rtol=1e-6, atol=1e-6)
    assert trajs.pos.shape == (2, 50, 2)


@pytest.mark.parametrize("formulation", ["ats", "bts"])
def test_rollout_batch_equals_vmapped_rollout(formulation):
    cfg = DMPConfig(3, n_basis=8, formulation=formulation)
    rng = np.random.default_rng(1)
    params = DMPParams(
        jnp.asarray(rng.normal(size=(5, 3, 8)) * 80, jnp.float32),
        jnp.asarray(rng.normal(size=(5, 3)), jnp.float32),
        jnp.asarray(rng.normal(size=(5, 3)), jnp.float32),
        jnp.asarray(0.7, jnp.float32),
    )
    fast = rollout_batch(cfg, params, 120, 0.01)
    ref = jax.vmap(lambda p: rollout(cfg, p._replace(tau=params.tau), 120, 0.01))(
        params._replace(tau=jnp.zeros(5))
    )

    def close(a, b):  # float32 rounding of differently fused programs, relative to the range
        np.testing.assert_allclose(a, b, rtol=0, atol=2e-6 * np.abs(np.asarray(b)).max())

    for a, b in zip(fast, ref):
        close(a, b)
    close(rollout_batch(cfg, params, 120, 0.01, positions_only=True), ref.pos)
    close(rollout_batch(cfg, params._replace(tau=jnp.full(5, 0.7)), 120, 0.01).pos, ref.pos)


def test_compiles_once_per_config():
    from jaxasm.dmp.rollout import _rollout

    rng = np.random.default_rng(0)
    cfg = DMPConfig(2, n_basis=7)
    before = _rollout._cache_size()
    for i in range(3):
        p = _params(rng.normal(size=(2, 7)), rng.normal(size=2), rng.normal(size=2), 0.5 + i)
        rollout(cfg, p, 30, 0.01 * (i + 1))
    assert _rollout._cache_size() == before + 1


def test_float64_under_x64(x64):
    params = fit(CFG, min_jerk([0.0, 0.0], [1.0, 1.0], 50)[0], 0.02)
    traj = rollout(CFG, params, 50, 0.02)
    assert params.weights.dtype == x64 and traj.pos.dtype == x64 and traj.phase.dtype == x64
