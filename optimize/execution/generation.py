"""One generation of a batch of ACA runs: ask, evaluate, tell, wherever it runs (this process,
a worker process, a Dask worker). The backends call it; it knows nothing of them."""
from __future__ import annotations

import json
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from ..aca import AntColonyOptimizer
from .objective import BatchResult

# evaluate(designs) -> BatchResult: NaN and the FMU's message for a failed candidate
Evaluate = Callable[[np.ndarray], BatchResult]
# describe(designs) -> [({peak output: [value per speed]} or None, message or None)]
Describe = Callable[[np.ndarray], list]


class Advanced(NamedTuple):
    """What one or more generations of one run give back to the study."""

    optimizer: AntColonyOptimizer | None  # the advanced optimiser; None when it stays where it advanced
    failures: list             # [{"design": [8 values], "message": the FMU's words}]
    evaluations: int
    state_json: str | None     # the optimiser's new state, serialised where the run advanced (None: not asked for)
    best_peaks: Any            # every peak output of the final best design, once the run stops; else None
    generations: int = 1       # generations (ask, evaluate, tell) done
    stopped: bool = False      # the run has stopped
    summary: dict | None = None  # run_summary of the optimiser, when it stays where it advanced


def advance_runs(optimizers, evaluate: Evaluate, describe: Describe | None = None, *, generations: int = 1,
                 budget_s: float | None = None, serialise: bool = True) -> list[Advanced]:
    """Ask -> evaluate -> tell of each optimiser, ``generations`` times (fewer for a run that
    stops), round by round: every run one generation, then the next. With ``budget_s``, no new
    round starts once that much time has passed (at least one is done): how far the runs get
    depends on the clock, their results never do. The new states come back as JSON made here
    (``serialise``; in parallel on the workers), so that checkpointing costs the study little; for
    an optimiser that finished, every peak output of its best design (``describe``; one more
    evaluation per speed, not counted in the run's evaluations)."""
    optimizers = list(optimizers)
    failures: list[list] = [[] for _ in optimizers]
    evaluations, done = [0] * len(optimizers), [0] * len(optimizers)
    best_peaks: list = [None] * len(optimizers)
    start = time.monotonic() if budget_s is not None else 0.0
    for _ in range(generations):
        advanced = False
        for k, optimizer in enumerate(optimizers):
            if optimizer.stop():
                continue
            designs = optimizer.ask()
            result = evaluate(designs)
            optimizer.tell(designs, result.values)
            failures[k].extend({"design": [float(v) for v in designs[i]], "message": message}
                               for i, message in enumerate(result.errors) if message is not None)
            evaluations[k] += len(designs)
            done[k] += 1
            advanced = True
            if describe is not None and optimizer.stop():
                peaks, message = describe(optimizer.result().x[None, :])[0]
                best_peaks[k] = peaks if message is None else {"error": message}
        if not advanced or (budget_s is not None and time.monotonic() - start >= budget_s):
            break
    return [Advanced(optimizer, failures[k], evaluations[k],
                     json.dumps(optimizer.state_dict()) if serialise else None, best_peaks[k], done[k],
                     bool(optimizer.stop()))
            for k, optimizer in enumerate(optimizers)]


def run_summary(optimizer: AntColonyOptimizer) -> dict:
    """What a study reports of a run's optimiser (results.json, the progress line), made where
    the optimiser is, so that a study whose optimisers live in worker processes never rebuilds
    them: evaluations, stop reasons, and once initialised the best design, its value, the
    per-iteration history and the polish."""
    summary = {"nfev": optimizer.nfev, "stop_reasons": optimizer.stop(), "initialized": optimizer.initialized,
               "polishing": optimizer.polishing}
    if optimizer.initialized:
        result = optimizer.result()
        summary.update(x=[float(v) for v in result.x], fun=float(result.fun),
                       history=[float(v) for v in result.history])
        if "polish_history" in result:
            summary["polish"] = {"evaluations": int(result.polish_nfev), "aca_best": float(result.history[-1]),
                                 "history": [float(v) for v in result.polish_history]}
    return summary


def split_evenly(items: list, parts: int) -> list[list]:
    """``parts`` contiguous, nearly equal slices of ``items`` (empty ones dropped)."""
    size, extra = divmod(len(items), max(1, parts))
    out, start = [], 0
    for k in range(max(1, parts)):
        stop = start + size + (1 if k < extra else 0)
        if stop > start:
            out.append(items[start:stop])
        start = stop
    return out
