"""Run-ups: the engine speed ``omega`` driven as a time-varying FMU input through fmpy.

fmpy's ``simulate_fmu(input=...)`` takes a structured array with a ``time`` column and one column
per input (:func:`speed_profile` builds it). For a co-simulation FMU, fmpy sets every input at the
start of each communication step to the table's value at that time (``omega`` has continuous
variability, so fmpy interpolates linearly between the table's rows and holds the first and last
values outside them) and the FMU holds it over the step (:func:`held_speeds` gives those values).
Communication points are ``start + n * output_interval``. The FMU re-anchors its RK4 grid at every
change of ``omega``, so a ramp is followed as a staircase of held speeds, one stair per
communication step (docs/runup.md).
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

DYNAMIC_OUTPUTS = tuple(f"mount_{i}_dynamic_displacement_{a}" for i in (1, 2, 3) for a in "xyz")
FORCE_OUTPUTS = tuple(f"mount_{i}_force_{a}" for i in (1, 2, 3) for a in "xyz")
RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)


def speed_profile(points: Sequence[tuple[float, float]]) -> np.ndarray:
    """fmpy input array (fields ``time`` [s], ``omega`` [rad/s]) through the breakpoints
    ``(time, omega)``: times increasing from 0, speeds finite and >= 0 (0 = engine stopped)."""
    rows = [(float(t), float(w)) for t, w in points]
    if not rows:
        raise ValueError("a speed profile needs at least one (time, omega) point")
    times = [t for t, _ in rows]
    if times[0] != 0.0 or any(b <= a for a, b in zip(times, times[1:])) or not all(map(math.isfinite, times)):
        raise ValueError(f"profile times must start at 0 s and increase strictly, got {times}")
    bad = [w for _, w in rows if not (math.isfinite(w) and w >= 0.0)]
    if bad:
        raise ValueError(f"profile speeds must be finite and >= 0 rad/s, got {bad}")
    return np.array(rows, dtype=[("time", np.float64), ("omega", np.float64)])


def communication_points(stop_time: float, step: float) -> np.ndarray:
    """fmpy's communication points 0, step, 2 step, ... up to ``stop_time`` (a multiple of step)."""
    count = int(round(stop_time / step))
    if not (count >= 1 and abs(count * step - stop_time) <= 1e-9 * stop_time):
        raise ValueError(f"stop time {stop_time!r} s must be a whole number of communication steps of {step!r} s")
    return step * np.arange(count + 1)


def held_speeds(profile: np.ndarray, times: np.ndarray) -> np.ndarray:
    """The speed fmpy sets at each communication time (linear interpolation of the profile,
    holding its ends); the FMU holds it until the next communication point."""
    return np.interp(times, profile["time"], profile["omega"])


def simulate_runup(fmu: str | Path, profile: np.ndarray, step: float, stop_time: float,
                   fixed: Mapping[str, Any] | None = None, outputs: Sequence[str] | None = None) -> np.ndarray:
    """Run the FMU through fmpy's own ``simulate_fmu`` (the API a user of the FMU calls: this
    is the documented example, so it does not go through the tool's driver) with ``omega`` from
    ``profile``, one communication step ``step`` [s] up to ``stop_time`` [s], the FMU parameters
    ``fixed``; fmpy's result array (``time`` and ``outputs``, default every output; row 0 is t = 0
    after initialisation, row n + 1 the end of step n)."""
    import fmpy

    communication_points(stop_time, step)  # checks the step divides the run
    if fixed and "omega" in fixed:
        raise ValueError("omega is the input of a run-up: give it in the profile, not as a fixed parameter")
    return fmpy.simulate_fmu(str(fmu), start_time=0.0, stop_time=stop_time, output_interval=step,
                             start_values=dict(fixed or {}), input=profile,
                             output=list(outputs) if outputs is not None else None)


def mount_norms(result, names: Sequence[str] = DYNAMIC_OUTPUTS) -> np.ndarray:
    """(T, 3) Euclidean norm of each mount's 3-vector (names in mount-major x, y, z order)."""
    vectors = np.stack([np.asarray(result[name], dtype=float) for name in names], axis=-1).reshape(-1, 3, 3)
    return np.sqrt((vectors ** 2).sum(axis=-1))


def cycle_envelope(times: np.ndarray, omega: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Largest value within one 720 deg engine cycle (4 pi / omega at each sample) centred on
    each sample: the run-up's counterpart of a steady-state cycle's peak. A sample at omega = 0
    (no cycle) is its own envelope."""
    times = np.asarray(times, dtype=float)
    values = np.asarray(values, dtype=float)
    half = np.where(np.asarray(omega) > 0.0, 2.0 * np.pi / np.maximum(omega, 1e-300), 0.0)
    lower = np.searchsorted(times, times - half, side="left")
    upper = np.searchsorted(times, times + half, side="right")  # window = values[lower:upper], never empty
    # Range maxima from a sparse table: level j holds the maxima of 2^j consecutive values, and a
    # window is covered by two overlapping blocks of the largest power of two that fits.
    levels = [values]
    while 2 ** len(levels) <= len(values):
        previous, width = levels[-1], 2 ** (len(levels) - 1)
        levels.append(np.maximum(previous[:-width], previous[width:]))
    length = upper - lower
    level = np.floor(np.log2(length)).astype(int)
    out = np.empty_like(values)
    for j in np.unique(level):
        chosen = level == j
        table = levels[j]
        out[chosen] = np.maximum(table[lower[chosen]], table[upper[chosen] - 2 ** j])
    return out
