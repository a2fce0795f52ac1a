"""Constraints on FMU outputs and Deb's feasibility rules: the parser, violations by hand, the
ranked value's order against a direct implementation of Deb's three rules, the ACA on analytic
constrained problems, and the mount-rate design space evaluated through the FMU."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import scipy.linalg
from physics_reference import matrices

from fmu_src import parameters as P
from optimize.aca import ACAOptions, AntColonyOptimizer
from optimize.aca.constraints import (
    INFEASIBLE,
    Constraint,
    ConstraintError,
    constraint_record,
    is_feasible,
    parse_constraints,
    ranked_value,
    total_violation,
)


def test_parse_and_violation_by_hand():
    c = Constraint.parse(" mode_1_frequency >= 6 ")
    assert (c.name, c.relation, c.bound) == ("mode_1_frequency", ">=", 6.0)
    assert c.violation(6.0) == 0.0 and c.violation(7.5) == 0.0
    assert c.violation(4.5) == pytest.approx(0.25)  # 1.5 Hz short of 6 Hz
    upper = Constraint.parse("mode_6_frequency<=2e1")
    assert upper.violation(25.0) == pytest.approx(0.25) and upper.violation(19.0) == 0.0
    zero = Constraint.parse("block_x<=0")
    assert zero.violation(0.003) == pytest.approx(0.003)  # absolute for a bound of 0
    assert math.isnan(c.violation(math.nan))
    assert total_violation([c, upper], [4.5, 25.0]) == pytest.approx(0.5)


@pytest.mark.parametrize("text", ["mode_1_frequency>6", "mode_1_frequency=>6", ">=6", "mode_1_frequency>=",
                                  "mode_1_frequency>=six", "mode_1_frequency>=6 Hz"])
def test_malformed_constraints_are_refused_naming_the_form(text):
    with pytest.raises(ConstraintError, match="OUTPUT>=NUMBER or OUTPUT<=NUMBER"):
        Constraint.parse(text)


def test_a_constraint_on_an_unknown_output_is_refused_naming_it():
    with pytest.raises(ConstraintError, match="mode_7_frequency is not an output"):
        parse_constraints(["mode_7_frequency>=6"], ["mode_1_frequency", "peak_dynamic_mount_force"])


def deb_better(a, b):
    """Deb's rules directly: is design a = (objective, violation) better than b?"""
    (fa, va), (fb, vb) = a, b
    if va == 0.0 and vb == 0.0:
        return fa < fb
    if va == 0.0 or vb == 0.0:
        return va == 0.0
    return va < vb


def test_the_ranked_value_orders_designs_exactly_as_debs_rules():
    rng = np.random.default_rng(1)
    designs = [(float(f), float(v) if rng.random() < 0.5 else 0.0)
               for f, v in zip(rng.uniform(0.0, 500.0, 400), rng.exponential(0.3, 400))]
    for a, b in zip(designs[::2], designs[1::2]):
        assert (ranked_value(*a) < ranked_value(*b)) == deb_better(a, b), (a, b)
        assert is_feasible(ranked_value(*a)) == (a[1] == 0.0)
    assert ranked_value(1.0, 1e-12) > ranked_value(1e100, 0.0)  # any infeasible above any feasible
    assert ranked_value(0.0, 1e-12) < ranked_value(0.0, 2e-12)  # and still ordered by violation
    assert math.isnan(ranked_value(math.nan, 0.0)) and math.isnan(ranked_value(1.0, math.nan))


def constrained_run(objective, constraints, lower, upper, iterations=60, polish=400, seed=0):
    aca = AntColonyOptimizer(lower, upper, options=ACAOptions(iterations=iterations, polish_evaluations=polish),
                             seed=seed)
    while not aca.stop():
        x = aca.ask()
        values = [ranked_value(objective(row), total_violation([c for c, _ in constraints],
                                                               [g(row) for _, g in constraints]))
                  for row in x]
        aca.tell(x, values)
    return aca.result()


def test_the_aca_finds_the_constrained_optimum_of_an_analytic_problem():
    """min x1^2 + x2^2 subject to x1 + x2 >= 1: the optimum is 0.5 at (0.5, 0.5), on the constraint,
    while the unconstrained optimum (0, 0) is infeasible."""
    constraints = [(Constraint("g", ">=", 1.0), lambda x: x[0] + x[1])]
    result = constrained_run(lambda x: x[0] ** 2 + x[1] ** 2, constraints, [-2.0, -2.0], [2.0, 2.0])
    assert is_feasible(result.fun)
    assert result.x[0] + result.x[1] >= 1.0
    # within 1 %: a search that polls along rotated axes moves along an oblique constraint boundary
    # only in small zigzags, so it ends close to, not on, the optimum (docs/optimization.md)
    assert 0.5 <= result.fun <= 0.505
    np.testing.assert_allclose(result.x, [0.5, 0.5], atol=0.05)


def test_with_no_feasible_design_the_aca_ends_at_the_least_violation():
    """x1 >= 3 cannot hold on [0, 2]: the best design is the one nearest to it, x1 = 2."""
    constraints = [(Constraint("g", ">=", 3.0), lambda x: x[0])]
    result = constrained_run(lambda x: (x[0] - 1.0) ** 2 + x[1] ** 2, constraints, [0.0, 0.0], [2.0, 2.0],
                             iterations=20, polish=200)
    assert not is_feasible(result.fun)
    assert result.fun == pytest.approx(INFEASIBLE * (1.0 + 1.0 / 3.0), rel=1e-4)
    assert result.x[0] == pytest.approx(2.0, abs=1e-3)


