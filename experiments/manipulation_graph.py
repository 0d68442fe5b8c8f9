"""Unscrewing a cap that may or may not come off, sequenced by a manipulation graph (Sec. 5.5.3).

Scene ``models/cap_scene.xml``: a bottle fixed on the table, its cap on a hinge (about the bottle
axis) and a slide (along it). A pin on the cap sits under a thread ridge covering 240 degrees of
the neck; the cap lifts only once it has been turned past the ridge's end. The cap's initial
angle is drawn per trial (hidden from the robot) from three bins: released by the first twist,
needing a second twist, or stuck (more rotation than two twists give). The branch can therefore
only be decided by sensing.

Skills (ASMs), each a Cartesian DMP of the grasp site (the rollout of an ATS DMP is affine in
g - x0, so each is precomputed once as a zero-goal rollout plus the unit-goal response and
generalised exactly to the current start and goal), a hand rotation about the bottle axis
(minimum-jerk profile; the hand points down, so the wrist turns the cap) and finger targets:

    grasp         descend 5 cm onto the knob and close the fingers (goal in the bottle frame)
    twist         turn the cap by TWIST_DEG about the bottle axis
    lift          pull the cap up 3 cm: the lift test of the branch
    remove        lift it 9 cm further, off the neck (task done)
    regrasp       recovery: open, move up, turn the open hand back, come down and close again
    twist_again   as twist (same ASM statistics)
    lift_again    as lift (same ASM statistics)

Manipulation graph (``asm.ManipulationGraph``): grasp -> twist -> lift -> remove; lift has the
recovery edge to regrasp -> twist_again -> lift_again -> remove; lift_again has no recovery edge,
so a predicted failure there halts (the cap is stuck). The graph is evaluated at every control
step with the three outcomes of Sec. 5.5.3: continue; failure predicted (the online detector of
Table 5.1 on the current skill's statistics, c = 1e-8, n = 3, m = 5) -> the recovery successor or
halt; converged (the skill's duration elapsed) -> the most likely valid successor (Eq. 5.11 of
the current sample under each successor's initial statistics). Nothing else switches. Every node
here has at most one nominal and one recovery successor, so the Eq. (5.11) choice among valid
successors is trivial in this graph (the scores are computed and passed all the same); the branch
is decided by failure prediction at the lift test, as in Fig. 5.21 (top row: the cap did not come
off, the hand re-opens; bottom row: it came off and is removed).

Simplifications, said plainly: the bottle is fixed (no second arm); the cap slides along a guide
after release instead of becoming a free body; the wrist turns the cap once per twist and the
recovery re-grasps it (an unscrewing ratchet); the skill demonstrations are synthetic
(minimum-jerk) rather than kinesthetic; "convergence" is the end of the skill's duration; the
fingers are position-controlled only (Eq. 5.10 with a zero knuckle-torque set point: the grip is on
the proximal links, which the distal knuckle sensors do not see, and a non-zero set point wound
the PI up until the fingers wrapped round the knob); the expected sensor trajectories are used
by the detector as statistics, not as sensor DMPs in a feedback loop (no force control). The
features are a Tab. 5.19 subset (42 values): 3 proximal finger angles, the wrist contact
wrench (hand frame, 6), 3 knuckle torques, distances from the three fingertips and the palm pad
to the knob (4), palm and tool pose relative to the tracked cap (14) and their relative
velocities (12). The cap is tracked by position only: the knob is rotationally symmetric, so its
turn angle is not observable (its frame takes the bottle's orientation). No audio features (the
simulator has no sound).

Protocol: training in two rounds of the same compiled program. Round 1: a teacher instead of the
detector says whether each lift test failed (from the simulator's cap height, at the lift's end);
the statistics of each ASM are fit on its successful executions (``asm.fit_statistics``, std
floored at the sensors' resolution, ``FLOORS``). Round 2 (new trials): the lift test runs with
its detector, so the recovery is taught from the states in which the detector actually hands
over (early in the lift), the teacher watching the other skills; the statistics are refit on both
rounds (Sec. 5.5.3: recovery behaviours are taught after the failure was observed). The test
trials (other random cap angles, knob friction and cap mass) run with the detector everywhere.

Metrics (``metrics.json``): ``success_rate`` (trials whose end is correct: the cap removed when it
was releasable within two twists, a halt with the cap on when it was stuck), ``branch_accuracy``
(correct branch decisions at the lift tests / lift tests decided; correct = recover when the cap
was still held by the thread at that lift, switch to remove when it was free), ``n_trials``
(test trials), plus the confusion of branch decisions, recoveries used, halts, false alarms in
other skills, diverged trials and the release angle.

Measured (2-core CPU, seed 0): quick mode (24 training + 24 test trials) ``success_rate`` 1.0 and
``branch_accuracy`` 40/40; full mode (60 training trials per round, 90 test trials, 550 s)
``success_rate`` 1.0 and 150/150 branch decisions (60 free caps sent on to remove, 90 held caps
to the recovery or the halt), no invalid edge. The branch is easy to sense: a held cap pulls
about 15-20 N on the wrist during the lift test, a free one under 1 N.
"""

from __future__ import annotations

from jaxasm.sim.xla_flags import enable_mjx_cpu_flags

enable_mjx_cpu_flags()  # before JAX creates its CPU backend (this experiment runs MJX)

import dataclasses  # noqa: E402
import time  # noqa: E402
from typing import NamedTuple  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import mjx  # noqa: E402

from experiments._common import log, parse_args, pyplot, save_figure, write_metrics  # noqa: E402
from jaxasm import asm, dmp, sim  # noqa: E402
from jaxasm.sim import control, spatial  # noqa: E402

