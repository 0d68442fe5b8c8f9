"""Grasp, pour and place from four sequenced Cartesian DMPs in MJX (thesis Sec. 4.2, Figs. 4.4-4.6).

The arm + hand of ``models/arm7_hand.xml`` in ``models/pour_scene.xml``: a bottle on the table, a
cup beside it and an obstacle between them (cup and obstacle are sites or static bodies; the pour
and the avoidance act on the plan). Four DMPs, each learned from one synthetic demonstration
(minimum-jerk with a characteristic shape, ``demonstration``) and generalised to the scene:

1. grasp: from the pre-grasp to the bottle (goal set from the bottle's pose), then the fingers
   close with the position PD + knuckle-torque PI of Eq. (5.10). The bottle is grasped at its
   centre of mass and deep in the hand (``PourConfig.grasp_offset``): a fingertip pinch at its
   widest line lost a contact while turning back upright and the bottle pivoted out and fell;
2. pour: lift, carry over to the cup and tilt the bottle by 100 degrees (position DMP plus a
   quaternion DMP, Eq. 5.3). Its goal is set relative to the cup, and the cup is moved 0.3 s
   after the movement has started (goal change after onset, Sec. 4.2.3 / Fig. 4.6 second row;
   the cup body stays where it is, only the goal the pour DMP is given moves with it);
   an obstacle on the way is avoided by the end-effector coupling term of Eq. (3.16)-(3.17)
   (beta = 20 / pi as in Sec. 4.2.3; gamma = 3000 with the decay length exp(-d / 0.2 m) of
   ``dmp.obstacle_coupling``; the 2.5 cm ball sits on the uncoupled path, clearance -0.4 cm in
   that plan; the coupled plan clears it by 1.6 cm, by 0.9 cm with the thesis's gamma = 1000);
3. upright: back to an upright pose above the place mark;
4. place and release: down to ``place_gap`` above the table, fingers open (the knuckle-torque
   integral is dropped at release, ``ControllerConfig(release=True)``: wound up while holding, it
   kept the thumb squeezing for ~0.5 s after the fingers were told to open) and the bottle drops
   onto the table and stands.

Each DMP starts from the position and velocity the previous one reached (Sec. 3.4). The plan is
integrated at ``plan_dt`` = 1 ms (the obstacle term turns the velocity quickly) and tracked every
``n_substeps`` physics steps (4 ms) by the velocity-based operational-space controller with
inverse dynamics (Eq. 5.6-5.7, quaternion orientation feedback), through
``jaxasm.sim.controller.controller_step``.

Protocol (``jaxasm.sim.tasks``):

* ``params`` is a ``PourPolicy``: the four position DMPs and four orientation DMPs (stacked
  along a leading axis of 4) and the finger closing target and knuckle-torque set points. The
  rollout integrates the plan from them (``reference``: sequencing, the goal moved after onset,
  the obstacle coupling) and tracks it (``track``), so PI² may perturb any DMP weight.
* ``reset``: the home keyframe (the pre-grasp, bottle settled upright), no noise: the thesis's
  scene is fixed and the plan's goals are in the policy.
* ``cost`` [T]: an obstacle penalty per control step, ``clearance_weight * max(0,
  clearance_margin - d_t)^2`` with d_t the hand's distance to the obstacle's surface, plus at
  the last step ``goal_weight * goal_error^2 + failure_cost * (failed checks / number of
  checks)`` (the checks of ``PourOutcome``).
* ``outcome``: ``PourOutcome``, ``success`` when every check holds: the bottle lifted (>= 5 cm),
  tilted past 80 degrees over the cup, still in the hand after the pour, placed upright (tilt <
  0.2 rad) near the place mark and released (standing on the table, no fingertip or palm
  pressure); the pour goal reached within 3 cm; the obstacle cleared; no divergence.
"""

from __future__ import annotations

