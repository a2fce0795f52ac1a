"""What the subcommands share: option parsers, the FMU option, ``--set``, ``--out`` with
``--overwrite`` and its lock, and one way of reporting errors (one line, exit status 2; a full
disk or another failing system call one line, exit status 1; Ctrl-C or SIGTERM one line, exit
status 130 or 143)."""
from __future__ import annotations

import argparse
import contextlib
import math
import os
import re
import shutil
import sys
from collections.abc import Iterable, Iterator
from pathlib import Path

from ..fmu.description import FMUError, ModelInterface, strict_float, strict_int
from ..interrupts import check, exit_status, reported, verb
from ..io import LOCK_NAME, DirectoryLock, DirectoryLocked, remove_stale_temporaries

# Files an engine-mount command leaves in its --out directory: a directory holding any of them
# is an output of this tool (which --overwrite may replace).
LOCK_FILE = LOCK_NAME
TOOL_OUTPUTS = ("checkpoint.json", "results.json", "comparison.json", "significance.json", "sweep.csv",
                "sweep.json", "orders.json", "campbell.csv", "campbell.json")
EXTRAS = {"distributed": "dask", "dask": "dask"}  # optional module -> the extra that installs it


class UsageError(Exception):
    """Bad input on the command line: reported in one line, exit status 2."""


def report_errors(command: str, function, args, resumable: Path | None = None) -> int:
    """Run a command; bad input becomes one line on stderr and exit status 2, a failing system
    call (a full disk in --out or $TMPDIR, an I/O error) one line and exit status 1, Ctrl-C or
    SIGTERM one line and exit status 130 or 143 (with the way to continue, if ``resumable``
    holds a checkpoint)."""
    try:
        try:
            status = function(args)
        except Exception:
            check()  # after a signal, an error is its interrupt turned into another by a library (pybind11)
            raise
        check()  # a signal whose interrupt was dropped on the way still ends the command as a signal
        return status
    except UsageError as error:
        print(f"engine-mount {command}: error: {error}", file=sys.stderr)
        return 2
    except OSError as error:
        # not the command's fault nor the input's: say which file and why, and what is kept
        where = f" ({error.filename})" if error.filename else ""
        print(f"engine-mount {command}: error: {error.strerror or error}{where}; {_what_is_kept(command, resumable)}",
              file=sys.stderr)
        return 1
    except ModuleNotFoundError as error:
        extra = EXTRAS.get((error.name or "").split(".")[0])
        if extra is None:
            raise
        print(f"engine-mount {command}: error: this needs the optional package {error.name!r}: "
              f"pip install 'engine-mount-aca[{extra}]'", file=sys.stderr)
        return 2
    except KeyboardInterrupt as error:  # Ctrl-C, or SIGTERM (interrupts.Interrupted)
        reported()
        print(f"engine-mount {command}: {verb(error)}; {_what_is_kept(command, resumable)}", file=sys.stderr)
        return exit_status(error)


def _what_is_kept(command: str, resumable: Path | None) -> str:
    if resumable is not None and (resumable / "checkpoint.json").is_file():
        return f"continue with: engine-mount {command} --resume {resumable}"
    return "nothing was saved"


# -- option types --------------------------------------------------------------------------------
def probability(text: str) -> float:
    try:
        value = strict_float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"{value:g} is outside [0, 1]")
    return value


def significance_level(text: str) -> float:
    """A significance level: a number strictly between 0 and 1."""
    try:
        value = strict_float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(f"{value:g} is outside (0, 1): a significance level is a probability "
                                         "strictly between 0 and 1 (0.05 is usual)")
    return value


SCHEDULER_SCHEMES = ("tcp", "tls", "ws", "wss", "ucx", "inproc")


def scheduler_address(text: str) -> str:
    """A Dask scheduler address, SCHEME://HOST:PORT (the scheme one Dask knows, the port a number)."""
    match = re.fullmatch(r"([a-z]+)://(\[[0-9a-fA-F:]+\]|[^\s:/\[\]]+):(\d{1,5})", text.strip())
    if match is None or match.group(1) not in SCHEDULER_SCHEMES or not 0 < int(match.group(3)) < 65536:
        raise argparse.ArgumentTypeError(f"{text!r} is not a scheduler address: give SCHEME://HOST:PORT with SCHEME "
                                         f"one of {', '.join(SCHEDULER_SCHEMES)} and PORT in 1..65535, e.g. "
                                         "tcp://127.0.0.1:8786")
    return text.strip()


