"""``engine-mount modes [--preset NAME] [--set NAME=VALUE] [--design RESULTS_DIR] --out DIR``."""
from __future__ import annotations

from pathlib import Path

from .. import modes
from ..io import atomic_write_bytes, atomic_write_json
from .common import UsageError, add_out_options, add_preset_option, output_directory, preset_values, report_errors


def register(parser, command: str) -> None:
    add_preset_option(parser)
    parser.add_argument("--set", dest="fixed", action="append", default=[], metavar="NAME=VALUE",
                        help="set a parameter of the model (engine-mount parameters lists them); repeatable")
    parser.add_argument("--design", type=Path, default=None, metavar="RESULTS_DIR",
                        help="also tabulate the modes of the best design of this study or run (its results.json: "
                             "its fixed parameters and design variables, --preset and --set on top)")
    add_out_options(parser, "modes.json, modes.png")
    parser.set_defaults(func=lambda args: report_errors("modes", run, args))


def run(args) -> int:
    try:
        # the preset under --set, as in run: --set wins
        overrides = {**preset_values(args.preset), **modes.assignments(args.fixed)}
    except modes.ModesError as error:
        raise UsageError(str(error)) from None
    tables = {}
    base = {}
    try:
        if args.design is not None:
            space, study = modes.study_design(args.design)
            base = study.engine_parameters()
            tables["before (the study's fixed parameters)"] = modes.modal_table({**base, **overrides})
            base = {**base, **space.values(study.design)}
        tables["design" if args.design is not None else "modes"] = modes.modal_table({**base, **overrides})
    except modes.ModesError as error:
        raise UsageError(str(error)) from None
    record = {"parameters": {**base, **overrides}, "preset": args.preset, "tables": tables}
    with output_directory(args.out, args.overwrite, "modes.json") as out:
        atomic_write_bytes(out / "modes.png", modes.modes_figure(tables))
        atomic_write_json(out / "modes.json", record)
    print(modes.modes_text(tables))
    print(f"\nResults in {out}/: modes.json, modes.png")
    return 0
