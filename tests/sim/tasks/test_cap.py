"""Cap task ``"cap"`` (Sec. 5.5.3-5.5.4): protocol, the cap's release, the graph decision.

* ``check_protocol`` on a 40-step config (the start of the grasp); the reset's cap angle lies in
  a bin and the outcome's bin is the nearest; the host-side ``initial_states``;
* the cap's release mechanism in native MuJoCo: pulled up, the cap stays on while the pin is
  under the thread ridge and comes off once it has been turned past the ridge's end; it cannot
  be turned back past its seat;
* the per-step graph decision (``graph_decision``, the function the rollout calls) only ever
  moves along edges of the manipulation graph, over random feature streams, and its Eq. (5.11)
  scores and per-step successor choice (lift: remove or regrasp) agree with an independent NumPy
  computation; the teacher names the branch point's successor in training;
* the force loops' set points during the twist (the ASM's mean wrench rotated into the world,
  its knuckle torques); the perturbation profile; the bottle's servos carry the cap (native and
  MJX) and the thread still holds it;
* the branch signal: a native-MuJoCo lift test (joint-space PD, no MJX compile) gives a wrist
  force that separates a free cap from a held one on a few trials;
* the skill tables generalise each DMP exactly (Eq. 3.5 is affine in x0 and g) against a rollout
  from the actual start and goal; ``outcome`` and ``cost`` on synthetic plans; the randomisation;
  bad configs.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from protocol_testing import check_protocol

from jaxasm import asm, dmp
from jaxasm.sim import _mjx, control, tasks
from jaxasm.sim.scene import load_scene
from jaxasm.sim.tasks import cap

CONFIG = cap.default_config()


@pytest.fixture(scope="module")
def task():
    return tasks.load("cap", config=cap.quick_config())


@pytest.fixture(scope="module")
def protocol_batch(task):
    return check_protocol(task, compile_options={"xla_backend_optimization_level": 0})


def test_protocol(task, protocol_batch):
    trace, costs, valid, out = protocol_batch
    assert costs.shape == (2, task.config.n_steps)
    # The NaN row's physics is sound (no decision is due yet); only its scores are not.
    assert np.all(np.isfinite(np.asarray(trace.plan.scores[0])))
    assert not np.any(np.isfinite(np.asarray(trace.plan.scores[1])))
    assert np.all(np.isfinite(np.asarray(trace.sensors.features)))
    # 40 steps: still in the grasp, nothing decided, the cap seated.
    assert np.all(np.asarray(trace.plan.node) == 0)
    np.testing.assert_array_equal(trace.plan.local[0], np.arange(task.config.n_steps))
    assert np.all(np.asarray(trace.plan.outcome) == asm.graph.CONTINUE)
    assert np.all(np.abs(np.asarray(trace.world.cap_height)) < 1e-3)
    assert not np.any(np.asarray(out.removed)) and np.all(np.asarray(costs[0, -1]) == 1.0)
    # The hand descends towards the knob (5 cm over the grasp's first 55 %).
    z = np.asarray(trace.sensors.ee_pos[0, :, 2])
    assert z[-1] < z[0] - 0.002


def test_reset_draws_the_cap_angle_from_a_bin(task, protocol_batch):
    trace, _, _, out = protocol_batch
    angle = np.rad2deg(np.asarray(trace.world.cap_angle[0, 0]))
    bins = np.asarray(task.config.bins)
    inside = (bins[:, 0] - 0.5 <= angle) & (angle <= bins[:, 1] + 0.5)
    assert inside.sum() == 1, angle
    assert int(out.bin[0]) == int(np.argmax(inside))
    # reset draws every bin (a bin at random, uniform in it)
    keys = jax.random.split(jax.random.key(3), 64)
    draw = jax.jit(jax.vmap(lambda k: cap.draw_angle(task.config, k)))
    angles = np.rad2deg(np.asarray(draw(keys)))
    which = [np.nonzero((bins[:, 0] <= a) & (a <= bins[:, 1]))[0] for a in angles]
    assert all(len(w) == 1 for w in which)
    assert {int(w[0]) for w in which} == set(range(len(bins)))


def test_initial_states_are_the_keyframe_with_the_cap_turned(task):
    mj, spec, ids = task.mj_model, task.model.spec, task.model.ids
    angles = np.deg2rad([50.0, 130.0, 215.0])
    states = cap.initial_states(task.config, task.model, mj, angles)
    expected = np.tile(mj.key_qpos[spec.home_key], (3, 1))
    expected[:, ids.hinge_qpos] = angles
    np.testing.assert_allclose(np.asarray(states.data.qpos), expected, rtol=0, atol=1e-6)
    assert states.diverged.shape == (3,) and not np.any(np.asarray(states.diverged))
    # Forward kinematics ran: the pin sits at the cap's angle about the bottle axis.
    pin = np.asarray(states.data.geom_xpos)[:, mj.geom("cap_pin").id]
    axis = mj.site("bottle").pos + mj.body("bottle").pos
    turned = np.arctan2(pin[:, 1] - axis[1], pin[:, 0] - axis[0]) % (2 * np.pi)
    np.testing.assert_allclose(turned, angles, atol=1e-5)


def test_randomize_scales_knob_friction_and_cap_mass(task):
    keys = jax.random.split(jax.random.key(1), 32)
    axes = []

    def batched(m, k):
        model, in_axes = cap.randomize(task.config, m, k)
        axes.append(in_axes)
        return model

    model, in_axes = jax.jit(batched)(task.model, keys), axes[0]
    base, ids = task.model.mjx, task.model.ids
    friction = np.asarray(model.mjx.geom_friction)
    ratio = friction[:, ids.knob_geom, 0] / float(base.geom_friction[ids.knob_geom, 0])
    assert 0.8 <= ratio.min() < 0.9 and 1.1 < ratio.max() <= 1.2
    others = np.delete(friction, ids.knob_geom, axis=1)
    np.testing.assert_array_equal(
        others, np.broadcast_to(np.delete(base.geom_friction, ids.knob_geom, 0), others.shape)
    )
    mass = np.asarray(model.mjx.body_mass)[:, ids.cap_body] / float(base.body_mass[ids.cap_body])
    inertia = np.asarray(model.mjx.body_inertia)[:, ids.cap_body] / np.asarray(
        base.body_inertia[ids.cap_body]
    )
    np.testing.assert_allclose(inertia, np.repeat(mass[:, None], 3, axis=1), rtol=1e-6)
    assert 0.8 <= mass.min() < 0.9 and 1.1 < mass.max() <= 1.2
    assert in_axes.mjx.geom_friction == 0 and in_axes.tables.y_free is None
    # The perturbation: horizontal, its length in perturb_range, its direction all round.
    shift = np.asarray(model.perturbation)
    length = np.linalg.norm(shift, axis=1)
    lo, hi = task.config.perturb_range
    assert np.all(shift[:, 2] == 0.0) and lo <= length.min() and length.max() <= hi + 1e-6
    quadrants = set(np.sign(shift[:, 0]) * 2 + np.sign(shift[:, 1]))
    assert in_axes.perturbation == 0 and len(quadrants) == 4


def test_skill_tables_generalise_each_dmp_exactly(task):
    """reference() = the DMP rolled out from the actual start to the actual goal (Eq. 3.5)."""
    config, model = task.config, task.model
    dt = config.controller().dt(model.spec)
    defs, steps = cap.skill_defs(config), cap.skill_steps(config, dt)
    cfg = dmp.DMPConfig(3, n_basis=config.n_basis)
    start = jnp.asarray([0.55, 0.04, 0.31])
    steps_of = jax.vmap(
        lambda m, node, t: cap.reference(config, m, node, t, start, 0.0, jnp.zeros(3)).arm,
        in_axes=(None, None, 0),
    )
    reference = jax.jit(lambda m, node: steps_of(m, node, jnp.arange(max(steps))))
    for node in (cap.SKILLS.index("grasp"), cap.SKILLS.index("lift")):
        d, n = defs[cap.DEF_OF_NODE[node]], steps[cap.DEF_OF_NODE[node]]
        params = dmp.fit(cfg, jnp.asarray(cap.skill_demo(d, n, dt), jnp.float32), dt)
        goal = model.knob_goal if d.goal_at_knob else start + jnp.asarray(d.delta)
        want = dmp.rollout(cfg, params._replace(start=start, goal=goal), n, dt)
        ref = jax.tree.map(lambda a, n=n: a[:n], reference(model, node))
        np.testing.assert_allclose(ref.pos, want.pos, atol=2e-6)
        np.testing.assert_allclose(ref.vel, want.vel, atol=2e-5)
        assert np.abs(np.asarray(ref.pos[-1] - goal)).max() < 2e-3  # the DMP reaches its goal


# --- the cap's release (native MuJoCo) ---------------------------------------------------------


@pytest.fixture(scope="module")
def scene():
    spec, mj = load_scene("cap")
    return spec, mj


def _hold_arm(spec, mj, d, q_arm, q_fingers=None):
    """Joint PD + gravity compensation of arm (and fingers), as applied forces (native)."""
    d.qfrc_applied[:] = 0.0
    arm = np.asarray(spec.arm_dof)
    qa = np.asarray(spec.arm_qpos)
    d.qfrc_applied[arm] = d.qfrc_bias[arm] + 400.0 * (q_arm - d.qpos[qa]) - 30.0 * d.qvel[arm]
    if q_fingers is not None:
        fd, fq = np.asarray(spec.finger_dof), np.asarray(spec.finger_qpos)
        d.ctrl[np.asarray(spec.finger_act)] = (
            2.0 * (q_fingers - d.qpos[fq]) - 0.05 * d.qvel[fd] + d.qfrc_bias[fd]
        )


def _pull(spec, mj, angle_deg, force=3.0, torque=0.0, steps=400):
    """Cap height and angle after pulling it up with ``force`` N (and turning with ``torque``)."""
    d = mujoco.MjData(mj)
    mujoco.mj_resetDataKeyframe(mj, d, spec.home_key)
    hinge, slide = mj.joint("cap_hinge"), mj.joint("cap_slide")
    d.qpos[hinge.qposadr[0]] = np.deg2rad(angle_deg)
    q_home = d.qpos[np.asarray(spec.arm_qpos)].copy()
    mujoco.mj_forward(mj, d)
    for _ in range(steps):
        _hold_arm(spec, mj, d, q_home)
        d.qfrc_applied[slide.dofadr[0]] += force
        d.qfrc_applied[hinge.dofadr[0]] += torque
        mujoco.mj_step(mj, d)
    return float(d.qpos[slide.qposadr[0]]), float(np.rad2deg(d.qpos[hinge.qposadr[0]]))


def test_cap_comes_off_only_past_the_thread_end(scene):
    spec, mj = scene
    held = [_pull(spec, mj, a)[0] for a in (5.0, 90.0, 180.0, 232.0)]
    free = [_pull(spec, mj, a)[0] for a in (260.0, 300.0, 340.0)]
    # Held: the pin presses on the ridge after its 1 mm gap (plus contact softness).
    assert max(held) < 0.003, held
    # Free: 0.8 s of a 3 N pull lifts it well off the neck (the slide's damping limits speed).
    assert min(free) > 0.03, free
    # The switch-over lies between the ridge's end (240 deg) and where the pin clears it.
    angles = np.arange(232.0, 262.0, 2.0)
    heights = np.array([_pull(spec, mj, a, steps=250)[0] for a in angles])
    first_free = angles[np.argmax(heights > 0.01)]
    assert heights[-1] > 0.01 and heights[0] < 0.003
    assert 238.0 <= first_free <= 256.0, first_free
    # The task's truth threshold is that switch-over, to the 2 deg resolution here.
    assert abs(first_free - CONFIG.release_deg) <= 2.0, first_free


def test_cap_cannot_be_turned_past_its_seat(scene):
    spec, mj = scene
    h, angle = _pull(spec, mj, 20.0, force=0.0, torque=-0.3, steps=500)
    # The hinge's lower limit, 0, is the screwed-in cap: 0.3 N m for 1 s presses it a few
    # degrees into the soft limit, nowhere near the free side of the ridge (-106 deg).
    assert -5.0 < angle < 1.0, angle
    assert h < 0.003


def _lift_force(spec, mj, angle_deg, friction=1.2):
    """Native lift test: descend onto the knob, close, lift 3 cm; returns the peak change of the
    wrist force along world z during the lift (N) and the cap's final height."""
    mj.geom_friction[mj.geom("cap_knob").id, 0] = friction
    d = mujoco.MjData(mj)
    mujoco.mj_resetDataKeyframe(mj, d, spec.home_key)
    d.qpos[mj.joint("cap_hinge").qposadr[0]] = np.deg2rad(angle_deg)
    mujoco.mj_forward(mj, d)
    qa = np.asarray(spec.arm_qpos)
    q = d.qpos[qa].copy()
    site = spec.grasp_site
    p0 = d.site_xpos[site].copy()
    rot0 = d.site_xmat[site].reshape(3, 3).copy()
    jp, jr = np.zeros((3, mj.nv)), np.zeros((3, mj.nv))
    fingers_closed = np.asarray(CONFIG.finger_close)
    down = np.array([0.0, 0.0, -CONFIG.approach])
    fz_ref, fz_peak = None, 0.0
    n_down, n_close, n_lift = 250, 150, 300
    for i in range(n_down + n_close + n_lift):
        if i < n_down:
            target = p0 + down * min(1.0, i / (0.8 * n_down))
        elif i < n_down + n_close:
            target = p0 + down
        else:
            s = min(1.0, (i - n_down - n_close) / (0.8 * n_lift))
            target = p0 + down + np.array([0.0, 0.0, CONFIG.lift_height * s])
        # Resolved-rate IK on the desired joint positions (from the measured pose).
        mujoco.mj_jacSite(mj, d, jp, jr, site)
        jac = np.vstack([jp, jr])[:, np.asarray(spec.arm_dof)]
        rot = d.site_xmat[site].reshape(3, 3)
        e_rot = 0.5 * sum(np.cross(rot[:, k], rot0[:, k]) for k in range(3))
        err = np.concatenate([target - d.site_xpos[site], e_rot])
        q = d.qpos[qa] + jac.T @ np.linalg.solve(jac @ jac.T + 1e-4 * np.eye(6), err)
        closing = i >= n_down
        _hold_arm(spec, mj, d, q, fingers_closed if closing else np.zeros(3))
        mujoco.mj_step(mj, d)
        f_world = d.site_xmat[spec.ft_site].reshape(3, 3) @ d.sensordata[spec.ft_force_adr :][:3]
        if i == n_down + n_close - 1:
            fz_ref = f_world[2]
        elif i >= n_down + n_close:
            fz_peak = max(fz_peak, abs(f_world[2] - fz_ref))
    return fz_peak, float(d.qpos[mj.joint("cap_slide").qposadr[0]])