def _integer_at_least(text: str, smallest: int) -> int:
    try:
        value = strict_int(text)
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
            value = strict_float(item)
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
                        help="the design variables, groups side by side: crank (default: the paper's four "
                             "balancer masses and lead angles), lanchester (the two second-order balancer shafts' "
                             "unbalances and phases), mounts (the nine mount rates over 0.5-8 x Table 1; in "
                             "compare against the best found, no certificate), e.g. crank,lanchester")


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


def add_out_options(parser: argparse.ArgumentParser, produces: str, resume: str | None = None) -> None:
    """--out (required) and --overwrite; with ``resume`` (its help), --out or --resume DIR, one of
    the two required (the usage line shows that)."""
    if resume is None:
        parser.add_argument("--out", type=Path, required=True, metavar="DIR", help=f"output directory ({produces})")
    else:
        where = parser.add_mutually_exclusive_group(required=True)
        where.add_argument("--out", type=Path, metavar="DIR", help=f"output directory ({produces})")
        where.add_argument("--resume", type=Path, default=None, metavar="DIR", help=resume)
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


def study_design(path: Path | None, interface: ModelInterface, command: str = ""):
    """(the best design of the study in ``path``, its engine parameters checked against the
    FMU, the design space it is a vector of: the one the study recorded, e.g. the shafts or the
    mount rates), or (None, {}, the FMU's default space) without ``--design``. An unfinished
    study's best design so far is used, with a warning that says so."""
    if path is None:
        return None, {}, interface.design
    from ..designs import DesignError, load_study_design

    try:
        space, study = load_study_design(path, default=interface.design)
        unknown = [name for name in space.names if name not in interface.variables]
        if unknown:
            raise DesignError(f"{path}: the study's design variables {unknown} are not parameters of this FMU")
        parameters = study.engine_parameters(interface.convert)
    except DesignError as error:
        raise UsageError(f"--design {error}") from None
    if study.status != "complete":
        print(f"engine-mount {command or 'command'}: warning: --design {path} is an unfinished study (status "
              f"{study.status!r}): using its best design so far; complete it with: engine-mount study --resume "
              f"{path}", file=sys.stderr)
    return study, parameters, space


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


def lock(directory: Path, option: str) -> DirectoryLock:
    """The exclusive lock of an output directory, or a one-line refusal naming its holder."""
    try:
        return DirectoryLock(directory).acquire()
    except DirectoryLocked as error:
        holder = f"process {error.pid}" if error.pid is not None else "another process"
        raise UsageError(f"{option} {str(directory)!r} is in use by {holder} (another engine-mount command writing "
                         "there); wait for it to finish or choose another directory (nothing was changed)") from None


def _replaced_copies(out: Path) -> list[Path]:
    return sorted(out.parent.glob(f".{out.name}.replaced-*"))


def _recover_replaced(out: Path) -> None:
    """Deal with the ``.OUT.replaced-PID`` copy an --overwrite leaves when its process is killed
    (an interrupt it survives puts the copy back itself): if the new command wrote no result, the
    earlier results are put back, else the copy is removed. A copy whose process still runs (its
    lock is held) is left alone."""
    for earlier in _replaced_copies(out):
        pid = earlier.name.rsplit("-", 1)[-1]
        if not pid.isdigit() or not earlier.is_dir():
            continue
        try:
            held = DirectoryLock(earlier).acquire()
        except DirectoryLocked:
            continue
        held.release()
        try:
            if out.is_dir() and _holds_results(out):
                shutil.rmtree(earlier, ignore_errors=True)
            elif not out.exists() or _only_debris(out):
                shutil.rmtree(out, ignore_errors=True)
                earlier.rename(out)
        except OSError:
            continue


