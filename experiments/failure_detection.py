"""Online failure detection for the learned box flip from robot signals (thesis Sec. 5.2.1).

Table 5.1, Figs. 5.1-5.2. The learned box-flip skill (the checkpoint ``<out>/skills/box_flip``
written by pi2_box_flip if present, else learned here with the same function, settings and
thesis-like environments, ``box_flip.learn``) is executed without exploration in environments of
the wide range (box pose, friction x0.7-1.3, mass x0.8-1.2), so the test set holds failures. Every
robot signal is recorded: position, velocity and effort of the 12 pose servos, both gripper
accelerometers and the four pad pressure sensors (46 signals; the thesis had 132 from two 7-DOF
arms and 4 x 22 pad cells). The box IMU and pose define success (Sec. 4.3.6 criterion) and are
NOT detector inputs. Each recording is aligned to 100 samples (``asm.align_trace``).

Table 5.1: the trials are split into a training and a test half; the weighted statistics are fit
on the training trials with the ASM cost phi = phi_T of Eq. (4.6) for successes (f = 0, so the
overshoot term alone) and w2 + phi_T for failures, critical cost phi_c = w2 (every failure is at
or above it, so only successes count, weighted (phi_c - phi) / phi_c). The test trials are
presented to the detector (batched form; the online form gives the same answer) with the thesis
parameters c = 1e-8, n = 3, m = 5 and a sweep over c, n and m.

Metrics: ``recall`` (detected failures / failures), ``false_positive_rate`` (detected successes /
successes), ``mean_detection_time_s`` (seconds from the start, over detected failures),
``n_train``, ``n_test``, ``n_signals``, ``n_failures_test`` (the contract), plus the lead time of
the detection before the box fell back (for failures whose box rose by more than 0.3 rad and fell
back: time of its highest roll minus detection time), ``by_failure_type`` (test failures and
detections per ``box_flip.FAILURE_TYPES`` entry: slid, fell back, chopstick slip, overshot,
dropped) and the sweep. The failure types come from ground truth the detector never sees, the
box roll and MuJoCo contact sensors between each chopstick and the box
(``BoxWorld.tip_contact``), and from the pads (a chopstick dropped from its gripper); a
chopstick slip (the thesis's failure) is a box that rose and had lost both chopsticks at its
highest roll.

Measured (quick, seed 0, 2-core CPU, 25 s): 400 recorded trials of the learned flip in the wide
range (64 % successes), 200 test trials with 78 failures; thesis parameters: recall 0.910
(71 / 78), no false positive (0 / 122), mean detection 2.27 s after the start (thesis: 11 / 11,
none, 2.4 s). Per type: slid 68 / 68, chopstick slip 1 / 1, fell back 2 / 9 (no chopstick
dropped, none overshot). The missed fall-backs are near-balance flips: the box peaks at
1.13-1.18 rad (the balance point is 1.17) at the end of the push (3.07 s) with a chopstick
still touching it, then falls away from the tips; during the push at most 1-5 signals leave the
band (the successes reach 17 at single steps), and after the peak none does, so no robot signal
of this set tells them from a success. The sweep reaches recall 1.0 only at a false-positive
rate of 9 % or more (c = 1e-2).
"""

from __future__ import annotations

from jaxasm.sim.xla_flags import enable_mjx_cpu_flags

enable_mjx_cpu_flags()  # before JAX creates its CPU backend (full mode runs MJX)

import itertools  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from experiments._common import log, parse_args, pyplot, save_figure, write_metrics  # noqa: E402
from experiments._render import save_rollouts  # noqa: E402
from jaxasm import asm  # noqa: E402
from jaxasm.sim import tasks  # noqa: E402
from jaxasm.sim.tasks import box_flip  # noqa: E402

