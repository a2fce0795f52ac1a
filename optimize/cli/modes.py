"""``engine-mount modes [--set NAME=VALUE] [--design RESULTS_DIR] --out DIR``."""
from __future__ import annotations

from pathlib import Path

from .. import modes
from ..io import atomic_write_bytes, atomic_write_json
from .common import UsageError, add_fmu_option, add_out_options, output_directory, report_errors


def register(parser, command: str) -> None:
    parser.add_argument("--set", dest="fixed", action="append", default=[], metavar="NAME=VALUE",
                        help="set a parameter of the model (engine-mount parameters lists them); repeatable")
    parser.add_argument("--design", type=Path, default=None, metavar="RESULTS_DIR",
                        help="also tabulate the modes of the best design of this study or run (its results.json: "
                             "its fixed parameters and design variables, --set on top)")
    add_fmu_option(parser)
    add_out_options(parser, "modes.json, modes.png")
    parser.set_defaults(func=lambda args: report_errors("modes", run, args))


def _assignments(texts) -> dict:
    """--set values converted to each parameter's kind (the model checks their ranges)."""
    from fmu_src import parameters

    values = {}
    for text in texts:
        name, separator, value = text.partition("=")
        name = name.strip()
        if not separator or not name:
            raise UsageError(f"--set {text!r}: give NAME=VALUE")
        spec = parameters.SPECS.get(name)
        if spec is None:
            raise UsageError(f"--set {name}={value}: {name} is not a parameter of the model "
                             "(engine-mount parameters lists them)")
        if spec.kind is bool:
            converted = {"true": True, "1": True, "false": False, "0": False}.get(value.strip().lower(), value)
        elif spec.kind is str:
            converted = value
        else:
            try:
                converted = float(value)
            except ValueError:
                raise UsageError(f"--set {name}={value}: {spec.allowed_text()}") from None
        values[name] = converted
    return values


def run(args) -> int:
    overrides = _assignments(args.fixed)
    tables = {}
    base = {}
    try:
        if args.design is not None:
            from .common import read_interface, resolve_fmu, study_design

            interface = read_interface(resolve_fmu(args.fmu))
            study, base = study_design(args.design, interface)
            tables["before (the study's fixed parameters)"] = modes.modal_table({**base, **overrides})
            base = {**base, **interface.design.values(study.design)}
        tables["design" if args.design is not None else "modes"] = modes.modal_table({**base, **overrides})
    except modes.ModesError as error:
        raise UsageError(str(error)) from None
    record = {"parameters": {**base, **overrides}, "tables": tables}
    with output_directory(args.out, args.overwrite, "modes.json") as out:
        atomic_write_bytes(out / "modes.png", modes.modes_figure(tables))
        atomic_write_json(out / "modes.json", record)
    print(modes.modes_text(tables))
    print(f"\nResults in {out}/: modes.json, modes.png")
    return 0
