"""The real in-line four and its second-order (Lanchester) balancer shafts: the shafts' forces
against the spec's closed form, the equal pair that cancels the secondary force, the dynamic
outputs against the frequency-domain solution, per-cylinder pressure scales, and the design
variables' checks derived from the parameter table."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from harmonic_reference import HarmonicResponse, peak_norm

from fmu_src import parameters as P
from fmu_src.forces import CRANK_COLUMNS, N_COLUMNS, design_coefficients
from fmu_src.model import model_for, steady_grid_step
from fmu_src.parameters import ParameterError
from fmu_src.simulation import DESIGN_TABLE, PEAK_OUTPUTS, DesignTable, Simulation, peak_outputs

INLINE_FOUR = {**{f"crank_phase_{i}": p for i, p in enumerate(P.INLINE_FOUR_CRANK_PHASES, 1)},
               **{f"firing_angle_{i}": a for i, a in enumerate(P.INLINE_FOUR_FIRING_ANGLES, 1)},
               "side_force_model": P.SIDE_FORCE_COUPLE}
# shafts away from the default positions, so that every moment arm is exercised
SHAFTS = {"lanchester_unbalance_1": 0.006, "lanchester_phase_1": 150.0,
          "lanchester_unbalance_2": 0.011, "lanchester_phase_2": 250.0,
          "lanchester_1_x": -0.11, "lanchester_1_y": 0.09, "lanchester_1_z": 0.05,
          "lanchester_2_x": -0.16, "lanchester_2_y": -0.05, "lanchester_2_z": -0.03}


def secondary_unbalance(v) -> float:
    """U = m_rec r A2 / 2 of each shaft of the equal pair (spec), from Table 1 values."""
    lam = v["crank_radius"] / v["rod_length"]
    a2 = lam + lam ** 3 / 4 + 15 * lam ** 5 / 128
    m_rec = v["piston_mass"] + (1 - v["rod_rotating_fraction"]) * v["rod_mass"]
    return m_rec * v["crank_radius"] * a2 / 2


def shaft_coefficients(values) -> np.ndarray:
    v = P.complete(values)
    return design_coefficients([0.0] * 4, [180.0] * 4, [0.0] * 4,
                               [v["lanchester_unbalance_1"], v["lanchester_unbalance_2"]],
                               [v["lanchester_phase_1"], v["lanchester_phase_2"]])


def test_shaft_forces_are_the_closed_form():
    """Columns 5-8 contracted with (c1, d1, c2, d2) give, for each shaft at its position,
    fx = U (2w)^2 cos(2 theta + psi), fy = s U (2w)^2 sin(2 theta + psi), and the moment r x f."""
    omega = 210.0
    theta = np.linspace(0.0, 4 * math.pi, 97)
    model = model_for({**INLINE_FOUR, **SHAFTS})
    columns = model.excitation.columns(theta, omega)
    assert columns.shape == (6, N_COLUMNS, theta.size)
    got = np.einsum("c,fct->ft", shaft_coefficients(SHAFTS)[CRANK_COLUMNS:], columns[:, CRANK_COLUMNS:])
    expected = np.zeros((6, theta.size))
    for j, sense in ((1, 1.0), (2, -1.0)):
        u, psi = SHAFTS[f"lanchester_unbalance_{j}"], math.radians(SHAFTS[f"lanchester_phase_{j}"])
        x, y, z = (SHAFTS[f"lanchester_{j}_{a}"] for a in "xyz")
        fx = u * 4 * omega ** 2 * np.cos(2 * theta + psi)
        fy = sense * u * 4 * omega ** 2 * np.sin(2 * theta + psi)
        expected += np.stack([fx, fy, 0 * fx, -z * fy, z * fx, x * fy - y * fx])
    assert np.abs(got - expected).max() <= 1e-13 * np.abs(expected).max()
    assert np.abs(got).max() > 10.0  # newtons: not a vanishing case
    # the same through the excitation's own force of the shafts
    direct = model.excitation.lanchester_force(theta, omega, shaft_coefficients(SHAFTS)[CRANK_COLUMNS:])
    assert np.abs(direct - expected).max() <= 1e-13 * np.abs(expected).max()


def test_an_equal_pair_at_180_deg_cancels_the_secondary_force():
    """The in-line four's crank: orders 1 cancel between cylinders, the order-2 vertical force
    4 m_rec r w^2 A2 cos 2 theta is left; two shafts of U = m_rec r A2 / 2 at psi = 180 deg
    remove it to rounding (the order-4 part, which the shafts do not touch, stays)."""
    omega = 159.0
    u = secondary_unbalance(P.complete(INLINE_FOUR))
    values = {**INLINE_FOUR, "gas_pressure_scale": 0.0, "lanchester_unbalance_1": u, "lanchester_unbalance_2": u,
              "lanchester_phase_1": 180.0, "lanchester_phase_2": 180.0}
    model = model_for(values)
    n = 64
    theta = 2 * math.pi * np.arange(n) / n
    columns = model.excitation.columns(theta, omega)
    engine = columns[:, 0]
    total = np.einsum("c,fct->ft", shaft_coefficients(values), columns)
    engine_orders = np.fft.rfft(engine, axis=1) / n
    total_orders = np.fft.rfft(total, axis=1) / n
    secondary = 2 * abs(engine_orders[0, 2])
    assert secondary == pytest.approx(8 * u * omega ** 2, rel=1e-12)  # 4 m_rec r w^2 A2 = 1,418 N
    assert secondary > 1000.0
    # the force and the moments it makes about the centre of mass: gone to rounding
    assert np.abs(total_orders[:5, 2]).max() <= 1e-14 * secondary
    # the second-order roll torque of the couple is not a force: the pair at one height leaves it
    assert abs(total_orders[5, 2] - engine_orders[5, 2]) <= 1e-14 * secondary
    assert abs(engine_orders[5, 2]) > 10.0
    # and order 4, which a shaft at 2 omega does not touch
    assert np.allclose(total_orders[:, 4], engine_orders[:, 4], rtol=0, atol=1e-14 * secondary)


@pytest.mark.parametrize("omega", [80.0, 300.0])
def test_dynamic_outputs_with_shafts_match_the_frequency_domain_solution(omega):
    """Gas off, the forcing with the shafts is still a trigonometric polynomial (orders 1-4):
    the exact periodic response, sampled at the solver's grid times, gives every peak. (Eq. 7-8's
    side forces, since the couple's lever has every order and the reference stops at order 4.)"""
    values = P.complete({**INLINE_FOUR, **SHAFTS, "gas_pressure_scale": 0.0, "side_force_model": 0,
                         "balancer_mass_1": 0.02, "balancer_lead_angle_1": 40.0})
    h = steady_grid_step(omega, values["solver_step"])
    times = h * np.arange(round(4 * math.pi / omega / h) + 1)
    reference = HarmonicResponse(values, omega)
    dynamic, force = reference.dynamic(times)
    expected = {"peak_mount_displacement": peak_norm(reference.total(times)),
                "peak_dynamic_mount_displacement": peak_norm(dynamic),
                "peak_dynamic_mount_force": peak_norm(force)}
    got = peak_outputs(values, omega)
    # RK4's error on the forced periodic response falls as (omega h)^4 (tests/test_sweep.py)
    tolerance = 1e-2 * (omega * h) ** 4 + 1e-10  # floor: the lightly damped mounts (loss factor) at 80 rad/s
    for name in PEAK_OUTPUTS:
        assert got[name] == pytest.approx(expected[name], rel=tolerance), name
    # the shafts matter here: without them the answer is far off
    without = peak_outputs({**values, "lanchester_unbalance_1": 0.0, "lanchester_unbalance_2": 0.0}, omega)
    assert abs(without["peak_dynamic_mount_displacement"] / expected["peak_dynamic_mount_displacement"] - 1) > 0.05


