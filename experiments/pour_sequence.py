"""Grasp, pour and place from four sequenced Cartesian DMPs in MJX (thesis Sec. 4.2, Figs. 4.4-4.6).

The arm + hand of ``models/arm7_hand.xml`` in ``models/pour_scene.xml``: a bottle on the table, a
cup beside it and an obstacle between them. Four DMPs, each learned from one synthetic
demonstration (minimum-jerk with a characteristic shape) and generalised to the scene:

1. grasp: from the pre-grasp to the bottle (goal set from the bottle's pose), then the fingers
   close with the position PD + knuckle-torque PI of Eq. (5.10). The bottle is grasped at its
   centre of mass and deep in the hand (``GRASP_OFFSET``): a fingertip pinch at its widest line
   lost a contact while turning back upright and the bottle pivoted out and fell;
2. pour: lift, carry over to the cup and tilt the bottle by 100 degrees (position DMP plus a
   quaternion DMP, Eq. 5.3). Its goal is set relative to the cup, and the cup is moved 0.3 s
   after the movement has started (goal change after onset, Sec. 4.2.3 / Fig. 4.6 second row);
   an obstacle on the way is avoided by the end-effector coupling term of Eq. (3.16)-(3.17)
   (beta = 20 / pi as in Sec. 4.2.3; gamma = 3000 with the decay length exp(-d / 0.2 m) of
   ``dmp.obstacle_coupling``; the 2.5 cm ball sits on the uncoupled path, clearance -0.4 cm in
   that plan; the coupled plan clears it by 1.6 cm, by 0.9 cm with the thesis's gamma = 1000);
3. upright: back to an upright pose above the place mark;
4. place and release: down to PLACE_GAP above the table, fingers open (the knuckle-torque
   integral is dropped at release) and the bottle drops onto the table and stands.

Each DMP starts from the position and velocity the previous one reached (Sec. 3.4). The plan is
integrated at 1 ms (the obstacle term turns the velocity quickly) and tracked at
4 ms by the velocity-based operational-space controller with inverse dynamics (Eq. 5.6-5.7,
quaternion orientation feedback) in MJX.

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
"""

from __future__ import annotations

from jaxasm.sim.xla_flags import enable_mjx_cpu_flags

enable_mjx_cpu_flags()  # before JAX creates its CPU backend (this experiment runs MJX)

import dataclasses  # noqa: E402
import functools  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import mjx  # noqa: E402

from experiments._common import log, parse_args, pyplot, save_figure, write_metrics  # noqa: E402
from jaxasm import dmp, sim  # noqa: E402
from jaxasm.sim import control, spatial  # noqa: E402

PLAN_DT = 0.001  # s, DMP integration step (the obstacle term needs dt <~ 1e-3)
N_SUB = 2  # physics steps (2 ms) per control step
# m, grasp site this far before the bottle's axis: the bottle sits deep in the hand, the proximal
# links straddle it and the distal links reach past its far side. With 6.5 cm (the flashlight's
# offset) only the fingertips touched the bottle near its widest line; turning back upright,
# finger 1 lost contact and the bottle pivoted out about the remaining two contacts and fell.
GRASP_OFFSET = 0.03
GRASP_ABOVE = 0.0  # m, grasp site above the bottle's centre (at the centre: no gravity torque
# on the grasp when the bottle is horizontal; 5 cm above, it slid out of the fingers while turning
# back upright)
POUR_TILT = np.deg2rad(100.0)
BOTTLE_HALF = 0.1
PLACE_GAP = 0.012  # m


@dataclasses.dataclass(frozen=True)
class Settings:
    """Durations (s) of the phases, the goal change and the obstacle coupling."""

    t_grasp: float = 1.0
    t_close: float = 0.5
    t_pour: float = 1.6
    t_hold: float = 0.4
    t_upright: float = 1.0
    t_place: float = 0.8
    t_release: float = 0.3
    goal_move_at: float = 0.3  # s after the pour DMP's onset
    cup_move: tuple = (-0.04, 0.05)  # m, cup displacement after onset
    gamma: float = 3000.0
    beta: float = 20.0 / np.pi
    length_scale: float = 0.2
    finger_close: float = 0.3  # rad, PD target a little past contact
    finger_torque: tuple = (0.15, 0.15, 0.3)  # N m, knuckle set points (f3 opposes f1 and f2)


