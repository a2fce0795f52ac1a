"""One run of the engine-mount model: the state a co-simulation slave holds between steps.

Time stepping: the internal RK4 grid is anchored at the start (``t_k = t_anchor + k h``) and does
not depend on the communication steps. A communication point between two grid points gets its
outputs from one shortened RK4 step off the last grid point, which is not committed, so a run
gives the same values at the same times whatever the communication step (tiny, huge, or no
multiple of the solver step). The grid is re-anchored, committing that shortened step, only
where the forcing changes: when the speed input ``omega`` or a tunable parameter changes.

The state is carried as a basis of nine columns (engine forcing, four balancer-disc and four
shaft coefficients, see :mod:`fmu_src.forces`); the physical state is the basis times
``(1, a0, b0, a1, b1, c1, d1, c2, d2)``.
"""
from __future__ import annotations

import math
import sys
from collections.abc import Mapping
from typing import Any

import numpy as np

from . import parameters as P
from .forces import CRANK_COLUMNS, N_COLUMNS, _balancer_terms, lanchester_coefficients
from .model import (
    CHUNK_STEPS,
    MIN_STEPS_PER_PERIOD,
    ORBIT_MAX_STEPS,
    PERIODIC_START_MAX_STEPS,
    EngineMountModel,
    Orbit,
    Trajectory,
    model_for,
)
from .parameters import ParameterError
from .peak import window_peak

_ORDINAL = {1: "first", 2: "second", 3: "third", 4: "fourth", 5: "fifth", 6: "sixth"}
# name -> (unit, description) of every output, in the order the FMU registers them.
OUTPUTS: dict[str, tuple[str, str]] = {
    "peak_mount_displacement": (
        "m", "Largest Euclidean norm of any mount's deflection over the internal solver steps at or "
             "after settle_time (running maximum; the optimisation objective)"),
    **{f"mount_{i}_displacement_{a}": ("m", f"Deflection of mount {i} along {a}")
       for i in range(1, 4) for a in "xyz"},
    **{f"mount_{i}_force_{a}": ("N", f"Force of mount {i} on the chassis along {a} (k u + c u')")
       for i in range(1, 4) for a in "xyz"},
    **{f"block_{a}": ("m", f"Translation of the block's centre of mass along {a}") for a in "xyz"},
    **{f"block_r{a}": ("rad", f"Small rotation of the block about {a}") for a in "xyz"},
    "crank_angle": ("rad", "Crank angle theta (cylinder 1 at top dead centre at 0; not wrapped)"),
    "peak_dynamic_mount_displacement": (
        "m", "Largest Euclidean norm of any mount's deflection about its static deflection at the current speed "
             "(|u - u_static|, u_static = T K^-1 F_mean) over the internal solver steps at or after settle_time: "
             "the vibration amplitude"),
    "peak_dynamic_mount_force": (
        "N", "Largest Euclidean norm of the dynamic force any mount transmits to the chassis "
             "(|k u + c u' - k u_static|) over the internal solver steps at or after settle_time"),
    **{f"mount_{i}_dynamic_displacement_{a}": ("m", f"Deflection of mount {i} along {a} about its static "
                                                    "deflection at the current speed (u - u_static)")
       for i in range(1, 4) for a in "xyz"},
    **{f"mode_{n}_frequency": ("Hz", f"Natural frequency of the {_ORDINAL[n]} undamped rigid-body mode of the "
                                     "block on its mounts (from M and K at initialisation; ascending)")
       for n in range(1, 7)},
    **{f"mode_{n}_energy_fraction": ("1", f"Largest share of one generalised coordinate in the kinetic energy of "
                                          f"mode {n} (1 = fully decoupled)")
       for n in range(1, 7)},
    **{f"mode_{n}_dominant_dof": ("", f"Generalised coordinate of that share in mode {n}: 1..6 = x, y, z, "
                                      "rx, ry, rz")
       for n in range(1, 7)},
    **{f"coordinate_{c}_energy_fraction": ("1", f"Largest share of the coordinate {c} in the kinetic energy of any one "
                                                f"mode: how pure the {c} mode is (for rz, the roll mode's decoupling)")
       for c in ("x", "y", "z", "rx", "ry", "rz")},
}
# Outputs of FMI type Integer (every other output is a Real).
INTEGER_OUTPUTS: frozenset[str] = frozenset(f"mode_{n}_dominant_dof" for n in range(1, 7))
# The running peaks, in the order Simulation keeps them (each is an output of the same name).
PEAK_OUTPUTS: tuple[str, ...] = ("peak_mount_displacement", "peak_dynamic_mount_displacement",
                                 "peak_dynamic_mount_force")
