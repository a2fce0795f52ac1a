"""The engine-mount model: validated parameters turned into the mount system, the excitation and
the RK4 solver, plus the cached pieces one design evaluation reuses.

:class:`EngineMountModel` holds everything that does not depend on the balancer design or on the
engine speed. It is immutable and cached by parameter values (:func:`model_for`), so a sequence of
design evaluations pays for matrix set-up, eigen-decomposition and the engine's own forcing once.
Nothing here knows about FMI.
"""
from __future__ import annotations

import math
import operator
import os
from collections import OrderedDict
from collections.abc import Mapping
from functools import cached_property
from typing import Any

import numpy as np

from . import parameters as P
from .forces import N_COLUMNS, EngineExcitation
from .mounts import Modes, MountSystem, loss_factor_damping
from .parameters import ParameterError
from .peak import cycle_table
from .pressure import BuiltinPressureCycle, load_pressure_trace
from .rk4 import make_solver

CYCLE_ANGLE = 4.0 * math.pi  # one four-stroke cycle of the crank [rad]
HIGHEST_ENGINE_ORDER = 4     # cos 4θ in eq. 5
MIN_STEPS_PER_PERIOD = 20    # of the highest harmonic the solver must resolve
MAX_STIFFNESS_CONDITION = 1.0e12
SEGMENT_CACHE_SIZE = 8
SEGMENT_CACHE_MAX_STEPS = 20_000  # longer segments are not kept (memory)
# A step longer than this is computed chunk by chunk, its peaks folded as it goes: memory is
# O(CHUNK_STEPS) whatever the horizon (about 1 kB per grid step of a chunk).
CHUNK_STEPS = SEGMENT_CACHE_MAX_STEPS
# A periodic orbit is stored (and design evaluations recombine it) up to this many grid steps
# per cycle; a longer cycle (low speed, tiny solver_step) only has its start state computed, in
# chunks, and the run steps from it like any other (docs/performance.md, "Memory").
ORBIT_MAX_STEPS = 50_000
# The largest cycle whose periodic start is computed at all: 2^22 steps (about 11 s of
# computation); below the speed this implies the steady-state start is refused.
PERIODIC_START_MAX_STEPS = 1 << 22
MODEL_CACHE_SIZE = 16

NON_DESIGN_PARAMETERS: tuple[str, ...] = tuple(s.name for s in P.PARAMETERS if not s.design)
_NON_DESIGN_SET = frozenset(NON_DESIGN_PARAMETERS)


def steady_grid_step(omega: float, solver_step: float) -> float:
    """The grid step on the periodic orbit at ``omega`` > 0: the largest step not above
    ``solver_step`` that divides one 720 deg cycle exactly."""
    period = CYCLE_ANGLE / omega
    return period / math.ceil(period / solver_step * (1.0 - 1e-12))


def _group(values: Mapping[str, Any], pattern: str, count: int) -> list:
    return [values[pattern.format(i)] for i in range(1, count + 1)]


def check_cross_rules(values: Mapping[str, Any]) -> None:
    """Rules between parameters (each raises ParameterError naming the parameter)."""
    if values["crank_radius"] >= values["rod_length"]:
        raise ParameterError("crank_radius", values["crank_radius"],
                             f"below rod_length = {values['rod_length']:g} m (the slider-crank must close)", "m")
    for i in range(1, 5):
        phase, firing = values[f"crank_phase_{i}"], values[f"firing_angle_{i}"]
        if not _congruent(firing, -phase, 360.0):
            tdc = math.fmod(math.fmod(-phase, 360.0) + 360.0, 360.0)
            raise ParameterError(
                f"firing_angle_{i}", firing,
                f"cylinder {i}'s top dead centre for crank_phase_{i} = {phase:g} deg, "
                f"i.e. {tdc:g} or {tdc + 360.0:g} deg", "deg")


def _congruent(a: float, b: float, period: float, tolerance: float = 1e-6) -> bool:
    difference = math.fmod(a - b, period)
    return min(abs(difference), period - abs(difference)) <= tolerance


