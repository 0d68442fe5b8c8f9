"""Scenes: the MJCF files in ``models/``, and the ids resolved once from each ``MjModel``.

A :class:`SceneSpec` is a frozen, hashable record of everything that fixes a shape or an index
(joint, actuator, site, sensor and body ids, the home keyframe, default reset noise). It is a
static argument of the jitted functions; the ``mjx.Model`` is always passed separately, so it can
be randomised and vmapped (``randomize``).

Scenes (``SCENES``), thesis sections in brackets:
    ``flashlight``  arm + hand (finger mounts widened), upright cylinder to grasp under pose
                    uncertainty (5.3.6, Fig. 5.6)
    ``cup``         the flashlight scene with a wide cup in its place (5.3.6, Fig. 5.7)
    ``drill``       arm + hand, drill with a spring-loaded trigger (5.4.5)
    ``pool``        arm + hand holding a cue, cue ball on a tilted table, scan line (4.3.5)
    ``box``         two task-frame chopstick grippers and a box to flip (4.3.6)
    ``head``        arm + hand and a two pan/tilt-unit head with cameras and a spring (6.2)
    ``pour``        arm + hand, a bottle, a cup and an obstacle marker (4.2, Figs. 4.4-4.6)
    ``cap``         arm + hand, a fixed bottle whose cap comes off after enough turning (5.5.4)
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import mujoco
import numpy as np

MODELS_DIR = Path(__file__).resolve().parents[2] / "models"

ARM_JOINTS = tuple(f"arm_j{i}" for i in range(1, 8))
FINGERS = ("f1", "f2", "f3")
TOUCH_PADS = ("f1_tip", "f2_tip", "f3_tip", "palm_pad")


@dataclasses.dataclass(frozen=True)
class SceneInfo:
    """Registry entry: which file, which free bodies are task objects, default reset noise.

    Attributes:
        file: MJCF file name in ``models/``.
        objects: names of free bodies whose poses are read out and perturbed at reset.
        pos_noise: default half-width (m) of the uniform planar (x, y) noise on object positions.
        yaw_noise: default half-width (rad) of the uniform noise on object yaw about world z.
        finger_mount: optional distance (m) of the finger mounts from the palm axis, along the
            hand's x (finger 3's proximal joint at -finger_mount, the spread bases of fingers 1
            and 2 at +finger_mount). ``None`` keeps ``arm7_hand.xml``'s 0.04 m. The hand file is
            shared by every scene, so a scene that needs a wider hand moves the mounts when it
            is loaded (``mujoco.MjSpec``), leaving the other scenes as they were tuned.
    """

    file: str
    objects: tuple[str, ...] = ()
    pos_noise: float = 0.0
    yaw_noise: float = 0.0
    finger_mount: float | None = None

    def __post_init__(self):
        if self.finger_mount is not None and not 0.0 < self.finger_mount <= 0.15:
            raise ValueError(f"finger_mount must lie in (0, 0.15] m, got {self.finger_mount!r}")


# Finger mounts of the flashlight scene's hand (m from the palm axis). With the file's 0.04 the
# straight fingers leave 6 cm around the 5 cm flashlight, and a 4 cm misplacement put a fingertip
# head-on against it (no sideways force to give in to); at 0.07 the knuckles sit at the palm's
# rim and the aperture is 12 cm (``jaxasm.sim.tasks.grasp``, Sec. 5.3.6).
FLASHLIGHT_FINGER_MOUNT = 0.07

SCENES: dict[str, SceneInfo] = {
    # Fig. 5.6 misplaces the flashlight on a 4 cm grid over 28 x 20 cm.
    "flashlight": SceneInfo(
        "flashlight_scene.xml",
        ("flashlight",),
        pos_noise=0.04,
        finger_mount=FLASHLIGHT_FINGER_MOUNT,
    ),
    # Fig. 5.7: a side grasp of a misplaced cup, the flashlight scene's hand and home pose.
    "cup": SceneInfo(
        "cup_scene.xml", ("cup",), pos_noise=0.04, finger_mount=FLASHLIGHT_FINGER_MOUNT
    ),
    "drill": SceneInfo("drill_scene.xml", ("drill",), pos_noise=0.02, yaw_noise=0.1),
    # The apparatus returns the ball to the same place; the ball rests against a stop.
    "pool": SceneInfo("pool_scene.xml", ("ball",)),
    "box": SceneInfo("box_scene.xml", ("box",), pos_noise=0.005, yaw_noise=0.05),
    "head": SceneInfo("head_scene.xml", ()),
    # Grasp-pour-place demonstration of Sec. 4.2 (``jaxasm.sim.tasks.pour``).
    "pour": SceneInfo("pour_scene.xml", ("bottle",)),
    # Cap on a hinge + slide of a fixed bottle (``jaxasm.sim.tasks.cap``); no free body.
    "cap": SceneInfo("cap_scene.xml", ()),
}


@dataclasses.dataclass(frozen=True)
class SceneSpec:
    """Static ids of one scene, resolved once from its ``MjModel`` (hashable, jit-static).

    Index fields are tuples of ints (``-1`` or empty where a scene lacks the part). Robot fields
    are empty for scenes without the arm (``has_arm`` False).

    Attributes:
        name: scene name (key of ``SCENES``) or the file stem.
        path: absolute MJCF path.
        nq, nv, nu: sizes of qpos, qvel and ctrl.
        timestep: physics step (s).
        home_key: index of the ``home`` keyframe.
        has_arm: whether the scene contains the arm + hand of ``arm7_hand.xml``.
        arm_qpos, arm_dof, arm_act: [7] qpos addresses, dof addresses, actuator ids of arm_j1..7.
        finger_qpos, finger_dof, finger_act: [3] proximal (actuated) joint of fingers f1, f2, f3.
        finger_dist_dof: [3] dof address of each finger's distal joint.
        spread_qpos, spread_dof, spread_act: the spread joint of fingers 1 and 2.
        hand_body: body id of the hand (everything the wrist F/T sensor weighs).
        ft_site, imu_site, grasp_site: site ids (grasp = end-effector point of Eq. 5.7).
        ft_force_adr, ft_torque_adr, hand_acc_adr: sensordata addresses (3 values each).
        knuckle_adr: [3] sensordata addresses of the knuckle torque sensors.
        knuckle_axis: [3] closing axes of the distal joints in the knuckle sensor frames.
        touch_adr: [4] sensordata addresses of the f1, f2, f3 fingertip and palm pads.
        object_names: task objects (free bodies).
        object_body: body ids of the objects.
        object_qpos, object_dof: qpos / dof addresses of the objects' free joints.
        object_geoms: geom ids belonging to the objects (friction randomisation).
        free_qpos: qpos addresses of every free joint (their positions are bounded by
            ``max_position`` in the divergence test).
        sensor_names, sensor_adr, sensor_dim: every sensor, for :func:`sensor_slice`.
        pos_noise, yaw_noise: default reset noise (see ``SceneInfo``).
        max_speed: runaway threshold on |qvel| (rad/s or m/s) for the ``diverged`` flag.
        max_position: runaway threshold on |position| (m) of free bodies.
    """

    name: str
    path: str
    nq: int
    nv: int
    nu: int
    timestep: float
    home_key: int
    has_arm: bool
    arm_qpos: tuple[int, ...]
    arm_dof: tuple[int, ...]
    arm_act: tuple[int, ...]
    finger_qpos: tuple[int, ...]
    finger_dof: tuple[int, ...]
    finger_act: tuple[int, ...]
    finger_dist_dof: tuple[int, ...]
    spread_qpos: int
    spread_dof: int
    spread_act: int
    hand_body: int
    ft_site: int
    imu_site: int
    grasp_site: int
    ft_force_adr: int
    ft_torque_adr: int
    hand_acc_adr: int
    knuckle_adr: tuple[int, ...]
    knuckle_axis: tuple[tuple[float, float, float], ...]
    touch_adr: tuple[int, ...]
    object_names: tuple[str, ...]
    object_body: tuple[int, ...]
    object_qpos: tuple[int, ...]
    object_dof: tuple[int, ...]
    object_geoms: tuple[int, ...]
    free_qpos: tuple[int, ...]
    sensor_names: tuple[str, ...]
    sensor_adr: tuple[int, ...]
    sensor_dim: tuple[int, ...]
    pos_noise: float = 0.0
    yaw_noise: float = 0.0
    max_speed: float = 200.0
    max_position: float = 20.0

    def sensor_index(self, name: str) -> int:
        """Position of sensor ``name`` in ``sensor_names`` (``KeyError`` if absent)."""
        try:
            return self.sensor_names.index(name)
        except ValueError:
            raise KeyError(f"scene {self.name!r} has no sensor {name!r}") from None

    def actuator_ids(self) -> tuple[int, ...]:
        """All actuator ids (0..nu-1)."""
        return tuple(range(self.nu))


def scene_path(scene: str | Path) -> Path:
    """Absolute path of a registered scene name or of an MJCF file path."""
    if isinstance(scene, str) and scene in SCENES:
        return MODELS_DIR / SCENES[scene].file
    path = Path(scene)
    if not path.is_file():
        raise ValueError(
            f"unknown scene {str(scene)!r}: not one of {sorted(SCENES)} and not an MJCF file"
        )
    return path.resolve()


def _id(model: mujoco.MjModel, objtype, name: str) -> int:
    return int(mujoco.mj_name2id(model, objtype, name))


def _sensor(model, name) -> int:
    i = _id(model, mujoco.mjtObj.mjOBJ_SENSOR, name)
    if i < 0:
        raise ValueError(f"sensor {name!r} missing from the model")
    return int(model.sensor_adr[i])


def _joint(model, name):
    j = _id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
    if j < 0:
        raise ValueError(f"joint {name!r} missing from the model")
    return j, int(model.jnt_qposadr[j]), int(model.jnt_dofadr[j])


def _actuator_of_joint(model, joint_id) -> int:
    for a in range(model.nu):
        if (
            model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT
            and model.actuator_trnid[a, 0] == joint_id
        ):
            return a
    raise ValueError(f"no actuator drives joint {model.joint(joint_id).name!r}")


def _knuckle_axis(model, finger) -> tuple[float, float, float]:
    """Closing axis of the finger's distal joint, in the frame of its knuckle torque site."""
    j, _, _ = _joint(model, f"{finger}_j2")
    s = _id(model, mujoco.mjtObj.mjOBJ_SITE, f"{finger}_knuckle")
    if model.site_bodyid[s] != model.jnt_bodyid[j]:
        raise ValueError(f"site {finger}_knuckle must be on the body of {finger}_j2")
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, model.site_quat[s])
    axis = rot.reshape(3, 3).T @ model.jnt_axis[j]  # body frame -> site frame
    return tuple(float(a) for a in axis)


