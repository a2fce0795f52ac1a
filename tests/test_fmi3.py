"""The FMI 3.0 twin (engine-mount build-fmu --fmi-version 3): EngineMount3.fmu has the same slave,
bridge and physics as EngineMount.fmu behind FMI 3.0 entry points (fmu_src/native/loader3.c), so
it must declare the same variables and give the same numbers, bit for bit."""
from __future__ import annotations

import math
import subprocess
import sys
import textwrap

import fmpy
import pytest
from fmpy.validation import validate_fmu

from optimize.cli import main

pytestmark = pytest.mark.slow  # builds an FMU with the C compiler

CYCLE = 4.0 * math.pi / 159.0
PEAKS = ["peak_mount_displacement", "peak_dynamic_mount_displacement", "peak_dynamic_mount_force"]
DESIGNS = {  # the default experiment, and three changed designs
    "default": {},
    "paper's optimum region": {"balancer_mass_1": 0.45, "balancer_mass_2": 0.42, "balancer_mass_3": 0.42,
                               "balancer_mass_4": 0.45, "balancer_lead_angle_1": 175.0,
                               "balancer_lead_angle_4": 178.0},
    "one disc": {"balancer_mass_2": 0.8, "balancer_lead_angle_2": 90.0},
    "in-line four, damped, slower": {"crank_phase_2": 180.0, "crank_phase_3": 180.0, "firing_angle_2": 540.0,
                                     "firing_angle_3": 180.0, "firing_angle_4": 360.0, "side_force_model": 1,
                                     "mount_1_cx": 300.0, "omega": 120.0},
}


@pytest.fixture(scope="module")
def fmu3(tmp_path_factory):
    path = tmp_path_factory.mktemp("fmi3") / "EngineMount3.fmu"
    assert main(["build-fmu", "--fmi-version", "3", "--output", str(path)]) == 0
    return path


def test_the_fmi3_build_validates(fmu3):
    assert validate_fmu(str(fmu3)) == []
    assert fmpy.read_model_description(str(fmu3)).fmiVersion == "3.0"


def test_the_same_variables_units_ranges_and_start_values(fmu_path, fmu3):
    def table(description):
        return {v.name: (v.valueReference, v.causality, v.variability if v.type in ("Real", "Float64") else None,
                         v.unit or (v.declaredType.unit if v.declaredType else None), v.min, v.max, v.start,
                         v.description) for v in description.modelVariables
                if v.causality != "independent" and not v.dimensions}

    two, three = fmpy.read_model_description(str(fmu_path)), fmpy.read_model_description(str(fmu3))
    assert table(three) == table(two)
    kinds = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}
    assert {v.name: kinds[v.type] for v in two.modelVariables} == {
        v.name: v.type for v in three.modelVariables if v.causality != "independent" and not v.dimensions}
    assert [v.name for v in three.modelVariables if v.causality == "independent"] == ["time"]
    assert three.coSimulation.modelIdentifier == "EngineMount"
    assert three.guid == two.guid  # the instantiation token


@pytest.mark.parametrize("design", list(DESIGNS))
def test_fmpy_gives_the_fmi2_builds_peaks_exactly(fmu_path, fmu3, design):
    results = [fmpy.simulate_fmu(str(path), stop_time=CYCLE, step_size=CYCLE / 80, output=PEAKS,
                                 start_values=DESIGNS[design]) for path in (fmu_path, fmu3)]
    assert len(results[0]) == len(results[1]) == 81
    for name in PEAKS:
        assert results[0][name].tolist() == results[1][name].tolist(), name
    assert results[1][PEAKS[1]][-1] > 0.0


