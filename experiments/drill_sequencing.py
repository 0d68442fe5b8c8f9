"""Reach for a misplaced drill and switch it on by sequencing ASMs online (thesis Sec. 5.4.4-5.4.5).

The task is ``jaxasm.sim.tasks.drill`` (its docstring records the scene, the 7 skills, the 5 drill
locations, the feedback of Eq. 5.4-5.5 with its wrist and knuckle rows, the selectors of Sec. 5.4.4
and every modelling choice).
This script runs the thesis's procedure on it, 40 trials per batched MJX program:

1. Fig. 5.12 step 1: the scripted skills at the exact locations without feedback (zeta = 0);
   their signals become the sensor DMPs. The other rows of that batch run the same plans open
   loop under varied placements.
2. Step 2-3: the skills under varied placements (+-5 mm along the approach, +-4 mm laterally,
   yaw +-0.05 rad, friction and drill mass randomised) with the sensor feedback, ``ACQ_BATCHES``
   = 2 runs (16 executions per location; with one run, 8, the left re-grasp's statistics came
   from 6 successes); the successful executions give mean and std and the re-fitted sensor DMPs,
   and the initial signatures.
3. Evaluation: the same placements (static around the 5 locations, plus trials where the drill
   starts at the nominal place and is moved by hand to L1, L2 or L3 0.6 s into the reach) once
   with the default sequence (reach -> close -> press) and once with online sequencing by the
   likelihood of Eq. (5.11); quick runs two such batches (40 trials per mode: 6 static per
   location and 10 moved), full runs four plus one where nearest neighbour acts.

Metrics (``metrics.json``; contract keys first): ``success_rate_sequencing`` (likelihood),
``success_rate_default``, ``n_trials`` (trials per mode), ``success_rate_distance`` (full runs),
``per_location_sequencing`` / ``per_location_default`` (static trials per location and the moved
ones; ``per_location_n`` trials each), per-mode and per-location rates and the mean summed task cost
(``modes``; ``drill.cost``), ``selection_accuracy_likelihood`` / ``_distance``: the candidate each
criterion picked at the
first switch after the reach against the skill demonstrated for that location (both selectors
run in every trial, whichever acts), the same for the moved trials,
``prediction_jump_at_switch_n`` (largest step of the predicted force across a switch in the
logged sequencing trials) against ``prediction_jump_restart_n`` (the jump a restart of the next
sensor DMP from its stored start would make), timings.

Results (2-core CPU, seed 0, quick): sequencing 0.80 vs default 0.15 of 40 trials each; per location
(sequencing, 6 static trials each, 10 moved): nominal 0.83, left 0.67, right 1.0, far 1.0, near
0.83, moved 0.6 (default: nominal 1.0, every other 0); first-decision accuracy likelihood 0.93,
distance 0.69 (80 decisions); mean task cost 3.4e3 vs 1.5e4; acquisition success 0.93; wall 147 s
with the compile cache warm (5 batched runs of 20-30 s on the shared CPU). Before the back-off skill
and the knuckle rows (6 skills, 20 trials per mode): 0.60 vs 0.15, near 0 in every mode. Tuning
seeds (the same protocol): seed 1 0.75 vs 0.15, seed 2 1.0 vs 0.10.

Not reached: 0.9 on seed 0. The failures left are physical limits of fixed-travel skills on this
tippy drill (1.5 kg; static estimate: it tips at ~4-5 N pushed at the handle, slides at ~12 N) and
weak contacts. Sweeps (seed 1 library, static, yaw 0, online sequencing unless said): (a) sideways,
10 offsets per side from 5.8 to 7.5 cm: where the handle overlaps fingers 1/2 by more than ~1 cm
(offset <= 6.2 cm; finger 3: <= 6.0 cm) the reach tips the drill before any decision, with the
forced plan as well; from 6.9 cm on the side contact is too weak for Eq. (5.11) to tell it from the
aligned hand (close's initial signature is broad, palm std 0.9 N, so a missing palm contact costs
little) and it closes on nothing; successes at 6.4 and 6.7 cm (left), 6.4 and 6.6 cm (right). (b)
Along the approach, 10 offsets from -3 to +1 cm: the nominal plan forced (reach, close, press)
presses the trigger beyond 5 mm only from -0.3 cm on (4.3 mm at -0.8 cm), so the nominal noise of
+-5 mm already holds placements it cannot switch on; online, the back-off is chosen from -0.8 to -3
cm (one miss at -2.1 cm) and succeeds at 4 of 5 of them, and from +0.6 cm on no contact is felt and
it approaches 5 cm and fails. A deeper press (1.5 or 2 cm) tips the nominal drill in the
acquisition; lateral compliance in the reach (1 and 2 mm/N, seed 1: 0.58, 0.43) and moving L1/L2 to
6.75/-6.6 cm (0.53) lowered the rate. Tried without gain: the wrist force PI of Fig. 5.11 (Eq. 5.8,
``ControllerConfig.force``) in the press, towards the predicted wrench (gain 1 or 0.5): seeds 1 and
2 unchanged (0.75, 1.0), and the forced nominal plan still fails from -0.8 cm on: the nearer drills
fail because the reach tilts them back (0.05-0.22 rad), not for want of press force. Full mode not
rerun since these changes.
"""

