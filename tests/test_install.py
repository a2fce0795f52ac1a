"""A wheel install used as a user would: a fresh virtual environment, ``pip install`` of the
wheel (not editable), every command run from a directory that is not the checkout.

The FMU is built on first use into the per-user cache (here a temporary one), the FMU's own
binary and the doctor's C host come from the wheel's package data, ``compare`` finds cma."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPOSITORY = Path(__file__).resolve().parent.parent

# pip builds a wheel and installs it into a fresh virtual environment
pytestmark = pytest.mark.slow


def run(command, cwd, env, timeout=600):
    result = subprocess.run([str(c) for c in command], cwd=cwd, env=env, capture_output=True, text=True,
                            timeout=timeout)
    assert result.returncode == 0, f"{command}\n{result.stdout}\n{result.stderr}"
    return result


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(engine-mount of a fresh environment with the wheel installed, a work directory, its env)."""
    root = tmp_path_factory.mktemp("wheel_install")
    environment = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "VIRTUAL_ENV"))}
    environment["ENGINE_MOUNT_CACHE_DIR"] = str(root / "cache")
    run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", root / "wheels",
         REPOSITORY], root, environment)
    (wheel,) = (root / "wheels").glob("engine_mount_aca-*.whl")
    base = getattr(sys, "_base_executable", sys.executable)
    run([base, "-m", "venv", root / "env"], root, environment)
    run([root / "env" / "bin" / "pip", "install", "-q", wheel], root, environment)
    work = root / "work"
    work.mkdir()
    return root / "env" / "bin" / "engine-mount", work, environment


def test_the_wheel_holds_the_sources_the_fmu_and_the_doctor_need(installed):
    engine_mount, work, environment = installed
    python = engine_mount.parent / "python"
    listing = run([python, "-c", "import importlib.resources as r, json; print(json.dumps(["
                   "str(r.files('fmu_src') / 'native' / 'loader.c'), "
                   "str(r.files('optimize.fmu') / 'c_host' / 'host.c')]))"], work, environment)
    for path in json.loads(listing.stdout):
        assert Path(path).is_file() and "site-packages" in path


def test_the_wheel_carries_both_compiled_parts_of_the_hot_path(installed):
    """pip builds the peak kernel and the driver's calls from C into the wheel (where a compiler
    is: both are optional), and the installed package imports them from site-packages."""
    import shutil

    if not any(shutil.which(name) for name in ("cc", "gcc", "clang")):
        pytest.skip("no C compiler here")
    engine_mount, work, environment = installed
    python = engine_mount.parent / "python"
    found = run([python, "-c", "import json, fmu_src._peak as k, optimize.fmu._design_calls as c; "
                 "print(json.dumps([k.__file__, c.__file__]))"], work, environment)
    for path in json.loads(found.stdout):
        assert path.endswith(".abi3.so") and "site-packages" in path


def test_an_installed_run_builds_the_fmu_into_the_cache_and_runs_from_any_directory(installed):
    engine_mount, work, environment = installed
    result = run([engine_mount, "run", "--iterations", "2", "--out", "run", "--no-progress"], work, environment)
    assert "building EngineMount.fmu into the cache" in result.stderr
    (fmu,) = Path(environment["ENGINE_MOUNT_CACHE_DIR"]).glob("*/EngineMount.fmu")
    results = json.loads((work / "run" / "results.json").read_text())
    assert results["status"] == "complete" and results["settings"]["objective"] == "peak_dynamic_mount_displacement"
    again = run([engine_mount, "run", "--iterations", "2", "--out", "run", "--no-progress", "--overwrite"],
                work, environment)
    assert "building" not in again.stderr  # the cached FMU is reused
    assert json.loads((work / "run" / "results.json").read_text())["runs"] == results["runs"]


def test_installed_commands_answer(installed):
    engine_mount, work, environment = installed
    listed = json.loads(run([engine_mount, "parameters", "--json", "side_force_model"], work, environment).stdout)
    assert listed[0]["allowed"] == "0 (eq. 7-8 as printed) or 1 (reaction couple about the crank axis)"
    built = run([engine_mount, "build-fmu", "--output", "mine/EngineMount.fmu"], work, environment)
    assert (work / "mine" / "EngineMount.fmu").is_file() and "wrote" in built.stdout
    doctor = run([engine_mount, "doctor"], work, environment)
    assert "All checks passed." in doctor.stdout
    compared = run([engine_mount, "compare", "--budgets", "40", "--seeds", "1", "--optimizers", "aca", "cma_es",
                    "--reference-starts", "4", "--out", "compare", "--no-progress"], work, environment)
    assert "CMA-ES (cma)" in compared.stdout
