"""Atomic replacement of a checkpoint directory: versioned sub-directories plus a pointer file.

Layout of a checkpoint at ``path``::

    path/
      CURRENT                     one line: the name of the live version, e.g. v-20260101T...-1a2b
      v-20260101T120000123456Z-1a2b3c4d/   the live version (skill.json + arrays/, or a library)
        .jaxasm-version           marker: the version's own name, written first by the save
      .tmp-v-.../                 a save in progress, or one that was killed (never read)
      .lock                       held (flock) by a save, so two saves of one path queue up

A save writes a complete new version under a ``.tmp-`` name, renames it to its ``v-`` name and
only then replaces ``CURRENT`` with ``os.replace`` (atomic on POSIX and Windows). A save killed at
any moment therefore leaves ``CURRENT`` naming the previous, complete version; readers follow
``CURRENT`` only, so a left-over ``.tmp-`` or superseded ``v-`` directory is never mistaken for the
checkpoint. After a successful swap the save deletes every other version and temporary.

orbax's own ``force=True`` deletes the old checkpoint before writing the new one, which is why it
is not used for the swap.

Only what this module wrote is ever deleted or replaced. An entry is ours when its name has the
exact form this module generates (``v-<UTC time>-<8 hex digits>``, the same behind ``.tmp-``, or
``.CURRENT.tmp-<8 hex digits>``) *and* its content says so: a version or temporary directory
holds the marker naming it (a temporary killed before or while its marker was written is empty
or holds only that marker, with a prefix of its name), a
pointer holds nothing but a version name, the lock file is empty. Versions written before the
marker existed are recognised by their ``skill.json`` / ``library.json``. A save into a
directory holding anything else (a user's ``v-1/``, ``v-final/``, ``.tmp-notes``, a ``CURRENT``
of their own) is refused with a ``ValueError`` naming the entries, before anything is written.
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
MARKER = ".jaxasm-version"
VERSION_PREFIX = "v-"
TMP_PREFIX = ".tmp-"
_POINTER_TMP_PREFIX = ".CURRENT.tmp-"
# Exactly the names _version_name generates; a looser pattern took a user's v-1/ for ours.
_VERSION_NAME = re.compile(r"^v-[0-9]{8}T[0-9]{12}Z-[0-9a-f]{8}$")
_POINTER_TMP_NAME = re.compile(r"^\.CURRENT\.tmp-[0-9a-f]{8}$")
# What a version written before MARKER existed holds (jaxasm.skills' two formats).
_LEGACY_FILES = ("skill.json", "library.json")
_LEGACY_FORMATS = ('"format": "jaxasm.skill"', '"format": "jaxasm.library"')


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


def _read_small(path: Path, limit: int = 4096) -> bytes | None:
    """The first ``limit`` bytes of a regular file, or None (missing, a directory, unreadable)."""
    try:
        if not path.is_file() or path.is_symlink():
            return None
        with open(path, "rb") as f:
            return f.read(limit)
    except OSError:
        return None


def _is_our_version(directory: Path, name: str) -> bool:
    """A directory named ``name`` (a version name) that this module wrote."""
    if directory.is_symlink() or not directory.is_dir():
        return False
    marker = _read_small(directory / MARKER)
    if marker is not None:
        return marker.decode("ascii", "replace").strip() == name
    for legacy, fmt in zip(_LEGACY_FILES, _LEGACY_FORMATS):
        text = _read_small(directory / legacy)
        if text is not None and fmt in text.decode("utf-8", "replace"):
            return True
    return False


def _ours(path: Path, entry: str) -> bool:
    """Whether ``path / entry`` was written by this module (see the module docstring)."""
    target = path / entry
    if entry == LOCK:
        return _read_small(target) == b""
    if entry == POINTER or _POINTER_TMP_NAME.match(entry):
        text = _read_small(target)
        if text is None:
            return False
        name = text.decode("ascii", "replace").strip()
        # A pointer temporary killed mid-write may be empty.
        return bool(_VERSION_NAME.match(name)) or (entry != POINTER and not name)
    if _VERSION_NAME.match(entry):
        return _is_our_version(target, entry)
    if entry.startswith(TMP_PREFIX) and _VERSION_NAME.match(entry[len(TMP_PREFIX) :]):
        name = entry[len(TMP_PREFIX) :]
        if _is_our_version(target, name):
            return True
        # Killed between mkdir and a complete marker: empty, or holding only the marker with a
        # prefix of what this save was writing into it (possibly nothing).
        try:
            if not target.is_dir() or target.is_symlink():
                return False
            entries = os.listdir(target)
        except OSError:
            return False
        if entries == [MARKER]:
            text = _read_small(target / MARKER)
            return text is not None and (name + "\n").encode().startswith(text)
        return not entries
    return False


def _remove(target: Path) -> None:
    if target.is_dir() and not target.is_symlink():
        shutil.rmtree(target, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            target.unlink()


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
        write: called with a directory holding only the version marker; writes the version's
            files into it.

    Returns:
        The directory of the new live version.

    Raises:
        ValueError: ``path`` is not a directory, or holds entries this module did not write.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{path} exists and is not a directory")
    path.mkdir(parents=True, exist_ok=True)
    _refuse_foreign(path)
    with _locked(path):
        _refuse_foreign(path)  # again: another process may have added entries meanwhile
        name = _version_name()
        tmp = path / (TMP_PREFIX + name)
        tmp.mkdir()
        try:
            write_file_synced(tmp / MARKER, (name + "\n").encode())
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
            if entry != name and entry not in (POINTER, LOCK) and _ours(path, entry):
                _remove(path / entry)
    return path / name


def _refuse_foreign(path: Path) -> None:
    foreign = sorted(e for e in os.listdir(path) if not _ours(path, e))
    if foreign:
        raise ValueError(
            f"refusing to save into {path}: it holds {foreign[:5]}"
            f"{' and more' if len(foreign) > 5 else ''}, which this library did not write (a "
            "jaxasm checkpoint directory holds only CURRENT, .lock and its own versions); "
            "save into an empty or new directory, or move them away"
        )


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
