"""Task ``"box_flip"`` (Sec. 4.3.6): the protocol at batch 2 on a short config (one MJX compile,
shared by the NaN check and the MJX-vs-native agreement), corrected Eq. (4.6), the band-pass of
Eq. (4.7), the 12-D tip map, the demonstration's geometry, and learning through ``pi2.learner``
equal to the hand-written Table 4.1 loop on the native back-end."""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from protocol_testing import check_protocol, good_and_nan
from sim_testing import FAST_COMPILE

from jaxasm import pi2
from jaxasm.sim import tasks
from jaxasm.sim.tasks import box_flip as bf


@pytest.fixture(scope="module")
def task():
    """10 control steps of 4 ms (the map, costs and agreement need no full flip)."""
    return tasks.load("box_flip", duration=0.04, n_basis=5)


@pytest.fixture(scope="module")
def demo4(task):
    """The protocol's demonstration of the 4 s movement (the short config's own would be a DMP
    with tau = 36 ms, which the 4 ms Euler step of its transformation system does not
    integrate stably)."""
    return bf.demonstration(dataclasses.replace(task.config, duration=4.0), task.model)


@pytest.fixture(scope="module")
def policy(demo4):
    """The 4 s demonstration's DMP; the short config rolls out its first 40 ms."""
    return demo4.params


@pytest.fixture(scope="module")
def mjx_batch(task, policy):
    """``check_protocol``'s batch: row 0 ``policy``, row 1 its NaN copy, environments of key(0)."""
    return check_protocol(task, params=policy, compile_options=FAST_COMPILE)


def test_registered_and_config_checked():
    assert "box_flip" in tasks.names()
    config = bf.default_config()
    assert config.n_steps == 1000 and config.dt == pytest.approx(0.004)
    assert config.horizon == pytest.approx(4.0)
    with pytest.raises(ValueError, match="n_substeps"):
        bf.BoxFlipConfig(n_substeps=0)
    with pytest.raises(ValueError, match="duration"):
        bf.BoxFlipConfig(duration=-1.0)
    with pytest.raises(ValueError, match="backend"):
        bf.LearnSettings(backend="gpu")
    with pytest.raises(ValueError, match="no field"):
        tasks.load("box_flip", n_kernels=3)


def _terminal_numpy(gamma, rise_credit=0.0):
    """Independent float64 form of the corrected Eq. (4.6), plus the rise shaping term
    ``rise_credit * max(1 - gamma_max / 67 degrees, 0)``."""
    gamma = np.asarray(gamma, np.float64)
    over = max(gamma.max() - np.pi / 2, 0.0)
    f = 1.0 if abs(gamma[-1] - np.pi / 2) >= 0.1 else 0.0
    rise = rise_credit * max(1.0 - gamma.max() / np.deg2rad(67.0), 0.0)
    return 50.0 * over**10 + 200.0 * f + rise


@pytest.mark.parametrize("jit", [False, True])
def test_terminal_cost_corrected_eq_4_6(jit):
    t = np.linspace(0, 1, 50)
    upright = np.pi / 2 * t  # rises gently to upright
    flat = 0.05 * np.sin(np.pi * t)  # never flips
    over = np.pi / 2 * t + 1.5 * np.sin(np.pi * t)  # rocks 0.8 rad past upright, ends upright
    rocked = np.pi / 2 * t + 0.9 * np.sin(np.pi * t)  # 0.26 rad past upright: still a success
    fell = np.pi * t  # overturned onto the other side
    cases = np.stack([upright, flat, over, fell, rocked])
    fn = jax.jit(bf.terminal_cost) if jit else bf.terminal_cost
    got = np.asarray(fn(jnp.asarray(cases, jnp.float32)))
    want = np.array([_terminal_numpy(g) for g in cases])
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)
    assert got[0] == 0.0  # upright, no overshoot: f = 0 (as printed, Eq. 4.6 charged w2 here)
    assert got[1] == pytest.approx(200.0)  # flat: f = 1
    assert got[2] > 0.0 and got[2] < 200.0  # overshoot alone is charged through gamma_max
    assert got[3] > got[1]
    succ = np.asarray(bf.success(jnp.asarray(cases)))
    np.testing.assert_array_equal(succ, [True, False, False, False, True])


