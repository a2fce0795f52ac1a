"""Benchmark suite: every figure is a ratio against a baseline measured in the same run.

    .venv/bin/python bench/benchmarks.py            # all sections, a few minutes
    .venv/bin/python bench/benchmarks.py --quick    # fewer repeats
    .venv/bin/python bench/benchmarks.py --only a b
    .venv/bin/python bench/benchmarks.py --only b --binary stock   # with pythonfmu's binary instead

Sections:
  solver  one steady-state cycle in-process against a textbook per-step RK4 loop: a new design
          (cycle cached, target >= 20,000x) and a new speed (target >= 50x)
  a       one steady-state cycle through the FMU and the project's driver (instance reused,
          reset per design) against the textbook loop (target >= 10,000x), and in-process
  b       the FMU evaluation against the in-process evaluation of the same cycle (a new design:
          target <= 1.5x; a new speed: <= 1.3x)
  c       the steady-state one-cycle objective against a from-rest run long enough for its
          peak to agree within 0.5 %
  d       study throughput with 2 workers against 1 (target >= 1.8x)
  e       cost of one evaluation against horizon (from rest) and against solver_step
  f       throughput of a 5-speed study (worst case over 5 speeds) with 2 workers against 1
  g       importing the physics and instantiating the FMU in a fresh process, and one new
          design in-process and through the FMU, against the same from a baseline revision
          (--baseline, default main) built in the same run
  study   the default study's wall time (engine-mount study), fresh process, 1 and 2 workers

This machine is shared and noisy: every time is the median of several repeats, and each
section's ratio is taken between numbers measured side by side.
"""
from __future__ import annotations

import os

# One BLAS thread per process, as the optimiser's evaluators use: every figure is per core.
for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import argparse  # noqa: E402
import math  # noqa: E402
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(HERE.parent), str(HERE.parent / "tests")]  # the checkout; the test-only references

from rk4_reference import model_rhs, textbook_rk4  # noqa: E402

from fmu_src import parameters as P  # noqa: E402
from fmu_src.simulation import PEAK_OUTPUTS, Simulation, cycle_duration  # noqa: E402
from optimize.fmu.description import DEFAULT_OBJECTIVE  # noqa: E402
from optimize.reduced import design_values  # noqa: E402

OMEGA = P.OMEGA_START
CYCLE = cycle_duration(OMEGA)