def test_the_pair_removes_most_of_the_in_line_fours_vibration_gas_off():
    u = secondary_unbalance(P.complete(INLINE_FOUR))
    off = {**INLINE_FOUR, "gas_pressure_scale": 0.0}
    bare = peak_outputs(off)["peak_dynamic_mount_displacement"]
    paired = peak_outputs({**off, "lanchester_unbalance_1": u, "lanchester_unbalance_2": u})
    assert paired["peak_dynamic_mount_displacement"] < 0.4 * bare


def test_cylinder_pressure_scales_multiply_each_cylinders_gauge_pressure():
    """Cylinders 1 and 4 fire together in the paper formulation and share one evaluation of the
    cycle; a scale on cylinder 4 alone must not reach cylinder 1."""
    theta = np.radians(np.linspace(0.0, 720.0, 721))
    base = model_for({}).excitation.gas_pressure(theta)
    scales = (1.0, 1.1, 0.8, 0.9)
    scaled = model_for({f"cylinder_pressure_scale_{i}": s for i, s in enumerate(scales, 1)}
                       | {"gas_pressure_scale": 0.5}).excitation.gas_pressure(theta)
    assert np.array_equal(base[0], base[3])  # fire together
    for i, s in enumerate(scales):
        assert np.allclose(scaled[i], 0.5 * s * base[i], rtol=1e-15, atol=0.0)
    assert np.abs(base).max() > 1e6


