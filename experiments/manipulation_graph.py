"""Unscrewing a cap that may or may not come off, sequenced by a manipulation graph (Sec. 5.5.3).

The task is ``jaxasm.sim.tasks.cap`` (registered as ``"cap"``: the scene, the seven skills, the
graph grasp -> twist -> lift -> {remove | regrasp -> twist_again -> lift_again -> remove}, the
Eq. (5.11) choice between lift's two nominal successors at every step, the force control of
wrist and fingers during the twists, the perturbation of the bottle, the 42 features and the
per-step graph decision, all in its docstring). This script trains the ASMs' statistics and
tests the graph, every trial one vmapped MJX program.

Protocol: training in two rounds of the same compiled program. Round 1: position control only
(no expected sensor values exist yet); a teacher instead of the detector says whether each lift
test failed (from the simulator's cap height, at the lift's end) and, at the first lift test,
names the successor (regrasp when the cap was held, remove when free); the statistics of each
ASM are fit on its successful executions (``cap.fit_statistics``, std floored at the sensors'
resolution). Round 2 (new trials): the force loops of the twists track the round-1 expectations
(Fig. 5.11), the first lift test's successor is the Eq. (5.11) choice and the second's failure
the detector's, the teacher watching the other skills; the statistics are refit on both rounds
(Sec. 5.5.3: recovery behaviours are taught after the failure was observed). The test trials
(other random cap angles, knob friction and cap mass) run with the detector and the Eq. (5.11)
choice everywhere and force control on. The perturbation test (Fig. 5.22) runs as many new
trials (new seeds) the same way, the bottle moved 1.5-3 cm during the first twist.

Metrics (``metrics.json``): ``success_rate`` (trials whose end is correct: the cap removed when it
was releasable within two twists, a halt with the cap on when it was stuck), ``branch_accuracy``
(correct branch decisions at the lift tests / lift tests decided; correct = regrasp or halt when
the cap was still held by the thread at that lift, on to remove when it was free), ``n_trials``
(test trials); ``branch_accuracy_by_decision`` (per decision type: ``successor_choice_eq5_11``
at the first lift test, ``failure_prediction`` at the second), ``nominal_successors`` (the nodes
with two or more), ``successor_choice_per_step_correct`` (fraction of the first lift test's
steps whose Eq. 5.11 choice was already the right one), ``successor_choice_settled_s`` (time
into the lift from which it stays right), ``successor_choice_score_margin_min`` (smallest NLL
margin of the right successor at the switch); ``success_rate_perturbed`` with
``n_trials_perturbed``, ``branch_accuracy_perturbed``, ``branch_accuracy_by_decision_perturbed``,
``perturbation_cm``; plus the confusion of branch decisions, recoveries used, halts, false alarms
in other skills, diverged trials and the release angle.

Measured (2-core CPU shared with other runs, seed 0, quick mode: 24 training trials per round, 24
test and 24 perturbed trials; 119 s wall with a warm compilation cache (compile 9 s; cold it took
25-32 s, 193 s wall under heavier load), each batch of 24 about 18-35 s): ``success_rate`` 1.0 and
``branch_accuracy`` 40/40, by decision type 24/24 Eq. (5.11) successor choices at the first lift
test (16 held caps to regrasp, 8 free ones to remove) and 16/16 failure predictions at the second
(8 free caps on to remove, the 8 stuck ones halted, 0.35 s into the lift); the per-step Eq. (5.11)
choice was already right on 78 % of the first lift test's steps and stayed right from 0.13 s (mean;
max 0.22 s) of its 0.6 s, with an NLL margin of at least 256 at the switch; no invalid edge, no
false halt. Perturbed (bottle moved 1.5-2.9 cm, mean 2.2, during the first twist):
``success_rate_perturbed`` 1.0 (n = 24), 40/40 branch decisions (24/24 choices, 16/16 failure
predictions); the largest wrench deviations in the first twist (median over trials of max |z|) rose
from F_y 0.39, F_x 1.05 to 1.16 and 1.56, every |z| below 2.4 (the detector's z_c is 5.7). A side
run, not in the metrics (same program and statistics, the same 24 perturbed trials, ``force_gain``
0: tracking and position control only): also 24/24, with larger deviations (F_y 2.3, T_x 2.3, T_y
1.7 against 1.2, 0.7, 1.4 with the force loops), so the loops reduce the perturbation's wrench but
are not what decides success here; the tracking of the bottle does. The same side run at 2x and 3x
the displacement (3-6 and 4.5-9 cm, in the same 0.4 s): 24/24 with and without the loops, the
deviations without them F_y 4.3 and 6.4, T_x 4.2 and 6.0 (median of max |z|; z_c 5.7, the detector
needs more than 5 signals out for 3 steps, which never happened), with them F_y 2.2 and 3.2, T_x
0.9 and 1.2. With the force loops on from the twist's first step they tracked the closing impulse
and raised F_x to |z| 7.4 (hence ``force_window`` from 0.1 s). Before this graph (one nominal
successor per node, a recovery edge from lift, position control, a fixed bottle): quick mode 1.0
and 40/40, about 108 s; full mode (60 training trials per round, 90 test trials, 550 s) 1.0 and
150/150. Full mode now (60 training trials per round, 90 test and 90 perturbed trials, seed 0, 533
s wall on the shared CPU): ``success_rate`` 1.0 and 150/150 (90/90 choices, 60/60 failure
predictions), the per-step choice right on 79 % of the first lift test's steps and settled after
0.12 s (max 0.22 s), NLL margin at least 274; ``success_rate_perturbed`` 1.0 (n = 90, bottle moved
1.5-3.0 cm), 150/150; no invalid edge, no false halt.
"""

