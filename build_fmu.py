"""Build EngineMount.fmu from this checkout: ``python build_fmu.py [--output PATH] ...``.

The repository's entry point for ``engine-mount build-fmu`` (optimize/fmu/build.py does the
work); it writes ``dist/EngineMount.fmu`` by default, where the README's fmpy examples find it.
"""
import sys
from pathlib import Path

if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from optimize.cli import main

    arguments = sys.argv[1:]
    if not any(a in ("--output", "-o") or a.startswith("--output=") for a in arguments):
        arguments = ["--output", str(Path(__file__).resolve().parent / "dist" / "EngineMount.fmu"), *arguments]
    sys.exit(main(["build-fmu", *arguments]))
