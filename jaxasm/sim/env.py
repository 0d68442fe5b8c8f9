"""Pure environment functions on MJX: reset, step, divergence flags, domain randomisation.

``reset(spec, model, key)`` and ``step(spec, model, state, action, n_substeps)`` handle ONE
environment; batches come from ``jax.vmap`` (``reset_batch`` is the convenience that also
randomises the model per rollout). The ``mjx.Model`` is always an explicit argument, so a
randomised model is vmapped with the ``in_axes`` that :func:`randomize` returns.

Kinematic quantities in ``data`` (``xpos``, ``site_xpos``, the mass matrix, sensor values) are the
ones MuJoCo computed at the start of the last physics step, i.e. one physics step (``timestep``)
older than ``data.qpos``; this is MuJoCo's own convention after ``mj_step``.

Divergence: MJX can produce NaN or explode where MuJoCo stays stable. ``step`` sets
``state.diverged`` (sticky) when a substep yields a non-finite qpos/qvel, a speed above
``spec.max_speed`` or a free body beyond ``spec.max_position``, and from then on keeps that
environment's data frozen at its last state before the failure, so no NaN propagates into
anything computed from it. Callers must drop diverged rollouts from statistics (the rollout
functions return the flag per rollout).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from jaxasm.sim import _mjx
from jaxasm.sim.scene import SceneSpec, load_scene
from jaxasm.sim.spatial import quat_mul, yaw_quat


class SimState(NamedTuple):
    """State of one simulated environment (a pytree; vmap over a leading axis).

    Attributes:
        data: ``mjx.Data`` of the environment.
        diverged: [] bool, sticky: True once a step went non-finite or ran away.
    """

    data: mjx.Data
    diverged: jax.Array


class ResetNoise(NamedTuple):
    """Per-rollout perturbation of the home keyframe at reset (all half-widths of uniforms).

    ``None`` fields take the scene's defaults (``spec.pos_noise``, ``spec.yaw_noise``).

    Attributes:
        object_pos: planar (x, y) offset of each task object, metres.
        object_yaw: rotation of each task object about world z, radians.
        arm_qpos: offset of each arm joint, radians.
    """

    object_pos: float | None = None
    object_yaw: float | None = None
    arm_qpos: float = 0.0


class Randomization(NamedTuple):
    """Ranges of the per-rollout model randomisation (uniform scale factors).

    Attributes:
        friction: (low, high) factor on the sliding friction of the task objects' geoms.
        mass: (low, high) factor on the mass and inertia of the task objects.
    """

    friction: tuple[float, float] = (0.7, 1.3)
    mass: tuple[float, float] = (0.8, 1.2)


SCENE_NOISE = ResetNoise()  # the scene's default object noise, no arm noise
DEFAULT_RANDOMIZATION = Randomization()


def put_model(mj_model: mujoco.MjModel) -> mjx.Model:
    """``mjx.put_model`` on this process's first device (kept here so callers need only
    ``jaxasm.sim``). The device is named because mujoco-mjx picks ``jax.devices()[0]``, which in
    a ``jax.distributed`` run is process 0's device in every process."""
    return _mjx.put_model(mj_model)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SceneModel:
    """A scene's static ids and its ``mjx.Model`` in one pytree (ids static, model traced).

    What a task's ``load`` can return as its traced model when it needs nothing else: jit and
    vmap see only the ``mjx.Model``'s arrays, the ids travel as static metadata.

    Attributes:
        spec: ``SceneSpec`` (static).
        mjx: ``mjx.Model``.
    """

    spec: SceneSpec = dataclasses.field(metadata=dict(static=True))
    mjx: mjx.Model


def home_mj_data(spec: SceneSpec, mj_model: mujoco.MjModel) -> mujoco.MjData:
    """Native ``MjData`` at the scene's home keyframe after ``mj_forward`` (kinematics, sensors).

    What tasks read their frames and home poses from, and what ``_mjx.put_data`` turns into the
    state ``reset`` would give without compiling ``mjx.forward``.
    """
    d = mujoco.MjData(mj_model)
    mujoco.mj_resetDataKeyframe(mj_model, d, spec.home_key)
    mujoco.mj_forward(mj_model, d)
    return d


