"""MJX entry points wrapped so they trace under ``jax_numpy_rank_promotion="allow"``.

MJX's internals rely on NumPy-style rank promotion; projects (and this repository's tests) that
set ``jax_numpy_rank_promotion="raise"`` would otherwise fail inside MJX. Our own code stays
strict: only the MJX calls are wrapped.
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


step = _allow_rank_promotion(mjx.step)
forward = _allow_rank_promotion(mjx.forward)
make_data = _allow_rank_promotion(mjx.make_data)
jac = _allow_rank_promotion(mjx.jac)
full_m = _allow_rank_promotion(mjx.full_m)