def test_branch_signal_separates_free_and_held_caps(scene):
    spec, mj = scene
    mj = mujoco.MjModel.from_xml_path(spec.path)  # own copy: friction is changed below
    free = [_lift_force(spec, mj, a, f) for a, f in ((290.0, 1.2), (320.0, 1.0))]
    held = [_lift_force(spec, mj, a, f) for a, f in ((60.0, 1.2), (200.0, 1.0))]
    assert all(h > CONFIG.lifted for _, h in free), free  # the lift test lifts a free cap
    assert all(h < 0.003 for _, h in held), held
    # The wrist force change during the lift: the cap's weight and inertia (< 1.5 N) when free,
    # the ridge holding the cap against the grip (several N) when held.
    assert max(f for f, _ in free) < 1.5, free
    assert min(f for f, _ in held) > 3.0, held


# --- the graph decision ------------------------------------------------------------------------


def _random_stats(key, n_steps, n_features):
    """Statistics of the ASMs for the synthetic streams: every ASM mean 1 (sd 0.1), except the
    first lift test's (both outcomes are nominal there: sd 2, so +3 does not flag) and the
    regrasp's first step (mean 4: it follows a lift that held the cap, which reads +3)."""
    traces = 1.0 + 0.1 * jax.random.normal(key, (6, n_steps, n_features))
    one = asm.fit_statistics(traces, jnp.zeros(6), 1.0, min_std=0.05)
    stats = jax.tree.map(lambda *a: jnp.stack(a), *([one] * cap.N_ASM))
    lift, regrasp = cap.ASM_OF[cap.SKILLS.index("lift")], cap.ASM_OF[cap.SKILLS.index("regrasp")]
    std = stats.std.at[lift].set(2.0)
    mean = stats.mean.at[regrasp, 0].set(4.0)
    return stats._replace(mean=mean, std=std)


