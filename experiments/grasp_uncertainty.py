"""Force-adaptive grasping of a misplaced flashlight in MJX (thesis Sec. 5.3.5-5.3.6, Fig. 5.6).

The procedure of Fig. 5.5 with the registered task ``"grasp"`` (``jaxasm.sim.tasks.grasp``) in
``models/flashlight_scene.xml``:

1. learn one grasp skill (position DMP + quaternion DMP of the hand, finger-closing DMP) from a
   synthetic minimum-jerk demonstration from the side pre-grasp to the nominal flashlight;
2. execute it open loop (zeta = 0) in the nominal scene and record the wrist force/torque and
   knuckle torques as the expected sensor trajectory (Sec. 5.3.5);
3. misplace the flashlight on the grid of Fig. 5.6 (8 x 6 points, 4 cm apart: 28 cm along the
   approach direction, world x, by 20 cm across it, world y; the nominal pose is grid point
   (3, 2), the point next to the grid's centre, so the nominal grasp is one of the cells) and
   grasp in three modes: (a) open loop, (b) force control without DMP adaptation (Eq. 5.8-5.10),
   (c) force control with the DMP adapted by Eq. (5.4)-(5.5). All 48 cells x 3 modes are ONE
   batched, jitted MJX program (vmap over cells and modes).

Success (``jaxasm.sim.tasks.grasp.outcome``): after closing the fingers the hand lifts (goal
raised by 6 cm); the grasp succeeds if the flashlight rose by at least 3 cm and stands upright
(axis tilt below 20 degrees) at the end, without divergence. Knocked over = failure.

Metrics (``metrics.json``): ``area_open_loop_cm2``, ``area_force_control_cm2``,
``area_adaptive_cm2`` (successful cells x 16 cm^2), ``max_offset_adaptive_cm`` (distance of the
farthest adaptive success from the nominal pose), ``n_cells`` (48), plus per-mode success maps
(``success_maps[mode][i][j]``, i along world x, j along world y), lifts, final tilts, the
offsets, compile and run times. Quick mode (``grasp.quick_config()``): 0.8 s approach, 0.4 s
closing, 0.4 s lift; full mode (``grasp.default_config()``): 1.0 s / 0.5 s / 0.6 s. Both at
the scene's 2 ms physics step, control every 4 ms. Besides the cells, ``metrics.json`` has the
task's cost (``grasp.cost``: squared wrench deviation from F_des plus the failure cost) per mode.

What quick mode shows (2-core CPU, seed 0): the order of Fig. 5.6, (c) > (b) > (a). Adaptation
(c) grasps 12 of 48 cells (192 cm^2, farthest 12.6 cm from nominal), force control (b) 8
(128 cm^2) and open loop (a) 7 (112 cm^2, farthest 8.9 cm). Adaptation wins where the flashlight
stands closer than planned: the palm or a fingertip meets it early and the plan gives way instead
of pushing it over. It knocks the flashlight over in 6 cells, against 16 (b) and 18 (a)
(``n_standing``). Full mode (CPU, 550 steps): 11 / 8 / 6 cells ((c) / (b) / (a); 176 / 128 /
96 cm^2; farthest 12.6 / 8.9 / 8.9 cm). Rerun on the task protocol (issue 17): the same quick
cells and counts. One force-control cell is marginal: at (-12, +4) cm the flashlight ends tilted
0.62 rad here, but 0.27 rad (a success, 9 cells) in a rerun of the pre-protocol code at 15175bd
on the same machine: contact amplifies float rounding (the yaw quaternion of the demonstration
now comes from ``sim.spatial.yaw_quat``, 3e-6 apart in the fitted weights, and the substrate
changed since, e.g. the quaternion DMP renormalises every step; on the same substrate and yaw
the task's rollouts equal the old ``grasp_rollout`` bit for bit).

Not reproduced: the thesis's "up to 23 cm". Every success lies within 4 cm sideways. The farthest
cell of this grid is 20 cm from nominal. Cells beyond the nominal pose (offset x > 0) fail in every
mode: nothing touches the flashlight before the fingers close, so there is nothing to adapt to,
and the closing fingers then knock it over (4 cm beyond) or miss it (8 cm and more).

The hand: the scene's finger mounts sit 7 cm from the palm axis
(``jaxasm.sim.scene.FLASHLIGHT_FINGER_MOUNT``). With the shared hand file's 4 cm the straight
fingers left 6 cm around the 5 cm flashlight, a fingertip met it head-on at 4 cm sideways, and the
quick grid gave 5 / 4 / 4 cells. The gains (Sec. 5.3.3 allows them to vary) and the inertial
compensation are described in ``jaxasm.sim.tasks.grasp``.
"""

