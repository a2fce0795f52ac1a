"""``engine-mount run`` and ``engine-mount study``: ACA runs over a crossover x mutation grid."""
from __future__ import annotations

import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from .. import orders, report
from ..designs import EVALUATION_SETTINGS, PAPER_DESIGN_NAMES, PAPER_TABLE2_RUN1
from ..execution.local import EvaluationSettings, LocalEvaluator
from ..fmu.description import SPEED_INPUT, FMUError, ModelInterface, cycle_duration
from ..io import atomic_write_bytes, atomic_write_json, file_sha256
from ..study import PAPER_CROSSOVER, PAPER_MUTATION, Study, StudyConfig, StudyError, run_study
from .common import (
    UsageError,
    add_design_space_option,
    add_fmu_option,
    add_objective_options,
    add_out_options,
    add_progress_option,
    add_set_option,
    add_workers_option,
    design_space_groups,
    fixed_parameters,
    non_negative_int,
    objective_of,
    output_directory,
    positive_int,
    probability,
    read_interface,
    report_errors,
    resolve_fmu,
    resume_directory,
)

REFERENCE_STARTS = 20  # local solves behind the certified optimum drawn in the convergence figures
# evaluations of the pattern-search polish after a run's iterations (docs/optimization.md, "Polish"):
# `run` finds a design, so it polishes; `study` reproduces the paper's comparison of the ACA's settings
DEFAULT_POLISH = {"run": 1600, "study": 0}


def register(parser, command: str) -> None:
    add_fmu_option(parser)
    add_objective_options(parser)
    parser.add_argument("--iterations", type=positive_int, default=50, help="ACA iterations per run (default 50)")
    parser.add_argument("--polish", type=non_negative_int, default=DEFAULT_POLISH[command], metavar="N",
                        help="then at most N evaluations of a pattern search from each run's best design "
                             f"(default {DEFAULT_POLISH[command]}; 0 = the paper's ACA alone)")
    parser.add_argument("--seed", type=int, default=0, help="base seed; run r uses seed + r - 1 (default 0)")
    add_workers_option(parser)
    add_out_options(parser, "results.json, table2.md/csv, figures", required=False)
    add_set_option(parser, " (--set omega=W: the single start speed)")
    add_design_space_option(parser)
    parser.add_argument("--horizon", type=float, default=None,
                        help="simulated time per evaluation [s] (default one 720 deg cycle at each speed)")
    parser.add_argument("--resume", type=Path, default=None, metavar="DIR",
                        help="continue the study saved in DIR (settings are taken from its checkpoint)")
    parser.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                        help="evaluate on the Dask cluster of this scheduler instead of local workers "
                             "(needs the [dask] extra)")
    add_progress_option(parser)
    if command == "run":
        parser.add_argument("--crossover", type=probability, default=0.6, help="crossover probability Pc (default 0.6)")
        parser.add_argument("--mutation", type=probability, default=0.05, help="mutation probability Pm (default 0.05)")
        parser.add_argument("--runs", type=positive_int, default=1, help="independent runs (default 1)")
    else:
        parser.add_argument("--crossover", type=probability, nargs="+", default=list(PAPER_CROSSOVER),
                            help="crossover probabilities (default 0.6 0.7 0.8)")
        parser.add_argument("--mutation", type=probability, nargs="+", default=list(PAPER_MUTATION),
                            help="mutation probabilities (default 0.03 0.04 0.05)")
        parser.add_argument("--runs", type=positive_int, default=5, help="runs per combination (default 5)")
    parser.set_defaults(func=main)


def main(args) -> int:
    return report_errors(args.command, optimise, args, resumable=args.resume or args.out)


# -- settings ------------------------------------------------------------------------------------
def start_speed(fixed: dict, interface: ModelInterface) -> float:
    """The single start speed [rad/s]: --set omega=W, else the FMU's start value."""
    return float(fixed.get(SPEED_INPUT, interface.start_speed()))


