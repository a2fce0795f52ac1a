"""optimize.fmu._design_calls: the optimiser's seven FMI calls for one design, made from C.

Two references: an FMU of ctypes callbacks that records every call it receives (so the order,
the arguments and the stop at the first refusal are checked against what FMI and the driver's
Python path make, without an FMU), and the driver's Python path itself on the real FMU, which
the C path must match value for value and message for message (and both the in-process model).
"""
from __future__ import annotations

import ctypes
import json
import math
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from fmu_src.simulation import PEAK_OUTPUTS, Simulation
from optimize.fmu import driver as driver_module
from optimize.fmu.description import DEFAULT_OBJECTIVE, cycle_duration
from optimize.fmu.driver import EvaluationError, FMUDriver

design_calls = driver_module._design_calls  # noqa: SLF001 - the module under test
needs_module = pytest.mark.skipif(design_calls is None, reason="optimize.fmu._design_calls is not built here")
OMEGA = 159.0
NAMES = ("balancer_mass_1", "balancer_mass_2", "balancer_mass_3", "balancer_mass_4", "balancer_lead_angle_1",
         "balancer_lead_angle_2", "balancer_lead_angle_3", "balancer_lead_angle_4")


def test_the_module_is_built_where_a_compiler_is():
    """pip's build of optimize.fmu._design_calls is optional (no compiler: the driver's ctypes
    path, the same calls); on a machine with one, a failed build would silently cost every FMU
    evaluation about 8 us."""
    if not any(shutil.which(name) for name in ("cc", "gcc", "clang")):
        pytest.skip("no C compiler here")
    assert design_calls is not None, "optimize.fmu._design_calls was not built: see the output of `pip install -e .`"


# --- against an FMU of ctypes callbacks ---------------------------------------------------------------
class RecordingFMU:
    """Seven FMI 2.0 entry points as C function pointers (ctypes callbacks) that record each call
    and return the status ``statuses[name]`` (default fmi2OK); fmi2GetReal writes ``outputs``."""

    NAMES = ("fmi2Reset", "fmi2SetReal", "fmi2SetupExperiment", "fmi2EnterInitializationMode",
             "fmi2ExitInitializationMode", "fmi2DoStep", "fmi2GetReal")

    def __init__(self, outputs=(1.5,), statuses=None, log_at=None, messages=None):
        self.calls: list[tuple] = []
        self.statuses = statuses or {}
        self.outputs = list(outputs)
        self.log_at, self.messages = log_at, messages
        unsigned, double = ctypes.POINTER(ctypes.c_uint), ctypes.POINTER(ctypes.c_double)
        status, component, size = ctypes.c_int, ctypes.c_void_p, ctypes.c_size_t
        types = {
            "fmi2Reset": ctypes.CFUNCTYPE(status, component),
            "fmi2SetReal": ctypes.CFUNCTYPE(status, component, unsigned, size, double),
            "fmi2SetupExperiment": ctypes.CFUNCTYPE(status, component, ctypes.c_int, ctypes.c_double,
                                                    ctypes.c_double, ctypes.c_int, ctypes.c_double),
            "fmi2EnterInitializationMode": ctypes.CFUNCTYPE(status, component),
            "fmi2ExitInitializationMode": ctypes.CFUNCTYPE(status, component),
            "fmi2DoStep": ctypes.CFUNCTYPE(status, component, ctypes.c_double, ctypes.c_double, ctypes.c_int),
            "fmi2GetReal": ctypes.CFUNCTYPE(status, component, unsigned, size, double),
        }
        self.functions = [types[name](self._entry(name)) for name in self.NAMES]
        self.addresses = tuple(ctypes.cast(f, ctypes.c_void_p).value for f in self.functions)

    def _entry(self, name):
        def call(component, *arguments):
            if name in ("fmi2SetReal", "fmi2GetReal"):
                vrs, n, values = arguments
                if name == "fmi2GetReal":
                    for k in range(n):
                        values[k] = self.outputs[k]
                arguments = ([vrs[k] for k in range(n)], n, [values[k] for k in range(n)])
            self.calls.append((name, component, *arguments))
            if name == self.log_at:
                self.messages.append((3, "logStatusError", f"{name} refused by logging"))
            return self.statuses.get(name, 0)

        return call


def make_calls(fmu: RecordingFMU, fixed=(), room=9, outputs=1, messages=None):
    """A DesignCalls on arrays as the driver lays them out: the fixed Reals, then the design and speed."""
    n = len(fixed) + room
    set_references = (ctypes.c_uint * n)(*range(100, 100 + n))
    set_values = (ctypes.c_double * n)(*fixed)
    get_references = (ctypes.c_uint * outputs)(*range(200, 200 + outputs))
    get_values = (ctypes.c_double * outputs)()
    calls = design_calls.DesignCalls(fmu.addresses, 0xC0FFEE, set_references, set_values, len(fixed),
                                     get_references, get_values, messages if messages is not None else [], fmu)
    return calls, get_values


