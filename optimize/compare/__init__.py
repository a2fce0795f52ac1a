"""The paper's ACA against library optimisers at equal budgets (``engine-mount compare``).

Every optimiser minimises the same objective, a peak output of the FMU (``--objective``, default
``peak_dynamic_mount_displacement``; worst case over the speeds of ``--omega``) of a design
``[m1..m4 kg in [0, 1], Delta1..Delta4 deg in [0, 360]]`` evaluated through
:class:`optimize.execution.local.LocalEvaluator`, under a strict evaluation budget. The budget counter
(:class:`Budget`) sits between the optimiser and the evaluator: it evaluates at most the
remaining number of candidates of a batch and then stops the optimiser, so no run ever uses
more evaluations than its budget, and it records the best-so-far value against the number of
evaluations. The reported best of a run is the lowest value among all evaluations it made.

Optimisers (all from their libraries; nothing is re-implemented):

``aca``
    :class:`optimize.aca.AntColonyOptimizer`, crossover 0.6, mutation 0.05 (the paper's best),
    ask/tell. Its number of iterations is chosen per budget (see :func:`calibrate_aca_iterations`)
    so that its runs reach the budget; it is stopped there.
``differential_evolution``
    :func:`scipy.optimize.differential_evolution`, ``vectorized=True`` (each generation is one
    batch), ``updating="deferred"``, library defaults otherwise (best1bin, popsize 15, i.e. 120
    individuals in 8 dimensions, Latin hypercube start), ``polish=False`` (the polish is an
    L-BFGS-B run outside the budget), ``tol=atol=0`` (runs until the budget).
``cma_es``
    ``cma.CMAEvolutionStrategy`` (ask/tell) in the unit cube (each variable scaled by its
    range), ``bounds=[0, 1]`` handled by cma's ``BoundTransform``, ``sigma0 = 0.3``, random
    ``x0``; when cma's own termination criteria fire before the budget is spent it is restarted
    from a new random ``x0`` with twice the population (IPOP, as ``cma.fmin`` does).
``nelder_mead``
    :func:`scipy.optimize.minimize` (``method="Nelder-Mead"``, ``bounds`` = the unit cube, each
    variable scaled by its range) from a random start, restarted from new random starts until
    the budget is spent; ``xatol = 1e-8``, ``fatol = 1e-12`` m. Sequential (one evaluation per call).
``random_search``
    Uniform samples of the box (numpy), in batches of 100.

Baselines treat the angles as bounded in [0, 360]; only the ACA knows they are periodic.
A failed evaluation (NaN from the FMU) counts against the budget and is never a best value;
baselines are given a penalty value (``FAILED_PENALTY_FACTOR`` times the unbalanced engine's
value) for it, the ACA its own NaN rule.

The reference optimum D* is computed with :mod:`optimize.reduced` (certified: convex problem,
many agreeing local solves, a dual lower bound and grid checks) for the same FMU parameters,
objective and speeds, and its design is evaluated on the FMU too.

Over a design space of this tool's groups (``--design-space mounts``, ``crank,mounts``) or with
``--vary``, no certificate exists: the optimisers run over that space (EvaluationSettings.design,
the path of ``run --design-space``) and D* is the best value any run found; ``reference`` is then
``{"kind": "best_found", "certified": false, "D_star", "found_by", "design", "unbalanced" (the
start design's value), "start_design", "reduction_vs_unbalanced_percent", "note"}``
(:func:`uncertified_comparison`).

Outputs in ``--out`` (written atomically):

``comparison.json`` (schema ``engine-mount-aca/comparison/1``)::

    {"schema", "status": "complete",
     "settings": {"fmu", "fmu_sha256", "objective", "unit", "speeds_rad_s", "horizons_s",
                  "fixed_parameters", "budgets", "seeds",
                  "lower", "upper", "periodic", "value_tolerance_relative", "failed_penalty",
                  "optimizers": {name: {library settings}}},
     "reference": {"objective", "speeds_rad_s", "D_star" [unit], "D_star_per_speed", "unbalanced_per_speed",
                   "D_star_lower_bound", "certified_gap", "coefficients", "design",
                   "design_value_simulation", "design_value_fmu", "unbalanced", "unbalanced_fmu",
                   "local_solves": {...}, "grid_search": {...}, ...},   (see Reference.to_dict)
     "aca_iterations": {"<budget>": {"iterations", "pilot_seeds", "pilot_evaluations", "rounds"}},
     "runs": [{"optimizer", "seed", "budget", "best_value" [unit], "gap_percent" (100 (best - D*)/D*),
               "best_design": {"balancer_mass": [4], "balancer_lead_angle": [4]},
               "evaluations", "failed_evaluations", "stop", "info": {...}, "seconds",
               "trace": [[evaluations, best value so far], ...]   (one pair per improvement;
                                                                   best after n evaluations =
                                                                   last pair with evaluations <= n)}],
     "summary": [{"optimizer", "budget", "runs", "median", "q25", "q75", "min", "max" [unit],
                  "median_gap_percent", "q25_gap_percent", "q75_gap_percent",
                  "median_evaluations"}],
     "aca_vs_best_baseline": [{"budget", "best_baseline", "aca_median_gap_percent",
                               "baseline_median_gap_percent", "mann_whitney_u", "mann_whitney_p",
                               "probability_aca_lower", "aca_rank_by_median"}],
     "below_reference": [runs whose best is below D* (1 - value_tolerance_relative); must be empty],
     "wall_time_s", "command"}

``comparison.md``: median and interquartile range of the best objective value per optimiser
and budget (mm or N), and the gap to D* in % of D*. ``comparison.png``: best value against evaluations
(runs at the largest budget), median and IQR band per optimiser, D* as a line.

``engine-mount significance --study DIR --out DIR2`` tests the study's crossover x mutation
combinations against each other (Kruskal-Wallis, pairwise Mann-Whitney U, plus the paired
Friedman / Wilcoxon tests that suit the study's common random numbers).

Modules: :mod:`.optimizers` (the optimisers and the budget), :mod:`.statistics` (summaries and
tests), :mod:`.reporting` (Markdown, figure); :func:`comparison` runs the whole comparison.
"""
from __future__ import annotations