from __future__ import annotations

from jaxasm.sim.xla_flags import enable_mjx_cpu_flags

enable_mjx_cpu_flags()  # before JAX creates its CPU backend (this experiment runs MJX)

import time  # noqa: E402

import jax  # noqa: E402
import numpy as np  # noqa: E402

from experiments._common import log, parse_args, pyplot, save_figure, write_metrics  # noqa: E402
from experiments._render import save_rollouts  # noqa: E402
from jaxasm import asm  # noqa: E402
from jaxasm.sim import tasks  # noqa: E402
from jaxasm.sim.tasks import cap  # noqa: E402

SKILLS = cap.SKILLS


def main(argv=None):
    args = parse_args("manipulation_graph", __doc__.splitlines()[0], argv)
    n_train, n_test = (24, 24) if args.quick else (60, 90)
    key = jax.random.PRNGKey(args.seed)
    k_train, k_test, k_a1, k_a2, k_train2, k_a3 = jax.random.split(key, 6)
    k_pert, k_a4 = jax.random.split(jax.random.fold_in(key, 7))  # the perturbation test's
    task = tasks.load("cap")
    config, model = task.config, task.model
    dt = config.controller().dt(model.spec)
    n_steps = np.asarray(model.tables.n_steps)
    batch = max(n_train, n_test)  # one compiled batch size for training and test

    def inputs(k_model, k_angle, n):
        angles, bins = cap.sample_angles(config, k_angle, n)
        padded = np.concatenate([angles, angles[: batch - n]])
        states = cap.initial_states(config, model, task.mj_model, padded)
        return jax.random.split(k_model, batch), states, angles, bins

    params0 = task.demonstration(model).params  # placeholder statistics, the teacher everywhere
    keys, states, _, _ = inputs(k_train, k_a1, n_train)
    log(f"compiling the graph executor ({cap.horizon(config, model.spec)} steps, batch {batch})")
    t0 = time.perf_counter()
    compiled = (
        jax.jit(cap.rollouts, static_argnums=0)
        .lower(config, model, keys, states, params0)
        .compile({"xla_backend_optimization_level": 0})
    )
    t_compile = time.perf_counter() - t0

    def execute(k_model, k_angle, n, params):
        keys, states, angles, bins = inputs(k_model, k_angle, n)
        trace = jax.device_get(compiled(model, keys, states, params))
        return jax.tree.map(lambda a: np.asarray(a)[:n], trace), angles, bins

    # Training, incrementally as in Sec. 5.5.3 (module docstring).
    log(f"compiled in {t_compile:.0f} s; training round 1 (the teacher judges the lift test)")
    t0 = time.perf_counter()
    train1 = execute(k_train, k_a1, n_train, params0)
    stats1, _ = cap.fit_statistics(config, model, [train1[0]])
    log("training round 2 (the lift test's detector, the teacher elsewhere)")
    not_lift = tuple(n for n in SKILLS if n not in cap.LIFT_TESTS)
    params2 = cap.cap_params(stats1, cap.teacher_flags(not_lift), force_gain=1.0)
    train2 = execute(k_train2, k_a3, n_train, params2)
    stats, counts = cap.fit_statistics(config, model, [train1[0], train2[0]])
    t_train = time.perf_counter() - t0
    for k in range(cap.N_ASM):
        ok, bad = counts[k]
        log(f"  ASM {cap.ASM_NAMES[k]}: {ok} successful, {bad} failed executions")
    train_trials = [cap.analyse(config, model, *run)[0] for run in (train1, train2)]

    log(f"test run: {n_test} trials with the online detector and the manipulation graph")
    t0 = time.perf_counter()
    detector_only = cap.cap_params(stats, cap.teacher_flags(()), force_gain=1.0)
    trace, a_test, b_test = execute(k_test, k_a2, n_test, detector_only)
    t_test = time.perf_counter() - t0
    trials, decisions, edges, invalid = cap.analyse(config, model, trace, a_test, b_test, stats)

    log(f"perturbation test (Fig. 5.22): {n_test} new trials, the bottle moved during the twist")
    t0 = time.perf_counter()
    perturbed = detector_only._replace(perturb=jax.numpy.float32(1.0))
    trace_p, a_p, b_p = execute(k_pert, k_a4, n_test, perturbed)
    t_pert = time.perf_counter() - t0
    trials_p, decisions_p, _, invalid_p = cap.analyse(config, model, trace_p, a_p, b_p, stats)
    moved = np.linalg.norm(trace_p.world.bottle_shift[:, -1], axis=-1)

    correct = sum(d["correct"] for d in decisions)
    held = [d for d in decisions if d["truth"] == "held" and d["decision"] == "recover_or_halt"]
    held_fp = [d for d in held if d["decision_type"] == cap.DECISION_TYPES["lift_again"]]
    counts_out = {}
    for d in held:
        for name in d["signals_out"] or ():
            counts_out[name] = counts_out.get(name, 0) + 1
    angle = trace.world.cap_angle
    turned = [
        np.rad2deg(angle[b, st + n - 1] - angle[b, st])
        for b in range(n_test)
        for node, st, n, _ in cap.executions(trace.plan, b)
        if SKILLS[node] in ("twist", "twist_again") and n == n_steps[node]
    ]
    confusion = {
        f"{t}->{d}": sum(x["truth"] == t and x["decision"] == d for x in decisions)
        for t in ("free", "held")
        for d in ("continue_to_remove", "recover_or_halt")
    }
    false_alarms = {}
    for t in trials:
        if t["halted_in"] and t["halted_in"] != "lift_again":
            false_alarms[t["halted_in"]] = false_alarms.get(t["halted_in"], 0) + 1
    success = [t["success"] for t in trials]
    per_bin = {
        name: float(np.mean([t["success"] for t in trials if t["bin"] == name]))
        for name in config.bin_names
    }
    log(
        f"success {np.mean(success):.2f} ({per_bin}), branch accuracy {correct}/{len(decisions)}, "
        f"invalid edges {invalid}, confusion {confusion}, halts elsewhere {false_alarms}"
    )
    success_p = [t["success"] for t in trials_p]
    by_type_p = cap.accuracy_by_decision(decisions_p)
    log(
        f"perturbed: success {np.mean(success_p):.2f} (n = {n_test}), bottle moved "
        f"{100 * moved.min():.1f}-{100 * moved.max():.1f} cm, branch decisions {by_type_p}"
    )
    choices = [d for d in decisions if d["decision_type"] == cap.DECISION_TYPES["lift"]]
    settled = [d["settled_step"] * dt for d in choices if d["settled_step"] is not None]
    graph = cap.build_graph()
    metrics = {
        "success_rate": float(np.mean(success)),
        "branch_accuracy": float(correct / len(decisions)) if decisions else float("nan"),
        "n_trials": n_test,
        "branch_accuracy_by_decision": cap.accuracy_by_decision(decisions),
        # nodes with two or more nominal successors (the Eq. 5.11 choice among them)
        "nominal_successors": {
            n: list(graph.successors(n)) for n in SKILLS if len(graph.successors(n)) > 1
        },
        # the Eq. (5.11) choice at every step of the branch point (the first lift test)
        "successor_choice_per_step_correct": float(
            np.mean([d["per_step_correct"] for d in choices])
        )
        if choices
        else None,
        "successor_choice_settled_s": {
            f: float(g(settled)) if settled else None
            for f, g in (("mean", np.mean), ("max", np.max))
        },
        "successor_choice_score_margin_min": float(min(d["score_margin"] for d in choices))
        if choices
        else None,
        "success_rate_perturbed": float(np.mean(success_p)),
        "n_trials_perturbed": n_test,
        "branch_accuracy_perturbed": float(np.mean([d["correct"] for d in decisions_p]))
        if decisions_p
        else float("nan"),
        "branch_accuracy_by_decision_perturbed": by_type_p,
        "success_rate_per_bin_perturbed": {
            name: float(np.mean([t["success"] for t in trials_p if t["bin"] == name]))
            for name in config.bin_names
        },
        "perturbation_cm": {
            "mean": float(100 * moved.mean()),
            "min": float(100 * moved.min()),
            "max": float(100 * moved.max()),
        },
        "perturbed_halts": {
            t["halted_in"]: sum(u["halted_in"] == t["halted_in"] for u in trials_p)
            for t in trials_p
            if t["halted_in"]
        },
        "perturbed_invalid_edges": int(invalid_p),
        # median over trials of the largest |z| of each wrench feature in the first twist
        "twist_wrench_max_z": {
            "test": cap.twist_wrench_z(config, stats, trace),
            "perturbed": cap.twist_wrench_z(config, stats, trace_p),
        },
        "perturbed_diverged_trials": int(sum(t["diverged"] for t in trials_p)),
        "perturb_run_s": t_pert,
        "trials_perturbed": trials_p,
        "n_branch_decisions": len(decisions),
        "n_correct_branch_decisions": int(correct),
        "branch_confusion": confusion,
        "ambiguous_branch_decisions": int(sum(d["ambiguous"] for d in decisions)),
        # features out of the band at the predicted failure, over the held-cap lift tests
        "lift_test_signals_out": dict(sorted(counts_out.items(), key=lambda kv: -kv[1])),
        # s from the second lift test's onset to the predicted failure, held caps
        "lift_test_detection_time_s": {
            f: float(g([d["step"] * dt for d in held_fp])) if held_fp else None
            for f, g in (("mean", np.mean), ("max", np.max))
        },
        "success_rate_per_bin": per_bin,
        "recoveries_used": int(sum(t["recoveries"] for t in trials)),
        "halts": int(sum(t["final"] == "halt" for t in trials)),
        "halts_outside_lift_test": false_alarms,
        "invalid_edges_taken": int(invalid),
        "edges_taken": {f"{a}->{b}": n for (a, b), n in sorted(edges.items())},
        "diverged_trials": int(sum(t["diverged"] for t in trials)),
        "n_train": 2 * n_train,
        "train_success_rate_round1": float(np.mean([t["success"] for t in train_trials[0]])),
        "train_success_rate_round2": float(np.mean([t["success"] for t in train_trials[1]])),
        "asm_training_executions": {cap.ASM_NAMES[k]: counts[k] for k in range(cap.N_ASM)},
        "detector_rule_c_n_m": list(config.rule),
        "n_features": cap.N_FEATURES,
        "twist_deg": config.twist_deg,
        "cap_turn_per_twist_deg": {
            "mean": float(np.mean(turned)),
            "min": float(np.min(turned)),
            "max": float(np.max(turned)),
        },
        "release_truth_deg": config.release_deg,
        "control_dt": dt,
        "compile_s": t_compile,
        "train_run_s": t_train,
        "test_run_s": t_test,
        "trials": trials,
        "decisions": decisions,
    }
    figures(args, config, model, trace, trials, decisions, edges, stats)
    perturbation_figure(args, config, model, trace, trace_p)
    render_branch(args, task, trace, trials)
    write_metrics(args.dir, metrics)


