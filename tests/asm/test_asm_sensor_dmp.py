"""Sensor DMPs (Sec. 5.4.2-5.4.3): fit/rollout, the acquisition of Fig. 5.12, the switch rule."""

from types import SimpleNamespace

import jax
import numpy as np
import pytest

from jaxasm.asm import (
    fit_sensor_dmp,
    gather_statistics,
    init_sensor_state,
    predict_sensors,
    predict_sequence,
    sensor_step,
    switch_sensor_dmp,
    update_sensor_dmp,
)
from jaxasm.dmp import DMPConfig, sensor_feedback

CFG = DMPConfig(3, n_basis=25)


def smooth_signals(n, shift=0.0):
    """Three smooth sensor-like signals [n, 3] over one second that start and end at rest."""
    t = np.linspace(0.0, 1.0, n)
    return np.stack(
        [
            2 * np.sin(np.pi * t) ** 2 - 0.5 * np.sin(2 * np.pi * t) ** 2 + shift,
            3 * (10 * t**3 - 15 * t**4 + 6 * t**5) + 1 - shift,
            np.exp(-(((t - 0.5) / 0.15) ** 2)) + 0.5 * shift,
        ],
        axis=1,
    ).astype(np.float32)


def relative_error(pred, target):
    return np.max(np.abs(np.asarray(pred) - target) / np.ptp(target, axis=0))


def test_fit_and_predict_reproduce_a_smooth_signal():
    errors = []
    for n in (101, 201):
        dt = 1.0 / (n - 1)
        signals = smooth_signals(n)
        params = fit_sensor_dmp(CFG, signals, dt)
        np.testing.assert_allclose(params.tau, 1.0, rtol=1e-6)
        np.testing.assert_allclose(params.start, signals[0])
        np.testing.assert_allclose(params.goal, signals[-1])
        pred = predict_sensors(CFG, params, n, dt)
        assert pred.shape == (n, 3)
        np.testing.assert_allclose(pred[0], signals[0])
        errors.append(relative_error(pred, signals))
    # Semi-implicit Euler is O(dt): halving dt about halves the reproduction error.
    assert errors[1] < 0.02
    assert errors[1] < 0.6 * errors[0]


def test_three_step_acquisition():
    rng = np.random.default_rng(0)
    n, dt = 201, 0.005
    demo = smooth_signals(n)
    # Step 1: encode the demonstration's signals.
    params = fit_sensor_dmp(CFG, demo, dt)
    # Step 2: executions under varied conditions differ systematically from the demonstration
    # (a shifted offset), plus trial-to-trial variation.
    shifts = rng.uniform(0.3, 0.7, 16)
    clean = np.stack([smooth_signals(n, s) for s in shifts])
    traces = clean + 0.005 * rng.standard_normal(clean.shape).astype(np.float32)
    stats = gather_statistics(traces)
    ref = traces.astype(np.float64)
    np.testing.assert_allclose(stats.mean, ref.mean(0), atol=1e-5)
    np.testing.assert_allclose(stats.std, ref.std(0), rtol=1e-3, atol=1e-6)  # population std
    # With costs it is the weighted statistics of Table 5.1.
    costs = rng.uniform(0, 2, 16).astype(np.float32)
    weighted = gather_statistics(traces, costs, 1.5)
    w = np.where(costs < 1.5, (1.5 - costs) / 1.5, 0.0)
    np.testing.assert_allclose(weighted.mean, np.tensordot(w, ref, 1) / w.sum(), atol=1e-5)
    # Step 3: the updated sensor DMP predicts the executions' mean (here compared with the mean
    # of their noise-free parts), not the demonstration.
    updated = update_sensor_dmp(CFG, params, stats)
    np.testing.assert_allclose(updated.tau, params.tau, rtol=1e-6)
    np.testing.assert_allclose(updated.start, stats.mean[0])
    np.testing.assert_allclose(updated.goal, stats.mean[-1])
    mean = clean.mean(0)
    err_updated = relative_error(predict_sensors(CFG, updated, n, dt), mean)
    err_original = relative_error(predict_sensors(CFG, params, n, dt), mean)
    assert err_updated < 0.03
    assert err_original > 5 * err_updated


def feedback(force, predicted):
    """zeta of Eq. (5.4) per step, K1 = diag(2, 1, 0.5), K2 = diag(1, 3, 2), J = I."""
    k1, k2 = np.array([2.0, 1.0, 0.5], np.float32), np.array([1.0, 3.0, 2.0], np.float32)
    return np.asarray(_batched_feedback(force, predicted, k1, k2))


_batched_feedback = jax.jit(jax.vmap(sensor_feedback, in_axes=(0, 0, None, None)))


# Sizes shared by the switching tests so that fit and rollout compile once per length.
N, DT, K_SWITCH = 101, 0.01, 60  # switch after 60 of skill A's 100 steps, before it converged


