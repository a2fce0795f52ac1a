"""FMI 2.0 co-simulation slave ``SpeedProfile``: the engine speed a system feeds to EngineMount.

The second FMU of the worked system (optimize/fmu/system/, docs/fmi-tools.md "EngineMount in a
system"): an output ``omega`` [rad/s] that starts at ``speed`` and changes at ``ramp_rate`` from
``ramp_start`` on, never below 0. Its value at a communication point is the profile at that time,
so a host that reads it at initialisation (libcosim, ecos) and one that reads it after each step
(fmpy.ssp) see the same numbers at the same times. Built with pythonfmu and the project's own
binary (optimize/fmu/build.py ``build_python_fmu``); it needs only the standard library.
"""
from __future__ import annotations

import math

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Initial, Fmi2Status

ENGINE_SPEED = 159.0  # rad/s, Table 1's speed (EngineMount's omega start value)
PARAMETERS = (
    # name, default, description
    ("speed", ENGINE_SPEED, "engine speed before the ramp [rad/s] (>= 0)"),
    ("ramp_rate", 0.0, "rate of change of the speed from ramp_start on [rad/s2] (0: constant speed)"),
    ("ramp_start", 0.0, "time the ramp starts [s]"),
)
UNITS = {"speed": "rad/s", "ramp_rate": "rad/s2", "ramp_start": "s", "omega": "rad/s"}


def profile(time: float, speed: float, ramp_rate: float, ramp_start: float) -> float:
    """The speed at ``time``: ``speed`` until ``ramp_start``, then a ramp at ``ramp_rate``, >= 0."""
    return max(0.0, speed + ramp_rate * max(0.0, time - ramp_start))


class SpeedProfile(Fmi2Slave):
    author = "engine-mount-aca contributors"
    description = "Engine speed profile (constant, or a ramp) driving EngineMount's omega input"
    license = "MIT"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for name, default, text in PARAMETERS:
            setattr(self, name, default)
            self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.tunable, description=text))
        # computed when read: a host may read it in initialisation mode, after setting the parameters
        # and before fmi2ExitInitializationMode (libcosim does, to pass it on to EngineMount)
        self.register_variable(Real("omega", causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                                    initial=Fmi2Initial.calculated, description="engine speed [rad/s]",
                                    getter=lambda: profile(self._time, self.speed, self.ramp_rate, self.ramp_start)))
        self._time = 0.0

    def _check(self) -> str | None:
        for name, _, _ in PARAMETERS:
            value = getattr(self, name)
            if not math.isfinite(value):
                return f"{name} = {value!r} is not allowed: a finite number"
        if self.speed < 0.0:
            return f"speed = {self.speed!r} rad/s is not allowed: a speed >= 0 rad/s"
        return None

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._time = float(start_time)

    def exit_initialization_mode(self):
        problem = self._check()
        if problem:
            self.log(problem, Fmi2Status.error, "logStatusError")
            return Fmi2Status.error
        return None

    def do_step(self, current_time, step_size):
        problem = self._check()
        if problem:
            self.log(f"{problem}; the step was not taken", Fmi2Status.error, "logStatusError")
            return Fmi2Status.error
        self._time = current_time + step_size
        return True
