"""Differentiable rollouts (``jaxasm.sim.tasks.gradients``, issue 25).

Default tier, on a toy MJX task registered here (a 1-DOF slide mass driven by a 1-D DMP through a
PD law: a real ``mjx.step`` that compiles in seconds):

* forward (``jax.jacfwd``) and reverse (``jax.value_and_grad``) gradients of the total cost
  against central finite differences in float64, and against each other;
* the batch over environments is the mean of the single-environment gradients, an invalid
  environment drops out of it;
* the first-order learner compiles once (``chex.assert_max_traces``), lowers the cost, and runs
  in the same loop as the PI² learner (the one-line switch);
* bad input raises ``ValueError`` naming the argument before anything is traced.

Slow tier: the via-point reach of the pour scene's arm (forward mode through MJX and the
operational-space controller) against central differences in float64.
"""

import dataclasses
from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import optax
import pytest
from jax.flatten_util import ravel_pytree
from mujoco import mjx
from sim_testing import FAST_COMPILE

from jaxasm import dmp, pi2
from jaxasm.sim import _mjx, tasks
from jaxasm.sim.tasks import gradients

TOY_XML = """
<mujoco>
  <option timestep="0.01"/>
  <worldbody>
    <body><joint name="x" type="slide" axis="1 0 0" damping="0.5"/>
      <geom type="sphere" size="0.05" mass="1" contype="0" conaffinity="0"/></body>
  </worldbody>
  <actuator><motor joint="x" gear="1"/></actuator>
</mujoco>
"""
DMP = dmp.DMPConfig(1, n_basis=3)


@dataclasses.dataclass(frozen=True)
class ToyConfig:
    n_steps: int = 25
    via_step: int = 12
    via: float = 0.3
    target: float = 0.5
    kp: float = 60.0
    kd: float = 8.0


class ToyOutcome(NamedTuple):
    success: jax.Array
    via_error: jax.Array


def toy_load(config):
    mj_model = mujoco.MjModel.from_xml_string(TOY_XML)
    return mj_model, mjx.put_model(mj_model)


def toy_reset(config, model, key):
    data = _mjx.make_data(model)
    q0 = jax.random.uniform(key, (1,), data.qpos.dtype, -0.02, 0.02)
    return data.replace(qpos=q0)


def toy_rollout(config, model, state, params):
    def body(carry, _):
        data, s = carry
        new_s = dmp.step(DMP, params, s, 0.01)
        u = config.kp * (s.pos - data.qpos) + config.kd * (s.vel / s.tau - data.qvel)
        data = _mjx.step(model, data.replace(ctrl=u))
        return (data, new_s), data.qpos[0]

    (_, _), q = jax.lax.scan(body, (state, dmp.init_state(DMP, params)), None, config.n_steps)
    return tasks.Trace(q, q, q, jnp.isfinite(q), ~jnp.all(jnp.isfinite(q)))


def toy_cost(config, model, trace):
    q = trace.world
    costs = (
        jnp.zeros_like(q).at[config.via_step].set(100.0 * (q[config.via_step] - config.via) ** 2)
    )
    costs = costs.at[-1].add(100.0 * (q[-1] - config.target) ** 2)
    return costs, ~trace.diverged


def toy_outcome(config, model, trace):
    err = jnp.abs(trace.world[config.via_step] - config.via)
    return ToyOutcome(err < 0.01, err)


def toy_demonstration(config, model):
    dtype = jnp.zeros(()).dtype  # float64 under jax_enable_x64
    path = np.linspace(0.0, config.target, config.n_steps, dtype=dtype)[:, None]
    return tasks.Demonstration(path, 0.01, dmp.fit(DMP, path, 0.01))


TOY = dict(
    default_config=ToyConfig,
    load=toy_load,
    reset=toy_reset,
    rollout=toy_rollout,
    cost=toy_cost,
    outcome=toy_outcome,
    demonstration=toy_demonstration,
)
tasks.register("grad_toy", **TOY)


def central_differences(task, model, state, params, fields, h):
    """[n] central differences of the total cost, one compiled batch of 2n rollouts."""
    flat, unravel = ravel_pytree({f: getattr(params, f) for f in fields})
    n = flat.shape[0]
    steps = jnp.concatenate([jnp.eye(n), -jnp.eye(n)]) * h

    def j(vec):
        return gradients.total_cost(task, model, state, params._replace(**unravel(vec)))[0]

    points = flat[None] + steps
    values = jax.jit(jax.vmap(j)).lower(points).compile(FAST_COMPILE)(points)
    return (values[:n] - values[n:]) / (2 * h), unravel


