"""Gradients through MJX against PI² (issue 25): a via-point reach, the pool stroke, the box flip.

Both learners start from the same policy with the same seeds: PI² (Table 4.1, K noisy rollouts
and the noiseless one per update) and the first-order learner of ``tasks.gradients`` (forward-mode
gradient of the total cost through DMP, controller and MJX, Adam behind global-norm clipping).
Each learning curve is the noiseless cost of the policy against the simulated rollouts used so
far and against wall time (compilation excluded, reported apart). Gradient checks compare the
forward-mode directional derivative with central differences (``gradients.directional_check``)
along random directions at several steps h, in multiples of the direction (so h = 1 is a step of
one exploration std).

* Smooth task (``via_reach``, the pour scene's arm reaching 15 cm past a via point, Cartesian DMP
  tracked by the operational-space controller of Eq. 5.6-5.7): learning curves, and
  ``grad_fd_rel_error`` (median over directions of |AD - FD| / |FD| at h = 1e-4, unit
  directions).
* Contact task (``pool``, Eq. 4.5, the quick preset): learning curves from a stroke that reaches
  the scan line (the demonstrated stroke made faster: 0.4 s and 18 cm follow-through, a modelling
  choice: from the thesis's demonstration, Fig. 4.10, the ball stops short, Eq. 4.5 is capped and
  its gradient is exactly zero, so a gradient learner cannot start; 12 cm still stopped short), and
  the checks at that stroke along directions drawn at PI²'s exploration std:
  ``grad_sign_agreement`` (AD and FD of the same sign, FD at h = 1e-2, i.e. 1 % of an
  exploration step), ``grad_fd_exact_fraction`` (|AD - FD| <= 1e-3 |AD| at h = 1e-6: AD is the
  derivative of the simulated cost), ``grad_rel_spread`` (std / |mean| of AD along one direction
  over starts perturbed by 2 % of the exploration std: the gradient's variance). Measured
  (quick, CPU): AD exact at h = 1e-6 in 4 of 4 directions, FD off by 0.4-130x |AD| at h >= 1e-4,
  of AD's sign in 2 of 4 at 1e-2; Adam 189 -> 160 in 4 rollouts, PI² 189 -> 4500 -> 380 in 36.
* Full mode adds the box flip (Eq. 4.6-4.7, randomised environments, 2000 physics steps with the
  box in contact): the same checks over ``flip_seeds`` environments (``flip_*`` keys). Measured on
  the 2-core CPU (4 environments, float64): AD equals FD at h = 1e-6 in 2 of 4 directions; FD
  is 300-3000x AD at h = 1e-4, 0.1-100x AD with its sign in 3 (2) of 4 directions at h = 1e-2
  (1e-1): contact events dominate the cost at every scale PI² explores.

Quick mode (CPU) runs the reach and the pool: 750 s cold on the 2-core VM (300 s of it compiling
six MJX programs in float64); full mode (meant for a GPU) adds the box flip.
Everything runs in float64 (``jax_enable_x64``) so that the differences are not float32 noise.
Metrics: ``cost_pi2``, ``cost_grad``, ``rollouts_pi2``, ``rollouts_grad``, ``wall_pi2``,
``wall_grad`` (the reach; ``pool_*`` the same for the pool; one gradient update simulates
``n_envs`` rollouts, and forward mode carries one tangent per parameter through each, 33 for the
reach and 55 for the pool: that many rollouts' arithmetic, which the wall-time curve shows),
``grad_norm_pool`` (per update; 0 where the stroke misses the line), ``compile_s``,
``grad_fd_rel_error``, ``grad_sign_agreement``, ``grad_fd_exact_fraction``, ``grad_rel_spread``.
"""

from __future__ import annotations

import dataclasses
import functools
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
from jaxasm.sim.tasks import box_flip, gradients, pool, via_reach  # noqa: E402

FAST = {"xla_backend_optimization_level": 0}
START_NOISE = 0.02  # perturbed starts of the spread, fraction of the exploration std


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
    n_envs: int = 1  # neither the reach's nor the pool's scene is randomised
    noise_std: float = 0.15
    n_directions: int = 8  # checks per task
    fd_step: float = 1e-4
    pool_steps: int = 275  # quick preset: 2.2 s at 8 ms
    pool_follow_through: float = 0.18
    pool_updates: int = 12
    pool_learning_rate: float = 0.003
    check_steps: tuple = (1e-1, 1e-2, 1e-4, 1e-6)  # h of the contact checks
    flip_seeds: int = 8  # full mode only (0: no box flip)
    fast_compile: bool = True


QUICK = Settings(reach_steps=100, reach_duration=0.4, pi2_updates=8, grad_updates=8,
                 n_directions=4, pool_updates=4, flip_seeds=0)  # fmt: skip


def demonstration(task):
    """The task's demonstrated policy in float64 (a float32 one would lose the FD steps)."""
    return jax.tree.map(
        lambda x: jnp.asarray(x, jnp.float64), task.demonstration(task.model).params
    )


