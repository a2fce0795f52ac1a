"""Instance life cycles of EngineMount.fmu through fmpy: time per cycle and resident memory.

    .venv/bin/python bench/instances.py [--fmu dist/EngineMount.fmu] [--cycles 1000] [--resets 10000]
                                        [--repeats 3] [--json out.json]

Three loops, each repeated ``--repeats`` times (figures: median over the repeats):

- ``load+instantiate+free``: what ``fmpy.fmi2.FMU2Slave`` does per object: load the library,
  fmi2Instantiate, setup/initialise, one fmi2DoStep, fmi2Terminate, fmi2FreeInstance, unload;
- ``instantiate+free``: the same with the library kept loaded (fmi2Instantiate ... fmi2FreeInstance);
- ``reset``: one instance, fmi2Reset, setup/initialise, one fmi2DoStep.

For each: time per cycle and the resident set size (VmRSS) before and after. The process is warmed
up first (one instance, 20 cycles of each kind), so the figures show growth, not first-use cost.
Growth also shows in ``sys.path`` (pythonfmu 0.7 prepends the FMU's resources/ on every
fmi2Instantiate). The FMU is built with build_fmu.build() if missing.
"""
from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

import fmpy  # noqa: E402
from fmpy.fmi2 import FMU2Slave  # noqa: E402

from optimize.fmu.driver import make_callbacks  # noqa: E402

DEFAULT_FMU = HERE.parent / "dist" / "EngineMount.fmu"
STEP = 0.001


def rss_kib() -> int:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise RuntimeError("no VmRSS in /proc/self/status")


class Bench:
    def __init__(self, fmu: Path):
        self.description = fmpy.read_model_description(str(fmu))
        self.directory = tempfile.mkdtemp(prefix="engine_mount_bench_")
        fmpy.extract(str(fmu), self.directory)
        self.messages: list = []
        self.callbacks = make_callbacks(self.messages)
        self.peak_vr = [next(v.valueReference for v in self.description.modelVariables
                             if v.name == "peak_mount_displacement")]
        self.reference = None

    def slave(self, name="bench") -> FMU2Slave:
        return FMU2Slave(guid=self.description.guid, unzipDirectory=self.directory,
                         modelIdentifier=self.description.coSimulation.modelIdentifier, instanceName=name)

    def _simulate(self, slave: FMU2Slave) -> float:
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        slave.doStep(0.0, STEP)
        value = slave.getReal(self.peak_vr)[0]
        if self.reference is None:
            self.reference = value
        elif value != self.reference:
            raise RuntimeError(f"cycle result {value!r} differs from the first {self.reference!r}")
        return value

    def load_instantiate_free(self, n: int) -> None:
        for _ in range(n):
            slave = self.slave()
            slave.instantiate(callbacks=self.callbacks, loggingOn=False)
            self._simulate(slave)
            slave.terminate()
            slave.freeInstance()  # fmi2FreeInstance and unload

    def instantiate_free(self, n: int) -> None:
        slave = self.slave()
        for _ in range(n):
            slave.instantiate(callbacks=self.callbacks, loggingOn=False)
            self._simulate(slave)
            slave.terminate()
            slave.fmi2FreeInstance(slave.component)
        slave.freeLibrary()

    def reset(self, n: int) -> None:
        slave = self._reset_slave
        for _ in range(n):
            slave.reset()
            self._simulate(slave)

    def open_reset_slave(self) -> None:
        self._reset_slave = self.slave("reset")
        self._reset_slave.instantiate(callbacks=self.callbacks, loggingOn=False)


def measure(function, n: int) -> dict:
    before, path_before = rss_kib(), len(sys.path)
    start = time.perf_counter()
    function(n)
    elapsed = time.perf_counter() - start
    after = rss_kib()
    return {"cycles": n, "seconds_per_cycle": elapsed / n, "rss_start_kib": before, "rss_end_kib": after,
            "rss_growth_kib_per_cycle": (after - before) / n, "sys_path_growth": len(sys.path) - path_before}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fmu", type=Path, default=DEFAULT_FMU)
    parser.add_argument("--cycles", type=int, default=1000, help="instantiate/free cycles per repeat")
    parser.add_argument("--resets", type=int, default=10000, help="reset cycles per repeat")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    args = parser.parse_args(argv)
    if not args.fmu.is_file():
        from optimize.fmu import build as build_fmu

        print(f"{args.fmu} does not exist: building it with build_fmu.build()", flush=True)
        build_fmu.build(args.fmu)

    bench = Bench(args.fmu)
    bench.open_reset_slave()
    for loop in (bench.load_instantiate_free, bench.instantiate_free, bench.reset):  # warm up
        loop(20)
    loops = {"load+instantiate+free": (bench.load_instantiate_free, args.cycles),
             "instantiate+free": (bench.instantiate_free, args.cycles),
             "reset": (bench.reset, args.resets)}
    runs: dict[str, list[dict]] = {name: [] for name in loops}
    first_rss = rss_kib()
    for _ in range(args.repeats):
        for name, (function, n) in loops.items():
            runs[name].append(measure(function, n))
    summary = {}
    for name, measurements in runs.items():
        summary[name] = {
            "cycles": measurements[0]["cycles"],
            "median_ms_per_cycle": 1e3 * statistics.median(m["seconds_per_cycle"] for m in measurements),
            "median_rss_growth_kib_per_cycle": statistics.median(m["rss_growth_kib_per_cycle"] for m in measurements),
            "rss_start_kib": measurements[0]["rss_start_kib"], "rss_end_kib": measurements[-1]["rss_end_kib"],
            "sys_path_growth_per_cycle": statistics.median(m["sys_path_growth"] for m in measurements)
                                         / measurements[0]["cycles"],
        }
    print(f"EngineMount.fmu instance cycles through fmpy {fmpy.__version__}, Python {platform.python_version()}, "
          f"{platform.machine()}, median of {args.repeats} repeats (RSS after warm-up: {first_rss / 1024:.1f} MiB)")
    print(f"{'loop':<24}{'cycles':>8}{'ms/cycle':>11}{'RSS start':>12}{'RSS end':>10}{'kiB/cycle':>11}"
          f"{'sys.path/cycle':>16}")
    for name, s in summary.items():
        print(f"{name:<24}{s['cycles']:>8}{s['median_ms_per_cycle']:>11.3f}{s['rss_start_kib'] / 1024:>9.1f} MiB"
              f"{s['rss_end_kib'] / 1024:>6.1f} MiB{s['median_rss_growth_kib_per_cycle']:>11.2f}"
              f"{s['sys_path_growth_per_cycle']:>16.2f}")
    print(f"every cycle gave peak_mount_displacement = {bench.reference!r}; FMU messages: {len(bench.messages)}")
    if args.json is not None:
        args.json.write_text(json.dumps({"summary": summary, "runs": runs}, indent=2), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