import dataclasses
import functools
import sys
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from jaxasm import dmp
from jaxasm.geometry import mat_to_quat, min_jerk, min_jerk_path, tilt
from jaxasm.sim import control, env, spatial
from jaxasm.sim.controller import (
    Command,
    ControllerConfig,
    FingerReference,
    controller_step,
    default_gains,
    init_controller,
)
from jaxasm.sim.env import SimState, home_mj_data
from jaxasm.sim.scene import SceneSpec, load_scene
from jaxasm.sim.sensors import read_sensors
from jaxasm.sim.tasks.base import Demonstration, Trace, register

SEGMENTS = ("grasp", "pour", "upright", "place")
CHECKS = (
    "lifted",
    "poured",
    "held_after_pour",
    "placed_upright",
    "placed_near_mark",
    "released",
    "goal_reached",
    "obstacle_cleared",
    "no_divergence",
)


@dataclasses.dataclass(frozen=True)
class PourConfig:
    """Static settings of the pour (hashable). Durations in s, lengths in m, angles in rad.

    Attributes:
        t_grasp, t_close, t_pour, t_hold, t_upright, t_place, t_release: phase durations: each
            DMP's movement (t_grasp, t_pour, t_upright, t_place) and the time it then holds its
            goal (t_close: fingers closing; t_hold: pouring; t_release: fingers opening).
        goal_move_at: s after the pour DMP's onset at which the cup (its goal) moves.
        cup_move: (dx, dy) cup displacement after onset.
        gamma, beta, length_scale: obstacle coupling of Eq. (3.16)-(3.17) on the pour DMP.
        couple: apply the obstacle coupling (False: the uncoupled plan of the comparison).
        finger_close: proximal finger PD target while holding, a little past contact.
        finger_torque: (f1, f2, f3) knuckle-torque set points while holding (f3 opposes f1, f2).
        grasp_offset: grasp site this far before the bottle's axis: the bottle sits deep in the
            hand, the proximal links straddle it and the distal links reach past its far side.
            With 6.5 cm (the flashlight's offset) only the fingertips touched the bottle near its
            widest line; turning back upright, finger 1 lost contact and the bottle pivoted out
            about the remaining two contacts and fell.
        grasp_above: grasp site above the bottle's centre (at the centre: no gravity torque on
            the grasp when the bottle is horizontal; 5 cm above, it slid out of the fingers while
            turning back upright).
        pour_tilt: bottle tilt towards the cup about the approach axis (world x).
        pour_above: hand (at the bottle's centre) this far above the cup rim at the pour goal.
        bottle_half: bottle half height.
        place_gap: released with the bottle's base this far above the table: the bottle slips
            ~5 mm along the fingers while pouring, and pressing it into the table could knock it
            over; it drops the remaining ~7 mm and stands.
        upright_height: hand height above the place mark at the end of the upright DMP.
        plan_dt: DMP integration step (the obstacle term needs dt <~ 1e-3).
        n_substeps: physics steps per control step (control period ``n_substeps * timestep``).
        n_basis, n_basis_orientation: basis functions of the position and orientation DMPs.
        min_lift, min_pour_tilt, max_held, max_final_tilt, height_tolerance, place_radius,
        max_pressure, rest_tolerance, goal_tolerance: thresholds of the checks (``outcome``).
        clearance_margin, clearance_weight, goal_weight, failure_cost: the cost (module doc).
    """

    t_grasp: float = 1.0
    t_close: float = 0.5
    t_pour: float = 1.6
    t_hold: float = 0.4
    t_upright: float = 1.0
    t_place: float = 0.8
    t_release: float = 0.3
    goal_move_at: float = 0.3
    cup_move: tuple = (-0.04, 0.05)
    gamma: float = 3000.0
    beta: float = 20.0 / np.pi
    length_scale: float = 0.2
    couple: bool = True
    finger_close: float = 0.3
    finger_torque: tuple = (0.15, 0.15, 0.3)
    grasp_offset: float = 0.03
    grasp_above: float = 0.0
    pour_tilt: float = float(np.deg2rad(100.0))
    pour_above: float = 0.04
    bottle_half: float = 0.1
    place_gap: float = 0.012
    upright_height: float = 0.2
    plan_dt: float = 0.001
    n_substeps: int = 2
    n_basis: int = 15
    n_basis_orientation: int = 10
    min_lift: float = 0.05
    min_pour_tilt: float = float(np.deg2rad(80.0))
    max_held: float = 0.12
    max_final_tilt: float = 0.2
    height_tolerance: float = 0.02
    place_radius: float = 0.05
    max_pressure: float = 0.05
    rest_tolerance: float = 0.003
    goal_tolerance: float = 0.03
    clearance_margin: float = 0.01
    clearance_weight: float = 1e4
    goal_weight: float = 1e3
    failure_cost: float = 10.0

    def __post_init__(self):
        if self.plan_dt <= 0 or self.n_substeps < 1:
            raise ValueError("plan_dt must be positive and n_substeps >= 1")
        moves = [self.t_grasp, self.t_pour, self.t_upright, self.t_place]
        if min(moves) < 3 * self.plan_dt or min(self.t_close, self.t_hold, self.t_release) < 0:
            raise ValueError("each DMP needs >= 3 plan steps and holds must be >= 0")
        if not 0 <= self.goal_move_at < self.t_pour + self.t_hold:
            raise ValueError("goal_move_at must fall inside the pour segment")
        if len(self.cup_move) != 2 or len(self.finger_torque) != 3:
            raise ValueError("cup_move is (dx, dy) and finger_torque (f1, f2, f3)")

    def steps(self, name: str) -> int:
        """Plan steps of phase ``name`` (``"grasp"``, ``"close"``, ...)."""
        return int(round(getattr(self, f"t_{name}") / self.plan_dt))

    def segment_steps(self) -> tuple[tuple[int, int], ...]:
        """(movement, hold) plan steps of each DMP, in ``SEGMENTS`` order."""
        holds = ("close", "hold", None, "release")
        return tuple(
            (self.steps(m), 0 if h is None else self.steps(h)) for m, h in zip(SEGMENTS, holds)
        )


