"""Virtual features of Sec. 5.5.1 / Tab. 5.19: world-pose invariance, closed forms, derivatives."""

import jax
import numpy as np
import pytest
from jaxasm_testing import RTOL
from scipy.spatial.transform import Rotation

from jaxasm.asm import (
    Frame,
    ObjectShape,
    feature_names,
    frame_velocities,
    hand_object_features,
    point_distances,
    relative_pose,
    relative_velocity,
)

# Absolute tolerances for O(1) quantities compared across two float computations.
ATOL = {np.dtype("float32"): 2e-5, np.dtype("float64"): 1e-11}


def wxyz(rot: Rotation) -> np.ndarray:
    x, y, z, w = rot.as_quat()  # scipy is scalar-last
    return np.array([w, x, y, z])


def random_frame(rng) -> Frame:
    return Frame(
        pos=rng.uniform(-1, 1, 3),
        quat=wxyz(Rotation.random(random_state=rng)),
        lin_vel=rng.normal(size=3),
        ang_vel=rng.normal(size=3),
    )


def transform(frame: Frame, rot: Rotation, shift) -> Frame:
    """The same frame after a rigid transform (R, t) of the whole world."""
    r = rot.as_matrix()
    q = rot * Rotation.from_quat(np.roll(frame.quat, -1))
    return Frame(r @ frame.pos + shift, wxyz(q), r @ frame.lin_vel, r @ frame.ang_vel)


def reference_features(palm, tool, obj, points, radius):
    """Tab. 5.19 features in float64 NumPy/scipy (sphere of ``radius`` as the object)."""
    r_obj = Rotation.from_quat(np.roll(obj.quat, -1))
    out = [np.linalg.norm(points - obj.pos, axis=1) - radius]
    for f in (palm, tool):
        rel = r_obj.inv() * Rotation.from_quat(np.roll(f.quat, -1))
        q = wxyz(rel)
        out += [r_obj.inv().apply(f.pos - obj.pos), q if q[0] >= 0 else -q]
    for f in (palm, tool):
        v = f.lin_vel - obj.lin_vel - np.cross(obj.ang_vel, f.pos - obj.pos)
        out += [r_obj.inv().apply(v), r_obj.inv().apply(f.ang_vel - obj.ang_vel)]
    return np.concatenate(out)


def cast(frame: Frame, dtype) -> Frame:
    return Frame(*(np.asarray(a, dtype) for a in frame))


def test_features_match_reference_and_are_world_invariant(x64):
    rng = np.random.default_rng(0)
    shape = ObjectShape("sphere", (0.05,))
    features = jax.jit(hand_object_features, static_argnames="shape")
    for _ in range(3):
        palm, tool, obj = random_frame(rng), random_frame(rng), random_frame(rng)
        points = rng.uniform(-1, 1, (10, 3))
        expected = reference_features(palm, tool, obj, points, 0.05)
        got = features(*(cast(f, x64) for f in (palm, tool, obj)), points.astype(x64), shape=shape)
        assert got.shape == (36,) and got.dtype == x64
        assert len(feature_names(10)) == 36
        np.testing.assert_allclose(got, expected, rtol=RTOL[x64], atol=ATOL[x64])
        # The same scene after a random rigid transform of the world gives the same features.
        rot, shift = Rotation.random(random_state=rng), rng.uniform(-5, 5, 3)
        moved = [transform(f, rot, shift) for f in (palm, tool, obj)]
        moved_points = rot.apply(points) + shift
        np.testing.assert_allclose(
            reference_features(*moved, moved_points, 0.05), expected, atol=1e-12
        )
        got_moved = features(*(cast(f, x64) for f in moved), moved_points.astype(x64), shape=shape)
        # shift up to 5 m: positions lose ~5x more float32 ulps than the unmoved scene.
        np.testing.assert_allclose(got_moved, got, rtol=RTOL[x64], atol=5 * ATOL[x64])


