"""What the tool knows of EngineMount.fmu, read from its modelDescription.xml: variables, the
design space, the peak outputs, start values.

This module reads the FMU; it does not import the physics package. Everything the optimiser
needs about the model (the design variables, their bounds and periodicity, the unbalanced
design, the start speed) comes from the model description, where ``optimize.fmu.build`` writes
it (the bounds as ``min``/``max``, the periodicity in the tool's ``VendorAnnotations``).
"""
from __future__ import annotations

import difflib
import math
import re
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import fmpy
import numpy as np

MODEL_IDENTIFIER = "EngineMount"
TOOL_NAME = "engine-mount-aca"          # the VendorAnnotations tool whose entries this module reads
PEAK_PREFIX = "peak_"                   # the scalar peak outputs (the objectives one can optimise)
DEFAULT_OBJECTIVE = "peak_dynamic_mount_displacement"  # the vibration amplitude about the static sag
LITERAL_OBJECTIVE = "peak_mount_displacement"          # the paper's objective (mostly static sag)
SPEED_INPUT = "omega"
CYCLE_ANGLE = 4.0 * math.pi             # one four-stroke engine cycle of the crank [rad]


# What a number on the command line may look like (also as a --set value): Python's float() and int() also take "1_000",
# " 7 " and non-ASCII digits, which a typo ("0_0_7" for 0.007) turns into a valid, wrong value.
DECIMAL = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?|[+-]?(inf|infinity|nan)", re.IGNORECASE)
INTEGER = re.compile(r"[+-]?\d+")


def strict_float(text: str) -> float:
    """``text`` as a float if it is written as a plain decimal number; ValueError otherwise."""
    if not isinstance(text, str) or not DECIMAL.fullmatch(text.strip()) or not text.strip().isascii():
        raise ValueError(f"{text!r} is not a number")
    return float(text)


def strict_int(text: str) -> int:
    """``text`` as an int if it is written as plain ASCII digits; ValueError otherwise."""
    if not isinstance(text, str) or not INTEGER.fullmatch(text.strip()) or not text.strip().isascii():
        raise ValueError(f"{text!r} is not an integer")
    return int(text)


INT32 = (-(2**31), 2**31 - 1)           # an FMI 2.0 Integer is a 32-bit signed int (fmi2Integer)


def cycle_duration(omega: float) -> float:
    """Duration of one 720 deg engine cycle at ``omega`` [rad/s], in s."""
    return CYCLE_ANGLE / omega


class FMUError(RuntimeError):
    """The FMU file cannot be used (missing, unreadable, another model, wrong FMI kind)."""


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


@dataclass(frozen=True)
class DesignSpace:
    """The design variables in the optimiser's order, with their bounds, which are periodic
    (a periodic variable lives on [lower, upper)) and the unbalanced design (their start values:
    no balancer mass)."""

    names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    periodic: np.ndarray
    unbalanced: np.ndarray

    @property
    def span(self) -> np.ndarray:
        return self.upper - self.lower

    def values(self, design) -> dict[str, float]:
        """A design vector as FMU parameter values."""
        return dict(zip(self.names, (float(v) for v in design), strict=True))

    def record(self, design) -> dict[str, list[float]]:
        """A design vector as the results files record it: the numbered variables grouped under
        their common name (``balancer_mass_1..4`` -> ``balancer_mass``), periodic values wrapped
        into [lower, upper)."""
        record: dict[str, list[float]] = {}
        for name, value, low, high, periodic in zip(self.names, design, self.lower, self.upper, self.periodic,
                                                    strict=True):
            value = float(value)
            if periodic:
                value = float(low + (value - low) % (high - low))
            record.setdefault(name.rsplit("_", 1)[0], []).append(value)
        return record

    def from_record(self, record) -> np.ndarray:
        """The design vector of a :meth:`record`."""
        groups: dict[str, list[str]] = {}
        for name in self.names:
            groups.setdefault(name.rsplit("_", 1)[0], []).append(name)
        try:
            values = {name: float(record[group][k]) for group, names in groups.items() for k, name in enumerate(names)}
        except (KeyError, IndexError, TypeError, ValueError) as error:
            raise ValueError(f"a design record needs {', '.join(f'{g} ({len(n)} values)' for g, n in groups.items())}"
                             f" ({error!r})") from None
        return np.array([values[name] for name in self.names])

    def to_dict(self) -> dict:
        return {"names": list(self.names), "lower": self.lower.tolist(), "upper": self.upper.tolist(),
                "periodic": [bool(p) for p in self.periodic], "unbalanced": self.unbalanced.tolist()}

    @classmethod
    def from_dict(cls, data) -> DesignSpace:
        return cls(tuple(data["names"]), np.array(data["lower"], dtype=float), np.array(data["upper"], dtype=float),
                   np.array(data["periodic"], dtype=bool), np.array(data["unbalanced"], dtype=float))