def default_config() -> PourConfig:
    """The experiment's settings (``PourConfig()``)."""
    return PourConfig()


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PourModel:
    """The pour scene: static ids, the ``mjx.Model`` and the scene's points at home.

    Attributes:
        spec: ``SceneSpec`` (static).
        stride: plan steps per control step (static).
        mjx: ``mjx.Model``.
        hand_pos: [3] grasp-site position at home; hand_quat: [4] its orientation.
        bottle: [3] bottle centre at home.
        cup_rim: [3] centre of the cup's rim.
        obstacle: [3] obstacle centre; obstacle_radius: [] its radius.
        place: [3] place mark.
    """

    spec: SceneSpec = dataclasses.field(metadata=dict(static=True))
    stride: int = dataclasses.field(metadata=dict(static=True))
    mjx: mjx.Model
    hand_pos: jax.Array
    hand_quat: jax.Array
    bottle: jax.Array
    cup_rim: jax.Array
    obstacle: jax.Array
    obstacle_radius: jax.Array
    place: jax.Array


def load(config: PourConfig):
    """``(mj_model, PourModel)``; the scene's points from native forward kinematics at home."""
    spec, mj_model = load_scene("pour")
    stride = config.n_substeps * spec.timestep / config.plan_dt
    if abs(stride - round(stride)) > 1e-9:
        raise ValueError(f"the control period must be a multiple of plan_dt ({config.plan_dt})")
    stride = int(round(stride))
    n_total = sum(m + h for m, h in config.segment_steps())
    if n_total % stride:
        raise ValueError(
            f"the plan's {n_total} steps must fill whole control steps of {stride} plan steps"
        )
    d = home_mj_data(spec, mj_model)
    obstacle = mj_model.site("obstacle").id
    array = functools.partial(jnp.asarray, dtype=float)  # float32 unless x64 is on
    model = PourModel(
        spec=spec,
        stride=stride,
        mjx=env.put_model(mj_model),
        hand_pos=array(d.site_xpos[spec.grasp_site]),
        hand_quat=mat_to_quat(array(d.site_xmat[spec.grasp_site].reshape(3, 3))),
        bottle=array(d.xpos[spec.object_body[0]]),
        cup_rim=array(d.site_xpos[mj_model.site("cup_rim").id]),
        obstacle=array(d.site_xpos[obstacle]),
        obstacle_radius=array(mj_model.site_size[obstacle, 0]),
        place=array(d.site_xpos[mj_model.site("place").id]),
    )
    return mj_model, model