def fmpy_fmi2_rows(fmu, values, step, steps):
    """fmpy's FMU2Slave on the FMI 2.0 build with the C host's calls: ``values`` set before
    initialisation, then ``steps`` steps of ``step`` (the time summed as the host sums it); the
    peaks after initialisation and after every step."""
    from fmpy.fmi2 import FMU2Slave

    description = fmpy.read_model_description(str(fmu))
    variables = {v.name: v for v in description.modelVariables}
    slave = FMU2Slave(guid=description.guid, unzipDirectory=fmpy.extract(str(fmu)), modelIdentifier="EngineMount",
                      instanceName="fmi2")
    slave.instantiate()
    for name, value in values.items():
        setter = {"Real": slave.setReal, "Integer": slave.setInteger, "Boolean": slave.setBoolean}
        setter[variables[name].type]([variables[name].valueReference], [value])
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    references = [variables[name].valueReference for name in PEAKS]
    time, rows = 0.0, []
    for k in range(steps + 1):
        if k:
            slave.doStep(time, step)
            time += step
        rows.append({"time": time, **dict(zip(PEAKS, slave.getReal(references)))})
    slave.terminate()
    slave.freeInstance()
    return rows


@pytest.fixture(scope="module")
def host3(tmp_path_factory):
    """optimize/fmu/c_host/host.c compiled as an FMI 3.0 master (-DHOST_FMI_VERSION=3)."""
    from optimize.fmu import native_host

    if native_host.find_compiler() is None:
        pytest.skip("no C compiler")
    return native_host.compile(output=tmp_path_factory.mktemp("c_host3") / "host3", fmi_version=3)


def test_an_fmi3_c_host_gives_the_fmi2_builds_peaks_through_fmpy_exactly(fmu_path, fmu3, host3, tmp_path):
    """The C host as an FMI 3.0 master, in a process without Python (PATH only), on EngineMount3.fmu:
    every output row of the default experiment and of three changed designs equals fmpy's on the
    FMI 2.0 build, to the last bit."""
    from optimize.fmu import native_host

    extracted = native_host.extract(fmu3, tmp_path / "EngineMount3")
    assert extracted.fmi_version == "3.0" and extracted.own_binary
    for design, values in DESIGNS.items():
        expected = fmpy_fmi2_rows(fmu_path, values, CYCLE / 80, 80)
        result = native_host.run(host3, extracted, step=CYCLE / 80, steps=80, outputs=PEAKS, values=values)
        assert result.returncode == 0, (design, result.stderr)
        assert result.stderr == "", design
        assert len(result.rows) == len(expected) == 81
        assert result.rows == expected, design
        assert result.rows[-1][PEAKS[1]] > 0.0


def test_the_fmi3_c_host_reloads_and_resets_to_the_same_numbers(fmu3, host3, tmp_path):
    """A second run after unloading the library, and a second run of the same instance after
    fmi3Reset, give the first run's rows (a Boolean and an Integer set through the FMI 3.0 setters)."""
    from optimize.fmu import native_host

    extracted = native_host.extract(fmu3, tmp_path / "EngineMount3")
    values = {"start_in_steady_state": False, "side_force_model": 1, "balancer_mass_2": 0.3}
    for reuse in (False, True):
        result = native_host.run(host3, extracted, step=0.001, steps=12, outputs=PEAKS, values=values, runs=2,
                                 reuse=reuse)
        assert result.returncode == 0, result.stderr
        assert len(result.runs) == 2 and result.runs[0] == result.runs[1]
        assert result.runs[0][-1][PEAKS[0]] > 0.0
    steady = native_host.run(host3, extracted, step=0.001, steps=12, outputs=PEAKS,
                             values={**values, "start_in_steady_state": True})
    assert steady.rows != result.runs[0]  # the Boolean reached the model


def test_the_fmi3_c_host_reports_a_refusal_in_fmi3_terms(fmu3, host3, tmp_path):
    from optimize.fmu import native_host

    extracted = native_host.extract(fmu3, tmp_path / "EngineMount3")
    result = native_host.run(host3, extracted, step=0.001, steps=3, outputs=PEAKS, values={"engine_mass": -5.0})
    assert result.returncode == 5, result.stderr
    assert result.stderr.splitlines()[-2:] == ["host: fmi3ExitInitializationMode returned fmi3Error",
                                               "host: run 1 failed (exit status 5)"]
    assert ("[fmi3Error] host (logStatusError): Initialisation failed: engine_mass = -5 kg is not allowed"
            in result.stderr)


