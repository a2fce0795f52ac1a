"""Bad input and faults: every row of the table in docs/reliability.md is tried here."""
from __future__ import annotations

import hashlib
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import fmpy
import pytest
from test_fmu import Instance, assert_close

from fmu_src import parameters as P
from fmu_src.simulation import Simulation
from optimize.cli import main

REALS = [s.name for s in P.PARAMETERS if s.kind is float]
POSITIVE = [s.name for s in P.PARAMETERS if s.kind is float and s.exclusive_minimum and s.minimum == 0.0]


# --- the FMU ---------------------------------------------------------------------------------
def refused(instance: Instance, **values) -> str:
    """The error record of an initialisation with ``values`` on a reset instance, after checking
    that fmi2ExitInitializationMode and the next step answer fmi2Error."""
    return fresh(instance).refused_initialisation(**values)


@pytest.fixture(scope="module")
def instance(fmu_path):
    return Instance(fmu_path, name="reliability")


def fresh(instance: Instance) -> Instance:
    instance.slave.reset()
    instance.messages.clear()
    return instance


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf], ids=["nan", "+inf", "-inf"])
def test_non_finite_value_of_every_real_parameter(instance, bad):
    for name in REALS:
        message = refused(instance, **{name: bad})
        assert f"{name} = " in message and "finite" in message, message
    fresh(instance).initialise()
    assert math.isfinite(instance.run([0.01])[0]["peak_mount_displacement"])  # and the instance still works


@pytest.mark.parametrize("bad", [0.0, -2.5], ids=["zero", "negative"])
def test_zero_and_negative_masses_stiffnesses_lengths_inertias(instance, bad):
    for name in POSITIVE:
        message = refused(instance, **{name: bad})
        assert f"{name} = " in message and ("> 0" in message or "(0, " in message), message


@pytest.mark.parametrize("values, name, fragment", [
    ({"crank_radius": 0.15}, "crank_radius", "below rod_length = 0.12 m"),
    ({"solver_step": -1e-4}, "solver_step", "> 0 s"),
    ({"solver_step": 1e-3}, "solver_step", "at most 0.000494 s"),
    ({"pressure_trace_file": "/nonexistent/trace.csv"}, "pressure_trace_file", "readable CSV file"),
    ({"firing_angle_3": 90.0}, "firing_angle_3", "top dead centre"),
])
def test_rule_violations(instance, values, name, fragment):
    message = refused(instance, **values)
    assert name in message and fragment in message, message


def test_garbled_pressure_trace(instance, tmp_path):
    trace = tmp_path / "garbled.csv"
    trace.write_bytes(b"\x00\xff\xfe garbage \x89PNG\r\n")
    message = refused(instance, pressure_trace_file=str(trace))
    assert "pressure_trace_file" in message and str(trace) in message


@pytest.mark.parametrize("omega", [math.nan, math.inf, -10.0, 1e6])
def test_bad_speed_at_run_time_is_refused_and_changes_nothing(instance, omega):
    fresh(instance).initialise()
    instance.run([0.01])
    saved = instance.slave.getFMUstate()
    instance.set(omega=omega)
    message = instance.refused_step(0.01, 0.01)
    assert "omega = " in message and "rad/s" in message and "the step was not taken" in message
    if omega == -10.0:
        assert "omega = -10 rad/s is not allowed: a finite engine speed >= 0 rad/s" in message
    # FMI's error state until the state saved before (with omega = 159) is restored: then the run
    # continues exactly
    assert "not allowed after fmi2DoStep returned fmi2Error" in instance.refused_step(0.01, 0.01)
    instance.slave.setFMUstate(saved)
    instance.slave.freeFMUstate(saved)
    after = instance.run([0.01], start_time=0.01)[0]
    reference = Simulation({})
    reference.advance(0.02)
    assert_close(after, reference.outputs())


