"""Cholesky with jitter and the inverse K^-1 = L^-T L^-1 from a Cholesky factor, GEMM-based.

The marginal-likelihood gradient needs the whole K_y^-1 (Rasmussen & Williams Eq. 5.9). JAX has
no LAPACK ``potri``; ``cho_solve(L, I)`` costs two triangular solves with n right-hand sides
(2 n^3 flops, at triangular-solve speed). :func:`cho_inverse` instead inverts the triangular
factor by block doubling and forms L^-T L^-1 the same way (LAPACK's trtri + lauum): about
4/3 n^3 flops, all in matrix products except one batched triangular solve of the small diagonal
blocks. Measured on a 2-core CPU for six 600 x 600 factors: 0.07 s against 0.11-0.22 s.

Every function issues at most one LAPACK call per evaluation path, and none run side by side:
on XLA:CPU (jax 0.10.2) two batched LAPACK custom calls (potrf, trsm) executing concurrently
deadlock the intra-op thread pool on a 2-core machine (both workers block in ``ParallelBatchMap``
waiting for each other). Keep it that way when editing.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

BLOCK = 128  # diagonal blocks of at most this size are inverted by one batched triangular solve
MAX_JITTER_TRIES = 8  # jitter grows 10x per failed factorisation: at most 1e7 x the first


def cholesky_with_jitter(a: jax.Array, jitter) -> tuple[jax.Array, jax.Array]:
    """Lower Cholesky factor of a + j I, with j = jitter, then 10 j, 100 j, ... until finite.

    Args:
        a: [n, n] symmetric positive semi-definite matrix.
        jitter: [] first absolute jitter j (> 0).

    Returns:
        (L [n, n], j []) with L L^T = a + j I. After ``MAX_JITTER_TRIES`` increases L may still
        hold NaN; callers check ``jnp.isfinite``.
    """
    eye = jnp.eye(a.shape[-1], dtype=a.dtype)

    def factor(j):
        chol = jnp.linalg.cholesky(a + j * eye)
        return chol, jnp.all(jnp.isfinite(jnp.diagonal(chol)))

    def cond(carry):
        _, _, ok, tries = carry
        return (~ok) & (tries < MAX_JITTER_TRIES)

    def body(carry):
        _, j, _, tries = carry
        j = 10.0 * j
        chol, ok = factor(j)
        return chol, j, ok, tries + 1

    jitter = jnp.asarray(jitter, a.dtype)
    chol, ok = factor(jitter)
    chol, jitter, _, _ = jax.lax.while_loop(cond, body, (chol, jitter, ok, 0))
    return chol, jitter


def _layout(n: int) -> tuple[int, int]:
    """(levels k, block size b) with b 2^k >= n, b <= BLOCK, and little padding."""
    k = max(0, math.ceil(math.log2(n / BLOCK)))
    return k, -(-n // 2**k)


def _block(a: jax.Array, size: int, row: int, col: int) -> jax.Array:
    """The static block a[row*size:(row+1)*size, col*size:(col+1)*size]."""
    return a[row * size : (row + 1) * size, col * size : (col + 1) * size]


def _merge(tl, tr, bl, br):
    """The 2 x 2 block matrix [[tl, tr], [bl, br]]."""
    return jnp.concatenate(
        [jnp.concatenate([tl, tr], axis=1), jnp.concatenate([bl, br], axis=1)], axis=0
    )


# Blocks are cut with static slices and merged pair by pair (Python loops, unrolled at trace
# time): batching the pairs with gathers tripped an XLA:CPU algebraic-simplifier check under
# nested vmap (jax 0.10.2).


def tri_inverse(chol: jax.Array) -> jax.Array:
    """L^-1 [n, n] of a lower-triangular L [n, n] by block doubling.

    [[A, 0], [B, C]]^-1 = [[A^-1, 0], [-C^-1 B A^-1, C^-1]], applied bottom-up: all diagonal
    blocks (size <= ``BLOCK``) are inverted by one batched triangular solve, then pairs are
    merged with two matrix products each.
    """
    n = chol.shape[-1]
    k, size = _layout(n)
    count, full = 2**k, size * 2**k
    padded = jnp.eye(full, dtype=chol.dtype).at[:n, :n].set(chol)
    diag = jnp.stack([_block(padded, size, i, i) for i in range(count)])
    eye = jnp.broadcast_to(jnp.eye(size, dtype=chol.dtype), (count, size, size))
    inv = list(jax.scipy.linalg.solve_triangular(diag, eye, lower=True))
    while count > 1:
        merged = []
        for i in range(0, count, 2):
            a_inv, c_inv = inv[i], inv[i + 1]
            low = -(c_inv @ (_block(padded, size, i + 1, i) @ a_inv))
            merged.append(_merge(a_inv, jnp.zeros_like(a_inv), low, c_inv))
        inv, count, size = merged, count // 2, size * 2
    return inv[0][:n, :n]


def lower_gram(tri: jax.Array) -> jax.Array:
    """T^T T [n, n] of a lower-triangular T [n, n] (LAPACK's lauum), by block doubling.

    With T = [[P, 0], [Q, R]]: T^T T = [[P^T P + Q^T Q, Q^T R], [R^T Q, R^T R]].
    """
    n = tri.shape[-1]
    k, size = _layout(n)
    count, full = 2**k, size * 2**k
    padded = jnp.zeros((full, full), tri.dtype).at[:n, :n].set(tri)
    gram = []
    for i in range(count):
        block = _block(padded, size, i, i)
        gram.append(block.T @ block)
    while count > 1:
        merged = []
        for i in range(0, count, 2):
            q = _block(padded, size, i + 1, i)
            top_right = q.T @ _block(padded, size, i + 1, i + 1)
            merged.append(_merge(gram[i] + q.T @ q, top_right, top_right.T, gram[i + 1]))
        gram, count, size = merged, count // 2, size * 2
    return gram[0][:n, :n]


def cho_inverse(chol: jax.Array) -> jax.Array:
    """K^-1 [n, n] from the lower Cholesky factor L [n, n] of K = L L^T: L^-T L^-1."""
    return lower_gram(tri_inverse(chol))
