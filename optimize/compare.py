"""``python -m optimize compare``: the paper's ACA against library optimisers at equal budgets.

Every optimiser minimises the same objective, a peak output of the FMU (``--objective``, default
``peak_dynamic_mount_displacement``; worst case over the speeds of ``--omega``) of a design
``[m1..m4 kg in [0, 1], Delta1..Delta4 deg in [0, 360]]`` evaluated through
:class:`optimize.evaluation.LocalEvaluator`, under a strict evaluation budget. The budget counter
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

``python -m optimize significance --study DIR --out DIR2`` tests the study's crossover x mutation
combinations against each other (Kruskal-Wallis, pairwise Mann-Whitney U, plus the paired
Friedman / Wilcoxon tests that suit the study's common random numbers).
"""
from __future__ import annotations

import argparse
import io
import json
import math
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .io import atomic_write_bytes, atomic_write_text

from . import report
from .aca import ACAOptions, AntColonyOptimizer
from .evaluation import EvaluationSettings, LocalEvaluator
from .io import file_sha256
from .study import LOWER, PERIODIC, UNBALANCED, UPPER, design_record

SCHEMA = "engine-mount-aca/comparison/1"
SIGNIFICANCE_SCHEMA = "engine-mount-aca/significance/1"
OPTIMIZERS = ("aca", "differential_evolution", "cma_es", "nelder_mead", "random_search")
LABELS = {"aca": "ACA (paper, Pc 0.6, Pm 0.05)", "differential_evolution": "differential evolution (scipy)",
          "cma_es": "CMA-ES (cma)", "nelder_mead": "multistart Nelder-Mead (scipy)",
          "random_search": "random search"}
DEFAULT_BUDGETS = (200, 500, 1000, 5000)
DEFAULT_SEEDS = 10
ACA_CROSSOVER, ACA_MUTATION = 0.6, 0.05
ACA_PILOT_SEEDS = (10_000, 10_001, 10_002)   # disjoint from the compared seeds 0..seeds-1 by default
FAILED_PENALTY_FACTOR = 50.0  # a failed evaluation scores this times the unbalanced engine's value (baselines)
VALUE_TOLERANCE = 1e-9      # relative: a best value below D* (1 - this) would contradict D*
RANDOM_BATCH = 100
CMA_SIGMA0 = 0.3
NM_OPTIONS = {"xatol": 1e-8, "fatol": 1e-12}
SPAN = UPPER - LOWER


class BudgetExhausted(Exception):
    """Raised by :class:`Budget` once the run's budget is spent (stops the optimiser)."""


class Budget:
    """Strict evaluation counter and best-so-far recorder around a batch evaluator."""

    def __init__(self, evaluate: Callable[[np.ndarray], Any], budget: int, penalty: float = 1.0):
        self._evaluate = evaluate
        self.penalty = float(penalty)  # what a baseline is told for a failed evaluation
        self.budget = int(budget)
        self.used = 0
        self.failed = 0
        self.best = math.inf
        self.best_x: np.ndarray | None = None
        self.trace: list[list] = []

    @property
    def remaining(self) -> int:
        return self.budget - self.used

    def __call__(self, designs) -> np.ndarray:
        """Values of the rows of ``designs`` (NaN = failed); raises BudgetExhausted instead of
        going over the budget (after evaluating the rows that still fit)."""
        designs = np.atleast_2d(np.asarray(designs, dtype=float))
        if len(designs) == 0:
            return np.zeros(0)
        if self.remaining <= 0:
            raise BudgetExhausted
        take = min(len(designs), self.remaining)
        values = np.asarray(self._evaluate(designs[:take]).values, dtype=float)
        for i, value in enumerate(values):
            self.used += 1
            if math.isnan(value):
                self.failed += 1
            elif value < self.best:
                self.best, self.best_x = float(value), designs[i].copy()
                self.trace.append([self.used, self.best])
        if take < len(designs):
            raise BudgetExhausted
        return values

    def penalised(self, values: np.ndarray) -> np.ndarray:
        return np.where(np.isnan(values), self.penalty, values)


def _from_unit(u) -> np.ndarray:
    return LOWER + np.clip(np.asarray(u, dtype=float), 0.0, 1.0) * SPAN


# -- the optimisers -------------------------------------------------------------------------------
def run_aca(objective: Budget, seed: int, iterations: int) -> dict:
    options = ACAOptions(crossover=ACA_CROSSOVER, mutation=ACA_MUTATION, iterations=iterations)
    optimizer = AntColonyOptimizer(LOWER, UPPER, PERIODIC, options=options, seed=seed)
    stop = "iterations done"
    try:
        while not optimizer.stop():
            designs = optimizer.ask()
            optimizer.tell(designs, objective(designs))
    except BudgetExhausted:
        stop = "budget"
    return {"stop": stop, "iterations": iterations, "iterations_done": optimizer.nit}


