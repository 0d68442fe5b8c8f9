"""PI² learning of a pool stroke in MJX (thesis Sec. 4.3.5, Eq. 4.3-4.5, Figs. 4.9-4.12).

The arm + hand of ``models/pool_scene.xml`` holds a cue welded to the palm; the cue ball rests
against a stop on a table tilted by 0.05 rad, 2 cm in front of the cue tip; a scan line 0.85 m up
the table measures where and when the ball crosses. The stroke is a 5-D DMP in the task frame of
``jaxasm.sim.tasks.pool`` (cue tip offset along the cue, roll, pitch, yaw about the bridge, elbow
posture), tracked by the operational-space controller of Eq. (5.6)-(5.7).

Initial policy: a DMP fitted to a demonstration WITHOUT back-swing (minimum-jerk forward stroke
through the ball, 1 s, as in Fig. 4.10 first row). It pushes the ball a few centimetres: the ball
never reaches the scan line. PI² (Table 4.1) then explores with the thesis's exploration noise
(variances 0.14 on the cue tip offset, 0.01 on roll/pitch/yaw, 0.1 on the posture, i.e. standard
deviations 0.374, 0.1, 0.316 per DMP weight) and the terminal cost Eq. (4.5) with the thesis
weights (w1 = 100, w2 = w3 = 10000; t_b and x_e capped when the ball never arrives; f = 1 when the
tip retracts more than 10 cm, where the cue would leave the bridge).
No immediate and no control cost (R = 0): for strokes that all miss the line the control cost
would be the only cost that differs, and the min-max normalised exponent would then pull the
policy towards weaker strokes.

Metrics (noiseless rollouts of the initial and the learned policy):
    ``cost_initial``, ``cost_final``      phi_T of Eq. (4.5)
    ``min_tip_offset_*``                  m, smallest measured tip offset before impact (< -1 cm:
                                          a back-swing)
    ``ball_speed_*``                      m/s at the scan line (0 when the ball never reaches it)
    ``target_error_*``                    m, closest approach of the ball centre to the scan
                                          target (the lateral offset at the line for a ball that
                                          crosses it; how far it stopped short otherwise)
    ``success_learned``                   the learned ball crossed the line within the ball's
                                          radius of the target (``PoolOutcome.success``)
    ``n_updates``, ``rollouts_per_update``, plus the scanner's ``x_e`` and ``t_b``, the launch
    speed, whether the ball reached the line, ``noisy_rollouts_reached`` (how many noisy rollouts
    crossed the line over the whole run: with none, Eq. 4.5 is flat and PI² cannot learn), and
    the learning curve.

Arm strength decides whether a back-swing pays (``PoolConfig.arm_torque_scale``). With the
arm's full torque limits (60 / 60 / 40 / 40 / 10 / 10 / 5 N m) a forward jab from the demonstrated
start, 2 cm behind the ball, already reaches launch speed, and PI² finds that jab; the thesis's
robot instead learned to pull the cue back first. Full mode therefore halves the arm's torque
limits, so the cue can only reach launch speed over a longer run-up. Measured on one H100
(2,048 rollouts x 40 updates, 4 ms physics = control step, seed 0, about 150 s):

    full strength  cost 4500 -> 63, ball 0.85 m/s, target error 0.4 cm, no back-swing
                   (share of noisy rollouts with one: 0.55 -> 0.02)
    half strength  cost 4500 -> 72, ball 0.83 m/s, target error 0.65 cm, BACK-SWING: the tip
                   retracts 7.5 cm before the stroke (share of noisy rollouts: 0.69 -> 0.98);
                   the noiseless policy first crosses the line after update 23
    0.3 strength   no rollout of any update reaches the line; nothing is learned

Quick mode (2-core CPU) is full mode with K = 64 instead of 2,048: half strength, 4 ms control
= physics steps, 40 updates, the same noise and decay (about 10-11 min on the 2-core VM, 16 s
per update). Measured on that VM:

    seed 0   the noiseless stroke first crosses the line after update 25; after 40 updates
             cost 4500 -> 72, ball 0.83 m/s, BACK-SWING: the tip retracts 7.5 cm, target
             error 1.09 cm (within the ball's radius; 1.3 cm after 30 updates); 554 s
    seed 1   first crosses after update 30; after 40 updates cost 4500 -> 88, BACK-SWING
             7.0 cm, but the ball crosses 5.0 cm beside the target

so K = 64 discovers the back-swing as the H100 run does (seed 0 lands close to its numbers),
while aiming to 1 cm needs more rollouts than the CPU budget holds.

The earlier quick mode (16 rollouts x 12 updates, 4 ms physics / 8 ms control) kept the full
strength: at half strength (measured, seed 0) 10 of the 192 noisy rollouts reached the line, the
noiseless stroke never did and its cost stayed at 4500. At full strength it shows the jab: the
noiseless cost falls from 4500 to about 60-230 and the learned stroke crosses the line a few cm
from the target, the tip running 17 cm forward within 0.2 s, and the share of noisy rollouts with a
back-swing falls (0.75 -> 0.2). Nor is the result robust at K = 16: with seed 1 the noiseless
stroke reached the line after updates 6-8 (cost 100-450), then drifted into a stroke WITH a
back-swing (-5 to -7 cm before impact) that no longer reached it (final cost 4500).
With mostly capped costs the min-max normalised weights let one or two rollouts decide an
update. With the printed values read as standard
deviations instead of variances, none of 192 noisy rollouts (nor 447 more around the initial
policy) crossed the line, every rollout cost the same capped phi_T and the policy only drifted.
"""

