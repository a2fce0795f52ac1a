"""``engine-mount sweep --omega LOW:HIGH:N | --rpm LOW:HIGH:N [--design RESULTS_DIR] [--set NAME=VALUE ...]
--out DIR``."""
from __future__ import annotations

from pathlib import Path

from .. import sweep
from ..designs import reference_label
from .common import (
    UsageError,
    add_fmu_option,
    add_out_options,
    add_set_option,
    add_speed_option,
    add_workers_option,
    fixed_parameters,
    output_directory,
    read_interface,
    report_errors,
    resolve_fmu,
    speed_option,
    study_design,
)

RESERVED = {name: f"the sweep sets {name} itself (each speed of --omega in steady state, over one whole cycle)"
            for name in sweep.SWEEP_SETTINGS}


def register(parser, command: str) -> None:
    add_speed_option(parser, "LOW:HIGH:N", "N equally spaced speeds from LOW to HIGH (LOW > 0, HIGH > LOW, "
                     "N >= 2)", required=True)
    parser.add_argument("--design", type=Path, default=None, metavar="RESULTS_DIR",
                        help="also sweep the best design of this study or run (its results.json); its fixed "
                             "parameters apply too, --set overrides them")
    add_fmu_option(parser)
    add_set_option(parser, " (not omega, start_in_steady_state or settle_time, which the sweep sets)")
    add_workers_option(parser)
    add_out_options(parser, "sweep.csv, sweep.png, sweep.json")
    parser.set_defaults(func=lambda args: report_errors("sweep", run, args))


def speed_range(args) -> tuple[float, float, int]:
    """(LOW, HIGH [rad/s], N) of --omega LOW:HIGH:N or --rpm LOW:HIGH:N (checked in the unit given)."""
    option, text, factor = speed_option(args)
    try:
        low, high, count = sweep.parse_speed_range(text, "rpm" if option == "--rpm" else "rad/s")
    except ValueError as error:
        raise UsageError(f"{option} {error}") from None
    return factor * low, factor * high, count


def run(args) -> int:
    low, high, count = speed_range(args)
    fmu = resolve_fmu(args.fmu)
    interface = read_interface(fmu)
    study, fixed, space = study_design(args.design, interface, "sweep")
    fixed.update(fixed_parameters(interface, args.fixed, RESERVED, preset=args.preset))
    designs = {reference_label(space): space.unbalanced}
    if study is not None:
        designs["design"] = study.design
    try:
        result = sweep.run_sweep(fmu, fixed, sweep.speeds(low, high, count), designs, workers=args.workers,
                                 space=space)
    except sweep.SweepError as error:  # the message names the speed
        raise UsageError(f"the FMU rejects these settings: {error.message}") from None
    natural = sweep.natural_frequencies(fixed)
    metadata = sweep.sweep_metadata(result, fmu, fixed, natural, study.record(space) if study else None,
                                    getattr(args, "preset", None))
    with output_directory(args.out, args.overwrite, "sweep.csv") as out:
        sweep.write_sweep(out, result, metadata, natural)
    dynamic = result.outputs.index("peak_dynamic_mount_displacement")
    for label, peaks in result.peaks.items():
        print(f"{label}: peak dynamic mount displacement {1e3 * peaks[:, dynamic].min():.4f} to "
              f"{1e3 * peaks[:, dynamic].max():.4f} mm over {low * sweep.RPM_PER_RAD_S:.0f} to "
              f"{high * sweep.RPM_PER_RAD_S:.0f} rpm ({low:g} to {high:g} rad/s, {count} speeds)")
    print(f"Results in {out}/: sweep.csv, sweep.png, sweep.json, report.html")
    return 0
