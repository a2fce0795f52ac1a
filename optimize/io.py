"""Files the tool writes and reads: crash-safe writes, strict JSON, content hashes, the lock of
an output directory, and temporary files that do not outlive their process.

Crash-safe: a reader sees the old file or the new one, never a torn one (write beside, fsync,
rename, fsync the directory). Strict JSON: the results files hold no NaN or infinity literals
(``allow_nan=False``), so any JSON reader can read them; :func:`jsonable` turns numpy values and
non-finite floats into JSON values and :func:`from_jsonable` turns them back.
"""
from __future__ import annotations

import atexit
import errno
import fcntl
import hashlib
import json
import math
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from .interrupts import held


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to a temporary file beside ``path``, fsync it, then rename it over ``path``."""
    path = Path(path)
    temporary = None
    try:
        # Ctrl-C and SIGTERM held until the name is known: an interrupt raised inside mkstemp,
        # after it made the file, would leave the file behind
        with held():
            descriptor, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        os.chmod(temporary, 0o666 & ~_umask())  # mkstemp makes 0600; a results file is an ordinary file
        with os.fdopen(descriptor, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, path)
    except BaseException:
        if temporary is not None and os.path.exists(temporary):
            os.unlink(temporary)
        raise
    try:  # make the rename itself durable
        directory = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(directory)
    except OSError:
        pass
    finally:
        os.close(directory)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def dumps(data: Any, indent: int | None = 1) -> str:
    """Strict JSON text of ``data`` (numpy values converted; a NaN or infinity is an error)."""
    return json.dumps(jsonable(data), indent=indent, allow_nan=False)


def atomic_write_json(path: str | os.PathLike, data: Any, indent: int | None = 1) -> None:
    """``data`` as strict JSON (with a final newline), written crash-safe."""
    atomic_write_text(path, dumps(data, indent) + "\n")


def jsonable(obj: Any, nonfinite: bool = False) -> Any:
    """``obj`` with numpy arrays and scalars as Python lists and numbers, tuples as lists and
    string keys. With ``nonfinite``, NaN becomes None and +-inf the strings "inf"/"-inf" (the
    inverse is :func:`from_jsonable`); otherwise they are left for ``json.dumps`` to refuse."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v, nonfinite) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v, nonfinite) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist(), nonfinite)
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        obj = obj.item()
    if nonfinite and isinstance(obj, float) and not math.isfinite(obj):
        return None if math.isnan(obj) else ("inf" if obj > 0 else "-inf")
    return obj


def from_jsonable(obj: Any) -> Any:
    """Inverse of ``jsonable(..., nonfinite=True)`` for nested lists of numbers."""
    if isinstance(obj, list):
        return [from_jsonable(v) for v in obj]
    if obj is None:
        return math.nan
    if obj == "inf":
        return math.inf
    if obj == "-inf":
        return -math.inf
    return obj


def read_json(path: str | os.PathLike) -> Any:
    with open(path, encoding="utf-8") as handle:
        return json.load(handle)


def file_sha256(path: str | os.PathLike) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


# -- one writer per directory --------------------------------------------------------------------
LOCK_NAME = ".engine-mount.lock"  # in the locked directory; holds the pid of the process that holds it


class DirectoryLocked(OSError):
    """Another process holds the lock of a directory; ``pid`` is its process id (None: unknown)."""

    def __init__(self, directory: Path, pid: int | None):
        super().__init__(errno.EBUSY, f"{str(directory)!r} is in use by process {pid}")
        self.directory, self.pid = directory, pid


class DirectoryLock:
    """An exclusive ``flock`` on ``directory/LOCK_NAME``, taken without waiting.

    The kernel releases it when the process ends, however it ends, so a lock file left by a
    killed process is free and simply taken over. Released locks remove their file, so a
    finished command leaves none; a process that opened the file just before it was removed
    would lock an orphaned inode, so :meth:`acquire` checks that the path still names the inode
    it locked and otherwise tries again.
    """

    def __init__(self, directory: str | os.PathLike):
        self.directory = Path(directory)
        self.path = self.directory / LOCK_NAME
        self._fd: int | None = None

    def acquire(self) -> DirectoryLock:
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _read_pid(fd)
                os.close(fd)
                raise DirectoryLocked(self.directory, holder) from None
            try:
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is None:
            return
        try:
            if os.stat(self.path).st_ino == os.fstat(self._fd).st_ino:
                os.unlink(self.path)  # while still locked: nobody can be between open and flock on it
        except OSError:
            pass
        os.close(self._fd)
        self._fd = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def __enter__(self) -> DirectoryLock:
        return self if self.held else self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def _read_pid(fd: int) -> int | None:
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


def remove_stale_temporaries(directory: str | os.PathLike) -> list[Path]:
    """Remove the temporary files :func:`atomic_write_bytes` leaves when its process is killed
    (``.NAME.XXXXXXXX.tmp``) from ``directory``; call it only while holding its lock, when no
    writer can be in the middle of one. Returns what was removed."""
    removed = []
    for path in Path(directory).glob(".*.tmp"):
        if path.is_file():
            try:
                path.unlink()
                removed.append(path)
            except OSError:
                pass
    return removed


# -- FMU extractions in $TMPDIR ------------------------------------------------------------------
EXTRACTION_PREFIX = "engine_mount_fmu_"
_OWNER = ".owner"                  # locked for the life of the extraction by the process that made it
_YOUNG_S = 5.0                     # an extraction this new is never swept
_EXTRACTIONS: dict[str, int] = {}  # this process's extractions -> the descriptor holding their lock


def extraction_directory() -> str:
    """A new directory in $TMPDIR for one extracted FMU, removed by :func:`remove_extraction`, or
    at the latest when this process exits (atexit). One left behind by a killed process is
    removed by the next call (in any process): its owner's lock is gone with the owner. The lock,
    not a process id, tells a live one, so that processes of another PID namespace sharing
    $TMPDIR are safe."""
    remove_stale_extractions()
    directory = tempfile.mkdtemp(prefix=EXTRACTION_PREFIX)
    try:
        fd = os.open(os.path.join(directory, _OWNER), os.O_RDWR | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o600)
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BaseException:
        shutil.rmtree(directory, ignore_errors=True)
        raise
    _EXTRACTIONS[directory] = fd
    return directory


def remove_extraction(directory: str | os.PathLike) -> None:
    directory = os.fspath(directory)
    shutil.rmtree(directory, ignore_errors=True)
    fd = _EXTRACTIONS.pop(directory, None)
    if fd is not None:
        os.close(fd)


def remove_stale_extractions() -> list[Path]:
    """Remove the extractions in $TMPDIR whose owner process is gone. Returns what was removed."""
    removed = []
    for directory in Path(tempfile.gettempdir()).glob(f"{EXTRACTION_PREFIX}*"):
        owner = directory / _OWNER
        if os.fspath(directory) in _EXTRACTIONS or not directory.is_dir() or directory.is_symlink():
            continue
        try:
            # the owner file is created and locked in one breath: a young one may be between the two
            if directory.lstat().st_uid != os.getuid() or time.time() - owner.stat().st_mtime < _YOUNG_S:
                continue
            fd = os.open(owner, os.O_RDONLY | os.O_CLOEXEC)
        except OSError:
            continue  # no owner file: not made by extraction_directory (or being made right now)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            continue  # its owner is alive
        finally:
            os.close(fd)
        shutil.rmtree(directory, ignore_errors=True)
        removed.append(directory)
    return removed


@atexit.register
def _remove_extractions_at_exit() -> None:
    for directory in list(_EXTRACTIONS):
        remove_extraction(directory)
