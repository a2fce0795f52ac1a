"""EngineMount.fmu in other FMI hosts: libcosim (libcosimpy and its C API), a C host
process without Python, many instances in one process, saved states, reference results, the
doctor command.

Every host is compared with fmpy driving the same FMU with the same communication steps (or with
the in-process model), to 1e-12 relative. docs/fmi-tools.md quotes the error texts captured here.
"""
from __future__ import annotations

import csv
import ctypes
import math
import os
import re
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import fmpy
import libcosimpy
import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from libcosimpy._internal import get_last_error_message, libcosimc
from libcosimpy.CosimEnums import CosimVariableType
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimManipulator import CosimManipulator
from libcosimpy.CosimObserver import CosimObserver
from libcosimpy.CosimSlave import CosimLocalSlave

from fmu_src.simulation import REAL_OUTPUT_NAMES, cycle_duration, simulate
from optimize.fmu import native_host
from optimize.fmu.driver import make_callbacks

REPOSITORY = Path(__file__).resolve().parent.parent
DOCS = REPOSITORY / "docs" / "fmi-tools.md"
CYCLE = cycle_duration()
STEP_NS = round(CYCLE / 80 * 1e9)   # libcosim counts time in integer nanoseconds
STEP = STEP_NS / 1e9                 # the double libcosim passes to fmi2DoStep
DESIGN = {"balancer_mass_1": 0.42, "balancer_lead_angle_1": 163.0, "balancer_mass_3": 0.77,
          "balancer_lead_angle_3": 12.5, "crank_mass": 3.9, "mount_2_kx": 31000.0, "gas_pressure_scale": 0.8,
          "crank_angle_start": 1.1, "settle_time": 0.004, "start_in_steady_state": False}
OTHER = {"balancer_mass_2": 0.9, "balancer_lead_angle_2": 300.0, "bore": 0.07, "piston_mass": 1.6}
LINUX = sys.platform.startswith("linux")

# other FMI hosts driving a built FMU (fmpy, libcosim, a compiled C host, build_fmu.py)
pytestmark = pytest.mark.slow


def libcosim_points(steps, step_ns=STEP_NS):
    """(t, h) of each fmi2DoStep as libcosim makes them: t = k * step_ns / 1e9 and h the difference of
    two such doubles (so h varies by an ulp around step_ns / 1e9)."""
    times = [k * step_ns / 1e9 for k in range(steps + 1)]
    return [(times[k], times[k + 1] - times[k]) for k in range(steps)]


def assert_close(got, expected, rel=1e-12, names=REAL_OUTPUT_NAMES):
    for name in names:
        scale = max(abs(expected[name]), 1e-300)
        assert abs(got[name] - expected[name]) <= rel * scale + 1e-18, (name, got[name], expected[name])


def outputs_of(row):
    return {n: row[n] for n in REAL_OUTPUT_NAMES}


def largest_difference(rows, reference, names=REAL_OUTPUT_NAMES):
    return native_host.largest_relative_difference(rows, reference, names)


# --- fmpy, the reference host -------------------------------------------------------------------
@pytest.fixture(scope="module")
def unzipped(fmu_path, tmp_path_factory):
    directory = tmp_path_factory.mktemp("fmpy_unzipped")
    fmpy.extract(str(fmu_path), str(directory))
    description = fmpy.read_model_description(str(fmu_path))
    return directory, description


class FmpyInstance:
    def __init__(self, unzipped, name="fmpy", logging=True):
        directory, self.description = unzipped
        self.vr = {v.name: v.valueReference for v in self.description.modelVariables}
        self.types = {v.name: v.type for v in self.description.modelVariables}
        self.messages = []
        self.callbacks = make_callbacks(self.messages)
        self.slave = FMU2Slave(guid=self.description.guid, unzipDirectory=str(directory),
                               modelIdentifier="EngineMount", instanceName=name)
        self.slave.instantiate(callbacks=self.callbacks, loggingOn=logging)
        self.time = 0.0

    def set(self, values):
        for name, value in values.items():
            setter = {"Real": self.slave.setReal, "Boolean": self.slave.setBoolean,
                      "String": self.slave.setString}[self.types[name]]
            setter([self.vr[name]], [value])

    def initialise(self, values=None, start_time=0.0):
        self.set(values or {})
        self.slave.setupExperiment(startTime=start_time)
        self.slave.enterInitializationMode()
        self.slave.exitInitializationMode()
        self.time = start_time

    def outputs(self):
        values = self.slave.getReal([self.vr[n] for n in REAL_OUTPUT_NAMES])
        return {"time": self.time, **dict(zip(REAL_OUTPUT_NAMES, values, strict=True))}

    def step(self, h=STEP, t=None):
        t = self.time if t is None else t
        self.slave.doStep(t, h)
        self.time = t + h
        return self.outputs()

    def run(self, steps, h=STEP, inputs=None):
        """Outputs after each step. ``steps``: a number of steps of ``h``, or a list of (t, h);
        ``inputs``: {step index: {name: value}} set before that step."""
        points = steps if isinstance(steps, list) else [(None, h)] * steps
        rows = []
        for k, (t, step) in enumerate(points):
            if inputs and k in inputs:
                self.set(inputs[k])
            rows.append(self.step(step, t))
        return rows

    def free(self):
        self.slave.terminate()
        self.slave.freeInstance()


