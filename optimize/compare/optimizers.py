"""The optimisers compared at equal budgets, each from its library (nothing re-implemented), and
the strict evaluation budget between them and the evaluator (see :mod:`optimize.compare`)."""
from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ..aca import PAPER_CHOICE, ACAOptions, AntColonyOptimizer
from ..fmu.description import DesignSpace

OPTIMIZERS = ("aca", "differential_evolution", "cma_es", "nelder_mead", "random_search")
ACA_CROSSOVER, ACA_MUTATION = PAPER_CHOICE
ACA_PILOT_SEEDS = (10_000, 10_001, 10_002)   # disjoint from the compared seeds 0..seeds-1 by default
RANDOM_BATCH = 100
CMA_SIGMA0 = 0.3
NM_OPTIONS = {"xatol": 1e-8, "fatol": 1e-12}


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


def _from_unit(u, space: DesignSpace) -> np.ndarray:
    return space.lower + np.clip(np.asarray(u, dtype=float), 0.0, 1.0) * space.span


def run_aca(objective: Budget, seed: int, space: DesignSpace, iterations: int) -> dict:
    options = ACAOptions(crossover=ACA_CROSSOVER, mutation=ACA_MUTATION, iterations=iterations)
    optimizer = AntColonyOptimizer(space.lower, space.upper, space.periodic, options=options, seed=seed)
    stop = "iterations done"
    try:
        optimizer.optimize(objective)
    except BudgetExhausted:
        stop = "budget"
    return {"stop": stop, "iterations": iterations, "iterations_done": optimizer.nit}


def run_differential_evolution(objective: Budget, seed: int, space: DesignSpace) -> dict:
    from scipy.optimize import differential_evolution

    generations = []

    def batch(x):  # vectorized: x is (8, S)
        generations.append(x.shape[1])
        return objective.penalised(objective(np.asarray(x).T))

    stop = "budget"
    try:
        result = differential_evolution(
            batch,
            list(zip(space.lower, space.upper)),
            vectorized=True,
            updating="deferred",
            rng=np.random.default_rng(seed),
            maxiter=10**9,
            polish=False,
            tol=0.0,
            atol=0.0,
        )
        stop = f"scipy: {result.message}"
    except BudgetExhausted:
        pass
    return {"stop": stop, "batches": len(generations)}


def run_cma_es(objective: Budget, seed: int, space: DesignSpace) -> dict:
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
            es = cma.CMAEvolutionStrategy(rng.random(space.lower.size).tolist(), CMA_SIGMA0, options)
            popsizes.append(int(es.popsize))
            while not es.stop():
                unit = es.ask()
                es.tell(unit, objective.penalised(objective(_from_unit(np.array(unit), space))).tolist())
            reasons.append({k: (v if isinstance(v, (int, float, str)) else str(v)) for k, v in es.stop().items()})
            restarts += 1
            popsize = 2 * int(es.popsize)   # IPOP
    except BudgetExhausted:
        pass
    return {"stop": "budget", "restarts": restarts, "popsizes": popsizes, "cma_terminations": reasons}


def run_nelder_mead(objective: Budget, seed: int, space: DesignSpace) -> dict:
    from scipy.optimize import minimize

    rng = np.random.default_rng(seed)
    restarts, messages = 0, []

    def single(u):
        return float(objective.penalised(objective(_from_unit(u, space)[None, :]))[0])

    try:
        while True:
            result = minimize(single, rng.random(space.lower.size), method="Nelder-Mead",
                              bounds=[(0.0, 1.0)] * space.lower.size,
                              options={**NM_OPTIONS, "maxfev": objective.remaining + 1, "maxiter": 10**9})
            messages.append(str(result.message))
            restarts += 1
    except BudgetExhausted:
        pass
    return {"stop": "budget", "restarts": restarts, "local_run_messages": messages}


def run_random_search(objective: Budget, seed: int, space: DesignSpace) -> dict:
    rng = np.random.default_rng(seed)
    try:
        while True:
            objective(space.lower + rng.random((RANDOM_BATCH, space.lower.size)) * space.span)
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
        "cma_es": {"library": "cma", "version": version_of("cma"), "space": "unit cube", "bounds": [0.0, 1.0],
                   "boundary_handler": "BoundTransform", "sigma0": CMA_SIGMA0,
                   "restarts": "IPOP (popsize doubled) from a random x0 when cma terminates"},
        "nelder_mead": {"library": "scipy.optimize.minimize", "method": "Nelder-Mead", "space": "unit cube",
                        **NM_OPTIONS, "restarts": "from uniform random starts until the budget"},
        "random_search": {"library": "numpy", "batch": RANDOM_BATCH},
        "scipy_version": version_of("scipy"), "numpy_version": np.__version__,
    }


def version_of(module: str) -> str:
    try:
        return __import__(module).__version__
    except Exception:  # pragma: no cover - optional dependency missing
        return "missing"


def calibrate_aca_iterations(evaluate: Callable, budget: int, space: DesignSpace, pilot_seeds=ACA_PILOT_SEEDS) -> dict:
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
            run_aca(counter, seed, space, iterations)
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


RUNNERS = {"differential_evolution": run_differential_evolution, "cma_es": run_cma_es,
           "nelder_mead": run_nelder_mead, "random_search": run_random_search}


def run_comparison(evaluate: Callable, space: DesignSpace, budgets, seeds, optimizers=OPTIMIZERS,
                   progress: Callable[[str], None] | None = None, penalty: float = 1.0) -> tuple[list[dict], dict]:
    """Every (optimiser, seed, budget) run; returns the run records and the ACA calibration.
    ``penalty``: the value a baseline is told for a failed evaluation."""
    calibration = {}
    if "aca" in optimizers:
        for budget in budgets:
            calibration[str(budget)] = calibrate_aca_iterations(evaluate, budget, space)
    runs = []
    for name in optimizers:
        for budget in budgets:
            for seed in seeds:
                counter = Budget(evaluate, budget, penalty)
                started = time.perf_counter()
                if name == "aca":
                    info = run_aca(counter, seed, space, calibration[str(budget)]["iterations"])
                else:
                    info = RUNNERS[name](counter, seed, space)
                runs.append({"optimizer": name, "seed": int(seed), "budget": int(budget),
                             "best_value": counter.best if math.isfinite(counter.best) else None,
                             "best_design": None if counter.best_x is None else space.record(counter.best_x),
                             "evaluations": counter.used, "failed_evaluations": counter.failed,
                             "stop": info.pop("stop"), "info": info,
                             "seconds": time.perf_counter() - started, "trace": counter.trace})
                if progress is not None:
                    progress(name)
    return runs, calibration
