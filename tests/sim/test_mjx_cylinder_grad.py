"""The repaired cylinder-SDF gradient of MJX (``jaxasm.sim._mjx.cylinder_grad_fixed``).

MJX's contact search between capsules (or boxes) and cylinders differentiates the hand-written
gradient ``collision_sdf._cylinder_grad``; its ``sqrt`` of |b| = 0 in a discarded branch made
every reverse-mode gradient through a hand near the pour's bottle NaN (issue 25).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxasm.sim import _mjx

collision_sdf = pytest.importorskip("mujoco.mjx._src.collision_sdf")

SIZE = np.array([0.03, 0.1])  # radius, half height (the pour's bottle)
POINTS = np.array(
    [
        [0.0, 0.0, 0.0],  # centre: b = 0, inside
        [0.01, -0.005, 0.05],  # inside, b = 0
        [0.05, 0.0, 0.0],  # beside the mantle
        [0.0, 0.0, 0.2],  # above the cap
        [0.04, 0.03, -0.15],  # beyond the rim
        [0.03, 0.0, 0.02],  # on the mantle
    ]
)

pytestmark = pytest.mark.skipif(
    not _mjx.CYLINDER_GRAD_FIXED, reason="another MJX version: the repair is not installed"
)


def test_installed_over_mjx_and_equal_in_value():
    assert collision_sdf._cylinder_grad is _mjx.cylinder_grad_fixed
    for dtype in (jnp.float32, jnp.float64):
        with jax.enable_x64(dtype == jnp.float64):
            points, size = jnp.asarray(POINTS, dtype), jnp.asarray(SIZE, dtype)
            want = jax.vmap(_mjx.ORIGINAL_CYLINDER_GRAD, in_axes=(0, None))(points, size)
            got = jax.vmap(_mjx.cylinder_grad_fixed, in_axes=(0, None))(points, size)
            np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    # Outside the cylinder it is the gradient of the SDF itself (float64 central differences).
    sdf = collision_sdf._cylinder.fun  # the primal of MJX's custom_jvp SDF
    with jax.enable_x64(True):
        size = jnp.asarray(SIZE)
        for x in jnp.asarray(POINTS[2:5]):
            fd = [(sdf(x + h, size) - sdf(x - h, size)) / 2e-7 for h in 1e-7 * jnp.eye(3)]
            got = _mjx.cylinder_grad_fixed(x, size)
            np.testing.assert_allclose(np.asarray(got), np.asarray(fd), atol=1e-6)


@jax.enable_x64(True)
def test_reverse_mode_through_the_contact_search_is_finite():
    points, size = jnp.asarray(POINTS), jnp.asarray(SIZE)

    def second(fn):
        # What MJX's contact search does: differentiate the SDF, whose jvp uses the gradient,
        # then differentiate that again in reverse mode (a policy gradient through contacts).
        return jax.vmap(jax.grad(lambda x: jnp.sum(fn(x, size) * jnp.array([1.0, 2.0, 3.0]))))(
            points
        )

    broken = second(_mjx.ORIGINAL_CYLINDER_GRAD)
    assert not np.all(np.isfinite(np.asarray(broken[:2])))  # the defect, inside the cylinder
    fixed = np.asarray(second(_mjx.cylinder_grad_fixed))
    assert np.all(np.isfinite(fixed))
    # Where the original is finite, the repair has the same derivative.
    ok = np.all(np.isfinite(np.asarray(broken)), axis=1)
    np.testing.assert_allclose(fixed[ok], np.asarray(broken)[ok], rtol=1e-12, atol=1e-10)
    # Forward mode never saw the NaN, and agrees with the repaired reverse mode.
    fwd = jax.vmap(
        jax.jacfwd(
            lambda x: jnp.sum(_mjx.cylinder_grad_fixed(x, size) * jnp.array([1.0, 2.0, 3.0]))
        )
    )(points)
    np.testing.assert_allclose(np.asarray(fwd), fixed, rtol=1e-12, atol=1e-10)
