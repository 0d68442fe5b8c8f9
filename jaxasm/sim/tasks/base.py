"""The task protocol: what every simulated task provides, the registry, and batched helpers.

A task is a small set of pure functions over a static, hashable config (a frozen dataclass with
its defaults from ``default_config()``), in the style of mujoco_playground's environments:

* ``default_config() -> XConfig``;
* ``load(config) -> (mj_model, model)``: the MuJoCo model and the traced model pytree (an
  ``mjx.Model``, or a task pytree holding one with the task's arrays and static ids);
* ``reset(config, model, key) -> SimState``: one environment (the caller vmaps);
* ``rollout(config, model, state, params) -> Trace``: execute one policy;
* ``cost(config, model, trace) -> (costs [T], valid [])``: per-step cost with the terminal cost
  added at the last step (the ``jaxasm.pi2`` convention), and validity (finite, not diverged);
* ``outcome(config, model, trace) -> XOutcome``: a NamedTuple with ``success`` [] bool and the
  task's own figures;
* ``demonstration(config, model) -> Demonstration``: the demonstrated movement and the policy
  learned from it (the initial skill);
* optional ``randomize(config, model, keys [B]) -> (batched model, in_axes)``: per-rollout
  domain randomisation (playground style).

A task is registered once (``register``) and loaded by name (``load``)::

    from jaxasm.sim import tasks
    task = tasks.load("pool", n_steps=200)           # overrides of default_config()
    state = task.reset(task.model, jax.random.key(0))
    trace = task.rollout(task.model, state, task.demonstration(task.model).params)
    costs, valid = task.cost(task.model, trace)

``pi2_rollouts(task)`` turns any registered task into the batched function ``pi2.learner`` takes.
Tasks marked ``native`` (the calibration simulators, which settle native MuJoCo to rest) run the
same protocol on the host with NumPy: their functions are not traced, and the batched helpers loop.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxasm.pi2.sharding import batch_sharding, replicated


class Trace(NamedTuple):
    """One rollout's record, every time series with a leading [T] axis (vmapped: [B, T, ...]).

    Attributes:
        plan: pytree of [T, ...]: what the policy commanded (DMP positions, adapted plans).
        world: pytree of [T, ...]: the simulated ground truth of the task's objects (what a
            success criterion reads: ball, box roll, flashlight pose, ...).
        sensors: pytree of [T, ...]: what the robot's sensors read (what an associative skill
            memory records: wrist wrench, knuckle torques, pads, servo signals, ...).
        valid: [T] bool, False from the step at which the simulation diverged.
        diverged: [] bool, the rollout diverged (drop it from statistics and updates).
        qpos: [T, nq] the simulated configuration after each step (``None`` where a task does
            not record it): what ``jaxasm.sim.render`` draws. Under ``jit`` a caller that never
            reads it pays nothing (XLA drops unused scan outputs).
    """

    plan: Any
    world: Any
    sensors: Any
    valid: jax.Array
    diverged: jax.Array
    qpos: jax.Array | None = None


class Demonstration(NamedTuple):
    """A task's demonstration and the policy learned from it.

    Attributes:
        trajectory: pytree of demonstrated samples [N, ...] (positions in the task's coordinates).
        dt: sampling period of ``trajectory`` (s).
        params: the policy fitted to it, the input ``rollout`` takes (e.g. ``DMPParams``).
    """

    trajectory: Any
    dt: float
    params: Any


@dataclasses.dataclass(frozen=True)
class TaskDef:
    """A registry entry: the protocol functions of one task (see the module docstring).

    Attributes:
        name: registry name.
        default_config, load, reset, rollout, cost, outcome, demonstration: the protocol.
        randomize: optional per-rollout model randomisation.
        native: the functions run on the host (NumPy and native MuJoCo); not traceable.
        description: one line for ``names(describe=True)``.
    """

    name: str
    default_config: Callable[[], Any]
    load: Callable
    reset: Callable
    rollout: Callable
    cost: Callable
    outcome: Callable
    demonstration: Callable
    randomize: Callable | None = None
    native: bool = False
    description: str = ""


PROTOCOL = ("default_config", "load", "reset", "rollout", "cost", "outcome", "demonstration")


class Task(NamedTuple):
    """A loaded task: its config, models and the protocol functions bound to the config.

    The traced ``model`` stays an explicit argument of every call, so it can be randomised and
    vmapped (``jax.vmap(task.rollout, in_axes=(None, 0, 0))(task.model, states, params)``).

    Attributes:
        name: registry name.
        config: the static config the task was loaded with.
        mj_model: the ``mujoco.MjModel`` (native rollouts, rendering).
        model: the traced model pytree (``reset``/``rollout``'s ``model`` argument).
        definition: the ``TaskDef``.
    """

    name: str
    config: Any
    mj_model: Any
    model: Any
    definition: TaskDef

    @property
    def native(self) -> bool:
        return self.definition.native

    def reset(self, model, key):
        return self.definition.reset(self.config, model, key)

    def rollout(self, model, state, params):
        return self.definition.rollout(self.config, model, state, params)

    def cost(self, model, trace):
        return self.definition.cost(self.config, model, trace)

    def outcome(self, model, trace):
        return self.definition.outcome(self.config, model, trace)

    def demonstration(self, model):
        return self.definition.demonstration(self.config, model)

    def randomize(self, model, keys):
        """``(batched model, in_axes)``; without a randomisation the model and ``None``."""
        if self.definition.randomize is None:
            return model, None
        return self.definition.randomize(self.config, model, keys)


# name -> module path (built-in tasks, imported on first use) or TaskDef (registered).
_REGISTRY: dict[str, str | TaskDef] = {
    "pool": "jaxasm.sim.tasks.pool",
    "box_flip": "jaxasm.sim.tasks.box_flip",
    "grasp": "jaxasm.sim.tasks.grasp",
    "drill": "jaxasm.sim.tasks.drill",
    "cap": "jaxasm.sim.tasks.cap",
    "pour": "jaxasm.sim.tasks.pour",
    "head": "jaxasm.sim.tasks.head",
    "arm": "jaxasm.sim.tasks.arm",
    "via_reach": "jaxasm.sim.tasks.via_reach",
}


def register(name: str, task=None, *, native: bool = False, description: str = "", **functions):
    """Register a task under ``name`` (from your own code; the library need not change).

    Either pass an object (a module, a class, a ``SimpleNamespace``) whose attributes are the
    protocol functions, or the functions as keywords::

        tasks.register("push", my_push_module)
        tasks.register("push", default_config=..., load=..., reset=..., rollout=..., cost=...,
                       outcome=..., demonstration=...)

    Args:
        name: registry name (re-registering a name replaces it).
        task: optional object holding the functions (``randomize`` is optional).
        native: the functions run on the host and cannot be traced.
        description: one line shown by ``names(describe=True)``.
        **functions: the protocol functions (override those of ``task``).

    Returns:
        The ``TaskDef``.

    Raises:
        ValueError: a protocol function is missing or not callable.
    """
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"task name must be an identifier, got {name!r}")
    fns = {}
    for field in (*PROTOCOL, "randomize"):
        fn = functions.pop(field, None)
        if fn is None and task is not None:
            fn = getattr(task, field, None)
        if fn is None and field != "randomize":
            raise ValueError(f"task {name!r} lacks the protocol function {field!r}")
        if fn is not None and not callable(fn):
            raise ValueError(f"task {name!r}: {field} must be callable, got {type(fn).__name__}")
        fns[field] = fn
    if functions:
        raise ValueError(f"unknown task functions {sorted(functions)} (protocol: {PROTOCOL})")
    if not description and task is not None:
        description = (getattr(task, "__doc__", None) or "").strip().split("\n")[0]
    definition = TaskDef(name=name, native=native, description=description, **fns)
    _REGISTRY[name] = definition
    return definition


def definition(name: str) -> TaskDef:
    """The ``TaskDef`` registered as ``name`` (imports a built-in task's module)."""
    entry = _REGISTRY.get(name)
    if entry is None:
        raise ValueError(f"unknown task {name!r}; registered: {names()}")
    if isinstance(entry, str):
        importlib.import_module(entry)  # the module registers itself
        entry = _REGISTRY[name]
        if isinstance(entry, str):
            raise ValueError(f"module {entry!r} did not register task {name!r}")
    return entry


def names() -> list[str]:
    """Sorted names of every registered task (built-in and user-registered)."""
    return sorted(_REGISTRY)


def load(name: str, config=None, **overrides) -> Task:
    """Load a registered task: its config (``default_config()`` with ``overrides``) and models.

    Args:
        name: registry name (``names()``).
        config: optional full config to use instead of ``default_config()``.
        **overrides: fields of the config to replace (``dataclasses.replace``).

    Returns:
        ``Task``.

    Raises:
        ValueError: unknown task, or an override that is not a field of the config.
    """
    d = definition(name)
    config = d.default_config() if config is None else config
    if overrides:
        fields = {f.name for f in dataclasses.fields(config)}
        unknown = sorted(set(overrides) - fields)
        if unknown:
            raise ValueError(
                f"{type(config).__name__} has no field(s) {unknown}; fields: {sorted(fields)}"
            )
        config = dataclasses.replace(config, **overrides)
    mj_model, model = d.load(config)
    return Task(name=name, config=config, mj_model=mj_model, model=model, definition=d)


def batch_axes(params) -> Any:
    """vmap ``in_axes`` of a batch of policies: scalars are shared (e.g. the tau that
    ``pi2.sample`` keeps for all K rollouts), every other array leaf is batched on axis 0."""
    return jax.tree.map(lambda x: None if np.ndim(x) == 0 else 0, params)


def batch_size(params) -> int:
    """Leading size of the batched leaves of ``params`` (see ``batch_axes``)."""
    sizes = {np.shape(x)[0] for x in jax.tree.leaves(params) if np.ndim(x) > 0}
    if len(sizes) != 1:
        raise ValueError(f"params must have one leading batch size, got {sorted(sizes)}")
    return sizes.pop()


def batch_environments(task: Task, model, key: jax.Array, batch: int, *, randomize: bool = True):
    """``batch`` environments drawn from ``key``: ``(model, in_axes, states)``.

    Environment ``i`` uses ``k = split(key, batch)[i]``: ``fold_in(k, 0)`` for its model
    randomisation and ``fold_in(k, 1)`` for its reset (the draws of ``sim.reset_batch``), so one
    environment can be reproduced alone. Without ``randomize`` (or without a task randomisation)
    every environment shares ``model`` (``in_axes`` None).
    """
    keys = jax.random.split(key, batch)
    k_model = jax.vmap(lambda k: jax.random.fold_in(k, 0))(keys)
    k_reset = jax.vmap(lambda k: jax.random.fold_in(k, 1))(keys)
    in_axes = None
    if randomize:
        model, in_axes = task.randomize(model, k_model)
    states = jax.vmap(task.reset, in_axes=(in_axes, 0))(model, k_reset)
    return model, in_axes, states


class Batch(NamedTuple):
    """Batched rollouts of one task: ``trace`` [B, T, ...], ``costs`` [B, T], ``valid`` [B]
    (not diverged, finite costs) and ``outcome`` (task outcome with [B] leaves)."""

    trace: Trace
    costs: jax.Array
    valid: jax.Array
    outcome: Any


def batch_rollouts(
    task: Task,
    params,
    key: jax.Array | None,
    *,
    model=None,
    states=None,
    state=None,
    randomize: bool = True,
) -> Batch:
    """Roll out a batch of policies, one environment each, and score them (pure; jit it).

    Args:
        task: a loaded ``Task`` (not ``native``; see ``native_batch_rollouts``).
        params: policies with a leading [B] axis on every array leaf (``batch_axes``).
        key: environment key (``batch_environments``); unused when ``states`` or ``state`` is
            given.
        model: the traced model (default ``task.model``).
        states: optional initial states with leaves [B, ...] (the model is not randomised).
        state: optional single initial state shared by every rollout (same).
        randomize: randomise each environment's model (if the task has a randomisation).

    Returns:
        ``Batch``.
    """
    if task.native:
        raise ValueError(f"task {task.name!r} is native; use native_batch_rollouts")
    model = task.model if model is None else model
    b = batch_size(params)
    in_axes, state_axes = None, 0
    if state is not None:
        states, state_axes = state, None
    elif states is None:
        if key is None:
            raise ValueError("batch_rollouts needs a key, states or state")
        model, in_axes, states = batch_environments(task, model, key, b, randomize=randomize)

    def one(m, s, p):
        trace = task.rollout(m, s, p)
        costs, valid = task.cost(m, trace)
        return trace, costs, valid, task.outcome(m, trace)

    axes = (in_axes, state_axes, batch_axes(params))
    trace, costs, valid, out = jax.vmap(one, in_axes=axes)(model, states, params)
    valid = valid & ~trace.diverged & jnp.all(jnp.isfinite(costs), axis=-1)
    return Batch(trace, costs, valid, out)


def native_batch_rollouts(task: Task, params, key: jax.Array) -> Batch:
    """``batch_rollouts`` of a ``native`` task: a host loop over environments (NumPy)."""
    b = batch_size(params)
    keys = jax.random.split(key, b)
    results = []
    for i in range(b):
        p = jax.tree.map(lambda x, i=i: x if np.ndim(x) == 0 else x[i], params)
        state = task.reset(task.model, jax.random.fold_in(keys[i], 1))
        trace = task.rollout(task.model, state, p)
        costs, valid = task.cost(task.model, trace)
        results.append((trace, costs, valid, task.outcome(task.model, trace)))
    trace, costs, valid, out = jax.tree.map(lambda *a: np.stack(a), *results)
    valid = np.asarray(valid) & ~np.asarray(trace.diverged) & np.all(np.isfinite(costs), -1)
    return Batch(trace, np.asarray(costs), valid, out)


class Evaluation(NamedTuple):
    """Counts of one policy's trials (``evaluator``); [] int32 arrays, replicated over a mesh.

    Attributes:
        n_success: trials that are valid and whose outcome has ``success``.
        n_valid: trials that did not diverge and whose costs are finite.
        n_trials: trials run.
    """

    n_success: jax.Array
    n_valid: jax.Array
    n_trials: jax.Array

    @property
    def success_rate(self) -> jax.Array:
        """``n_success / n_trials`` (invalid trials count as failures)."""
        return self.n_success / self.n_trials


def evaluator(
    task: Task,
    n_trials: int,
    *,
    mesh=None,
    model=None,
    state=None,
    randomize: bool = True,
) -> Callable[[Any, jax.Array], Evaluation]:
    """A jitted success count: ``evaluate(params, key) -> Evaluation``.

    The noise-free policy ``params`` (one policy, no batch axis) runs in ``n_trials``
    environments drawn from ``key`` exactly as ``batch_rollouts`` draws them (trial ``i`` from
    ``split(key, n_trials)[i]``, randomised models if the task has a randomisation), or all from
    ``state``. With ``mesh`` (``pi2.rollout_mesh``) the trials are split over its devices, also
    over several processes (``jaxasm.distributed``): each process runs only the trials of its
    own devices and the counts are summed by a collective, so every process receives the same
    counts, equal to a one-device run's (integers, no rounding). For more trials than fit in
    memory at once, call it with ``fold_in(key, i)`` and add the counts.

    Args:
        task: a loaded, traceable ``Task``.
        n_trials: trials per call (divisible by the mesh's device count).
        mesh: optional ``Mesh`` to split the trials over.
        model: the traced model (default ``task.model``).
        state: optional single initial state shared by every trial (no randomisation).
        randomize: randomise each environment's model (if the task has a randomisation).

    Returns:
        ``evaluate(params, key)``; ``key`` is unused with ``state``.

    Raises:
        ValueError: a native task, ``n_trials`` not a positive int, or not divisible by the
            mesh's device count.
    """
    if task.native:
        raise ValueError(f"task {task.name!r} is native; evaluator needs a traceable task")
    if isinstance(n_trials, bool) or not isinstance(n_trials, int) or n_trials < 1:
        raise ValueError(f"n_trials must be a positive int, got {n_trials!r}")
    n_devices = 1 if mesh is None else mesh.devices.size
    if n_trials % n_devices:
        raise ValueError(
            f"n_trials ({n_trials}) must be divisible by the {n_devices} devices of mesh"
        )

    def split(x):
        if mesh is None or np.ndim(x) == 0:
            return x
        return jax.lax.with_sharding_constraint(x, batch_sharding(mesh, np.ndim(x)))

    def whole(x):
        return x if mesh is None else jax.lax.with_sharding_constraint(x, replicated(mesh))

    @jax.jit
    def evaluate(params, key):
        tiled = jax.tree.map(
            lambda x: x if np.ndim(x) == 0 else split(jnp.broadcast_to(x, (n_trials, *x.shape))),
            params,
        )
        batch = batch_rollouts(task, tiled, key, model=model, state=state, randomize=randomize)
        valid = split(batch.valid)
        success = split(jnp.asarray(batch.outcome.success, bool)) & valid
        count = lambda m: whole(jnp.sum(m, dtype=jnp.int32))  # noqa: E731
        return Evaluation(count(success), count(valid), whole(jnp.asarray(n_trials, jnp.int32)))

    return evaluate


def pi2_rollouts(task: Task, *, model=None, state=None, randomize: bool = True, aux=None):
    """The batched function ``pi2.learner`` takes, for any registered (traceable) task.

    Returns ``rollouts(params [K], key=None) -> (costs [K, T], valid [K], aux)``:

    * with a key (``pi2.learner(config, rollouts, with_key=True)``), K environments drawn from
      it as in ``batch_rollouts`` (randomised models if the task has a randomisation);
    * without, every rollout starts from ``state`` (default: ``reset`` with ``key(0)``, the
      task's nominal environment) on the unrandomised model (``with_key=False``).

    ``aux(batch)`` picks the auxiliary output from the ``Batch`` (default: the outcomes).
    """
    pick = (lambda batch: batch.outcome) if aux is None else aux

    def rollouts(params, key=None):
        m = task.model if model is None else model
        if key is None:
            start = task.reset(m, jax.random.key(0)) if state is None else state
            batch = batch_rollouts(task, params, None, model=m, state=start)
        else:
            batch = batch_rollouts(task, params, key, model=m, randomize=randomize)
        return batch.costs, batch.valid, pick(batch)

    return rollouts