def test_one_weak_cylinder_gives_half_orders():
    """Equal cylinders of the in-line four fire every 180 deg: the torque has orders 2, 4, ...
    only; a cylinder at 0.9 adds the half orders (one cycle = two revolutions)."""
    model = model_for({**INLINE_FOUR, "cylinder_pressure_scale_2": 0.9})
    n = 1440
    theta = 4 * math.pi * np.arange(n) / n  # one 720 deg cycle: bin k is order k / 2
    equal = np.fft.rfft(model_for(INLINE_FOUR).excitation.engine_force(theta, 80.0)[5]) / n
    weak = np.fft.rfft(model.excitation.engine_force(theta, 80.0)[5]) / n
    assert abs(equal[1]) <= 1e-9 * abs(equal[4])  # order 0.5 absent with equal cylinders
    assert abs(weak[1]) > 1e-3 * abs(weak[4])


def test_design_checks_come_from_the_parameter_table():
    """The design fast path takes each variable's range from the table: a narrowed range is
    refused with the table's message, inside it the value passes."""
    assert DESIGN_TABLE.check({"balancer_mass_1": 0.7, "lanchester_unbalance_2": 0.01})[0] == 0.7
    narrowed = dict(P.SPECS)
    narrowed["balancer_mass_1"] = dataclasses.replace(P.SPECS["balancer_mass_1"], maximum=0.5)
    narrowed["lanchester_unbalance_2"] = dataclasses.replace(P.SPECS["lanchester_unbalance_2"], maximum=0.004)
    table = DesignTable(narrowed)
    with pytest.raises(ParameterError, match=r"balancer_mass_1 = 0.7 kg is not allowed: .*\[0, 0.5\]"):
        table.check({"balancer_mass_1": 0.7})
    with pytest.raises(ParameterError, match=r"lanchester_unbalance_2 = 0.01 .*\[0, 0.004\]"):
        table.check({"lanchester_unbalance_2": 0.01})
    assert table.check({"balancer_mass_1": 0.4}) == (0.4, *DESIGN_TABLE.defaults[1:])
    # defaults come from the table too: no shaft, lead angles and phases 180 deg
    assert DESIGN_TABLE.defaults == tuple(P.DEFAULTS[name] for name in P.DESIGN_PARAMETERS)
    with pytest.raises(ParameterError, match="lanchester_unbalance_1"):
        Simulation({"lanchester_unbalance_1": -0.001})
    with pytest.raises(ParameterError, match="lanchester_phase_2"):
        Simulation({"lanchester_phase_2": math.inf})


def test_paper_defaults_unchanged():
    """Shafts absent and every pressure scale 1: the paper formulation's numbers stay put
    (the value tests/test_study.py asserts for the unbalanced engine)."""
    assert P.DEFAULTS["lanchester_unbalance_1"] == P.DEFAULTS["lanchester_unbalance_2"] == 0.0
    assert all(P.DEFAULTS[f"cylinder_pressure_scale_{i}"] == 1.0 for i in range(1, 5))
    # 18.0912 mm with the loss-factor mount damping (tests/test_study.py); with the damping of the
    # earlier releases (c = 3e-3 s k) the shafts' columns leave the old 18.0880 mm as it was
    assert peak_outputs({})["peak_mount_displacement"] == pytest.approx(18.0912e-3, abs=5e-8)
    old_damping = {"mount_loss_factor": 0.0, **{f"mount_{i}_c{a}": 3e-3 * P.DEFAULTS[f"mount_{i}_k{a}"]
                                                for i in (1, 2, 3) for a in "xyz"}}
    assert peak_outputs(old_damping)["peak_mount_displacement"] == pytest.approx(18.0880e-3, abs=5e-8)


# -- the certified optimum over the groups, and at a corner of the box ---------------------------
CORNER_SPEED = 300.0  # fewer grid points per cycle than at 159 rad/s: a quick problem