N_SUB = 2  # physics steps (2 ms) per control step
DT = 0.004  # s, control period
TWIST_DEG = 80.0
# Initial cap angle bins (deg). The cap comes off from about 243 deg (measured in
# tests/asm/test_manipulation_graph_experiment.py: held at 242, free at 244; the pin slides off the
# ridge's rounded end), so the rotation needed is 14-44 deg (first twist), 94-124 (second twist)
# or 174-204 (stuck: more than the two twists of 80 deg, which achieve about 70 deg each).
BINS = ((199.0, 229.0), (119.0, 149.0), (39.0, 69.0))
BIN_NAMES = ("first_twist", "second_twist", "stuck")
THESIS_RULE = (1e-8, 3, 5)  # c, n, m of Sec. 5.2
LIFTED = 0.01  # m, cap height at which it has come off the thread
REMOVED = 0.08  # m, cap height that counts as removed
KNOB_ABOVE_CAP = 0.021  # m, knob centre above the cap body origin (site "cap")
GRASP_DEPTH = 0.0  # m, grasp site this far below the knob centre
APPROACH = 0.05  # m, home: grasp site above the knob centre
# rad, proximal targets of f1, f2, f3 about 0.2 rad past contact with the knob (f1 and f2 touch
# it near 0.25 rad, the thumb f3 near 0.07): about 7 N per finger. Pure position PD: with a
# knuckle-torque set point the PI wound up (the contact is on the proximal links, whose torque
# the distal knuckle sensor does not see) and the fingers wrapped round the knob.
FINGER_CLOSE = (0.45, 0.45, 0.28)
FINGER_TORQUE = 0.0  # N m, knuckle set point while holding (0: PI off)
SKILLS = ("grasp", "twist", "lift", "remove", "regrasp", "twist_again", "lift_again")
ASM_OF = (0, 1, 2, 3, 4, 1, 2)  # node -> ASM (statistics shared by the repeated skills)
N_ASM = 5
HOLD = len(SKILLS)  # pseudo-node after halt / done: hold the last reference


@dataclasses.dataclass(frozen=True)
class SkillDef:
    """One skill: duration, DMP demo displacement, goal mode, hand turn and finger schedule."""

    name: str
    duration: float  # s
    delta: tuple = (0.0, 0.0, 0.0)  # m, demo displacement (start frame)
    bump: float = 0.0  # m, up-and-down height of the demo path (regrasp)
    goal_at_knob: bool = False  # goal in the bottle frame (the knob) instead of start + delta
    turn: float = 0.0  # rad, hand rotation about world z
    turn_window: tuple = (0.0, 1.0)  # fraction of the duration over which the turn happens
    fingers: tuple | None = None  # proximal targets at the end (None: keep)
    finger_window: tuple = (0.0, 1.0)  # where the fingers close to ``fingers``
    open_window: tuple | None = None  # where they open first (regrasp)
    torque_window: tuple | None = None  # fractions where the knuckle set point is on
    pos_window: tuple = (0.0, 1.0)


SKILL_DEFS = (
    SkillDef(
        "grasp",
        0.8,
        delta=(0.0, 0.0, -APPROACH),
        goal_at_knob=True,
        pos_window=(0.0, 0.55),
        fingers=FINGER_CLOSE,
        finger_window=(0.55, 0.85),
        torque_window=(0.8, 1.01),
    ),
    SkillDef(
        "twist",
        1.0,
        turn=np.deg2rad(TWIST_DEG),
        turn_window=(0.05, 0.9),
        torque_window=(0.0, 1.01),
    ),
    SkillDef("lift", 0.6, delta=(0.0, 0.0, 0.03), torque_window=(0.0, 1.01)),
    SkillDef("remove", 0.5, delta=(0.0, 0.0, 0.09), torque_window=(0.0, 1.01)),
    SkillDef(
        "regrasp",
        1.5,
        delta=(0.0, 0.0, 0.0),
        bump=0.07,
        goal_at_knob=True,
        pos_window=(0.12, 0.82),
        turn=-np.deg2rad(TWIST_DEG),
        turn_window=(0.42, 0.62),
        fingers=FINGER_CLOSE,
        open_window=(0.0, 0.12),
        finger_window=(0.82, 0.95),
        torque_window=(0.95, 1.01),
    ),
)
DEF_OF_NODE = (0, 1, 2, 3, 4, 1, 2)


def build_graph() -> asm.ManipulationGraph:
    """The graph of the module docstring, built incrementally (Sec. 5.5.3)."""
    g = asm.ManipulationGraph()
    g = g.add_skill("grasp")
    g = g.add_skill("twist", predecessors=("grasp",))
    g = g.add_skill("lift", predecessors=("twist",))
    g = g.add_skill("remove", predecessors=("lift",))
    g = g.add_skill("regrasp", recovers=("lift",))
    g = g.add_skill("twist_again", predecessors=("regrasp",))
    g = g.add_skill("lift_again", predecessors=("twist_again",), successors=("remove",))
    assert g.names == SKILLS
    return g


def _window(n, window):
    """Minimum-jerk 0 -> 1 over the fraction ``window`` of n steps, and its time derivative."""
    t = np.arange(n) / max(n - 1, 1)
    a, b = window
    u = np.clip((t - a) / max(b - a, 1e-9), 0.0, 1.0)
    s = 10 * u**3 - 15 * u**4 + 6 * u**5
    ds = (30 * u**2 - 60 * u**3 + 30 * u**4) / (max(b - a, 1e-9) * (n - 1) * DT)
    ds = np.where((u > 0) & (u < 1), ds, 0.0)
    return s, ds


class SkillTables(NamedTuple):
    """Per-node schedules, padded to T_max (index [node, step]); node HOLD is all-hold.

    Attributes:
        n_steps: [K + 1] int steps of each node (HOLD: T_max).
        y_free, v_free: [K + 1, T, 3] DMP rollout with start = goal = 0 (the forcing term's path).
        u_goal, du_goal: [K + 1, T] response to a unit goal offset (the same for all dims).
        delta: [K + 1, 3] start-frame goal offset; goal_at_knob: [K + 1] bool.
        turn: [K + 1] rad; turn_s, turn_ds: [K + 1, T] profile.
        finger_goal: [K + 1, 3]; finger_open, finger_close: [K + 1, T] profiles, the target being
            (1 - close) (1 - open) f0 + close goal (f0: the target at the skill's onset).
        torque_on: [K + 1, T] knuckle set point on (1) or off (0).
    """

    n_steps: np.ndarray
    y_free: np.ndarray
    v_free: np.ndarray
    u_goal: np.ndarray
    du_goal: np.ndarray
    delta: np.ndarray
    goal_at_knob: np.ndarray
    turn: np.ndarray
    turn_s: np.ndarray
    turn_ds: np.ndarray
    finger_goal: np.ndarray
    finger_open: np.ndarray
    finger_close: np.ndarray
    torque_on: np.ndarray


