"""Unscrewing a cap that may or may not come off, sequenced by a manipulation graph (Sec. 5.5.3).

Scene ``models/cap_scene.xml``: a bottle on the table, held by the "other hand" (two stiff
horizontal position servos, 20000 N/m, armature 5 kg), its cap on a hinge (about the bottle axis)
and a slide (along it). A pin on the cap sits under a thread ridge covering 240 degrees of
the neck; the cap lifts only once it has been turned past the ridge's end. The cap's initial
angle is drawn per trial (hidden from the robot) from three bins (``CapConfig.bins``): released
by the first twist, needing a second twist, or stuck (more rotation than two twists give). The
branch can therefore only be decided by sensing. The cap comes off from about 243 deg
(``CapConfig.release_deg``, measured in ``tests/sim/tasks/test_cap.py``: held at 242, free at
244; the pin slides off the ridge's rounded end), so the rotation needed is 14-44 deg (first
twist), 94-124 (second twist) or 174-204 (stuck: more than the two twists of 80 deg, which
achieve about 70 deg each).

Skills (ASMs), each a Cartesian DMP of the grasp site, a hand rotation about the bottle axis
(minimum-jerk profile; the hand points down, so the wrist turns the cap) and finger targets
(``skill_defs``). The rollout of an ATS DMP is affine in g - x0, so each is precomputed once as a
zero-goal rollout plus the unit-goal response and generalised exactly to the current start and
goal (``skill_tables``, ``reference``):

    grasp         descend 5 cm onto the knob and close the fingers (goal in the bottle frame)
    twist         turn the cap by ``twist_deg`` about the bottle axis
    lift          pull the cap up 3 cm: the lift test of the branch
    remove        lift it 9 cm further, off the neck (task done)
    regrasp       recovery: open, move up, turn the open hand back, come down and close again
    twist_again   as twist (same ASM statistics)
    lift_again    as lift, with its own ASM statistics (a failure test, see below)

Manipulation graph (``build_graph``, an ``asm.ManipulationGraph``): grasp -> twist -> lift; lift
has two nominal successors, remove (the cap came off) and regrasp (it did not: open, turn back,
grasp again) -> twist_again -> lift_again -> remove; lift_again has no recovery edge, so a
predicted failure there halts (the cap is stuck). No node has a recovery edge. The graph is
evaluated at every control step with the three outcomes of Sec. 5.5.3 (``graph_decision``):
continue; failure predicted (the online detector of Table 5.1 on the current skill's statistics,
c = 1e-8, n = 3, m = 5) -> halt (no recovery edge); converged (the skill's duration elapsed) ->
the most likely valid successor, Eq. (5.11): the naive-Bayes NLL of the current sample under
each successor's initial statistics. At every step the Eq. (5.11) scores of all nominal
successors are computed and compared (``GraphStep.choice``, ``CapPlan.choice``: Sec. 5.5.4,
"the likelihood of the current state has been assessed at all time steps and compared with all
potential successor ASMs"); the switch itself waits for convergence (Sec. 5.5.3: no switching
mid-movement). Two decision types therefore decide the branch (``DECISION_TYPES``): at the
first lift test the Eq. (5.11) choice between remove and regrasp, as in Fig. 5.21 (top row: the
cap did not come off, the hand re-opens; bottom row: it came off and is removed); at the second
the failure prediction (a held cap is a failure of lift_again, whose statistics are fit on the
executions that lifted it). The first lift test's statistics are fit on all its complete
executions (both outcomes are nominal there), so its own detector does not flag a held cap.
After a halt or the end of the task the executor holds the last reference (pseudo-node
``HOLD``).

Control (``rollout``): every 4 ms (2 physics steps of 2 ms) one ``jaxasm.sim.controller_step``:
the Cartesian arm law of Eq. (5.6)-(5.7) towards the skill's reference (posture: the home
joint angles) and the finger law of Eq. (5.10) with ``release`` (the knuckle-torque integral is
dropped wherever the set point is <= 0). The proximal finger targets ``finger_close`` lie about
0.2 rad past contact with the knob (f1 and f2 touch it near 0.25 rad, the thumb f3 near 0.07),
about 7 N per finger; outside the twists the knuckle set point is 0 (with a fixed non-zero set
point the PI wound up, since the contact is on the proximal links whose torque the distal
knuckle sensor does not see, and the fingers wrapped round the knob).

Force control during the twists (``force_reference``, Fig. 5.11 and Sec. 5.5.4: "the forces and
torques experienced at the wrists are being controlled, so are the finger torques ... The
desired control input has been acquired from past experiences"): the twist's ``force_window``
(from 0.1 s into the twist: modelling choice, the first steps carry the impulse of the grasp's
closing fingers, 15-37 N along the hand's x, which the loop made worse when it tracked it)
switches on the wrist force PI of Eq. (5.8) (summed with the position law as Eq. 5.9) towards
the twist ASM's mean contact wrench at the current step (hand frame, rotated into the world) and
sets the knuckle-torque set points of Eq. (5.10) to its mean knuckle torques (about 0.005-0.015
N m: the PI holds what the fingers felt in past twists). ``CapParams.force_gain`` scales the
loops (0 in training round 1, before any expectation exists). Outside the twists the wrench set
point is the measurement and the loop's gain 0; its integral restarts with every execution.

Perturbation test (Fig. 5.22: the bottle is moved while the robot unscrews the cap): with
``CapParams.perturb`` on, the servos' targets move the bottle horizontally by
``CapModel.perturbation`` (length uniform in ``perturb_range``, 1.5-3 cm, direction uniform,
drawn by ``randomize``) over the middle of the first twist (``perturb_window``: 20-60 % of it,
0.4 s, minimum jerk), and it stays there. The robot tracks the bottle (Sec. 5.5.4: the goal pose
follows the object pose estimate; here the bottle's measured displacement and velocity every
control step): every skill's reference lives in the tracked bottle's frame (``reference``'s
``shift``). Modelling choices of this test, all for Fig. 5.22: the servos (20000 N/m, armature
5 kg: a held bottle, the pin-ridge contact as stiff as with the fixed bottle, tested), the
displacement range and timing (the thesis gives no numbers: "significant perturbations"), and
perfect tracking at 250 Hz (the thesis tracks at 30 Hz).

Simplifications, said plainly: the bottle is moved by servos, not by a second arm; the cap
slides along a guide after release instead of becoming a free body; the wrist turns the cap
once per twist and the recovery re-grasps it (an unscrewing ratchet); the skill demonstrations
are synthetic (minimum-jerk) rather than kinesthetic; "convergence" is the end of the skill's
duration; the expected sensor values are read from the statistics' mean at the current step, not
from sensor DMPs, and force control acts only during the twists.

The features (``features``) are a Tab. 5.19 subset (42 values): 3 proximal finger angles, the
wrist contact wrench (hand frame, 6), 3 knuckle torques, distances from the three fingertips and
the palm pad to the knob (4), palm and tool pose relative to the tracked cap (14) and their
relative velocities (12). The cap is tracked by position only: the knob is rotationally
symmetric, so its turn angle is not observable. Its frame is oriented like the hand at home
(modelling choice: any frame about the bottle axis is as good; with the bottle's own orientation
the hand pointing down sat at a half turn, where the relative quaternion's sign convention w
>= 0 flips it for a slight tilt, a 2.0 jump in a feature with a 0.01 floor: the detector flagged
perturbed twists on it). No audio features (the simulator has no sound). The branch is easy to
sense: a held cap pulls about 15-20 N on the wrist during the lift test, a free one under 1 N.

Training (``fit_statistics``): each ASM's statistics are fit on its successful executions
(``asm.fit_statistics``, std floored at the sensors' resolution, ``FLOORS``: without the floors
a signal that barely moved in the few training executions would flag any test deviation). While
the statistics are being learned a teacher (``CapParams.teacher``) replaces the detector of
chosen nodes: it says whether a lift test failed from the simulator's cap height at the lift's
end, and at the branch point it names the successor from the same label (Sec. 5.5.3: recovery
behaviours are taught after the failure was observed).

Protocol (``jaxasm.sim.tasks``):

* ``load(config) -> (mj_model, CapModel)``: static ids, the ``mjx.Model``, the skill tables and
  the graph's masks;
* ``reset(config, model, key)``: the home keyframe with the cap angle drawn from ``key`` (a bin
  at random, uniform in it; ``reset_at`` takes the angle, ``initial_states`` does the same on
  the host for a batch, without an MJX forward to compile); ``randomize`` scales the knob's
  sliding friction and the cap's mass and inertia per environment (``friction_range``,
  ``mass_range``: 0.8-1.2) and draws the bottle's perturbation (used when ``CapParams.perturb``
  is on);
* ``rollout(config, model, state, CapParams) -> Trace``: the whole graph execution (``horizon``
  steps: the longest path plus a margin); ``plan`` = ``CapPlan`` (node, local step, graph
  outcome, detector flag, Eq. 5.11 scores, the per-step successor choice), ``world`` =
  ``CapWorld`` (cap height and angle, the bottle's displacement),
  ``sensors`` = ``CapSensors`` (the 42 features, the grasp site position);
* ``cost``: 0 at every step, plus a terminal cost of 1 when the trial did not end as it should
  (``CapOutcome.correct``); a rollout is valid when it did not diverge and every Eq. (5.11)
  score it decided with was finite (NaN statistics cannot decide anything);
* ``outcome -> CapOutcome``: ``success`` (the cap removed by a completed graph, no invalid edge,
  not diverged), ``correct`` (the experiment's criterion: removed when releasable within two
  twists, a halt at the second lift test with the cap on when stuck) and the figures of
  ``experiments/manipulation_graph.py``;
* ``demonstration``: the synthetic demonstrations of the skills, and as the initial policy the
  placeholder statistics with the teacher judging every node, force control off (training
  round 1).

Host-side analysis of executed batches (NumPy): ``executions``, ``execution_success``,
``fit_statistics``, ``choice_record``, ``analyse``.
"""

