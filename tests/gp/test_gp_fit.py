"""Hyperparameters by maximising the log marginal likelihood (Sec. 6.1.1), all outputs at once."""

import jax
import numpy as np
import pytest

from jaxasm.gp import condition, fit, log_marginal_likelihood, optimize_hyperparameters, predict


@pytest.fixture(scope="module")
def fitted(data):
    """The default fit (float64, data-derived start plus two random restarts) of both outputs."""
    with jax.enable_x64(True):
        x, y, _ = data
        hp, info = optimize_hyperparameters(x, y, key=jax.random.key(3), n_restarts=2)
        return hp, info, condition(x, y, hp)


def _sklearn_optimum(x, y, n_restarts):
    sklearn_gp = pytest.importorskip("sklearn.gaussian_process")
    kernels = pytest.importorskip("sklearn.gaussian_process.kernels")
    kernel = kernels.ConstantKernel(1.0) * kernels.RBF(np.ones(x.shape[1])) + kernels.WhiteKernel(
        0.1
    )
    reg = sklearn_gp.GaussianProcessRegressor(
        kernel, n_restarts_optimizer=n_restarts, random_state=0
    ).fit(x, y)
    return reg.log_marginal_likelihood_value_


def test_fitted_likelihood_at_least_sklearn_optimum(data, fitted):
    x, y, _ = data
    _, _, model = fitted
    for j in range(y.shape[1]):
        sk = _sklearn_optimum(x, y[:, j], n_restarts=1)
        assert float(model.log_marginal_likelihood[j]) >= sk - 1e-4 * max(1.0, abs(sk)), j


def test_fit_is_a_local_maximum(data, fitted):
    with jax.enable_x64(True):
        x, y, _ = data
        hp, info, model = fitted
        assert np.all(np.asarray(info.converged))
        grad = jax.grad(lambda h: log_marginal_likelihood(x, y, h).sum())(hp)
        # stationary in log space: d lml / d log(p) = p * d lml / d p
        assert np.max(np.abs(np.asarray(grad.length_scales * hp.length_scales))) < 1e-2
        assert np.max(np.abs(np.asarray(grad.noise_variance * hp.noise_variance))) < 1e-2
        # the kept start is the best after screening, and the fit improved on it
        starts = np.asarray(info.start_log_marginal_likelihoods)
        np.testing.assert_array_equal(info.best_start, np.argmax(starts, axis=1))
        assert np.all(np.asarray(model.log_marginal_likelihood) >= starts.max(axis=1) - 1e-9)


def test_fit_equals_condition_on_its_hyperparameters_and_is_deterministic(data, fitted):
    with jax.enable_x64(True):
        x, y, x_star = data
        hp, _, model = fitted
        again = fit(x, y, key=jax.random.key(3), n_restarts=2)
        np.testing.assert_array_equal(again.log_marginal_likelihood, model.log_marginal_likelihood)
        for a, b in zip(again.hyperparameters, hp):
            np.testing.assert_array_equal(a, b)
        mean, var = predict(again, x_star)
        assert mean.shape == var.shape == (15, 2) and mean.dtype == np.float64
        assert np.all(np.asarray(var) >= 0)


def test_outputs_fitted_together_equal_separate_fits(data):
    """One vmapped program for all outputs gives each output's own single-output fit."""
    with jax.enable_x64(True):
        x, y, _ = data
        hp_all, _ = optimize_hyperparameters(x, y, n_restarts=0)
        for j in range(y.shape[1]):
            hp_j, info_j = optimize_hyperparameters(x, y[:, j], n_restarts=0)
            assert np.ndim(info_j.n_iter) == 0
            np.testing.assert_allclose(hp_all.length_scales[j], hp_j.length_scales, rtol=1e-8)
            np.testing.assert_allclose(hp_all.noise_variance[j], hp_j.noise_variance, rtol=1e-8)


def test_fit_far_from_training_data_predicts_zero_correction(data, fitted):
    """Sec. 6.2.2: worst case far from the data is the forward model alone (zero correction)."""
    with jax.enable_x64(True):
        x, _, _ = data
        _, _, model = fitted
        far = x[:5] + 1e3
        mean, var = predict(model, far)
        np.testing.assert_allclose(mean, 0.0, atol=1e-12)
        np.testing.assert_allclose(var, np.broadcast_to(model.signal_variance, (5, 2)), rtol=1e-9)


def test_fit_in_float32(data):
    x, y, _ = data
    with jax.enable_x64(False):
        model = fit(x, y[:, 0], n_restarts=0)
        assert model.chol.dtype == np.float32
        assert np.all(np.isfinite(np.asarray(model.chol)))
    with jax.enable_x64(True):
        ref = fit(x, y[:, 0], n_restarts=0)  # compiled already by the test above
    np.testing.assert_allclose(
        model.log_marginal_likelihood, ref.log_marginal_likelihood, rtol=1e-3
    )
