"""PI² as pure ``init`` / ``sample`` / ``update`` functions (Table 4.1).

Notation: K rollouts, T time steps, D DMP dimensions, B basis functions. The noise eps_k [D, B] is
constant over a rollout. The projection M_t = R^-1 g_t g_t^T / (g_t^T R^-1 g_t) of Step 0 is rank
one, so it is never formed: with a_{k,t,d} = g_t^T eps_{k,d} and c_t = g_t^T R^-1 g_t,

    M_t eps = R^-1 g_t a / c_t,
    (theta + M_t eps)^T R (theta + M_t eps) = theta^T R theta + r (2 (g_t^T theta) a + a^2) / c_t

(r = R for a scalar R, 1 for a diagonal one), and the only K x T x D x B work is one matrix
product (a = G eps, or P^T eps without control cost). No tensor of size K x T x (D B)^2 is built.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxasm._validate import check_shape
from jaxasm.dmp.basis import basis_activations, forcing_basis, phase_at
from jaxasm.dmp.config import DMPParams
from jaxasm.dmp.rollout import check_params
from jaxasm.pi2.config import PI2Config, PI2Info, PI2State
from jaxasm.pi2.sharding import batch_sharding


def init(config: PI2Config, params: DMPParams) -> PI2State:
    """Start PI² from an initial policy (e.g. the DMP fitted to a demonstration, Sec. 4.1)."""
    check_params(config.dmp, params)
    return PI2State(
        params=params,
        noise_std=jnp.asarray(config.noise_std, params.weights.dtype),
        n_updates=jnp.zeros((), jnp.int32),
    )


def basis_vectors(config: PI2Config, tau) -> jax.Array:
    """g_t of Eq. (4.1) at the T time steps of a rollout: [T, B]."""
    t = jnp.arange(config.n_steps, dtype=jnp.result_type(tau, float)) * config.dt
    return forcing_basis(config.dmp, phase_at(config.dmp, t, tau))


def _control_weights(config: PI2Config, dtype):
    """(R^-1 diagonal [B], r factor [] , theta^T R theta weights [B]) for scalar or diagonal R."""
    r = np.asarray(config.control_cost, float)
    if r.ndim == 0:
        return (
            jnp.ones(config.dmp.n_basis, dtype),
            jnp.asarray(r, dtype),
            jnp.full(config.dmp.n_basis, r, dtype),
        )
    return jnp.asarray(1.0 / r, dtype), jnp.ones((), dtype), jnp.asarray(r, dtype)


@functools.partial(jax.jit, static_argnames=("config", "transform", "mesh"))
def _sample(config, state, key, transform, mesh):
    shape = (config.n_rollouts, *state.params.weights.shape)
    noise = jax.random.normal(key, shape, state.params.weights.dtype)
    eps = noise * state.noise_std[None, :, None]
    if transform is not None:
        eps = transform(eps)
    k = config.n_rollouts

    def tile(x):
        return None if x is None else jnp.broadcast_to(x, (k, *jnp.shape(x)))

    def split(x):
        # Pinning the rollout axis here is enough: the caller's vmapped rollouts and the
        # reductions over k in update inherit the layout from these arrays.
        if x is None or mesh is None:
            return x
        return jax.lax.with_sharding_constraint(x, batch_sharding(mesh, x.ndim))

    p = state.params
    eps = split(eps)
    noisy = DMPParams(
        split(p.weights[None] + eps),
        split(tile(p.start)),
        split(tile(p.goal)),
        p.tau,
        split(tile(p.amplitude)),
    )
    return noisy, eps


def sample(config: PI2Config, state: PI2State, key: jax.Array, *, transform=None, mesh=None):
    """Step 1: K stochastic parameter vectors theta + eps_k, eps_k ~ N(0, diag(noise_std^2)).

    Args:
        config: PI² settings.
        state: current state.
        key: PRNG key (threaded by the caller; vmap over keys for independent runs).
        transform: optional static function eps [K, D, B] -> [K, D, B] applied to the noise,
            e.g. a change of frame so exploration happens in task coordinates (Sec. 4.3.1). The
            returned ``eps`` is the transformed noise, the one to pass to ``update``.
        mesh: optional ``jax.sharding.Mesh`` from ``rollout_mesh``: the K rollouts are split
            over its devices (also when ``sample`` is called inside a larger jitted program, e.g.
            sample -> MJX rollouts -> update, which then runs partitioned). ``None``: no
            constraint (one device, or whatever layout the inputs carry). K must be divisible by
            the number of devices.

    Returns:
        (noisy_params, eps): ``DMPParams`` batched over K (weights [K, D, B], start and goal
        [K, D], tau shared, so ``jaxasm.dmp.rollout_batch`` takes it directly) and eps [K, D, B].
    """
    if mesh is not None and config.n_rollouts % mesh.devices.size:
        raise ValueError(
            f"n_rollouts ({config.n_rollouts}) must be divisible by the {mesh.devices.size} "
            "devices of mesh"
        )
    return _sample(config, state, key, transform, mesh)


def _reverse_cumsum(x: jax.Array) -> jax.Array:
    """sum_{i >= t} x[i] along axis 0 of [T, K]."""
    if jax.default_backend() == "cpu":  # a sequential scan is ~3x faster than XLA's CPU cumsum
        return jax.lax.scan(
            lambda acc, row: (acc + row, acc + row), jnp.zeros_like(x[0]), x, reverse=True
        )[1]
    return jax.lax.associative_scan(jnp.add, x, axis=0, reverse=True)


def _update_impl(config, state, eps, costs, valid):
    theta = state.params.weights  # [D, B]
    dtype = theta.dtype
    k, d, b = eps.shape
    g = basis_vectors(config, jnp.asarray(state.params.tau, dtype))  # [T, B]
    rinv, rfac, rdiag = _control_weights(config, dtype)
    c = (g * g * rinv[None]).sum(-1)  # [T]  g_t^T R^-1 g_t
    with_control = bool(np.any(np.asarray(config.control_cost) != 0))

    # A rollout enters the update only if its noise, its costs and its cost-to-go are all
    # finite; everything of an excluded rollout is zeroed before it can meet a probability of 0
    # (0 * NaN is NaN). Its noise first, so that the control cost below stays finite.
    ok = valid & jnp.all(jnp.isfinite(eps.reshape(k, -1)), axis=1)
    eps = jnp.where(ok[:, None, None], eps, 0.0)

    # Step 2.1: cost-to-go, immediate plus control cost from t to the end (Eq. 4.3-4.4). Arrays
    # are time-major [T, K]: the products below are then plain matrix products.
    step_cost = costs.T
    if with_control:
        # (theta + M_t eps)^T R (theta + M_t eps) = theta^T R theta + r_fac sum_d (2 g_t^T theta_d
        # a + a^2) / c_t with a = g_t^T eps_k,d; the sum is the quadratic form g_t^T Q_k g_t,
        # Q_k = sym(sum_d eps_k,d (eps_k,d + 2 theta_d)^T) [B, B], so one [T, B(B+1)/2] x
        # [B(B+1)/2, K] product over the packed upper triangles replaces the [T, K, D] array a,
        # whose element-wise passes took most of the update (12.3 -> 8.8 ms jitted at K = 1000,
        # 12 x 25, 500 steps, on a 2-core CPU: benchmarks/pi2_update.py).
        upper = np.triu_indices(b)
        # A fused multiply-reduce over d: 1.5 ms against 2.0 ms for the einsum's batched dots.
        q = (eps[:, :, :, None] * (eps + 2 * theta[None])[:, :, None, :]).sum(1)
        q = (q + jnp.swapaxes(q, 1, 2))[:, upper[0], upper[1]]  # [K, B(B+1)/2], doubled
        half = jnp.asarray(np.where(upper[0] == upper[1], 0.5, 1.0), dtype)  # undo, off-diag x2
        gg = g[:, upper[0]] * g[:, upper[1]] * half[None]  # [T, B(B+1)/2]
        quad = (theta * theta * rdiag[None]).sum()
        control = quad + rfac * (gg @ q.T) / c[:, None]
        step_cost = step_cost + 0.5 * control
    ok = ok & jnp.all(jnp.isfinite(step_cost), axis=0)  # diverged rollouts are excluded
    step_cost = jnp.where(ok[None], step_cost, 0.0)
    to_go = _reverse_cumsum(step_cost)  # [T, K]
    # Finite costs whose sum overflows (3e37 at one step of float32) are excluded the same way.
    ok = ok & jnp.all(jnp.isfinite(to_go), axis=0)
    to_go = jnp.where(ok[None], to_go, 0.0)

    # Step 2.2: per-time-step probabilities, sensitivity set by the spread of S over rollouts.
    # (S - min S) / (max S - min S) is formed from halves: each difference of two finite values
    # of at most finfo.max in magnitude would otherwise overflow.
    big = jnp.finfo(dtype).max
    lo = jnp.min(jnp.where(ok[None], to_go, big), axis=1) / 2
    hi = jnp.max(jnp.where(ok[None], to_go, -big), axis=1) / 2
    spread = hi - lo
    spread = jnp.where(spread > 0, spread, 1.0)  # identical costs: uniform probabilities
    expo = jnp.exp(-config.sensitivity * (to_go / 2 - lo[:, None]) / spread[:, None])
    expo = jnp.where(ok[None], expo, 0.0)
    norm = expo.sum(1)
    prob = expo / jnp.where(norm > 0, norm, 1.0)[:, None]  # [T, K]; all zero if none is valid

    # Step 3: delta theta_t = sum_k P M_t eps_k = R^-1 g_t (sum_k P g_t^T eps_k) / c_t, and
    # sum_k P g_t^T eps_k = g_t^T (P^T eps).
    pe = (prob @ eps.reshape(k, d * b)).reshape(-1, d, b)  # [T, D, B]
    pa = jnp.einsum("tb,tdb->td", g, pe)
    # Step 4: average over time, weighted by steps to go and kernel activation (same t range).
    steps_left = jnp.arange(config.n_steps, 0, -1, dtype=dtype)  # T - t for t = 0..T-1
    phase = phase_at(
        config.dmp, jnp.arange(config.n_steps, dtype=dtype) * config.dt, state.params.tau
    )
    w = steps_left[:, None] * basis_activations(config.dmp, phase)  # [T, B]
    coef = w * g * rinv[None] / c[:, None]  # [T, B]
    # A kernel that is never active during the rollout (a horizon shorter than tau, whose phase
    # never reaches the kernel's centre; its activation underflows to 0) is not informed by the
    # rollouts: its weight stays (0 / 0 would be NaN).
    w_sum = w.sum(0)
    active = w_sum > 0
    delta = jnp.where(active[None], (pa.T @ coef) / jnp.where(active, w_sum, 1.0)[None], 0.0)

    # Step 5 (and the exploration schedule). With no valid rollout delta is 0; a step that is
    # not finite all the same (finite noise so large that the average overflows) is refused:
    # the parameters stay as they were and no rollout counts as having entered the update.
    new_theta = theta + delta
    usable = jnp.all(jnp.isfinite(new_theta))
    new_theta = jnp.where(usable, new_theta, theta)
    ok = ok & usable
    prob = jnp.where(usable, prob, 0.0)
    std = state.noise_std * config.noise_decay
    if config.noise_floor is not None:
        std = jnp.maximum(std, jnp.asarray(config.noise_floor, dtype))
    new = PI2State(state.params._replace(weights=new_theta), std, state.n_updates + 1)
    info = PI2Info(ok.sum(), prob.T, jnp.where(ok[:, None], to_go.T, jnp.inf))
    return new, info


_update = jax.jit(_update_impl, static_argnames=("config",))


# Without the diagnostics: XLA then drops the [K, T] probabilities and cost-to-go it would write.
@functools.partial(jax.jit, static_argnames=("config",))
def _update_state(config, state, eps, costs, valid):
    return _update_impl(config, state, eps, costs, valid)[0]


def _checked(config: PI2Config, eps, costs, valid):
    d, b = config.dmp.n_dims, config.dmp.n_basis
    check_shape("eps", eps, (None, d, b))
    k = np.shape(eps)[0]
    check_shape("costs", costs, (k, config.n_steps))
    if valid is None:
        valid = np.ones(k, bool)
    check_shape("valid", valid, (k,))
    return jnp.asarray(eps), jnp.asarray(costs), jnp.asarray(valid, bool)


def update_with_info(config: PI2Config, state: PI2State, eps, costs, valid=None):
    """``update`` that also returns ``PI2Info`` diagnostics (probabilities, cost-to-go, n_valid)."""
    return _update(config, state, *_checked(config, eps, costs, valid))


def update(config: PI2Config, state: PI2State, eps, costs, valid=None) -> PI2State:
    """Steps 2-5 of Table 4.1: new policy from K rollouts' noise and costs.

    Args:
        config: PI² settings.
        state: the state ``sample`` was called with.
        eps: [K, D, B] the noise of each rollout (constant over the rollout).
        costs: [K, T] immediate state costs phi_t, the terminal cost phi_T added at the last
            step; the control cost 1/2 (theta + M_t eps)^T R (theta + M_t eps) is added here.
        valid: optional [K] bool, False for rollouts to exclude (e.g. a simulation's
            ``diverged`` flag). Rollouts with any NaN/inf cost or noise, or whose cost-to-go
            overflows (finite costs such as 3e37 summing to inf), are excluded as well, so the
            update equals the update computed without them.

    Returns:
        The updated ``PI2State``. Its weights are always finite: with no valid rollout (or a
        step that would not be finite) they are the previous weights unchanged and
        ``PI2Info.n_valid`` is 0; the exploration schedule (noise decay, ``n_updates``)
        advances either way.
    """
    return _update_state(config, state, *_checked(config, eps, costs, valid))
