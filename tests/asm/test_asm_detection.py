"""Table 5.1 failure detection: run-length rule, online == batched, critical value at c = 1e-8."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.scipy.special import ndtri

from jaxasm.asm import (
    critical_value,
    detect_failure,
    detect_failures,
    detection_rates,
    detector_step,
    failure_condition,
    fit_statistics,
    init_detector,
    out_of_band,
    z_scores,
)

T, S = 20, 8
C = 0.05  # z_c = 1.96


def unit_stats(n_steps=T, n_signals=S, dtype=np.float32):
    """mean 0, std 1 everywhere: two equally weighted trials at +1 and -1."""
    traces = np.stack([np.ones((n_steps, n_signals)), -np.ones((n_steps, n_signals))])
    return fit_statistics(traces.astype(dtype), np.zeros(2, dtype), 1.0)


def pushed(signals, steps, value=10.0):
    """Zero trace with ``signals`` pushed to ``value`` at ``steps``."""
    trace = np.zeros((T, S), np.float32)
    trace[np.ix_(list(steps), list(signals))] = value
    return trace


def online(stats, trace, confidence, n, m, step_fn=detector_step):
    state = init_detector(stats)
    for t in range(trace.shape[0]):
        state = step_fn(stats, state, trace[t], t, confidence, n, m)
    return bool(state.failed), int(state.step)


_jit_step = jax.jit(detector_step)


def first_condition(stats, trace, confidence, n, m):
    """(failed, step) from the loop-free cumulative-sum form ``failure_condition``."""
    alarm = np.asarray(failure_condition(stats, trace, confidence, n, m))
    return (True, int(np.argmax(alarm))) if alarm.any() else (False, -1)


def both(stats, trace, n, m, confidence=C):
    """detect_failure's answer, checked against the online loop and the cumulative-sum form."""
    batched = detect_failure(stats, trace, confidence, n, m)
    result = bool(batched[0]), int(batched[1])
    assert online(stats, trace, confidence, n, m, _jit_step) == result
    assert first_condition(stats, trace, confidence, n, m) == result
    return result


def test_unit_stats():
    stats = unit_stats()
    np.testing.assert_allclose(stats.mean, 0.0)
    np.testing.assert_allclose(stats.std, 1.0)
    np.testing.assert_allclose(z_scores(stats, pushed([0], [3], 2.5))[3, 0], 2.5)


@pytest.mark.parametrize("n, m, t0", [(1, 0, 0), (3, 5, 4), (3, 5, 17), (4, 2, 9), (2, 7, 0)])
def test_detected_at_exactly_the_expected_step(n, m, t0):
    trace = pushed(range(m + 1), range(t0, t0 + n))
    assert both(unit_stats(), trace, n, m) == (True, t0 + n - 1)


@pytest.mark.parametrize("n, m, t0", [(3, 5, 4), (3, 5, 18), (2, 0, 0), (5, 1, 10)])
def test_n_minus_one_steps_out_is_not_detected(n, m, t0):
    trace = pushed(range(m + 1), range(t0, min(t0 + n - 1, T)))
    assert both(unit_stats(), trace, n, m) == (False, -1)


@pytest.mark.parametrize("m", [0, 3, 5])
def test_exactly_m_signals_out_is_not_detected_but_m_plus_one_is(m):
    stats = unit_stats()
    assert both(stats, pushed(range(m), range(5, 15)), 3, m) == (False, -1)
    assert both(stats, pushed(range(m + 1), range(5, 15)), 3, m) == (True, 7)


@pytest.mark.parametrize("n", [1, 2, 3, 6])
def test_no_detection_before_n_consecutive_steps(n):
    # Every signal is out from step 0: the earliest possible detection is step n - 1.
    trace = pushed(range(S), range(T))
    assert both(unit_stats(), trace, n, 5) == (True, n - 1)


