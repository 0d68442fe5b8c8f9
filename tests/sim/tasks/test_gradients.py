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

    v = gradients.random_direction(jax.random.key(1), params)
    direction = ToyPolicy(v, jnp.zeros(()))

    def both(policy, params):
        g = gradients.value_and_grad(task)(task.model, state, policy)
        check = gradients.directional_check(task, task.model, state, policy, direction, 1e-3)
        return g, gradients.value_and_grad(plain)(plain.model, state, params), check

    g, want, (ad, _) = jax.jit(both).lower(policy, params).compile(FAST_COMPILE)(policy, params)
    assert float(g.grad.stiffness) == 0.0
    chex.assert_trees_all_close(g.grad.motion, want.grad, rtol=1e-6)
    dot = jnp.sum(want.grad.weights * v.weights) + jnp.sum(want.grad.goal * v.goal)
    np.testing.assert_allclose(float(ad), float(dot), rtol=1e-5)  # the jvp of the policy
    assert float(jnp.abs(want.grad.weights).max()) > 0


def test_random_direction_scales_each_dimension_and_leaves_other_fields_zero():
    params = dmp.DMPParams(
        jnp.zeros((2, 400)), jnp.zeros(2), jnp.zeros(2), jnp.asarray(1.0, jnp.float32)
    )
    v = gradients.random_direction(jax.random.key(0), params, jnp.array([0.1, 2.0]))
    np.testing.assert_array_equal(np.asarray(v.start), 0.0)
    np.testing.assert_array_equal(np.asarray(v.tau), 0.0)
    # 400 draws per row: the sample std is within 4 standard errors (14 %) of the asked one.
    np.testing.assert_allclose(np.std(np.asarray(v.weights), axis=1), [0.1, 2.0], rtol=0.15)
    np.testing.assert_allclose(np.abs(np.asarray(v.goal)) > 0, True)
    assert v.weights.dtype == params.weights.dtype
    w = gradients.random_direction(jax.random.key(0), params, 0.5, wrt=("tau",))
    assert float(w.tau) != 0.0 and not np.any(np.asarray(w.weights))
    with pytest.raises(ValueError, match="std"):
        gradients.random_direction(jax.random.key(0), params, jnp.ones(3))
    with pytest.raises(ValueError, match="wrt"):
        gradients.random_direction(jax.random.key(0), params, wrt=("start",))
    with pytest.raises(ValueError, match="params"):
        gradients.random_direction(jax.random.key(0), {"weights": params.weights})


def test_directional_check_is_the_jvp_and_central_differences_at_each_step():
    with jax.enable_x64(True):
        task = tasks.load("grad_toy")
        params = jax.tree.map(jnp.asarray, task.demonstration(task.model).params)
        state = task.reset(task.model, jax.random.key(1))
        v = gradients.random_direction(jax.random.key(2), params, 1.0)
        steps = jnp.array([1e-2, 1e-6])
        check = jax.jit(lambda m, s, p, d, h: gradients.directional_check(task, m, s, p, d, h))
        ad, fd = check(task.model, state, params, v, steps)
        g = jax.jit(gradients.value_and_grad(task))(task.model, state, params)
        want = float(jnp.sum(g.grad.weights * v.weights) + jnp.sum(g.grad.goal * v.goal))
        np.testing.assert_allclose(float(ad), want, rtol=1e-10)
        assert fd.shape == (2,)
        # The toy's cost is smooth: at 1e-6 the difference is the derivative (rounding ~1e-10
        # relative), at 1e-2 the truncation error h^2 J''' / 6 shows but stays small.
        np.testing.assert_allclose(float(fd[1]), want, rtol=1e-7)
        np.testing.assert_allclose(float(fd[0]), want, rtol=1e-2)
        _, fd1 = gradients.directional_check(task, task.model, state, params, v, 1e-6)
        np.testing.assert_allclose(float(fd1), float(fd[1]), rtol=1e-9)