from __future__ import annotations

import dataclasses
import sys
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from jaxasm import asm, dmp
from jaxasm.geometry import mat_to_quat, min_jerk
from jaxasm.sim import _mjx, spatial
from jaxasm.sim.control import ArmReference
from jaxasm.sim.controller import (
    Command,
    ControllerConfig,
    FingerReference,
    controller_step,
    default_gains,
    init_controller,
)
from jaxasm.sim.env import SimState, home_mj_data, put_model, randomized_in_axes
from jaxasm.sim.scene import SceneSpec, load_scene
from jaxasm.sim.sensors import read_sensors
from jaxasm.sim.tasks.base import Demonstration, Trace, register

SKILLS = ("grasp", "twist", "lift", "remove", "regrasp", "twist_again", "lift_again")
LIFT_TESTS = ("lift", "lift_again")
# node -> ASM: twist_again shares the twist's statistics; the two lift tests have their own (the
# first is a branch point whose executions end either way, the second a failure test fit on the
# executions that lifted the cap).
ASM_OF = (0, 1, 2, 3, 4, 1, 5)
DEF_OF_NODE = (0, 1, 2, 3, 4, 1, 2)  # node -> skill definition (``skill_defs``)
N_ASM = 6
ASM_NAMES = ("grasp", "twist", "lift", "remove", "regrasp", "lift_again")
HOLD = len(SKILLS)  # pseudo-node after halt / done: hold the last reference
# The branch point: lift's two nominal successors, for a free and for a held cap.
BRANCH_NODE = SKILLS.index("lift")
IF_FREE, IF_HELD = SKILLS.index("remove"), SKILLS.index("regrasp")
# Decision types of ``analyse``: how each lift test's branch is decided.
DECISION_TYPES = {"lift": "successor_choice_eq5_11", "lift_again": "failure_prediction"}
KNOB_SHAPE = asm.ObjectShape("capsule", (0.025, 0.009))
N_FEATURES = 3 + 6 + 3 + 4 + 26
# Std floors per feature (the sensors' resolution).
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


def _check_range(name, r, positive=False):
    if len(r) != 2 or not r[0] <= r[1] or (positive and r[0] <= 0):
        raise ValueError(f"{name} must be (low, high) with low <= high, got {r!r}")