def load_model(scene) -> tuple[mujoco.MjModel, SceneModel]:
    """``(mj_model, SceneModel)`` of a scene (registered name or MJCF path, see ``load_scene``)."""
    spec, mj_model = load_scene(scene)
    return mj_model, SceneModel(spec, put_model(mj_model))


def _home(spec: SceneSpec, model: mjx.Model):
    k = spec.home_key  # keyframes are static (NumPy) fields of mjx.Model
    return jnp.asarray(model.key_qpos[k]), jnp.asarray(model.key_ctrl[k])


def reset(
    spec: SceneSpec, model: mjx.Model, key: jax.Array, noise: ResetNoise = SCENE_NOISE
) -> SimState:
    """Home keyframe with object-pose (and optional arm) noise drawn from ``key``; at rest.

    Forward kinematics, dynamics and sensors are evaluated at the reset state
    (``mjx.forward``), so sensors read out right after reset are valid.

    Args:
        spec: static scene ids.
        model: ``mjx.Model`` (possibly one randomised instance).
        key: PRNG key; the same key gives the same state.
        noise: noise half-widths (``ResetNoise``).

    Returns:
        ``SimState`` with ``diverged`` False.
    """
    pos_w = spec.pos_noise if noise.object_pos is None else noise.object_pos
    yaw_w = spec.yaw_noise if noise.object_yaw is None else noise.object_yaw
    qpos, ctrl = _home(spec, model)
    k_pos, k_yaw, k_arm = jax.random.split(key, 3)
    n_obj = len(spec.object_qpos)
    if n_obj:
        adr = np.asarray(spec.object_qpos)
        dxy = jax.random.uniform(k_pos, (n_obj, 2), qpos.dtype, -1.0, 1.0) * pos_w
        yaw = jax.random.uniform(k_yaw, (n_obj,), qpos.dtype, -1.0, 1.0) * yaw_w
        qpos = qpos.at[adr[:, None] + np.arange(2)].add(dxy)
        quat = qpos[adr[:, None] + np.arange(3, 7)]
        qpos = qpos.at[adr[:, None] + np.arange(3, 7)].set(quat_mul(yaw_quat(yaw), quat))
    if spec.has_arm and noise.arm_qpos:
        arm = np.asarray(spec.arm_qpos)
        dq = jax.random.uniform(k_arm, (7,), qpos.dtype, -1.0, 1.0) * noise.arm_qpos
        qpos = qpos.at[arm].add(dq)
    data = _mjx.make_data(model)
    data = data.replace(qpos=qpos, ctrl=ctrl, qvel=jnp.zeros_like(data.qvel))
    data = _mjx.forward(model, data)
    return SimState(data=data, diverged=jnp.zeros((), bool))


def is_diverged(spec: SceneSpec, data: mjx.Data) -> jax.Array:
    """[] bool: non-finite qpos/qvel, |qvel| > ``spec.max_speed``, or a free body too far out."""
    bad = ~(jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel)))
    bad = bad | jnp.any(jnp.abs(data.qvel) > spec.max_speed)
    if spec.free_qpos:
        adr = np.asarray(spec.free_qpos)[:, None] + np.arange(3)
        bad = bad | jnp.any(jnp.abs(data.qpos[adr]) > spec.max_position)
    return bad


def step(
    spec: SceneSpec,
    model: mjx.Model,
    state: SimState,
    action: jax.Array,
    n_substeps: int = 1,
) -> SimState:
    """Apply ``action`` as ``ctrl`` and advance ``n_substeps`` physics steps (pure).

    Args:
        spec: static scene ids.
        model: ``mjx.Model``.
        state: current ``SimState``.
        action: [nu] control (torques for motors, targets for position servos; MuJoCo clips to
            each actuator's ctrlrange).
        n_substeps: physics steps per call (static); the control is held over them.

    Returns:
        The new ``SimState``. A diverged environment keeps its last finite data.
    """
    data = state.data.replace(ctrl=action)

    def substep(carry, _):
        d, div = carry
        new = _mjx.step(model, d)
        bad = div | is_diverged(spec, new)
        new = jax.tree.map(lambda a, b: jnp.where(bad, a, b), d, new)
        return (new, bad), None

    (data, diverged), _ = jax.lax.scan(substep, (data, state.diverged), None, length=n_substeps)
    return SimState(data=data, diverged=diverged)


