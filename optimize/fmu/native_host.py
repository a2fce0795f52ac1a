"""Run EngineMount.fmu in a host process without Python: the small C master of optimize/fmu/c_host/host.c.

With the FMU's own Linux binary (fmu_src/native/, built by optimize.fmu.build where a C compiler is
found) a host without Python needs nothing: the binary starts the interpreter recorded in
``resources/python-environment.txt`` (:func:`recorded_python`), and :func:`run` uses a bare
environment (PATH only). With pythonfmu's stock binary (the fallback) the host must preload the
shared libpython and point the embedded interpreter at its standard library (PYTHONHOME) and at a
site-packages with numpy and scipy (PYTHONPATH): :func:`python_embedding` works these out for the
running interpreter. :func:`compile` builds the C host with the FMI headers that fmpy ships, as an
FMI 2.0 master or (``fmi_version=3``) an FMI 3.0 one; :func:`extract` reads either version's model
description; :func:`run` runs the host and parses its CSV. Used by ``engine-mount doctor``, optimize.fmu.build and
the tests.
"""
from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
import sysconfig
import xml.etree.ElementTree as ET
import zipfile
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .description import MODEL_IDENTIFIER

HOST_SOURCE = Path(__file__).resolve().parent / "c_host" / "host.c"
# only the FMU's own binary has the bridge; FMI 3.0 names the platform directory <arch>-<os>
OWN_BINARY_MARKS = {"2.0": f"binaries/linux64/{MODEL_IDENTIFIER}_bridge.so",
                    "3.0": f"binaries/x86_64-linux/{MODEL_IDENTIFIER}_bridge.so"}
# FMI 3.0's variable elements under the FMI 2.0 type names the host's arguments use
FMI3_KINDS = {"Float64": "Real", "Int32": "Integer", "Boolean": "Boolean", "String": "String"}
PYTHON_ENVIRONMENT = "resources/python-environment.txt"
BARE_PATH = "/usr/local/bin:/usr/bin:/bin"

# Exit codes of host.c
EXIT_CODES = {0: "success", 1: "the embedded Python interpreter ended the process (Fatal Python error)",
              2: "usage error", 3: "the FMU's library could not be loaded",
              4: "fmi2Instantiate returned NULL", 5: "an FMI call returned fmi2Error or fmi2Fatal",
              6: "fmi2DoStep returned fmi2Discard"}


class NativeHostError(RuntimeError):
    """The C host could not be built or did not run."""


# --- the environment a non-Python host needs ---------------------------------------------------
@dataclass
class PythonEmbedding:
    """What a process without Python needs to run this interpreter's copy of CPython embedded."""

    version: str
    shared: bool                 # built with --enable-shared (a libpython exists)
    libpython: Path | None       # the shared library to preload (None: there is none)
    home: Path                   # PYTHONHOME: sys.base_prefix (standard library, lib-dynload)
    path: list[Path]             # PYTHONPATH: where numpy and scipy are imported from
    problems: list[str] = field(default_factory=list)

    def environment(self) -> dict[str, str]:
        """The variables to add to a host's environment (Linux: LD_PRELOAD, PYTHONHOME, PYTHONPATH)."""
        env = {"PYTHONHOME": str(self.home), "PYTHONPATH": os.pathsep.join(str(p) for p in self.path)}
        if self.libpython is not None:
            env = {"LD_PRELOAD": str(self.libpython), **env}
        return env

    def export_lines(self) -> list[str]:
        """Copy-pasteable shell lines (POSIX ``export``; ``set`` for cmd.exe on Windows)."""
        env = self.environment()
        if os.name == "nt":
            lines = []
            if self.libpython is not None:  # Windows finds python3XX.dll on PATH; nothing to preload
                lines.append(f"set PATH={self.libpython.parent};%PATH%")
            return lines + [f"set {k}={v}" for k, v in env.items() if k != "LD_PRELOAD"]
        return [f"export {name}={_shell_quote(value)}" for name, value in env.items()]


def _shell_quote(value: str) -> str:
    if value and all(c.isalnum() or c in "/._-+:=,@%" for c in value):
        return value
    return "'" + value.replace("'", "'\"'\"'") + "'"