def skill_tables() -> SkillTables:
    """Learn each skill's DMP from its synthetic demonstration and tabulate the schedules.

    ATS DMP (Eq. 3.5): tau v' = K (g - x) - D v - K (g - x0) s + K f(s) is linear in (x - x0,
    g - x0) for a fixed forcing term, so its rollout from any start to any goal is
    x0 + y_free(t) + (g - x0) u(t), with y_free the rollout for g = x0 = 0 and u that of the
    unforced DMP for a unit goal: exact, and two rollouts per skill instead of one per step.
    """
    steps = [int(round(d.duration / DT)) for d in SKILL_DEFS]
    t_max = max(steps)
    k = len(SKILLS) + 1
    tab = {
        "n_steps": np.full(k, t_max, np.int32),
        "y_free": np.zeros((k, t_max, 3)),
        "v_free": np.zeros((k, t_max, 3)),
        "u_goal": np.ones((k, t_max)),
        "du_goal": np.zeros((k, t_max)),
        "delta": np.zeros((k, 3)),
        "goal_at_knob": np.zeros(k, bool),
        "turn": np.zeros(k),
        "turn_s": np.zeros((k, t_max)),
        "turn_ds": np.zeros((k, t_max)),
        "finger_goal": np.zeros((k, 3)),
        "finger_open": np.zeros((k, t_max)),
        "finger_close": np.zeros((k, t_max)),
        "torque_on": np.zeros((k, t_max)),
    }
    # HOLD: u = 1 so the reference stays at its "goal" = the start (delta 0).
    cfg = dmp.DMPConfig(3, n_basis=15)
    for node, d_idx in enumerate(DEF_OF_NODE):
        d = SKILL_DEFS[d_idx]
        n = steps[d_idx]
        s, _ = _window(n, d.pos_window)
        demo = np.asarray(d.delta)[None, :] * s[:, None]
        demo[:, 2] += d.bump * np.sin(np.pi * s) ** 2
        params = dmp.fit(cfg, jnp.asarray(demo, jnp.float32), DT)
        free = params._replace(start=jnp.zeros(3), goal=jnp.zeros(3))
        y = dmp.rollout(cfg, free, n, DT)
        unit = params._replace(weights=jnp.zeros_like(params.weights), start=jnp.zeros(3))
        unit = unit._replace(goal=jnp.ones(3))
        u = dmp.rollout(cfg, unit, n, DT)
        pad = t_max - n
        tab["n_steps"][node] = n
        tab["y_free"][node] = np.pad(np.asarray(y.pos), ((0, pad), (0, 0)), mode="edge")
        tab["v_free"][node, :n] = np.asarray(y.vel)
        tab["u_goal"][node] = np.pad(np.asarray(u.pos)[:, 0], (0, pad), mode="edge")
        tab["du_goal"][node, :n] = np.asarray(u.vel)[:, 0]
        tab["delta"][node] = d.delta
        tab["goal_at_knob"][node] = d.goal_at_knob
        tab["turn"][node] = d.turn
        ts, tds = _window(n, d.turn_window)
        tab["turn_s"][node] = np.pad(ts, (0, pad), mode="edge")
        tab["turn_ds"][node, :n] = tds
        if d.fingers is not None:
            tab["finger_goal"][node] = d.fingers
            tab["finger_close"][node] = np.pad(
                _window(n, d.finger_window)[0], (0, pad), mode="edge"
            )
        if d.open_window is not None:
            tab["finger_open"][node] = np.pad(_window(n, d.open_window)[0], (0, pad), mode="edge")
        if d.torque_window is not None:
            f = np.arange(n) / (n - 1)
            on = ((f >= d.torque_window[0]) & (f < d.torque_window[1])).astype(float)
            tab["torque_on"][node] = np.pad(on, (0, pad), mode="edge")
    return SkillTables(**tab)


# --- scene -----------------------------------------------------------------------------------


class CapScene(NamedTuple):
    """Static ids and constants of the cap scene."""

    spec: sim.SceneSpec
    hinge_qpos: int
    slide_qpos: int
    cap_body: int
    cap_site: int
    palm_site: int
    tip_sites: tuple
    knob_home: np.ndarray  # [3] knob centre at home (world)
    quat_home: np.ndarray  # [4] hand orientation at home


def load_cap_scene():
    """``(CapScene, mj_model)``."""
    spec, mj = sim.load_scene("cap")
    d = mujoco.MjData(mj)
    mujoco.mj_resetDataKeyframe(mj, d, spec.home_key)
    mujoco.mj_forward(mj, d)
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, d.site_xmat[spec.grasp_site])
    cap_site = mj.site("cap").id
    scene = CapScene(
        spec=spec,
        hinge_qpos=int(mj.joint("cap_hinge").qposadr[0]),
        slide_qpos=int(mj.joint("cap_slide").qposadr[0]),
        cap_body=int(mj.body("cap").id),
        cap_site=cap_site,
        palm_site=int(mj.site("palm_pad").id),
        tip_sites=tuple(int(mj.site(n).id) for n in ("f1_tip", "f2_tip", "f3_tip", "palm_pad")),
        knob_home=d.site_xpos[cap_site].copy(),
        quat_home=q,
    )
    return scene, mj


def sample_angles(key, n, bins=None):
    """Cap angles (rad) [n] and bin index [n]: the bins cycle, the angle is uniform in its bin."""
    bins = np.arange(n) % len(BINS) if bins is None else np.asarray(bins)
    u = np.asarray(jax.random.uniform(key, (n,)))
    lo = np.array([BINS[b][0] for b in bins])
    hi = np.array([BINS[b][1] for b in bins])
    return np.deg2rad(lo + u * (hi - lo)), bins


# --- the executor ----------------------------------------------------------------------------

KNOB_SHAPE = asm.ObjectShape("capsule", (0.025, 0.009))


class Frames(NamedTuple):
    palm_pos: jax.Array
    palm_quat: jax.Array
    tool_pos: jax.Array
    tool_quat: jax.Array
    cap_pos: jax.Array


def _frames(scene: CapScene, data) -> Frames:
    s = scene.spec
    return Frames(
        palm_pos=data.site_xpos[scene.palm_site],
        palm_quat=spatial.mat_to_quat(data.site_xmat[scene.palm_site]),
        tool_pos=data.site_xpos[s.grasp_site],
        tool_quat=spatial.mat_to_quat(data.site_xmat[s.grasp_site]),
        cap_pos=data.site_xpos[scene.cap_site],
    )


def _omega(q, q_prev):
    """World angular velocity from two quaternions DT apart (small rotation)."""
    dq = spatial.quat_mul(q, spatial.quat_conj(q_prev))
    dq = jnp.where(dq[0] < 0, -dq, dq)
    return 2.0 * dq[1:] / DT


