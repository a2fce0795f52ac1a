"""``engine-mount campbell --rpm LOW:HIGH:N | --omega LOW:HIGH:N [--design RESULTS_DIR] [--set NAME=VALUE ...]
--out DIR``."""
from __future__ import annotations

from pathlib import Path

from .. import campbell, sweep
from ..designs import reference_label
from .common import (
    UsageError,
    add_fmu_option,
    add_out_options,
    add_set_option,
    add_speed_option,
    fixed_parameters,
    output_directory,
    read_interface,
    report_errors,
    resolve_fmu,
    study_design,
)
from .sweep import speed_range

RESERVED = {name: f"the order map sets {name} itself (each speed in steady state, over one whole cycle)"
            for name in sweep.SWEEP_SETTINGS}


def register(parser, command: str) -> None:
    add_speed_option(parser, "LOW:HIGH:N", "N equally spaced speeds from LOW to HIGH (LOW > 0, HIGH > LOW, "
                     "N >= 2)", required=True)
    parser.add_argument("--design", type=Path, default=None, metavar="RESULTS_DIR",
                        help="also track the orders of the best design of this study or run (its results.json); "
                             "its fixed parameters apply too, --set overrides them")
    add_fmu_option(parser)
    add_set_option(parser, " (not omega, start_in_steady_state or settle_time, which the map sets)")
    add_out_options(parser, "campbell.csv, campbell_*.png, campbell.json, report.html")
    parser.set_defaults(func=lambda args: report_errors("campbell", run, args))


def run(args) -> int:
    low, high, count = speed_range(args)
    fmu = resolve_fmu(args.fmu)
    interface = read_interface(fmu)
    study, fixed, space = study_design(args.design, interface, "campbell")
    if reference_label(space) != "unbalanced":
        raise UsageError(f"--design {args.design}: the study varies {', '.join(space.names)}; the Campbell "
                         "diagram compares balancer designs (crank, lanchester groups) against one set of "
                         "rigid-body modes: fix the study's values with --set (engine-mount modes --design lists "
                         "a mount design's), or use engine-mount sweep --design")
    # --preset arrives with --set (add_set_option) in an installation that has presets
    preset = getattr(args, "preset", None)
    fixed.update(fixed_parameters(interface, args.fixed, RESERVED, **({"preset": preset} if preset else {})))
    designs = {"unbalanced": space.unbalanced}
    if study is not None:
        designs["design"] = study.design
    try:
        result = campbell.campbell_map(fmu, fixed, sweep.speeds(low, high, count), designs, space=space)
    except campbell.CampbellError as error:
        raise UsageError(f"the FMU rejects these settings: {error}") from None
    metadata = campbell.campbell_metadata(result, fmu, fixed, study.record(space) if study else None, preset)
    with output_directory(args.out, args.overwrite, "campbell.csv") as out:
        campbell.write_campbell(out, result, metadata)
    print(campbell.summary(result))
    print(f"Results in {out}/: campbell.csv, {', '.join(campbell.FIGURES)}, campbell.json, report.html")
    return 0