def _nll(x, mu, sd):
    """Eq. (5.11), independently: -sum_i log N(x_i; mu_i, sd_i), float64 NumPy."""
    x, mu, sd = (np.asarray(a, np.float64) for a in (x, mu, sd))
    return float(np.sum(0.5 * ((x - mu) / sd) ** 2 + np.log(sd) + 0.5 * np.log(2.0 * np.pi)))


def test_graph_decisions_only_take_graph_edges():
    """The rollout's decision function only moves along the graph's edges, and the first lift
    test's successor is the Eq. (5.11) choice among its two nominal successors at every step.

    Feature streams are drawn from the statistics (nominal) except where a trial's cap is held:
    then the lift tests read +3 in every signal. At the first lift test that is nominal (its
    statistics cover both outcomes) and Eq. (5.11) picks regrasp, whose first step expects it,
    over remove; at the second it is a failure without a recovery edge (halt). Some trials get
    bursts of deviations in other skills (failures where no recovery edge exists). Every path of
    the graph is exercised; every step's decision is checked against the graph's masks, and every
    step's choice and scores against an independent NumPy computation of Eq. (5.11).
    """
    graph = cap.build_graph()
    masks = graph.masks()
    assert graph.successors("lift") == ("remove", "regrasp")
    n_steps = jnp.asarray([12, 10, 8, 9, 11, 10, 8, 12], jnp.int32)  # short skills, HOLD last
    stats = _random_stats(jax.random.PRNGKey(0), 12, cap.N_FEATURES)
    no_teacher = jnp.zeros(len(cap.SKILLS) + 1, bool)
    lift, lift_again = cap.SKILLS.index("lift"), cap.SKILLS.index("lift_again")
    n_total = 120

    def one(key, held1, held2, burst_at):
        stats0 = jax.tree.map(lambda a: a[0], stats)

        def body(carry, t):
            det, gs, node, tl = carry
            x = 1.0 + 0.1 * jax.random.normal(jax.random.fold_in(key, t), (cap.N_FEATURES,))
            burst = (t >= burst_at) & (t < burst_at + 5)
            deviate = ((node == lift) & held1) | ((node == lift_again) & held2) | burst
            x = jnp.where(deviate, x + 3.0, x)
            g = cap.graph_decision(
                CONFIG, masks, stats, n_steps, det, gs, x, node, tl, no_teacher, jnp.asarray(False)
            )
            fresh = asm.init_detector(stats0)
            det = jax.tree.map(lambda a, b: jnp.where(g.changed, a, b), fresh, g.det)
            tl = jnp.where(g.changed, 0, tl + 1)
            out = (node, g.node, g.decision.outcome, g.choice, g.scores, x)
            return (det, g.graph, g.node, tl), out

        init = (asm.init_detector(stats0), asm.init_graph_state(0), jnp.int32(0), jnp.int32(0))
        return jax.lax.scan(body, init, jnp.arange(n_total))[1]

    held1 = jnp.asarray([False, True, True, False, True, True])
    held2 = jnp.asarray([False, False, True, False, True, False])
    # Bursts of 5 steps: in grasp, in twist, and in the regrasp after a held first lift test.
    burst_at = jnp.asarray([-10, -10, -10, 3, 14, 32])
    keys = jax.random.split(jax.random.PRNGKey(1), 6)
    node, new_node, outcome, choice, scores, xs = (
        np.asarray(a) for a in jax.jit(jax.vmap(one))(keys, held1, held2, burst_at)
    )
    nominal, recovery = np.asarray(masks.nominal), np.asarray(masks.recovery)
    mean, std = np.asarray(stats.mean), np.asarray(stats.std)
    visited, ends, lift_choices = set(), [], []
    for trial in range(6):
        end = None
        for i, (a, b, o) in enumerate(zip(node[trial], new_node[trial], outcome[trial])):
            if a == cap.HOLD:
                assert b == cap.HOLD and choice[trial, i] == -1  # stopped stays stopped
                continue
            # Eq. (5.11) of the sample under every node's initial statistics, and the choice
            # among the nominal successors, at every step.
            x = xs[trial, i]
            want = [_nll(x, mean[cap.ASM_OF[k], 0], std[cap.ASM_OF[k], 0]) for k in range(7)]
            np.testing.assert_allclose(scores[trial, i], want, rtol=1e-5)
            succ = np.nonzero(nominal[a])[0]
            want_choice = succ[np.argmin(np.asarray(want)[succ])] if succ.size else -1
            assert choice[trial, i] == want_choice, (trial, i, graph.names[a])
            if o == asm.graph.CONTINUE:
                assert b == a
            elif o == asm.graph.SWITCH:
                assert nominal[a, b], (graph.names[a], graph.names[b])
                assert b == choice[trial, i]  # the switch takes the step's Eq. (5.11) choice
                visited.add((graph.names[a], graph.names[b]))
                if a == lift:
                    lift_choices.append((trial, graph.names[b]))
            elif o == asm.graph.RECOVER:
                assert recovery[a, b], (graph.names[a], graph.names[b])
                visited.add((graph.names[a], graph.names[b]))
            else:
                assert o in (asm.graph.HALT, asm.graph.DONE) and b == cap.HOLD
                if o == asm.graph.DONE:
                    assert not nominal[a].any()
                else:  # failure without a recovery edge (or convergence without a successor)
                    assert not recovery[a].any()
                end = (graph.names[a], asm.graph.OUTCOMES[o])
        ends.append(end)
    # Without bursts: free cap -> removed; held then free -> regrasp, removed; held twice ->
    # halt at the second lift test.
    assert ends[0] == ("remove", "done")
    assert ends[1] == ("remove", "done")
    assert ends[2] == ("lift_again", "halt")
    # A predicted failure in a skill without a recovery edge halts there.
    assert ends[3:] == [("grasp", "halt"), ("twist", "halt"), ("regrasp", "halt")]
    assert visited == set(graph.edges) | set(graph.recovery_edges)
    # The first lift test chose by the cap: remove when free, regrasp when held.
    assert lift_choices == [(0, "remove"), (1, "regrasp"), (2, "regrasp"), (5, "regrasp")]