def test_a_bad_value_is_fmi3error_with_the_reason(fmu3):
    messages = []
    with pytest.raises(fmpy.fmi1.FMICallException) as failure:
        fmpy.simulate_fmu(str(fmu3), stop_time=CYCLE, start_values={"engine_mass": -5.0},
                          logger=lambda environment, status, category, message: messages.append((status, message)))
    assert failure.value.status == 3  # fmi3Error, not fmi3Fatal
    assert "fmi3ExitInitializationMode" in str(failure.value)
    assert (3, b"Initialisation failed: engine_mass = -5 kg is not allowed: a finite number > 0 kg (the instance "
               b"cannot step until fmi3Reset)") in messages


def test_model_exchange_and_unsupported_calls_refuse_with_a_reason(fmu3):
    from fmpy.fmi3 import FMU3Slave

    description = fmpy.read_model_description(str(fmu3))
    directory = fmpy.extract(str(fmu3))
    peak = [next(v.valueReference for v in description.modelVariables if v.name == PEAKS[1])]
    messages = []
    slave = FMU3Slave(guid=description.guid, unzipDirectory=directory, modelIdentifier="EngineMount",
                      instanceName="fmi3")
    slave.instantiate(logMessage=lambda environment, status, category, message: messages.append(message.decode()))
    with pytest.raises(fmpy.fmi1.FMICallException):
        slave.getFloat32([0])
    assert messages[-1] == "fmi3GetFloat32 (no variable of this type) is not supported by EngineMount"
    with pytest.raises(fmpy.fmi1.FMICallException):
        slave.setFloat64([0, 1], [0.4])
    assert messages[-1] == ("fmi3SetFloat64: 1 values for 2 value references that take 2 (an array takes one "
                            "value per element)")
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    state = slave.getFMUState()
    slave.doStep(0.0, CYCLE)
    after = slave.getFloat64(peak)
    assert after[0] > 0.0
    slave.setFMUState(state)
    slave.doStep(0.0, CYCLE)
    assert slave.getFloat64(peak) == after  # the saved state, restored, steps the same
    slave.freeFMUState(state)
    slave.terminate()
    slave.freeInstance()


def test_a_host_that_exits_without_freeing_the_instance_exits_cleanly(fmu3):
    script = textwrap.dedent(f"""
        import fmpy
        from fmpy.fmi3 import FMU3Slave
        description = fmpy.read_model_description({str(fmu3)!r})
        slave = FMU3Slave(guid=description.guid, unzipDirectory=fmpy.extract({str(fmu3)!r}),
                          modelIdentifier="EngineMount", instanceName="exit")
        slave.instantiate()
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        slave.doStep(0.0, 0.01)
        print("stepped")
    """)
    for _ in range(3):
        result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
        assert (result.returncode, result.stdout) == (0, "stepped\n"), result.stderr


def test_the_tools_driver_runs_the_fmi3_build_with_the_fmi2_builds_numbers(fmu_path, fmu3):
    from optimize.fmu.driver import FMUDriver

    results = []
    for path in (fmu_path, fmu3):
        with FMUDriver(path, fixed={"side_force_model": "1"}) as driver:
            assert driver.interface.design.names[:2] == ("balancer_mass_1", "balancer_mass_2")
            references = driver.references(PEAKS)
            peaks = [driver.peak([0.1 * k, 0.4, 0.3, 0.2, 10.0 * k, 90.0, 180.0, 270.0], CYCLE, 150.0, references)
                     for k in range(4)]
            rows = driver.run(CYCLE / 80, 80, PEAKS, values={"balancer_mass_3": 0.5}, speeds=[150.0] * 80)
            results.append((peaks, rows))
    assert results[0] == results[1]
    assert results[1][0][0][1] > 0.0


def test_the_repository_entry_point_writes_dist_enginemount3(tmp_path):
    """python build_fmu.py --fmi-version 3 (a copy of the script, so the checkout's dist/ is not touched)."""
    import os
    from pathlib import Path

    repository = Path(__file__).resolve().parent.parent
    script = tmp_path / "build_fmu.py"
    script.write_text((repository / "build_fmu.py").read_text())
    result = subprocess.run([sys.executable, str(script), "--fmi-version", "3"], capture_output=True, text=True,
                            timeout=300, env={**os.environ, "PYTHONPATH": str(repository)})
    assert result.returncode == 0, result.stderr
    assert not (tmp_path / "dist" / "EngineMount.fmu").exists()
    assert validate_fmu(str(tmp_path / "dist" / "EngineMount3.fmu")) == []


