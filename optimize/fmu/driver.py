"""Driving EngineMount.fmu through fmpy: the one FMU driver of the tool.

An :class:`FMUDriver` holds one extracted FMU with one live instance for its life and resets it
per run. Its hot path, one design evaluation of the optimiser, is :meth:`FMUDriver.peak`:
``fmi2Reset``, set the parameters (and the start speed) by value reference, initialise, one
``fmi2DoStep`` over the horizon, read one output. The FMU is extracted and its model description
parsed once; value references are resolved once. :meth:`FMUDriver.run` is the general
co-simulation loop (fixed steps, outputs at every communication point) that the doctor, the
reference results, the order analysis and the benchmarks use. Messages the FMU logs go to a
per-instance list, so a failed call carries the FMU's own words instead of a bare status code.
"""
from __future__ import annotations

import math
import shutil
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import fmpy
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2Real,
    fmi2ValueReference,
)

from .description import SPEED_INPUT, FMUError, ModelInterface

STATUS_NAMES = {0: "OK", 1: "Warning", 2: "Discard", 3: "Error", 4: "Fatal", 5: "Pending"}
FMI2_WARNING, FMI2_FATAL = 1, 4
HOT_PATH_CALLS = ("fmi2Reset", "fmi2SetReal", "fmi2SetupExperiment", "fmi2EnterInitializationMode",
                  "fmi2ExitInitializationMode", "fmi2DoStep", "fmi2GetReal")


class EvaluationError(RuntimeError):
    """One run failed; ``message`` is what the FMU logged (or the failing call's status)."""

    def __init__(self, message: str, status: int | None = None):
        super().__init__(message)
        self.message = message
        self.status = status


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


