"""Drill task of thesis Sec. 5.4.2-5.4.5: a library of ASMs sequenced online by their signatures.

The arm + hand of ``models/arm7_hand.xml`` reaches for the drill of ``models/drill_scene.xml``
(trigger facing the robot; switched on beyond 5 mm of trigger travel) where it believes the drill
to be; the drill is actually placed around one of 5 locations (``DrillConfig.locations``), so
first contact happens at different parts of the hand (Fig. 5.9 / 5.15):

    L0 nominal      palm on the trigger
    L1 left        +6.5 cm lateral: the handle against fingers 1/2 (beyond ~7.2 cm: no contact)
    L2 right       -6.5 cm lateral: the handle against finger 3
                   (the re-grasps shift by 6.7 cm: the side contact pushes the drill out ~2 mm)
    L3 far         +5 cm along the approach: no contact at all
    L4 near        -2 cm along the approach: the palm hits the trigger early, bottoms it out and
                   tilts the drill (~0.08 rad); the back-off skill retreats 2 cm and lets it settle

Skills (7 ASMs; the thesis used 11: 5 reaches, 4 re-grasps, closing and triggering): reach,
re-grasp left, re-grasp right, approach further, back off, close fingers, press
(``SKILL_NAMES``). The four corrective skills are the thesis's "re-grasp behaviors ... for 4 of
these object positions" (Sec. 5.4.5), one per misplaced location. The back-off (modelling choice,
added for the near drill, Fig. 5.15's premature contact): without it the near drill failed in
every mode (0 of 9 demonstrations, 0 of 8 acquisitions, 0 of 6 evaluation trials in a seed-1
run: grasp and upright held, the palm pressing the tilted drill's handle, trigger < 3 mm), with
it 9 of 9, 8 of 8 and 6 of 6 on the same seed. Every
skill is an associative skill memory (ASM, Sec. 5.4.2): a Cartesian movement DMP of the grasp
site, encoded in the frame of the movement's start (origin at the position where the skill takes
over, axes of the hand frame at reset), finger targets, and a sensor DMP of the S = 13 expected
signals

    0-2   contact force on the robot, drill (object) frame (N)          Sec. 5.5.4
    3-5   contact torque about the wrist F/T site, drill frame (N m)
    6-8   knuckle torques of fingers f1, f2, f3 (N m, + squeezes)
    9-12  fingertip pads f1, f2, f3 and the palm pad (N)

The movement DMPs are fitted to scripted minimum-jerk demonstrations (``demo_paths``, geometry
in ``DrillConfig``); the sensor DMPs are acquired as in Fig. 5.12 (``step1_library``,
``acquire``): (1) a demonstration at the skill's location (``DEMO_LOCATION``) is executed without
feedback (zeta = 0) and its signals are encoded as a sensor DMP; (2) the skill is executed under
varied drill placements (and masses/frictions) with the sensor feedback, and the traces of the
successful executions give mean and std (std floored at ``MIN_STD``, the sensor resolution);
(3) the sensor DMP is re-fitted to the mean. The first ``window`` samples of mean and std are the
skill's initial signature.

Protocol (``jaxasm.sim.tasks``): ``load`` gives a ``DrillModel`` (the ``mjx.Model`` and the home
state evaluated by native MuJoCo); ``reset`` places the drill around a location drawn from
``reset_locations`` (placement noise ``placement_noise`` along the approach / laterally,
absolute yaw within ``yaw_noise``), recomputing only the kinematics (``place``: the hand does not
touch the drill at home, and a full ``mjx.forward`` would double the compile time of a batched
rollout); ``randomize`` scales the drill's friction and mass (``sim.randomize``);
``rollout(config, model, state, params)`` executes one trial, ``params = DrillParams(library,
trial)`` (a ``SkillLibrary`` and a ``TrialInput``); ``demonstration`` is the library of the
scripted skills with the nominal plan forced open loop. Per trial the ``TrialInput`` picks how
the next skill is chosen:

    MODE_DEFAULT     always the skill's default successor, at the end of its movement
    MODE_LIKELIHOOD  online selection, Eq. (5.11) likelihood of the window (Sec. 5.5.2)
    MODE_DISTANCE    online selection, nearest neighbour, squared Euclidean (Sec. 5.4.4)
    MODE_FORCED      a given plan (acquisition runs, Fig. 5.12 steps 1-2)

Online selection (Sec. 5.4.4): from ``start_progress`` (90 %) of the current movement the last
``window`` (30, 0.12 s at the 4 ms control period) measured samples are compared with the initial
signature of every valid successor (``jaxasm.asm.sequencing``); the switch happens after
``n_agree`` (10) identical selections in a row. Both selectors (likelihood and distance) run in
every trial; the mode decides which one acts, the other is recorded (selection accuracy of both
criteria). The default sequence is reach -> close -> press, each to the end of its movement. The
valid successors (``skill_graph``): after the reach every correction and close; after a
correction along one axis (sideways re-grasp; approach further or back off) the corrections
along the other axis and close; after close only press (modelling choice: the locations and the
moved drills are misplaced along one axis. With a second sideways re-grasp allowed, the drills
at 6.4-6.7 cm that the reach had pushed ~1 cm further out were re-grasped twice, in a seed-1
lateral sweep 0 of 3 succeeded, without it 2 of 3; on seeds 0 and 1 the evaluation rate did not
change, 0.80 and 0.75).

At a switch (Sec. 3.4 / 5.4.2) the next movement DMP starts from the current (feedback-adapted)
desired position and velocity (``dmp.continue_state``) and its sensor DMP from the current
prediction (``asm.switch_sensor_dmp``), so the feedback term of Eq. (5.4)

    zeta = K1 J^T K2 (F - F_des),   J = I (DMP and forces in the hand frame, Sec. 5.4.5)

stays continuous. Eq. (5.4) runs over the 9 rows of Sec. 5.4.5 (``feedback_terms``, through
``dmp.sensor_feedback``): the wrist force and torque in the hand frame and the three knuckle
torques, J_sensor = I (9 x 9). The force rows (zeta / K, hand frame) are added to the movement DMP
(Eq. 5.5), clipped to ``max_offset``; the knuckle rows adapt the finger set points q_desired (Fig.
5.11: "the desired finger joint trajectories have been adapted based on the difference between the
expected finger torques ... and those measured at the finger knuckles"): the finger plan is minimum
jerk (no DMP), so the feedback's steady-state offset, ``finger_compliance`` = 2 rad per N m of
knuckle-torque error (four times the finger PD's own compliance, 1/kp = 0.5 rad per N m), clipped to
``max_finger_offset`` = 0.3 rad, is added to it. The knuckle rows are torques on the fingers in
their closing direction (-knuckle reading), so a finger squeezed harder than expected opens and one
pushed closed from outside (the handle against fingers 1/2 at L1) gives way. Seed 1, the forced L1
plans with feedback (acquisition): 3 of 8 -> 6 of 8 succeed with the finger rows (doubling
``finger_compliance`` to 4 changed no outcome of that run). The torque rows have K1 = 0 (the
orientation is held, see the simplifications). The compliance K1 K2 / K of the force rows is 0.3 mm
per newton of force error on every hand axis (with 5 mm/N the loop through the stiff palm-handle
contact rang at +-40 N; 2 mm/N laterally let the hand give in on the side contacts so far that their
signatures faded: first-decision accuracy 0.85 -> 0.65 in a quick run). The measured signals pass a
first-order low-pass (``filter_time``): contact chatter at the 2 ms physics step would otherwise
drive the feedback. Each control step ends in the one controller step (``jaxasm.sim.controller``):
Cartesian arm (Eq. 5.6-5.7) and the finger torque PI of Eq. (5.10) with ``release`` (no integral
while the torque set point is 0). The finger PI tracks the demonstrated knuckle-torque set points,
raised to the predicted knuckle torques where those are larger: on this hand the 2.2 cm handle is
held by the proximal links and the distal links pass behind it, so the knuckle sensors read ~0 in a
good grasp and a prediction of ~0 as the only set point would leave the fingers limp.

Simplifications (said here, not hidden): the hand orientation is held at the reset orientation
(re-grasps translate), so the start frame of every movement is the hand frame at reset, J_sensor =
I, and the torque rows of Eq. (5.4) adapt nothing.

Trace: ``plan`` (``DrillPlan``: prediction, skill, switches, selector picks, zeta, finger
offsets, desired position), ``world`` (``DrillWorld``: drill pose, trigger travel), ``sensors``
(``DrillSensors``: the filtered signals, grasp-site position, finger angles). Outcome
(``DrillOutcome``): success =
trigger pressed beyond 5 mm over the last ``outcome_steps`` steps with a stable grasp (finger 3
and finger 1 or 2 stopped by the handle below ``FREE_CLOSE`` while commanded closed, palm in
contact), the drill upright (tilt < 0.2 rad) and no divergence; plus the first decision after the
reach (skill chosen, and what each selector picked at that moment). Cost (``cost``): per step the
mean over signals of the squared prediction error in units of the sensor resolution,
((x - F_des) / MIN_STD)^2 -- the surprise an ASM measures (Table 5.1 z-scores against the floor
std) -- divided by ``n_steps``, so a trial's summed cost is its mean squared surprise, plus
``failure_cost`` at the last step of a trial that did not succeed. The floor std makes the
surprise large where contact forces are (tens of newtons on the palm pad against 0.1 N): in the
quick run of the experiment the mean squared surprise of a trial was ~1.7e3 with online
sequencing and ~6.5e3 with the default sequence (6-skill library), so ``failure_cost`` = 1e4
outweighs it.

Batched trials (the experiment's procedure): ``demonstration_batch``, ``acquisition_batch`` and
``evaluation_batch`` draw the ``Placement`` s and ``TrialInput`` s of Fig. 5.12 steps 1-2 and of
the evaluation; ``native_states`` evaluates their reset states with native MuJoCo (full
``mj_forward``, no compile); ``run_trials`` rolls them out and scores them, the library shared;
``summarize``, ``selection_accuracy`` and ``prediction_jumps`` analyse the outcomes.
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
from jaxasm.asm.sensor_dmp import sensor_step, switch_sensor_dmp
from jaxasm.asm.sequencing import (
    SelectorConfig,
    SelectorState,
    Signatures,
    init_selector,
    phase_progress,
    push_window,
    selector_step,
)
from jaxasm.geometry import min_jerk, tilt
from jaxasm.sim import _mjx, control
from jaxasm.sim.controller import (
    Command,
    ControllerConfig,
    ControllerGains,
    ControllerState,
    FingerReference,
    controller_step,
    default_gains,
    init_controller,
)
from jaxasm.sim.env import SimState, home_mj_data, put_model
from jaxasm.sim.env import randomize as _randomize
from jaxasm.sim.scene import SceneSpec, load_scene, sensor_slice
from jaxasm.sim.sensors import read_sensors, wrench_in_frame
from jaxasm.sim.spatial import quat_to_mat
from jaxasm.sim.tasks.base import Batch, Demonstration, Trace, register

SIGNALS = (
    "fx", "fy", "fz", "tx", "ty", "tz", "k1", "k2", "k3", "p1", "p2", "p3", "palm",
)  # fmt: skip
N_SIGNALS = len(SIGNALS)
KNUCKLES = slice(6, 9)
PALM = 12
MODE_DEFAULT, MODE_LIKELIHOOD, MODE_DISTANCE, MODE_FORCED = 0, 1, 2, 3
MODES = {
    "default": MODE_DEFAULT,
    "likelihood": MODE_LIKELIHOOD,
    "distance": MODE_DISTANCE,
    "forced": MODE_FORCED,
}
TRIGGER_ON = 0.005  # m, the drill counts as switched on beyond this travel (drill_scene.xml)
FREE_CLOSE = 0.7  # rad: closing on nothing, the fingers pass this angle (PD + torque PI)

REACH, LEFT, RIGHT, APPROACH, BACK, CLOSE, PRESS = range(7)
SKILL_NAMES = ("reach", "regrasp_left", "regrasp_right", "approach", "back_off", "close", "press")
N_SKILLS = len(SKILL_NAMES)
LOCATION_NAMES = ("nominal", "left", "right", "far", "near")
# The correct first decision after the reach, per location (what the re-grasp demos encode).
FIRST_DECISION = (CLOSE, LEFT, RIGHT, APPROACH, BACK)
# The plan that solves each location (forced in the acquisition runs).
PLANS = (
    (REACH, CLOSE, PRESS),
    (REACH, LEFT, CLOSE, PRESS),
    (REACH, RIGHT, CLOSE, PRESS),
    (REACH, APPROACH, CLOSE, PRESS),
    (REACH, BACK, CLOSE, PRESS),
)
# Where each skill is demonstrated (Fig. 5.12 step 1).
DEMO_LOCATION = {REACH: 0, LEFT: 1, RIGHT: 2, APPROACH: 3, BACK: 4, CLOSE: 0, PRESS: 0}
# Std floor per signal (sensor resolution): signals that never vary (a pad that is never touched)
# would otherwise get sigma = 1e-6 and dominate the likelihood of Eq. (5.11) with any noise.
MIN_STD = np.array([0.2] * 3 + [0.02] * 3 + [0.01] * 3 + [0.1] * 4, np.float32)


@dataclasses.dataclass(frozen=True)
class DrillConfig:
    """Static settings of the drill task (hashable; fixes every shape). Units m, s, rad, N m.

    Attributes:
        n_steps: control steps per trial (1200: reach, a re-grasp, close and press fit).
        n_substeps: physics steps per control step (control period n_substeps * timestep).
        n_basis: basis functions of the movement DMPs.
        n_sensor_basis: basis functions of the sensor DMPs.
        n_plan: length of a forced plan (``TrialInput.plan``).
        window: L, samples compared with the initial signatures (thesis: 30).
        n_agree: consecutive identical selections before a switch (thesis: 10).
        start_progress: fraction of the movement from which the selector runs (thesis: 0.9).
        max_offset: clip (m) of the feedback-induced offset zeta / K of each axis.
        filter_time: time constant (s) of the first-order low-pass on the measured signals.
        reach: approach travel of the reach: the palm presses the trigger ~5 mm (placement
            +-5 mm).
        lateral: sideways travel of a re-grasp (the side contact of the reach pushes the drill
            out by ~2 mm, so 6.7 cm for the 6.5 cm locations).
        retreat: back-off of a re-grasp, so the fingertips clear the handle before moving
            sideways.
        far: travel of the approach-further skill.
        back: travel of the back-off skill (the "near" drill stands 2 cm closer).
        press: travel of the press beyond the reach: palm against the handle, trigger fully in.
        t_reach, t_regrasp, t_approach, t_back, t_close, t_press: skill durations.
        finger_close: proximal finger target of close and press (rad), reached at 60 % of the
            skill.
        finger_torque: knuckle torque set points of close and press (f3 opposes f1 and f2).
        compliance: K1 K2 / K per hand axis (lateral, up, approach), m/N (module docstring).
        finger_compliance: K1 K2 / K of the knuckle rows of Eq. (5.4), rad of finger set point
            per N m of knuckle-torque error (module docstring).
        max_finger_offset: clip (rad) of the finger set-point offset.
        demo_dt: sampling period of the scripted demonstrations (= the control period).
        locations: drill offsets (approach, lateral) of L0..L4 in the world frame.
        placement_noise: half-widths of the uniform placement noise (approach, lateral).
        yaw_noise: half-width of the uniform drill yaw.
        move_at: time into the reach at which a moved trial's drill is displaced by hand.
        reset_locations: locations ``reset`` draws from (uniformly).
        outcome_steps: the last steps over which the outcome is judged.
        failure_cost: terminal cost of a trial that did not succeed (module docstring).
    """

    n_steps: int = 1200
    n_substeps: int = 2
    n_basis: int = 15
    n_sensor_basis: int = 20
    n_plan: int = 5
    window: int = 30
    n_agree: int = 10
    start_progress: float = 0.9
    max_offset: float = 0.01
    filter_time: float = 0.02
    reach: float = 0.171
    lateral: float = 0.067
    retreat: float = 0.14
    far: float = 0.05
    back: float = 0.02
    press: float = 0.012
    t_reach: float = 1.2
    t_regrasp: float = 1.6
    t_approach: float = 0.8
    t_back: float = 0.8
    t_close: float = 0.8
    t_press: float = 0.8
    finger_close: float = 0.45
    finger_torque: tuple[float, float, float] = (0.1, 0.1, 0.2)
    compliance: tuple[float, float, float] = (3e-4, 3e-4, 3e-4)
    finger_compliance: float = 2.0
    max_finger_offset: float = 0.3
    demo_dt: float = 0.004
    locations: tuple[tuple[float, float], ...] = (
        (0.0, 0.0),
        (0.0, 0.065),
        (0.0, -0.065),
        (0.05, 0.0),
        (-0.02, 0.0),
    )
    placement_noise: tuple[float, float] = (0.005, 0.004)
    yaw_noise: float = 0.05
    move_at: float = 0.6
    reset_locations: tuple[int, ...] = (0, 1, 2, 3, 4)
    outcome_steps: int = 25
    failure_cost: float = 1e4

    def __post_init__(self):
        for name in ("n_steps", "n_substeps", "n_basis", "n_sensor_basis", "n_plan", "window"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        if self.n_agree < 1 or not 0.0 <= self.start_progress <= 1.0:
            raise ValueError("n_agree must be >= 1 and start_progress in [0, 1]")
        if len(self.locations) != len(LOCATION_NAMES):
            raise ValueError(f"locations must hold {len(LOCATION_NAMES)} (x, y) offsets")
        if not self.reset_locations or not all(
            0 <= i < len(self.locations) for i in self.reset_locations
        ):
            raise ValueError(f"reset_locations must index locations, got {self.reset_locations}")
        if self.filter_time <= 0 or self.demo_dt <= 0 or self.outcome_steps < 1:
            raise ValueError("filter_time, demo_dt and outcome_steps must be positive")

    @property
    def movement(self) -> dmp.DMPConfig:
        return dmp.DMPConfig(3, n_basis=self.n_basis)

    @property
    def sensor(self) -> dmp.DMPConfig:
        return dmp.DMPConfig(N_SIGNALS, n_basis=self.n_sensor_basis)

    @property
    def controller(self) -> ControllerConfig:
        """Cartesian arm, knuckle-torque PI released at zero set points, no force loop."""
        return ControllerConfig(arm="cartesian", release=True, n_substeps=self.n_substeps)

    def selector(self, criterion: str) -> SelectorConfig:
        return SelectorConfig(self.n_agree, self.start_progress, criterion)


def default_config() -> DrillConfig:
    """The experiment's task (both its ``--quick`` and full modes: they differ only in how many
    evaluation batches they run, an experiment setting)."""
    return DrillConfig()


def quick_config(n_steps: int = 3) -> DrillConfig:
    """Smoke-test preset: the same task for a few control steps (protocol checks; the skills do
    not finish, nothing is switched on)."""
    return DrillConfig(n_steps=n_steps)


def control_dt(config: DrillConfig, model: DrillModel) -> float:
    """Control period (s)."""
    return config.controller.dt(model.spec)


class SkillLibrary(NamedTuple):
    """K ASMs stacked along axis 0 (runtime data: changing a skill does not recompile).

    Attributes:
        weights: [K, 3, n_basis] movement DMP weights (start-frame coordinates).
        goal: [K, 3] movement goal in the start frame (the start is the origin).
        tau: [K] movement durations (s); the sensor DMP runs with the same tau.
        n_run: [K] int32 control steps a skill runs when switched by the clock (default and
            forced modes; >= tau / dt so the movement has finished).
        fingers: [K, 3] proximal finger targets reached at 60 % of the skill (rad).
        finger_torque: [K, 3] knuckle torque set points without sensor feedback (N m).
        gain: [K, 3] compliance K1 K2 / K of Eq. (5.4) per hand axis (m/N): offset per newton
            of force error.
        finger_gain: [K, 3] compliance of the knuckle rows of Eq. (5.4) (rad per N m): finger
            set-point offset per N m of knuckle-torque error.
        sensor_weights: [K, S, n_sensor_basis], sensor_start, sensor_goal: [K, S] sensor DMPs.
        sig_mean, sig_std: [K, L, S] initial sensor signatures.
        successors: [K, K] bool, successors[k, j]: j may follow k.
        default_next: [K] int32 default successor (-1: terminal skill).
    """

    weights: jax.Array
    goal: jax.Array
    tau: jax.Array
    n_run: jax.Array
    fingers: jax.Array
    finger_torque: jax.Array
    gain: jax.Array
    finger_gain: jax.Array
    sensor_weights: jax.Array
    sensor_start: jax.Array
    sensor_goal: jax.Array
    sig_mean: jax.Array
    sig_std: jax.Array
    successors: jax.Array
    default_next: jax.Array


class TrialInput(NamedTuple):
    """Settings of one trial (leading [B] axis in ``run_trials``).

    Attributes:
        mode: [] int32, one of ``MODE_*``.
        plan: [n_plan] int32 skills of a forced plan (-1 pads; plan[0] is the first skill).
        feedback: [] float, 1 with the sensor feedback of Eq. (5.4)/(5.10), 0 without
            (demonstrations: zeta = 0, fixed finger torque set points).
        move_step: [] int32 control step at which the drill is moved (-1: never).
        move_offset: [2] planar displacement (m) of the drill at ``move_step``.
    """

    mode: jax.Array
    plan: jax.Array
    feedback: jax.Array
    move_step: jax.Array
    move_offset: jax.Array


class DrillParams(NamedTuple):
    """What ``rollout`` executes: the ``SkillLibrary`` and the ``TrialInput``."""

    library: SkillLibrary
    trial: TrialInput


class DrillPlan(NamedTuple):
    """``Trace.plan``, per control step [T, ...].

    Attributes:
        predicted: [T, S] sensor DMP prediction F_des at that step.
        skill: [T] int32 skill executed.
        skill_step: [T] int32 steps since the skill started.
        zeta: [T, 3] feedback term / K (m, hand frame) added to the movement DMP.
        finger_offset: [T, 3] knuckle rows of the feedback term (rad) added to the finger
            set points.
        desired: [T, 3] desired grasp-site position (world).
        choice_likelihood, choice_distance: [T] int32 candidate each selector picked at this
            step (-1 before the selector ran in the current skill).
        switched: [T] bool, a switch happened after this step.
    """

    predicted: jax.Array
    skill: jax.Array
    skill_step: jax.Array
    zeta: jax.Array
    finger_offset: jax.Array
    desired: jax.Array
    choice_likelihood: jax.Array
    choice_distance: jax.Array
    switched: jax.Array


class DrillWorld(NamedTuple):
    """``Trace.world``: drill_pos [T, 3], drill_quat [T, 4] (world), trigger [T] travel (m)."""

    drill_pos: jax.Array
    drill_quat: jax.Array
    trigger: jax.Array


class DrillSensors(NamedTuple):
    """``Trace.sensors``: signals [T, S] (module doc, low-pass filtered, read before the step's
    command), ee_pos [T, 3] grasp-site position, fingers [T, 3] proximal joint angles (rad)."""

    signals: jax.Array
    ee_pos: jax.Array
    fingers: jax.Array


class DrillOutcome(NamedTuple):
    """Outcome of one trial (``outcome``; [B] leaves from ``run_trials``).

    Attributes:
        success: [] bool, pressed & grasp & upright & not diverged.
        pressed: [] bool, trigger beyond ``TRIGGER_ON`` over the last ``outcome_steps``.
        grasp: [] bool, fingers stopped by the handle and the palm in contact.
        upright: [] bool, drill tilt < 0.2 rad at the end.
        diverged: [] bool.
        trigger: [] smallest trigger travel of the last steps (m).
        tilt: [] final drill tilt (rad).
        first_choice: [] int32 skill chosen at the first switch (-1: no switch).
        pick_likelihood, pick_distance: [] int32 candidate each selector picked at that switch.
    """

    success: jax.Array
    pressed: jax.Array
    grasp: jax.Array
    upright: jax.Array
    diverged: jax.Array
    trigger: jax.Array
    tilt: jax.Array
    first_choice: jax.Array
    pick_likelihood: jax.Array
    pick_distance: jax.Array


class StartFrame(NamedTuple):
    """What a trial keeps from its reset state: origin [3] and axes rot [3, 3] of the first
    movement's start frame (grasp site, hand frame), the held hand orientation quat [4], the
    nullspace posture q_post [7] of Eq. (5.7), and the keyframe's ctrl [nu]."""

    origin: jax.Array
    rot: jax.Array
    quat: jax.Array
    q_post: jax.Array
    ctrl: jax.Array


