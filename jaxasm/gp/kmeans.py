"""k-means in joint space to pick the training configurations from a logged pool (Sec. 6.1.2).

The thesis clusters 1786 logged arm postures with k = 150 and trains on the cluster
representatives. :func:`kmeans` is k-means++ seeding followed by ``n_iter`` Lloyd iterations;
a cluster that loses all its points is re-seeded at the point farthest from its centre, so every
returned cluster is non-empty (when the pool holds at least k distinct points).
:func:`select_configurations` returns, for each cluster, the index of its member nearest to the
centre: actual logged configurations (distinct by construction), which the robot can reach.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxasm._validate import check_finite, check_int


def _sq_dist(x: jax.Array, centres: jax.Array) -> jax.Array:
    """[N, k] squared distances (from differences: exact, no cancellation)."""
    diff = x[:, None, :] - centres[None, :, :]
    return jnp.sum(diff * diff, axis=-1)


def _plusplus(key, x: jax.Array, k: int) -> jax.Array:
    """k-means++ seeding: [k, d] centres, each drawn with probability ~ D(x)^2."""
    n = x.shape[0]
    first_key, key = jax.random.split(key)
    first = jax.random.randint(first_key, (), 0, n)
    centres = jnp.zeros((k, x.shape[1]), x.dtype).at[0].set(x[first])
    d2 = jnp.sum((x - x[first][None, :]) ** 2, axis=-1)

    def body(i, carry):
        centres, d2 = carry
        total = jnp.sum(d2)
        # all remaining points coincide with a centre: fall back to uniform sampling
        logits = jnp.where(total > 0, jnp.log(jnp.maximum(d2, 0.0)), jnp.zeros_like(d2))
        idx = jax.random.categorical(jax.random.fold_in(key, i), logits)
        centres = centres.at[i].set(x[idx])
        d2 = jnp.minimum(d2, jnp.sum((x - x[idx][None, :]) ** 2, axis=-1))
        return centres, d2

    centres, _ = jax.lax.fori_loop(1, k, body, (centres, d2))
    return centres


def _lloyd(x: jax.Array, centres: jax.Array) -> jax.Array:
    """One Lloyd step: assign, average, re-seed empty clusters at the farthest points."""
    k = centres.shape[0]
    d2 = _sq_dist(x, centres)
    assign = jnp.argmin(d2, axis=1)
    onehot = jax.nn.one_hot(assign, k, dtype=x.dtype)  # [N, k]
    counts = jnp.sum(onehot, axis=0)
    sums = onehot.T @ x
    means = sums / jnp.maximum(counts, 1.0)[:, None]
    empty = counts == 0
    # the j-th empty cluster takes the j-th farthest point from its own centre
    own = jnp.take_along_axis(d2, assign[:, None], axis=1)[:, 0]
    far = jnp.argsort(-own)
    rank = jnp.clip(jnp.cumsum(empty) - 1, 0, x.shape[0] - 1)
    return jnp.where(empty[:, None], x[far[rank]], means)


@functools.partial(jax.jit, static_argnames=("k", "n_iter"))
def _kmeans(key, x, k, n_iter):
    centres = _plusplus(key, x, k)
    centres = jax.lax.fori_loop(0, n_iter, lambda _, c: _lloyd(x, c), centres)
    assignment = jnp.argmin(_sq_dist(x, centres), axis=1)
    return centres, assignment


def _check_pool(x, k) -> None:
    if np.ndim(x) != 2:
        raise ValueError(f"X must have shape [N, d], got {list(np.shape(x))}")
    check_finite("X", x)
    check_int("k", k)
    if k > np.shape(x)[0]:
        raise ValueError(f"k = {k} clusters need at least k points, X has {np.shape(x)[0]}")


def kmeans(key, x, k: int, n_iter: int = 50) -> tuple[jax.Array, jax.Array]:
    """k-means clustering of configurations (Sec. 6.1.2; k = 150 in the thesis).

    Args:
        key: PRNG key for the k-means++ seeding.
        x: [N, d] logged configurations (e.g. joint angles), N >= k.
        k: number of clusters (static).
        n_iter: Lloyd iterations (static).

    Returns:
        (centres [k, d], assignment [N] int: the nearest centre of each point).
    """
    _check_pool(x, k)
    check_int("n_iter", n_iter, minimum=0)
    return _kmeans(key, jnp.asarray(x, jnp.result_type(float)), k, n_iter)


@jax.jit
def _select(x, centres):
    d2 = _sq_dist(x, centres)
    assignment = jnp.argmin(d2, axis=1)
    k = centres.shape[0]
    # distance to the centre for members of that cluster, +inf for the others
    member = assignment[:, None] == jnp.arange(k)[None, :]
    masked = jnp.where(member, d2, jnp.inf)
    nearest_member = jnp.argmin(masked, axis=0)
    empty = ~jnp.any(member, axis=0)
    return jnp.where(empty, jnp.argmin(d2, axis=0), nearest_member)


def select_configurations(key, x, k: int, n_iter: int = 50) -> jax.Array:
    """Indices [k] of k logged configurations that represent the pool (Sec. 6.1.2).

    Runs :func:`kmeans` and returns, per cluster, the member nearest to its centre, so the
    indices are distinct. (Only if a cluster were empty, which the re-seeding prevents for a
    pool of at least k distinct points, would its entry be the overall nearest point.)

    Args:
        key: PRNG key for the seeding.
        x: [N, d] pool of configurations, N >= k.
        k: number of configurations to pick.
        n_iter: Lloyd iterations.

    Returns:
        [k] int indices into x.
    """
    centres, _ = kmeans(key, x, k, n_iter)
    return _select(jnp.asarray(x, centres.dtype), centres)


def nearest_points(x, centres) -> jax.Array:
    """Index [k] of the point of x [N, d] nearest to each of centres [k, d] (may repeat)."""
    if np.ndim(x) != 2 or np.ndim(centres) != 2 or np.shape(x)[1] != np.shape(centres)[1]:
        raise ValueError(
            f"x [N, d] and centres [k, d] must share d, got {list(np.shape(x))} and "
            f"{list(np.shape(centres))}"
        )
    x = jnp.asarray(x, jnp.result_type(float))
    return jnp.argmin(_sq_dist(x, jnp.asarray(centres, x.dtype)), axis=0)