class FMUDriver:
    """An extracted FMU with one live instance. Not thread-safe; one per worker process."""

    def __init__(self, fmu: str | Path, fixed: Mapping[str, Any] | None = None, instance_name: str = "evaluator",
                 unzip_directory: str | Path | None = None, interface: ModelInterface | None = None):
        self.interface = interface if interface is not None else ModelInterface.read(fmu)
        self._owns_directory = unzip_directory is None
        self.unzip_directory = Path(unzip_directory or tempfile.mkdtemp(prefix="engine_mount_fmu_"))
        if self._owns_directory or not (self.unzip_directory / "modelDescription.xml").exists():
            fmpy.extract(str(self.interface.path), str(self.unzip_directory))
        self.instance_name = instance_name
        self.messages: list[tuple[int, str, str]] = []  # (status, category, text) of the current run
        self._callbacks = make_callbacks(self.messages)
        self._slave: FMU2Slave | None = None
        self._fixed = {}
        self.set_fixed(fixed or {})
        self._design_vrs = [self.interface.variables[n].value_reference for n in self.interface.design.names]
        # the design and the start speed go to the FMU in one fmi2SetReal call
        self._design_and_speed_vrs = self._design_vrs + [self.interface.variables[SPEED_INPUT].value_reference]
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
        self._hot_arrays = None  # the hot path's arrays hold the fixed Reals: made again when used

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
        # the hot path calls the library's entry points itself (fmpy has set their argument types):
        # fmpy's wrappers make new ctypes arrays and check the status in Python on every call
        self._calls = {name: getattr(self._slave.dll, name) for name in HOT_PATH_CALLS}

    def _apply_group(self, kind: str, vrs: list[int], values: list) -> None:
        setter = {"Real": self._slave.setReal, "Boolean": self._slave.setBoolean, "Integer": self._slave.setInteger,
                  "String": self._slave.setString}[kind]
        setter(vrs, values)

    def _apply(self, design: Iterable[float] | None, omega: float | None = None) -> None:
        slave = self._slave
        for kind, (vrs, values) in self._fixed_groups.items():
            self._apply_group(kind, vrs, values)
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

    def references(self, names: Iterable[str]) -> list[int]:
        """Value references of Real variables, resolved once by a caller that reads them often."""
        return [self.interface.variables[n].value_reference for n in names]

    def get(self, names: Iterable[str]) -> list[float]:
        return self._slave.getReal(self.references(names))

    def _arrays(self):
        """(value references, values) for one fmi2SetReal of the fixed Reals, the design and the
        start speed, the fixed values filled in; the number of fixed Reals; the output readers."""
        if self._hot_arrays is None:
            vrs, values = self._fixed_groups.get("Real", ([], []))
            references = [*vrs, *self._design_and_speed_vrs]
            array = (fmi2Real * len(references))(*values)
            self._hot_arrays = ((fmi2ValueReference * len(references))(*references), array, len(vrs), {})
        return self._hot_arrays

    def _check(self, call: str, status: int) -> None:
        if status > FMI2_WARNING:
            logged = [text for level, _, text in self.messages if level >= 2]
            if status == FMI2_FATAL:  # the instance is gone: get a new one
                self._discard_instance()
            raise EvaluationError("; ".join(dict.fromkeys(logged)) if logged else
                                  f"{call} failed with status {STATUS_NAMES.get(status, status)}", status)

    def peak(
        self, design: Sequence[float], horizon: float, omega: float | None, references: Sequence[int]
    ) -> list[float]:
        """One design evaluation, the optimiser's hot path: the Real outputs ``references`` (peak
        outputs) after one step over ``horizon`` [s] from t = 0, starting at the speed ``omega``
        [rad/s] if given. Seven FMI calls on arrays made once; EvaluationError if the FMU refuses
        or any value is not finite."""
        if self._slave is None:
            self._instantiate()
        component, calls = self._slave.component, self._calls
        vrs, values, fixed, outputs = self._arrays()
        self.messages.clear()  # messages belong to one run: a long study must not accumulate them
        if not self._fresh:
            self._check("fmi2Reset", calls["fmi2Reset"](component))
        self._fresh = False
        for kind, (kind_vrs, kind_values) in self._fixed_groups.items():  # rare: --set of a non-Real
            if kind != "Real":
                self._apply_group(kind, kind_vrs, kind_values)
        count = fixed + len(design)
        values[fixed:count] = [float(x) for x in design]
        if omega is not None:
            values[count] = float(omega)
            count += 1
        self._check("fmi2SetReal", calls["fmi2SetReal"](component, vrs, count, values))
        self._check("fmi2SetupExperiment", calls["fmi2SetupExperiment"](component, 0, 0.0, 0.0, 0, 0.0))
        self._check("fmi2EnterInitializationMode", calls["fmi2EnterInitializationMode"](component))
        self._check("fmi2ExitInitializationMode", calls["fmi2ExitInitializationMode"](component))
        if any(level >= 3 for level, _, _ in self.messages):  # pythonfmu's binary only logs the refusal
            self._check("fmi2ExitInitializationMode", 3)
        self._check("fmi2DoStep", calls["fmi2DoStep"](component, 0.0, horizon, 1))
        key = tuple(references)
        reader = outputs.get(key)
        if reader is None:
            reader = outputs[key] = ((fmi2ValueReference * len(key))(*key), (fmi2Real * len(key))())
        self._check("fmi2GetReal", calls["fmi2GetReal"](component, reader[0], len(key), reader[1]))
        result = list(reader[1])
        if not all(math.isfinite(v) for v in result):
            names = {v.value_reference: n for n, v in self.interface.variables.items() if v.type == "Real"}
            raise EvaluationError("; ".join(f"{names[r]} is {v!r}" for r, v in zip(key, result)
                                            if not math.isfinite(v)))
        return result

    def run(self, step: float, steps: int, outputs: Sequence[str] | None = None,
            values: Mapping[str, Any] | None = None, speeds: Sequence[float] | None = None,
            start_time: float = 0.0, accumulate: bool = False) -> list[dict[str, float]]:
        """A fixed-step co-simulation: ``values`` (name -> value, on top of the fixed parameters)
        set before initialisation, then ``steps`` steps of ``step`` [s]; with ``speeds``, the input
        omega is set to ``speeds[k]`` before step k (held over the step, as a master does). Returns
        ``{"time": t, name: value}`` for the Real ``outputs`` (default all) at the start and after
        every step.

        The communication points are ``start + k step`` and each step is the difference of two of
        them, as fmpy's ``simulate_fmu`` does; with ``accumulate`` every step is ``step`` itself
        and the time the running sum, as a C master that adds the step does (the two differ by an
        ulp here and there, and the FMU's values with them)."""
        names = list(outputs if outputs is not None else self.interface.outputs())
        references = self.references(names)
        saved = dict(self._fixed)
        try:
            self.set_fixed({**saved, **(values or {})})
            self.start(start_time=start_time)
        finally:
            self.set_fixed(saved)
        speed = self._design_and_speed_vrs[-1:]
        rows, time = [], start_time
        for k in range(steps + 1):
            if k:
                if speeds is not None:
                    self._slave.setReal(speed, [float(speeds[k - 1])])
                # communication points start + k step, each step the difference of two (as fmpy
                # does): no drift over a long run, and the same doubles as fmpy's simulate_fmu
                following = time + step if accumulate else start_time + k * step
                self.step(time, step if accumulate else following - time)
                time = following
            rows.append({"time": time, **dict(zip(names, self._slave.getReal(references), strict=True))})
        return rows

    def close(self) -> None:
        if self._slave is not None:
            try:
                self._slave.terminate()
            except Exception:
                pass
            self._discard_instance()
        if self._owns_directory:
            shutil.rmtree(self.unzip_directory, ignore_errors=True)

    def __enter__(self) -> FMUDriver:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass

