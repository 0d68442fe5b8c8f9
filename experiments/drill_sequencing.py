"""Reach for a misplaced drill and switch it on by sequencing ASMs online (thesis Sec. 5.4.4-5.4.5).

The arm + hand reaches for the drill of ``models/drill_scene.xml`` where it believes the drill to
be; the drill is actually placed around one of 5 locations, so first contact happens at
different parts of the hand (Fig. 5.9 / 5.15):

    L0 nominal      palm on the trigger
    L1 left        +6.5 cm lateral: the handle against fingers 1/2 (beyond ~7.2 cm: no contact)
    L2 right       -6.5 cm lateral: the handle against finger 3
                   (the re-grasps shift by 6.7 cm: the side contact pushes the drill out ~2 mm)
    L3 far         +5 cm along the approach: no contact at all
    L4 near        -2 cm along the approach: the palm hits the trigger early and pushes the drill
                   (no corrective skill: the default sequence and the feedback must cope)

Skill library (6 ASMs; the thesis used 11: 5 reaches, 4 re-grasps, closing and triggering):
reach, re-grasp left, re-grasp right, approach further, close fingers, press. Each is a
Cartesian movement DMP in the frame of the movement's start plus finger targets, and a sensor
DMP of 13 signals (contact F/T in the drill frame, knuckle torques, 4 pads), acquired as in
Fig. 5.12: (1) a scripted demonstration at the skill's location is executed without feedback
(zeta = 0) and its signals are encoded as a sensor DMP; (2) the skill is executed under varied
drill placements (and masses/frictions) with the sensor feedback, and the aligned traces of the
successful executions give mean and std; (3) the sensor DMP is re-fitted to the mean.

Online sequencing (Sec. 5.4.4): from 90 % of the current movement the last 30 samples (0.12 s at
the 4 ms control period) are compared with the initial signature (first 30 samples of the mean
and std) of every valid successor; the likelihood of Eq. (5.11) selects (nearest neighbour with
squared Euclidean distance is recorded alongside, and run as its own mode in full runs); the
switch happens after 10 identical selections in a row, with the next movement DMP starting from
the current desired state and its sensor DMP from the current prediction (continuity, Sec.
5.4.2). The default sequence is reach -> close -> press, each to the end of its movement.

Trials: placements drawn uniformly around the 5 locations (+-5 mm along the approach, +-4 mm
laterally, yaw +-0.05 rad, friction and drill mass randomised), plus trials where the drill
starts at the nominal place and is moved by hand to L1, L2 or L3 while the arm is reaching
(0.6 s in). Success = trigger pressed beyond 5 mm at the end with a stable grasp: knuckle torque
on finger 3 and on finger 1 or 2, the drill upright (tilt < 0.2 rad) and no divergence.

Each evaluation batch runs the same placements once with the default sequence and once with
online sequencing (likelihood); full runs add a batch where nearest neighbour acts.

Metrics (``metrics.json``; contract keys first): ``success_rate_sequencing`` (likelihood),
``success_rate_default``, ``n_trials`` (trials per mode), ``success_rate_distance`` (full runs),
per-mode and per-location rates (``modes``), ``selection_accuracy_likelihood`` /
``_distance``: the candidate each criterion picked at the first switch after the reach against
the skill demonstrated for that location (both selectors run in every trial, whichever acts),
the same for the moved trials, ``prediction_jump_at_switch_n`` (largest step of the predicted
force across a switch in the logged sequencing trials) against ``prediction_jump_restart_n``
(the jump a restart of the next sensor DMP from its stored start would make), timings.

Simplifications (said here, not hidden): the hand orientation is held (re-grasps translate), so
the start frame of every movement is the hand frame at reset and J_sensor = I; the knuckle
sensors read ~0 in a good grasp of this 2.2 cm handle (proximal-link contacts), so the finger PI
keeps the demonstrated torque set points (raised to predicted torques where larger); the "near"
location has no corrective skill in this library.
"""

from __future__ import annotations

from jaxasm.sim.xla_flags import enable_mjx_cpu_flags

enable_mjx_cpu_flags()  # before JAX creates its CPU backend (this experiment runs MJX)