def reset(config: PourConfig, model: PourModel, key: jax.Array) -> SimState:
    """The home keyframe at rest (no noise; ``key`` is unused, kept for the protocol)."""
    del config
    return env.reset(model.spec, model.mjx, key)


class PourPolicy(NamedTuple):
    """What a pour rollout executes (a pytree).

    Attributes:
        position: ``DMPParams`` of the four grasp-site DMPs, leaves stacked on a leading axis of
            4 (``SEGMENTS`` order): weights [4, 3, n_basis], start [4, 3], goal [4, 3], tau [4].
            ``start[0]`` is the hand at home; ``start[k > 0]`` is replaced by where DMP k - 1
            ended (Sec. 3.4). ``goal[1]`` is the pour goal for the cup before it moves.
        orientation: ``QuatDMPParams`` of the four hand-orientation DMPs (Eq. 5.3), stacked the
            same way: weights [4, 3, n_basis_orientation], start, goal [4, 4], tau [4].
        finger_close: [] proximal finger target while holding (rad).
        finger_torque: [3] knuckle-torque set points while holding (N m).
    """

    position: dmp.DMPParams
    orientation: dmp.QuatDMPParams
    finger_close: jax.Array
    finger_torque: jax.Array


class PourReference(NamedTuple):
    """The plan, per control step (leading [T]; ``Trace.plan``).

    Attributes:
        pos, vel: [T, 3] grasp-site reference tracked at step t (Eq. 5.6-5.7).
        quat: [T, 4], omega: [T, 3] hand orientation reference (world-frame omega).
        goal: [T, 3] raw goal of the active DMP (the pour goal moves with the cup).
        fingers: [T, 3] proximal finger targets; finger_torque: [T, 3] knuckle set points.
        path: [T, stride, 3] the position plan at ``plan_dt`` (``path[:, 0] == pos``).
    """

    pos: jax.Array
    vel: jax.Array
    quat: jax.Array
    omega: jax.Array
    goal: jax.Array
    fingers: jax.Array
    finger_torque: jax.Array
    path: jax.Array


class PourWorld(NamedTuple):
    """Ground truth per control step (``Trace.world``): bottle_pos [T, 3], bottle_quat [T, 4]."""

    bottle_pos: jax.Array
    bottle_quat: jax.Array


class PourOutcome(NamedTuple):
    """Figures of one pour (lengths in m, angles in rad); ``success`` is every check at once.

    Attributes:
        success: [] bool.
        goal_error: hand at the end of the pour DMP minus the goal moved after onset (executed).
        min_clearance: smallest distance from the executed hand path to the obstacle's surface.
        plan_goal_error, plan_min_clearance: the same for the plan (at ``plan_dt``).
        bottle_lift: highest bottle centre during the pour above its height at home.
        bottle_max_tilt: largest bottle tilt during the pour; bottle_final_tilt: at the end.
        held_distance: bottle centre to hand at the end of the upright DMP.
        place_error: final bottle (x, y) distance to the place mark.
        final_bottle_height: final bottle centre height; final_pad_pressure: largest pad
            pressure at the end (N).
        lifted ... no_divergence: [] bool, the checks (``CHECKS``, see the module doc).
    """

    success: jax.Array
    goal_error: jax.Array
    min_clearance: jax.Array
    plan_goal_error: jax.Array
    plan_min_clearance: jax.Array
    bottle_lift: jax.Array
    bottle_max_tilt: jax.Array
    bottle_final_tilt: jax.Array
    held_distance: jax.Array
    place_error: jax.Array
    final_bottle_height: jax.Array
    final_pad_pressure: jax.Array
    lifted: jax.Array
    poured: jax.Array
    held_after_pour: jax.Array
    placed_upright: jax.Array
    placed_near_mark: jax.Array
    released: jax.Array
    goal_reached: jax.Array
    obstacle_cleared: jax.Array
    no_divergence: jax.Array