N_FEATURES = 3 + 6 + 3 + 4 + 26


def features(scene: CapScene, model, data, prev: Frames, bottle_quat):
    """The 42 features (module docstring) at one instant."""
    s = scene.spec
    sens = sim.read_sensors(s, model, data)
    now = _frames(scene, data)
    fingers = data.qpos[np.asarray(s.finger_qpos)]
    zeros = jnp.zeros(3, data.qpos.dtype)

    def frame(pos, quat, p_prev, q_prev, rotating=True):
        w = _omega(quat, q_prev) if rotating else zeros
        return asm.Frame(pos, quat, (pos - p_prev) / DT, w)

    palm = frame(now.palm_pos, now.palm_quat, prev.palm_pos, prev.palm_quat)
    tool = frame(now.tool_pos, now.tool_quat, prev.tool_pos, prev.tool_quat)
    cap = asm.Frame(now.cap_pos, bottle_quat, (now.cap_pos - prev.cap_pos) / DT, zeros)
    points = data.site_xpos[np.asarray(scene.tip_sites)]
    virtual = asm.hand_object_features(palm, tool, cap, points, KNOB_SHAPE)
    x = jnp.concatenate([fingers, sens.contact_wrench, sens.finger_torque, virtual])
    return x, now


class RunOutput(NamedTuple):
    """Per-step records [B, T] of an execution."""

    node: jax.Array  # node executed at the step
    local: jax.Array  # its local step
    outcome: jax.Array  # graph outcome after the step
    x: jax.Array  # [B, T, S] features after the step
    cap_height: jax.Array
    cap_angle: jax.Array
    ee_pos: jax.Array
    det_failed: jax.Array
    diverged: jax.Array


def graph_decision(masks, stats, n_steps, det, graph, x, node, t, teacher, oracle_failed):
    """One evaluation of the manipulation graph after a control step (Sec. 5.5.3). Pure, jittable.

    The current skill's ASM runs the online detector of Table 5.1 on the sample (thesis rule
    c, n, m); the skill has converged when its duration has elapsed. ``asm.graph_step`` then
    continues, recovers (failure), switches to the most likely valid successor (convergence;
    Eq. 5.11 of the sample under each candidate's initial statistics) or stops.

    Args:
        masks: ``GraphMasks`` [K, K].
        stats: ASM statistics stacked [N_ASM, T, S].
        n_steps: [K + 1] steps of each node (node HOLD last).
        det: ``DetectorState`` of the current execution.
        graph: ``GraphState``.
        x: [S] features after the step.
        node: [] current node (HOLD once stopped); t: [] its local step.
        teacher: [K + 1] bool, per node: the teacher's ``oracle_failed`` replaces the detector
            (training; it only counts at convergence: the teacher judges the finished lift).
        oracle_failed: [] bool.

    Returns:
        ``(det, graph, decision, new_node, changed)``: new node = the successor on RECOVER and
        SWITCH, HOLD on HALT and DONE, else ``node``; ``changed`` whether the node changed.
    """
    c, n_rule, m_rule = THESIS_RULE
    asm_of = jnp.asarray(ASM_OF + (0,), jnp.int32)
    st = jax.tree.map(lambda a: a[asm_of[node]], stats)
    t_clip = jnp.minimum(t, stats.mean.shape[1] - 1)
    det = asm.detector_step(st, det, x, t_clip, c, n_rule, m_rule)
    running = node != HOLD
    converged = (t >= n_steps[node] - 1) & running
    failed = jnp.where(teacher[node], oracle_failed & converged, det.failed) & running
    nll0 = jax.vmap(lambda mu, sd: asm.negative_log_likelihood(st._replace(mean=mu, std=sd), x, 0))(
        stats.mean, stats.std
    )
    scores = nll0[asm_of[: len(SKILLS)]]
    graph, dec = asm.graph_step(masks, graph, failed, converged, scores)
    switch = running & ((dec.outcome == asm.graph.RECOVER) | (dec.outcome == asm.graph.SWITCH))
    stop = running & ((dec.outcome == asm.graph.HALT) | (dec.outcome == asm.graph.DONE))
    new_node = jnp.where(switch, dec.next_skill, jnp.where(stop, HOLD, node)).astype(jnp.int32)
    return det, graph, dec, new_node, switch | stop


