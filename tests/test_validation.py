"""Every parameter rule raises ParameterError naming the parameter, its value and what is allowed."""
from __future__ import annotations

import math

import pytest

from fmu_src import parameters as P
from fmu_src.parameters import ParameterError
from fmu_src.simulation import MODAL_OUTPUTS, Simulation

REALS = [s.name for s in P.PARAMETERS if s.kind is float]
POSITIVE = [s.name for s in P.PARAMETERS if s.kind is float and s.exclusive_minimum and s.minimum == 0.0]


def rejected(values, name, omega=P.OMEGA_START) -> ParameterError:
    with pytest.raises(ParameterError) as error:
        Simulation(values, omega=omega)
    assert error.value.name == name
    assert name in str(error.value)
    return error.value


@pytest.mark.parametrize("name", REALS)
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_values_are_rejected(name, bad):
    error = rejected({name: bad}, name)
    assert "finite" in error.allowed


@pytest.mark.parametrize("name", POSITIVE)
@pytest.mark.parametrize("bad", [0.0, -1.0])
def test_non_positive_masses_stiffnesses_lengths_inertias_are_rejected(name, bad):
    error = rejected({name: bad}, name)
    assert "> 0" in error.allowed or "(0, " in error.allowed


def test_the_positive_list_covers_the_physical_groups():
    for name in ("crank_mass", "rod_mass", "piston_mass", "engine_mass", "crank_radius", "rod_length",
                 "bore", "balancer_radius", "engine_Jxx", "engine_Jyy", "engine_Jzz", "mount_2_ky", "solver_step"):
        assert name in POSITIVE


@pytest.mark.parametrize("name, bad, fragment", [
    ("balancer_mass_3", 1.5, "[0, 1] kg"),
    ("balancer_mass_1", -0.1, "[0, 1] kg"),
    ("mount_1_cx", -5.0, ">= 0"),
    ("rod_rotating_fraction", 1.2, "[0, 1]"),
    ("firing_angle_2", 720.0, "[0, 720)"),
    ("compression_ratio", 1.0, "(1, 100]"),
    ("settle_time", -0.1, ">= 0"),
    ("gas_pressure_scale", -1.0, ">= 0"),
    ("start_in_steady_state", 3, "Boolean"),
    ("pressure_trace_file", 5, "string"),
    ("crank_mass", "heavy", "finite number"),
])
def test_range_and_kind_rules(name, bad, fragment):
    assert fragment in rejected({name: bad}, name).allowed


def test_crank_radius_must_be_below_rod_length():
    error = rejected({"crank_radius": 0.12}, "crank_radius")
    assert "rod_length = 0.12 m" in error.allowed


def test_collinear_mounts_make_a_singular_stiffness_matrix():
    collinear = {f"mount_{i}_{a}": v for i, p in enumerate([(0, 0, 0.3), (0, 0, 0.0), (0, 0, -0.3)], 1)
                 for a, v in zip("xyz", p)}
    error = rejected(collinear, "mount_{1..3}_x/_y/_z")
    assert "non-singular" in error.allowed


def test_firing_angles_must_sit_at_the_cylinders_top_dead_centre():
    error = rejected({"crank_phase_2": 180.0}, "firing_angle_2")  # paper firing angle 360 no longer a TDC
    assert "180 or 540" in error.allowed
    # the real in-line four is consistent
    Simulation({f"crank_phase_{i}": p for i, p in enumerate(P.INLINE_FOUR_CRANK_PHASES, 1)}
               | {f"firing_angle_{i}": a for i, a in enumerate(P.INLINE_FOUR_FIRING_ANGLES, 1)})


@pytest.mark.parametrize("bad", [0.0, -1e-4])
def test_solver_step_must_be_positive(bad):
    rejected({"solver_step": bad}, "solver_step")


def test_solver_step_must_resolve_the_fourth_engine_order():
    # 20 steps per period of 4 x 159 rad/s: at most 4.94e-4 s
    error = rejected({"solver_step": 6e-4}, "solver_step")
    assert "4.94e-04" in error.allowed or "0.000494" in error.allowed
    Simulation({"solver_step": 4.9e-4})


def test_solver_step_must_resolve_the_highest_natural_frequency():
    stiff = {f"mount_{i}_k{a}": 1e9 for i in (1, 2, 3) for a in "xyz"}
    error = rejected({**stiff, "solver_step": 4e-4}, "solver_step")
    assert "natural frequency" in error.allowed


def test_unknown_parameter_names_are_rejected():
    rejected({"ballancer_mass_1": 0.3}, "ballancer_mass_1")


@pytest.mark.parametrize("omega", [math.nan, math.inf, -1.0])
def test_bad_start_speed(omega):
    rejected({}, "omega", omega=omega)


@pytest.mark.parametrize("steady", [True, False])
def test_a_stopped_engine_is_valid_and_at_rest(steady):
    # omega = 0 is a stopped engine (model spec, "Speed"): no firing, no inertia force, the block
    # at rest on its mounts, whether or not the start is meant to be steady
    simulation = Simulation({"start_in_steady_state": steady, "gas_pressure_scale": 1.0}, omega=0.0)
    simulation.advance(0.01)
    simulation.advance(0.02, omega=0.0)
    assert simulation.peaks() == [0.0, 0.0, 0.0]
    # (the modes are properties of the block on its mounts, not motion)
    assert all(value == 0.0 for name, value in simulation.outputs().items()
               if name != "crank_angle" and name not in MODAL_OUTPUTS)
    assert simulation.outputs()["crank_angle"] == 0.0


def test_speed_input_checked_at_run_time():
    simulation = Simulation({})
    with pytest.raises(ParameterError) as error:
        simulation.advance(0.01, omega=-3.0)
    assert error.value.name == "omega"
    with pytest.raises(ParameterError) as error:
        simulation.advance(0.01, omega=1e5)
    assert error.value.name == "omega" and "at most" in error.value.allowed
    simulation.advance(0.01, omega=200.0)  # still usable afterwards
    assert simulation.time == 0.01


def test_messages_read_well():
    error = rejected({"balancer_mass_2": 2.0}, "balancer_mass_2")
    assert str(error) == "balancer_mass_2 = 2 kg is not allowed: a finite number in [0, 1] kg"
