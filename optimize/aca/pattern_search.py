"""A local polish for the ACA's best design: an ask/tell pattern search that never calls the objective.

The paper's ACA, at its 50 iterations, stops 3-48 % above the certified optimum of the dynamic
objectives (docs/optimization.md, "Polish"): its local moves change every variable at once by random
fractions of a step of 1-10 % of its range, and rarely land in the narrow valley of a non-smooth
maximum. Like ``scipy.optimize.differential_evolution(polish=True)``,
a run may therefore end with a local method started from its best design. The objectives are
maxima over time and mounts (non-smooth), where a search along the coordinate axes can stall at
a kink whose descent directions lie between the axes. So each poll uses the 2d directions
``±Q``, Q a random orthonormal basis drawn anew for every poll (as OrthoMADS does, Abramson et
al. 2009), in coordinates scaled to each variable's range: the best poll point that improves is
taken and the step doubled (up to ``MAX_STEP``), else the step is halved. Each poll also tries
one step towards the lower corner of the box in the bounded variables (``_toward``): the
bounded variables of the design spaces are magnitudes (disc masses, shaft unbalances) whose
lower bound is "none", the unbalanced design, and an optimum there is then reached as fast as
an interior one (one more evaluation per poll; the lower corner only, since the upper one is
"every disc at its heaviest", never an optimum worth a poll). The search stops when
its evaluation budget is spent or the step falls below ``min_step``.

Every random number comes from the generator given at construction, drawn in :meth:`ask`.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..io import from_jsonable, jsonable
from .interface import AskTellOptimizer, status_of
from .operators import wrap_periodic
from .result import OptimizeResult

MAX_STEP = 0.25      # the largest poll step, as a fraction of each variable's range
EXPANSION = 2.0      # step factor after a poll that improved
CONTRACTION = 0.5    # step factor after a poll that did not


def random_orthonormal_basis(rng: np.random.Generator, d: int) -> np.ndarray:
    """A (d, d) orthogonal matrix drawn from the uniform (Haar) distribution: the Q of a QR
    decomposition of a Gaussian matrix with the signs of R's diagonal taken out."""
    q, r = np.linalg.qr(rng.standard_normal((d, d)))
    return q * np.where(np.diag(r) < 0, -1.0, 1.0)


