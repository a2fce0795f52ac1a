"""Objectives and speed sets on the command line: --objective, --omega, the records
of results.json, the summary's warnings, and the acceptance checks of both issues.

References: the certified optimum D* of optimize/reduced.py (for "never below" and "within 1 %"),
the in-process simulation (fmu_src.simulation.peak_outputs) and separate single-speed FMU
evaluations through fmpy (for the worst case over the speeds).
"""
from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest

from fmu_src.simulation import PEAK_OUTPUTS, peak_outputs
from optimize.cli import main
from optimize.fmu.description import cycle_duration
from optimize.fmu.driver import FMUDriver
from optimize.reduced import design_values, reduced_problem, solve_reference

DYNAMIC = "peak_dynamic_mount_displacement"
GAS_OFF = {"gas_pressure_scale": 0.0}
SPEEDS = (100.0, 159.0, 250.0)
BELOW_TOLERANCE = 1e-12  # relative: a value below D* by more than this would contradict the certificate
UNITS = {"peak_mount_displacement": "m", "peak_dynamic_mount_displacement": "m", "peak_dynamic_mount_force": "N"}


def run_cli(arguments) -> str:
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert main(arguments) == 0
    return printed.getvalue()


def design_of(best) -> np.ndarray:
    return np.array(best["balancer_mass"] + best["balancer_lead_angle"])


def certified(fixed, objective=DYNAMIC, speeds=None) -> float:
    return solve_reference(reduced_problem(fixed, objective=objective, speeds=speeds), starts=8, seed=3,
                           grid=False).value


# -- acceptance (b): gas off, 50 iterations, dynamic objective ---------------------------------------
@pytest.fixture(scope="module")
def gas_off_run(fmu_path, tmp_path_factory):
    out = tmp_path_factory.mktemp("gas-off")
    printed = run_cli(["run", "--fmu", str(fmu_path), "--out", str(out), "--no-progress",
                       "--objective", DYNAMIC, "--set", "gas_pressure_scale=0"])
    return json.loads((out / "results.json").read_text()), printed


@pytest.fixture(scope="module")
def gas_off_d_star():
    return certified(GAS_OFF)


def test_gas_off_run_removes_most_of_the_vibration_and_never_goes_below_d_star(gas_off_run, gas_off_d_star):
    results, printed = gas_off_run
    run = results["runs"][0]
    unbalanced = peak_outputs(GAS_OFF)[DYNAMIC]
    assert results["unbalanced"][DYNAMIC] == pytest.approx(unbalanced, rel=1e-12)
    best = run["best"][DYNAMIC]
    assert best == pytest.approx(peak_outputs({**GAS_OFF, **design_values(design_of(run["best"]))})[DYNAMIC],
                                 rel=1e-12)
    assert 1.0 - best / unbalanced >= 0.65, "the run must remove at least 65 % of the unbalanced dynamic amplitude"
    assert min(run["history"]) >= gas_off_d_star * (1 - BELOW_TOLERANCE)  # the ACA never reports below D*
    assert f"({100 * (best / unbalanced - 1):+.1f} %)" in printed


def test_gas_off_run_of_50_iterations_ends_within_1_percent_of_d_star(gas_off_run, gas_off_d_star):
    """The ACA's 50 iterations end 3.2 % above D* (seed 0; 3-44 % over seeds 0-19), the polish
    that follows them takes the design to D* (docs/optimization.md, "Polish")."""
    results, printed = gas_off_run
    run = results["runs"][0]
    assert results["settings"]["iterations"] == 50
    assert results["settings"]["aca_options"] == {"polish_evaluations": 1600}
    assert len(run["history"]) == 51 and 0 < run["polish"]["evaluations"] <= 1600
    assert run["polish"]["aca_best"] == run["history"][-1] > 1.01 * gas_off_d_star
    assert gas_off_d_star * (1 - BELOW_TOLERANCE) <= run["best"][DYNAMIC] <= 1.01 * gas_off_d_star
    assert run["best"][DYNAMIC] == run["polish"]["history"][-1] == min(run["polish"]["history"])
    assert run["evaluations"] > run["polish"]["evaluations"] + 50 * 10  # the ACA's own evaluations beside
    assert (f"run 1 went from {1e3 * run['polish']['aca_best']:.4f} mm to {1e3 * run['best'][DYNAMIC]:.4f} mm in "
            f"{run['polish']['evaluations']} evaluations") in printed and "NOTE" not in printed