def learn(lrn, params, n_updates, key, rollouts_per_update, fast):
    """Noiseless cost per update (the policy before it, then the final one), rollouts, wall s,
    gradient norms (first-order learner), compile s and the final learner state."""
    state = lrn.init(params)
    t = time.perf_counter()
    update = lrn.update.lower(state, key).compile(FAST if fast else None)
    compile_s = time.perf_counter() - t
    cost, wall, norm = [], [], []
    t0 = time.perf_counter()
    for _ in range(n_updates + 1):
        key, sub = jax.random.split(key)
        new, info = update(state, sub)
        cost.append(float(info.noiseless_cost))
        norm.append(float(getattr(info, "grad_norm", np.nan)))
        jax.block_until_ready(new)
        wall.append(time.perf_counter() - t0)
        state = new
    rollouts = np.arange(n_updates + 1) * rollouts_per_update
    return dict(cost=np.array(cost), rollouts=rollouts, wall=np.array(wall),
                grad_norm=np.array(norm), compile_s=compile_s, state=state)  # fmt: skip


def compare(name, task, state, params, config, opt, st, key, updates):
    """PI² (``config``) and the first-order learner (``opt``) from ``params``: two ``learn``s."""
    log(f"{name}: PI2 {updates} x {config.n_rollouts} rollouts, {task.config.n_steps} steps")
    pi2_lrn = pi2.learner(config, tasks.pi2_rollouts(task, state=state), noiseless=True)
    a = learn(pi2_lrn, params, updates, key, config.n_rollouts + 1, st.fast_compile)
    log(f"{name} PI2 cost {a['cost'][0]:.4g} -> {a['cost'][-1]:.4g} "
        f"(compile {a['compile_s']:.0f} s)")  # fmt: skip
    grad_lrn = gradients.learner(task, opt, n_envs=st.n_envs, state=state)
    b = learn(grad_lrn, params, updates, key, st.n_envs, st.fast_compile)
    log(f"{name} gradient cost {b['cost'][0]:.4g} -> {b['cost'][-1]:.4g} "
        f"(compile {b['compile_s']:.0f} s)")  # fmt: skip
    return a, b


def checks(task, states, params, std, key, n, steps, fast, batched=False, spread=True):
    """``gradients.direction_study`` compiled once (its compile seconds timed):
    (ad, fd, ad_fixed, compile s)."""
    fn = functools.partial(gradients.direction_study, task, task.model, n=n, steps=tuple(steps),
                           batched=batched, spread=spread, start_noise=START_NOISE)  # fmt: skip
    std = jnp.asarray(std)
    t = time.perf_counter()
    compiled = jax.jit(fn).lower(states, params, std, key).compile(FAST if fast else None)
    comp = time.perf_counter() - t
    ad, fd, ad_fixed = (np.asarray(x) for x in compiled(states, params, std, key))
    return ad, fd, ad_fixed, comp


def reach(args, st: Settings, key) -> dict:
    task = tasks.load("via_reach", n_steps=st.reach_steps, n_basis=st.n_basis,
                      duration=st.reach_duration, t_via=st.reach_duration / 2)  # fmt: skip
    state = via_reach.home_state(task.mj_model, task.model)
    params = demonstration(task)
    cfg = task.config
    config = pi2.PI2Config(cfg.dmp_config, cfg.n_steps, cfg.dt, n_rollouts=st.n_rollouts,
                           noise_std=(st.noise_std,) * 3, noise_decay=0.9)  # fmt: skip
    schedule = optax.exponential_decay(st.learning_rate, 1, st.lr_decay)
    opt = optax.chain(optax.clip_by_global_norm(100.0), optax.adam(schedule))
    a, b = compare("via_reach", task, state, params, config, opt, st, key, st.pi2_updates)
    policies = {"initial": params, "PI2": a["state"].params, "gradient (Adam)": b["state"].params}
    render_policies(args, task, state, policies, "reach", "the via-point reach before learning, "
                    "after PI2 and after the first-order learner (same start)")  # fmt: skip
    k_dir = jax.random.fold_in(key, 1)
    ad, fd, _, comp = checks(task, state, params, 1.0, k_dir, st.n_directions, (st.fd_step,),
                             st.fast_compile, spread=False)  # fmt: skip
    rel = np.abs(ad - fd[:, 0]) / np.maximum(np.abs(fd[:, 0]), 1e-12)
    log(f"reach AD vs FD along {st.n_directions} directions: median rel error {np.median(rel):.2e}")
    return dict(
        cost_pi2=a["cost"], cost_grad=b["cost"], rollouts_pi2=a["rollouts"],
        rollouts_grad=b["rollouts"], wall_pi2=a["wall"], wall_grad=b["wall"],
        compile_s={"pi2": a["compile_s"], "grad": b["compile_s"], "fd_check": comp},
        grad_fd_rel_error=float(np.median(rel)), grad_fd_rel_error_max=float(np.max(rel)),
        reach_ad=ad, reach_fd=fd[:, 0],
    )  # fmt: skip


