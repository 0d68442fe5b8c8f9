"""Run every experiment and collect the results into ``DIR/REPORT.md`` and ``DIR/summary.json``.

``python -m experiments.reproduce [--quick] [--out DIR] [--only NAME ...] [--skip NAME ...]``

Each experiment runs in its own subprocess, so one crash (or one JAX/MuJoCo state leak) does not
take the others down; its stdout and stderr go to ``DIR/<name>/log.txt``. This module only
orchestrates and never imports JAX. The exit code is 0 when every selected experiment succeeded.
Experiments run in name order, except that one loading another's saved skill runs after it
(``RUN_AFTER``: failure_detection after pi2_box_flip).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path

from experiments._common import log
from experiments._render import RENDERS

PACKAGE_DIR = Path(__file__).resolve().parent
NOT_EXPERIMENTS = {"__init__", "reproduce"}
TIMING = "timing.json"  # written by experiments._common (compile and run time)
LOG_TAIL_LINES = 30
LIST_HEAD = 6  # list metrics longer than this are shown as their first items and a count
# Experiments that load a skill another one saves under DIR/skills run after it (else they
# learn it again with the same function and seed: the same skill, a minute later).
RUN_AFTER = {"failure_detection": ("pi2_box_flip",)}


def discover(package_dir: Path = PACKAGE_DIR) -> list[str]:
    """Names of the experiment modules in ``package_dir``, sorted (no ``_*``, no ``reproduce``)."""
    names = (p.stem for p in Path(package_dir).glob("*.py"))
    return sorted(n for n in names if not n.startswith("_") and n not in NOT_EXPERIMENTS)


def run_order(names: list[str], after: dict = RUN_AFTER) -> list[str]:
    """``names`` in their order, except that each name listed in ``after`` moves behind the
    experiments it needs (those among ``names``)."""
    order: list[str] = []

    def place(name: str) -> None:
        if name in order:
            return
        for need in after.get(name, ()):
            if need in names:
                place(need)
        order.append(name)

    for name in names:
        place(name)
    return order


def run_one(name: str, package_dir: Path, out: Path, quick: bool) -> dict:
    """Run ``python -m <package>.<name>`` with its output in ``out/<name>/log.txt``; one record."""
    exp_dir = out / name
    exp_dir.mkdir(parents=True, exist_ok=True)
    # The run regenerates these; clearing them keeps a crashed run from reporting an older run's
    # numbers and figures as its own.
    own = ["metrics.json", RENDERS, TIMING]
    for stale in [*(exp_dir / n for n in own), *exp_dir.glob("*.png"), *exp_dir.glob("*.gif")]:
        stale.unlink(missing_ok=True)
    cmd = [sys.executable, "-m", f"{package_dir.name}.{name}", "--out", str(out)]
    if quick:
        cmd.append("--quick")
    # Unbuffered, so that stdout and stderr interleave in the log in the order they were written.
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    start = time.perf_counter()
    with open(exp_dir / "log.txt", "w") as log_file:
        proc = subprocess.run(
            cmd, cwd=package_dir.parent, stdout=log_file, stderr=subprocess.STDOUT, env=env
        )
    wall = time.perf_counter() - start
    metrics, renders, timing = (_read_json(exp_dir / n) for n in ("metrics.json", RENDERS, TIMING))
    pictures = {r.get(k) for r in renders.values() for k in ("gif", "png")}
    rel = lambda name: (exp_dir / name).relative_to(out).as_posix()  # noqa: E731
    return {
        "status": "ok" if proc.returncode == 0 else "failed",
        "returncode": proc.returncode,
        "wall_s": round(wall, 2),
        "metrics": metrics,
        "figures": sorted(rel(p.name) for p in exp_dir.glob("*.png") if p.name not in pictures),
        "renders": {
            name: {k: rel(v) if k in ("gif", "png") else v for k, v in r.items()}
            for name, r in renders.items()
        },
        "timing": timing,
        "log": rel("log.txt"),
    }


def _read_json(path: Path) -> dict:
    return json.loads(path.read_text()) if path.exists() else {}


def fmt_value(value) -> str:
    """A metric value for a table cell: floats to 4 significant digits, long lists shortened."""
    if isinstance(value, bool) or value is None:
        return json.dumps(value)
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, list):
        items = [fmt_value(v) for v in value[:LIST_HEAD]]
        if len(value) > LIST_HEAD:
            items.append(f"… ({len(value)} items)")
        return "[" + ", ".join(items) + "]"
    return str(value)


def flatten(metrics: dict, prefix: str = "") -> dict:
    """Nested dicts become dotted keys, so every metric gets its own table row."""
    rows = {}
    for key, value in metrics.items():
        if isinstance(value, dict):
            rows.update(flatten(value, f"{prefix}{key}."))
        else:
            rows[f"{prefix}{key}"] = value
    return rows


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _compile_cells(timing: dict) -> str:
    if not timing:
        return "- | -"
    compile_s = timing.get("compile_s")
    hits, misses = timing.get("cache_hits"), timing.get("cache_misses")
    cache = "off" if timing.get("cache_dir") is None else f"{hits} / {misses}"
    return f"{compile_s:.1f} | {cache}" if compile_s is not None else f"- | {cache}"


def _picture_cell(renders: dict) -> str:
    if not renders:
        return "-"
    drawn = sum("gif" in p for p in renders.values())
    note = "" if drawn == len(renders) else " (not rendered: see section)"
    return f"{drawn} of {len(renders)}{note}"


def _tail(path: Path, n: int = LOG_TAIL_LINES) -> str:
    lines = path.read_text(errors="replace").splitlines() if path.exists() else []
    return "\n".join(lines[-n:])


def write_report(out: Path, results: dict, quick: bool, command: str, date: str) -> Path:
    """Write ``out/REPORT.md``: summary table, one section per experiment, saved skills."""
    lines = [
        "# Experiment report",
        "",
        f"- Date: {date}",
        f"- Command: `{command}`",
        f"- Mode: {'quick' if quick else 'full'}",
        "",
        "Compile: JAX compile time inside the experiment (persistent cache hits / misses); a",
        "second run with the compile cache on compiles almost nothing.",
        "",
        "| experiment | status | wall time (s) | compile (s) | cache hits / misses | pictures |",
        "|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {n} | {r['status']} | {r['wall_s']:.1f} | {_compile_cells(r.get('timing', {}))} "
        f"| {_picture_cell(r.get('renders', {}))} |"
        for n, r in results.items()
    ]
    for name, r in results.items():
        lines += ["", f"## {name}", ""]
        status = f"**{r['status']}** (exit {r['returncode']}), {r['wall_s']:.1f} s"
        lines.append(f"Status: {status}, [log]({r['log']})")
        if r["metrics"]:
            lines += ["", "| key | value |", "|---|---|"]
            lines += [
                f"| {_cell(k)} | {_cell(fmt_value(v))} |" for k, v in flatten(r["metrics"]).items()
            ]
        for name, pic in r.get("renders", {}).items():
            if "not_rendered" in pic:
                lines += ["", f"*{name}: not rendered* ({_cell(pic['not_rendered'])})"]
            else:
                lines += ["", f"![{name}]({pic['gif']})", "", f"*{_cell(pic['caption'])}* "
                          f"(filmstrip: [{Path(pic['png']).name}]({pic['png']}))"]  # fmt: skip
        for fig in r["figures"]:
            lines += ["", f"![{Path(fig).name}]({fig})"]
        if r["status"] != "ok":
            lines += ["", f"Last {LOG_TAIL_LINES} lines of the log:", "", "```text"]
            lines += [_tail(out / r["log"]), "```"]
    skills = out / "skills"
    if skills.is_dir():
        lines += ["", "## Saved skills", ""]
        lines += [f"- `{p.name}`" for p in sorted(skills.iterdir()) if p.is_dir()]
    path = out / "REPORT.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def main(argv=None, package_dir: Path = PACKAGE_DIR) -> int:
    """Run the selected experiments of ``package_dir``, write the report; 0 if all succeeded."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = argparse.ArgumentParser(prog="python -m experiments.reproduce", description=__doc__)
    parser.add_argument("--quick", action="store_true", help="pass --quick to every experiment")
    parser.add_argument("--out", default="results", help="output folder (default: results)")
    parser.add_argument("--only", nargs="+", action="extend", default=[], metavar="NAME")
    parser.add_argument("--skip", nargs="+", action="extend", default=[], metavar="NAME")
    args = parser.parse_args(argv)

    package_dir = Path(package_dir).resolve()
    available = discover(package_dir)
    unknown = sorted(set(args.only + args.skip) - set(available))
    if unknown:
        parser.error(f"unknown experiment(s) {unknown}; available: {available}")
    names = [n for n in available if (not args.only or n in args.only) and n not in args.skip]
    names = run_order(names)

    # Absolute, because the children run with the repository root as their working directory.
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    date = datetime.now().astimezone().isoformat(timespec="seconds")
    command = shlex.join(["python", "-m", "experiments.reproduce", *argv])

    results = {}
    for i, name in enumerate(names, 1):
        log(f"[{i}/{len(names)}] {name} ...")
        results[name] = r = run_one(name, package_dir, out, args.quick)
        log(f"[{i}/{len(names)}] {name} ... {r['status']} ({r['wall_s']:.1f} s)")

    report = write_report(out, results, args.quick, command, date)
    summary = {"date": date, "command": command, "quick": args.quick, "experiments": results}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    failed = [n for n, r in results.items() if r["status"] != "ok"]
    log(f"wrote {report}; {len(names) - len(failed)}/{len(names)} ok, failed: {failed or 'none'}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