FMI_VERSIONS = ("2.0", "3.0")
FMI3_TYPES = {"Float64": "Real", "Int32": "Integer"}


def _number(text: str | None) -> float | None:
    return None if text is None else float(text)


def _variable_entry(path, entry, variables) -> tuple[str, float | None, float | None, bool, float]:
    name = entry.get("name")
    variable = variables.get(name)
    if variable is None or variable.type != "Real" or variable.causality != "parameter":
        raise FMUError(f"{str(path)!r}: design variable {name!r} is not a Real parameter of the FMU")
    return (name, _number(entry.get("lower")), _number(entry.get("upper")), entry.get("periodic") == "true",
            float(variable.start))


def read_design_space(path: str | Path, variables: dict[str, Variable],
                      groups: tuple[str, ...] | None = None) -> DesignSpace:
    """The design space the build wrote into the model description's VendorAnnotations: the
    default one (``DesignVariables``), or the union of the named ``groups`` (``DesignGroups``),
    in the order the FMU lists the groups."""
    try:
        with zipfile.ZipFile(path) as archive:
            root = ET.fromstring(archive.read("modelDescription.xml"))
    except (OSError, KeyError, zipfile.BadZipFile, ET.ParseError) as error:
        raise FMUError(f"{str(path)!r}: cannot read modelDescription.xml ({error})") from None
    tool = f"VendorAnnotations/Tool[@name='{TOOL_NAME}']"
    if root.find(tool) is None:  # FMI 3.0 keeps the tool's annotations under Annotations
        tool = f"Annotations/Annotation[@type='{TOOL_NAME}']"
    if groups is None:
        entries = root.findall(f"{tool}/DesignVariables/Variable")
    else:
        declared = {g.get("name"): g for g in root.findall(f"{tool}/DesignVariables/DesignGroups/Group")}
        unknown = [g for g in groups if g not in declared]
        if unknown or not groups or len(set(groups)) != len(groups):
            raise FMUError(f"design space {','.join(groups)!r}: the FMU declares the groups "
                           f"{', '.join(declared) or '(none)'}; name each at most once, comma-separated")
        entries = [entry for name, group in declared.items() if name in groups for entry in group.findall("Variable")]
    if not entries:
        raise FMUError(f"{str(path)!r} declares no design variables (VendorAnnotations of {TOOL_NAME!r}); "
                       "build it with this version of engine-mount-aca")
    names, lower, upper, periodic, start = zip(*(_variable_entry(path, e, variables) for e in entries))
    return DesignSpace(tuple(names), np.array(lower), np.array(upper), np.array(periodic), np.array(start))


def design_groups(path: str | Path) -> tuple[str, ...]:
    """The design-space groups the FMU declares (empty for an FMU built before groups)."""
    with zipfile.ZipFile(path) as archive:
        root = ET.fromstring(archive.read("modelDescription.xml"))
    return tuple(g.get("name") for g in root.findall(
        f"VendorAnnotations/Tool[@name='{TOOL_NAME}']/DesignVariables/DesignGroups/Group"))


