"""experiments._common: progress lines with an ETA, and the per-run timing.json."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import pytest

from experiments import _common
from jaxasm import compile_cache
from jaxasm._progress import eta_s, format_duration


class FakeClock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


@pytest.fixture
def clock_and_lines(monkeypatch):
    clock, lines = FakeClock(), []
    monkeypatch.setattr(_common.time, "perf_counter", clock)
    monkeypatch.setattr(_common, "log", lines.append)
    return clock, lines


def test_progress_logs_every_few_seconds_and_the_last_item_with_an_eta(clock_and_lines):
    clock, lines = clock_and_lines
    seen = []
    for i, item in enumerate(_common.progress(range(7), "cell", every_s=5.0)):
        seen.append(item)
        clock.now += 4.0 if i == 0 else 2.0  # the first item compiles
    assert seen == list(range(7))
    # After item 1 (4 s) nothing; item 2 at 6 s: 6 s since start; later items take 2 s each.
    assert lines == [
        "cell 2/7, elapsed 6.0s, ETA 10.0s",
        "cell 5/7, elapsed 12.0s, ETA 4.0s",
        "cell 7/7, elapsed 16.0s, ETA 0.0s",
    ]


def test_progress_without_a_length_and_with_a_short_iterable(clock_and_lines):
    clock, lines = clock_and_lines

    def gen():
        for i in range(3):
            clock.now += 1.0
            yield i

    assert list(_common.progress(gen(), "step")) == [0, 1, 2]
    assert lines == ["step 3, elapsed 3.0s"]  # no ETA without a total; the last item logged
    lines.clear()
    assert list(_common.progress(gen(), "step", total=5)) == [0, 1, 2]
    assert lines == ["step 3/5, elapsed 3.0s, ETA 2.0s"]  # ended early: its last item logged
    lines.clear()
    assert list(_common.progress([], "step")) == [] and lines == []


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(total=-1), "total"),
        (dict(total=2.5), "total"),
        (dict(every_s=0), "every_s"),
        (dict(every_s="5"), "every_s"),
    ],
)
def test_progress_rejects_bad_arguments_at_the_call(kwargs, match):
    with pytest.raises(ValueError, match=match):
        _common.progress(range(3), "x", **kwargs)


def test_eta_and_duration_format():
    assert eta_s(0, 10, 5.0) != eta_s(0, 10, 5.0)  # NaN: nothing done yet
    assert eta_s(2, 10, 4.0) == pytest.approx(16.0)
    assert eta_s(2, 10, 12.0, first_s=10.0) == pytest.approx(16.0)  # the compile left out
    assert eta_s(10, 10, 3.0, first_s=1.0) == 0.0
    assert [format_duration(s) for s in (4.24, 187, 7500, float("nan"), -1)] == [
        "4.2s",
        "3m07s",
        "2h05m",
        "?",
        "?",
    ]


def test_timing_counts_compiles_and_is_written_with_the_metrics(tmp_path, monkeypatch):
    monkeypatch.setenv("JAXASM_COMPILE_CACHE", "off")
    args = _common.parse_args("timing_probe", "probe", ["--out", str(tmp_path)])
    assert args.cache_dir == compile_cache.cache_dir()  # the suite's own (tests/conftest.py)
    jax.jit(lambda x: jnp.cos(x) * 3.25 + x.sum())(jnp.arange(5.0)).block_until_ready()
    t = _common.timing()
    assert t["n_compiles"] >= 1 and t["compile_s"] > 0
    assert t["run_s"] == pytest.approx(t["wall_s"] - t["compile_s"], abs=2e-3)
    _common.write_metrics(args.dir, {"x": 1.0})
    written = json.loads((tmp_path / "timing_probe" / "timing.json").read_text())
    assert {"wall_s", "compile_s", "run_s", "cache_hits", "cache_misses", "cache_dir"} <= set(
        written
    )
    assert written["cache_dir"] == (None if args.cache_dir is None else str(args.cache_dir))
    assert written["cache_hits"] + written["cache_misses"] <= written["n_compiles"]
    assert written["n_compiles"] >= 1
    # A second run in the same process counts only its own compiles.
    _common.parse_args("timing_probe2", "probe", ["--out", str(tmp_path)])
    assert _common.timing()["n_compiles"] == 0