@needs_module
def test_the_seven_calls_are_fmis_sequence_with_the_drivers_arguments():
    fmu = RecordingFMU(outputs=(0.25, 4.0))
    calls, _ = make_calls(fmu, fixed=(7.0,), outputs=2)
    assert calls.evaluate(np.array([0.1, 0.2, 30.0]), 150.0, True, 0.0395) == [0.25, 4.0]
    c = 0xC0FFEE
    assert fmu.calls == [
        ("fmi2Reset", c),
        ("fmi2SetReal", c, [100, 101, 102, 103, 104], 5, [7.0, 0.1, 0.2, 30.0, 150.0]),  # fixed, design, speed
        ("fmi2SetupExperiment", c, 0, 0.0, 0.0, 0, 0.0),  # no tolerance, start 0, no stop time
        ("fmi2EnterInitializationMode", c),
        ("fmi2ExitInitializationMode", c),
        ("fmi2DoStep", c, 0.0, 0.0395, 1),
        ("fmi2GetReal", c, [200, 201], 2, [0.25, 4.0]),
    ]
    # a fresh instance is not reset; without a speed, the set ends with the design
    fmu.calls.clear()
    assert calls.evaluate([0.5, 0.6], None, False, 0.01) == [0.25, 4.0]
    assert [call[0] for call in fmu.calls] == list(RecordingFMU.NAMES[1:])
    assert fmu.calls[0][2:] == ([100, 101, 102], 3, [7.0, 0.5, 0.6])


@needs_module
@pytest.mark.parametrize("design", [np.array([0.1, 0.2]), [0.1, 0.2], (0.1, 0.2),
                                    np.array([0.1, 0.2], dtype=np.float32), np.array([[0.1, 0.2]])[0],
                                    np.array([0.1, 9.0, 0.2])[::2]],
                         ids=["float64", "list", "tuple", "float32", "row", "strided"])
def test_a_design_is_converted_as_ctypes_converts_it(design):
    """float64 vectors are copied; anything else is converted value by value as float() does."""
    fmu = RecordingFMU()
    calls, _ = make_calls(fmu)
    calls.evaluate(design, None, True, 0.01)
    assert fmu.calls[1][4] == [float(v) for v in design]
    with pytest.raises(TypeError):
        calls.evaluate(["a", "b"], None, True, 0.01)
    with pytest.raises(ValueError, match="the design has 10 values; this driver sets at most 9"):
        calls.evaluate(np.zeros(10), None, True, 0.01)
    with pytest.raises(ValueError, match="at most 8"):
        calls.evaluate(np.zeros(9), 150.0, True, 0.01)  # the speed needs the last place


@needs_module
@pytest.mark.parametrize("refusing", range(7))
@pytest.mark.parametrize("status", [2, 3, 4, 5, 17])  # (17: no FMI status, passed on as it is)
def test_the_first_call_worse_than_a_warning_stops_the_sequence_and_is_named(refusing, status):
    name = RecordingFMU.NAMES[refusing]
    warned = RecordingFMU.NAMES[(refusing + 3) % 7]
    fmu = RecordingFMU(statuses={name: status, warned: 1})  # fmi2Warning on another call: goes on
    calls, _ = make_calls(fmu)
    assert calls.evaluate([0.1], None, True, 0.01) == (refusing, status)
    assert [call[0] for call in fmu.calls] == list(RecordingFMU.NAMES[:refusing + 1])


@needs_module
def test_messages_after_initialisation_stop_before_the_step():
    """pythonfmu's stock binary refuses an initialisation by logging it and returning fmi2OK: the
    driver must see the messages before any step (driver._stock_binary_refusal)."""
    messages = []
    fmu = RecordingFMU(log_at="fmi2ExitInitializationMode", messages=messages)
    calls, _ = make_calls(fmu, messages=messages)
    assert calls.evaluate([0.1], None, True, 0.01) == design_calls.INITIALISED_WITH_MESSAGES
    assert fmu.calls[-1][0] == "fmi2ExitInitializationMode"


@needs_module
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_an_output_that_is_not_finite_is_reported_with_the_values_read(bad):
    fmu = RecordingFMU(outputs=(1.0, bad))
    calls, values = make_calls(fmu, outputs=2)
    assert calls.evaluate([0.1], None, True, 0.01) == design_calls.NOT_FINITE
    assert values[0] == 1.0 and (values[1] == bad or math.isnan(bad) and math.isnan(values[1]))


