"""The one PI² learner: a factory that turns any batched rollout function into an update.

optax style: hyper-parameters (the ``PI2Config``) and the rollouts are captured by a factory, and
the result is a pair of pure functions::

    learner = pi2.learner(config, rollouts)   # rollouts(params [K]) -> (costs [K, T], valid [K])
    state = learner.init(params)              # PI2State
    state, info = learner.update(state, key)  # Steps 1-5 of Table 4.1, one jitted program

``rollouts`` receives the K noisy policies of ``pi2.sample`` (``DMPParams`` with weights
[K, D, B], start and goal [K, D] and one shared scalar tau) and returns the immediate costs
phi_t [K, T] (terminal cost added at the last step), a validity mask [K] (e.g. ``~diverged``) and,
optionally, a third element of auxiliary outputs (outcomes, traces) with a leading [K] axis.
Every task of ``jaxasm.sim.tasks`` provides such a function (``tasks.pi2_rollouts``); a plain
function of DMP rollouts works as well (``experiments/pi2_viapoint.py``).

Options:

* ``with_key``: the rollouts take an environment key, ``rollouts(params, key)`` (randomised
  scenes); the update key is split once, ``k_noise, k_env = split(key)``.
* ``noiseless``: the current noise-free policy is rolled out in the same batch (Step 6 of the
  previous update), so ``info.noiseless_cost`` comes at no extra program.
* ``mesh``: a ``jax.sharding.Mesh`` from ``rollout_mesh``; the rollout batch is split over its
  devices (K must divide evenly; the noiseless rollout is run once per device so that K + D
  does). Without it nothing constrains the layout. The mesh may span several processes
  (``jaxasm.distributed``): every process calls ``update`` with the same state and key, samples
  and rolls out only the rows of its own devices, and the reductions over the rollouts run as
  collectives. The new state, ``n_valid`` and the noiseless rollout's outputs come back
  replicated (readable on every process, identical there); ``costs``, ``valid`` and ``aux`` stay
  split over the rollout axis (``jaxasm.distributed.gather`` assembles them).
* ``jit=False`` for rollouts that cannot be traced (MuJoCo's C rollouts on CPU threads):
  sampling and the update stay jitted, the rollouts run in between on the host (one process
  only: a mesh over several processes is refused).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxasm.dmp.config import DMPParams
from jaxasm.pi2.algorithm import init, sample, update_with_info
from jaxasm.pi2.config import PI2Config, PI2State
from jaxasm.pi2.sharding import batch_sharding, replicated, spans_processes


class LearnerInfo(NamedTuple):
    """What one learner update reports (leaves are arrays; vmapped/stacked by the caller).

    Attributes:
        costs: [K] total state cost of each noisy rollout (sum over t of ``rollouts``' costs;
            PI²'s control cost, added inside ``update``, is not included).
        valid: [K] which noisy rollouts entered the update (valid and with finite costs).
        n_valid: [] how many did.
        aux: the rollouts' auxiliary output for the K noisy rollouts (None if there is none).
        noiseless_cost: [] total cost of the noise-free policy the update started from (NaN
            unless ``noiseless``).
        noiseless_valid: [] whether that rollout was valid (False unless ``noiseless``).
        noiseless_aux: its auxiliary output, leaves without the K axis (None unless
            ``noiseless`` and the rollouts return one).
    """

    costs: jax.Array
    valid: jax.Array
    n_valid: jax.Array
    aux: Any
    noiseless_cost: jax.Array
    noiseless_valid: jax.Array
    noiseless_aux: Any


class Learner(NamedTuple):
    """A PI² learner: ``init(params) -> PI2State``, ``update(state, key) -> (state, info)``."""

    init: Callable[[DMPParams], PI2State]
    update: Callable[[PI2State, jax.Array], tuple[PI2State, LearnerInfo]]


def _split_output(out):
    if not isinstance(out, tuple) or len(out) not in (2, 3):
        raise ValueError(
            "rollouts must return (costs [K, T], valid [K]) or (costs, valid, aux), got "
            f"{type(out).__name__}"
        )
    costs, valid = out[0], out[1]
    return costs, valid, out[2] if len(out) == 3 else None


def prepend_policy(params: DMPParams, batch: DMPParams, copies: int) -> DMPParams:
    """``batch`` with ``copies`` rows of the unbatched ``params`` in front (scalars shared)."""

    def cat(p, b):
        if b is None or np.ndim(b) == 0:
            return b
        return jnp.concatenate([jnp.broadcast_to(p, (copies, *jnp.shape(p))).astype(b.dtype), b])

    return jax.tree.map(cat, params, batch, is_leaf=lambda x: x is None)


def learner(
    config: PI2Config,
    rollouts: Callable,
    *,
    with_key: bool = False,
    noiseless: bool = False,
    mesh=None,
    transform=None,
    jit: bool = True,
) -> Learner:
    """Build the PI² learner of Table 4.1 around a batched rollout function.

    Args:
        config: PI² settings (K = ``config.n_rollouts``; ``n_steps`` and ``dt`` fix g_t).
        rollouts: ``rollouts(noisy_params [K']) -> (costs [K', T], valid [K'][, aux])``, or with
            ``with_key`` ``rollouts(noisy_params, key)``. K' = K, or K + D with ``noiseless``
            (D = 1, or the mesh's device count). Must be traceable unless ``jit=False``.
        with_key: pass an environment key to ``rollouts`` (see the module docstring).
        noiseless: roll out the noise-free policy in the same batch and report its cost.
        mesh: optional ``Mesh`` (``pi2.rollout_mesh``) to split the rollouts over.
        transform: optional static ``eps [K, D, B] -> [K, D, B]`` applied to the exploration
            noise (``pi2.sample``).
        jit: compile the whole update (sampling, rollouts, Steps 2-5) as one program; False
            runs ``rollouts`` eagerly between the jitted sampling and update.

    Returns:
        ``Learner(init, update)``. With ``jit`` the update is ``jax.jit``-wrapped, so
        ``learner.update.lower(state, key).compile(options)`` gives a compiled one.

    Raises:
        ValueError: K not divisible by the mesh's device count (all processes' devices), or
            ``jit=False`` with a mesh over several processes.
    """
    n_devices = 1 if mesh is None else mesh.devices.size
    if config.n_rollouts % n_devices:
        raise ValueError(
            f"config.n_rollouts ({config.n_rollouts}) must be divisible by the {n_devices} "
            "devices of mesh"
        )
    if mesh is not None and not jit and spans_processes(mesh):
        raise ValueError(
            "jit=False (host rollouts) needs a mesh of one process's devices; this mesh spans "
            "several processes (jaxasm.distributed), whose rows a host function cannot read"
        )
    copies = n_devices if noiseless else 0

    def run_rollouts(state, noisy, key):
        batch = prepend_policy(state.params, noisy, copies) if copies else noisy
        if mesh is not None and jit:
            batch = jax.tree.map(
                lambda x: (
                    x
                    if np.ndim(x) == 0
                    else jax.lax.with_sharding_constraint(x, batch_sharding(mesh, np.ndim(x)))
                ),
                batch,
            )
        out = rollouts(batch, key) if with_key else rollouts(batch)
        return _split_output(out)

    def finish(state, eps, costs, valid, aux):
        k = copies
        check = np.shape(costs)
        if len(check) != 2 or check[0] != config.n_rollouts + k:
            raise ValueError(
                f"rollouts returned costs of shape {check}; expected "
                f"({config.n_rollouts + k}, {config.n_steps})"
            )
        costs, valid = jnp.asarray(costs), jnp.asarray(valid, bool)
        new, info = update_with_info(config, state, eps, costs[k:], valid[k:])
        totals = costs.sum(-1)
        if mesh is None:
            pin = lambda x: x  # noqa: E731
        else:
            # Every process ends with the same policy: what is reduced over the rollouts (and
            # the one noiseless row) is pinned replicated, whatever layout XLA would pick.
            pin = lambda x: jax.lax.with_sharding_constraint(x, replicated(mesh))  # noqa: E731
        head = lambda a: pin(a[0])  # noqa: E731
        tail = lambda a: a[k:]  # noqa: E731
        nan = jnp.full((), jnp.nan, totals.dtype)
        noiseless_cost = head(totals) if k else nan
        return jax.tree.map(pin, new), LearnerInfo(
            costs=totals[k:],
            valid=info.cost_to_go[:, 0] < jnp.inf,
            n_valid=pin(info.n_valid),
            aux=None if aux is None else jax.tree.map(tail, aux),
            noiseless_cost=noiseless_cost,
            noiseless_valid=(
                (head(valid) & jnp.isfinite(noiseless_cost)) if k else jnp.zeros((), bool)
            ),
            noiseless_aux=None if (aux is None or not k) else jax.tree.map(head, aux),
        )

    def keys(key):
        if with_key:
            return jax.random.split(key)
        return key, None

    if jit:

        @jax.jit
        def update(state: PI2State, key: jax.Array):
            k_noise, k_env = keys(key)
            noisy, eps = sample(config, state, k_noise, transform=transform, mesh=mesh)
            costs, valid, aux = run_rollouts(state, noisy, k_env)
            return finish(state, eps, costs, valid, aux)

    else:
        finish_jit = jax.jit(finish)

        def update(state: PI2State, key: jax.Array):
            k_noise, k_env = keys(key)
            noisy, eps = sample(config, state, k_noise, transform=transform, mesh=mesh)
            costs, valid, aux = run_rollouts(state, noisy, k_env)
            return finish_jit(state, eps, costs, valid, aux)

    return Learner(init=functools.partial(init, config), update=update)