@dataclasses.dataclass(frozen=True)
class CapConfig:
    """Static settings of the cap task (hashable).

    Attributes:
        n_substeps: physics steps (2 ms) per control step (the control period is 4 ms).
        twist_deg: hand turn of one twist (deg).
        approach: home height of the grasp site above the knob centre (m); grasp descends it.
        grasp_depth: grasp site this far below the knob centre at the grasp's goal (m).
        finger_close: proximal targets of f1, f2, f3 when closed (rad, module docstring).
        finger_torque: knuckle-torque set point while holding (N m; 0: the PI is off).
        lift_height, remove_height: lift test and removal heights of the hand (m).
        regrasp_bump: height of the regrasp's up-and-down path (m).
        durations: (grasp, twist, lift, remove, regrasp) durations (s).
        n_basis: DMP basis functions per skill.
        bins: initial cap angle bins (deg), (low, high) each.
        bin_names: their names.
        stuck_bin: index of the bin whose cap two twists cannot release.
        release_deg: cap angle from which it comes off (deg; the truth of a branch decision).
        rule: (c, n, m) of the failure detector (Table 5.1; the thesis rule of Sec. 5.2).
        lifted: cap height at which it has come off the thread (m).
        removed: cap height that counts as removed (m).
        friction_range: factor on the knob's sliding friction (``randomize``).
        mass_range: factor on the cap's mass and inertia (``randomize``).
        perturb_range: length of the bottle's horizontal displacement in the perturbation test
            (m, uniform; direction uniform; ``randomize``).
        perturb_window: when the bottle moves, as fractions of the first twist (min jerk).
        n_steps: rollout horizon in control steps; None: ``horizon`` (the longest path).
        margin_steps: steps after the longest path (None horizon only).
    """

    n_substeps: int = 2
    twist_deg: float = 80.0
    approach: float = 0.05
    grasp_depth: float = 0.0
    finger_close: tuple[float, float, float] = (0.45, 0.45, 0.28)
    finger_torque: float = 0.0
    lift_height: float = 0.03
    remove_height: float = 0.09
    regrasp_bump: float = 0.07
    durations: tuple[float, ...] = (0.8, 1.0, 0.6, 0.5, 1.5)
    n_basis: int = 15
    bins: tuple[tuple[float, float], ...] = ((199.0, 229.0), (119.0, 149.0), (39.0, 69.0))
    bin_names: tuple[str, ...] = ("first_twist", "second_twist", "stuck")
    stuck_bin: int = 2
    release_deg: float = 243.0
    rule: tuple[float, int, int] = (1e-8, 3, 5)
    lifted: float = 0.01
    removed: float = 0.08
    friction_range: tuple[float, float] = (0.8, 1.2)
    mass_range: tuple[float, float] = (0.8, 1.2)
    perturb_range: tuple[float, float] = (0.015, 0.03)
    perturb_window: tuple[float, float] = (0.2, 0.6)
    n_steps: int | None = None
    margin_steps: int = 10

    def __post_init__(self):
        for name in ("n_substeps", "n_basis"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be a positive int, got {v!r}")
        if self.n_steps is not None and (not isinstance(self.n_steps, int) or self.n_steps < 1):
            raise ValueError(f"n_steps must be None or a positive int, got {self.n_steps!r}")
        if len(self.durations) != 5 or min(self.durations) <= 0:
            raise ValueError(f"durations must be 5 positive times (s), got {self.durations!r}")
        if len(self.finger_close) != 3:
            raise ValueError(f"finger_close must have 3 targets, got {self.finger_close!r}")
        if not self.bins or len(self.bin_names) != len(self.bins):
            raise ValueError("bins and bin_names must be non-empty and of equal length")
        for b in self.bins:
            _check_range("each bin", b)
        if not 0 <= self.stuck_bin < len(self.bins):
            raise ValueError(f"stuck_bin must index bins, got {self.stuck_bin!r}")
        c, n, m = self.rule
        if not 0.0 < c < 1.0 or n < 1 or m < 0:
            raise ValueError(f"rule must be (0 < c < 1, n >= 1, m >= 0), got {self.rule!r}")
        _check_range("friction_range", self.friction_range, positive=True)
        _check_range("mass_range", self.mass_range, positive=True)
        _check_range("perturb_range", self.perturb_range)
        _check_range("perturb_window", self.perturb_window)

    def controller(self) -> ControllerConfig:
        """The control step: Cartesian arm plus the wrist force PI (Eq. 5.6-5.9), knuckle-torque
        PI with release (Eq. 5.10); the force loop's gain is traced (``CapParams.force_gain``
        times the skill's ``force_on``), 0 outside the twist."""
        return ControllerConfig(
            arm="cartesian", force=True, release=True, n_substeps=self.n_substeps
        )


def default_config() -> CapConfig:
    """The experiment's settings (``experiments/manipulation_graph.py``, full and quick)."""
    return CapConfig()


def quick_config(n_steps: int = 40) -> CapConfig:
    """A short horizon for tests: the first ``n_steps`` control steps (part of the grasp)."""
    return dataclasses.replace(default_config(), n_steps=n_steps)


@dataclasses.dataclass(frozen=True)
class SkillDef:
    """One skill: duration, DMP demo displacement, goal mode, hand turn and finger schedule.

    Windows are fractions of the duration (minimum-jerk 0 -> 1 over them).

    Attributes:
        name: skill name.
        duration: s.
        delta: demo displacement of the grasp site (m, start frame).
        bump: up-and-down height of the demo path (m; regrasp).
        goal_at_knob: goal in the bottle frame (the knob) instead of start + delta.
        turn: hand rotation about world z (rad), over ``turn_window``.
        fingers: proximal targets at the end (None: keep), reached over ``finger_window``.
        open_window: where the fingers open first (regrasp).
        torque_window: where the knuckle set point is on.
        pos_window: where the demo moves.
        force_window: where the wrist force loop (Eq. 5.8) and the knuckle-torque loop track
            the ASM's expected wrench and knuckle torques (Fig. 5.11; None: nowhere).
    """

    name: str
    duration: float
    delta: tuple = (0.0, 0.0, 0.0)
    bump: float = 0.0
    goal_at_knob: bool = False
    turn: float = 0.0
    turn_window: tuple = (0.0, 1.0)
    fingers: tuple | None = None
    finger_window: tuple = (0.0, 1.0)
    open_window: tuple | None = None
    torque_window: tuple | None = None
    pos_window: tuple = (0.0, 1.0)
    force_window: tuple | None = None


def skill_defs(config: CapConfig) -> tuple[SkillDef, ...]:
    """The five skill definitions (grasp, twist, lift, remove, regrasp) of ``config``."""
    t_grasp, t_twist, t_lift, t_remove, t_regrasp = config.durations
    twist = float(np.deg2rad(config.twist_deg))
    return (
        SkillDef(
            "grasp",
            t_grasp,
            delta=(0.0, 0.0, -config.approach),
            goal_at_knob=True,
            pos_window=(0.0, 0.55),
            fingers=config.finger_close,
            finger_window=(0.55, 0.85),
            torque_window=(0.8, 1.01),
        ),
        SkillDef(
            "twist",
            t_twist,
            turn=twist,
            turn_window=(0.05, 0.9),
            torque_window=(0.0, 1.01),
            force_window=(0.1, 1.01),
        ),
        SkillDef("lift", t_lift, delta=(0.0, 0.0, config.lift_height), torque_window=(0.0, 1.01)),
        SkillDef(
            "remove", t_remove, delta=(0.0, 0.0, config.remove_height), torque_window=(0.0, 1.01)
        ),
        SkillDef(
            "regrasp",
            t_regrasp,
            bump=config.regrasp_bump,
            goal_at_knob=True,
            pos_window=(0.12, 0.82),
            turn=-twist,
            turn_window=(0.42, 0.62),
            fingers=config.finger_close,
            open_window=(0.0, 0.12),
            finger_window=(0.82, 0.95),
            torque_window=(0.95, 1.01),
        ),
    )


def skill_steps(config: CapConfig, dt: float) -> tuple[int, ...]:
    """Control steps of each skill definition."""
    return tuple(int(round(d.duration / dt)) for d in skill_defs(config))


def horizon(config: CapConfig, spec: SceneSpec) -> int:
    """Rollout steps: ``config.n_steps``, or the longest path (grasp, twist, lift, regrasp,
    twist, lift, remove) plus ``margin_steps``."""
    if config.n_steps is not None:
        return config.n_steps
    n = skill_steps(config, config.controller().dt(spec))
    return n[0] + 2 * n[1] + 2 * n[2] + n[4] + n[3] + config.margin_steps


def build_graph() -> asm.ManipulationGraph:
    """The graph of the module docstring, built incrementally (Sec. 5.5.3)."""
    g = asm.ManipulationGraph()
    g = g.add_skill("grasp")
    g = g.add_skill("twist", predecessors=("grasp",))
    g = g.add_skill("lift", predecessors=("twist",))
    g = g.add_skill("remove", predecessors=("lift",))
    g = g.add_skill("regrasp", predecessors=("lift",))
    g = g.add_skill("twist_again", predecessors=("regrasp",))
    g = g.add_skill("lift_again", predecessors=("twist_again",), successors=("remove",))
    assert g.names == SKILLS
    return g


def window(n: int, span, dt: float):
    """Minimum-jerk 0 -> 1 over the fraction ``span`` of n steps, and its time derivative (1/s).

    Returns:
        ``(s [n], ds [n])`` (NumPy); ds is 0 outside the window.
    """
    t = np.arange(n) / max(n - 1, 1)
    a, b = span
    width = max(b - a, 1e-9)
    u = np.clip((t - a) / width, 0.0, 1.0)
    # d/du of 10 u^3 - 15 u^4 + 6 u^5
    ds = 30.0 * u**2 * (1.0 - u) ** 2 / (width * (n - 1) * dt)
    return min_jerk(u), np.where((u > 0) & (u < 1), ds, 0.0)


def skill_demo(d: SkillDef, n: int, dt: float) -> np.ndarray:
    """Synthetic demonstration [n, 3] of the grasp-site displacement of skill ``d``."""
    s, _ = window(n, d.pos_window, dt)
    demo = np.asarray(d.delta)[None, :] * s[:, None]
    demo[:, 2] += d.bump * np.sin(np.pi * s) ** 2
    return demo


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
        force_on: [K + 1, T] force control of wrist and fingers towards the ASM's expected
            sensor values on (1) or off (0).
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
    force_on: np.ndarray


def skill_tables(config: CapConfig, dt: float) -> SkillTables:
    """Learn each skill's DMP from its synthetic demonstration and tabulate the schedules.

    ATS DMP (Eq. 3.5): tau v' = K (g - x) - D v - K (g - x0) s + K f(s) is linear in (x - x0,
    g - x0) for a fixed forcing term, so its rollout from any start to any goal is
    x0 + y_free(t) + (g - x0) u(t), with y_free the rollout for g = x0 = 0 and u that of the
    unforced DMP for a unit goal: exact, and two rollouts per skill instead of one per step.
    """
    defs = skill_defs(config)
    steps = skill_steps(config, dt)
    t_max = max(steps)
    k = len(SKILLS) + 1
    tab = {
        "n_steps": np.full(k, t_max, np.int32),
        "y_free": np.zeros((k, t_max, 3)),
        "v_free": np.zeros((k, t_max, 3)),
        "u_goal": np.ones((k, t_max)),  # HOLD: u = 1, the reference stays at its goal = start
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
        "force_on": np.zeros((k, t_max)),
    }
    cfg = dmp.DMPConfig(3, n_basis=config.n_basis)
    zeros, ones = jnp.zeros(3), jnp.ones(3)
    for node, d_idx in enumerate(DEF_OF_NODE):
        d, n = defs[d_idx], steps[d_idx]
        pad = t_max - n
        params = dmp.fit(cfg, jnp.asarray(skill_demo(d, n, dt), jnp.float32), dt)
        y = dmp.rollout(cfg, params._replace(start=zeros, goal=zeros), n, dt)
        unit = params._replace(weights=jnp.zeros_like(params.weights), start=zeros, goal=ones)
        u = dmp.rollout(cfg, unit, n, dt)
        tab["n_steps"][node] = n
        tab["y_free"][node] = np.pad(np.asarray(y.pos), ((0, pad), (0, 0)), mode="edge")
        tab["v_free"][node, :n] = np.asarray(y.vel)
        tab["u_goal"][node] = np.pad(np.asarray(u.pos)[:, 0], (0, pad), mode="edge")
        tab["du_goal"][node, :n] = np.asarray(u.vel)[:, 0]
        tab["delta"][node] = d.delta
        tab["goal_at_knob"][node] = d.goal_at_knob
        tab["turn"][node] = d.turn
        ts, tds = window(n, d.turn_window, dt)
        tab["turn_s"][node] = np.pad(ts, (0, pad), mode="edge")
        tab["turn_ds"][node, :n] = tds
        if d.fingers is not None:
            tab["finger_goal"][node] = d.fingers
            close = window(n, d.finger_window, dt)[0]
            tab["finger_close"][node] = np.pad(close, (0, pad), mode="edge")
        if d.open_window is not None:
            opening = window(n, d.open_window, dt)[0]
            tab["finger_open"][node] = np.pad(opening, (0, pad), mode="edge")
        if d.torque_window is not None:
            f = np.arange(n) / (n - 1)
            on = ((f >= d.torque_window[0]) & (f < d.torque_window[1])).astype(float)
            tab["torque_on"][node] = np.pad(on, (0, pad), mode="edge")
        if d.force_window is not None:
            f = np.arange(n) / (n - 1)
            on = ((f >= d.force_window[0]) & (f < d.force_window[1])).astype(float)
            tab["force_on"][node, :n] = on
    return SkillTables(**tab)


# --- model, reset, randomisation ---------------------------------------------------------------


class CapIds(NamedTuple):
    """Static ids of the cap scene beyond the robot's ``SceneSpec``."""

    hinge_qpos: int
    slide_qpos: int
    cap_body: int
    cap_site: int
    palm_site: int
    tip_sites: tuple[int, ...]  # f1, f2, f3 fingertips and the palm pad
    knob_geom: int
    bottle_qpos: tuple[int, int]  # qpos of the bottle's slides x, y
    bottle_dof: tuple[int, int]  # their dofs
    bottle_act: tuple[int, int]  # their position servos (the perturbation moves the targets)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class CapModel:
    """The traced model of the cap task (ids static; the rest are arrays, vmappable).

    Attributes:
        spec: ``SceneSpec`` (static).
        ids: ``CapIds`` (static).
        mjx: ``mjx.Model``.
        tables: ``SkillTables`` as arrays.
        masks: ``asm.GraphMasks`` [K, K] of ``build_graph()``.
        knob_goal: [3] the grasp's goal: the knob centre at home, ``grasp_depth`` lower (world).
        quat_home: [4] hand orientation at home.
        perturbation: [3] where the perturbation test moves the bottle during the first twist
            (world displacement, m; drawn per environment by ``randomize``, applied when
            ``CapParams.perturb`` is on).
    """

    spec: SceneSpec = dataclasses.field(metadata=dict(static=True))
    ids: CapIds = dataclasses.field(metadata=dict(static=True))
    mjx: mjx.Model
    tables: SkillTables
    masks: asm.GraphMasks
    knob_goal: jax.Array
    quat_home: jax.Array
    perturbation: jax.Array


def load(config: CapConfig) -> tuple[mujoco.MjModel, CapModel]:
    """``(mj_model, CapModel)`` of the cap scene with ``config``'s skill tables."""
    spec, mj = load_scene("cap")
    d = home_mj_data(spec, mj)
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, d.site_xmat[spec.grasp_site])
    ids = CapIds(
        hinge_qpos=int(mj.joint("cap_hinge").qposadr[0]),
        slide_qpos=int(mj.joint("cap_slide").qposadr[0]),
        cap_body=int(mj.body("cap").id),
        cap_site=int(mj.site("cap").id),
        palm_site=int(mj.site("palm_pad").id),
        tip_sites=tuple(int(mj.site(n).id) for n in ("f1_tip", "f2_tip", "f3_tip", "palm_pad")),
        knob_geom=int(mj.geom("cap_knob").id),
        bottle_qpos=tuple(int(mj.joint(n).qposadr[0]) for n in ("bottle_x", "bottle_y")),
        bottle_dof=tuple(int(mj.joint(n).dofadr[0]) for n in ("bottle_x", "bottle_y")),
        bottle_act=tuple(int(mj.actuator(n).id) for n in ("bottle_x", "bottle_y")),
    )
    tables = skill_tables(config, config.controller().dt(spec))
    knob_goal = d.site_xpos[ids.cap_site] + np.array([0.0, 0.0, -config.grasp_depth])
    model = CapModel(
        spec=spec,
        ids=ids,
        mjx=put_model(mj),
        tables=SkillTables(*(jnp.asarray(a) for a in tables)),
        masks=build_graph().masks(),
        knob_goal=jnp.asarray(knob_goal),
        quat_home=jnp.asarray(q),
        perturbation=jnp.zeros(3),
    )
    return mj, model


