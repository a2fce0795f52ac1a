"""``python -m optimize`` / ``engine-mount``: a thin command line over the library.

    engine-mount study --out results/study          # the paper's 3 x 3 grid, 5 runs each
    engine-mount run --crossover 0.6 --mutation 0.05 --out results/run
    engine-mount run --omega 100,159,250 --out results/robust   # worst case over three speeds
    engine-mount study --resume results/study       # continue a study that was killed
    engine-mount doctor                             # what a non-Python FMI host needs
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

from .io import atomic_write_text, file_sha256

from . import report
from .evaluation import EvaluationSettings, LocalEvaluator
from .fmu_runner import DEFAULT_OBJECTIVE, DESIGN_NAMES, SPEED_INPUT, FMUError, ModelInterface, cycle_duration
from .study import (PAPER_CROSSOVER, PAPER_MUTATION, UNBALANCED, Study, StudyConfig, StudyError,
                    expected_generations, run_study)

REPOSITORY = Path(__file__).resolve().parent.parent
DEFAULT_FMU = REPOSITORY / "dist" / "EngineMount.fmu"  # where build_fmu.py writes it


class UsageError(Exception):
    """Bad input on the command line: reported in one line, exit status 2."""


def _probability(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"{value:g} is outside [0, 1]")
    return value


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} must be >= 1")
    return value


def _speeds(text: str) -> tuple[float, ...]:
    """W1,W2,... [rad/s]: finite, > 0 (a steady-state cycle needs a running engine), no repeats."""
    speeds = []
    for item in text.split(","):
        try:
            value = float(item)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{item.strip()!r} is not a speed in rad/s (give W1,W2,...)") from None
        if not (math.isfinite(value) and value > 0.0):
            raise argparse.ArgumentTypeError(f"{value:g} rad/s is not allowed: every speed must be finite and > 0 "
                                             "rad/s (a steady-state cycle needs a running engine)")
        if value in speeds:
            raise argparse.ArgumentTypeError(f"{value:g} rad/s is listed twice")
        speeds.append(value)
    return tuple(speeds)


def add_objective_options(parser: argparse.ArgumentParser) -> None:
    """--objective and --omega (run, study, compare)."""
    parser.add_argument("--objective", default=DEFAULT_OBJECTIVE, metavar="NAME",
                        help=f"the peak output of the FMU to minimise (default {DEFAULT_OBJECTIVE}; "
                             "peak_mount_displacement is the paper's literal objective)")
    parser.add_argument("--omega", type=_speeds, default=None, metavar="W1,W2,...",
                        help="engine speeds [rad/s]: a design's value is the worst of the objective over these "
                             "speeds, each at its own steady state (default: the single start speed)")


def _assignment(text: str) -> tuple[str, str]:
    name, separator, value = text.partition("=")
    if not separator or not name.strip():
        raise argparse.ArgumentTypeError(f"{text!r} is not NAME=VALUE")
    return name.strip(), value.strip()


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--fmu", type=Path, default=DEFAULT_FMU,
                        help="the FMU to optimise (default dist/EngineMount.fmu of this repository, built with "
                             "build_fmu.py if missing)")
    parser.add_argument("--iterations", type=_positive_int, default=50, help="ACA iterations per run (default 50)")
    parser.add_argument("--seed", type=int, default=0, help="base seed; run r uses seed + r - 1 (default 0)")
    parser.add_argument("--workers", type=_positive_int, default=1,
                        help="worker processes evaluating candidates, each holding one FMU instance (default 1)")
    parser.add_argument("--out", type=Path, help="output directory (results.json, table2.md/csv, figures)")
    parser.add_argument("--set", dest="fixed", action="append", type=_assignment, default=[], metavar="NAME=VALUE",
                        help="set an FMU parameter (or the start value of omega) for every evaluation; repeatable")
    parser.add_argument("--horizon", type=float, default=None,
                        help="simulated time per evaluation [s] (default one 720 deg cycle at the start speed)")
    parser.add_argument("--resume", type=Path, default=None, metavar="DIR",
                        help="continue the study saved in DIR (settings are taken from its checkpoint)")
    parser.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                        help="evaluate on the Dask cluster of this scheduler instead of local workers")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_objective_options(parser)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="engine-mount", description="Balancer optimisation of EngineMount.fmu "
                                     "with the Ant Colony Algorithm of Ramachandran & Padmanaban.")
    commands = parser.add_subparsers(dest="command", required=True)
    run = commands.add_parser("run", help="one ACA run (or --runs N) at one crossover and mutation probability")
    _common(run)
    run.add_argument("--crossover", type=_probability, default=0.6, help="crossover probability Pc (default 0.6)")
    run.add_argument("--mutation", type=_probability, default=0.05, help="mutation probability Pm (default 0.05)")
    run.add_argument("--runs", type=_positive_int, default=1, help="independent runs (default 1)")
    study = commands.add_parser("study", help="the paper's study: every crossover x mutation pair, several runs each")
    _common(study)
    study.add_argument("--crossover", type=_probability, nargs="+", default=list(PAPER_CROSSOVER),
                       help="crossover probabilities (default 0.6 0.7 0.8)")
    study.add_argument("--mutation", type=_probability, nargs="+", default=list(PAPER_MUTATION),
                       help="mutation probabilities (default 0.03 0.04 0.05)")
    study.add_argument("--runs", type=_positive_int, default=5, help="runs per combination (default 5)")
    doctor = commands.add_parser("doctor", help="print the environment a non-Python FMI host needs, and test it",
                                 add_help=False)
    doctor.add_argument("rest", nargs=argparse.REMAINDER)
    from . import compare, orders, sweep

    compare.register(commands)
    sweep.register(commands)
    orders.register(commands)
    return parser


# -- pieces --------------------------------------------------------------------------------------
def resolve_fmu(path: Path) -> Path:
    if path.is_file():
        return path
    if path == DEFAULT_FMU and (REPOSITORY / "build_fmu.py").is_file():
        print(f"{path} not found: building it with build_fmu.py", file=sys.stderr)
        subprocess.run([sys.executable, str(REPOSITORY / "build_fmu.py"), "--output", str(path)], check=True)
        return path
    raise UsageError(f"--fmu {str(path)!r}: no such file (build it with `python build_fmu.py --output {path}`)")


def fixed_parameters(interface: ModelInterface, assignments) -> dict:
    fixed = {}
    for name, value in assignments:
        if name in DESIGN_NAMES:
            raise UsageError(f"--set {name}={value}: {name} is a design variable, chosen by the optimiser")
        try:
            fixed[name] = interface.convert(name, value)
        except ValueError as error:
            raise UsageError(f"--set {name}={value}: {error}") from None
    return fixed


def writable_directory(out: Path, refuse: str | None = None, why: str = "") -> Path:
    """Create ``out`` if needed and prove it writable; refuse one that already holds ``refuse``
    (a previous result is never overwritten)."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as error:
        raise UsageError(f"--out {str(out)!r} is not a writable directory: {error.strerror or error}") from None
    if refuse is not None and (out / refuse).exists():
        raise UsageError(f"--out {str(out)!r} already holds {why or refuse} (nothing was overwritten)")
    return out