class PatternSearch(AskTellOptimizer):
    """Ask/tell pattern search from ``x0`` (value ``f0``) within the box ``[lower, upper]``;
    ``periodic`` columns wrap, the others are clipped to the box."""

    def __init__(self, lower: Sequence[float], upper: Sequence[float], periodic: Sequence[bool],
                 x0: Sequence[float], f0: float, budget: int, step: float = 0.05, min_step: float = 1e-6,
                 rng: np.random.Generator | None = None) -> None:
        self.lower, self.upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
        self.periodic = np.asarray(periodic, dtype=bool)
        self.span = self.upper - self.lower
        self.x = np.asarray(x0, dtype=float).copy()
        self.f = float(f0)
        if self.x.shape != self.lower.shape:
            raise ValueError(f"x0 has {self.x.size} values, the box {self.lower.size}")
        if not (isinstance(budget, int) and budget >= 0):
            raise ValueError(f"budget = {budget!r} is invalid: must be an integer >= 0")
        if not (0 < min_step < step <= MAX_STEP):
            raise ValueError(f"steps: need 0 < min_step ({min_step!r}) < step ({step!r}) <= {MAX_STEP}")
        self.budget, self.step, self.min_step = budget, float(step), float(min_step)
        self.rng = rng if rng is not None else np.random.default_rng()
        self.nfev = 0           # evaluations asked for (failed ones count)
        self.polls = 0
        self.history: list[float] = []  # the best value after each poll
        self._pending: np.ndarray | None = None

    def stop(self) -> dict:
        """Empty while the search goes on, else why it stopped."""
        if self._pending is not None:
            return {}
        if self.nfev >= self.budget:
            return {"polish_evaluations": self.budget}
        if self.step < self.min_step:
            return {"polish_step": self.min_step}
        return {}

    def ask(self) -> np.ndarray:
        """The poll points around the current design, (k, d) with k <= 2d + 1 and within the
        budget: the 2d rotated directions, then one towards the box's lower corner in the
        bounded variables."""
        if self._pending is not None:
            raise RuntimeError("ask() called twice without tell(): ask and tell must alternate")
        if self.stop():
            raise RuntimeError(f"the pattern search has stopped ({self.stop()}); nothing more to ask")
        directions = random_orthonormal_basis(self.rng, self.x.size)
        offsets = np.vstack([directions, -directions]) * self.step * self.span
        X = self.x + offsets
        X = wrap_periodic(np.where(self.periodic, X, np.clip(X, self.lower, self.upper)),
                          self.lower, self.upper, self.periodic)
        toward = self._toward(self.lower)
        if toward is not None and not np.all(np.isclose(X, toward, rtol=0.0, atol=1e-12), axis=1).any():
            X = np.vstack([X, toward])
        X = X[np.not_equal(X, self.x).any(axis=1)]  # a step clipped back onto x tells nothing new
        self._pending = X[: self.budget - self.nfev]
        return self._pending.copy()

    def _toward(self, vertex: np.ndarray) -> np.ndarray | None:
        """A poll point a step towards ``vertex`` (the box's lower corner) in the bounded
        (non-periodic) variables, as far as the poll step allows (its largest move, in units of
        each variable's range, is the step; it lands on the corner when that is nearer).

        Random directions clipped at the bounds poll a face of the box poorly, and an optimum
        on the bounds ("no balancer": every magnitude at its lower bound 0) is then approached
        slowly. For the balancer designs the step to the lower corner scales every magnitude
        down at fixed angles, along which the forcing coefficients move linearly to those of no
        balancer: by convexity the objective along it is at most the chord, so when no balancer
        is the optimum, that step descends."""
        bounded = ~self.periodic
        if not bounded.any():
            return None
        move = np.where(bounded, vertex - self.x, 0.0)
        reach = float(np.max(np.abs(move[bounded]) / self.span[bounded]))
        if reach == 0.0:
            return None
        return self.x + min(1.0, self.step / reach) * move

    def tell(self, X: np.ndarray, values: Sequence[float]) -> None:
        """The values of the points of the last ask (NaN = failed)."""
        if self._pending is None:
            raise RuntimeError("tell() called without a preceding ask(): ask and tell must alternate")
        if np.shape(X) != self._pending.shape or not np.array_equal(X, self._pending):
            raise ValueError("tell(): X is not the array returned by the last ask()")
        v = np.asarray(values, dtype=float)
        if v.shape != (len(X),):
            raise ValueError(f"tell(): values must be a 1-D array of length {len(X)}, got shape {v.shape}")
        pending, self._pending = self._pending, None
        self.nfev += len(v)
        self.polls += 1
        best = int(np.argmin(np.where(np.isnan(v), np.inf, v))) if len(v) else -1
        if best >= 0 and v[best] < self.f:
            self.x, self.f = pending[best].copy(), float(v[best])
            self.step = min(MAX_STEP, self.step * EXPANSION)
        else:
            self.step *= CONTRACTION
        self.history.append(self.f)

    def state_dict(self) -> dict:
        """Everything needed to continue bit for bit (strict JSON)."""
        return {"lower": self.lower.tolist(), "upper": self.upper.tolist(),
                "periodic": self.periodic.tolist(), "x": self.x.tolist(), "f": jsonable(self.f, nonfinite=True),
                "budget": self.budget, "step": self.step, "min_step": self.min_step, "nfev": self.nfev,
                "polls": self.polls, "history": self.history,
                "rng_state": jsonable(self.rng.bit_generator.state),
                "pending": None if self._pending is None else self._pending.tolist(),
                "pending_shape": None if self._pending is None else list(self._pending.shape)}

    @classmethod
    def from_state_dict(cls, state: dict) -> PatternSearch:
        search = cls(state["lower"], state["upper"], state["periodic"], state["x"], from_jsonable(state["f"]),
                     state["budget"], step=MAX_STEP, min_step=state["min_step"])
        search.step = float(state["step"])  # may have shrunk below min_step: the reason it stopped
        search.rng = np.random.Generator(np.random.PCG64())
        search.rng.bit_generator.state = state["rng_state"]
        search.nfev, search.polls = int(state["nfev"]), int(state["polls"])
        search.history = [float(h) for h in state["history"]]
        if state["pending"] is not None:
            search._pending = np.array(state["pending"], dtype=float).reshape(state["pending_shape"])
        return search

    @property
    def best(self) -> tuple[np.ndarray, float]:
        return self.x.copy(), self.f

    def result(self) -> OptimizeResult:
        """The best design so far (x, fun), nfev, the polls' history, and why it stopped."""
        stopped = self.stop()
        status = status_of(stopped, self.f)
        message = ("in progress" if not stopped else "evaluation budget spent" if "polish_evaluations" in stopped
                   else "step below its limit")
        return OptimizeResult(x=self.x.copy(), fun=self.f, nfev=self.nfev, nit=self.polls, message=message,
                              success=status == 0, status=status, stop_reasons=stopped, history=list(self.history))