class SequenceState(NamedTuple):
    """Carry of the trial's ``lax.scan`` (one environment).

    Attributes:
        sim: ``SimState``.
        controller: ``ControllerState`` (arm integrators, knuckle-torque integral).
        skill: [] int32 current skill; t: [] its steps so far; seg: [] its index in the
            sequence.
        origin: [3] world origin of the current start frame.
        move: ``DMPState`` [3] of the movement; sense: ``DMPState`` [S] of the prediction.
        sense_start: [S] start of the current sensor DMP.
        finger_start: [3] finger targets at the skill's onset.
        sel_l, sel_d: ``SelectorState`` of the likelihood and distance selectors.
        window: [L, S] last measured samples; filtered: [S] low-pass state.
    """

    sim: SimState
    controller: ControllerState
    skill: jax.Array
    t: jax.Array
    seg: jax.Array
    origin: jax.Array
    move: dmp.DMPState
    sense: dmp.DMPState
    sense_start: jax.Array
    finger_start: jax.Array
    sel_l: SelectorState
    sel_d: SelectorState
    window: jax.Array
    filtered: jax.Array


# ---------------------------------------------------------------------------------------------
# Protocol: load, reset, randomize
# ---------------------------------------------------------------------------------------------


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class DrillModel:
    """The traced model of the drill task (a pytree; ``spec`` static).

    Attributes:
        spec: ``SceneSpec`` of the drill scene (static).
        mjx: ``mjx.Model`` (batched by ``randomize``).
        home: ``mjx.Data`` of the home keyframe, evaluated once by native MuJoCo
            (``mj_forward``): ``place`` moves the drill in it and recomputes only the kinematics.
    """

    spec: SceneSpec = dataclasses.field(metadata=dict(static=True))
    mjx: mjx.Model
    home: mjx.Data