@needs_module
def test_arrays_that_do_not_match_are_refused_by_name():
    fmu = RecordingFMU()
    three, doubles = (ctypes.c_uint * 3)(), (ctypes.c_double * 3)()
    with pytest.raises(ValueError, match="set_values must be an array of 8-byte items"):
        design_calls.DesignCalls(fmu.addresses, 1, three, three, 0, three, doubles, [], None)
    with pytest.raises(ValueError, match="must match its value references"):
        design_calls.DesignCalls(fmu.addresses, 1, three, (ctypes.c_double * 2)(), 0, three, doubles, [], None)
    with pytest.raises(ValueError, match="fixed must be 0 to 3"):
        design_calls.DesignCalls(fmu.addresses, 1, three, doubles, 4, three, doubles, [], None)
    with pytest.raises(ValueError, match="entry_points must be 7 addresses"):
        design_calls.DesignCalls(fmu.addresses[:6], 1, three, doubles, 0, three, doubles, [], None)
    with pytest.raises(TypeError, match="messages must be a list"):
        design_calls.DesignCalls(fmu.addresses, 1, three, doubles, 0, three, doubles, (), None)


# --- the real FMU: the C path against the driver's Python path and the in-process model ----------------------
def evaluate_both(fmu_path, monkeypatch, run, **driver_options):
    """run(driver) with the calls from C, then with the module absent (the ctypes path)."""
    with FMUDriver(fmu_path, **driver_options) as driver:
        from_c = run(driver)
        used_c = any(driver._c_calls.values())  # noqa: SLF001
    with monkeypatch.context() as patch:
        patch.setattr(driver_module, "_design_calls", None)
        with FMUDriver(fmu_path, **driver_options) as driver:
            from_python = run(driver)
            assert not any(driver._c_calls.values())  # noqa: SLF001
    return from_c, from_python, used_c


def outcome(call, *arguments):
    try:
        return call(*arguments)
    except EvaluationError as error:
        return ("refused", error.message, error.status)


def in_process(design, omega=None, **fixed):
    simulation = Simulation({**fixed, **dict(zip(NAMES, map(float, design)))}, omega=omega or OMEGA)
    simulation.advance(cycle_duration(omega or OMEGA))
    return simulation.peaks()


@needs_module
def test_the_fmu_gives_the_python_paths_values_and_messages_through_the_c_path(fmu_path, monkeypatch):
    rng = np.random.default_rng(11)
    rows = np.column_stack([rng.uniform(0, 1, (24, 4)), rng.uniform(0, 360, (24, 4))])
    refused = rows[5].copy()
    refused[2] = -0.25  # balancer_mass_3 below its range: fmi2ExitInitializationMode refuses

    def run(driver):
        objective, every = driver.references([DEFAULT_OBJECTIVE]), driver.references(PEAK_OUTPUTS)
        results = []
        for k, row in enumerate(rows):
            design = [row, row.tolist(), row.astype(np.float32)][k % 3]
            omega = [None, 130.0][k % 2]
            results.append(outcome(driver.peak, design, cycle_duration(omega or OMEGA), omega,
                                   every if k % 4 == 0 else objective))
            if k == 7:
                results.append(outcome(driver.peak, refused, cycle_duration(OMEGA), None, objective))
        return results

    from_c, from_python, used_c = evaluate_both(fmu_path, monkeypatch, run)
    assert used_c and from_c == from_python
    assert from_c[8] == ("refused", "Initialisation failed: balancer_mass_3 = -0.25 kg is not allowed: a finite "
                         "number in [0, 1] kg (the instance cannot step until fmi2Reset)", 3)
    values = from_c[:8] + from_c[9:]
    for k, (row, got) in enumerate(zip(rows, values)):  # and the in-process model's doubles
        omega = [None, 130.0][k % 2]
        peaks = in_process(row.astype(np.float32) if k % 3 == 2 else row, omega)
        assert got == (peaks if k % 4 == 0 else [peaks[PEAK_OUTPUTS.index(DEFAULT_OBJECTIVE)]])


@needs_module
def test_fixed_parameters_go_with_the_design_or_take_the_python_path(fmu_path, monkeypatch):
    """--set Reals travel in the C path's one fmi2SetReal; a --set of another type needs calls of
    its own, so the driver keeps its Python path for it (the same values)."""
    row = np.array([0.3, 0.1, 0.7, 0.2, 10.0, 200.0, 95.0, 300.0])

    def run(driver):
        return driver.peak(row, cycle_duration(OMEGA), None, driver.references([DEFAULT_OBJECTIVE]))

    reals = {"engine_mass": 210.0, "mount_1_kz": 3.1e5}
    from_c, from_python, used_c = evaluate_both(fmu_path, monkeypatch, run, fixed=reals)
    expected = in_process(row, **reals)[PEAK_OUTPUTS.index(DEFAULT_OBJECTIVE)]
    assert used_c and from_c == from_python == [expected]
    other = {"side_force_model": 1}
    from_c, from_python, used_c = evaluate_both(fmu_path, monkeypatch, run, fixed=other)
    assert not used_c and from_c == from_python == [in_process(row, **other)[PEAK_OUTPUTS.index(DEFAULT_OBJECTIVE)]]