def fmpy_trajectory(unzipped, values, steps, h=STEP, inputs=None, with_start=False):
    """Outputs after each step (and at the start with ``with_start``). The outputs are read right
    after initialisation either way, as libcosim and the C host do: peak_mount_displacement
    folds the start point in by one of two formulas depending on that, 1 ulp apart."""
    instance = FmpyInstance(unzipped)
    instance.initialise(values)
    start = instance.outputs()
    rows = ([start] if with_start else []) + instance.run(steps, h, inputs)
    instance.free()
    return rows


# --- libcosim (libcosimpy 0.0.6) ---------------------------------------------------------------
log_output_level(CosimLogLevel.WARNING)


class Cosim:
    """One libcosim execution with fixed step STEP_NS, a last-value observer and an override manipulator."""

    def __init__(self, step_ns=STEP_NS):
        self.execution = CosimExecution.from_step_size(step_ns)
        self.observer = CosimObserver.create_last_value()
        self.execution.add_observer(self.observer)
        self.manipulator = CosimManipulator.create_override()
        self.execution.add_manipulator(self.manipulator)
        self.slaves, self.index, self.variables = [], {}, {}

    def add(self, fmu_path, name, values=None):
        slave = CosimLocalSlave(fmu_path=str(fmu_path), instance_name=name)
        self.slaves.append(slave)  # the execution does not own the Python object
        index = self.execution.add_local_slave(slave)
        assert index >= 0, get_last_error_message()
        self.index[name] = index
        self.variables[name] = {v.name.decode(): (v.reference, CosimVariableType(v.type))
                                for v in self.execution.slave_variables(index)}
        for variable, value in (values or {}).items():
            reference, kind = self.variables[name][variable]
            setter = {CosimVariableType.REAL: self.execution.real_initial_value,
                      CosimVariableType.BOOLEAN: self.execution.boolean_initial_value,
                      CosimVariableType.STRING: self.execution.string_initial_value}[kind]
            assert setter(index, reference, value), get_last_error_message()
        return index

    def outputs(self, name):
        references = [self.variables[name][n][0] for n in REAL_OUTPUT_NAMES]
        values = self.observer.last_real_values(self.index[name], references)
        return {"time": self.execution.status().current_time / 1e9, **dict(zip(REAL_OUTPUT_NAMES, values, strict=True))}

    def override(self, name, values):
        for variable, value in values.items():
            reference, _ = self.variables[name][variable]
            assert self.manipulator.slave_real_values(self.index[name], [reference], [value])

    def run(self, steps, inputs=None):
        """{slave name: outputs after each step}; ``inputs``: {step: {slave: {name: value}}} before that step."""
        rows = {name: [] for name in self.index}
        for k in range(steps):
            for name, values in (inputs or {}).get(k, {}).items():
                self.override(name, values)
            assert self.execution.step(1), get_last_error_message()
            for name in self.index:
                rows[name].append(self.outputs(name))
        return rows


def test_libcosim_equals_fmpy_at_every_step_with_two_slaves_in_one_execution(fmu_path, unzipped):
    cosim = Cosim()
    cosim.add(fmu_path, "default")
    cosim.add(fmu_path, "design", DESIGN)
    steps = 60
    rows = cosim.run(steps)
    for name, values in {"default": {}, "design": DESIGN}.items():
        # fmpy given the same doubles as libcosim gives the FMU: bit for bit the same
        same_points = fmpy_trajectory(unzipped, values, libcosim_points(steps))
        # fmpy with the plain step STEP every time: within 1e-12 of each output's range (pointwise
        # the difference reaches ~1e-12 relative where a signal is small: ulps of the step)
        uniform = fmpy_trajectory(unzipped, values, steps)
        scale = {n: max(abs(row[n]) for row in uniform) for n in REAL_OUTPUT_NAMES}
        worst = 0.0
        for k, (got, exact, expected) in enumerate(zip(rows[name], same_points, uniform, strict=True)):
            assert got["time"] == (k + 1) * STEP_NS / 1e9
            assert outputs_of(got) == outputs_of(exact)
            for n in REAL_OUTPUT_NAMES:
                assert abs(got[n] - expected[n]) <= 1e-12 * scale[n], (k, n, got[n], expected[n])
                worst = max(worst, abs(got[n] - expected[n]) / scale[n] if scale[n] else 0.0)
        print(f"libcosim {name}: largest relative difference to fmpy {largest_difference(rows[name], same_points):.3g} "
              f"(same steps); uniform steps: {largest_difference(rows[name], uniform):.3g} pointwise, "
              f"{worst:.3g} of the output's range")
    # the two slaves really had different parameters
    assert rows["default"][-1]["peak_mount_displacement"] != rows["design"][-1]["peak_mount_displacement"]


