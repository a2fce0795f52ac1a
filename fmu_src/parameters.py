"""The model's parameters: names, SI units, defaults, descriptions and the checks on each.

This table is the single source of truth for the parameter set. The FMU registers one variable
per entry (same name, unit and description), the optimiser's ``--set`` option validates against
it, and the docs list it. Defaults are Table 1 of the paper where the paper gives a value and a
documented choice (docs/model.md, "Parameters the paper leaves out") everywhere else.

Nothing here knows about FMI.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any


class ParameterError(ValueError):
    """A parameter value the model cannot accept.

    The message always names the parameter, the offending value and what is allowed, so that it
    can be shown verbatim to a user (FMI logger, CLI, exception text).
    """

    def __init__(self, name: str, value: Any, allowed: str, unit: str = ""):
        self.name = name
        self.value = value
        self.allowed = allowed
        shown = f"{value!r}" if not isinstance(value, float) else f"{value:.10g}"
        unit_text = f" {unit}" if unit and unit != "1" else ""
        super().__init__(f"{name} = {shown}{unit_text} is not allowed: {allowed}")


@dataclass(frozen=True)
class ParameterSpec:
    """One model parameter.

    ``minimum``/``maximum`` bound the value; ``exclusive_minimum`` makes the lower bound strict
    (for "positive"). Cross-parameter rules (crank radius below rod length, firing angles
    consistent with crank phases, solver step against the highest harmonic, a non-singular
    mount stiffness matrix) live in :mod:`fmu_src.model`.
    """

    name: str
    default: Any
    unit: str
    description: str
    kind: type = float
    minimum: float | None = None
    maximum: float | None = None
    exclusive_minimum: bool = False
    exclusive_maximum: bool = False
    design: bool = False
    tunable: bool = False  # may change between communication steps of a running simulation
    choices: tuple = ()    # for an Integer parameter: its allowed values, with their meaning below
    choice_text: str = ""
    period: float | None = None  # a periodic design variable: its values modulo ``period`` are the same design
    group: str = ""              # a design variable's design-space group (DESIGN_GROUPS)

    def allowed_text(self) -> str:
        if self.kind is bool:
            return "a Boolean"
        if self.kind is str:
            return "a string"
        if self.kind is int:
            return self.choice_text or "one of " + ", ".join(str(c) for c in self.choices)
        unit = "" if self.unit == "1" else f" {self.unit}"
        if self.minimum is None and self.maximum is None:
            return "a finite number"
        if self.maximum is None:
            relation = ">" if self.exclusive_minimum else ">="
            return f"a finite number {relation} {self.minimum:g}{unit}"
        if self.minimum is None:
            relation = "<" if self.exclusive_maximum else "<="
            return f"a finite number {relation} {self.maximum:g}{unit}"
        left = "(" if self.exclusive_minimum else "["
        right = ")" if self.exclusive_maximum else "]"
        return f"a finite number in {left}{self.minimum:g}, {self.maximum:g}{right}{unit}"

    def check(self, value: Any) -> Any:
        """Return ``value`` converted to this parameter's kind, or raise ParameterError."""
        if self.kind is bool:
            if isinstance(value, bool):
                return value
            if isinstance(value, (int, float)) and value in (0, 1):
                return bool(value)
            raise ParameterError(self.name, value, self.allowed_text(), self.unit)
        if self.kind is str:
            if not isinstance(value, str):
                raise ParameterError(self.name, value, self.allowed_text(), self.unit)
            return value
        if self.kind is int:
            # an integral float (a Real-typed master, JSON) is accepted; 1.5 or True is not
            if isinstance(value, bool) or not isinstance(value, (int, float)) or value not in self.choices:
                raise ParameterError(self.name, value, self.allowed_text(), self.unit)
            return int(value)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise ParameterError(self.name, value, self.allowed_text(), self.unit) from None
        value = float(value)
        if not math.isfinite(value):
            raise ParameterError(self.name, value, self.allowed_text(), self.unit)
        below = self.minimum is not None and (
            value < self.minimum or (self.exclusive_minimum and value == self.minimum)
        )
        above = self.maximum is not None and (
            value > self.maximum or (self.exclusive_maximum and value == self.maximum)
        )
        if below or above:
            raise ParameterError(self.name, value, self.allowed_text(), self.unit)
        return value