def stroke(args, st: Settings, key) -> dict:
    cfg = dataclasses.replace(pool.quick_config(), n_steps=st.pool_steps, stroke_duration=0.4,
                              follow_through=st.pool_follow_through)  # fmt: skip
    task = tasks.load("pool", cfg)
    state = jax.jit(task.reset)(task.model, jax.random.key(0))
    params = demonstration(task)
    schedule = optax.exponential_decay(st.pool_learning_rate, 1, st.lr_decay)
    opt = optax.chain(optax.clip_by_global_norm(100.0), optax.adam(schedule))
    config = pool.pi2_config(cfg, st.n_rollouts)
    a, b = compare("pool", task, state, params, config, opt, st, key, st.pool_updates)
    render_policies(args, task, state, {"PI2": a["state"].params, "gradient (Adam)":
                    b["state"].params}, "stroke", "the pool stroke after PI2 and after the "
                    "first-order learner (same start)")  # fmt: skip
    std = jnp.asarray(pool.THESIS_NOISE_STD)
    ad, fd, ad_fixed, _ = checks(task, state, params, std, jax.random.fold_in(key, 2),
                                 st.n_directions, st.check_steps, st.fast_compile)  # fmt: skip
    out = gradients.study_summary(ad, fd, ad_fixed, st.check_steps)
    log(f"pool: sign agreement {out['sign_agreement']}, exact {out['exact_fraction']}, "
        f"spread {out['rel_spread']}")  # fmt: skip
    return dict(
        pool_cost_pi2=a["cost"], pool_cost_grad=b["cost"], pool_rollouts_pi2=a["rollouts"],
        pool_rollouts_grad=b["rollouts"], pool_wall_pi2=a["wall"], pool_wall_grad=b["wall"],
        grad_norm_pool=b["grad_norm"],
        pool_compile_s={"pi2": a["compile_s"], "grad": b["compile_s"]},
        grad_sign_agreement=out["sign_agreement"], grad_fd_exact_fraction=out["exact_fraction"],
        grad_rel_spread=out["rel_spread"], grad_zero_fraction=out["zero_fraction"], pool=out,
    )  # fmt: skip


def flip(st: Settings, key) -> dict:
    task = tasks.load("box_flip")
    params = demonstration(task)
    # Box pose noise per environment, nominal friction and mass (one model for all).
    _, _, states = tasks.batch_environments(task, task.model, jax.random.fold_in(key, 3),
                                            st.flip_seeds, randomize=False)  # fmt: skip
    std = jnp.asarray(box_flip.exploration_std())
    ad, fd, ad_fixed, comp = checks(task, states, params, std, key, st.flip_seeds,
                                    st.check_steps, st.fast_compile, batched=True)  # fmt: skip
    out = gradients.study_summary(ad, fd, ad_fixed, st.check_steps)
    log(f"box flip: sign agreement {out['sign_agreement']}, exact {out['exact_fraction']}")
    return dict(flip_sign_agreement=out["sign_agreement"], flip=out, flip_compile_s=comp,
                flip_fd_exact_fraction=out["exact_fraction"],
                flip_rel_spread=out["rel_spread"])  # fmt: skip


def main(argv=None):
    args = parse_args("gradient_vs_pi2", __doc__.splitlines()[0], argv)
    jax.config.update("jax_enable_x64", True)  # the finite differences need float64
    st = QUICK if args.quick else Settings()
    key = jax.random.key(args.seed)
    t0 = time.perf_counter()
    m = reach(args, st, key)
    m.update(stroke(args, st, jax.random.fold_in(key, 1)))
    if st.flip_seeds:
        m.update(flip(st, jax.random.fold_in(key, 2)))
    m.update(total_s=time.perf_counter() - t0, settings=dataclasses.asdict(st),
             backend=jax.default_backend())  # fmt: skip

    plt = pyplot()
    fig, ax = plt.subplots(2, 3, figsize=(15, 8))
    for row, (pre, title) in enumerate((("", "via_reach"), ("pool_", "pool"))):
        for name, label in (("pi2", "PI2"), ("grad", "gradient (Adam)")):
            c = m[f"{pre}cost_{name}"]
            ax[row, 0].semilogy(m[f"{pre}rollouts_{name}"], c, "o-", label=label)
            ax[row, 1].semilogy(m[f"{pre}wall_{name}"], c, "o-", label=label)
        ax[row, 0].set(xlabel="simulated rollouts", ylabel="noiseless cost", title=title)
        ax[row, 1].set(xlabel="wall time after compilation [s]", ylabel="noiseless cost")
        ax[row, 0].legend()
    for row, name in enumerate(("pool", "flip")):
        if name not in m:
            ax[row, 2].set_axis_off()
            continue
        out = m[name]
        err = np.abs(out["fd"] - out["ad"][:, None]) / np.maximum(
            np.abs(out["ad"][:, None]), 1e-300
        )
        ax[row, 2].loglog(out["steps"], err.T, "o-")
        ax[row, 2].set(xlabel="FD step h [exploration std]", ylabel="|FD - AD| / |AD|",
                       title=f"{name}: central differences against forward mode")  # fmt: skip
    fig.tight_layout()
    save_figure(fig, args.dir, "gradient_vs_pi2.png")
    write_metrics(args.dir, m)
    return m


if __name__ == "__main__":
    main()
