"""DMP policy rollouts in MJX: a batch of three grasps of the flashlight (Sec. 5.3.6).

One compiled, vmapped ``policy_rollout`` (batch 3, 300 control steps of 4 ms): a Cartesian DMP
moves the hand 6.5 cm from the pre-grasp until the flashlight sits between the distal links,
then the fingers close with the position PD (target a little past contact) + knuckle-torque PI
of Eq. (5.10) towards set points of 0.1 N m on fingers 1 and 2 and 0.2 N m on finger 3, which
opposes both (the knuckle sensors measure the torque on the distal links, so this is a
fingertip grasp).

* rollout 0: plain; rollout 1: sensor coupling (the plan is pulled towards the sensed
  flashlight position, ``coupling_params`` = gain); rollout 2: a NaN goal, which must set
  ``diverged`` and leave the others valid.
"""

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from jaxasm_testing import min_jerk
from mujoco import mjx
from sim_testing import compile_fast

from jaxasm import dmp, sim

N_STEPS, N_SUB, CLOSE_AT = 300, 2, 175
TORQUE_DES = np.array([0.1, 0.1, 0.2], np.float32)  # finger 3 balances fingers 1 and 2
FINGER_TARGET = 0.3  # rad, a little past the contact at ~0.1 rad: the torque PI sets the squeeze
GRASP_OFFSET = 0.065  # grasp site this far before the flashlight's axis: distal links around it
NEARER = 0.20  # m, the flashlight moved towards the robot from its nominal pose


def pull_to_object(sensors, pos, vel, phase, gain):
    """C_t = gain (object position - plan position), fed by the sensed object pose."""
    del vel, phase
    return gain * (sensors.object_pos[0] - pos)


@pytest.fixture(scope="module")
def grasps(scene_loader):
    spec, mj_model, model = scene_loader("flashlight")
    dt = N_SUB * spec.timestep
    cfg = dmp.DMPConfig(3, n_basis=10)
    rcfg = sim.RolloutConfig(dmp=cfg, n_steps=N_STEPS, n_substeps=N_SUB, coupling=pull_to_object)
    d = mujoco.MjData(mj_model)  # the home state (sim.reset is tested in test_env.py)
    mujoco.mj_resetDataKeyframe(mj_model, d, spec.home_key)
    # The flashlight 20 cm nearer than the scene's nominal pose (33 cm ahead, for the grid of
    # Fig. 5.6): 13 cm before the pre-grasp, the short reach this test was built around.
    d.qpos[spec.object_qpos[0]] -= NEARER
    mujoco.mj_forward(mj_model, d)
    state0 = sim.SimState(mjx.put_data(mj_model, d), jnp.zeros((), bool))
    start = np.asarray(state0.data.site_xpos[spec.grasp_site])
    obj = np.asarray(state0.data.xpos[spec.object_body[0]])
    target = np.array([obj[0] - GRASP_OFFSET, obj[1], start[2]])
    demo, _, _ = min_jerk(start, target, 151, duration=0.6)
    params = dmp.fit(cfg, demo.astype(np.float32), dt)
    fingers = np.zeros((N_STEPS, 3), np.float32)
    fingers[CLOSE_AT:] = FINGER_TARGET
    torque = np.zeros((N_STEPS, 3), np.float32)
    torque[CLOSE_AT:] = TORQUE_DES
    base = sim.cartesian_policy(
        spec,
        params,
        state0.data,
        fingers=jnp.asarray(fingers),
        finger_torque_des=jnp.asarray(torque),
        coupling_params=jnp.zeros(()),
    )
    nan_goal = params.goal.at[0].set(jnp.nan)
    policies = jax.tree.map(lambda *x: jnp.stack(x), base, base, base)
    policies = policies._replace(
        params=policies.params._replace(goal=policies.params.goal.at[2].set(nan_goal)),
        coupling_params=jnp.array([0.0, 30.0, 0.0]),
    )

    def fn(model, state0, policies):
        return jax.vmap(functools.partial(sim.policy_rollout, spec, rcfg, model, state0))(policies)

    out = compile_fast(fn, model, state0, policies)(model, state0, policies)
    return spec, params, cfg, dt, jax.device_get(out)