from __future__ import annotations

from jaxasm.sim.xla_flags import enable_mjx_cpu_flags

enable_mjx_cpu_flags()  # before JAX creates its CPU backend (this experiment runs MJX)

import time  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from experiments._common import log, parse_args, pyplot, save_figure, write_metrics  # noqa: E402
from experiments._render import save_rollouts  # noqa: E402
from jaxasm.sim import tasks  # noqa: E402
from jaxasm.sim.tasks import grasp  # noqa: E402


def compile_grid(config, model, params, offsets, flags, options=None):
    """(compiled ``grasp.grid_batch``, compile seconds) for these shapes (XLA ``options``)."""

    def fn(model, params, offsets, flags):
        return grasp.grid_batch(config, model, params, offsets, flags)

    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(model, params, offsets, flags).compile(options)
    return compiled, time.perf_counter() - t0


def plot(config, maps, standing, ee, path_dir):
    plt = pyplot()
    nx, ny = config.grid_shape
    off = config.grid_offsets().reshape(nx, ny, 2) * 100.0
    fig, axes = plt.subplots(1, 4, figsize=(17, 5.2))
    titles = ["(a) open loop", "(b) force control", "(c) force control + DMP adaptation"]
    for m, ax in enumerate(axes[:3]):
        ok, up = maps[m], standing[m] & ~maps[m]
        down = ~ok & ~up
        ax.scatter(off[..., 1][ok], off[..., 0][ok], c="g", marker="o", s=60, label="success")
        ax.scatter(
            off[..., 1][up],
            off[..., 0][up],
            facecolors="none",
            edgecolors="orange",
            s=50,
            label="not grasped, standing",
        )
        ax.scatter(
            off[..., 1][down], off[..., 0][down], c="r", marker="x", s=50, label="knocked over"
        )
        ax.scatter([0], [0], facecolors="none", edgecolors="k", s=220, label="nominal")
        area = grasp.region_area_cm2(config, ok)
        ax.set(
            title=f"{titles[m]}\n{int(ok.sum())} / {ok.size} cells, {area:.0f} cm$^2$",
            xlabel="flashlight offset y [cm]",
            aspect="equal",
        )
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("offset x (approach direction) [cm]")
    axes[0].legend(fontsize=7, loc="lower left")
    # Top view of the hand paths: open-loop plan vs. the adapted plans after contact.
    ax = axes[3]
    n_cells = nx * ny
    for c in range(n_cells):
        ax.plot(ee[c, :, 1] * 100, ee[c, :, 0] * 100, "k-", lw=0.6, alpha=0.4)
        ax.plot(ee[2 * n_cells + c, :, 1] * 100, ee[2 * n_cells + c, :, 0] * 100, "g--", lw=0.6)
    ax.plot([], [], "k-", label="open loop (a)")
    ax.plot([], [], "g--", label="adapted (c)")
    ax.set(title="grasp-site paths (top view)", xlabel="y [cm]", ylabel="x [cm]", aspect="equal")
    ax.legend(fontsize=7)
    fig.suptitle("Sec. 5.3.6 / Fig. 5.6: grasping a misplaced flashlight (MJX)", y=1.04)
    save_figure(fig, path_dir, "grasp_uncertainty.png")


def render_far_cell(args, task, maps, trace):
    """The three modes at the farthest cell the adaptive grasp won (preferring one that open
    loop lost): the hand giving way around the misplaced flashlight (Fig. 5.6)."""
    config = task.config
    n_cells = maps[0].size
    offsets = config.grid_offsets()  # from the nominal pose
    dist = np.linalg.norm(offsets, axis=-1)
    won, lost_open = maps[2].ravel(), ~maps[0].ravel()
    pick = won & lost_open if np.any(won & lost_open) else won
    if not pick.any():
        log("no adaptive success to render")
        return
    cell = int(np.argmax(np.where(pick, dist, -1.0)))
    dx, dy = offsets[cell] * 100
    save_rollouts(
        args,
        task,
        {m: (trace, k * n_cells + cell) for k, m in enumerate(grasp.MODES)},
        "far_cell",
        f"the three modes with the flashlight misplaced by ({dx:+.0f}, {dy:+.0f}) cm, the "
        "farthest cell the adaptive grasp won (Sec. 5.3.6, Fig. 5.6)",
    )