def test_teacher_names_the_branch_successor():
    """In training the teacher's label picks the branch point's successor, whatever Eq. (5.11)
    says: regrasp when the cap is held, remove when free; elsewhere it replaces the detector."""
    masks = cap.build_graph().masks()
    n_steps = jnp.asarray([4] * 8, jnp.int32)
    stats = _random_stats(jax.random.PRNGKey(0), 4, cap.N_FEATURES)
    stats0 = jax.tree.map(lambda a: a[0], stats)
    teacher = cap.teacher_flags()
    lift, lift_again = cap.SKILLS.index("lift"), cap.SKILLS.index("lift_again")

    @jax.jit
    def decide(x, node, held):
        g = cap.graph_decision(
            CONFIG,
            masks,
            stats,
            n_steps,
            asm.init_detector(stats0),
            asm.init_graph_state(node),
            x,
            jnp.int32(node),
            jnp.int32(3),
            teacher,
            held,
        )
        return g.node, g.decision.outcome, g.choice

    x_free, x_held = jnp.ones(cap.N_FEATURES), jnp.full(cap.N_FEATURES, 4.0)
    # The teacher overrides the likelihood: a sample that looks held but the cap came up.
    node, out, choice = decide(x_held, lift, jnp.asarray(False))
    assert int(node) == cap.SKILLS.index("remove") and int(out) == asm.graph.SWITCH
    assert int(choice) == cap.SKILLS.index("regrasp")  # what Eq. (5.11) alone would take
    node, out, _ = decide(x_free, lift, jnp.asarray(True))
    assert int(node) == cap.SKILLS.index("regrasp") and int(out) == asm.graph.SWITCH
    # At the second lift test the teacher's label is a failure: halt (no recovery edge).
    node, out, _ = decide(x_free, lift_again, jnp.asarray(True))
    assert int(node) == cap.HOLD and int(out) == asm.graph.HALT
    node, out, _ = decide(x_free, lift_again, jnp.asarray(False))
    assert int(node) == cap.SKILLS.index("remove") and int(out) == asm.graph.SWITCH


