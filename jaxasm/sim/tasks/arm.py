"""Arm-calibration simulator (thesis Sec. 6.3, Table 6.2, Fig. 6.6): the ``arm`` task (native).

Simulated setup (MuJoCo, the ``head`` scene: the 7-DOF arm beside the sensor head):

* Cable stretch. Each arm joint is driven through a compliant transmission: the motor-side
  encoder reads the commanded angle q_m, and the link is pulled towards it by a spring of
  stiffness k_j (``stiffness``; MuJoCo joint stiffness with spring reference q_m). The arm is
  simulated from rest at q = q_m until it settles under gravity, so the link angles q differ from
  the encoder readings by an amount that depends on the load and the posture; nothing here is a
  formula the GP was designed for. The forward model FK(q_m) is the rigid kinematics at the
  encoder readings. The arm joints are damped at ``settle_damping`` x critical (2 sqrt(k I), I ~
  1 / dof_invweight0), every other hinge is held at home by a weak spring: that changes only how
  fast the arm settles, not where.
* The marker cube (in place of the hand, same weight) is seen by the stereo camera: its pose is
  the settled pose of the ``grasp`` site, expressed in a base frame that differs from the model's
  by a fixed mounting error (``mount_error``, the systematic error of Sec. 6.3.1), plus detection
  noise; about 20 % of the postures are not detected (``detect_rate``; Sec. 6.3: about 120 of
  150).
* A logged pool of task postures (1786, Sec. 6.1.2) around a few pre-grasp postures
  (``logged_pool``); the calibration experiment picks its training postures from it by k-means.

The task is ``native`` (settling to rest has a data-dependent stop): every function runs on the
host with NumPy, and ``tasks.native_batch_rollouts`` loops over a batch.

Protocol, one rollout = one commanded posture (T = 1):

* ``params``: [7] encoder readings q_m (rad).
* ``reset``: the random draws of one observation (``ArmState``); ``sample_states`` draws n of
  them from a NumPy generator in the order the calibration experiment has always used (n x 3
  position normals, n x 3 orientation normals, then n detection uniforms).
* ``rollout`` -> ``Trace``: plan = the encoder readings and the rigid model's marker pose
  FK(q_m) (``fk``); world = the settled marker pose (model base frame, and in the camera's base
  frame: mounting error o marker), the settled link angles, the settle steps and whether it
  settled; sensors = the observed marker pose (mounting error and noise) and whether it was
  detected.
* ``cost``: [1], the rigid model's marker pose error against the true observed-frame marker pose
  (mounting error included, noise not), |dp| + ``cost_rotation_weight`` |dr|: the FK row of Table
  6.2 for one posture.
* ``outcome``: ``success`` (settled within ``max_settle_steps``, not diverged), settle steps, the
  largest link deflection (rad) and the pose error (m, rad).
* ``demonstration``: trajectory = a logged pool (``logged_pool`` with seed 0; ``dt`` 0, a set of
  postures, not a time series); params = the home posture.

A non-finite command is not simulated: its trace is NaN, ``diverged`` True and nothing detected.
"""

from __future__ import annotations

import dataclasses
import sys
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from jaxasm import geometry, gp
from jaxasm.sim.scene import load_scene
from jaxasm.sim.tasks.base import Demonstration, Trace, register
from jaxasm.sim.tasks.head import (
    HEAD_JOINTS,
    host_jit,
    key_rng,
    one_sample_trace,
    pose_cost,
    pose_error,
    unstable,
)


