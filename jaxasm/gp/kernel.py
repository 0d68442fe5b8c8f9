"""Squared-exponential ARD covariance of Sec. 6.1.1, for one pair of inputs and batched.

    k(x, x') = sigma_f^2 exp(-1/2 (x - x')^T W (x - x')),   W = diag(l^-2)

The pair function :func:`se_kernel` is the definition; :func:`kernel_row` and
:func:`kernel_matrix` are the batched forms a fit or a prediction uses. ``kernel_matrix`` expands
|a - b|^2 = |a|^2 + |b|^2 - 2 a.b (a matrix product, O(n^2 d) without an [n, n, d] temporary) on
inputs centred on their common mean and scaled by the length scales, which keeps the cancellation
small; it agrees with ``jax.vmap(jax.vmap(se_kernel))`` to rounding.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def se_kernel(x1: jax.Array, x2: jax.Array, signal_variance, length_scales: jax.Array) -> jax.Array:
    """k(x1, x2) of Sec. 6.1.1 for one pair of inputs.

    Args:
        x1, x2: [d] inputs (joint angles theta_i, theta_j).
        signal_variance: [] sigma_f^2 (sigma_signal^2 in the thesis).
        length_scales: [d] l, so that W = diag(l^-2).

    Returns:
        [] covariance.
    """
    delta = (x1 - x2) / length_scales
    return signal_variance * jnp.exp(-0.5 * jnp.sum(delta * delta))


def scaled_sq_dist(a: jax.Array, b: jax.Array, length_scales: jax.Array) -> jax.Array:
    """sum_d ((a_id - b_jd) / l_d)^2 for all pairs: a [n, d], b [p, d] -> [n, p] (>= 0).

    Both sets are shifted by the mean of ``a`` before scaling (translation does not change the
    distances and the expansion loses less to cancellation).
    """
    shift = jnp.mean(a, axis=0, keepdims=True)
    inv = 1.0 / length_scales[None, :]
    a_s = (a - shift) * inv
    b_s = (b - shift) * inv
    a2 = jnp.sum(a_s * a_s, axis=-1)
    b2 = jnp.sum(b_s * b_s, axis=-1)
    d2 = a2[:, None] + b2[None, :] - 2.0 * (a_s @ b_s.T)
    return jnp.maximum(d2, 0.0)


def kernel_matrix(a: jax.Array, b: jax.Array, signal_variance, length_scales: jax.Array):
    """K(a, b) [n, p] of the SE-ARD kernel for inputs a [n, d] and b [p, d]."""
    return signal_variance * jnp.exp(-0.5 * scaled_sq_dist(a, b, length_scales))


def kernel_row(x_train: jax.Array, x: jax.Array, signal_variance, length_scales: jax.Array):
    """k(theta, x) [n]: the covariances of one query x [d] with the n training inputs [n, d].

    The row of Eq. (6.1); with alpha = (K + sigma_n^2 I)^-1 y stored, the prediction is
    ``kernel_row(...) @ alpha``. Computed from differences (exact at x == x_train[i]).
    """
    delta = (x_train - x[None, :]) / length_scales[None, :]
    return signal_variance * jnp.exp(-0.5 * jnp.sum(delta * delta, axis=-1))
