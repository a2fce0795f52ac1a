"""The doctor: can this machine run EngineMount.fmu in a tool without Python? It says what such
a tool needs and proves it (``engine-mount doctor [--fmu PATH]``, :mod:`optimize.cli.doctor`).

With the FMU's own Linux binary (the normal build) a host process without Python (OMSimulator,
Simulink, Dymola, cosim) needs nothing: the binary starts the Python recorded in the FMU's
resources/python-environment.txt. The doctor shows that Python (and any ENGINE_MOUNT_PYTHON_*
override in effect), then proves it: numpy and scipy import there; the FMU steps through fmpy
in this process; and, when a C compiler is available, through the C host of
optimize/fmu/c_host/host.c run with PATH as its only environment variable, whose outputs must equal
fmpy's to 1e-12.

With pythonfmu's stock binary (a build without a C compiler) it prints the environment such a
host needs -- LD_PRELOAD of libpython, PYTHONHOME, PYTHONPATH -- as ``export`` lines and proves
them the same way, the C host then running with exactly those lines.

PASS/FAIL per check; the exit status is 1 if any check failed. See docs/fmi-tools.md.
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from .fmu import native_host
from .fmu.description import ModelInterface

STEPS = 40                    # communication steps of the proof runs
RELATIVE_TOLERANCE = 1e-12    # C host against fmpy
PROOF_VALUES = {"balancer_mass_1": 0.35, "balancer_lead_angle_1": 170.0, "start_in_steady_state": False}


class Report:
    def __init__(self, out):
        self.out = out
        self.failed = 0

    def line(self, text: str = "") -> None:
        print(text, file=self.out, flush=True)

    def check(self, status: str, name: str, detail: str) -> None:
        if status == "FAIL":
            self.failed += 1
        lines = detail.splitlines() or [""]
        self.line(f"  {status:<4}  {name}: {lines[0]}")
        for extra in lines[1:]:
            self.line(f"        {extra}")


def fmpy_run(fmu: Path, values: dict, step: float, steps: int) -> tuple[list[dict[str, float]], list[str]]:
    """Outputs at the start and after each step through fmpy, and the FMU's messages. In a child
    process that leaves with os._exit: this process never loads the FMU's binary, whose stock
    (pythonfmu) version can crash an exit in its exit handlers."""
    code = ("import json, os, sys\n"
            "from optimize.doctor import fmpy_rows\n"
            f"print(json.dumps(fmpy_rows({str(fmu)!r}, {values!r}, {step!r}, {steps!r})))\n"
            "sys.stdout.flush()\n"
            "os._exit(0)\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    if result.returncode != 0 or not result.stdout.strip():
        said = result.stderr.strip().splitlines()
        raise RuntimeError(f"the fmpy process ended with status {result.returncode}: "
                           + (said[-1] if said else "no output"))
    rows, messages = json.loads(result.stdout.strip().splitlines()[-1])
    return rows, messages


def fmpy_rows(fmu: str, values: dict, step: float, steps: int) -> tuple[list[dict[str, float]], list[str]]:
    """Outputs at the start and after each step, through fmpy in this process; and the FMU's messages."""
    from .fmu.driver import FMUDriver

    with FMUDriver(fmu, instance_name="doctor") as driver:
        rows = driver.run(step, steps, values=values, accumulate=True)  # the C host's steps, to the ulp
        messages = [f"[{status}] {text}" for status, _, text in driver.messages]
    return rows, messages


OVERRIDES = {"ENGINE_MOUNT_PYTHON_LIBRARY": "library", "ENGINE_MOUNT_PYTHON_HOME": "home",
             "ENGINE_MOUNT_PYTHON_PATH": "path"}


def _effective_python(recorded: native_host.RecordedPython) -> tuple[native_host.RecordedPython, dict[str, str]]:
    """The Python the FMU's own binary will start from this shell: the recorded one with the
    ENGINE_MOUNT_PYTHON_* variables set here applied (loader.c does the same)."""
    overrides = {name: os.environ[name] for name in OVERRIDES if name in os.environ}
    effective = native_host.RecordedPython(recorded.version, recorded.library, recorded.home, recorded.executable,
                                           list(recorded.path))
    if overrides.get("ENGINE_MOUNT_PYTHON_LIBRARY"):
        effective.library = Path(overrides["ENGINE_MOUNT_PYTHON_LIBRARY"])
    if overrides.get("ENGINE_MOUNT_PYTHON_HOME"):
        effective.home = Path(overrides["ENGINE_MOUNT_PYTHON_HOME"])
    if "ENGINE_MOUNT_PYTHON_PATH" in overrides:
        effective.path = [Path(p) for p in overrides["ENGINE_MOUNT_PYTHON_PATH"].split(":") if p]
    return effective, overrides


