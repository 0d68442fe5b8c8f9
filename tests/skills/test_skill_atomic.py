"""Atomic saves: a save killed at any moment leaves the previous checkpoint intact."""

import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from jaxasm.dmp import DMPConfig, DMPParams
from jaxasm.skills import CheckpointError, Skill, load_skill, save_skill
from jaxasm.skills._atomic import save_versioned

N_DIMS, N_BASIS = 32, 8192  # 1 MiB of weights: a save takes long enough to be hit mid-write
N_KILLS = 3

# The child saves skill i with arrays drawn from seed i, so the parent can tell from the loaded
# metadata which version it got and what its arrays must be.
CHILD = textwrap.dedent(
    f"""
    import sys
    import numpy as np
    from jaxasm.dmp import DMPConfig, DMPParams
    from jaxasm.skills import Skill, save_skill

    def params(i):
        rng = np.random.default_rng(i)
        n = {N_DIMS}
        w = rng.standard_normal((n, {N_BASIS}), dtype=np.float32)
        return DMPParams(w, rng.random(n, np.float32), rng.random(n, np.float32), np.float32(1 + i))

    config = DMPConfig({N_DIMS}, n_basis={N_BASIS})
    i = int(sys.argv[2])
    while True:
        save_skill(sys.argv[1], Skill("big", config, params(i), metadata={{"i": i}}))
        print(i, flush=True)
        i += 1
    """
)


def _params(i):
    rng = np.random.default_rng(i)
    w = rng.standard_normal((N_DIMS, N_BASIS), dtype=np.float32)
    return DMPParams(
        w, rng.random(N_DIMS, np.float32), rng.random(N_DIMS, np.float32), np.float32(1 + i)
    )


def _start_child(path, first):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    return subprocess.Popen(
        [sys.executable, "-c", CHILD, str(path), str(first)],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        env=env,
        text=True,
    )


def _check_loads_exactly(path) -> int:
    skill = load_skill(path)
    i = skill.metadata["i"]
    for got, want in zip(jax.tree.leaves(skill.params), jax.tree.leaves(_params(i))):
        got = np.asarray(got)
        assert got.dtype == want.dtype and np.array_equal(got, want)
    return i


def _debris(path) -> list[str]:
    """Entries a complete, cleaned-up checkpoint would not have."""
    live = (path / "CURRENT").read_text().strip()
    return sorted(e for e in os.listdir(path) if e not in ("CURRENT", ".lock", live))


def _wait_for_temporary(path, child, timeout=60.0):
    deadline = time.monotonic() + timeout
    while not (path.is_dir() and any(e.startswith(".tmp-") for e in os.listdir(path))):
        assert time.monotonic() < deadline and child.poll() is None, "no save in progress"
        time.sleep(0.002)


def test_sigkill_during_save_leaves_previous_checkpoint_loadable(tmp_path):
    path = tmp_path / "big"
    rng = np.random.default_rng(0)
    saved_up_to, interrupted = -1, 0
    for round_ in range(N_KILLS):
        child = _start_child(path, first=100 * round_)
        try:
            # The child's first completed save is the "previous checkpoint" the kill must spare.
            line = child.stdout.readline()
            assert line.strip() == str(100 * round_), "child failed before its first save"
            time.sleep(rng.uniform(0.0, 0.6))
            if round_ % 2:
                # Make sure this kill lands mid-write (the random one may fall between saves).
                _wait_for_temporary(path, child)
            child.send_signal(signal.SIGKILL)
            child.wait(timeout=30)
        finally:
            if child.poll() is None:
                child.kill()
                child.wait()
        completed = [int(x) for x in child.stdout.read().split()] + [int(line)]
        child.stdout.close()
        i = _check_loads_exactly(path)
        # The live version is the last save that finished, or the one being committed when the
        # kill came (its pointer was swapped just before it could print).
        assert i in (max(completed), max(completed) + 1)
        assert i > saved_up_to
        saved_up_to = i
        interrupted += bool(_debris(path))
    # Kills interrupted saves (left a temporary or an old version), and none of that was read.
    assert interrupted >= 1
    # The next successful save clears every temporary and old version.
    save_skill(
        path, Skill("big", DMPConfig(N_DIMS, n_basis=N_BASIS), _params(7), metadata={"i": 7})
    )
    assert _debris(path) == [] and _check_loads_exactly(path) == 7


def test_sigkill_during_first_save_leaves_no_checkpoint(tmp_path):
    path = tmp_path / "first"
    child = _start_child(path, first=0)
    try:
        # Kill as soon as the first version is being written: only a temporary exists.
        _wait_for_temporary(path, child)
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=30)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    child.stdout.close()
    if (path / "CURRENT").exists():
        pytest.skip("the first save finished before the kill landed")
    with pytest.raises(CheckpointError, match="holds no complete checkpoint"):
        load_skill(path)
    # A save into the debris works and removes it.
    save_skill(
        path, Skill("big", DMPConfig(N_DIMS, n_basis=N_BASIS), _params(3), metadata={"i": 3})
    )
    assert _debris(path) == [] and _check_loads_exactly(path) == 3