def reset_at(config: CapConfig, model: CapModel, angle) -> SimState:
    """The home keyframe with the cap at hinge angle ``angle`` (rad, []), at rest (pure)."""
    del config
    m, k = model.mjx, model.spec.home_key
    qpos = jnp.asarray(m.key_qpos[k]).at[model.ids.hinge_qpos].set(angle)
    data = _mjx.make_data(m).replace(qpos=qpos, ctrl=jnp.asarray(m.key_ctrl[k]))
    data = _mjx.forward(m, data)
    return SimState(data=data, diverged=jnp.zeros((), bool))


def initial_states(config: CapConfig, model: CapModel, mj_model, angles) -> SimState:
    """``reset_at`` for a batch of cap angles [B] (rad), on the host: ``SimState`` [B, ...].

    ``mj_forward`` of native MuJoCo per environment, then ``mjx.put_data``: the data
    ``reset_at`` computes (to float32 rounding, and with the nominal cap mass, which the first
    physics step replaces by each environment's), without compiling an MJX forward. Inside the
    executor's program that forward took about as long to compile as the whole rollout (75 s
    of 203 s on the loaded 2-core CPU), so the experiment resets here.
    """
    del config
    spec, hinge = model.spec, model.ids.hinge_qpos
    d = mujoco.MjData(mj_model)
    datas = []
    for angle in np.asarray(angles, float):
        mujoco.mj_resetDataKeyframe(mj_model, d, spec.home_key)
        d.qpos[hinge] = angle
        mujoco.mj_forward(mj_model, d)
        datas.append(_mjx.put_data(mj_model, d))
    data = jax.tree.map(lambda *a: jnp.stack(a), *datas)
    return SimState(data, jnp.zeros(len(datas), bool))


def draw_angle(config: CapConfig, key: jax.Array) -> jax.Array:
    """A cap angle (rad, []): a bin uniformly at random, the angle uniform in it."""
    k_bin, k_u = jax.random.split(key)
    bins = jnp.asarray(config.bins)
    lo, hi = bins[jax.random.randint(k_bin, (), 0, len(config.bins))]
    return jnp.deg2rad(lo + jax.random.uniform(k_u, ()) * (hi - lo))


def reset(config: CapConfig, model: CapModel, key: jax.Array) -> SimState:
    """One environment: ``reset_at`` a cap angle drawn from ``key`` (``draw_angle``)."""
    return reset_at(config, model, draw_angle(config, key))


def sample_angles(config: CapConfig, key: jax.Array, n: int, bins=None):
    """Balanced cap angles (host): ``(angles [n] rad, bins [n])``, the bins cycling (or the given
    ``bins``), each angle uniform in its bin."""
    bins = np.arange(n) % len(config.bins) if bins is None else np.asarray(bins)
    u = np.asarray(jax.random.uniform(key, (n,)))
    lo = np.array([config.bins[b][0] for b in bins])
    hi = np.array([config.bins[b][1] for b in bins])
    return np.deg2rad(lo + u * (hi - lo)), bins


def randomize(config: CapConfig, model: CapModel, keys: jax.Array):
    """Per-environment knob friction, cap mass and bottle perturbation (mujoco_playground style).

    Args:
        config: ``friction_range`` and ``mass_range`` (uniform scale factors),
            ``perturb_range`` (the perturbation's length, m; its horizontal direction uniform).
        model: unbatched ``CapModel``.
        keys: [B] PRNG keys.

    Returns:
        ``(model, in_axes)``: the ``mjx.Model``'s ``geom_friction``, ``body_mass`` and
        ``body_inertia`` and the ``perturbation`` batched [B, ...], and the matching
        ``CapModel`` of vmap axes.
    """
    m, ids = model.mjx, model.ids
    geoms = jnp.asarray([ids.knob_geom], jnp.int32)
    (f_lo, f_hi), (m_lo, m_hi) = config.friction_range, config.mass_range

    def one(k):
        kf, km = jax.random.split(k)
        friction = m.geom_friction.at[geoms, 0].multiply(
            jax.random.uniform(kf, (1,), minval=f_lo, maxval=f_hi)
        )
        s = jax.random.uniform(km, (), minval=m_lo, maxval=m_hi)
        mass = m.body_mass.at[ids.cap_body].multiply(s)
        inertia = m.body_inertia.at[ids.cap_body].multiply(s)
        # Its own stream (fold_in), so that friction and mass are drawn as before.
        k_dir, k_len = jax.random.split(jax.random.fold_in(k, 2))
        phi = jax.random.uniform(k_dir, (), minval=0.0, maxval=2.0 * jnp.pi)
        length = jax.random.uniform(k_len, (), minval=p_lo, maxval=p_hi)
        shift = length * jnp.stack([jnp.cos(phi), jnp.sin(phi), jnp.zeros_like(phi)])
        return friction, mass, inertia, shift

    p_lo, p_hi = config.perturb_range
    friction, mass, inertia, shift = jax.vmap(one)(keys)
    batched = m.tree_replace(
        {"geom_friction": friction, "body_mass": mass, "body_inertia": inertia}
    )
    in_axes = dataclasses.replace(
        jax.tree.map(lambda _: None, model), mjx=randomized_in_axes(m), perturbation=0
    )
    return dataclasses.replace(model, mjx=batched, perturbation=shift), in_axes


# --- one control step: reference, features, graph decision -------------------------------------


class Frames(NamedTuple):
    """World poses the features difference between steps: palm pad, grasp site, cap site."""

    palm_pos: jax.Array
    palm_quat: jax.Array
    tool_pos: jax.Array
    tool_quat: jax.Array
    cap_pos: jax.Array