@dataclasses.dataclass(frozen=True)
class ArmConfig:
    """Simulator settings (SI units; angles in radians unless named _deg).

    Attributes:
        n_pool, n_tasks, task_spread: the logged pool: n_pool postures scattered (Gaussian, rad)
            around n_tasks task postures.
        detect_rate: probability that the marker is detected.
        stiffness: [7] transmission stiffness per joint (N m / rad), shoulder to wrist.
        settle_damping: x critical damping of the arm joints while settling.
        settle_tol: rad/s, settled when every joint speed is below it.
        max_settle_steps: physics steps at most.
        pos_noise: m per axis, marker detection noise.
        rot_noise_deg: deg per axis, marker orientation noise.
        mount_error: base-frame mounting error (rotation vector, translation) [6] (rad, m).
        cost_rotation_weight: m per rad of rotation error in the cost.
    """

    n_pool: int = 1786
    n_tasks: int = 8
    task_spread: float = 0.2
    detect_rate: float = 0.8
    stiffness: tuple[float, ...] = (900.0, 700.0, 500.0, 500.0, 120.0, 120.0, 40.0)
    settle_damping: float = 1.0
    settle_tol: float = 1e-6
    max_settle_steps: int = 4000
    pos_noise: float = 0.0015
    rot_noise_deg: float = 0.3
    mount_error: tuple[float, ...] = (0.012, -0.018, 0.025, 0.015, -0.01, 0.02)
    cost_rotation_weight: float = 0.05

    def __post_init__(self):
        if len(self.stiffness) != 7 or min(self.stiffness) <= 0.0:
            raise ValueError(f"stiffness must be 7 positive values, got {self.stiffness}")
        if len(self.mount_error) != 6:
            raise ValueError(f"mount_error must have 6 entries, got {len(self.mount_error)}")
        if not 0.0 < self.detect_rate <= 1.0:
            raise ValueError(f"detect_rate must be in (0, 1], got {self.detect_rate}")
        if self.n_pool < 1 or self.n_tasks < 1:
            raise ValueError(f"n_pool and n_tasks must be >= 1, got {self.n_pool}, {self.n_tasks}")
        if self.max_settle_steps < 1 or not self.settle_tol > 0.0:
            raise ValueError("max_settle_steps must be >= 1 and settle_tol > 0")


def default_config() -> ArmConfig:
    return ArmConfig()


def quick_config() -> ArmConfig:
    """The ``--quick`` preset: a pool of 600 postures, shorter settling."""
    return ArmConfig(n_pool=600, max_settle_steps=2000)


@dataclasses.dataclass(frozen=True, eq=False)
class ArmModel:
    """The prepared MuJoCo model and resolved ids (host NumPy).

    Attributes:
        mj: the ``mujoco.MjModel`` with the transmission springs and damping set.
        data, fk_data: host scratch ``MjData`` for settling and for the rigid model; every call
            re-initialises what it reads, so results depend on the arguments only.
        home: [nq] home keyframe.
        arm_qpos: [7] qpos addresses of arm_j1..7.
        head_qpos, head_act: [4] qpos addresses and actuator ids of the neck (held at home).
        site: the marker (grasp) site id.
        ranges: [7, 2] arm joint ranges (rad).
    """

    mj: mujoco.MjModel
    data: mujoco.MjData
    fk_data: mujoco.MjData
    home: np.ndarray
    arm_qpos: np.ndarray
    head_qpos: np.ndarray
    head_act: np.ndarray
    site: int
    ranges: np.ndarray


class ArmState(NamedTuple):
    """normal [6] standard normals of the position (first 3) and orientation noise;
    detect_u [] uniform, the marker is detected when it is below detect_rate."""

    normal: np.ndarray
    detect_u: np.ndarray


class ArmPlan(NamedTuple):
    """q_m [T, 7] encoder readings; fk [T] rigid-model marker pose FK(q_m)."""

    q_m: np.ndarray
    fk: gp.RigidTransform


class ArmWorld(NamedTuple):
    """marker [T] settled marker pose (model base frame); seen [T] the same in the camera's base
    frame (mounting error o marker, no noise); q [T, 7] settled link angles; settle_steps [T];
    settled [T] bool."""

    marker: gp.RigidTransform
    seen: gp.RigidTransform
    q: np.ndarray
    settle_steps: np.ndarray
    settled: np.ndarray


class ArmSensors(NamedTuple):
    """marker [T] observed marker pose (mounting error and noise); detected [T] bool."""

    marker: gp.RigidTransform
    detected: np.ndarray


class ArmOutcome(NamedTuple):
    """success [] settled and not diverged; settle_steps []; deflection [] max |q - q_m| (rad);
    position_error [] m and rotation_error [] rad of the rigid model against the truth."""

    success: np.ndarray
    settle_steps: np.ndarray
    deflection: np.ndarray
    position_error: np.ndarray
    rotation_error: np.ndarray