def test_rise_cost_orders_failures_and_spares_successes():
    """The shaping term added to Eq. (4.6): w2 (1 - gamma_max / balance)^+, the NumPy form for
    each case; zero for a success (past the balance point) and for a box that passed it and
    fell on; a box that rose to 1.1 rad and fell back costs less than one that never moved."""
    t = np.linspace(0, 1, 50)
    never = 0.02 * np.sin(np.pi * t)
    fell_back = 1.1 * np.sin(np.pi * t)  # rose to 1.1 rad, back to flat
    half = 0.6 * np.sin(np.pi * t)
    upright = np.pi / 2 * t
    cases = np.stack([never, half, fell_back, upright])
    got = np.asarray(bf.terminal_cost(jnp.asarray(cases, jnp.float32), 200.0))
    want = np.array([_terminal_numpy(g, 200.0) for g in cases])
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-4)
    assert got[0] > got[1] > got[2] > 200.0 > got[3] == 0.0
    np.testing.assert_allclose(
        np.asarray(bf.rise_cost(jnp.asarray(cases, jnp.float32))), want - _eq46(cases), atol=1e-4
    )
    with pytest.raises(ValueError, match="rise_credit"):
        bf.BoxFlipConfig(rise_credit=-1.0)
    with pytest.raises(ValueError, match="rise_credit"):
        bf.BoxFlipConfig(rise_credit=float("nan"))
    with pytest.raises(ValueError, match="rise_credit"):
        bf.BoxFlipConfig(rise_credit="high")


def _eq46(cases):
    return np.array([_terminal_numpy(g) for g in cases])


def test_success_by_bin_counts_like_numpy_histogram():
    rng = np.random.default_rng(0)
    factor = rng.uniform(0.7, 1.3, 500)
    factor[:3] = (0.7, 1.3, 1.0)  # the edges: first bin's low, last bin's high, an inner edge
    success = rng.random(500) < factor - 0.6
    edges = bf.FRICTION_BINS
    got = bf.success_by_bin(factor, success, edges)
    n, _ = np.histogram(factor, edges)  # NumPy closes the last bin too
    won, _ = np.histogram(factor[success], edges)
    assert [b["n"] for b in got] == n.tolist()
    assert [b["successes"] for b in got] == won.tolist()
    np.testing.assert_allclose([b["rate"] for b in got], won / n)
    assert [b["lo"] for b in got] == list(edges[:-1]) and got[-1]["hi"] == edges[-1]
    empty = bf.success_by_bin(np.array([0.75]), np.array([True]), (0.7, 0.8, 0.9))
    assert empty[0]["rate"] == 1.0 and np.isnan(empty[1]["rate"]) and empty[1]["n"] == 0
    with pytest.raises(ValueError, match="edges"):
        bf.success_by_bin(factor, success, (1.0, 0.9))
    with pytest.raises(ValueError, match="factor and success"):
        bf.success_by_bin(factor, success[:-1], edges)


def test_evaluation_factors_are_the_draws_of_each_chunk(task):
    """``evaluation_factors`` returns the friction and mass factors ``evaluate`` uses: chunk i's
    draws from fold_in(key, i), within the randomisation's ranges."""
    key = jax.random.key(5)
    fric, mass = bf.evaluation_factors(task, key, 5, 2)
    parts = [
        bf.draw_randomization(task.config, task.model, task.mj_model, jax.random.fold_in(key, i), b)
        for i, b in enumerate((2, 2, 1))
    ]
    np.testing.assert_array_equal(fric, np.concatenate([p[1][:, 0] for p in parts]))
    np.testing.assert_array_equal(mass, np.concatenate([p[2][:, 0] for p in parts]))
    lo, hi = task.config.randomization.friction
    assert fric.shape == (5,) and np.all((fric >= lo) & (fric <= hi))
    assert len(set(fric.tolist())) == 5


def test_band_pass_removes_offset_and_passes_50hz():
    dt = 0.004  # 250 Hz, the default control period
    t = np.arange(2000) * dt
    offset = np.array([0.3, -9.81, 2.0])  # gravity in a tilted sensor frame
    sine = np.sin(2 * np.pi * 50.0 * t)
    x = np.broadcast_to(offset, (t.size, 3)) + sine[:, None] * np.array([1.0, 0.5, 0.0])
    y = np.asarray(bf.band_pass(jnp.asarray(x, jnp.float32), dt))
    const = np.asarray(bf.band_pass(jnp.broadcast_to(jnp.asarray(offset), (t.size, 3)), dt))
    np.testing.assert_allclose(const, 0.0, atol=1e-6)
    late = slice(500, None)  # after the 5 Hz high-pass has settled (~0.1 s)
    # A 50 Hz component passes with the Butterworth gain |H| = 1/sqrt(1 + (5/50)^4) ~ 1.
    gain = np.std(y[late, 0]) / np.std(sine[late])
    assert gain == pytest.approx(1.0 / np.sqrt(1.0 + (5.0 / 50.0) ** 4), rel=0.02)
    np.testing.assert_allclose(y[late, 2], 0.0, atol=1e-5)
    # A 0.5 Hz component (a slow motion) is attenuated by ~(0.5/5)^2 = 1 %.
    slow = np.sin(2 * np.pi * 0.5 * t)[:, None]
    ys = np.asarray(bf.band_pass(jnp.asarray(slow, jnp.float32), dt))
    assert np.std(ys[late]) < 0.02 * np.std(slow[late])


