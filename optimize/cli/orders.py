"""``engine-mount orders [--design RESULTS_DIR] [--omega W | --rpm R] --out DIR``."""
from __future__ import annotations

import math
from pathlib import Path

from .. import orders
from ..designs import EVALUATION_SETTINGS, paper_design, reference_label
from ..fmu.description import SPEED_INPUT
from ..io import atomic_write_bytes, atomic_write_json, atomic_write_text, file_sha256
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
    speed_option,
    study_design,
)

RESERVED = {name: f"the order analysis sets {name} itself" + (" (use --omega)" if name == SPEED_INPUT else "")
            for name in EVALUATION_SETTINGS}


def register(parser, command: str) -> None:
    parser.add_argument("--design", type=Path, default=None, metavar="RESULTS_DIR",
                        help="also analyse the best design of this study or run (its results.json, label "
                             "'optimum'); its fixed parameters and speed apply too, --set and --omega override them")
    add_speed_option(parser, "W", "engine speed (default: the study's, else the FMU's start value)", type=float)
    add_fmu_option(parser)
    add_set_option(parser, " (not omega, start_in_steady_state or settle_time)")
    add_out_options(parser, "orders.json, orders.png, orders.csv")
    parser.set_defaults(func=lambda args: report_errors("orders", run, args))


def run(args) -> int:
    option, given, factor = speed_option(args)
    unit = "rpm" if option == "--rpm" else "rad/s"
    if given is not None and not (math.isfinite(given) and given > 0.0):
        raise UsageError(f"{option} {given:g}: must be a finite speed > 0 {unit} (a stopped engine has no "
                         "steady cycle)")
    fmu = resolve_fmu(args.fmu)
    interface = read_interface(fmu)
    study, fixed, space = study_design(args.design, interface, "orders")
    omega = None if given is None else factor * given
    if omega is None and study is not None and SPEED_INPUT in study.fixed_parameters:
        omega = float(study.fixed_parameters[SPEED_INPUT])
    fixed.update(fixed_parameters(interface, args.fixed, RESERVED, preset=args.preset))
    if omega is None:
        omega = interface.start_speed()
    designs = {reference_label(space): space.unbalanced}
    if (paper := paper_design(space)) is not None:
        designs[orders.PAPER_LABEL] = paper
    if study is not None:
        designs["optimum"] = study.design
    try:
        analysis = orders.order_analysis(fmu, fixed, omega, designs, space=space)
    except orders.OrderAnalysisError as error:
        raise UsageError(f"the FMU rejects these settings at omega = {omega:g} rad/s: {error.message}") from None
    analysis["fmu"] = str(fmu)
    analysis["fmu_sha256"] = file_sha256(fmu)
    analysis["study_design"] = study.record(space) if study is not None else None
    with output_directory(args.out, args.overwrite, "orders.json") as out:
        atomic_write_bytes(out / "orders.png", orders.orders_figure(analysis))
        atomic_write_text(out / "orders.csv", orders.orders_csv(analysis))
        atomic_write_json(out / "orders.json", analysis)
    print(orders.orders_table(analysis, mount=2))
    print(f"\nResults in {out}/: orders.json, orders.png, orders.csv")
    return 0