def horizon_for(horizon: float | None, fixed: dict, interface: ModelInterface) -> float:
    """--horizon, else one 720 deg cycle at the single start speed [s]."""
    if horizon is not None:
        if not (math.isfinite(horizon) and horizon > 0):
            raise UsageError(f"--horizon {horizon}: must be a finite time > 0 s")
        return horizon
    omega = start_speed(fixed, interface)
    if not (math.isfinite(omega) and omega > 0):
        raise UsageError(f"--set omega={omega:g}: a steady-state cycle needs a start speed > 0 rad/s (or give "
                         "--horizon)")
    return cycle_duration(omega)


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


def new_config(args, interface: ModelInterface, sha256: str) -> StudyConfig:
    fixed = fixed_parameters(interface, args.fixed, preset=args.preset)
    objective = objective_of(interface, args.objective)
    omegas, horizons = speeds_for(args.omega, args.horizon, fixed, interface)
    grid = ([(args.crossover, args.mutation)] if args.command == "run"
            else [(c, m) for c in args.crossover for m in args.mutation])
    units = {name: interface.variables[name].unit for name in interface.peak_outputs()}
    aca = {"polish_evaluations": args.polish} if args.polish else {}
    return StudyConfig(sha256, interface.design, horizons[0], args.iterations, args.runs, args.seed, tuple(grid),
                       fixed, aca=aca, objective=objective, speeds=omegas, horizons=horizons, units=units,
                       preset=args.preset or "", design_space_groups=design_space_groups(args.design_space) or ())


def make_evaluator(settings: EvaluationSettings, args):
    if args.scheduler:
        from ..execution.dask import DaskEvaluator

        try:
            return DaskEvaluator(settings, args.scheduler)
        except RuntimeError as error:
            raise UsageError(str(error)) from None
    try:
        return LocalEvaluator(settings, workers=args.workers)
    except FMUError as error:  # e.g. fmi2Instantiate refused: the FMU's own words
        raise UsageError(str(error)) from None


class Progress:
    """A progress bar of iterations (the initial colony is iteration 0), with the evaluations
    made so far and the best value."""

    def __init__(self, iterations: int, done: int, enabled: bool):
        self.bar = None
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=iterations, initial=max(0, done), unit="iteration", dynamic_ncols=True,
                            file=sys.stderr)

    def __call__(self, study: Study, evaluations: int) -> None:
        if self.bar is not None:
            self.bar.n = min(self.bar.total, max(0, study.completed_round() - 1))
            best = report.quantity(study.config.objective, study.best_value(), study.config.units)
            polishing = " (polishing)" if any(r.optimizer.polishing for r in study.runs) else ""
            self.bar.set_postfix_str(f"best {best}, {study.evaluations()} evaluations{polishing}")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def order_analyses(fmu: Path, config: StudyConfig, results: dict) -> list[dict]:
    """The engine orders of the unbalanced engine, the paper's Table 2 design and the study's best
    design over the steady cycle at each speed of the study (optimize.orders)."""
    best = report.chosen_run(results)["best"]
    space = config.design
    designs = {"unbalanced": space.unbalanced}
    if set(PAPER_DESIGN_NAMES) <= set(space.names):  # the paper's design, no shafts
        paper = dict(zip(PAPER_DESIGN_NAMES, PAPER_TABLE2_RUN1))
        designs[orders.PAPER_LABEL] = np.array([paper.get(n, u) for n, u in zip(space.names, space.unbalanced)])
    designs["optimum"] = space.from_record(best)
    fixed = {k: v for k, v in config.fixed.items() if k not in EVALUATION_SETTINGS}
    try:
        return [orders.order_analysis(fmu, fixed, omega, designs, design_space=config.design_space_groups or None)
                for omega in config.speeds]
    except orders.OrderAnalysisError as error:
        return [{"note": f"not computed: {error}"}]


