"""The command line as a tool: every subcommand's help, the parameter listing against the
FMU's model description, --overwrite, --resume, no directory left by a rejected run, Ctrl-C
messages, the progress bar's counts, the FMU cache, and the outputs users read."""
from __future__ import annotations

import contextlib
import io
import json
import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pytest

from optimize.cli import COMMANDS, main
from optimize.cli.common import UsageError, output_directory, report_errors

REPOSITORY = Path(__file__).resolve().parent.parent
QUICK = ["--iterations", "3", "--no-progress"]


def run_cli(arguments) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(arguments)
        except SystemExit as exit_:  # argparse's --help and usage errors
            code = exit_.code
    return code, out.getvalue(), err.getvalue()


@pytest.mark.parametrize("command", list(COMMANDS))
def test_every_subcommand_answers_help(command):
    code, out, err = run_cli([command, "--help"])
    assert code == 0 and err == ""
    assert out.startswith(f"usage: engine-mount {command}")
    assert "--help" in out


def test_the_top_level_help_lists_every_subcommand():
    code, out, _ = run_cli(["--help"])
    assert code == 0
    for command in COMMANDS:
        assert re.search(rf"^\s+{re.escape(command)}\b", out, re.M), command


# -- parameters ------------------------------------------------------------------------------------
def model_description(fmu) -> ET.Element:
    with zipfile.ZipFile(fmu) as archive:
        return ET.fromstring(archive.read("modelDescription.xml"))


def test_parameters_lists_every_parameter_of_the_fmu_with_its_unit_and_default(fmu_path):
    code, out, _ = run_cli(["parameters", "--json"])
    assert code == 0
    listed = {r["name"]: r for r in json.loads(out)}
    root = model_description(fmu_path)
    settable = [v for v in root.find("ModelVariables") if v.get("causality") in ("parameter", "input")]
    assert set(listed) == {v.get("name") for v in settable}
    for variable in settable:
        record, value = listed[variable.get("name")], next(iter(variable))
        assert record["kind"].split()[0] == value.tag
        if value.tag == "Real":
            assert record["unit"] == value.get("unit") and float(record["default"]) == float(value.get("start"))
            for bound, word in (("min", ">"), ("max", "<")):  # a closed end the FMU declares is in the text
                if value.get(bound) is not None:
                    assert f"{float(value.get(bound)):g}" in record["allowed"], (record, bound, word)
        assert record["description"].startswith(variable.get("description"))
        assert record["allowed"]
    # the text form: one block per parameter, with the range
    code, text, _ = run_cli(["parameters", "balancer_mass_1", "side_force_model"])
    assert code == 0
    assert re.search(r"^balancer_mass_1 +0 kg  \[Real; design variable\]$", text, re.M)
    assert "allowed: a finite number in [0, 1] kg" in text
    assert "allowed: 0 (eq. 7-8 as printed) or 1 (reaction couple about the crank axis)" in text


def test_a_misspelt_parameter_points_to_the_listing(fmu_path, tmp_path):
    code, _, err = run_cli(["run", "--fmu", str(fmu_path), "--out", str(tmp_path / "r"), *QUICK,
                            "--set", "engine_mas=200"])
    assert code == 2
    assert "unknown parameter 'engine_mas' of EngineMount; did you mean engine_mass" in err
    assert "(`engine-mount parameters` lists them)" in err
    code, _, err = run_cli(["parameters", "bor"])
    assert code == 2 and "unknown parameter(s) bor; did you mean bore?" in err


# -- output directories ---------------------------------------------------------------------------
def test_a_rejected_run_leaves_no_directory_behind(fmu_path, tmp_path):
    out = tmp_path / "new" / "results"
    code, _, err = run_cli(["run", "--fmu", str(fmu_path), "--out", str(out), *QUICK, "--set", "crank_mass=-1"])
    assert code == 2 and "crank_mass = -1 kg is not allowed" in err
    assert not (tmp_path / "new").exists()
    code, _, err = run_cli(["study", "--fmu", str(fmu_path), "--resume", str(tmp_path / "missing"), *QUICK])
    assert code == 2 and "no checkpoint.json there" in err
    assert not (tmp_path / "missing").exists()


@pytest.fixture(scope="module")
def finished_run(fmu_path, tmp_path_factory):
    out = tmp_path_factory.mktemp("finished") / "run"
    code, printed, _ = run_cli(["run", "--fmu", str(fmu_path), "--out", str(out), *QUICK,
                                "--set", "gas_pressure_scale=0.5"])
    assert code == 0
    return out, printed