def test_band_pass_matches_scipy_butterworth():
    signal = pytest.importorskip("scipy.signal")
    dt = 0.004
    rng = np.random.default_rng(0)
    x = rng.normal(size=(600, 2))
    b, a = signal.butter(2, 5.0, btype="highpass", fs=1.0 / dt)
    want = signal.lfilter(b, a, x - x[:1], axis=0)
    got = np.asarray(bf.band_pass(jnp.asarray(x, jnp.float32), dt))
    np.testing.assert_allclose(got, want, atol=2e-4)


def _rot_numpy(r, p, y):
    cx, sx, cy, sy, cz, sz = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rx @ ry @ rz


def test_tip_pose_map_closed_form_and_mujoco_kinematics(task):
    model, mj_model = task.model, task.mj_model
    rng = np.random.default_rng(1)
    home = bf.home_tip_poses(model)
    poses = home + rng.uniform(-1, 1, (5, 12)) * np.tile([0.05, 0.05, 0.05, 0.6, 0.6, 0.6], 2)
    servo = np.asarray(bf.tip_poses_to_servo(model, jnp.asarray(poses)), np.float64)
    data = mujoco.MjData(mj_model)
    for pose, q in zip(poses, servo):
        for c in range(2):
            ang = pose[6 * c + 3 : 6 * c + 6]
            d = np.asarray(model.tip_offset[c])
            want = pose[6 * c : 6 * c + 3] - _rot_numpy(*ang) @ d - np.asarray(model.origin[c])
            np.testing.assert_allclose(q[6 * c : 6 * c + 3], want, atol=1e-6)
            np.testing.assert_allclose(q[6 * c + 3 : 6 * c + 6], ang, atol=1e-7)
            # MuJoCo's own kinematics of the gripper joints put the tip where the pose says.
            for i, axis in enumerate(bf.SERVOS):
                jnt = mj_model.joint(f"cs{c + 1}_{axis}")
                data.qpos[jnt.qposadr[0]] = q[6 * c + i]
        mujoco.mj_kinematics(mj_model, data)
        for c in range(2):
            body = mj_model.body(f"cs{c + 1}_gripper").id
            tip = data.xpos[body] + data.xmat[body].reshape(3, 3) @ np.asarray(model.tip_offset[c])
            np.testing.assert_allclose(tip, pose[6 * c : 6 * c + 3], atol=1e-5)
    ctrl = np.asarray(bf.tip_poses_to_ctrl(model, jnp.asarray(home)))
    np.testing.assert_allclose(ctrl[list(model.servo_act)], 0.0, atol=1e-6)
    np.testing.assert_allclose(ctrl[list(model.grip_act)], 10.0)


def test_protocol_signals_and_costs(task, mjx_batch):
    """``check_protocol`` (shapes, the demonstrated policy valid, its NaN copy flagged), the
    robot signals (46, no box signal) and the costs against Eq. (4.7) recomputed from them."""
    trace, costs, valid, out = mjx_batch
    model, config = task.model, task.config
    names = model.robot_names
    assert len(names) == np.shape(trace.sensors)[-1] == 46
    assert not any(n.startswith("box") for n in names)
    np.testing.assert_array_equal(valid, [True, False])
    sensors = np.asarray(trace.sensors[0], np.float64)
    acc = sensors[:, [names.index(f"cs{c}_acc_{a}") for c in (1, 2) for a in "xyz"]]
    pad = sensors[:, [names.index(f"cs{c}_pad_{s}") for c in (1, 2) for s in "ab"]]
    hp = np.asarray(bf.band_pass(jnp.asarray(acc, jnp.float32), config.dt))  # tested below
    lin = np.asarray(trace.world.box_lin_acc[0], np.float64)
    want = (0.1 * (lin**2).sum(-1) + pad.sum(-1) + 0.1 * (hp**2).sum(-1)) * config.dt
    want[-1] += _terminal_numpy(trace.world.gamma[0], config.rise_credit)
    np.testing.assert_allclose(costs[0], want, rtol=1e-5, atol=1e-6)
    assert pad[0].sum() == pytest.approx(40.0, rel=1e-3)  # at rest each pad holds its 10 N grip
    assert out.gamma_max[0] == pytest.approx(np.max(trace.world.gamma[0]))