@needs_module
def test_a_discarded_instance_takes_its_calls_with_it(fmu_path):
    """After fmi2Fatal the driver frees the instance; the calls held its address, so they go too,
    and the next design runs on a new instance through new calls."""
    row = np.array([0.3, 0.1, 0.7, 0.2, 10.0, 200.0, 95.0, 300.0])
    with FMUDriver(fmu_path) as driver:
        references = driver.references([DEFAULT_OBJECTIVE])
        first = driver.peak(row, cycle_duration(OMEGA), None, references)
        before = driver._c_calls[tuple(references)]  # noqa: SLF001
        driver._discard_instance()  # noqa: SLF001 - what a fmi2Fatal does
        assert driver._c_calls == {}  # noqa: SLF001
        assert driver.peak(row, cycle_duration(OMEGA), None, references) == first  # (Python path: instantiates)
        assert driver.peak(row, cycle_duration(OMEGA), None, references) == first
        assert driver._c_calls[tuple(references)] is not before  # noqa: SLF001


STOCK_REFUSAL = """
import json, os, sys
import numpy as np
from optimize.fmu import driver as driver_module
from optimize.fmu.description import cycle_duration
from optimize.fmu.driver import EvaluationError, FMUDriver
results = []
for module in (driver_module._design_calls, None):
    driver_module._design_calls = module
    with FMUDriver(sys.argv[1]) as driver:
        references = driver.references(["peak_mount_displacement"])
        row = [0.3, 0.1, 0.7, 0.2, 10.0, 200.0, 95.0, 300.0]
        for design in (row, [-0.5] + row[1:], row):
            try:
                results.append(driver.peak(design, cycle_duration(159.0), None, references))
            except EvaluationError as error:
                results.append([error.message, error.status])
        results.append(any(driver._c_calls.values()))
print(json.dumps(results))
sys.stdout.flush()
os._exit(0)  # pythonfmu's binary can corrupt the heap in the exit handlers (docs/fmi-tools.md)
"""


@needs_module
@pytest.mark.slow
def test_pythonfmus_stock_binary_refuses_in_the_c_path_as_in_the_python_path(tmp_path):
    """Its slave logs a refused initialisation and returns fmi2OK (driver._stock_binary_refusal):
    the C path stops after initialisation and the driver reports the refusal there, as before."""
    from optimize.fmu.build import build

    stock = tmp_path / "EngineMount.fmu"
    build(stock, binary="stock")
    done = subprocess.run([sys.executable, "-c", STOCK_REFUSAL, str(stock)], capture_output=True, text=True,
                          timeout=300, env={**os.environ, "ENGINE_MOUNT_FMU_QUIET": "1"})
    assert done.returncode == 0, done.stderr
    results = json.loads(done.stdout)
    from_c, from_python = results[:4], results[4:]
    assert from_c[3] is True and from_python[3] is False
    assert from_c[:3] == from_python[:3]
    assert from_c[1] == ["Initialisation failed: balancer_mass_1 = -0.5 kg is not allowed: a finite number in "
                         "[0, 1] kg (the instance cannot step until fmi2Reset)", 3]
    assert from_c[0] == from_c[2] == [in_process([0.3, 0.1, 0.7, 0.2, 10.0, 200.0, 95.0, 300.0])[
        PEAK_OUTPUTS.index("peak_mount_displacement")]]


def test_the_ctypes_path_is_chosen_by_the_driver_and_gives_the_same_doubles(fmu_path):
    """FMUDriver(..., calls_from_c=False), the benchmarks' baseline, makes the calls through ctypes."""
    row = np.array([0.3, 0.1, 0.7, 0.2, 10.0, 200.0, 95.0, 300.0])
    with FMUDriver(fmu_path, calls_from_c=False) as by_ctypes, FMUDriver(fmu_path) as default:
        references = default.references(PEAK_OUTPUTS)
        got = [d.peak(row, cycle_duration(OMEGA), 140.0, references) for d in (by_ctypes, default)]
        assert not by_ctypes.calls_from_c and not any(by_ctypes._c_calls.values())  # noqa: SLF001
        assert default.calls_from_c == (design_calls is not None)
    assert got[0] == got[1] == in_process(row, 140.0)
