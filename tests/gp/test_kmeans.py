"""k-means selection of training configurations from a logged pool (Sec. 6.1.2)."""

import jax
import numpy as np
import pytest

from jaxasm.gp import kmeans, nearest_points, select_configurations


@pytest.fixture(scope="module")
def pool():
    """Five well separated blobs of 7-D joint configurations, 60 points each."""
    rng = np.random.default_rng(0)
    centres = rng.uniform(-2.0, 2.0, (5, 7))
    points = centres[:, None, :] + 0.05 * rng.normal(size=(5, 60, 7))
    return points.reshape(-1, 7), centres


def test_kmeans_finds_separated_clusters(pool):
    x, true_centres = pool
    centres, assignment = kmeans(jax.random.key(0), x, 5)
    assert centres.shape == (5, 7) and assignment.shape == (300,)
    # every true blob is one cluster
    labels = np.asarray(assignment).reshape(5, 60)
    assert all(len(np.unique(row)) == 1 for row in labels)
    assert len(np.unique(labels[:, 0])) == 5
    match = nearest_points(centres, true_centres)
    np.testing.assert_allclose(np.asarray(centres)[np.asarray(match)], true_centres, atol=0.05)


def test_kmeans_lloyd_properties(pool):
    x, _ = pool
    key = jax.random.key(1)
    centres, assignment = kmeans(key, x, 20)
    c, a = np.asarray(centres), np.asarray(assignment)
    # assignment is to the nearest centre, every centre is the mean of its (non-empty) cluster
    d2 = np.sum((x[:, None, :] - c[None, :, :]) ** 2, axis=-1)
    np.testing.assert_array_equal(a, np.argmin(d2, axis=1))
    counts = np.bincount(a, minlength=20)
    assert counts.min() >= 1
    means = np.stack([x[a == j].mean(axis=0) for j in range(20)])
    np.testing.assert_allclose(c, means, atol=1e-5)
    # deterministic given the key; more clusters never raise the within-cluster error
    again, _ = kmeans(key, x, 20)
    np.testing.assert_array_equal(again, centres)
    inertia = {k: np.sum(np.min(np.sum((x[:, None] - np.asarray(kmeans(key, x, k)[0])[None]) ** 2,
                                       axis=-1), axis=1)) for k in (5, 20)}  # fmt: skip
    assert inertia[20] <= inertia[5]


def test_select_configurations_picks_distinct_logged_points():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(400, 7))
    idx = np.asarray(select_configurations(jax.random.key(0), x, 150))
    assert idx.shape == (150,) and len(np.unique(idx)) == 150
    assert idx.min() >= 0 and idx.max() < 400


def test_kmeans_more_clusters_than_distinct_points_is_finite():
    x = np.repeat(np.eye(3), 10, axis=0)  # 3 distinct points, 30 rows
    centres, assignment = kmeans(jax.random.key(0), x, 5)
    assert np.all(np.isfinite(np.asarray(centres)))
    assert len(np.unique(np.asarray(assignment))) == 3
