"""``engine-mount parameters [--json] [--preset NAME] [NAME ...]``: every parameter of the FMU with
its unit, default, allowed range and description, from the model's parameter table (the same
table the FMU registers its variables from and checks every value against); with ``--preset``,
the preset's values in place of the defaults (and only the parameters it sets, unless names are
given)."""
from __future__ import annotations

import json
import sys

from ..parameters import rows, with_preset
from .common import UsageError, add_preset_option, preset_values, report_errors


def register(parser, command: str) -> None:
    parser.add_argument("names", nargs="*", metavar="NAME", help="only these parameters (default: all)")
    parser.add_argument("--json", action="store_true", help="JSON instead of a table")
    add_preset_option(parser)
    parser.set_defaults(func=lambda args: report_errors("parameters", run, args))


def run(args) -> int:
    records = rows()
    if args.preset is not None:
        try:
            records = with_preset(records, args.preset, preset_values(args.preset), keep_all=bool(args.names))
        except ValueError as error:
            raise UsageError(str(error)) from None
    if args.names:
        known = {r["name"]: r for r in records}
        unknown = [n for n in args.names if n not in known]
        if unknown:
            import difflib

            hints = [m for n in unknown for m in difflib.get_close_matches(n, list(known), n=3, cutoff=0.6)]
            raise UsageError(f"unknown parameter(s) {', '.join(unknown)}" + (f"; did you mean {', '.join(hints)}?"
                                                                             if hints else ""))
        records = [known[n] for n in args.names]
    if args.json:
        print(json.dumps(records, indent=1))
        return 0
    if args.preset is not None:
        from ..presets import load

        print(f"preset {args.preset}: {load(args.preset).description}\n")
    width = max(len(r["name"]) for r in records)
    for r in records:
        default = json.dumps(r["default"]) if isinstance(r["default"], (str, bool)) else f"{r['default']:g}"
        unit = f" {r['unit']}" if r["unit"] not in ("", "1") else ""
        flags = ", ".join(f for f, on in (("design variable", r["design_variable"]),
                                          ("tunable while running", r["tunable"] and not r["design_variable"])) if on)
        print(f"{r['name']:<{width}}  {default}{unit}  [{r['kind']}{'; ' + flags if flags else ''}]")
        print(f"{'':<{width}}  allowed: {r['allowed']}")
        print(f"{'':<{width}}  {r['description']}")
    sys.stdout.flush()
    return 0
