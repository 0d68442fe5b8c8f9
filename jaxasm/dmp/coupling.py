"""Coupling terms: obstacle avoidance Eq. (3.13)-(3.19), sensor feedback Eq. (5.4), phase stopping.

All return quantities in the units of the transformation system's tau * vdot (the units of
K (g - x)); add them through the ``coupling`` argument of ``rollout``/``step`` (Eq. 3.12, 5.5).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxasm._validate import check_positive, check_shape

# Sec. 4.2.3 (robot experiment); Fig. 3.10-3.13 use gamma = 10000 with the same beta. The peak
# turning rate gamma / (beta e) is ~58 rad/s here (~580 rad/s at 10000): keep dt * rate << 1,
# i.e. dt <= 1e-3 s here and <= 1e-4 s at gamma = 10000.
GAMMA = 1000.0
BETA = 20.0 / math.pi


def _steer(rel_pos: jax.Array, rel_vel: jax.Array, gamma, beta, length_scale) -> jax.Array:
    """gamma R v phi exp(-beta phi) exp(-d / l) for one obstacle in 3-D (Eq. 3.16 / 3.19 term).

    R rotates by pi/2 about r = (o - x) x v, so R v = r_hat x v = ((o - x) x v) x v / |r|: in the
    plane of (o - x) and v, perpendicular to v, pointing away from the obstacle, |R v| = |v|.

    Limits (finite values and gradients):
      * v = 0 or x = o: the term is 0 (no heading, or no direction to steer away from).
      * v parallel to o - x (phi = 0, heading straight at it): 0, the unstable fixed point of
        Eq. (3.13); phi / |r| -> 1 / ((o - x).v) is used so nearby headings stay smooth.
      * v anti-parallel (phi = pi, moving away): 0; the exact value is O(gamma pi e^{-beta pi}).
    """
    cross = jnp.cross(rel_pos, rel_vel)
    r2 = jnp.sum(cross * cross)
    dot = jnp.dot(rel_pos, rel_vel)
    d2 = jnp.sum(rel_pos * rel_pos)
    v2 = jnp.sum(rel_vel * rel_vel)  # v = 0 or x = o make cross = dot = 0, hence the term 0
    tiny = jnp.finfo(rel_pos.dtype).tiny ** 0.5
    # Double-where: every sqrt / division sees a safe argument, so gradients stay finite.
    # Below sin(phi) = 1e-3 the limit phi / |r| = 1 / ((o - x).v) is exact to 2e-7 relative.
    turning = r2 > (1e-6 * d2 * v2 + tiny)
    r = jnp.sqrt(jnp.where(turning, r2, 1.0))
    phi = jnp.arctan2(r, dot)  # = arccos((o - x).v / (|o - x| |v|)), stable near 0 and pi
    dot_safe = jnp.where(dot > tiny, dot, 1.0)
    phi_over_r = jnp.where(turning, phi / r, jnp.where(dot > tiny, 1.0 / dot_safe, 0.0))
    d = jnp.sqrt(jnp.where(d2 > tiny, d2, 1.0))
    rv_unnormalised = jnp.cross(cross, rel_vel)  # = |r| R v
    return gamma * rv_unnormalised * phi_over_r * jnp.exp(-beta * phi) * jnp.exp(-d / length_scale)


def obstacle_coupling(
    pos: jax.Array,
    vel: jax.Array,
    obstacles: jax.Array,
    obstacle_vel: jax.Array | None = None,
    gamma=GAMMA,
    beta=BETA,
    length_scale=1.0,
) -> jax.Array:
    """Steering coupling C_t for point obstacles, summed over obstacles.

    C_t = gamma sum_i R_i (v - odot_i) phi_i exp(-beta phi_i) exp(-d_i)     Eq. (3.17)-(3.19)

    with phi_i = arccos((o_i - x).(v - odot_i) / (|o_i - x| |v - odot_i|)) (Eq. 3.18),
    d_i = |o_i - x|, R_i the rotation by pi/2 about (o_i - x) x (v - odot_i). Static obstacles
    (``obstacle_vel`` None) give Eq. (3.16)/(3.17); the exp(-d_i) factor is kept for moving ones
    too (erratum to Eq. 3.19). 2-D inputs are embedded in 3-D (z = 0), so R is defined by the
    cross product there too. v^T C_t = 0 for static obstacles: the coupling only turns the
    velocity (Sec. 3.8.3).

    Args:
        pos: [d] position x (d = 2 or 3), metres.
        vel: [d] velocity of the movement system (the ``vel`` a coupling receives: xdot).
        obstacles: [N, d] obstacle positions o_i.
        obstacle_vel: optional [N, d] obstacle velocities odot_i.
        gamma, beta: positive model parameters of Eq. (3.13).
        length_scale: l in exp(-d_i / l). The thesis writes exp(-d_i), which fixes the decay
            length at one unit of distance; with metres in a workspace of about 1 m every
            obstacle then acts on the whole path, so scenes of that size want l ~ 0.1 m.

    Returns:
        [d] coupling term.
    """
    dim = np.shape(pos)[-1] if np.ndim(pos) else 0
    if dim not in (2, 3) or np.ndim(pos) != 1:
        raise ValueError(f"pos must have shape [2] or [3], got {list(np.shape(pos))}")
    check_shape("vel", vel, (dim,))
    check_shape("obstacles", obstacles, (None, dim))
    if obstacle_vel is not None:
        check_shape("obstacle_vel", obstacle_vel, np.shape(obstacles))
    check_positive("gamma", gamma)
    check_positive("beta", beta)
    check_positive("length_scale", length_scale)
    dtype = jnp.result_type(pos, vel, float)
    pos, vel = jnp.asarray(pos, dtype), jnp.asarray(vel, dtype)
    obstacles = jnp.asarray(obstacles, dtype)
    pad = (lambda a: jnp.pad(a, [(0, 0)] * (a.ndim - 1) + [(0, 1)])) if dim == 2 else (lambda a: a)
    rel_pos = pad(obstacles - pos[None])
    rel_vel = vel[None] if obstacle_vel is None else vel[None] - jnp.asarray(obstacle_vel, dtype)
    rel_vel = pad(jnp.broadcast_to(rel_vel, obstacles.shape))
    terms = jax.vmap(_steer, (0, 0, None, None, None))(rel_pos, rel_vel, gamma, beta, length_scale)
    return terms.sum(0)[:dim]


def sensor_feedback(force, force_desired, gain_task, gain_sensor, jacobian=None) -> jax.Array:
    """zeta = K1 J_sensor^T K2 (F - F_des), Eq. (5.4), added to tau * vdot as in Eq. (5.5).

    Args:
        force: [m] measured generalised forces F (the wrench acting on the robot, Eq. 5.8 sign).
        force_desired: [m] expected forces F_des from previous successful executions.
        gain_task: K1, [n] (diagonal) or [n, n], positive definite; may vary with time.
        gain_sensor: K2, [m] (diagonal) or [m, m], positive definite.
        jacobian: J_sensor [m, n] of the task w.r.t. the sensors; ``None`` is the identity
            (m = n, e.g. a wrist F/T sensor and a hand-frame pose DMP, Sec. 5.3.3 / 5.4.5).

    Returns:
        [n] feedback term zeta.
    """
    m = np.shape(force)[-1] if np.ndim(force) == 1 else None
    if m is None:
        raise ValueError(f"force must have shape [m], got {list(np.shape(force))}")
    check_shape("force_desired", force_desired, (m,))
    n = m if jacobian is None else np.shape(jacobian)[-1]
    if jacobian is not None:
        check_shape("jacobian", jacobian, (m, None))
    for name, gain, size in (("gain_task", gain_task, n), ("gain_sensor", gain_sensor, m)):
        if (
            np.ndim(gain) not in (1, 2)
            or np.shape(gain)[0] != size
            or (np.ndim(gain) == 2 and np.shape(gain)[1] != size)
        ):
            raise ValueError(
                f"{name} must have shape [{size}] or [{size}, {size}], got {list(np.shape(gain))}"
            )
        if np.ndim(gain) == 1:
            check_positive(name, gain)
    error = jnp.asarray(force) - jnp.asarray(force_desired)
    weighted = gain_sensor * error if np.ndim(gain_sensor) == 1 else gain_sensor @ error
    task = weighted if jacobian is None else jnp.asarray(jacobian).T @ weighted
    return gain_task * task if np.ndim(gain_task) == 1 else gain_task @ task


def phase_stopping_tau(tau, actual_pos, planned_pos, alpha_e) -> jax.Array:
    """tau (1 + alpha_e |x_actual - x|^2): slows the canonical and transformation systems alike.

    The thesis gives no equation for phase stopping (Sec. 3.4, Ijspeert et al. 2002); with this
    tau, tau sdot = -alpha s / (1 + alpha_e |x_actual - x|^2) and the transformation system slows
    by the same factor, so the plan pauses while the robot lags behind it and resumes after.
    Pass the result as ``tau=`` to ``step`` each control cycle.

    Args:
        tau: [] nominal tau.
        actual_pos: [d] measured position x_actual.
        planned_pos: [d] DMP position x.
        alpha_e: [] positive gain (1/m^2).
    """
    check_positive("alpha_e", alpha_e)
    err = jnp.asarray(actual_pos) - jnp.asarray(planned_pos)
    return tau * (1.0 + alpha_e * jnp.sum(err * err))
