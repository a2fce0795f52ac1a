"""Where one design evaluation's time goes, layer by layer, measured side by side in one process:

1. in-process: ``Simulation(values)``, ``advance`` one cycle, ``peak_value`` (the physics alone);
2. the slave called from Python: ``EngineMount`` (the class the FMU runs) reset in place, set,
   initialised, stepped and read by its Python methods (the slave's own work on top of 1);
3. the seven FMI calls inline: the FMU's library, called with ctypes objects made once and no
   argument converters (what the C bridge and ctypes add on top of the slave);
4. ``FMUDriver.peak``: the project's driver, its seven calls made from C
   (optimize.fmu._design_calls; one Python call instead of 3's seven ctypes calls);
5. ``FMUDriver.peak`` through ctypes (``calls_from_c=False``, what the driver does where that
   module was not built: 3 plus the driver's own Python).

    .venv/bin/python bench/driver_path.py [--fmu EngineMount.fmu] [--repeats 11] [--number 400] [--wall]

Every repeat times the four one after the other over the same designs (all four give the same
doubles, checked). Prints the median time per design of each, what each layer adds, and the
median of the paired ratios of the driver to the inline calls and to in-process. By default the
times are the thread's CPU time, which a shared machine disturbs much less than the wall clock
(``--wall`` for the wall clock). Run it on two checkouts to compare them.
"""
from __future__ import annotations

import os

for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")
os.environ.setdefault("ENGINE_MOUNT_FMU_QUIET", "1")

import argparse  # noqa: E402
import ctypes  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from fmpy.fmi2 import fmi2Real, fmi2ValueReference  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # the checkout

from fmu_src import parameters as P  # noqa: E402
from fmu_src.EngineMount import _VR, EngineMount  # noqa: E402
from fmu_src.simulation import PEAK_OUTPUTS, Simulation  # noqa: E402
from optimize.fmu.description import DEFAULT_OBJECTIVE, cycle_duration  # noqa: E402
from optimize.fmu.driver import FMUDriver  # noqa: E402

OMEGA = 159.0
NAMES = P.DESIGN_PARAMETERS[:8]  # the paper's design: four masses, four lead angles


def inline_calls(driver: FMUDriver, horizon: float, reference: int):
    """The seven FMI calls of one design on the driver's instance, each status checked, nothing else."""
    dll = driver._slave.dll  # noqa: SLF001 - the bench's baseline
    reset, set_real, setup, enter, exit_, do_step, get_real = (dll[name] for name in (
        "fmi2Reset", "fmi2SetReal", "fmi2SetupExperiment", "fmi2EnterInitializationMode",
        "fmi2ExitInitializationMode", "fmi2DoStep", "fmi2GetReal"))
    component = ctypes.c_void_p(driver._slave.component)  # noqa: SLF001
    vr_array = (fmi2ValueReference * len(NAMES))(*(driver.interface.variables[n].value_reference for n in NAMES))
    values, count = (fmi2Real * len(NAMES))(), ctypes.c_size_t(len(NAMES))
    out_vr, out, one = (fmi2ValueReference * 1)(reference), (fmi2Real * 1)(), ctypes.c_size_t(1)
    zero, step = ctypes.c_double(0.0), ctypes.c_double(horizon)

    def once(design) -> float:
        values[:] = design
        for status in (reset(component), set_real(component, vr_array, count, values),
                       setup(component, 0, zero, zero, 0, zero), enter(component), exit_(component),
                       do_step(component, zero, step, 1), get_real(component, out_vr, one, out)):
            if status > 1:
                raise RuntimeError(status)
        return out[0]

    return once


