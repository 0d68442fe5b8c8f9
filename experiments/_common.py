"""Shared plumbing for experiment scripts: arguments, output folder, metrics, figures, timing
and progress lines.

Every experiment calls :func:`parse_args` first, which turns on the persistent compilation cache
(``jaxasm.compile_cache.enable``; ``JAXASM_COMPILE_CACHE=0`` turns it off) and starts the run's
timing, and :func:`write_metrics` at the end. ``DIR/<name>/timing.json`` then holds (seconds):

- ``wall_s``: wall time of the run, from the process's start (imports included; or from
  ``parse_args`` for a later run in the same process) to its exit;
- ``compile_s``: total XLA backend compile time (JAX's ``backend_compile_duration`` events: a
  compile, or a load from the persistent cache); ``run_s`` = ``wall_s`` - ``compile_s``;
- ``trace_s``, ``lower_s``: JAX tracing and lowering to MLIR (not cached, not in compile_s);
- ``n_compiles``: backend compiles and cache loads;
- ``cache_hits``: executables loaded from the persistent cache; ``cache_misses``: cache lookups
  that compiled instead; ``cache_writes``: executables written (compiles shorter than
  ``jaxasm.compile_cache.MIN_COMPILE_TIME_S`` are not); ``compile_saved_s``: the compile time
  the hits saved (as JAX records it); all 0 with the cache off;
- ``cache_dir``: the directory JAX caches in, ``null`` when the cache is off (with
  ``JAXASM_COMPILE_CACHE=0`` JAX still caches if ``JAX_COMPILATION_CACHE_DIR`` is set).
"""

from __future__ import annotations

import argparse
import atexit
import json
import math
import sys
import threading
import time
from pathlib import Path

import numpy as np

_T0 = time.perf_counter()


def _process_start() -> float:
    """``time.perf_counter()`` at this process's start (Linux ``/proc``), else at this import."""
    try:
        import os

        stat = Path("/proc/self/stat").read_text()
        start_ticks = int(stat.rsplit(")", 1)[1].split()[19])  # field 22, starttime
        uptime = float(Path("/proc/uptime").read_text().split()[0])
        age = uptime - start_ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError, AttributeError):
        return _T0
    return time.perf_counter() - max(age, 0.0) if age < 86400 else _T0


_START = _process_start()

TIMING_FILE = "timing.json"

# jax.monitoring event names (jax/_src/dispatch.py, jax/_src/compiler.py,
# jax/_src/compilation_cache.py of jax 0.10).
_DURATION_EVENTS = {
    "/jax/core/compile/backend_compile_duration": "compile_s",
    "/jax/core/compile/jaxpr_trace_duration": "trace_s",
    "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower_s",
    "/jax/compilation_cache/compile_time_saved_sec": "compile_saved_s",
}
_COUNT_EVENTS = {
    "/jax/compilation_cache/compile_requests_use_cache": "cache_requests",
    "/jax/compilation_cache/cache_hits": "cache_hits",
    "/jax/compilation_cache/cache_misses": "cache_writes",  # JAX counts an entry written
}
_lock = threading.Lock()
_totals: dict[str, float] = {}
_listening = False
_run: dict | None = None  # the current run: out_dir, start time, totals at its start


def _on_duration(event: str, duration_secs: float, **_) -> None:
    key = _DURATION_EVENTS.get(event)
    if key is not None:
        with _lock:
            _totals[key] = _totals.get(key, 0.0) + float(duration_secs)
            if key == "compile_s":
                _totals["n_compiles"] = _totals.get("n_compiles", 0) + 1


def _on_event(event: str, **_) -> None:
    key = _COUNT_EVENTS.get(event)
    if key is not None:
        with _lock:
            _totals[key] = _totals.get(key, 0) + 1


def _listen() -> None:
    """Register the jax.monitoring listeners once per process (they cannot be removed)."""
    global _listening
    if _listening:
        return
    import jax

    jax.monitoring.register_event_duration_secs_listener(_on_duration)
    jax.monitoring.register_event_listener(_on_event)
    atexit.register(_write_timing_at_exit)
    _listening = True


