"""Timing, machine description and result writing shared by the benchmark scripts."""

from __future__ import annotations

import datetime
import json
import os
import platform
import statistics
import time
from pathlib import Path

import jax
import numpy as np


def time_call(fn, *args, repeats: int = 5, warmup: int = 1, number: int = 1) -> float:
    """Median wall-clock seconds of one ``fn(*args)`` call, waiting for JAX results.

    Args:
        fn: callable to time; its result is passed to ``jax.block_until_ready`` (a no-op for
            NumPy or other non-JAX values), so asynchronous dispatch is not mistaken for speed.
        *args: arguments of ``fn``.
        repeats: number of timed samples; the median is returned.
        warmup: untimed calls first (compilation, caches).
        number: calls per sample (the sample is divided by it), for calls too short to time alone.

    Returns:
        Median seconds per call.
    """
    for _ in range(warmup):
        jax.block_until_ready(fn(*args))
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(number):
            jax.block_until_ready(fn(*args))
        samples.append((time.perf_counter() - start) / number)
    return statistics.median(samples)


def _cpu_model() -> str:
    """CPU model name from /proc/cpuinfo, or ``platform.processor()`` where that is missing."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def machine_info() -> dict:
    """Where and when a benchmark ran: date, platform, CPUs, library versions and JAX devices."""
    return {
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpu_model": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "cpu_affinity": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "numpy": np.__version__,
        "jax": jax.__version__,
        "jax_backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
        "device_kinds": sorted({d.device_kind for d in jax.devices()}),  # the card's name
        "jax_enable_x64": bool(jax.config.jax_enable_x64),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }


def _to_builtin(obj):
    """``json`` fallback for NumPy scalars and arrays."""
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def write_json(path, obj) -> Path:
    """Write ``obj`` as indented JSON to ``path``, creating parent folders; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, indent=2, default=_to_builtin) + "\n")
    return path
