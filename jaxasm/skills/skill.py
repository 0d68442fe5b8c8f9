"""A skill (DMP config and params, optional ASM statistics and GP models) and its checkpoint.

Tamper evidence: ``skill.json`` (and a library's ``library.json``) carries ``sha256``, the digest
of the rest of the file in canonical form (keys sorted, no whitespace), so an edit of anything in
it (config, name, metadata, kinds and specs, the array record with the arrays' own sha256) is
refused at load. Files of format_version 1, written before the digest existed, still load, with
a warning that their JSON is not verified (arrays are).
"""

from __future__ import annotations

import dataclasses
import datetime
import hashlib
import json
import sys
import traceback
import warnings
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxasm.kinds import (
    array_kind,
    array_kind_of,
    as_numpy_leaf,
    config_kind,
    config_kind_of,
    dtype_name,
    json_round_trips,
    leaf_paths,
)
from jaxasm.skills import _atomic

FORMAT = "jaxasm.skill"
# 2: skill.json / library.json carry the sha256 of their own canonical JSON.
FORMAT_VERSION = 2
JSON_DIGEST = "sha256"
SKILL_JSON = "skill.json"
ARRAYS_DIR = "arrays"
SLOTS = ("params", "stats", "gp")


class CheckpointError(ValueError):
    """A checkpoint cannot be loaded: missing, damaged, from a newer format, or inconsistent.

    The message starts with the file it concerns and says what is wrong with it.
    """


@dataclasses.dataclass(frozen=True, eq=False)
class Skill:
    """A learned skill: movement (DMP) plus what was remembered while executing it.

    Arrays make equality ill-defined, so skills compare by identity; compare fields instead.

    Attributes:
        name: the skill's name (key in a ``SkillLibrary``).
        config: static settings of the movement, a registered config (``DMPConfig``).
        params: a registered array kind matching ``config`` (``DMPParams`` with weights
            [n_dims, n_basis], start/goal [n_dims], tau [], amplitude [n_dims] for
            ``"bts_amplitude"``).
        stats: optional registered array kind, the ASM sensor statistics (Table 5.1).
        gp: optional registered array kind, GP calibration models (Ch. 6).
        metadata: free-form user fields; plain JSON that reads back equal (lists, not tuples).
        section: thesis section or experiment the skill comes from, e.g. ``"4.3"``.
        created: ISO 8601 time the skill was made; ``save_skill`` fills in the time of saving
            when ``None``.
    """

    name: str
    config: Any
    params: Any
    stats: Any = None
    gp: Any = None
    metadata: dict = dataclasses.field(default_factory=dict)
    section: str | None = None
    created: str | None = None

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"Skill name must be a non-empty string, got {self.name!r}")
        config_kind_of(self.config)
        if self.params is None:
            raise ValueError(f"skill {self.name!r}: params are required")
        for slot in SLOTS:
            value = getattr(self, slot)
            if value is not None:
                _check_value(f"skill {self.name!r}: {slot}", value, self.config)
        if not isinstance(self.metadata, dict) or not json_round_trips(self.metadata):
            raise ValueError(
                f"skill {self.name!r}: metadata must be a dict of plain JSON values that reads "
                "back equal (str keys, lists not tuples, no NaN), got "
                f"{self.metadata!r:.200}"
            )
        for field in ("section", "created"):
            value = getattr(self, field)
            if value is not None and not isinstance(value, str):
                raise ValueError(f"skill {self.name!r}: {field} must be a string or None")


def _check_value(what: str, value, config) -> dict:
    """Check ``value`` against the target its own spec gives (and against ``config``)."""
    kind = array_kind_of(value)
    spec = kind.spec(value)
    if kind.check_config is not None:
        try:
            kind.check_config(spec, config)
        except ValueError as e:
            raise ValueError(f"{what}: {e}") from None
    target = dict(leaf_paths(kind.abstract(spec)))
    actual = dict(leaf_paths(value))
    if set(target) != set(actual):
        raise ValueError(f"{what}: fields {sorted(actual)} do not match {sorted(target)}")
    for path, sds in target.items():
        shape, dtype = tuple(np.shape(actual[path])), dtype_name(actual[path])
        if shape != tuple(sds.shape) or dtype != np.dtype(sds.dtype).name:
            raise ValueError(
                f"{what}: {path} is {list(shape)} {dtype}, but {kind.name} with {spec} needs "
                f"{list(sds.shape)} {np.dtype(sds.dtype).name}"
            )
    return spec


