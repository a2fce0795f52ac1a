"""EngineMount.fmu in any FMI host: the FMU's own Linux binary (fmu_src/native/).

No crash at exit (200 exits of a C host returning from main, 20 Ctrl-C to running studies), FMI
status codes (fmi2Error from the call that cannot proceed, recovery by fmi2Reset, the host
survives), a host without Python needing no environment, clear failures when the FMU's Python
is incomplete, the fallback to pythonfmu's stock binary, and the binary's side of pythonfmu's
contract (Integer, Boolean, String, statuses, logging) on a small model of its own.

The C host (`host`) and the session FMU unzipped for it (`extracted`) are fixtures of conftest.py.
"""
from __future__ import annotations

import collections
import concurrent.futures
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import fmpy
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from test_fmu import Instance, assert_close

from fmu_src.simulation import REAL_OUTPUT_NAMES, Simulation
from optimize.fmu import build as build_fmu
from optimize.fmu import native_host
from optimize.fmu.driver import make_callbacks

REPOSITORY = Path(__file__).resolve().parent.parent

# every test here compiles C, builds an FMU or spawns a host process
pytestmark = pytest.mark.slow
STEP = 0.001


def fmpy_rows(fmu_path, steps, values=None, step=STEP):
    """Outputs at the start and after each step of a fresh fmpy instance: the reference."""
    instance = Instance(fmu_path, name="reference")
    instance.initialise(**(values or {}))
    rows = [{"time": 0.0, **instance.outputs()}]
    for k, row in enumerate(instance.run([step] * steps), start=1):
        rows.append({"time": k * step, **row})
    instance.slave.terminate()
    instance.slave.freeInstance()
    return rows


# --- 1. no crash at exit -----------------------------------------------------------------------------
EXIT_RUNS = 200


def test_a_c_host_returning_from_main_never_crashes_at_exit(host, extracted, fmu_path):
    """Instantiate, step, terminate, free, dlclose and return from main(): every exit handler and
    library destructor runs (with numpy's and OpenBLAS's in the process). Two at a time."""
    command = native_host.host_command(host, extracted, step=STEP, steps=1, outputs=["peak_mount_displacement"])
    env = native_host.bare_environment()

    def once(_):
        return subprocess.run(command, env=env, capture_output=True, text=True, timeout=120)

    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        results = list(pool.map(once, range(EXIT_RUNS)))
    statuses = collections.Counter(result.returncode for result in results)
    crashed = [result for result in results if result.returncode != 0 or result.stderr]
    assert not crashed, (f"{len(crashed)} of {EXIT_RUNS} exits failed or crashed (exit statuses {dict(statuses)}); "
                         f"first stderr: {crashed[0].stderr[-2000:]}")
    expected = fmpy_rows(fmu_path, 1)[-1]["peak_mount_displacement"]
    assert {native_host.parse_csv(r.stdout)[0][-1]["peak_mount_displacement"] for r in results} == {expected}
    print(f"0 crashes in {EXIT_RUNS} exits of the C host returning from main")


STUDY = ["--iterations", "200", "--runs", "2", "--no-progress"]  # the paper's 3 x 3 grid: far from done
INTERRUPTED = "engine-mount study: interrupted; continue with: engine-mount study --resume {out}"


def interrupt_study(fmu_path, out: Path, workers: int, delay: float) -> tuple[int, str]:
    """Start a study in its own process group (a terminal's foreground job), wait until it has
    written its first checkpoint, then Ctrl-C it: SIGINT to the whole group, as a terminal sends."""
    command = [sys.executable, "-m", "optimize", "study", "--fmu", str(fmu_path), "--out", str(out),
               "--workers", str(workers), *STUDY]
    process = subprocess.Popen(command, cwd=REPOSITORY, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               start_new_session=True)
    deadline = time.monotonic() + 120
    while not (out / "checkpoint.json").exists() and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(delay)
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGINT)
    _, err = process.communicate(timeout=120)
    return process.returncode, err