import dataclasses  # noqa: E402
import time  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from experiments._common import log, parse_args, pyplot, save_figure, write_metrics  # noqa: E402
from jaxasm import asm, dmp, sim  # noqa: E402
from jaxasm.sim import drill  # noqa: E402

REACH, LEFT, RIGHT, APPROACH, CLOSE, PRESS = range(6)
SKILL_NAMES = ("reach", "regrasp_left", "regrasp_right", "approach", "close", "press")
K = len(SKILL_NAMES)
# Drill offsets (x along the approach, y lateral; world frame, m) of the 5 locations.
LOCATIONS = np.array([[0.0, 0.0], [0.0, 0.065], [0.0, -0.065], [0.05, 0.0], [-0.02, 0.0]])
LOCATION_NAMES = ("nominal", "left", "right", "far", "near")
# The correct first decision after the reach, per location (what the re-grasp demos encode).
FIRST_DECISION = (CLOSE, LEFT, RIGHT, APPROACH, CLOSE)
PLANS = (
    (REACH, CLOSE, PRESS),
    (REACH, LEFT, CLOSE, PRESS),
    (REACH, RIGHT, CLOSE, PRESS),
    (REACH, APPROACH, CLOSE, PRESS),
    (REACH, CLOSE, PRESS),
)
# Where each skill is demonstrated (Fig. 5.12 step 1) and which trials acquire its statistics.
DEMO_LOCATION = {REACH: 0, LEFT: 1, RIGHT: 2, APPROACH: 3, CLOSE: 0, PRESS: 0}
NOISE = np.array([0.005, 0.004])  # m, half-widths of the placement noise (approach, lateral)
YAW_NOISE = 0.05  # rad
MOVE_AT = 0.6  # s into the reach: the drill is moved by hand
DEMO_DT = 0.004  # s, demonstrations sampled at the control period
# Std floor per signal (sensor resolution): signals that never vary (a pad that is never touched)
# would otherwise get sigma = 1e-6 and dominate the likelihood of Eq. (5.11) with any noise.
MIN_STD = np.array([0.2] * 3 + [0.02] * 3 + [0.01] * 3 + [0.1] * 4, np.float32)


@dataclasses.dataclass(frozen=True)
class Settings:
    """Geometry and gains of the skills (m, s, rad, N m)."""

    reach: float = 0.171  # approach travel: the palm presses the trigger ~5 mm (placement +-5 mm)
    lateral: float = 0.067  # the side contact of the reach pushes the drill out by ~2 mm
    retreat: float = 0.14  # the fingertips clear the handle before moving sideways
    far: float = 0.05
    press: float = 0.012  # beyond the reach: palm against the handle, trigger fully in
    t_reach: float = 1.2
    t_regrasp: float = 1.6
    t_approach: float = 0.8
    t_close: float = 0.8
    t_press: float = 0.8
    finger_close: float = 0.45
    finger_torque: tuple = (0.1, 0.1, 0.2)  # f3 opposes f1 and f2
    # m/N per hand axis (lateral, up, approach): 0.3 mm per newton of force error. With 5 mm/N
    # the loop through the stiff palm-handle contact rang at +-40 N; 2 mm/N laterally let the
    # hand give in on the side contacts so far that their signatures faded (first-decision
    # accuracy 0.85 -> 0.65 in a quick run).
    compliance: tuple = (3e-4, 3e-4, 3e-4)


def min_jerk(u):
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (10 - 15 * u + 6 * u * u)


def demo_paths(st: Settings) -> list[np.ndarray]:
    """Scripted demonstrations [n, 3] in the start frame (hand axes: lateral, up, approach)."""

    def grid(t):
        return np.linspace(0.0, 1.0, int(round(t / DEMO_DT)) + 1)

    u = grid(st.t_reach)
    reach = np.stack([0 * u, 0 * u, st.reach * min_jerk(u)], 1)

    def regrasp(sign):
        u = grid(st.t_regrasp)
        c = -st.retreat * min_jerk(u / 0.35) + st.retreat * min_jerk((u - 0.65) / 0.35)
        a = sign * st.lateral * min_jerk((u - 0.3) / 0.4)
        return np.stack([a, 0 * u, c], 1)

    u = grid(st.t_approach)
    approach = np.stack([0 * u, 0 * u, st.far * min_jerk(u)], 1)
    u = grid(st.t_close)
    close = np.zeros((len(u), 3))
    u = grid(st.t_press)
    press = np.stack([0 * u, 0 * u, st.press * min_jerk(u)], 1)
    return [reach, regrasp(1.0), regrasp(-1.0), approach, close, press]


