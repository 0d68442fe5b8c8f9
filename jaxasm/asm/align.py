"""Trace alignment: recorded sensor signals resampled to fixed, phase-aligned samples (Sec. 5.2).

The thesis records every signal "time aligned with the executed DMP" and re-samples it "such that
each signal only contains 100 samples". Here a recording is mapped onto the movement's progress
u in [0, 1] and sampled by linear interpolation at u_j = j / (n_samples - 1), j = 0..n_samples-1:

* ``kind="time"``: u = (t - t_start) / (t_end - t_start), by default over the recorded span.
* ``kind="phase"``: the DMP phase s of Eq. (3.2) decays as exp(-alpha t / tau), so
  u = ln(s / s_start) / ln(s_end / s_start), by default from s = 1 (onset) to s = s_min (t = tau).
  This is linear in time for a constant tau, and follows the movement, not the clock, when tau
  changes or the phase is stopped (Sec. 3.5.1): sample j sees the same point of the movement in
  every trial, whatever its duration.

Samples outside the recorded range take the first or last recorded value (no extrapolation).
Linear interpolation does not low-pass: band-limit signals recorded far above the output rate
(pad cells, accelerations at 1 kHz) before aligning if aliasing matters.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxasm._validate import check_finite, check_int, check_shape, is_concrete

KINDS = ("time", "phase")


def align_trace(
    signals,
    stamps,
    n_samples: int = 100,
    *,
    kind: str = "time",
    span=None,
    s_min: float = 1e-3,
    n_valid=None,
) -> jax.Array:
    """Resample one recording to ``n_samples`` samples aligned on movement progress (Sec. 5.2).

    Jittable and vmappable over recordings of equal length (pad shorter ones and pass
    ``n_valid``).

    Args:
        signals: [T_rec, S] recorded sensor values, any number of signals S.
        stamps: [T_rec] time stamps in seconds (``kind="time"``, non-decreasing) or DMP phase
            values s (``kind="phase"``, positive, non-increasing) of each recorded sample.
        n_samples: number of aligned output samples (static; the thesis uses 100).
        kind: ``"time"`` or ``"phase"`` (see the module docstring).
        span: (start, end) of the movement in the units of ``stamps``. Default: the first and
            last valid stamp for ``"time"``, (1, s_min) for ``"phase"``.
        s_min: phase at t = tau (``DMPConfig.s_min``), the default end for ``"phase"``.
        n_valid: optional [] int, number of valid leading samples (the rest is padding).

    Returns:
        [n_samples, S] aligned signals.
    """
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    check_int("n_samples", n_samples, minimum=2)
    check_shape("signals", signals, (None, None))
    n_rec = np.shape(signals)[0]
    if n_rec < 2:
        raise ValueError(f"signals needs at least 2 recorded samples, got {n_rec}")
    check_shape("stamps", stamps, (n_rec,))
    check_finite("signals", signals)
    check_finite("stamps", stamps)
    if n_valid is not None:
        if np.ndim(n_valid) != 0:
            raise ValueError(f"n_valid must be a scalar, got shape {list(np.shape(n_valid))}")
        if is_concrete(n_valid) and not 2 <= int(np.asarray(n_valid)) <= n_rec:
            raise ValueError(f"n_valid must lie in [2, {n_rec}], got {int(np.asarray(n_valid))}")
    if span is not None and len(span) != 2:
        raise ValueError(f"span must be a pair (start, end), got {span!r}")
    if kind == "phase" and not 0 < s_min < 1:
        raise ValueError(f"s_min must lie in (0, 1), got {s_min!r}")
    _check_stamps(stamps, kind, n_valid)

    x = jnp.asarray(signals)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.result_type(float))
    stamps = jnp.asarray(stamps, x.dtype)
    last = n_rec - 1 if n_valid is None else jnp.asarray(n_valid, jnp.int32) - 1
    valid = jnp.arange(n_rec) <= last
    stamps = jnp.where(valid, stamps, stamps[last])
    x = jnp.where(valid[:, None], x, x[last][None, :])

    if kind == "time":
        start, end = (stamps[0], stamps[last]) if span is None else span
        start, end = jnp.asarray(start, x.dtype), jnp.asarray(end, x.dtype)
        progress = (stamps - start) / (end - start)
    else:
        start, end = (1.0, s_min) if span is None else span
        _check_phase_span(start, end)
        start, end = jnp.asarray(start, x.dtype), jnp.asarray(end, x.dtype)
        progress = jnp.log(stamps / start) / jnp.log(end / start)
    if span is not None:
        _check_span(start, end)
    query = jnp.linspace(0.0, 1.0, n_samples, dtype=x.dtype)
    return jax.vmap(jnp.interp, in_axes=(None, None, 1), out_axes=1)(query, progress, x)


def _check_stamps(stamps, kind, n_valid) -> None:
    if not (is_concrete(stamps) and (n_valid is None or is_concrete(n_valid))):
        return
    arr = np.asarray(stamps, np.float64)
    if n_valid is not None:
        arr = arr[: int(np.asarray(n_valid))]
    if kind == "time":
        if np.any(np.diff(arr) < 0):
            raise ValueError("stamps (time) must be non-decreasing")
        if not arr[-1] > arr[0]:
            raise ValueError("stamps (time) must span a positive duration")
    else:
        if np.any(arr <= 0):
            raise ValueError("stamps (phase) must be positive")
        if np.any(np.diff(arr) > 0):
            raise ValueError("stamps (phase) must be non-increasing")


def _check_span(start, end) -> None:
    if is_concrete(start) and is_concrete(end) and not float(end) != float(start):
        raise ValueError(f"span must have start != end, got ({float(start)}, {float(end)})")


def _check_phase_span(start, end) -> None:
    if is_concrete(start) and is_concrete(end):
        if not (float(start) > 0 and float(end) > 0):
            raise ValueError(f"span (phase) must be positive, got ({start}, {end})")