def load(config: DrillConfig) -> tuple[mujoco.MjModel, DrillModel]:
    """``(mj_model, DrillModel)`` of the drill scene."""
    if not isinstance(config, DrillConfig):
        raise ValueError(f"config must be a DrillConfig, got {type(config).__qualname__}")
    spec, mj_model = load_scene("drill")
    home = _mjx.put_data(mj_model, home_mj_data(spec, mj_model))
    return mj_model, DrillModel(spec, put_model(mj_model), home)


def _placed_qpos(spec: SceneSpec, qpos, offset, yaw):
    """qpos with the drill shifted by ``offset`` [2] and turned to ``yaw`` (absolute)."""
    xp = jnp if isinstance(qpos, jax.Array) else np
    adr = spec.object_qpos[0]
    quat = xp.stack([xp.cos(yaw / 2), 0.0 * yaw, 0.0 * yaw, xp.sin(yaw / 2)])
    if xp is np:
        qpos = qpos.copy()
        qpos[adr : adr + 2] += offset
        qpos[adr + 3 : adr + 7] = quat
        return qpos
    return qpos.at[adr : adr + 2].add(offset).at[adr + 3 : adr + 7].set(quat)


def place(config: DrillConfig, model: DrillModel, offset, yaw) -> SimState:
    """One environment at the home keyframe with the drill at ``offset`` [2] (world x, y; m) and
    yaw ``yaw`` [] (rad), at rest (traced; vmap it).

    Only the kinematics are recomputed (``mjx.kinematics``, a fraction of ``mjx.forward``'s
    compile time): at home the hand does not touch the drill, so every other quantity the first
    control step reads (wrist F/T, knuckle torques, pads, the trigger) is the home state's, and
    the physics step recomputes the rest from qpos and qvel. The state equals ``native_states``
    (full ``mj_forward``) to float32 precision (tested).
    """
    spec, data = model.spec, model.home
    dtype = data.qpos.dtype
    qpos = _placed_qpos(spec, data.qpos, jnp.asarray(offset, dtype), jnp.asarray(yaw, dtype))
    with jax.numpy_rank_promotion("allow"):  # MJX relies on NumPy-style rank promotion
        data = mjx.kinematics(model.mjx, data.replace(qpos=qpos, qvel=jnp.zeros_like(data.qvel)))
    return SimState(data=data, diverged=jnp.zeros((), bool))


