"""A mount-rate design's evaluation path against independent references: the periodic orbit of the
engine column alone (a design without balancer or shaft forces) against the full nine-column basis
and the textbook RK4 loop; the solver written down for proportional damping against the general
eigen-decomposition of the state matrix; the blocked recurrence against the recurrence run step by
step in extended precision; the re-validation of only the changed mount rates against a full one."""
from __future__ import annotations

import math

import numpy as np
import pytest
from rk4_reference import model_rhs, mount_deflections, peak_norm, textbook_rk4

from fmu_src import parameters as P
from fmu_src.forces import design_coefficients
from fmu_src.model import EngineMountModel, validate
from fmu_src.parameters import ParameterError
from fmu_src.rk4 import MAX_PROPORTIONAL_DAMPING_RATIO, ModalRK4, _block_length, first_order_recurrence
from fmu_src.simulation import PEAK_OUTPUTS, Simulation, cycle_duration, response_basis
from optimize.presets import load

RATES = tuple(f"mount_{i}_k{axis}" for i in (1, 2, 3) for axis in "xyz")
TABLE1 = np.array([P.DEFAULTS[name] for name in RATES])
INLINE_FOUR = {k: v for k, v in load("inline-four").parameters.items() if k != "side_force_model"}
PHASINGS = {"paper": {}, "in-line four": INLINE_FOUR}


def random_rates(rng) -> dict:
    """Nine rates over the mounts group's range, 0.5-8 x Table 1."""
    return dict(zip(RATES, (TABLE1 * rng.uniform(0.5, 8.0, TABLE1.size)).tolist()))


def one_cycle_peaks(values, omega, **keywords):
    simulation = Simulation(values, omega=omega, **keywords)
    simulation.advance(cycle_duration(omega))
    return simulation, simulation.peaks()


@pytest.mark.parametrize("side_force_model", [0, 1])
@pytest.mark.parametrize("phasing", PHASINGS)
def test_the_engine_column_orbit_gives_the_full_basis_peaks(phasing, side_force_model):
    """Bit for bit against the full orbit's (whichever the model computed first), and to rounding
    against the nine-column basis contracted with the design's coefficients here."""
    rng = np.random.default_rng(side_force_model + 10 * len(phasing))
    for omega in (100.0, 159.0, 250.0):
        values = {**PHASINGS[phasing], "side_force_model": side_force_model, **random_rates(rng)}
        one, engine_only = one_cycle_peaks(values, omega)
        assert one._orbit.columns == 1
        full, nine = one_cycle_peaks(values, omega, full_basis=True)
        assert full._orbit.columns == 9
        again, reused = one_cycle_peaks(values, omega)  # the model now holds the full orbit
        assert again._orbit is full._orbit
        assert engine_only == nine == reused
        assert one.output_values() == again.output_values()
        coefficients = design_coefficients((0.0,) * 4, (0.0,) * 4, one.model.balancer_z, (0.0,) * 2, (0.0,) * 2)
        for name, peak in zip(PEAK_OUTPUTS, engine_only):
            basis = response_basis(values, name, omega)  # (9, 3, 3, m)
            contracted = np.einsum("c,cijm->ijm", coefficients, basis)
            assert peak == pytest.approx(float(np.sqrt((contracted ** 2).sum(axis=1)).max()), rel=1e-12, abs=0)


def test_a_balancer_design_after_the_engine_column_orbit_builds_the_full_basis():
    model = EngineMountModel(P.complete(random_rates(np.random.default_rng(3))))
    unbalanced, first = one_cycle_peaks({}, 159.0, model=model)
    balanced, _ = one_cycle_peaks({"balancer_mass_1": 0.4, "balancer_lead_angle_1": 30.0}, 159.0, model=model)
    assert unbalanced._orbit.columns == 1 and balanced._orbit.columns == 9
    assert one_cycle_peaks({}, 159.0, model=model)[1] == first


@pytest.mark.slow  # the textbook loop: 791 steps of four right-hand sides in Python, 1-3 s
@pytest.mark.parametrize("phasing", PHASINGS)
def test_the_engine_column_orbit_is_the_textbook_rk4_loops_periodic_orbit(phasing):
    values = {**PHASINGS[phasing], **random_rates(np.random.default_rng(7))}
    omega = 159.0
    simulation = Simulation(values, omega=omega)
    model, h = simulation.model, simulation.step
    n = model.cycle_steps(omega, h)
    start = simulation.physical_state()
    states = textbook_rk4(model_rhs(model, np.zeros(4), np.zeros(4), omega, simulation.anchor_theta), start, 0.0, h, n)
    np.testing.assert_allclose(states[-1], states[0], rtol=0, atol=1e-9 * np.abs(states).max())  # periodic
    simulation.advance(cycle_duration(omega))
    assert simulation.peak == pytest.approx(peak_norm(mount_deflections(model, states)), rel=1e-9)


def general_and_proportional(values):
    model = EngineMountModel(P.complete(values))
    a, b = model.system.state_matrices()
    mass = model.system.mass_diagonal
    natural, shapes = model.system.undamped_modes()
    scale = math.sqrt(natural[-1] * natural[0])
    general = ModalRK4(a, b, np.concatenate([np.sqrt(mass), np.sqrt(mass) / scale]))
    alpha = model.values["mount_loss_factor"] / (2 * math.pi * model.values["mount_loss_frequency"])
    return model, general, ModalRK4.proportional(natural, shapes, mass, alpha, scale)