_mat_to_quat = host_jit(geometry.mat_to_quat)


def _rigid(pos, quat) -> gp.RigidTransform:
    return gp.RigidTransform(np.asarray(quat), np.asarray(pos))


def _site_pose(model: ArmModel, data: mujoco.MjData) -> gp.RigidTransform:
    # MuJoCo keeps a site's orientation as a matrix only
    quat = np.asarray(_mat_to_quat(data.site_xmat[model.site].reshape(3, 3)))
    return _rigid(data.site_xpos[model.site].copy(), quat)


def load(config: ArmConfig) -> tuple[mujoco.MjModel, ArmModel]:
    spec, mj = load_scene("head")
    arm_joints = [mj.joint(f"arm_j{i}").id for i in range(1, 8)]
    for j in range(mj.njnt):
        if mj.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE:
            mj.jnt_stiffness[j] = 5.0
            mj.dof_damping[mj.jnt_dofadr[j]] = 2.0
    for j, k in zip(arm_joints, config.stiffness):
        mj.jnt_stiffness[j] = k
        dof = mj.jnt_dofadr[j]
        inertia = 1.0 / mj.dof_invweight0[dof]
        mj.dof_damping[dof] = config.settle_damping * 2.0 * np.sqrt(k * inertia)
    home = mj.key_qpos[spec.home_key].copy()
    mj.qpos_spring[:] = home
    model = ArmModel(
        mj=mj,
        data=mujoco.MjData(mj),
        fk_data=mujoco.MjData(mj),
        home=home,
        arm_qpos=np.asarray(spec.arm_qpos),
        head_qpos=np.array([mj.jnt_qposadr[mj.joint(n).id] for n in HEAD_JOINTS]),
        head_act=np.array([mj.actuator(n).id for n in HEAD_JOINTS]),
        site=spec.grasp_site,
        ranges=mj.jnt_range[arm_joints].copy(),
    )
    return mj, model


def _kinematics(model: ArmModel, q_m) -> mujoco.MjData:
    d = model.fk_data
    d.qpos[:] = model.home
    d.qpos[model.arm_qpos] = q_m
    mujoco.mj_kinematics(model.mj, d)
    return d


def fk(model: ArmModel, q_m) -> gp.RigidTransform:
    """Rigid forward model: the marker pose at the encoder readings q_m [7]."""
    return _site_pose(model, _kinematics(model, q_m))


def settle(config: ArmConfig, model: ArmModel, q_m):
    """Simulate from rest at q = q_m, springs referenced at q_m, until the arm settles.

    Returns:
        (settled marker pose, link angles [7], physics steps, settled, diverged).
    """
    mj, data = model.mj, model.data
    spring = mj.qpos_spring.copy()
    mujoco.mj_resetData(mj, data)
    data.qpos[:] = model.home
    data.qpos[model.arm_qpos] = q_m
    mj.qpos_spring[model.arm_qpos] = q_m
    data.ctrl[:] = 0.0
    data.ctrl[model.head_act] = model.home[model.head_qpos]
    settled = False
    try:
        for step in range(config.max_settle_steps):
            mujoco.mj_step(mj, data)
            if step > 20 and np.max(np.abs(data.qvel)) < config.settle_tol:
                settled = True
                break
    finally:
        mj.qpos_spring[:] = spring  # the model is left as loaded
    diverged = unstable(data)
    mujoco.mj_kinematics(mj, data)
    q = data.qpos[model.arm_qpos].copy()
    return _site_pose(model, data), q, step + 1, settled and not diverged, diverged


