"""``engine-mount modes [--set NAME=VALUE] [--design RESULTS_DIR] --out DIR``."""
from __future__ import annotations

from pathlib import Path

from .. import modes
from ..io import atomic_write_bytes, atomic_write_json
from .common import UsageError, add_out_options, output_directory, report_errors


def register(parser, command: str) -> None:
    parser.add_argument("--set", dest="fixed", action="append", default=[], metavar="NAME=VALUE",
                        help="set a parameter of the model (engine-mount parameters lists them); repeatable")
    parser.add_argument("--design", type=Path, default=None, metavar="RESULTS_DIR",
                        help="also tabulate the modes of the best design of this study or run (its results.json: "
                             "its fixed parameters and design variables, --set on top)")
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


def _study(directory: Path):
    """(design space, best design) of the study or run in ``directory``, from its results.json
    (which records its design space: the balancer discs, the mount rates, ...)."""
    import json

    from ..designs import DesignError, load_best_design
    from ..fmu.description import DesignSpace

    try:
        settings = json.loads((directory / "results.json").read_text(encoding="utf-8"))["settings"]
        space = DesignSpace.from_dict(settings["design_space"])
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise UsageError(f"--design {str(directory)!r}: no results.json with a design space ({error})") from None
    try:
        return space, load_best_design(directory, space)
    except DesignError as error:
        raise UsageError(f"--design {error}") from None


def run(args) -> int:
    overrides = _assignments(args.fixed)
    tables = {}
    base = {}
    try:
        if args.design is not None:
            space, study = _study(args.design)
            base = study.engine_parameters()
            tables["before (the study's fixed parameters)"] = modes.modal_table({**base, **overrides})
            base = {**base, **space.values(study.design)}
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
