"""The one interface of the tool's optimisers: ask, tell, stop, result, and one optimize loop.

As pycma's ``OOOptimizer``: an optimiser proposes candidates (``ask``), is told their values
(``tell``; NaN = a failed evaluation), says why it stopped (``stop``: empty while it goes on,
else ``{criterion: its limit}``) and gives its best so far (``result``: an ``OptimizeResult``
of .result, scipy's behaviour without scipy's import, carrying ``stop_reasons`` and ``status``
beside ``success`` and ``message``). :meth:`AskTellOptimizer.optimize` is the one loop over
them; the study advances its runs one ask/tell at a time instead (optimize.execution.generation),
since each generation is sent to wherever the run is.
"""
from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence

import numpy as np

from .result import OptimizeResult

# result().status, as scipy's OptimizeResult.status: an integer with a fixed meaning
DONE, RUNNING, NO_FINITE_VALUE = 0, 1, 2
STATUS_MEANINGS = {DONE: "stopped: every stop criterion reached, with a finite best value",
                   RUNNING: "in progress: no stop criterion reached yet",
                   NO_FINITE_VALUE: "stopped, but no evaluation gave a finite value"}


def status_of(stop_reasons: dict, fun: float) -> int:
    """The status of a result with these stop reasons and best value."""
    if not stop_reasons:
        return RUNNING
    return DONE if math.isfinite(fun) else NO_FINITE_VALUE


class AskTellOptimizer(ABC):
    """What every optimiser of the tool implements (the ACA and its pattern-search polish)."""

    @abstractmethod
    def ask(self) -> np.ndarray:
        """Candidates to evaluate now, shape (k, d)."""

    @abstractmethod
    def tell(self, X: np.ndarray, values: Sequence[float]) -> None:
        """The values of the candidates of the last ask (NaN = failed)."""

    @abstractmethod
    def stop(self) -> dict:
        """Empty (falsy) while the search goes on, else ``{criterion: its limit}``."""

    @abstractmethod
    def result(self) -> OptimizeResult:
        """The best so far: x, fun, nfev, message, success, stop_reasons, status, ..."""

    def optimize(self, objective: Callable[[np.ndarray], Sequence[float]], rounds: int | None = None,
                 callback: Callable[[AskTellOptimizer], None] | None = None) -> AskTellOptimizer:
        """Ask, evaluate ``objective(X)`` (a value per row of X), tell, until ``stop()`` (or
        ``rounds`` more rounds); ``callback(self)`` after each. Returns the optimiser, so that
        ``opt.optimize(f).result()`` reads as in pycma."""
        done = 0
        while not self.stop() and (rounds is None or done < rounds):
            X = self.ask()
            self.tell(X, objective(X))
            done += 1
            if callback is not None:
                callback(self)
        return self