# --- FMI 3.0 arrays of the mount vectors -----------------------------------------------------------
ARRAYS = {  # array: the scalar of mount i and axis a, row-major [mount, axis]
    "mount_position": "mount_{i}_{a}", "mount_stiffness": "mount_{i}_k{a}", "mount_damping": "mount_{i}_c{a}",
    "mount_displacement": "mount_{i}_displacement_{a}", "mount_force": "mount_{i}_force_{a}",
    "mount_dynamic_displacement": "mount_{i}_dynamic_displacement_{a}",
}


def elements(array):
    return [ARRAYS[array].format(i=i, a=a) for i in (1, 2, 3) for a in "xyz"]


def fmi3_slave(fmu3, messages=None):
    from fmpy.fmi3 import FMU3Slave

    description = fmpy.read_model_description(str(fmu3))
    slave = FMU3Slave(guid=description.guid, unzipDirectory=fmpy.extract(str(fmu3)), modelIdentifier="EngineMount",
                      instanceName="arrays")
    sink = [] if messages is None else messages
    slave.instantiate(logMessage=lambda environment, status, category, message: sink.append(message.decode()))
    return slave, {v.name: v for v in description.modelVariables}


def test_the_arrays_are_declared_after_the_scalars_with_the_scalars_attributes(fmu3):
    variables = {v.name: v for v in fmpy.read_model_description(str(fmu3)).modelVariables}
    time = variables["time"].valueReference
    assert time == max(v.valueReference for v in variables.values() if not v.dimensions and v.name != "time") + 1
    assert sorted(variables[a].valueReference for a in ARRAYS) == list(range(time + 1, time + 1 + len(ARRAYS)))
    for array in ARRAYS:
        v, first = variables[array], variables[elements(array)[0]]
        assert [int(d.start) for d in v.dimensions] == [3, 3], array
        assert (v.type, v.causality, v.variability, v.unit, v.min, v.max) == (
            "Float64", first.causality, first.variability, first.unit, first.min, first.max), array
        if v.causality == "parameter":
            assert v.start.split() == [variables[name].start for name in elements(array)], array
    outputs = fmpy.read_model_description(str(fmu3)).outputs
    assert {variables[a].valueReference for a in ("mount_displacement", "mount_force",
                                                  "mount_dynamic_displacement")} <= {u.variable.valueReference
                                                                                    for u in outputs}


def test_fmpy_reads_every_array_as_its_scalars_exactly_and_mixed_calls_count_values(fmu3):
    slave, v = fmi3_slave(fmu3)
    slave.setFloat64([v["mount_1_cy"].valueReference, v["omega"].valueReference], [250.0, 140.0])
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    time = 0.0
    for _ in range(7):
        slave.doStep(time, 0.001)
        time += 0.001
    for array in ARRAYS:
        scalars = slave.getFloat64([v[name].valueReference for name in elements(array)])
        assert slave.getFloat64([v[array].valueReference], 9) == scalars, array
    assert any(x != 0.0 for x in slave.getFloat64([v["mount_force"].valueReference], 9))
    assert slave.getFloat64([v["mount_damping"].valueReference], 9)[1] == 250.0  # [1, y]
    # arrays, scalars and time in one call: nValues counts every element
    mixed = [v["peak_mount_displacement"].valueReference, v["mount_displacement"].valueReference,
             v["time"].valueReference, v["mount_force"].valueReference, v["omega"].valueReference]
    got = slave.getFloat64(mixed, 1 + 9 + 1 + 9 + 1)
    expected = (slave.getFloat64([mixed[0]]) + slave.getFloat64([mixed[1]], 9) + [time]
                + slave.getFloat64([mixed[3]], 9) + [140.0])
    assert got == expected
    slave.terminate()
    slave.freeInstance()


