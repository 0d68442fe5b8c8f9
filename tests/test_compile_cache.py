"""jaxasm.compile_cache: opt-in persistent compilation cache, its opt-out and its errors."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import pytest

from jaxasm import compile_cache

ROOT = Path(__file__).resolve().parents[1]

# One fresh process: JAX's settings before enable(), enable(), one new jit, the cache events.
PROBE = """
import json, sys
import jax, jax.numpy as jnp
import jaxasm, jaxasm.dmp, jaxasm.compile_cache as cc
before = jax.config.jax_compilation_cache_dir
events = []
jax.monitoring.register_event_listener(lambda e, **_: events.append(e))
d = cc.enable(sys.argv[1] if len(sys.argv) > 1 else None)
jax.jit(lambda x: jnp.sin(x) * 2.5 + jnp.cumsum(x))(jnp.arange(7.0)).block_until_ready()
print(json.dumps({
    "before": before, "dir": None if d is None else str(d),
    "jax_dir": jax.config.jax_compilation_cache_dir,
    "hits": events.count("/jax/compilation_cache/cache_hits"),
    "writes": events.count("/jax/compilation_cache/cache_misses"),
}))
"""


def probe(*args, **env_overrides):
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("JAX_COMPILATION_CACHE_DIR", compile_cache.ENV_VAR)
    }
    env.update(env_overrides)
    out = subprocess.run(
        [sys.executable, "-c", PROBE, *map(str, args)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_enable_fills_the_directory_and_a_second_process_hits_it(tmp_path):
    cache = tmp_path / "cache" / "nested"  # created on demand
    first = probe(cache)
    assert first["before"] is None  # importing jaxasm (and its packages) set nothing
    assert first["dir"] == str(cache.resolve()) == first["jax_dir"]
    assert first["writes"] >= 1 and first["hits"] == 0
    entries = list(cache.iterdir())
    assert entries, "no cache entries written"
    second = probe(cache)
    assert second["hits"] >= 1 and second["writes"] == 0
    assert sorted(cache.iterdir()) == sorted(entries)


def test_environment_variable_turns_it_off_or_moves_it(tmp_path, monkeypatch):
    # Off: nothing is created and JAX's settings stay as they are (checked in this process).
    before = (
        jax.config.jax_compilation_cache_dir,
        jax.config.jax_persistent_cache_min_compile_time_secs,
    )
    for value in ("0", "off", "OFF", "false", "no"):
        monkeypatch.setenv(compile_cache.ENV_VAR, value)
        assert compile_cache.enable(tmp_path / "unused") is None
    assert not (tmp_path / "unused").exists()
    assert (
        jax.config.jax_compilation_cache_dir,
        jax.config.jax_persistent_cache_min_compile_time_secs,
    ) == before
    # A path in the variable wins over the caller's (a fresh process, since this enables).
    moved = probe(tmp_path / "from_arg", **{compile_cache.ENV_VAR: str(tmp_path / "from_env")})
    assert moved["dir"] == str((tmp_path / "from_env").resolve())
    assert any((tmp_path / "from_env").iterdir()) and not (tmp_path / "from_arg").exists()


def test_bad_paths_and_options_raise_a_clear_value_error(tmp_path, monkeypatch):
    monkeypatch.delenv(compile_cache.ENV_VAR, raising=False)
    before = jax.config.jax_compilation_cache_dir
    a_file = tmp_path / "file"
    a_file.write_text("x")
    with pytest.raises(ValueError, match="path: .*exists and is not a directory"):
        compile_cache.enable(a_file)
    with pytest.raises(ValueError, match="path: cannot create"):
        compile_cache.enable(a_file / "below_a_file")
    with pytest.raises(ValueError, match="empty path"):
        compile_cache.enable("  ")
    with pytest.raises(ValueError, match="expected a path"):
        compile_cache.enable(3.5)
    with pytest.raises(ValueError, match="min_compile_time_s"):
        compile_cache.enable(tmp_path, min_compile_time_s=-1)
    with pytest.raises(ValueError, match="min_compile_time_s"):
        compile_cache.enable(tmp_path, min_compile_time_s=float("nan"))
    monkeypatch.setenv(compile_cache.ENV_VAR, str(a_file))
    with pytest.raises(ValueError, match=r"\$JAXASM_COMPILE_CACHE: .*not a directory"):
        compile_cache.enable(tmp_path)
    assert jax.config.jax_compilation_cache_dir == before  # nothing was changed


def test_default_dir_follows_xdg(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert compile_cache.default_dir() == tmp_path / "jaxasm" / "jax"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert compile_cache.default_dir() == Path.home() / ".cache" / "jaxasm" / "jax"