def controller_config(config: PourConfig) -> ControllerConfig:
    """Cartesian arm, knuckle-torque PI whose integral is dropped at release."""
    return ControllerConfig(arm="cartesian", release=True, n_substeps=config.n_substeps)


def dmp_configs(config: PourConfig) -> tuple[dmp.DMPConfig, dmp.DMPConfig]:
    """(position, orientation) ``DMPConfig``s."""
    return dmp.DMPConfig(3, n_basis=config.n_basis), dmp.DMPConfig(
        3, n_basis=config.n_basis_orientation
    )


def segments(config: PourConfig, stride: int = 1) -> np.ndarray:
    """[N / stride] index of the active DMP (``SEGMENTS``) per plan step (or control step)."""
    labels = [np.full(m + h, k) for k, (m, h) in enumerate(config.segment_steps())]
    return np.concatenate(labels)[::stride]


def cup_shift(config: PourConfig) -> jax.Array:
    """[3] displacement of the cup (and so of the pour goal) after onset."""
    return jnp.asarray([*config.cup_move, 0.0], float)


def obstacle_avoidance(pos, vel, phase, obstacle, gamma, beta, length_scale):
    """Coupling term of Eq. (3.16)-(3.17) for the end-effector plan (``dmp.rollout`` coupling)."""
    del phase
    return dmp.obstacle_coupling(
        pos, vel, obstacle[None], gamma=gamma, beta=beta, length_scale=length_scale
    )


def plan(config: PourConfig, model: PourModel, params: PourPolicy, couple: bool | None = None):
    """The four sequenced DMPs at ``plan_dt``: ``(pos, vel [N, 3], quat [N, 4], omega [N, 3],
    goal [N, 3])``, pure (jit it with ``config`` and ``couple`` static).

    Position DMP k starts from the position and velocity DMP k - 1 reached (Sec. 3.4); the pour
    DMP's goal moves by ``cup_shift`` ``goal_move_at`` s after its onset and it carries the
    obstacle coupling (``couple``, default ``config.couple``). Orientation DMP k starts at its own
    ``start`` with the angular velocity orientation DMP k - 1 ended with.
    """
    couple = config.couple if couple is None else couple
    cfg, qcfg = dmp_configs(config)
    coupling = None
    if couple:
        coupling = functools.partial(
            obstacle_avoidance,
            obstacle=model.obstacle,
            gamma=config.gamma,
            beta=config.beta,
            length_scale=config.length_scale,
        )
    move_at = int(round(config.goal_move_at / config.plan_dt))
    pieces, state, omega = [], None, None
    for k, (n_move, n_hold) in enumerate(config.segment_steps()):
        steps = n_move + n_hold
        p = jax.tree.map(lambda x, k=k: x[k], params.position)
        first = None
        if state is not None:
            p = p._replace(start=state.pos)
            first = dmp.continue_state(cfg, p, state)
        goal = jnp.broadcast_to(p.goal, (steps, 3))
        if k == 1:  # the cup moves after the pour DMP has started
            moved = (jnp.arange(steps) >= move_at)[:, None]
            goal = jnp.where(moved, (p.goal + cup_shift(config))[None], goal)
        traj, state = dmp.rollout(
            cfg,
            p,
            steps,
            config.plan_dt,
            goal_schedule=goal if k == 1 else None,
            coupling=coupling if k == 1 else None,
            state=first,
            return_state=True,
        )
        q = jax.tree.map(lambda x, k=k: x[k], params.orientation)
        qtraj = dmp.rollout_quaternion(qcfg, q, steps, config.plan_dt, init_omega=omega)
        omega = qtraj.omega[-1]
        pieces.append((traj.pos, traj.vel, qtraj.quat, qtraj.omega, goal))
    return tuple(jnp.concatenate(x) for x in zip(*pieces))