def start_timing(out_dir: Path, cache_dir: Path | None) -> None:
    """Start the timing of a run whose ``timing.json`` goes into ``out_dir`` (``parse_args``).

    The first run of a process counts from the process's start (its imports included); a later
    run in the same process (tests call ``main`` repeatedly) from now.
    """
    global _run
    _listen()
    with _lock:
        first = _run is None
        _run = {
            "dir": Path(out_dir),
            "t0": _START if first else time.perf_counter(),
            "base": {} if first else dict(_totals),
            "cache_dir": None if cache_dir is None else str(cache_dir),
        }


def timing() -> dict:
    """The current run's timing so far (the keys of ``timing.json``; see the module docstring)."""
    if _run is None:
        raise RuntimeError("timing(): no run started (call parse_args or start_timing first)")
    with _lock:
        now = {k: v - _run["base"].get(k, 0) for k, v in _totals.items()}
    wall = time.perf_counter() - _run["t0"]
    compile_s = now.get("compile_s", 0.0)
    hits = int(now.get("cache_hits", 0))
    return {
        "wall_s": round(wall, 3),
        "compile_s": round(compile_s, 3),
        "run_s": round(wall - compile_s, 3),
        "trace_s": round(now.get("trace_s", 0.0), 3),
        "lower_s": round(now.get("lower_s", 0.0), 3),
        "n_compiles": int(now.get("n_compiles", 0)),
        "cache_hits": hits,
        "cache_misses": int(now.get("cache_requests", 0)) - hits,
        "cache_writes": int(now.get("cache_writes", 0)),
        "compile_saved_s": round(now.get("compile_saved_s", 0.0), 3),
        "cache_dir": _run["cache_dir"],
    }


def write_timing() -> Path | None:
    """Write the current run's ``timing.json`` (also done by ``write_metrics`` and at exit)."""
    if _run is None:
        return None
    path = _run["dir"] / TIMING_FILE
    path.write_text(json.dumps(timing(), indent=2, sort_keys=True) + "\n")
    return path


def _write_timing_at_exit() -> None:
    try:
        path = write_timing()
    except OSError:  # the output folder is gone (a test's tmp dir): nothing to update
        return
    if path is not None:
        t = timing()
        log(
            f"timing: wall {t['wall_s']:.1f}s, compile {t['compile_s']:.1f}s "
            f"({t['n_compiles']} programs), cache hits {t['cache_hits']} / misses "
            f"{t['cache_misses']} ({t['cache_dir'] or 'cache off'}); wrote {path}"
        )


