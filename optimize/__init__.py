"""engine-mount-aca: the balancer optimisation of EngineMount.fmu with the paper's Ant Colony
Algorithm, and the tools around the FMU (docs/architecture.md maps the modules)."""
from __future__ import annotations

from importlib import metadata

try:
    __version__ = metadata.version("engine-mount-aca")  # the one place it is written: pyproject.toml
except metadata.PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"
