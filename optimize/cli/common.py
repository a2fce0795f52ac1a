"""What the subcommands share: option parsers, the FMU option, ``--set``, ``--out`` with
``--overwrite``, and one way of reporting errors (one line, exit status 2; Ctrl-C one line,
exit status 130)."""
from __future__ import annotations

import argparse
import contextlib
import math
import os
import shutil
import sys
from collections.abc import Iterable, Iterator
from pathlib import Path

from ..fmu.description import FMUError, ModelInterface

# Files an engine-mount command leaves in its --out directory: a directory holding any of them
# is an output of this tool (which --overwrite may replace).
TOOL_OUTPUTS = ("checkpoint.json", "results.json", "comparison.json", "significance.json", "sweep.csv",
                "sweep.json", "orders.json", "campbell.csv", "campbell.json")
EXTRAS = {"distributed": "dask", "dask": "dask"}  # optional module -> the extra that installs it


class UsageError(Exception):
    """Bad input on the command line: reported in one line, exit status 2."""


def report_errors(command: str, function, args, resumable: Path | None = None) -> int:
    """Run a command; bad input becomes one line on stderr and exit status 2, Ctrl-C one line
    and exit status 130 (with the way to continue, if ``resumable`` holds a checkpoint)."""
    try:
        return function(args)
    except UsageError as error:
        print(f"engine-mount {command}: error: {error}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as error:
        extra = EXTRAS.get((error.name or "").split(".")[0])
        if extra is None:
            raise
        print(f"engine-mount {command}: error: this needs the optional package {error.name!r}: "
              f"pip install 'engine-mount-aca[{extra}]'", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        if resumable is not None and (resumable / "checkpoint.json").is_file():
            after = f"continue with: engine-mount {command} --resume {resumable}"
        else:
            after = "nothing was saved"
        print(f"engine-mount {command}: interrupted; {after}", file=sys.stderr)
        return 130


# -- option types --------------------------------------------------------------------------------
def probability(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"{value:g} is outside [0, 1]")
    return value


def _integer_at_least(text: str, smallest: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < smallest:
        raise argparse.ArgumentTypeError(f"{value} must be >= {smallest}")
    return value


def positive_int(text: str) -> int:
    return _integer_at_least(text, 1)


def non_negative_int(text: str) -> int:
    return _integer_at_least(text, 0)


def assignment(text: str) -> tuple[str, str]:
    name, separator, value = text.partition("=")
    if not separator or not name.strip():
        raise argparse.ArgumentTypeError(f"{text!r} is not NAME=VALUE")
    return name.strip(), value.strip()


def speeds(text: str, unit: str = "rad/s") -> tuple[float, ...]:
    """W1,W2,... [rad/s, or ``unit``]: finite, > 0 (a steady-state cycle needs a running engine), no repeats."""
    values = []
    for item in text.split(","):
        try:
            value = float(item)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{item.strip()!r} is not a speed in {unit} (give W1,W2,...)") from None
        if not (math.isfinite(value) and value > 0.0):
            raise argparse.ArgumentTypeError(f"{value:g} {unit} is not allowed: every speed must be finite and > 0 "
                                             f"{unit} (a steady-state cycle needs a running engine)")
        if value in values:
            raise argparse.ArgumentTypeError(f"{value:g} {unit} is listed twice")
        values.append(value)
    return tuple(values)


def speeds_rpm(text: str) -> tuple[float, ...]:
    """R1,R2,... [rpm], checked as :func:`speeds`, returned in rad/s."""
    return tuple(RAD_S_PER_RPM * value for value in speeds(text, "rpm"))


RAD_S_PER_RPM = math.pi / 30.0


def add_speed_option(parser: argparse.ArgumentParser, metavar: str, help_text: str, type=str,
                     required: bool = False, rpm_type=None) -> None:
    """``--omega`` [rad/s] or ``--rpm`` (the same in rpm): at most one of the two (exactly one if
    ``required``). With ``rpm_type`` (a parser returning rad/s) --rpm lands in ``args.omega``
    already converted; otherwise ``args.rpm`` holds its text and :func:`speed_option` says which
    was given, for commands that check the value themselves."""
    group = parser.add_mutually_exclusive_group(required=required)
    group.add_argument("--omega", type=type, default=None, metavar=metavar, help=f"{help_text} [rad/s]")
    group.add_argument("--rpm", dest="omega" if rpm_type else "rpm", type=rpm_type or type, default=None,
                       metavar={"W": "R", "W1,W2,...": "R1,R2,..."}.get(metavar, metavar),
                       help="the same in rpm instead of rad/s (1 rpm = pi/30 rad/s)")


def speed_option(args) -> tuple[str, object, float]:
    """(the option given, its value as typed, the factor that turns its unit into rad/s)."""
    if getattr(args, "rpm", None) is not None:
        return "--rpm", args.rpm, RAD_S_PER_RPM
    return "--omega", args.omega, 1.0


# -- shared options ------------------------------------------------------------------------------
def add_fmu_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--fmu", type=Path, default=None,
                        help="the FMU (default: EngineMount.fmu of this installation, built on first use into a "
                             "per-user cache; engine-mount build-fmu writes one elsewhere)")


def add_set_option(parser: argparse.ArgumentParser, restriction: str = "") -> None:
    parser.add_argument("--set", dest="fixed", action="append", type=assignment, default=[], metavar="NAME=VALUE",
                        help="set an FMU parameter for every evaluation; repeatable" + restriction
                             + " (engine-mount parameters lists them)")
    add_preset_option(parser)


def add_preset_option(parser: argparse.ArgumentParser) -> None:
    from .. import presets

    parser.add_argument("--preset", default=None, metavar="NAME",
                        help=f"start from a preset engine ({', '.join(presets.names())}; default: the FMU's own "
                             "defaults, which are the paper's); --set wins over it "
                             "(engine-mount parameters --preset NAME lists its values)")


def add_design_space_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--design-space", default=None, metavar="NAME[,NAME]",
                        help="the design variables: crank (default: the paper's four balancer masses and lead "
                             "angles), lanchester (the two second-order balancer shafts' unbalances and phases), "
                             "or crank,lanchester")


def design_space_groups(text: str | None) -> tuple[str, ...] | None:
    """--design-space NAME[,NAME] as a tuple of group names (None: the FMU's default)."""
    if text is None:
        return None
    return tuple(item.strip() for item in text.split(",") if item.strip()) or ("",)


def preset_values(name: str | None) -> dict:
    """The parameter values of --preset NAME (empty without one)."""
    if name is None:
        return {}
    from ..presets import PresetError, load

    try:
        return load(name).parameters
    except PresetError as error:
        raise UsageError(f"--preset {name}: {error}") from None


def add_workers_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--workers", type=positive_int, default=1,
                        help="worker processes evaluating candidates, each holding one FMU instance (default 1; "
                             "same results)")


