"""The interface every execution backend implements, and the base they share.

A study drives a :class:`Backend`: it hands it the optimisers of its unfinished runs and gets
back one :class:`~.generation.Advanced` per run. Where the generation runs (this process, worker
processes, a Dask cluster) is the backend's business and never changes the results.

Every backend is a :class:`MapBackend`: evaluating a batch, describing designs and advancing
runs are all written once, over one primitive, ``_map(task, chunks)``, which starts ``task`` on
each chunk wherever the backend runs its work and returns one :class:`Future` of the results in
order. The backends: :class:`SerialBackend` (this process, any batch evaluator),
:mod:`.local`'s in-process and process-pool backends over the FMU, and :mod:`.dask`'s cluster.
"""
from __future__ import annotations

import concurrent.futures
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .generation import Advanced, Describe, Evaluate, advance_runs, split_evenly
from .objective import BatchResult, combine, combine_descriptions, pair_chunks

# the tasks a backend maps over chunks (see run_task): chunks of (designs, point indices) pairs,
# or of optimisers
EVALUATE_PAIRS, DESCRIBE_PAIRS, ADVANCE = "evaluate_pairs", "describe_pairs", "advance"


class Future:
    """Work under way (or to be done here when asked for): ``result()`` waits for it, once.

    ``waitables`` gives the concurrent.futures behind it, if any, so that a caller can wait for
    the first of several to finish (:meth:`MapBackend.next_completed`)."""

    def __init__(self, collect: Callable[[], Any], waitables: Callable[[], Iterable] = tuple,
                 finish: Callable[[Any], Any] | None = None):
        self._collect, self.waitables, self._finish = collect, waitables, finish
        self._value, self._done = None, False

    @classmethod
    def done(cls, value) -> Future:
        """Work already done (in this process)."""
        future = cls(tuple)
        future._value, future._done = value, True
        return future

    def result(self):
        if not self._done:
            value = self._collect()
            self._value = value if self._finish is None else self._finish(value)
            self._done, self._collect = True, None
        return self._value

    def then(self, function: Callable[[Any], Any]) -> Future:
        """A Future of ``function(result)`` of a Future not yet asked for, on the same work."""
        if self._done:
            return Future.done(function(self._value))
        if self._finish is None:
            return Future(self._collect, self.waitables, function)
        return Future(lambda: function(self.result()), self.waitables)


@runtime_checkable
class Backend(Protocol):
    """Where batches of designs are evaluated and generations of ACA runs advance."""

    workers: int         # evaluations that run at the same time
    overlaps: bool       # submitted work runs elsewhere: the caller can write its checkpoint meanwhile
    stream_groups: int   # groups of runs to keep in flight, each resubmitted when it returns (0: all together)
    resident: bool       # workers keep the optimisers of the runs they advance (submit_resident)
    resident_groups: int  # the groups of runs handed out with submit_resident

    def evaluate(self, designs: np.ndarray) -> BatchResult:
        """The objective of each design (k, 8), worst case over the speeds."""

    def describe(self, designs: np.ndarray) -> list:
        """Every peak output at every speed of each design (DesignEvaluator.describe)."""

    def advance(self, optimizers: Sequence) -> list[Advanced]:
        """One generation of each optimiser, results in order."""

    def submit(self, optimizers: Sequence) -> Future:
        """Start one generation of each optimiser; the result comes when asked for."""

    def submit_group(self, optimizers: Sequence) -> Future:
        """One generation of a group of optimisers as one unit of work (stream_groups > 0)."""

    def submit_resident(self, token: str, runs: Sequence[tuple[Any, str]], budget_s: float) -> Future:
        """Advance runs given as (key, state JSON) round by round for about ``budget_s`` in one
        worker that keeps their optimisers (resident); a Future of their Advanced, without the
        optimisers."""

    def next_completed(self, in_flight: Mapping[Future, Any]) -> Future:
        """The first of the in-flight groups (keys of ``in_flight``) to finish."""

    def close(self) -> None: ...


def run_task(evaluator, task: str, chunk, serialise: bool = True):
    """``task`` on one chunk, where the work runs, with ``evaluator`` (a DesignEvaluator);
    ``serialise``: the advanced runs' states as JSON (not when the runs advance in the study's
    own process, which serialises a state only for a checkpoint)."""
    if task == ADVANCE:
        return advance_runs(chunk, evaluator.evaluate, evaluator.describe, serialise=serialise)
    designs, point_index = chunk
    return getattr(evaluator, task)(designs, point_index)


def _flatten(chunks: list[list]) -> list:
    return [item for chunk in chunks for item in chunk]