def test_relative_quaternion_is_unit_with_nonnegative_w(x64):
    rng = np.random.default_rng(1)
    pose = jax.jit(jax.vmap(relative_pose))
    q_a = np.stack([wxyz(Rotation.random(random_state=rng)) for _ in range(64)])
    q_b = np.stack([wxyz(Rotation.random(random_state=rng)) for _ in range(64)])
    # Signs flipped at random: q and -q are one rotation and must give one feature value.
    flip = rng.choice([-1.0, 1.0], (64, 1))
    pos = rng.normal(size=(64, 3))
    _, q_rel = pose(pos.astype(x64), q_a.astype(x64), pos.astype(x64), q_b.astype(x64))
    _, q_flip = pose(
        pos.astype(x64), (flip * q_a).astype(x64), pos.astype(x64), (-flip * q_b).astype(x64)
    )
    np.testing.assert_allclose(np.linalg.norm(q_rel, axis=1), 1.0, atol=ATOL[x64])
    assert np.all(np.asarray(q_rel)[:, 0] >= 0)
    np.testing.assert_allclose(q_flip, q_rel, atol=ATOL[x64])


def test_relative_pose_closed_form():
    # Object at (1, 2, 0) turned 90 deg about z; hand 1 m further along world +y, same heading
    # as the world: in the object frame (x_obj = world y) it is 1 m along +x, rotated -90 deg.
    q_obj = np.array([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])
    p, q = relative_pose(
        np.array([1.0, 3.0, 0.0]), np.array([1.0, 0, 0, 0]), [1.0, 2.0, 0.0], q_obj
    )
    np.testing.assert_allclose(p, [1, 0, 0], atol=1e-6)
    np.testing.assert_allclose(q, [np.cos(np.pi / 4), 0, 0, -np.sin(np.pi / 4)], atol=1e-6)
    # Hand rigidly attached to an object spinning about z at 2 rad/s: zero relative velocity.
    obj = Frame(np.zeros(3), q_obj, np.zeros(3), np.array([0, 0, 2.0]))
    hand = Frame(np.array([0.5, 0, 0]), q_obj, np.array([0, 1.0, 0]), np.array([0, 0, 2.0]))
    v, w = relative_velocity(hand, obj)
    np.testing.assert_allclose(v, 0, atol=1e-6)
    np.testing.assert_allclose(w, 0, atol=1e-6)


# Object-frame test points and their closed-form signed distances, per shape.
CLOSED_FORM = {
    ObjectShape(): [([0.3, 0.4, 0.0], 0.5)],
    ObjectShape("sphere", (0.1,)): [([0.0, 0.0, 0.5], 0.4), ([0.0, 0.05, 0.0], -0.05)],
    ObjectShape("box", (0.1, 0.2, 0.3)): [
        ([0.5, 0.0, 0.0], 0.4),
        ([0.4, 0.6, 0.0], 0.5),  # to the edge, 3-4-5
        ([0.05, 0.0, 0.0], -0.05),  # inside: minus the depth to the nearest face
    ],
    ObjectShape("cylinder", (0.1, 0.2)): [
        ([0.0, 0.4, 0.0], 0.3),  # radial
        ([0.0, 0.0, -0.5], 0.3),  # axial
        ([0.4, 0.0, 0.6], 0.5),  # to the rim, 3-4-5
        ([0.0, 0.02, 0.0], -0.08),  # inside, nearest the mantle
    ],
    ObjectShape("capsule", (0.1, 0.2)): [
        ([0.0, 0.0, 0.5], 0.2),  # past the cap
        ([0.3, 0.0, 0.1], 0.2),  # beside the segment
    ],
}


def test_point_distances_closed_form():
    # The object is rotated 90 deg about x (its z axis = world -y) and shifted; the object-frame
    # test points are mapped into the world first.
    rot = Rotation.from_rotvec([np.pi / 2, 0, 0])
    shift = np.array([0.2, -0.1, 0.7])
    for shape, cases in CLOSED_FORM.items():
        local = np.array([p for p, _ in cases])
        d = point_distances(rot.apply(local) + shift, shift, wxyz(rot), shape)
        np.testing.assert_allclose(d, [e for _, e in cases], atol=1e-6, err_msg=shape.kind)