def test_mjx_agrees_with_native_mujoco(task, policy, mjx_batch):
    """The native back-end (MuJoCo C, float64) draws the same environments from the same key
    (box pose at reset, friction and mass) and reads out the same signals: row 0 agrees with
    MJX (float32) to round-off amplified by the contacts, row 1 (NaN) is flagged by both.
    Measured: costs 1.2e-6 relative, box position 2.3e-6 m, the worst signal 1.2e-4 (a gripper
    accelerometer, m/s^2); the reset draws move the box by about 2 mm."""
    config, model, mj_model = task.config, task.model, task.mj_model
    key = jax.random.key(0)  # check_protocol's
    native = bf.native_batch(config, model, mj_model, good_and_nan(policy), key)
    np.testing.assert_array_equal(native.valid, [True, False])
    assert not native.outcome.success[1]
    np.testing.assert_allclose(native.trace.plan[0], mjx_batch.trace.plan[0], atol=1e-6)
    np.testing.assert_allclose(native.costs[0], mjx_batch.costs[0], rtol=2e-5, atol=1e-6)
    world, mjx_world = native.trace.world, mjx_batch.trace.world
    np.testing.assert_allclose(world.gamma[0], mjx_world.gamma[0], atol=1e-5)
    # Both rows start from the same perturbed box pose (row 1 stays there, frozen in MJX).
    np.testing.assert_allclose(world.box_pos, mjx_world.box_pos, atol=2e-5)
    # Chopstick-box contacts (MuJoCo's contact sensor): 40 ms in, neither chopstick touches yet.
    np.testing.assert_array_equal(world.tip_contact[0], mjx_world.tip_contact[0])
    assert not np.any(world.tip_contact[0])
    # The recorded configurations: the box's free-joint position is the box's position, and the
    # two back-ends record the same configurations (what a rendered rollout shows).
    box = model.spec.object_qpos[0]
    for tr in (native.trace, mjx_batch.trace):
        np.testing.assert_allclose(tr.qpos[0][:, box : box + 3], tr.world.box_pos[0], atol=1e-6)
    np.testing.assert_allclose(native.trace.qpos[0], mjx_batch.trace.qpos[0], atol=1e-3)
    home = mj_model.key_qpos[model.spec.home_key][model.spec.object_qpos[0] :][:2]
    assert np.all(np.abs(world.box_pos[:, 0, :2] - home).max(-1) > 1e-4)  # the draws show
    got, want = native.trace.sensors[0], np.asarray(mjx_batch.trace.sensors[0])
    tol = 1e-3 * (1.0 + np.abs(want).max(0))  # per signal, in its units
    assert np.all(np.abs(got - want).max(0) <= tol), np.abs(got - want).max(0) / tol
    # The model draws: randomize (fold_in(k, 0) of each environment's key) as the native copy.
    k_model = jax.vmap(lambda k: jax.random.fold_in(k, 0))(jax.random.split(key, 2))
    batched, axes = bf.randomize(config, model, k_model)
    _, fric, mass = bf.draw_randomization(config, model, mj_model, key, 2)
    geoms, bodies = list(model.spec.object_geoms), list(model.spec.object_body)
    np.testing.assert_allclose(
        np.asarray(batched.mjx.geom_friction)[:, geoms, 0],
        mj_model.geom_friction[geoms, 0] * fric,
        rtol=1e-6,
    )
    np.testing.assert_allclose(
        np.asarray(batched.mjx.body_mass)[:, bodies], mj_model.body_mass[bodies] * mass, rtol=1e-6
    )
    assert isinstance(axes, bf.BoxFlipModel) and axes.spec == model.spec


