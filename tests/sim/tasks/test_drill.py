"""The drill task (Sec. 5.4.4-5.4.5): protocol, switch decision, continuity, outcome and cost.

The selector and the sensor-DMP switch rule have their own unit tests (test_asm_sequencing.py,
test_asm_sensor_dmp.py). These test the task's use of them: ``drill.decide_switch`` (the mode
logic the trial loop runs every control step) on signatures shaped like the drill library's, and
``drill.switch_skill`` (the state hand-over at a switch) with the task's own skill library, so
that the feedback term of Eq. (5.4) is continuous at the switch; ``outcome`` and ``cost`` on
hand-made traces; the protocol on a 3-step rollout and ``place`` against the native reset (the
two MJX programs here, compiled at optimisation level 0).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from protocol_testing import check_protocol
from sim_testing import FAST_COMPILE

from jaxasm import dmp
from jaxasm.asm import init_selector
from jaxasm.sim import tasks
from jaxasm.sim.tasks import drill

S, L = drill.N_SIGNALS, 30
DT = 0.004


@pytest.fixture(scope="module")
def config():
    return drill.DrillConfig(n_steps=100)


@pytest.fixture(scope="module")
def task():
    return tasks.load("drill", config=drill.quick_config(n_steps=3))


@pytest.fixture(scope="module")
def demo(task):
    return task.demonstration(task.model)


@pytest.fixture(scope="module")
def library(config, demo):
    """The task's library with random sensor DMPs and contact-like signatures [K, L, S]."""
    lib = demo.params.library  # build_library(config, DT): the control period is DT
    rng = np.random.default_rng(3)
    k = drill.N_SKILLS
    # Each successor's signature is a distinct contact state: force on one side, a pad, ...
    mean = np.zeros((k, L, S), np.float32)
    mean[drill.LEFT, :, 1] = -3.0  # handle against fingers 1/2: F_y < 0
    mean[drill.RIGHT, :, 1] = 3.0  # against finger 3: F_y > 0
    mean[drill.APPROACH, :, 0] = 0.45  # free space (hand-weight residue only)
    mean[drill.CLOSE, :, 0] = -2.0  # palm on the trigger
    mean[drill.CLOSE, :, 12] = 2.5
    mean[drill.PRESS, :, 12] = 40.0
    std = np.broadcast_to(drill.MIN_STD * 3, (k, L, S)).astype(np.float32)
    return lib._replace(
        sensor_weights=jnp.asarray(rng.normal(0, 5, (k, S, config.n_sensor_basis)), jnp.float32),
        sensor_start=jnp.asarray(rng.normal(0, 2, (k, S)), jnp.float32),
        sensor_goal=jnp.asarray(rng.normal(0, 2, (k, S)), jnp.float32),
        sig_mean=jnp.asarray(mean),
        sig_std=jnp.asarray(std),
    )


def test_protocol_and_reset_placement(task, demo):
    """reset -> rollout -> cost -> outcome at batch 2 (demonstration, NaN copy); the reset drill
    lies within the placement noise of one of the 5 locations, yaw within its noise."""
    batch = check_protocol(task, params=demo.params, compile_options=FAST_COMPILE)
    cfg = task.config
    home = np.asarray(task.mj_model.key_qpos[task.model.spec.home_key])
    adr = task.model.spec.object_qpos[0]
    for b in range(2):
        xy = np.asarray(batch.trace.world.drill_pos[b, 0, :2]) - home[adr : adr + 2]
        err = np.abs(xy - np.asarray(cfg.locations)) - np.asarray(cfg.placement_noise)
        assert np.any(np.all(err <= 1e-5, axis=1)), xy
        q = np.asarray(batch.trace.world.drill_quat[b, 0])
        yaw = 2 * np.arctan2(q[3], q[0])
        assert abs(yaw) <= cfg.yaw_noise + 1e-5 and abs(q[1]) + abs(q[2]) < 1e-3
    # The 3-step demonstration: no switch yet, the prediction is the empty library's (zero).
    assert not np.any(np.asarray(batch.trace.plan.switched[0]))
    assert np.all(np.asarray(batch.trace.plan.skill[0]) == drill.REACH)
    np.testing.assert_array_equal(np.asarray(batch.trace.plan.predicted[0]), 0.0)


