"""The analytic marginal-likelihood gradient and the GEMM-based inverse it relies on."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxasm.gp import (
    GPHyperparameters,
    cho_inverse,
    cholesky_with_jitter,
    kernel_matrix,
    log_marginal_likelihood,
    neg_log_marginal_likelihood,
)
from jaxasm.gp.linalg import lower_gram, tri_inverse

LOG_PARAMS = np.log(np.array([0.8, 0.02, 0.7, 1.1, 1.6]))


def _reference_nll(log_params, x, y, jitter):
    """-log p(y) by plain autodiff through jnp.linalg.cholesky (no custom gradient)."""
    sf2, sn2, ls = jnp.exp(log_params[0]), jnp.exp(log_params[1]), jnp.exp(log_params[2:])
    d = (x[:, None, :] - x[None, :, :]) / ls[None, None, :]
    k = sf2 * jnp.exp(-0.5 * jnp.sum(d * d, axis=-1))
    # the jitter is a constant of the factorisation, not a function of sigma_f^2
    ky = k + (sn2 + jax.lax.stop_gradient(jitter * sf2)) * jnp.eye(x.shape[0], dtype=x.dtype)
    chol = jnp.linalg.cholesky(ky)
    z = jax.scipy.linalg.solve_triangular(chol, y, lower=True)
    return 0.5 * z @ z + jnp.sum(jnp.log(jnp.diagonal(chol))) + 0.5 * y.shape[0] * np.log(2 * np.pi)


def test_gradient_matches_finite_differences_and_autodiff(data):
    with jax.enable_x64(True):
        x, y, _ = data
        x, y = jnp.asarray(x), jnp.asarray(y[:, 0])
        jitter = jnp.asarray(1e-10)
        theta = jnp.asarray(LOG_PARAMS)
        value, grad = jax.jit(jax.value_and_grad(neg_log_marginal_likelihood))(theta, x, y, jitter)
        ref_value, ref_grad = jax.jit(jax.value_and_grad(_reference_nll))(theta, x, y, jitter)
        np.testing.assert_allclose(value, ref_value, rtol=1e-12)
        np.testing.assert_allclose(grad, ref_grad, rtol=1e-8, atol=1e-9)
        h = 1e-5
        steps = h * jnp.eye(theta.shape[0])
        nll = jax.jit(jax.vmap(neg_log_marginal_likelihood, in_axes=(0, None, None, None)))
        thetas = jnp.broadcast_to(theta, steps.shape)
        fd = (nll(thetas + steps, x, y, jitter) - nll(thetas - steps, x, y, jitter)) / (2 * h)
        np.testing.assert_allclose(grad, fd, rtol=1e-6, atol=1e-7)


def test_gradient_matches_sklearn(data):
    kernels = pytest.importorskip("sklearn.gaussian_process.kernels")
    sklearn_gp = pytest.importorskip("sklearn.gaussian_process")
    with jax.enable_x64(True):
        x, y, _ = data
        p = np.exp(LOG_PARAMS)
        kernel = kernels.ConstantKernel(p[0]) * kernels.RBF(p[2:]) + kernels.WhiteKernel(p[1])
        reg = sklearn_gp.GaussianProcessRegressor(kernel, alpha=1e-10 * p[0], optimizer=None)
        reg.fit(x, y[:, 0])
        sk_value, sk_grad = reg.log_marginal_likelihood(kernel.theta, eval_gradient=True)
        # sklearn's theta: log constant, log length scales, log noise level
        hp = GPHyperparameters(jnp.asarray(p[0]), jnp.asarray(p[1]), jnp.asarray(p[2:]))
        value, grad = jax.value_and_grad(
            lambda h: log_marginal_likelihood(x, y[:, 0], h, jitter=1e-10)
        )(hp)
        np.testing.assert_allclose(value, sk_value, rtol=1e-10)
        ours = np.concatenate(
            [
                [grad.signal_variance * p[0]],
                grad.length_scales * p[2:],
                [grad.noise_variance * p[1]],
            ]
        )
        np.testing.assert_allclose(ours, sk_grad, rtol=1e-7, atol=1e-8)


@pytest.mark.parametrize("n", [5, 300])
def test_triangular_inverse_and_gram(n):
    with jax.enable_x64(True):
        rng = np.random.default_rng(n)
        a = rng.normal(size=(n, n))
        k = a @ a.T / n + 0.1 * np.eye(n)
        chol = jnp.linalg.cholesky(jnp.asarray(k))
        tri, gram = jax.jit(lambda c: (tri_inverse(c), lower_gram(tri_inverse(c))))(chol)
        np.testing.assert_allclose(tri, np.linalg.inv(np.asarray(chol)), rtol=1e-9, atol=1e-10)
        assert np.all(np.triu(np.asarray(tri), 1) == 0)
        np.testing.assert_allclose(gram, np.asarray(tri).T @ np.asarray(tri), atol=1e-9)
        inv = jax.jit(jax.vmap(cho_inverse))(jnp.stack([chol, chol]))
        ref = np.linalg.inv(k)
        np.testing.assert_allclose(inv[1], ref, rtol=1e-8, atol=1e-9 * np.abs(ref).max())


def test_cholesky_jitter_grows_until_the_factor_is_finite():
    with jax.enable_x64(True):
        x = np.repeat(np.linspace(0.0, 1.0, 5)[:, None], 4, axis=0)  # 4 copies of each input
        k = kernel_matrix(jnp.asarray(x), jnp.asarray(x), 1.0, jnp.asarray([0.5]))
        factor = jax.jit(cholesky_with_jitter)
        # rank 5 (20 x 20): indefinite after subtracting 1e-9 I; the jitter must exceed 1e-9
        chol, j = factor(k - 1e-9 * jnp.eye(20), 1e-12)
        assert np.all(np.isfinite(np.asarray(chol))) and float(j) > 1e-9
        np.testing.assert_allclose(chol @ chol.T, k - 1e-9 * jnp.eye(20) + j * jnp.eye(20))
        chol, j = factor(k + 1e-3 * jnp.eye(20), 1e-12)
        assert float(j) == 1e-12  # no retry needed
