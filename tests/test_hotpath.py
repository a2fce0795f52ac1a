"""The hot path and its limits: the peak of a design against its cycle, long steps in bounded
memory without recursion, long cycles from their periodic start, overflow refused by name, and
a physics import without scipy."""
from __future__ import annotations

import math
import subprocess
import sys
import tracemalloc

import numpy as np
import pytest

from fmu_src import parameters as P
from fmu_src import simulation as S
from fmu_src.model import ORBIT_MAX_STEPS, model_for
from fmu_src.parameters import ParameterError
from fmu_src.simulation import PEAK_OUTPUTS, Simulation, cycle_duration

INLINE_FOUR = {**{f"crank_phase_{i}": p for i, p in enumerate(P.INLINE_FOUR_CRANK_PHASES, 1)},
               **{f"firing_angle_{i}": a for i, a in enumerate(P.INLINE_FOUR_FIRING_ANGLES, 1)}}


def _designs(n, seed):
    rng = np.random.default_rng(seed)
    return [{**{f"balancer_mass_{j}": float(m) for j, m in enumerate(rng.uniform(0, 1, 4), 1)},
             **{f"balancer_lead_angle_{j}": float(a) for j, a in enumerate(rng.uniform(0, 360, 4), 1)}}
            for _ in range(n)]


@pytest.mark.parametrize("phasing", [{}, INLINE_FOUR], ids=["paper", "inline-four"])
@pytest.mark.parametrize("side_force_model", [P.SIDE_FORCE_PRINTED, P.SIDE_FORCE_COUPLE])
def test_the_peak_of_a_design_is_the_maximum_over_its_cycle(phasing, side_force_model):
    """Each peak output of a design on the stored cycle against the norm of the basis contracted
    by einsum at every point, and against the physical outputs stepped point by point."""
    fixed = {**phasing, "side_force_model": side_force_model}
    designs = _designs(100, seed=side_force_model + 2 * bool(phasing))
    designs.append({"balancer_mass_1": 0.0})  # no balancer at all
    for design in designs:
        simulation = Simulation({**fixed, **design})
        simulation.advance(cycle_duration())
        (window,) = simulation._windows
        assert isinstance(window.source, S.Orbit) and window.index == slice(None)
        for quantity in range(len(PEAK_OUTPUTS)):
            # a design without shafts contracts only the leading columns (their coefficients are 0)
            basis = window.source.basis(quantity)[:len(window.coefficients)]
            reference = np.sqrt((np.einsum("j,jiap->iap", window.coefficients, basis) ** 2).sum(axis=1)).max()
            assert simulation.peak_value(quantity) == pytest.approx(reference, rel=1e-13)
    stepped = Simulation({**fixed, **designs[0]})
    largest = 0.0
    while stepped.grid_index < simulation.grid_index:
        stepped.advance(stepped.time + stepped.step)
        largest = max(largest, float(np.linalg.norm(stepped.mount_displacement(), axis=1).max()))
    first = Simulation({**fixed, **designs[0]})
    first.advance(cycle_duration())
    assert first.peak == pytest.approx(largest, rel=1e-12)


def test_a_step_of_more_than_100000_solver_steps_runs_in_bounded_memory():
    """One doStep of 120,000 solver steps from rest (was a RecursionError past 100,000 points):
    the same peaks as the run taken in 12 steps that read them in between, at O(1) memory."""
    values = {"start_in_steady_state": False, "balancer_mass_2": 0.4, "settle_time": 0.5}
    horizon = 120_000 * P.DEFAULTS["solver_step"]
    tracemalloc.start()
    long = Simulation(values)
    long.advance(horizon)
    peaks = long.peaks()
    _, peak_bytes = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    stepped = Simulation(values)
    for k in range(1, 13):
        stepped.advance(horizon * k / 12)
        stepped.peaks()
    assert peaks == pytest.approx(stepped.peaks(), rel=1e-9)
    assert all(p > 0.0 for p in peaks)
    assert peak_bytes < 150e6  # a 120,000-step trajectory of the nine columns alone is about 180 MB


def test_a_cycle_longer_than_the_stored_orbits_starts_on_its_periodic_state():
    """At 1 rad/s a cycle has 125,664 steps: only its start is computed (in chunks). It must be
    periodic: one cycle from it comes back to it."""
    omega = 1.0
    simulation = Simulation({"balancer_mass_1": 0.5}, omega=omega)
    assert simulation.model.cycle_steps(omega, simulation.step) > ORBIT_MAX_STEPS
    assert simulation._orbit is None
    start = simulation.state.copy()
    simulation.advance(cycle_duration(omega))
    assert simulation.grid_index == simulation.model.cycle_steps(omega, simulation.step)
    scale = np.abs(start).max()
    assert np.abs(simulation.state - start).max() <= 1e-9 * scale