def test_place_gives_the_native_reset_state(task):
    """``place`` (home state + kinematics, traced) and ``native_states`` (full mj_forward)."""
    placement = drill.Placement(
        np.array([[0.004, 0.061]]), np.array([0.03]), np.array([1]), np.zeros((1, 2)),
        np.zeros(1, bool),
    )  # fmt: skip
    native = jax.tree.map(lambda x: x[0], drill.native_states(task.model, task.mj_model, placement))
    args = (task.model, placement.offset[0], placement.yaw[0])
    place = jax.jit(lambda *a: drill.place(task.config, *a)).lower(*args).compile(FAST_COMPILE)
    traced = place(*args)
    for name in ("qpos", "qvel", "xpos", "xquat", "site_xpos", "site_xmat", "sensordata", "ctrl"):
        np.testing.assert_allclose(
            getattr(traced.data, name), getattr(native.data, name), atol=2e-6, err_msg=name
        )
    spec = task.model.spec
    adr = spec.object_qpos[0]
    home = np.asarray(task.mj_model.key_qpos[spec.home_key])
    want = home[adr : adr + 2] + placement.offset[0]
    np.testing.assert_allclose(traced.data.qpos[adr : adr + 2], want, atol=1e-7)
    assert not bool(traced.diverged)


def test_demonstration_is_the_library_of_the_scripted_skills(task, demo):
    assert drill.control_dt(task.config, task.model) == DT
    paths, lib = demo.trajectory, demo.params.library
    assert len(paths) == drill.N_SKILLS and demo.dt == task.config.demo_dt
    for k, path in enumerate(paths):
        np.testing.assert_allclose(path[0], 0.0, atol=1e-12)  # start frame: starts at origin
        np.testing.assert_allclose(lib.goal[k], path[-1], atol=1e-6)
        assert int(lib.n_run[k]) == len(path) - 1  # demo_dt = the control period
    np.testing.assert_allclose(paths[drill.REACH][-1], [0, 0, task.config.reach], atol=1e-12)
    assert int(demo.params.trial.mode) == drill.MODE_FORCED
    assert float(demo.params.trial.feedback) == 0.0


def test_bad_config_and_plans_are_rejected(config):
    with pytest.raises(ValueError, match="n_steps"):
        drill.DrillConfig(n_steps=0)
    with pytest.raises(ValueError, match="reset_locations"):
        drill.DrillConfig(reset_locations=(5,))
    with pytest.raises(ValueError, match="plan 0"):
        drill.trial_inputs(config, [0], [(0,) * 6], [1.0], [-1], [[0.0, 0.0]])
    with pytest.raises(ValueError, match="DrillConfig"):
        drill.load(object())


def trial(config, mode, plan=(drill.REACH,)):
    return drill.trial_inputs(config, [mode], [plan], [1.0], [-1], [[0.0, 0.0]])


def run_decisions(config, lib, tr, skill, windows, progress):
    """decide_switch over a sequence of windows [N, L, S]; first switch (step, target) or None."""
    one = jax.tree.map(lambda x: x[0], tr)
    decide = jax.jit(drill.decide_switch, static_argnums=0)
    sel_l, sel_d = init_selector(), init_selector()
    for i, (w, p) in enumerate(zip(windows, progress)):
        t = jnp.asarray(i + 1, jnp.int32)
        sw, target, sel_l, sel_d = decide(
            config, lib, one, jnp.asarray(skill, jnp.int32), t, jnp.zeros((), jnp.int32),
            jnp.asarray(p, jnp.float32), jnp.asarray(w), sel_l, sel_d,
        )  # fmt: skip
        if bool(sw):
            return i, int(target), int(sel_l.candidate), int(sel_d.candidate)
    return None


@pytest.mark.parametrize("truth", [drill.LEFT, drill.RIGHT, drill.APPROACH, drill.CLOSE])
def test_likelihood_mode_switches_to_the_matching_successor(config, library, truth):
    rng = np.random.default_rng(truth)
    n = 40
    # Windows drawn from the true successor's signature; 90 % reached at step 10.
    noise = rng.normal(0, 1, (n, L, S)).astype(np.float32) * np.asarray(library.sig_std[truth])
    windows = np.asarray(library.sig_mean[truth])[None] + noise
    progress = np.linspace(0.8, 1.0, n)
    tr = trial(config, drill.MODE_LIKELIHOOD)
    got = run_decisions(config, library, tr, drill.REACH, windows, progress)
    assert got is not None
    step, target, pick_l, pick_d = got
    assert target == truth == pick_l
    first_active = int(np.argmax(progress >= config.start_progress))
    # Ten identical selections in a row, none before 90 % of the movement.
    assert step == first_active + config.n_agree - 1