@pytest.fixture(scope="module")
def crank_on_the_in_line_four():  # about 10 s of CPU
    """The crank balancers on the real in-line four (gas off): its first order is balanced, so the
    certified optimum is "no balancer", the m = 0 corner of the (m, Delta) box."""
    from optimize.reduced import reduced_problem, solve_reference

    problem = reduced_problem({**INLINE_FOUR, "gas_pressure_scale": 0.0, "omega": CORNER_SPEED},
                              check_designs=2)
    return problem, solve_reference(problem, starts=8, seed=1, grid=False)


@pytest.mark.slow
def test_certified_optimum_at_the_no_balancer_corner(crank_on_the_in_line_four):
    problem, reference = crank_on_the_in_line_four
    unbalanced = peak_outputs({**INLINE_FOUR, "gas_pressure_scale": 0.0}, CORNER_SPEED)[problem.objective]
    assert reference.unbalanced == pytest.approx(unbalanced, rel=1e-12)
    # within rounding of "no balancer": a first-order force only adds to the response
    assert reference.value <= unbalanced
    assert reference.value == pytest.approx(unbalanced, rel=1e-3)
    assert np.abs(reference.coefficients[1:3]).max() < 0.01  # resultant [kg] against a box of 4 kg
    assert reference.local_values.max() - reference.local_values.min() <= 1e-9 * reference.value
    assert reference.certified_gap <= 1e-7 * reference.value
    assert problem.simulate(reference.design) == pytest.approx(reference.value, rel=1e-9)


@pytest.mark.slow
def test_certified_optimum_of_the_shafts():
    """The shafts' group on the in-line four: the certificate (local solves, dual bound, grids)
    holds and the optimum removes most of the vibration."""
    from optimize.reduced import reduced_problem, solve_reference

    fixed = {**INLINE_FOUR, "gas_pressure_scale": 0.0, "omega": CORNER_SPEED}
    shafts = solve_reference(reduced_problem(fixed, groups=("lanchester",), check_designs=2),
                             starts=6, seed=2, grid=True, grid_options={"points_per_axis": 9, "local_points": 5,
                                                                         "directions": 256})
    assert shafts.certified_gap <= 1e-7 * shafts.value
    assert shafts.grid["points_below_D_star_feasible"] == []
    assert shafts.value < 0.4 * shafts.unbalanced
    record = shafts.to_dict()
    assert set(record["design"]) == {"lanchester_unbalance", "lanchester_phase"}
    assert all(0.0 <= u <= P.LANCHESTER_UNBALANCE_MAX for u in record["design"]["lanchester_unbalance"])
    # the shafts' design through the full simulation
    values = {**fixed, **dict(zip(P.DESIGN_GROUPS["lanchester"], shafts.design))}
    values.pop("omega")
    assert peak_outputs(values, CORNER_SPEED)[shafts.objective] == pytest.approx(shafts.value, rel=1e-9)


# -- presets and design spaces through the command line and the FMU ------------------------------
def test_presets_are_the_spec_values():
    from optimize import presets

    assert presets.names() == ["inline-four", "paper"]
    four = presets.load("inline-four").parameters
    assert [four[f"crank_phase_{i}"] for i in range(1, 5)] == list(P.INLINE_FOUR_CRANK_PHASES)
    assert [four[f"firing_angle_{i}"] for i in range(1, 5)] == list(P.INLINE_FOUR_FIRING_ANGLES)
    assert four["side_force_model"] == P.SIDE_FORCE_COUPLE
    # the paper preset is the defaults: a study with it is the default study
    assert presets.load("paper").parameters == {name: P.DEFAULTS[name] for name in four}
    with pytest.raises(presets.PresetError, match="unknown preset 'v8'; the presets are inline-four, paper"):
        presets.load("v8")


def test_parameters_lists_a_preset(capsys):
    import json

    from optimize.cli import main

    assert main(["parameters", "--preset", "inline-four", "--json"]) == 0
    records = {r["name"]: r for r in json.loads(capsys.readouterr().out)}
    assert records["crank_phase_2"]["default"] == 180.0 and records["crank_phase_2"]["preset"] == "inline-four"
    assert records["side_force_model"]["default"] == 1
    assert set(records) == set(__import__("optimize.presets").presets.load("inline-four").parameters)
    assert main(["parameters", "--preset", "nope"]) == 2
    assert "--preset nope: unknown preset" in capsys.readouterr().err


