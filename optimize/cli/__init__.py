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
import difflib
import importlib
import sys

from .. import interrupts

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
    parser.commands = {}
    for name, (module, help_text) in COMMANDS.items():
        subparser = commands.add_parser(name, help=help_text, description=help_text)
        parser.commands[name] = subparser
        if name == command:
            importlib.import_module(f".{module}", __name__).register(subparser, name)
    return parser


def _options(parser: argparse.ArgumentParser) -> dict[str, str]:
    """dest -> the long option string of each option of ``parser``."""
    return {a.dest: max(a.option_strings, key=len) for a in parser._actions if a.option_strings}


def given_options(parser: argparse.ArgumentParser, tokens: list[str]) -> dict[str, str]:
    """dest -> option string of the options given in ``tokens`` (not left at their defaults): a
    second parse with every default suppressed, so that only what was given lands in it."""
    saved = [(a, a.default) for a in parser._actions]
    saved_defaults = dict(parser._defaults)
    try:
        for action in parser._actions:
            action.default = argparse.SUPPRESS
        parser._defaults.clear()
        namespace, _ = parser.parse_known_args(tokens)
    finally:
        for action, default in saved:
            action.default = default
        parser._defaults.update(saved_defaults)
    options = _options(parser)
    return {dest: options[dest] for dest in vars(namespace) if dest in options}


def unrecognized(parser: argparse.ArgumentParser, extras: list[str]) -> str:
    """argparse's message for arguments it does not know, with the closest option of the command."""
    options = [s for a in parser._actions for s in a.option_strings if s.startswith("--")]
    hints = []
    for extra in extras:
        if extra.startswith("--"):
            close = difflib.get_close_matches(extra.split("=", 1)[0], options, n=1, cutoff=0.6)
            if close:
                hints.append(f"{extra}: did you mean {close[0]}?")
    return f"unrecognized arguments: {' '.join(extras)}" + (f" ({'; '.join(hints)})" if hints else "")


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(command if command in COMMANDS else None)
    args, extras = parser.parse_known_args(argv)
    subparser = parser.commands[args.command]
    if extras:
        subparser.error(unrecognized(subparser, extras))  # the command's usage, not the top level's
    tokens = argv[argv.index(args.command) + 1:]
    args.given = given_options(subparser, tokens)
    return args.func(args)


def entry() -> None:
    """Console-script and ``python -m optimize`` entry. Ctrl-C and SIGTERM are handled from here
    on, before the first heavy import (numpy, scipy, fmpy: the commands import them)."""
    interrupts.install()
    try:
        try:
            status = main()
        except Exception:
            interrupts.check()  # after a signal, an ImportError of a module it interrupted is the signal
            raise
    except KeyboardInterrupt as error:  # before a command took over its own reporting (start-up)
        interrupts.reported()
        command = next((a for a in sys.argv[1:] if not a.startswith("-")), None)
        name = f"engine-mount {command}" if command in COMMANDS else "engine-mount"
        print(f"{name}: {interrupts.verb(error)}; nothing was saved", file=sys.stderr)
        status = interrupts.exit_status(error)
    # the command has ended and said how: a signal now would only interrupt the interpreter's
    # own clean-up (and print from there); the status stands
    interrupts.ignore()
    sys.exit(status)