def test_ctrl_c_stops_a_running_study_with_status_130_and_one_line(fmu_path, tmp_path):
    """10 Ctrl-C to a one-worker study (the FMU runs in the CLI's process: the interrupt lands in
    the FMU's Python code or around it) and 10 to a two-worker study (workers ignore SIGINT, the
    parent shuts the pool down): no crash, no traceback, exit status 130. Three at a time."""
    cases = [(workers, 0.047 * k) for workers in (1, 2) for k in range(10)]

    def once(index_case):
        index, (workers, delay) = index_case
        out = tmp_path / f"study{index}"
        return workers, delay, out, *interrupt_study(fmu_path, out, workers, delay)

    with concurrent.futures.ThreadPoolExecutor(3) as pool:
        outcomes = list(pool.map(once, enumerate(cases)))
    wrong = [(w, round(d, 3), code, err[-1500:]) for w, d, out, code, err in outcomes
             if code != 130 or err.strip().splitlines() != [INTERRUPTED.format(out=out)]]
    assert not wrong, f"{len(wrong)} of {len(cases)} interrupted studies went wrong: {wrong[:3]}"
    print(f"{len(cases)} Ctrl-C (10 with 1 worker, 10 with 2): 0 crashes, all exit status 130")


def test_ctrl_c_inside_the_fmu_reaches_a_python_host_and_the_instance_recovers(fmu_path, tmp_path):
    """SIGINT while the FMU's Python code runs a long step in the host's main thread: the step ends
    with fmi2Error, the host's interpreter still gets its KeyboardInterrupt, reset works."""
    script = tmp_path / "interrupt.py"
    script.write_text(f"""
import os, signal, sys
sys.path[:0] = [{str(REPOSITORY)!r}, {str(REPOSITORY / "tests")!r}]
from test_fmu import Instance
instance = Instance({str(fmu_path)!r})
instance.initialise(start_in_steady_state=False)
signal.signal(signal.SIGALRM, lambda *_: os.kill(os.getpid(), signal.SIGINT))
signal.setitimer(signal.ITIMER_REAL, 0.2)
try:
    instance.slave.doStep(0.0, 120.0)  # about 3 s of RK4 steps: the interrupt lands inside
    print("not interrupted")
except KeyboardInterrupt:
    print("KeyboardInterrupt")
print(instance.errors()[-1])
instance.slave.reset()
instance.initialise()
print(repr(instance.run([0.01])[0]["peak_mount_displacement"]))
""", encoding="utf-8")
    result = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0] == "KeyboardInterrupt"
    assert lines[1].startswith("fmi2DoStep was interrupted (KeyboardInterrupt)")
    reference = Simulation({})
    reference.advance(0.01)
    assert float(lines[2]) == reference.outputs()["peak_mount_displacement"]


# --- 2. FMI status codes ----------------------------------------------------------------------------
def test_an_invalid_parameter_fails_initialisation_in_a_c_host_with_the_name_and_range(host, extracted):
    result = native_host.run(host, extracted, step=STEP, steps=3, values={"engine_mass": -250.0}, logging=True)
    assert result.returncode == 5, result.explain()
    assert ("[fmi2Error] host (logStatusError): Initialisation failed: engine_mass = -250 kg is not allowed: "
            "a finite number > 0 kg") in result.stderr
    assert "host: fmi2ExitInitializationMode returned fmi2Error" in result.stderr


