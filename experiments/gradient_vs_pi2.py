"""Gradients through MJX against PI² (issue 25): a smooth via-point reach and the pool stroke.

Smooth task (``via_reach``, the pour scene's arm reaching 15 cm past a via point, Cartesian DMP
tracked by the operational-space controller of Eq. 5.6-5.7): PI² (Table 4.1, K noisy rollouts and
the noiseless one per update) and the first-order learner of ``tasks.gradients`` (forward-mode
gradient of the total cost through DMP, controller and MJX, Adam behind global-norm clipping)
start from the same demonstration; both learning curves are the noiseless cost of the policy
against the simulated rollouts used so far and against wall time (compilation excluded, reported
apart). The gradient is checked against central differences along random directions
(``grad_fd_rel_error``: median over directions of |AD - FD| / |FD|).

Contact task (``pool``, Eq. 4.5): along random directions at the PI² exploration scale, the
forward-mode directional derivative of the stroke's cost against central differences at several
perturbed starting policies (seeds): ``grad_sign_agreement`` (fraction with the same sign),
``grad_rel_spread`` (std / |mean| of the directional derivative along one fixed direction over
the perturbed starts: the gradient's variance) and the fraction of exactly-zero gradients
(Eq. 4.5 is constant while the ball misses the scan line). The stroke is the quick preset with
a faster demonstrated stroke (0.4 s, 12 cm follow-through) so that the ball moves.

Quick mode took 10 min on the loaded 2-core CPU VM (about 4 of them compiling five MJX
programs; a forward-mode update of the reach carries 33 tangents); full mode is meant for a GPU.
Everything runs in float64 (``jax_enable_x64``) so that the differences are not float32 noise.
Metrics: ``cost_pi2``, ``cost_grad`` (learning curves), ``rollouts_pi2``, ``rollouts_grad``
(simulated rollouts per curve point; one gradient update simulates ``n_envs`` rollouts, and
forward mode carries one tangent per parameter through each, 33 for the reach: about 33
rollouts' arithmetic, which the wall-time curve shows), ``wall_pi2``, ``wall_grad``, ``compile_s``,
``grad_fd_rel_error``, ``grad_sign_agreement``, ``grad_rel_spread``, ``grad_zero_fraction``.
"""

from __future__ import annotations

import dataclasses
import time

from jaxasm.sim.xla_flags import enable_mjx_cpu_flags

enable_mjx_cpu_flags()  # before JAX creates its CPU backend (this experiment runs MJX)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402

from experiments._common import log, parse_args, pyplot, save_figure, write_metrics  # noqa: E402
from experiments._render import render_policies  # noqa: E402
from jaxasm import pi2  # noqa: E402
from jaxasm.sim import tasks  # noqa: E402
from jaxasm.sim.tasks import gradients, pool, via_reach  # noqa: E402

FAST = {"xla_backend_optimization_level": 0}


@dataclasses.dataclass(frozen=True)
class Settings:
    reach_steps: int = 150  # 0.6 s at 4 ms
    reach_duration: float = 0.6  # s, the demonstrated reach (via point at half of it)
    n_basis: int = 10
    n_rollouts: int = 8  # PI² K
    pi2_updates: int = 20
    grad_updates: int = 20
    learning_rate: float = 0.01  # Adam's initial step, decayed by lr_decay per update
    lr_decay: float = 0.8  # without it Adam at 0.01 overshot after update 4 (0.26 -> 3.6)
    n_envs: int = 1  # the reach's scene is not randomised: one environment per gradient
    noise_std: float = 0.15
    n_directions: int = 8  # FD checks on the reach
    fd_step: float = 1e-4
    pool_seeds: int = 8
    pool_steps: int = 275  # quick preset: 2.2 s at 8 ms
    pool_fd_step: float = 1e-3
    pool_start_noise: float = 0.02  # perturbed starts, fraction of the exploration std
    fast_compile: bool = True


QUICK = Settings(
    reach_steps=100, reach_duration=0.4, pi2_updates=8, grad_updates=8, n_directions=4, pool_seeds=4
)


def compile_(fn, *args, fast=True):
    t = time.perf_counter()
    out = jax.jit(fn).lower(*args).compile(FAST if fast else None)
    return out, time.perf_counter() - t


def random_direction(key, params, std):
    """A DMPParams direction on weights and goal, N(0, std^2) per entry (start, tau held)."""
    k_w, k_g = jax.random.split(key)
    zero = jax.tree.map(jnp.zeros_like, params)
    return zero._replace(
        weights=std * jax.random.normal(k_w, params.weights.shape, params.weights.dtype),
        goal=std * jax.random.normal(k_g, params.goal.shape, params.goal.dtype),
    )


