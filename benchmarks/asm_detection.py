"""Failure detection of Table 5.1: batched over many traces, and the online step's latency.

Run as ``python -m benchmarks.asm_detection [--quick] [--json PATH]``.

Statistics are fitted from 100 synthetic training trials of 100 aligned steps x 132 signals (the
thesis's box-flip recording). Test traces are drawn from those statistics, a quarter of them
drifting out of the band from a random step. The thesis rule c = 1e-8, n = 3, m = 5 throughout.

* batched: ``jax.jit(jax.vmap(detect_failure))`` over 10,000 traces (1,000 with ``--quick``), the
  trace array already on the device; compilation excluded (warm-up calls first).
* cumulative sums: the loop-free ``failure_condition`` vmapped, first alarm taken (the
  formulation ``detect_failure`` does not use, because it is slower on CPU).
* NumPy: the cumulative-sum algorithm in NumPy, for context.
* online step: one jitted ``detector_step`` call from Python, as a control loop would make it
  (dispatch and waiting for the result included), after compilation; median, 99th percentile and
  maximum over individually timed calls. Two ways: every argument passed per call, and the
  statistics and rule bound once into a jitted closure. A 300 Hz loop has 3.3 ms per cycle.

The machine these numbers come from may be shared with other jobs: compare rows of one run.
"""

from __future__ import annotations

import argparse
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import ndtri

from benchmarks._timing import machine_info, time_call, write_json
from jaxasm import asm

N_TRAIN, N_STEPS, N_SIGNALS = 100, 100, 132
N_TEST, N_TEST_QUICK = 10_000, 1_000
CONFIDENCE, N_CONSECUTIVE, M_SIGNALS = 1e-8, 3, 5
DEFAULT_JSON = "benchmarks/results/asm_detection.json"