def test_constraint_record_takes_the_worst_speed():
    constraints = parse_constraints(["mode_1_frequency>=6", "peak_dynamic_mount_force<=100"],
                                    ["mode_1_frequency", "peak_dynamic_mount_force"])
    record = constraint_record(constraints, {"mode_1_frequency": [6.5, 6.5],
                                             "peak_dynamic_mount_force": [80.0, 120.0]})
    assert record[0]["satisfied"] and record[0]["value"] == 6.5
    assert not record[1]["satisfied"] and record[1]["value"] == 120.0
    assert record[1]["violation"] == pytest.approx(0.2)


@pytest.mark.slow
def test_a_mount_rate_design_through_the_fmu_ranks_by_its_modes(fmu_path):
    """The mounts design space on the FMU: the objective, the first mode's frequency against an
    independent eigen-solution, and the ranked value of the constraint mode_1_frequency >= 3 Hz."""
    from optimize.execution.local import EvaluationSettings, design_evaluator
    from optimize.fmu.description import ModelInterface, cycle_duration
    from optimize.fmu.design_groups import MOUNT_RATES, design_space

    interface = ModelInterface.read(fmu_path)
    space = design_space(interface, ["mounts"])
    assert space.names == MOUNT_RATES
    table1 = np.array([P.DEFAULTS[n] for n in MOUNT_RATES])
    np.testing.assert_allclose(space.lower, 0.5 * table1)
    np.testing.assert_allclose(space.upper, 8.0 * table1)
    constraint = Constraint.parse("mode_1_frequency>=3")
    settings = EvaluationSettings(str(fmu_path), cycle_duration(159.0), objective="peak_dynamic_mount_force",
                                  constraints=(constraint,), design=space)
    plain = dataclasses.replace(settings, constraints=())
    designs = np.array([space.unbalanced, 1.9 * space.unbalanced, 0.6 * space.unbalanced])
    ranked = design_evaluator(settings).evaluate(designs).values
    objective = design_evaluator(plain).evaluate(designs).values
    for design, value, f in zip(designs, ranked, objective):
        values = dict(zip(MOUNT_RATES, design))
        m, k, _ = matrices(P.complete(values))
        first = math.sqrt(scipy.linalg.eigh(k, m, eigvals_only=True)[0]) / (2 * math.pi)
        violation = max(0.0, 3.0 - first) / 3.0
        assert value == (f if violation == 0.0 else pytest.approx(INFEASIBLE * (1 + violation), rel=1e-9))
    assert is_feasible(ranked[1]) and not is_feasible(ranked[0])  # Table 1's first mode is at 2.34 Hz


@pytest.mark.slow
def test_a_constrained_mount_run_is_reproduced_by_a_fresh_fmpy_instance(fmu_path, tmp_path, capsys):
    """The acceptance command, shortened: run --preset inline-four --design-space mounts --constraint
    mode_1_frequency>=6 --objective peak_dynamic_mount_force: a feasible design, whose every peak
    output and constraint value a fresh fmpy simulate_fmu of the recorded mount rates (on the
    study's fixed parameters) gives exactly."""
    import json

    import fmpy

    from optimize.cli import main
    from optimize.fmu.description import cycle_duration
    from optimize.presets import load

    out = tmp_path / "R"
    assert main(["run", "--fmu", str(fmu_path), "--preset", "inline-four", "--design-space", "mounts",
                 "--constraint", "mode_1_frequency>=6", "--objective", "peak_dynamic_mount_force",
                 "--iterations", "3", "--polish", "40", "--no-progress", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    results = json.loads((out / "results.json").read_text())
    assert results["constraints"]["feasible"] and "NO FEASIBLE DESIGN" not in printed
    record = results["constraints"]["at_best"][0]
    assert record["satisfied"] and record["value"] >= 6.0
    assert f"Constraint mode_1_frequency>=6: {record['value']:.6g} at the best design, holds" in printed
    fixed = results["settings"]["fixed_parameters"]
    assert fixed == load("inline-four").parameters
    best = results["runs"][0]["best"]
    rates = {f"mount_{i}_k{a}": best[f"mount_{i}"][k] for i in (1, 2, 3) for k, a in enumerate("xyz")}
    horizon = cycle_duration(159.0)
    peaks = list(best["peak_outputs"])
    result = fmpy.simulate_fmu(str(fmu_path), stop_time=horizon, output_interval=horizon,
                               start_values={**fixed, **rates}, output=[*peaks, "mode_1_frequency"])
    assert len(peaks) == 3
    for name in peaks:
        assert result[name][-1] == best["peak_outputs"][name]["per_speed"][0], name
    assert result["peak_dynamic_mount_force"][-1] == best["peak_dynamic_mount_force"]
    assert result["mode_1_frequency"][-1] == record["value"]
    # and engine-mount modes --design tabulates that design's modes (the study's own design space)
    assert main(["modes", "--design", str(out), "--out", str(tmp_path / "modes")]) == 0
    tables = json.loads((tmp_path / "modes" / "modes.json").read_text())["tables"]
    assert tables["design"]["modes"][0]["frequency"] == pytest.approx(record["value"], rel=1e-12)
    assert tables["before (the study's fixed parameters)"]["modes"][0]["frequency"] == pytest.approx(2.339, abs=1e-3)
