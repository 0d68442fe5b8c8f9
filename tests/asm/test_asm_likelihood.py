"""Eq. (5.11) NLL, skill/time-step matching and the max-margin NLL threshold (Sec. 5.5.2)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jaxasm_testing import RTOL

from jaxasm.asm import (
    fit_statistics,
    learn_threshold,
    most_likely,
    negative_log_likelihood,
    trace_nll,
    window_nll,
)


def random_stats(rng, n_steps=30, n_signals=6, dtype=np.float32, scale=1.0):
    traces = rng.uniform(-3, 3, (n_steps, n_signals)) * scale + rng.standard_normal(
        (25, n_steps, n_signals)
    ) * rng.uniform(0.2, 1.5, n_signals)
    return fit_statistics(traces.astype(dtype), np.zeros(25, dtype), 1.0)


def closed_form_nll(x, mean, std):
    """-log of the product of Gaussian densities, written out in float64 Python."""
    density = 1.0
    for xi, mi, si in zip(x, mean, std):
        density *= math.exp(-((xi - mi) ** 2) / (2 * si * si)) / (si * math.sqrt(2 * math.pi))
    return -math.log(density)


def test_nll_matches_closed_form(x64, maybe_jit):
    rng = np.random.default_rng(0)
    stats = random_stats(rng, dtype=x64)
    nll = maybe_jit(negative_log_likelihood)
    for t in (0, 13, 29):
        x = (np.asarray(stats.mean[t]) + rng.standard_normal(6) * 1.5).astype(x64)
        expected = closed_form_nll(
            x.astype(float), np.asarray(stats.mean[t], float), np.asarray(stats.std[t], float)
        )
        value = nll(stats, x, t)
        assert value.dtype == x64
        np.testing.assert_allclose(value, expected, rtol=RTOL[x64])
    # At the mean, only the normalisation remains: sum log sigma + S/2 log 2 pi.
    at_mean = negative_log_likelihood(stats, stats.mean[4], 4)
    expected = np.log(np.asarray(stats.std[4], float)).sum() + 3 * math.log(2 * math.pi)
    np.testing.assert_allclose(at_mean, expected, rtol=RTOL[x64])


def test_trace_and_window_nll_sum_the_per_sample_values(x64):
    rng = np.random.default_rng(1)
    stats = random_stats(rng, n_steps=12, dtype=x64)
    trace = (np.asarray(stats.mean) + rng.standard_normal((12, 6))).astype(x64)
    per_step = [float(negative_log_likelihood(stats, trace[t], t)) for t in range(12)]
    np.testing.assert_allclose(trace_nll(stats, trace), per_step, rtol=RTOL[x64])
    window = trace[3:7]
    table = window_nll(stats, window)
    assert table.shape == (9,)
    for end in range(3, 12):
        expected = sum(
            float(negative_log_likelihood(stats, window[i], end - 3 + i)) for i in range(4)
        )
        np.testing.assert_allclose(table[end - 3], expected, rtol=RTOL[x64])


def test_most_likely_skill_and_step():
    rng = np.random.default_rng(2)
    skills_list = [random_stats(rng, scale=2.0) for _ in range(3)]
    skills = jax.tree.map(lambda *x: jnp.stack(x), *skills_list)
    window = np.asarray(skills_list[1].mean[10:18]) + 0.05 * rng.standard_normal((8, 6))
    match = jax.jit(most_likely)(skills, window)
    assert (int(match.skill), int(match.step)) == (1, 17)
    # Brute force over every (skill, end step).
    best = min(
        (float(window_nll(s, window)[e]), k, e + 7)
        for k, s in enumerate(skills_list)
        for e in range(30 - 7)
    )
    np.testing.assert_allclose(match.nll, best[0], rtol=1e-5)
    assert (int(match.skill), int(match.step)) == best[1:]
    # Excluding skill 1 (not a valid successor) picks the best of the others.
    masked = most_likely(skills, window, valid=np.array([True, False, True]))
    others = min(
        (float(window_nll(s, window)[e]), k, e + 7)
        for k, s in enumerate(skills_list)
        if k != 1
        for e in range(30 - 7)
    )
    assert (int(masked.skill), int(masked.step)) == others[1:]


def test_threshold_on_separable_data_is_the_midpoint_of_the_gap():
    rng = np.random.default_rng(3)
    success = rng.uniform(10, 20, 40)
    failure = rng.uniform(25, 60, 11)
    expected = 0.5 * (success.max() + failure.min())
    assert learn_threshold(success, failure) == pytest.approx(expected)
    # A soft margin with a large penalty converges to the hard margin.
    assert learn_threshold(success, failure, C=1e6) == pytest.approx(expected, rel=1e-6)


def _objective(w, b, z, y, C):
    return 0.5 * w * w + C * np.maximum(0.0, 1.0 - y * (w * z + b)).sum()


def test_soft_margin_threshold_on_non_separable_data():
    rng = np.random.default_rng(4)
    success = rng.normal(10.0, 2.0, 60)
    failure = rng.normal(16.0, 2.0, 25)
    with pytest.raises(ValueError, match="not separable"):
        learn_threshold(success, failure)
    C = 0.5
    threshold = learn_threshold(success, failure, C=C)
    assert 10.0 < threshold < 16.0
    # Optimality of the learned (w, b) in standardised units, against a dense grid.
    x = np.concatenate([success, failure])
    y = np.concatenate([-np.ones(60), np.ones(25)])
    center, scale = np.median(x), x.std()
    z = (x - center) / scale
    ws, bs = np.meshgrid(np.linspace(0, 6, 601), np.linspace(-6, 6, 1201))
    grid = 0.5 * ws**2 + C * np.maximum(
        0.0, 1.0 - y[:, None, None] * (ws[None] * z[:, None, None] + bs[None])
    ).sum(0)
    i = np.unravel_index(np.argmin(grid), grid.shape)
    w_grid, b_grid = ws[i], bs[i]
    # The learned threshold is -b/w of the optimum: its objective (with w re-optimised for that
    # threshold) is no worse than the grid's best.
    h = (threshold - center) / scale
    best_for_h = min(_objective(w, -w * h, z, y, C) for w in np.linspace(0, 6, 6001))
    assert best_for_h <= grid.min() + 1e-6
    np.testing.assert_allclose(h, -b_grid / w_grid, atol=0.02)


def test_soft_margin_threshold_matches_sklearn():
    svm = pytest.importorskip("sklearn.svm")
    rng = np.random.default_rng(5)
    success = rng.normal(0.0, 1.0, 80)
    failure = rng.normal(2.5, 1.0, 30)
    C = 2.0
    x = np.concatenate([success, failure])
    y = np.concatenate([-np.ones(80), np.ones(30)])
    center, scale = np.median(x), x.std()
    model = svm.SVC(kernel="linear", C=C, tol=1e-8).fit(((x - center) / scale)[:, None], y)
    expected = center - scale * model.intercept_[0] / model.coef_[0, 0]
    assert learn_threshold(success, failure, C=C) == pytest.approx(expected, abs=2e-3 * scale)