def _libpython() -> tuple[bool, Path | None, list[str]]:
    problems = []
    if os.name == "nt":
        dll = Path(sys.base_prefix) / f"python{sys.version_info.major}{sys.version_info.minor}.dll"
        if dll.is_file():
            return True, dll, problems
        problems.append(f"{dll} does not exist")
        return False, None, problems
    shared = bool(sysconfig.get_config_var("Py_ENABLE_SHARED"))
    libdir = sysconfig.get_config_var("LIBDIR") or ""
    names = [sysconfig.get_config_var("LDLIBRARY") or "", sysconfig.get_config_var("INSTSONAME") or ""]
    if not shared:
        problems.append(
            f"this Python ({sys.base_prefix}) is a static build (Py_ENABLE_SHARED = 0): there is no "
            "libpython to preload, so a host without Python cannot run the FMU with it. Use a Python "
            "built with --enable-shared (pyenv: PYTHON_CONFIGURE_OPTS=--enable-shared pyenv install "
            f"{sys.version_info.major}.{sys.version_info.minor}; distribution packages and conda "
            "ship libpython)")
        return False, None, problems
    for name in names:
        if name.endswith((".so", ".dylib")) or ".so." in name:
            candidate = Path(libdir) / name
            if candidate.exists():
                return True, candidate, problems
    problems.append(f"Py_ENABLE_SHARED = 1 but none of {[n for n in names if n]} exists in {libdir!r}")
    return True, None, problems


def python_embedding() -> PythonEmbedding:
    """The libpython, PYTHONHOME and PYTHONPATH of the running interpreter (and what is wrong).
    The path is this interpreter's site-packages, then wherever numpy and scipy come from."""
    import site

    shared, libpython, problems = _libpython()
    path: list[Path] = [Path(p).resolve() for p in site.getsitepackages() if Path(p).is_dir()]
    for module in ("numpy", "scipy"):
        try:
            imported = __import__(module)
        except ImportError:
            problems.append(f"{module} is not installed in this Python ({sys.executable}); the FMU needs it "
                            "(pythonfmu deploy -f EngineMount.fmu installs its requirements)")
            continue
        directory = Path(imported.__file__).resolve().parent.parent
        if directory not in path:
            path.append(directory)
    return PythonEmbedding(f"{sys.version_info.major}.{sys.version_info.minor}.{sys.version_info.micro}",
                           shared, libpython, Path(sys.base_prefix), path, problems)


def base_interpreter() -> Path:
    """The interpreter executable of sys.base_prefix (outside any virtual environment)."""
    base = getattr(sys, "_base_executable", None) or sys.executable
    return Path(base)


def check_imports(embedding: PythonEmbedding, modules: Sequence[str] = ("numpy", "scipy.linalg"),
                  timeout: float = 120) -> dict[str, str]:
    """Import ``modules`` in the base interpreter with exactly PYTHONHOME/PYTHONPATH of ``embedding``
    in a clean environment; return module -> file it was imported from. Raises NativeHostError."""
    env = clean_environment({k: v for k, v in embedding.environment().items() if k != "LD_PRELOAD"})
    code = ("import importlib, json, sys\n"
            f"modules = {list(modules)!r}\n"
            "print(json.dumps({m: importlib.import_module(m).__file__ for m in modules}))\n")
    result = subprocess.run([str(base_interpreter()), "-s", "-c", code], env=env, capture_output=True,
                            text=True, timeout=timeout)
    if result.returncode != 0:
        raise NativeHostError(result.stderr.strip().splitlines()[-1] if result.stderr.strip()
                              else f"exit status {result.returncode}")
    import json

    return json.loads(result.stdout.strip().splitlines()[-1])


@dataclass
class RecordedPython:
    """resources/python-environment.txt of an FMU with its own binary: the Python it starts in a
    host without Python (unless ENGINE_MOUNT_PYTHON_LIBRARY / _HOME / _PATH say otherwise)."""

    version: str
    library: Path | None
    home: Path
    executable: Path | None
    path: list[Path]

    def embedding(self) -> PythonEmbedding:
        return PythonEmbedding(self.version, self.library is not None, self.library, self.home, list(self.path))

    def lines(self) -> list[str]:
        return ([f"Python {self.version}", f"libpython: {self.library or '(none: a static build)'}",
                 f"home:      {self.home}"] + [f"packages:  {p}" for p in self.path])


def has_own_binary(fmu: str | Path) -> bool:
    """True if the FMU carries its own Linux binary (fmu_src/native/), False for pythonfmu's stock one."""
    with zipfile.ZipFile(fmu) as archive:
        return bool(set(OWN_BINARY_MARKS.values()) & set(archive.namelist()))


def recorded_python(fmu: str | Path) -> RecordedPython | None:
    """The Python recorded in an FMU file or extracted directory (None: not an FMU with its own binary)."""
    fmu = Path(fmu)
    try:
        if fmu.is_dir():
            text = (fmu / PYTHON_ENVIRONMENT).read_text(encoding="utf-8")
        else:
            with zipfile.ZipFile(fmu) as archive:
                text = archive.read(PYTHON_ENVIRONMENT).decode("utf-8")
    except (KeyError, FileNotFoundError):
        return None
    values: dict[str, list[str]] = {}
    for line in text.splitlines():
        key, separator, value = line.partition("=")
        if separator and not line.startswith("#"):
            values.setdefault(key, []).append(value)
    first = {key: items[0] for key, items in values.items()}
    return RecordedPython(first.get("version", ""), Path(first["library"]) if first.get("library") else None,
                          Path(first.get("home", "")), Path(first["executable"]) if first.get("executable") else None,
                          [Path(p) for p in values.get("path", [])])


