"""Online sequencing of ASMs by their initial sensor signatures (Sec. 5.4.4, Fig. 5.13).

Near the end of the current skill, the last L measured samples (thesis: L = 30, 0.1 s at 300 Hz,
Sec. 5.4.5) are compared with the *initial sensor signature* of every candidate ASM: the first L
samples of its expected sensor trace. Because a skill that executed correctly leaves the robot
where its successor's demonstrations began, "the initial sensor signature for the next ASM
matches the currently measured signals" (Sec. 5.4.4). Two criteria pick the closest candidate:

* ``"distance"``: nearest neighbour with the squared Euclidean distance (Sec. 5.4.4),
  d_k = sum_{i, s} (x_is - mu^k_is)^2; it needs normalised signals (Sec. 5.5.2).
* ``"likelihood"``: the naive-Bayes negative log likelihood of Eq. (5.11) summed over the window,
  sum_i -log p(x_i | mu^k_i, sigma^k_i); the per-(step, signal) sigma scales each feature by its
  relevance, so no normalisation is needed (Sec. 5.5.2) -- the better option.

The selector (``init_selector``/``selector_step``) evaluates the criterion every control cycle
from ``start_progress`` (thesis: 90 %) of the current skill's movement on, and switches only after
the same candidate was selected ``n_agree`` times in a row (thesis: 10); a different choice
restarts the count at 1. (The thesis writes "selected a total of 10 times"; the consecutive
reading, which issue 7 asks for, is the one that filters out flickering choices.) It is a pure
carry-state function, jittable and vmappable, for ``lax.scan`` control loops. At the switch,
start the next skill's movement DMP with ``jaxasm.dmp.continue_state`` and its sensor DMPs with
``switch_sensor_dmp`` (Sec. 5.4.2).

Shapes: signatures ``mean, std [K, L, S]`` for K candidates, window ``[L, S]`` (oldest first).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxasm._validate import check_finite, check_int, check_shape, is_concrete
from jaxasm.asm.likelihood import HALF_LOG_2PI
from jaxasm.asm.statistics import SensorStatistics

CRITERIA = ("distance", "likelihood")
WINDOW = 30  # samples compared, Sec. 5.4.5 ("the past 30 sensor values")
N_AGREE = 10  # consecutive identical selections before switching, Sec. 5.4.4
START_PROGRESS = 0.9  # fraction of the current movement after which switching is considered


class Signatures(NamedTuple):
    """Initial sensor signatures of K candidate ASMs (stacked along axis 0).

    Attributes:
        mean: [K, L, S] expected values of the first L samples of each candidate.
        std: [K, L, S] their standard deviations (used by the ``"likelihood"`` criterion).
    """

    mean: jax.Array
    std: jax.Array


def initial_signature(
    stats: SensorStatistics, length: int = WINDOW, *, dt=None, tau=None
) -> Signatures:
    """The initial sensor signature of one ASM: its expected first ``length`` samples.

    Without ``dt`` these are the first ``length`` aligned samples of the statistics. With ``dt``
    and ``tau`` the statistics (T aligned samples spanning the movement duration tau) are
    linearly interpolated at the control instants t_i = i dt, i < length, so a window recorded
    at the control rate (Sec. 5.4.5: 30 samples at 300 Hz) can be compared with them.

    Args:
        stats: statistics of the ASM, mean and std [T, S].
        length: L, number of samples (static int >= 1).
        dt: optional [] control period (s); requires ``tau``.
        tau: optional [] movement duration (s) over which the T aligned samples are spread.

    Returns:
        ``Signatures`` with mean, std [L, S] (stack several with ``stack_signatures``).
    """
    check_int("length", length)
    check_shape("stats.mean", stats.mean, (None, None))
    check_shape("stats.std", stats.std, np.shape(stats.mean))
    n_steps = np.shape(stats.mean)[0]
    if (dt is None) != (tau is None):
        raise ValueError("dt and tau must be given together")
    if dt is None:
        if length > n_steps:
            raise ValueError(f"length must be <= the {n_steps} aligned samples, got {length}")
        return Signatures(stats.mean[:length], stats.std[:length])
    for name, x in (("dt", dt), ("tau", tau)):
        if np.ndim(x) != 0:
            raise ValueError(f"{name} must be a scalar, got shape {list(np.shape(x))}")
        if is_concrete(x) and not float(np.asarray(x)) > 0:
            raise ValueError(f"{name} must be positive, got {float(np.asarray(x))!r}")
    return _resample(jnp.asarray(stats.mean), jnp.asarray(stats.std), dt, tau, length)


@functools.partial(jax.jit, static_argnums=4)
def _resample(mean, std, dt, tau, length):
    n_steps = mean.shape[0]
    grid = jnp.arange(n_steps, dtype=mean.dtype)
    query = jnp.arange(length, dtype=mean.dtype) * (dt / tau) * (n_steps - 1)
    interp = jax.vmap(jnp.interp, in_axes=(None, None, 1), out_axes=1)
    return Signatures(interp(query, grid, mean), interp(query, grid, std))


def stack_signatures(signatures: list[Signatures]) -> Signatures:
    """Stack per-ASM signatures [L, S] into candidates [K, L, S] (all of one shape)."""
    if not signatures:
        raise ValueError("signatures must be a non-empty list")
    shape = np.shape(signatures[0].mean)
    for k, sig in enumerate(signatures):
        check_shape(f"signatures[{k}].mean", sig.mean, shape)
        check_shape(f"signatures[{k}].std", sig.std, shape)
    return Signatures(*(jnp.stack(x) for x in zip(*signatures)))


def _check_candidates(signatures: Signatures, window, valid) -> None:
    check_shape("signatures.mean", signatures.mean, (None, None, None))
    check_shape("signatures.std", signatures.std, np.shape(signatures.mean))
    n_candidates, length, n_signals = np.shape(signatures.mean)
    if n_candidates < 1:
        raise ValueError("signatures must hold at least one candidate")
    check_shape("window", window, (length, n_signals))
    check_finite("window", window)
    if valid is not None:
        check_shape("valid", valid, (n_candidates,))
        if is_concrete(valid) and not np.any(np.asarray(valid)):
            raise ValueError("valid must allow at least one candidate")


def _check_criterion(criterion: str) -> None:
    if criterion not in CRITERIA:
        raise ValueError(f"criterion must be one of {CRITERIA}, got {criterion!r}")


def _scores(signatures: Signatures, window, criterion: str, valid) -> jax.Array:
    n_candidates = np.shape(signatures.mean)[0]
    # One compiled variant per criterion: no mask is the all-True mask.
    valid = jnp.ones((n_candidates,), bool) if valid is None else jnp.asarray(valid, bool)
    return _masked_scores(signatures, window, criterion, valid)


@functools.partial(jax.jit, static_argnums=2)
def _masked_scores(signatures: Signatures, window, criterion: str, valid) -> jax.Array:
    x = jnp.asarray(window, signatures.mean.dtype)[None]
    diff = x - signatures.mean
    if criterion == "distance":
        scores = jnp.sum(diff * diff, axis=(1, 2))
    else:
        z = diff / signatures.std
        scores = jnp.sum(0.5 * z * z + jnp.log(signatures.std) + HALF_LOG_2PI, axis=(1, 2))
    return jnp.where(valid, scores, jnp.inf)


def signature_scores(
    signatures: Signatures, window, criterion: str = "likelihood", valid=None
) -> jax.Array:
    """Dissimilarity of the measured window to each candidate's initial signature (lower: closer).

    ``"distance"``: squared Euclidean distance sum_{i,s} (x_is - mu_is)^2 (Sec. 5.4.4).
    ``"likelihood"``: negative log likelihood sum_i Eq. (5.11) = sum_{i,s} [(x_is - mu_is)^2 /
    (2 sigma_is^2) + log sigma_is + 1/2 log 2 pi] (Sec. 5.5.2).

    Args:
        signatures: candidates, mean and std [K, L, S].
        window: [L, S] the last L measured samples, oldest first.
        criterion: ``"distance"`` or ``"likelihood"``.
        valid: optional [K] bool; invalid candidates score +inf (at least one must be valid).

    Returns:
        [K] scores.
    """
    _check_criterion(criterion)
    _check_candidates(signatures, window, valid)
    return _scores(signatures, window, criterion, valid)


def select_candidate(
    signatures: Signatures, window, criterion: str = "likelihood", valid=None
) -> jax.Array:
    """Index [] int32 of the closest candidate, arg min of ``signature_scores`` (Sec. 5.4.4)."""
    _check_criterion(criterion)
    _check_candidates(signatures, window, valid)
    return jnp.argmin(_scores(signatures, window, criterion, valid)).astype(jnp.int32)


def best_step_scores(skills: SensorStatistics, window) -> tuple[jax.Array, jax.Array]:
    """Per skill, the least window NLL over all time steps (Eq. 5.11, Sec. 5.5.2 / 5.5.4).

    Where ``signature_scores`` compares the window with each skill's *start*, this finds for
    every skill the step that best explains it ("the likelihood of the current state has been
    assessed at all time steps", Sec. 5.5.4): the per-skill form of ``most_likely``, e.g. the
    ``scores`` of ``graph_step`` or the NLL that ``learn_threshold`` classifies.

    Args:
        skills: K stacked statistics, mean and std [K, T, S].
        window: [L, S] the last L samples, oldest first, at the statistics' step resolution.

    Returns:
        (nll [K] the least summed NLL per skill, step [K] int32 the step of the window's last
        sample where it is attained).
    """
    check_shape("skills.mean", skills.mean, (None, None, None))
    check_shape("skills.std", skills.std, np.shape(skills.mean))
    n_steps, n_signals = np.shape(skills.mean)[1:]
    check_shape("window", window, (None, n_signals))
    length = np.shape(window)[0]
    if not 1 <= length <= n_steps:
        raise ValueError(f"window must have 1 to {n_steps} samples, got {length}")
    check_finite("window", window)
    return _best_step(skills.mean, skills.std, jnp.asarray(window, skills.mean.dtype))


@jax.jit
def _best_step(mean, std, window):
    length = window.shape[0]
    n_steps = mean.shape[1]

    def one(mean_k, std_k):
        def at(start):
            m = jax.lax.dynamic_slice_in_dim(mean_k, start, length)
            s = jax.lax.dynamic_slice_in_dim(std_k, start, length)
            z = (window - m) / s
            return jnp.sum(0.5 * z * z + jnp.log(s) + HALF_LOG_2PI)

        table = jax.vmap(at)(jnp.arange(n_steps - length + 1))
        return table.min(), (jnp.argmin(table) + length - 1).astype(jnp.int32)

    return jax.vmap(one)(mean, std)


@dataclasses.dataclass(frozen=True)
class SelectorConfig:
    """Static settings of the online selector (Sec. 5.4.4).

    Attributes:
        n_agree: consecutive identical selections needed to switch (thesis: 10).
        start_progress: fraction of the current movement (t / tau, or ``phase_progress``) from
            which the selector evaluates (thesis: 0.9).
        criterion: ``"distance"`` (thesis Sec. 5.4.4) or ``"likelihood"`` (Eq. 5.11, Sec. 5.5.2).
    """

    n_agree: int = N_AGREE
    start_progress: float = START_PROGRESS
    criterion: str = "likelihood"

    def __post_init__(self):
        check_int("n_agree", self.n_agree)
        if not (isinstance(self.start_progress, int | float) and 0 <= self.start_progress <= 1):
            raise ValueError(f"start_progress must lie in [0, 1], got {self.start_progress!r}")
        _check_criterion(self.criterion)


class SelectorState(NamedTuple):
    """Carry of the online selector.

    Attributes:
        candidate: [] int32 candidate selected at the last evaluation (-1 before the first).
        count: [] int32 consecutive evaluations that selected ``candidate``.
        switch: [] bool, latched once ``count`` reached ``n_agree``: switch to ``target`` now.
        target: [] int32 candidate to switch to (-1 until ``switch``).
    """

    candidate: jax.Array
    count: jax.Array
    switch: jax.Array
    target: jax.Array


def init_selector() -> SelectorState:
    """Selector state at the onset of a skill (re-initialise after every switch)."""
    minus_one = jnp.full((), -1, jnp.int32)
    return SelectorState(minus_one, jnp.zeros((), jnp.int32), jnp.zeros((), bool), minus_one)


def selector_step(
    config: SelectorConfig,
    state: SelectorState,
    signatures: Signatures,
    window,
    progress,
    valid=None,
) -> SelectorState:
    """One control cycle of online skill selection (Sec. 5.4.4).

    When ``progress >= config.start_progress`` (and no switch is latched), the closest candidate
    c is selected by ``config.criterion``; the count becomes count + 1 if c equals the previous
    selection and 1 otherwise. Once it reaches ``n_agree`` the switch to c is latched. Before
    ``start_progress`` the state is left unchanged. Pure and jittable (``config`` static).

    Args:
        config: static ``SelectorConfig``.
        state: carried ``SelectorState`` (``init_selector`` at the skill's onset).
        signatures: candidates, mean and std [K, L, S].
        window: [L, S] the last L measured samples, oldest first.
        progress: [] fraction of the current movement executed (t / tau, ``phase_progress``).
        valid: optional [K] bool mask of allowed candidates.

    Returns:
        The new ``SelectorState``; act on ``switch`` / ``target``.
    """
    if not isinstance(config, SelectorConfig):
        raise ValueError(f"config must be a SelectorConfig, got {type(config).__qualname__}")
    _check_candidates(signatures, window, valid)
    if np.ndim(progress) != 0:
        raise ValueError(f"progress must be a scalar, got shape {list(np.shape(progress))}")
    for name in SelectorState._fields:
        if np.ndim(getattr(state, name)) != 0:
            raise ValueError(f"state.{name} must be a scalar")
    choice = jnp.argmin(_scores(signatures, window, config.criterion, valid)).astype(jnp.int32)
    active = (jnp.asarray(progress) >= config.start_progress) & ~state.switch
    count = jnp.where(choice == state.candidate, state.count + 1, 1).astype(jnp.int32)
    candidate = jnp.where(active, choice, state.candidate).astype(jnp.int32)
    count = jnp.where(active, count, state.count).astype(jnp.int32)
    fire = active & (count >= config.n_agree)
    return SelectorState(
        candidate=candidate,
        count=count,
        switch=state.switch | fire,
        target=jnp.where(fire, candidate, state.target).astype(jnp.int32),
    )


def phase_progress(phase, s_min: float = 1e-3) -> jax.Array:
    """Movement progress ln(s) / ln(s_min) in [0, 1] from the DMP phase s (= t / tau, Eq. 3.2).

    Follows the movement rather than the clock under phase stopping or a changed tau.

    Args:
        phase: [...] canonical-system phase s in (0, 1].
        s_min: phase at t = tau (``DMPConfig.s_min``).
    """
    if not 0 < s_min < 1:
        raise ValueError(f"s_min must lie in (0, 1), got {s_min!r}")
    s = jnp.asarray(phase)
    if not jnp.issubdtype(s.dtype, jnp.floating):
        s = s.astype(jnp.result_type(float))
    return jnp.clip(jnp.log(s) / math.log(s_min), 0.0, 1.0)


def push_window(window, sample) -> jax.Array:
    """Append ``sample`` [S] to a window [L, S] of the last samples, dropping the oldest."""
    check_shape("window", window, (None, None))
    check_shape("sample", sample, (np.shape(window)[1],))
    window = jnp.asarray(window)
    return jnp.concatenate([window[1:], jnp.asarray(sample, window.dtype)[None]])