@pytest.mark.parametrize(
    "name, value, message",
    [
        (
            "omega",
            -10.0,
            "omega = -10 rad/s is not allowed: a finite engine speed >= 0 rad/s (0 = engine stopped); "
            "the step was not taken",
        ),
        (
            "balancer_mass_1",
            2.0,
            "balancer_mass_1 = 2 kg is not allowed: a finite number in [0, 1] kg; the step was not taken",
        ),
    ],
)
def test_a_bad_input_or_tunable_parameter_fails_the_step_and_reset_gives_a_fresh_instances_numbers(
        host, extracted, fmu_path, name, value, message):
    steps, bad_step = 8, 4
    # run 1: the value set before step 4 is refused; fmi2Reset; run 2 on the same instance
    result = native_host.run(host, extracted, step=STEP, steps=steps, runs=2, reuse=True, continue_after_error=True,
                             at=[(1, bad_step, name, value)])
    assert result.returncode == 0, result.stderr  # the host lived on and the second run succeeded
    assert f"[fmi2Error] host (logStatusError): {message}\n" in result.stderr
    assert f"host: fmi2DoStep(t = {(bad_step - 1) * STEP!r}" in result.stderr and "returned fmi2Error" in result.stderr
    assert "host: run 1 failed (exit status 5)" in result.stderr
    reference = fmpy_rows(fmu_path, steps)
    first, second = result.runs
    assert len(first) == bad_step  # the start and the steps before the refused one
    for got, expected in zip(first, reference, strict=False):
        assert_close(got, expected)
    fresh = native_host.run(host, extracted, step=STEP, steps=steps)  # a fresh instance, another process
    assert fresh.returncode == 0, fresh.stderr
    assert second == fresh.rows  # after fmi2Reset: bit for bit a fresh instance
    for got, expected in zip(second, reference, strict=True):
        assert_close(got, expected)


def test_fmpy_gets_fmi2Error_for_a_bad_tunable_parameter_and_the_instance_recovers_after_reset(fmu_path):
    instance = Instance(fmu_path)
    instance.initialise()
    instance.run([0.01])
    instance.set(balancer_mass_2=1.5)
    assert "balancer_mass_2 = 1.5 kg is not allowed: a finite number in [0, 1] kg" in instance.refused_step(0.01, 0.01)
    instance.slave.reset()
    instance.initialise(balancer_mass_2=0.5)
    got = instance.run([0.01, 0.01])[-1]
    reference = Simulation({"balancer_mass_2": 0.5})
    reference.advance(0.02)
    assert_close(got, reference.outputs())


def test_fmi2Reset_resets_the_slave_in_place_and_makes_a_new_one_if_that_fails(fmu_path):
    """fmi2Reset keeps the slave object (its _fmi2_reset) and gives a new instance's numbers; if
    _fmi2_reset raises, the binary logs a warning, answers fmi2Warning and makes a new object,
    which gives them too."""
    import gc

    name = "reset-in-place"

    def slaves():  # the FMU's slave objects of this instance (the FMU's copy of the class)
        return [o for o in gc.get_objects() if type(o).__name__ == "EngineMount" and hasattr(o, "_fmi2_reset")
                and getattr(o, "instance_name", None) == name and type(o).__module__ != "fmu_src.EngineMount"]

    instance = Instance(fmu_path, name=name)
    instance.initialise(crank_mass=3.0, balancer_mass_1=0.3)
    instance.run([0.01])
    (slave,) = slaves()
    instance.slave.reset()
    assert slaves() == [slave]  # the same object, reset in place
    reference = Simulation({"balancer_mass_2": 0.5})
    reference.advance(0.02)
    instance.initialise(balancer_mass_2=0.5)
    assert_close(instance.run([0.01, 0.01])[-1], reference.outputs())
    model = type(slave)
    original = model._fmi2_reset

    def broken(self):  # this object's reset fails; a new object (whose __init__ calls it too) is made
        if self is slave:
            raise RuntimeError("no reset in place today")
        original(self)

    model._fmi2_reset = broken
    try:
        status = instance.slave.dll.fmi2Reset(instance.slave.component)
    finally:
        model._fmi2_reset = original
    assert status == 1  # fmi2Warning
    assert instance.messages[-1] == (1, "logStatusWarning", "fmi2Reset: the model's _fmi2_reset() failed (no reset "
                                     "in place today); a new model object is made instead")
    assert [o for o in slaves() if o is not slave]  # a new object
    instance.initialise(balancer_mass_2=0.5)
    assert_close(instance.run([0.01, 0.01])[-1], reference.outputs())
    instance.slave.freeInstance()


# --- 3. and 5. the Python of a host without Python ------------------------------------------------------
def _copy(extracted: native_host.ExtractedFMU, directory: Path) -> native_host.ExtractedFMU:
    shutil.copytree(extracted.directory, directory, symlinks=True,
                    ignore=shutil.ignore_patterns("__pycache__"))
    return native_host.ExtractedFMU(directory, extracted.guid, extracted.variables)


