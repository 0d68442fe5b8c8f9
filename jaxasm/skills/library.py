"""A library of skills (the motion library of Sec. 4.2 / 1.5.2) and recognition by DMP weights."""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Iterable, Iterator
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxasm.dmp.config import DMPConfig, DMPParams
from jaxasm.dmp.recognition import (
    shape_similarity_matrix,
    shape_similarity_to_first,
    weight_correlation,
)
from jaxasm.skills import _atomic
from jaxasm.skills.skill import (
    FORMAT_VERSION,
    CheckpointError,
    Skill,
    _check_params_values,
    _now,
    check_writer,
    load_live,
    read_json,
    read_skill_files,
    sealed_json,
    write_skill_files,
)

LIBRARY_FORMAT = "jaxasm.library"
LIBRARY_JSON = "library.json"
SKILLS_DIR = "skills"
_SKILL_DIR = re.compile(r"^[0-9]{4,}-[A-Za-z0-9_.-]*$")


@dataclasses.dataclass(frozen=True, eq=False)
class SkillLibrary:
    """Named skills plus the directed edges of a manipulation graph between them (Sec. 5.3).

    Immutable: ``add`` and ``with_edge`` return a new library.

    Attributes:
        skills: the skills, in insertion order, names unique.
        edges: ``(src, dst)`` skill-name pairs, each naming skills of the library, no duplicates.
    """

    skills: tuple[Skill, ...] = ()
    edges: tuple[tuple[str, str], ...] = ()

    def __post_init__(self):
        skills = tuple(self.skills)
        for s in skills:
            if not isinstance(s, Skill):
                raise ValueError(f"SkillLibrary holds Skills, got {type(s).__qualname__}")
        names = [s.name for s in skills]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise ValueError(f"skill names must be unique, repeated: {duplicates}")
        edges = tuple(tuple(e) for e in self.edges)
        known = set(names)
        for e in edges:
            if len(e) != 2 or not all(isinstance(n, str) for n in e):
                raise ValueError(f"an edge is a (src, dst) pair of skill names, got {e!r}")
            unknown = [n for n in e if n not in known]
            if unknown:
                raise ValueError(f"edge {e} names skills not in the library: {unknown}")
        if len(set(edges)) != len(edges):
            raise ValueError("edges must not repeat")
        # Normalised in place: the fields are frozen for users, not for construction.
        object.__setattr__(self, "skills", skills)
        object.__setattr__(self, "edges", edges)

    @property
    def names(self) -> tuple[str, ...]:
        """Skill names in insertion order."""
        return tuple(s.name for s in self.skills)

    def __len__(self) -> int:
        return len(self.skills)

    def __iter__(self) -> Iterator[Skill]:
        return iter(self.skills)

    def __contains__(self, name) -> bool:
        return name in self.names

    def __getitem__(self, name: str) -> Skill:
        for s in self.skills:
            if s.name == name:
                return s
        raise KeyError(f"no skill named {name!r} (have {list(self.names)})")

    def add(self, skill: Skill) -> SkillLibrary:
        """A new library with ``skill`` appended; ``ValueError`` if the name is taken."""
        if skill.name in self:
            raise ValueError(f"the library already holds a skill named {skill.name!r}")
        return SkillLibrary(self.skills + (skill,), self.edges)

    def with_edge(self, src: str, dst: str) -> SkillLibrary:
        """A new library with the graph edge ``src -> dst`` added."""
        return SkillLibrary(self.skills, self.edges + ((src, dst),))


def _skill_dir(index: int, name: str) -> str:
    # Names are free text; directory names only need to be unique and readable.
    return f"{index:04d}-{re.sub(r'[^A-Za-z0-9_.-]', '_', name)[:40]}"


def _write_library(directory: Path, library: SkillLibrary) -> None:
    import jaxasm

    entries = []
    (directory / SKILLS_DIR).mkdir()
    for i, skill in enumerate(library.skills):
        sub = _skill_dir(i, skill.name)
        (directory / SKILLS_DIR / sub).mkdir()
        write_skill_files(directory / SKILLS_DIR / sub, skill)
        entries.append({"name": skill.name, "dir": sub})
    record = {
        "format": LIBRARY_FORMAT,
        "format_version": FORMAT_VERSION,
        "jaxasm_version": jaxasm.__version__,
        "saved": _now(),
        "skills": entries,
        "edges": [list(e) for e in library.edges],
    }
    _atomic.write_file_synced(directory / LIBRARY_JSON, sealed_json(record))