def direction_checks(fn, bases, directions, h, fast):
    """(AD [S, ...], FD [S, ...], compile s): jvp and central differences of ``fn(params)``
    (an array) along ``directions`` at ``bases`` (leading [S] axes)."""

    def jvp(p, v):
        return jax.jvp(fn, (p,), (v,))[1]

    jvp_c, t1 = compile_(jax.vmap(jvp), bases, directions, fast=fast)
    plus = jax.tree.map(lambda p, v: p + h * v, bases, directions)
    minus = jax.tree.map(lambda p, v: p - h * v, bases, directions)
    both = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), plus, minus)
    j_c, t2 = compile_(jax.vmap(fn), both, fast=fast)
    ad = np.asarray(jvp_c(bases, directions))
    values = np.asarray(j_c(both))
    s = ad.shape[0]
    return ad, (values[:s] - values[s:]) / (2 * h), t1 + t2


def learn(lrn, params, n_updates, key, rollouts_per_update, fast):
    """Noiseless cost per update (the policy before it, then the final one), rollouts, wall s,
    compile s and the final learner state."""
    state = lrn.init(params)
    t = time.perf_counter()
    update = lrn.update.lower(state, key).compile(FAST if fast else None)
    compile_s = time.perf_counter() - t
    cost, rollouts, wall = [], [], []
    t0 = time.perf_counter()
    for i in range(n_updates + 1):
        key, sub = jax.random.split(key)
        new, info = update(state, sub)
        cost.append(float(info.noiseless_cost))
        jax.block_until_ready(new)
        rollouts.append(i * rollouts_per_update)
        wall.append(time.perf_counter() - t0)
        state = new
    return np.array(cost), np.array(rollouts), np.array(wall), compile_s, state


def smooth(args, st: Settings) -> dict:
    task = tasks.load(
        "via_reach",
        n_steps=st.reach_steps,
        n_basis=st.n_basis,
        duration=st.reach_duration,
        t_via=st.reach_duration / 2,
    )
    state = via_reach.home_state(task.mj_model, task.model)
    params = task.demonstration(task.model).params
    key = jax.random.key(args.seed)
    cfg = task.config
    config = pi2.PI2Config(
        cfg.dmp_config,
        cfg.n_steps,
        cfg.dt,
        n_rollouts=st.n_rollouts,
        noise_std=(st.noise_std,) * 3,
        noise_decay=0.9,
    )
    log(f"via_reach: PI2 {st.pi2_updates} x {st.n_rollouts} rollouts, {cfg.n_steps} steps")
    pi2_lrn = pi2.learner(config, tasks.pi2_rollouts(task, state=state), noiseless=True)
    c_pi2, r_pi2, w_pi2, comp_pi2, s_pi2 = learn(
        pi2_lrn, params, st.pi2_updates, key, st.n_rollouts + 1, st.fast_compile
    )
    log(f"PI2 cost {c_pi2[0]:.3g} -> {c_pi2[-1]:.3g} (compile {comp_pi2:.0f} s)")
    schedule = optax.exponential_decay(st.learning_rate, 1, st.lr_decay)
    opt = optax.chain(optax.clip_by_global_norm(100.0), optax.adam(schedule))
    grad_lrn = gradients.learner(task, opt, n_envs=st.n_envs, state=state)
    c_g, r_g, w_g, comp_g, s_g = learn(
        grad_lrn, params, st.grad_updates, key, st.n_envs, st.fast_compile
    )
    log(f"gradient cost {c_g[0]:.3g} -> {c_g[-1]:.3g} (compile {comp_g:.0f} s)")
    policies = {"initial": params, "PI2": s_pi2.params, "gradient (Adam)": s_g.params}
    render_policies(args, task, state, policies, "reach", "the via-point reach before learning, "
                    "after PI2 and after the first-order learner (same start)")  # fmt: skip

    keys = jax.random.split(jax.random.fold_in(key, 1), st.n_directions)
    dirs = jax.vmap(lambda k: random_direction(k, params, 1.0))(keys)
    bases = jax.tree.map(lambda x: jnp.broadcast_to(x, (st.n_directions, *jnp.shape(x))), params)

    def j(p):
        return gradients.total_cost(task, task.model, state, p)[0]

    ad, fd, comp_fd = direction_checks(j, bases, dirs, st.fd_step, st.fast_compile)
    rel = np.abs(ad - fd) / np.maximum(np.abs(fd), 1e-12)
    log(f"reach AD vs FD along {st.n_directions} directions: median rel error {np.median(rel):.2e}")
    return dict(
        cost_pi2=c_pi2,
        cost_grad=c_g,
        rollouts_pi2=r_pi2,
        rollouts_grad=r_g,
        wall_pi2=w_pi2,
        wall_grad=w_g,
        compile_s={"pi2": comp_pi2, "grad": comp_g, "fd_check": comp_fd},
        grad_fd_rel_error=float(np.median(rel)),
        grad_fd_rel_error_max=float(np.max(rel)),
        reach_ad=ad,
        reach_fd=fd,
    )