def non_finite_error(values: Mapping[str, Any], what: str) -> ParameterError:
    """The error for a response that overflowed (inf or NaN), naming the parameter most likely to
    have caused it: the one furthest from its default in orders of magnitude (every parameter is
    finite and in range by then, so only an extreme value can overflow the arithmetic)."""
    def distance(name):
        value, default = values.get(name), P.DEFAULTS[name]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not isinstance(default, (int, float)):
            return -1.0
        value, default = abs(float(value)), abs(float(default))
        if value == default:
            return -1.0
        if value == 0.0 or default == 0.0:
            return abs(math.log10(max(value, default))) if max(value, default) > 0.0 else -1.0
        return abs(math.log10(value) - math.log10(default))

    name = max(NON_DESIGN_PARAMETERS, key=distance)
    spec = P.SPECS[name]
    return ParameterError(name, values.get(name), f"a value for which the model's response is finite ({what} "
                          "overflowed to inf or NaN; it was the parameter furthest from its default)", spec.unit)


def check_finite(array: np.ndarray, values: Mapping[str, Any], what: str) -> None:
    if not np.isfinite(array).all():
        raise non_finite_error(values, what)


def _well_conditioned(stiffness: np.ndarray) -> bool:
    """True when the stiffness matrix, scaled to a unit diagonal (units aside), is far from singular."""
    diagonal = np.diag(stiffness)
    if not (np.all(np.isfinite(stiffness)) and np.all(diagonal > 0.0)):
        return False
    scaled = stiffness / np.sqrt(np.outer(diagonal, diagonal))
    eigenvalues = np.linalg.eigvalsh(scaled)
    return bool(eigenvalues[0] > 0.0 and eigenvalues[-1] / eigenvalues[0] <= MAX_STIFFNESS_CONDITION)


def _piston_area(bore: float) -> float:
    """pi bore^2 / 4 [m^2], refused by name when it is not a finite number (bore beyond ~1e154 m)."""
    try:
        area = math.pi * bore**2 / 4.0
    except OverflowError:
        area = math.inf
    if not math.isfinite(area):
        raise ParameterError("bore", bore, "a finite number > 0 m whose piston area pi bore^2 / 4 is finite", "m")
    return area


def validate(values: Mapping[str, Any]) -> dict[str, Any]:
    """Every per-parameter and cross-parameter rule that does not involve the engine speed."""
    P.check_names(values)
    checked = P.check_each(values)
    check_cross_rules(checked)
    return checked


# Parameters that enter no cross rule (check_cross_rules): a change of these alone needs only
# their own checks. A mount-rate design changes nothing else.
_INDEPENDENT_PARAMETERS = frozenset(
    f"mount_{i}_{kind}{axis}" for i in range(1, 4) for kind in ("k", "c") for axis in "xyz")
# the last model's (given non-design values, their validated completion, getter of the given
# values that are not _INDEPENDENT_PARAMETERS, those values, their types)
_last_validated: list = []


def _validated(given: dict[str, Any]) -> dict[str, Any]:
    """validate(P.complete(given)), checking only the values that differ from the last model's
    when those are all mount rates or dampings (a mount-rate design: nine checks, not 96)."""
    if _last_validated:
        previous, checked, others, before, types = _last_validated[0]
        if previous.keys() == given.keys():
            rest = others(given)
            # everything else the same: one C-level comparison, and the same types (True == 1,
            # but a bool is not a valid number, so it is checked, not taken as equal)
            if rest == before and list(map(type, rest)) == types:
                checked = dict(checked)
                for name in _INDEPENDENT_PARAMETERS.intersection(given):
                    if not _same(given[name], previous[name]):
                        checked[name] = P.SPECS[name].check(given[name])
                _last_validated[0] = (given, checked, others, before, types)
                return checked
    checked = validate(P.complete(given))
    dependent = tuple(name for name in given if name not in _INDEPENDENT_PARAMETERS)
    others = operator.itemgetter(*dependent) if len(dependent) > 1 else (
        lambda values: tuple(values[name] for name in dependent))
    rest = others(given)
    _last_validated[:] = [(given, checked, others, rest, list(map(type, rest)))]
    return checked


def _same(a, b) -> bool:
    return a is b or (type(a) is type(b) and a == b)


