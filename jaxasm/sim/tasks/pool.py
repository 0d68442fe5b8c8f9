"""Pool stroke task ``"pool"`` of thesis Sec. 4.3.5 (Figs. 4.9-4.12): task frame, Eq. (4.5) cost.

Protocol (``jaxasm.sim.tasks.base``): ``PoolConfig`` (``default_config()`` is the experiment's
full mode, ``quick_config()`` its CPU preset), ``load -> (MjModel, PoolModel)``, ``reset``,
``rollout -> Trace``, ``cost`` (Eq. 4.5 at the last step), ``outcome -> PoolOutcome`` and
``demonstration`` (the minimum-jerk forward stroke and its DMP). ``pi2_config`` gives the PI²
settings of the experiment, ``learner`` its PI² learner and ``learner_aux`` what that learner
returns (below).

Task frame (Sec. 4.3.1, Fig. 4.9 right). The cue rests on the bridge, so the stroke is encoded in
5 task coordinates ``x = (offset, roll, pitch, yaw, posture)``:

* ``offset`` (m): displacement of the cue along its own axis (the cue tip offset; > 0 towards
  the ball, < 0 a back-swing);
* ``roll, pitch, yaw`` (rad): rotation of the cue about the bridge, ``R(x) = Rz(yaw) Ry(pitch)
  Rx(roll)`` in the task frame, whose x axis is the cue axis at the home keyframe, y the
  horizontal lateral direction, z = x cross y (roughly up);
* ``posture`` (rad): the arm's redundant degree of freedom, an offset of the nullspace posture
  ``q_post`` of Eq. (5.7) on one joint (default ``arm_j3``, the upper-arm rotation that swings
  the elbow).

The task frame's origin (the pivot) is the point of the home cue axis nearest to the scene's
``bridge`` site: the site sits on the table at ball-centre height, the cue rests on the bridge at
that point about 3 cm above it. With ``p_b, R_b`` the task frame and ``(p_h, R_h)`` the home hand
(grasp site) pose expressed in it, the hand target is

    R_hand(x) = R_b R(x) R_h,    p_hand(x) = p_b + R_b R(x) (p_h + offset e_x),

so ``x = 0`` is the home pose, a pure offset slides the cue along its axis and the angles turn it
about the pivot. Velocities are the exact derivatives of this map along the DMP velocity
(``jax.jvp``), so the operational-space controller (Eq. 5.6-5.7, quaternion orientation feedback)
gets consistent feed-forward terms.

Control (``jaxasm.sim.controller.controller_step``): the Cartesian arm law of Eq. (5.6)-(5.7)
with the posture coordinate in q_post; the fingers only hold the cue with the position PD plus
gravity compensation of Eq. (5.10) (``finger_force=False``: the knuckle-torque loop is off, its
gains act as zero), the spread is held at 0. One control step is ``n_substeps`` physics steps.

Outcome of a stroke (the laser scanner and the accelerometer of Sec. 4.3.5, read from the
simulator state; times are the end of a control step, crossings linearly interpolated):

* impact: the first control step at which the cue ball moves faster than ``impact_speed``;
* scan line: the ball centre crossing ``x = scan_x`` in the table frame (site ``scan_line``);
  ``x_e`` is its lateral offset from ``scan_target`` there, the ball speed is read there too;
* ``t_b`` = crossing time - impact time; the tip offset is the measured cue tip (site
  ``cue_tip``) projected on the home cue axis, relative to its home position;
* success (the thesis's "the cue ball hits the target location", Fig. 4.11; it gives no
  number): the ball crosses the scan line with ``|x_e| <= success_tolerance``, by default the
  ball's radius (28.55 mm), i.e. the ball passes over the target point.

Terminal cost Eq. (4.5), thesis weights w1 = 100, w2 = 10000, w3 = 10000::

    phi_T = w1 t_b^2 + w2 x_e^2 + w3 f(x_offset)

``f = 1`` when the tip offset went below ``-slip_offset`` (the cue would slip out of the bridge;
the thesis names no threshold, ``slip_offset`` = 10 cm is about where the tip reaches the
bridge); the back-swing the experiment looks for is a much smaller retraction (below
``-backswing_offset`` = -1 cm before impact) and costs nothing by itself. When the ball never
reaches the scan line (the initial policy), the scanner reports nothing: ``t_b`` is capped at
``t_b_max`` and ``x_e`` at ``x_e_max`` (the scan line's half-length), so that missing the line is
never cheaper than crossing it anywhere. Immediate costs phi_t are zero (Eq. 4.3; the thesis gives
only a terminal cost); PI² adds its control cost (``pi2_config`` uses R = 0).

Scene fix applied at load: ``load`` raises the torquescale of the ``cue_grip`` weld from the
scene's 1 to ``weld_torquescale`` = 10 (see ``PoolConfig``); with 1 the cue tip sagged up to
11 cm off the cue line during a stroke and passed under the ball.

Trace: ``plan`` [T, 5] the commanded task coordinates; ``world`` ``PoolWorld`` (ball in the
table frame and its speed: what the scanner and the impact detection read); ``sensors``
``PoolSensors`` (the measured cue tip, along and across the home cue axis).

PI² (``experiments/pi2_pool.py``, ``benchmarks``)::

    task = tasks.load("pool")                              # full mode; quick_config() for CPU
    lrn = pool.learner(task, pool.pi2_config(task.config, k))
    # = pi2.learner(config, tasks.pi2_rollouts(task, aux=pool.learner_aux), noiseless=True)

is one jitted program: Step 1 sampling with the update key, K + D MJX rollouts (the noiseless
current policy in front, D = 1 or the mesh's device count), Eq. (4.5), Steps 2-5.
``learner_aux`` keeps that program's output lean: the outcomes of every rollout, but the trace
of the first (noiseless) rollout only, so K full traces never leave the device.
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

from jaxasm import dmp, pi2
from jaxasm._validate import check_shape
from jaxasm.geometry import mat_to_quat, min_jerk
from jaxasm.sim import control
from jaxasm.sim.controller import (
    Command,
    ControllerConfig,
    FingerReference,
    controller_step,
    default_gains,
    init_controller,
)
from jaxasm.sim.env import SimState, home_mj_data, put_model
from jaxasm.sim.env import reset as sim_reset
from jaxasm.sim.scene import SceneSpec, load_scene
from jaxasm.sim.tasks.base import Demonstration, Task, Trace, pi2_rollouts, register

N_TASK = 5  # offset, roll, pitch, yaw, posture
TASK_NAMES = ("offset", "roll", "pitch", "yaw", "posture")
# Exploration noise of Sec. 4.3.5 per task dimension (offset, roll, pitch, yaw, posture): the
# thesis gives these as the variances of Sigma_eps, so the standard deviations PI2Config takes are
# their square roots (0.374 m, 0.1 rad, 0.316 rad). Read as standard deviations instead, the
# quick experiment never sampled a stroke that reached the scan line (see experiments/pi2_pool).
THESIS_VARIANCE = (0.14, 0.01, 0.01, 0.01, 0.1)
THESIS_NOISE_STD = tuple(float(np.sqrt(v)) for v in THESIS_VARIANCE)
WELD_TORQUESCALE = 10.0  # see PoolConfig.weld_torquescale
BALL_RADIUS = 0.02855  # m, models/pool_scene.xml (57.1 mm cue ball)


@dataclasses.dataclass(frozen=True)
class PoolCost:
    """Weights and thresholds of the terminal cost Eq. (4.5) (thesis weights by default).

    Attributes:
        w_time: w1, on t_b^2 (1/s^2).
        w_target: w2, on x_e^2 (1/m^2).
        w_slip: w3, on f.
        t_b_max: cap (s) on t_b, used when the ball never reaches the scan line.
        x_e_max: cap (m) on |x_e|, used when the ball never reaches the scan line.
        slip_offset: f = 1 when the tip offset goes below -slip_offset (m).
        backswing_offset: a back-swing is a tip offset below -backswing_offset (m) before impact
            (reported, not penalised).
        impact_speed: ball speed (m/s) that marks the impact.
    """

    w_time: float = 100.0
    w_target: float = 10000.0
    w_slip: float = 10000.0
    t_b_max: float = 3.0
    x_e_max: float = 0.6
    slip_offset: float = 0.10
    backswing_offset: float = 0.01
    impact_speed: float = 0.05

    def __post_init__(self):
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{f.name} must be finite and non-negative, got {value!r}")
        for name in ("t_b_max", "x_e_max", "slip_offset", "impact_speed"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")


def _positive_int(name, value):
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be a positive int, got {value!r}")


def _positive(name, value):
    if isinstance(value, bool) or not (np.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be positive and finite, got {value!r}")


@dataclasses.dataclass(frozen=True)
class PoolConfig:
    """Static settings of the pool stroke task (hashable; ``default_config()`` is full mode).

    Attributes:
        n_steps: control steps per rollout (stroke plus the time the ball needs to the line).
        n_substeps: physics steps per control step (control period ``n_substeps * timestep``,
            also the DMP integration step).
        timestep: physics step (s) replacing the scene file's 2 ms; 4 ms is stable with the
            cue weld at torquescale 10.
        n_basis: basis functions per task dimension of the stroke DMP.
        posture_joint: arm joint (0..6) whose nullspace target the posture coordinate moves.
        cost: ``PoolCost`` (Eq. 4.5).
        weld_torquescale: torquescale of the ``cue_grip`` weld (``None`` keeps the scene's 1).
            With 1 the weld weighs a rotation of 1 rad like 1 m, which for a 0.55 m cue is soft:
            in a 1 s forward stroke the cue tip sagged 3 cm (2 ms step) to 11 cm (4 ms step) off
            the cue line relative to the hand, and passed under the ball; with 10 it stays
            within 5 mm at either step (MuJoCo, same controller).
        arm_torque_scale: factor on the torque limits (``ctrlrange``) of the seven arm motors.
            Full mode halves them: the full-strength arm reaches launch speed within the 2 cm
            between tip and ball, so nothing asks for the thesis's back-swing
            (``experiments/pi2_pool.py`` has the measurements).
        stroke_duration: duration (s) of the demonstrated stroke (thesis: 1 s).
        follow_through: m the demonstrated tip moves (2 cm to the ball, 6 cm on).
        success_tolerance: |x_e| (m) at the scan line within which a stroke succeeds (default
            the ball's radius: the ball passes over the target point).
    """

    n_steps: int = 600
    n_substeps: int = 1
    timestep: float = 0.004
    n_basis: int = 10
    posture_joint: int = 2
    cost: PoolCost = PoolCost()
    weld_torquescale: float | None = WELD_TORQUESCALE
    arm_torque_scale: float = 0.5
    stroke_duration: float = 1.0
    follow_through: float = 0.08
    success_tolerance: float = BALL_RADIUS

    def __post_init__(self):
        for name in ("n_steps", "n_substeps", "n_basis"):
            _positive_int(name, getattr(self, name))
        for name in ("timestep", "arm_torque_scale", "stroke_duration", "success_tolerance"):
            _positive(name, getattr(self, name))
        if self.weld_torquescale is not None:
            _positive("weld_torquescale", self.weld_torquescale)
        if isinstance(self.posture_joint, bool) or self.posture_joint not in range(7):
            raise ValueError(f"posture_joint must be in 0..6, got {self.posture_joint!r}")
        if not isinstance(self.cost, PoolCost):
            raise ValueError(f"cost must be a PoolCost, got {type(self.cost).__name__}")
        if not np.isfinite(self.follow_through):
            raise ValueError(f"follow_through must be finite, got {self.follow_through!r}")
        if self.demo_samples < 2:
            raise ValueError(
                f"stroke_duration ({self.stroke_duration} s) must span at least one control "
                f"step of {self.dt} s"
            )

    @property
    def dt(self) -> float:
        """Control period (s), also the DMP integration step."""
        return self.n_substeps * self.timestep

    @property
    def horizon(self) -> float:
        """Rollout duration (s)."""
        return self.n_steps * self.dt

    @property
    def demo_samples(self) -> int:
        """Samples of the demonstrated stroke (``stroke_duration / dt + 1``)."""
        return int(round(self.stroke_duration / self.dt)) + 1

    @property
    def dmp_config(self) -> dmp.DMPConfig:
        """5-D ``DMPConfig`` of the stroke in task coordinates."""
        return dmp.DMPConfig(N_TASK, n_basis=self.n_basis)

    @property
    def controller(self) -> ControllerConfig:
        """Cartesian arm, no force loop, fingers on their position PD only."""
        return ControllerConfig(
            arm="cartesian", force=False, finger_force=False, n_substeps=self.n_substeps
        )


def steps_for(horizon: float, dt: float) -> int:
    """Control steps of a ``horizon`` (s) at control period ``dt`` (s), rounded."""
    return int(round(horizon / dt))


def default_config() -> PoolConfig:
    """Full mode of ``experiments/pi2_pool.py`` (a GPU): 2.4 s = 600 steps of 4 ms, one physics
    step per control step, half the arm's torque limits."""
    return PoolConfig()


def quick_config() -> PoolConfig:
    """Quick mode of ``experiments/pi2_pool.py`` (a 2-core CPU): 2.2 s = 275 control steps of
    8 ms (two 4 ms physics steps), the arm at full strength (at half strength 16 x 12 noisy
    rollouts learn nothing; see the experiment's docstring)."""
    return PoolConfig(
        n_steps=steps_for(2.2, 2 * 0.004), n_substeps=2, timestep=0.004, arm_torque_scale=1.0
    )


def pi2_config(
    config: PoolConfig,
    n_rollouts: int,
    *,
    noise_std=THESIS_NOISE_STD,
    noise_decay: float = 0.97,
    sensitivity: float = 10.0,
) -> pi2.PI2Config:
    """The ``PI2Config`` of the stroke (Sec. 4.3.5): the thesis's exploration noise and R = 0.

    No control cost: for strokes that all miss the line the control cost would be the only cost
    that differs, and the min-max normalised exponent would then pull the policy towards weaker
    strokes.
    """
    return pi2.PI2Config(
        config.dmp_config,
        config.n_steps,
        config.dt,
        n_rollouts=n_rollouts,
        noise_std=tuple(noise_std),
        noise_decay=noise_decay,
        control_cost=0.0,
        sensitivity=sensitivity,
    )


class PoolGeometry(NamedTuple):
    """Task and table frames from the home keyframe (a pytree of arrays, world frame).

    Attributes:
        origin: [3] pivot of the task frame on the cue axis (at the bridge).
        rot: [3, 3] task frame axes as columns (x: home cue axis towards the ball).
        hand_pos: [3] home grasp-site position in the task frame.
        hand_rot: [3, 3] home grasp-site orientation in the task frame.
        tip: [3] home cue tip in the task frame (on its x axis).
        q_home: [7] home arm posture (q_post at posture 0).
        fingers: [3] home proximal finger angles (held).
        table_pos: [3], table_rot: [3, 3] table frame (x towards the far cushion, z up).
        scan_x: [] table-frame x of the scan line.
        target_y: [] table-frame y of the scan target.
        target: [2] table-frame (x, y) of the scan target.
    """

    origin: jax.Array
    rot: jax.Array
    hand_pos: jax.Array
    hand_rot: jax.Array
    tip: jax.Array
    q_home: jax.Array
    fingers: jax.Array
    table_pos: jax.Array
    table_rot: jax.Array
    scan_x: jax.Array
    target_y: jax.Array
    target: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PoolModel:
    """The traced model of the pool task (a pytree; ids static).

    Attributes:
        spec: static ``SceneSpec`` of the pool scene (with the config's timestep).
        cue_tip_site: static site id of ``cue_tip``.
        mjx: ``mjx.Model``.
        geometry: ``PoolGeometry``.
    """

    mjx: mjx.Model
    geometry: PoolGeometry
    spec: SceneSpec = dataclasses.field(metadata=dict(static=True))
    cue_tip_site: int = dataclasses.field(metadata=dict(static=True))


def load(config: PoolConfig):
    """Load the pool scene with ``config``'s physics and resolve the task: ``(MjModel, PoolModel)``.

    Applies the timestep, the stiffer cue weld and the arm torque scale to the ``MjModel`` before
    it is put on the device.
    """
    spec, mj_model = load_scene("pool")
    if not spec.has_arm or len(spec.object_qpos) != 1:
        raise ValueError("the pool scene must hold the arm + hand and one ball")
    mj_model.opt.timestep = config.timestep
    spec = dataclasses.replace(spec, timestep=float(config.timestep))
    if config.weld_torquescale is not None:
        mj_model.eq_data[mj_model.equality("cue_grip").id, 10] = config.weld_torquescale
    mj_model.actuator_ctrlrange[list(spec.arm_act)] *= config.arm_torque_scale
    tip_site = int(mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_SITE, "cue_tip"))
    model = PoolModel(
        mjx=put_model(mj_model),
        geometry=pool_geometry(spec, mj_model),
        spec=spec,
        cue_tip_site=tip_site,
    )
    return mj_model, model


def pool_geometry(spec: SceneSpec, mj_model: mujoco.MjModel, dtype=jnp.float32) -> PoolGeometry:
    """Task frame (pivot at the bridge, x along the home cue) and table frame from the keyframe."""
    d = home_mj_data(spec, mj_model)

    def site(name):
        i = mj_model.site(name).id
        return d.site_xpos[i].copy(), d.site_xmat[i].reshape(3, 3).copy()

    grasp, grasp_rot = site("grasp")
    tip, _ = site("cue_tip")
    bridge, _ = site("bridge")
    scan, _ = site("scan_line")
    target, _ = site("scan_target")
    axis = tip - grasp
    axis /= np.linalg.norm(axis)
    origin = tip + np.dot(bridge - tip, axis) * axis
    lateral = np.cross([0.0, 0.0, 1.0], axis)
    lateral /= np.linalg.norm(lateral)
    rot = np.stack([axis, lateral, np.cross(axis, lateral)], axis=1)
    table = mj_model.body("pool_table").id
    t_pos, t_rot = d.xpos[table].copy(), d.xmat[table].reshape(3, 3).copy()
    scan_t, target_t = t_rot.T @ (scan - t_pos), t_rot.T @ (target - t_pos)
    arr = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    return PoolGeometry(
        origin=arr(origin),
        rot=arr(rot),
        hand_pos=arr(rot.T @ (grasp - origin)),
        hand_rot=arr(rot.T @ grasp_rot),
        tip=arr(rot.T @ (tip - origin)),
        q_home=arr(d.qpos[list(spec.arm_qpos)]),
        fingers=arr(d.qpos[list(spec.finger_qpos)]),
        table_pos=arr(t_pos),
        table_rot=arr(t_rot),
        scan_x=arr(scan_t[0]),
        target_y=arr(target_t[1]),
        target=arr(target_t[:2]),
    )


def rpy_matrix(roll, pitch, yaw):
    """R = Rz(yaw) Ry(pitch) Rx(roll), [3, 3] (roll about the cue axis x)."""
    cr, sr, cp, sp, cy, sy = (f(a) for a in (roll, pitch, yaw) for f in (jnp.cos, jnp.sin))
    one, zero = jnp.ones_like(cr), jnp.zeros_like(cr)
    rx = jnp.stack(
        [jnp.stack([one, zero, zero]), jnp.stack([zero, cr, -sr]), jnp.stack([zero, sr, cr])]
    )
    ry = jnp.stack(
        [jnp.stack([cp, zero, sp]), jnp.stack([zero, one, zero]), jnp.stack([-sp, zero, cp])]
    )
    rz = jnp.stack(
        [jnp.stack([cy, -sy, zero]), jnp.stack([sy, cy, zero]), jnp.stack([zero, zero, one])]
    )
    return rz @ ry @ rx


def task_frame_pose(geometry: PoolGeometry, x: jax.Array):
    """World pose of the moving cue frame at task coordinates ``x`` [5]: (pos [3], rot [3, 3]).

    The cue frame is the task frame turned by R(roll, pitch, yaw) about the pivot and slid by
    ``offset`` along its x axis; at ``x = 0`` it is the task (bridge) frame itself.
    """
    r = geometry.rot @ rpy_matrix(x[1], x[2], x[3])
    return geometry.origin + r[:, 0] * x[0], r


def hand_pose(geometry: PoolGeometry, x: jax.Array):
    """Hand (grasp site) target of task coordinates ``x`` [5]: (pos [3], rot [3, 3])."""
    pos, r = task_frame_pose(geometry, x)
    return pos + r @ geometry.hand_pos, r @ geometry.hand_rot


def tip_position(geometry: PoolGeometry, x: jax.Array) -> jax.Array:
    """[3] world position of the cue tip commanded by task coordinates ``x`` [5]."""
    pos, r = task_frame_pose(geometry, x)
    return pos + r @ geometry.tip


def tip_offset(geometry: PoolGeometry, tip: jax.Array) -> jax.Array:
    """[] offset of a (measured) cue tip ``tip`` [..., 3] along the home cue axis (m)."""
    return (tip - geometry.origin) @ geometry.rot[:, 0] - geometry.tip[0]


def posture(config: PoolConfig, geometry: PoolGeometry, x: jax.Array) -> jax.Array:
    """[7] nullspace posture q_post of Eq. (5.7): home posture, posture coordinate on one joint."""
    return geometry.q_home.at[config.posture_joint].add(x[4])


def hand_reference(geometry: PoolGeometry, x: jax.Array, xd: jax.Array) -> control.ArmReference:
    """Operational-space reference (Eq. 5.7) of a task-space sample (x [5], xd [5])."""
    (pos, rot), (vel, rot_dot) = jax.jvp(lambda y: hand_pose(geometry, y), (x,), (xd,))
    spin = rot_dot @ rot.T  # skew(omega), world frame
    omega = jnp.stack([spin[2, 1], spin[0, 2], spin[1, 0]])
    return control.ArmReference(pos, vel, mat_to_quat(rot), omega)


def stroke_demonstration(n: int, *, follow_through: float = 0.08, aim=(0.0, 0.0, 0.0)):
    """[n, 5] forward stroke without back-swing: minimum-jerk offset 0 -> ``follow_through``.

    The tip starts 2 cm behind the ball (home keyframe) and moves straight through it; the angles
    stay at ``aim`` (roll, pitch, yaw) and the posture at 0. The samples are equally spaced in
    time (the caller's ``dt``; the thesis's demonstration lasts 1 s).
    """
    demo = np.zeros((n, N_TASK))
    demo[:, 0] = follow_through * min_jerk(np.linspace(0.0, 1.0, n))
    demo[:, 1:4] = np.asarray(aim, float)[None]
    return demo


def demonstration(config: PoolConfig, model: PoolModel) -> Demonstration:
    """The demonstrated stroke WITHOUT back-swing (Fig. 4.10 first row) and its fitted DMP.

    ``config.stroke_duration`` s of minimum-jerk tip offset 0 -> ``config.follow_through``,
    sampled every control period and fitted (float32) with ``dmp.fit``: the initial policy.
    """
    del model  # the stroke is defined in task coordinates
    demo = stroke_demonstration(config.demo_samples, follow_through=config.follow_through)
    params = dmp.fit(config.dmp_config, jnp.asarray(demo, jnp.float32), config.dt)
    return Demonstration(trajectory=demo, dt=config.dt, params=params)


class PoolWorld(NamedTuple):
    """Ground truth of the cue ball per control step ([T, ...]; vmapped [K, T, ...]).

    Attributes:
        ball: [T, 3] ball centre in the table frame after the step.
        ball_speed: [T] ball speed after the step (m/s).
    """

    ball: jax.Array
    ball_speed: jax.Array


class PoolSensors(NamedTuple):
    """The measured cue tip per control step ([T, ...]; vmapped [K, T, ...]).

    Attributes:
        tip_offset: [T] cue tip offset along the home cue axis (m).
        tip_error: [T, 2] tip displacement across the home cue axis (task-frame y, z; m): how
            far the tip is off the line through the ball centre.
    """

    tip_offset: jax.Array
    tip_error: jax.Array


class PoolOutcome(NamedTuple):
    """What the scanner and accelerometer report for one rollout (all [] ; vmapped [K]).

    Attributes:
        success: the ball crossed the scan line within ``success_tolerance`` of the target.
        impact: the cue hit the ball (its speed exceeded ``impact_speed``).
        t_impact: time of impact (s from the start; the horizon if no impact).
        reached: the ball centre crossed the scan line.
        t_cross: crossing time (s; inf if not reached).
        t_b: ball travel time of Eq. (4.5), impact to crossing, capped at ``t_b_max``.
        x_e: lateral offset from the target at the crossing (m, signed; 0 if not reached).
        x_e_cost: |x_e| as used in Eq. (4.5) (``x_e_max`` if not reached).
        ball_speed: ball speed at the scan line (m/s; 0 if not reached).
        launch_speed: largest ball speed over the rollout (m/s).
        closest: closest approach of the ball centre to the scan target in the table plane (m).
        min_tip_offset: smallest measured tip offset before impact (m; whole rollout if none).
        backswing: ``min_tip_offset < -backswing_offset``.
        slipped: f of Eq. (4.5): the tip offset went below ``-slip_offset``.
        phi_T: terminal cost Eq. (4.5).
        diverged: the simulation diverged.
    """

    success: jax.Array
    impact: jax.Array
    t_impact: jax.Array
    reached: jax.Array
    t_cross: jax.Array
    t_b: jax.Array
    x_e: jax.Array
    x_e_cost: jax.Array
    ball_speed: jax.Array
    launch_speed: jax.Array
    closest: jax.Array
    min_tip_offset: jax.Array
    backswing: jax.Array
    slipped: jax.Array
    phi_T: jax.Array
    diverged: jax.Array


def terminal_cost(cost: PoolCost, t_b, x_e, slipped, reached):
    """Eq. (4.5): phi_T = w1 t_b^2 + w2 x_e^2 + w3 f, with the caps for a ball that never arrives.

    Args:
        cost: ``PoolCost`` (weights and caps).
        t_b: [...] ball travel time (s), ignored where not ``reached``.
        x_e: [...] lateral offset at the scan line (m), ignored where not ``reached``.
        slipped: [...] bool, f(x_offset) of Eq. (4.5).
        reached: [...] bool, the ball crossed the scan line.

    Returns:
        [...] phi_T.
    """
    t_b = jnp.where(reached, jnp.minimum(t_b, cost.t_b_max), cost.t_b_max)
    x_e = jnp.where(reached, jnp.minimum(jnp.abs(x_e), cost.x_e_max), cost.x_e_max)
    return cost.w_time * t_b**2 + cost.w_target * x_e**2 + cost.w_slip * slipped.astype(t_b.dtype)


def outcome(config: PoolConfig, model: PoolModel, trace: Trace) -> PoolOutcome:
    """Scanner/accelerometer read-out and Eq. (4.5) of one rollout's ``trace`` (vmap for [K])."""
    c = config.cost
    geometry = model.geometry
    dt = config.dt
    world, sensors = trace.world, trace.sensors
    n = world.ball_speed.shape[0]
    dtype = world.ball_speed.dtype
    t_end = jnp.arange(1, n + 1, dtype=dtype) * dt  # time at the end of each control step
    steps = jnp.arange(n)
    moving = world.ball_speed > c.impact_speed
    impact = jnp.any(moving)
    i_hit = jnp.where(impact, jnp.argmax(moving), n)
    t_impact = jnp.where(impact, t_end[jnp.minimum(i_hit, n - 1)], n * dt)
    before = steps < i_hit
    big = jnp.asarray(jnp.finfo(dtype).max, dtype)
    min_tip = jnp.min(jnp.where(before, sensors.tip_offset, big))
    min_tip = jnp.where(jnp.any(before), min_tip, jnp.min(sensors.tip_offset))

    x = world.ball[:, 0]
    over = x >= geometry.scan_x
    reached = jnp.any(over)
    i = jnp.argmax(over)
    prev = jnp.maximum(i - 1, 0)
    # Linear interpolation between the last step before and the first step past the line.
    x0, x1 = x[prev], x[i]
    frac = jnp.where((i > 0) & (x1 > x0), (geometry.scan_x - x0) / (x1 - x0 + (x1 <= x0)), 1.0)
    frac = jnp.clip(frac, 0.0, 1.0)
    lerp = lambda a: a[prev] + frac * (a[i] - a[prev])  # noqa: E731
    t_lin = jnp.where(i > 0, t_end[prev] + frac * dt, t_end[0])
    t_cross = jnp.where(reached, t_lin, jnp.inf)
    x_e = jnp.where(reached, lerp(world.ball[:, 1]) - geometry.target_y, 0.0)
    speed = jnp.where(reached, lerp(world.ball_speed), 0.0)
    t_b = jnp.where(reached, t_lin - t_impact, c.t_b_max)
    closest = jnp.min(jnp.linalg.norm(world.ball[:, :2] - geometry.target[None], axis=-1))
    slipped = jnp.min(sensors.tip_offset) < -c.slip_offset
    phi = terminal_cost(c, t_b, x_e, slipped, reached)
    ok = ~trace.diverged & jnp.isfinite(phi)
    return PoolOutcome(
        success=reached & (jnp.abs(x_e) <= config.success_tolerance) & ok,
        impact=impact,
        t_impact=t_impact,
        reached=reached,
        t_cross=t_cross,
        t_b=jnp.where(reached, jnp.minimum(t_b, c.t_b_max), c.t_b_max),
        x_e=x_e,
        x_e_cost=jnp.where(reached, jnp.minimum(jnp.abs(x_e), c.x_e_max), c.x_e_max),
        ball_speed=speed,
        launch_speed=jnp.max(world.ball_speed),
        closest=closest,
        min_tip_offset=min_tip,
        backswing=min_tip < -c.backswing_offset,
        slipped=slipped,
        phi_T=phi,
        diverged=trace.diverged,
    )


def cost(config: PoolConfig, model: PoolModel, trace: Trace):
    """``(costs [T], valid [])``: zero immediate costs, phi_T of Eq. (4.5) at the last step;
    invalid when the simulation diverged or phi_T is not finite."""
    out = outcome(config, model, trace)
    n = trace.valid.shape[0]
    costs = jnp.zeros((n,), out.phi_T.dtype).at[-1].set(out.phi_T)
    return costs, ~out.diverged & jnp.isfinite(out.phi_T)


def reset(config: PoolConfig, model: PoolModel, key: jax.Array) -> SimState:
    """The home keyframe (ball at rest against its stop, cue tip 2 cm behind it), at rest.

    The pool scene has no reset noise (the apparatus returns the ball to the same place), so
    every key gives the same state.
    """
    del config
    return sim_reset(model.spec, model.mjx, key)


def rollout(config: PoolConfig, model: PoolModel, state: SimState, params: dmp.DMPParams) -> Trace:
    """Execute one 5-D task-space DMP stroke in MJX (pure; vmap over ``params`` for K rollouts).

    Per control step: DMP step (Eq. 3.5), task frame -> hand pose and velocity, then
    ``controller_step``: Eq. (5.6)-(5.7) with the posture coordinate in q_post, fingers held by
    PD + gravity compensation, ``n_substeps`` physics steps.

    Args:
        config: static ``PoolConfig``.
        model: ``PoolModel``.
        state: initial ``SimState`` (``reset``).
        params: ``DMPParams`` of the stroke (weights [5, B], start/goal [5], tau []).

    Returns:
        ``Trace`` with ``plan`` [T, 5], ``world`` ``PoolWorld``, ``sensors`` ``PoolSensors``.
    """
    check_shape("weights", params.weights, (N_TASK, config.n_basis))
    spec, geometry, mjx_model = model.spec, model.geometry, model.mjx
    cfg, dt, ctrl_cfg = config.dmp_config, config.dt, config.controller
    gains = default_gains(state.data.qpos.dtype)
    fingers = FingerReference(geometry.fingers)
    ball_q, ball_v = spec.object_qpos[0], spec.object_dof[0]
    base = state.data.ctrl

    def body(carry, _):
        sim_state, dmp_s, ctrl_s = carry
        new_dmp = dmp.step(cfg, params, dmp_s, dt)
        x, xd = dmp_s.pos, dmp_s.vel / dmp_s.tau
        command = Command(
            arm=hand_reference(geometry, x, xd),
            q_post=posture(config, geometry, x),
            fingers=fingers,
            ctrl=base,
        )
        new, ctrl_s, _ = controller_step(
            spec, ctrl_cfg, mjx_model, sim_state, ctrl_s, command, gains
        )
        d = new.data
        ball = geometry.table_rot.T @ (d.qpos[ball_q : ball_q + 3] - geometry.table_pos)
        tip = geometry.rot.T @ (d.site_xpos[model.cue_tip_site] - geometry.origin) - geometry.tip
        out = (
            x,
            tip[0],
            tip[1:],
            ball,
            jnp.linalg.norm(d.qvel[ball_v : ball_v + 3]),
            ~new.diverged,
            d.qpos,
        )
        return (new, new_dmp, ctrl_s), out

    init = (state, dmp.init_state(cfg, params), init_controller(spec, state.data))
    (final, _, _), (plan, tip, across, ball, speed, valid, qpos) = jax.lax.scan(
        body, init, None, length=config.n_steps
    )
    return Trace(
        plan=plan,
        world=PoolWorld(ball, speed),
        sensors=PoolSensors(tip, across),
        valid=valid,
        diverged=final.diverged,
        qpos=qpos,
    )


class PoolAux(NamedTuple):
    """What ``learner_aux`` returns from a batch of K' rollouts.

    Attributes:
        outcome: ``PoolOutcome`` with leaves [K'] (every rollout).
        trace: ``Trace`` of the FIRST rollout only, leaves [1, T, ...].
    """

    outcome: PoolOutcome
    trace: Trace


def learner_aux(batch) -> PoolAux:
    """``aux`` for ``tasks.pi2_rollouts``: outcomes of all rollouts, the trace of the first only.

    With ``pi2.learner(..., noiseless=True)`` the first row of the batch is the noiseless
    policy, and the learner reports ``noiseless_aux`` = row 0 and ``aux`` = rows D.. (the noisy
    ones). The trace is kept as a [1, T, ...] slice, so ``info.noiseless_aux.trace`` is the
    noiseless rollout's trace ([T, ...]) while ``info.aux.trace`` is empty ([0, T, ...]): the
    jitted update returns the K outcomes and one trace, never K full traces (at K = 10^4 and
    600 steps those would be about 0.3 GB per update).
    """
    return PoolAux(batch.outcome, jax.tree.map(lambda a: a[:1], batch.trace))


def learner(
    task: Task, config: pi2.PI2Config, *, mesh=None, state: SimState | None = None
) -> pi2.Learner:
    """The PI² learner of the stroke (Table 4.1): ``pi2.learner`` over ``tasks.pi2_rollouts``.

    One jitted ``update(pi2_state, key)``: Step 1 samples the noise with ``key`` itself (no
    environment key: the scene is not randomised), the noiseless current policy is rolled out
    in front of the K noisy ones (as D copies on a mesh of D devices), Eq. (4.5), Steps 2-5.
    ``info.noiseless_aux`` is that rollout's ``PoolAux`` (outcome and trace), ``info.aux`` the
    noisy rollouts' outcomes (``learner_aux``).

    Args:
        task: the loaded ``"pool"`` task.
        config: ``PI2Config`` (``pi2_config``).
        mesh: optional ``pi2.rollout_mesh`` to split the rollouts over (K divisible by it).
        state: optional start state (default: ``reset``, computed inside the program).
    """
    config.check_horizon(task.config.n_steps, task.config.dt)
    rollouts = pi2_rollouts(task, state=state, aux=learner_aux)
    return pi2.learner(config, rollouts, noiseless=True, mesh=mesh)


register("pool", sys.modules[__name__])