def parse_args(name: str, description: str, argv=None) -> argparse.Namespace:
    """``--quick`` (CPU scale, minutes) and ``--out DIR`` (default ``results``), plus ``--seed``.

    Also turns on the persistent compile cache (``jaxasm.compile_cache.enable``, opt out with
    ``JAXASM_COMPILE_CACHE=0``; ``args.cache_dir`` is the directory JAX caches in, ``None``
    when it does not) and starts the timing written to ``DIR/<name>/timing.json``.
    """
    parser = argparse.ArgumentParser(prog=f"python -m experiments.{name}", description=description)
    parser.add_argument("--quick", action="store_true", help="small sizes for a CPU laptop")
    parser.add_argument("--out", default="results", help="output folder (default: results)")
    parser.add_argument("--seed", type=int, default=0, help="PRNG seed")
    args = parser.parse_args(argv)
    args.dir = Path(args.out) / name
    args.dir.mkdir(parents=True, exist_ok=True)
    from jaxasm import compile_cache

    compile_cache.enable()
    args.cache_dir = compile_cache.cache_dir()  # also one JAX had already (JAX_COMPILATION_...)
    start_timing(args.dir, args.cache_dir)
    return args


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if hasattr(value, "tolist"):  # NumPy / JAX arrays and scalars
        return _jsonable(np.asarray(value).tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None  # JSON has no NaN/inf; a reader sees null and the log says why
    return value


def write_metrics(out_dir: Path, metrics: dict) -> Path:
    """Write ``out_dir/metrics.json`` (arrays become lists, non-finite floats become null)."""
    path = Path(out_dir) / "metrics.json"
    path.write_text(json.dumps(_jsonable(metrics), indent=2, sort_keys=True) + "\n")
    log(f"wrote {path}")
    if _run is not None and _run["dir"] == Path(out_dir):
        write_timing()  # rewritten at exit with the final wall time
    return path


def save_figure(fig, out_dir: Path, filename: str) -> Path | None:
    """Save a matplotlib figure as PNG into ``out_dir``; returns the path."""
    path = Path(out_dir) / filename
    fig.savefig(path, dpi=110, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    log(f"wrote {path}")
    return path


def pyplot():
    """matplotlib.pyplot with the non-interactive Agg backend (the ``plot`` extra)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def log(message: str) -> None:
    """Progress line on stderr (stdout may carry third-party noise such as MJX's warp notice)."""
    print(f"[{time.perf_counter() - _T0:7.1f}s] {message}", file=sys.stderr, flush=True)


def progress(iterable, desc: str, total: int | None = None, *, every_s: float = 5.0):
    """Iterate over ``iterable``, logging ``desc i/n, elapsed, ETA`` along the way.

    A line goes through :func:`log` after an item completes (when the loop asks for the next
    one) if ``every_s`` seconds have passed since the last line, and after the last item. The
    ETA comes from the items after the first (the first usually compiles)::

        for cell in progress(cells, "grid cell"):   # grid cell 12/40, elapsed 1m02s, ETA 2m20s
            ...

    Args:
        iterable: the items.
        desc: what is counted, e.g. ``"grid cell"``.
        total: the number of items (default ``len(iterable)``; without either, lines show the
            count and elapsed time only).
        every_s: the least time between two lines, > 0.

    Returns:
        A generator of the items of ``iterable``.

    Raises:
        ValueError: ``total`` is not a non-negative int or ``every_s`` not a positive number
            (at the call, before iterating).
    """
    if total is None and hasattr(iterable, "__len__"):
        total = len(iterable)
    if total is not None and (
        isinstance(total, bool) or not isinstance(total, int | np.integer) or total < 0
    ):
        raise ValueError(f"total: expected a non-negative int, got {total!r}")
    if isinstance(every_s, bool) or not isinstance(every_s, int | float) or not every_s > 0:
        raise ValueError(f"every_s: expected a positive number of seconds, got {every_s!r}")
    return _progress(iterable, str(desc), None if total is None else int(total), float(every_s))


def _progress(iterable, desc, total, every_s):
    from jaxasm._progress import eta_s, format_duration  # lazily: jaxasm imports JAX

    start = last = time.perf_counter()
    done, first_s, logged = 0, None, 0

    def line(now):
        elapsed = now - start
        if total is None:
            return f"{desc} {done}, elapsed {format_duration(elapsed)}"
        eta = format_duration(eta_s(done, total, elapsed, first_s))
        return f"{desc} {done}/{total}, elapsed {format_duration(elapsed)}, ETA {eta}"

    for item in iterable:
        yield item
        done += 1
        now = time.perf_counter()
        first_s = now - start if first_s is None else first_s
        if now - last >= every_s or done == total:
            log(line(now))
            last, logged = now, done
    if done and logged != done:  # fewer items than total, or no total: the last line
        log(line(time.perf_counter()))


def save_learned_skill(args, name: str, config, params, *, section: str, **metadata) -> Path:
    """Save a skill learned by an experiment into ``<out>/skills/<name>`` (listed in the report)."""
    from jaxasm.skills import Skill, save_skill

    skill = Skill(
        name, config, params, metadata={"experiment": args.dir.name, **metadata}, section=section
    )
    path = save_skill(Path(args.out) / "skills" / name, skill)
    log(f"saved skill {name!r} to {path.parent}")
    return path.parent