def bare_environment(extra: Mapping[str, str] = ()) -> dict[str, str]:
    """PATH and nothing else (plus ``extra``): what the FMU's own binary needs, i.e. nothing."""
    return {"PATH": BARE_PATH, **dict(extra)}


def clean_environment(extra: Mapping[str, str] = ()) -> dict[str, str]:
    """A minimal environment (PATH, locale, HOME, TMPDIR) plus ``extra``: what a tool started from a
    fresh login shell sees, without this process's Python variables."""
    env = {"PATH": BARE_PATH, "LANG": "C.UTF-8"}
    for name in ("HOME", "TMPDIR", "SYSTEMROOT"):
        if name in os.environ:
            env[name] = os.environ[name]
    env.update(extra)
    return env


# --- building the host ---------------------------------------------------------------------------
def fmi_headers() -> Path:
    """The directory with fmi2Functions.h (shipped by fmpy)."""
    import fmpy

    directory = Path(fmpy.__file__).resolve().parent / "c-code"
    if not (directory / "fmi2Functions.h").is_file():
        raise NativeHostError(f"fmpy ships no FMI headers in {directory}")
    return directory


def find_compiler() -> str | None:
    """The C compiler: $CC when it is set (then the only candidate, as for make), else the first of
    gcc, cc and clang on PATH; None if there is none."""
    configured = os.environ.get("CC")
    for name in [configured] if configured else ["gcc", "cc", "clang"]:
        found = shutil.which(name)
        if found:
            return found
    return None


def compile(host_source: str | Path = HOST_SOURCE, output: str | Path = "host", compiler: str | None = None,
            timeout: float = 120, fmi_version: int = 2) -> Path:
    """Compile the C host, an FMI 2.0 master or (``fmi_version=3``) an FMI 3.0 one; return the
    executable. Raises NativeHostError with the compiler's words."""
    if fmi_version not in (2, 3):
        raise ValueError(f"fmi_version = {fmi_version!r}: must be 2 or 3")
    if not sys.platform.startswith("linux"):
        raise NativeHostError("the C host loads binaries/linux64/*.so and is built on Linux only")
    compiler = compiler or find_compiler()
    if compiler is None:
        raise NativeHostError("no C compiler (gcc, cc or clang) on PATH")
    host_source, output = Path(host_source), Path(output)
    if not host_source.is_file():
        raise NativeHostError(f"{host_source} does not exist")
    output.parent.mkdir(parents=True, exist_ok=True)
    command = [compiler, "-std=c99", "-O2", "-Wall", f"-DHOST_FMI_VERSION={fmi_version}", "-I", str(fmi_headers()),
               str(host_source), "-o", str(output), "-ldl"]
    result = subprocess.run(command, capture_output=True, text=True, timeout=timeout)
    if result.returncode != 0:
        raise NativeHostError(f"{' '.join(command)} failed:\n{result.stderr}")
    return output


# --- the FMU --------------------------------------------------------------------------------------
@dataclass
class ExtractedFMU:
    directory: Path
    guid: str  # FMI 3.0: the instantiation token
    variables: dict[str, tuple[int, str, str]]  # name -> (value reference, FMI 2.0 type name, causality)
    fmi_version: str = "2.0"

    @property
    def own_binary(self) -> bool:
        return (self.directory / OWN_BINARY_MARKS[self.fmi_version]).is_file()

    def outputs(self) -> dict[str, int]:
        return {n: vr for n, (vr, _, causality) in self.variables.items() if causality == "output"}

    def assignments(self, values: Mapping[str, Any]) -> list[str]:
        """host.c arguments ``r:VR=X`` / ``b:VR=true`` / ``s:VR=text`` for name -> value."""
        arguments = []
        for name, value in values.items():
            if name not in self.variables:
                raise KeyError(f"{name!r} is no variable of the FMU")
            vr, kind, _ = self.variables[name]
            if kind == "Real":
                arguments.append(f"r:{vr}={float(value)!r}")
            elif kind == "Boolean":
                arguments.append(f"b:{vr}={'true' if value else 'false'}")
            elif kind == "Integer":
                arguments.append(f"i:{vr}={int(value)}")
            else:
                arguments.append(f"s:{vr}={value}")
        return arguments