from __future__ import annotations

from jaxasm.sim.xla_flags import enable_mjx_cpu_flags

enable_mjx_cpu_flags()  # before JAX creates its CPU backend (this experiment runs MJX)

import dataclasses  # noqa: E402
import time  # noqa: E402

import jax  # noqa: E402
import numpy as np  # noqa: E402

from experiments._common import (  # noqa: E402
    log,
    parse_args,
    progress,
    pyplot,
    save_figure,
    save_learned_skill,
    write_metrics,
)
from experiments._render import save_rollouts  # noqa: E402
from jaxasm.sim import tasks  # noqa: E402
from jaxasm.sim.tasks import pool  # noqa: E402


@dataclasses.dataclass(frozen=True)
class Settings:
    """Sizes of one run (quick: CPU minutes; full: a GPU, thousands of rollouts per update).

    ``task`` is the library's ``PoolConfig``: full mode ``pool.default_config()`` (2.4 s of 4 ms
    control = physics steps, half the arm's torque limits: the full-strength arm reaches launch
    speed within the 2 cm between tip and ball, so nothing asks for a back-swing), quick mode
    the same task with K = 64.
    """

    n_rollouts: int = 2048
    n_updates: int = 40
    task: pool.PoolConfig = pool.default_config()
    noise_std: tuple = pool.THESIS_NOISE_STD  # sqrt of the thesis's variances, task units
    noise_decay: float = 0.97
    sensitivity: float = 10.0
    fast_compile: bool = False


# Quick mode: full mode's task, noise and updates; only K is smaller (the module docstring says
# why K = 16 and the 8 ms control of pool.quick_config() find no back-swing).
QUICK = Settings(n_rollouts=64, fast_compile=True)


def scalar(x):
    return float(np.asarray(x))


def summary(out) -> dict:
    """Plain-number view of a noiseless ``PoolOutcome``."""
    return {
        "cost": scalar(out.phi_T),
        "success": bool(out.success),
        "reached": bool(out.reached),
        "ball_speed": scalar(out.ball_speed),
        "launch_speed": scalar(out.launch_speed),
        "target_error": scalar(out.closest),
        "x_e": scalar(out.x_e) if bool(out.reached) else None,
        "t_b": scalar(out.t_b) if bool(out.reached) else None,
        "t_impact": scalar(out.t_impact) if bool(out.impact) else None,
        "min_tip_offset": scalar(out.min_tip_offset),
        "backswing": bool(out.backswing),
        "slipped": bool(out.slipped),
        "diverged": bool(out.diverged),
    }


