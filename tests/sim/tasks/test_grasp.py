"""Task ``"grasp"`` (Sec. 5.3.5-5.3.6): the protocol, and Eq. (5.4)-(5.5) in the grasp loop.

One compiled program serves every rollout here: ``tasks.batch_rollouts`` of the task (rollout,
cost, outcome) at batch 2, from the flashlight placed at two given offsets (``place``), on a
short task (1.0 s approach, 0.12 s closing, 0.02 s lift). It is called four times:

0. by ``check_protocol`` (the demonstrated policy and its NaN copy, the offsets ``reset`` draws
   from the protocol's key);
1. open loop (zeta = 0) with the flashlight at its nominal pose and at offset A; row 0 gives the
   expected sensor trajectory F_des (Sec. 5.3.5);
2. with that F_des: "force_control" and "adaptive" at offset A (flashlight 16 cm closer: the palm
   alone touches its near side, a single contact);
3. "adaptive" and "force_control" at offset B (5 cm to the side of fingers 1 and 2: their tips
   touch it).

Checks: the protocol's shapes and NaN flagging; the adapted plan gives way along F - F_des, i.e.
AWAY from the flashlight (F is the wrench on the robot, so this is the direction opposite to the
force the hand exerts on the object); zeta equals K1 K2 (F - F_des) (low-pass filtered)
recomputed in float64 NumPy for the nine rows (wrist wrench and knuckle torques, Eq. 5.4,
J_sensor = I); the adapted position and finger plans equal independent float64 NumPy integrations
of Eq. (5.5) (ATS of Eq. 3.5 plus zeta) driven by the recorded zeta; cost and outcome against
NumPy recomputations; bad inputs raise ValueError.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jaxasm_testing import quat_matrix_np
from protocol_testing import check_protocol
from sim_testing import FAST_COMPILE

from jaxasm import dmp
from jaxasm.sim import tasks
from jaxasm.sim.tasks import grasp

CONFIG = grasp.GraspConfig(t_approach=1.0, t_close=0.12, t_lift=0.02)
OFFSET_A = (-0.16, 0.0)
OFFSET_B = (0.0, 0.05)


def stack(*trees):
    return jax.tree.map(lambda *a: jnp.stack([jnp.asarray(x) for x in a]), *trees)


def reset_offsets(config, key, batch):
    """The offsets ``reset`` draws for ``batch_environments(task, model, key, batch)``."""
    keys = jax.random.split(key, batch)
    return jnp.stack([grasp.draw_offset(config, jax.random.fold_in(k, 1)) for k in keys])


@pytest.fixture(scope="module")
def task():
    return tasks.load("grasp", CONFIG)


@pytest.fixture(scope="module")
def program(task):
    """``run(params [2], offsets [2, 2]) -> tasks.Batch``, compiled once."""

    def fn(params, offsets):
        states = jax.vmap(lambda o: grasp.place(task.config, task.model, o))(offsets)
        return tasks.batch_rollouts(task, params, None, states=states)

    def strong(tree):  # one set of argument types for every call (no weak types)
        return jax.tree.map(lambda x: jnp.asarray(np.asarray(x)), tree)

    demo = task.demonstration(task.model).params
    offsets = jnp.zeros((2, 2), jnp.float32)
    compiled = jax.jit(fn).lower(strong(stack(demo, demo)), offsets).compile(FAST_COMPILE)
    return lambda p, o: jax.device_get(compiled(strong(p), jnp.asarray(o, jnp.float32)))


@pytest.fixture(scope="module")
def protocol(task, program):
    def run(params, key):
        return program(params, reset_offsets(task.config, key, 2))

    return check_protocol(task, jax.random.key(0), run=run)


@pytest.fixture(scope="module")
def runs(task, program):
    demo = task.demonstration(task.model).params
    first = program(stack(demo, demo), [(0.0, 0.0), OFFSET_A])
    params = grasp.record_expected(demo, jax.tree.map(lambda a: a[0], first.trace))

    def mode(name):
        return params._replace(flags=grasp.mode_flags(name))

    at_a = program(stack(mode("force_control"), mode("adaptive")), [OFFSET_A, OFFSET_A])
    at_b = program(stack(mode("adaptive"), mode("force_control")), [OFFSET_B, OFFSET_B])
    # Rows of ``second``: force control at A, adaptive at A, adaptive at B.
    second = jax.tree.map(lambda a, b: np.concatenate([a, b[:1]]), at_a, at_b)
    return task.model.spec, params, first, second


def test_protocol(task, protocol):
    trace = protocol.trace
    # Row 0 started where ``reset`` put the flashlight: the nominal pose plus the drawn offset,
    # inside the rectangle of the Fig. 5.6 grid.
    offset = np.asarray(reset_offsets(task.config, jax.random.key(0), 2)[0])
    low, high = task.config.offset_bounds()
    assert np.all(offset >= low) and np.all(offset <= high) and np.abs(offset).max() > 1e-3
    nominal = np.asarray(task.model.home.xpos[task.model.spec.object_body[0]])
    np.testing.assert_allclose(trace.world.pos[0, 0, :2] - nominal[:2], offset, atol=1e-5)
    # ``reset`` is ``place`` of ``draw_offset`` (the program above runs those two): the home
    # data's structure and shapes, not diverged (traced only; running it would compile it).
    state = jax.eval_shape(lambda k: task.reset(task.model, k), jax.random.key(1))
    home = jax.eval_shape(lambda: task.model.home)
    assert jax.tree.structure(state.data) == jax.tree.structure(home)
    assert jax.tree.leaves(state.data) == jax.tree.leaves(home)
    assert state.diverged.shape == () and state.diverged.dtype == bool


def test_cost_and_outcome_match_numpy(runs):
    spec, params, first, second = runs
    for batch in (first, second):
        t = batch.trace
        # Lift test recomputed: rise of the flashlight, its z axis (third column of the rotation
        # matrix of the quaternion) against world z.
        w, x, y, z = np.moveaxis(t.world.quat[:, -1].astype(np.float64), -1, 0)
        axis_z = 1.0 - 2.0 * (x * x + y * y)
        tilt = np.arccos(np.clip(axis_z, -1.0, 1.0))
        lift = t.world.pos[:, -1, 2].astype(np.float64) - t.world.pos[:, 0, 2]
        np.testing.assert_allclose(batch.outcome.tilt, tilt, atol=1e-5)
        np.testing.assert_allclose(batch.outcome.lift, lift, atol=1e-6)
        ok = (lift >= CONFIG.lift_min) & (tilt < CONFIG.max_tilt) & ~t.diverged
        np.testing.assert_array_equal(batch.outcome.success, ok)
        np.testing.assert_array_equal(batch.outcome.knocked_over, tilt >= CONFIG.max_tilt)
        # c_t = dt |F_t - F_des,t|^2, the failure cost at the last step.
        err = t.sensors.wrench.astype(np.float64) - t.plan.wrench
        costs = CONFIG.dt(spec) * np.sum(err**2, axis=-1)
        costs[:, -1] += CONFIG.failure_cost * ~ok
        np.testing.assert_allclose(batch.costs, costs, rtol=1e-4, atol=1e-6)
        assert batch.valid.all() and t.valid.all()
    # The F_des of the force-control rows is the nominal open-loop wrench (step 2 of Fig. 5.5).
    np.testing.assert_array_equal(second.trace.plan.wrench[0], first.trace.sensors.wrench[0])
    np.testing.assert_array_equal(first.trace.plan.wrench, 0.0)
    # A short grasp (0.02 s lift) never passes the lift test: the failure cost is in every row.
    assert not second.outcome.success.any()


def test_adaptation_gives_way_from_the_contact(runs):
    spec, params, first, second = runs
    plan, sensors, world = second.trace.plan, second.trace.sensors, second.trace.world
    assert not first.trace.diverged.any() and not second.trace.diverged.any()
    expected = np.asarray(params.skill.expected_wrench, np.float64)
    n_a = CONFIG.steps(spec)[0]  # the plan adapts during the approach (zeta is held afterwards)
    for row, offset in ((1, OFFSET_A), (2, OFFSET_B)):
        error = sensors.wrench[row, :n_a].astype(np.float64) - expected[:n_a]  # F - F_des
        contact = np.linalg.norm(error[:, :3], axis=1) > 0.5
        assert contact.any(), f"no contact at offset {offset}"
        # The unadapted plan (force control only) is the DMP's own rollout; the displacement of
        # the adapted plan from it at the end of the approach is what Eq. (5.4)-(5.5) did.
        shift = plan.pos[row, n_a] - plan.pos[0, n_a]
        mean_force = error[contact, :3].mean(axis=0)
        print(f"offset {offset}: plan shift {shift * 100} cm, mean F - F_des {mean_force} N")
        cos = shift @ mean_force / (np.linalg.norm(shift) * np.linalg.norm(mean_force))
        assert np.linalg.norm(shift) > 0.005 and cos > 0.5  # along F - F_des
        # ... which is away from the flashlight: opposite to where the hand was pushing it.
        to_object = world.pos[row, 0, :2] - sensors.ee_pos[row, 0, :2]
        assert shift[:2] @ to_object < 0
    # Without adaptation the plan is the same in every mode (zeta = 0 there).
    np.testing.assert_array_equal(plan.zeta[0], 0.0)
    np.testing.assert_allclose(plan.pos[0], first.trace.plan.pos[1], atol=1e-6)


def test_zeta_is_eq_5_4_and_the_plan_is_eq_5_5(runs):
    spec, params, first, second = runs
    gains, skill = params.gains, params.skill
    k1, k2 = np.asarray(gains.k1, np.float64), np.asarray(gains.k2, np.float64)
    f_des = np.asarray(skill.expected_wrench, np.float64)
    tau_des = np.asarray(skill.expected_finger_torque, np.float64)
    row = 1
    # The loop low-passes S - S_des (first order, time constant gains.force_filter; S = wrist
    # wrench and minus the knuckle torques, the torque on each finger), each row's update
    # weighted by close_weight while the fingers close and held in the lift (time-varying K1),
    # before Eq. (5.4): zeta = K1 J^T K2 e, J_sensor = I (9 x 9).
    dt = CONFIG.dt(spec)
    n_a, n_c, _ = CONFIG.steps(spec)
    a = dt / (float(gains.force_filter) + dt)
    sensors = second.trace.sensors
    raw = np.concatenate(
        [
            sensors.wrench[row].astype(np.float64) - f_des,
            -(sensors.finger_torque[row].astype(np.float64) - tau_des),
        ],
        axis=1,
    )
    weight = np.asarray(gains.close_weight, np.float64)
    e, filtered = np.zeros(9), []
    for t, r in enumerate(raw):
        w = 1.0 if t < n_a else (weight if t < n_a + n_c else 0.0)
        e = e + w * a * (r - e)
        filtered.append(e)
    zeta_np = k1 * k2 * np.array(filtered)
    np.testing.assert_allclose(second.trace.plan.zeta[row], zeta_np, rtol=1e-4, atol=1e-3)
    assert np.abs(zeta_np[:, :3]).max() > 1.0  # the check is not trivially about zeros
    assert np.abs(zeta_np[n_a:, 6:]).max() > 0.1  # the fingers adapt while they close
    # Eq. (5.5): tau vdot = K (g - x) - D v - K (g - x0) s + K f(s) + zeta, tau xdot = v, stepped
    # like the library (semi-implicit Euler, exact phase decay), in float64.
    pcfg, _, _ = grasp.dmp_configs(CONFIG)
    p = skill.position
    w = np.asarray(p.weights, np.float64)
    x0, g = np.asarray(p.start, np.float64), np.asarray(p.goal, np.float64)
    tau = float(p.tau)
    c, h = dmp.basis_centers_widths(pcfg)
    k, d, alpha = pcfg.K, pcfg.damping, pcfg.alpha
    x, v, s, plan = x0.copy(), np.zeros(3), 1.0, []
    for t in range(n_a + n_c):  # up to the lift, where the goal moves
        plan.append(x.copy())
        psi = np.exp(-h * (s - c) ** 2)
        f = w @ psi * s / psi.sum()
        rhs = k * (g - x) - d * v - k * (g - x0) * s + k * f + zeta_np[t, :3]
        v = v + dt * rhs / tau
        x = x + dt * v / tau
        s *= np.exp(-alpha * dt / tau)
    np.testing.assert_allclose(second.trace.plan.pos[row, : n_a + n_c], np.array(plan), atol=2e-4)
    # The finger DMP (Eq. 5.5 in joint space) starts when the approach ends, driven by rows 6-8.
    _, _, fcfg = grasp.dmp_configs(CONFIG)
    p = skill.fingers
    w = np.asarray(p.weights, np.float64)
    x0, g, tau = np.asarray(p.start, np.float64), np.asarray(p.goal, np.float64), float(p.tau)
    c, h = dmp.basis_centers_widths(fcfg)
    x, v, s, fingers = x0.copy(), np.zeros(3), 1.0, []
    for t in range(n_a + n_c + CONFIG.steps(spec)[2]):
        fingers.append(x.copy())
        if t < n_a:
            continue
        psi = np.exp(-h * (s - c) ** 2)
        f = w @ psi * s / psi.sum()
        rhs = k * (g - x) - d * v - k * (g - x0) * s + k * f + zeta_np[t, 6:]
        v = v + dt * rhs / tau
        x = x + dt * v / tau
        s *= np.exp(-alpha * dt / tau)
    np.testing.assert_allclose(second.trace.plan.fingers[row], np.array(fingers), atol=2e-4)


def test_bad_input_raises(task):
    with pytest.raises(ValueError, match="t_approach"):
        grasp.GraspConfig(t_approach=-1.0)
    with pytest.raises(ValueError, match="nominal_index"):
        grasp.GraspConfig(nominal_index=(8, 0))
    with pytest.raises(ValueError, match="grid_shape"):
        grasp.GraspConfig(grid_shape=(0, 6))
    with pytest.raises(ValueError, match="failure_cost"):
        grasp.GraspConfig(failure_cost=-1.0)
    with pytest.raises(ValueError, match="mode"):
        grasp.mode_flags("closed_loop")
    with pytest.raises(ValueError, match="offsets"):
        grasp.check_offsets(np.zeros((4, 3)))
    with pytest.raises(ValueError, match="offsets"):
        grasp.check_offsets(np.array([[0.0, np.nan]]))
    with pytest.raises(ValueError, match="offset"):
        grasp.place(CONFIG, task.model, jnp.zeros(3))
    with pytest.raises(ValueError, match="n_steps"):
        tasks.load("grasp", CONFIG, n_steps=3)  # not a field of GraspConfig


def test_plan_adaptation_matches_rotation_matrices():
    """Fig. 5.7's "adapted by 12 cm and 20 degrees": largest position distance and largest angle
    between two plans, the angle from the relative rotation matrix (float64 NumPy)."""
    rng = np.random.default_rng(0)
    pos = rng.normal(size=(2, 9, 3))
    quat = rng.normal(size=(2, 9, 4))
    quat /= np.linalg.norm(quat, axis=-1, keepdims=True)
    quat[1, 4] = -quat[0, 4]  # the same rotation: q and -q

    def plan(k):
        zeros = np.zeros((9, 3))
        return grasp.GraspPlan(pos[k], quat[k], zeros, np.zeros((9, 9)), np.zeros((9, 6)), zeros)

    dist, angle = grasp.plan_adaptation(plan(0), plan(1))
    angles = [
        np.arccos(np.clip((np.trace(quat_matrix_np(a) @ quat_matrix_np(b).T) - 1) / 2, -1, 1))
        for a, b in zip(quat[0], quat[1])
    ]
    assert angles[4] < 1e-6
    np.testing.assert_allclose(dist, np.linalg.norm(pos[0] - pos[1], axis=-1).max(), rtol=1e-6)
    np.testing.assert_allclose(angle, max(angles), rtol=1e-4)


def test_feedback_signals_give_the_finger_rows_the_wrist_sign():
    """Rows 6-8 of Eq. (5.4) carry minus the knuckle torque (the sensor reads + when the finger
    squeezes): a finger pressing harder than expected gets a negative zeta, i.e. opens."""
    signal = grasp.feedback_signals(jnp.arange(6.0), jnp.asarray([0.5, -0.2, 0.0]))
    np.testing.assert_allclose(signal, [0, 1, 2, 3, 4, 5, -0.5, 0.2, 0.0], rtol=1e-6)
    gains = grasp.default_gains()
    zeta = grasp.grasp_feedback(signal, jnp.zeros(9), gains)
    assert zeta.shape == (9,) and zeta[6] < 0 < zeta[7]


def test_cup_scene():
    """Fig. 5.7's cup: loaded in the flashlight's place, the grasp site's goal 5 cm before its
    axis (its radius is 4.5 cm), an unknown scene refused."""
    config = grasp.cup_config(quick=True)
    cup = tasks.load("grasp", config)
    spec = cup.model.spec
    assert spec.object_names == ("cup",)
    axis = np.asarray(cup.model.home.xpos[spec.object_body[0]])
    np.testing.assert_allclose(axis, [0.98, 0.0, 0.09], atol=1e-3)
    goal = grasp.demonstrated_trajectory(config, spec, cup.model.home).position[-1]
    np.testing.assert_allclose(goal[:2], [axis[0] - 0.05, axis[1]], atol=1e-6)
    with pytest.raises(ValueError, match="scene"):
        grasp.GraspConfig(scene="mug")