def _positive(name, default, unit, description, **kw) -> ParameterSpec:
    return ParameterSpec(name, default, unit, description, minimum=0.0, exclusive_minimum=True, **kw)


def _nonnegative(name, default, unit, description, **kw) -> ParameterSpec:
    return ParameterSpec(name, default, unit, description, minimum=0.0, **kw)


def _finite(name, default, unit, description, **kw) -> ParameterSpec:
    return ParameterSpec(name, default, unit, description, **kw)


# Mount layout (project choice, docs/model.md): two front mounts left and right of the block and
# one rear (gearbox-side) mount, a little below the centre of mass; x is up the cylinder axis.
_MOUNT_POSITIONS = {1: (-0.10, 0.25, 0.20), 2: (-0.10, -0.25, 0.20), 3: (-0.05, 0.00, -0.40)}
# Table 1 stiffnesses [N/m].
_MOUNT_STIFFNESS = {
    1: (3.5e4, 7.9e4, 3.5e4),
    2: (2.3e4, 8.0e4, 3.8e4),
    3: (3.5e4, 7.5e4, 3.7e4),
}
# Rubber mounts: a loss factor eta, roughly constant with frequency, turned into the viscous damping
# c = eta k / (2 pi f_ref) that has that loss factor at f_ref. 50 Hz is the second engine order at
# Table 1's 1,518 rpm, the geometric middle of orders 1-4 there, so eta(f) = eta f / f_ref stays
# within a factor two of eta over orders 1-4 (docs/model.md, "Mount damping").
MOUNT_LOSS_FACTOR = 0.15
MOUNT_LOSS_FREQUENCY = 50.0  # f_ref [Hz]
_CYLINDER_Z = (0.135, 0.045, -0.045, -0.135)
_BALANCER_Z = (0.18, 0.06, -0.06, -0.18)
PAPER_CRANK_PHASES = (0.0, 0.0, 0.0, 0.0)
PAPER_FIRING_ANGLES = (0.0, 360.0, 360.0, 0.0)
INLINE_FOUR_CRANK_PHASES = (0.0, 180.0, 180.0, 0.0)
INLINE_FOUR_FIRING_ANGLES = (0.0, 540.0, 180.0, 360.0)  # firing order 1-3-4-2
# Second-order (Lanchester) balancer shafts (docs/inline_four.md): in the sump below the crank
# axis, either side of the cylinder plane, midway along the block where the in-line four's
# secondary force acts, so that an equal pair gives a pure vertical force and no pitch or yaw.
_LANCHESTER_POSITIONS = {1: (-0.12, 0.08, 0.0), 2: (-0.12, -0.08, 0.0)}
# The design box of a shaft's unbalance [kg m]: about three times what the default engine needs
# (U = m_rec r A2 / 2 = 0.0070 kg m per shaft), so that the optimum is not cut off by the box.
LANCHESTER_UNBALANCE_MAX = 0.02
CRANK_GROUP, LANCHESTER_GROUP = "crank", "lanchester"
SIDE_FORCE_PRINTED = 0  # side_force_model: eq. 7-8 as printed
SIDE_FORCE_COUPLE = 1   # side_force_model: reaction couple about the crank axis