def perturbation_figure(args, config, model, trace, trace_p):
    """Fig. 5.22 in numbers: the bottle's displacement, the wrist force and the hand's offset
    from the cap over grasp, first twist and first lift, perturbed trials against the test's."""
    plt = pyplot()
    dt = config.controller().dt(model.spec)
    n = cap.skill_steps(config, dt)
    end = n[0] + n[1] + n[2]
    t = np.arange(end) * dt
    labels = cap.feature_labels()
    j_f, j_p = labels.index("F_x"), labels.index("tool_pos_x")
    fig, axes = plt.subplots(1, 3, figsize=(16, 4))
    for tr, color, name in ((trace, "0.6", "not perturbed"), (trace_p, "tab:red", "perturbed")):
        shift = 100 * np.linalg.norm(tr.world.bottle_shift[:, :end], axis=-1)
        force = np.linalg.norm(tr.sensors.features[:, :end, j_f : j_f + 3], axis=-1)
        offset = 1000 * np.linalg.norm(tr.sensors.features[:, :end, j_p : j_p + 2], axis=-1)
        for k, y in enumerate((shift, force, offset)):
            axes[k].plot(t, y.T, color=color, lw=0.6, alpha=0.6)
            axes[k].plot([], [], color=color, label=name)
    for ax in axes:
        for x in (n[0] * dt, (n[0] + n[1]) * dt):
            ax.axvline(x, color="k", lw=0.6, ls="--")
    axes[0].set(title="bottle displacement [cm]", xlabel="t [s] (dashed: twist)")
    axes[1].set(title="wrist contact force |F| [N]", xlabel="t [s]", ylim=(0, 40))
    axes[2].set(title="grasp site to cap, horizontal [mm]", xlabel="t [s]")
    axes[0].legend(fontsize=7)
    fig.suptitle("Fig. 5.22: the bottle moved during the twist (grasp, twist, first lift test)")
    save_figure(fig, args.dir, "perturbation.png")


