"""Unscrewing a cap that may or may not come off, sequenced by a manipulation graph (Sec. 5.5.3).

The task is ``jaxasm.sim.tasks.cap`` (registered as ``"cap"``: the scene, the seven skills, the
graph grasp -> twist -> lift -> remove with the recovery regrasp -> twist_again -> lift_again,
the controller, the 42 features and the per-step graph decision, all in its docstring). This
script trains the ASMs' statistics and tests the graph, every trial one vmapped MJX program.

Protocol: training in two rounds of the same compiled program. Round 1: a teacher instead of the
detector says whether each lift test failed (from the simulator's cap height, at the lift's end);
the statistics of each ASM are fit on its successful executions (``cap.fit_statistics``, std
floored at the sensors' resolution). Round 2 (new trials): the lift test runs with its detector,
so the recovery is taught from the states in which the detector actually hands over (early in
the lift), the teacher watching the other skills; the statistics are refit on both rounds
(Sec. 5.5.3: recovery behaviours are taught after the failure was observed). The test trials
(other random cap angles, knob friction and cap mass) run with the detector everywhere.

Metrics (``metrics.json``): ``success_rate`` (trials whose end is correct: the cap removed when it
was releasable within two twists, a halt with the cap on when it was stuck), ``branch_accuracy``
(correct branch decisions at the lift tests / lift tests decided; correct = recover when the cap
was still held by the thread at that lift, switch to remove when it was free), ``n_trials``
(test trials), plus the confusion of branch decisions, recoveries used, halts, false alarms in
other skills, diverged trials and the release angle.

Measured (2-core CPU, seed 0): quick mode (24 training + 24 test trials) ``success_rate`` 1.0 and
``branch_accuracy`` 40/40; full mode (60 training trials per round, 90 test trials, 550 s)
``success_rate`` 1.0 and 150/150 branch decisions (60 free caps sent on to remove, 90 held caps
to the recovery or the halt), no invalid edge. Quick mode after the move into the task module:
every count the same, cap turn per twist 69.076 -> 69.075 deg (the model's arrays are now jit
arguments, not constants: float rounding, amplified by the contacts).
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
    train2 = execute(k_train2, k_a3, n_train, cap.CapParams(stats1, cap.teacher_flags(not_lift)))
    stats, counts = cap.fit_statistics(config, model, [train1[0], train2[0]])
    t_train = time.perf_counter() - t0
    for k in range(cap.N_ASM):
        log(f"  ASM {SKILLS[k]}: {counts[k][0]} successful, {counts[k][1]} failed executions")
    train_trials = [cap.analyse(config, model, *run)[0] for run in (train1, train2)]

    log(f"test run: {n_test} trials with the online detector and the manipulation graph")
    t0 = time.perf_counter()
    detector_only = cap.CapParams(stats, cap.teacher_flags(()))
    trace, a_test, b_test = execute(k_test, k_a2, n_test, detector_only)
    t_test = time.perf_counter() - t0
    trials, decisions, edges, invalid = cap.analyse(config, model, trace, a_test, b_test, stats)

    correct = sum(d["correct"] for d in decisions)
    held = [d for d in decisions if d["truth"] == "held" and d["decision"] == "recover_or_halt"]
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
    metrics = {
        "success_rate": float(np.mean(success)),
        "branch_accuracy": float(correct / len(decisions)) if decisions else float("nan"),
        "n_trials": n_test,
        "n_branch_decisions": len(decisions),
        "n_correct_branch_decisions": int(correct),
        "branch_confusion": confusion,
        "ambiguous_branch_decisions": int(sum(d["ambiguous"] for d in decisions)),
        # features out of the band at the predicted failure, over the held-cap lift tests
        "lift_test_signals_out": dict(sorted(counts_out.items(), key=lambda kv: -kv[1])),
        # s from the lift test's onset to the predicted failure, held caps
        "lift_test_detection_time_s": {
            f: float(g([d["step"] * dt for d in held])) if held else None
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
        "asm_training_executions": {SKILLS[k]: counts[k] for k in range(cap.N_ASM)},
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
    render_branch(args, task, trace, trials)
    write_metrics(args.dir, metrics)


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
    fig, axes = plt.subplots(1, len(show), figsize=(15, 4))
    t_axis = np.arange(int(model.tables.n_steps[lift])) * dt
    zc = float(asm.critical_value(config.rule[0]))
    for ax, j in zip(axes, show):
        mu = np.asarray(stats.mean[cap.ASM_OF[lift], : len(t_axis), j])
        sd = np.asarray(stats.std[cap.ASM_OF[lift], : len(t_axis), j])
        band = dict(color="gray", alpha=0.3, label="train mean +- z_c sigma")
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
    fig.suptitle("signals at the branch point (lift test), test trials")
    save_figure(fig, args.dir, "branch_signals.png")


if __name__ == "__main__":
    main()
