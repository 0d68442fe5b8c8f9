"""A loop over the updates of ``pi2.learner`` with a progress display and the learning curve."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import NamedTuple

import jax
import numpy as np

from jaxasm._progress import eta_s, format_duration
from jaxasm.dmp.config import DMPParams
from jaxasm.pi2.config import PI2Config, PI2State
from jaxasm.pi2.learner import LearnerInfo, learner


class LearningCurve(NamedTuple):
    """Per update: noiseless cost (Step 6) [n_updates + 1], including the initial policy first,
    mean cost of the noisy rollouts [n_updates], valid rollouts [n_updates], rollouts used so far
    [n_updates + 1]."""

    cost: np.ndarray
    rollout_cost: np.ndarray
    n_valid: np.ndarray
    n_rollouts: np.ndarray


def run(
    config: PI2Config,
    state: PI2State,
    key: jax.Array,
    rollout_costs: Callable,
    n_updates: int,
    *,
    evaluate: Callable[[DMPParams], jax.Array] | None = None,
    target_cost: float | None = None,
    progress: bool = True,
    transform=None,
    jit: bool = True,
    with_key: bool = False,
    callback: Callable[[int, PI2State, LearnerInfo], None] | None = None,
) -> tuple[PI2State, LearningCurve]:
    """Run ``n_updates`` PI² updates (Table 4.1, Steps 1-6) of ``pi2.learner``.

    Args:
        config: PI² settings.
        state: initial state (``init``).
        key: PRNG key; split once per update (``key, sub = split(key)``, ``sub`` goes to the
            learner's update).
        rollout_costs: batched rollouts, ``noisy_params [K] -> (costs [K, T], valid [K])`` (or
            with a third, auxiliary element; with ``with_key`` it also takes a key). Traced
            inside the learner's jitted update unless ``jit=False``.
        n_updates: number of updates.
        evaluate: noiseless rollout ``params -> total cost []`` for Step 6 (defaults to the sum
            of ``rollout_costs`` on K copies of the mean policy, with the first update's
            environment key when ``with_key``).
        target_cost: stop early once the noiseless cost is at or below it.
        progress: print one line per update to stderr: costs, valid rollouts, elapsed time and
            the ETA of the remaining updates (from the updates after the first, which compiles).
        transform: passed to ``sample`` (exploration frame).
        jit: compile each update as one program (``pi2.learner``).
        with_key: ``rollout_costs`` takes an environment key.
        callback: optional ``callback(i, new_state, info)`` after update ``i`` (0-based), e.g.
            to record the ``LearnerInfo`` of every update.

    Returns:
        (final state, ``LearningCurve``).
    """
    lrn = learner(config, rollout_costs, with_key=with_key, transform=transform, jit=jit)
    if evaluate is None:
        eval_key = jax.random.key(0)

        def evaluate(params):
            batch = jax.tree.map(
                lambda x: (
                    None if x is None else np.broadcast_to(x, (config.n_rollouts, *np.shape(x)))
                ),
                params,
            )
            batch = batch._replace(tau=params.tau)
            out = rollout_costs(batch, eval_key) if with_key else rollout_costs(batch)
            return out[0][0].sum()

    costs, noisy_costs, valid_counts, used = [float(evaluate(state.params))], [], [], [0]
    start = time.perf_counter()
    first_s = None  # the first update includes its compile; the ETA uses the later ones
    for i in range(n_updates):
        key, sub = jax.random.split(key)
        state, info = lrn.update(state, sub)
        costs.append(float(evaluate(state.params)))
        rollout = np.asarray(info.costs)
        noisy_costs.append(float(np.nanmean(np.where(np.isfinite(rollout), rollout, np.nan))))
        valid_counts.append(int(info.n_valid))
        used.append(used[-1] + config.n_rollouts)
        if callback is not None:
            callback(i, state, info)
        if progress:
            elapsed = time.perf_counter() - start
            first_s = elapsed if first_s is None else first_s
            eta = eta_s(i + 1, n_updates, elapsed, first_s)
            print(
                f"PI2 update {i + 1:4d}/{n_updates}: cost {costs[-1]:.6g} "
                f"(rollouts {noisy_costs[-1]:.6g}, valid {valid_counts[-1]}/"
                f"{config.n_rollouts}) [{format_duration(elapsed)}, ETA {format_duration(eta)}]",
                file=sys.stderr,
                flush=True,
            )
        if target_cost is not None and costs[-1] <= target_cost:
            break
    curve = LearningCurve(
        np.array(costs), np.array(noisy_costs), np.array(valid_counts), np.array(used)
    )
    return state, curve