def reference(config: PourConfig, model: PourModel, params: PourPolicy, couple=None):
    """``PourReference`` per control step: the plan sampled every ``model.stride`` plan steps
    and the finger schedule (closed from the end of the grasp DMP until the release)."""
    pos, vel, quat, omega, goal = plan(config, model, params, couple)
    s = model.stride
    n_total = pos.shape[0]
    close_at = config.steps("grasp")
    release_at = n_total - config.steps("release")
    t = np.arange(0, n_total, s)
    closed = jnp.asarray((t >= close_at) & (t < release_at))[:, None]
    zero = jnp.zeros((), pos.dtype)
    return PourReference(
        pos=pos[::s],
        vel=vel[::s],
        quat=quat[::s],
        omega=omega[::s],
        goal=goal[::s],
        fingers=jnp.where(closed, jnp.broadcast_to(params.finger_close, (1, 3)), zero),
        finger_torque=jnp.where(closed, params.finger_torque[None], zero),
        path=pos.reshape(-1, s, 3),
    )


def track(config: PourConfig, model: PourModel, state: SimState, ref: PourReference) -> Trace:
    """Track ``ref`` from ``state``: one ``controller_step`` per control step (Eq. 5.6-5.10).

    Row t of the trace holds the sensors and bottle pose read before command t; ``valid[t]``
    is False once the step t diverged.
    """
    spec, mx = model.spec, model.mjx
    ctrl_cfg = controller_config(config)
    gains = default_gains(state.data.qpos.dtype)
    q_post = state.data.qpos[np.asarray(spec.arm_qpos)]

    def body(carry, inp):
        sim_state, ctrl_state = carry
        p, v, q, w, f, tq = inp
        sens = read_sensors(spec, mx, sim_state.data)
        command = Command(
            arm=control.ArmReference(p, v, q, w),
            q_post=q_post,
            fingers=FingerReference(f, torque=tq),
        )
        sim_state, ctrl_state, _ = controller_step(
            spec, ctrl_cfg, mx, sim_state, ctrl_state, command, gains, sensors=sens
        )
        world = PourWorld(sens.object_pos[0], sens.object_quat[0])
        return (sim_state, ctrl_state), (world, sens, ~sim_state.diverged, sim_state.data.qpos)

    carry = (state, init_controller(spec, state.data))
    inputs = (ref.pos, ref.vel, ref.quat, ref.omega, ref.fingers, ref.finger_torque)
    (final, _), (world, sens, valid, qpos) = jax.lax.scan(body, carry, inputs)
    return Trace(ref, world, sens, valid, final.diverged, qpos)


def rollout(config: PourConfig, model: PourModel, state: SimState, params: PourPolicy) -> Trace:
    """Plan the four DMPs of ``params`` and track them from ``state`` (pure; jit and vmap it).

    On CPU, compiling with ``{"xla_backend_optimization_level": 0}`` is ~3x faster and the run
    is short, so it is the better trade for one rollout.
    """
    return track(config, model, state, reference(config, model, params))


def clearance(path: jax.Array, model: PourModel) -> jax.Array:
    """[...] distance of points ``path`` [..., 3] to the obstacle's surface (> 0: outside)."""
    path = jnp.asarray(path)
    offset = path - jnp.broadcast_to(model.obstacle, path.shape)
    return jnp.linalg.norm(offset, axis=-1) - model.obstacle_radius


