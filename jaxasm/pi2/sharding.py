"""Spreading the PI² rollout batch over devices with ``jax.sharding`` (DESIGN.md, Scale).

The algorithm code does not change: ``sample``, the caller's batched rollouts and ``update`` are
jitted functions of arrays whose leading axis is the rollout index k, so placing those arrays on a
``Mesh`` with the batch axis split lets XLA partition the work (each device rolls out K / n
rollouts; the reductions over k in ``update`` become all-reduces). For several processes (hosts,
or one per GPU), call ``jaxasm.distributed.initialize()`` first; ``jax.devices()`` then spans
every process and the same mesh covers them: each process computes the rows on its own devices,
and the reductions run as collectives between processes (gloo on CPU, NCCL on GPU).
"""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

BATCH_AXIS = "rollouts"


def rollout_mesh(devices=None) -> Mesh:
    """A 1-D mesh over ``devices`` (default: every device, on every host) for the rollout axis."""
    devices = jax.devices() if devices is None else list(devices)
    if not devices:
        raise ValueError("devices must name at least one device")
    return Mesh(np.asarray(devices), (BATCH_AXIS,))


def batch_sharding(mesh: Mesh, ndim: int) -> NamedSharding:
    """Sharding of an array of rank ``ndim`` split along its leading (rollout) axis."""
    return NamedSharding(mesh, PartitionSpec(BATCH_AXIS, *([None] * (ndim - 1))))


def replicated(mesh: Mesh) -> NamedSharding:
    """Sharding of an array held whole by every device of ``mesh`` (so by every process)."""
    return NamedSharding(mesh, PartitionSpec())


def spans_processes(mesh: Mesh) -> bool:
    """Whether ``mesh`` holds devices of more than one process (``jax.distributed``)."""
    return len({d.process_index for d in mesh.devices.flat}) > 1


def shard_batch(tree, mesh: Mesh):
    """Place every array leaf of ``tree`` with its leading axis split over ``mesh``.

    Scalars (e.g. a shared tau) are replicated. The leading size must be divisible by the number
    of devices. ``tree`` holds the whole batch, so on a mesh over several processes every process
    passes the same values (inside a jitted program, ``sample(mesh=)`` builds each process's rows
    where they are used instead).
    """
    n = mesh.devices.size

    def place(x):
        if np.ndim(x) == 0:
            return jax.device_put(x, NamedSharding(mesh, PartitionSpec()))
        if np.shape(x)[0] % n:
            raise ValueError(
                f"the rollout axis ({np.shape(x)[0]}) must be divisible by the {n} devices"
            )
        return jax.device_put(x, batch_sharding(mesh, np.ndim(x)))

    return jax.tree.map(place, tree)