@pytest.mark.slow
def test_the_fmu_declares_the_design_groups(fmu_path):
    from optimize.fmu.description import FMUError, ModelInterface

    default = ModelInterface.read(fmu_path).design
    assert default.names == P.DESIGN_GROUPS["crank"]
    shafts = ModelInterface.read(fmu_path, ("lanchester",)).design
    assert shafts.names == P.DESIGN_GROUPS["lanchester"]
    assert shafts.upper.tolist() == [P.LANCHESTER_UNBALANCE_MAX] * 2 + [360.0] * 2
    assert shafts.periodic.tolist() == [False, False, True, True]
    assert shafts.unbalanced.tolist() == [0.0, 0.0, 180.0, 180.0]
    both = ModelInterface.read(fmu_path, ("lanchester", "crank")).design  # the FMU's order
    assert both.names == P.DESIGN_GROUPS["crank"] + P.DESIGN_GROUPS["lanchester"]
    with pytest.raises(FMUError, match="declares the groups crank, lanchester"):
        ModelInterface.read(fmu_path, ("pistons",))


@pytest.mark.slow
def test_preset_and_set_and_the_shaft_design_on_the_fmu(fmu_path):
    """--preset gives the engine, --set wins over it; a design of the shafts evaluated through
    the FMU in the lanchester design space is the in-process model's value."""
    from optimize.cli.common import fixed_parameters
    from optimize.execution.local import EvaluationSettings, LocalEvaluator
    from optimize.fmu.description import ModelInterface

    interface = ModelInterface.read(fmu_path, ("lanchester",))
    fixed = fixed_parameters(interface, [("side_force_model", "0"), ("gas_pressure_scale", "0")],
                             preset="inline-four")
    assert fixed["crank_phase_2"] == 180.0 and fixed["side_force_model"] == 0 and fixed["gas_pressure_scale"] == 0
    design = np.array([0.006, 0.009, 170.0, 200.0])
    settings = EvaluationSettings(str(fmu_path), 4 * math.pi / 159.0, fixed, design_space=("lanchester",))
    with LocalEvaluator(settings, workers=1) as evaluator:
        value = float(evaluator.evaluate(design[None, :]).values[0])
    expected = peak_outputs({**fixed, **dict(zip(P.DESIGN_GROUPS["lanchester"], design))})
    assert value == pytest.approx(expected["peak_dynamic_mount_displacement"], rel=1e-12)
    assert value < 0.5 * peak_outputs(fixed)["peak_dynamic_mount_displacement"]


@pytest.mark.slow
def test_run_with_the_preset_and_the_shafts_design_space(fmu_path, tmp_path, capsys):
    """engine-mount run --preset inline-four --design-space lanchester: the shafts are designed,
    the preset and the space are recorded, the certified optimum is over the shafts and the run
    ends close to it (a short run: 8 iterations and the polish)."""
    import json

    from optimize.cli import main

    out = tmp_path / "run"
    assert main(["run", "--fmu", str(fmu_path), "--preset", "inline-four", "--design-space", "lanchester",
                 "--set", "gas_pressure_scale=0", "--set", "omega=300", "--iterations", "8", "--polish", "400",
                 "--no-progress", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    results = json.loads((out / "results.json").read_text())
    settings = results["settings"]
    assert settings["preset"] == "inline-four" and settings["design_space_groups"] == ["lanchester"]
    assert settings["design_space"]["names"] == list(P.DESIGN_GROUPS["lanchester"])
    assert settings["fixed_parameters"]["crank_phase_2"] == 180.0
    best = results["runs"][0]["best"]
    values = {**INLINE_FOUR, "gas_pressure_scale": 0.0,
              **{f"lanchester_unbalance_{j}": u for j, u in enumerate(best["lanchester_unbalance"], 1)},
              **{f"lanchester_phase_{j}": a for j, a in enumerate(best["lanchester_phase"], 1)}}
    assert best["peak_dynamic_mount_displacement"] == pytest.approx(
        peak_outputs(values, 300.0)["peak_dynamic_mount_displacement"], rel=1e-12)
    optimum = results["certified_optimum"]["value"]
    assert set(results["certified_optimum"]["design"]) == {"lanchester_unbalance", "lanchester_phase"}
    assert optimum <= best["peak_dynamic_mount_displacement"] <= 1.05 * optimum
    assert optimum < 0.5 * results["unbalanced"]["peak_dynamic_mount_displacement"]
    assert "preset inline-four" in printed and "design space lanchester" in printed
    assert "| Run | U1 [g m] | U2 [g m] | ψ1 | ψ2 |" in (out / "table2.md").read_text()
    assert "second-order shafts move order 2 only" in printed
