"""Grasp, pour and place from four sequenced Cartesian DMPs in MJX (thesis Sec. 4.2, Figs. 4.4-4.6).

The simulator is the registered task ``"pour"`` (``jaxasm.sim.tasks.pour``, whose docstring
records the scene, the four DMPs, the grasp geometry and the controller): four DMPs learned from
synthetic demonstrations grasp the bottle, pour it over the cup (goal moved 0.3 s after onset,
an obstacle on the way avoided by the coupling term of Eq. 3.16-3.17), turn it upright and place
it. This script fits them (``demonstration``), plans and executes them in MJX (``rollout``),
plans once more without the coupling for the comparison, and reports the task's ``outcome``.
The settings are the same in quick and full mode (one rollout, ~1 min on a CPU).

Metrics (``metrics.json``):
    ``success``        bottle lifted (>= 5 cm), tilted past 80 degrees over the cup, still in the
                       hand after the pour, placed upright (tilt < 0.2 rad) near the place mark
                       and released (standing on the table, no fingertip or palm pressure);
                       the pour goal reached within 3 cm; the obstacle cleared; no divergence.
    ``goal_error``     m, hand position at the end of the pour DMP minus the goal moved after onset
                       (executed in simulation).
    ``min_clearance``  m, smallest distance from the executed end-effector path to the obstacle's
                       surface (> 0: avoided).
    plus the plan's own values, the clearance the plan would have had without the coupling term,
    and the bottle's lift, tilt, final tilt, placement error, final height and pad pressure.

Quick mode (CPU): success, goal error 0.12 cm (plan 0.13 cm), clearance 1.7 cm (plan 1.6 cm,
without the coupling -0.4 cm), lift 15.0 cm, max tilt 99 deg, final tilt 0.2-0.3 deg (the executed
figures move in their 4th digit with float32 rounding: the contacts amplify it).
"""

from __future__ import annotations

from jaxasm.sim.xla_flags import enable_mjx_cpu_flags

enable_mjx_cpu_flags()  # before JAX creates its CPU backend (this experiment runs MJX)

import jax  # noqa: E402
import numpy as np  # noqa: E402

from experiments._common import log, parse_args, pyplot, save_figure, write_metrics  # noqa: E402
from experiments._render import save_rollouts  # noqa: E402
from jaxasm.geometry import tilt  # noqa: E402
from jaxasm.sim import tasks  # noqa: E402
from jaxasm.sim.tasks import pour  # noqa: E402

# Optimisation level 0 compiles ~3x faster; the run is short, so it is the better trade.
COMPILE_OPTIONS = {"xla_backend_optimization_level": 0}


def run(task: tasks.Task):
    """Fit, plan and execute once: ``(params, trace, outcome, uncoupled plan [N, 3])``."""
    config, model = task.config, task.model
    log("fitting four DMPs to the synthetic demonstrations")
    params = task.demonstration(model).params
    log("planning four sequenced DMPs (with the obstacle coupling) and executing them in MJX")
    key = jax.random.key(0)
    # reset inside the compiled program: an eager mjx.forward dispatches op by op (minutes).
    episode = jax.jit(lambda m, k, p: task.rollout(m, task.reset(m, k), p))
    trace = jax.device_get(
        episode.lower(model, key, params).compile(COMPILE_OPTIONS)(model, key, params)
    )
    out = jax.device_get(jax.jit(task.outcome)(model, trace))
    log("planning without the obstacle coupling")
    free = jax.jit(pour.plan, static_argnums=(0, 3))(config, model, params, False)[0]
    return params, trace, out, np.asarray(free)


