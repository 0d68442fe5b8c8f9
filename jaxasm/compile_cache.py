"""JAX's persistent compilation cache for experiment and notebook runs (opt-in).

Compiling dominates short runs on a CPU (an MJX rollout program takes tens of seconds to compile
and milliseconds to run). With the cache on, a second process that jit-compiles the same program
(same code, shapes, flags and JAX version) loads the executable from disk instead::

    from jaxasm import compile_cache

    compile_cache.enable()          # ~/.cache/jaxasm/jax (or $XDG_CACHE_HOME/jaxasm/jax)
    compile_cache.enable("/scratch/jax-cache")

Importing ``jaxasm`` changes no JAX setting; the experiment scripts (``experiments._common``)
call :func:`enable`, and a notebook may. The environment variable ``JAXASM_COMPILE_CACHE``
decides over the caller: ``0``, ``off``, ``false`` or ``no`` turns the cache off (:func:`enable`
then changes nothing and returns ``None``), any other non-empty value is the cache directory.

The cache directory is trusted code: do not point it at a folder that others can write to. Its
size is not limited; delete the folder to clear it.
"""

from __future__ import annotations

import os
from pathlib import Path

ENV_VAR = "JAXASM_COMPILE_CACHE"
"""Environment variable: ``0``/``off``/``false``/``no`` disables, any other value is the path."""

OFF_VALUES = frozenset({"0", "off", "false", "no"})
MIN_COMPILE_TIME_S = 0.0
"""Compiles shorter than this are not written. JAX's default, 1 s, skips most of a CPU run's
programs: ``dmp_basics --quick`` compiles 100, 82 of them under 0.5 s but 4 s together; with
all cached its warm compile time is 0.6 s instead of 4 s."""


def default_dir() -> Path:
    """``$XDG_CACHE_HOME/jaxasm/jax``, or ``~/.cache/jaxasm/jax`` when XDG_CACHE_HOME is unset."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "jaxasm" / "jax"


def _checked_dir(path, source: str) -> Path:
    """``path`` as an absolute, existing, writable directory (created if missing)."""
    if isinstance(path, str) and not path.strip():
        raise ValueError(f"{source}: empty path for the compile cache")
    try:
        directory = Path(os.fspath(path)).expanduser().resolve()
    except TypeError as e:
        raise ValueError(f"{source}: expected a path, got {type(path).__name__}") from e
    if directory.exists() and not directory.is_dir():
        raise ValueError(f"{source}: {directory} exists and is not a directory")
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(f"{source}: cannot create the cache directory {directory}: {e}") from e
    if not os.access(directory, os.W_OK | os.X_OK):
        raise ValueError(f"{source}: the cache directory {directory} is not writable")
    return directory


def enable(path: str | os.PathLike | None = None, *, min_compile_time_s: float | None = None):
    """Turn on JAX's persistent compilation cache in this process; return its directory.

    Args:
        path: cache directory (created if missing). ``None``: the directory JAX already has
            (``JAX_COMPILATION_CACHE_DIR`` or an earlier ``jax_compilation_cache_dir``
            setting), else :func:`default_dir`. ``JAXASM_COMPILE_CACHE`` overrides it.
        min_compile_time_s: write only executables that took at least this long to compile
            (default :data:`MIN_COMPILE_TIME_S`; ``0`` writes every one). Entries of any size
            are written.

    Returns:
        ``Path`` of the cache directory in use, or ``None`` when ``JAXASM_COMPILE_CACHE``
        turns the cache off (then no JAX setting is changed).

    Raises:
        ValueError: the directory (from ``path`` or the environment variable, which the message
            names) cannot be created or written, or ``min_compile_time_s`` is negative or not
            finite.

    Call it before the first ``jit`` whose executable should be cached; compiles before it
    are not written. Safe to call again (the last directory wins).
    """
    env = os.environ.get(ENV_VAR, "").strip()
    if env.lower() in OFF_VALUES:
        return None
    if min_compile_time_s is None:
        min_compile_time_s = MIN_COMPILE_TIME_S
    try:
        min_compile_time_s = float(min_compile_time_s)
    except (TypeError, ValueError) as e:
        raise ValueError(
            f"min_compile_time_s: expected a number, got {min_compile_time_s!r}"
        ) from e
    if not (min_compile_time_s >= 0 and min_compile_time_s != float("inf")):
        raise ValueError(f"min_compile_time_s: must be finite and >= 0, got {min_compile_time_s}")

    import jax
    from jax.experimental.compilation_cache import compilation_cache

    if env and env.lower() not in ("1", "on", "true", "yes"):
        directory = _checked_dir(env, f"${ENV_VAR}")
    elif path is not None:
        directory = _checked_dir(path, "path")
    elif jax.config.jax_compilation_cache_dir:
        directory = _checked_dir(jax.config.jax_compilation_cache_dir, "jax_compilation_cache_dir")
    else:
        directory = _checked_dir(default_dir(), "default_dir()")

    jax.config.update("jax_enable_compilation_cache", True)
    jax.config.update("jax_compilation_cache_dir", str(directory))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", min_compile_time_s)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)  # no size floor
    # JAX decides once per process whether the cache is in use (at the first compile); forget
    # that decision so a call after some compiles still takes effect for the next ones.
    compilation_cache.reset_cache()
    return directory


def cache_dir() -> Path | None:
    """The persistent cache directory JAX uses now (``None``: the cache is off)."""
    import jax

    if not jax.config.jax_enable_compilation_cache or not jax.config.jax_compilation_cache_dir:
        return None
    return Path(jax.config.jax_compilation_cache_dir)
