"""Movement recognition by weight correlation (Sec. 3.7, Fig. 3.9)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxasm.dmp.config import DMPParams


def _flat(params_or_weights) -> jax.Array:
    w = params_or_weights.weights if isinstance(params_or_weights, DMPParams) else params_or_weights
    w = jnp.asarray(w)
    return w.reshape(*w.shape[:-2], -1)


def weight_correlation(params_a, params_b) -> jax.Array:
    """theta_a^T theta_b / (|theta_a| |theta_b|) of all weights concatenated over dims (Sec. 3.7).

    Args:
        params_a, params_b: ``DMPParams`` (or weight arrays [n_dims, n_basis]) of equal shape.

    Returns:
        [] uncentred cosine similarity in [-1, 1]; 0 when either weight vector is zero.
    """
    a, b = _flat(params_a), _flat(params_b)
    if a.shape != b.shape:
        raise ValueError(f"weights of params_a {a.shape} and params_b {b.shape} differ in shape")
    return _cosine(a, b)


def _cosine(a, b):
    norm = jnp.linalg.norm(a, axis=-1) * jnp.linalg.norm(b, axis=-1)
    dot = (a * b).sum(-1)
    safe = jnp.where(norm > 0, norm, 1.0)
    return jnp.where(norm > 0, dot / safe, 0.0)


def similarity_matrix(params_a, params_b=None) -> jax.Array:
    """Weight correlations between every pair of two batches of DMPs (Fig. 3.9).

    Args:
        params_a: batched ``DMPParams`` (weights [N, n_dims, n_basis]) or weights.
        params_b: optional second batch [M, ...]; defaults to ``params_a``.

    Returns:
        [N, M] matrix of ``weight_correlation`` values.
    """
    a = _flat(params_a)
    b = a if params_b is None else _flat(params_b)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1]:
        raise ValueError(
            f"similarity_matrix needs batches of equal weight size, got {a.shape} and {b.shape}"
        )
    return _cosine(a[:, None, :], b[None, :, :])