def _numpy_only(directory: Path) -> Path:
    """A package directory with numpy (and its bundled libraries) but no scipy."""
    import numpy

    site_packages = Path(numpy.__file__).resolve().parent.parent
    directory.mkdir()
    for entry in site_packages.iterdir():
        if entry.name.startswith("numpy"):
            (directory / entry.name).symlink_to(entry)
    return directory


def _broken_standard_library(directory: Path) -> Path:
    """A home whose lib/python3.X looks complete but whose encodings package cannot be imported:
    Py_InitializeFromConfig itself fails (a PyStatus error, not a missing file)."""
    version = f"python{sys.version_info.major}.{sys.version_info.minor}"
    (directory / "lib" / version / "encodings").mkdir(parents=True)
    (directory / "lib" / version / "os.py").write_text("", encoding="utf-8")
    (directory / "lib" / version / "encodings" / "__init__.py").write_text("raise ImportError('broken')\n")
    return directory


UNUSABLE_PYTHON = {
    # case: (environment variables (callable of tmp_path), fragments of the message)
    "no numpy": (lambda tmp: {"ENGINE_MOUNT_PYTHON_PATH": str(tmp)},
                 ["EngineMount needs numpy, which the Python", "cannot import (No module named 'numpy'",
                  "-m pip install 'numpy>=1.26,<3'", "ENGINE_MOUNT_PYTHON_PATH"]),
    "no libpython": (lambda tmp: {"ENGINE_MOUNT_PYTHON_LIBRARY": str(tmp / "libpython3.11.so")},
                     ["EngineMount cannot start Python: cannot load libpython", "(from ENGINE_MOUNT_PYTHON_LIBRARY)",
                      "cannot open shared object file"]),
    "not a libpython": (lambda tmp: {"ENGINE_MOUNT_PYTHON_LIBRARY": "{fmu}/binaries/linux64/EngineMount.so"},
                        ["EngineMount.so is not a usable libpython", "it has no Py_IsInitialized"]),
    "a home without a standard library": (lambda tmp: {"ENGINE_MOUNT_PYTHON_HOME": str(tmp)},
                                          ["EngineMount cannot start Python: the Python home", "holds no standard "
                                           "library of Python", "set ENGINE_MOUNT_PYTHON_HOME"]),
    "a standard library that cannot start": (lambda tmp: {"ENGINE_MOUNT_PYTHON_HOME":
                                                          str(_broken_standard_library(tmp))},
                                             ["failed to start: init_fs_encoding: failed to get the Python codec"]),
}


def test_a_python_with_numpy_alone_runs_the_fmu(host, extracted, tmp_path):
    """The physics imports numpy only: with a package directory holding numpy and no scipy the
    C host gets the same outputs as with the full environment."""
    packages = {"ENGINE_MOUNT_PYTHON_PATH": str(_numpy_only(tmp_path / "packages"))}
    alone = native_host.run(host, extracted, step=STEP, steps=3, env=native_host.bare_environment(packages))
    assert alone.returncode == 0, alone.explain() + "\n" + alone.stderr
    full = native_host.run(host, extracted, step=STEP, steps=3)
    assert full.returncode == 0 and alone.rows and alone.rows == full.rows


@pytest.mark.parametrize("case", list(UNUSABLE_PYTHON))
def test_an_unusable_python_gives_null_and_a_message_never_a_crash(host, extracted, tmp_path, case):
    variables, fragments = UNUSABLE_PYTHON[case]
    env = native_host.bare_environment({name: value.format(fmu=extracted.directory)
                                        for name, value in variables(tmp_path).items()})
    for logging in (False, True):  # the message reaches the logger whether or not logging is on
        result = native_host.run(host, extracted, step=STEP, steps=1, env=env, logging=logging)
        assert result.returncode == 4, result.explain() + "\n" + result.stderr  # fmi2Instantiate returned NULL
        assert result.stdout == ""
        assert result.stderr.count("[fmi2Error] host (logStatusError): ") == 1, result.stderr
        for fragment in fragments:
            assert fragment in result.stderr, result.stderr
        assert result.stderr.endswith("host: fmi2Instantiate returned NULL\n")
    print(f"--- {case}:\n{result.stderr}")


