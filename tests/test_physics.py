"""Verification of the physics core against independent references."""
from __future__ import annotations

import math

import numpy as np
import pytest
from physics_reference import mount_deflections as ref_mounts
from physics_reference import peak as ref_peak
from physics_reference import steady_state_frequency_domain
from rk4_reference import model_rhs, mount_deflections, peak_norm, textbook_rk4
from scipy.integrate import solve_ivp

from fmu_src import parameters as P
from fmu_src.forces import N_COLUMNS, balancer_coefficients
from fmu_src.model import CYCLE_ANGLE, model_for
from fmu_src.rk4 import DenseRK4
from fmu_src.simulation import Simulation, cycle_duration, peak_mount_displacement, simulate

OMEGA = P.OMEGA_START
INLINE_FOUR = {**{f"crank_phase_{i}": p for i, p in enumerate(P.INLINE_FOUR_CRANK_PHASES, 1)},
               **{f"firing_angle_{i}": a for i, a in enumerate(P.INLINE_FOUR_FIRING_ANGLES, 1)}}
BALANCED = {"balancer_mass_1": 0.45, "balancer_mass_2": 0.3, "balancer_mass_3": 0.8, "balancer_mass_4": 0.1,
            "balancer_lead_angle_1": 171.0, "balancer_lead_angle_2": 95.0,
            "balancer_lead_angle_3": 200.0, "balancer_lead_angle_4": 310.0}
FROM_REST = {"start_in_steady_state": False}


def design(values):
    masses = [values.get(f"balancer_mass_{j}", 0.0) for j in range(1, 5)]
    angles = [values.get(f"balancer_lead_angle_{j}", 180.0) for j in range(1, 5)]
    return masses, angles


def grid_outputs(values, n_steps, step=None):
    """In-process run from rest sampled at every grid point: deflections (n + 1, 3, 3)."""
    simulation = Simulation(values)
    h = simulation.step
    deflections = [simulation.mount_displacement(simulation.state)]
    for k in range(1, n_steps + 1):
        simulation.advance(k * h)
        deflections.append(simulation.mount_displacement())
    return np.array(deflections), simulation


@pytest.mark.parametrize("extra", [{}, BALANCED, INLINE_FOUR, {**INLINE_FOUR, **BALANCED}])
def test_vectorised_recurrence_equals_textbook_rk4_loop(extra):
    values = {**FROM_REST, **extra}
    n = 1500
    deflections, simulation = grid_outputs(values, n)
    model = simulation.model
    rhs = model_rhs(model, *design(values), OMEGA, model.values["crank_angle_start"])
    states = textbook_rk4(rhs, np.zeros(12), 0.0, simulation.step, n)
    expected = mount_deflections(model, states)
    scale = np.abs(expected).max()
    assert np.abs(deflections - expected).max() <= 1e-12 * scale


def test_dense_fallback_equals_modal_recurrence():
    model = model_for({})
    a, b = model.system.state_matrices()
    modal = model.solver
    dense = DenseRK4(a, b)
    h = 1e-4
    force = model.half_step_forcing(0.3, OMEGA, h, 400)
    y0 = np.linspace(-1e-3, 1e-3, 12)[:, None] * np.ones((1, N_COLUMNS))
    z_modal = modal.propagate(modal.to_modal(y0).astype(complex), force, h)
    y_dense = dense.propagate(y0, force, h)
    y_modal = np.stack([modal.state(z_modal[..., k]) for k in range(z_modal.shape[-1])], axis=-1)
    assert np.abs(y_modal - y_dense).max() <= 1e-12 * np.abs(y_dense).max()


@pytest.mark.slow  # DOP853 at rtol 1e-12 over 0.4 s: far over 2 s
def test_from_rest_peak_matches_dop853():
    values = {**FROM_REST, **BALANCED}
    n = 4000  # 0.4 s: the start-up transient and its first peaks
    deflections, simulation = grid_outputs(values, n)
    model = simulation.model
    rhs = model_rhs(model, *design(values), OMEGA, 0.0)
    times = simulation.step * np.arange(n + 1)
    reference = solve_ivp(rhs, (0.0, times[-1]), np.zeros(12), method="DOP853", t_eval=times,
                          rtol=1e-12, atol=1e-15, max_step=2e-4)
    assert reference.success
    expected = peak_norm(mount_deflections(model, reference.y.T))
    assert simulation.peak == pytest.approx(expected, rel=1e-4)
    assert peak_norm(deflections) == pytest.approx(simulation.peak, rel=1e-14)