def test_an_earlier_result_is_kept_unless_overwrite(fmu_path, finished_run, tmp_path):
    out = tmp_path / "run"
    assert run_cli(["run", "--fmu", str(fmu_path), "--out", str(out), *QUICK])[0] == 0
    (out / "notes.txt").write_text("my notes")
    before = (out / "results.json").read_bytes()
    code, _, err = run_cli(["run", "--fmu", str(fmu_path), "--out", str(out), *QUICK, "--seed", "7"])
    assert code == 2 and "already holds checkpoint.json, results.json" in err and "--overwrite" in err
    assert (out / "results.json").read_bytes() == before and (out / "notes.txt").exists()
    # --overwrite with settings the FMU refuses: the earlier result is still there afterwards
    code, _, err = run_cli(["run", "--fmu", str(fmu_path), "--out", str(out), *QUICK, "--overwrite",
                            "--set", "solver_step=0.01"])
    assert code == 2 and "solver_step" in err
    assert (out / "results.json").read_bytes() == before and (out / "notes.txt").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["run"]  # nothing left beside it
    code, _, _ = run_cli(["run", "--fmu", str(fmu_path), "--out", str(out), *QUICK, "--seed", "7", "--overwrite"])
    assert code == 0
    results = json.loads((out / "results.json").read_text())
    assert results["settings"]["seed"] == 7 and not (out / "notes.txt").exists()
    # --overwrite never removes a directory that holds no result of this tool
    other = tmp_path / "elsewhere"
    other.mkdir()
    (other / "thesis.tex").write_text("\\begin{document}")
    assert run_cli(["run", "--fmu", str(fmu_path), "--out", str(other), *QUICK, "--overwrite"])[0] == 0
    assert (other / "thesis.tex").exists()


def test_resuming_a_complete_study_says_so_and_changes_nothing(fmu_path, finished_run):
    out, _ = finished_run
    before = {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in out.iterdir()}
    code, printed, err = run_cli(["study", "--fmu", str(fmu_path), "--resume", str(out), "--no-progress"])
    assert code == 0 and printed == ""
    assert err.strip() == (f"engine-mount study: the study in {out} is complete; nothing to continue (its results "
                           "are unchanged)")
    assert {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in out.iterdir()} == before


def fail_inside(out: Path, error: BaseException, write: str | None = None) -> None:
    with output_directory(out, overwrite=False, what="x"):
        assert out.is_dir()
        if write:
            (out / write).write_text("{}")
        raise error


def test_output_directory_removes_what_it_made_when_the_command_fails(tmp_path):
    out = tmp_path / "a" / "b"
    with pytest.raises(UsageError):
        fail_inside(out, UsageError("the FMU rejects these settings"))
    assert not (tmp_path / "a").exists()
    with pytest.raises(KeyboardInterrupt):  # a result exists: it stays, to be resumed
        fail_inside(out, KeyboardInterrupt(), write="checkpoint.json")
    assert (out / "checkpoint.json").exists()


# -- Ctrl-C ---------------------------------------------------------------------------------------
def interrupted(*_):
    raise KeyboardInterrupt


def test_ctrl_c_names_resume_only_when_there_is_a_checkpoint(tmp_path, capsys):
    assert report_errors("study", interrupted, None, resumable=tmp_path) == 130
    assert capsys.readouterr().err == "engine-mount study: interrupted; nothing was saved\n"
    (tmp_path / "checkpoint.json").write_text("{}")
    assert report_errors("study", interrupted, None, resumable=tmp_path) == 130
    assert capsys.readouterr().err == (f"engine-mount study: interrupted; continue with: engine-mount study --resume "
                                       f"{tmp_path}\n")
    assert report_errors("sweep", interrupted, None) == 130
    assert capsys.readouterr().err == "engine-mount sweep: interrupted; nothing was saved\n"


def test_a_missing_optional_package_names_its_extra(capsys):
    def needs_dask(_):
        raise ModuleNotFoundError("No module named 'distributed'", name="distributed")

    assert report_errors("study", needs_dask, None) == 2
    assert capsys.readouterr().err == ("engine-mount study: error: this needs the optional package 'distributed': "
                                       "pip install 'engine-mount-aca[dask]'\n")


