"""Task ``"box_flip"``: flip a box upright with chopsticks (thesis Sec. 4.3.6, Eq. 4.6-4.7,
Fig. 4.18; the failure detection of Sec. 5.2.1 records its robot signals).

Scene ``box`` (models/box_scene.xml + chopsticks.xml): two task-frame grippers, each pinching a free
chopstick, and a 20 x 12 x 5 cm box lying flat on the table. The box is flipped by rolling it
about its long (x) axis onto a long side face (|gamma| from 0 to pi/2).

12-D task space (the DMP of Sec. 4.3.6). For chopstick c in (1, 2), dimensions 6c-6 .. 6c-1 are
    (x, y, z)            world position of the chopstick tip (site ``cs{c}_tip``), metres;
    (roll, pitch, yaw)   chopstick orientation as intrinsic x-y'-z'' angles, radians:
                         R = R_x(roll) R_y(pitch) R_z(yaw) relative to the home orientation
                         (chopstick along +y). These are exactly the gripper's hinge angles,
                         because MuJoCo composes the joints of one body in order (x, y, z slides
                         in the world frame, then the roll, pitch and yaw hinges).
With the chopstick rigidly held (no slip), its tip is at p_grip + R d, where d [3] is the tip
offset in the gripper frame at home (0, 0.174, 0). The servo targets are therefore (closed form,
``tip_poses_to_ctrl``)
    slides = p_tip - R d - p0,   hinges = (roll, pitch, yaw),   grip motor = its home force,
with p0 the gripper's home position. The chopsticks can still slip and pivot in the pads; the map
is the nominal one, as on the robot. The targets go to the pose servos through the one control
step (``jaxasm.sim.controller.controller_step`` with ``arm="none"``: no arm, ``Command.ctrl`` is
sent as is).

Costs, with the thesis weights (w1..w5) = (50, 200, 0.1, 1.0, 0.1) and the corrections of the
DESIGN.md errata:
    Eq. (4.6)  phi_T = w1 max(gamma_max - pi/2, 0)^10 + w2 f(gamma_T),
               f = 1 if |gamma_T - pi/2| >= 0.1 else 0 (as printed, f = 1 when upright, which
               rewards failure), and the gamma_max term applies to overshoot beyond upright only
               (as printed, (pi/2)^10 w1 = 4.5e3 for every successful flip dwarfs w2).
               gamma = |roll| of the box, roll = atan2(R_21, R_22) of its rotation matrix (its
               rotation about the long axis; either direction counts).
    Eq. (4.7)  phi(t) = (w3 a_b(t) + w4 p(t) + w5 a_g(t)) dt_ctrl with
               a_b = |a_box|^2, a_box = R_box acc_box - (0, 0, g): the box's linear acceleration
                     from its IMU (a raw accelerometer reads +g at rest), world frame;
               p   = sum of the four pad pressure (touch) sensors, N (it includes the 4 x 10 N
                     grip, a per-step constant that PI²'s per-step normalisation ignores);
               a_g = sum over both grippers of |band-passed accelerometer|^2 (``band_pass``).
               The state cost is a rate times the control period dt_ctrl, so the weights do not
               depend on the control rate (at the thesis's 100 Hz IMU rate the factor is 0.01).
    Shaping (a modelling choice, ``rise_cost``; ``BoxFlipConfig.rise_credit``, default w2):
               phi_T += w2 max(1 - gamma_max / BALANCE, 0), so a box that rose close to the
               balance point (67 degrees) and fell back costs less than one that never moved.
               Without it, no rollout of the early updates succeeds in the thesis-like
               environments and PI² learns only gentleness (it pushed less: 0 % success after 12
               updates, and the wide-range success fell from 0.28 to 0.0, seed 11).
Costs[t] holds phi(t), with phi_T added at the last step (the ``jaxasm.pi2`` convention).

Success (``success``): |gamma_T - pi/2| < 0.1 (f = 0) and gamma_max - pi/2 < ``OVERSHOOT_TOL``
(the box did not rock past upright by more than 0.3 rad; it would topple at 0.395 rad).

Randomisation (per rollout, ``reset`` and ``randomize``): box pose +-2 mm, +-0.02 rad
(``TASK_NOISE``; the scene default +-5 mm is larger than the few millimetres of push the flip
relies on: the position servos then either miss the box or shove it across the table), box
friction x0.7-1.3 and mass x0.8-1.2 (``sim.DEFAULT_RANDOMIZATION``, the "wide" range).
``tasks.batch_environments`` draws them with the key splits of ``sim.reset_batch``. The
"thesis-like" environments (``randomization=None``, ``THESIS_LIKE``) keep the pose noise and the
nominal friction and mass: the thesis flipped one box on one table, its trials varied by the box
pose and the robot. In the wide range no push up the near face wins a box whose friction factor
is below 0.9 (the tips slide up the face and over its top edge while the box slides; 0 of the
trials below 0.9 for each of 7 demonstration shapes tried: contact height 2-4.5 cm, push 2-8 mm,
lift 2-12 mm, sweep 1.25-1.4 rad), so about a third of the wide draws are unwinnable for this
strategy (``success_by_bin`` reports success per friction and mass bin).

Protocol (``jaxasm.sim.tasks.base``):

* ``BoxFlipConfig`` (``default_config()``: the 4 s movement of the thesis's demonstration, 2 ms
  physics, 4 ms control, 60 kernels) and ``load -> (MjModel, BoxFlipModel)`` (static ids and the
  ``mjx.Model``);
* ``rollout(config, model, state, params: DMPParams) -> Trace``: the DMP's tip-pose plan [T, 12]
  tracked by the pose servos; ``trace.plan`` [T, 12], ``trace.world`` ``BoxWorld`` (box roll,
  IMU and chopstick-box contacts: they define success, cost and failure type, never a detector
  input), ``trace.sensors`` [T, 46] every robot signal (``model.robot_names``: servo position,
  velocity and effort of both grippers, the gripper accelerometers and the four pads), read
  after each control step;
* ``cost`` Eq. (4.6) + (4.7); ``outcome -> BoxFlipOutcome``; ``demonstration``: the hand-designed
  flip and its DMP (``dmp.fit`` by ridge regression).

Two rollout back-ends with the same model, randomisation draws and costs (``runner``):
    ``"native"``  MuJoCo's C rollouts on CPU threads (``native_batch``; quick mode: MJX on a
                  2-core CPU runs about 1,200 physics steps/s at batch 100 after a 2-4 min
                  compile, MuJoCo's C rollouts about 4,500 on two threads);
    ``"mjx"``     jitted MJX rollouts (``tasks.batch_rollouts``; full mode, GPU).
PI² learns through the one learner, ``pi2.learner`` (``learn``: with ``tasks.pi2_rollouts`` on
MJX, with ``native_batch`` and ``jit=False`` on the native back-end), with the learning curve of
Fig. 4.18 evaluated on randomised noiseless rollouts after every update.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
import sys
import time
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from jaxasm import asm, dmp, pi2
from jaxasm._progress import eta_s, format_duration
from jaxasm.geometry import min_jerk, min_jerk_keyframes
from jaxasm.sim import env
from jaxasm.sim.controller import (
    Command,
    ControllerConfig,
    controller_step,
    default_gains,
    init_controller,
)
from jaxasm.sim.scene import SceneSpec, load_scene, sensor_slice
from jaxasm.sim.spatial import quat_mul, yaw_quat
from jaxasm.sim.tasks.base import (
    Batch,
    Demonstration,
    Task,
    Trace,
    batch_rollouts,
    pi2_rollouts,
    register,
)

# Thesis weights of Eq. (4.6)-(4.7).
W1, W2, W3, W4, W5 = 50.0, 200.0, 0.1, 1.0, 0.1
UPRIGHT_TOL = 0.1  # rad, |gamma_T - pi/2| below which f(gamma_T) = 0 (Eq. 4.6)
OVERSHOOT_TOL = 0.3  # rad past upright that still counts as a success (not overshot)
BAND = (5.0, 1000.0)  # Hz, band of the gripper accelerations (Sec. 4.3.6)
# Exploration std of Sec. 4.3.6 per chopstick (x, y, z, roll, pitch, yaw).
THESIS_NOISE = (0.01, 0.04, 0.06, 0.2, 0.5, 0.2)
SERVOS = ("x", "y", "z", "roll", "pitch", "yaw")
N_DIMS = 12
# Box pose noise of the task (module docstring: the scene default is too large).
TASK_NOISE = env.ResetNoise(object_pos=0.002, object_yaw=0.02)
# Failure types of one flip (``failure_type``), for the detector's recall per type (Sec. 5.2.1).
FAILURE_TYPES = ("success", "slid", "fell_back", "chopstick_slip", "overshot", "dropped")
ROSE = 0.3  # rad: a box that never rolled this far slid (or stood) instead of tipping
BALANCE = float(np.deg2rad(67.0))  # rad: past it the box falls onto its far face by itself
GRIP_PRESSURE = 1.0  # N: both pads of a gripper reading less have lost its chopstick (~10 N held)
THESIS_LIKE = None  # ``BoxFlipConfig.randomization`` of the thesis-like environments (docstring)
# Bin edges of the wide range's factors for ``success_by_bin`` (friction x0.7-1.3, mass x0.8-1.2).
FRICTION_BINS = (0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3)
MASS_BINS = (0.8, 0.9, 1.0, 1.1, 1.2)


def _is_real(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _check_positive(name, value, kind=float):
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be a positive int, got {value!r}")
    elif not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be positive, got {value!r}")


@dataclasses.dataclass(frozen=True)
class BoxFlipConfig:
    """Static settings of the box flip (hashable; a static argument).

    Attributes:
        duration: rollout and demonstration length (s), rounded to whole control steps (at
            least 2); the thesis's demonstration lasted 4 s. The demonstration's DMP has tau =
            duration - dt: a few control steps (tau ~ 10 dt) are too short for the explicit
            integration of its transformation system, whose plan then oscillates (short test
            configs roll out a longer DMP's beginning instead).
        n_substeps: physics steps per control step (dt_ctrl = n_substeps * timestep).
        timestep: physics step (s), applied to the scene (its file says 2 ms).
        n_basis: kernels per DMP dimension. 60 reproduce the demonstration to 1 mm / 1 mrad (20
            kernels: 2.4 cm), which matters for a push of a few millimetres.
        s_min: phase at the end of the movement (alpha = -ln s_min, Eq. 3.4 footnote), 0.05 and
            not 0.001: the flip happens late in the 4 s movement (the sweep ends at 3 s), and
            the forcing term, through which PI² explores, is scaled by s; with s_min = 0.001
            the exploration at 3 s is 1/50 of its early size (0.2 mm in z at the thesis's
            noise), so the end of the sweep could not be learned. With 0.05 it is 2 mm.
        reset_noise: box pose noise at reset (``TASK_NOISE``).
        randomization: per-rollout friction and mass ranges (``None``: the nominal model).
        height, depth, lift, follow, withdraw: shape of the demonstration
            (``demonstration_poses``): contact height on the near face (m), push into the face
            and up along it (m), sweep angle (rad) and withdrawal distance (m).
        rise_credit: weight of the shaping term ``rise_cost`` added to Eq. (4.6) (default w2;
            0 gives the corrected Eq. 4.6 alone).
    """

    duration: float = 4.0
    n_substeps: int = 2
    timestep: float = 0.002
    n_basis: int = 60
    s_min: float = 0.05
    reset_noise: env.ResetNoise = TASK_NOISE
    randomization: env.Randomization | None = env.DEFAULT_RANDOMIZATION
    height: float = 0.03
    depth: float = 0.004
    lift: float = 0.002
    follow: float = 1.25
    withdraw: float = 0.05
    rise_credit: float = W2

    def __post_init__(self):
        _check_positive("n_substeps", self.n_substeps, int)
        _check_positive("n_basis", self.n_basis, int)
        for name in ("duration", "timestep", "s_min", "height", "follow"):
            _check_positive(name, getattr(self, name))
        credit = self.rise_credit
        if not (_is_real(credit) and math.isfinite(credit) and credit >= 0):
            raise ValueError(f"rise_credit must be finite and >= 0, got {self.rise_credit!r}")
        if not self.s_min < 1:
            raise ValueError(f"s_min must lie in (0, 1), got {self.s_min!r}")
        if not isinstance(self.reset_noise, env.ResetNoise):
            raise ValueError(f"reset_noise must be a sim.ResetNoise, got {self.reset_noise!r}")
        if self.randomization is not None and not isinstance(self.randomization, env.Randomization):
            raise ValueError(
                f"randomization must be a sim.Randomization or None, got {self.randomization!r}"
            )

    @property
    def dt(self) -> float:
        """Control period dt_ctrl (s), also the DMP integration step."""
        return self.n_substeps * self.timestep

    @property
    def n_steps(self) -> int:
        """Control steps of a rollout (``duration`` rounded, at least 2)."""
        return max(2, int(round(self.duration / self.dt)))

    @property
    def horizon(self) -> float:
        """Rollout duration in seconds (n_steps * dt)."""
        return self.n_steps * self.dt

    @property
    def dmp_config(self) -> dmp.DMPConfig:
        """The 12-D DMP of Sec. 4.3.6 (one canonical system, 12 transformation systems)."""
        return dmp.DMPConfig(N_DIMS, n_basis=self.n_basis, s_min=self.s_min)

    @property
    def controller(self) -> ControllerConfig:
        """No arm: the servo targets are the control (``Command.ctrl``)."""
        return ControllerConfig(arm="none", n_substeps=self.n_substeps)


def default_config() -> BoxFlipConfig:
    """The experiment's task (quick and full mode alike): 4 s = 1000 control steps of 4 ms."""
    return BoxFlipConfig()


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class BoxFlipModel:
    """The traced model of the box flip (a pytree: ``mjx`` traced, the ids static).

    Attributes:
        mjx: ``mjx.Model`` of the box scene.
        spec: ``SceneSpec`` of the ``box`` scene (with the config's timestep).
        origin: ((x, y, z), (x, y, z)) home position of each gripper, p0.
        tip_offset: ((x, y, z), (x, y, z)) chopstick tip in its gripper's frame at home, d.
        servo_act: [12] actuator ids of the pose servos (chopstick 1 x..yaw, chopstick 2 x..yaw).
        grip_act: [2] actuator ids of the grip-force motors.
        grip_force: home force of the grip motors (N).
        box_body: body id of the box.
        box_acc: sensordata address of the box IMU accelerometer (3 values).
        box_contact: sensordata address of the two chopstick-box contact sensors (contacts
            found, 0 or 1 each; ground truth like the box IMU, not robot signals).
        robot_signals: sensordata addresses of every robot signal (servo position, velocity,
            effort of both grippers; gripper accelerometers; pad sensors), in ``robot_names``
            order. The box IMU and pose are excluded (they define success, Sec. 5.2).
        robot_names: names of ``robot_signals``.
        gripper_acc: (start, stop) of the gripper accelerometers' 2 x 3 columns in the robot
            signals (contiguous: a slice, whose reduction XLA orders as the native back-end's).
        pads: (start, stop) of the four pad touch sensors' columns in the robot signals.
    """

    mjx: mjx.Model
    spec: SceneSpec = dataclasses.field(metadata=dict(static=True))
    origin: tuple = dataclasses.field(metadata=dict(static=True))
    tip_offset: tuple = dataclasses.field(metadata=dict(static=True))
    servo_act: tuple = dataclasses.field(metadata=dict(static=True))
    grip_act: tuple = dataclasses.field(metadata=dict(static=True))
    grip_force: float = dataclasses.field(metadata=dict(static=True))
    box_body: int = dataclasses.field(metadata=dict(static=True))
    box_acc: int = dataclasses.field(metadata=dict(static=True))
    box_contact: int = dataclasses.field(metadata=dict(static=True))
    robot_signals: tuple = dataclasses.field(metadata=dict(static=True))
    robot_names: tuple = dataclasses.field(metadata=dict(static=True))
    gripper_acc: tuple = dataclasses.field(metadata=dict(static=True))
    pads: tuple = dataclasses.field(metadata=dict(static=True))


def _columns(names: list[str], wanted: list[str]) -> tuple[int, int]:
    start = names.index(wanted[0])
    if names[start : start + len(wanted)] != wanted:
        raise ValueError(f"signals {wanted} must be contiguous in the robot signals")
    return start, start + len(wanted)


def _box_contact(spec: SceneSpec) -> int:
    start = sensor_slice(spec, "chopstick1_box").start
    if sensor_slice(spec, "chopstick2_box").start != start + 1:
        raise ValueError("the chopstick-box contact sensors must be adjacent, chopstick 1 first")
    return start


def load(config: BoxFlipConfig) -> tuple[mujoco.MjModel, BoxFlipModel]:
    """Load the ``box`` scene with ``config``'s timestep and resolve the ids (once, outside jit).

    Raises:
        ValueError: a part missing from the scene.
    """
    spec, mj_model = load_scene("box")
    mj_model.opt.timestep = config.timestep
    spec = dataclasses.replace(spec, timestep=float(config.timestep))

    def named(kind, name):
        i = mujoco.mj_name2id(mj_model, kind, name)
        if i < 0:
            raise ValueError(f"{kind.name} {name!r} missing from scene {spec.name!r}")
        return int(i)

    origin, offset = [], []
    for c in (1, 2):
        g = named(mujoco.mjtObj.mjOBJ_BODY, f"cs{c}_gripper")
        origin.append(tuple(float(v) for v in mj_model.body_pos[g]))
        s = named(mujoco.mjtObj.mjOBJ_SITE, f"cs{c}_tip")
        stick = int(mj_model.site_bodyid[s])
        # Tip in the chopstick frame; at home the chopstick frame coincides with the gripper's.
        offset.append(
            tuple(float(v) for v in mj_model.body_pos[stick] + mj_model.site_pos[s] - origin[-1])
        )
    servo = tuple(named(mujoco.mjtObj.mjOBJ_ACTUATOR, f"cs{c}_{a}") for c in (1, 2) for a in SERVOS)
    grip = tuple(named(mujoco.mjtObj.mjOBJ_ACTUATOR, f"cs{c}_grip") for c in (1, 2))
    names = [f"cs{c}_{a}_{kind}" for c in (1, 2) for kind in ("pos", "vel", "frc") for a in SERVOS]
    names += [f"cs{c}_acc_{ax}" for c in (1, 2) for ax in "xyz"]
    names += [f"cs{c}_pad_{s}" for c in (1, 2) for s in "ab"]
    adr = []
    for n in names:
        base = n[:-2] if n.split("_")[-2] == "acc" else n
        adr.append(sensor_slice(spec, base).start + ("xyz".index(n[-1]) if base != n else 0))
    model = BoxFlipModel(
        mjx=env.put_model(mj_model),
        spec=spec,
        origin=tuple(origin),
        tip_offset=tuple(offset),
        servo_act=servo,
        grip_act=grip,
        grip_force=float(mj_model.key_ctrl[spec.home_key][grip[0]]),
        box_body=named(mujoco.mjtObj.mjOBJ_BODY, "box"),
        box_acc=sensor_slice(spec, "box_acc").start,
        box_contact=_box_contact(spec),
        robot_signals=tuple(adr),
        robot_names=tuple(names),
        gripper_acc=_columns(names, [f"cs{c}_acc_{ax}" for c in (1, 2) for ax in "xyz"]),
        pads=_columns(names, [f"cs{c}_pad_{s}" for c in (1, 2) for s in "ab"]),
    )
    return mj_model, model


# --------------------------------------------------------------------------------------------
# 12-D task map


def rotation_xyz(angles: jax.Array) -> jax.Array:
    """R = R_x(roll) R_y(pitch) R_z(yaw) for angles [..., 3] -> [..., 3, 3]."""
    r, p, y = angles[..., 0], angles[..., 1], angles[..., 2]
    cr, sr, cp, sp, cy, sy = jnp.cos(r), jnp.sin(r), jnp.cos(p), jnp.sin(p), jnp.cos(y), jnp.sin(y)
    one, zero = jnp.ones_like(r), jnp.zeros_like(r)
    rx = jnp.stack([one, zero, zero, zero, cr, -sr, zero, sr, cr], -1)
    ry = jnp.stack([cp, zero, sp, zero, one, zero, -sp, zero, cp], -1)
    rz = jnp.stack([cy, -sy, zero, sy, cy, zero, zero, zero, one], -1)
    shape = (*r.shape, 3, 3)
    return rx.reshape(shape) @ ry.reshape(shape) @ rz.reshape(shape)


def tip_poses_to_servo(model: BoxFlipModel, poses: jax.Array) -> jax.Array:
    """Servo targets [..., 12] (per chopstick: x, y, z slides; roll, pitch, yaw hinges) of tip
    poses [..., 12] (module docstring: slides = p_tip - R d - p0, hinges = the angles)."""
    poses = jnp.asarray(poses)
    out = []
    lead = (1,) * (poses.ndim - 1)
    for c in range(2):
        pose = poses[..., 6 * c : 6 * c + 6]
        rot = rotation_xyz(pose[..., 3:])
        d = jnp.asarray(model.tip_offset[c], poses.dtype)
        p0 = jnp.asarray(model.origin[c], poses.dtype).reshape(*lead, 3)
        out += [pose[..., :3] - rot @ d - p0, pose[..., 3:]]
    return jnp.concatenate(out, -1)


def tip_poses_to_ctrl(model: BoxFlipModel, poses: jax.Array) -> jax.Array:
    """Full ``ctrl`` [..., nu]: servo targets of ``poses`` [..., 12], grip motors at home force."""
    servo = tip_poses_to_servo(model, poses)
    shape = (*servo.shape[:-1], model.spec.nu)
    ctrl = jnp.zeros(shape, servo.dtype).at[..., np.asarray(model.servo_act)].set(servo)
    return ctrl.at[..., np.asarray(model.grip_act)].set(model.grip_force)


def home_tip_poses(model: BoxFlipModel) -> np.ndarray:
    """[12] tip poses at home (servos at zero)."""
    return np.concatenate(
        [
            np.concatenate([np.add(model.origin[c], model.tip_offset[c]), np.zeros(3)])
            for c in (0, 1)
        ]
    )


# --------------------------------------------------------------------------------------------
# Signals and costs


def band_pass(x: jax.Array, dt: float, band: tuple[float, float] = BAND) -> jax.Array:
    """Band-pass of Eq. (4.7) (errata): 2nd-order Butterworth high-pass at ``band[0]``, then a
    2nd-order Butterworth low-pass at ``band[1]`` if that lies below 0.45 of the sampling rate
    (at a 4 ms control period the 1 kHz edge is above Nyquist, so only the high-pass acts).

    Biquads by the bilinear transform (RBJ cookbook, Q = 1/sqrt(2)), run causally along the time
    axis from a steady state at the first sample (x - x[0] is filtered), so a constant signal
    (gravity, a sensor offset) gives exactly zero.

    Args:
        x: [T, ...] samples along axis 0.
        dt: sampling period in seconds.
        band: (low, high) edges in Hz.

    Returns:
        [T, ...] filtered signal.
    """
    fs = 1.0 / dt
    lo, hi = band
    if not 0 < lo < 0.5 * fs:
        raise ValueError(f"band low edge must lie in (0, {0.5 * fs}) Hz, got {lo!r}")
    x = jnp.asarray(x)
    y = _biquad(x - x[:1], _butter2(lo, fs, "high"))
    if hi < 0.45 * fs:
        y = _biquad(y, _butter2(hi, fs, "low"))
    return y


def _butter2(f0: float, fs: float, kind: str):
    w0 = 2.0 * math.pi * f0 / fs
    alpha = math.sin(w0) / (2.0 * (1.0 / math.sqrt(2.0)))
    cw = math.cos(w0)
    if kind == "high":
        b = ((1 + cw) / 2, -(1 + cw), (1 + cw) / 2)
    else:
        b = ((1 - cw) / 2, 1 - cw, (1 - cw) / 2)
    a0 = 1 + alpha
    return tuple(v / a0 for v in b), (-2 * cw / a0, (1 - alpha) / a0)


def _biquad(x, coef):
    (b0, b1, b2), (a1, a2) = coef

    def body(carry, xn):
        x1, x2, y1, y2 = carry
        yn = b0 * xn + b1 * x1 + b2 * x2 - a1 * y1 - a2 * y2
        return (xn, x1, yn, y1), yn

    z = jnp.zeros_like(x[0])
    return jax.lax.scan(body, (z, z, z, z), x)[1]


def box_roll(quat: jax.Array) -> jax.Array:
    """Roll of the box about its long x axis, atan2(R_21, R_22), from quat [..., 4] (w, x, y, z)."""
    w, x, y, z = (quat[..., i] for i in range(4))
    return jnp.arctan2(2 * (y * z + w * x), 1 - 2 * (x * x + y * y))


def terminal_cost(gamma: jax.Array, rise_credit: float = 0.0) -> jax.Array:
    """Corrected Eq. (4.6) from the roll history gamma [..., T] (radians, >= 0) -> [...],
    plus ``rise_credit * max(1 - gamma_max / BALANCE, 0)`` (``rise_cost``; 0: Eq. 4.6 alone)."""
    over = jnp.maximum(jnp.max(gamma, -1) - 0.5 * jnp.pi, 0.0)
    f = (jnp.abs(gamma[..., -1] - 0.5 * jnp.pi) >= UPRIGHT_TOL).astype(gamma.dtype)
    return W1 * over**10 + W2 * f + rise_cost(gamma, rise_credit)


def rise_cost(gamma: jax.Array, weight: float = W2) -> jax.Array:
    """Shaping term added to Eq. (4.6) (a modelling choice, ``BoxFlipConfig.rise_credit``):
    ``weight * max(1 - gamma_max / BALANCE, 0)`` from the roll history gamma [..., T] -> [...].

    The corrected Eq. (4.6) charges w2 for every flip that does not end upright, whether the box
    never moved or rose to 1.1 rad and fell back just short of the balance point; when no noisy
    rollout of an update succeeds (the replayed demonstration succeeds in about 3 % of the
    thesis's trials, 0 of 200 of ours without friction and mass draws), PI² then sees only the
    gentleness terms of Eq. (4.7) and learns to push less. This term orders the failures by how
    far the box rose; it is zero for every box that passed the balance point, so it never
    changes the cost of a success.
    """
    gamma_max = jnp.max(gamma, -1)
    return weight * jnp.maximum(1.0 - gamma_max / BALANCE, 0.0)


def success(gamma: jax.Array) -> jax.Array:
    """[...] bool: upright at the end (f = 0 in Eq. 4.6) and not overshot by OVERSHOOT_TOL."""
    upright = jnp.abs(gamma[..., -1] - 0.5 * jnp.pi) < UPRIGHT_TOL
    return upright & (jnp.max(gamma, -1) - 0.5 * jnp.pi < OVERSHOOT_TOL)


def state_cost(box_lin_acc, pads, gripper_acc, dt: float) -> jax.Array:
    """Eq. (4.7) immediate cost phi(t) dt_ctrl of one rollout.

    Args:
        box_lin_acc: [T, 3] box linear acceleration (world frame, gravity removed).
        pads: [T, n_pads] pad pressures.
        gripper_acc: [T, n_grippers, 3] raw gripper accelerometer readings.
        dt: sampling period of the rows (s).

    Returns:
        [T] phi(t) dt.
    """
    a_b = jnp.sum(box_lin_acc**2, -1)
    p = jnp.sum(pads, -1)
    a_g = jnp.sum(band_pass(gripper_acc, dt) ** 2, axis=(-2, -1))
    return (W3 * a_b + W4 * p + W5 * a_g) * dt


# --------------------------------------------------------------------------------------------
# Protocol


class BoxWorld(NamedTuple):
    """The box's ground truth per control step (``Trace.world``; not a detector input).

    Attributes:
        gamma: [T] |roll| of the box after each step (radians).
        box_lin_acc: [T, 3] box linear acceleration from its IMU, world frame, gravity removed.
        box_pos: [T, 3] position of the box's centre (m), whether it tipped or slid.
        tip_contact: [T, 2] whether chopstick 1, 2 touches the box (1.0) or not (0.0).
    """

    gamma: jax.Array
    box_lin_acc: jax.Array
    box_pos: jax.Array
    tip_contact: jax.Array


class BoxFlipOutcome(NamedTuple):
    """Outcome of one flip (vmapped: [B] leaves).

    Attributes:
        success: [] bool, ``success`` of the roll history and a valid rollout.
        gamma_final: [] |roll| at the end (rad).
        gamma_max: [] largest |roll| (rad).
    """

    success: jax.Array
    gamma_final: jax.Array
    gamma_max: jax.Array


def failure_type(model: BoxFlipModel, trace: Trace) -> jax.Array:
    """[] int32 index into ``FAILURE_TYPES`` of one rollout (vmap for [B]), from the box roll,
    the chopstick-box contacts (``BoxWorld.tip_contact``) and the pad pressures:

    * ``success``: upright at the end without overshoot (``success``);
    * ``dropped``: at some step both pads of a gripper read less than ``GRIP_PRESSURE``: the
      chopstick fell out of the grip (decides over the types below);
    * ``overshot``: rolled more than ``OVERSHOOT_TOL`` past upright;
    * ``slid``: never rolled ``ROSE`` (the box slid or stood);
    * ``chopstick_slip``: it rose at least ``ROSE`` and, at its highest roll, neither chopstick
      touched it: the chopsticks slipped off the tilted box, which fell back (the failure of the
      thesis's Sec. 5.2.1, "the chopsticks lost contact with the box causing it to fall back");
    * ``fell_back``: it rose, a chopstick still touched it at its highest roll, and it fell back
      short of the balance point (the push ended too early or too low).
    """
    gamma = trace.world.gamma
    peak = jnp.argmax(gamma)
    g_max = gamma[peak]
    slipped = jnp.max(trace.world.tip_contact[peak]) < 0.5
    kind = jnp.where(slipped, 3, 2)
    kind = jnp.where(g_max < ROSE, 1, kind)
    kind = jnp.where(g_max - 0.5 * jnp.pi >= OVERSHOOT_TOL, 4, kind)
    grip = pads(model, trace.sensors).reshape(*trace.sensors.shape[:-1], 2, 2)  # [T, gripper, pad]
    dropped = jnp.any(jnp.all(grip < GRIP_PRESSURE, axis=-1))
    kind = jnp.where(dropped, 5, kind)
    return jnp.where(success(gamma), 0, kind).astype(jnp.int32)


def gripper_acc(model: BoxFlipModel, sensors: jax.Array) -> jax.Array:
    """[..., 2, 3] gripper accelerometers (raw, sensor frames) from the robot signals [..., 46]."""
    lo, hi = model.gripper_acc
    return sensors[..., lo:hi].reshape(*sensors.shape[:-1], 2, 3)


def pads(model: BoxFlipModel, sensors: jax.Array) -> jax.Array:
    """[..., 4] pad pressures (N) from the robot signals [..., 46]."""
    lo, hi = model.pads
    return sensors[..., lo:hi]


def reset(config: BoxFlipConfig, model: BoxFlipModel, key: jax.Array) -> env.SimState:
    """Home keyframe with the box pose noise of ``config.reset_noise`` drawn from ``key``."""
    return env.reset(model.spec, model.mjx, key, config.reset_noise)


def randomize(config: BoxFlipConfig, model: BoxFlipModel, keys: jax.Array):
    """Box friction and mass factors per rollout (``sim.randomize`` with
    ``config.randomization``): ``(batched BoxFlipModel, in_axes BoxFlipModel)``, or ``(model,
    None)`` without a randomisation."""
    if config.randomization is None:
        return model, None
    batched, axes = env.randomize(model.spec, model.mjx, keys, config.randomization)
    return dataclasses.replace(model, mjx=batched), dataclasses.replace(model, mjx=axes)


def plan_batch(config: BoxFlipConfig, params: dmp.DMPParams) -> jax.Array:
    """Tip-pose plans [B, T, 12] of a batch of DMPs (weights [B, 12, n_basis], shared tau)."""
    return dmp.rollout_batch(
        config.dmp_config, params, config.n_steps, config.dt, positions_only=True
    )


def plan(config: BoxFlipConfig, params: dmp.DMPParams) -> jax.Array:
    """Tip-pose plan [T, 12] of one DMP (``plan_batch`` of a batch of one, the same arithmetic
    as the native back-end's batched plans)."""
    one = jax.tree.map(lambda x: x if jnp.ndim(x) == 0 else x[None], params)
    return plan_batch(config, one)[0]


def rollout(
    config: BoxFlipConfig, model: BoxFlipModel, state: env.SimState, params: dmp.DMPParams
) -> Trace:
    """Track the tip-pose plan of ``params`` with the pose servos in one environment (pure).

    Sensors are read after each control step (MuJoCo's sensors then describe the start of the
    last physics step).

    Args:
        config: static config.
        model: ``BoxFlipModel`` (possibly one randomised instance).
        state: ``SimState`` from ``reset``.
        params: the 12-D ``DMPParams`` (weights [12, n_basis], start and goal [12], tau []).

    Returns:
        ``Trace``: plan [T, 12], world ``BoxWorld``, sensors [T, 46] (``model.robot_names``),
        valid [T], diverged [], qpos [T, nq].
    """
    spec = model.spec
    poses = plan(config, params)
    ctrl = tip_poses_to_ctrl(model, poses)
    robot_adr = np.asarray(model.robot_signals)
    gains = default_gains(state.data.qpos.dtype)  # unused without arm and hand

    def body(carry, u):
        sim_state, ctrl_state = carry
        new, ctrl_state, _ = controller_step(
            spec, config.controller, model.mjx, sim_state, ctrl_state, Command(ctrl=u), gains
        )
        d = new.data
        sd = d.sensordata
        box = model.box_body
        g = -model.mjx.opt.gravity  # (0, 0, +g): what an accelerometer at rest reads
        lin = d.xmat[box] @ sd[model.box_acc : model.box_acc + 3] - g
        touch = jnp.minimum(sd[model.box_contact : model.box_contact + 2], 1.0)
        world = BoxWorld(jnp.abs(box_roll(d.xquat[box])), lin, d.xpos[box], touch)
        return (new, ctrl_state), (world, sd[robot_adr], ~new.diverged, d.qpos)

    init = (state, init_controller(spec, state.data))
    (final, _), (world, robot, valid, qpos) = jax.lax.scan(body, init, ctrl)
    return Trace(poses, world, robot, valid, final.diverged, qpos)


def cost(config: BoxFlipConfig, model: BoxFlipModel, trace: Trace):
    """Per-step costs [T], phi(t) dt of Eq. (4.7) with phi_T of Eq. (4.6) at the last step, and
    validity [] (not diverged, finite costs)."""
    world = trace.world
    c = state_cost(
        world.box_lin_acc, pads(model, trace.sensors), gripper_acc(model, trace.sensors), config.dt
    )
    c = c.at[-1].add(terminal_cost(world.gamma, config.rise_credit))
    return c, ~trace.diverged & jnp.all(jnp.isfinite(c))


def outcome(config: BoxFlipConfig, model: BoxFlipModel, trace: Trace) -> BoxFlipOutcome:
    """``BoxFlipOutcome``: upright without overshoot (``success``) in a valid rollout (not
    diverged, every signal of the cost finite: the condition of ``cost``'s validity, checked
    without a second band-pass, which would add a tenth to the compile of a rollout batch)."""
    world = trace.world
    finite = [jnp.all(jnp.isfinite(x)) for x in (world.gamma, world.box_lin_acc, trace.sensors)]
    valid = ~trace.diverged & finite[0] & finite[1] & finite[2]
    return BoxFlipOutcome(success(world.gamma) & valid, world.gamma[-1], jnp.max(world.gamma))


def demonstration_poses(config: BoxFlipConfig, model: BoxFlipModel) -> np.ndarray:
    """A hand-designed flip [T, 12] (both chopsticks alike; it succeeds in some of the
    randomised trials, like the thesis's replayed demonstration).

    Key times are those of a 4 s movement, scaled to the rollout's duration. Both tips approach
    the box's near face (y = -0.06) low (0.8 s), touch it at ``height`` (1.2 s), then, from 1.3 s
    to 3.0 s, sweep smoothly (minimum jerk) along the arc of that face point about the pivot
    (the far bottom edge, y = +0.06) while the box would rotate by ``follow`` radians, the
    target offset ``depth`` into the face and ``lift`` up along it (so the servo force points
    into the friction cone, up the face: the normal force tips the box with lever ``height``,
    the friction with lever 0.12 m, the box width), tilting the tips down by half the angle.
    Past the balance point (67 degrees) the box falls onto its far side face by itself; the tips
    withdraw ``withdraw`` metres and hold. Whether the box tips or slides, and whether the tips
    keep contact, depends on the randomised friction, mass and pose. (Shape parameters:
    ``config.height`` etc.)
    """
    height, depth, lift = config.height, config.depth, config.lift
    n_steps, dt, duration = config.n_steps, config.dt, config.horizon
    home = home_tip_poses(model)
    y0, z0 = home[1], home[2]
    k = duration / 4.0  # key times below are for the 4 s of the thesis's demonstration
    pivot = np.array([0.06, 0.0])
    rel = np.array([-0.12, height])  # face point, relative to the pivot
    t_touch, t0, t1 = 1.2 * k, 1.3 * k, 3.0 * k

    def arc(u):
        """Tip (y, z, roll) targets at progress u [n] in [0, 1] of the follow phase."""
        th = config.follow * u
        c, s = np.cos(th), np.sin(th)
        rot = np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], -2)  # (-1, 0) -> (-c, s)
        # The push builds up over the first 5 % of the sweep (no step in the servo force).
        off = rel + np.array([depth, lift]) * np.clip(20.0 * u, 0.0, 1.0)[..., None]
        p = pivot + np.einsum("...ij,...j->...i", rot, off)
        return np.concatenate([p, -0.5 * th[..., None]], -1)

    start, end = arc(np.zeros(1))[0], arc(np.ones(1))[0]
    away = (end[0] - config.withdraw, end[1] + 0.02, end[2])
    keys = [(0.0, y0, z0, 0.0), (0.8 * k, -0.10, height + 0.005, 0.0)]
    keys += [(t_touch, -0.062, height, 0.0), (t0, *start), (t1, *end)]
    keys += [(t1 + 0.5 * k, *away), (duration, *away)]
    yzr = min_jerk_keyframes(np.array(keys), n_steps, dt)
    # One smooth minimum-jerk sweep along the arc (not a stop-and-go through keyframes).
    t = np.arange(n_steps) * dt
    during = (t > t0) & (t < t1)
    yzr[during] = arc(min_jerk((t[during] - t0) / (t1 - t0)))
    poses = np.tile(home, (n_steps, 1))
    for c in range(2):
        poses[:, 6 * c + 1 : 6 * c + 4] = yzr
    return poses


