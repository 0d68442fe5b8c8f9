"""Canonical system Eq. (3.2), Gaussian basis Eq. (3.4) and forcing term Eq. (3.3)/(4.1)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxasm.dmp.config import DMPConfig


def phase_at(config: DMPConfig, t: jax.Array, tau: jax.Array) -> jax.Array:
    """Closed-form solution s(t) = exp(-alpha t / tau) of tau s' = -alpha s, s(0) = 1, Eq. (3.2).

    Args:
        config: static DMP settings (alpha = -ln s_min).
        t: [...] times in seconds.
        tau: [] or broadcastable temporal scaling in seconds.

    Returns:
        [...] phase values, s(tau) = s_min.
    """
    return jnp.exp(-config.alpha * t / tau)


def basis_centers_widths(config: DMPConfig) -> tuple[np.ndarray, np.ndarray]:
    """Centres c_i and bandwidths h_i of the basis functions of Eq. (3.4).

    Centres are spaced evenly in time over [0, tau], i.e. c_i = s_min^(i / (n - 1)) in phase;
    widths come from the spacing to the next centre, h_i = width_scale / (c_{i+1} - c_i)^2, the last
    one repeating its neighbour's. A single basis function sits at s = 1 and spans [s_min, 1].

    Returns:
        ([n_basis], [n_basis]) float64 NumPy arrays (static: they depend on the config only).
    """
    n = config.n_basis
    if n == 1:
        return np.ones(1), np.array([config.width_scale / (1.0 - config.s_min) ** 2])
    centers = config.s_min ** (np.arange(n) / (n - 1))
    widths = np.empty(n)
    widths[:-1] = config.width_scale / np.diff(centers) ** 2
    widths[-1] = widths[-2]
    return centers, widths


def basis_activations(config: DMPConfig, s: jax.Array) -> jax.Array:
    """psi_i(s) = exp(-h_i (s - c_i)^2), Eq. (3.4).

    Args:
        config: static DMP settings.
        s: [...] phase values.

    Returns:
        [..., n_basis] activations.
    """
    centers, widths = basis_centers_widths(config)
    s = jnp.asarray(s)
    lead = (1,) * s.ndim
    centers = jnp.asarray(centers, s.dtype).reshape(*lead, -1)
    widths = jnp.asarray(widths, s.dtype).reshape(*lead, -1)
    return jnp.exp(-widths * (s[..., None] - centers) ** 2)


def forcing_basis(config: DMPConfig, s: jax.Array) -> jax.Array:
    """Basis vector g(s) = psi(s) s / sum_i psi_i(s) of Eq. (4.1), so that f(s) = g(s)^T theta.

    Args:
        config: static DMP settings.
        s: [...] phase values.

    Returns:
        [..., n_basis] basis vectors.
    """
    s = jnp.asarray(s)
    psi = basis_activations(config, s)
    # The centres cover [s_min, 1], so sum(psi) stays far from zero for any s in [0, 1]; the tiny
    # floor only guards phases far outside that range (never reached by Eq. 3.2).
    norm = jnp.maximum(psi.sum(-1, keepdims=True), jnp.finfo(psi.dtype).tiny)
    return psi * s[..., None] / norm


def forcing_term(config: DMPConfig, weights: jax.Array, s: jax.Array) -> jax.Array:
    """f(s) = sum_i psi_i(s) theta_i s / sum_i psi_i(s) per dimension, Eq. (3.3).

    Args:
        config: static DMP settings.
        weights: [n_dims, n_basis] weights theta.
        s: [] phase.

    Returns:
        [n_dims] forcing values.
    """
    return weights @ forcing_basis(config, s)
