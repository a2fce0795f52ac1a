"""EngineMount in a system: SpeedProfile.fmu drives its omega, as an .ssp and an OSP structure.

    .venv/bin/python docs/examples/system.py [--speed 159] [--out system/]

Builds both FMUs (optimize/fmu/system/), writes EngineOnMounts.ssp and osp/OspSystemStructure.xml,
runs the system in libcosim (both structures) and in fmpy.ssp, and the FMU alone in fmpy at the same
speed, and prints the peaks of each: they are the same numbers (docs/fmi-tools.md, "EngineMount in a
system").
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from types import SimpleNamespace

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from fmpy import simulate_fmu
from fmpy.ssp.simulation import simulate_ssp
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level

from optimize.fmu import system
from optimize.fmu.build import build


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--speed", type=float, default=159.0, help="engine speed [rad/s] (default 159)")
    parser.add_argument("--stop-time", type=float, default=0.16, help="simulated time [s] (default 0.16)")
    parser.add_argument("--out", type=Path, default=Path("system"), help="directory for the files (default system/)")
    args = parser.parse_args(argv)
    log_output_level(CosimLogLevel.WARNING)
    engine = build(args.out / "EngineMount.fmu")
    speed = system.build_speed_profile(args.out / "SpeedProfile.fmu")
    values = {"speed": args.speed}
    ssp = system.write_ssp(engine, speed, args.out / "EngineOnMounts.ssp", args.stop_time, speed_values=values)
    osp = system.write_osp(engine, speed, args.out / "osp", speed_values=values)
    rows = {"libcosim, OspSystemStructure.xml": system.run_libcosim(osp, args.stop_time),
            "libcosim, .ssp": system.run_libcosim(ssp, args.stop_time)}
    # fmpy.ssp ignores the SSD's parameter bindings: the speed goes in as its parameter_set
    parameters = SimpleNamespace(parameters=[SimpleNamespace(name=f"{system.SPEED}.speed", value=args.speed)])
    result = simulate_ssp(str(ssp), stop_time=args.stop_time, step_size=system.STEP, parameter_set=parameters)
    rows["fmpy.ssp, .ssp"] = {name: float(result[f"{system.ENGINE}.{name}"][-1]) for name in system.PEAKS}
    alone = simulate_fmu(str(engine), stop_time=args.stop_time, step_size=system.STEP, output_interval=system.STEP,
                         start_values={"omega": args.speed}, output=list(system.PEAKS))
    rows["the FMU alone (fmpy)"] = {name: float(alone[name][-1]) for name in system.PEAKS}
    print(f"| run at {args.speed:g} rad/s | " + " | ".join(system.PEAKS) + " |")
    print("|---" * (len(system.PEAKS) + 1) + "|")
    for name, peaks in rows.items():
        print(f"| {name} | " + " | ".join(f"{peaks[p]:.10g}" for p in system.PEAKS) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