def test_libcosim_follows_the_speed_input_like_fmpy(fmu_path, unzipped):
    """omega set through libcosim's override manipulator before steps 10 and 25 == fmpy setting it
    before the same steps."""
    speeds = {10: {"omega": 171.0}, 25: {"omega": 150.5}}
    cosim = Cosim()
    cosim.add(fmu_path, "engine", {"balancer_mass_2": 0.3})
    rows = cosim.run(40, {k: {"engine": v} for k, v in speeds.items()})["engine"]
    reference = fmpy_trajectory(unzipped, {"balancer_mass_2": 0.3}, libcosim_points(40), inputs=speeds)
    for got, expected in zip(rows, reference, strict=True):
        assert outputs_of(got) == outputs_of(expected)
    constant = fmpy_trajectory(unzipped, {"balancer_mass_2": 0.3}, 40)
    assert rows[-1]["crank_angle"] != pytest.approx(constant[-1]["crank_angle"], rel=1e-6)
    expected_angle = STEP * (159.0 * 10 + 171.0 * 15 + 150.5 * 15)
    assert rows[-1]["crank_angle"] == pytest.approx(expected_angle, rel=1e-12)


def fmpy_initialisation_error(unzipped, values):
    """The message fmpy's logger gets when fmi2ExitInitializationMode refuses ``values`` (fmi2Error)."""
    instance = FmpyInstance(unzipped)
    with pytest.raises(FMICallException) as failure:
        instance.initialise(values)
    assert failure.value.status == 3
    instance.free()
    return next(text for status, _, text in instance.messages if status == 3)


def test_libcosim_shows_the_parameter_error_and_stops(fmu_path, unzipped, capfd):
    """libcosim ends the process on an fmi2Error during initialisation (see the C API test below),
    so in a libcosim process the FMU returns it from the first step: libcosim reports it there."""
    cosim = Cosim()
    cosim.add(fmu_path, "engine", {"bore": -1.0})
    assert not cosim.execution.step(1)
    error = get_last_error_message()
    fmpy_error = fmpy_initialisation_error(unzipped, {"bore": -1.0})  # the same words as through fmpy
    assert "bore = -1 m is not allowed: a finite number > 0 m" in fmpy_error
    assert f"Simulation error: engine: Model error: {fmpy_error} (from fmi2ExitInitializationMode" in error
    assert not cosim.execution.step(1)  # and it stays refused (FMI's error state)
    assert math.isnan(cosim.outputs("engine")["peak_mount_displacement"])
    captured = capfd.readouterr()
    log = captured.out  # libcosim's console log goes to standard output
    assert f"[error]   [FMI status=error, category=logStatusError] {fmpy_error}" in log
    assert "EngineMount (engine): error:" not in captured.err  # no copy on stderr: the logger has it
    print(f"libcosim error: {error.strip()}\nlibcosim log: {log.strip().splitlines()[0]}")


def test_libcosim_reports_a_bad_speed_during_the_run(fmu_path):
    cosim = Cosim()
    cosim.add(fmu_path, "engine")
    cosim.run(3)
    cosim.override("engine", {"omega": -10.0})
    assert not cosim.execution.step(1)
    assert "engine: Model error: omega = -10 rad/s is not allowed: a finite engine speed >= 0 rad/s" \
        in get_last_error_message()