def randomize(
    spec: SceneSpec,
    model: mjx.Model,
    keys: jax.Array,
    ranges: Randomization = DEFAULT_RANDOMIZATION,
):
    """Per-rollout model randomisation (mujoco_playground style): friction and object masses.

    Args:
        spec: static scene ids.
        model: unbatched ``mjx.Model``.
        keys: [B] PRNG keys, one per rollout.
        ranges: scale-factor ranges (``Randomization``).

    Returns:
        ``(batched_model, in_axes)``: ``batched_model`` has a leading [B] axis on
        ``geom_friction``, ``body_mass`` and ``body_inertia``; ``in_axes`` is the matching pytree
        for ``jax.vmap`` (0 on those fields, None elsewhere).
    """
    geoms = np.asarray(spec.object_geoms, dtype=np.int32)
    bodies = np.asarray(spec.object_body, dtype=np.int32)

    def one(key):
        k_f, k_m = jax.random.split(key)
        friction = model.geom_friction
        mass, inertia = model.body_mass, model.body_inertia
        if geoms.size:
            lo, hi = ranges.friction
            f = jax.random.uniform(k_f, (geoms.size,), friction.dtype, lo, hi)
            friction = friction.at[geoms, 0].multiply(f)
        if bodies.size:
            lo, hi = ranges.mass
            s = jax.random.uniform(k_m, (bodies.size,), mass.dtype, lo, hi)
            mass = mass.at[bodies].multiply(s)
            inertia = inertia.at[bodies].multiply(s[:, None])
        return friction, mass, inertia

    friction, mass, inertia = jax.vmap(one)(keys)
    batched = model.tree_replace(
        {"geom_friction": friction, "body_mass": mass, "body_inertia": inertia}
    )
    return batched, randomized_in_axes(model)


RANDOMIZED_FIELDS = ("geom_friction", "body_mass", "body_inertia")


def randomized_in_axes(model: mjx.Model):
    """``jax.vmap`` in_axes of a model batched by :func:`randomize` (0 on its fields)."""
    in_axes = jax.tree.map(lambda _: None, model)
    return in_axes.tree_replace({f: 0 for f in RANDOMIZED_FIELDS})


def reset_batch(
    spec: SceneSpec,
    model: mjx.Model,
    key: jax.Array,
    batch: int,
    noise: ResetNoise = SCENE_NOISE,
    ranges: Randomization | None = DEFAULT_RANDOMIZATION,
):
    """``batch`` randomised environments from one key (reproducible: same key, same batch).

    Rollout ``i`` uses ``jax.random.split(key, batch)[i]`` for both its model randomisation and
    its reset noise, so a rollout can be reproduced on its own.

    Args:
        spec: static scene ids.
        model: unbatched ``mjx.Model``.
        key: PRNG key.
        batch: number of environments (static).
        noise: reset noise.
        ranges: model randomisation, or ``None`` for the nominal model in every rollout.

    Returns:
        ``(model, in_axes, states)``: the (batched) model, its vmap ``in_axes`` (``None`` when not
        randomised) and ``SimState`` with leaves [batch, ...].
    """
    keys = jax.random.split(key, batch)
    k_model = jax.vmap(lambda k: jax.random.fold_in(k, 0))(keys)
    k_reset = jax.vmap(lambda k: jax.random.fold_in(k, 1))(keys)
    if ranges is None:
        states = jax.vmap(lambda k: reset(spec, model, k, noise))(k_reset)
        return model, None, states
    batched, in_axes = randomize(spec, model, k_model, ranges)
    states = jax.vmap(lambda m, k: reset(spec, m, k, noise), in_axes=(in_axes, 0))(batched, k_reset)
    return batched, in_axes, states