def test_runs_are_counted_per_signal():
    # Six signals are out at every step, but no single signal for two steps in a row:
    # the count exceeds m = 5 at each step, the per-signal runs never reach n = 2.
    trace = np.zeros((T, 12), np.float32)
    trace[0::2, :6] = 10.0
    trace[1::2, 6:] = 10.0
    stats = unit_stats(n_signals=12)
    assert both(stats, trace, 2, 5) == (False, -1)
    assert bool(detect_failure(stats, trace, C, 1, 5)[0])
    # A run broken by one step back inside the band starts again from zero.
    trace = pushed(range(6), [3, 4, 6, 7])
    assert both(unit_stats(), trace, 3, 5) == (False, -1)
    trace = pushed(range(6), [3, 4, 6, 7, 8])
    assert both(unit_stats(), trace, 3, 5) == (True, 8)


def test_both_signs_and_the_band_edge():
    stats = unit_stats()
    z_c = float(critical_value(C))
    inside = pushed(range(S), range(T), value=z_c * 0.999)
    assert not np.any(np.asarray(out_of_band(stats, inside, C)))
    below = pushed(range(S), range(T), value=-z_c * 1.001)
    assert np.all(np.asarray(out_of_band(stats, below, C)))
    assert both(stats, below, 3, 5) == (True, 2)


def test_detection_latches_and_later_steps_do_not_move_it():
    stats = unit_stats()
    trace = pushed(range(6), list(range(2, 5)) + list(range(10, 20)))
    state = init_detector(stats)
    steps = []
    for t in range(T):
        state = _jit_step(stats, state, trace[t], t, C, 3, 5)
        steps.append(int(state.step))
    assert steps[:4] == [-1] * 4 and set(steps[4:]) == {4}
    assert bool(failure_condition(stats, trace, C, 3, 5)[15])  # the condition itself recurs


def test_online_equals_batched_on_random_traces(x64):
    rng = np.random.default_rng(0)
    n_trials, n_steps, n_signals = 64, 30, 10
    train = rng.standard_normal((40, n_steps, n_signals)) * rng.uniform(0.5, 2, n_signals)
    stats = fit_statistics(train.astype(x64), rng.uniform(0, 1.5, 40).astype(x64), 1.0)
    # Test traces drift away from the mean at a random onset by a random amount.
    drift = rng.uniform(0, 0.5, (n_trials, 1, n_signals)) * np.maximum(
        np.arange(n_steps)[None, :, None] - rng.integers(0, n_steps, (n_trials, 1, 1)), 0
    )
    traces = (rng.standard_normal((n_trials, n_steps, n_signals)) + drift).astype(x64)
    traces = traces * np.asarray(stats.std) + np.asarray(stats.mean)

    def scan_one(trace, n, m):
        def body(state, xt):
            return detector_step(stats, state, xt[1], xt[0], 0.01, n, m), None

        state, _ = jax.lax.scan(body, init_detector(stats), (jnp.arange(n_steps), trace))
        return state.failed, state.step

    outcomes = set()
    for n, m in [(1, 0), (2, 1), (3, 2), (4, 3)]:
        batched = jax.jit(jax.vmap(detect_failure, in_axes=(None, 0, None, None, None)))(
            stats, traces, 0.01, n, m
        )
        scanned = jax.jit(jax.vmap(scan_one, in_axes=(0, None, None)))(traces, n, m)
        np.testing.assert_array_equal(batched[0], scanned[0])
        np.testing.assert_array_equal(batched[1], scanned[1])
        alarm = jax.jit(jax.vmap(failure_condition, in_axes=(None, 0, None, None, None)))(
            stats, traces, 0.01, n, m
        )
        alarm = np.asarray(alarm)
        np.testing.assert_array_equal(alarm.any(1), batched[0])
        np.testing.assert_array_equal(np.where(alarm.any(1), alarm.argmax(1), -1), batched[1])
        outcomes.update(np.asarray(batched[1]).tolist())
        if n == 3:  # and eagerly, one Python call per step, for a few traces
            for i in range(3):
                expected = bool(batched[0][i]), int(batched[1][i])
                assert online(stats, traces[i], 0.01, n, m) == expected
    assert -1 in outcomes and len(outcomes) > 5  # a mix of misses and detections at many steps