class Trajectory:
    """Grid points of the nine forcing columns' response at one speed: the modal states, the
    mount deflections, and the bases of the other peak quantities (:meth:`basis`)."""

    keeps_bases = False  # whether the derived bases are kept once computed

    def __init__(self, model: EngineMountModel, omega: float, modal: np.ndarray,
                 mount_displacement: np.ndarray | None = None, groups: tuple[slice, ...] = (slice(None),)):
        self.model, self.omega = model, omega
        self.modal = modal                            # (modes, columns, n + 1)
        self.columns = modal.shape[1]                 # 9, or 1 (the engine column alone, Orbit)
        # the column groups the modal trajectory was computed in: every product over columns is
        # made group by group, so that a column's numbers do not depend on which others were
        # computed beside it (the engine column of a full orbit equals the engine-only orbit's)
        self.groups = groups
        modal.setflags(write=False)
        self._bases: dict[int, np.ndarray] = {}
        if mount_displacement is not None:
            mount_displacement.setflags(write=False)
            self._bases[0] = mount_displacement

    @property
    def mount_displacement(self) -> np.ndarray:
        """(columns, 3, 3, n + 1): column, mount, axis, point (computed when first asked, and kept:
        an objective of the dynamic force never needs it)."""
        found = self._bases.get(0)
        if found is None:
            found = _stack([self.model.mount_basis(self.modal[:, group]) for group in self.groups])
            found.setflags(write=False)
            self._bases[0] = found
        return found

    def basis(self, quantity: int) -> np.ndarray:
        """(9, 3, 3, n + 1) basis of quantity 0 (mount deflection u), 1 (u - u_static) or 2
        (k (u - u_static) + c u', the dynamic force on the chassis): the quantity for a design
        is the basis contracted with its nine coefficients (fmu_src.forces.design_coefficients).
        Only column 0 (the engine's own forcing) carries the static part, since the balancer and
        shaft forces have zero mean."""
        found = self._bases.get(quantity)
        if found is not None:
            return found
        if quantity == 0:
            return self.mount_displacement
        static = self.model.static_deflection(self.omega)[:, :, None]
        if quantity == 2:  # k u + c u' in one product of the modal states, less k u_static
            basis = _stack([self.model.mount_basis(self.modal[:, group], force=True) for group in self.groups])
            basis[0] -= self.model.mount_stiffness[:, :, None] * static
        else:
            basis = self.mount_displacement.copy()
            basis[0] -= static
        if self.keeps_bases:
            basis.setflags(write=False)
            self._bases[quantity] = basis
        return basis

    @property
    def steps(self) -> int:
        return self.modal.shape[-1] - 1


class Orbit(Trajectory):
    """The periodic solution over one cycle: point ``steps`` is point 0 again. Every design
    evaluation at this speed reuses it, so the bases of the peak quantities are kept.

    An orbit of the engine column alone (``columns == 1``, :meth:`EngineMountModel.orbit`) serves
    the designs without balancer or shaft forces; its numbers are those of column 0 of the full
    orbit, bit for bit."""

    keeps_bases = True

    def state(self, point: int) -> np.ndarray:
        """(modes, 9) modal basis state at a grid point: an engine-only orbit's with the other
        columns zero (their coefficients are zero for every design it serves)."""
        if self.columns == N_COLUMNS:
            return self.modal[..., point]
        state = np.zeros((self.modal.shape[0], N_COLUMNS), dtype=self.modal.dtype)
        state[:, :self.columns] = self.modal[..., point]
        return state

    def __init__(self, *args):
        super().__init__(*args)
        self._axis_major: dict[int, np.ndarray] = {}
        self._peak_tables: dict[int, Any] = {}

    def peak_table(self, quantity: int):
        """The kept :func:`fmu_src.peak.cycle_table` of a peak quantity: ``peak_table(q).peak(c)``
        is a design's peak over the whole cycle."""
        found = self._peak_tables.get(quantity)
        if found is None:
            found = self._peak_tables[quantity] = cycle_table(self.axis_major_basis(quantity), self.steps + 1)
        return found

    def axis_major_basis(self, quantity: int) -> np.ndarray:
        """(columns, 9 (n + 1)) basis of a peak quantity ordered (column, axis, mount, point), kept:
        a design's squared norms over the whole cycle are then three contiguous rows added."""
        found = self._axis_major.get(quantity)
        if found is None:
            if quantity == 2:  # the dynamic force straight in this order (basis(2) is a view of it)
                found = _stack([self.model.mount_basis(self.modal[:, group], force=True, axis_major=True)
                                for group in self.groups])
                static = self.model.mount_stiffness * self.model.static_deflection(self.omega)
                found[0] -= static.T[:, :, None]
                found = found.reshape(found.shape[0], -1)
            else:
                basis = self.basis(quantity)
                found = np.ascontiguousarray(basis.transpose(0, 2, 1, 3)).reshape(basis.shape[0], -1)
            found.setflags(write=False)
            self._axis_major[quantity] = found
        return found

    def basis(self, quantity: int) -> np.ndarray:
        if quantity == 2:  # one array for the whole cycle's peak and for any window of it
            return self.axis_major_basis(2).reshape(self.columns, 3, 3, -1).transpose(0, 2, 1, 3)
        return super().basis(quantity)