def reset(config: DrillConfig, model: DrillModel, key: jax.Array) -> SimState:
    """The drill around a location drawn from ``config.reset_locations``: uniform placement noise
    (``placement_noise`` along the approach and laterally) and yaw (``yaw_noise``)."""
    k_loc, k_pos, k_yaw = jax.random.split(key, 3)
    locations = jnp.asarray(config.locations, jnp.float32)[np.asarray(config.reset_locations)]
    loc = locations[jax.random.randint(k_loc, (), 0, len(config.reset_locations))]
    noise = jax.random.uniform(k_pos, (2,), jnp.float32, -1.0, 1.0)
    offset = loc + noise * jnp.asarray(config.placement_noise, jnp.float32)
    yaw = jax.random.uniform(k_yaw, (), jnp.float32, -1.0, 1.0) * config.yaw_noise
    return place(config, model, offset, yaw)


def randomize(config: DrillConfig, model: DrillModel, keys: jax.Array):
    """Per-trial drill friction and mass (``sim.randomize``): ``(batched model, in_axes)``."""
    batched, in_axes = _randomize(model.spec, model.mjx, keys)
    return DrillModel(model.spec, batched, model.home), DrillModel(model.spec, in_axes, None)


# ---------------------------------------------------------------------------------------------
# One control step, as top-level pieces
# ---------------------------------------------------------------------------------------------


def signals_of(sens) -> jax.Array:
    """[S] signals of the module doc from ``read_sensors``: contact wrench in the drill frame
    (Sec. 5.5.4, ``wrench_in_frame``), knuckle torques, pads (unfiltered)."""
    wrench = wrench_in_frame(sens.contact_wrench_world, sens.object_quat[0])
    return jnp.concatenate([wrench, sens.finger_torque, sens.finger_pressure])


def feedback_offset(force_hand, force_des_hand, gain, max_offset):
    """zeta / K [3] of Eq. (5.4) with J = I (Sec. 5.4.5): gain * (F - F_des), clipped.

    Args:
        force_hand: [3] measured contact force on the robot, hand frame (N).
        force_des_hand: [3] predicted force, hand frame (N).
        gain: [3] compliance K1 K2 / K (m/N); the DMP's steady state moves by this offset.
        max_offset: clip (m).
    """
    zeta = dmp.sensor_feedback(force_hand, force_des_hand, gain, jnp.ones_like(gain))
    return jnp.clip(zeta, -max_offset, max_offset)


def hand_frame_signals(signals, rot_hand, rot_drill):
    """[9] generalised forces on the robot of Eq. (5.4) from the [S] signals: contact force and
    torque in the hand frame, then the knuckle torques as torques on the fingers in their
    closing direction (-knuckle: the sensors read + when a finger squeezes, so the object
    pushes it open)."""
    to_hand = rot_hand.T @ rot_drill
    return jnp.concatenate([to_hand @ signals[:3], to_hand @ signals[3:6], -signals[KNUCKLES]])


def feedback_terms(measured, predicted, gain, finger_gain, max_offset, max_finger_offset):
    """Eq. (5.4) over the 9 sensor rows, zeta / K = K1 J^T K2 (F - F_des), J = I (9 x 9,
    Sec. 5.4.5: the DMPs are in the hand frame and the fingers' set points in joint space).

    Args:
        measured, predicted: [9] ``hand_frame_signals`` of the measured and predicted signals.
        gain: [3] position compliance (m/N) of the force rows.
        finger_gain: [3] finger compliance (rad / N m) of the knuckle rows.
        max_offset, max_finger_offset: clips (m, rad).

    Returns:
        ``(position offset [3] m, hand frame; finger set-point offset [3] rad)``. The torque rows
        have K1 = 0: the hand orientation is held (module docstring, simplifications).
    """
    zeros = jnp.zeros(3, gain.dtype)
    k1 = jnp.diag(jnp.concatenate([gain, zeros, finger_gain]))
    zeta = dmp.sensor_feedback(measured, predicted, k1, jnp.ones(9, gain.dtype))
    return (
        jnp.clip(zeta[:3], -max_offset, max_offset),
        jnp.clip(zeta[6:9], -max_finger_offset, max_finger_offset),
    )


def filter_signals(config: DrillConfig, dt, filtered, raw, step_index):
    """[S] first-order low-pass of the raw signals (time constant ``filter_time``).

    The reset state's F/T reading (MuJoCo's forward on the nominal model) is not a measurement
    of this trial: at step 0 the filter, which starts from zero, skips it.
    """
    raw = jnp.where(step_index == 0, jnp.zeros_like(raw), raw)
    return filtered + (dt / config.filter_time) * (raw - filtered)


def move_drill(spec: SceneSpec, data: mjx.Data, trial: TrialInput, step_index) -> mjx.Data:
    """The drill moved by hand (Sec. 5.4.5, "moved mid-way"): at ``trial.move_step`` a planar
    jump by ``trial.move_offset``, the drill at rest afterwards."""
    adr, dof = spec.object_qpos[0], spec.object_dof[0]
    moved = step_index == trial.move_step
    shift = jnp.where(moved, trial.move_offset, jnp.zeros_like(trial.move_offset))
    qpos = data.qpos.at[adr : adr + 2].add(shift)
    qvel = data.qvel.at[dof : dof + 6].multiply(jnp.where(moved, 0.0, 1.0))
    return data.replace(qpos=qpos, qvel=qvel)


def finger_plan(library, skill, t, finger_start, dt):
    """[3] planned proximal finger angles at step ``t`` of ``skill``: minimum jerk from the
    onset's plan ``finger_start`` to the skill's targets, reached at 60 % of the skill."""
    dtype = finger_start.dtype
    progress = t.astype(dtype) * dt / library.tau[skill]
    return finger_start + (library.fingers[skill] - finger_start) * min_jerk(progress / 0.6)


def finger_reference(config, library, trial, skill, t, finger_start, predicted, dt, offset=None):
    """``FingerReference`` of Eq. (5.10) at step ``t`` of ``skill``.

    Positions: ``finger_plan`` plus the knuckle rows ``offset`` [3] of the feedback (Eq. 5.4,
    ``feedback_terms``; default none), kept within the joint range (>= 0). Knuckle-torque set
    points: the demonstrated ones, raised to the predicted knuckle torques with feedback (module
    docstring); none while the fingers are meant to be open.
    """
    dtype = finger_start.dtype
    target = finger_plan(library, skill, t, finger_start, dt)
    if offset is not None:
        target = jnp.maximum(target + offset, 0.0)
    torque = jnp.maximum(
        library.finger_torque[skill], trial.feedback * jnp.maximum(predicted[KNUCKLES], 0.0)
    )
    torque = jnp.where(library.fingers[skill] > 0.05, torque, 0.0)
    zeros = jnp.zeros(3, dtype)
    return FingerReference(target, qd=zeros, torque=torque, spread=jnp.zeros((), dtype))


