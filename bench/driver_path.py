"""The cost of the driver's one FMI call path: FMUDriver.peak against the same seven FMI calls
written out inline on ctypes arrays made once (the least a Python host can do per candidate),
measured side by side in one run.

    .venv/bin/python bench/driver_path.py [--fmu EngineMount.fmu] [--repeats 7] [--number 400]

Prints the median time per candidate of each and the median of their paired ratios. Run it on two checkouts to
compare them (the ratio, not the absolute time, is what carries from one run to the next on a
shared machine).
"""
from __future__ import annotations

import os

for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")
os.environ.setdefault("ENGINE_MOUNT_FMU_QUIET", "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from fmpy.fmi2 import fmi2Real, fmi2ValueReference  # noqa: E402

from optimize.fmu.description import DEFAULT_OBJECTIVE, SPEED_INPUT, cycle_duration  # noqa: E402
from optimize.fmu.driver import FMUDriver  # noqa: E402

OMEGA = 159.0


def paired_medians(first, second, repeats: int, number: int) -> tuple[float, float, float]:
    """Median seconds per call of each, and the median of their per-repeat ratio (second /
    first): the two are timed one after the other in every repeat, so that a noisy machine
    disturbs both alike."""
    times, ratios = ([], []), []
    for _ in range(repeats):
        pair = []
        for function, bucket in ((first, times[0]), (second, times[1])):
            started = time.perf_counter()
            for _ in range(number):
                function()
            pair.append((time.perf_counter() - started) / number)
            bucket.append(pair[-1])
        ratios.append(pair[1] / pair[0])
    return statistics.median(times[0]), statistics.median(times[1]), statistics.median(ratios)


def inline_calls(driver: FMUDriver, design, horizon: float, reference: int):
    """The seven FMI calls of one candidate, each status checked, nothing else."""
    dll, component = driver._slave.dll, driver._slave.component  # noqa: SLF001 - the bench's baseline
    names = driver.interface.design.names
    vrs = [driver.interface.variables[n].value_reference for n in names]
    vrs.append(driver.interface.variables[SPEED_INPUT].value_reference)
    vr_array = (fmi2ValueReference * len(vrs))(*vrs)
    values = (fmi2Real * len(vrs))(*design, OMEGA)
    out_vr, out = (fmi2ValueReference * 1)(reference), (fmi2Real * 1)()

    def once() -> float:
        for status in (dll.fmi2Reset(component), dll.fmi2SetReal(component, vr_array, len(vrs), values),
                       dll.fmi2SetupExperiment(component, 0, 0.0, 0.0, 0, 0.0),
                       dll.fmi2EnterInitializationMode(component), dll.fmi2ExitInitializationMode(component),
                       dll.fmi2DoStep(component, 0.0, horizon, 1), dll.fmi2GetReal(component, out_vr, 1, out)):
            if status > 1:
                raise RuntimeError(status)
        return out[0]

    return once


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fmu", type=Path, default=None)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--number", type=int, default=400)
    args = parser.parse_args()
    fmu = args.fmu
    if fmu is None:
        from optimize.fmu.build import build

        fmu = build(Path(tempfile.mkdtemp()) / "EngineMount.fmu", binary="native")
    horizon = cycle_duration(OMEGA)
    design = np.random.default_rng(0).uniform(0.0, 1.0, 8) * np.array([1, 1, 1, 1, 360, 360, 360, 360])
    with FMUDriver(fmu) as driver:
        reference = driver.references([DEFAULT_OBJECTIVE])
        peak_value = driver.peak(design, horizon, OMEGA, reference)[0]
        once = inline_calls(driver, design, horizon, reference[0])
        assert once() == peak_value  # the same calls, the same value
        inline, peak, ratio = paired_medians(once, lambda: driver.peak(design, horizon, OMEGA, reference),
                                             args.repeats, args.number)
    print("| measurement | median per candidate | ratio (median of paired repeats) |\n|---|---|---|")
    print(f"| seven FMI calls inline (baseline) | {inline * 1e6:.1f} us | 1.00x |")
    print(f"| FMUDriver.peak | {peak * 1e6:.1f} us | {ratio:.3f}x |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