def test_the_python_can_be_changed_by_editing_the_resources_file(host, extracted, tmp_path):
    copy = _copy(extracted, tmp_path / "fmu")
    environment = copy.directory / native_host.PYTHON_ENVIRONMENT
    lines = environment.read_text(encoding="utf-8").splitlines()
    packages = tmp_path / "empty"
    packages.mkdir()
    environment.write_text("\n".join(f"path={packages}" if line.startswith("path=") else line for line in lines) + "\n")
    result = native_host.run(host, copy, step=STEP, steps=1)
    assert result.returncode == 4
    assert "EngineMount needs numpy" in result.stderr and f"packages searched in: {packages})" in result.stderr


# --- the fallback: pythonfmu's stock binary -----------------------------------------------------------
def test_without_a_compiler_the_build_warns_and_ships_pythonfmus_binary_which_still_runs(fmu_path, tmp_path,
                                                                                          monkeypatch, host):
    import pythonfmu

    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    with pytest.raises(build_fmu.NativeBinaryUnavailable, match="is not a program on PATH"):
        build_fmu.build(tmp_path / "strict" / "EngineMount.fmu", binary="native")
    stock = tmp_path / "EngineMount.fmu"
    with pytest.warns(build_fmu.BinaryWarning, match="gets pythonfmu's stock Linux binary"):
        build_fmu.build(stock)
    assert not native_host.has_own_binary(stock) and native_host.recorded_python(stock) is None
    with zipfile.ZipFile(stock) as archive:
        shipped = archive.read("binaries/linux64/EngineMount.so")
    assert shipped == (Path(pythonfmu.__file__).parent / "resources/binaries/linux64/libpythonfmu-export.so"
                       ).read_bytes()
    # fmpy runs it and gets the numbers of the FMU's own binary. In a child process that skips the
    # exit handlers: pythonfmu's binary can corrupt the heap in them (docs/fmi-tools.md)
    script = (
        f"import fmpy, json, os\n"
        f"options = dict(stop_time=0.02, output_interval=0.001, start_values={{'balancer_mass_1': 0.4}})\n"
        f"own = fmpy.simulate_fmu({str(fmu_path)!r}, **options)\n"
        f"fallback = fmpy.simulate_fmu({str(stock)!r}, **options)\n"
        f"print(json.dumps([[list(map(float, r[n])) for n in {list(REAL_OUTPUT_NAMES)!r}] for r in (own, fallback)]))\n"
        f"os._exit(0)\n"
    )
    compared = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert compared.returncode == 0, compared.stderr
    own, fallback = json.loads(compared.stdout)
    assert fallback == own and len(own[0]) == 21
    # and so does a host without Python given the stock binary's environment (docs/fmi-tools.md)
    extracted = native_host.extract(stock, tmp_path / "unzipped")
    result = native_host.run(host, extracted, step=STEP, steps=20, extra_arguments=["--exit-immediately"])
    assert result.returncode == 0, result.stderr
    reference = fmpy_rows(fmu_path, 20)
    for got, expected in zip(result.rows, reference, strict=True):
        assert_close(got, expected)
    # the command line says it in one line
    monkeypatch.setenv("PATH", "/nonexistent")
    command = subprocess.run(
        [sys.executable, str(REPOSITORY / "build_fmu.py"), "--output", str(tmp_path / "cli.fmu")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert command.returncode == 0, command.stderr
    assert command.stderr.startswith(
        f"engine-mount build-fmu: warning: CC={str(tmp_path / 'no-such-cc')!r} is not a program"
    )
    # the doctor explains the fallback: the environment lines, proven by the C host
    monkeypatch.delenv("CC")
    doctor = subprocess.run([sys.executable, "-m", "optimize", "doctor", "--fmu", str(stock)], capture_output=True,
                            text=True, timeout=300, cwd=REPOSITORY, env={**os.environ, "PATH": native_host.BARE_PATH})
    assert doctor.returncode == 0, doctor.stdout + doctor.stderr
    assert "Binary: pythonfmu's stock one" in doctor.stdout
    assert f"export PYTHONHOME={sys.base_prefix}" in doctor.stdout and "export LD_PRELOAD=" in doctor.stdout
    assert "PASS  C host (clean environment, exactly the lines above)" in doctor.stdout


# --- the binary's side of pythonfmu's contract, on a small model -----------------------------------------
COUNTER = '''
from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Status


class Counter(Fmi2Slave):
    """count += increment per step; level = count * step; increment < 0 refused, 7 warns, 99 raises."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.count, self.increment, self.enabled, self.label, self.level = 0, 1, True, "start", 0.0
        self.register_variable(Integer("count", causality=Fmi2Causality.output, variability=Fmi2Variability.discrete))
        self.register_variable(Integer("increment", causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.tunable))
        self.register_variable(Boolean("enabled", causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.tunable))
        self.register_variable(String("label", causality=Fmi2Causality.parameter,
                                      variability=Fmi2Variability.tunable))
        self.register_variable(Real("level", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        if self.increment < 0:
            self.log(f"increment = {self.increment} is not allowed: >= 0", Fmi2Status.error, "logStatusError")
            return Fmi2Status.error
        if self.increment == 99:
            raise RuntimeError("increment 99 means 100% # boom")
        if not self.enabled:
            return False
        self.count += self.increment
        self.level = self.count * step_size
        self.log(f"count is {self.count}", Fmi2Status.ok, "logAll")
        if self.increment == 7:
            self.log("seven is a lot", Fmi2Status.warning, "logStatusWarning")
            return Fmi2Status.warning
        return True
'''


@pytest.fixture(scope="module")
def counter(tmp_path_factory):
    """Counter.fmu: pythonfmu's build, its Linux binary replaced by this project's."""
    directory = tmp_path_factory.mktemp("counter")
    source = directory / "Counter.py"
    source.write_text(COUNTER, encoding="utf-8")
    subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(source), "-d", str(directory / "raw")],
                   check=True, capture_output=True, timeout=300)
    raw = directory / "raw" / "Counter.fmu"
    guid = fmpy.read_model_description(str(raw)).guid
    replacements = build_fmu.compile_native_binary(directory / "native", guid, "Counter")
    fmu = directory / "Counter.fmu"
    build_fmu.rewrite_fmu(raw, fmu, replacements)
    unzipped = directory / "unzipped"
    fmpy.extract(str(fmu), str(unzipped))
    return fmu, unzipped, fmpy.read_model_description(str(fmu))