def test_libcosim_has_no_state_api_so_a_saved_fmpy_state_continues_its_trajectory(fmu_path, unzipped):
    """libcosimpy 0.0.6 (libcosim 0.11) exports no execution save/restore: check that, so the docs
    stay true. What can be checked: fmpy's saved state (also serialised, also after a reset with
    other parameters) continues libcosim's uninterrupted trajectory exactly."""
    library = libcosimc()
    for function in ("cosim_execution_save_state", "cosim_execution_restore_state",
                     "cosim_execution_export_state", "cosim_execution_import_state"):
        assert not hasattr(library, function), f"{function} exists now: update docs/fmi-tools.md"
    assert not any("state" in name.lower() for name in dir(CosimExecution) if not name.startswith("_"))

    saved_at, steps = 17, 45
    cosim = Cosim()
    cosim.add(fmu_path, "engine", DESIGN)
    uninterrupted = cosim.run(steps)["engine"]

    instance = FmpyInstance(unzipped)
    instance.initialise(DESIGN)
    instance.run(libcosim_points(saved_at))
    state = instance.slave.getFMUstate()
    serialised = instance.slave.serializeFMUstate(state)
    instance.slave.reset()                      # forget everything, run something else
    instance.initialise(OTHER)
    instance.run(5)
    instance.slave.setFMUstate(state)           # parameters come back with the state
    points = libcosim_points(steps)[saved_at:]
    continued = instance.run(points)
    instance.slave.freeFMUstate(state)
    instance.free()

    other = FmpyInstance(unzipped, name="other")
    other.initialise()
    restored = other.slave.deSerializeFMUstate(serialised)
    other.slave.setFMUstate(restored)
    deserialised = other.run(points)
    other.slave.freeFMUstate(restored)
    other.free()
    assert len(continued) == len(deserialised) == len(uninterrupted[saved_at:]) == steps - saved_at
    for got_set, got_deserialised, expected in zip(continued, deserialised, uninterrupted[saved_at:], strict=True):
        assert outputs_of(got_set) == outputs_of(expected)  # bit for bit
        assert got_deserialised == got_set


def test_osp_system_structure_from_the_docs_runs_in_libcosim(fmu_path, unzipped, tmp_path):
    """The OspSystemStructure.xml of docs/fmi-tools.md, as written there, gives fmpy's trajectory."""
    text = DOCS.read_text(encoding="utf-8")
    block = re.search(r"<!-- OspSystemStructure\.xml: tested -->\s*```xml\n(.*?)```", text, re.S)
    assert block, "docs/fmi-tools.md lost its tested OspSystemStructure.xml block"
    xml = block.group(1)
    (tmp_path / "OspSystemStructure.xml").write_text(xml, encoding="utf-8")
    shutil.copyfile(fmu_path, tmp_path / "EngineMount.fmu")
    step = float(re.search(r"<BaseStepSize>(.*?)</BaseStepSize>", xml).group(1))
    values = {}
    for name, kind, value in re.findall(r'<InitialValue variable="(\w+)">\s*<(Real|Boolean) value="([^"]+)"', xml):
        values[name] = float(value) if kind == "Real" else value == "true"
    assert values, "the docs' example sets no parameter"
    execution = CosimExecution.from_osp_config_file(str(tmp_path / "OspSystemStructure.xml"))
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    index = execution.slave_index_from_instance_name("engine")
    references = {v.name.decode(): v.reference for v in execution.slave_variables(index)}
    steps = 79
    reference = fmpy_trajectory(unzipped, values, libcosim_points(steps, round(step * 1e9)))
    for k in range(steps):
        assert execution.step(1), get_last_error_message()
        observed = observer.last_real_values(index, [references[n] for n in REAL_OUTPUT_NAMES])
        assert dict(zip(REAL_OUTPUT_NAMES, observed, strict=True)) == outputs_of(reference[k])


# --- a host process without Python: optimize/c_host/host.c ---------------------------------------
# The fixtures `host` (the compiled C host) and `extracted` (the session's FMU, unzipped) are in
# conftest.py; tests/test_native_fmu.py has the FMU's own binary's tests (exits, statuses, environments).
@pytest.fixture(scope="module")
def embedding():
    embedding = native_host.python_embedding()
    if embedding.libpython is None:
        pytest.skip("this Python has no shared libpython: " + "; ".join(embedding.problems))
    return embedding


def test_the_embedding_environment_is_this_interpreters(embedding):
    """Independent of native_host: sysconfig and sys say where libpython and the stdlib are."""
    libdir, library = sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("LDLIBRARY")
    env = embedding.environment()
    assert Path(env["LD_PRELOAD"]).resolve() == (Path(libdir) / library).resolve()
    assert Path(env["PYTHONHOME"]) == Path(sys.base_prefix)
    version = f"python{sys.version_info.major}.{sys.version_info.minor}"
    assert (Path(env["PYTHONHOME"]) / "lib" / version / "os.py").is_file()
    assert Path(sysconfig.get_paths()["purelib"]) in [Path(p) for p in env["PYTHONPATH"].split(os.pathsep)]
    assert ctypes.CDLL(env["LD_PRELOAD"]).Py_IsInitialized  # it is the library with the C API