def _select(cond, a, b):
    return jax.tree.map(lambda x, y: jnp.where(cond, x, y), a, b)


def decide_switch(config, lib, trial, skill, t, seg, progress, window, sel_l, sel_d):
    """Whether to leave the current skill after this control step, and for which (Sec. 5.4.4).

    Both selectors (likelihood of Eq. 5.11, squared Euclidean distance) advance on the window
    over the valid successors of ``skill``; ``trial.mode`` decides which one acts (default and
    forced modes switch by the clock, after ``lib.n_run[skill]`` steps). Terminal skills
    (``default_next == -1``) never switch. Pure and jittable.

    Args:
        config: static ``DrillConfig``.
        lib: ``SkillLibrary``.
        trial: ``TrialInput`` of one trial.
        skill: [] int32 current skill.
        t: [] int32 steps executed in the current skill, including this one.
        seg: [] int32 index of the current skill in the trial's sequence.
        progress: [] movement progress of the current skill (``phase_progress``).
        window: [L, S] the last L measured samples, oldest first.
        sel_l, sel_d: ``SelectorState`` of the likelihood and distance selectors.

    Returns:
        (switch [] bool, target [] int32 (= skill when not switching), sel_l, sel_d).
    """
    signatures = Signatures(lib.sig_mean, lib.sig_std)
    has_next = lib.default_next[skill] >= 0
    valid = lib.successors[skill]
    valid = jnp.where(has_next, valid, jnp.ones_like(valid))  # terminal: never acted on
    sel_l = selector_step(config.selector("likelihood"), sel_l, signatures, window, progress, valid)
    sel_d = selector_step(config.selector("distance"), sel_d, signatures, window, progress, valid)
    clock = t >= lib.n_run[skill]
    plan_next = trial.plan[jnp.minimum(seg + 1, config.n_plan - 1)]
    plan_next = jnp.where(seg + 1 < config.n_plan, plan_next, -1)
    mode = trial.mode
    modes = [mode == MODE_DEFAULT, mode == MODE_LIKELIHOOD, mode == MODE_DISTANCE]
    switch = jnp.select(modes, [clock, sel_l.switch, sel_d.switch], clock & (plan_next >= 0))
    switch = switch & has_next
    target = jnp.select(
        modes, [lib.default_next[skill], sel_l.target, sel_d.target], plan_next
    ).astype(jnp.int32)
    return switch, jnp.where(switch, target, skill).astype(jnp.int32), sel_l, sel_d


def _movement_params(lib: SkillLibrary, k) -> dmp.DMPParams:
    return dmp.DMPParams(lib.weights[k], jnp.zeros(3, lib.goal.dtype), lib.goal[k], lib.tau[k])


def _sensor_params(lib: SkillLibrary, k, start) -> dmp.DMPParams:
    return dmp.DMPParams(lib.sensor_weights[k], start, lib.sensor_goal[k], lib.tau[k])


def switch_skill(config, lib, target, origin, rot0, move, sense):
    """States of skill ``target`` taking over from the current ones (Sec. 3.4 and 5.4.2).

    The movement DMP of ``target`` starts at the current desired position with the current
    velocity (``dmp.continue_state``), in a new start frame whose origin is that position; its
    sensor DMP starts at the current prediction with its rate (``asm.switch_sensor_dmp``), so
    F_des, and with it zeta of Eq. (5.4) for a continuous measurement, does not jump.

    Args:
        config: static ``DrillConfig``.
        lib: ``SkillLibrary``.
        target: [] int32 next skill.
        origin: [3] world origin of the current start frame.
        rot0: [3, 3] start-frame axes in the world (hand frame at reset).
        move: ``DMPState`` [3] of the current movement (start-frame coordinates).
        sense: ``DMPState`` [S] of the current sensor prediction.

    Returns:
        (origin [3], movement state, sensor state, sensor DMP start [S]) of ``target``.
    """
    zeros3 = jnp.zeros(3, move.pos.dtype)
    new_origin = origin + rot0 @ move.pos
    new_move = dmp.continue_state(
        config.movement, _movement_params(lib, target), move._replace(pos=zeros3)
    )
    sparams = _sensor_params(lib, target, lib.sensor_start[target])
    sparams, new_sense = switch_sensor_dmp(config.sensor, sparams, sense)
    return new_origin, new_move, new_sense, sparams.start


def start_frame(spec: SceneSpec, data: mjx.Data) -> StartFrame:
    """``StartFrame`` of a trial from its reset data."""
    return StartFrame(
        origin=data.site_xpos[spec.grasp_site],
        rot=data.site_xmat[spec.grasp_site],
        quat=control.end_effector_pose(spec, data)[1],
        q_post=data.qpos[np.asarray(spec.arm_qpos)],
        ctrl=data.ctrl,
    )


def init_sequence(config: DrillConfig, spec: SceneSpec, state: SimState, params: DrillParams):
    """``SequenceState`` at the onset of the trial's first skill ``trial.plan[0]``."""
    lib, trial = params
    data = state.data
    dtype = data.qpos.dtype
    k0 = trial.plan[0]
    return SequenceState(
        sim=state,
        controller=init_controller(spec, data),
        skill=jnp.asarray(k0, jnp.int32),
        t=jnp.zeros((), jnp.int32),
        seg=jnp.zeros((), jnp.int32),
        origin=data.site_xpos[spec.grasp_site],
        move=dmp.init_state(config.movement, _movement_params(lib, k0)),
        sense=dmp.init_state(config.sensor, _sensor_params(lib, k0, lib.sensor_start[k0])),
        sense_start=lib.sensor_start[k0],
        finger_start=data.qpos[np.asarray(spec.finger_qpos)],
        sel_l=init_selector(),
        sel_d=init_selector(),
        window=jnp.zeros((config.window, N_SIGNALS), dtype),
        filtered=jnp.zeros(N_SIGNALS, dtype),
    )


def control_step(
    config: DrillConfig,
    spec: SceneSpec,
    model: mjx.Model,
    frame: StartFrame,
    gains: ControllerGains,
    params: DrillParams,
    carry: SequenceState,
    step_index,
):
    """One control step of a trial: sense, feedback (Eq. 5.4-5.5), controller, selection.

    Returns:
        ``(SequenceState, (DrillPlan, DrillWorld, DrillSensors, diverged [], qpos [nq]))`` of
        this step.
    """
    lib, trial = params
    c = carry
    mcfg, scfg = config.movement, config.sensor
    dt = config.controller.dt(spec)
    data = move_drill(spec, c.sim.data, trial, step_index)
    sim_state = c.sim._replace(data=data)
    k = c.skill

    sens = read_sensors(spec, model, data)
    drill_quat = sens.object_quat[0]
    signals = filter_signals(config, dt, c.filtered, signals_of(sens), step_index)
    window = push_window(c.window, signals)
    predicted = c.sense.pos
    # Feedback of Eq. (5.4), J = I (9 x 9): the wrist rows (drill frame rotated into the hand
    # frame) adapt the movement DMP, the knuckle rows the finger set points (Sec. 5.4.5).
    rot_hand, rot_drill = data.site_xmat[spec.grasp_site], quat_to_mat(drill_quat)
    offset, finger_offset = feedback_terms(
        hand_frame_signals(signals, rot_hand, rot_drill),
        hand_frame_signals(predicted, rot_hand, rot_drill),
        lib.gain[k],
        lib.finger_gain[k],
        config.max_offset,
        config.max_finger_offset,
    )
    offset, finger_offset = trial.feedback * offset, trial.feedback * finger_offset
    zeta = mcfg.K * offset  # in the units of K (g - x), added to tau * vdot (Eq. 5.5)
    move_new = dmp.step(mcfg, _movement_params(lib, k), c.move, dt, coupling=lambda p, v, s: zeta)
    sense_new = sensor_step(scfg, _sensor_params(lib, k, c.sense_start), c.sense, dt)

    x_des = c.origin + frame.rot @ c.move.pos
    xd_des = frame.rot @ (c.move.vel / c.move.tau)
    fingers = finger_reference(
        config, lib, trial, k, c.t, c.finger_start, predicted, dt, finger_offset
    )
    command = Command(
        arm=control.ArmReference(x_des, xd_des, frame.quat, jnp.zeros(3, x_des.dtype)),
        q_post=frame.q_post,
        fingers=fingers,
        ctrl=frame.ctrl,
    )
    sim_new, ctrl_state, _ = controller_step(
        spec, config.controller, model, sim_state, c.controller, command, gains, sensors=sens
    )

    # Online selection among the valid successors (Sec. 5.4.4).
    progress = phase_progress(c.move.phase, mcfg.s_min)
    t_new = c.t + 1
    switch, target, sel_l, sel_d = decide_switch(
        config, lib, trial, k, t_new, c.seg, progress, window, c.sel_l, c.sel_d
    )
    # Switch: movement from the adapted desired state, sensor DMP from the prediction.
    origin_sw, move_sw, sense_sw, sense_start_sw = switch_skill(
        config, lib, target, c.origin, frame.rot, move_new, sense_new
    )
    new = SequenceState(
        sim=sim_new,
        controller=ctrl_state,
        skill=target,
        t=jnp.where(switch, 0, t_new).astype(jnp.int32),
        seg=jnp.where(switch, c.seg + 1, c.seg).astype(jnp.int32),
        origin=jnp.where(switch, origin_sw, c.origin),
        move=_select(switch, move_sw, move_new),
        sense=_select(switch, sense_sw, sense_new),
        sense_start=jnp.where(switch, sense_start_sw, c.sense_start),
        finger_start=jnp.where(
            switch, finger_plan(lib, k, c.t, c.finger_start, dt), c.finger_start
        ),
        sel_l=_select(switch, init_selector(), sel_l),
        sel_d=_select(switch, init_selector(), sel_d),
        window=window,
        filtered=signals,
    )
    active = progress >= config.start_progress
    plan = DrillPlan(
        predicted=predicted,
        skill=k,
        skill_step=c.t,
        zeta=offset,
        finger_offset=finger_offset,
        desired=x_des,
        choice_likelihood=jnp.where(active, sel_l.candidate, -1),
        choice_distance=jnp.where(active, sel_d.candidate, -1),
        switched=switch,
    )
    world = DrillWorld(
        drill_pos=sens.object_pos[0],
        drill_quat=drill_quat,
        trigger=data.sensordata[sensor_slice(spec, "drill_trigger")][0],
    )
    sensors = DrillSensors(
        signals=signals, ee_pos=sens.ee_pos, fingers=data.qpos[np.asarray(spec.finger_qpos)]
    )
    return new, (plan, world, sensors, sim_new.diverged, sim_new.data.qpos)


