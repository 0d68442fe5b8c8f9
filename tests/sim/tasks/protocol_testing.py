"""The protocol check every registered task passes: reset -> rollout -> cost -> outcome at batch 2.

Row 0 rolls out the task's demonstrated policy, row 1 the same policy with every float leaf
NaN. The check asserts the shapes the protocol promises, that row 0 is valid with finite costs,
and that row 1 is flagged (invalid), so a task that lets a NaN policy through fails it. Row 0's
recorded configurations (``Trace.qpos``, what ``jaxasm.sim.render`` draws) must be finite and
physical: every free and ball joint's quaternion of unit norm.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from jaxasm.sim import tasks


def nan_like(tree):
    """``tree`` with every floating-point array leaf replaced by NaN."""

    def nan(x):
        x = jnp.asarray(x)
        return jnp.full_like(x, jnp.nan) if jnp.issubdtype(x.dtype, jnp.floating) else x

    return jax.tree.map(nan, tree)


def good_and_nan(params):
    """A batch of 2 policies: ``params`` and ``nan_like(params)`` (scalars stay shared)."""

    def stack(a, b):
        a, b = jnp.asarray(a), jnp.asarray(b)
        return jnp.stack([a, b])

    return jax.tree.map(stack, params, nan_like(params))


def check_protocol(task: tasks.Task, key=None, params=None, *, compile_options=None, run=None):
    """Run the protocol at batch 2 (good, NaN) and check it; returns the ``tasks.Batch``.

    Args:
        task: a loaded task (small config).
        key: environment key (default ``key(0)``).
        params: the policy of row 0 (default: ``task.demonstration(task.model).params``).
        compile_options: XLA compile options for the jitted batch (traceable tasks).
        run: optional ``run(batch_params, key) -> tasks.Batch`` to use instead of jitting
            ``tasks.batch_rollouts`` here: a test's own compiled batch-2 program of the same
            protocol functions (reset, rollout, cost, outcome), so the check adds no compile.
    """
    key = jax.random.key(0) if key is None else key
    if params is None:
        params = task.demonstration(task.model).params
    batch_params = good_and_nan(params)
    if run is not None:
        batch = jax.device_get(run(batch_params, key))
    elif task.native:
        batch = tasks.native_batch_rollouts(task, batch_params, key)
    else:
        fn = jax.jit(lambda p, k: tasks.batch_rollouts(task, p, k))
        batch = jax.device_get(
            fn.lower(batch_params, key).compile(compile_options)(batch_params, key)
        )
    trace, costs, valid, out = batch
    n_steps = np.shape(costs)[1]
    assert np.shape(costs) == (2, n_steps) and n_steps >= 1
    assert np.shape(valid) == (2,) and np.asarray(valid).dtype == bool
    assert np.shape(trace.valid) == (2, n_steps) and np.shape(trace.diverged) == (2,)
    for leaf in jax.tree.leaves((trace.plan, trace.world, trace.sensors)):
        assert np.shape(leaf)[:2] == (2, n_steps), np.shape(leaf)
    assert np.shape(out.success) == (2,) and np.asarray(out.success).dtype == bool
    assert bool(valid[0]), "the demonstrated policy must give a valid rollout"
    assert np.all(np.isfinite(costs[0]))
    assert np.all(np.asarray(trace.valid[0])) and not bool(trace.diverged[0])
    assert not bool(valid[1]), "a NaN policy must be flagged invalid"
    assert not bool(out.success[1])
    check_qpos(task, trace.qpos, n_steps)
    return batch


def check_qpos(task: tasks.Task, qpos, n_steps: int) -> None:
    """``qpos`` [2, T, nq]; row 0 finite, its free/ball-joint quaternions of unit norm."""
    m = task.mj_model
    assert qpos is not None, f"task {task.name!r} records no qpos"
    assert np.shape(qpos) == (2, n_steps, m.nq), np.shape(qpos)
    q = np.asarray(qpos[0], np.float64)
    assert np.all(np.isfinite(q))
    quat_at = {mujoco.mjtJoint.mjJNT_FREE: 3, mujoco.mjtJoint.mjJNT_BALL: 0}
    for j in range(m.njnt):
        if m.jnt_type[j] in quat_at:
            a = m.jnt_qposadr[j] + quat_at[m.jnt_type[j]]
            np.testing.assert_allclose(np.linalg.norm(q[:, a : a + 4], axis=-1), 1.0, atol=1e-4)
