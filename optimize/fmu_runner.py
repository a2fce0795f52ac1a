"""Running EngineMount.fmu through fmpy: one instance held for its life, reset per candidate.

The hot path of an optimisation is :meth:`FMUInstance.evaluate`: ``fmi2Reset``, set the
parameters (and the start speed) by value reference, initialise, one ``fmi2DoStep`` over the
horizon, read the objective (one peak output).
The FMU is extracted and its model description parsed once; value references are resolved once.
Messages the FMU logs go to a per-instance list, so a failed evaluation carries the FMU's own
words instead of a bare status code.
"""
from __future__ import annotations

import difflib
import math
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

import fmpy
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

from fmu_src.parameters import DESIGN_PARAMETERS
from fmu_src.simulation import cycle_duration  # noqa: F401 - re-exported for the optimiser

MODEL_IDENTIFIER = "EngineMount"
PEAK_PREFIX = "peak_"  # the FMU's scalar peak outputs (the objectives one can optimise) start with this
DEFAULT_OBJECTIVE = "peak_dynamic_mount_displacement"  # the vibration amplitude about the static sag
LITERAL_OBJECTIVE = "peak_mount_displacement"          # the paper's objective (mostly static sag)
SPEED_INPUT = "omega"
DESIGN_NAMES = DESIGN_PARAMETERS  # balancer_mass_1..4, then balancer_lead_angle_1..4


def design_values(design) -> dict[str, float]:
    """An 8-vector [m1..m4 kg, Delta1..Delta4 deg] as FMU/model parameter values."""
    return dict(zip(DESIGN_NAMES, (float(v) for v in design)))


STATUS_NAMES = {0: "OK", 1: "Warning", 2: "Discard", 3: "Error", 4: "Fatal", 5: "Pending"}


class FMUError(RuntimeError):
    """The FMU file cannot be used (missing, unreadable, another model, wrong FMI kind)."""


class EvaluationError(RuntimeError):
    """One evaluation failed; ``message`` is what the FMU logged (or the failing call's status)."""

    def __init__(self, message: str, status: int | None = None):
        super().__init__(message)
        self.message = message
        self.status = status


@dataclass(frozen=True)
class Variable:
    name: str
    value_reference: int
    type: str          # Real, Boolean, String, Integer
    causality: str
    variability: str
    start: Any
    unit: str | None
    description: str | None


@dataclass
class ModelInterface:
    """What the optimiser needs to know of the FMU, read once from modelDescription.xml."""

    path: Path
    guid: str
    model_identifier: str
    variables: dict[str, Variable] = field(default_factory=dict)
    start_time: float = 0.0
    stop_time: float | None = None

    @classmethod
    def read(cls, path: str | Path) -> "ModelInterface":
        path = Path(path)
        if not path.is_file():
            raise FMUError(f"FMU file {str(path)!r} does not exist (build it with `python build_fmu.py`)")
        try:
            description = fmpy.read_model_description(str(path), validate=False)
        except Exception as error:  # fmpy raises plain Exceptions for broken archives and XML
            raise FMUError(f"{str(path)!r} is not a readable FMU: {error}") from None
        if description.coSimulation is None:
            raise FMUError(f"{str(path)!r} has no co-simulation interface (FMI {description.fmiVersion})")
        identifier = description.coSimulation.modelIdentifier
        if identifier != MODEL_IDENTIFIER:
            raise FMUError(f"{str(path)!r} is the FMU of model {identifier!r}, not {MODEL_IDENTIFIER!r}")
        if description.fmiVersion != "2.0":
            raise FMUError(f"{str(path)!r} is FMI {description.fmiVersion}; this tool drives FMI 2.0")
        variables = {
            v.name: Variable(v.name, v.valueReference, v.type, v.causality, v.variability, v.start,
                             getattr(v, "unit", None), v.description)
            for v in description.modelVariables}
        missing = [n for n in DESIGN_NAMES + (SPEED_INPUT,) if n not in variables]
        if missing:
            raise FMUError(f"{str(path)!r} lacks the variables {missing} of the EngineMount interface")
        experiment = description.defaultExperiment
        return cls(path, description.guid, identifier, variables,
                   float(experiment.startTime or 0.0) if experiment else 0.0,
                   float(experiment.stopTime) if experiment and experiment.stopTime else None)

    def parameters(self) -> dict[str, Variable]:
        return {n: v for n, v in self.variables.items() if v.causality in ("parameter", "input")}

    def peak_outputs(self) -> tuple[str, ...]:
        """The scalar peak outputs (Real outputs named ``peak_...``), in model-description order."""
        return tuple(n for n, v in self.variables.items()
                     if v.causality == "output" and v.type == "Real" and n.startswith(PEAK_PREFIX))

    def check_objective(self, name: str) -> str:
        """``name`` if it is a peak output of the FMU; ValueError naming the allowed ones otherwise."""
        allowed = self.peak_outputs()
        if name not in allowed:
            raise ValueError(f"{name!r} is not a peak output of {self.model_identifier}; "
                             f"allowed: {', '.join(allowed)}")
        return name

    def start_speed(self) -> float | None:
        """The start value of the speed input [rad/s] in the model description."""
        start = self.variables[SPEED_INPUT].start
        return None if start is None else float(start)

    def convert(self, name: str, value: Any) -> Any:
        """Check that ``name`` can be set and convert ``value`` (a string from the CLI, or a number)
        to its FMI type. Raises ValueError with a message naming both."""
        variable = self.variables.get(name)
        if variable is None:
            close = difflib.get_close_matches(name, list(self.parameters()), n=5, cutoff=0.6)
            hint = f"; did you mean {', '.join(close)}?" if close else ""
            raise ValueError(f"unknown parameter {name!r} of {self.model_identifier}{hint} (see `fmpy info`)")
        if variable.causality not in ("parameter", "input"):
            raise ValueError(f"{name!r} is an {variable.causality} of {self.model_identifier} and cannot be set")
        try:
            if variable.type == "Real":
                number = float(value)
                return number
            if variable.type == "Boolean":
                if isinstance(value, str):
                    lowered = value.strip().lower()
                    if lowered in ("true", "1", "yes", "on"):
                        return True
                    if lowered in ("false", "0", "no", "off"):
                        return False
                    raise ValueError
                return bool(value)
            if variable.type == "Integer":
                return int(value)
            return str(value)
        except (TypeError, ValueError):
            kinds = {"Real": "a number", "Boolean": "true or false", "Integer": "an integer", "String": "a string"}
            raise ValueError(f"{name} = {value!r}: {name} is {variable.type}, so the value must be "
                             f"{kinds.get(variable.type, variable.type)}") from None


