"""``benchmarks.compile_cache`` collecting two reproduce summaries into the cold/warm table."""

from __future__ import annotations

import json

from benchmarks import compile_cache


def summary(wall, compile_s, hits, misses, status="ok"):
    timing = {"compile_s": compile_s, "run_s": wall - compile_s, "cache_hits": hits,
              "cache_misses": misses, "cache_dir": "/c"}  # fmt: skip
    return {"date": "d", "experiments": {
        "a": {"status": status, "wall_s": wall, "timing": timing},
        "b": {"status": "ok", "wall_s": 10.0, "timing": {}},
    }}  # fmt: skip


def test_rows_pair_cold_and_warm(tmp_path):
    cold, warm = tmp_path / "cold.json", tmp_path / "warm.json"
    cold.write_text(json.dumps(summary(100.0, 60.0, 0, 50)))
    warm.write_text(json.dumps(summary(40.0, 2.0, 50, 0, status="failed")))
    out = tmp_path / "r.json"
    assert compile_cache.main(["--from", str(cold), str(warm), "--json", str(out)]) == 0
    rows = json.loads(out.read_text())["rows"]
    a, b, total = rows
    assert a["experiment"] == "a" and a["status"] == "ok / failed"
    assert (a["wall_cold_s"], a["wall_warm_s"], a["wall_cold_over_warm"]) == (100.0, 40.0, 2.5)
    assert (a["compile_cold_s"], a["compile_warm_s"]) == (60.0, 2.0)
    assert a["warm_hits_misses"] == "50 / 0"
    assert b["compile_cold_s"] is None  # an experiment without timing.json stays empty
    assert total == {"experiment": "total", "wall_cold_s": 110.0, "wall_warm_s": 50.0,
                     "compile_cold_s": 60.0, "compile_warm_s": 2.0}  # fmt: skip