def figure(args, task, params, trace, free_path):
    """End-effector paths in 3-D (plans, executed, bottle) and the errors over time."""
    config, model = task.config, task.model
    obstacle, radius = np.asarray(model.obstacle), float(model.obstacle_radius)
    ee, bottle_pos = trace.sensors.ee_pos, trace.world.bottle_pos
    seg = pour.segments(config, model.stride)
    plt = pyplot()
    fig = plt.figure(figsize=(12, 5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax.plot(*free_path.T, "k:", label="plan without coupling")
    ax.plot(*trace.plan.path.reshape(-1, 3).T, "b--", label="plan (coupled, goal moved)")
    ax.plot(*ee.T, "g-", label="executed (MJX)")
    ax.plot(*bottle_pos.T, "r-", lw=0.8, label="bottle")
    u, v = np.mgrid[0 : 2 * np.pi : 20j, 0 : np.pi : 10j]
    ax.plot_wireframe(
        obstacle[0] + radius * np.cos(u) * np.sin(v),
        obstacle[1] + radius * np.sin(u) * np.sin(v),
        obstacle[2] + radius * np.cos(v),
        color="b",
        lw=0.3,
    )
    moved_goal = trace.plan.goal[np.nonzero(seg == 1)[0][-1]]
    for g in (*np.asarray(params.position.goal), moved_goal):
        ax.scatter(*g, color="k", s=12)
    ax.set(xlabel="x [m]", ylabel="y [m]", zlabel="z [m]", title="end-effector paths")
    ax.legend(fontsize=7)
    ax2 = fig.add_subplot(1, 2, 2)
    t = np.arange(len(ee)) * pour.controller_config(config).dt(model.spec)
    ax2.plot(t, np.linalg.norm(ee - trace.plan.pos, axis=1) * 100, label="tracking error [cm]")
    ax2.plot(t, np.rad2deg(tilt(trace.world.bottle_quat)) / 10, label="bottle tilt [10 deg]")
    ax2.plot(t, (bottle_pos[:, 2] - float(model.bottle[2])) * 100, label="bottle lift [cm]")
    for k in range(1, 4):
        ax2.axvline(t[np.nonzero(seg == k)[0][0]], color="gray", ls="--", lw=0.8)
    ax2.set(xlabel="t [s]", title="grasp | pour | upright | place")
    ax2.legend(fontsize=8)
    fig.suptitle("Sec. 4.2: grasp, pour and place from four sequenced DMPs")
    save_figure(fig, args.dir, "pour_sequence.png")


def main(argv=None):
    args = parse_args("pour_sequence", __doc__.splitlines()[0], argv)
    task = tasks.load("pour")
    params, trace, out, free_path = run(task)
    free_clear = float(np.min(pour.clearance(free_path, task.model)))
    checks = {name: bool(getattr(out, name)) for name in pour.CHECKS}
    success = bool(out.success)
    for k, v in checks.items():
        log(f"  {k}: {v}")
    log(
        f"goal error {out.goal_error * 100:.1f} cm (plan {out.plan_goal_error * 100:.2f} cm), "
        f"clearance {out.min_clearance * 100:.1f} cm (plan {out.plan_min_clearance * 100:.1f} cm, "
        f"without coupling {free_clear * 100:.1f} cm), lift {out.bottle_lift * 100:.1f} cm, "
        f"max tilt {np.rad2deg(out.bottle_max_tilt):.0f} deg, "
        f"final tilt {np.rad2deg(out.bottle_final_tilt):.1f} deg"
    )
    log(f"success: {success}")
    figure(args, task, params, trace, free_path)
    save_rollouts(
        args,
        task,
        {f"pour ({'success' if success else 'failure'})": trace},
        "pour",
        "grasp, transport around the obstacle with the goal moved, pour and place back "
        "(Sec. 4.2, Fig. 4.4)",
        n_frames=36,
    )
    write_metrics(
        args.dir,
        {
            "success": success,
            "goal_error": float(out.goal_error),
            "min_clearance": float(out.min_clearance),
            "plan_goal_error": float(out.plan_goal_error),
            "plan_min_clearance": float(out.plan_min_clearance),
            "min_clearance_without_coupling": free_clear,
            "bottle_lift": float(out.bottle_lift),
            "bottle_max_tilt": float(out.bottle_max_tilt),
            "bottle_final_tilt": float(out.bottle_final_tilt),
            "place_error": float(out.place_error),
            "final_bottle_height": float(out.final_bottle_height),
            "final_pad_pressure": float(out.final_pad_pressure),
            "checks": checks,
            "control_dt": pour.controller_config(task.config).dt(task.model.spec),
            "plan_dt": task.config.plan_dt,
        },
    )


if __name__ == "__main__":
    main()