from __future__ import annotations

from jaxasm.sim.xla_flags import enable_mjx_cpu_flags

enable_mjx_cpu_flags()  # before JAX creates its CPU backend (this experiment runs MJX)

import time  # noqa: E402

import jax  # noqa: E402
import numpy as np  # noqa: E402

from experiments._common import (  # noqa: E402
    log,
    parse_args,
    progress,
    pyplot,
    save_figure,
    write_metrics,
)
from experiments._render import save_rollouts  # noqa: E402
from jaxasm.sim import tasks  # noqa: E402
from jaxasm.sim.tasks import drill  # noqa: E402

BATCH = 40  # trials per batched run (one compiled program for every run)
ACQ_BATCHES = 2  # acquisition runs (Fig. 5.12 step 2): 16 varied executions per location
MODES = ("default", "likelihood", "distance")


def make_runner(task):
    """``run(placement, trials, library, key) -> tasks.Batch`` (NumPy), compiled once;
    ``key`` draws the per-trial friction and mass. Returns ``(run, timings)``."""
    timings = {"run_s": []}

    def run(placement, trials, library, key):
        states = drill.native_states(task.model, task.mj_model, placement)
        keys = jax.random.split(key, len(placement.yaw))
        model, in_axes = drill.randomize(task.config, task.model, keys)
        if "fn" not in timings:
            t0 = time.perf_counter()
            fn = jax.jit(
                lambda m, s, lib, tr: drill.run_trials(task.config, m, s, lib, tr, in_axes)
            )
            timings["fn"] = fn.lower(model, states, library, trials).compile()
            timings["compile_s"] = time.perf_counter() - t0
            log(f"compiled the batched trial program in {timings['compile_s']:.0f} s")
        t0 = time.perf_counter()
        result = jax.device_get(timings["fn"](model, states, library, trials))
        timings["run_s"].append(time.perf_counter() - t0)
        return result

    return run, timings