def run_differential_evolution(objective: Budget, seed: int) -> dict:
    from scipy.optimize import differential_evolution

    generations = []

    def batch(x):  # vectorized: x is (8, S)
        generations.append(x.shape[1])
        return objective.penalised(objective(np.asarray(x).T))

    stop = "budget"
    try:
        result = differential_evolution(batch, list(zip(LOWER, UPPER)), vectorized=True, updating="deferred",
                                        rng=np.random.default_rng(seed), maxiter=10**9, polish=False,
                                        tol=0.0, atol=0.0)
        stop = f"scipy: {result.message}"
    except BudgetExhausted:
        pass
    return {"stop": stop, "batches": len(generations)}


def run_cma_es(objective: Budget, seed: int) -> dict:
    import cma

    rng = np.random.default_rng(seed)
    restarts, popsizes, reasons = 0, [], []
    popsize = None
    try:
        while True:
            options = {"bounds": [0.0, 1.0], "seed": int(rng.integers(1, 2**31 - 1)), "verbose": -9,
                       "verb_log": 0, "verb_disp": 0}
            if popsize is not None:
                options["popsize"] = popsize
            es = cma.CMAEvolutionStrategy(rng.random(LOWER.size).tolist(), CMA_SIGMA0, options)
            popsizes.append(int(es.popsize))
            while not es.stop():
                unit = es.ask()
                es.tell(unit, objective.penalised(objective(_from_unit(np.array(unit)))).tolist())
            reasons.append({k: (v if isinstance(v, (int, float, str)) else str(v)) for k, v in es.stop().items()})
            restarts += 1
            popsize = 2 * int(es.popsize)   # IPOP
    except BudgetExhausted:
        pass
    return {"stop": "budget", "restarts": restarts, "popsizes": popsizes, "cma_terminations": reasons}


def run_nelder_mead(objective: Budget, seed: int) -> dict:
    from scipy.optimize import minimize

    rng = np.random.default_rng(seed)
    restarts, messages = 0, []

    def single(u):
        return float(objective.penalised(objective(_from_unit(u)[None, :]))[0])

    try:
        while True:
            result = minimize(single, rng.random(LOWER.size), method="Nelder-Mead",
                              bounds=[(0.0, 1.0)] * LOWER.size,
                              options={**NM_OPTIONS, "maxfev": objective.remaining + 1, "maxiter": 10**9})
            messages.append(str(result.message))
            restarts += 1
    except BudgetExhausted:
        pass
    return {"stop": "budget", "restarts": restarts, "local_run_messages": messages}


def run_random_search(objective: Budget, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    try:
        while True:
            objective(LOWER + rng.random((RANDOM_BATCH, LOWER.size)) * SPAN)
    except BudgetExhausted:
        pass
    return {"stop": "budget"}


def optimizer_settings() -> dict:
    return {
        "aca": {"library": "optimize.aca", "crossover": ACA_CROSSOVER, "mutation": ACA_MUTATION,
                "other_options": "ACAOptions defaults", "iterations": "per budget, see aca_iterations"},
        "differential_evolution": {"library": "scipy.optimize.differential_evolution", "strategy": "best1bin",
                                   "popsize": 15, "init": "latinhypercube", "vectorized": True,
                                   "updating": "deferred", "polish": False, "tol": 0.0, "atol": 0.0},
        "cma_es": {"library": "cma", "version": _version("cma"), "space": "unit cube", "bounds": [0.0, 1.0],
                   "boundary_handler": "BoundTransform", "sigma0": CMA_SIGMA0,
                   "restarts": "IPOP (popsize doubled) from a random x0 when cma terminates"},
        "nelder_mead": {"library": "scipy.optimize.minimize", "method": "Nelder-Mead", "space": "unit cube",
                        **NM_OPTIONS, "restarts": "from uniform random starts until the budget"},
        "random_search": {"library": "numpy", "batch": RANDOM_BATCH},
        "scipy_version": _version("scipy"), "numpy_version": np.__version__,
    }


def _version(module: str) -> str:
    try:
        return __import__(module).__version__
    except Exception:  # pragma: no cover - optional dependency missing
        return "missing"


def calibrate_aca_iterations(evaluate: Callable, budget: int, pilot_seeds=ACA_PILOT_SEEDS) -> dict:
    """Iterations I for which every pilot run of the ACA needs at least ``budget`` evaluations.

    The ACA asks for at most 20 candidates per iteration but often fewer (known values are not
    asked again, ants may quit), so I = ceil((budget - 20) / 20) would leave budget unused. From
    that lower bound, I is raised by secant steps on the pilot runs' evaluation counts until
    every pilot run (seeds disjoint from the compared ones) reaches the budget. The compared
    runs use this I and stop at the budget.
    """
    n_ants = ACAOptions().n_ants
    iterations = max(1, math.ceil((budget - n_ants) / n_ants))
    spent, rounds = 0, []
    for _ in range(30):
        used = []
        for seed in pilot_seeds:
            counter = Budget(evaluate, budget)
            run_aca(counter, seed, iterations)
            used.append(counter.used)
            spent += counter.used
        rounds.append({"iterations": iterations, "evaluations": used})
        low = min(used)
        if low >= budget:
            break
        per_iteration = max((low - n_ants) / iterations, 1.0)
        iterations = max(iterations + 1, math.ceil(iterations + (budget - low) / per_iteration))
    return {"iterations": iterations, "pilot_seeds": list(pilot_seeds), "pilot_evaluations": spent,
            "rounds": rounds}


# -- summary and outputs --------------------------------------------------------------------------
def summarise(runs: list[dict], d_star: float) -> list[dict]:
    out = []
    for name in dict.fromkeys(r["optimizer"] for r in runs):
        for budget in sorted({r["budget"] for r in runs if r["optimizer"] == name}):
            members = [r for r in runs if r["optimizer"] == name and r["budget"] == budget]
            values = np.array([r["best_value"] for r in members], dtype=float)
            q25, median, q75 = np.percentile(values, [25, 50, 75])
            gap = lambda v: 100.0 * (v - d_star) / d_star  # noqa: E731
            out.append({"optimizer": name, "budget": budget, "runs": len(members),
                        "median": float(median), "q25": float(q25), "q75": float(q75),
                        "min": float(values.min()), "max": float(values.max()),
                        "median_gap_percent": gap(median), "q25_gap_percent": gap(q25), "q75_gap_percent": gap(q75),
                        "median_evaluations": float(np.median([r["evaluations"] for r in members]))})
    return out


def aca_against_best_baseline(runs: list[dict], summary: list[dict]) -> list[dict]:
    """Per budget: the baseline with the lowest median best value, and a two-sided Mann-Whitney U
    test of the ACA's best values against it (seeds are independent between optimisers)."""
    from scipy import stats

    out = []
    for budget in sorted({s["budget"] for s in summary}):
        rows = {s["optimizer"]: s for s in summary if s["budget"] == budget}
        baselines = [n for n in rows if n != "aca"]
        if "aca" not in rows or not baselines:
            continue
        best = min(baselines, key=lambda n: (rows[n]["median"], rows[n]["q75"]))
        a = [r["best_value"] for r in runs if r["optimizer"] == "aca" and r["budget"] == budget]
        b = [r["best_value"] for r in runs if r["optimizer"] == best and r["budget"] == budget]
        test = stats.mannwhitneyu(a, b, alternative="two-sided")
        out.append({"budget": budget, "best_baseline": best,
                    "aca_median_gap_percent": rows["aca"]["median_gap_percent"],
                    "baseline_median_gap_percent": rows[best]["median_gap_percent"],
                    "mann_whitney_u": float(test.statistic), "mann_whitney_p": float(test.pvalue),
                    "probability_aca_lower": float(1.0 - test.statistic / (len(a) * len(b))),
                    "aca_rank_by_median": 1 + sorted(rows, key=lambda n: rows[n]["median"]).index("aca")})
    return out


def _gap_text(percent: float) -> str:
    return f"{percent:.3g}"


def shown(objective: str) -> tuple[float, str, int]:
    """(factor from SI, unit, decimals) the comparison shows the objective in: mm or N."""
    factor, unit, _ = report.scaled(objective, 1.0)
    return factor, unit, {"mm": 5, "N": 3}.get(unit, 6)


def _speeds_text(settings: dict) -> str:
    speeds = settings.get("speeds_rad_s") or []
    if len(speeds) > 1:
        return f", worst case over {', '.join(f'{w:g}' for w in speeds)} rad/s"
    return f" at {speeds[0]:g} rad/s" if speeds else ""


def markdown(results: dict) -> str:
    ref = results["reference"]
    d_star = ref["D_star"]
    settings = results["settings"]
    objective = settings.get("objective", ref.get("objective"))
    factor, unit, decimals = shown(objective)
    budgets = settings["budgets"]
    rows = {(s["optimizer"], s["budget"]): s for s in results["summary"]}
    names = [n for n in OPTIMIZERS if any(k[0] == n for k in rows)]
    lines = [
        "# Optimiser comparison on EngineMount.fmu",
        "",
        f"Objective: {objective}{_speeds_text(settings)}. Best value after a budget of evaluations, over "
        f"{len(settings['seeds'])} seeds per optimiser and budget: median [interquartile range] in {unit}, and the "
        f"gap to the global optimum D* = {factor * d_star:.{decimals + 1}f} {unit} in % of D* (median [IQR]). "
        f"Unbalanced engine: {factor * ref['unbalanced']:.{decimals + 1}f} {unit}, so the best possible reduction is "
        f"{ref['reduction_vs_unbalanced_percent']:.2f} %.",
        "",
        "| optimiser | " + " | ".join(f"{b} evaluations" for b in budgets) + " |",
        "| --- | " + " | ".join("---" for _ in budgets) + " |",
    ]
    for name in names:
        cells = []
        for b in budgets:
            s = rows.get((name, b))
            cells.append("–" if s is None else
                         f"{factor * s['median']:.{decimals}f} [{factor * s['q25']:.{decimals}f}, "
                         f"{factor * s['q75']:.{decimals}f}]")
        lines.append(f"| {LABELS[name]} | " + " | ".join(cells) + " |")
    lines += ["", "Gap to D* [% of D*], median [IQR]:", "",
              "| optimiser | " + " | ".join(f"{b}" for b in budgets) + " |",
              "| --- | " + " | ".join("---" for _ in budgets) + " |"]
    for name in names:
        cells = []
        for b in budgets:
            s = rows.get((name, b))
            cells.append("–" if s is None else
                         f"{_gap_text(s['median_gap_percent'])} [{_gap_text(s['q25_gap_percent'])}, "
                         f"{_gap_text(s['q75_gap_percent'])}]")
        lines.append(f"| {LABELS[name]} | " + " | ".join(cells) + " |")
    if results.get("aca_vs_best_baseline"):
        lines += ["", "ACA against the best baseline (lowest median) at each budget; two-sided Mann-Whitney U "
                  "over the seeds:", "",
                  "| budget | ACA gap [%] | best baseline | its gap [%] | P(ACA lower) | p | ACA rank of "
                  f"{len(names)} |", "| --- | --- | --- | --- | --- | --- | --- |"]
        for c in results["aca_vs_best_baseline"]:
            lines.append(f"| {c['budget']} | {_gap_text(c['aca_median_gap_percent'])} | {LABELS[c['best_baseline']]} | "
                         f"{_gap_text(c['baseline_median_gap_percent'])} | {c['probability_aca_lower']:.2f} | "
                         f"{c['mann_whitney_p']:.3g} | {c['aca_rank_by_median']} |")
    if "aca" in names:
        used = []
        for b in budgets:
            e = [r["evaluations"] for r in results["runs"] if r["optimizer"] == "aca" and r["budget"] == b]
            used.append(f"{b}: {int(np.median(e))} ({min(e)}–{max(e)})")
        lines += ["", "Evaluations the ACA used, median (range); it stops at the budget or when its iterations "
                  "are done: " + ", ".join(used) + ". Every baseline uses its whole budget."]
    solves = ref["local_solves"]
    lines += [
        "",
        "## Reference optimum D*",
        "",
        f"- D* = {d_star!r} {report.unit_of(objective)}; certified dual lower bound "
        f"{ref['D_star_lower_bound']!r} {report.unit_of(objective)} (gap {ref['certified_gap_relative']:.2g} of D*).",
        f"- {solves['starts']} SLSQP solves from random designs agree within {solves['relative_spread']:.2g} of D* "
        f"(required: {solves['agreement_tolerance_relative']:g}).",
        f"- The optimal design evaluates to {ref['design_value_fmu']!r} {report.unit_of(objective)} on the FMU.",
        f"- c* = (a0, b0, a1, b1) = ({ref['coefficients']['a0_kg']:.6f} kg, {ref['coefficients']['b0_kg']:.6f} kg, "
        f"{ref['coefficients']['a1_kg_m']:.6f} kg m, {ref['coefficients']['b1_kg_m']:.6f} kg m); one optimal design: "
        f"m = {', '.join(f'{m:.4f}' for m in ref['design']['balancer_mass'])} kg, "
        f"Δ = {', '.join(f'{a:.2f}' for a in ref['design']['balancer_lead_angle'])} deg.",
    ]
    if results["below_reference"]:
        lines += ["", f"**{len(results['below_reference'])} run(s) reported a value below D*: see comparison.json.**"]
    iters = results["aca_iterations"]
    lines += ["", "ACA iterations per budget (all pilot runs reach the budget): "
              + ", ".join(f"{b}: {iters[str(b)]['iterations']}" for b in budgets if str(b) in iters) + "."]
    return "\n".join(lines) + "\n"


def best_after(trace: list, evaluations: np.ndarray) -> np.ndarray:
    """Best-so-far value after each number of ``evaluations`` (NaN before the first)."""
    if not trace:
        return np.full(len(evaluations), np.nan)
    at = np.array([t[0] for t in trace])
    best = np.array([t[1] for t in trace])
    index = np.searchsorted(at, evaluations, side="right") - 1
    return np.where(index >= 0, best[np.maximum(index, 0)], np.nan)


def figure(results: dict) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d_star = results["reference"]["D_star"]
    objective = results["settings"]["objective"]
    factor, unit, decimals = shown(objective)
    budget = max(results["settings"]["budgets"])
    grid = np.unique(np.round(np.geomspace(1, budget, 400)).astype(int))
    fig, (left, right) = plt.subplots(1, 2, figsize=(12, 4.8))
    for name in OPTIMIZERS:
        runs = [r for r in results["runs"] if r["optimizer"] == name and r["budget"] == budget]
        if not runs:
            continue
        curves = np.array([best_after(r["trace"], grid) for r in runs])
        with np.errstate(all="ignore"):
            q25, median, q75 = np.nanpercentile(curves, [25, 50, 75], axis=0)
        line, = left.plot(grid, factor * median, label=LABELS[name])
        left.fill_between(grid, factor * q25, factor * q75, color=line.get_color(), alpha=0.2)
        gap = lambda v: 100.0 * (v - d_star) / d_star  # noqa: E731
        right.plot(grid, gap(median), color=line.get_color(), label=LABELS[name])
        right.fill_between(grid, gap(q25), gap(q75), color=line.get_color(), alpha=0.2)
    left.axhline(factor * d_star, color="k", ls="--", lw=1, label=f"D* = {factor * d_star:.{decimals}f} {unit}")
    left.set_xscale("log")
    left.set_xlabel("evaluations")
    left.set_ylabel(f"best {objective}{_speeds_text(results['settings'])} [{unit}]", fontsize=8)
    left.set_title(f"best so far (runs with budget {budget}): median, IQR band")
    left.legend(fontsize=8)
    right.set_xscale("log")
    right.set_yscale("log")
    right.set_xlabel("evaluations")
    right.set_ylabel("gap to D* [% of D*]")
    right.set_title("gap to the global optimum D* (D* itself: 0)")
    right.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=120)
    plt.close(fig)
    return buffer.getvalue()


