"""EngineMount.fmu: model description, validators, fmpy command line, equivalence with the
in-process model, any communication step, saved states, and errors."""
from __future__ import annotations

import csv
import math
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave

from fmu_src import parameters as P
from fmu_src.simulation import REAL_OUTPUT_NAMES, Simulation, cycle_duration, simulate
from optimize.fmu.driver import make_callbacks

FMPY = [sys.executable, "-m", "fmpy"]
FMUTOOL = str(Path(sys.executable).with_name("fmutool"))
CYCLE = cycle_duration()


def model_description(fmu_path) -> ET.Element:
    with zipfile.ZipFile(fmu_path) as archive:
        return ET.fromstring(archive.read("modelDescription.xml"))


class Instance:
    """A bare fmpy instance with a capturing logger."""

    def __init__(self, fmu_path, name="test"):
        self.description = fmpy.read_model_description(str(fmu_path))
        self.directory = fmpy.extract(str(fmu_path))
        self.vr = {v.name: v.valueReference for v in self.description.modelVariables}
        self.types = {v.name: v.type for v in self.description.modelVariables}
        self.messages = []
        self.callbacks = make_callbacks(self.messages)
        self.slave = FMU2Slave(guid=self.description.guid, unzipDirectory=self.directory,
                               modelIdentifier="EngineMount", instanceName=name)
        self.slave.instantiate(callbacks=self.callbacks, loggingOn=True)

    def set(self, **values):
        for name, value in values.items():
            setter = {"Real": self.slave.setReal, "Boolean": self.slave.setBoolean,
                      "String": self.slave.setString, "Integer": self.slave.setInteger}[self.types[name]]
            setter([self.vr[name]], [value])

    def initialise(self, start_time=0.0, **values):
        self.set(**values)
        self.slave.setupExperiment(startTime=start_time)
        self.slave.enterInitializationMode()
        self.slave.exitInitializationMode()

    def errors(self):
        return [m for status, _, m in self.messages if status == 3]

    def refused_initialisation(self, **values) -> str:
        """Initialise with invalid ``values``: fmi2ExitInitializationMode must answer fmi2Error, and
        every step after it too (FMI's error state); the first error message."""
        self.set(**values)
        self.slave.setupExperiment(startTime=0.0)
        self.slave.enterInitializationMode()
        with pytest.raises(FMICallException) as failure:
            self.slave.exitInitializationMode()
        assert failure.value.status == 3, "fmi2Error from the call that cannot proceed"
        first = self.errors()
        assert first, f"no error logged for {values}"
        with pytest.raises(FMICallException) as refused:
            self.slave.doStep(0.0, 1e-3)
        assert refused.value.status == 3
        assert "fmi2DoStep is not allowed after fmi2ExitInitializationMode returned fmi2Error" in self.errors()[-1]
        return first[0]

    def refused_step(self, time, step) -> str:
        """fmi2DoStep(time, step) must answer fmi2Error; the message logged for it."""
        count = len(self.errors())
        with pytest.raises(FMICallException) as failure:
            self.slave.doStep(time, step)
        assert failure.value.status == 3
        errors = self.errors()[count:]
        assert errors, f"no error logged for the step ({time}, {step})"
        return errors[0]

    def outputs(self):
        return dict(zip(REAL_OUTPUT_NAMES, self.slave.getReal([self.vr[n] for n in REAL_OUTPUT_NAMES])))

    def run(self, steps, start_time=0.0):
        """Outputs after each communication step of the given sizes, from ``start_time``."""
        t, rows = start_time, []
        for h in steps:
            self.slave.doStep(t, h)
            t += h
            rows.append(self.outputs())
        return rows


def assert_close(got: dict, expected: dict, rel=1e-12):
    for name in REAL_OUTPUT_NAMES:
        scale = max(abs(expected[name]), 1e-300)
        # a small component of one state is rounded relative to the largest of its kind (every
        # mount's deflection, every block rotation, ...); u - u_static relative to u
        kind = re.sub(r"_[1-3]_", "_", name.replace("_dynamic_", "_")).rstrip("xyz")
        scale = max(scale, *(abs(expected[n]) for n in REAL_OUTPUT_NAMES
                             if re.sub(r"_[1-3]_", "_", n.replace("_dynamic_", "_")).rstrip("xyz") == kind))
        assert abs(got[name] - expected[name]) <= rel * scale + 1e-18, (name, got[name], expected[name])