@dataclass
class ModelInterface:
    """What the tool needs to know of the FMU, read once from modelDescription.xml."""

    path: Path
    guid: str
    model_identifier: str
    variables: dict[str, Variable] = field(default_factory=dict)
    design: DesignSpace | None = None
    start_time: float = 0.0
    stop_time: float | None = None
    step_size: float | None = None
    fmi_version: str = "2.0"

    @classmethod
    def read(cls, path: str | Path, design_space: tuple[str, ...] | None = None) -> ModelInterface:
        """The FMU at ``path``, with the default design space or the union of the groups
        ``design_space`` (names from the FMU's DesignGroups annotation)."""
        path = Path(path)
        if not path.is_file():
            raise FMUError(f"FMU file {str(path)!r} does not exist (build it with `engine-mount build-fmu`)")
        try:
            description = fmpy.read_model_description(str(path), validate=False)
        except Exception as error:  # fmpy raises plain Exceptions for broken archives and XML
            raise FMUError(f"{str(path)!r} is not a readable FMU: {error}") from None
        if description.coSimulation is None:
            raise FMUError(f"{str(path)!r} has no co-simulation interface (FMI {description.fmiVersion})")
        identifier = description.coSimulation.modelIdentifier
        if identifier != MODEL_IDENTIFIER:
            raise FMUError(f"{str(path)!r} is the FMU of model {identifier!r}, not {MODEL_IDENTIFIER!r}")
        if description.fmiVersion not in FMI_VERSIONS:
            raise FMUError(f"{str(path)!r} is FMI {description.fmiVersion}; this tool drives FMI 2.0 and 3.0")
        # FMI 3.0 (the twin build): the FMI 2.0 type names, so one code path serves both versions; its
        # arrays of the mount vectors are left out (the tool sets and reads their scalar elements)
        variables = {
            v.name: Variable(v.name, v.valueReference, FMI3_TYPES.get(v.type, v.type), v.causality, v.variability,
                             v.start, getattr(v, "unit", None), v.description)
            for v in description.modelVariables if v.causality != "independent" and not v.dimensions}
        if SPEED_INPUT not in variables:
            raise FMUError(f"{str(path)!r} lacks the input {SPEED_INPUT!r} of the EngineMount interface")
        experiment = description.defaultExperiment
        return cls(path, description.guid, identifier, variables, read_design_space(path, variables, design_space),
                   float(experiment.startTime or 0.0) if experiment else 0.0,
                   float(experiment.stopTime) if experiment and experiment.stopTime else None,
                   float(experiment.stepSize) if experiment and experiment.stepSize else None,
                   description.fmiVersion)

    def parameters(self) -> dict[str, Variable]:
        return {n: v for n, v in self.variables.items() if v.causality in ("parameter", "input")}

    def outputs(self) -> tuple[str, ...]:
        return tuple(n for n, v in self.variables.items() if v.causality == "output")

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

    def start_value(self, name: str) -> Any:
        return self.variables[name].start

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
            raise ValueError(f"unknown parameter {name!r} of {self.model_identifier}{hint} "
                             "(`engine-mount parameters` lists them)")
        if variable.causality not in ("parameter", "input"):
            raise ValueError(f"{name!r} is an {variable.causality} of {self.model_identifier} and cannot be set")
        try:
            if variable.type == "Real":
                if isinstance(value, bool):
                    raise TypeError
                return strict_float(value) if isinstance(value, str) else float(value)
            if variable.type == "Boolean":
                # FMI's own spelling only (docs/reliability.md): "yes" or "on" would be a guess
                if isinstance(value, str) and value.strip().lower() in ("true", "false"):
                    return value.strip().lower() == "true"
                if isinstance(value, bool):
                    return value
                raise ValueError
            if variable.type == "Integer":
                if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
                    raise TypeError
                number = strict_int(value) if isinstance(value, str) else int(value)
                if not INT32[0] <= number <= INT32[1]:
                    # fmi2Integer is 32 bits: a larger value would wrap around (2**32 to 0) in the FMU
                    raise ValueError(f"{name} = {value}: {name} is an FMI Integer, so the value must be in "
                                     f"[{INT32[0]}, {INT32[1]}]")
                return number
            return str(value)
        except ValueError as error:
            if str(error).startswith(f"{name} = "):
                raise
            kinds = {"Real": "a number", "Boolean": "true or false", "Integer": "an integer", "String": "a string"}
            raise ValueError(f"{name} = {value!r}: {name} is {variable.type}, so the value must be "
                             f"{kinds.get(variable.type, variable.type)}") from None
        except (TypeError, OverflowError):
            kinds = {"Real": "a number", "Boolean": "true or false", "Integer": "an integer", "String": "a string"}
            raise ValueError(f"{name} = {value!r}: {name} is {variable.type}, so the value must be "
                             f"{kinds.get(variable.type, variable.type)}") from None