def certified_optimum(study: Study, evaluator) -> dict:
    """The certified global optimum of the study's objective (optimize.reduced), checked against
    the FMU: its design, evaluated by the FMU, must give D*. An FMU that is not this
    installation's model gives a record saying so instead."""
    from ..reduced import groups_of, reduced_problem, solve_reference

    config = study.config
    try:
        # one BLAS thread whatever the backend, so that D* is the same bits with any --workers
        with threadpool_limits(limits=1, user_api="blas"):
            problem = reduced_problem({k: v for k, v in config.fixed.items() if k != SPEED_INPUT},
                                      list(config.horizons_s), objective=config.objective,
                                      speeds=list(config.speeds) or None, groups=groups_of(config.design.names))
            reference = solve_reference(problem, starts=REFERENCE_STARTS, grid=False)
    except (ValueError, RuntimeError) as error:
        return {"value": None, "note": f"not computed: {error}"}
    fmu_value = float(evaluator.evaluate(reference.design[None, :]).values[0])
    if not abs(fmu_value - reference.value) <= 1e-9 * reference.value:
        return {"value": None, "note": f"the FMU gives {fmu_value!r} for the in-process model's optimal design, "
                                     f"not {reference.value!r}: it is not this installation's model"}
    return {"value": reference.value, "lower_bound": reference.lower_bound, "design": config.design.record(
        reference.design), "method": "optimize.reduced: convex reduced problem, agreeing local solves and a dual "
                                     f"lower bound ({REFERENCE_STARTS} starts)"}


# -- the command ---------------------------------------------------------------------------------
def optimise(args) -> int:
    started = time.perf_counter()
    fmu = resolve_fmu(args.fmu)
    interface = read_interface(fmu, args.design_space)
    sha256 = file_sha256(fmu)
    if args.resume is not None:
        return resume(args, fmu, sha256, started)
    config = new_config(args, interface, sha256)
    with output_directory(args.out, args.overwrite, "results.json, table2.md and the figures") as out:
        return execute(args, fmu, config, None, out, started)


def resume(args, fmu: Path, sha256: str, started: float) -> int:
    out = resume_directory(args.resume, args.out)
    try:
        study = Study.load(out)
    except StudyError as error:
        raise UsageError(str(error)) from None
    if study.config.fmu_sha256 != sha256:
        raise UsageError(f"--fmu {fmu} is not the FMU this study was started with (sha256 differs); "
                         "rebuild the same sources or start a new study")
    if study.done:
        print(f"engine-mount {args.command}: the study in {out} is complete; nothing to continue (its results "
              "are unchanged)", file=sys.stderr)
        return 0
    return execute(args, fmu, study.config, study, out, started)


def execute(args, fmu: Path, config: StudyConfig, study: Study | None, out: Path, started: float) -> int:
    settings = EvaluationSettings(str(fmu), config.horizon, dict(config.fixed), objective=config.objective,
                                  speeds=config.speeds, horizons=config.horizons,
                                  design_space=config.design_space_groups or None)
    with make_evaluator(settings, args) as evaluator:
        if study is None:
            unbalanced_peaks, message = evaluator.describe(config.design.unbalanced[None, :])[0]
            if message is not None:
                raise UsageError(f"the FMU rejects these settings: {message}")
            study = Study(config, out, max(unbalanced_peaks[config.objective]), unbalanced_peaks)
        progress = Progress(config.iterations, study.completed_round() - 1, not args.no_progress)
        try:
            run_study(study, evaluator, progress)
        finally:
            progress.close()
        study.annotations["certified_optimum"] = certified_optimum(study, evaluator)
    results = study.results()
    analyses = order_analyses(fmu, study.config, results)
    study.annotations["order_analysis"] = analyses
    study.save()
    results = study.results()
    report.write_outputs(results, out)
    for analysis in (a for a in analyses if "designs" in a):
        name = "orders.png" if len(analyses) == 1 else f"orders_{analysis['omega_rad_s']:g}_rad_s.png"
        atomic_write_bytes(out / name, orders.orders_figure(analysis))
    wall = time.perf_counter() - started
    atomic_write_json(out / "run_info.json", {
        "wall_time_s": wall, "workers": args.workers, "command": sys.argv, "python": sys.version,
        "machine": platform.platform(), "cpus": os.cpu_count()})
    print(report.summary(results, wall))
    print(f"\nResults in {out}/: results.json, table2.md, table2.csv, convergence_*.png, orders*.png")
    return 0
