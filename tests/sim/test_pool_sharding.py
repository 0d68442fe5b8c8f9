"""The pool PI² update (MJX rollouts included) split over 4 emulated CPU devices equals the
one-device update for the same key (``pool.make_pi2_update(mesh=)``, issue #11's check)."""

import textwrap

from jaxasm_testing import run_on_emulated_devices

SCRIPT = textwrap.dedent(
    """
    import jax, jax.numpy as jnp, numpy as np
    from jaxasm import dmp, pi2
    from jaxasm.sim import pool
    assert jax.device_count() == 4, jax.devices()
    task, _, model, geom = pool.load_pool(n_steps=62, n_substeps=4)  # 0.5 s at 8 ms
    demo = pool.stroke_demonstration(40, follow_through=0.1)  # a fast stroke: the ball moves
    params = dmp.fit(task.dmp, jnp.asarray(demo, jnp.float32), task.dt)
    config = pi2.PI2Config(task.dmp, task.n_steps, task.dt, n_rollouts=8,
                           noise_std=pool.THESIS_NOISE_STD, control_cost=0.0)
    state, key = pi2.init(config, params), jax.random.key(5)
    options = {"xla_backend_optimization_level": 0}
    single = pool.make_pi2_update(task, config, model, geom)
    mesh = pi2.rollout_mesh()
    sharded = pool.make_pi2_update(task, config, model, geom, mesh=mesh)
    new_1, info_1 = single.lower(state, key).compile(options)(state, key)
    compiled = sharded.lower(state, key).compile(options)
    new_4, info_4 = compiled(state, key)
    # The MJX batch really is split: the rollouts' outcomes come back spread over 4 devices.
    assert len(info_4.rollouts.phi_T.sharding.device_set) == 4
    assert info_1.rollout_cost.shape == info_4.rollout_cost.shape == (8,)
    costs = np.asarray(info_1.rollout_cost)
    assert np.ptp(costs) > 1.0, costs  # the rollouts differ, so the weighting is not uniform
    np.testing.assert_allclose(info_4.rollout_cost, costs, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(info_4.noiseless.phi_T, info_1.noiseless.phi_T, rtol=1e-5)
    np.testing.assert_array_equal(info_4.valid, info_1.valid)
    # float32 reductions are summed in another order across devices: rounding only.
    np.testing.assert_allclose(new_4.params.weights, new_1.params.weights, rtol=1e-5, atol=1e-4)
    assert not np.allclose(new_1.params.weights, params.weights)
    bad = pi2.PI2Config(task.dmp, task.n_steps, task.dt, n_rollouts=6,
                        noise_std=pool.THESIS_NOISE_STD)
    try:
        pool.make_pi2_update(task, bad, model, geom, mesh=mesh)
    except ValueError as err:
        assert "n_rollouts" in str(err) and "divisible" in str(err), err
    else:
        raise AssertionError("6 rollouts on a 4-device mesh were accepted")
    print("OK", float(np.abs(new_4.params.weights - new_1.params.weights).max()))
    """
)


def test_sharded_pool_update_equals_single_device_update():
    run_on_emulated_devices(SCRIPT)