def make_spec(model: mujoco.MjModel, name: str, info: SceneInfo | None = None) -> SceneSpec:
    """Resolve every id a scene needs from its ``MjModel`` (done once, outside any jit)."""
    info = info or SceneInfo(file=name)
    key = _id(model, mujoco.mjtObj.mjOBJ_KEY, "home")
    if key < 0:
        raise ValueError(f"scene {name!r} has no 'home' keyframe")
    has_arm = _id(model, mujoco.mjtObj.mjOBJ_JOINT, "arm_j1") >= 0
    robot = {}
    if has_arm:
        arm = [_joint(model, n) for n in ARM_JOINTS]
        fingers = [_joint(model, f"{f}_j1") for f in FINGERS]
        dist = [_joint(model, f"{f}_j2") for f in FINGERS]
        spread = _joint(model, "f1_spread")
        robot = dict(
            arm_qpos=tuple(q for _, q, _ in arm),
            arm_dof=tuple(v for _, _, v in arm),
            arm_act=tuple(_actuator_of_joint(model, j) for j, _, _ in arm),
            finger_qpos=tuple(q for _, q, _ in fingers),
            finger_dof=tuple(v for _, _, v in fingers),
            finger_act=tuple(_actuator_of_joint(model, j) for j, _, _ in fingers),
            finger_dist_dof=tuple(v for _, _, v in dist),
            spread_qpos=spread[1],
            spread_dof=spread[2],
            spread_act=_actuator_of_joint(model, spread[0]),
            hand_body=_id(model, mujoco.mjtObj.mjOBJ_BODY, "hand"),
            ft_site=_id(model, mujoco.mjtObj.mjOBJ_SITE, "ft"),
            imu_site=_id(model, mujoco.mjtObj.mjOBJ_SITE, "imu"),
            grasp_site=_id(model, mujoco.mjtObj.mjOBJ_SITE, "grasp"),
            ft_force_adr=_sensor(model, "ft_force"),
            ft_torque_adr=_sensor(model, "ft_torque"),
            hand_acc_adr=_sensor(model, "hand_acc"),
            knuckle_adr=tuple(_sensor(model, f"{f}_knuckle") for f in FINGERS),
            knuckle_axis=tuple(_knuckle_axis(model, f) for f in FINGERS),
            touch_adr=tuple(_sensor(model, p) for p in TOUCH_PADS),
        )
    else:
        robot = dict(
            arm_qpos=(),
            arm_dof=(),
            arm_act=(),
            finger_qpos=(),
            finger_dof=(),
            finger_act=(),
            finger_dist_dof=(),
            spread_qpos=-1,
            spread_dof=-1,
            spread_act=-1,
            hand_body=-1,
            ft_site=-1,
            imu_site=-1,
            grasp_site=-1,
            ft_force_adr=-1,
            ft_torque_adr=-1,
            hand_acc_adr=-1,
            knuckle_adr=(),
            knuckle_axis=(),
            touch_adr=(),
        )
    obj_body, obj_qpos, obj_dof, obj_geoms = [], [], [], []
    for obj in info.objects:
        b = _id(model, mujoco.mjtObj.mjOBJ_BODY, obj)
        if b < 0:
            raise ValueError(f"object body {obj!r} missing from scene {name!r}")
        j = int(model.body_jntadr[b])
        if j < 0 or model.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE:
            raise ValueError(f"object {obj!r} must have a free joint as its first joint")
        obj_body.append(b)
        obj_qpos.append(int(model.jnt_qposadr[j]))
        obj_dof.append(int(model.jnt_dofadr[j]))
        obj_geoms.extend(int(g) for g in np.nonzero(model.geom_bodyid == b)[0])
    free = tuple(
        int(model.jnt_qposadr[j])
        for j in range(model.njnt)
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE
    )
    names = tuple(model.sensor(i).name for i in range(model.nsensor))
    return SceneSpec(
        name=name,
        path=str(info.file if Path(info.file).is_absolute() else MODELS_DIR / info.file),
        nq=int(model.nq),
        nv=int(model.nv),
        nu=int(model.nu),
        timestep=float(model.opt.timestep),
        home_key=key,
        has_arm=has_arm,
        object_names=tuple(info.objects),
        object_body=tuple(obj_body),
        object_qpos=tuple(obj_qpos),
        object_dof=tuple(obj_dof),
        object_geoms=tuple(obj_geoms),
        free_qpos=free,
        sensor_names=names,
        sensor_adr=tuple(int(a) for a in model.sensor_adr),
        sensor_dim=tuple(int(d) for d in model.sensor_dim),
        pos_noise=info.pos_noise,
        yaw_noise=info.yaw_noise,
        **robot,
    )


