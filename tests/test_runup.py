"""Run-ups through fmpy's time-varying input: the FMU against the in-process
model stepping the same held speeds, a start from a stopped engine, and a slow ramp against the
steady-state sweep."""
from __future__ import annotations

import numpy as np
import pytest

from fmu_src.model import model_for
from fmu_src.simulation import MODAL_OUTPUTS, OUTPUT_NAMES, PEAK_OUTPUTS, Simulation
from optimize.runup import (
    DYNAMIC_OUTPUTS,
    communication_points,
    cycle_envelope,
    held_speeds,
    mount_norms,
    simulate_runup,
    speed_profile,
)
from optimize.sweep import run_sweep

UNBALANCED = (0.0, 0.0, 0.0, 0.0, 180.0, 180.0, 180.0, 180.0)  # all balancer masses 0


def in_process(profile, step, stop_time, fixed=None) -> dict[str, np.ndarray]:
    """The run-up on the in-process model: advance(t_n+1, omega_n) with fmpy's communication
    points and held speeds."""
    times = communication_points(stop_time, step)
    omega = held_speeds(profile, times)
    simulation = Simulation(dict(fixed or {}), omega=float(omega[0]))
    rows = [simulation.output_values()]
    for n in range(len(times) - 1):
        simulation.advance(float(times[n + 1]), float(omega[n]))
        rows.append(simulation.output_values())
    table = np.array(rows)
    return {"time": times, **{name: table[:, k] for k, name in enumerate(OUTPUT_NAMES)}}


@pytest.mark.parametrize("fixed", [{}, {"start_in_steady_state": False, "balancer_mass_1": 0.5}],
                         ids=["default-start", "from-rest-balanced"])
def test_a_run_up_from_a_stopped_engine_through_fmpy_equals_the_in_process_model(fmu_path, fixed):
    """Engine stopped at t = 0 (block at rest), cranked up linearly to 200 rad/s in 1 s:
    400 communication steps of 2.5 ms."""
    profile = speed_profile([(0.0, 0.0), (1.0, 200.0)])
    result = simulate_runup(fmu_path, profile, 0.0025, 1.0, fixed)
    expected = in_process(profile, 0.0025, 1.0, fixed)
    assert np.array_equal(result["time"], expected["time"])
    for name in OUTPUT_NAMES:
        scale = np.abs(expected[name]).max()
        assert np.abs(result[name] - expected[name]).max() <= 1e-12 * scale, name
    # the first step is held at omega = 0: a stopped engine, nothing moves (the modes stay what they are)
    for name in OUTPUT_NAMES:
        assert name in MODAL_OUTPUTS or result[name][1] == 0.0, name
    # and the run continues: cranked, firing, moving
    assert result["crank_angle"][-1] == pytest.approx(0.0025 * held_speeds(profile, result["time"][:-1]).sum(),
                                                      rel=1e-12)
    assert all(result[name][-1] > 0.0 for name in PEAK_OUTPUTS)


def test_profile_and_step_errors_are_clear():
    with pytest.raises(ValueError, match="start at 0 s and increase strictly"):
        speed_profile([(0.0, 80.0), (0.0, 100.0)])
    with pytest.raises(ValueError, match="finite and >= 0 rad/s"):
        speed_profile([(0.0, -1.0)])
    with pytest.raises(ValueError, match="whole number of communication steps"):
        communication_points(1.0, 0.3)


def ramp_deviation(fmu_path, duration: float, speeds=(175.0, 200.0, 225.0), step=1e-3):
    """Steady start at 150 rad/s, linear ramp to 250 rad/s over ``duration``: the one-cycle
    envelope of the worst mount's dynamic displacement at each of ``speeds``, relative to the
    steady-state sweep's peak there, minus 1; and the deviation the ramp itself explains."""
    profile = speed_profile([(0.0, 150.0), (duration, 250.0)])
    result = simulate_runup(fmu_path, profile, step, duration, outputs=DYNAMIC_OUTPUTS)
    times = result["time"]
    omega = held_speeds(profile, times)
    envelope = cycle_envelope(times, omega, mount_norms(result).max(axis=1))
    steady = run_sweep(fmu_path, {}, speeds, {"unbalanced": UNBALANCED}).peaks["unbalanced"][:, 1]
    deviation = np.array([envelope[np.argmin(np.abs(omega - w))] for w in speeds]) / steady - 1.0
    # What a ramp does beyond the steady state: the static deflection moves with the speed (the
    # cycle mean of eq. 7-8's slap force grows as omega^2), and the lightly damped mounts ring as
    # it moves, about (rate of the static deflection) / (lowest natural frequency); plus missing
    # the peak between samples, 1 - cos(omega step / 2) for order 1.
    model = model_for({})
    moved = model.static_deflection(250.0) - model.static_deflection(150.0)  # (3 mounts, 3 axes) [m]
    static_rate = np.sqrt((moved ** 2).sum(axis=1)).max() / duration
    lowest = model.system.undamped_modes()[0][0]
    explained = static_rate / lowest / steady.min() + (1.0 - np.cos(250.0 * step / 2.0))
    return deviation, explained


def test_a_slow_run_up_approaches_the_steady_state_sweep(fmu_path):
    slow, slow_bound = ramp_deviation(fmu_path, 3.0)   # 33 rad/s^2
    fast, fast_bound = ramp_deviation(fmu_path, 1.0)   # 100 rad/s^2
    # measured: slow +0.4 to +3.5 %, fast +4.5 to +14.5 %; explained bounds 6.3 % and 17 %
    assert np.abs(slow).max() <= slow_bound, (slow, slow_bound)
    assert np.abs(fast).max() <= fast_bound, (fast, fast_bound)
    assert np.abs(slow).max() < 0.5 * np.abs(fast).max()  # slower ramp, closer to the steady state



def test_the_envelope_is_the_largest_value_within_one_cycle_around_each_sample():
    rng = np.random.default_rng(7)
    times = np.cumsum(rng.uniform(0.5, 1.5, 2000)) * 1e-3
    omega = rng.uniform(0.0, 400.0, 2000)
    omega[::17] = 0.0  # a stopped engine has no cycle: the sample alone
    values = rng.normal(size=2000)
    half = np.where(omega > 0.0, 2.0 * np.pi / np.maximum(omega, 1e-300), 0.0)
    expected = [values[(times >= t - w) & (times <= t + w)].max() for t, w in zip(times, half)]
    assert np.array_equal(cycle_envelope(times, omega, values), expected)
