"""The vmap-friendly L-BFGS minimiser (optax direction, one evaluation per loop step)."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxasm.gp.optimize import Settings, minimize


def rosenbrock(x, a):
    return jnp.sum(100.0 * (x[1:] - x[:-1] ** 2) ** 2 + (a - x[:-1]) ** 2)


def test_minimize_rosenbrock_batched_over_starts():
    with jax.enable_x64(True):
        starts = jnp.asarray([[-1.2, 1.0, 0.5], [2.0, 2.0, -1.0], [0.0, 0.0, 0.0]])
        settings = Settings(max_iter=200, gtol=1e-9, ftol=0.0)
        run = jax.jit(jax.vmap(lambda x0: minimize(rosenbrock, x0, 1.0, settings=settings)))
        x, value, info = run(starts)
        np.testing.assert_allclose(x, np.ones((3, 3)), atol=1e-6)
        assert np.all(np.asarray(value) < 1e-12)
        assert np.all(np.asarray(info.converged)) and not np.any(np.asarray(info.failed))
        # each problem ran its own line searches: evaluations per iteration stay small
        assert np.all(np.asarray(info.n_eval) <= 2 * np.asarray(info.n_iter) + 5)


def test_minimize_in_float32_and_a_bad_start():
    def quad(x, scale):
        value = jnp.sum(scale * (x - 3.0) ** 2)
        return jnp.where(x[0] == -1.0, jnp.nan, value)  # NaN exactly at the second start

    scale = jnp.asarray([1.0, 10.0, 100.0], jnp.float32)
    starts = jnp.asarray([[0.0, 0.0, 0.0], [-1.0, 0.0, 0.0]], jnp.float32)
    run = jax.jit(jax.vmap(lambda x0: minimize(quad, x0, scale)))
    x, _, info = run(starts)
    assert x.dtype == jnp.float32
    np.testing.assert_allclose(x[0], 3.0, rtol=1e-4)
    assert bool(info.converged[0]) and not bool(info.failed[0])
    assert bool(info.failed[1]) and int(info.n_iter[1]) == 0
