"""PI² learns to flip a box upright with chopsticks (thesis Sec. 4.3.6, Eq. 4.6-4.7, Fig. 4.18).

Task ``"box_flip"`` (``jaxasm.sim.tasks.box_flip``): two task-frame grippers each pinch a free
chopstick at 10 N; a 12-D DMP over the two tip poses (position + roll/pitch/yaw, see the task's
docstring) drives the pose servos. The demonstration is a hand-designed flip: both tips push into
the box's near face 3 cm above the table and follow the arc of that point about the far bottom edge
(the servo target a few millimetres into the face and up along it, so friction helps lift), then
withdraw. It succeeds in some of the randomised trials (the thesis's replayed demonstration: 3 %):
with a low friction draw the box slides instead of tipping, and the sweep stops just short of the
balance point (67 degrees), so in many trials the box rises to about 1.1 rad and falls back when the
tips withdraw. PI² learns to carry it over more often (in the quick run chopstick 2 ends the sweep
pressing about 2.5 mm deeper into the face; the sweep angle is unchanged).

Costs: corrected Eq. (4.6) (f = 1 unless upright; gamma_max only charged past upright) and
Eq. (4.7) with band-passed gripper accelerations, thesis weights; exploration std of Sec. 4.3.6.
Success: final roll within 0.1 rad of upright and no overshoot beyond 0.3 rad. Trials are
noiseless (no exploration) but randomised: box pose (+-2 mm, +-0.02 rad), box friction
(x0.7-1.3) and mass (x0.8-1.2) drawn from a key per trial; initial and learned policies see the
same environments.

Learning is ``box_flip.learn`` (the one PI² learner, ``pi2.learner``, with the learning curve of
Fig. 4.18). Quick mode (CPU, ``box_flip.QUICK``): MuJoCo's C rollouts, K = 16, 12 updates,
200 + 200 evaluation trials; measured (seed 0): success 0.28 -> 0.57 (0.575 before the PI² Step-4
guard changed the update's float rounding). Full mode (GPU,
``box_flip.FULL``): jitted MJX rollouts, K = 2048, 20 updates, 1024 + 1024 trials.

Metrics: ``success_rate_initial``, ``success_rate_learned`` (successes / ``n_trials``; a trial
whose simulation diverged counts as a failure, ``valid_fraction_*`` says how many did),
``n_trials``, ``n_updates`` (the contract), plus the learning curve, costs and settings.
"""

from __future__ import annotations

from jaxasm.sim.xla_flags import enable_mjx_cpu_flags

enable_mjx_cpu_flags()  # before JAX creates its CPU backend (full mode runs MJX)

import time  # noqa: E402

import jax  # noqa: E402
import numpy as np  # noqa: E402

from experiments._common import (  # noqa: E402
    log,
    parse_args,
    pyplot,
    save_figure,
    save_learned_skill,
    write_metrics,
)
from experiments._render import save_rollouts  # noqa: E402
from jaxasm import dmp  # noqa: E402
from jaxasm.sim import tasks  # noqa: E402
from jaxasm.sim.tasks import box_flip  # noqa: E402

SEED_EVAL = 3  # fold_in of the seed: the evaluation environments (initial and learned alike)
N_TRIALS = {True: 200, False: 1024}  # randomised noiseless trials per success rate (quick/full)