@pytest.mark.parametrize("extra", [{}, BALANCED, INLINE_FOUR, {**INLINE_FOUR, **BALANCED}],
                         ids=["paper", "paper+balancers", "inline-four", "inline-four+balancers"])
def test_steady_state_matches_frequency_domain_solution(extra):
    values = P.complete({"gas_pressure_scale": 0.0, **extra})
    simulation = Simulation(values)
    n = round(CYCLE_ANGLE / (OMEGA * simulation.step))
    simulation.advance(n * simulation.step)
    times = simulation.step * np.arange(n + 1)
    q = steady_state_frequency_domain(values, OMEGA, times)
    expected = ref_peak(ref_mounts(values, q))
    assert simulation.peak == pytest.approx(expected, rel=1e-4)
    # and the whole periodic trajectory, not only its peak
    full = simulate(values, times[::50])
    reference = ref_mounts(values, q[:, ::50])
    got = np.stack([[full[f"mount_{i}_displacement_{a}"] for a in "xyz"] for i in (1, 2, 3)])
    assert got.shape == reference.shape
    assert np.abs(got - reference).max() <= 1e-4 * np.abs(reference).max()


def test_steady_state_is_periodic_and_is_the_limit_of_the_transient():
    # The default rubber damping (loss factor 0.15 at 50 Hz) lets the least damped mode decay in
    # 20 s; a loss factor of 3e-3 s x 2 pi 50 Hz (the damping of the first releases) keeps the
    # transient short enough for a test, and the claim does not depend on the damping's size.
    values = {**BALANCED, "mount_loss_factor": 3e-3 * 2 * math.pi * 50.0}
    simulation = Simulation(values)
    start = simulation.physical_state().copy()
    simulation.advance(cycle_duration())
    end = simulation.physical_state()
    assert np.abs(end - start).max() <= 1e-12 * np.abs(start).max()
    steady_peak = simulation.peak
    # From rest, on the same grid, after 30 s (about 10 decay times of the least damped mode).
    h = simulation.step
    cycles = 380
    transient = Simulation({**values, **FROM_REST, "solver_step": h, "settle_time": (cycles - 1) * cycle_duration()})
    transient.advance(cycles * cycle_duration())
    assert transient.peak == pytest.approx(steady_peak, rel=1e-5)