@pytest.mark.slow
def test_learn_is_the_hand_written_pi2_loop_on_the_native_backend(task):
    """``box_flip.learn`` (``pi2.learner`` with ``jit=False``) gives the policy of Table 4.1
    written out: update i samples with and rolls out in the split of
    ``fold_in(fold_in(key, SEED_LEARN), i)``; the curve uses the same environments each time.
    (Slow: three PI² compiles, about 5 s on a loaded 2-core CPU; the quick experiment, equal to
    the hand loop it replaced, covers the same path at scale.)"""
    # Batches of 2 throughout: the native programs compiled for the agreement test are reused.
    settings = bf.LearnSettings(n_rollouts=2, n_updates=2, n_curve=2, chunk=2)
    key = jax.random.key(7)
    learned = bf.learn(task, settings, key)
    config = bf.pi2_config(task.config, settings.n_rollouts)
    initial = task.demonstration(task.model).params
    state = pi2.init(config, initial)
    for i in range(settings.n_updates):
        k = jax.random.fold_in(jax.random.fold_in(key, bf.SEED_LEARN), i)
        k_noise, k_env = jax.random.split(k)
        noisy, eps = pi2.sample(config, state, k_noise)
        res = bf.native_batch(task.config, task.model, task.mj_model, noisy, k_env)
        state = pi2.update(config, state, eps, jnp.asarray(res.costs), jnp.asarray(res.valid))
    np.testing.assert_allclose(
        np.asarray(learned.state.params.weights), np.asarray(state.params.weights), atol=1e-6
    )
    assert not np.allclose(np.asarray(state.params.weights), np.asarray(initial.weights))
    assert learned.curve_cost.shape == (3,) and learned.n_valid.tolist() == [2, 2]
    np.testing.assert_array_equal(learned.n_rollouts, [0, 2, 4])


@pytest.mark.slow
def test_mjx_learner_update_is_finite_and_reproducible(task):
    """The jitted PI² update of the GPU benchmark (``pi2.learner`` over ``tasks.pi2_rollouts``):
    one update over K = 4 MJX rollouts (slow: one more MJX compile). Same key, same update;
    another key, another one."""
    learner = bf.learner(task, bf.LearnSettings(backend="mjx", n_rollouts=4))
    state = learner.init(task.demonstration(task.model).params)
    new, info = learner.update(state, jax.random.key(0))
    again, _ = learner.update(state, jax.random.key(0))
    other, _ = learner.update(state, jax.random.key(1))
    w = np.asarray(new.params.weights)
    assert np.asarray(info.costs).shape == (4,) and np.asarray(info.aux.success).dtype == bool
    assert np.all(np.isfinite(w)) and int(new.n_updates) == 1
    np.testing.assert_array_equal(w, np.asarray(again.params.weights))
    assert not np.array_equal(w, np.asarray(other.params.weights))


def test_demonstration_sweeps_the_face_point_about_the_far_edge(task, demo4):
    """During the sweep (1.3-3.0 s of 4 s) each tip target stays at the pushed-in face point,
    rotated about the far bottom edge: its distance to the pivot is |rel + (depth, lift)| and
    its angle grows monotonically to ``follow`` (closed-form check, float64 NumPy)."""
    height, depth, lift, follow = 0.03, 0.004, 0.002, 1.25
    config = dataclasses.replace(
        task.config, duration=4.0, height=height, depth=depth, lift=lift, follow=follow
    )
    poses = bf.demonstration_poses(config, task.model)
    t = np.arange(config.n_steps) * config.dt
    sweep = (t > 1.7) & (t < 3.0)  # the push has built up (minimum-jerk progress > 0.05)
    pivot = np.array([0.06, 0.0])
    for c in range(2):
        yz = poses[sweep, 6 * c + 1 : 6 * c + 3] - pivot
        want = np.hypot(-0.12 + depth, height + lift)
        np.testing.assert_allclose(np.hypot(yz[:, 0], yz[:, 1]), want, atol=1e-9)
        ang = np.arctan2(yz[:, 1], -yz[:, 0]) - np.arctan2(height + lift, 0.12 - depth)
        assert np.all(np.diff(ang) >= -1e-12) and 0 < ang[-1] <= follow
        np.testing.assert_allclose(poses[sweep, 6 * c + 3], -0.5 * ang, atol=1e-9)
    # Both chopsticks alike, 10 cm apart in x.
    np.testing.assert_allclose(poses[:, :6], poses[:, 6:] - np.r_[0.1, 0, 0, 0, 0, 0], atol=1e-12)
    # The protocol's demonstration: these poses (at the default shape) and the DMP fitted to
    # them, from the first to the last pose over the demonstration's duration.
    np.testing.assert_array_equal(demo4.trajectory, poses)
    assert demo4.dt == config.dt
    np.testing.assert_allclose(demo4.params.start, poses[0], atol=1e-6)
    np.testing.assert_allclose(demo4.params.goal, poses[-1], atol=1e-6)
    assert float(demo4.params.tau) == pytest.approx((config.n_steps - 1) * config.dt)