def main(argv=None):
    args = parse_args("grasp_uncertainty", __doc__.splitlines()[0], argv)
    task = tasks.load("grasp", grasp.quick_config() if args.quick else grasp.default_config())
    config, model = task.config, task.model
    spec = model.spec
    params = task.demonstration(model).params  # learned skill, default gains, open loop
    log(f"learned the grasp skill ({config.n_steps(spec)} control steps of {config.dt(spec)} s)")

    # One compiled program serves both steps: the grid shapes, called first with every row at
    # the nominal pose in open loop (step 2 of Fig. 5.5 records F_des from row 0; compiling a
    # separate batch-1 program took longer than this extra run), then with the grid.
    offsets, flags = grasp.grid_inputs(config)
    grid_fn, t_compile = compile_grid(config, model, params, offsets, flags)
    log(f"compiled the grid program ({offsets.shape[0]} rollouts) in {t_compile:.0f} s")
    open_flags = jax.tree.map(jnp.zeros_like, flags)
    t0 = time.perf_counter()
    nominal = grid_fn(model, params, jnp.zeros_like(offsets), open_flags)
    nominal = jax.device_get(jax.tree.map(lambda a: a[0], nominal))
    t_nom = time.perf_counter() - t0
    nom = nominal.outcome
    log(
        f"nominal open-loop grasp: success {bool(nom.success)}, lift {nom.lift * 100:.1f} cm, "
        f"tilt {np.rad2deg(nom.tilt):.1f} deg (run {t_nom:.0f} s)"
    )
    params = grasp.record_expected(params, nominal.trace)

    # Step 3: every grid cell x every mode as one batched program.
    t0 = time.perf_counter()
    batch = jax.block_until_ready(grid_fn(model, params, offsets, flags))
    t_run = time.perf_counter() - t0
    batch = jax.device_get(batch)
    log(f"ran the grid in {t_run:.0f} s")
    out, trace = batch.outcome, batch.trace
    maps = grasp.success_maps(config, out.success)
    areas = {m: grasp.region_area_cm2(config, maps[k]) for k, m in enumerate(grasp.MODES)}
    for k, m in enumerate(grasp.MODES):
        log(f"  {m}: {int(maps[k].sum())} cells, {areas[m]:.0f} cm^2")
        for i in range(config.grid_shape[0]):
            log("    " + "".join("#" if v else "." for v in maps[k, i]))
    nx, ny = config.grid_shape
    max_zeta = np.abs(trace.plan.zeta).max(axis=1).reshape(3, nx, ny, 6)
    standing = ~out.knocked_over.reshape(3, nx, ny)
    plot(config, maps, standing, trace.sensors.ee_pos, args.dir)
    render_far_cell(args, task, maps, trace)
    per_mode = {
        name: {m: v.reshape(3, nx, ny)[k].tolist() for k, m in enumerate(grasp.MODES)}
        for name, v in (("lift_m", out.lift), ("final_tilt_rad", out.tilt))
    }
    write_metrics(
        args.dir,
        {
            "area_open_loop_cm2": areas["open_loop"],
            "area_force_control_cm2": areas["force_control"],
            "area_adaptive_cm2": areas["adaptive"],
            "max_offset_adaptive_cm": grasp.max_offset_cm(config, maps[2]),
            "max_offset_open_loop_cm": grasp.max_offset_cm(config, maps[0]),
            "max_offset_force_control_cm": grasp.max_offset_cm(config, maps[1]),
            "n_cells": int(nx * ny),
            "modes": list(grasp.MODES),
            "success_maps": {m: maps[k].tolist() for k, m in enumerate(grasp.MODES)},
            **per_mode,
            "offsets_m": config.grid_offsets().reshape(nx, ny, 2).tolist(),
            "nominal_index": list(config.nominal_index),
            "nominal_success": bool(nom.success),
            "nominal_lift_m": float(nom.lift),
            "n_diverged": int(np.sum(trace.diverged)),
            # Cells where the flashlight still stands at the end (grasped or gently left alone):
            # the "not knocked over" count of Sec. 5.3.6.
            "n_standing": {
                m: int(np.sum(~out.knocked_over.reshape(3, -1)[k]))
                for k, m in enumerate(grasp.MODES)
            },
            "mean_cost": {
                m: float(np.mean(batch.costs.sum(-1).reshape(3, -1)[k]))
                for k, m in enumerate(grasp.MODES)
            },
            "max_abs_zeta_adaptive": max_zeta[2].max(axis=(0, 1)).tolist(),
            "k1": np.asarray(params.gains.k1).tolist(),
            "k2": np.asarray(params.gains.k2).tolist(),
            "n_steps": config.n_steps(spec),
            "control_dt": config.dt(spec),
            "compile_s": t_compile,
            "grid_run_s": t_run,
            "nominal_run_s": t_nom,
            "quick": bool(args.quick),
        },
    )


if __name__ == "__main__":
    main()
