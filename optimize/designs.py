"""Named balancer designs for the speed and order views, and the best design of a study.

A design is an 8-vector ``[m1..m4 kg, Δ1..Δ4 deg]`` (the order of ``fmu_runner.DESIGN_NAMES``).
:func:`best_design` reads a study's or run's ``results.json`` (schema
``engine-mount-aca/study-results/1``, docs/optimization.md): the best run of the best
combination, by that run's ``best`` record. Keys it does not use are ignored, so the reader
keeps working while the schema gains keys.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

# All balancer masses 0 (the lead angles of massless discs change nothing).
UNBALANCED = (0.0, 0.0, 0.0, 0.0, 180.0, 180.0, 180.0, 180.0)
# Run 1 of the paper's Table 2 (its best combination, crossover 0.6 and mutation 0.05):
# masses 0.50, 0.39, 0.42, 0.40 kg, lead angles 171, 176, 179, 172 deg (docs/optimization.md).
PAPER_TABLE2_RUN1 = (0.50, 0.39, 0.42, 0.40, 171.0, 176.0, 179.0, 172.0)
DEFAULT_OBJECTIVE = "peak_mount_displacement"  # what the current schema ranks runs by
# Settings of a study that describe how it evaluated a design, not the engine: the speed views
# define their own (each speed in steady state, one cycle).
EVALUATION_SETTINGS = ("omega", "start_in_steady_state", "settle_time")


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

    def record(self) -> dict:
        """JSON-ready description."""
        return {"balancer_mass_kg": list(self.design[:4]), "balancer_lead_angle_deg": list(self.design[4:]),
                "objective": self.objective, "value": self.value, "crossover": self.crossover,
                "mutation": self.mutation, "run": self.run, "fixed_parameters": dict(self.fixed_parameters)}


def design_record(design) -> dict:
    """An 8-vector as a JSON-ready record with units in the keys."""
    values = [float(v) for v in design]
    return {"balancer_mass_kg": values[:4], "balancer_lead_angle_deg": values[4:]}


def check_design(design, label: str = "design") -> tuple[float, ...]:
    """An 8-vector of finite numbers, masses in [0, 1] kg."""
    values = tuple(float(v) for v in np.asarray(design, dtype=float).ravel())
    if len(values) != 8 or not all(math.isfinite(v) for v in values):
        raise DesignError(f"{label}: a design is 8 finite numbers [m1..m4 kg, lead angles 1..4 deg], got {design!r}")
    if not all(0.0 <= m <= 1.0 for m in values[:4]):
        raise DesignError(f"{label}: balancer masses must lie in [0, 1] kg, got {values[:4]}")
    return values


def best_design(results: Mapping[str, Any], source: str = "results.json") -> StudyDesign:
    """The best run's design of the best combination in a results.json dictionary."""
    best = results.get("best_combination")
    if not isinstance(best, Mapping):
        raise DesignError(f"{source}: no best combination yet (is the study complete? continue it with --resume)")
    objective = results.get("objective")
    if not isinstance(objective, str):
        objective = DEFAULT_OBJECTIVE
    candidates = []
    for run in results.get("runs") or []:
        if run.get("crossover") != best.get("crossover") or run.get("mutation") != best.get("mutation"):
            continue
        record = run.get("best")
        if not isinstance(record, Mapping):
            continue
        value = record.get(objective, record.get(DEFAULT_OBJECTIVE))
        if isinstance(value, (int, float)) and math.isfinite(value):
            candidates.append((float(value), run, record))
    if not candidates:
        raise DesignError(f"{source}: no run of the best combination (crossover {best.get('crossover')}, "
                          f"mutation {best.get('mutation')}) has a best design")
    value, run, record = min(candidates, key=lambda c: (c[0], c[1].get("run", 0)))
    try:
        design = check_design([*record["balancer_mass"], *record["balancer_lead_angle"]], source)
    except (KeyError, TypeError) as error:
        raise DesignError(f"{source}: the best run's record lacks balancer_mass/balancer_lead_angle ({error})") from None
    fixed = (results.get("settings") or {}).get("fixed_parameters") or {}
    return StudyDesign(design, objective if objective in record else DEFAULT_OBJECTIVE, value,
                       float(best["crossover"]), float(best["mutation"]), int(run.get("run", 0)), dict(fixed))


def load_best_design(directory: str | Path) -> StudyDesign:
    """:func:`best_design` of ``directory/results.json`` (a study's or a run's output directory)."""
    path = Path(directory) / "results.json"
    try:
        results = json.loads(path.read_text(encoding="utf-8"))
    except OSError as error:
        raise DesignError(f"{str(directory)!r} holds no readable results.json ({error.strerror or error})") from None
    except ValueError as error:
        raise DesignError(f"{str(path)!r} is not valid JSON: {error}") from None
    if not isinstance(results, Mapping):
        raise DesignError(f"{str(path)!r} is not a results.json of a study")
    return best_design(results, str(path))
