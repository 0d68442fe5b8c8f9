"""Failure detection from sensor statistics (Table 5.1, online testing), batched and online.

At aligned step t, signal s is *out* when its z-score z = (x - mu) / sigma exceeds the two-sided
critical value, |z| > z_c = Phi^-1(1 - c/2), c the significance level ``confidence``. A signal's
run is the number of consecutive steps, ending at t, that it has been out (runs are counted per
signal and reset when the signal comes back in). Failure is declared at the first step t at which
MORE than ``m_signals`` signals have runs of at least ``n_consecutive`` steps; since a run needs
n steps, the earliest possible detection is step n - 1.

``detector_step`` (with ``init_detector``) carries the run lengths through a control loop one
sample at a time. ``detect_failure`` evaluates a whole aligned trace: a ``lax.scan`` of the same
per-step update, so the two agree exactly by construction, and ``jax.vmap`` batches it over
thousands of traces (each scan step then works on a [batch, S] slab, which on CPU beats
materialising [batch, T, S] cumulative sums several-fold). ``failure_condition`` is an independent,
loop-free formulation (cumulative sums over time) giving the per-step condition for plots; the
tests check that all three agree.

z_c is computed as -ndtri(c / 2) in the dtype of the statistics: forming 1 - c/2 first rounds to
1 in float32 for c < 6e-8 (the thesis uses c = 1e-8), which makes z_c infinite and detection
impossible.

Non-finite samples: a NaN or inf sample (a dead or saturated sensor) is *out of band*, in every
form, eager or traced (``|z| > z_c`` is False for NaN, so non-finite samples are flagged
explicitly); a signal that keeps delivering NaN therefore raises an alarm after
``n_consecutive`` steps instead of passing as "no failure". The online state latches which signals
delivered one (``DetectorState.nonfinite``; ``detect_failure(..., return_state=True)`` returns the
same state for a whole trace), and eager calls on a concrete trace or sample warn. Statistics
without a successful trial (``init_statistics``, ``weight_sum == 0``, std NaN) are refused with a
``ValueError`` when concrete; traced, their NaN std makes every sample out of band, so such a
detector fires at step n - 1 rather than never.
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import ndtri

from jaxasm._validate import check_positive_scalar, check_shape, is_concrete
from jaxasm.asm.statistics import SensorStatistics


class DetectorState(NamedTuple):
    """State of the online detector, carried through a control loop.

    Attributes:
        run: [S] int32 consecutive steps, up to the last sample, that each signal has been out.
        failed: [] bool, latched once failure has been declared.
        step: [] int32 step t at which failure was first declared, -1 until then.
        nonfinite: [S] bool, latched: the signal delivered a NaN or inf sample (counted as out).
    """

    run: jax.Array
    failed: jax.Array
    step: jax.Array
    nonfinite: jax.Array


def _check_confidence(confidence) -> None:
    check_positive_scalar("confidence", confidence)
    if is_concrete(confidence) and not float(np.asarray(confidence)) < 1:
        raise ValueError(f"confidence must lie in (0, 1), got {float(np.asarray(confidence))!r}")


def _check_count(name: str, x, minimum: int) -> None:
    """``x`` must be a scalar integer >= ``minimum`` (Python int or integer array, or traced)."""
    if isinstance(x, bool) or np.ndim(x) != 0:
        raise ValueError(f"{name} must be an integer scalar >= {minimum}, got {x!r}")
    dtype = x.dtype if hasattr(x, "dtype") else np.asarray(x).dtype
    if not np.issubdtype(dtype, np.integer):
        raise ValueError(f"{name} must be an integer scalar >= {minimum}, got {x!r}")
    if is_concrete(x) and int(np.asarray(x)) < minimum:
        raise ValueError(f"{name} must be an integer scalar >= {minimum}, got {int(np.asarray(x))}")


def _check_stats(stats: SensorStatistics) -> None:
    """Refuse concrete statistics that hold no successful trial (their std is NaN)."""
    check_shape("stats.mean", stats.mean, (None, None))
    check_shape("stats.std", stats.std, np.shape(stats.mean))
    if is_concrete(stats.weight_sum) and not float(np.asarray(stats.weight_sum)) > 0:
        raise ValueError(
            "stats hold no successful trial (weight_sum == 0, e.g. init_statistics): a "
            "detector built from them could never compare a sample; fit or update them first"
        )
    for name in ("mean", "std"):
        value = getattr(stats, name)
        if is_concrete(value) and not np.all(np.isfinite(np.asarray(value))):
            raise ValueError(f"stats.{name} contains NaN or inf")


def _warn_nonfinite(name: str, x) -> None:
    """Warn (eagerly, concrete ``x`` [..., S] only) that non-finite samples count as out."""
    if is_concrete(x):
        bad = ~np.isfinite(np.asarray(x))
        if bad.any():
            signals = np.flatnonzero(bad.reshape(-1, bad.shape[-1]).any(0)).tolist()
            warnings.warn(
                f"{name} holds {int(bad.sum())} NaN/inf values (signals {signals}); they count "
                "as out of band (a dead sensor is a failure, not a pass)",
                RuntimeWarning,
                stacklevel=3,
            )


def _check_rule(confidence, n_consecutive, m_signals) -> None:
    _check_confidence(confidence)
    _check_count("n_consecutive", n_consecutive, 1)
    _check_count("m_signals", m_signals, 0)


def critical_value(confidence, dtype=None) -> jax.Array:
    """Two-sided critical value z_c = Phi^-1(1 - c/2) = -Phi^-1(c/2) of the z-test (Table 5.1).

    Computed as ``-ndtri(c / 2)``, never by forming 1 - c/2 (which is 1 in float32 for small c).

    Args:
        confidence: [] significance level c in (0, 1), e.g. 1e-8 in the thesis.
        dtype: float dtype (default: JAX's default float dtype).

    Returns:
        [] z_c > 0 (5.7307 for c = 1e-8).
    """
    _check_confidence(confidence)
    dtype = jnp.result_type(float) if dtype is None else jnp.dtype(dtype)
    return -ndtri(jnp.asarray(confidence, dtype) / 2)


def _out(mean, std, x, z_crit) -> jax.Array:
    """|z| > z_c elementwise, z = (x - mu) / sigma, or a non-finite sample (shared by all forms).

    Every comparison with NaN is False, so ``|z| > z_c`` alone would let a dead sensor's NaN pass
    as in band; non-finite samples and NaN statistics (no successful trial) are flagged
    explicitly. A zero std (``min_std=0``) keeps its meaning: only a sample off the mean is out.
    """
    broken = ~jnp.isfinite(x) | ~jnp.isfinite(mean) | jnp.isnan(std)
    return broken | (jnp.abs((x - mean) / std) > z_crit)


def z_scores(stats: SensorStatistics, trace) -> jax.Array:
    """z = (x - mu) / sigma per step and signal.

    Args:
        stats: statistics with mean, std [T, S].
        trace: [T, S] aligned trace.

    Returns:
        [T, S] z-scores (finite for finite samples: sigma is floored; NaN/inf where the sample is).
    """
    _check_stats(stats)
    check_shape("trace", trace, np.shape(stats.mean))
    x = jnp.asarray(trace, stats.mean.dtype)
    return (x - stats.mean) / stats.std


def out_of_band(stats: SensorStatistics, trace, confidence) -> jax.Array:
    """Which signals fail the z-test at each step, |z| > z_c (Table 5.1, testing step 1).

    Args:
        stats: statistics with mean, std [T, S].
        trace: [T, S] aligned trace.
        confidence: [] significance level c in (0, 1).

    Returns:
        [T, S] bool; True also where the sample is NaN or inf.
    """
    _check_stats(stats)
    check_shape("trace", trace, np.shape(stats.mean))
    _warn_nonfinite("trace", trace)
    z_crit = critical_value(confidence, stats.mean.dtype)
    return _out(stats.mean, stats.std, jnp.asarray(trace, stats.mean.dtype), z_crit)


def failure_condition(
    stats: SensorStatistics, trace, confidence, n_consecutive, m_signals
) -> jax.Array:
    """Per step, whether more than m signals have each been out for the last n steps.

    Args:
        stats: statistics with mean, std [T, S].
        trace: [T, S] aligned trace.
        confidence: [] significance level c in (0, 1).
        n_consecutive: n >= 1 (int, may be traced).
        m_signals: m >= 0 (int, may be traced).

    Returns:
        [T] bool; its first True entry is the detection step of ``detect_failure``.
    """
    _check_rule(confidence, n_consecutive, m_signals)
    out = out_of_band(stats, trace, confidence)
    n_steps, n_signals = out.shape
    # cum[k] = number of out steps among the first k; the last n steps were all out iff
    # cum[t + 1] - cum[t + 1 - n] == n (and t + 1 >= n).
    cum = jnp.concatenate(
        [jnp.zeros((1, n_signals), jnp.int32), jnp.cumsum(out.astype(jnp.int32), axis=0)]
    )
    n = jnp.asarray(n_consecutive, jnp.int32)
    t = jnp.arange(n_steps, dtype=jnp.int32)
    start = t + 1 - n
    window = cum[1:] - jnp.take(cum, jnp.maximum(start, 0), axis=0)
    held = (window == n) & (start >= 0)[:, None]
    return held.sum(axis=1) > jnp.asarray(m_signals, jnp.int32)


def detect_failure(
    stats: SensorStatistics,
    trace,
    confidence,
    n_consecutive,
    m_signals,
    *,
    return_state: bool = False,
):
    """Table 5.1 test over a whole aligned trace: did it fail, and at which step?

    Failure is declared at the first step t at which MORE than ``m_signals`` signals have each
    been out of the confidence band (|z| > z_c) for the last ``n_consecutive`` steps, runs counted
    per signal. Vmappable over traces (and over ``confidence``, ``n_consecutive``, ``m_signals``
    for parameter sweeps); gives exactly the answer of ``detector_step`` run over the trace.
    NaN/inf samples count as out of band (see the module docstring).

    Args:
        stats: statistics with mean, std [T, S] (``fit_statistics``).
        trace: [T, S] aligned trace of the trial under test.
        confidence: [] significance level c in (0, 1) (thesis: 1e-8).
        n_consecutive: n >= 1 consecutive steps (thesis: 3).
        m_signals: m >= 0; more than m signals must be out (thesis: 5).
        return_state: also return the final ``DetectorState`` (its ``nonfinite`` [S] says which
            signals delivered NaN/inf).

    Returns:
        (failed [] bool, step [] int32: the first detection step, -1 if none), plus the final
        ``DetectorState`` with ``return_state``.

    Raises:
        ValueError: bad shapes or rule, or concrete statistics without a successful trial.
    """
    _check_rule(confidence, n_consecutive, m_signals)
    _check_stats(stats)
    check_shape("trace", trace, np.shape(stats.mean))
    _warn_nonfinite("trace", trace)
    dtype = stats.mean.dtype
    z_crit = critical_value(confidence, dtype)
    n = jnp.asarray(n_consecutive, jnp.int32)
    m = jnp.asarray(m_signals, jnp.int32)

    def body(state, row):
        t, mean, std, x = row
        return _advance(state, mean, std, x, t, z_crit, n, m), None

    steps = jnp.arange(np.shape(stats.mean)[0], dtype=jnp.int32)
    rows = (steps, stats.mean, stats.std, jnp.asarray(trace, dtype))
    state, _ = jax.lax.scan(body, init_detector(stats), rows)
    if return_state:
        return state.failed, state.step, state
    return state.failed, state.step


def init_detector(stats: SensorStatistics) -> DetectorState:
    """Online detector state before the first sample: all runs 0, not failed, step -1.

    Raises:
        ValueError: concrete statistics without a successful trial (``init_statistics``).
    """
    _check_stats(stats)
    n_signals = np.shape(stats.mean)[-1]
    return DetectorState(
        run=jnp.zeros((n_signals,), jnp.int32),
        failed=jnp.zeros((), bool),
        step=jnp.full((), -1, jnp.int32),
        nonfinite=jnp.zeros((n_signals,), bool),
    )


def detector_step(
    stats: SensorStatistics,
    state: DetectorState,
    sample,
    t,
    confidence,
    n_consecutive,
    m_signals,
) -> DetectorState:
    """One step of the online detector (Table 5.1 testing, steps 1-2), for a control loop.

    Feeding the samples of an aligned trace at t = 0, 1, ..., T - 1 reproduces
    ``detect_failure`` exactly. Once failure is declared, ``failed`` and ``step`` stay latched
    (the runs keep counting). A NaN/inf sample counts as out of band and sets its signal's
    ``nonfinite`` flag.

    Args:
        stats: statistics with mean, std [T, S].
        state: carried ``DetectorState`` (``init_detector`` at movement onset).
        sample: [S] sensor values at aligned step t.
        t: [] int aligned step index in [0, T) (a traced index is clamped to that range).
        confidence: [] significance level c in (0, 1).
        n_consecutive: n >= 1.
        m_signals: m >= 0.

    Returns:
        The new ``DetectorState``.
    """
    _check_stats(stats)
    n_steps, n_signals = np.shape(stats.mean)
    check_shape("sample", sample, (n_signals,))
    check_shape("state.run", state.run, (n_signals,))
    _check_rule(confidence, n_consecutive, m_signals)
    _check_count("t", t, 0)
    if is_concrete(t) and int(np.asarray(t)) >= n_steps:
        raise ValueError(f"t must lie in [0, {n_steps}), got {int(np.asarray(t))}")
    _warn_nonfinite("sample", sample)
    t = jnp.asarray(t, jnp.int32)
    mean = jax.lax.dynamic_index_in_dim(stats.mean, t, keepdims=False)
    std = jax.lax.dynamic_index_in_dim(stats.std, t, keepdims=False)
    z_crit = critical_value(confidence, stats.mean.dtype)
    n = jnp.asarray(n_consecutive, jnp.int32)
    m = jnp.asarray(m_signals, jnp.int32)
    return _advance(state, mean, std, jnp.asarray(sample, stats.mean.dtype), t, z_crit, n, m)


def _advance(state: DetectorState, mean, std, x, t, z_crit, n, m) -> DetectorState:
    """Runs, latch and step after the sample ``x`` [S] at step t (shared by both forms)."""
    run = jnp.where(_out(mean, std, x, z_crit), state.run + 1, 0)
    alarm = (run >= n).sum() > m
    step = jnp.where(state.failed, state.step, jnp.where(alarm, t, -1)).astype(jnp.int32)
    nonfinite = state.nonfinite | ~jnp.isfinite(x)
    return DetectorState(run=run, failed=state.failed | alarm, step=step, nonfinite=nonfinite)


@jax.jit
def _detect_batch(stats, traces, confidence, n_consecutive, m_signals):
    return jax.vmap(lambda tr: detect_failure(stats, tr, confidence, n_consecutive, m_signals))(
        traces
    )


def detect_failures(stats: SensorStatistics, traces, confidence, n_consecutive, m_signals):
    """``detect_failure`` over a batch of traces (Table 5.1), one jitted program for every rule:
    ``confidence``, ``n_consecutive`` and ``m_signals`` are traced, so a parameter sweep
    compiles once.

    Args:
        stats: statistics with mean, std [T, S].
        traces: [N, T, S] aligned traces (cast to the statistics' dtype).
        confidence, n_consecutive, m_signals: the rule (``detect_failure``).

    Returns:
        (failed [N] bool, step [N] int32: first detection step, -1 if none) as NumPy arrays.

    Raises:
        ValueError: bad shapes or rule, or statistics without a successful trial.
    """
    _check_rule(confidence, n_consecutive, m_signals)
    _check_stats(stats)
    dtype = stats.mean.dtype
    traces = jnp.asarray(traces, dtype)
    if traces.ndim != 3 or traces.shape[1:] != np.shape(stats.mean):
        raise ValueError(f"traces must be [N, *{np.shape(stats.mean)}], got {traces.shape}")
    _warn_nonfinite("traces", traces)
    rule = (jnp.asarray(confidence, dtype), jnp.int32(n_consecutive), jnp.int32(m_signals))
    failed, step = _detect_batch(stats, traces, *rule)
    return np.asarray(failed), np.asarray(step)


def detection_rates(failed, step, success, dt: float) -> dict:
    """How a detector did on labelled trials: recall (detected failures / failures), false
    positive rate (alarms on successes / successes), the mean detection time of the detected
    failures (``step * dt`` seconds; Table 5.1's 2.4 s in the thesis) and the counts.

    Args:
        failed: [N] bool alarms; step: [N] detection step (ignored without an alarm).
        success: [N] bool ground truth of each trial.
        dt: seconds per aligned step.

    Returns:
        dict ``recall``, ``false_positive_rate``, ``mean_detection_time_s`` (NaN where
        undefined: no failures, no successes, nothing detected), ``n_detected``,
        ``n_false_positives``.
    """
    failed, success = np.asarray(failed, bool), np.asarray(success, bool)
    step = np.asarray(step)
    if not failed.shape == success.shape == step.shape or failed.ndim != 1:
        raise ValueError(
            f"failed, step and success must all be [N], got {failed.shape}, {step.shape}, "
            f"{success.shape}"
        )
    fail, hit = ~success, failed & ~success
    return dict(
        recall=float(failed[fail].mean()) if fail.any() else float("nan"),
        false_positive_rate=float(failed[success].mean()) if success.any() else float("nan"),
        mean_detection_time_s=float((step[hit] * dt).mean()) if hit.any() else float("nan"),
        n_detected=int(hit.sum()),
        n_false_positives=int((failed & success).sum()),
    )