def min_jerk(start, goal, n):
    t = np.linspace(0.0, 1.0, n)[:, None]
    return start + (goal - start) * (10 * t**3 - 15 * t**4 + 6 * t**5)


def demo_paths(n_grasp, n_pour, n_up, n_place):
    """Demonstrations in a canonical frame: (start, goal, positions [n, 3]) per DMP."""
    s = np.linspace(0.0, 1.0, n_pour)[:, None]
    grasp = min_jerk(np.zeros(3), np.array([0.1, 0.0, 0.0]), n_grasp)
    grasp[:, 2] += 0.02 * np.sin(np.pi * np.linspace(0, 1, n_grasp))  # slight arc over the table
    pour = min_jerk(np.zeros(3), np.array([-0.1, 0.2, 0.0]), n_pour)
    pour[:, 2] += 0.12 * np.sin(np.pi * s[:, 0]) ** 1.5  # lift, carry, lower onto the cup
    upright = min_jerk(np.zeros(3), np.array([0.1, -0.1, 0.05]), n_up)
    place = min_jerk(np.zeros(3), np.array([0.0, 0.0, -0.05]), n_place)
    return grasp, pour, upright, place


def avoid(pos, vel, phase, obstacles=(), gamma=1000.0, beta=20.0 / np.pi, length_scale=0.1):
    """Obstacle coupling of Eq. (3.16)-(3.17) for the end-effector plan (a static ``coupling``)."""
    del phase
    obs = jnp.asarray(obstacles, pos.dtype)
    return dmp.obstacle_coupling(pos, vel, obs, gamma=gamma, beta=beta, length_scale=length_scale)


def slerp_demo(q0, q1, n):
    """Minimum-jerk slerp from q0 to q1, [n, 4]."""
    t = np.linspace(0.0, 1.0, n)
    u = 10 * t**3 - 15 * t**4 + 6 * t**5
    dot = float(np.dot(q0, q1))
    if dot < 0:
        q1, dot = -q1, -dot
    ang = np.arccos(np.clip(dot, -1, 1))
    if ang < 1e-8:
        return np.tile(q0, (n, 1))
    return (np.sin((1 - u) * ang)[:, None] * q0 + np.sin(u * ang)[:, None] * q1) / np.sin(ang)


