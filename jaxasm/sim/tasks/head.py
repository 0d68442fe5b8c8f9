"""Head-calibration simulator (thesis Sec. 6.2, Table 6.1, Fig. 6.4): the ``head`` task (native).

Simulated setup (MuJoCo, the ``head`` scene): two pan/tilt units stacked on a neck; the upper
tilt servo is soft and a counterbalancing spring (a spatial tendon whose moment arm changes with
the tilt) helps it against gravity. For every commanded neck configuration the head is simulated
until it settles, so the stereo camera's true pose departs from the rigid forward model in a
configuration-dependent, non-linear way. The camera also sits slightly off its CAD mounting
(``mount_error``, the fixed error of Sec. 6.2.1). It sees the 4 x 8 markers of the calibration
target that fall in its field of view (``fov_deg`` = 15 deg half-angle, at least 10 cm in front),
each as a 6-D pose in the camera frame with detection noise, and misses about 10 % of them
(``miss_rate``, lighting). The arm of the scene (torque motors, not used here) is held at home by
stiff joint springs; every other hinge by a weak one.

The task is ``native``: settling runs native MuJoCo to rest (``mj_step`` until every joint speed
is below ``settle_tol``, at most ``max_settle_steps``), which neither MJX nor ``jit`` can do with
a data-dependent stop. Every function runs on the host with NumPy; ``tasks.native_batch_rollouts``
loops over a batch.

Protocol, one rollout = one commanded configuration (T = 1):

* ``params``: [4] commanded neck angles (lower pan, lower tilt, upper pan, upper tilt; rad).
* ``reset``: the random draws of one detection (``HeadState``); ``sample_states`` draws them from
  a NumPy generator in the order the calibration experiment has always used (per configuration:
  32 uniforms for the misses, then 32 x 3 position and 32 x 3 orientation normals).
* ``rollout`` -> ``Trace``: plan = the command, the rigid forward model's upper-tilt link pose
  H_B^UT(theta) at it (``fk``) and its camera pose (fk o X_nominal); world = the settled (true)
  link pose, the true camera pose (link o X_nominal o mount error), the settle steps and whether
  it settled; sensors = the detected marker poses in the camera frame (noisy) and their
  visibility [32].
* ``cost``: [1], the rigid model's camera pose error against the true camera pose,
  |dp| + ``cost_rotation_weight`` |dr| (m, with m per rad): the task error the GPs of Sec. 6.2.2
  learn. It is measured on the noise-free truth, so it is defined even where no marker is seen.
* ``outcome``: ``success`` (settled within ``max_settle_steps``, not diverged), settle steps,
  detected markers and the camera pose error (m, rad).
* ``demonstration``: trajectory = the training configurations of Sec. 6.2 (lower pan at -90, -45,
  0, 45, 90 deg and lower tilt straight or forward: 10 lower configurations, the upper unit
  pointing the camera at 6 locations on the target: 60 configurations; ``dt`` 0, a set of
  configurations, not a time series); params = the camera aimed at the target's centre with the
  lower unit straight.

A non-finite command is not simulated: its trace is NaN, ``diverged`` True and nothing is seen.
"""

from __future__ import annotations

import dataclasses
import functools
import sys
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from jaxasm import gp
from jaxasm.sim.scene import load_scene
from jaxasm.sim.tasks.base import Demonstration, Trace, register

HEAD_JOINTS = ("lower_pan", "lower_tilt", "upper_pan", "upper_tilt")
N_MARKERS = 32
# MuJoCo warnings after which it resets the data: the settled pose would be meaningless.
SETTLE_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC,
    mujoco.mjtWarning.mjWARN_BADCTRL,
)
# The host-side pose maths runs as a few tiny jitted kernels, compiled once each at optimisation
# level 0: one rollout calls each once, so compile time is what counts (level 0 compiles ~2x
# faster here and gives the same numbers).
host_jit = functools.partial(jax.jit, compiler_options={"xla_backend_optimization_level": 0})