def _read_library(directory: Path, as_numpy: bool) -> SkillLibrary:
    jpath = directory / LIBRARY_JSON
    record = read_json(jpath, LIBRARY_FORMAT)
    try:
        entries = [(str(e["name"]), str(e["dir"])) for e in record["skills"]]
        edges = [tuple(e) for e in record["edges"]]
    except (KeyError, TypeError) as e:
        raise CheckpointError(f"{jpath}: malformed ({type(e).__name__}: {e})") from None
    skills = []
    for name, sub in entries:
        if not _SKILL_DIR.match(sub):
            raise CheckpointError(f"{jpath}: bad skill directory {sub!r} for {name!r}")
        skill = read_skill_files(directory / SKILLS_DIR / sub, as_numpy=as_numpy)
        if skill.name != name:
            raise CheckpointError(
                f"{directory / SKILLS_DIR / sub}: holds skill {skill.name!r}, {jpath.name} says "
                f"{name!r}"
            )
        skills.append(skill)
    try:
        return SkillLibrary(tuple(skills), tuple(edges))
    except ValueError as e:
        raise CheckpointError(f"{jpath}: {e}") from None


def save_library(path, library: SkillLibrary) -> Path:
    """Save ``library`` to the directory ``path`` atomically (the scheme of ``save_skill``).

    The live version holds ``library.json`` (skill names, their sub-directories, edges) and
    ``skills/NNNN-<name>/`` with each skill's ``skill.json`` and ``arrays/``.

    Returns:
        The live version directory.
    """
    if not isinstance(library, SkillLibrary):
        raise TypeError(f"expected a SkillLibrary, got {type(library).__qualname__}")
    check_writer()  # before the directory is touched
    for skill in library.skills:
        _check_params_values(skill.name, skill.params)
    return _atomic.save_versioned(path, lambda d: _write_library(d, library))


def load_library(path, *, as_numpy: bool = False) -> SkillLibrary:
    """Load a library saved by ``save_library``; every skill is checked as in ``load_skill``.

    Raises:
        CheckpointError: as ``load_skill``, for the library file or any of its skills.
    """
    return load_live(path, lambda d: _read_library(d, as_numpy))


MEASURES = ("shape", "weights")

SHAPE_THRESHOLD = 0.95
"""Default ``recognize`` threshold for ``measure="shape"`` (``jaxasm.dmp.shape_correlation``).

Chosen on held-out LASA demonstrations by ``jaxasm.dmp.choose_threshold``
(``python -m experiments.dmp_recognition``, full run: ``threshold_shape`` = 0.953; on the test
demos ``recognize`` then decides match vs new with balanced accuracy 0.89)."""

WEIGHT_THRESHOLD = 0.91
"""Default ``recognize`` threshold for ``measure="weights"`` (the plain correlation of Sec. 3.7),
chosen the same way (``threshold_weights`` = 0.909; balanced accuracy 0.45 on the test demos)."""


def _check_threshold(threshold, measure: str) -> float:
    if threshold is None:
        return SHAPE_THRESHOLD if measure == "shape" else WEIGHT_THRESHOLD
    t = float(threshold)
    if not -1.0 <= t <= 1.0:
        raise ValueError(f"threshold must lie in [-1, 1] (a correlation), got {threshold!r}")
    return t


def _same_basis(a, b) -> bool:
    # Forcing profiles are commensurable when the kernel centres agree (Eq. 3.4).
    return (a.n_dims, a.n_basis, a.s_min) == (b.n_dims, b.n_basis, b.s_min)


def _comparable(library: SkillLibrary, params: DMPParams, config=None) -> list[Skill]:
    shape = np.shape(params.weights)
    return [
        s
        for s in library.skills
        if isinstance(s.params, DMPParams)
        and np.shape(s.params.weights) == shape
        and (config is None or (isinstance(s.config, DMPConfig) and _same_basis(s.config, config)))
    ]


_weight_scores = jax.jit(jax.vmap(weight_correlation, in_axes=(None, 0)))


def _stack(params: list[DMPParams], dtype) -> DMPParams:
    # Stacked on the host: no device program to compile per leaf shape.
    return jax.tree.map(lambda *xs: np.stack([np.asarray(x, dtype) for x in xs]), *params)


def _shape_scores(config, params, candidates) -> np.ndarray:
    """shape_correlation of ``params`` against each candidate, one batched call per config."""
    dtype = jnp.result_type(params.weights, *(s.params.weights for s in candidates))
    scores = np.empty(len(candidates))
    groups: dict = {}
    for i, s in enumerate(candidates):
        groups.setdefault(s.config, []).append(i)
    for cfg, idx in groups.items():
        if cfg == config:  # the usual case: the query rides in the same batch, one program
            batch = _stack([params] + [candidates[i].params for i in idx], dtype)
            scores[idx] = np.asarray(shape_similarity_to_first(config, batch))
        else:
            query = _stack([params], dtype)
            batch = _stack([candidates[i].params for i in idx], dtype)
            sim = shape_similarity_matrix(config, query, batch, config_b=cfg)
            scores[idx] = np.asarray(sim[0])
    return scores


