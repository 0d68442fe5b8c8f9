"""MJX entry points wrapped so they trace under ``jax_numpy_rank_promotion="allow"``.

MJX's internals rely on NumPy-style rank promotion; projects (and this repository's tests) that
set ``jax_numpy_rank_promotion="raise"`` would otherwise fail inside MJX. Our own code stays
strict: only the MJX calls are wrapped.

``put_model``, ``put_data`` and ``make_data`` also place their arrays on this process's first
device unless told otherwise: mujoco-mjx 4.0 picks ``jax.devices()[0]``, which in a
``jax.distributed`` run is process 0's device in *every* process, so the other processes would
hold models they cannot read or close over ("Closing over jax.Array that spans non-addressable
devices"). In a single process both are the same device.
"""

from __future__ import annotations

import functools

import jax
from mujoco import mjx


def _allow_rank_promotion(fn):
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with jax.numpy_rank_promotion("allow"):
            return fn(*args, **kwargs)

    return wrapper


def _on_local_device(fn):
    @functools.wraps(fn)
    def wrapper(*args, device=None, **kwargs):
        return fn(*args, device=jax.local_devices()[0] if device is None else device, **kwargs)

    return wrapper


step = _allow_rank_promotion(mjx.step)
forward = _allow_rank_promotion(mjx.forward)
make_data = _on_local_device(_allow_rank_promotion(mjx.make_data))
put_model = _on_local_device(mjx.put_model)
put_data = _on_local_device(mjx.put_data)
jac = _allow_rank_promotion(mjx.jac)
full_m = _allow_rank_promotion(mjx.full_m)
