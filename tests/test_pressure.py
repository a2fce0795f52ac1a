"""Gas-pressure cycle: documented peak, closed-form limits, measured-trace round trip."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from fmu_src.model import model_for
from fmu_src.parameters import ParameterError
from fmu_src.pressure import BuiltinPressureCycle, load_pressure_trace, write_pressure_trace
from fmu_src.simulation import peak_mount_displacement

# Documented in docs/model.md ("Gas pressure") and shown in docs/figures/pressure.png.
DOCUMENTED_PEAK_MPA = 7.413
DOCUMENTED_PEAK_ANGLE_DEG = 11.46


def builtin(**overrides) -> BuiltinPressureCycle:
    return model_for(overrides).excitation.pressure


def test_default_peak_value_and_angle_as_documented():
    cycle = builtin()
    found = minimize_scalar(lambda psi: -cycle.gauge(psi), bounds=(0.0, 40.0), method="bounded",
                            options={"xatol": 1e-6})
    assert -found.fun / 1e6 == pytest.approx(DOCUMENTED_PEAK_MPA, abs=0.001)
    assert found.x == pytest.approx(DOCUMENTED_PEAK_ANGLE_DEG, abs=0.01)
    dense = np.linspace(0.0, 720.0, 720_001)
    assert cycle.gauge(dense).max() <= -found.fun + 1.0  # global: nothing higher anywhere else


def test_motored_cycle_is_the_polytrope():
    # Without combustion the pressure at TDC is p_ivc * CR^n and at BDC it is p_ivc.
    cycle = builtin(combustion_pressure_ratio=1.0)
    p_ivc, cr, n, p_cc = 1.0e5, 17.0, 1.35, 1.0e5
    assert cycle.gauge(0.0) == pytest.approx(p_ivc * cr ** n - p_cc, rel=1e-12)
    assert cycle.gauge(720.0) == pytest.approx(p_ivc * cr ** n - p_cc, rel=1e-12)
    for bdc in (180.0, 540.0):
        assert cycle.gauge(bdc) == pytest.approx(0.0, abs=1e-6)
    # gas exchange strokes sit at intake pressure
    assert np.allclose(cycle.gauge(np.linspace(181.0, 539.0, 50)), 0.0, atol=1e-9)
    # hand-computed slider-crank volume at 90 deg: travel r + rod - sqrt(rod^2 - r^2)
    r, rod = 0.03, 0.12
    travel = r + rod - math.sqrt(rod * rod - r * r)
    ratio = 1 + (cr - 1) * travel / (2 * r)
    assert cycle.gauge(90.0) == pytest.approx(p_ivc * (cr / ratio) ** n - p_cc, rel=1e-12)


def test_cycle_is_continuous_everywhere():
    cycle = builtin()
    psi = np.linspace(0.0, 720.0, 2_000_001)
    jumps = np.abs(np.diff(cycle.gauge(psi)))
    assert jumps.max() < 2e3  # Pa per 3.6e-4 deg: no step anywhere (valve events included)


def test_measured_trace_round_trips(tmp_path):
    cycle = builtin()
    angles = np.arange(0.0, 720.0, 0.5)
    pressures = cycle.gauge(angles)
    path = tmp_path / "trace.csv"
    write_pressure_trace(path, angles, pressures)
    trace = load_pressure_trace(path)
    assert np.array_equal(trace.gauge(angles), pressures)  # exact at the samples
    midpoints = angles + 0.25
    assert np.allclose(trace.gauge(midpoints), 0.5 * (pressures + np.roll(pressures, -1)), rtol=0, atol=1e-6)
    assert trace.gauge(720.0 + 10.0) == trace.gauge(10.0)  # periodic
    # the model driven by the trace gives the built-in cycle's answer to interpolation accuracy
    with_trace = peak_mount_displacement({"pressure_trace_file": str(path)})
    assert with_trace == pytest.approx(peak_mount_displacement({}), rel=2e-3)


@pytest.mark.parametrize("content, fragment", [
    (None, "readable CSV"),
    ("angle,p\n0,1\n10,2\n", "at least 8 rows"),
    ("".join(f"{a},{a}\n" for a in range(10, 100, 10)), "from 0 to at most 720"),
    ("".join(f"{a},{a}\n" for a in [0, 10, 5, 20, 30, 40, 50, 60, 70]), "strictly increasing"),
    ("".join(f"{a},{a}\n" for a in range(0, 90, 10)) + "720,5\n", "repeating the pressure at 0"),
    ("0,1\n10,x\n", "two numeric columns"),
    ("".join(f"{a},nan\n" for a in range(0, 90, 10)), "finite numbers"),
])
def test_bad_trace_is_rejected_with_the_parameter_named(tmp_path, content, fragment):
    path = tmp_path / "bad.csv"
    if content is not None:
        path.write_text(content)
    with pytest.raises(ParameterError) as error:
        model_for({"pressure_trace_file": str(path)})
    assert error.value.name == "pressure_trace_file"
    assert fragment in str(error.value)
    assert str(path) in str(error.value)
