"""The manipulation graph: a directed graph of ASMs and its per-step decision (Sec. 5.5.3).

The nodes are ASMs, the edges the valid transitions; the graph is "a grammar for manipulation"
that constrains which skill may follow which. It is built incrementally: a new skill is added
with its predecessors and successors (``add_skill``), e.g. a recovery skill taught after a
recoverable failure was observed. Here an edge is of one of two kinds:

* nominal (``predecessors`` / ``successors``): taken when the current skill has converged;
* recovery (``recovers`` / ``recovered_by``): taken when a failure of the current skill is
  predicted.

At every instant there are three outcomes (Sec. 5.5.3):

1. the movement is valid and has not converged: **continue** it;
2. a failure is predicted (the current readings, compared with the closest match of the current
   skill, are classified as a failure, e.g. its Eq. (5.11) NLL above the threshold learned by
   ``learn_threshold``): go to the most likely **recovery** successor, or **halt** when there is
   none;
3. the movement is valid and has converged: go to the most likely nominal successor (Eq. 5.11,
   lowest NLL among the valid successors), or halt when none is valid. A converged skill without
   any nominal successor ends the task (**done**).

Switching happens only on failure or convergence, never because another skill became more likely
mid-movement: two recovery skills with the same target could otherwise oscillate (Sec. 5.5.3).
"Most likely" is searched only among the valid successors, which is what reduces the search
compared with Sec. 5.4.4; an ``accept`` mask lets the caller also require the successor's own
match not to be a failure (its NLL below its learned threshold), else the system halts.

The graph itself (``ManipulationGraph``) is a small immutable Python structure; ``masks()``
turns it into boolean adjacency arrays so that the decision (``graph_step``) is array-valued,
jittable and vmappable (e.g. over random graphs of equal size, or over trials in ``lax.scan``).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxasm._validate import check_shape, is_concrete

# Outcomes of ``graph_step`` (GraphDecision.outcome).
CONTINUE = 0  # keep executing the current skill
RECOVER = 1  # failure predicted: switch along a recovery edge
SWITCH = 2  # converged: switch along a nominal edge to the most likely successor
HALT = 3  # failure without a valid recovery, or converged without an acceptable successor
DONE = 4  # converged at a skill that has no nominal successor: the task is complete
OUTCOMES = ("continue", "recover", "switch", "halt", "done")


def _check_name(what: str, name) -> None:
    if not isinstance(name, str) or not name:
        raise ValueError(f"{what} must be a non-empty string, got {name!r}")


def _edge_list(what: str, edges) -> tuple[tuple[str, str], ...]:
    out = []
    for e in edges:
        if isinstance(e, str) or len(e) != 2:
            raise ValueError(f"{what} must hold (src, dst) pairs, got {e!r}")
        src, dst = e
        _check_name(f"{what} source", src)
        _check_name(f"{what} target", dst)
        out.append((src, dst))
    return tuple(out)


def _name_list(what: str, names) -> tuple[str, ...]:
    if isinstance(names, str):
        raise ValueError(f"{what} must be a sequence of skill names, not the string {names!r}")
    names = tuple(names)
    for n in names:
        _check_name(f"{what} entry", n)
    if len(set(names)) != len(names):
        raise ValueError(f"{what} names a skill twice: {names!r}")
    return names


@dataclasses.dataclass(frozen=True)
class ManipulationGraph:
    """Directed graph of ASMs (Sec. 5.5.3), immutable: ``add_skill`` returns a new graph.

    Skill indices are the positions in ``names`` (the order of addition); use the same order for
    the stacked statistics or signatures whose scores ``graph_step`` compares.

    Attributes:
        names: skill names, unique, in index order.
        edges: nominal transitions (src, dst), taken on convergence.
        recovery_edges: recovery transitions (src, dst), taken when a failure is predicted.

    Raises:
        ValueError: duplicate or empty names, edges naming unknown skills, self-loops, repeated
            edges.
    """

    names: tuple[str, ...] = ()
    edges: tuple[tuple[str, str], ...] = ()
    recovery_edges: tuple[tuple[str, str], ...] = ()

    def __post_init__(self):
        names = tuple(self.names)
        for n in names:
            _check_name("a skill name", n)
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise ValueError(f"duplicate skill names: {dup}")
        known = set(names)
        for field in ("edges", "recovery_edges"):
            edges = _edge_list(field, getattr(self, field))
            for src, dst in edges:
                for n in (src, dst):
                    if n not in known:
                        raise ValueError(f"{field}: unknown skill {n!r} in ({src!r}, {dst!r})")
                if src == dst:
                    raise ValueError(f"{field}: self-loop on {src!r}")
            if len(set(edges)) != len(edges):
                raise ValueError(f"{field} must not repeat an edge")
            object.__setattr__(self, field, edges)
        object.__setattr__(self, "names", names)

    def __len__(self) -> int:
        return len(self.names)

    def __contains__(self, name) -> bool:
        return name in self.names

    def index(self, name: str) -> int:
        """Index of skill ``name``; ``ValueError`` if unknown."""
        if name not in self.names:
            raise ValueError(f"unknown skill {name!r}; the graph has {list(self.names)}")
        return self.names.index(name)

    def add_skill(
        self,
        name: str,
        predecessors=(),
        successors=(),
        *,
        recovers=(),
        recovered_by=(),
    ) -> ManipulationGraph:
        """A new graph with skill ``name`` and its edges (Sec. 5.5.3: incremental construction).

        Args:
            name: the new skill's name (not in the graph yet).
            predecessors: existing skills after whose convergence ``name`` may follow.
            successors: existing skills that may follow ``name`` after it converged.
            recovers: existing skills whose predicted failure ``name`` recovers from (recovery
                edges skill -> name).
            recovered_by: existing skills that recover from a failure of ``name`` (recovery
                edges name -> skill).

        Returns:
            The extended ``ManipulationGraph``; ``name`` gets the next index.

        Raises:
            ValueError: ``name`` already present or empty, unknown names, ``name`` among its own
                neighbours (a self-loop), a name listed twice.
        """
        _check_name("name", name)
        if name in self.names:
            raise ValueError(f"skill {name!r} is already in the graph")
        lists = {}
        for what, names in (
            ("predecessors", predecessors),
            ("successors", successors),
            ("recovers", recovers),
            ("recovered_by", recovered_by),
        ):
            names = _name_list(what, names)
            for n in names:
                if n == name:
                    raise ValueError(f"{what}: a skill cannot follow itself ({name!r})")
                if n not in self.names:
                    raise ValueError(f"{what}: unknown skill {n!r}; add it first")
            lists[what] = names
        edges = (
            self.edges
            + tuple((p, name) for p in lists["predecessors"])
            + tuple((name, s) for s in lists["successors"])
        )
        recovery = (
            self.recovery_edges
            + tuple((p, name) for p in lists["recovers"])
            + tuple((name, s) for s in lists["recovered_by"])
        )
        return ManipulationGraph(self.names + (name,), edges, recovery)

    def successors(self, name: str) -> tuple[str, ...]:
        """Nominal successors of ``name`` (in index order)."""
        self.index(name)
        targets = {d for s, d in self.edges if s == name}
        return tuple(n for n in self.names if n in targets)

    def recovery_successors(self, name: str) -> tuple[str, ...]:
        """Recovery successors of ``name`` (in index order)."""
        self.index(name)
        targets = {d for s, d in self.recovery_edges if s == name}
        return tuple(n for n in self.names if n in targets)

    def masks(self) -> GraphMasks:
        """Adjacency masks for ``graph_step``: [K, K] bool, entry [i, j] for the edge i -> j."""
        k = len(self.names)
        nominal, recovery = np.zeros((k, k), bool), np.zeros((k, k), bool)
        for table, edges in ((nominal, self.edges), (recovery, self.recovery_edges)):
            for src, dst in edges:
                table[self.index(src), self.index(dst)] = True
        return GraphMasks(jnp.asarray(nominal), jnp.asarray(recovery))


class GraphMasks(NamedTuple):
    """The graph as arrays (``ManipulationGraph.masks``).

    Attributes:
        nominal: [K, K] bool, nominal[i, j]: j may follow i after i converged.
        recovery: [K, K] bool, recovery[i, j]: j may follow i when i's failure is predicted.
    """

    nominal: jax.Array
    recovery: jax.Array


class GraphState(NamedTuple):
    """Carry of the graph executor.

    Attributes:
        current: [] int32 index of the skill being executed.
        stopped: [] bool, latched on HALT or DONE.
        status: [] int32 outcome that stopped it (HALT or DONE), -1 while running.
    """

    current: jax.Array
    stopped: jax.Array
    status: jax.Array


class GraphDecision(NamedTuple):
    """What ``graph_step`` decided at one instant.

    Attributes:
        outcome: [] int32, one of CONTINUE, RECOVER, SWITCH, HALT, DONE.
        next_skill: [] int32 skill to execute next (the current one on CONTINUE; -1 on HALT and
            DONE).
    """

    outcome: jax.Array
    next_skill: jax.Array


def init_graph_state(start) -> GraphState:
    """Executor state at the first skill ``start`` (int index, e.g. ``graph.index("reach")``)."""
    if np.ndim(start) != 0:
        raise ValueError(f"start must be a scalar skill index, got shape {list(np.shape(start))}")
    return GraphState(
        current=jnp.asarray(start, jnp.int32),
        stopped=jnp.zeros((), bool),
        status=jnp.full((), -1, jnp.int32),
    )


def _check_masks(masks: GraphMasks) -> int:
    if not isinstance(masks, GraphMasks):
        raise ValueError(
            f"masks must be GraphMasks (graph.masks()), got {type(masks).__qualname__}"
        )
    check_shape("masks.nominal", masks.nominal, (None, None))
    k = np.shape(masks.nominal)[0]
    check_shape("masks.nominal", masks.nominal, (k, k))
    check_shape("masks.recovery", masks.recovery, (k, k))
    if k < 1:
        raise ValueError("the graph must have at least one skill")
    return k


def valid_successors(masks: GraphMasks, current, failed) -> jax.Array:
    """[K] bool: the skills the graph allows after ``current`` (recovery ones if ``failed``).

    Pass it as ``valid=`` to ``most_likely`` or ``signature_scores`` to restrict the search to
    the valid successors (Sec. 5.5.3).

    Args:
        masks: ``GraphMasks`` [K, K].
        current: [] int index of the current skill.
        failed: [] bool, whether a failure is predicted.
    """
    _check_masks(masks)
    current = jnp.asarray(current, jnp.int32)
    nominal = jax.lax.dynamic_index_in_dim(masks.nominal, current, keepdims=False)
    recovery = jax.lax.dynamic_index_in_dim(masks.recovery, current, keepdims=False)
    return jnp.where(jnp.asarray(failed, bool), recovery, nominal)


def graph_step(
    masks: GraphMasks,
    state: GraphState,
    failed,
    converged,
    scores,
    accept=None,
) -> tuple[GraphState, GraphDecision]:
    """One evaluation of the manipulation graph, the three outcomes of Sec. 5.5.3.

    * stopped already: stays stopped (outcome = its status, next_skill = -1);
    * ``failed``: RECOVER to the recovery successor of least score among the accepted ones, or
      HALT if there is none (failure wins over convergence);
    * else ``converged``: SWITCH to the nominal successor of least score among the accepted ones;
      HALT if the skill has nominal successors but none is accepted; DONE if it has none;
    * else CONTINUE with the current skill.

    Only edges of ``masks`` out of the current skill are ever taken. Pure and jittable.

    Args:
        masks: ``GraphMasks`` [K, K] (``ManipulationGraph.masks()``).
        state: carried ``GraphState`` (``init_graph_state``).
        failed: [] bool, failure of the current skill predicted (e.g. its Eq. 5.11 NLL above the
            learned threshold, or ``detector_step(...).failed``).
        converged: [] bool, the current skill reached its target (e.g. ``phase_progress >= 1``).
        scores: [K] negative log likelihood (Eq. 5.11) of the current measurements under each
            skill, lower = more likely (e.g. ``signature_scores(..., "likelihood")``, or
            ``window_nll`` minimised per skill); only the valid successors' entries are used.
        accept: optional [K] bool, successors whose own match is acceptable (e.g. score below
            their learned threshold); default all. Successors with a non-finite score are never
            entered.

    Returns:
        (new ``GraphState``, ``GraphDecision``).
    """
    k = _check_masks(masks)
    check_shape("scores", scores, (k,))
    if accept is not None:
        check_shape("accept", accept, (k,))
    for name, x in (("failed", failed), ("converged", converged), ("state.current", state.current)):
        if np.ndim(x) != 0:
            raise ValueError(f"{name} must be a scalar, got shape {list(np.shape(x))}")
    if is_concrete(state.current) and not 0 <= int(np.asarray(state.current)) < k:
        raise ValueError(
            f"state.current must lie in [0, {k}), got {int(np.asarray(state.current))}"
        )
    scores = jnp.asarray(scores)
    if not jnp.issubdtype(scores.dtype, jnp.floating):
        scores = scores.astype(jnp.result_type(float))
    accept = jnp.ones((k,), bool) if accept is None else jnp.asarray(accept, bool)
    state = GraphState(*(jnp.asarray(x, t) for x, t in zip(state, (jnp.int32, bool, jnp.int32))))
    return _decide(
        masks, state, jnp.asarray(failed, bool), jnp.asarray(converged, bool), scores, accept
    )


@jax.jit
def _decide(masks, state, failed, converged, scores, accept):
    current = state.current
    allowed = jnp.where(failed, masks.recovery[current], masks.nominal[current])
    has_any = jnp.any(allowed)
    # A successor with a NaN or infinite score (no statistics, or impossible) cannot be matched.
    candidates = allowed & jnp.isfinite(scores) & accept
    best = jnp.argmin(jnp.where(candidates, scores, jnp.inf)).astype(jnp.int32)
    can_go = jnp.any(candidates)

    move = jnp.where(failed, RECOVER, SWITCH)
    stop = jnp.where(~failed & ~has_any, DONE, HALT)
    outcome = jnp.where(failed | converged, jnp.where(can_go, move, stop), CONTINUE)
    outcome = jnp.where(state.stopped, state.status, outcome).astype(jnp.int32)
    next_skill = jnp.where(
        outcome == CONTINUE,
        current,
        jnp.where((outcome == RECOVER) | (outcome == SWITCH), best, -1),
    ).astype(jnp.int32)
    stopped = (outcome == HALT) | (outcome == DONE)
    new_state = GraphState(
        current=jnp.where(stopped, current, next_skill).astype(jnp.int32),
        stopped=stopped,
        status=jnp.where(stopped, outcome, -1).astype(jnp.int32),
    )
    return new_state, GraphDecision(outcome=outcome, next_skill=next_skill)
