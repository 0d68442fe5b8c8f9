"""Manipulation graph of Sec. 5.5.3: construction, validation and the three outcomes."""

import dataclasses

import jax
import numpy as np
import pytest

from jaxasm.asm import GraphMasks, ManipulationGraph, graph_step, init_graph_state
from jaxasm.asm.graph import CONTINUE, DONE, HALT, RECOVER, SWITCH

N_SKILLS = 6


def cap_graph() -> ManipulationGraph:
    """The unscrew-a-cap task of Fig. 5.20 in small: a branch decided by sensing, one recovery."""
    g = ManipulationGraph()
    g = g.add_skill("reach")
    g = g.add_skill("grasp", predecessors=("reach",))
    g = g.add_skill("unscrew", predecessors=("grasp",))
    g = g.add_skill("remove", predecessors=("unscrew",))  # cap came off
    g = g.add_skill("release", predecessors=("unscrew",), successors=("grasp",))  # it did not
    return g.add_skill("regrasp", recovers=("grasp",), successors=("unscrew",))


def test_construction_and_masks():
    g = cap_graph()
    assert g.names == ("reach", "grasp", "unscrew", "remove", "release", "regrasp")
    assert g.successors("unscrew") == ("remove", "release")
    assert g.successors("release") == ("grasp",)
    assert g.recovery_successors("grasp") == ("regrasp",)
    assert g.recovery_successors("unscrew") == ()
    masks = g.masks()
    nominal = np.zeros((6, 6), bool)
    for src, dst in [(0, 1), (1, 2), (2, 3), (2, 4), (4, 1), (5, 2)]:
        nominal[src, dst] = True
    recovery = np.zeros((6, 6), bool)
    recovery[1, 5] = True
    np.testing.assert_array_equal(masks.nominal, nominal)
    np.testing.assert_array_equal(masks.recovery, recovery)
    # Immutable: adding returns a new graph and leaves the old one as it was.
    bigger = g.add_skill("place", predecessors=("remove",))
    assert len(bigger) == 7 and len(g) == 6 and "place" not in g
    with pytest.raises(dataclasses.FrozenInstanceError):
        g.names = ()


def test_validation():
    g = cap_graph()
    with pytest.raises(ValueError, match="already"):
        g.add_skill("grasp")
    with pytest.raises(ValueError, match="unknown skill 'lift'"):
        g.add_skill("place", predecessors=("lift",))
    with pytest.raises(ValueError, match="unknown skill"):
        g.add_skill("place", recovers=("lift",))
    with pytest.raises(ValueError, match="itself"):
        g.add_skill("place", successors=("place",))
    with pytest.raises(ValueError, match="self-loop"):
        ManipulationGraph(("a", "b"), (("a", "a"),))
    with pytest.raises(ValueError, match="duplicate"):
        ManipulationGraph(("a", "a"))
    with pytest.raises(ValueError, match="repeat"):
        ManipulationGraph(("a", "b"), (("a", "b"), ("a", "b")))
    with pytest.raises(ValueError, match="unknown skill"):
        ManipulationGraph(("a",), recovery_edges=(("a", "z"),))
    with pytest.raises(ValueError, match="twice"):
        g.add_skill("place", predecessors=("remove", "remove"))
    with pytest.raises(ValueError, match="not the string"):
        g.add_skill("place", predecessors="remove")
    with pytest.raises(ValueError, match="non-empty string"):
        g.add_skill("")
    masks = g.masks()
    with pytest.raises(ValueError, match="scores"):
        graph_step(masks, init_graph_state(0), False, True, np.zeros(5))
    with pytest.raises(ValueError, match="state.current"):
        graph_step(masks, init_graph_state(9), False, True, np.zeros(6))
    with pytest.raises(ValueError, match="masks.recovery"):
        graph_step(GraphMasks(masks.nominal, masks.recovery[:5]), init_graph_state(0), 0, 1, [0.0])


def test_the_three_outcomes():
    g = cap_graph()
    step = jax.jit(graph_step)
    masks = g.masks()
    at = lambda name: init_graph_state(g.index(name))  # noqa: E731
    # "release" is by far the most likely skill, but nothing failed or converged: continue.
    scores = np.array([9.0, 9.0, 9.0, 5.0, 1.0, 9.0])
    state, d = step(masks, at("unscrew"), False, False, scores)
    assert (int(d.outcome), int(d.next_skill), int(state.current)) == (CONTINUE, 2, 2)
    # Converged: the most likely valid successor (reach would be likelier but is no successor).
    scores = np.array([0.0, 9.0, 9.0, 5.0, 3.0, 9.0])
    state, d = step(masks, at("unscrew"), False, True, scores)
    assert (int(d.outcome), int(d.next_skill), int(state.current)) == (SWITCH, 4, 4)
    # ... unless its own match is not acceptable (e.g. NLL above its threshold).
    accept = np.array([True, True, True, True, False, True])
    _, d = step(masks, at("unscrew"), False, True, scores, accept)
    assert (int(d.outcome), int(d.next_skill)) == (SWITCH, 3)
    # Failure predicted in grasp: go to its recovery successor, not to a nominal one.
    state, d = step(masks, at("grasp"), True, True, np.array([9.0, 9.0, 0.0, 9.0, 9.0, 8.0]))
    assert (int(d.outcome), int(d.next_skill), int(state.current)) == (RECOVER, 5, 5)
    # Failure predicted in unscrew, which has no recovery successor: halt, and stay halted.
    state, d = step(masks, at("unscrew"), True, False, scores)
    assert (int(d.outcome), int(d.next_skill), bool(state.stopped)) == (HALT, -1, True)
    state, d = step(masks, state, False, False, scores)
    assert (int(d.outcome), bool(state.stopped), int(state.status)) == (HALT, True, HALT)
    # Converged with successors but none acceptable: halt. At a terminal skill: done.
    _, d = step(masks, at("unscrew"), False, True, scores, np.zeros(6, bool))
    assert int(d.outcome) == HALT
    state, d = step(masks, at("remove"), False, True, scores)
    assert (int(d.outcome), int(d.next_skill), int(state.status)) == (DONE, -1, DONE)