class Segment(Trajectory):
    """Response of the nine forcing columns over ``n`` grid steps from a modal start state."""

    @property
    def end_state(self) -> np.ndarray:
        """(modes, 5) modal state at the last grid point."""
        return self.modal[..., -1]


class EngineMountModel:
    """Mount system, excitation and solver for one set of non-design parameter values."""

    def __init__(self, values: Mapping[str, Any]):
        v = _validated({k: values[k] for k in values if k in _NON_DESIGN_SET})
        self.values = v
        stiffness = np.array(_MOUNT_RATES(v)).reshape(3, 3)
        extra_damping = np.array(_MOUNT_DAMPINGS(v)).reshape(3, 3)
        self.system = MountSystem.build(
            v["engine_mass"], (v["engine_Jxx"], v["engine_Jyy"], v["engine_Jzz"]), _MOUNT_POSITIONS(v),
            stiffness,
            extra_damping + loss_factor_damping(stiffness, v["mount_loss_factor"], v["mount_loss_frequency"]))
        condition = self.system.stiffness_condition()
        if not condition <= MAX_STIFFNESS_CONDITION and _well_conditioned(self.system.stiffness_matrix):
            # the mounts are fine (their stiffness matrix alone is well conditioned): the mass
            # weighting broke it, so the mass or the inertias are what is out of proportion
            raise ParameterError(
                "engine_mass", v["engine_mass"],
                "a mass and inertias in proportion to the mounts: the ratio of the highest to the lowest "
                f"squared natural frequency must be at most {MAX_STIFFNESS_CONDITION:.3g}, found {condition:.3g} "
                f"(engine_mass = {v['engine_mass']:.4g} kg, engine_Jxx/_Jyy/_Jzz = {v['engine_Jxx']:.4g}, "
                f"{v['engine_Jyy']:.4g}, {v['engine_Jzz']:.4g} kg m^2)", "kg")
        if not condition <= MAX_STIFFNESS_CONDITION:
            raise ParameterError(
                "mount_{1..3}_x/_y/_z", condition,
                "mount positions and stiffnesses giving a non-singular 6-DOF stiffness matrix "
                "(the three mounts must not lie on one line); condition number found", "")
        natural, shapes = self.system.undamped_modes()
        self.highest_natural_frequency = float(natural[-1])
        max_step = self.max_solver_step(0.0)
        if v["solver_step"] > max_step:
            raise ParameterError("solver_step", v["solver_step"],
                                 f"at most {max_step:.4g} s ({MIN_STEPS_PER_PERIOD} steps per period of the "
                                 f"highest natural frequency, {self.highest_natural_frequency:.4g} rad/s)", "s")
        self.excitation, self._forcing = _shared_excitation(v, lambda: EngineExcitation(
            rotating_mass=v["crank_mass"] + v["rod_rotating_fraction"] * v["rod_mass"],
            reciprocating_mass=v["piston_mass"] + (1.0 - v["rod_rotating_fraction"]) * v["rod_mass"],
            piston_mass=v["piston_mass"],
            crank_radius=v["crank_radius"],
            rod_ratio=v["crank_radius"] / v["rod_length"],
            cylinder_z=np.array(_group(v, "cylinder_{}_z", 4)),
            crank_phase=np.radians(_group(v, "crank_phase_{}", 4)),
            firing_angle_deg=np.array(_group(v, "firing_angle_{}", 4)),
            piston_area=_piston_area(v["bore"]),
            gas_pressure_scale=v["gas_pressure_scale"],
            pressure=self._pressure_source(v),
            balancer_radius=v["balancer_radius"],
            side_force_model=v["side_force_model"],
            cylinder_pressure_scale=np.array(_group(v, "cylinder_pressure_scale_{}", 4)),
            lanchester_position=np.array([[v[f"lanchester_{j}_{axis}"] for axis in "xyz"] for j in (1, 2)])))
        self.balancer_z = np.array(_BALANCER_STATIONS(v))
        mass = self.system.mass_diagonal
        frequency_scale = math.sqrt(max(natural[-1] * natural[0], 1e-30))
        # the loss-factor damping alone is proportional to the stiffness (C = alpha K): the undamped
        # modes decouple it, so the solver's modes are written down instead of computed from A
        proportional = None if extra_damping.any() else dict(
            natural=natural, shapes=shapes, mass_diagonal=mass, frequency_scale=frequency_scale,
            alpha=v["mount_loss_factor"] / (2.0 * math.pi * v["mount_loss_frequency"]))
        self.solver = make_solver(self.system.state_matrices,
                                  np.concatenate([np.sqrt(mass), np.sqrt(mass) / frequency_scale]), proportional)
        self.mount_output = self.system.mount_output_matrix()       # (9, 6)
        self.mount_stiffness = self.system.mount_stiffness             # (3 mounts, 3 axes)
        self.mount_damping = self.system.mount_damping
        self.mount_stiffness_flat = self.mount_stiffness.ravel()
        self.mount_damping_flat = self.mount_damping.ravel()
        mount_modal = self.mount_output @ self.solver.to_state[:6]  # (9, modes), complex for the modal solver
        self._mount_parts = (np.ascontiguousarray(mount_modal.real), np.ascontiguousarray(mount_modal.imag))
        rate_modal = self.mount_output @ self.solver.to_state[6:]
        self._rate_parts = (np.ascontiguousarray(rate_modal.real), np.ascontiguousarray(rate_modal.imag))
        force_modal = self.mount_stiffness_flat[:, None] * mount_modal + self.mount_damping_flat[:, None] * rate_modal
        self._force_parts = (np.ascontiguousarray(force_modal.real), np.ascontiguousarray(force_modal.imag))
        self._force_parts_axis_major = tuple(part[_AXIS_MAJOR] for part in self._force_parts)
        self._static_parts = None
        self._segments: OrderedDict = OrderedDict()
        self._periodic: OrderedDict = OrderedDict()

    @cached_property
    def modes(self) -> Modes:
        """The undamped rigid-body modes (frequencies, energy distribution, dominant coordinates)."""
        return Modes.of(self.system.mass_matrix, *self.system.undamped_modes())

    @cached_property
    def modal_outputs(self) -> tuple:
        """The modal outputs (frequencies, energy fractions, dominant coordinates, each coordinate's
        largest share), fixed for the run: computed when an output is first read."""
        modes = self.modes
        return (*modes.frequency.tolist(), *modes.energy_fraction.tolist(), *(int(d) for d in modes.dominant),
                *modes.energy.max(axis=1).tolist())

    @staticmethod
    def _pressure_source(v):
        if v["pressure_trace_file"]:
            return load_pressure_trace(v["pressure_trace_file"])
        return BuiltinPressureCycle(
            v["crank_radius"], v["rod_length"], v["compression_ratio"], v["polytropic_exponent"],
            v["intake_pressure"], v["crankcase_pressure"], v["combustion_start"], v["combustion_duration"],
            v["wiebe_efficiency"], v["wiebe_form"], v["combustion_pressure_ratio"], v["exhaust_valve_opening"])

    # -- speed-dependent rules ---------------------------------------------------------------
    def max_solver_step(self, omega: float) -> float:
        highest = max(HIGHEST_ENGINE_ORDER * abs(omega), self.highest_natural_frequency)
        return 2.0 * math.pi / (MIN_STEPS_PER_PERIOD * highest)

    def max_omega(self, step: float) -> float:
        return 2.0 * math.pi / (MIN_STEPS_PER_PERIOD * HIGHEST_ENGINE_ORDER * step)

    def check_omega(self, omega: float, step: float | None = None) -> float:
        """The speed input's rules: finite and >= 0 (0 is a stopped engine), and (given the grid
        step) slow enough for the solver to resolve the 4th engine order."""
        if isinstance(omega, bool) or not isinstance(omega, (int, float)) or not math.isfinite(omega) or omega < 0.0:
            raise ParameterError("omega", omega, "a finite engine speed >= 0 rad/s (0 = engine stopped)", "rad/s")
        if step is not None and omega > self.max_omega(step):
            raise ParameterError("omega", omega, f"at most {self.max_omega(step):.6g} rad/s for solver_step = "
                                 f"{step:g} s ({MIN_STEPS_PER_PERIOD} steps per period of the 4th engine order)",
                                 "rad/s")
        return float(omega)

    def grid_step(self, omega: float, steady_start: bool) -> float:
        """The internal step: solver_step, or in steady-state mode :func:`steady_grid_step`
        (a stopped engine has no cycle)."""
        step = self.values["solver_step"]
        if not steady_start or omega == 0.0:
            return step
        return steady_grid_step(omega, step)

    # -- cached responses --------------------------------------------------------------------
    def half_step_forcing(self, theta0: float, omega: float, h: float, n: int, keep: bool = False) -> np.ndarray:
        """Forcing columns (6, 9, 2n + 1) at the grid points and midpoints of n steps from theta0;
        with ``keep`` (a cycle's, which every mount design at this speed needs again) read-only
        and kept with the excitation, which models differing only in their mounts share."""
        key = (theta0, omega, h, n)
        found = self._forcing.get(key)
        if found is not None:
            self._forcing.move_to_end(key)
            return found
        theta = theta0 + (omega * h / 2.0) * np.arange(2 * n + 1)
        forcing = self.excitation.columns(theta, omega)
        if keep and n <= SEGMENT_CACHE_MAX_STEPS:
            forcing.setflags(write=False)
            self._forcing[key] = forcing
            if len(self._forcing) > SEGMENT_CACHE_SIZE:
                self._forcing.popitem(last=False)
        return forcing

    def mount_basis(self, z: np.ndarray, velocity: bool = False, force: bool = False,
                    axis_major: bool = False) -> np.ndarray:
        """Mount deflections (columns, 3, 3, n + 1) of the columns of a modal trajectory
        (modes, columns, n + 1), their rates with ``velocity``, or the mount forces k u + c u'
        with ``force``; with ``axis_major`` (forces only) ordered (column, axis, mount, point)."""
        parts = (self._force_parts_axis_major if axis_major else self._force_parts) if force else (
            self._rate_parts if velocity else self._mount_parts)
        columns = z.shape[1]
        flat = z.reshape(z.shape[0], -1)
        if np.iscomplexobj(z):  # Re(T V z) as two real products
            deflection = parts[0] @ flat.real - parts[1] @ flat.imag
        else:
            deflection = parts[0] @ flat
        return np.ascontiguousarray(deflection.reshape(9, columns, -1).transpose(1, 0, 2)).reshape(
            columns, 3, 3, -1)

    def segment(self, z0: np.ndarray, theta0: float, omega: float, h: float, n: int, cache: bool = True) -> Segment:
        """n grid steps from the modal basis state z0 (cached: a design evaluation reuses it; not
        with ``cache`` false, for the chunks of a long step, which no later run starts from)."""
        key = (theta0, omega, h, n, z0.tobytes())
        found = self._segments.get(key)
        if found is not None:
            self._segments.move_to_end(key)
            return found
        z = self.solver.propagate(z0, self.half_step_forcing(theta0, omega, h, n), h)
        result = Segment(self, omega, z, self.mount_basis(z))
        check_finite(result.mount_displacement[..., -1], self.values, "the mount deflections")
        if cache and n <= SEGMENT_CACHE_MAX_STEPS:
            self._segments[key] = result
            if len(self._segments) > SEGMENT_CACHE_SIZE:
                self._segments.popitem(last=False)
        return result

    def partial_step(self, z0: np.ndarray, theta0: float, omega: float, h: float) -> np.ndarray:
        theta = theta0 + omega * h * np.array([0.0, 0.5, 1.0])
        state = self.solver.single_step(z0, self.excitation.columns(theta, omega), h)
        check_finite(state, self.values, "the block's state")
        return state

    def cycle_steps(self, omega: float, h: float) -> int:
        return int(round(CYCLE_ANGLE / (omega * h)))

    def periodic_start(self, theta0: float, omega: float, h: float) -> np.ndarray:
        """(modes, 5) start state of the periodic orbit over one 720 deg cycle (cached), from the
        forced response from rest computed CHUNK_STEPS at a time: O(1) memory in the cycle's
        length. The orbit itself (:meth:`orbit`) is stored only up to ORBIT_MAX_STEPS."""
        key = ("start", theta0, omega, h)
        found = self._periodic.get(key)
        if found is None:
            n = self.cycle_steps(omega, h)
            z, done = self.zero_state(), 0
            while done < n:
                chunk = min(CHUNK_STEPS, n - done)
                z = self.solver.propagate(z, self.half_step_forcing(theta0 + omega * h * done, omega, h, chunk),
                                          h)[..., -1]
                done += chunk
            found = self.solver.periodic_start(z, h, n)
            check_finite(found, self.values, "the periodic start state")
            self._periodic[key] = found
            self._trim_periodic()
        return found

    def _trim_periodic(self) -> None:
        while len(self._periodic) > SEGMENT_CACHE_SIZE:
            self._periodic.popitem(last=False)

    def orbit(self, theta0: float, omega: float, h: float, engine_only: bool = False) -> Orbit:
        """The periodic orbit of the RK4 map over one 720 deg cycle at constant speed (cached).

        With ``engine_only`` (for a design whose balancer and shaft coefficients are all zero, as
        every design of the mount rates has by default) the orbit of the engine column alone, one
        ninth of the work, unless the full orbit is cached.
        The full orbit computes its engine column the same way, on its own, so the two give a
        design the same numbers bit for bit: what a design evaluates to does not depend on which
        designs this process saw before it."""
        key = (theta0, omega, h)
        found = self._periodic.get(key)
        if found is not None:
            return found
        engine_key = ("engine", theta0, omega, h)
        engine = self._periodic.get(engine_key)
        if engine is not None and engine_only:
            return engine
        n = self.cycle_steps(omega, h)
        forcing = self.half_step_forcing(theta0, omega, h, n, keep=True)
        if engine is None:
            modal = self._periodic_modal(forcing[:, :1], h)
            check_finite(modal, self.values, "the mount deflections")
            engine = Orbit(self, omega, modal)
        if engine_only:
            self._periodic[engine_key] = engine
            self._trim_periodic()
            return engine
        self._periodic.pop(engine_key, None)  # the full orbit serves its designs from now on
        rest = self._periodic_modal(forcing[:, 1:], h)
        check_finite(rest, self.values, "the mount deflections")
        found = Orbit(self, omega, np.concatenate([engine.modal, rest], axis=1), None, (slice(0, 1), slice(1, None)))
        self._periodic[key] = found
        self._trim_periodic()
        return found

    def _periodic_modal(self, forcing: np.ndarray, h: float) -> np.ndarray:
        """The periodic modal orbit (modes, columns, n + 1) of some forcing columns (6, columns, 2n + 1)."""
        return self.solver.periodic(forcing, h)

    def static_deflection(self, omega: float) -> np.ndarray:
        """(3, 3) mount deflections u_static = T(p_i) K^-1 F_mean at constant speed ``omega``:
        the equilibrium about which the block vibrates (the cycle mean of a periodic response)."""
        if self._static_parts is None:
            gas, inertia = self.excitation.mean_force_parts
            # K^-1 = Φ W^-2 Φ^T from the undamped modes (K Φ = M Φ W^2, Φ^T M Φ = I): no solve
            eigenvalues, shapes = self.system.squared_frequencies_and_shapes
            solve = shapes @ ((shapes.T @ np.stack([gas, inertia], axis=1)) / eigenvalues[:, None])
            self._static_parts = tuple((self.mount_output @ solve[:, k]).reshape(3, 3) for k in (0, 1))
            for part in self._static_parts:
                check_finite(part, self.values, "the static mount deflections")
        gas, inertia = self._static_parts
        return (gas if omega != 0.0 else 0.0) + omega * omega * inertia

    def zero_state(self) -> np.ndarray:
        dtype = complex if self.solver.to_state.dtype == complex else float
        return np.zeros((self.solver.modes, N_COLUMNS), dtype=dtype)