def test_failed_write_keeps_previous_version_and_cleans_up(tmp_path):
    path = tmp_path / "s"
    config = DMPConfig(2, n_basis=3)
    z = np.zeros(2, np.float32)
    save_skill(
        path, Skill("s", config, DMPParams(np.ones((2, 3), np.float32), z, z, np.float32(1)))
    )
    before = sorted(os.listdir(path))

    def write(directory: Path):
        (directory / "partial").write_text("half a checkpoint")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        save_versioned(path, write)
    assert sorted(os.listdir(path)) == before
    assert float(load_skill(path).params.weights[0, 0]) == 1.0


# --- only what the library wrote is ever deleted (issue 18, defect 2) -----------------------


def _small_skill(value=1.0):
    z = np.zeros(2, np.float32)
    weights = np.full((2, 3), value, np.float32)
    return Skill("s", DMPConfig(2, n_basis=3), DMPParams(weights, z, z, np.float32(1)))


def _user_entries(path):
    """A user's own files that look like checkpoint entries (all were deleted before)."""
    (path / "v-1").mkdir()
    (path / "v-1" / "notes.txt").write_text("mine")
    (path / "v-final").mkdir()
    (path / ".tmp-notes").write_text("mine too")
    (path / "v-20260101T120000123456Z-1a2b3c4d").mkdir()  # our name form, but no marker


@pytest.mark.parametrize("existing", [False, True], ids=["new-dir", "over-checkpoint"])
def test_save_refuses_a_directory_holding_the_users_files(tmp_path, existing):
    path = tmp_path / "s"
    path.mkdir()
    if existing:
        save_skill(path, _small_skill(1.0))
    _user_entries(path)
    before = {p.relative_to(path): p.stat().st_mtime_ns for p in path.rglob("*")}
    with pytest.raises(ValueError, match="refusing to save into .*v-1.*which this library did"):
        save_skill(path, _small_skill(2.0))
    after = {p.relative_to(path): p.stat().st_mtime_ns for p in path.rglob("*")}
    assert after == before  # nothing deleted, written or touched
    if existing:
        assert float(load_skill(path).params.weights[0, 0]) == 1.0


def test_a_current_file_that_is_not_ours_is_refused(tmp_path):
    path = tmp_path / "s"
    path.mkdir()
    (path / "CURRENT").write_text("my current task list\n")
    with pytest.raises(ValueError, match="CURRENT"):
        save_skill(path, _small_skill())
    assert (path / "CURRENT").read_text() == "my current task list\n"


def test_our_debris_and_legacy_versions_are_still_cleaned(tmp_path):
    path = tmp_path / "s"
    live = save_skill(path, _small_skill(1.0))
    # A version written before the marker existed (its skill.json names our format).
    legacy = path / "v-20250101T000000000000Z-00000000"
    shutil.copytree(live, legacy)
    (legacy / ".jaxasm-version").unlink()
    # A save killed right after mkdir (empty) and one killed mid-write (marker, partial files).
    (path / ".tmp-v-20250101T000000000001Z-00000001").mkdir()
    killed = path / ".tmp-v-20250101T000000000002Z-00000002"
    killed.mkdir()
    (killed / ".jaxasm-version").write_text(killed.name[len(".tmp-") :] + "\n")
    (killed / "skill.json").write_text("{")
    (path / ".CURRENT.tmp-0000abcd").write_text("")
    # Killed while writing the marker itself: the file empty, or a prefix of the name (a kill
    # right after the temporary appeared left this; the next save refused it as foreign).
    for i, written in ((3, ""), (4, "v-2025")):
        marker_only = path / f".tmp-v-20250101T00000000000{i}Z-0000000{i}"
        marker_only.mkdir()
        (marker_only / ".jaxasm-version").write_text(written)
    new = save_skill(path, _small_skill(2.0))
    assert sorted(os.listdir(path)) == sorted(["CURRENT", ".lock", new.name])
    assert float(load_skill(path).params.weights[0, 0]) == 2.0


def test_a_temporary_whose_marker_names_another_version_is_refused(tmp_path):
    """Only a marker that is a prefix of the temporary's own name (a kill mid-write) is ours."""
    path = tmp_path / "s"
    save_skill(path, _small_skill(1.0))
    odd = path / ".tmp-v-20250101T000000000005Z-00000005"
    odd.mkdir()
    (odd / ".jaxasm-version").write_text("my notes")
    with pytest.raises(ValueError, match="did not write"):
        save_skill(path, _small_skill(2.0))
    assert (odd / ".jaxasm-version").read_text() == "my notes"
