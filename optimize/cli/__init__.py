"""``engine-mount`` (``python -m optimize``): a thin command line over the library.

    engine-mount study --out results/study          # the paper's 3 x 3 grid, 5 runs each
    engine-mount run --crossover 0.6 --mutation 0.05 --out results/run
    engine-mount run --omega 100,159,250 --out results/robust   # worst case over three speeds
    engine-mount study --resume results/study       # continue a study that was stopped
    engine-mount sweep --omega 60:450:40 --out results/sweep
    engine-mount campbell --rpm 800:4000:33 --out results/campbell   # order tracks against rpm
    engine-mount parameters                          # every parameter, unit, default, range
    engine-mount build-fmu --output EngineMount.fmu
    engine-mount doctor                             # can a host without Python run the FMU here?

Each subcommand lives in its own module and is imported only when it runs (or asked for
``--help``), as fmpy's command line does; :mod:`.common` holds the options and errors they share.
"""
from __future__ import annotations

import argparse
import importlib
import sys

# name -> (module in this package, one-line help)
COMMANDS = {
    "run": ("optimise", "one ACA run (or --runs N) at one crossover and mutation probability"),
    "study": ("optimise", "the paper's study: every crossover x mutation pair, several runs each"),
    "compare": ("compare", "the ACA against DE, CMA-ES, Nelder-Mead and random search, and the certified optimum"),
    "significance": ("compare", "Kruskal-Wallis and Mann-Whitney tests over a study's crossover x mutation pairs"),
    "sweep": ("sweep", "steady-state peaks (total, dynamic, dynamic force) against engine speed"),
    "orders": ("orders", "amplitude of each engine order (0.5 .. 8) per mount for the unbalanced engine, "
                         "the paper's Table 2 and a study's best design"),
    "campbell": ("campbell", "order tracks over engine speed per mount and direction, with the rigid-body modes "
                             "(Campbell diagram)"),
    "modes": ("modes", "the rigid-body modes of the block on its mounts: frequencies, kinetic-energy distribution, "
                       "dominant coordinate"),
    "parameters": ("parameters", "every FMU parameter with its unit, default, allowed range and description"),
    "build-fmu": ("build_fmu", "build EngineMount.fmu (the default FMU is built on first use into a per-user cache)"),
    "doctor": ("doctor", "can a host process without Python run the FMU on this machine? Proves it"),
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser; only ``command``'s module is imported to add its options (None: none)."""
    from .. import __version__

    parser = argparse.ArgumentParser(prog="engine-mount", description="Balancer optimisation of EngineMount.fmu "
                                     "with the Ant Colony Algorithm of Ramachandran & Padmanaban, and the tools "
                                     "around the FMU.")
    parser.add_argument("--version", action="version", version=f"engine-mount-aca {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        subparser = commands.add_parser(name, help=help_text, description=help_text)
        if name == command:
            importlib.import_module(f".{module}", __name__).register(subparser, name)
    return parser


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    args = build_parser(command if command in COMMANDS else None).parse_args(argv)
    return args.func(args)


def entry() -> None:
    """Console-script and ``python -m optimize`` entry."""
    sys.exit(main())