# --- model description -------------------------------------------------------------------------
def test_every_real_has_a_unit_and_every_variable_a_description(fmu_path):
    root = model_description(fmu_path)
    defined = {u.get("name") for u in root.find("UnitDefinitions")}
    assert {"m", "kg", "N/m", "N.s/m", "N", "Pa", "rad", "rad/s", "deg", "s", "kg.m2"} <= defined
    for variable in root.find("ModelVariables"):
        assert variable.get("description"), variable.get("name")
        real = variable.find("Real")
        if real is not None:
            assert real.get("unit") in defined, variable.get("name")
    units = {
        v.get("name"): v.find("Real").get("unit") for v in root.find("ModelVariables") if v.find("Real") is not None
    }
    assert units["balancer_mass_1"] == "kg" and units["balancer_lead_angle_3"] == "deg"
    assert units["mount_2_ky"] == "N/m" and units["mount_1_cz"] == "N.s/m" and units["omega"] == "rad/s"
    assert units["engine_Jyy"] == "kg.m2" and units["mount_3_force_z"] == "N" and units["crank_angle"] == "rad"


def test_interface_names_are_the_contract(fmu_path):
    root = model_description(fmu_path)
    names = {v.get("name"): v for v in root.find("ModelVariables")}
    expected = ([f"balancer_mass_{j}" for j in range(1, 5)] + [f"balancer_lead_angle_{j}" for j in range(1, 5)]
                + ["crank_mass", "rod_mass", "piston_mass", "crank_radius", "rod_length", "engine_mass"]
                + [f"mount_{i}_k{a}" for i in (1, 2, 3) for a in "xyz"]
                + ["engine_Jxx", "engine_Jyy", "engine_Jzz", "balancer_radius", "rod_rotating_fraction", "bore",
                   "gas_pressure_scale", "pressure_trace_file", "crank_angle_start", "solver_step", "settle_time",
                   "start_in_steady_state"]
                + [f"mount_{i}_{a}" for i in (1, 2, 3) for a in "xyz"]
                + [f"mount_{i}_c{a}" for i in (1, 2, 3) for a in "xyz"]
                + [f"cylinder_{i}_z" for i in range(1, 5)] + [f"balancer_{j}_z" for j in range(1, 5)]
                + [f"crank_phase_{i}" for i in range(1, 5)] + [f"firing_angle_{i}" for i in range(1, 5)]
                + [f"lanchester_unbalance_{j}" for j in (1, 2)] + [f"lanchester_phase_{j}" for j in (1, 2)]
                + [f"lanchester_{j}_{a}" for j in (1, 2) for a in "xyz"]
                + [f"cylinder_pressure_scale_{i}" for i in range(1, 5)])
    for name in expected:
        assert names[name].get("causality") == "parameter", name
    assert names["omega"].get("causality") == "input" and names["omega"].get("variability") == "continuous"
    assert names["omega"].find("Real").get("start") == "159"
    for name in REAL_OUTPUT_NAMES:
        assert names[name].get("causality") == "output", name
    assert names["balancer_mass_1"].get("variability") == "tunable"
    assert names["lanchester_unbalance_2"].get("variability") == "tunable"
    assert names["lanchester_unbalance_1"].find("Real").get("unit") == "kg.m"
    assert names["crank_mass"].get("variability") == "fixed"
    assert names["start_in_steady_state"].find("Boolean").get("start") == "true"


def test_model_structure_default_experiment_and_capabilities(fmu_path):
    root = model_description(fmu_path)
    variables = list(root.find("ModelVariables"))
    output_indices = [str(i) for i, v in enumerate(variables, 1) if v.get("causality") == "output"]
    structure = root.find("ModelStructure")
    assert [u.get("index") for u in structure.find("Outputs")] == output_indices
    assert [u.get("index") for u in structure.find("InitialUnknowns")] == output_indices
    experiment = root.find("DefaultExperiment")
    assert float(experiment.get("startTime")) == 0.0
    assert float(experiment.get("stopTime")) == pytest.approx(4 * math.pi / 159.0, rel=1e-15)
    cosim = root.find("CoSimulation")
    assert cosim.get("modelIdentifier") == "EngineMount"
    assert cosim.get("canGetAndSetFMUstate") == "true" and cosim.get("canSerializeFMUstate") == "true"
    with zipfile.ZipFile(fmu_path) as archive:
        requirements = archive.read("resources/requirements.txt").decode()
        assert "numpy" in requirements and "scipy" not in requirements  # the physics imports numpy only
        names = archive.namelist()
    # no generic module names that could collide with a host's modules
    top_level = {n.split("/")[1].removesuffix(".py") for n in names if n.startswith("resources/") and n.count("/") >= 1}
    assert not top_level & {"model", "simulation", "parameters", "fmu_src", "EngineMount"}


