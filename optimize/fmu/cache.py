"""The default FMU: built on first use into a per-user cache, one build per project version,
FMU sources and interpreter, so that an upgrade or another Python gets its own build.

``ENGINE_MOUNT_CACHE_DIR`` moves the cache (default: platformdirs' user cache directory, e.g.
``~/.cache/engine-mount-aca`` on Linux). Two processes that build the same key at once both
write the same bytes atomically, so either result is the right one.
"""
from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

from .. import __version__
from .description import MODEL_IDENTIFIER

CACHE_VARIABLE = "ENGINE_MOUNT_CACHE_DIR"


def cache_directory() -> Path:
    configured = os.environ.get(CACHE_VARIABLE)
    if configured:
        return Path(configured)
    import platformdirs

    return Path(platformdirs.user_cache_dir("engine-mount-aca", appauthor=False))


def cache_key() -> str:
    """``<version>-<hash of the sources and of this interpreter>``: the FMU's binary is compiled
    against this interpreter and records it for hosts without Python."""
    from .build import canonical_executable, source_digest

    interpreter = f"{sys.version}|{sys.prefix}|{canonical_executable()}".encode()
    return f"{__version__}-{hashlib.sha256(source_digest().encode() + interpreter).hexdigest()[:16]}"


def cached_fmu_path() -> Path:
    return cache_directory() / cache_key() / f"{MODEL_IDENTIFIER}.fmu"


def cached_fmu(report=None) -> Path:
    """The cached FMU, built now if this key has none; ``report(text)`` is told before a build."""
    path = cached_fmu_path()
    if not path.is_file():
        from .build import build

        if report is not None:
            report(f"building {MODEL_IDENTIFIER}.fmu into the cache {path.parent} (once per version) ...")
        build(path)
    return path