def analytic_trajectory(t):
    """Object and hand moving and rotating in the world; poses and exact velocities (float64)."""
    w_obj, w_hand = np.array([0.3, -0.5, 0.8]), np.array([-0.7, 0.2, 0.4])
    q0_obj = Rotation.from_rotvec([0.4, 0.1, -0.2])
    q0_hand = Rotation.from_rotvec([-1.0, 0.5, 0.3])
    obj = Frame(
        np.array([np.sin(t), 0.5 * t, np.cos(2 * t)]),
        wxyz(Rotation.from_rotvec(w_obj * t) * q0_obj),  # world-frame omega: left product
        np.array([np.cos(t), 0.5, -2 * np.sin(2 * t)]),
        w_obj,
    )
    hand = Frame(
        np.array([t**2, 1 - t, 0.3 * np.sin(3 * t)]),
        wxyz(Rotation.from_rotvec(w_hand * t) * q0_hand),
        np.array([2 * t, -1.0, 0.9 * np.cos(3 * t)]),
        w_hand,
    )
    return hand, obj


def test_relative_velocity_is_derivative_of_relative_pose():
    with jax.enable_x64(True):
        pose = jax.jit(relative_pose)
        h = 1e-5
        for t in (0.2, 1.3):
            hand, obj = analytic_trajectory(t)
            v, w = relative_velocity(hand, obj)
            (p1, q1), (p0, q0) = (
                pose(f.pos, f.quat, o.pos, o.quat)
                for f, o in (analytic_trajectory(t + h), analytic_trajectory(t - h))
            )
            np.testing.assert_allclose(v, (np.asarray(p1) - p0) / (2 * h), atol=1e-7)
            # q_rel_dot = 1/2 (0, w_rel) (x) q_rel  =>  w_rel = 2 vec(q1 conj(q0)) / (2 h).
            rel = Rotation.from_quat(np.roll(q1, -1)) * Rotation.from_quat(np.roll(q0, -1)).inv()
            np.testing.assert_allclose(w, rel.as_rotvec() / (2 * h), atol=1e-7)


def test_frame_velocities_of_sampled_poses():
    dt = 1e-3
    frames = [analytic_trajectory(t)[0] for t in np.arange(50) * dt]
    pos = np.stack([f.pos for f in frames])
    quat = np.stack([f.quat * (-1) ** k for k, f in enumerate(frames)])  # signs must not matter
    lin, ang = frame_velocities(pos, quat, dt)
    exact_lin = np.stack([f.lin_vel for f in frames])
    np.testing.assert_allclose(lin[1:-1], exact_lin[1:-1], atol=1e-4)  # O(dt^2) inside
    np.testing.assert_allclose(ang[1:-1], np.broadcast_to(frames[0].ang_vel, (48, 3)), atol=1e-3)


def test_bad_input():
    f = Frame(np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="quat"):
        relative_pose(np.zeros(3), np.array([2.0, 0, 0, 0]), np.zeros(3), f.quat)
    with pytest.raises(ValueError, match="pos"):
        relative_pose(np.zeros(2), f.quat, np.zeros(3), f.quat)
    with pytest.raises(ValueError, match="points"):
        hand_object_features(f, f, f, np.zeros((4, 2)))
    with pytest.raises(ValueError, match="obj.lin_vel"):
        hand_object_features(f, f, f._replace(lin_vel=np.zeros(4)), np.zeros((4, 3)))
    with pytest.raises(ValueError, match="size"):
        ObjectShape("box", (0.1, 0.2))
    with pytest.raises(ValueError, match="kind"):
        ObjectShape("cone", (0.1,))
    with pytest.raises(ValueError, match="NaN"):
        point_distances(np.full((1, 3), np.nan), np.zeros(3), f.quat)
    with pytest.raises(ValueError, match="at least 3"):
        frame_velocities(np.zeros((2, 3)), np.tile(f.quat, (2, 1)), 0.01)