def test_fmpy_validate_reports_no_problem(fmu_path):
    result = subprocess.run(FMPY + ["validate", str(fmu_path)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "No problems found" in result.stdout


def test_fmu_manipulation_toolbox_finds_it_compliant(fmu_path):
    result = subprocess.run([FMUTOOL, "-input", str(fmu_path), "-check"], capture_output=True, text=True,
                            timeout=300)
    output = result.stdout + result.stderr
    assert result.returncode == 0, output
    assert "compliant with FMI-2.0" in output
    assert "No semantic error" in output


# --- fmpy command line -------------------------------------------------------------------------
def test_fmpy_info_shows_variables_with_units(fmu_path):
    result = subprocess.run(FMPY + ["info", str(fmu_path)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    lines = {line.split()[0]: line for line in result.stdout.splitlines() if line.strip()}
    assert "rad/s" in lines["omega"]
    assert " N " in lines["mount_1_force_x"] + " "
    assert "Crankshaft speed" in lines["omega"]


def test_fmpy_simulate_command_line_writes_the_outputs(fmu_path, tmp_path):
    out = tmp_path / "out.csv"
    result = subprocess.run(FMPY + ["simulate", str(fmu_path), "--start-values", "balancer_mass_1", "0.5",
                                    "balancer_lead_angle_1", "170", "--output-file", str(out)],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    with open(out, newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 81  # one cycle in the default experiment's 80 steps, plus t = 0
    times = [float(r["time"]) for r in rows]
    expected = simulate({"balancer_mass_1": 0.5, "balancer_lead_angle_1": 170.0}, times)
    for name in REAL_OUTPUT_NAMES:
        got = np.array([float(r[name]) for r in rows])
        assert np.allclose(got, expected[name], rtol=1e-12, atol=1e-300), name


# --- equivalence with the in-process model ------------------------------------------------------
def random_parameters(rng):
    values = {f"balancer_mass_{j}": float(rng.uniform(0, 1)) for j in range(1, 5)}
    values |= {f"balancer_lead_angle_{j}": float(rng.uniform(0, 360)) for j in range(1, 5)}
    values |= {"crank_mass": float(rng.uniform(2, 5)), "piston_mass": float(rng.uniform(1, 2)),
               "mount_2_kx": float(rng.uniform(1e4, 5e4)), "mount_3_y": float(rng.uniform(-0.1, 0.1)),
               "bore": float(rng.uniform(0.06, 0.09)), "gas_pressure_scale": float(rng.uniform(0, 1.5)),
               "crank_angle_start": float(rng.uniform(0, 6.3)), "solver_step": float(rng.uniform(5e-5, 2e-4)),
               "start_in_steady_state": bool(rng.integers(2)), "settle_time": float(rng.uniform(0, 0.02))}
    if rng.integers(2):
        values |= {f"crank_phase_{i}": p for i, p in enumerate(P.INLINE_FOUR_CRANK_PHASES, 1)}
        values |= {f"firing_angle_{i}": a for i, a in enumerate(P.INLINE_FOUR_FIRING_ANGLES, 1)}
    return values


@pytest.mark.parametrize("seed", [None, 1, 2, 3, 4, 5])
def test_fmu_equals_in_process_model(fmu_path, seed):
    values = {} if seed is None else random_parameters(np.random.default_rng(seed))
    omega = 159.0 if seed is None else float(np.random.default_rng(seed + 100).uniform(80, 250))
    instance = Instance(fmu_path)
    instance.initialise(omega=omega, **values)
    steps = [CYCLE / 40] * 50
    rows = instance.run(steps)
    times = np.cumsum(steps)
    expected = simulate(values, times, omega=omega)
    for k, row in enumerate(rows):
        assert_close(row, {n: expected[n][k + 1] for n in REAL_OUTPUT_NAMES})
    instance.slave.terminate()
    instance.slave.freeInstance()


# --- any communication step -----------------------------------------------------------------------
@pytest.mark.parametrize("steady", [False, True], ids=["from-rest", "steady-state"])
@pytest.mark.parametrize("pattern", ["tiny", "huge", "odd", "mixed"])
def test_any_communication_step_gives_the_same_trajectory(fmu_path, pattern, steady):
    values = {"balancer_mass_2": 0.6, "balancer_lead_angle_2": 150.0, "start_in_steady_state": steady}
    h = P.DEFAULTS["solver_step"]
    rng = np.random.default_rng(0)
    steps = {"tiny": [h / 7.3] * 200,
             "huge": [2.6 * CYCLE],
             "odd": [2.7 * h] * 120,
             "mixed": list(rng.uniform(0.05 * h, 9 * h, 150)) + [1.7 * CYCLE]}[pattern]
    instance = Instance(fmu_path)
    instance.initialise(**values)
    rows = instance.run(steps)
    times = np.cumsum(steps)
    # reference: the in-process model advanced straight to each time from a fresh start on the
    # grid, i.e. with a single communication step per time
    for k in sorted({0, len(times) // 3, len(times) // 2, len(times) - 1}):
        simulation = Simulation(values)
        simulation.advance(float(times[k]))
        assert_close(rows[k], simulation.outputs())


def test_shortened_last_step_is_one_textbook_rk4_step_off_the_grid(fmu_path):
    from rk4_reference import model_rhs, textbook_rk4

    from fmu_src.model import model_for

    values = {"start_in_steady_state": False, "balancer_mass_1": 0.4}
    h = P.DEFAULTS["solver_step"]
    end = 37.4 * h
    instance = Instance(fmu_path)
    instance.initialise(**values)
    got = instance.run([end])[0]
    model = model_for(values)
    rhs = model_rhs(model, [0.4, 0, 0, 0], [180.0] * 4, 159.0, 0.0)
    grid = textbook_rk4(rhs, np.zeros(12), 0.0, h, 37)[-1]
    final = textbook_rk4(rhs, grid, 37 * h, end - 37 * h, 1)[-1]
    deflection = model.mount_output @ final[:6]
    for k, name in enumerate(n for n in REAL_OUTPUT_NAMES if re.fullmatch(r"mount_\d_displacement_[xyz]", n)):
        assert got[name] == pytest.approx(deflection[k], rel=1e-12, abs=1e-18)


def test_speed_changes_are_followed(fmu_path):
    """omega is a continuous input held over each step: a speed ramp through the FMU equals the
    in-process model stepped identically (and differs from constant speed)."""
    instance = Instance(fmu_path)
    instance.initialise()
    simulation = Simulation({})
    t = 0.0
    for k in range(30):
        omega = 159.0 + 3.0 * k
        instance.set(omega=omega)
        instance.slave.doStep(t, 0.0013)
        t += 0.0013
        simulation.advance(t, omega)
    assert_close(instance.outputs(), simulation.outputs())
    assert instance.outputs()["crank_angle"] == pytest.approx(
        sum(0.0013 * (159.0 + 3 * k) for k in range(30)), rel=1e-12
    )


# --- saved states --------------------------------------------------------------------------------
def test_saved_state_restores_the_trajectory_exactly(fmu_path):
    instance = Instance(fmu_path)
    instance.initialise(balancer_mass_1=0.7, start_in_steady_state=False)
    instance.run([0.003] * 5)
    saved_at = 0.003 * 5
    state = instance.slave.getFMUstate()
    serialised = instance.slave.serializeFMUstate(state)
    first = instance.run([0.0021] * 20, start_time=saved_at)
    instance.slave.setFMUstate(state)
    second = instance.run([0.0021] * 20, start_time=saved_at)
    assert first == second
    # a serialised state, restored in another instance, continues identically too
    other = Instance(fmu_path, name="other")
    other.initialise()
    restored = other.slave.deSerializeFMUstate(serialised)
    other.slave.setFMUstate(restored)
    third = other.run([0.0021] * 20, start_time=saved_at)
    assert third == first
    instance.slave.freeFMUstate(state)
    other.slave.freeFMUstate(restored)


# --- errors ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("name, value, fragment", [
    ("balancer_mass_2", 1.7, "[0, 1] kg"),
    ("crank_mass", -3.0, "> 0 kg"),
    ("rod_length", math.nan, "finite"),
    ("crank_radius", 0.2, "below rod_length"),
    ("solver_step", 0.01, "at most"),
    ("crank_mass", 1e308, "overflowed"),  # in range, but the inertia forces overflow to inf
    ("gas_pressure_scale", 1e308, "overflowed"),
    ("solver_step", 1e-9, "start_in_steady_state = false"),  # a cycle of 79 million steps
])
def test_invalid_parameter_is_reported_and_the_instance_recovers_after_reset(fmu_path, name, value, fragment):
    instance = Instance(fmu_path)
    error = instance.refused_initialisation(**{name: value})
    assert name in error and fragment in error
    assert all(math.isnan(v) for v in instance.outputs().values())  # outputs stay readable (for diagnosis)
    instance.slave.reset()
    instance.initialise(balancer_mass_2=0.5)
    row = instance.run([CYCLE])[0]
    assert row["peak_mount_displacement"] == pytest.approx(_peak({"balancer_mass_2": 0.5}), rel=1e-12)


def test_an_invalid_parameter_makes_fmpy_fail_with_the_message_once(fmu_path, tmp_path):
    # the command line instantiates with logging off (no --debug-logging): the error still reaches
    # its logger, once, and it exits non-zero without writing a result
    out = tmp_path / "bad.csv"
    result = subprocess.run(FMPY + ["simulate", str(fmu_path), "--start-values", "engine_mass", "-250",
                                    "--output-file", str(out)], capture_output=True, text=True, timeout=300)
    message = "engine_mass = -250 kg is not allowed: a finite number > 0 kg"
    assert result.returncode != 0
    assert (result.stdout + result.stderr).count(message) == 1, result.stdout + result.stderr
    assert "fmi2ExitInitializationMode failed with status 3 (error)" in result.stderr
    assert not out.exists()
    with pytest.raises(FMICallException) as failure:
        fmpy.simulate_fmu(str(fmu_path), start_values={"engine_mass": -250.0})
    assert (failure.value.function, failure.value.status) == ("fmi2ExitInitializationMode", 3)


def test_a_wrong_communication_point_or_step_is_refused_without_harm(fmu_path):
    instance = Instance(fmu_path)
    instance.initialise()
    instance.run([0.01])
    saved = instance.slave.getFMUstate()
    refusals = []
    for time, step in [(0.02, 0.01), (0.01, 0.0), (0.01, -0.005), (0.01, math.inf), (0.01, math.nan)]:
        refusals.append(instance.refused_step(time, step))
        # FMI's error state: even a correct step is refused now, until a reset or a saved state
        assert "not allowed after fmi2DoStep returned fmi2Error" in instance.refused_step(0.01, 0.01)
        instance.slave.setFMUstate(saved)
    assert "communication point 0.02 s does not match the FMU's time 0.01 s" in refusals[0]
    assert all("communication step" in m and "> 0 s" in m for m in refusals[1:])
    after = instance.run([0.01], start_time=0.01)[0]
    instance.slave.freeFMUstate(saved)
    reference = Simulation({})
    reference.advance(0.02)
    assert_close(after, reference.outputs())


def _peak(values):
    simulation = Simulation(values)
    simulation.advance(CYCLE)
    return simulation.peak


def test_the_model_cache_follows_every_parameter_set_across_resets(fmu_path):
    """The slave keys its model on the parameters set since fmi2Reset (a version the setters
    bump), not on all of them: a sequence of resets with changing non-design parameters must give
    the in-process value of each set, including a return to the defaults."""
    instance = Instance(fmu_path)
    cases = [{}, {"side_force_model": 1}, {"mount_2_kx": 3.1e4}, {"mount_2_kx": 3.1e4, "side_force_model": 1},
             {}, {"mount_2_kx": 3.1e4}, {"side_force_model": 0}]
    for k, fixed in enumerate(cases):
        design = {"balancer_mass_2": 0.1 + 0.1 * k, "balancer_lead_angle_3": 30.0 * k}
        instance.slave.reset()
        instance.initialise(**fixed, **design)
        got = instance.run([CYCLE])[0]["peak_mount_displacement"]
        assert got == pytest.approx(_peak({**fixed, **design}), rel=1e-12), fixed
