"""Task ``"grasp"``: force-adaptive grasping of the upright flashlight under pose uncertainty.

Thesis Sec. 5.3.5-5.3.6, Eq. (5.4)-(5.5) (with Eq. 5.3, 5.6-5.10), Fig. 5.5-5.7. The procedure
of Fig. 5.5 in the flashlight scene (``models/flashlight_scene.xml``; ``cup_config`` runs it on
the cup of Fig. 5.7, ``models/cup_scene.xml``):

1. **learn** (``demonstration``): one grasp skill from a synthetic minimum-jerk demonstration:
   a Cartesian position DMP (grasp site, Eq. 3.5) and a quaternion DMP (hand orientation,
   Eq. 5.3) that share one clock and bring the hand from the side pre-grasp ("home") to the grasp
   pose, and a finger DMP (proximal joints of f1, f2, f3) that closes the fingers synchronously
   after the approach (sequenced: it starts when the approach ends, Sec. 3.4);
2. **record** (``record_expected``): execute the skill open loop in the nominal scene (zeta = 0
   in Eq. 5.5) and keep the wrist force/torque and knuckle-torque trajectories as the expected
   sensor experience F_des (Sec. 5.3.5). The wrench is the environment's wrench on the robot in
   the world frame about the F/T site (``external_wrench``: the hand's static weight removed and,
   by default, its inertial force compensated with the palm accelerometer);
3. **use** (``rollout``): execute the skill with the flashlight misplaced (``reset`` draws the
   offset, ``place`` sets a given one), in one of three modes (Sec. 5.3.6, Fig. 5.6):

   ``MODES[0]`` "open_loop"      position control only (Eq. 5.6-5.7; finger position PD),
   ``MODES[1]`` "force_control"  plus the wrist force PI of Eq. (5.8)-(5.9) with F_des and the
                                 knuckle-torque PI of Eq. (5.10) towards the expected torques,
   ``MODES[2]`` "adaptive"       plus the DMP adaptation of Eq. (5.4)-(5.5):
                                 zeta = K1 J_sensor^T K2 (S - S_des), J_sensor = I (9 x 9: the
                                 wrist F/T sensor with a pose DMP of the hand and the knuckle
                                 torques with the finger DMP, Sec. 5.3.3 and 5.4.5), added to
                                 tau vdot of the position DMP (rows 0-2, Eq. 5.5), to tau omegadot
                                 of the quaternion DMP (rows 3-5, Eq. 5.3) and to tau vdot of the
                                 finger DMP (rows 6-8): the hand keeps adapting while the fingers
                                 close, each finger giving in to an early contact (Fig. 5.7).

   After the grasp the hand lifts (the position DMP's goal moves up, with the goal filter of
   Eq. 3.8/3.9): the **lift test** of ``outcome``.

Sign of the adaptation: F is the wrench the environment exerts ON the robot (Eq. 5.8 convention,
``jaxasm.sim.sensors``). With K1, K2 positive definite, zeta pushes the plan along F - F_des, i.e.
the hand gives in, away from an unexpected contact: a flashlight touched on its near side pushes
the hand back, one touched by the outer side of a finger pushes the hand sideways towards
itself, so the hand centres on it (Fig. 5.6, right).

Geometry (a modelling choice for Fig. 5.6): the flashlight's nominal pose is 33 cm ahead of the
home pre-grasp (the grasp site travels 30 cm), and the grid's nominal point is (6, 2) of 8 x 6, so
the flashlight stands up to 24 cm closer than planned (and 4 cm farther): the thesis's "misplaced
by up to 23 cm" lies on the grid, with room for the approach. The arm cannot fold closer to its
base (joint limits), so the object moved out rather than the home pose in. The approach lasts 2.4 s
(quick) or 3 s (about 0.2 m/s at its fastest, the pace of the thesis's cup grasp, Fig. 5.7, whose
contact comes 4 s in): at 0.8 s the palm met the closer flashlight at 0.35 m/s and tipped it
before the filtered force error could slow the plan.

Protocol (``jaxasm.sim.tasks.base``):

* ``GraspConfig``: static settings; ``default_config()`` is the experiment's full task (3.0 s
  approach, 0.5 s closing, 0.8 s lift: 1075 control steps of 4 ms), ``quick_config()`` the quick
  preset (2.4 / 0.4 / 0.6 s, 850 steps) of ``experiments.grasp_uncertainty --quick`` and of
  ``benchmarks.grasp_grid``.
* ``load`` -> ``GraspModel``: the scene's static ``SceneSpec``, the ``mjx.Model`` and the home
  ``mjx.Data`` (side pre-grasp, flashlight at its nominal pose).
* ``reset``: the flashlight displaced by a planar offset drawn uniformly over the rectangle of
  the Fig. 5.6 grid (``offset_bounds``; 28 x 20 cm around the nominal pose at the defaults);
  ``place`` sets a given offset (the grid cells).
* ``rollout(config, model, state, params)``: ``params`` is a ``GraspParams`` pytree of the skill
  (DMPs and F_des), the gains and the mode flags (traced 0/1, so the modes vmap side by side).
  Each control step is ``grasp_step``: sensors -> filtered force error -> zeta (Eq. 5.4) -> DMP
  steps (Eq. 5.5, 5.3) -> ``jaxasm.sim.controller.controller_step`` (Cartesian Eq. 5.6-5.7,
  force PI Eq. 5.8-5.9 scaled by ``flags.force``, finger Eq. 5.10).
* ``cost``: c_t = dt |F_t - F_des,t|^2 (the six wrench components, N^2 s and N^2 m^2 s: how far
  the grasp strays from the expected sensor experience, the signal Eq. 5.4 feeds back), plus
  ``failure_cost`` at the last step when the lift test fails. A policy that repeats the recorded
  nominal grasp costs about zero; a knocked-over flashlight costs ``failure_cost`` on top.
* ``outcome``: ``GraspOutcome`` (success of the lift test, lift, final tilt, knocked over).
* ``demonstration``: the minimum-jerk demonstration and the skill learned from it, with zero
  F_des, the default gains and the open-loop flags (step 1 of Fig. 5.5; ``record_expected``
  after a nominal rollout is step 2).

All grid cells and modes are one batched program: ``grid_batch`` vmaps ``place`` + ``rollout``
over object offsets and mode flags, the skill and gains shared.

Shapes: T = ``config.n_steps(spec)`` control steps of ``config.dt(spec)`` seconds; offsets [B, 2]
(world x, y, metres); wrenches [T, 6] (force N, torque N m); knuckle torques [T, 3] (N m).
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

from jaxasm import dmp
from jaxasm._validate import check_shape, is_concrete
from jaxasm.geometry import min_jerk, tilt
from jaxasm.sim import _mjx, control
from jaxasm.sim.controller import (
    Command,
    ControllerConfig,
    ControllerGains,
    ControllerState,
    FingerReference,
    controller_step,
    init_controller,
)
from jaxasm.sim.env import SimState, home_mj_data, put_model
from jaxasm.sim.scene import SceneSpec, load_scene
from jaxasm.sim.sensors import Sensors, read_sensors
from jaxasm.sim.spatial import quat_mul, yaw_quat
from jaxasm.sim.tasks.base import Batch, Demonstration, Trace, register

MODES = ("open_loop", "force_control", "adaptive")
SCENE = "flashlight"
SCENES = ("flashlight", "cup")  # the objects of Fig. 5.6 and Fig. 5.7, one hand and home pose
N_SIGNALS = 9  # rows of Eq. (5.4): wrist wrench (6) and knuckle torques (3), Sec. 5.4.5
FINGER_K1 = 50.0  # rad of finger plan per (N m) of knuckle-torque error, over the DMP's K
FINGER_KP = 4.0  # N m / rad, finger position gain (a firmer grip than the shared default 2)
WRIST_KI = 100.0  # 1/s, K_i of the wrist force PI, Eq. (5.8) (the shared default is 10)


@dataclasses.dataclass(frozen=True)
class GraspConfig:
    """Static settings of the flashlight grasp (hashable).

    Attributes:
        t_approach: s, duration of the approach (position and quaternion DMPs' tau).
        t_close: s, duration of the finger closing (finger DMP's tau), after the approach.
        t_lift: s, lift test after the closing (position goal raised by ``lift_height``).
        n_substeps: physics steps per control step (dt = n_substeps * timestep).
        grasp_offset: m, the grasp site stops this far before the nominal flashlight axis.
        arc_height: m, height of the demonstrated approach arc above the straight line.
        yaw_bump: rad, peak of the demonstrated wrist yaw excursion (returns to the start).
        finger_target: rad, proximal finger angle the finger DMP closes to (past contact, so
            the position PD squeezes; the knuckle-torque PI of Eq. 5.10 then sets the torque).
        lift_height: m, goal rise of the lift test.
        lift_min: m, the flashlight must rise at least this much to count as grasped.
        max_tilt: rad, largest tilt of the flashlight's axis at the end that counts as upright.
        n_basis: basis functions of each DMP.
        alpha_g: goal-filter rate of the position DMP (Eq. 3.8/3.9), smooths the lift.
        grid_shape: (n_x, n_y) grid points along the approach (world x) and across it (world y).
        spacing: m, distance between adjacent grid points (Fig. 5.6: 4 cm).
        nominal_index: (i, j) of the grid point with zero offset.
        inertia_compensation: add the hand's inertial force m a (palm accelerometer, hand mass
            from the model) to the sensed contact wrench (see ``external_wrench``).
        hold_in_lift: K1 of Eq. (5.4) is time-varying (Sec. 5.3.3 allows it): the filtered
            sensor error, hence zeta, is held at its end-of-closing value while the hand lifts,
            so the plan keeps the adapted pose and finger angles but does not react to the
            flashlight's weight. During the closing each row's filter keeps updating with the
            weight ``GraspGains.close_weight`` (1: the wrist and the fingers keep adapting
            while the fingers close, Fig. 5.7 bottom, Sec. 5.4.5).
        failure_cost: terminal cost of a failed lift test (N^2 s, the units of the per-step
            wrench cost: 100 is a 10 N unexpected force held for a second).
        scene: the object, one of ``SCENES``: the flashlight of Fig. 5.6 or the cup of Fig. 5.7
            (``cup_config``).
    """

    t_approach: float = 3.0
    t_close: float = 0.5
    t_lift: float = 0.8
    n_substeps: int = 2
    grasp_offset: float = 0.03
    arc_height: float = 0.01
    yaw_bump: float = 0.08
    finger_target: float = 1.5
    lift_height: float = 0.06
    lift_min: float = 0.03
    max_tilt: float = 0.35
    n_basis: int = 15
    alpha_g: float = 12.0
    grid_shape: tuple = (8, 6)
    spacing: float = 0.04
    nominal_index: tuple = (6, 2)
    inertia_compensation: bool = True
    hold_in_lift: bool = True
    failure_cost: float = 100.0
    scene: str = SCENE

    def __post_init__(self):
        if self.scene not in SCENES:
            raise ValueError(f"scene must be one of {SCENES}, got {self.scene!r}")
        for name in ("t_approach", "t_close", "t_lift", "spacing", "lift_height"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
        if not (isinstance(self.n_substeps, int) and self.n_substeps >= 1):
            raise ValueError(f"n_substeps must be an int >= 1, got {self.n_substeps!r}")
        if len(self.grid_shape) != 2 or min(self.grid_shape) < 1:
            raise ValueError(f"grid_shape must be two positive ints, got {self.grid_shape!r}")
        if not all(0 <= i < n for i, n in zip(self.nominal_index, self.grid_shape)):
            raise ValueError(f"nominal_index {self.nominal_index!r} lies outside the grid")
        if not self.failure_cost >= 0:
            raise ValueError(f"failure_cost must be >= 0, got {self.failure_cost!r}")

    def dt(self, spec: SceneSpec) -> float:
        """Control period in seconds."""
        return self.n_substeps * spec.timestep

    def steps(self, spec: SceneSpec) -> tuple[int, int, int]:
        """Control steps of the (approach, close, lift) phases."""
        dt = self.dt(spec)
        return tuple(int(round(t / dt)) for t in (self.t_approach, self.t_close, self.t_lift))

    def n_steps(self, spec: SceneSpec) -> int:
        return sum(self.steps(spec))

    def grid_offsets(self) -> np.ndarray:
        """[n_x * n_y, 2] object offsets (world x, y) in metres, row-major over (i, j)."""
        (nx, ny), (i0, j0) = self.grid_shape, self.nominal_index
        ix, iy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
        off = np.stack([(ix - i0).ravel(), (iy - j0).ravel()], axis=1) * self.spacing
        return off.astype(np.float32)

    def offset_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(low [2], high [2]) corners of the grid's rectangle of offsets (m), ``reset``'s box."""
        off = self.grid_offsets()
        return off.min(axis=0), off.max(axis=0)


def default_config() -> GraspConfig:
    """The experiment's full task (Sec. 5.3.6): 3.0 s approach, 0.5 s closing, 0.8 s lift."""
    return GraspConfig()


def quick_config() -> GraspConfig:
    """The quick preset (``--quick`` runs, the CPU benchmark): 2.4 s / 0.4 s / 0.6 s."""
    return GraspConfig(t_approach=2.4, t_close=0.4, t_lift=0.6)


def cup_config(quick: bool = False) -> GraspConfig:
    """The misplaced cup of Fig. 5.7: the preset's timing with ``scene="cup"``; the grasp site
    stops 5 cm before the cup's axis (its radius is 4.5 cm, the flashlight's 2.5 cm)."""
    base = quick_config() if quick else default_config()
    return dataclasses.replace(base, scene="cup", grasp_offset=0.05)


class GraspGains(NamedTuple):
    """Gains of the three loops (a pytree).

    The sensor vector of Eq. (5.4) has nine rows, J_sensor = I (9 x 9, Sec. 5.4.5): the wrist
    wrench (6, world frame) and the three knuckle torques, the latter with the sign of the wrist
    rows: the torque the environment exerts ON the finger (minus the sensor's "+ squeezes"), so
    zeta's finger rows open a finger that meets more resistance than expected and close one that
    meets less (``feedback_signals``).

    Attributes:
        k1: [9] K1 of Eq. (5.4): sensitivity of the position (x, y, z) and orientation rows of
            the pose DMP to the wrench error, and of the three finger DMPs to the knuckle-torque
            error (diagonal, positive).
        k2: [9] K2 of Eq. (5.4): relative weight of the nine sensor rows (diagonal).
        arm: ``control.ArmGains`` of Eq. (5.6)-(5.8).
        fingers: ``control.FingerGains`` of Eq. (5.10) (its force gains are switched off in the
            open-loop mode).
        force_filter: [] s, time constant of the first-order low-pass on F - F_des before
            Eq. (5.4). Unfiltered, the loop wrist sensor -> zeta -> plan -> controller -> hand
            inertia -> wrist sensor oscillated at +-50 N with K1 = 1 (the sensor also measures
            the hand's inertial forces, and these change as soon as the plan is adapted).
        close_weight: [9] per-row weight of the filter update while the fingers close (1: the
            row keeps adapting, 0: it is held at its end-of-approach value; the time-varying
            K1 of Sec. 5.3.3). Every row is held during the lift (``hold_in_lift``).
    """

    k1: jax.Array
    k2: jax.Array
    arm: control.ArmGains
    fingers: control.FingerGains
    force_filter: jax.Array
    close_weight: jax.Array


def default_gains(dtype=jnp.float32) -> GraspGains:
    """Gains used by the experiment (see the experiment's docstring for the sweeps).

    K1 (per N, per N m; K = 156.25 of the DMP): 60 along the approach (world x) and 30 across it
    (the plan gives way about 0.4 m per N of unexpected contact force along x: the flashlight
    tips at about 0.9 N at the palm's height, so a flashlight 24 cm closer than planned is held
    at about 0.6 N; with the earlier 15 the hand pushed every flashlight closer than 12 cm over),
    1 on height and 0.5 on the orientation rows: with 8-30 on z, friction at the palm contact
    lifted the plan and the fingers closed on the flashlight's top; with 10-30 on the rotations,
    torques from fingertip contacts 20 cm ahead of the sensor swung the hand and knocked the
    flashlight over. ``FINGER_K1`` on the knuckle rows, K2 = I, filter 0.1 s, every row adapting
    while the fingers close (``close_weight`` = 1). Fingers: position gain ``FINGER_KP``
    (with the shared 2 N m/rad the nominal grasp slipped in the lift test). Wrist force PI:
    K_i = ``WRIST_KI`` (with the shared 10 force control grasped no more cells than open loop,
    4-5 of 48; 40 gave 5, 100 gave 7 on the quick grid, a sweep the experiment's docstring
    records).
    """
    fingers = control.default_finger_gains(dtype)
    arm = control.default_arm_gains(dtype)
    return GraspGains(
        k1=jnp.asarray([60.0, 30.0, 1.0, 0.5, 0.5, 0.5] + [FINGER_K1] * 3, dtype),
        k2=jnp.ones((N_SIGNALS,), dtype),
        arm=arm._replace(ki=jnp.full((6,), WRIST_KI, dtype)),
        fingers=fingers._replace(kp=jnp.full((3,), FINGER_KP, dtype)),
        force_filter=jnp.asarray(0.1, dtype),
        close_weight=jnp.ones((N_SIGNALS,), dtype),
    )


class GraspSkill(NamedTuple):
    """A learned grasp with its expected sensor experience (a pytree).

    Attributes:
        position: ``DMPParams`` of the grasp site (n_dims 3, tau = t_approach).
        orientation: ``QuatDMPParams`` of the hand (same tau).
        fingers: ``DMPParams`` of the proximal finger joints (n_dims 3, tau = t_close).
        lift: [3] world-frame goal displacement of the lift test.
        expected_wrench: [T, 6] F_des, contact wrench on the robot, world frame.
        expected_finger_torque: [T, 3] expected knuckle torques.
    """

    position: dmp.DMPParams
    orientation: dmp.QuatDMPParams
    fingers: dmp.DMPParams
    lift: jax.Array
    expected_wrench: jax.Array
    expected_finger_torque: jax.Array


class ModeFlags(NamedTuple):
    """Traced 0/1 switches of one rollout (vmap over them to run the modes side by side).

    Attributes:
        force: [] 1 closes the force loops (Eq. 5.8-5.9 and the PI of Eq. 5.10), 0 opens them.
        adapt: [] 1 adds zeta of Eq. (5.4) to the DMPs (Eq. 5.5 / 5.3), 0 keeps zeta = 0.
    """

    force: jax.Array
    adapt: jax.Array


def mode_flags(mode: str, dtype=jnp.float32) -> ModeFlags:
    """``ModeFlags`` of a mode name in ``MODES``."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    k = MODES.index(mode)
    return ModeFlags(jnp.asarray(float(k >= 1), dtype), jnp.asarray(float(k == 2), dtype))


class GraspParams(NamedTuple):
    """The policy ``rollout`` executes (a pytree): skill, gains and mode flags."""

    skill: GraspSkill
    gains: GraspGains
    flags: ModeFlags


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class GraspModel:
    """The traced model of the grasp (ids static, arrays traced).

    Attributes:
        spec: ``SceneSpec`` of the flashlight scene (static).
        mjx: ``mjx.Model``.
        home: ``mjx.Data`` of the home keyframe (side pre-grasp, flashlight at its nominal pose).
    """

    spec: SceneSpec = dataclasses.field(metadata=dict(static=True))
    mjx: mjx.Model
    home: mjx.Data


class GraspPlan(NamedTuple):
    """What the policy commanded, per control step (leading [T]).

    Attributes:
        pos: [T, 3] the (adapted) position plan x_t.
        quat: [T, 4] the (adapted) orientation plan.
        fingers: [T, 3] finger plan.
        zeta: [T, 9] feedback term of Eq. (5.4) (zero unless adapting): position (3), orientation
            (3) and finger (3) rows.
        wrench: [T, 6] F_des of the step (the force set point of Eq. 5.8).
        finger_torque: [T, 3] the knuckle-torque set point (expected torques).
    """

    pos: jax.Array
    quat: jax.Array
    fingers: jax.Array
    zeta: jax.Array
    wrench: jax.Array
    finger_torque: jax.Array


class GraspWorld(NamedTuple):
    """The flashlight's pose per control step: ``pos`` [T, 3], ``quat`` [T, 4]."""

    pos: jax.Array
    quat: jax.Array


class GraspSensors(NamedTuple):
    """What the robot senses, per control step (read just before the step's command).

    Attributes:
        ee_pos: [T, 3] grasp-site position.
        wrench: [T, 6] environment wrench on the robot, world frame (F of Eq. 5.4 / 5.8;
            ``external_wrench``).
        finger_torque: [T, 3] knuckle torques.
        finger_pressure: [T, 4] fingertip and palm pad normal forces (N).
    """

    ee_pos: jax.Array
    wrench: jax.Array
    finger_torque: jax.Array
    finger_pressure: jax.Array


class GraspOutcome(NamedTuple):
    """The lift test (leading batch axes of the trace kept).

    Attributes:
        success: [] bool, lifted by at least ``lift_min``, upright, not diverged.
        lift: [] m, rise of the flashlight from the first to the last step.
        tilt: [] rad, tilt of its axis from vertical at the last step.
        knocked_over: [] bool, not upright at the end (tilt >= ``max_tilt``).
    """

    success: jax.Array
    lift: jax.Array
    tilt: jax.Array
    knocked_over: jax.Array


class GraspState(NamedTuple):
    """Carry of the rollout's scan (one environment).

    Attributes:
        sim: ``SimState``.
        position: ``DMPState`` of the position DMP.
        orientation: ``QuatDMPState`` of the quaternion DMP.
        fingers: ``DMPState`` of the finger DMP (held until the approach ends).
        controller: ``ControllerState`` (arm integrators, knuckle-torque integral).
        force_error: [9] low-pass filtered sensor error (``feedback_signals``).
    """

    sim: SimState
    position: dmp.DMPState
    orientation: dmp.QuatDMPState
    fingers: dmp.DMPState
    controller: ControllerState
    force_error: jax.Array


# --- load, reset ---------------------------------------------------------------------------


def home_data(spec: SceneSpec, mj_model: mujoco.MjModel) -> mjx.Data:
    """``mjx.Data`` of the home keyframe (side pre-grasp, flashlight at its nominal pose)."""
    return _mjx.put_data(mj_model, home_mj_data(spec, mj_model))


def load(config: GraspConfig) -> tuple[mujoco.MjModel, GraspModel]:
    """``(mj_model, GraspModel)`` of ``config.scene`` (7 cm finger mounts, see ``scene``)."""
    spec, mj_model = load_scene(config.scene)
    return mj_model, GraspModel(spec, put_model(mj_model), home_data(spec, mj_model))


def place_object(spec: SceneSpec, model: mjx.Model, data: mjx.Data, offset: jax.Array):
    """``data`` with the flashlight moved by ``offset`` [2] (world x, y), kinematics updated."""
    adr = spec.object_qpos[0]
    qpos = data.qpos.at[adr : adr + 2].add(offset)
    return _mjx.forward(model, data.replace(qpos=qpos))


def place(config: GraspConfig, model: GraspModel, offset: jax.Array) -> SimState:
    """The home state with the flashlight displaced by ``offset`` [2] (world x, y, m)."""
    del config
    check_shape("offset", offset, (2,))
    data = place_object(model.spec, model.mjx, model.home, jnp.asarray(offset))
    return SimState(data, jnp.zeros((), bool))


def draw_offset(config: GraspConfig, key: jax.Array, dtype=jnp.float32) -> jax.Array:
    """[2] offset drawn uniformly over ``config.offset_bounds()`` (the Fig. 5.6 rectangle)."""
    low, high = config.offset_bounds()
    return jax.random.uniform(key, (2,), dtype, jnp.asarray(low, dtype), jnp.asarray(high, dtype))


def reset(config: GraspConfig, model: GraspModel, key: jax.Array) -> SimState:
    """One environment: the flashlight displaced by a random planar offset (``draw_offset``)."""
    return place(config, model, draw_offset(config, key, model.home.qpos.dtype))


def check_offsets(offsets) -> None:
    """Raise ``ValueError`` unless ``offsets`` is a finite [B, 2] array (before tracing)."""
    check_shape("offsets", offsets, (None, 2))
    if is_concrete(offsets) and not np.all(np.isfinite(np.asarray(offsets))):
        raise ValueError("offsets contains NaN or inf")


# --- demonstration ---------------------------------------------------------------------------


class GraspTrajectory(NamedTuple):
    """The demonstrated movement (the ``Demonstration.trajectory`` of the grasp).

    Attributes:
        position: [Na + 1, 3] grasp-site positions of the approach.
        orientation: [Na + 1, 4] hand orientations of the approach.
        fingers: [Nc + 1, 3] proximal finger angles of the closing.
    """

    position: np.ndarray
    orientation: np.ndarray
    fingers: np.ndarray


def demonstrated_trajectory(config: GraspConfig, spec: SceneSpec, data: mjx.Data):
    """Synthetic demonstration of the grasp (kinesthetic teaching stand-in, Sec. 5.3.6).

    A minimum-jerk approach of the grasp site from the home pose to ``grasp_offset`` before the
    nominal flashlight axis with a small arc and wrist-yaw excursion (so neither DMP is
    trivial), and a minimum-jerk finger closing from open to ``finger_target`` (Sec. 5.3.6:
    "learned from a minimum jerk trajectory ... to ensure synchronous finger closing").

    Returns:
        ``GraspTrajectory`` in the dtype of ``data`` (float32 unless x64), sampled every
        ``config.dt(spec)``.
    """
    dtype = np.dtype(data.qpos.dtype)
    n_a, n_c, _ = config.steps(spec)
    start, quat = control.end_effector_pose(spec, data)
    start, quat = np.asarray(start, np.float64), np.asarray(quat, np.float64)
    obj = np.asarray(data.xpos[spec.object_body[0]], np.float64)
    goal = np.array([obj[0] - config.grasp_offset, obj[1], start[2]])
    u = min_jerk(np.linspace(0.0, 1.0, n_a + 1))
    bump = np.sin(np.pi * u)
    pos = start + (goal - start) * u[:, None]
    pos[:, 2] += config.arc_height * bump
    yaw = jnp.asarray(yaw_quat(config.yaw_bump * bump))
    quats = np.asarray(jax.vmap(quat_mul, (0, None))(yaw, jnp.asarray(quat)))
    closing = min_jerk(np.linspace(0.0, 1.0, n_c + 1))
    fingers = np.repeat(config.finger_target * closing[:, None], 3, axis=1)
    return GraspTrajectory(pos.astype(dtype), quats.astype(dtype), fingers.astype(dtype))


def dmp_configs(config: GraspConfig):
    """(position, orientation, finger) ``DMPConfig``s (static)."""
    return (
        dmp.DMPConfig(3, n_basis=config.n_basis, alpha_g=config.alpha_g),
        dmp.DMPConfig(3, n_basis=config.n_basis),
        dmp.DMPConfig(3, n_basis=config.n_basis),
    )


def learn_skill(config: GraspConfig, spec: SceneSpec, trajectory: GraspTrajectory) -> GraspSkill:
    """Step 1 of Fig. 5.5: fit the grasp DMPs to the demonstration (no sensor expectation yet).

    ``expected_*`` are zeros until ``record_expected`` fills them. Arrays in the dtype of
    ``trajectory``.
    """
    dtype = trajectory.position.dtype
    dt = config.dt(spec)
    pcfg, qcfg, fcfg = dmp_configs(config)
    n = config.n_steps(spec)
    return GraspSkill(
        position=dmp.fit(pcfg, trajectory.position, dt, method="ridge"),
        orientation=dmp.fit_quaternion(qcfg, trajectory.orientation, dt, method="ridge"),
        fingers=dmp.fit(fcfg, trajectory.fingers, dt, method="ridge"),
        lift=jnp.asarray([0.0, 0.0, config.lift_height], dtype),
        expected_wrench=jnp.zeros((n, 6), dtype),
        expected_finger_torque=jnp.zeros((n, 3), dtype),
    )


def demonstration(config: GraspConfig, model: GraspModel) -> Demonstration:
    """The demonstrated grasp and the initial policy: the learned skill (zero F_des), the
    default gains and the open-loop flags (the force loops need F_des, see ``record_expected``).
    """
    trajectory = demonstrated_trajectory(config, model.spec, model.home)
    dtype = model.home.qpos.dtype
    params = GraspParams(
        skill=learn_skill(config, model.spec, trajectory),
        gains=default_gains(dtype),
        flags=mode_flags("open_loop", dtype),
    )
    return Demonstration(trajectory=trajectory, dt=config.dt(model.spec), params=params)


def expected_from(trace: Trace) -> tuple[jax.Array, jax.Array]:
    """(F_des [T, 6], expected knuckle torques [T, 3]) from one open-loop rollout (Sec. 5.3.5)."""
    return trace.sensors.wrench, trace.sensors.finger_torque


def record_expected(params: GraspParams, trace: Trace) -> GraspParams:
    """Step 2 of Fig. 5.5: ``params`` whose skill expects the sensor traces of ``trace``."""
    wrench, torque = expected_from(trace)
    skill = params.skill._replace(
        expected_wrench=jnp.asarray(wrench), expected_finger_torque=jnp.asarray(torque)
    )
    return params._replace(skill=skill)


# --- one control step ------------------------------------------------------------------------


def external_wrench(spec: SceneSpec, model: mjx.Model, data: mjx.Data, sens, compensate: bool):
    """[6] wrench of the environment on the robot at the F/T site, world frame (F of Eq. 5.4/5.8).

    ``sens.contact_wrench_world`` is F_env - m a (the hand's static weight removed, its inertial
    force not). With ``compensate`` the inertial force is added back from the palm accelerometer
    (proper acceleration p, so a = R p + g) and the hand's mass, F_env = contact + m a, with the
    moment of m a about the F/T site (the hand's angular inertia is neglected). Why: the thesis
    relies on F_des to contain the inertial forces (Sec. 5.3.5), which holds only while the hand
    moves as in the recorded run; once zeta changes the plan, the changed inertial force feeds
    back into zeta (a loop gain of about K1 m / tau^2), which with the K1 needed to give in to
    a 0.5-1 N contact (the flashlight tips at about 0.7 N) oscillated at +-50 N in MJX.
    """
    wrench = sens.contact_wrench_world
    if not compensate:
        return wrench
    mass = model.body_subtreemass[spec.hand_body]
    acc = data.site_xmat[spec.imu_site] @ sens.hand_acc + model.opt.gravity
    force = mass * acc
    arm = data.subtree_com[spec.hand_body] - data.site_xpos[spec.ft_site]
    return wrench + jnp.concatenate([force, jnp.cross(arm, force)])


def feedback_signals(wrench, finger_torque):
    """[..., 9] sensor vector of Eq. (5.4): the wrist wrench [..., 6] (on the robot, world
    frame) and minus the knuckle torques [..., 3] (the environment's torque on each finger, the
    sign convention of the wrist rows; the sensor reads + when the finger squeezes)."""
    return jnp.concatenate([wrench, -finger_torque], axis=-1)


def grasp_feedback(signal, signal_des, gains: GraspGains):
    """zeta [9] = K1 J_sensor^T K2 (S - S_des) with J_sensor = I (9 x 9), Eq. (5.4) (Sec. 5.4.5).

    Rows 0-2 go to the position DMP (Eq. 5.5), rows 3-5 to the quaternion DMP (Eq. 5.3), rows
    6-8 to the finger DMP (Eq. 5.5 in joint space). In ``grasp_step`` the argument is the
    low-pass filtered error of ``feedback_signals`` and S_des = 0.
    """
    return dmp.sensor_feedback(signal, signal_des, gains.k1, gains.k2)


def filter_force_error(config: GraspConfig, spec: SceneSpec, gains, error, signal, signal_des, t):
    """[9] first-order low-pass of S - S_des (time constant ``gains.force_filter``), each row's
    update weighted by ``gains.close_weight`` while the fingers close and held in the lift when
    ``config.hold_in_lift`` (the time-varying K1 of Sec. 5.3.3)."""
    dt = config.dt(spec)
    n_a, n_c, _ = config.steps(spec)
    update = dt / (gains.force_filter + dt)
    weight = jnp.where(t < n_a, 1.0, gains.close_weight)
    if config.hold_in_lift:
        weight = jnp.where(t < n_a + n_c, weight, 0.0)
    return error + weight * update * (signal - signal_des - error)


def step_plan(config: GraspConfig, spec: SceneSpec, skill: GraspSkill, s: GraspState, zeta, t):
    """The DMPs one step on: position (Eq. 5.5, goal raised by ``skill.lift`` in the lift phase)
    and orientation (Eq. 5.3) with rows 0-5 of zeta [9]; the fingers (Eq. 5.5 with rows 6-8)
    only once the approach is over.

    Returns:
        ``(position, orientation, fingers)`` DMP states.
    """
    pcfg, qcfg, fcfg = dmp_configs(config)
    dt = config.dt(spec)
    n_a, n_c, _ = config.steps(spec)
    goal = jnp.where(t >= n_a + n_c, skill.position.goal + skill.lift, skill.position.goal)
    position = dmp.step(
        pcfg, skill.position, s.position, dt, goal=goal, coupling=lambda x, v, p: zeta[:3]
    )
    orientation = dmp.step_quaternion(
        qcfg, skill.orientation, s.orientation, dt, coupling=lambda x, v, p: zeta[3:6]
    )
    stepped = dmp.step(fcfg, skill.fingers, s.fingers, dt, coupling=lambda x, v, p: zeta[6:])
    fingers = jax.tree.map(lambda a, b: jnp.where(t >= n_a, a, b), stepped, s.fingers)
    return position, orientation, fingers


def controller_config(config: GraspConfig) -> ControllerConfig:
    """The grasp's control step: Cartesian arm with the force PI (scaled by ``flags.force``),
    the knuckle-torque PI, its integral kept where the set point is <= 0 (``release=False``)."""
    return ControllerConfig(
        arm="cartesian", force=True, finger_force=True, release=False, n_substeps=config.n_substeps
    )


def grasp_command(config: GraspConfig, spec: SceneSpec, params: GraspParams, s, q_post, ctrl, t):
    """``Command`` tracking the current plan of ``s`` at step ``t``.

    Arm: position, velocity, orientation and angular velocity of the pose DMPs with posture
    ``q_post`` [7]; force set point F_des,t, its loop scaled by ``flags.force`` (Eq. 5.9).
    Fingers: the finger DMP (moving once the approach is over) and the expected knuckle torques.
    ``ctrl`` [nu] is the initial control (the keyframe's for every other actuator).
    """
    skill = params.skill
    p_s, q_s, f_s = s.position, s.orientation, s.fingers
    closing = t >= config.steps(spec)[0]
    arm = control.ArmReference(
        p_s.pos, p_s.vel / p_s.tau, q_s.quat, q_s.omega / skill.orientation.tau
    )
    fingers = FingerReference(
        q=f_s.pos,
        qd=jnp.where(closing, f_s.vel / f_s.tau, 0.0),
        torque=skill.expected_finger_torque[t],
    )
    return Command(
        arm=arm,
        q_post=q_post,
        force=skill.expected_wrench[t],
        force_gain=params.flags.force,
        fingers=fingers,
        ctrl=ctrl,
    )


def controller_gains(params: GraspParams) -> ControllerGains:
    """Arm gains as given; the knuckle-torque gains of Eq. (5.10) scaled by ``flags.force``."""
    fg, force = params.gains.fingers, params.flags.force
    return ControllerGains(params.gains.arm, fg._replace(kf=fg.kf * force, ki=fg.ki * force))


def init_grasp_state(config: GraspConfig, model: GraspModel, state: SimState, params):
    """``GraspState`` at the start of a rollout from ``state``."""
    pcfg, qcfg, fcfg = dmp_configs(config)
    skill = params.skill
    return GraspState(
        sim=state,
        position=dmp.init_state(pcfg, skill.position),
        orientation=dmp.init_quaternion_state(qcfg, skill.orientation),
        fingers=dmp.init_state(fcfg, skill.fingers),
        controller=init_controller(model.spec, state.data),
        force_error=jnp.zeros(N_SIGNALS, state.data.qpos.dtype),
    )


class StepRecord(NamedTuple):
    """One control step's row of the trace (see ``GraspPlan``, ``GraspWorld``, ``GraspSensors``);
    ``valid``: [] bool, not diverged after the step; ``qpos``: [nq] after the step."""

    plan: GraspPlan
    world: GraspWorld
    sensors: GraspSensors
    valid: jax.Array
    qpos: jax.Array


def grasp_step(config, model: GraspModel, params: GraspParams, q_post, ctrl, s: GraspState, t):
    """Control step ``t``: the plan commanded at ``t``, the sensors read just before it.

    Reads the sensors; zeta_t = flags.adapt * Eq. (5.4) of the low-pass filtered error of the
    wrist wrench and knuckle torques (``feedback_signals``, ``filter_force_error``); steps the
    DMPs with zeta_t (``step_plan``); tracks the current plan with ``controller_step``
    (Eq. 5.6-5.7 plus flags.force * Eq. 5.8, Eq. 5.9; fingers Eq. 5.10 with the knuckle-torque
    PI scaled by flags.force), the inertia-compensated wrench fed to the force loop.

    Returns:
        ``(GraspState, StepRecord)``.
    """
    spec, mjx_model = model.spec, model.mjx
    skill, gains = params.skill, params.gains
    sens: Sensors = read_sensors(spec, mjx_model, s.sim.data)
    wrench = external_wrench(spec, mjx_model, s.sim.data, sens, config.inertia_compensation)
    wrench_des = skill.expected_wrench[t]
    signal = feedback_signals(wrench, sens.finger_torque)
    signal_des = feedback_signals(wrench_des, skill.expected_finger_torque[t])
    error = filter_force_error(config, spec, gains, s.force_error, signal, signal_des, t)
    zeta = params.flags.adapt * grasp_feedback(error, jnp.zeros_like(error), gains)
    position, orientation, fingers = step_plan(config, spec, skill, s, zeta, t)
    command = grasp_command(config, spec, params, s, q_post, ctrl, t)
    sim_state, ctrl_state, _ = controller_step(
        spec,
        controller_config(config),
        mjx_model,
        s.sim,
        s.controller,
        command,
        controller_gains(params),
        sensors=sens,
        wrench=wrench,
    )
    record = StepRecord(
        plan=GraspPlan(
            s.position.pos,
            s.orientation.quat,
            s.fingers.pos,
            zeta,
            wrench_des,
            skill.expected_finger_torque[t],
        ),
        world=GraspWorld(sens.object_pos[0], sens.object_quat[0]),
        sensors=GraspSensors(sens.ee_pos, wrench, sens.finger_torque, sens.finger_pressure),
        valid=~sim_state.diverged,
        qpos=sim_state.data.qpos,
    )
    new = GraspState(sim_state, position, orientation, fingers, ctrl_state, error)
    return new, record


# --- rollout, cost, outcome ------------------------------------------------------------------


def rollout(config: GraspConfig, model: GraspModel, state: SimState, params: GraspParams) -> Trace:
    """One grasp attempt from ``state`` (``reset``/``place``) with ``params`` (pure; vmap it).

    Returns:
        ``Trace`` with ``plan`` ``GraspPlan``, ``world`` ``GraspWorld`` and ``sensors``
        ``GraspSensors``, each [T, ...].
    """
    q_post = state.data.qpos[np.asarray(model.spec.arm_qpos)]
    ctrl = state.data.ctrl

    def body(s, t):
        return grasp_step(config, model, params, q_post, ctrl, s, t)

    init = init_grasp_state(config, model, state, params)
    final, rec = jax.lax.scan(body, init, jnp.arange(config.n_steps(model.spec)))
    return Trace(rec.plan, rec.world, rec.sensors, rec.valid, final.sim.diverged, rec.qpos)


def outcome(config: GraspConfig, model: GraspModel, trace: Trace) -> GraspOutcome:
    """The lift test of Sec. 5.3.6 (leading batch axes of ``trace`` kept).

    A grasp succeeds when the lift test holds the flashlight upright: at the end of the lift the
    flashlight has risen at least ``config.lift_min`` above its height at the start (nothing but
    the hand can lift it, so it is held) and its axis is tilted by less than ``config.max_tilt``
    from vertical, and the rollout did not diverge. A knocked-over flashlight is neither lifted
    nor upright: failure.
    """
    del model
    lift = trace.world.pos[..., -1, 2] - trace.world.pos[..., 0, 2]
    final_tilt = tilt(trace.world.quat[..., -1, :])
    upright = final_tilt < config.max_tilt
    success = (lift >= config.lift_min) & upright & ~trace.diverged
    return GraspOutcome(success, lift, final_tilt, ~upright)


def cost(config: GraspConfig, model: GraspModel, trace: Trace):
    """(costs [T], valid []): c_t = dt |F_t - F_des,t|^2, plus ``failure_cost`` at the last step
    when the lift test fails; valid when finite and not diverged (see the module docstring)."""
    error = trace.sensors.wrench - trace.plan.wrench
    costs = config.dt(model.spec) * jnp.sum(error * error, axis=-1)
    failed = ~outcome(config, model, trace).success
    costs = costs.at[-1].add(config.failure_cost * failed.astype(costs.dtype))
    valid = ~trace.diverged & jnp.all(trace.valid) & jnp.all(jnp.isfinite(costs))
    return costs, valid


# --- the grid of Fig. 5.6 --------------------------------------------------------------------


def grid_inputs(config: GraspConfig, modes=MODES, dtype=jnp.float32):
    """Flattened (offsets [M * C, 2], ``ModeFlags`` of [M * C]) of every mode x grid cell.

    Row ``m * C + c`` is mode ``modes[m]`` at cell ``c`` of ``config.grid_offsets()``.
    """
    cells = config.grid_offsets()
    offsets = np.tile(cells, (len(modes), 1))
    flags = [mode_flags(m, dtype) for m in modes]
    force = np.repeat([float(f.force) for f in flags], len(cells))
    adapt = np.repeat([float(f.adapt) for f in flags], len(cells))
    return jnp.asarray(offsets, dtype), ModeFlags(
        jnp.asarray(force, dtype), jnp.asarray(adapt, dtype)
    )


def grid_batch(config: GraspConfig, model: GraspModel, params: GraspParams, offsets, flags):
    """``place`` + ``rollout`` + ``cost`` + ``outcome`` vmapped over offsets [B, 2] and flags
    (``ModeFlags`` of [B], replacing ``params.flags``), skill and gains shared (pure; jit it).

    Returns:
        ``tasks.Batch`` with [B] leading axes.
    """
    check_offsets(offsets)
    b = np.shape(offsets)[0]
    check_shape("flags.force", flags.force, (b,))
    check_shape("flags.adapt", flags.adapt, (b,))

    def one(offset, f):
        trace = rollout(config, model, place(config, model, offset), params._replace(flags=f))
        costs, valid = cost(config, model, trace)
        return trace, costs, valid, outcome(config, model, trace)

    return Batch(*jax.vmap(one)(offsets, flags))


def success_maps(config: GraspConfig, success, n_modes: int = len(MODES)) -> np.ndarray:
    """[n_modes, n_x, n_y] bool maps (Fig. 5.6) from the flat [n_modes * C] success of a grid."""
    nx, ny = config.grid_shape
    return np.asarray(success).reshape(n_modes, nx, ny)


def region_area_cm2(config: GraspConfig, success_map) -> float:
    """Area of a success region: successful grid points x spacing^2 (16 cm^2 at 4 cm, Fig. 5.6)."""
    return float(np.sum(success_map)) * (config.spacing * 100.0) ** 2


def plan_adaptation(adapted: GraspPlan, reference: GraspPlan) -> tuple[jax.Array, jax.Array]:
    """How far Eq. (5.4)-(5.5) moved the plan (Fig. 5.7, Sec. 5.3.6: "up to 12 cm in position
    and 20 degrees in orientation"): the largest distance (m) between the adapted and the
    reference (open-loop) position plans and the largest angle (rad) between their orientation
    plans, over the rollout (leading batch axes kept)."""
    dist = jnp.linalg.norm(adapted.pos - reference.pos, axis=-1).max(axis=-1)
    dot = jnp.abs(jnp.sum(adapted.quat * reference.quat, axis=-1))
    angle = 2.0 * jnp.arccos(jnp.clip(dot, 0.0, 1.0))
    return dist, angle.max(axis=-1)


def max_offset_cm(config: GraspConfig, success_map) -> float:
    """Distance (cm) of the farthest successful grid point from the nominal pose (0 if none)."""
    off = config.grid_offsets().reshape(*config.grid_shape, 2)
    dist = np.linalg.norm(off, axis=-1)[np.asarray(success_map, bool)]
    return float(dist.max() * 100.0) if dist.size else 0.0


register("grasp", sys.modules[__name__])
