"""Naive-Bayes likelihood of sensor samples, skill matching and the NLL threshold (Sec. 5.5.2).

Every signal s at every aligned step t of a skill is an independent 1-D Gaussian N(mu_ts, sigma_ts)
(the weighted statistics of Table 5.1, sigma floored). The negative log likelihood of a sample x
at step t, Eq. (5.11), is

    -log p(x | t) = sum_s [ (x_s - mu_ts)^2 / (2 sigma_ts^2) + log sigma_ts + (1/2) log 2 pi ].

Matching a window of the last L samples against a set of skills sums Eq. (5.11) over the window,
aligned so that its last sample falls on step t, and takes the (skill, t) of least NLL: the most
likely skill and time step. Failure detection then reduces to a 1-D classification of that NLL,
with a threshold learned by a maximum-margin classifier (``learn_threshold``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxasm._validate import check_finite, check_shape, is_concrete
from jaxasm.asm.statistics import SensorStatistics

HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


class SkillMatch(NamedTuple):
    """Most likely (skill, time step) for a window of samples.

    Attributes:
        skill: [] int32 index of the skill in the stacked statistics.
        step: [] int32 aligned step of the window's last sample in that skill.
        nll: [] the window's summed negative log likelihood there (Eq. 5.11).
    """

    skill: jax.Array
    step: jax.Array
    nll: jax.Array


def _gaussian_nll(x, mean, std) -> jax.Array:
    """Eq. (5.11) summed over the last axis."""
    z = (x - mean) / std
    return (0.5 * z * z + jnp.log(std) + HALF_LOG_2PI).sum(axis=-1)


def negative_log_likelihood(stats: SensorStatistics, sample, t) -> jax.Array:
    """-log p(x | t) of one sample at aligned step t, Eq. (5.11), summed over signals.

    Args:
        stats: statistics with mean, std [T, S].
        sample: [S] sensor values.
        t: [] int aligned step in [0, T) (a traced index is clamped to that range).

    Returns:
        [] the full Gaussian negative log likelihood (with log sigma and 1/2 log 2 pi terms).
    """
    n_steps, n_signals = np.shape(stats.mean)
    check_shape("sample", sample, (n_signals,))
    check_finite("sample", sample)
    if np.ndim(t) != 0:
        raise ValueError(f"t must be a scalar, got shape {list(np.shape(t))}")
    if is_concrete(t) and not 0 <= int(np.asarray(t)) < n_steps:
        raise ValueError(f"t must lie in [0, {n_steps}), got {int(np.asarray(t))}")
    t = jnp.asarray(t, jnp.int32)
    mean = jax.lax.dynamic_index_in_dim(stats.mean, t, keepdims=False)
    std = jax.lax.dynamic_index_in_dim(stats.std, t, keepdims=False)
    return _gaussian_nll(jnp.asarray(sample, stats.mean.dtype), mean, std)


def trace_nll(stats: SensorStatistics, trace) -> jax.Array:
    """Eq. (5.11) of every sample of an aligned trace at its own step.

    Args:
        stats: statistics with mean, std [T, S].
        trace: [T, S] aligned trace.

    Returns:
        [T] negative log likelihood per step.
    """
    check_shape("trace", trace, np.shape(stats.mean))
    check_finite("trace", trace)
    return _gaussian_nll(jnp.asarray(trace, stats.mean.dtype), stats.mean, stats.std)


def window_nll(stats: SensorStatistics, window) -> jax.Array:
    """Summed Eq. (5.11) of a window of L consecutive samples, for each step it may end at.

    Args:
        stats: statistics with mean, std [T, S].
        window: [L, S] the last L samples, oldest first, at the statistics' step resolution.

    Returns:
        [T - L + 1]; entry e is the NLL of the window with its last sample at step e + L - 1.
    """
    n_steps, n_signals = np.shape(stats.mean)
    check_shape("window", window, (None, n_signals))
    length = np.shape(window)[0]
    if not 1 <= length <= n_steps:
        raise ValueError(f"window must have 1 to {n_steps} samples, got {length}")
    check_finite("window", window)
    x = jnp.asarray(window, stats.mean.dtype)

    def at(start):
        mean = jax.lax.dynamic_slice_in_dim(stats.mean, start, length)
        std = jax.lax.dynamic_slice_in_dim(stats.std, start, length)
        return _gaussian_nll(x, mean, std).sum()

    return jax.vmap(at)(jnp.arange(n_steps - length + 1))


def most_likely(skills: SensorStatistics, window, valid=None) -> SkillMatch:
    """The (skill, time step) under which a window of samples is most likely, Eq. (5.11).

    Args:
        skills: K stacked statistics (leaves with a leading axis K: mean, std [K, T, S]), e.g.
            ``jax.tree.map(lambda *x: jnp.stack(x), *stats_list)``.
        window: [L, S] the last L samples, oldest first.
        valid: optional [K] bool, skills allowed as matches (e.g. the successors in a
            manipulation graph, Sec. 5.5.3); at least one must be True.

    Returns:
        ``SkillMatch(skill, step, nll)``: the arg min over skills and end steps of
        ``window_nll``, and that minimum.
    """
    check_shape("skills.mean", skills.mean, (None, None, None))
    check_shape("skills.std", skills.std, np.shape(skills.mean))
    n_skills = np.shape(skills.mean)[0]
    if valid is not None:
        check_shape("valid", valid, (n_skills,))
        if is_concrete(valid) and not np.any(np.asarray(valid)):
            raise ValueError("valid must allow at least one skill")
    table = jax.vmap(window_nll, in_axes=(0, None))(skills, window)
    if valid is not None:
        table = jnp.where(jnp.asarray(valid, bool)[:, None], table, jnp.inf)
    flat = jnp.argmin(table)
    skill, end = jnp.divmod(flat, table.shape[1])
    return SkillMatch(
        skill=skill.astype(jnp.int32),
        step=(end + np.shape(window)[0] - 1).astype(jnp.int32),
        nll=table.reshape(-1)[flat],
    )


# --- learned NLL threshold (Sec. 5.5.2) ------------------------------------------------------


def _hinge_min_over_bias(w: float, z: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """min_b sum_i max(0, 1 - y_i (w z_i + b)) and the midpoint of its minimising interval.

    Failures (y = +1) contribute max(0, a_i - b), a_i = 1 - w z_i; successes (y = -1) contribute
    max(0, b - c_i), c_i = -1 - w z_i. The sum is convex piecewise linear in b with its minimum at
    a breakpoint; it is evaluated at every breakpoint with sorted cumulative sums.
    """
    a = np.sort(1.0 - w * z[y > 0])
    c = np.sort(-1.0 - w * z[y < 0])
    cand = np.concatenate([a, c])
    cum_a = np.concatenate([[0.0], np.cumsum(a)])  # cum_a[k] = sum of the k smallest a
    cum_c = np.concatenate([[0.0], np.cumsum(c)])
    ka = np.searchsorted(a, cand, side="right")  # a_i <= b contribute 0
    kc = np.searchsorted(c, cand, side="right")  # c_i <= b contribute b - c_i
    loss = (cum_a[-1] - cum_a[ka]) - (a.size - ka) * cand + kc * cand - cum_c[kc]
    best = loss.min()
    tol = 1e-12 * max(1.0, abs(best)) * cand.size
    flat = cand[loss <= best + tol]
    return float(best), 0.5 * float(flat.min() + flat.max())


def _soft_margin(z: np.ndarray, y: np.ndarray, C: float) -> tuple[float, float]:
    """(w, b) minimising (1/2) w^2 + C sum_i max(0, 1 - y_i (w z_i + b)) over w >= 0, b.

    The objective minimised over b is convex in w (partial minimum of a jointly convex function)
    and exceeds its value at w = 0 for w > sqrt(2 f(0)); golden-section search finds the minimum.
    """

    def f(w):
        return 0.5 * w * w + C * _hinge_min_over_bias(w, z, y)[0]

    lo, hi = 0.0, math.sqrt(2.0 * f(0.0)) + 1e-12
    ratio = (math.sqrt(5.0) - 1.0) / 2.0
    x1, x2 = hi - ratio * (hi - lo), lo + ratio * (hi - lo)
    f1, f2 = f(x1), f(x2)
    for _ in range(200):
        if hi - lo <= 1e-12 * max(1.0, hi):
            break
        if f1 <= f2:
            hi, x2, f2 = x2, x1, f1
            x1 = hi - ratio * (hi - lo)
            f1 = f(x1)
        else:
            lo, x1, f1 = x1, x2, f2
            x2 = lo + ratio * (hi - lo)
            f2 = f(x2)
    w = 0.5 * (lo + hi)
    return w, _hinge_min_over_bias(w, z, y)[1]


def learn_threshold(nll_success, nll_failure, *, C: float = math.inf) -> float:
    """Maximum-margin 1-D threshold on NLL values: failure is predicted when nll > threshold.

    Sec. 5.5.2 reduces failure detection to a 1-D classification of the NLL of the most likely
    (skill, step) and learns its threshold with a maximum-margin classifier: a linear SVM on one
    feature, with failure on the high side (w >= 0).

    * ``C = inf`` (default): hard margin. The classes must be separable, max(success) <
      min(failure); the threshold is the midpoint of the gap.
    * finite ``C``: soft margin, min (1/2) w^2 + C sum_i max(0, 1 - y_i (w z_i + b)) with
      z = (nll - median) / std of all values (so C does not depend on the NLL's scale); the
      threshold is -b / w mapped back. Solved exactly up to a 1-D golden-section search (w) and an
      exact piecewise-linear minimisation (b); where the optimal b is not unique, the midpoint of
      the optimal interval is taken.

    A training-time routine on concrete values (float64 NumPy), not jittable.

    Args:
        nll_success: [N_s] NLL values of successful executions.
        nll_failure: [N_f] NLL values of failures.
        C: soft-margin penalty > 0, or ``math.inf`` for the hard margin.

    Returns:
        The threshold (float).

    Raises:
        ValueError: empty or non-finite inputs, non-positive ``C``, non-separable data with
            ``C = inf``, or a soft-margin optimum with w = 0 (no threshold beats a constant
            answer; increase C).
    """
    values = {}
    for name, arr in (("nll_success", nll_success), ("nll_failure", nll_failure)):
        if not is_concrete(arr):
            raise ValueError(f"{name} must be concrete (learn_threshold is not jittable)")
        arr = np.asarray(arr, np.float64)
        if arr.ndim != 1 or arr.size == 0:
            raise ValueError(f"{name} must be a non-empty 1-D array, got shape {list(arr.shape)}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} contains NaN or inf")
        values[name] = arr
    if not (isinstance(C, int | float) and C > 0):
        raise ValueError(f"C must be a positive number or math.inf, got {C!r}")
    success, failure = values["nll_success"], values["nll_failure"]
    if math.isinf(C):
        lo, hi = success.max(), failure.min()
        if not lo < hi:
            raise ValueError(
                f"nll_success (max {lo:.6g}) and nll_failure (min {hi:.6g}) overlap: not "
                "separable by a hard margin; pass a finite C"
            )
        return float(0.5 * (lo + hi))
    x = np.concatenate([success, failure])
    y = np.concatenate([-np.ones(success.size), np.ones(failure.size)])
    center = float(np.median(x))
    scale = float(x.std()) or 1.0
    w, b = _soft_margin((x - center) / scale, y, float(C))
    if not w > 1e-9:
        raise ValueError("the soft-margin optimum has w = 0 (no useful threshold); increase C")
    return float(center - scale * b / w)