def demonstration(config: BoxFlipConfig, model: BoxFlipModel) -> Demonstration:
    """``demonstration_poses`` and the 12-D DMP fitted to them by ridge regression (Sec. 4.1)."""
    poses = demonstration_poses(config, model)
    params = dmp.fit(config.dmp_config, poses.astype(np.float32), config.dt, method="ridge")
    return Demonstration(poses, config.dt, params)


# --------------------------------------------------------------------------------------------
# MuJoCo (C) rollouts: the same model and randomisation on CPU without an MJX compile


def draw_randomization(
    config: BoxFlipConfig, model: BoxFlipModel, mj_model: mujoco.MjModel, key: jax.Array, batch: int
):
    """The draws ``tasks.batch_environments`` makes from ``key`` (same key splits, same
    uniforms, float32): ``randomize`` from ``fold_in(k, 0)``, ``reset`` from ``fold_in(k, 1)``.

    Returns:
        (qpos [B, nq] initial positions, friction [B, n_object_geoms] sliding-friction factors,
        mass [B, n_object_bodies] mass/inertia factors) as float64 NumPy arrays.
    """
    spec, noise, ranges = model.spec, config.reset_noise, config.randomization
    keys = jax.random.split(key, batch)
    k_model = jax.vmap(lambda k: jax.random.fold_in(k, 0))(keys)
    k_reset = jax.vmap(lambda k: jax.random.fold_in(k, 1))(keys)
    n_geom, n_body = len(spec.object_geoms), len(spec.object_body)
    if ranges is None:
        fric, mass = np.ones((batch, n_geom)), np.ones((batch, n_body))
    else:

        def factors(k):
            k_f, k_m = jax.random.split(k)
            f = jax.random.uniform(k_f, (n_geom,), jnp.float32, *ranges.friction)
            s = jax.random.uniform(k_m, (n_body,), jnp.float32, *ranges.mass)
            return f, s

        fric, mass = (np.asarray(a, np.float64) for a in jax.vmap(factors)(k_model))
    pos_w = spec.pos_noise if noise.object_pos is None else noise.object_pos
    yaw_w = spec.yaw_noise if noise.object_yaw is None else noise.object_yaw
    home = jnp.asarray(mj_model.key_qpos[spec.home_key], jnp.float32)
    adr = np.asarray(spec.object_qpos)

    def qpos_of(k):
        k_pos, k_yaw, _ = jax.random.split(k, 3)
        n = len(adr)
        dxy = jax.random.uniform(k_pos, (n, 2), jnp.float32, -1.0, 1.0) * pos_w
        yaw = jax.random.uniform(k_yaw, (n,), jnp.float32, -1.0, 1.0) * yaw_w
        q = home.at[adr[:, None] + np.arange(2)].add(dxy)
        quat = q[adr[:, None] + np.arange(3, 7)]
        return q.at[adr[:, None] + np.arange(3, 7)].set(quat_mul(yaw_quat(yaw), quat))

    qpos = np.asarray(jax.vmap(qpos_of)(k_reset), np.float64)
    return qpos, fric, mass


