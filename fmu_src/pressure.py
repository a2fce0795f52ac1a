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
import io
import math
import os
import stat
from dataclasses import dataclass

import numpy as np

from .parameters import ParameterError

CYCLE_DEGREES = 720.0
# The largest trace file read [bytes]: a trace at 0.01 deg over the whole cycle (72,000 rows) is
# about 2 MB; anything much bigger is not a pressure trace (/dev/zero, a disk image, a log).
MAX_TRACE_BYTES = 16 * 1024 * 1024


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


def _read_trace_text(path: str, parameter: str) -> str:
    """The text of a regular file of at most MAX_TRACE_BYTES. Opened without blocking (a FIFO
    would wait for a writer forever) and checked before reading (a device would never end)."""
    try:
        descriptor = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except OSError as error:
        raise ParameterError(parameter, path, f"a readable CSV file ({error.__class__.__name__}: "
                                              f"{error.strerror or error})") from None
    try:
        info = os.fstat(descriptor)
        if not stat.S_ISREG(info.st_mode):
            raise ParameterError(parameter, path, "a regular file (this is a directory, device, FIFO or socket)")
        if info.st_size > MAX_TRACE_BYTES:
            raise ParameterError(parameter, path, f"a CSV file of at most {MAX_TRACE_BYTES} bytes "
                                                  f"(this one has {info.st_size})")
        with os.fdopen(descriptor, "rb", closefd=False) as handle:
            data = handle.read(MAX_TRACE_BYTES + 1)
    except OSError as error:
        raise ParameterError(parameter, path, f"a readable CSV file ({error.__class__.__name__}: "
                                              f"{error.strerror or error})") from None
    finally:
        os.close(descriptor)
    if len(data) > MAX_TRACE_BYTES:  # it grew while being read
        raise ParameterError(parameter, path, f"a CSV file of at most {MAX_TRACE_BYTES} bytes")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as error:
        raise ParameterError(parameter, path, f"a text (UTF-8) CSV file; byte {error.start} is not text") from None


def load_pressure_trace(path: str | os.PathLike, parameter: str = "pressure_trace_file") -> PressureTrace:
    """Read a CSV of (crank degrees after firing TDC, gauge pressure in Pa).

    Rules: a regular file of at most MAX_TRACE_BYTES (16 MiB); two numeric columns; an optional
    header line; angles strictly increasing, starting at 0 and not beyond 720 (a row at 720 must
    repeat the value at 0); at least 8 rows; finite values. Any violation raises ParameterError
    naming ``parameter``, the file and the broken rule, and never the file's content: a host
    that forwards this parameter must not become a way to read other files.
    """
    path = str(path)
    text = _read_trace_text(path, parameter)
    try:
        rows = [(number, row) for number, row in enumerate(csv.reader(io.StringIO(text, newline="")), start=1)
                if row and any(cell.strip() for cell in row)]
    except csv.Error:
        raise ParameterError(parameter, path, "a CSV file (this one is not: binary or malformed)") from None
    angles, pressures = [], []
    for line_number, row in rows:
        try:
            if len(row) < 2:
                raise ValueError
            angle, pressure = (float(cell) for cell in row[:2])
        except ValueError:
            if not angles and line_number == rows[0][0]:
                continue  # header
            raise ParameterError(
                parameter, path, f"two numeric columns (crank deg, Pa) on every line; line {line_number} is not"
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
