"""Transformation systems BTS Eq. (3.1), ATS Eq. (3.5) and their regression targets Eq. (3.6)/(3.7).

Notation (Sec. 3.1): x position, v = tau * xdot scaled velocity, s phase, x0 start, g goal, f the
forcing term of Eq. (3.3), K spring, D damping. Both systems write tau * vdot = ..., tau * xdot = v.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxasm.dmp.config import DMPConfig


def forcing_scale(config: DMPConfig, start, goal, amplitude):
    """Factor on f in tau * vdot: K (ATS), g - x0 (BTS) or the fixed amplitude A (Sec. 3.6)."""
    if config.formulation == "ats":
        return jnp.asarray(config.K, jnp.result_type(goal))
    if config.formulation == "bts":
        return goal - start
    if amplitude is None:
        raise ValueError("formulation 'bts_amplitude' needs DMPParams.amplitude [n_dims]")
    return amplitude


def transformation_rhs(
    config: DMPConfig,
    pos: jax.Array,
    vel: jax.Array,
    phase: jax.Array,
    start: jax.Array,
    goal: jax.Array,
    forcing: jax.Array,
    amplitude: jax.Array | None = None,
) -> jax.Array:
    """tau * vdot of the transformation system.

    BTS, Eq. (3.1):  tau vdot = K (g - x) - D v + (g - x0) f
    ATS, Eq. (3.5):  tau vdot = K (g - x) - D v - K (g - x0) s + K f
    Fixed amplitude (Sec. 3.6): tau vdot = K (g - x) - D v + A f

    Args:
        config: static DMP settings (formulation, K, D).
        pos: [n_dims] position x.
        vel: [n_dims] scaled velocity v.
        phase: [] phase s.
        start: [n_dims] start x0.
        goal: [n_dims] current goal g.
        forcing: [n_dims] forcing values f(s).
        amplitude: [n_dims] A, only for ``"bts_amplitude"``.

    Returns:
        [n_dims] tau * vdot (a coupling term C_t of Eq. 3.12 is added to this by the caller).
    """
    spring = config.K * (goal - pos) - config.damping * vel
    out = spring + forcing_scale(config, start, goal, amplitude) * forcing
    if config.formulation == "ats":
        out = out - config.K * (goal - start) * phase
    return out


def forcing_target(
    config: DMPConfig,
    pos: jax.Array,
    vel: jax.Array,
    acc: jax.Array,
    phase: jax.Array,
    start: jax.Array,
    goal: jax.Array,
    tau: jax.Array,
    amplitude: jax.Array | None = None,
) -> jax.Array:
    """f_target obtained by solving the transformation system for f along a demonstration.

    With tau xdot = v the printed Eq. (3.6)/(3.7) (which are written for tau = 1) become
    BTS:  f_target = (tau^2 yddot + D tau ydot - K (g - y)) / (g - x0)
    ATS:  f_target = (tau^2 yddot + D tau ydot) / K - (g - y) + (g - x0) s
    and for the fixed amplitude variant the BTS numerator divided by A.

    Args:
        config: static DMP settings.
        pos, vel, acc: [T, n_dims] demonstrated y, ydot, yddot.
        phase: [T] phase s(t) along the demonstration.
        start, goal: [n_dims] x0 = y(0), g = y(T).
        tau: [] temporal scaling.
        amplitude: [n_dims] A, only for ``"bts_amplitude"``.

    Returns:
        [T, n_dims] targets; a BTS dimension with g == x0 yields non-finite values (Sec. 3.6, the
        caller masks them).
    """
    dyn = tau**2 * acc + config.damping * tau * vel
    start, goal = start[None], goal[None]
    if config.formulation == "ats":
        return dyn / config.K - (goal - pos) + (goal - start) * phase[:, None]
    scale = forcing_scale(config, start, goal, None if amplitude is None else amplitude[None])
    return (dyn - config.K * (goal - pos)) / scale