def test_gradients_match_central_differences_in_float64():
    with jax.enable_x64(True):
        task = tasks.load("grad_toy")
        params = jax.tree.map(jnp.asarray, task.demonstration(task.model).params)
        assert params.weights.dtype == jnp.float64
        state = task.reset(task.model, jax.random.key(1))
        wrt = ("weights", "goal", "tau")
        fd, unravel = central_differences(task, task.model, state, params, wrt, 1e-6)
        fwd = jax.jit(gradients.value_and_grad(task, wrt=wrt, mode="forward"))
        g_f = fwd(task.model, state, params)
        rev_model = gradients.reverse_mode_model(task.model)
        g_r = jax.jit(gradients.value_and_grad(task, wrt=wrt, mode="reverse"))(
            rev_model, state, params
        )
        # Flattened inside the x64 context: outside it, ravel_pytree would truncate to float32.
        ad = ravel_pytree({f: getattr(g_f.grad, f) for f in wrt})[0]
        ad_r = ravel_pytree({f: getattr(g_r.grad, f) for f in wrt})[0]
        assert bool(g_f.valid) and bool(g_f.finite) and float(g_f.cost) > 1.0
        np.testing.assert_allclose(float(g_r.cost), float(g_f.cost), rtol=1e-12)
        # Central differences at h = 1e-6 in float64: truncation ~h^2 |J'''| and rounding
        # ~1e-16 |J| / h, both below 1e-9 of |grad| here; 1e-6 of the largest component leaves
        # room for neither while catching any wrong term (a missing chain-rule factor is O(1)).
        scale = float(np.max(np.abs(fd)))
        np.testing.assert_allclose(np.asarray(ad), np.asarray(fd), rtol=0, atol=1e-6 * scale)
        # Forward and reverse mode differ only in the order of the same float64 operations.
        np.testing.assert_allclose(np.asarray(ad_r), np.asarray(ad), rtol=0, atol=1e-10 * scale)
        np.testing.assert_array_equal(np.asarray(g_f.grad.start), 0.0)  # not differentiated


def test_batch_gradient_is_the_mean_over_valid_environments():
    task = tasks.load("grad_toy")
    params = task.demonstration(task.model).params
    one = gradients.value_and_grad(task)
    per_env = jax.jit(jax.vmap(one, in_axes=(None, 0, None)))
    key = jax.random.key(3)
    _, _, drawn = tasks.batch_environments(task, task.model, key, 3)
    per_env = per_env.lower(task.model, drawn, params).compile(FAST_COMPILE)
    per = per_env(task.model, drawn, params)
    assert float(jnp.linalg.norm(per.grad.weights[0] - per.grad.weights[1])) > 0  # envs differ

    # batch_value_and_grad over the environments drawn from the same key: their mean.
    batch = jax.jit(lambda p, k: gradients.batch_value_and_grad(task, p, k, 3))(params, key)
    chex.assert_trees_all_close(batch.grad, jax.tree.map(lambda g: g.mean(0), per.grad), rtol=1e-5)
    np.testing.assert_allclose(float(batch.cost), float(per.cost.mean()), rtol=1e-6)
    assert int(batch.n_used) == 3

    # A diverged environment (NaN state) gets a zero gradient and is flagged invalid.
    broken = drawn.replace(qpos=drawn.qpos.at[2].set(jnp.nan))
    bad = per_env(task.model, broken, params)
    np.testing.assert_array_equal(np.asarray(bad.valid), [True, True, False])
    np.testing.assert_array_equal(np.asarray(bad.grad.weights[2]), 0.0)
    chex.assert_trees_all_close(bad.grad.weights[:2], per.grad.weights[:2])


def test_learner_compiles_once_lowers_the_cost_and_switches_with_pi2():
    # A cost function that may be traced once: one program for every update.
    tasks.register("grad_toy_once", **{**TOY, "cost": chex.assert_max_traces(toy_cost, n=1)})
    task = tasks.load("grad_toy_once")
    params = task.demonstration(task.model).params
    grad = gradients.learner(task, optax.adam(0.05), n_envs=2, with_key=True)

    def run(lrn, n):
        state = lrn.init(params)
        key = jax.random.key(0)
        curve = []
        for _ in range(n):
            key, sub = jax.random.split(key)
            state, info = lrn.update(state, sub)
            curve.append(float(info.noiseless_cost))
        return state, info, curve

    state, info, curve = run(grad, 40)
    assert int(state.count) == 40 and int(info.n_used) == 2
    chex.assert_shape(info.costs, (2,))
    assert curve[-1] < 0.2 * curve[0], curve
    assert jnp.all(state.params.start == params.start)  # held

    # The same loop runs PI²: only the learner line differs.
    config = pi2.PI2Config(DMP, task.config.n_steps, 0.01, n_rollouts=4, noise_std=(5.0,))
    toy_pi2 = tasks.load("grad_toy")
    lrn = pi2.learner(config, tasks.pi2_rollouts(toy_pi2), noiseless=True)
    _, info_pi2, curve_pi2 = run(lrn, 2)
    assert np.isfinite(curve_pi2).all() and int(info_pi2.n_valid) == 4