# -- what a run prints and writes --------------------------------------------------------------------
def test_the_progress_bar_counts_iterations_and_cumulative_evaluations(fmu_path, tmp_path):
    out = tmp_path / "progress"
    result = subprocess.run([sys.executable, "-m", "optimize", "run", "--fmu", str(fmu_path), "--out", str(out),
                             "--iterations", "4", "--runs", "2"], capture_output=True, text=True, timeout=300,
                            cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    final = result.stderr.replace("\r", "\n").strip().splitlines()[-1]
    results = json.loads((out / "results.json").read_text())
    evaluations = sum(r["evaluations"] for r in results["runs"])
    assert re.search(r"\b4/4 \[", final), final
    assert f"{evaluations} evaluations" in final


def test_table2_is_in_mm_and_names_the_objective_and_the_overrides(finished_run):
    out, printed = finished_run
    table = (out / "table2.md").read_text()
    assert "objective peak_dynamic_mount_displacement" in table
    assert "--set overrides: gas_pressure_scale=0.5" in table
    assert "**D_dyn [mm]**" in table and "D [mm]" in table and "F_dyn [N]" in table
    results = json.loads((out / "results.json").read_text())
    best = min(r["best"]["peak_dynamic_mount_displacement"] for r in results["runs"])
    assert f"{1e3 * best:.4f}" in table
    assert "Certified global optimum of the objective" in table
    assert "--set overrides: gas_pressure_scale=0.5" in printed


def test_the_convergence_overlay_shows_the_unbalanced_engine_the_optimum_and_the_gap(finished_run):
    from optimize import report

    out, _ = finished_run
    results = json.loads((out / "results.json").read_text())
    figure = report.overlay_figure(results)
    left, right = figure.axes
    labels = [line.get_label() for line in left.lines]
    assert "unbalanced engine" in labels and "certified optimum" in labels
    unbalanced = next(line for line in left.lines if line.get_label() == "unbalanced engine")
    assert unbalanced.get_ydata()[0] == pytest.approx(1e3 * results["unbalanced"]["peak_dynamic_mount_displacement"])
    means = [line for line in right.lines if line.get_label().startswith("Pc ")]
    assert right.get_yscale() == "log" and len(means) == len(results["combinations"])
    if all(r.get("polish") for r in results["runs"]):  # the polish is drawn: a step to the polished mean
        polished = np.mean([r["best"]["peak_dynamic_mount_displacement"] for r in results["runs"]])
        assert any(line.get_ydata()[-1] == pytest.approx(1e3 * polished, rel=1e-12) for line in left.lines)
    assert (out / "convergence_overlay.png").read_bytes()[:4] == b"\x89PNG"


# -- the FMU cache ----------------------------------------------------------------------------------
@pytest.mark.slow  # builds an FMU
def test_the_default_fmu_is_built_once_into_a_cache_keyed_by_version(tmp_path, monkeypatch):
    from optimize.fmu import cache

    monkeypatch.setenv(cache.CACHE_VARIABLE, str(tmp_path))
    said = []
    first = cache.cached_fmu(report=said.append)
    assert first.is_file() and first.parent.parent == tmp_path and len(said) == 1
    stamp = first.stat().st_mtime_ns
    assert cache.cached_fmu(report=said.append) == first and first.stat().st_mtime_ns == stamp and len(said) == 1
    assert first.parent.name.startswith(f"{cache.__version__}-")
    monkeypatch.setattr(cache, "__version__", "99.0.0")  # an upgrade: another key, another build
    assert cache.cached_fmu_path().parent.name.startswith("99.0.0-")
    assert cache.cached_fmu_path() != first


@pytest.mark.slow  # builds an FMU
def test_build_fmu_writes_where_it_is_told(tmp_path):
    code, out, _ = run_cli(["build-fmu", "--output", str(tmp_path / "x" / "EngineMount.fmu")])
    assert code == 0 and out.strip() == f"wrote {tmp_path / 'x' / 'EngineMount.fmu'}"
    root = model_description(tmp_path / "x" / "EngineMount.fmu")
    from optimize import __version__

    assert root.get("version") == __version__


def test_the_same_sources_build_the_same_bytes(fmu_path, tmp_path):
    """So that --resume, which compares FMUs by hash, accepts the same model built again."""
    from optimize.fmu.build import build

    assert build(tmp_path / "again.fmu", binary="native").read_bytes() == fmu_path.read_bytes()


def test_the_model_description_declares_the_design_space(fmu_path):
    """The spec's design space (masses [0, 1] kg, lead angles periodic over 360 deg), as the
    build writes it and the optimiser reads it."""
    from optimize.fmu.description import ModelInterface

    space = ModelInterface.read(fmu_path).design
    assert space.names == tuple(f"balancer_mass_{j}" for j in range(1, 5)) + tuple(
        f"balancer_lead_angle_{j}" for j in range(1, 5))
    assert space.lower.tolist() == [0.0] * 8 and space.upper.tolist() == [1.0] * 4 + [360.0] * 4
    assert space.periodic.tolist() == [False] * 4 + [True] * 4
    assert space.unbalanced.tolist() == [0.0] * 4 + [180.0] * 4
    masses = {v.get("name"): v.find("Real") for v in model_description(fmu_path).find("ModelVariables")
              if v.get("name", "").startswith("balancer_mass_")}
    assert all(r.get("min") == "0.0" and r.get("max") == "1.0" for r in masses.values())
    assert space.record([0.5, 0, 0, 0, -90.0, 370.0, 0, 0]) == {
        "balancer_mass": [0.5, 0.0, 0.0, 0.0], "balancer_lead_angle": [270.0, 10.0, 0.0, 0.0]}


@pytest.mark.slow  # builds an FMU
def test_the_repository_entry_point_builds_into_dist(tmp_path):
    """python build_fmu.py stays the checkout's entry point (a copy of it, so dist/ is not touched)."""
    environment = {**os.environ, "PYTHONPATH": str(REPOSITORY)}
    script = tmp_path / "build_fmu.py"
    script.write_text((REPOSITORY / "build_fmu.py").read_text())
    result = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300,
                            env=environment)
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "dist" / "EngineMount.fmu").is_file()
