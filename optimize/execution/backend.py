"""The interface every execution backend implements, and the in-process one.

A study drives a :class:`Backend`: it hands it the optimisers of its unfinished runs and gets
back one :class:`~.generation.Advanced` per run. Where the generation runs (this process, worker
processes, a Dask cluster) is the backend's business and never changes the results. Three
implementations: :class:`SerialBackend` (this process, any batch evaluator),
:class:`optimize.execution.local.LocalEvaluator` (this process or worker processes, on the FMU)
and :class:`optimize.execution.dask.DaskEvaluator`.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .generation import Advanced, advance_runs
from .objective import BatchResult


class Result(Protocol):
    """A generation in progress; ``result()`` waits for it."""

    def result(self) -> list[Advanced]: ...


@runtime_checkable
class Backend(Protocol):
    """Where batches of designs are evaluated and generations of ACA runs advance."""

    workers: int         # evaluations that run at the same time
    overlaps: bool       # submitted work runs elsewhere: the caller can write its checkpoint meanwhile
    stream_groups: int   # groups of runs to keep in flight, each resubmitted when it returns (0: all together)

    def evaluate(self, designs: np.ndarray) -> BatchResult:
        """The objective of each design (k, 8), worst case over the speeds."""

    def describe(self, designs: np.ndarray) -> list:
        """Every peak output at every speed of each design (DesignEvaluator.describe)."""

    def advance(self, optimizers: Sequence) -> list[Advanced]:
        """One generation of each optimiser, results in order."""

    def submit(self, optimizers: Sequence) -> Result:
        """Start one generation of each optimiser; the result comes when asked for."""

    def submit_group(self, optimizers: Sequence) -> Result:
        """One generation of a group of optimisers as one unit of work (stream_groups > 0)."""

    def next_completed(self, in_flight: Mapping[Any, Any]) -> Result:
        """The first of the in-flight groups (keys of ``in_flight``) to finish."""

    def close(self) -> None: ...


class Done:
    """A result that is already there (work done in this process)."""

    def __init__(self, value):
        self.value = value

    def result(self):
        return self.value


class Deferred:
    """Work done when its result is asked for (in this process, which may hand the evaluations
    to workers): the optimisers must not advance before the caller has taken in the previous
    generation."""

    def __init__(self, work: Callable[[], Any]):
        self.work, self.value, self.done = work, None, False

    def result(self):
        if not self.done:
            self.value, self.done, self.work = self.work(), True, None
        return self.value


class SerialBackend:
    """Advance runs in this process with any batch evaluator (``evaluate(designs) -> BatchResult``);
    ``describe``, if given, gives the final best designs' peak outputs (see advance_runs)."""

    workers = 1
    overlaps = False
    stream_groups = 0

    def __init__(self, evaluate: Callable[[np.ndarray], BatchResult], describe: Callable | None = None):
        self._evaluate = evaluate
        self._describe = describe

    def evaluate(self, designs) -> BatchResult:
        return self._evaluate(np.atleast_2d(np.asarray(designs, dtype=float)))

    def describe(self, designs) -> list:
        if self._describe is None:
            raise NotImplementedError("this SerialBackend was made without describe")
        return self._describe(designs)

    def _values_and_errors(self, designs) -> tuple[np.ndarray, list]:
        result = self.evaluate(designs)
        return result.values, result.errors

    def advance(self, optimizers) -> list[Advanced]:
        return advance_runs(optimizers, self._values_and_errors, self._describe)

    def submit(self, optimizers) -> Result:
        return Deferred(lambda: self.advance(optimizers))

    submit_group = submit

    @staticmethod
    def next_completed(in_flight) -> Result:
        return next(iter(in_flight))

    def close(self) -> None:
        pass

    def __enter__(self) -> SerialBackend:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