# ---------------------------------------------------------------------------------------------
# Protocol: rollout, cost, outcome, demonstration
# ---------------------------------------------------------------------------------------------


def rollout(config: DrillConfig, model: DrillModel, state: SimState, params: DrillParams) -> Trace:
    """One trial of the sequenced drill task (pure; jit and vmap it).

    Args:
        config: static ``DrillConfig``.
        model: ``DrillModel`` of the drill scene (one, possibly randomised, instance).
        state: ``SimState`` from ``reset`` / ``place`` / ``native_states``.
        params: ``DrillParams``.

    Returns:
        ``Trace`` with ``DrillPlan``, ``DrillWorld`` and ``DrillSensors`` leaves [n_steps, ...].
    """
    spec, m = model.spec, model.mjx
    frame = start_frame(spec, state.data)
    gains = default_gains(state.data.qpos.dtype)
    carry0 = init_sequence(config, spec, state, params)

    def body(carry, step_index):
        return control_step(config, spec, m, frame, gains, params, carry, step_index)

    _, (plan, world, sensors, diverged, qpos) = jax.lax.scan(
        body, carry0, jnp.arange(config.n_steps)
    )
    return Trace(plan, world, sensors, ~diverged, diverged[-1], qpos)


def outcome(config: DrillConfig, model, trace: Trace) -> DrillOutcome:
    """``DrillOutcome`` of one trial (module docstring).

    The grasp is the proximal links stopped by the handle (the distal links pass behind the
    2.2 cm handle without touching it, so knuckle torques stay near zero): finger 3 and finger
    1 or 2 held below ``FREE_CLOSE`` while commanded closed, and the palm in contact.
    """
    last = slice(-config.outcome_steps, None)
    world, sensors, plan = trace.world, trace.sensors, trace.plan
    trigger = jnp.min(world.trigger[last])
    drill_tilt = tilt(world.drill_quat[-1])
    fingers = jnp.max(sensors.fingers[last], axis=0)
    palm = jnp.mean(sensors.signals[last, PALM])
    grasp = (
        (fingers[2] < FREE_CLOSE)
        & (jnp.minimum(fingers[0], fingers[1]) < FREE_CLOSE)
        & (jnp.min(fingers) > 0.1)
        & (palm > 0.5)
    )
    upright = drill_tilt < 0.2
    pressed = trigger > TRIGGER_ON
    diverged = jnp.asarray(trace.diverged)
    # The first decision after the reach: the skill taken at the first switch and the picks.
    switched = plan.switched
    any_switch = jnp.any(switched)
    t = jnp.argmax(switched)
    n = switched.shape[0]

    def at_switch(x, index):
        return jnp.where(any_switch, x[index], -1).astype(jnp.int32)

    return DrillOutcome(
        success=pressed & grasp & upright & ~diverged,
        pressed=pressed,
        grasp=grasp,
        upright=upright,
        diverged=diverged,
        trigger=trigger,
        tilt=drill_tilt,
        first_choice=at_switch(plan.skill, jnp.minimum(t + 1, n - 1)),
        pick_likelihood=at_switch(plan.choice_likelihood, t),
        pick_distance=at_switch(plan.choice_distance, t),
    )


def cost(config: DrillConfig, model, trace: Trace):
    """Per-step cost [T] and validity [] (module docstring).

    cost_t = mean_s ((x_ts - F_des_ts) / MIN_STD_s)^2 / T, plus ``failure_cost`` at the last
    step when the trial did not succeed; valid when not diverged and every cost is finite.
    """
    z = (trace.sensors.signals - trace.plan.predicted) / jnp.asarray(MIN_STD)[None, :]
    costs = jnp.mean(z * z, axis=-1) / z.shape[0]
    failed = ~outcome(config, model, trace).success
    costs = costs.at[-1].add(jnp.where(failed, config.failure_cost, 0.0))
    return costs, ~jnp.asarray(trace.diverged) & jnp.all(jnp.isfinite(costs))


def demo_paths(config: DrillConfig) -> tuple[np.ndarray, ...]:
    """Scripted demonstrations [n, 3] of the K skills in the start frame (hand axes: lateral,
    up, approach), sampled every ``demo_dt``: minimum-jerk reach, re-grasps (retreat, sideways,
    re-approach), approach further, back off, close (no movement) and press."""
    c = config

    def grid(t):
        return np.linspace(0.0, 1.0, int(round(t / c.demo_dt)) + 1)

    u = grid(c.t_reach)
    reach = np.stack([0 * u, 0 * u, c.reach * min_jerk(u)], 1)

    def regrasp(sign):
        u = grid(c.t_regrasp)
        back = -c.retreat * min_jerk(u / 0.35) + c.retreat * min_jerk((u - 0.65) / 0.35)
        side = sign * c.lateral * min_jerk((u - 0.3) / 0.4)
        return np.stack([side, 0 * u, back], 1)

    u = grid(c.t_approach)
    approach = np.stack([0 * u, 0 * u, c.far * min_jerk(u)], 1)
    u = grid(c.t_back)
    back = np.stack([0 * u, 0 * u, -c.back * min_jerk(u)], 1)
    close = np.zeros((len(grid(c.t_close)), 3))
    u = grid(c.t_press)
    press = np.stack([0 * u, 0 * u, c.press * min_jerk(u)], 1)
    return reach, regrasp(1.0), regrasp(-1.0), approach, back, close, press


def skill_graph() -> tuple[np.ndarray, np.ndarray]:
    """successors [K, K] bool and default successor [K] int32 (-1: terminal).

    The reach may be followed by every corrective skill and close; a correction along one axis
    by the corrections along the other axis and close (one correction per axis: the locations,
    and the drills moved there, are misplaced along one axis, so a second sideways re-grasp
    would need a drill 13 cm off; modelling choice, see the module docstring)."""
    succ = np.zeros((N_SKILLS, N_SKILLS), bool)
    succ[REACH, [LEFT, RIGHT, APPROACH, BACK, CLOSE]] = True
    for k in (LEFT, RIGHT):
        succ[k, [APPROACH, BACK, CLOSE]] = True
    for k in (APPROACH, BACK):
        succ[k, [LEFT, RIGHT, CLOSE]] = True
    succ[CLOSE, PRESS] = True
    default = np.array([CLOSE, CLOSE, CLOSE, CLOSE, CLOSE, PRESS, -1], np.int32)
    return succ, default