def make_runner(scene: CapScene, tables: SkillTables, masks: asm.GraphMasks, n_total: int):
    """Jitted ``run(model, in_axes-free batch inputs...)`` of the whole graph execution."""
    spec = scene.spec
    tab = jax.tree.map(lambda a: jnp.asarray(a), tables._asdict())
    is_lift = jnp.asarray([n in ("lift", "lift_again") for n in SKILLS] + [False])
    knob_goal = jnp.asarray(scene.knob_home + np.array([0.0, 0.0, -GRASP_DEPTH]), jnp.float32)
    quat_home = jnp.asarray(scene.quat_home, jnp.float32)
    bottle_quat = jnp.asarray([1.0, 0.0, 0.0, 0.0], jnp.float32)
    gains = control.default_arm_gains()
    fgains = control.default_finger_gains()

    def reference(node, t, start, yaw0, f0):
        tt = jnp.minimum(t, tab["n_steps"][node] - 1)
        goal = jnp.where(tab["goal_at_knob"][node], knob_goal, start + tab["delta"][node])
        pos = start + tab["y_free"][node, tt] + (goal - start) * tab["u_goal"][node, tt]
        vel = tab["v_free"][node, tt] + (goal - start) * tab["du_goal"][node, tt]
        vel = jnp.where(t < tab["n_steps"][node], vel, 0.0)
        yaw = yaw0 + tab["turn"][node] * tab["turn_s"][node, tt]
        yaw_rate = jnp.where(
            t < tab["n_steps"][node], tab["turn"][node] * tab["turn_ds"][node, tt], 0
        )
        quat = spatial.quat_mul(spatial.yaw_quat(yaw), quat_home)
        omega = jnp.stack([0.0, 0.0, yaw_rate])
        s_open, s_close = tab["finger_open"][node, tt], tab["finger_close"][node, tt]
        fingers = (1.0 - s_close) * f0 * (1.0 - s_open) + s_close * tab["finger_goal"][node]
        torque = FINGER_TORQUE * tab["torque_on"][node, tt] * jnp.ones(3)
        return control.ArmReference(pos, vel, quat, omega), fingers, torque, yaw

    def one(model, state0, stats, teacher):
        data0 = state0.data
        q_post = data0.qpos[np.asarray(spec.arm_qpos)]
        f_home = data0.qpos[np.asarray(spec.finger_qpos)]
        arm0 = control.init_arm_control(spec, data0)
        stats0 = jax.tree.map(lambda a: a[0], stats)
        det0 = asm.init_detector(stats0)
        carry0 = dict(
            sim=state0,
            arm=arm0,
            f_int=jnp.zeros(3),
            graph=asm.init_graph_state(0),
            node=jnp.zeros((), jnp.int32),
            t=jnp.zeros((), jnp.int32),
            start=data0.site_xpos[spec.grasp_site],
            yaw0=jnp.zeros(()),
            f0=f_home,
            det=det0,
            prev=_frames(scene, data0),
        )

        def body(carry, _):
            node, t = carry["node"], carry["t"]
            ref, fingers, torque_des, _ = reference(
                node, t, carry["start"], carry["yaw0"], carry["f0"]
            )
            data = carry["sim"].data
            tau, arm = control.arm_position_torque(
                spec, model, data, ref, q_post, gains, carry["arm"], DT
            )
            sens_t = sim.read_sensors(spec, model, data).finger_torque
            f_int = jnp.where(torque_des > 0, carry["f_int"], 0.0)
            tf, ts, f_int = control.finger_torque(
                spec,
                model,
                data,
                fingers,
                jnp.zeros(3),
                torque_des,
                jnp.zeros(()),
                fgains,
                f_int,
                DT,
                sens_t,
            )
            ctrl = control.compose_ctrl(spec, data.ctrl, tau, tf, ts)
            new_sim = sim.step(spec, model, carry["sim"], ctrl, N_SUB)
            nd = new_sim.data
            x, frames = features(scene, model, nd, carry["prev"], bottle_quat)
            cap_h = nd.qpos[scene.slide_qpos]
            lift_failed = is_lift[node] & (cap_h < LIFTED)  # the teacher's label (training)
            det, graph, dec, new_node, changed = graph_decision(
                masks,
                stats,
                tab["n_steps"],
                carry["det"],
                carry["graph"],
                x,
                node,
                t,
                teacher,
                lift_failed,
            )
            running = node != HOLD
            _, _, _, yaw_end = reference(node, t, carry["start"], carry["yaw0"], carry["f0"])
            new = dict(
                sim=new_sim,
                arm=arm,
                f_int=f_int,
                graph=graph,
                node=new_node.astype(jnp.int32),
                t=jnp.where(changed, 0, t + 1).astype(jnp.int32),
                start=jnp.where(changed, nd.site_xpos[spec.grasp_site], carry["start"]),
                yaw0=jnp.where(changed, yaw_end, carry["yaw0"]),
                f0=jnp.where(changed, fingers, carry["f0"]),
                det=jax.tree.map(lambda a, b: jnp.where(changed, a, b), det0, det),
                prev=frames,
            )
            out = (
                node,
                t,
                jnp.where(running, dec.outcome, -1),
                x,
                cap_h,
                nd.qpos[scene.hinge_qpos],
                nd.site_xpos[spec.grasp_site],
                det.failed & running,
                new_sim.diverged,
            )
            return new, out

        _, out = jax.lax.scan(body, carry0, None, length=n_total)
        return RunOutput(*out)

    def run(model, in_axes, states, stats, teacher):
        """Batched execution; ``teacher`` [K + 1] bool: nodes judged by the teacher."""
        return jax.vmap(one, in_axes=(in_axes, 0, None, None))(model, states, stats, teacher)

    return run


def reset_states(scene: CapScene, mj_model, key, angles):
    """Randomised models (friction, mass of the cap) and states with the given cap angles."""
    spec = scene.spec
    model = sim.put_model(mj_model)
    batch = len(angles)
    keys = jax.random.split(key, batch)
    ranges = sim.Randomization(friction=(0.8, 1.2), mass=(0.8, 1.2))
    cap_geoms = np.asarray([mj_model.geom("cap_knob").id], np.int32)
    geoms = jnp.asarray(cap_geoms)

    def one(k):
        kf, km = jax.random.split(k)
        fr = model.geom_friction.at[geoms, 0].multiply(
            jax.random.uniform(kf, (1,), minval=ranges.friction[0], maxval=ranges.friction[1])
        )
        s = jax.random.uniform(km, (), minval=ranges.mass[0], maxval=ranges.mass[1])
        mass = model.body_mass.at[scene.cap_body].multiply(s)
        inertia = model.body_inertia.at[scene.cap_body].multiply(s)
        return fr, mass, inertia

    fr, mass, inertia = jax.vmap(one)(keys)
    batched = model.tree_replace({"geom_friction": fr, "body_mass": mass, "body_inertia": inertia})
    in_axes = sim.randomized_in_axes(model)

    # Initial states from native MuJoCo (mj_forward per trial, then put_data): the same data an
    # MJX forward would give, without compiling one (the first mjx.step recomputes everything
    # with the trial's randomised masses anyway).
    datas = []
    d = mujoco.MjData(mj_model)
    for angle in np.asarray(angles, float):
        mujoco.mj_resetDataKeyframe(mj_model, d, spec.home_key)
        d.qpos[scene.hinge_qpos] = angle
        mujoco.mj_forward(mj_model, d)
        datas.append(mjx.put_data(mj_model, d))
    data = jax.tree.map(lambda *a: jnp.stack(a), *datas)
    states = sim.SimState(data, jnp.zeros(batch, bool))
    return batched, in_axes, states


def dummy_stats(n_steps):
    z = jnp.zeros((N_ASM, n_steps, N_FEATURES))
    one = jnp.ones((N_ASM, n_steps, N_FEATURES))
    return asm.SensorStatistics(
        mean=z,
        std=one,
        m2=z,
        weight_sum=jnp.ones(N_ASM),
        count=jnp.ones(N_ASM, jnp.int32),
        shift=z,
        shifted_mean=z,
        min_std=jnp.ones((N_ASM, N_FEATURES)),
        rel_std_floor=jnp.zeros(N_ASM),
    )


# --- training, testing, analysis -------------------------------------------------------------

