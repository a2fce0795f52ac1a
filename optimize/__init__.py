"""engine-mount-aca: the balancer optimisation of EngineMount.fmu with the paper's Ant Colony
Algorithm, and the tools around the FMU (docs/architecture.md maps the modules)."""
from __future__ import annotations


def __getattr__(name: str):
    # read on first use, not on import: importlib.metadata pulls in the email package, and the
    # command line installs its Ctrl-C handler only once this package is imported
    if name == "__version__":
        from importlib import metadata

        try:
            return metadata.version("engine-mount-aca")  # the one place it is written: pyproject.toml
        except metadata.PackageNotFoundError:  # a source tree that was never installed
            return "0+unknown"
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
