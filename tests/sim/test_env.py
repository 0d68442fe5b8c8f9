"""Batched reset with randomisation, pure step, divergence flags and sensor conventions.

One compiled batched reset and one compiled batched step loop (flashlight scene, batch 4) serve
the reset and NaN-isolation tests; the sensor-convention tests use plain MuJoCo data read out
through ``read_sensors`` (no compile).
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx
from sim_testing import compile_fast

from jaxasm import sim
from jaxasm.sim import control

BATCH, STEPS = 4, 40


@pytest.fixture(scope="module")
def flashlight(scene_loader):
    return scene_loader("flashlight")


@pytest.fixture(scope="module")
def batched_reset(flashlight):
    spec, _, model = flashlight

    def fn(model, key):  # in_axes (Nones and zeros, not arrays) is rebuilt outside
        batched, _, states = sim.reset_batch(spec, model, key, BATCH)
        return batched, states

    compiled = compile_fast(fn, model, jax.random.key(0))
    return (lambda key: compiled(model, key)), sim.randomized_in_axes(model)


@pytest.fixture(scope="module")
def batched_steps(flashlight, batched_reset):
    """Compiled: (batched model, batched states) -> (qpos [B, T, nq], diverged [B, T])."""
    spec, mj_model, model = flashlight
    _, in_axes = batched_reset
    home = jnp.asarray(mj_model.key_qpos[spec.home_key])[np.asarray(spec.arm_qpos)]

    def one(m, state):
        def body(state, _):
            ctrl = control.posture_ctrl(spec, m, state.data, state.data.ctrl, home)
            state = sim.step(spec, m, state, ctrl, 2)
            return state, (state.data.qpos, state.diverged)

        return jax.lax.scan(body, state, None, length=STEPS)[1]

    fn = jax.vmap(one, in_axes=(in_axes, 0))
    compiled, _ = batched_reset
    model_b, states = compiled(jax.random.key(0))
    return compile_fast(fn, model_b, states)


def test_reset_is_reproducible_and_randomised(flashlight, batched_reset):
    spec, mj_model, model = flashlight
    compiled, _ = batched_reset
    model_a, states_a = compiled(jax.random.key(7))
    model_b, states_b = compiled(jax.random.key(7))
    model_c, states_c = compiled(jax.random.key(8))
    qa, qb, qc = (np.asarray(s.data.qpos) for s in (states_a, states_b, states_c))
    np.testing.assert_array_equal(qa, qb)
    np.testing.assert_array_equal(np.asarray(model_a.body_mass), np.asarray(model_b.body_mass))
    assert not np.allclose(qa, qc)
    # Object noise: planar offsets within the scene's +-4 cm, different per rollout.
    adr = spec.object_qpos[0]
    home = mj_model.key_qpos[spec.home_key]
    dxy = qa[:, adr : adr + 2] - home[adr : adr + 2]
    assert np.all(np.abs(dxy) <= spec.pos_noise + 1e-6)
    assert np.unique(np.round(dxy, 6), axis=0).shape[0] == BATCH
    np.testing.assert_allclose(qa[:, adr + 2], home[adr + 2], atol=1e-6)  # still on the table
    # Model randomisation: object mass and friction scaled within the default ranges.
    body, geom = spec.object_body[0], spec.object_geoms[0]
    scale = np.asarray(model_a.body_mass)[:, body] / mj_model.body_mass[body]
    assert np.all((scale >= 0.8 - 1e-6) & (scale <= 1.2 + 1e-6)) and np.ptp(scale) > 0
    f = np.asarray(model_a.geom_friction)[:, geom, 0] / mj_model.geom_friction[geom, 0]
    assert np.all((f >= 0.7 - 1e-6) & (f <= 1.3 + 1e-6)) and np.ptp(f) > 0
    # The arm is not randomised and starts at rest at the home posture.
    np.testing.assert_allclose(
        qa[:, : spec.object_qpos[0]],
        np.broadcast_to(home[: spec.object_qpos[0]], (BATCH, spec.object_qpos[0])),
        atol=1e-6,
    )
    assert not np.any(np.asarray(states_a.diverged))


@pytest.mark.timeout(300)
def test_nan_environment_leaves_the_others_unchanged(batched_reset, batched_steps):
    compiled, _ = batched_reset
    model_b, states = compiled(jax.random.key(3))
    qvel = states.data.qvel
    bad = states._replace(
        data=states.data.replace(
            qvel=qvel.at[2, 0].set(jnp.nan).at[1, 3].set(1e4)  # env 2 NaN, env 1 runaway
        )
    )
    q_clean, div_clean = jax.device_get(batched_steps(model_b, states))
    q_bad, div_bad = jax.device_get(batched_steps(model_b, bad))
    assert not div_clean.any()
    np.testing.assert_array_equal(div_bad[:, -1], [False, True, True, False])
    assert div_bad[1:3, 0].all()  # flagged at the first step
    for env in (0, 3):  # bit-identical: lanes of a vmapped step do not interact
        np.testing.assert_array_equal(q_bad[env], q_clean[env])
    assert np.isfinite(q_bad[1]).all()  # frozen at its last finite state, not propagated


def test_is_diverged_flags_nan_inf_and_runaway(flashlight):
    spec, mj_model, _ = flashlight
    d = mujoco.MjData(mj_model)
    mujoco.mj_resetDataKeyframe(mj_model, d, spec.home_key)
    data = mjx.put_data(mj_model, d)
    assert not sim.is_diverged(spec, data)
    assert sim.is_diverged(spec, data.replace(qvel=data.qvel.at[0].set(jnp.inf)))
    assert sim.is_diverged(spec, data.replace(qpos=data.qpos.at[3].set(jnp.nan)))
    assert sim.is_diverged(spec, data.replace(qvel=data.qvel.at[5].set(2 * spec.max_speed)))
    obj = spec.object_qpos[0]
    assert sim.is_diverged(spec, data.replace(qpos=data.qpos.at[obj].set(1e3)))


def _held_data(spec, m, steps=500, xfrc=None, finger_push=None):
    """MuJoCo data after holding the home posture (PD + bias), optionally with applied loads."""
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, spec.home_key)
    qa, va = list(spec.arm_qpos), list(spec.arm_dof)
    q0 = d.qpos[qa].copy()
    kd = np.array([30.0, 30.0, 15.0, 15.0, 3.0, 3.0, 2.0])
    for _ in range(steps):
        d.ctrl[list(spec.arm_act)] = 300 * (q0 - d.qpos[qa]) - kd * d.qvel[va] + d.qfrc_bias[va]
        vf = list(spec.finger_dof)
        d.ctrl[list(spec.finger_act)] = (
            2 * (0.3 - d.qpos[list(spec.finger_qpos)]) - 0.05 * d.qvel[vf] + d.qfrc_bias[vf]
        )
        if xfrc is not None:
            body, wrench = xfrc
            d.xfrc_applied[body] = wrench
        if finger_push is not None:  # a force at a point: a wrench about the body's COM
            body, force, point = finger_push
            torque = np.cross(point - d.xipos[body], force)
            d.xfrc_applied[body] = np.concatenate([force, torque])
        mujoco.mj_step(m, d)
    mujoco.mj_forward(m, d)  # loads still applied: sensors see the loaded equilibrium
    return d


def test_wrist_wrench_sign_convention(flashlight):
    """At rest the hand's weight pulls the arm down; an upward push shows as +z contact force."""
    spec, m, model = flashlight
    hand_mass = m.body_subtreemass[spec.hand_body]
    d = _held_data(spec, m)
    s = sim.read_sensors(spec, model, mjx.put_data(m, d))
    np.testing.assert_allclose(s.wrist_wrench_world[:3], [0, 0, -9.81 * hand_mass], atol=0.05)
    np.testing.assert_allclose(s.contact_wrench_world, np.zeros(6), atol=0.05)
    # Proper acceleration: +g upwards at rest, in the hand frame.
    rot = d.site_xmat[spec.imu_site].reshape(3, 3)
    np.testing.assert_allclose(rot @ np.asarray(s.hand_acc), [0, 0, 9.81], atol=0.05)
    # The environment pushes the hand up with 5 N at the grasp site (an xfrc on the hand body).
    push = np.array([0.0, 0.0, 5.0])
    d = _held_data(spec, m, xfrc=(spec.hand_body, np.concatenate([push, np.zeros(3)])))
    s = sim.read_sensors(spec, model, mjx.put_data(m, d))
    np.testing.assert_allclose(s.contact_wrench_world[:3], push, atol=0.1)
    # Torque about the F/T site of a force applied at the hand's center of mass.
    lever = d.xipos[spec.hand_body] - d.site_xpos[spec.ft_site]
    np.testing.assert_allclose(s.contact_wrench_world[3:], np.cross(lever, push), atol=0.02)
    # Hand frame = rotation of the world-frame wrench into the F/T site frame.
    rot = d.site_xmat[spec.ft_site].reshape(3, 3)
    np.testing.assert_allclose(s.contact_wrench[:3], rot.T @ push, atol=0.1)