def transfer(solver, s):
    """The state's response to a unit generalised force at the complex frequency s (12 x 6): the
    solver's modes with their conjugates, independent of how its eigenvectors are normalised."""
    upper = (solver.to_state / (s - solver.eigenvalues)[None, :]) @ solver.input_matrix
    lower = (solver.to_state.conj() / (s - solver.eigenvalues.conj())[None, :]) @ solver.input_matrix.conj()
    return (upper + lower) / 2.0


@pytest.mark.parametrize("seed", range(4))
def test_the_proportional_damping_solver_equals_the_general_eigen_solution(seed):
    rng = np.random.default_rng(seed)
    values = {**random_rates(rng), "mount_loss_factor": rng.uniform(0.0, 0.3),
              "mount_loss_frequency": rng.uniform(5.0, 100.0)}
    model, general, proportional = general_and_proportional(values)
    assert np.array_equal(model.solver.to_state, proportional.to_state)  # the model took this path
    order = np.argsort(general.eigenvalues.imag)
    np.testing.assert_allclose(proportional.eigenvalues, general.eigenvalues[order], rtol=1e-12, atol=0)
    assert proportional.condition == pytest.approx(general.condition, rel=1e-9)
    for s in (0.0, 30j, 5.0 + 80j):
        got, expected = transfer(proportional, s), transfer(general, s)
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12 * np.abs(expected).max())
    # the periodic orbit of the engine forcing through each solver
    h = model.grid_step(159.0, True)
    forcing = model.half_step_forcing(0.0, 159.0, h, model.cycle_steps(159.0, h))[:, :1]
    by_general = general.state(general.periodic(forcing, h))
    by_proportional = proportional.state(proportional.periodic(forcing, h))
    np.testing.assert_allclose(by_proportional, by_general, rtol=0, atol=1e-12 * np.abs(by_general).max())


def test_extra_dashpots_and_heavy_damping_take_the_general_path():
    rng = np.random.default_rng(11)
    model, general, _ = general_and_proportional({**random_rates(rng), "mount_2_cy": 30.0})
    assert np.array_equal(model.solver.to_state, general.to_state)  # C is not alpha K: eig(A)
    natural, shapes = model.system.undamped_modes()
    alpha = 2.0 * MAX_PROPORTIONAL_DAMPING_RATIO / natural[-1] * 1.01  # the highest mode just above the limit
    assert ModalRK4.proportional(natural, shapes, model.system.mass_diagonal, alpha, 1.0) is None
    # beyond the frequency spread its condition bound covers (the model's own check stops at 1e6)
    spread = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 2.0e6])
    assert ModalRK4.proportional(spread, np.eye(6), np.ones(6), 0.0, math.sqrt(2.0e6)) is None
    assert ModalRK4.proportional(spread / 2.0 ** np.arange(6), np.eye(6), np.ones(6), 0.0, 1.0) is not None


def extended_recurrence(z0, increments, rho):
    """x_{k+1} = rho x_k + s_k step by step in extended precision; z0 None: the periodic orbit."""
    r, s = rho.astype(np.clongdouble)[:, None], increments.astype(np.clongdouble)
    n = s.shape[-1]
    if z0 is None:
        rest = np.zeros(s.shape[:2], dtype=np.clongdouble)
        for k in range(n):
            rest = r * rest + s[..., k]
        z0 = rest / (1 - r ** n)
    out = np.empty(s.shape[:2] + (n + 1,), dtype=np.clongdouble)
    out[..., 0] = z0
    for k in range(n):
        out[..., k + 1] = r * out[..., k] + s[..., k]
    return out


@pytest.mark.parametrize("decay", [0.0, 1e-4, 0.01, 0.2])
@pytest.mark.parametrize("n", [1, 63, 64, 791])
def test_the_blocked_recurrence_equals_the_step_by_step_one(decay, n):
    rng = np.random.default_rng(n)
    rho = np.exp(-decay * rng.random(6) + 1j * rng.uniform(0.01, 0.3, 6))
    increments = rng.standard_normal((6, 2, n)) + 1j * rng.standard_normal((6, 2, n))
    length = _block_length(rho)
    assert np.all(np.abs(rho) ** -length <= 2.0) and length <= 32
    for z0 in (rng.standard_normal((6, 2)) + 1j * rng.standard_normal((6, 2)), None):
        expected = extended_recurrence(z0, increments, rho)
        got = first_order_recurrence(z0, increments, rho)
        scale = float(np.abs(expected).max())
        assert float(np.abs(got - expected).max()) <= 1e-12 * scale


def test_a_changed_mount_rate_is_checked_and_the_rest_kept():
    base = P.complete({})
    EngineMountModel(base)
    rates = {**base, "mount_1_kx": 5.0e4, "mount_3_cz": 12.0}
    assert EngineMountModel(rates).values == validate(rates)
    with pytest.raises(ParameterError, match="mount_2_ky"):
        EngineMountModel({**rates, "mount_2_ky": -1.0})
    # a bool is no number, even where it equals the last model's 1
    EngineMountModel({**base, "side_force_model": 1})
    with pytest.raises(ParameterError, match="side_force_model"):
        EngineMountModel({**base, "side_force_model": True})
    # a change outside the mounts is validated in full, cross rules included
    with pytest.raises(ParameterError, match="crank_radius"):
        EngineMountModel({**rates, "crank_radius": base["rod_length"]})
