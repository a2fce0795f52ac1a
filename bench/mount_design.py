"""One FMU evaluation of a mount-rate design against one of a crank-balancer design.

    .venv/bin/python bench/mount_design.py             # the evaluation times and their ratio
    .venv/bin/python bench/mount_design.py --damping   # the damping table of docs/model.md

A balancer design reuses the cached model and periodic orbit of its mount system; a mount-rate
design changes the mount system, so each evaluation builds a new model (modes, solver) and a new
periodic orbit. Both go through the optimiser's hot path (FMUDriver.peak: reset, one SetReal,
initialise, one step over one cycle, the objective read), each design a fresh random point, and
the figure is the median over repeats of the mean time per evaluation, measured side by side:
wall time, and this process's CPU time (which other processes on a shared machine inflate less).
"""
from __future__ import annotations

import os

for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import argparse  # noqa: E402
import dataclasses
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from optimize.fmu.build import build
from optimize.fmu.description import ModelInterface, cycle_duration
from optimize.fmu.design_groups import mounts_group
from optimize.fmu.driver import FMUDriver

OMEGA = 159.0


def per_evaluation(driver: FMUDriver, designs: np.ndarray, reference: list[int]) -> tuple[float, float]:
    """(wall, CPU) seconds per evaluation."""
    horizon = cycle_duration(OMEGA)
    start, cpu = time.perf_counter(), time.process_time()
    for design in designs:
        driver.peak(design, horizon, OMEGA, reference)
    return (time.perf_counter() - start) / len(designs), (time.process_time() - cpu) / len(designs)


def timings(fmu: Path, repeats: int, count: int) -> dict[str, tuple[float, float]]:
    interface = ModelInterface.read(fmu)
    mounts = dataclasses.replace(interface, design=mounts_group(interface))
    rng = np.random.default_rng(0)
    results: dict[str, list[tuple[float, float]]] = {"crank": [], "mounts": []}
    with FMUDriver(fmu, interface=interface) as crank, FMUDriver(fmu, interface=mounts) as mount:
        reference = crank.references(["peak_dynamic_mount_force"])
        for _ in range(repeats):
            for label, driver, space in (("crank", crank, interface.design), ("mounts", mount, mounts.design)):
                designs = space.lower + rng.random((count, len(space.names))) * (space.upper - space.lower)
                driver.peak(designs[0], cycle_duration(OMEGA), OMEGA, reference)  # warm
                results[label].append(per_evaluation(driver, designs, reference))
    return {label: tuple(statistics.median(v[k] for v in values) for k in (0, 1)) for label, values in results.items()}


def damping_table() -> None:
    from fmu_src.simulation import peak_outputs
    from optimize.designs import PAPER_TABLE2_RUN1

    names = [f"balancer_mass_{j}" for j in range(1, 5)] + [f"balancer_lead_angle_{j}" for j in range(1, 5)]
    table2 = dict(zip(names, PAPER_TABLE2_RUN1))
    dampings = {"old": {"mount_loss_factor": 3e-3 * 2 * math.pi * 50.0}, "default": {},
                "undamped": {"mount_loss_factor": 0.0}}
    print("| design | ω [rad/s] | old damping | η = 0.15 at 50 Hz (default) | undamped |")
    print("| --- | ---: | --- | --- | --- |")
    for label, design in (("unbalanced", {}), ("Table 2 run 1", table2)):
        for omega in (100.0, 159.0, 250.0, 450.0):
            cells = []
            for damping in dampings.values():
                p = peak_outputs({**design, **damping}, omega=omega)
                total, dynamic = p["peak_mount_displacement"] * 1e3, p["peak_dynamic_mount_displacement"] * 1e3
                cells.append(f"{total:.4f} / {dynamic:.4f} / {p['peak_dynamic_mount_force']:.1f}")
            print(f"| {label} | {omega:g} | " + " | ".join(cells) + " |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--damping", action="store_true", help="print the damping table instead")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--count", type=int, default=200, help="designs per repeat")
    args = parser.parse_args()
    if args.damping:
        damping_table()
        return
    with tempfile.TemporaryDirectory() as directory:
        fmu = build(Path(directory) / "EngineMount.fmu", binary="native")
        times = timings(fmu, args.repeats, args.count)
    for k, clock in enumerate(("wall", "CPU")):
        crank, mounts = times["crank"][k], times["mounts"][k]
        print(f"{clock:4s} crank-balancer design: {crank * 1e3:.3f} ms per FMU evaluation")
        print(f"{clock:4s} mount-rate design:     {mounts * 1e3:.3f} ms per FMU evaluation "
              f"({mounts / crank:.2f}x the crank-balancer design; target <= 1 ms)")


if __name__ == "__main__":
    main()