def logged_pool(config: ArmConfig, model: ArmModel, rng: np.random.Generator) -> np.ndarray:
    """[n_pool, 7] encoder readings of logged task postures around a few pre-grasp postures.

    Task postures are the home posture turned about the base and bent at shoulder, elbow and
    wrist; logged postures scatter around them (Gaussian, ``task_spread``) and keep the marker
    at least 10 cm above the table and the joints 0.05 rad inside their ranges.
    """
    home = model.home[model.arm_qpos]
    scale = np.array([0.7, 0.25, 0.5, 0.35, 0.6, 0.35, 0.8])
    task_postures = home + rng.uniform(-1.0, 1.0, (config.n_tasks, 7)) * scale
    lo, hi = model.ranges[:, 0] + 0.05, model.ranges[:, 1] - 0.05
    pool = []
    while len(pool) < config.n_pool:
        q = task_postures[rng.integers(config.n_tasks)] + config.task_spread * rng.normal(size=7)
        if np.all((q > lo) & (q < hi)) and _kinematics(model, q).site_xpos[model.site][2] > 0.1:
            pool.append(q)
    return np.asarray(pool)


def sample_states(config: ArmConfig, rng: np.random.Generator, n: int) -> ArmState:
    """n observations' draws [n, ...] from ``rng``: positions, orientations, detections."""
    del config  # the draws are standard; the config scales them in ``rollout``
    normal = np.concatenate([rng.normal(size=(n, 3)), rng.normal(size=(n, 3))], axis=1)
    return ArmState(normal, rng.uniform(size=n))


def reset(config: ArmConfig, model: ArmModel, key) -> ArmState:
    del model
    return jax.tree.map(lambda a: a[0], sample_states(config, key_rng(key), 1))


@host_jit
def _observe(marker, mount_error, noise):
    """The marker in the camera's base frame, mount error o marker, and as detected (``noise``
    [6] added)."""
    seen = gp.compose(gp.transform.exp_delta(mount_error), marker)
    return seen, gp.apply_correction(seen, noise)


def rollout(config: ArmConfig, model: ArmModel, state: ArmState, params) -> Trace:
    q_m = np.asarray(params, np.float64)
    if q_m.shape != (7,):
        raise ValueError(f"arm params must be [7] encoder readings, got shape {q_m.shape}")
    if np.all(np.isfinite(q_m)):
        pose_fk = fk(model, q_m)
        marker, q, steps, settled, diverged = settle(config, model, q_m)
        qpos = model.data.qpos.copy()  # settle leaves the settled state in model.data
    else:
        nan = _rigid(np.full(3, np.nan), np.full(4, np.nan))
        pose_fk, marker, q, steps, settled, diverged = nan, nan, np.full(7, np.nan), 0, False, True
        qpos = np.full(model.mj.nq, np.nan)
    z = np.asarray(state.normal)
    noise = np.concatenate([config.pos_noise * z[:3], np.deg2rad(config.rot_noise_deg) * z[3:]])
    seen, observed = _observe(marker, jnp.asarray(config.mount_error), jnp.asarray(noise))
    detected = bool(state.detect_u < config.detect_rate) and not diverged
    return one_sample_trace(
        ArmPlan(q_m, pose_fk),
        ArmWorld(marker, seen, q, np.int32(steps), np.bool_(settled)),
        ArmSensors(observed, np.bool_(detected)),
        diverged,
        qpos,
    )


def fk_error(trace: Trace) -> np.ndarray:
    """[T, 6] pose error of FK(q_m) against the true marker pose in the observed base frame."""
    return np.asarray(pose_error(trace.plan.fk, trace.world.seen))


def cost(config: ArmConfig, model: ArmModel, trace: Trace):
    del model
    return pose_cost(fk_error(trace), config.cost_rotation_weight, trace.diverged)


def outcome(config: ArmConfig, model: ArmModel, trace: Trace) -> ArmOutcome:
    del config, model
    err = fk_error(trace)[-1]
    return ArmOutcome(
        success=np.bool_(trace.world.settled[-1] and not trace.diverged),
        settle_steps=np.asarray(trace.world.settle_steps[-1]),
        deflection=np.float64(np.max(np.abs(trace.world.q[-1] - trace.plan.q_m[-1]))),
        position_error=np.float64(np.linalg.norm(err[:3])),
        rotation_error=np.float64(np.linalg.norm(err[3:])),
    )


def demonstration(config: ArmConfig, model: ArmModel) -> Demonstration:
    pool = logged_pool(config, model, np.random.default_rng(0))
    return Demonstration(pool, 0.0, model.home[model.arm_qpos].copy())


register("arm", sys.modules[__name__], native=True)