def contact(args, st: Settings) -> dict:
    cfg = dataclasses.replace(
        pool.quick_config(), n_steps=st.pool_steps, stroke_duration=0.4, follow_through=0.12
    )
    task = tasks.load("pool", cfg)
    state = jax.jit(task.reset)(task.model, jax.random.key(0))
    params = task.demonstration(task.model).params
    std = float(np.mean(pool.THESIS_NOISE_STD))
    s = st.pool_seeds
    key = jax.random.fold_in(jax.random.key(args.seed), 2)
    k_base, k_dir = jax.random.split(key)
    starts = jax.vmap(lambda k: random_direction(k, params, st.pool_start_noise * std))(
        jax.random.split(k_base, s)
    )
    bases = jax.tree.map(lambda p, d: p + d, params, starts)
    dirs = jax.vmap(lambda k: random_direction(k, params, std))(jax.random.split(k_dir, s))
    fixed = jax.tree.map(lambda d: jnp.broadcast_to(d[0], d.shape), dirs)
    # One program for both: the random directions, then the first direction at every start.
    all_bases = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), bases, bases)
    all_dirs = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), dirs, fixed)
    log(f"pool: forward-mode vs central differences at {s} perturbed strokes")

    def j_and_travel(p):
        """Eq. (4.5) and, continuous through the impact, the ball's final x on the table (m)."""
        trace = task.rollout(task.model, state, p)
        costs, _ = task.cost(task.model, trace)
        return jnp.stack([jnp.sum(costs), trace.world.ball[-1, 0]])

    ad, fd, comp = direction_checks(
        j_and_travel, all_bases, all_dirs, st.pool_fd_step, st.fast_compile
    )
    demo = jax.jit(lambda p: task.outcome(task.model, task.rollout(task.model, state, p)))(params)
    out = {}
    for i, name in enumerate(("cost", "travel")):
        ad_r, fd_r, ad_fixed = ad[:s, i], fd[:s, i], ad[s:, i]
        nonzero = (ad_r != 0) | (fd_r != 0)
        agree = np.sign(ad_r) == np.sign(fd_r)
        mean = abs(np.mean(ad_fixed))
        out[name] = dict(
            sign_agreement=float(agree[nonzero].mean()) if nonzero.any() else None,
            zero_fraction=float(1 - nonzero.mean()),
            rel_spread=float(np.std(ad_fixed) / mean) if mean > 0 else None,
            rel_error=np.abs(ad_r - fd_r) / np.maximum(np.abs(fd_r), 1e-12),
            ad=ad_r,
            fd=fd_r,
            ad_fixed_direction=ad_fixed,
        )
        log(
            f"pool {name}: sign agreement {out[name]['sign_agreement']}, zero gradients "
            f"{out[name]['zero_fraction']:.2f}, spread along one direction "
            f"{out[name]['rel_spread']}"
        )
    return dict(
        grad_sign_agreement=out["cost"]["sign_agreement"],
        grad_zero_fraction=out["cost"]["zero_fraction"],
        grad_rel_spread=out["cost"]["rel_spread"],
        travel_sign_agreement=out["travel"]["sign_agreement"],
        travel_rel_spread=out["travel"]["rel_spread"],
        pool=out,
        pool_demo={
            "reached": bool(demo.reached),
            "launch_speed": float(demo.launch_speed),
            "closest": float(demo.closest),
            "phi_T": float(demo.phi_T),
        },
        pool_compile_s=comp,
    )


def main(argv=None):
    args = parse_args("gradient_vs_pi2", __doc__.splitlines()[0], argv)
    jax.config.update("jax_enable_x64", True)  # the finite differences need float64
    st = QUICK if args.quick else Settings()
    t0 = time.perf_counter()
    metrics = smooth(args, st)
    metrics.update(contact(args, st))
    metrics["total_s"] = time.perf_counter() - t0
    metrics["settings"] = dataclasses.asdict(st)
    metrics["backend"] = jax.default_backend()

    plt = pyplot()
    fig, ax = plt.subplots(1, 3, figsize=(15, 4))
    for c, r, w, name in (
        (metrics["cost_pi2"], metrics["rollouts_pi2"], metrics["wall_pi2"], "PI2"),
        (metrics["cost_grad"], metrics["rollouts_grad"], metrics["wall_grad"], "gradient (Adam)"),
    ):
        ax[0].semilogy(r, c, "o-", label=name)
        ax[1].semilogy(w, c, "o-", label=name)
    ax[0].set(xlabel="simulated rollouts", ylabel="noiseless cost", title="via_reach")
    ax[1].set(xlabel="wall time after compilation [s]", ylabel="noiseless cost", title="via_reach")
    ax[0].legend()
    ad, fd = metrics["pool"]["travel"]["ad"], metrics["pool"]["travel"]["fd"]
    ax[2].plot(fd, ad, "ko")
    lim = max(np.max(np.abs(fd)), np.max(np.abs(ad)), 1e-12)
    ax[2].plot([-lim, lim], [-lim, lim], "k:")
    ax[2].set(
        xlabel="central difference", ylabel="forward mode", title="pool: d(ball travel) along v"
    )
    save_figure(fig, args.dir, "gradient_vs_pi2.png")
    write_metrics(args.dir, metrics)
    return metrics


if __name__ == "__main__":
    main()