PENDING_POINTS_LIMIT = 100_000  # grid points kept for peaks not read yet; beyond, every peak is folded
OUTPUT_NAMES: tuple[str, ...] = tuple(OUTPUTS)
REAL_OUTPUT_NAMES: tuple[str, ...] = tuple(n for n in OUTPUT_NAMES if n not in INTEGER_OUTPUTS)
MODAL_OUTPUTS: tuple[str, ...] = tuple(n for n in OUTPUT_NAMES if n.startswith(("mode_", "coordinate_")))  # fixed
OMEGA_INPUT = ("rad/s", "Crankshaft speed, held constant over each communication step")
GRID_TOLERANCE = 1e-9  # in steps: a time this close to a grid point is on it
_WHOLE = slice(None)  # every point of a stored orbit (compared by identity: an index may be an array)


class DesignTable:
    """The design variables' defaults and checks, derived from a parameter table (name -> spec).

    :meth:`check` has a fast path for the common, valid case (plain numbers inside each
    variable's closed range, every one finite); anything else goes through the specs' own
    checks, which give the error message."""

    def __init__(self, specs: Mapping[str, P.ParameterSpec], names: tuple[str, ...] = P.DESIGN_PARAMETERS):
        self.names = names
        self.specs = tuple(specs[name] for name in names)
        self.defaults = tuple(spec.default for spec in self.specs)
        self.bounds = tuple(self._closed_range(spec) for spec in self.specs)
        self._named_defaults = tuple(zip(names, self.defaults))

    @staticmethod
    def _closed_range(spec: P.ParameterSpec) -> tuple[float, float]:
        """The closed range of finite values: an open side is the largest finite double, so that
        one chained comparison also refuses infinities and NaN."""
        low = -sys.float_info.max if spec.minimum is None else spec.minimum
        high = sys.float_info.max if spec.maximum is None else spec.maximum
        if spec.exclusive_minimum:
            low = math.nextafter(low, math.inf)
        if spec.exclusive_maximum:
            high = math.nextafter(high, -math.inf)
        return low, high

    def check(self, values: Mapping[str, Any]) -> tuple[float, ...]:
        """Checked design values in the order of ``names`` (missing ones take their defaults)."""
        get = values.get
        return self.check_sequence([get(name, default) for name, default in self._named_defaults])

    def check_sequence(self, design) -> tuple[float, ...]:
        """Checked design values given in the order of ``names``."""
        try:
            for x, (low, high) in zip(design, self.bounds):
                if not low <= x <= high:  # NaN fails the comparisons
                    break
            else:
                return tuple(map(float, design))
        except TypeError:
            pass
        return tuple(spec.check(x) for spec, x in zip(self.specs, design))


DESIGN_TABLE = DesignTable(P.SPECS)


def _slice(names: tuple[str, ...]) -> slice:
    """Where consecutive design variables sit in DESIGN_PARAMETERS."""
    first = P.DESIGN_PARAMETERS.index(names[0])
    assert P.DESIGN_PARAMETERS[first:first + len(names)] == names
    return slice(first, first + len(names))


_CRANK, _SHAFTS = P.DESIGN_GROUPS[P.CRANK_GROUP], P.DESIGN_GROUPS[P.LANCHESTER_GROUP]
_MASSES, _ANGLES = _slice(_CRANK[:4]), _slice(_CRANK[4:])
_UNBALANCES, _PHASES = _slice(_SHAFTS[:2]), _slice(_SHAFTS[2:])


def _configure(values: Mapping[str, Any]) -> tuple[EngineMountModel, tuple[float, ...], np.ndarray, np.ndarray]:
    """Model, design values (DESIGN_PARAMETERS order), their nine forcing coefficients and those
    a peak contracts with (_coefficients)."""
    model = model_for(values)
    design = DESIGN_TABLE.check(values)
    return (model, design, *_coefficients(design, model.balancer_z.tolist()))