# -- the command -----------------------------------------------------------------------------------
RUNNERS = {"differential_evolution": run_differential_evolution, "cma_es": run_cma_es,
           "nelder_mead": run_nelder_mead, "random_search": run_random_search}


def run_comparison(evaluate: Callable, budgets, seeds, optimizers=OPTIMIZERS,
                   progress: Callable[[str], None] | None = None, penalty: float = 1.0) -> tuple[list[dict], dict]:
    """Every (optimiser, seed, budget) run; returns the run records and the ACA calibration.
    ``penalty``: the value a baseline is told for a failed evaluation."""
    calibration = {}
    if "aca" in optimizers:
        for budget in budgets:
            calibration[str(budget)] = calibrate_aca_iterations(evaluate, budget)
    runs = []
    for name in optimizers:
        for budget in budgets:
            for seed in seeds:
                counter = Budget(evaluate, budget, penalty)
                started = time.perf_counter()
                if name == "aca":
                    info = run_aca(counter, seed, calibration[str(budget)]["iterations"])
                else:
                    info = RUNNERS[name](counter, seed)
                runs.append({"optimizer": name, "seed": int(seed), "budget": int(budget),
                             "best_value": counter.best if math.isfinite(counter.best) else None,
                             "best_design": None if counter.best_x is None else design_record(counter.best_x),
                             "evaluations": counter.used, "failed_evaluations": counter.failed,
                             "stop": info.pop("stop"), "info": info,
                             "seconds": time.perf_counter() - started, "trace": counter.trace})
                if progress is not None:
                    progress(name)
    return runs, calibration