def random_graph(rng) -> ManipulationGraph:
    """Built by add_skill with random predecessors, successors and recovery edges."""
    g = ManipulationGraph()
    for k in range(N_SKILLS):
        existing = g.names
        picks = [tuple(n for n in existing if rng.random() < p) for p in (0.3, 0.2, 0.15, 0.1)]
        g = g.add_skill(f"s{k}", picks[0], picks[1], recovers=picks[2], recovered_by=picks[3])
    return g


def reference_decision(nominal, recovery, current, failed, converged, scores, accept):
    """Plain-Python reading of Sec. 5.5.3 (outcome, next skill)."""
    if not (failed or converged):
        return CONTINUE, current
    allowed = recovery[current] if failed else nominal[current]
    candidates = [j for j in range(len(scores)) if allowed[j] and accept[j]]
    candidates = [j for j in candidates if np.isfinite(scores[j])]
    if candidates:
        best = min(candidates, key=lambda j: (scores[j], j))
        return (RECOVER if failed else SWITCH), best
    return (HALT if failed or allowed.any() else DONE), -1


def test_never_takes_an_invalid_edge_over_random_graphs_and_likelihoods():
    rng = np.random.default_rng(0)
    n_graphs, n_steps = 64, 12
    graphs = [random_graph(rng) for _ in range(n_graphs)]
    nominal = np.stack([np.asarray(g.masks().nominal) for g in graphs])
    recovery = np.stack([np.asarray(g.masks().recovery) for g in graphs])
    scores = rng.normal(size=(n_graphs, n_steps, N_SKILLS)).astype(np.float32)
    scores[rng.random(scores.shape) < 0.05] = np.nan  # skills without statistics
    failed = rng.random((n_graphs, n_steps)) < 0.15
    converged = rng.random((n_graphs, n_steps)) < 0.3
    accept = rng.random((n_graphs, n_steps, N_SKILLS)) < 0.8
    start = rng.integers(0, N_SKILLS, n_graphs)

    def run(masks, start, failed, converged, scores, accept):
        def body(state, inputs):
            new, decision = graph_step(masks, state, *inputs)
            return new, (state, decision)

        return jax.lax.scan(body, init_graph_state(start), (failed, converged, scores, accept))[1]

    before, decision = jax.jit(jax.vmap(run))(
        GraphMasks(nominal, recovery), start, failed, converged, scores, accept
    )
    outcome, target = np.asarray(decision.outcome), np.asarray(decision.next_skill)
    current, stopped = np.asarray(before.current), np.asarray(before.stopped)
    seen = set()
    for b in range(n_graphs):
        for t in range(n_steps):
            cur, out, nxt = current[b, t], outcome[b, t], target[b, t]
            seen.add(int(out))
            if stopped[b, t]:
                assert out in (HALT, DONE) and nxt == -1
                continue
            expected = reference_decision(
                nominal[b],
                recovery[b],
                cur,
                failed[b, t],
                converged[b, t],
                scores[b, t],
                accept[b, t],
            )
            assert (int(out), int(nxt)) == expected, (b, t)
            # The properties themselves, independent of the reference:
            if out == SWITCH:
                assert nominal[b, cur, nxt] and converged[b, t] and not failed[b, t]
            elif out == RECOVER:
                assert recovery[b, cur, nxt] and failed[b, t]
            elif out == CONTINUE:
                assert nxt == cur and not failed[b, t] and not converged[b, t]
            elif out == HALT and failed[b, t]:
                assert not (recovery[b, cur] & accept[b, t] & np.isfinite(scores[b, t])).any()
            if t + 1 < n_steps and not stopped[b, t + 1]:
                nxt_cur = current[b, t + 1]
                assert nxt_cur == cur or nominal[b, cur, nxt_cur] or recovery[b, cur, nxt_cur]
    assert seen == {CONTINUE, RECOVER, SWITCH, HALT, DONE}  # every outcome was exercised
