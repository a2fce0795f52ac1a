"""One generation of a batch of ACA runs: ask, evaluate, tell, wherever it runs (this process,
a worker process, a Dask worker). The backends call it; it knows nothing of them."""
from __future__ import annotations

import json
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
    """What one generation of one run gives back to the study."""

    optimizer: AntColonyOptimizer
    failures: list             # [{"design": [8 values], "message": the FMU's words}]
    evaluations: int
    state_json: str            # the optimiser's new state, serialised where the run advanced
    best_peaks: Any            # every peak output of the final best design, once the run stops; else None


def advance_runs(optimizers, evaluate: Evaluate, describe: Describe | None = None) -> list[Advanced]:
    """One ask -> evaluate -> tell of each optimiser. The new state comes back as JSON, made
    here (in parallel on the workers), so that checkpointing costs the study little; for an
    optimiser that finished with this generation, every peak output of its best design
    (``describe``; one more evaluation per speed, not counted in the run's evaluations)."""
    out = []
    for optimizer in optimizers:
        designs = optimizer.ask()
        result = evaluate(designs)
        optimizer.tell(designs, result.values)
        failures = [{"design": [float(v) for v in designs[i]], "message": message}
                    for i, message in enumerate(result.errors) if message is not None]
        best_peaks = None
        if describe is not None and optimizer.stop():
            peaks, message = describe(optimizer.result().x[None, :])[0]
            best_peaks = peaks if message is None else {"error": message}
        out.append(Advanced(optimizer, failures, len(designs), json.dumps(optimizer.state_dict()), best_peaks))
    return out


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