def test_the_fmu_records_this_interpreter_for_hosts_without_python(fmu_path, embedding):
    recorded = native_host.recorded_python(fmu_path)
    assert recorded is not None and native_host.has_own_binary(fmu_path)
    assert recorded.version == sys.version.split()[0]
    assert recorded.library.resolve() == embedding.libpython.resolve()
    assert recorded.home == Path(sys.base_prefix)
    import numpy
    import scipy

    for module in (numpy, scipy):
        assert any(Path(module.__file__).resolve().is_relative_to(p) for p in recorded.path), module.__name__


@pytest.mark.parametrize("values", [{}, DESIGN], ids=["default", "design"])
def test_c_host_equals_fmpy_and_survives_unloading_the_library(host, extracted, unzipped, values):
    steps = 50
    result = native_host.run(host, extracted, step=STEP, steps=steps, values=values, runs=2,
                             env=native_host.bare_environment())
    assert result.returncode == 0, result.explain() + "\n" + result.stderr
    assert result.stderr == ""
    reference = fmpy_trajectory(unzipped, values, steps, with_start=True)
    assert len(result.runs) == 2  # the second run after dlclose() + dlopen(), like a tool's second simulation
    for rows in result.runs:
        assert len(rows) == steps + 1
        for got, expected in zip(rows, reference, strict=True):
            assert got["time"] == expected["time"]
            assert_close(got, expected)
    print(f"C host ({'design' if values else 'default'}): largest relative difference to fmpy "
          f"{largest_difference(result.rows, reference):.3g}")


def test_c_host_gets_the_error_through_its_logger_with_or_without_logging(host, extracted, unzipped):
    expected = fmpy_initialisation_error(unzipped, {"bore": -1.0})
    for logging in (True, False):  # errors reach the logger whatever loggingOn says; no stderr copy
        result = native_host.run(host, extracted, step=STEP, steps=3, values={"bore": -1.0}, logging=logging)
        assert result.returncode == 5, result.stderr  # fmi2ExitInitializationMode: fmi2Error
        assert result.stderr == (f"[fmi2Error] host (logStatusError): {expected}\n"
                                 "host: fmi2ExitInitializationMode returned fmi2Error\n"
                                 "host: run 1 failed (exit status 5)\n")
        assert result.stdout == ""
    print("C host:\n" + result.stderr)


# --- libcosim's C API in a process without Python (what the cosim command line does) -------------
# The program is kept here, not in optimize/c_host/: it exists for this test only.
LIBCOSIM_HOST_SOURCE = r"""
/* A host without Python on libcosim's C API (libcosimc, shipped in libcosimpy): loads an
 * OspSystemStructure.xml like the cosim command line does, steps it, prints Real values as CSV. */
#define _XOPEN_SOURCE 700
#include <dlfcn.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>

typedef void *(*create_t)(const char *, bool, int64_t);
typedef void *(*observer_t)(void);
typedef int (*add_t)(void *, void *);
typedef int (*step_t)(void *, int64_t);
typedef int (*get_t)(void *, int, const uint32_t *, size_t, double *);
typedef const char *(*error_t)(void);
typedef int (*logging_t)(void);
typedef void (*level_t)(int);

int main(int argc, char **argv)
{
    if (argc < 5) { fprintf(stderr, "usage: cosim_run LIBCOSIMC CONFIG STEPS VR...\n"); return 2; }
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "%s\n", dlerror()); return 2; }
    create_t create = (create_t)dlsym(lib, "cosim_osp_config_execution_create");
    observer_t observer_create = (observer_t)dlsym(lib, "cosim_last_value_observer_create");
    add_t add_observer = (add_t)dlsym(lib, "cosim_execution_add_observer");
    step_t step = (step_t)dlsym(lib, "cosim_execution_step");
    get_t get_real = (get_t)dlsym(lib, "cosim_observer_slave_get_real");
    error_t last_error = (error_t)dlsym(lib, "cosim_last_error_message");
    ((logging_t)dlsym(lib, "cosim_log_setup_simple_console_logging"))();
    ((level_t)dlsym(lib, "cosim_log_set_output_level"))(3); /* warning */
    long steps = strtol(argv[3], NULL, 10);
    size_t n = (size_t)(argc - 4);
    uint32_t vrs[256];
    double values[256];
    for (size_t k = 0; k < n && k < 256; ++k) vrs[k] = (uint32_t)strtoul(argv[4 + k], NULL, 10);
    void *execution = create(argv[2], false, 0);
    if (!execution) { fprintf(stderr, "cosim_run: %s\n", last_error()); return 3; }
    void *observer = observer_create();
    add_observer(execution, observer);
    for (long k = 0; k < steps; ++k) {
        if (step(execution, 1) != 0) { fprintf(stderr, "cosim_run: %s\n", last_error()); return 6; }
        get_real(observer, 0, vrs, n, values);
        for (size_t j = 0; j < n; ++j) printf(j ? ",%.17g" : "%.17g", values[j]);
        printf("\n");
    }
    return 0; /* a normal exit: libcosim's and the FMU's exit handlers run */
}
"""