def main(argv=None):
    args = parse_args("pi2_box_flip", __doc__.splitlines()[0], argv)
    settings = box_flip.QUICK if args.quick else box_flip.FULL
    t_start = time.perf_counter()
    task = tasks.load("box_flip")
    config = task.config
    demo = task.demonstration(task.model)
    plan = dmp.rollout(config.dmp_config, demo.params, config.n_steps, config.dt).pos
    err = float(np.abs(np.asarray(plan) - demo.trajectory).max())
    log(
        f"box flip: {settings.backend} rollouts, {config.n_steps} steps of "
        f"{config.dt * 1e3:.0f} ms, DMP 12 x {config.n_basis} (demo reproduced to "
        f"{err * 1e3:.1f} mm/mrad), K={settings.n_rollouts}, {settings.n_updates} updates"
    )
    key = jax.random.key(args.seed)
    learned = box_flip.learn(task, settings, key, params=demo.params, log=log)
    run = box_flip.runner(task, settings.backend, nthread=settings.nthread)
    n, chunk = N_TRIALS[args.quick], settings.chunk
    k_eval = jax.random.fold_in(key, SEED_EVAL)  # same environments for both
    initial = box_flip.evaluate(run, demo.params, k_eval, n, chunk)
    final = box_flip.evaluate(run, learned.state.params, k_eval, n, chunk)
    rate_i = float(initial.outcome.success.mean())
    rate_l = float(final.outcome.success.mean())
    log(
        f"success over {n} randomised noiseless trials: initial {rate_i:.3f}, learned {rate_l:.3f} "
        f"(valid {initial.valid.mean():.3f} / {final.valid.mean():.3f})"
    )
    save_learned_skill(
        args,
        "box_flip",
        config.dmp_config,
        learned.state.params,
        section="4.3.6",
        duration=config.horizon,
        n_substeps=config.n_substeps,
        success_rate_initial=rate_i,
        success_rate_learned=rate_l,
        n_updates=settings.n_updates,
        backend=settings.backend,
    )

    plt = pyplot()
    fig, ax = plt.subplots(1, 3, figsize=(15, 4))
    upd = np.arange(len(learned.curve_cost))
    ax[0].plot(upd, learned.curve_cost, "b.-", label="noiseless policy")
    ax[0].plot(upd[1:], learned.rollout_cost, "c.:", label="noisy rollouts (mean)")
    ax[0].set(xlabel="PI2 update", ylabel="cost (Eq. 4.6 + 4.7)", title="learning curve")
    ax[0].legend()
    ax[1].plot(upd, learned.curve_success, "g.-", label="noiseless policy")
    ax[1].plot(upd[1:], learned.rollout_success, "y.:", label="noisy rollouts")
    ax[1].axhline(rate_l, color="r", ls="--", label=f"learned, {n} trials")
    ax[1].axhline(rate_i, color="k", ls="--", label=f"initial, {n} trials")
    ax[1].set(xlabel="PI2 update", ylabel="success rate", ylim=(-0.02, 1.02), title="success")
    ax[1].legend(fontsize=8)
    t = np.arange(config.n_steps) * config.dt
    for res, color, label in ((initial, "k", "initial"), (final, "r", "learned")):
        gamma = res.trace.world.gamma
        for j, i in enumerate(np.flatnonzero(res.valid)[:20]):  # diverged trials left out
            ax[2].plot(t, gamma[i], color, alpha=0.3, lw=0.8, label=label if j == 0 else None)
    ax[2].axhline(np.pi / 2, color="g", ls=":")
    ax[2].set(xlabel="t [s]", ylabel="|box roll| [rad]", title="box roll, 20 valid trials each")
    ax[2].legend()
    fig.suptitle(f"PI2 box flip with chopsticks ({settings.backend}, K={settings.n_rollouts})")
    save_figure(fig, args.dir, "learning_curve.png")
    clips = {}
    for res, name, wanted in ((initial, "initial", (False,)), (final, "learned", (True, False))):
        won = np.asarray(res.outcome.success) & np.asarray(res.valid)
        for ok in wanted:
            hits = np.flatnonzero(won == ok)
            if hits.size:  # the first such trial of the shared evaluation environments
                what = "success" if ok else "failure"
                clips[f"{name}: {what} (trial {hits[0]})"] = (res.trace, int(hits[0]))
    save_rollouts(
        args,
        task,
        clips,
        "flip",
        "evaluation trials: a failure of the initial flip, a success and a failure of the "
        "learned one (Sec. 4.3.6)",
    )
    write_metrics(
        args.dir,
        {
            "success_rate_initial": rate_i,
            "success_rate_learned": rate_l,
            "n_trials": n,
            "n_updates": settings.n_updates,
            "rollouts_per_update": settings.n_rollouts,
            "backend": settings.backend,
            "cost_initial": float(learned.curve_cost[0]),
            "cost_final": float(learned.curve_cost[-1]),
            "learning_curve_cost": learned.curve_cost,
            "learning_curve_success": learned.curve_success,
            "rollout_cost": learned.rollout_cost,
            "rollout_success": learned.rollout_success,
            "n_valid_per_update": learned.n_valid,
            "valid_fraction_initial": float(initial.valid.mean()),
            "valid_fraction_learned": float(final.valid.mean()),
            "demo_reproduction_error": err,
            "duration_s": config.horizon,
            "control_dt_s": config.dt,
            "n_basis": config.n_basis,
            "noise_std": list(box_flip.exploration_std(settings.noise_scale)),
            "learn_wall_s": learned.wall_s,
            "wall_s": time.perf_counter() - t_start,
        },
    )


if __name__ == "__main__":
    main()