def make_data(n_test: int, seed: int = 0):
    """Statistics from synthetic training trials and ``n_test`` test traces [n_test, T, S]."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, N_STEPS)[:, None]
    profile = np.sin(
        2 * np.pi * (t * rng.uniform(0.5, 2, N_SIGNALS) + rng.uniform(0, 1, N_SIGNALS))
    )
    scale = rng.uniform(0.05, 0.5, N_SIGNALS)
    train = profile + scale * rng.standard_normal((N_TRAIN, N_STEPS, N_SIGNALS))
    costs = rng.uniform(0, 1.2, N_TRAIN)
    stats = asm.fit_statistics(train.astype(np.float32), costs.astype(np.float32), 1.0)

    key_noise, key_onset, key_fail = jax.random.split(jax.random.key(seed), 3)

    @jax.jit
    def draw():
        noise = jax.random.normal(key_noise, (n_test, N_STEPS, N_SIGNALS), jnp.float32)
        onset = jax.random.randint(key_onset, (n_test, 1, 1), 20, N_STEPS)
        fails = jax.random.uniform(key_fail, (n_test, 1, 1)) < 0.25
        steps = jnp.arange(N_STEPS)[None, :, None]
        drift = jnp.where(fails & (steps >= onset), 0.5 * (steps - onset + 1), 0.0)
        return stats.mean[None] + stats.std[None] * (noise + drift)

    traces = jax.block_until_ready(draw())
    return stats, traces


def detect_numpy(mean, std, traces, confidence, n, m):
    """The batched algorithm in NumPy: out-of-band flags, cumulative sums, first alarm."""
    z_crit = -float(ndtri(confidence / 2))
    out = np.abs((traces - mean) / std) > z_crit
    cum = np.concatenate(
        [np.zeros((traces.shape[0], 1, traces.shape[2]), np.int32), np.cumsum(out, 1, np.int32)],
        axis=1,
    )
    held = (cum[:, n:] - cum[:, :-n]) == n  # runs ending at steps n - 1 .. T - 1
    alarm = held.sum(-1) > m
    failed = alarm.any(-1)
    return failed, np.where(failed, alarm.argmax(-1) + n - 1, -1)


def cumsum_detector(stats, trace, confidence, n, m):
    """(failed, step) from the loop-free cumulative-sum form ``failure_condition``."""
    alarm = asm.failure_condition(stats, trace, confidence, n, m)
    failed = alarm.any()
    return failed, jnp.where(failed, jnp.argmax(alarm), -1)


def _latencies(step, state, sample, n_calls: int) -> dict:
    """Individually timed calls ``state = step(state, sample, t)``, t cycling over the steps."""
    for t in range(20):  # compile and warm up
        state = jax.block_until_ready(step(state, sample, t))
    times = np.empty(n_calls)
    for i in range(n_calls):
        start = time.perf_counter()
        state = jax.block_until_ready(step(state, sample, i % N_STEPS))
        times[i] = time.perf_counter() - start
    return {
        "median_s": float(np.median(times)),
        "p99_s": float(np.percentile(times, 99)),
        "max_s": float(times.max()),
        "n_calls": n_calls,
        "mean_via_time_call_s": time_call(step, state, sample, 7, repeats=5, number=200),
    }


def step_latency(stats, n_calls: int) -> dict:
    """Wall-clock latency of one jitted online step from Python (dispatch included), seconds.

    Two ways to call it: every argument passed on each call (``jax.jit(detector_step)``), and the
    statistics and rule bound once into a jitted closure, as a control loop would do (fewer
    arguments to hand over per call).
    """
    rng = np.random.default_rng(1)
    sample = (
        np.asarray(stats.mean[50]) + np.asarray(stats.std[50]) * rng.standard_normal(N_SIGNALS)
    ).astype(np.float32)
    rule = (CONFIDENCE, N_CONSECUTIVE, M_SIGNALS)
    full = jax.jit(asm.detector_step)
    bound = jax.jit(lambda state, x, t: asm.detector_step(stats, state, x, t, *rule))
    state = asm.init_detector(stats)
    return {
        "all_arguments": _latencies(
            lambda st, x, t: full(stats, st, x, t, *rule), state, sample, n_calls
        ),
        "stats_bound": _latencies(bound, state, sample, n_calls),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="1,000 test traces, fewer repeats")
    parser.add_argument("--json", default=DEFAULT_JSON)
    args = parser.parse_args(argv)
    n_test = N_TEST_QUICK if args.quick else N_TEST
    repeats = 3 if args.quick else 5

    stats, traces = make_data(n_test)
    rule = (CONFIDENCE, N_CONSECUTIVE, M_SIGNALS)
    batched = jax.jit(jax.vmap(asm.detect_failure, in_axes=(None, 0, None, None, None)))
    cumsum_form = jax.jit(jax.vmap(cumsum_detector, in_axes=(None, 0, None, None, None)))

    failed, step = jax.block_until_ready(batched(stats, traces, *rule))
    failed_cumsum, step_cumsum = cumsum_form(stats, traces, *rule)
    host = np.asarray(traces)
    failed_np, step_np = detect_numpy(np.asarray(stats.mean), np.asarray(stats.std), host, *rule)
    agree = bool(
        np.array_equal(failed, failed_cumsum)
        and np.array_equal(step, step_cumsum)
        and np.array_equal(failed, failed_np)
        and np.array_equal(step, step_np)
    )

    t_batched = time_call(batched, stats, traces, *rule, repeats=repeats, warmup=1)
    t_cumsum = time_call(cumsum_form, stats, traces, *rule, repeats=repeats, warmup=1)
    t_numpy = time_call(
        detect_numpy,
        np.asarray(stats.mean),
        np.asarray(stats.std),
        host,
        *rule,
        repeats=max(2, repeats - 2),
        warmup=0,
    )
    latency = step_latency(stats, 2000 if args.quick else 10000)

    values = n_test * N_STEPS * N_SIGNALS
    rows = [
        {"form": name, "seconds": s, "traces_per_s": n_test / s, "values_per_s": values / s}
        for name, s in (
            ("batched (vmap of detect_failure)", t_batched),
            ("cumulative sums (vmap of failure_condition)", t_cumsum),
            ("NumPy, cumulative sums", t_numpy),
        )
    ]
    print(f"{n_test:,} traces x {N_STEPS} steps x {N_SIGNALS} signals, c, n, m = {rule}")
    print(f"{'form':<50} {'seconds':>9} {'traces/s':>12}")
    for r in rows:
        print(f"{r['form']:<50} {r['seconds']:>9.4f} {r['traces_per_s']:>12,.0f}")
    print(f"forms agree exactly: {agree}; detected {int(np.sum(failed)):,} of {n_test:,}")
    for name, lat in latency.items():
        print(
            f"online step, {name.replace('_', ' ')} (jit, dispatch included): median "
            f"{lat['median_s'] * 1e6:.1f} us, p99 {lat['p99_s'] * 1e6:.1f} us, "
            f"max {lat['max_s'] * 1e6:.1f} us (300 Hz budget: 3333 us)"
        )
    path = write_json(
        args.json,
        {
            "benchmark": "asm_detection",
            "machine": machine_info(),
            "settings": {
                "n_test": n_test,
                "n_steps": N_STEPS,
                "n_signals": N_SIGNALS,
                "n_train": N_TRAIN,
                "confidence": CONFIDENCE,
                "n_consecutive": N_CONSECUTIVE,
                "m_signals": M_SIGNALS,
                "repeats": repeats,
                "dtype": str(traces.dtype),
            },
            "rows": rows,
            "forms_agree": agree,
            "n_detected": int(np.sum(failed)),
            "online_step": latency,
        },
    )
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