def outcome(config: PourConfig, model: PourModel, trace: Trace) -> PourOutcome:
    """The figures and checks of one pour (``PourOutcome``); see the module doc."""
    seg = segments(config, model.stride)
    pour_steps = np.nonzero(seg == 1)[0]
    end_pour, end_up = pour_steps[-1], np.nonzero(seg == 2)[0][-1]
    plan_end_pour = np.nonzero(segments(config) == 1)[0][-1]
    ee = trace.sensors.ee_pos
    bottle_pos, angle = trace.world.bottle_pos, tilt(trace.world.bottle_quat)
    path = trace.plan.path.reshape(-1, 3)
    moved_goal = trace.plan.goal[end_pour]
    goal_error = jnp.linalg.norm(ee[end_pour] - moved_goal)
    min_clear = jnp.min(clearance(ee, model))
    lift = jnp.max(bottle_pos[pour_steps, 2]) - model.bottle[2]
    max_tilt = jnp.max(angle[pour_steps])
    held = jnp.linalg.norm(bottle_pos[end_up] - ee[end_up])
    place_error = jnp.linalg.norm(bottle_pos[-1, :2] - model.place[:2])
    pressure = jnp.max(trace.sensors.finger_pressure[-1])
    height = bottle_pos[-1, 2]
    on_table = jnp.abs(height - config.bottle_half)
    checks = dict(
        lifted=lift >= config.min_lift,
        poured=max_tilt >= config.min_pour_tilt,
        held_after_pour=held < config.max_held,
        placed_upright=(angle[-1] < config.max_final_tilt) & (on_table < config.height_tolerance),
        placed_near_mark=place_error < config.place_radius,
        # Standing on the table by itself: no pad pressure and the base on the table (held in
        # the fingers, it would hang place_gap minus the slip above it).
        released=(pressure < config.max_pressure) & (on_table < config.rest_tolerance),
        goal_reached=goal_error < config.goal_tolerance,
        obstacle_cleared=min_clear > 0.0,
        no_divergence=~trace.diverged,
    )
    return PourOutcome(
        success=functools.reduce(jnp.logical_and, checks.values()),
        goal_error=goal_error,
        min_clearance=min_clear,
        plan_goal_error=jnp.linalg.norm(path[plan_end_pour] - moved_goal),
        plan_min_clearance=jnp.min(clearance(path, model)),
        bottle_lift=lift,
        bottle_max_tilt=max_tilt,
        bottle_final_tilt=angle[-1],
        held_distance=held,
        place_error=place_error,
        final_bottle_height=height,
        final_pad_pressure=pressure,
        **checks,
    )


def cost(config: PourConfig, model: PourModel, trace: Trace):
    """(costs [T], valid []): the obstacle penalty per step plus the terminal cost (module doc)."""
    out = outcome(config, model, trace)
    near = jnp.maximum(config.clearance_margin - clearance(trace.sensors.ee_pos, model), 0.0)
    costs = config.clearance_weight * near**2
    failed = sum(1.0 - getattr(out, name).astype(costs.dtype) for name in CHECKS) / len(CHECKS)
    terminal = config.goal_weight * out.goal_error**2 + config.failure_cost * failed
    costs = costs.at[-1].add(terminal)
    return costs, ~trace.diverged & jnp.all(jnp.isfinite(costs))


class PourDemonstrations(NamedTuple):
    """The synthetic demonstrations (``Demonstration.trajectory``), one entry per ``SEGMENTS``.

    Attributes:
        positions: 4 x [n_k, 3] grasp-site paths in a canonical frame (start at the origin).
        quats: 4 x [n_k, 4] hand orientations: a minimum-jerk slerp from where the previous
            orientation DMP ended to the segment's orientation goal.
    """

    positions: tuple
    quats: tuple


def demo_paths(config: PourConfig) -> tuple[np.ndarray, ...]:
    """The four position demonstrations [n_k, 3] (canonical frame): minimum-jerk, shaped."""
    n_grasp, n_pour, n_up, n_place = (config.steps(k) for k in SEGMENTS)
    grasp = min_jerk_path(np.zeros(3), [0.1, 0.0, 0.0], n_grasp)
    grasp[:, 2] += 0.02 * np.sin(np.pi * np.linspace(0, 1, n_grasp))  # slight arc over the table
    pour = min_jerk_path(np.zeros(3), [-0.1, 0.2, 0.0], n_pour)
    pour[:, 2] += 0.12 * np.sin(np.pi * np.linspace(0, 1, n_pour)) ** 1.5  # lift, carry, lower
    upright = min_jerk_path(np.zeros(3), [0.1, -0.1, 0.05], n_up)
    place = min_jerk_path(np.zeros(3), [0.0, 0.0, -0.05], n_place)
    return grasp, pour, upright, place