@pytest.mark.parametrize("values, omega, name", [
    ({}, 0.01, "omega"),                   # 12.6 million steps per cycle
    ({"solver_step": 1e-9}, 159.0, "solver_step"),
])
def test_a_cycle_too_long_to_compute_is_refused_by_name(values, omega, name):
    with pytest.raises(ParameterError) as refused:
        Simulation(values, omega=omega)
    assert refused.value.name == name and "start_in_steady_state = false" in str(refused.value)
    # from rest it runs: a hundred solver steps show it (at solver_step = 1e-9 a millisecond would
    # be a million RK4 steps, seconds of CPU that test nothing more)
    rest = Simulation({**values, "start_in_steady_state": False}, omega=omega)
    rest.advance(100 * rest.step)
    assert rest.grid_index == 100 and np.all(np.isfinite(rest.state)) and np.any(rest.state != 0.0)


@pytest.mark.parametrize("name", ["crank_mass", "gas_pressure_scale"])
def test_an_overflowing_response_is_refused_naming_its_parameter(name):
    with pytest.raises(ParameterError) as refused:  # the steady-state orbit is computed at initialisation
        Simulation({name: 1e308})
    assert refused.value.name == name and "overflowed" in str(refused.value)
    with pytest.raises(ParameterError) as refused:  # from rest, the first step overflows
        Simulation({name: 1e308, "start_in_steady_state": False}).advance(1e-3)
    assert refused.value.name == name


def test_the_model_cache_key_of_a_design_alone_is_the_defaults():
    model = model_for({"balancer_mass_1": 0.3})
    assert model is model_for({"balancer_mass_2": 0.1})
    assert {k: v for k, v in model.values.items()} == {k: P.DEFAULTS[k] for k in model.values}
    assert model_for({"crank_mass": 3.0}).values["crank_mass"] == 3.0