def add_out_options(parser: argparse.ArgumentParser, produces: str, required: bool = True) -> None:
    parser.add_argument("--out", type=Path, required=required, metavar="DIR", help=f"output directory ({produces})")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace the results an earlier command left in --out (default: refuse)")


def add_objective_options(parser: argparse.ArgumentParser) -> None:
    """--objective and --omega (run, study, compare)."""
    from ..fmu.description import DEFAULT_OBJECTIVE

    parser.add_argument("--objective", default=DEFAULT_OBJECTIVE, metavar="NAME",
                        help=f"the peak output of the FMU to minimise (default {DEFAULT_OBJECTIVE}; "
                             "peak_mount_displacement is the paper's literal objective)")
    add_speed_option(parser, "W1,W2,...", "engine speeds: a design's value is the worst of the objective over "
                     "these speeds, each at its own steady state (default: the single start speed)",
                     type=speeds, rpm_type=speeds_rpm)


def add_progress_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


# -- the FMU and its parameters ------------------------------------------------------------------
def resolve_fmu(path: Path | None) -> Path:
    """--fmu if given (it must exist), else the cached FMU of this installation."""
    if path is None:
        from ..fmu.cache import cached_fmu

        return cached_fmu(report=lambda text: print(text, file=sys.stderr, flush=True))
    if not path.is_file():
        raise UsageError(f"--fmu {str(path)!r}: no such file (build one with `engine-mount build-fmu --output "
                         f"{path}`, or leave --fmu out to use this installation's)")
    return path


def read_interface(fmu: Path, design_space: str | None = None) -> ModelInterface:
    """The FMU's interface, with the design space of ``--design-space`` (None: the default)."""
    try:
        return ModelInterface.read(fmu, design_space_groups(design_space))
    except FMUError as error:
        prefix = f"--design-space {design_space}: " if design_space is not None and "design space" in str(error) else ""
        raise UsageError(prefix + str(error)) from None


def study_design(path: Path | None, interface: ModelInterface):
    """(the best design of the study in ``path``, its engine parameters checked against the
    FMU), or (None, {}) without ``--design``."""
    if path is None:
        return None, {}
    from ..designs import DesignError, load_best_design

    try:
        study = load_best_design(path, interface.design)
        return study, study.engine_parameters(interface.convert)
    except DesignError as error:
        raise UsageError(f"--design {error}") from None


def objective_of(interface: ModelInterface, name: str) -> str:
    try:
        return interface.check_objective(name)
    except ValueError as error:
        raise UsageError(f"--objective {name}: {error}") from None


def fixed_parameters(interface: ModelInterface, assignments: Iterable[tuple[str, str]],
                     reserved: dict[str, str] | None = None, preset: str | None = None) -> dict:
    """--set values converted to the FMU's types, over the values of ``--preset`` (--set wins);
    a design variable, or a name in ``reserved`` (name -> why the command sets it itself), is
    refused."""
    fixed = {}
    design = set(interface.design.names)
    for name, value in preset_values(preset).items():
        if name in design or (reserved and name in reserved):
            continue  # the optimiser or the command chooses it
        try:
            fixed[name] = interface.convert(name, value)
        except ValueError as error:
            raise UsageError(f"--preset {preset}: {name} = {value!r}: {error}") from None
    for name, value in assignments:
        if name in design:
            raise UsageError(f"--set {name}={value}: {name} is a design variable, chosen by the optimiser")
        if reserved and name in reserved:
            raise UsageError(f"--set {name}={value}: {reserved[name]}")
        try:
            fixed[name] = interface.convert(name, value)
        except ValueError as error:
            raise UsageError(f"--set {name}={value}: {error}") from None
    return fixed


# -- the output directory ------------------------------------------------------------------------
def _holds_results(out: Path) -> bool:
    return any((out / name).exists() for name in TOOL_OUTPUTS)


@contextlib.contextmanager
def output_directory(out: Path | None, overwrite: bool, what: str) -> Iterator[Path]:
    """The checked ``--out`` directory for a new result. It is refused if it holds an earlier
    result, unless ``overwrite``: then the earlier directory is moved aside and removed once the
    command has finished, or put back if the command ends before it wrote a result. Directories
    made here are removed again in that case, so a rejected run leaves nothing and loses nothing."""
    if out is None:
        raise UsageError(f"--out DIR is required (where {what} goes)")
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {str(out)!r} is not a directory")
    earlier = None
    if out.is_dir() and _holds_results(out):
        if not overwrite:
            found = ", ".join(name for name in TOOL_OUTPUTS if (out / name).exists())
            resume = (f"; it is a study: continue it with --resume {out}" if (out / "checkpoint.json").exists()
                      else "")
            raise UsageError(f"--out {str(out)!r} already holds {found} of an earlier command{resume}; add "
                             "--overwrite to replace it, or choose another directory (nothing was changed)")
        earlier = out.with_name(f".{out.name}.replaced-{os.getpid()}")
        out.rename(earlier)
    first_made = next((p for p in [out, *out.parents][::-1] if not p.exists()), None)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as error:
        if earlier is not None:
            earlier.rename(out)
        raise UsageError(f"--out {str(out)!r} is not a writable directory: {error.strerror or error}") from None
    try:
        yield out
    except BaseException:
        if not _holds_results(out):
            if first_made is not None:
                shutil.rmtree(first_made, ignore_errors=True)
            if earlier is not None:
                earlier.rename(out)
        elif earlier is not None:  # the new command wrote results (a checkpoint to resume): they stay
            shutil.rmtree(earlier, ignore_errors=True)
        raise
    if earlier is not None:
        shutil.rmtree(earlier, ignore_errors=True)


def resume_directory(resume: Path, out: Path | None) -> Path:
    """The directory of a study to continue: it must hold a checkpoint (nothing is created)."""
    if out is not None and out.resolve() != resume.resolve():
        raise UsageError(f"--out {out} and --resume {resume} differ; a resumed study stays in its directory")
    if not (resume / "checkpoint.json").is_file():
        raise UsageError(f"--resume {str(resume)!r}: no checkpoint.json there (was a study started in it?)")
    return resume