# --- the command line ------------------------------------------------------------------------------
def cli(capsys, *args) -> tuple[int, str]:
    code = main(list(args))
    return code, capsys.readouterr().err


SHORT = ["--iterations", "2", "--runs", "1", "--crossover", "0.6", "--mutation", "0.05", "--no-progress"]


def test_unknown_set_name(fmu_path, tmp_path, capsys):
    code, err = cli(capsys, "study", "--fmu", str(fmu_path), "--out", str(tmp_path), "--set", "bor=0.07", *SHORT)
    assert code == 2 and "unknown parameter 'bor'" in err and "bore" in err


@pytest.mark.parametrize("assignment, fragment", [
    ("bore=wide", "bore is Real, so the value must be a number"),
    ("start_in_steady_state=maybe", "must be true or false"),
    ("peak_mount_displacement=1", "is an output"),
    ("balancer_mass_1=0.3", "is a design variable"),
    ("bore=-1", "bore = -1 m is not allowed: a finite number > 0 m"),
])
def test_bad_set_values(fmu_path, tmp_path, capsys, assignment, fragment):
    code, err = cli(capsys, "study", "--fmu", str(fmu_path), "--out", str(tmp_path), "--set", assignment, *SHORT)
    assert code == 2 and fragment in err, err
    assert not (tmp_path / "results.json").exists()


def test_missing_fmu_file(tmp_path, capsys):
    code, err = cli(capsys, "study", "--fmu", str(tmp_path / "nope.fmu"), "--out", str(tmp_path / "o"), *SHORT)
    assert code == 2 and "nope.fmu" in err and "no such file" in err


def test_fmu_of_another_model(tmp_path, capsys):
    source = tmp_path / "Other.py"
    source.write_text("from pythonfmu import Fmi2Slave, Real, Fmi2Causality\n"
                      "class Other(Fmi2Slave):\n"
                      "    def __init__(self, **kw):\n"
                      "        super().__init__(**kw)\n"
                      "        self.y = 0.0\n"
                      "        self.register_variable(Real('y', causality=Fmi2Causality.output))\n"
                      "    def do_step(self, t, h):\n"
                      "        return True\n")
    subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(source), "-d", str(tmp_path)],
                   check=True, capture_output=True)
    code, err = cli(capsys, "study", "--fmu", str(tmp_path / "Other.fmu"), "--out", str(tmp_path / "o"), *SHORT)
    assert code == 2 and "is the FMU of model 'Other', not 'EngineMount'" in err


def test_not_an_fmu(tmp_path, capsys):
    fake = tmp_path / "fake.fmu"
    fake.write_text("not a zip")
    code, err = cli(capsys, "study", "--fmu", str(fake), "--out", str(tmp_path / "o"), *SHORT)
    assert code == 2 and "not a readable FMU" in err


def test_unwritable_out(fmu_path, tmp_path, capsys):
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    code, err = cli(capsys, "study", "--fmu", str(fmu_path), "--out", str(blocker / "sub"), *SHORT)
    assert code == 2 and "is not a writable directory" in err


def digest(directory: Path) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(directory.iterdir()) if p.is_file()}


def test_existing_study_is_never_overwritten(fmu_path, tmp_path, capsys):
    assert main(["study", "--fmu", str(fmu_path), "--out", str(tmp_path), *SHORT]) == 0
    before = digest(tmp_path)
    code, err = cli(capsys, "study", "--fmu", str(fmu_path), "--out", str(tmp_path), *SHORT, "--seed", "3")
    assert code == 2 and "already holds checkpoint.json" in err and "it is a study: continue it with --resume" in err
    assert digest(tmp_path) == before


def test_resume_without_a_checkpoint(fmu_path, tmp_path, capsys):
    code, err = cli(capsys, "study", "--fmu", str(fmu_path), "--resume", str(tmp_path), *SHORT)
    assert code == 2 and "no checkpoint.json" in err


