"""engine-mount sweep: steady-state peaks against speed, checked against the
exact periodic solution (gas off) and the in-process model (gas on); the study reader; errors."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from harmonic_reference import HarmonicResponse, peak_norm

from fmu_src import parameters as P
from fmu_src.model import steady_grid_step as grid_step
from fmu_src.parameters import DESIGN_PARAMETERS as DESIGN_NAMES
from fmu_src.simulation import PEAK_OUTPUTS, peak_outputs
from optimize.cli import main
from optimize.designs import PAPER_TABLE2_RUN1, DesignError, best_design, load_best_design
from optimize.sweep import csv_columns, read_sweep_csv

BALANCED = (0.45, 0.3, 0.8, 0.1, 171.0, 95.0, 200.0, 310.0)
UNITS = {"peak_mount_displacement": "m", "peak_dynamic_mount_displacement": "m", "peak_dynamic_mount_force": "N"}


def study_results(best_design_of_best_run, other=PAPER_TABLE2_RUN1, fixed=None) -> dict:
    """A results.json in the current schema, with extra keys a later schema may add. The best
    combination is (0.6, 0.05); its run 2 is its best run. Another combination holds a run with a
    lower value, which the reader must not take (it is not the best combination's)."""
    def run(crossover, mutation, number, design, value):
        return {"crossover": crossover, "mutation": mutation, "run": number, "seed": number - 1, "complete": True,
                "best": {"balancer_mass": list(design[:4]), "balancer_lead_angle": list(design[4:]),
                         "peak_mount_displacement": value, "per_speed": [value, value]},
                "history": [value], "evaluations": 20, "failed_evaluations": []}

    return {
        "schema": "engine-mount-aca/study-results/3", "status": "complete", "generation": 1,
        "settings": {"objective": "peak_mount_displacement", "fixed_parameters": dict(fixed or {}),
                     "horizons_s": [0.079], "grid": [[0.6, 0.05], [0.8, 0.05]]},
        "future_key": {"anything": [1, 2, 3]},
        "best_combination": {"crossover": 0.6, "mutation": 0.05},
        "runs": [run(0.6, 0.05, 1, other, 0.0152), run(0.6, 0.05, 2, best_design_of_best_run, 0.0151),
                 run(0.8, 0.05, 1, (0.0,) * 4 + (0.0,) * 4, 0.0100)],
    }


@pytest.fixture(scope="module")
def design_dir(tmp_path_factory):
    directory = tmp_path_factory.mktemp("study")
    (directory / "results.json").write_text(json.dumps(study_results(BALANCED)))
    return directory


def values_of(design, extra=None) -> dict:
    return {**dict(zip(DESIGN_NAMES, design)), **(extra or {})}


def sweep(fmu_path, out, *options) -> dict[str, np.ndarray]:
    assert main(["sweep", "--fmu", str(fmu_path), "--out", str(out), *options]) == 0
    return read_sweep_csv(out / "sweep.csv")


def test_sweep_matches_the_exact_periodic_solution_at_every_speed(fmu_path, design_dir, tmp_path):
    """Gas off, the forcing is a trigonometric polynomial, so the frequency-domain solution is the
    exact periodic response of the continuous model; it is evaluated at the FMU's grid times."""
    table = sweep(fmu_path, tmp_path, "--omega", "60:780:7", "--set", "gas_pressure_scale=0",
                  "--design", str(design_dir))
    assert list(table) == csv_columns(["unbalanced", "design"], UNITS)
    assert np.array_equal(table["omega_rad_s"], np.linspace(60.0, 780.0, 7))
    assert np.allclose(table["speed_rpm"], table["omega_rad_s"] * 30.0 / math.pi, rtol=1e-15)
    h_solver = P.DEFAULTS["solver_step"]
    worst = 0.0
    for label, design in (("unbalanced", (0.0,) * 4 + (180.0,) * 4), ("design", BALANCED)):
        values = P.complete(values_of(design, {"gas_pressure_scale": 0.0}))
        for k, omega in enumerate(table["omega_rad_s"]):
            h = grid_step(omega, h_solver)
            times = h * np.arange(round(4 * math.pi / omega / h) + 1)
            reference = HarmonicResponse(values, omega)
            dynamic, force = reference.dynamic(times)
            expected = {"peak_mount_displacement": peak_norm(reference.total(times)),
                        "peak_dynamic_mount_displacement": peak_norm(dynamic),
                        "peak_dynamic_mount_force": peak_norm(force)}
            # RK4's error on a forced periodic response falls as (omega h)^4: measured
            # 1.5e-3 (omega h)^4 (1.7e-10 at 180 rad/s, 4.6e-9 at 420, 5.3e-8 at 780); bound 7x that.
            tolerance = 1e-2 * (omega * h) ** 4 + 1e-11
            for name in PEAK_OUTPUTS:
                got = table[f"{label}_{name}_{'N' if name.endswith('force') else 'm'}"][k]
                error = abs(got / expected[name] - 1.0)
                worst = max(worst, error / tolerance)
                assert error <= tolerance, (label, omega, name, got, expected[name])
    assert worst > 1e-3  # the bound is not vacuous: the RK4 error is visible against it


@pytest.fixture(scope="module")
def gas_sweep(fmu_path, design_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    return out, sweep(fmu_path, out, "--omega", "80:420:5", "--design", str(design_dir))


def test_sweep_with_gas_equals_the_in_process_model(gas_sweep):
    out, table = gas_sweep
    for label, design in (("unbalanced", (0.0,) * 4 + (180.0,) * 4), ("design", BALANCED)):
        for k, omega in enumerate(table["omega_rad_s"]):
            expected = peak_outputs(values_of(design), omega)
            for name in PEAK_OUTPUTS:
                got = table[f"{label}_{name}_{'N' if name.endswith('force') else 'm'}"][k]
                assert got == pytest.approx(expected[name], rel=1e-12), (label, omega, name)
    metadata = json.loads((out / "sweep.json").read_text())
    assert metadata["designs"]["design"] == {"balancer_mass": list(BALANCED[:4]),
                                             "balancer_lead_angle": list(BALANCED[4:])}
    assert metadata["study_design"]["run"] == 2 and metadata["study_design"]["crossover"] == 0.6
    from fmu_src.model import model_for

    assert metadata["undamped_natural_frequencies_rad_s"] == pytest.approx(
        model_for({}).system.undamped_modes()[0], rel=1e-12)
    assert (out / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_two_workers_write_the_same_sweep(fmu_path, design_dir, gas_sweep, tmp_path):
    out, _ = gas_sweep
    assert main(["sweep", "--fmu", str(fmu_path), "--out", str(tmp_path), "--omega", "80:420:5",
                 "--design", str(design_dir), "--workers", "2"]) == 0
    assert (tmp_path / "sweep.csv").read_bytes() == (out / "sweep.csv").read_bytes()


def test_without_a_design_the_sweep_is_the_unbalanced_engine_and_study_parameters_apply(fmu_path, tmp_path):
    table = sweep(fmu_path, tmp_path / "plain", "--omega", "100:200:2")
    assert list(table) == csv_columns(["unbalanced"], UNITS)
    # a study run with gas off: its fixed parameters (not its speed) apply to the sweep
    study = tmp_path / "study"
    study.mkdir()
    (study / "results.json").write_text(json.dumps(study_results(BALANCED, fixed={
        "gas_pressure_scale": 0.0, "omega": 300.0})))
    table = sweep(fmu_path, tmp_path / "gas-off", "--omega", "100:200:2", "--design", str(study))
    for k, omega in enumerate((100.0, 200.0)):
        expected = peak_outputs(values_of(BALANCED, {"gas_pressure_scale": 0.0}), omega)
        assert table["design_peak_dynamic_mount_force_N"][k] == pytest.approx(
            expected["peak_dynamic_mount_force"], rel=1e-12)


def test_the_reader_takes_the_best_run_of_the_best_combination(design_space):
    chosen = best_design(study_results(BALANCED), design_space)
    assert chosen.design == BALANCED and chosen.run == 2 and chosen.value == 0.0151
    assert (chosen.crossover, chosen.mutation) == (0.6, 0.05)
    # a schema that names its objective ranks by that key of the best records
    results = study_results(BALANCED)
    results["settings"]["objective"] = "peak_dynamic_mount_displacement"
    for run, value in zip(results["runs"], (0.001, 0.002, 0.0)):
        run["best"]["peak_dynamic_mount_displacement"] = value
    chosen = best_design(results, design_space)
    assert chosen.design == PAPER_TABLE2_RUN1 and chosen.objective == "peak_dynamic_mount_displacement"
    unfinished = {**study_results(BALANCED), "best_combination": None}
    with pytest.raises(DesignError, match="no best combination"):
        best_design(unfinished, design_space)


def test_a_results_directory_without_results_json_is_refused(tmp_path, design_space):
    with pytest.raises(DesignError, match="no readable results.json"):
        load_best_design(tmp_path, design_space)


@pytest.mark.parametrize("options, fragment", [
    (["--omega", "0:420:5"], "--omega '0:420:5': LOW must be a finite speed > 0 rad/s"),
    (["--omega", "100:100:5"], "HIGH must be a finite speed > LOW = 100 rad/s"),
    (["--omega", "100:200:1"], "N must be an integer >= 2, got 1"),
    (["--omega", "100:200"], "is not LOW:HIGH:N"),
    (["--omega", "100:200:2.5"], "N must be an integer >= 2"),
    (["--omega", "slow:200:3"], "LOW and HIGH must be numbers"),
    (["--omega", "100:900:3"], "the FMU rejects these settings: at omega = 900 rad/s: "),
    (["--omega", "100:200:2", "--set", "omega=150"], "--set omega=150: the sweep sets omega itself"),
    (["--omega", "100:200:2", "--set", "start_in_steady_state=false"], "the sweep sets start_in_steady_state"),
    (["--omega", "100:200:2", "--set", "settle_time=0.01"], "the sweep sets settle_time"),
    (["--omega", "100:200:2", "--set", "balancer_mass_1=0.5"], "is a design variable"),
    (["--omega", "100:200:2", "--set", "crank_mass=-1"], "the FMU rejects these settings: "),
    (["--omega", "100:200:2", "--design", "/nonexistent/study"], "--design '/nonexistent/study' holds no readable"),
])
def test_bad_input_is_one_line_and_exit_status_2(fmu_path, tmp_path, capsys, options, fragment):
    assert main(["sweep", "--fmu", str(fmu_path), "--out", str(tmp_path), *options]) == 2
    error = capsys.readouterr().err
    assert error.startswith("engine-mount sweep: error: ") and fragment in error
    assert error.count("\n") == 1
    assert not (tmp_path / "sweep.csv").exists()


def test_an_out_directory_holding_a_sweep_is_refused(fmu_path, tmp_path, capsys):
    (tmp_path / "sweep.csv").write_text("earlier result\n")
    assert main(["sweep", "--fmu", str(fmu_path), "--out", str(tmp_path), "--omega", "100:200:2"]) == 2
    assert "already holds sweep.csv" in capsys.readouterr().err
    assert (tmp_path / "sweep.csv").read_text() == "earlier result\n"


def test_a_study_whose_parameters_the_fmu_does_not_know_is_refused(fmu_path, tmp_path, capsys):
    (tmp_path / "results.json").write_text(json.dumps(study_results(BALANCED, fixed={"cylinder_count": 6})))
    assert main(["sweep", "--fmu", str(fmu_path), "--out", str(tmp_path / "out"), "--omega", "100:200:2",
                 "--design", str(tmp_path)]) == 2
    error = capsys.readouterr().err
    assert "the study's fixed parameters do not fit this FMU: unknown parameter 'cylinder_count'" in error


def recorded_study(directory, space, design, fixed) -> None:
    """A results.json of a study over ``space`` (recorded in its settings, as the tool writes it)
    whose best design is ``design``."""
    best = {**space.record(design), "peak_dynamic_mount_force": 1.0}
    directory.mkdir()
    (directory / "results.json").write_text(json.dumps({
        "status": "complete", "best_combination": {"crossover": 0.8, "mutation": 0.04},
        "settings": {"objective": "peak_dynamic_mount_force", "fixed_parameters": fixed,
                     "design_space": space.to_dict()},
        "runs": [{"crossover": 0.8, "mutation": 0.04, "run": 1, "best": best}]}))


@pytest.mark.parametrize("groups, design", [
    (("lanchester",), (0.004, 0.003, 170.0, 200.0)),
    ("mounts", (1.3, 0.7, 1.9, 0.6, 1.5, 1.1, 0.8, 1.7, 1.2)),  # x Table 1's rate of each variable
])
def test_the_speed_views_take_a_study_of_another_design_space(fmu_path, tmp_path, groups, design):
    """A shaft or mount-rate study's best design is swept and order-analysed in its own design
    space; each equals the same values set as plain parameters (the in-process model for the
    sweep, the FMU with --set for the orders)."""
    from optimize.fmu.description import ModelInterface
    from optimize.fmu.design_groups import mounts_group

    interface = ModelInterface.read(fmu_path, None if groups == "mounts" else groups)
    space = mounts_group(interface) if groups == "mounts" else interface.design
    if groups == "mounts":
        design = tuple(f * P.DEFAULTS[n] for f, n in zip(design, space.names))
    fixed = {"crank_phase_2": 180.0, "crank_phase_3": 180.0, "firing_angle_2": 540.0, "firing_angle_3": 180.0,
             "firing_angle_4": 360.0, "side_force_model": 1}
    study = tmp_path / "study"
    recorded_study(study, space, np.array(design), fixed)
    reference = "unbalanced" if groups != "mounts" else "start"
    table = sweep(fmu_path, tmp_path / "sweep", "--omega", "100:300:3", "--design", str(study))
    assert list(table) == csv_columns([reference, "design"], UNITS)
    for label, values in ((reference, space.unbalanced), ("design", design)):
        parameters = {**fixed, **dict(zip(space.names, values))}
        for k, omega in enumerate((100.0, 200.0, 300.0)):
            expected = peak_outputs(parameters, omega)
            for name in PEAK_OUTPUTS:
                got = table[f"{label}_{name}_{'N' if name.endswith('force') else 'm'}"][k]
                assert got == pytest.approx(expected[name], rel=1e-12), (label, omega, name)
    out = tmp_path / "orders"
    assert main(["orders", "--fmu", str(fmu_path), "--design", str(study), "--out", str(out)]) == 0
    analysis = json.loads((out / "orders.json").read_text())
    assert list(analysis["designs"]) == [reference, "optimum"]  # no paper design outside the crank discs
    assert analysis["designs"]["optimum"] | {"mounts": None} == {**space.record(design), "mounts": None}
    plain = tmp_path / "plain"
    assignments = {**fixed, **dict(zip(space.names, design))}
    assert main(["orders", "--fmu", str(fmu_path), "--out", str(plain),
                 *(a for n, v in assignments.items() for a in ("--set", f"{n}={v!r}"))]) == 0
    assert analysis["designs"]["optimum"]["mounts"] == json.loads((plain / "orders.json").read_text())[
        "designs"]["unbalanced"]["mounts"]
    # the Campbell diagram takes the shafts and refuses the mount rates, which move its modes
    status = main(["campbell", "--fmu", str(fmu_path), "--rpm", "1000:2000:2", "--design", str(study),
                   "--out", str(tmp_path / "campbell")])
    assert status == (2 if groups == "mounts" else 0)
