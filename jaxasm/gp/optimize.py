"""A vmap-friendly L-BFGS minimiser: optax's L-BFGS direction with a one-evaluation line search.

``optax.lbfgs`` with its zoom line search is the natural choice for the marginal likelihood, but
under ``jax.vmap`` (one problem per output and per restart) every ``lax.cond`` becomes a
``select`` that evaluates both branches: the zoom line search's ``interval_found`` branch pair
and ``optax.value_and_grad_from_state``'s re-evaluation each cost a full objective evaluation, so
an accepted unit step costs three Cholesky factorisations instead of one. On XLA:CPU (jax 0.10.2,
2 cores) the two concurrent batched Cholesky calls from those branches also deadlocked the intra-op
thread pool (both workers inside LAPACK's ``ParallelBatchMap``, each waiting for the other).

:func:`minimize` therefore keeps optax's L-BFGS two-loop recursion (``optax.scale_by_lbfgs``)
for the search direction and replaces the line search by a strong-Wolfe bracketing search
written as a state machine: every iteration of a single ``lax.while_loop`` makes exactly one
``value_and_grad`` call, and nothing around it branches. Under vmap each problem advances
through its own line search and L-BFGS iterations independently; the loop ends when all are done.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

C1 = 1e-4  # sufficient decrease (Armijo) constant
C2 = 0.9  # curvature (strong Wolfe) constant, the usual choice for quasi-Newton methods


class MinimizeInfo(NamedTuple):
    """Diagnostics of :func:`minimize` (one problem; vmap adds leading axes).

    Attributes:
        n_iter: [] accepted L-BFGS iterations.
        n_eval: [] objective evaluations (value and gradient), the initial one included.
        converged: [] True when ``gtol`` or ``ftol`` (not ``max_iter``/``max_eval``) ended it.
        failed: [] True when a line search found no decrease (the last point is kept).
    """

    n_iter: jax.Array
    n_eval: jax.Array
    converged: jax.Array
    failed: jax.Array


class MinimizeState(NamedTuple):
    """Loop state of :func:`minimize` for one problem; x-like fields have the shape of x0 [p]."""

    x: jax.Array  # current accepted point
    value: jax.Array  # [] f(x)
    grad: jax.Array  # gradient at x
    direction: jax.Array  # search direction p (a descent direction)
    slope: jax.Array  # [] grad . p < 0
    lbfgs: optax.ScaleByLBFGSState  # optax.scale_by_lbfgs state (memory of (s, y) pairs)
    step: jax.Array  # [] trial step t
    t_lo: jax.Array  # [] bracket end with the lowest Armijo value so far (0 at first)
    f_lo: jax.Array
    d_lo: jax.Array  # [] directional derivative at t_lo
    t_hi: jax.Array  # [] other bracket end (inf while still expanding)
    f_hi: jax.Array
    best_x: jax.Array  # best Armijo point of the current line search (x while none)
    best_value: jax.Array
    best_grad: jax.Array
    ls_steps: jax.Array  # [] evaluations in the current line search
    n_iter: jax.Array
    n_eval: jax.Array
    converged: jax.Array
    failed: jax.Array


def _steepest(grad):
    """-grad scaled to norm <= 1 (optax's first L-BFGS step)."""
    gnorm = jnp.linalg.norm(grad)
    return -grad * jnp.minimum(1.0, 1.0 / jnp.maximum(gnorm, jnp.finfo(grad.dtype).tiny))


def _direction(lbfgs, lbfgs_state, grad, x):
    """(p, slope, new lbfgs state): -H grad, or scaled steepest descent if that is not downhill."""
    pre, new_state = lbfgs.update(grad, lbfgs_state, x)
    p = -pre
    slope = jnp.vdot(grad, p)
    fallback = _steepest(grad)
    bad = ~(jnp.isfinite(slope) & (slope < 0))
    p = jnp.where(bad, fallback, p)
    return p, jnp.where(bad, jnp.vdot(grad, fallback), slope), new_state


def _interpolate(t_lo, f_lo, d_lo, t_hi, f_hi):
    """Minimiser of the quadratic through (t_lo, f_lo, d_lo) and (t_hi, f_hi), safeguarded
    into the middle 80 % of the bracket (bisection when the quadratic is not convex)."""
    delta = t_hi - t_lo
    denom = f_hi - f_lo - d_lo * delta
    ok = jnp.isfinite(denom) & (denom > 0)
    t_q = t_lo - d_lo * delta * delta / (2.0 * jnp.where(ok, denom, 1.0))
    t_mid = t_lo + 0.5 * delta
    t_q = jnp.where(ok & jnp.isfinite(t_q), t_q, t_mid)
    a, b = t_lo + 0.1 * delta, t_lo + 0.9 * delta
    return jnp.clip(t_q, jnp.minimum(a, b), jnp.maximum(a, b))


class Settings(NamedTuple):
    """Limits and tolerances of :func:`minimize`: Python numbers or (traced) arrays, so one
    compiled loop serves any values (``max_eval=None``: 4 ``max_iter`` + 1)."""

    max_iter: int = 100
    max_eval: int | None = None
    gtol: float = 1e-5
    ftol: float = 1e-9
    max_linesearch_steps: int = 20


DEFAULT_SETTINGS = Settings()


def init(
    fun, x0: jax.Array, *args, settings: Settings = DEFAULT_SETTINGS, memory_size: int = 10
) -> MinimizeState:
    """Loop state at the start x0 [p]: one evaluation of ``fun`` and the first direction.

    ``memory_size`` (static) is the number of L-BFGS pairs kept.
    """
    lbfgs = optax.scale_by_lbfgs(memory_size=memory_size)
    dtype = x0.dtype
    value0, grad0 = jax.value_and_grad(fun)(x0, *args)
    p0, slope0, lbfgs_state = _direction(lbfgs, lbfgs.init(x0), grad0, x0)
    zero = jnp.zeros((), dtype)
    inf = jnp.asarray(jnp.inf, dtype)
    return MinimizeState(
        x=x0, value=value0, grad=grad0, direction=p0, slope=slope0, lbfgs=lbfgs_state,
        step=jnp.ones((), dtype), t_lo=zero, f_lo=value0, d_lo=slope0, t_hi=inf, f_hi=inf,
        best_x=x0, best_value=value0, best_grad=grad0, ls_steps=jnp.zeros((), jnp.int32),
        n_iter=jnp.zeros((), jnp.int32), n_eval=jnp.ones((), jnp.int32),
        converged=jnp.max(jnp.abs(grad0)) <= settings.gtol, failed=~jnp.isfinite(value0),
    )  # fmt: skip


def run(
    fun, state: MinimizeState, *args, settings: Settings = DEFAULT_SETTINGS, memory_size: int = 10
) -> MinimizeState:
    """Iterate from ``state`` until a stopping rule of :func:`minimize` holds.

    ``settings.max_iter`` and ``max_eval`` count from the very start, so a state returned by one
    ``run`` can be continued by another with larger limits (restart screening does this).
    """
    max_iter, gtol, ftol = settings.max_iter, settings.gtol, settings.ftol
    max_eval = 4 * max_iter + 1 if settings.max_eval is None else settings.max_eval
    max_linesearch_steps = settings.max_linesearch_steps
    lbfgs = optax.scale_by_lbfgs(memory_size=memory_size)
    value_and_grad = jax.value_and_grad(fun)
    dtype = state.x.dtype
    zero = jnp.zeros((), dtype)
    inf = jnp.asarray(jnp.inf, dtype)

    def active(s: MinimizeState):
        return ~(s.converged | s.failed) & (s.n_iter < max_iter) & (s.n_eval < max_eval)

    def body(s: MinimizeState) -> MinimizeState:
        t = s.step
        f_t, g_t = value_and_grad(s.x + t * s.direction, *args)
        d_t = jnp.vdot(g_t, s.direction)
        armijo = jnp.isfinite(f_t) & (f_t <= s.value + C1 * t * s.slope)
        better = armijo & (f_t < s.f_lo)
        wolfe = better & (jnp.abs(d_t) <= C2 * jnp.abs(s.slope))
        x_t = s.x + t * s.direction
        best_x = jnp.where(better, x_t, s.best_x)
        best_value = jnp.where(better, f_t, s.best_value)
        best_grad = jnp.where(better, g_t, s.best_grad)
        # Bracket (Nocedal & Wright Alg. 3.5/3.6): a worse point closes the bracket at t; a better
        # one becomes t_lo, and if the slope there is uphill the old t_lo becomes t_hi.
        flip = better & (d_t * (s.t_hi - s.t_lo) >= 0)
        flip = flip | (better & (d_t > 0) & jnp.isinf(s.t_hi))
        t_hi = jnp.where(better, jnp.where(flip, s.t_lo, s.t_hi), t)
        f_hi = jnp.where(better, jnp.where(flip, s.f_lo, s.f_hi), f_t)
        t_lo = jnp.where(better, t, s.t_lo)
        f_lo = jnp.where(better, f_t, s.f_lo)
        d_lo = jnp.where(better, d_t, s.d_lo)
        next_t = jnp.where(jnp.isinf(t_hi), 2.0 * t, _interpolate(t_lo, f_lo, d_lo, t_hi, f_hi))
        width = jnp.abs(t_hi - t_lo)
        tiny = width <= 1e-10 * jnp.maximum(jnp.abs(t_lo), 1.0)
        ls_steps = s.ls_steps + 1
        end = wolfe | (ls_steps >= max_linesearch_steps) | tiny

        # End of a line search: move to the best point found and take a new L-BFGS direction.
        moved = best_value < s.value
        p, slope, lbfgs_new = _direction(lbfgs, s.lbfgs, best_grad, best_x)
        # A pair without positive curvature (Wolfe not reached) would break the positive definite
        # inverse-Hessian estimate: restart the memory from this point instead. (What
        # lbfgs.update(g, lbfgs.init(x), x) returns, written out to keep the traced loop small.)
        curv = jnp.vdot(best_x - s.x, best_grad - s.grad)
        p_reset = _steepest(best_grad)
        slope_reset = jnp.vdot(best_grad, p_reset)
        lbfgs_reset = lbfgs.init(best_x)._replace(
            count=jnp.ones_like(s.lbfgs.count), params=best_x, updates=best_grad
        )
        reset = ~(curv > 0)
        p = jnp.where(reset, p_reset, p)
        slope = jnp.where(reset, slope_reset, slope)
        lbfgs_new = jax.tree.map(lambda a, b: jnp.where(reset, a, b), lbfgs_reset, lbfgs_new)
        rel = (s.value - best_value) / jnp.maximum(
            jnp.maximum(jnp.abs(s.value), jnp.abs(best_value)), 1.0
        )
        converged = (jnp.max(jnp.abs(best_grad)) <= gtol) | (rel <= ftol)

        def pick(new, old):
            return jax.tree.map(lambda a, b: jnp.where(end, a, b), new, old)

        one = jnp.ones((), dtype)
        finished = MinimizeState(
            x=best_x, value=best_value, grad=best_grad, direction=p, slope=slope,
            lbfgs=lbfgs_new, step=one, t_lo=zero, f_lo=best_value, d_lo=slope, t_hi=inf,
            f_hi=inf, best_x=best_x, best_value=best_value, best_grad=best_grad,
            ls_steps=jnp.zeros((), jnp.int32), n_iter=s.n_iter + moved.astype(jnp.int32),
            n_eval=s.n_eval + 1, converged=moved & converged, failed=~moved,
        )  # fmt: skip
        searching = s._replace(
            step=next_t, t_lo=t_lo, f_lo=f_lo, d_lo=d_lo, t_hi=t_hi, f_hi=f_hi,
            best_x=best_x, best_value=best_value, best_grad=best_grad, ls_steps=ls_steps,
            n_eval=s.n_eval + 1,
        )  # fmt: skip
        return pick(finished, searching)

    return jax.lax.while_loop(active, body, state)


def result(state: MinimizeState) -> tuple[jax.Array, jax.Array, MinimizeInfo]:
    """(x, f(x), info) of a loop state: the best point seen (a search cut short by ``max_eval``
    may hold a better point than ``state.x``)."""
    use_best = state.best_value < state.value
    x = jnp.where(use_best, state.best_x, state.x)
    value = jnp.where(use_best, state.best_value, state.value)
    return x, value, MinimizeInfo(state.n_iter, state.n_eval, state.converged, state.failed)


def minimize(
    fun, x0: jax.Array, *args, settings: Settings = DEFAULT_SETTINGS, memory_size: int = 10
) -> tuple[jax.Array, jax.Array, MinimizeInfo]:
    """Minimise a scalar ``fun(x, *args)`` of one flat parameter vector x [p] by L-BFGS.

    Stops when max |grad| <= ``gtol``, or an iteration lowers f by a relative
    (f_old - f_new) / max(|f_old|, |f_new|, 1) <= ``ftol`` (SciPy L-BFGS-B's ``ftol`` test), or
    after ``max_iter`` iterations / ``max_eval`` evaluations (default 4 max_iter + 1), or when a
    line search finds no decrease. Written for one problem; ``vmap`` it for many.

    Args:
        fun: differentiable ``fun(x [p], *args) -> []``; +inf or NaN values are rejected steps.
        x0: [p] start.
        *args: extra arguments of ``fun`` (not differentiated).
        settings: iteration limits, tolerances and line-search length.
        memory_size: L-BFGS pairs kept (static).

    Returns:
        (x [p], f(x) [], info).
    """
    state = init(fun, x0, *args, settings=settings, memory_size=memory_size)
    return result(run(fun, state, *args, settings=settings, memory_size=memory_size))