import math
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..execution.local import EvaluationSettings, LocalEvaluator
from ..fmu.description import SPEED_INPUT, DesignSpace, ModelInterface
from ..io import file_sha256
from .optimizers import (
    ACA_CROSSOVER,
    ACA_MUTATION,
    OPTIMIZERS,
    Budget,
    BudgetExhausted,
    calibrate_aca_iterations,
    optimizer_settings,
    run_aca,
    run_comparison,
    version_of,
)
from .reporting import LABELS, figure, markdown, significance_markdown
from .statistics import (
    SIGNIFICANCE_SCHEMA,
    SignificanceError,
    aca_against_best_baseline,
    holm,
    significance,
    significance_samples,
    study_objective,
    summarise,
)

__all__ = ["ACA_CROSSOVER", "ACA_MUTATION", "OPTIMIZERS", "LABELS", "SCHEMA", "SIGNIFICANCE_SCHEMA", "Budget",
           "BudgetExhausted", "ComparisonError", "aca_against_best_baseline", "calibrate_aca_iterations",
           "comparison", "figure", "holm", "markdown", "optimizer_settings", "run_aca", "run_comparison",
           "significance", "significance_markdown", "significance_samples", "SignificanceError", "study_objective",
           "summarise"]

SCHEMA = "engine-mount-aca/comparison/1"
DEFAULT_BUDGETS = (200, 500, 1000, 5000)
DEFAULT_SEEDS = 10
FAILED_PENALTY_FACTOR = 50.0  # a failed evaluation scores this times the unbalanced engine's value (baselines)
VALUE_TOLERANCE = 1e-9        # relative: a best value below D* (1 - this) would contradict D*


class ComparisonError(RuntimeError):
    """The comparison cannot run with these settings (the message says why)."""