def test_direction_study_and_its_summary_on_a_smooth_task():
    with jax.enable_x64(True):
        task = tasks.load("grad_toy")
        params = jax.tree.map(jnp.asarray, task.demonstration(task.model).params)
        state = task.reset(task.model, jax.random.key(1))
        steps = (1e-2, 1e-6)

        def study(key, spread):
            return jax.jit(
                lambda s, p, k: gradients.direction_study(
                    task, task.model, s, p, 0.5, k, 3, steps, spread=spread
                )
            )(state, params, key)

        ad, fd, ad_fixed = study(jax.random.key(2), True)
        assert ad.shape == (3,) and fd.shape == (3, 2) and ad_fixed.shape == (3,)
        # Direction 0 at the unmoved start is the first study direction itself.
        v0 = gradients.random_direction(
            jax.random.split(jax.random.split(jax.random.key(2))[0], 3)[0], params, 0.5
        )
        want, _ = gradients.directional_check(task, task.model, state, params, v0, 1e-6)
        np.testing.assert_allclose(float(ad[0]), float(want), rtol=1e-10)
        _, _, none = study(jax.random.key(2), False)
        assert none.shape == (0,)
    out = gradients.study_summary(ad, fd, ad_fixed, steps)
    # The toy's cost is smooth: every difference has AD's sign and finds it at 1e-6.
    assert out["sign_agreement"] == 1.0 and out["exact_fraction"] == 1.0
    assert out["zero_fraction"] == 0.0 and 0.0 <= out["rel_spread"] < 1.0
    with pytest.raises(ValueError, match="exact_step"):
        gradients.study_summary(ad, fd, ad_fixed, steps, exact_step=1e-4)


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


@pytest.mark.slow
def test_pour_transport_forward_gradient_matches_central_differences_in_float64():
    """Forward mode through the pour's grasp and transport (the bottle held in the closed hand,
    carried by the pour DMP; the phases after it cut to one control step) along random
    directions of the pour DMP's weights."""
    from jaxasm.sim.tasks import pour

    with jax.enable_x64(True):
        task = tasks.load("pour", t_hold=0.0, t_upright=0.004, t_place=0.004, t_release=0.0)
        state = task.reset(task.model, jax.random.key(0))
        params = jax.tree.map(jnp.asarray, task.demonstration(task.model).params)
        assert params.position.weights.dtype == jnp.float64
        segment = pour.SEGMENTS.index("pour")

        def direction(key):
            z = jax.tree.map(jnp.zeros_like, params)
            w = 0.01 * jax.random.normal(key, params.position.weights.shape[1:], jnp.float64)
            weights = z.position.weights.at[segment].set(w)
            return z._replace(position=z.position._replace(weights=weights))

        dirs = jax.vmap(direction)(jax.random.split(jax.random.key(1), 2))

        def check(v):
            return gradients.directional_check(task, task.model, state, params, v, 1e-6)

        ad, fd = jax.jit(jax.vmap(check)).lower(dirs).compile(FAST_COMPILE)(dirs)
    ad, fd = np.asarray(ad), np.asarray(fd)
    assert np.all(np.abs(ad) > 0)
    # Measured 6e-6 to 3e-5 of |AD| at h = 1e-6 (the grasp's contacts make J piecewise smooth:
    # at h = 1e-4 one contact event in J moved every difference by 0.02); tolerance 1e-3.
    np.testing.assert_allclose(fd, ad, rtol=1e-3)


@pytest.mark.slow
def test_via_reach_reverse_mode_equals_forward_mode_beside_the_bottle(monkeypatch):
    """Reverse mode through the arm scene with the pour's bottle at its place, where MJX's
    capsule-cylinder contact search ran into its cylinder-SDF gradient's NaN (``jaxasm.sim._mjx``
    repairs it): finite, and the forward-mode gradient to float64 rounding."""
    from jaxasm.sim import _mjx
    from jaxasm.sim.tasks import via_reach

    if not _mjx.CYLINDER_GRAD_FIXED:
        pytest.skip("another MJX version: the repair is not installed")
    monkeypatch.setattr(via_reach, "BOTTLE_SHIFT", 0.0)
    with jax.enable_x64(True):
        task = tasks.load("via_reach", n_steps=20, t_via=0.06, n_basis=4)
        state = via_reach.home_state(task.mj_model, task.model)
        params = jax.tree.map(jnp.asarray, task.demonstration(task.model).params)
        model = gradients.reverse_mode_model(task.model)
        grads = []
        for mode in ("reverse", "forward"):
            fn = jax.jit(gradients.value_and_grad(task, mode=mode))
            g = fn.lower(model, state, params).compile(FAST_COMPILE)(model, state, params)
            assert bool(g.valid) and bool(g.finite), mode
            grads.append(ravel_pytree({f: getattr(g.grad, f) for f in ("weights", "goal")})[0])
    rev, fwd = (np.asarray(x) for x in grads)
    np.testing.assert_allclose(rev, fwd, rtol=0, atol=1e-9 * np.max(np.abs(fwd)))
