"""Named balancer designs for the speed and order views, and the best design of a study.

A design is a vector in the order of the FMU's design space (``DesignSpace.names``: four masses
[kg], four lead angles [deg]). :func:`best_design` reads a study's or run's ``results.json``
(docs/optimization.md): the best run of the best combination, by that run's ``best`` record.
Keys it does not use are ignored.
"""
from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fmu_src import parameters as P

from .fmu.description import LITERAL_OBJECTIVE, DesignSpace

# Run 1 of the paper's Table 2 (its best combination, crossover 0.6 and mutation 0.05):
# masses 0.50, 0.39, 0.42, 0.40 kg, lead angles 171, 176, 179, 172 deg (docs/optimization.md).
PAPER_TABLE2_RUN1 = (0.50, 0.39, 0.42, 0.40, 171.0, 176.0, 179.0, 172.0)
PAPER_DESIGN_NAMES = tuple(f"balancer_mass_{j}" for j in range(1, 5)) + tuple(
    f"balancer_lead_angle_{j}" for j in range(1, 5))  # the variables PAPER_TABLE2_RUN1 gives, in order
# Settings of a study that describe how it evaluated a design, not the engine: the speed views
# define their own (each speed in steady state, one cycle).
EVALUATION_SETTINGS = ("omega", "start_in_steady_state", "settle_time")


# Design variables that balance the engine (the crank discs, the second-order shafts): the start
# value of each is "no balancer", so their space's start design is the unbalanced engine.
BALANCER_PREFIXES = ("balancer_", "lanchester_")


# How the figures name a view's reference design (reference_label).
REFERENCE_DISPLAY_NAMES = {"unbalanced": "unbalanced (all balancer masses 0)",
                           "start": "start design (the design variables at the FMU's defaults)"}


def reference_label(space: DesignSpace) -> str:
    """What the views call a design space's start design (its variables at the FMU's defaults):
    "unbalanced" for balancer designs, "start" for any other (Table 1's mounts, say)."""
    return "unbalanced" if all(name.startswith(BALANCER_PREFIXES) for name in space.names) else "start"


def paper_design(space: DesignSpace) -> np.ndarray | None:
    """The paper's Table 2 run 1 as a vector of ``space`` (every other variable at its start
    value), or None when the space does not hold the four discs."""
    if not set(PAPER_DESIGN_NAMES) <= set(space.names):
        return None
    paper = dict(zip(PAPER_DESIGN_NAMES, PAPER_TABLE2_RUN1))
    return np.array([paper.get(n, u) for n, u in zip(space.names, space.unbalanced)])


class DesignError(ValueError):
    """A results directory that holds no usable best design; the message says why."""


@dataclass(frozen=True)
class StudyDesign:
    """The best design of a study and where it comes from."""

    design: tuple[float, ...]          # [m1..m4 kg, Δ1..Δ4 deg]
    objective: str                     # the value the runs were ranked by
    value: float                       # that run's best value of it
    crossover: float
    mutation: float
    run: int
    fixed_parameters: dict[str, Any]   # the study's --set values
    status: str = "complete"           # the study's status when it was read ("running": its best so far)

    def engine_parameters(self, convert: Callable[[str, Any], Any] | None = None) -> dict[str, Any]:
        """The study's fixed parameters without its evaluation settings (EVALUATION_SETTINGS),
        each passed through ``convert(name, value)`` if given (e.g. ``ModelInterface.convert``,
        which checks it against an FMU and raises ValueError; raised here as DesignError)."""
        kept = {k: v for k, v in self.fixed_parameters.items() if k not in EVALUATION_SETTINGS}
        if convert is None:
            return kept
        try:
            return {name: convert(name, value) for name, value in kept.items()}
        except ValueError as error:
            raise DesignError(f"the study's fixed parameters do not fit this FMU: {error}") from None

    def record(self, space: DesignSpace) -> dict:
        """JSON-ready description."""
        return {
            **space.record(self.design),
            "objective": self.objective,
            "value": self.value,
            "crossover": self.crossover,
            "mutation": self.mutation,
            "run": self.run,
            "fixed_parameters": dict(self.fixed_parameters),
        }


def check_design(design, space: DesignSpace, label: str = "design") -> np.ndarray:
    """A design vector of finite numbers within the space's bounds (periodic ones any finite)."""
    values = np.asarray(design, dtype=float).ravel()
    if values.size != len(space.names) or not np.isfinite(values).all():
        raise DesignError(f"{label}: a design is {len(space.names)} finite numbers ({', '.join(space.names)}), "
                          f"got {design!r}")
    bounded = ~space.periodic
    if np.any((values < space.lower) & bounded) or np.any((values > space.upper) & bounded):
        outside = [f"{n} = {v:g} (allowed [{lo:g}, {hi:g}])" for n, v, lo, hi, p in
                   zip(space.names, values, space.lower, space.upper, space.periodic) if not p and not lo <= v <= hi]
        raise DesignError(f"{label}: {'; '.join(outside)}")
    return values