def test_stepping_along_the_periodic_orbit_equals_the_rk4_recurrence():
    """In steady-state mode steps are slices of the stored orbit; over several cycles they must
    equal the plain recurrence run from the orbit's start state."""
    values = dict(BALANCED)
    simulation = Simulation(values)
    model, h = simulation.model, simulation.step
    n = round(CYCLE_ANGLE / (OMEGA * h))
    start = simulation.state.copy()
    rhs = model_rhs(model, *design(values), OMEGA, 0.0)
    total = int(2.6 * n)
    states = textbook_rk4(rhs, simulation.physical_state(start), 0.0, h, total)
    for k in (n // 3, n, n + 17, 2 * n, total):
        simulation.advance(k * h)
        got = simulation.physical_state()
        assert np.abs(got - states[k]).max() <= 1e-11 * np.abs(states).max(), k
    expected_peak = peak_norm(mount_deflections(model, states))
    assert simulation.peak == pytest.approx(expected_peak, rel=1e-12)


def _error_at_step(h, horizon=0.2, **extra):
    values = {**FROM_REST, **BALANCED, "solver_step": h, **extra}
    n = round(horizon / h)
    deflections, simulation = grid_outputs(values, n)
    rhs = model_rhs(simulation.model, *design(values), OMEGA, 0.0)
    times = h * np.arange(n + 1)
    reference = solve_ivp(rhs, (0.0, times[-1]), np.zeros(12), method="DOP853", t_eval=times,
                          rtol=1e-13, atol=1e-16, max_step=1e-4)
    expected = mount_deflections(simulation.model, reference.y.T)
    return np.abs(deflections - expected).max() / np.abs(expected).max()


@pytest.mark.slow  # two DOP853 references at rtol 1e-13: over 2 s
def test_rk4_is_fourth_order():
    # Gas force off: the forcing is then a trigonometric polynomial (orders 0-4), so both steps
    # are in the asymptotic range. With the combustion pulse (harmonics up to ~1700 rad/s) the
    # ratio per halving is 45.7, 8.9, 15.2, 19.1 from 4e-4 s down: asymptotic only from about
    # 1e-4 s (error 1.4e-9 at the default 1e-4 s; docs/model.md, section 8).
    coarse, fine = _error_at_step(4e-4, gas_pressure_scale=0.0), _error_at_step(2e-4, gas_pressure_scale=0.0)
    assert coarse > 1e-9  # truncation error, well above the reference's own error
    assert 12.0 <= coarse / fine <= 20.0


def test_undamped_free_vibration_conserves_energy_to_rk4_accuracy():
    undamped = {"mount_loss_factor": 0.0}
    model = model_for(undamped)
    solver, system = model.solver, model.system
    y0 = np.zeros(12)
    y0[:6] = [2e-3, -1e-3, 1.5e-3, 4e-3, -3e-3, 5e-3]

    def energy(y):
        q, v = y[:6], y[6:]
        return 0.5 * v @ system.mass_matrix @ v + 0.5 * q @ system.stiffness_matrix @ q

    drifts = {}
    for h in (4e-4, 2e-4):
        n = round(10.0 / h)
        z = solver.propagate(solver.to_modal(y0[:, None]).astype(complex), np.zeros((6, 1, 2 * n + 1)), h)
        drifts[h] = abs(energy(solver.state(z[:, 0, -1])) / energy(y0) - 1.0)
    # RK4 loses |R(i h w)|^2 - 1 ~ (h w)^6 / 72 of the energy per step: over 10 s that is ~h^5.
    highest = model.highest_natural_frequency
    bound = 10.0 / 4e-4 * (4e-4 * highest) ** 6 / 72.0
    assert drifts[4e-4] <= bound
    assert drifts[2e-4] <= 1e-9
    assert 24.0 <= drifts[4e-4] / drifts[2e-4] <= 40.0


def test_inline_four_primary_forces_and_moments_cancel():
    model = model_for({**INLINE_FOUR, "gas_pressure_scale": 0.0})
    theta = 2 * math.pi * np.arange(64) / 64
    force = model.excitation.engine_force(theta, OMEGA)
    first_order = np.abs(np.fft.fft(force, axis=1)[:, 1]) * 2 / 64
    excitation = model.excitation
    one_cylinder = (excitation.rotating_mass + excitation.reciprocating_mass) * excitation.crank_radius * OMEGA ** 2
    assert first_order[[0, 1]].max() <= 1e-9 * one_cylinder
    assert first_order[[3, 4]].max() <= 1e-9 * one_cylinder * 0.135
    # the paper formulation (all cylinders in phase) has four cylinders' worth
    paper = model_for({"gas_pressure_scale": 0.0}).excitation.engine_force(theta, OMEGA)
    assert np.abs(np.fft.fft(paper, axis=1)[0, 1]) * 2 / 64 > 3.9 * one_cylinder


def test_zero_balancer_masses_make_the_lead_angles_irrelevant():
    rng = np.random.default_rng(7)
    reference = peak_mount_displacement({})
    for _ in range(5):
        angles = {f"balancer_lead_angle_{j}": float(rng.uniform(-720, 720)) for j in range(1, 5)}
        assert peak_mount_displacement(angles) == reference


def test_balancer_coefficients_are_the_resultant_and_moment():
    masses, angles, z = [0.5, 0.2, 0.0, 1.0], [0.0, 90.0, 45.0, 180.0], [0.18, 0.06, -0.06, -0.18]
    c = balancer_coefficients(masses, angles, z)
    assert c == pytest.approx([1.0, 0.5 - 1.0, 0.2, 0.5 * 0.18 + 0.18, 0.2 * 0.06], abs=1e-15)