def test_force_reference_tracks_the_asm_expectation(task):
    """Fig. 5.11 set points: during the twist the wrist wrench set point is the twist ASM's mean
    contact wrench rotated hand -> world, the knuckle set point its mean knuckle torques;
    elsewhere (the lift) the wrench set point is the measurement (no error)."""
    model = task.model
    t_max = int(np.max(np.asarray(model.tables.n_steps)))
    rng = np.random.default_rng(0)
    mean = rng.normal(size=(cap.N_ASM, t_max, cap.N_FEATURES)).astype(np.float32)
    stats = asm.SensorStatistics(*[None] * len(asm.SensorStatistics._fields))._replace(
        mean=jnp.asarray(mean)
    )
    angle = 0.7
    rot = np.array(
        [[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]]
    ) @ np.diag([1.0, -1.0, -1.0])
    measured = jnp.asarray(rng.normal(size=6), jnp.float32)
    twist, lift = cap.SKILLS.index("twist_again"), cap.SKILLS.index("lift")
    t = 37
    on, wrench, knuckle = cap.force_reference(model, stats, twist, t, jnp.asarray(rot), measured)
    w = mean[cap.ASM_OF[twist], t, 3:9]
    np.testing.assert_allclose(wrench, np.concatenate([rot @ w[:3], rot @ w[3:]]), atol=1e-5)
    np.testing.assert_allclose(knuckle, mean[cap.ASM_OF[twist], t, 9:12])
    assert float(on) == 1.0
    on, wrench, _ = cap.force_reference(model, stats, lift, t, jnp.asarray(rot), measured)
    assert float(on) == 0.0
    np.testing.assert_array_equal(wrench, measured)