def frames(model: CapModel, data: mjx.Data) -> Frames:
    """``Frames`` of ``data``."""
    ids, site = model.ids, model.spec.grasp_site
    return Frames(
        palm_pos=data.site_xpos[ids.palm_site],
        palm_quat=mat_to_quat(data.site_xmat[ids.palm_site]),
        tool_pos=data.site_xpos[site],
        tool_quat=mat_to_quat(data.site_xmat[site]),
        cap_pos=data.site_xpos[ids.cap_site],
    )


def features(model: CapModel, data: mjx.Data, prev: Frames, dt: float):
    """The 42 features (module docstring) at one instant; velocities by differences over ``dt``.

    Returns:
        ``(x [42], Frames of data)``.
    """
    spec = model.spec
    sens = read_sensors(spec, model.mjx, data)
    now = frames(model, data)
    fingers = data.qpos[np.asarray(spec.finger_qpos)]
    zeros = jnp.zeros(3, data.qpos.dtype)

    def frame(pos, quat, p_prev, q_prev):
        omega = spatial.orientation_error(quat, q_prev) / dt  # small rotation over dt
        return asm.Frame(pos, quat, (pos - p_prev) / dt, omega)

    palm = frame(now.palm_pos, now.palm_quat, prev.palm_pos, prev.palm_quat)
    tool = frame(now.tool_pos, now.tool_quat, prev.tool_pos, prev.tool_quat)
    # The tracked cap frame is oriented like the hand at home (module docstring).
    cap = asm.Frame(now.cap_pos, model.quat_home, (now.cap_pos - prev.cap_pos) / dt, zeros)
    points = data.site_xpos[np.asarray(model.ids.tip_sites)]
    virtual = asm.hand_object_features(palm, tool, cap, points, KNOB_SHAPE)
    x = jnp.concatenate([fingers, sens.contact_wrench, sens.finger_torque, virtual])
    return x, now


class Reference(NamedTuple):
    """A node's set points at one step (``reference``).

    Attributes:
        arm: ``ArmReference`` of the grasp site (position, velocity, orientation, omega).
        fingers: [3] proximal finger targets (rad).
        torque: [3] knuckle-torque set points (N m).
        yaw: [] hand yaw relative to home (rad).
    """

    arm: ArmReference
    fingers: jax.Array
    torque: jax.Array
    yaw: jax.Array


def reference(
    config: CapConfig, model: CapModel, node, t, start, yaw0, f0, shift=None
) -> Reference:
    """Set points of node ``node`` at its local step ``t`` (beyond its duration: held).

    Position: x0 + y_free(t) + (g - x0) u(t) (``skill_tables``) from ``start`` [3] to the goal
    (the knob, or start + delta), in the bottle's frame: ``start`` is the grasp site at the
    onset less the bottle's displacement then, and the tracked bottle's displacement from home
    now, ``shift`` [3] (default 0), is added (Sec. 5.5.4: the goal follows the object pose
    estimate; the bottle only translates, so the frame is a translation); yaw: ``yaw0`` plus the
    node's turn profile; fingers: from the targets ``f0`` [3] at the node's onset, opened and
    closed by its profiles.
    """
    tab = model.tables
    n = tab.n_steps[node]
    tt = jnp.minimum(t, n - 1)
    moving = t < n
    shift = jnp.zeros(3, start.dtype) if shift is None else shift
    goal = jnp.where(tab.goal_at_knob[node], model.knob_goal, start + tab.delta[node])
    pos = shift + start + tab.y_free[node, tt] + (goal - start) * tab.u_goal[node, tt]
    vel = tab.v_free[node, tt] + (goal - start) * tab.du_goal[node, tt]
    vel = jnp.where(moving, vel, 0.0)
    yaw = yaw0 + tab.turn[node] * tab.turn_s[node, tt]
    yaw_rate = jnp.where(moving, tab.turn[node] * tab.turn_ds[node, tt], 0)
    quat = spatial.quat_mul(spatial.yaw_quat(yaw), model.quat_home)
    omega = jnp.stack([0.0, 0.0, yaw_rate])
    s_open, s_close = tab.finger_open[node, tt], tab.finger_close[node, tt]
    fingers = (1.0 - s_close) * f0 * (1.0 - s_open) + s_close * tab.finger_goal[node]
    torque = config.finger_torque * tab.torque_on[node, tt] * jnp.ones(3)
    return Reference(ArmReference(pos, vel, quat, omega), fingers, torque, yaw)


def force_reference(model: CapModel, stats, node, t, rot, measured):
    """Set points of the force loops from the current ASM's expected sensor values (Fig. 5.11).

    Where the node's ``force_on`` schedule is on, the wrist wrench of Eq. (5.8) tracks the ASM's
    mean contact wrench at step ``t`` (features 3:9, hand frame, rotated into the world by
    ``rot``) and the knuckle-torque loop of Eq. (5.10) its mean knuckle torques (features 9:12);
    elsewhere the wrench set point is the measured wrench (no error, the integral decays).

    Args:
        model: ``CapModel``.
        stats: ASM statistics [N_ASM, T, S].
        node: [] node; t: [] its local step.
        rot: [3, 3] F/T site orientation (hand frame -> world).
        measured: [6] measured contact wrench on the robot, world frame.

    Returns:
        ``(on [], wrench_des [6] world, knuckle_des [3])``.
    """
    tab = model.tables
    n = tab.n_steps[node]
    on = tab.force_on[node, jnp.minimum(t, n - 1)] * (t < n)
    asm_of = jnp.asarray(ASM_OF + (0,), jnp.int32)
    mean = stats.mean[asm_of[node], jnp.minimum(t, stats.mean.shape[1] - 1)]
    w = mean[3:9]
    expected = jnp.concatenate([rot @ w[:3], rot @ w[3:]])
    return on, jnp.where(on > 0, expected, measured), mean[9:12]


class GraphStep(NamedTuple):
    """What ``graph_decision`` returns.

    Attributes:
        det: ``asm.DetectorState`` of the current execution after the sample.
        graph: ``asm.GraphState``.
        decision: ``asm.GraphDecision``.
        node: [] int32 node of the next step (the successor on RECOVER and SWITCH, HOLD on HALT
            and DONE, else the current node).
        changed: [] bool, the node changed (a new execution starts).
        scores: [K] Eq. (5.11) NLL of the sample under each node's initial statistics.
        choice: [] int32 the nominal successor of least score at this step (-1: the node has
            none), the choice the graph would take if the node converged now.
    """

    det: asm.DetectorState
    graph: asm.GraphState
    decision: asm.GraphDecision
    node: jax.Array
    changed: jax.Array
    scores: jax.Array
    choice: jax.Array


def graph_decision(
    config: CapConfig, masks, stats, n_steps, det, graph, x, node, t, teacher, oracle_failed
) -> GraphStep:
    """One evaluation of the manipulation graph after a control step (Sec. 5.5.3). Pure, jittable.

    The current skill's ASM runs the online detector of Table 5.1 on the sample (``config.rule``
    c, n, m); the skill has converged when its duration has elapsed. ``asm.graph_step`` then
    continues, recovers (failure), switches to the most likely valid successor (convergence;
    Eq. 5.11 of the sample under each candidate's initial statistics) or stops. The Eq. (5.11)
    comparison of all nominal successors is made at every step (``GraphStep.choice``, Sec.
    5.5.4: "assessed at all time steps and compared with all potential successor ASMs"); the
    switch itself waits for convergence (Sec. 5.5.3: no switching mid-movement).

    Args:
        config: ``CapConfig``.
        masks: ``asm.GraphMasks`` [K, K].
        stats: ASM statistics stacked [N_ASM, T, S].
        n_steps: [K + 1] steps of each node (node HOLD last).
        det: ``asm.DetectorState`` of the current execution.
        graph: ``asm.GraphState``.
        x: [S] features after the step.
        node: [] current node (HOLD once stopped); t: [] its local step.
        teacher: [K + 1] bool, per node: the teacher's ``oracle_failed`` replaces the detector
            (training; it only counts at convergence: the teacher judges the finished lift); at
            the branch point (``BRANCH_NODE``) it names the successor instead (regrasp when the
            cap is held, remove when free) in place of the Eq. (5.11) choice.
        oracle_failed: [] bool.

    Returns:
        ``GraphStep``.
    """
    c, n_rule, m_rule = config.rule
    asm_of = jnp.asarray(ASM_OF + (0,), jnp.int32)
    st = jax.tree.map(lambda a: a[asm_of[node]], stats)
    t_clip = jnp.minimum(t, stats.mean.shape[1] - 1)
    det = asm.detector_step(st, det, x, t_clip, c, n_rule, m_rule)
    running = node != HOLD
    converged = (t >= n_steps[node] - 1) & running
    branch = node == BRANCH_NODE
    told = jnp.where(branch, False, oracle_failed & converged)
    failed = jnp.where(teacher[node], told, det.failed) & running
    nll0 = jax.vmap(lambda mu, sd: asm.negative_log_likelihood(st._replace(mean=mu, std=sd), x, 0))(
        stats.mean, stats.std
    )
    scores = nll0[asm_of[: len(SKILLS)]]
    k = len(SKILLS)
    successors = masks.nominal[jnp.minimum(node, k - 1)] & running
    choice = jnp.where(
        jnp.any(successors), jnp.argmin(jnp.where(successors, scores, jnp.inf)), -1
    ).astype(jnp.int32)
    target = jnp.where(oracle_failed, IF_HELD, IF_FREE)
    taught = jnp.where(jnp.arange(k) == target, 0.0, 1.0).astype(scores.dtype)
    decide_with = jnp.where(teacher[node] & branch, taught, scores)
    graph, dec = asm.graph_step(masks, graph, failed, converged, decide_with)
    switch = running & ((dec.outcome == asm.graph.RECOVER) | (dec.outcome == asm.graph.SWITCH))
    stop = running & ((dec.outcome == asm.graph.HALT) | (dec.outcome == asm.graph.DONE))
    new_node = jnp.where(switch, dec.next_skill, jnp.where(stop, HOLD, node)).astype(jnp.int32)
    return GraphStep(det, graph, dec, new_node, switch | stop, scores, choice)