def main(argv=None):
    args = parse_args("pi2_pool", __doc__.splitlines()[0], argv)
    return run(args, QUICK if args.quick else Settings())


def run(args, st: Settings) -> dict:
    """Learn the stroke with settings ``st``; writes metrics and figures to ``args.dir``."""
    t_start = time.perf_counter()
    task = tasks.load("pool", st.task)
    cfg, geom = task.config, task.model.geometry
    n_steps, dt = cfg.n_steps, cfg.dt
    log(
        f"pool stroke: {st.n_updates} PI2 updates x {st.n_rollouts} rollouts, {n_steps} control "
        f"steps of {dt * 1e3:.0f} ms ({jax.default_backend()})"
    )
    config = pool.pi2_config(
        cfg,
        st.n_rollouts,
        noise_std=st.noise_std,
        noise_decay=st.noise_decay,
        sensitivity=st.sensitivity,
    )
    # The update key samples the noise directly and the noiseless policy is rolled out in front
    # of the noisy batch; its trace and every rollout's outcome come back (pool.learner_aux).
    learner = pool.learner(task, config)
    state = learner.init(task.demonstration(task.model).params)
    key = jax.random.key(args.seed)
    options = {"xla_backend_optimization_level": 0} if st.fast_compile else None
    compiled = learner.update.lower(state, key).compile(options)
    log(f"compiled one full PI2 update (sample, {st.n_rollouts + 1} MJX rollouts, update)")

    # Call i rolls out the noiseless policy i (Step 6 of update i - 1) with the noisy batch of
    # update i; the last call only evaluates the learned policy.
    curve, reach_frac, valid_frac, outcomes, traces = [], [], [], [], []
    swing_frac, best_launch, best_closest = [], [], []
    n_reached = 0
    t_loop = time.perf_counter()
    for i in progress(range(st.n_updates + 1), "noiseless rollout + PI2 update"):
        key, sub = jax.random.split(key)
        new_state, info = jax.device_get(compiled(state, sub))
        out = summary(info.noiseless_aux.outcome)
        curve.append(out["cost"])
        outcomes.append(out)
        traces.append(info.noiseless_aux.trace)
        if i == st.n_updates:
            break
        noisy = info.aux.outcome
        ok = info.valid
        reach_frac.append(float(np.mean(noisy.reached[ok])) if ok.any() else 0.0)
        valid_frac.append(float(np.mean(ok)))
        n_reached += int(np.sum(noisy.reached & ok))
        swing_frac.append(float(np.mean(noisy.backswing[ok])) if ok.any() else 0.0)
        best_launch.append(float(np.max(noisy.launch_speed[ok])) if ok.any() else 0.0)
        best_closest.append(float(np.min(noisy.closest[ok])) if ok.any() else float("nan"))
        state = new_state
        log(
            f"update {i + 1:3d}/{st.n_updates}: noiseless cost {out['cost']:.1f} (reached "
            f"{out['reached']}, launch {out['launch_speed']:.2f} m/s, min tip "
            f"{out['min_tip_offset'] * 100:.1f} cm); rollouts reaching the line "
            f"{reach_frac[-1]:.2f}, with back-swing {swing_frac[-1]:.2f}, best launch "
            f"{best_launch[-1]:.2f} m/s, closest to target {best_closest[-1]:.2f} m, valid "
            f"{valid_frac[-1]:.2f} "
            f"[{time.perf_counter() - t_loop:.0f} s]"
        )
    initial, learned = outcomes[0], outcomes[-1]
    log(
        f"initial: cost {initial['cost']:.1f}, min tip {initial['min_tip_offset'] * 100:.1f} cm, "
        f"reached {initial['reached']}; learned: cost {learned['cost']:.1f}, min tip "
        f"{learned['min_tip_offset'] * 100:.1f} cm, reached {learned['reached']}, speed "
        f"{learned['ball_speed']:.2f} m/s, target error {learned['target_error'] * 100:.1f} cm"
    )
    save_learned_skill(
        args,
        "pool_stroke",
        cfg.dmp_config,
        state.params,
        section="4.3.5",
        task_dims=list(pool.TASK_NAMES),
        cost_initial=initial["cost"],
        cost_final=learned["cost"],
        control_dt=dt,
    )

    metrics = {
        "cost_initial": initial["cost"],
        "cost_final": learned["cost"],
        "min_tip_offset_initial": initial["min_tip_offset"],
        "min_tip_offset_learned": learned["min_tip_offset"],
        "ball_speed_initial": initial["ball_speed"],
        "ball_speed_learned": learned["ball_speed"],
        "target_error_initial": initial["target_error"],
        "target_error_learned": learned["target_error"],
        "n_updates": st.n_updates,
        "rollouts_per_update": st.n_rollouts,
        "backswing_learned": learned["backswing"],
        # The ball crossed the line within the ball's radius of the target (PoolOutcome.success).
        "success_learned": learned["success"],
        # Without a single noisy rollout over the line the cost of Eq. (4.5) is flat, PI²'s
        # update is a plain noise average, and any change of the policy is a random walk.
        "noisy_rollouts_reached": n_reached,
        "initial": initial,
        "learned": learned,
        "learning_curve": curve,
        "reach_fraction": reach_frac,
        "valid_fraction": valid_frac,
        "backswing_fraction": swing_frac,
        "best_launch_speed": best_launch,
        "best_closest_approach": best_closest,
        "control_dt": dt,
        "horizon": cfg.horizon,
        "noise_std": list(st.noise_std),
        "arm_torque_scale": cfg.arm_torque_scale,
        "wall_time_s": time.perf_counter() - t_start,
        "backend": jax.default_backend(),
    }
    write_metrics(args.dir, metrics)

    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    ax[0].plot(np.arange(len(curve)), curve, "b.-")
    ax[0].set(xlabel="PI2 update", ylabel="cost of the noiseless rollout (Eq. 4.5)")
    ax[0].set_title("learning curve (cf. Fig. 4.12)")
    ax[1].plot(np.arange(1, len(reach_frac) + 1), reach_frac, "g.-")
    ax[1].set(xlabel="PI2 update", ylabel="fraction", ylim=(-0.05, 1.05))
    ax[1].set_title("noisy rollouts whose ball crossed the scan line")
    save_figure(fig, args.dir, "learning_curve.png")

    t = np.arange(1, n_steps + 1) * dt
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for tr, out, style, name in (
        (traces[0], initial, "b--", "initial"),
        (traces[-1], learned, "r-", "learned"),
    ):
        ax[0].plot(t, np.asarray(tr.sensors.tip_offset) * 100, style, label=name)
        if out["t_impact"] is not None:
            ax[0].axvline(out["t_impact"], color=style[0], ls=":", lw=0.8)
        ax[1].plot(t, np.asarray(tr.world.ball)[:, 0], style, label=name)
    ax[0].axhline(-cfg.cost.backswing_offset * 100, color="k", ls=":", lw=0.8)
    ax[0].set(xlabel="t [s]", ylabel="cue tip offset [cm]", title="tip offset (impact dotted)")
    ax[0].legend()
    ax[1].axhline(float(geom.scan_x), color="k", ls=":", lw=0.8, label="scan line")
    ax[1].set(xlabel="t [s]", ylabel="ball x along the table [m]", title="cue ball")
    ax[1].legend()
    fig.suptitle("Sec. 4.3.5: pool stroke before and after PI2")
    save_figure(fig, args.dir, "tip_offset.png")
    save_rollouts(
        args,
        task,
        {"initial": traces[0], "learned": traces[-1]},
        "stroke",
        "noiseless stroke of the initial and the learned policy (Fig. 4.12: the learned stroke "
        "retracts the cue before it hits the ball to the target)",
    )
    return metrics


if __name__ == "__main__":
    main()
