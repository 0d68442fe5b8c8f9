"""PI² learns to flip a box upright with chopsticks (thesis Sec. 4.3.6, Eq. 4.6-4.7, Fig. 4.18).

Task ``"box_flip"`` (``jaxasm.sim.tasks.box_flip``): two task-frame grippers each pinch a free
chopstick at 10 N; a 12-D DMP over the two tip poses (position + roll/pitch/yaw, see the task's
docstring) drives the pose servos. The demonstration is a hand-designed flip: both tips push into
the box's near face 3 cm above the table and follow the arc of that point about the far bottom edge
(the servo target a few millimetres into the face and up along it, so friction helps lift), then
withdraw. Replayed, it fails in every thesis-like trial (the thesis's replayed demonstration: 3 %):
the sweep stops just short of the balance point (67 degrees), so the box rises to about 1.1 rad
and falls back when the tips withdraw; in the wide range it also succeeds on the grippiest boxes
(friction factor above 1.1). Measured (quick, seed 0, 2-core CPU, 51 s): success 0.0 -> 1.0 over
200 thesis-like trials (the thesis: 3 % -> 86 %, 172 of 200, after 26 updates), and 0.28 -> 0.655
over 200 wide ones, 0.99 (130 of 131) of those with friction factor >= 0.9.

Costs: corrected Eq. (4.6) (f = 1 unless upright; gamma_max only charged past upright) plus a
shaping term, a modelling choice that departs from Eq. (4.6) (``box_flip.rise_cost``: w2 times
how far short of the balance point the box's highest roll stayed; zero for every success), and
Eq. (4.7) with band-passed gripper accelerations, thesis weights; exploration std of Sec. 4.3.6.
Without the shaping term no noisy rollout of the early updates succeeds and PI² learns only to
push more gently (0 of 200 after 12 updates in development runs, seed 11).
Success: final roll within 0.1 rad of upright and no overshoot beyond 0.3 rad (unchanged).

Environments (``box_flip`` docstring): PI² learns in the **thesis-like** ones (the thesis flipped
one box on one table: box pose noise +-2 mm, +-0.02 rad, nominal friction and mass,
``box_flip.THESIS_LIKE``). Both policies are evaluated there and, side by side, in the **wide**
range (friction x0.7-1.3, mass x0.8-1.2), with success per friction and per mass bin: no push up
the near face flips a box whose friction factor is below 0.9 (docstring of ``box_flip``), so the
wide rate is bounded by the share of draws at or above 0.9 (about two thirds).

Learning is ``box_flip.learn`` (the one PI² learner, ``pi2.learner``, with the learning curve of
Fig. 4.18 on 32 noiseless rollouts). Quick mode (CPU, ``box_flip.QUICK``): MuJoCo's C rollouts,
K = 16, 26 updates (the thesis's), 200 + 200 evaluation trials per range. Full mode (GPU,
``box_flip.FULL``): jitted MJX rollouts, K = 2048, 26 updates, 1024 + 1024 trials per range.

Metrics: ``success_rate_initial``, ``success_rate_learned`` (thesis-like environments; successes
/ ``n_trials``; a diverged trial counts as a failure, ``valid_fraction_*`` says how many did),
``n_trials``, ``n_updates`` (the contract); ``success_rate_initial_wide``,
``success_rate_learned_wide``, ``success_rate_learned_wide_high_friction`` (wide draws with
friction factor >= 0.9), ``success_by_friction`` and ``success_by_mass`` (``box_flip.
success_by_bin`` of the wide trials, initial and learned), plus the learning curve and settings.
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
    task = tasks.load("box_flip", randomization=box_flip.THESIS_LIKE)
    wide = tasks.load("box_flip")  # friction x0.7-1.3, mass x0.8-1.2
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
    n, chunk = N_TRIALS[args.quick], settings.chunk
    k_eval = jax.random.fold_in(key, SEED_EVAL)  # same environments for both policies
    evals, rates = {}, {}
    for name, tk in (("", task), ("_wide", wide)):
        run = box_flip.runner(tk, settings.backend, nthread=settings.nthread)
        for which, p in (("initial", demo.params), ("learned", learned.state.params)):
            evals[which + name] = box_flip.evaluate(run, p, k_eval, n, chunk)
            rates[which + name] = float(evals[which + name].outcome.success.mean())
    initial, final = evals["initial"], evals["learned"]
    fric, mass = box_flip.evaluation_factors(wide, k_eval, n, chunk)
    bins = {
        f"success_by_{what}": {
            w: box_flip.success_by_bin(f, evals[f"{w}_wide"].outcome.success, edges)
            for w in ("initial", "learned")
        }
        for what, f, edges in (
            ("friction", fric, box_flip.FRICTION_BINS),
            ("mass", mass, box_flip.MASS_BINS),
        )
    }
    high = float(evals["learned_wide"].outcome.success[fric >= 0.9].mean())
    rate_i, rate_l = rates["initial"], rates["learned"]
    log(
        f"success over {n} noiseless trials, thesis-like: initial {rate_i:.3f}, learned "
        f"{rate_l:.3f}; wide: initial {rates['initial_wide']:.3f}, learned "
        f"{rates['learned_wide']:.3f} ({high:.3f} with friction >= 0.9; valid "
        f"{final.valid.mean():.3f} / {evals['learned_wide'].valid.mean():.3f})"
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
        environments="thesis-like: box pose noise, nominal friction and mass",
    )

    plt = pyplot()
    fig, ax = plt.subplots(1, 4, figsize=(20, 4))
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
    centers = [0.5 * (b["lo"] + b["hi"]) for b in bins["success_by_friction"]["initial"]]
    for off, w, color in ((-0.02, "initial", "k"), (0.02, "learned", "r")):
        rate = [b["rate"] for b in bins["success_by_friction"][w]]
        ax[3].bar(np.add(centers, off), rate, width=0.04, color=color, label=w)
    ax[3].set(xlabel="box friction factor (wide range)", ylabel="success rate", ylim=(0, 1.02))
    ax[3].set_title("success per friction bin", fontsize=10)
    ax[3].legend(fontsize=8)
    fig.suptitle(
        f"PI2 box flip with chopsticks ({settings.backend}, K={settings.n_rollouts}; learned in "
        "thesis-like environments, curves there)"
    )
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
            "environments": "thesis-like: box pose +-2 mm, +-0.02 rad; nominal friction, mass",
            "success_rate_initial_wide": rates["initial_wide"],
            "success_rate_learned_wide": rates["learned_wide"],
            "success_rate_learned_wide_high_friction": high,
            "n_trials_wide_high_friction": int((fric >= 0.9).sum()),
            "environments_wide": "box pose as above; friction x0.7-1.3, mass x0.8-1.2",
            **bins,
            "rise_credit": config.rise_credit,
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
            "valid_fraction_learned_wide": float(evals["learned_wide"].valid.mean()),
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