def _only_debris(directory: Path) -> bool:
    """True when ``directory`` holds something, and nothing but what this tool leaves when it is killed."""
    debris = [p.name in (LOCK_FILE, ".write-test") or (p.name.startswith(".") and p.name.endswith(".tmp"))
              for p in directory.iterdir()]
    return bool(debris) and all(debris)


@contextlib.contextmanager
def output_directory(out: Path | None, overwrite: bool, what: str) -> Iterator[Path]:
    """The checked, locked ``--out`` directory for a new result. It is refused while another
    command holds its lock, and if it holds an earlier result, unless ``overwrite``: then the
    earlier directory is moved aside and removed once the command has finished, or put back if
    the command ends before it wrote a result. Directories made here are removed again in that
    case, so a rejected run leaves nothing and loses nothing. Stale temporary files of a killed
    command are removed."""
    if out is None:
        raise UsageError(f"--out DIR is required (the directory for {what})")
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {str(out)!r} is not a directory")
    _recover_replaced(out)
    left_by_a_killed_command = out.is_dir() and _only_debris(out)  # (before this command's lock file is in it)
    earlier = None
    held: list[DirectoryLock] = []
    try:
        if out.is_dir():
            held.append(lock(out, "--out"))  # (moves with the directory if it is replaced)
        if out.is_dir() and _holds_results(out):
            if not overwrite:
                found = ", ".join(name for name in TOOL_OUTPUTS if (out / name).exists())
                resume = (f"; it is a study: continue it with --resume {out}" if (out / "checkpoint.json").exists()
                          else "")
                raise UsageError(f"--out {str(out)!r} already holds {found} of an earlier command{resume}; add "
                                 "--overwrite to replace it, or choose another directory (nothing was changed)")
            earlier = out.with_name(f".{out.name}.replaced-{os.getpid()}")
            out.rename(earlier)  # the lock moves with it: nobody else takes the earlier results meanwhile
        first_made = next((p for p in [out, *out.parents][::-1] if not p.exists()), None)
        if first_made is None and earlier is None and left_by_a_killed_command:
            first_made = out  # what a killed command left: removed again if this one writes nothing either
        try:
            out.mkdir(parents=True, exist_ok=True)
            probe = out / ".write-test"
            probe.write_text("")
            probe.unlink()
        except OSError as error:
            if earlier is not None:
                earlier.rename(out)
                earlier = None
            raise UsageError(f"--out {str(out)!r} is not a writable directory: {error.strerror or error}") from None
        try:
            if earlier is not None or not held:  # a new directory: its own lock
                held.append(lock(out, "--out"))
            remove_stale_temporaries(out)
            yield out
        except BaseException:
            if not _holds_results(out):
                if first_made is not None:
                    shutil.rmtree(first_made, ignore_errors=True)
                if earlier is not None:
                    shutil.rmtree(out, ignore_errors=True)
                    earlier.rename(out)
                    earlier = None
            raise
    finally:
        if earlier is not None:  # the new command wrote results (a checkpoint to resume, at least): they stay
            shutil.rmtree(earlier, ignore_errors=True)
        for directory_lock in reversed(held):
            directory_lock.release()


@contextlib.contextmanager
def resume_directory(resume: Path) -> Iterator[Path]:
    """The locked directory of a study to continue: it must hold a checkpoint (nothing is
    created). Stale temporary files of a killed command are removed."""
    _recover_replaced(resume)
    if not (resume / "checkpoint.json").is_file():
        raise UsageError(f"--resume {str(resume)!r}: no checkpoint.json there (was a study started in it?)")
    with lock(resume, "--resume"):
        remove_stale_temporaries(resume)
        yield resume


def refuse_with_resume(args, conflicts: dict[str, str]) -> None:
    """--resume takes the study's settings from its checkpoint: an option given with it that
    would change them (``conflicts``: dest -> what the study has) is refused, by name."""
    if not conflicts:
        return
    options = getattr(args, "given", {}) or {}
    named = [f"{options.get(dest, dest)} ({why})" for dest, why in conflicts.items()]
    raise UsageError(f"--resume continues a study with the settings of its checkpoint; {', '.join(named)} "
                     f"would change them: leave {'it' if len(named) == 1 else 'them'} out, or start a new study with "
                     "--out")
