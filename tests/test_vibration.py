"""Vibration about the static equilibrium, the couple side-force model and a stopped engine:
the dynamic outputs against the exact frequency-domain solution, the couple against
the indicated work of the pressure cycle, run-ups from omega = 0 against an independent integrator.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from physics_reference import mount_deflections, mount_forces, peak, steady_state_frequency_domain
from rk4_reference import model_rhs
from scipy.integrate import quad, solve_ivp

from fmu_src import parameters as P
from fmu_src.model import CYCLE_ANGLE, model_for
from fmu_src.simulation import PEAK_OUTPUTS, Simulation, peak_outputs, response_basis

OMEGA = P.OMEGA_START
INLINE_FOUR = {**{f"crank_phase_{i}": p for i, p in enumerate(P.INLINE_FOUR_CRANK_PHASES, 1)},
               **{f"firing_angle_{i}": a for i, a in enumerate(P.INLINE_FOUR_FIRING_ANGLES, 1)}}
BALANCED = {"balancer_mass_1": 0.45, "balancer_mass_3": 0.8, "balancer_lead_angle_1": 171.0,
            "balancer_lead_angle_3": 200.0}
MOUNTS = (1, 2, 3)


def _mount_outputs(outputs, kind):
    return np.array([[outputs[f"mount_{i}_{kind}_{a}"] for a in "xyz"] for i in MOUNTS])


def _steady_cycle(values):
    """Outputs at every grid point of one steady-state cycle (points 1..n), and the simulation."""
    simulation = Simulation(values)
    n = round(CYCLE_ANGLE / (OMEGA * simulation.step))
    rows = []
    for k in range(1, n + 1):
        simulation.advance(k * simulation.step)
        rows.append(simulation.outputs())
    return rows, simulation


def _dynamic_error_against_frequency_domain(values):
    rows, simulation = _steady_cycle(values)
    times = simulation.step * np.arange(1, len(rows) + 1)
    reference = dict(samples_per_revolution=256, max_order=60)
    q = steady_state_frequency_domain(values, OMEGA, times, **reference)
    q_dynamic = steady_state_frequency_domain(values, OMEGA, times, leave_out_mean=True, **reference)
    q_rate = steady_state_frequency_domain(values, OMEGA, times, rate=True, **reference)
    expected_dynamic = mount_deflections(values, q_dynamic)              # (3, 3, T), order 0 left out
    expected_force = mount_forces(values, q, q_rate)                     # k u + c u'
    expected_dynamic_force = mount_forces(values, q_dynamic, q_rate)     # k (u - u_static) + c u'
    got_dynamic = np.stack([_mount_outputs(r, "dynamic_displacement") for r in rows], axis=-1)
    got_force = np.stack([_mount_outputs(r, "force") for r in rows], axis=-1)
    errors = {
        "dynamic displacement": np.abs(got_dynamic - expected_dynamic).max() / np.abs(expected_dynamic).max(),
        "force": np.abs(got_force - expected_force).max() / np.abs(expected_force).max(),
        "peak dynamic": abs(simulation.peak_dynamic / peak(expected_dynamic) - 1.0),
        "peak dynamic force": abs(simulation.peak_dynamic_force / peak(expected_dynamic_force) - 1.0),
    }
    return errors


@pytest.mark.parametrize("model", [P.SIDE_FORCE_PRINTED, P.SIDE_FORCE_COUPLE], ids=["eq7-8", "couple"])
@pytest.mark.parametrize("phasing", [{}, INLINE_FOUR], ids=["paper", "inline-four"])
def test_dynamic_outputs_match_the_frequency_domain_solution(phasing, model):
    """Gas off, the forcing is periodic per revolution and known in closed form: the exact
    periodic response with order 0 (the static deflection) left out is the dynamic part."""
    values = P.complete({"gas_pressure_scale": 0.0, "side_force_model": model, **BALANCED, **phasing})
    errors = _dynamic_error_against_frequency_domain(values)
    # RK4 at the default step: measured 1.1e-10 at most (it falls 16-fold per halving of the step,
    # see the next test), so 1e-9 leaves room for rounding without hiding a modelling error.
    assert max(errors.values()) <= 1e-9, errors


def test_dynamic_outputs_converge_at_fourth_order():
    values = P.complete({"gas_pressure_scale": 0.0, "side_force_model": P.SIDE_FORCE_COUPLE, **BALANCED})
    coarse = _dynamic_error_against_frequency_domain({**values, "solver_step": 1e-4})
    fine = _dynamic_error_against_frequency_domain({**values, "solver_step": 5e-5})
    ratio = coarse["dynamic displacement"] / fine["dynamic displacement"]
    assert 12.0 <= ratio <= 20.0, (coarse, fine)


def _indicated_torque(values) -> float:
    """Mean indicated torque of the four cylinders [N m]: the indicated work of one cylinder
    over the 720 deg cycle (the integral of p dV, from the slider-crank's piston travel) times
    four, over the 4 pi rad of crank rotation."""
    r, rod, area = values["crank_radius"], values["rod_length"], math.pi * values["bore"] ** 2 / 4.0
    lam = r / rod
    pressure = model_for(values).excitation.pressure  # the cycle is an input of the mechanics

    def travel_rate(theta):  # dx/dtheta of x = r (1 - cos) + rod (1 - sqrt(1 - lam^2 sin^2))
        return r * math.sin(theta) * (1.0 + lam * math.cos(theta) / math.sqrt(1.0 - (lam * math.sin(theta)) ** 2))

    def integrand(psi_deg):
        return float(pressure.gauge(np.array([psi_deg]))[0]) * area * travel_rate(math.radians(psi_deg))

    breaks = [0.0, 5.0, 10.0, 20.0, 30.0, 130.0, 180.0, 540.0, 700.0, 710.0, 715.0]
    work = quad(integrand, 0.0, 720.0, points=breaks, limit=400, epsabs=1e-9, epsrel=1e-13)[0] * math.pi / 180.0
    return values["gas_pressure_scale"] * 4.0 * work / (4.0 * math.pi)


@pytest.mark.parametrize("phasing", [{}, INLINE_FOUR], ids=["paper", "inline-four"])
def test_couple_model_puts_no_net_force_and_minus_the_indicated_torque_on_the_mounts(phasing):
    values = P.complete({"side_force_model": P.SIDE_FORCE_COUPLE, "gas_pressure_scale": 1.0, **BALANCED, **phasing})
    rows, _ = _steady_cycle(values)
    forces = np.stack([_mount_outputs(r, "force") for r in rows])                  # (T, mount, axis)
    positions = np.array([[values[f"mount_{i}_{a}"] for a in "xyz"] for i in MOUNTS])
    total = forces.sum(axis=1).mean(axis=0)
    roll_moment = np.cross(positions[None], forces).sum(axis=1).mean(axis=0)[2]
    torque = _indicated_torque(values)
    assert torque > 40.0  # a firing engine delivers work (55.4 N m with the defaults)
    assert np.abs(total).max() <= 1e-12 * np.abs(forces).max()   # zero to rounding
    # the grid mean of the gas pulse against the quadrature: 6e-10 measured at the default step
    assert roll_moment == pytest.approx(-torque, rel=1e-8)


def test_printed_side_forces_have_the_documented_mean():
    """Eq. 8 as printed: lam cos(theta) F_i has the mean -m_piston r w^2 lam / 2 per cylinder
    without gas (the -569 N of the issue), and the couple model has no mean force at all."""
    printed = model_for({"gas_pressure_scale": 0.0}).excitation
    expected = -4.0 * 1.5 * 0.03 * OMEGA ** 2 * 0.25 / 2.0
    assert expected == pytest.approx(-568.8, abs=0.1)
    mean = printed.mean_force(OMEGA)
    assert mean[1] == pytest.approx(expected, rel=1e-12)
    assert np.abs(mean[[0, 2, 5]]).max() <= 1e-12 * abs(expected)
    couple = model_for({"gas_pressure_scale": 0.0, "side_force_model": P.SIDE_FORCE_COUPLE}).excitation
    assert np.abs(couple.mean_force(OMEGA)).max() <= 1e-12 * abs(expected)


@pytest.mark.parametrize("extra", [{"gas_pressure_scale": 0.0}, {}, {"side_force_model": P.SIDE_FORCE_COUPLE}],
                         ids=["gas-off", "gas-on", "couple"])
def test_static_deflection_is_the_cycle_mean_of_the_steady_response(extra):
    values = P.complete({**BALANCED, **extra})
    rows, simulation = _steady_cycle(values)
    mean = np.stack([_mount_outputs(r, "displacement") for r in rows]).mean(axis=0)
    static = simulation.static_deflection()
    scale = np.abs(static).max()
    # Gas off the grid sums of the zero-mean harmonics vanish exactly, so the RK4 orbit's mean is
    # the equilibrium to rounding; with the gas pulse it is the grid's quadrature of the cycle.
    tolerance = 1e-12 if extra.get("gas_pressure_scale") == 0.0 else 1e-5
    assert np.abs(mean - static).max() <= tolerance * scale
    dynamic_mean = np.stack([_mount_outputs(r, "dynamic_displacement") for r in rows]).mean(axis=0)
    assert np.abs(dynamic_mean).max() <= tolerance * scale


def test_peaks_do_not_depend_on_which_is_read_first_or_on_reads_between_steps():
    values = {**BALANCED, "start_in_steady_state": False}
    times = np.linspace(0.0, 0.2, 41)[1:]
    reference = Simulation(values)
    for t in times:
        reference.advance(t)
        reference.outputs()  # every output read at every step
    for order in ([2, 1, 0], [1], []):
        simulation = Simulation(values)
        for k, t in enumerate(times):
            simulation.advance(t)
            if k == 20:
                for quantity in order:
                    simulation.peak_value(quantity)
        assert simulation.peaks() == reference.peaks()


def test_long_runs_bound_the_points_kept_for_unread_peaks():
    from fmu_src import simulation as S

    values = {"start_in_steady_state": False, **BALANCED}
    long = Simulation(values)
    steps = int(1.5 * S.PENDING_POINTS_LIMIT)
    for k in range(1, 6):
        long.advance(k * steps * long.step / 5)
        assert long._pending_points <= S.PENDING_POINTS_LIMIT + steps // 5 + 1
    read = Simulation(values)
    for k in range(1, 6):
        read.advance(k * steps * read.step / 5)
        read.peaks()
    assert long.peaks() == read.peaks()


@pytest.mark.parametrize("objective", PEAK_OUTPUTS)
def test_response_basis_reproduces_every_peak(objective):
    """The nine-column basis the certified optimum is built on gives each peak for any design
    (balancer discs and second-order shafts)."""
    values = {"side_force_model": P.SIDE_FORCE_COUPLE}
    basis = response_basis(values, objective)
    rng = np.random.default_rng(3)
    stations = np.array([values.get(f"balancer_{j}_z", P.DEFAULTS[f"balancer_{j}_z"]) for j in range(1, 5)])
    for _ in range(4):
        masses, angles = rng.random(4), 360.0 * rng.random(4)
        phasors = masses * np.exp(1j * np.radians(angles))
        unbalances, phases = 0.02 * rng.random(2), 360.0 * rng.random(2)
        shafts = unbalances * np.exp(1j * np.radians(phases))
        coefficients = np.array([1.0, phasors.sum().real, phasors.sum().imag,
                                 (stations * phasors).sum().real, (stations * phasors).sum().imag,
                                 shafts[0].real, shafts[0].imag, shafts[1].real, shafts[1].imag])
        quantity = np.einsum("c,caxp->axp", coefficients, basis)
        design = {**{f"balancer_mass_{j}": m for j, m in enumerate(masses, 1)},
                  **{f"balancer_lead_angle_{j}": a for j, a in enumerate(angles, 1)},
                  **{f"lanchester_unbalance_{j}": u for j, u in enumerate(unbalances, 1)},
                  **{f"lanchester_phase_{j}": a for j, a in enumerate(phases, 1)}}
        expected = peak_outputs({**values, **design})[objective]
        assert float(np.sqrt((quantity ** 2).sum(axis=1)).max()) == pytest.approx(expected, rel=1e-12)


# -- a stopped engine and run-ups from it ---------------------------------------------------------
def _held_speed_reference(values, profile):
    """DOP853 through a piecewise-constant speed profile [(t_end, omega)], from rest at theta = 0."""
    model = model_for(values)
    masses = [values.get(f"balancer_mass_{j}", 0.0) for j in range(1, 5)]
    angles = [values.get(f"balancer_lead_angle_{j}", 180.0) for j in range(1, 5)]
    y, t, theta, out = np.zeros(12), 0.0, 0.0, []
    for t_end, omega in profile:
        rhs = model_rhs(model, masses, angles, omega, theta, t)
        solution = solve_ivp(rhs, (t, t_end), y, method="DOP853", rtol=1e-12, atol=1e-15, max_step=2e-4)
        y, theta, t = solution.y[:, -1], theta + omega * (t_end - t), t_end
        out.append(model.mount_output @ y[:6])
    return np.array(out)


@pytest.mark.slow  # a DOP853 run-up each: over 2 s
@pytest.mark.parametrize("steady", [True, False])
def test_run_up_from_a_stopped_engine(steady):
    """Start at omega = 0 (the block at rest: nothing moves until the engine turns), then a
    stepped ramp to 250 rad/s; the deflections follow an independent integrator of the same
    held-speed profile."""
    values = {"start_in_steady_state": steady, **BALANCED}
    step = 0.005
    profile = [((k + 1) * step, 0.0 if k < 4 else min(250.0, 10.0 * (k - 3))) for k in range(60)]
    simulation = Simulation(values, omega=0.0)
    got = []
    for t_end, omega in profile:
        simulation.advance(t_end, omega)
        outputs = simulation.outputs()
        got.append(_mount_outputs(outputs, "displacement").ravel())
        if omega == 0.0:
            assert np.abs(got[-1]).max() == 0.0 and simulation.peaks() == [0.0, 0.0, 0.0]
            assert np.array_equal(
                _mount_outputs(outputs, "dynamic_displacement"), _mount_outputs(outputs, "displacement")
            )
    expected = _held_speed_reference(P.complete(values), profile)
    # RK4 at 1e-4 s against DOP853 at rtol 1e-12: measured 1.1e-9
    assert np.abs(np.array(got) - expected).max() <= 1e-8 * np.abs(expected).max()
    assert simulation.peak > 1e-4  # the ramp did excite the block


def test_negative_speed_is_refused_during_a_run():
    from fmu_src.parameters import ParameterError

    simulation = Simulation({}, omega=0.0)
    with pytest.raises(ParameterError) as error:
        simulation.advance(0.01, omega=-1.0)
    assert error.value.name == "omega" and ">= 0 rad/s" in str(error.value)
