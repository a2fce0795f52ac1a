"""The optimisation loop end to end: FMU evaluation through fmpy, the study CLI and its outputs."""
from __future__ import annotations

import contextlib
import io
import json
import math
import re
import time

import numpy as np
import pytest

from fmu_src.simulation import PEAK_OUTPUTS, peak_outputs
from optimize.cli import main
from optimize.execution.backend import SerialBackend
from optimize.execution.local import EvaluationSettings, LocalEvaluator
from optimize.execution.objective import BatchResult
from optimize.fmu.description import cycle_duration
from optimize.io import file_sha256
from optimize.study import Study, StudyConfig, run_study

SHORT = ["--iterations", "3", "--runs", "2", "--crossover", "0.6", "0.8", "--mutation", "0.05", "--no-progress"]


def design_values(best):
    return ({f"balancer_mass_{j}": m for j, m in enumerate(best["balancer_mass"], 1)}
            | {f"balancer_lead_angle_{j}": a for j, a in enumerate(best["balancer_lead_angle"], 1)})


MEASURED_S: dict = {}  # the short study's directory -> the seconds measured around its command


@pytest.fixture(scope="module")
def short_study_and_summary(fmu_path, tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    printed = io.StringIO()
    started = time.perf_counter()
    with contextlib.redirect_stdout(printed):
        assert main(["study", "--fmu", str(fmu_path), "--out", str(out), *SHORT]) == 0
    MEASURED_S[out] = time.perf_counter() - started
    return out, printed.getvalue()


@pytest.fixture(scope="module")
def short_study(short_study_and_summary):
    return short_study_and_summary[0]


def test_study_prints_the_dynamic_result_against_the_unbalanced_engine(short_study_and_summary):
    """`engine-mount study` (default objective) prints the dynamic result and
    its reduction against the unbalanced engine."""
    out, printed = short_study_and_summary
    results = json.loads((out / "results.json").read_text())
    d0 = peak_outputs({})[OBJECTIVE]
    combination = next(c for c in results["combinations"]
                       if (c["crossover"], c["mutation"]) == tuple(results["best_combination"].values()))
    assert (f"Best combination: crossover {combination['crossover']:g}, mutation {combination['mutation']:g}: "
            f"mean {OBJECTIVE} = {1e3 * combination['mean']:.4f} mm ({100 * (combination['mean'] / d0 - 1):+.1f} % "
            f"against the unbalanced engine), best = {1e3 * combination['best']:.4f} mm") in printed
    # 18.0912 mm with the default loss-factor damping (18.0880 mm with the damping of earlier releases)
    assert f"Unbalanced engine (all balancer masses 0): peak_mount_displacement 18.0912 mm, {OBJECTIVE} " \
           f"{1e3 * d0:.4f} mm" in printed
    # three iterations and no polish (a study's default) end far from D*: the summary says so
    best = min(r["best"][OBJECTIVE] for r in results["runs"])
    assert best > 1.01 * results["certified_optimum"]["value"] and "is polished by" not in printed
    assert "NOTE: the best design is more than 1 % above the certified optimum" in printed


def test_significance_takes_the_objective_of_the_study(short_study, tmp_path, capsys):
    from optimize.reduced import reduced_problem, solve_reference

    assert main(["significance", "--study", str(short_study), "--out", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "significance.json").read_text())
    assert report["objective"] == OBJECTIVE
    d_star = solve_reference(reduced_problem(), starts=8, seed=3, grid=False).value
    assert report["D_star"] == pytest.approx(d_star, rel=1e-9)
    results = json.loads((short_study / "results.json").read_text())
    for combo in report["combinations"]:
        values = [r["best"][OBJECTIVE] for r in results["runs"]
                  if (r["crossover"], r["mutation"]) == (combo["crossover"], combo["mutation"])]
        assert combo["median"] == pytest.approx(np.median(values), rel=1e-15)
    assert f"Final best D = {OBJECTIVE} at 1518 rpm (159 rad/s)" in capsys.readouterr().out


OBJECTIVE = "peak_dynamic_mount_displacement"  # the default


def assert_peaks_recorded(record, expected):
    """A results.json record of one speed holds every peak output as the in-process model gives it."""
    for name in PEAK_OUTPUTS:
        peak = record["peak_outputs"][name]
        assert peak["per_speed"] == [pytest.approx(expected[name], rel=1e-12)]
        assert peak["at_worst_speed"] == peak["max_over_speeds"] == peak["per_speed"][0]
    assert record[f"{OBJECTIVE}_per_speed"] == [record[OBJECTIVE]]
    assert record[OBJECTIVE] == record["peak_outputs"][OBJECTIVE]["at_worst_speed"]  # the same number, bit for bit


def test_results_json_holds_every_run_as_documented(short_study):
    results = json.loads((short_study / "results.json").read_text())
    assert results["schema"] == "engine-mount-aca/study-results/3" and results["status"] == "complete"
    settings = results["settings"]
    assert settings["objective"] == OBJECTIVE and settings["speeds_rad_s"] == [159.0]
    assert settings["horizons_s"] == [cycle_duration(159.0)]
    assert len(results["runs"]) == 4
    assert {(r["crossover"], r["mutation"]) for r in results["runs"]} == {(0.6, 0.05), (0.8, 0.05)}
    for r in results["runs"]:
        assert r["seed"] == r["run"] - 1  # common random numbers across combinations
        best = r["best"]
        assert len(best["balancer_mass"]) == 4 and len(best["balancer_lead_angle"]) == 4
        assert all(0.0 <= m <= 1.0 for m in best["balancer_mass"])
        assert all(0.0 <= a < 360.0 for a in best["balancer_lead_angle"])
        assert len(r["history"]) == 4  # initial colony + 3 iterations
        assert all(a >= b for a, b in zip(r["history"], r["history"][1:]))  # best-so-far never rises
        assert r["history"][-1] == best[OBJECTIVE]
        assert 20 <= r["evaluations"] <= 20 + 3 * 20
        # independent check of the recorded values: the in-process model on that design
        assert best["worst_speed_rad_s"] == 159.0
        assert_peaks_recorded(best, peak_outputs(design_values(best)))
    assert_peaks_recorded(results["unbalanced"], peak_outputs({}))
    for combo in results["combinations"]:
        values = [r["best"][OBJECTIVE] for r in results["runs"]
                  if (r["crossover"], r["mutation"]) == (combo["crossover"], combo["mutation"])]
        assert combo["mean"] == pytest.approx(np.mean(values)) and combo["best"] == min(values)
    best = min(results["combinations"], key=lambda c: c["mean"])
    assert results["best_combination"] == {"crossover": best["crossover"], "mutation": best["mutation"]}


def test_table2_and_figures(short_study):
    results = json.loads((short_study / "results.json").read_text())
    best = results["best_combination"]
    members = [r for r in results["runs"] if (r["crossover"], r["mutation"]) == (best["crossover"], best["mutation"])]
    markdown = (short_study / "table2.md").read_text()
    assert ("| Run | m1 | m2 | m3 | m4 | Δ1 | Δ2 | Δ3 | Δ4 | R [kg] | ∠R [deg] | D [mm] | **D_dyn [mm]** | F_dyn [N] |"
            in markdown)
    assert "objective peak_dynamic_mount_displacement, at 1518 rpm (159 rad/s); --set overrides: none" in markdown
    for r in members:
        b = r["best"]
        peaks = peak_outputs(design_values(b))
        resultant = sum(m * np.exp(1j * np.radians(a)) for m, a in zip(b["balancer_mass"], b["balancer_lead_angle"]))
        assert (f"| {r['run']} | {b['balancer_mass'][0]:.3f} |" in markdown and
                f"| {abs(resultant):.3f} | {np.degrees(np.angle(resultant)) % 360:.1f} | "
                f"{1e3 * peaks['peak_mount_displacement']:.4f} | {1e3 * peaks[OBJECTIVE]:.4f} | "
                f"{peaks['peak_dynamic_mount_force']:.2f} |" in markdown)
    unbalanced = peak_outputs({})
    assert (f"D = {1e3 * unbalanced['peak_mount_displacement']:.4f} mm, D_dyn = {1e3 * unbalanced[OBJECTIVE]:.4f} mm, "
            f"F_dyn = {unbalanced['peak_dynamic_mount_force']:.2f} N." in markdown)
    rows = (short_study / "table2.csv").read_text().splitlines()
    header = rows[0].split(",")
    assert header[:2] == ["run", "m1_kg"] and len(rows) == 1 + len(members)
    first = dict(zip(header, rows[1].split(",")))
    peaks = members[0]["best"]["peak_outputs"]
    assert float(first["D_dyn_mm"]) == 1e3 * members[0]["best"][OBJECTIVE]
    assert float(first["D_mm"]) == 1e3 * peaks["peak_mount_displacement"]["max_over_speeds"]
    assert float(first["F_dyn_N"]) == peaks["peak_dynamic_mount_force"]["max_over_speeds"]
    assert first["objective"] == OBJECTIVE and first["speeds_rad_s"] == "159"
    figures = sorted(p.name for p in short_study.glob("*.png"))
    assert figures == ["convergence_overlay.png", "convergence_pc0.6_pm0.05.png", "convergence_pc0.8_pm0.05.png",
                       "orders.png"]
    # the order analysis of the unbalanced engine, the paper's Table 2 design and the best design
    results = json.loads((short_study / "results.json").read_text())
    (analysis,) = results["order_analysis"]
    assert list(analysis["designs"]) == ["unbalanced", "paper_table2_run1", "optimum"]
    best = min((r for r in results["runs"] if r["best"]), key=lambda r: r["best"][OBJECTIVE])["best"]
    optimum = analysis["designs"]["optimum"]
    assert optimum["balancer_mass"] == best["balancer_mass"]
    assert optimum["balancer_lead_angle"] == best["balancer_lead_angle"]
    for name in figures:
        assert (short_study / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_same_seed_gives_the_same_results_json(fmu_path, short_study, tmp_path):
    assert main(["study", "--fmu", str(fmu_path), "--out", str(tmp_path), *SHORT]) == 0
    assert (tmp_path / "results.json").read_bytes() == (short_study / "results.json").read_bytes()


def test_another_seed_gives_other_runs(fmu_path, short_study, tmp_path):
    assert main(["study", "--fmu", str(fmu_path), "--out", str(tmp_path), *SHORT, "--seed", "11"]) == 0
    a = json.loads((tmp_path / "results.json").read_text())["runs"]
    b = json.loads((short_study / "results.json").read_text())["runs"]
    assert [r["best"] for r in a] != [r["best"] for r in b]


def test_the_printed_wall_time_is_the_whole_command_and_names_the_part_before_the_figures(short_study_and_summary):
    """Wall time: the command to its end (figures and report.html included), then run_info.json's
    wall_time_s (to results.json), each to 0.1 s; the whole is at most what the test measured
    around the command and at least the part before the figures."""
    out, printed = short_study_and_summary
    line = next(text for text in printed.splitlines() if text.startswith("Wall time: "))
    found = re.fullmatch(r"Wall time: (\d+\.\d) s \((\d+\.\d) s to results\.json, then the figures and "
                         r"report\.html\)", line)
    assert found, line
    whole, before_figures = map(float, found.groups())
    assert before_figures == round(json.loads((out / "run_info.json").read_text())["wall_time_s"], 1)
    assert before_figures <= whole <= MEASURED_S[out] + 0.05


def test_run_command_and_summary(fmu_path, tmp_path, capsys):
    assert main(["run", "--fmu", str(fmu_path), "--out", str(tmp_path), "--iterations", "2", "--no-progress",
                 "--crossover", "0.7", "--mutation", "0.04"]) == 0
    printed = capsys.readouterr().out
    results = json.loads((tmp_path / "results.json").read_text())
    assert len(results["runs"]) == 1 and results["best_combination"] == {"crossover": 0.7, "mutation": 0.04}
    d0 = peak_outputs({})[OBJECTIVE]
    best = results["runs"][0]["best"][OBJECTIVE]
    assert f"{OBJECTIVE} {1e3 * d0:.4f} mm" in printed and "Best combination: crossover 0.7, mutation 0.04" in printed
    # the dynamic result and its reduction against the unbalanced engine
    assert (
        f"best = {1e3 * best:.4f} mm" in printed
        and f"{OBJECTIVE} {1e3 * best:.4f} mm ({100 * (best / d0 - 1):+.1f} %)" in printed
    )


def test_evaluator_returns_the_fmu_message_for_a_failed_candidate(fmu_path):
    good = [0.5, 0.2, 0.3, 0.4, 170.0, 10.0, 200.0, 300.0]
    bad = [1.5, 0.2, 0.3, 0.4, 170.0, 10.0, 200.0, 300.0]
    with LocalEvaluator(EvaluationSettings(str(fmu_path), cycle_duration(159.0))) as evaluator:
        result = evaluator.evaluate(np.array([good, bad, good]))
    assert math.isnan(result.values[1]) and result.values[0] == result.values[2]
    assert "balancer_mass_1 = 1.5 kg is not allowed: a finite number in [0, 1] kg" in result.errors[1]
    assert result.errors[0] is None and result.failed == [1]


def test_failed_candidates_are_recorded_not_scored(fmu_path, design_space, tmp_path):
    """Some candidates are made invalid on their way to the FMU: the FMU rejects them, the study
    records the FMU's message, the optimiser never sees a made-up score, and the runs complete."""
    config = StudyConfig(file_sha256(fmu_path), design_space, cycle_duration(159.0), 3, 1, 0, ((0.6, 0.05),))
    with LocalEvaluator(EvaluationSettings(str(fmu_path), config.horizon)) as evaluator:
        def sabotaged(batch):
            batch = batch.copy()
            batch[batch[:, 4] < 40.0, 0] = 2.0  # lead angle 1 below 40 deg: an impossible balancer mass
            return evaluator.evaluate(batch)

        study = run_study(Study(config, tmp_path, 0.018), SerialBackend(sabotaged))
    run = study.results()["runs"][0]
    assert run["complete"] and run["failed_evaluations"]
    assert all("balancer_mass_1 = 2 kg is not allowed" in f["message"] for f in run["failed_evaluations"])
    assert all(f["design"]["balancer_lead_angle"][0] < 40.0 for f in run["failed_evaluations"])
    assert study.runs[0].optimizer.result().n_failed == len(run["failed_evaluations"])
    assert math.isfinite(run["best"][OBJECTIVE]) and run["best"]["balancer_mass"][0] <= 1.0


def test_a_run_saved_mid_polish_resumes_to_the_uninterrupted_result(fmu_path, design_space, tmp_path):
    """The polish's state (its step, its generator, its poll in flight) is part of the checkpoint."""
    config = StudyConfig(file_sha256(fmu_path), design_space, cycle_duration(159.0), 3, 1, 0, ((0.6, 0.05),),
                         aca={"polish_evaluations": 64})
    with LocalEvaluator(EvaluationSettings(str(fmu_path), config.horizon)) as evaluator:
        reference = run_study(Study(config, tmp_path / "uninterrupted", 0.018), evaluator).results()
        study = Study(config, tmp_path / "saved", 0.018)
        study.out.mkdir()
        while not (study.runs[0].optimizer.polish is not None and study.runs[0].optimizer.polish.polls == 2):
            study.step(evaluator)
        study.save()
        resumed = run_study(Study.load(study.out), evaluator).results()
    assert reference["runs"][0]["polish"]["evaluations"] == 64
    assert json.dumps(resumed) == json.dumps(reference)


def test_checkpoints_are_written_at_most_every_interval_and_at_the_end(design_space, tmp_path, monkeypatch):
    """A study of quick generations is not fsynced every generation: it is saved at its first
    completed round, then at the first round CHECKPOINT_INTERVAL_S after the last save, and at
    the end. The clock moves 0.1 s per generation, so the saved rounds are known by hand; and the
    study resumed from a checkpoint saved mid-way ends where the uninterrupted one does."""
    import optimize.study as study_module

    clock = [0.0]
    monkeypatch.setattr(study_module, "_clock", lambda: clock[0])
    monkeypatch.setattr(study_module, "CHECKPOINT_INTERVAL_S", 0.25)

    def evaluate(designs):  # an analytic objective: the distance of the masses from 0.3 kg
        clock[0] += 0.1
        return BatchResult(np.sum((designs[:, :4] - 0.3) ** 2, axis=1), [None] * len(designs))

    config = StudyConfig("0" * 64, design_space, 0.1, 8, 1, 0, ((0.6, 0.05),))
    saved_rounds = []
    original_save = Study.save

    def save(self):
        saved_rounds.append(self.generation)
        original_save(self)
        if self.generation == 4:  # keep one mid-study checkpoint to resume from
            (tmp_path / "mid").mkdir()
            (tmp_path / "mid" / "checkpoint.json").write_bytes(self.checkpoint_path.read_bytes())

    monkeypatch.setattr(Study, "save", save)
    study = run_study(Study(config, tmp_path / "whole", 0.018), SerialBackend(evaluate))
    rounds = study.generation
    # t = 0.1 k after round k: saved at round 1, then whenever 0.25 s passed since the last, and at the end
    expected, last = [], -math.inf
    for k in range(1, rounds + 1):
        if k == rounds or 0.1 * k - last >= 0.25 - 1e-12:
            expected.append(k)
            last = 0.1 * k
    assert saved_rounds == expected and len(expected) < rounds and 4 in expected
    monkeypatch.setattr(Study, "save", original_save)
    resumed = run_study(Study.load(tmp_path / "mid"), SerialBackend(evaluate)).results()
    assert json.dumps(resumed["runs"]) == json.dumps(study.results()["runs"])


def test_results_json_holds_the_modes_of_the_best_design(short_study):
    """The finishing phase records the rigid-body modes (for the report's mode table): the
    frequencies of M and K straight from the spec, solved by scipy's generalised eigensolver."""
    import scipy.linalg
    from physics_reference import matrices

    from fmu_src import parameters as P

    results = json.loads((short_study / "results.json").read_text())
    m, k, _ = matrices(P.complete({}))  # the crank design space leaves the mounts at their defaults
    expected = np.sqrt(scipy.linalg.eigh(k, m, eigvals_only=True)) / (2 * np.pi)
    found = [mode["frequency"] for mode in results["modes"]["modes"]]
    assert found == pytest.approx(expected.tolist(), rel=1e-9)
    assert results["modes"]["design"] == "best found"


def test_the_summary_warns_of_a_raised_peak_only_when_the_rise_shows():
    from optimize.report import raised_peaks

    def peaks(*values):
        return {"peak_outputs": {"peak_dynamic_mount_force": {"per_speed": list(values)}}}

    unbalanced = peaks(100.0, 100.0, 100.0)
    # +0.001 % rounds to "+0.0 %" (no warning), +0.2 % is a real rise, a fall is none.
    units = {"peak_dynamic_mount_force": "N"}
    warnings = raised_peaks(peaks(100.001, 100.2, 90.0), unbalanced, [100.0, 159.0, 250.0], units)
    assert len(warnings) == 1 and "at 159 rad/s" in warnings[0] and "+0.2 %" in warnings[0]


def test_a_mount_study_is_measured_against_its_start_design_not_an_unbalanced_engine():
    """A study of the mount rates starts from Table 1's mounts, with the balancers as they were:
    the summary names that reference (the unbalanced engine only for a balancer design space)."""
    from optimize.report import reference_of

    def results(names):
        return {"settings": {"design_space": {"names": names}}}

    assert reference_of(results(["balancer_mass_1", "lanchester_unbalance_1"]))[0] == "the unbalanced engine"
    assert reference_of(results(["mount_1_kx", "balancer_mass_1"]))[0] == "the start design"
    assert reference_of({"settings": {}})[0] == "the unbalanced engine"  # results of the first schema