def _stack(parts: list[np.ndarray]) -> np.ndarray:
    return parts[0] if len(parts) == 1 else np.concatenate(parts, axis=0)


_MODELS: OrderedDict = OrderedDict()
_AXIS_MAJOR = [3 * mount + axis for axis in range(3) for mount in range(3)]  # rows (axis, mount)
_BALANCER_STATIONS = operator.itemgetter(*(f"balancer_{j}_z" for j in range(1, 5)))
_MOUNT_RATES = operator.itemgetter(*(f"mount_{i}_k{axis}" for i in range(1, 4) for axis in "xyz"))
_MOUNT_DAMPINGS = operator.itemgetter(*(f"mount_{i}_c{axis}" for i in range(1, 4) for axis in "xyz"))
_MOUNT_POSITIONS = operator.itemgetter(*(f"mount_{i}_{axis}" for i in range(1, 4) for axis in "xyz"))
_EXCITATIONS: OrderedDict = OrderedDict()
# What the block on its mounts is made of; the excitation (and its forcing) depends on none of it,
# so a design that varies the mounts shares one excitation (pressure cycle, cycle-mean force).
MOUNT_SYSTEM_PARAMETERS = frozenset(
    name for name in NON_DESIGN_PARAMETERS if name.startswith("mount_") or name.startswith("engine_"))
