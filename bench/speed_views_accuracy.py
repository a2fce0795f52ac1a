"""The measured agreement that docs/sweep.md, docs/orders.md and docs/runup.md quote (the tests
assert bounds; this prints the values themselves).

    .venv/bin/python bench/speed_views_accuracy.py        # a few seconds

1. sweep, gas off, 60-780 rad/s: the three peaks against the exact periodic solution at the
   FMU's grid times (tests/harmonic_reference.py), per speed, and the constant in e = C (omega h)^4;
2. sweep, gas on, 80-420 rad/s: against fmu_src.simulation.peak_outputs;
3. orders, gas off, 159 and 420 rad/s: orders 1-4 against the exact solution, and the unforced orders;
4. orders, gas on: every order but 1 of two balanced designs against the unbalanced engine's;
5. a run-up from a stopped engine through fmpy against the in-process model.
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

REPOSITORY = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPOSITORY), str(REPOSITORY / "tests")]

from harmonic_reference import HarmonicResponse, peak_norm  # noqa: E402

from fmu_src import parameters as P  # noqa: E402
from fmu_src.model import steady_grid_step as grid_step  # noqa: E402
from fmu_src.parameters import DESIGN_PARAMETERS as DESIGN_NAMES  # noqa: E402
from fmu_src.simulation import OUTPUT_NAMES, PEAK_OUTPUTS, Simulation, peak_outputs  # noqa: E402
from optimize.designs import PAPER_TABLE2_RUN1  # noqa: E402
from optimize.orders import ORDERS, order_analysis  # noqa: E402
from optimize.runup import communication_points, held_speeds, simulate_runup, speed_profile  # noqa: E402
from optimize.sweep import run_sweep, speeds  # noqa: E402

BALANCED = (0.45, 0.3, 0.8, 0.1, 171.0, 95.0, 200.0, 310.0)
UNBALANCED = (0.0, 0.0, 0.0, 0.0, 180.0, 180.0, 180.0, 180.0)  # all balancer masses 0


def values(design, extra=None) -> dict:
    return {**dict(zip(DESIGN_NAMES, design)), **(extra or {})}


def main(fmu: Path) -> None:
    gas_off = {"gas_pressure_scale": 0.0}
    designs = {"unbalanced": UNBALANCED, "design": BALANCED}
    sweep = run_sweep(fmu, gas_off, speeds(60, 780, 7), designs)
    print("1. sweep, gas off, against the exact periodic solution (largest relative error of the 3 peaks, 2 designs)")
    for k, omega in enumerate(sweep.omega):
        h = grid_step(omega, P.DEFAULTS["solver_step"])
        times = h * np.arange(round(4 * math.pi / omega / h) + 1)
        error = 0.0
        for label, design in designs.items():
            reference = HarmonicResponse(P.complete(values(design, gas_off)), omega)
            dynamic, force = reference.dynamic(times)
            expected = (peak_norm(reference.total(times)), peak_norm(dynamic), peak_norm(force))
            error = max(error, *(abs(sweep.peaks[label][k][j] / expected[j] - 1.0) for j in range(3)))
        print(f"   {omega:5.0f} rad/s: {error:.2e}   = {error / (omega * h) ** 4:.2e} (omega h)^4")

    sweep = run_sweep(fmu, {}, speeds(80, 420, 5), designs)
    error = max(abs(sweep.peaks[label][k][j] / peak_outputs(values(design), omega)[name] - 1.0)
                for label, design in designs.items() for k, omega in enumerate(sweep.omega)
                for j, name in enumerate(PEAK_OUTPUTS))
    print(f"2. sweep, gas on, against peak_outputs: largest relative difference {error:.2e}")

    three = {"unbalanced": UNBALANCED, "paper_table2_run1": PAPER_TABLE2_RUN1, "balanced": BALANCED}
    keys = (("dynamic_displacement_amplitude_m", "displacement"), ("transmitted_force_amplitude_N", "force"))
    print("3. orders, gas off, against the exact periodic solution (largest relative error, 3 designs, 3 mounts)")
    for omega in (159.0, 420.0):
        analysis = order_analysis(fmu, gas_off, omega, three)
        h = analysis["sample_step_s"]
        for order in (1, 2, 3, 4):
            error = 0.0
            for label, design in three.items():
                reference = HarmonicResponse(P.complete(values(design, gas_off)), omega)
                for mount in range(3):
                    for key, kind in keys:
                        got = analysis["designs"][label]["mounts"][mount][key][ORDERS.index(float(order))]
                        error = max(error, abs(got / reference.order_amplitude(order, kind)[mount] - 1.0))
            print(f"   {omega:5.0f} rad/s, order {order}: {error:.2e}   = {error / (order * omega * h) ** 4:.2e} "
                  "(k omega h)^4")
        unforced = max(np.asarray(m[key])[k] / max(m[key])
                       for record in analysis["designs"].values() for m in record["mounts"] for key, _ in keys
                       for k, order in enumerate(ORDERS) if not (order == int(order) and order <= 4))
        print(f"   {omega:5.0f} rad/s, unforced orders: at most {unforced:.1e} of the largest")

    analysis = order_analysis(fmu, {}, 159.0, three)
    others = [k for k, order in enumerate(ORDERS) if order != 1.0]
    difference = max(np.abs(np.asarray(m[key])[others] - np.asarray(u[key])[others]).max() / max(u[key])
                     for label in ("paper_table2_run1", "balanced")
                     for m, u in zip(analysis["designs"][label]["mounts"], analysis["designs"]["unbalanced"]["mounts"])
                     for key, _ in keys)
    print(f"4. orders, gas on: orders other than 1 differ from the unbalanced engine's by at most "
          f"{difference:.1e} of the largest amplitude")

    profile = speed_profile([(0.0, 0.0), (1.0, 200.0)])
    result = simulate_runup(fmu, profile, 0.0025, 1.0)
    times = communication_points(1.0, 0.0025)
    omega = held_speeds(profile, times)
    simulation = Simulation({}, omega=0.0)
    worst = 0.0
    for n in range(len(times) - 1):
        simulation.advance(float(times[n + 1]), float(omega[n]))
        for name, value in zip(OUTPUT_NAMES, simulation.output_values()):
            worst = max(worst, abs(result[name][n + 1] - value) / max(np.abs(result[name]).max(), 1e-300))
    first = max(abs(result[name][1]) for name in OUTPUT_NAMES)
    print(f"5. run-up 0 -> 200 rad/s in 1 s, 400 steps: fmpy against the in-process model {worst:.1e} of each "
          f"output's range; largest output after the first step {float(first)!r}")


if __name__ == "__main__":
    import os

    main(REPOSITORY / "dist" / "EngineMount.fmu")
    sys.stdout.flush()
    os._exit(0)  # skip pythonfmu's faulty teardown (docs/fmi-tools.md)
