"""Trace alignment to fixed, phase-aligned samples (Sec. 5.2)."""

import jax
import numpy as np
import pytest
from jaxasm_testing import RTOL

from jaxasm.asm import align_trace

ALPHA = -np.log(1e-3)


def signals_at(u):
    """Smooth test signals [len(u), 3] of movement progress u in [0, 1]."""
    u = np.asarray(u, np.float64)[:, None]
    return np.hstack([np.sin(3 * u), u**2, np.exp(-u)])


def test_linear_signals_are_reproduced_exactly_at_irregular_stamps(x64, maybe_jit):
    rng = np.random.default_rng(0)
    t = np.sort(np.concatenate([[0.0, 2.0], rng.uniform(0, 2, 40)]))
    signals = np.stack([3.0 * t - 1.0, -0.5 * t, np.full_like(t, 7.0)], axis=1)
    out = maybe_jit(align_trace, static_argnames=("n_samples", "kind"))(
        signals.astype(x64), t.astype(x64), n_samples=100
    )
    assert out.shape == (100, 3) and out.dtype == x64
    grid = np.linspace(0, 2, 100)
    expected = np.stack([3.0 * grid - 1.0, -0.5 * grid, np.full_like(grid, 7.0)], axis=1)
    np.testing.assert_allclose(out, expected, rtol=RTOL[x64], atol=10 * RTOL[x64])


def test_phase_alignment_is_independent_of_duration_and_rate():
    # The same movement executed with tau = 1 s at 500 Hz and tau = 1.7 s at 300 Hz.
    aligned = []
    for tau, rate in ((1.0, 500), (1.7, 300)):
        t = np.arange(int(tau * rate) + 1) / rate
        s = np.exp(-ALPHA * t / tau)
        aligned.append(align_trace(signals_at(t / tau), s, 100, kind="phase"))
        # Time alignment over the recorded span agrees too (constant tau).
        np.testing.assert_allclose(align_trace(signals_at(t / tau), t, 100), aligned[-1], atol=5e-5)
    np.testing.assert_allclose(aligned[0], aligned[1], atol=5e-5)
    np.testing.assert_allclose(aligned[0], signals_at(np.linspace(0, 1, 100)), atol=5e-5)


def test_phase_alignment_follows_the_movement_when_the_phase_stops():
    # The phase is held for 0.4 s (phase stopping, Sec. 3.5.1); the signals, which depend on the
    # movement's progress, stall with it. Phase alignment removes the pause; time alignment can't.
    dt = 0.002
    u = np.concatenate([np.arange(0, 0.5, dt), np.full(200, 0.5), np.arange(0.5, 1 + dt / 2, dt)])
    t = np.arange(u.size) * dt
    s = np.exp(-ALPHA * u)
    phase = align_trace(signals_at(u), s, 50, kind="phase")
    np.testing.assert_allclose(phase, signals_at(np.linspace(0, 1, 50)), atol=5e-5)
    time = align_trace(signals_at(u), t, 50)
    assert np.abs(np.asarray(time) - signals_at(np.linspace(0, 1, 50))).max() > 0.05


def test_padding_and_vmap_over_recordings():
    rng = np.random.default_rng(1)
    lengths = [60, 45, 80]
    recs, stamps, expected = [], [], []
    for n in lengths:
        t = np.sort(rng.uniform(0, 1.3, n))
        x = rng.standard_normal((n, 4))
        expected.append(align_trace(x, t, 20))
        recs.append(np.pad(x, ((0, 80 - n), (0, 0)), constant_values=99.0))
        stamps.append(np.pad(t, (0, 80 - n), constant_values=-5.0))
    batched = jax.jit(
        jax.vmap(lambda x, t, n: align_trace(x, t, 20, n_valid=n)), static_argnums=()
    )(np.stack(recs), np.stack(stamps), np.array(lengths))
    np.testing.assert_allclose(batched, np.stack(expected), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("n_signals", [1, 132])
def test_any_number_of_signals_and_no_extrapolation(n_signals):
    t = np.linspace(0.2, 0.8, 30)
    x = np.tile(t[:, None], (1, n_signals))
    out = align_trace(x, t, 11, span=(0.0, 1.0))
    assert out.shape == (11, n_signals)
    np.testing.assert_allclose(out[0], 0.2, rtol=1e-6)  # before the recording: first value
    np.testing.assert_allclose(out[-1], 0.8, rtol=1e-6)  # after: last value
    np.testing.assert_allclose(out[5], 0.5, rtol=1e-6)
