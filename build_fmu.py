"""Build EngineMount.fmu from this checkout: ``python build_fmu.py [--output PATH] [--fmi-version 3] ...``.

The repository's entry point for ``engine-mount build-fmu`` (optimize/fmu/build.py does the
work); it writes ``dist/EngineMount.fmu`` by default, where the README's fmpy examples find it,
and ``dist/EngineMount3.fmu`` with ``--fmi-version 3``.
"""
import sys
from pathlib import Path

if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from optimize.cli import main

    arguments = sys.argv[1:]
    if not any(a in ("--output", "-o") or a.startswith("--output=") for a in arguments):
        version_3 = any(a == "--fmi-version=3" or (a == "--fmi-version" and b == "3")
                        for a, b in zip(arguments, [*arguments[1:], ""]))
        name = "EngineMount3.fmu" if version_3 else "EngineMount.fmu"
        arguments = ["--output", str(Path(__file__).resolve().parent / "dist" / name), *arguments]
    sys.exit(main(["build-fmu", *arguments]))