# --- rollout -----------------------------------------------------------------------------------


class CapParams(NamedTuple):
    """What the graph execution runs on (a pytree).

    Attributes:
        stats: ``asm.SensorStatistics`` of the ASMs stacked [N_ASM, T_max, S] (``fit_statistics``
            or ``initial_statistics``).
        teacher: [K + 1] bool, nodes whose failure the teacher judges (``teacher_flags``).
        force_gain: [] 0..1 factor on the force loops of wrist and fingers towards the ASMs'
            expected sensor values where a skill's ``force_on`` is on (0: position control
            only, as in training round 1, before any expectation was learned).
        perturb: [] 0..1 factor on the bottle's perturbation (``CapModel.perturbation``) during
            the first twist (the test of Fig. 5.22).
    """

    stats: asm.SensorStatistics
    teacher: jax.Array
    force_gain: jax.Array
    perturb: jax.Array


def cap_params(stats, teacher, force_gain=0.0, perturb=0.0) -> CapParams:
    """``CapParams`` with the two factors as float32 arrays (one pytree type for every call)."""
    return CapParams(
        stats, teacher, jnp.asarray(force_gain, jnp.float32), jnp.asarray(perturb, jnp.float32)
    )


def teacher_flags(nodes=SKILLS) -> jax.Array:
    """[K + 1] bool: True at the nodes named in ``nodes`` (and at HOLD)."""
    unknown = set(nodes) - set(SKILLS)
    if unknown:
        raise ValueError(f"unknown nodes {sorted(unknown)}; nodes: {SKILLS}")
    return jnp.asarray([n in nodes for n in SKILLS] + [True])


def initial_statistics(config: CapConfig, model: CapModel) -> asm.SensorStatistics:
    """Placeholder statistics [N_ASM, T_max, S] (mean 0, std 1) for runs judged by the teacher."""
    n_steps = max(skill_steps(config, config.controller().dt(model.spec)))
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


class CapPlan(NamedTuple):
    """Per-step record of the graph execution, [T] (``Trace.plan``).

    Attributes:
        node: node executed at the step (HOLD once stopped).
        local: its local step (0 at the onset of an execution).
        outcome: graph outcome after the step (``asm.graph`` codes; -1 once stopped).
        det_failed: the current execution's detector flags a failure.
        scores: [T, K] Eq. (5.11) NLL of the sample under each node's initial statistics.
        choice: [T] the nominal successor of least score at each step (``GraphStep.choice``;
            -1 where the node has none or the graph has stopped).
    """

    node: jax.Array
    local: jax.Array
    outcome: jax.Array
    det_failed: jax.Array
    scores: jax.Array
    choice: jax.Array


class CapWorld(NamedTuple):
    """Simulated truth after each step, [T]: cap height on its slide (m), cap angle (rad), the
    bottle's displacement from home ``bottle_shift`` [T, 3] (m; the perturbation test)."""

    cap_height: jax.Array
    cap_angle: jax.Array
    bottle_shift: jax.Array


class CapSensors(NamedTuple):
    """What the robot senses after each step: ``features`` [T, 42], grasp site ``ee_pos`` [T, 3]."""

    features: jax.Array
    ee_pos: jax.Array


class _Carry(NamedTuple):
    sim: SimState
    ctrl: object  # ControllerState
    graph: asm.GraphState
    node: jax.Array
    t: jax.Array
    start: jax.Array  # [3] grasp site at the onset of the execution
    yaw0: jax.Array  # hand yaw at the onset
    f0: jax.Array  # [3] finger targets at the onset
    det: asm.DetectorState
    prev: Frames


def perturbation_profile(config: CapConfig, spec: SceneSpec) -> np.ndarray:
    """[T] 0 -> 1 (minimum jerk) of the bottle's perturbation over the rollout's control steps.

    The bottle moves over ``config.perturb_window`` (fractions of the first twist, which always
    starts when the grasp's duration has elapsed) and stays there.
    """
    dt = config.controller().dt(spec)
    n = skill_steps(config, dt)
    a, b = config.perturb_window
    k = np.arange(horizon(config, spec), dtype=float)
    u = np.clip((k - n[0] - a * n[1]) / max((b - a) * n[1], 1e-9), 0.0, 1.0)
    return min_jerk(u)


def rollout(config: CapConfig, model: CapModel, state: SimState, params: CapParams) -> Trace:
    """Execute the manipulation graph from grasp to done or halt (pure; jit and vmap it).

    Every control step: the bottle's servo targets moved by ``params.perturb`` times its
    perturbation profile -> the current node's ``reference`` in the tracked bottle's frame and
    the force loops' set points (``force_reference``, scaled by ``params.force_gain``) ->
    ``controller_step`` (Eq. 5.6-5.10) -> ``features`` of the new state -> ``graph_decision``
    (the teacher's label for the lift tests: the cap below ``config.lifted``). A new execution
    starts from the current grasp site, yaw and finger targets, with a fresh detector and no
    force integral.

    Args:
        config: ``CapConfig``.
        model: ``CapModel`` (one environment).
        state: initial ``SimState`` (``reset`` / ``reset_at``).
        params: ``CapParams``.

    Returns:
        ``Trace`` of ``horizon(config, model.spec)`` steps: plan ``CapPlan``, world
        ``CapWorld``, sensors ``CapSensors``.
    """
    spec = model.spec
    ctrl_cfg = config.controller()
    dt = ctrl_cfg.dt(spec)
    data0 = state.data
    gains = default_gains(data0.qpos.dtype)
    q_post = data0.qpos[np.asarray(spec.arm_qpos)]
    stats = params.stats
    det0 = asm.init_detector(jax.tree.map(lambda a: a[0], stats))
    is_lift = jnp.asarray([n in LIFT_TESTS for n in SKILLS] + [False])
    profile = jnp.asarray(perturbation_profile(config, spec), data0.qpos.dtype)
    carry0 = _Carry(
        sim=state,
        ctrl=init_controller(spec, data0),
        graph=asm.init_graph_state(0),
        node=jnp.zeros((), jnp.int32),
        t=jnp.zeros((), jnp.int32),
        start=data0.site_xpos[spec.grasp_site],
        yaw0=jnp.zeros((), data0.qpos.dtype),
        f0=data0.qpos[np.asarray(spec.finger_qpos)],
        det=det0,
        prev=frames(model, data0),
    )

    def body(c: _Carry, k):
        # The other hand moves the bottle (its servos' targets); the bottle is tracked (its
        # measured displacement and velocity).
        target = params.perturb * profile[k] * model.perturbation[:2]
        base = c.sim.data.ctrl.at[np.asarray(model.ids.bottle_act)].set(target)
        zero = jnp.zeros(1, base.dtype)
        shift = jnp.concatenate([c.sim.data.qpos[np.asarray(model.ids.bottle_qpos)], zero])
        shift_vel = jnp.concatenate([c.sim.data.qvel[np.asarray(model.ids.bottle_dof)], zero])
        sim0 = c.sim
        sens = read_sensors(spec, model.mjx, sim0.data)
        ref = reference(config, model, c.node, c.t, c.start, c.yaw0, c.f0, shift)
        ref = ref._replace(arm=ref.arm._replace(vel=ref.arm.vel + shift_vel))
        on, wrench_des, knuckle_des = force_reference(
            model, stats, c.node, c.t, sim0.data.site_xmat[spec.ft_site], sens.contact_wrench_world
        )
        gain = on * params.force_gain
        torque = jnp.where(gain > 0, knuckle_des, ref.torque)
        command = Command(
            arm=ref.arm,
            q_post=q_post,
            force=wrench_des,
            force_gain=gain,
            fingers=FingerReference(ref.fingers, torque=torque),
            ctrl=base,
        )
        sim, ctrl, _ = controller_step(
            spec, ctrl_cfg, model.mjx, sim0, c.ctrl, command, gains, sensors=sens
        )
        data = sim.data
        x, now = features(model, data, c.prev, dt)
        cap_h = data.qpos[model.ids.slide_qpos]
        lift_failed = is_lift[c.node] & (cap_h < config.lifted)  # the teacher's label
        g = graph_decision(
            config,
            model.masks,
            stats,
            model.tables.n_steps,
            c.det,
            c.graph,
            x,
            c.node,
            c.t,
            params.teacher,
            lift_failed,
        )
        running = c.node != HOLD
        changed = g.changed
        arm_state = ctrl.arm._replace(
            force_integral=jnp.where(changed, 0.0, ctrl.arm.force_integral)
        )
        new = _Carry(
            sim=sim,
            ctrl=ctrl._replace(arm=arm_state),
            graph=g.graph,
            node=g.node,
            t=jnp.where(changed, 0, c.t + 1).astype(jnp.int32),
            start=jnp.where(changed, data.site_xpos[spec.grasp_site] - shift, c.start),
            yaw0=jnp.where(changed, ref.yaw, c.yaw0),
            f0=jnp.where(changed, ref.fingers, c.f0),
            det=jax.tree.map(lambda a, b: jnp.where(changed, a, b), det0, g.det),
            prev=now,
        )
        decided = jnp.where(running, g.decision.outcome, -1)
        plan = CapPlan(c.node, c.t, decided, g.det.failed & running, g.scores, g.choice)
        world = CapWorld(cap_h, data.qpos[model.ids.hinge_qpos], shift)
        sensors = CapSensors(x, data.site_xpos[spec.grasp_site])
        return new, (plan, world, sensors, ~sim.diverged, data.qpos)

    final, (plan, world, sensors, valid, qpos) = jax.lax.scan(
        body, carry0, jnp.arange(horizon(config, spec))
    )
    return Trace(plan, world, sensors, valid, final.sim.diverged, qpos)