def _build_table() -> tuple[ParameterSpec, ...]:
    specs: list[ParameterSpec] = []
    for j in range(1, 5):
        specs.append(ParameterSpec(
            f"balancer_mass_{j}", 0.0, "kg",
            f"Mass of balancer disc {j} (design variable; 0 = no disc)",
            minimum=0.0, maximum=1.0, design=True, tunable=True, group=CRANK_GROUP))
    for j in range(1, 5):
        specs.append(_finite(
            f"balancer_lead_angle_{j}", 180.0, "deg",
            f"Lead angle of balancer disc {j} from cylinder 1's crank throw, in the direction of "
            "rotation (design variable, periodic over 360 deg; 180 = opposite the throw)",
            design=True, tunable=True, period=360.0, group=CRANK_GROUP))
    specs += [
        _positive("crank_mass", 3.5, "kg", "Crank mass per cylinder, taken at the crank radius (Table 1 m1)"),
        _positive("rod_mass", 1.02, "kg", "Connecting-rod mass per cylinder (Table 1 m2)"),
        _positive("piston_mass", 1.5, "kg", "Piston mass per cylinder (Table 1 m3)"),
        _positive("crank_radius", 0.03, "m", "Crank radius r (Table 1 'crank length')"),
        _positive("rod_length", 0.12, "m", "Connecting-rod length l (Table 1)"),
        _positive("engine_mass", 250.0, "kg", "Mass of the engine block M (Table 1)"),
    ]
    for axis_index, axis in enumerate("xyz"):
        for i in range(1, 4):
            specs.append(_positive(
                f"mount_{i}_k{axis}", _MOUNT_STIFFNESS[i][axis_index], "N/m",
                f"Stiffness of mount {i} along {axis} (Table 1)"))
    specs += [
        _positive("engine_Jxx", 14.0, "kg.m2", "Principal moment of inertia of the block about x (cylinder axis)"),
        _positive("engine_Jyy", 16.3, "kg.m2", "Principal moment of inertia of the block about y (transverse)"),
        _positive("engine_Jzz", 12.7, "kg.m2", "Principal moment of inertia of the block about z (crankshaft)"),
    ]
    for i in range(1, 4):
        for axis_index, axis in enumerate("xyz"):
            specs.append(_finite(
                f"mount_{i}_{axis}", _MOUNT_POSITIONS[i][axis_index], "m",
                f"Position of mount {i} along {axis} from the block's centre of mass"))
    specs += [
        ParameterSpec("mount_loss_factor", MOUNT_LOSS_FACTOR, "1",
                      "Loss factor eta of the rubber mounts at mount_loss_frequency: every mount gets the "
                      "viscous damping eta k / (2 pi f_ref) on top of its mount_*_c*, so its damping follows "
                      "its stiffness (0 with mount_*_c* = 0 reproduces the paper's undamped mounts)",
                      minimum=0.0, maximum=2.0),
        _positive("mount_loss_frequency", MOUNT_LOSS_FREQUENCY, "Hz",
                  "Frequency f_ref at which the mounts' viscous damping has the loss factor mount_loss_factor "
                  "(the loss factor grows as f / f_ref)"),
    ]
    for i in range(1, 4):
        for axis in "xyz":
            specs.append(_nonnegative(
                f"mount_{i}_c{axis}", 0.0, "N.s/m",
                f"Viscous damping of mount {i} along {axis} added to its loss-factor damping (a dashpot or "
                "hydraulic mount; 0 = rubber only)"))
    for i in range(1, 5):
        specs.append(_finite(f"cylinder_{i}_z", _CYLINDER_Z[i - 1], "m",
                             f"Axial station of cylinder {i} on the crank axis (cylinder 1 at the front)"))
    for j in range(1, 5):
        specs.append(_finite(f"balancer_{j}_z", _BALANCER_Z[j - 1], "m",
                             f"Axial station of balancer disc {j} on the crank axis"))
    specs.append(_positive("balancer_radius", 0.3, "m", "Radius r_d at which the balancer masses sit (eq. 10)"))
    for i in range(1, 5):
        specs.append(_finite(f"crank_phase_{i}", PAPER_CRANK_PHASES[i - 1], "deg",
                             f"Crank phase of cylinder {i}: its crank angle is theta + phase "
                             "(0 for all = paper formulation; 0/180/180/0 = real in-line four)"))
    for i in range(1, 5):
        specs.append(ParameterSpec(
            f"firing_angle_{i}", PAPER_FIRING_ANGLES[i - 1], "deg",
            f"Crank angle theta at which cylinder {i} fires, within the 720 deg cycle; must be "
            f"that cylinder's top dead centre (congruent to -crank_phase_{i} modulo 360 deg)",
            minimum=0.0, maximum=720.0, exclusive_maximum=True))
    specs += [
        ParameterSpec("rod_rotating_fraction", 2.0 / 3.0, "1",
                      "Fraction f of the rod mass lumped at the crank pin (rotating); 1 - f reciprocates",
                      minimum=0.0, maximum=1.0),
        _positive("bore", 0.07, "m", "Cylinder bore D (eq. 7-8)"),
        _nonnegative("gas_pressure_scale", 1.0, "1",
                     "Multiplier on the cylinder gas pressure (0 switches gas force off; load)", tunable=True),
        ParameterSpec("compression_ratio", 17.0, "1", "Geometric compression ratio of the built-in cycle",
                      minimum=1.0, exclusive_minimum=True, maximum=100.0),
        ParameterSpec("polytropic_exponent", 1.35, "1",
                      "Polytropic exponent of compression and expansion in the built-in cycle",
                      minimum=1.0, maximum=1.67),
        _positive("intake_pressure", 1.0e5, "Pa",
                  "Absolute cylinder pressure at bottom dead centre before compression (built-in cycle)"),
        _nonnegative("crankcase_pressure", 1.0e5, "Pa",
                     "Absolute crankcase pressure; the gas force uses the pressure above it"),
        ParameterSpec("combustion_start", -10.0, "deg",
                      "Start of combustion relative to firing top dead centre (Wiebe function)",
                      minimum=-90.0, maximum=90.0),
        ParameterSpec("combustion_duration", 35.0, "deg", "Combustion duration of the Wiebe function",
                      minimum=0.0, exclusive_minimum=True, maximum=180.0),
        _positive("wiebe_efficiency", 5.0, "1", "Wiebe efficiency parameter a (burnt fraction 1 - exp(-a))"),
        _nonnegative("wiebe_form", 2.0, "1", "Wiebe form factor m (m >= 2 keeps the forcing twice differentiable)"),
        ParameterSpec("combustion_pressure_ratio", 2.6, "1",
                      "Ratio of fired to motored pressure once combustion is complete (built-in cycle)",
                      minimum=1.0, maximum=20.0),
        ParameterSpec("exhaust_valve_opening", 130.0, "deg",
                      "Exhaust valve opening after firing top dead centre; the cylinder blows down "
                      "to intake pressure between it and bottom dead centre",
                      minimum=0.0, exclusive_minimum=True, maximum=180.0, exclusive_maximum=True),
        ParameterSpec("pressure_trace_file", "", "",
                      "CSV of a measured gauge pressure trace (crank degrees 0-720 after firing TDC, "
                      "pressure in Pa); empty = built-in cycle", kind=str),
        _finite("crank_angle_start", 0.0, "rad", "Crank angle theta at the start time (0 = cylinder 1 at TDC)"),
        _positive("solver_step", 1.0e-4, "s",
                  "Internal fixed step of the classical RK4 solver (independent of the communication step)"),
        _nonnegative("settle_time", 0.0, "s",
                     "Time after the start from which the peak outputs are recorded"),
        ParameterSpec("start_in_steady_state", True, "",
                      "Start on the periodic steady state of the RK4 map at the start speed "
                      "(false: start at rest, transient included; a start speed of 0 starts at rest)",
                      kind=bool),
        ParameterSpec("side_force_model", SIDE_FORCE_PRINTED, "",
                      "How the piston's gas and inertia forces reach the block: 0 = eq. 7-8 as printed "
                      "(net side forces on the block), 1 = the reaction couple about the crank axis "
                      "(no net side force; the block takes minus the crank torque)",
                      kind=int, choices=(SIDE_FORCE_PRINTED, SIDE_FORCE_COUPLE),
                      choice_text="0 (eq. 7-8 as printed) or 1 (reaction couple about the crank axis)"),
    ]
    # Added after every earlier parameter, so that the earlier value references do not move.
    for j in range(1, 3):
        specs.append(ParameterSpec(
            f"lanchester_unbalance_{j}", 0.0, "kg.m",
            f"Unbalance of second-order balancer shaft {j} (mass times eccentricity; design variable; "
            f"0 = no shaft); shaft {j} turns at twice crank speed, "
            + ("with the crank" if j == 1 else "against the crank"),
            minimum=0.0, maximum=LANCHESTER_UNBALANCE_MAX, design=True, tunable=True, group=LANCHESTER_GROUP))
    for j in range(1, 3):
        specs.append(_finite(
            f"lanchester_phase_{j}", 180.0, "deg",
            f"Phase psi_{j} of balancer shaft {j}: its unbalance points along angle 2 theta + psi_{j} "
            "(design variable, periodic over 360 deg; 180 = against the secondary force)",
            design=True, tunable=True, period=360.0, group=LANCHESTER_GROUP))
    for j in range(1, 3):
        for axis_index, axis in enumerate("xyz"):
            specs.append(_finite(
                f"lanchester_{j}_{axis}", _LANCHESTER_POSITIONS[j][axis_index], "m",
                f"Position of balancer shaft {j}'s unbalance along {axis} from the block's centre of mass"))
    for i in range(1, 5):
        specs.append(_nonnegative(
            f"cylinder_pressure_scale_{i}", 1.0, "1",
            f"Multiplier on cylinder {i}'s gas pressure, on top of gas_pressure_scale "
            "(cylinder-to-cylinder variation; 0.9 = a weak cylinder)", tunable=True))
    return tuple(specs)


