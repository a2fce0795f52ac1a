"""``engine-mount doctor [--fmu PATH]``: what a host without Python needs for the FMU, proven."""
from __future__ import annotations

from .common import add_fmu_option, report_errors, resolve_fmu


def register(parser, command: str) -> None:
    add_fmu_option(parser)
    parser.set_defaults(func=lambda args: report_errors("doctor", run, args))


def run(args) -> int:
    from ..doctor import diagnose
    from ..fmu.build import guid_for, source_digest

    fmu = resolve_fmu(args.fmu).resolve()
    return diagnose(fmu, expected_guid=guid_for(source_digest()))