def test_successor_mask_is_respected(config, library):
    """From close only press is valid: a window that matches regrasp_left must still give press."""
    windows = np.broadcast_to(np.asarray(library.sig_mean[drill.LEFT]), (20, L, S))
    tr = trial(config, drill.MODE_LIKELIHOOD)
    got = run_decisions(config, library, tr, drill.CLOSE, windows, np.ones(20))
    assert got is not None and got[1] == drill.PRESS


def test_terminal_skill_never_switches(config, library):
    windows = np.broadcast_to(np.asarray(library.sig_mean[drill.CLOSE]), (400, L, S))
    for mode in (drill.MODE_LIKELIHOOD, drill.MODE_DEFAULT):
        tr = trial(config, mode)
        assert run_decisions(config, library, tr, drill.PRESS, windows, np.ones(400)) is None


def test_default_and_forced_modes_switch_by_the_clock(config, library):
    n_run = int(library.n_run[drill.REACH])
    windows = np.broadcast_to(np.asarray(library.sig_mean[drill.RIGHT]), (n_run + 5, L, S))
    progress = np.linspace(0, 1, n_run + 5)
    tr = trial(config, drill.MODE_DEFAULT)
    got = run_decisions(config, library, tr, drill.REACH, windows, progress)
    assert got[:2] == (n_run - 1, drill.CLOSE)  # the default successor, whatever the signals say
    forced = trial(config, drill.MODE_FORCED, (drill.REACH, drill.APPROACH, drill.CLOSE))
    got = run_decisions(config, library, forced, drill.REACH, windows, progress)
    assert got[:2] == (n_run - 1, drill.APPROACH)