def extract(fmu: str | Path, directory: str | Path) -> ExtractedFMU:
    """Unzip ``fmu`` into ``directory`` and read its GUID (FMI 3.0: instantiation token) and the
    value references of its scalar variables (the C host sets and reads scalars; an FMI 3.0 array
    is left out)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(fmu) as archive:
        archive.extractall(directory)
    root = ET.parse(directory / "modelDescription.xml").getroot()
    version = root.get("fmiVersion")
    variables = {}
    for variable in root.find("ModelVariables"):
        if version == "3.0":
            if variable.find("Dimension") is not None or variable.get("causality") == "independent":
                continue
            kind = FMI3_KINDS.get(variable.tag, variable.tag)
        else:
            kind = next(child.tag for child in variable if child.tag in ("Real", "Integer", "Boolean", "String",
                                                                         "Enumeration"))
        variables[variable.get("name")] = (int(variable.get("valueReference")), kind,
                                           variable.get("causality", "local"))
    guid = root.get("instantiationToken") if version == "3.0" else root.get("guid")
    return ExtractedFMU(directory, guid, variables, "3.0" if version == "3.0" else "2.0")


# --- running it -----------------------------------------------------------------------------------
@dataclass
class HostResult:
    command: list[str]
    returncode: int
    stdout: str
    stderr: str
    runs: list[list[dict[str, float]]]  # per run: rows of {"time": t, name: value}

    @property
    def rows(self) -> list[dict[str, float]]:
        return self.runs[0] if self.runs else []

    def explain(self) -> str:
        meaning = EXIT_CODES.get(self.returncode)
        if meaning is None and self.returncode < 0:
            meaning = f"killed by signal {-self.returncode}"
        return f"exit status {self.returncode} ({meaning or 'unknown'})"


def parse_csv(text: str) -> list[list[dict[str, float]]]:
    runs, header = [], None
    for line in text.splitlines():
        if not line.strip():
            continue
        if line.startswith("time"):
            header = line.split(",")
            runs.append([])
            continue
        if header is None:
            continue
        runs[-1].append(dict(zip(header, (float(x) for x in line.split(",")))))
    return runs


def host_command(host: str | Path, fmu: ExtractedFMU, *, step: float, steps: int,
                 outputs: Iterable[str] | None = None, values: Mapping[str, Any] | None = None, logging: bool = False,
                 start: float = 0.0, runs: int = 1, reuse: bool = False, continue_after_error: bool = False,
                 at: Iterable[tuple[int, int, str, Any]] = (), extra_arguments: Sequence[str] = ()) -> list[str]:
    """The host.c command line: ``values`` set before initialisation in every run; ``at``: (run
    (0: every run), step (0: before initialisation, k: before the k-th step), name, value)."""
    names = list(fmu.outputs() if outputs is None else outputs)
    command = [str(host), str(fmu.directory), fmu.guid, "--step", repr(float(step)), "--steps", str(int(steps)),
               "--start", repr(float(start)), "--runs", str(int(runs))]
    for name in names:
        vr, kind, _ = fmu.variables[name]
        prefix = {"Integer": "i:", "Boolean": "b:"}.get(kind, "")
        command += ["--output", f"{prefix}{vr}:{name}"]
    if logging:
        command.append("--logging")
    if reuse:
        command.append("--reuse")
    if continue_after_error:
        command.append("--continue-after-error")
    for run_number, step_number, name, value in at:
        command += ["--at", f"{run_number}:{step_number}:{fmu.assignments({name: value})[0]}"]
    command += list(extra_arguments)
    return command + fmu.assignments(values or {})


def default_environment(fmu: ExtractedFMU) -> dict[str, str]:
    """PATH only for the FMU's own binary; for pythonfmu's stock binary a clean environment with
    :func:`python_embedding`'s variables."""
    return bare_environment() if fmu.own_binary else clean_environment(python_embedding().environment())


def run(host: str | Path, fmu: ExtractedFMU, *, env: Mapping[str, str] | None = None, timeout: float = 300,
        **options) -> HostResult:
    """Run the C host on an extracted FMU (options: those of :func:`host_command`) in environment
    ``env`` (default :func:`default_environment`) and parse its CSV."""
    command = host_command(host, fmu, **options)
    result = subprocess.run(command, env=dict(default_environment(fmu) if env is None else env),
                            capture_output=True, text=True, timeout=timeout)
    return HostResult(command, result.returncode, result.stdout, result.stderr, parse_csv(result.stdout))


def largest_relative_difference(got: Sequence[Mapping[str, float]], expected: Sequence[Mapping[str, float]],
                                names: Iterable[str]) -> float:
    """max |got - expected| / max(|expected|, 1e-300) over all rows and names (inf if shapes differ)."""
    names = list(names)
    if len(got) != len(expected):
        return math.inf
    worst = 0.0
    for a, b in zip(got, expected, strict=True):
        for name in names:
            x, y = a[name], b[name]
            if math.isnan(x) and math.isnan(y):
                continue
            difference = abs(x - y)
            if difference == 0.0:
                continue
            worst = max(worst, difference / max(abs(y), 1e-300))
    return worst