def _sha256(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def _json_digest(record: dict) -> str:
    """sha256 of ``record`` without its digest field, as canonical JSON (sorted, compact)."""
    body = {k: v for k, v in record.items() if k != JSON_DIGEST}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    return hashlib.sha256(text.encode("ascii")).hexdigest()


def sealed_json(record: dict) -> bytes:
    """The file text of ``record`` with its digest added (``JSON_DIGEST``).

    The digest is taken of the record as it will read back, so floats and the like are hashed in
    the form the reader sees.
    """
    record = json.loads(json.dumps(record, allow_nan=False))
    record[JSON_DIGEST] = _json_digest(record)
    return (json.dumps(record, indent=2, allow_nan=False) + "\n").encode()


def _check_params_values(name: str, params) -> None:
    """Refuse to store params with NaN/inf entries or a tau that is not positive."""
    for path, leaf in leaf_paths(params):
        a = np.asarray(leaf)
        if np.issubdtype(a.dtype, np.inexact) and not np.all(np.isfinite(a)):
            raise ValueError(f"skill {name!r}: params/{path} contains NaN or inf")
    tau = getattr(params, "tau", None)
    if tau is not None:
        t = np.asarray(tau, np.float64)
        if not np.all(np.isfinite(t) & (t > 0)):
            raise ValueError(
                f"skill {name!r}: params.tau must be positive (a duration in seconds), got "
                f"{t.tolist()!r}"
            )


def _is_closed_loop_report(args) -> bool:
    """The report of a tensorstore read completing into orbax's already closed event loop."""
    if not isinstance(args.exc_value, RuntimeError) or str(args.exc_value) != (
        "Event loop is closed"
    ):
        return False
    return any(f.name == "call_soon_threadsafe" for f in traceback.extract_tb(args.exc_traceback))


def _silence_closed_loop_reports() -> None:
    """Drop orbax's "Event loop is closed" tracebacks that follow a refused load.

    When one read of a damaged checkpoint fails, orbax closes its event loop while tensorstore's
    other reads still complete into it, and each reports the RuntimeError through
    ``sys.unraisablehook`` (possibly much later). Installed once, on the first refusal; every
    other report goes to the hook that was there before.
    """
    previous = sys.unraisablehook
    if getattr(previous, "_jaxasm_closed_loop_filter", False):
        return

    def hook(args):
        if not _is_closed_loop_report(args):
            previous(args)

    hook._jaxasm_closed_loop_filter = True
    sys.unraisablehook = hook


def _nested(pairs) -> dict:
    """``{"a/b": x}`` -> ``{"a": {"b": x}}``, the tree handed to orbax."""
    out: dict = {}
    for path, leaf in pairs:
        *parents, last = path.split("/")
        node = out
        for key in parents:
            node = node.setdefault(key, {})
        node[last] = leaf
    return out


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


def _ocp():
    # orbax is imported on first use so that `import jaxasm` stays light.
    import orbax.checkpoint as ocp

    return ocp


def check_writer() -> None:
    """Raise ``ValueError`` unless this process may write checkpoints (process 0, or alone).

    orbax 0.12 writes NumPy arrays from process 0 only: in a ``jax.distributed`` run a save by
    any other process would produce a version without its array files.
    """
    if jax.process_index() != 0:
        raise ValueError(
            f"process {jax.process_index()} of a multi-process run cannot write a checkpoint "
            "(orbax stores NumPy arrays from process 0 only); save from process 0, e.g. with "
            "jaxasm.distributed.save_skill"
        )


def _checkpointer():
    """An orbax checkpointer local to this process (also in a multi-process run).

    A skill is a small host-side pytree written (by process 0, ``check_writer``) and read by
    whichever process calls ``save_skill`` / ``load_skill``. orbax's default would make every
    process of a ``jax.distributed`` run take part in each save and load (barriers over all
    processes), so a save by one process alone would wait forever; naming this process as the
    only active one skips those barriers (``jaxasm.distributed.save_skill`` is the save of a
    multi-process run).
    """
    ocp = _ocp()
    me = jax.process_index()
    options = ocp.options.MultiprocessingOptions(primary_host=me, active_processes={me})
    return ocp.StandardCheckpointer(multiprocessing_options=options)


def _first_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0][:300] if text else ''}"