def prepare_output(out: Path | None, resume: Path | None) -> Path:
    if resume is not None:
        if out is not None and out.resolve() != resume.resolve():
            raise UsageError(f"--out {out} and --resume {resume} differ; a resumed study stays in its directory")
        return writable_directory(resume)
    if out is None:
        raise UsageError("--out DIR is required (where results.json, table2.md and the figures go)")
    return writable_directory(out, refuse="checkpoint.json",
                              why=f"a study; continue it with --resume {out} or choose another directory")


def horizon_for(horizon: float | None, fixed: dict, interface: ModelInterface) -> float:
    """--horizon, else one 720 deg cycle at the single start speed [s]."""
    if horizon is not None:
        if not (math.isfinite(horizon) and horizon > 0):
            raise UsageError(f"--horizon {horizon}: must be a finite time > 0 s")
        return horizon
    omega = start_speed(fixed, interface)
    if not (math.isfinite(omega) and omega > 0):
        raise UsageError(f"--set omega={omega}: the start speed must be > 0 rad/s for the default horizon")
    return cycle_duration(omega)


def start_speed(fixed: dict, interface: ModelInterface) -> float:
    """The single start speed [rad/s]: --set omega=W, else the FMU's start value."""
    omega = fixed.get(SPEED_INPUT, interface.start_speed())
    return float(omega) if omega is not None else 159.0


def objective_for(args, interface: ModelInterface) -> str:
    try:
        return interface.check_objective(args.objective)
    except ValueError as error:
        raise UsageError(f"--objective {args.objective}: {error}") from None