def recognize(
    library: SkillLibrary | Iterable[Skill],
    params: DMPParams,
    threshold: float | None = None,
    *,
    measure: str = "shape",
    config: DMPConfig | None = None,
) -> tuple[str | None, float]:
    """Recognise a movement against a library of skills (Sec. 3.7, 4.2).

    ``measure="shape"`` (default) compares by ``jaxasm.dmp.shape_correlation``, the weight
    correlation taken over the forcing each kernel encodes in each movement's start-goal frame
    (invariant to translation, rotation, scale and duration; 0.98 leave-one-out accuracy on the
    26 single-pattern LASA shapes). ``measure="weights"`` is the thesis's plain correlation of
    Sec. 3.7 (0.48 there). Only skills whose weights have the shape of ``params.weights`` (and,
    for ``"shape"``, a ``DMPConfig`` with the same kernel centres as ``config``) are compared.

    Args:
        library: the skills to compare against.
        params: ``DMPParams`` of the new demonstration, weights [n_dims, n_basis].
        threshold: smallest similarity in [-1, 1] that counts as a match; ``None`` takes
            ``SHAPE_THRESHOLD`` or ``WEIGHT_THRESHOLD``, chosen on held-out LASA demonstrations.
        measure: ``"shape"`` or ``"weights"``.
        config: ``DMPConfig`` ``params`` was fitted with (``"shape"`` needs its kernel centres
            and formulation); defaults to the config of the first library skill with weights of
            the same shape.

    Returns:
        ``(name, similarity)`` of the most similar skill when its similarity is at least
        ``threshold``, else ``(None, similarity)`` with the best similarity found, which is NaN
        when no skill of the library is comparable. Ties go to the earlier skill.
    """
    if not isinstance(library, SkillLibrary):
        library = SkillLibrary(tuple(library))
    if not isinstance(params, DMPParams):
        raise ValueError(f"recognize needs DMPParams, got {type(params).__qualname__}")
    if measure not in MEASURES:
        raise ValueError(f"measure must be one of {MEASURES}, got {measure!r}")
    threshold = _check_threshold(threshold, measure)
    if not all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(params)):
        raise ValueError("params contain NaN or inf")
    if config is not None and not isinstance(config, DMPConfig):
        raise ValueError(f"config must be a DMPConfig, got {type(config).__qualname__}")
    if measure == "shape" and config is None:
        shaped = _comparable(library, params)
        config = shaped[0].config if shaped and isinstance(shaped[0].config, DMPConfig) else None
    candidates = _comparable(library, params, config if measure == "shape" else None)
    if not candidates:
        return None, math.nan
    if measure == "shape":
        corr = _shape_scores(config, params, candidates)
    else:
        dtype = jnp.result_type(params.weights, *(s.params.weights for s in candidates))
        stacked = np.stack([np.asarray(s.params.weights, dtype) for s in candidates])
        corr = np.asarray(_weight_scores(np.asarray(params.weights, dtype), stacked))
    best = int(np.argmax(corr))
    value = float(corr[best])
    return (candidates[best].name if value >= threshold else None), value


def add_or_match(
    library: SkillLibrary,
    name: str,
    params: DMPParams,
    threshold: float | None = None,
    *,
    measure: str = "shape",
    config=None,
    metadata: dict | None = None,
    section: str | None = None,
) -> tuple[SkillLibrary, str | None, float]:
    """Match a demonstration against the library, or add it as a new skill (Sec. 3.7, 4.2).

    Args:
        library: the motion library.
        name: name for the new skill if it is added.
        params: ``DMPParams`` of the demonstration.
        threshold: similarity needed for a match, in [-1, 1]; ``None`` takes the default of the
            measure, chosen on held-out demonstrations (see ``recognize``).
        measure: ``"shape"`` (default) or ``"weights"``, as in ``recognize``.
        config: ``DMPConfig`` of the demonstration and of the new skill; defaults to the config
            of the first library skill with the same weight shape (a motion library shares one
            basis layout), and must be given when there is none.
        metadata, section: stored with a new skill.

    Returns:
        ``(library, matched_name, similarity)``: the unchanged library and the match, or a new
        library holding the added skill ``name`` and ``matched_name=None``; ``similarity`` as
        in ``recognize``.
    """
    if config is None:
        comparable = _comparable(library, params)
        if not comparable:
            raise ValueError(
                "add_or_match needs config= when no skill of the library has weights of shape "
                f"{list(np.shape(params.weights))}"
            )
        config = comparable[0].config
    matched, corr = recognize(library, params, threshold, measure=measure, config=config)
    if matched is not None:
        return library, matched, corr
    skill = Skill(name, config, params, metadata=dict(metadata or {}), section=section)
    return library.add(skill), None, corr