def test_vmap_over_the_rule_parameters():
    stats = unit_stats()
    trace = pushed(range(4), range(3, 9))
    ns = jnp.array([1, 2, 6, 7], jnp.int32)
    ms = jnp.array([4, 2, 3, 3], jnp.int32)
    failed, step = jax.jit(jax.vmap(detect_failure, in_axes=(None, None, None, 0, 0)))(
        stats, trace, C, ns, ms
    )
    np.testing.assert_array_equal(failed, [False, True, True, False])
    np.testing.assert_array_equal(step, [-1, 4, 8, -1])
    failed, _ = jax.jit(jax.vmap(detect_failure, in_axes=(None, None, 0, None, None)))(
        stats, pushed(range(6), range(T), 3.0), jnp.array([0.05, 0.01, 1e-3]), 3, 5
    )
    np.testing.assert_array_equal(failed, [True, True, False])  # z = 3: 1.96, 2.58 < 3 < 3.29


def test_critical_value_at_c_1e8_in_float32():
    c = np.float32(1e-8)
    z_c = critical_value(c, np.float32)
    assert z_c.dtype == np.float32 and np.isfinite(z_c)
    # Independent check: the two-sided tail 2 (1 - Phi(z_c)) = erfc(z_c / sqrt 2) equals c.
    np.testing.assert_allclose(math.erfc(float(z_c) / math.sqrt(2.0)), 1e-8, rtol=1e-4)
    np.testing.assert_allclose(z_c, 5.730729, rtol=1e-6)
    # The naive form rounds 1 - c/2 to 1 and gives an infinite threshold.
    assert np.isinf(ndtri(jnp.float32(1) - c / 2))
    # With z_c finite a six-sigma deviation is detected in float32 (thesis: c, n, m = 1e-8, 3, 5).
    stats = unit_stats()
    assert both(stats, pushed(range(6), range(5, 8), 6.0), 3, 5, confidence=1e-8) == (True, 7)
    assert both(stats, pushed(range(6), range(5, 8), 5.5), 3, 5, confidence=1e-8) == (False, -1)


@pytest.mark.parametrize("c", [0.5, 0.05, 1e-3, 1e-12, 1e-30])
def test_critical_value_matches_erfc(x64, c):
    z_c = float(critical_value(c, x64))
    np.testing.assert_allclose(math.erfc(z_c / math.sqrt(2.0)), c, rtol=1e-4)


def test_zero_variance_signal_gives_finite_z_and_flags_any_change():
    rng = np.random.default_rng(5)
    traces = rng.standard_normal((10, T, S)).astype(np.float32)
    traces[:, :, 0] = 3.0  # never changed in training
    stats = fit_statistics(traces, np.zeros(10), 1.0)
    trace = np.zeros((T, S), np.float32)
    trace[:, 0] = 3.0
    assert np.all(np.isfinite(z_scores(stats, trace)))
    assert not np.any(np.asarray(out_of_band(stats, trace, 1e-8))[:, 0])
    trace[:, 0] = 3.001
    assert np.all(np.asarray(out_of_band(stats, trace, 1e-8))[:, 0])


# --- a dead sensor never passes (issue 18, defect 1) --------------------------------------


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf], ids=["nan", "inf", "-inf"])
def test_non_finite_samples_count_as_out_of_band_eager_jit_and_vmap(bad):
    """A dead sensor (NaN) or a saturated one (inf): failure at step n - 1 in every form.

    Before: the eager call raised, while vmap(detect_failure) and jit(detector_step) said "no
    failure" (|z| > z_c is False for NaN).
    """
    stats = unit_stats()
    n, m = 3, 1
    trace = np.zeros((T, S), np.float32)
    trace[4:, :2] = bad  # two signals die at step 4: more than m = 1 are out from then on
    expected = (True, 4 + n - 1)
    with pytest.warns(RuntimeWarning, match="count as out of band"):
        failed, step, state = detect_failure(stats, trace, C, n, m, return_state=True)
    assert (bool(failed), int(step)) == expected
    assert np.asarray(state.nonfinite).tolist() == [True, True] + [False] * (S - 2)
    batched = jax.jit(jax.vmap(lambda x: detect_failure(stats, x, C, n, m)))(trace[None])
    assert (bool(batched[0][0]), int(batched[1][0])) == expected
    assert online(stats, trace, C, n, m, _jit_step) == expected
    with pytest.warns(RuntimeWarning):
        assert online(stats, trace, C, n, m) == expected
    with pytest.warns(RuntimeWarning):
        assert first_condition(stats, trace, C, n, m) == expected
    with pytest.warns(RuntimeWarning):
        assert np.asarray(out_of_band(stats, trace, C))[4:, :2].all()
    # The latched flag of the online form says which signal it was.
    state = init_detector(stats)
    for t in range(6):
        state = _jit_step(stats, state, jnp.asarray(trace[t]), t, C, n, m)
    assert np.asarray(state.nonfinite)[:2].all() and not np.asarray(state.nonfinite)[2:].any()