def run_peaks(fmu3, calls):
    """The peaks after one engine cycle of 80 steps, with ``calls`` (value references, values) set
    by fmi3SetFloat64 before initialisation."""
    slave, v = fmi3_slave(fmu3)
    for names, values in calls:
        references = [v[name].valueReference for name in names]
        slave.setFloat64(references, values)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    time = 0.0
    for _ in range(80):
        slave.doStep(time, CYCLE / 80)
        time += CYCLE / 80
    stiffness = slave.getFloat64([v["mount_stiffness"].valueReference], 9)
    peaks = slave.getFloat64([v[name].valueReference for name in PEAKS])
    slave.terminate()
    slave.freeInstance()
    return stiffness, peaks


def test_setting_mount_stiffness_as_an_array_gives_the_peaks_of_the_nine_scalars(fmu3):
    stiffness = [41000.0, 70000.0, 30000.0, 26000.0, 90000.0, 33000.0, 31000.0, 82000.0, 40000.0]
    as_array = run_peaks(fmu3, [(["mount_stiffness"], stiffness)])
    as_scalars = run_peaks(fmu3, [(elements("mount_stiffness"), stiffness)])
    default = run_peaks(fmu3, [])
    assert as_array == as_scalars
    assert as_array[0] == stiffness
    assert as_array[1] != default[1]  # the stiffness acts


def test_an_array_and_one_of_its_elements_in_one_step_the_last_write_wins(fmu3):
    stiffness = [41000.0, 70000.0, 30000.0, 26000.0, 90000.0, 33000.0, 31000.0, 82000.0, 40000.0]
    changed = stiffness[:4] + [60000.0] + stiffness[5:]  # [2, y]: mount_2_ky
    expected = run_peaks(fmu3, [(elements("mount_stiffness"), changed)])
    # in one call, the element after the array; in two calls, the scalar after the array
    assert run_peaks(fmu3, [(["mount_stiffness", "mount_2_ky"], stiffness + [60000.0])]) == expected
    assert run_peaks(fmu3, [(["mount_stiffness"], stiffness), (["mount_2_ky"], [60000.0])]) == expected
    # the array after the element: the array's value wins
    assert run_peaks(fmu3, [(["mount_2_ky", "mount_stiffness"], [60000.0] + stiffness)]) == run_peaks(
        fmu3, [(elements("mount_stiffness"), stiffness)])


def test_array_calls_refuse_with_the_reason(fmu3):
    messages = []
    slave, v = fmi3_slave(fmu3, messages)
    stiffness = v["mount_stiffness"].valueReference
    for call, message in [
        (lambda: slave.getFloat64([stiffness], 3),
         "fmi3GetFloat64: 3 values for 1 value references that take 9 (an array takes one value per element)"),
        (lambda: slave.setFloat64([v["time"].valueReference], [1.0]),
         f"fmi3SetFloat64: time (value reference {v['time'].valueReference}) is the independent variable and "
         "cannot be set; no value of this call was set"),
        (lambda: slave.getInt32([stiffness]), f"fmi3GetInt32: value reference {stiffness} (mount_stiffness) is a "
                                              "Float64 variable"),
        (lambda: slave.getFloat64([stiffness + 100]), f"fmi3GetFloat64: value reference {stiffness + 100} is not a "
                                                      f"variable of EngineMount (it has 0 to {stiffness + 4})"),
    ]:
        with pytest.raises(fmpy.fmi1.FMICallException) as failure:
            call()
        assert failure.value.status == 3
        assert messages[-1] == message
    # an invalid element is refused by the model, which names the element's scalar
    slave.setFloat64([stiffness], [35000.0] * 4 + [-1.0] + [35000.0] * 4)
    slave.enterInitializationMode()
    with pytest.raises(fmpy.fmi1.FMICallException):
        slave.exitInitializationMode()
    assert messages[-1].startswith("Initialisation failed: mount_2_ky = -1 N/m is not allowed")
    slave.freeInstance()


def test_the_independent_variable_reads_the_fmus_time(fmu3):
    slave, v = fmi3_slave(fmu3)
    slave.enterInitializationMode(startTime=0.25)
    slave.exitInitializationMode()
    time = [v["time"].valueReference]
    assert slave.getFloat64(time) == [0.25]
    slave.doStep(0.25, 0.002)
    assert slave.getFloat64(time) == [0.252]
    slave.terminate()
    slave.freeInstance()