def render_branch(args, task, trace, trials):
    """A trial sent on to remove the cap beside one that took the recovery branch."""
    node = np.asarray(trace.plan.node)
    starts = np.pad(node[:, 1:] != node[:, :-1], ((0, 0), (1, 0)))  # a skill starts
    clean = [i for i, t in enumerate(trials) if t["success"] and not t["recoveries"]]
    branch = [i for i, t in enumerate(trials) if t["recoveries"] or t["halted_in"]]
    picks = {f"removed (trial {b})": b for b in clean[:1]}
    picks.update({f"recovery, {trials[b]['final']} (trial {b})": b for b in branch[:1]})
    save_rollouts(
        args,
        task,
        {name: (trace, b) for name, b in picks.items()},
        "graph",
        "the cap task through the manipulation graph: a trial the lift test sent on to remove "
        "the cap, one that took the recovery branch (Sec. 5.5.3-5.5.4; red frame: next skill)",
        n_frames=32,
        marks={name: starts[b] for name, b in picks.items()},
    )


def figures(args, config, model, trace, trials, decisions, edges, stats):
    plt = pyplot()
    dt = config.controller().dt(model.spec)
    graph = cap.build_graph()
    # 1. the graph with the edges the test trials took
    pos = {
        "grasp": (0, 1),
        "twist": (1, 1),
        "lift": (2, 1),
        "remove": (3.5, 0.5),
        "regrasp": (2, 0),
        "twist_again": (1, 0),
        "lift_again": (2.7, -0.6),
    }
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(15, 5.5), gridspec_kw={"width_ratios": [1, 1.4]})
    for es, color in ((graph.edges, "k"), (graph.recovery_edges, "r")):
        for a, b in es:
            n = edges.get((a, b), 0)
            style = dict(arrowstyle="-|>", color=color, lw=0.8 + 0.4 * n, alpha=1 if n else 0.35)
            ax.annotate("", xy=pos[b], xytext=pos[a], arrowprops=style)
            mx, my = (pos[a][0] + pos[b][0]) / 2, (pos[a][1] + pos[b][1]) / 2
            ax.text(mx + 0.1, my + 0.06, str(n), color=color, fontsize=9, ha="center")
    halts = {}
    for t in trials:
        if t["halted_in"]:
            halts[t["halted_in"]] = halts.get(t["halted_in"], 0) + 1
    for name, (x, y) in pos.items():
        label = name + (f"\nhalt: {halts[name]}" if name in halts else "")
        box = dict(boxstyle="round", fc="lightyellow", ec="k")
        ax.text(x, y, label, ha="center", va="center", fontsize=9, bbox=box)
    ax.set(xlim=(-0.5, 4.2), ylim=(-1.0, 1.5), title="manipulation graph: edges taken (test)")
    ax.axis("off")
    # 2. per-trial timeline
    colors = plt.cm.tab10(np.arange(len(SKILLS)))
    marks = {asm.graph.RECOVER: ("rx", 6), asm.graph.HALT: ("ks", 5), asm.graph.DONE: ("g*", 7)}
    short = {"first_twist": "1 twist", "second_twist": "2 twists", "stuck": "stuck"}
    n_trials = trace.plan.node.shape[0]
    for b in range(n_trials):
        for node, start, length, outcome in cap.executions(trace.plan, b):
            ax2.barh(b, length * dt, left=start * dt, color=colors[node], height=0.8)
            if outcome in marks:
                ax2.plot((start + length) * dt, b, marks[outcome][0], ms=marks[outcome][1])
        ax2.text(-0.05, b, short[trials[b]["bin"]], ha="right", va="center", fontsize=6)
    for k, name in enumerate(SKILLS):
        ax2.barh(-10, 0, color=colors[k], label=name)
    for (m, ms), label in zip(marks.values(), ("failure -> recover", "halt", "done")):
        ax2.plot([], [], m, ms=ms, label=label)
    ax2.set_yticks([])
    ax2.set(xlim=(-0.6, None), ylim=(-1, n_trials), xlabel="t [s]", ylabel="test trial")
    ax2.set_title("skills executed and graph outcomes")
    ax2.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.suptitle("Sec. 5.5.3: unscrewing a cap, sequenced by the manipulation graph")
    save_figure(fig, args.dir, "manipulation_graph.png")

    # 3. sensor signals at the branch point (the lift test)
    labels = cap.feature_labels()
    show = [labels.index("F_z"), labels.index("tool_pos_z"), labels.index("knuckle_1")]
    lift = SKILLS.index("lift")
    fig, axes = plt.subplots(1, len(show) + 1, figsize=(19, 4))
    t_axis = np.arange(int(model.tables.n_steps[lift])) * dt
    zc = float(asm.critical_value(config.rule[0]))
    for ax, j in zip(axes[:-1], show):
        mu = np.asarray(stats.mean[cap.ASM_OF[lift], : len(t_axis), j])
        sd = np.asarray(stats.std[cap.ASM_OF[lift], : len(t_axis), j])
        band = dict(color="gray", alpha=0.3, label="lift: train mean +- z_c sigma")
        ax.fill_between(t_axis, mu - zc * sd, mu + zc * sd, **band)
        ax.plot(t_axis, mu, "k-", lw=1)
        for d in decisions:
            b = d["trial"]
            segs = [s for s in cap.executions(trace.plan, b) if SKILLS[s[0]] == d["skill"]]
            _, start, length, _ = segs[0]
            y = trace.sensors.features[b, start : start + length, j]
            color = "tab:green" if d["truth"] == "free" else "tab:red"
            ax.plot(t_axis[:length], y, color=color, lw=0.7, alpha=0.8)
            if d["decision"] == "recover_or_halt":
                ax.plot(t_axis[length - 1], y[-1], "kx", ms=4)
        ax.set(title=labels[j], xlabel="t in lift test [s]")
    axes[0].plot([], [], color="tab:green", label="cap free")
    axes[0].plot([], [], color="tab:red", label="cap held")
    axes[0].plot([], [], "kx", label="failure predicted")
    axes[0].legend(fontsize=7)
    # 4. the Eq. (5.11) comparison of lift's two nominal successors at every step
    ax = axes[-1]
    for d in decisions:
        if d["skill"] != "lift":
            continue
        b = d["trial"]
        _, start, length, _ = next(
            s for s in cap.executions(trace.plan, b) if SKILLS[s[0]] == "lift"
        )
        sc = trace.plan.scores[b, start : start + length]
        gap = sc[:, cap.IF_HELD] - sc[:, cap.IF_FREE]
        color = "tab:green" if d["truth"] == "free" else "tab:red"
        ax.plot(t_axis[:length], gap, color=color, lw=0.7, alpha=0.8)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_yscale("symlog", linthresh=10.0)
    ax.set(
        title="Eq. (5.11): NLL(regrasp) - NLL(remove)\n(> 0: remove chosen)",
        xlabel="t in lift test [s]",
    )
    fig.suptitle(
        "signals at the lift tests, test trials (band: the first lift test's statistics, both "
        "outcomes; x: failure predicted at the second, with its own statistics)"
    )
    save_figure(fig, args.dir, "branch_signals.png")


if __name__ == "__main__":
    main()