def write_skill_files(directory: Path, skill: Skill) -> None:
    """Write ``skill.json`` and the orbax ``arrays/`` of ``skill`` into an empty ``directory``."""
    import jaxasm

    if not isinstance(skill, Skill):
        raise TypeError(f"expected a Skill, got {type(skill).__qualname__}")
    check_writer()
    _check_params_values(skill.name, skill.params)
    ckind = config_kind_of(skill.config)
    config_json = ckind.to_json(skill.config)
    if not json_round_trips(config_json) or ckind.from_json(config_json) != skill.config:
        raise ValueError(f"{ckind.name} {skill.config!r} does not survive a JSON round trip")
    kinds: dict[str, Any] = {
        "config": {"name": ckind.name, "module": ckind.module},
    }
    arrays: dict[str, np.ndarray] = {}
    for slot in SLOTS:
        value = getattr(skill, slot)
        if value is None:
            kinds[slot] = None
            continue
        kind = array_kind_of(value)
        spec = _check_value(slot, value, skill.config)
        if not json_round_trips(spec):
            raise ValueError(f"{kind.name} spec {spec!r} is not plain JSON")
        kinds[slot] = {"name": kind.name, "module": kind.module, "spec": spec}
        for path, leaf in leaf_paths(value):
            arrays[f"{slot}/{path}"] = as_numpy_leaf(leaf)
    record = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "jaxasm_version": jaxasm.__version__,
        "name": skill.name,
        "created": skill.created or _now(),
        "saved": _now(),
        "section": skill.section,
        "config": config_json,
        "kinds": kinds,
        "arrays": {
            path: {"shape": list(a.shape), "dtype": a.dtype.name, "sha256": _sha256(a)}
            for path, a in arrays.items()
        },
        "metadata": skill.metadata,
    }
    # NumPy leaves rather than jax.Arrays: the checkpoint then records no device or sharding and
    # restores on any backend (orbax's leniency with NumPy targets is guarded in _restore).
    checkpointer = _checkpointer()
    try:
        checkpointer.save(directory / ARRAYS_DIR, _nested(arrays.items()))
        checkpointer.wait_until_finished()
    finally:
        checkpointer.close()
    _atomic.write_file_synced(directory / SKILL_JSON, sealed_json(record))