def rollouts(config: CapConfig, model: CapModel, keys, states: SimState, params: CapParams):
    """A batch of graph executions: environment ``i`` randomised by ``keys[i]`` (``randomize``)
    from ``states`` [B, ...] (``initial_states`` or ``reset_at``), all with ``params`` (pure;
    jit it).

    Returns:
        ``Trace`` with leaves [B, T, ...].
    """
    batched, in_axes = randomize(config, model, keys)
    run = jax.vmap(lambda m, s: rollout(config, m, s, params), in_axes=(in_axes, 0))
    return run(batched, states)


# --- cost, outcome, demonstration --------------------------------------------------------------


class CapOutcome(NamedTuple):
    """How one graph execution ended ([] leaves; vmapped [B]).

    Attributes:
        success: the cap removed (``removed``) by a completed graph (DONE), no invalid edge
            taken, no divergence.
        correct: the trial ended as it should for its hidden cap angle: removed (DONE) when the
            cap was releasable within two twists, a halt in lift_again with the cap on when it
            was stuck (``stuck_bin``); not diverged.
        removed: final cap height >= ``config.removed``.
        bin: index of the bin nearest the initial cap angle.
        final_outcome: graph outcome at the last executed step (``asm.graph.OUTCOMES`` index; -1
            if none ran).
        final_node: node of the last executed step.
        recoveries: executions of regrasp.
        invalid_edges: transitions taken that are not edges of the graph.
        cap_height: final cap height (m).
    """

    success: jax.Array
    correct: jax.Array
    removed: jax.Array
    bin: jax.Array
    final_outcome: jax.Array
    final_node: jax.Array
    recoveries: jax.Array
    invalid_edges: jax.Array
    cap_height: jax.Array


def outcome(config: CapConfig, model: CapModel, trace: Trace) -> CapOutcome:
    """``CapOutcome`` of one trace (pure)."""
    plan = trace.plan
    node, local, out = plan.node, plan.local, plan.outcome
    running = node != HOLD
    n = node.shape[0]
    last = n - 1 - jnp.argmax(running[::-1])
    any_ran = jnp.any(running)
    final_outcome = jnp.where(any_ran, out[last], -1).astype(jnp.int32)
    final_node = jnp.where(any_ran, node[last], HOLD).astype(jnp.int32)
    # A new execution starts where the local step restarts; its predecessor is the step before.
    starts = running[1:] & (local[1:] == 0) & running[:-1]
    src = jnp.minimum(node[:-1], HOLD - 1)
    dst = jnp.minimum(node[1:], HOLD - 1)
    allowed = model.masks.nominal[src, dst] | model.masks.recovery[src, dst]
    invalid = jnp.sum(starts & ~allowed).astype(jnp.int32)
    onsets = running & jnp.concatenate([jnp.ones(1, bool), local[1:] == 0])
    recoveries = jnp.sum(onsets & (node == SKILLS.index("regrasp"))).astype(jnp.int32)
    height = trace.world.cap_height[-1]
    removed = height >= config.removed
    angle0 = jnp.rad2deg(trace.world.cap_angle[0])
    bins = jnp.asarray(config.bins)
    gap = jnp.maximum(jnp.maximum(bins[:, 0] - angle0, angle0 - bins[:, 1]), 0.0)
    bin_ = jnp.argmin(gap).astype(jnp.int32)
    ok = ~trace.diverged
    done = final_outcome == asm.graph.DONE
    halted = (final_outcome == asm.graph.HALT) & (final_node == SKILLS.index("lift_again"))
    correct = jnp.where(bin_ == config.stuck_bin, halted & (height < config.lifted), done & removed)
    return CapOutcome(
        success=removed & done & (invalid == 0) & ok,
        correct=correct & ok,
        removed=removed,
        bin=bin_,
        final_outcome=final_outcome,
        final_node=final_node,
        recoveries=recoveries,
        invalid_edges=invalid,
        cap_height=height,
    )


def cost(config: CapConfig, model: CapModel, trace: Trace):
    """``(costs [T], valid [])``: 0 per step, plus 1 at the last step unless the trial ended
    correctly (``CapOutcome.correct``); valid: not diverged and every Eq. (5.11) score finite."""
    correct = outcome(config, model, trace).correct
    n = trace.valid.shape[0]
    costs = jnp.zeros(n, trace.world.cap_height.dtype).at[-1].set(1.0 - correct)
    valid = ~trace.diverged & jnp.all(jnp.isfinite(trace.plan.scores))
    return costs, valid


def demonstration(config: CapConfig, model: CapModel) -> Demonstration:
    """The skills' synthetic demonstrations and the initial policy.

    Returns:
        ``Demonstration``: ``trajectory`` a dict skill name -> [n, 3] grasp-site displacement
        demonstrated (the DMPs of ``model.tables`` are learned from them), ``dt`` the control
        period, ``params`` ``CapParams`` with ``initial_statistics`` and the teacher judging
        every node (training round 1: the detector does not act yet).
    """
    dt = config.controller().dt(model.spec)
    demos = {
        d.name: skill_demo(d, n, dt) for d, n in zip(skill_defs(config), skill_steps(config, dt))
    }
    params = cap_params(initial_statistics(config, model), teacher_flags())
    return Demonstration(trajectory=demos, dt=dt, params=params)


# --- host-side analysis of executed batches (NumPy) --------------------------------------------


def feature_labels() -> list[str]:
    """Names of the 42 features."""
    return (
        [f"finger_{i}" for i in (1, 2, 3)]
        + [f"F_{a}" for a in "xyz"]
        + [f"T_{a}" for a in "xyz"]
        + [f"knuckle_{i}" for i in (1, 2, 3)]
        + list(asm.feature_names(4))
    )


def executions(plan: CapPlan, b: int):
    """Executions of trial ``b`` of a batched plan: list of (node, first step, length, outcome
    at its end)."""
    node, local, out = (np.asarray(a[b]) for a in (plan.node, plan.local, plan.outcome))
    segs, start = [], 0
    for i in range(1, len(node) + 1):
        if i == len(node) or local[i] == 0:
            if node[start] != HOLD:
                segs.append((int(node[start]), start, i - start, int(out[i - 1])))
            start = i
    return segs


def execution_success(config: CapConfig, n_steps, trace: Trace, b, node, start, length) -> bool:
    """Whether one execution succeeded (training labels, from the simulator's state).

    A complete execution succeeds, except lift_again (the cap must have come up) and remove (the
    cap must be removed). The first lift test succeeds either way: it is the branch point, its
    outcome chooses the successor rather than being a failure.
    """
    if length < n_steps[node] or not bool(trace.valid[b, start + length - 1]):
        return False
    end_h = float(trace.world.cap_height[b, start + length - 1])
    if SKILLS[node] == "lift_again":  # a failure test: it succeeded when the cap came up
        return end_h >= config.lifted
    if SKILLS[node] == "remove":
        return end_h >= config.removed
    return True