@pytest.fixture(scope="module")
def cosim_host(tmp_path_factory):
    if not LINUX or native_host.find_compiler() is None:
        pytest.skip("needs Linux and a C compiler")
    directory = tmp_path_factory.mktemp("cosim_host")
    (directory / "cosim_run.c").write_text(LIBCOSIM_HOST_SOURCE, encoding="utf-8")
    result = subprocess.run([native_host.find_compiler(), "-std=c99", "-O2", str(directory / "cosim_run.c"), "-o",
                             str(directory / "cosim_run"), "-ldl"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    library = Path(libcosimpy.__file__).parent / "libcosimc" / "libcosimc.so"
    return directory / "cosim_run", library


def test_libcosim_in_a_process_without_python_runs_the_docs_osp_config(cosim_host, fmu_path, unzipped, extracted,
                                                                       tmp_path):
    program, library = cosim_host
    text = DOCS.read_text(encoding="utf-8")
    xml = re.search(r"<!-- OspSystemStructure\.xml: tested -->\s*```xml\n(.*?)```", text, re.S).group(1)
    (tmp_path / "OspSystemStructure.xml").write_text(xml, encoding="utf-8")
    shutil.copyfile(fmu_path, tmp_path / "EngineMount.fmu")
    step_ns = round(float(re.search(r"<BaseStepSize>(.*?)</BaseStepSize>", xml).group(1)) * 1e9)
    values = {name: float(value) if kind == "Real" else value == "true" for name, kind, value in
              re.findall(r'<InitialValue variable="(\w+)">\s*<(Real|Boolean) value="([^"]+)"', xml)}
    vrs = [str(extracted.variables[n][0]) for n in REAL_OUTPUT_NAMES]
    steps = 30
    command = [str(program), str(library), str(tmp_path / "OspSystemStructure.xml"), str(steps), *vrs]
    scratch = tmp_path / "tmp"  # libcosim unpacks FMUs under TMPDIR
    scratch.mkdir()
    env = native_host.bare_environment({"TMPDIR": str(scratch)})  # no LD_PRELOAD, PYTHONHOME, PYTHONPATH
    result = subprocess.run(command, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    rows = [dict(zip(REAL_OUTPUT_NAMES, map(float, line.split(",")), strict=True))
            for line in result.stdout.splitlines()]
    reference = fmpy_trajectory(unzipped, values, libcosim_points(steps, step_ns))
    assert len(rows) == steps
    for got, expected in zip(rows, reference, strict=True):
        assert got == outputs_of(expected)  # bit for bit


def test_libcosim_in_a_process_without_python_survives_an_invalid_parameter(cosim_host, fmu_path, unzipped,
                                                                             extracted, tmp_path):
    """An fmi2Error from fmi2ExitInitializationMode ends a libcosim process (std::terminate in its
    thread pool): shown here with the FMU's workaround forced off. With it (the default in a process
    that loaded libcosim), the first step fails with the FMU's message and the process lives."""
    program, library = cosim_host
    text = DOCS.read_text(encoding="utf-8")
    xml = re.search(r"<!-- OspSystemStructure\.xml: tested -->\s*```xml\n(.*?)```", text, re.S).group(1)
    xml = xml.replace('<InitialValue variable="balancer_mass_1">', '<InitialValue variable="bore">', 1)
    xml = xml.replace('<Real value="0.5"/>', '<Real value="-1"/>', 1)
    (tmp_path / "OspSystemStructure.xml").write_text(xml, encoding="utf-8")
    shutil.copyfile(fmu_path, tmp_path / "EngineMount.fmu")
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    command = [str(program), str(library), str(tmp_path / "OspSystemStructure.xml"), "3",
               str(extracted.variables["peak_mount_displacement"][0])]
    expected = fmpy_initialisation_error(unzipped, {"bore": -1.0})
    survived = subprocess.run(command, env=native_host.bare_environment({"TMPDIR": str(scratch)}),
                              capture_output=True, text=True, timeout=300)
    assert survived.returncode == 6, survived.stderr  # cosim_run: the step failed, reported, exit
    assert f"cosim_run: Simulation error: engine: Model error: {expected}" in survived.stderr
    aborted = subprocess.run(command, env=native_host.bare_environment(
        {"TMPDIR": str(scratch), "ENGINE_MOUNT_DEFER_INITIALIZATION_ERRORS": "0"}), capture_output=True, text=True,
        timeout=300)
    assert aborted.returncode == -6, aborted.stderr  # SIGABRT: libcosim's std::terminate
    assert "terminate called after throwing an instance of 'cosim::error'" in aborted.stderr
    print(f"--- libcosim C API, bore = -1:\n{survived.stderr}--- without the workaround:\n{aborted.stderr}")


# --- many instances in one process -------------------------------------------------------------
def test_interleaved_instances_with_different_parameters_equal_their_solo_runs(unzipped):
    setups = {"a": {}, "b": DESIGN, "c": OTHER}
    steps = 30
    solo = {name: fmpy_trajectory(unzipped, values, steps) for name, values in setups.items()}
    instances = {name: FmpyInstance(unzipped, name=name) for name in setups}
    for name, instance in instances.items():
        instance.initialise(setups[name])
        instance.outputs()  # as fmpy_trajectory does
    rows = {name: [] for name in setups}
    order = np.random.default_rng(6).permutation([name for name in setups for _ in range(steps)])
    reset = False
    for name in order:
        rows[name].append(instances[name].step())
        if name == "b" and len(rows["b"]) == 12 and not reset:  # resetting one leaves the others alone
            instances["b"].slave.reset()
            instances["b"].initialise(setups["b"])
            instances["b"].outputs()
            rows["b"], reset = [], True
    for name, instance in instances.items():
        expected = solo[name][:len(rows[name])]
        assert len(expected) == len(rows[name]) >= 18
        assert rows[name] == expected, name  # bit for bit
        instance.free()
    assert len({solo[n][-1]["peak_mount_displacement"] for n in setups}) == 3


def _rss_kib() -> int:
    with open("/proc/self/status") as status:
        return next(int(line.split()[1]) for line in status if line.startswith("VmRSS:"))


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs /proc")
def test_instantiate_free_and_reset_cycles_neither_crash_nor_grow_beyond_known_bounds(unzipped):
    directory, description = unzipped
    messages = []
    callbacks = make_callbacks(messages)
    peak = [next(v.valueReference for v in description.modelVariables if v.name == "peak_mount_displacement")]
    slave = FMU2Slave(guid=description.guid, unzipDirectory=str(directory), modelIdentifier="EngineMount",
                      instanceName="cycles")

    def simulate_once():
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        slave.doStep(0.0, 0.002)
        return slave.getReal(peak)[0]

    def instantiate_free(n):
        values = set()
        for _ in range(n):
            slave.instantiate(callbacks=callbacks, loggingOn=False)
            values.add(simulate_once())
            slave.terminate()
            slave.fmi2FreeInstance(slave.component)
        return values

    expected = {simulate_reference()}
    saved_path = list(sys.path)
    assert instantiate_free(30) == expected  # warm up
    before, path_before = _rss_kib(), len(sys.path)
    cycles = 300
    assert instantiate_free(cycles) == expected
    growth = (_rss_kib() - before) / cycles
    path_growth = len(sys.path) - path_before
    # pythonfmu 0.7 re-executes the entry module on every fmi2Instantiate and prepends resources/
    # to sys.path again; the entry module is minimal and the slave drops the repeated path entry
    # (docs/fmi-tools.md, "Many instances"): measured 0.2 kiB and no entry per cycle.
    assert growth < 4, f"{growth:.1f} kiB per instantiate/free cycle"
    assert path_growth == 0

    slave.instantiate(callbacks=callbacks, loggingOn=False)
    for _ in range(100):  # warm up
        slave.reset()
        assert simulate_once() in expected
    before = _rss_kib()
    resets = 600
    for _ in range(resets):
        slave.reset()
        assert simulate_once() in expected
    reset_growth = _rss_kib() - before
    slave.terminate()
    slave.freeInstance()
    sys.path[:] = saved_path  # drop the copies of resources/ for the tests that follow
    assert reset_growth < 1024, f"{reset_growth} kiB over {resets} resets"
    assert not messages
    print(f"instantiate/free: {growth:.1f} kiB and {path_growth / cycles:.2f} sys.path entries per cycle; "
          f"{resets} resets: {reset_growth} kiB")


def simulate_reference():
    """peak after one 2 ms step from the default start, by the in-process model."""
    return float(simulate({}, [0.002])["peak_mount_displacement"][-1])


# --- reference results ---------------------------------------------------------------------------
def test_reference_results_command_line_matches_fmpy_and_the_in_process_model(tmp_path):
    fmu, reference_csv = tmp_path / "EngineMount.fmu", tmp_path / "EngineMount_ref.csv"
    result = subprocess.run([sys.executable, str(REPOSITORY / "build_fmu.py"), "--output", str(fmu),
                             "--reference-results", str(reference_csv)], capture_output=True, text=True,
                            timeout=300, cwd=tmp_path)
    assert result.returncode == 0, result.stdout + result.stderr
    options = dict(line.split(", ") for line in reference_csv.with_suffix(".opt").read_text().splitlines())
    assert float(options["StartTime"]) == 0.0
    assert float(options["StopTime"]) == pytest.approx(CYCLE, rel=1e-15)
    assert float(options["StepSize"]) == pytest.approx(CYCLE / 80, rel=1e-15)
    with open(reference_csv, newline="") as handle:
        header = handle.readline()
        rows = list(csv.DictReader(handle, fieldnames=next(csv.reader([header]))))
    assert header.startswith('"time",')
    assert set(REAL_OUTPUT_NAMES) <= set(rows[0])
    assert len(rows) == 81
    times = [float(r["time"]) for r in rows]
    # fmpy's own simulation of the default experiment
    own = fmpy.simulate_fmu(str(fmu), start_time=0.0, stop_time=float(options["StopTime"]),
                            output_interval=float(options["StepSize"]), output=list(REAL_OUTPUT_NAMES))
    # the in-process model at the same times
    model = simulate({}, times)
    assert np.array_equal(own["time"], np.array(times))
    for name in REAL_OUTPUT_NAMES:
        written = np.array([float(r[name]) for r in rows])
        assert np.array_equal(written, own[name]), name
        assert np.allclose(written, model[name], rtol=1e-12, atol=1e-300), name


# --- doctor --------------------------------------------------------------------------------------
@pytest.mark.skipif(not LINUX, reason="the FMU's own binary is built on Linux")
def test_doctor_builds_a_missing_fmu_and_proves_a_host_without_python_needs_no_environment(tmp_path, unzipped):
    # an empty per-user cache: the doctor builds the installation's FMU there first
    environment = {**os.environ, "ENGINE_MOUNT_CACHE_DIR": str(tmp_path / "cache")}
    result = subprocess.run([sys.executable, "-m", "optimize", "doctor"], capture_output=True, text=True,
                            timeout=300, cwd=tmp_path, env=environment)
    print(result.stdout + result.stderr)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "building EngineMount.fmu into the cache" in result.stderr
    (fmu,) = (tmp_path / "cache").glob("*/EngineMount.fmu")
    assert f"FMU: {fmu}" in result.stdout
    assert "A host without Python needs no environment variables" in result.stdout
    assert "export " not in result.stdout
    assert f"home:      {sys.base_prefix}" in result.stdout
    for check in ("libpython", "numpy/scipy from the recorded packages", "fmpy (a Python process)",
                  "C host (PATH only)"):
        assert re.search(rf"^  PASS  {re.escape(check)}", result.stdout, re.M), check
    assert "All checks passed." in result.stdout
    # independently of the doctor: PATH alone makes the C host run the FMU it built, like fmpy
    if native_host.find_compiler() is None:
        return
    host = native_host.compile(native_host.HOST_SOURCE, tmp_path / "host")
    extracted = native_host.extract(fmu, tmp_path / "unzipped")
    run = native_host.run(host, extracted, step=STEP, steps=20, env={"PATH": "/usr/bin:/bin"})
    assert run.returncode == 0, run.stderr
    reference = fmpy_trajectory(unzipped, {}, 20, with_start=True)
    for got, expected in zip(run.rows, reference, strict=True):
        assert_close(got, expected)


def test_an_fmu_built_by_a_python_without_libpython_runs_in_python_hosts_and_says_why_not_elsewhere(
        tmp_path, monkeypatch, host, capsys):
    from optimize import doctor
    from optimize.fmu import build as build_fmu

    real = sysconfig.get_config_var
    monkeypatch.setattr(sysconfig, "get_config_var", lambda name: 0 if name == "Py_ENABLE_SHARED" else real(name))
    fmu = tmp_path / "EngineMount.fmu"
    with pytest.warns(build_fmu.BinaryWarning, match=r"static build \(Py_ENABLE_SHARED = 0\).*hosts that are "
                                                     r"themselves Python"):
        build_fmu.build(fmu)
    assert native_host.recorded_python(fmu).library is None
    assert doctor.diagnose(fmu) == 1
    out = capsys.readouterr().out
    assert "libpython: (none: a static build)" in out
    assert re.search(r"^  FAIL  libpython", out, re.M)
    assert re.search(r"^  PASS  fmpy \(a Python process\)", out, re.M)  # a Python host is fine
    assert re.search(r"^  FAIL  C host \(PATH only\): exit status 4 \(fmi2Instantiate returned NULL\)", out, re.M)
    assert "no libpython is recorded in" in out and "runs only in a host that is itself Python" in out
    assert "check(s) FAILED" in out