def test_all_nan_trace_fails_under_vmap():
    """The issue's reproduction: an all-NaN trace under vmap with the thesis rule."""
    stats = unit_stats()
    trace = np.full((1, T, S), np.nan, np.float32)
    failed, step = jax.vmap(lambda x: detect_failure(stats, x, 1e-8, 1, 0))(trace)
    assert bool(failed[0]) and int(step[0]) == 0


def test_detector_from_empty_statistics_is_refused_or_fires():
    from jaxasm.asm import init_statistics

    empty = init_statistics(T, S)
    trace = np.zeros((T, S), np.float32)
    for call in (
        lambda: init_detector(empty),
        lambda: detect_failure(empty, trace, C, 3, 1),
        lambda: out_of_band(empty, trace, C),
        lambda: z_scores(empty, trace),
        lambda: detector_step(empty, init_detector(unit_stats()), trace[0], 0, C, 3, 1),
    ):
        with pytest.raises(ValueError, match="no successful trial"):
            call()
    # Traced (the statistics are an argument of a jitted function) it cannot raise: every
    # sample is out of band (NaN std), so it fires at step n - 1 instead of never.
    failed, step = jax.jit(lambda s, x: detect_failure(s, x, C, 3, 1))(empty, trace)
    assert bool(failed) and int(step) == 2


def test_detect_failures_is_vmapped_detect_failure_for_every_rule():
    """The batched form equals ``detect_failure`` trace by trace, for several rules through the
    one compiled program, and refuses bad input before tracing."""
    rng = np.random.default_rng(3)
    stats = unit_stats()
    traces = rng.normal(size=(6, T, S)).astype(np.float32) * 1.5
    traces[2, 5:, :4] = 9.0  # a planted failure
    for c, n, m in ((C, 3, 2), (1e-3, 1, 0), (0.5, 4, 5)):
        failed, step = detect_failures(stats, traces, c, n, m)
        assert isinstance(failed, np.ndarray) and failed.shape == (6,) and step.dtype == np.int32
        for k in range(6):
            f1, s1 = detect_failure(stats, jnp.asarray(traces[k]), c, n, m)
            assert bool(f1) == failed[k] and int(s1) == step[k]
    assert detect_failures(stats, traces, C, 3, 2)[0][2]
    with pytest.raises(ValueError, match="traces"):
        detect_failures(stats, traces[:, :-1], C, 3, 2)
    with pytest.raises(ValueError):
        detect_failures(stats, traces, 1.5, 3, 2)


def test_detection_rates_by_hand():
    success = np.array([True, True, True, True, False, False])
    failed = np.array([False, True, False, False, True, False])
    step = np.array([-1, 4, -1, -1, 10, -1])
    res = detection_rates(failed, step, success, 0.5)
    assert res["recall"] == 0.5 and res["false_positive_rate"] == 0.25
    assert res["mean_detection_time_s"] == 5.0
    assert res["n_detected"] == 1 and res["n_false_positives"] == 1
    none = detection_rates(np.zeros(2, bool), np.full(2, -1), np.ones(2, bool), 0.5)
    assert math.isnan(none["recall"]) and math.isnan(none["mean_detection_time_s"])
    assert none["false_positive_rate"] == 0.0
    with pytest.raises(ValueError, match="all be"):
        detection_rates(failed, step[:-1], success, 0.5)