def main(argv=None):
    args = parse_args("drill_sequencing", __doc__.splitlines()[0], argv)
    t_start = time.perf_counter()
    rng = np.random.default_rng(args.seed)
    key = jax.random.PRNGKey(args.seed)
    task = tasks.load("drill")
    cfg = task.config
    dt = drill.control_dt(cfg, task.model)
    library = drill.build_library(cfg, dt)
    log(f"{drill.N_SKILLS} skills, {BATCH} trials per batched run, {cfg.n_steps} steps of {dt}s")
    run, timings = make_runner(task)
    k_demo, k_acq, k_eval = jax.random.split(key, 3)

    placement, trials = drill.demonstration_batch(cfg, rng, BATCH, dt)  # Fig. 5.12 step 1
    demo = run(placement, trials, library, k_demo)
    open_loop = demo.outcome
    log(f"demonstrations: forced plans open loop succeed in {open_loop.success[5:].mean():.2f}")
    lib1 = drill.step1_library(cfg, library, demo.trace, dt)
    acq_runs = []  # step 2
    for k in jax.random.split(k_acq, ACQ_BATCHES):
        placement, trials = drill.acquisition_batch(cfg, rng, BATCH, dt)
        acq_runs.append((placement, run(placement, trials, lib1, k)))
    placement, acq = _cat(acq_runs)
    acq_out = acq.outcome
    log(f"acquisition: forced plans with feedback succeed in {acq_out.success.mean():.2f}")
    lib, _, counts = drill.acquire(
        cfg, lib1, demo.trace, acq.trace, placement.label, acq_out.success, dt
    )
    for name, n in zip(drill.SKILL_NAMES, counts):
        log(f"  {name}: statistics of {n} successful executions")

    # Evaluation: the same placements with the default sequence and with online sequencing.
    half = BATCH // 2
    eval_modes = [("default", "likelihood")] * (2 if args.quick else 4)
    if not args.quick:
        eval_modes.append(("distance", "likelihood"))
    results = {m: [] for m in MODES}  # mode -> [(placement, batch; trace of the first run only)]
    keys = jax.random.split(k_eval, len(eval_modes))
    for r, modes in progress(list(enumerate(eval_modes)), "evaluation run"):
        placement, trials = drill.evaluation_batch(cfg, rng, half, modes, dt)
        batch = run(placement, trials, lib, keys[r])
        out = batch.outcome
        if r:
            batch = batch._replace(trace=None)
        for j, mode in enumerate(modes):
            rows = slice(j * half, (j + 1) * half)
            results[mode].append(jax.tree.map(lambda x, rows=rows: x[rows], (placement, batch)))
        rates = [
            f"{m} {out.success[j * half : (j + 1) * half].mean():.2f}" for j, m in enumerate(modes)
        ]
        log(f"eval run {r}: " + ", ".join(rates))
    render_sequence(args, task, results)
    return report(args, cfg, results, lib, open_loop, acq_out, counts, timings, t_start, dt)


def render_sequence(args, task, results):
    """One moved-drill trial with online sequencing (its skill switches framed in red) beside
    the same placement with the default sequence (Sec. 5.4.5, Fig. 5.13)."""
    (placement, seq), (_, default) = results["likelihood"][0], results["default"][0]
    switched = np.asarray(seq.trace.plan.switched)
    moved = np.asarray(placement.moved) & switched.any(axis=1)
    won_all = np.asarray(seq.outcome.success)
    # a moved drill the sequencing won, else any moved one, else any switch, else trial 0
    for rows in (moved & won_all, moved, switched.any(axis=1), np.ones_like(won_all)):
        if rows.any():
            b = int(np.flatnonzero(rows)[0])
            break
    where = drill.LOCATION_NAMES[placement.label[b]]
    won = lambda batch: "success" if batch.outcome.success[b] else "failure"  # noqa: E731
    save_rollouts(
        args,
        task,
        {
            f"sequencing ({won(seq)})": (seq.trace, b),
            f"default sequence ({won(default)})": (default.trace, b),
        },
        "sequence",
        f"the drill {'moved to' if placement.moved[b] else 'at'} {where}: online sequencing by "
        "Eq. (5.11) (red frame: a skill switch) against the default sequence",
        n_frames=32,
        marks={f"sequencing ({won(seq)})": switched[b]},
    )


def _cat(items):
    return jax.tree.map(lambda *x: np.concatenate(x), *items)


def _rate(x):
    x = np.asarray(x, bool)
    return float(x.mean()) if x.size else None


