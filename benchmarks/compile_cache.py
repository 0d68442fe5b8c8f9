"""Cold and warm ``reproduce --quick``: what the persistent compile cache saves per experiment.

``python -m benchmarks.compile_cache [--out DIR] [--only NAME ...]`` runs
``python -m experiments.reproduce --quick`` twice into ``DIR`` (default: a temporary folder) with
``JAXASM_COMPILE_CACHE`` pointing at a fresh, empty cache folder: the first run compiles
everything (cold), the second finds every program in the cache (warm). Each experiment's
``timing.json`` (``experiments._common``: wall, JAX compile seconds, cache hits and misses) is
collected into ``benchmarks/results/compile_cache.json`` and rendered into BENCHMARKS.md.

``--from COLD WARM`` instead reads two ``summary.json`` files of runs made elsewhere (e.g. a
fresh clone's ``reproduce --quick`` run twice with the cache on) and only collects them.
Takes about twice the length of one ``reproduce --quick`` (about 40 minutes on a 2-core CPU).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from benchmarks._timing import machine_info, write_json

ROOT = Path(__file__).resolve().parent.parent
RESULT = ROOT / "benchmarks" / "results" / "compile_cache.json"


def run_twice(out: Path, only: list[str]) -> tuple[dict, dict]:
    """Cold, then warm ``reproduce --quick`` into ``out/cold`` and ``out/warm``; summaries."""
    cache = Path(tempfile.mkdtemp(prefix="jaxasm-cache-"))  # fresh: the first run is cold
    env = {**os.environ, "JAXASM_COMPILE_CACHE": str(cache)}
    env.pop("JAX_COMPILATION_CACHE_DIR", None)  # a user's own cache would make "cold" warm
    summaries = []
    for phase in ("cold", "warm"):
        cmd = [sys.executable, "-m", "experiments.reproduce", "--quick", "--out", str(out / phase)]
        cmd += ["--only", *only] if only else []
        print(f"[compile_cache] {phase}: {' '.join(cmd)}", file=sys.stderr, flush=True)
        subprocess.run(cmd, cwd=ROOT, env=env, check=False)
        summaries.append(json.loads((out / phase / "summary.json").read_text()))
    return summaries[0], summaries[1]


def rows(cold: dict, warm: dict) -> list[dict]:
    """One row per experiment present in both summaries: wall and compile seconds, cold/warm."""
    out = []
    for name, c in cold["experiments"].items():
        w = warm["experiments"].get(name)
        if w is None:
            continue
        tc, tw = c.get("timing") or {}, w.get("timing") or {}
        out.append(
            {
                "experiment": name,
                "status": f"{c['status']} / {w['status']}",
                "wall_cold_s": c["wall_s"],
                "wall_warm_s": w["wall_s"],
                "compile_cold_s": tc.get("compile_s"),
                "compile_warm_s": tw.get("compile_s"),
                "run_cold_s": tc.get("run_s"),
                "run_warm_s": tw.get("run_s"),
                "warm_hits_misses": f"{tw.get('cache_hits')} / {tw.get('cache_misses')}",
                "wall_cold_over_warm": round(c["wall_s"] / w["wall_s"], 2) if w["wall_s"] else None,
            }
        )
    total = {
        "experiment": "total",
        "wall_cold_s": round(sum(r["wall_cold_s"] for r in out), 1),
        "wall_warm_s": round(sum(r["wall_warm_s"] for r in out), 1),
        "compile_cold_s": round(sum(r["compile_cold_s"] or 0.0 for r in out), 1),
        "compile_warm_s": round(sum(r["compile_warm_s"] or 0.0 for r in out), 1),
    }
    return [*out, total] if out else out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None, help="output folder of the two runs")
    parser.add_argument("--only", nargs="+", default=[], metavar="NAME", help="experiments")
    parser.add_argument("--from", dest="summaries", nargs=2, type=Path, metavar=("COLD", "WARM"))
    parser.add_argument("--json", type=Path, default=RESULT, help=f"result (default {RESULT})")
    args = parser.parse_args(argv)
    if args.summaries:
        cold, warm = (json.loads(p.read_text()) for p in args.summaries)
        command = f"python -m benchmarks.compile_cache --from {' '.join(map(str, args.summaries))}"
    else:
        out = args.out or Path(tempfile.mkdtemp(prefix="jaxasm-reproduce-"))
        cold, warm = run_twice(out, args.only)
        only = f" --only {' '.join(args.only)}" if args.only else ""
        command = f"python -m benchmarks.compile_cache{only}"
    table = rows(cold, warm)
    if not table:
        parser.error("the two runs share no experiment")
    result = {
        "benchmark": "compile_cache",
        "machine": machine_info(),
        "command": command,
        "runs": {"cold": cold.get("date"), "warm": warm.get("date")},
        "rows": table,
    }
    print(json.dumps(table[-1]), file=sys.stderr)
    write_json(args.json, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