@dataclasses.dataclass(frozen=True)
class HeadConfig:
    """Simulator settings (SI units; angles in radians unless named _deg).

    Attributes:
        lower_pans_deg, lower_tilts: lower-unit angles of the training configurations.
        n_train_targets: target locations the upper unit points at per lower configuration (<= 6).
        fov_deg: half-angle of the usable field of view.
        miss_rate: probability that a marker in view is not detected.
        pos_noise: m per axis, marker position noise in the camera frame.
        rot_noise_deg: deg per axis, marker orientation noise.
        mount_error: camera mounting error as (rotation vector, translation) [6] (rad, m).
        settle_tol: rad/s, settled when every joint speed is below it.
        max_settle_steps: physics steps at most.
        cost_rotation_weight: m per rad of rotation error in the cost.
    """

    lower_pans_deg: tuple[float, ...] = (-90.0, -45.0, 0.0, 45.0, 90.0)
    lower_tilts: tuple[float, ...] = (0.0, 0.6)  # straight, all the way forward
    n_train_targets: int = 6
    fov_deg: float = 15.0
    miss_rate: float = 0.1
    pos_noise: float = 0.001
    rot_noise_deg: float = 1.0
    mount_error: tuple[float, ...] = (0.01, -0.015, 0.008, 0.004, -0.003, 0.005)
    settle_tol: float = 1e-7
    max_settle_steps: int = 5000
    cost_rotation_weight: float = 0.05

    def __post_init__(self):
        if not 1 <= self.n_train_targets <= 6:
            raise ValueError(f"n_train_targets must be in 1..6, got {self.n_train_targets}")
        if len(self.mount_error) != 6:
            raise ValueError(f"mount_error must have 6 entries, got {len(self.mount_error)}")
        if not 0.0 <= self.miss_rate < 1.0:
            raise ValueError(f"miss_rate must be in [0, 1), got {self.miss_rate}")
        if not 0.0 < self.fov_deg < 90.0:
            raise ValueError(f"fov_deg must be in (0, 90), got {self.fov_deg}")
        if self.max_settle_steps < 1 or not self.settle_tol > 0.0:
            raise ValueError("max_settle_steps must be >= 1 and settle_tol > 0")


def default_config() -> HeadConfig:
    return HeadConfig()


def quick_config() -> HeadConfig:
    """The ``--quick`` preset: 3 lower pans (36 training configurations), shorter settling."""
    return HeadConfig(lower_pans_deg=(-90.0, 0.0, 90.0), max_settle_steps=3000)


@dataclasses.dataclass(frozen=True, eq=False)
class HeadModel:
    """The prepared MuJoCo model, resolved ids and the target geometry (host NumPy).

    Attributes:
        mj: the ``mujoco.MjModel`` with the joint springs and damping set (the task's mj_model).
        data, fk_data: host scratch ``MjData`` for settling and for the rigid model; every call
            re-initialises what it reads, so results depend on the arguments only.
        home: [nq] home keyframe.
        qpos, act: [4] qpos addresses and actuator ids of the neck joints.
        ut_body, upper_pan_body: body ids of the upper tilt and upper pan links.
        target_pose: the calibration target's pose in the base frame (H_T^B, true).
        marker_local: [32] marker poses in the target frame.
        x_nominal: the left camera in the upper-tilt link as designed (X of Sec. 6.2.1).
    """

    mj: mujoco.MjModel
    data: mujoco.MjData
    fk_data: mujoco.MjData
    home: np.ndarray
    qpos: np.ndarray
    act: np.ndarray
    ut_body: int
    upper_pan_body: int
    target_pose: gp.RigidTransform
    marker_local: gp.RigidTransform
    x_nominal: gp.RigidTransform


class HeadState(NamedTuple):
    """The random draws of one detection.

    Attributes:
        detect_u: [32] uniforms; a marker in view is detected when its draw exceeds miss_rate.
        normal: [32, 6] standard normals of the position (first 3) and orientation noise.
    """

    detect_u: np.ndarray
    normal: np.ndarray


class HeadPlan(NamedTuple):
    """command [T, 4] neck angles; link_fk [T] the rigid model's upper-tilt link pose
    H_B^UT(theta); camera_fk [T] its camera pose link_fk o X_nominal."""

    command: np.ndarray
    link_fk: gp.RigidTransform
    camera_fk: gp.RigidTransform