def test_tip_contact_while_the_box_rises():
    """``BoxWorld.tip_contact`` (MuJoCo's contact sensor on each chopstick-box geom pair) in the
    4 s demonstration flip, native back-end: the box only rolls up when pushed, so a chopstick
    touches it at (almost) every step its roll rises fast below the balance point (measured
    0.97; the rest are steps of momentum after a touch), and the readings are 0/1 and switch."""
    task = tasks.load("box_flip", randomization=None)
    demo = task.demonstration(task.model)
    params = jax.tree.map(lambda x: np.stack([x, x]), demo.params)
    batch = bf.native_batch(task.config, task.model, task.mj_model, params, jax.random.key(0))
    for gamma, touch in zip(batch.trace.world.gamma, batch.trace.world.tip_contact):
        assert set(np.unique(touch)) == {0.0, 1.0}
        rising = (np.diff(gamma) > 2e-3) & (gamma[1:] < bf.BALANCE)
        assert rising.sum() > 100
        assert touch[1:][rising].max(-1).mean() > 0.9


def test_failure_types_from_roll_tip_contact_and_grip(task):
    """``failure_type`` on hand-made histories: one of each type, decided by the roll, by
    whether a chopstick still touched the box at its highest roll and by the pad pressures."""
    t = np.linspace(0.0, 1.0, 101)
    lo, hi = task.model.pads

    def trace(gamma, touching, held=None):
        contact = np.zeros((t.size, 2), np.float32)
        contact[:, 1] = np.asarray(touching, np.float32)  # chopstick 2 alone is enough
        z3 = jnp.zeros((t.size, 3))
        world = bf.BoxWorld(jnp.asarray(gamma, jnp.float32), z3, z3, jnp.asarray(contact))
        sensors = np.zeros((t.size, len(task.model.robot_names)), np.float32)
        sensors[:, lo:hi] = 10.0  # both grippers pinch their chopstick
        if held is not None:  # gripper 1's pads (a, b) from the step where it is not held
            sensors[~held, lo : lo + 2] = [0.0, 0.5]
        return tasks.Trace(None, world, jnp.asarray(sensors), None, jnp.asarray(False))

    up = np.minimum(t / 0.8, 1.0) * np.pi / 2  # rises to upright and stays
    rise_fall = np.where(t < 0.5, t / 0.5 * 1.0, np.maximum(1.0 - (t - 0.5) / 0.2, 0.0))
    touching = np.ones(t.size, bool)
    peak = int(np.argmax(rise_fall))
    lost = np.arange(t.size) < peak - 3  # contact lost just before the peak at 0.5 s
    cases = {
        "success": (up, touching),
        "slid": (0.2 * t, touching),
        "fell_back": (rise_fall, touching),
        "chopstick_slip": (rise_fall, lost),
        "overshot": (np.minimum(t / 0.8, 1.0) * (np.pi / 2 + 0.5), touching),
        # Contact lost only after the peak (the box falls away from the tips): fell back.
        "fell_back_late_release": (rise_fall, np.arange(t.size) <= peak),
    }
    kind = jax.jit(bf.failure_type)
    for name, (gamma, pressed) in cases.items():
        want = bf.FAILURE_TYPES.index(name.replace("_late_release", ""))
        assert int(kind(task.model, trace(gamma, pressed))) == want, name
    # A chopstick falls out of gripper 1 at 0.3 s: dropped, whatever the roll did; one pad
    # alone losing pressure is not a drop; a success stays a success.
    gone = t < 0.3
    assert bf.FAILURE_TYPES[int(kind(task.model, trace(rise_fall, lost, gone)))] == "dropped"
    assert bf.FAILURE_TYPES[int(kind(task.model, trace(0.2 * t, touching, gone)))] == "dropped"
    one = trace(rise_fall, touching)
    sensors = np.asarray(one.sensors).copy()
    sensors[50:, lo] = 0.0
    one = one._replace(sensors=jnp.asarray(sensors))
    assert bf.FAILURE_TYPES[int(kind(task.model, one))] == "fell_back"
    assert int(kind(task.model, trace(up, touching, gone))) == 0
