"""Atomic replacement of a checkpoint directory: versioned sub-directories plus a pointer file.

Layout of a checkpoint at ``path``::

    path/
      CURRENT                     one line: the name of the live version, e.g. v-20260101T...-1a2b
      v-20260101T120000123456Z-1a2b3c4d/   the live version (skill.json + arrays/, or a library)
      .tmp-v-.../                 a save in progress, or one that was killed (never read)
      .lock                       held (flock) by a save, so two saves of one path queue up

A save writes a complete new version under a ``.tmp-`` name, renames it to its ``v-`` name and
only then replaces ``CURRENT`` with ``os.replace`` (atomic on POSIX and Windows). A save killed at
any moment therefore leaves ``CURRENT`` naming the previous, complete version; readers follow
``CURRENT`` only, so a left-over ``.tmp-`` or superseded ``v-`` directory is never mistaken for the
checkpoint. After a successful swap the save deletes every other version and temporary.

orbax's own ``force=True`` deletes the old checkpoint before writing the new one, which is why it
is not used for the swap.
"""

from __future__ import annotations

import contextlib
import datetime
import os
import re
import shutil
import uuid
from collections.abc import Callable
from pathlib import Path

try:
    import fcntl
except ImportError:  # Windows: saves of one path must not overlap there.
    fcntl = None

POINTER = "CURRENT"
LOCK = ".lock"
VERSION_PREFIX = "v-"
TMP_PREFIX = ".tmp-"
_POINTER_TMP_PREFIX = ".CURRENT.tmp-"
_VERSION_NAME = re.compile(r"^v-[0-9A-Za-z-]+$")


class NoCheckpoint(Exception):
    """``path`` holds no complete checkpoint (raised with the reason; callers re-raise)."""


def _fsync_dir(path: Path) -> None:
    # A rename is durable only once its directory is synced (matters for power loss, not kills).
    if os.name != "posix":
        return
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_file_synced(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` and fsync it."""
    with open(path, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def _ours(entry: str) -> bool:
    return (
        entry in (POINTER, LOCK)
        or entry.startswith((TMP_PREFIX, _POINTER_TMP_PREFIX))
        or bool(_VERSION_NAME.match(entry))
    )


@contextlib.contextmanager
def _locked(path: Path):
    if fcntl is None:
        yield
        return
    with open(path / LOCK, "a+b") as f:
        # Released by the kernel when the process dies, so a killed save never blocks the next.
        fcntl.flock(f.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)


def _version_name() -> str:
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y%m%dT%H%M%S%fZ")
    return f"{VERSION_PREFIX}{stamp}-{uuid.uuid4().hex[:8]}"


def save_versioned(path, write: Callable[[Path], None]) -> Path:
    """Write a new version of the checkpoint at ``path`` and make it live atomically.

    Args:
        path: checkpoint directory (created if missing). It must be empty or a checkpoint made by
            this module; other contents are refused rather than mixed with.
        write: called with an empty directory; writes the version's files into it.

    Returns:
        The directory of the new live version.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{path} exists and is not a directory")
    path.mkdir(parents=True, exist_ok=True)
    foreign = sorted(e for e in os.listdir(path) if not _ours(e))
    if foreign:
        raise ValueError(
            f"refusing to save into {path}: it holds {foreign[:3]}, which are not part of a "
            "jaxasm checkpoint"
        )
    with _locked(path):
        name = _version_name()
        tmp = path / (TMP_PREFIX + name)
        tmp.mkdir()
        try:
            write(tmp)
            _fsync_dir(tmp)
            os.rename(tmp, path / name)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        _fsync_dir(path)
        pointer_tmp = path / (_POINTER_TMP_PREFIX + uuid.uuid4().hex[:8])
        write_file_synced(pointer_tmp, (name + "\n").encode())
        os.replace(pointer_tmp, path / POINTER)  # the commit point
        _fsync_dir(path)
        for entry in os.listdir(path):
            if entry != name and entry not in (POINTER, LOCK) and _ours(entry):
                target = path / entry
                if target.is_dir():
                    shutil.rmtree(target, ignore_errors=True)
                else:
                    with contextlib.suppress(FileNotFoundError):
                        target.unlink()
    return path / name


def current_version(path) -> Path:
    """The live version directory of the checkpoint at ``path``.

    Raises:
        NoCheckpoint: no directory, no ``CURRENT`` (e.g. the first save was killed), a damaged
            ``CURRENT`` or a missing version directory; the message says which.
    """
    path = Path(path)
    if not path.is_dir():
        raise NoCheckpoint(f"{path}: no such checkpoint directory")
    pointer = path / POINTER
    try:
        text = pointer.read_text(encoding="ascii")
    except FileNotFoundError:
        raise NoCheckpoint(
            f"{pointer}: missing, so {path} holds no complete checkpoint (an interrupted first "
            "save leaves only .tmp- directories)"
        ) from None
    except (OSError, UnicodeDecodeError) as e:
        raise NoCheckpoint(f"{pointer}: unreadable ({e})") from None
    name = text.strip()
    if not _VERSION_NAME.match(name):
        raise NoCheckpoint(f"{pointer}: corrupted (expected a version name, got {text[:40]!r})")
    version = path / name
    if not version.is_dir():
        raise NoCheckpoint(f"{pointer}: names {name}, which does not exist in {path}")
    return version
