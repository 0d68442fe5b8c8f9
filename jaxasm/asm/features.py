"""Virtual features of Sec. 5.5.1 / Tab. 5.19: hand-object geometry independent of the world pose.

Besides raw sensors, the ASMs of Sec. 5.5 take *virtual* features computed from several signals
(Tab. 5.19): distances between points on the hand and the closest point of the object, the
relative pose (position + quaternion) of the palm and tool frames to the object, and their
relative linear and angular velocities. "All features are encoded such that their values do not
depend on the absolute pose (in world coordinates) of the hand" (Sec. 5.5.1): everything here is
expressed in the object frame, so a rigid transform of the whole scene leaves it unchanged.

Here poses and velocities come as arrays (e.g. read from ``mjx.Data`` by the caller), never as
simulator objects. Conventions (DESIGN.md): Hamilton quaternions ``[w, x, y, z]``, world-frame
angular velocity (q_dot = 1/2 (0, omega) (x) q), SI units.

With an object frame (p_o, R_o = R(q_o), v_o, omega_o) and a hand frame (p, q, v, omega), all in
the world frame:

    relative position          p_rel = R_o^T (p - p_o)
    relative orientation       q_rel = conj(q_o) (x) q, sign chosen with w >= 0
    relative linear velocity   v_rel = R_o^T (v - v_o - omega_o x (p - p_o)) = d/dt p_rel
    relative angular velocity  w_rel = R_o^T (omega - omega_o),
                               so that q_rel_dot = 1/2 (0, w_rel) (x) q_rel

v_rel and w_rel are the time derivatives of the relative pose, seen from the (moving) object:
zero when the hand is rigidly attached to the object, whatever the two do in the world.

The thesis's 14 pose features are palm and tool (3 + 4 each), its 12 velocity features palm and
tool (3 + 3 each); ``hand_object_features`` stacks exactly these plus the P point distances
(Tab. 5.19 uses 10 points on the hand).

Out of scope: the audio features of Tab. 5.19 (8 MFCCs from the head microphones). The simulator
has no sound, so no ASM built on MuJoCo scenes carries them; the visual tracking that gives the
thesis its object and hand poses is replaced by the simulator's exact poses (add noise upstream to
model tracking error).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxasm._validate import check_finite, check_shape
from jaxasm.dmp.quaternion import (
    angular_velocity,
    continuous_hemisphere,
    quat_conjugate,
    quat_multiply,
    quat_to_matrix,
    short_way,
)

SHAPE_KINDS = ("point", "sphere", "box", "cylinder", "capsule")
_SIZE_LEN = {"point": 0, "sphere": 1, "box": 3, "cylinder": 2, "capsule": 2}


class Frame(NamedTuple):
    """Pose and velocity of one rigid frame at one instant, world frame (vmap for time series).

    Attributes:
        pos: [3] origin position (m).
        quat: [4] unit quaternion [w, x, y, z] of the frame's orientation.
        lin_vel: [3] linear velocity of the origin (m/s).
        ang_vel: [3] angular velocity, world frame (rad/s).
    """

    pos: jax.Array
    quat: jax.Array
    lin_vel: jax.Array
    ang_vel: jax.Array


@dataclasses.dataclass(frozen=True)
class ObjectShape:
    """Static geometry of the object, in its own frame (MuJoCo's geom size conventions).

    Attributes:
        kind: ``"point"`` (the frame origin), ``"sphere"`` (radius), ``"box"`` (half extents
            x, y, z), ``"cylinder"`` (radius, half height along z) or ``"capsule"`` (radius, half
            length of the segment along z).
        size: the sizes above, metres, all positive.
    """

    kind: str = "point"
    size: tuple[float, ...] = ()

    def __post_init__(self):
        if self.kind not in SHAPE_KINDS:
            raise ValueError(f"kind must be one of {SHAPE_KINDS}, got {self.kind!r}")
        size = tuple(float(s) for s in self.size)
        ok = len(size) == _SIZE_LEN[self.kind] and all(np.isfinite(s) and s > 0 for s in size)
        if not ok:
            raise ValueError(
                f"size of a {self.kind!r} must be {_SIZE_LEN[self.kind]} positive numbers, "
                f"got {self.size!r}"
            )
        object.__setattr__(self, "size", size)


def _check_vec(name: str, x, n: int) -> None:
    check_shape(name, x, (n,))
    check_finite(name, x)


def _check_frame(name: str, frame: Frame) -> None:
    if not isinstance(frame, Frame):
        raise ValueError(f"{name} must be a Frame(pos, quat, lin_vel, ang_vel)")
    _check_vec(f"{name}.pos", frame.pos, 3)
    _check_quat(f"{name}.quat", frame.quat)
    _check_vec(f"{name}.lin_vel", frame.lin_vel, 3)
    _check_vec(f"{name}.ang_vel", frame.ang_vel, 3)


def _check_quat(name: str, q) -> None:
    _check_vec(name, q, 4)
    if not isinstance(q, jax.core.Tracer):
        norm = float(np.linalg.norm(np.asarray(q, np.float64)))
        if abs(norm - 1.0) > 1e-3:
            raise ValueError(f"{name} must be a unit quaternion [w, x, y, z], got norm {norm:.4g}")


def _dtype(*xs):
    # Python lists have no dtype; their NumPy float64 is canonicalised to JAX's default float.
    return jnp.result_type(*(x if hasattr(x, "dtype") else np.asarray(x) for x in xs), float)


def _unit(q):
    return q / jnp.linalg.norm(q)


def relative_pose(pos, quat, ref_pos, ref_quat) -> tuple[jax.Array, jax.Array]:
    """Pose of a frame relative to a reference (object) frame, Tab. 5.19 (pose features).

    p_rel = R_ref^T (p - p_ref),  q_rel = conj(q_ref) (x) q  (normalised, sign with w >= 0).

    Args:
        pos: [3] frame position, world.
        quat: [4] frame orientation [w, x, y, z], world.
        ref_pos: [3] reference (object) position, world.
        ref_quat: [4] reference orientation, world.

    Returns:
        (p_rel [3], q_rel [4]): the frame in the reference frame; q_rel has unit norm and w >= 0,
        the one representative of the rotation (q and -q would otherwise be two feature values).
        The price is a sign flip of the vector part where the relative rotation passes 180 deg
        (w = 0); grasp-relative features stay far from it, but for a skill that sweeps through
        it, re-sign the recorded trace continuously (``jaxasm.dmp.quaternion
        .continuous_hemisphere``) before fitting statistics.
    """
    for name, x, n in (("pos", pos, 3), ("ref_pos", ref_pos, 3)):
        _check_vec(name, x, n)
    _check_quat("quat", quat)
    _check_quat("ref_quat", ref_quat)
    dtype = _dtype(pos, quat, ref_pos, ref_quat)
    return _relative_pose(*(jnp.asarray(a, dtype) for a in (pos, quat, ref_pos, ref_quat)))


@jax.jit
def _relative_pose(pos, quat, ref_pos, ref_quat):
    ref_quat = _unit(ref_quat)
    rot = quat_to_matrix(ref_quat)
    rel_quat = short_way(_unit(quat_multiply(quat_conjugate(ref_quat), _unit(quat))))
    return rot.T @ (pos - ref_pos), rel_quat


def relative_velocity(frame: Frame, ref: Frame) -> tuple[jax.Array, jax.Array]:
    """Linear and angular velocity of ``frame`` relative to ``ref``, in ``ref``'s frame (Tab. 5.19).

    v_rel = R_ref^T (v - v_ref - omega_ref x (p - p_ref)),  w_rel = R_ref^T (omega - omega_ref):
    the time derivatives of ``relative_pose`` (d/dt p_rel = v_rel, d/dt q_rel = 1/2 (0, w_rel)
    (x) q_rel), so a hand at rest on a moving object has zero relative velocity.

    Args:
        frame: the hand (palm or tool) ``Frame``, world.
        ref: the object ``Frame``, world.

    Returns:
        (v_rel [3], w_rel [3]).
    """
    _check_frame("frame", frame)
    _check_frame("ref", ref)
    dtype = _dtype(*frame, *ref)
    return _relative_velocity(_as(frame, dtype), _as(ref, dtype))


def _as(frame: Frame, dtype) -> Frame:
    return Frame(*(jnp.asarray(a, dtype) for a in frame))


@jax.jit
def _relative_velocity(frame: Frame, ref: Frame):
    rot = quat_to_matrix(_unit(ref.quat))
    lin = frame.lin_vel - ref.lin_vel - jnp.cross(ref.ang_vel, frame.pos - ref.pos)
    return rot.T @ lin, rot.T @ (frame.ang_vel - ref.ang_vel)


def _norm(v, axis=-1):
    """|v| with a finite gradient at v = 0."""
    sq = jnp.sum(v * v, axis=axis)
    safe = sq > 0
    return jnp.where(safe, jnp.sqrt(jnp.where(safe, sq, 1.0)), 0.0)


def _signed_distance(shape: ObjectShape, p):
    """Signed distance [P] of points p [P, 3] (object frame) to the shape's surface (< 0 inside)."""
    if shape.kind == "point":
        return _norm(p)
    if shape.kind == "sphere":
        return _norm(p) - shape.size[0]
    if shape.kind == "capsule":
        radius, half = shape.size
        axial = jnp.clip(p[:, 2], -half, half)
        nearest = jnp.stack([jnp.zeros_like(axial), jnp.zeros_like(axial), axial], axis=-1)
        return _norm(p - nearest) - radius
    if shape.kind == "box":
        q = jnp.abs(p) - jnp.asarray(shape.size, p.dtype)[None]
    else:  # cylinder
        radius, half = shape.size
        q = jnp.stack([_norm(p[:, :2]) - radius, jnp.abs(p[:, 2]) - half], axis=-1)
    outside = _norm(jnp.maximum(q, 0.0))
    inside = jnp.minimum(jnp.max(q, axis=-1), 0.0)
    return outside + inside


def point_distances(points, obj_pos, obj_quat, shape: ObjectShape = ObjectShape()) -> jax.Array:
    """Distances of points on the hand to the closest point of the object (Tab. 5.19: 10 points).

    The signed distance to the object's surface: positive outside, negative inside (penetration
    depth), continuous across the surface; for ``kind="point"`` the distance to the origin.

    Args:
        points: [P, 3] points on the hand, world frame.
        obj_pos: [3] object position, world.
        obj_quat: [4] object orientation [w, x, y, z], world.
        shape: static ``ObjectShape`` in the object frame.

    Returns:
        [P] distances (m).
    """
    if not isinstance(shape, ObjectShape):
        raise ValueError(f"shape must be an ObjectShape, got {type(shape).__qualname__}")
    check_shape("points", points, (None, 3))
    check_finite("points", points)
    _check_vec("obj_pos", obj_pos, 3)
    _check_quat("obj_quat", obj_quat)
    dtype = _dtype(points, obj_pos, obj_quat)
    points, obj_pos, obj_quat = (jnp.asarray(a, dtype) for a in (points, obj_pos, obj_quat))
    return _point_distances(points, obj_pos, obj_quat, shape)


@functools.partial(jax.jit, static_argnames="shape")
def _point_distances(points, obj_pos, obj_quat, shape):
    rot = quat_to_matrix(_unit(obj_quat))
    local = (points - obj_pos[None]) @ rot  # rows R^T (p - p_o)
    return _signed_distance(shape, local)


def feature_names(n_points: int) -> tuple[str, ...]:
    """Names of the entries of ``hand_object_features`` (for plots and metrics), in order."""
    if isinstance(n_points, bool) or not isinstance(n_points, int | np.integer) or n_points < 0:
        raise ValueError(f"n_points must be an int >= 0, got {n_points!r}")
    names = [f"dist_{i}" for i in range(n_points)]
    for frame in ("palm", "tool"):
        names += [f"{frame}_pos_{a}" for a in "xyz"] + [f"{frame}_quat_{a}" for a in "wxyz"]
    for frame in ("palm", "tool"):
        names += [f"{frame}_vel_{a}" for a in "xyz"] + [f"{frame}_omega_{a}" for a in "xyz"]
    return tuple(names)


def hand_object_features(
    palm: Frame, tool: Frame, obj: Frame, points, shape: ObjectShape = ObjectShape()
) -> jax.Array:
    """The virtual feature vector of Tab. 5.19 at one instant (vmap over time for a trace).

    Layout (``feature_names``): P point distances; palm (p_rel [3], q_rel [4]); tool (p_rel,
    q_rel), the 14 pose features; palm (v_rel [3], w_rel [3]); tool (v_rel, w_rel), the 12 velocity
    features. All relative to the object frame, so invariant under a rigid transform of the scene.
    Audio (MFCC) features are out of scope for the simulator (module docstring).

    Args:
        palm: palm ``Frame``, world.
        tool: tool ``Frame`` (e.g. the grasp site or a held tool's tip), world.
        obj: object ``Frame``, world.
        points: [P, 3] points on the hand, world (P may be 0).
        shape: static ``ObjectShape`` of the object for the distances.

    Returns:
        [P + 26] features.
    """
    _check_frame("palm", palm)
    _check_frame("tool", tool)
    _check_frame("obj", obj)
    if not isinstance(shape, ObjectShape):
        raise ValueError(f"shape must be an ObjectShape, got {type(shape).__qualname__}")
    check_shape("points", points, (None, 3))
    check_finite("points", points)
    dtype = _dtype(*palm, *tool, *obj, points)
    palm, tool, obj = _as(palm, dtype), _as(tool, dtype), _as(obj, dtype)
    return _features(palm, tool, obj, jnp.asarray(points, dtype), shape)


@functools.partial(jax.jit, static_argnames="shape")
def _features(palm, tool, obj, points, shape):
    parts = [_point_distances(points, obj.pos, obj.quat, shape)]
    for f in (palm, tool):
        parts += list(_relative_pose(f.pos, f.quat, obj.pos, obj.quat))
    for f in (palm, tool):
        parts += list(_relative_velocity(f, obj))
    return jnp.concatenate(parts)


def frame_velocities(pos, quat, dt) -> tuple[jax.Array, jax.Array]:
    """World-frame linear and angular velocities [T, 3] of a sampled pose trajectory.

    Central differences inside, one-sided at the ends (angular velocity through the quaternion
    log, ``jaxasm.dmp`` conventions; signs of consecutive quaternions are made continuous first).
    For when a simulator gives poses only; prefer the simulator's own velocities where it has them.

    Args:
        pos: [T, 3] positions, T >= 3.
        quat: [T, 4] unit quaternions.
        dt: [] sampling interval (s).

    Returns:
        (lin_vel [T, 3], ang_vel [T, 3]).
    """
    check_shape("pos", pos, (None, 3))
    n = np.shape(pos)[0]
    if n < 3:
        raise ValueError(f"pos needs at least 3 samples, got {n}")
    check_shape("quat", quat, (n, 4))
    check_finite("pos", pos)
    check_finite("quat", quat)
    if np.ndim(dt) != 0 or (not isinstance(dt, jax.core.Tracer) and not float(dt) > 0):
        raise ValueError(f"dt must be a positive scalar, got {dt!r}")
    dtype = _dtype(pos, quat)
    return _frame_velocities(jnp.asarray(pos, dtype), jnp.asarray(quat, dtype), dt)


@jax.jit
def _frame_velocities(pos, quat, dt):
    dt = jnp.asarray(dt, pos.dtype)
    return jnp.gradient(pos, dt, axis=0), angular_velocity(continuous_hemisphere(quat), dt)
