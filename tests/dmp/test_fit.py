"""Learning from demonstration (Sec. 3.2): targets Eq. (3.6)/(3.7), LWR and ridge fits."""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jaxasm_testing import RTOL, min_jerk

from jaxasm.dmp import (
    DMPConfig,
    basis_centers_widths,
    fit,
    forcing_target,
    rollout,
)


def _numpy_ats_target(cfg, pos, dt, s, tau):
    """ATS f_target (corrected Eq. 3.7) with central-difference derivatives, float64 NumPy."""
    vel = np.gradient(pos, dt, axis=0)
    acc = np.gradient(vel, dt, axis=0)
    return (
        (tau**2 * acc + cfg.damping * tau * vel) / cfg.K
        - (pos[-1] - pos)
        + (pos[-1] - pos[0]) * s[:, None]
    )


def _numpy_phase(cfg, n, dt):
    tau = (n - 1) * dt
    return np.exp(-cfg.alpha * np.arange(n) * dt / tau), tau


@pytest.mark.parametrize("formulation", ["ats", "bts"])
def test_forcing_target_matches_corrected_eq_3_6_3_7(formulation, x64):
    cfg = DMPConfig(2, formulation=formulation)
    pos, vel, acc = min_jerk([0.1, -0.2], [1.0, 0.4], 50, duration=2.0)
    s, tau = np.linspace(1, 1e-3, 50), 2.0
    x0, g = pos[0], pos[-1]
    k, d = cfg.K, cfg.damping
    if formulation == "ats":  # (tau^2 yddot + D tau ydot)/K - (g - y) + (g - x0) s
        ref = (tau**2 * acc + d * tau * vel) / k - (g - pos) + (g - x0) * s[:, None]
    else:  # (tau^2 yddot + D tau ydot - K (g - y)) / (g - x0)
        ref = (tau**2 * acc + d * tau * vel - k * (g - pos)) / (g - x0)
    out = forcing_target(cfg, *(jnp.asarray(a) for a in (pos, vel, acc, s, x0, g)), tau)
    np.testing.assert_allclose(out, ref, rtol=RTOL[x64] * 10, atol=RTOL[x64] * 10)


def test_lwr_weights_match_numpy_reference(demo_2d, x64):
    pos, dt = demo_2d
    cfg = DMPConfig(2, n_basis=15)
    n = len(pos)
    s, tau = _numpy_phase(cfg, n, dt)
    target = _numpy_ats_target(cfg, pos, dt, s, tau)
    c, h = basis_centers_widths(cfg)
    ref = np.empty((2, 15))
    for i in range(15):  # weighted least squares of f ~ theta_i s under weights psi_i(s)
        w = np.exp(-h[i] * (s - c[i]) ** 2)
        ref[:, i] = (w * s) @ target / ((w * s * s).sum() + cfg.regularization)
    params = fit(cfg, pos, dt)
    scale = np.abs(ref).max()
    np.testing.assert_allclose(params.weights, ref, rtol=0, atol=scale * RTOL[x64] * 20)
    assert params.tau == pytest.approx(1.0)
    np.testing.assert_allclose(params.start, pos[0], rtol=1e-6)
    np.testing.assert_allclose(params.goal, pos[-1], rtol=1e-6)


def test_ridge_weights_match_numpy_least_squares(demo_2d):
    with jax.enable_x64(True):
        pos, dt = demo_2d
        cfg = DMPConfig(2, n_basis=12, regularization=1e-8)
        s, tau = _numpy_phase(cfg, len(pos), dt)
        c, h = basis_centers_widths(cfg)
        psi = np.exp(-h[None] * (s[:, None] - c[None]) ** 2)
        g = psi * s[:, None] / psi.sum(1, keepdims=True)
        target = _numpy_ats_target(cfg, pos, dt, s, tau)
        ref = np.linalg.solve(g.T @ g + 1e-8 * np.eye(12), g.T @ target).T
        out = fit(cfg, pos, dt, method="ridge").weights
        np.testing.assert_allclose(out, ref, rtol=1e-6, atol=1e-6 * np.abs(ref).max())