N_SAMPLES = 100
THESIS = (1e-8, 3, 5)  # c, n, m
SWEEP_C = (1e-2, 1e-4, 1e-6, 1e-8, 1e-10)
SWEEP_N = (1, 3, 5, 10)
SWEEP_M = (0, 2, 5, 10, 20)
SEED_RECORD = 11
ROSE = box_flip.ROSE  # rad: a failure whose box rose this far and fell back has a "fall" time


def learned_policy(settings, skill_dir, key):
    """The learned box-flip DMP: the skill saved by pi2_box_flip in ``skill_dir`` if it matches
    this task, else learned here (``box_flip.learn`` in the thesis-like environments, the same
    settings and key as pi2_box_flip).

    Returns:
        (params, source) with source ``"checkpoint"`` or ``"learned"``.
    """
    from jaxasm.skills import load_skill

    task = tasks.load("box_flip", randomization=box_flip.THESIS_LIKE)
    config = task.config
    if skill_dir is not None and (Path(skill_dir) / "CURRENT").exists():
        skill = load_skill(skill_dir)
        if skill.config == config.dmp_config and skill.metadata.get("duration") == config.horizon:
            return skill.params, "checkpoint"
        log(f"skill in {skill_dir} does not match these settings; learning again")
    return box_flip.learn(task, settings, key, log=log).state.params, "learned"


def summarise(failed, step, success, gamma, dt_sample, dt_sim, kinds=None):
    """``asm.detection_rates``, the lead time before the box fell back (and failures per type
    with ``kinds``)."""
    res = asm.detection_rates(failed, step, success, dt_sample)
    hit, rose = failed & ~success, gamma.max(1) > ROSE
    peak_t = gamma.argmax(1) * dt_sim + dt_sim
    lead = (peak_t - step * dt_sample)[hit & rose]
    res.update(
        mean_lead_before_fall_s=float(lead.mean()) if lead.size else float("nan"),
        n_rose_and_fell=int((~success & rose).sum()),
    )
    if kinds is not None:
        res["by_failure_type"] = {
            name: {"n": int((kinds == i).sum()), "detected": int((hit & (kinds == i)).sum())}
            for i, name in enumerate(box_flip.FAILURE_TYPES[1:], 1)
        }
    return res


def plot_recorded(task, traces, success, gamma, out_dir):
    """The recorded signals (first 16) and box rolls when no statistics can be fitted."""
    plt = pyplot()
    names = task.model.robot_names
    t_al = np.arange(N_SAMPLES) * task.config.horizon / (N_SAMPLES - 1)
    fig, axes = plt.subplots(4, 5, figsize=(18, 11))
    for i, ax in enumerate(axes.ravel()[:-1]):
        s_i = i * len(names) // 19
        for k in range(min(60, len(success))):
            ax.plot(t_al, traces[k, :, s_i], "g" if success[k] else "r", alpha=0.3, lw=0.7)
        ax.set_title(names[s_i], fontsize=9)
    ax = axes.ravel()[-1]
    t_sim = (np.arange(gamma.shape[1]) + 1) * task.config.dt
    for k in range(min(60, len(success))):
        ax.plot(t_sim, gamma[k], "g" if success[k] else "r", alpha=0.3, lw=0.7)
    ax.set_title("|box roll| [rad] (not a detector input)", fontsize=9)
    fig.suptitle(f"recorded trials: {success.sum()} successful (green) of {len(success)}")
    save_figure(fig, out_dir, "signals_recorded.png")