def fit_statistics(config: CapConfig, model: CapModel, traces):
    """ASM statistics [N_ASM, T_max, S] from the complete executions in batched ``traces``.

    Successful executions (``execution_success``) get weight 1, failed ones 0 (costs 0 and 1,
    critical cost 0.5); std floored at ``FLOORS``.

    Returns:
        ``(stats, counts)``: stacked ``asm.SensorStatistics`` and per ASM (successful, failed).

    Raises:
        ValueError: an ASM without a successful execution.
    """
    n_steps = np.asarray(model.tables.n_steps)
    t_max = int(n_steps.max())
    rows = [[] for _ in range(N_ASM)]
    labels = [[] for _ in range(N_ASM)]
    # (the loop below pools the executions of the nodes sharing an ASM, ``ASM_OF``)
    for trace in traces:
        for b in range(np.shape(trace.plan.node)[0]):
            for node, start, length, _ in executions(trace.plan, b):
                if length < n_steps[node]:
                    continue
                x = np.asarray(trace.sensors.features[b, start : start + length])
                rows[ASM_OF[node]].append(np.pad(x, ((0, t_max - length), (0, 0)), mode="edge"))
                ok = execution_success(config, n_steps, trace, b, node, start, length)
                labels[ASM_OF[node]].append(ok)
    stats, counts = [], []
    for k in range(N_ASM):
        ok = np.asarray(labels[k], bool)
        if not ok.any():
            raise ValueError(f"no successful training execution of ASM {k} ({ASM_NAMES[k]})")
        costs = np.where(ok, 0.0, 1.0)
        stats.append(asm.fit_statistics(np.stack(rows[k]), costs, 0.5, min_std=FLOORS))
        counts.append((int(ok.sum()), int((~ok).sum())))
    return jax.tree.map(lambda *a: jnp.stack(a), *stats), counts


def signals_out(config: CapConfig, trace: Trace, b, seg, stats) -> list[str]:
    """Names of the features out of the band (|z| > z_c) at the last step of execution ``seg``."""
    node, start, length, _ = seg
    z_c = float(asm.critical_value(config.rule[0]))
    t = min(length - 1, stats.mean.shape[1] - 1)
    mu = np.asarray(stats.mean[ASM_OF[node], t])
    sd = np.asarray(stats.std[ASM_OF[node], t])
    z = np.abs(np.asarray(trace.sensors.features[b, start + length - 1]) - mu) / sd
    labels = feature_labels()
    return [labels[j] for j in np.nonzero(z > z_c)[0]]


def choice_record(trace: Trace, b, seg, free: bool):
    """The Eq. (5.11) successor choice of the branch point over one of its executions.

    Returns:
        dict: ``per_step_correct`` (fraction of the execution's steps whose least-score
        successor is the right one: remove for a free cap, regrasp for a held one),
        ``settled_step`` (steps from the onset after which the per-step choice stays right; None if
        it is wrong at the end) and ``score_margin`` (NLL of the wrong successor minus that of
        the right one at the last step; > 0: Eq. 5.11 prefers the right one).
    """
    _, start, length, _ = seg
    right = IF_FREE if free else IF_HELD
    wrong = IF_HELD if free else IF_FREE
    choice = np.asarray(trace.plan.choice[b, start : start + length])
    ok = choice == right
    bad = np.nonzero(~ok)[0]
    settled = 0 if bad.size == 0 else int(bad[-1]) + 1
    last = np.asarray(trace.plan.scores[b, start + length - 1])
    return dict(
        per_step_correct=float(ok.mean()),
        settled_step=settled if settled < length else None,
        score_margin=float(last[wrong] - last[right]),
    )


def analyse(config: CapConfig, model: CapModel, trace: Trace, angles, bins, stats=None):
    """Per-trial records, branch decisions at the lift tests and edges taken, of a batch.

    A branch decision is correct when it goes to the recovery (regrasp) or halts while the cap
    was still held by the thread at the lift's onset (angle below ``release_deg``) and goes on
    to remove when it was free. Its ``decision_type`` (``DECISION_TYPES``): at the first lift
    the Eq. (5.11) choice between the two nominal successors, at the second the failure
    prediction of the detector (halt). With ``stats``, halts list the features out of the band.

    Args:
        config, model: the task.
        trace: batched ``Trace`` (host arrays).
        angles: [B] initial cap angles (rad); bins: [B] their bin indices.
        stats: optional statistics the trials ran with.

    Returns:
        ``(trials, decisions, edges, invalid)``: lists of dicts, {(src, dst): count}, the number
        of transitions that are not graph edges.
    """
    graph = build_graph()
    allowed = set(graph.edges) | set(graph.recovery_edges)
    release = np.deg2rad(config.release_deg)
    trials, decisions, edges, invalid = [], [], {}, 0
    stuck = config.bin_names[config.stuck_bin]
    for b in range(np.shape(trace.plan.node)[0]):
        segs = executions(trace.plan, b)
        path = [SKILLS[s[0]] for s in segs]
        for (n0, *_), (n1, *_) in zip(segs, segs[1:]):
            e = (SKILLS[n0], SKILLS[n1])
            edges[e] = edges.get(e, 0) + 1
            invalid += e not in allowed
        for i, seg in enumerate(segs):
            node, start, length, out = seg
            if SKILLS[node] not in LIFT_TESTS:
                continue
            angle0 = float(trace.world.cap_angle[b, start])
            free = angle0 >= release
            nxt = SKILLS[segs[i + 1][0]] if i + 1 < len(segs) else None
            recovered = nxt != "remove"
            record = dict(
                trial=b,
                skill=SKILLS[node],
                decision_type=DECISION_TYPES[SKILLS[node]],
                outcome=asm.graph.OUTCOMES[out] if out >= 0 else "running",
                cap_angle_deg=np.rad2deg(angle0),
                truth="free" if free else "held",
                decision="recover_or_halt" if recovered else "continue_to_remove",
                next_skill=nxt,
                step=length,
                correct=bool(free != recovered),
                ambiguous=bool(abs(np.rad2deg(angle0) - config.release_deg) < 8.0),
                signals_out=signals_out(config, trace, b, seg, stats)
                if out in (asm.graph.RECOVER, asm.graph.HALT) and stats is not None
                else None,
            )
            if node == BRANCH_NODE:
                record.update(choice_record(trace, b, seg, free))
            decisions.append(record)
        last = segs[-1]
        final = int(trace.plan.outcome[b][last[1] + last[2] - 1])
        h = float(trace.world.cap_height[b, -1])
        if config.bin_names[bins[b]] == stuck:
            ok = final == asm.graph.HALT and SKILLS[last[0]] == "lift_again" and h < config.lifted
        else:
            ok = final == asm.graph.DONE and h >= config.removed
        diverged = bool(not np.all(trace.valid[b]))
        halted = final == asm.graph.HALT
        trials.append(
            dict(
                bin=config.bin_names[bins[b]],
                angle_deg=float(np.rad2deg(angles[b])),
                path=path,
                final=asm.graph.OUTCOMES[final] if final >= 0 else "running",
                final_cap_height=h,
                success=bool(ok and not diverged),
                diverged=diverged,
                recoveries=sum(p == "regrasp" for p in path),
                halted_in=SKILLS[last[0]] if halted else None,
                halt_step=last[2] - 1 if halted else None,
                halt_signals=signals_out(config, trace, b, last, stats)
                if halted and stats is not None
                else None,
            )
        )
    return trials, decisions, edges, invalid


def twist_wrench_z(config: CapConfig, stats, trace: Trace) -> dict:
    """Median over trials of the largest |z| of each wrist-wrench feature (F_x .. T_z) in the
    first twist, against the twist ASM's statistics: how far the perturbation pushed them."""
    twist = SKILLS.index("twist")
    k = ASM_OF[twist]
    labels = feature_labels()
    z = []
    for b in range(trace.plan.node.shape[0]):
        seg = next(s for s in executions(trace.plan, b) if s[0] == twist)
        _, start, length, _ = seg
        x = trace.sensors.features[b, start : start + length, 3:9]
        mu, sd = (np.asarray(a[k, :length, 3:9]) for a in (stats.mean, stats.std))
        z.append(np.max(np.abs(x - mu) / sd, axis=0))
    return dict(zip(labels[3:9], np.round(np.median(z, axis=0), 2).tolist()))


def accuracy_by_decision(decisions):
    """{decision type: {"accuracy", "n", "n_correct"}} of ``analyse``'s decisions."""
    out = {}
    for kind in sorted({d["decision_type"] for d in decisions}):
        ds = [d for d in decisions if d["decision_type"] == kind]
        ok = sum(d["correct"] for d in ds)
        out[kind] = {"accuracy": float(ok / len(ds)), "n": len(ds), "n_correct": int(ok)}
    return out


register("cap", sys.modules[__name__])