class Counter:
    def __init__(self, counter, logging=True):
        fmu, unzipped, description = counter
        self.vr = {v.name: v.valueReference for v in description.modelVariables}
        self.messages = []
        self.slave = FMU2Slave(guid=description.guid, unzipDirectory=str(unzipped), modelIdentifier="Counter",
                               instanceName="counter")
        self.slave.instantiate(callbacks=make_callbacks(self.messages), loggingOn=logging)
        self.slave.setupExperiment(startTime=0.0)
        self.slave.enterInitializationMode()
        self.slave.exitInitializationMode()
        self.time = 0.0

    def raw(self, function, *args):
        """The status of an FMI call (fmpy's wrappers raise for fmi2Discard and worse)."""
        return self.slave._functions[function](self.slave.component, *args)  # noqa: SLF001

    def step(self, h=0.5):
        status = self.raw("fmi2DoStep", self.time, h, 1)
        if status <= 1:
            self.time += h
        return status

    def get(self, name):
        kind = {"count": "Integer", "increment": "Integer", "enabled": "Boolean", "label": "String"}.get(name, "Real")
        value = getattr(self.slave, f"get{kind}")([self.vr[name]])[0]
        return value.decode("utf-8") if kind == "String" else value


def test_integers_booleans_and_strings_pass_through_the_binary(counter, host):
    model = Counter(counter)
    model.slave.setInteger([model.vr["increment"]], [3])
    model.slave.setString([model.vr["label"]], ["héllo # 5 %"])
    assert (model.step(), model.step()) == (0, 0)
    assert model.get("count") == 6 and model.get("level") == 6 * 0.5
    assert model.get("label") == "héllo # 5 %" and model.get("enabled") == 1
    model.slave.setBoolean([model.vr["enabled"]], [False])
    assert model.step() == 2 and model.get("count") == 6  # False from do_step: fmi2Discard, nothing done
    model.slave.setBoolean([model.vr["enabled"]], [True])
    assert model.step() == 0 and model.get("count") == 9  # Discard is no error state
    assert model.slave.getRealStatus(2) == 1.5  # fmi2LastSuccessfulTime: three steps of 0.5 s
    model.slave.freeInstance()
    # the C host: fmi2SetInteger / fmi2GetInteger from a process without Python
    extracted = native_host.extract(counter[0], counter[1].parent / "c_host")
    result = native_host.run(host, extracted, step=0.25, steps=3, outputs=["count", "level"], values={"increment": 4},
                             extra_arguments=["--identifier", "Counter"])
    assert result.returncode == 0, result.stderr
    assert [(row["count"], row["level"]) for row in result.rows] == [(0, 0.0), (4, 1.0), (8, 2.0), (12, 3.0)]


