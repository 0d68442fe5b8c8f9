"""Shared plumbing for experiment scripts: arguments, output folder, metrics and figures."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np


def parse_args(name: str, description: str, argv=None) -> argparse.Namespace:
    """``--quick`` (CPU scale, minutes) and ``--out DIR`` (default ``results``), plus ``--seed``."""
    parser = argparse.ArgumentParser(prog=f"python -m experiments.{name}", description=description)
    parser.add_argument("--quick", action="store_true", help="small sizes for a CPU laptop")
    parser.add_argument("--out", default="results", help="output folder (default: results)")
    parser.add_argument("--seed", type=int, default=0, help="PRNG seed")
    args = parser.parse_args(argv)
    args.dir = Path(args.out) / name
    args.dir.mkdir(parents=True, exist_ok=True)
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


_T0 = time.perf_counter()


def log(message: str) -> None:
    """Progress line on stderr (stdout may carry third-party noise such as MJX's warp notice)."""
    print(f"[{time.perf_counter() - _T0:7.1f}s] {message}", file=sys.stderr, flush=True)


def save_learned_skill(args, name: str, config, params, *, section: str, **metadata) -> Path:
    """Save a skill learned by an experiment into ``<out>/skills/<name>`` (listed in the report)."""
    from jaxasm.skills import Skill, save_skill

    skill = Skill(
        name, config, params, metadata={"experiment": args.dir.name, **metadata}, section=section
    )
    path = save_skill(Path(args.out) / "skills" / name, skill)
    log(f"saved skill {name!r} to {path.parent}")
    return path.parent