def speeds_for(omega: tuple[float, ...] | None, horizon: float | None, fixed: dict,
               interface: ModelInterface) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(speeds [rad/s], horizon of each [s]) from --omega (one 720 deg cycle at each speed unless
    --horizon), else the single start speed with horizon_for's horizon."""
    if omega is None:
        return (start_speed(fixed, interface),), (horizon_for(horizon, fixed, interface),)
    if SPEED_INPUT in fixed:
        raise UsageError(f"--omega {','.join(f'{w:g}' for w in omega)} and --set omega={fixed[SPEED_INPUT]:g} "
                         "both give the speed: use --omega alone (--set omega=W is the single start speed)")
    if horizon is not None:
        return tuple(omega), (horizon_for(horizon, fixed, interface),) * len(omega)
    return tuple(omega), tuple(cycle_duration(w) for w in omega)


class Progress:
    def __init__(self, total: int, enabled: bool):
        self.bar = None
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=total, unit="generation", dynamic_ncols=True, file=sys.stderr)

    def __call__(self, study: Study, evaluations: int) -> None:
        if self.bar is not None:
            self.bar.update(1)
            best = report.quantity(study.config.objective, study.best_value())
            self.bar.set_postfix_str(f"best {best}, {evaluations} evaluations")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def make_evaluator(settings: EvaluationSettings, args):
    if args.scheduler:
        from .dask_backend import DaskEvaluator

        try:
            return DaskEvaluator(settings, args.scheduler)
        except RuntimeError as error:
            raise UsageError(str(error)) from None
    try:
        return LocalEvaluator(settings, workers=args.workers)
    except FMUError as error:  # e.g. fmi2Instantiate refused: the FMU's own words
        raise UsageError(str(error)) from None


# -- commands ------------------------------------------------------------------------------------
def optimise(args) -> int:
    started = time.perf_counter()
    out = prepare_output(args.out, args.resume)
    fmu = resolve_fmu(args.fmu)
    try:
        interface = ModelInterface.read(fmu)
    except FMUError as error:
        raise UsageError(str(error)) from None
    sha256 = file_sha256(fmu)
    if args.resume is not None:
        try:
            study = Study.load(out)
        except StudyError as error:
            raise UsageError(str(error)) from None
        config = study.config
        if config.fmu_sha256 != sha256:
            raise UsageError(f"--fmu {fmu} is not the FMU this study was started with (sha256 differs); "
                             "rebuild the same sources or start a new study")
    else:
        fixed = fixed_parameters(interface, args.fixed)
        objective = objective_for(args, interface)
        speeds, horizons = speeds_for(args.omega, args.horizon, fixed, interface)
        grid = ([(args.crossover, args.mutation)] if args.command == "run"
                else [(c, m) for c in args.crossover for m in args.mutation])
        config = StudyConfig(sha256, horizons[0], args.iterations, args.runs, args.seed, tuple(grid), fixed,
                             objective=objective, speeds=speeds, horizons=horizons)
    settings = EvaluationSettings(str(fmu), config.horizon, dict(config.fixed), objective=config.objective,
                                  speeds=config.speeds, horizons=config.horizons)
    with make_evaluator(settings, args) as evaluator:
        unbalanced_peaks, message = evaluator.describe(UNBALANCED[None, :])[0]
        if message is not None:
            raise UsageError(f"the FMU rejects these settings: {message}")
        if args.resume is None:
            study = Study(config, out, max(unbalanced_peaks[config.objective]), unbalanced_peaks)
        progress = Progress(expected_generations(config) - study.generation, not args.no_progress)
        try:
            run_study(study, evaluator, progress)
        finally:
            progress.close()
    results = study.results()
    report.write_outputs(results, out)
    wall = time.perf_counter() - started
    atomic_write_text(out / "run_info.json", json.dumps({
        "wall_time_s": wall, "workers": args.workers, "command": sys.argv, "python": sys.version,
        "machine": platform.platform(), "cpus": os.cpu_count()}, indent=1) + "\n")
    print(report.summary(results, wall))
    print(f"\nResults in {out}/: results.json, table2.md, table2.csv, convergence_*.png")
    return 0


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is not None:
        return args.func(args)
    if args.command == "doctor":
        from . import doctor

        return doctor.main(args.rest)
    return report_errors(args.command, optimise, args, "continue with --resume")


def report_errors(command: str, function, args, after_interrupt: str) -> int:
    """Run a command; bad input becomes one line on stderr and exit status 2."""
    try:
        return function(args)
    except UsageError as error:
        print(f"engine-mount {command}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"engine-mount {command}: interrupted; {after_interrupt}", file=sys.stderr)
        return 130


def entry() -> None:
    """Console-script and ``python -m optimize`` entry."""
    sys.exit(main())


if __name__ == "__main__":
    entry()