class ToyPolicy(NamedTuple):
    motion: dmp.DMPParams
    stiffness: jax.Array  # a factor on kp, not a DMP field: held


def test_a_policy_holding_dmps_is_differentiated_in_its_dmp_fields():
    tasks.register(
        "grad_toy_policy",
        **{
            **TOY,
            "rollout": lambda c, m, s, p: toy_rollout(
                dataclasses.replace(c, kp=60.0), m, s, p.motion
            ),
        },
    )
    task = tasks.load("grad_toy_policy")
    plain = tasks.load("grad_toy")
    params = plain.demonstration(plain.model).params
    policy = ToyPolicy(params, jnp.ones(()))
    state = plain.reset(plain.model, jax.random.key(0))

    def both(policy, params):
        g = gradients.value_and_grad(task)(task.model, state, policy)
        return g, gradients.value_and_grad(plain)(plain.model, state, params)

    g, want = jax.jit(both).lower(policy, params).compile(FAST_COMPILE)(policy, params)
    assert float(g.grad.stiffness) == 0.0
    chex.assert_trees_all_close(g.grad.motion, want.grad, rtol=1e-6)
    assert float(jnp.abs(want.grad.weights).max()) > 0


def test_bad_input_is_refused_before_tracing():
    tasks.register("grad_toy_native", **TOY, native=True)
    native = tasks.load("grad_toy_native")
    with pytest.raises(ValueError, match="native"):
        gradients.value_and_grad(native)
    with pytest.raises(ValueError, match="native"):
        gradients.learner(native)
    task = tasks.load("grad_toy")
    params = task.demonstration(task.model).params
    with pytest.raises(ValueError, match="wrt"):
        gradients.value_and_grad(task, wrt=("start",))
    with pytest.raises(ValueError, match="wrt"):
        gradients.value_and_grad(task, wrt="weights")
    with pytest.raises(ValueError, match="mode"):
        gradients.learner(task, mode="backward")
    with pytest.raises(ValueError, match="n_envs"):
        gradients.learner(task, n_envs=0)
    with pytest.raises(ValueError, match="params"):
        gradients.learner(task).init({"weights": params.weights})
    with pytest.raises(ValueError, match="task"):
        gradients.value_and_grad("grad_toy")
    state = task.reset(task.model, jax.random.key(0))
    with pytest.raises(ValueError, match="model"):  # the solver's while_loop is still there
        gradients.value_and_grad(task, mode="reverse")(
            task.model.replace(opt=task.model.opt.replace(iterations=4)), state, params
        )
    with pytest.raises(ValueError, match="key"):
        gradients.batch_value_and_grad(task, params, None, 2)


def test_via_reach_config():
    from jaxasm.sim.tasks import via_reach

    config = via_reach.default_config()
    assert (config.n_steps, config.dt, config.via_step) == (150, 0.004, 75)
    assert config.dmp_config.n_dims == 3 and "via_reach" in tasks.names()
    with pytest.raises(ValueError, match="t_via"):
        via_reach.ViaReachConfig(n_steps=20)  # the via point at 0.3 s is past 0.08 s
    with pytest.raises(ValueError, match="via"):
        via_reach.ViaReachConfig(via=(0.1, 0.0))
    with pytest.raises(ValueError, match="n_basis"):
        via_reach.ViaReachConfig(n_basis=0)


@pytest.mark.slow
def test_via_reach_forward_gradient_matches_central_differences_in_float64():
    """Forward mode through the arm's DMP, operational-space controller and MJX (20 steps)."""
    from jaxasm.sim.tasks import via_reach

    with jax.enable_x64(True):
        task = tasks.load("via_reach", n_steps=20, t_via=0.06, n_basis=4)
        state = via_reach.home_state(task.mj_model, task.model)
        params = jax.tree.map(jnp.asarray, task.demonstration(task.model).params)
        wrt = ("weights", "goal")
        fd, _ = central_differences(task, task.model, state, params, wrt, 1e-4)
        fn = gradients.value_and_grad(task, wrt=wrt)
        g = (
            jax.jit(fn)
            .lower(task.model, state, params)
            .compile(FAST_COMPILE)(task.model, state, params)
        )
        ad = ravel_pytree({f: getattr(g.grad, f) for f in wrt})[0]  # in float64, inside x64
    assert bool(g.valid) and bool(g.finite)
    scale = float(np.max(np.abs(fd)))
    assert scale > 1.0
    # MJX's solver stops at its tolerance, so forward mode differentiates the truncated
    # iteration, not the exact constraint solution: measured 2e-3 of the largest component
    # on this task (float64, h = 1e-4 and 1e-3 differences agree to 1e-5). Tolerance 1e-2.
    err = np.max(np.abs(np.asarray(ad) - np.asarray(fd))) / scale
    assert err < 1e-2, (err, np.asarray(ad), np.asarray(fd))