def axis_angle_quat(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


def qmul(a, b):
    return np.asarray(spatial.quat_mul(jnp.asarray(a), jnp.asarray(b)))


def plan(settings: Settings, p0, q0, bottle, cup, obstacle, obstacle_radius, place, couple=True):
    """The four-DMP plan at PLAN_DT: positions, velocities [T, 3], quats [T, 4], omega [T, 3]."""
    st = settings
    n = {
        k: int(round(getattr(st, f"t_{k}") / PLAN_DT))
        for k in ("grasp", "close", "pour", "hold", "upright", "place", "release")
    }
    demos = demo_paths(n["grasp"], n["pour"], n["upright"], n["place"])
    cfg = dmp.DMPConfig(3, n_basis=15)
    grasp_goal = bottle + np.array([-GRASP_OFFSET, 0.0, GRASP_ABOVE])
    # Pour: the bottle's top 4 cm above the cup rim, tilted towards the cup about the approach
    # axis (world x). Hand y (the bottle's axis) goes from +z to a = R_x(-tilt) z.
    tilt_q = axis_angle_quat([1.0, 0.0, 0.0], -POUR_TILT)
    axis = np.asarray(spatial.rotate(jnp.asarray(tilt_q), jnp.array([0.0, 0.0, 1.0])))

    def pour_goal(cup_pos):
        top = cup_pos + np.array([0.0, 0.0, 0.1 + 0.04])
        return top - np.array([GRASP_OFFSET, 0.0, 0.0]) - GRASP_ABOVE * axis

    moved_cup = cup + np.array([*st.cup_move, 0.0])
    # Upright above the place mark (the hand is GRASP_OFFSET before the bottle's axis).
    upright_goal = np.array([place[0] - GRASP_OFFSET, place[1], 0.2])
    # Released with the bottle's base PLACE_GAP above the table: the bottle slips ~5 mm along the
    # fingers while pouring, and pressing it into the table could knock it over; it drops the
    # remaining ~7 mm and stands.
    place_goal = np.array([*upright_goal[:2], BOTTLE_HALF + GRASP_ABOVE + PLACE_GAP])
    goals = [grasp_goal, pour_goal(cup), upright_goal, place_goal]
    lengths = [n["grasp"], n["pour"], n["upright"], n["place"]]
    holds = [n["close"], n["hold"], 0, n["release"]]
    coupling = None
    if couple:
        coupling = functools.partial(
            avoid,
            obstacles=(tuple(float(v) for v in obstacle),),
            gamma=st.gamma,
            beta=st.beta,
            length_scale=st.length_scale,
        )
    q_pour = qmul(tilt_q, q0)
    quat_goals = [q0, q_pour, q0, q0]
    qcfg = dmp.DMPConfig(3, n_basis=10)
    pos, vel, quats, omegas, seg = [], [], [], [], []
    state, q_state = None, np.asarray(q0)
    omega_prev = np.zeros(3)
    for k, (demo, goal, n_move, n_hold) in enumerate(zip(demos, goals, lengths, holds)):
        params = dmp.fit(cfg, demo, PLAN_DT)
        start = np.asarray(p0 if state is None else state.pos)
        params = params._replace(start=jnp.asarray(start), goal=jnp.asarray(goal, jnp.float32))
        first = None if state is None else dmp.continue_state(cfg, params, state)
        steps = n_move + n_hold
        schedule = np.tile(goal, (steps, 1)).astype(np.float32)
        if k == 1:  # the cup moves after the pour DMP has started
            schedule[int(round(st.goal_move_at / PLAN_DT)) :] = pour_goal(moved_cup)
        traj, state = dmp.rollout(
            cfg,
            params,
            steps,
            PLAN_DT,
            goal_schedule=jnp.asarray(schedule),
            coupling=coupling if k == 1 else None,
            state=first,
            return_state=True,
        )
        pos.append(np.asarray(traj.pos))
        vel.append(np.asarray(traj.vel))
        qdemo = slerp_demo(np.asarray(q_state), quat_goals[k], n_move)
        qparams = dmp.fit_quaternion(qcfg, jnp.asarray(qdemo, jnp.float32), PLAN_DT)
        qtraj = dmp.rollout_quaternion(
            qcfg, qparams, steps, PLAN_DT, init_omega=jnp.asarray(omega_prev, jnp.float32)
        )
        quats.append(np.asarray(qtraj.quat))
        omegas.append(np.asarray(qtraj.omega))
        q_state, omega_prev = quats[-1][-1], omegas[-1][-1]
        seg.append(np.full(steps, k))
    return {
        "pos": np.concatenate(pos),
        "vel": np.concatenate(vel),
        "quat": np.concatenate(quats),
        "omega": np.concatenate(omegas),
        "segment": np.concatenate(seg),
        "moved_pour_goal": pour_goal(moved_cup),
        "goals": goals,
        "n": n,
    }


def finger_schedule(settings: Settings, n_total, n):
    """Proximal finger targets and knuckle-torque set points per plan step."""
    close_at = n["grasp"]
    release_at = n_total - n["release"]
    q = np.zeros((n_total, 3), np.float32)
    q[close_at:release_at] = settings.finger_close
    tau = np.zeros((n_total, 3), np.float32)
    tau[close_at:release_at] = settings.finger_torque
    return q, tau


def execute(spec, mj_model, reference, fingers, torque_des, dt):
    """Track the reference in MJX.

    Returns per control step: ee position [T, 3], bottle position [T, 3] and quaternion [T, 4],
    ``diverged`` [T] and the fingertip/palm pad pressures [T, 4] (N).
    """
    model = mjx.put_model(mj_model)
    d = mujoco.MjData(mj_model)
    mujoco.mj_resetDataKeyframe(mj_model, d, spec.home_key)
    mujoco.mj_forward(mj_model, d)
    data0 = mjx.put_data(mj_model, d)

    def run(model, data0, pos, vel, quat, omega, fingers, torque_des):
        state = sim.SimState(data0, jnp.zeros((), bool))
        arm = control.init_arm_control(spec, data0)
        q_post = data0.qpos[np.asarray(spec.arm_qpos)]
        gains = control.default_arm_gains()
        fgains = control.default_finger_gains()

        def body(carry, inp):
            state, arm, integral = carry
            p, v, q, w, f, tq = inp
            data = state.data
            sens = sim.read_sensors(spec, model, data)
            ref = control.ArmReference(p, v, q, w)
            tau, arm = control.arm_position_torque(spec, model, data, ref, q_post, gains, arm, dt)
            zeros = jnp.zeros(3)
            # Releasing (set point 0) drops the knuckle-torque integral: wound up while holding,
            # it kept the thumb squeezing for ~0.5 s after the fingers were told to open.
            integral = jnp.where(tq > 0, integral, 0.0)
            tf, ts, integral = control.finger_torque(
                spec,
                model,
                data,
                f,
                zeros,
                tq,
                jnp.zeros(()),
                fgains,
                integral,
                dt,
                sens.finger_torque,
            )
            ctrl = control.compose_ctrl(spec, data.ctrl, tau, tf, ts)
            state = sim.step(spec, model, state, ctrl, N_SUB)
            out = (
                sens.ee_pos,
                sens.object_pos[0],
                sens.object_quat[0],
                state.diverged,
                sens.finger_pressure,
            )
            return (state, arm, integral), out

        carry = (state, arm, jnp.zeros(3))
        inputs = (pos, vel, quat, omega, fingers, torque_des)
        return jax.lax.scan(body, carry, inputs)[1]

    args = (
        model,
        data0,
        *(
            jnp.asarray(a, jnp.float32)
            for a in (
                reference["pos"],
                reference["vel"],
                reference["quat"],
                reference["omega"],
                fingers,
                torque_des,
            )
        ),
    )
    # Optimisation level 0 compiles ~3x faster; the run is short, so it is the better trade.
    compiled = jax.jit(run).lower(*args).compile({"xla_backend_optimization_level": 0})
    return jax.device_get(compiled(*args))


def clearance(path, obstacle, radius):
    return float(np.min(np.linalg.norm(path - obstacle[None], axis=1)) - radius)


def tilt_of(quat):
    """Angle between the body z axis and the world z axis, per row of quat [T, 4]."""
    w, x, y, z = quat.T
    return np.arccos(np.clip(1 - 2 * (x * x + y * y), -1.0, 1.0))


def main(argv=None):
    args = parse_args("pour_sequence", __doc__.splitlines()[0], argv)
    settings = Settings()
    spec, mj_model = sim.load_scene("pour")
    d = mujoco.MjData(mj_model)
    mujoco.mj_resetDataKeyframe(mj_model, d, spec.home_key)
    mujoco.mj_forward(mj_model, d)
    p0 = d.site_xpos[spec.grasp_site].copy()
    q0 = np.zeros(4)
    mujoco.mju_mat2Quat(q0, d.site_xmat[spec.grasp_site])
    bottle = d.xpos[spec.object_body[0]].copy()
    cup = d.site_xpos[mj_model.site("cup_rim").id].copy() - np.array([0.0, 0.0, 0.1])
    sid = mj_model.site("obstacle").id
    obstacle, radius = d.site_xpos[sid].copy(), float(mj_model.site_size[sid, 0])
    place = d.site_xpos[mj_model.site("place").id].copy()

    log("planning four sequenced DMPs (with and without the obstacle coupling)")
    ref = plan(settings, p0, q0, bottle, cup, obstacle, radius, place)
    ref_free = plan(settings, p0, q0, bottle, cup, obstacle, radius, place, couple=False)
    dt = N_SUB * spec.timestep
    stride = int(round(dt / PLAN_DT))
    control_ref = {k: ref[k][::stride] for k in ("pos", "vel", "quat", "omega", "segment")}
    n_total = len(ref["pos"])
    fingers, torque_des = finger_schedule(settings, n_total, ref["n"])
    fingers, torque_des = fingers[::stride], torque_des[::stride]
    log(f"executing {len(control_ref['pos'])} control steps of {dt * 1e3:.0f} ms in MJX")
    ee, bottle_pos, bottle_quat, diverged, pressure = execute(
        spec, mj_model, control_ref, fingers, torque_des, dt
    )

    seg = control_ref["segment"]
    end_pour = np.nonzero(seg == 1)[0][-1]
    pour_steps = np.nonzero(seg == 1)[0]
    goal_error = float(np.linalg.norm(ee[end_pour] - ref["moved_pour_goal"]))
    plan_goal_error = float(
        np.linalg.norm(ref["pos"][np.nonzero(ref["segment"] == 1)[0][-1]] - ref["moved_pour_goal"])
    )
    min_clear = clearance(ee, obstacle, radius)
    plan_clear = clearance(ref["pos"], obstacle, radius)
    free_clear = clearance(ref_free["pos"], obstacle, radius)
    tilt = tilt_of(bottle_quat)
    lift = float(bottle_pos[pour_steps, 2].max() - bottle[2])
    end_up = np.nonzero(seg == 2)[0][-1]
    held = float(np.linalg.norm(bottle_pos[end_up] - ee[end_up]))
    final_tilt = float(tilt[-1])
    place_error = float(np.linalg.norm(bottle_pos[-1, :2] - place[:2]))
    final_pressure = float(pressure[-1].max())
    checks = {
        "lifted": lift >= 0.05,
        "poured": float(tilt[pour_steps].max()) >= np.deg2rad(80.0),
        "held_after_pour": held < 0.12,
        "placed_upright": final_tilt < 0.2 and abs(bottle_pos[-1, 2] - BOTTLE_HALF) < 0.02,
        "placed_near_mark": place_error < 0.05,
        # Standing on the table by itself: no pad pressure and the base on the table (held in
        # the fingers, it would hang PLACE_GAP minus the slip above it).
        "released": final_pressure < 0.05 and abs(bottle_pos[-1, 2] - BOTTLE_HALF) < 0.003,
        "goal_reached": goal_error < 0.03,
        "obstacle_cleared": min_clear > 0.0,
        "no_divergence": not bool(diverged.any()),
    }
    success = all(checks.values())
    for k, v in checks.items():
        log(f"  {k}: {v}")
    log(
        f"goal error {goal_error * 100:.1f} cm (plan {plan_goal_error * 100:.2f} cm), "
        f"clearance {min_clear * 100:.1f} cm (plan {plan_clear * 100:.1f} cm, "
        f"without coupling {free_clear * 100:.1f} cm), lift {lift * 100:.1f} cm, "
        f"max tilt {np.rad2deg(tilt.max()):.0f} deg, final tilt {np.rad2deg(final_tilt):.1f} deg"
    )
    log(f"success: {success}")

    plt = pyplot()
    fig = plt.figure(figsize=(12, 5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax.plot(*ref_free["pos"].T, "k:", label="plan without coupling")
    ax.plot(*ref["pos"].T, "b--", label="plan (coupled, goal moved)")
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
    for g in (*ref["goals"], ref["moved_pour_goal"]):
        ax.scatter(*g, color="k", s=12)
    ax.set(xlabel="x [m]", ylabel="y [m]", zlabel="z [m]", title="end-effector paths")
    ax.legend(fontsize=7)
    ax2 = fig.add_subplot(1, 2, 2)
    t = np.arange(len(ee)) * dt
    ax2.plot(t, np.linalg.norm(ee - control_ref["pos"], axis=1) * 100, label="tracking error [cm]")
    ax2.plot(t, np.rad2deg(tilt) / 10, label="bottle tilt [10 deg]")
    ax2.plot(t, (bottle_pos[:, 2] - bottle[2]) * 100, label="bottle lift [cm]")
    for k in range(1, 4):
        ax2.axvline(t[np.nonzero(seg == k)[0][0]], color="gray", ls="--", lw=0.8)
    ax2.set(xlabel="t [s]", title="grasp | pour | upright | place")
    ax2.legend(fontsize=8)
    fig.suptitle("Sec. 4.2: grasp, pour and place from four sequenced DMPs")
    save_figure(fig, args.dir, "pour_sequence.png")

    write_metrics(
        args.dir,
        {
            "success": success,
            "goal_error": goal_error,
            "min_clearance": min_clear,
            "plan_goal_error": plan_goal_error,
            "plan_min_clearance": plan_clear,
            "min_clearance_without_coupling": free_clear,
            "bottle_lift": lift,
            "bottle_max_tilt": float(tilt[pour_steps].max()),
            "bottle_final_tilt": final_tilt,
            "place_error": place_error,
            "final_bottle_height": float(bottle_pos[-1, 2]),
            "final_pad_pressure": final_pressure,
            "checks": checks,
            "control_dt": dt,
            "plan_dt": PLAN_DT,
        },
    )


if __name__ == "__main__":
    main()