def test_perturbation_profile_moves_the_bottle_during_the_first_twist(task):
    config = CONFIG
    spec = task.model.spec
    n = cap.skill_steps(config, config.controller().dt(spec))
    s = cap.perturbation_profile(config, spec)
    a, b = config.perturb_window
    start, end = n[0] + a * n[1], n[0] + b * n[1]
    k = np.arange(s.size)
    assert s.size == cap.horizon(config, spec)
    assert np.all(s[k <= start] == 0.0) and np.all(s[k >= end] == 1.0)
    assert np.all(np.diff(s) >= 0.0) and n[0] < start < end < n[0] + n[1]


def test_mjx_bottle_servos_carry_the_cap(task):
    """In MJX too the servos move the bottle and the cap with it (a mocap bottle did not: MJX
    left its child, the cap, in place), and the cap stays seated (no pull)."""
    model, mj = task.model, task.mj_model
    state = cap.initial_states(task.config, model, mj, np.deg2rad([60.0]))
    data = jax.tree.map(lambda a: a[0], state.data)
    act = np.asarray(model.ids.bottle_act)
    ctrl = data.ctrl.at[act].set(jnp.asarray([-0.015, 0.02]))
    q_arm = data.qpos[np.asarray(model.spec.arm_qpos)]

    @jax.jit
    def run(d):
        def body(d, _):
            u = control.posture_ctrl(model.spec, model.mjx, d, ctrl, q_arm)
            return _mjx.step(model.mjx, d.replace(ctrl=u)), None

        return jax.lax.scan(body, d, None, length=150)[0]

    end = run(data)
    moved = np.asarray(end.site_xpos[model.ids.cap_site] - data.site_xpos[model.ids.cap_site])
    np.testing.assert_allclose(moved[:2], [-0.015, 0.02], atol=1.5e-3)
    np.testing.assert_allclose(end.qpos[np.asarray(model.ids.bottle_qpos)], moved[:2], atol=1e-4)
    assert abs(float(end.qpos[model.ids.slide_qpos])) < 2e-3


