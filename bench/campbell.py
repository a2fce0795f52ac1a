"""What an order map over rpm costs (docs/campbell.md quotes it).

    .venv/bin/python bench/campbell.py            # about a minute on 2 cores

Both ways compute the same amplitudes (checked here, exactly) for 40 speeds from 800 to 4000 rpm,
two designs (the unbalanced engine and a balanced one), all three mounts:

- map: ``optimize.campbell.campbell_map``, one FMU driver for the whole map;
- baseline: ``optimize.orders.order_analysis`` once per speed, the way a user would loop
  ``engine-mount orders`` over speeds (minus the process start): a new FMU instance per speed.

Median of 3 repeats each, in the same run; prints the times and their ratio. The figures are not
included (they cost about 2-4 s each, whatever the computation).
"""
from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import numpy as np

REPOSITORY = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPOSITORY)]

from optimize import campbell, orders  # noqa: E402
from optimize.fmu.cache import cached_fmu  # noqa: E402

SPEEDS = np.linspace(800.0, 4000.0, 40) * np.pi / 30.0
DESIGNS = {"unbalanced": (0.0, 0.0, 0.0, 0.0, 180.0, 180.0, 180.0, 180.0),
           "balanced": (0.45, 0.3, 0.8, 0.1, 171.0, 95.0, 200.0, 310.0)}
REPEATS = 3


def baseline(fmu):
    return [orders.order_analysis(fmu, {}, float(w), DESIGNS) for w in SPEEDS]


def main() -> None:
    fmu = cached_fmu()
    timings = {"map": [], "baseline": []}
    for _ in range(REPEATS):
        start = time.perf_counter()
        result = campbell.campbell_map(fmu, {}, SPEEDS, DESIGNS)
        timings["map"].append(time.perf_counter() - start)
        start = time.perf_counter()
        analyses = baseline(fmu)
        timings["baseline"].append(time.perf_counter() - start)
    index = [orders.ORDERS.index(o) for o in result.orders]
    for s, analysis in enumerate(analyses):
        for label in DESIGNS:
            for m, record in enumerate(analysis["designs"][label]["mounts"]):
                axes = np.array([record["dynamic_displacement_axis_amplitude_m"][a] for a in "xyz"]).T[index]
                assert np.array_equal(axes, result.displacement[label][s, :, m]), (s, label, m)
    median = {k: statistics.median(v) for k, v in timings.items()}
    shown = ", ".join(f"{o:g}" for o in result.orders)
    print(f"{len(SPEEDS)} speeds x {len(DESIGNS)} designs x 3 mounts, orders {shown}")
    print(f"map (one driver):              {median['map']:.2f} s  (repeats: "
          f"{', '.join(f'{t:.2f}' for t in timings['map'])})")
    print(f"baseline (instance per speed): {median['baseline']:.2f} s  (repeats: "
          f"{', '.join(f'{t:.2f}' for t in timings['baseline'])})")
    print(f"baseline / map: {median['baseline'] / median['map']:.2f}x; amplitudes identical")


if __name__ == "__main__":
    main()