FINGER_MOUNT_BODIES = (("f3_prox", -1.0), ("f1_base", 1.0), ("f2_base", 1.0))


def compile_with_finger_mount(path: str | Path, finger_mount: float) -> mujoco.MjModel:
    """``MjModel`` of the MJCF at ``path`` with the hand's finger mounts ``finger_mount`` (m) from
    the palm axis (``SceneInfo.finger_mount``); everything else as in the file."""
    spec = mujoco.MjSpec.from_file(str(path))
    for name, side in FINGER_MOUNT_BODIES:
        body = spec.body(name)
        if body is None:
            raise ValueError(f"{path}: finger_mount needs the hand of arm7_hand.xml (no {name!r})")
        body.pos[0] = side * finger_mount
    return spec.compile()


def load_scene(scene: str | Path) -> tuple[SceneSpec, mujoco.MjModel]:
    """Load a scene (registered name or MJCF path) into MuJoCo and resolve its ids.

    A registered scene's ``SceneInfo`` applies to its file also when the file is given by path
    (e.g. the flashlight scene's ``finger_mount``).

    Returns:
        ``(spec, mj_model)``. Put the model on the device with ``mjx.put_model(mj_model)`` (or
        :func:`jaxasm.sim.put_model`).
    """
    path = scene_path(scene)
    if isinstance(scene, str) and scene in SCENES:
        info = SCENES[scene]
        name = scene
    else:
        name = path.stem.removesuffix("_scene")
        info = SCENES.get(name, SceneInfo(str(path)))
        info = dataclasses.replace(info, file=str(path))
    if info.finger_mount is None:
        model = mujoco.MjModel.from_xml_path(str(path))
    else:
        model = compile_with_finger_mount(path, info.finger_mount)
    return make_spec(model, name, info), model


def sensor_slice(spec: SceneSpec, name: str) -> slice:
    """``slice`` of sensor ``name`` in ``data.sensordata``."""
    i = spec.sensor_index(name)
    return slice(spec.sensor_adr[i], spec.sensor_adr[i] + spec.sensor_dim[i])