def report(args, cfg, results, lib, open_loop, acq_out, counts, timings, t_start, dt):
    """Metrics, figures and the log summary of the evaluation runs."""
    per_mode = {}
    for mode, runs in results.items():
        if runs:
            placement, out, costs = _cat([(p, b.outcome, b.costs) for p, b in runs])
            per_mode[mode] = drill.summarize(out, placement, costs)
    every = [r for runs in results.values() for r in runs]
    acc = drill.selection_accuracy(_cat([b.outcome for _, b in every]), _cat([p for p, _ in every]))
    jumps, restarts = drill.prediction_jumps(results["likelihood"][0][1].trace, lib)
    metrics = dict(
        success_rate_sequencing=per_mode["likelihood"]["success_rate"],
        success_rate_default=per_mode["default"]["success_rate"],
        n_trials=per_mode["likelihood"]["n_trials"],
        success_rate_distance=per_mode.get("distance", {}).get("success_rate"),
        per_location_sequencing=per_mode["likelihood"]["per_location"],
        per_location_default=per_mode["default"]["per_location"],
        per_location_n=per_mode["likelihood"]["per_location_n"],
        modes=per_mode,
        selection_accuracy_likelihood=acc["likelihood"],
        selection_accuracy_distance=acc["distance"],
        selection_accuracy_likelihood_moved=acc["likelihood_moved"],
        selection_accuracy_distance_moved=acc["distance_moved"],
        n_decisions=acc["n"],
        prediction_jump_at_switch_n=max(jumps) if jumps else None,
        prediction_jump_restart_n=max(restarts) if restarts else None,
        n_switches_logged=len(jumps),
        open_loop_forced_success=_rate(open_loop.success[5:]),
        acquisition_success=_rate(acq_out.success),
        statistics_trials=dict(zip(drill.SKILL_NAMES, counts)),
        skills=list(drill.SKILL_NAMES),
        locations={n: list(xy) for n, xy in zip(drill.LOCATION_NAMES, cfg.locations)},
        placement_noise=list(cfg.placement_noise),
        control_dt=dt,
        window=int(lib.sig_mean.shape[1]),
        compile_s=timings.get("compile_s"),
        run_s=timings["run_s"],
        wall_s=time.perf_counter() - t_start,
        quick=bool(args.quick),
    )
    for mode, m in per_mode.items():
        log(f"{mode}: success {m['success_rate']:.2f} of {m['n_trials']}, {m['per_location']}")
    log(
        f"first-decision accuracy: likelihood {acc['likelihood']:.2f}, "
        f"distance {acc['distance']:.2f} ({acc['n']} decisions)"
    )
    plot(args, results, per_mode, dt)
    write_metrics(args.dir, metrics)
    return metrics


def plot(args, results, per_mode, dt):
    plt = pyplot()
    placement, batch = results["likelihood"][0]
    trace = batch.trace
    labels, moved = placement.label, placement.moved
    plan, signals = trace.plan, trace.sensors.signals
    picks = []
    for loc, was_moved in ((1, False), (2, False), (1, True)):
        rows = np.nonzero((labels == loc) & (moved == was_moved))[0]
        if len(rows):
            picks.append(rows[0])
    fig, axes = plt.subplots(4, len(picks), figsize=(5 * len(picks), 10), squeeze=False)
    channels = ((0, "F_x [N] (drill frame)"), (1, "F_y [N]"), (drill.PALM, "palm pad [N]"))
    for col, b in enumerate(picks):
        t = np.arange(plan.skill.shape[1]) * dt
        switches = np.nonzero(plan.switched[b])[0]
        for row, (s, name) in enumerate(channels):
            ax = axes[row, col]
            ax.plot(t, signals[b, :, s], "b-", lw=0.8, label="measured")
            ax.plot(t, plan.predicted[b, :, s], "r-", lw=0.8, label="predicted (sensor DMP)")
            ax.set_ylabel(name)
        ax = axes[3, col]
        ax.plot(t, trace.world.trigger[b] * 1000, "k-", label="trigger [mm]")
        ax.axhline(drill.TRIGGER_ON * 1000, color="k", ls=":", lw=0.7)
        ax.set(ylabel="trigger [mm]", xlabel="t [s]", ylim=(-0.5, 9))
        for s0 in np.concatenate([[0], switches + 1]):
            name = drill.SKILL_NAMES[plan.skill[b, s0]]
            ax.text(t[s0], 8.5, name, fontsize=7, rotation=90, va="top")
        for a in axes[:, col]:
            for w in switches:
                a.axvline(t[w], color="gray", ls="--", lw=0.7)
        what = drill.LOCATION_NAMES[labels[b]] + (" (moved mid-way)" if moved[b] else "")
        axes[0, col].set_title(f"drill {what}")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("Sec. 5.4.5: measured and predicted signals, skills selected online (Eq. 5.11)")
    save_figure(fig, args.dir, "drill_sequencing_traces.png")

    fig, ax = plt.subplots(figsize=(8, 4))
    names = [*drill.LOCATION_NAMES, "moved"]
    modes = [m for m in MODES if m in per_mode]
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