def _quat_to_mat_np(q):
    # float64 NumPy (the native read-out stays in MuJoCo's precision until the cast to float32).
    w, x, y, z = (q[..., i] for i in range(4))
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


_plan_batch_jit = jax.jit(plan_batch, static_argnums=0)


@functools.partial(jax.jit, static_argnums=0)
def _score(config: BoxFlipConfig, model: BoxFlipModel, trace: Trace):
    def one(tr):
        costs, valid = cost(config, model, tr)
        return costs, valid, outcome(config, model, tr)

    return jax.vmap(one)(trace)


def native_batch(
    config: BoxFlipConfig,
    model: BoxFlipModel,
    mj_model: mujoco.MjModel,
    params: dmp.DMPParams,
    key: jax.Array,
    *,
    nthread: int = 2,
) -> Batch:
    """``tasks.batch_rollouts`` with MuJoCo's C rollouts (``mujoco.rollout``, float64) on CPU
    threads: the same ``tasks.Batch`` (NumPy arrays).

    Same model, same randomisation draws from ``key`` (``draw_randomization``), same plans,
    per-step read-out, costs and outcomes. A rollout is flagged invalid when its plan or its
    state goes non-finite, a speed exceeds ``spec.max_speed`` or a free body jumps by more than
    5 cm in one physics step (MuJoCo resets the data after a numerical instability).

    Args:
        config: static config.
        model: ``BoxFlipModel`` (its static ids; the ``mjx.Model`` is not used).
        mj_model: the task's ``MjModel`` (``Task.mj_model``; not modified).
        params: B policies, weights [B, 12, n_basis], start and goal [B, 12], one shared tau.
        key: PRNG key of the environment draws.
        nthread: CPU threads.

    Returns:
        ``tasks.Batch``: trace [B, T, ...], costs [B, T], valid [B], outcome [B].
    """
    from mujoco import rollout as mj_rollout

    spec = model.spec
    plan32 = np.asarray(_plan_batch_jit(config, params))
    plan = plan32.astype(np.float64)
    b, n_steps = plan.shape[0], config.n_steps
    qpos, fric, mass = draw_randomization(config, model, mj_model, key, b)
    geoms, bodies = np.asarray(spec.object_geoms), np.asarray(spec.object_body)
    full = mujoco.mjtState.mjSTATE_FULLPHYSICS
    data = mujoco.MjData(mj_model)
    models, init = [], []
    for i in range(b):
        m = copy.copy(mj_model)
        m.geom_friction[geoms, 0] *= fric[i]
        m.body_mass[bodies] *= mass[i]
        m.body_inertia[bodies] *= mass[i][:, None]
        models.append(m)
        mujoco.mj_resetDataKeyframe(m, data, spec.home_key)
        data.qpos[:] = qpos[i]
        data.qvel[:] = 0.0
        mujoco.mj_forward(m, data)
        state = np.empty(mujoco.mj_stateSize(m, full))
        mujoco.mj_getState(m, data, state, full)
        init.append(state)
    finite_plan = np.all(np.isfinite(plan), axis=(1, 2))
    ctrl = np.asarray(tip_poses_to_ctrl(model, np.nan_to_num(plan)), np.float64)
    ctrl = np.repeat(ctrl, config.n_substeps, axis=1)
    datas = [mujoco.MjData(mj_model) for _ in range(max(1, nthread))]
    states, sens = mj_rollout.rollout(models, datas, np.asarray(init), ctrl)
    nq, nv = spec.nq, spec.nv
    q_all, v_all = states[..., 1 : 1 + nq], states[..., 1 + nq : 1 + nq + nv]
    free = np.asarray(spec.free_qpos)[:, None] + np.arange(3)
    jump = np.abs(np.diff(q_all[:, :, free.ravel()], axis=1)).max(axis=(1, 2)) > 0.05
    diverged = (
        ~finite_plan
        | ~np.all(np.isfinite(states), axis=(1, 2))
        | (np.abs(v_all).max(axis=(1, 2)) > spec.max_speed)
        | jump
    )
    rows = slice(config.n_substeps - 1, None, config.n_substeps)  # after each control step
    q, sd = np.nan_to_num(q_all[:, rows]), np.nan_to_num(sens[:, rows])
    box = spec.object_qpos[0]
    quat = q[..., box + 3 : box + 7]
    lin = np.einsum(
        "btij,btj->bti", _quat_to_mat_np(quat), sd[..., model.box_acc : model.box_acc + 3]
    )
    lin = lin + np.asarray(mj_model.opt.gravity)
    trace = Trace(
        plan=plan32,
        world=BoxWorld(
            gamma=np.abs(np.asarray(box_roll(quat))).astype(np.float32),
            box_lin_acc=lin.astype(np.float32),
            box_pos=q[..., box : box + 3].astype(np.float32),
            tip_contact=np.minimum(sd[..., model.box_contact : model.box_contact + 2], 1.0).astype(
                np.float32
            ),
        ),
        sensors=sd[..., np.asarray(model.robot_signals)].astype(np.float32),
        valid=np.broadcast_to(~diverged[:, None], (b, n_steps)),
        diverged=diverged,
        qpos=q.astype(np.float32),
    )
    costs, valid, out = jax.device_get(_score(config, model, trace))
    valid = valid & ~diverged & np.all(np.isfinite(costs), -1)
    return Batch(trace, costs, valid, out)