def median_seconds(function, repeats: int, number: int = 1) -> float:
    """Median over ``repeats`` of the mean time of ``number`` calls."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(number):
            function()
        times.append((time.perf_counter() - start) / number)
    return statistics.median(times)


def random_designs(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(0, 1, (n, 4)), rng.uniform(0, 360, (n, 4))])


def fmt(seconds: float) -> str:
    if seconds < 1e-3:
        return f"{seconds * 1e6:.1f} us"
    if seconds < 1.0:
        return f"{seconds * 1e3:.2f} ms"
    return f"{seconds:.2f} s"


def build_fmu(binary: str = "native") -> Path:
    from optimize.fmu import build as build_fmu

    name = "EngineMount.fmu" if binary == "native" else f"EngineMount_{binary}.fmu"
    return build_fmu.build(HERE.parent / "dist" / name, binary=binary)


# --- the three ways of evaluating one steady-state cycle -------------------------------------------
def textbook_cycle(values: dict) -> float:
    """Peak over one steady-state cycle with the per-step textbook RK4 loop (from the periodic start)."""
    simulation = Simulation(values)
    model = simulation.model
    n = round(4 * math.pi / (OMEGA * simulation.step))
    start = simulation.physical_state(simulation.state)
    rhs = model_rhs(model, simulation.masses, simulation.lead_angles, OMEGA, simulation.anchor_theta)
    states = textbook_rk4(rhs, start, 0.0, simulation.step, n)
    deflections = (states[:, :6] @ model.mount_output.T).reshape(-1, 3, 3)
    return float(np.sqrt((deflections ** 2).sum(axis=2)).max())


def in_process(values: dict, omega: float = OMEGA, objective: str = DEFAULT_OBJECTIVE) -> float:
    """The objective (a peak output; the optimiser's default unless given) of one steady-state cycle."""
    simulation = Simulation(values, omega=omega)
    simulation.advance(4 * math.pi / omega)
    return simulation.peak_value(PEAK_OUTPUTS.index(objective))


def time_studies(cases, repeats: int, unbalanced: float) -> tuple[dict, dict]:
    """Each case ``(key, evaluator, config)`` run as a whole study ``repeats`` times, the cases
    interleaved (so that a busy spell of the machine hits them alike): the wall times per key
    and the FMU evaluations of each key's study."""
    import tempfile

    from optimize.study import Study, run_study

    times, evaluations = {key: [] for key, _, _ in cases}, {}
    for _ in range(repeats):
        for key, evaluator, config in cases:
            with tempfile.TemporaryDirectory() as directory:
                study = Study(config, Path(directory), unbalanced)
                start = time.perf_counter()
                run_study(study, evaluator)
                times[key].append(time.perf_counter() - start)
                evaluations[key] = sum(r.optimizer.nfev for r in study.runs)
    return times, evaluations


def paired(first, second, repeats: int) -> tuple[float, float, list[float]]:
    """Median seconds of ``first()`` and of ``second()`` (each returns its own seconds per call),
    timed one after the other in every repeat, and the per-repeat ratios first / second: a busy
    spell of the shared machine hits both sides of a ratio alike."""
    a, b, ratios = [], [], []
    for _ in range(repeats):
        a.append(first())
        b.append(second())
        ratios.append(a[-1] / b[-1])
    return statistics.median(a), statistics.median(b), ratios


def ratio_text(ratios: list[float], target: str) -> str:
    return (f"{statistics.median(ratios):,.0f}x faster (median of {len(ratios)} paired ratios, range "
            f"{min(ratios):,.0f}-{max(ratios):,.0f}; target {target})")


def section_solver(args, out):
    designs = random_designs(400, seed=1)
    values = [design_values(d) for d in designs]
    check = abs(textbook_cycle(values[0]) / in_process(values[0], objective="peak_mount_displacement") - 1.0)
    # every repeat: the textbook loop once, then the 400 designs (so each ratio is of one moment)
    textbook, warm, ratios = paired(lambda: median_seconds(lambda: textbook_cycle(values[0]), 1),
                                    lambda: median_seconds(lambda: [in_process(v) for v in values], 1) / len(values),
                                    args.repeats_slow)
    omegas = iter(OMEGA + 1e-6 * np.arange(1, 10_000))  # a new speed each time: nothing cached

    def cold_once():
        in_process(values[0], omega=next(omegas))

    cold = median_seconds(cold_once, repeats=args.repeats, number=5)
    out.append(("solver", "textbook per-step RK4 loop, one cycle", fmt(textbook), ""))
    out.append(("solver", "in-process, new design (cycle basis cached; 400 designs)", fmt(warm),
                ratio_text(ratios, ">= 20,000x")))
    out.append(("solver", "in-process, new speed (cycle computed from scratch)", fmt(cold),
                f"{textbook / cold:.0f}x faster (target >= 50x)"))
    out.append(("solver", "relative difference of the two peaks", f"{check:.1e}", ""))
    return {"textbook": textbook, "warm": warm, "cold": cold}


class FMUEvaluations:
    """The optimiser's hot path, exactly: optimize.fmu.driver.FMUDriver.peak reading the default
    objective (what DesignEvaluator.evaluate does per design and speed)."""

    def __init__(self, fmu: Path, calls_from_c: bool = True):
        from optimize.fmu.driver import FMUDriver

        os.environ["ENGINE_MOUNT_FMU_QUIET"] = "1"
        self.driver = FMUDriver(fmu, calls_from_c=calls_from_c)
        self.objective = self.driver.references([DEFAULT_OBJECTIVE])

    def evaluate(self, design, horizon=CYCLE):
        return self.driver.peak(design, horizon, None, self.objective)[0]

    def evaluate_at_speed(self, design, omega):
        return self.driver.peak(design, 4 * math.pi / omega, omega, self.objective)[0]


def section_a_b(args, out, fmu: Path, solver_times):
    evaluations = FMUEvaluations(fmu)
    # the same driver with its seven calls through ctypes (what it does where
    # optimize.fmu._design_calls was not built): the baseline of the calls from C
    through_ctypes = FMUEvaluations(fmu, calls_from_c=False)
    designs = random_designs(400, seed=2)
    values = [design_values(d) for d in designs]
    expected = [in_process(v) for v in values]
    assert [evaluations.evaluate(d) for d in designs] == expected  # the same doubles
    assert [through_ctypes.evaluate(d) for d in designs] == expected
    # every repeat: the textbook loop once, the designs through the FMU, the same in-process
    textbook, fmu_warm, process_warm, to_fmu, to_process, fmu_over = [], [], [], [], [], []
    ctypes_warm, ctypes_over, c_gain = [], [], []
    for _ in range(args.repeats):
        textbook.append(median_seconds(lambda: textbook_cycle(values[0]), 1))
        fmu_warm.append(median_seconds(lambda: [evaluations.evaluate(d) for d in designs], 1) / len(designs))
        process_warm.append(median_seconds(lambda: [in_process(v) for v in values], 1) / len(designs))
        ctypes_warm.append(median_seconds(lambda: [through_ctypes.evaluate(d) for d in designs], 1) / len(designs))
        to_fmu.append(textbook[-1] / fmu_warm[-1])
        to_process.append(textbook[-1] / process_warm[-1])
        fmu_over.append(fmu_warm[-1] / process_warm[-1])
        ctypes_over.append(ctypes_warm[-1] / process_warm[-1])
        c_gain.append(ctypes_warm[-1] / fmu_warm[-1])
    through_ctypes.driver.close()
    textbook, fmu_warm, process_warm, ctypes_warm = map(statistics.median, (textbook, fmu_warm, process_warm,
                                                                            ctypes_warm))
    speeds = iter(OMEGA + 1e-6 * np.arange(1, 100_000))
    fmu_cold, process_cold = [], []
    for _ in range(args.repeats):
        fmu_cold.append(median_seconds(lambda: evaluations.evaluate_at_speed(designs[0], next(speeds)), 1, 10))
        process_cold.append(median_seconds(lambda: in_process(values[0], omega=next(speeds)), 1, 10))
    cold_over = [f / p for f, p in zip(fmu_cold, process_cold)]
    fmu_cold, process_cold = statistics.median(fmu_cold), statistics.median(process_cold)
    out.append(("a", "textbook per-step RK4 loop, one cycle", fmt(textbook), ""))
    out.append(("a", "FMU through the driver, new design (reset, set, init, one do_step, get; 400 designs)",
                fmt(fmu_warm), ratio_text(to_fmu, ">= 10,000x")))
    out.append(("a", "in-process, new design (the same designs)", fmt(process_warm),
                ratio_text(to_process, ">= 20,000x")))
    out.append(("a", "FMU through the driver, new speed (cycle computed from scratch)", fmt(fmu_cold),
                f"{textbook / fmu_cold:.0f}x faster"))
    out.append(("b", "in-process, new design", fmt(process_warm), ""))
    out.append(("b", "FMU / in-process, new design", f"{statistics.median(fmu_over):.2f}x",
                f"median of {len(fmu_over)} paired ratios, range {min(fmu_over):.2f}-{max(fmu_over):.2f}; FMI layer "
                f"+{fmt(fmu_warm - process_warm)} per evaluation (target <= 1.5x)"))
    out.append(("b", "the same, the driver's seven calls through ctypes (no optimize.fmu._design_calls)",
                f"{statistics.median(ctypes_over):.2f}x",
                f"median of {len(ctypes_over)} paired ratios, range {min(ctypes_over):.2f}-{max(ctypes_over):.2f}; "
                f"{fmt(ctypes_warm)} per evaluation, FMI layer +{fmt(ctypes_warm - process_warm)}"))
    out.append(("b", "ctypes path / calls from C, new design", f"{statistics.median(c_gain):.2f}x",
                f"median of {len(c_gain)} paired ratios, range {min(c_gain):.2f}-{max(c_gain):.2f}"))
    out.append(("b", "in-process, new speed", fmt(process_cold), ""))
    out.append(("b", "FMU / in-process, new speed", f"{statistics.median(cold_over):.2f}x",
                f"median of {len(cold_over)} paired ratios (target <= 1.3x)"))
    return {"fmu_warm": fmu_warm, "process_warm": process_warm, "fmu_cold": fmu_cold, "process_cold": process_cold}


def section_c(args, out):
    design = design_values(random_designs(1, seed=3)[0])
    steady = Simulation(design)
    steady.advance(CYCLE)
    target = steady.peak
    step = steady.step
    # the shortest from-rest run whose last-cycle peak is within 0.5 % of the steady state
    for cycles in range(1, 2000):
        run = Simulation({**design, "start_in_steady_state": False, "solver_step": step,
                          "settle_time": (cycles - 1) * CYCLE})
        run.advance(cycles * CYCLE)
        agreement = abs(run.peak / target - 1.0)
        if agreement <= 5e-3:
            break
    speeds = iter(OMEGA + 1e-6 * np.arange(1, 100_000))

    def steady_cold():
        omega = next(speeds)
        simulation = Simulation(design, omega=omega)
        simulation.advance(4 * math.pi / omega)

    def transient_cold():
        simulation = Simulation({**design, "start_in_steady_state": False, "solver_step": step,
                                 "settle_time": (cycles - 1) * CYCLE}, omega=next(speeds))
        simulation.advance(cycles * CYCLE)

    t_steady = median_seconds(steady_cold, args.repeats, 5)
    t_transient = median_seconds(transient_cold, max(3, args.repeats // 2))
    out.append(("c", f"from rest: {cycles} cycles ({cycles * CYCLE:.2f} s) until the last-cycle peak is "
                     f"within 0.5 %", fmt(t_transient), f"agreement {100 * agreement:.3f} %"))
    out.append(("c", "steady state, one cycle (computed from scratch)", fmt(t_steady),
                f"{t_transient / t_steady:.0f}x faster"))
    return {"cycles": cycles, "agreement": agreement, "steady": t_steady, "transient": t_transient}


def load_average() -> str:
    return "load average " + ", ".join(f"{v:.1f}" for v in os.getloadavg())


def _spin(_=None) -> float:
    start = time.perf_counter()
    total = 0
    for k in range(3_000_000):
        total += k
    return time.perf_counter() - start


def parallel_capacity() -> str:
    """How much of a second core this process gets now: a pure-Python loop alone, then two at
    once in two processes (the machine is shared; its other tenants' share varies by the minute,
    and every "two workers" figure is bounded by this one)."""
    import multiprocessing

    alone = statistics.median(_spin() for _ in range(3))
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        pool.map(_spin, range(2))  # the workers started
        pair = statistics.median(max(pool.map(_spin, range(2))) for _ in range(3))
    return f"two CPU-bound processes at once: {2 * alone / pair:.2f}x the work of one ({alone:.2f} s alone)"


def section_d(args, out, fmu: Path):
    """Study throughput, 2 workers against 1, measured the same way: a pool of one worker process
    and a pool of two (the runs kept in their workers, task after task), and this process alone
    (``--workers 1``, no pickling at all). The three set-ups alternate, repeat after repeat, and
    each figure is the median of the per-repeat ratios (the machine's load drifts). The machine
    is shared: with both cores busy elsewhere a second worker has no core, so the load average is
    printed before and after."""

    from optimize.execution.local import EvaluationSettings, LocalEvaluator, ProcessPoolBackend
    from optimize.fmu.description import ModelInterface
    from optimize.io import file_sha256
    from optimize.study import StudyConfig

    config = StudyConfig(file_sha256(fmu), ModelInterface.read(fmu).design, CYCLE, args.study_iterations, 5, 0,
                         tuple((c, m) for c in (0.6, 0.7, 0.8) for m in (0.03, 0.04, 0.05)))
    settings = EvaluationSettings(str(fmu), CYCLE)
    before = load_average()
    with LocalEvaluator(settings, workers=1) as here, ProcessPoolBackend(settings, 1) as one, \
            ProcessPoolBackend(settings, 2) as two:
        for evaluator in (here, one, two):
            evaluator.evaluate(random_designs(8))  # pool up and FMU loaded before timing
        times, evaluations = time_studies([("here", here, config), (1, one, config), (2, two, config)],
                                          args.repeats_study, 0.018)
        rebuilt = two.resident_rebuilds
    assert evaluations[1] == evaluations[2] == evaluations["here"]
    n = evaluations[1]
    ratios = [a / b for a, b in zip(times[1], times[2])]
    against_here = [a / b for a, b in zip(times["here"], times[2])]
    t_here, t1, t2 = (statistics.median(times[k]) for k in ("here", 1, 2))
    out.append(("d", f"study in this process, --workers 1 ({n} evaluations, {args.study_iterations} iterations x "
                     f"45 runs; {before})", fmt(t_here), f"{n / t_here:.0f} evaluations/s"))
    out.append(("d", "study, a pool of 1 worker process", fmt(t1), f"{n / t1:.0f} evaluations/s"))
    out.append(("d", f"study, a pool of 2 worker processes ({rebuilt} optimisers rebuilt in a worker over "
                     f"{len(times[2])} studies of 45 runs; {load_average()})", fmt(t2),
                f"{n / t2:.0f} evaluations/s; against 1 worker: median of {len(ratios)} paired ratios "
                f"**{statistics.median(ratios):.2f}x** (range {min(ratios):.2f}-{max(ratios):.2f}); against this "
                f"process: {statistics.median(against_here):.2f}x (range {min(against_here):.2f}-"
                f"{max(against_here):.2f}); target >= 1.8x"))
    return {"here": t_here, "one": t1, "two": t2, "evaluations": n, "ratio": statistics.median(ratios)}


def section_e(args, out):
    design = design_values(random_designs(1, seed=4)[0])
    speeds = iter(OMEGA + 1e-6 * np.arange(1, 100_000))
    horizons = [0.1, 0.3, 1.0, 3.0, 10.0]
    horizon_times = []
    for horizon in horizons:
        def once(horizon=horizon):
            simulation = Simulation({**design, "start_in_steady_state": False}, omega=next(speeds))
            simulation.advance(horizon)
        horizon_times.append(median_seconds(once, max(3, args.repeats // 2)))
    steps = [2e-5, 5e-5, 1e-4, 2e-4, 4e-4]
    step_times = []
    for step in steps:
        def once(step=step):
            omega = next(speeds)
            simulation = Simulation({**design, "solver_step": step}, omega=omega)
            simulation.advance(4 * math.pi / omega)
        step_times.append(median_seconds(once, args.repeats, 3))
    horizon_exponent = np.polyfit(np.log(horizons), np.log(horizon_times), 1)[0]
    step_exponent = np.polyfit(np.log(steps), np.log(step_times), 1)[0]
    for horizon, t in zip(horizons, horizon_times):
        out.append(("e", f"from rest, horizon {horizon:g} s ({round(horizon / 1e-4)} steps)", fmt(t),
                    f"{t / horizon_times[0]:.1f}x the 0.1 s run"))
    out.append(("e", "fitted exponent: cost ~ horizon^k", f"k = {horizon_exponent:.2f}", ""))
    for step, t in zip(steps, step_times):
        out.append(("e", f"steady-state cycle, solver_step {step:g} s ({math.ceil(CYCLE / step)} steps)", fmt(t),
                    f"{t / step_times[2]:.2f}x the default step"))
    out.append(("e", "fitted exponent: cost ~ solver_step^k", f"k = {step_exponent:.2f}", ""))
    return {"horizon_exponent": horizon_exponent, "step_exponent": step_exponent}


FIVE_SPEEDS = (100.0, 130.0, 159.0, 200.0, 250.0)  # rad/s


def section_f(args, out, fmu: Path):
    """A robust study (the objective's worst case over five speeds), 2 workers against 1: paired
    repeats as in (d), and the same study at one speed for the cost per speed."""

    from optimize.execution.local import EvaluationSettings, LocalEvaluator
    from optimize.io import file_sha256
    from optimize.study import StudyConfig

    grid = tuple((c, m) for c in (0.6, 0.7, 0.8) for m in (0.03, 0.04, 0.05))
    horizons = tuple(cycle_duration(w) for w in FIVE_SPEEDS)
    from optimize.fmu.description import ModelInterface

    space = ModelInterface.read(fmu).design
    config = StudyConfig(file_sha256(fmu), space, horizons[0], args.study_iterations, 5, 0, grid,
                         speeds=FIVE_SPEEDS, horizons=horizons)
    single = StudyConfig(file_sha256(fmu), space, CYCLE, args.study_iterations, 5, 0, grid, speeds=(OMEGA,),
                         horizons=(CYCLE,))
    settings = EvaluationSettings(str(fmu), horizons[0], speeds=FIVE_SPEEDS, horizons=horizons)
    single_settings = EvaluationSettings(str(fmu), CYCLE, speeds=(OMEGA,), horizons=(CYCLE,))
    with LocalEvaluator(settings, workers=2) as two, LocalEvaluator(settings, workers=1) as one, \
            LocalEvaluator(single_settings, workers=1) as one_speed:
        for evaluator in (one, two, one_speed):
            evaluator.evaluate(random_designs(8))  # pool up, FMU loaded, every speed's cycle cached
        times, evaluations = time_studies([(1, one, config), (2, two, config), ("single", one_speed, single)],
                                          args.repeats_study, 0.0)
    assert evaluations[1] == evaluations[2]
    ratios = [a / b for a, b in zip(times[1], times[2])]
    per_speed = [a / b for a, b in zip(times[1], times["single"])]
    t1, t2, ts = (statistics.median(times[k]) for k in (1, 2, "single"))
    n = evaluations[1] * len(FIVE_SPEEDS)
    out.append(("f", f"study at 1 speed, 1 worker ({evaluations['single']} evaluations)", fmt(ts),
                f"{evaluations['single'] / ts:.0f} evaluations/s"))
    out.append(("f", f"study over 5 speeds, 1 worker ({evaluations[1]} designs x 5 speeds = {n} FMU runs, "
                     f"{args.study_iterations} iterations x 45 runs)", fmt(t1),
                f"{n / t1:.0f} FMU runs/s; {statistics.median(per_speed):.2f}x the one-speed study"))
    out.append(("f", "study over 5 speeds, 2 workers", fmt(t2),
                f"{n / t2:.0f} FMU runs/s; median of {len(ratios)} paired ratios {statistics.median(ratios):.2f}x "
                f"(range {min(ratios):.2f}-{max(ratios):.2f})"))
    # the FMU keeps the cycles of up to eight speeds (fmu_src.model.SEGMENT_CACHE_SIZE); beyond,
    # every batch recomputes them
    designs = random_designs(10, seed=7)
    for count in (1, 8, 9):
        speeds = tuple(np.linspace(100.0, 300.0, count))
        cycle_settings = EvaluationSettings(str(fmu), CYCLE, speeds=speeds,
                                            horizons=tuple(cycle_duration(w) for w in speeds))
        with LocalEvaluator(cycle_settings, workers=1) as evaluator:
            evaluator.evaluate(designs)
            cost = median_seconds(lambda: evaluator.evaluate(designs), args.repeats) / (len(designs) * count)
        out.append(("f", f"one FMU run in batches of 10 designs at {count} speed(s)", fmt(cost), ""))
    return {"one": t1, "two": t2, "single": ts, "ratio": statistics.median(ratios)}


FRESH_IMPORT = """
import time
start = time.perf_counter()
import fmu_src.EngineMount
print(time.perf_counter() - start)
"""

FRESH_INSTANTIATE = """
import sys, time
import fmpy
from fmpy.fmi2 import FMU2Slave
directory = sys.argv[1]
description = fmpy.read_model_description(directory)
slave = FMU2Slave(guid=description.guid, unzipDirectory=directory, modelIdentifier="EngineMount",
                  instanceName="fresh")
start = time.perf_counter()
slave.instantiate()
instantiated = time.perf_counter() - start
slave.setupExperiment(startTime=0.0)
slave.enterInitializationMode()
slave.exitInitializationMode()
slave.doStep(0.0, 1e-3)
first = time.perf_counter() - start
slave.terminate()
slave.freeInstance()
print(instantiated, first)
"""


FRESH_DESIGNS = """
import math, os, statistics, sys, time
os.environ["OPENBLAS_NUM_THREADS"] = "1"
os.environ["ENGINE_MOUNT_FMU_QUIET"] = "1"
import numpy as np
from fmu_src.simulation import PEAK_OUTPUTS, Simulation
from optimize.fmu.description import DEFAULT_OBJECTIVE
from optimize.fmu.driver import FMUDriver
rng = np.random.default_rng(0)
designs = np.column_stack([rng.uniform(0, 1, (500, 4)), rng.uniform(0, 360, (500, 4))])
names = [f"balancer_mass_{j}" for j in range(1, 5)] + [f"balancer_lead_angle_{j}" for j in range(1, 5)]
values = [dict(zip(names, map(float, d))) for d in designs]
quantity = PEAK_OUTPUTS.index(DEFAULT_OBJECTIVE)
cycle = 4 * math.pi / 159.0
def in_process(v):
    simulation = Simulation(v)
    simulation.advance(cycle)
    return simulation.peak_value(quantity)
driver = FMUDriver(sys.argv[1])
references = driver.references([DEFAULT_OBJECTIVE])
def timed(function, items):
    function(items[0])
    times = []
    for _ in range(5):
        start = time.perf_counter()
        for item in items:
            function(item)
        times.append((time.perf_counter() - start) / len(items))
    return statistics.median(times)
print(timed(in_process, values), timed(lambda d: driver.peak(d, cycle, None, references), designs))
"""


def _fresh(code: str, *args, cwd=None) -> list[float]:
    import subprocess

    env = {**os.environ, "PYTHONPATH": str(cwd)} if cwd else None
    result = subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True,
                            check=True, cwd=cwd, env=env)
    return [float(x) for x in result.stdout.split()]


def baseline_tree(revision: str, directory: Path) -> Path:
    """The sources of ``revision`` (git archive), to build and import the baseline from."""
    import subprocess
    import tarfile

    archive = directory / "baseline.tar"
    subprocess.run(["git", "-C", str(HERE.parent), "archive", "-o", str(archive), revision], check=True)
    with tarfile.open(archive) as tar:
        tar.extractall(directory / "tree", filter="data")
    return directory / "tree"


def section_g(args, out, fmu: Path):
    """Start-up in a fresh process: ``import fmu_src.EngineMount`` (the physics and the slave) and
    fmi2Instantiate of the FMU through fmpy (then the first initialisation and step), here and
    at a baseline revision, alternating, median of repeats."""
    import tempfile

    import fmpy

    with tempfile.TemporaryDirectory(prefix="engine_mount_bench_") as directory:
        directory = Path(directory)
        tree = baseline_tree(args.baseline, directory)
        subprocess_build = ("import sys; from optimize.fmu.build import build; "
                            "build(sys.argv[1], binary=sys.argv[2])")
        baseline_fmu = directory / "baseline.fmu"
        _fresh(subprocess_build, baseline_fmu, args.binary, cwd=tree)
        extracted = {"now": fmpy.extract(str(fmu), str(directory / "now")),
                     "baseline": fmpy.extract(str(baseline_fmu), str(directory / "baseline"))}
        imports = {"now": [], "baseline": []}
        instantiate = {"now": [], "baseline": []}
        first = {"now": [], "baseline": []}
        design = {"now": [], "baseline": []}
        driven = {"now": [], "baseline": []}
        fmus = {"now": fmu, "baseline": baseline_fmu}
        for _ in range(args.repeats_slow):
            for key, cwd in (("now", HERE.parent), ("baseline", tree)):
                imports[key].append(_fresh(FRESH_IMPORT, cwd=cwd)[0])
                a, b = _fresh(FRESH_INSTANTIATE, extracted[key])
                instantiate[key].append(a)
                first[key].append(b)
                a, b = _fresh(FRESH_DESIGNS, fmus[key], cwd=cwd)
                design[key].append(a)
                driven[key].append(b)
    figures = {}
    for label, times in (("import fmu_src.EngineMount", imports), ("fmi2Instantiate (fmpy)", instantiate),
                         ("fmi2Instantiate to the first fmi2DoStep", first),
                         ("one new design in-process (500 designs, median of 5)", design),
                         ("one new design through the FMU and FMUDriver.peak", driven)):
        now, base = statistics.median(times["now"]), statistics.median(times["baseline"])
        out.append(("g", f"{label}, fresh process, {args.baseline}", fmt(base), ""))
        out.append(("g", f"{label}, fresh process, this tree", fmt(now),
                    f"{base / now:.2f}x faster" + (" (target <= 0.3 s)" if label.startswith("import") else "")))
        figures[label] = (base, now)
    return figures


# the study command with the runs in its own process only: the helper's share off (the FMU's
# evaluations and the ACA as before round seven), for the paired ratio against the default
_HELPER_OFF = ("import sys\nfrom optimize.execution import local\nlocal.usable_cores = lambda: 1\n"
               "from optimize.cli import entry\nsys.argv[0] = 'engine-mount'\nentry()\n")


def section_study(args, out, fmu: Path):
    """The default study (``engine-mount study --fmu FMU --out DIR``: the ACA runs, the certified
    optimum and the order analysis, the figures), wall time of the command in a fresh process,
    with ``--workers 1`` (the default: the runs in this process and its helper), the same with
    the runs in this process alone, and ``--workers 2``, alternating, median of repeats; all
    must write the same results.json. The load average is printed before and after."""
    import hashlib
    import subprocess
    import tempfile

    engine_mount = Path(sys.executable).with_name("engine-mount")
    before = load_average()
    commands = {1: [str(engine_mount)], "alone": [sys.executable, "-c", _HELPER_OFF], 2: [str(engine_mount)]}
    times: dict = {key: [] for key in commands}
    digests = set()
    for _ in range(args.repeats_study):
        for key, command in commands.items():
            with tempfile.TemporaryDirectory(prefix="engine_mount_study_") as directory:
                start = time.perf_counter()
                subprocess.run([*command, "study", "--fmu", str(fmu), "--no-progress", "--workers",
                                "2" if key == 2 else "1", "--out", str(Path(directory) / "study")], check=True,
                               capture_output=True)
                times[key].append(time.perf_counter() - start)
                digests.add(hashlib.sha256((Path(directory) / "study" / "results.json").read_bytes()).hexdigest())
    assert len(digests) == 1, "the study's results depend on where its runs advance"

    def paired(a, b) -> str:
        ratios = [x / y for x, y in zip(times[a], times[b])]
        return f"median of paired ratios {statistics.median(ratios):.2f}x (range {min(ratios):.2f}-{max(ratios):.2f})"

    rows = ((1, f"the default study, `engine-mount study --out DIR`, fresh process ({before})", ""),
            ("alone", "the same, its runs in the command's process alone (the helper's share off)",
             f"; alone / default: {paired('alone', 1)}"),
            (2, f"the same with `--workers 2` ({load_average()})", f"; --workers 1 / --workers 2: {paired(1, 2)}"))
    for key, label, extra in rows:
        out.append(("study", label, fmt(statistics.median(times[key])),
                    f"range {fmt(min(times[key]))}-{fmt(max(times[key]))} (target <= 5 s){extra}"))
    return {"study": statistics.median(times[1]), "study_alone": statistics.median(times["alone"]),
            "study_2": statistics.median(times[2])}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats (noisier)")
    parser.add_argument("--only", nargs="+", choices=["solver", "a", "b", "c", "d", "e", "f", "g", "study"],
                        default=None)
    parser.add_argument("--baseline", default="main", help="git revision section g compares start-up against")
    parser.add_argument("--binary", choices=["native", "stock"], default="native",
                        help="the FMU's Linux binary: its own (default, what build_fmu.py ships) or pythonfmu's")
    args = parser.parse_args(argv)
    args.repeats = 5 if args.quick else 9
    args.repeats_slow = 3 if args.quick else 5
    args.repeats_study = 3 if args.quick else 7
    args.study_iterations = 10 if args.quick else 20
    wanted = set(args.only or ["solver", "a", "b", "c", "d", "e", "f", "g", "study"])
    os.environ.setdefault("ENGINE_MOUNT_FMU_QUIET", "1")
    rows: list[tuple[str, str, str, str]] = []
    fmu = build_fmu(args.binary) if wanted & {"a", "b", "d", "f", "g", "study"} else None
    print(f"machine: {platform.platform()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"numpy {np.__version__}, FMU binary: {args.binary}; {parallel_capacity()}", flush=True)
    solver = section_solver(args, rows) if "solver" in wanted else None
    if wanted & {"a", "b"}:
        section_a_b(args, rows, fmu, solver)
    if "c" in wanted:
        section_c(args, rows)
    if "d" in wanted:
        section_d(args, rows, fmu)
    if "e" in wanted:
        section_e(args, rows)
    if "f" in wanted:
        section_f(args, rows, fmu)
    if "g" in wanted:
        section_g(args, rows, fmu)
    if "study" in wanted:
        section_study(args, rows, fmu)
    print("\n| section | measurement | median | ratio |\n|---|---|---|---|")
    for row in rows:
        print("| " + " | ".join(row) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