@pytest.mark.timeout(400)
def test_rollout_shapes_and_phase_alignment(grasps):
    spec, params, cfg, dt, out = grasps
    assert out.qpos.shape == (3, N_STEPS, spec.nq)
    assert out.sensors.finger_torque.shape == (3, N_STEPS, 3)
    assert out.sensors.wrist_wrench.shape == (3, N_STEPS, 6)
    phase = out.phase[0]
    assert phase[0] == 1.0 and np.all(np.diff(phase) < 0)
    # Uncoupled rollout: the plan is exactly the DMP's own rollout (same steps, same phase).
    ref = dmp.rollout(cfg, params, N_STEPS, dt)
    np.testing.assert_allclose(out.dmp_pos[0], ref.pos, atol=1e-5)
    np.testing.assert_allclose(out.phase[0], ref.phase, rtol=1e-5)


def test_rollout_tracks_and_grasps(grasps):
    spec, params, cfg, dt, out = grasps
    err = np.linalg.norm(out.ee_pos[0] - out.dmp_pos[0], axis=1)
    assert err[:CLOSE_AT].max() < 0.01  # free-space tracking of the plan (Eq. 5.6-5.7)
    torque = out.sensors.finger_torque[0, -25:].mean(axis=0)
    print("knuckle torques at the end:", torque)
    np.testing.assert_allclose(torque, TORQUE_DES, rtol=0.2)  # Eq. (5.10) force PI
    quat = out.sensors.object_quat[0, -1, 0]
    tilt = 2 * np.arccos(np.clip(np.hypot(quat[0], quat[3]), 0, 1))
    assert tilt < 0.1  # the flashlight was grasped, not knocked over
    assert out.sensors.finger_pressure[0, -1, :3].max() > 0.05  # fingertip pads in contact


def test_coupling_and_divergence_flags(grasps):
    spec, params, cfg, dt, out = grasps
    np.testing.assert_array_equal(out.diverged, [False, False, True])
    assert out.valid[:2].all() and not out.valid[2, -1]
    assert np.isfinite(out.qpos[:2]).all()
    # The coupled plan is pulled towards the flashlight (ahead of the hand in +x).
    lead = out.dmp_pos[1, 50:CLOSE_AT, 0] - out.dmp_pos[0, 50:CLOSE_AT, 0]
    assert lead.min() > 0 and lead.max() > 0.005


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_joint_space_rollout_tracks(scene_loader):
    """A 7-D joint DMP through Eq. (5.6) (q_d, qd_d, qdd_d from the DMP) in the head scene."""
    spec, mj_model, model = scene_loader("head")
    dt = N_SUB * spec.timestep
    cfg = dmp.DMPConfig(7, n_basis=10)
    d = mujoco.MjData(mj_model)
    mujoco.mj_resetDataKeyframe(mj_model, d, spec.home_key)
    mujoco.mj_forward(mj_model, d)
    state0 = sim.SimState(mjx.put_data(mj_model, d), jnp.zeros((), bool))
    q0 = d.qpos[list(spec.arm_qpos)]
    demo, _, _ = min_jerk(q0, q0 + np.array([0.3, -0.2, 0.2, 0.3, 0.2, -0.2, 0.3]), 201, 0.8)
    params = dmp.fit(cfg, demo.astype(np.float32), dt)
    policy = sim.cartesian_policy(spec, params, state0.data)
    rcfg = sim.RolloutConfig(dmp=cfg, n_steps=250, space="joint", n_substeps=N_SUB)

    def fn(model, state0, policy):
        return sim.policy_rollout(spec, rcfg, model, state0, policy)

    out = jax.device_get(compile_fast(fn, model, state0, policy)(model, state0, policy))
    q = out.qpos[:, list(spec.arm_qpos)]
    err = np.abs(q - out.dmp_pos).max()
    print(f"joint tracking: max {err:.2e} rad")
    assert not out.diverged and err < 0.02
    np.testing.assert_allclose(q[-1], demo[-1], atol=5e-3)