@pytest.mark.parametrize("method", ["lwr", "ridge"])
def test_minimum_jerk_demo_is_reproduced(method, x64):
    # Fig. 3.2: fit, then integrate with the demo's own start, goal and tau.
    pos, _, _ = min_jerk([0.0, 0.3], [1.0, -0.2], 201)
    dt = 1.0 / 200
    cfg = DMPConfig(2, n_basis=25)
    params = fit(cfg, pos, dt, method=method)
    traj = rollout(cfg, params, 201, dt)
    rmse = float(np.sqrt(np.mean((np.asarray(traj.pos) - pos) ** 2)))
    # Amplitude 1 m: LWR's independent local models leave ~0.4 %, the global fit ~0.1 %.
    assert rmse < {"lwr": 6e-3, "ridge": 2e-3}[method]
    assert traj.pos.dtype == x64


def test_ridge_reproduces_better_than_lwr(demo_2d):
    pos, dt = demo_2d
    cfg = DMPConfig(2, n_basis=12)
    err = {}
    for method in ("lwr", "ridge"):
        traj = rollout(cfg, fit(cfg, pos, dt, method=method), len(pos), dt)
        err[method] = float(np.sqrt(np.mean((np.asarray(traj.pos) - pos) ** 2)))
    assert err["ridge"] < err["lwr"]


def test_given_derivatives_are_used():
    pos, vel, acc = min_jerk([0.0], [1.0], 101)
    cfg = DMPConfig(1, n_basis=10)
    numeric = fit(cfg, pos, 0.01).weights
    exact = fit(cfg, pos, 0.01, velocities=vel, accelerations=acc).weights
    zero_acc = fit(cfg, pos, 0.01, velocities=vel, accelerations=0 * acc).weights
    np.testing.assert_allclose(numeric, exact, rtol=0.05, atol=0.05 * np.abs(exact).max())
    assert np.abs(np.asarray(zero_acc) - np.asarray(exact)).max() > 0.1 * np.abs(exact).max()


@pytest.mark.parametrize("n_basis", [15, 40, 200])
@pytest.mark.parametrize("method", ["lwr", "ridge"])
def test_fit_stays_finite_with_more_basis_than_samples(n_basis, method, x64):
    pos, _, _ = min_jerk([0.0, 1.0], [1.0, 0.0], 20)
    cfg = DMPConfig(2, n_basis=n_basis)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        params = fit(cfg, pos, 0.05, method=method)
    assert np.all(np.isfinite(params.weights))
    traj = rollout(cfg, params, 60, 0.05)
    assert np.all(np.isfinite(traj.pos))
    assert any("n_basis" in str(w.message) for w in caught) == (n_basis > 10)


def test_fit_vmaps_over_demonstrations():
    demos = np.stack([min_jerk([0.0], [g], 51)[0] for g in (0.5, 1.0, 2.0)])
    cfg = DMPConfig(1, n_basis=10)
    batched = jax.vmap(lambda y: fit(cfg, y, 0.02))(jnp.asarray(demos))
    single = fit(cfg, demos[1], 0.02)
    np.testing.assert_allclose(batched.weights[1], single.weights, rtol=1e-5)
    assert batched.weights.shape == (3, 1, 10)


def test_bts_goal_equal_start_warns_and_stays_put_while_ats_moves():
    # Sec. 3.6: with g == x0 the BTS forcing term (g - x0) f vanishes; ATS reproduces the loop.
    n, dt = 101, 0.01
    t = np.linspace(0, 1, n)
    pos = np.stack([np.sin(np.pi * t) ** 2 * 0.5, t], axis=1)  # dim 0 returns to its start
    with pytest.warns(UserWarning, match="goal == start"):
        bts = fit(DMPConfig(2, formulation="bts"), pos, dt)
    traj_bts = rollout(DMPConfig(2, formulation="bts"), bts, n, dt)
    assert np.abs(np.asarray(traj_bts.pos[:, 0])).max() < 1e-6
    ats_cfg = DMPConfig(2, formulation="ats")
    traj_ats = rollout(ats_cfg, fit(ats_cfg, pos, dt), n, dt)
    assert np.asarray(traj_ats.pos[:, 0]).max() > 0.4