def skill_graph() -> tuple[np.ndarray, np.ndarray]:
    """successors [K, K] and default successor [K] (-1: terminal)."""
    succ = np.zeros((K, K), bool)
    for k in (REACH, LEFT, RIGHT, APPROACH):
        succ[k, [LEFT, RIGHT, APPROACH, CLOSE]] = True
    succ[CLOSE, PRESS] = True
    default = np.array([CLOSE, CLOSE, CLOSE, CLOSE, PRESS, -1], np.int32)
    return succ, default


def build_library(config: drill.DrillConfig, st: Settings, dt: float) -> drill.SkillLibrary:
    """Movement DMPs fitted to the demonstrations; sensor parts empty (filled by acquisition)."""
    mcfg = config.movement
    paths = demo_paths(st)
    fits = [dmp.fit(mcfg, jnp.asarray(p, jnp.float32), DEMO_DT, method="ridge") for p in paths]
    fingers = np.zeros((K, 3), np.float32)
    fingers[[CLOSE, PRESS]] = st.finger_close
    ftorque = np.zeros((K, 3), np.float32)
    ftorque[[CLOSE, PRESS]] = st.finger_torque
    n_run = [int(round(float(p.tau) / dt)) for p in fits]
    succ, default = skill_graph()
    s, ls = drill.N_SIGNALS, config.window
    return drill.SkillLibrary(
        weights=jnp.stack([p.weights for p in fits]),
        goal=jnp.stack([p.goal for p in fits]),
        tau=jnp.stack([jnp.asarray(p.tau, jnp.float32) for p in fits]),
        n_run=jnp.asarray(n_run, jnp.int32),
        fingers=jnp.asarray(fingers),
        finger_torque=jnp.asarray(ftorque),
        gain=jnp.asarray(np.tile(st.compliance, (K, 1)), jnp.float32),
        sensor_weights=jnp.zeros((K, s, config.n_sensor_basis), jnp.float32),
        sensor_start=jnp.zeros((K, s), jnp.float32),
        sensor_goal=jnp.zeros((K, s), jnp.float32),
        sig_mean=jnp.zeros((K, ls, s), jnp.float32),
        sig_std=jnp.ones((K, ls, s), jnp.float32),
        successors=jnp.asarray(succ),
        default_next=jnp.asarray(default),
    )


def initial_states(spec, mj_model, model, key, offsets, yaw):
    """Batched states at the home keyframe with the drill shifted by ``offsets`` [B, 2].

    MuJoCo (not MJX) evaluates each reset state, which avoids compiling a vmapped
    ``mjx.forward``; the per-trial model randomisation (friction, masses) is ``sim.randomize``.
    """
    from mujoco import mjx

    d = mujoco.MjData(mj_model)
    datas = []
    adr = spec.object_qpos[0]
    for off, psi in zip(np.asarray(offsets), np.asarray(yaw)):
        mujoco.mj_resetDataKeyframe(mj_model, d, spec.home_key)
        d.qpos[adr : adr + 2] += off
        d.qpos[adr + 3 : adr + 7] = [np.cos(psi / 2), 0.0, 0.0, np.sin(psi / 2)]
        mujoco.mj_forward(mj_model, d)
        datas.append(mjx.put_data(mj_model, d))
    data = jax.tree.map(lambda *x: jnp.stack(x), *datas)
    states = sim.SimState(data, jnp.zeros((len(datas),), bool))
    keys = jax.random.split(key, len(datas))
    batched, in_axes = sim.randomize(spec, model, keys)
    return batched, in_axes, states