# Std floors per feature (the sensors' resolution): without them a signal that barely moved in
# the few training executions would flag any test deviation.
FLOORS = np.concatenate(
    [
        np.full(3, 0.02),  # finger angles, rad
        np.full(3, 0.5),  # contact force, N
        np.full(3, 0.05),  # contact torque, N m
        np.full(3, 0.02),  # knuckle torques, N m
        np.full(4, 0.003),  # fingertip / palm distances to the knob, m
        np.tile(np.concatenate([np.full(3, 0.003), np.full(4, 0.01)]), 2),  # relative poses
        np.tile(np.concatenate([np.full(3, 0.02), np.full(3, 0.1)]), 2),  # relative velocities
    ]
)
assert FLOORS.size == N_FEATURES


def feature_labels():
    return (
        [f"finger_{i}" for i in (1, 2, 3)]
        + [f"F_{a}" for a in "xyz"]
        + [f"T_{a}" for a in "xyz"]
        + [f"knuckle_{i}" for i in (1, 2, 3)]
        + list(asm.feature_names(4))
    )


def segments(out, b):
    """Executions of trial b: (node, first step, length, outcome at its end)."""
    node, local, outcome = out.node[b], out.local[b], out.outcome[b]
    segs, start = [], 0
    for i in range(1, len(node) + 1):
        if i == len(node) or local[i] == 0:
            if node[start] != HOLD:
                segs.append((int(node[start]), start, i - start, int(outcome[i - 1])))
            start = i
    return segs


def execution_success(out, b, node, start, length, tables):
    """Whether one execution succeeded (training labels, from the simulator's state)."""
    if length < tables.n_steps[node] or bool(out.diverged[b, start + length - 1]):
        return False
    end_h = float(out.cap_height[b, start + length - 1])
    name = SKILLS[node]
    if name in ("lift", "lift_again"):
        return end_h >= LIFTED
    if name == "remove":
        return end_h >= REMOVED
    return True


def fit_skill_statistics(outs, tables):
    """ASM statistics [N_ASM, T_max, S] from the successful training executions of ``outs``."""
    t_max = int(tables.n_steps.max())
    traces = [[] for _ in range(N_ASM)]
    labels = [[] for _ in range(N_ASM)]
    for out, b in ((o, b) for o in outs for b in range(o.node.shape[0])):
        for node, start, length, _ in segments(out, b):
            if length < tables.n_steps[node]:
                continue
            x = np.asarray(out.x[b, start : start + length])
            x = np.pad(x, ((0, t_max - length), (0, 0)), mode="edge")
            traces[ASM_OF[node]].append(x)
            labels[ASM_OF[node]].append(execution_success(out, b, node, start, length, tables))
    stats, counts = [], []
    for k in range(N_ASM):
        ok = np.asarray(labels[k], bool)
        if not ok.any():
            raise RuntimeError(f"no successful training execution of ASM {k} ({SKILLS[k]})")
        tr = np.stack(traces[k])
        costs = np.where(ok, 0.0, 1.0)  # successes get weight 1, failures 0 (phi_c = 0.5)
        stats.append(asm.fit_statistics(tr, costs, 0.5, min_std=FLOORS))
        counts.append((int(ok.sum()), int((~ok).sum())))
    return jax.tree.map(lambda *a: jnp.stack(a), *stats), counts


def analyse(out, angles, bins, tables, graph, stats=None):
    """Branch decisions, per-trial outcome, edges taken (checked against the graph).

    With ``stats``, a halt lists the features out of the band at the halting step."""
    labels = feature_labels()
    z_c = float(asm.critical_value(THESIS_RULE[0]))
    valid_edges = set(graph.edges)
    valid_rec = set(graph.recovery_edges)
    release = np.deg2rad(RELEASE_TRUTH_DEG)
    trials, decisions, edges = [], [], {}
    invalid = 0
    for b in range(out.node.shape[0]):
        segs = segments(out, b)
        path = [SKILLS[s[0]] for s in segs]
        for (n0, *_), (n1, *_) in zip(segs, segs[1:]):
            e = (SKILLS[n0], SKILLS[n1])
            edges[e] = edges.get(e, 0) + 1
            if e not in valid_edges and e not in valid_rec:
                invalid += 1
        for node, start, length, outcome in segs:
            if SKILLS[node] not in ("lift", "lift_again"):
                continue
            angle0 = float(out.cap_angle[b, start])
            free = angle0 >= release
            recovered = outcome in (asm.graph.RECOVER, asm.graph.HALT)
            decisions.append(
                dict(
                    trial=b,
                    skill=SKILLS[node],
                    cap_angle_deg=np.rad2deg(angle0),
                    truth="free" if free else "held",
                    decision="recover_or_halt" if recovered else "continue_to_remove",
                    step=length,
                    correct=bool(free != recovered),
                    ambiguous=bool(abs(np.rad2deg(angle0) - RELEASE_TRUTH_DEG) < 8.0),
                    signals_out=(
                        halt_signals(out, b, (node, start, length, 0), stats, labels, z_c)
                        if recovered and stats is not None
                        else None
                    ),
                )
            )
        last = segs[-1]
        final = int(out.outcome[b][last[1] + last[2] - 1])
        h = float(out.cap_height[b, -1])
        removed = h >= REMOVED
        if BIN_NAMES[bins[b]] == "stuck":
            ok = final == asm.graph.HALT and SKILLS[last[0]] == "lift_again" and h < LIFTED
        else:
            ok = final == asm.graph.DONE and removed
        trials.append(
            dict(
                bin=BIN_NAMES[bins[b]],
                angle_deg=float(np.rad2deg(angles[b])),
                path=path,
                final=asm.graph.OUTCOMES[final] if final >= 0 else "running",
                final_cap_height=h,
                success=bool(ok and not out.diverged[b].any()),
                diverged=bool(out.diverged[b].any()),
                recoveries=sum(p == "regrasp" for p in path),
                halted_in=SKILLS[last[0]] if final == asm.graph.HALT else None,
                halt_step=last[2] - 1 if final == asm.graph.HALT else None,
                halt_signals=halt_signals(out, b, last, stats, labels, z_c)
                if final == asm.graph.HALT and stats is not None
                else None,
            )
        )
    return trials, decisions, edges, invalid


def halt_signals(out, b, seg, stats, labels, z_c):
    """Names of the features out of the band at the last step of execution ``seg``."""
    node, start, length, _ = seg
    t = min(length - 1, stats.mean.shape[1] - 1)
    mu = np.asarray(stats.mean[ASM_OF[node], t])
    sd = np.asarray(stats.std[ASM_OF[node], t])
    z = np.abs(out.x[b, start + length - 1] - mu) / sd
    return [labels[j] for j in np.nonzero(z > z_c)[0]]