def build_library(config: DrillConfig, dt: float) -> SkillLibrary:
    """Movement DMPs fitted (ridge) to ``demo_paths``; sensor parts empty (zero predictions,
    unit signatures) until ``step1_library`` / ``acquire`` fill them.

    Args:
        config: ``DrillConfig``.
        dt: control period (``control_dt``); ``n_run`` = round(tau / dt).
    """
    fits = [
        dmp.fit(config.movement, jnp.asarray(p, jnp.float32), config.demo_dt, method="ridge")
        for p in demo_paths(config)
    ]
    closing = [CLOSE, PRESS]
    fingers = np.zeros((N_SKILLS, 3), np.float32)
    fingers[closing] = config.finger_close
    ftorque = np.zeros((N_SKILLS, 3), np.float32)
    ftorque[closing] = config.finger_torque
    succ, default = skill_graph()
    s, ls = N_SIGNALS, config.window
    return SkillLibrary(
        weights=jnp.stack([p.weights for p in fits]),
        goal=jnp.stack([p.goal for p in fits]),
        tau=jnp.stack([jnp.asarray(p.tau, jnp.float32) for p in fits]),
        n_run=jnp.asarray([int(round(float(p.tau) / dt)) for p in fits], jnp.int32),
        fingers=jnp.asarray(fingers),
        finger_torque=jnp.asarray(ftorque),
        gain=jnp.asarray(np.tile(config.compliance, (N_SKILLS, 1)), jnp.float32),
        finger_gain=jnp.full((N_SKILLS, 3), config.finger_compliance, jnp.float32),
        sensor_weights=jnp.zeros((N_SKILLS, s, config.n_sensor_basis), jnp.float32),
        sensor_start=jnp.zeros((N_SKILLS, s), jnp.float32),
        sensor_goal=jnp.zeros((N_SKILLS, s), jnp.float32),
        sig_mean=jnp.zeros((N_SKILLS, ls, s), jnp.float32),
        sig_std=jnp.ones((N_SKILLS, ls, s), jnp.float32),
        successors=jnp.asarray(succ),
        default_next=jnp.asarray(default),
    )


def trial_inputs(config: DrillConfig, modes, plans, feedback, move_step, move_offset):
    """``TrialInput`` with a leading [B] axis from per-trial lists (plans padded with -1)."""
    b = len(modes)
    plan = -np.ones((b, config.n_plan), np.int32)
    for i, p in enumerate(plans):
        if not 1 <= len(p) <= config.n_plan:
            raise ValueError(f"plan {i} must hold 1..{config.n_plan} skills, got {p}")
        plan[i, : len(p)] = p
    return TrialInput(
        mode=jnp.asarray(modes, jnp.int32),
        plan=jnp.asarray(plan),
        feedback=jnp.asarray(feedback, jnp.float32),
        move_step=jnp.asarray(move_step, jnp.int32),
        move_offset=jnp.asarray(move_offset, jnp.float32),
    )


def demonstration(config: DrillConfig, model: DrillModel) -> Demonstration:
    """The scripted demonstrations (``demo_paths``) and the policy they give: the library of
    fitted movement DMPs (no sensor expectation yet) with the nominal plan forced open loop
    (zeta = 0), i.e. Fig. 5.12 step 1 at the nominal location."""
    library = build_library(config, control_dt(config, model))
    trial = trial_inputs(config, [MODE_FORCED], [PLANS[0]], [0.0], [-1], [[0.0, 0.0]])
    trial = jax.tree.map(lambda x: x[0], trial)
    return Demonstration(demo_paths(config), config.demo_dt, DrillParams(library, trial))


# ---------------------------------------------------------------------------------------------
# Batches of trials: placements, states, runs (the experiment's evaluation)
# ---------------------------------------------------------------------------------------------


class Placement(NamedTuple):
    """Drill placements of B trials (NumPy).

    Attributes:
        offset: [B, 2] drill offset at reset (m, world x along the approach, y lateral).
        yaw: [B] drill yaw at reset (rad).
        label: [B] int location index (the target location for moved trials).
        move: [B, 2] displacement applied at ``move_step`` (0 for static trials).
        moved: [B] bool, the drill is moved by hand while the arm reaches.
    """

    offset: np.ndarray
    yaw: np.ndarray
    label: np.ndarray
    move: np.ndarray
    moved: np.ndarray


def placements(config: DrillConfig, rng: np.random.Generator, locations, n_per, moved_to=()):
    """``Placement``: ``n_per`` static trials per location (uniform noise ``placement_noise``),
    then one moved trial per entry of ``moved_to``: the drill starts at the nominal place (with
    noise) and is moved to that location (with fresh noise) while the arm reaches."""
    loc_xy = np.asarray(config.locations)
    noise = np.asarray(config.placement_noise)
    loc = np.repeat(np.asarray(locations), n_per)
    n_static = len(loc)
    offs = loc_xy[loc] + rng.uniform(-1, 1, (n_static, 2)) * noise
    moved_loc = np.asarray(moved_to, int)
    m_start = rng.uniform(-1, 1, (len(moved_loc), 2)) * noise
    m_off = loc_xy[moved_loc] + rng.uniform(-1, 1, (len(moved_loc), 2)) * noise - m_start
    offs = np.concatenate([offs, m_start]).reshape(-1, 2)
    labels = np.concatenate([loc, moved_loc]).astype(int)
    move = np.concatenate([np.zeros((n_static, 2)), m_off]).reshape(-1, 2)
    moved = np.concatenate([np.zeros(n_static, bool), np.ones(len(moved_loc), bool)])
    yaw = rng.uniform(-1, 1, len(labels)) * config.yaw_noise
    return Placement(offs, yaw, labels, move, moved)


def native_states(model: DrillModel, mj_model: mujoco.MjModel, placement: Placement) -> SimState:
    """``SimState`` [B] at the home keyframe with the drills placed (``place`` for a batch).

    Native MuJoCo evaluates each reset state, which avoids compiling a vmapped ``mjx.forward``;
    the per-trial model randomisation (friction, masses) is ``randomize``.
    """
    spec = model.spec
    d = mujoco.MjData(mj_model)
    datas = []
    for off, psi in zip(np.asarray(placement.offset), np.asarray(placement.yaw)):
        mujoco.mj_resetDataKeyframe(mj_model, d, spec.home_key)
        d.qpos[:] = _placed_qpos(spec, d.qpos, off, psi)
        mujoco.mj_forward(mj_model, d)
        datas.append(_mjx.put_data(mj_model, d))
    data = jax.tree.map(lambda *x: jnp.stack(x), *datas)
    return SimState(data, jnp.zeros((len(datas),), bool))


def run_trials(config: DrillConfig, model: DrillModel, states, library, trials, in_axes=None):
    """B trials sharing one library, scored (``tasks.batch_rollouts`` with the library shared
    instead of batched; jit it with ``config`` static).

    Args:
        config: static ``DrillConfig``.
        model: ``DrillModel`` (batched with ``in_axes`` from ``randomize``, or shared: None).
        states: ``SimState`` [B] (``native_states`` or vmapped ``reset``/``place``).
        library: ``SkillLibrary`` shared by the trials.
        trials: ``TrialInput`` [B].
        in_axes: vmap axes of ``model``.

    Returns:
        ``tasks.Batch``: trace [B, T, ...], costs [B, T], valid [B], outcome (``DrillOutcome``
        [B]).
    """

    def one(m, s, trial):
        trace = rollout(config, m, s, DrillParams(library, trial))
        costs, valid = cost(config, m, trace)
        return trace, costs, valid, outcome(config, m, trace)

    return Batch(*jax.vmap(one, in_axes=(in_axes, 0, 0))(model, states, trials))


def move_step(config: DrillConfig, dt: float) -> int:
    """Control step at which a moved trial's drill is displaced (``move_at`` into the reach)."""
    return int(round(config.move_at / dt))


def batch_trials(config: DrillConfig, placement: Placement, modes, plans, feedback, dt: float):
    """``TrialInput`` [B] for ``placement``: moved trials displace the drill at ``move_step``."""
    steps = np.where(placement.moved, move_step(config, dt), -1)
    return trial_inputs(config, modes, plans, feedback, steps, placement.move)