def _settings(fmu, interface, fixed, objective, speeds, horizons, budgets, seeds, space, penalty, workers,
              optimizers) -> dict:
    """comparison.json's settings, certified or not."""
    return {"fmu": str(fmu), "fmu_sha256": file_sha256(fmu), "objective": objective,
            "unit": interface.variables[objective].unit, "speeds_rad_s": list(speeds),
            "horizons_s": list(horizons), "fixed_parameters": fixed, "budgets": list(budgets),
            "seeds": list(seeds), "design_space": space.to_dict(),
            "value_tolerance_relative": VALUE_TOLERANCE, "failed_penalty": penalty,
            "workers": workers, "optimizers": {n: optimizer_settings()[n] for n in optimizers},
            "versions": {"scipy": version_of("scipy"), "numpy": np.__version__, "cma": version_of("cma")}}


def comparison(fmu: Path, interface: ModelInterface, fixed: dict, objective: str, speeds, horizons, budgets, seeds,
               optimizers=OPTIMIZERS, workers: int = 1, reference_starts: int = 50,
               progress: Callable[[str], None] | None = None, announce: Callable[[str], None] | None = None,
               design: DesignSpace | None = None) -> dict:
    """The whole comparison: the certified optimum D*, checked on the FMU, then every
    (optimiser, seed, budget) run; returns the comparison.json dictionary (schema SCHEMA).

    ``design``: a design space other than the FMU's declared one (the mount rates, ``--vary``:
    optimize.fmu.design_groups). No certificate exists for it, so the runs are measured against
    the best value any of them found (:func:`uncertified_comparison`)."""
    if design is not None:
        return uncertified_comparison(fmu, interface, fixed, objective, speeds, horizons, budgets, seeds, design,
                                      optimizers, workers, progress)
    from ..reduced import groups_of, reduced_problem, solve_reference

    started = time.perf_counter()
    space = interface.design
    try:
        groups = groups_of(space.names)
        problem = reduced_problem({k: v for k, v in fixed.items() if k != SPEED_INPUT}, objective=objective,
                                  speeds=speeds, groups=groups)
    except Exception as error:  # a parameter the model rejects
        raise ComparisonError(f"the model rejects these settings: {error}") from None
    if announce is not None:
        announce(f"reference optimum: {reference_starts} local solves, dual bound, grid checks ...")
    reference = solve_reference(problem, starts=reference_starts)
    settings = EvaluationSettings(str(fmu), horizons[0], fixed, objective=objective, speeds=speeds, horizons=horizons,
                                  design_space=groups)
    with LocalEvaluator(settings, workers=workers) as evaluator:
        check = evaluator.evaluate(np.vstack([reference.design, space.unbalanced]))
        if check.errors[0] is not None or check.errors[1] is not None:
            raise ComparisonError(f"the FMU rejects these settings: {check.errors[0] or check.errors[1]}")
        design_fmu, unbalanced_fmu = (float(v) for v in check.values)
        if not abs(design_fmu - reference.value) <= VALUE_TOLERANCE * reference.value:
            raise ComparisonError(f"the FMU gives {design_fmu!r} for the reduced model's optimal design, not "
                                  f"D* = {reference.value!r}: the FMU is not the model the reference was computed for")
        penalty = FAILED_PENALTY_FACTOR * unbalanced_fmu
        runs, calibration = run_comparison(evaluator.evaluate, space, budgets, seeds, optimizers, progress, penalty)
    d_star = reference.value
    for r in runs:
        r["gap_percent"] = 100.0 * (r["best_value"] - d_star) / d_star
    below = [{"optimizer": r["optimizer"], "seed": r["seed"], "budget": r["budget"], "best_value": r["best_value"]}
             for r in runs if r["best_value"] < d_star * (1.0 - VALUE_TOLERANCE)]
    results = {
        "schema": SCHEMA, "status": "complete",
        "settings": _settings(fmu, interface, fixed, objective, speeds, horizons, budgets, seeds, space, penalty,
                              workers, optimizers),
        "reference": {**reference.to_dict(), "design": space.record(reference.design),
                      "design_value_fmu": design_fmu, "unbalanced_fmu": unbalanced_fmu},
        "aca_iterations": calibration,
        "summary": summarise(runs, d_star),
        "below_reference": below,
        "runs": runs,
    }
    results["aca_vs_best_baseline"] = aca_against_best_baseline(runs, results["summary"])
    results["wall_time_s"] = time.perf_counter() - started
    results["command"] = sys.argv
    results["machine"] = {"platform": platform.platform(), "cpus": os.cpu_count(), "python": sys.version}
    if not math.isfinite(d_star):
        raise ComparisonError(f"the certified optimum is {d_star!r}")
    return results


