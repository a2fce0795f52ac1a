"""Driving EngineMount.fmu through fmpy: the one FMU driver of the tool.

An :class:`FMUDriver` holds one extracted FMU with one live instance for its life and resets it
per run. Its hot path, one design evaluation of the optimiser, is :meth:`FMUDriver.peak`:
``fmi2Reset``, set the parameters (and the start speed) by value reference, initialise, one
``fmi2DoStep`` over the horizon, read one output. The FMU is extracted and its model description
parsed once; value references are resolved once. :meth:`FMUDriver.run` is the general
co-simulation loop (fixed steps, outputs at every communication point) that the doctor, the
reference results, the order analysis and the benchmarks use.

Every FMI call after fmi2Instantiate goes through one path, :meth:`FMUDriver._call`: the
library's entry point itself (fmpy has set its argument types; fmpy's wrappers would make new
ctypes arrays and check the status in Python on every call) and one message builder
(:meth:`FMUDriver._refusal`). Messages the FMU logs go to a per-instance list, so a failed call
carries the FMU's own words instead of a bare status code. What pythonfmu's stock binary needs
(see :meth:`FMUDriver._stock_binary_refusal`) is in this one place.
"""
from __future__ import annotations

import ctypes
import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import fmpy
import numpy as np
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2Boolean,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2Integer,
    fmi2Real,
    fmi2String,
    fmi2ValueReference,
)

from ..io import extraction_directory, remove_extraction
from .description import SPEED_INPUT, FMUError, ModelInterface

try:  # one design's seven FMI calls made from C (optimize/fmu/c_host/design_calls.c)
    from . import _design_calls
except ImportError:  # built without a C compiler: the same calls through ctypes
    _design_calls = None

STATUS_NAMES = {0: "OK", 1: "Warning", 2: "Discard", 3: "Error", 4: "Fatal", 5: "Pending"}
FMI2_WARNING, FMI2_FATAL = 1, 4
HOT_PATH_CALLS = ("fmi2Reset", "fmi2SetReal", "fmi2SetupExperiment", "fmi2EnterInitializationMode",
                  "fmi2ExitInitializationMode", "fmi2DoStep", "fmi2GetReal")
# the setter and the ctypes element of each FMI type, for --set values that are not Reals
SETTERS = {"Integer": ("fmi2SetInteger", fmi2Integer), "Boolean": ("fmi2SetBoolean", fmi2Boolean),
           "String": ("fmi2SetString", fmi2String)}