def demonstration_batch(config: DrillConfig, rng, batch: int, dt: float):
    """Fig. 5.12 step 1: ``(Placement, TrialInput)``, rows 0-4 at the exact locations (the
    demonstrations), the other rows under placement noise; every row executes its location's
    plan, forced, without feedback (zeta = 0)."""
    p = placements(config, rng, range(len(LOCATION_NAMES)), batch // len(LOCATION_NAMES))
    n = len(LOCATION_NAMES)
    p.offset[:n], p.yaw[:n], p.label[:n] = np.asarray(config.locations), 0.0, np.arange(n)
    plans = [PLANS[i] for i in p.label]
    return p, batch_trials(config, p, np.full(batch, MODE_FORCED), plans, np.zeros(batch), dt)


def acquisition_batch(config: DrillConfig, rng, batch: int, dt: float):
    """Fig. 5.12 step 2: ``(Placement, TrialInput)``, varied placements around every location,
    each executing its location's plan, forced, with the sensor feedback."""
    p = placements(config, rng, range(len(LOCATION_NAMES)), batch // len(LOCATION_NAMES))
    plans = [PLANS[i] for i in p.label]
    return p, batch_trials(config, p, np.full(batch, MODE_FORCED), plans, np.ones(batch), dt)


def evaluation_batch(config: DrillConfig, rng, half: int, modes: tuple[str, str], dt: float):
    """The same placements twice, the first ``half`` rows in ``modes[0]``, the rest in
    ``modes[1]``: ``(half - 4) // 5`` static trials per location, the remaining rows moved to
    L1, L2, L3, L1, ...; every trial starts with the reach, with feedback."""
    n_static = (half - 4) // len(LOCATION_NAMES)
    moved_to = ([1, 2, 3] * half)[: half - len(LOCATION_NAMES) * n_static]  # left, right, far
    p = placements(config, rng, range(len(LOCATION_NAMES)), n_static, moved_to)
    p = Placement(*(np.concatenate([x, x]) for x in p))
    ids = np.repeat([MODES[modes[0]], MODES[modes[1]]], half)
    return p, batch_trials(config, p, ids, [(REACH,)] * (2 * half), np.ones(2 * half), dt)


def segment_traces(trace: Trace, skill: int, length: int, rows) -> np.ndarray:
    """[N, length, S] signals of the first execution of ``skill`` in each of ``rows`` of a
    batched (NumPy) trace; rows where it ran fewer than ``length`` steps are left out."""
    out = []
    for i in rows:
        idx = np.nonzero(np.asarray(trace.plan.skill[i]) == skill)[0]
        if len(idx) >= length and np.all(np.diff(idx[:length]) == 1):
            out.append(np.asarray(trace.sensors.signals[i, idx[0] : idx[0] + length]))
    return np.asarray(out)


def _demo_sensor_dmp(config, library, demo: Trace, k: int, dt: float) -> dmp.DMPParams:
    n = int(library.n_run[k])
    sig = segment_traces(demo, k, n, [DEMO_LOCATION[k]])
    if len(sig) == 0:
        raise RuntimeError(f"demonstration of {SKILL_NAMES[k]} did not run")
    return asm.fit_sensor_dmp(config.sensor, jnp.asarray(sig[0]), dt)


def step1_library(config: DrillConfig, library: SkillLibrary, demo: Trace, dt: float):
    """Library whose sensor DMPs are the demonstrations' (Fig. 5.12 step 1), for acquisition.

    ``demo`` is the batched trace of ``demonstration_batch`` (row i: the demonstration at
    location i)."""
    fits = [_demo_sensor_dmp(config, library, demo, k, dt) for k in range(N_SKILLS)]
    return library._replace(
        sensor_weights=jnp.stack([p.weights for p in fits]),
        sensor_start=jnp.stack([p.start for p in fits]),
        sensor_goal=jnp.stack([p.goal for p in fits]),
    )


def acquisition_rows(labels) -> dict[int, list[int]]:
    """Rows of an acquisition batch whose executions of each skill give its statistics: every
    row whose plan contains the skill, the reach from the nominal location only (its nominal
    expectation)."""
    labels = np.asarray(labels)
    rows = {k: [i for i in range(len(labels)) if k in PLANS[labels[i]]] for k in range(N_SKILLS)}
    rows[REACH] = [i for i in range(len(labels)) if labels[i] == 0]
    return rows


def acquire(config, library, demo: Trace, acq: Trace, labels, success, dt: float):
    """Fig. 5.12: sensor DMPs from the demonstrations (1), statistics of the successful varied
    executions (2), sensor DMPs re-fitted to the mean (3), and the initial signatures.

    Args:
        config: ``DrillConfig``.
        library: ``SkillLibrary`` (movement parts).
        demo: batched trace of ``demonstration_batch``.
        acq: batched trace of ``acquisition_batch``.
        labels: [B] locations of the acquisition rows.
        success: [B] bool success of the acquisition rows.
        dt: control period.

    Returns:
        ``(library with sensor DMPs and signatures, [SensorStatistics] per skill, [n] trials
        per skill)``.
    """
    rows_of = acquisition_rows(labels)
    success = np.asarray(success)
    fits, stats_all, counts = [], [], []
    for k in range(N_SKILLS):
        p1 = _demo_sensor_dmp(config, library, demo, k, dt)  # step 1
        p1 = p1._replace(tau=jnp.asarray(float(library.tau[k]), jnp.float32))
        rows = [r for r in rows_of[k] if success[r]]
        traces = segment_traces(acq, k, int(library.n_run[k]), rows)
        if len(traces) < 2:
            raise RuntimeError(f"skill {SKILL_NAMES[k]}: only {len(traces)} successful executions")
        stats = asm.gather_statistics(jnp.asarray(traces), min_std=jnp.asarray(MIN_STD))  # step 2
        fits.append((asm.update_sensor_dmp(config.sensor, p1, stats), stats))  # step 3
        stats_all.append(stats)
        counts.append(len(traces))
    sigs = [asm.initial_signature(stats, config.window) for _, stats in fits]
    library = library._replace(
        sensor_weights=jnp.stack([p.weights for p, _ in fits]),
        sensor_start=jnp.stack([p.start for p, _ in fits]),
        sensor_goal=jnp.stack([p.goal for p, _ in fits]),
        sig_mean=jnp.stack([s.mean for s in sigs]),
        sig_std=jnp.stack([s.std for s in sigs]),
    )
    return library, stats_all, counts


# ---------------------------------------------------------------------------------------------
# Analysis of batched outcomes (NumPy)
# ---------------------------------------------------------------------------------------------


def _rate(x):
    x = np.asarray(x, bool)
    return float(x.mean()) if x.size else None


def summarize(out: DrillOutcome, placement: Placement, costs=None) -> dict:
    """Success rates of a set of trials ([N] leaves), overall and per location (static trials)
    and for the moved ones, over the trials that did not diverge; with counts and parts, and
    the mean summed ``cost`` of those trials when ``costs`` [N, T] are given."""
    labels, moved = np.asarray(placement.label), np.asarray(placement.moved)
    diverged = np.asarray(out.diverged)
    valid = ~diverged
    ok = np.asarray(out.success) & valid
    names = LOCATION_NAMES
    per_loc = {names[i]: _rate(ok[(labels == i) & ~moved & valid]) for i in range(len(names))}
    per_loc["moved"] = _rate(ok[moved & valid])
    counts = {names[i]: int(((labels == i) & ~moved & valid).sum()) for i in range(len(names))}
    counts["moved"] = int((moved & valid).sum())
    return {
        "success_rate": _rate(ok[valid]),
        "n_trials": int(len(ok)),
        "n_diverged": int(diverged.sum()),
        "per_location": per_loc,
        "per_location_n": counts,
        "pressed": _rate(np.asarray(out.pressed)[valid]),
        "grasp": _rate(np.asarray(out.grasp)[valid]),
        "upright": _rate(np.asarray(out.upright)[valid]),
        **({} if costs is None else {"mean_cost": float(np.sum(costs, -1)[valid].mean())}),
    }


def selection_accuracy(out: DrillOutcome, placement: Placement) -> dict:
    """Fraction of first decisions (the candidate each criterion picked at the first switch
    after the reach) that match ``FIRST_DECISION`` of the trial's location, all and moved."""
    truth = np.asarray(FIRST_DECISION)[np.asarray(placement.label)]
    moved = np.asarray(placement.moved)
    hit_l = np.asarray(out.pick_likelihood) == truth
    hit_d = np.asarray(out.pick_distance) == truth
    return {
        "likelihood": _rate(hit_l),
        "distance": _rate(hit_d),
        "likelihood_moved": _rate(hit_l[moved]),
        "distance_moved": _rate(hit_d[moved]),
        "n": int(len(truth)),
    }


def prediction_jumps(trace: Trace, library: SkillLibrary) -> tuple[list[float], list[float]]:
    """Continuity of F_des (and so of zeta, Eq. 5.4) at the switches of a batched trace.

    Returns:
        ``(jumps, restarts)``: per switch the largest step of the predicted force [N] across
        it, and the jump a restart of the next sensor DMP from its stored start would make.
    """
    skill, switched = np.asarray(trace.plan.skill), np.asarray(trace.plan.switched)
    predicted = np.asarray(trace.plan.predicted)
    start = np.asarray(library.sensor_start)
    jumps, restarts = [], []
    for b in range(skill.shape[0]):
        for t in np.nonzero(switched[b])[0]:
            if t + 1 < skill.shape[1]:
                step = predicted[b, t + 1, :3] - predicted[b, t, :3]
                jumps.append(float(np.abs(step).max()))
                nxt = skill[b, t + 1]
                restarts.append(float(np.abs(start[nxt, :3] - predicted[b, t, :3]).max()))
    return jumps, restarts


register("drill", sys.modules[__name__])
