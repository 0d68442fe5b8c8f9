"""Argument checks shared by the packages: raised before tracing, naming the argument."""

from __future__ import annotations

import math

import jax
import numpy as np


def is_concrete(x) -> bool:
    """True when ``x`` holds values (not a tracer), so value checks can run."""
    return not isinstance(x, jax.core.Tracer)


def check_shape(name: str, x, shape: tuple) -> None:
    """Raise ``ValueError`` unless ``x`` has ``shape`` (``None`` entries match any size)."""
    actual = np.shape(x)
    ok = len(actual) == len(shape) and all(e is None or a == e for a, e in zip(actual, shape))
    if not ok:
        expected = "[" + ", ".join("*" if e is None else str(e) for e in shape) + "]"
        raise ValueError(f"{name} must have shape {expected}, got {list(actual)}")


def check_finite(name: str, x) -> None:
    """Raise ``ValueError`` if a concrete ``x`` holds NaN or inf (tracers are skipped)."""
    if is_concrete(x) and not np.all(np.isfinite(np.asarray(x))):
        raise ValueError(f"{name} contains NaN or inf")


def check_positive_scalar(name: str, x) -> None:
    """Raise ``ValueError`` unless a concrete scalar ``x`` is finite and > 0 (skips tracers)."""
    if np.ndim(x) != 0:
        raise ValueError(f"{name} must be a scalar, got shape {list(np.shape(x))}")
    if is_concrete(x):
        value = float(np.asarray(x))
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a positive finite number, got {value!r}")


def check_positive(name: str, x) -> None:
    """Raise ``ValueError`` unless every entry of a concrete ``x`` is finite and > 0."""
    if is_concrete(x):
        arr = np.asarray(x)
        if not np.all(np.isfinite(arr) & (arr > 0)):
            raise ValueError(f"{name} must be positive and finite everywhere")


def check_int(name: str, x, minimum: int = 1) -> None:
    """Raise ``ValueError`` unless ``x`` is a Python/NumPy integer >= ``minimum``."""
    if isinstance(x, bool) or not isinstance(x, int | np.integer) or x < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {x!r}")