PARAMETERS: tuple[ParameterSpec, ...] = _build_table()
SPECS: dict[str, ParameterSpec] = {spec.name: spec for spec in PARAMETERS}
DESIGN_PARAMETERS: tuple[str, ...] = tuple(spec.name for spec in PARAMETERS if spec.design)
# The design-space groups, each in the optimiser's order (magnitudes, then angles).
DESIGN_GROUPS: dict[str, tuple[str, ...]] = {
    group: tuple(spec.name for spec in PARAMETERS if spec.design and spec.group == group)
    for group in (CRANK_GROUP, LANCHESTER_GROUP)}
DEFAULT_DESIGN_GROUPS: tuple[str, ...] = (CRANK_GROUP,)
DEFAULTS: dict[str, Any] = {spec.name: spec.default for spec in PARAMETERS}

OMEGA_START = 159.0  # rad/s, Table 1 (1500 rpm); the FMU's input ``omega`` starts here


def check_names(values: Mapping[str, Any]) -> None:
    """ParameterError for the first name (alphabetically) that is not a parameter of the model."""
    if not SPECS.keys() >= values.keys():
        name = sorted(values.keys() - SPECS.keys())[0]
        raise ParameterError(name, values[name], "a parameter name of the model (see docs/model.md)")


def complete(overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Defaults updated with ``overrides``; unknown names raise ParameterError."""
    overrides = overrides or {}
    check_names(overrides)
    return {**DEFAULTS, **overrides}


def check_each(values: Mapping[str, Any]) -> dict[str, Any]:
    """Per-parameter checks (kind, finiteness, range). Returns the converted values."""
    return {name: SPECS[name].check(value) for name, value in values.items()}