# --------------------------------------------------------------------------------------------
# Learning (Sec. 4.3.6, Fig. 4.18) and randomised evaluation, on either back-end

BACKENDS = ("native", "mjx")
SEED_LEARN, SEED_CURVE = 1, 2  # fold_in of the learning key: update noise/envs, curve envs


@dataclasses.dataclass(frozen=True)
class LearnSettings:
    """Sizes of one PI² run of the box flip (``QUICK``: CPU, ``FULL``: GPU).

    Attributes:
        backend: ``"native"`` (CPU, MuJoCo C rollouts) or ``"mjx"`` (jitted MJX, for a GPU).
        n_rollouts: K noisy rollouts per update.
        n_updates: PI² updates (26: the thesis's run, Sec. 4.3.6).
        n_curve: randomised noiseless rollouts per point of the learning curve (32, Fig. 4.18).
        chunk: evaluation batch size (one MJX compile per batch size).
        noise_scale: factor on the exploration std of Sec. 4.3.6.
        noise_decay: exploration decay per update.
        nthread: CPU threads of the native back-end.
    """

    backend: str = "native"
    n_rollouts: int = 16
    n_updates: int = 26
    n_curve: int = 32
    chunk: int = 100
    noise_scale: float = 1.0
    noise_decay: float = 0.95
    nthread: int = 2

    def __post_init__(self):
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")
        for name in ("n_rollouts", "n_curve", "chunk", "nthread"):
            _check_positive(name, getattr(self, name), int)
        if isinstance(self.n_updates, bool) or not isinstance(self.n_updates, int):
            raise ValueError(f"n_updates must be an int >= 0, got {self.n_updates!r}")
        if self.n_updates < 0:
            raise ValueError(f"n_updates must be an int >= 0, got {self.n_updates!r}")