def uncertified_comparison(fmu: Path, interface: ModelInterface, fixed: dict, objective: str, speeds, horizons,
                           budgets, seeds, design: DesignSpace, optimizers=OPTIMIZERS, workers: int = 1,
                           progress: Callable[[str], None] | None = None) -> dict:
    """The comparison over a design space without a certified optimum (the mount rates, --vary).

    Every optimiser runs through the same evaluation path as ``run --design-space`` (the design's
    names set per evaluation, EvaluationSettings.design) at the same budgets. The reference is
    the lowest value any run of any optimiser found ("best found", ``certified: false``): the gaps
    say how far each run is from the best the methods jointly reached, not from the optimum,
    which may be lower still. A value below the reference cannot occur by construction, so
    ``below_reference`` is empty and says nothing here.
    """
    started = time.perf_counter()
    overlap = sorted(set(design.names) & set(fixed))
    if overlap:
        raise ComparisonError(f"--set {overlap[0]}: {overlap[0]} is a design variable of this design space")
    settings = EvaluationSettings(str(fmu), horizons[0], fixed, objective=objective, speeds=speeds, horizons=horizons,
                                  interface=interface, design=design)
    with LocalEvaluator(settings, workers=workers) as evaluator:
        check = evaluator.evaluate(design.unbalanced[None, :])
        if check.errors[0] is not None:
            raise ComparisonError(f"the FMU rejects these settings: {check.errors[0]}")
        start_fmu = float(check.values[0])
        penalty = FAILED_PENALTY_FACTOR * start_fmu
        runs, calibration = run_comparison(evaluator.evaluate, design, budgets, seeds, optimizers, progress, penalty)
    found = [r for r in runs if r["best_value"] is not None]
    if not found:
        raise ComparisonError("every evaluation of every run failed: no value to compare")
    best = min(found, key=lambda r: r["best_value"])
    d_best = best["best_value"]
    for r in runs:
        r["gap_percent"] = None if r["best_value"] is None else 100.0 * (r["best_value"] - d_best) / d_best
    results = {
        "schema": SCHEMA, "status": "complete",
        "settings": _settings(fmu, interface, fixed, objective, speeds, horizons, budgets, seeds, design, penalty,
                              workers, optimizers),
        "reference": {"kind": "best_found", "certified": False, "objective": objective,
                      "speeds_rad_s": list(speeds), "D_star": d_best,
                      "found_by": {"optimizer": best["optimizer"], "seed": best["seed"], "budget": best["budget"]},
                      "design": best["best_design"], "unbalanced": start_fmu, "start_design": design.record(
                          design.unbalanced),
                      "reduction_vs_unbalanced_percent": 100.0 * (start_fmu - d_best) / start_fmu,
                      "note": "no certified optimum exists for this design space: D* is the best value any "
                              "optimiser found in this comparison, not a proven optimum"},
        "aca_iterations": calibration,
        "summary": summarise(runs, d_best),
        "below_reference": [],
        "runs": runs,
    }
    results["aca_vs_best_baseline"] = aca_against_best_baseline(runs, results["summary"])
    results["wall_time_s"] = time.perf_counter() - started
    results["command"] = sys.argv
    results["machine"] = {"platform": platform.platform(), "cpus": os.cpu_count(), "python": sys.version}
    return results