def register(subparsers) -> None:
    """Add the ``compare`` and ``significance`` subcommands to the CLI's subparsers."""
    from .command_line import DEFAULT_FMU, _assignment, _positive_int, add_objective_options

    parser = subparsers.add_parser("compare", help="the paper's ACA against DE, CMA-ES, Nelder-Mead and random "
                                   "search at equal evaluation budgets, with the certified optimum D*")
    parser.add_argument("--fmu", type=Path, default=DEFAULT_FMU,
                        help=f"the FMU to optimise (default {DEFAULT_FMU}; built with build_fmu.py if missing)")
    parser.add_argument("--out", type=Path, help="output directory (comparison.json, comparison.md, comparison.png)")
    parser.add_argument("--budgets", type=_positive_int, nargs="+", default=list(DEFAULT_BUDGETS),
                        help="evaluation budgets (default 200 500 1000 5000)")
    parser.add_argument("--seeds", type=_positive_int, default=DEFAULT_SEEDS,
                        help=f"seeds per optimiser and budget (default {DEFAULT_SEEDS})")
    parser.add_argument("--seed", type=int, default=0, help="first seed; seeds are SEED .. SEED+SEEDS-1 (default 0)")
    parser.add_argument("--optimizers", nargs="+", choices=OPTIMIZERS, default=list(OPTIMIZERS),
                        help="which optimisers (default all)")
    parser.add_argument("--workers", type=_positive_int, default=1,
                        help="worker processes evaluating candidates (default 1)")
    parser.add_argument("--set", dest="fixed", action="append", type=_assignment, default=[], metavar="NAME=VALUE",
                        help="set an FMU parameter (or the start value of omega) for every evaluation; repeatable")
    parser.add_argument("--reference-starts", type=_positive_int, default=50,
                        help="independent local solves for D* (default 50)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_objective_options(parser)
    parser.set_defaults(func=main)

    sig = subparsers.add_parser("significance", help="Kruskal-Wallis and Mann-Whitney tests over a study's "
                                "crossover x mutation combinations (final best D of each run)")
    sig.add_argument("--study", type=Path, required=True, help="directory of a complete study (its results.json)")
    sig.add_argument("--out", type=Path, required=True, help="output directory (significance.json, significance.md)")
    sig.add_argument("--alpha", type=float, default=0.05, help="significance level (default 0.05)")
    sig.set_defaults(func=significance_main)


def _prepare(out: Path | None, name: str):
    from .command_line import UsageError, writable_directory

    if out is None:
        raise UsageError(f"--out DIR is required (where {name} goes)")
    return writable_directory(out, refuse=name, why=f"{name}; choose another directory")


def main(args) -> int:
    """The ``compare`` subcommand (``args`` from the parser built by :func:`register`)."""
    from .command_line import report_errors

    return report_errors("compare", _compare, args, "nothing was written")


def _compare(args) -> int:
    from .command_line import UsageError, fixed_parameters, objective_for, resolve_fmu, speeds_for
    from .fmu_runner import FMUError, ModelInterface
    from .reduced import reduced_problem, solve_reference

    started = time.perf_counter()
    out = _prepare(args.out, "comparison.json")
    budgets = sorted(set(args.budgets))
    seeds = list(range(args.seed, args.seed + args.seeds))
    optimizers = [n for n in OPTIMIZERS if n in args.optimizers]
    fmu = resolve_fmu(args.fmu)
    try:
        interface = ModelInterface.read(fmu)
    except FMUError as error:
        raise UsageError(str(error)) from None
    fixed = fixed_parameters(interface, args.fixed)
    objective = objective_for(args, interface)
    speeds, horizons = speeds_for(args.omega, None, fixed, interface)
    if not all(math.isfinite(w) and w > 0 for w in speeds):
        raise UsageError(f"--set omega={speeds[0]}: the start speed must be > 0 rad/s")
    try:
        problem = reduced_problem({k: v for k, v in fixed.items() if k != "omega"}, objective=objective,
                                  speeds=speeds)
    except Exception as error:  # a parameter the model rejects
        raise UsageError(f"the model rejects these settings: {error}") from None
    print(f"reference optimum: {args.reference_starts} local solves, dual bound, grid checks ...", file=sys.stderr)
    reference = solve_reference(problem, starts=args.reference_starts)
    settings = EvaluationSettings(str(fmu), horizons[0], fixed, objective=objective, speeds=speeds,
                                  horizons=horizons)
    total = len(optimizers) * len(budgets) * len(seeds)
    bar = None
    if not args.no_progress:
        from tqdm import tqdm

        bar = tqdm(total=total, unit="run", dynamic_ncols=True, file=sys.stderr)
    with LocalEvaluator(settings, workers=args.workers) as evaluator:
        check = evaluator.evaluate(np.vstack([reference.design, UNBALANCED]))
        if check.errors[0] is not None or check.errors[1] is not None:
            raise UsageError(f"the FMU rejects these settings: {check.errors[0] or check.errors[1]}")
        design_fmu, unbalanced_fmu = (float(v) for v in check.values)
        if not abs(design_fmu - reference.value) <= VALUE_TOLERANCE * reference.value:
            raise UsageError(f"the FMU gives {design_fmu!r} for the reduced model's optimal design, not "
                             f"D* = {reference.value!r}: the FMU is not the model the reference was computed for")
        penalty = FAILED_PENALTY_FACTOR * unbalanced_fmu

        def progress(name):
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(name)

        try:
            runs, calibration = run_comparison(evaluator.evaluate, budgets, seeds, optimizers, progress, penalty)
        finally:
            if bar is not None:
                bar.close()
    d_star = reference.value
    for r in runs:
        r["gap_percent"] = 100.0 * (r["best_value"] - d_star) / d_star
    below = [{"optimizer": r["optimizer"], "seed": r["seed"], "budget": r["budget"], "best_value": r["best_value"]}
             for r in runs if r["best_value"] < d_star * (1.0 - VALUE_TOLERANCE)]
    results = {
        "schema": SCHEMA, "status": "complete",
        "settings": {"fmu": str(fmu), "fmu_sha256": file_sha256(fmu), "objective": objective,
                     "unit": report.unit_of(objective), "speeds_rad_s": list(speeds), "horizons_s": list(horizons),
                     "fixed_parameters": fixed, "budgets": budgets, "seeds": seeds,
                     "lower": LOWER.tolist(), "upper": UPPER.tolist(), "periodic": PERIODIC.tolist(),
                     "value_tolerance_relative": VALUE_TOLERANCE, "failed_penalty": penalty,
                     "workers": args.workers, "optimizers": {n: optimizer_settings()[n] for n in optimizers},
                     "versions": {"scipy": _version("scipy"), "numpy": np.__version__, "cma": _version("cma")}},
        "reference": {**reference.to_dict(), "design_value_fmu": design_fmu, "unbalanced_fmu": unbalanced_fmu},
        "aca_iterations": calibration,
        "summary": summarise(runs, d_star),
        "below_reference": below,
        "runs": runs,
    }
    results["aca_vs_best_baseline"] = aca_against_best_baseline(runs, results["summary"])
    results["wall_time_s"] = time.perf_counter() - started
    results["command"] = sys.argv
    results["machine"] = {"platform": platform.platform(), "cpus": os.cpu_count(), "python": sys.version}
    atomic_write_bytes(out / "comparison.png", figure(results))
    atomic_write_text(out / "comparison.md", markdown(results))
    atomic_write_text(out / "comparison.json", json.dumps(results, indent=1, allow_nan=False) + "\n")
    print(markdown(results))
    if below:
        print(f"engine-mount compare: {len(below)} run(s) below D*: see comparison.json", file=sys.stderr)
    print(f"Results in {out}/: comparison.json, comparison.md, comparison.png "
          f"({results['wall_time_s']:.0f} s)")
    return 0


# -- significance of the paper's crossover x mutation study ----------------------------------------
def holm(pvalues: list[float]) -> list[float]:
    """Holm-Bonferroni adjusted p-values (same order as given)."""
    order = np.argsort(pvalues)
    m = len(pvalues)
    adjusted = np.empty(m)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * pvalues[i]))
        adjusted[i] = running
    return adjusted.tolist()