def _coefficients(design: tuple[float, ...], stations: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """The nine forcing coefficients of checked design values (design_coefficients, from the
    balancer stations as floats) and those a peak contracts with: without shafts (the paper's
    designs) their four columns are left out, so those designs cost what they did before the
    shafts existed."""
    unbalances = design[_UNBALANCES]
    if not any(unbalances):  # no shafts (the default): their coefficients are zero
        return _with_crank_view(np.array(_balancer_terms(design[_MASSES], design[_ANGLES], stations) + _NO_SHAFTS))
    shafts = lanchester_coefficients(unbalances, design[_PHASES])
    coefficients = np.array(_balancer_terms(design[_MASSES], design[_ANGLES], stations) + list(shafts))
    return (coefficients, coefficients) if any(shafts) else _with_crank_view(coefficients)


def _engine_only(design: tuple[float, ...]) -> bool:
    """No balancer disc and no shaft: every forcing coefficient but the engine's is zero."""
    return not (any(design[_MASSES]) or any(design[_UNBALANCES]))


def _with_crank_view(coefficients: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return coefficients, coefficients[:CRANK_COLUMNS]


_NO_SHAFTS = [0.0] * (N_COLUMNS - CRANK_COLUMNS)


class _Start:
    """How a run at one speed starts, whatever the design: the checked speed, the grid step and
    the start state, on the stored periodic orbit if there is one. The last one on an orbit is
    kept (``_LAST_START``): the optimiser evaluates design after design at one speed, and each
    needs nothing of this again."""

    __slots__ = ("model", "omega", "steady", "step", "orbit", "state", "settle_time", "theta", "stations", "plans",
                 "engine_only")

    def __init__(self, model: EngineMountModel, omega: float, engine_only: bool = False):
        """``engine_only``: for designs without balancer or shaft forces, whose orbit may be the
        engine column's alone (EngineMountModel.orbit)."""
        v = model.values
        self.model = model
        self.engine_only = engine_only
        self.steady = bool(v["start_in_steady_state"])
        self.omega = omega = model.check_omega(omega)
        if v["solver_step"] > model.max_solver_step(omega):
            raise ParameterError(
                "solver_step", v["solver_step"],
                f"at most {model.max_solver_step(omega):.4g} s at omega = {omega:g} rad/s "
                f"({MIN_STEPS_PER_PERIOD} steps per period of the 4th engine order and of the highest "
                "natural frequency)", "s")
        # A stopped engine has no cycle: its steady state is the block at rest.
        on_orbit = self.steady and omega > 0.0
        self.step = model.grid_step(omega, on_orbit)
        self.settle_time = float(v["settle_time"])
        self.theta = float(v["crank_angle_start"])
        self.stations = model.balancer_z.tolist()
        # On the periodic orbit the trajectory is known: steps are slices of it until the forcing
        # changes (a new speed or tunable parameter), after which the RK4 recurrence takes over.
        self.orbit, self.state = self._steady_start() if on_orbit else (None, model.zero_state())
        self.plans: dict = {}  # (start time, end time) -> the first step's plan (Simulation._step_plan)

    def _steady_start(self) -> tuple[Orbit | None, np.ndarray]:
        """The stored orbit and its first state; for a cycle longer than ORBIT_MAX_STEPS steps, no
        orbit and its start state only (the run then steps from it, in bounded memory)."""
        model, omega = self.model, self.omega
        steps = model.cycle_steps(omega, self.step)
        if steps <= ORBIT_MAX_STEPS:
            orbit = model.orbit(self.theta, omega, self.step, engine_only=self.engine_only)
            return orbit, orbit.state(0)
        if steps > PERIODIC_START_MAX_STEPS:
            h = model.values["solver_step"]
            limit = PERIODIC_START_MAX_STEPS
            if h < P.DEFAULTS["solver_step"]:  # the step made the cycle long: say how small it may be
                name, value, unit = "solver_step", h, "s"
                bound = f"solver_step >= {4.0 * math.pi / (limit * omega):.4g} s at omega = {omega:g} rad/s"
            else:
                name, value, unit = "omega", omega, "rad/s"
                bound = f"omega >= {4.0 * math.pi / (limit * h):.4g} rad/s at solver_step = {h:g} s"
            raise ParameterError(name, value, (
                f"with start_in_steady_state = true, a 720 deg cycle of at most {limit:,} solver steps: {bound} "
                f"(this cycle has {steps:,}); for lower speeds or smaller steps set start_in_steady_state = false"),
                unit)
        return None, model.periodic_start(self.theta, omega, self.step)


_LAST_START: _Start | None = None
_PLANS_KEPT = 16  # first-step plans a start keeps (one per horizon the master uses)


def _start(model: EngineMountModel, omega: float, engine_only: bool = False) -> _Start:
    """The start at this speed: the kept one if it is this model's at this speed for the same kind
    of design (a float: a bool or another type goes through the checks), else a new one, kept if
    it is on an orbit (the start state off an orbit is the run's own, to step from)."""
    global _LAST_START
    start = _LAST_START
    if (start is not None and start.model is model and start.omega == omega and type(omega) is float
            and start.engine_only is engine_only):
        return start
    start = _Start(model, omega, engine_only)
    if start.orbit is not None:
        _LAST_START = start
    return start


class _Window:
    """Grid points that entered the peaks but have not been folded into every one of them yet:
    which points (``index`` into ``source``, a Trajectory or a single state) under which design
    (``coefficients``); ``cycle``: every point of a stored orbit (the optimiser's case)."""

    __slots__ = ("source", "index", "coefficients", "points", "cycle")

    def __init__(self, source, index, coefficients, points, cycle=False):
        self.source, self.index, self.coefficients, self.points, self.cycle = (
            source, index, coefficients, points, cycle)


class _StatePoint(Trajectory):
    """One state off the stored trajectories (a committed shortened step), as a window source."""

    def __init__(self, model: EngineMountModel, omega: float, state: np.ndarray):
        super().__init__(model, omega, state[..., None], model.mount_basis(state[..., None]))


def _window_peak(window: _Window, quantity: int) -> float:
    """Largest mount norm of a peak quantity (Trajectory.basis) over the window's points, with the
    design's leading coefficients (see _coefficients), by fmu_src.peak's one formula: over a whole
    stored cycle (the optimiser's case) through the orbit's kept table, which computes only the
    blocks of points that can hold the maximum; any other window point by point."""
    if window.cycle:
        return window.source.peak_table(quantity).peak(window.coefficients)
    return window_peak(window.source.basis(quantity)[:window.coefficients.size, ..., window.index],
                       window.coefficients)


class Simulation:
    """A running simulation: create it (initialisation), then :meth:`advance` it step by step."""

    def __init__(self, values: Mapping[str, Any], omega: float = P.OMEGA_START, start_time: float = 0.0,
                 model: EngineMountModel | None = None, full_basis: bool = False):
        """``model``, if given, is the (validated) model of the non-design values: ``values`` then
        needs to hold only the design parameters. ``full_basis``: keep all nine columns on the
        periodic orbit even for a design without balancer or shaft forces (response_basis)."""
        P.check_names(values)
        if not math.isfinite(start_time):
            raise ParameterError("start_time", start_time, "a finite time", "s")
        model = model_for(values) if model is None else model
        self._set_up(model, DESIGN_TABLE.check(values), omega, start_time, full_basis)

    @classmethod
    def of_design(cls, model: EngineMountModel, design, omega: float = P.OMEGA_START,
                  start_time: float = 0.0) -> Simulation:
        """A run of ``model`` (validated, the non-design values) with the design values ``design``
        in DESIGN_PARAMETERS order (checked here): what the FMU holds, without a mapping."""
        if not math.isfinite(start_time):
            raise ParameterError("start_time", start_time, "a finite time", "s")
        simulation = cls.__new__(cls)
        simulation._set_up(model, DESIGN_TABLE.check_sequence(design), omega, start_time)
        return simulation

    def _set_up(self, model: EngineMountModel, design: tuple[float, ...], omega: float, start_time: float,
                full_basis: bool = False) -> None:
        start = _start(model, omega, not full_basis and _engine_only(design))
        self.model, self.design = model, design
        self.coefficients, self._peak_coefficients = _coefficients(design, start.stations)
        if start.orbit is not None and start.orbit.columns == 1:
            # the engine column alone: the design's first coefficient (1), every other one is zero
            self._peak_coefficients = self._peak_coefficients[:1]
        self.steady_start = start.steady
        self.omega = start.omega
        self.step = start.step
        self.start_time = self.anchor_time = self.time = float(start_time)
        self.settle_time = start.settle_time
        self.anchor_theta = self._output_theta = start.theta
        self.grid_index = 0
        self._orbit = start.orbit
        self._start = start if start.orbit is not None else None  # until the run leaves the orbit
        self.state = self._output_state = start.state
        self._peaks = [0.0] * len(PEAK_OUTPUTS)
        # Points are folded into a peak when it is read, so a peak nobody reads costs nothing.
        self._windows: list[_Window] = []
        self._folded = [0] * len(PEAK_OUTPUTS)  # windows already folded into each peak
        self._pending_points = 0
        self._window_limit = PENDING_POINTS_LIMIT
        self._counted = False  # has the current grid point entered the peaks yet?

    # -- stepping ------------------------------------------------------------------------------
    @property
    def grid_theta(self) -> float:
        return self.anchor_theta + self.omega * self.step * self.grid_index

    def _grid_target(self, end_time: float) -> tuple[int, float]:
        """Grid index at or before ``end_time`` (a time within GRID_TOLERANCE steps of a grid point
        is on it) and the remaining time to ``end_time``."""
        steps_from_anchor = (end_time - self.anchor_time) / self.step
        nearest = round(steps_from_anchor)
        if abs(steps_from_anchor - nearest) <= GRID_TOLERANCE * max(1.0, abs(steps_from_anchor)):
            return int(nearest), 0.0
        target = int(math.floor(steps_from_anchor))
        return target, end_time - (self.anchor_time + target * self.step)

    def advance(self, end_time: float, omega: float | None = None) -> None:
        """Advance to ``end_time`` with the speed ``omega`` held over the step."""
        if not (isinstance(end_time, (int, float)) and math.isfinite(end_time)) or end_time <= self.time:
            raise ParameterError("communication step", end_time - self.time if math.isfinite(end_time) else end_time,
                                 f"a finite step > 0 s (the simulation is at t = {self.time:.17g} s)", "s")
        if omega is not None and omega != self.omega:
            new_omega = self.model.check_omega(omega, step=self.step)
            self._reanchor()
            self.omega = new_omega
        start = self._start
        if start is not None and not self._counted:
            # the first step of a run on its start's orbit: the same grid arithmetic for every design
            plans, key = start.plans, (self.start_time, end_time)
            plan = plans.get(key)
            if plan is None:
                if len(plans) >= _PLANS_KEPT:
                    plans.clear()
                plan = plans[key] = self._step_plan(end_time)
        else:
            plan = self._step_plan(end_time)
        target, remainder, first, points = plan
        if target > self.grid_index:
            if points is not None:
                index, self.state, count = points
                self._add_window(self._orbit, index, count, index is _WHOLE)
                self.grid_index = target
            else:
                self._step_segments(target, first)
            self._counted = True
        self.time = float(end_time)
        theta = self.grid_theta
        if remainder > 0.0:
            self._output_state = self.model.partial_step(self.state, theta, self.omega, remainder)
            self._output_theta = theta + self.omega * remainder
        else:
            self._output_state = self.state
            self._output_theta = theta

    def _step_plan(self, end_time: float) -> tuple:
        """``(target, remainder, first, points)`` of a step to ``end_time`` from here: the grid
        point at or before it and the time left (_grid_target), the first of the grid points from
        the current one that enters the peaks (none before settle_time, not the current one if it
        has already), and on the orbit ``(index, state at target, count)`` of the points it covers
        (None off the orbit)."""
        target, remainder = self._grid_target(end_time)
        settle_steps = (self.start_time + self.settle_time - self.anchor_time) / self.step - self.grid_index
        first = max(1 if self._counted else 0,
                    min(target - self.grid_index + 1, max(0, math.ceil(settle_steps - GRID_TOLERANCE))))
        points = None
        if self._orbit is not None and target > self.grid_index:
            index, state = self._orbit_points(self.grid_index + first, target)
            points = (index, state, target - self.grid_index + 1 - first)
        return target, remainder, first, points

    def _step_segments(self, target: int, first: int) -> None:
        """RK4 steps to grid point ``target``, at most CHUNK_STEPS at a time (memory O(1) in the
        step's length: the pending-points limit folds the peaks of the chunks as they come);
        ``first``: the first point from the current one that enters the peaks."""
        offset = 0  # points from the grid point the step started at
        whole = target - self.grid_index <= CHUNK_STEPS  # one chunk: the step a design evaluation repeats
        while self.grid_index < target:
            n = min(CHUNK_STEPS, target - self.grid_index)
            segment = self.model.segment(self.state, self.grid_theta, self.omega, self.step, n, cache=whole)
            start = max(first - offset, 0 if offset == 0 else 1)  # point 0 of a later chunk is counted
            self._add_window(segment, slice(start, None), n + 1 - start)
            if not whole:  # fold each chunk at once: a long step holds one chunk, not the pending limit's worth
                self.peaks()
            self.state = segment.end_state
            self.grid_index += n
            offset += n

    def _orbit_points(self, first: int, last: int) -> tuple[slice | np.ndarray, np.ndarray]:
        """Index of grid points first..last into the periodic orbit, and the state at last."""
        orbit = self._orbit
        n = orbit.steps
        end_state = orbit.state(last % n)
        offset = first % n
        if first > last:
            index = slice(0, 0)
        elif last - first + 1 >= n:  # a whole cycle or more: every point of the orbit (the whole,
            index = _WHOLE           # contiguous array: point n repeats point 0)
        elif offset + (last - first) <= n:  # no wrap (point n of the orbit is point 0 again)
            index = slice(offset, offset + last - first + 1)
        else:
            index = np.arange(first, last + 1) % n
        return index, end_state

    def _reanchor(self) -> None:
        """Commit the shortened step to the current time and restart the grid there."""
        self._orbit = self._start = None
        self._count_current()
        if self._output_state is not self.state:
            self.state = self._output_state
            self._include_in_peak(self.state, self.time)
        self.anchor_theta = self._output_theta
        self.anchor_time = self.time
        self.grid_index = 0
        self._output_state = self.state

    def retune(self, values: Mapping[str, Any]) -> None:
        """Change tunable parameters (design variables, gas_pressure_scale) at the current time.

        The state is kept; the new forcing applies from now on.
        """
        merged = self.parameter_values()
        for name, value in values.items():
            spec = P.SPECS.get(name)
            if spec is None or not spec.tunable:
                raise ParameterError(name, value, "a tunable parameter (balancer_mass_*, balancer_lead_angle_*, "
                                     "lanchester_unbalance_*, lanchester_phase_*, gas_pressure_scale, "
                                     "cylinder_pressure_scale_*) while the simulation runs")
            merged[name] = value
        configuration = _configure(merged)
        self._reanchor()
        # Collapse the basis onto column 0, so the new coefficients do not rewrite the state.
        collapsed = np.zeros_like(self.state)
        collapsed[:, 0] = self.state @ self.coefficients
        self.state = collapsed
        self._output_state = collapsed
        self.model, self.design, self.coefficients, self._peak_coefficients = configuration

    @property
    def masses(self) -> tuple[float, ...]:
        return self.design[_MASSES]

    @property
    def lead_angles(self) -> tuple[float, ...]:
        return self.design[_ANGLES]

    def parameter_values(self) -> dict[str, Any]:
        """Every parameter of this run, design variables included."""
        return {**self.model.values, **dict(zip(P.DESIGN_PARAMETERS, self.design))}

    # -- peaks ---------------------------------------------------------------------------------
    @property
    def peak(self) -> float:
        """Running peak mount displacement |u| over the grid points reached so far [m]."""
        return self.peak_value(0)

    @property
    def peak_dynamic(self) -> float:
        """Running peak dynamic mount displacement |u - u_static| [m]."""
        return self.peak_value(1)

    @property
    def peak_dynamic_force(self) -> float:
        """Running peak dynamic force transmitted by a mount |k (u - u_static) + c u'| [N]."""
        return self.peak_value(2)

    def peak_value(self, quantity: int) -> float:
        """The running peak PEAK_OUTPUTS[quantity], folding in the points it has not seen yet."""
        if not self._counted:
            self._count_current()
        windows, folded = self._windows, self._folded
        done = folded[quantity]
        if done < len(windows):
            peak = self._peaks[quantity]
            for window in windows[done:] if done else windows:
                value = _window_peak(window, quantity)
                if value > peak:  # max(peak, value): a NaN never replaces the peak
                    peak = value
            self._peaks[quantity] = peak
            folded[quantity] = len(windows)
            if min(folded) == len(windows):  # every peak has seen every window
                self._drop_windows()
        return self._peaks[quantity]

    def peaks(self) -> list[float]:
        """Every running peak, in the order of PEAK_OUTPUTS."""
        return [self.peak_value(q) for q in range(len(PEAK_OUTPUTS))]

    def _drop_windows(self) -> None:
        self._windows = []
        self._folded = [0] * len(PEAK_OUTPUTS)
        self._pending_points = 0

    def _add_window(self, source, index, points: int, cycle: bool = False) -> None:
        if points <= 0:
            return
        self._windows.append(_Window(source, index, self._peak_coefficients, points, cycle))
        self._pending_points += points
        if self._pending_points > self._window_limit:  # a long run nobody reads: bound the memory
            self._fold_all()

    def _fold_all(self) -> None:
        """Every pending window into every peak (a loop, not through peak_value: this runs while a
        step is being added and must not count the current point again)."""
        windows = self._windows
        for quantity in range(len(PEAK_OUTPUTS)):
            peak = self._peaks[quantity]
            for window in windows[self._folded[quantity]:]:
                peak = max(peak, _window_peak(window, quantity))
            self._peaks[quantity] = peak
        self._drop_windows()

    def _count_current(self) -> None:
        if not self._counted:
            self._include_in_peak(self.state, self.anchor_time + self.grid_index * self.step)
            self._counted = True

    def _include_in_peak(self, state: np.ndarray, time: float) -> None:
        """One point into the peaks, with the same arithmetic as the points of a step, so that
        the peaks do not depend on whether the master read the outputs in between."""
        if time - self.start_time >= self.settle_time - GRID_TOLERANCE * self.step:
            if self._orbit is not None:
                index = self.grid_index % self._orbit.steps
                self._add_window(self._orbit, slice(index, index + 1), 1)
            else:
                self._add_window(_StatePoint(self.model, self.omega, state), slice(None), 1)

    # -- outputs -------------------------------------------------------------------------------
    def physical_state(self, state: np.ndarray | None = None) -> np.ndarray:
        """(12,) = (q, q') of the block."""
        state = self._output_state if state is None else state
        return (self.model.solver.to_state @ (state @ self.coefficients)).real

    def mount_displacement(self, state: np.ndarray | None = None) -> np.ndarray:
        return (self.model.mount_output @ self.physical_state(state)[:6]).reshape(3, 3)

    def static_deflection(self) -> np.ndarray:
        """(3, 3) static mount deflections at the current speed [m]."""
        return self.model.static_deflection(self.omega)

    def output_values(self) -> list[float]:
        """The outputs at the current time, in the order of OUTPUT_NAMES."""
        peaks = self.peaks()
        y = self.physical_state()
        deflection = self.model.mount_output @ y[:6]
        force = self.model.mount_stiffness_flat * deflection + self.model.mount_damping_flat * (
            self.model.mount_output @ y[6:]
        )
        dynamic = deflection - self.static_deflection().ravel()
        return [peaks[0], *deflection.tolist(), *force.tolist(), *y[:6].tolist(), self._output_theta,
                peaks[1], peaks[2], *dynamic.tolist(), *self.model.modal_outputs]

    def outputs(self) -> dict[str, float]:
        return dict(zip(OUTPUT_NAMES, self.output_values()))

    # -- saved states ---------------------------------------------------------------------------
    def snapshot(self) -> dict[str, Any]:
        """Everything needed to continue this run exactly (JSON-serialisable)."""
        return {
            "values": self.parameter_values(),
            "omega": self.omega, "step": self.step, "start_time": self.start_time,
            "anchor_time": self.anchor_time, "anchor_theta": self.anchor_theta,
            "grid_index": self.grid_index, "time": self.time, "peaks": self.peaks(), "counted": self._counted,
            "on_orbit": self._orbit is not None,
            "state": _encode(self.state), "output_state": _encode(self._output_state),
            "output_theta": self._output_theta,
        }

    @classmethod
    def restore(cls, snapshot: Mapping[str, Any]) -> Simulation:
        simulation = cls.__new__(cls)
        (simulation.model, simulation.design, simulation.coefficients,
         simulation._peak_coefficients) = _configure(snapshot["values"])
        v = simulation.model.values
        simulation.steady_start = bool(v["start_in_steady_state"])
        simulation.settle_time = float(v["settle_time"])
        for name in ("omega", "step", "start_time", "anchor_time", "anchor_theta", "time"):
            setattr(simulation, name, float(snapshot[name]))
        simulation._peaks = [float(p) for p in snapshot["peaks"]]
        simulation._drop_windows()
        simulation._window_limit = PENDING_POINTS_LIMIT
        simulation._output_theta = float(snapshot["output_theta"])
        simulation.grid_index = int(snapshot["grid_index"])
        simulation._counted = bool(snapshot["counted"])
        simulation._orbit = (simulation.model.orbit(simulation.anchor_theta, simulation.omega, simulation.step,
                                                    engine_only=_engine_only(simulation.design))
                             if snapshot["on_orbit"] else None)
        if simulation._orbit is not None and simulation._orbit.columns == 1:
            simulation._peak_coefficients = simulation._peak_coefficients[:1]
        simulation._start = None
        simulation.state = _decode(snapshot["state"])
        output_state = _decode(snapshot["output_state"])
        simulation._output_state = simulation.state if np.array_equal(output_state, simulation.state) else output_state
        return simulation


def _encode(array: np.ndarray) -> dict[str, Any]:
    array = np.asarray(array)
    return {"shape": list(array.shape), "real": array.real.ravel().tolist(),
            "imag": array.imag.ravel().tolist() if np.iscomplexobj(array) else None}


def _decode(data: Mapping[str, Any]) -> np.ndarray:
    real = np.array(data["real"], dtype=float)
    if data["imag"] is not None:
        real = real + 1j * np.array(data["imag"], dtype=float)
    return real.reshape(data["shape"])


def simulate(values: Mapping[str, Any], output_times, omega: float = P.OMEGA_START,
             start_time: float = 0.0) -> dict[str, np.ndarray]:
    """Outputs at each of ``output_times`` (increasing, after ``start_time``), constant speed."""
    simulation = Simulation(values, omega=omega, start_time=start_time)
    rows = [simulation.outputs()]
    times = [start_time]
    for t in output_times:
        if t == start_time:
            continue
        simulation.advance(float(t))
        rows.append(simulation.outputs())
        times.append(float(t))
    result = {name: np.array([row[name] for row in rows]) for name in OUTPUT_NAMES}
    result["time"] = np.array(times)
    return result


def cycle_duration(omega: float = P.OMEGA_START) -> float:
    """Duration of one 720 deg engine cycle at ``omega`` [s]."""
    return 4.0 * math.pi / omega


def peak_mount_displacement(values: Mapping[str, Any], omega: float = P.OMEGA_START,
                            horizon: float | None = None, start_time: float = 0.0) -> float:
    """The paper's literal objective: peak mount displacement over ``horizon`` (default one cycle) [m]."""
    return peak_outputs(values, omega, horizon, start_time)["peak_mount_displacement"]


def peak_outputs(values: Mapping[str, Any], omega: float = P.OMEGA_START, horizon: float | None = None,
                 start_time: float = 0.0) -> dict[str, float]:
    """Every peak output (PEAK_OUTPUTS) after one step over ``horizon`` (default one cycle)."""
    simulation = Simulation(values, omega=omega, start_time=start_time)
    simulation.advance(start_time + (cycle_duration(omega) if horizon is None else horizon))
    return dict(zip(PEAK_OUTPUTS, simulation.peaks()))


def response_basis(values: Mapping[str, Any], objective: str, omega: float = P.OMEGA_START,
                   horizon: float | None = None) -> np.ndarray:
    """The nine-column basis (9, 3, 3, m) of a peak output at the m grid points its running peak
    covers in one step over ``horizon`` from t = 0 (default one cycle).

    The quantity at grid point p and mount i is ``basis[:, i, :, p].T @ (1, a0, b0, a1, b1, c1, d1,
    c2, d2)`` (:func:`fmu_src.forces.design_coefficients`) for any design, and the peak output is the
    largest norm over p and i: the linear structure :mod:`optimize.reduced` certifies optima with.
    """
    quantity = PEAK_OUTPUTS.index(objective)
    simulation = Simulation(values, omega=omega, start_time=0.0, full_basis=True)
    simulation._window_limit = math.inf  # keep every window: they are the result
    simulation.advance(cycle_duration(omega) if horizon is None else horizon)
    simulation._count_current()
    parts = [window.source.basis(quantity)[..., window.index] for window in simulation._windows]
    if not parts:
        raise ParameterError("settle_time", simulation.settle_time,
                             f"below the horizon {simulation.time:g} s: no solver grid point lies in the peak window",
                             "s")
    return np.concatenate(parts, axis=-1)
