"""Property tests: valid parameter sets never give NaN or inf; invalid ones always give the
clear error — in the in-process model and through the FMU."""
from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_fmu import Instance

from fmu_src import parameters as P
from fmu_src.parameters import ParameterError
from fmu_src.simulation import REAL_OUTPUT_NAMES, Simulation

finite = dict(allow_nan=False, allow_infinity=False)


def between(low, high):
    return st.floats(low, high, **finite)


@st.composite
def valid_parameters(draw):
    values = {
        "crank_mass": draw(between(1, 10)), "rod_mass": draw(between(0.3, 3)), "piston_mass": draw(between(0.3, 3)),
        "engine_mass": draw(between(50, 500)), "crank_radius": draw(between(0.02, 0.06)),
        "rod_length": draw(between(0.08, 0.25)), "balancer_radius": draw(between(0.05, 0.5)),
        "rod_rotating_fraction": draw(between(0, 1)), "bore": draw(between(0.04, 0.15)),
        "gas_pressure_scale": draw(between(0, 2)), "compression_ratio": draw(between(12, 22)),
        "polytropic_exponent": draw(between(1.2, 1.4)), "intake_pressure": draw(between(0.8e5, 3e5)),
        "crankcase_pressure": draw(between(0.8e5, 1.2e5)), "combustion_start": draw(between(-20, 0)),
        "combustion_duration": draw(between(20, 60)), "wiebe_efficiency": draw(between(3, 8)),
        "wiebe_form": draw(between(0, 3)), "combustion_pressure_ratio": draw(between(1, 4)),
        "exhaust_valve_opening": draw(between(100, 160)), "crank_angle_start": draw(between(0, 2 * math.pi)),
        "solver_step": draw(between(2e-5, 2e-4)), "settle_time": draw(between(0, 0.05)),
        "start_in_steady_state": draw(st.booleans()),
    }
    for axis in "xyz":
        values[f"engine_J{axis * 2}"] = draw(between(2, 40))
        for i in (1, 2, 3):
            values[f"mount_{i}_k{axis}"] = draw(between(1e4, 2e5))
            values[f"mount_{i}_c{axis}"] = draw(between(0, 1000))
            values[f"mount_{i}_{axis}"] = P.DEFAULTS[f"mount_{i}_{axis}"] + draw(between(-0.05, 0.05))
    for i in range(1, 5):
        values[f"cylinder_{i}_z"] = draw(between(-0.3, 0.3))
        values[f"balancer_{i}_z"] = draw(between(-0.3, 0.3))
        values[f"balancer_mass_{i}"] = draw(between(0, 1))
        values[f"balancer_lead_angle_{i}"] = draw(between(-1000, 1000))
    phases, firing = draw(st.sampled_from([(P.PAPER_CRANK_PHASES, P.PAPER_FIRING_ANGLES),
                                           (P.INLINE_FOUR_CRANK_PHASES, P.INLINE_FOUR_FIRING_ANGLES)]))
    values |= {f"crank_phase_{i}": p for i, p in enumerate(phases, 1)}
    values |= {f"firing_angle_{i}": a for i, a in enumerate(firing, 1)}
    return values


def invalid_value(spec, draw):
    if spec.kind is bool:
        return draw(st.sampled_from([2, -1, "yes", None]))
    if spec.kind is str:
        return draw(st.sampled_from([3.0, None, b"x"]))
    choices = [math.nan, math.inf, -math.inf]
    if spec.minimum is not None:
        choices.append(spec.minimum - draw(st.floats(1e-3, 1e6)) if not spec.exclusive_minimum else spec.minimum)
    if spec.maximum is not None:
        choices.append(spec.maximum + draw(st.floats(1e-3, 1e6)) if not spec.exclusive_maximum else spec.maximum)
    return draw(st.sampled_from(choices))


@st.composite
def invalid_parameters(draw, reals_only=False):
    values = draw(valid_parameters())
    names = [s.name for s in P.PARAMETERS if s.name != "pressure_trace_file" and (s.kind is float or not reals_only)]
    name = draw(st.sampled_from(names))
    values[name] = invalid_value(P.SPECS[name], draw)
    return name, values


omegas = between(50, 350)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(valid_parameters(), omegas)
def test_valid_parameters_never_give_nan_or_inf(values, omega):
    simulation = Simulation(values, omega=omega)
    simulation.advance(0.01)
    simulation.advance(0.0237, omega=omega * 1.1)
    outputs = simulation.outputs()
    assert all(math.isfinite(v) for v in outputs.values()), outputs


@settings(max_examples=150, deadline=None)
@given(invalid_parameters(), omegas)
def test_invalid_parameters_always_give_the_clear_error(case, omega):
    name, values = case
    with pytest.raises(ParameterError) as error:
        Simulation(values, omega=omega)
    assert error.value.name == name
    assert str(error.value).startswith(f"{name} = ")


@pytest.fixture(scope="module")
def instance(fmu_path):
    return Instance(fmu_path, name="properties")


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(values=valid_parameters(), omega=omegas)
def test_through_the_fmu_valid_sets_give_finite_outputs(instance, values, omega):
    instance.slave.reset()
    instance.messages.clear()
    instance.initialise(omega=omega, **values)
    row = instance.run([0.0137, 0.011])[-1]
    assert not instance.messages
    assert all(math.isfinite(row[n]) for n in REAL_OUTPUT_NAMES), row


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(case=invalid_parameters(reals_only=True))  # FMI itself types Booleans and Strings
def test_through_the_fmu_invalid_sets_are_refused_with_their_name(instance, case):
    name, values = case
    instance.slave.reset()
    instance.messages.clear()
    assert f"{name} = " in instance.refused_initialisation(**values)