def test_bottle_servos_carry_the_cap_and_the_thread_still_holds(scene):
    """Native MuJoCo: moving the servos' targets moves the bottle, the cap with it, and the cap
    (at 60 deg, under the ridge) still does not come off when pulled up."""
    spec, mj = scene
    d = mujoco.MjData(mj)
    mujoco.mj_resetDataKeyframe(mj, d, spec.home_key)
    d.qpos[mj.joint("cap_hinge").qposadr[0]] = np.deg2rad(60.0)
    mujoco.mj_forward(mj, d)
    cap0 = d.site_xpos[mj.site("cap").id].copy()
    q_home = d.qpos[np.asarray(spec.arm_qpos)].copy()
    slide = mj.joint("cap_slide")
    for _ in range(500):
        _hold_arm(spec, mj, d, q_home)
        d.ctrl[mj.actuator("bottle_x").id] = 0.02
        d.ctrl[mj.actuator("bottle_y").id] = -0.01
        d.qfrc_applied[slide.dofadr[0]] += 3.0
        mujoco.mj_step(mj, d)
    moved = d.site_xpos[mj.site("cap").id] - cap0
    np.testing.assert_allclose(moved[:2], [0.02, -0.01], atol=1.5e-3)
    assert float(d.qpos[slide.qposadr[0]]) < 0.003


# --- outcome and cost on synthetic plans -------------------------------------------------------


N_SYNTHETIC = 31  # 7 executions of 4 steps and 3 steps of HOLD at most


def _synthetic_trace(path, ends, final_height, angle_deg, lengths=4, nan_score=False):
    """A trace of ``N_SYNTHETIC`` steps whose plan executes ``path`` (node names), each for
    ``lengths`` steps, the last ending with ``ends``, then HOLD; cap height 0 until the end."""
    tail = N_SYNTHETIC - lengths * len(path)
    node, local, out = [], [], []
    for i, name in enumerate(path):
        k = cap.SKILLS.index(name)
        node += [k] * lengths
        local += list(range(lengths))
        last = ends if i == len(path) - 1 else asm.graph.SWITCH
        out += [asm.graph.CONTINUE] * (lengths - 1) + [last]
    node += [cap.HOLD] * tail
    local += list(range(tail))
    out += [-1] * tail
    n = len(node)
    scores = np.zeros((n, len(cap.SKILLS)), np.float32)
    if nan_score:
        scores[1, 2] = np.nan
    plan = cap.CapPlan(
        np.asarray(node, np.int32),
        np.asarray(local, np.int32),
        np.asarray(out, np.int32),
        np.zeros(n, bool),
        scores,
        np.full(n, -1, np.int32),
    )
    height = np.zeros(n, np.float32)
    height[-1] = final_height
    angle = np.full(n, np.deg2rad(angle_deg), np.float32)
    world = cap.CapWorld(height, angle, np.zeros((n, 3), np.float32))
    sensors = cap.CapSensors(
        np.zeros((n, cap.N_FEATURES), np.float32), np.zeros((n, 3), np.float32)
    )
    return tasks.Trace(plan, world, sensors, np.ones(n, bool), np.asarray(False))