def trial_inputs(modes, plans, feedback, move_step, move_offset, n_plan):
    b = len(modes)
    plan = -np.ones((b, n_plan), np.int32)
    for i, p in enumerate(plans):
        plan[i, : len(p)] = p
    return drill.TrialInput(
        mode=jnp.asarray(modes, jnp.int32),
        plan=jnp.asarray(plan),
        feedback=jnp.asarray(feedback, jnp.float32),
        move_step=jnp.asarray(move_step, jnp.int32),
        move_offset=jnp.asarray(move_offset, jnp.float32),
    )


FREE_CLOSE = 0.7  # rad: closing on nothing, the fingers pass this angle (PD + torque PI)


def outcome(trace) -> dict:
    """Per-trial success and its parts from a (NumPy) ``Trace`` [B, T, ...].

    The grasp is the proximal links stopped by the handle (the distal links pass behind the
    2.2 cm handle without touching it, so knuckle torques stay near zero): finger 3 and finger
    1 or 2 held below ``FREE_CLOSE`` while commanded closed, and the palm in contact.
    """
    last = slice(-25, None)
    trigger = trace.trigger[:, last].min(axis=1)
    tilt = drill.tilt(trace.drill_quat[:, -1])
    fingers = trace.fingers[:, last].max(axis=1)
    palm = trace.signals[:, last, 12].mean(axis=1)
    grasp = (
        (fingers[:, 2] < FREE_CLOSE)
        & (np.minimum(fingers[:, 0], fingers[:, 1]) < FREE_CLOSE)
        & (fingers.min(axis=1) > 0.1)
        & (palm > 0.5)
    )
    upright = tilt < 0.2
    diverged = trace.diverged[:, -1]
    pressed = trigger > drill.TRIGGER_ON
    return {
        "success": pressed & grasp & upright & ~diverged,
        "pressed": pressed,
        "grasp": grasp,
        "upright": upright,
        "diverged": diverged,
        "trigger": trigger,
        "tilt": tilt,
    }


def first_decision(trace) -> dict:
    """Skill chosen after the reach and what each selector picked at that moment, per trial."""
    b = trace.skill.shape[0]
    chosen = np.full(b, -1)
    pick_l = np.full(b, -1)
    pick_d = np.full(b, -1)
    for i in range(b):
        sw = np.nonzero(trace.switched[i])[0]
        if len(sw):
            t = sw[0]
            chosen[i] = trace.skill[i, t + 1]
            pick_l[i] = trace.choice_likelihood[i, t]
            pick_d[i] = trace.choice_distance[i, t]
    return {"chosen": chosen, "likelihood": pick_l, "distance": pick_d}


def segment_traces(trace, skill, length, rows) -> np.ndarray:
    """[N, length, S] signals of the first execution of ``skill`` in each of ``rows``."""
    out = []
    for i in rows:
        idx = np.nonzero(trace.skill[i] == skill)[0]
        if len(idx) >= length and np.all(np.diff(idx[:length]) == 1):
            out.append(trace.signals[i, idx[0] : idx[0] + length])
    return np.asarray(out)


def acquire(config, library, demo, acq, demo_rows, acq_rows, acq_success, dt):
    """Fig. 5.12: sensor DMPs from the demonstrations (1), statistics of the varied executions
    (2), sensor DMPs re-fitted to the mean (3), and the initial signatures.

    Returns (library with sensor DMPs and signatures, per-skill statistics).
    """
    scfg = config.sensor
    lib = library
    weights, start, goal, sig_m, sig_s, stats_all = [], [], [], [], [], []
    for k in range(K):
        n = int(lib.n_run[k])
        tau = float(lib.tau[k])
        demo_sig = segment_traces(demo, k, n, [demo_rows[DEMO_LOCATION[k]]])[0]
        p1 = asm.fit_sensor_dmp(scfg, jnp.asarray(demo_sig), dt)  # step 1
        p1 = p1._replace(tau=jnp.asarray(tau, jnp.float32))
        rows = [r for r in acq_rows[k] if acq_success[r]]
        traces = segment_traces(acq, k, n, rows)
        if len(traces) < 2:
            raise RuntimeError(f"skill {SKILL_NAMES[k]}: only {len(traces)} successful executions")
        stats = asm.gather_statistics(jnp.asarray(traces), min_std=jnp.asarray(MIN_STD))  # step 2
        p3 = asm.update_sensor_dmp(scfg, p1, stats)  # step 3
        sig = asm.initial_signature(stats, config.window)
        weights.append(p3.weights)
        start.append(p3.start)
        goal.append(p3.goal)
        sig_m.append(sig.mean)
        sig_s.append(sig.std)
        stats_all.append((stats, len(traces), p1))
    lib = lib._replace(
        sensor_weights=jnp.stack(weights),
        sensor_start=jnp.stack(start),
        sensor_goal=jnp.stack(goal),
        sig_mean=jnp.stack(sig_m),
        sig_std=jnp.stack(sig_s),
    )
    return lib, stats_all