class MapBackend:
    """The execution base: everything a study needs, over ``_map``.

    A subclass sets ``workers`` (evaluations at the same time), ``points`` (operating points
    per design) and ``peak_names``, and implements ``_map(task, chunks) -> Future`` (a list of
    per-chunk results, in order). ``parts`` is the number of chunks a batch is cut into."""

    workers: int = 1
    overlaps = False
    stream_groups = 0
    resident = False
    points: int = 1
    peak_names: Sequence[str] = ()

    def _map(self, task: str, chunks: list) -> Future:
        raise NotImplementedError

    @property
    def parts(self) -> int:
        return self.workers

    @property
    def resident_groups(self) -> int:
        """The groups a study cuts its runs into for submit_resident: one per worker."""
        return self.workers

    # -- designs -------------------------------------------------------------------------------
    def _map_pairs(self, task: str, designs: np.ndarray):
        """``task`` over the (design, speed) pairs of ``designs``, in ``parts`` chunks."""
        design_index, point_index, chunks = pair_chunks(designs, self.points, self.parts)
        results = self._map(task, chunks).result()
        return design_index, point_index, np.concatenate([r[0] for r in results]), [e for r in results for e in r[1]]

    def evaluate(self, designs) -> BatchResult:
        """The objective of each design (k, 8), worst case over the speeds; the (design, speed)
        evaluations are spread over the backend's workers."""
        designs = np.atleast_2d(np.asarray(designs, dtype=float))
        if len(designs) == 0:
            return BatchResult(np.zeros(0), [], np.zeros((0, self.points)))
        design_index, point_index, values, errors = self._map_pairs(EVALUATE_PAIRS, designs)
        return combine(values, errors, design_index, point_index, len(designs), self.points)

    def describe(self, designs) -> list:
        """Every peak output at every speed of each design (see DesignEvaluator.describe)."""
        designs = np.atleast_2d(np.asarray(designs, dtype=float))
        design_index, point_index, values, errors = self._map_pairs(DESCRIBE_PAIRS, designs)
        return combine_descriptions(values, errors, design_index, point_index, len(designs), self.points,
                                    self.peak_names)

    # -- runs ----------------------------------------------------------------------------------
    def advance(self, optimizers: Sequence) -> list[Advanced]:
        """One generation (ask, evaluate, tell) of each optimiser; see :meth:`submit`."""
        return self.submit(optimizers).result()

    def submit(self, optimizers: Sequence) -> Future:
        """Start one generation of each optimiser, the optimisers split over the workers (so that
        the ACA's own bookkeeping runs in parallel too); ``.result()`` waits for it. In between,
        the caller can do its own work (the study writes its checkpoint) while the workers compute."""
        optimizers = list(optimizers)
        if 0 < len(optimizers) < self.workers:
            # fewer runs than workers: ask and tell here when asked for (the optimisers must not
            # advance before the caller has taken in the previous generation), and spread the
            # runs' (design, speed) evaluations instead, so that every worker has work
            return Future(lambda: advance_runs(optimizers, self.evaluate, self.describe, serialise=False))
        return self._map(ADVANCE, split_evenly(optimizers, self.parts)).then(_flatten)

    def submit_group(self, optimizers: Sequence) -> Future:
        """One generation of these optimisers as a single task."""
        return self._map(ADVANCE, [list(optimizers)]).then(_flatten)

    def submit_resident(self, token: str, runs: Sequence[tuple[Any, str]], budget_s: float) -> Future:
        raise NotImplementedError(f"{type(self).__name__} keeps no runs in its workers")

    @staticmethod
    def next_completed(in_flight: Mapping[Future, Any]) -> Future:
        """The first of the in-flight Futures to finish (the first submitted, if none has
        concurrent.futures behind it)."""
        by_future = {waitable: future for future in in_flight for waitable in future.waitables()}
        if not by_future:
            return next(iter(in_flight))
        done, _ = concurrent.futures.wait(by_future, return_when=concurrent.futures.FIRST_COMPLETED)
        return by_future[next(iter(done))]

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class SerialBackend(MapBackend):
    """Advance runs in this process with any batch evaluator (``evaluate(designs) -> BatchResult``);
    ``describe``, if given, gives the final best designs' peak outputs (see advance_runs)."""

    def __init__(self, evaluate: Evaluate, describe: Describe | None = None):
        self._evaluate = evaluate
        self._describe = describe

    def evaluate(self, designs) -> BatchResult:
        return self._evaluate(np.atleast_2d(np.asarray(designs, dtype=float)))

    def describe(self, designs) -> list:
        if self._describe is None:
            raise NotImplementedError("this SerialBackend was made without describe")
        return self._describe(designs)

    def _map(self, task: str, chunks: list) -> Future:
        if task != ADVANCE:  # evaluate and describe are the given functions, never mapped
            raise NotImplementedError(task)
        return Future.done([advance_runs(chunk, self.evaluate, self._describe, serialise=False) for chunk in chunks])