def test_a_checkpoint_of_another_version_is_refused_and_left_alone(fmu_path, tmp_path, capsys):
    """A checkpoint of schema 3 (before the polish joined the optimiser's state) cannot be resumed."""
    assert main(["study", "--fmu", str(fmu_path), "--out", str(tmp_path), *SHORT]) == 0
    checkpoint = json.loads((tmp_path / "checkpoint.json").read_text())
    checkpoint["schema"] = "engine-mount-aca/checkpoint/3"
    (tmp_path / "checkpoint.json").write_text(json.dumps(checkpoint))
    before = digest(tmp_path)
    code, err = cli(capsys, "study", "--fmu", str(fmu_path), "--resume", str(tmp_path), "--no-progress")
    assert code == 2 and "checkpoint schema 'engine-mount-aca/checkpoint/3' is not" in err
    assert "a study of another version of this tool; start it again" in err and "Traceback" not in err
    assert digest(tmp_path) == before


# --- nothing lost: SIGKILL and resume -------------------------------------------------------------
STUDY = ["--iterations", "30", "--runs", "2", "--no-progress"]  # the paper's 3 x 3 grid, 18 runs


def test_a_killed_study_resumes_to_the_uninterrupted_result(fmu_path, tmp_path):
    command = [sys.executable, "-m", "optimize", "study", "--fmu", str(fmu_path)]
    reference = tmp_path / "uninterrupted"
    subprocess.run(command + ["--out", str(reference), *STUDY], check=True, capture_output=True, timeout=300)

    killed = tmp_path / "killed"
    process = subprocess.Popen(command + ["--out", str(killed), *STUDY], stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
    checkpoint = killed / "checkpoint.json"
    generation = 0
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and process.poll() is None:
        try:
            generation = json.loads(checkpoint.read_text())["generation"]
        except (FileNotFoundError, ValueError):
            generation = 0  # not written yet (a torn read is impossible: writes are atomic)
        if generation >= 8 and (killed / "results.json").exists():  # (written just after the checkpoint)
            break
        time.sleep(0.005)
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    saved = json.loads(checkpoint.read_text())
    partial = json.loads((killed / "results.json").read_text())
    assert partial["status"] == "running"  # each generation's results were on disk already
    # the kill must land mid-study (the checkpoint's generation is its longest run's: with the
    # runs shared with the study's helper, a group can be done while the others are not)
    complete = sum(run["complete"] for run in partial["runs"])
    assert saved["generation"] >= 8 and complete < len(partial["runs"]), (saved["generation"], complete)

    resumed = subprocess.run(command + ["--resume", str(killed), "--no-progress"], capture_output=True, text=True,
                             timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    assert (killed / "results.json").read_bytes() == (reference / "results.json").read_bytes()
    assert (killed / "table2.csv").read_bytes() == (reference / "table2.csv").read_bytes()


# --- misuse of the FMI interface by a master ----------------------------------------------------------
def test_setting_an_output_a_fixed_parameter_or_a_wrong_type_is_refused_and_changes_nothing(instance):
    fresh(instance).initialise()
    instance.run([0.01])
    before = instance.outputs()
    saved = instance.slave.getFMUstate()
    slave, vr = instance.slave, instance.vr
    for setter, name, value, fragment in [
            (slave.setReal, "peak_mount_displacement", 1.0, "peak_mount_displacement is an output and cannot be set"),
            (slave.setReal, "crank_mass", 9.0, "crank_mass is a fixed parameter"),       # after initialisation
            (slave.setBoolean, "bore", True, f"value reference {vr['bore']} is not a Boolean variable")]:
        with pytest.raises(fmpy.fmi1.FMICallException) as failure:
            setter([vr[name]], [value])
        assert failure.value.status == 3
        assert fragment in instance.errors()[-1]
        slave.setFMUstate(saved)  # the way out of FMI's error state without a reset
    slave.freeFMUstate(saved)
    assert instance.outputs() == before  # nothing changed, and the instance steps on
    after = instance.run([0.01], start_time=0.01)[0]
    reference = Simulation({})
    reference.advance(0.02)
    assert_close(after, reference.outputs())


def test_resume_with_another_fmu_is_refused(fmu_path, tmp_path, capsys):
    assert main(["study", "--fmu", str(fmu_path), "--out", str(tmp_path / "s"), *SHORT]) == 0
    other = tmp_path / "other.fmu"
    other.write_bytes(fmu_path.read_bytes() + b"\0")  # still a readable FMU, not the same file
    code, err = cli(capsys, "study", "--fmu", str(other), "--resume", str(tmp_path / "s"), "--no-progress")
    assert code == 2 and "is not the FMU this study was started with (sha256 differs)" in err


def test_unknown_objective_lists_the_allowed_ones(fmu_path, tmp_path, capsys):
    for command in ("run", "study", "compare"):
        code, err = cli(capsys, command, "--fmu", str(fmu_path), "--out", str(tmp_path / command), "--no-progress",
                        "--objective", "block_x")
        assert code == 2 and err.count("\n") == 1, err
        assert (f"engine-mount {command}: error: --objective block_x: 'block_x' is not a peak output of EngineMount; "
                "allowed: peak_mount_displacement, peak_dynamic_mount_displacement, peak_dynamic_mount_force") in err
        assert not (tmp_path / command / "results.json").exists()


def test_omega_and_set_omega_together_are_refused(fmu_path, tmp_path, capsys):
    code, err = cli(capsys, "run", "--fmu", str(fmu_path), "--out", str(tmp_path), "--omega", "100,200",
                    "--set", "omega=150", *SHORT[:2], "--no-progress")
    assert code == 2 and "--omega 100,200 and --set omega=150 both give the speed" in err


def test_a_speed_the_fmu_rejects_is_reported_with_the_speed(fmu_path, tmp_path, capsys):
    code, err = cli(capsys, "run", "--fmu", str(fmu_path), "--out", str(tmp_path), "--omega", "100,900",
                    *SHORT[:2], "--no-progress")
    assert code == 2 and "the FMU rejects these settings: at omega = 900 rad/s: " in err and "solver_step" in err


@pytest.mark.parametrize("command", ["run", "study", "compare"])
@pytest.mark.parametrize("speeds, fragment", [
    ("0,100", "argument --omega: 0 rad/s is not allowed: every speed must be finite and > 0 rad/s "
              "(a steady-state cycle needs a running engine)"),
    ("100,-5", "argument --omega: -5 rad/s is not allowed"),
    ("100,fast", "argument --omega: 'fast' is not a speed in rad/s (give W1,W2,...)"),
    ("100,nan", "argument --omega: nan rad/s is not allowed"),
    ("100,159,100", "argument --omega: 100 rad/s is listed twice"),
])
def test_bad_speed_lists(tmp_path, capsys, command, speeds, fragment):
    with pytest.raises(SystemExit) as stop:
        main([command, "--out", str(tmp_path), "--omega", speeds])
    assert stop.value.code == 2 and fragment in capsys.readouterr().err


@pytest.mark.parametrize("arguments, fragment", [
    (["--crossover", "1.5"], "argument --crossover: 1.5 is outside [0, 1]"),
    (["--mutation", "-0.1"], "argument --mutation: -0.1 is outside [0, 1]"),
    (["--iterations", "0"], "argument --iterations: 0 must be >= 1"),
    (["--workers", "two"], "argument --workers: 'two' is not an integer"),
    (["--set", "bore"], "argument --set: 'bore' is not NAME=VALUE"),
])
def test_option_values_out_of_range(tmp_path, capsys, arguments, fragment):
    with pytest.raises(SystemExit) as stop:
        main(["study", "--out", str(tmp_path), *arguments])
    assert stop.value.code == 2 and fragment in capsys.readouterr().err