def fmi_message_text(message: bytes | None) -> str:
    """A logger message as text: FMI 2.0 (2.1.5) doubles a literal '%' (printf-like messages) and
    '#' (which starts a variable reference)."""
    return (message or b"").decode("utf-8", "replace").replace("%%", "%").replace("##", "#")


def make_callbacks(sink: list) -> fmi2CallbackFunctions:
    """FMI callbacks whose logger appends (status, category, message) to ``sink``."""

    def logger(environment, instance_name, status, category, message):
        sink.append((int(status), (category or b"").decode("utf-8", "replace"), fmi_message_text(message)))

    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(logger)
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(fmpy.calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(fmpy.free)
    return callbacks


class FMUInstance:
    """An extracted FMU with one live instance. Not thread-safe; one per worker process."""

    def __init__(self, fmu: str | Path, fixed: Mapping[str, Any] | None = None, instance_name: str = "evaluator",
                 unzip_directory: str | Path | None = None, objective: str = DEFAULT_OBJECTIVE):
        self.interface = ModelInterface.read(fmu)
        self.objective = self.interface.check_objective(objective)
        self._owns_directory = unzip_directory is None
        self.unzip_directory = Path(unzip_directory or tempfile.mkdtemp(prefix="engine_mount_fmu_"))
        if self._owns_directory or not (self.unzip_directory / "modelDescription.xml").exists():
            fmpy.extract(str(self.interface.path), str(self.unzip_directory))
        self.instance_name = instance_name
        self.messages: list[tuple[int, str, str]] = []
        self._callbacks = make_callbacks(self.messages)
        self._slave: FMU2Slave | None = None
        self._fixed = {}
        self.set_fixed(fixed or {})
        self._design_vrs = [self.interface.variables[n].value_reference for n in DESIGN_NAMES]
        # the design and the start speed go to the FMU in one fmi2SetReal call
        self._design_and_speed_vrs = self._design_vrs + [self.interface.variables[SPEED_INPUT].value_reference]
        self._objective_vr = [self.interface.variables[self.objective].value_reference]
        self.peak_names = self.interface.peak_outputs()
        self._peak_vrs = [self.interface.variables[n].value_reference for n in self.peak_names]
        self._instantiate()

    def set_fixed(self, fixed: Mapping[str, Any]) -> None:
        """Parameters applied to every evaluation (the CLI's --set); checked against the FMU."""
        converted = {name: self.interface.convert(name, value) for name, value in fixed.items()}
        groups: dict[str, tuple[list[int], list[Any]]] = {}
        for name, value in converted.items():
            variable = self.interface.variables[name]
            vrs, values = groups.setdefault(variable.type, ([], []))
            vrs.append(variable.value_reference)
            values.append(value)
        self._fixed = converted
        self._fixed_groups = groups

    def _instantiate(self) -> None:
        self._slave = FMU2Slave(guid=self.interface.guid, unzipDirectory=str(self.unzip_directory),
                                modelIdentifier=self.interface.model_identifier, instanceName=self.instance_name)
        # pythonfmu's stock binary forwards log records only with logging on; the FMU logs errors only.
        self.messages.clear()
        try:
            self._slave.instantiate(callbacks=self._callbacks, loggingOn=True)
        except Exception:  # fmpy: "Failed to instantiate model" when fmi2Instantiate returns NULL
            self._slave = None
            said = "; ".join(dict.fromkeys(text for status, _, text in self.messages if status >= 2))
            raise FMUError(f"{self.interface.path} could not be instantiated: {said or 'fmi2Instantiate returned NULL'}"
                           ) from None
        self._fresh = True

    def _apply(self, design: Iterable[float] | None, omega: float | None = None) -> None:
        slave = self._slave
        for kind, (vrs, values) in self._fixed_groups.items():
            if kind == "Real":
                slave.setReal(vrs, values)
            elif kind == "Boolean":
                slave.setBoolean(vrs, values)
            elif kind == "Integer":
                slave.setInteger(vrs, values)
            else:
                slave.setString(vrs, values)
        if design is not None and omega is not None:
            slave.setReal(self._design_and_speed_vrs, [*(float(x) for x in design), float(omega)])
        elif design is not None:
            slave.setReal(self._design_vrs, [float(x) for x in design])
        elif omega is not None:
            slave.setReal(self._design_and_speed_vrs[-1:], [float(omega)])

    def _failure(self, call: str, error: Exception, mark: int) -> EvaluationError:
        logged = [text for status, _, text in self.messages[mark:] if status >= 2]
        status = getattr(error, "status", None)
        if status == 4 or status is None:  # fatal: the instance is gone, get a new one
            self._discard_instance()
        if logged:
            return EvaluationError("; ".join(dict.fromkeys(logged)), status)
        return EvaluationError(f"{call} failed with status {STATUS_NAMES.get(status, status)}: {error}", status)

    def _discard_instance(self) -> None:
        try:
            if self._slave is not None:
                self._slave.freeInstance()
        except Exception:
            pass
        self._slave = None

    def start(self, design: Iterable[float] | None = None, start_time: float = 0.0,
              omega: float | None = None) -> None:
        """Reset (unless just instantiated), set parameters (and the start value of ``omega``
        [rad/s] if given, after the fixed ones), initialise."""
        if self._slave is None:
            self._instantiate()
        self.messages.clear()  # messages belong to one run: a long study must not accumulate them
        mark = 0
        call = "fmi2Reset"
        try:
            if not self._fresh:
                self._slave.reset()
            self._fresh = False
            call = "fmi2SetReal"
            self._apply(design, omega)
            call = "fmi2SetupExperiment"
            self._slave.setupExperiment(startTime=start_time)
            call = "fmi2EnterInitializationMode"
            self._slave.enterInitializationMode()
            call = "fmi2ExitInitializationMode"
            self._slave.exitInitializationMode()
        except FMICallException as error:  # the FMU's own binary: fmi2Error, reset at the next start
            raise self._failure(call, error, mark) from None
        # pythonfmu's stock binary cannot fail initialisation with fmi2Error, so the FMU logs the
        # error and refuses to step; report it here, where it belongs.
        logged = [text for status, _, text in self.messages[mark:] if status >= 3]
        if logged:
            raise EvaluationError("; ".join(dict.fromkeys(logged)), 3)

    def step(self, time: float, step_size: float) -> None:
        mark = len(self.messages)
        try:
            self._slave.doStep(currentCommunicationPoint=time, communicationStepSize=step_size)
        except FMICallException as error:
            raise self._failure("fmi2DoStep", error, mark) from None

    def get(self, names: Iterable[str]) -> list[float]:
        return self._slave.getReal([self.interface.variables[n].value_reference for n in names])

    def evaluate(self, design: Iterable[float], horizon: float, omega: float | None = None) -> float:
        """The objective (a peak output) of one design (4 masses [kg], 4 lead angles [deg]) after
        one step over ``horizon`` [s], starting at the speed ``omega`` [rad/s] if given."""
        self.start(design, omega=omega)
        self.step(0.0, horizon)
        value = self._slave.getReal(self._objective_vr)[0]
        if not math.isfinite(value):
            raise EvaluationError(f"{self.objective} is {value!r}")
        return value

    def evaluate_peaks(self, design: Iterable[float], horizon: float, omega: float | None = None) -> list[float]:
        """Every peak output (``peak_names``) of one design; reading them all costs more than
        reading the objective alone (each peak is computed when read)."""
        self.start(design, omega=omega)
        self.step(0.0, horizon)
        values = self._slave.getReal(self._peak_vrs)
        bad = [f"{n} is {v!r}" for n, v in zip(self.peak_names, values) if not math.isfinite(v)]
        if bad:
            raise EvaluationError("; ".join(bad))
        return list(values)

    def close(self) -> None:
        if self._slave is not None:
            try:
                self._slave.terminate()
            except Exception:
                pass
            self._discard_instance()
        if self._owns_directory:
            shutil.rmtree(self.unzip_directory, ignore_errors=True)

    def __enter__(self) -> "FMUInstance":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass

