"""``experiments.reproduce`` on a throw-away package of two tiny experiments, one failing."""

from __future__ import annotations

import json
import struct
import sys
import zlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:  # ``experiments`` is a top-level folder, not part of the wheel
    sys.path.insert(0, str(ROOT))

from experiments import reproduce  # noqa: E402


def _tiny_png() -> bytes:
    """A valid 1x1 grey PNG, so the figure in the report is a real image."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (
            struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
        )

    header = struct.pack(">IIBBBBB", 1, 1, 8, 0, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(b"\x00\x80"))
        + chunk(b"IEND", b"")
    )


GOOD = """
import argparse, json, sys
from pathlib import Path

p = argparse.ArgumentParser()
p.add_argument("--quick", action="store_true")
p.add_argument("--out")
args = p.parse_args()
d = Path(args.out) / "good"
d.mkdir(parents=True, exist_ok=True)
print("hello from good", file=sys.stderr)
metrics = {{"loss": 0.123456789, "curve": list(range(20)), "quick": args.quick,
           "nested": {{"err": 2.0 / 3.0}}, "label": "a|b"}}
(d / "metrics.json").write_text(json.dumps(metrics))
(d / "fig.png").write_bytes({png!r})
# what experiments._render.save_rollouts and experiments._common write
(d / "roll.gif").write_bytes(b"GIF89a")
(d / "roll.png").write_bytes({png!r})
renders = {{"roll": {{"gif": "roll.gif", "png": "roll.png", "caption": "the stroke"}},
            "cam": {{"not_rendered": "no OpenGL context", "caption": "a view"}}}}
(d / "renders.json").write_text(json.dumps(renders))
timing = {{"compile_s": 1.25, "cache_hits": 2, "cache_misses": 3, "cache_dir": "/c"}}
(d / "timing.json").write_text(json.dumps(timing))
"""

BAD = """
import sys
for i in range(50):
    print(f"line {i}", file=sys.stderr)
raise RuntimeError("boom")
"""


@pytest.fixture
def package(tmp_path: Path) -> Path:
    pkg = tmp_path / "fake_experiments"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "_helpers.py").write_text("")
    (pkg / "reproduce.py").write_text("raise SystemExit('must not be run')\n")
    (pkg / "good.py").write_text(GOOD.format(png=_tiny_png()))
    (pkg / "bad.py").write_text(BAD)
    return pkg


def test_discover_real_package_excludes_helpers():
    names = reproduce.discover()
    assert names == sorted(names)
    assert not {"_common", "reproduce", "__init__"} & set(names)


def test_run_order_puts_skill_producers_first():
    after = {"c": ("a",), "a": ("b",)}
    assert reproduce.run_order(["a", "b", "c", "d"], after) == ["b", "a", "c", "d"]
    assert reproduce.run_order(["c", "d"], after) == ["c", "d"]  # needs not selected: as given
    real = reproduce.run_order(reproduce.discover())
    assert sorted(real) == reproduce.discover()
    assert real.index("pi2_box_flip") < real.index("failure_detection")


def test_discover_fake_package(package):
    assert reproduce.discover(package) == ["bad", "good"]


def test_full_run_reports_success_and_failure(package, tmp_path):
    out = tmp_path / "results"
    (out / "skills" / "reach_v1").mkdir(parents=True)
    (out / "skills" / "notes.txt").write_text("not a skill")
    (out / "bad").mkdir()
    (out / "bad" / "metrics.json").write_text('{"stale_metric": 1}')  # from an "earlier run"
    (out / "bad" / "old.gif").write_bytes(b"GIF89a")
    (out / "bad" / "renders.json").write_text('{"old": {"gif": "old.gif", "caption": "stale"}}')

    rc = reproduce.main(["--quick", "--out", str(out)], package_dir=package)
    assert rc == 1

    summary = json.loads((out / "summary.json").read_text())
    runs = summary["experiments"]
    assert list(runs) == ["bad", "good"]
    assert runs["good"]["status"] == "ok"
    assert runs["bad"]["status"] == "failed"
    assert runs["bad"]["returncode"] != 0
    assert runs["good"]["metrics"]["loss"] == pytest.approx(0.123456789)
    assert runs["good"]["metrics"]["quick"] is True  # --quick was passed on
    assert runs["bad"]["metrics"] == {}
    assert summary["quick"] is True
    assert "hello from good" in (out / "good" / "log.txt").read_text()

    report = (out / "REPORT.md").read_text()
    lines = report.splitlines()
    assert lines[0].startswith("# ")
    assert "quick" in report and "--quick" in report
    assert any(line.startswith("| good | ok |") for line in lines)
    assert any(line.startswith("| bad | failed |") for line in lines)
    assert "## good" in lines and "## bad" in lines
    assert "| loss | 0.1235 |" in lines
    assert "| nested.err | 0.6667 |" in lines
    assert "| label | a\\|b |" in lines
    assert any(line.startswith("| curve | [0, 1, 2, 3, 4, 5, … (20 items)]") for line in lines)
    assert "![fig.png](good/fig.png)" in report
    # Rendered rollouts: the GIF with its caption and filmstrip link, not repeated as a figure;
    # a picture that could not be drawn says so; compile time and cache use in the table.
    assert "![roll](good/roll.gif)" in report and "*the stroke*" in report
    assert "[roll.png](good/roll.png)" in report and "![roll.png]" not in report
    assert "*cam: not rendered* (no OpenGL context)" in report
    assert any(
        line.startswith("| good | ok |") and "| 1.2 | 2 / 3 | 1 of 2" in line for line in lines
    )
    assert not (out / "bad" / "old.gif").exists() and "stale" not in report
    assert (out / "good" / "fig.png").read_bytes().startswith(b"\x89PNG")
    # The failure's log tail: the end of the output and the traceback, not its beginning.
    assert "RuntimeError: boom" in report
    assert "line 49" in lines and "line 0" not in lines
    assert "stale_metric" not in report
    assert "## Saved skills" in lines
    assert "- `reach_v1`" in lines and "notes.txt" not in report


def test_only_and_skip_restrict_the_run(package, tmp_path):
    out = tmp_path / "only"
    assert reproduce.main(["--out", str(out), "--only", "good"], package_dir=package) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert list(summary["experiments"]) == ["good"]
    assert summary["quick"] is False
    assert summary["experiments"]["good"]["metrics"]["quick"] is False
    assert not (out / "bad").exists()
    assert "## bad" not in (out / "REPORT.md").read_text().splitlines()

    out = tmp_path / "skip"
    assert reproduce.main(["--out", str(out), "--skip", "bad"], package_dir=package) == 0
    assert list(json.loads((out / "summary.json").read_text())["experiments"]) == ["good"]


def test_unknown_name_is_an_error(package, tmp_path):
    with pytest.raises(SystemExit) as exc:
        reproduce.main(["--out", str(tmp_path), "--only", "nope"], package_dir=package)
    assert exc.value.code == 2