def _check_imports(report: Report, embedding: native_host.PythonEmbedding, name: str) -> None:
    try:
        files = native_host.check_imports(embedding)
        outside = [f"{m} from {f}" for m, f in files.items()
                   if not any(Path(f).resolve().is_relative_to(p.resolve()) for p in embedding.path)]
        if outside:
            report.check("FAIL", name, "imported from elsewhere: " + "; ".join(outside))
        else:
            report.check("PASS", name, ", ".join(f"{m} <- {Path(f).parent}" for m, f in files.items()))
    except Exception as error:
        report.check("FAIL", name, f"{native_host.base_interpreter()} with home {embedding.home} and packages "
                                   f"{':'.join(map(str, embedding.path))}: {error}")


def _check_c_host(report: Report, fmu: Path, step: float, reference, env: dict[str, str], name: str,
                  extra_arguments: tuple[str, ...] = ()) -> None:
    compiler = native_host.find_compiler()
    if not sys.platform.startswith("linux"):
        report.check("SKIP", "C host", "the C host is built on Linux only")
        return
    if compiler is None:
        report.check("SKIP", "C host", "no C compiler (gcc, cc or clang) on PATH: not proven outside Python")
        return
    if not native_host.HOST_SOURCE.is_file():
        report.check("SKIP", "C host", f"{native_host.HOST_SOURCE} is not available")
        return
    with tempfile.TemporaryDirectory(prefix="engine_mount_doctor_") as directory:
        directory = Path(directory)
        try:
            host = native_host.compile(native_host.HOST_SOURCE, directory / "host", compiler)
            extracted = native_host.extract(fmu, directory / "fmu")
            result = native_host.run(host, extracted, step=step, steps=STEPS, values=PROOF_VALUES, env=env,
                                     logging=True, extra_arguments=extra_arguments)
            if result.returncode != 0:
                report.check("FAIL", name, f"{result.explain()}\n{result.stderr.strip()}")
            elif reference is None:
                report.check("FAIL", name, "ran, but there is no fmpy result to compare with")
            else:
                names = [n for n in reference[0] if n != "time"]
                difference = native_host.largest_relative_difference(result.rows, reference, names)
                status = "PASS" if difference <= RELATIVE_TOLERANCE else "FAIL"
                report.check(status, name, f"{len(result.rows) - 1} steps, largest relative difference to fmpy "
                                           f"{difference:.3g} (allowed {RELATIVE_TOLERANCE:g})")
        except Exception as error:
            report.check("FAIL", name, f"{error}")


def _fmpy_check(report: Report, fmu: Path, step: float):
    try:
        reference, messages = fmpy_run(fmu, PROOF_VALUES, step, STEPS)
        last = reference[-1]
        if not all(math.isfinite(v) for v in last.values()):
            raise RuntimeError("non-finite outputs; the FMU said: " + " | ".join(messages))
        report.check("PASS", "fmpy (a Python process)", f"{STEPS} steps of {step:.6g} s, "
                     f"peak_mount_displacement = {last['peak_mount_displacement']:.6e} m")
        return reference
    except Exception as error:
        report.check("FAIL", "fmpy (a Python process)", f"{error}")
        return None