def test_importing_the_physics_and_the_slave_imports_no_scipy():
    code = ("import sys; import fmu_src.simulation, fmu_src.EngineMount; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'scipy'))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_the_scan_is_the_recurrence():
    """The blocked prefix scan against the recurrence run step by step."""
    from fmu_src.rk4 import first_order_recurrence

    rng = np.random.default_rng(5)
    rho = np.exp(complex(-0.02, 0.3) * np.arange(1, 7))
    for n in (0, 1, 31, 32, 33, 1000):
        z0 = rng.normal(size=(6, 5)) + 1j * rng.normal(size=(6, 5))
        increments = rng.normal(size=(6, 5, n)) + 1j * rng.normal(size=(6, 5, n))
        expected = np.empty((6, 5, n + 1), dtype=complex)
        expected[..., 0] = z0
        for k in range(n):
            expected[..., k + 1] = rho[:, None] * expected[..., k] + increments[..., k]
        got = first_order_recurrence(z0, increments, rho)
        assert np.abs(got - expected).max() <= 1e-13 * max(1.0, np.abs(expected).max()), n
    assert math.isfinite(rho.real.sum())


def test_the_balancer_coefficients_are_the_phasor_sums_bit_for_bit():
    """Real arithmetic on cos and sin against the sums of the phasors m e^{i Δ} (and their moments)."""
    import cmath

    from fmu_src.forces import balancer_coefficients

    rng = np.random.default_rng(11)
    stations = np.array([-0.3, -0.1, 0.1, 0.3])
    for k in range(2000):
        masses, angles = rng.uniform(0, 1, 4), rng.uniform(-720, 720, 4)
        if k % 5 == 0:
            masses[rng.integers(4)] = 0.0
        if k % 7 == 0:
            angles = rng.choice([0.0, 90.0, 180.0, 270.0, -90.0, 360.0], 4)
        z = stations if k % 3 else rng.normal(size=4)
        resultant = moment = 0j
        for mass, angle, station in zip(masses, angles, z):
            phasor = mass * cmath.exp(1j * math.radians(angle))
            resultant += phasor
            moment += phasor * station
        expected = np.array([1.0, resultant.real, resultant.imag, moment.real, moment.imag])
        assert balancer_coefficients(masses, angles, z).tobytes() == expected.tobytes()


def _run(simulation):
    simulation.advance(cycle_duration(simulation.omega))
    return [*simulation.peaks(), *simulation.output_values()]


def test_a_design_given_in_order_runs_as_the_design_given_by_name():
    """Simulation.of_design (what the FMU hands over: values in DESIGN_PARAMETERS order) against
    Simulation of a name -> value mapping: the same doubles, and the same refusal."""
    rng = np.random.default_rng(12)
    model = model_for({})
    for k in range(60):
        design = [*rng.uniform(0, 1, 4), *rng.uniform(0, 360, 4),
                  *((0.02 * rng.uniform(), 0.0) if k % 3 == 0 else (0.0, 0.0)), *rng.uniform(0, 360, 2)]
        by_name = Simulation(dict(zip(P.DESIGN_PARAMETERS, design)))
        in_order = Simulation.of_design(model, design)
        assert _run(in_order) == _run(by_name)
    bad = [0.5] * 4 + [0.0] * 4 + [0.0] * 4
    bad[2] = 1.5
    with pytest.raises(ParameterError) as by_name:
        Simulation(dict(zip(P.DESIGN_PARAMETERS, bad)))
    with pytest.raises(ParameterError) as in_order:
        Simulation.of_design(model, bad)
    assert str(in_order.value) == str(by_name.value) and in_order.value.name == "balancer_mass_3"
    with pytest.raises(ParameterError, match="balancer_lead_angle_1"):
        Simulation.of_design(model, [0.5] * 4 + [math.inf] + [0.0] * 7)


def test_the_start_kept_between_designs_is_only_this_models_at_this_speed():
    """Designs at alternating speeds and models give what each gives in a run of its own (the start
    kept for the last model and speed is never another's), and a speed that is no float is still
    checked."""
    design = {"balancer_mass_1": 0.4, "balancer_lead_angle_1": 30.0}
    cases = [({}, 159.0), ({}, 100.0), ({"crank_mass": 3.0}, 159.0), (INLINE_FOUR, 159.0), ({}, 159)]
    alone = []
    for fixed, omega in cases:
        S._LAST_START = None
        alone.append(_run(Simulation({**fixed, **design}, omega=omega)))
    for _ in range(2):
        for (fixed, omega), expected in zip(cases, alone):
            assert _run(Simulation({**fixed, **design}, omega=omega)) == expected
    for omega in (True, math.nan, -1.0, "159"):
        with pytest.raises(ParameterError) as refused:
            Simulation(design, omega=omega)
        assert refused.value.name == "omega"


def test_a_slave_reset_in_place_is_a_new_slave():
    """EngineMount._fmi2_reset (the FMU's own binary calls it at fmi2Reset instead of making a new
    object) after a run that set non-design, tunable and design values, stepped, read the outputs
    and failed: every attribute as in a new object, the log queue the same list."""
    from pythonfmu.enums import Fmi2Status

    from fmu_src.EngineMount import _VR, EngineMount

    def new():
        return EngineMount(instance_name="x", resources=None, fmi2_status_codes=True)

    slave = new()
    queue = slave.log_queue
    slave.set_real([_VR["crank_mass"], _VR["balancer_mass_1"], _VR["omega"]], [3.0, 0.5, 120.0])
    slave.setup_experiment(0.25)
    slave.exit_initialization_mode()
    slave.do_step(0.25, 0.01)
    slave.set_real([_VR["gas_pressure_scale"]], [0.5])
    slave.get_real([_VR["mount_1_force_x"]])
    assert slave.set_real([_VR["crank_mass"]], [4.0]) == Fmi2Status.error  # fixed after initialisation
    slave.exit_initialization_mode()
    slave._fmi2_reset()
    fresh = vars(new())
    state = vars(slave)
    assert state.keys() == fresh.keys() and state["log_queue"] is queue
    kept = {"log_queue", "_last_model"}  # the queue the bridge holds; the model cache, which is no state
    assert {k: v for k, v in state.items() if k not in kept} == {k: v for k, v in fresh.items() if k not in kept}
    # and the run after the reset is a new slave's
    runs = []
    for each in (slave, new()):
        each.set_real([_VR["balancer_mass_2"]], [0.7])
        each.exit_initialization_mode()
        each.do_step(0.0, 0.05)
        runs.append(each.get_real([_VR[name] for name in S.REAL_OUTPUT_NAMES]))
    assert runs[0] == runs[1]


def test_the_optimisers_set_and_read_are_the_checked_ones():
    """The slave's fast set (design and speed before initialisation) and fast read (peaks after a
    step) leave the same state and give the same values as the general, per-value checked ones."""
    from pythonfmu import Real

    from fmu_src.EngineMount import _VR, EngineMount

    vrs = [_VR[name] for name in P.DESIGN_PARAMETERS] + [_VR["omega"]]
    peaks = [_VR[name] for name in PEAK_OUTPUTS]
    values = [0.3, 0.6, 0.1, 0.9, 10.0, 200.0, 300.0, 45.0, 0.01, 0.0, 30.0, 60.0, 140.0]
    fast, checked = (EngineMount(instance_name="x", resources=None, fmi2_status_codes=True) for _ in range(2))
    assert fast.set_real(vrs, values) is None and checked._set(vrs, values, Real) is None
    assert vars(fast).keys() == vars(checked).keys()
    assert {k: v for k, v in vars(fast).items() if k != "log_queue"} == {
        k: v for k, v in vars(checked).items() if k != "log_queue"}
    for slave in (fast, checked):
        slave.setup_experiment(0.0)
        slave.exit_initialization_mode()
        slave.do_step(0.0, cycle_duration(140.0))
    assert fast.get_real(peaks[::-1]) == checked._get(peaks[::-1], Real)
    assert fast._values == checked._values