def aca_run(fmu_path, iterations, speeds):
    """The run the CLI makes (seed 0, Pc 0.6, Pm 0.05), driven directly: no checkpoint per generation."""
    from optimize.aca import ACAOptions, AntColonyOptimizer
    from optimize.execution.local import EvaluationSettings, LocalEvaluator
    from optimize.fmu.description import ModelInterface

    space = ModelInterface.read(fmu_path).design
    horizons = tuple(cycle_duration(w) for w in speeds)
    settings = EvaluationSettings(str(fmu_path), horizons[0], GAS_OFF, speeds=tuple(speeds), horizons=horizons)
    optimizer = AntColonyOptimizer(space.lower, space.upper, space.periodic, ACAOptions(iterations=iterations), seed=0)
    with LocalEvaluator(settings) as evaluator:
        while not optimizer.stop():
            designs = optimizer.ask()
            optimizer.tell(designs, evaluator.evaluate(designs).values)
    return optimizer.result()


def test_gas_off_run_of_400_iterations_ends_within_1_percent_of_d_star(fmu_path, gas_off_d_star):
    result = aca_run(fmu_path, 400, [159.0])
    assert gas_off_d_star * (1 - BELOW_TOLERANCE) <= min(result.history)
    assert result.fun <= 1.01 * gas_off_d_star


# -- acceptance (c): the robust design over 100, 159, 250 rad/s --------------------------------------
@pytest.fixture(scope="module")
def robust_run(fmu_path, tmp_path_factory):
    out = tmp_path_factory.mktemp("robust")
    run_cli(["run", "--fmu", str(fmu_path), "--out", str(out), "--no-progress", "--objective", DYNAMIC,
             "--omega", "100,159,250", "--set", "gas_pressure_scale=0"])
    return out, json.loads((out / "results.json").read_text())


@pytest.fixture(scope="module")
def robust_d_star():
    return certified(GAS_OFF, speeds=SPEEDS)


def test_worst_case_is_the_largest_of_separate_single_speed_fmu_evaluations(fmu_path, robust_run):
    results = robust_run[1]
    assert results["settings"]["speeds_rad_s"] == list(SPEEDS)
    assert results["settings"]["horizons_s"] == [cycle_duration(w) for w in SPEEDS]
    for record in (results["runs"][0]["best"], results["unbalanced"]):
        design = design_of(record) if "balancer_mass" in record else np.array([0.0] * 4 + [180.0] * 4)
        separate = []
        for omega in SPEEDS:  # a fresh instance per speed, the speed as a plain --set start value
            with FMUDriver(fmu_path, {**GAS_OFF, "omega": omega}) as single:
                separate.append(single.peak(design, cycle_duration(omega), None, single.references(PEAK_OUTPUTS)))
        separate = np.array(separate)
        dynamic = separate[:, PEAK_OUTPUTS.index(DYNAMIC)]
        assert record[DYNAMIC] == dynamic.max()  # bit for bit
        assert record[f"{DYNAMIC}_per_speed"] == dynamic.tolist()
        assert record["worst_speed_rad_s"] == SPEEDS[int(np.argmax(dynamic))]
        for k, name in enumerate(PEAK_OUTPUTS):
            peak = record["peak_outputs"][name]
            assert peak["per_speed"] == separate[:, k].tolist()
            assert peak["max_over_speeds"] == separate[:, k].max()
            assert peak["at_worst_speed"] == separate[int(np.argmax(dynamic)), k]


def test_robust_run_never_goes_below_the_certified_robust_optimum(robust_run, robust_d_star):
    run = robust_run[1]["runs"][0]
    assert min(run["history"]) >= robust_d_star * (1 - BELOW_TOLERANCE)


def test_robust_run_of_50_iterations_ends_within_1_percent_of_the_robust_optimum(robust_run, robust_d_star):
    """The ACA ends 18.6 % above the robust D* (seed 0), the polish within 1 % of it."""
    run = robust_run[1]["runs"][0]
    assert run["polish"]["aca_best"] > 1.01 * robust_d_star
    assert robust_d_star * (1 - BELOW_TOLERANCE) <= run["best"][DYNAMIC] <= 1.01 * robust_d_star


def test_robust_run_of_400_iterations_ends_within_1_percent_of_the_robust_optimum(fmu_path, robust_d_star):
    result = aca_run(fmu_path, 400, SPEEDS)
    assert robust_d_star * (1 - BELOW_TOLERANCE) <= min(result.history)
    assert result.fun <= 1.01 * robust_d_star