@pytest.fixture(scope="module")
def skills():
    """Sensor DMPs of two skills; B starts far from A's path."""
    a = fit_sensor_dmp(CFG, smooth_signals(N), DT)
    b = fit_sensor_dmp(CFG, smooth_signals(N, 1.5)[::-1].copy(), DT)
    return a, b


def test_feedback_term_is_continuous_at_a_switch(skills):
    a, b = skills
    dt, k, total = DT, K_SWITCH, N
    force = smooth_signals(total, 0.2) + 0.1  # a smooth measured signal, continuous in time
    a_alone = np.asarray(predict_sensors(CFG, a, total, dt))
    cont = np.asarray(predict_sequence(CFG, [a, b], [k, total - k], dt, continuous=True))
    restart = np.asarray(predict_sequence(CFG, [a, b], [k, total - k], dt, continuous=False))
    assert cont.shape == restart.shape == (total, 3)
    np.testing.assert_array_equal(cont[:k], a_alone[:k])
    # Just after the switch the prediction (and zeta) is the one A itself would have produced.
    np.testing.assert_allclose(cont[k], a_alone[k], rtol=1e-6, atol=1e-6)
    zeta_c, zeta_r = feedback(force, cont), feedback(force, restart)
    zeta_a = feedback(force, a_alone)
    np.testing.assert_allclose(zeta_c[k], zeta_a[k], rtol=1e-6, atol=1e-6)
    step_c = np.abs(np.diff(zeta_c, axis=0)).max(1)  # step_c[i]: change from row i to i + 1
    others = np.delete(step_c, k - 1).max()
    assert step_c[k - 1] <= 1.5 * others
    # Restarting from B's stored start jumps by K1 K2 (x0_B - F_des) at the switch.
    np.testing.assert_allclose(restart[k], b.start)
    expected = zeta_a[k] + np.array([2.0, 3.0, 1.0]) * (a_alone[k] - np.asarray(b.start))
    np.testing.assert_allclose(zeta_r[k], expected, rtol=1e-5, atol=1e-5)
    assert np.abs(zeta_r[k] - zeta_r[k - 1]).max() > 5 * others


def test_online_switch_matches_sequence_and_carries_the_rate(skills):
    a, b = skills
    dt, k = DT, K_SWITCH
    step = jax.jit(sensor_step, static_argnums=0)
    state, rows = init_sensor_state(CFG, a), []
    for i in range(N):
        if i == k:
            b_switched, state = switch_sensor_dmp(CFG, b, state)
        rows.append(np.asarray(state.pos))
        state = step(CFG, a if i < k else b_switched, state, dt)
    expected = predict_sequence(CFG, [a, b], [k, N - k], dt)
    np.testing.assert_allclose(np.stack(rows), expected, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(b_switched.start, rows[k])
    # carry_rate: the prediction's rate of change xdot = v / tau carries over exactly; without
    # it the prediction restarts from rest at the current value.
    prev = state_at(a, k, dt)
    _, s_carry = switch_sensor_dmp(CFG, b, prev)
    _, s_rest = switch_sensor_dmp(CFG, b, prev, carry_rate=False)
    rate = np.asarray(prev.vel / prev.tau)
    assert np.abs(rate).max() > 0.1  # A is still moving at the switch
    np.testing.assert_allclose(s_carry.vel / s_carry.tau, rate, rtol=1e-6)
    np.testing.assert_array_equal(s_rest.vel, 0.0)
    np.testing.assert_array_equal(s_rest.pos, prev.pos)


def state_at(params, k, dt):
    from jaxasm.dmp import rollout

    return rollout(CFG, params, k, dt, return_state=True)[1]


def test_bad_input(skills):
    a, _ = skills
    with pytest.raises(ValueError, match="signals"):
        fit_sensor_dmp(CFG, np.zeros((20, 2)), 0.01)
    with pytest.raises(ValueError, match="no successful trial"):
        gather_statistics(np.zeros((2, 5, 3)), np.array([2.0, 3.0]), 1.0)
    with pytest.raises(ValueError, match="costs"):
        gather_statistics(np.zeros((2, 5, 3)), np.zeros(3), 1.0)
    with pytest.raises(ValueError, match="stats.mean"):
        update_sensor_dmp(CFG, a, SimpleNamespace(mean=np.zeros((10, 2))))
    with pytest.raises(ValueError, match="state.pos"):
        switch_sensor_dmp(CFG, a, init_sensor_state(CFG, a)._replace(pos=np.zeros(2)))
    with pytest.raises(ValueError, match="same length"):
        predict_sequence(CFG, [a, a], [10], 0.01)
    with pytest.raises(ValueError, match="n_steps"):
        predict_sequence(CFG, [a], [0], 0.01)
    with pytest.raises(ValueError, match="config"):
        predict_sensors("cfg", a, 10, 0.01)