class HeadWorld(NamedTuple):
    """link [T] settled upper-tilt link pose; camera [T] true left-camera pose; settle_steps [T]
    physics steps taken; settled [T] bool, came to rest within max_settle_steps."""

    link: gp.RigidTransform
    camera: gp.RigidTransform
    settle_steps: np.ndarray
    settled: np.ndarray


class HeadSensors(NamedTuple):
    """markers [T, 32] noisy marker poses in the camera frame; visible [T, 32] bool detected."""

    markers: gp.RigidTransform
    visible: np.ndarray


class HeadOutcome(NamedTuple):
    """success [] settled and not diverged; settle_steps [] int; n_visible [] detected markers;
    position_error [] m and rotation_error [] rad of the rigid model's camera pose."""

    success: np.ndarray
    settle_steps: np.ndarray
    n_visible: np.ndarray
    position_error: np.ndarray
    rotation_error: np.ndarray


def _rigid(pos, quat) -> gp.RigidTransform:
    return gp.RigidTransform(np.asarray(quat), np.asarray(pos))


def _body_pose(data: mujoco.MjData, body: int) -> gp.RigidTransform:
    quat = data.xquat[body].copy()  # MuJoCo's own (normalised) body quaternion; w >= 0
    return _rigid(data.xpos[body].copy(), quat if quat[0] >= 0 else -quat)


def _np(tree):
    return jax.tree.map(np.asarray, tree)


def load(config: HeadConfig) -> tuple[mujoco.MjModel, HeadModel]:
    spec, mj = load_scene("head")
    home = mj.key_qpos[spec.home_key].copy()
    head_ids = [mj.joint(n).id for n in HEAD_JOINTS]
    arm = [mj.joint(f"arm_j{i}").id for i in range(1, 8)]
    for j in range(mj.njnt):
        if mj.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE and j not in head_ids:
            mj.jnt_stiffness[j] = 5.0
    mj.jnt_stiffness[arm] = 5000.0
    mj.dof_damping[[mj.jnt_dofadr[j] for j in arm]] = 200.0
    mj.qpos_spring[:] = home
    cam = mj.site("cam_left").id
    markers = np.array([mj.site(f"m{r}{c}").id for r in range(4) for c in range(8)])
    fk_data = mujoco.MjData(mj)
    mujoco.mj_kinematics(mj, fk_data)
    model = HeadModel(
        mj=mj,
        data=mujoco.MjData(mj),
        fk_data=fk_data,
        home=home,
        qpos=np.array([mj.jnt_qposadr[j] for j in head_ids]),
        act=np.array([mj.actuator(n).id for n in HEAD_JOINTS]),
        ut_body=mj.body("upper_tilt").id,
        upper_pan_body=mj.body("upper_pan").id,
        target_pose=_body_pose(fk_data, mj.body("calib_target").id),
        # the markers are sites of the target body, with its orientation
        marker_local=_rigid(mj.site_pos[markers].copy(), np.tile([1.0, 0, 0, 0], (N_MARKERS, 1))),
        x_nominal=_rigid(mj.site_pos[cam].copy(), mj.site_quat[cam].copy()),
    )
    return mj, model


def fk(model: HeadModel, command) -> gp.RigidTransform:
    """Rigid forward model H_B^UT(theta): the upper-tilt link pose at commanded angles [4]."""
    d = model.fk_data
    d.qpos[:] = model.home
    d.qpos[model.qpos] = command
    mujoco.mj_kinematics(model.mj, d)
    return _body_pose(d, model.ut_body)


def unstable(data: mujoco.MjData) -> bool:
    """MuJoCo warned of a bad state (and reset the data) or the positions are not finite."""
    warned = any(data.warning[w].number > 0 for w in SETTLE_WARNINGS)
    return warned or not bool(np.all(np.isfinite(data.qpos)))


def settle(config: HeadConfig, model: HeadModel, command):
    """Command [4] to the position servos and simulate to rest from there.

    Returns:
        (settled upper-tilt link pose, physics steps, settled within max steps, diverged).
    """
    mj, data = model.mj, model.data
    mujoco.mj_resetData(mj, data)
    data.qpos[:] = model.home
    data.qpos[model.qpos] = command
    data.ctrl[:] = 0.0
    data.ctrl[model.act] = command
    settled = False
    for step in range(config.max_settle_steps):
        mujoco.mj_step(mj, data)
        if step > 20 and np.max(np.abs(data.qvel)) < config.settle_tol:
            settled = True
            break
    diverged = unstable(data)
    mujoco.mj_kinematics(mj, data)
    return _body_pose(data, model.ut_body), step + 1, settled and not diverged, diverged