def test_robust_table2_lists_speeds_overrides_and_per_speed_values(robust_run):
    out, results = robust_run
    best = results["runs"][0]["best"]
    markdown = (out / "table2.md").read_text()
    assert "objective peak_dynamic_mount_displacement, worst case over 955, 1518, 2387 rpm (100, 159, 250 rad/s); " \
           "--set overrides: gas_pressure_scale=0.0" in markdown
    assert "| 1 | " + " | ".join(f"{1e3 * v:.4f}" for v in best[f"{DYNAMIC}_per_speed"]) + " |" in markdown
    rows = (out / "table2.csv").read_text().splitlines()
    row = dict(zip(rows[0].split(","), rows[1].split(",")))
    assert row["speeds_rad_s"] == "100;159;250" and row["set_overrides"] == "gas_pressure_scale=0.0"
    for k, omega in enumerate(SPEEDS):
        assert (
            float(row[f"F_dyn_N_at_{omega:g}_rad_s"])
            == best["peak_outputs"]["peak_dynamic_mount_force"]["per_speed"][k]
        )


def test_a_saved_three_speed_study_loads_to_the_same_results(robust_run):
    from optimize.study import Study

    out, results = robust_run
    study = Study.load(out)
    assert study.config.speeds == SPEEDS and study.config.objective == DYNAMIC
    assert json.loads(json.dumps(study.results())) == results


# -- the literal objective and the warning --------------------------------------------------------------
def warnings_of(printed: str) -> list[str]:
    return [line for line in printed.splitlines() if line.startswith("WARNING")]


def test_literal_objective_run_warns_about_every_peak_it_raises(fmu_path, tmp_path):
    from optimize import report

    printed = run_cli(["run", "--fmu", str(fmu_path), "--out", str(tmp_path), "--no-progress", "--iterations", "5",
                       "--objective", "peak_mount_displacement"])
    results = json.loads((tmp_path / "results.json").read_text())
    assert results["settings"]["objective"] == "peak_mount_displacement"
    best = results["runs"][0]["best"]
    design, unbalanced = peak_outputs(design_values(design_of(best))), peak_outputs({})
    assert best["peak_mount_displacement"] == pytest.approx(design["peak_mount_displacement"], rel=1e-12)
    raised = [name for name in PEAK_OUTPUTS if design[name] > unbalanced[name]]
    assert len(warnings_of(printed)) == len(raised)
    # the certified optimum of the literal objective in the same results: it doubles the dynamic force
    reference = solve_reference(reduced_problem(objective="peak_mount_displacement"), starts=8, seed=3, grid=False)
    optimum = peak_outputs(design_values(reference.design))
    best.update(
        balancer_mass=reference.design[:4].tolist(),
        balancer_lead_angle=reference.design[4:].tolist(),
        peak_mount_displacement=optimum["peak_mount_displacement"],
        peak_outputs={n: {"per_speed": [v], "max_over_speeds": v, "at_worst_speed": v} for n, v in optimum.items()},
    )
    warnings = warnings_of(report.summary(results))
    assert optimum["peak_dynamic_mount_force"] > 1.9 * unbalanced["peak_dynamic_mount_force"]
    assert (
        optimum[DYNAMIC] > unbalanced[DYNAMIC]
        and optimum["peak_mount_displacement"] < unbalanced["peak_mount_displacement"]
    )
    assert warnings == [
        f"WARNING: this design raises {name} at 159 rad/s: {report.quantity(name, optimum[name], UNITS)} against "
        f"{report.quantity(name, unbalanced[name], UNITS)} unbalanced "
        f"({100 * (optimum[name] / unbalanced[name] - 1):+.1f} %)"
        for name in (DYNAMIC, "peak_dynamic_mount_force")
    ]


def test_every_peak_objective_can_be_chosen(fmu_path, tmp_path):
    out = tmp_path / "force"
    run_cli(["run", "--fmu", str(fmu_path), "--out", str(out), "--no-progress", "--iterations", "2",
             "--objective", "peak_dynamic_mount_force", "--set", "side_force_model=1"])
    results = json.loads((out / "results.json").read_text())
    best = results["runs"][0]["best"]
    values = {"side_force_model": 1, **design_values(design_of(best))}
    assert best["peak_dynamic_mount_force"] == pytest.approx(peak_outputs(values)["peak_dynamic_mount_force"],
                                                             rel=1e-12)
    assert "**F_dyn [N]**" in (out / "table2.md").read_text()