RELEASE_TRUTH_DEG = 243.0  # cap angle from which it comes off (see BINS)


def n_total_steps(tables):
    """Control steps of the longest path (grasp, twist, lift, regrasp, twist, lift, remove)."""
    n = tables.n_steps
    return int(n[0] + 2 * n[1] + 2 * n[2] + n[4] + n[3] + 10)


def main(argv=None):
    args = parse_args("manipulation_graph", __doc__.splitlines()[0], argv)
    n_train, n_test = (24, 24) if args.quick else (60, 90)
    key = jax.random.PRNGKey(args.seed)
    k_train, k_test, k_a1, k_a2, k_train2, k_a3 = jax.random.split(key, 6)
    scene, mj = load_cap_scene()
    tables = skill_tables()
    graph = build_graph()
    masks = graph.masks()
    n_total = n_total_steps(tables)
    run = make_runner(scene, tables, masks, n_total)
    batch = max(n_train, n_test)

    def states_for(k_model, k_angle, n):
        angles, bins = sample_angles(k_angle, n)
        pad = batch - n  # one compiled batch size for training and test
        angles_p = np.concatenate([angles, angles[:pad]]) if pad else angles
        model, in_axes, states = reset_states(scene, mj, k_model, angles_p)
        return model, in_axes, states, angles, bins

    model, in_axes, states, a_train, b_train = states_for(k_train, k_a1, n_train)
    stats0 = dummy_stats(int(tables.n_steps.max()))
    log(f"compiling the graph executor ({n_total} steps of {DT * 1e3:.0f} ms, batch {batch})")
    t0 = time.perf_counter()
    teacher_all = jnp.ones(len(SKILLS) + 1, bool)
    compiled = (
        jax.jit(lambda m, s, st, o: run(m, in_axes, s, st, o))
        .lower(model, states, stats0, teacher_all)
        .compile({"xla_backend_optimization_level": 0})
    )
    t_compile = time.perf_counter() - t0

    def execute(model, states, stats, teacher, n):
        out = jax.device_get(compiled(model, states, stats, teacher))
        return jax.tree.map(lambda a: np.asarray(a)[:n], out)

    # Training, incrementally as in Sec. 5.5.3: (1) the teacher judges every lift test (from
    # the simulator's cap height) and the skills' statistics are fit; (2) new trials run with the
    # lift test's detector so that the recovery is taught from the states in which the detector
    # actually hands over (early in the lift, the cap still gripped), the teacher watching the
    # other skills; the statistics are refit on the executions of both rounds.
    log(f"compiled in {t_compile:.0f} s; training round 1 (the teacher judges the lift test)")
    t0 = time.perf_counter()
    out_train = execute(model, states, stats0, teacher_all, n_train)
    stats1, _ = fit_skill_statistics([out_train], tables)
    log("training round 2 (the lift test's detector, the teacher elsewhere)")
    model, _, states, a_train2, b_train2 = states_for(k_train2, k_a3, n_train)
    teacher_lift = jnp.asarray([n not in ("lift", "lift_again") for n in SKILLS] + [True])
    out_train2 = execute(model, states, stats1, teacher_lift, n_train)
    stats, counts = fit_skill_statistics([out_train, out_train2], tables)
    t_train = time.perf_counter() - t0
    for k in range(N_ASM):
        log(f"  ASM {SKILLS[k]}: {counts[k][0]} successful, {counts[k][1]} failed executions")
    train_trials, _, _, _ = analyse(out_train, a_train, b_train, tables, graph)
    train_trials2, _, _, _ = analyse(out_train2, a_train2, b_train2, tables, graph)

    log(f"test run: {n_test} trials with the online detector and the manipulation graph")
    model, in_axes2, states, a_test, b_test = states_for(k_test, k_a2, n_test)
    t0 = time.perf_counter()
    out = execute(model, states, stats, jnp.zeros(len(SKILLS) + 1, bool), n_test)
    t_test = time.perf_counter() - t0
    trials, decisions, edges, invalid = analyse(out, a_test, b_test, tables, graph, stats)

    correct = sum(d["correct"] for d in decisions)
    held = [d for d in decisions if d["truth"] == "held" and d["decision"] == "recover_or_halt"]
    counts_out = {}
    for d in held:
        for name in d["signals_out"] or ():
            counts_out[name] = counts_out.get(name, 0) + 1
    turned = [
        np.rad2deg(out.cap_angle[b, st + n - 1] - out.cap_angle[b, st])
        for b in range(n_test)
        for node, st, n, _ in segments(out, b)
        if SKILLS[node] in ("twist", "twist_again") and n == tables.n_steps[node]
    ]
    confusion = {
        f"{t}->{d}": sum(x["truth"] == t and x["decision"] == d for x in decisions)
        for t in ("free", "held")
        for d in ("continue_to_remove", "recover_or_halt")
    }
    false_alarms = {}
    for t in trials:
        if t["halted_in"] and t["halted_in"] != "lift_again":
            false_alarms[t["halted_in"]] = false_alarms.get(t["halted_in"], 0) + 1
    success = [t["success"] for t in trials]
    per_bin = {
        name: float(np.mean([t["success"] for t in trials if t["bin"] == name]))
        for name in BIN_NAMES
    }
    log(
        f"success {np.mean(success):.2f} ({per_bin}), branch accuracy {correct}/{len(decisions)}, "
        f"invalid edges {invalid}, confusion {confusion}, halts elsewhere {false_alarms}"
    )
    metrics = {
        "success_rate": float(np.mean(success)),
        "branch_accuracy": float(correct / len(decisions)) if decisions else float("nan"),
        "n_trials": n_test,
        "n_branch_decisions": len(decisions),
        "n_correct_branch_decisions": int(correct),
        "branch_confusion": confusion,
        "ambiguous_branch_decisions": int(sum(d["ambiguous"] for d in decisions)),
        # s from the lift test's onset to the predicted failure, held caps
        # features out of the band at the predicted failure, over the held-cap lift tests
        "lift_test_signals_out": dict(sorted(counts_out.items(), key=lambda kv: -kv[1])),
        "lift_test_detection_time_s": {
            f: float(g([d["step"] * DT for d in held])) if held else None
            for f, g in (("mean", np.mean), ("max", np.max))
        },
        "success_rate_per_bin": per_bin,
        "recoveries_used": int(sum(t["recoveries"] for t in trials)),
        "halts": int(sum(t["final"] == "halt" for t in trials)),
        "halts_outside_lift_test": false_alarms,
        "invalid_edges_taken": int(invalid),
        "edges_taken": {f"{a}->{b}": n for (a, b), n in sorted(edges.items())},
        "diverged_trials": int(sum(t["diverged"] for t in trials)),
        "n_train": 2 * n_train,
        "train_success_rate_round1": float(np.mean([t["success"] for t in train_trials])),
        "train_success_rate_round2": float(np.mean([t["success"] for t in train_trials2])),
        "asm_training_executions": {SKILLS[k]: counts[k] for k in range(N_ASM)},
        "detector_rule_c_n_m": list(THESIS_RULE),
        "n_features": N_FEATURES,
        "twist_deg": TWIST_DEG,
        "cap_turn_per_twist_deg": {
            "mean": float(np.mean(turned)),
            "min": float(np.min(turned)),
            "max": float(np.max(turned)),
        },
        "release_truth_deg": RELEASE_TRUTH_DEG,
        "control_dt": DT,
        "compile_s": t_compile,
        "train_run_s": t_train,
        "test_run_s": t_test,
        "trials": trials,
        "decisions": decisions,
    }
    figures(args, out, trials, decisions, edges, stats, tables, graph)
    write_metrics(args.dir, metrics)