def lower_configurations(config: HeadConfig) -> list[tuple[float, float]]:
    """The (lower pan, lower tilt) pairs of the training configurations (rad)."""
    return [(np.deg2rad(p), t) for p in config.lower_pans_deg for t in config.lower_tilts]


def target_region(model: HeadModel):
    """The marker grid in the world with a 3 cm margin: (lo [2], hi [2]) in x, y and its z."""
    grid = np.asarray(_markers_world(model.target_pose, model.marker_local).translation)
    return grid.min(axis=0)[:2] - 0.03, grid.max(axis=0)[:2] + 0.03, grid[0, 2]


def aim(model: HeadModel, lower: tuple[float, float], point) -> np.ndarray:
    """Neck angles [4]: the lower unit at ``lower``, the upper unit pointing the link's x axis
    (the camera's optical axis) from the tilt axis at the world point [3] (IK of Sec. 6.2)."""
    d = model.fk_data
    d.qpos[:] = model.home
    d.qpos[model.qpos] = np.array([lower[0], lower[1], 0.0, 0.0])
    mujoco.mj_kinematics(model.mj, d)
    rot = d.xmat[model.upper_pan_body].reshape(3, 3)
    v = rot.T @ (np.asarray(point) - d.xpos[model.ut_body])
    pan = np.arctan2(v[1], v[0])
    tilt = np.arctan2(-v[2], np.hypot(v[0], v[1]))  # about +y: positive tilts down
    return np.array([lower[0], lower[1], pan, tilt])


def training_configurations(config: HeadConfig, model: HeadModel) -> np.ndarray:
    """[n_lower * n_train_targets, 4]: each lower configuration, the camera aimed at 6 spots
    (2 x 3 over the target region)."""
    lo, hi, z = target_region(model)
    spots = [
        np.array([lo[0] + a * (hi[0] - lo[0]), lo[1] + b * (hi[1] - lo[1]), z])
        for a in (0.3, 0.7)
        for b in np.linspace(0.2, 0.8, 3)
    ][: config.n_train_targets]
    return np.array([aim(model, low, p) for low in lower_configurations(config) for p in spots])


def sample_states(config: HeadConfig, rng: np.random.Generator, n: int) -> HeadState:
    """n detections' draws [n, ...] from ``rng``, configuration after configuration."""
    del config  # the draws are standard; the config scales them in ``rollout``
    u, z = [], []
    for _ in range(n):
        u.append(rng.uniform(size=N_MARKERS))
        z.append(np.concatenate([rng.normal(size=(N_MARKERS, 3)) for _ in range(2)], axis=1))
    return HeadState(np.asarray(u).reshape(n, N_MARKERS), np.asarray(z).reshape(n, N_MARKERS, 6))


def key_rng(key) -> np.random.Generator:
    """A NumPy generator seeded from a JAX key (typed or raw)."""
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    return np.random.default_rng(np.asarray(key).ravel())


def reset(config: HeadConfig, model: HeadModel, key) -> HeadState:
    del model
    return jax.tree.map(lambda a: a[0], sample_states(config, key_rng(key), 1))


@host_jit
def _markers_world(target_pose, marker_local):
    """[32] marker poses in the base frame, target o marker."""
    return gp.compose(gp.transform.broadcast(target_pose, N_MARKERS), marker_local)


@host_jit
def _view(link, link_fk, x_nominal, markers_world, mount_error, noise):
    """The true camera pose link o X_nominal o mount error, the rigid model's link_fk o
    X_nominal, the 32 markers' positions in the true camera frame [32, 3], and their detected
    poses (``noise`` [32, 6] added). One compilation for the whole detection."""
    camera = gp.compose(gp.compose(link, x_nominal), gp.transform.exp_delta(mount_error))
    in_cam = gp.compose(gp.transform.broadcast(gp.inverse(camera), N_MARKERS), markers_world)
    camera_fk = gp.compose(link_fk, x_nominal)
    return camera, camera_fk, in_cam.translation, gp.apply_correction(in_cam, noise)


