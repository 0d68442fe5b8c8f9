"""Fixed-transform calibration (Sec. 6.2.1, 6.3.1) and the pose-error conventions."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jaxasm_testing import quat_matrix_np

from jaxasm.gp import (
    RigidTransform,
    apply_correction,
    compose,
    fit_fixed_transform,
    fit_two_transforms,
    inverse,
    pose_error,
    transform_points,
)
from jaxasm.gp.transform import broadcast, exp_delta

N = 25


def _random_poses(rng, n, rot=1.0, trans=0.5):
    delta = np.concatenate([rot * rng.normal(size=(n, 3)), trans * rng.normal(size=(n, 3))], 1)
    return jax.vmap(exp_delta)(jnp.asarray(delta))


def _max_error(a, b):
    return float(np.max(np.abs(np.asarray(pose_error(a, b)))))


@pytest.fixture(scope="module")
def poses():
    with jax.enable_x64(True):
        rng = np.random.default_rng(0)
        return _random_poses(rng, N), _random_poses(rng, N, 0.3, 0.2)


def test_conventions_match_homogeneous_matrices():
    with jax.enable_x64(True):
        rng = np.random.default_rng(1)
        a, b = _random_poses(rng, 1), _random_poses(rng, 1)
        a, b = jax.tree.map(lambda v: v[0], a), jax.tree.map(lambda v: v[0], b)

        def matrix(h):
            q = np.asarray(h.quat)
            m = np.eye(4)
            m[:3, :3], m[:3, 3] = quat_matrix_np(q), np.asarray(h.translation)
            return m

        p = rng.normal(size=(5, 3))
        ab, a_inv, pts = jax.jit(
            lambda a, b, p: (compose(a, b), inverse(a), transform_points(a, p))
        )(a, b, jnp.asarray(p))
        np.testing.assert_allclose(matrix(ab), matrix(a) @ matrix(b), atol=1e-12)
        np.testing.assert_allclose(matrix(a_inv), np.linalg.inv(matrix(a)), atol=1e-12)
        ref = (matrix(a) @ np.concatenate([p, np.ones((5, 1))], 1).T).T[:, :3]
        np.testing.assert_allclose(pts, ref, atol=1e-12)


def test_pose_error_and_correction_are_inverse(poses):
    with jax.enable_x64(True):
        pred, other = poses
        err = pose_error(pred, other)
        assert err.shape == (N, 6)
        assert _max_error(apply_correction(pred, err), other) < 1e-12
        small = 1e-3 * jnp.asarray(np.random.default_rng(2).normal(size=(N, 6)))
        np.testing.assert_allclose(
            pose_error(pred, apply_correction(pred, small)), small, atol=1e-14
        )


@pytest.mark.parametrize("side", ["left", "right"])
def test_fixed_transform_recovered_from_noiseless_data(poses, side):
    with jax.enable_x64(True):
        fk, _ = poses
        true = exp_delta(jnp.asarray([0.4, -0.3, 0.5, 0.1, 0.2, -0.3]))
        hb = broadcast(true, N)
        obs = compose(hb, fk) if side == "left" else compose(fk, hb)
        h, info = fit_fixed_transform(fk, obs, side=side)
        assert _max_error(h, true) < 1e-9
        assert float(info.rms_translation) < 1e-9 and float(info.rms_rotation) < 1e-9
        if side == "left":  # also from the identity (no closed-form start)
            ident = RigidTransform(jnp.asarray([1.0, 0.0, 0.0, 0.0]), jnp.zeros(3))
            h, _ = fit_fixed_transform(fk, obs, side=side, init=ident)
            assert _max_error(h, true) < 1e-9


def test_zero_weights_drop_poses(poses):
    """Padding with zero-weight poses (one shape for varying detection counts) changes nothing."""
    with jax.enable_x64(True):
        fk, other = poses
        true = exp_delta(jnp.asarray([0.3, 0.1, -0.2, 0.05, -0.1, 0.2]))
        obs = compose(broadcast(true, N), fk)
        keep = np.arange(N) < 20
        junk = jax.tree.map(lambda a, b: jnp.where(keep[:, None], a, b), obs, other)
        h, info = fit_fixed_transform(fk, junk, weights=keep.astype(float))
        assert _max_error(h, true) < 1e-9 and float(info.rms_translation) < 1e-9
        with pytest.raises(ValueError, match="weights must be finite and >= 0"):
            fit_fixed_transform(fk, obs, weights=-np.ones(N))


def test_fixed_transform_least_squares_with_noise(poses):
    """With noisy observations the fit is close, and beats the true transform on the data."""
    with jax.enable_x64(True):
        fk, _ = poses
        true = exp_delta(jnp.asarray([0.1, 0.0, -0.2, 0.05, 0.0, 0.02]))
        rng = np.random.default_rng(3)
        noise = jnp.asarray(np.concatenate([1e-3 * rng.normal(size=(N, 3)),
                                            1e-2 * rng.normal(size=(N, 3))], 1))  # fmt: skip
        obs = apply_correction(compose(broadcast(true, N), fk), noise)
        h, info = fit_fixed_transform(fk, obs, rotation_weight=0.1)
        assert _max_error(h, true) < 1e-2
        residual_true = pose_error(compose(broadcast(true, N), fk), obs)
        cost_true = jnp.sum(residual_true[:, :3] ** 2) + 0.01 * jnp.sum(residual_true[:, 3:] ** 2)
        assert float(info.cost) <= float(cost_true)


@pytest.mark.parametrize("rotation_weight", [0.1, 0.0])
def test_two_transforms_recovered_by_alternation(poses, rotation_weight):
    """Sec. 6.2.1: fk_i X sensed_i = Y target_i, X and Y solved alternately."""
    with jax.enable_x64(True):
        fk, sensed = poses
        x_true = exp_delta(jnp.asarray([0.2, -0.1, 0.3, 0.05, 0.1, 0.02]))
        y_true = exp_delta(jnp.asarray([-0.3, 0.2, 0.1, 0.5, -0.2, 0.8]))
        base = compose(compose(fk, broadcast(x_true, N)), sensed)
        target = compose(broadcast(inverse(y_true), N), base)
        x, y, info = fit_two_transforms(fk, sensed, target, rotation_weight=rotation_weight)
        assert _max_error(x, x_true) < 1e-6 and _max_error(y, y_true) < 1e-6
        assert float(info.rms_translation) < 1e-6