def figures(args, out, trials, decisions, edges, stats, tables, graph):
    plt = pyplot()
    # 1. the graph with the edges the test trials took
    pos = {
        "grasp": (0, 1),
        "twist": (1, 1),
        "lift": (2, 1),
        "remove": (3.5, 0.5),
        "regrasp": (2, 0),
        "twist_again": (1, 0),
        "lift_again": (2.7, -0.6),
    }
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(15, 5.5), gridspec_kw={"width_ratios": [1, 1.4]})
    for es, color in ((graph.edges, "k"), (graph.recovery_edges, "r")):
        for a, b in es:
            n = edges.get((a, b), 0)
            ax.annotate(
                "",
                xy=pos[b],
                xytext=pos[a],
                arrowprops=dict(
                    arrowstyle="-|>", color=color, lw=0.8 + 0.4 * n, alpha=0.35 if n == 0 else 1
                ),
            )
            mx, my = (pos[a][0] + pos[b][0]) / 2, (pos[a][1] + pos[b][1]) / 2
            ax.text(mx + 0.1, my + 0.06, str(n), color=color, fontsize=9, ha="center")
    halts = {}
    for t in trials:
        if t["halted_in"]:
            halts[t["halted_in"]] = halts.get(t["halted_in"], 0) + 1
    for name, (x, y) in pos.items():
        label = name + (f"\nhalt: {halts[name]}" if name in halts else "")
        ax.text(
            x,
            y,
            label,
            ha="center",
            va="center",
            fontsize=9,
            bbox=dict(boxstyle="round", fc="lightyellow", ec="k"),
        )
    ax.set(xlim=(-0.5, 4.2), ylim=(-1.0, 1.5), title="manipulation graph: edges taken (test)")
    ax.axis("off")
    # 2. per-trial timeline
    colors = plt.cm.tab10(np.arange(len(SKILLS)))
    for b in range(out.node.shape[0]):
        for node, start, length, outcome in segments(out, b):
            ax2.barh(b, length * DT, left=start * DT, color=colors[node], height=0.8)
            end = (start + length) * DT
            if outcome == asm.graph.RECOVER:
                ax2.plot(end, b, "rx", ms=6)
            elif outcome == asm.graph.HALT:
                ax2.plot(end, b, "ks", ms=5)
            elif outcome == asm.graph.DONE:
                ax2.plot(end, b, "g*", ms=7)
        short = {"first_twist": "1 twist", "second_twist": "2 twists", "stuck": "stuck"}
        ax2.text(-0.05, b, short[trials[b]["bin"]], ha="right", va="center", fontsize=6)
    for k, name in enumerate(SKILLS):
        ax2.barh(-10, 0, color=colors[k], label=name)
    ax2.plot([], [], "rx", label="failure -> recover")
    ax2.plot([], [], "ks", label="halt")
    ax2.plot([], [], "g*", label="done")
    ax2.set_yticks([])
    ax2.set(
        xlim=(-0.6, None),
        ylim=(-1, out.node.shape[0]),
        xlabel="t [s]",
        ylabel="test trial",
        title="skills executed and graph outcomes",
    )
    ax2.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.suptitle("Sec. 5.5.3: unscrewing a cap, sequenced by the manipulation graph")
    save_figure(fig, args.dir, "manipulation_graph.png")

    # 3. sensor signals at the branch point (the lift test)
    labels = feature_labels()
    show = [labels.index("F_z"), labels.index("tool_pos_z"), labels.index("knuckle_1")]
    lift = SKILLS.index("lift")
    fig, axes = plt.subplots(1, len(show), figsize=(15, 4))
    t_axis = np.arange(int(tables.n_steps[lift])) * DT
    zc = float(asm.critical_value(THESIS_RULE[0]))
    for ax, j in zip(axes, show):
        mu = np.asarray(stats.mean[ASM_OF[lift], : len(t_axis), j])
        sd = np.asarray(stats.std[ASM_OF[lift], : len(t_axis), j])
        ax.fill_between(
            t_axis,
            mu - zc * sd,
            mu + zc * sd,
            color="gray",
            alpha=0.3,
            label="train mean +- z_c sigma",
        )
        ax.plot(t_axis, mu, "k-", lw=1)
        for d in decisions:
            b = d["trial"]
            segs = [s for s in segments(out, b) if SKILLS[s[0]] == d["skill"]]
            _, start, length, _ = segs[0]
            y = out.x[b, start : start + length, j]
            ax.plot(
                t_axis[:length],
                y,
                color="tab:green" if d["truth"] == "free" else "tab:red",
                lw=0.7,
                alpha=0.8,
            )
            if d["decision"] == "recover_or_halt":
                ax.plot(t_axis[length - 1], y[-1], "kx", ms=4)
        ax.set(title=labels[j], xlabel="t in lift test [s]")
    axes[0].plot([], [], color="tab:green", label="cap free")
    axes[0].plot([], [], color="tab:red", label="cap held")
    axes[0].plot([], [], "kx", label="failure predicted")
    axes[0].legend(fontsize=7)
    fig.suptitle("signals at the branch point (lift test), test trials")
    save_figure(fig, args.dir, "branch_signals.png")


if __name__ == "__main__":
    main()