def slave_calls(horizon: float):
    """The same seven steps on an EngineMount object of this process, by its Python methods."""
    slave = EngineMount(instance_name="bench", resources=None, fmi2_status_codes=True)
    vrs, out = [_VR[n] for n in NAMES], [_VR[DEFAULT_OBJECTIVE]]

    def once(design) -> float:
        slave._fmi2_reset()  # noqa: SLF001 - what the FMU's binary calls at fmi2Reset
        slave.set_real(vrs, design)
        slave.setup_experiment(0.0, None, None)
        slave.enter_initialization_mode()
        slave.exit_initialization_mode()
        slave.do_step(0.0, horizon)
        return slave.get_real(out)[0]

    return once


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fmu", type=Path, default=None)
    parser.add_argument("--repeats", type=int, default=11)
    parser.add_argument("--number", type=int, default=400, help="designs per repeat")
    parser.add_argument("--wall", action="store_true", help="the wall clock instead of the thread's CPU time")
    args = parser.parse_args()
    fmu = args.fmu
    if fmu is None:
        from optimize.fmu.build import build

        fmu = build(Path(tempfile.mkdtemp()) / "EngineMount.fmu", binary="native")
    clock = time.perf_counter if args.wall else time.thread_time
    horizon = cycle_duration(OMEGA)
    rng = np.random.default_rng(0)
    designs = np.column_stack([rng.uniform(0, 1, (args.number, 4)), rng.uniform(0, 360, (args.number, 4))])
    lists = [d.tolist() for d in designs]
    values = [dict(zip(NAMES, d)) for d in lists]
    quantity = PEAK_OUTPUTS.index(DEFAULT_OBJECTIVE)

    def in_process(v) -> float:
        simulation = Simulation(v, omega=OMEGA)
        simulation.advance(horizon)
        return simulation.peak_value(quantity)

    with FMUDriver(fmu) as driver, FMUDriver(fmu, calls_from_c=False) as by_ctypes:
        references = driver.references([DEFAULT_OBJECTIVE])
        driver.peak(designs[0], horizon, None, references)  # the instance is no longer fresh: every path resets
        by_ctypes.peak(designs[0], horizon, None, references)
        cases = {"in-process (Simulation, advance, peak_value)": (in_process, values),
                 "the slave called from Python": (slave_calls(horizon), lists),
                 "the seven FMI calls inline": (inline_calls(driver, horizon, references[0]), lists),
                 "FMUDriver.peak": (lambda d: driver.peak(d, horizon, None, references)[0], designs),
                 "FMUDriver.peak through ctypes": (lambda d: by_ctypes.peak(d, horizon, None, references)[0],
                                                   designs)}
        expected = [in_process(v) for v in values]
        for label, (function, items) in cases.items():
            assert [function(x) for x in items] == expected, label  # the same doubles on every path
        times: dict[str, list[float]] = {label: [] for label in cases}
        for _ in range(args.repeats):
            for label, (function, items) in cases.items():
                started = clock()
                for item in items:
                    function(item)
                times[label].append((clock() - started) / len(items))
    medians = {label: statistics.median(t) for label, t in times.items()}
    kind = "wall clock" if args.wall else "CPU time"
    print(f"| layer ({args.number} designs, median of {args.repeats}, {kind}) | per design | added by the layer |")
    print("|---|---:|---:|")
    # what each layer adds to the one it is built on (the C path and the ctypes path both on 2)
    below = {"the slave called from Python": "in-process (Simulation, advance, peak_value)",
             "the seven FMI calls inline": "the slave called from Python",
             "FMUDriver.peak": "the slave called from Python",
             "FMUDriver.peak through ctypes": "the seven FMI calls inline"}
    for label, value in medians.items():
        added = f"+{(value - medians[below[label]]) * 1e6:.1f} us" if label in below else ""
        print(f"| {label} | {value * 1e6:.1f} us | {added} |")
    driver_t, ctypes_t, process_t = (times[k] for k in ("FMUDriver.peak", "FMUDriver.peak through ctypes",
                                                         "in-process (Simulation, advance, peak_value)"))
    print(f"\nFMUDriver.peak / in-process: {statistics.median(d / p for d, p in zip(driver_t, process_t)):.3f}x; "
          f"through ctypes / in-process: {statistics.median(d / p for d, p in zip(ctypes_t, process_t)):.3f}x; "
          f"through ctypes / from C: {statistics.median(c / d for c, d in zip(ctypes_t, driver_t)):.3f}x "
          "(medians of paired repeats)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
