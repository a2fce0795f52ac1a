"""EngineMount in a system of FMUs (optimize/fmu/system/): SpeedProfile.fmu drives its omega.

The system runs in libcosim from an OspSystemStructure.xml and from an .ssp, and in fmpy.ssp,
which hands connected inputs to the FMU only with the first step (0 in that step). Each run's
peaks are compared with the FMU run alone through fmpy at the same speed: bit for bit the same,
which is what the FMU's rule for a speed that arrives with the first step (EngineMount.py,
``_speed_at_start``; docs/fmi-tools.md "EngineMount in a system") is for."""
from __future__ import annotations

import math
from types import SimpleNamespace

import pytest
from fmpy import simulate_fmu
from fmpy.ssp.simulation import simulate_ssp
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level

from optimize.fmu import system

pytestmark = pytest.mark.slow  # builds two FMUs with the C compiler

STOP = 0.16  # s: two engine cycles at 159 rad/s (one cycle is 0.079 s), 160 steps of 1 ms
log_output_level(CosimLogLevel.WARNING)


@pytest.fixture(scope="module")
def speed_fmu(tmp_path_factory):
    return system.build_speed_profile(tmp_path_factory.mktemp("speed") / "SpeedProfile.fmu")


def alone(fmu_path, omega, values=None):
    """The peaks of EngineMount alone in fmpy, omega given as a start value, same steps."""
    result = simulate_fmu(str(fmu_path), stop_time=STOP, step_size=system.STEP, output_interval=system.STEP,
                          start_values={"omega": omega, **(values or {})}, output=list(system.PEAKS))
    return {name: float(result[name][-1]) for name in system.PEAKS}


def fmpy_ssp(ssp, values=None):
    """fmpy.ssp's run of the .ssp. It ignores the SSD's ParameterBindings: values go in as its
    ``parameter_set`` ({"component.variable": value}), the way its API takes them."""
    parameters = [SimpleNamespace(name=name, value=value) for name, value in (values or {}).items()]
    result = simulate_ssp(str(ssp), stop_time=STOP, step_size=system.STEP,
                          parameter_set=SimpleNamespace(parameters=parameters) if parameters else None)
    return {name: float(result[f"{system.ENGINE}.{name}"][-1]) for name in system.PEAKS}


def test_the_speed_profile_is_constant_then_a_ramp_never_below_zero():
    assert system_profile(0.5, 100.0, -40.0, 1.0) == 100.0
    assert system_profile(2.0, 100.0, -40.0, 1.0) == 60.0
    assert system_profile(9.0, 100.0, -40.0, 1.0) == 0.0


def system_profile(*args):
    import importlib.util

    spec = importlib.util.spec_from_file_location("speed_profile_source", system.SOURCE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.profile(*args)


def test_the_system_in_libcosim_has_the_peaks_of_the_fmu_alone_at_that_speed(fmu_path, speed_fmu, tmp_path):
    reference = alone(fmu_path, 159.0)
    osp = system.write_osp(fmu_path, speed_fmu, tmp_path / "osp")
    ssp = system.write_ssp(fmu_path, speed_fmu, tmp_path / "EngineOnMounts.ssp", STOP)
    for structure in (osp, ssp):
        result = system.run_libcosim(structure, STOP)
        assert result["omega"] == 159.0
        assert {name: result[name] for name in system.PEAKS} == reference, structure.name
    # the steady-state peak, not a start-up transient: 3.30 mm of dynamic deflection
    assert reference["peak_dynamic_mount_displacement"] == pytest.approx(3.2996e-3, rel=1e-4)


def test_fmpy_ssp_gives_the_same_peaks_although_it_sets_the_speed_to_zero_in_the_first_step(fmu_path, speed_fmu,
                                                                                             tmp_path):
    ssp = system.write_ssp(fmu_path, speed_fmu, tmp_path / "EngineOnMounts.ssp", STOP)
    assert fmpy_ssp(ssp) == alone(fmu_path, 159.0)


def test_another_speed_and_design_through_parameter_bindings_and_initial_values(fmu_path, speed_fmu, tmp_path):
    design = {"balancer_mass_1": 0.45, "balancer_mass_4": 0.4, "balancer_lead_angle_1": 175.0}
    reference = alone(fmu_path, 120.0, design)
    assert not math.isclose(reference["peak_dynamic_mount_displacement"],
                            alone(fmu_path, 159.0, design)["peak_dynamic_mount_displacement"], rel_tol=1e-3)
    osp = system.write_osp(fmu_path, speed_fmu, tmp_path / "osp", engine_values=design, speed_values={"speed": 120.0})
    result = system.run_libcosim(osp, STOP)
    assert result["omega"] == 120.0
    assert {name: result[name] for name in system.PEAKS} == reference
    ssp = system.write_ssp(fmu_path, speed_fmu, tmp_path / "EngineOnMounts.ssp", STOP, engine_values=design,
                           speed_values={"speed": 120.0})
    result = system.run_libcosim(ssp, STOP)  # libcosim applies the SSD's inline parameter bindings
    assert {name: result[name] for name in system.PEAKS} == reference
    values = {f"{system.ENGINE}.{name}": value for name, value in design.items()} | {f"{system.SPEED}.speed": 120.0}
    assert fmpy_ssp(ssp, values) == reference


def test_the_speed_fmu_refuses_a_negative_speed_with_a_message(speed_fmu):
    messages = []
    with pytest.raises(Exception, match="fmi2ExitInitializationMode failed with status 3"):
        simulate_fmu(str(speed_fmu), stop_time=0.01, step_size=0.001, start_values={"speed": -1.0},
                     logger=lambda *args: messages.append(args[-1].decode()))
    assert any("speed = -1.0 rad/s is not allowed: a speed >= 0 rad/s" in m for m in messages), messages
