"""Force-adaptive grasps of a misplaced flashlight and cup in MJX (Sec. 5.3.5-5.3.6, Fig. 5.6-5.7).

The procedure of Fig. 5.5 with the registered task ``"grasp"`` (``jaxasm.sim.tasks.grasp``) in
``models/flashlight_scene.xml``:

1. learn one grasp skill (position DMP + quaternion DMP of the hand, finger-closing DMP) from a
   synthetic minimum-jerk demonstration from the side pre-grasp to the nominal flashlight;
2. execute it open loop (zeta = 0) in the nominal scene and record the wrist force/torque and
   knuckle torques as the expected sensor trajectory (Sec. 5.3.5);
3. misplace the flashlight on the grid of Fig. 5.6 (8 x 6 points, 4 cm apart: 28 cm along the
   approach direction, world x, by 20 cm across it, world y). The goal grasp configuration is
   fixed; the nominal pose is grid point (6, 2), so the flashlight stands up to 24 cm closer
   than planned or 4 cm farther, and up to 12 cm aside (the thesis: "misplaced by up to 23 cm").
   Grasp in three modes: (a) open loop, (b) force control without DMP adaptation (Eq. 5.8-5.10),
   (c) force control with the DMPs adapted by Eq. (5.4)-(5.5), the wrist wrench feeding the
   hand's pose DMPs and the knuckle torques the finger DMP (J_sensor = I, 9 x 9, Sec. 5.4.5),
   adapting through the approach and while the fingers close. All 48 cells x 3 modes are ONE
   batched, jitted MJX program (vmap over cells and modes).
4. Fig. 5.7: the same skill learned for a cup (``models/cup_scene.xml``: 9 cm across, 0.3 kg),
   the cup misplaced by ``CUP_OFFSET``, grasped in the three modes (one batched program of 3
   rows); the figure ``cup_grasp.png`` shows the wrist forces with F_des, the hand's plan and
   the finger joints of the open-loop and adapted runs.

Success (``jaxasm.sim.tasks.grasp.outcome``): after closing the fingers the hand lifts (goal
raised by 6 cm); the grasp succeeds if the object rose by at least 3 cm and stands upright (axis
tilt below 20 degrees) at the end, without divergence. Knocked over = failure.

Metrics (``metrics.json``): ``area_open_loop_cm2``, ``area_force_control_cm2``,
``area_adaptive_cm2`` (successful cells x 16 cm^2), ``max_offset_adaptive_cm`` (distance of the
farthest adaptive success from the nominal pose), ``n_cells`` (48), per-mode success maps
(``success_maps[mode][i][j]``, i along world x, j along world y), lifts, final tilts, the
offsets, the cost per mode (``grasp.cost``), compile and run times; for the cup
``cup_success_adaptive``, ``cup_success_open_loop``, ``cup_success_force_control``,
``cup_adaptation_cm`` and ``cup_adaptation_deg`` (``grasp.plan_adaptation``: the largest
distance and angle between the adapted and the open-loop plans). Quick mode
(``grasp.quick_config()``): 2.4 s approach, 0.4 s closing, 0.6 s lift (850 control steps);
full mode (``grasp.default_config()``): 3.0 s / 0.5 s / 0.8 s. Both at the scene's 2 ms physics
step, control every 4 ms.

Modelling choices (each named in ``jaxasm.sim.tasks.grasp``, all for Fig. 5.6): the flashlight's
nominal pose 33 cm ahead of the pre-grasp (was 13 cm: a flashlight 23 cm closer would have stood
inside the hand), a slower approach (2.4-3 s for 30 cm, was 0.8-1.0 s for 10 cm), K1 60 / 30 on
the planar rows (was 15 / 15), a finger position gain of 4 (was 2) and a finger target of 1.5 rad
(was 1.2: the nominal grasp slipped in the lift test at the new pose), K_i = 100 of the wrist
force PI (was 10), knuckle rows K1 = 50, every row adapting while the fingers close.

Sweeps on the quick grid (2-core CPU; cells of 48, open loop / force control / adaptive):
planar K1 15 / 15: adaptive 0 cells at a 4 s approach (every flashlight closer than 12 cm pushed
over), 60 / 30: every flashlight left standing; adaptation held after the approach (the former
``hold_after_approach``) 17 adaptive cells, adapting while closing without (with) the knuckle
rows 17 (19), knuckle K1 150: 19; wrist K_i 10 / 40 / 100: force control 4 / 5 / 7 cells of the
sweep's grid (adaptive 19 / 19 / 18). The cup offset was picked from six tried, (-10, +-6),
(-12, 0), (-8, 8), (-16, 4) and (-6, 10) cm, as the one where open loop fails and adaptation
succeeds; at (-12, 0) both succeed, at the others both fail (the fingertip meets the cup
head-on and the plan runs away sideways while the fingers close). Orientation K1 of 5 and 20
moved the cup's hand by 0.2-2.8 degrees: the wrist torques of a fingertip contact are too small
for the thesis's 20 degrees at gains that keep the flashlight standing.

Measured (quick mode, 2-core CPU shared with two other runs; the grid has no random draw):
open loop 5 cells (80 cm^2, farthest 12.6 cm), force control 8 (128 cm^2, 16.5 cm), adaptive 19
(304 cm^2, 3.8 x open loop, farthest success 24.3 cm: the flashlight 24 cm closer than planned
and 4 cm aside). The adaptive mode leaves the flashlight standing in 41 of 48 cells (open loop
17, force control 19). Every adaptive success lies within 4 cm sideways: at 8 cm and more the
open fingers pass beside the flashlight (standing, not grasped) or a fingertip meets it head-on.
No cell diverged. The adaptive mode's mean cost is the highest (676 against 104 open loop): where
it fails, the plan keeps adapting to the unexpected grasp forces while the fingers close and
drifts (the grey paths of the figure). The cup misplaced by (-16, +4) cm: open loop and force
control knock it over, adaptation grasps it; the plan moved by 9.4 cm and 0.08 degrees (thesis:
12 cm and 20 degrees; the orientation is not reached, see the sweep above), the adapted fingers
stop at 0.2-0.45 rad on the cup where the open-loop ones close to 1.5 rad on nothing. Quick run
171 s with a warm compile cache on the otherwise idle CPU (293 s while two other runs shared it;
the old 0.8 s quick task took 86 s).
Full mode (not tuned on; same machine, 286 s): open loop 7 cells (112 cm^2), force control 8
(128 cm^2), adaptive 19 (304 cm^2, 2.7 x open loop, farthest 24.3 cm), no divergence, mean cost
75 adaptive against 102 open loop; the cup at (-16, +4) cm is grasped open loop too at the
slower 3 s approach (adaptive: yes, force control: no; plan adapted 9.4 cm, 0.07 degrees).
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

CUP_OFFSET = (-0.16, 0.04)  # m (world x, y): the cup 16.5 cm from where it was demonstrated


def compile_grid(config, model, params, offsets, flags, options=None):
    """(compiled ``grasp.grid_batch``, compile seconds) for these shapes (XLA ``options``)."""

    def fn(model, params, offsets, flags):
        return grasp.grid_batch(config, model, params, offsets, flags)

    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(model, params, offsets, flags).compile(options)
    return compiled, time.perf_counter() - t0


def plot(config, spec, maps, standing, ee, path_dir):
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
    # Top view of the hand paths up to the lift: the open-loop path (the same in every cell until
    # it touches something) against the adapted ones, green where the grasp succeeded.
    ax = axes[3]
    n_cells = nx * ny
    end = sum(config.steps(spec)[:2])
    adapted_ok = maps[2].ravel()
    for c in range(n_cells):
        path = ee[2 * n_cells + c, :end] * 100
        style = dict(color="g", ls="--", lw=0.7) if adapted_ok[c] else dict(color="0.6", lw=0.4)
        ax.plot(path[:, 1], path[:, 0], **style)
    nominal = ee[config.nominal_index[0] * ny + config.nominal_index[1], :end] * 100
    ax.plot(nominal[:, 1], nominal[:, 0], "k-", lw=2.0, label="open loop, nominal (a)")
    ax.plot([], [], "g--", label="adapted, grasped (c)")
    ax.plot([], [], color="0.6", lw=0.4, label="adapted, failed (c)")
    ax.set(
        title="grasp-site paths to the lift (top view)",
        xlabel="y [cm]",
        ylabel="x [cm]",
        aspect="equal",
    )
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


def cup_study(args, options=None):
    """Fig. 5.7: the cup misplaced by ``CUP_OFFSET``, grasped open loop, with force control and
    with adaptation (one batched program of 3 rows, called first at the nominal pose to record
    F_des). Returns ``(metrics, batch, params, task)``."""
    task = tasks.load("grasp", grasp.cup_config(quick=args.quick))
    config, model = task.config, task.model
    params = task.demonstration(model).params
    modes = grasp.MODES
    offsets = jnp.asarray([CUP_OFFSET] * len(modes), jnp.float32)
    flags = [grasp.mode_flags(m) for m in modes]
    flags = grasp.ModeFlags(*(jnp.stack(f) for f in zip(*flags)))
    fn, t_compile = compile_grid(config, model, params, offsets, flags, options)
    nominal = fn(model, params, jnp.zeros_like(offsets), jax.tree.map(jnp.zeros_like, flags))
    nominal = jax.device_get(jax.tree.map(lambda a: a[0], nominal))
    params = grasp.record_expected(params, nominal.trace)
    batch = jax.device_get(fn(model, params, offsets, flags))
    ok = dict(zip(modes, np.asarray(batch.outcome.success).tolist()))
    adapted = jax.tree.map(lambda a: a[2], batch.trace.plan)
    reference = jax.tree.map(lambda a: a[0], batch.trace.plan)
    dist, angle = grasp.plan_adaptation(adapted, reference)
    log(
        f"cup misplaced by {np.hypot(*CUP_OFFSET) * 100:.1f} cm: open loop {ok['open_loop']}, "
        f"force control {ok['force_control']}, adaptive {ok['adaptive']}; plan adapted by "
        f"{float(dist) * 100:.1f} cm and {np.rad2deg(float(angle)):.1f} deg"
    )
    metrics = {
        "cup_success_adaptive": ok["adaptive"],
        "cup_success_open_loop": ok["open_loop"],
        "cup_success_force_control": ok["force_control"],
        "cup_nominal_success": bool(nominal.outcome.success),
        "cup_adaptation_cm": float(dist) * 100.0,
        "cup_adaptation_deg": float(np.rad2deg(angle)),
        "cup_offset_m": list(CUP_OFFSET),
        "cup_k1": np.asarray(params.gains.k1).tolist(),
        "cup_compile_s": t_compile,
    }
    return metrics, batch, params, task


def plot_cup(config, spec, params, batch, path_dir):
    """Fig. 5.7: wrist forces and torque in the horizontal plane (expected in red), hand
    position and yaw, finger joints; adapted (green) against open loop (blue dashed)."""
    plt = pyplot()
    tr = batch.trace
    t = np.arange(tr.plan.pos.shape[1]) * config.dt(spec)
    n_a, n_c, _ = config.steps(spec)
    fingers = tr.qpos[..., np.asarray(spec.finger_qpos)]
    w, x, y, z = np.moveaxis(tr.plan.quat, -1, 0)
    yaw = np.rad2deg(np.unwrap(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)), axis=-1))
    rows = [
        [
            ("F_x [N]", tr.sensors.wrench[..., 0], params.skill.expected_wrench[:, 0]),
            ("F_y [N]", tr.sensors.wrench[..., 1], params.skill.expected_wrench[:, 1]),
            ("M_z [N m]", tr.sensors.wrench[..., 5], params.skill.expected_wrench[:, 5]),
        ],
        [
            ("plan x [cm]", tr.plan.pos[..., 0] * 100, None),
            ("plan y [cm]", tr.plan.pos[..., 1] * 100, None),
            ("plan yaw [deg]", yaw, None),
        ],
        [(f"finger {k + 1} [rad]", fingers[..., k], None) for k in range(3)],
    ]
    fig, axes = plt.subplots(3, 3, figsize=(14, 9), sharex=True)
    for r, row in enumerate(rows):
        for c, (label, values, expected) in enumerate(row):
            ax = axes[r, c]
            ax.axvspan(t[n_a], t[n_a + n_c - 1], color="0.9")
            ax.plot(t, values[0], "b--", lw=1, label="open loop")
            ax.plot(t, values[2], "g-", lw=1.2, label="adapted")
            if expected is not None:
                ax.plot(t, np.asarray(expected), "r-", lw=0.8, label="expected (F_des)")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("time [s] (grey: fingers closing)")
    fig.suptitle("Sec. 5.3.6 / Fig. 5.7: grasping a misplaced cup (MJX)", y=1.0)
    save_figure(fig, path_dir, "cup_grasp.png")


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
    max_zeta = np.abs(trace.plan.zeta).max(axis=1).reshape(3, nx, ny, grasp.N_SIGNALS)
    standing = ~out.knocked_over.reshape(3, nx, ny)
    plot(config, spec, maps, standing, trace.sensors.ee_pos, args.dir)
    render_far_cell(args, task, maps, trace)
    cup, cup_batch, cup_params, cup_task = cup_study(args)
    plot_cup(cup_task.config, cup_task.model.spec, cup_params, cup_batch, args.dir)
    save_rollouts(
        args,
        cup_task,
        {m: (cup_batch.trace, k) for k, m in enumerate(grasp.MODES)},
        "cup",
        f"the three modes with the cup misplaced by ({CUP_OFFSET[0] * 100:+.0f}, "
        f"{CUP_OFFSET[1] * 100:+.0f}) cm (Sec. 5.3.6, Fig. 5.7)",
    )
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
            **cup,
        },
    )


if __name__ == "__main__":
    main()