def test_a_host_that_reads_an_array_as_one_value_gets_the_scalars_nan_and_a_warning(fmu3):
    """fmi4c (ecos 0.7) ignores dimensions: nValues == nValueReferences with arrays among them. The
    scalars of the call keep their values (ecos reads every variable in one call and ignores the
    status), each array's place is NaN, the status fmi3Warning, the reason said once."""
    messages = []
    slave, v = fmi3_slave(fmu3, messages)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    slave.doStep(0.0, 0.001)
    references = [v["peak_mount_displacement"].valueReference, v["mount_force"].valueReference,
                  v["time"].valueReference, v["mount_1_force_x"].valueReference, v["mount_stiffness"].valueReference]
    from fmpy.fmi3 import fmi3Float64, fmi3ValueReference

    status = slave.dll.fmi3GetFloat64  # the status itself (fmpy raises only above fmi3Warning)
    values = (fmi3Float64 * 5)()
    assert status(slave.component, (fmi3ValueReference * 5)(*references), 5, values, 5) == 1  # fmi3Warning
    peak, force_x = slave.getFloat64([references[0], references[3]])
    assert values[0] == peak and values[2] == 0.001 and values[3] == force_x and force_x != 0.0
    assert math.isnan(values[1]) and math.isnan(values[4])
    assert status(slave.component, (fmi3ValueReference * 5)(*references), 5, values, 5) == 1
    said = [m for m in messages if "one value per value reference" in m]
    assert said == [
        "fmi3GetFloat64 was called with one value per value reference, also for arrays (mount_force has 9 "
        "elements): the arrays' places get NaN, the scalars their values. FMI 3.0 counts nValues over the "
        "elements; a host that cannot read arrays can read their scalar elements (said once per instance)"]
    # a setter cannot guess nine values from one
    with pytest.raises(fmpy.fmi1.FMICallException):
        slave.setFloat64([v["mount_damping"].valueReference], [1.0])
    slave.terminate()
    slave.freeInstance()


def test_the_fmi3_builds_messages_name_the_fmi3_calls(fmu3):
    """The slave and the bridge are FMI 2.0 code; what an FMI 3.0 master reads names its own calls
    (the FMI 2.0 build's messages are asserted unchanged in tests/test_native_fmu.py and
    tests/test_fmu.py)."""
    messages = []
    slave, v = fmi3_slave(fmu3, messages)
    mass = v["engine_mass"].valueReference
    for call, message in [
        (lambda: slave.setBoolean([mass], [True]),
         f"value reference {mass} is not a Boolean variable of EngineMount; value True ignored"),
        (lambda: slave.setInt32([mass], [3]),
         f"value reference {mass} is not an Int32 variable of EngineMount; value 3 ignored"),
    ]:
        with pytest.raises(fmpy.fmi1.FMICallException):
            call()
        assert messages[-1] == message
        slave.reset()
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    with pytest.raises(fmpy.fmi1.FMICallException):
        slave.setFloat64([mass], [300.0])
    assert messages[-1] == ("engine_mass is a fixed parameter: set it before initialisation or after fmi3Reset; "
                            "value 300.0 ignored")
    slave.reset()
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    slave.setFloat64([v["omega"].valueReference], [-10.0])
    with pytest.raises(fmpy.fmi1.FMICallException):
        slave.doStep(0.0, 0.001)
    with pytest.raises(fmpy.fmi1.FMICallException):
        slave.doStep(0.0, 0.001)
    assert messages[-1] == ("fmi3DoStep is not allowed after fmi3DoStep returned fmi3Error: call fmi3Reset (or "
                            "fmi3SetFMUState with a state saved before)")
    with pytest.raises(fmpy.fmi1.FMICallException):
        slave.setFMUState(None)
    assert messages[-1] == "fmi3SetFMUState: not an FMUState of this FMU (NULL, freed or foreign)"
    assert not any("fmi2" in message for message in messages), messages
    slave.reset()
    slave.freeInstance()