_EXCITATION_PARAMETERS = tuple(n for n in NON_DESIGN_PARAMETERS if n not in MOUNT_SYSTEM_PARAMETERS)
_EXCITATION_GETTER = operator.itemgetter(*_EXCITATION_PARAMETERS)


def _shared_excitation(values: Mapping[str, Any], make) -> tuple[EngineExcitation, OrderedDict]:
    """The excitation for these validated values and its cache of forcing arrays, shared by every
    model with the same excitation parameters (``make()`` builds it the first time)."""
    key = _EXCITATION_GETTER(values) + trace_stamp(values["pressure_trace_file"])
    try:
        found = _EXCITATIONS.get(key)
    except TypeError:  # unhashable: not shared
        return make(), OrderedDict()
    if found is None:
        found = _EXCITATIONS[key] = (make(), OrderedDict())
        if len(_EXCITATIONS) > MODEL_CACHE_SIZE:
            _EXCITATIONS.popitem(last=False)
    else:
        _EXCITATIONS.move_to_end(key)
    return found


_NON_DESIGN_GETTER = operator.itemgetter(*NON_DESIGN_PARAMETERS)


def model_key(values: Mapping[str, Any]) -> tuple:
    """The cache key of the model for these values: ``("defaults",)`` when no non-design parameter
    is given (a design evaluation's usual case: no look-up of the 73 defaults)."""
    if values.keys().isdisjoint(_NON_DESIGN_SET):
        return DEFAULTS_KEY
    try:
        key = _NON_DESIGN_GETTER(values)  # every parameter given: one C call
    except KeyError:
        key = tuple(values.get(name, P.DEFAULTS[name]) for name in NON_DESIGN_PARAMETERS)
    return key + trace_stamp(values.get("pressure_trace_file", ""))


