"""Weight correlation of Sec. 3.7."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxasm.dmp import DMPParams, similarity_matrix, weight_correlation


def _p(w):
    z = jnp.zeros(w.shape[0])
    return DMPParams(jnp.asarray(w), z, z, jnp.asarray(1.0))


def test_weight_correlation_is_the_uncentred_cosine_of_concatenated_weights():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(2, 6)), rng.normal(size=(2, 6))
    ref = a.ravel() @ b.ravel() / (np.linalg.norm(a) * np.linalg.norm(b))
    assert float(weight_correlation(_p(a), _p(b))) == pytest.approx(ref, rel=1e-5)
    assert float(weight_correlation(_p(a), _p(3 * a))) == pytest.approx(1.0, rel=1e-6)
    assert float(weight_correlation(_p(a), _p(-a))) == pytest.approx(-1.0, rel=1e-6)
    assert float(weight_correlation(_p(a), _p(np.zeros_like(a)))) == 0.0


def test_similarity_matrix_matches_pairwise_correlations():
    rng = np.random.default_rng(1)
    w = rng.normal(size=(5, 2, 4))
    m = np.asarray(similarity_matrix(jnp.asarray(w)))
    flat = w.reshape(5, -1)
    ref = flat @ flat.T / np.outer(np.linalg.norm(flat, axis=1), np.linalg.norm(flat, axis=1))
    np.testing.assert_allclose(m, ref, rtol=1e-5, atol=1e-6)
    assert similarity_matrix(jnp.asarray(w), jnp.asarray(w[:2])).shape == (5, 2)


def test_mismatched_shapes_are_refused():
    with pytest.raises(ValueError, match="differ in shape"):
        weight_correlation(np.zeros((2, 4)), np.zeros((2, 5)))
    with pytest.raises(ValueError, match="similarity_matrix"):
        similarity_matrix(jnp.zeros((3, 2, 4)), jnp.zeros((3, 2, 5)))