def read_json(path: Path, expected_format: str) -> dict:
    """Read a checkpoint's JSON file and check its format, format_version and digest."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise CheckpointError(f"{path}: missing") from None
    except (OSError, UnicodeDecodeError) as e:
        raise CheckpointError(f"{path}: unreadable ({_first_line(e)})") from None
    try:
        record = json.loads(text)
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{path}: not valid JSON, truncated or corrupted ({e})") from None
    if not isinstance(record, dict):
        raise CheckpointError(f"{path}: expected a JSON object, got {type(record).__name__}")
    fmt = record.get("format")
    if fmt != expected_format:
        raise CheckpointError(f"{path}: format is {fmt!r}, expected {expected_format!r}")
    version = record.get("format_version")
    if isinstance(version, bool) or not isinstance(version, int):
        raise CheckpointError(f"{path}: format_version missing or not an integer: {version!r}")
    if version > FORMAT_VERSION:
        raise CheckpointError(
            f"{path}: format_version {version} is newer than this jaxasm reads (up to "
            f"{FORMAT_VERSION}); it was written by jaxasm {record.get('jaxasm_version')!r}, "
            "upgrade jaxasm to load it"
        )
    if version < 1:
        raise CheckpointError(f"{path}: unknown format_version {version}")
    if version == 1:
        warnings.warn(
            f"{path}: format_version 1 carries no checksum of its JSON, so its config, name and "
            "metadata are not verified (its arrays are); save it again to seal it",
            stacklevel=3,
        )
        return record
    stored = record.get(JSON_DIGEST)
    if not isinstance(stored, str):
        raise CheckpointError(f"{path}: {JSON_DIGEST} missing, so the file cannot be verified")
    if stored != _json_digest(record):
        raise CheckpointError(
            f"{path}: checksum mismatch: the file was edited or corrupted after it was written "
            "(the digest covers all of it: config, name, metadata, kinds and the array record)"
        )
    return record


def _targets(jpath: Path, record: dict):
    """Config and, per slot, (kind, abstract target) built from the JSON alone."""
    kinds = record["kinds"]
    info = kinds["config"]
    ckind = config_kind(info["name"], info.get("module"))
    if ckind is None:
        raise CheckpointError(f"{jpath}: unknown config kind {info['name']!r}")
    try:
        config = ckind.from_json(record["config"])
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{jpath}: config is invalid ({_first_line(e)})") from None
    targets = {}
    for slot in SLOTS:
        info = kinds.get(slot)
        if info is None:
            if slot == "params":
                raise CheckpointError(f"{jpath}: no params recorded")
            continue
        kind = array_kind(info["name"], info.get("module"))
        if kind is None:
            raise CheckpointError(
                f"{jpath}: unknown {slot} kind {info['name']!r} (module {info.get('module')!r} "
                "registers it; import it first)"
            )
        spec = info["spec"]
        if kind.check_config is not None:
            try:
                kind.check_config(spec, config)
            except ValueError as e:
                raise CheckpointError(
                    f"{jpath}: {slot} do not match the stored config: {e}"
                ) from None
        try:
            targets[slot] = (kind, kind.abstract(spec))
        except (KeyError, TypeError, ValueError) as e:
            raise CheckpointError(
                f"{jpath}: {slot} spec {spec!r} is malformed ({_first_line(e)})"
            ) from None
    return config, targets


def _describe(sds) -> str:
    return f"{list(sds[0])} {sds[1]}"


def _compare(where: str, found: dict, expected: dict, what: str) -> None:
    """Raise unless ``found`` has exactly the paths, shapes and dtypes of ``expected``."""
    if set(found) != set(expected):
        missing, extra = sorted(set(expected) - set(found)), sorted(set(found) - set(expected))
        raise CheckpointError(
            f"{where}: {what} does not match the structure the stored config gives "
            f"(missing {missing}, unexpected {extra})"
        )
    for path, want in expected.items():
        if found[path] != want:
            raise CheckpointError(
                f"{where}: {path} is {_describe(found[path])} in {what}, but the stored config "
                f"gives {_describe(want)}"
            )


def _restore(arrays_dir: Path, target: dict, expected: dict) -> dict:
    """Restore the arrays of ``arrays_dir`` strictly against ``target``; ``{path: ndarray}``."""
    if not arrays_dir.is_dir():
        raise CheckpointError(f"{arrays_dir}: missing")
    checkpointer = _checkpointer()
    try:
        # orbax 0.12.13 restores NumPy-saved arrays at their stored shape whatever the target
        # says and casts them to the target's dtype, so shapes and dtypes on disk are compared
        # to the config's before anything is read.
        try:
            meta = checkpointer.metadata(arrays_dir).item_metadata.tree
            on_disk = {
                p: (tuple(m.shape), np.dtype(m.dtype).name)
                for p, m in leaf_paths(meta if isinstance(meta, dict) else dict(meta))
            }
        except Exception as e:  # orbax raises a variety of types for damaged metadata
            raise CheckpointError(
                f"{arrays_dir}: array metadata unreadable, truncated or corrupted "
                f"({_first_line(e)})"
            ) from None
        _compare(str(arrays_dir), on_disk, expected, "the array files")
        try:
            restored = checkpointer.restore(arrays_dir, target)
        except Exception as e:  # tensorstore errors reach us as ValueError, or bare Exception
            _silence_closed_loop_reports()
            raise CheckpointError(
                f"{arrays_dir}: array data unreadable, truncated or corrupted ({_first_line(e)})"
            ) from None
    finally:
        checkpointer.close()
    out = {}
    for path, leaf in leaf_paths(restored):
        if not isinstance(leaf, np.ndarray):
            leaf = np.asarray(leaf)
        out[path] = leaf
    found = {p: (a.shape, a.dtype.name) for p, a in out.items()}
    _compare(str(arrays_dir), found, expected, "the restored arrays")
    return out


def read_skill_files(directory: Path, *, as_numpy: bool = False) -> Skill:
    """Read the skill written by ``write_skill_files`` into ``directory``, checking everything."""
    jpath = directory / SKILL_JSON
    record = read_json(jpath, FORMAT)
    try:
        config, targets = _targets(jpath, record)
        arrays_record = record["arrays"]
        stored = {
            p: (tuple(int(n) for n in a["shape"]), str(a["dtype"]))
            for p, a in arrays_record.items()
        }
        name, metadata = record["name"], record["metadata"]
    except CheckpointError:
        raise
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise CheckpointError(f"{jpath}: malformed ({_first_line(e)})") from None
    expected = {
        f"{slot}/{path}": (tuple(sds.shape), np.dtype(sds.dtype).name)
        for slot, (_, target) in targets.items()
        for path, sds in leaf_paths(target)
    }
    _compare(str(jpath), stored, expected, "the array record")
    target_tree = _nested(
        (f"{slot}/{path}", sds)
        for slot, (_, target) in targets.items()
        for path, sds in leaf_paths(target)
    )
    arrays = _restore(directory / ARRAYS_DIR, target_tree, expected)
    for path, a in arrays.items():
        if _sha256(a) != arrays_record[path].get("sha256"):
            raise CheckpointError(
                f"{directory / ARRAYS_DIR}: checksum mismatch for {path}: the array data was "
                f"corrupted or edited after {jpath.name} was written"
            )
    values = {}
    for slot, (_, target) in targets.items():
        leaves = [
            _to_leaf(arrays[f"{slot}/{path}"], jpath, f"{slot}/{path}", as_numpy)
            for path, _ in leaf_paths(target)
        ]
        values[slot] = jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(target), leaves)
    try:
        return Skill(
            name=name,
            config=config,
            metadata=metadata,
            section=record.get("section"),
            created=record.get("created"),
            **values,
        )
    except ValueError as e:
        raise CheckpointError(f"{jpath}: {e}") from None


def _to_leaf(a: np.ndarray, jpath: Path, path: str, as_numpy: bool):
    if as_numpy:
        return a
    if jax.dtypes.canonicalize_dtype(a.dtype) != a.dtype:
        raise CheckpointError(
            f"{jpath}: {path} is stored as {a.dtype.name}, which a JAX array cannot hold with "
            "jax_enable_x64 off; enable x64 or pass as_numpy=True (never cast silently)"
        )
    return jnp.asarray(a)


def load_live(path, read):
    """Read the live version of the checkpoint at ``path`` with ``read(version_dir)``.

    A save of the same path may swap versions (and delete the old one) while we read; in that
    case the pointer has moved, and reading again gives the new version.
    """
    attempts = 3
    for attempt in range(attempts):
        try:
            version = _atomic.current_version(path)
        except _atomic.NoCheckpoint as e:
            raise CheckpointError(str(e)) from None
        try:
            return read(version)
        except CheckpointError:
            try:
                moved = _atomic.current_version(path) != version
            except _atomic.NoCheckpoint:
                moved = False
            if not moved or attempt == attempts - 1:
                raise
    raise AssertionError("unreachable")


def save_skill(path, skill: Skill) -> Path:
    """Save ``skill`` to the checkpoint directory ``path``, atomically replacing any earlier one.

    ``path`` holds versioned sub-directories and a ``CURRENT`` pointer file (the protocol is
    described in ``jaxasm/skills/_atomic.py``); the live version holds ``skill.json`` (format and
    jaxasm versions, name, times, section, config, kinds and their specs, per-array shape, dtype and
    sha256, metadata) and ``arrays/``, an orbax checkpoint of the arrays. A save killed midway
    leaves the previous checkpoint intact.

    Args:
        path: checkpoint directory; created if missing; must not hold unrelated files.
        skill: the skill.

    Returns:
        The live version directory (``path / open(path / "CURRENT").read().strip()``).

    Raises:
        ValueError: ``skill`` cannot be stored (unregistered types, non-JSON metadata, PRNG keys,
            NaN/inf params or a tau that is not positive), ``path`` holds files this library
            did not write (it never deletes or replaces those; see ``jaxasm/skills/_atomic.py``),
            or this is not process 0 of a multi-process run (``jaxasm.distributed.save_skill``).
    """
    if isinstance(skill, Skill):
        check_writer()  # before the directory is touched
        _check_params_values(skill.name, skill.params)
    return _atomic.save_versioned(path, lambda d: write_skill_files(d, skill))


def load_skill(path, *, as_numpy: bool = False) -> Skill:
    """Load the skill saved at ``path``, verifying it against its own stored config.

    Every array is checked against the abstract target built from the JSON config and kind
    specs (structure, shape, dtype; no padding, truncation or casting) and against its sha256.

    Args:
        path: the directory given to ``save_skill``.
        as_numpy: return NumPy leaves instead of JAX arrays (needed to read float64 arrays with
            ``jax_enable_x64`` off without rounding them).

    Returns:
        The ``Skill``, arrays bit-identical to those saved.

    Raises:
        CheckpointError: missing or damaged files, a newer or unknown format_version, an unknown
            kind, a checksum mismatch (of ``skill.json`` itself or of an array), or arrays that
            do not match the stored config.
    """
    return load_live(path, lambda d: read_skill_files(d, as_numpy=as_numpy))