def _own_binary(report: Report, fmu: Path, step: float) -> None:
    recorded = native_host.recorded_python(fmu)
    if recorded is None:
        report.line(f"  {fmu} has the FMU's own binary but no {native_host.PYTHON_ENVIRONMENT}: rebuild it")
        report.failed += 1
        return
    effective, overrides = _effective_python(recorded)
    report.line("Binary: the FMU's own (fmu_src/native/). A host without Python needs no environment variables:")
    report.line(f"the FMU starts the Python recorded in {native_host.PYTHON_ENVIRONMENT}:")
    report.line("")
    for line in recorded.lines():
        report.line(f"    {line}")
    if overrides:
        report.line("")
        report.line("overridden in this shell (the FMU uses these instead):")
        for name, value in overrides.items():
            report.line(f"    {name}={value}")
    report.line("")
    report.line(f"A host that is itself Python (fmpy, libcosimpy, ...) runs the FMU in its own interpreter, which must "
                f"be Python {'.'.join(recorded.version.split('.')[:2])} with numpy and scipy. For another Python of "
                "that version (another machine, another environment) set ENGINE_MOUNT_PYTHON_LIBRARY, "
                "ENGINE_MOUNT_PYTHON_HOME and ENGINE_MOUNT_PYTHON_PATH, or edit the file in the FMU.")
    report.line("")
    report.line("Checks:")
    if effective.library is not None and effective.library.is_file():
        report.check("PASS", "libpython", f"{effective.library}")
    else:
        report.check("FAIL", "libpython", f"{effective.library} does not exist" if effective.library else
                     "none recorded: the FMU was built by a Python without a shared libpython")
    _check_imports(report, effective.embedding(), "numpy/scipy from the recorded packages")
    reference = _fmpy_check(report, fmu, step)
    _check_c_host(report, fmu, step, reference, native_host.bare_environment(overrides),
                  "C host (PATH only" + (" and the overrides" if overrides else "") + ")")


def _stock_binary(report: Report, fmu: Path, step: float) -> None:
    embedding = native_host.python_embedding()
    report.line("Binary: pythonfmu's stock one (the FMU was built without a C compiler or Python headers;"
                " rebuild with them to need no environment). A host without Python needs three variables.")
    report.line(f"Python: {embedding.version} at {embedding.home} "
                f"({'shared build' if embedding.shared else 'STATIC build: no libpython'})")
    report.line("")
    if embedding.problems:
        report.line("WARNING: no libpython to preload was found for this interpreter:"
                    if embedding.libpython is None else "WARNING:")
        for problem in embedding.problems:
            report.line(f"  {problem}")
        report.line("")
    report.line("Environment for a host process without Python (start the tool from a shell with these lines):")
    report.line("")
    for line in embedding.export_lines():
        report.line(f"    {line}")
    report.line("")
    report.line("Install the FMU's own requirements (resources/requirements.txt) into this Python once:")
    quote = native_host._shell_quote
    report.line(f"    {quote(sys.executable)} -m pythonfmu deploy -f {quote(str(fmu))}")
    report.line("")
    report.line("Checks:")
    if embedding.libpython is not None:
        report.check("PASS", "libpython", f"{embedding.libpython}")
    else:
        report.check("FAIL", "libpython", "; ".join(embedding.problems) or "not found")
    _check_imports(report, embedding, "numpy/scipy from PYTHONPATH")
    reference = _fmpy_check(report, fmu, step)
    if embedding.libpython is None:
        report.check("FAIL", "C host", "cannot run without a libpython to preload")
        return
    # the stock binary's interpreter teardown can crash an exit after the results: the host skips it
    env = native_host.clean_environment(embedding.environment())
    _check_c_host(report, fmu, step, reference, env, "C host (clean environment, exactly the lines above)",
                  ("--exit-immediately",))


def diagnose(fmu: Path, out=None, expected_guid: str | None = None) -> int:
    """Print what a host without Python needs for ``fmu`` and prove it; 0 if every check passed.
    ``expected_guid``: the GUID the installed sources would give (a mismatch is noted)."""
    report = Report(out or sys.stdout)
    report.line("EngineMount FMU doctor: what a host process without Python needs on this machine")
    report.line("")
    report.line(f"FMU: {fmu}")
    try:
        interface = ModelInterface.read(fmu)
        own_binary = native_host.has_own_binary(fmu)
    except Exception as error:
        report.line(f"  {fmu} is not a readable FMU: {error}")
        return 1
    if expected_guid and expected_guid != interface.guid:
        report.line(f"  note: this FMU (guid {interface.guid}) was built from other sources than this installation's "
                    f"(guid {expected_guid}); rebuild it with `engine-mount build-fmu`")
    step = interface.step_size or 1e-3
    report.line("")
    (_own_binary if own_binary else _stock_binary)(report, fmu, step)
    report.line("")
    if report.failed:
        report.line(f"{report.failed} check(s) FAILED (see docs/fmi-tools.md)")
        return 1
    report.line("All checks passed.")
    return 0