def step1_library(config, library, demo, demo_rows, dt):
    """Library whose sensor DMPs are the demonstrations' (Fig. 5.12 step 1), for acquisition."""
    scfg = config.sensor
    weights, start, goal = [], [], []
    for k in range(K):
        n = int(library.n_run[k])
        sig = segment_traces(demo, k, n, [demo_rows[DEMO_LOCATION[k]]])
        if len(sig) == 0:
            raise RuntimeError(f"demonstration of {SKILL_NAMES[k]} did not run")
        p = asm.fit_sensor_dmp(scfg, jnp.asarray(sig[0]), dt)
        weights.append(p.weights)
        start.append(p.start)
        goal.append(p.goal)
    return library._replace(
        sensor_weights=jnp.stack(weights),
        sensor_start=jnp.stack(start),
        sensor_goal=jnp.stack(goal),
    )


def placements(rng, locations, n_per, moved_targets=()):
    """Offsets [N, 2], yaws [N], location labels [N], move offsets [N, 2] and move flags.

    ``n_per`` static trials per location (uniform noise ``NOISE``), then one moved trial per
    entry of ``moved_targets``: the drill starts at the nominal place and is moved to that
    location (with fresh noise) while the arm reaches.
    """
    loc = np.repeat(np.asarray(locations), n_per)
    n_static = len(loc)
    offs = LOCATIONS[loc] + rng.uniform(-1, 1, (n_static, 2)) * NOISE
    moved_loc = np.asarray(moved_targets, int)
    m_start = rng.uniform(-1, 1, (len(moved_loc), 2)) * NOISE
    m_off = LOCATIONS[moved_loc] + rng.uniform(-1, 1, (len(moved_loc), 2)) * NOISE - m_start
    offs = np.concatenate([offs, m_start]).reshape(-1, 2)
    labels = np.concatenate([loc, moved_loc]).astype(int)
    move = np.concatenate([np.zeros((n_static, 2)), m_off]).reshape(-1, 2)
    moved = np.concatenate([np.zeros(n_static, bool), np.ones(len(moved_loc), bool)])
    yaw = rng.uniform(-1, 1, len(labels)) * YAW_NOISE
    return offs, yaw, labels, move, moved