def min_jerk_slerp(q0, q1, n: int) -> jax.Array:
    """[n, 4] rotation from q0 to q1 (short way) along the geodesic with minimum-jerk timing."""
    u = min_jerk(jnp.linspace(0.0, 1.0, n, dtype=q0.dtype))[:, None]
    r = dmp.quat_log(dmp.quat_multiply(q1, dmp.quat_conjugate(q0)))
    return dmp.quat_multiply(dmp.quat_exp(u * r[None]), q0)


def goals(config: PourConfig, model: PourModel):
    """(positions [4, 3], orientations [4, 4]): the goals of the four DMPs in the scene."""
    tilt_q = dmp.quat_exp(jnp.array([-0.5 * config.pour_tilt, 0.0, 0.0]))
    axis = spatial.rotate(tilt_q, jnp.array([0.0, 0.0, 1.0]))  # the bottle's axis when pouring
    grasp = model.bottle + jnp.array([-config.grasp_offset, 0.0, config.grasp_above])
    # The hand (at the bottle's centre) pour_above above the cup rim, the bottle tilted towards
    # the cup about the approach axis (world x): its axis goes from +z to R_x(-pour_tilt) z.
    top = model.cup_rim + jnp.array([0.0, 0.0, config.pour_above])
    pour = top - jnp.array([config.grasp_offset, 0.0, 0.0]) - config.grasp_above * axis
    # Upright above the place mark (the hand is grasp_offset before the bottle's axis).
    upright = jnp.array(
        [model.place[0] - config.grasp_offset, model.place[1], config.upright_height]
    )
    place = jnp.concatenate(
        [upright[:2], jnp.array([config.bottle_half + config.grasp_above + config.place_gap])]
    )
    q0 = model.hand_quat
    return jnp.stack([grasp, pour, upright, place]), jnp.stack(
        [q0, spatial.quat_mul(tilt_q, q0), q0, q0]
    )


def demonstration(config: PourConfig, model: PourModel) -> Demonstration:
    """The four synthetic demonstrations and the ``PourPolicy`` fitted to them.

    Each position DMP is fitted to its canonical demonstration and given the scene's start and
    goal (``goals``). The orientation demonstrations are made in sequence: demonstration k
    slerps from where orientation DMP k - 1's rollout ended to goal k, so each DMP starts where
    the previous one left the hand.
    """
    cfg, qcfg = dmp_configs(config)
    pos_goals, quat_goals = goals(config, model)
    paths = demo_paths(config)
    position, orientation, quats = [], [], []
    q, omega = model.hand_quat, None
    for k, (n_move, n_hold) in enumerate(config.segment_steps()):
        p = dmp.fit(cfg, paths[k], config.plan_dt)
        start = model.hand_pos if k == 0 else pos_goals[k - 1]
        position.append(p._replace(start=start, goal=pos_goals[k]))
        qdemo = min_jerk_slerp(q, quat_goals[k], n_move)
        qp = dmp.fit_quaternion(qcfg, qdemo, config.plan_dt)
        qtraj = dmp.rollout_quaternion(qcfg, qp, n_move + n_hold, config.plan_dt, init_omega=omega)
        q, omega = qtraj.quat[-1], qtraj.omega[-1]
        orientation.append(qp)
        quats.append(qdemo)
    stack = functools.partial(jax.tree.map, lambda *xs: jnp.stack(xs))
    params = PourPolicy(
        position=stack(*position),
        orientation=stack(*orientation),
        finger_close=jnp.asarray(config.finger_close, float),
        finger_torque=jnp.asarray(config.finger_torque, float),
    )
    return Demonstration(PourDemonstrations(paths, tuple(quats)), config.plan_dt, params)


register("pour", sys.modules[__name__])
