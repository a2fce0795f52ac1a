"""Cylinder gas pressure over the four-stroke cycle.

``psi`` is the cycle angle in degrees after the cylinder's firing top dead centre, in [0, 720):
expansion 0-180, exhaust 180-360, intake 360-540, compression 540-720. Both sources return the
gauge pressure, i.e. the cylinder pressure above crankcase pressure, in Pa.

The built-in cycle is closed-form (docs/model.md, "Gas pressure"): a polytropic compression and
expansion of the slider-crank volume, with combustion raising the pressure by the factor
``1 + (Pi - 1) x_b`` where ``x_b`` is a Wiebe burnt fraction, and a smooth blow-down to intake
pressure between exhaust valve opening and bottom dead centre.
"""
from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass

import numpy as np

from .parameters import ParameterError

CYCLE_DEGREES = 720.0


def _centred(psi_deg: np.ndarray) -> np.ndarray:
    """Cycle angle mapped to [-360, 360): firing TDC at 0, compression at negative angles."""
    return np.mod(np.asarray(psi_deg, dtype=float) + 360.0, CYCLE_DEGREES) - 360.0


@dataclass(frozen=True)
class BuiltinPressureCycle:
    """Closed-form diesel cycle (all angles in degrees after firing TDC)."""

    crank_radius: float
    rod_length: float
    compression_ratio: float
    polytropic_exponent: float
    intake_pressure: float
    crankcase_pressure: float
    combustion_start: float
    combustion_duration: float
    wiebe_efficiency: float
    wiebe_form: float
    combustion_pressure_ratio: float
    exhaust_valve_opening: float

    def volume_ratio(self, psi_deg: np.ndarray) -> np.ndarray:
        """V(psi) / V_clearance from the exact slider-crank piston travel."""
        angle = np.radians(psi_deg)
        lam = self.crank_radius / self.rod_length
        travel = self.crank_radius * (1.0 - np.cos(angle)) + self.rod_length * (
            1.0 - np.sqrt(1.0 - (lam * np.sin(angle)) ** 2))
        return 1.0 + (self.compression_ratio - 1.0) * travel / (2.0 * self.crank_radius)

    def burnt_fraction(self, centred_deg: np.ndarray) -> np.ndarray:
        # Untruncated Wiebe function: smooth through the end of combustion.
        progress = np.clip((centred_deg - self.combustion_start) / self.combustion_duration, 0.0, None)
        return 1.0 - np.exp(-self.wiebe_efficiency * progress ** (self.wiebe_form + 1.0))

    def blowdown_factor(self, centred_deg: np.ndarray) -> np.ndarray:
        """1 before exhaust valve opening, 0 from bottom dead centre on, with a C2 smoothstep
        between (a kink in the forcing would cost the RK4 solver its fourth order)."""
        s = np.clip((centred_deg - self.exhaust_valve_opening) / (180.0 - self.exhaust_valve_opening), 0.0, 1.0)
        return 1.0 - s ** 3 * (10.0 - 15.0 * s + 6.0 * s * s)

    def absolute(self, psi_deg) -> np.ndarray:
        centred = _centred(psi_deg)
        closed = np.abs(centred) <= 180.0  # both valves shut: compression and expansion strokes
        motored = (
            self.intake_pressure * (self.compression_ratio / self.volume_ratio(centred)) ** self.polytropic_exponent
        )
        combustion = 1.0 + (self.combustion_pressure_ratio - 1.0) * self.burnt_fraction(centred) * self.blowdown_factor(
            centred
        )
        return np.where(closed, motored * combustion, self.intake_pressure)

    def gauge(self, psi_deg) -> np.ndarray:
        return self.absolute(psi_deg) - self.crankcase_pressure


@dataclass(frozen=True)
class PressureTrace:
    """A measured gauge-pressure trace, linearly interpolated and periodic over 720 deg."""

    angle_deg: np.ndarray
    pressure_pa: np.ndarray
    source: str = ""

    def gauge(self, psi_deg) -> np.ndarray:
        return np.interp(np.mod(psi_deg, CYCLE_DEGREES), self.angle_deg, self.pressure_pa, period=CYCLE_DEGREES)


def load_pressure_trace(path: str | os.PathLike, parameter: str = "pressure_trace_file") -> PressureTrace:
    """Read a CSV of (crank degrees after firing TDC, gauge pressure in Pa).

    Rules: two numeric columns; an optional header line; angles strictly increasing, starting at
    0 and not beyond 720 (a row at 720 must repeat the value at 0); at least 8 rows; finite
    values. Any violation raises ParameterError naming ``parameter`` and the file.
    """
    path = str(path)
    try:
        with open(path, newline="", encoding="utf-8") as handle:
            rows = [row for row in csv.reader(handle) if row and any(cell.strip() for cell in row)]
    except (OSError, UnicodeDecodeError) as error:
        raise ParameterError(parameter, path, f"a readable CSV file ({error.__class__.__name__}: {error})") from None
    angles, pressures = [], []
    for line_number, row in enumerate(rows, start=1):
        try:
            angle, pressure = (float(cell) for cell in row[:2])
            if len(row) < 2:
                raise ValueError
        except ValueError:
            if line_number == 1 and not angles:
                continue  # header
            raise ParameterError(
                parameter, path, f"two numeric columns (crank deg, Pa); line {line_number} is {row!r}"
            ) from None
        angles.append(angle)
        pressures.append(pressure)
    angle_arr = np.array(angles, dtype=float)
    pressure_arr = np.array(pressures, dtype=float)
    problem = None
    if angle_arr.size < 8:
        problem = f"at least 8 rows of (crank deg, Pa); found {angle_arr.size}"
    elif not (np.all(np.isfinite(angle_arr)) and np.all(np.isfinite(pressure_arr))):
        problem = "finite numbers only"
    elif angle_arr[0] != 0.0 or angle_arr[-1] > CYCLE_DEGREES:
        problem = f"crank angles from 0 to at most 720 deg; found {angle_arr[0]:g} to {angle_arr[-1]:g}"
    elif np.any(np.diff(angle_arr) <= 0.0):
        problem = "strictly increasing crank angles"
    elif angle_arr[-1] == CYCLE_DEGREES and not math.isclose(
        pressure_arr[-1], pressure_arr[0], rel_tol=1e-9, abs_tol=1e-6
    ):
        problem = "the row at 720 deg repeating the pressure at 0 deg (the cycle is periodic)"
    if problem:
        raise ParameterError(parameter, path, f"a pressure trace with {problem}")
    if angle_arr[-1] == CYCLE_DEGREES:
        angle_arr, pressure_arr = angle_arr[:-1], pressure_arr[:-1]
    angle_arr.setflags(write=False)
    pressure_arr.setflags(write=False)
    return PressureTrace(angle_arr, pressure_arr, source=path)


def write_pressure_trace(path: str | os.PathLike, angle_deg, pressure_pa) -> None:
    """Write a trace in the format :func:`load_pressure_trace` reads; written beside and renamed
    over ``path``, so a reader never sees a half-written trace."""
    angles, pressures = np.asarray(angle_deg, float).tolist(), np.asarray(pressure_pa, float).tolist()
    rows = "".join(f"{a!r},{p!r}\n" for a, p in zip(angles, pressures))
    staged = f"{os.fspath(path)}.{os.getpid()}.tmp"
    with open(staged, "w", encoding="utf-8") as handle:
        handle.write("crank_angle_deg,gauge_pressure_Pa\n" + rows)
    os.replace(staged, path)
