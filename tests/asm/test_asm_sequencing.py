"""Online sequencing by initial sensor signatures (Sec. 5.4.4): criteria, the 10-in-a-row rule."""

import math
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import norm

from jaxasm.asm import (
    SelectorConfig,
    Signatures,
    best_step_scores,
    init_selector,
    initial_signature,
    most_likely,
    phase_progress,
    push_window,
    select_candidate,
    selector_step,
    signature_scores,
    stack_signatures,
)

K, T, S, L = 4, 50, 3, 30


@pytest.fixture(scope="module")
def signatures():
    """Initial signatures of K skills whose statistics have well separated means (>> sigma)."""
    rng = np.random.default_rng(0)
    stats = [
        SimpleNamespace(
            mean=(2.0 * k + rng.uniform(-0.5, 0.5, (T, S))).astype(np.float32),
            std=np.broadcast_to(rng.uniform(0.1, 0.3, S), (T, S)).astype(np.float32),
        )
        for k in range(K)
    ]
    return stack_signatures([initial_signature(s) for s in stats])


def reference_scores(sig, window):
    mean, std = np.asarray(sig.mean, float), np.asarray(sig.std, float)
    dist = ((window[None] - mean) ** 2).sum((1, 2))
    nll = -norm.logpdf(window[None], mean, std).sum((1, 2))  # scipy as the reference
    return dist, nll


def test_picks_the_right_successor_with_both_criteria(signatures):
    rng = np.random.default_rng(1)
    assert signatures.mean.shape == (K, L, S)
    for true in range(K):
        window = np.asarray(signatures.mean[true]) + 0.5 * np.asarray(
            signatures.std[true]
        ) * rng.standard_normal((L, S))
        window = window.astype(np.float32)
        dist, nll = reference_scores(signatures, window.astype(float))
        np.testing.assert_allclose(
            signature_scores(signatures, window, "distance"), dist, rtol=1e-4
        )
        np.testing.assert_allclose(signature_scores(signatures, window), nll, rtol=1e-4)
        for criterion in ("distance", "likelihood"):
            assert int(select_candidate(signatures, window, criterion)) == true
        # A mask removes the true successor: the best of the rest is chosen.
        valid = np.arange(K) != true
        masked = signature_scores(signatures, window, valid=valid)
        assert np.isinf(masked[true])
        assert int(select_candidate(signatures, window, valid=valid)) == int(
            np.argmin(np.where(valid, nll, np.inf))
        )


def test_likelihood_weighs_signals_by_relevance_where_distance_does_not():
    # Signal 0 varies a lot across executions (std 10, irrelevant), signal 1 hardly (std 0.01):
    # the window is near A in signal 0 by a little, and exactly at B in signal 1.
    mean = np.array([[[0.0, 0.0]], [[5.0, 1.0]]]).repeat(5, axis=1)
    std = np.array([[[10.0, 0.01]], [[10.0, 0.01]]]).repeat(5, axis=1)
    sig = Signatures(jnp.asarray(mean, jnp.float32), jnp.asarray(std, jnp.float32))
    window = np.tile([0.5, 1.0], (5, 1)).astype(np.float32)
    assert int(select_candidate(sig, window, "distance")) == 0
    assert int(select_candidate(sig, window, "likelihood")) == 1


def test_best_step_scores_agree_with_most_likely():
    rng = np.random.default_rng(3)
    mean = rng.uniform(-3, 3, (K, T, S)).astype(np.float32)
    std = rng.uniform(0.2, 1.0, (K, T, S)).astype(np.float32)
    skills = Signatures(jnp.asarray(mean), jnp.asarray(std))  # any pytree with mean, std
    window = mean[2, 20:28] + 0.1 * rng.standard_normal((8, S)).astype(np.float32)
    nll, step = best_step_scores(skills, window)
    for k in range(K):
        table = np.array(
            [
                -norm.logpdf(window, mean[k, e : e + 8], std[k, e : e + 8]).sum()
                for e in range(T - 7)
            ]
        )
        np.testing.assert_allclose(nll[k], table.min(), rtol=1e-5)
        assert int(step[k]) == int(np.argmin(table)) + 7
    match = jax.jit(most_likely)(skills, window)
    assert (int(np.argmin(nll)), int(step[2])) == (int(match.skill), int(match.step)) == (2, 27)


def test_initial_signature_at_the_control_rate():
    # Statistics linear in the aligned index j: mean = 0.1 j + s, so at time t (tau = 2 s,
    # T = 50 samples) the interpolated signature is 0.1 (T - 1) t / tau + s, exactly.
    mean = 0.1 * np.arange(T)[:, None] + np.arange(S)[None]
    stats = SimpleNamespace(mean=jnp.asarray(mean, jnp.float32), std=jnp.ones((T, S)))
    sig = initial_signature(stats, 10, dt=1.0 / 300, tau=2.0)
    t = np.arange(10) / 300
    np.testing.assert_allclose(
        sig.mean, 0.1 * (T - 1) * t[:, None] / 2.0 + np.arange(S)[None], atol=1e-5
    )
    np.testing.assert_allclose(initial_signature(stats, 7).mean, mean[:7], atol=1e-6)