def study_objective(results: dict) -> str:
    """The objective a study's results.json was optimised for (schema 1 knew only the literal one)."""
    return results["settings"].get("objective", "peak_mount_displacement")


def significance(results: dict, alpha: float = 0.05, d_star: float | None = None) -> dict:
    """Tests over a study's combinations on the final best objective value D of each run.

    Kruskal-Wallis across all combinations; the best combination (lowest median) against each
    other one with two-sided Mann-Whitney U tests (Holm-adjusted over the comparisons). The
    study uses common random numbers (run r starts from the same colony in every combination),
    so the paired counterparts are given as well: Friedman across combinations (blocks = runs)
    and Wilcoxon signed-rank tests of the best against each other one.
    """
    from scipy import stats

    if results.get("status") != "complete":
        raise ValueError("the study is not complete")
    grid = [tuple(p) for p in results["settings"]["grid"]]
    objective = study_objective(results)
    by_combo = {}
    for pc, pm in grid:
        members = sorted((r for r in results["runs"] if (r["crossover"], r["mutation"]) == (pc, pm)),
                         key=lambda r: r["run"])
        by_combo[(pc, pm)] = (np.array([r["best"][objective] for r in members]),
                              [r["seed"] for r in members])
    combos = []
    for (pc, pm), (values, seeds) in by_combo.items():
        q25, median, q75 = np.percentile(values, [25, 50, 75])
        entry = {"crossover": pc, "mutation": pm, "runs": int(values.size), "median": float(median),
                 "q25": float(q25), "q75": float(q75), "mean": float(values.mean()), "min": float(values.min()),
                 "max": float(values.max())}
        if d_star is not None:
            entry["median_gap_percent"] = 100.0 * (median - d_star) / d_star
        combos.append(entry)
    ranked = sorted(combos, key=lambda c: (c["median"], c["mean"]))
    for rank, c in enumerate(ranked, 1):
        c["rank_by_median"] = rank
    best = ranked[0]
    best_key = (best["crossover"], best["mutation"])
    samples = [by_combo[k][0] for k in by_combo]
    kruskal = stats.kruskal(*samples)
    seeds_equal = all(by_combo[k][1] == by_combo[best_key][1] for k in by_combo)
    friedman = stats.friedmanchisquare(*samples) if seeds_equal and len(samples) >= 3 else None
    pairs = []
    for key in by_combo:
        if key == best_key:
            continue
        a, b = by_combo[best_key][0], by_combo[key][0]
        mwu = stats.mannwhitneyu(a, b, alternative="two-sided")
        pair = {"crossover": key[0], "mutation": key[1], "mann_whitney_u": float(mwu.statistic),
                "mann_whitney_p": float(mwu.pvalue),
                # U is the best's count of pairs (best > other) + ties / 2, so this is P(best < other)
                # + P(tie) / 2 for a random run of each
                "probability_best_lower": float(1.0 - mwu.statistic / (a.size * b.size)),
                "median_difference": float(np.median(b) - np.median(a))}
        if seeds_equal:
            differences = b - a
            if np.any(differences != 0):
                wilcoxon = stats.wilcoxon(a, b, alternative="two-sided")
                pair.update(wilcoxon_statistic=float(wilcoxon.statistic), wilcoxon_p=float(wilcoxon.pvalue))
            else:
                pair.update(wilcoxon_statistic=None, wilcoxon_p=1.0)
        pairs.append(pair)
    for key, adjusted in zip(("mann_whitney_p", "wilcoxon_p"), ("mann_whitney_p_holm", "wilcoxon_p_holm")):
        if pairs and all(key in p for p in pairs):
            for p, value in zip(pairs, holm([p[key] for p in pairs])):
                p[adjusted] = value
    paper = next((c for c in combos if (c["crossover"], c["mutation"]) == (0.6, 0.05)), None)
    paper_pair = next((p for p in pairs if (p["crossover"], p["mutation"]) == (0.6, 0.05)), None)
    return {
        "schema": SIGNIFICANCE_SCHEMA,
        "objective": objective,
        "alpha": alpha,
        "study_settings": results["settings"],
        "D_star": d_star,
        "combinations": combos,
        "best_by_median": {"crossover": best["crossover"], "mutation": best["mutation"]},
        "kruskal_wallis": {"H": float(kruskal.statistic), "p": float(kruskal.pvalue),
                           "significant": bool(kruskal.pvalue < alpha)},
        "friedman": None if friedman is None else {"chi2": float(friedman.statistic), "p": float(friedman.pvalue),
                                                   "significant": bool(friedman.pvalue < alpha)},
        "best_vs_others": pairs,
        "paper_choice": {"crossover": 0.6, "mutation": 0.05, "in_study": paper is not None,
                         "rank_by_median": None if paper is None else paper["rank_by_median"],
                         "is_best_by_median": paper is not None and best_key == (0.6, 0.05),
                         "vs_best": paper_pair},
    }