def test_outcome_and_cost(task):
    config, model = task.config, task.model
    done, halt = asm.graph.DONE, asm.graph.HALT
    nominal = ("grasp", "twist", "lift", "remove")
    recovered = ("grasp", "twist", "lift", "regrasp", "twist_again", "lift_again", "remove")
    stuck = ("grasp", "twist", "lift", "regrasp", "twist_again", "lift_again")
    cases = [
        # path, end, height, angle, success, correct, invalid, recoveries
        (nominal, done, 0.1, 210.0, True, True, 0, 0),
        (recovered, done, 0.1, 130.0, True, True, 0, 1),
        (stuck, halt, 0.0, 50.0, False, True, 0, 1),
        (stuck, halt, 0.0, 130.0, False, False, 0, 1),  # releasable, but halted
        (("grasp", "twist", "lift"), halt, 0.0, 50.0, False, False, 0, 0),  # halted too early
        (nominal, done, 0.05, 210.0, False, False, 0, 0),  # not high enough
        (("grasp", "lift", "remove"), done, 0.1, 210.0, False, True, 1, 0),  # grasp -> lift
    ]
    traces = [_synthetic_trace(*case[:4]) for case in cases]
    # A diverged rollout is neither a success nor valid; a NaN score makes it invalid.
    nominal_trace = _synthetic_trace(nominal, done, 0.1, 210.0)
    traces.append(nominal_trace._replace(diverged=np.asarray(True)))
    traces.append(_synthetic_trace(nominal, done, 0.1, 210.0, nan_score=True))
    batch = jax.tree.map(lambda *a: np.stack(a), *traces)

    @jax.jit
    def score(m, trace):
        one = lambda t: (cap.outcome(config, m, t), *cap.cost(config, m, t))  # noqa: E731
        return jax.vmap(one)(trace)

    out, costs, valid = jax.device_get(score(model, batch))
    for i, (path, end, h, angle, success, correct, invalid, recoveries) in enumerate(cases):
        label = (path, end, h, angle)
        assert bool(out.success[i]) == success, label
        assert bool(out.correct[i]) == correct, label
        assert int(out.invalid_edges[i]) == invalid, label
        assert int(out.recoveries[i]) == recoveries, label
        assert int(out.final_outcome[i]) == end, label
        assert int(out.final_node[i]) == cap.SKILLS.index(path[-1]), label
        assert bool(valid[i]), label
        np.testing.assert_array_equal(costs[i, :-1], 0.0)
        assert float(costs[i, -1]) == (0.0 if correct else 1.0), label
    assert costs.shape == (len(traces), N_SYNTHETIC)
    assert not bool(out.success[-2]) and not bool(out.correct[-2]) and not bool(valid[-2])
    assert bool(out.success[-1]) and not bool(valid[-1])
    # executions() splits the plan where the local step restarts (HOLD excluded).
    segs = cap.executions(batch.plan, 1)
    assert [cap.SKILLS[s[0]] for s in segs] == list(recovered)
    assert [s[1] for s in segs] == list(range(0, 4 * len(recovered), 4))
    assert segs[-1][3] == done and all(s[3] == asm.graph.SWITCH for s in segs[:-1])


def test_config_rejects_bad_values():
    for bad in (
        dict(n_substeps=0),
        dict(n_steps=0),
        dict(durations=(1.0, 1.0)),
        dict(bins=((10.0, 5.0), (1.0, 2.0), (3.0, 4.0))),
        dict(bin_names=("a",)),
        dict(stuck_bin=3),
        dict(rule=(1.5, 3, 5)),
        dict(mass_range=(0.0, 1.0)),
        dict(friction_range=(1.2, 0.8)),
        dict(perturb_range=(0.03, 0.01)),
    ):
        with pytest.raises(ValueError):
            dataclasses.replace(CONFIG, **bad)
    with pytest.raises(ValueError, match="unknown nodes"):
        cap.teacher_flags(("lift", "jump"))


def test_accuracy_by_decision_counts_each_type():
    decisions = [
        {"decision_type": "a", "correct": True},
        {"decision_type": "b", "correct": False},
        {"decision_type": "a", "correct": False},
        {"decision_type": "a", "correct": True},
    ]
    out = cap.accuracy_by_decision(decisions)
    assert out == {
        "a": {"accuracy": 2 / 3, "n": 3, "n_correct": 2},
        "b": {"accuracy": 0.0, "n": 1, "n_correct": 0},
    }
