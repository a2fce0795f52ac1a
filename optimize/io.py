"""Files the tool writes and reads: crash-safe writes, strict JSON, content hashes.

Crash-safe: a reader sees the old file or the new one, never a torn one (write beside, fsync,
rename, fsync the directory). Strict JSON: the results files hold no NaN or infinity literals
(``allow_nan=False``), so any JSON reader can read them; :func:`jsonable` turns numpy values and
non-finite floats into JSON values and :func:`from_jsonable` turns them back.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to a temporary file beside ``path``, fsync it, then rename it over ``path``."""
    path = Path(path)
    descriptor, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.chmod(temporary, 0o666 & ~_umask())  # mkstemp makes 0600; a results file is an ordinary file
        with os.fdopen(descriptor, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, path)
    except BaseException:
        if os.path.exists(temporary):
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
