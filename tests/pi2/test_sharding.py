"""Sharded PI²: the update over 4 (emulated CPU) devices equals the single-device update."""

import textwrap

from jaxasm_testing import run_on_emulated_devices

SCRIPT = textwrap.dedent(
    """
    import jax, jax.numpy as jnp, numpy as np
    from jaxasm import dmp, pi2
    assert jax.device_count() == 4, jax.devices()
    cfg = dmp.DMPConfig(3, n_basis=8)
    t = np.linspace(0, 1, 60)[:, None]
    params = dmp.fit(cfg, np.hstack([t, t**2, np.sin(3 * t)]), 1 / 59)
    config = pi2.PI2Config(cfg, 60, 1 / 59, n_rollouts=16, noise_std=(2.0, 2.0, 2.0),
                           control_cost=1e-3)
    state = pi2.init(config, params)

    @jax.jit
    def costs(noisy):
        pos = dmp.rollout_batch(cfg, noisy, 60, 1 / 59, positions_only=True)
        return jnp.sum((pos - 0.5) ** 2, axis=-1), jnp.ones(pos.shape[0], bool)

    noisy, eps = pi2.sample(config, state, jax.random.key(3))
    c, valid = costs(noisy)
    single = pi2.update(config, state, eps, c, valid)

    mesh = pi2.rollout_mesh()
    noisy_s, eps_s = pi2.shard_batch((noisy, eps), mesh)
    assert len(eps_s.sharding.device_set) == 4
    c_s, valid_s = costs(noisy_s)
    assert len(c_s.sharding.device_set) == 4  # the rollouts ran split over the devices
    sharded = pi2.update(config, state, eps_s, c_s, valid_s)
    np.testing.assert_allclose(c_s, c, rtol=1e-6, atol=1e-6)
    # float32 reductions are summed in another order across devices: rounding only.
    np.testing.assert_allclose(sharded.params.weights, single.params.weights, rtol=1e-5,
                               atol=1e-5)
    assert not np.array_equal(single.params.weights, state.params.weights)
    # One argument picks the layout of a whole jitted step (sample -> rollouts -> update).
    def full_step(state, key, mesh=None):
        noisy, eps = pi2.sample(config, state, key, mesh=mesh)
        c, valid = costs(noisy)
        return pi2.update(config, state, eps, c, valid), eps

    step_single = jax.jit(full_step)
    step_sharded = jax.jit(lambda s, k: full_step(s, k, mesh))
    new_single, _ = step_single(state, jax.random.key(3))
    new_sharded, eps_in = step_sharded(state, jax.random.key(3))
    assert len(eps_in.sharding.device_set) == 4
    np.testing.assert_allclose(eps_in, eps, rtol=0, atol=0)
    np.testing.assert_allclose(new_sharded.params.weights, single.params.weights, rtol=1e-5,
                               atol=1e-5)
    np.testing.assert_allclose(new_single.params.weights, single.params.weights, rtol=1e-6,
                               atol=1e-6)
    try:
        pi2.sample(pi2.PI2Config(cfg, 60, 1 / 59, n_rollouts=6, noise_std=(1.0,) * 3), state,
                   jax.random.key(0), mesh=mesh)
    except ValueError as err:
        assert "divisible" in str(err)
    else:
        raise AssertionError("6 rollouts on a 4-device mesh were accepted")
    try:
        pi2.shard_batch(jnp.zeros((6, 2)), mesh)
    except ValueError as err:
        assert "divisible" in str(err)
    else:
        raise AssertionError("6 rollouts on 4 devices were accepted")
    print("OK", float(np.abs(sharded.params.weights - single.params.weights).max()))
    """
)


def test_sharded_update_equals_single_device_update():
    run_on_emulated_devices(SCRIPT)