def test_returned_statuses_exceptions_and_the_error_state(counter):
    model = Counter(counter)
    model.slave.setInteger([model.vr["increment"]], [7])
    assert model.step() == 1 and model.messages[-1] == (1, "logStatusWarning", "seven is a lot")
    saved = model.slave.getFMUstate()
    model.slave.setInteger([model.vr["increment"]], [-1])
    assert model.step() == 3 and model.messages[-1] == (3, "logStatusError", "increment = -1 is not allowed: >= 0")
    # FMI's error state: only reset, saved states, getters, terminate and free
    with pytest.raises(FMICallException) as refused:
        model.slave.setInteger([model.vr["increment"]], [1])
    assert refused.value.status == 3 and "fmi2SetInteger is not allowed after fmi2DoStep returned fmi2Error" \
        in model.messages[-1][2]
    assert model.get("count") == 7  # readable for diagnosis
    model.slave.setFMUstate(saved)  # the way out, as FMI 2.0 allows
    model.slave.setInteger([model.vr["increment"]], [99])
    assert model.step() == 3
    status, category, text = model.messages[-1]
    assert (status, category) == (3, "logStatusError")
    assert text.startswith("fmi2DoStep failed: RuntimeError: increment 99 means 100% # boom\nTraceback")
    assert "in do_step" in text  # the traceback of the unexpected exception
    model.slave.reset()
    model.slave.setupExperiment(startTime=0.0)
    model.slave.enterInitializationMode()
    model.slave.exitInitializationMode()
    model.time = 0.0
    assert model.step() == 0 and model.get("count") == 1  # a new model object
    with pytest.raises(FMICallException):
        model.slave.getString([model.vr["count"]])  # the wrong type: fmi2Error, not fmi2Fatal
    assert "fmi2GetString failed: TypeError" in model.messages[-1][2]
    assert model.step() == 0  # a getter's error is no error state
    model.slave.freeFMUstate(saved)
    model.slave.freeInstance()


def test_ok_records_follow_logging_and_its_categories_errors_always_reach_the_logger(counter):
    quiet = Counter(counter, logging=False)
    quiet.step()
    quiet.slave.setInteger([quiet.vr["increment"]], [-1])
    quiet.step()
    assert [(s, m) for s, _, m in quiet.messages] == [(3, "increment = -1 is not allowed: >= 0")]
    quiet.slave.freeInstance()
    model = Counter(counter, logging=True)
    model.step()
    assert model.messages == [(0, "logAll", "count is 1")]
    model.slave.setDebugLogging(True, ["logStatusError"])  # "count is" is in logAll: not wanted now
    model.step()
    assert model.messages == [(0, "logAll", "count is 1")]
    model.slave.setDebugLogging(True, ["logAll"])
    model.step()
    assert model.messages[-1] == (0, "logAll", "count is 3")
    assert model.raw("fmi2SetDebugLogging", 1, 1, (fmpy.fmi2.fmi2String * 1)(b"nonsense")) == 1  # fmi2Warning
    assert "nonsense is no log category of this FMU" in model.messages[-1][2]
    model.slave.freeInstance()
