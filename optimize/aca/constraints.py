"""Constraints on FMU outputs (``--constraint 'mode_1_frequency>=6'``) and Deb's feasibility rules.

Deb's rules (K. Deb, "An efficient constraint handling method for genetic algorithms", Comput.
Methods Appl. Mech. Engrg. 186, 2000) compare two designs so:

1. a feasible design beats an infeasible one;
2. of two feasible designs, the lower objective wins;
3. of two infeasible designs, the smaller total constraint violation wins.

The ACA, its pattern-search polish and every comparison they make (the population's sort, the
replacement of inferior ants, the local search's acceptance, age and pheromone) work on one
scalar per design. :func:`ranked_value` gives that scalar so that its order is exactly Deb's: the
objective for a feasible design, ``INFEASIBLE * (1 + V)`` for an infeasible one with total
violation V > 0, which lies above any feasible objective (a peak output is far below 1e150) and
grows with V. The objective and the constraint values themselves are kept apart for the results.

Violation of one constraint: how far its output lies beyond the bound, relative to ``|bound|``
(absolute if the bound is 0), so that constraints in Hz and in energy fractions add up on one
scale; V is the sum over the constraints. With several speeds a constraint must hold at every
speed: the design's value is the worst over the speeds, so its violation is the worst speed's.
"""
from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

INFEASIBLE = 1.0e150  # base of an infeasible design's ranked value: above every feasible objective

_PATTERN = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*(>=|<=)\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*$")


class ConstraintError(ValueError):
    """A constraint expression that cannot be used; the message names it and the allowed form."""


@dataclass(frozen=True)
class Constraint:
    name: str       # an FMU output
    relation: str   # ">=" or "<="
    bound: float

    @classmethod
    def parse(cls, text: str) -> Constraint:
        match = _PATTERN.match(text)
        if match is None:
            raise ConstraintError(f"--constraint {text!r}: give OUTPUT>=NUMBER or OUTPUT<=NUMBER "
                                  "(e.g. mode_1_frequency>=6)")
        bound = float(match.group(3))
        if not math.isfinite(bound):
            raise ConstraintError(f"--constraint {text!r}: the bound must be a finite number")
        return cls(match.group(1), match.group(2), bound)

    @property
    def expression(self) -> str:
        return f"{self.name}{self.relation}{self.bound:g}"

    def violation(self, value: float) -> float:
        """0 if ``value`` satisfies the constraint, else how far beyond the bound, relative to
        |bound| (absolute for a bound of 0); NaN for a NaN value (a failed evaluation)."""
        excess = self.bound - value if self.relation == ">=" else value - self.bound
        if math.isnan(excess):
            return math.nan
        scale = abs(self.bound) if self.bound != 0.0 else 1.0
        return max(0.0, excess) / scale


def parse_constraints(texts: Sequence[str], outputs: Sequence[str]) -> tuple[Constraint, ...]:
    """Parsed constraints, each on one of the FMU's ``outputs`` (ConstraintError naming it otherwise)."""
    constraints = []
    for text in texts:
        constraint = Constraint.parse(text)
        if constraint.name not in outputs:
            raise ConstraintError(f"--constraint {text!r}: {constraint.name} is not an output of the FMU "
                                  f"(outputs: {', '.join(outputs)})")
        constraints.append(constraint)
    return tuple(constraints)


def total_violation(constraints: Sequence[Constraint], values: Sequence[float]) -> float:
    """V, the sum of the constraints' violations for their outputs' ``values`` (NaN if any is NaN)."""
    return math.fsum(c.violation(float(v)) for c, v in zip(constraints, values, strict=True))


def ranked_value(objective: float, violation: float) -> float:
    """The scalar whose order is Deb's rules (module docstring); NaN stays NaN (a failure)."""
    if math.isnan(objective) or math.isnan(violation):
        return math.nan
    return objective if violation == 0.0 else INFEASIBLE * (1.0 + violation)


def is_feasible(ranked: float) -> bool:
    """Whether a ranked value is a feasible design's objective."""
    return not math.isnan(ranked) and ranked < INFEASIBLE


def constraint_record(constraints: Sequence[Constraint], values: Mapping[str, Sequence[float]]) -> list[dict]:
    """For results.json: each constraint with its output's value (worst over the speeds, in the
    constraint's direction), violation and whether it holds. ``values``: output -> value per speed."""
    out = []
    for c in constraints:
        per_speed = [float(v) for v in values[c.name]]
        worst = min(per_speed) if c.relation == ">=" else max(per_speed)
        violation = c.violation(worst)
        out.append({"constraint": c.expression, "output": c.name, "relation": c.relation, "bound": c.bound,
                    "value": worst, "values_per_speed": per_speed, "violation": violation,
                    "satisfied": violation == 0.0})
    return out
