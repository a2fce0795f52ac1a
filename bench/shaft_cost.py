"""What the second-order shafts cost one design evaluation (docs/inline_four.md, "Cheap designs").

    .venv/bin/python bench/shaft_cost.py        # about 10 s

Times one in-process design evaluation (Simulation of one steady cycle at 159 rad/s on the
cached orbit, then the peak dynamic displacement: what the FMU does per fmi2DoStep of a
design), with every parameter given as the FMU gives them, for three kinds of design:
balancer discs only (the paper's: the shafts' columns are left out of the contraction), shafts
only, and both. Medians of ROUNDS rounds of DESIGNS designs each, the kinds interleaved in
every round, and the ratios against the discs-only baseline measured in the same run.
"""
from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fmu_src import parameters as P  # noqa: E402
from fmu_src.simulation import Simulation, cycle_duration  # noqa: E402

ROUNDS, DESIGNS = 7, 200


def designs(kind: str, rng) -> list[dict]:
    out = []
    for _ in range(DESIGNS):
        values = {}
        if kind in ("discs", "both"):
            values.update({f"balancer_mass_{j}": float(rng.random()) for j in range(1, 5)})
            values.update({f"balancer_lead_angle_{j}": float(360 * rng.random()) for j in range(1, 5)})
        if kind in ("shafts", "both"):
            values.update({f"lanchester_unbalance_{j}": float(0.02 * rng.random()) for j in (1, 2)})
            values.update({f"lanchester_phase_{j}": float(360 * rng.random()) for j in (1, 2)})
        out.append(P.complete(values))
    return out


def evaluate(values: dict) -> float:
    simulation = Simulation(values)
    simulation.advance(cycle_duration())
    return simulation.peak_value(1)


def main() -> int:
    rng = np.random.default_rng(0)
    kinds = {kind: designs(kind, rng) for kind in ("discs", "shafts", "both")}
    for batch in kinds.values():
        evaluate(batch[0])  # the orbit is cached before timing
    times = {kind: [] for kind in kinds}
    for _ in range(ROUNDS):
        for kind, batch in kinds.items():
            started = time.perf_counter()
            for values in batch:
                evaluate(values)
            times[kind].append((time.perf_counter() - started) / len(batch))
    baseline = statistics.median(times["discs"])
    print(f"one design evaluation, median of {ROUNDS} rounds x {DESIGNS} designs:")
    for kind, samples in times.items():
        median = statistics.median(samples)
        print(f"  {kind:<7} {1e6 * median:8.1f} us   ratio to discs only {median / baseline:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
