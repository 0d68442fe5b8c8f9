"""Sensor read-out in the frames the thesis uses (hand frame, world frame, goal/object frame).

Wrist force/torque sign convention (Eq. 5.8). MuJoCo's ``force``/``torque`` sensors at site
``ft`` (on the hand body) report the wrench that the parent (the arm's last link) exerts on the
child (the hand), about the site, in the site frame: at rest it reads +m_hand g upwards. The
thesis's force controller, Eq. (5.8), needs F as the wrench acting ON the robot, so we map the
sign explicitly:

    wrist_wrench  = -(MuJoCo reading): the wrench the hand side (hand weight, hand inertia and
                    whatever the hand touches) exerts on the arm at the flange. This is what a
                    real wrist F/T sensor measures, and what Sec. 5.3.5 records as the expected
                    force profile in open-loop executions.
    contact_wrench = wrist_wrench - (static weight of the hand about the sensor): the wrench the
                    environment exerts on the robot through the hand (quasi-static: the hand's
                    inertial forces are not removed). Use it to command contact forces
                    (e.g. press on a table with 10 N: F_des = [0, 0, +10, 0, 0, 0] in the world
                    frame, the table pushing up on the robot).

Both come as [6] = (force [3], torque [3]) in the hand frame (site ``ft``) and in the world frame.
Knuckle torques are the distal-joint components of torque sensors at the second finger joints,
positive when the proximal link pushes the distal link closed (i.e. when the finger squeezes an
object). The accelerometer reads proper acceleration (+g upwards at rest) in the hand frame; the
band-pass of Eq. (4.7) is the caller's (see DESIGN.md errata).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from jaxasm.sim.scene import SceneSpec, sensor_slice
from jaxasm.sim.spatial import mat_to_quat, quat_conj, quat_mul, quat_to_mat


class Sensors(NamedTuple):
    """Sensor signals of one environment at one instant (None where the scene lacks them).

    Attributes:
        wrist_wrench: [6] wrench of the hand side on the arm, hand frame (see module doc).
        wrist_wrench_world: [6] the same in the world frame.
        contact_wrench: [6] environment wrench on the robot (hand weight removed), hand frame.
        contact_wrench_world: [6] the same in the world frame (F of Eq. 5.8 for contact forces).
        finger_torque: [3] knuckle torques of fingers f1, f2, f3 (N m, + squeezes).
        finger_pressure: [4] normal force on the f1, f2, f3 fingertip pads and the palm pad (N).
        hand_acc: [3] accelerometer in the hand frame (m/s^2, +g up at rest).
        ee_pos: [3] end-effector (grasp site) position, world frame.
        ee_quat: [4] end-effector orientation (hand frame), world frame.
        object_pos: [n_objects, 3] object positions, world frame.
        object_quat: [n_objects, 4] object orientations, world frame.
        object_pos_hand: [n_objects, 3] object positions in the hand frame (grasp site origin).
        sensordata: [nsensordata] every raw MuJoCo sensor (scene extras by ``sensor_slice``).
    """

    wrist_wrench: jax.Array | None
    wrist_wrench_world: jax.Array | None
    contact_wrench: jax.Array | None
    contact_wrench_world: jax.Array | None
    finger_torque: jax.Array | None
    finger_pressure: jax.Array | None
    hand_acc: jax.Array | None
    ee_pos: jax.Array | None
    ee_quat: jax.Array | None
    object_pos: jax.Array
    object_quat: jax.Array
    object_pos_hand: jax.Array | None
    sensordata: jax.Array


def _vec3(sensordata, adr):
    return sensordata[adr : adr + 3]


def hand_weight_wrench(spec: SceneSpec, model: mjx.Model, data: mjx.Data) -> jax.Array:
    """[6] world-frame wrench of the hand's own weight about the F/T site (force, torque)."""
    mass = model.body_subtreemass[spec.hand_body]
    force = mass * model.opt.gravity
    arm = data.subtree_com[spec.hand_body] - data.site_xpos[spec.ft_site]
    return jnp.concatenate([force, jnp.cross(arm, force)])


def _rotate6(rot, w):
    return jnp.concatenate([rot @ w[:3], rot @ w[3:]])


def read_sensors(spec: SceneSpec, model: mjx.Model, data: mjx.Data) -> Sensors:
    """All sensor signals of one environment (see ``Sensors`` for shapes and frames)."""
    sd = data.sensordata
    n_obj = len(spec.object_body)
    bodies = np.asarray(spec.object_body, dtype=np.int32)
    obj_pos = data.xpos[bodies] if n_obj else jnp.zeros((0, 3), sd.dtype)
    obj_quat = data.xquat[bodies] if n_obj else jnp.zeros((0, 4), sd.dtype)
    if not spec.has_arm:
        none = None
        return Sensors(
            none, none, none, none, none, none, none, none, none, obj_pos, obj_quat, none, sd
        )
    rot = data.site_xmat[spec.ft_site]  # hand frame -> world
    reading = jnp.concatenate([_vec3(sd, spec.ft_force_adr), _vec3(sd, spec.ft_torque_adr)])
    wrist = -reading
    wrist_world = _rotate6(rot, wrist)
    contact_world = wrist_world - hand_weight_wrench(spec, model, data)
    contact = _rotate6(rot.T, contact_world)
    knuckles = jnp.stack(
        [
            jnp.dot(_vec3(sd, a), jnp.asarray(ax, sd.dtype))
            for a, ax in zip(spec.knuckle_adr, spec.knuckle_axis)
        ]
    )
    pressure = sd[np.asarray(spec.touch_adr)]
    acc = _vec3(sd, spec.hand_acc_adr)
    ee_pos = data.site_xpos[spec.grasp_site]
    ee_rot = data.site_xmat[spec.grasp_site]
    ee_quat = mat_to_quat(ee_rot)
    obj_hand = (obj_pos - ee_pos[None, :]) @ ee_rot
    return Sensors(
        wrist_wrench=wrist,
        wrist_wrench_world=wrist_world,
        contact_wrench=contact,
        contact_wrench_world=contact_world,
        finger_torque=knuckles,
        finger_pressure=pressure,
        hand_acc=acc,
        ee_pos=ee_pos,
        ee_quat=ee_quat,
        object_pos=obj_pos,
        object_quat=obj_quat,
        object_pos_hand=obj_hand,
        sensordata=sd,
    )


def sensor(spec: SceneSpec, data: mjx.Data, name: str) -> jax.Array:
    """Raw values of the MuJoCo sensor ``name`` (e.g. ``"drill_trigger"``, ``"box_acc"``)."""
    return data.sensordata[sensor_slice(spec, name)]


def wrench_in_frame(wrench_world: jax.Array, frame_quat: jax.Array) -> jax.Array:
    """[6] world-frame wrench expressed in a frame with world orientation ``frame_quat`` [4].

    Sec. 5.5.4 encodes expected forces in the frame of the movement goal (the object); rotate
    the error there and back with ``wrench_to_world``. Torques keep their reference point.
    """
    rot = quat_to_mat(frame_quat)
    return _rotate6(rot.T, wrench_world)


def wrench_to_world(wrench: jax.Array, frame_quat: jax.Array) -> jax.Array:
    """Inverse of :func:`wrench_in_frame`."""
    return _rotate6(quat_to_mat(frame_quat), wrench)


def pose_in_frame(pos, quat, frame_pos, frame_quat):
    """Pose (pos [3], quat [4]) relative to a frame (frame_pos [3], frame_quat [4])."""
    rel = quat_to_mat(frame_quat).T @ (pos - frame_pos)
    return rel, quat_mul(quat_conj(frame_quat), quat)