def best_design(results: Mapping[str, Any], space: DesignSpace, source: str = "results.json") -> StudyDesign:
    """The best run's design of the best combination in a results.json dictionary."""
    best = results.get("best_combination")
    if not isinstance(best, Mapping):
        raise DesignError(f"{source}: no best combination yet (is the study complete? continue it with --resume)")
    # results of the first schema name no objective: they only knew the paper's literal one
    objective = (results.get("settings") or {}).get("objective", LITERAL_OBJECTIVE)
    if not isinstance(objective, str):
        raise DesignError(f"{source}: its settings' objective is {objective!r}, not an output name")
    candidates = []
    for run in results.get("runs") or []:
        if run.get("crossover") != best.get("crossover") or run.get("mutation") != best.get("mutation"):
            continue
        record = run.get("best")
        if not isinstance(record, Mapping):
            continue
        value = record.get(objective)
        if isinstance(value, (int, float)) and math.isfinite(value):
            candidates.append((float(value), run, record))
    if not candidates:
        raise DesignError(f"{source}: no run of the best combination (crossover {best.get('crossover')}, "
                          f"mutation {best.get('mutation')}) has a best design")
    value, run, record = min(candidates, key=lambda c: (c[0], c[1].get("run", 0)))
    try:
        design = check_design(space.from_record(record), space, source)
    except ValueError as error:
        raise DesignError(f"{source}: the best run's record: {error}") from None
    fixed = (results.get("settings") or {}).get("fixed_parameters") or {}
    status = results.get("status", "complete")
    return StudyDesign(tuple(design), objective, value, float(best["crossover"]), float(best["mutation"]),
                       int(run.get("run", 0)), dict(fixed), status if isinstance(status, str) else repr(status))


def load_best_design(directory: str | Path, space: DesignSpace | None = None) -> StudyDesign:
    """:func:`best_design` of ``directory/results.json`` (a study's or a run's output directory),
    in ``space``, or (None) in the design space the study recorded (:func:`recorded_space`)."""
    return load_study_design(directory, space)[1]


def recorded_space(results: Mapping[str, Any], default: DesignSpace | None, source: str) -> DesignSpace:
    """The design space a results.json records (its settings' ``design_space``: the balancer
    discs, the shafts, the mount rates, a --vary range), else ``default`` (results of the first
    schema, which only knew the discs)."""
    recorded = (results.get("settings") or {}).get("design_space")
    if recorded is None and default is not None:
        return default
    try:
        return DesignSpace.from_dict(recorded)
    except (KeyError, TypeError, ValueError) as error:
        raise DesignError(f"{source}: its settings' design_space is not a design space "
                          f"({error.__class__.__name__}: {error})") from None


def load_study_design(directory: str | Path, space: DesignSpace | None = None, default: DesignSpace | None = None
                      ) -> tuple[DesignSpace, StudyDesign]:
    """(design space, best design) of ``directory/results.json``: the design in ``space`` if
    given, else in the space the study recorded (``recorded_space``; ``default`` if it records
    none)."""
    path = Path(directory) / "results.json"
    try:
        results = json.loads(path.read_text(encoding="utf-8"))
    except OSError as error:
        raise DesignError(f"{str(directory)!r} holds no readable results.json ({error.strerror or error})") from None
    except ValueError as error:
        raise DesignError(f"{str(path)!r} is not valid JSON: {error}") from None
    if not isinstance(results, Mapping):
        raise DesignError(f"{str(path)!r} is not a results.json of a study")
    try:
        if space is None:
            space = recorded_space(results, default, str(path))
        return space, best_design(results, space, str(path))
    except DesignError:
        raise
    except (AttributeError, KeyError, TypeError, ValueError) as error:  # valid JSON, wrong shape
        raise DesignError(f"{str(path)!r} is not a results.json of this tool: a field has the wrong type "
                          f"({error.__class__.__name__}: {error})") from None


def group_names(groups: Sequence[str]) -> tuple[str, ...]:
    """The design variables of the physics' design groups ``groups`` (fmu_src.parameters
    DESIGN_GROUPS: crank, lanchester), in the order a design vector lists them."""
    unknown = [g for g in groups if g not in P.DESIGN_GROUPS]
    if unknown or not groups or len(set(groups)) != len(groups):
        raise ValueError(f"design-space groups {list(groups)!r}: each of {', '.join(P.DESIGN_GROUPS)} at most once")
    return tuple(name for group in P.DESIGN_GROUPS if group in groups for name in P.DESIGN_GROUPS[group])


def groups_of(names: Sequence[str]) -> tuple[str, ...]:
    """The groups a design space's variable names make up (ValueError if they are not whole groups)."""
    groups = tuple(g for g, members in P.DESIGN_GROUPS.items() if members[0] in names)
    if tuple(names) != group_names(groups):
        raise ValueError(f"design variables {list(names)!r} are not whole design-space groups")
    return groups