def main(argv=None):
    args = parse_args("failure_detection", __doc__.splitlines()[0], argv)
    settings = box_flip.QUICK if args.quick else box_flip.FULL
    t_start = time.perf_counter()
    task = tasks.load("box_flip")
    names, dt_sim = task.model.robot_names, task.config.dt
    key = jax.random.key(args.seed)
    params, source = learned_policy(settings, Path(args.out) / "skills" / "box_flip", key)
    n_rec = 400 if args.quick else 2048  # half of them test trials (>= 200, issue 19)
    log(f"learned box flip ({source}); recording {n_rec} randomised trials")
    run = box_flip.runner(task, settings.backend, nthread=settings.nthread)
    traces, success, phi_t, gamma, n_div, qpos, kinds = box_flip.record_signals(
        task, run, params, jax.random.fold_in(key, SEED_RECORD), n_rec, settings.chunk, N_SAMPLES
    )
    n = len(success)
    half = n // 2
    train, test = slice(0, half), slice(half, n)
    log(
        f"{n} valid trials ({n_div} diverged, dropped), success {success.mean():.3f}; "
        f"train {half} ({success[train].sum()} successes), test {n - half} "
        f"({(~success[test]).sum()} failures)"
    )
    n_signals = traces.shape[-1]
    dt_sample = task.config.horizon / (N_SAMPLES - 1)
    base = {
        "n_train": half,
        "n_test": n - half,
        "n_signals": n_signals,
        "n_failures_test": int((~success[test]).sum()),
        "n_successes_train": int(success[train].sum()),
        "n_diverged_dropped": n_div,
        "success_rate_recorded": float(success.mean()),
        "skill_source": source,
        "signals": list(names),
        "parameters_thesis": {"c": THESIS[0], "n": THESIS[1], "m": THESIS[2]},
    }
    if success[train].sum() < 2:
        log("fewer than 2 successful training trials: no statistics can be fitted")
        plot_recorded(task, traces, success, gamma, args.dir)
        nan = float("nan")
        write_metrics(
            args.dir,
            {**base, "recall": nan, "false_positive_rate": nan, "mean_detection_time_s": nan,
             "note": "the learned skill (almost) never succeeds in these trials",
             "wall_s": time.perf_counter() - t_start},
        )  # fmt: skip
        return
    w2 = box_flip.W2
    # A success has f = 0, so its phi_T is the overshoot term alone (< w2); failures are charged
    # w2 on top, so they never count.
    overshoot = box_flip.W1 * np.maximum(gamma.max(1) - np.pi / 2, 0.0) ** 10
    cost = np.where(success, overshoot, w2 + phi_t)
    stats = asm.fit_statistics(jnp.asarray(traces[train]), jnp.asarray(cost[train]), w2)
    c, n_c, m_s = THESIS
    failed, step = asm.detect_failures(stats, traces[test], c, n_c, m_s)
    res = summarise(failed, step, success[test], gamma[test], dt_sample, dt_sim, kinds[test])
    # The online form, step by step, on the test traces (must agree with the batched form).
    online = jax.jit(
        jax.vmap(
            lambda tr: jax.lax.scan(
                lambda s, xt: (asm.detector_step(stats, s, xt[1], xt[0], c, n_c, m_s), None),
                asm.init_detector(stats),
                (jnp.arange(N_SAMPLES), tr),
            )[0]
        )
    )(jnp.asarray(traces[test]))
    agree = bool(
        np.array_equal(np.asarray(online.failed), failed)
        and np.array_equal(np.asarray(online.step), step)
    )
    log(
        f"c={c:g}, n={n_c}, m={m_s}: recall {res['recall']:.3f}, false positives "
        f"{res['false_positive_rate']:.3f}, mean detection {res['mean_detection_time_s']:.2f} s "
        f"(online form agrees: {agree})"
    )
    sweep = []
    for cc, nn, mm in itertools.product(SWEEP_C, SWEEP_N, SWEEP_M):
        f, s = asm.detect_failures(stats, traces[test], cc, nn, mm)
        sweep.append({"c": cc, "n": nn, "m": mm, **summarise(f, s, success[test], gamma[test],
                                                               dt_sample, dt_sim)})  # fmt: skip

    plt = pyplot()
    t_al = np.arange(N_SAMPLES) * dt_sample
    z = np.abs((traces[train] - np.asarray(stats.mean)) / np.asarray(stats.std))
    # Fig. 5.1: the signals that separate failures best in training (largest mean |z| of the
    # failed training trials), with the weighted mean +- one std of the successes.
    fail_tr = ~success[train]
    score = z[fail_tr].mean(axis=(0, 1)) if fail_tr.any() else z.mean(axis=(0, 1))
    show = np.argsort(-score)[:16]
    fig, axes = plt.subplots(4, 4, figsize=(16, 11), sharex=True)
    for ax, s_i in zip(axes.ravel(), show):
        tr = traces[train][:, :, s_i]
        for k in range(tr.shape[0]):
            ax.plot(t_al, tr[k], color="g" if success[train][k] else "r", alpha=0.25, lw=0.7)
        mu, sd = np.asarray(stats.mean)[:, s_i], np.asarray(stats.std)[:, s_i]
        ax.plot(t_al, mu, "k--", lw=1)
        ax.plot(t_al, mu + sd, "k-", lw=0.8)
        ax.plot(t_al, mu - sd, "k-", lw=0.8)
        ax.set_title(names[s_i], fontsize=9)
    fig.suptitle(
        f"Fig. 5.1: training trials ({success[train].sum()} successful green, "
        f"{fail_tr.sum()} failed red), weighted mean (dashed) +- std of the successes"
    )
    save_figure(fig, args.dir, "signals_training.png")
    # Fig. 5.2: test failures against the band, detection times shaded.
    fig, axes = plt.subplots(2, 3, figsize=(15, 7))
    fail_te = np.flatnonzero(~success[test])
    for ax, s_i in zip(axes.ravel()[:5], show[:5]):
        mu, sd = np.asarray(stats.mean)[:, s_i], np.asarray(stats.std)[:, s_i]
        ax.fill_between(t_al, mu - 6 * sd, mu + 6 * sd, color="b", alpha=0.2, label="+-6 std")
        for k in fail_te[:30]:
            ax.plot(t_al, traces[test][k, :, s_i], "r", alpha=0.4, lw=0.7)
        hit = failed[fail_te]
        if hit.any():
            td = step[fail_te][hit] * dt_sample
            ax.axvspan(td.min(), td.max(), color="grey", alpha=0.2)
            ax.axvline(td.mean(), color="k", ls=":")
        ax.set_title(names[s_i], fontsize=9)
    ax = axes.ravel()[5]
    t_sim = (np.arange(gamma.shape[1]) + 1) * dt_sim
    for k in fail_te[:30]:
        ax.plot(t_sim, gamma[test][k], "r", alpha=0.4, lw=0.7)
        if failed[k]:
            ax.plot(step[k] * dt_sample, np.interp(step[k] * dt_sample, t_sim, gamma[test][k]),
                    "kx")  # fmt: skip
    ax.set(xlabel="t [s]", ylabel="|box roll| [rad] (not a detector input)")
    ax.set_title("test failures, x = detection", fontsize=9)
    fig.suptitle(
        f"Fig. 5.2: {len(fail_te)} test failures, {res['n_detected']} detected "
        f"(c={c:g}, n={n_c}, m={m_s}), mean {res['mean_detection_time_s']:.2f} s after start"
    )
    save_figure(fig, args.dir, "detections.png")
    picks = {f"detected at {step[k] * dt_sample:.2f} s": k for k in fail_te[failed[fail_te]][:1]}
    picks.update({f"success (trial {k})": k for k in np.flatnonzero(success[test])[:1]})
    steps = np.arange(gamma.shape[1])  # red frames: the detector has raised its alarm
    save_rollouts(args, task, {n: (qpos[test], k) for n, k in picks.items()}, "detection",
                  "a test failure the ASM detected (Table 5.1, thesis parameters) and a success",
                  marks={n: steps * dt_sim >= step[k] * dt_sample for n, k in picks.items()
                         if failed[k]})  # fmt: skip
    write_metrics(args.dir, {**base, **res, "online_agrees_with_batched": agree, "sweep": sweep,
                             "wall_s": time.perf_counter() - t_start})  # fmt: skip


if __name__ == "__main__":
    main()
