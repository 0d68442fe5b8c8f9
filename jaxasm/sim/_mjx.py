"""MJX entry points wrapped so they trace under ``jax_numpy_rank_promotion="allow"``.

MJX's internals rely on NumPy-style rank promotion; projects (and this repository's tests) that
set ``jax_numpy_rank_promotion="raise"`` would otherwise fail inside MJX. Our own code stays
strict: only the MJX calls are wrapped.

``put_model``, ``put_data`` and ``make_data`` also place their arrays on this process's first
device unless told otherwise: mujoco-mjx 4.0 picks ``jax.devices()[0]``, which in a
``jax.distributed`` run is process 0's device in *every* process, so the other processes would
hold models they cannot read or close over ("Closing over jax.Array that spans non-addressable
devices"). In a single process both are the same device.

Importing this module also repairs one derivative inside MJX (``cylinder_grad_fixed``): the
hand-written gradient of the cylinder SDF (``mujoco/mjx/_src/collision_sdf.py``,
``_cylinder_grad``, which MJX's capsule- and box-cylinder contact search differentiates again)
takes ``sqrt`` of |b| = 0 (and, on the axis, of the radius 0) in the branch its final ``where``
discards for a search point inside the cylinder. Forward mode drops that branch's tangent;
reverse mode multiplies its zero cotangent by the infinite derivative of ``sqrt`` at 0 and
returns NaN, for every capsule near a cylinder (the hand near the pour's bottle), on every step.
The replacement computes the same values (the same expressions where they were used) with a
double ``where`` that keeps 0 out of ``sqrt``. It is installed only over the exact function it
was written for (MuJoCo 4.0.1's MJX, recognised by its source); any other version is left alone.
"""

from __future__ import annotations

import functools
import hashlib
import inspect

import jax
import jax.numpy as jnp
from mujoco import mjx

try:  # MJX's private module of the repaired function (absent or moved: nothing to repair)
    from mujoco.mjx._src import collision_sdf
except ImportError:  # pragma: no cover - another MJX layout
    collision_sdf = None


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


# sha256 of inspect.getsource(collision_sdf._cylinder_grad) in MuJoCo 4.0.1's MJX.
_CYLINDER_GRAD_SHA256 = "4d3ac597e002075477b655318661cb65a4b918ee252115b56f4de77096780ad8"


def cylinder_grad_fixed(x: jax.Array, size: jax.Array) -> jax.Array:
    """MJX's ``_cylinder_grad`` (d SDF / d x of a cylinder of radius and half height ``size``
    at ``x`` [3]) with a reverse-differentiable norm of ``b``: equal values, no NaN cotangent."""
    c2 = x[0] * x[0] + x[1] * x[1]
    c = jnp.where(c2 > 0, jnp.sqrt(jnp.where(c2 > 0, c2, 1.0)), 0.0)  # on the axis as well
    e = jnp.abs(x[2])
    a = jnp.array([c - size[0], e - size[1]])
    b = jnp.array([jnp.maximum(a[0], 0), jnp.maximum(a[1], 0)])
    j = jnp.argmax(a)
    b2 = b[0] * b[0] + b[1] * b[1]
    outside = b2 > 0
    bnorm = jnp.where(outside, jnp.sqrt(jnp.where(outside, b2, 1.0)), 0.0)
    bnorm += jnp.allclose(bnorm, 0) * 1e-12
    grada = jnp.array([
        x[0] / (c + jnp.allclose(c, 0) * 1e-12),
        x[1] / (c + jnp.allclose(c, 0) * 1e-12),
        x[2] / (e + jnp.allclose(e, 0) * 1e-12),
    ])  # fmt: skip
    gradm = jnp.array([[grada[0], grada[1], 0], [0, 0, grada[2]]])
    gradb = jnp.where(outside, grada * b[jnp.array([0, 0, 1])] / bnorm, 0.0)
    return jnp.where(a[j] < 0, gradm[j], gradb)


def _source_sha(fn) -> str | None:
    try:
        return hashlib.sha256(inspect.getsource(fn).encode()).hexdigest()
    except (OSError, TypeError):
        return None


ORIGINAL_CYLINDER_GRAD = getattr(collision_sdf, "_cylinder_grad", None)
CYLINDER_GRAD_FIXED = _source_sha(ORIGINAL_CYLINDER_GRAD) == _CYLINDER_GRAD_SHA256
if CYLINDER_GRAD_FIXED:
    # MJX's cylinder_jvp looks the name up when it is traced, so the module attribute is enough.
    collision_sdf._cylinder_grad = cylinder_grad_fixed