CALLS = HOT_PATH_CALLS + tuple(name for name, _ in SETTERS.values()) + ("fmi2Terminate",)
_ZERO = ctypes.c_double(0.0)  # an argument of the hot path's calls, never written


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
                 unzip_directory: str | Path | None = None, interface: ModelInterface | None = None,
                 calls_from_c: bool = True):
        self.interface = interface if interface is not None else ModelInterface.read(fmu)
        self._owns_directory = unzip_directory is None
        self.unzip_directory = Path(unzip_directory or extraction_directory())
        if self._owns_directory or not (self.unzip_directory / "modelDescription.xml").exists():
            try:
                fmpy.extract(str(self.interface.path), str(self.unzip_directory))
            except BaseException:
                if self._owns_directory:
                    remove_extraction(self.unzip_directory)
                raise
        self.instance_name = instance_name
        # peak()'s seven calls from C where optimize.fmu._design_calls was built (False: through
        # ctypes, as without it; the benchmarks compare the two)
        self.calls_from_c = calls_from_c and _design_calls is not None
        self.messages: list[tuple[int, str, str]] = []  # (status, category, text) of the current run
        self._callbacks = make_callbacks(self.messages)
        self._slave: FMU2Slave | None = None
        self._fixed = {}
        self.set_fixed(fixed or {})
        self._design_vrs = [self.interface.variables[n].value_reference for n in self.interface.design.names]
        # the design and the start speed go to the FMU in one fmi2SetReal call
        self._design_and_speed_vrs = self._design_vrs + [self.interface.variables[SPEED_INPUT].value_reference]
        self._speed_vr = (fmi2ValueReference * 1)(self._design_and_speed_vrs[-1])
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
        self._fixed_reals = groups.pop("Real", ([], []))
        # the other types' (setter, value references, values), as ctypes arrays made once
        self._fixed_others = []
        for kind, (vrs, values) in groups.items():
            name, element = SETTERS[kind]
            items = [v.encode("utf-8") for v in values] if kind == "String" else [int(v) for v in values]
            self._fixed_others.append((name, (fmi2ValueReference * len(vrs))(*vrs), len(vrs),
                                       (element * len(vrs))(*items)))
        self._hot_arrays = None  # the hot path's arrays hold the fixed Reals: made again when used
        self._c_calls = {}  # output references -> DesignCalls on those arrays (or False: none)
        self._horizon = ctypes.c_double(math.nan)  # the last step size of peak(), as an argument

    def _instantiate(self) -> None:
        kind, extra = FMU2Slave, {}
        if self.interface.fmi_version == "3.0":  # the twin build: FMI 3.0 under the FMI 2.0 names (fmi3.py)
            from .fmi3 import FMI3Slave

            kind, extra = FMI3Slave, {"sink": self.messages}
        self._slave = kind(guid=self.interface.guid, unzipDirectory=str(self.unzip_directory),
                           modelIdentifier=self.interface.model_identifier, instanceName=self.instance_name, **extra)
        # pythonfmu's stock binary forwards log records only with logging on; the FMU logs errors only.
        self.messages.clear()
        try:
            self._slave.instantiate(callbacks=self._callbacks, loggingOn=True)
        except Exception:  # fmpy: "Failed to instantiate model" when fmi2Instantiate returns NULL
            self._slave = None
            raise FMUError(f"{self.interface.path} could not be instantiated: "
                           f"{self._logged() or 'fmi2Instantiate returned NULL'}") from None
        self._fresh = True
        # every call goes to the library's entry points (fmpy has set their argument types); the
        # FMI 3.0 twin gives the same calls under the FMI 2.0 names and signatures (fmi3.py)
        self._calls = (self._slave.fmi2_calls() if hasattr(self._slave, "fmi2_calls")
                       else {name: getattr(self._slave.dll, name) for name in CALLS})
        self._component = self._slave.component
        # The hot path's seven entry points, in HOT_PATH_CALLS order, called with ctypes objects
        # (``_component_arg``, c_double, c_size_t). For an FMI 2.0 library they are foreign
        # functions of their own without ctypes' argument converters (``dll[name]``: fmpy's carry
        # argtypes, which convert every argument on every call, about a third of each call's
        # cost); the FMI 3.0 twin's fmi2_calls() take the same objects.
        # They are bound through ctypes.PyDLL on the same library handle: the GIL stays held over
        # the call (the FMU's own binary and pythonfmu's run Python inside and take it back at
        # once with PyGILState_Ensure; handing it over and back costs about 0.3 us per call).
        if hasattr(self._slave, "fmi2_calls"):
            self._hot_calls = tuple(self._calls[name] for name in HOT_PATH_CALLS)
        else:
            library = ctypes.PyDLL(self._slave.dll._name, handle=self._slave.dll._handle)
            self._hot_calls = tuple(library[name] for name in HOT_PATH_CALLS)
        self._component_arg = ctypes.c_void_p(self._component)
        # what DesignCalls calls: the seven entry points' addresses (an FMI 2.0 library only; the
        # FMI 3.0 twin's calls are Python adapters)
        self._entry_points = (None if hasattr(self._slave, "fmi2_calls") else
                              tuple(ctypes.cast(call, ctypes.c_void_p).value for call in self._hot_calls))
        self._c_calls = {}

    # -- the one FMI call path -------------------------------------------------------------------
    def _logged(self, since: int = 0, level: int = 2) -> str:
        """The FMU's own words since message ``since``, at ``level`` (fmi2Discard) or above."""
        return "; ".join(dict.fromkeys(text for status, _, text in self.messages[since:] if status >= level))

    def _refusal(self, call: str, status: int, since: int = 0) -> EvaluationError:
        """The one message builder: what the FMU logged since message ``since``, else the call and
        its status. After fmi2Fatal the instance is gone: the next run instantiates a new one."""
        if status == FMI2_FATAL:
            self._discard_instance()
        said = self._logged(since)
        return EvaluationError(said or f"{call} failed with status {STATUS_NAMES.get(status, status)}", status)

    def _call(self, call: str, *arguments, since: int = 0) -> None:
        status = self._calls[call](self._component, *arguments)
        if status > FMI2_WARNING:
            raise self._refusal(call, status, since)

    def _stock_binary_refusal(self) -> None:
        """pythonfmu's stock binary cannot fail initialisation with fmi2Error: its slave logs the
        refusal (at fmi2Error) and returns OK, then refuses to step. The refusal is reported where
        it belongs, at initialisation. (The FMU's own binary returns fmi2Error there already.)"""
        said = self._logged(level=3)
        if said:
            raise EvaluationError(said, 3)

    def _discard_instance(self) -> None:
        try:
            self._c_calls = {}  # they hold the instance's address
            if self._slave is not None:
                self._slave.freeInstance()
        except Exception:
            pass
        self._slave = None

    def _arrays(self):
        """(value references, values) for one fmi2SetReal of the fixed Reals, the design and the
        start speed, the fixed values filled in; the number of fixed Reals; the output readers;
        the value counts as c_size_t by count; a numpy view of the values."""
        if self._hot_arrays is None:
            vrs, values = self._fixed_reals
            references = [*vrs, *self._design_and_speed_vrs]
            array = (fmi2Real * len(references))(*values)
            self._hot_arrays = ((fmi2ValueReference * len(references))(*references), array, len(vrs), {}, {},
                                np.frombuffer(array, dtype=np.float64))
        return self._hot_arrays

    def _reader(self, references: Sequence[int]):
        """(value references, values, their number as a c_size_t) for one fmi2GetReal of
        ``references``, made once."""
        key = tuple(references)
        readers = (self._hot_arrays or self._arrays())[3]
        reader = readers.get(key)
        if reader is None:
            reader = readers[key] = ((fmi2ValueReference * len(key))(*key), (fmi2Real * len(key))(),
                                     ctypes.c_size_t(len(key)))
        return reader

    def _calls_from_c(self, key: tuple[int, ...]):
        """The DesignCalls that makes :meth:`peak`'s seven calls from C on this instance and the
        hot path's arrays, reading ``key``; False where it cannot (the module was not built, the
        FMI 3.0 twin, --set values that are not Reals, which take calls of their own)."""
        if not self.calls_from_c or self._entry_points is None or self._fixed_others:
            return False
        vrs, values, fixed, _, _, _ = self._hot_arrays or self._arrays()
        out_vrs, out_values, _ = self._reader(key)
        return _design_calls.DesignCalls(self._entry_points, self._component, vrs, values, fixed, out_vrs,
                                         out_values, self.messages, self._slave.dll)

    def _read(self, references: Sequence[int]) -> list[float]:
        vrs, values, _ = self._reader(references)
        self._call("fmi2GetReal", vrs, len(vrs), values)
        return list(values)

    # -- runs ------------------------------------------------------------------------------------
    def start(self, design: Sequence[float] | None = None, start_time: float = 0.0,
              omega: float | None = None) -> None:
        """Reset (unless just instantiated), set the fixed parameters, the design and the start
        value of ``omega`` [rad/s] (the Reals in one fmi2SetReal), initialise.

        The hot path's entry points are called directly (``_hot_calls``, bound once), each status
        checked at once and refused through the one message builder, as :meth:`_call` does."""
        if self._slave is None:
            self._instantiate()
        self.messages.clear()  # messages belong to one run: a long study must not accumulate them
        reset, set_real, setup, enter, exit_, _, _ = self._hot_calls
        component = self._component_arg
        if not self._fresh:
            status = reset(component)
            if status > FMI2_WARNING:
                raise self._refusal("fmi2Reset", status)
        self._fresh = False
        for call, vrs, count, values in self._fixed_others:  # rare: --set of a non-Real
            self._call(call, vrs, count, values)
        vrs, values, count, _, sizes, view = self._hot_arrays or self._arrays()
        if design is not None:
            end = count + len(design)
            # a float64 row is copied through a numpy view of the ctypes array (half the cost of
            # ctypes converting a list); ctypes converts anything else as float() does
            if isinstance(design, np.ndarray) and design.dtype == np.float64:
                view[count:end] = design
            else:
                values[count:end] = design.tolist() if isinstance(design, np.ndarray) else design
            count = end
            if omega is not None:
                values[count] = float(omega)
                count += 1
        if count:
            size = sizes.get(count)
            if size is None:
                size = sizes[count] = ctypes.c_size_t(count)
            status = set_real(component, vrs, size, values)
            if status > FMI2_WARNING:
                raise self._refusal("fmi2SetReal", status)
        if design is None and omega is not None:
            self._set_speed(omega)
        status = setup(component, 0, _ZERO, _ZERO if start_time == 0.0 else ctypes.c_double(start_time), 0, _ZERO)
        if status > FMI2_WARNING:
            raise self._refusal("fmi2SetupExperiment", status)
        status = enter(component)
        if status > FMI2_WARNING:
            raise self._refusal("fmi2EnterInitializationMode", status)
        status = exit_(component)
        if status > FMI2_WARNING:
            raise self._refusal("fmi2ExitInitializationMode", status)
        if self.messages:
            self._stock_binary_refusal()

    def _set_speed(self, omega: float) -> None:
        self._call("fmi2SetReal", self._speed_vr, 1, (fmi2Real * 1)(float(omega)))

    def step(self, time: float, step_size: float) -> None:
        self._call("fmi2DoStep", float(time), float(step_size), 1, since=len(self.messages))

    def references(self, names: Iterable[str]) -> list[int]:
        """Value references of Real variables, resolved once by a caller that reads them often."""
        return [self.interface.variables[n].value_reference for n in names]

    def get(self, names: Iterable[str]) -> list[float]:
        return self._read(self.references(names))

    def peak(
        self, design: Sequence[float], horizon: float, omega: float | None, references: Sequence[int]
    ) -> list[float]:
        """One design evaluation, the optimiser's hot path: the Real outputs ``references`` (peak
        outputs) after one step over ``horizon`` [s] from t = 0, starting at the speed ``omega``
        [rad/s] if given. Seven FMI calls on arrays made once, from C where optimize.fmu._design_calls
        was built (the same calls as the Python path below, call for call); EvaluationError if the
        FMU refuses or any value is not finite."""
        if self._slave is not None:
            key = tuple(references)
            calls = self._c_calls.get(key)
            if calls is None:
                calls = self._c_calls[key] = self._calls_from_c(key)
            if calls and design is not None:
                self.messages.clear()  # as start() does
                reset, self._fresh = not self._fresh, False
                result = calls.evaluate(design, omega, reset, horizon)
                if result.__class__ is list:
                    return result
                if result.__class__ is tuple:  # (the call that refused, its status)
                    raise self._refusal(HOT_PATH_CALLS[result[0]], result[1])
                if result == _design_calls.INITIALISED_WITH_MESSAGES:  # (pythonfmu's stock binary)
                    self._stock_binary_refusal()
                    return self._step_and_read(horizon, references)
                raise self._not_finite(self._reader(key)[1][:], references)  # (NOT_FINITE)
        self.start(design, 0.0, omega)
        return self._step_and_read(horizon, references)

    def _step_and_read(self, horizon: float, references: Sequence[int]) -> list[float]:
        """The rest of :meth:`peak` after initialisation: one step over ``horizon``, the read."""
        _, _, _, _, _, do_step, get_real = self._hot_calls
        step = self._horizon
        if step.value != horizon:  # (a study evaluates one horizon after another)
            step = self._horizon = ctypes.c_double(horizon)
        status = do_step(self._component_arg, _ZERO, step, 1)
        if status > FMI2_WARNING:
            raise self._refusal("fmi2DoStep", status)
        vrs, values, count = self._reader(references)
        status = get_real(self._component_arg, vrs, count, values)
        if status > FMI2_WARNING:
            raise self._refusal("fmi2GetReal", status)
        result = values[:]
        if not all(map(math.isfinite, result)):
            raise self._not_finite(result, references)
        return result

    def _not_finite(self, result: list[float], references: Sequence[int]) -> EvaluationError:
        names = {v.value_reference: n for n, v in self.interface.variables.items() if v.type == "Real"}
        return EvaluationError("; ".join(f"{names[r]} is {v!r}" for r, v in zip(references, result)
                                         if not math.isfinite(v)))

    def run(self, step: float, steps: int, outputs: Sequence[str] | None = None,
            values: Mapping[str, Any] | None = None, speeds: Sequence[float] | None = None,
            start_time: float = 0.0, accumulate: bool = False) -> list[dict[str, float]]:
        """A fixed-step co-simulation: ``values`` (name -> value, on top of the fixed parameters)
        set before initialisation, then ``steps`` steps of ``step`` [s]; with ``speeds``, the input
        omega is set to ``speeds[k]`` before step k (held over the step, as a master does). Returns
        ``{"time": t, name: value}`` for the ``outputs`` (default all) at the start and after
        every step.

        The communication points are ``start + k step`` and each step is the difference of two of
        them, as fmpy's ``simulate_fmu`` does; with ``accumulate`` every step is ``step`` itself
        and the time the running sum, as a C master that adds the step does (the two differ by an
        ulp here and there, and the FMU's values with them)."""
        names = list(outputs if outputs is not None else self.interface.outputs())
        # Integer outputs (the modes' dominant coordinates) are read with fmi2GetInteger, after the Reals
        integers = [n for n in names if self.interface.variables[n].type == "Integer"]
        reals = [n for n in names if n not in integers]
        references, integer_references = self.references(reals), self.references(integers)
        saved = dict(self._fixed)
        try:
            self.set_fixed({**saved, **(values or {})})
            self.start(start_time=start_time)
        finally:
            self.set_fixed(saved)
        rows, time = [], start_time
        for k in range(steps + 1):
            if k:
                if speeds is not None:
                    self._set_speed(speeds[k - 1])
                # communication points start + k step, each step the difference of two (as fmpy
                # does): no drift over a long run, and the same doubles as fmpy's simulate_fmu
                following = time + step if accumulate else start_time + k * step
                self.step(time, step if accumulate else following - time)
                time = following
            row = {"time": time, **dict(zip(reals, self._read(references), strict=True))}
            if integers:
                row.update(zip(integers, self._slave.getInteger(integer_references), strict=True))
            rows.append({"time": time, **{name: row[name] for name in names}})
        return rows

    def close(self) -> None:
        if self._slave is not None:
            try:
                self._call("fmi2Terminate")
            except EvaluationError:
                pass
            self._discard_instance()
        if self._owns_directory:
            remove_extraction(self.unzip_directory)

    def __enter__(self) -> FMUDriver:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass

