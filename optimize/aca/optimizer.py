"""The ask/tell Ant Colony Optimizer (paper, section 3): it never calls the objective.

With ``ACAOptions.polish_evaluations > 0`` a run ends with a pattern search from its best
solution (:mod:`.pattern_search`), asked and told through the same interface."""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .interface import AskTellOptimizer, status_of
from .operators import (
    crossover_replace,
    initial_population,
    local_search_moves,
    nonuniform_mutation,
    trail_diffusion,
    update_age_pheromone,
)
from .options import ACAOptions, _is_int
from .pattern_search import PatternSearch
from .result import OptimizeResult
from .state import from_state_dict, state_dict


def _as_bounds(lower: Sequence[float], upper: Sequence[float],
               periodic: Sequence[bool] | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    lo = np.asarray(lower, dtype=float)
    up = np.asarray(upper, dtype=float)
    if lo.ndim != 1 or up.ndim != 1 or lo.size == 0:
        raise ValueError(f"bounds: lower and upper must be non-empty 1-D sequences, "
                         f"got shapes {lo.shape} and {up.shape}")
    if lo.shape != up.shape:
        raise ValueError(f"bounds: lower (length {lo.size}) and upper (length {up.size}) "
                         f"differ in length")
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(up))):
        raise ValueError(f"bounds must be finite: lower={lo.tolist()}, upper={up.tolist()}")
    bad = np.flatnonzero(~(lo < up))
    if bad.size:
        j = int(bad[0])
        raise ValueError(f"bounds: lower[{j}] = {float(lo[j])!r} must be < "
                         f"upper[{j}] = {float(up[j])!r}")
    if periodic is None:
        return lo.copy(), up.copy(), np.zeros(lo.size, dtype=bool)
    per = np.asarray(periodic)
    if per.shape != lo.shape or not (per.dtype == bool or np.all(np.isin(per, (0, 1)))):
        raise ValueError(f"periodic must be a bool mask of length {lo.size}, "
                         f"got {per.tolist()!r}")
    return lo.copy(), up.copy(), per.astype(bool)


class AntColonyOptimizer(AskTellOptimizer):
    """Ask/tell ACA (paper section 3). See module docstring and docs/optimization.md."""

    def __init__(self, lower: Sequence[float], upper: Sequence[float],
                 periodic: Sequence[bool] | None = None,
                 options: ACAOptions | None = None, seed: int | None = 0) -> None:
        self.lower, self.upper, self.periodic = _as_bounds(lower, upper, periodic)
        if options is None:
            options = ACAOptions()
        if not isinstance(options, ACAOptions):
            raise TypeError(f"options must be an ACAOptions, got {type(options).__name__}")
        self.options = options
        if seed is not None and not _is_int(seed):
            raise ValueError(f"seed = {seed!r} is invalid: must be an integer or None")
        self.seed = seed
        self.rng = np.random.Generator(np.random.PCG64(seed))
        n, d = options.n_ants, self.lower.size
        self.dim = d
        self.X = np.full((n, d), np.nan)        # population, sorted once complete
        self.values = np.full(n, np.nan)
        self.age = np.full(n, options.initial_age, dtype=int)
        self.pheromone = np.full(n, float(options.initial_pheromone))
        self.nit = 0
        self.nfev = 0
        self.n_failed = 0
        self.history: list[float] = []
        self._phase = "init"          # "init" until the initial population is complete, then "run"
        self._init_todo = np.arange(n)  # slots of the initial population still without a value
        self._init_round = 0
        self._pending: dict | None = None  # what the last ask produced, until tell
        self.polish: PatternSearch | None = None  # made by the first ask after the iterations

    # ---------------------------------------------------------------- status
    def stop(self) -> dict[str, int]:
        """The reasons to stop, as pycma's ``es.stop()`` gives them: empty (falsy) while the run
        goes on, ``{"iterations": n}`` once its n iterations are done (initial population =
        iteration 0) and, with a polish, its own reason beside that once it has stopped too."""
        if not (self._phase == "run" and self._pending is None and self.nit >= self.options.iterations):
            return {}
        if self.options.polish_evaluations == 0:
            return {"iterations": self.options.iterations}
        reason = self.polish.stop() if self.polish is not None else {}
        return {"iterations": self.options.iterations, **reason} if reason else {}

    @property
    def polishing(self) -> bool:
        """True once the iterations are done and the polish goes on."""
        return self._phase == "run" and self.nit >= self.options.iterations and not self.stop()

    @property
    def initialized(self) -> bool:
        return self._phase == "run"

    # ------------------------------------------------------------------ ask
    def ask(self) -> np.ndarray:
        """Candidates to evaluate now, shape (k, d). May be (0, d): still call tell."""
        if self._pending is not None:
            raise RuntimeError("ask() called twice without tell(): ask and tell must alternate")
        if self.stop():
            raise RuntimeError(f"the optimizer has stopped after {self.nit} iterations; "
                               f"nothing more to ask")
        if self._phase == "init":
            slots = self._init_todo
            X = initial_population(self.rng, self.lower, self.upper, slots.size)
            self._pending = {"kind": "init", "X": X, "slots": slots}
            return X.copy()
        if self.nit >= self.options.iterations:
            self._pending = {"kind": "polish", "X": self._polish_search().ask()}
            return self._pending["X"].copy()
        self._pending = self._ask_iteration()
        return self._pending["X"].copy()

    def _polish_search(self) -> PatternSearch:
        if self.polish is None:  # its generator is seeded from this run's: the run stays one seed
            o = self.options
            self.polish = PatternSearch(self.lower, self.upper, self.periodic, self.X[0], self.values[0],
                                        int(o.polish_evaluations), o.polish_step, o.polish_min_step,
                                        rng=np.random.Generator(np.random.PCG64(int(self.rng.integers(2**63)))))
        return self.polish

    def _ask_iteration(self) -> dict:
        o = self.options
        ns, nw, nd = o.n_superior, o.n_walk, o.n_diffusion
        t = self.nit + 1
        T = t / o.iterations
        sup_X, sup_v = self.X[:ns], self.values[:ns]
        walk_old = self.X[ns:ns + nw]

        # 3.2 global search -------------------------------------------------
        walk_X, source = crossover_replace(self.rng, walk_old, sup_X, o.crossover)
        walk_X, _ = nonuniform_mutation(self.rng, walk_X, self.lower, self.upper,
                                        self.periodic, o.mutation, T, o.mutation_exponent)
        diff_X, parents = trail_diffusion(self.rng, sup_X, nd, self.lower, self.upper,
                                          self.periodic)
        # 3.3 local search ----------------------------------------------------
        search, ls_X = local_search_moves(self.rng, sup_X, self.age[:ns], self.pheromone[:ns],
                                          self.lower, self.upper, self.periodic, o.k1, o.k2)

        # Values already known: a row identical to the solution it came from.
        inf_X = np.vstack([walk_X, diff_X])
        known = np.full(nw + nd, np.nan)
        replaced = source >= 0
        origin_X = np.where(replaced[:, None], sup_X[np.maximum(source, 0)], walk_old)
        origin_v = np.where(replaced, sup_v[np.maximum(source, 0)], self.values[ns:ns + nw])
        same = (walk_X == origin_X).all(axis=1)
        known[:nw][same] = origin_v[same]
        for c in range(nd):  # a child identical to a parent (the first if to both) has its value
            for p in parents[c]:
                if (diff_X[c] == sup_X[p]).all():
                    known[nw + c] = sup_v[p]
                    break
        inf_eval = np.flatnonzero(np.isnan(known))
        sup_eval = np.flatnonzero(search)
        X = np.vstack([inf_X[inf_eval], ls_X[sup_eval]]).reshape(-1, self.dim)
        return {"kind": "iter", "X": X, "inf_X": inf_X, "known": known,
                "inf_eval": inf_eval, "sup_eval": sup_eval}

    # ----------------------------------------------------------------- tell
    def tell(self, X: np.ndarray, values: Sequence[float]) -> None:
        """Report the values of the candidates returned by the last ask (NaN = failed)."""
        if self._pending is None:
            raise RuntimeError("tell() called without a preceding ask(): ask and tell must alternate")
        asked = self._pending["X"]
        Xa = np.asarray(X, dtype=float)
        if Xa.shape != asked.shape or not np.array_equal(Xa, asked):
            raise ValueError(f"tell(): X is not the array returned by the last ask() "
                             f"(expected shape {asked.shape}, got {Xa.shape})")
        v = np.asarray(values, dtype=float)
        if v.ndim != 1 or v.size != asked.shape[0]:
            raise ValueError(f"tell(): values must be a 1-D array of length {asked.shape[0]}, "
                             f"got shape {v.shape}")
        v = v.copy()
        pending, self._pending = self._pending, None
        self.nfev += v.size
        self.n_failed += int(np.count_nonzero(np.isnan(v)))
        if pending["kind"] == "init":
            self._tell_init(pending, v)
        elif pending["kind"] == "polish":
            self.polish.tell(pending["X"], v)
        else:
            self._tell_iteration(pending, v)

    def _tell_init(self, pending: dict, v: np.ndarray) -> None:
        slots = pending["slots"]
        ok = ~np.isnan(v)
        self.X[slots[ok]] = pending["X"][ok]
        self.values[slots[ok]] = v[ok]
        self._init_todo = slots[~ok]
        if self._init_todo.size:
            if self._init_round >= self.options.init_retries:
                raise RuntimeError(
                    f"{self._init_todo.size} initial solution(s) still failed (NaN) after "
                    f"{self.options.init_retries} re-draws (ACAOptions.init_retries)")
            self._init_round += 1
            return
        self._sort()
        self._phase = "run"
        self.history.append(float(self.values[0]))

    def _tell_iteration(self, pending: dict, v: np.ndarray) -> None:
        o = self.options
        ns = o.n_superior
        inf_eval, sup_eval = pending["inf_eval"], pending["sup_eval"]
        n_ie = inf_eval.size
        # inferior solutions (global search): replace unless the evaluation failed
        inf_X = pending["inf_X"]
        inf_v = pending["known"].copy()
        inf_v[inf_eval] = v[:n_ie]
        old_X, old_v = self.X[ns:], self.values[ns:]
        keep = np.isnan(inf_v)  # failed evaluation -> slot keeps its previous solution
        new_X = np.where(keep[:, None], old_X, inf_X)
        new_v = np.where(keep, old_v, inf_v)
        changed = np.any(new_X != old_X, axis=1)
        self.age[ns:] = np.where(changed, o.initial_age, self.age[ns:])
        self.pheromone[ns:] = np.where(changed, o.initial_pheromone, self.pheromone[ns:])
        self.X[ns:], self.values[ns:] = new_X, new_v
        # superior ants that searched (local search)
        if sup_eval.size:
            cand_v = v[n_ie:]
            prev_v = self.values[sup_eval]
            self.age[sup_eval], self.pheromone[sup_eval] = update_age_pheromone(
                prev_v, cand_v, self.age[sup_eval], self.pheromone[sup_eval],
                o.age_min, o.age_max, o.pheromone_min, o.pheromone_max)
            better = cand_v < prev_v  # False for NaN
            acc = sup_eval[better]
            self.X[acc] = pending["X"][n_ie:][better]
            self.values[acc] = cand_v[better]
        self._sort()
        self.nit += 1
        self.history.append(float(self.values[0]))

    def _sort(self) -> None:
        order = np.argsort(self.values, kind="stable")
        self.X = self.X[order]
        self.values = self.values[order]
        self.age = self.age[order]
        self.pheromone = self.pheromone[order]

    # --------------------------------------------------------------- result
    def result(self) -> OptimizeResult:
        """Best solution so far (OptimizeResult: x, fun, nfev, nit, message, success, status and
        stop_reasons (optimize.aca.interface), history, n_failed, population, population_values;
        with a polish also polish_history, the best value after each of its polls, and
        polish_nfev). ``history`` is the best value after each iteration of the ACA, so ``fun`` is
        below ``history[-1]`` where the polish improved it."""
        if self._phase != "run":
            raise RuntimeError("no result yet: the initial population has not been evaluated")
        iterations = self.options.iterations
        x, fun = self.X[0].copy(), float(self.values[0])
        if self.nit < iterations:
            message = f"in progress: {self.nit} of {iterations} iterations done"
        else:
            message = f"maximum number of iterations ({iterations}) reached"
        extra = {}
        if self.polish is not None:
            x, fun = self.polish.best
            stopped = self.polish.stop()
            why = ("its budget" if "polish_evaluations" in stopped else "the step limit" if stopped
                   else "in progress")
            message += (f"; pattern-search polish: {self.polish.nfev} of {self.options.polish_evaluations} "
                        f"evaluations ({why}), {self.values[0]:.6g} -> {fun:.6g}")
            extra = {"polish_history": list(self.polish.history), "polish_nfev": self.polish.nfev}
        stopped = self.stop()
        status = status_of(stopped, fun)
        return OptimizeResult(
            x=x, fun=fun, nfev=self.nfev, nit=self.nit, message=message, success=status == 0, status=status,
            stop_reasons=stopped, history=list(self.history),
            n_failed=self.n_failed,
            population=self.X.copy(), population_values=self.values.copy(), **extra,
        )

    # ---------------------------------------------------------------- state

    def state_dict(self) -> dict:
        """JSON-serialisable snapshot of everything needed to continue (:func:`.state.state_dict`)."""
        return state_dict(self)

    @classmethod
    def from_state_dict(cls, state: dict) -> AntColonyOptimizer:
        """Rebuild an optimizer from :meth:`state_dict` (also after a JSON round trip)."""
        return from_state_dict(state, cls)
