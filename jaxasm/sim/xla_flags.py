"""The XLA CPU flag that makes MJX usable on CPU, set before JAX initialises.

With XLA's default CPU fusion emitters, ``jit(vmap(mjx.step))`` of an arm scene ran at a few
env-steps/s on a 2-core CPU (jax 0.10.2, mujoco-mjx 3.17.0); ``--xla_cpu_use_fusion_emitters=false``
makes it thousands of times faster (numbers in BENCHMARKS.md and ``benchmarks/sim_throughput.py``).
The same flag slows pure-JAX DMP rollouts, so it is scoped to processes that run MJX: entry points
(tests, benchmarks, experiments that simulate) call :func:`enable_mjx_cpu_flags` *before* the
first ``import jax``. This module imports nothing from JAX, so importing it is always safe; the
library itself never calls it (it reads no environment variables), only entry points do.
"""

from __future__ import annotations

import os
import sys

MJX_CPU_FLAG = "--xla_cpu_use_fusion_emitters"
MJX_CPU_SETTING = f"{MJX_CPU_FLAG}=false"


def merged_xla_flags(existing: str | None, flag: str = MJX_CPU_SETTING) -> str:
    """``existing`` XLA_FLAGS with ``flag`` appended unless the user already set that flag.

    Args:
        existing: the current value of ``XLA_FLAGS`` (``None`` or empty when unset).
        flag: ``--name=value`` to add.

    Returns:
        The new ``XLA_FLAGS`` string. A user's own setting of the same flag name (any value) is
        kept untouched, so ``XLA_FLAGS=--xla_cpu_use_fusion_emitters=true`` still wins.
    """
    name = flag.split("=", 1)[0]
    tokens = (existing or "").split()
    if any(t == name or t.startswith(name + "=") for t in tokens):
        return " ".join(tokens)
    return " ".join([*tokens, flag])


def enable_mjx_cpu_flags(environ=None) -> bool:
    """Append ``--xla_cpu_use_fusion_emitters=false`` to ``XLA_FLAGS`` (no override).

    Call this before JAX initialises its CPU backend (before ``import jax`` is safest; XLA reads
    ``XLA_FLAGS`` once, when the first backend is created).

    Args:
        environ: mapping to edit (default ``os.environ``).

    Returns:
        ``True`` if the flag is in effect for this process as far as can be told: it was added or
        already present with value ``false``, and no JAX backend had been created yet.
    """
    env = os.environ if environ is None else environ
    env["XLA_FLAGS"] = merged_xla_flags(env.get("XLA_FLAGS"))
    in_effect = any(t == MJX_CPU_SETTING for t in env["XLA_FLAGS"].split())
    return in_effect and not _backend_initialised()


def _backend_initialised() -> bool:
    """Whether JAX is imported and has already created a backend (then XLA_FLAGS is read)."""
    if "jax" not in sys.modules:
        return False
    try:
        from jax._src import xla_bridge

        return bool(getattr(xla_bridge, "_backends", {}))
    except Exception:  # pragma: no cover - private API moved; assume the worst
        return True
