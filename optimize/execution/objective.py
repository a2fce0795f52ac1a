"""A design's objective: one peak output of the FMU, worst case over a set of speeds.

A design is evaluated at each operating point (start speed, horizon): one steady-state run of
the FMU from the start value of its input ``omega``, ``fmi2Reset`` between points. Its value is
the largest of the chosen peak output over the points (a robust design minimises the worst
speed). One FMU driver evaluates every point; a batch goes speed by speed, so the FMU's cached
cycle at one speed serves every design of the batch before the next speed is set.

The (design, point) pairs of a batch are independent, so an execution backend may spread them
over processes (:func:`pairs`, :func:`combine`) and get exactly the values of one instance.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..aca.constraints import Constraint, ranked_value, total_violation
from ..fmu.driver import EvaluationError, FMUDriver


@dataclass
class BatchResult:
    values: np.ndarray                 # (k,) the objective, worst case over the speeds; NaN where the evaluation failed
    errors: list[str | None]           # the FMU's message for each failed candidate
    per_speed: np.ndarray | None = None  # (k, S) the objective at each speed (in the order of the settings)

    @property
    def failed(self) -> list[int]:
        return [i for i, e in enumerate(self.errors) if e is not None]


@dataclass(frozen=True)
class OperatingPoint:
    omega: float | None   # start value of the input omega [rad/s]; None = the fixed parameters' or the FMU's
    horizon: float        # simulated time from t = 0 [s]


def operating_points(speeds: Sequence[float], horizons: Sequence[float], horizon: float) -> tuple[OperatingPoint, ...]:
    """One point per speed (its own horizon, or ``horizon`` for each); no speeds: one point at
    the start speed the fixed parameters or the FMU give, over ``horizon``."""
    if not speeds:
        return (OperatingPoint(None, float(horizon)),)
    if horizons and len(horizons) != len(speeds):
        raise ValueError(f"{len(horizons)} horizons for {len(speeds)} speeds")
    return tuple(OperatingPoint(float(w), float(h)) for w, h in zip(speeds, horizons or [horizon] * len(speeds)))


def pairs(designs: int, points: int) -> tuple[np.ndarray, np.ndarray]:
    """(design index, point index) of every evaluation of a batch, speed by speed."""
    return np.tile(np.arange(designs), points), np.repeat(np.arange(points), designs)


def pair_chunks(designs: np.ndarray, points: int, parts: int) -> tuple[np.ndarray, np.ndarray, list]:
    """The (design, speed) pairs of ``designs`` (see :func:`pairs`) and at most ``parts``
    contiguous chunks of them, each ``(designs of its pairs, their point indices)``: the tasks
    the worker backends send out."""
    design_index, point_index = pairs(len(designs), points)
    chunks = [(designs[d], p) for d, p in zip(np.array_split(design_index, parts),
                                              np.array_split(point_index, parts)) if len(d)]
    return design_index, point_index, chunks


def combine(values: np.ndarray, errors: list, design_index: np.ndarray, point_index: np.ndarray,
            designs: int, points: int) -> BatchResult:
    """Per-pair results -> the worst case per design (k,), the value per design and point (k, S)
    and the first error per design in point order. A design that failed at any point is NaN."""
    per_point = np.full((designs, points), np.nan)
    per_point[design_index, point_index] = values
    first_error: list[str | None] = [None] * designs
    for k in np.argsort(point_index, kind="stable"):  # point order, so the first speed's message wins
        if errors[k] is not None and first_error[design_index[k]] is None:
            first_error[design_index[k]] = errors[k]
    worst = per_point.max(axis=1)  # NaN propagates: a failure anywhere fails the design
    return BatchResult(worst, first_error, per_point)


def combine_descriptions(values: np.ndarray, errors: list, design_index: np.ndarray, point_index: np.ndarray,
                         designs: int, points: int, names: Sequence[str]) -> list[tuple[dict | None, str | None]]:
    """Per-pair peak outputs (pairs, outputs) -> per design ``({name: [value per point]}, None)``,
    or ``(None, message)`` with the first failure in point order."""
    per_point = np.full((designs, points, len(names)), np.nan)
    per_point[design_index, point_index] = values
    first_error: list[str | None] = [None] * designs
    for k in np.argsort(point_index, kind="stable"):
        if errors[k] is not None and first_error[design_index[k]] is None:
            first_error[design_index[k]] = errors[k]
    return [(None, first_error[d]) if first_error[d] is not None else
            ({name: per_point[d, :, j].tolist() for j, name in enumerate(names)}, None) for d in range(designs)]


class DesignEvaluator:
    """Evaluates designs at every operating point on one FMU driver (not thread-safe)."""

    def __init__(self, driver: FMUDriver, points: Sequence[OperatingPoint], objective: str,
                 constraints: Sequence[Constraint] = ()):
        if not points:
            raise ValueError("at least one operating point is needed")
        self.driver = driver
        self.points = tuple(points)
        self.objective = driver.interface.check_objective(objective)
        self.constraints = tuple(constraints)
        self.peak_names = driver.interface.peak_outputs()
        # resolved once: the hot path reads the objective and the constraints' outputs in one call
        self._objective_reference = driver.references([self.objective, *(c.name for c in self.constraints)])
        self._peak_references = driver.references(self.peak_names)

    def _label(self, point: OperatingPoint) -> str:
        return f"at omega = {point.omega:g} rad/s: " if len(self.points) > 1 and point.omega is not None else ""

    def _pairs(self, designs: np.ndarray, point_index: np.ndarray, references: list[int]) -> tuple[np.ndarray, list]:
        values = np.full((len(designs), len(references)), np.nan)
        errors: list[str | None] = [None] * len(designs)
        for k, (design, p) in enumerate(zip(designs, point_index)):
            point = self.points[p]
            try:
                values[k] = self.driver.peak(design, point.horizon, point.omega, references)
            except EvaluationError as error:
                errors[k] = self._label(point) + error.message
        return values, errors

    def evaluate_pairs(self, designs: np.ndarray, point_index: np.ndarray) -> tuple[np.ndarray, list]:
        """The objective of ``designs[k]`` at point ``point_index[k]``, NaN and the FMU's message
        where it failed."""
        values, errors = self._pairs(designs, point_index, self._objective_reference)
        if not self.constraints:
            return values[:, 0], errors
        # Deb's feasibility rules as one ranked value per pair (optimize.aca.constraints)
        return np.array([ranked_value(row[0], total_violation(self.constraints, row[1:])) for row in values]), errors

    def describe_pairs(self, designs: np.ndarray, point_index: np.ndarray) -> tuple[np.ndarray, list]:
        """Every peak output (pairs, len(peak_names)) of ``designs[k]`` at point ``point_index[k]``."""
        return self._pairs(designs, point_index, self._peak_references)

    def evaluate(self, designs: np.ndarray) -> BatchResult:
        """The worst case over the points, the value at each point and the errors of designs (k, 8)."""
        designs = np.atleast_2d(np.asarray(designs, dtype=float))
        design_index, point_index = pairs(len(designs), len(self.points))
        values, errors = self.evaluate_pairs(designs[design_index], point_index)
        return combine(values, errors, design_index, point_index, len(designs), len(self.points))

    def describe(self, designs: np.ndarray) -> list[tuple[dict | None, str | None]]:
        """Every peak output at every point of each design: ``({name: [value per point]}, None)``,
        or ``(None, message)`` if the FMU rejected the design at some point. Reading every peak
        costs more than reading the objective alone (each peak is computed when read)."""
        designs = np.atleast_2d(np.asarray(designs, dtype=float))
        design_index, point_index = pairs(len(designs), len(self.points))
        values, errors = self.describe_pairs(designs[design_index], point_index)
        return combine_descriptions(values, errors, design_index, point_index, len(designs), len(self.points),
                                    self.peak_names)

    def close(self) -> None:
        self.driver.close()