# the costs of both calibration tasks: one compilation
pose_error = host_jit(gp.pose_error)


def one_sample_trace(plan, world, sensors, diverged: bool, qpos=None) -> Trace:
    """The ``Trace`` of one settled configuration: every leaf gets the time axis T = 1
    (``qpos`` [nq], the settled configuration, becomes [1, nq])."""
    one = lambda tree: jax.tree.map(lambda a: np.asarray(a)[None], tree)  # noqa: E731
    return Trace(
        one(plan),
        one(world),
        one(sensors),
        np.array([not diverged]),
        np.bool_(diverged),
        None if qpos is None else one(qpos),
    )


def pose_cost(err, rotation_weight: float, diverged) -> tuple[np.ndarray, np.ndarray]:
    """costs [T] = |dp| + rotation_weight |dr| of pose errors err [T, 6], and valid [] (not
    diverged, finite)."""
    err = np.asarray(err)
    costs = np.linalg.norm(err[:, :3], axis=-1) + rotation_weight * np.linalg.norm(
        err[:, 3:], axis=-1
    )
    return costs, np.bool_(not bool(diverged) and bool(np.all(np.isfinite(costs))))


def rollout(config: HeadConfig, model: HeadModel, state: HeadState, params) -> Trace:
    command = np.asarray(params, np.float64)
    if command.shape != (4,):
        raise ValueError(f"head params must be [4] neck angles, got shape {command.shape}")
    if np.all(np.isfinite(command)):
        link_fk = fk(model, command)
        link, steps, settled, diverged = settle(config, model, command)
        qpos = model.data.qpos.copy()  # settle leaves the settled state in model.data
    else:
        nan = _rigid(np.full(3, np.nan), np.full(4, np.nan))
        link_fk, link, steps, settled, diverged = nan, nan, 0, False, True
        qpos = np.full(model.mj.nq, np.nan)
    z = np.asarray(state.normal)
    noise = np.concatenate(
        [config.pos_noise * z[:, :3], np.deg2rad(config.rot_noise_deg) * z[:, 3:]], axis=1
    )
    markers = _markers_world(model.target_pose, model.marker_local)
    mount_error = jnp.asarray(config.mount_error)
    camera, camera_fk, p, sensed = _view(
        link, link_fk, model.x_nominal, markers, mount_error, jnp.asarray(noise)
    )
    p = np.asarray(p)
    angle = np.arctan2(np.hypot(p[:, 0], p[:, 1]), p[:, 2])
    visible = (
        (p[:, 2] > 0.1)
        & (angle < np.deg2rad(config.fov_deg))
        & (np.asarray(state.detect_u) > config.miss_rate)
    )
    return one_sample_trace(
        HeadPlan(command, link_fk, camera_fk),
        HeadWorld(link, camera, np.int32(steps), np.bool_(settled)),
        HeadSensors(_np(sensed), visible),
        diverged,
        qpos,
    )


def camera_error(trace: Trace) -> np.ndarray:
    """[T, 6] pose error of the rigid model's camera pose fk o X_nominal against the true one."""
    return np.asarray(pose_error(trace.plan.camera_fk, trace.world.camera))


def cost(config: HeadConfig, model: HeadModel, trace: Trace):
    del model
    return pose_cost(camera_error(trace), config.cost_rotation_weight, trace.diverged)


def outcome(config: HeadConfig, model: HeadModel, trace: Trace) -> HeadOutcome:
    del config, model
    err = camera_error(trace)[-1]
    return HeadOutcome(
        success=np.bool_(trace.world.settled[-1] and not trace.diverged),
        settle_steps=np.asarray(trace.world.settle_steps[-1]),
        n_visible=np.int32(np.sum(trace.sensors.visible[-1])),
        position_error=np.float64(np.linalg.norm(err[:3])),
        rotation_error=np.float64(np.linalg.norm(err[3:])),
    )


def demonstration(config: HeadConfig, model: HeadModel) -> Demonstration:
    lo, hi, z = target_region(model)
    nominal = aim(model, (0.0, 0.0), np.array([*(0.5 * (lo + hi)), z]))
    return Demonstration(training_configurations(config, model), 0.0, nominal)


register("head", sys.modules[__name__], native=True)
