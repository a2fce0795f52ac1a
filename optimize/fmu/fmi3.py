"""FMI 3.0 behind the FMI 2.0 calls that :class:`optimize.fmu.driver.FMUDriver` makes.

The FMI 3.0 twin (EngineMount3.fmu) has the variables, value references and behaviour of the
FMI 2.0 build; only the function names and a few signatures differ. :class:`FMI3Slave` is fmpy's
FMU3Slave under the FMI 2.0 names the driver uses (``setReal``, ``setupExperiment``, ...), and
:meth:`FMI3Slave.fmi2_calls` gives every entry point the driver calls with the FMI 2.0
signatures, each one FMI 3.0 call on the same ctypes arrays. The driver keeps one code path.
"""
from __future__ import annotations

import ctypes

from fmpy.fmi3 import FMU3Slave, fmi3Boolean, fmi3Float64


def fmi3_logger(sink: list):
    """An FMI 3.0 logger appending (status, category, message) to ``sink``, as the driver's FMI 2.0
    one does (FMI 3.0 messages are plain text: nothing to unescape)."""

    def log(environment, status, category, message):
        sink.append((int(status), (category or b"").decode("utf-8", "replace"),
                     (message or b"").decode("utf-8", "replace")))

    return log


class FMI3Slave(FMU3Slave):
    """fmpy's FMU3Slave with the FMI 2.0 method names FMUDriver calls."""

    def __init__(self, sink: list, **kwargs):
        super().__init__(**kwargs)
        self._sink = sink
        self._start_time = 0.0

    def instantiate(self, callbacks=None, loggingOn=False, visible=False):  # the FMI 2.0 signature
        super().instantiate(visible=visible, loggingOn=loggingOn, logMessage=fmi3_logger(self._sink))

    def setReal(self, vr, values):
        self.setFloat64(vr, values)

    def getReal(self, vr):
        return self.getFloat64(vr)

    def setInteger(self, vr, values):
        self.setInt32(vr, values)

    def getInteger(self, vr):
        return self.getInt32(vr)

    def setupExperiment(self, startTime=0.0, **_):
        self._start_time = startTime  # FMI 3.0 takes it with fmi3EnterInitializationMode

    def enterInitializationMode(self, tolerance=None, startTime=None, stopTime=None):
        super().enterInitializationMode(tolerance=tolerance, startTime=self._start_time if startTime is None
                                        else startTime, stopTime=stopTime)

    def fmi2_calls(self) -> dict:
        """The FMI 2.0 entry points FMUDriver calls (driver.CALLS), with their FMI 2.0 signatures, on
        this instance's FMI 3.0 entry points."""
        dll = self.dll
        flags = [fmi3Boolean(), fmi3Boolean(), fmi3Boolean()]
        last = fmi3Float64()
        pointers = [ctypes.byref(flag) for flag in flags] + [ctypes.byref(last)]
        set_float64, get_float64, do_step = dll.fmi3SetFloat64, dll.fmi3GetFloat64, dll.fmi3DoStep
        enter, set_boolean = dll.fmi3EnterInitializationMode, dll.fmi3SetBoolean

        def set_booleans(component, vrs, n, values):  # fmi2Boolean is an int, fmi3Boolean a C bool
            return set_boolean(component, vrs, n, (fmi3Boolean * n)(*(bool(values[i]) for i in range(n))), n)

        return {
            "fmi2Reset": dll.fmi3Reset,
            "fmi2SetReal": lambda component, vrs, n, values: set_float64(component, vrs, n, values, n),
            "fmi2SetupExperiment": lambda component, *_: 0,  # the start time goes with the next call
            "fmi2EnterInitializationMode": lambda component: enter(component, False, 0.0, 0.0, False, 0.0),
            "fmi2ExitInitializationMode": dll.fmi3ExitInitializationMode,
            "fmi2DoStep": lambda component, t, h, no_set: do_step(component, t, h, bool(no_set), *pointers),
            "fmi2GetReal": lambda component, vrs, n, values: get_float64(component, vrs, n, values, n),
            "fmi2SetInteger": lambda component, vrs, n, values: dll.fmi3SetInt32(component, vrs, n, values, n),
            "fmi2SetBoolean": set_booleans,
            "fmi2SetString": lambda component, vrs, n, values: dll.fmi3SetString(component, vrs, n, values, n),
            "fmi2Terminate": dll.fmi3Terminate,
        }
