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
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import ndtri

from jaxasm._validate import check_finite, check_positive_scalar, check_shape, is_concrete
from jaxasm.asm.statistics import SensorStatistics


class DetectorState(NamedTuple):
    """State of the online detector, carried through a control loop.

    Attributes:
        run: [S] int32 consecutive steps, up to the last sample, that each signal has been out.
        failed: [] bool, latched once failure has been declared.
        step: [] int32 step t at which failure was first declared, -1 until then.
    """

    run: jax.Array
    failed: jax.Array
    step: jax.Array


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
    """|z| > z_c elementwise, z = (x - mu) / sigma; shared by the batched and online forms."""
    return jnp.abs((x - mean) / std) > z_crit


def z_scores(stats: SensorStatistics, trace) -> jax.Array:
    """z = (x - mu) / sigma per step and signal.

    Args:
        stats: statistics with mean, std [T, S].
        trace: [T, S] aligned trace.

    Returns:
        [T, S] z-scores (finite: sigma is floored).
    """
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
        [T, S] bool.
    """
    check_shape("trace", trace, np.shape(stats.mean))
    check_finite("trace", trace)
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
    stats: SensorStatistics, trace, confidence, n_consecutive, m_signals
) -> tuple[jax.Array, jax.Array]:
    """Table 5.1 test over a whole aligned trace: did it fail, and at which step?

    Failure is declared at the first step t at which MORE than ``m_signals`` signals have each
    been out of the confidence band (|z| > z_c) for the last ``n_consecutive`` steps, runs counted
    per signal. Vmappable over traces (and over ``confidence``, ``n_consecutive``, ``m_signals``
    for parameter sweeps); gives exactly the answer of ``detector_step`` run over the trace.

    Args:
        stats: statistics with mean, std [T, S] (``fit_statistics``).
        trace: [T, S] aligned trace of the trial under test.
        confidence: [] significance level c in (0, 1) (thesis: 1e-8).
        n_consecutive: n >= 1 consecutive steps (thesis: 3).
        m_signals: m >= 0; more than m signals must be out (thesis: 5).

    Returns:
        (failed [] bool, step [] int32: the first detection step, -1 if none).
    """
    _check_rule(confidence, n_consecutive, m_signals)
    check_shape("trace", trace, np.shape(stats.mean))
    check_finite("trace", trace)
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
    return state.failed, state.step


def init_detector(stats: SensorStatistics) -> DetectorState:
    """Online detector state before the first sample: all runs 0, not failed, step -1."""
    n_signals = np.shape(stats.mean)[-1]
    return DetectorState(
        run=jnp.zeros((n_signals,), jnp.int32),
        failed=jnp.zeros((), bool),
        step=jnp.full((), -1, jnp.int32),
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
    (the runs keep counting).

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
    n_steps, n_signals = np.shape(stats.mean)
    check_shape("sample", sample, (n_signals,))
    check_shape("state.run", state.run, (n_signals,))
    _check_rule(confidence, n_consecutive, m_signals)
    _check_count("t", t, 0)
    if is_concrete(t) and int(np.asarray(t)) >= n_steps:
        raise ValueError(f"t must lie in [0, {n_steps}), got {int(np.asarray(t))}")
    check_finite("sample", sample)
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
    return DetectorState(run=run, failed=state.failed | alarm, step=step)