def test_feedback_term_is_continuous_at_a_switch(config, library):
    """Run reach in the loop's own step functions, switch to each successor: F_des, zeta and the
    desired position carry over; restarting the sensor DMP from its stored start would jump."""
    mcfg, scfg = config.movement, config.sensor
    lib = library
    rot0 = jnp.asarray([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # home hand frame
    origin = jnp.asarray([0.66, 0.0, 0.13])
    k = drill.REACH
    mp = dmp.DMPParams(lib.weights[k], jnp.zeros(3), lib.goal[k], lib.tau[k])
    sp = dmp.DMPParams(lib.sensor_weights[k], lib.sensor_start[k], lib.sensor_goal[k], lib.tau[k])
    # 90 % of the reach, integrated as the loop does (dmp.step under lax.scan).
    _, move = dmp.rollout(mcfg, mp, 270, DT, return_state=True)
    _, sense = dmp.rollout(scfg, sp, 270, DT, return_state=True)
    measured = jnp.asarray(np.random.default_rng(0).normal(0, 3, 3), jnp.float32)
    gain = lib.gain[k]
    zeta_before = drill.feedback_offset(measured, sense.pos[:3], gain, 1.0)
    for target in (drill.LEFT, drill.RIGHT, drill.APPROACH, drill.CLOSE):
        new_origin, new_move, new_sense, start = drill.switch_skill(
            config, lib, jnp.asarray(target), origin, rot0, move, sense
        )
        np.testing.assert_allclose(new_sense.pos, sense.pos, rtol=0, atol=0)
        np.testing.assert_allclose(start, sense.pos, rtol=0, atol=0)
        np.testing.assert_allclose(
            new_origin + rot0 @ new_move.pos, origin + rot0 @ move.pos, atol=1e-6
        )
        np.testing.assert_allclose(new_move.vel / new_move.tau, move.vel / move.tau, atol=1e-5)
        zeta_after = drill.feedback_offset(measured, new_sense.pos[:3], lib.gain[target], 1.0)
        np.testing.assert_allclose(zeta_after, zeta_before, atol=1e-7)
        # One step on: the prediction moves by O(dt), as any step of the old one would.
        sp_new = dmp.DMPParams(lib.sensor_weights[target], start, lib.sensor_goal[target],
                               lib.tau[target])  # fmt: skip
        nxt = dmp.step(scfg, sp_new, new_sense, DT)
        old = dmp.step(scfg, sp, sense, DT)
        jump_naive = np.abs(np.asarray(lib.sensor_start[target] - sense.pos)).max()
        assert np.abs(np.asarray(nxt.pos - sense.pos)).max() < 0.05 * jump_naive
        assert np.abs(np.asarray(old.pos - sense.pos)).max() < 0.05 * jump_naive


def test_feedback_adapts_position_and_fingers_eq_5_4():
    """Eq. (5.4) over the 9 rows, J = I: the force rows give the position offset, the knuckle
    rows the finger set-point offset (a finger squeezed harder than expected opens, one pushed
    closed from outside gives way further), the torque rows none (orientation held); clipped."""
    rot_hand = jnp.asarray([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    rot_drill = jnp.eye(3)
    signals = np.zeros(S, np.float32)
    signals[:3] = [1.0, 2.0, 3.0]  # world/drill frame
    signals[3:6] = [0.5, 0.0, 0.0]
    signals[6:9] = [0.10, -0.05, 0.0]  # f1 squeezes, f2 is pushed closed from outside
    predicted = np.zeros(S, np.float32)
    measured9 = drill.hand_frame_signals(jnp.asarray(signals), rot_hand, rot_drill)
    np.testing.assert_allclose(measured9[:3], [2.0, 3.0, 1.0])  # R_hand^T R_drill f
    np.testing.assert_allclose(measured9[6:], [-0.10, 0.05, 0.0])  # torques on the fingers
    predicted9 = drill.hand_frame_signals(jnp.asarray(predicted), rot_hand, rot_drill)
    gain, fgain = jnp.asarray([1e-3, 2e-3, 2e-3]), jnp.asarray([2.0, 2.0, 2.0])
    pos, fing = drill.feedback_terms(measured9, predicted9, gain, fgain, 0.0025, 0.15)
    np.testing.assert_allclose(pos, [2e-3, 0.0025, 2e-3], atol=1e-7)  # y clipped
    np.testing.assert_allclose(fing, [-0.15, 0.1, 0.0], atol=1e-6)  # f1 opens (clipped)
    np.testing.assert_allclose(
        pos, drill.feedback_offset(measured9[:3], predicted9[:3], gain, 0.0025), atol=1e-7
    )
    # The finger reference adds the offset to the plan, within the joint range.
    cfg = drill.DrillConfig()
    lib = drill.build_library(cfg, DT)
    trial0 = jax.tree.map(lambda x: x[0], trial(cfg, drill.MODE_FORCED))
    t = jnp.asarray(1000, jnp.int32)  # the plan has reached the skill's targets
    args = (cfg, lib, trial0, jnp.asarray(drill.CLOSE), t, jnp.zeros(3), jnp.zeros(S), DT)
    ref = drill.finger_reference(*args, offset=fing)
    np.testing.assert_allclose(ref.q, cfg.finger_close + np.asarray([-0.15, 0.1, 0.0]), atol=1e-6)
    ref = drill.finger_reference(*args[:3], jnp.asarray(drill.REACH), *args[4:], offset=fing)
    np.testing.assert_allclose(ref.q, [0.0, 0.1, 0.0], atol=1e-6)  # open: no negative angles


def test_back_off_is_the_correction_of_the_near_drill():
    """The near drill's plan and first decision are the back-off, demonstrated there. The skill
    graph: the reach may be followed by every correction and close, a correction along one axis
    by the corrections along the other axis and close, close by press; close by default."""
    assert drill.PLANS[4] == (drill.REACH, drill.BACK, drill.CLOSE, drill.PRESS)
    assert drill.FIRST_DECISION[4] == drill.BACK and drill.DEMO_LOCATION[drill.BACK] == 4
    succ, default = drill.skill_graph()
    sideways, along = [drill.LEFT, drill.RIGHT], [drill.APPROACH, drill.BACK]
    assert succ[drill.REACH].tolist() == [False, True, True, True, True, True, False]
    for k in sideways + along:
        other = along if k in sideways else sideways
        assert np.flatnonzero(succ[k]).tolist() == sorted(other + [drill.CLOSE])
    for k in (drill.REACH, *sideways, *along):
        assert default[k] == drill.CLOSE
    assert np.flatnonzero(succ[drill.CLOSE]).tolist() == [drill.PRESS]
    assert default[drill.CLOSE] == drill.PRESS and default[drill.PRESS] == -1
    back = drill.demo_paths(drill.DrillConfig())[drill.BACK]
    np.testing.assert_allclose(back[-1], [0.0, 0.0, -0.02], atol=1e-12)


def _fake_trace(b=4, t=60):
    """A NumPy ``Trace`` [b, t, ...] with every field the drill's outcome and cost read."""
    z = np.zeros
    plan = drill.DrillPlan(
        predicted=z((b, t, S)), skill=z((b, t), int), skill_step=z((b, t), int),
        zeta=z((b, t, 3)), finger_offset=z((b, t, 3)), desired=z((b, t, 3)),
        choice_likelihood=-np.ones((b, t), int), choice_distance=-np.ones((b, t), int),
        switched=z((b, t), bool),
    )  # fmt: skip
    world = drill.DrillWorld(
        drill_pos=z((b, t, 3)), drill_quat=np.tile([1.0, 0, 0, 0], (b, t, 1)), trigger=z((b, t))
    )
    sensors = drill.DrillSensors(signals=z((b, t, S)), ee_pos=z((b, t, 3)), fingers=z((b, t, 3)))
    return tasks.Trace(plan, world, sensors, np.ones((b, t), bool), z(b, bool))


def _batched(fn, config, trace):
    return jax.device_get(jax.vmap(lambda tr: fn(config, None, tr))(trace))


def test_outcome_needs_trigger_grasp_and_upright(config):
    tr = _fake_trace()
    tr.world.trigger[:] = 0.006
    tr.sensors.fingers[:] = 0.4  # stopped by the handle
    tr.sensors.signals[:, :, 12] = 30.0  # palm in contact
    tr.world.trigger[1, -3] = 0.004  # released near the end
    tr.sensors.fingers[2, :, 2] = 1.0  # finger 3 closed on nothing
    half = np.sin(0.25 / 2)
    tr.world.drill_quat[3, -1] = [np.cos(0.25 / 2), half, 0.0, 0.0]  # tipped by 0.25 rad
    out = _batched(drill.outcome, config, tr)
    assert out.success.tolist() == [True, False, False, False]
    assert out.pressed.tolist() == [True, False, True, True]
    assert out.grasp.tolist() == [True, True, False, True]
    assert out.upright.tolist() == [True, True, True, False]
    np.testing.assert_allclose(out.tilt[3], 0.25, atol=1e-6)
    tr = tr._replace(diverged=np.array([True, False, False, False]))
    assert not _batched(drill.outcome, config, tr).success[0]


def test_outcome_reads_the_first_switch(config):
    tr = _fake_trace(b=2)
    tr.plan.skill[0, 31:] = drill.LEFT
    tr.plan.switched[0, 30] = True
    tr.plan.switched[0, 50] = True  # a later switch does not count
    tr.plan.choice_likelihood[0, 30] = drill.LEFT
    tr.plan.choice_distance[0, 30] = drill.APPROACH
    out = _batched(drill.outcome, config, tr)
    assert out.first_choice.tolist() == [drill.LEFT, -1]
    assert out.pick_likelihood.tolist() == [drill.LEFT, -1]
    assert out.pick_distance.tolist() == [drill.APPROACH, -1]


def test_cost_is_the_prediction_error_plus_the_failure_cost(config):
    rng = np.random.default_rng(1)
    tr = _fake_trace(b=2, t=30)
    tr.sensors.signals[:] = rng.normal(0, 1, tr.sensors.signals.shape)
    tr.plan.predicted[:] = rng.normal(0, 1, tr.plan.predicted.shape)
    tr.world.trigger[0] = 0.006  # row 0 succeeds, row 1 does not
    tr.sensors.fingers[0] = 0.4
    tr.sensors.signals[0, :, 12] = 30.0
    costs, valid = _batched(drill.cost, config, tr)
    want = np.zeros((2, 30))
    for b, t, s in np.ndindex(2, 30, S):
        z = (tr.sensors.signals[b, t, s] - tr.plan.predicted[b, t, s]) / drill.MIN_STD[s]
        want[b, t] += z**2 / (S * 30)  # the trial's mean over steps and signals
    want[1, -1] += config.failure_cost
    np.testing.assert_allclose(costs, want, rtol=1e-5)
    assert valid.tolist() == [True, True]
    tr = tr._replace(diverged=np.array([False, True]))
    assert _batched(drill.cost, config, tr)[1].tolist() == [True, False]