def main(argv=None):
    args = parse_args("drill_sequencing", __doc__.splitlines()[0], argv)
    t_start = time.perf_counter()
    rng = np.random.default_rng(args.seed)
    key = jax.random.PRNGKey(args.seed)
    st = Settings()
    spec, mj_model = sim.load_scene("drill")
    model = sim.put_model(mj_model)
    batch = 40
    n_eval_runs = 1 if args.quick else 3
    config = drill.DrillConfig(n_steps=1200)
    dt = config.n_substeps * spec.timestep
    library = build_library(config, st, dt)
    log(f"{K} skills, {batch} trials per batched run, {config.n_steps} control steps of {dt}s")
    move_step = int(round(MOVE_AT / dt))
    compiled = {}

    def run(offs, yaw, modes, plans, feedback, move, moved, lib, k):
        bm, in_axes, states = initial_states(spec, mj_model, model, k, offs, yaw)
        steps = np.where(moved, move_step, -1)
        trials = trial_inputs(modes, plans, feedback, steps, move, config.n_plan)
        if "fn" not in compiled:
            t0 = time.perf_counter()
            fn = jax.jit(
                lambda m, s, lib, tr: drill.run_trials(spec, config, m, s, lib, tr, in_axes)
            )
            compiled["fn"] = fn.lower(bm, states, lib, trials).compile()
            compiled["compile_s"] = time.perf_counter() - t0
            log(f"compiled the batched trial program in {compiled['compile_s']:.0f} s")
        t0 = time.perf_counter()
        trace = jax.device_get(compiled["fn"](bm, states, lib, trials))
        compiled.setdefault("run_s", []).append(time.perf_counter() - t0)
        return trace

    # Fig. 5.12 step 1: demonstrations at the exact locations, without feedback (zeta = 0); the
    # other rows of that batch execute the same plans open loop under varied placements.
    k_demo, k_acq, k_eval = jax.random.split(key, 3)
    offs, yaw, labels, _, _ = placements(rng, range(5), batch // 5)
    offs[:5], yaw[:5], labels[:5] = LOCATIONS, 0.0, np.arange(5)
    forced = np.full(batch, drill.MODE_FORCED)
    plans = [PLANS[i] for i in labels]
    none = np.zeros((batch, 2)), np.zeros(batch, bool)
    demo = run(offs, yaw, forced, plans, np.zeros(batch), *none, library, k_demo)
    open_loop = outcome(demo)
    log(f"demonstrations: forced plans open loop succeed in {open_loop['success'][5:].mean():.2f}")
    lib1 = step1_library(config, library, demo, list(range(5)), dt)

    # Step 2: execute the skills under varied placements with the sensor feedback.
    offs, yaw, labels, _, _ = placements(rng, range(5), batch // 5)
    plans = [PLANS[i] for i in labels]
    acq = run(offs, yaw, forced, plans, np.ones(batch), *none, lib1, k_acq)
    acq_out = outcome(acq)
    log(f"acquisition: forced plans with feedback succeed in {acq_out['success'].mean():.2f}")
    acq_rows = {k: [i for i in range(batch) if k in PLANS[labels[i]]] for k in range(K)}
    acq_rows[REACH] = [i for i in range(batch) if labels[i] == 0]  # nominal expectation
    lib, stats = acquire(config, lib1, demo, acq, list(range(5)), acq_rows, acq_out["success"], dt)
    for k, (_, n, _) in enumerate(stats):
        log(f"  {SKILL_NAMES[k]}: statistics of {n} successful executions")

    # Evaluation: the same placements with the default sequence and with online sequencing.
    half = batch // 2
    results = {m: [] for m in ("default", "likelihood", "distance")}
    eval_modes = [("default", "likelihood")] * n_eval_runs
    if not args.quick:
        eval_modes.append(("distance", "likelihood"))
    mode_id = {
        "default": drill.MODE_DEFAULT,
        "likelihood": drill.MODE_LIKELIHOOD,
        "distance": drill.MODE_DISTANCE,
    }
    keys = jax.random.split(k_eval, len(eval_modes))
    for r, (ma, mb) in enumerate(eval_modes):
        n_static = (half - 4) // 5
        moved_to = [1, 2, 3] * 2
        moved_to = moved_to[: half - 5 * n_static]
        offs, yaw, labels, move, moved = placements(rng, range(5), n_static, moved_to)
        rows = lambda x: np.concatenate([x, x])  # noqa: E731
        modes = np.repeat([mode_id[ma], mode_id[mb]], half)
        plans = [(REACH,)] * batch
        trace = run(
            rows(offs),
            rows(yaw),
            modes,
            plans,
            np.ones(batch),
            rows(move),
            rows(moved),
            lib,
            keys[r],
        )
        out = outcome(trace)
        dec = first_decision(trace)
        for j, m in enumerate((ma, mb)):
            sl = slice(j * half, (j + 1) * half)
            results[m].append(
                {
                    "labels": labels,
                    "moved": moved,
                    "out": {k: v[sl] for k, v in out.items()},
                    "dec": {k: v[sl] for k, v in dec.items()},
                    "trace": jax.tree.map(lambda x, sl=sl: x[sl], trace) if r == 0 else None,
                }
            )
        log(
            f"eval run {r}: {ma} {out['success'][:half].mean():.2f}, "
            f"{mb} {out['success'][half:].mean():.2f}"
        )
    return report(args, results, stats, lib, open_loop, acq_out, compiled, t_start, dt)


def _rate(x):
    x = np.asarray(x, bool)
    return float(x.mean()) if x.size else None


def report(args, results, stats, lib, open_loop, acq_out, compiled, t_start, dt):
    """Metrics, figures and the log summary of the evaluation runs."""
    metrics = {}
    per_mode = {}
    for mode, runs in results.items():
        if not runs:
            continue
        labels = np.concatenate([r["labels"] for r in runs])
        moved = np.concatenate([r["moved"] for r in runs])
        out = {k: np.concatenate([r["out"][k] for r in runs]) for k in runs[0]["out"]}
        ok = out["success"] & ~out["diverged"]
        valid = ~out["diverged"]
        per_loc = {LOCATION_NAMES[i]: _rate(ok[(labels == i) & ~moved & valid]) for i in range(5)}
        per_loc["moved"] = _rate(ok[moved & valid])
        counts = {LOCATION_NAMES[i]: int(((labels == i) & ~moved & valid).sum()) for i in range(5)}
        counts["moved"] = int((moved & valid).sum())
        per_mode[mode] = {
            "success_rate": _rate(ok[valid]),
            "n_trials": int(len(ok)),
            "n_diverged": int(out["diverged"].sum()),
            "per_location": per_loc,
            "per_location_n": counts,
            "pressed": _rate(out["pressed"][valid]),
            "grasp": _rate(out["grasp"][valid]),
            "upright": _rate(out["upright"][valid]),
        }
    # First decision after the reach: what each criterion picked, against the location's skill.
    truth, pick_l, pick_d, is_moved = [], [], [], []
    for runs in results.values():
        for r in runs:
            truth.append(np.asarray(FIRST_DECISION)[r["labels"]])
            pick_l.append(r["dec"]["likelihood"])
            pick_d.append(r["dec"]["distance"])
            is_moved.append(r["moved"])
    truth, pick_l, pick_d, is_moved = (np.concatenate(x) for x in (truth, pick_l, pick_d, is_moved))
    # Continuity of the prediction (and so of zeta, Eq. 5.4) at the switches of the logged
    # sequencing trials: the step of F_des across a switch against the jump a restart of the next
    # sensor DMP from its stored start would have made.
    trace = results["likelihood"][0]["trace"]
    jumps, naive = [], []
    for b in range(trace.skill.shape[0]):
        for t in np.nonzero(trace.switched[b])[0]:
            if t + 1 < trace.skill.shape[1]:
                nxt = trace.skill[b, t + 1]
                step = trace.predicted[b, t + 1, :3] - trace.predicted[b, t, :3]
                jumps.append(np.abs(step).max())
                start = np.asarray(lib.sensor_start[nxt, :3])
                naive.append(np.abs(start - trace.predicted[b, t, :3]).max())
    metrics.update(
        prediction_jump_at_switch_n=float(np.max(jumps)) if jumps else None,
        prediction_jump_restart_n=float(np.max(naive)) if naive else None,
        n_switches_logged=len(jumps),
    )
    metrics.update(
        success_rate_sequencing=per_mode["likelihood"]["success_rate"],
        success_rate_default=per_mode["default"]["success_rate"],
        n_trials=per_mode["likelihood"]["n_trials"],
        success_rate_distance=per_mode.get("distance", {}).get("success_rate"),
        modes=per_mode,
        selection_accuracy_likelihood=_rate(pick_l == truth),
        selection_accuracy_distance=_rate(pick_d == truth),
        selection_accuracy_likelihood_moved=_rate((pick_l == truth)[is_moved]),
        selection_accuracy_distance_moved=_rate((pick_d == truth)[is_moved]),
        n_decisions=int(len(truth)),
        open_loop_forced_success=_rate(open_loop["success"][5:]),
        acquisition_success=_rate(acq_out["success"]),
        statistics_trials={SKILL_NAMES[k]: n for k, (_, n, _) in enumerate(stats)},
        skills=list(SKILL_NAMES),
        locations={n: LOCATIONS[i].tolist() for i, n in enumerate(LOCATION_NAMES)},
        placement_noise=NOISE.tolist(),
        control_dt=dt,
        window=int(lib.sig_mean.shape[1]),
        compile_s=compiled.get("compile_s"),
        run_s=compiled.get("run_s"),
        wall_s=time.perf_counter() - t_start,
        quick=bool(args.quick),
    )
    for mode, m in per_mode.items():
        log(f"{mode}: success {m['success_rate']:.2f} of {m['n_trials']}, {m['per_location']}")
    log(
        f"first-decision accuracy: likelihood {metrics['selection_accuracy_likelihood']:.2f}, "
        f"distance {metrics['selection_accuracy_distance']:.2f} ({len(truth)} decisions)"
    )
    plot(args, results, per_mode, dt)
    write_metrics(args.dir, metrics)
    return metrics


def plot(args, results, per_mode, dt):
    plt = pyplot()
    seq = results["likelihood"][0]
    trace, labels, moved = seq["trace"], seq["labels"], seq["moved"]
    picks = []
    for want in ((1, False), (2, False), (1, True)):
        rows = np.nonzero((labels == want[0]) & (moved == want[1]))[0]
        if len(rows):
            picks.append(rows[0])
    fig, axes = plt.subplots(4, len(picks), figsize=(5 * len(picks), 10), squeeze=False)
    channels = ((0, "F_x [N] (drill frame)"), (1, "F_y [N]"), (12, "palm pad [N]"))
    for col, b in enumerate(picks):
        t = np.arange(trace.skill.shape[1]) * dt
        switches = np.nonzero(trace.switched[b])[0]
        for row, (s, name) in enumerate(channels):
            ax = axes[row, col]
            ax.plot(t, trace.signals[b, :, s], "b-", lw=0.8, label="measured")
            ax.plot(t, trace.predicted[b, :, s], "r-", lw=0.8, label="predicted (sensor DMP)")
            ax.set_ylabel(name)
            for w in switches:
                ax.axvline(t[w], color="gray", ls="--", lw=0.7)
        ax = axes[3, col]
        ax.plot(t, trace.trigger[b] * 1000, "k-", label="trigger [mm]")
        ax.axhline(drill.TRIGGER_ON * 1000, color="k", ls=":", lw=0.7)
        ax.set_ylabel("trigger [mm]")
        ax.set_xlabel("t [s]")
        starts = np.concatenate([[0], switches + 1])
        for s0 in starts:
            ax.text(t[s0], 8.5, SKILL_NAMES[trace.skill[b, s0]], fontsize=7, rotation=90, va="top")
        for w in switches:
            ax.axvline(t[w], color="gray", ls="--", lw=0.7)
        ax.set_ylim(-0.5, 9)
        what = LOCATION_NAMES[labels[b]] + (" (moved mid-way)" if moved[b] else "")
        axes[0, col].set_title(f"drill {what}")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("Sec. 5.4.5: measured and predicted signals, skills selected online (Eq. 5.11)")
    save_figure(fig, args.dir, "drill_sequencing_traces.png")

    fig, ax = plt.subplots(figsize=(8, 4))
    names = [*LOCATION_NAMES, "moved"]
    modes = [m for m in ("default", "likelihood", "distance") if m in per_mode]
    width = 0.8 / len(modes)
    for j, m in enumerate(modes):
        vals = [per_mode[m]["per_location"][n] or 0.0 for n in names]
        ax.bar(np.arange(len(names)) + j * width, vals, width, label=m)
    counts = per_mode[modes[0]]["per_location_n"]
    ticks = [f"{n}\n(n={counts[n]})" for n in names]
    ax.set_xticks(np.arange(len(names)) + 0.4 - width / 2, ticks)
    ax.set(ylabel="success rate", ylim=(0, 1.05), title="drill switched on with a stable grasp")
    ax.legend()
    save_figure(fig, args.dir, "drill_sequencing_success.png")


if __name__ == "__main__":
    main()
