"""Low-level controllers of thesis Sec. 5.3.4 (Eq. 5.6-5.10) for the arm + hand scenes.

End effector (the hand's ``grasp`` site):

* velocity-based operational-space control (Nakanishi et al. 2008), Eq. (5.7)::

      qd_d = J+ (xd_d + K_x (x_d - x)) + K_post (I - J+ J) (q_post - q)

  with x = (position, orientation); the orientation part of ``x_d - x`` is the quaternion
  feedback error e_o (Yuan 1988, Sec. 4.2.2, ``spatial.orientation_error``). q_d and qdd_d are
  the numerical integral and derivative of qd_d (the controller state carries them);
* inverse dynamics with PD joint feedback, Eq. (5.6)::

      tau_p = M qdd_d + h + K_p (q_d - q) + K_d (qd_d - qd)

  (M: arm block of the joint-space inertia including armature; h: Coriolis, centrifugal and
  gravity forces, plus the joints' viscous damping, which MuJoCo applies as a passive force);
* end-effector force PI, Eq. (5.8), with F and F_des the wrench acting ON the robot (world
  frame, about the wrist F/T site; see ``sensors`` for the explicit sign mapping)::

      tau_f = -J_ft^T (F_des - F + K_i integral_{t - window}^{t} (F_des - F) dt)

  The integral over the last ``window`` seconds is realised as an exponentially weighted
  integral with time constant ``window`` (I <- I exp(-dt / window) + e dt). A rectangular window
  (a ring buffer) lets old transients leave the sum abruptly, which rang at the window length in
  the table-pressing test (force swinging between 0.4 and 20 N); the exponential window has
  the same steady state, F = F_des (1 + K_i W) / (2 + K_i W) against a rigid surface, and no
  such ringing.

* their sum, Eq. (5.9): ``tau_arm = tau_p + tau_f``.

Fingers, Eq. (5.10): position PD plus a PI on the knuckle torque of each finger; the spread is
position-controlled only. Gravity on the proximal joints is compensated.

One controller call handles one environment; vmap for batches. Gains are pytrees (learnable).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from jaxasm.sim import _mjx
from jaxasm.sim.scene import SceneSpec
from jaxasm.sim.sensors import read_sensors
from jaxasm.sim.spatial import mat_to_quat, orientation_error


class ArmGains(NamedTuple):
    """Gains of Eq. (5.6)-(5.8) (a pytree; every field may be learned or vmapped).

    Attributes:
        kp: [7] joint stiffness K_p of Eq. (5.6), N m / rad.
        kd: [7] joint damping K_d of Eq. (5.6), N m s / rad.
        kx: [6] task-space feedback K_x of Eq. (5.7), 1/s (position x, y, z, then orientation).
        k_post: [7] nullspace posture gains K_post of Eq. (5.7), 1/s.
        ki: [6] integral gains K_i of Eq. (5.8), 1/s.
        force_window: [] integration window Delta t of Eq. (5.8), seconds.
        damping: [] damping lambda of the least-squares inverse J+ = J^T (J J^T + lambda^2 I)^-1
            (lambda -> 0 is the Moore-Penrose inverse; a small lambda keeps J+ bounded near
            singularities).
    """

    kp: jax.Array
    kd: jax.Array
    kx: jax.Array
    k_post: jax.Array
    ki: jax.Array
    force_window: jax.Array
    damping: jax.Array


def default_arm_gains(dtype=jnp.float32) -> ArmGains:
    """Gains that are stable with Euler at 2 ms and control at 2-4 ms (tested in tests/sim)."""
    return ArmGains(
        kp=jnp.asarray([300.0, 300.0, 150.0, 150.0, 40.0, 40.0, 20.0], dtype),
        kd=jnp.asarray([20.0, 20.0, 10.0, 10.0, 2.0, 2.0, 1.0], dtype),
        kx=jnp.asarray([20.0, 20.0, 20.0, 10.0, 10.0, 10.0], dtype),
        k_post=jnp.full((7,), 2.0, dtype),
        ki=jnp.full((6,), 10.0, dtype),
        force_window=jnp.asarray(1.0, dtype),
        damping=jnp.asarray(1e-2, dtype),
    )


class ArmReference(NamedTuple):
    """One sample of the desired end-effector trajectory (world frame).

    Attributes:
        pos: [3] x_d, position of the grasp site.
        vel: [3] xd_d.
        quat: [4] desired orientation of the hand frame, [w, x, y, z].
        omega: [3] desired angular velocity (world frame).
    """

    pos: jax.Array
    vel: jax.Array
    quat: jax.Array
    omega: jax.Array


class ArmControlState(NamedTuple):
    """Integrator/differentiator state of the arm controller.

    Attributes:
        q_des: [7] q_d, integral of qd_d (Eq. 5.6).
        qd_des: [7] qd_d of the previous control step (for qdd_d by differences).
        force_integral: [6] windowed integral of F_des - F (Eq. 5.8), N s.
    """

    q_des: jax.Array
    qd_des: jax.Array
    force_integral: jax.Array


def init_arm_control(spec: SceneSpec, data: mjx.Data) -> ArmControlState:
    """Controller state at the current joint positions, at rest, with no force history.

    Args:
        spec: static scene ids (needs ``spec.has_arm``).
        data: ``mjx.Data``.
    """
    q = data.qpos[np.asarray(spec.arm_qpos)]
    return ArmControlState(q_des=q, qd_des=jnp.zeros_like(q), force_integral=jnp.zeros(6, q.dtype))


def site_jacobian(spec: SceneSpec, model: mjx.Model, data: mjx.Data, site: int) -> jax.Array:
    """[6, 7] geometric Jacobian (linear; angular, world frame) of a hand site w.r.t. the arm.

    ``site`` must be on the hand body (``spec.grasp_site`` or ``spec.ft_site``).
    """
    jacp, jacr = _mjx.jac(model, data, data.site_xpos[site], spec.hand_body)
    dof = np.asarray(spec.arm_dof)
    return jnp.concatenate([jacp[dof].T, jacr[dof].T], axis=0)


def end_effector_pose(spec: SceneSpec, data: mjx.Data):
    """(pos [3], quat [4]) of the grasp site in the world frame."""
    return data.site_xpos[spec.grasp_site], mat_to_quat(data.site_xmat[spec.grasp_site])


def _pinv(jac, damping):
    """Damped least-squares inverse J^T (J J^T + lambda^2 I)^-1, [7, 6]."""
    jjt = jac @ jac.T + damping**2 * jnp.eye(jac.shape[0], dtype=jac.dtype)
    return jnp.linalg.solve(jjt, jac).T


def reference_joint_velocity(
    spec: SceneSpec,
    model: mjx.Model,
    data: mjx.Data,
    ref: ArmReference,
    q_post: jax.Array,
    gains: ArmGains,
) -> jax.Array:
    """qd_d [7] of Eq. (5.7): velocity-based inverse kinematics with nullspace posture.

    Args:
        spec, model, data: the scene.
        ref: desired end-effector sample (``ArmReference``).
        q_post: [7] default posture q_post, optimised in the nullspace of the hand motion.
        gains: ``ArmGains`` (uses kx, k_post, damping).
    """
    q = data.qpos[np.asarray(spec.arm_qpos)]
    pos, quat = end_effector_pose(spec, data)
    jac = site_jacobian(spec, model, data, spec.grasp_site)
    err = jnp.concatenate([ref.pos - pos, orientation_error(ref.quat, quat)])
    xd_r = jnp.concatenate([ref.vel, ref.omega]) + gains.kx * err
    pinv = _pinv(jac, gains.damping)
    null = jnp.eye(7, dtype=q.dtype) - pinv @ jac
    return pinv @ xd_r + null @ (gains.k_post * (q_post - q))


def inverse_dynamics_torque(
    spec: SceneSpec,
    model: mjx.Model,
    data: mjx.Data,
    q_des: jax.Array,
    qd_des: jax.Array,
    qdd_des: jax.Array,
    gains: ArmGains,
) -> jax.Array:
    """tau_p [7] of Eq. (5.6): M qdd_d + h + K_p (q_d - q) + K_d (qd_d - qd).

    Also the joint-space controller for joint DMPs (pass the DMP's q, qd, qdd).
    """
    qadr, dof = np.asarray(spec.arm_qpos), np.asarray(spec.arm_dof)
    q, qd = data.qpos[qadr], data.qvel[dof]
    mass = _mjx.full_m(model, data)[dof[:, None], dof[None, :]]
    h = data.qfrc_bias[dof] + model.dof_damping[dof] * qd
    return mass @ qdd_des + h + gains.kp * (q_des - q) + gains.kd * (qd_des - qd)


def arm_position_torque(
    spec: SceneSpec,
    model: mjx.Model,
    data: mjx.Data,
    ref: ArmReference,
    q_post: jax.Array,
    gains: ArmGains,
    state: ArmControlState,
    dt,
):
    """Eq. (5.6)-(5.7): tau_p [7] tracking ``ref``, and the advanced controller state.

    Args:
        spec, model, data: the scene.
        ref: desired end-effector sample.
        q_post: [7] nullspace posture.
        gains: ``ArmGains``.
        state: ``ArmControlState`` (``init_arm_control`` at the start).
        dt: control period in seconds (the integration/differentiation step of q_d).

    Returns:
        ``(tau_p, state)``.
    """
    qd_d = reference_joint_velocity(spec, model, data, ref, q_post, gains)
    qdd_d = (qd_d - state.qd_des) / dt
    q_d = state.q_des + qd_d * dt
    tau = inverse_dynamics_torque(spec, model, data, q_d, qd_d, qdd_d, gains)
    return tau, state._replace(q_des=q_d, qd_des=qd_d)


def arm_force_torque(
    spec: SceneSpec,
    model: mjx.Model,
    data: mjx.Data,
    force: jax.Array,
    force_des: jax.Array,
    gains: ArmGains,
    state: ArmControlState,
    dt,
):
    """Eq. (5.8): tau_f [7] = -J_ft^T (e + K_i integral_window e dt), e = F_des - F.

    Args:
        spec, model, data: the scene.
        force: [6] F, measured wrench acting on the robot (world frame, about the F/T site),
            e.g. ``read_sensors(...).contact_wrench_world``.
        force_des: [6] F_des in the same convention.
        gains: ``ArmGains`` (uses ki).
        state: ``ArmControlState`` (carries the windowed integral).
        dt: control period (s).

    Returns:
        ``(tau_f, state)``.
    """
    err = force_des - force
    decay = jnp.exp(-dt / gains.force_window)
    integral = state.force_integral * decay + err * dt
    jac = site_jacobian(spec, model, data, spec.ft_site)
    tau = -jac.T @ (err + gains.ki * integral)
    return tau, state._replace(force_integral=integral)


def arm_torque(
    spec: SceneSpec,
    model: mjx.Model,
    data: mjx.Data,
    ref: ArmReference,
    q_post: jax.Array,
    force_des: jax.Array,
    gains: ArmGains,
    state: ArmControlState,
    dt,
    force: jax.Array | None = None,
):
    """Eq. (5.9): tau_arm = tau_p (Eq. 5.6-5.7) + tau_f (Eq. 5.8).

    ``force`` defaults to the sensed contact wrench (world frame, hand weight removed).
    """
    if force is None:
        force = read_sensors(spec, model, data).contact_wrench_world
    tau_p, state = arm_position_torque(spec, model, data, ref, q_post, gains, state, dt)
    tau_f, state = arm_force_torque(spec, model, data, force, force_des, gains, state, dt)
    return tau_p + tau_f, state


class FingerGains(NamedTuple):
    """Gains of Eq. (5.10) for fingers f1, f2, f3 and the spread (a pytree).

    Attributes:
        kp, kd: [3] position PD on the proximal joints (N m / rad, N m s / rad).
        kf, ki: [3] knuckle-torque P (dimensionless) and I (1/s) gains.
        kp_spread, kd_spread: [] spread PD (position only, as on the BH-280).
        max_integral: [] clip of the torque-error integral (N m s), against wind-up.
    """

    kp: jax.Array
    kd: jax.Array
    kf: jax.Array
    ki: jax.Array
    kp_spread: jax.Array
    kd_spread: jax.Array
    max_integral: jax.Array


def default_finger_gains(dtype=jnp.float32) -> FingerGains:
    """Stable finger gains for Euler at 2 ms."""
    return FingerGains(
        kp=jnp.full((3,), 2.0, dtype),
        kd=jnp.full((3,), 0.05, dtype),
        kf=jnp.full((3,), 1.0, dtype),
        ki=jnp.full((3,), 20.0, dtype),
        kp_spread=jnp.asarray(2.0, dtype),
        kd_spread=jnp.asarray(0.05, dtype),
        max_integral=jnp.asarray(0.05, dtype),
    )


def finger_torque(
    spec: SceneSpec,
    model: mjx.Model,
    data: mjx.Data,
    q_des: jax.Array,
    qd_des: jax.Array,
    torque_des: jax.Array,
    spread_des: jax.Array,
    gains: FingerGains,
    integral: jax.Array,
    dt,
    torque: jax.Array | None = None,
):
    """Eq. (5.10): tau_finger = PD_position + PI_force, per finger; spread PD.

    Args:
        spec, model, data: the scene.
        q_des, qd_des: [3] desired proximal joint positions and velocities of f1, f2, f3.
        torque_des: [3] desired knuckle torques (+ squeezes; 0 makes the fingers compliant).
        spread_des: [] desired spread angle.
        gains: ``FingerGains``.
        integral: [3] integral of the knuckle-torque error (controller state; start at zeros).
        dt: control period (s).
        torque: [3] measured knuckle torques (default: the sensors).

    Returns:
        ``(tau_fingers [3], tau_spread [], integral [3])``.
    """
    if torque is None:
        torque = read_sensors(spec, model, data).finger_torque
    qadr, dof = np.asarray(spec.finger_qpos), np.asarray(spec.finger_dof)
    q, qd = data.qpos[qadr], data.qvel[dof]
    err = torque_des - torque
    integral = jnp.clip(integral + err * dt, -gains.max_integral, gains.max_integral)
    pd = gains.kp * (q_des - q) + gains.kd * (qd_des - qd)
    tau = pd + gains.kf * err + gains.ki * integral + data.qfrc_bias[dof]
    s, sd = data.qpos[spec.spread_qpos], data.qvel[spec.spread_dof]
    tau_spread = (
        gains.kp_spread * (spread_des - s) - gains.kd_spread * sd + data.qfrc_bias[spec.spread_dof]
    )
    return tau, tau_spread, integral


def compose_ctrl(
    spec: SceneSpec,
    base_ctrl: jax.Array,
    arm: jax.Array | None = None,
    fingers: jax.Array | None = None,
    spread: jax.Array | None = None,
) -> jax.Array:
    """[nu] control vector: ``base_ctrl`` with the arm [7], finger [3] and spread [] torques set."""
    ctrl = jnp.asarray(base_ctrl)
    if arm is not None:
        ctrl = ctrl.at[np.asarray(spec.arm_act)].set(arm)
    if fingers is not None:
        ctrl = ctrl.at[np.asarray(spec.finger_act)].set(fingers)
    if spread is not None:
        ctrl = ctrl.at[spec.spread_act].set(spread)
    return ctrl


def posture_ctrl(
    spec: SceneSpec,
    model: mjx.Model,
    data: mjx.Data,
    base_ctrl: jax.Array,
    q_arm: jax.Array,
    q_fingers: jax.Array | None = None,
    spread: jax.Array | None = None,
    gains: ArmGains | None = None,
    finger_gains: FingerGains | None = None,
) -> jax.Array:
    """[nu] control holding a posture: Eq. (5.6) with qd_d = qdd_d = 0, finger PD + gravity.

    Stateless (no integrators), so the same law is easy to mirror in plain MuJoCo (the MJX vs
    MuJoCo tests do). Actuators other than the arm and hand keep ``base_ctrl``.

    Args:
        spec, model, data: the scene.
        base_ctrl: [nu] control of the other actuators (e.g. the keyframe's).
        q_arm: [7] arm posture.
        q_fingers: [3] proximal finger joint targets (default: open, 0).
        spread: [] spread target (default 0).
        gains, finger_gains: defaults ``default_arm_gains()``, ``default_finger_gains()``.
    """
    dtype = data.qpos.dtype
    gains = default_arm_gains(dtype) if gains is None else gains
    fg = default_finger_gains(dtype) if finger_gains is None else finger_gains
    zeros = jnp.zeros(7, dtype)
    tau = inverse_dynamics_torque(spec, model, data, q_arm, zeros, zeros, gains)
    q_f = jnp.zeros(3, dtype) if q_fingers is None else q_fingers
    dof = np.asarray(spec.finger_dof)
    q, qd = data.qpos[np.asarray(spec.finger_qpos)], data.qvel[dof]
    tau_f = fg.kp * (q_f - q) - fg.kd * qd + data.qfrc_bias[dof]
    s_des = jnp.zeros((), dtype) if spread is None else spread
    s, sd = data.qpos[spec.spread_qpos], data.qvel[spec.spread_dof]
    tau_s = fg.kp_spread * (s_des - s) - fg.kd_spread * sd + data.qfrc_bias[spec.spread_dof]
    return compose_ctrl(spec, base_ctrl, tau, tau_f, tau_s)