def test_knuckle_torque_is_positive_when_squeezing(flashlight):
    """Pushing a distal link open (as an object would) reads as a positive knuckle torque."""
    spec, m, model = flashlight
    base = _held_data(spec, m)
    s0 = np.asarray(sim.read_sensors(spec, model, mjx.put_data(m, base)).finger_torque)
    body = m.body("f3_dist").id
    # Finger 3 closes towards the hand's +x; an object on its inner side pushes along -x.
    d = _held_data(spec, m)
    rot = d.xmat[body].reshape(3, 3)
    point = d.xpos[body] + rot @ np.array([0.01, 0, 0.04])
    d = _held_data(spec, m, finger_push=(body, rot @ np.array([-2.0, 0, 0]), point))
    s = np.asarray(sim.read_sensors(spec, model, mjx.put_data(m, d)).finger_torque)
    np.testing.assert_allclose(s[2] - s0[2], 0.08, rtol=0.1)  # 2 N, 4 cm from the knuckle
    np.testing.assert_allclose(s[:2], s0[:2], atol=0.01)


def test_pads_sense_the_chopstick_grip(scene_loader):
    spec, m, model = scene_loader("box")
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, spec.home_key)
    for _ in range(100):
        mujoco.mj_step(m, d)
    data = mjx.put_data(m, d)
    pads = [np.asarray(sim.sensor(spec, data, f"cs{i}_pad_{s}"))[0] for i in (1, 2) for s in "ab"]
    np.testing.assert_allclose(pads, 10.0, rtol=0.05)  # the 10 N grip of Sec. 4.3.6
    assert sim.read_sensors(spec, model, data).wrist_wrench is None  # no arm in this scene
