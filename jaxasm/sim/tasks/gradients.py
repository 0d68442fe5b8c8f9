"""Differentiable rollouts: gradients of a task's total cost through DMP, controller and MJX.

For any registered, traceable task whose policy is a ``dmp.DMPParams`` (or a policy pytree
holding some, e.g. the pour's four stacked DMPs: every ``DMPParams`` in it counts), the total
cost

    J(theta) = sum_t phi_t(theta),    (costs, valid) = cost(config, model, rollout(..., theta)),

(the immediate costs of Table 4.1's convention, terminal cost at the last step; PI²'s control
cost is not part of J) is differentiated with respect to the DMP fields in ``wrt`` (``weights``
theta of Eq. 3.3 and ``goal`` g by default; ``tau`` may be added, ``start`` stays where the
robot is) through the DMP step (Eq. 3.5), the controller step (Eq. 5.6-5.10) and MJX's physics
steps. ``jax.vmap`` batches it over environments (``batch_value_and_grad``), and ``learner``
wraps an optax optimiser around it with the PI² learner's interface::

    lrn = pi2.learner(config, tasks.pi2_rollouts(task), noiseless=True)     # PI² (Table 4.1)
    lrn = gradients.learner(task, optax.adam(1e-2))                         # first order
    state = lrn.init(params); state, info = lrn.update(state, key)          # either

Two ways to differentiate (``mode``), measured on MuJoCo 4.0.1 / MJX with jax 0.10.2:

* ``"forward"`` (default): ``jax.jacfwd``, one tangent per differentiated parameter (33 for the
  via-point reach's 3 x 10 weights and goal). MJX's constraint solver runs its own
  ``lax.while_loop`` until its tolerance, which forward mode differentiates as it is: the
  derivative of the iterations the simulator PI² samples actually runs, not of the exact
  constraint solution. On the via-point reach (float64) it agreed with central differences to
  2e-3 of the largest component at 20 steps and to a median 7e-4 along random directions at 100
  steps (``experiments/gradient_vs_pi2``).
* ``"reverse"``: ``jax.value_and_grad``. Reverse mode cannot pass a ``while_loop`` with a
  data-dependent stop, and MJX's solver only skips it when ``opt.iterations == 1`` (its line
  search is already a fixed-length scan), so the model is switched to one Newton iteration
  (``reverse_mode_model``; warm-started, it moved the via-point reach's hand by < 1e-7 m over
  20 steps). Through the arm scenes it used to return NaN: MJX's cylinder-SDF gradient takes
  ``sqrt(0)`` in a branch it discards, which reverse mode turns into 0 * inf for every hand
  capsule near the pour's bottle; jaxasm's MJX wrappers (``sim/_mjx.py``) repair it on import
  (``cylinder_grad_fixed``). With it the via-point reach with the bottle at its place (20
  steps, float64) gives the forward-mode gradient to 1e-13 relative. Compiling it took 2.5-6 min
  on a 2-core CPU even for 2-20 steps (forward mode: 1.5 min), so forward mode stays the default.

Per task, measured (README's status table has the numbers): the free-space ``via_reach`` is
differentiable in practice; the pool stroke's Eq. (4.5) has an exactly zero gradient wherever the
ball misses the scan line (its cost is capped there); where it reaches the line, and in the box
flip, forward mode is the exact derivative of the simulated cost (central differences at tiny
steps find it), but the cost is so rough at the scale of any exploration step that the derivative
often does not even give the sign of the cost change (``random_direction`` and
``directional_check`` make that measurement for any task).

Invalid rollouts (diverged, non-finite cost) get a zero gradient and are left out of the mean;
a non-finite gradient of a valid rollout is reported (``finite``) and zeroed the same way.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.flatten_util import ravel_pytree
from mujoco import mjx

from jaxasm.dmp.config import DMPParams
from jaxasm.sim.tasks.base import Task, batch_environments

MODES = ("forward", "reverse")
FIELDS = ("weights", "goal", "tau")


class Gradient(NamedTuple):
    """One environment's (or a batch mean's) cost and gradient.

    Attributes:
        cost: [] total cost J (sum over t of the task's costs).
        grad: dJ/dtheta, shaped like the policy (zeros in the fields not in ``wrt`` and outside
            the ``DMPParams``, and where the rollout was invalid or the gradient not finite).
        valid: [] bool, the rollout did not diverge and its costs are finite.
        finite: [] bool, the gradient is finite (False: it was zeroed).
        outcome: the task's outcome of the rollout.
    """

    cost: jax.Array
    grad: DMPParams
    valid: jax.Array
    finite: jax.Array
    outcome: Any


def check_task(task: Task, params=None, *, wrt=("weights", "goal"), mode: str = "forward"):
    """Raise ``ValueError`` (before tracing) unless ``task`` can be differentiated here.

    Args:
        task: a loaded ``Task``: not ``native`` (host NumPy is not traceable).
        params: optional policy: a ``dmp.DMPParams`` or a pytree holding at least one (a policy
            without any is refused).
        wrt: non-empty tuple of ``DMPParams`` fields among ``weights``, ``goal``, ``tau``.
        mode: ``"forward"`` or ``"reverse"``.
    """
    if not isinstance(task, Task):
        raise ValueError(f"task must be a loaded tasks.Task, got {type(task).__name__}")
    if task.native:
        raise ValueError(
            f"task {task.name!r} is native (host NumPy/MuJoCo): its rollouts cannot be traced "
            "or differentiated"
        )
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    check_wrt(wrt)
    if params is not None and not dmp_parts(params):
        raise ValueError(
            f"params must be dmp.DMPParams or a policy pytree holding some (task {task.name!r} "
            f"got {type(params).__name__} without any): gradients are taken with respect to "
            "DMP weights, goal and tau"
        )


def check_wrt(wrt) -> None:
    """Raise ``ValueError`` unless ``wrt`` is a non-empty tuple of ``FIELDS``."""
    if isinstance(wrt, str) or not wrt or any(f not in FIELDS for f in wrt):
        raise ValueError(f"wrt must be a non-empty tuple of fields among {FIELDS}, got {wrt!r}")


def _is_dmp(x) -> bool:
    return isinstance(x, DMPParams)


def dmp_parts(params) -> list[DMPParams]:
    """The ``DMPParams`` inside a policy pytree (``[params]`` for a plain ``DMPParams``)."""
    return [x for x in jax.tree.leaves(params, is_leaf=_is_dmp) if _is_dmp(x)]


def split_policy(params, wrt):
    """``(chosen, rebuild)``: the ``wrt`` fields of every ``DMPParams`` in ``params`` (a list of
    dicts, the pytree that is differentiated and optimised) and ``rebuild(chosen) -> params``
    with those fields replaced (everything else of the policy kept)."""
    leaves, treedef = jax.tree.flatten(params, is_leaf=_is_dmp)
    where = [i for i, x in enumerate(leaves) if _is_dmp(x)]
    chosen = [{f: getattr(leaves[i], f) for f in wrt} for i in where]

    def rebuild(new):
        out = list(leaves)
        for i, fields in zip(where, new):
            out[i] = leaves[i]._replace(**fields)
        return jax.tree.unflatten(treedef, out)

    return chosen, rebuild


def reverse_mode_model(model, iterations: int = 1):
    """``model`` with every ``mjx.Model`` in it set to ``iterations`` solver iterations.

    With ``opt.iterations == 1`` MJX runs its Newton/CG step without the ``while_loop`` that
    reverse-mode differentiation cannot pass (``mujoco/mjx/_src/solver.py``: ``solve``).
    """
    return jax.tree.map(
        lambda m: (
            m.replace(opt=m.opt.replace(iterations=iterations)) if isinstance(m, mjx.Model) else m
        ),
        model,
        is_leaf=lambda x: isinstance(x, mjx.Model),
    )


def _solver_iterations(model) -> list[int]:
    leaves = jax.tree.leaves(model, is_leaf=lambda x: isinstance(x, mjx.Model))
    return [int(m.opt.iterations) for m in leaves if isinstance(m, mjx.Model)]


def total_cost(task: Task, model, state, params: DMPParams):
    """``(J [], (valid [], outcome))`` of one rollout: the sum of ``task.cost``'s costs [T]."""
    trace = task.rollout(model, state, params)
    costs, valid = task.cost(model, trace)
    valid = valid & ~trace.diverged & jnp.all(jnp.isfinite(costs))
    return jnp.sum(costs), (valid, task.outcome(model, trace))


def value_and_grad(
    task: Task, *, wrt=("weights", "goal"), mode: str = "forward"
) -> Callable[..., Gradient]:
    """``fn(model, state, params) -> Gradient`` of one environment (pure; jit and vmap it).

    Args:
        task: a loaded, traceable task whose policies hold ``DMPParams`` (``check_task``).
        wrt: the ``DMPParams`` fields to differentiate (the others, and the rest of the
            policy, are held).
        mode: ``"forward"`` (``jax.jacfwd``) or ``"reverse"`` (``jax.value_and_grad``; give it a
            ``reverse_mode_model``: a model whose solver iterates more than once is refused).

    Returns:
        ``fn(model, state, params)``; ``params`` one unbatched policy.
    """
    check_task(task, wrt=wrt, mode=mode)
    wrt = tuple(wrt)

    def fn(model, state, params):
        check_task(task, params, wrt=wrt, mode=mode)
        if mode == "reverse" and any(n != 1 for n in _solver_iterations(model)):
            raise ValueError(
                "model: reverse mode needs MJX's solver at opt.iterations == 1 (its while_loop "
                "is not reverse-differentiable); pass gradients.reverse_mode_model(model), or "
                "use mode='forward'"
            )
        chosen, rebuild = split_policy(params, wrt)
        flat, unravel = ravel_pytree(chosen)

        def j(vec):
            return total_cost(task, model, state, rebuild(unravel(vec)))

        if mode == "forward":
            # One tangent per parameter (vmapped jvp); the primal, with J in the aux output,
            # is computed once, outside the tangent batch.
            def with_value(vec):
                cost, aux = j(vec)
                return cost, (cost, aux)

            g, (cost, aux) = jax.jacfwd(with_value, has_aux=True)(flat)
        else:
            (cost, aux), g = jax.value_and_grad(j, has_aux=True)(flat)
        valid, out = aux
        finite = jnp.all(jnp.isfinite(g))
        g = jnp.where(valid & finite, g, jnp.zeros_like(g))
        grads = split_policy(jax.tree.map(jnp.zeros_like, params), wrt)[1](unravel(g))
        return Gradient(cost, grads, valid, finite, out)

    return fn


class BatchGradient(NamedTuple):
    """``batch_value_and_grad``'s result over E environments.

    Attributes:
        cost: [] mean J over the valid environments (NaN if none).
        grad: the mean gradient (shaped like the policy) over the valid environments with finite
            gradients (zeros if none).
        costs: [E] J per environment.
        valid: [E] valid rollouts; finite: [E] finite gradients.
        n_used: [] environments that entered the mean gradient.
        outcome: the task's outcomes, leaves [E].
    """

    cost: jax.Array
    grad: DMPParams
    costs: jax.Array
    valid: jax.Array
    finite: jax.Array
    n_used: jax.Array
    outcome: Any


def batch_value_and_grad(
    task: Task,
    params: DMPParams,
    key: jax.Array | None,
    n_envs: int,
    *,
    wrt=("weights", "goal"),
    mode: str = "forward",
    model=None,
    state=None,
    randomize: bool = True,
) -> BatchGradient:
    """Mean cost and gradient of one policy over ``n_envs`` environments (pure; jit it).

    The environments are drawn from ``key`` exactly as ``tasks.batch_rollouts`` draws them
    (``batch_environments``: randomised models if the task has a randomisation, reset noise),
    or all start from ``state`` on ``model`` (then ``key`` is unused).

    Args:
        task: a loaded, traceable task (``check_task``).
        params: one policy (no batch axis).
        key: environment key, or None with ``state``.
        n_envs: environments E (positive int).
        wrt, mode: as in ``value_and_grad``.
        model: the traced model (default ``task.model``; ``reverse_mode_model`` of it for
            ``mode="reverse"``).
        state: optional single start state shared by every environment.
        randomize: randomise each environment's model.
    """
    check_task(task, params, wrt=wrt, mode=mode)
    if isinstance(n_envs, bool) or not isinstance(n_envs, int) or n_envs < 1:
        raise ValueError(f"n_envs must be a positive int, got {n_envs!r}")
    model = task.model if model is None else model
    fn = value_and_grad(task, wrt=wrt, mode=mode)
    if state is not None:
        states = jax.tree.map(lambda x: jnp.broadcast_to(x, (n_envs, *jnp.shape(x))), state)
        in_axes = None
    else:
        if key is None:
            raise ValueError("key: batch_value_and_grad needs a key or a state")
        model, in_axes, states = batch_environments(task, model, key, n_envs, randomize=randomize)
    g = jax.vmap(fn, in_axes=(in_axes, 0, None))(model, states, params)
    chex.assert_shape(g.cost, (n_envs,))
    used = g.valid & g.finite
    n_used = jnp.sum(used)
    n_valid = jnp.sum(g.valid)
    cost = jnp.sum(jnp.where(g.valid, g.cost, 0.0)) / jnp.maximum(n_valid, 1)
    cost = jnp.where(n_valid > 0, cost, jnp.nan)
    grad = jax.tree.map(lambda x: jnp.sum(x, axis=0) / jnp.maximum(n_used, 1), g.grad)
    return BatchGradient(cost, grad, g.cost, g.valid, g.finite, n_used, g.outcome)


class GradientState(NamedTuple):
    """State of the first-order learner.

    Attributes:
        params: the current policy (as ``PI2State.params``): a ``DMPParams`` or a policy
            pytree holding some.
        opt_state: the optax optimiser's state, over the differentiated fields
            (``split_policy(params, wrt)[0]``).
        count: [] int32, updates done.
    """

    params: DMPParams
    opt_state: Any
    count: jax.Array


class GradientInfo(NamedTuple):
    """What one first-order update reports (the fields of ``pi2.LearnerInfo``, plus two).

    Attributes:
        costs: [E] total cost J of each environment's rollout of the current policy.
        valid: [E] which rollouts were valid.
        n_valid: [] how many were.
        aux: the task's outcomes, leaves [E].
        noiseless_cost: [] mean J of the policy the update started from (there is no noise:
            it is the policy itself, as PI²'s noiseless rollout).
        noiseless_valid: [] at least one valid rollout.
        noiseless_aux: the outcome of environment 0 (leaves without the E axis).
        grad_norm: [] global norm of the mean gradient, before the optimiser (clipping).
        n_used: [] environments whose gradient entered the mean (valid and finite).
    """

    costs: jax.Array
    valid: jax.Array
    n_valid: jax.Array
    aux: Any
    noiseless_cost: jax.Array
    noiseless_valid: jax.Array
    noiseless_aux: Any
    grad_norm: jax.Array
    n_used: jax.Array


class GradientLearner(NamedTuple):
    """``init(params) -> GradientState``, ``update(state, key) -> (state, GradientInfo)``."""

    init: Callable[[DMPParams], GradientState]
    update: Callable[[GradientState, jax.Array], tuple[GradientState, GradientInfo]]


def default_optimizer(learning_rate: float = 1e-2, max_norm: float = 100.0):
    """``optax.chain(clip_by_global_norm(max_norm), adam(learning_rate))``."""
    return optax.chain(optax.clip_by_global_norm(max_norm), optax.adam(learning_rate))


def learner(
    task: Task,
    optimizer: optax.GradientTransformation | None = None,
    *,
    n_envs: int = 1,
    with_key: bool = False,
    wrt=("weights", "goal"),
    mode: str = "forward",
    model=None,
    state=None,
    randomize: bool = True,
    jit: bool = True,
) -> GradientLearner:
    """A first-order learner with the PI² learner's interface (``pi2.learner``).

    Each ``update(state, key)`` rolls the current policy out in ``n_envs`` environments,
    differentiates the mean total cost (``batch_value_and_grad``) and applies ``optimizer``
    (default ``default_optimizer()``: Adam behind global-norm clipping). When no environment
    gave a usable gradient the policy is kept (the optimiser state still advances).

    Args:
        task: a loaded, traceable task whose policies hold ``DMPParams``.
        optimizer: an ``optax.GradientTransformation``.
        n_envs: environments per update.
        with_key: draw the environments from the update's key (randomised scenes, one new set
            per update); without, every update uses ``state`` or the task's nominal one
            (``reset`` with ``key(0)``) and ``key`` is unused, as in ``pi2.learner``.
        wrt, mode: as in ``value_and_grad`` (``mode="reverse"`` switches the model to
            ``reverse_mode_model``).
        model: the traced model (default ``task.model``).
        state: optional start state (default: ``reset`` with ``key(0)``, inside the program).
        randomize: randomise the models of the drawn environments.
        jit: compile ``update`` (one program).

    Returns:
        ``GradientLearner(init, update)``.
    """
    check_task(task, wrt=wrt, mode=mode)
    if isinstance(n_envs, bool) or not isinstance(n_envs, int) or n_envs < 1:
        raise ValueError(f"n_envs must be a positive int, got {n_envs!r}")
    optimizer = default_optimizer() if optimizer is None else optimizer
    base = task.model if model is None else model
    if mode == "reverse":
        base = reverse_mode_model(base)

    def init(params: DMPParams) -> GradientState:
        check_task(task, params, wrt=wrt, mode=mode)
        chosen, _ = split_policy(params, wrt)
        return GradientState(params, optimizer.init(chosen), jnp.zeros((), jnp.int32))

    def update(gstate: GradientState, key: jax.Array):
        if with_key:
            g = batch_value_and_grad(
                task,
                gstate.params,
                key,
                n_envs,
                wrt=wrt,
                mode=mode,
                model=base,
                randomize=randomize,
            )
        else:
            start = task.reset(base, jax.random.key(0)) if state is None else state
            g = batch_value_and_grad(
                task, gstate.params, None, n_envs, wrt=wrt, mode=mode, model=base, state=start
            )
        chosen, rebuild = split_policy(gstate.params, wrt)
        grads, _ = split_policy(g.grad, wrt)
        updates, opt_state = optimizer.update(grads, gstate.opt_state, chosen)
        keep = g.n_used > 0  # no usable gradient: keep the policy
        new = jax.tree.map(lambda p, u: jnp.where(keep, p + u, p).astype(p.dtype), chosen, updates)
        params = rebuild(new)  # the fields not in wrt, and the rest of the policy, stay as is
        info = GradientInfo(
            costs=g.costs,
            valid=g.valid,
            n_valid=jnp.sum(g.valid),
            aux=g.outcome,
            noiseless_cost=g.cost,
            noiseless_valid=jnp.any(g.valid),
            noiseless_aux=jax.tree.map(lambda a: a[0], g.outcome),
            grad_norm=optax.tree.norm(grads),
            n_used=g.n_used,
        )
        return GradientState(params, opt_state, gstate.count + 1), info

    return GradientLearner(init=init, update=jax.jit(update) if jit else update)


def random_direction(key: jax.Array, params: DMPParams, std=1.0, *, wrt=("weights", "goal")):
    """A random direction shaped like ``params``: N(0, std^2) in the ``wrt`` fields, 0 elsewhere.

    Args:
        key: PRNG key.
        params: one ``DMPParams`` (its dtypes are kept).
        std: scalar, or [n_dims] per DMP dimension (e.g. PI²'s exploration std: a weight row
            and the goal of dimension i get ``std[i]``).
        wrt: fields to perturb, among ``weights``, ``goal``, ``tau``.

    Returns:
        ``DMPParams``: the direction ``v`` of ``directional_check``.
    """
    check_wrt(wrt)
    if not isinstance(params, DMPParams):
        raise ValueError(f"params must be dmp.DMPParams, got {type(params).__name__}")
    n_dims = params.goal.shape[-1]
    std = jnp.asarray(std)
    if std.ndim > 1 or std.shape not in ((), (n_dims,)):
        raise ValueError(f"std must be a scalar or [{n_dims}] (one per DMP dimension), got shape "
                         f"{std.shape}")  # fmt: skip
    keys = dict(zip(FIELDS, jax.random.split(key, len(FIELDS))))
    row = std if std.ndim == 0 else std[:, None]
    scale = {"weights": row, "goal": std, "tau": jnp.mean(std)}
    out = {}
    for f in FIELDS:
        x = getattr(params, f)
        noise = jax.random.normal(keys[f], jnp.shape(x), jnp.result_type(x))
        out[f] = (scale[f] * noise).astype(jnp.result_type(x)) if f in wrt else jnp.zeros_like(x)
    return params._replace(**out)


def directional_check(
    task: Task,
    model,
    state,
    params: DMPParams,
    direction: DMPParams,
    step: float,
) -> tuple[jax.Array, jax.Array]:
    """``(dJ/dtheta . v by forward mode, central difference (J(theta+hv) - J(theta-hv)) / 2h)``.

    Pure (jit it, vmap it over states or directions); the two numbers a finite-difference
    gradient check compares, along one direction ``v`` = ``direction`` (shaped like ``params``,
    cast to its dtypes; ``random_direction`` draws one) with step ``h`` = ``step``. ``step``
    may be an array [H] of steps: the difference is then [H], one per step (a step study: on a
    contact task the difference converges to the derivative only below the scale of the
    contact events, ``experiments/gradient_vs_pi2``).
    """
    check_task(task, params)
    direction = jax.tree.map(lambda v, p: jnp.asarray(v, jnp.result_type(p)), direction, params)

    def j(p):
        return total_cost(task, model, state, p)[0]

    def central(h):
        plus = jax.tree.map(lambda p, v: p + h * v, params, direction)
        minus = jax.tree.map(lambda p, v: p - h * v, params, direction)
        return (j(plus) - j(minus)) / (2 * h)

    _, dj = jax.jvp(j, (params,), (direction,))
    step = jnp.asarray(step, jnp.result_type(dmp_parts(params)[0].goal))
    return dj, central(step) if step.ndim == 0 else jax.vmap(central)(step)


def direction_study(task: Task, model, states, params: DMPParams, std, key: jax.Array, n: int,
                    steps: tuple, *, batched: bool = False, spread: bool = True,
                    start_noise: float = 0.02):  # fmt: skip
    """``(ad [n], fd [n, H], ad_fixed [n or 0])``: ``directional_check`` along ``n`` directions
    of ``random_direction(std)`` at ``params`` for each step of ``steps`` [H], and (with
    ``spread``) the forward-mode derivative along direction 0 at ``n`` starts moved by
    ``random_direction(start_noise * std)`` (the gradient's variance), in one batch.

    Pure (jit it with ``n``, ``steps``, ``batched``, ``spread`` static). ``states`` is one state,
    or ``n`` states (leaves [n]) with ``batched``, direction ``i`` and start ``i`` using state
    ``i``. ``study_summary`` reduces the result.
    """
    k_dir, k_start = jax.random.split(key)
    std = jnp.asarray(std)
    dirs = jax.vmap(lambda k: random_direction(k, params, std))(jax.random.split(k_dir, n))
    moves = jax.vmap(lambda k: random_direction(k, params, start_noise * std))(
        jax.random.split(k_start, n)
    )
    tiled = jax.tree.map(lambda p, m: jnp.broadcast_to(p, m.shape), params, moves)
    bases = jax.tree.map(lambda p, m: jnp.concatenate([p, p + m]), tiled, moves)
    both = jax.tree.map(lambda d: jnp.concatenate([d, jnp.broadcast_to(d[0], d.shape)]), dirs)
    if not spread:  # the random directions only
        bases, both = (jax.tree.map(lambda x: x[:n], tree) for tree in (bases, both))
    elif batched:
        states = jax.tree.map(lambda x: jnp.concatenate([x, x]), states)

    def one(s, p, v):
        return directional_check(task, model, s, p, v, jnp.asarray(steps))

    ad, fd = jax.vmap(one, in_axes=(0 if batched else None, 0, 0))(states, bases, both)
    return ad[:n], fd[:n], ad[n:]


def study_summary(ad, fd, ad_fixed, steps, *, sign_step=1e-2, exact_step=1e-6) -> dict:
    """NumPy summary of a ``direction_study``: ``sign_agreement`` (AD and the difference at
    ``sign_step`` of the same sign; None if both are zero everywhere), ``exact_fraction``
    (|AD - FD| <= 1e-3 |AD| at ``exact_step``), ``zero_fraction`` and ``rel_spread`` (std / |mean|
    of ``ad_fixed``; None if its mean is 0), with the arrays. Both steps must be in ``steps``."""
    ad, fd, ad_fixed, steps = np.asarray(ad), np.asarray(fd), np.asarray(ad_fixed), list(steps)
    for name, h in (("sign_step", sign_step), ("exact_step", exact_step)):
        if h not in steps:
            raise ValueError(f"{name} ({h}) must be one of steps {steps}")
    fd_sign, fd_exact = fd[:, steps.index(sign_step)], fd[:, steps.index(exact_step)]
    nonzero = (ad != 0) | (fd_sign != 0)
    mean = abs(np.mean(ad_fixed)) if ad_fixed.size else 0.0
    return dict(
        sign_agreement=float(np.mean(np.sign(ad) == np.sign(fd_sign))) if nonzero.any() else None,
        exact_fraction=float(np.mean(np.abs(ad - fd_exact) <= 1e-3 * np.abs(ad))),
        zero_fraction=float(1 - nonzero.mean()),
        rel_spread=float(np.std(ad_fixed) / mean) if mean > 0 else None,
        ad=ad, fd=fd, ad_fixed_direction=ad_fixed, steps=steps,
    )  # fmt: skip
