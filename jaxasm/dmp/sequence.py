"""Sequencing several DMPs with a continuous velocity profile (Sec. 3.4, Fig. 3.6)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxasm.dmp.config import DMPConfig, DMPParams, Trajectory
from jaxasm.dmp.rollout import continue_state, init_state, rollout


def rollout_sequence(
    config: DMPConfig,
    params: list[DMPParams],
    n_steps: list[int],
    dt,
    *,
    blend: bool = True,
) -> Trajectory:
    """Run DMPs one after another, each started from the state where the previous one was left.

    DMP k runs for ``n_steps[k]`` steps; switching before it has converged (``n_steps[k]`` below
    its tau / dt) joins the movements without a standstill. With ``blend`` the next DMP starts at
    the current position *and velocity* (``continue_state``), so the velocity profile is continuous
    (Fig. 3.6); with ``blend=False`` it restarts from rest at the current position, the naive
    sequencing whose velocity jumps at every switch.

    Args:
        config: static settings shared by the DMPs.
        params: the DMPs; each ``start`` is replaced by the position at its switch.
        n_steps: steps to run each DMP (static ints).
        dt: integration step in seconds.
        blend: carry the velocity (and filter states) across switches.

    Returns:
        One ``Trajectory`` with ``sum(n_steps)`` rows.
    """
    if len(params) != len(n_steps) or not params:
        raise ValueError("params and n_steps must be non-empty lists of the same length")
    pieces, state = [], None
    for p, n in zip(params, n_steps):
        if state is not None:
            p = p._replace(start=state.pos)
            first = continue_state(config, p, state) if blend else init_state(config, p)
        else:
            first = None
        traj, state = rollout(config, p, n, dt, state=first, return_state=True)
        pieces.append(traj)
    return jax.tree.map(lambda *xs: jnp.concatenate(xs), *pieces)
