"""``engine-mount build-fmu [--output PATH] [--fmi-version 3]`` (and ``python build_fmu.py`` in a checkout)."""
from __future__ import annotations

import sys
import warnings
from pathlib import Path

from .common import UsageError, report_errors

DEFAULT_OUTPUT = Path("EngineMount.fmu")
DEFAULT_OUTPUTS = {2: DEFAULT_OUTPUT, 3: Path("EngineMount3.fmu")}


def register(parser, command: str) -> None:
    from ..fmu.build import BINARY_CHOICES, FMI_VERSIONS

    parser.add_argument("--output", "-o", type=Path, default=None,
                        help=f"FMU file to write (default {DEFAULT_OUTPUTS[2]}, or {DEFAULT_OUTPUTS[3]} with "
                             "--fmi-version 3, in the current directory)")
    parser.add_argument("--fmi-version", type=int, choices=FMI_VERSIONS, default=2,
                        help="FMI 2.0 (default) or the FMI 3.0 twin of the same slave and physics (own binary only)")
    parser.add_argument("--binary", choices=BINARY_CHOICES, default="auto",
                        help="Linux binary: the FMU's own (native; auto falls back to pythonfmu's stock binary, with "
                             "a warning, where it cannot be compiled) or pythonfmu's stock one (default auto)")
    parser.add_argument("--reference-results", type=Path, default=None, metavar="CSV",
                        help="also write the outputs of the default experiment as CSV (FMI cross-check layout)")
    parser.set_defaults(func=lambda args: report_errors("build-fmu", run, args))


def run(args) -> int:
    from ..fmu.build import NativeBinaryUnavailable, build, write_reference_results

    warnings.formatwarning = lambda message, category, *rest, **options: f"engine-mount build-fmu: warning: {message}\n"
    try:
        path = build(args.output or DEFAULT_OUTPUTS[args.fmi_version], args.binary, args.fmi_version)
    except NativeBinaryUnavailable as error:
        raise UsageError(str(error)) from None
    except ValueError as error:  # --binary stock with --fmi-version 3
        raise UsageError(str(error)) from None
    except OSError as error:
        raise UsageError(f"--output {str(args.output)!r}: {error.strerror or error}") from None
    print(f"wrote {path}")
    if args.reference_results is not None:
        write_reference_results(path, args.reference_results)
        print(f"wrote {args.reference_results} and {args.reference_results.with_suffix('.opt')}", file=sys.stdout)
    return 0