def significance_markdown(report: dict) -> str:
    d_star = report["D_star"]
    objective = report.get("objective", "peak_mount_displacement")
    factor, unit, decimals = shown(objective)
    lines = ["# Crossover x mutation: significance over runs", "",
             f"Final best D = {objective}{_speeds_text(report['study_settings'])} of each run "
             f"({report['study_settings']['iterations']} iterations, "
             f"{report['combinations'][0]['runs']} runs per combination, common random numbers)."]
    if d_star is not None:
        lines.append(f"Gap in % of D* = {factor * d_star:.{decimals + 1}f} {unit}.")
    lines += ["", f"| rank | Pc | Pm | median [{unit}] | IQR [{unit}] | mean [{unit}] | gap to D* [%] |",
              "| --- | --- | --- | --- | --- | --- | --- |"]
    for c in sorted(report["combinations"], key=lambda c: c["rank_by_median"]):
        gap = f"{c['median_gap_percent']:.3g}" if "median_gap_percent" in c else "–"
        lines.append(f"| {c['rank_by_median']} | {c['crossover']:g} | {c['mutation']:g} | "
                     f"{factor * c['median']:.{decimals}f} | {factor * c['q25']:.{decimals}f} – "
                     f"{factor * c['q75']:.{decimals}f} | {factor * c['mean']:.{decimals}f} | {gap} |")
    kw = report["kruskal_wallis"]
    lines += ["", f"Kruskal-Wallis across the {len(report['combinations'])} combinations: H = {kw['H']:.3f}, "
              f"p = {kw['p']:.3g}."]
    if report["friedman"] is not None:
        fr = report["friedman"]
        lines.append(f"Friedman (paired by run/seed): chi2 = {fr['chi2']:.3f}, p = {fr['p']:.3g}.")
    b = report["best_by_median"]
    lines += ["", f"Best by median: Pc {b['crossover']:g}, Pm {b['mutation']:g}; against each other combination "
              "(two-sided; Holm-adjusted over the comparisons):", "",
              "| Pc | Pm | Mann-Whitney U | p | p (Holm) | P(best lower) | Wilcoxon p | p (Holm) |",
              "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for p in report["best_vs_others"]:
        lines.append(f"| {p['crossover']:g} | {p['mutation']:g} | {p['mann_whitney_u']:.0f} | "
                     f"{p['mann_whitney_p']:.3g} | "
                     f"{p.get('mann_whitney_p_holm', float('nan')):.3g} | {p['probability_best_lower']:.2f} | "
                     f"{p.get('wilcoxon_p', float('nan')):.3g} | {p.get('wilcoxon_p_holm', float('nan')):.3g} |")
    return "\n".join(lines) + "\n"


def significance_main(args) -> int:
    from .command_line import report_errors

    return report_errors("significance", _significance, args, "nothing was written")


def _significance(args) -> int:
    from .command_line import UsageError
    from .reduced import reduced_problem, solve_reference

    path = args.study / "results.json"
    try:
        results = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as error:
        raise UsageError(f"--study {str(args.study)!r}: cannot read results.json: {error}") from None
    if results.get("status") != "complete":
        raise UsageError(f"--study {str(args.study)!r}: the study is not complete (continue it with --resume)")
    out = _prepare(args.out, "significance.json")
    settings = results["settings"]
    fixed = dict(settings.get("fixed_parameters") or {})
    speeds = settings.get("speeds_rad_s") or None
    horizons = settings.get("horizons_s") or settings.get("horizon_s")
    problem = reduced_problem(fixed, horizons, objective=study_objective(results), speeds=speeds)
    d_star = solve_reference(problem, starts=20, grid=False).value
    report = significance(results, args.alpha, d_star)
    report["study"] = str(args.study)
    atomic_write_text(out / "significance.json", json.dumps(report, indent=1, allow_nan=False) + "\n")
    atomic_write_text(out / "significance.md", significance_markdown(report))
    print(significance_markdown(report))
    return 0


def build_parser() -> argparse.ArgumentParser:
    """A stand-alone parser (``python -m optimize.compare``) with the same subcommands."""
    parser = argparse.ArgumentParser(prog="python -m optimize.compare")
    register(parser.add_subparsers(dest="command", required=True))
    return parser


if __name__ == "__main__":
    arguments = build_parser().parse_args()
    sys.exit(arguments.func(arguments))
