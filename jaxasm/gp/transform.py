"""Rigid transforms, pose errors and the fixed-transform calibration of Sec. 6.2.1 and 6.3.1.

Conventions. A pose or rigid transform is ``RigidTransform(quat, translation)``: a Hamilton unit
quaternion ``[w, x, y, z]`` (the convention of ``jaxasm.dmp``) and a translation in metres; it
maps a point p to R(q) p + t, and ``compose(a, b)`` is a o b (apply b first), like the product of
homogeneous matrices H_a H_b. Fields may carry leading batch axes, e.g. quat [n, 4] and
translation [n, 3] for n marker poses.

The pose error between a predicted pose and an observed one is the 6-vector
``[p_obs - p_pred, rotvec(q_pred -> q_obs)]`` (metres, radians; the rotation vector is in the
world frame and taken the short way). Its last three components are the small-angle rotations
about x, y and z, the roll, pitch and yaw corrections the GPs of Sec. 6.2.2 and 6.3.2 learn;
:func:`apply_correction` adds such a 6-vector back onto a pose.

Fixed transforms (the systematic error, Sec. 6.2.1 and 6.3.1) are found by Levenberg-Marquardt on
the residuals [translation error, ``rotation_weight`` x rotation error] of all poses, with
the Jacobian from ``jax.jacfwd`` of a local parametrisation H o exp(delta), delta in R^6:

* :func:`fit_fixed_transform`: obs_i ~ H o pred_i (``side="left"``, e.g. the mounting of an arm
  in the base frame, Sec. 6.3.1) or obs_i ~ pred_i o H (``side="right"``, e.g. a camera or marker
  mounted on the last link). Started from a closed-form estimate (Kabsch on the positions for
  the left side, averaged local offsets for the right side).
* :func:`fit_two_transforms`: fk_i o X o sensed_i ~ Y o target_i with two unknown transforms,
  solved alternately (X with Y fixed, then Y with X fixed), the procedure of Sec. 6.2.1 with
  X = H_LC^UT (left camera in the upper-tilt link), Y = H_T^B (target in the base frame),
  sensed_i the marker pose seen in the camera and target_i the marker pose known in the target.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxasm._validate import check_finite, check_int, is_concrete
from jaxasm.dmp import matrix_to_quat, quat_multiply, rotation_vector
from jaxasm.dmp.quaternion import check_unit_quaternions, quat_conjugate, quat_exp, short_way

SIDES = ("left", "right")


class RigidTransform(NamedTuple):
    """A rigid transform / pose p -> R(quat) p + translation.

    Attributes:
        quat: [..., 4] unit quaternion [w, x, y, z].
        translation: [..., 3] translation in metres.
    """

    quat: jax.Array
    translation: jax.Array


class LMInfo(NamedTuple):
    """Diagnostics of a Levenberg-Marquardt fit.

    Attributes:
        rms_translation: [] root mean square position error after the fit (metres).
        rms_rotation: [] root mean square rotation error after the fit (radians).
        cost: [] final sum of squared weighted residuals.
    """

    rms_translation: jax.Array
    rms_rotation: jax.Array
    cost: jax.Array


def identity(dtype=None) -> RigidTransform:
    """The identity transform (quat [4], translation [3])."""
    dtype = jnp.result_type(float) if dtype is None else dtype
    return RigidTransform(jnp.asarray([1.0, 0.0, 0.0, 0.0], dtype), jnp.zeros(3, dtype))


def quat_rotate(q: jax.Array, v: jax.Array) -> jax.Array:
    """R(q) v for quaternions q [..., 4] and vectors v [..., 3] (leading axes must match)."""
    w, u = q[..., :1], q[..., 1:]
    uv = jnp.cross(u, v)
    return v + 2.0 * (w * uv + jnp.cross(u, uv))


def compose(a: RigidTransform, b: RigidTransform) -> RigidTransform:
    """a o b: first b, then a (H_a H_b). Leading axes must match (broadcast them first)."""
    quat = quat_multiply(a.quat, b.quat)
    return RigidTransform(quat, quat_rotate(a.quat, b.translation) + a.translation)


def inverse(a: RigidTransform) -> RigidTransform:
    """a^-1, with a o a^-1 = identity."""
    conj = quat_conjugate(a.quat)
    return RigidTransform(conj, -quat_rotate(conj, a.translation))


def transform_points(h: RigidTransform, points: jax.Array) -> jax.Array:
    """R p + t for points [..., 3] (leading axes as h's, or h unbatched)."""
    quat = jnp.broadcast_to(h.quat, (*points.shape[:-1], 4))
    trans = jnp.broadcast_to(h.translation, points.shape)
    return quat_rotate(quat, points) + trans


def exp_delta(delta: jax.Array) -> RigidTransform:
    """The transform of a local increment delta [6] = (rotation vector [3], translation [3])."""
    return RigidTransform(quat_exp(0.5 * delta[:3]), delta[3:])


def broadcast(h: RigidTransform, n: int) -> RigidTransform:
    """An unbatched transform repeated n times (quat [n, 4], translation [n, 3])."""
    return RigidTransform(jnp.broadcast_to(h.quat, (n, 4)), jnp.broadcast_to(h.translation, (n, 3)))


def pose_error(pred: RigidTransform, obs: RigidTransform) -> jax.Array:
    """[..., 6] error [p_obs - p_pred, rotvec(q_pred -> q_obs)] of observed against predicted.

    The rotation part is the world-frame rotation vector taking q_pred to q_obs the short way;
    for small errors its components are the roll, pitch and yaw corrections about x, y, z.
    """
    return jnp.concatenate(
        [obs.translation - pred.translation, rotation_vector(pred.quat, obs.quat)], axis=-1
    )


def apply_correction(pred: RigidTransform, delta: jax.Array) -> RigidTransform:
    """The pose with error ``delta`` [..., 6] added: apply_correction(p, pose_error(p, o)) == o.

    Translation: p + delta[:3]; rotation: exp(delta[3:]) applied in the world frame.
    """
    quat = quat_multiply(quat_exp(0.5 * delta[..., 3:]), pred.quat)
    return RigidTransform(short_way(quat), pred.translation + delta[..., :3])


# -- Levenberg-Marquardt ----------------------------------------------------------------------


def _weighted(err: jax.Array, rotation_weight) -> jax.Array:
    scale = jnp.concatenate([jnp.ones(3, err.dtype), jnp.full(3, rotation_weight, err.dtype)])
    return err * scale[None, :]


def _levenberg_marquardt(residual, params, n_iter: int):
    """Minimise |residual(params, delta)|^2 over local increments; params is a tuple of
    transforms, delta [6 len(params)] and residual(params, 0) the current residuals [r].

    Returns (params, cost).
    """
    k = len(params)
    zero = jnp.zeros(6 * k, params[0].quat.dtype)

    def retract(ps, delta):
        return tuple(compose(p, exp_delta(delta[6 * i : 6 * i + 6])) for i, p in enumerate(ps))

    def cost_of(ps):
        r = residual(ps, zero)
        return jnp.sum(r * r)

    def body(_, carry):
        ps, cost, lam = carry

        def with_aux(d):
            r = residual(ps, d)
            return r, r

        jac, r = jax.jacfwd(with_aux, has_aux=True)(zero)  # [r, 6k] and the residuals [r]
        jtj = jac.T @ jac
        jtr = jac.T @ r
        damp = lam * (jnp.diagonal(jtj) + 1e-12)
        step = -jnp.linalg.solve(jtj + jnp.diag(damp), jtr)
        trial = retract(ps, step)
        trial = tuple(RigidTransform(short_way(t.quat), t.translation) for t in trial)
        new_cost = cost_of(trial)
        ok = jnp.isfinite(new_cost) & (new_cost < cost)
        ps = jax.tree.map(lambda a, b: jnp.where(ok, a, b), trial, ps)
        cost = jnp.where(ok, new_cost, cost)
        lam = jnp.clip(jnp.where(ok, lam / 10.0, lam * 10.0), 1e-12, 1e12)
        return ps, cost, lam

    init = (params, cost_of(params), jnp.asarray(1e-3, zero.dtype))
    params, cost, _ = jax.lax.fori_loop(0, n_iter, body, init)
    return params, cost


def _info(err: jax.Array, cost, weights: jax.Array | None = None) -> LMInfo:
    """RMS errors over the poses (weighted by ``weights`` [n] when given)."""
    w = jnp.ones(err.shape[0], err.dtype) if weights is None else weights
    total = jnp.sum(w)
    return LMInfo(
        rms_translation=jnp.sqrt(jnp.sum(w * jnp.sum(err[:, :3] ** 2, axis=-1)) / total),
        rms_rotation=jnp.sqrt(jnp.sum(w * jnp.sum(err[:, 3:] ** 2, axis=-1)) / total),
        cost=cost,
    )


def _wmean(a: jax.Array, w: jax.Array) -> jax.Array:
    """Weighted mean over the first axis of a [n, k] with weights w [n]."""
    return jnp.sum(a * w[:, None], axis=0) / jnp.sum(w)


def _kabsch(src: jax.Array, dst: jax.Array, w: jax.Array) -> RigidTransform:
    """Weighted least-squares R, t with dst ~ R src + t (points [n, 3], weights [n])."""
    mu_s, mu_d = _wmean(src, w), _wmean(dst, w)
    cov = ((dst - mu_d[None, :]) * w[:, None]).T @ (src - mu_s[None, :])
    u, _, vt = jnp.linalg.svd(cov)
    sign = jnp.sign(jnp.linalg.det(u @ vt))
    sign = jnp.where(sign == 0, 1.0, sign)
    rot = u @ jnp.diag(jnp.stack([1.0, 1.0, sign]).astype(src.dtype)) @ vt
    quat = matrix_to_quat(rot)
    return RigidTransform(quat, mu_d - quat_rotate(quat, mu_s))


def _average_quat(quats: jax.Array, w: jax.Array) -> jax.Array:
    """Weighted chordal mean of unit quaternions [n, 4] (signs aligned with the heaviest)."""
    ref = quats[jnp.argmax(w)]
    signs = jnp.where(jnp.sum(quats * ref[None, :], axis=-1, keepdims=True) < 0, -1.0, 1.0)
    mean = jnp.sum(quats * signs * w[:, None], axis=0)
    return short_way(mean / jnp.linalg.norm(mean))


def _initial_guess(pred: RigidTransform, obs: RigidTransform, w: jax.Array, side: str):
    """Closed-form start: weighted Kabsch on the positions (left side; with fewer than three
    poses the mean relative orientation instead), or the mean of pred_i^-1 o obs_i (right)."""
    n = pred.translation.shape[0]
    if side == "left":
        if n >= 3:
            return _kabsch(pred.translation, obs.translation, w)
        quat = _average_quat(quat_multiply(obs.quat, quat_conjugate(pred.quat)), w)
        rotated = quat_rotate(jnp.broadcast_to(quat, (n, 4)), pred.translation)
        return RigidTransform(quat, _wmean(obs.translation - rotated, w))
    local = compose(inverse(pred), obs)  # obs_i = pred_i o H  =>  H = pred_i^-1 o obs_i
    return RigidTransform(_average_quat(local.quat, w), _wmean(local.translation, w))


_initial_guess_jit = jax.jit(_initial_guess, static_argnames=("side",))


@functools.partial(jax.jit, static_argnames=("side", "n_iter"))
def _fit_fixed(pred, obs, h0, weights, side, rotation_weight, n_iter):
    n = pred.translation.shape[0]
    sqrt_w = jnp.sqrt(weights)[:, None]

    def predicted(h):
        hb = broadcast(h, n)
        return compose(hb, pred) if side == "left" else compose(pred, hb)

    def residual(ps, delta):
        (h,) = ps
        h = compose(h, exp_delta(delta[:6]))
        err = _weighted(pose_error(predicted(h), obs), rotation_weight)
        return (err * sqrt_w).reshape(-1)

    (h,), cost = _levenberg_marquardt(residual, (h0,), n_iter)
    return h, _info(pose_error(predicted(h), obs), cost, weights)


def _check_poses(name: str, pose: RigidTransform, n: int | None = None) -> int:
    quat, trans = pose
    if np.ndim(quat) != 2 or np.shape(quat)[1] != 4:
        raise ValueError(f"{name}.quat must have shape [n, 4], got {list(np.shape(quat))}")
    m = int(np.shape(quat)[0])
    if n is not None and m != n:
        raise ValueError(f"{name} must hold {n} poses to match, got {m}")
    if np.shape(trans) != (m, 3):
        raise ValueError(
            f"{name}.translation must have shape [{m}, 3], got {list(np.shape(trans))}"
        )
    check_unit_quaternions(f"{name}.quat", quat)
    check_finite(f"{name}.translation", trans)
    return m


def _check_transform(name: str, h: RigidTransform | None) -> None:
    if h is None:
        return
    if np.shape(h.quat) != (4,) or np.shape(h.translation) != (3,):
        raise ValueError(f"{name} must be a RigidTransform with quat [4] and translation [3]")
    check_unit_quaternions(f"{name}.quat", h.quat)
    check_finite(f"{name}.translation", h.translation)


def _as_transform(h: RigidTransform) -> RigidTransform:
    dtype = jnp.result_type(float)
    return RigidTransform(jnp.asarray(h.quat, dtype), jnp.asarray(h.translation, dtype))


def _check_weights(weights, n: int, dtype) -> jax.Array:
    if weights is None:
        return jnp.ones(n, dtype)
    if np.shape(weights) != (n,):
        raise ValueError(f"weights must have shape [{n}], got {list(np.shape(weights))}")
    if is_concrete(weights):
        w = np.asarray(weights, np.float64)
        if not (np.all(np.isfinite(w)) and np.all(w >= 0) and np.sum(w) > 0):
            raise ValueError("weights must be finite and >= 0, with a positive sum")
    return jnp.asarray(weights, dtype)


def _check_weight(rotation_weight) -> None:
    value = float(rotation_weight)
    if not (np.isfinite(value) and value >= 0):
        raise ValueError(f"rotation_weight must be a finite number >= 0, got {rotation_weight!r}")


def fit_fixed_transform(
    pred: RigidTransform,
    obs: RigidTransform,
    *,
    side: str = "left",
    rotation_weight: float = 0.1,
    n_iter: int = 50,
    init: RigidTransform | None = None,
    weights=None,
) -> tuple[RigidTransform, LMInfo]:
    """The fixed transform H minimising the pose error between forward model and observation.

    Minimises sum_i w_i (|p_obs,i - p_i(H)|^2 + rotation_weight^2 |rotvec(q_i(H) -> q_obs,i)|^2)
    with
    (p_i(H), q_i(H)) = H o pred_i (``side="left"``) or pred_i o H (``side="right"``), by
    Levenberg-Marquardt (Sec. 6.2.1, 6.3.1).

    Args:
        pred: n poses from the forward model (quat [n, 4], translation [n, 3]).
        obs: the n observed poses (e.g. the marker seen by the camera, in the same frame).
        side: "left" (obs ~ H o pred) or "right" (obs ~ pred o H).
        rotation_weight: metres per radian weighting the rotation residual (0: positions only;
            then n >= 3 non-collinear positions are needed for the left side).
        n_iter: Levenberg-Marquardt iterations.
        init: starting transform; default a closed-form estimate.
        weights: [n] non-negative pose weights w_i (default 1); 0 drops a pose, so a varying
            number of observations can be padded to one shape (one compilation).

    Returns:
        (H with quat [4] and translation [3], info with the remaining (weighted) RMS errors).
    """
    if side not in SIDES:
        raise ValueError(f"side must be one of {SIDES}, got {side!r}")
    n = _check_poses("pred", pred)
    _check_poses("obs", obs, n)
    _check_transform("init", init)
    _check_weight(rotation_weight)
    check_int("n_iter", n_iter)
    pred, obs = _as_transform(pred), _as_transform(obs)
    w = _check_weights(weights, n, pred.translation.dtype)
    # the start is computed apart, so one compiled fit serves given and closed-form starts
    h0 = _initial_guess_jit(pred, obs, w, side) if init is None else _as_transform(init)
    return _fit_fixed(pred, obs, h0, w, side, rotation_weight, n_iter)


@functools.partial(jax.jit, static_argnames=("n_rounds", "n_iter"))
def _fit_two(fk, sensed, target, init_x, init_y, rotation_weight, n_rounds, n_iter):
    n = fk.translation.shape[0]

    def sides(x, y):
        lhs = compose(compose(fk, broadcast(x, n)), sensed)
        return lhs, compose(broadcast(y, n), target)

    def residual(x, y):
        lhs, rhs = sides(x, y)
        return _weighted(pose_error(lhs, rhs), rotation_weight).reshape(-1)

    def round_(_, carry):
        x, y = carry
        (x,), _ = _levenberg_marquardt(
            lambda ps, d: residual(compose(ps[0], exp_delta(d)), y), (x,), n_iter
        )
        (y,), _ = _levenberg_marquardt(
            lambda ps, d: residual(x, compose(ps[0], exp_delta(d))), (y,), n_iter
        )
        return x, y

    x, y = jax.lax.fori_loop(0, n_rounds, round_, (init_x, init_y))
    lhs, rhs = sides(x, y)
    err = pose_error(lhs, rhs)
    cost = jnp.sum(_weighted(err, rotation_weight) ** 2)
    return x, y, _info(err, cost)


def fit_two_transforms(
    fk: RigidTransform,
    sensed: RigidTransform,
    target: RigidTransform,
    *,
    rotation_weight: float = 0.1,
    n_rounds: int = 20,
    n_iter: int = 10,
    init_x: RigidTransform | None = None,
    init_y: RigidTransform | None = None,
) -> tuple[RigidTransform, RigidTransform, LMInfo]:
    """X and Y with fk_i o X o sensed_i ~ Y o target_i, by alternating least squares (Sec. 6.2.1).

    Each round fits X with Y fixed, then Y with X fixed (``n_iter`` Levenberg-Marquardt steps
    each), minimising the same weighted pose error as :func:`fit_fixed_transform` between the
    two sides. For the head: fk_i = H_UT^B(theta_i), X = H_LC^UT, sensed_i = marker pose in the
    left camera, Y = H_T^B, target_i = marker pose in the target frame; with
    ``rotation_weight=0`` only the marker positions count (p_B = H_UT^B H_LC^UT p_LC = H_T^B p_T).

    Args:
        fk: n forward-model poses (quat [n, 4], translation [n, 3]).
        sensed: n poses measured in the frame X maps from (e.g. marker in the camera).
        target: n poses known in the frame Y maps from (e.g. marker in the target).
        rotation_weight: metres per radian for the rotation residual.
        n_rounds: alternations.
        n_iter: Levenberg-Marquardt iterations per half round.
        init_x, init_y: starting transforms (default identity).

    Returns:
        (X, Y, info) with the remaining RMS errors between the two sides.
    """
    n = _check_poses("fk", fk)
    _check_poses("sensed", sensed, n)
    _check_poses("target", target, n)
    _check_transform("init_x", init_x)
    _check_transform("init_y", init_y)
    _check_weight(rotation_weight)
    check_int("n_rounds", n_rounds)
    check_int("n_iter", n_iter)
    fk, sensed, target = _as_transform(fk), _as_transform(sensed), _as_transform(target)
    init_x = identity() if init_x is None else _as_transform(init_x)
    init_y = identity() if init_y is None else _as_transform(init_y)
    return _fit_two(fk, sensed, target, init_x, init_y, rotation_weight, n_rounds, n_iter)
