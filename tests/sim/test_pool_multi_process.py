"""The pool stroke's PI² update (MJX rollouts, the noiseless rollout in the batch) and its
success count over 2 processes x 2 emulated CPU devices (``jax.distributed``, gloo) equal the
1-process updates on 4 devices and on 1 device; every process holds the same policy.

Slow tier: 4 compiles of the MJX pool program (one per process, two in the reference process).
The cheap multi-process tests (via-point task, toy task, checkpoints, a killed process) are in
``tests/test_distributed.py``.
"""

import json
import textwrap

import numpy as np
import pytest
from jaxasm_testing import run_on_emulated_devices

pytestmark = pytest.mark.slow

SCRIPT = textwrap.dedent(
    """
    import json, sys
    from jaxasm import distributed
    from jaxasm.sim.xla_flags import enable_mjx_cpu_flags
    enable_mjx_cpu_flags()
    coordinator, n_processes, process_id = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    distributed.initialize(coordinator, n_processes, process_id, initialization_timeout=120,
                           heartbeat_timeout_seconds=30, shutdown_timeout_seconds=60)
    import jax, jax.numpy as jnp, mujoco, numpy as np
    from mujoco import mjx
    from jaxasm import pi2, sim
    from jaxasm.sim import tasks
    from jaxasm.sim.tasks import pool
    assert jax.device_count() == 4, jax.devices()
    # The settings of tests/sim/test_pool_sharding.py: 0.5 s at 8 ms, a fast demonstrated stroke.
    task = tasks.load("pool", n_steps=62, n_substeps=4, timestep=0.002, arm_torque_scale=1.0,
                      stroke_duration=0.312, follow_through=0.1)
    params = task.demonstration(task.model).params
    config = pool.pi2_config(task.config, 8)
    d = mujoco.MjData(task.mj_model)  # home state from native MuJoCo: no mjx.forward compile
    mujoco.mj_resetDataKeyframe(task.mj_model, d, task.model.spec.home_key)
    mujoco.mj_forward(task.mj_model, d)
    # On this process's device: mjx would pick jax.devices()[0], process 0's (jaxasm.sim._mjx).
    data = mjx.put_data(task.mj_model, d, device=jax.local_devices()[0])
    start = sim.SimState(data, jnp.zeros((), bool))
    options = {"xla_backend_optimization_level": 0}
    if n_processes == 1:
        meshes = {"one": pi2.rollout_mesh(jax.devices()[:1]), "four": pi2.rollout_mesh()}
    else:
        meshes = {"multi": pi2.rollout_mesh()}
    out = {}
    for name, mesh in meshes.items():
        learner = pool.learner(task, config, state=start, mesh=mesh)
        state, key = pi2.init(config, params), jax.random.key(5)
        compiled = learner.update.lower(state, key).compile(options)
        # Compiles take different times per process; gloo's first collective waits only ~30 s.
        distributed.barrier("compiled " + name, timeout_seconds=600)
        new, info = compiled(state, key)
        if name == "multi":
            assert not info.costs.is_fully_addressable  # the rollouts are split over processes
        evaluate = tasks.evaluator(task, 4, mesh=mesh, state=start)
        compiled = evaluate.lower(new.params, key).compile(options)
        distributed.barrier("evaluator compiled " + name, timeout_seconds=600)
        ev = compiled(new.params, key)
        out[name] = {
            "weights": np.asarray(new.params.weights).tolist(),
            "costs": distributed.gather(info.costs).tolist(),
            "noiseless_cost": float(info.noiseless_cost),
            "noiseless_success": bool(info.noiseless_aux.outcome.success),
            "n_success": int(ev.n_success), "n_valid": int(ev.n_valid),
            "initial": np.asarray(params.weights).tolist(),
        }
    print("OK", json.dumps(out))
    """
)


def test_pool_update_over_two_processes_equals_one_process():
    multi = [
        json.loads(line.split(" ", 1)[1])
        for line in run_on_emulated_devices(SCRIPT, 2, 900, n_processes=2)
    ]
    single = json.loads(run_on_emulated_devices(SCRIPT, 4, 900).split(" ", 1)[1])
    a, b = multi[0]["multi"], multi[1]["multi"]
    assert a == b  # every process holds the same result, bit for bit
    assert np.ptp(a["costs"]) > 1.0  # the rollouts differ, so the weighting is not uniform
    for name in ("four", "one"):
        ref = single[name]
        tol = 1e-5 * max(1.0, np.abs(ref["weights"]).max())
        np.testing.assert_allclose(a["weights"], ref["weights"], rtol=0, atol=tol)
        np.testing.assert_allclose(a["costs"], ref["costs"], rtol=1e-5, atol=1e-4)
        np.testing.assert_allclose(a["noiseless_cost"], ref["noiseless_cost"], rtol=1e-5)
        assert a["noiseless_success"] == ref["noiseless_success"]
        assert (a["n_success"], a["n_valid"]) == (ref["n_success"], ref["n_valid"])
    assert a["n_valid"] == 4
    assert not np.allclose(a["weights"], a["initial"])
