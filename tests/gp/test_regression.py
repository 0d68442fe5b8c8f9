"""Exact GP regression, Eq. (6.1): conditioning, prediction and log marginal likelihood."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gp_testing import numpy_gp

from jaxasm.gp import (
    GPHyperparameters,
    condition,
    kernel_matrix,
    kernel_row,
    log_marginal_likelihood,
    predict,
    predict_mean_point,
    predict_point,
    se_kernel,
)

TOL = {np.dtype("float32"): 2e-3, np.dtype("float64"): 1e-8}
HP1 = GPHyperparameters(0.8, 0.01, np.array([0.7, 1.1, 1.6]))
HP2 = GPHyperparameters(
    np.array([0.8, 1.3]), np.array([0.01, 0.003]), np.array([[0.7, 1.1, 1.6], [1.4, 0.6, 0.9]])
)


def _column_hp(hp, j):
    return GPHyperparameters(*(np.asarray(v)[j] for v in hp))


def test_kernel_matrix_and_row_match_pair_function(x64, data):
    x, _, x_star = data
    sf2, ls = 0.8, jnp.asarray([0.7, 1.1, 1.6])
    a, b = jnp.asarray(x, x64), jnp.asarray(x_star, x64)
    pairs = jax.jit(jax.vmap(jax.vmap(se_kernel, (None, 0, None, None)), (0, None, None, None)))
    ref = np.asarray(pairs(a, b, sf2, ls.astype(x64)), np.float64)
    tol = TOL[x64]
    matrix = jax.jit(kernel_matrix)(a, b, sf2, ls.astype(x64))
    np.testing.assert_allclose(matrix, ref, rtol=tol, atol=tol)
    row = jax.jit(kernel_row)(a, b[0], sf2, ls.astype(x64))
    np.testing.assert_allclose(row, ref[:, 0], rtol=tol, atol=tol)
    assert matrix.dtype == x64


def test_single_output_matches_numpy_reference(x64, data):
    x, y, x_star = data
    model = condition(x, y[:, 0], HP1)
    assert model.chol.dtype == x64 and model.alpha.shape == (40,)
    # the reference gets the same diagonal: sigma_n^2 plus the jitter that was added
    noise = HP1.noise_variance + float(model.jitter)
    lml, mean, var = numpy_gp(x, y[:, 0], HP1.signal_variance, noise, HP1.length_scales, x_star)
    got_mean, got_var = predict(model, x_star)
    tol = TOL[x64]
    np.testing.assert_allclose(got_mean, mean, rtol=tol, atol=tol)
    np.testing.assert_allclose(got_var, var, rtol=tol, atol=tol)
    np.testing.assert_allclose(model.log_marginal_likelihood, lml, rtol=tol)
    np.testing.assert_allclose(log_marginal_likelihood(x, y[:, 0], HP1), lml, rtol=tol)


def test_multi_output_is_one_gp_per_column(x64, data):
    x, y, x_star = data
    model = condition(x, y, HP2)
    assert model.n_outputs == 2 and model.chol.shape == (2, 40, 40)
    mean, var = predict(model, x_star)
    assert mean.shape == var.shape == (15, 2)
    tol = TOL[x64]
    for j in range(2):
        hp = _column_hp(HP2, j)
        noise = hp.noise_variance + float(model.jitter[j])
        lml, m_ref, v_ref = numpy_gp(
            x, y[:, j], hp.signal_variance, noise, hp.length_scales, x_star
        )
        np.testing.assert_allclose(mean[:, j], m_ref, rtol=tol, atol=tol)
        np.testing.assert_allclose(var[:, j], v_ref, rtol=tol, atol=tol)
        np.testing.assert_allclose(model.log_marginal_likelihood[j], lml, rtol=tol)
    lml_fn = log_marginal_likelihood(x, y, HP2)
    np.testing.assert_allclose(lml_fn, model.log_marginal_likelihood, rtol=tol)


def test_point_prediction_is_kernel_row_times_alpha(data):
    """Sec. 6.1.1: with alpha stored, a prediction is one kernel row times a vector."""
    with jax.enable_x64(True):
        x, y, x_star = data
        model = condition(x, y[:, 0], HP1)
        mean, var = predict(model, x_star)
        point = jax.jit(predict_mean_point)
        for i in range(3):
            np.testing.assert_allclose(point(model, x_star[i]), mean[i], rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(predict_point(model, x_star[i])[1], var[i], rtol=1e-10)
        row = kernel_row(model.x_train, jnp.asarray(x_star[0]), 0.8, model.length_scales)
        np.testing.assert_allclose(row @ model.alpha, mean[0], rtol=1e-12)


def test_matches_sklearn_with_fixed_hyperparameters(data):
    sklearn_gp = pytest.importorskip("sklearn.gaussian_process")
    kernels = pytest.importorskip("sklearn.gaussian_process.kernels")
    with jax.enable_x64(True):
        x, y, x_star = data
        model = condition(x, y, HP2)
        mean, var = predict(model, x_star)
        for j in range(2):
            hp = _column_hp(HP2, j)
            kernel = kernels.ConstantKernel(float(hp.signal_variance), "fixed") * kernels.RBF(
                hp.length_scales, "fixed"
            ) + kernels.WhiteKernel(float(hp.noise_variance), "fixed")
            # sklearn's alpha is the absolute diagonal jitter; ours is stored in the model
            reg = sklearn_gp.GaussianProcessRegressor(
                kernel, alpha=float(model.jitter[j]), optimizer=None
            ).fit(x, y[:, j])
            sk_mean, sk_std = reg.predict(x_star, return_std=True)
            np.testing.assert_allclose(mean[:, j], sk_mean, rtol=1e-8, atol=1e-10)
            # sklearn's variance includes the WhiteKernel noise: ours is the latent variance
            np.testing.assert_allclose(var[:, j] + hp.noise_variance, sk_std**2, rtol=1e-8)
            np.testing.assert_allclose(
                model.log_marginal_likelihood[j], reg.log_marginal_likelihood_value_, rtol=1e-10
            )


def test_far_from_the_data_the_correction_vanishes(x64, data):
    """Sec. 6.2.2: the zero-mean GP predicts no correction far from all training inputs."""
    x, y, _ = data
    model = condition(x, y, HP2)
    far = np.full((4, 3), 50.0) * np.array([[1.0], [-1.0], [2.0], [-3.0]])
    mean, var = predict(model, far)
    np.testing.assert_allclose(mean, 0.0, atol=1e-12)
    np.testing.assert_allclose(var, np.broadcast_to(HP2.signal_variance, (4, 2)), rtol=1e-6)
    near, _ = predict(model, x[:4])
    assert np.all(np.abs(np.asarray(near)) > 1e-3)


def test_predict_point_vmaps_over_points_and_models(data):
    """One function per example: vmap over query points and over stacked single-output models."""
    with jax.enable_x64(True):
        x, y, x_star = data
        multi = condition(x, y, HP2)
        ref_m, ref_v = predict(multi, x_star)
        models = [condition(x, y[:, j], _column_hp(HP2, j)) for j in range(2)]
        stacked = jax.tree.map(lambda *a: jnp.stack(a), *models)._replace(x_train=models[0].x_train)
        axes = jax.tree.map(lambda _: 0, stacked)._replace(x_train=None)
        points = jax.vmap(predict_point, in_axes=(None, 0))
        batched = jax.jit(jax.vmap(points, in_axes=(axes, None)))
        m, v = batched(stacked, jnp.asarray(x_star))
        np.testing.assert_allclose(m.T, ref_m, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(v.T, ref_v, rtol=1e-9, atol=1e-12)
