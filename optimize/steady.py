"""One steady-state engine cycle of EngineMount.fmu at a chosen speed, on an FMUInstance.

The FMU starts on its periodic steady state at the start value of ``omega`` (parameter
``start_in_steady_state``, default true), so one 720 deg cycle from t = 0 is the steady-state
cycle. On that cycle the FMU's internal RK4 grid step is the largest step not above
``solver_step`` that divides the cycle exactly (docs/model.md, section 6): :func:`grid_step`
restates that documented rule so that a caller can put communication points on the grid.
"""
from __future__ import annotations

import contextlib
import math
import os
from typing import Any, Iterable, Iterator, Mapping

from threadpoolctl import threadpool_limits

from fmu_src.simulation import PEAK_OUTPUTS, cycle_duration

from .fmu_runner import EvaluationError, FMUInstance

DEFAULT_SOLVER_STEP = 1e-4  # s, the FMU's default solver_step (used if its start value is missing)


@contextlib.contextmanager
def captured_fmu_messages() -> Iterator[None]:
    """While evaluating in this process: the FMU's messages only through its logger (which the
    instance captures and the caller reports), not also on stderr; one BLAS thread, as in worker
    processes, so that the arithmetic does not depend on where an evaluation runs."""
    before = os.environ.get("ENGINE_MOUNT_FMU_QUIET")
    os.environ["ENGINE_MOUNT_FMU_QUIET"] = "1"
    try:
        with threadpool_limits(limits=1, user_api="blas"):
            yield
    finally:
        if before is None:
            os.environ.pop("ENGINE_MOUNT_FMU_QUIET", None)
        else:
            os.environ["ENGINE_MOUNT_FMU_QUIET"] = before


def grid_step(omega: float, solver_step: float) -> float:
    """The FMU's internal step on the steady cycle at ``omega`` [s] (docs/model.md, section 6)."""
    period = cycle_duration(omega)
    return period / math.ceil(period / solver_step * (1.0 - 1e-12))


def steps_per_cycle(omega: float, solver_step: float) -> int:
    return int(round(cycle_duration(omega) / grid_step(omega, solver_step)))


def solver_step_of(instance: FMUInstance, fixed: Mapping[str, Any]) -> float:
    """The solver step these fixed parameters give (their value, else the FMU's start value)."""
    if "solver_step" in fixed:
        return float(fixed["solver_step"])
    start = instance.interface.variables["solver_step"].start
    return float(start) if start is not None else DEFAULT_SOLVER_STEP


def start_cycle(instance: FMUInstance, fixed: Mapping[str, Any], omega: float, design: Iterable[float]) -> None:
    """Reset the instance and initialise it on the steady state at ``omega`` with ``design``."""
    instance.set_fixed({**fixed, "omega": float(omega), "start_in_steady_state": True})
    instance.start(design)


def steady_state_peaks(instance: FMUInstance, fixed: Mapping[str, Any], omega: float,
                       design: Iterable[float]) -> list[float]:
    """The three peak outputs (PEAK_OUTPUTS, [m, m, N]) over one steady-state cycle at ``omega``:
    one FMU evaluation (reset, initialise on the steady state, one step over 4 pi / omega)."""
    start_cycle(instance, fixed, omega, design)
    instance.step(0.0, cycle_duration(omega))
    values = instance.get(PEAK_OUTPUTS)
    if not all(math.isfinite(v) for v in values):
        raise EvaluationError(f"{dict(zip(PEAK_OUTPUTS, values))} at omega = {omega:g} rad/s")
    return [float(v) for v in values]
