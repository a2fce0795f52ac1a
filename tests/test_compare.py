"""The certified optimum D* (optimize/reduced.py) and the optimiser comparison CLI.

D* is checked against references that do not use the reduced model: the full simulation
(fmu_src.simulation.peak_outputs), the FMU through fmpy, and CMA-ES over the eight design
variables on the full simulation.
Tolerances: D* is certified to ~1e-13 (dual bound); a value below D* by more than 1e-12 of D*
would contradict it (rounding of the simulation is ~1e-15).
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from fmu_src.simulation import PEAK_OUTPUTS, peak_outputs
from optimize import compare
from optimize.cli import main
from optimize.reduced import (
    design_values,
    dual_lower_bound,
    feasible_exact,
    grid_search,
    reduced_problem,
    solve_reference,
)

BELOW_TOLERANCE = 1e-12   # relative: no value may be below D* by more than this
# the design box as the spec states it (masses [0, 1] kg, lead angles over one turn), for CMA-ES
SPEC_LOWER, SPEC_UPPER = np.zeros(8), np.array([1.0] * 4 + [360.0] * 4)
OBJECTIVE = "peak_dynamic_mount_displacement"  # the default objective


def simulated(values, objective=OBJECTIVE, **kw):
    return peak_outputs(values, **kw)[objective]


# the certification evidence is checked for every objective, both side-force models and a speed set
CASES = {
    "dynamic (default)": ({}, OBJECTIVE, None),
    "literal": ({}, "peak_mount_displacement", None),
    "force, couple model": ({"side_force_model": 1}, "peak_dynamic_mount_force", None),
    "dynamic, gas off, 3 speeds": ({"gas_pressure_scale": 0.0}, OBJECTIVE, (100.0, 159.0, 250.0)),
}


# solve_reference takes over 2 s per case: every test that needs it is slow (tests/conftest.py)
SLOW_FIXTURES = {"reference"}


@pytest.fixture(scope="module", params=list(CASES))
def case(request):
    return CASES[request.param]


@pytest.fixture(scope="module")
def problem(case):
    fixed, objective, speeds = case
    return reduced_problem(fixed, objective=objective, speeds=speeds)


@pytest.fixture(scope="module")
def reference(problem):
    return solve_reference(problem, starts=8, seed=3, grid=False)


@pytest.fixture(scope="module")
def default_reference():
    return solve_reference(reduced_problem(), starts=8, seed=3, grid=False)


def simulated_case(case, design_or_empty):
    """The objective of the case through the full in-process simulation (largest over its speeds)."""
    fixed, objective, speeds = case
    values = {**fixed, **(design_values(design_or_empty) if len(design_or_empty) else {})}
    return max(simulated(values, objective, omega=w) for w in (speeds or [159.0]))


def random_designs(count, seed):
    rng = np.random.default_rng(seed)
    return np.hstack([rng.random((count, 4)), 360.0 * rng.random((count, 4))])


@pytest.mark.parametrize("side_force_model", [0, 1])
@pytest.mark.parametrize("objective", PEAK_OUTPUTS)
def test_reduced_model_is_the_simulation_for_every_objective(objective, side_force_model):
    fixed = {"side_force_model": side_force_model}
    problem = reduced_problem(fixed, objective=objective, check_designs=0)
    for design in random_designs(10, 1):
        assert problem.peak_of_design(design) == pytest.approx(
            simulated({**fixed, **design_values(design)}, objective), rel=1e-12)
    # other settings: speed and gas pressure change the basis; still the same objective
    other = reduced_problem({"omega": 120.0, "gas_pressure_scale": 0.5, **fixed}, objective=objective,
                            check_designs=0)
    for design in random_designs(3, 2):
        assert other.peak_of_design(design) == pytest.approx(
            simulated({**design_values(design), "gas_pressure_scale": 0.5, **fixed}, objective, omega=120.0),
            rel=1e-12)


def test_reduced_model_over_speeds_is_the_worst_speed_of_the_simulation():
    speeds = (100.0, 159.0, 250.0)
    fixed = {"gas_pressure_scale": 0.0}
    problem = reduced_problem(fixed, speeds=speeds, check_designs=0)
    assert problem.speeds == speeds and len(problem.grid_points) == 3
    for design in random_designs(5, 4):
        values = {**fixed, **design_values(design)}
        per_speed = [simulated(values, omega=w) for w in speeds]
        s = problem.s_of_design(design)
        assert problem.peak_per_speed(s) == pytest.approx(per_speed, rel=1e-12)
        assert problem.peak(s) == pytest.approx(max(per_speed), rel=1e-12)


def test_reduced_model_is_the_fmu(fmu_path):
    """The FMU through fmpy (an independent host of the same physics) on a few designs, each objective."""
    from optimize.fmu.description import cycle_duration
    from optimize.fmu.driver import FMUDriver

    designs = random_designs(3, 9)
    with FMUDriver(fmu_path, {"gas_pressure_scale": 0.3}) as driver:
        names = driver.interface.peak_outputs()
        fmu = [driver.peak(d, cycle_duration(200.0), 200.0, driver.references(names)) for d in designs]
    for k, objective in enumerate(names):
        problem = reduced_problem({"gas_pressure_scale": 0.3}, objective=objective, speeds=[200.0], check_designs=0)
        for design, values in zip(designs, fmu):
            assert problem.peak_of_design(design) == pytest.approx(values[k], rel=1e-12)


def test_reference_is_certified_and_its_design_achieves_it(case, problem, reference):
    assert reference.local_values.max() - reference.local_values.min() <= 1e-9 * reference.value
    assert reference.lower_bound <= reference.value
    assert reference.certified_gap <= 1e-9 * reference.value
    assert np.all((reference.design[:4] >= 0.0) & (reference.design[:4] <= 1.0))
    full = simulated_case(case, reference.design)
    assert full == pytest.approx(reference.value, rel=1e-12)
    assert reference.value < simulated_case(case, [])  # the balancers do help
    assert reference.unbalanced == pytest.approx(simulated_case(case, []), rel=1e-12)
    assert max(reference.value_per_speed) == reference.value
    # the design's own coefficients are c*
    assert np.allclose(problem.s_of_design(reference.design), reference.coefficients[1:], atol=1e-9)


def test_dual_bound_is_below_every_design(case, problem, reference):
    """The dual bound holds for any weights: random weights on random points, random designs."""
    rng = np.random.default_rng(5)
    values = np.array([simulated_case(case, d) for d in random_designs(60, 6)])
    for _ in range(20):
        w = problem.w_of_design(random_designs(1, int(rng.integers(1000)))[0])
        weights = np.zeros(len(problem.offset))
        chosen = rng.choice(weights.size, 5, replace=False)
        weights[chosen] = rng.random(5)
        bound = dual_lower_bound(problem, w, weights)
        assert bound <= reference.value * (1 + BELOW_TOLERANCE) and bound <= values.min()


def test_grid_finds_no_feasible_point_below_d_star(problem, reference):
    result = grid_search(problem, reference.coefficients[1:], reference.value, points_per_axis=9, local_points=5,
                         directions=256)
    assert result["points_below_D_star_feasible"] == []
    assert result["best_feasible_value"] >= reference.value
    assert all(shell["min_value"] >= reference.value * (1 - BELOW_TOLERANCE) for shell in result["local"])
    # the infeasibility certificates are right: a design's coefficients are never separated
    z = problem.stations
    for design in random_designs(50, 7):
        ok, worst, w = feasible_exact(problem, problem.s_of_design(design))
        assert ok and worst <= 1.0 + 1e-9
        assert np.allclose(problem.to_s @ w, problem.s_of_design(design), atol=1e-9)
    assert not feasible_exact(problem, np.array([3.9, 0.0, -3.9 * z[0], 0.0]))[0]  # |S1| > sum |z_j| |w_j|


@pytest.mark.slow  # CMA-ES on the full simulation: over 2 s
def test_d_star_agrees_with_cma_es_on_the_eight_design_variables(default_reference):
    """An independent global optimisation: CMA-ES over (m, Delta) on the full simulation."""
    import cma

    best, lowest_seen = math.inf, math.inf
    for seed in (1, 2):
        es = cma.CMAEvolutionStrategy(np.random.default_rng(seed).random(8).tolist(), 0.3,
                                      {"bounds": [0, 1], "seed": seed, "verbose": -9, "verb_log": 0, "verb_disp": 0,
                                       "maxfevals": 20000, "tolfun": 1e-16, "tolx": 1e-16, "tolflatfitness": 100})
        while not es.stop():
            unit = es.ask()
            values = [simulated(design_values(SPEC_LOWER + np.asarray(u) * (SPEC_UPPER - SPEC_LOWER))) for u in unit]
            lowest_seen = min(lowest_seen, min(values))
            es.tell(unit, values)
        best = min(best, es.result.fbest)
    assert lowest_seen >= default_reference.value * (1 - BELOW_TOLERANCE)
    assert best == pytest.approx(default_reference.value, rel=1e-8)


def test_budget_is_strict_and_traces_the_best():
    class Fake:
        def __init__(self):
            self.calls = []

        def __call__(self, designs):
            self.calls.append(len(designs))
            return type("R", (), {"values": designs[:, 0].copy()})()

    fake = Fake()
    counter = compare.Budget(fake, 7)
    counter(np.array([[5.0], [3.0], [4.0]]))
    counter(np.zeros((0, 1)))
    with pytest.raises(compare.BudgetExhausted):
        counter(np.array([[6.0], [np.nan], [1.0], [0.5], [0.1]]))
    assert fake.calls == [3, 4] and counter.used == 7 and counter.failed == 1
    assert counter.trace == [[1, 5.0], [2, 3.0], [6, 1.0], [7, 0.5]]
    assert counter.best == 0.5 and counter.best_x.tolist() == [0.5]
    with pytest.raises(compare.BudgetExhausted):
        counter(np.array([[0.0]]))
    assert counter.used == 7


def test_holm_adjustment():
    # hand-computed: sorted 0.01, 0.02, 0.04 -> 3*0.01, max(0.03, 2*0.02), max(0.04, 0.04)
    assert compare.holm([0.04, 0.01, 0.02]) == pytest.approx([0.04, 0.03, 0.04])


def test_significance_picks_the_clearly_better_combination():
    rng = np.random.default_rng(0)
    runs = []
    for (pc, pm), shift in {(0.6, 0.05): 0.0, (0.7, 0.05): 1.0, (0.8, 0.05): 1.0}.items():
        for r in range(1, 21):
            runs.append({"crossover": pc, "mutation": pm, "run": r, "seed": r - 1,
                         "best": {OBJECTIVE: 10.0 + shift + 0.1 * rng.random()}})
    results = {"status": "complete", "runs": runs,
               "settings": {"grid": [[0.6, 0.05], [0.7, 0.05], [0.8, 0.05]], "iterations": 50,
                            "objective": OBJECTIVE}}
    report = compare.significance(results, d_star=10.0)
    assert report["best_by_median"] == {"crossover": 0.6, "mutation": 0.05}
    assert report["kruskal_wallis"]["p"] < 1e-6 and report["friedman"]["p"] < 1e-6
    for pair in report["best_vs_others"]:  # complete separation, 20 vs 20
        assert pair["probability_best_lower"] == 1.0 and pair["mann_whitney_p_holm"] < 1e-6
    assert report["paper_choice"]["is_best_by_median"]


@pytest.fixture(scope="module")
def short_comparison(fmu_path, tmp_path_factory):
    out = tmp_path_factory.mktemp("compare")
    assert main(["compare", "--fmu", str(fmu_path), "--out", str(out), "--budgets", "40", "80", "--seeds", "2",
                 "--reference-starts", "4", "--no-progress"]) == 0
    return out


def test_compare_outputs_are_consistent(short_comparison, default_reference):
    results = json.loads((short_comparison / "comparison.json").read_text())
    assert results["schema"] == "engine-mount-aca/comparison/1" and results["status"] == "complete"
    d_star = results["reference"]["D_star"]
    assert d_star == pytest.approx(default_reference.value, rel=1e-12)
    assert results["reference"]["design_value_fmu"] == pytest.approx(d_star, rel=1e-12)
    assert results["settings"]["budgets"] == [40, 80] and results["settings"]["seeds"] == [0, 1]
    assert len(results["runs"]) == len(compare.OPTIMIZERS) * 2 * 2
    assert results["below_reference"] == []
    for r in results["runs"]:
        assert r["evaluations"] <= r["budget"]
        if r["optimizer"] != "aca":
            assert r["evaluations"] == r["budget"]  # baselines restart until the budget is spent
        trace = r["trace"]
        assert [t[0] for t in trace] == sorted({t[0] for t in trace}) and trace[0][0] >= 1
        assert all(a[1] > b[1] for a, b in zip(trace, trace[1:]))   # best so far only falls
        assert trace[-1][1] == r["best_value"] and trace[-1][0] <= r["evaluations"]
        assert r["best_value"] >= d_star * (1 - BELOW_TOLERANCE)
        assert r["gap_percent"] == pytest.approx(100 * (r["best_value"] - d_star) / d_star)
        design = r["best_design"]
        assert all(0.0 <= m <= 1.0 for m in design["balancer_mass"])
        values = design_values(design["balancer_mass"] + design["balancer_lead_angle"])
        assert simulated(values) == pytest.approx(r["best_value"], rel=1e-12)
    # the same seed gives the same first candidate: random search and DE runs at 40 and 80 share a prefix
    for name in ("random_search", "differential_evolution"):
        for seed in (0, 1):
            small, large = (next(r for r in results["runs"] if r["optimizer"] == name and r["seed"] == seed
                                 and r["budget"] == b) for b in (40, 80))
            assert small["trace"] == [t for t in large["trace"] if t[0] <= 40]
    for s in results["summary"]:
        values = [r["best_value"] for r in results["runs"]
                  if r["optimizer"] == s["optimizer"] and r["budget"] == s["budget"]]
        assert s["median"] == pytest.approx(np.median(values)) and s["min"] == min(values)
        assert s["median_gap_percent"] == pytest.approx(100 * (np.median(values) - d_star) / d_star)
    markdown = (short_comparison / "comparison.md").read_text()
    assert "| optimiser | 40 evaluations | 80 evaluations |" in markdown
    for s in results["summary"]:
        assert f"{1e3 * s['median']:.5f} [{1e3 * s['q25']:.5f}, {1e3 * s['q75']:.5f}]" in markdown
    assert f"D* = {1e3 * d_star:.6f} mm" in markdown
    assert (short_comparison / "comparison.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_compare_writes_a_self_contained_report(short_comparison):
    text = (short_comparison / "report.html").read_text()
    assert text.count('<img src="data:image/png;base64,') == 1 and "http" not in text
    assert "<h2>Best value against the budget</h2>" in text and "<h2>Tables</h2>" in text
    assert "<th>40 evaluations</th><th>80 evaluations</th>" in text  # every budget, as comparison.md has it


def test_compare_refuses_to_overwrite(fmu_path, short_comparison, capsys):
    before = (short_comparison / "comparison.json").read_bytes()
    assert main(["compare", "--fmu", str(fmu_path), "--out", str(short_comparison), "--budgets", "40",
                 "--seeds", "1", "--no-progress"]) == 2
    assert "already holds comparison.json" in capsys.readouterr().err
    assert (short_comparison / "comparison.json").read_bytes() == before