QUICK = LearnSettings()
# Two MJX batch sizes (K for learning, 512 for the curve and the evaluation): two compiles.
FULL = LearnSettings(backend="mjx", n_rollouts=2048, n_curve=512, chunk=512)


def exploration_std(scale: float = 1.0) -> tuple[float, ...]:
    """[12] exploration std of Sec. 4.3.6 (both chopsticks) times ``scale``."""
    return tuple(float(scale * v) for v in THESIS_NOISE * 2)


def pi2_config(
    config: BoxFlipConfig, n_rollouts: int, *, noise_scale: float = 1.0, noise_decay: float = 0.95
) -> pi2.PI2Config:
    """The ``PI2Config`` of the flip: the thesis's exploration std (times ``noise_scale``)."""
    return pi2.PI2Config(
        config.dmp_config,
        config.n_steps,
        config.dt,
        n_rollouts=n_rollouts,
        noise_std=exploration_std(noise_scale),
        noise_decay=noise_decay,
    )


def runner(task: Task, backend: str = "native", *, nthread: int = 2) -> Callable:
    """``run(params [B], key) -> tasks.Batch`` (NumPy) on ``backend``: B randomised
    environments drawn from ``key``. The MJX one is jitted (one compile per batch size)."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if backend == "native":
        return lambda params, key: native_batch(
            task.config, task.model, task.mj_model, params, key, nthread=nthread
        )
    fn = jax.jit(lambda params, key: batch_rollouts(task, params, key))
    return lambda params, key: jax.device_get(fn(params, key))


def tile(params: dmp.DMPParams, n: int) -> dmp.DMPParams:
    """``n`` copies of one policy as a batch (scalars such as tau stay shared)."""
    return jax.tree.map(
        lambda x: x if jnp.ndim(x) == 0 else jnp.broadcast_to(x, (n, *x.shape)), params
    )


def _chunks(key: jax.Array, n: int, chunk: int):
    """(batch size, key) of each chunk of ``n`` environments: chunk ``i`` holds up to ``chunk``
    of them, drawn from ``fold_in(key, i)`` (``evaluate`` and ``evaluation_factors`` alike)."""
    for i, start in enumerate(range(0, n, chunk)):
        yield min(chunk, n - start), jax.random.fold_in(key, i)


def evaluate(run: Callable, params: dmp.DMPParams, key: jax.Array, n: int, chunk: int) -> Batch:
    """The noiseless ``params`` in ``n`` randomised environments, ``chunk`` at a time (chunk
    ``i`` draws its environments from ``fold_in(key, i)``); the concatenated ``tasks.Batch``."""
    out = [run(tile(params, b), k) for b, k in _chunks(key, n, chunk)]
    return jax.tree.map(lambda *a: np.concatenate(a), *out)


def record_signals(task, run, params, key, n_trials: int, chunk: int, n_samples: int = 100):
    """Execute ``params`` in ``n_trials`` randomised environments (``evaluate``) and keep what
    an ASM of Sec. 5.2 learns and detects from: the robot signals aligned to ``n_samples``
    samples over the movement [N, n_samples, S] (``asm.align_trace``), success [N], phi_T of
    Eq. (4.6) [N], the box roll [N, T], the diverged count, qpos [N, T, nq] and the failure
    type [N] (``failure_type``). N counts the valid trials: diverged ones are dropped."""
    res = evaluate(run, params, key, n_trials, chunk)
    keep = res.valid
    stamps = (np.arange(task.config.n_steps) + 1) * task.config.dt
    align = jax.jit(
        jax.vmap(lambda x: asm.align_trace(x, stamps, n_samples, span=(0.0, stamps[-1])))
    )
    traces = np.asarray(align(jnp.asarray(res.trace.sensors[keep])))
    gamma = res.trace.world.gamma[keep]
    phi_t = np.asarray(terminal_cost(jnp.asarray(gamma)))
    n_div = int((~keep).sum())
    seen = Trace(None, res.trace.world, res.trace.sensors, None, None)  # all it reads
    kinds = np.asarray(jax.vmap(failure_type, in_axes=(None, 0))(task.model, seen))
    return traces, res.outcome.success[keep], phi_t, gamma, n_div, res.trace.qpos[keep], kinds[keep]


def evaluation_factors(task: Task, key: jax.Array, n: int, chunk: int):
    """The friction and mass factors [n] (of the box's first geom and body) of the environments
    ``evaluate(run, params, key, n, chunk)`` draws (``draw_randomization`` per chunk)."""
    fric, mass = [], []
    for b, k in _chunks(key, n, chunk):
        _, f, m = draw_randomization(task.config, task.model, task.mj_model, k, b)
        fric.append(f[:, 0])
        mass.append(m[:, 0])
    return np.concatenate(fric), np.concatenate(mass)


def success_by_bin(factor, success, edges) -> list[dict]:
    """Success per bin of a randomisation factor: for each [edges[i], edges[i + 1]) (the last
    bin closed) a dict ``lo``, ``hi``, ``n`` (trials), ``successes`` and ``rate`` (NaN if empty).

    Args:
        factor: [N] factor of each trial (friction or mass scale).
        success: [N] bool outcome of each trial.
        edges: increasing bin edges (at least two).
    """
    factor, success = np.asarray(factor, np.float64), np.asarray(success, bool)
    edges = np.asarray(edges, np.float64)
    if factor.shape != success.shape or factor.ndim != 1:
        raise ValueError(
            f"factor and success must both be [N], got {factor.shape} and {success.shape}"
        )
    if edges.ndim != 1 or edges.size < 2 or np.any(np.diff(edges) <= 0):
        raise ValueError(f"edges must be increasing with at least two values, got {edges}")
    out = []
    for i, (lo, hi) in enumerate(zip(edges[:-1], edges[1:], strict=True)):
        last = i == edges.size - 2
        inside = (factor >= lo) & ((factor <= hi) if last else (factor < hi))
        k, won = int(inside.sum()), int(success[inside].sum())
        rate = won / k if k else float("nan")
        out.append({"lo": float(lo), "hi": float(hi), "n": k, "successes": won, "rate": rate})
    return out


class Learned(NamedTuple):
    """Result of ``learn``: final PI² state and learning curve (per update, initial first)."""

    state: pi2.PI2State
    curve_cost: np.ndarray  # [U + 1] mean total cost of the noiseless policy (n_curve envs)
    curve_success: np.ndarray  # [U + 1] success fraction of the noiseless policy
    rollout_cost: np.ndarray  # [U] mean total cost of the valid noisy rollouts
    rollout_success: np.ndarray  # [U] success fraction of the noisy rollouts
    n_valid: np.ndarray  # [U]
    n_rollouts: np.ndarray  # [U + 1] rollouts used so far
    wall_s: float


def learner(task: Task, settings: LearnSettings) -> pi2.Learner:
    """The PI² learner (``pi2.learner``, Table 4.1) of the flip on ``settings.backend``.

    Its ``update(state, key)`` splits ``key`` into the exploration noise and the K randomised
    environments; the rollouts' auxiliary output is the ``BoxFlipOutcome`` of each.
    """
    config = pi2_config(
        task.config,
        settings.n_rollouts,
        noise_scale=settings.noise_scale,
        noise_decay=settings.noise_decay,
    )
    if settings.backend == "mjx":
        return pi2.learner(config, pi2_rollouts(task), with_key=True)
    run = runner(task, "native", nthread=settings.nthread)

    def rollouts(params, key):
        batch = run(params, key)
        return batch.costs, batch.valid, batch.outcome

    return pi2.learner(config, rollouts, with_key=True, jit=False)


def learn(
    task: Task,
    settings: LearnSettings,
    key: jax.Array,
    *,
    params: dmp.DMPParams | None = None,
    log: Callable[[str], None] | None = None,
) -> Learned:
    """PI² from the demonstrated policy (Table 4.1), with the learning curve of Fig. 4.18.

    Update ``i`` uses ``fold_in(fold_in(key, SEED_LEARN), i)``; the curve evaluates the
    noiseless policy before the first and after every update in ``settings.n_curve``
    environments drawn from ``fold_in(key, SEED_CURVE)`` (the same for every point).

    Args:
        task: the loaded ``"box_flip"`` task.
        settings: ``LearnSettings``.
        key: PRNG key.
        params: initial policy (default: the demonstration's).
        log: optional progress callback.
    """
    s = settings
    pi2_learner = learner(task, s)
    run = runner(task, s.backend, nthread=s.nthread)
    if params is None:
        params = demonstration(task.config, task.model).params
    state = pi2_learner.init(params)
    k_curve = jax.random.fold_in(key, SEED_CURVE)

    def noiseless(p):
        res = evaluate(run, p, k_curve, s.n_curve, min(s.n_curve, s.chunk))
        return float(np.mean(res.costs.sum(-1)[res.valid])), float(res.outcome.success.mean())

    c0, s0 = noiseless(state.params)
    curve_cost, curve_succ, r_cost, r_succ, n_valid = [c0], [s0], [], [], []
    t0, first_s = time.perf_counter(), None
    for i in range(s.n_updates):
        state, info = pi2_learner.update(
            state, jax.random.fold_in(jax.random.fold_in(key, SEED_LEARN), i)
        )
        total, valid = np.asarray(info.costs), np.asarray(info.valid)
        c, sc = noiseless(state.params)
        curve_cost.append(c)
        curve_succ.append(sc)
        r_cost.append(float(np.mean(total[valid])) if valid.any() else float("nan"))
        r_succ.append(float(np.mean(np.asarray(info.aux.success))))
        n_valid.append(int(info.n_valid))
        elapsed = time.perf_counter() - t0
        if i == 0:
            first_s = elapsed  # the first update compiles: the ETA leaves it out
        if log is not None:
            eta = format_duration(eta_s(i + 1, s.n_updates, elapsed, first_s))
            log(
                f"PI2 update {i + 1}/{s.n_updates}: noiseless cost {c:.1f} (success {sc:.2f}), "
                f"rollouts {r_cost[-1]:.1f} (success {r_succ[-1]:.2f}, valid {n_valid[-1]}/"
                f"{s.n_rollouts}) [{format_duration(elapsed)}, ETA {eta}]"
            )
    return Learned(
        state,
        np.array(curve_cost),
        np.array(curve_succ),
        np.array(r_cost),
        np.array(r_succ),
        np.array(n_valid),
        np.arange(s.n_updates + 1) * s.n_rollouts,
        time.perf_counter() - t0,
    )


register("box_flip", sys.modules[__name__])
