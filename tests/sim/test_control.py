"""Controllers of Sec. 5.3.4 in MJX: free-space tracking (Eq. 5.6-5.7) and force control (5.8-5.9).

Both tests run one compiled control episode in the head scene (the arm's home posture points the
hand down over the table), control period 4 ms (2 physics steps of 2 ms, near the thesis's
300 Hz), float32.

* Tracking: a 1 s minimum-jerk move of the grasp site by (10, 10, -10) cm with the hand
  orientation held; required max position error <= ``TRACK_MAX`` during the move, <= ``TRACK_END``
  0.2 s after it, orientation error <= ``ORI_MAX``. Measured: 1.3 mm max, 0.03 mm at the end.
* Force: the hand descends until its fingertips touch the table, then Eq. (5.9) with F_des =
  +10 N (the table pushing up on the robot; Eq. 5.8 sign as in DESIGN.md errata) and the
  task-space feedback K_x and posture gain switched off (joint PD around q_d plus the force PI,
  window W = 1 s, K_i = 20/s). Against a rigid table the windowed PI settles at
  F = F_des (1 + K_i W) / (2 + K_i W) = 0.955 F_des; required: mean contact force over the last
  0.2 s within ``FORCE_RTOL`` of F_des and within 5 % of that steady state, standard deviation
  below 0.3 N. Measured: 9.58 N.
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from jaxasm_testing import min_jerk
from mujoco import mjx
from sim_testing import compile_fast

from jaxasm import sim
from jaxasm.sim import control, spatial

N_SUB, T = 2, 650
TRACK_MAX, TRACK_END, ORI_MAX = 5e-3, 1e-3, 0.02
F_DES, FORCE_RTOL = 10.0, 0.1
CONTACT_Z = 0.0748  # grasp-site height at which the open fingertips touch the table


@pytest.fixture(scope="module")
def episode(scene_loader):
    """Compiled (ref_pos, ref_vel, f_des, use_force, gains, force_gains) -> traces."""
    spec, mj_model, model = scene_loader("head")
    d = mujoco.MjData(mj_model)
    mujoco.mj_resetDataKeyframe(mj_model, d, spec.home_key)
    mujoco.mj_forward(mj_model, d)
    data0 = mjx.put_data(mj_model, d)
    dt = N_SUB * spec.timestep

    def run(model, data0, ref_pos, ref_vel, f_des, use_force, gains, force_gains, fingers):
        state = sim.SimState(data0, jnp.zeros((), bool))
        arm = control.init_arm_control(spec, data0)
        q_post = data0.qpos[np.asarray(spec.arm_qpos)]
        _, quat0 = control.end_effector_pose(spec, data0)
        fg = control.default_finger_gains()

        def body(carry, inp):
            state, arm, integral = carry
            p, v, f, u = inp
            data = state.data
            sens = sim.read_sensors(spec, model, data)
            g = jax.tree.map(lambda a, b: jnp.where(u > 0, b, a), gains, force_gains)
            ref = control.ArmReference(p, v, quat0, jnp.zeros(3))
            tau_p, arm = control.arm_position_torque(spec, model, data, ref, q_post, g, arm, dt)
            # The force loop (and its integral) runs only while it is switched on.
            force = jnp.where(u > 0, sens.contact_wrench_world, f)
            tau_f, arm = control.arm_force_torque(spec, model, data, force, f, g, arm, dt)
            zeros = jnp.zeros(3)
            tf, ts, integral = control.finger_torque(
                spec, model, data, fingers, zeros, zeros, jnp.zeros(()), fg, integral, dt
            )
            ctrl = control.compose_ctrl(spec, data.ctrl, tau_p + u * tau_f, tf, ts)
            state = sim.step(spec, model, state, ctrl, N_SUB)
            pos, quat = control.end_effector_pose(spec, state.data)
            ori = jnp.linalg.norm(spatial.orientation_error(quat0, quat))
            return (state, arm, integral), (pos, ori, sens.contact_wrench_world, state.diverged)

        carry = (state, arm, jnp.zeros(3))
        return jax.lax.scan(body, carry, (ref_pos, ref_vel, f_des, use_force))[1]

    gains = control.default_arm_gains()
    args = (
        model,
        data0,
        jnp.zeros((T, 3)),
        jnp.zeros((T, 3)),
        jnp.zeros((T, 6)),
        jnp.zeros(T),
        gains,
        gains,
        jnp.zeros(3),
    )
    compiled = compile_fast(run, *args)
    start = d.site_xpos[spec.grasp_site].copy()

    def call(*a):
        return jax.device_get(compiled(model, data0, *a, jnp.zeros(3)))

    return call, start, dt


def _reference(start, goal, n_move):
    pos, vel, _ = min_jerk(start, goal, n_move, duration=1.0 if n_move == 250 else 0.4)
    pad = T - n_move
    ref_pos = np.concatenate([pos, np.repeat(pos[-1:], pad, 0)]).astype(np.float32)
    ref_vel = np.concatenate([vel, np.zeros((pad, 3))]).astype(np.float32)
    return ref_pos, ref_vel


@pytest.mark.timeout(400)
def test_free_space_tracking(episode):
    run, start, dt = episode
    ref_pos, ref_vel = _reference(start, start + np.array([0.1, 0.1, -0.1]), 250)
    gains = control.default_arm_gains()
    pos, ori, _, diverged = run(
        ref_pos, ref_vel, np.zeros((T, 6), np.float32), np.zeros(T, np.float32), gains, gains
    )
    err = np.linalg.norm(pos - ref_pos, axis=1)
    print(f"tracking: max {err.max():.2e} m, final {err[-1]:.2e} m, orientation {ori.max():.2e}")
    assert not diverged.any()
    assert err.max() <= TRACK_MAX
    assert err[-1] <= TRACK_END
    assert ori.max() <= ORI_MAX


@pytest.mark.timeout(400)
def test_force_control_holds_contact_force(episode):
    run, start, dt = episode
    goal = np.array([start[0], start[1], CONTACT_Z])
    ref_pos, ref_vel = _reference(start, goal, 100)  # descend in 0.4 s, then press
    f_des = np.zeros((T, 6), np.float32)
    f_des[100:, 2] = F_DES
    use = np.zeros(T, np.float32)
    use[100:] = 1.0
    gains = control.default_arm_gains()._replace(ki=jnp.full(6, 20.0))
    force_gains = gains._replace(kx=jnp.zeros(6), k_post=jnp.zeros(7))
    pos, _, wrench, diverged = run(ref_pos, ref_vel, f_des, use, gains, force_gains)
    last = wrench[-int(0.2 / dt) :, 2]
    print(f"force: mean {last.mean():.2f} N, std {last.std():.3f} N (F_des {F_DES} N)")
    assert not diverged.any()
    assert abs(last.mean() - F_DES) <= FORCE_RTOL * F_DES
    k_w = 20.0 * float(gains.force_window)
    np.testing.assert_allclose(last.mean(), F_DES * (1 + k_w) / (2 + k_w), rtol=0.05)
    assert last.std() <= 0.3
    # Position control alone does not regulate the force: the integrated q_d of Eq. (5.7) keeps
    # pushing against the table (about 60 N here), which is why Sec. 5.3.3 adapts the plan.
    _, _, wrench0, _ = run(ref_pos, ref_vel, f_des, np.zeros(T, np.float32), gains, gains)
    assert abs(wrench0[-int(0.2 / dt) :, 2].mean() - F_DES) > 0.5 * F_DES