def trace_stamp(trace) -> tuple:
    """(mtime, size) of a pressure-trace file, so that a file edited in place is not served from the cache."""
    key = ()
    if trace:
        try:
            status = os.stat(trace)
            key += (status.st_mtime_ns, status.st_size)
        except (OSError, TypeError, ValueError):
            pass
    return key


def cached_model(key: tuple) -> EngineMountModel | None:
    """The cached model of this key (:func:`model_key`, or a caller's own), or None."""
    model = _MODELS.get(key)
    if model is not None:
        _MODELS.move_to_end(key)
    return model


DEFAULTS_KEY = ("defaults",)


def model_for(values: Mapping[str, Any], key: tuple | None = None) -> EngineMountModel:
    """The (cached) model for these parameter values; design parameters are ignored. ``key``, if
    given, stands for the non-design values (the FMU's: the parameters set since its instance was
    created, with a version counter, see fmu_src/EngineMount.py), so they need not be read."""
    if key is None:
        key = model_key(values)
    try:
        model = _MODELS[key]
    except (KeyError, TypeError):
        model = EngineMountModel(values)
        try:
            _MODELS[key] = model
        except TypeError:  # unhashable value: validation passed, so just do not cache
            return model
        if len(_MODELS) > MODEL_CACHE_SIZE:
            _MODELS.popitem(last=False)
        return model
    _MODELS.move_to_end(key)
    return model