def reference_selector(choices, progress, n_agree, start):
    """Plain-Python reading of Sec. 5.4.4: (first switch step or -1, its target)."""
    cand, count = -1, 0
    for i, (c, p) in enumerate(zip(choices, progress)):
        if p < start:
            continue
        count = count + 1 if c == cand else 1
        cand = c
        if count >= n_agree:
            return i, c
    return -1, -1


def run_selector(config, signatures, windows, progress):
    def body(state, inputs):
        window, prog = inputs
        state = selector_step(config, state, signatures, window, prog)
        return state, state

    return jax.lax.scan(body, init_selector(), (windows, progress))[1]


def test_selector_switches_after_n_agreements_and_resets_on_flips(signatures):
    rng = np.random.default_rng(2)
    n_steps, batch = 80, 12
    progress = np.linspace(0.5, 1.0, n_steps).astype(np.float32)
    start = int(np.argmax(progress >= 0.9))
    # Choice sequences made of runs of random candidates and lengths (1..14 steps).
    choices = np.zeros((batch, n_steps), np.int32)
    for b in range(batch):
        i = 0
        while i < n_steps:
            run = rng.integers(1, 15)
            choices[b, i : i + run] = rng.integers(0, K)
            i += run
    # The window at each step is (near) the signature of the chosen candidate.
    mean = np.asarray(signatures.mean)
    windows = mean[choices] + 0.05 * rng.standard_normal((batch, n_steps, L, S))
    windows = windows.astype(np.float32)
    for criterion in ("distance", "likelihood"):
        config = SelectorConfig(criterion=criterion)
        run = jax.jit(jax.vmap(run_selector, (None, None, 0, None)), static_argnums=0)
        states = run(config, signatures, windows, progress)
        switch = np.asarray(states.switch)
        for b in range(batch):
            step, target = reference_selector(choices[b], progress, 10, 0.9)
            first = int(np.argmax(switch[b])) if switch[b].any() else -1
            assert first == step, (criterion, b)
            if step >= 0:
                assert int(states.target[b, -1]) == target
                assert switch[b, step:].all()  # latched
                # Exactly 10 consecutive identical selections ending at the switch.
                assert (choices[b, step - 9 : step + 1] == target).all()
                assert int(states.count[b, step]) == 10
            # Nothing is evaluated before 90 % of the movement.
            assert (np.asarray(states.count[b, :start]) == 0).all()
            # After a flip of the choice the count restarts at 1.
            live = np.arange(n_steps) >= start
            flips = live[1:] & (choices[b, 1:] != choices[b, :-1]) & ~switch[b, :-1]
            assert (np.asarray(states.count[b, 1:])[flips] == 1).all()
    # In the batch some sequences switch and some never do.
    assert 0 < switch.any(axis=1).sum() < batch


def test_selector_waits_for_exactly_n_agree(signatures):
    config = SelectorConfig(n_agree=3, start_progress=0.0, criterion="distance")
    step = jax.jit(selector_step, static_argnums=0)
    state = init_selector()
    w0, w1 = np.asarray(signatures.mean[0]), np.asarray(signatures.mean[1])
    for i, window in enumerate([w0, w0, w1, w1, w1, w0]):
        state = step(config, state, signatures, window, 0.5)
        assert bool(state.switch) == (i >= 4), i
    assert int(state.target) == 1 and int(state.count) == 3


def test_phase_progress_and_window():
    alpha = -math.log(1e-3)
    t = np.linspace(0, 1, 11)
    np.testing.assert_allclose(phase_progress(np.exp(-alpha * t)), t, atol=1e-6)
    window = push_window(np.zeros((3, 2)), np.array([1.0, 2.0]))
    np.testing.assert_array_equal(window, [[0, 0], [0, 0], [1, 2]])


def test_bad_input(signatures):
    good = np.asarray(signatures.mean[0])
    with pytest.raises(ValueError, match="window"):
        signature_scores(signatures, good[:5])
    with pytest.raises(ValueError, match="criterion"):
        signature_scores(signatures, good, "cosine")
    with pytest.raises(ValueError, match="valid"):
        select_candidate(signatures, good, valid=np.zeros(K, bool))
    with pytest.raises(ValueError, match="n_agree"):
        SelectorConfig(n_agree=0)
    with pytest.raises(ValueError, match="start_progress"):
        SelectorConfig(start_progress=1.5)
    with pytest.raises(ValueError, match="progress"):
        selector_step(SelectorConfig(), init_selector(), signatures, good, np.ones(2))
    with pytest.raises(ValueError, match="length"):
        initial_signature(SimpleNamespace(mean=np.zeros((5, 2)), std=np.ones((5, 2))), 6)
    with pytest.raises(ValueError, match="together"):
        initial_signature(SimpleNamespace(mean=np.zeros((5, 2)), std=np.ones((5, 2))), 3, dt=0.1)
